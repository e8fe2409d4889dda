//! `results.jsonl`: one line per finished (scene, method), appended and synced as each episode
//! ends, so a crash or Ctrl-C loses at most the episodes that were running.

use super::plan::Unit;
use crate::commands::run::episode::EpisodeResult;
use crate::error::CliError;
use anyhow::Context;
use jumble_profiling::StepRecord;
use serde::{Deserialize, Serialize};
use serde_json::Value;
use std::collections::{BTreeMap, BTreeSet};
use std::fs::{File, OpenOptions};
use std::io::Write;
use std::path::{Path, PathBuf};

/// The median and 99th percentile of a latency over one episode's steps (ms).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Quantiles {
    pub p50: f64,
    pub p99: f64,
}

impl From<jumble_profiling::StageStats> for Quantiles {
    fn from(s: jumble_profiling::StageStats) -> Self {
        Quantiles {
            p50: s.p50,
            p99: s.p99,
        }
    }
}

/// How one method did on one scene.
/// Largest |reward| a results line may hold: an episode's reward is a sum over its grasps.
pub const MAX_ABS_REWARD: f64 = 1e6;
/// Largest time (in ms, or s for `wall_s`) a results line may hold: about 30 years in ms.
pub const MAX_TIME: f64 = 1e12;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ResultLine {
    pub scene: u32,
    pub scene_seed: u64,
    pub method: String,
    pub reward: f64,
    /// Actions executed or refused (each costs one of the task's moves).
    pub moves: u32,
    /// Grasps the arm attempted, and those that lifted an object.
    pub grasps: u32,
    pub grasps_succeeded: u32,
    /// Objects lifted and put aside (search: neither box).
    pub moved_aside: u32,
    /// Objects put into a box they earn a penalty in.
    pub wrong_boxed: u32,
    /// `planner stopped`, `move limit`, or `timeout`.
    pub stop_reason: String,
    /// At the end, the objects on the table that some top-down grasp of the simulated arm could
    /// lift (ground truth); absent in results written before it was measured, or when the
    /// world's state could not be read.
    #[serde(default)]
    pub liftable_at_stop: Option<u32>,
    /// Grasps that lifted a non-red object and so revealed a fully red one (ground truth: the
    /// red object is at least `jumble_sim::REVEAL_MIN_GAIN` of its image less hidden); absent
    /// in results written before it was measured.
    #[serde(default)]
    pub revealed_red: Option<u32>,
    /// Each stage's p50/p99 over the episode's steps.
    pub latency_ms: BTreeMap<String, Quantiles>,
    pub grasp_to_grasp_ms: Option<Quantiles>,
    /// The sum of a step's stages, over the same steps as `grasp_to_grasp_ms`.
    pub stage_sum_ms: Option<Quantiles>,
    /// Per process, the steps in which it missed its deadline.
    pub deadline_misses: BTreeMap<String, u64>,
    /// Process restarts during the episode.
    pub restarts: u32,
    pub wall_s: f64,
    /// Every step's stage latencies (ms), for the running time per time step (Fig. 18).
    pub steps: Vec<BTreeMap<String, f64>>,
    /// Every step's grasp-to-grasp time (ms; none for the first), beside `steps`.
    pub steps_grasp_to_grasp_ms: Vec<Option<f64>>,
}

/// What a unit's episode left besides its steps.
pub struct EpisodeFacts {
    pub stop_reason: String,
    pub restarts: u32,
    pub wall_s: f64,
}

