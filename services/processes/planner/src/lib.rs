//! The planner process: a grasp per hypothesis (Sec. V-A1), and a policy that chooses the
//! action. The policies are plain functions of a validated belief view and the grasp history,
//! so they are tested without IPC; [`run`] is the thin IPC loop around them.

pub mod manipulation;
pub mod policy;

use jumble_types::belief::BeliefView;
use jumble_ipc::{self as ipc, IpcContext};
use jumble_types::messages::{HistoryEntry, PlanAction, WIRE_VERSION};
use jumble_types::services::{self, Deployment};
use jumble_ipc::StatsReporter;
use jumble_types::time::monotonic_ns;
use policy::{PlannerConfig, plan};
use std::time::{Duration, Instant};

pub struct PlannerArgs {
    pub deployment: Deployment,
    pub config: PlannerConfig,
}

pub fn run(args: PlannerArgs) -> anyhow::Result<()> {
    let PlannerArgs {
        deployment: d,
        config,
    } = args;
    let model = jumble_grasp::GraspModel::new(config.grasp.clone())?;
    let node = ipc::node(&d, "planner")?;
    let belief_sub = ipc::belief(&node, &d)?
        .subscriber_builder()
        .create()
        .ctx(|| "belief subscriber".into())?;
    let belief_listener = ipc::listener(&node, &d, services::BELIEF_PARTICLES)?;
    let history_sub = ipc::history(&node, &d)?
        .subscriber_builder()
        .create()
        .ctx(|| "history subscriber".into())?;
    let action_pub = ipc::action(&node, &d)?
        .publisher_builder()
        .create()
        .ctx(|| "action publisher".into())?;
    let action_notifier = ipc::notifier(&node, &d, services::PLAN_ACTION)?;
    let mut stats = StatsReporter::new(&node, &d, "planner")?;
    let mut history: Vec<HistoryEntry> = Vec::new();
    let mut history_episode = u32::MAX;
    let mut dropped = 0u64;

    while ipc::wait(&node, &belief_listener, Duration::from_millis(200)) {
        while let Some(sample) = history_sub.receive().ctx(|| "receive history".into())? {
            let h = *sample.user_header();
            let entries = sample.payload();
            if let Err(e) = h.validate(entries.len()) {
                tracing::warn!(error = %e, "dropped a malformed grasp history");
                continue;
            }
            if let Some(i) = entries.iter().position(|e| e.validate().is_err()) {
                tracing::warn!(entry = i, "dropped a grasp history with a malformed entry");
                continue;
            }
            history = entries.to_vec();
            history_episode = h.episode;
        }
        let mut newest = None;
        while let Some(sample) = belief_sub.receive().ctx(|| "receive belief".into())? {
            newest = Some(sample);
        }
        let Some(sample) = newest else { continue };
        let started = Instant::now();
        let view = match BeliefView::parse(sample.user_header(), sample.payload()) {
            Ok(v) => v,
            Err(e) => {
                dropped += 1;
                tracing::warn!(error = %e, dropped, "dropped a malformed belief");
                continue;
            }
        };
        let episode_history: &[HistoryEntry] = if history_episode == view.header.episode {
            &history
        } else {
            &[]
        };
        let deadline = started + Duration::from_secs_f64(config.budget_ms.max(0.0) / 1e3);
        let decision = plan(&view, episode_history, &model, &config, deadline);
        let elapsed_ms = started.elapsed().as_secs_f64() * 1e3;
        let missed = elapsed_ms > config.budget_ms;
        let action = PlanAction {
            version: WIRE_VERSION,
            kind: decision.kind,
            destination: decision.destination as u8,
            policy: config.policy as u8,
            deadline_missed: u8::from(missed),
            frame_id: view.header.frame_id,
            capture_ns: view.header.capture_ns,
            published_ns: monotonic_ns(),
            grasp: decision.grasp,
            success_probability: decision.success_probability.clamp(0.0, 1.0),
            expected_value: decision.expected_value,
            planning_ms: elapsed_ms as f32,
            solver_iterations: decision.iterations.min(u32::MAX as u64) as u32,
            hypothesis_mask: decision.hypothesis_mask,
            target_occlusion: decision.target_occlusion.clamp(0.0, 1.0),
            _pad: 0,
        };
        let frame_id = view.header.frame_id;
        drop(sample);
        action_pub.send_copy(action).ctx(|| "send action".into())?;
        action_notifier.notify().ctx(|| "notify action".into())?;
        if decision.kind == jumble_types::messages::ACTION_STOP {
            tracing::info!(frame = frame_id, reason = %decision.reason, "stop");
        } else {
            tracing::debug!(frame = frame_id, reason = %decision.reason, "planned");
        }
        if decision.solver_ms > 0.0 {
            stats.record_ns(
                frame_id,
                "solver",
                (decision.solver_ms * 1e6) as u64,
                config.budget_ms,
            );
        }
        stats.record(frame_id, "total", started, config.budget_ms);
        stats.flush(frame_id)?;
    }
    tracing::info!("planner shutting down");
    Ok(())
}
