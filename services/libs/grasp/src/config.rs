//! Configuration of grasp synthesis and the grasp success model. All lengths in metres.
//!
//! Every section deserialises with defaults for missing fields and rejects unknown fields, so a
//! typo in a config file is an error instead of a silently ignored setting.

use serde::{Deserialize, Serialize};

use crate::error::ConfigError;

/// How step 2 of Sec. V-A1 ("make the point density of the projected point cloud uniform")
/// is done.
///
/// Measured on a synthetic 1.6 x 3.2 cm brick (top and side faces, 1.5 mm sampling) over
/// 180 yaws x 3 positions with 4 mm cells: the occupancy grid's closing direction is off by
/// up to 9.5 degrees (its staircase over-weights partly covered edge cells and pulls the axes
/// towards the grid axes), the inverse-density weights by < 0.01 degrees.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum UniformDensity {
    /// One point per occupied `cell_size` cell, at the mean of the cell's points.
    OccupancyGrid,
    /// Every point, weighted by 1 / (number of points within `cell_size` of it).
    InverseLocalDensity,
}

/// Grasp synthesis (paper Sec. V-A1) and gripper geometry.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SynthesisConfig {
    /// Scale of the density equalisation (grid cell or neighbourhood radius) and resolution of
    /// a hypothesis' projected footprint.
    pub cell_size: f32,
    pub uniform_density: UniformDensity,
    /// Largest accepted footprint, in cells per axis; guards against outliers blowing up the grid.
    pub max_cells_per_axis: u32,
    /// Fewest finite points a hypothesis needs for a grasp (PCA and two contacts).
    pub min_points: usize,
    /// Quantile of the point heights taken as the hypothesis top; a quantile slightly below 1
    /// keeps a single noisy point (Kinect-like axial noise) from lifting the top.
    pub top_quantile: f32,
    /// How far below the hypothesis top the finger tips close.
    pub grasp_depth: f32,
    /// Smallest finger-tip height above the table, so fingers never drive into it.
    pub table_clearance: f32,
    /// Maximum opening of the parallel-jaw gripper (the paper's 4 cm); wider grasps are infeasible.
    pub max_opening: f32,
    /// How much wider than the grasp the fingers open (control's `opening_margin`; `jumble run`
    /// copies it). A grasp made for one hypothesis lifts another only if that one fits between
    /// the open fingers ([`crate::GraspModel::fits`]).
    pub opening_margin: f32,
}

impl Default for SynthesisConfig {
    fn default() -> Self {
        Self {
            cell_size: 0.004,
            uniform_density: UniformDensity::InverseLocalDensity,
            max_cells_per_axis: 1024,
            min_points: 3,
            top_quantile: 0.98,
            grasp_depth: 0.007,
            table_clearance: 0.003,
            max_opening: 0.04,
            opening_margin: 0.006,
        }
    }
}

/// The "blocked way" check (last paragraph of Sec. V-A1): whether another hypothesis blocks the
/// direct path up from the two grasp contacts, i.e. the way down of the finger outside each
/// contact. The defaults are the simulated arm's fingers (`[sim.arm]`) with control's default
/// opening margin.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BlockingConfig {
    /// Cell of the scene's max-height grid (per cell and patch).
    pub cell_size: f32,
    /// Half the finger's width across the closing direction.
    pub finger_radius: f32,
    /// How far a finger's outer face is beyond its contact point along the closing line: half
    /// the opening margin control adds (the fingers open wider than the object) plus the
    /// finger's thickness. The simulated arm with control's default margin: 3 mm + 8 mm.
    pub finger_reach: f32,
    /// How far a finger's inner face is beyond its contact point as it comes down: half the
    /// opening margin control adds.
    pub finger_gap: f32,
    /// Width of the bevel around the fingertip's flat end (`[sim.arm] tip_bevel`): another
    /// hypothesis only under the bevel is pushed aside, so only one that reaches under the flat
    /// end (the finger's footprint eroded by the bevel) blocks.
    pub tip_bevel: f32,
    /// Another hypothesis' point blocks only if it is higher than the grasp height by this much;
    /// absorbs sensor noise on surfaces at finger-tip level (e.g. the table-level skirt of a pile).
    pub height_margin: f32,
    /// Another hypothesis blocks a finger only where it is in at least this many cells under the
    /// flat end. 1 counts any cell; more ignores a few cells of depth noise in front of a
    /// neighbour's face, but also misses edges that reach only a little way under the finger
    /// (on simulated clearing scenes 1 agreed best with the arm).
    pub min_cells: u32,
    /// Largest scene grid, in cells per axis; a larger scene gets proportionally coarser cells.
    pub max_cells_per_axis: u32,
}

