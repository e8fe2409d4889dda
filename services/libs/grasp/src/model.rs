//! The grasp model shared by the belief sampler and the planner: grasp quality (Fig. 8),
//! occlusion-dependent success probability (Sec. V-A3), the failed-grasp history rule and the
//! history likelihood of a hypothesis (Sec. IV-C, Eq. 1-2).

use std::cell::RefCell;

use serde::{Deserialize, Serialize};

use crate::blocking::ObstacleIndex;
use crate::cloud::{PatchCloud, is_finite_point};
use crate::config::{GraspModelConfig, HistoryConfig, logistic};
use crate::error::{ConfigError, GraspError};
use crate::occlusion::{PatchBorder, SharedBorder, hypothesis_occlusion};
use crate::synthesis::{GraspCandidate, GraspSynthesizer, HypothesisGrasp};

/// Conditions that zero a grasp's success probability independently of its geometry.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct GraspConstraints {
    /// Another hypothesis lies above the fingers' path ([`ObstacleIndex::is_blocked`]).
    pub blocked: bool,
    /// The same grasp already failed at the current occlusion ([`GraspHistory::rules_out`]).
    pub ruled_out_by_history: bool,
}

/// Grasp quality, success probability and history likelihood under one configuration.
#[derive(Debug, Clone)]
pub struct GraspModel {
    config: GraspModelConfig,
}

impl GraspModel {
    pub fn new(config: GraspModelConfig) -> Result<Self, ConfigError> {
        config.validate()?;
        Ok(Self { config })
    }

    pub fn config(&self) -> &GraspModelConfig {
        &self.config
    }

    /// A synthesiser with this model's synthesis settings.
    pub fn synthesizer(&self) -> GraspSynthesizer {
        // The synthesis section was validated in `GraspModel::new`.
        GraspSynthesizer::from_validated(self.config.synthesis.clone())
    }

    /// Whether the gripper can open wide enough for the grasp.
    pub fn fits_gripper(&self, grasp: &GraspCandidate) -> bool {
        grasp.width.is_finite() && grasp.width <= self.config.synthesis.max_opening
    }

    /// Whether the gripper can make the grasp at all: it opens wide enough, and the grasp is
    /// not narrower than the fingers can hold ([`crate::WidthModel::min_width`]).
    pub fn is_feasible(&self, grasp: &GraspCandidate) -> bool {
        self.fits_gripper(grasp) && self.config.width.graspable(grasp.width)
    }

    /// Whether hypothesis `x` fits between the fingers opened for `grasp` (its width plus the
    /// opening margin, at most the gripper's maximum): `x`'s footprint is no wider along the
    /// closing direction. A grasp made for part of a wider object usually comes down on the
    /// object (the quality model's `unfit` term).
    pub fn fits(&self, grasp: &GraspCandidate, x: &HypothesisGrasp) -> bool {
        let s = &self.config.synthesis;
        let opening = (grasp.width + s.opening_margin).min(s.max_opening);
        let dir = [f64::from(grasp.yaw.cos()), f64::from(grasp.yaw.sin())];
        x.footprint.extent_along(dir) <= f64::from(opening)
    }

    /// Occlusion-specific grasp success probability at the width model's reference width
    /// (see [`crate::OcclusionModel`]).
    pub fn occlusion_probability(&self, occlusion: f32) -> f32 {
        self.config.occlusion.success_probability(occlusion)
    }

    /// Success probability of a feasible grasp of `width` on a hypothesis it fits perfectly
    /// (quality 1) with border occlusion `occlusion`: the logistic of the occlusion and width
    /// terms. Feasibility (gripper range, blocked way, history) is not checked here.
    pub fn base_probability(&self, occlusion: f32, width: f32) -> f32 {
        self.probability_with_quality(1.0, occlusion, width, true)
    }

    /// `quality x logistic(occlusion, width and quality terms)`, feasibility not checked.
    fn probability_with_quality(
        &self,
        quality: f32,
        occlusion: f32,
        width: f32,
        fits: bool,
    ) -> f32 {
        let c = &self.config;
        let z =
            c.occlusion.logit(occlusion) + c.width.logit(width) + c.quality.logit(quality, fits);
        let q = if quality.is_finite() {
            quality.clamp(0.0, 1.0)
        } else {
            0.0
        };
        q * logistic(z) as f32
    }

