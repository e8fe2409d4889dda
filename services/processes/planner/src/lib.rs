//! The planner process: a grasp per hypothesis (Sec. V-A1), and a policy that chooses the
//! action. The policies are plain functions of a validated belief view and the grasp history,
//! so they are tested without IPC; [`run`] is the thin IPC loop around them.

pub mod colour;
#[cfg(test)]
mod fuzz;
pub mod manipulation;
pub mod policy;

use jumble_ipc::{self as ipc, Budget, IpcContext, LatestHistory, Process};
use jumble_types::belief::BeliefView;
use jumble_types::messages::{ACTION_STOP, PlanAction, WIRE_VERSION};
use jumble_types::services::Deployment;
use jumble_types::time::monotonic_ns;
use policy::{Decision, PlannerConfig, plan};
use std::time::{Duration, Instant};

pub struct PlannerArgs {
    pub deployment: Deployment,
    pub config: PlannerConfig,
}

/// The planner loop: for the newest valid belief, plan within `budget_ms` and publish the
/// action; returns when the process is asked to terminate.
pub fn run(args: PlannerArgs) -> anyhow::Result<()> {
    let PlannerArgs {
        deployment: d,
        config,
    } = args;
    let model = jumble_grasp::GraspModel::new(config.grasp.clone())?;
    let mut process = Process::open(&d, "planner")?;
    let beliefs = process.subscribe(&ipc::BELIEF)?;
    let mut history = LatestHistory::subscribe(&process)?;
    let actions = process.publish(&ipc::ACTION)?;

    while process.wait(&beliefs, Duration::from_millis(200)) {
        history.refresh(&mut process.drops)?;
        let Some(sample) = beliefs.take_newest()? else {
            continue;
        };
        let budget = Budget::start(config.budget_ms);
        let view = match BeliefView::parse(sample.user_header(), sample.payload()) {
            Ok(view) => view,
            Err(e) => {
                process.drops.record(beliefs.what(), e);
                continue;
            }
        };
        let parsed = Instant::now();
        let episode_history = history.for_episode(view.header.episode);
        let decision = plan(
            &view,
            episode_history,
            &model,
            &config,
            budget.deadline(0.0, 0.0),
        );
        let planned = Instant::now();
        let action = action_message(&decision, &config, &view, &budget);
        drop(sample);
        actions
            .publisher
            .send_copy(action)
            .ctx(|| "send action".into())?;
        actions.notify()?;
        let published = Instant::now();
        let frame_id = action.frame_id;
        if decision.kind == ACTION_STOP {
            tracing::info!(frame = frame_id, reason = %decision.reason, "stop");
        } else {
            tracing::debug!(frame = frame_id, reason = %decision.reason, "planned");
        }
        let stats = &mut process.stats;
        // The budget's parts: the belief's validation, the policy (the solver's share of it
        // below), the action's publication.
        for (stage, from, to) in [
            ("parse", budget.started, parsed),
            ("plan", parsed, planned),
            ("publish", planned, published),
        ] {
            stats.record_ns(frame_id, stage, (to - from).as_nanos() as u64, 0.0);
        }
        if decision.solver_ms > 0.0 {
            stats.record_ns(
                frame_id,
                "solver",
                (decision.solver_ms * 1e6) as u64,
                config.budget_ms,
            );
        }
        stats.record(frame_id, "total", budget.started, config.budget_ms);
        stats.flush(frame_id)?;
    }
    process.finish();
    Ok(())
}

/// The wire form of a decision about the belief `view`.
fn action_message(
    decision: &Decision,
    config: &PlannerConfig,
    view: &BeliefView,
    budget: &Budget,
) -> PlanAction {
    PlanAction {
        version: WIRE_VERSION,
        kind: decision.kind,
        destination: decision.destination as u8,
        policy: config.policy as u8,
        deadline_missed: u8::from(budget.missed()),
        frame_id: view.header.frame_id,
        capture_ns: view.header.capture_ns,
        published_ns: monotonic_ns(),
        grasp: decision.grasp,
        success_probability: decision.success_probability.clamp(0.0, 1.0),
        expected_value: decision.expected_value,
        planning_ms: budget.elapsed_ms() as f32,
        solver_iterations: decision.iterations.min(u32::MAX as u64) as u32,
        hypothesis_mask: decision.hypothesis_mask,
        target_occlusion: decision.target_occlusion.clamp(0.0, 1.0),
        _pad: 0,
    }
}
