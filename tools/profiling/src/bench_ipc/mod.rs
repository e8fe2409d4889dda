//! One-way IPC latency between two processes: iceoryx2 zero-copy publish-subscribe against the
//! same payload copied through a Unix domain socket.
//!
//! # Method
//!
//! The benchmark process (the *pinger*) spawns an *echo* peer as a child process, one per
//! transport, and plays ping-pong with it; one-way latency is half the round trip.
//!
//! * Before each round trip the pinger writes the whole payload (a byte pattern depending on
//!   the sequence number) into its send buffer: the iceoryx2 sample loaned from shared memory,
//!   or the socket's user-space buffer. Producing the data is the producer's cost in both cases
//!   and happens before the clock starts.
//! * The clock covers: hand-over (`send()` of the sample / `write` of all bytes into the
//!   socket), the peer noticing and touching the payload, its 8-byte acknowledgement, and the
//!   pinger noticing that.
//! * iceoryx2: the peer reads the first and last byte of the sample in shared memory and
//!   acknowledges them; no copy is made, which is the point of zero-copy. The socket peer must
//!   `read` the full payload into its own buffer (that copy is what a socket costs) and then
//!   acknowledges the same two bytes.
//! * The pinger checks each acknowledgement (sequence number and both bytes), so a lost or
//!   stale message fails the benchmark instead of producing a fast number.
//! * Both sides busy-poll (`Subscriber::receive` in a loop; non-blocking socket reads and
//!   writes in a loop) so neither transport pays a scheduler wake-up the other does not.
//! * Warm-up round trips run before the measured ones for every size.
//!
//! # Isolation
//!
//! Every run uses a unique id (pid and a random suffix) in its iceoryx2 service names, a
//! private iceoryx2 root directory and file prefix (so its shared memory in /dev/shm is
//! recognisable and cannot collide with a running jumble deployment), and a socket in a fresh
//! temporary directory. Everything is removed at the end, also when the run fails: the peer is
//! killed and the stale iceoryx2 resources of dead nodes under the private root are removed.

mod iox;
mod spin;
mod uds;

use std::ffi::OsString;
use std::fmt;
use std::path::PathBuf;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use hdrhistogram::Histogram;
use serde::Serialize;

/// Payload sizes of the default run: 64 B to one 640x480 cloud of 16-byte points.
pub const DEFAULT_SIZES: [usize; 6] =
    [64, 1024, 16 * 1024, 256 * 1024, 1024 * 1024, 640 * 480 * 16];

/// Largest payload the benchmark accepts.
pub const MAX_PAYLOAD_BYTES: usize = 64 * 1024 * 1024;

/// The transports compared.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
pub enum Transport {
    #[serde(rename = "iceoryx2")]
    Iceoryx2,
    #[serde(rename = "uds")]
    UnixSocket,
}

impl Transport {
    pub const ALL: [Transport; 2] = [Transport::Iceoryx2, Transport::UnixSocket];

    pub fn as_str(self) -> &'static str {
        match self {
            Transport::Iceoryx2 => "iceoryx2",
            Transport::UnixSocket => "uds",
        }
    }
}

impl fmt::Display for Transport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for Transport {
    type Err = BenchError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "iceoryx2" => Ok(Transport::Iceoryx2),
            "uds" => Ok(Transport::UnixSocket),
            other => Err(BenchError::InvalidArgument(format!(
                "unknown transport {other:?} (expected iceoryx2 or uds)"
            ))),
        }
    }
}

/// Everything that can go wrong in the benchmark or the echo peer.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    #[error("invalid argument: {0}")]
    InvalidArgument(String),
    #[error("{context}: {source}")]
    Io {
        context: String,
        #[source]
        source: std::io::Error,
    },
    #[error("iceoryx2: {0}")]
    Iceoryx(String),
    #[error("cannot start the echo peer ({command}): {source}")]
    SpawnPeer {
        command: String,
        #[source]
        source: std::io::Error,
    },
    #[error("the {transport} echo peer exited unexpectedly with {status}")]
    PeerExited {
        transport: Transport,
        status: ExitStatus,
    },
    #[error("timed out after {timeout:?} waiting for {what}")]
    Timeout { what: String, timeout: Duration },
    #[error("bad acknowledgement for message {sequence}: expected {expected:#x}, got {got:#x}")]
    BadAck {
        sequence: u64,
        expected: u64,
        got: u64,
    },
    #[error("malformed message from the benchmark: {0}")]
    BadMessage(String),
    #[error("interrupted by a termination signal")]
    Interrupted,
    #[error("the benchmark process went away; the echo peer stops")]
    ParentGone,
}