    /// Quality of the grasp optimised for hypothesis Y (`grasp_for_y`) when applied to
    /// hypothesis X (Fig. 8): 0 if Y's grasp line (the segment between its finger tips) misses
    /// X's projected footprint; otherwise, with x1 the point where the ray from c_Y through c_X
    /// leaves X's footprint, `|c_X - x1| / |c_Y - x1|` clamped to [0, 1]. Coinciding centroids
    /// (in particular X == Y) give 1.
    pub fn grasp_quality(&self, grasp_for_y: &GraspCandidate, x: &HypothesisGrasp) -> f32 {
        let c_y = [
            f64::from(grasp_for_y.centre[0]),
            f64::from(grasp_for_y.centre[1]),
        ];
        let c_x = x.centre_xy();
        let line = [
            [
                f64::from(grasp_for_y.contacts[0][0]),
                f64::from(grasp_for_y.contacts[0][1]),
            ],
            [
                f64::from(grasp_for_y.contacts[1][0]),
                f64::from(grasp_for_y.contacts[1][1]),
            ],
        ];
        if !x.footprint.intersects_segment(line[0], line[1]) {
            return 0.0;
        }
        let offset = [c_x[0] - c_y[0], c_x[1] - c_y[1]];
        let separation = offset[0].hypot(offset[1]);
        if !separation.is_finite() {
            return 0.0;
        }
        // Centroids closer than a thousandth of a cell are the same point.
        if separation <= 1e-3 * x.footprint.cell_size() {
            return 1.0;
        }
        let dir = [offset[0] / separation, offset[1] / separation];
        let Some(to_edge) = x.footprint.last_exit_along_ray(c_x, dir) else {
            return 0.0;
        };
        // x1 = c_X + to_edge * dir, and c_Y lies behind c_X on the same ray.
        let quality = to_edge / (separation + to_edge);
        quality.clamp(0.0, 1.0) as f32
    }

    /// Success probability of the grasp optimised for Y applied to X: with q the grasp's
    /// quality on X, `q x logistic(X's occlusion, the grasp's width, q)` (see
    /// [`crate::OcclusionModel`]; the quality terms count whether X fits between the open
    /// fingers) x feasibility (gripper range, blocked way, history).
    pub fn success_probability(
        &self,
        grasp_for_y: &GraspCandidate,
        x: &HypothesisGrasp,
        x_occlusion: f32,
        constraints: GraspConstraints,
    ) -> f32 {
        if constraints.blocked || constraints.ruled_out_by_history || !self.is_feasible(grasp_for_y)
        {
            return 0.0;
        }
        let quality = self.grasp_quality(grasp_for_y, x);
        let fits = self.fits(grasp_for_y, x);
        self.probability_with_quality(quality, x_occlusion, grasp_for_y.width, fits)
    }

    /// [`Self::success_probability`] from its features, for a grasp that is not blocked nor
    /// ruled out: `quality x logistic(occlusion, width and quality terms)` (`fits`: the target
    /// fits between the open fingers, [`Self::fits`]), or 0 when the gripper cannot make a grasp
    /// of `width` (too wide, too narrow, not finite). The calibration scores the model through
    /// this.
    pub fn success_of(&self, quality: f32, occlusion: f32, width: f32, fits: bool) -> f32 {
        let feasible = width.is_finite()
            && width <= self.config.synthesis.max_opening
            && self.config.width.graspable(width);
        if !feasible {
            return 0.0;
        }
        self.probability_with_quality(quality, occlusion, width, fits)
    }

