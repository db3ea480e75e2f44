//! Road geometry: reference lines made of straight and constant-curvature pieces, the lane
//! layout of each side of a road (with an optional taper where a lane is added or dropped),
//! and the offset curves that become map lanes, markings and surface outlines.

use geom::Point;

/// A position and heading on the ground (radians from +x towards +y).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Pose {
    pub p: Point,
    pub theta: f64,
}

impl Pose {
    /// Unit direction of the heading.
    pub fn dir(&self) -> Point {
        let (s, c) = self.theta.sin_cos();
        [c, s]
    }

    /// Unit normal to the left of the heading.
    pub fn left(&self) -> Point {
        let (s, c) = self.theta.sin_cos();
        [-s, c]
    }

    /// The point `d` metres to the left (negative: right).
    pub fn offset(&self, d: f64) -> Point {
        let n = self.left();
        [self.p[0] + d * n[0], self.p[1] + d * n[1]]
    }

    /// The pose after travelling `len` metres along a piece of curvature `kappa`
    /// (positive turns left).
    pub fn advance(&self, len: f64, kappa: f64) -> Pose {
        if kappa.abs() < 1e-12 {
            let d = self.dir();
            return Pose {
                p: [self.p[0] + len * d[0], self.p[1] + len * d[1]],
                theta: self.theta,
            };
        }
        let th1 = self.theta + kappa * len;
        Pose {
            p: [
                self.p[0] + (th1.sin() - self.theta.sin()) / kappa,
                self.p[1] + (self.theta.cos() - th1.cos()) / kappa,
            ],
            theta: th1,
        }
    }
}

#[derive(Clone, Copy, Debug)]
struct Piece {
    s0: f64,
    start: Pose,
    length: f64,
    kappa: f64,
}

/// A tangent-continuous chain of straight and circular pieces, parametrised by arc length.
#[derive(Clone, Debug)]
pub(crate) struct RefLine {
    pieces: Vec<Piece>,
    length: f64,
}

impl RefLine {
    /// A chain from `start` through `(length, curvature)` pieces (zero-length ones skipped).
    pub fn new(start: Pose, pieces: &[(f64, f64)]) -> Self {
        let mut out = Vec::with_capacity(pieces.len());
        let mut pose = start;
        let mut s0 = 0.0;
        for &(length, kappa) in pieces {
            if length <= 1e-9 {
                continue;
            }
            out.push(Piece {
                s0,
                start: pose,
                length,
                kappa,
            });
            pose = pose.advance(length, kappa);
            s0 += length;
        }
        if out.is_empty() {
            out.push(Piece {
                s0: 0.0,
                start,
                length: 1.0,
                kappa: 0.0,
            });
            s0 = 1.0;
        }
        RefLine {
            pieces: out,
            length: s0,
        }
    }

    /// The total length.
    pub fn length(&self) -> f64 {
        self.length
    }

    /// The largest absolute curvature of any piece.
    pub fn max_curvature(&self) -> f64 {
        self.pieces
            .iter()
            .map(|p| p.kappa.abs())
            .fold(0.0, f64::max)
    }

    /// The pose at arc length `s` (clamped to `[0, length]`).
    pub fn pose(&self, s: f64) -> Pose {
        let s = s.clamp(0.0, self.length);
        let i = self.pieces.partition_point(|p| p.s0 <= s).saturating_sub(1);
        let piece = &self.pieces[i];
        piece.start.advance(s - piece.s0, piece.kappa)
    }

    /// The start pose.
    pub fn start(&self) -> Pose {
        self.pieces[0].start
    }

    /// The end pose.
    pub fn end(&self) -> Pose {
        self.pose(self.length)
    }

    /// The point `d` metres left of the line at `s`.
    pub fn at(&self, s: f64, d: f64) -> Point {
        self.pose(s).offset(d)
    }

    /// The same chain traversed from the end to the start.
    pub fn reversed(&self) -> RefLine {
        let end = self.end();
        let start = Pose {
            p: end.p,
            theta: end.theta + std::f64::consts::PI,
        };
        let pieces: Vec<(f64, f64)> = self
            .pieces
            .iter()
            .rev()
            .map(|p| (p.length, -p.kappa))
            .collect();
        RefLine::new(start, &pieces)
    }

    /// Arc-length positions from `a` to `b` (both included) at most `step` apart along the
    /// line itself, and additionally at most `step / (1 + |kappa| * reach)` apart so that
    /// offset curves up to `reach` metres away keep the spacing.
    pub fn stations(&self, a: f64, b: f64, step: f64, reach: f64) -> Vec<f64> {
        let len = (b - a).abs();
        let factor = 1.0 + self.max_curvature() * reach;
        let n = ((len * factor / step).ceil() as usize).max(1);
        (0..=n)
            .map(|i| {
                if i == n {
                    b
                } else {
                    a + (b - a) * i as f64 / n as f64
                }
            })
            .collect()
    }
}

