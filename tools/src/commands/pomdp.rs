//! `jumble pomdp`: run an online POMDP solver on a benchmark under a hard per-step deadline.
//!
//! Prints the mean discounted return with its standard error, solver iterations per step
//! (POMCP simulations or PPGI passes), per-step planning wall time (p50/p99/max, measured from
//! the observation to the committed action, tree/graph reuse and belief update included) and
//! deadline misses. Progress goes to stderr. For Tiger it also prints the conditional
//! Monte-Carlo estimate of the same expected return (see `jumble_pomdp::ExactFilter`), whose
//! standard error is about 7 times smaller than the sampled return's. `--json` also lists
//! every episode's return in episode order, for comparisons paired by world.
use std::time::Duration;

use crate::ensure_input;
use crate::error::{BadInput, CliError, CliResult};
use anyhow::Context;
use indicatif::{ProgressBar, ProgressStyle};
use jumble_pomdp::suite::{self, Overrides, Problem, SolverKind};
use jumble_pomdp::{EpisodeReport, EvalConfig, EvalReport};

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Benchmark: `tiger`, `rocksample:7:8`, `rocksample:11:11`, `rocksample:15:15`
    /// (any `rocksample:N:K`; layouts other than 7:8 and 11:11 are drawn from --seed).
    #[arg(long)]
    problem: String,
    /// Solver: `pomcp` or `ppgi`.
    #[arg(long)]
    solver: String,
    /// Planning budget per step in milliseconds (a hard deadline).
    #[arg(long)]
    budget_ms: u64,
    /// Number of episodes.
    #[arg(long, default_value_t = 100)]
    episodes: usize,
    /// Master seed (world, belief and solver streams derive from it).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Episodes run in parallel (per-step budgets stay per episode); each takes
    /// --search-threads threads.
    #[arg(long, default_value_t = 1)]
    threads: usize,
    /// Threads one search runs on (POMCP: root parallelisation, one tree per thread; PPGI: a
    /// layer's candidate actions evaluated in parallel). Give every search thread a core of its
    /// own: --threads × --search-threads ≤ cores.
    #[arg(long, default_value_t = 1)]
    search_threads: usize,
    /// Step cap per episode [default: 100 for Tiger (the fixed horizon), 200 for RockSample].
    #[arg(long)]
    max_steps: Option<usize>,
    /// Particles in the agent's belief.
    #[arg(long, default_value_t = 1000)]
    particles: usize,
    /// POMCP exploration constant [default: the reward range].
    #[arg(long)]
    exploration: Option<f64>,
    /// POMCP prior for the model's preferred actions in new tree nodes: this many virtual
    /// visits (0 turns the prior off) ...
    #[arg(long)]
    prior_count: Option<u32>,
    /// ... at this value.
    #[arg(long, default_value_t = 1.0, requires = "prior_count")]
    prior_value: f64,
    /// PPGI graph width.
    #[arg(long)]
    width: Option<usize>,
    /// PPGI graph depth (with --fit-depth: the most layers).
    #[arg(long)]
    depth: Option<usize>,
    /// Fit PPGI's graph depth to the budget: keep the deepest graph (2 layers at least, --depth
    /// at most) of which this many improvement passes fit in a step, priced from what each
    /// layer took [default: a fixed depth].
    #[arg(long, value_name = "PASSES")]
    fit_depth: Option<u32>,
    /// PPGI particles sampled per node and candidate action in the backward pass.
    #[arg(long)]
    samples_per_node: Option<usize>,
    /// Rollout steps: PPGI's, valuing the particles leaving the last layer; POMCP's, valuing a
    /// new leaf [default for POMCP: down to its depth limit, 90 steps].
    #[arg(long)]
    leaf_rollout_steps: Option<usize>,
    /// PPGI particles pushed through the graph in each forward pass (not the agent's belief:
    /// that is --particles).
    #[arg(long)]
    graph_particles: Option<usize>,
    /// PPGI changes a node only when the gain exceeds this many standard errors of the paired
    /// per-sample difference [default: 1].
    #[arg(long)]
    acceptance_z: Option<f64>,
    /// PPGI's threshold for the best of a node's k candidate actions: `none`, --acceptance-z
    /// whatever k; `sidak`, raised so that the best of k equal candidates passes it by noise
    /// as often as one would pass --acceptance-z; or `holdout`, the best judged against
    /// --acceptance-z on a fresh sample that played no part in choosing it [default: none].
    #[arg(long, value_enum)]
    acceptance_correction: Option<CorrectionArg>,
    /// How PPGI values a candidate action followed by the edges it chose per observation:
    /// `in-sample`, on the samples that chose the edges (optimistic, the more so the more
    /// observations the action splits its samples into); or `cross-fit`, each half of the
    /// samples valued with the edges the other half chose [default: in-sample].
    #[arg(long, value_enum)]
    action_value: Option<ActionValueArg>,
    /// PPGI's root may skip its action: when starting now in a node of the graph's second layer
    /// is worth more (chosen on half the root's samples, judged on the other half), the graph
    /// moves up one layer as if the action had been taken.
    #[arg(long)]
    skip_root: bool,
    /// The action of the history PPGI gives a node no particle reached, when it does not follow
    /// its parent's (half the time): `random`, a legal action drawn uniformly; or `runner-up`,
    /// the parent's best-valued other action in its last improvement, so the alternative
    /// closest to winning gets a continuation of its own [default: random].
    #[arg(long, value_enum)]
    spare_history: Option<SpareHistoryArg>,
    /// The policy where the solver does not search (POMCP's rollouts; PPGI's first action at a
    /// node and its leaf rollouts): `model`, the model's domain knowledge (for Tiger the
    /// closed-form optimal policy, for RockSample its preferred actions), or `random`, uniform
    /// over the legal actions as in the published baselines.
    #[arg(long, value_enum, default_value_t = RolloutArg::Model)]
    rollout: RolloutArg,
    /// RockSample only: episode i starts in the world of line i of FILE instead of the one
    /// --seed draws (observations and the solver still follow --seed), to compare with another
    /// solver's runs paired by world. A line is one character per rock, rock 0 first: `1` good,
    /// `0` bad (`tools/despot-baseline/worlds.py` writes DESPOT's runs so); empty lines and
    /// lines starting with `#` are skipped. FILE must hold at least --episodes worlds.
    #[arg(long, value_name = "FILE")]
    worlds: Option<std::path::PathBuf>,
    /// Print one JSON object instead of text.
    #[arg(long)]
    json: bool,
}

