//! The launcher: starts the five processes (each `jumble <service> ...`), restarts one that
//! dies, shuts them all down cleanly (SIGTERM, then SIGKILL after a grace period), and removes
//! what they left in shared memory.

use super::rundir::RunDir;
use anyhow::Context;
use jumble_ipc as ipc;
use jumble_types::services::{Deployment, PROCESSES};
use std::collections::BTreeMap;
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
        record: Option<&Path>,
        stop: Arc<AtomicBool>,
    ) -> anyhow::Result<Self> {
        let supervisor = Supervisor::start(
            run_dir.path(),
            &run_dir.config_path(),
            deployment,
            record,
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
        let cleaned = ipc::cleanup_dead_nodes(&self.deployment).unwrap_or(0);
        let leftovers = remove_shm_debris(&self.deployment);
        if cleaned > 0 || leftovers > 0 {
            tracing::info!(cleaned, leftovers, "cleaned up shared memory");
        }
        restarts
    }
}

/// Shared-memory files of this deployment that survived its processes (there should be none).
fn remove_shm_debris(d: &Deployment) -> usize {
    let prefix = d.iceoryx_prefix();
    let mut removed = 0;
    for dir in ["/dev/shm", "/tmp/iceoryx2"] {
        let Ok(rd) = std::fs::read_dir(dir) else {
            continue;
        };
        for entry in rd.flatten() {
            if entry.file_name().to_string_lossy().starts_with(&prefix) {
                let p = entry.path();
                let ok = if p.is_dir() {
                    std::fs::remove_dir_all(&p).is_ok()
                } else {
                    std::fs::remove_file(&p).is_ok()
                };
                removed += usize::from(ok);
            }
        }
    }
    removed
}

struct Managed {
    name: &'static str,
    args: Vec<String>,
    child: Option<Child>,
    restarts: u32,
    last_start: Instant,
}

pub struct Supervisor {
    /// Set on Ctrl-C: from then on nothing is restarted.
    stop: Arc<AtomicBool>,
    exe: PathBuf,
    logs: PathBuf,
    procs: Vec<Managed>,
}

impl Supervisor {
    pub fn start(
        run_dir: &Path,
        config: &Path,
        d: &Deployment,
        record: Option<&Path>,
        stop: Arc<AtomicBool>,
    ) -> anyhow::Result<Self> {
        let exe = std::env::current_exe()?;
        let mut procs = Vec::new();
        for name in PROCESSES {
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
                last_start: Instant::now(),
            });
        }
        let mut sup = Supervisor {
            stop,
            exe,
            logs: run_dir.join("logs"),
            procs,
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
        p.last_start = Instant::now();
        Ok(())
    }

    /// Restart every process that has exited (with a short back-off against crash loops).
    pub fn poll(&mut self) {
        if self.stop.load(Ordering::SeqCst) {
            return;
        }
        for k in 0..self.procs.len() {
            let exited = match self.procs[k].child.as_mut().map(|c| c.try_wait()) {
                Some(Ok(Some(status))) => Some(status),
                _ => None,
            };
            if let Some(status) = exited {
                let p = &mut self.procs[k];
                if p.last_start.elapsed() < Duration::from_millis(500) {
                    continue;
                }
                p.restarts += 1;
                tracing::warn!(process = p.name, %status, restarts = p.restarts, "process died; restarting it");
                if let Err(e) = self.spawn(k) {
                    tracing::error!(process = self.procs[k].name, error = %e, "restart failed");
                }
            }
        }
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

impl Drop for Supervisor {
    fn drop(&mut self) {
        self.shutdown();
    }
}
