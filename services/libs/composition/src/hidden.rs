//! Hallucinating hidden objects (paper Sec. IV-D).
//!
//! Each patch hides the workspace volume between its voxels and their projection (from the
//! camera) onto the workspace boundary. With `V_total = 2 d A_C` (d the mean height of the
//! patches above the floor, A_C the paper's "cube floor area", a configured number fitted to
//! the simulator's piles: [`HiddenObjectConfig::floor_area_m2`]), `V_visible = V_total -
//! V_hidden` and
//! the occupancy density `n_objects / V_visible`, a hypothesis h hiding `V_h` is expected to
//! hide `n_h = density * V_h` objects, and one hidden object is behind it with probability
//! `1 - Phi((1 - n_h) / sqrt(n_h / 4))` (at most one per occluder, as in the paper's
//! experiments). Hidden objects get the attribute prior "red with probability
//! (visible red fraction) scaled linearly into [0.2, 0.8]".
//!
//! The model does not draw whether an object exists: it records the probability behind every
//! hypothesis that hides enough, and the planner draws existence once per planning state, so
//! that the belief's few distinct compositions still give the planner many hidden-object
//! outcomes (drawing here too would count the probability twice, p^2).

use std::collections::HashMap;

use serde::{Deserialize, Serialize};
use statrs::function::erf::erfc;

use crate::composition::Composition;

/// The workspace: an axis-aligned box in the world frame (z up; `min[2]` is the floor).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Workspace {
    pub min: [f32; 3],
    pub max: [f32; 3],
}

/// Settings of the hidden-object model.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HiddenObjectConfig {
    /// Edge of the cubic voxels the patch points are binned into, metres.
    pub voxel_size: f32,
    /// `V_visible` is kept at least this fraction of `V_total`, so that a scene whose
    /// estimated hidden volume exceeds the (rough) total does not get an infinite density.
    pub min_visible_fraction: f64,
    /// The visible red fraction is scaled linearly into this range (the paper: [0.2, 0.8],
    /// "to always allow for both nonred and red hidden objects").
    pub red_probability_range: [f64; 2],
    /// A_C, m^2: the paper's "cube floor area". The default is fitted by `jumble
    /// calibrate-belief --task search --scenes 100 --seed 7000000` (maximum likelihood of the
    /// hidden objects the simulator really has, first 70 scenes; held-out ECE 0.077): 0.108,
    /// about the 0.40 x 0.30 m workspace floor the pile spreads over, not the 0.15 x 0.12 m box
    /// it was emptied from (which predicts a hidden object behind nearly every hypothesis: ECE
    /// 0.85). Fit it again for another pile.
    pub floor_area_m2: f64,
    /// Hidden objects less likely than this are not recorded.
    pub min_probability: f64,
    /// At most this many hidden objects per composition, the most likely first (the belief
    /// message holds four per particle).
    pub max_per_composition: usize,
}

impl Default for HiddenObjectConfig {
    fn default() -> Self {
        Self {
            voxel_size: 0.01,
            min_visible_fraction: 0.05,
            red_probability_range: [0.2, 0.8],
            floor_area_m2: 0.108,
            min_probability: 0.01,
            max_per_composition: 4,
        }
    }
}

/// Why the hidden-object model could not be built or applied.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum HiddenObjectError {
    #[error("voxel size {0} must be finite and > 0")]
    BadVoxelSize(f32),
    #[error("workspace min {min:?} must be finite and below max {max:?} on every axis")]
    BadWorkspace { min: [f32; 3], max: [f32; 3] },
    #[error("camera origin {0:?} is not finite")]
    BadCamera([f32; 3]),
    #[error("point {point} of patch {patch} is not finite: {value:?}")]
    BadPoint {
        patch: usize,
        point: usize,
        value: [f32; 3],
    },
    #[error("{redness} redness values for {patches} patches")]
    RednessCount { redness: usize, patches: usize },
    #[error("redness of patch {patch} is {value}, outside [0, 1]")]
    BadRedness { patch: usize, value: f32 },
    #[error("composition {index} labels {labels} patches but the model has {patches}")]
    PatchCount {
        index: usize,
        labels: usize,
        patches: usize,
    },
    #[error("composition {index}: patch {patch} has label {label}, not below the patch count")]
    BadLabel {
        index: usize,
        patch: usize,
        label: u32,
    },
    #[error("composition {index} has weight {weight}; weights must be finite and >= 0")]
    BadWeight { index: usize, weight: f64 },
    #[error("min_visible_fraction {0} must be in (0, 1]")]
    BadVisibleFraction(f64),
    #[error("red probability range {0:?} must satisfy 0 <= lo <= hi <= 1")]
    BadRedRange([f64; 2]),
    #[error("floor_area_m2 {0} must be finite and > 0")]
    BadFloorArea(f64),
    #[error("min_probability {0} must be in [0, 1]")]
    BadMinProbability(f64),
}