impl ResultLine {
    pub fn new(unit: &Unit, episode: &EpisodeResult, facts: EpisodeFacts) -> ResultLine {
        let records: Vec<StepRecord> = episode
            .lines
            .iter()
            .filter_map(|l| serde_json::from_value(l.clone()).ok())
            .collect();
        let summary = jumble_profiling::summarize(&records);
        let mut line = ResultLine {
            scene: unit.scene,
            scene_seed: unit.scene_seed,
            method: unit.method.name().to_string(),
            reward: episode.reward,
            moves: episode.steps,
            grasps: 0,
            grasps_succeeded: 0,
            moved_aside: 0,
            wrong_boxed: 0,
            stop_reason: facts.stop_reason,
            liftable_at_stop: episode.truth_at_end.map(|t| t.liftable),
            revealed_red: episode.truth_at_end.map(|t| t.revealed_red),
            latency_ms: summary
                .stages
                .iter()
                .map(|(name, s)| (name.to_string(), (*s).into()))
                .collect(),
            grasp_to_grasp_ms: summary.grasp_to_grasp.map(Into::into),
            stage_sum_ms: summary.stage_sum.map(Into::into),
            deadline_misses: summary
                .deadline_misses
                .iter()
                .map(|(name, &n)| (name.to_string(), n))
                .collect(),
            restarts: facts.restarts,
            wall_s: facts.wall_s,
            steps_grasp_to_grasp_ms: records.iter().map(|r| r.grasp_to_grasp_ms).collect(),
            steps: records.into_iter().map(|r| r.latency_ms).collect(),
        };
        for step in &episode.lines {
            line.count_outcome(step);
        }
        line
    }

    /// Whether the planner stopped while the arm could still have lifted an object (`None`
    /// when that was not measured). Stops at the move limit or by a timeout are not early.
    /// The numbers a report computes and plots with are in range: the reward within
    /// [`MAX_ABS_REWARD`] of zero, every time (ms, s) in `[0, MAX_TIME]`.
    pub fn check(&self) -> Result<(), String> {
        if !self.reward.is_finite() || self.reward.abs() > MAX_ABS_REWARD {
            return Err(format!(
                "reward {} is not a number within {MAX_ABS_REWARD} of zero",
                self.reward
            ));
        }
        let time = |what: &str, v: f64| {
            if (0.0..=MAX_TIME).contains(&v) {
                Ok(())
            } else {
                Err(format!("{what} {v} is not a time in [0, {MAX_TIME}]"))
            }
        };
        time("wall_s", self.wall_s)?;
        let quantiles = |what: &str, q: &Quantiles| {
            time(&format!("{what} p50"), q.p50)?;
            time(&format!("{what} p99"), q.p99)
        };
        for (stage, q) in &self.latency_ms {
            quantiles(&format!("latency_ms.{stage}"), q)?;
        }
        if let Some(q) = &self.grasp_to_grasp_ms {
            quantiles("grasp_to_grasp_ms", q)?;
        }
        if let Some(q) = &self.stage_sum_ms {
            quantiles("stage_sum_ms", q)?;
        }
        for (k, step) in self.steps.iter().enumerate() {
            for (stage, &ms) in step {
                time(&format!("steps[{k}].{stage}"), ms)?;
            }
        }
        for (k, ms) in self.steps_grasp_to_grasp_ms.iter().enumerate() {
            if let Some(ms) = *ms {
                time(&format!("steps_grasp_to_grasp_ms[{k}]"), ms)?;
            }
        }
        Ok(())
    }

    pub fn stopped_early(&self) -> Option<bool> {
        self.liftable_at_stop
            .map(|n| n > 0 && self.stop_reason == "planner stopped")
    }

    fn count_outcome(&mut self, step: &Value) {
        let outcome = step["outcome"].as_str().unwrap_or("");
        if matches!(outcome, "success" | "failure" | "fault" | "timeout") {
            self.grasps += 1;
        }
        if outcome != "success" {
            return;
        }
        self.grasps_succeeded += 1;
        if step["action"]["destination"] == "away" {
            self.moved_aside += 1;
        }
        if step["reward"].as_f64().is_some_and(|r| r < 0.0) {
            self.wrong_boxed += 1;
        }
    }
}

/// Why episode `episode` ended, from control's persisted history in `run_dir`.
pub fn stop_reason(run_dir: &Path, episode: u32, end: &str) -> String {
    let text = std::fs::read_to_string(run_dir.join("history.jsonl")).unwrap_or_default();
    text.lines()
        .filter_map(|l| serde_json::from_str::<Value>(l).ok())
        .filter(|v| v["type"] == "episode_end" && v["episode"] == episode)
        .filter_map(|v| v["reason"].as_str().map(str::to_string))
        .next_back()
        .unwrap_or_else(|| end.to_string())
}