    /// `log P(history | X) = sum_k log P(grasp_k fails | X) = sum_k log(1 - P_success(grasp_k on X))`
    /// (Eq. 2 for one hypothesis, failed grasps only). A failed grasp was executed, so it was
    /// not blocked then; its success on X uses X's occlusion. Probabilities are clamped to
    /// `[floor, 1 - floor]` so the result is finite.
    pub fn log_p_history_given_hypothesis<'g>(
        &self,
        x: &HypothesisGrasp,
        x_occlusion: f32,
        failed_grasps: impl IntoIterator<Item = &'g GraspCandidate>,
    ) -> f64 {
        let floor = self.config.probability_floor;
        failed_grasps
            .into_iter()
            .map(|grasp| {
                let p = f64::from(self.success_probability(
                    grasp,
                    x,
                    x_occlusion,
                    GraspConstraints::default(),
                ));
                (1.0 - p.clamp(floor, 1.0 - floor)).ln()
            })
            .sum()
    }

    /// Synthesises one grasp per hypothesis and fills the planner's success matrix
    /// `S[a][i]` = success of the grasp of hypothesis `a` applied to hypothesis `i`, with the
    /// blocked-way check against every patch outside hypothesis `i` and the history rule
    /// (grasp `a` ruled out if it already failed at hypothesis `a`'s current occlusion).
    /// Hypotheses without a grasp (too few points, too large) give a zero row and column, an
    /// infeasible grasp ([`Self::is_feasible`]) a zero row; a hypothesis that does not fit
    /// between the fingers opened for a grasp ([`Self::fits`]) gets the quality model's `unfit`
    /// term there.
    pub fn evaluate<H: AsRef<[u32]>>(
        &self,
        cloud: &PatchCloud<'_>,
        hypotheses: &[H],
        occlusions: &[f32],
        table_z: f32,
        history: &GraspHistory,
    ) -> Result<GraspEvaluation, GraspError> {
        GraspError::check_length("hypothesis occlusions", hypotheses.len(), occlusions.len())?;
        GraspError::check_table(table_z)?;
        let mut synthesizer = self.synthesizer();
        let mut grasps = Vec::with_capacity(hypotheses.len());
        for (hypothesis, members) in hypotheses.iter().enumerate() {
            let members = members.as_ref();
            cloud
                .validate_members(members)
                .map_err(|reason| GraspError::InvalidHypothesis {
                    hypothesis,
                    reason: Box::new(reason),
                })?;
            grasps.push(synthesizer.synthesize(cloud, members, table_z));
        }
        let index = ObstacleIndex::build(cloud, &self.config.blocking);
        let n = hypotheses.len();
        let mut success = SuccessMatrix::zeros(n, n);
        for (a, grasp_a) in grasps.iter().enumerate() {
            let Ok(grasp_a) = grasp_a else { continue };
            let candidate = &grasp_a.candidate;
            if !self.is_feasible(candidate)
                || history.rules_out(candidate, occlusions[a], &self.config.history)
            {
                continue;
            }
            for (i, target) in grasps.iter().enumerate() {
                let Ok(target) = target else { continue };
                let quality = self.grasp_quality(candidate, target);
                if quality <= 0.0 || index.is_blocked(candidate, hypotheses[i].as_ref())? {
                    continue;
                }
                let fits = self.fits(candidate, target);
                let p =
                    self.probability_with_quality(quality, occlusions[i], candidate.width, fits);
                success.set(a, i, p);
            }
        }
        Ok(GraspEvaluation {
            grasps,
            success,
            obstacles: index,
        })
    }
}

/// Dense row-major matrix `S[action][hypothesis]` of grasp success probabilities.
#[derive(Debug, Clone, PartialEq)]
pub struct SuccessMatrix {
    actions: usize,
    hypotheses: usize,
    values: Vec<f32>,
}

impl SuccessMatrix {
    pub fn zeros(actions: usize, hypotheses: usize) -> Self {
        Self {
            actions,
            hypotheses,
            values: vec![0.0; actions * hypotheses],
        }
    }

    /// Wraps row-major values; the length must be `actions * hypotheses`.
    pub fn from_rows(
        actions: usize,
        hypotheses: usize,
        values: Vec<f32>,
    ) -> Result<Self, GraspError> {
        if Some(values.len()) != actions.checked_mul(hypotheses) {
            return Err(GraspError::LengthMismatch {
                what: "success matrix values",
                expected: actions.saturating_mul(hypotheses),
                found: values.len(),
            });
        }
        Ok(Self {
            actions,
            hypotheses,
            values,
        })
    }

