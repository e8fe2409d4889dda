//! The belief's models against the simulator's ground truth (`jumble calibrate-belief`):
//!
//! - **"fully red"**: for every hypothesis of the most likely composition, the planner's
//!   [`ColourModel`] predicts whether it is fully red from how it looks and how occluded its
//!   border is; the truth is whether the object holding most of its points is fully red. The
//!   model's three parameters are fitted on the first part of the scenes (maximum likelihood)
//!   and both the configured and the fitted model are scored on the rest.
//! - **hidden objects**: for every hypothesis of the most likely composition, the sampler's
//!   probability that an object is hidden behind it (Sec. IV-D) against whether the simulator
//!   has one there: an object at least `hidden_occlusion` occluded (the scene generator's own
//!   threshold) whose centre projects onto one of the hypothesis' pixels.
//!
//! Every scene is rendered, perceived and sampled as the processes do it (the sampler's own
//! `learned_belief_of`, under its budget), with hallucination on and an empty grasp history.

use jumble_composition::{
    HiddenObjectConfig, OcclusionModel, Workspace, hidden_object_probability,
};
use jumble_grasp::hypothesis_occlusion;
use jumble_planner::colour::ColourModel;
use jumble_planner::policy::hypothesis_redness;
use jumble_sampler::{LearnedRequest, SamplerConfig, encode_belief, learned_belief_of};
use jumble_sim::{Catalogue, Redness, SimConfig};
use jumble_stats::{Calibration, CalibrationBuilder};
use jumble_types::Task;
use jumble_types::belief::BeliefView;
use jumble_types::messages::{CameraHeader, WIRE_VERSION};
use serde::Serialize;
use std::time::{Duration, Instant};

use crate::LabError;
use crate::scene::{camera_view, generate_scene};

/// What to check.
#[derive(Clone, Debug)]
pub struct BeliefCheckOptions {
    pub task: Task,
    pub scenes: u32,
    /// First simulator seed.
    pub seed: u64,
    /// Share of the scenes (the first ones) the colour model is fitted on.
    pub fit_share: f64,
    /// A hypothesis looks red when at least this share of its points is red.
    pub red_fraction: f32,
    /// The configured colour model, scored beside the fitted one.
    pub colour: ColourModel,
    /// The sampler's hidden-object model.
    pub hidden: HiddenObjectConfig,
    /// Equal-width bins of the reliability tables.
    pub bins: usize,
}

/// One hypothesis of a most likely composition, with its ground truth.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct HypothesisSample {
    pub scene: u64,
    pub looks_red: bool,
    /// Occluded share of its border.
    pub occlusion: f64,
    /// The object holding most of its points is fully red.
    pub fully_red: bool,
    /// The sampler's probability of a hidden object behind it (0 without a record).
    pub p_hidden: f64,
    /// The simulator has a hidden object behind it.
    pub hidden: bool,
    /// What the hidden-object model computes the probability from: the volume the hypothesis
    /// hides, and its scene's mean patch height, total hidden volume and mean object count.
    pub hidden_volume: f64,
    pub mean_patch_height: f64,
    pub scene_hidden_volume: f64,
    pub mean_objects: f64,
}

impl HypothesisSample {
    /// The hidden-object probability of Sec. IV-D with container floor area `floor_area`.
    pub fn p_hidden_with(&self, floor_area: f64, min_visible_fraction: f64) -> f64 {
        let total = 2.0 * self.mean_patch_height * floor_area;
        let visible = (total - self.scene_hidden_volume).max(min_visible_fraction * total);
        if visible <= 0.0 {
            return 0.0;
        }
        hidden_object_probability(self.mean_objects / visible * self.hidden_volume)
    }
}

