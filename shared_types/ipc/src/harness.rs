//! The one process harness: what every jumble service does around its work.
//!
//! A service is a loop: sleep until an input's event fires, take the newest sample, validate it,
//! do the work under the stage's budget, publish, record the stage timings. The harness owns the
//! parts that are the same everywhere, so each service's `run` reads like its job:
//!
//! - [`Process`]: the node, the deployment, the stats reporter and the [`Drops`] counter.
//! - [`Input`]: a subscriber and the listener of its event service; [`Input::take_newest`]
//!   drains the buffer and keeps only the newest sample (a stage that fell behind skips the
//!   backlog), [`Input::checked`] drops and counts one that fails validation.
//! - [`Output`]: a publisher and the notifier of its event service.
//! - [`LatestHistory`]: the newest valid grasp history, per episode (sampler and planner).
//!
//! The rule for bad input is the same in every process: a sample that fails validation is
//! dropped and counted under its reason ([`Drops::record`]), never the end of the process.
//! Only an iceoryx2 failure (the shared memory itself is gone) ends the loop with an error, and
//! the supervisor restarts the process.

use crate::open::{self, Ipc, IpcContext, IpcError, OpenTopic};
use crate::stats::StatsReporter;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::sample::Sample;
use jumble_types::messages::{HistoryEntry, HistoryHeader};
use jumble_types::services::Deployment;
use std::collections::BTreeMap;
use std::fmt::{Debug, Display};
use std::time::{Duration, Instant};

/// Inputs a process dropped, counted by reason.
#[derive(Debug, Default)]
pub struct Drops {
    by_reason: BTreeMap<String, u64>,
}

impl Drops {
    /// Count one dropped `input` (e.g. "camera frame") and log why; returns how many inputs were
    /// dropped for this reason so far.
    pub fn record(&mut self, input: &str, why: impl Display) -> u64 {
        let why = why.to_string();
        let key = format!("{input}: {}", reason_class(&why));
        let count = self.by_reason.entry(key).or_insert(0);
        *count += 1;
        tracing::warn!(input, why = %why, dropped = *count, "dropped an input");
        *count
    }

    pub fn total(&self) -> u64 {
        self.by_reason.values().sum()
    }

    /// Count per reason class, e.g. `{"camera frame: wire version": 2}`.
    pub fn by_reason(&self) -> &BTreeMap<String, u64> {
        &self.by_reason
    }
}

/// The stable part of an error message (up to the first digit), so that "length 3, expected 4"
/// and "length 5, expected 4" count under one reason.
fn reason_class(why: &str) -> &str {
    let end = why.find(|c: char| c.is_ascii_digit()).unwrap_or(why.len());
    why[..end]
        .trim_end_matches([' ', ':', '#', '(', ','])
        .trim_end()
}

/// One jumble process on the bus.
pub struct Process {
    pub node: Node<Ipc>,
    pub deployment: Deployment,
    pub stats: StatsReporter,
    pub drops: Drops,
    name: &'static str,
}

impl Process {
    /// The node of process `name` (e.g. "sampler") and its `stats/<name>` reporter.
    pub fn open(deployment: &Deployment, name: &'static str) -> Result<Process, IpcError> {
        let node = open::node(deployment, name)?;
        let stats = StatsReporter::new(&node, deployment, name)?;
        Ok(Process {
            node,
            deployment: deployment.clone(),
            stats,
            drops: Drops::default(),
            name,
        })
    }

    /// Subscribe to `topic`, waking on its event.
    pub fn subscribe<T: OpenTopic>(&self, topic: &T) -> Result<TopicInput<T>, IpcError>
    where
        Subscriber<Ipc, T::Payload, T::Header>: Receive,
    {
        let subscriber = topic
            .open(&self.node, &self.deployment)?
            .subscriber_builder()
            .create()
            .ctx(|| format!("{} subscriber", topic.name()))?;
        Input::new(self, topic.name(), topic.what(), subscriber)
    }

