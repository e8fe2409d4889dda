//! The persisted grasp history: an append-only JSON-lines file in the run directory, fsync'd
//! after every record, so a restarted control process knows what it already executed.
//!
//! A command is written ahead (a `sent` record) before it goes to the arm, and its outcome (a
//! `grasp` record) after. A `sent` without its `grasp` is a command control may have lost the
//! answer of (killed while the arm had it): the next start records it as a grasp whose outcome
//! is unknown, so it is neither lost from the history nor sent again.

use jumble_types::messages::HistoryEntry;
use jumble_types::{Destination, GraspStatus};
use serde::{Deserialize, Serialize};
use std::fs::{File, OpenOptions};
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};

/// One line of `history.jsonl`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum HistoryRecord {
    /// A grasp that was sent to the arm (or refused by control before sending), and its outcome.
    Grasp {
        episode: u32,
        step: u32,
        frame_id: u64,
        command_id: u64,
        centre: [f32; 3],
        yaw: f32,
        width: f32,
        grasp_z: f32,
        destination: Destination,
        target_occlusion: f32,
        status: GraspStatus,
        reason: String,
        reward: f32,
        moved_object: u32,
        /// Absent from histories written before it existed.
        #[serde(default)]
        settled_ns: u64,
    },
    /// A command about to go to the arm, synced before it is sent.
    Sent {
        episode: u32,
        step: u32,
        frame_id: u64,
        command_id: u64,
        centre: [f32; 3],
        yaw: f32,
        width: f32,
        grasp_z: f32,
        destination: Destination,
        target_occlusion: f32,
    },
    /// The episode ended: the planner stopped, or the move limit was reached.
    EpisodeEnd {
        episode: u32,
        steps: u32,
        reason: String,
    },
}

impl HistoryRecord {
    pub fn episode(&self) -> u32 {
        match self {
            HistoryRecord::Grasp { episode, .. }
            | HistoryRecord::Sent { episode, .. }
            | HistoryRecord::EpisodeEnd { episode, .. } => *episode,
        }
    }

    pub fn to_entry(&self) -> Option<HistoryEntry> {
        match *self {
            HistoryRecord::Grasp {
                episode,
                step,
                frame_id,
                command_id,
                centre,
                yaw,
                width,
                grasp_z,
                destination,
                target_occlusion,
                status,
                reward,
                moved_object,
                settled_ns,
                ..
            } => Some(HistoryEntry {
                command_id,
                frame_id,
                episode,
                step,
                grasp: jumble_types::messages::Grasp {
                    centre,
                    yaw,
                    width,
                    grasp_z,
                },
                target_occlusion,
                status: status as u8,
                destination: destination as u8,
                _pad: [0; 2],
                reward,
                moved_object,
                settled_ns,
            }),
            HistoryRecord::Sent { .. } | HistoryRecord::EpisodeEnd { .. } => None,
        }
    }

    /// The grasp record of a sent command whose outcome never came: a timeout, since the arm
    /// may have moved (until `now_ns`).
    fn outcome_unknown(&self, now_ns: u64) -> Option<HistoryRecord> {
        let HistoryRecord::Sent {
            episode,
            step,
            frame_id,
            command_id,
            centre,
            yaw,
            width,
            grasp_z,
            destination,
            target_occlusion,
        } = *self
        else {
            return None;
        };
        Some(HistoryRecord::Grasp {
            episode,
            step,
            frame_id,
            command_id,
            centre,
            yaw,
            width,
            grasp_z,
            destination,
            target_occlusion,
            status: GraspStatus::Timeout,
            reason: OUTCOME_UNKNOWN.into(),
            reward: 0.0,
            moved_object: 0,
            settled_ns: now_ns,
        })
    }
}

/// Episodes whose records a [`HistoryLog`] keeps in memory: the current one and the one before.
pub const KEPT_EPISODES: u32 = 2;

/// The reason of a grasp whose command was sent by a control process that stopped before the
/// arm's answer came.
pub const OUTCOME_UNKNOWN: &str = "outcome unknown: control stopped while the arm had the command";

