//! Paired tests: the Wilcoxon signed-rank test as `scipy.stats.wilcoxon(a, b)` with its
//! defaults, and Friedman's test as `scipy.stats.friedmanchisquare`.
//!
//! SciPy's defaults for `wilcoxon`: zero differences are dropped (`zero_method="wilcox"`), no
//! continuity correction, two-sided, and `method="auto"`, which picks
//! - the exact null distribution of the signed-rank sum when there are at most 50 pairs, no
//!   zero difference and no tie among the |differences|;
//! - otherwise, with at most 13 pairs, the exact permutation distribution (every one of the 2ⁿ
//!   sign flips, zeros included, which flip to themselves);
//! - otherwise the normal approximation with the tie-corrected variance.
use serde::{Deserialize, Serialize};
use statrs::distribution::{ContinuousCDF, Normal};

use crate::kruskal::chi_square_sf;
use crate::rank::average_ranks;

/// How a Wilcoxon p-value was computed (SciPy's automatic choice).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WilcoxonMethod {
    Exact,
    Permutation,
    Asymptotic,
}

/// One pair's signed-rank test on the differences `a − b` of its scenes. `statistic` is SciPy's
/// two-sided statistic, `min(R+, R−)`; `r_plus` the rank sum of the positive differences
/// (a above b). `p` is `None` where SciPy returns NaN: every difference zero with more than
/// 13 scenes (with 13 or fewer SciPy's permutation test gives 1).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Wilcoxon {
    pub a: String,
    pub b: String,
    pub statistic: f64,
    pub r_plus: f64,
    pub p: Option<f64>,
    pub method: WilcoxonMethod,
}

/// Friedman's chi-square (tie-corrected) over the scenes as blocks; `None` when every scene's
/// values are all tied (0/0; SciPy returns NaN or ±inf from round-off).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Friedman {
    pub statistic: Option<f64>,
    pub p: Option<f64>,
}

/// Why SciPy refuses a signed-rank test: one scene whose difference is zero (its permutation
/// test needs two or more observations).
#[derive(Debug, PartialEq)]
pub(crate) struct SingleZeroDifference;

/// `(statistic, r_plus, p, method)` of `scipy.stats.wilcoxon(x, y)`; equal, non-zero lengths
/// (checked by the caller).
pub(crate) fn wilcoxon(
    x: &[f64],
    y: &[f64],
) -> Result<(f64, f64, Option<f64>, WilcoxonMethod), SingleZeroDifference> {
    let n = x.len();
    let diffs: Vec<f64> = x.iter().zip(y).map(|(a, b)| a - b).collect();
    let nonzero: Vec<f64> = diffs.iter().copied().filter(|&d| d != 0.0).collect();
    let n_zero = n - nonzero.len();
    let abs: Vec<f64> = nonzero.iter().map(|d| d.abs()).collect();
    let ranks = average_ranks(&abs);
    let r_plus: f64 = nonzero
        .iter()
        .zip(&ranks.ranks)
        .filter(|(d, _)| **d > 0.0)
        // Not `.sum()`: an empty f64 sum is -0.0.
        .fold(0.0, |acc, (_, r)| acc + r);
    let count = nonzero.len() as f64;
    let r_minus = count * (count + 1.0) / 2.0 - r_plus;
    let statistic = r_plus.min(r_minus);
    let method = if n > 50 {
        WilcoxonMethod::Asymptotic
    } else if !ranks.has_ties() && n_zero == 0 {
        WilcoxonMethod::Exact
    } else if n <= 13 {
        WilcoxonMethod::Permutation
    } else {
        WilcoxonMethod::Asymptotic
    };
    let p = match method {
        WilcoxonMethod::Exact | WilcoxonMethod::Permutation => {
            if n < 2 && method == WilcoxonMethod::Permutation {
                return Err(SingleZeroDifference);
            }
            // Twice the ranks are integers: the null distribution of 2·R+ over all sign flips.
            let doubled: Vec<usize> = ranks.ranks.iter().map(|r| (2.0 * r) as usize).collect();
            Some(sign_flip_p(&doubled, (2.0 * r_plus) as usize))
        }
        WilcoxonMethod::Asymptotic => {
            let mean = count * (count + 1.0) * 0.25;
            let var = count * (count + 1.0) * (2.0 * count + 1.0);
            let se = ((var - ranks.tie_term() / 2.0) / 24.0).sqrt();
            let z = (r_plus - mean) / se;
            (!z.is_nan()).then(|| 2.0 * Normal::standard().sf(z.abs()))
        }
    };
    Ok((statistic, r_plus, p, method))
}