/// The report.
#[derive(Clone, Debug, Serialize)]
pub struct BeliefCheckReport {
    pub task: Task,
    pub scenes: u32,
    pub seed: u64,
    /// Scenes the colour model was fitted on (the first ones); the rest are held out.
    pub fit_scenes: u32,
    pub hypotheses: usize,
    pub colour_configured: ColourModel,
    pub colour_fitted: ColourModel,
    /// On the held-out scenes.
    pub colour_configured_calibration: Calibration,
    pub colour_fitted_calibration: Calibration,
    /// Share of held-out hypotheses whose "fully red" the rule "looks red" gets right, and
    /// the fitted model thresholded at 0.5.
    pub looks_red_accuracy: f64,
    pub fitted_accuracy: f64,
    /// The configured container floor area, and the one that fits best (maximum likelihood on
    /// the fitting scenes); both scored on the held-out scenes.
    pub floor_area_configured: f64,
    pub floor_area_fitted: f64,
    pub hidden_configured_calibration: Calibration,
    pub hidden_fitted_calibration: Calibration,
    pub samples: Vec<HypothesisSample>,
}

/// Runs the check; `progress(done, line)` after every scene.
pub fn check_belief(
    sim: &SimConfig,
    sampler: &SamplerConfig,
    grasp: &jumble_grasp::GraspModelConfig,
    options: &BeliefCheckOptions,
    mut progress: impl FnMut(u32, &str),
) -> Result<BeliefCheckReport, LabError> {
    crate::scene::check_seed_range(options.seed, options.scenes, &[options.task])?;
    if !(options.fit_share > 0.0 && options.fit_share < 1.0) {
        return Err(LabError::Options {
            option: "fit_share",
            reason: format!("{} must be in (0, 1)", options.fit_share),
        });
    }
    let catalogue = sim.catalogue.load().map_err(|e| LabError::Sim {
        seed: options.seed,
        message: e.to_string(),
    })?;
    let mut sampler = sampler.clone();
    sampler.belief.hallucinate = true;
    let mut perception =
        jumble_sampler::learned_perception(&sampler).map_err(|e| LabError::Options {
            option: "sampler",
            reason: e.to_string(),
        })?;
    let mut samples = Vec::new();
    for k in 0..options.scenes {
        let seed = options.seed + u64::from(k);
        let scene = SceneTruth::new(sim, &catalogue, options.task, seed)?;
        let before = samples.len();
        scene.hypotheses(&mut perception, &sampler, grasp, options, &mut samples)?;
        progress(
            k + 1,
            &format!("seed {seed}: {} hypotheses", samples.len() - before),
        );
    }
    Ok(report(options, samples))
}

/// Splits, fits and scores.
fn report(options: &BeliefCheckOptions, samples: Vec<HypothesisSample>) -> BeliefCheckReport {
    let fit_scenes = ((f64::from(options.scenes) * options.fit_share).round() as u32)
        .clamp(1, options.scenes.saturating_sub(1).max(1));
    let split = options.seed + u64::from(fit_scenes);
    let (fit, held): (Vec<_>, Vec<_>) = samples.iter().partition(|s| s.scene < split);
    let fitted = fit_colour(&fit);
    let score = |model: &ColourModel| {
        let mut b = CalibrationBuilder::new(options.bins);
        for s in &held {
            b.add(model.p_fully_red(s.looks_red, s.occlusion), s.fully_red);
        }
        b.finish()
    };
    let share = |right: usize| right as f64 / held.len().max(1) as f64;
    let looks_red_accuracy = share(held.iter().filter(|s| s.looks_red == s.fully_red).count());
    let fitted_accuracy = share(
        held.iter()
            .filter(|s| (fitted.p_fully_red(s.looks_red, s.occlusion) > 0.5) == s.fully_red)
            .count(),
    );
    let hidden = |floor_area: f64| {
        let mut b = CalibrationBuilder::new(options.bins);
        for s in &held {
            b.add(
                s.p_hidden_with(floor_area, options.hidden.min_visible_fraction),
                s.hidden,
            );
        }
        b.finish()
    };
    let floor_area_fitted = fit_floor_area(&fit, options.hidden.min_visible_fraction);
    BeliefCheckReport {
        task: options.task,
        scenes: options.scenes,
        seed: options.seed,
        fit_scenes,
        hypotheses: samples.len(),
        colour_configured: options.colour,
        colour_fitted: fitted,
        colour_configured_calibration: score(&options.colour),
        colour_fitted_calibration: score(&fitted),
        looks_red_accuracy,
        fitted_accuracy,
        floor_area_configured: options.hidden.floor_area_m2,
        floor_area_fitted,
        hidden_configured_calibration: hidden(options.hidden.floor_area_m2),
        hidden_fitted_calibration: hidden(floor_area_fitted),
        samples,
    }
}

