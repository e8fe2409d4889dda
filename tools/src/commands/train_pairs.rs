//! `jumble train-pairs`: fit the patch-pair same-object model on simulated scenes with ground
//! truth and write it as a small JSON file (the shipped default is
//! services/libs/perception/data/pair_model.json). Scene i uses simulator seed `seed + i`,
//! alternating table clearing and object search (`--task` to train on one task only); the
//! output is deterministic for a seed. `--catalogue household` trains the transfer model
//! (services/libs/perception/data/pair_model_transfer.json) on household objects instead of
//! the bricks.
//! Keep training seeds disjoint from the evaluation seeds (`eval-perception` refuses overlaps).
//! Exit code 2 for bad options or a bad config file.
use std::path::{Path, PathBuf};

use anyhow::Context;
use jumble_lab::train::{
    DEFAULT_HOUSEHOLD_TRAIN_SEED, DEFAULT_TRAIN_SEED, TrainOptions, TrainReport, train,
};
use jumble_sim::CatalogueChoice;

use super::scene_inputs::{SceneArgs, lab_failure, print_report, progress, score};
use crate::{BadInput, CliResult, ensure_input};

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Simulated training scenes (the last quarter fits the calibration).
    #[arg(long, default_value_t = 200)]
    scenes: u32,
    /// First simulator seed (default 1000000 on the bricks, 4500000 on the household
    /// catalogue).
    #[arg(long)]
    seed: Option<u64>,
    /// The objects of the scenes: bricks, household, or a catalogue file (overrides the
    /// simulator config's `catalogue`).
    #[arg(long)]
    catalogue: Option<CatalogueChoice>,
    /// Where to write the model (JSON).
    #[arg(long)]
    out: PathBuf,
    #[command(flatten)]
    inputs: SceneArgs,
    /// Fraction of the scenes held out from the weights to fit the Platt calibration.
    #[arg(long, default_value_t = 0.25)]
    calibration_fraction: f64,
    /// L2 penalty per unit of sample weight.
    #[arg(long, default_value_t = 1e-4)]
    l2: f64,
    /// Print the training report as JSON on standard output.
    #[arg(long)]
    json: bool,
    /// No per-scene progress on standard error.
    #[arg(long)]
    quiet: bool,
}

pub fn run(args: Args) -> CliResult {
    let mut inputs = args.inputs.load()?;
    if let Some(catalogue) = &args.catalogue {
        inputs.sim.catalogue = catalogue.clone();
        inputs.sim.validate().bad_input()?;
    }
    let seed = args.seed.unwrap_or(match inputs.sim.catalogue {
        CatalogueChoice::Household | CatalogueChoice::HouseholdRoom => DEFAULT_HOUSEHOLD_TRAIN_SEED,
        _ => DEFAULT_TRAIN_SEED,
    });
    // Refuse an output in a missing directory before training rather than after.
    let dir = args.out.parent().filter(|d| !d.as_os_str().is_empty());
    if let Some(dir) = dir {
        ensure_input!(
            dir.is_dir(),
            "--out {}: no directory {}",
            args.out.display(),
            dir.display()
        );
    }
    let opts = TrainOptions {
        scenes: args.scenes,
        seed,
        calibration_fraction: args.calibration_fraction,
        l2: args.l2,
        tasks: inputs.tasks,
        perception: inputs.perception,
        sim: inputs.sim,
        ..TrainOptions::default()
    };
    let (model, report) = train(&opts, &mut progress(args.quiet))
        .map_err(|e| lab_failure(e, "training the pair model"))?;
    model
        .save(&args.out)
        .with_context(|| format!("writing {}", args.out.display()))?;
    print_report(args.json, &report, |report| print_text(report, &args.out))
}

fn print_text(report: &TrainReport, out: &Path) {
    println!(
        "trained on {} {} scenes ({} fit, {} calibration) in {:.1} s -> {}",
        report.scenes,
        report.catalogue,
        report.fit_scenes,
        report.calibration_scenes,
        report.elapsed_s,
        out.display()
    );
    for (name, s) in [
        ("connections", &report.connected),
        ("other pairs", &report.other),
    ] {
        println!(
            "  held-out {name}: {} pairs ({} same), AUC {}, Brier {}, ECE {}",
            s.pairs,
            s.positives,
            score(s.auc),
            score(s.brier),
            score(s.ece)
        );
    }
}
