//! The benchmark suite behind `jumble pomdp`: problem and solver names, the tuned default
//! configurations, and one entry point that runs an evaluation for any combination.

use std::fmt;
use std::str::FromStr;

use crate::evaluate::{EpisodeReport, EvalConfig, EvalError, EvalReport, ExactFilter, evaluate};
use crate::models::rocksample::{RockSample, RockSampleError};
use crate::models::tiger::Tiger;
use crate::parallel::ParallelPomcp;
use crate::pomcp::PomcpConfig;
use crate::ppgi::{Ppgi, PpgiConfig};

/// A benchmark problem.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Problem {
    /// Tiger with reset after opening.
    Tiger,
    /// RockSample(n, k).
    RockSample {
        /// Grid width.
        size: usize,
        /// Rocks.
        rocks: usize,
    },
}

/// A problem or solver name that could not be parsed.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum SuiteError {
    /// Unknown problem name.
    #[error("unknown problem {0:?}: expected `tiger` or `rocksample:N:K` (e.g. rocksample:7:8)")]
    UnknownProblem(String),
    /// Unknown solver name.
    #[error("unknown solver {0:?}: expected `pomcp` or `ppgi`")]
    UnknownSolver(String),
    /// Invalid RockSample parameters.
    #[error(transparent)]
    RockSample(#[from] RockSampleError),
    /// Search threads the solver cannot use.
    #[error("{threads} search threads asked for {solver}: it takes 1..={max}")]
    SearchThreads {
        /// The solver asked for.
        solver: SolverKind,
        /// The threads asked for.
        threads: usize,
        /// The most threads this solver takes.
        max: usize,
    },
}

impl FromStr for Problem {
    type Err = SuiteError;

    fn from_str(text: &str) -> Result<Self, SuiteError> {
        let lower = text.trim().to_ascii_lowercase();
        if lower == "tiger" {
            return Ok(Problem::Tiger);
        }
        let mut parts = lower.split(':');
        let unknown = || SuiteError::UnknownProblem(text.to_string());
        match (parts.next(), parts.next(), parts.next(), parts.next()) {
            (Some("rocksample"), Some(n), Some(k), None) => {
                let size = n.parse().map_err(|_| unknown())?;
                let rocks = k.parse().map_err(|_| unknown())?;
                Ok(Problem::RockSample { size, rocks })
            }
            _ => Err(unknown()),
        }
    }
}

impl fmt::Display for Problem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Problem::Tiger => write!(f, "tiger"),
            Problem::RockSample { size, rocks } => write!(f, "rocksample:{size}:{rocks}"),
        }
    }
}

impl Problem {
    /// The default step cap. Tiger never terminates, so an episode is a fixed horizon of 100
    /// steps, whose optimal expected discounted return (about 19.25) is within 0.12 of the
    /// published infinite-horizon value 19.37. RockSample episodes end at the exit and are
    /// capped at 200 steps.
    pub fn default_max_steps(self) -> usize {
        match self {
            Problem::Tiger => 100,
            Problem::RockSample { .. } => 200,
        }
    }
}

/// Which solver to run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SolverKind {
    /// [`Pomcp`].
    Pomcp,
    /// [`Ppgi`].
    Ppgi,
}

impl FromStr for SolverKind {
    type Err = SuiteError;

    fn from_str(text: &str) -> Result<Self, SuiteError> {
        match text.trim().to_ascii_lowercase().as_str() {
            "pomcp" => Ok(SolverKind::Pomcp),
            "ppgi" => Ok(SolverKind::Ppgi),
            _ => Err(SuiteError::UnknownSolver(text.to_string())),
        }
    }
}

impl SolverKind {
    /// The most threads one search of this solver runs on: POMCP by root parallelisation,
    /// PPGI by evaluating a layer's candidate actions in parallel.
    pub fn max_search_threads(self) -> usize {
        match self {
            SolverKind::Pomcp | SolverKind::Ppgi => crate::MAX_SEARCH_THREADS,
        }
    }
}

impl fmt::Display for SolverKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            SolverKind::Pomcp => "pomcp",
            SolverKind::Ppgi => "ppgi",
        })
    }
}

/// POMCP settings used for `problem`.
pub fn pomcp_config(problem: Problem) -> PomcpConfig {
    match problem {
        // c = 250, about twice the reward range: at the reward range the tree sometimes
        // listens once too often after two consistent listens, and much smaller constants let
        // an early unlucky -100 lock listening in.
        Problem::Tiger => PomcpConfig {
            exploration: Some(250.0),
            ..PomcpConfig::default()
        },
        // c = 20 (the reward range), legal actions in the tree, Silver's preferred actions in
        // the rollouts; his tree prior (10 visits at value 1.0) is off because on returns of
        // 5-20 it penalises exactly the preferred actions.
        Problem::RockSample { .. } => PomcpConfig::default(),
    }
}

