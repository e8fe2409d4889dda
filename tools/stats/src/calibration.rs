//! Calibration of predicted probabilities against outcomes: the reliability table (predicted
//! vs observed frequency per equal-width bin), the expected calibration error (ECE, the
//! count-weighted mean gap between a bin's mean prediction and its observed frequency), the
//! Brier score and the log loss.

use serde::Serialize;

/// One bin of a reliability table.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct ReliabilityBin {
    /// The bin's prediction range `[lo, hi)` (the last bin includes 1).
    pub lo: f64,
    pub hi: f64,
    /// Predictions that fell into it.
    pub count: u64,
    /// Their mean.
    pub mean_predicted: f64,
    /// The share of them whose outcome was true.
    pub observed: f64,
}

/// Predictions and outcomes, summarised.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Calibration {
    /// Predictions.
    pub count: u64,
    /// Mean prediction and observed frequency over all of them.
    pub mean_predicted: f64,
    pub observed: f64,
    /// Expected calibration error over the non-empty bins.
    pub ece: f64,
    /// Mean squared error of the predictions.
    pub brier: f64,
    /// Mean negative log-likelihood, predictions clamped to `[1e-6, 1 - 1e-6]`.
    pub log_loss: f64,
    /// Non-empty bins, in order.
    pub bins: Vec<ReliabilityBin>,
}

/// Accumulates (prediction, outcome) pairs into `bins` equal-width bins over [0, 1].
#[derive(Clone, Debug)]
pub struct CalibrationBuilder {
    sums: Vec<(u64, f64, u64)>,
    brier: f64,
    log_loss: f64,
}

impl CalibrationBuilder {
    /// `bins` is at least 1.
    pub fn new(bins: usize) -> CalibrationBuilder {
        CalibrationBuilder {
            sums: vec![(0, 0.0, 0); bins.max(1)],
            brier: 0.0,
            log_loss: 0.0,
        }
    }

    /// Adds one prediction; a prediction outside [0, 1] is clamped, NaN counts as 0.5.
    pub fn add(&mut self, predicted: f64, outcome: bool) {
        let p = if predicted.is_nan() {
            0.5
        } else {
            predicted.clamp(0.0, 1.0)
        };
        let n = self.sums.len();
        let bin = ((p * n as f64) as usize).min(n - 1);
        let slot = &mut self.sums[bin];
        slot.0 += 1;
        slot.1 += p;
        slot.2 += u64::from(outcome);
        let y = if outcome { 1.0 } else { 0.0 };
        self.brier += (p - y).powi(2);
        let q = p.clamp(1e-6, 1.0 - 1e-6);
        self.log_loss -= if outcome { q.ln() } else { (1.0 - q).ln() };
    }

    /// The summary (all zeros without predictions).
    pub fn finish(&self) -> Calibration {
        let n = self.sums.len() as f64;
        let count: u64 = self.sums.iter().map(|s| s.0).sum();
        let total = count.max(1) as f64;
        let mut bins = Vec::new();
        let mut ece = 0.0;
        for (k, &(c, sum, hits)) in self.sums.iter().enumerate() {
            if c == 0 {
                continue;
            }
            let mean_predicted = sum / c as f64;
            let observed = hits as f64 / c as f64;
            ece += c as f64 / total * (mean_predicted - observed).abs();
            bins.push(ReliabilityBin {
                lo: k as f64 / n,
                hi: (k + 1) as f64 / n,
                count: c,
                mean_predicted,
                observed,
            });
        }
        Calibration {
            count,
            mean_predicted: self.sums.iter().map(|s| s.1).sum::<f64>() / total,
            observed: self.sums.iter().map(|s| s.2).sum::<u64>() as f64 / total,
            ece,
            brier: self.brier / total,
            log_loss: self.log_loss / total,
            bins,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_known_table() {
        let mut b = CalibrationBuilder::new(10);
        // Bin [0.2, 0.3): four predictions of 0.25, one hit; bin [0.9, 1]: two of 1.0, two hits.
        for outcome in [true, false, false, false] {
            b.add(0.25, outcome);
        }
        b.add(1.0, true);
        b.add(1.0, true);
        let c = b.finish();
        assert_eq!(c.count, 6);
        assert_eq!(c.bins.len(), 2);
        assert_eq!(c.bins[0].count, 4);
        assert!((c.bins[0].observed - 0.25).abs() < 1e-12);
        assert_eq!(c.bins[1].lo, 0.9);
        // Both bins are calibrated.
        assert!(c.ece.abs() < 1e-12);
        // Brier: (0.75^2 + 3 * 0.25^2) / 6.
        assert!((c.brier - (0.5625 + 3.0 * 0.0625) / 6.0).abs() < 1e-12);
        assert!((c.observed - 0.5).abs() < 1e-12);
    }

    #[test]
    fn an_overconfident_predictor_has_its_gap_as_ece() {
        let mut b = CalibrationBuilder::new(10);
        for k in 0..10 {
            b.add(0.95, k < 5);
        }
        let c = b.finish();
        assert!((c.ece - 0.45).abs() < 1e-12, "{}", c.ece);
        assert_eq!(CalibrationBuilder::new(0).finish().count, 0);
    }
}
