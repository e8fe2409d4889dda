//! The iceoryx2 services of jumble, opened the same way by every process: one node per process with the deployment's file
//! prefix, and one opener per service so that every process opens a service with the same
//! quality-of-service settings (iceoryx2 refuses to open a service with incompatible settings).
//!
//! Each data service has a companion event service (`<name>/event`): a producer notifies it
//! after sending, so consumers sleep in `Listener::timed_wait` instead of polling.

use jumble_types::belief::{BeliefHeader, MAX_BELIEF_BYTES, SECTION_ALIGN};
use jumble_types::geometry::PointXYZRGB;
use jumble_types::messages::{
    CameraHeader, EpisodeReply, EpisodeRequest, GraspCommand, GraspOutcome, HistoryEntry, HistoryHeader, LabelHeader,
    MAX_CLOUD_POINTS, MAX_HISTORY, MAX_STAGES_PER_MESSAGE, MAX_WORLD_OBJECTS, PlanAction,
    StageSample, StatsHeader, WorldHeader, WorldObject,
};
use jumble_types::services::{self, Deployment};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::*;
use std::fmt::Debug;
use std::time::Duration;

/// The iceoryx2 service variant used everywhere (inter-process, shared memory).
pub type Ipc = ipc::Service;

pub type CameraService = iceoryx2::service::port_factory::publish_subscribe::PortFactory<
    Ipc,
    [PointXYZRGB],
    CameraHeader,
>;
pub type LabelService =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, [u16], LabelHeader>;
pub type BeliefService =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, [u8], BeliefHeader>;
pub type ActionService =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, PlanAction, ()>;
pub type HistoryService = iceoryx2::service::port_factory::publish_subscribe::PortFactory<
    Ipc,
    [HistoryEntry],
    HistoryHeader,
>;
pub type WorldService = iceoryx2::service::port_factory::publish_subscribe::PortFactory<
    Ipc,
    [WorldObject],
    WorldHeader,
>;
pub type StatsService = iceoryx2::service::port_factory::publish_subscribe::PortFactory<
    Ipc,
    [StageSample],
    StatsHeader,
>;
pub type GraspService = iceoryx2::service::port_factory::request_response::PortFactory<
    Ipc,
    GraspCommand,
    (),
    GraspOutcome,
    (),
>;
pub type EpisodeService = iceoryx2::service::port_factory::request_response::PortFactory<
    Ipc,
    EpisodeRequest,
    (),
    EpisodeReply,
    (),
>;

/// An iceoryx2 failure, with what we were doing when it happened.
#[derive(Debug, thiserror::Error)]
#[error("iceoryx2: {context}: {detail}")]
pub struct IpcError {
    pub context: String,
    pub detail: String,
}

pub trait IpcContext<T> {
    fn ctx(self, context: impl FnOnce() -> String) -> Result<T, IpcError>;
}

impl<T, E: Debug> IpcContext<T> for Result<T, E> {
    fn ctx(self, context: impl FnOnce() -> String) -> Result<T, IpcError> {
        self.map_err(|e| IpcError {
            context: context(),
            detail: format!("{e:?}"),
        })
    }
}

/// The iceoryx2 configuration of a deployment: its own file prefix, so deployments (and tests)
/// never share shared-memory segments.
pub fn config(deployment: &Deployment) -> Result<iceoryx2::config::Config, IpcError> {
    let mut config = iceoryx2::config::Config::default();
    let prefix = deployment.iceoryx_prefix();
    config.global.prefix =
        iceoryx2::prelude::FileName::new(prefix.as_bytes()).ctx(|| format!("prefix {prefix:?}"))?;
    Ok(config)
}

/// The node of one process. Dead nodes of earlier crashed processes are cleaned up on creation
/// (iceoryx2's default), which is what lets a restarted process reopen its services.
pub fn node(deployment: &Deployment, process: &str) -> Result<Node<Ipc>, IpcError> {
    let config = config(deployment)?;
    let name = NodeName::new(&format!("{}-{process}", deployment.name))
        .ctx(|| format!("node name for {process}"))?;
    NodeBuilder::new()
        .name(&name)
        .config(&config)
        .create::<Ipc>()
        .ctx(|| format!("create node {process}"))
}

/// A node for a process that handles SIGINT/SIGTERM itself (the launcher).
pub fn node_without_signal_handling(
    deployment: &Deployment,
    process: &str,
) -> Result<Node<Ipc>, IpcError> {
    let config = config(deployment)?;
    let name = NodeName::new(&format!("{}-{process}", deployment.name))
        .ctx(|| format!("node name for {process}"))?;
    NodeBuilder::new()
        .name(&name)
        .config(&config)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Ipc>()
        .ctx(|| format!("create node {process}"))
}