    pub fn actions(&self) -> usize {
        self.actions
    }

    pub fn hypotheses(&self) -> usize {
        self.hypotheses
    }

    /// `S[action][hypothesis]`; 0 outside the matrix.
    pub fn get(&self, action: usize, hypothesis: usize) -> f32 {
        if action >= self.actions || hypothesis >= self.hypotheses {
            return 0.0;
        }
        self.values[action * self.hypotheses + hypothesis]
    }

    pub fn row(&self, action: usize) -> &[f32] {
        let start = (action * self.hypotheses).min(self.values.len());
        let end = (start + self.hypotheses).min(self.values.len());
        &self.values[start..end]
    }

    fn set(&mut self, action: usize, hypothesis: usize, value: f32) {
        self.values[action * self.hypotheses + hypothesis] = value;
    }
}

/// Output of [`GraspModel::evaluate`]: grasp `a` is the grasp of hypothesis `a`.
#[derive(Debug, Clone)]
pub struct GraspEvaluation {
    pub grasps: Vec<Result<HypothesisGrasp, GraspError>>,
    pub success: SuccessMatrix,
    /// The scene's obstacle index the blocked-way checks used (the planner asks it which
    /// moves would clear a blocked way).
    pub obstacles: ObstacleIndex,
}

/// One executed grasp and its outcome.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GraspRecord {
    pub grasp: GraspCandidate,
    /// Occlusion, when executed, of the hypothesis the grasp was optimised for.
    pub target_occlusion: f32,
    pub succeeded: bool,
}

/// The history of unique executed grasps (Sec. IV-C).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct GraspHistory {
    records: Vec<GraspRecord>,
}

impl GraspHistory {
    pub fn new() -> Self {
        Self::default()
    }

    pub fn records(&self) -> &[GraspRecord] {
        &self.records
    }

    /// Failed grasps, the ones that condition the belief (Eq. 2).
    pub fn failed(&self) -> impl Iterator<Item = &GraspRecord> {
        self.records.iter().filter(|r| !r.succeeded)
    }

    /// Appends a record unless it repeats a failure already recorded for the same grasp at the
    /// same occlusion (such a repeat carries no new information, Sec. IV-C). Returns whether
    /// the record was stored.
    pub fn record(&mut self, record: GraspRecord, tolerance: &HistoryConfig) -> bool {
        if !record.succeeded && self.rules_out(&record.grasp, record.target_occlusion, tolerance) {
            return false;
        }
        self.records.push(record);
        true
    }

    /// The history rule: a failed grasp cannot succeed again unless the occlusion of the
    /// hypothesis it was optimised for changed by more than the tolerance. `current_occlusion`
    /// is that hypothesis' occlusion now. A non-finite occlusion never matches.
    pub fn rules_out(
        &self,
        grasp: &GraspCandidate,
        current_occlusion: f32,
        tolerance: &HistoryConfig,
    ) -> bool {
        self.failed().any(|r| {
            (r.target_occlusion - current_occlusion).abs() <= tolerance.occlusion_tolerance
                && r.grasp.is_same_grasp(grasp, tolerance)
        })
    }
}

thread_local! {
    /// Scratch for `HistoryLikelihood::log_likelihood`, which takes `&self` so that one
    /// likelihood can be shared by sampler threads.
    static SCRATCH: RefCell<Option<GraspSynthesizer>> = const { RefCell::new(None) };
}

/// What the composition sampler conditions on: `log P(failed grasps | hypothesis)` for any
/// hypothesis of the current frame (the factor of Eq. 2 for one hypothesis).
#[derive(Debug, Clone)]
pub struct HistoryLikelihood<'a> {
    model: GraspModel,
    cloud: PatchCloud<'a>,
    borders: &'a [PatchBorder],
    shared_borders: &'a [SharedBorder],
    table_z: f32,
    failed: Vec<GraspCandidate>,
    /// Per-patch xy bounds `[min_x, min_y, max_x, max_y]` of finite points (empty: inverted).
    patch_bounds: Vec<[f32; 4]>,
}

