//! The launcher: starts the five processes (each `jumble <service> ...`), restarts one that
//! dies (after a delay that doubles with each restart in a window, and not more than
//! `[supervisor] max_restarts` times in it: then the run stops, naming the process and the last
//! error in its log), shuts them all down cleanly (SIGTERM, then SIGKILL after a grace
//! period), and removes what they left in shared memory.

use super::resources::ResourceLog;
use super::rundir::RunDir;
use crate::config::SupervisorConfig;
use anyhow::Context;
use jumble_ipc as ipc;
use jumble_types::services::{Deployment, PROCESSES};
use std::collections::{BTreeMap, VecDeque};
use std::fs::OpenOptions;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// One running system (of `jumble run`, or of an experiment's job): its processes and the
/// Ctrl-C flag.
pub struct Launch {
    pub deployment: Deployment,
    pub supervisor: Supervisor,
    /// Set on Ctrl-C.
    stop: Arc<AtomicBool>,
}

/// Installs the Ctrl-C handler (once per process): the flag it sets stops every launch.
pub fn stop_on_ctrl_c() -> anyhow::Result<Arc<AtomicBool>> {
    let stop = Arc::new(AtomicBool::new(false));
    let flag = stop.clone();
    ctrlc::set_handler(move || flag.store(true, Ordering::SeqCst))
        .context("install the Ctrl-C handler")?;
    Ok(stop)
}

impl Launch {
    /// Starts the processes on the run directory's config; `stop` (see [`stop_on_ctrl_c`])
    /// ends them.
    pub fn start(
        run_dir: &RunDir,
        deployment: &Deployment,
        policy: &SupervisorConfig,
        record: Option<&Path>,
        stop: Arc<AtomicBool>,
    ) -> anyhow::Result<Self> {
        let supervisor = Supervisor::start(
            Spawn {
                run_dir: run_dir.path(),
                config: &run_dir.config_path(),
                deployment,
                record,
                processes: &PROCESSES,
            },
            policy.clone(),
            stop.clone(),
        )?;
        Ok(Launch {
            deployment: deployment.clone(),
            supervisor,
            stop,
        })
    }

    /// Whether Ctrl-C was pressed.
    pub fn interrupted(&self) -> bool {
        self.stop.load(Ordering::SeqCst)
    }

    /// Stops the processes, removes their shared memory, and gives each one's restart count.
    pub fn finish(&mut self) -> BTreeMap<String, u32> {
        let restarts = self.supervisor.restarts();
        self.supervisor.shutdown();
        let (cleaned, leftovers) = ipc::remove_stopped_deployment(&self.deployment);
        if cleaned > 0 || leftovers > 0 {
            tracing::info!(cleaned, leftovers, "cleaned up shared memory");
        }
        restarts
    }
}

struct Managed {
    name: &'static str,
    args: Vec<String>,
    child: Option<Child>,
    restarts: u32,
    /// When each restart within the window happened.
    recent: VecDeque<Instant>,
    /// Died and waits for its restart until then.
    restart_at: Option<Instant>,
}

/// What the processes are started with.
pub struct Spawn<'a> {
    pub run_dir: &'a Path,
    pub config: &'a Path,
    pub deployment: &'a Deployment,
    pub record: Option<&'a Path>,
    /// Which of the processes to start (`jumble run`: all five).
    pub processes: &'a [&'static str],
}

pub struct Supervisor {
    /// Set on Ctrl-C: from then on nothing is restarted.
    stop: Arc<AtomicBool>,
    policy: SupervisorConfig,
    exe: PathBuf,
    logs: PathBuf,
    procs: Vec<Managed>,
    resources: ResourceLog,
}

