//! The iceoryx2 services of jumble, opened the same way by every process: one node per process
//! with the deployment's file prefix, and one opener per service so that every process opens a
//! service with the same quality-of-service settings (iceoryx2 refuses to open a service with
//! incompatible settings). Every publish-subscribe service is one [`Topic`] constant below: its
//! name, payload, user header and quality of service in one place.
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
use std::borrow::Cow;
use std::fmt::Debug;
use std::marker::PhantomData;
use std::path::Path;
use std::time::Duration;

/// The iceoryx2 service variant used everywhere (inter-process, shared memory).
pub type Ipc = ipc::Service;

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
/// never share shared-memory segments, and the running user's own root for iceoryx2's records
/// ([`crate::access`]).
pub fn config(deployment: &Deployment) -> Result<iceoryx2::config::Config, IpcError> {
    let mut config = iceoryx2::config::Config::default();
    let prefix = deployment.iceoryx_prefix();
    config.global.prefix =
        iceoryx2::prelude::FileName::new(prefix.as_bytes()).ctx(|| format!("prefix {prefix:?}"))?;
    let root = crate::access::root_dir();
    let root = root.to_string_lossy();
    config.global.set_root_path(
        &iceoryx2::prelude::Path::new(root.as_bytes()).ctx(|| format!("root {root:?}"))?,
    );
    Ok(config)
}

/// The node of one process. Dead nodes of earlier crashed processes are cleaned up on creation
/// (iceoryx2's default), which is what lets a restarted process reopen its services.
pub fn node(deployment: &Deployment, process: &str) -> Result<Node<Ipc>, IpcError> {
    create_node(
        deployment,
        process,
        SignalHandlingMode::HandleTerminationRequests,
    )
}

/// A node for a process that handles SIGINT/SIGTERM itself (the launcher).
pub fn node_without_signal_handling(
    deployment: &Deployment,
    process: &str,
) -> Result<Node<Ipc>, IpcError> {
    create_node(deployment, process, SignalHandlingMode::Disabled)
}

fn create_node(
    deployment: &Deployment,
    process: &str,
    signals: SignalHandlingMode,
) -> Result<Node<Ipc>, IpcError> {
    crate::access::prepare_root()?;
    // Before the node: another user's segments are refused with their owner named.
    crate::access::secure_segments(deployment)?;
    let config = config(deployment)?;
    let name = NodeName::new(&format!("{}-{process}", deployment.name))
        .ctx(|| format!("node name for {process}"))?;
    let node = NodeBuilder::new()
        .name(&name)
        .config(&config)
        .signal_handling_mode(signals)
        .create::<Ipc>()
        .ctx(|| format!("create node {process}"))?;
    // After it: its management segment, created open to all, is closed.
    crate::access::secure_segments(deployment)?;
    Ok(node)
}

fn service_name(deployment: &Deployment, name: &str) -> Result<ServiceName, IpcError> {
    let full = deployment.service(name);
    ServiceName::new(&full).ctx(|| format!("service name {full:?}"))
}

/// Every service allows this many nodes (processes and tools) at once.
const MAX_NODES: usize = 16;

/// The quality of service of one publish-subscribe service. Every process opens a service with
/// the same values (iceoryx2 refuses incompatible ones), so they live here, in [`Topic`] rows.
#[derive(Clone, Copy, Debug)]
pub struct PubSub {
    /// Samples a subscriber buffers; with safe overflow the oldest is dropped when full.
    pub buffer: usize,
    /// Samples a subscriber may hold at once (iceoryx2's default when `None`).
    pub borrowed: Option<usize>,
    /// Samples a late subscriber receives on connecting.
    pub history: usize,
    pub subscribers: usize,
    /// Elements a publisher may loan in one slice (slice payloads).
    pub max_len: usize,
    /// Samples a publisher may have loaned at once (iceoryx2's default when `None`).
    pub loaned: Option<usize>,
}

