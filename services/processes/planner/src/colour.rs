//! Whether a hypothesis is fully red, from what the camera saw of it and how occluded it is
//! (the paper's attribute observation model, Sec. III-A after [52]: "the probability of
//! observing an object's attributes depends on how occluded it is").
//!
//! A hypothesis *looks red* when at least the planner's `red_fraction` of its visible points is
//! red. An object that is not fully red (a red brick fused to a blue one, say) looks red only
//! when its non-red part is hidden, which is likelier the more of it is occluded: with `occ` the
//! occluded share of its border, `P(looks red | not fully red, occ) = hidden_part_slope * occ`.
//! A fully red object looks red with probability `seen_red_when_fully_red`. Bayes' rule with
//! the prior `prior_fully_red` (over objects that show red) gives `P(fully red | looks, occ)`.
//!
//! The model is consistent under uncovering: if a not fully red object that looked red at
//! occlusion `occ` is uncovered to `occ' < occ`, its non-red part stays hidden with probability
//! `occ' / occ` (its threshold is uniform in `[0, occ]`), so the posterior after it still looks
//! red is the same formula at `occ'`. The POMDP uses exactly that to value uncovering.

use serde::{Deserialize, Serialize};

/// The attribute observation model.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ColourModel {
    /// Prior probability that an object showing red is fully red. The simulated search scenes
    /// hold 2-4 fully red objects, 1-2 small hidden fully red bricks and 1-3 partly red
    /// compounds: about 4.5 of 6.5 objects with red are fully red.
    pub prior_fully_red: f64,
    /// Probability that a fully red object looks red (the red test misses shaded or noisy
    /// points).
    pub seen_red_when_fully_red: f64,
    /// `P(looks red | not fully red, occlusion) = hidden_part_slope * occlusion`.
    pub hidden_part_slope: f64,
}

impl Default for ColourModel {
    fn default() -> Self {
        ColourModel {
            prior_fully_red: 0.7,
            seen_red_when_fully_red: 0.98,
            hidden_part_slope: 1.0,
        }
    }
}

/// A colour model outside its domain.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("colour model: {field} = {value} is outside [0, 1] or not finite")]
pub struct ColourModelError {
    /// The field.
    pub field: &'static str,
    /// Its value.
    pub value: f64,
}

impl ColourModel {
    /// Every probability in [0, 1].
    pub fn validate(&self) -> Result<(), ColourModelError> {
        for (field, value) in [
            ("prior_fully_red", self.prior_fully_red),
            ("seen_red_when_fully_red", self.seen_red_when_fully_red),
            ("hidden_part_slope", self.hidden_part_slope),
        ] {
            if !(value.is_finite() && (0.0..=1.0).contains(&value)) {
                return Err(ColourModelError { field, value });
            }
        }
        Ok(())
    }

    /// `P(fully red | looks red or not, occlusion)`; occlusion is clamped to [0, 1] (NaN counts
    /// as fully occluded).
    pub fn p_fully_red(&self, looks_red: bool, occlusion: f64) -> f64 {
        let occ = if occlusion.is_nan() {
            1.0
        } else {
            occlusion.clamp(0.0, 1.0)
        };
        let prior = self.prior_fully_red;
        let hit = self.seen_red_when_fully_red;
        let false_alarm = self.hidden_part_slope * occ;
        let (red, other) = if looks_red {
            (hit * prior, false_alarm * (1.0 - prior))
        } else {
            ((1.0 - hit) * prior, (1.0 - false_alarm) * (1.0 - prior))
        };
        if red + other > 0.0 {
            red / (red + other)
        } else {
            0.0
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn occlusion_makes_a_red_look_less_certain() {
        let m = ColourModel::default();
        // Fully visible and red: a not fully red object cannot hide its other colour.
        assert_eq!(m.p_fully_red(true, 0.0), 1.0);
        let half = m.p_fully_red(true, 0.5);
        let full = m.p_fully_red(true, 1.0);
        // 0.98 * 0.7 / (0.98 * 0.7 + 0.5 * 0.3) = 0.8205.
        assert!((half - 0.820_5).abs() < 1e-3, "{half}");
        assert!(full < half && half < 1.0);
        // Not looking red: fully red only if the red test missed.
        assert!(m.p_fully_red(false, 0.0) < 0.05);
        assert!(m.p_fully_red(false, 0.9) > m.p_fully_red(false, 0.0));
        assert_eq!(m.p_fully_red(true, f64::NAN), full);
    }

    #[test]
    fn bad_parameters_are_named() {
        let m = ColourModel {
            hidden_part_slope: 1.5,
            ..ColourModel::default()
        };
        assert_eq!(m.validate().unwrap_err().field, "hidden_part_slope");
        assert!(ColourModel::default().validate().is_ok());
    }
}