impl Default for BlockingConfig {
    fn default() -> Self {
        Self {
            cell_size: 0.001,
            finger_radius: 0.010,
            finger_reach: 0.011,
            finger_gap: 0.003,
            tip_bevel: 0.003,
            height_margin: 0.002,
            min_cells: 1,
            max_cells_per_axis: 2048,
        }
    }
}

/// The occlusion part of the grasp success logit: `intercept + slope * occ`, with `occ` the
/// occluded fraction of the target hypothesis' border in [0, 1]. With the width part
/// ([`WidthModel`]) and the quality part ([`QualityModel`]) the success probability of a
/// feasible grasp of quality `q` (Fig. 8) is
/// `q * 1 / (1 + exp(-(intercept + slope * occ + width terms + quality term)))`.
///
/// The T-RO paper (Sec. VI-A) used "the parameters estimated for the coffee cups in [52]"
/// (Pajarinen & Kyrki, Artificial Intelligence 247, 2017), which are not available to us. The
/// defaults are fitted to grasps the simulated arm executed on 750 perceived scenes:
/// `jumble calibrate-grasps --scenes 1000 --seed 6000000 --out DIR` (the README's "Grasp
/// success calibration" has its numbers; rerun it when the arm, the perception or the
/// synthesis change); [`OcclusionModel::PRIOR`] is the invented model they replace, about
/// 0.9 unoccluded against the fitted 0.76, and 0.4 fully occluded against 0.02.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OcclusionModel {
    pub intercept: f64,
    pub slope: f64,
}

impl Default for OcclusionModel {
    fn default() -> Self {
        Self {
            intercept: FITTED.intercept,
            slope: FITTED.slope,
        }
    }
}

/// Fitted by `jumble calibrate-grasps` (see [`OcclusionModel`]).
const FITTED: OcclusionModel = OcclusionModel {
    intercept: 1.195_942_214,
    slope: -4.775_590_916,
};

impl OcclusionModel {
    /// The invented model without data: about 0.9 unoccluded (`1/(1+e^-2.197)`) and 0.4 at
    /// full occlusion (`1/(1+e^0.405)`); the baseline the calibration compares against.
    pub const PRIOR: OcclusionModel = OcclusionModel {
        intercept: 2.197_224_6, // ln(0.9 / 0.1)
        slope: -2.602_689_7,    // ln(0.4 / 0.6) - ln(0.9 / 0.1)
    };

    /// The occlusion part of the logit; occlusion is clamped to [0, 1] and a non-finite
    /// occlusion is treated as full occlusion (the pessimistic choice).
    pub fn logit(&self, occlusion: f32) -> f64 {
        let occ = if occlusion.is_finite() {
            f64::from(occlusion.clamp(0.0, 1.0))
        } else {
            1.0
        };
        self.intercept + self.slope * occ
    }

    /// Success probability from the occlusion part alone (a grasp at the reference width
    /// of [`WidthModel`], where its terms vanish).
    pub fn success_probability(&self, occlusion: f32) -> f32 {
        logistic(self.logit(occlusion)) as f32
    }
}

/// `1 / (1 + exp(-z))`.
pub fn logistic(z: f64) -> f64 {
    if z >= 0.0 {
        1.0 / (1.0 + (-z).exp())
    } else {
        let e = z.exp();
        e / (1.0 + e)
    }
}

/// The quality part of the grasp success logit, `slope * (1 - q)`, plus `unfit` when the target
/// does not fit between the fingers opened for the grasp ([`crate::GraspModel::fits`]). A grasp
/// optimised for another hypothesis (quality `q` < 1, Fig. 8) fails more often than the factor
/// `q` alone says (its fingers land off the target's centre, often on a neighbour); one made for
/// part of a wider object usually comes down on it, though the bevelled fingers push a light one
/// aside now and then, and a hypothesis is not always the object. 0 for `q = 1` on a target that
/// fits.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct QualityModel {
    pub slope: f64,
    pub unfit: f64,
}

