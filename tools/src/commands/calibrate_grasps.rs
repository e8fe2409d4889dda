//! `jumble calibrate-grasps --scenes N --seed S --out DIR [--json]`: fit the planner's grasp
//! success model to grasps executed by the simulated arm, and report its calibration.
//!
//! Scene i (seed `S + i`, tasks alternating) goes through the sampler's learned perception and
//! MCMC; the grasps of the most probable hypotheses are executed, each on a fresh copy of the
//! scene's world (`jumble_lab::grasps`). The last quarter of the scenes is held out; the fit
//! (`jumble_lab::calibration`) is the grasp model's own logistic form in occlusion and width.
//! `DIR` gets `grasps.jsonl` (one grasp a line: features and outcome), `report.json`,
//! `reliability.svg` (predicted against observed success on the held-out grasps, per model)
//! and `fitted.toml` (the `[planner.grasp]` sections to put in a config, or into the
//! defaults of `jumble_grasp::{OcclusionModel, WidthModel}`). The prior model (the invented
//! 0.9 / 0.4), the current defaults and the fitted model are scored side by side. `--config`
//! is a deployment config: its `[sim]`, `[sampler]`, `[planner]` and `[control]` settings are
//! the ones the grasps are made and executed with. Exit code 2 for bad options or a bad config.

use std::path::{Path, PathBuf};

use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};
use jumble_grasp::{OcclusionModel, QualityModel, WidthModel};
use jumble_lab::calibration::{
    CalibrateOptions, CalibrationReport, DEFAULT_GRASP_SEED, collect, fit_and_score,
};
use jumble_lab::grasps::{CollectOptions, GraspSample};
use jumble_stats::Calibration;
use plotters::prelude::*;
use serde::Serialize;

use super::scene_inputs::{lab_failure, print_report};
use crate::config::{JumbleConfig, TaskArg};
use crate::{BadInput, CliResult};

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Simulated scenes (the last quarter is held out from the fit).
    #[arg(long, default_value_t = 400)]
    scenes: u32,
    /// First simulator seed; 2000000..3999999 (perception and experiment evaluation) is refused.
    #[arg(long, default_value_t = DEFAULT_GRASP_SEED)]
    seed: u64,
    /// Output directory (created if missing).
    #[arg(long)]
    out: PathBuf,
    /// Deployment configuration (TOML); the built-in defaults when absent.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Tasks of the scenes, comma-separated (scene i has task i modulo the list).
    #[arg(long, value_enum, value_delimiter = ',', default_values_t = [TaskArg::Clearing, TaskArg::Search])]
    task: Vec<TaskArg>,
    /// Fraction of the scenes (the last ones) held out from the fit.
    #[arg(long, default_value_t = 0.25)]
    holdout_fraction: f64,
    /// At most this many grasps per scene (the most probable hypotheses' first).
    #[arg(long, default_value_t = 20)]
    grasps_per_scene: usize,
    /// Stop each scene's MCMC after this long (ms), as the sampler's deadline does; without
    /// it the MCMC's own stopping rules end it and the dataset does not depend on the load.
    #[arg(long)]
    mcmc_budget_ms: Option<f64>,
    /// Narrowest grasp (m) the gripper can make; narrower grasps get success 0. The config's
    /// `[planner.grasp.width] min_width` when absent (as are the hinge's knot and the
    /// reference width).
    #[arg(long)]
    min_width: Option<f32>,
    /// Print the report as JSON on standard output.
    #[arg(long)]
    json: bool,
}

pub fn run(args: Args) -> CliResult {
    let config = JumbleConfig::load(args.config.as_deref())?;
    let opts = options(&args, &config);
    opts.check()
        .map_err(|e| lab_failure(e, "checking the options"))?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("--out {}: cannot create the directory", args.out.display()))
        .bad_input()?;
    let bar = ProgressBar::new(u64::from(args.scenes));
    bar.set_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} scenes {msg}")
            .context("progress bar template")?
            .progress_chars("=> "),
    );
    let samples = collect(&opts, &mut |line| {
        bar.set_message(line.to_string());
        bar.inc(1);
    })
    .map_err(|e| lab_failure(e, "collecting grasps"))?;
    bar.finish_and_clear();
    let report = fit_and_score(&opts, &samples).map_err(|e| lab_failure(e, "fitting"))?;
    write_outputs(&args.out, &samples, &report)?;
    print_report(args.json, &report, |r| print_text(r, &args.out))
}

