//! Training the pair model on simulated scenes with ground truth (`jumble train-pairs`).
//!
//! Scene i uses simulator seed `seed + i` and task `tasks[i % tasks.len()]` (by default
//! alternating table clearing and object search, which has the multi-coloured compounds). The first scenes fit the logistic
//! weights, the last `calibration_fraction` of them fit the Platt calibration (held out from
//! the weights). A pair's target is whether both patches' majority ground-truth labels agree.
//! Everything is deterministic for a seed.

use std::time::Instant;

use jumble_sim::{Catalogue, Frame, Scene, SimConfig};
use jumble_types::Task;
use jumble_types::belief::pair_index;
use rand::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;
use serde::Serialize;

use crate::features::{N_FEATURES, pair_features};
use crate::metrics::{brier, expected_calibration_error, roc_auc};
use crate::model::{
    LogisticModel, ModelError, PairModel, TrainingInfo, default_interactions, fit_logistic,
    fit_platt,
};
use crate::{NO_PATCH, Perception, PerceptionConfig, PerceptionError, PerceptionOutput};

/// Default first training seed (held-out evaluation uses 2_000_000 and up).
pub const DEFAULT_TRAIN_SEED: u64 = 1_000_000;

#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error("option {option}: {reason}")]
    Options {
        option: &'static str,
        reason: String,
    },
    #[error("simulator, seed {seed}: {message}")]
    Sim { seed: u64, message: String },
    #[error("perception: {0}")]
    Perception(#[from] PerceptionError),
    #[error("{0}")]
    Model(#[from] ModelError),
}

#[derive(Clone, Debug)]
pub struct TrainOptions {
    pub scenes: u32,
    pub seed: u64,
    /// Scene i is of task `tasks[i % tasks.len()]`.
    pub tasks: Vec<Task>,
    /// Fraction of the scenes (the last ones) that fit the Platt calibration.
    pub calibration_fraction: f64,
    /// L2 penalty per unit of sample weight.
    pub l2: f64,
    /// Non-connection pairs kept per scene (uniformly subsampled, reweighted).
    pub other_pairs_per_scene: usize,
    pub perception: PerceptionConfig,
    pub sim: SimConfig,
}

impl Default for TrainOptions {
    fn default() -> Self {
        TrainOptions {
            scenes: 200,
            seed: DEFAULT_TRAIN_SEED,
            tasks: vec![Task::Clearing, Task::Search],
            calibration_fraction: 0.25,
            l2: 1e-4,
            other_pairs_per_scene: 2000,
            perception: PerceptionConfig::default(),
            sim: SimConfig::default(),
        }
    }
}

/// Scores of one model on its held-out calibration scenes (after calibration).
#[derive(Clone, Debug, Default, Serialize)]
pub struct HeldOutScores {
    pub pairs: usize,
    pub positives: usize,
    pub auc: Option<f64>,
    pub brier: Option<f64>,
    pub ece: Option<f64>,
}

#[derive(Clone, Debug, Serialize)]
pub struct TrainReport {
    pub scenes: u32,
    pub fit_scenes: u32,
    pub calibration_scenes: u32,
    pub connected: HeldOutScores,
    pub other: HeldOutScores,
    pub elapsed_s: f64,
}

/// Generate the scene for (`task`, `seed`) and render one frame (render noise seeded from the
/// scene seed too).
pub fn render_scene(
    sim: &SimConfig,
    catalogue: &Catalogue,
    task: Task,
    seed: u64,
) -> Result<Frame, TrainError> {
    let world = Scene::generate(sim, catalogue, task, seed).map_err(|e| TrainError::Sim {
        seed,
        message: e.to_string(),
    })?;
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed ^ 0xF4A3_E5C1_0B1D_2C37);
    Ok(world.camera().render_frame(&world.snapshot(), &mut rng))
}