/// The results file of an experiment directory, open for appending.
pub struct ResultsFile {
    path: PathBuf,
    file: File,
}

/// The lines already in a results file, and what was recovered while reading it.
pub struct Existing {
    pub lines: Vec<ResultLine>,
    /// Set when a partial last line (a crash in the middle of a write) was dropped.
    pub recovered: Option<String>,
}

/// Whether reading a results file may cut a partial last line off it: only the experiment
/// that appends to the file may (a report may be reading while an experiment writes).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Tail {
    Repair,
    Leave,
}

/// Reads `path`'s complete lines. A partial last line is what a crash mid-write leaves: it
/// is dropped with a message (and with [`Tail::Repair`] the file is cut back to the last
/// complete line). A malformed complete line, or a (scene, method) twice, is an error naming
/// the line.
pub fn read(path: &Path, tail: Tail) -> Result<Existing, CliError> {
    let text = match std::fs::read_to_string(path) {
        Ok(text) => text,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => String::new(),
        Err(e) => return Err(anyhow::anyhow!("read {}: {e}", path.display()).into()),
    };
    let complete = text.rfind('\n').map_or(0, |i| i + 1);
    let mut recovered = None;
    if complete < text.len() {
        let partial = &text[complete..];
        recovered = Some(format!(
            "{}: dropped a partial last line ({} bytes, an episode that was being written when \
             the experiment stopped); that episode is played again",
            path.display(),
            partial.len()
        ));
    }
    if complete < text.len() && tail == Tail::Repair {
        let file = OpenOptions::new()
            .write(true)
            .open(path)
            .with_context(|| format!("open {}", path.display()))?;
        file.set_len(complete as u64)
            .with_context(|| format!("truncate {}", path.display()))?;
    }
    let mut lines = Vec::new();
    let mut seen = BTreeSet::new();
    for (n, raw) in text[..complete].lines().enumerate() {
        if raw.trim().is_empty() {
            continue;
        }
        let line: ResultLine = serde_json::from_str(raw).map_err(|e| {
            CliError::bad_input(anyhow::anyhow!("{}:{}: {e}", path.display(), n + 1))
        })?;
        line.check().map_err(|why| {
            CliError::bad_input(anyhow::anyhow!("{}:{}: {why}", path.display(), n + 1))
        })?;
        if !seen.insert((line.scene, line.method.clone())) {
            return Err(CliError::bad_input(anyhow::anyhow!(
                "{}:{}: scene {} with {} is already in the file",
                path.display(),
                n + 1,
                line.scene,
                line.method
            )));
        }
        lines.push(line);
    }
    Ok(Existing { lines, recovered })
}

impl ResultsFile {
    pub fn append_to(path: &Path) -> anyhow::Result<ResultsFile> {
        let file = OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .with_context(|| format!("open {}", path.display()))?;
        Ok(ResultsFile {
            path: path.to_path_buf(),
            file,
        })
    }

