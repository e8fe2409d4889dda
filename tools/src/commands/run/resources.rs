//! What the processes of a run hold, sampled while it runs: resident memory and open file
//! descriptors of each process (and of the launcher), and the deployment's shared-memory files.
//! A long run (`jumble run --episodes 1000`) is the soak test: the samples must stay flat.
//!
//! One JSON line per sample in `resources.jsonl`; [`summarize`] gives, for `summary.json`,
//! each series' first, last and largest value.

use serde::{Deserialize, Serialize};
use serde_json::{Value, json};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// One process's share of a sample.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ProcessSample {
    pub pid: u32,
    /// Resident set size (kB, `VmRSS`).
    pub rss_kb: u64,
    /// Open file descriptors.
    pub fds: u64,
}

/// One line of `resources.jsonl`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Sample {
    /// Seconds since the run started.
    pub t_s: f64,
    /// The processes running at the time (a process being restarted is missing), and
    /// `launcher`.
    pub processes: BTreeMap<String, ProcessSample>,
    /// The deployment's files in `/dev/shm`, and their total size.
    pub shm_files: u64,
    pub shm_bytes: u64,
}

/// `VmRSS` and the descriptor count of process `pid`; `None` once it is gone.
pub fn process_sample(pid: u32) -> Option<ProcessSample> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let rss_kb = status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())?;
    let fds = std::fs::read_dir(format!("/proc/{pid}/fd")).ok()?.count() as u64;
    Some(ProcessSample { pid, rss_kb, fds })
}

/// Count and total size of the files in `dir` whose names start with `prefix`.
pub fn files_with_prefix(dir: &Path, prefix: &str) -> (u64, u64) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return (0, 0);
    };
    entries
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with(prefix))
        .fold((0, 0), |(n, bytes), e| {
            (n + 1, bytes + e.metadata().map_or(0, |m| m.len()))
        })
}

/// Appends a sample to `resources.jsonl` every `every`.
pub struct ResourceLog {
    path: PathBuf,
    file: File,
    shm_prefix: String,
    started: Instant,
    every: Duration,
    next: Instant,
}

impl ResourceLog {
    /// `every` zero: no sampling (the file is still created, empty).
    pub fn create(run_dir: &Path, shm_prefix: String, every: Duration) -> anyhow::Result<Self> {
        let path = run_dir.join("resources.jsonl");
        let file =
            File::create(&path).map_err(|e| anyhow::anyhow!("create {}: {e}", path.display()))?;
        let now = Instant::now();
        Ok(ResourceLog {
            path,
            file,
            shm_prefix,
            started: now,
            every,
            next: now,
        })
    }

    /// Sample `pids` (name, pid) and the launcher when a sample is due. A failed write is
    /// logged once per call, never the end of the run.
    pub fn poll(&mut self, pids: impl IntoIterator<Item = (&'static str, u32)>) {
        let now = Instant::now();
        if self.every.is_zero() || now < self.next {
            return;
        }
        self.next = now + self.every;
        let mut processes: BTreeMap<String, ProcessSample> = pids
            .into_iter()
            .filter_map(|(name, pid)| Some((name.to_string(), process_sample(pid)?)))
            .collect();
        if let Some(me) = process_sample(std::process::id()) {
            processes.insert("launcher".into(), me);
        }
        let (shm_files, shm_bytes) =
            files_with_prefix(Path::new(jumble_ipc::access::SHM_DIR), &self.shm_prefix);
        let sample = Sample {
            t_s: (now - self.started).as_secs_f64(),
            processes,
            shm_files,
            shm_bytes,
        };
        let written = serde_json::to_string(&sample)
            .map_err(std::io::Error::other)
            .and_then(|line| writeln!(self.file, "{line}"));
        if let Err(e) = written {
            tracing::warn!(path = %self.path.display(), error = %e, "could not write a resource sample");
        }
    }
}

/// `resources.jsonl` of `run_dir` as `{"samples", "seconds", "<series>": {"first", "last",
/// "max"}}` (series `<process>.rss_kb`, `<process>.fds`, `shm_files`, `shm_bytes`); `None`
/// without samples. Unreadable lines (a crash mid-write) are skipped.
pub fn summarize(run_dir: &Path) -> Option<Value> {
    let text = std::fs::read_to_string(run_dir.join("resources.jsonl")).ok()?;
    let samples: Vec<Sample> = text
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect();
    let last = samples.last()?;
    let mut series: BTreeMap<String, Vec<u64>> = BTreeMap::new();
    for s in &samples {
        for (name, p) in &s.processes {
            series
                .entry(format!("{name}.rss_kb"))
                .or_default()
                .push(p.rss_kb);
            series.entry(format!("{name}.fds")).or_default().push(p.fds);
        }
        series
            .entry("shm_files".into())
            .or_default()
            .push(s.shm_files);
        series
            .entry("shm_bytes".into())
            .or_default()
            .push(s.shm_bytes);
    }
    let mut out = serde_json::Map::new();
    out.insert("samples".into(), json!(samples.len()));
    out.insert("seconds".into(), json!(last.t_s));
    for (name, v) in series {
        let max = v.iter().copied().max().unwrap_or(0);
        out.insert(
            name,
            json!({"first": v.first(), "last": v.last(), "max": max}),
        );
    }
    Some(Value::Object(out))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn this_process_is_sampled_and_a_gone_one_is_not() {
        let me = process_sample(std::process::id()).expect("this process");
        assert!(me.rss_kb > 0 && me.fds >= 3, "{me:?}");
        // Pid 0 is never a process in /proc.
        assert_eq!(process_sample(0), None);
    }

    #[test]
    fn samples_are_appended_when_due_and_summarised_per_series() {
        let dir = tempfile::tempdir().expect("tempdir");
        let mut log =
            ResourceLog::create(dir.path(), "jmb_nothing_".into(), Duration::from_millis(1))
                .expect("create");
        for _ in 0..3 {
            log.poll([("sampler", std::process::id())]);
            std::thread::sleep(Duration::from_millis(2));
        }
        drop(log);
        let summary = summarize(dir.path()).expect("samples");
        assert_eq!(summary["samples"], 3);
        assert!(summary["sampler.rss_kb"]["max"].as_u64() > Some(0));
        assert!(summary["launcher.fds"]["first"].as_u64() >= Some(3));
        assert_eq!(summary["shm_files"]["last"], 0);
        // Off: nothing written.
        let off = tempfile::tempdir().expect("tempdir");
        let mut log =
            ResourceLog::create(off.path(), String::new(), Duration::ZERO).expect("create");
        log.poll([("sampler", std::process::id())]);
        assert!(summarize(off.path()).is_none());
    }
}