impl Default for QualityModel {
    fn default() -> Self {
        FITTED_QUALITY
    }
}

/// Fitted by `jumble calibrate-grasps` (see [`OcclusionModel`]).
const FITTED_QUALITY: QualityModel = QualityModel {
    slope: -0.980_687_463,
    unfit: -0.815_440_916,
};

impl QualityModel {
    /// The paper's model: success is proportional to quality, nothing more.
    pub const NONE: QualityModel = QualityModel {
        slope: 0.0,
        unfit: 0.0,
    };

    /// The quality part of the logit; quality is clamped to [0, 1] (non-finite: 0).
    pub fn logit(&self, quality: f32, fits: bool) -> f64 {
        let q = if quality.is_finite() {
            f64::from(quality.clamp(0.0, 1.0))
        } else {
            0.0
        };
        let unfit = if fits { 0.0 } else { self.unfit };
        self.slope * (1.0 - q) + unfit
    }
}

/// The width part of the grasp success logit. With `w` the grasp width (the closing width the
/// synthesis asks for, in cm) and `w_ref`, `w_narrow` the two widths below in cm:
/// `per_cm * (w - w_ref) + narrow_per_cm * max(0, w_narrow - w)`. The hinge lets grasps
/// narrower than a finger's purchase (sliver patches: a side face seen edge-on) fall off
/// steeply without bending the slope of ordinary widths. A grasp narrower than `min_width`
/// cannot be made at all (the fingers close on nothing they can hold) and gets probability 0,
/// like a grasp wider than the gripper opens.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct WidthModel {
    pub per_cm: f64,
    pub narrow_per_cm: f64,
    /// Width (m) where the width terms are zero.
    pub reference_width: f32,
    /// Width (m) below which the hinge term acts.
    pub narrow_below: f32,
    /// Narrowest grasp (m) the gripper can make; narrower ones have success 0. The default:
    /// of the simulated arm's grasps narrower than 7 mm, 6 in 2,858 lifted their object (the
    /// fingers, opened by control's margin, come down on the object the sliver belongs to).
    pub min_width: f32,
}

impl Default for WidthModel {
    fn default() -> Self {
        FITTED_WIDTH
    }
}

/// Fitted by `jumble calibrate-grasps` (see [`OcclusionModel`]).
const FITTED_WIDTH: WidthModel = WidthModel {
    per_cm: 0.199_114_101,
    narrow_per_cm: -1.463_919_323,
    reference_width: 0.02,
    narrow_below: 0.012,
    min_width: 0.007,
};

impl WidthModel {
    /// No width dependence: the prior model's.
    pub const NONE: WidthModel = WidthModel {
        per_cm: 0.0,
        narrow_per_cm: 0.0,
        reference_width: 0.02,
        narrow_below: 0.01,
        min_width: 0.0,
    };

    /// Whether the gripper can close on a grasp this wide (non-finite: no).
    pub fn graspable(&self, width: f32) -> bool {
        width.is_finite() && width >= self.min_width
    }

    /// The width part of the logit (0 for a non-finite width; such a grasp is not graspable).
    pub fn logit(&self, width: f32) -> f64 {
        if !width.is_finite() {
            return 0.0;
        }
        let w = f64::from(width) * 100.0;
        let narrow = (f64::from(self.narrow_below) * 100.0 - w).max(0.0);
        self.per_cm * (w - f64::from(self.reference_width) * 100.0) + self.narrow_per_cm * narrow
    }
}

/// Grasp history rule (Sec. IV-C, V-A3): a failed grasp cannot succeed again unless the
/// occlusion of the hypothesis it was optimised for changed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HistoryConfig {
    /// Occlusion change (absolute, in [0, 1]) above which a failed grasp may be tried again.
    pub occlusion_tolerance: f32,
    /// Two grasps are "the same" if their centres (xy) are closer than this ...
    pub same_position_tolerance: f32,
    /// ... their closing directions differ by less than this (radians, modulo pi) ...
    pub same_yaw_tolerance: f32,
    /// ... and their widths by less than this.
    pub same_width_tolerance: f32,
}

impl Default for HistoryConfig {
    fn default() -> Self {
        Self {
            occlusion_tolerance: 0.05,
            same_position_tolerance: 0.003,
            same_yaw_tolerance: 5.0_f32.to_radians(),
            same_width_tolerance: 0.003,
        }
    }
}