pub fn run(args: Args) -> CliResult {
    let problem: Problem = args.problem.parse().context("--problem").bad_input()?;
    let solver: SolverKind = args.solver.parse().context("--solver").bad_input()?;
    let config = eval_config(&args, problem)?;
    let overrides = overrides(&args)?;
    let cores = std::thread::available_parallelism().map_or(1, std::num::NonZero::get);
    let wanted = args.threads.saturating_mul(args.search_threads);
    if wanted > cores {
        eprintln!(
            "warning: {} episode(s) × {} search thread(s) = {wanted} threads on {cores} core(s): \
             the searches share cores, so each gets less than its budget's worth of work",
            args.threads, args.search_threads
        );
    }
    let progress = ProgressBar::new(args.episodes as u64);
    let style =
        ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {pos}/{len} episodes {msg}")
            .context("progress bar template")?
            .progress_chars("=> ");
    progress.set_style(style);
    let running = std::sync::Mutex::new((0usize, 0.0f64));
    let report = suite::run(problem, solver, overrides, &config, &|_, episode| {
        if let Ok(mut sum) = running.lock() {
            sum.0 += 1;
            sum.1 += episode.discounted_return;
            progress.set_message(format!("mean return {:.2}", sum.1 / sum.0 as f64));
        }
        progress.inc(1);
    })
    .with_context(|| format!("running {solver} on {problem}"))?;
    progress.finish_and_clear();
    let run = Run {
        problem,
        solver,
        rollout: overrides.rollout,
        settings: suite::configs(problem, &overrides),
        search_threads: args.search_threads,
        budget_ms: args.budget_ms,
        config: &config,
        report: &report,
    };
    if args.json {
        println!("{}", run.json());
    } else {
        run.print();
    }
    Ok(())
}

