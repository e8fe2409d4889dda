//! Training the pair model on simulated scenes with ground truth (`jumble train-pairs`).
//!
//! Scene i uses simulator seed `seed + i` and task `tasks[i % tasks.len()]` (by default
//! alternating table clearing and object search, which has the multi-coloured compounds). The
//! first scenes fit the logistic weights, the last `calibration_fraction` of them fit the Platt
//! calibration (held out from the weights); [`jumble_perception::train`] does the fitting.
//! Everything is deterministic for a seed.

use std::time::Instant;

use jumble_perception::model::TrainingInfo;
use jumble_perception::{
    HeldOutScores, PairExamples, PairModel, Perception, PerceptionConfig, Split,
};
use jumble_sim::SimConfig;
use jumble_types::Task;
use serde::Serialize;

use crate::LabError;
use crate::scene::{Scenes, check_seed_range, summary};

/// Default first training seed (held-out evaluation uses 2_000_000 and up).
pub const DEFAULT_TRAIN_SEED: u64 = 1_000_000;

/// Default first training seed on the household catalogue: clear of the brick model's training
/// seeds (1_000_000..), the tuning range (2_000_000..), and the scenes `jumble experiment --seed
/// S` plays (S * 1_000_003 + k), so no brick scene of any evaluation shares its seed.
pub const DEFAULT_HOUSEHOLD_TRAIN_SEED: u64 = 4_500_000;

/// Salt of the per-scene seed that subsamples the non-connection pairs.
const SUBSAMPLE_SALT: u64 = 0x0DD5_EED5;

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

impl TrainOptions {
    /// The error names the first bad option.
    pub fn check(&self) -> Result<(), LabError> {
        let bad = |option, reason: &str| {
            Err(LabError::Options {
                option,
                reason: reason.into(),
            })
        };
        if self.scenes < 2 {
            return bad("scenes", "at least 2 (fit and calibration scenes)");
        }
        if !(self.calibration_fraction > 0.0 && self.calibration_fraction < 1.0) {
            return bad("calibration_fraction", "must be in (0, 1)");
        }
        check_seed_range(self.seed, self.scenes, &self.tasks)?;
        if !(self.l2.is_finite() && self.l2 >= 0.0) {
            return bad("l2", "must be finite and >= 0");
        }
        Ok(())
    }

    /// Scenes that fit the calibration: at least one, and at least one scene left to fit.
    fn calibration_scenes(&self) -> u32 {
        ((self.scenes as f64 * self.calibration_fraction).round() as u32).clamp(1, self.scenes - 1)
    }
}

#[derive(Clone, Debug, Serialize)]
pub struct TrainReport {
    pub scenes: u32,
    /// The catalogue the scenes were built from.
    pub catalogue: String,
    pub fit_scenes: u32,
    pub calibration_scenes: u32,
    pub connected: HeldOutScores,
    pub other: HeldOutScores,
    pub elapsed_s: f64,
}

/// Train a pair model. `progress` receives one line per finished scene.
pub fn train(
    opts: &TrainOptions,
    progress: &mut dyn FnMut(&str),
) -> Result<(PairModel, TrainReport), LabError> {
    opts.check()?;
    let start = Instant::now();
    let calibration_scenes = opts.calibration_scenes();
    let fit_scenes = opts.scenes - calibration_scenes;
    let examples = collect_examples(opts, fit_scenes, progress)?;
    let [(cp, cpos), (op, opos)] = examples.fit_counts();
    let training = TrainingInfo {
        seed: opts.seed,
        scenes: opts.scenes,
        fit_scenes,
        calibration_scenes,
        tasks: opts.tasks.iter().map(|t| t.name().to_string()).collect(),
        catalogue: opts.sim.catalogue.name(),
        connected_pairs: cp,
        connected_positives: cpos,
        other_pairs: op,
        other_positives: opos,
        l2: opts.l2,
        segmentation: Some(opts.perception.clone()),
    };
    let fit = examples.fit(opts.l2, training)?;
    Ok((
        fit.model,
        TrainReport {
            scenes: opts.scenes,
            catalogue: opts.sim.catalogue.name(),
            fit_scenes,
            calibration_scenes,
            connected: fit.connected,
            other: fit.other,
            elapsed_s: start.elapsed().as_secs_f64(),
        },
    ))
}

/// The pair examples of every training scene; the first `fit_scenes` fit the weights.
fn collect_examples(
    opts: &TrainOptions,
    fit_scenes: u32,
    progress: &mut dyn FnMut(&str),
) -> Result<PairExamples, LabError> {
    let scenes = Scenes::new(&opts.sim, opts.seed)?;
    let mut perception = Perception::new(opts.perception.clone(), PairModel::neutral())?;
    let mut examples = PairExamples::default();
    for i in 0..opts.scenes {
        let seed = opts.seed + i as u64;
        let task = opts.tasks[i as usize % opts.tasks.len()];
        let (frame, out) = scenes.perceive(&mut perception, task, seed, false)?;
        let split = if i < fit_scenes {
            Split::Fit
        } else {
            Split::Calibration
        };
        examples.add_frame(
            perception.last_graph(),
            &out,
            &frame.labels,
            split,
            opts.other_pairs_per_scene,
            seed ^ SUBSAMPLE_SALT,
        );
        progress(&format!(
            "scene {}/{} seed {seed} {task:?}: {}",
            i + 1,
            opts.scenes,
            summary(&out)
        ));
    }
    Ok(examples)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::{EvalOptions, evaluate};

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
        assert_eq!(m1.training.catalogue, "bricks");
        assert_eq!(r1.catalogue, "bricks");
        let reloaded = PairModel::from_json_str(&m1.to_json_string(), "trained").expect("parse");
        assert_eq!(reloaded, m1);

        let overlapping = EvalOptions {
            scenes: 3,
            seed: 4_099_999,
            ..EvalOptions::default()
        };
        assert!(matches!(
            evaluate(&m1, &overlapping, &mut |_| {}),
            Err(LabError::Options { option: "seed", .. })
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
            Err(LabError::Options {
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
            Err(LabError::Options { option: "seed", .. })
        ));
        let negative = TrainOptions {
            l2: -1.0,
            ..TrainOptions::default()
        };
        assert!(matches!(
            train(&negative, &mut |_| {}),
            Err(LabError::Options { option: "l2", .. })
        ));
    }
}