impl<'a> HistoryLikelihood<'a> {
    pub fn new(
        model: GraspModel,
        cloud: PatchCloud<'a>,
        borders: &'a [PatchBorder],
        shared_borders: &'a [SharedBorder],
        table_z: f32,
        history: &GraspHistory,
    ) -> Result<Self, GraspError> {
        GraspError::check_length("patch borders", cloud.patch_count(), borders.len())?;
        GraspError::check_table(table_z)?;
        let patch_bounds = (0..cloud.patch_count() as u32)
            .map(|patch| {
                let mut b = [f32::MAX, f32::MAX, f32::MIN, f32::MIN];
                for p in cloud
                    .patch(patch)
                    .unwrap_or(&[])
                    .iter()
                    .filter(|p| is_finite_point(p))
                {
                    b = [
                        b[0].min(p[0]),
                        b[1].min(p[1]),
                        b[2].max(p[0]),
                        b[3].max(p[1]),
                    ];
                }
                b
            })
            .collect();
        Ok(Self {
            failed: history.failed().map(|r| r.grasp).collect(),
            model,
            cloud,
            borders,
            shared_borders,
            table_z,
            patch_bounds,
        })
    }

    /// Strict variant of [`Self::log_likelihood`]: invalid members are an error.
    pub fn try_log_likelihood(&self, members: &[u32]) -> Result<f64, GraspError> {
        self.cloud.validate_members(members)?;
        if self.failed.is_empty() {
            return Ok(0.0);
        }
        // Cheap reject: failed grasps whose finger line cannot touch the hypothesis' bounds
        // have quality 0 on it and contribute log(1 - floor) each.
        let mut b = [f32::MAX, f32::MAX, f32::MIN, f32::MIN];
        for &patch in members {
            let p = self.patch_bounds[patch as usize];
            b = [
                b[0].min(p[0]),
                b[1].min(p[1]),
                b[2].max(p[2]),
                b[3].max(p[3]),
            ];
        }
        let margin = self.model.config.synthesis.cell_size;
        let touching = self.failed.iter().any(|g| {
            let (c0, c1) = (g.contacts[0], g.contacts[1]);
            c0[0].max(c1[0]) >= b[0] - margin
                && c0[0].min(c1[0]) <= b[2] + margin
                && c0[1].max(c1[1]) >= b[1] - margin
                && c0[1].min(c1[1]) <= b[3] + margin
        });
        let floor = self.model.config.probability_floor;
        let untouched = self.failed.len() as f64 * (1.0 - floor).ln();
        if !touching {
            return Ok(untouched);
        }
        let grasp = SCRATCH.with(|cell| {
            let mut slot = cell.borrow_mut();
            let synthesizer = match slot.as_mut() {
                Some(s) if s.config() == &self.model.config.synthesis => s,
                _ => slot.insert(self.model.synthesizer()),
            };
            synthesizer.synthesize(&self.cloud, members, self.table_z)
        });
        let grasp = match grasp {
            Ok(grasp) => grasp,
            // No footprint to grasp: every failed grasp had quality 0 on it.
            Err(GraspError::TooFewPoints { .. } | GraspError::ExtentTooLarge { .. }) => {
                return Ok(untouched);
            }
            Err(other) => return Err(other),
        };
        let occlusion = hypothesis_occlusion(members, self.borders, self.shared_borders)?;
        Ok(self
            .model
            .log_p_history_given_hypothesis(&grasp, occlusion, &self.failed))
    }

    /// `log P(failed grasps | hypothesis members)`, the shape of the sampler's
    /// `HypothesisLikelihood::log_likelihood`. Members must be strictly increasing valid patch
    /// indices; for invalid members (a caller bug) this returns 0 (no evidence) -- use
    /// [`Self::try_log_likelihood`] to see the error.
    pub fn log_likelihood(&self, members: &[u32]) -> f64 {
        self.try_log_likelihood(members).unwrap_or(0.0)
    }
}

#[cfg(test)]
mod tests {
    // `[0..n]` is a list of one patch range, not a collected range.
    #![allow(clippy::single_range_in_vec_init)]

    use super::*;
    use crate::synthetic::SyntheticBox;

    const TABLE_Z: f32 = 0.0;

