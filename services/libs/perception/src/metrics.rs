//! Scores of probabilistic predictions: ROC AUC, Brier score, expected calibration error, and a
//! percentile helper for timings.

/// Area under the ROC curve (the probability that a random positive scores above a random
/// negative, ties counting one half). `None` without both classes.
pub fn roc_auc(scores: &[f32], labels: &[bool]) -> Option<f64> {
    let n = scores.len().min(labels.len());
    let pos = labels[..n].iter().filter(|&&b| b).count();
    let neg = n - pos;
    if pos == 0 || neg == 0 {
        return None;
    }
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&a, &b| scores[a].total_cmp(&scores[b]));
    // Sum of positive ranks with average ranks for ties (Mann-Whitney U).
    let mut rank_sum = 0.0f64;
    let mut i = 0;
    while i < n {
        let mut j = i;
        while j + 1 < n && scores[order[j + 1]] == scores[order[i]] {
            j += 1;
        }
        let avg = (i + j) as f64 / 2.0 + 1.0;
        for &k in &order[i..=j] {
            if labels[k] {
                rank_sum += avg;
            }
        }
        i = j + 1;
    }
    let u = rank_sum - (pos * (pos + 1)) as f64 / 2.0;
    Some(u / (pos as f64 * neg as f64))
}

/// Mean squared error of the probabilities. `None` for no data.
pub fn brier(probabilities: &[f32], labels: &[bool]) -> Option<f64> {
    let n = probabilities.len().min(labels.len());
    if n == 0 {
        return None;
    }
    let s: f64 = probabilities[..n]
        .iter()
        .zip(labels)
        .map(|(&p, &y)| {
            let d = p as f64 - if y { 1.0 } else { 0.0 };
            d * d
        })
        .sum();
    Some(s / n as f64)
}

/// Expected calibration error over `bins` equal-width probability bins: the sample-weighted mean
/// of |mean predicted - observed frequency| per bin. `None` for no data.
pub fn expected_calibration_error(
    probabilities: &[f32],
    labels: &[bool],
    bins: usize,
) -> Option<f64> {
    let n = probabilities.len().min(labels.len());
    if n == 0 || bins == 0 {
        return None;
    }
    let mut count = vec![0usize; bins];
    let mut p_sum = vec![0.0f64; bins];
    let mut y_sum = vec![0.0f64; bins];
    for (&p, &y) in probabilities[..n].iter().zip(labels) {
        let p = (p as f64).clamp(0.0, 1.0);
        let b = ((p * bins as f64) as usize).min(bins - 1);
        count[b] += 1;
        p_sum[b] += p;
        y_sum[b] += if y { 1.0 } else { 0.0 };
    }
    let mut ece = 0.0;
    for b in 0..bins {
        if count[b] > 0 {
            ece += (p_sum[b] - y_sum[b]).abs() / n as f64;
        }
    }
    Some(ece)
}

/// One bin of a reliability diagram.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct ReliabilityBin {
    pub lo: f64,
    pub hi: f64,
    pub count: usize,
    pub mean_probability: f64,
    pub frequency: f64,
}

/// Reliability diagram over `bins` equal-width bins (empty bins included, count 0).
pub fn reliability(probabilities: &[f32], labels: &[bool], bins: usize) -> Vec<ReliabilityBin> {
    let mut out: Vec<ReliabilityBin> = (0..bins)
        .map(|b| ReliabilityBin {
            lo: b as f64 / bins as f64,
            hi: (b + 1) as f64 / bins as f64,
            ..Default::default()
        })
        .collect();
    if bins == 0 {
        return out;
    }
    for (&p, &y) in probabilities.iter().zip(labels) {
        let p = (p as f64).clamp(0.0, 1.0);
        let b = ((p * bins as f64) as usize).min(bins - 1);
        out[b].count += 1;
        out[b].mean_probability += p;
        out[b].frequency += if y { 1.0 } else { 0.0 };
    }
    for b in out.iter_mut() {
        if b.count > 0 {
            b.mean_probability /= b.count as f64;
            b.frequency /= b.count as f64;
        }
    }
    out
}

/// The `q`-quantile (0..=1, nearest rank) of `values`; `None` when empty.
pub fn percentile(values: &[f64], q: f64) -> Option<f64> {
    if values.is_empty() {
        return None;
    }
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let idx = ((q.clamp(0.0, 1.0) * (v.len() - 1) as f64).round()) as usize;
    Some(v[idx])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn auc_known_values() {
        let labels = [false, false, true, true];
        assert_eq!(roc_auc(&[0.1, 0.2, 0.8, 0.9], &labels), Some(1.0));
        assert_eq!(roc_auc(&[0.9, 0.8, 0.2, 0.1], &labels), Some(0.0));
        assert_eq!(roc_auc(&[0.5; 4], &labels), Some(0.5));
        // One positive below one negative: 3 of 4 ordered pairs right.
        assert_eq!(roc_auc(&[0.1, 0.6, 0.5, 0.9], &labels), Some(0.75));
        assert_eq!(roc_auc(&[0.1, 0.2], &[true, true]), None);
    }

    #[test]
    fn brier_and_ece() {
        let labels = [true, false, true, false];
        assert_eq!(brier(&[1.0, 0.0, 1.0, 0.0], &labels), Some(0.0));
        assert!((brier(&[0.5; 4], &labels).unwrap_or(1.0) - 0.25).abs() < 1e-12);
        // All in one bin at 0.5 with half positives: perfectly calibrated.
        assert!(expected_calibration_error(&[0.5; 4], &labels, 10).unwrap_or(1.0) < 1e-12);
        // Confident and wrong: ECE 1.
        let e = expected_calibration_error(&[0.0, 1.0, 0.0, 1.0], &labels, 10).unwrap_or(0.0);
        assert!((e - 1.0).abs() < 1e-12);
        assert_eq!(brier(&[], &[]), None);
    }

    #[test]
    fn percentiles() {
        let v = [5.0, 1.0, 3.0, 2.0, 4.0];
        assert_eq!(percentile(&v, 0.5), Some(3.0));
        assert_eq!(percentile(&v, 1.0), Some(5.0));
        assert_eq!(percentile(&[], 0.5), None);
    }
}
