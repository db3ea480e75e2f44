//! Bezier curves in the plane: evaluation, sampling, splitting and least-squares fitting.
//!
//! A curve of degree `n` has `n + 1` control points `P_0..P_n` and
//! `B(t) = sum_k C(n, k) (1 - t)^(n - k) t^k P_k` for `t` in `[0, 1]` (docs/protocol.md §2). `P_0`
//! is the start and `P_n` the end of a lane (traffic flows from `P_0` to `P_n`).
//!
//! # Bit compatibility with the reference code
//!
//! The reference code samples curves as `np.dot(A, conts)` with
//! `A[i, j] = comb(n - 1, j) * np.power(1 - t_i, n - 1 - j) * np.power(t_i, j)` and
//! `t = np.arange(n_int) / (n_int - 1)`. The evaluation must reproduce its numbers to the
//! digit, so this module computes exactly the same floating-point operations:
//!
//! - `t_i = i as f64 / (n - 1) as f64`;
//! - the weight is `(C(n, k) as f64 * (1 - t)^(n - k)) * t^k`, multiplied left to right, with
//!   the binomial coefficient computed as an exact integer;
//! - the powers follow `np.power`: exponent 0 gives `1`, 1 gives `x`, 2 gives `x * x` (numpy's
//!   square fast path; libm's `pow(x, 2)` differs from it in about 0.1% of cases), higher
//!   exponents use `powf` (libm; numpy's own vectorised `pow` differs from libm's in about 5%
//!   of cases, which we cannot reproduce);
//! - the dot product is accumulated in order `j = 0..n` with fused multiply-adds,
//!   `acc = w_0 p_0; acc = fma(w_j, p_j, acc)`: that is what numpy's OpenBLAS `dgemm` does on
//!   FMA-capable CPUs (a plain multiply-then-add sum matches only 76-83% of numpy's values).
//!
//! Measured against the reference code's `interpolate_bezier` (numpy 2.4.6, OpenBLAS 0.3.31,
//! x86-64), 100 samples of 400 random curves each: bit-identical in 100% of coordinates for
//! 2 and 3 control points (the paper uses 3), 97.1% for 4 and 95.5% for 5 (the rest differ in
//! the last bit, from the powers). `f64::mul_add` is exact with or without hardware FMA, so
//! the results do not depend on the target CPU; without `-C target-feature=+fma` it is a
//! libm call, and sampling 100 points of a 3-point curve takes about 1.2 us instead of 0.2 us.

use crate::{GeomError, Point};

/// How the least-squares fit assigns a curve parameter `t_i` to each observed point.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Parametrisation {
    /// `t_i = i / (m - 1)` over the `m` points in the order given: the reference code's
    /// `fit_bezier`.
    UniformIndex,
    /// `t_i` = cumulative chord length up to point `i` / total chord length. Falls back to
    /// [`Parametrisation::UniformIndex`] when all points coincide (total length 0).
    #[default]
    ChordLength,
}

impl Parametrisation {
    /// The curve parameters `t_i` in `[0, 1]` this parametrisation assigns to `points`.
    ///
    /// A single point gets `t = 0`; no points give an empty vector.
    pub fn parameters(self, points: &[Point]) -> Vec<f64> {
        let m = points.len();
        if m == 0 {
            return Vec::new();
        }
        if m == 1 {
            return vec![0.0];
        }
        let uniform = || sample_parameters(m);
        match self {
            Parametrisation::UniformIndex => uniform(),
            Parametrisation::ChordLength => {
                let mut cumulative = Vec::with_capacity(m);
                let mut total = 0.0;
                cumulative.push(0.0);
                for w in points.windows(2) {
                    total += crate::distance(w[0], w[1]);
                    cumulative.push(total);
                }
                if !(total > 0.0 && total.is_finite()) {
                    return uniform();
                }
                cumulative.iter().map(|c| c / total).collect()
            }
        }
    }
}

/// `t_i = i / (n - 1)` as numpy's `np.arange(n) / (n - 1)`; a single sample gets `t = 0`.
fn sample_parameters(n: usize) -> Vec<f64> {
    if n <= 1 {
        return vec![0.0; n];
    }
    let denom = (n - 1) as f64;
    (0..n).map(|i| i as f64 / denom).collect()
}

