//! `jumble experiment`: the paper's experiments as one reproducible, resumable, sharded
//! command. Every method plays the same scenes (world seed and camera-noise seed: a paired
//! design), each finished (scene, method) is one synced line of `DIR/results.jsonl`, and
//! `DIR/manifest.json` pins the configuration, models and code; `jumble experiment report`
//! merges directories (shards) and computes the paper's statistics.
//!
//! - [`plan`]: methods, scenes, shards, the manifest.
//! - [`results`]: the results file (append, recover from a crash mid-write).
//! - [`jobs`]: the systems that play the units, side by side.
//! - [`report`]: statistics, plots and `report.md`.

#[cfg(test)]
mod fuzz;
mod jobs;
mod plan;
mod plots;
mod report;
mod results;

use crate::commands::run::{PerceptionArg, PolicyArg, WorldArg, refuse_training_scenes};
use crate::config::{JumbleConfig, TaskArg};
use crate::error::{BadInput, CliError, CliResult};
use jumble_types::messages::PolicyKind;
use plan::{MANIFEST_FORMAT, MANIFEST_VERSION, Manifest, Pinned, Shard, Unit};
use results::ResultLine;
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::Ordering;

#[derive(clap::Args, Debug)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct Args {
    #[command(subcommand)]
    pub command: Option<Sub>,
    #[command(flatten)]
    pub play: PlayArgs,
}

#[derive(clap::Subcommand, Debug)]
pub enum Sub {
    /// Merge experiment directories (shards) and compute the statistics, plots and report.md.
    Report(report::Args),
}

#[derive(clap::Args, Debug)]
pub struct PlayArgs {
    #[arg(long, value_enum, required = true)]
    pub task: Option<TaskArg>,
    /// Comma-separated methods, e.g. best-segmentation,maximum-utility,pomdp,pomdp-hallucination.
    #[arg(long, value_enum, value_delimiter = ',', required = true)]
    pub methods: Vec<PolicyArg>,
    /// Scenes 0..N; every method plays each of them.
    #[arg(long, required = true)]
    pub scenes: Option<u32>,
    /// Scene k is simulator seed SEED * 1000003 + k (as episode k of `jumble run --seed SEED`).
    /// Seed 2 is the tuning range, 3 and up the evaluation range.
    #[arg(long, required = true)]
    pub seed: Option<u64>,
    /// The experiment directory (created, or resumed when it holds this experiment).
    #[arg(long, required = true)]
    pub out: Option<PathBuf>,
    #[arg(long, value_enum, default_value = "learned")]
    pub perception: PerceptionArg,
    /// What decides a grasp's outcome (`[sim] world`; the configuration's when absent).
    #[arg(long, value_enum)]
    pub world: Option<WorldArg>,
    /// Configuration file (TOML); the built-in defaults when absent.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Systems to run side by side (each five processes).
    #[arg(long, default_value_t = 1)]
    pub jobs: usize,
    /// Play shard K of N (0-based): scenes k with k mod N = K. Merge with `report`.
    #[arg(long, value_parser = Shard::parse)]
    pub shard: Option<Shard>,
}

pub fn run(args: Args) -> CliResult {
    match args.command {
        Some(Sub::Report(report)) => report::run(report),
        None => play(args.play),
    }
}

/// The experiment as the flags say, checked.
struct Experiment {
    methods: Vec<PolicyKind>,
    scenes: u32,
    seed: u64,
    shard: Shard,
    out: PathBuf,
    jobs: usize,
    /// The effective configuration before the method is set.
    base: JumbleConfig,
}

impl Experiment {
    fn from_args(args: &PlayArgs) -> Result<Experiment, CliError> {
        let (Some(task), Some(scenes), Some(seed), Some(out)) =
            (args.task, args.scenes, args.seed, args.out.clone())
        else {
            return Err(CliError::bad_input(anyhow::anyhow!(
                "--task, --methods, --scenes, --seed and --out are required"
            )));
        };
        let mut methods: Vec<PolicyKind> = Vec::new();
        for m in args.methods.iter().map(|&m| PolicyKind::from(m)) {
            crate::ensure_input!(!methods.contains(&m), "--methods names {} twice", m.name());
            methods.push(m);
        }
        crate::ensure_input!(scenes > 0, "--scenes must be at least 1");
        crate::ensure_input!(
            (1..=8).contains(&args.jobs),
            "--jobs must be 1 to 8 (each job runs five processes)"
        );
        let mut base = JumbleConfig::load(args.config.as_deref())?;
        base.experiment.task = task.into();
        base.experiment.seed = seed;
        base.experiment.episodes = scenes;
        base.experiment.frames = false;
        base.sampler.perception = args.perception.into();
        if let Some(world) = args.world {
            base.sim.world = world.into();
        }
        // The method's settings are set per system; pin them here so that the hash of the
        // configuration does not depend on what the file said of them.
        base.planner.policy = PolicyKind::BestSegmentation;
        base.sampler.belief.hallucinate = false;
        base.deployment = jumble_types::services::Deployment::default();
        for &m in &methods {
            jobs::method_config(&base, m, "check")?;
        }
        let experiment = Experiment {
            methods,
            scenes,
            seed,
            shard: args.shard.unwrap_or(Shard::WHOLE),
            out,
            jobs: args.jobs,
            base,
        };
        let seeds: Vec<u64> = experiment.units().iter().map(|u| u.scene_seed).collect();
        refuse_training_scenes(&experiment.base, &seeds)?;
        Ok(experiment)
    }