    /// Appends one line and syncs it to disk before returning.
    pub fn append(&mut self, line: &ResultLine) -> anyhow::Result<()> {
        let mut text = serde_json::to_string(line)?;
        text.push('\n');
        self.file
            .write_all(text.as_bytes())
            .and_then(|()| self.file.sync_data())
            .with_context(|| format!("append to {}", self.path.display()))
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use jumble_types::messages::PolicyKind;
    use serde_json::json;

    pub(crate) fn line(scene: u32, method: &str, reward: f64) -> ResultLine {
        ResultLine {
            scene,
            scene_seed: 1000 + scene as u64,
            method: method.into(),
            reward,
            moves: 3,
            grasps: 3,
            grasps_succeeded: 2,
            moved_aside: 0,
            wrong_boxed: 0,
            stop_reason: "move limit".into(),
            liftable_at_stop: None,
            revealed_red: None,
            latency_ms: BTreeMap::new(),
            grasp_to_grasp_ms: None,
            stage_sum_ms: None,
            deadline_misses: BTreeMap::new(),
            restarts: 0,
            wall_s: 1.0,
            steps: Vec::new(),
            steps_grasp_to_grasp_ms: Vec::new(),
        }
    }

    #[test]
    fn outcomes_are_counted_from_the_steps() {
        let step = |outcome: &str, destination: &str, reward: f64| {
            json!({"outcome": outcome, "action": {"destination": destination}, "reward": reward,
                   "episode": 0, "step": 0, "latency_ms": {"planner.total": 5.0}})
        };
        let episode = EpisodeResult {
            reward: 0.0,
            steps: 5,
            end: "done".into(),
            truth_at_end: Some(crate::commands::run::episode::TruthAtEnd {
                liftable: 2,
                revealed_red: 1,
            }),
            lines: vec![
                step("success", "red_box", 1.0),
                step("success", "red_box", -1.0),
                step("success", "away", 0.0),
                step("failure", "red_box", 0.0),
                step("rejected", "away", 0.0),
            ],
        };
        let unit = Unit {
            scene: 4,
            scene_seed: 77,
            method: PolicyKind::Pomdp,
        };
        let facts = EpisodeFacts {
            stop_reason: "move limit".into(),
            restarts: 0,
            wall_s: 2.0,
        };
        let line = ResultLine::new(&unit, &episode, facts);
        assert_eq!(line.method, "pomdp");
        assert_eq!((line.moves, line.grasps, line.grasps_succeeded), (5, 4, 3));
        assert_eq!((line.moved_aside, line.wrong_boxed), (1, 1));
        assert_eq!(
            (line.liftable_at_stop, line.revealed_red),
            (Some(2), Some(1))
        );
        assert_eq!(line.steps.len(), 5);
        assert_eq!(line.latency_ms["planner.total"].p50, 5.0);
    }

    #[test]
    fn a_partial_last_line_is_dropped_and_the_file_cut_back() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("results.jsonl");
        let mut file = ResultsFile::append_to(&path).expect("open");
        file.append(&line(0, "pomdp", 3.0)).expect("append");
        file.append(&line(1, "pomdp", 4.0)).expect("append");
        let good = std::fs::read_to_string(&path).expect("read");
        std::fs::write(&path, format!("{good}{{\"scene\": 2, \"met")).expect("write");
        // A report leaves the file as it is; the experiment cuts the partial line off.
        let left = read(&path, Tail::Leave).expect("read");
        assert_eq!(left.lines.len(), 2);
        assert!(left.recovered.is_some());
        assert_ne!(std::fs::read_to_string(&path).expect("read"), good);
        let existing = read(&path, Tail::Repair).expect("recovered");
        assert_eq!(existing.lines.len(), 2);
        let message = existing.recovered.expect("a message");
        assert!(message.contains("partial last line"), "{message}");
        assert_eq!(std::fs::read_to_string(&path).expect("read"), good);
        // Appending after the recovery starts a new line.
        let mut file = ResultsFile::append_to(&path).expect("open");
        file.append(&line(2, "pomdp", 5.0)).expect("append");
        assert_eq!(read(&path, Tail::Leave).expect("read").lines.len(), 3);
    }

    #[test]
    fn a_malformed_or_repeated_line_is_an_error_naming_it() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("results.jsonl");
        let one = serde_json::to_string(&line(0, "pomdp", 3.0)).expect("json");
        std::fs::write(&path, format!("{one}\nnot json\n")).expect("write");
        let err = read(&path, Tail::Leave).err().expect("malformed");
        assert!(format!("{:#}", err.error).contains("results.jsonl:2"));
        std::fs::write(&path, format!("{one}\n{one}\n")).expect("write");
        let err = read(&path, Tail::Leave).err().expect("repeated");
        assert!(format!("{:#}", err.error).contains("already in the file"));
    }
}