    /// Publish on `topic`, notifying its event after each send.
    pub fn publish<T: OpenTopic>(
        &self,
        topic: &T,
    ) -> Result<Output<T::Payload, T::Header>, IpcError> {
        let publisher = topic.publisher(&topic.open(&self.node, &self.deployment)?)?;
        Output::new(self, topic.name(), topic.what(), publisher)
    }

    /// Sleep until `wake`'s event fires or `timeout` passes. False once the process was asked
    /// to terminate (SIGINT/SIGTERM): the loop ends.
    pub fn wait(&self, wake: &impl Wake, timeout: Duration) -> bool {
        open::wait(&self.node, wake.listener(), timeout)
    }

    /// The end of the loop: one line that says what was dropped, and a bound on the rest of the
    /// shutdown ([`SHUTDOWN_GRACE`]).
    pub fn finish(&self) {
        tracing::info!(
            process = self.name,
            dropped = self.drops.total(),
            reasons = ?self.drops.by_reason(),
            "shutting down"
        );
        arm_shutdown_watchdog(self.name, SHUTDOWN_GRACE);
    }
}

/// How long a process may take from the end of its loop to its exit. Dropping the iceoryx2 node
/// removes the resources of dead nodes, and iceoryx2 0.10 waits without end for a connection a
/// killed process created but never sized (a zero-byte file in `/dev/shm`): a planner orphaned
/// by a killed experiment was found in that wait 40 minutes later. Past the grace the process
/// exits without the rest of its cleanup; `jumble doctor --clean` (or the next start of the
/// deployment) removes what it left: on that planner's leftovers, once it was gone, the two
/// files at once.
pub const SHUTDOWN_GRACE: Duration = Duration::from_secs(10);

/// Starts (once per process) a thread that ends the process if it still runs `grace` after
/// this call, saying so on stderr (the process's log).
fn arm_shutdown_watchdog(name: &'static str, grace: Duration) {
    static ARMED: std::sync::Once = std::sync::Once::new();
    ARMED.call_once(|| {
        let spawned = std::thread::Builder::new()
            .name("shutdown-watchdog".into())
            .spawn(move || {
                std::thread::sleep(grace);
                eprintln!(
                    "{name}: still shutting down {grace:?} after the loop ended (the iceoryx2 \
                     cleanup of a dead node's resources can wait without end); exiting"
                );
                std::process::exit(0);
            });
        if let Err(e) = spawned {
            tracing::warn!(process = name, error = %e, "no shutdown watchdog: the exit is unbounded");
        }
    });
}

/// What a process sleeps on: an [`Input`]'s event, or a bare listener (a request-response
/// server's inbox).
pub trait Wake {
    fn listener(&self) -> &Listener<Ipc>;
}

impl Wake for Listener<Ipc> {
    fn listener(&self) -> &Listener<Ipc> {
        self
    }
}

impl<S> Wake for Input<S> {
    fn listener(&self) -> &Listener<Ipc> {
        &self.listener
    }
}

/// A subscriber whose samples can be received, sized payload or slice alike.
pub trait Receive {
    type Sample;
    fn receive_sample(&self) -> Result<Option<Self::Sample>, IpcError>;
}

impl<P, H> Receive for Subscriber<Ipc, P, H>
where
    P: IceoryxSend + Debug,
    H: Debug + ZeroCopySend,
{
    type Sample = Sample<Ipc, P, H>;
    fn receive_sample(&self) -> Result<Option<Self::Sample>, IpcError> {
        self.receive().ctx(|| "receive".into())
    }
}

impl<P, H> Receive for Subscriber<Ipc, [P], H>
where
    P: Debug + ZeroCopySend,
    H: Debug + ZeroCopySend,
{
    type Sample = Sample<Ipc, [P], H>;
    fn receive_sample(&self) -> Result<Option<Self::Sample>, IpcError> {
        self.receive().ctx(|| "receive".into())
    }
}