/// The binomial coefficient `C(n, k)` as the `f64` nearest to the exact integer (0 for
/// `k > n`), as Python's `int * float` sees the reference code's integer `comb`.
pub fn binomial(n: usize, k: usize) -> f64 {
    if k > n {
        return 0.0;
    }
    let k = k.min(n - k);
    let mut exact: u128 = 1;
    for i in 0..k {
        // exact * (n - i) is divisible by (i + 1) at every step.
        match exact.checked_mul((n - i) as u128) {
            Some(v) => exact = v / (i as u128 + 1),
            None => {
                // Beyond u128 (degrees far past anything drawn): a floating-point product.
                let mut c = 1.0_f64;
                for j in 0..k {
                    c = c * (n - j) as f64 / (j + 1) as f64;
                }
                return c;
            }
        }
    }
    exact as f64
}

/// `x^e` computed as `np.power(x, e)` does for a float64 base and a small integer exponent.
#[inline]
fn numpy_pow(x: f64, e: usize) -> f64 {
    match e {
        0 => 1.0,
        1 => x,
        2 => x * x,
        _ => x.powf(e as f64),
    }
}

/// The Bernstein basis polynomial `C(n, k) (1 - t)^(n - k) t^k`, computed bit-for-bit as the
/// reference code's weight matrix (see the [module docs](self)). Zero for `k > n`.
pub fn bernstein(n: usize, k: usize, t: f64) -> f64 {
    if k > n {
        return 0.0;
    }
    binomial(n, k) * numpy_pow(1.0 - t, n - k) * numpy_pow(t, k)
}

/// `sum_j w_j p_j`, accumulated in order with fused multiply-adds (numpy's `np.dot`).
#[inline]
fn weighted_sum(weights: &[f64], control: &[Point]) -> Point {
    let mut it = weights.iter().zip(control);
    let Some((w0, p0)) = it.next() else {
        return [0.0, 0.0];
    };
    let mut acc = [w0 * p0[0], w0 * p0[1]];
    for (w, p) in it {
        acc[0] = w.mul_add(p[0], acc[0]);
        acc[1] = w.mul_add(p[1], acc[1]);
    }
    acc
}

/// A Bezier curve given by its control points (at least one, all finite).
#[derive(Clone, Debug, PartialEq)]
pub struct Bezier {
    control: Vec<Point>,
}

impl Bezier {
    /// A curve through the given control points, start first.
    ///
    /// # Errors
    /// [`GeomError::TooFewPoints`] for no points, [`GeomError::NonFinite`] for a NaN or
    /// infinite coordinate.
    pub fn new(control: Vec<Point>) -> Result<Self, GeomError> {
        if control.is_empty() {
            return Err(GeomError::TooFewPoints {
                what: "Bezier control polygon",
                needed: 1,
                got: 0,
            });
        }
        check_finite("Bezier control point", &control)?;
        Ok(Self { control })
    }

    /// The control points, start first.
    pub fn control(&self) -> &[Point] {
        &self.control
    }

    /// The control points, by value.
    pub fn into_control(self) -> Vec<Point> {
        self.control
    }

    /// The degree: number of control points minus one.
    pub fn degree(&self) -> usize {
        self.control.len() - 1
    }

    /// The point at parameter `t` (`t` outside `[0, 1]` extrapolates the polynomial).
    ///
    /// Bit-identical to [`Bezier::sample`] at `t = i / (n - 1)`.
    pub fn eval(&self, t: f64) -> Point {
        let n = self.degree();
        let mut acc = [0.0, 0.0];
        for (k, p) in self.control.iter().enumerate() {
            let w = bernstein(n, k, t);
            if k == 0 {
                acc = [w * p[0], w * p[1]];
            } else {
                acc[0] = w.mul_add(p[0], acc[0]);
                acc[1] = w.mul_add(p[1], acc[1]);
            }
        }
        acc
    }