/// PPGI settings used for `problem`.
pub fn ppgi_config(problem: Problem) -> PpgiConfig {
    match problem {
        Problem::Tiger => PpgiConfig {
            width: 4,
            depth: 12,
            particles: 500,
            samples_per_node: 64,
            root_samples: 500,
            leaf_rollout_steps: 0,
            ..PpgiConfig::default()
        },
        Problem::RockSample { .. } => PpgiConfig {
            width: 4,
            depth: 12,
            particles: 200,
            samples_per_node: 12,
            root_samples: 48,
            leaf_rollout_steps: 40,
            ..PpgiConfig::default()
        },
    }
}

/// Optional changes to the default solver settings of a problem.
#[derive(Clone, Copy, Debug, Default)]
pub struct Overrides {
    /// POMCP exploration constant.
    pub exploration: Option<f64>,
    /// POMCP prior (visit count, value) for preferred actions in new nodes; a count of 0
    /// turns the prior off.
    pub preferred_prior: Option<(u32, f64)>,
    /// PPGI graph width.
    pub width: Option<usize>,
    /// PPGI graph depth (the most layers, with a depth fitted to the budget).
    pub depth: Option<usize>,
    /// Passes per step PPGI fits its graph's depth for (`None`: a fixed depth).
    pub fitted_passes: Option<u32>,
    /// PPGI samples per node.
    pub samples_per_node: Option<usize>,
    /// PPGI particles pushed through the graph in the forward pass.
    pub graph_particles: Option<usize>,
    /// PPGI's acceptance threshold, in standard errors of the paired gain.
    pub acceptance_z: Option<f64>,
    /// PPGI's correction of that threshold for the candidates compared (`None`: the default).
    pub acceptance_correction: Option<crate::AcceptanceCorrection>,
    /// How PPGI values a candidate action with its chosen edges (`None`: the default).
    pub action_value: Option<crate::ActionValue>,
    /// Whether PPGI's root may skip its action (`None`: the default).
    pub skip_root: Option<bool>,
    /// The action of the histories PPGI gives its unreached nodes (`None`: the default).
    pub spare_history: Option<crate::SpareHistory>,
    /// Rollout steps: PPGI's beyond the last layer, POMCP's from a new leaf (POMCP's default:
    /// down to its depth limit).
    pub leaf_rollout_steps: Option<usize>,
    /// Both solvers' rollout policy (the model's by default).
    pub rollout: crate::Rollout,
    /// Threads one search runs on (`None`: one).
    pub search_threads: Option<usize>,
}

/// The POMCP and PPGI settings `run` uses for `problem`: the defaults changed by `overrides`.
pub fn configs(problem: Problem, overrides: &Overrides) -> (PomcpConfig, PpgiConfig) {
    let mut pomcp = pomcp_config(problem);
    if overrides.exploration.is_some() {
        pomcp.exploration = overrides.exploration;
    }
    if let Some((count, value)) = overrides.preferred_prior {
        pomcp.preferred_prior = (count > 0).then_some((count, value));
    }
    let mut ppgi = ppgi_config(problem);
    pomcp.rollout = overrides.rollout;
    ppgi.rollout = overrides.rollout;
    ppgi.width = overrides.width.unwrap_or(ppgi.width);
    ppgi.depth = overrides.depth.unwrap_or(ppgi.depth);
    ppgi.fitted_passes = overrides.fitted_passes.or(ppgi.fitted_passes);
    ppgi.samples_per_node = overrides.samples_per_node.unwrap_or(ppgi.samples_per_node);
    ppgi.particles = overrides.graph_particles.unwrap_or(ppgi.particles);
    ppgi.acceptance_z = overrides.acceptance_z.unwrap_or(ppgi.acceptance_z);
    ppgi.acceptance_correction = overrides
        .acceptance_correction
        .unwrap_or(ppgi.acceptance_correction);
    ppgi.action_value = overrides.action_value.unwrap_or(ppgi.action_value);
    ppgi.skip_root = overrides.skip_root.unwrap_or(ppgi.skip_root);
    ppgi.spare_history = overrides.spare_history.unwrap_or(ppgi.spare_history);
    ppgi.leaf_rollout_steps = overrides
        .leaf_rollout_steps
        .unwrap_or(ppgi.leaf_rollout_steps);
    if overrides.leaf_rollout_steps.is_some() {
        pomcp.rollout_steps = overrides.leaf_rollout_steps;
    }
    ppgi.search_threads = overrides.search_threads.unwrap_or(ppgi.search_threads);
    (pomcp, ppgi)
}

