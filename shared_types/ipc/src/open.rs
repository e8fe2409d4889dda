//! The iceoryx2 services of jumble, opened the same way by every process: one node per process
//! with the deployment's file prefix, and one opener per service so that every process opens a
//! service with the same quality-of-service settings (iceoryx2 refuses to open a service with
//! incompatible settings). The settings of every publish-subscribe service are one table below
//! ([`PubSub`] constants), next to the opener that uses them.
//!
//! Each data service has a companion event service (`<name>/event`): a producer notifies it
//! after sending, so consumers sleep in `Listener::timed_wait` instead of polling.

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::prelude::*;
use iceoryx2::service::builder::publish_subscribe::Builder as PubSubBuilder;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;
use iceoryx2::service::port_factory::request_response::PortFactory as RequestResponseFactory;
use jumble_types::belief::{BeliefHeader, MAX_BELIEF_BYTES, SECTION_ALIGN};
use jumble_types::geometry::PointXYZRGB;
use jumble_types::messages::{
    CameraHeader, EpisodeReply, EpisodeRequest, GraspCommand, GraspOutcome, HistoryEntry,
    HistoryHeader, LabelHeader, MAX_CLOUD_POINTS, MAX_HISTORY, MAX_STAGES_PER_MESSAGE,
    MAX_WORLD_OBJECTS, PlanAction, StageSample, StatsHeader, WorldHeader, WorldObject,
};
use jumble_types::services::{self, Deployment};
use std::fmt::Debug;
use std::time::Duration;

/// The iceoryx2 service variant used everywhere (inter-process, shared memory).
pub type Ipc = ipc::Service;

pub type CameraService = PubSubFactory<Ipc, [PointXYZRGB], CameraHeader>;
pub type LabelService = PubSubFactory<Ipc, [u16], LabelHeader>;
pub type BeliefService = PubSubFactory<Ipc, [u8], BeliefHeader>;
pub type ActionService = PubSubFactory<Ipc, PlanAction, ()>;
pub type HistoryService = PubSubFactory<Ipc, [HistoryEntry], HistoryHeader>;
pub type WorldService = PubSubFactory<Ipc, [WorldObject], WorldHeader>;
pub type StatsService = PubSubFactory<Ipc, [StageSample], StatsHeader>;
pub type GraspService = RequestResponseFactory<Ipc, GraspCommand, (), GraspOutcome, ()>;
pub type EpisodeService = RequestResponseFactory<Ipc, EpisodeRequest, (), EpisodeReply, ()>;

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

/// Every service allows this many nodes (processes and tools) at once.
const MAX_NODES: usize = 16;

/// The quality of service of one publish-subscribe service. Every process opens a service with
/// the same values (iceoryx2 refuses incompatible ones), so they live here, one row a service.
#[derive(Clone, Copy)]
struct PubSub {
    /// Samples a subscriber buffers; with safe overflow the oldest is dropped when full.
    buffer: usize,
    /// Samples a subscriber may hold at once (iceoryx2's default when `None`).
    borrowed: Option<usize>,
    /// Samples a late subscriber receives on connecting.
    history: usize,
    subscribers: usize,
}

impl PubSub {
    fn apply<P: Debug + IceoryxSend + ?Sized, H: Debug + ZeroCopySend>(
        self,
        builder: PubSubBuilder<P, H, Ipc>,
    ) -> PubSubBuilder<P, H, Ipc> {
        let builder = builder
            .enable_safe_overflow(true)
            .subscriber_max_buffer_size(self.buffer)
            .history_size(self.history)
            .max_publishers(2)
            .max_subscribers(self.subscribers)
            .max_nodes(MAX_NODES);
        match self.borrowed {
            Some(n) => builder.subscriber_max_borrowed_samples(n),
            None => builder,
        }
    }
}

const CAMERA_QOS: PubSub = PubSub {
    buffer: 2,
    borrowed: Some(2),
    history: 1,
    subscribers: 8,
};
const LABELS_QOS: PubSub = PubSub {
    buffer: 4,
    ..CAMERA_QOS
};
const BELIEF_QOS: PubSub = CAMERA_QOS;
const ACTION_QOS: PubSub = PubSub {
    buffer: 4,
    borrowed: None,
    history: 1,
    subscribers: 8,
};
const HISTORY_QOS: PubSub = PubSub {
    buffer: 8,
    ..ACTION_QOS
};
const WORLD_QOS: PubSub = HISTORY_QOS;
const STATS_QOS: PubSub = PubSub {
    buffer: 64,
    borrowed: None,
    history: 0,
    subscribers: 4,
};

/// The builder of publish-subscribe service `name` with payload `P`, user header `H` and the
/// service's quality of service.
fn pub_sub<P: Debug + IceoryxSend + ?Sized, H: Debug + ZeroCopySend>(
    node: &Node<Ipc>,
    d: &Deployment,
    name: &str,
    qos: PubSub,
) -> Result<PubSubBuilder<P, H, Ipc>, IpcError> {
    let builder = node
        .service_builder(&service_name(d, name)?)
        .publish_subscribe::<P>()
        .user_header::<H>();
    Ok(qos.apply(builder))
}

/// A publisher of slices up to `max_len` elements, with at most `loaned` samples out at once
/// (iceoryx2's default when `None`).
fn slice_publisher<P: Debug + ZeroCopySend, H: Debug + ZeroCopySend>(
    service: &PubSubFactory<Ipc, [P], H>,
    max_len: usize,
    loaned: Option<usize>,
    what: &str,
) -> Result<Publisher<Ipc, [P], H>, IpcError> {
    let builder = service.publisher_builder().initial_max_slice_len(max_len);
    let builder = match loaned {
        Some(n) => builder.max_loaned_samples(n),
        None => builder,
    };
    builder.create().ctx(|| format!("{what} publisher"))
}