/// One hallucinated hidden object.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct HiddenObject {
    /// The label (within its composition) of the hypothesis it is hidden behind.
    pub behind: u32,
    /// The probability that it exists.
    pub probability: f64,
    /// Prior probability that it is red.
    pub red_probability: f64,
}

/// Scene-level quantities of the model, for the record.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct HiddenVolumeSummary {
    /// Sum of the patches' hidden volumes, m^3.
    pub hidden_volume: f64,
    /// `2 d A_C`, m^3.
    pub total_volume: f64,
    /// `max(V_total - V_hidden, min_visible_fraction * V_total)`, m^3.
    pub visible_volume: f64,
    /// Mean patch height above the floor (d), m.
    pub mean_patch_height: f64,
    /// Container floor area (A_C), m^2.
    pub floor_area: f64,
}

/// The result of [`OcclusionModel::hallucinate`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Hallucination {
    /// `hidden[c]`: the possible hidden objects of composition `c`, by increasing `behind`.
    pub hidden: Vec<Vec<HiddenObject>>,
    /// Weighted mean number of visible hypotheses per composition, at least 1 (n_objects).
    pub mean_objects: f64,
    /// `n_objects / V_visible`, objects per m^3.
    pub occupancy_density: f64,
    /// The attribute prior given to every hidden object.
    pub red_probability: f64,
}

/// Per-patch hidden volumes and attributes of one frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OcclusionModel {
    config: HiddenObjectConfig,
    patch_hidden_volume: Vec<f64>,
    patch_redness: Vec<f64>,
    patch_point_count: Vec<usize>,
    summary: HiddenVolumeSummary,
}

/// Volume between a voxel (seen face-on: an `a x a` square at distance `r1` from the camera,
/// perpendicular to the ray) and its projection onto the workspace boundary at distance `r2`:
/// the truncated pyramid with apex at the camera, `a^2 (r2^3 - r1^3) / (3 r1^2)`.
fn shadow_volume(a: f64, r1: f64, r2: f64) -> f64 {
    if r2 <= r1 || r1 <= 0.0 {
        return 0.0;
    }
    a * a * (r2.powi(3) - r1.powi(3)) / (3.0 * r1 * r1)
}

/// Distance from `origin` along the ray through `point` at which it leaves the box, if `point`
/// is inside the box.
fn exit_distance(origin: [f64; 3], point: [f64; 3], workspace: &Workspace) -> Option<f64> {
    let dir = [
        point[0] - origin[0],
        point[1] - origin[1],
        point[2] - origin[2],
    ];
    let r1 = (dir[0] * dir[0] + dir[1] * dir[1] + dir[2] * dir[2]).sqrt();
    if r1 == 0.0 {
        return None;
    }
    let mut t_exit = f64::INFINITY;
    for axis in 0..3 {
        let (lo, hi) = (
            f64::from(workspace.min[axis]),
            f64::from(workspace.max[axis]),
        );
        if point[axis] < lo || point[axis] > hi {
            return None;
        }
        if dir[axis] > 0.0 {
            t_exit = t_exit.min((hi - origin[axis]) / dir[axis]);
        } else if dir[axis] < 0.0 {
            t_exit = t_exit.min((lo - origin[axis]) / dir[axis]);
        }
    }
    Some(t_exit * r1)
}

