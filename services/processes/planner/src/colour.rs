//! Whether a hypothesis is fully red, from what the camera saw of it and how occluded it is
//! (the paper's attribute observation model, Sec. III-A after [52]: "the probability of
//! observing an object's attributes depends on how occluded it is").
//!
//! A hypothesis *looks red* when at least the planner's `red_fraction` of its visible points is
//! red. Something that is not fully red looks red in two ways: its non-red part is hidden, which
//! is likelier the more of it is occluded, or the hypothesis is only the red part of a
//! multi-coloured object (the composition split it; nothing hides anything). With `occ` the
//! occluded share of its border, `P(looks red | not fully red, occ) = false_red_unoccluded +
//! hidden_part_slope * occ` (at most 1). A fully red object looks red with probability
//! `seen_red_when_fully_red`. Bayes' rule with the prior `prior_fully_red` gives
//! `P(fully red | looks, occ)`. `jumble calibrate-belief` fits the four numbers against the
//! simulator's ground truth.
//!
//! The occlusion part is consistent under uncovering: if a not fully red object that looked red
//! because of occlusion `occ` is uncovered to `occ' < occ`, its non-red part stays hidden with
//! probability `occ' / occ` (its threshold is uniform in `[0, occ]`). The POMDP uses that to
//! value uncovering.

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
    /// `P(looks red | not fully red, occlusion) = false_red_unoccluded + hidden_part_slope *
    /// occlusion`.
    pub false_red_unoccluded: f64,
    pub hidden_part_slope: f64,
}

impl Default for ColourModel {
    /// Fitted by `jumble calibrate-belief --task search --scenes 100 --seed 7000000` (maximum
    /// likelihood on the first 70 scenes; held-out ECE 0.021 against 0.20 for the prior guess
    /// 0.7 / 0.98 / 0 / 1). In the simulated search scenes a red-looking hypothesis is fully red
    /// about half the time whether occluded or not: the false reds are the red parts of
    /// multi-coloured compounds that the composition split off, not colours hidden by
    /// occlusion (the fitted slope is 0).
    fn default() -> Self {
        ColourModel {
            prior_fully_red: 0.21,
            seen_red_when_fully_red: 0.995,
            false_red_unoccluded: 0.22,
            hidden_part_slope: 0.0,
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
            ("false_red_unoccluded", self.false_red_unoccluded),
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
        let false_alarm = self.false_red_of(occ);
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

impl ColourModel {
    /// `P(looks red | not fully red, occlusion)`.
    pub fn false_red_of(&self, occlusion: f64) -> f64 {
        (self.false_red_unoccluded + self.hidden_part_slope * occlusion).min(1.0)
    }

    /// Of the not fully red hypotheses that look red at `occlusion`, the share that do because
    /// their other colour is hidden (uncovering can show it), rather than split off.
    pub fn hidden_share(&self, occlusion: f64) -> f64 {
        let all = self.false_red_of(occlusion);
        if all > 0.0 {
            (all - self.false_red_unoccluded.min(all)) / all
        } else {
            0.0
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The occlusion-only model: fully visible and red means fully red.
    fn occlusion_only() -> ColourModel {
        ColourModel {
            prior_fully_red: 0.7,
            seen_red_when_fully_red: 0.98,
            false_red_unoccluded: 0.0,
            hidden_part_slope: 1.0,
        }
    }

    #[test]
    fn occlusion_makes_a_red_look_less_certain() {
        let m = occlusion_only();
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
        assert_eq!(m.hidden_share(0.5), 1.0);
    }

    #[test]
    fn split_off_red_parts_make_even_a_visible_red_uncertain() {
        let m = ColourModel {
            false_red_unoccluded: 0.2,
            ..occlusion_only()
        };
        // 0.98 * 0.7 / (0.98 * 0.7 + 0.2 * 0.3) = 0.9196.
        assert!((m.p_fully_red(true, 0.0) - 0.919_6).abs() < 1e-3);
        // At occlusion 0.2 half the false reds are hidden colours.
        assert!((m.hidden_share(0.2) - 0.5).abs() < 1e-12);
        assert_eq!(m.hidden_share(0.0), 0.0);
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