fn service_name(deployment: &Deployment, name: &str) -> Result<ServiceName, IpcError> {
    let full = deployment.service(name);
    ServiceName::new(&full).ctx(|| format!("service name {full:?}"))
}

pub fn camera(node: &Node<Ipc>, d: &Deployment) -> Result<CameraService, IpcError> {
    node.service_builder(&service_name(d, services::CAMERA_POINTS)?)
        .publish_subscribe::<[PointXYZRGB]>()
        .user_header::<CameraHeader>()
        .enable_safe_overflow(true)
        .subscriber_max_buffer_size(2)
        .subscriber_max_borrowed_samples(2)
        .history_size(1)
        .max_publishers(2)
        .max_subscribers(8)
        .max_nodes(16)
        .open_or_create()
        .ctx(|| "open camera/points".into())
}

pub fn camera_publisher(
    service: &CameraService,
) -> Result<iceoryx2::port::publisher::Publisher<Ipc, [PointXYZRGB], CameraHeader>, IpcError> {
    service
        .publisher_builder()
        .initial_max_slice_len(MAX_CLOUD_POINTS)
        .max_loaned_samples(2)
        .create()
        .ctx(|| "camera publisher".into())
}

pub fn labels(node: &Node<Ipc>, d: &Deployment) -> Result<LabelService, IpcError> {
    node.service_builder(&service_name(d, services::SIM_LABELS)?)
        .publish_subscribe::<[u16]>()
        .user_header::<LabelHeader>()
        .enable_safe_overflow(true)
        .subscriber_max_buffer_size(4)
        .subscriber_max_borrowed_samples(2)
        .history_size(1)
        .max_publishers(2)
        .max_subscribers(8)
        .max_nodes(16)
        .open_or_create()
        .ctx(|| "open sim/labels".into())
}

pub fn labels_publisher(
    service: &LabelService,
) -> Result<iceoryx2::port::publisher::Publisher<Ipc, [u16], LabelHeader>, IpcError> {
    service
        .publisher_builder()
        .initial_max_slice_len(MAX_CLOUD_POINTS)
        .create()
        .ctx(|| "labels publisher".into())
}

pub fn belief(node: &Node<Ipc>, d: &Deployment) -> Result<BeliefService, IpcError> {
    let align = Alignment::new(SECTION_ALIGN).ok_or_else(|| IpcError {
        context: "belief alignment".into(),
        detail: "not a power of two".into(),
    })?;
    node.service_builder(&service_name(d, services::BELIEF_PARTICLES)?)
        .publish_subscribe::<[u8]>()
        .user_header::<BeliefHeader>()
        .payload_alignment(align)
        .enable_safe_overflow(true)
        .subscriber_max_buffer_size(2)
        .subscriber_max_borrowed_samples(2)
        .history_size(1)
        .max_publishers(2)
        .max_subscribers(8)
        .max_nodes(16)
        .open_or_create()
        .ctx(|| "open belief/particles".into())
}

pub fn belief_publisher(
    service: &BeliefService,
) -> Result<iceoryx2::port::publisher::Publisher<Ipc, [u8], BeliefHeader>, IpcError> {
    service
        .publisher_builder()
        .initial_max_slice_len(MAX_BELIEF_BYTES)
        .max_loaned_samples(2)
        .create()
        .ctx(|| "belief publisher".into())
}

pub fn action(node: &Node<Ipc>, d: &Deployment) -> Result<ActionService, IpcError> {
    node.service_builder(&service_name(d, services::PLAN_ACTION)?)
        .publish_subscribe::<PlanAction>()
        .enable_safe_overflow(true)
        .subscriber_max_buffer_size(4)
        .history_size(1)
        .max_publishers(2)
        .max_subscribers(8)
        .max_nodes(16)
        .open_or_create()
        .ctx(|| "open plan/action".into())
}

pub fn history(node: &Node<Ipc>, d: &Deployment) -> Result<HistoryService, IpcError> {
    node.service_builder(&service_name(d, services::CONTROL_HISTORY)?)
        .publish_subscribe::<[HistoryEntry]>()
        .user_header::<HistoryHeader>()
        .enable_safe_overflow(true)
        .subscriber_max_buffer_size(8)
        .history_size(1)
        .max_publishers(2)
        .max_subscribers(8)
        .max_nodes(16)
        .open_or_create()
        .ctx(|| "open control/history".into())
}

pub fn history_publisher(
    service: &HistoryService,
) -> Result<iceoryx2::port::publisher::Publisher<Ipc, [HistoryEntry], HistoryHeader>, IpcError> {
    service
        .publisher_builder()
        .initial_max_slice_len(MAX_HISTORY)
        .create()
        .ctx(|| "history publisher".into())
}