    /// `n` points at `t_i = i / (n - 1)`, as the reference code's `interpolate_bezier`
    /// (bit-identical, see the [module docs](self)). `n == 1` gives `[eval(0)]`, `n == 0`
    /// nothing.
    ///
    /// To sample many curves with the same number of control points use [`BezierSampler`].
    pub fn sample(&self, n: usize) -> Vec<Point> {
        let sampler = BezierSampler::new(self.control.len(), n);
        let mut out = Vec::with_capacity(n);
        sampler.sample_into(&self.control, &mut out);
        out
    }

    /// Splits the curve at `t` by de Casteljau's algorithm into the parts `[0, t]` and
    /// `[t, 1]`, each reparametrised to `[0, 1]` and of the same degree as `self`.
    ///
    /// `t` is clamped to `[0, 1]`; a NaN `t` is taken as 0.
    pub fn split(&self, t: f64) -> (Bezier, Bezier) {
        let t = if t.is_nan() { 0.0 } else { t.clamp(0.0, 1.0) };
        let n = self.control.len();
        let mut work = self.control.clone();
        let mut left = Vec::with_capacity(n);
        let mut right = Vec::with_capacity(n);
        left.push(work[0]);
        right.push(work[n - 1]);
        for level in 1..n {
            for i in 0..n - level {
                let (a, b) = (work[i], work[i + 1]);
                work[i] = [(1.0 - t) * a[0] + t * b[0], (1.0 - t) * a[1] + t * b[1]];
            }
            left.push(work[0]);
            right.push(work[n - 1 - level]);
        }
        right.reverse();
        (Bezier { control: left }, Bezier { control: right })
    }

    /// The same curve traversed from end to start (control points reversed).
    pub fn reversed(&self) -> Bezier {
        let mut control = self.control.clone();
        control.reverse();
        Bezier { control }
    }

    /// Least-squares fit of `n_control` control points to `points`:
    /// `min_P |Gamma P - Y|` with `Gamma_ij = C(n, j) (1 - t_i)^(n - j) t_i^j`, `n = n_control - 1`
    /// and `t_i` from `param` (docs/protocol.md §2). Points that lie on a curve of that degree (at
    /// the parameters `param` assigns) give back its control points up to rounding.
    ///
    /// [`Parametrisation::UniformIndex`] reproduces the reference code's `fit_bezier`
    /// (`np.linalg.lstsq`) to rounding: we solve by Householder QR of `Gamma`. On 2000
    /// random lane-like cell sets (10 to 300 cells, 3 control points) the control points
    /// differed from numpy's by at most 3.6e-15 and were identical after the reference
    /// code's clipping to `[0, 1]` and cast to `f32`. Under
    /// [`Parametrisation::ChordLength`], points that all coincide fall back to uniform
    /// parameters (the fit is then that point repeated). A single point is given `t = 0`.
    ///
    /// # Errors
    /// - [`GeomError::InvalidArgument`] if `n_control == 0`;
    /// - [`GeomError::TooFewPoints`] if `points.len() < n_control`;
    /// - [`GeomError::NonFinite`] for a NaN or infinite coordinate;
    /// - [`GeomError::RankDeficient`] if fewer than `n_control` distinct parameters occur
    ///   (chord length with repeated consecutive points can do this).
    pub fn fit(
        points: &[Point],
        n_control: usize,
        param: Parametrisation,
    ) -> Result<Bezier, GeomError> {
        if n_control == 0 {
            return Err(GeomError::InvalidArgument {
                name: "n_control",
                reason: "a Bezier curve needs at least one control point".into(),
            });
        }
        if points.len() < n_control {
            return Err(GeomError::TooFewPoints {
                what: "Bezier fit",
                needed: n_control,
                got: points.len(),
            });
        }
        check_finite("Bezier fit input", points)?;
        let ts = param.parameters(points);
        let degree = n_control - 1;
        let m = points.len();
        let mut gamma = Vec::with_capacity(m * n_control);
        for &t in &ts {
            gamma.extend((0..n_control).map(|j| bernstein(degree, j, t)));
        }
        let control = least_squares(gamma, points.to_vec(), m, n_control).ok_or(
            GeomError::RankDeficient {
                n_control,
                n_points: m,
            },
        )?;
        Bezier::new(control)
    }