/// Maximum likelihood of the colour model's `P(fully red | looks, occlusion)` over its four
/// parameters: a 0.05 grid, then a 0.01 grid around the best point.
pub fn fit_colour(samples: &[&HypothesisSample]) -> ColourModel {
    let log_likelihood = |model: &ColourModel| -> f64 {
        samples
            .iter()
            .map(|s| {
                let p = model
                    .p_fully_red(s.looks_red, s.occlusion)
                    .clamp(1e-6, 1.0 - 1e-6);
                if s.fully_red { p.ln() } else { (1.0 - p).ln() }
            })
            .sum()
    };
    let search = |centre: [f64; 4], step: f64, half: i32| -> ColourModel {
        let mut best = (f64::NEG_INFINITY, ColourModel::default());
        let axis = |c: f64, i: i32, lo: f64, hi: f64| (c + f64::from(i) * step).clamp(lo, hi);
        let range = -half..=half;
        for i in range.clone() {
            for j in range.clone() {
                for k in range.clone() {
                    for l in range.clone() {
                        let model = ColourModel {
                            prior_fully_red: axis(centre[0], i, 0.01, 0.99),
                            seen_red_when_fully_red: axis(centre[1], j, 0.5, 0.995),
                            false_red_unoccluded: axis(centre[2], k, 0.0, 1.0),
                            hidden_part_slope: axis(centre[3], l, 0.0, 1.0),
                        };
                        let ll = log_likelihood(&model);
                        if ll > best.0 {
                            best = (ll, model);
                        }
                    }
                }
            }
        }
        best.1
    };
    let c = search([0.5, 0.75, 0.5, 0.5], 0.05, 10);
    search(
        [
            c.prior_fully_red,
            c.seen_red_when_fully_red,
            c.false_red_unoccluded,
            c.hidden_part_slope,
        ],
        0.01,
        5,
    )
}

/// Maximum likelihood of the container floor area A_C on a log grid from 1 cm^2 to 10 m^2.
pub fn fit_floor_area(samples: &[&HypothesisSample], min_visible_fraction: f64) -> f64 {
    let log_likelihood = |a: f64| -> f64 {
        samples
            .iter()
            .map(|s| {
                let p = s
                    .p_hidden_with(a, min_visible_fraction)
                    .clamp(1e-6, 1.0 - 1e-6);
                if s.hidden { p.ln() } else { (1.0 - p).ln() }
            })
            .sum()
    };
    (0..=300)
        .map(|k| 1e-4 * 10f64.powf(f64::from(k) / 60.0))
        .map(|a| (log_likelihood(a), a))
        .max_by(|x, y| x.0.total_cmp(&y.0))
        .map_or(0.018, |(_, a)| a)
}

/// The hidden-object model's volumes of one belief.
struct Volumes {
    patch: Vec<f64>,
    mean_patch_height: f64,
    hidden: f64,
    mean_objects: f64,
}

/// One generated scene: its first frame and the simulator's truth about it.
struct SceneTruth {
    seed: u64,
    frame: jumble_sim::Frame,
    workspace: jumble_types::Aabb,
    /// Per instance label: fully red.
    fully_red: Vec<bool>,
    /// Pixels onto which the centre of a hidden object projects.
    hidden_pixels: Vec<usize>,
}

