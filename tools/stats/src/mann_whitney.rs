//! Mann–Whitney U as `scipy.stats.mannwhitneyu(a, b)` with its defaults (`method="auto"`,
//! `use_continuity=True`).
//!
//! SciPy's automatic choice: the exact null distribution of U when one sample has at most 8
//! values and no value is tied (anywhere in the pooled sample); otherwise the normal
//! approximation with the tie-corrected variance and a continuity correction of 0.5 towards
//! the mean. The exact distribution is not corrected for ties, which is why SciPy leaves it
//! for tied data.
use serde::{Deserialize, Serialize};
use statrs::distribution::{ContinuousCDF, Normal};

use crate::rank::average_ranks;

/// One pair's test: `u` is the U statistic of `a` (the number of (a, b) pairs with a > b, ties
/// counting one half).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MannWhitney {
    pub a: String,
    pub b: String,
    pub u: f64,
    /// Alternative "a is stochastically greater than b".
    pub p_greater: f64,
    pub p_two_sided: f64,
    /// Whether the exact distribution gave the p-values (else the normal approximation).
    #[serde(skip)]
    pub exact: bool,
}

/// U of `x` and both p-values. The samples must be non-empty and finite (checked by the
/// callers).
pub(crate) fn mann_whitney(x: &[f64], y: &[f64]) -> (f64, f64, f64, bool) {
    let (n1, n2) = (x.len(), y.len());
    let pooled: Vec<f64> = x.iter().chain(y).copied().collect();
    let ranks = average_ranks(&pooled);
    let r1: f64 = ranks.ranks[..n1].iter().sum();
    let u1 = r1 - (n1 * (n1 + 1)) as f64 / 2.0;
    let u2 = (n1 * n2) as f64 - u1;
    let exact = (n1 <= 8 || n2 <= 8) && !ranks.has_ties();
    let (p_greater, p_two_sided) = if exact {
        let dist = ExactU::new(n1, n2);
        // Without ties U is an integer.
        let sf = |u: f64| dist.sf(u as usize);
        (sf(u1), (2.0 * sf(u1.max(u2))).min(1.0))
    } else {
        let tie_term = ranks.tie_term();
        let p = |u: f64| asymptotic_sf(u, n1, n2, tie_term);
        (p(u1).min(1.0), (2.0 * p(u1.max(u2))).min(1.0))
    };
    (u1, p_greater, p_two_sided, exact)
}

/// `P(U ≥ u)` from the normal approximation, with the continuity correction.
fn asymptotic_sf(u: f64, n1: usize, n2: usize, tie_term: f64) -> f64 {
    let (n1, n2) = (n1 as f64, n2 as f64);
    let n = n1 + n2;
    let s = (n1 * n2 / 12.0 * ((n + 1.0) - tie_term / (n * (n - 1.0)))).sqrt();
    if s == 0.0 {
        // Every value tied: U is its mean, the corrected numerator is -0.5 and z = -inf.
        return 1.0;
    }
    let z = (u - n1 * n2 / 2.0 - 0.5) / s;
    Normal::standard().sf(z)
}

/// The exact null distribution of U for sample sizes `n1`, `n2`: the coefficients of the
/// Gaussian binomial `[n1 + n2 choose n1]_q`, each the number of orderings with that U.
struct ExactU {
    /// `P(U ≤ u)·total` for u = 0 ..= n1·n2, exact integers while they fit an f64 mantissa.
    cumulative: Vec<f64>,
    total: f64,
}

impl ExactU {
    fn new(n1: usize, n2: usize) -> Self {
        let (small, large) = (n1.min(n2), n1.max(n2));
        let counts = gaussian_binomial(small, large);
        let total: f64 = counts.iter().sum();
        let mut cumulative = Vec::with_capacity(counts.len());
        let mut acc = 0.0;
        for c in counts {
            acc += c;
            cumulative.push(acc);
        }
        ExactU { cumulative, total }
    }