    /// The curve with every control-point coordinate clamped to `[lo, hi]`
    /// (`c.max(lo).min(hi)`; the reference code clips to `[0, 1]`).
    pub fn clipped(&self, lo: f64, hi: f64) -> Bezier {
        let clamp = |c: f64| {
            let v = c.max(lo).min(hi);
            // Keep the finiteness invariant even for non-finite bounds.
            if v.is_finite() { v } else { c }
        };
        Bezier {
            control: self
                .control
                .iter()
                .map(|p| [clamp(p[0]), clamp(p[1])])
                .collect(),
        }
    }
}

fn check_finite(what: &'static str, points: &[Point]) -> Result<(), GeomError> {
    match points
        .iter()
        .position(|p| !(p[0].is_finite() && p[1].is_finite()))
    {
        Some(index) => Err(GeomError::NonFinite {
            what,
            index,
            point: points[index],
        }),
        None => Ok(()),
    }
}

/// Solves `min |A x - b|` for an `m x n` row-major `a` (m >= n) and two right-hand sides by
/// Householder QR. `None` if `A` is (numerically) rank deficient.
fn least_squares(mut a: Vec<f64>, mut b: Vec<Point>, m: usize, n: usize) -> Option<Vec<Point>> {
    let mut diag_max: f64 = 0.0;
    let mut diag = vec![0.0; n];
    let mut v = vec![0.0; m];
    for k in 0..n {
        let norm = (k..m).map(|i| a[i * n + k].powi(2)).sum::<f64>().sqrt();
        if norm == 0.0 || !norm.is_finite() {
            return None;
        }
        let akk = a[k * n + k];
        let alpha = if akk > 0.0 { -norm } else { norm };
        for i in k..m {
            v[i] = a[i * n + k];
        }
        v[k] -= alpha;
        let vv: f64 = (k..m).map(|i| v[i] * v[i]).sum();
        if vv > 0.0 {
            for j in k + 1..n {
                let s: f64 = (k..m).map(|i| v[i] * a[i * n + j]).sum();
                let f = 2.0 * s / vv;
                for i in k..m {
                    a[i * n + j] -= f * v[i];
                }
            }
            for c in 0..2 {
                let s: f64 = (k..m).map(|i| v[i] * b[i][c]).sum();
                let f = 2.0 * s / vv;
                for i in k..m {
                    b[i][c] -= f * v[i];
                }
            }
        }
        diag[k] = alpha;
        diag_max = diag_max.max(alpha.abs());
    }
    let tol = (m.max(n) as f64) * f64::EPSILON * diag_max;
    if diag.iter().any(|d| d.abs() <= tol) {
        return None;
    }
    // Back substitution R x = (Q^T b)[..n]; R's off-diagonal entries are in `a`.
    let mut x = vec![[0.0, 0.0]; n];
    for k in (0..n).rev() {
        for c in 0..2 {
            let mut s = b[k][c];
            for j in k + 1..n {
                s -= a[k * n + j] * x[j][c];
            }
            x[k][c] = s / diag[k];
        }
    }
    Some(x)
}

/// Precomputed Bernstein weights for sampling many curves with the same number of control
/// points at `t_i = i / (n_samples - 1)`: the evaluation's hot path (100 samples of
/// 3-point curves, millions of times). Bit-identical to [`Bezier::sample`].
///
/// ```
/// use geom::{Bezier, BezierSampler};
/// let sampler = BezierSampler::new(3, 100);
/// let curve = Bezier::new(vec![[0.0, 0.0], [0.5, 1.0], [1.0, 0.0]])?;
/// let mut out = Vec::new();
/// sampler.sample_into(curve.control(), &mut out);
/// assert_eq!(out, curve.sample(100));
/// assert_eq!(out[99], [1.0, 0.0]);
/// # Ok::<(), geom::GeomError>(())
/// ```
#[derive(Clone, Debug, PartialEq)]
pub struct BezierSampler {
    n_control: usize,
    n_samples: usize,
    /// Row-major `n_samples x n_control`.
    weights: Vec<f64>,
}

impl BezierSampler {
    /// Weights for curves of `n_control` control points sampled at `n_samples` parameters
    /// (`n_samples == 1` samples `t = 0` only).
    pub fn new(n_control: usize, n_samples: usize) -> Self {
        let mut weights = Vec::with_capacity(n_control * n_samples);
        if n_control > 0 {
            let degree = n_control - 1;
            for t in sample_parameters(n_samples).into_iter().take(n_samples) {
                weights.extend((0..n_control).map(|j| bernstein(degree, j, t)));
            }
        }
        Self {
            n_control,
            n_samples,
            weights,
        }
    }