impl SceneTruth {
    fn new(
        sim: &SimConfig,
        catalogue: &Catalogue,
        task: Task,
        seed: u64,
    ) -> Result<Self, LabError> {
        let (world, frame) = generate_scene(sim, catalogue, task, seed)?;
        let snapshot = world.snapshot();
        let states = world.object_states();
        let max_id = states.iter().map(|s| s.id as usize).max().unwrap_or(0);
        let mut fully_red = vec![false; max_id + 1];
        for s in &states {
            if let Some(kind) = world.catalogue().get(s.kind as usize) {
                fully_red[s.id as usize] = kind.redness() == Redness::FullyRed;
            }
        }
        let camera_from_world = frame.world_from_camera.inverse();
        let hidden_pixels = world
            .camera()
            .occlusion(&snapshot)
            .iter()
            .filter(|v| v.occlusion() >= sim.scene.hidden_occlusion)
            .filter_map(|v| states.iter().find(|s| s.id == v.id))
            .filter(|s| s.location == jumble_types::Location::OnTable)
            .filter_map(|s| {
                let c = camera_from_world.transform_point(s.pose.position);
                let (u, v) = frame.intrinsics.project(c)?;
                let (u, v) = (u.round(), v.round());
                let inside =
                    u >= 0.0 && v >= 0.0 && (u as u32) < frame.width && (v as u32) < frame.height;
                inside.then(|| v as usize * frame.width as usize + u as usize)
            })
            .collect();
        Ok(SceneTruth {
            seed,
            frame,
            workspace: sim.workspace.aabb(),
            fully_red,
            hidden_pixels,
        })
    }

    /// The most likely composition's hypotheses, with their truth, appended to `out`.
    fn hypotheses(
        &self,
        perception: &mut jumble_perception::Perception,
        sampler: &SamplerConfig,
        grasp: &jumble_grasp::GraspModelConfig,
        options: &BeliefCheckOptions,
        out: &mut Vec<HypothesisSample>,
    ) -> Result<(), LabError> {
        let f = &self.frame;
        let camera = camera_view(f, self.workspace, false);
        let seen = perception.process(&camera)?;
        let request = LearnedRequest {
            history: &[],
            seed: self.seed,
            deadline: Instant::now() + Duration::from_secs_f64(sampler.budget_ms / 1e3),
        };
        let sim_error = |message: String| LabError::Sim {
            seed: self.seed,
            message,
        };
        let (belief, _) = learned_belief_of(&camera, seen, sampler, grasp, &request)
            .map_err(|e| sim_error(format!("belief: {e}")))?;
        let header = CameraHeader {
            version: WIRE_VERSION,
            width: f.width,
            height: f.height,
            intrinsics: f.intrinsics,
            world_from_camera: f.world_from_camera,
            workspace: self.workspace,
            table_z: self.workspace.min[2],
            ..CameraHeader::default()
        };
        let encoded =
            encode_belief(&header, &belief).map_err(|e| sim_error(format!("encoding: {e}")))?;
        let view = BeliefView::parse(&encoded.header, encoded.bytes())
            .map_err(|e| sim_error(format!("the encoded belief: {e}")))?;
        if view.particles.is_empty() {
            return Ok(());
        }
        self.score(&view, options, out);
        Ok(())
    }

    /// The hidden-object model's volumes for this belief, as the sampler computes them.
    fn volumes(&self, view: &BeliefView<'_>, options: &BeliefCheckOptions) -> Volumes {
        let points: Vec<Vec<[f32; 3]>> = (0..view.patches.len())
            .map(|p| view.patch_points(p).iter().map(|q| q.xyz).collect())
            .collect();
        let redness: Vec<f32> = view.patches.iter().map(|p| p.redness).collect();
        let workspace = Workspace {
            min: self.workspace.min,
            max: self.workspace.max,
        };
        let camera = self.frame.world_from_camera.translation();
        let (mut weight, mut objects) = (0.0f64, 0.0f64);
        for p in view.particles {
            weight += f64::from(p.weight);
            objects += f64::from(p.weight) * f64::from(p.n_hypotheses);
        }
        let mean_objects = if weight > 0.0 {
            (objects / weight).max(1.0)
        } else {
            1.0
        };
        match OcclusionModel::new(&points, &redness, camera, workspace, options.hidden) {
            Ok(model) => {
                let summary = model.summary();
                Volumes {
                    patch: model.patch_hidden_volume().to_vec(),
                    mean_patch_height: summary.mean_patch_height,
                    hidden: summary.hidden_volume,
                    mean_objects,
                }
            }
            Err(_) => Volumes {
                patch: vec![0.0; view.patches.len()],
                mean_patch_height: 0.0,
                hidden: 0.0,
                mean_objects,
            },
        }
    }

