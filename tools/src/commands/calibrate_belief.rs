//! `jumble calibrate-belief`: the belief's colour and hidden-object models against the
//! simulator's ground truth on generated scenes ([`jumble_lab::belief_check`]). Prints the
//! configured and the fitted colour model with their calibration (ECE, Brier, log loss,
//! reliability table) on the held-out scenes, the accuracy of "fully red" against the plain
//! "looks red" rule, and the calibration of the hidden-object probabilities. `--json` prints
//! the report with every hypothesis. Exit code 2 for bad options or a bad config file.

use std::path::PathBuf;

use jumble_lab::{BeliefCheckOptions, BeliefCheckReport, check_belief};
use jumble_stats::Calibration;

use super::scene_inputs::{lab_failure, print_report};
use crate::config::{JumbleConfig, TaskArg};
use crate::{BadInput, CliResult};

/// The first seed of the scenes this command checks by default: disjoint from the pair
/// model's training seeds (1,000,000-1,000,399), the perception's held-out seeds (2,000,000-)
/// and the experiments' scenes (seed * 1,000,003 + k).
pub const DEFAULT_CHECK_SEED: u64 = 7_000_000;

#[derive(clap::Args, Debug)]
pub struct Args {
    #[arg(long, value_enum, default_value = "search")]
    task: TaskArg,
    /// Scenes to generate; the first `--fit-share` of them fit the colour model.
    #[arg(long, default_value_t = 100)]
    scenes: u32,
    /// First simulator seed.
    #[arg(long, default_value_t = DEFAULT_CHECK_SEED)]
    seed: u64,
    #[arg(long, default_value_t = 0.7)]
    fit_share: f64,
    /// Configuration file (TOML): the sampler, the planner's colour model and red fraction,
    /// the simulator. The built-in defaults when absent.
    #[arg(long)]
    config: Option<PathBuf>,
    /// One JSON object on standard output (with every hypothesis).
    #[arg(long)]
    json: bool,
    /// No per-scene progress on standard error.
    #[arg(long)]
    quiet: bool,
}

pub fn run(args: Args) -> CliResult {
    let config = JumbleConfig::load(args.config.as_deref())?;
    if args.scenes < 2 {
        return Err(anyhow::anyhow!(
            "--scenes {}: at least 2 (one to fit, one to hold out)",
            args.scenes
        ))
        .bad_input();
    }
    let options = BeliefCheckOptions {
        task: args.task.into(),
        scenes: args.scenes,
        seed: args.seed,
        fit_share: args.fit_share,
        red_fraction: config.planner.red_fraction,
        colour: config.planner.colour,
        hidden: config.sampler.belief.hidden,
        bins: 10,
    };
    let quiet = args.quiet;
    let total = args.scenes;
    let report = check_belief(
        &config.sim,
        &config.sampler,
        &config.planner.grasp,
        &options,
        |done, line| {
            if !quiet {
                eprintln!("[{done}/{total}] {line}");
            }
        },
    )
    .map_err(|e| lab_failure(e, "checking the belief"))?;
    print_report(args.json, &report, print_text)
}

fn calibration_lines(name: &str, c: &Calibration) {
    println!(
        "  {name}: {} predictions, mean {:.3} vs observed {:.3}; ECE {:.4}, Brier {:.4}, log loss {:.4}",
        c.count, c.mean_predicted, c.observed, c.ece, c.brier, c.log_loss
    );
    for b in &c.bins {
        println!(
            "    [{:.1}, {:.1}): {:>5} predicted {:.3} observed {:.3}",
            b.lo, b.hi, b.count, b.mean_predicted, b.observed
        );
    }
}

fn print_text(r: &BeliefCheckReport) {
    println!(
        "{:?}: {} scenes from seed {} ({} fit the colour model, the rest held out), {} hypotheses of the most likely compositions",
        r.task, r.scenes, r.seed, r.fit_scenes, r.hypotheses
    );
    let model = |m: &jumble_planner::colour::ColourModel| {
        format!(
            "prior_fully_red {:.2}, seen_red_when_fully_red {:.3}, false_red_unoccluded {:.2}, \
             hidden_part_slope {:.2}",
            m.prior_fully_red,
            m.seen_red_when_fully_red,
            m.false_red_unoccluded,
            m.hidden_part_slope
        )
    };
    println!("fully red, held out:");
    println!("  configured: {}", model(&r.colour_configured));
    calibration_lines("configured", &r.colour_configured_calibration);
    println!("  fitted: {}", model(&r.colour_fitted));
    calibration_lines("fitted", &r.colour_fitted_calibration);
    println!(
        "  accuracy: \"looks red\" {:.3}, fitted model > 0.5 {:.3}",
        r.looks_red_accuracy, r.fitted_accuracy
    );
    println!("hidden objects, held out:");
    println!("  configured floor_area_m2 {:.4}", r.floor_area_configured);
    calibration_lines("configured", &r.hidden_configured_calibration);
    println!("  fitted floor_area_m2 {:.4}", r.floor_area_fitted);
    calibration_lines("fitted", &r.hidden_fitted_calibration);
}