#[derive(Debug, thiserror::Error)]
pub enum HistoryError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}:{line}: corrupt history record: {reason}")]
    Corrupt {
        path: PathBuf,
        line: usize,
        reason: String,
    },
}

/// The history file, opened for appending.
pub struct HistoryLog {
    path: PathBuf,
    file: File,
    records: Vec<HistoryRecord>,
    /// A torn last line (a crash in the middle of a write) that was ignored on load.
    pub ignored_torn_tail: bool,
    /// Sent commands without an outcome found on load, now recorded as [`OUTCOME_UNKNOWN`].
    pub outcomes_unknown: usize,
}

impl HistoryLog {
    /// Load the existing history (if any) and open it for appending.
    ///
    /// A torn last line is ignored (it was never acknowledged); a corrupt line elsewhere is an
    /// error, since silently dropping executed grasps could make us execute them again.
    pub fn open(path: &Path) -> Result<Self, HistoryError> {
        let io = |source| HistoryError::Io {
            path: path.to_path_buf(),
            source,
        };
        let mut records = Vec::new();
        let mut ignored_torn_tail = false;
        let mut valid_len = 0u64;
        if path.exists() {
            let reader = BufReader::new(File::open(path).map_err(io)?);
            let lines: Vec<String> = reader.lines().collect::<Result<_, _>>().map_err(io)?;
            let raw = std::fs::read(path).map_err(io)?;
            let ends_with_newline = raw.last() == Some(&b'\n');
            let n = lines.len();
            for (k, line) in lines.iter().enumerate() {
                if line.trim().is_empty() {
                    valid_len += line.len() as u64 + 1;
                    continue;
                }
                match serde_json::from_str::<HistoryRecord>(line) {
                    Ok(r) => {
                        records.push(r);
                        valid_len += line.len() as u64 + 1;
                    }
                    Err(e) if k + 1 == n && !ends_with_newline => {
                        tracing::warn!(path = %path.display(), error = %e, "ignoring a torn last history line");
                        ignored_torn_tail = true;
                    }
                    Err(e) => {
                        return Err(HistoryError::Corrupt {
                            path: path.to_path_buf(),
                            line: k + 1,
                            reason: e.to_string(),
                        });
                    }
                }
            }
        }
        let file = OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .map_err(io)?;
        if ignored_torn_tail {
            // Cut the torn tail so the next append starts on a fresh line.
            file.set_len(valid_len).map_err(io)?;
        }
        let mut log = HistoryLog {
            path: path.to_path_buf(),
            file,
            records: Vec::new(),
            ignored_torn_tail,
            outcomes_unknown: 0,
        };
        let now = jumble_types::time::monotonic_ns();
        let unanswered: Vec<HistoryRecord> = records
            .iter()
            .filter(|sent| {
                matches!(sent, HistoryRecord::Sent { command_id, .. }
                    if !records.iter().any(|r| matches!(r,
                        HistoryRecord::Grasp { command_id: c, .. } if c == command_id)))
            })
            .filter_map(|sent| sent.outcome_unknown(now))
            .collect();
        log.records = records;
        for grasp in unanswered {
            log.append(grasp)?;
            log.outcomes_unknown += 1;
        }
        log.forget_old_episodes();
        Ok(log)
    }

    /// Keep in memory only the records of the newest [`KEPT_EPISODES`] episodes (the file
    /// keeps all): a robot that runs for weeks must not grow with its history. An action on a
    /// frame of an older episode is refused anyway, as not planned on the newest frame.
    fn forget_old_episodes(&mut self) {
        let Some(newest) = self.records.iter().map(HistoryRecord::episode).max() else {
            return;
        };
        let oldest_kept = newest.saturating_sub(KEPT_EPISODES - 1);
        if self
            .records
            .first()
            .is_some_and(|r| r.episode() < oldest_kept)
        {
            self.records.retain(|r| r.episode() >= oldest_kept);
        }
    }