/// Smoothstep on `[0, 1]`.
pub(crate) fn smoothstep(x: f64) -> f64 {
    let x = x.clamp(0.0, 1.0);
    x * x * (3.0 - 2.0 * x)
}

/// The lanes of one side of a road: `n0` lanes for `s < t0`, `n1` for `s > t1`, the
/// outermost lane being added (or dropped) over the taper `[t0, t1]` when the counts differ
/// (by one at most). Lane `k = 0` is the innermost (next to the reference line).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Side {
    pub n0: usize,
    pub n1: usize,
    pub t0: f64,
    pub t1: f64,
}

impl Side {
    /// A side with `n` lanes everywhere.
    pub fn uniform(n: usize) -> Self {
        Side {
            n0: n,
            n1: n,
            t0: 0.0,
            t1: 0.0,
        }
    }

    /// Whether a lane is added or dropped.
    pub fn has_taper(&self) -> bool {
        self.n0 != self.n1
    }

    /// The most lanes anywhere.
    pub fn max(&self) -> usize {
        self.n0.max(self.n1)
    }

    /// Progress of the taper at `s` (0 before, 1 after).
    fn progress(&self, s: f64) -> f64 {
        if self.t1 <= self.t0 {
            return if s < self.t0 { 0.0 } else { 1.0 };
        }
        smoothstep((s - self.t0) / (self.t1 - self.t0))
    }

    /// The (continuous) number of lane widths occupied at `s`.
    pub fn count_at(&self, s: f64) -> f64 {
        if !self.has_taper() {
            return self.n0 as f64;
        }
        let lo = self.n0.min(self.n1) as f64;
        let sig = self.progress(s);
        if self.n1 > self.n0 {
            lo + sig
        } else {
            lo + 1.0 - sig
        }
    }

    /// The distance of lane `k`'s centre from the reference line at `s`, in lane widths
    /// (`None` where the lane does not exist). The added lane exists from `t0` on (grows)
    /// or up to `t1` (shrinks); inside the taper it moves from the neighbouring lane's
    /// position to its own.
    pub fn lane_offset(&self, k: usize, s: f64) -> Option<f64> {
        let lo = self.n0.min(self.n1);
        if k < lo {
            return Some(k as f64 + 0.5);
        }
        if k != lo || !self.has_taper() {
            return None;
        }
        let grows = self.n1 > self.n0;
        if (grows && s < self.t0) || (!grows && s > self.t1) {
            return None;
        }
        let sig = self.progress(s);
        let frac = if grows { sig } else { 1.0 - sig };
        Some(k as f64 - 0.5 + frac)
    }

    /// Whether lane `k` exists over the whole interval `[a, b]` (a < b).
    pub fn exists_over(&self, k: usize, a: f64, b: f64) -> bool {
        let lo = self.n0.min(self.n1);
        if k < lo {
            return true;
        }
        if k != lo || !self.has_taper() {
            return false;
        }
        if self.n1 > self.n0 {
            a >= self.t0 - 1e-9
        } else {
            b <= self.t1 + 1e-9
        }
    }
}

/// How the line between the two directions of a road is painted.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Separator {
    Solid,
    Double,
}

/// One road: a reference line, lanes on both sides (forward lanes, travelling with `s`,
/// on the right of the line; backward lanes on the left: right-hand traffic), and the
/// positions where its lanes are cut into map lanes.
#[derive(Clone, Debug)]
pub(crate) struct Road {
    pub line: RefLine,
    pub lane_width: f64,
    /// Lanes travelling with `s` (right of the line).
    pub fwd: Side,
    /// Lanes travelling against `s` (left of the line).
    pub bwd: Side,
    /// Asphalt beyond the outermost lane (metres).
    pub shoulder: f64,
    /// Sidewalk width beyond the asphalt (metres; 0: none).
    pub sidewalk: f64,
    /// Painted separator between the directions.
    pub separator: Separator,
    /// Arc lengths where all lanes are cut into map lanes, from 0 to the length, sorted.
    pub breaks: Vec<f64>,
    /// The node at `s = 0` (if any).
    pub start_node: Option<usize>,
    /// The node at `s = length` (if any).
    pub end_node: Option<usize>,
}

impl Road {
    /// The road's length.
    pub fn length(&self) -> f64 {
        self.line.length()
    }

    /// The lanes of a side (`true`: forward).
    pub fn side(&self, forward: bool) -> &Side {
        if forward { &self.fwd } else { &self.bwd }
    }

