//! The iceoryx2 side: zero-copy slices out, an 8-byte acknowledgement back.

use std::fmt::Debug;
use std::time::{Duration, Instant};

use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;

use super::spin::spin_until;
use super::{
    Bench, BenchError, EchoSpec, IpcLatency, Peer, READY, STOP, Transport, ack_word, payload_byte,
};

fn iox_error<E: Debug>(context: &'static str) -> impl FnOnce(E) -> BenchError {
    move |err| BenchError::Iceoryx(format!("{context}: {err:?}"))
}

/// An iceoryx2 node under the run's private root and file prefix. It also catches SIGINT and
/// SIGTERM for the whole run, so an interrupted benchmark still cleans up.
pub(super) struct Session {
    node: Node<ipc::Service>,
    config: Config,
}

impl Session {
    pub(super) fn create(spec: &EchoSpec) -> Result<Self, BenchError> {
        let mut config = Config::default();
        config.global.prefix = FileName::new(spec.iox_prefix.as_bytes())
            .map_err(iox_error("invalid iceoryx2 file prefix"))?;
        let mut root = spec.iox_root.as_os_str().as_encoded_bytes().to_vec();
        if root.last() != Some(&b'/') {
            root.push(b'/');
        }
        config
            .global
            .set_root_path(&Path::new(&root).map_err(iox_error("invalid iceoryx2 root path"))?);
        let node = NodeBuilder::new()
            .config(&config)
            .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
            .create::<ipc::Service>()
            .map_err(iox_error("cannot create a node"))?;
        Ok(Self { node, config })
    }

    /// An error if SIGINT or SIGTERM arrived.
    pub(super) fn check_termination(&self) -> Result<(), BenchError> {
        self.node
            .wait(Duration::ZERO)
            .map_err(|_| BenchError::Interrupted)
    }

    /// Removes what dead nodes of this run (a killed peer) left in shared memory. Only this
    /// run's nodes are visible: the root directory is private to it.
    pub(super) fn remove_stale_resources(&self) {
        let _ = Node::<ipc::Service>::list(&self.config, |state| {
            if let NodeState::Dead(view) = state {
                // Best effort: a failure leaves files that the next iceoryx2 cleanup removes.
                let _ = view.try_remove_stale_resources();
            }
            CallbackProgression::Continue
        });
    }

    /// Ends the run's iceoryx2 domain: drops the node and removes the domain's global
    /// management segment, which iceoryx2 keeps on purpose for later nodes of the same
    /// domain. This domain (prefix and root) is private to the run, and the peers are gone.
    pub(super) fn close(self) {
        let Session { node, config } = self;
        drop(node);
        // SAFETY: no other process uses this run's private iceoryx2 domain any more: its
        // prefix contains our pid and a random suffix, and the peers have exited and been
        // reaped (`Peer::finish` or `Peer::drop`) before the run ends.
        let _ = unsafe { iceoryx2::testing::remove_global_mgmt_segment::<ipc::Service>(&config) };
    }

    fn service_name(spec: &EchoSpec, channel: &str) -> Result<ServiceName, BenchError> {
        ServiceName::new(&format!("{}/{channel}", spec.service_base))
            .map_err(iox_error("invalid service name"))
    }

    /// The services of one run, created by the benchmark and opened by the peer: the ping
    /// slices with the sequence number in the user header, and the acknowledgements. One
    /// message is in flight at a time, so a single buffer slot per subscriber suffices and
    /// keeps the preallocated shared memory to three chunks.
    fn services(
        &self,
        spec: &EchoSpec,
        create: bool,
    ) -> Result<(PingService, PongService), BenchError> {
        let ping = self
            .node
            .service_builder(&Self::service_name(spec, "ping")?)
            .publish_subscribe::<[u8]>()
            .user_header::<u64>();
        let pong = self
            .node
            .service_builder(&Self::service_name(spec, "pong")?)
            .publish_subscribe::<u64>();
        if create {
            let ping = one_in_flight(ping)
                .create()
                .map_err(iox_error("cannot create the ping service"))?;
            let pong = one_in_flight(pong)
                .create()
                .map_err(iox_error("cannot create the pong service"))?;
            Ok((ping, pong))
        } else {
            let ping = ping
                .open()
                .map_err(iox_error("cannot open the ping service"))?;
            let pong = pong
                .open()
                .map_err(iox_error("cannot open the pong service"))?;
            Ok((ping, pong))
        }
    }
}

/// The quality of service of both channels: one publisher, one subscriber with a single
/// buffer slot, no history.
fn one_in_flight<P, H>(
    builder: iceoryx2::service::builder::publish_subscribe::Builder<P, H, ipc::Service>,
) -> iceoryx2::service::builder::publish_subscribe::Builder<P, H, ipc::Service>
where
    P: Debug + IceoryxSend + ?Sized,
    H: Debug + ZeroCopySend,
{
    builder
        .max_publishers(1)
        .max_subscribers(1)
        .history_size(0)
        .subscriber_max_buffer_size(1)
        .subscriber_max_borrowed_samples(1)
}

