//! The jobs of an experiment. Each job runs one system at a time (five processes with a
//! deployment of their own) for one method, plays the units it takes from the shared queue,
//! and restarts its system when the next unit is another method's. Finished episodes go to
//! the caller, which writes them; Ctrl-C ends every job after its current episode's step.

use super::plan::Unit;
use super::results::{EpisodeFacts, ResultLine, stop_reason};
use crate::commands::run::episode::{Driver, EpisodeResult};
use crate::commands::run::launcher::Launch;
use crate::commands::run::rundir::RunDir;
use crate::commands::run::settle;
use crate::config::JumbleConfig;
use anyhow::Context;
use jumble_types::messages::PolicyKind;
use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, mpsc};
use std::time::Instant;

/// What every job shares.
pub struct Setup<'a> {
    /// The experiment directory; each system's run directory goes under `runs/`.
    pub dir: &'a Path,
    /// The effective configuration, before the method is set.
    pub base: &'a JumbleConfig,
    pub stop: Arc<AtomicBool>,
}

/// The configuration of `method`'s systems: the base with the policy, and hidden-object
/// hallucination exactly for the method that the paper gives it to.
pub fn method_config(
    base: &JumbleConfig,
    method: PolicyKind,
    suffix: &str,
) -> Result<JumbleConfig, crate::CliError> {
    let mut config = base.clone();
    config.planner.policy = method;
    config.sampler.belief.hallucinate = method == PolicyKind::PomdpHallucination;
    settle(&mut config, suffix)?;
    Ok(config)
}

/// Plays `todo` on `jobs` systems side by side, handing each finished episode to `done` (on
/// this thread, in the order they finish). Returns when the queue is empty, Ctrl-C was
/// pressed, or a job failed (the other jobs finish their episode first).
pub fn play(
    setup: &Setup,
    todo: Vec<Unit>,
    jobs: usize,
    mut done: impl FnMut(ResultLine) -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    let queue = Mutex::new(VecDeque::from(todo));
    let failed = AtomicBool::new(false);
    let (tx, rx) = mpsc::channel::<ResultLine>();
    std::thread::scope(|scope| {
        let workers: Vec<_> = (0..jobs)
            .map(|job| {
                let tx = tx.clone();
                let (queue, failed) = (&queue, &failed);
                scope.spawn(move || {
                    let result = Job::new(setup, job).run(queue, failed, &tx);
                    if result.is_err() {
                        failed.store(true, Ordering::SeqCst);
                    }
                    result
                })
            })
            .collect();
        drop(tx);
        let mut written = Ok(());
        for line in rx {
            if written.is_ok() {
                written = done(line);
                if written.is_err() {
                    failed.store(true, Ordering::SeqCst);
                }
            }
        }
        let mut first_error = written.err();
        for (job, worker) in workers.into_iter().enumerate() {
            let result = worker
                .join()
                .unwrap_or_else(|_| Err(anyhow::anyhow!("job {job} panicked")));
            if let Err(e) = result
                && first_error.is_none()
            {
                first_error = Some(e.context(format!("job {job}")));
            }
        }
        first_error.map_or(Ok(()), Err)
    })
}

/// One job: the system it runs now (if any) and how many it has started.
struct Job<'a> {
    setup: &'a Setup<'a>,
    job: usize,
    started: u32,
    system: Option<System>,
}

/// A launched system for one method, and the episodes it has played.
struct System {
    method: PolicyKind,
    config: JumbleConfig,
    run_dir: RunDir,
    launch: Launch,
    episodes: Vec<EpisodeResult>,
}

impl<'a> Job<'a> {
    fn new(setup: &'a Setup<'a>, job: usize) -> Self {
        Job {
            setup,
            job,
            started: 0,
            system: None,
        }
    }

    fn run(
        &mut self,
        queue: &Mutex<VecDeque<Unit>>,
        failed: &AtomicBool,
        tx: &mpsc::Sender<ResultLine>,
    ) -> anyhow::Result<()> {
        let outcome = self.take_units(queue, failed, tx);
        if let Some(system) = self.system.take() {
            system.finish();
        }
        outcome
    }

    fn take_units(
        &mut self,
        queue: &Mutex<VecDeque<Unit>>,
        failed: &AtomicBool,
        tx: &mpsc::Sender<ResultLine>,
    ) -> anyhow::Result<()> {
        loop {
            if self.setup.stop.load(Ordering::SeqCst) || failed.load(Ordering::SeqCst) {
                return Ok(());
            }
            let next = queue.lock().ok().and_then(|mut q| q.pop_front());
            let Some(unit) = next else { return Ok(()) };
            let system = self.system_for(unit.method)?;
            match system.play(&unit)? {
                Some(line) => tx.send(line).context("the experiment stopped listening")?,
                // Ctrl-C: the unit stays unplayed, for the next run to take.
                None => return Ok(()),
            }
        }
    }

    /// The running system if it is `method`'s; otherwise a new one (the old one stopped).
    fn system_for(&mut self, method: PolicyKind) -> anyhow::Result<&mut System> {
        if self.system.as_ref().is_some_and(|s| s.method != method)
            && let Some(old) = self.system.take()
        {
            old.finish();
        }
        if self.system.is_none() {
            self.started += 1;
            let pid = std::process::id();
            let suffix = format!("x{pid}j{}n{}", self.job, self.started);
            let config = method_config(self.setup.base, method, &suffix).map_err(|e| e.error)?;
            let path: PathBuf = self.setup.dir.join("runs").join(format!(
                "{}-j{}-{pid}-{}",
                method.name(),
                self.job,
                self.started
            ));
            let run_dir = RunDir::create(&path, &config).map_err(|e| e.error)?;
            let launch = Launch::start(
                &run_dir,
                &config.deployment,
                &config.supervisor,
                None,
                self.setup.stop.clone(),
            )?;
            tracing::info!(method = method.name(), job = self.job, dir = %path.display(), "started a system");
            self.system = Some(System {
                method,
                config,
                run_dir,
                launch,
                episodes: Vec::new(),
            });
        }
        self.system.as_mut().context("no system")
    }
}

impl System {
    /// Plays `unit` as the system's next episode; `None` when Ctrl-C cut it short.
    fn play(&mut self, unit: &Unit) -> anyhow::Result<Option<ResultLine>> {
        let e = self.episodes.len() as u32;
        let restarts = self.launch.supervisor.total_restarts();
        let started = Instant::now();
        let progress = indicatif::ProgressBar::hidden();
        let mut driver = Driver::open(&self.config, &self.run_dir, &mut self.launch, progress)?;
        let Some(episode) = driver.play(e, unit.scene_seed)? else {
            return Ok(None);
        };
        drop(driver);
        if episode.end == "interrupted" {
            return Ok(None);
        }
        let facts = EpisodeFacts {
            stop_reason: stop_reason(self.run_dir.path(), e, &episode.end),
            restarts: self.launch.supervisor.total_restarts() - restarts,
            wall_s: started.elapsed().as_secs_f64(),
        };
        let line = ResultLine::new(unit, &episode, facts);
        self.episodes.push(episode);
        Ok(Some(line))
    }

    /// Stops the processes and writes the system's own summary and trace.
    fn finish(mut self) {
        let restarts = self.launch.finish();
        self.run_dir.merge_traces();
        if let Err(e) = self.run_dir.write_summary(&self.episodes, &restarts) {
            tracing::warn!(error = %e, "could not write a system's summary");
        }
    }
}