    /// Append and fsync one record; only then is it considered done.
    pub fn append(&mut self, record: HistoryRecord) -> Result<(), HistoryError> {
        let io = |source| HistoryError::Io {
            path: self.path.clone(),
            source,
        };
        let mut line = serde_json::to_string(&record).map_err(|e| HistoryError::Corrupt {
            path: self.path.clone(),
            line: self.records.len() + 1,
            reason: e.to_string(),
        })?;
        line.push('\n');
        self.file.write_all(line.as_bytes()).map_err(io)?;
        self.file.sync_data().map_err(io)?;
        self.records.push(record);
        self.forget_old_episodes();
        Ok(())
    }

    pub fn records(&self) -> &[HistoryRecord] {
        &self.records
    }

    /// Was the action planned on `frame_id` already executed, sent or refused?
    pub fn executed_frame(&self, frame_id: u64) -> bool {
        self.records.iter().any(|r| {
            matches!(r, HistoryRecord::Grasp { frame_id: f, .. }
                | HistoryRecord::Sent { frame_id: f, .. } if *f == frame_id)
        })
    }

    /// When the last recorded motion ended (monotonic ns; 0 without one): a restarted control
    /// acts on no frame captured before it. A time after `now_ns` (a history from before a
    /// reboot reset the clock) counts as now.
    pub fn last_motion_end_ns(&self, now_ns: u64) -> u64 {
        self.records
            .iter()
            .filter_map(|r| match r {
                HistoryRecord::Grasp { settled_ns, .. } => Some(*settled_ns),
                _ => None,
            })
            .max()
            .map_or(0, |t| t.min(now_ns))
    }

    pub fn episode_entries(&self, episode: u32) -> Vec<HistoryEntry> {
        self.records
            .iter()
            .filter(|r| r.episode() == episode)
            .filter_map(HistoryRecord::to_entry)
            .collect()
    }

