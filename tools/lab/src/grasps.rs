//! A dataset of grasps executed by the simulated arm (`jumble calibrate-grasps`): what the
//! planner's grasp model sees of each grasp, and what the arm did with it.
//!
//! Per scene: the scene is generated and its first frame rendered; the sampler's own code
//! (`jumble_sampler::learned_belief_of`: learned oversegmentation, pair model, MCMC) makes
//! the belief the planner would get; the planner's view of it (the most probable distinct
//! hypotheses, one grasp each, `jumble_grasp::GraspModel::evaluate`'s synthesis and occlusions)
//! gives the grasps the planner chooses among. Each grasp acts on the hypothesis of the most
//! likely composition it fits best (the planner's "hypothesis the grasp is most likely to
//! lift"), and is executed on a fresh copy of the scene's world, as control would command it
//! (opening = width + margin). The perception is always the learned one, as the planner sees
//! it in the experiments; oracle hypotheses would make every grasp one on a true object.

use std::collections::HashMap;
use std::ops::Range;
use std::time::{Duration, Instant};

use jumble_grasp::{
    GraspModel, GraspModelConfig, HypothesisGrasp, ObstacleIndex, PatchCloud, hypothesis_occlusion,
};
use jumble_sampler::{Belief, LearnedRequest, SamplerConfig, learned_belief_of};
use jumble_sim::{Catalogue, GraspEffect, GraspRequest, SimConfig, World};
use jumble_types::{Destination, Task};
use rand::SeedableRng;
use rand_xoshiro::Xoshiro256PlusPlus;
use serde::{Deserialize, Serialize};

use crate::LabError;
use crate::scene::{camera_view, generate_scene};

/// Salt of the per-grasp seed of the arm's slip draw.
const ARM_SALT: u64 = 0x6A5F_C0DE_0A2B_17E5;
/// A deadline no MCMC run reaches (its stopping rules end it first).
const UNBOUNDED_MS: f64 = 3.6e6;

/// How the dataset is collected: the settings of the processes it stands in for.
#[derive(Clone, Debug)]
pub struct CollectOptions {
    pub sim: SimConfig,
    /// The sampler's perception and MCMC.
    pub sampler: SamplerConfig,
    /// Wall-clock budget of the MCMC per scene (ms). `None`: the MCMC's own stopping rules
    /// (N_ESS, T_MAX) end it, so the dataset does not depend on the machine's load; `Some`
    /// mimics the sampler's deadline (its budget less the publishing reserve).
    pub mcmc_budget_ms: Option<f64>,
    /// The planner's grasp model: its synthesis, blocking and occlusion settings make the
    /// grasps (its success parameters do not matter here).
    pub grasp: GraspModelConfig,
    /// The planner's `max_hypotheses`: the most probable distinct hypotheses given a grasp.
    pub max_hypotheses: usize,
    /// At most this many grasps per scene (the most probable hypotheses' first).
    pub grasps_per_scene: usize,
    /// Control's opening margin: the fingers open this much wider than the grasp width.
    pub opening_margin: f32,
    /// Control's maximum opening.
    pub max_opening: f32,
}

impl Default for CollectOptions {
    fn default() -> Self {
        CollectOptions {
            sim: SimConfig::default(),
            sampler: SamplerConfig::default(),
            mcmc_budget_ms: None,
            grasp: GraspModelConfig::default(),
            max_hypotheses: 64,
            grasps_per_scene: 20,
            opening_margin: 0.006,
            max_opening: 0.04,
        }
    }
}

/// One executed grasp: the features the planner's model knows, and the arm's outcome.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GraspSample {
    pub scene_seed: u64,
    pub task: String,
    /// Border occlusion of the target hypothesis, in [0, 1].
    pub occlusion: f32,
    /// The grasp's width (the contacts' distance the synthesis asks the fingers to close on), m.
    pub width: f32,
    /// Grasp quality on the target (Fig. 8; 1 for the target's own grasp).
    pub quality: f32,
    /// Finite points and patches of the target hypothesis.
    pub target_points: u32,
    pub target_patches: u32,
    /// Finger-tip height above the table, m.
    pub grasp_height: f32,
    /// Belief probability of the hypothesis the grasp was synthesised for.
    pub hypothesis_probability: f64,
    /// The planner's blocked-way check says another hypothesis is in the fingers' way.
    pub blocked: bool,
    /// The target fits between the fingers opened for the grasp (`GraspModel::fits`); absent,
    /// true, in datasets collected before the model checked it.
    #[serde(default = "fits_by_default")]
    pub fits: bool,
    /// What the arm did: "lifted" or the failure's name.
    pub outcome: String,
    pub succeeded: bool,
    /// The arm's slip-draw probability (0 when the grasp failed before the draw).
    pub arm_probability: f32,
}