type PingService =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, [u8], u64>;
type PongService =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, u64, ()>;

fn receive_ack(subscriber: &Subscriber<ipc::Service, u64, ()>) -> Result<Option<u64>, BenchError> {
    subscriber
        .receive()
        .map(|sample| sample.map(|s| *s.payload()))
        .map_err(iox_error("cannot receive an acknowledgement"))
}

fn send_ping(
    publisher: &Publisher<ipc::Service, [u8], u64>,
    sequence: u64,
    bytes: usize,
    started: &mut Instant,
) -> Result<(), BenchError> {
    let mut sample = publisher
        .loan_slice_uninit(bytes)
        .map_err(iox_error("cannot loan a sample"))?;
    *sample.user_header_mut() = sequence;
    let sample = sample.write_from_fn(|index| payload_byte(index, sequence));
    *started = Instant::now();
    sample.send().map_err(iox_error("cannot send a sample"))?;
    Ok(())
}

/// Measures every size over iceoryx2 against a freshly spawned peer.
pub(super) fn measure(
    bench: &Bench<'_>,
    spec: &EchoSpec,
    results: &mut Vec<IpcLatency>,
) -> Result<(), BenchError> {
    let (ping, pong) = bench.session.services(spec, true)?;
    let publisher = ping
        .publisher_builder()
        .initial_max_slice_len(spec.max_bytes)
        .allocation_strategy(AllocationStrategy::Static)
        .max_loaned_samples(1)
        .create()
        .map_err(iox_error("cannot create the ping publisher"))?;
    let subscriber = pong
        .subscriber_builder()
        .create()
        .map_err(iox_error("cannot create the acknowledgement subscriber"))?;

    let mut peer = Peer::spawn(spec, bench.spawn_peer)?;
    let timeout = Some(bench.config.peer_timeout);
    let mut check = || {
        bench.session.check_termination()?;
        peer.check_alive()
    };
    let ready = spin_until(
        &|| "the iceoryx2 echo peer to start".to_owned(),
        timeout,
        || receive_ack(&subscriber),
        &mut check,
    )?;
    if ready != READY {
        return Err(BenchError::BadAck {
            sequence: u64::MAX,
            expected: READY,
            got: ready,
        });
    }
    bench.measure_sizes(Transport::Iceoryx2, results, |sequence, bytes| {
        let mut started = Instant::now();
        send_ping(&publisher, sequence, bytes, &mut started)?;
        let ack = spin_until(
            &|| format!("the acknowledgement of a {bytes} B iceoryx2 message"),
            timeout,
            || receive_ack(&subscriber),
            &mut check,
        )?;
        Ok((started.elapsed(), ack))
    })?;
    let mut unused = Instant::now();
    send_ping(&publisher, STOP, 1, &mut unused)?;
    peer.finish(bench.config.peer_timeout)
}

/// The iceoryx2 echo peer: acknowledges each slice with its first and last byte, read in
/// place in shared memory.
pub(super) fn echo(spec: &EchoSpec) -> Result<(), BenchError> {
    let session = Session::create(spec)?;
    let (ping, pong) = session.services(spec, false)?;
    let subscriber = ping
        .subscriber_builder()
        .create()
        .map_err(iox_error("cannot create the ping subscriber"))?;
    let publisher = pong
        .publisher_builder()
        .max_loaned_samples(1)
        .create()
        .map_err(iox_error("cannot create the acknowledgement publisher"))?;
    publisher
        .send_copy(READY)
        .map_err(iox_error("cannot announce readiness"))?;
    let parent = std::os::unix::process::parent_id();
    loop {
        let sample = spin_until(
            &|| "a message".to_owned(),
            None,
            || {
                subscriber
                    .receive()
                    .map_err(iox_error("cannot receive a message"))
            },
            &mut || {
                session.check_termination()?;
                if std::os::unix::process::parent_id() == parent {
                    Ok(())
                } else {
                    Err(BenchError::ParentGone)
                }
            },
        )?;
        let sequence = *sample.user_header();
        if sequence == STOP {
            return Ok(());
        }
        let payload = sample.payload();
        let (Some(&first), Some(&last)) = (payload.first(), payload.last()) else {
            return Err(BenchError::BadMessage(format!(
                "message {sequence} has an empty payload"
            )));
        };
        // Return the chunk before answering so the publisher can reuse it right away.
        drop(sample);
        publisher
            .send_copy(ack_word(sequence, first, last))
            .map_err(iox_error("cannot send an acknowledgement"))?;
    }
}
