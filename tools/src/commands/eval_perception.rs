//! `jumble eval-perception`: oversegmentation and pair-probability quality on held-out
//! simulated scenes (seeds never used in training; overlaps with the model's training seeds are
//! refused). Reports patch purity, patches per object, split / merged objects, the object
//! precision / recall of the best segmentation (components over connections with P > 0.5),
//! pair ROC AUC, Brier score and ECE (10 bins) for the possible direct connections and for all
//! pairs, and per-stage timings. `--json` prints one object (`purity`, `patches_per_object`,
//! `pair_auc`, `brier`, `ece`, `ms_p50`, ..., and `by_task`). Exit code 2 for bad options or
//! input files.
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use jumble_perception::eval::{DEFAULT_EVAL_SEED, EvalMetrics, EvalOptions, evaluate};
use jumble_perception::train::TrainError;
use jumble_perception::{PairModel, PerceptionConfig};
use jumble_types::Task;

const EXIT_BAD_INPUT: u8 = 2;

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum TaskArg {
    Clearing,
    Search,
    Both,
}

impl TaskArg {
    pub fn tasks(self) -> Vec<Task> {
        match self {
            TaskArg::Clearing => vec![Task::Clearing],
            TaskArg::Search => vec![Task::Search],
            TaskArg::Both => vec![Task::Clearing, Task::Search],
        }
    }
}

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Held-out scenes per task.
    #[arg(long, default_value_t = 50)]
    scenes: u32,
    /// First simulator seed (must not overlap the model's training seeds).
    #[arg(long, default_value_t = DEFAULT_EVAL_SEED)]
    seed: u64,
    /// Pair model file (default: the shipped model).
    #[arg(long)]
    model: Option<PathBuf>,
    /// Simulator config (JSON `SimConfig` fields, missing fields take defaults), e.g. denser
    /// scenes: `{"scene": {"clearing_objects": [16, 20]}}`.
    #[arg(long)]
    sim_config: Option<PathBuf>,
    /// Perception config (JSON, `PerceptionConfig` fields).
    #[arg(long)]
    config: Option<PathBuf>,
    #[arg(long, value_enum, default_value_t = TaskArg::Both)]
    task: TaskArg,
    /// Hide the table height from the pipeline (RANSAC plane, as for replayed real frames).
    #[arg(long)]
    unknown_table: bool,
    /// One JSON object on standard output.
    #[arg(long)]
    json: bool,
    /// No per-scene progress on standard error.
    #[arg(long)]
    quiet: bool,
}

fn bad_input(message: impl std::fmt::Display) -> ExitCode {
    eprintln!("jumble eval-perception: {message}");
    ExitCode::from(EXIT_BAD_INPUT)
}

fn print_metrics(name: &str, m: &EvalMetrics) {
    let show = |v: Option<f64>| v.map_or("-".to_string(), |x| format!("{x:.4}"));
    println!(
        "{name}: {} frames, {:.1} patches/frame",
        m.frames, m.patches_per_frame
    );
    println!(
        "  patches: purity {:.4} ({:.1}% >= 0.95), {:.2} per object; objects split {:.3} merged {:.3}",
        m.purity,
        100.0 * m.pure_patches,
        m.patches_per_object,
        m.patch_objects_split,
        m.patch_objects_merged
    );
    println!(
        "  connections: {} pairs ({} same): AUC {}, Brier {}, ECE {}",
        m.connection_pairs,
        m.connection_positives,
        show(m.pair_auc),
        show(m.brier),
        show(m.ece)
    );
    println!(
        "  all pairs: {} pairs ({} same): AUC {}, Brier {}, ECE {}",
        m.all_pairs,
        m.all_positives,
        show(m.pair_auc_all),
        show(m.brier_all),
        show(m.ece_all)
    );
    println!(
        "  best segmentation: precision {:.3}, recall {:.3}, objects split {:.3} merged {:.3} (of {})",
        m.best_precision, m.best_recall, m.objects_split, m.objects_merged, m.objects
    );
    let s = &m.stage_ms_p50;
    println!(
        "  ms: p50 {:.2} p90 {:.2} max {:.2}; stage p50: preprocess {:.2}, normals {:.2}, segment {:.2}, graph {:.2}, pairs {:.2}; truncated frames {}",
        m.ms_p50,
        m.ms_p90,
        m.ms_max,
        s.preprocess_ms,
        s.normals_ms,
        s.segment_ms,
        s.graph_ms,
        s.pairs_ms,
        m.truncated_frames
    );
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let model = match &args.model {
        Some(path) => match PairModel::load(path) {
            Ok(m) => m,
            Err(e) => return Ok(bad_input(e)),
        },
        None => PairModel::embedded().context("the shipped pair model")?,
    };
    let perception = match &args.config {
        Some(path) => match super::train_pairs::read_config(path) {
            Ok(c) => c,
            Err(e) => return Ok(bad_input(e)),
        },
        None => PerceptionConfig::default(),
    };
    let tasks = args.task.tasks();
    let sim = match &args.sim_config {
        Some(path) => match super::train_pairs::read_sim_config(path) {
            Ok(c) => c,
            Err(e) => return Ok(bad_input(e)),
        },
        None => jumble_sim::SimConfig::default(),
    };
    let opts = EvalOptions {
        scenes: args.scenes,
        seed: args.seed,
        tasks,
        unknown_table: args.unknown_table,
        perception,
        sim,
    };
    let quiet = args.quiet;
    let mut progress = |line: &str| {
        if !quiet {
            eprintln!("{line}");
        }
    };
    let report = match evaluate(&model, &opts, &mut progress) {
        Ok(r) => r,
        Err(TrainError::Options { option, reason }) => {
            return Ok(bad_input(format!("--{option}: {reason}")));
        }
        Err(e) => return Err(e).context("evaluating perception"),
    };
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!(
            "held-out seeds {}..{} per task (model trained on seeds {}..{}){}",
            report.seed,
            report.seed + report.scenes_per_task as u64,
            report.model_training_seed,
            report.model_training_seed + report.model_training_scenes as u64,
            if report.unknown_table {
                ", table height unknown (RANSAC)"
            } else {
                ""
            }
        );
        print_metrics("all tasks", &report.overall);
        for t in &report.by_task {
            print_metrics(&t.task, &t.metrics);
        }
    }
    Ok(ExitCode::SUCCESS)
}