/// Everything the grasp model needs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GraspModelConfig {
    pub synthesis: SynthesisConfig,
    pub blocking: BlockingConfig,
    pub occlusion: OcclusionModel,
    pub width: WidthModel,
    pub quality: QualityModel,
    pub history: HistoryConfig,
    /// Success probabilities are clamped to [floor, 1 - floor] inside logarithms so a
    /// log-likelihood stays finite.
    pub probability_floor: f64,
}

impl Default for GraspModelConfig {
    fn default() -> Self {
        Self {
            synthesis: SynthesisConfig::default(),
            blocking: BlockingConfig::default(),
            occlusion: OcclusionModel::default(),
            width: WidthModel::default(),
            quality: QualityModel::default(),
            history: HistoryConfig::default(),
            probability_floor: 1e-6,
        }
    }
}

fn positive(field: &'static str, value: f64) -> Result<(), ConfigError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(ConfigError {
            field,
            value,
            requirement: "finite and > 0",
        })
    }
}

fn non_negative(field: &'static str, value: f64) -> Result<(), ConfigError> {
    if value.is_finite() && value >= 0.0 {
        Ok(())
    } else {
        Err(ConfigError {
            field,
            value,
            requirement: "finite and >= 0",
        })
    }
}

impl GraspModelConfig {
    /// Checks every field; the first offending one is reported.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let s = &self.synthesis;
        positive("synthesis.cell_size", f64::from(s.cell_size))?;
        positive(
            "synthesis.max_cells_per_axis",
            f64::from(s.max_cells_per_axis),
        )?;
        if s.min_points < 2 {
            return Err(ConfigError {
                field: "synthesis.min_points",
                value: s.min_points as f64,
                requirement: ">= 2 (two contacts)",
            });
        }
        if !(s.top_quantile > 0.0 && s.top_quantile <= 1.0) {
            return Err(ConfigError {
                field: "synthesis.top_quantile",
                value: f64::from(s.top_quantile),
                requirement: "in (0, 1]",
            });
        }
        non_negative("synthesis.grasp_depth", f64::from(s.grasp_depth))?;
        non_negative("synthesis.table_clearance", f64::from(s.table_clearance))?;
        positive("synthesis.max_opening", f64::from(s.max_opening))?;
        non_negative("synthesis.opening_margin", f64::from(s.opening_margin))?;
        let b = &self.blocking;
        positive("blocking.cell_size", f64::from(b.cell_size))?;
        non_negative("blocking.finger_radius", f64::from(b.finger_radius))?;
        non_negative("blocking.finger_gap", f64::from(b.finger_gap))?;
        non_negative("blocking.tip_bevel", f64::from(b.tip_bevel))?;
        if !(b.finger_reach.is_finite() && b.finger_reach >= b.finger_gap) {
            return Err(ConfigError {
                field: "blocking.finger_reach",
                value: f64::from(b.finger_reach),
                requirement: ">= blocking.finger_gap (the outer face is beyond the inner one)",
            });
        }
        non_negative("blocking.height_margin", f64::from(b.height_margin))?;
        positive(
            "blocking.max_cells_per_axis",
            f64::from(b.max_cells_per_axis),
        )?;
        let o = &self.occlusion;
        if !o.intercept.is_finite() {
            return Err(ConfigError {
                field: "occlusion.intercept",
                value: o.intercept,
                requirement: "finite",
            });
        }
        if !o.slope.is_finite() {
            return Err(ConfigError {
                field: "occlusion.slope",
                value: o.slope,
                requirement: "finite",
            });
        }
        let w = &self.width;
        for (field, value) in [
            ("width.per_cm", w.per_cm),
            ("width.narrow_per_cm", w.narrow_per_cm),
            ("quality.slope", self.quality.slope),
            ("quality.unfit", self.quality.unfit),
        ] {
            if !value.is_finite() {
                return Err(ConfigError {
                    field,
                    value,
                    requirement: "finite",
                });
            }
        }
        positive("width.reference_width", f64::from(w.reference_width))?;
        positive("width.narrow_below", f64::from(w.narrow_below))?;
        non_negative("width.min_width", f64::from(w.min_width))?;
        if w.min_width >= s.max_opening {
            return Err(ConfigError {
                field: "width.min_width",
                value: f64::from(w.min_width),
                requirement: "below synthesis.max_opening",
            });
        }
        let h = &self.history;
        for (field, value) in [
            ("history.occlusion_tolerance", h.occlusion_tolerance),
            ("history.same_position_tolerance", h.same_position_tolerance),
            ("history.same_yaw_tolerance", h.same_yaw_tolerance),
            ("history.same_width_tolerance", h.same_width_tolerance),
        ] {
            non_negative(field, f64::from(value))?;
        }
        if !(self.probability_floor > 0.0 && self.probability_floor < 0.5) {
            return Err(ConfigError {
                field: "probability_floor",
                value: self.probability_floor,
                requirement: "in (0, 0.5)",
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_the_prior_matches_its_documented_probabilities() {
        let config = GraspModelConfig::default();
        config.validate().expect("defaults valid");
        let prior = OcclusionModel::PRIOR;
        let p0 = prior.success_probability(0.0);
        let p1 = prior.success_probability(1.0);
        assert!((p0 - 0.9).abs() < 1e-4, "{p0}");
        assert!((p1 - 0.4).abs() < 1e-4, "{p1}");
        assert_eq!(prior.success_probability(f32::NAN), p1);
        // The fitted success falls with occlusion.
        let o = &config.occlusion;
        assert!(o.success_probability(1.0) < o.success_probability(0.0));
    }

    #[test]
    fn the_width_terms_vanish_at_the_reference_width_and_punish_narrow_grasps() {
        let w = WidthModel {
            per_cm: 0.5,
            narrow_per_cm: -4.0,
            ..WidthModel::default()
        };
        assert!(w.logit(w.reference_width).abs() < 1e-6);
        assert!((w.logit(w.reference_width + 0.01) - 0.5).abs() < 1e-6);
        let below = w.narrow_below - 0.005;
        let expected = 0.5 * (f64::from(below - w.reference_width) * 100.0) - 4.0 * 0.5;
        assert!(
            (w.logit(below) - expected).abs() < 1e-4,
            "{}",
            w.logit(below)
        );
        assert!(!w.graspable(w.min_width * 0.5) && !w.graspable(f32::NAN));
        assert!(w.graspable(w.min_width));
        assert_eq!(WidthModel::NONE.logit(0.001), 0.0);
        let q = QualityModel {
            slope: -4.0,
            unfit: -1.5,
        };
        assert_eq!(q.logit(1.0, true), 0.0);
        assert_eq!(q.logit(1.0, false), -1.5);
        assert!((q.logit(0.75, true) + 1.0).abs() < 1e-9);
        assert!((q.logit(f32::NAN, true) + 4.0).abs() < 1e-9);
        assert!((q.logit(0.75, false) + 2.5).abs() < 1e-9);
        assert!((logistic(0.0) - 0.5).abs() < 1e-12 && logistic(-800.0) >= 0.0);
    }

    #[test]
    fn the_config_round_trips_and_bad_width_terms_are_named() {
        let config = GraspModelConfig::default();
        let text = serde_json::to_string(&config).unwrap();
        let back: GraspModelConfig = serde_json::from_str(&text).unwrap();
        assert_eq!(back, config);
        let mut bad = config.clone();
        bad.width.per_cm = f64::NAN;
        assert_eq!(bad.validate().unwrap_err().field, "width.per_cm");
        let mut bad = config;
        bad.width.min_width = 0.05;
        assert_eq!(bad.validate().unwrap_err().field, "width.min_width");
    }

    #[test]
    fn invalid_fields_are_named() {
        let mut config = GraspModelConfig::default();
        config.synthesis.cell_size = -1.0;
        assert_eq!(config.validate().unwrap_err().field, "synthesis.cell_size");
        let config = GraspModelConfig {
            probability_floor: 0.0,
            ..Default::default()
        };
        assert_eq!(config.validate().unwrap_err().field, "probability_floor");
    }

    #[test]
    fn unknown_fields_are_rejected() {
        let err = serde_json::from_str::<GraspModelConfig>(r#"{"synthesis": {"cel_size": 0.01}}"#);
        assert!(err.is_err());
        let ok: GraspModelConfig =
            serde_json::from_str(r#"{"synthesis": {"cell_size": 0.005}}"#).unwrap();
        assert_eq!(ok.synthesis.cell_size, 0.005);
        assert_eq!(ok.synthesis.max_opening, 0.04);
    }
}