/// The [`Input`] of a topic's subscriber.
pub type TopicInput<T> =
    Input<Subscriber<Ipc, <T as OpenTopic>::Payload, <T as OpenTopic>::Header>>;

/// A subscription to a data service and the listener of its event service.
pub struct Input<S> {
    pub subscriber: S,
    listener: Listener<Ipc>,
    /// What one sample is, for logs and drop counts ("camera frame").
    what: &'static str,
}

impl<S: Receive> Input<S> {
    /// Subscribe to `data_service` (a name of `jumble_types::services`) through `subscriber`.
    pub fn new(
        process: &Process,
        data_service: &str,
        what: &'static str,
        subscriber: S,
    ) -> Result<Input<S>, IpcError> {
        let listener = open::event(&process.node, &process.deployment, data_service)?.listener()?;
        Ok(Input {
            subscriber,
            listener,
            what,
        })
    }

    /// Every pending sample, oldest first.
    pub fn drain(&self, mut each: impl FnMut(S::Sample)) -> Result<(), IpcError> {
        while let Some(sample) = self
            .subscriber
            .receive_sample()
            .ctx(|| format!("receive {}", self.what))?
        {
            each(sample);
        }
        Ok(())
    }

    /// The newest pending sample, not yet validated; older ones are skipped (only the newest
    /// matters). For payloads whose validation is also their parsing (a belief view borrows
    /// the sample): parse it, and [`Drops::record`] it under [`Input::what`] when that fails.
    pub fn take_newest(&self) -> Result<Option<S::Sample>, IpcError> {
        let mut newest = None;
        self.drain(|s| newest = Some(s))?;
        Ok(newest)
    }

    /// `sample` if it passes `validate`; otherwise dropped and counted.
    pub fn checked<E: Display>(
        &self,
        drops: &mut Drops,
        sample: S::Sample,
        validate: impl FnOnce(&S::Sample) -> Result<(), E>,
    ) -> Option<S::Sample> {
        match validate(&sample) {
            Ok(()) => Some(sample),
            Err(e) => {
                drops.record(self.what, e);
                None
            }
        }
    }

    pub fn what(&self) -> &'static str {
        self.what
    }
}

/// A publisher and the notifier of its event service: [`Output::notify`] after each send wakes
/// the consumers, which sleep in [`Process::wait`] instead of polling.
pub struct Output<P: IceoryxSend + Debug + ?Sized + 'static, H: Debug + ZeroCopySend> {
    pub publisher: Publisher<Ipc, P, H>,
    notifier: Notifier<Ipc>,
    what: &'static str,
}

impl<P: IceoryxSend + Debug + ?Sized + 'static, H: Debug + ZeroCopySend> Output<P, H> {
    pub fn new(
        process: &Process,
        data_service: &str,
        what: &'static str,
        publisher: Publisher<Ipc, P, H>,
    ) -> Result<Output<P, H>, IpcError> {
        let notifier = open::event(&process.node, &process.deployment, data_service)?.notifier()?;
        Ok(Output {
            publisher,
            notifier,
            what,
        })
    }

    /// Connect subscribers that appeared since the last send and give them the history (the
    /// last sample): a publisher that sends rarely calls this while idle, or a consumer that
    /// starts after its only send never sees it.
    pub fn deliver_history(&self) -> Result<(), IpcError> {
        use iceoryx2::port::update_connections::UpdateConnections;
        self.publisher
            .update_connections()
            .ctx(|| format!("connect the subscribers of {}", self.what))
    }

    /// Wake the consumers after a send.
    pub fn notify(&self) -> Result<(), IpcError> {
        self.notifier
            .notify()
            .map(|_| ())
            .ctx(|| format!("notify {}", self.what))
    }
}