    pub fn episode_ended(&self, episode: u32) -> bool {
        self.records
            .iter()
            .any(|r| matches!(r, HistoryRecord::EpisodeEnd { episode: e, .. } if *e == episode))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grasp(frame_id: u64, episode: u32, step: u32) -> HistoryRecord {
        HistoryRecord::Grasp {
            episode,
            step,
            frame_id,
            command_id: frame_id,
            centre: [0.0, 0.0, 0.01],
            yaw: 0.2,
            width: 0.016,
            grasp_z: 0.005,
            destination: Destination::Away,
            target_occlusion: 0.1,
            status: GraspStatus::Failure,
            reason: "slipped".into(),
            reward: 0.0,
            moved_object: 0,
            settled_ns: 0,
        }
    }

    /// A history file in a fresh directory (kept while the first value lives) holding
    /// `records`, closed again.
    fn written_log(
        records: impl IntoIterator<Item = HistoryRecord>,
    ) -> (tempfile::TempDir, std::path::PathBuf) {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("history.jsonl");
        let mut log = HistoryLog::open(&path).expect("open");
        for record in records {
            log.append(record).expect("append");
        }
        (dir, path)
    }

    #[test]
    fn survives_a_restart() {
        let (_dir, path) = written_log([
            grasp(10, 0, 0),
            grasp(11, 0, 1),
            HistoryRecord::EpisodeEnd {
                episode: 0,
                steps: 2,
                reason: "stop".into(),
            },
        ]);
        let log = HistoryLog::open(&path).expect("reopen");
        assert_eq!(log.records().len(), 3);
        assert!(log.executed_frame(11));
        assert!(!log.executed_frame(12));
        assert_eq!(log.episode_entries(0).len(), 2);
        assert!(log.episode_ended(0));
        assert!(!log.episode_ended(1));
    }

    fn sent(frame_id: u64, episode: u32, step: u32) -> HistoryRecord {
        let HistoryRecord::Grasp {
            centre,
            yaw,
            width,
            grasp_z,
            destination,
            target_occlusion,
            ..
        } = grasp(frame_id, episode, step)
        else {
            unreachable!("grasp() makes a grasp record")
        };
        HistoryRecord::Sent {
            episode,
            step,
            frame_id,
            command_id: frame_id,
            centre,
            yaw,
            width,
            grasp_z,
            destination,
            target_occlusion,
        }
    }

    #[test]
    fn a_sent_command_without_its_outcome_is_recorded_as_unknown_once_and_never_resent() {
        let (_dir, path) = written_log([sent(10, 0, 0), grasp(10, 0, 0), sent(11, 0, 1)]);
        let log = HistoryLog::open(&path).expect("reopen");
        assert_eq!(log.outcomes_unknown, 1);
        assert!(log.executed_frame(11), "a sent command is never sent again");
        let entries = log.episode_entries(0);
        assert_eq!(entries.len(), 2, "both grasps are in the history");
        assert_eq!(entries[1].command_id, 11);
        assert_eq!(entries[1].status, GraspStatus::Timeout as u8);
        match log.records().last() {
            Some(HistoryRecord::Grasp { reason, .. }) => assert_eq!(reason, OUTCOME_UNKNOWN),
            other => panic!("expected the unknown outcome last, got {other:?}"),
        }
        drop(log);
        // Recorded durably: the next start finds nothing to resolve.
        let log = HistoryLog::open(&path).expect("reopen again");
        assert_eq!(log.outcomes_unknown, 0);
        assert_eq!(log.episode_entries(0).len(), 2);
    }

    #[test]
    fn a_restart_waits_for_the_last_motion_but_not_for_a_clock_before_a_reboot() {
        let mut late = grasp(10, 0, 0);
        if let HistoryRecord::Grasp { settled_ns, .. } = &mut late {
            *settled_ns = 5_000;
        }
        let (_dir, path) = written_log([grasp(9, 0, 0), late]);
        let log = HistoryLog::open(&path).expect("reopen");
        assert_eq!(log.last_motion_end_ns(10_000), 5_000);
        assert_eq!(log.last_motion_end_ns(4_000), 4_000);
        let (_dir, empty) = written_log([]);
        assert_eq!(
            HistoryLog::open(&empty)
                .expect("open")
                .last_motion_end_ns(9),
            0
        );
    }

    #[test]
    fn only_the_newest_episodes_stay_in_memory_and_the_file_keeps_all() {
        let records = (0..5u32).flat_map(|e| [grasp(100 + u64::from(e), e, 0)]);
        let (_dir, path) = written_log(records);
        let mut log = HistoryLog::open(&path).expect("reopen");
        assert_eq!(log.records().len(), KEPT_EPISODES as usize);
        assert!(log.executed_frame(104) && log.executed_frame(103));
        assert!(log.episode_entries(0).is_empty());
        log.append(grasp(105, 5, 0)).expect("append");
        assert_eq!(log.episode_entries(3).len(), 0, "episode 3 forgotten");
        assert_eq!(log.episode_entries(5).len(), 1);
        let text = std::fs::read_to_string(&path).expect("the file");
        assert_eq!(text.lines().count(), 6, "the file keeps every record");
    }

    #[test]
    fn a_torn_tail_is_ignored_and_cut() {
        let (_dir, path) = written_log([grasp(10, 0, 0)]);
        let mut f = OpenOptions::new()
            .append(true)
            .open(&path)
            .expect("open raw");
        f.write_all(b"{\"type\":\"grasp\",\"epis")
            .expect("write torn");
        drop(f);
        let mut log = HistoryLog::open(&path).expect("reopen with torn tail");
        assert!(log.ignored_torn_tail);
        assert_eq!(log.records().len(), 1);
        log.append(grasp(12, 0, 1)).expect("append after cut");
        let log = HistoryLog::open(&path).expect("reopen");
        assert_eq!(log.records().len(), 2);
        assert!(!log.ignored_torn_tail);
    }

    #[test]
    fn corruption_in_the_middle_is_an_error_with_the_line() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("history.jsonl");
        std::fs::write(
            &path,
            "not json\n{\"type\":\"episode_end\",\"episode\":0,\"steps\":0,\"reason\":\"x\"}\n",
        )
        .expect("write");
        match HistoryLog::open(&path) {
            Err(HistoryError::Corrupt { line, .. }) => assert_eq!(line, 1),
            Err(e) => panic!("unexpected error {e}"),
            Ok(_) => panic!("corruption accepted"),
        }
    }
}