/// The evaluation the flags ask for; a flag out of range is bad input.
fn eval_config(args: &Args, problem: Problem) -> Result<EvalConfig, CliError> {
    ensure_input!(args.budget_ms > 0, "--budget-ms must be at least 1");
    ensure_input!(args.episodes > 0, "--episodes must be at least 1");
    ensure_input!(args.threads > 0, "--threads must be at least 1");
    ensure_input!(
        (1..=jumble_pomdp::MAX_SEARCH_THREADS).contains(&args.search_threads),
        "--search-threads must be 1 to {}, got {}",
        jumble_pomdp::MAX_SEARCH_THREADS,
        args.search_threads
    );
    ensure_input!(args.particles > 0, "--particles must be at least 1");
    let max_steps = args
        .max_steps
        .unwrap_or_else(|| problem.default_max_steps());
    ensure_input!(max_steps > 0, "--max-steps must be at least 1");
    let worlds = match &args.worlds {
        Some(path) => Some(read_worlds(path, problem, args.episodes)?.into()),
        None => None,
    };
    Ok(EvalConfig {
        episodes: args.episodes,
        budget: Duration::from_millis(args.budget_ms),
        max_steps,
        particles: args.particles,
        belief_share: 0.1,
        seed: args.seed,
        threads: args.threads,
        worlds,
    })
}

/// The worlds of `--worlds`: RockSample's good rocks per line (rock i good: bit i), at least
/// `episodes` of them; a line that is not one `0` or `1` per rock is bad input, named by its
/// number.
fn read_worlds(
    path: &std::path::Path,
    problem: Problem,
    episodes: usize,
) -> Result<Vec<u64>, CliError> {
    let Problem::RockSample { rocks, .. } = problem else {
        return Err(CliError::bad_input(anyhow::anyhow!(
            "--worlds: only RockSample has worlds to give"
        )));
    };
    ensure_input!(
        rocks <= u64::BITS as usize,
        "--worlds: a world is a code of {} bits, one per rock; {rocks} rocks do not fit",
        u64::BITS
    );
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("--worlds: reading {}", path.display()))
        .bad_input()?;
    let mut worlds = Vec::new();
    for (index, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') {
            continue;
        }
        let valid = line.len() == rocks && line.bytes().all(|b| b == b'0' || b == b'1');
        ensure_input!(
            valid,
            "--worlds: {} line {}: expected {rocks} characters of 0 (bad) or 1 (good), one per \
             rock, got {line:?}",
            path.display(),
            index + 1
        );
        let code = line.bytes().enumerate().fold(0u64, |code, (rock, b)| {
            code | (u64::from(b == b'1') << rock)
        });
        worlds.push(code);
    }
    ensure_input!(
        worlds.len() >= episodes,
        "--worlds: {} holds {} worlds, fewer than the {episodes} episodes asked for",
        path.display(),
        worlds.len()
    );
    Ok(worlds)
}

/// The solver settings the flags override.
fn overrides(args: &Args) -> Result<Overrides, CliError> {
    if let Some(c) = args.exploration {
        ensure_input!(
            c.is_finite() && c >= 0.0,
            "--exploration must be a finite number >= 0, got {c}"
        );
    }
    if let Some(z) = args.acceptance_z {
        ensure_input!(
            z.is_finite() && z >= 0.0,
            "--acceptance-z must be a finite number >= 0, got {z}"
        );
    }
    ensure_input!(
        args.prior_value.is_finite(),
        "--prior-value must be finite, got {}",
        args.prior_value
    );
    for (flag, value) in [
        ("--width", args.width),
        ("--depth", args.depth),
        ("--samples-per-node", args.samples_per_node),
        ("--graph-particles", args.graph_particles),
    ] {
        ensure_input!(value != Some(0), "{flag} must be at least 1");
    }
    ensure_input!(
        args.fit_depth != Some(0),
        "--fit-depth must be at least 1 pass"
    );
    Ok(Overrides {
        exploration: args.exploration,
        preferred_prior: args.prior_count.map(|count| (count, args.prior_value)),
        width: args.width,
        depth: args.depth,
        fitted_passes: args.fit_depth,
        samples_per_node: args.samples_per_node,
        graph_particles: args.graph_particles,
        acceptance_z: args.acceptance_z,
        acceptance_correction: args.acceptance_correction.map(Into::into),
        action_value: args.action_value.map(Into::into),
        skip_root: args.skip_root.then_some(true),
        spare_history: args.spare_history.map(Into::into),
        leaf_rollout_steps: args.leaf_rollout_steps,
        rollout: args.rollout.into(),
        search_threads: Some(args.search_threads),
    })
}

#[derive(clap::ValueEnum, Clone, Copy, Debug)]
enum RolloutArg {
    Model,
    Random,
}