impl Supervisor {
    pub fn start(
        spawn: Spawn<'_>,
        policy: SupervisorConfig,
        stop: Arc<AtomicBool>,
    ) -> anyhow::Result<Self> {
        let Spawn {
            run_dir,
            config,
            deployment: d,
            record,
            processes,
        } = spawn;
        let exe = std::env::current_exe()?;
        let mut procs = Vec::new();
        for &name in processes {
            let mut args = vec![
                name.to_string(),
                "--config".into(),
                config.display().to_string(),
                "--deployment".into(),
                d.name.clone(),
                "--trace-dir".into(),
                run_dir.join("trace").display().to_string(),
            ];
            if matches!(name, "control" | "hardware") {
                args.push("--run-dir".into());
                args.push(run_dir.display().to_string());
            }
            if let (Some(dir), "sensor") = (record, name) {
                args.push("--record".into());
                args.push(dir.display().to_string());
            }
            procs.push(Managed {
                name,
                args,
                child: None,
                restarts: 0,
                recent: VecDeque::new(),
                restart_at: None,
            });
        }
        let resources = ResourceLog::create(
            run_dir,
            d.iceoryx_prefix(),
            Duration::from_secs_f64(policy.resource_sample_s),
        )?;
        let mut sup = Supervisor {
            stop,
            policy,
            exe,
            logs: run_dir.join("logs"),
            procs,
            resources,
        };
        for k in 0..sup.procs.len() {
            sup.spawn(k)?;
        }
        Ok(sup)
    }

    fn spawn(&mut self, k: usize) -> anyhow::Result<()> {
        let p = &mut self.procs[k];
        let log = OpenOptions::new()
            .create(true)
            .append(true)
            .open(self.logs.join(format!("{}.log", p.name)))?;
        let mut command = Command::new(&self.exe);
        command
            .args(&p.args)
            .stdin(Stdio::null())
            .stdout(log.try_clone()?)
            .stderr(log);
        // SAFETY: the closure runs in the forked child before exec and only calls prctl(2) and
        // getppid(2), which are async-signal-safe, and allocates nothing. If the launcher dies (kill -9, a crash) the kernel sends
        // the process SIGTERM, so no orphaned system runs on without its launcher; a clean
        // stop goes through `shutdown`. (The signal follows the spawning thread, which owns
        // the supervisor for its whole life.)
        let launcher = std::process::id();
        unsafe {
            command.pre_exec(move || {
                if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) != 0 {
                    return Err(std::io::Error::last_os_error());
                }
                // The launcher died before the request took effect: do not start orphaned.
                if libc::getppid() as u32 != launcher {
                    return Err(std::io::Error::from_raw_os_error(libc::ESRCH));
                }
                Ok(())
            });
        }
        let child = command.spawn()?;
        tracing::debug!(process = p.name, pid = child.id(), "started");
        p.child = Some(child);
        Ok(())
    }

    /// Restart the processes that died, each after its delay; an error, naming the process and
    /// the last error in its log, when one died more than `max_restarts` times in the window
    /// (the caller stops the run).
    pub fn poll(&mut self) -> anyhow::Result<()> {
        if self.stop.load(Ordering::SeqCst) {
            return Ok(());
        }
        let pids = self
            .procs
            .iter()
            .filter_map(|p| Some((p.name, p.child.as_ref()?.id())));
        self.resources.poll(pids);
        let now = Instant::now();
        for k in 0..self.procs.len() {
            if let Some(at) = self.procs[k].restart_at {
                if now >= at {
                    self.procs[k].restart_at = None;
                    if let Err(e) = self.spawn(k) {
                        let name = self.procs[k].name;
                        tracing::error!(process = name, error = %e, "restart failed");
                        self.schedule_restart(k, &format!("its restart failed: {e}"), now)?;
                    }
                }
                continue;
            }
            let exited = match self.procs[k].child.as_mut().map(|c| c.try_wait()) {
                Some(Ok(Some(status))) => Some(status),
                _ => None,
            };
            if let Some(status) = exited {
                self.procs[k].child = None;
                self.schedule_restart(k, &format!("it exited with {status}"), now)?;
            }
        }
        Ok(())
    }

    /// Count process `k`'s death and set the time of its restart, or give up on it.
    fn schedule_restart(&mut self, k: usize, why: &str, now: Instant) -> anyhow::Result<()> {
        let window = Duration::from_secs_f64(self.policy.restart_window_s);
        let log = self.logs.join(format!("{}.log", self.procs[k].name));
        let p = &mut self.procs[k];
        while p
            .recent
            .front()
            .is_some_and(|t| now.duration_since(*t) > window)
        {
            p.recent.pop_front();
        }
        if p.recent.len() >= self.policy.max_restarts as usize {
            anyhow::bail!(
                "the {} process died {} times within {} s, and {why}; not restarting it again \
                 ([supervisor] max_restarts = {}). Its last error: {}. Its log: {}",
                p.name,
                p.recent.len() + 1,
                self.policy.restart_window_s,
                self.policy.max_restarts,
                last_error(&log).unwrap_or_else(|| "none logged".into()),
                log.display()
            );
        }
        let delay = self.policy.delay(p.recent.len());
        p.recent.push_back(now);
        p.restarts += 1;
        p.restart_at = Some(now + delay);
        tracing::warn!(
            process = p.name,
            why,
            restarts = p.restarts,
            delay_ms = delay.as_millis() as u64,
            "process died; restarting it"
        );
        Ok(())
    }

    /// The pid of each running process.
    pub fn pids(&self) -> Vec<(&'static str, u32)> {
        self.procs
            .iter()
            .filter_map(|p| p.child.as_ref().map(|c| (p.name, c.id())))
            .collect()
    }

    pub fn total_restarts(&self) -> u32 {
        self.procs.iter().map(|p| p.restarts).sum()
    }

    pub fn restarts(&self) -> BTreeMap<String, u32> {
        self.procs
            .iter()
            .map(|p| (p.name.to_string(), p.restarts))
            .collect()
    }

    pub fn shutdown(&mut self) {
        for p in &mut self.procs {
            if let Some(c) = &p.child {
                // SAFETY: kill(2) on a pid we spawned and still own (not yet reaped).
                unsafe { libc::kill(c.id() as i32, libc::SIGTERM) };
            }
        }
        let deadline = Instant::now() + Duration::from_secs(5);
        for p in &mut self.procs {
            if let Some(mut c) = p.child.take() {
                loop {
                    match c.try_wait() {
                        Ok(Some(_)) => break,
                        Ok(None) if Instant::now() < deadline => {
                            std::thread::sleep(Duration::from_millis(20))
                        }
                        _ => {
                            tracing::warn!(process = p.name, "did not stop on SIGTERM; killing it");
                            let _ = c.kill();
                            let _ = c.wait();
                            break;
                        }
                    }
                }
            }
        }
    }
}