/// The newest valid grasp history on `control/history`, and the episode it belongs to. The
/// sampler conditions its belief on it and the planner avoids repeating failed grasps; both use
/// it only for frames of the same episode.
pub struct LatestHistory {
    input: Input<Subscriber<Ipc, [HistoryEntry], HistoryHeader>>,
    entries: Vec<HistoryEntry>,
    episode: Option<u32>,
}

impl LatestHistory {
    pub fn subscribe(process: &Process) -> Result<LatestHistory, IpcError> {
        Ok(LatestHistory {
            input: process.subscribe(&open::HISTORY)?,
            entries: Vec::new(),
            episode: None,
        })
    }

    /// Take every pending history; keep the newest valid one, drop and count the others. Each
    /// sample is released before the next is received (a subscriber may borrow only a few).
    pub fn refresh(&mut self, drops: &mut Drops) -> Result<(), IpcError> {
        let LatestHistory {
            input,
            entries,
            episode,
        } = self;
        input.drain(|sample| {
            if let Some(sample) = input.checked(drops, sample, validate_history) {
                entries.clear();
                entries.extend_from_slice(sample.payload());
                *episode = Some(sample.user_header().episode);
            }
        })
    }

    /// The history of `episode`; empty when the newest history is of another episode.
    pub fn for_episode(&self, episode: u32) -> &[HistoryEntry] {
        if self.episode == Some(episode) {
            &self.entries
        } else {
            &[]
        }
    }

    /// Waits, up to `timeout`, until the history of `episode` records at least `steps` grasps;
    /// `false` when it does not by then (or the process is asked to stop). The world after
    /// grasp k can reach a consumer a moment before control's history that records grasp k:
    /// conditioning that frame on the older history would forget the grasp.
    pub fn await_steps(
        &mut self,
        process: &mut Process,
        episode: u32,
        steps: usize,
        timeout: Duration,
    ) -> Result<bool, IpcError> {
        let started = Instant::now();
        loop {
            self.refresh(&mut process.drops)?;
            if self.for_episode(episode).len() >= steps {
                return Ok(true);
            }
            let left = timeout.saturating_sub(started.elapsed());
            if left.is_zero() || !process.wait(self, left) {
                return Ok(false);
            }
        }
    }
}

impl Wake for LatestHistory {
    fn listener(&self) -> &Listener<Ipc> {
        self.input.listener()
    }
}

fn validate_history(
    sample: &Sample<Ipc, [HistoryEntry], HistoryHeader>,
) -> Result<(), jumble_types::WireError> {
    let entries = sample.payload();
    sample.user_header().validate(entries.len())?;
    entries.iter().try_for_each(|e| e.validate())
}

/// The clock of one unit of work (a frame, a belief, an action) against its budget.
#[derive(Clone, Copy, Debug)]
pub struct Budget {
    pub started: Instant,
    pub budget_ms: f64,
}

impl Budget {
    pub fn start(budget_ms: f64) -> Budget {
        Budget {
            started: Instant::now(),
            budget_ms,
        }
    }

    /// The instant by which the work must be done, keeping `reserve_ms` of the budget for
    /// what follows it (writing and publishing the answer); at least `floor_ms` from the start.
    pub fn deadline(&self, reserve_ms: f64, floor_ms: f64) -> Instant {
        let ms = (self.budget_ms - reserve_ms).max(floor_ms).max(0.0);
        self.started + Duration::from_secs_f64(ms / 1e3)
    }

    pub fn elapsed_ms(&self) -> f64 {
        self.started.elapsed().as_secs_f64() * 1e3
    }

