//! The control process: takes the planner's action only when it is fresh and safe, turns it into
//! a grasp command, calls the arm with a timeout, and keeps the grasp history (persisted and
//! published on `control/history` for the belief's Eq. 1-2 conditioning).

pub mod history;

use anyhow::Context;
use history::{HistoryLog, HistoryRecord};
use jumble_ipc::{self as ipc, Ipc, IpcContext, Output, Process};
use jumble_types::messages::{
    ACTION_STOP, CameraHeader, GraspCommand, GraspOutcome, HistoryEntry, HistoryHeader,
    MAX_HISTORY, PlanAction, WIRE_VERSION, decode_reason,
};
use jumble_types::services::{self, Deployment};
use jumble_types::time::monotonic_ns;
use jumble_types::{Aabb, Destination, GraspStatus};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use std::time::{Duration, Instant};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControlConfig {
    /// An action older than this (from publication to arrival) is not executed.
    pub action_max_age_ms: f64,
    /// An action planned on a camera frame captured longer ago than this is not executed: the
    /// world may have changed since (a stalled camera, a frame with a stale timestamp).
    pub frame_max_age_ms: f64,
    /// How long to wait for the arm's answer; a timeout is an outcome, never a hang.
    pub arm_timeout_ms: f64,
    /// Moves per episode (the paper's table clearing: six).
    pub max_moves: u32,
    /// Opening before closing = grasp width + this margin (m).
    pub opening_margin: f32,
    /// The gripper's maximum opening (m); wider commands are never sent.
    pub max_opening: f32,
}

impl Default for ControlConfig {
    fn default() -> Self {
        ControlConfig {
            action_max_age_ms: 5000.0,
            frame_max_age_ms: 10_000.0,
            arm_timeout_ms: 10_000.0,
            max_moves: 6,
            opening_margin: 0.006,
            max_opening: 0.04,
        }
    }
}

