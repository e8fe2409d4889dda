//! The `jumble` command line: every process, the launcher, and the tools.
//!
//! Each subcommand lives in its own module under `commands/` with an `Args` struct (clap) and a
//! `run(args) -> CliResult`; this file only dispatches, and [`error`] maps the outcome to the
//! exit code (0 done, 1 runtime failure, 2 bad input, 130 interrupted).

pub mod commands;
pub mod config;
pub mod error;
#[cfg(test)]
mod fuzz;
pub mod realtime;
pub mod telemetry;
pub mod wakeup;

pub use error::{BadInput, CliError, CliResult, Exit};

use clap::{Parser, Subcommand};
use std::process::ExitCode;

#[derive(Parser, Debug)]
#[command(
    name = "jumble",
    version,
    about = "Robot manipulation in clutter under object-composition uncertainty",
    long_about = "jumble runs the system of Pajarinen, Lundell and Kyrki, \"POMDP Planning Under \
                  Object Composition Uncertainty\" (T-RO 2022) as five realtime processes that \
                  share point clouds and belief particles over iceoryx2 shared memory."
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Run the whole system on the simulated world: five processes, an experiment, a run directory.
    Run(commands::run::Args),
    /// The paper's experiments: every method on the same scenes, resumable and sharded; `report`
    /// merges shards and computes the statistics, plots and report.md.
    Experiment(commands::experiment::Args),
    /// The sensor process (simulated camera, or PCD replay).
    Sensor(commands::services::SensorArgs),
    /// The belief sampler process.
    Sampler(commands::services::ServiceArgs),
    /// The planner process.
    Planner(commands::services::ServiceArgs),
    /// The control process.
    Control(commands::services::StatefulArgs),
    /// The hardware adapter process (the simulated arm by default).
    Hardware(commands::services::StatefulArgs),
    /// Solve a benchmark POMDP (Tiger, RockSample) online with POMCP or PPGI under a deadline.
    Pomdp(commands::pomdp::Args),
    /// Sample object compositions for a patch graph given as JSON (Algorithms 1-3).
    Sample(commands::sample::Args),
    /// One-way IPC latency, iceoryx2 against a Unix domain socket copy, 64 B to 4.9 MB.
    BenchIpc(commands::bench_ipc::Args),
    /// Deadline adherence of the real sampler and planner processes over many cycles, with an
    /// optional busy-loop load: misses, p50, p99 and max per stage.
    BenchDeadlines(commands::bench_deadlines::Args),
    /// Train the patch-pair same-object model on simulated scenes with ground truth.
    TrainPairs(commands::train_pairs::Args),
    /// Measure the perception (patches, pair probabilities, best segmentation) on held-out scenes.
    EvalPerception(commands::eval_perception::Args),
    /// Fit the grasp success model to grasps executed by the simulated arm and report its
    /// calibration (ECE, Brier, reliability diagram) on held-out scenes.
    CalibrateGrasps(commands::calibrate_grasps::Args),
    /// Per-stage latency table and SVG plot of a run directory.
    Latency(commands::latency::Args),
    /// Per-method summaries and rank tests (Mann-Whitney, Kruskal-Wallis, Conover; Wilcoxon,
    /// Friedman) of rewards in a JSON Lines file.
    Stats(commands::stats::Args),
    /// Perception and belief on recorded or real frames (PCD): patches, connections, the five
    /// most likely compositions as pictures, and the time per stage.
    Perceive(commands::perceive::Args),
    /// The belief's "fully red" and hidden-object probabilities against the simulator's
    /// ground truth; fits the colour model.
    CalibrateBelief(commands::calibrate_belief::Args),
    /// The world of a recording without calibration (its support plane, by RANSAC), written as
    /// the frame's sidecar to check and edit.
    Calibrate(commands::calibrate::Args),
    /// The depth noise of recorded frames and of the simulated camera, measured on their
    /// support plane (quantization, noise scale, missing returns).
    DepthNoise(commands::depth_noise::Args),
    /// What this machine allows a realtime deployment (cores, RT limits, SCHED_FIFO, mlockall,
    /// /dev/shm, iceoryx2 leftovers) and what each process of the config will get.
    Doctor(commands::doctor::Args),
}

pub fn main() -> ExitCode {
    realtime::keep_freed_heap();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Run(args) => commands::run::run(args),
        Command::CalibrateBelief(args) => commands::calibrate_belief::run(args),
        Command::Experiment(args) => commands::experiment::run(args),
        Command::Sensor(args) => commands::services::sensor(args),
        Command::Sampler(args) => commands::services::sampler(args),
        Command::Planner(args) => commands::services::planner(args),
        Command::Control(args) => commands::services::control(args),
        Command::Hardware(args) => commands::services::hardware(args),
        Command::Pomdp(args) => commands::pomdp::run(args),
        Command::Sample(args) => commands::sample::run(args),
        Command::BenchIpc(args) => commands::bench_ipc::run(args),
        Command::BenchDeadlines(args) => commands::bench_deadlines::run(args),
        Command::Latency(args) => commands::latency::run(args),
        Command::TrainPairs(args) => commands::train_pairs::run(args),
        Command::EvalPerception(args) => commands::eval_perception::run(args),
        Command::CalibrateGrasps(args) => commands::calibrate_grasps::run(args),
        Command::Stats(args) => commands::stats::run(args),
        Command::Perceive(args) => commands::perceive::run(args),
        Command::Calibrate(args) => commands::calibrate::run(args),
        Command::DepthNoise(args) => commands::depth_noise::run(args),
        Command::Doctor(args) => commands::doctor::run(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => err.report(),
    }
}