fn fits_by_default() -> bool {
    true
}

impl GraspSample {
    /// A grasp of quality 1 on a lone, unblocked target of 100 points that fits between the
    /// fingers, lifted or slipped: the building block of synthetic datasets (tests, examples).
    pub fn synthetic(scene_seed: u64, occlusion: f32, width: f32, succeeded: bool) -> GraspSample {
        GraspSample {
            scene_seed,
            task: "clearing".into(),
            occlusion,
            width,
            quality: 1.0,
            target_points: 100,
            target_patches: 1,
            grasp_height: 0.01,
            hypothesis_probability: 1.0,
            blocked: false,
            fits: true,
            outcome: if succeeded { "lifted" } else { "slipped" }.into(),
            succeeded,
            arm_probability: 0.0,
        }
    }
}

/// The arm's outcome by name: "lifted", "refused", or the failure's serde name (so a failure
/// the arm learns later is named without a change here).
fn outcome_name(effect: GraspEffect) -> String {
    match effect {
        GraspEffect::Lifted => "lifted".into(),
        GraspEffect::Refused(_) => "refused".into(),
        GraspEffect::Failed(failure) => match serde_json::to_value(failure) {
            Ok(serde_json::Value::String(name)) => name,
            Ok(serde_json::Value::Object(fields)) => {
                fields.keys().next().cloned().unwrap_or_default()
            }
            _ => "failed".into(),
        },
    }
}

/// The scenes' worlds and the learned perception, for collecting grasps scene by scene.
pub struct GraspCollector {
    opts: CollectOptions,
    catalogue: Catalogue,
    perception: jumble_perception::Perception,
    model: GraspModel,
}

impl GraspCollector {
    pub fn new(opts: CollectOptions) -> Result<GraspCollector, LabError> {
        let catalogue = opts.sim.catalogue.load().map_err(|e| LabError::Sim {
            seed: 0,
            message: e.to_string(),
        })?;
        let pair_model = jumble_sampler::pair_model(&opts.sampler)?;
        let perception =
            jumble_perception::Perception::new(opts.sampler.segmentation.clone(), pair_model)?;
        let model = GraspModel::new(opts.grasp.clone()).map_err(|e| LabError::Options {
            option: "grasp",
            reason: e.to_string(),
        })?;
        Ok(GraspCollector {
            opts,
            catalogue,
            perception,
            model,
        })
    }

    /// The grasps of scene (`task`, `seed`), each executed on a fresh copy of its world.
    pub fn scene(&mut self, task: Task, seed: u64) -> Result<Vec<GraspSample>, LabError> {
        let sim_error = |e: jumble_sim::SimError| LabError::Sim {
            seed,
            message: e.to_string(),
        };
        let (world, frame) = generate_scene(&self.opts.sim, &self.catalogue, task, seed)?;
        let states = world.object_states();
        let workspace = self.opts.sim.workspace.aabb();
        let view = camera_view(&frame, workspace, false);
        let out = self.perception.process(&view)?;
        let sampler = &self.opts.sampler;
        let budget_ms = self.opts.mcmc_budget_ms.unwrap_or(UNBOUNDED_MS).max(1.0);
        let request = LearnedRequest {
            history: &[],
            seed,
            deadline: Instant::now() + Duration::from_secs_f64(budget_ms / 1e3),
        };
        let (belief, _) = learned_belief_of(&view, out, sampler, &self.opts.grasp, &request)
            .map_err(|message| LabError::Sim { seed, message })?;
        let planned = self.planned_grasps(&belief, workspace.min[2])?;
        let mut samples = Vec::with_capacity(planned.len());
        for (k, grasp) in planned.into_iter().enumerate() {
            let mut world = World::from_states(&self.opts.sim, &self.catalogue, task, &states)
                .map_err(sim_error)?;
            let mut rng = Xoshiro256PlusPlus::seed_from_u64(jumble_types::seed::mix(&[
                seed, ARM_SALT, k as u64,
            ]));
            let opening = (grasp.width + self.opts.opening_margin).min(self.opts.max_opening);
            let result = world.execute_grasp(
                &GraspRequest {
                    centre: grasp.centre,
                    yaw: grasp.yaw,
                    opening,
                    grasp_z: grasp.grasp_z,
                    destination: Destination::Away,
                },
                &mut rng,
            );
            samples.push(GraspSample {
                scene_seed: seed,
                task: task.name().to_string(),
                outcome: outcome_name(result.effect),
                succeeded: result.is_success(),
                arm_probability: result.success_probability,
                ..grasp.sample
            });
        }
        Ok(samples)
    }

