//! Reading a run directory's `steps.jsonl`: one JSON object per executed step, written by the
//! launcher.
//!
//! The reader is strict about what it uses (`episode`, `step`, `latency_ms`, `deadline_missed`)
//! and ignores every other field, so the launcher can grow the record without breaking old
//! reports.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};

use serde::Deserialize;

/// Everything that can go wrong while reading a run directory or writing its report.
#[derive(Debug, thiserror::Error)]
pub enum ReportError {
    #[error("run directory {} does not exist", .0.display())]
    MissingRunDir(PathBuf),
    #[error("{} is not a directory", .0.display())]
    NotADirectory(PathBuf),
    #[error(
        "{} not found: a run directory written by `jumble run` contains steps.jsonl",
        .0.display()
    )]
    MissingStepsFile(PathBuf),
    #[error("cannot read {}: {source}", path.display())]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{}:{line}: malformed step record: {message}", path.display())]
    MalformedLine {
        path: PathBuf,
        line: usize,
        message: String,
    },
    #[error("{}: no step records, nothing to report", .0.display())]
    NoSteps(PathBuf),
    #[error("cannot serialize the report: {0}")]
    Json(#[from] serde_json::Error),
    #[error("cannot draw the latency plot {}: {message}", path.display())]
    Plot { path: PathBuf, message: String },
}

/// One executed step as the launcher records it. Only the fields the latency report needs are
/// kept; unknown fields are ignored.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct StepRecord {
    pub episode: u64,
    pub step: u64,
    #[serde(default)]
    pub frame_id: Option<u64>,
    #[serde(default)]
    pub outcome: Option<String>,
    #[serde(default)]
    pub reward: Option<f64>,
    /// Stage name (`"process.stage"`) to wall-clock milliseconds spent in it during this step.
    #[serde(default)]
    pub latency_ms: BTreeMap<String, f64>,
    /// Process (or stage) name to whether it missed its deadline during this step.
    #[serde(default)]
    pub deadline_missed: BTreeMap<String, bool>,
    /// From the end of the episode's previous grasp to the end of this one (ms); none for an
    /// episode's first step.
    #[serde(default)]
    pub grasp_to_grasp_ms: Option<f64>,
}

/// The stages that make up one step, one per process, in pipeline order: the frame's capture
/// (render, or replay of a recording), the belief, the plan, and control's total (which holds
/// the arm's motion).
pub const STEP_STAGES: [&[&str]; 4] = [
    &["sensor.render", "sensor.replay"],
    &["sampler.total"],
    &["planner.total"],
    &["control.total"],
];

/// The sum of a step's stage latencies ([`STEP_STAGES`], stage name to ms); none when a
/// process's stage is missing (its stats did not arrive in time).
pub fn stage_sum_ms(latency_ms: &BTreeMap<String, f64>) -> Option<f64> {
    STEP_STAGES
        .iter()
        .map(|names| names.iter().find_map(|n| latency_ms.get(*n).copied()))
        .sum()
}

impl StepRecord {
    /// The sum of the step's stage latencies: [`stage_sum_ms`] of `latency_ms`.
    pub fn stage_sum_ms(&self) -> Option<f64> {
        stage_sum_ms(&self.latency_ms)
    }

    /// A record of step `step` of `episode` with these stage latencies and deadline misses.
    #[cfg(test)]
    pub(crate) fn for_test(
        episode: u64,
        step: u64,
        latencies: &[(&str, f64)],
        missed: &[(&str, bool)],
    ) -> StepRecord {
        StepRecord {
            episode,
            step,
            frame_id: None,
            outcome: None,
            reward: None,
            latency_ms: latencies.iter().map(|&(k, v)| (k.to_owned(), v)).collect(),
            deadline_missed: missed.iter().map(|&(k, v)| (k.to_owned(), v)).collect(),
            grasp_to_grasp_ms: None,
        }
    }