#[derive(clap::ValueEnum, Clone, Copy, Debug)]
enum CorrectionArg {
    None,
    Sidak,
    Holdout,
}

impl From<CorrectionArg> for jumble_pomdp::AcceptanceCorrection {
    fn from(c: CorrectionArg) -> Self {
        match c {
            CorrectionArg::None => jumble_pomdp::AcceptanceCorrection::None,
            CorrectionArg::Sidak => jumble_pomdp::AcceptanceCorrection::Sidak,
            CorrectionArg::Holdout => jumble_pomdp::AcceptanceCorrection::Holdout,
        }
    }
}

#[derive(clap::ValueEnum, Clone, Copy, Debug)]
enum ActionValueArg {
    InSample,
    CrossFit,
}

impl From<ActionValueArg> for jumble_pomdp::ActionValue {
    fn from(v: ActionValueArg) -> Self {
        match v {
            ActionValueArg::InSample => jumble_pomdp::ActionValue::InSample,
            ActionValueArg::CrossFit => jumble_pomdp::ActionValue::CrossFit,
        }
    }
}

#[derive(clap::ValueEnum, Clone, Copy, Debug)]
enum SpareHistoryArg {
    Random,
    RunnerUp,
}

impl From<SpareHistoryArg> for jumble_pomdp::SpareHistory {
    fn from(v: SpareHistoryArg) -> Self {
        match v {
            SpareHistoryArg::Random => jumble_pomdp::SpareHistory::Random,
            SpareHistoryArg::RunnerUp => jumble_pomdp::SpareHistory::RunnerUp,
        }
    }
}

impl From<RolloutArg> for jumble_pomdp::Rollout {
    fn from(r: RolloutArg) -> Self {
        match r {
            RolloutArg::Model => jumble_pomdp::Rollout::Model,
            RolloutArg::Random => jumble_pomdp::Rollout::Random,
        }
    }
}

/// A finished evaluation and what it was run with, for printing.
struct Run<'a> {
    problem: Problem,
    solver: SolverKind,
    rollout: jumble_pomdp::Rollout,
    settings: (jumble_pomdp::PomcpConfig, jumble_pomdp::PpgiConfig),
    search_threads: usize,
    budget_ms: u64,
    config: &'a EvalConfig,
    report: &'a EvalReport,
}