/// `camera/points`: organized clouds of at most a 1280x1024 camera.
pub fn camera(node: &Node<Ipc>, d: &Deployment) -> Result<CameraService, IpcError> {
    pub_sub::<[PointXYZRGB], CameraHeader>(node, d, services::CAMERA_POINTS, CAMERA_QOS)?
        .open_or_create()
        .ctx(|| "open camera/points".into())
}

pub fn camera_publisher(
    service: &CameraService,
) -> Result<Publisher<Ipc, [PointXYZRGB], CameraHeader>, IpcError> {
    slice_publisher(service, MAX_CLOUD_POINTS, Some(2), "camera")
}

/// `sim/labels`: the ground-truth instance label of every pixel (simulation only).
pub fn labels(node: &Node<Ipc>, d: &Deployment) -> Result<LabelService, IpcError> {
    pub_sub::<[u16], LabelHeader>(node, d, services::SIM_LABELS, LABELS_QOS)?
        .open_or_create()
        .ctx(|| "open sim/labels".into())
}

pub fn labels_publisher(
    service: &LabelService,
) -> Result<Publisher<Ipc, [u16], LabelHeader>, IpcError> {
    slice_publisher(service, MAX_CLOUD_POINTS, None, "labels")
}

/// `belief/particles`: one belief message as bytes, its sections 16-byte aligned.
pub fn belief(node: &Node<Ipc>, d: &Deployment) -> Result<BeliefService, IpcError> {
    let align = Alignment::new(SECTION_ALIGN).ok_or_else(|| IpcError {
        context: "belief alignment".into(),
        detail: "not a power of two".into(),
    })?;
    pub_sub::<[u8], BeliefHeader>(node, d, services::BELIEF_PARTICLES, BELIEF_QOS)?
        .payload_alignment(align)
        .open_or_create()
        .ctx(|| "open belief/particles".into())
}

pub fn belief_publisher(
    service: &BeliefService,
) -> Result<Publisher<Ipc, [u8], BeliefHeader>, IpcError> {
    slice_publisher(service, MAX_BELIEF_BYTES, Some(2), "belief")
}

/// `plan/action`: the planner's decision on one belief.
pub fn action(node: &Node<Ipc>, d: &Deployment) -> Result<ActionService, IpcError> {
    pub_sub::<PlanAction, ()>(node, d, services::PLAN_ACTION, ACTION_QOS)?
        .open_or_create()
        .ctx(|| "open plan/action".into())
}

/// `control/history`: the grasp history of the current episode.
pub fn history(node: &Node<Ipc>, d: &Deployment) -> Result<HistoryService, IpcError> {
    pub_sub::<[HistoryEntry], HistoryHeader>(node, d, services::CONTROL_HISTORY, HISTORY_QOS)?
        .open_or_create()
        .ctx(|| "open control/history".into())
}

pub fn history_publisher(
    service: &HistoryService,
) -> Result<Publisher<Ipc, [HistoryEntry], HistoryHeader>, IpcError> {
    slice_publisher(service, MAX_HISTORY, None, "history")
}

/// `sim/world`: the simulated world after every change (simulation only).
pub fn world(node: &Node<Ipc>, d: &Deployment) -> Result<WorldService, IpcError> {
    pub_sub::<[WorldObject], WorldHeader>(node, d, services::SIM_WORLD, WORLD_QOS)?
        .open_or_create()
        .ctx(|| "open sim/world".into())
}

pub fn world_publisher(
    service: &WorldService,
) -> Result<Publisher<Ipc, [WorldObject], WorldHeader>, IpcError> {
    slice_publisher(service, MAX_WORLD_OBJECTS, None, "world")
}

/// `stats/<process>`: the stage timings of one process.
pub fn stats(node: &Node<Ipc>, d: &Deployment, process: &str) -> Result<StatsService, IpcError> {
    let name = services::stats_service(process);
    pub_sub::<[StageSample], StatsHeader>(node, d, &name, STATS_QOS)?
        .open_or_create()
        .ctx(|| format!("open stats/{process}"))
}

pub fn action_publisher(
    service: &ActionService,
) -> Result<Publisher<Ipc, PlanAction, ()>, IpcError> {
    service
        .publisher_builder()
        .create()
        .ctx(|| "action publisher".into())
}

pub fn stats_publisher(
    service: &StatsService,
) -> Result<Publisher<Ipc, [StageSample], StatsHeader>, IpcError> {
    slice_publisher(service, MAX_STAGES_PER_MESSAGE, None, "stats")
}

/// A request-response service with one server and a short queue: a command is answered
/// before the next one is sent.
fn request_response<Req: Debug + IceoryxSend, Resp: Debug + IceoryxSend>(
    node: &Node<Ipc>,
    d: &Deployment,
    name: &str,
) -> Result<RequestResponseFactory<Ipc, Req, (), Resp, ()>, IpcError> {
    node.service_builder(&service_name(d, name)?)
        .request_response::<Req, Resp>()
        .max_active_requests_per_client(2)
        .max_response_buffer_size(2)
        .max_servers(1)
        .max_clients(4)
        .max_nodes(MAX_NODES)
        .open_or_create()
        .ctx(|| format!("open {name}"))
}

/// `arm/grasp`: one grasp command, one outcome.
pub fn grasp(node: &Node<Ipc>, d: &Deployment) -> Result<GraspService, IpcError> {
    request_response(node, d, services::ARM_GRASP)
}

/// `sim/episode`: the launcher asks the simulated world for a new episode.
pub fn episode(node: &Node<Ipc>, d: &Deployment) -> Result<EpisodeService, IpcError> {
    request_response(node, d, services::SIM_EPISODE)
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
        .max_nodes(MAX_NODES)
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