/// Two-sided p-value `2·min(P(S ≤ s), P(S ≥ s))`, capped at 1, where S is the sum of a random
/// subset of `weights` (each in or out with probability ½) and `s` the observed sum.
fn sign_flip_p(weights: &[usize], observed: usize) -> f64 {
    let total: usize = weights.iter().sum();
    // counts[s] / 2ⁿ = P(S = s); at most 2⁵⁰ orderings, so f64 counts stay exact.
    let mut counts = vec![0.0_f64; total + 1];
    counts[0] = 1.0;
    let mut reach = 0;
    for &w in weights {
        for s in (0..=reach).rev() {
            counts[s + w] += counts[s];
        }
        reach += w;
    }
    let all: f64 = counts.iter().sum();
    let le: f64 = counts[..=observed.min(total)].iter().sum();
    let ge: f64 = counts[observed.min(total)..].iter().sum();
    (2.0 * le.min(ge) / all).min(1.0)
}

/// `scipy.stats.friedmanchisquare(*groups)`: at least three groups of the same non-zero length
/// (checked by the caller).
pub(crate) fn friedman(groups: &[&[f64]]) -> Friedman {
    let k = groups.len();
    let n = groups[0].len();
    let mut rank_sums = vec![0.0; k];
    let mut ties = 0.0;
    for scene in 0..n {
        let block: Vec<f64> = groups.iter().map(|g| g[scene]).collect();
        let ranks = average_ranks(&block);
        for (sum, r) in rank_sums.iter_mut().zip(&ranks.ranks) {
            *sum += r;
        }
        ties += ranks
            .tie_sizes
            .iter()
            .map(|&t| {
                let t = t as f64;
                t * (t * t - 1.0)
            })
            .sum::<f64>();
    }
    let (kf, nf) = (k as f64, n as f64);
    let c = 1.0 - ties / (kf * (kf * kf - 1.0) * nf);
    if c == 0.0 {
        return Friedman {
            statistic: None,
            p: None,
        };
    }
    let ssbn: f64 = rank_sums.iter().map(|r| r * r).sum();
    let statistic = (12.0 / (kf * nf * (kf + 1.0)) * ssbn - 3.0 * nf * (kf + 1.0)) / c;
    Friedman {
        statistic: Some(statistic),
        p: Some(chi_square_sf(statistic, kf - 1.0)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_exact_test_of_all_positive_differences_is_two_over_two_to_the_n() {
        let x = [2.0, 3.0, 5.0, 8.0];
        let y = [1.0, 1.0, 1.0, 1.0];
        let (statistic, r_plus, p, method) = wilcoxon(&x, &y).unwrap();
        assert_eq!(
            (statistic, r_plus, method),
            (0.0, 10.0, WilcoxonMethod::Exact)
        );
        assert_eq!(p, Some(2.0 / 16.0));
    }

    #[test]
    fn zero_differences_are_dropped_and_flip_to_themselves() {
        // Differences 1, 0, 1: a permutation test over 2³ flips; R+ = 3 of ranks 1.5, 1.5.
        let (statistic, r_plus, p, method) = wilcoxon(&[1.0, 0.0, 1.0], &[0.0, 0.0, 0.0]).unwrap();
        assert_eq!(method, WilcoxonMethod::Permutation);
        assert_eq!((statistic, r_plus), (0.0, 3.0));
        assert_eq!(p, Some(0.5));
        assert_eq!(
            wilcoxon(&[4.0, 4.0], &[4.0, 4.0]).unwrap().2,
            Some(1.0),
            "all zero, few scenes"
        );
        let zeros = [0.0; 20];
        assert_eq!(wilcoxon(&zeros, &zeros).unwrap().2, None, "all zero, many");
        assert_eq!(wilcoxon(&[1.0], &[1.0]), Err(SingleZeroDifference));
    }

    #[test]
    fn friedman_of_a_consistent_ordering_is_its_maximum() {
        // Every scene ranks the methods 1, 2, 3: statistic n·(k − 1) = 8.
        let a = [1.0, 2.0, 3.0, 4.0];
        let b = [2.0, 3.0, 4.0, 5.0];
        let c = [3.0, 4.0, 5.0, 6.0];
        let f = friedman(&[&a, &b, &c]);
        assert!((f.statistic.unwrap() - 8.0).abs() < 1e-12);
        assert!((f.p.unwrap() - (-4.0_f64).exp()).abs() < 1e-12);
        let t = [1.0, 1.0];
        assert_eq!(friedman(&[&t, &t, &t]).statistic, None);
    }
}
