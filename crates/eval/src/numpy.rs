//! Floating-point reductions in the exact order numpy uses, so that our scalar metrics equal
//! the reference code's to the last digit.

/// `np.mean(values)` for a 1-D float64 array: numpy's pairwise summation (blocks of 128, eight
/// interleaved accumulators inside a block), then one division by the length.
///
/// Returns NaN for an empty slice, as numpy does.
pub fn mean(values: &[f64]) -> f64 {
    pairwise_sum(values) / values.len() as f64
}

/// numpy's `pairwise_sum` for contiguous float64 data (`numpy/core/src/umath/loops_utils.h`).
pub fn pairwise_sum(a: &[f64]) -> f64 {
    let n = a.len();
    if n < 8 {
        // numpy starts from -0.0 so that a sum of negative zeros stays negative.
        let mut res = -0.0;
        for &x in a {
            res += x;
        }
        res
    } else if n <= 128 {
        let mut r = [0.0f64; 8];
        r.copy_from_slice(&a[..8]);
        let whole = n - n % 8;
        let mut i = 8;
        while i < whole {
            for j in 0..8 {
                r[j] += a[i + j];
            }
            i += 8;
        }
        let mut res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
        for &x in &a[whole..] {
            res += x;
        }
        res
    } else {
        let mut n2 = n / 2;
        n2 -= n2 % 8;
        pairwise_sum(&a[..n2]) + pairwise_sum(&a[n2..])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn small_sums_are_sequential() {
        assert_eq!(pairwise_sum(&[]), 0.0);
        assert_eq!(pairwise_sum(&[1.0, 2.0, 3.0]), 6.0);
        assert!(mean(&[]).is_nan());
    }

    #[test]
    fn ten_values_use_eight_accumulators() {
        let v: Vec<f64> = (1..=10).map(|i| i as f64 / 10.0).collect();
        let numpy_order =
            ((v[0] + v[1]) + (v[2] + v[3])) + ((v[4] + v[5]) + (v[6] + v[7])) + v[8] + v[9];
        assert_eq!(pairwise_sum(&v).to_bits(), numpy_order.to_bits());
    }

    #[test]
    fn long_arrays_split_in_halves() {
        let v: Vec<f64> = (0..1000).map(|i| (i as f64).sin()).collect();
        let left = pairwise_sum(&v[..496]);
        let right = pairwise_sum(&v[496..]);
        assert_eq!(pairwise_sum(&v), left + right);
    }
}