/// One publish-subscribe service of jumble: its name, what one sample is (for logs and drop
/// counts), payload `P`, user header `H`, and its quality of service. The table of every
/// service is the constants below; [`Topic::open`] opens one.
pub struct Topic<P: ?Sized, H> {
    pub service: Cow<'static, str>,
    pub what: &'static str,
    pub qos: PubSub,
    /// Payload alignment when the payload is raw bytes holding typed sections.
    pub align: Option<usize>,
    types: PhantomData<fn(&P, &H)>,
}

impl<P: ?Sized, H> Topic<P, H> {
    const fn new(service: &'static str, what: &'static str, qos: PubSub) -> Topic<P, H> {
        Topic {
            service: Cow::Borrowed(service),
            what,
            qos,
            align: None,
            types: PhantomData,
        }
    }

    const fn aligned(mut self, align: usize) -> Topic<P, H> {
        self.align = Some(align);
        self
    }
}

impl<P: Debug + IceoryxSend + ?Sized, H: Debug + ZeroCopySend> Topic<P, H> {
    fn builder(
        &self,
        node: &Node<Ipc>,
        d: &Deployment,
    ) -> Result<PubSubBuilder<P, H, Ipc>, IpcError> {
        let q = self.qos;
        let mut builder = node
            .service_builder(&service_name(d, &self.service)?)
            .publish_subscribe::<P>()
            .user_header::<H>()
            .enable_safe_overflow(true)
            .subscriber_max_buffer_size(q.buffer)
            .history_size(q.history)
            .max_publishers(2)
            .max_subscribers(q.subscribers)
            .max_nodes(MAX_NODES);
        if let Some(n) = q.borrowed {
            builder = builder.subscriber_max_borrowed_samples(n);
        }
        if let Some(align) = self.align {
            let align = Alignment::new(align).ok_or_else(|| IpcError {
                context: format!("{} alignment", self.service),
                detail: "not a power of two".into(),
            })?;
            builder = builder.payload_alignment(align);
        }
        Ok(builder)
    }
}

/// Opening a [`Topic`], whether its payload is a slice or a fixed-size value.
pub trait OpenTopic {
    type Payload: Debug + IceoryxSend + ?Sized + 'static;
    type Header: Debug + ZeroCopySend;
    fn name(&self) -> &str;
    /// What one sample is, for logs and drop counts.
    fn what(&self) -> &'static str;
    /// Open (or create) the service.
    fn open(
        &self,
        node: &Node<Ipc>,
        d: &Deployment,
    ) -> Result<PubSubFactory<Ipc, Self::Payload, Self::Header>, IpcError>;
    /// A publisher with the topic's limits.
    fn publisher(
        &self,
        service: &PubSubFactory<Ipc, Self::Payload, Self::Header>,
    ) -> Result<Publisher<Ipc, Self::Payload, Self::Header>, IpcError>;
}

impl<P: Debug + ZeroCopySend + 'static, H: Debug + ZeroCopySend> OpenTopic for Topic<[P], H> {
    type Payload = [P];
    type Header = H;
    fn name(&self) -> &str {
        &self.service
    }
    fn what(&self) -> &'static str {
        self.what
    }
    fn open(
        &self,
        node: &Node<Ipc>,
        d: &Deployment,
    ) -> Result<PubSubFactory<Ipc, [P], H>, IpcError> {
        self.builder(node, d)?
            .open_or_create()
            .ctx(|| format!("open {}", self.service))
    }
    /// Slices of up to `qos.max_len` elements.
    fn publisher(
        &self,
        service: &PubSubFactory<Ipc, [P], H>,
    ) -> Result<Publisher<Ipc, [P], H>, IpcError> {
        let mut builder = service
            .publisher_builder()
            .initial_max_slice_len(self.qos.max_len);
        if let Some(n) = self.qos.loaned {
            builder = builder.max_loaned_samples(n);
        }
        builder
            .create()
            .ctx(|| format!("{} publisher", self.service))
    }
}