/// `1 - Phi((1 - n) / sqrt(n / 4))`: the Gaussian probability of at least one hidden object
/// when n are expected (0 for n <= 0).
pub fn hidden_object_probability(expected_objects: f64) -> f64 {
    if expected_objects.is_nan() || expected_objects <= 0.0 {
        return 0.0;
    }
    let z = (1.0 - expected_objects) / (expected_objects / 4.0).sqrt();
    // 1 - Phi(z) = erfc(z / sqrt 2) / 2.
    0.5 * erfc(z / std::f64::consts::SQRT_2)
}

/// The inputs of [`OcclusionModel::new`]: a valid config, a proper workspace box, a finite
/// camera, one redness in [0, 1] per patch.
fn validate_inputs(
    config: &HiddenObjectConfig,
    patches: usize,
    redness: &[f32],
    camera: [f32; 3],
    workspace: &Workspace,
) -> Result<(), HiddenObjectError> {
    let a = config.voxel_size;
    if !(a.is_finite() && a > 0.0) {
        return Err(HiddenObjectError::BadVoxelSize(a));
    }
    let box_ok = (0..3).all(|k| {
        workspace.min[k].is_finite()
            && workspace.max[k].is_finite()
            && workspace.min[k] < workspace.max[k]
    });
    if !box_ok {
        return Err(HiddenObjectError::BadWorkspace {
            min: workspace.min,
            max: workspace.max,
        });
    }
    if !camera.iter().all(|c| c.is_finite()) {
        return Err(HiddenObjectError::BadCamera(camera));
    }
    if !(config.min_visible_fraction > 0.0 && config.min_visible_fraction <= 1.0) {
        return Err(HiddenObjectError::BadVisibleFraction(
            config.min_visible_fraction,
        ));
    }
    let [lo, hi] = config.red_probability_range;
    if !(0.0 <= lo && lo <= hi && hi <= 1.0) {
        return Err(HiddenObjectError::BadRedRange(config.red_probability_range));
    }
    if !(config.floor_area_m2.is_finite() && config.floor_area_m2 > 0.0) {
        return Err(HiddenObjectError::BadFloorArea(config.floor_area_m2));
    }
    if !(0.0..=1.0).contains(&config.min_probability) {
        return Err(HiddenObjectError::BadMinProbability(config.min_probability));
    }
    if redness.len() != patches {
        return Err(HiddenObjectError::RednessCount {
            redness: redness.len(),
            patches,
        });
    }
    if let Some((patch, &value)) = redness
        .iter()
        .enumerate()
        .find(|(_, r)| !(0.0..=1.0).contains(*r))
    {
        return Err(HiddenObjectError::BadRedness { patch, value });
    }
    Ok(())
}

/// What one patch hides: the shadow volumes of its voxels, and its points' mean height
/// (`None` for a patch without points).
struct PatchShadow {
    volume: f64,
    mean_z: Option<f64>,
}

impl PatchShadow {
    /// Bins the points of patch number `patch` into voxels of edge `a`, each represented by its
    /// points' mean, and sums the voxels' shadows from `camera` to the workspace boundary.
    fn of(
        patch: usize,
        points: &[[f32; 3]],
        a: f64,
        camera: [f64; 3],
        workspace: &Workspace,
    ) -> Result<PatchShadow, HiddenObjectError> {
        // Voxel -> (sum of points, count).
        let mut voxels: HashMap<[i64; 3], ([f64; 3], u32)> = HashMap::new();
        let mut z_sum = 0.0;
        for (index, p) in points.iter().enumerate() {
            if !p.iter().all(|c| c.is_finite()) {
                return Err(HiddenObjectError::BadPoint {
                    patch,
                    point: index,
                    value: *p,
                });
            }
            let q = p.map(f64::from);
            z_sum += q[2];
            let key = q.map(|c| (c / a).floor() as i64);
            let entry = voxels.entry(key).or_insert(([0.0; 3], 0));
            for (sum, c) in entry.0.iter_mut().zip(q) {
                *sum += c;
            }
            entry.1 += 1;
        }
        let mut volume = 0.0;
        for (sum, count) in voxels.values() {
            let centre = sum.map(|s| s / f64::from(*count));
            let r1 = ((centre[0] - camera[0]).powi(2)
                + (centre[1] - camera[1]).powi(2)
                + (centre[2] - camera[2]).powi(2))
            .sqrt();
            if let Some(r2) = exit_distance(camera, centre, workspace) {
                volume += shadow_volume(a, r1, r2);
            }
        }
        let mean_z = (!points.is_empty()).then(|| z_sum / points.len() as f64);
        Ok(PatchShadow { volume, mean_z })
    }
}

