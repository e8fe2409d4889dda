//! Kruskal–Wallis H as `scipy.stats.kruskal` and Conover's post hoc test as scikit-posthocs'
//! `posthoc_conover` (raw, and `p_adjust="holm"`).
//!
//! The arithmetic follows theirs operation by operation, so the numbers agree to rounding even
//! where a statistic sits on the edge of its domain (groups that are each constant).
use serde::{Deserialize, Serialize};
use statrs::distribution::{ChiSquared, ContinuousCDF, StudentsT};

use crate::rank::{Ranks, average_ranks, numpy_sum};

/// Kruskal–Wallis H (tie-corrected) and its chi-square p-value with k − 1 degrees of freedom.
/// Both are `None` when every value is tied: H is then 0/0 (SciPy returns NaN, or ±inf when
/// its round-off leaves a non-zero numerator).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Kruskal {
    pub h: Option<f64>,
    pub p: Option<f64>,
}

/// Conover's test of one pair after Kruskal–Wallis: two-sided Student-t p-value, raw and
/// Holm-adjusted over all pairs. `None` where scikit-posthocs returns NaN: every value tied,
/// or every group a single value (no degrees of freedom left).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Conover {
    pub a: String,
    pub b: String,
    pub p: Option<f64>,
    pub p_holm: Option<f64>,
}

/// The pooled ranks of the groups and, per group, its size and rank sum.
struct Pooled {
    n: usize,
    ranks: Ranks,
    sizes: Vec<usize>,
    rank_sums: Vec<f64>,
}

fn pool(groups: &[&[f64]]) -> Pooled {
    let values: Vec<f64> = groups.iter().flat_map(|g| g.iter().copied()).collect();
    let ranks = average_ranks(&values);
    let mut rank_sums = Vec::with_capacity(groups.len());
    let mut start = 0;
    for g in groups {
        // Ranks are multiples of 0.5: any summation order is exact.
        rank_sums.push(ranks.ranks[start..start + g.len()].iter().sum());
        start += g.len();
    }
    Pooled {
        n: values.len(),
        ranks,
        sizes: groups.iter().map(|g| g.len()).collect(),
        rank_sums,
    }
}

/// `scipy.stats.kruskal(*groups)`; at least two non-empty groups (checked by the caller).
pub(crate) fn kruskal(groups: &[&[f64]]) -> Kruskal {
    let pooled = pool(groups);
    let n = pooled.n as f64;
    let ties = 1.0 - pooled.ranks.tie_term() / (n * n * n - n);
    if ties == 0.0 {
        return Kruskal { h: None, p: None };
    }
    // SciPy sums the groups' terms with Python's sum, left to right.
    let ssbn = pooled
        .rank_sums
        .iter()
        .zip(&pooled.sizes)
        .fold(0.0, |acc, (&r, &size)| acc + r * r / size as f64);
    let h = (12.0 / (n * (n + 1.0)) * ssbn - 3.0 * (n + 1.0)) / ties;
    let df = (groups.len() - 1) as f64;
    Kruskal {
        h: Some(h),
        p: Some(chi_square_sf(h, df)),
    }
}

/// `P(X ≥ x)` for a chi-square with `df` degrees of freedom, as `scipy.special.chdtrc`
/// (1 for x ≤ 0).
pub(crate) fn chi_square_sf(x: f64, df: f64) -> f64 {
    if x <= 0.0 {
        return 1.0;
    }
    ChiSquared::new(df)
        .expect("df >= 1 is a valid chi-square")
        .sf(x)
}