    fn units(&self) -> Vec<Unit> {
        plan::units(&self.methods, self.scenes, self.seed, self.shard)
    }

    fn manifest(&self, config_text: &str) -> Result<Manifest, CliError> {
        let mut models = BTreeMap::new();
        if self.base.sampler.perception == jumble_sampler::Perception::Learned {
            let choice = &self.base.sampler.pair_model;
            let bytes = choice.file_bytes().bad_input()?;
            let path = choice.source();
            let sha256 = plan::sha256_hex(&bytes);
            models.insert("pair_model".to_string(), Pinned { path, sha256 });
        }
        Ok(Manifest {
            format: MANIFEST_FORMAT.into(),
            version: MANIFEST_VERSION,
            command: std::env::args().collect(),
            task: self.base.experiment.task.name().into(),
            perception: self.base.sampler.perception.name().into(),
            world: self.base.sim.world.name().into(),
            methods: self.methods.iter().map(|m| m.name().to_string()).collect(),
            scenes: self.scenes,
            seed: self.seed,
            shard: self.shard,
            config: Pinned {
                path: "config.toml".into(),
                sha256: plan::sha256_hex(config_text.as_bytes()),
            },
            models,
            git_revision: env!("JUMBLE_GIT_REVISION").into(),
        })
    }
}

/// The experiment directory's lock, held while an experiment plays into it: two experiments
/// writing one results file would play every scene twice.
struct DirLock {
    _file: std::fs::File,
}

impl DirLock {
    fn take(dir: &std::path::Path) -> Result<DirLock, CliError> {
        use std::io::{Read, Seek, Write};
        use std::os::fd::AsRawFd;
        let path = dir.join("lock");
        let mut file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .map_err(|e| anyhow::anyhow!("open {}: {e}", path.display()))?;
        // SAFETY: flock(2) on a descriptor this function owns; the lock goes with the file.
        if unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) } != 0 {
            let mut holder = String::new();
            let _ = file.read_to_string(&mut holder);
            return Err(CliError::bad_input(anyhow::anyhow!(
                "{} is in use by another jumble experiment (pid {}); wait for it, or stop it",
                dir.display(),
                holder.trim()
            )));
        }
        file.set_len(0)
            .and_then(|()| file.rewind())
            .and_then(|()| write!(file, "{}", std::process::id()))
            .map_err(|e| anyhow::anyhow!("write {}: {e}", path.display()))?;
        Ok(DirLock { _file: file })
    }
}

/// Creates the experiment directory, or checks that it holds this experiment; writes the
/// manifest (the union of the methods and scenes played so far, the newest command). Returns
/// the directory's lock.
fn prepare_dir(experiment: &Experiment) -> Result<DirLock, CliError> {
    let dir = &experiment.out;
    std::fs::create_dir_all(dir).map_err(|e| anyhow::anyhow!("create {}: {e}", dir.display()))?;
    let lock = DirLock::take(dir)?;
    let config_text = experiment.base.to_toml()?;
    let mut manifest = experiment.manifest(&config_text)?;
    let manifest_path = dir.join("manifest.json");
    if manifest_path.exists() {
        let old = Manifest::read(&manifest_path).bad_input()?;
        if let Some(why) = old.incompatibility(&manifest) {
            return Err(CliError::bad_input(anyhow::anyhow!(
                "{} holds another experiment ({why}); choose another --out, or rerun the \
                 command that made it",
                dir.display()
            )));
        }
        crate::ensure_input!(
            old.shard == manifest.shard,
            "{} holds shard {} of this experiment, not shard {}",
            dir.display(),
            old.shard,
            manifest.shard
        );
        for m in old.methods.iter().rev() {
            if !manifest.methods.contains(m) {
                manifest.methods.insert(0, m.clone());
            }
        }
        manifest.scenes = manifest.scenes.max(old.scenes);
    } else {
        crate::ensure_input!(
            !dir.join("results.jsonl").exists(),
            "{} has results.jsonl but no manifest.json: not an experiment directory jumble \
             can resume",
            dir.display()
        );
        std::fs::create_dir_all(dir.join("runs"))
            .map_err(|e| anyhow::anyhow!("create {}: {e}", dir.display()))?;
        jumble_types::fs::write_atomically(&dir.join("config.toml"), config_text.as_bytes())
            .map_err(|e| anyhow::anyhow!("write config.toml: {e}"))?;
    }
    manifest.write(&manifest_path)?;
    Ok(lock)
}