/// The lab's options from the flags and the deployment config.
fn options(args: &Args, config: &JumbleConfig) -> CalibrateOptions {
    let defaults = CalibrateOptions::default();
    let width = &config.planner.grasp.width;
    CalibrateOptions {
        scenes: args.scenes,
        seed: args.seed,
        tasks: args.task.iter().map(|&t| t.into()).collect(),
        holdout_fraction: args.holdout_fraction,
        min_width: args.min_width.unwrap_or(width.min_width),
        reference_width: width.reference_width,
        narrow_below: width.narrow_below,
        collect: CollectOptions {
            sim: config.sim.clone(),
            sampler: config.sampler.clone(),
            mcmc_budget_ms: args.mcmc_budget_ms,
            grasp: config.planner.grasp.clone(),
            max_hypotheses: config.planner.max_hypotheses,
            grasps_per_scene: args.grasps_per_scene,
            opening_margin: config.control.opening_margin,
            max_opening: config.control.max_opening,
        },
        ..defaults
    }
}

/// `[planner.grasp]`'s fitted sections, as a deployment config spells them.
#[derive(Serialize)]
struct FittedFile<'a> {
    planner: FittedPlanner<'a>,
}

#[derive(Serialize)]
struct FittedPlanner<'a> {
    grasp: FittedGrasp<'a>,
}

#[derive(Serialize)]
struct FittedGrasp<'a> {
    occlusion: &'a OcclusionModel,
    width: &'a WidthModel,
    quality: &'a QualityModel,
}

/// The fitted model as a TOML config fragment, headed by where it came from.
fn fitted_toml(report: &CalibrationReport) -> anyhow::Result<String> {
    let fitted = report.fitted();
    let body = toml::to_string(&FittedFile {
        planner: FittedPlanner {
            grasp: FittedGrasp {
                occlusion: &fitted.occlusion,
                width: &fitted.width,
                quality: &fitted.quality,
            },
        },
    })?;
    Ok(format!(
        "# jumble calibrate-grasps --scenes {} --seed {}: {} grasps; held out: ECE {:.4}, Brier {:.4}\n{body}",
        report.scenes,
        report.seed,
        report.counts.grasps,
        fitted.held_out.ece,
        fitted.held_out.brier
    ))
}

fn write_outputs(dir: &Path, samples: &[GraspSample], report: &CalibrationReport) -> CliResult {
    let write = |name: &str, text: String| {
        let path = dir.join(name);
        std::fs::write(&path, text).with_context(|| format!("write {}", path.display()))
    };
    let mut lines = String::new();
    for s in samples {
        lines += &serde_json::to_string(s)?;
        lines.push('\n');
    }
    write("grasps.jsonl", lines)?;
    write("report.json", serde_json::to_string_pretty(report)? + "\n")?;
    write("fitted.toml", fitted_toml(report)?)?;
    reliability_svg(&dir.join("reliability.svg"), report)?;
    Ok(())
}

fn print_text(report: &CalibrationReport, out: &Path) {
    let c = &report.counts;
    println!(
        "{} scenes from seed {} ({} held out): {} grasps ({} fit, {} held out); {} blocked ({} lifted), {} with a target wider than the open fingers ({} lifted), {} narrower than the minimum ({} lifted)",
        report.scenes,
        report.seed,
        report.held_out_scenes,
        c.grasps,
        c.train,
        c.held_out,
        c.blocked,
        c.blocked_lifted,
        c.unfit,
        c.unfit_lifted,
        c.narrow,
        c.narrow_lifted
    );
    let outcomes: Vec<String> = c.outcomes.iter().map(|(k, v)| format!("{k} {v}")).collect();
    println!("outcomes: {}", outcomes.join(", "));
    println!(
        "{:<8} {:>8} {:>8} {:>8} {:>9} {:>9}   parameters",
        "model", "ECE", "Brier", "log loss", "predicted", "observed"
    );
    for m in &report.models {
        let h = &m.held_out;
        println!(
            "{:<8} {:>8.4} {:>8.4} {:>8.4} {:>9.3} {:>9.3}   intercept {:.3}, occlusion {:.3}, width {:.3}/cm, narrow {:.3}/cm below {:.1} mm, min {:.1} mm, quality loss {:.3}, unfit {:.3}",
            m.name,
            h.ece,
            h.brier,
            h.log_loss,
            h.mean_predicted,
            h.observed,
            m.occlusion.intercept,
            m.occlusion.slope,
            m.width.per_cm,
            m.width.narrow_per_cm,
            m.width.narrow_below * 1e3,
            m.width.min_width * 1e3,
            m.quality.slope,
            m.quality.unfit
        );
    }
    println!(
        "(held-out grasps that are not blocked; files in {})",
        out.display()
    );
}

fn plot_error(path: &Path, e: impl std::fmt::Debug) -> anyhow::Error {
    anyhow::anyhow!("draw {}: {e:?}", path.display())
}

/// One reliability diagram per model, side by side: observed success per bin of predicted
/// success on the held-out grasps, the diagonal of perfect calibration, and each bin's count
/// (empty bins are not drawn).
fn reliability_svg(path: &Path, report: &CalibrationReport) -> anyhow::Result<()> {
    let n = report.models.len().max(1);
    let root = SVGBackend::new(path, (380 * n as u32, 420)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| plot_error(path, e))?;
    for (i, (area, model)) in root
        .split_evenly((1, n))
        .into_iter()
        .zip(&report.models)
        .enumerate()
    {
        let title = format!(
            "{}: ECE {:.3}, Brier {:.3}",
            model.name, model.held_out.ece, model.held_out.brier
        );
        reliability_panel(path, &area, &title, &model.held_out, i)?;
    }
    root.present().map_err(|e| plot_error(path, e))
}