impl OcclusionModel {
    /// Builds the model from the patches' points (world frame), their redness in [0, 1], the
    /// camera origin and the workspace box.
    pub fn new<P: AsRef<[[f32; 3]]>>(
        patches: &[P],
        redness: &[f32],
        camera: [f32; 3],
        workspace: Workspace,
        config: HiddenObjectConfig,
    ) -> Result<Self, HiddenObjectError> {
        validate_inputs(&config, patches.len(), redness, camera, &workspace)?;
        let camera = camera.map(f64::from);
        let a = f64::from(config.voxel_size);
        let floor = f64::from(workspace.min[2]);
        let mut patch_hidden_volume = Vec::with_capacity(patches.len());
        let mut patch_point_count = Vec::with_capacity(patches.len());
        let mut height_sum = 0.0;
        let mut height_count = 0usize;
        for (patch, points) in patches.iter().enumerate() {
            let points = points.as_ref();
            let shadow = PatchShadow::of(patch, points, a, camera, &workspace)?;
            if let Some(mean_z) = shadow.mean_z {
                height_sum += mean_z - floor;
                height_count += 1;
            }
            patch_hidden_volume.push(shadow.volume);
            patch_point_count.push(points.len());
        }
        let hidden_volume: f64 = patch_hidden_volume.iter().sum();
        // d: mean patch height above the floor; at least one voxel so V_total > 0 even for a
        // scene of flat patches.
        let mean_patch_height = if height_count > 0 {
            (height_sum / height_count as f64).max(a)
        } else {
            a
        };
        let floor_area = config.floor_area_m2;
        let total_volume = 2.0 * mean_patch_height * floor_area;
        let visible_volume =
            (total_volume - hidden_volume).max(config.min_visible_fraction * total_volume);
        Ok(Self {
            config,
            patch_hidden_volume,
            patch_redness: redness.iter().map(|&r| f64::from(r)).collect(),
            patch_point_count,
            summary: HiddenVolumeSummary {
                hidden_volume,
                total_volume,
                visible_volume,
                mean_patch_height,
                floor_area,
            },
        })
    }

    /// Hidden volume behind each patch, m^3.
    pub fn patch_hidden_volume(&self) -> &[f64] {
        &self.patch_hidden_volume
    }

    pub fn summary(&self) -> HiddenVolumeSummary {
        self.summary
    }

    fn check(&self, compositions: &[Composition]) -> Result<(), HiddenObjectError> {
        let patches = self.patch_hidden_volume.len();
        for (index, c) in compositions.iter().enumerate() {
            if c.labels.len() != patches {
                return Err(HiddenObjectError::PatchCount {
                    index,
                    labels: c.labels.len(),
                    patches,
                });
            }
            if let Some((patch, &label)) = c
                .labels
                .iter()
                .enumerate()
                .find(|&(_, &l)| l as usize >= patches)
            {
                return Err(HiddenObjectError::BadLabel {
                    index,
                    patch,
                    label,
                });
            }
            if !(c.weight.is_finite() && c.weight >= 0.0) {
                return Err(HiddenObjectError::BadWeight {
                    index,
                    weight: c.weight,
                });
            }
        }
        Ok(())
    }

    /// Weighted mean number of hypotheses per composition, at least 1.
    fn mean_objects(compositions: &[Composition]) -> f64 {
        let total: f64 = compositions.iter().map(|c| c.weight).sum();
        if total.is_nan() || total <= 0.0 {
            return 1.0;
        }
        let mean = compositions
            .iter()
            .map(|c| c.weight * c.hypothesis_count() as f64)
            .sum::<f64>()
            / total;
        mean.max(1.0)
    }