/// Ground-truth majority label of each patch: (label, pixels with that label, pixels).
pub fn patch_majorities(out: &PerceptionOutput, labels: &[u16]) -> Vec<(u16, u32, u32)> {
    let n = out.patches.len();
    let mut pairs: Vec<(u16, u16)> = out
        .patch_of_pixel
        .iter()
        .zip(labels)
        .filter(|(p, _)| **p != NO_PATCH)
        .map(|(&p, &l)| (p, l))
        .collect();
    pairs.sort_unstable();
    let mut result = vec![(0u16, 0u32, 0u32); n];
    let mut i = 0;
    while i < pairs.len() {
        let (p, l) = pairs[i];
        let mut j = i;
        while j < pairs.len() && pairs[j] == (p, l) {
            j += 1;
        }
        let run = (j - i) as u32;
        let r = &mut result[p as usize];
        r.2 += run;
        if run > r.1 {
            r.0 = l;
            r.1 = run;
        }
        i = j;
    }
    result
}

#[derive(Default)]
struct Rows {
    x: Vec<f32>,
    y: Vec<bool>,
    w: Vec<f32>,
}

impl Rows {
    fn push(&mut self, f: &[f32], y: bool, w: f32) {
        self.x.extend_from_slice(f);
        self.y.push(y);
        self.w.push(w);
    }
}