/// Why an action was not turned into a command.
#[derive(Debug, Clone, PartialEq)]
pub enum Refusal {
    /// Not for the newest frame, too old, or planned before the last motion ended: skipped.
    Stale(&'static str),
    /// Unsafe: recorded as a rejected step so the planner cannot loop on it.
    Unsafe(String),
}

/// The pure decision: is this action fresh, and what command does it become?
pub fn command_for(
    action: &PlanAction,
    newest_frame: Option<&CameraHeader>,
    last_motion_end_ns: u64,
    now_ns: u64,
    config: &ControlConfig,
) -> Result<GraspCommand, Refusal> {
    let frame = newest_frame.ok_or(Refusal::Stale("no camera frame seen yet"))?;
    if action.frame_id != frame.frame_id {
        return Err(Refusal::Stale("not planned on the newest frame"));
    }
    if action.capture_ns <= last_motion_end_ns {
        return Err(Refusal::Stale(
            "planned on a frame captured before the last motion ended",
        ));
    }
    let age_ms = now_ns.saturating_sub(action.published_ns) as f64 / 1e6;
    if age_ms > config.action_max_age_ms {
        return Err(Refusal::Stale("older than action_max_age_ms"));
    }
    // A capture time in the future (another clock) is as untrustworthy as an old one.
    let frame_age_ms = now_ns.abs_diff(action.capture_ns) as f64 / 1e6;
    if frame_age_ms > config.frame_max_age_ms {
        return Err(Refusal::Stale(
            "planned on a frame captured further from now than frame_max_age_ms",
        ));
    }
    check_safe(action, &frame.workspace, config)?;
    let opening = (action.grasp.width + config.opening_margin).min(config.max_opening);
    Ok(GraspCommand {
        version: WIRE_VERSION,
        destination: action.destination,
        _pad: [0; 3],
        command_id: action.frame_id,
        frame_id: action.frame_id,
        grasp: action.grasp,
        opening,
        _pad2: 0,
    })
}

/// When the motion of a command sent at `sent` ended: the arm's word for it, which cannot be
/// before the command was sent nor after the answer came (`now`). Without an answer the arm may
/// still have moved until now.
fn motion_end(sent: u64, outcome: Option<&GraspOutcome>, now: u64) -> u64 {
    outcome.map_or(now, |o| o.settled_ns.clamp(sent, now))
}

fn check_safe(
    action: &PlanAction,
    workspace: &Aabb,
    config: &ControlConfig,
) -> Result<(), Refusal> {
    let g = &action.grasp;
    g.validate()
        .map_err(|e| Refusal::Unsafe(format!("malformed grasp: {e}")))?;
    let c = g.centre;
    if !workspace.contains(c) || g.grasp_z < workspace.min[2] || g.grasp_z > workspace.max[2] {
        return Err(Refusal::Unsafe(format!(
            "grasp centre ({:.3}, {:.3}, {:.3}) z {:.3} outside the workspace",
            c[0], c[1], c[2], g.grasp_z
        )));
    }
    if g.width > config.max_opening {
        return Err(Refusal::Unsafe(format!(
            "width {:.3} m exceeds the max opening {:.3} m",
            g.width, config.max_opening
        )));
    }
    Ok(())
}

pub struct ControlArgs {
    pub deployment: Deployment,
    pub config: ControlConfig,
    pub run_dir: PathBuf,
}

/// The control loop; returns when the process is asked to terminate.
pub fn run(args: ControlArgs) -> anyhow::Result<()> {
    let ControlArgs {
        deployment: d,
        config,
        run_dir,
    } = args;
    std::fs::create_dir_all(&run_dir)
        .with_context(|| format!("create run dir {}", run_dir.display()))?;
    let log = HistoryLog::open(&run_dir.join("history.jsonl"))?;
    if log.ignored_torn_tail {
        tracing::warn!("history had a torn last line (crash during a write); it was dropped");
    }
    if log.outcomes_unknown > 0 {
        tracing::warn!(
            commands = log.outcomes_unknown,
            "the last control process stopped while the arm had a command; recorded as a \
             timeout (outcome unknown), never sent again"
        );
    }
    let last_motion_end_ns = log.last_motion_end_ns(monotonic_ns());
    tracing::info!(records = log.records().len(), "grasp history loaded");

    let mut process = Process::open(&d, "control")?;
    let node = &process.node;
    let actions = process.subscribe(&ipc::ACTION)?;
    let frames = process.subscribe(&ipc::CAMERA)?;
    let arm = Arm {
        client: ipc::grasp(node, &d)?
            .client_builder()
            .create()
            .ctx(|| "arm/grasp client".into())?,
        notifier: ipc::event(node, &d, services::ARM_GRASP)?.notifier()?,
        timeout_ms: config.arm_timeout_ms,
    };
    let history = process.publish(&ipc::HISTORY)?;
    let mut control = Controller {
        log,
        config,
        newest: None,
        episode: None,
        last_motion_end_ns,
    };

    while process.wait(&actions, Duration::from_millis(100)) {
        frames.drain(|frame| {
            let h = *frame.user_header();
            match h.validate(frame.payload().len()) {
                Ok(()) => control.saw_frame(h),
                Err(e) => {
                    process.drops.record(frames.what(), e);
                }
            }
        })?;
        if let Some(episode) = control.episode_started() {
            publish_history(&history, &control.log, episode)?;
        }
        let mut latest: Option<PlanAction> = None;
        actions.drain(|sample| {
            if let Some(a) = actions.checked(&mut process.drops, sample, |s| s.payload().validate())
            {
                latest = Some(*a.payload());
            }
        })?;
        let Some(action) = latest else { continue };
        let started = Instant::now();
        let Some(episode) = control.act(&action, &process, &arm)? else {
            continue;
        };
        publish_history(&history, &control.log, episode)?;
        if action.kind != ACTION_STOP {
            let stats = &mut process.stats;
            stats.record(
                action.frame_id,
                "total",
                started,
                control.config.arm_timeout_ms,
            );
            stats.flush(action.frame_id)?;
        }
    }
    process.finish();
    Ok(())
}

/// What control knows between actions: the history, the newest frame, the current episode,
/// and when the arm last moved (an action planned on an older frame is stale).
struct Controller {
    log: HistoryLog,
    config: ControlConfig,
    newest: Option<CameraHeader>,
    episode: Option<u32>,
    last_motion_end_ns: u64,
}

impl Controller {
    fn saw_frame(&mut self, header: CameraHeader) {
        if self.newest.is_none_or(|n| header.frame_id > n.frame_id) {
            self.newest = Some(header);
        }
    }