impl BenchError {
    fn io(context: impl Into<String>) -> impl FnOnce(std::io::Error) -> BenchError {
        let context = context.into();
        move |source| BenchError::Io { context, source }
    }
}

/// What to measure.
#[derive(Debug, Clone, PartialEq)]
pub struct BenchConfig {
    pub sizes: Vec<usize>,
    /// Measured round trips per size and transport.
    pub iterations: usize,
    /// Unmeasured round trips per size and transport before the measured ones.
    pub warmup: usize,
    /// How long to wait for the peer to start or to answer one message.
    pub peer_timeout: Duration,
}

impl Default for BenchConfig {
    fn default() -> Self {
        Self {
            sizes: DEFAULT_SIZES.to_vec(),
            iterations: 1000,
            warmup: 100,
            peer_timeout: Duration::from_secs(10),
        }
    }
}

impl BenchConfig {
    fn validate(&self) -> Result<(), BenchError> {
        if self.sizes.is_empty() {
            return Err(BenchError::InvalidArgument("no payload sizes".to_owned()));
        }
        if let Some(&bad) = self
            .sizes
            .iter()
            .find(|&&s| s == 0 || s > MAX_PAYLOAD_BYTES)
        {
            return Err(BenchError::InvalidArgument(format!(
                "payload size {bad} B is outside 1 B ..= {MAX_PAYLOAD_BYTES} B"
            )));
        }
        if self.iterations == 0 {
            return Err(BenchError::InvalidArgument(
                "iterations must be at least 1".to_owned(),
            ));
        }
        if self.iterations > 10_000_000 || self.warmup > 10_000_000 {
            return Err(BenchError::InvalidArgument(
                "iterations and warm-up are limited to 10 000 000".to_owned(),
            ));
        }
        Ok(())
    }
}

/// Parses a payload size: a byte count with an optional `K`/`KiB`/`M`/`MiB` (binary) or `B`
/// suffix, e.g. `64`, `16KiB`, `4915200`.
pub fn parse_size(text: &str) -> Result<usize, BenchError> {
    let trimmed = text.trim();
    let split = trimmed
        .find(|c: char| !c.is_ascii_digit())
        .unwrap_or(trimmed.len());
    let (digits, unit) = trimmed.split_at(split);
    let multiplier: usize = match unit.trim().to_ascii_lowercase().as_str() {
        "" | "b" => 1,
        "k" | "kib" => 1024,
        "m" | "mib" => 1024 * 1024,
        other => {
            return Err(BenchError::InvalidArgument(format!(
                "size {text:?}: unknown unit {other:?} (use B, KiB or MiB)"
            )));
        }
    };
    let value: usize = digits
        .parse()
        .map_err(|_| BenchError::InvalidArgument(format!("size {text:?} is not a byte count")))?;
    value
        .checked_mul(multiplier)
        .filter(|&bytes| (1..=MAX_PAYLOAD_BYTES).contains(&bytes))
        .ok_or_else(|| {
            BenchError::InvalidArgument(format!(
                "size {text:?} is outside 1 B ..= {MAX_PAYLOAD_BYTES} B"
            ))
        })
}

/// Everything an echo peer needs to find the benchmark; passed on its command line.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EchoSpec {
    pub transport: Transport,
    /// iceoryx2 file prefix unique to this run.
    pub iox_prefix: String,
    /// iceoryx2 root directory private to this run.
    pub iox_root: PathBuf,
    /// Prefix of this run's iceoryx2 service names.
    pub service_base: String,
    pub socket_path: PathBuf,
    /// Largest payload the peer must accept.
    pub max_bytes: usize,
}