/// Runs `solver` on `problem` with the default settings changed by `overrides`. RockSample
/// layouts that are not fixed are drawn from `config.seed`.
pub fn run(
    problem: Problem,
    solver: SolverKind,
    overrides: Overrides,
    config: &EvalConfig,
    on_episode: &(dyn Fn(usize, &EpisodeReport) + Sync),
) -> Result<EvalReport, SuiteRunError> {
    let (pomcp, ppgi) = configs(problem, &overrides);
    let search_threads = overrides.search_threads.unwrap_or(1);
    if !(1..=solver.max_search_threads()).contains(&search_threads) {
        return Err(SuiteError::SearchThreads {
            solver,
            threads: search_threads,
            max: solver.max_search_threads(),
        }
        .into());
    }
    let settings = Settings {
        solver,
        pomcp,
        ppgi,
        search_threads,
    };
    match problem {
        Problem::Tiger => {
            let model = Tiger::default();
            run_model(&model, &settings, config, Some(&model), on_episode)
        }
        Problem::RockSample { size, rocks } => {
            let model = RockSample::new(size, rocks, config.seed).map_err(SuiteError::from)?;
            run_model(&model, &settings, config, None, on_episode)
        }
    }
}

struct Settings {
    solver: SolverKind,
    pomcp: PomcpConfig,
    ppgi: PpgiConfig,
    search_threads: usize,
}

fn run_model<M>(
    model: &M,
    settings: &Settings,
    config: &EvalConfig,
    exact: Option<&dyn ExactFilter<M>>,
    on_episode: &(dyn Fn(usize, &EpisodeReport) + Sync),
) -> Result<EvalReport, SuiteRunError>
where
    M: crate::SharedModel,
{
    let report = match settings.solver {
        SolverKind::Pomcp => {
            let base = &settings.pomcp;
            evaluate(
                model,
                config,
                |seed| {
                    ParallelPomcp::new(
                        model,
                        PomcpConfig {
                            seed,
                            ..base.clone()
                        },
                        settings.search_threads,
                    )
                },
                exact,
                on_episode,
            )?
        }
        SolverKind::Ppgi => {
            let base = &settings.ppgi;
            evaluate(
                model,
                config,
                |seed| {
                    Ppgi::new(
                        model,
                        PpgiConfig {
                            seed,
                            ..base.clone()
                        },
                    )
                },
                exact,
                on_episode,
            )?
        }
    };
    Ok(report)
}

/// A suite run that failed.
#[derive(Debug, thiserror::Error)]
pub enum SuiteRunError {
    /// Bad problem parameters.
    #[error(transparent)]
    Suite(#[from] SuiteError),
    /// The evaluation failed.
    #[error(transparent)]
    Eval(#[from] EvalError),
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_parse_and_round_trip() {
        assert_eq!("tiger".parse::<Problem>(), Ok(Problem::Tiger));
        let rs: Problem = "RockSample:11:11".parse().expect("parses");
        assert_eq!(
            rs,
            Problem::RockSample {
                size: 11,
                rocks: 11
            }
        );
        assert_eq!(rs.to_string(), "rocksample:11:11");
        assert!(matches!(
            "rocksample:7".parse::<Problem>(),
            Err(SuiteError::UnknownProblem(_))
        ));
        assert!(matches!(
            "rocksample:7:x".parse::<Problem>(),
            Err(SuiteError::UnknownProblem(_))
        ));
        assert_eq!("PPGI".parse::<SolverKind>(), Ok(SolverKind::Ppgi));
        assert!("despot".parse::<SolverKind>().is_err());
    }

    #[test]
    fn bad_rocksample_sizes_fail_cleanly() {
        let config = EvalConfig {
            episodes: 1,
            budget: std::time::Duration::from_millis(1),
            max_steps: 1,
            particles: 10,
            belief_share: 0.1,
            seed: 0,
            threads: 1,
            worlds: None,
        };
        let result = run(
            Problem::RockSample { size: 7, rocks: 40 },
            SolverKind::Pomcp,
            Overrides::default(),
            &config,
            &|_, _| {},
        );
        assert!(matches!(
            result,
            Err(SuiteRunError::Suite(SuiteError::RockSample(_)))
        ));
        let threads = |solver, threads| {
            let overrides = Overrides {
                search_threads: Some(threads),
                ..Overrides::default()
            };
            run(Problem::Tiger, solver, overrides, &config, &|_, _| {})
        };
        assert!(threads(SolverKind::Pomcp, 2).is_ok());
        assert!(threads(SolverKind::Ppgi, 2).is_ok());
        for (solver, n) in [
            (SolverKind::Ppgi, 0),
            (SolverKind::Pomcp, 0),
            (SolverKind::Pomcp, 65),
        ] {
            let err = threads(solver, n).expect_err("refused");
            assert!(
                matches!(err, SuiteRunError::Suite(SuiteError::SearchThreads { .. })),
                "{solver} with {n}: {err}"
            );
        }
    }
}