    /// Rejects values serde accepts but the statistics cannot use.
    fn validate(&self) -> Result<(), String> {
        if let Some(ms) = self.grasp_to_grasp_ms
            && (!ms.is_finite() || ms < 0.0)
        {
            return Err(format!(
                "grasp_to_grasp_ms = {ms}: must be a finite, non-negative number of milliseconds"
            ));
        }
        for (stage, &ms) in &self.latency_ms {
            if stage.is_empty() {
                return Err("empty stage name in latency_ms".to_owned());
            }
            if !ms.is_finite() || ms < 0.0 {
                return Err(format!(
                    "latency_ms.{stage} = {ms}: a latency must be a finite, non-negative number of milliseconds"
                ));
            }
        }
        Ok(())
    }
}

/// The records of a steps file and what was skipped while reading it.
#[derive(Debug, Clone, PartialEq)]
pub struct StepsFile {
    pub records: Vec<StepRecord>,
    /// Lines skipped because they are an unterminated, unparsable last line: what a process
    /// killed in the middle of a write leaves behind. Zero or one.
    pub skipped_truncated_lines: usize,
}

/// Reads a `steps.jsonl` file.
///
/// Blank lines are ignored. A malformed line is an error naming the file and the 1-based line
/// number, except for one case: a last line that has no terminating newline and does not parse
/// is what a crashed run leaves behind, so it is skipped and counted in
/// [`StepsFile::skipped_truncated_lines`] (use [`read_steps_file`] to see that count).
pub fn read_steps(path: impl AsRef<Path>) -> Result<Vec<StepRecord>, ReportError> {
    read_steps_file(path).map(|file| file.records)
}

/// Like [`read_steps`], and also reports how many truncated lines were skipped.
pub fn read_steps_file(path: impl AsRef<Path>) -> Result<StepsFile, ReportError> {
    let path = path.as_ref();
    let io_error = |source| ReportError::Io {
        path: path.to_owned(),
        source,
    };
    let file = File::open(path).map_err(|source| {
        if source.kind() == std::io::ErrorKind::NotFound {
            ReportError::MissingStepsFile(path.to_owned())
        } else {
            io_error(source)
        }
    })?;
    let mut reader = BufReader::new(file);
    let mut records = Vec::new();
    let mut skipped_truncated_lines = 0;
    let mut buffer = Vec::new();
    let mut line_number = 0;
    loop {
        buffer.clear();
        let read = reader.read_until(b'\n', &mut buffer).map_err(io_error)?;
        if read == 0 {
            break;
        }
        line_number += 1;
        let terminated = buffer.last() == Some(&b'\n');
        let malformed = |message: String| ReportError::MalformedLine {
            path: path.to_owned(),
            line: line_number,
            message,
        };
        let parsed = std::str::from_utf8(&buffer)
            .map_err(|err| format!("not UTF-8 ({err})"))
            .and_then(|text| {
                let text = text.trim();
                if text.is_empty() {
                    return Ok(None);
                }
                let record: StepRecord =
                    serde_json::from_str(text).map_err(|err| err.to_string())?;
                record.validate()?;
                Ok(Some(record))
            });
        match parsed {
            Ok(Some(record)) => records.push(record),
            Ok(None) => {}
            // Only an unterminated line can be the victim of a crash mid-write; anything else
            // is a real defect in the file and must not be silently dropped.
            Err(_) if !terminated => skipped_truncated_lines += 1,
            Err(message) => return Err(malformed(message)),
        }
    }
    Ok(StepsFile {
        records,
        skipped_truncated_lines,
    })
}

