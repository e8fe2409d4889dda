//! Evaluation on held-out simulated scenes (`jumble eval-perception`): every task's scenes
//! through the perception, scored against the simulator's labels by
//! [`jumble_perception::eval`] (whose docs define the metrics), and the belief over
//! compositions sampled from them ([`crate::compositions`]), pooled per task and over all.

use jumble_composition::PairEvidence;
use jumble_perception::{EvalMetrics, Evaluation, PairModel, Perception, PerceptionConfig};
use jumble_sim::SimConfig;
use jumble_types::Task;
use serde::Serialize;

use crate::LabError;
use crate::compositions::{CompositionMetrics, CompositionTally};
use crate::scene::{Scenes, check_seed_range, summary};

/// Default first evaluation seed (training uses 1_000_000 and up).
pub const DEFAULT_EVAL_SEED: u64 = 2_000_000;

#[derive(Clone, Debug)]
pub struct EvalOptions {
    /// Scenes per task.
    pub scenes: u32,
    pub seed: u64,
    pub tasks: Vec<Task>,
    /// Pass NaN as the table height so that the RANSAC plane is used (as for real frames).
    pub unknown_table: bool,
    /// What the report calls the model (e.g. `in-domain`, `transfer` or its file).
    pub model_name: String,
    pub perception: PerceptionConfig,
    pub sim: SimConfig,
    /// How the MCMC weighs the pair probabilities (the deployment's `[sampler.belief]`).
    pub evidence: PairEvidence,
}

impl Default for EvalOptions {
    fn default() -> Self {
        EvalOptions {
            scenes: 50,
            seed: DEFAULT_EVAL_SEED,
            tasks: vec![Task::Clearing, Task::Search],
            unknown_table: false,
            model_name: "in-domain".into(),
            perception: PerceptionConfig::default(),
            sim: SimConfig::default(),
            evidence: PairEvidence::default(),
        }
    }
}

impl EvalOptions {
    /// The error names the first bad option; seeds that overlap `model`'s training seeds are
    /// refused (the scores would not be held out).
    pub fn check(&self, model: &PairModel) -> Result<(), LabError> {
        if self.scenes == 0 {
            return Err(LabError::Options {
                option: "scenes",
                reason: "at least 1".into(),
            });
        }
        let end = check_seed_range(self.seed, self.scenes, &self.tasks)?;
        let t = &model.training;
        let train_end = t.seed.saturating_add(t.scenes as u64);
        if t.scenes > 0 && self.seed < train_end && t.seed < end {
            return Err(LabError::Options {
                option: "seed",
                reason: format!(
                    "evaluation seeds {}..{end} overlap the model's training seeds {}..{train_end}",
                    self.seed, t.seed
                ),
            });
        }
        Ok(())
    }
}

#[derive(Clone, Debug, Serialize)]
pub struct TaskMetrics {
    pub task: String,
    #[serde(flatten)]
    pub metrics: EvalMetrics,
    pub compositions: CompositionMetrics,
}

/// The evaluation report: the metrics over all tasks at the top level, then per task.
#[derive(Clone, Debug, Serialize)]
pub struct EvalReport {
    pub scenes_per_task: u32,
    pub seed: u64,
    pub unknown_table: bool,
    /// The catalogue of the evaluation scenes.
    pub catalogue: String,
    pub model: String,
    /// The catalogue of the model's training scenes.
    pub model_training_catalogue: String,
    pub model_training_seed: u64,
    pub model_training_scenes: u32,
    /// The MCMC's weight of the pairs that cannot be directly connected (1 = the paper's).
    pub indirect_pair_weight: f64,
    #[serde(flatten)]
    pub overall: EvalMetrics,
    pub compositions: CompositionMetrics,
    pub by_task: Vec<TaskMetrics>,
}

/// Evaluate `model` on `opts.scenes` held-out scenes per task. Refuses seeds that overlap the
/// model's training seeds. `progress` receives one line per scene.
pub fn evaluate(
    model: &PairModel,
    opts: &EvalOptions,
    progress: &mut dyn FnMut(&str),
) -> Result<EvalReport, LabError> {
    opts.check(model)?;
    let scenes = Scenes::new(&opts.sim, opts.seed)?;
    let mut perception = Perception::new(opts.perception.clone(), model.clone())?;
    let mut overall = Evaluation::default();
    let mut overall_compositions = CompositionTally::default();
    let mut by_task = Vec::new();
    for &task in &opts.tasks {
        let mut evaluation = Evaluation::default();
        let mut compositions = CompositionTally::default();
        for i in 0..opts.scenes {
            let seed = opts.seed + i as u64;
            let (frame, out) = scenes.perceive(&mut perception, task, seed, opts.unknown_table)?;
            evaluation.add_frame(&out, &frame.labels, opts.perception.min_patch_pixels);
            compositions.add_frame(&out, &frame.labels, seed, &opts.evidence)?;
            progress(&format!(
                "{task:?} scene {}/{} seed {seed}: {}",
                i + 1,
                opts.scenes,
                summary(&out)
            ));
        }
        overall.merge(&evaluation);
        overall_compositions.merge(&compositions);
        by_task.push(TaskMetrics {
            task: task.name().to_string(),
            metrics: evaluation.metrics(),
            compositions: compositions.metrics(),
        });
    }
    Ok(EvalReport {
        scenes_per_task: opts.scenes,
        seed: opts.seed,
        unknown_table: opts.unknown_table,
        catalogue: opts.sim.catalogue.name(),
        model: opts.model_name.clone(),
        model_training_catalogue: model.training.catalogue.clone(),
        model_training_seed: model.training.seed,
        model_training_scenes: model.training.scenes,
        indirect_pair_weight: opts.evidence.indirect_pair_weight,
        overall: overall.metrics(),
        compositions: overall_compositions.metrics(),
        by_task,
    })
}