/// Flag names of [`EchoSpec::to_args`]; the CLI declares the same flags (hidden).
pub mod flags {
    pub const ROLE: &str = "--role";
    pub const ROLE_ECHO: &str = "echo";
    pub const TRANSPORT: &str = "--transport";
    pub const IOX_PREFIX: &str = "--iox-prefix";
    pub const IOX_ROOT: &str = "--iox-root";
    pub const SERVICE_BASE: &str = "--service-base";
    pub const SOCKET: &str = "--socket";
    pub const MAX_BYTES: &str = "--max-bytes";
}

impl EchoSpec {
    /// `--role echo --transport .. --iox-prefix .. --iox-root .. --service-base .. --socket ..
    /// --max-bytes ..`
    pub fn to_args(&self) -> Vec<OsString> {
        let values: [(&str, OsString); 7] = [
            (flags::ROLE, flags::ROLE_ECHO.into()),
            (flags::TRANSPORT, self.transport.as_str().into()),
            (flags::IOX_PREFIX, self.iox_prefix.clone().into()),
            (flags::IOX_ROOT, self.iox_root.clone().into()),
            (flags::SERVICE_BASE, self.service_base.clone().into()),
            (flags::SOCKET, self.socket_path.clone().into()),
            (flags::MAX_BYTES, self.max_bytes.to_string().into()),
        ];
        values
            .into_iter()
            .flat_map(|(flag, value)| [flag.into(), value])
            .collect()
    }

    /// Parses what [`EchoSpec::to_args`] produced (in any order).
    pub fn from_args<I, S>(args: I) -> Result<Self, BenchError>
    where
        I: IntoIterator<Item = S>,
        S: Into<OsString>,
    {
        let mut role = None;
        let mut transport = None;
        let mut iox_prefix = None;
        let mut iox_root = None;
        let mut service_base = None;
        let mut socket_path = None;
        let mut max_bytes = None;
        let mut args = args.into_iter().map(Into::into);
        while let Some(flag) = args.next() {
            let flag = flag.to_string_lossy().into_owned();
            let value = args
                .next()
                .ok_or_else(|| BenchError::InvalidArgument(format!("{flag} needs a value")))?;
            let text = || {
                value.to_str().map(str::to_owned).ok_or_else(|| {
                    BenchError::InvalidArgument(format!("{flag}: value is not UTF-8"))
                })
            };
            match flag.as_str() {
                flags::ROLE => role = Some(text()?),
                flags::TRANSPORT => transport = Some(text()?.parse::<Transport>()?),
                flags::IOX_PREFIX => iox_prefix = Some(text()?),
                flags::IOX_ROOT => iox_root = Some(PathBuf::from(&value)),
                flags::SERVICE_BASE => service_base = Some(text()?),
                flags::SOCKET => socket_path = Some(PathBuf::from(&value)),
                flags::MAX_BYTES => {
                    let bytes: usize = text()?.parse().map_err(|_| {
                        BenchError::InvalidArgument(format!("{flag}: not a byte count"))
                    })?;
                    max_bytes = Some(bytes);
                }
                other => {
                    return Err(BenchError::InvalidArgument(format!(
                        "unknown echo peer flag {other:?}"
                    )));
                }
            }
        }
        if role.as_deref() != Some(flags::ROLE_ECHO) {
            return Err(BenchError::InvalidArgument(format!(
                "{} {} is required",
                flags::ROLE,
                flags::ROLE_ECHO
            )));
        }
        let missing = |flag: &str| BenchError::InvalidArgument(format!("{flag} is required"));
        let spec = EchoSpec {
            transport: transport.ok_or_else(|| missing(flags::TRANSPORT))?,
            iox_prefix: iox_prefix.ok_or_else(|| missing(flags::IOX_PREFIX))?,
            iox_root: iox_root.ok_or_else(|| missing(flags::IOX_ROOT))?,
            service_base: service_base.ok_or_else(|| missing(flags::SERVICE_BASE))?,
            socket_path: socket_path.ok_or_else(|| missing(flags::SOCKET))?,
            max_bytes: max_bytes.ok_or_else(|| missing(flags::MAX_BYTES))?,
        };
        spec.validate()?;
        Ok(spec)
    }