impl<P: Debug + IceoryxSend + ZeroCopySend + 'static, H: Debug + ZeroCopySend> OpenTopic
    for Topic<P, H>
{
    type Payload = P;
    type Header = H;
    fn name(&self) -> &str {
        &self.service
    }
    fn what(&self) -> &'static str {
        self.what
    }
    fn open(&self, node: &Node<Ipc>, d: &Deployment) -> Result<PubSubFactory<Ipc, P, H>, IpcError> {
        self.builder(node, d)?
            .open_or_create()
            .ctx(|| format!("open {}", self.service))
    }
    fn publisher(
        &self,
        service: &PubSubFactory<Ipc, P, H>,
    ) -> Result<Publisher<Ipc, P, H>, IpcError> {
        service
            .publisher_builder()
            .create()
            .ctx(|| format!("{} publisher", self.service))
    }
}

/// Newest-frame services: a subscriber keeps two and may hold both while working.
const FRAMES: PubSub = PubSub {
    buffer: 2,
    borrowed: Some(2),
    history: 1,
    subscribers: 8,
    max_len: MAX_CLOUD_POINTS,
    loaned: Some(2),
};
/// Small control messages: a few buffered, the last one replayed to a late subscriber.
const CONTROL: PubSub = PubSub {
    buffer: 4,
    borrowed: None,
    history: 1,
    subscribers: 8,
    max_len: 1,
    loaned: None,
};

/// `camera/points`: organized clouds of at most a 1280x1024 camera.
pub const CAMERA: Topic<[PointXYZRGB], CameraHeader> =
    Topic::new(services::CAMERA_POINTS, "camera frame", FRAMES);
/// `sim/labels`: the ground-truth instance label of every pixel (simulation only).
pub const LABELS: Topic<[u16], LabelHeader> = Topic::new(
    services::SIM_LABELS,
    "labels",
    PubSub {
        buffer: 4,
        loaned: None,
        ..FRAMES
    },
);
/// `belief/particles`: one belief message as bytes, its sections 16-byte aligned.
pub const BELIEF: Topic<[u8], BeliefHeader> = Topic::new(
    services::BELIEF_PARTICLES,
    "belief",
    PubSub {
        max_len: MAX_BELIEF_BYTES,
        ..FRAMES
    },
)
.aligned(SECTION_ALIGN);
/// `plan/action`: the planner's decision on one belief.
pub const ACTION: Topic<PlanAction, ()> = Topic::new(services::PLAN_ACTION, "action", CONTROL);
/// `control/history`: the grasp history of the current episode.
pub const HISTORY: Topic<[HistoryEntry], HistoryHeader> = Topic::new(
    services::CONTROL_HISTORY,
    "grasp history",
    PubSub {
        buffer: 8,
        max_len: MAX_HISTORY,
        ..CONTROL
    },
);
/// `sim/world`: the simulated world after every change (simulation only).
pub const WORLD: Topic<[WorldObject], WorldHeader> = Topic::new(
    services::SIM_WORLD,
    "world state",
    PubSub {
        buffer: 8,
        max_len: MAX_WORLD_OBJECTS,
        ..CONTROL
    },
);