impl Run<'_> {
    fn json(&self) -> serde_json::Value {
        let report = self.report;
        serde_json::json!({
            "problem": self.problem.to_string(),
            "solver": self.solver.to_string(),
            "rollout": self.rollout.name(),
            "budget_ms": self.budget_ms,
            "max_steps": self.config.max_steps,
            "threads": self.config.threads,
            "search_threads": self.search_threads,
            "settings": self.settings_json(),
            "seed": self.config.seed,
            "given_worlds": self.config.worlds.is_some(),
            "mean_return": report.mean_return,
            "stderr": report.stderr,
            "conditional": report.conditional.map(|c| serde_json::json!({
                "mean_return": c.mean,
                "stderr": c.stderr,
            })),
            "episodes": report.episodes,
            "steps": report.steps,
            "sims_per_step": report.sims_per_step,
            "iterations": self.iterations_json(),
            "depth": self.depth_json(),
            "plan_ms": {
                "p50": report.plan_ms.p50,
                "p99": report.plan_ms.p99,
                "max": report.plan_ms.max,
            },
            "deadline_misses": report.deadline_misses,
            "deprived_updates": report.deprived_updates,
            "terminated_episodes": report.terminated_episodes,
            "episode_returns": self.episode_returns(|e| Some(e.discounted_return)),
            "episode_expected_returns": report
                .conditional
                .map(|_| self.episode_returns(|e| e.expected_return)),
        })
    }

    /// One value per episode, in episode order. Episode `i` of a seed starts from the same world
    /// (hidden state) in every run of that seed, so two runs' lists pair by world (a paired
    /// difference of two settings leaves out how hard the worlds were;
    /// `tools/ppgi-sweep/summarize.py` uses it).
    fn episode_returns(&self, value: impl Fn(&EpisodeReport) -> Option<f64>) -> Vec<Option<f64>> {
        self.report.per_episode.iter().map(value).collect()
    }

    /// The solver's iterations per step (simulations or passes): every step's mean and median,
    /// and the first step's mean and median, the same decision from the initial belief in every
    /// episode (late steps, near the end of an episode, are cheap and many).
    fn iterations_json(&self) -> serde_json::Value {
        self.per_step_json(|e| e.iterations.iter().map(|&i| i as f64).collect())
    }

    /// The same for the solver's depth (POMCP's deepest simulation, PPGI's graph depth).
    fn depth_json(&self) -> serde_json::Value {
        self.per_step_json(|e| e.depths.iter().map(|&d| d as f64).collect())
    }

    /// Every step's mean and median of a per-step value, and the first step's mean and median.
    fn per_step_json(&self, values: impl Fn(&EpisodeReport) -> Vec<f64>) -> serde_json::Value {
        let per_episode: Vec<Vec<f64>> = self.report.per_episode.iter().map(values).collect();
        let all: Vec<f64> = per_episode.iter().flatten().copied().collect();
        let first: Vec<f64> = per_episode
            .iter()
            .filter_map(|e| e.first().copied())
            .collect();
        let (all, first) = (jumble_stats::describe(&all), jumble_stats::describe(&first));
        serde_json::json!({
            "mean": all.mean,
            "median": all.median,
            "first_step_mean": first.mean,
            "first_step_median": first.median,
        })
    }

    /// The solver's effective settings (defaults and flags).
    fn settings_json(&self) -> serde_json::Value {
        let (pomcp, ppgi) = &self.settings;
        match self.solver {
            SolverKind::Pomcp => serde_json::json!({
                "exploration": pomcp.exploration,
                "max_depth": pomcp.max_depth,
                "rollout_steps": pomcp.rollout_steps,
                "preferred_prior": pomcp.preferred_prior,
            }),
            SolverKind::Ppgi => serde_json::json!({
                "width": ppgi.width,
                "depth": ppgi.depth,
                "fitted_passes": ppgi.fitted_passes,
                "graph_particles": ppgi.particles,
                "samples_per_node": ppgi.samples_per_node,
                "root_samples": ppgi.root_samples,
                "leaf_rollout_steps": ppgi.leaf_rollout_steps,
                "max_observation_edges": ppgi.max_observation_edges,
                "acceptance_z": ppgi.acceptance_z,
                "acceptance_correction": ppgi.acceptance_correction.name(),
                "action_value": ppgi.action_value.name(),
                "skip_root": ppgi.skip_root,
                "spare_history": ppgi.spare_history.name(),
            }),
        }
    }

    fn print(&self) {
        let report = self.report;
        let unit = match self.solver {
            SolverKind::Pomcp => "simulations",
            SolverKind::Ppgi => "passes",
        };
        println!(
            "{} on {}, {} rollouts, {} search thread(s), {} ms per step, {} episodes, {} steps",
            self.solver,
            self.problem,
            self.rollout.name(),
            self.search_threads,
            self.budget_ms,
            report.episodes,
            report.steps
        );
        println!(
            "  mean discounted return  {:.3} +- {:.3} (standard error)",
            report.mean_return, report.stderr
        );
        if let Some(conditional) = report.conditional {
            println!(
                "  conditional estimate    {:.3} +- {:.3} (expected rewards under the exact belief)",
                conditional.mean, conditional.stderr
            );
        }
        println!("  {unit} per step  {:.1}", report.sims_per_step);
        println!(
            "  step wall time (ms)     p50 {:.3}  p99 {:.3}  max {:.3}",
            report.plan_ms.p50, report.plan_ms.p99, report.plan_ms.max
        );
        println!(
            "  deadline misses         {} of {} steps",
            report.deadline_misses, report.steps
        );
        println!("  belief deprivations     {}", report.deprived_updates);
        println!(
            "  episodes ended terminal {} of {}",
            report.terminated_episodes, report.episodes
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::error::Exit;

    fn args(flags: &[&str]) -> Args {
        let base = ["pomdp", "--problem", "tiger", "--solver", "pomcp"];
        let argv: Vec<&str> = base.iter().chain(flags).copied().collect();
        crate::commands::parse_args(&argv)
    }

    #[test]
    fn worlds_are_read_one_a_line_and_bad_lines_are_named() {
        let dir = tempfile::tempdir().expect("temp dir");
        let rocksample: Problem = "rocksample:7:8".parse().expect("problem");
        let file = |name: &str, text: &str| {
            let path = dir.path().join(name);
            std::fs::write(&path, text).expect("write");
            path
        };
        let good = file(
            "good.txt",
            "# DESPOT runs\n10000000\n\n00000011\n11111111\n",
        );
        let worlds = read_worlds(&good, rocksample, 3).expect("valid");
        assert_eq!(
            worlds,
            [0b1, 0b1100_0000, 0xFF],
            "rock 0 is the first character"
        );
        let error = |path: &std::path::Path, episodes| {
            let error = read_worlds(path, rocksample, episodes).expect_err("bad");
            assert!(matches!(error.exit, crate::error::Exit::BadInput));
            format!("{:#}", error.error)
        };
        assert!(error(&good, 4).contains("holds 3 worlds, fewer than the 4"));
        let short = file("short.txt", "10000000\n1000000\n");
        assert!(error(&short, 1).contains("line 2: expected 8 characters"));
        let letters = file("letters.txt", "1000000x\n");
        assert!(error(&letters, 1).contains("line 1"));
        assert!(error(&dir.path().join("missing.txt"), 1).contains("missing.txt"));
        let wide = Problem::RockSample { size: 7, rocks: 70 };
        let seventy = file("seventy.txt", &format!("{}\n", "1".repeat(70)));
        let refused = read_worlds(&seventy, wide, 1).expect_err("70 rocks");
        assert!(format!("{:#}", refused.error).contains("70 rocks do not fit"));
        let tiger: Problem = "tiger".parse().expect("tiger");
        assert!(
            read_worlds(&good, tiger, 1).is_err(),
            "Tiger has no worlds to give"
        );
        let path = good.to_str().expect("utf-8 path");
        let argv = ["pomdp", "--problem", "rocksample:7:8", "--solver", "pomcp"];
        let flags = ["--budget-ms", "5", "--episodes", "2", "--worlds", path];
        let args: Args = crate::commands::parse_args(&[&argv[..], &flags].concat());
        let config = eval_config(&args, rocksample).expect("valid");
        assert_eq!(
            config.worlds.as_deref(),
            Some(&[0b1, 0b1100_0000, 0xFF][..])
        );
        assert!(eval_config(&args, tiger).is_err(), "--worlds with Tiger");
    }

    #[test]
    fn flags_out_of_range_are_bad_input() {
        let problem: Problem = "tiger".parse().expect("tiger");
        assert!(eval_config(&args(&["--budget-ms", "5"]), problem).is_ok());
        for flags in [
            &["--budget-ms", "0"][..],
            &["--budget-ms", "5", "--threads", "0"][..],
            &["--budget-ms", "5", "--search-threads", "0"][..],
            &["--budget-ms", "5", "--max-steps", "0"][..],
        ] {
            let err = eval_config(&args(flags), problem).expect_err("refused");
            assert_eq!(err.exit, Exit::BadInput, "{flags:?}");
        }
        let err = overrides(&args(&["--budget-ms", "5", "--width", "0"])).expect_err("refused");
        assert_eq!(err.exit, Exit::BadInput);
    }

    #[test]
    fn the_graph_flags_reach_ppgi_and_the_rest_keep_the_problems_defaults() {
        let problem: Problem = "rocksample:7:8".parse().expect("problem");
        let flags = [
            "--budget-ms",
            "5",
            "--width",
            "8",
            "--graph-particles",
            "50",
        ];
        let (_, ppgi) = suite::configs(problem, &overrides(&args(&flags)).expect("valid"));
        let defaults = suite::ppgi_config(problem);
        assert_eq!((ppgi.width, ppgi.particles), (8, 50));
        assert_eq!(ppgi.depth, defaults.depth);
        assert_eq!(ppgi.samples_per_node, defaults.samples_per_node);
        assert_eq!(ppgi.fitted_passes, None, "a fixed depth unless asked for");
        let fitted = overrides(&args(&["--budget-ms", "5", "--fit-depth", "4"])).expect("valid");
        assert_eq!(suite::configs(problem, &fitted).1.fitted_passes, Some(4));
        let no_passes = overrides(&args(&["--budget-ms", "5", "--fit-depth", "0"]));
        assert!(no_passes.is_err(), "a depth fitted for no pass");
        let zero = overrides(&args(&["--budget-ms", "5", "--graph-particles", "0"]));
        assert!(zero.is_err(), "no particles to push through the graph");
        let negative = overrides(&args(&["--budget-ms", "5", "--acceptance-z=-1"]));
        assert!(negative.is_err(), "a negative threshold");
    }

    #[test]
    fn the_root_skip_cross_fitting_and_runner_up_histories_are_off_unless_asked_for() {
        let problem: Problem = "rocksample:7:8".parse().expect("problem");
        let ppgi =
            |flags: &[&str]| suite::configs(problem, &overrides(&args(flags)).expect("valid")).1;
        let plain = ppgi(&["--budget-ms", "5"]);
        assert!(!plain.skip_root);
        assert_eq!(plain.action_value, jumble_pomdp::ActionValue::InSample);
        assert_eq!(plain.spare_history, jumble_pomdp::SpareHistory::Random);
        let asked = ppgi(&[
            "--budget-ms",
            "5",
            "--skip-root",
            "--action-value",
            "cross-fit",
            "--spare-history",
            "runner-up",
        ]);
        assert!(asked.skip_root);
        assert_eq!(asked.action_value, jumble_pomdp::ActionValue::CrossFit);
        assert_eq!(asked.spare_history, jumble_pomdp::SpareHistory::RunnerUp);
    }

    #[test]
    fn the_json_lists_every_episodes_return_in_episode_order() {
        let problem: Problem = "tiger".parse().expect("tiger");
        let flags = ["--budget-ms", "1", "--episodes", "3", "--max-steps", "4"];
        let args = args(&[&flags[..], &["--threads", "2"]].concat());
        let config = eval_config(&args, problem).expect("valid");
        let overrides = overrides(&args).expect("valid");
        let report =
            suite::run(problem, SolverKind::Pomcp, overrides, &config, &|_, _| {}).expect("runs");
        let run = Run {
            problem,
            solver: SolverKind::Pomcp,
            rollout: overrides.rollout,
            settings: suite::configs(problem, &overrides),
            search_threads: 1,
            budget_ms: 1,
            config: &config,
            report: &report,
        };
        let json = run.json();
        let listed = |key: &str| -> Vec<f64> {
            let values = json[key]
                .as_array()
                .unwrap_or_else(|| panic!("{key}: {json}"));
            values
                .iter()
                .filter_map(serde_json::Value::as_f64)
                .collect()
        };
        let returns: Vec<f64> = report
            .per_episode
            .iter()
            .map(|e| e.discounted_return)
            .collect();
        assert_eq!(returns.len(), 3);
        assert_eq!(listed("episode_returns"), returns);
        let mean = returns.iter().sum::<f64>() / 3.0;
        assert!(
            (mean - report.mean_return).abs() < 1e-9,
            "the mean is theirs"
        );
        // Tiger has the exact filter: the conditional estimate's terms, one per episode.
        assert_eq!(listed("episode_expected_returns").len(), 3);
        let depths: Vec<f64> = report
            .per_episode
            .iter()
            .flat_map(|e| e.depths.iter().map(|&d| d as f64))
            .collect();
        assert_eq!(depths.len(), report.steps, "a depth per step");
        let mean = depths.iter().sum::<f64>() / depths.len() as f64;
        let reported = json["depth"]["mean"].as_f64().expect("the mean depth");
        assert!((reported - mean).abs() < 1e-9, "{reported} against {mean}");
    }

    #[test]
    fn rollout_steps_and_search_threads_reach_both_solvers() {
        let problem: Problem = "tiger".parse().expect("tiger");
        let configs =
            |flags: &[&str]| suite::configs(problem, &overrides(&args(flags)).expect("valid"));
        let (pomcp, ppgi) = configs(&["--budget-ms", "5"]);
        assert_eq!(
            pomcp.rollout_steps, None,
            "POMCP rolls out to its depth limit"
        );
        assert_eq!(ppgi.search_threads, 1);
        let (pomcp, ppgi) = configs(&[
            "--budget-ms",
            "5",
            "--leaf-rollout-steps",
            "0",
            "--search-threads",
            "2",
        ]);
        assert_eq!((pomcp.rollout_steps, ppgi.leaf_rollout_steps), (Some(0), 0));
        assert_eq!(ppgi.search_threads, 2);
    }

    #[test]
    fn the_rollout_is_the_models_unless_random_is_asked_for() {
        let rollout = |flags: &[&str]| overrides(&args(flags)).expect("valid").rollout;
        assert_eq!(rollout(&["--budget-ms", "5"]), jumble_pomdp::Rollout::Model);
        assert_eq!(
            rollout(&["--budget-ms", "5", "--rollout", "random"]),
            jumble_pomdp::Rollout::Random
        );
    }
}