pub fn world(node: &Node<Ipc>, d: &Deployment) -> Result<WorldService, IpcError> {
    node.service_builder(&service_name(d, services::SIM_WORLD)?)
        .publish_subscribe::<[WorldObject]>()
        .user_header::<WorldHeader>()
        .enable_safe_overflow(true)
        .subscriber_max_buffer_size(8)
        .history_size(1)
        .max_publishers(2)
        .max_subscribers(8)
        .max_nodes(16)
        .open_or_create()
        .ctx(|| "open sim/world".into())
}

pub fn world_publisher(
    service: &WorldService,
) -> Result<iceoryx2::port::publisher::Publisher<Ipc, [WorldObject], WorldHeader>, IpcError> {
    service
        .publisher_builder()
        .initial_max_slice_len(MAX_WORLD_OBJECTS)
        .create()
        .ctx(|| "world publisher".into())
}

pub fn stats(node: &Node<Ipc>, d: &Deployment, process: &str) -> Result<StatsService, IpcError> {
    node.service_builder(&service_name(d, &services::stats_service(process))?)
        .publish_subscribe::<[StageSample]>()
        .user_header::<StatsHeader>()
        .enable_safe_overflow(true)
        .subscriber_max_buffer_size(64)
        .history_size(0)
        .max_publishers(2)
        .max_subscribers(4)
        .max_nodes(16)
        .open_or_create()
        .ctx(|| format!("open stats/{process}"))
}

pub fn stats_publisher(
    service: &StatsService,
) -> Result<iceoryx2::port::publisher::Publisher<Ipc, [StageSample], StatsHeader>, IpcError> {
    service
        .publisher_builder()
        .initial_max_slice_len(MAX_STAGES_PER_MESSAGE)
        .create()
        .ctx(|| "stats publisher".into())
}

pub fn grasp(node: &Node<Ipc>, d: &Deployment) -> Result<GraspService, IpcError> {
    node.service_builder(&service_name(d, services::ARM_GRASP)?)
        .request_response::<GraspCommand, GraspOutcome>()
        .max_active_requests_per_client(2)
        .max_response_buffer_size(2)
        .max_servers(1)
        .max_clients(4)
        .max_nodes(16)
        .open_or_create()
        .ctx(|| "open arm/grasp".into())
}

pub fn episode(node: &Node<Ipc>, d: &Deployment) -> Result<EpisodeService, IpcError> {
    node.service_builder(&service_name(d, services::SIM_EPISODE)?)
        .request_response::<EpisodeRequest, EpisodeReply>()
        .max_active_requests_per_client(2)
        .max_response_buffer_size(2)
        .max_servers(1)
        .max_clients(4)
        .max_nodes(16)
        .open_or_create()
        .ctx(|| "open sim/episode".into())
}

/// The wake-up event of a data service.
pub fn event(
    node: &Node<Ipc>,
    d: &Deployment,
    data_service: &str,
) -> Result<iceoryx2::service::port_factory::event::PortFactory<Ipc>, IpcError> {
    let name = format!("{data_service}{}", services::EVENT_SUFFIX);
    node.service_builder(&service_name(d, &name)?)
        .event()
        .max_notifiers(8)
        .max_listeners(8)
        .max_nodes(16)
        .open_or_create()
        .ctx(|| format!("open event {name}"))
}

pub fn notifier(
    node: &Node<Ipc>,
    d: &Deployment,
    data_service: &str,
) -> Result<Notifier<Ipc>, IpcError> {
    event(node, d, data_service)?
        .notifier_builder()
        .create()
        .ctx(|| format!("notifier of {data_service}"))
}

pub fn listener(
    node: &Node<Ipc>,
    d: &Deployment,
    data_service: &str,
) -> Result<Listener<Ipc>, IpcError> {
    event(node, d, data_service)?
        .listener_builder()
        .create()
        .ctx(|| format!("listener of {data_service}"))
}

/// Sleep until `listener` is notified or `timeout` passes; drains all pending notifications.
/// Returns false when the process was asked to terminate (SIGINT/SIGTERM).
pub fn wait(node: &Node<Ipc>, listener: &Listener<Ipc>, timeout: Duration) -> bool {
    if node.wait(Duration::ZERO).is_err() {
        return false;
    }
    // A failed wait (e.g. interrupted by a signal) is treated as a spurious wake-up.
    let _ = listener.timed_wait(|_| {}, timeout);
    node.wait(Duration::ZERO).is_ok()
}

/// Remove the shared-memory resources of a deployment's dead nodes (after a crash or `kill -9`).
pub fn cleanup_dead_nodes(deployment: &Deployment) -> Result<usize, IpcError> {
    let config = config(deployment)?;
    let mut cleaned = 0usize;
    Node::<Ipc>::list(&config, |state| {
        if let NodeState::Dead(dead) = state
            && dead.try_remove_stale_resources().is_ok()
        {
            cleaned += 1;
        }
        CallbackProgression::Continue
    })
    .ctx(|| "list nodes".into())?;
    Ok(cleaned)
}