    /// The episode of the newest frame when it is a new one.
    fn episode_started(&mut self) -> Option<u32> {
        let frame = self.newest?;
        if self.episode == Some(frame.episode) {
            return None;
        }
        self.episode = Some(frame.episode);
        tracing::info!(episode = frame.episode, "episode started");
        Some(frame.episode)
    }

    /// Act on the planner's action: end the episode on a stop, otherwise send the command (or
    /// record why it was refused). Returns the episode whose history changed.
    fn act(
        &mut self,
        action: &PlanAction,
        process: &Process,
        arm: &Arm,
    ) -> anyhow::Result<Option<u32>> {
        let Some(ep) = self.episode else {
            return Ok(None);
        };
        if self.log.episode_ended(ep) || self.log.executed_frame(action.frame_id) {
            return Ok(None);
        }
        let steps = self.log.episode_entries(ep).len() as u32;
        if action.kind == ACTION_STOP {
            if self.newest.is_none_or(|n| n.frame_id != action.frame_id) {
                return Ok(None);
            }
            self.log.append(HistoryRecord::EpisodeEnd {
                episode: ep,
                steps,
                reason: "planner stopped".into(),
            })?;
            tracing::info!(episode = ep, steps, "planner stopped the episode");
            return Ok(Some(ep));
        }
        let now = monotonic_ns();
        let (outcome, reason) = match command_for(
            action,
            self.newest.as_ref(),
            self.last_motion_end_ns,
            now,
            &self.config,
        ) {
            Err(Refusal::Stale(why)) => {
                tracing::debug!(frame = action.frame_id, why, "skipped an action");
                return Ok(None);
            }
            Err(Refusal::Unsafe(why)) => {
                tracing::warn!(frame = action.frame_id, why = %why, "refused an unsafe action");
                (None, why)
            }
            Ok(command) => {
                // Written ahead: a control killed during the call finds it on its restart.
                self.log.append(sent_record(action, ep, steps))?;
                let sent = monotonic_ns();
                let outcome = arm.call(&process.node, command)?;
                self.last_motion_end_ns = motion_end(sent, outcome.as_ref(), monotonic_ns());
                let reason = outcome.map_or_else(
                    || "no answer from the arm".to_string(),
                    |o| decode_reason(&o.reason),
                );
                (Some(outcome), reason)
            }
        };
        self.record_grasp(action, ep, steps, outcome, reason)?;
        Ok(Some(ep))
    }

