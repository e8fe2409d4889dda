//! `jumble run`: start the five processes, supervise them, drive the simulated experiment, and
//! write the run directory (steps.jsonl, summary.json, trace.json, frames/, logs/).
//!
//! - [`launcher`]: the processes, their supervisor, the shared-memory clean-up.
//! - [`episode`]: the per-episode loop (ask the world for a scene, follow the history).
//! - [`rundir`]: what lands in the run directory (steps, pictures, summary, merged trace).
//! - [`pictures`]: the step pictures of `frames/`.

pub(crate) mod episode;
pub(crate) mod launcher;
pub(crate) mod pictures;
pub(crate) mod resources;
pub(crate) mod rundir;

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
pub enum WorldArg {
    /// The physics arm on the rapier pile (the default).
    Physics,
    /// The planner's grasp model on the ground-truth composition decides every grasp, and
    /// nothing moves but the lifted object (the paper's simulated search).
    Model,
}

impl From<WorldArg> for jumble_sim::WorldKind {
    fn from(world: WorldArg) -> Self {
        match world {
            WorldArg::Physics => jumble_sim::WorldKind::Physics,
            WorldArg::Model => jumble_sim::WorldKind::Model,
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
    /// What decides a grasp's outcome (`[sim] world`).
    #[arg(long, value_enum)]
    pub world: Option<WorldArg>,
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
    let seeds: Vec<u64> = (0..config.experiment.episodes)
        .map(|e| episode::scene_seed(config.experiment.seed, e))
        .collect();
    refuse_training_scenes(&config, &seeds)?;
    let run_dir = RunDir::create(&args.out, &config)?;
    let stop = launcher::stop_on_ctrl_c()?;
    let mut launch = Launch::start(
        &run_dir,
        &config.deployment,
        &config.supervisor,
        args.record.as_deref(),
        stop,
    )?;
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
    if let Some(world) = args.world {
        config.sim.world = world.into();
    }
    if config.planner.policy == PolicyKind::PomdpHallucination {
        config.sampler.belief.hallucinate = true;
    }
    settle(&mut config, &std::process::id().to_string())?;
    Ok(config)
}

/// What the task and the policy imply (the planner's task, control's move limit), a
/// deployment of its own (`base` name plus `suffix`: two runs, tests or jobs on one machine
/// never share memory), and the validated result.
pub(crate) fn settle(config: &mut JumbleConfig, suffix: &str) -> Result<(), CliError> {
    if config.planner.policy == PolicyKind::PomdpHallucination {
        // The hidden objects come from the sampler's occlusion model (Sec. IV-D).
        crate::ensure_input!(
            config.sampler.perception == jumble_sampler::Perception::Learned,
            "policy pomdp-hallucination needs --perception learned: the oracle belief carries \
             no hidden-object model"
        );
    }
    let task = config.experiment.task;
    config.planner.task = task;
    config.control.max_moves = match task {
        Task::Clearing => config.sim.episode.clearing_max_moves,
        Task::Search => config.sim.episode.search_max_moves,
    };
    config.planner.max_moves = config.control.max_moves;
    // The planner's model of which hypotheses fit between the fingers opens them as control does.
    config.planner.grasp.synthesis.opening_margin = config.control.opening_margin;
    // The sampler prepares its buffers for the frames the simulated camera renders.
    config.sampler.frame_size = [config.sim.camera.width, config.sim.camera.height];
    let keep = 31usize.saturating_sub(suffix.len()).min(20);
    let base: String = config.deployment.name.chars().take(keep).collect();
    config.deployment = Deployment::new(format!("{base}-{suffix}"))
        .map_err(anyhow::Error::msg)
        .bad_input()?;
    config.validate().bad_input()
}

/// Refuses to play, with learned perception, a scene the pair model was trained on: its
/// numbers would measure memory, not perception. The model's `training` block says which
/// simulator seeds it saw.
pub(crate) fn refuse_training_scenes(config: &JumbleConfig, seeds: &[u64]) -> Result<(), CliError> {
    if config.sampler.perception != jumble_sampler::Perception::Learned {
        return Ok(());
    }
    let model = jumble_sampler::pair_model(&config.sampler).bad_input()?;
    let training = &model.training;
    let trained = training.seed..training.seed.saturating_add(u64::from(training.scenes));
    let overlap: Vec<u64> = seeds
        .iter()
        .copied()
        .filter(|s| trained.contains(s))
        .collect();
    let (Some(first), Some(last)) = (overlap.first(), overlap.last()) else {
        return Ok(());
    };
    let source = match &config.sampler.pair_model {
        jumble_perception::PairModelChoice::File(path) => path.display().to_string(),
        shipped => format!("the shipped {} pair model", shipped.name()),
    };
    Err(CliError::bad_input(anyhow::anyhow!(
        "{} of the {} scenes (simulator seeds {first}..={last}) are training scenes of {source} \
         (its `training` block: seeds {}..={}); choose another --seed (seed S plays scenes \
         S*1000003 + k; seed 2 is the tuning range, seeds 3 and up the evaluation range)",
        overlap.len(),
        seeds.len(),
        trained.start,
        trained.end.saturating_sub(1),
    )))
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
    fn learned_perception_refuses_the_pair_models_training_scenes() {
        let learned = effective_config(&args(&["--perception", "learned", "--seed", "1"]))
            .expect("valid flags");
        let seeds: Vec<u64> = (0..20).map(|e| episode::scene_seed(1, e)).collect();
        let err = refuse_training_scenes(&learned, &seeds).expect_err("training scenes");
        assert_eq!(err.exit, Exit::BadInput);
        let message = format!("{:#}", err.error);
        assert!(
            message.contains("20 of the 20 scenes") && message.contains("1000003..=1000022"),
            "{message}"
        );
        let fresh: Vec<u64> = (0..20).map(|e| episode::scene_seed(3, e)).collect();
        assert!(refuse_training_scenes(&learned, &fresh).is_ok());
        // The oracle has no model to have memorised anything.
        let oracle = effective_config(&args(&["--perception", "oracle"])).expect("valid flags");
        assert!(refuse_training_scenes(&oracle, &seeds).is_ok());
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
