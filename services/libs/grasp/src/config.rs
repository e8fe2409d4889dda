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

/// Occlusion-dependent grasp success probability, `p(occ) = 1 / (1 + exp(-(intercept + slope * occ)))`
/// with `occ` the occluded fraction of the object's border in [0, 1].
///
/// Source: the T-RO paper (Sec. VI-A) used "the parameters estimated for the coffee cups in
/// [52]" (Pajarinen & Kyrki, "Robotic manipulation of multiple objects as a POMDP", Artificial
/// Intelligence 247, 2017, arXiv:1402.0649). The searchable copies of [52] available to us
/// (abstract pages) do not include those numbers, so these defaults are our own choice, picked
/// to give about 0.9 for an unoccluded object (`1/(1+e^-2.197) = 0.900`) and about 0.4 at full
/// occlusion (`1/(1+e^0.405) = 0.400`). Replace them with the fitted values of [52] when known.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OcclusionModel {
    pub intercept: f64,
    pub slope: f64,
}

impl Default for OcclusionModel {
    fn default() -> Self {
        Self {
            intercept: 2.197_224_6, // ln(0.9 / 0.1)
            slope: -2.602_689_7,    // ln(0.4 / 0.6) - ln(0.9 / 0.1)
        }
    }
}

impl OcclusionModel {
    /// Occlusion-specific grasp success probability; occlusion is clamped to [0, 1] and a
    /// non-finite occlusion is treated as full occlusion (the pessimistic choice).
    pub fn success_probability(&self, occlusion: f32) -> f32 {
        let occ = if occlusion.is_finite() {
            f64::from(occlusion.clamp(0.0, 1.0))
        } else {
            1.0
        };
        (1.0 / (1.0 + (-(self.intercept + self.slope * occ)).exp())) as f32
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
    fn defaults_are_valid_and_match_the_documented_probabilities() {
        let config = GraspModelConfig::default();
        config.validate().expect("defaults valid");
        let p0 = config.occlusion.success_probability(0.0);
        let p1 = config.occlusion.success_probability(1.0);
        assert!((p0 - 0.9).abs() < 1e-4, "{p0}");
        assert!((p1 - 0.4).abs() < 1e-4, "{p1}");
        assert_eq!(config.occlusion.success_probability(f32::NAN), p1);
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