    /// Weighted mean over compositions of the mean over hypotheses of each hypothesis's
    /// redness (its patches' redness weighted by point count).
    fn visible_red_fraction(&self, compositions: &[Composition]) -> f64 {
        let total: f64 = compositions.iter().map(|c| c.weight).sum();
        if total.is_nan() || total <= 0.0 {
            return 0.5;
        }
        let mut red = Vec::new();
        let mut points = Vec::new();
        let mut fraction = 0.0;
        for c in compositions {
            let k = c.hypothesis_count();
            red.clear();
            red.resize(k, 0.0);
            points.clear();
            points.resize(k, 0.0);
            for (patch, &label) in c.labels.iter().enumerate() {
                let weight = self.patch_point_count[patch].max(1) as f64;
                red[label as usize] += weight * self.patch_redness[patch];
                points[label as usize] += weight;
            }
            let mean: f64 = red
                .iter()
                .zip(&points)
                .filter(|&(_, &p)| p > 0.0)
                .map(|(r, p)| r / p)
                .sum::<f64>()
                / k.max(1) as f64;
            fraction += c.weight * mean;
        }
        fraction / total
    }

    /// The probability of a hidden object behind each hypothesis of `composition` (indexed by
    /// label), given the occupancy density. Labels must be canonical (below the patch count);
    /// patches with other labels, or beyond the model's patches, are ignored.
    pub fn probabilities(&self, composition: &Composition, occupancy_density: f64) -> Vec<f64> {
        let patches = composition.labels.len();
        let count = composition
            .labels
            .iter()
            .filter(|&&l| (l as usize) < patches)
            .max()
            .map_or(0, |&m| m as usize + 1);
        let mut volume = vec![0.0; count];
        for (patch, &label) in composition.labels.iter().enumerate() {
            if let (Some(v), Some(total)) = (
                self.patch_hidden_volume.get(patch),
                volume.get_mut(label as usize),
            ) {
                *total += v;
            }
        }
        volume
            .into_iter()
            .map(|v| hidden_object_probability(occupancy_density * v))
            .collect()
    }

    /// `n_objects / V_visible` for this particle set.
    pub fn occupancy_density(&self, compositions: &[Composition]) -> f64 {
        Self::mean_objects(compositions) / self.summary.visible_volume
    }