/// Checks that `run_dir` is an existing directory and reads its `steps.jsonl`.
pub fn read_run_dir(run_dir: impl AsRef<Path>) -> Result<StepsFile, ReportError> {
    let run_dir = run_dir.as_ref();
    match std::fs::metadata(run_dir) {
        Err(err) if err.kind() == std::io::ErrorKind::NotFound => {
            return Err(ReportError::MissingRunDir(run_dir.to_owned()));
        }
        Err(source) => {
            return Err(ReportError::Io {
                path: run_dir.to_owned(),
                source,
            });
        }
        Ok(meta) if !meta.is_dir() => return Err(ReportError::NotADirectory(run_dir.to_owned())),
        Ok(_) => {}
    }
    let steps_path = run_dir.join("steps.jsonl");
    let file = read_steps_file(&steps_path)?;
    if file.records.is_empty() {
        return Err(ReportError::NoSteps(steps_path));
    }
    Ok(file)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;

    const GOOD: &str = r#"{"episode":0,"step":0,"frame_id":3,"action":{"kind":"grasp","x":1},"outcome":"success","reward":1.0,"latency_ms":{"sampler.total":20.5,"planner.total":52.0},"deadline_missed":{"sampler":false,"planner":true},"future_field":[1,2]}"#;

    fn write_file(dir: &tempfile::TempDir, contents: &str) -> PathBuf {
        let path = dir.path().join("steps.jsonl");
        let mut file = File::create(&path).expect("create steps file");
        file.write_all(contents.as_bytes())
            .expect("write steps file");
        path
    }

    #[test]
    fn reads_records_and_ignores_unknown_fields_and_blank_lines() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = write_file(&dir, &format!("{GOOD}\n\n{GOOD}\n"));
        let records = read_steps(&path).expect("valid file");
        assert_eq!(records.len(), 2);
        assert_eq!(records[0].frame_id, Some(3));
        assert_eq!(records[0].latency_ms["planner.total"], 52.0);
        assert!(records[0].deadline_missed["planner"]);
    }

    #[test]
    fn malformed_line_names_file_and_line_number() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = write_file(&dir, &format!("{GOOD}\n{{\"episode\":0,\n{GOOD}\n"));
        let err = read_steps(&path).expect_err("line 2 is malformed");
        match &err {
            ReportError::MalformedLine { line, path: p, .. } => {
                assert_eq!(*line, 2);
                assert_eq!(p, &path);
            }
            other => panic!("unexpected error {other:?}"),
        }
        let text = err.to_string();
        assert!(text.contains("steps.jsonl:2:"), "{text}");
    }

    #[test]
    fn wrong_types_and_negative_latencies_are_errors_with_line_numbers() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = write_file(
            &dir,
            &format!("{GOOD}\n{GOOD}\n{{\"episode\":0,\"step\":\"one\"}}\n"),
        );
        let err = read_steps(&path).expect_err("step must be a number");
        assert!(err.to_string().contains(":3:"), "{err}");

        let path = write_file(
            &dir,
            "{\"episode\":0,\"step\":1,\"latency_ms\":{\"sampler.total\":-1.0}}\n",
        );
        let err = read_steps(&path).expect_err("negative latency");
        let text = err.to_string();
        assert!(
            text.contains(":1:") && text.contains("sampler.total"),
            "{text}"
        );
    }

    #[test]
    fn truncated_last_line_is_skipped_and_counted() {
        let dir = tempfile::tempdir().expect("tempdir");
        let truncated = &GOOD[..GOOD.len() / 2];
        let path = write_file(&dir, &format!("{GOOD}\n{GOOD}\n{truncated}"));
        let file = read_steps_file(&path).expect("truncated tail is tolerated");
        assert_eq!(file.records.len(), 2);
        assert_eq!(file.skipped_truncated_lines, 1);

        // The same text with a newline after it is a complete, malformed line: an error.
        let path = write_file(&dir, &format!("{GOOD}\n{truncated}\n"));
        let err = read_steps_file(&path).expect_err("terminated malformed line");
        assert!(err.to_string().contains(":2:"), "{err}");
    }

    #[test]
    fn missing_dir_and_missing_file_are_distinct_errors() {
        let dir = tempfile::tempdir().expect("tempdir");
        let missing = dir.path().join("no-such-run");
        assert!(matches!(
            read_run_dir(&missing),
            Err(ReportError::MissingRunDir(p)) if p == missing
        ));
        assert!(matches!(
            read_run_dir(dir.path()),
            Err(ReportError::MissingStepsFile(p)) if p.ends_with("steps.jsonl")
        ));
        let _ = write_file(&dir, "\n");
        assert!(matches!(
            read_run_dir(dir.path()),
            Err(ReportError::NoSteps(_))
        ));
    }
}