    pub fn missed(&self) -> bool {
        self.elapsed_ms() > self.budget_ms
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reason_classes_ignore_the_numbers() {
        assert_eq!(
            reason_class("camera/points payload: length 3, expected 4"),
            "camera/points payload: length"
        );
        assert_eq!(
            reason_class("wire version 7 (this build speaks 1)"),
            "wire version"
        );
        assert_eq!(reason_class("no valid return"), "no valid return");
    }

    #[test]
    fn drops_are_counted_per_reason() {
        let mut drops = Drops::default();
        assert_eq!(
            drops.record("camera frame", "wire version 7 (this build speaks 1)"),
            1
        );
        assert_eq!(
            drops.record("camera frame", "wire version 9 (this build speaks 1)"),
            2
        );
        assert_eq!(drops.record("belief", "section `points`: out of bounds"), 1);
        assert_eq!(drops.total(), 3);
        assert_eq!(drops.by_reason()["camera frame: wire version"], 2);
    }

    #[test]
    fn a_budget_keeps_its_reserve_and_floor() {
        let b = Budget::start(100.0);
        let d = b.deadline(10.0, 1.0) - b.started;
        assert_eq!(d, Duration::from_millis(90));
        let tight = Budget::start(5.0);
        assert_eq!(
            tight.deadline(10.0, 1.0) - tight.started,
            Duration::from_millis(1)
        );
        assert!(!b.missed());
    }
}

/// The harness on real shared memory: each test has its own deployment (own iceoryx2 prefix).
#[cfg(test)]
mod ipc_tests {
    use super::*;
    use jumble_types::messages::{PlanAction, WIRE_VERSION};

    fn deployment(test: &str) -> Deployment {
        Deployment::new(format!("h{}{test}", std::process::id())).unwrap()
    }

    /// Removes the deployment's files when dropped: declared right after the deployment, it is
    /// dropped after every process of the test.
    struct Leftovers(Deployment);

    impl Drop for Leftovers {
        fn drop(&mut self) {
            crate::remove_leftover_files(&self.0);
        }
    }

    fn action(frame_id: u64, version: u32) -> PlanAction {
        PlanAction {
            version,
            frame_id,
            ..bytemuck::Zeroable::zeroed()
        }
    }

    #[test]
    fn a_stopped_deployments_unsized_files_go_first_and_only_its_own() {
        let d = deployment("unsized");
        let other = deployment("unsized2");
        let _leftovers = (Leftovers(d.clone()), Leftovers(other.clone()));
        let shm = std::path::Path::new(crate::access::SHM_DIR);
        let file = |d: &Deployment, name: &str, bytes: &[u8]| {
            let path = shm.join(format!("{}{name}", d.iceoryx_prefix()));
            std::fs::write(&path, bytes).unwrap();
            path
        };
        let empty = file(&d, "x_1.connection", b"");
        let sized = file(&d, "x_2.connection", b"sized");
        let others = file(&other, "x_3.connection", b"");
        assert_eq!(crate::remove_unsized_files(&d), 1);
        assert!(!empty.exists(), "the zero-byte file is removed");
        assert!(
            sized.exists() && others.exists(),
            "a sized file and another deployment's stay"
        );
        // The whole clean-up of the stopped deployment takes the rest.
        let (_, removed) = crate::remove_stopped_deployment(&d);
        assert_eq!(removed, 1);
        assert!(!sized.exists());
        assert!(others.exists(), "another deployment's file stays");
    }

    #[test]
    fn the_newest_valid_sample_is_taken_and_a_bad_one_is_dropped_and_counted() {
        let d = deployment("newest");
        let _leftovers = Leftovers(d.clone());
        let mut consumer = Process::open(&d, "consumer").unwrap();
        let producer = Process::open(&d, "producer").unwrap();
        let input = consumer.subscribe(&open::ACTION).unwrap();
        let out = producer.publish(&open::ACTION).unwrap();
        let send = |frames: &[u64], version: u32| {
            for &frame in frames {
                out.publisher.send_copy(action(frame, version)).unwrap();
            }
            out.notify().unwrap();
        };
        let newest_frame = |consumer: &mut Process| {
            let newest = input.take_newest().unwrap()?;
            input
                .checked(&mut consumer.drops, newest, |s| s.payload().validate())
                .map(|s| s.payload().frame_id)
        };

        send(&[1, 2, 3], WIRE_VERSION);
        assert!(consumer.wait(&input, Duration::from_secs(1)));
        assert_eq!(
            newest_frame(&mut consumer),
            Some(3),
            "older samples are skipped"
        );
        assert_eq!(consumer.drops.total(), 0);

        send(&[4], WIRE_VERSION + 1);
        assert_eq!(newest_frame(&mut consumer), None);
        assert_eq!(consumer.drops.total(), 1);
        assert_eq!(
            consumer.drops.by_reason().keys().next().unwrap(),
            "action: wire version"
        );

        // Nothing pending: no sample, nothing counted.
        assert_eq!(newest_frame(&mut consumer), None);
        assert_eq!(consumer.drops.total(), 1);
    }