    /// The possible hidden object behind every hypothesis of every composition, with the
    /// probability that it exists: those of at least `min_probability`, at most
    /// `max_per_composition` per composition (the most likely).
    pub fn hallucinate(
        &self,
        compositions: &[Composition],
    ) -> Result<Hallucination, HiddenObjectError> {
        self.check(compositions)?;
        let mean_objects = Self::mean_objects(compositions);
        let occupancy_density = mean_objects / self.summary.visible_volume;
        let [lo, hi] = self.config.red_probability_range;
        let red_probability = lo + (hi - lo) * self.visible_red_fraction(compositions);
        let (floor, cap) = (self.config.min_probability, self.config.max_per_composition);
        // Particles repeat compositions: compute each distinct one's objects once.
        let mut by_composition: HashMap<&[u32], Vec<HiddenObject>> = HashMap::new();
        let hidden = compositions
            .iter()
            .map(|c| {
                by_composition
                    .entry(&c.labels)
                    .or_insert_with(|| {
                        let mut objects: Vec<HiddenObject> = self
                            .probabilities(c, occupancy_density)
                            .into_iter()
                            .enumerate()
                            .filter(|&(_, p)| p > 0.0 && p >= floor)
                            .map(|(label, probability)| HiddenObject {
                                behind: label as u32,
                                probability,
                                red_probability,
                            })
                            .collect();
                        objects.sort_by(|a, b| b.probability.total_cmp(&a.probability));
                        objects.truncate(cap);
                        objects.sort_by_key(|o| o.behind);
                        objects
                    })
                    .clone()
            })
            .collect();
        Ok(Hallucination {
            hidden,
            mean_objects,
            occupancy_density,
            red_probability,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A horizontal square of side `side` centred at (cx, cy) at height z, sampled on a grid.
    fn square(cx: f32, cy: f32, z: f32, side: f32, step: f32) -> Vec<[f32; 3]> {
        let k = (side / step).round() as i32;
        let mut out = Vec::new();
        for i in 0..k {
            for j in 0..k {
                out.push([
                    cx - side / 2.0 + (i as f32 + 0.5) * step,
                    cy - side / 2.0 + (j as f32 + 0.5) * step,
                    z,
                ]);
            }
        }
        out
    }

    /// Exact hidden volume under a horizontal square of area A at height h, camera straight
    /// above at height H over the floor z = 0: the frustum `A (H^3 - (H - h)^3) / (3 (H - h)^2)`.
    fn frustum(area: f64, camera_height: f64, h: f64) -> f64 {
        let d = camera_height - h;
        area * (camera_height.powi(3) - d.powi(3)) / (3.0 * d * d)
    }

    struct Scene {
        model: OcclusionModel,
        tall_exact: f64,
    }

    /// Patch 0: the top of a tall box (16 cm square, 20 cm high) right under the camera;
    /// patches 1, 2: flat patches (5 mm high) elsewhere on the floor.
    fn scene() -> Scene {
        let workspace = Workspace {
            min: [-0.2, -0.2, 0.0],
            max: [0.2, 0.2, 0.4],
        };
        let camera = [0.0, 0.0, 1.0];
        let step = 0.0025;
        let patches = vec![
            square(0.0, 0.0, 0.2, 0.16, step),
            square(0.12, 0.12, 0.005, 0.05, step),
            square(-0.12, 0.1, 0.005, 0.05, step),
        ];
        // The objects came from a container as wide as the workspace.
        let config = HiddenObjectConfig {
            floor_area_m2: 0.16,
            ..HiddenObjectConfig::default()
        };
        let model = OcclusionModel::new(&patches, &[0.0, 1.0, 0.5], camera, workspace, config)
            .expect("valid scene");
        Scene {
            model,
            tall_exact: frustum(0.0256, 1.0, 0.2),
        }
    }

    #[test]
    fn hidden_volume_of_a_box_top_matches_the_exact_frustum() {
        let s = scene();
        let v = s.model.patch_hidden_volume()[0];
        // Off-axis rays are at most atan(0.113 / 0.8) = 8 deg from the axis, so the face-on
        // voxel is larger than the horizontal one by at most 1 / cos 8 deg - 1 = 1%; allow 2%.
        assert!(
            (v - s.tall_exact).abs() < 0.02 * s.tall_exact,
            "{v} vs exact {}",
            s.tall_exact
        );
        let flat = s.model.patch_hidden_volume()[1];
        assert!(flat < 0.02 * v, "flat patch hides {flat}");
    }

    #[test]
    fn a_tall_occluder_gets_a_hidden_object_with_the_expected_probability_and_a_flat_one_does_not()
    {
        let s = scene();
        let summary = s.model.summary();
        // Expected from the exact geometry, independently of the voxel sums: d is the mean
        // patch height, V_total = 2 d A_C, n_objects = 3 (one hypothesis per patch).
        let d = (0.2 + 0.005 + 0.005) / 3.0;
        let total = 2.0 * d * 0.16;
        assert!((summary.total_volume - total).abs() < 1e-6 * total);
        let flat_exact = 2.0 * frustum(0.0025, 1.0, 0.005);
        let visible = total - s.tall_exact - flat_exact;
        let compositions = vec![
            Composition {
                labels: vec![0, 1, 2],
                weight: 0.5,
            },
            Composition {
                labels: vec![0, 0, 1],
                weight: 0.5,
            },
        ];
        let result = s.model.hallucinate(&compositions).expect("hallucinates");
        // Probability range from a 2% error in the tall volume (and so in V_visible and the
        // density), propagated through the formula with margin: +-4% in n. n_objects is 2.5.
        let density = 2.5 / visible;
        let expected = hidden_object_probability(density * s.tall_exact);
        let lo = hidden_object_probability(density * s.tall_exact * 0.96);
        let hi = hidden_object_probability(density * s.tall_exact * 1.04);
        let p = s
            .model
            .probabilities(&compositions[0], result.occupancy_density);
        assert!(
            expected > 0.2 && expected < 0.8,
            "scene chosen badly: {expected}"
        );
        assert!(p[0] >= lo && p[0] <= hi, "p = {} not in [{lo}, {hi}]", p[0]);
        assert!(p[1] < 1e-9 && p[2] < 1e-9, "flat patches: {p:?}");
        // Every composition records the one object the tall box may hide, with its probability
        // (the planner draws existence): nothing behind the flat patches.
        for objects in &result.hidden {
            assert_eq!(objects.len(), 1, "{objects:?}");
            assert_eq!(objects[0].behind, 0);
        }
        assert!((result.hidden[0][0].probability - p[0]).abs() < 1e-12);
        // Mean redness of the hypotheses: {0.0, 1.0, 0.5} -> 0.5; with patches 0 (64 x 64
        // points, redness 0) and 1 (20 x 20, redness 1) merged, {400 / 4496, 0.5}; the
        // weighted mean scaled into [0.2, 0.8].
        let fraction = 0.5 * 0.5 + 0.5 * (400.0 / 4496.0 + 0.5) / 2.0;
        let want = 0.2 + 0.6 * fraction;
        assert!(
            (result.red_probability - want).abs() < 1e-9,
            "{}",
            result.red_probability
        );
    }

    #[test]
    fn merged_hypotheses_pool_their_hidden_volume() {
        let s = scene();
        let one = Composition {
            labels: vec![0, 0, 1],
            weight: 1.0,
        };
        let p = s.model.probabilities(&one, 10.0);
        let v = s.model.patch_hidden_volume();
        assert!((p[0] - hidden_object_probability(10.0 * (v[0] + v[1]))).abs() < 1e-12);
    }

    #[test]
    fn probability_formula_and_bad_input() {
        assert_eq!(hidden_object_probability(0.0), 0.0);
        assert!((hidden_object_probability(1.0) - 0.5).abs() < 1e-12);
        // n = 3: z = -2 / sqrt(3 / 4) = -2.3094, 1 - Phi(z) = 0.98954.
        assert!((hidden_object_probability(3.0) - 0.98954).abs() < 1e-4);
        let ws = Workspace {
            min: [0.0; 3],
            max: [1.0; 3],
        };
        let cfg = HiddenObjectConfig::default();
        let pts = vec![vec![[0.5f32, 0.5, 0.5]]];
        assert!(matches!(
            OcclusionModel::new(
                &pts,
                &[0.5],
                [0.5, 0.5, 2.0],
                ws,
                HiddenObjectConfig {
                    voxel_size: 0.0,
                    ..cfg
                }
            ),
            Err(HiddenObjectError::BadVoxelSize(_))
        ));
        let no_floor = HiddenObjectConfig {
            floor_area_m2: 0.0,
            ..cfg
        };
        assert!(matches!(
            OcclusionModel::new(&pts, &[0.5], [0.5, 0.5, 2.0], ws, no_floor),
            Err(HiddenObjectError::BadFloorArea(_))
        ));
        assert!(matches!(
            OcclusionModel::new(&pts, &[1.5], [0.5, 0.5, 2.0], ws, cfg),
            Err(HiddenObjectError::BadRedness { patch: 0, .. })
        ));
        assert!(matches!(
            OcclusionModel::new(&pts, &[], [0.5, 0.5, 2.0], ws, cfg),
            Err(HiddenObjectError::RednessCount { .. })
        ));
        let nan = vec![vec![[f32::NAN, 0.5, 0.5]]];
        assert!(matches!(
            OcclusionModel::new(&nan, &[0.5], [0.5, 0.5, 2.0], ws, cfg),
            Err(HiddenObjectError::BadPoint {
                patch: 0,
                point: 0,
                ..
            })
        ));
        let bad_ws = Workspace {
            min: [0.0; 3],
            max: [1.0, 0.0, 1.0],
        };
        assert!(matches!(
            OcclusionModel::new(&pts, &[0.5], [0.5, 0.5, 2.0], bad_ws, cfg),
            Err(HiddenObjectError::BadWorkspace { .. })
        ));
        let model = OcclusionModel::new(&pts, &[0.5], [0.5, 0.5, 2.0], ws, cfg).expect("valid");
        let wrong = vec![Composition {
            labels: vec![0, 1],
            weight: 1.0,
        }];
        assert!(matches!(
            model.hallucinate(&wrong),
            Err(HiddenObjectError::PatchCount { .. })
        ));
        let huge = vec![Composition {
            labels: vec![u32::MAX],
            weight: 1.0,
        }];
        assert!(matches!(
            model.hallucinate(&huge),
            Err(HiddenObjectError::BadLabel { patch: 0, .. })
        ));
    }
}