/// `stats/<process>`: the stage timings of one process (one service per process, so a
/// function of the process name rather than a constant).
pub fn stats_topic(process: &str) -> Topic<[StageSample], StatsHeader> {
    Topic {
        service: Cow::Owned(services::stats_service(process)),
        ..Topic::new(
            "stats",
            "stats",
            PubSub {
                buffer: 64,
                borrowed: None,
                history: 0,
                subscribers: 4,
                max_len: MAX_STAGES_PER_MESSAGE,
                loaned: None,
            },
        )
    }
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

/// The wake-up event of a data service: its producer notifies it after each send, its
/// consumers listen to it.
pub struct EventService {
    factory: iceoryx2::service::port_factory::event::PortFactory<Ipc>,
    data_service: String,
}

/// The wake-up event of `data_service`.
pub fn event(
    node: &Node<Ipc>,
    d: &Deployment,
    data_service: &str,
) -> Result<EventService, IpcError> {
    let name = format!("{data_service}{}", services::EVENT_SUFFIX);
    let factory = node
        .service_builder(&service_name(d, &name)?)
        .event()
        .max_notifiers(8)
        .max_listeners(8)
        .max_nodes(MAX_NODES)
        .open_or_create()
        .ctx(|| format!("open event {name}"))?;
    Ok(EventService {
        factory,
        data_service: data_service.to_string(),
    })
}

impl EventService {
    /// The producer's port.
    pub fn notifier(&self) -> Result<Notifier<Ipc>, IpcError> {
        let port = self.factory.notifier_builder().create();
        port.ctx(|| format!("notifier of {}", self.data_service))
    }

    /// A consumer's port.
    pub fn listener(&self) -> Result<Listener<Ipc>, IpcError> {
        let port = self.factory.listener_builder().create();
        port.ctx(|| format!("listener of {}", self.data_service))
    }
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

/// Remove the files a deployment's processes left in `/dev/shm` and the iceoryx2 root (every
/// name with its prefix) once none of them runs any more; how many were removed. iceoryx2 keeps
/// a management segment per prefix after the last node is gone.
pub fn remove_leftover_files(d: &Deployment) -> usize {
    let mut removed = 0;
    let root = crate::access::root_dir();
    for dir in [Path::new(crate::access::SHM_DIR), root.as_path()] {
        for entry in deployment_entries(d, dir) {
            let p = entry.path();
            let ok = if p.is_dir() {
                std::fs::remove_dir_all(&p).is_ok()
            } else {
                std::fs::remove_file(&p).is_ok()
            };
            removed += usize::from(ok);
        }
    }
    removed
}

/// The entries of `dir` whose names carry the deployment's iceoryx2 prefix (none if `dir`
/// cannot be read).
fn deployment_entries(d: &Deployment, dir: &Path) -> impl Iterator<Item = std::fs::DirEntry> {
    let prefix = d.iceoryx_prefix();
    std::fs::read_dir(dir)
        .into_iter()
        .flatten()
        .flatten()
        .filter(move |entry| entry.file_name().to_string_lossy().starts_with(&prefix))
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

/// Everything a deployment whose processes have stopped left in shared memory: first its
/// unsized files (`remove_unsized_files`), then its dead nodes' resources
/// ([`cleanup_dead_nodes`], an error counted as none) and then its files
/// ([`remove_leftover_files`]); how many nodes were cleaned and files removed.
pub fn remove_stopped_deployment(deployment: &Deployment) -> (usize, usize) {
    let unsized_files = remove_unsized_files(deployment);
    let cleaned = cleanup_dead_nodes(deployment).unwrap_or(0);
    (cleaned, unsized_files + remove_leftover_files(deployment))
}

/// Removes the deployment's empty files in `/dev/shm`; how many. A process killed between
/// creating a shared-memory object and sizing it leaves a zero-byte file (a `.connection`, with
/// mode `--w-------`), and iceoryx2 0.10's cleanup of the dead node's ports waits without end
/// for such a file to be sized (`posix_shared_memory::Builder::open_impl` has no timeout for a
/// zero-size mapping): a restarted experiment was found in that wait in CI. Only for a
/// deployment none of whose processes runs: a live one may be between the two steps.
pub(crate) fn remove_unsized_files(d: &Deployment) -> usize {
    deployment_entries(d, Path::new(crate::access::SHM_DIR))
        .filter(|entry| entry.metadata().is_ok_and(|m| m.is_file() && m.len() == 0))
        .filter(|entry| std::fs::remove_file(entry.path()).is_ok())
        .count()
}

/// How many nodes of a deployment are alive and how many are dead (their process is gone, its
/// resources are still there); `jumble doctor` tells a running deployment from leftovers so.
pub fn node_census(deployment: &Deployment) -> Result<(usize, usize), IpcError> {
    let config = config(deployment)?;
    let (mut alive, mut dead) = (0usize, 0usize);
    Node::<Ipc>::list(&config, |state| {
        match state {
            NodeState::Alive(_) => alive += 1,
            NodeState::Dead(_) => dead += 1,
            // Another user's node, or one being created: count it as alive, never remove it.
            NodeState::Inaccessible(_) | NodeState::Undefined(_) => alive += 1,
        }
        CallbackProgression::Continue
    })
    .ctx(|| "list nodes".into())?;
    Ok((alive, dead))
}
