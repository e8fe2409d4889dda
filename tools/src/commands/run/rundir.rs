//! The run directory: `config.toml` (the effective config), `steps.jsonl` (one line per executed
//! step), `frames/` (a PNG per step), `summary.json` and `latency.svg`, and `trace.json` merged
//! from the processes' traces in `trace/`. The processes write `logs/` and their own state.

use super::episode::{EpisodeResult, mean_reward};
use crate::config::JumbleConfig;
use crate::error::CliError;
use anyhow::Context;
use jumble_types::messages::{HistoryEntry, StageSample};
use jumble_types::{Destination, GraspStatus};
use serde_json::{Value, json};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};

pub struct RunDir {
    path: PathBuf,
}

impl RunDir {
    /// Creates the directory and writes the effective config; a directory that already holds a
    /// run is refused.
    pub fn create(out: &Path, config: &JumbleConfig) -> Result<RunDir, CliError> {
        if out.join("steps.jsonl").exists() {
            return Err(CliError::bad_input(anyhow::anyhow!(
                "{} already holds a run (steps.jsonl); choose another --out or remove it",
                out.display()
            )));
        }
        for sub in ["logs", "trace", "frames"] {
            std::fs::create_dir_all(out.join(sub))
                .with_context(|| format!("create {}", out.join(sub).display()))?;
        }
        let run_dir = RunDir {
            path: out.to_path_buf(),
        };
        let config_path = run_dir.config_path();
        std::fs::write(&config_path, config.to_toml()?)
            .with_context(|| format!("write {}", config_path.display()))?;
        Ok(run_dir)
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The effective config every process reads.
    pub fn config_path(&self) -> PathBuf {
        self.path.join("config.toml")
    }

    pub fn steps(&self) -> anyhow::Result<StepsFile> {
        let path = self.path.join("steps.jsonl");
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .with_context(|| format!("open {}", path.display()))?;
        Ok(StepsFile { file })
    }

    /// Draws the step's picture into `frames/`; a failure is logged, never the end of the run.
    pub fn frame_path(&self, entry: &HistoryEntry) -> PathBuf {
        self.path
            .join("frames")
            .join(format!("e{:03}_s{:02}.png", entry.episode, entry.step))
    }

    /// `summary.json` (the latency summary of steps.jsonl, the episodes, the mean reward and
    /// the restarts) and, when a step was executed, `latency.svg`.
    pub fn write_summary(
        &self,
        episodes: &[EpisodeResult],
        restarts: &BTreeMap<String, u32>,
    ) -> anyhow::Result<()> {
        let steps = jumble_profiling::read_steps(self.path.join("steps.jsonl")).unwrap_or_default();
        let latency = jumble_profiling::summarize(&steps);
        let mut summary = jumble_profiling::summary_json(&latency);
        if let Value::Object(map) = &mut summary {
            map.insert(
                "episodes".into(),
                json!(
                    episodes
                        .iter()
                        .map(|e| json!({"reward": e.reward, "steps": e.steps, "end": e.end}))
                        .collect::<Vec<_>>()
                ),
            );
            map.insert("mean_reward".into(), json!(mean_reward(episodes)));
            map.insert("restarts".into(), json!(restarts));
            if let Some(resources) = super::resources::summarize(&self.path) {
                map.insert("resources".into(), resources);
            }
        }
        let path = self.path.join("summary.json");
        std::fs::write(&path, serde_json::to_string_pretty(&summary)?)
            .with_context(|| format!("write {}", path.display()))?;
        if !steps.is_empty() {
            jumble_profiling::write_latency_svg(&self.path.join("latency.svg"), &steps).ok();
        }
        Ok(())
    }

    /// `trace.json` from the processes' traces; a failure is logged.
    pub fn merge_traces(&self) {
        merge_traces(&self.path.join("trace"), &self.path.join("trace.json"))
            .unwrap_or_else(|e| tracing::warn!(error = %e, "trace merge"));
    }
}

/// `steps.jsonl`, appended and flushed line by line so that a crashed run keeps its steps.
pub struct StepsFile {
    file: File,
}

impl StepsFile {
    /// `since_previous`: the episode's previous step, whose end starts this step's
    /// grasp-to-grasp time (none for the first step). Returns the line written.
    pub fn write(
        &mut self,
        entry: &HistoryEntry,
        since_previous: Option<&HistoryEntry>,
        stages: &[StageSample],
    ) -> anyhow::Result<Value> {
        let line = step_line(entry, since_previous, stages);
        writeln!(self.file, "{line}").context("write steps.jsonl")?;
        self.file.flush().context("flush steps.jsonl")?;
        Ok(line)
    }
}

/// One step: the action, its outcome and reward, every stage's latency (ms) and deadline
/// misses per process, and the time from the end of the previous grasp to the end of this one.
fn step_line(
    entry: &HistoryEntry,
    since_previous: Option<&HistoryEntry>,
    stages: &[StageSample],
) -> Value {
    let mut latency = serde_json::Map::new();
    let mut missed = serde_json::Map::new();
    for s in stages {
        let Ok(name) = s.name() else { continue };
        latency.insert(name.to_string(), json!(s.duration_ns as f64 / 1e6));
        let process = name.split('.').next().unwrap_or(name).to_string();
        let was = missed
            .get(&process)
            .and_then(Value::as_bool)
            .unwrap_or(false);
        missed.insert(process, json!(was || s.missed == 1));
    }
    let status = GraspStatus::from_code(entry.status).unwrap_or(GraspStatus::Fault);
    let destination = Destination::from_code(entry.destination).unwrap_or(Destination::Away);
    json!({
        "episode": entry.episode,
        "step": entry.step,
        "frame_id": entry.frame_id,
        "action": {
            "kind": "grasp",
            "centre": entry.grasp.centre,
            "yaw": entry.grasp.yaw,
            "width": entry.grasp.width,
            "grasp_z": entry.grasp.grasp_z,
            "destination": destination.name(),
            "target_occlusion": entry.target_occlusion,
        },
        "outcome": status.name(),
        "moved_object": entry.moved_object,
        "reward": entry.reward,
        "latency_ms": latency,
        "deadline_missed": missed,
        "settled_ns": entry.settled_ns,
        "grasp_to_grasp_ms": since_previous
            .map(|p| entry.settled_ns.saturating_sub(p.settled_ns) as f64 / 1e6),
    })
}

/// A process's Chrome trace: its name (the file stem), its start on the shared monotonic clock
/// (0 when unknown), and its events.
struct ProcessTrace {
    name: String,
    start_ns: u64,
    events: Vec<Value>,
}

fn read_trace(path: &Path) -> anyhow::Result<ProcessTrace> {
    let name = path
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let start_ns: u64 = std::fs::read_to_string(path.with_extension("start"))
        .ok()
        .and_then(|s| s.trim().parse().ok())
        .unwrap_or(0);
    let text = std::fs::read_to_string(path)?;
    // A process killed with -9 leaves an unterminated array: close it.
    let events: Vec<Value> = serde_json::from_str(&text)
        .or_else(|_| serde_json::from_str(&format!("{}]", text.trim_end().trim_end_matches(','))))
        .unwrap_or_default();
    Ok(ProcessTrace {
        name,
        start_ns,
        events,
    })
}

/// Merge the per-process Chrome traces into one, on the shared monotonic clock.
fn merge_traces(dir: &Path, out: &Path) -> anyhow::Result<()> {
    let mut traces = Vec::new();
    for entry in std::fs::read_dir(dir)?.flatten() {
        let path = entry.path();
        if path.extension().is_some_and(|x| x == "json") {
            traces.push(read_trace(&path)?);
        }
    }
    let t0 = traces
        .iter()
        .map(|t| t.start_ns)
        .filter(|&s| s > 0)
        .min()
        .unwrap_or(0);
    let mut merged = Vec::new();
    for (pid, trace) in traces.into_iter().enumerate() {
        let offset_us = trace.start_ns.saturating_sub(t0) as f64 / 1e3;
        merged.push(
            json!({"name": "process_name", "ph": "M", "pid": pid, "args": {"name": trace.name}}),
        );
        for mut ev in trace.events {
            if let Value::Object(m) = &mut ev {
                if let Some(ts) = m.get("ts").and_then(Value::as_f64) {
                    m.insert("ts".into(), json!(ts + offset_us));
                }
                m.insert("pid".into(), json!(pid));
            }
            merged.push(ev);
        }
    }
    std::fs::write(out, serde_json::to_string(&merged)?)?;
    Ok(())
}