    /// Signed offset (left positive) of lane `k` of a side at `s`.
    pub fn lane_offset(&self, forward: bool, k: usize, s: f64) -> Option<f64> {
        let off = self.side(forward).lane_offset(k, s)? * self.lane_width;
        Some(if forward { -off } else { off })
    }

    /// The asphalt half-width on a side at `s` (lanes plus shoulder).
    pub fn half_width(&self, forward: bool, s: f64) -> f64 {
        self.side(forward).count_at(s) * self.lane_width + self.shoulder
    }

    /// The largest asphalt half-width of either side, anywhere.
    pub fn max_half_width(&self) -> f64 {
        self.fwd.max().max(self.bwd.max()) as f64 * self.lane_width + self.shoulder
    }

    /// The taper intervals of the road (for dense sampling).
    pub fn tapers(&self) -> impl Iterator<Item = (f64, f64)> + '_ {
        [self.fwd, self.bwd]
            .into_iter()
            .filter(|s| s.has_taper())
            .map(|s| (s.t0, s.t1))
    }

    /// Arc-length stations from `a` to `b` for outlines at up to `reach` metres from the
    /// line: `step` apart, and at most 0.5 m apart inside tapers.
    pub fn outline_stations(&self, a: f64, b: f64, step: f64, reach: f64) -> Vec<f64> {
        let mut cuts = vec![a, b];
        for (t0, t1) in self.tapers() {
            for t in [t0, t1] {
                if t > a && t < b {
                    cuts.push(t);
                }
            }
        }
        cuts.sort_by(f64::total_cmp);
        let mut out = Vec::new();
        for w in cuts.windows(2) {
            let (lo, hi) = (w[0], w[1]);
            if hi - lo < 1e-9 {
                continue;
            }
            let in_taper = self
                .tapers()
                .any(|(t0, t1)| lo >= t0 - 1e-9 && hi <= t1 + 1e-9);
            let st = self
                .line
                .stations(lo, hi, if in_taper { 0.5 } else { step }, reach);
            if out.is_empty() {
                out.extend(st);
            } else {
                out.extend(st.into_iter().skip(1));
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn arcs_are_tangent_continuous_and_reverse_exactly() {
        let start = Pose {
            p: [1.0, 2.0],
            theta: 0.3,
        };
        let line = RefLine::new(start, &[(20.0, 0.0), (30.0, 1.0 / 50.0), (10.0, -0.01)]);
        assert!((line.length() - 60.0).abs() < 1e-12);
        // A quarter circle of radius r from the origin heading +x ends at (r, r).
        let q = RefLine::new(
            Pose {
                p: [0.0, 0.0],
                theta: 0.0,
            },
            &[(std::f64::consts::FRAC_PI_2 * 10.0, 0.1)],
        );
        let e = q.end();
        assert!((e.p[0] - 10.0).abs() < 1e-9 && (e.p[1] - 10.0).abs() < 1e-9);
        // Reversal ends at the original start, heading backwards.
        let r = line.reversed();
        let e = r.end();
        assert!((e.p[0] - 1.0).abs() < 1e-9 && (e.p[1] - 2.0).abs() < 1e-9);
        let turn = (e.theta - 0.3 - std::f64::consts::PI).rem_euclid(std::f64::consts::TAU);
        assert!(turn.min(std::f64::consts::TAU - turn) < 1e-9);
        let mid = line.pose(35.0);
        let rmid = r.pose(25.0);
        assert!((mid.p[0] - rmid.p[0]).abs() < 1e-9 && (mid.p[1] - rmid.p[1]).abs() < 1e-9);
    }

    #[test]
    fn taper_offsets() {
        let grow = Side {
            n0: 1,
            n1: 2,
            t0: 10.0,
            t1: 40.0,
        };
        assert_eq!(grow.lane_offset(1, 5.0), None);
        assert_eq!(grow.lane_offset(1, 10.0), Some(0.5));
        assert_eq!(grow.lane_offset(1, 40.0), Some(1.5));
        assert_eq!(grow.lane_offset(0, 25.0), Some(0.5));
        assert!((grow.count_at(25.0) - 1.5).abs() < 1e-12);
        let shrink = Side {
            n0: 3,
            n1: 2,
            t0: 10.0,
            t1: 40.0,
        };
        assert_eq!(shrink.lane_offset(2, 5.0), Some(2.5));
        assert_eq!(shrink.lane_offset(2, 40.0), Some(1.5));
        assert_eq!(shrink.lane_offset(2, 41.0), None);
        assert!(shrink.exists_over(2, 0.0, 40.0) && !shrink.exists_over(2, 30.0, 50.0));
    }
}