    /// The number of control points the weights are for.
    pub fn n_control(&self) -> usize {
        self.n_control
    }

    /// The number of samples per curve.
    pub fn n_samples(&self) -> usize {
        self.n_samples
    }

    /// The weight matrix, row-major `n_samples x n_control` (the reference code's `A`).
    pub fn weights(&self) -> &[f64] {
        &self.weights
    }

    /// Clears `out` and writes the `n_samples` points of the curve with these control points.
    ///
    /// `control.len()` should equal [`n_control`](Self::n_control) (checked in debug
    /// builds); otherwise the first `min(control.len(), n_control)` points and weights are
    /// used, and nothing is written if that is zero.
    pub fn sample_into(&self, control: &[Point], out: &mut Vec<Point>) {
        debug_assert_eq!(
            control.len(),
            self.n_control,
            "BezierSampler built for {} control points",
            self.n_control
        );
        out.clear();
        let k = control.len().min(self.n_control);
        if k == 0 {
            return;
        }
        let control = &control[..k];
        out.extend(
            self.weights
                .chunks_exact(self.n_control)
                .map(|row| weighted_sum(&row[..k], control)),
        );
    }

    /// The `n_samples` points of the curve with these control points, as a new vector.
    pub fn sample(&self, control: &[Point]) -> Vec<Point> {
        let mut out = Vec::with_capacity(self.n_samples);
        self.sample_into(control, &mut out);
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: Point, b: Point, tol: f64) -> bool {
        (a[0] - b[0]).abs() <= tol && (a[1] - b[1]).abs() <= tol
    }

    fn quad() -> Bezier {
        Bezier::new(vec![[0.0, 0.0], [1.0, 2.0], [2.0, 0.0]]).expect("finite")
    }

    #[test]
    fn binomial_values() {
        assert_eq!(binomial(0, 0), 1.0);
        assert_eq!(binomial(2, 1), 2.0);
        assert_eq!(binomial(5, 2), 10.0);
        assert_eq!(binomial(10, 7), 120.0);
        assert_eq!(binomial(3, 4), 0.0);
        assert_eq!(binomial(60, 30), 118264581564861424.0);
    }

    #[test]
    fn bernstein_hand_values() {
        // n = 2 at t = 0.5: 0.25, 0.5, 0.25.
        assert_eq!(bernstein(2, 0, 0.5), 0.25);
        assert_eq!(bernstein(2, 1, 0.5), 0.5);
        assert_eq!(bernstein(2, 2, 0.5), 0.25);
        // n = 3, k = 1, t = 0.25: 3 * 0.75^2 * 0.25 = 0.421875.
        assert_eq!(bernstein(3, 1, 0.25), 0.421875);
        assert_eq!(bernstein(0, 0, 0.3), 1.0);
        assert_eq!(bernstein(2, 3, 0.3), 0.0);
        // 0^0 = 1 at the ends, as numpy.
        assert_eq!(bernstein(2, 0, 0.0), 1.0);
        assert_eq!(bernstein(2, 2, 1.0), 1.0);
    }

    #[test]
    fn eval_hand_values() {
        let c = quad();
        assert_eq!(c.eval(0.0), [0.0, 0.0]);
        assert_eq!(c.eval(1.0), [2.0, 0.0]);
        // B(0.5) = 0.25 P0 + 0.5 P1 + 0.25 P2 = [1, 1].
        assert_eq!(c.eval(0.5), [1.0, 1.0]);
        // B(0.25) = 0.5625 P0 + 0.375 P1 + 0.0625 P2 = [0.5, 0.75].
        assert_eq!(c.eval(0.25), [0.5, 0.75]);
        assert_eq!(c.degree(), 2);
        let point = Bezier::new(vec![[3.0, 4.0]]).expect("finite");
        assert_eq!(point.eval(0.7), [3.0, 4.0]);
        assert_eq!(point.degree(), 0);
    }