    /// Append the executed (or refused) grasp, and the episode's end at the move limit.
    /// `outcome`: `None` refused by control, `Some(None)` the arm never answered.
    fn record_grasp(
        &mut self,
        action: &PlanAction,
        ep: u32,
        steps: u32,
        outcome: Option<Option<GraspOutcome>>,
        reason: String,
    ) -> anyhow::Result<()> {
        let (status, reward, moved) = match outcome {
            None => (GraspStatus::Rejected, 0.0, 0),
            Some(None) => (GraspStatus::Timeout, 0.0, 0),
            Some(Some(o)) => (o.status(), o.reward, o.moved_object),
        };
        let settled_ns = match outcome {
            None => monotonic_ns(),
            Some(_) => self.last_motion_end_ns,
        };
        self.log.append(HistoryRecord::Grasp {
            episode: ep,
            step: steps,
            frame_id: action.frame_id,
            command_id: action.frame_id,
            centre: action.grasp.centre,
            yaw: action.grasp.yaw,
            width: action.grasp.width,
            grasp_z: action.grasp.grasp_z,
            destination: Destination::from_code(action.destination).unwrap_or(Destination::Away),
            target_occlusion: action.target_occlusion,
            status,
            reason,
            reward,
            moved_object: moved,
            settled_ns,
        })?;
        tracing::info!(
            episode = ep,
            step = steps,
            status = status.name(),
            reward,
            "grasp executed"
        );
        if steps + 1 >= self.config.max_moves {
            self.log.append(HistoryRecord::EpisodeEnd {
                episode: ep,
                steps: steps + 1,
                reason: "move limit".into(),
            })?;
        }
        Ok(())
    }
}

/// The write-ahead record of the command made of `action`.
fn sent_record(action: &PlanAction, episode: u32, step: u32) -> HistoryRecord {
    let g = &action.grasp;
    HistoryRecord::Sent {
        episode,
        step,
        frame_id: action.frame_id,
        command_id: action.frame_id,
        centre: g.centre,
        yaw: g.yaw,
        width: g.width,
        grasp_z: g.grasp_z,
        destination: Destination::from_code(action.destination).unwrap_or(Destination::Away),
        target_occlusion: action.target_occlusion,
    }
}

/// Publish the history of `episode` (its newest `MAX_HISTORY` entries).
fn publish_history(
    out: &Output<[HistoryEntry], HistoryHeader>,
    log: &HistoryLog,
    episode: u32,
) -> anyhow::Result<()> {
    let entries: Vec<HistoryEntry> = log.episode_entries(episode);
    let entries = &entries[entries.len().saturating_sub(MAX_HISTORY)..];
    let mut sample = out
        .publisher
        .loan_slice_uninit(entries.len())
        .ctx(|| "loan history".into())?;
    *sample.user_header_mut() = HistoryHeader {
        version: WIRE_VERSION,
        episode,
        steps: entries.len() as u32,
        episode_done: u32::from(log.episode_ended(episode)),
        last_frame_id: entries.last().map_or(0, |e| e.frame_id),
        cumulative_reward: entries.iter().map(|e| e.reward).sum(),
        _pad: 0,
    };
    sample
        .write_from_slice(entries)
        .send()
        .ctx(|| "send history".into())?;
    out.notify()?;
    Ok(())
}

/// The `arm/grasp` client: one command, one outcome, never longer than the timeout.
struct Arm {
    client: iceoryx2::port::client::Client<Ipc, GraspCommand, (), GraspOutcome, ()>,
    notifier: iceoryx2::port::notifier::Notifier<Ipc>,
    timeout_ms: f64,
}

impl Arm {
    /// Send one command and wait for its outcome; `Ok(None)` is a timeout.
    fn call(
        &self,
        node: &iceoryx2::node::Node<Ipc>,
        command: GraspCommand,
    ) -> anyhow::Result<Option<GraspOutcome>> {
        let pending = self
            .client
            .send_copy(command)
            .ctx(|| "send grasp command".into())?;
        self.notifier.notify().ctx(|| "notify arm".into())?;
        let deadline = Instant::now() + Duration::from_secs_f64(self.timeout_ms / 1e3);
        while Instant::now() < deadline {
            if let Some(response) = pending.receive().ctx(|| "receive grasp outcome".into())? {
                let outcome = *response.payload();
                match outcome.validate() {
                    Ok(()) if outcome.command_id == command.command_id => {
                        return Ok(Some(outcome));
                    }
                    Ok(()) => tracing::warn!("the arm answered another command id; ignored"),
                    Err(e) => tracing::warn!(error = %e, "malformed grasp outcome; ignored"),
                }
            }
            if node.wait(Duration::from_millis(1)).is_err() {
                break;
            }
        }
        tracing::warn!(
            command = command.command_id,
            "the arm did not answer in time"
        );
        Ok(None)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    use jumble_types::fixtures::{camera_header as frame, plan_action as action};

    #[test]
    fn a_fresh_safe_action_becomes_a_command() {
        let cfg = ControlConfig::default();
        let cmd = command_for(&action(5), Some(&frame(5)), 0, 3000, &cfg).expect("accepted");
        assert_eq!(cmd.command_id, 5);
        assert!((cmd.opening - 0.022).abs() < 1e-6);
    }

    #[test]
    fn stale_actions_are_skipped() {
        let cfg = ControlConfig::default();
        assert!(matches!(
            command_for(&action(4), Some(&frame(5)), 0, 3000, &cfg),
            Err(Refusal::Stale(_))
        ));
        assert!(matches!(
            command_for(&action(5), None, 0, 3000, &cfg),
            Err(Refusal::Stale(_))
        ));
        // Planned on a frame captured before the last motion ended.
        assert!(matches!(
            command_for(&action(5), Some(&frame(5)), 1500, 3000, &cfg),
            Err(Refusal::Stale(_))
        ));
        // Too old.
        let late = 2000 + (cfg.action_max_age_ms * 1e6) as u64 + 1;
        assert!(matches!(
            command_for(&action(5), Some(&frame(5)), 0, late, &cfg),
            Err(Refusal::Stale(_))
        ));
    }

    #[test]
    fn an_action_on_a_frame_with_a_stale_or_future_timestamp_is_skipped() {
        let cfg = ControlConfig::default();
        let max_ns = (cfg.frame_max_age_ms * 1e6) as u64;
        // Published just now, but on a frame captured longer ago than the limit.
        let mut old = action(5);
        old.capture_ns = 1000;
        old.published_ns = 1000 + max_ns;
        let now = 1000 + max_ns + 1;
        assert!(matches!(
            command_for(&old, Some(&frame(5)), 0, now, &cfg),
            Err(Refusal::Stale(_))
        ));
        // At the limit it is still acted on.
        assert!(command_for(&old, Some(&frame(5)), 0, now - 1, &cfg).is_ok());
        // A capture time from the future is not believed either.
        let mut future = action(5);
        future.capture_ns = 3000 + max_ns + 1;
        assert!(matches!(
            command_for(&future, Some(&frame(5)), 0, 3000, &cfg),
            Err(Refusal::Stale(_))
        ));
    }

    #[test]
    fn the_motion_ends_when_the_arm_says_within_the_call() {
        let mut outcome = jumble_types::fixtures::grasp_outcome(1);
        outcome.settled_ns = 150;
        // The frame the world published at 150 is captured after 150: it is fresh.
        assert_eq!(motion_end(100, Some(&outcome), 200), 150);
        // An arm clock before the command or after the answer is not believed.
        outcome.settled_ns = 0;
        assert_eq!(motion_end(100, Some(&outcome), 200), 100);
        outcome.settled_ns = u64::MAX;
        assert_eq!(motion_end(100, Some(&outcome), 200), 200);
        // No answer: the arm may have moved until now.
        assert_eq!(motion_end(100, None, 200), 200);
    }

    #[test]
    fn unsafe_actions_never_become_commands() {
        let cfg = ControlConfig::default();
        let mut outside = action(5);
        outside.grasp.centre = [1.0, 0.0, 0.01];
        assert!(matches!(
            command_for(&outside, Some(&frame(5)), 0, 3000, &cfg),
            Err(Refusal::Unsafe(_))
        ));
        let mut wide = action(5);
        wide.grasp.width = 0.05;
        assert!(matches!(
            command_for(&wide, Some(&frame(5)), 0, 3000, &cfg),
            Err(Refusal::Unsafe(_))
        ));
        let mut nan = action(5);
        nan.grasp.yaw = f32::NAN;
        assert!(matches!(
            command_for(&nan, Some(&frame(5)), 0, 3000, &cfg),
            Err(Refusal::Unsafe(_))
        ));
        let mut low = action(5);
        low.grasp.grasp_z = -0.01;
        assert!(matches!(
            command_for(&low, Some(&frame(5)), 0, 3000, &cfg),
            Err(Refusal::Unsafe(_))
        ));
    }
}