fn reliability_panel(
    path: &Path,
    area: &DrawingArea<SVGBackend, plotters::coord::Shift>,
    title: &str,
    calibration: &Calibration,
    index: usize,
) -> anyhow::Result<()> {
    let mut chart = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 16))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(44)
        .build_cartesian_2d(0.0f64..1.0, 0.0f64..1.0)
        .map_err(|e| plot_error(path, e))?;
    chart
        .configure_mesh()
        .x_desc("predicted success")
        .y_desc("observed success")
        .draw()
        .map_err(|e| plot_error(path, e))?;
    chart
        .draw_series(LineSeries::new(
            [(0.0, 0.0), (1.0, 1.0)],
            BLACK.stroke_width(1),
        ))
        .map_err(|e| plot_error(path, e))?;
    let colour = jumble_profiling::plot::colour(index);
    // `jumble_stats` lists the filled bins only: the line skips empty ones.
    let filled = &calibration.bins;
    chart
        .draw_series(LineSeries::new(
            filled.iter().map(|b| (b.mean_predicted, b.observed)),
            colour.stroke_width(2),
        ))
        .map_err(|e| plot_error(path, e))?;
    chart
        .draw_series(
            filled
                .iter()
                .map(|b| Circle::new((b.mean_predicted, b.observed), 4, colour.filled())),
        )
        .map_err(|e| plot_error(path, e))?;
    chart
        .draw_series(filled.iter().map(|b| {
            Text::new(
                format!("{}", b.count),
                (b.mean_predicted, (b.observed + 0.04).min(0.97)),
                ("sans-serif", 11),
            )
        }))
        .map_err(|e| plot_error(path, e))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Exit;
    use crate::commands::parse_args;

    fn run_with(extra: &[&str]) -> crate::CliError {
        let dir = tempfile::tempdir().expect("temp dir");
        let out = dir.path().join("out");
        let mut argv = vec!["calibrate-grasps", "--out", out.to_str().expect("utf-8")];
        argv.extend_from_slice(extra);
        run(parse_args::<Args>(&argv)).expect_err("bad arguments")
    }

    #[test]
    fn bad_arguments_exit_2_naming_the_flag() {
        for (extra, flag) in [
            (&["--scenes", "1"][..], "--scenes"),
            (&["--seed", "3000000"][..], "--seed"),
            (&["--holdout-fraction", "0"][..], "--holdout-fraction"),
            (&["--grasps-per-scene", "0"][..], "--grasps-per-scene"),
            (&["--min-width", "0.5"][..], "--min-width"),
        ] {
            let e = run_with(extra);
            assert_eq!(e.exit, Exit::BadInput, "{extra:?}: {:#}", e.error);
            assert!(format!("{:#}", e.error).contains(flag), "{:#}", e.error);
        }
        let e = run_with(&["--config", "/nonexistent/jumble.toml"]);
        assert_eq!(e.exit, Exit::BadInput);
    }

    /// The fitted file is a deployment config fragment: it parses, validates and carries the
    /// fitted values.
    #[test]
    fn the_fitted_toml_round_trips_through_the_deployment_config() {
        let opts = CalibrateOptions {
            scenes: 4,
            ..Default::default()
        };
        let samples: Vec<GraspSample> = (0..200)
            .map(|i| {
                GraspSample::synthetic(
                    opts.seed + i / 50,
                    (i % 10) as f32 / 10.0,
                    0.002 + (i % 17) as f32 * 0.002,
                    i % 3 != 0 && i % 17 > 3,
                )
            })
            .collect();
        let report = fit_and_score(&opts, &samples).expect("fit");
        let text = fitted_toml(&report).expect("toml");
        let config: JumbleConfig = toml::from_str(&text).expect("a config fragment");
        config.planner.grasp.validate().expect("valid");
        assert_eq!(config.planner.grasp.occlusion, report.fitted().occlusion);
        assert_eq!(config.planner.grasp.width, report.fitted().width);
        assert_eq!(config.planner.grasp.quality, report.fitted().quality);
        let dir = tempfile::tempdir().expect("temp dir");
        write_outputs(dir.path(), &samples, &report).expect("outputs");
        let svg = std::fs::read_to_string(dir.path().join("reliability.svg")).expect("svg");
        assert!(svg.contains("fitted: ECE"), "the fitted model's panel");
        let lines = std::fs::read_to_string(dir.path().join("grasps.jsonl")).expect("jsonl");
        assert_eq!(lines.lines().count(), samples.len());
    }
}