    /// The grasps the planner chooses among on `belief`, with their features (outcome unset).
    fn planned_grasps(&self, belief: &Belief, table_z: f32) -> Result<Vec<Planned>, LabError> {
        let grasp_error = |e: jumble_grasp::GraspError| LabError::Options {
            option: "grasp",
            reason: e.to_string(),
        };
        let Some(best) = (0..belief.particles.len()).max_by(|&a, &b| {
            belief.particles[a]
                .weight
                .total_cmp(&belief.particles[b].weight)
        }) else {
            return Ok(Vec::new());
        };
        let set = &belief.set;
        let points: Vec<[f32; 3]> = set.points.iter().map(|p| p.xyz).collect();
        let ranges: Vec<Range<u32>> = set.patches.iter().map(|p| p.point_range()).collect();
        let borders = jumble_grasp::wire::patch_borders(&set.patches);
        let cloud = PatchCloud::new(&points, &ranges).map_err(grasp_error)?;
        let distinct = Distinct::of(belief, best, self.opts.max_hypotheses);
        let occlusions: Vec<f32> = distinct
            .hyps
            .iter()
            .map(|h| hypothesis_occlusion(h, &borders, &[]).unwrap_or(1.0))
            .collect();
        let mut synthesizer = self.model.synthesizer();
        let grasps: Vec<Option<HypothesisGrasp>> = distinct
            .hyps
            .iter()
            .map(|h| synthesizer.synthesize(&cloud, h, table_z).ok())
            .collect();
        let index = ObstacleIndex::build(&cloud, &self.opts.grasp.blocking);
        let mut planned = Vec::new();
        for (a, grasp) in grasps.iter().enumerate() {
            if planned.len() >= self.opts.grasps_per_scene {
                break;
            }
            let Some(grasp) = grasp else { continue };
            let candidate = &grasp.candidate;
            if !self.model.fits_gripper(candidate) {
                continue;
            }
            // The target: the hypothesis of the most likely composition the grasp fits best.
            let target = distinct
                .best_composition
                .iter()
                .filter_map(|&i| grasps[i].as_ref().map(|g| (i, g)))
                .map(|(i, g)| (i, g, self.model.grasp_quality(candidate, g)))
                .max_by(|x, y| x.2.total_cmp(&y.2));
            let Some((i, target, quality)) = target.filter(|t| t.2 > 0.0) else {
                continue;
            };
            let blocked = index
                .is_blocked(candidate, &distinct.hyps[i])
                .map_err(grasp_error)?;
            planned.push(Planned {
                centre: candidate.centre,
                yaw: candidate.yaw,
                width: candidate.width,
                grasp_z: candidate.grasp_height,
                sample: GraspSample {
                    scene_seed: 0,
                    task: String::new(),
                    occlusion: occlusions[i],
                    width: candidate.width,
                    quality,
                    target_points: target.point_count,
                    target_patches: distinct.hyps[i].len() as u32,
                    grasp_height: candidate.grasp_height - table_z,
                    hypothesis_probability: distinct.prob[a],
                    blocked,
                    fits: self.model.fits(candidate, target),
                    outcome: String::new(),
                    succeeded: false,
                    arm_probability: 0.0,
                },
            });
        }
        Ok(planned)
    }
}

