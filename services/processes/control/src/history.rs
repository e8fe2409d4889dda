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
use std::io::Write;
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

/// The records of a history file's bytes, and how many of its bytes they take.
struct Loaded {
    records: Vec<HistoryRecord>,
    /// Bytes up to the end of the last good line (its newline included when it has one).
    valid_len: usize,
    ignored_torn_tail: bool,
}

/// Parse `raw` line by line (`\n`-terminated; a `\r` before it is whitespace to JSON). An
/// unterminated last line that is not a record (not UTF-8, not JSON) is a torn tail; any other
/// bad line, or a record the receivers of `control/history` would refuse (a negative width, an
/// infinite coordinate from `1e39` in an f32 field), is corrupt.
fn load_records(path: &Path, raw: &[u8]) -> Result<Loaded, HistoryError> {
    let mut loaded = Loaded {
        records: Vec::new(),
        valid_len: 0,
        ignored_torn_tail: false,
    };
    let mut start = 0;
    let mut line = 0;
    while start < raw.len() {
        line += 1;
        let (end, next) = match raw[start..].iter().position(|&b| b == b'\n') {
            Some(i) => (start + i, start + i + 1),
            None => (raw.len(), raw.len()),
        };
        let terminated = next > end;
        let parsed = std::str::from_utf8(&raw[start..end])
            .map_err(|e| e.to_string())
            .and_then(|text| {
                if text.trim().is_empty() {
                    return Ok(None);
                }
                serde_json::from_str::<HistoryRecord>(text)
                    .map(Some)
                    .map_err(|e| e.to_string())
            });
        match parsed {
            Ok(record) => {
                // A sent command is checked as the grasp it becomes without its outcome.
                let as_grasp =
                    |r: &HistoryRecord| r.outcome_unknown(0).unwrap_or_else(|| r.clone());
                if let Some(Err(e)) = record
                    .as_ref()
                    .map(as_grasp)
                    .as_ref()
                    .and_then(HistoryRecord::to_entry)
                    .map(|entry| entry.validate())
                {
                    return Err(HistoryError::Corrupt {
                        path: path.to_path_buf(),
                        line,
                        reason: e.to_string(),
                    });
                }
                loaded.records.extend(record);
                loaded.valid_len = next;
            }
            Err(reason) if !terminated => {
                tracing::warn!(path = %path.display(), error = %reason, "ignoring a torn last history line");
                loaded.ignored_torn_tail = true;
            }
            Err(reason) => {
                return Err(HistoryError::Corrupt {
                    path: path.to_path_buf(),
                    line,
                    reason,
                });
            }
        }
        start = next;
    }
    Ok(loaded)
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
        let raw = match std::fs::read(path) {
            Ok(raw) => raw,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Vec::new(),
            Err(e) => return Err(io(e)),
        };
        let loaded = load_records(path, &raw)?;
        let mut file = OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .map_err(io)?;
        if loaded.ignored_torn_tail {
            // Cut the torn tail so the next append starts on a fresh line.
            file.set_len(loaded.valid_len as u64).map_err(io)?;
        } else if loaded.valid_len > 0 && raw[loaded.valid_len - 1] != b'\n' {
            // The last record is complete but its newline was never written: end its line,
            // or the next record would be appended to it.
            file.write_all(b"\n").map_err(io)?;
            file.sync_data().map_err(io)?;
        }
        let (records, ignored_torn_tail) = (loaded.records, loaded.ignored_torn_tail);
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

/// Fuzzing of `history.jsonl` (proptest; `JUMBLE_FUZZ_CASES` raises the case count, see the
/// README's "Fuzzing"): a written history with a record's values replaced, keys deleted or
/// added, bytes overwritten or inserted, the file cut. The property: opening never panics; an
/// opened history yields entries the `control/history` receivers accept, and opening it again
/// (after the torn tail was cut) gives the same records.
#[cfg(test)]
mod fuzz {
    use super::*;
    use jumble_types::fixtures::{edit, edit_json, fuzz_config};
    use proptest::prelude::*;

    /// Grasp `k` of episode 0: with the episode end of episode 1 below, every record is of
    /// the episodes a log keeps in memory ([`KEPT_EPISODES`]), so the records compare whole.
    fn grasp(k: u32) -> HistoryRecord {
        HistoryRecord::Grasp {
            episode: 0,
            step: k,
            frame_id: u64::from(k) + 1,
            command_id: u64::from(k) + 1,
            centre: [0.01 * k as f32, 0.0, 0.01],
            yaw: 0.2,
            width: 0.016,
            grasp_z: 0.005,
            destination: Destination::Away,
            target_occlusion: 0.1,
            status: GraspStatus::Failure,
            reason: "slipped".into(),
            reward: 0.0,
            moved_object: 0,
            settled_ns: 5,
        }
    }

    /// Found by `fuzz_history_file_mutated`: a grasp record with `"width": -1.0` (or a
    /// coordinate of `1e39`, infinite as an f32) was loaded and its entry published on
    /// `control/history`, whose receivers refuse it.
    #[test]
    fn a_record_the_receivers_would_refuse_is_a_corrupt_line() {
        for (field, value, want) in [
            ("width", serde_json::json!(-1.0), "negative width"),
            ("yaw", serde_json::json!(1e39), "non-finite number"),
            ("reward", serde_json::json!(-1e39), "non-finite number"),
        ] {
            let mut second = serde_json::to_value(grasp(1)).expect("serializes");
            second[field] = value;
            let text = format!(
                "{}\n{second}\n",
                serde_json::to_value(grasp(0)).expect("json")
            );
            let dir = tempfile::tempdir().expect("tempdir");
            let path = dir.path().join("history.jsonl");
            std::fs::write(&path, text).expect("write");
            let e = HistoryLog::open(&path).err().expect("refused").to_string();
            assert!(
                e.contains("history.jsonl:2: corrupt history record: "),
                "{e}"
            );
            assert!(e.contains(want), "{e}");
        }
    }

    /// Found by `fuzz_history_file_mutated`: a history whose last record had lost only its
    /// newline (or, with CRLF lines, a torn tail cut one byte short per line) got the next
    /// record appended to that line, and the next start refused the whole history as corrupt.
    /// A torn tail cut inside a multi-byte character failed the open as an i/o error.
    #[test]
    fn what_is_appended_after_a_damaged_end_reads_back() {
        let line = |k| serde_json::to_string(&grasp(k)).expect("json");
        let reason_e = serde_json::to_string(&HistoryRecord::EpisodeEnd {
            episode: 0,
            steps: 1,
            reason: "été".into(),
        })
        .expect("json");
        let cut_in_char = &reason_e.as_bytes()[..reason_e.find('é').expect("é") + 1];
        let files: [(Vec<u8>, usize); 3] = [
            (format!("{}\n{}", line(0), line(1)).into_bytes(), 2),
            (
                format!("{}\r\n{}\r\n{{\"type\"", line(0), line(1)).into_bytes(),
                2,
            ),
            (
                [format!("{}\n", line(0)).as_bytes(), cut_in_char].concat(),
                1,
            ),
        ];
        for (k, (bytes, kept)) in files.into_iter().enumerate() {
            let dir = tempfile::tempdir().expect("tempdir");
            let path = dir.path().join("history.jsonl");
            std::fs::write(&path, &bytes).expect("write");
            let mut log = HistoryLog::open(&path).unwrap_or_else(|e| panic!("file {k}: {e}"));
            assert_eq!(log.records().len(), kept, "file {k}");
            log.append(grasp(7)).expect("append");
            drop(log);
            let log = HistoryLog::open(&path).unwrap_or_else(|e| panic!("file {k} again: {e}"));
            assert_eq!(log.records().len(), kept + 1, "file {k}");
            assert_eq!(log.records()[kept], grasp(7));
        }
    }

    proptest! {
        #![proptest_config(fuzz_config(200))]

        #[test]
        fn fuzz_history_file_mutated(
            n in 1u32..6,
            edited in any::<usize>(),
            edits in proptest::collection::vec(edit(), 0..3),
            bytes in proptest::collection::vec((any::<usize>(), prop_oneof![
                Just(b'\n'), Just(b'\r'), Just(b'{'), Just(b'"'), Just(b'0'), any::<u8>()
            ]), 0..3),
            insert in any::<bool>(),
            cut in prop_oneof![3 => Just(usize::MAX), 1 => any::<usize>()],
        ) {
            let mut lines: Vec<serde_json::Value> = (0..n)
                .map(|k| serde_json::to_value(grasp(k)).expect("a record serializes"))
                .collect();
            lines.push(serde_json::to_value(HistoryRecord::EpisodeEnd {
                episode: 1,
                steps: 3,
                reason: "stop".into(),
            }).expect("serializes"));
            let k = edited % lines.len();
            edit_json(&mut lines[k], &edits);
            let mut text: Vec<u8> = lines
                .iter()
                .flat_map(|l| format!("{l}\n").into_bytes())
                .collect();
            for (at, b) in bytes {
                let at = at % text.len();
                if insert { text.insert(at, b) } else { text[at] = b }
            }
            if cut != usize::MAX {
                text.truncate(cut % (text.len() + 1));
            }
            let dir = tempfile::tempdir().expect("tempdir");
            let path = dir.path().join("history.jsonl");
            std::fs::write(&path, &text).expect("write");
            match HistoryLog::open(&path) {
                Ok(log) => {
                    for episode in 0..=9 {
                        for entry in log.episode_entries(episode) {
                            let valid = entry.validate();
                            prop_assert!(valid.is_ok(), "entry {:?}: {:?}", entry, valid.err());
                        }
                    }
                    let records = log.records().to_vec();
                    drop(log);
                    let again = HistoryLog::open(&path);
                    prop_assert!(again.is_ok(), "reopening: {:?}", again.err().map(|e| e.to_string()));
                    let mut again = again.unwrap();
                    prop_assert_eq!(again.records(), &records[..]);
                    prop_assert!(!again.ignored_torn_tail);
                    // What is appended next (to the newest episode: an older one's records are
                    // not kept in memory) reads back after the records that were there.
                    let mut next = grasp(7);
                    if let HistoryRecord::Grasp { episode, .. } = &mut next {
                        *episode = records.iter().map(HistoryRecord::episode).max().unwrap_or(0);
                    }
                    again.append(next.clone()).expect("append");
                    drop(again);
                    let appended = HistoryLog::open(&path);
                    prop_assert!(appended.is_ok(), "after an append: {:?}", appended.err().map(|e| e.to_string()));
                    let appended = appended.unwrap();
                    prop_assert_eq!(appended.records().len(), records.len() + 1);
                    prop_assert_eq!(&appended.records()[..records.len()], &records[..]);
                    prop_assert_eq!(&appended.records()[records.len()], &next);
                }
                Err(e) => prop_assert!(e.to_string().contains("history.jsonl")),
            }
        }
    }
}