    #[test]
    fn new_rejects_bad_input() {
        assert!(matches!(
            Bezier::new(vec![]),
            Err(GeomError::TooFewPoints { got: 0, .. })
        ));
        assert!(matches!(
            Bezier::new(vec![[0.0, 0.0], [f64::NAN, 1.0]]),
            Err(GeomError::NonFinite { index: 1, .. })
        ));
        let err = Bezier::new(vec![[f64::INFINITY, 0.0]]).expect_err("infinite");
        assert!(err.to_string().contains("not finite"), "{err}");
    }

    #[test]
    fn sample_counts_and_ends() {
        let c = quad();
        assert!(c.sample(0).is_empty());
        assert_eq!(c.sample(1), vec![[0.0, 0.0]]);
        let s = c.sample(3);
        assert_eq!(s, vec![[0.0, 0.0], [1.0, 1.0], [2.0, 0.0]]);
        let s = c.sample(100);
        assert_eq!(s.len(), 100);
        assert_eq!(s[0], c.control()[0]);
        assert_eq!(s[99], c.control()[2]);
    }

    #[test]
    fn sample_equals_eval_bitwise() {
        let c =
            Bezier::new(vec![[0.1, 0.9], [0.37, 0.41], [0.83, 0.02], [0.5, 0.5]]).expect("finite");
        let s = c.sample(100);
        for (i, p) in s.iter().enumerate() {
            assert_eq!(*p, c.eval(i as f64 / 99.0), "sample {i}");
        }
    }

    #[test]
    fn sample_matches_numpy_reference_values() {
        // np.dot(A, conts) from the reference code's interpolate_bezier with
        // conts = [[0.1, 0.9], [0.3, 0.2], [0.7, 0.6]], n_int = 100, printed with repr():
        // samples 1, 42, 49, 55 and 98 (at 42, 49 and 55 both coordinates differ from a plain
        // multiply-then-add sum: numpy accumulates with fused multiply-adds).
        let c = Bezier::new(vec![[0.1, 0.9], [0.3, 0.2], [0.7, 0.6]]).expect("finite");
        let s = c.sample(100);
        assert_eq!(s[1], [0.1040608101214162, 0.8859708193041527]);
        assert_eq!(s[42], [0.3056932966023875, 0.504040404040404]);
        assert_eq!(s[49], [0.34697479848995, 0.47654320987654314]);
        assert_eq!(s[55], [0.3839506172839506, 0.4617283950617284]);
        assert_eq!(s[98], [0.6919395980002041, 0.5920314253647587]);
    }

    #[test]
    fn sampler_handles_mismatched_and_empty() {
        let s = BezierSampler::new(3, 5);
        assert_eq!(s.n_control(), 3);
        assert_eq!(s.n_samples(), 5);
        assert_eq!(s.weights().len(), 15);
        let mut out = vec![[9.0, 9.0]];
        s.sample_into(&quad().into_control(), &mut out);
        assert_eq!(out.len(), 5);
        let empty = BezierSampler::new(0, 5);
        empty.sample_into(&[], &mut out);
        assert!(out.is_empty());
        let none = BezierSampler::new(3, 0);
        assert!(none.sample(quad().control()).is_empty());
    }

    #[test]
    fn split_hand_values() {
        let (l, r) = quad().split(0.5);
        assert_eq!(l.control(), &[[0.0, 0.0], [0.5, 1.0], [1.0, 1.0]]);
        assert_eq!(r.control(), &[[1.0, 1.0], [1.5, 1.0], [2.0, 0.0]]);
        let (l, r) = quad().split(0.0);
        assert_eq!(l.control(), &[[0.0, 0.0]; 3]);
        assert_eq!(r, quad());
        let (l, _) = quad().split(f64::NAN);
        assert_eq!(l.control(), &[[0.0, 0.0]; 3]);
    }

    #[test]
    fn reversed_and_clipped() {
        let c = quad();
        assert_eq!(
            c.reversed().control(),
            &[[2.0, 0.0], [1.0, 2.0], [0.0, 0.0]]
        );
        assert_eq!(
            c.clipped(0.0, 1.0).control(),
            &[[0.0, 0.0], [1.0, 1.0], [1.0, 0.0]]
        );
        assert_eq!(c.clipped(f64::NAN, f64::NAN), c);
    }