    /// Checks the values a peer cannot work with.
    pub fn validate(&self) -> Result<(), BenchError> {
        if !(1..=MAX_PAYLOAD_BYTES).contains(&self.max_bytes) {
            return Err(BenchError::InvalidArgument(format!(
                "{} {} is outside 1 ..= {MAX_PAYLOAD_BYTES}",
                flags::MAX_BYTES,
                self.max_bytes
            )));
        }
        Ok(())
    }
}

/// Latency of one transport at one payload size.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct IpcLatency {
    pub transport: Transport,
    pub bytes: usize,
    /// One-way latency (half the round trip), median, microseconds.
    pub p50_us: f64,
    pub p99_us: f64,
}

/// Runs the benchmark: spawns one echo peer per transport with `spawn_peer(spec)` (which must
/// return a command that ends up in [`run_echo`] with that spec) and measures every size.
/// Results are ordered by transport, then by size as given.
pub fn run_bench(
    config: &BenchConfig,
    spawn_peer: &dyn Fn(&EchoSpec) -> Command,
) -> Result<Vec<IpcLatency>, BenchError> {
    config.validate()?;
    let run_id = unique_run_id();
    let temp_dir = tempfile::Builder::new()
        .prefix("jumble-bench-ipc-")
        .tempdir()
        .map_err(BenchError::io("cannot create a temporary directory"))?;
    let iox_root = temp_dir.path().join("iceoryx2");
    std::fs::create_dir(&iox_root).map_err(BenchError::io(format!(
        "cannot create {}",
        iox_root.display()
    )))?;
    let max_bytes = config.sizes.iter().copied().max().unwrap_or(1);
    let spec_for = |transport| EchoSpec {
        transport,
        iox_prefix: format!("jbipc_{run_id}_"),
        iox_root: iox_root.clone(),
        service_base: format!("jumble/bench-ipc/{run_id}"),
        socket_path: temp_dir.path().join("echo.sock"),
        max_bytes,
    };
    let mut results = Vec::with_capacity(config.sizes.len() * 2);
    // One node for the whole run: it owns the signal handler (so Ctrl-C during either
    // transport ends the run cleanly) and sees the nodes a killed peer leaves behind.
    let session = iox::Session::create(&spec_for(Transport::Iceoryx2))?;
    let bench = Bench {
        session: &session,
        config,
        spawn_peer,
    };
    let outcome = iox::measure(&bench, &spec_for(Transport::Iceoryx2), &mut results)
        .and_then(|()| uds::measure(&bench, &spec_for(Transport::UnixSocket), &mut results));
    // Whatever happened, the peers are gone now: remove what a killed one left behind.
    session.remove_stale_resources();
    session.close();
    outcome?;
    temp_dir
        .close()
        .map_err(BenchError::io("cannot remove the temporary directory"))?;
    Ok(results)
}

/// The echo peer's main: answers the benchmark until it says stop.
pub fn run_echo(spec: &EchoSpec) -> Result<(), BenchError> {
    spec.validate()?;
    match spec.transport {
        Transport::Iceoryx2 => iox::echo(spec),
        Transport::UnixSocket => uds::echo(spec),
    }
}

/// A per-run id: pid plus a random suffix (std's per-process random hash keys).
fn unique_run_id() -> String {
    use std::hash::{BuildHasher, Hasher};
    let mut hasher = std::collections::hash_map::RandomState::new().build_hasher();
    hasher.write_u128(
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos()),
    );
    format!("{}_{:08x}", std::process::id(), hasher.finish() as u32)
}

/// The byte at `index` of message `sequence`: cheap to generate, different for every message,
/// so a stale buffer cannot pass the acknowledgement check.
#[inline]
fn payload_byte(index: usize, sequence: u64) -> u8 {
    (index as u8).wrapping_mul(31).wrapping_add(sequence as u8)
}