/// The shared memory of this directory's earlier systems none of whose processes runs: what an
/// experiment killed with `kill -9` leaves (its launcher could not remove it, and the next run
/// names its systems after its own pid). Each earlier system's deployment is the one in its
/// `runs/<system>/config.toml`; with the directory's lock held no other experiment plays into
/// it, and a deployment with a live node is left alone. How many files were removed.
fn remove_earlier_systems_leftovers(dir: &std::path::Path) -> usize {
    let Ok(runs) = std::fs::read_dir(dir.join("runs")) else {
        return 0;
    };
    let mut removed = 0;
    for run in runs.flatten() {
        let Ok(text) = std::fs::read_to_string(run.path().join("config.toml")) else {
            continue;
        };
        let Some(name) = toml::from_str::<toml::Table>(&text).ok().and_then(|t| {
            let name = t.get("deployment")?.get("name")?.as_str()?.to_string();
            Some(name)
        }) else {
            continue;
        };
        let Ok(d) = jumble_types::services::Deployment::new(name) else {
            continue;
        };
        if matches!(jumble_ipc::node_census(&d), Ok((0, _))) {
            removed += jumble_ipc::remove_stopped_deployment(&d).1;
        }
    }
    removed
}

fn play(args: PlayArgs) -> CliResult {
    let _t = crate::telemetry::init_at("experiment", None, "warn")?;
    let experiment = Experiment::from_args(&args)?;
    let _lock = prepare_dir(&experiment)?;
    let leftovers = remove_earlier_systems_leftovers(&experiment.out);
    if leftovers > 0 {
        tracing::info!(leftovers, "removed an earlier run's shared memory");
    }
    let results_path = experiment.out.join("results.jsonl");
    let existing = results::read(&results_path, results::Tail::Repair)?;
    if let Some(message) = &existing.recovered {
        eprintln!("jumble: {message}");
    }
    let finished: std::collections::BTreeSet<(u32, String)> = existing
        .lines
        .iter()
        .map(|l| (l.scene, l.method.clone()))
        .collect();
    let units = experiment.units();
    let total = units.len();
    let todo: Vec<Unit> = units
        .into_iter()
        .filter(|u| !finished.contains(&(u.scene, u.method.name().to_string())))
        .collect();
    let skipped = total - todo.len();
    let mut board = Board::new(&experiment.methods, &existing.lines, todo.len());
    if skipped > 0 {
        eprintln!(
            "jumble: {skipped} episodes already in {}",
            results_path.display()
        );
    }
    let stop = crate::commands::run::launcher::stop_on_ctrl_c()?;
    let setup = jobs::Setup {
        dir: &experiment.out,
        base: &experiment.base,
        stop: stop.clone(),
    };
    let mut file = results::ResultsFile::append_to(&results_path)?;
    let outcome = jobs::play(&setup, todo, experiment.jobs, |line| {
        file.append(&line)?;
        board.add(&line);
        Ok(())
    });
    board.finish();
    outcome?;
    if stop.load(Ordering::SeqCst) {
        return Err(CliError::interrupted(format!(
            "{} episodes are in {}; run the same command again to play the rest",
            board.written + existing.lines.len(),
            results_path.display()
        )));
    }
    println!("{}", board.summary());
    println!(
        "results: {}\nreport:  jumble experiment report {}",
        results_path.display(),
        experiment.out.display()
    );
    Ok(())
}

/// The progress bar, with the running mean reward of each method.
struct Board {
    methods: Vec<String>,
    rewards: BTreeMap<String, Vec<f64>>,
    written: usize,
    bar: indicatif::ProgressBar,
}

impl Board {
    fn new(methods: &[PolicyKind], existing: &[ResultLine], todo: usize) -> Board {
        let bar = indicatif::ProgressBar::new(todo as u64);
        bar.set_style(
            indicatif::ProgressStyle::with_template(
                "{bar:30} {pos}/{len} episodes  {elapsed_precise} elapsed, eta {eta}\n{msg}",
            )
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        let mut board = Board {
            methods: methods.iter().map(|m| m.name().to_string()).collect(),
            rewards: BTreeMap::new(),
            written: 0,
            bar,
        };
        for line in existing {
            board.record(line);
        }
        board.bar.set_message(board.means());
        board
    }

    fn record(&mut self, line: &ResultLine) {
        self.rewards
            .entry(line.method.clone())
            .or_default()
            .push(line.reward);
    }

    fn add(&mut self, line: &ResultLine) {
        self.record(line);
        self.written += 1;
        self.bar.inc(1);
        self.bar.set_message(self.means());
    }

    fn means(&self) -> String {
        self.methods
            .iter()
            .map(|m| match self.rewards.get(m) {
                Some(r) if !r.is_empty() => {
                    let mean = r.iter().sum::<f64>() / r.len() as f64;
                    format!("{m} {mean:.2} (n={})", r.len())
                }
                _ => format!("{m} -"),
            })
            .collect::<Vec<_>>()
            .join("  ")
    }

    fn finish(&self) {
        self.bar.finish_and_clear();
    }

    fn summary(&self) -> String {
        format!("mean reward: {}", self.means())
    }
}
