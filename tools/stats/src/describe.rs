//! Per-method summary: n, mean, Student-t 95 % confidence interval, median.
use serde::{Deserialize, Serialize};
use statrs::distribution::{Continuous, ContinuousCDF, StudentsT};

use crate::rank::numpy_sum;

/// A sample's summary. For an empty sample `n` is 0 and the numbers are NaN (`null` in JSON).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    pub n: usize,
    pub mean: f64,
    /// `mean ± t(0.975, n − 1) · s / √n` with `s` the sample standard deviation (n − 1 in the
    /// denominator); `[mean, mean]` for a single value, where `s` is undefined.
    pub ci95: [f64; 2],
    pub median: f64,
}

/// Summarizes a sample as `np.mean`, `np.std(ddof=1)`, `scipy.stats.t.ppf` and `np.median` do.
pub fn describe(values: &[f64]) -> Summary {
    let n = values.len();
    if n == 0 {
        return Summary {
            n,
            mean: f64::NAN,
            ci95: [f64::NAN; 2],
            median: f64::NAN,
        };
    }
    let mean = numpy_sum(values) / n as f64;
    let half_width = if n == 1 {
        0.0
    } else {
        let squares: Vec<f64> = values.iter().map(|&x| (x - mean) * (x - mean)).collect();
        let sd = (numpy_sum(&squares) / (n - 1) as f64).sqrt();
        t_quantile_975(n - 1) * sd / (n as f64).sqrt()
    };
    Summary {
        n,
        mean,
        ci95: [mean - half_width, mean + half_width],
        median: median(values),
    }
}

/// The median as `np.median` takes it (the mean of the middle two of an even sample); NaN for
/// an empty one.
pub fn median(values: &[f64]) -> f64 {
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    let mid = sorted.len() / 2;
    match sorted.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => sorted[mid],
        _ => (sorted[mid - 1] + sorted[mid]) / 2.0,
    }
}

/// The 0.975 quantile of Student's t with `df` degrees of freedom. statrs's inverse drifts for
/// large `df` (7e-6 off SciPy's at df = 100 000); two Newton steps on its CDF bring the
/// quantile to the precision of the CDF (within 1e-10 of SciPy's for df from 1 to 100 000).
fn t_quantile_975(df: usize) -> f64 {
    let t = StudentsT::new(0.0, 1.0, df as f64).expect("df >= 1 is a valid Student t");
    let mut x = t.inverse_cdf(0.975);
    for _ in 0..2 {
        let step = (t.sf(x) - 0.025) / t.pdf(x);
        x += step;
    }
    x
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_interval_of_a_known_sample_uses_students_t() {
        // t(0.975, 4) = 2.7764451051977987; s = sqrt(2.5).
        let s = describe(&[1.0, 2.0, 3.0, 4.0, 5.0]);
        assert_eq!(s.n, 5);
        assert_eq!(s.mean, 3.0);
        assert_eq!(s.median, 3.0);
        let half = 2.776_445_105_197_798_7 * 2.5_f64.sqrt() / 5.0_f64.sqrt();
        assert!((s.ci95[0] - (3.0 - half)).abs() < 1e-12, "{:?}", s.ci95);
        assert!((s.ci95[1] - (3.0 + half)).abs() < 1e-12, "{:?}", s.ci95);
    }

    #[test]
    fn one_value_has_a_point_interval_and_none_has_nan() {
        let s = describe(&[4.5]);
        assert_eq!(s.ci95, [4.5, 4.5]);
        assert_eq!(s.median, 4.5);
        let s = describe(&[]);
        assert_eq!(s.n, 0);
        assert!(s.mean.is_nan() && s.median.is_nan());
    }

    #[test]
    fn the_median_of_an_even_sample_is_the_mean_of_the_middle_two() {
        assert_eq!(describe(&[8.0, -3.0, 1.0, 2.0]).median, 1.5);
    }
}