/// The acknowledgement of a message: its sequence number and its first and last byte.
fn ack_word(sequence: u64, first: u8, last: u8) -> u64 {
    (sequence << 16) | (u64::from(first) << 8) | u64::from(last)
}

fn expected_ack(sequence: u64, bytes: usize) -> u64 {
    ack_word(
        sequence,
        payload_byte(0, sequence),
        payload_byte(bytes - 1, sequence),
    )
}

/// Sent by a peer once its ports exist. Sequence numbers stay below 2^48, so no ack equals it.
const READY: u64 = u64::MAX;
/// Sequence number that tells the peer to stop.
const STOP: u64 = u64::MAX;

/// The echo child process; killed and reaped on drop unless it already exited.
struct Peer {
    child: Child,
    transport: Transport,
    exited: bool,
}

impl Peer {
    fn spawn(
        spec: &EchoSpec,
        spawn_peer: &dyn Fn(&EchoSpec) -> Command,
    ) -> Result<Self, BenchError> {
        let mut command = spawn_peer(spec);
        command.stdin(Stdio::null()).stdout(Stdio::null());
        let child = command.spawn().map_err(|source| BenchError::SpawnPeer {
            command: format!("{command:?}"),
            source,
        })?;
        Ok(Self {
            child,
            transport: spec.transport,
            exited: false,
        })
    }

    /// An error if the peer has exited.
    fn check_alive(&mut self) -> Result<(), BenchError> {
        match self.child.try_wait() {
            Ok(Some(status)) => {
                self.exited = true;
                Err(BenchError::PeerExited {
                    transport: self.transport,
                    status,
                })
            }
            Ok(None) => Ok(()),
            Err(source) => Err(BenchError::Io {
                context: "cannot query the echo peer".to_owned(),
                source,
            }),
        }
    }

    /// Waits for the peer to exit after it was told to stop; it must exit successfully.
    fn finish(mut self, timeout: Duration) -> Result<(), BenchError> {
        let deadline = Instant::now() + timeout;
        loop {
            match self.child.try_wait() {
                Ok(Some(status)) => {
                    self.exited = true;
                    return if status.success() {
                        Ok(())
                    } else {
                        Err(BenchError::PeerExited {
                            transport: self.transport,
                            status,
                        })
                    };
                }
                Ok(None) if Instant::now() < deadline => {
                    std::thread::sleep(Duration::from_millis(1));
                }
                Ok(None) => {
                    return Err(BenchError::Timeout {
                        what: format!("the {} echo peer to exit", self.transport),
                        timeout,
                    });
                }
                Err(source) => {
                    return Err(BenchError::Io {
                        context: "cannot wait for the echo peer".to_owned(),
                        source,
                    });
                }
            }
        }
    }
}

impl Drop for Peer {
    fn drop(&mut self) {
        if !self.exited {
            // Only reached on an error path: the peer is ours and must not outlive the run.
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// What the two transports' measurements share: the run's iceoryx2 session (termination
/// signals, clean-up), what to measure, and how to start an echo peer.
struct Bench<'a> {
    session: &'a iox::Session,
    config: &'a BenchConfig,
    spawn_peer: &'a dyn Fn(&EchoSpec) -> Command,
}

impl Bench<'_> {
    /// For every size, `warmup` then `iterations` round trips, each checked against its
    /// expected acknowledgement. `round_trip(sequence, bytes)` sends message `sequence` of
    /// `bytes` bytes and returns its round-trip time and the acknowledgement that came back.
    fn measure_sizes(
        &self,
        transport: Transport,
        results: &mut Vec<IpcLatency>,
        mut round_trip: impl FnMut(u64, usize) -> Result<(Duration, u64), BenchError>,
    ) -> Result<(), BenchError> {
        let config = self.config;
        let mut sequence: u64 = 0;
        for &bytes in &config.sizes {
            let mut recorder = LatencyRecorder::new();
            for round in 0..config.warmup + config.iterations {
                let (elapsed, ack) = round_trip(sequence, bytes)?;
                let expected = expected_ack(sequence, bytes);
                if ack != expected {
                    return Err(BenchError::BadAck {
                        sequence,
                        expected,
                        got: ack,
                    });
                }
                if round >= config.warmup {
                    recorder.record_round_trip(elapsed);
                }
                sequence += 1;
            }
            results.push(recorder.finish(transport, bytes));
        }
        Ok(())
    }
}

/// Collects one-way latencies (half round trips) of one size.
struct LatencyRecorder {
    one_way_ns: Histogram<u64>,
}

impl LatencyRecorder {
    fn new() -> Self {
        Self {
            // 1 ns .. 60 s at 3 significant digits; constant bounds that hdrhistogram accepts.
            one_way_ns: Histogram::new_with_bounds(1, 60_000_000_000, 3)
                .expect("constant HDR histogram bounds are valid"),
        }
    }