/// `posthoc_conover(groups)` for every pair (i < j in the given order), then Holm's step-down
/// adjustment over those pairs. At least two non-empty groups (checked by the caller).
pub(crate) fn conover(groups: &[&[f64]]) -> Vec<(usize, usize, Option<f64>, Option<f64>)> {
    let pooled = pool(groups);
    let k = groups.len();
    let n = pooled.n as f64;
    let tie_sum = pooled.ranks.tie_term();
    let x_ties = 1.0_f64.min(1.0 - tie_sum / (n.powi(3) - n));
    let terms: Vec<f64> = pooled
        .rank_sums
        .iter()
        .zip(&pooled.sizes)
        .map(|(&r, &size)| r * r / size as f64)
        .collect();
    let h = (12.0 / (n * (n + 1.0))) * numpy_sum(&terms) - 3.0 * (n + 1.0);
    let h_cor = h / x_ties;
    let s2 = if x_ties == 1.0 {
        n * (n + 1.0) / 12.0
    } else {
        let squares: f64 = pooled.ranks.ranks.iter().map(|r| r * r).sum();
        (1.0 / (n - 1.0)) * (squares - (n * ((n + 1.0).powi(2) / 4.0)))
    };
    let df = pooled.n - k;
    let d = (n - 1.0 - h_cor) / df as f64;
    let means: Vec<f64> = pooled
        .rank_sums
        .iter()
        .zip(&pooled.sizes)
        .map(|(&r, &size)| r / size as f64)
        .collect();
    let student = (df > 0).then(|| StudentsT::new(0.0, 1.0, df as f64).expect("df > 0"));
    let mut pairs = Vec::new();
    for i in 0..k {
        for j in i + 1..k {
            let diff = (means[i] - means[j]).abs();
            let b = 1.0 / pooled.sizes[i] as f64 + 1.0 / pooled.sizes[j] as f64;
            let t = diff / (s2 * b * d).sqrt();
            let p = match &student {
                Some(student) if !t.is_nan() => Some(2.0 * student_sf(student, t.abs())),
                _ => None,
            };
            pairs.push((i, j, p));
        }
    }
    let raw: Vec<Option<f64>> = pairs.iter().map(|&(_, _, p)| p).collect();
    let adjusted = holm(&raw);
    pairs
        .into_iter()
        .zip(adjusted)
        .map(|((i, j, p), p_holm)| (i, j, p, p_holm))
        .collect()
}

/// Student's t survival function, 0 at +inf (statrs's incomplete beta needs a finite x).
fn student_sf(student: &StudentsT, t: f64) -> f64 {
    if t.is_infinite() { 0.0 } else { student.sf(t) }
}

/// Holm's step-down adjustment as statsmodels' `multipletests(method="holm")`: sorted
/// ascending, the i-th smallest (0-based) times m − i, a running maximum, capped at 1. A
/// missing p-value sorts last and stays missing; it still counts in m, as NaN does there.
pub(crate) fn holm(p: &[Option<f64>]) -> Vec<Option<f64>> {
    let m = p.len();
    let mut order: Vec<usize> = (0..m).collect();
    order.sort_by(|&i, &j| match (p[i], p[j]) {
        (Some(a), Some(b)) => a.total_cmp(&b),
        (Some(_), None) => std::cmp::Ordering::Less,
        (None, Some(_)) => std::cmp::Ordering::Greater,
        (None, None) => std::cmp::Ordering::Equal,
    });
    let mut adjusted = vec![None; m];
    let mut running = 0.0_f64;
    for (rank, &i) in order.iter().enumerate() {
        let Some(value) = p[i] else { break };
        running = running.max(value * (m - rank) as f64);
        adjusted[i] = Some(running.min(1.0));
    }
    adjusted
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn holm_multiplies_by_the_remaining_count_and_keeps_the_order() {
        let adjusted = holm(&[Some(0.01), Some(0.04), Some(0.03), None]);
        assert_eq!(adjusted, vec![Some(0.04), Some(0.09), Some(0.09), None]);
        assert_eq!(holm(&[Some(0.6), Some(0.5)]), vec![Some(1.0), Some(1.0)]);
    }

    #[test]
    fn kruskal_of_separated_groups_is_large_and_of_tied_data_missing() {
        let a = [1.0, 2.0, 3.0];
        let b = [4.0, 5.0, 6.0];
        let c = [7.0, 8.0, 9.0];
        let k = kruskal(&[&a, &b, &c]);
        // H = 12/(9·10)·(6² + 15² + 24²)/3 − 30 = 7.2; chi-square(2) sf = exp(−3.6).
        assert!((k.h.unwrap() - 7.2).abs() < 1e-12);
        assert!((k.p.unwrap() - (-3.6_f64).exp()).abs() < 1e-12);
        let tied = [2.0, 2.0];
        assert_eq!(
            kruskal(&[&tied, &tied, &tied]),
            Kruskal { h: None, p: None }
        );
    }

    #[test]
    fn conover_without_degrees_of_freedom_is_missing() {
        let pairs = conover(&[&[1.0], &[2.0], &[3.0]]);
        assert_eq!(pairs.len(), 3);
        assert!(pairs.iter().all(|&(_, _, p, q)| p.is_none() && q.is_none()));
    }
}