    /// A consumer that subscribes after the producer's only send gets that sample once the
    /// producer delivers its history (as the hardware does while idle), and not before.
    #[test]
    fn a_late_subscriber_gets_the_last_sample_once_the_history_is_delivered() {
        let d = deployment("late");
        let _leftovers = Leftovers(d.clone());
        let producer = Process::open(&d, "producer").unwrap();
        let out = producer.publish(&open::ACTION).unwrap();
        out.publisher.send_copy(action(5, WIRE_VERSION)).unwrap();
        let consumer = Process::open(&d, "consumer").unwrap();
        let input = consumer.subscribe(&open::ACTION).unwrap();
        assert!(input.take_newest().unwrap().is_none(), "not connected yet");
        out.deliver_history().unwrap();
        let newest = input.take_newest().unwrap().expect("the history arrived");
        assert_eq!(newest.payload().frame_id, 5);
    }

    #[test]
    fn a_malformed_history_is_dropped_and_the_last_good_one_kept() {
        let d = deployment("history");
        let _leftovers = Leftovers(d.clone());
        let mut consumer = Process::open(&d, "consumer").unwrap();
        let producer = Process::open(&d, "producer").unwrap();
        let mut history = LatestHistory::subscribe(&consumer).unwrap();
        let publisher = open::HISTORY
            .publisher(&open::HISTORY.open(&producer.node, &d).unwrap())
            .unwrap();
        let send = |header: HistoryHeader, entries: &[HistoryEntry]| {
            let mut sample = publisher.loan_slice_uninit(entries.len()).unwrap();
            *sample.user_header_mut() = header;
            sample.write_from_slice(entries).send().unwrap();
        };
        let good = HistoryHeader {
            version: WIRE_VERSION,
            episode: 7,
            ..bytemuck::Zeroable::zeroed()
        };
        let entry = HistoryEntry {
            command_id: 3,
            step: 0,
            episode: 7,
            ..bytemuck::Zeroable::zeroed()
        };
        send(good, &[entry]);
        history.refresh(&mut consumer.drops).unwrap();
        assert_eq!(history.for_episode(7).len(), 1);
        assert!(
            history.for_episode(6).is_empty(),
            "another episode's history is not used"
        );
        assert_eq!(consumer.drops.total(), 0);
        // A non-finite reward: dropped, the episode-7 history stays.
        send(
            HistoryHeader {
                episode: 8,
                cumulative_reward: f32::NAN,
                ..good
            },
            &[],
        );
        history.refresh(&mut consumer.drops).unwrap();
        assert_eq!(consumer.drops.total(), 1);
        assert_eq!(history.for_episode(7).len(), 1);
        assert!(history.for_episode(8).is_empty());
        // A full buffer of histories (more than a subscriber may borrow at once): all taken,
        // the newest kept.
        for episode in 10..18 {
            send(HistoryHeader { episode, ..good }, &[]);
        }
        history.refresh(&mut consumer.drops).unwrap();
        assert_eq!(consumer.drops.total(), 1);
        assert!(history.for_episode(7).is_empty());
        assert_eq!(history.episode, Some(17));
    }
}