    fn score(
        &self,
        view: &BeliefView<'_>,
        options: &BeliefCheckOptions,
        out: &mut Vec<HypothesisSample>,
    ) {
        let best = view.header.best_particle as usize;
        let labels = view.labels_of(best);
        let n_h = view.particles[best].n_hypotheses as usize;
        let mut pixel_hypothesis = vec![usize::MAX; self.frame.points.len()];
        let mut members: Vec<Vec<u32>> = vec![Vec::new(); n_h];
        for (patch, &l) in labels.iter().enumerate() {
            members[l as usize].push(patch as u32);
            for p in view.patch_points(patch) {
                if let Some(slot) = pixel_hypothesis.get_mut(p.pixel as usize) {
                    *slot = l as usize;
                }
            }
        }
        let mut hidden_behind = vec![false; n_h];
        for &px in &self.hidden_pixels {
            if let Some(&h) = pixel_hypothesis.get(px).filter(|&&h| h != usize::MAX) {
                hidden_behind[h] = true;
            }
        }
        let volumes = self.volumes(view, options);
        let borders = jumble_grasp::wire::patch_borders(view.patches);
        let mut p_hidden = vec![0.0f64; n_h];
        for r in view.hidden_of(best) {
            if let Some(p) = p_hidden.get_mut(r.behind_hypothesis as usize) {
                *p = p.max(f64::from(r.p_exists));
            }
        }
        for (h, patches) in members.iter().enumerate() {
            if patches.is_empty() {
                continue;
            }
            let mut votes = std::collections::HashMap::<u16, u32>::new();
            for &patch in patches {
                for p in view.patch_points(patch as usize) {
                    let label = self
                        .frame
                        .labels
                        .get(p.pixel as usize)
                        .copied()
                        .unwrap_or(0);
                    *votes.entry(label).or_default() += 1;
                }
            }
            let owner = votes
                .into_iter()
                .max_by_key(|&(label, count)| (count, std::cmp::Reverse(label)))
                .map_or(0, |(label, _)| label as usize);
            out.push(HypothesisSample {
                scene: self.seed,
                // What the planner sees of it: the same redness and occlusion.
                looks_red: hypothesis_redness(view, patches) >= options.red_fraction,
                occlusion: f64::from(hypothesis_occlusion(patches, &borders, &[]).unwrap_or(1.0)),
                fully_red: self.fully_red.get(owner).copied().unwrap_or(false),
                p_hidden: p_hidden[h],
                hidden: hidden_behind[h],
                hidden_volume: patches.iter().map(|&p| volumes.patch[p as usize]).sum(),
                mean_patch_height: volumes.mean_patch_height,
                scene_hidden_volume: volumes.hidden,
                mean_objects: volumes.mean_objects,
            });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(looks_red: bool, occlusion: f64, fully_red: bool) -> HypothesisSample {
        HypothesisSample {
            scene: 0,
            looks_red,
            occlusion,
            fully_red,
            p_hidden: 0.0,
            hidden: false,
            hidden_volume: 0.0,
            mean_patch_height: 0.0,
            scene_hidden_volume: 0.0,
            mean_objects: 1.0,
        }
    }

    /// Outcomes in exactly the proportions of a known model, at five occlusions: the fitted
    /// model predicts those proportions.
    #[test]
    fn the_fit_recovers_the_frequencies() {
        let truth = ColourModel {
            prior_fully_red: 0.6,
            seen_red_when_fully_red: 0.9,
            false_red_unoccluded: 0.2,
            hidden_part_slope: 0.5,
        };
        let mut samples = Vec::new();
        for occ in [0.0, 0.25, 0.5, 0.75, 1.0] {
            for looks_red in [true, false] {
                let p = truth.p_fully_red(looks_red, occ);
                let n = 1000;
                let red = (p * n as f64).round() as usize;
                samples.extend((0..n).map(|i| sample(looks_red, occ, i < red)));
            }
        }
        let refs: Vec<&HypothesisSample> = samples.iter().collect();
        let fitted = fit_colour(&refs);
        for occ in [0.0, 0.5, 1.0] {
            for looks_red in [true, false] {
                let (a, b) = (
                    fitted.p_fully_red(looks_red, occ),
                    truth.p_fully_red(looks_red, occ),
                );
                assert!((a - b).abs() < 0.03, "{looks_red} {occ}: {a} vs {b}");
            }
        }
    }
}