/// Train a pair model. `progress` receives one line per finished scene.
pub fn train(
    opts: &TrainOptions,
    progress: &mut dyn FnMut(&str),
) -> Result<(PairModel, TrainReport), TrainError> {
    if opts.scenes < 2 {
        return Err(TrainError::Options {
            option: "scenes",
            reason: "at least 2 (fit and calibration scenes)".into(),
        });
    }
    if !(opts.calibration_fraction > 0.0 && opts.calibration_fraction < 1.0) {
        return Err(TrainError::Options {
            option: "calibration_fraction",
            reason: "must be in (0, 1)".into(),
        });
    }
    if opts.tasks.is_empty() {
        return Err(TrainError::Options {
            option: "tasks",
            reason: "at least one task".into(),
        });
    }
    if opts.seed.checked_add(opts.scenes as u64).is_none() {
        return Err(TrainError::Options {
            option: "seed",
            reason: "seed + scenes overflows".into(),
        });
    }
    let start = Instant::now();
    let calibration_scenes =
        ((opts.scenes as f64 * opts.calibration_fraction).round() as u32).clamp(1, opts.scenes - 1);
    let fit_scenes = opts.scenes - calibration_scenes;
    let catalogue = Catalogue::embedded().map_err(|e| TrainError::Sim {
        seed: opts.seed,
        message: e.to_string(),
    })?;
    let mut perception = Perception::new(opts.perception.clone(), PairModel::neutral())?;
    let workspace = opts.sim.workspace.aabb();
    let table_z = workspace.min[2];
    let mut sets: [[Rows; 2]; 2] = Default::default(); // [fit, calibration][connected, other]
    let mut feats = vec![0.0f32; N_FEATURES];
    // The layout of the trained model: base features plus their interaction products.
    let mut layout = PairModel::neutral();
    layout.interactions = default_interactions();
    let dim = layout.dim();
    let mut expanded = vec![0.0f32; dim];
    for i in 0..opts.scenes {
        let seed = opts.seed + i as u64;
        let task = opts.tasks[i as usize % opts.tasks.len()];
        let frame = render_scene(&opts.sim, &catalogue, task, seed)?;
        let out = perception.process(
            &frame.points,
            frame.width as usize,
            frame.height as usize,
            &frame.world_from_camera,
            &workspace,
            table_z,
        )?;
        let major = patch_majorities(&out, &frame.labels);
        let graph = perception.last_graph();
        let n = out.patches.len();
        let split = usize::from(i >= fit_scenes);
        let mut others = Vec::new();
        for a in 0..n {
            for b in a + 1..n {
                if graph.is_connection(a, b) {
                    pair_features(graph, a, b, &mut feats);
                    layout.expand(&feats, &mut expanded);
                    sets[split][0].push(&expanded, major[a].0 == major[b].0, 1.0);
                } else {
                    others.push((a, b));
                }
            }
        }
        // Uniform subsample of the other pairs, reweighted to stand for all of them.
        let keep = opts.other_pairs_per_scene.min(others.len());
        if keep > 0 {
            let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed ^ 0x0DD5_EED5);
            for k in 0..keep {
                let j = rng.random_range(k..others.len());
                others.swap(k, j);
            }
            let w = others.len() as f32 / keep as f32;
            others.truncate(keep);
            others.sort_unstable_by_key(|&(a, b)| pair_index(n, a, b));
            for &(a, b) in &others {
                pair_features(graph, a, b, &mut feats);
                layout.expand(&feats, &mut expanded);
                sets[split][1].push(&expanded, major[a].0 == major[b].0, w);
            }
        }
        progress(&format!(
            "scene {}/{} seed {seed} {task:?}: {n} patches, {} connections, {:.1} ms",
            i + 1,
            opts.scenes,
            out.connections.len(),
            out.timings.total_ms
        ));
    }
    let [fit, calib] = &sets;
    let mut models = Vec::new();
    let mut scores = Vec::new();
    for kind in 0..2 {
        let name = if kind == 0 { "connected" } else { "other" };
        let mut m = fit_logistic(&fit[kind].x, dim, &fit[kind].y, &fit[kind].w, opts.l2)
            .map_err(|e| ModelError::Fit(format!("{name} pairs: {e}")))?;
        let c = &calib[kind];
        let raw: Vec<f32> = (0..c.y.len())
            .map(|r| m.score(&c.x[r * dim..(r + 1) * dim]))
            .collect();
        let (a, b) = fit_platt(&raw, &c.y, &c.w);
        m.platt_a = a;
        m.platt_b = b;
        scores.push(held_out(&m, c, dim));
        models.push(m);
    }
    let other = models
        .pop()
        .ok_or_else(|| ModelError::Fit("no model".into()))?;
    let connected = models
        .pop()
        .ok_or_else(|| ModelError::Fit("no model".into()))?;
    let count = |r: &Rows| (r.y.len() as u64, r.y.iter().filter(|&&y| y).count() as u64);
    let (cp, cpos) = count(&fit[0]);
    let (op, opos) = count(&fit[1]);
    let model = PairModel {
        format: crate::model::MODEL_FORMAT.into(),
        version: crate::model::MODEL_VERSION,
        features: crate::features::FEATURE_NAMES
            .iter()
            .map(|s| s.to_string())
            .collect(),
        interactions: layout.interactions.clone(),
        connected,
        other,
        training: TrainingInfo {
            seed: opts.seed,
            scenes: opts.scenes,
            fit_scenes,
            calibration_scenes,
            tasks: opts
                .tasks
                .iter()
                .map(|t| format!("{t:?}").to_lowercase())
                .collect(),
            connected_pairs: cp,
            connected_positives: cpos,
            other_pairs: op,
            other_positives: opos,
            l2: opts.l2,
        },
    };
    let other_scores = scores.pop().unwrap_or_default();
    let connected_scores = scores.pop().unwrap_or_default();
    Ok((
        model,
        TrainReport {
            scenes: opts.scenes,
            fit_scenes,
            calibration_scenes,
            connected: connected_scores,
            other: other_scores,
            elapsed_s: start.elapsed().as_secs_f64(),
        },
    ))
}