    fn record_round_trip(&mut self, round_trip: Duration) {
        let one_way = u64::try_from(round_trip.as_nanos() / 2).unwrap_or(u64::MAX);
        self.one_way_ns.saturating_record(one_way.max(1));
    }

    fn finish(&self, transport: Transport, bytes: usize) -> IpcLatency {
        IpcLatency {
            transport,
            bytes,
            p50_us: self.one_way_ns.value_at_quantile(0.50) as f64 / 1000.0,
            p99_us: self.one_way_ns.value_at_quantile(0.99) as f64 / 1000.0,
        }
    }
}

fn human_bytes(bytes: usize) -> String {
    if bytes >= 1024 * 1024 && bytes.is_multiple_of(1024 * 1024) {
        format!("{} MiB", bytes / (1024 * 1024))
    } else if bytes >= 1024 * 1024 {
        format!("{:.1} MB", bytes as f64 / 1e6)
    } else if bytes >= 1024 && bytes.is_multiple_of(1024) {
        format!("{} KiB", bytes / 1024)
    } else {
        format!("{bytes} B")
    }
}

/// Table: size, iceoryx2 p50/p99, uds p50/p99 (µs), and the p50 ratio uds / iceoryx2.
pub fn format_table(results: &[IpcLatency]) -> String {
    // Sizes in the order they were measured, once each.
    let mut seen = std::collections::BTreeSet::new();
    let sizes: Vec<usize> = results
        .iter()
        .map(|r| r.bytes)
        .filter(|&bytes| seen.insert(bytes))
        .collect();
    let find = |transport, bytes| {
        results
            .iter()
            .find(|r| r.transport == transport && r.bytes == bytes)
    };
    let header = [
        "size",
        "bytes",
        "iceoryx2 p50 us",
        "iceoryx2 p99 us",
        "uds p50 us",
        "uds p99 us",
        "uds/iceoryx2 p50",
    ];
    let mut rows = Vec::new();
    for bytes in sizes {
        let iox = find(Transport::Iceoryx2, bytes);
        let uds = find(Transport::UnixSocket, bytes);
        let cell = |r: Option<&IpcLatency>, p99: bool| {
            r.map_or("-".to_owned(), |r| {
                format!("{:.2}", if p99 { r.p99_us } else { r.p50_us })
            })
        };
        let ratio = match (iox, uds) {
            (Some(i), Some(u)) if i.p50_us > 0.0 => format!("{:.1}x", u.p50_us / i.p50_us),
            _ => "-".to_owned(),
        };
        rows.push([
            human_bytes(bytes),
            bytes.to_string(),
            cell(iox, false),
            cell(iox, true),
            cell(uds, false),
            cell(uds, true),
            ratio,
        ]);
    }
    let mut widths = header.map(str::len);
    for row in &rows {
        for (w, c) in widths.iter_mut().zip(row) {
            *w = (*w).max(c.len());
        }
    }
    let mut out = String::new();
    let mut line = |cells: Vec<&str>| {
        let mut text = format!("{:<w$}", cells[0], w = widths[0]);
        for (c, w) in cells[1..].iter().zip(&widths[1..]) {
            text.push_str(&format!("  {c:>w$}"));
        }
        out.push_str(text.trim_end());
        out.push('\n');
    };
    line(header.to_vec());
    for row in &rows {
        line(row.iter().map(String::as_str).collect());
    }
    out
}

#[cfg(test)]
mod tests;