    /// `P(U ≥ u)`; by symmetry `P(U ≤ n1·n2 − u)`.
    fn sf(&self, u: usize) -> f64 {
        let max = self.cumulative.len() - 1;
        if u == 0 {
            return 1.0;
        }
        let mirrored = max - u.min(max);
        if u > mirrored {
            self.cumulative[mirrored] / self.total
        } else {
            (self.total - self.cumulative[u - 1]) / self.total
        }
    }
}

/// Coefficients of `Π_{i=1..k} (1 − q^{m+i}) / (1 − q^i)`, built factor by factor so that
/// every intermediate is itself a Gaussian binomial (non-negative, at most the final total).
/// Integers in i128 when the total fits (k ≤ 8 covers m up to about 200 000), else f64.
fn gaussian_binomial(k: usize, m: usize) -> Vec<f64> {
    // The last factor's multiplication reaches degree k·m + k before its division.
    let len = k * m + k + 1;
    let total_estimate = (1..=k).fold(1.0_f64, |acc, i| acc * (m + i) as f64 / i as f64);
    if total_estimate < 1e37 {
        let mut c = vec![0_i128; len];
        c[0] = 1;
        multiply_factors(&mut c, k, m);
        c.into_iter().take(k * m + 1).map(|x| x as f64).collect()
    } else {
        let mut c = vec![0.0_f64; len];
        c[0] = 1.0;
        multiply_factors(&mut c, k, m);
        c.truncate(k * m + 1);
        c
    }
}

fn multiply_factors<T>(c: &mut [T], k: usize, m: usize)
where
    T: Copy + std::ops::Add<Output = T> + std::ops::Sub<Output = T>,
{
    for i in 1..=k {
        // The product so far has degree (i − 1)·m; times (1 − q^{m+i}), then divided by
        // (1 − q^i), leaves degree i·m.
        let top = (i - 1) * m;
        for d in (0..=top).rev() {
            c[d + m + i] = c[d + m + i] - c[d];
        }
        for d in i..=(i * m + i) {
            c[d] = c[d] + c[d - i];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_exact_distribution_counts_every_ordering() {
        // n1 = 2, n2 = 3: C(5, 2) = 10 orderings; U = 0 and U = 1 once each, 2 twice, ...
        assert_eq!(
            gaussian_binomial(2, 3),
            vec![1.0, 1.0, 2.0, 2.0, 2.0, 1.0, 1.0]
        );
        let c = gaussian_binomial(8, 40);
        assert_eq!(c.len(), 321);
        assert_eq!(c.iter().sum::<f64>(), 377_348_994.0); // C(48, 8)
        assert!(c.iter().all(|&x| x >= 1.0));
    }

    #[test]
    fn scipys_documented_example_is_reproduced() {
        // The mannwhitneyu docstring: U = 17, exact two-sided p = 1/9; the one-sided p of
        // "females less than males" is P(U <= 3) = 7/126.
        let males = [19.0, 22.0, 16.0, 29.0, 24.0];
        let females = [20.0, 11.0, 17.0, 12.0];
        let (u, p_greater, p_two_sided, exact) = mann_whitney(&males, &females);
        assert_eq!(u, 17.0);
        assert!(exact);
        assert!((p_two_sided - 1.0 / 9.0).abs() < 1e-15);
        assert!((p_greater - 7.0 / 126.0).abs() < 1e-15);
        let (u, p_greater, _, _) = mann_whitney(&females, &males);
        assert_eq!(u, 3.0);
        assert!((p_greater - 122.0 / 126.0).abs() < 1e-15);
    }

    #[test]
    fn all_values_tied_give_p_one() {
        let (u, p_greater, p_two, exact) = mann_whitney(&[2.0, 2.0], &[2.0, 2.0, 2.0]);
        assert_eq!(u, 3.0);
        assert!(!exact);
        assert_eq!((p_greater, p_two), (1.0, 1.0));
    }
}