    /// A box lying with its short side `width` across, alone on the table.
    fn lone_box(width: f32) -> Vec<[f32; 3]> {
        SyntheticBox {
            centre: [0.0, 0.0],
            bottom_z: TABLE_Z,
            yaw: 0.3,
            size: [0.032, width, 0.019],
        }
        .sample(0.0015)
    }

    fn config_with_width_terms() -> GraspModelConfig {
        GraspModelConfig {
            occlusion: crate::OcclusionModel::PRIOR,
            width: crate::WidthModel {
                per_cm: 0.1,
                narrow_per_cm: -6.0,
                reference_width: 0.02,
                narrow_below: 0.01,
                min_width: 0.005,
            },
            ..Default::default()
        }
    }

    #[test]
    fn a_grasp_narrower_than_the_gripper_can_hold_gets_near_zero_success() {
        let model = GraspModel::new(config_with_width_terms()).unwrap();
        let min = model.config().width.min_width;
        assert_eq!(model.success_of(1.0, 0.0, 0.5 * min, true), 0.0);
        // Just above the minimum the hinge keeps it low; a brick-wide grasp is likely.
        let narrow = model.success_of(1.0, 0.0, min + 0.0005, true);
        let wide = model.success_of(1.0, 0.0, 0.016, true);
        assert!(narrow < 0.5 * wide && wide > 0.8, "{narrow} {wide}");
        assert_eq!(model.success_of(1.0, 0.0, f32::NAN, true), 0.0);
        assert_eq!(
            model.success_of(1.0, 0.0, 0.05, true),
            0.0,
            "wider than the opening"
        );

        // Through synthesis and the success matrix: a sliver (a side face seen edge-on).
        let points = lone_box(0.5 * min);
        let ranges = [0..points.len() as u32];
        let cloud = PatchCloud::new(&points, &ranges).unwrap();
        let eval = model
            .evaluate(&cloud, &[vec![0u32]], &[0.0], TABLE_Z, &GraspHistory::new())
            .unwrap();
        let grasp = eval.grasps[0].as_ref().expect("a grasp");
        assert!(grasp.candidate.width < min, "{}", grasp.candidate.width);
        assert!(!model.is_feasible(&grasp.candidate));
        assert_eq!(eval.success.get(0, 0), 0.0);
    }

    /// Eq. 2 with the same success probability as the planner's: a failed grasp lowers the
    /// hypothesis' likelihood by `ln(1 - p)`, and the same grasp at the same occlusion is then
    /// ruled out (success 0), while a changed occlusion lets it be tried again.
    #[test]
    fn a_failed_grasp_lowers_the_next_one_on_the_same_hypothesis() {
        let model = GraspModel::new(config_with_width_terms()).unwrap();
        let points = lone_box(0.016);
        let ranges = [0..points.len() as u32];
        let cloud = PatchCloud::new(&points, &ranges).unwrap();
        let hyps = [vec![0u32]];
        let occlusion = 0.2;
        let before = model
            .evaluate(&cloud, &hyps, &[occlusion], TABLE_Z, &GraspHistory::new())
            .unwrap();
        let p = before.success.get(0, 0);
        let grasp = before.grasps[0].as_ref().unwrap();
        let expected = model.base_probability(occlusion, grasp.candidate.width);
        assert!(p > 0.3 && (p - expected).abs() < 1e-6, "{p} {expected}");

        let log_p = model.log_p_history_given_hypothesis(grasp, occlusion, [&grasp.candidate]);
        assert!((log_p - (1.0 - f64::from(p)).ln()).abs() < 1e-6, "{log_p}");

        let mut history = GraspHistory::new();
        history.record(
            GraspRecord {
                grasp: grasp.candidate,
                target_occlusion: occlusion,
                succeeded: false,
            },
            &model.config().history,
        );
        let after = model
            .evaluate(&cloud, &hyps, &[occlusion], TABLE_Z, &history)
            .unwrap();
        assert_eq!(after.success.get(0, 0), 0.0);
        let uncovered = model
            .evaluate(&cloud, &hyps, &[0.0], TABLE_Z, &history)
            .unwrap();
        assert!(uncovered.success.get(0, 0) > p);
    }
}
