//! `jumble run`: start the five processes, supervise them, drive the simulated experiment, and
//! write the run directory (steps.jsonl, summary.json, trace.json, frames/, logs/).
//!
//! - [`launcher`]: the processes, their supervisor, the shared-memory clean-up.
//! - [`episode`]: the per-episode loop (ask the world for a scene, follow the history).
//! - [`rundir`]: what lands in the run directory (steps, pictures, summary, merged trace).
//! - [`pictures`]: the step pictures of `frames/`.

mod episode;
mod launcher;
pub(crate) mod pictures;
mod rundir;

use crate::config::{JumbleConfig, TaskArg};
use crate::error::{BadInput, CliError, CliResult};
use jumble_types::Task;
use jumble_types::messages::PolicyKind;
use jumble_types::services::Deployment;
use launcher::Launch;
use rundir::RunDir;
use std::path::PathBuf;

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum PerceptionArg {
    /// Ground-truth patches and composition (an upper bound).
    Oracle,
    /// Oversegmentation, learned pair probabilities, MCMC over compositions.
    Learned,
}

impl From<PerceptionArg> for jumble_sampler::Perception {
    fn from(perception: PerceptionArg) -> Self {
        match perception {
            PerceptionArg::Oracle => jumble_sampler::Perception::Oracle,
            PerceptionArg::Learned => jumble_sampler::Perception::Learned,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum PolicyArg {
    /// Greedy on the most likely composition.
    BestSegmentation,
    /// Greedy on the expected immediate reward over the belief.
    MaximumUtility,
    /// Multistep planning on the manipulation POMDP.
    Pomdp,
    /// The POMDP with hidden objects hallucinated behind occluders.
    PomdpHallucination,
}

impl From<PolicyArg> for PolicyKind {
    fn from(policy: PolicyArg) -> Self {
        match policy {
            PolicyArg::BestSegmentation => PolicyKind::BestSegmentation,
            PolicyArg::MaximumUtility => PolicyKind::MaximumUtility,
            PolicyArg::Pomdp => PolicyKind::Pomdp,
            PolicyArg::PomdpHallucination => PolicyKind::PomdpHallucination,
        }
    }
}

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Configuration file (TOML); the built-in defaults when absent.
    #[arg(long)]
    pub config: Option<PathBuf>,
    #[arg(long, value_enum)]
    pub task: Option<TaskArg>,
    #[arg(long)]
    pub episodes: Option<u32>,
    #[arg(long)]
    pub seed: Option<u64>,
    #[arg(long, value_enum)]
    pub perception: Option<PerceptionArg>,
    #[arg(long, value_enum)]
    pub policy: Option<PolicyArg>,
    /// The run directory (created; must not already hold a run).
    #[arg(long, default_value = "runs/latest")]
    pub out: PathBuf,
    /// Do not write a PNG per step.
    #[arg(long)]
    pub no_frames: bool,
    /// Also record every camera frame as PCD (with a calibration sidecar) into this directory,
    /// for `jumble sensor --replay`.
    #[arg(long)]
    pub record: Option<PathBuf>,
}

pub fn run(args: Args) -> CliResult {
    let _t = crate::telemetry::init("run", None)?;
    let config = effective_config(&args)?;
    let run_dir = RunDir::create(&args.out, &config)?;
    let mut launch = Launch::start(&run_dir, &config.deployment, args.record.as_deref())?;
    let result = episode::drive(&config, &run_dir, &mut launch);
    let restarts = launch.finish();
    run_dir.merge_traces();
    let episodes = result?;
    run_dir.write_summary(&episodes, &restarts)?;
    if launch.interrupted() {
        return Err(CliError::interrupted(format!(
            "wrote the {} finished episodes to {}",
            episodes.len(),
            run_dir.path().display()
        )));
    }
    println!(
        "{} episodes, mean reward {:.3}; run directory {}",
        episodes.len(),
        episode::mean_reward(&episodes),
        run_dir.path().display()
    );
    Ok(())
}

/// The config file (or the defaults) with the command-line flags applied, the settings the
/// task implies, and a deployment of its own.
fn effective_config(args: &Args) -> Result<JumbleConfig, CliError> {
    let mut config = JumbleConfig::load(args.config.as_deref())?;
    let experiment = &mut config.experiment;
    if let Some(task) = args.task {
        experiment.task = task.into();
    }
    if let Some(n) = args.episodes {
        crate::ensure_input!(n > 0, "--episodes must be at least 1");
        experiment.episodes = n;
    }
    if let Some(seed) = args.seed {
        experiment.seed = seed;
    }
    if args.no_frames {
        experiment.frames = false;
    }
    if let Some(perception) = args.perception {
        config.sampler.perception = perception.into();
    }
    if let Some(policy) = args.policy {
        config.planner.policy = policy.into();
    }
    if config.planner.policy == PolicyKind::PomdpHallucination {
        // The hidden objects come from the sampler's occlusion model (Sec. IV-D).
        crate::ensure_input!(
            config.sampler.perception == jumble_sampler::Perception::Learned,
            "policy pomdp-hallucination needs --perception learned: the oracle belief carries \
             no hidden-object model"
        );
        config.sampler.belief.hallucinate = true;
    }
    let task = config.experiment.task;
    config.planner.task = task;
    config.control.max_moves = match task {
        Task::Clearing => config.sim.episode.clearing_max_moves,
        Task::Search => config.sim.episode.search_max_moves,
    };
    // A deployment of its own: two runs (or tests) on one machine never share memory.
    let base: String = config.deployment.name.chars().take(20).collect();
    config.deployment = Deployment::new(format!("{base}-{}", std::process::id()))
        .map_err(anyhow::Error::msg)
        .bad_input()?;
    config.validate().bad_input()?;
    Ok(config)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::error::Exit;

    fn args(flags: &[&str]) -> Args {
        let argv: Vec<&str> = std::iter::once("run")
            .chain(flags.iter().copied())
            .collect();
        crate::commands::parse_args(&argv)
    }

    #[test]
    fn flags_override_the_config_and_the_task_sets_the_move_limit() {
        let config = effective_config(&args(&["--task", "search", "--seed", "9", "--no-frames"]))
            .expect("valid flags");
        assert_eq!(config.experiment.task, Task::Search);
        assert_eq!(config.experiment.seed, 9);
        assert!(!config.experiment.frames);
        assert_eq!(config.planner.task, Task::Search);
        assert_eq!(
            config.control.max_moves,
            config.sim.episode.search_max_moves
        );
        assert!(
            config
                .deployment
                .name
                .ends_with(&std::process::id().to_string())
        );
    }

    #[test]
    fn unusable_flags_are_bad_input() {
        for flags in [
            &["--episodes", "0"][..],
            &["--perception", "oracle", "--policy", "pomdp-hallucination"][..],
            &["--config", "/nonexistent/jumble.toml"][..],
        ] {
            let err = effective_config(&args(flags)).expect_err("refused");
            assert_eq!(err.exit, Exit::BadInput, "{flags:?}: {:#}", err.error);
        }
    }
}