/// A grasp to execute and its features.
struct Planned {
    centre: [f32; 3],
    yaw: f32,
    width: f32,
    grasp_z: f32,
    sample: GraspSample,
}

/// The distinct hypotheses of a belief, most probable first (at most `max`, and every
/// hypothesis of the most likely composition), with their probabilities.
struct Distinct {
    hyps: Vec<Vec<u32>>,
    prob: Vec<f64>,
    /// Indices (into `hyps`) of the most likely composition's hypotheses.
    best_composition: Vec<usize>,
}

impl Distinct {
    fn of(belief: &Belief, best: usize, max: usize) -> Distinct {
        let mut index: HashMap<Vec<u32>, usize> = HashMap::new();
        let mut hyps: Vec<Vec<u32>> = Vec::new();
        let mut prob: Vec<f64> = Vec::new();
        let mut best_ids = Vec::new();
        for (k, particle) in belief.particles.iter().enumerate() {
            for h in hypotheses(&particle.labels) {
                let id = *index.entry(h.clone()).or_insert_with(|| {
                    hyps.push(h);
                    prob.push(0.0);
                    hyps.len() - 1
                });
                prob[id] += f64::from(particle.weight);
                if k == best {
                    best_ids.push(id);
                }
            }
        }
        let mut order: Vec<usize> = (0..hyps.len()).collect();
        order.sort_by(|&a, &b| prob[b].total_cmp(&prob[a]));
        let mut kept: Vec<usize> = order.iter().copied().take(max.max(1)).collect();
        for &id in &best_ids {
            if !kept.contains(&id) {
                kept.push(id);
            }
        }
        let slot: HashMap<usize, usize> = kept.iter().enumerate().map(|(s, &id)| (id, s)).collect();
        Distinct {
            best_composition: best_ids.iter().map(|id| slot[id]).collect(),
            prob: kept.iter().map(|&id| prob[id]).collect(),
            hyps: kept.into_iter().map(|id| hyps[id].clone()).collect(),
        }
    }
}

/// The non-empty hypotheses (sorted patch indices) of one composition's labels.
fn hypotheses(labels: &[u16]) -> Vec<Vec<u32>> {
    let n = labels.iter().map(|&l| l as usize + 1).max().unwrap_or(0);
    let mut out = vec![Vec::new(); n];
    for (patch, &l) in labels.iter().enumerate() {
        out[l as usize].push(patch as u32);
    }
    out.retain(|h| !h.is_empty());
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn outcomes_are_named_as_the_arm_spells_them() {
        use jumble_sim::GraspFailure;
        assert_eq!(outcome_name(GraspEffect::Lifted), "lifted");
        assert_eq!(
            outcome_name(GraspEffect::Failed(GraspFailure::Empty)),
            "empty"
        );
        let blocked = GraspFailure::Blocked { object: 3 };
        assert_eq!(outcome_name(GraspEffect::Failed(blocked)), "blocked");
    }

    #[test]
    fn hypotheses_group_patches_by_label() {
        assert_eq!(
            hypotheses(&[1, 0, 1, 3]),
            vec![vec![1], vec![0, 2], vec![3]]
        );
        assert!(hypotheses(&[]).is_empty());
    }

    /// Two simulated scenes end to end: perception, belief, grasps, the arm.
    #[test]
    fn two_scenes_give_executed_grasps_with_features() {
        let mut collector = GraspCollector::new(CollectOptions::default()).expect("defaults");
        let mut all = Vec::new();
        for (task, seed) in [(Task::Clearing, 6_000_000), (Task::Search, 6_000_001)] {
            all.extend(collector.scene(task, seed).expect("scene"));
        }
        assert!(all.len() >= 4, "{} grasps", all.len());
        for s in &all {
            assert!((0.0..=1.0).contains(&s.occlusion), "{s:?}");
            assert!(s.width > 0.0 && s.width <= 0.04, "{s:?}");
            assert!(s.quality > 0.0 && s.quality <= 1.0, "{s:?}");
            assert!(s.target_points >= 3 && s.target_patches >= 1, "{s:?}");
            assert_eq!(s.succeeded, s.outcome == "lifted", "{s:?}");
        }
    }
}