fn held_out(m: &LogisticModel, rows: &Rows, dim: usize) -> HeldOutScores {
    let p: Vec<f32> = (0..rows.y.len())
        .map(|r| m.probability(&rows.x[r * dim..(r + 1) * dim]))
        .collect();
    HeldOutScores {
        pairs: rows.y.len(),
        positives: rows.y.iter().filter(|&&y| y).count(),
        auc: roc_auc(&p, &rows.y),
        brier: brier(&p, &rows.y),
        ece: expected_calibration_error(&p, &rows.y, 10),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::{EvalOptions, evaluate};

    fn frame(task: Task, seed: u64) -> Frame {
        let sim = SimConfig::default();
        let catalogue = Catalogue::embedded().expect("embedded catalogue");
        render_scene(&sim, &catalogue, task, seed).expect("scene")
    }

    /// One rendered search scene through the pipeline: pure patches, deterministic output, and
    /// the same result without the table height (RANSAC, as for a replayed unlabelled PCD).
    #[test]
    fn simulated_frame_pure_deterministic_and_replayable() {
        let f = frame(Task::Search, 4_000_000);
        let ws = SimConfig::default().workspace.aabb();
        let (w, h) = (f.width as usize, f.height as usize);
        let mut p = Perception::with_defaults().expect("shipped model");
        let out = p
            .process(&f.points, w, h, &f.world_from_camera, &ws, 0.0)
            .expect("valid frame");
        assert!(out.patches.len() >= 5, "{} patches", out.patches.len());
        let major = patch_majorities(&out, &f.labels);
        let purity: f64 = major
            .iter()
            .map(|&(_, m, t)| m as f64 / t as f64)
            .sum::<f64>()
            / major.len() as f64;
        assert!(purity > 0.97, "purity {purity}");
        assert!(!out.connections.is_empty());
        let again = p
            .process(&f.points, w, h, &f.world_from_camera, &ws, 0.0)
            .expect("valid frame");
        assert_eq!(again.patch_of_pixel, out.patch_of_pixel);
        assert_eq!(again.pair_probabilities, out.pair_probabilities);
        // No labels, no table height: the RANSAC plane is the table and the patches barely move.
        let replay = p
            .process(&f.points, w, h, &f.world_from_camera, &ws, f32::NAN)
            .expect("valid frame");
        let plane = replay.plane.expect("table plane");
        assert_eq!(plane.source, crate::PlaneSource::Ransac);
        assert!(
            plane.offset.abs() < 0.003 && plane.normal[2] > 0.99,
            "{plane:?}"
        );
        let same = replay
            .patch_of_pixel
            .iter()
            .zip(&out.patch_of_pixel)
            .filter(|(a, b)| (**a == NO_PATCH) == (**b == NO_PATCH))
            .count();
        assert!(same as f64 > 0.99 * out.patch_of_pixel.len() as f64);
    }

    #[test]
    fn training_is_deterministic_and_evaluation_refuses_training_seeds() {
        let opts = TrainOptions {
            scenes: 2,
            seed: 4_100_000,
            other_pairs_per_scene: 300,
            ..TrainOptions::default()
        };
        let (m1, r1) = train(&opts, &mut |_| {}).expect("train");
        let (m2, _) = train(&opts, &mut |_| {}).expect("train");
        assert_eq!(m1, m2);
        assert_eq!((r1.fit_scenes, r1.calibration_scenes), (1, 1));
        assert_eq!(m1.training.seed, 4_100_000);
        let reloaded = PairModel::from_json_str(&m1.to_json_string(), "trained").expect("parse");
        assert_eq!(reloaded, m1);

        let overlapping = EvalOptions {
            scenes: 3,
            seed: 4_099_999,
            ..EvalOptions::default()
        };
        assert!(matches!(
            evaluate(&m1, &overlapping, &mut |_| {}),
            Err(TrainError::Options { option: "seed", .. })
        ));
        let held_out = EvalOptions {
            scenes: 1,
            seed: 4_200_000,
            tasks: vec![Task::Clearing],
            ..EvalOptions::default()
        };
        let report = evaluate(&m1, &held_out, &mut |_| {}).expect("evaluate");
        let m = &report.overall;
        assert_eq!(m.frames, 1);
        assert!(m.purity > 0.9 && m.purity <= 1.0);
        assert!(m.best_precision <= 1.0 && m.best_recall <= 1.0);
        assert!(m.pair_auc_all.is_some_and(|a| (0.0..=1.0).contains(&a)));
        assert_eq!(report.by_task.len(), 1);
    }

    #[test]
    fn bad_training_options() {
        let one = TrainOptions {
            scenes: 1,
            ..TrainOptions::default()
        };
        assert!(matches!(
            train(&one, &mut |_| {}),
            Err(TrainError::Options {
                option: "scenes",
                ..
            })
        ));
        let overflow = TrainOptions {
            seed: u64::MAX,
            ..TrainOptions::default()
        };
        assert!(matches!(
            train(&overflow, &mut |_| {}),
            Err(TrainError::Options { option: "seed", .. })
        ));
    }
}