/// The last line of a process log that reports an error (else its last line), without the
/// terminal colours, at most 400 characters; `None` for an empty or unreadable log.
fn last_error(log: &Path) -> Option<String> {
    use std::io::{Read, Seek, SeekFrom};
    let mut file = std::fs::File::open(log).ok()?;
    let len = file.metadata().ok()?.len();
    file.seek(SeekFrom::Start(len.saturating_sub(64 * 1024)))
        .ok()?;
    let mut tail = Vec::new();
    file.read_to_end(&mut tail).ok()?;
    let text = strip_ansi(&String::from_utf8_lossy(&tail));
    let lines: Vec<&str> = text
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .collect();
    let line = lines
        .iter()
        .rev()
        .find(|l| l.contains("ERROR") || l.starts_with("Error") || l.contains("error:"))
        .or(lines.last())?;
    Some(line.chars().take(400).collect())
}

/// `text` without ANSI escape sequences (ESC [ ... final byte).
fn strip_ansi(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    let mut chars = text.chars();
    while let Some(c) = chars.next() {
        if c == '\u{1b}' {
            if chars.next() == Some('[') {
                for d in chars.by_ref() {
                    if ('@'..='~').contains(&d) {
                        break;
                    }
                }
            }
        } else {
            out.push(c);
        }
    }
    out
}

impl Drop for Supervisor {
    fn drop(&mut self) {
        self.shutdown();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_last_error_of_a_log_is_found_without_its_colours() {
        let dir = tempfile::tempdir().expect("tempdir");
        let log = dir.path().join("hardware.log");
        assert_eq!(last_error(&log), None, "no log");
        std::fs::write(
            &log,
            "\u{1b}[2m2026-12-18T14:07:36Z\u{1b}[0m \u{1b}[32m INFO\u{1b}[0m started\n\
             jumble: error: run/world_state.json: corrupt world state\n\
             \u{1b}[32m INFO\u{1b}[0m shutting down\n\n",
        )
        .expect("write");
        assert_eq!(
            last_error(&log).as_deref(),
            Some("jumble: error: run/world_state.json: corrupt world state")
        );
        std::fs::write(&log, "\u{1b}[32m INFO\u{1b}[0m only this\n").expect("write");
        assert_eq!(last_error(&log).as_deref(), Some("INFO only this"));
    }
}
