//! Average ranks with their tie groups, and the summation order NumPy uses.

/// Ranks of a sample (1-based; tied values share the mean of their positions) and the sizes of
/// its tie groups (every distinct value once, untied values included as groups of one).
pub(crate) struct Ranks {
    pub ranks: Vec<f64>,
    pub tie_sizes: Vec<usize>,
}

impl Ranks {
    /// `Σ (t³ − t)` over the tie groups, the term every tie correction uses.
    pub fn tie_term(&self) -> f64 {
        self.tie_sizes
            .iter()
            .map(|&t| {
                let t = t as f64;
                t * t * t - t
            })
            .sum()
    }

    /// Whether any two values are equal.
    pub fn has_ties(&self) -> bool {
        self.tie_sizes.iter().any(|&t| t > 1)
    }
}

/// Average ranks of finite values. Values compare numerically, so `-0.0` and `0.0` tie, as
/// they do in SciPy's `rankdata`.
pub(crate) fn average_ranks(values: &[f64]) -> Ranks {
    let mut order: Vec<usize> = (0..values.len()).collect();
    order.sort_by(|&i, &j| values[i].total_cmp(&values[j]).then(i.cmp(&j)));
    // total_cmp puts -0.0 before 0.0; equality below is numeric, so they still share a group.
    let mut ranks = vec![0.0; values.len()];
    let mut tie_sizes = Vec::new();
    let mut start = 0;
    while start < order.len() {
        let mut end = start + 1;
        while end < order.len() && values[order[end]] == values[order[start]] {
            end += 1;
        }
        // Positions start+1 ..= end share their mean; a multiple of 0.5, so exact.
        let rank = (start + 1 + end) as f64 / 2.0;
        for &i in &order[start..end] {
            ranks[i] = rank;
        }
        tie_sizes.push(end - start);
        start = end;
    }
    Ranks { ranks, tie_sizes }
}

/// The sum NumPy's `np.sum` computes for a contiguous array (pairwise, eight accumulators per
/// block of up to 128), so that statistics built from inexact sums round as SciPy's do.
pub(crate) fn numpy_sum(values: &[f64]) -> f64 {
    const BLOCK: usize = 128;
    let n = values.len();
    if n < 8 {
        values.iter().fold(0.0, |acc, &x| acc + x)
    } else if n <= BLOCK {
        let mut r = [0.0; 8];
        r.copy_from_slice(&values[..8]);
        let whole = n - n % 8;
        for chunk in values[8..whole].chunks_exact(8) {
            for (acc, &x) in r.iter_mut().zip(chunk) {
                *acc += x;
            }
        }
        let mut res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
        for &x in &values[whole..] {
            res += x;
        }
        res
    } else {
        let mut half = n / 2;
        half -= half % 8;
        numpy_sum(&values[..half]) + numpy_sum(&values[half..])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tied_values_share_the_mean_of_their_positions() {
        let r = average_ranks(&[3.0, 2.0, 1.0, 2.0, 2.0, 2.0, 1.0]);
        assert_eq!(r.ranks, vec![7.0, 4.5, 1.5, 4.5, 4.5, 4.5, 1.5]);
        let mut sizes = r.tie_sizes.clone();
        sizes.sort_unstable();
        assert_eq!(sizes, vec![1, 2, 4]);
        assert_eq!(r.tie_term(), 6.0 + 60.0);
        assert!(r.has_ties());
    }

    #[test]
    fn negative_and_positive_zero_tie() {
        let r = average_ranks(&[0.0, -0.0, 1.0]);
        assert_eq!(r.ranks, vec![1.5, 1.5, 3.0]);
    }

    #[test]
    fn numpy_sum_equals_the_exact_sum_on_exact_values_and_is_close_otherwise() {
        let halves: Vec<f64> = (0..1000).map(|i| f64::from(i) * 0.5).collect();
        assert_eq!(numpy_sum(&halves), 249_750.0);
        let tenths: Vec<f64> = (0..300).map(|i| f64::from(i % 7) * 0.1).collect();
        let naive: f64 = tenths.iter().sum();
        assert!((numpy_sum(&tenths) - naive).abs() < 1e-10);
        assert_eq!(numpy_sum(&[]), 0.0);
    }
}