    #[test]
    fn parameters_hand_values() {
        let pts = [[0.0, 0.0], [3.0, 4.0], [3.0, 5.0]];
        assert_eq!(
            Parametrisation::UniformIndex.parameters(&pts),
            vec![0.0, 0.5, 1.0]
        );
        assert_eq!(
            Parametrisation::ChordLength.parameters(&pts),
            vec![0.0, 5.0 / 6.0, 1.0]
        );
        let same = [[1.0, 1.0]; 4];
        assert_eq!(
            Parametrisation::ChordLength.parameters(&same),
            Parametrisation::UniformIndex.parameters(&same)
        );
        assert_eq!(
            Parametrisation::ChordLength.parameters(&same[..1]),
            vec![0.0]
        );
        assert!(Parametrisation::ChordLength.parameters(&[]).is_empty());
        assert_eq!(Parametrisation::default(), Parametrisation::ChordLength);
    }

    #[test]
    fn fit_line_hand_values() {
        // Two control points through three collinear points, uniform t = 0, 0.5, 1.
        let pts = [[0.0, 0.0], [1.0, 1.0], [2.0, 2.0]];
        let c = Bezier::fit(&pts, 2, Parametrisation::UniformIndex).expect("fit");
        assert!(close(c.control()[0], [0.0, 0.0], 1e-12));
        assert!(close(c.control()[1], [2.0, 2.0], 1e-12));
        // Least squares of a constant: the mean.
        let pts = [[1.0, 0.0], [3.0, 0.0], [5.0, 3.0]];
        let c = Bezier::fit(&pts, 1, Parametrisation::UniformIndex).expect("fit");
        assert!(close(c.control()[0], [3.0, 1.0], 1e-12));
    }

    #[test]
    fn fit_quadratic_exact_both_parametrisations() {
        let c = quad();
        let pts = c.sample(20);
        let f = Bezier::fit(&pts, 3, Parametrisation::UniformIndex).expect("fit");
        for (a, b) in f.control().iter().zip(c.control()) {
            assert!(close(*a, *b, 1e-12), "{a:?} vs {b:?}");
        }
        // A straight segment with evenly spaced points is exact under chord length too.
        let line = Bezier::new(vec![[0.0, 0.0], [1.0, 2.0], [2.0, 4.0]]).expect("finite");
        let f = Bezier::fit(&line.sample(11), 3, Parametrisation::ChordLength).expect("fit");
        for (a, b) in f.control().iter().zip(line.control()) {
            assert!(close(*a, *b, 1e-12), "{a:?} vs {b:?}");
        }
    }

    #[test]
    fn fit_errors_and_fallbacks() {
        let pts = [[0.0, 0.0], [1.0, 1.0]];
        assert!(matches!(
            Bezier::fit(&pts, 3, Parametrisation::ChordLength),
            Err(GeomError::TooFewPoints {
                needed: 3,
                got: 2,
                ..
            })
        ));
        assert!(matches!(
            Bezier::fit(&pts, 0, Parametrisation::ChordLength),
            Err(GeomError::InvalidArgument { .. })
        ));
        assert!(matches!(
            Bezier::fit(&[[0.0, f64::NAN]], 1, Parametrisation::ChordLength),
            Err(GeomError::NonFinite { index: 0, .. })
        ));
        // All points equal: chord length falls back to uniform, control = that point.
        let same = [[0.3, 0.7]; 5];
        let c = Bezier::fit(&same, 3, Parametrisation::ChordLength).expect("fit");
        for p in c.control() {
            assert!(close(*p, [0.3, 0.7], 1e-12));
        }
        // Chord length with only two distinct parameters cannot determine 3 control points.
        let dup = [[0.0, 0.0], [0.0, 0.0], [1.0, 0.0], [1.0, 0.0]];
        assert!(matches!(
            Bezier::fit(&dup, 3, Parametrisation::ChordLength),
            Err(GeomError::RankDeficient { .. })
        ));
        // A single point.
        let c = Bezier::fit(&[[0.5, 0.5]], 1, Parametrisation::UniformIndex).expect("fit");
        assert_eq!(c.control(), &[[0.5, 0.5]]);
    }
}
