//! The Unix domain socket side: the payload is copied through the kernel and read in full by
//! the peer; an 8-byte acknowledgement comes back.
//!
//! Message: sequence number (u64 LE), payload length (u64 LE), payload. Both sides use
//! non-blocking sockets and spin on `WouldBlock`, the socket counterpart of polling
//! `Subscriber::receive`.

use std::io::{ErrorKind, Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::time::{Duration, Instant};

use super::spin::spin_until;
use super::{
    Bench, BenchError, EchoSpec, IpcLatency, Peer, STOP, Transport, ack_word, payload_byte,
};

const HEADER_BYTES: usize = 16;

type Check<'a> = dyn FnMut() -> Result<(), BenchError> + 'a;

/// One non-blocking `read` or `write`: the bytes moved, `None` when it would block, an error
/// when the peer has gone (`Ok(0)`, reported as `gone`) or the call failed.
fn nonblocking(
    result: std::io::Result<usize>,
    gone: (&str, ErrorKind),
    failed: &str,
) -> Result<Option<usize>, BenchError> {
    match result {
        Ok(0) => Err(BenchError::Io {
            context: gone.0.to_owned(),
            source: gone.1.into(),
        }),
        Ok(n) => Ok(Some(n)),
        Err(err) if matches!(err.kind(), ErrorKind::WouldBlock | ErrorKind::Interrupted) => {
            Ok(None)
        }
        Err(source) => Err(BenchError::Io {
            context: failed.to_owned(),
            source,
        }),
    }
}

fn write_all_spinning(
    stream: &mut UnixStream,
    bytes: &[u8],
    timeout: Option<Duration>,
    check: &mut Check<'_>,
) -> Result<(), BenchError> {
    let mut written = 0;
    while written < bytes.len() {
        let pending = &bytes[written..];
        written += spin_until(
            &|| format!("the socket to accept {} more bytes", pending.len()),
            timeout,
            || {
                nonblocking(
                    stream.write(pending),
                    ("the socket peer stopped reading", ErrorKind::WriteZero),
                    "cannot write to the socket",
                )
            },
            check,
        )?;
    }
    Ok(())
}

fn read_exact_spinning(
    stream: &mut UnixStream,
    buffer: &mut [u8],
    timeout: Option<Duration>,
    check: &mut Check<'_>,
) -> Result<(), BenchError> {
    let mut filled = 0;
    let total = buffer.len();
    while filled < total {
        let pending = &mut buffer[filled..];
        filled += spin_until(
            &|| format!("{} more bytes from the socket", total - filled),
            timeout,
            || {
                nonblocking(
                    stream.read(pending),
                    (
                        "the socket peer closed the connection",
                        ErrorKind::UnexpectedEof,
                    ),
                    "cannot read from the socket",
                )
            },
            check,
        )?;
    }
    Ok(())
}

fn header(sequence: u64, bytes: usize) -> [u8; HEADER_BYTES] {
    let mut header = [0u8; HEADER_BYTES];
    header[..8].copy_from_slice(&sequence.to_le_bytes());
    header[8..].copy_from_slice(&(bytes as u64).to_le_bytes());
    header
}

/// Measures every size over a Unix domain socket against a freshly spawned peer.
pub(super) fn measure(
    bench: &Bench<'_>,
    spec: &EchoSpec,
    results: &mut Vec<IpcLatency>,
) -> Result<(), BenchError> {
    let listener = UnixListener::bind(&spec.socket_path).map_err(BenchError::io(format!(
        "cannot listen on {}",
        spec.socket_path.display()
    )))?;
    listener
        .set_nonblocking(true)
        .map_err(BenchError::io("cannot make the listener non-blocking"))?;
    let mut peer = Peer::spawn(spec, bench.spawn_peer)?;
    let timeout = Some(bench.config.peer_timeout);
    let mut check = || {
        bench.session.check_termination()?;
        peer.check_alive()
    };
    let (mut stream, _) = spin_until(
        &|| "the socket echo peer to connect".to_owned(),
        timeout,
        || match listener.accept() {
            Ok(connection) => Ok(Some(connection)),
            Err(err) if matches!(err.kind(), ErrorKind::WouldBlock | ErrorKind::Interrupted) => {
                Ok(None)
            }
            Err(source) => Err(BenchError::Io {
                context: "cannot accept the echo peer".to_owned(),
                source,
            }),
        },
        &mut check,
    )?;
    // An accepted socket does not inherit O_NONBLOCK from the listener on Linux.
    stream
        .set_nonblocking(true)
        .map_err(BenchError::io("cannot make the socket non-blocking"))?;

    let mut message = vec![0u8; HEADER_BYTES + spec.max_bytes];
    bench.measure_sizes(Transport::UnixSocket, results, |sequence, bytes| {
        let message = &mut message[..HEADER_BYTES + bytes];
        message[..HEADER_BYTES].copy_from_slice(&header(sequence, bytes));
        for (index, byte) in message[HEADER_BYTES..].iter_mut().enumerate() {
            *byte = payload_byte(index, sequence);
        }
        let started = Instant::now();
        write_all_spinning(&mut stream, message, timeout, &mut check)?;
        let mut ack = [0u8; 8];
        read_exact_spinning(&mut stream, &mut ack, timeout, &mut check)?;
        Ok((started.elapsed(), u64::from_le_bytes(ack)))
    })?;
    write_all_spinning(&mut stream, &header(STOP, 0), timeout, &mut check)?;
    peer.finish(bench.config.peer_timeout)
}

/// The socket echo peer: reads each payload in full and acknowledges its first and last byte.
pub(super) fn echo(spec: &EchoSpec) -> Result<(), BenchError> {
    let mut stream = UnixStream::connect(&spec.socket_path).map_err(BenchError::io(format!(
        "cannot connect to {}",
        spec.socket_path.display()
    )))?;
    stream
        .set_nonblocking(true)
        .map_err(BenchError::io("cannot make the socket non-blocking"))?;
    let parent = std::os::unix::process::parent_id();
    let mut parent_alive = || {
        if std::os::unix::process::parent_id() == parent {
            Ok(())
        } else {
            Err(BenchError::ParentGone)
        }
    };
    let mut buffer = vec![0u8; spec.max_bytes];
    loop {
        let mut header = [0u8; HEADER_BYTES];
        read_exact_spinning(&mut stream, &mut header, None, &mut parent_alive)?;
        let (sequence, length) = header.split_at(8);
        let sequence = u64::from_le_bytes(sequence.try_into().unwrap_or_default());
        let length = u64::from_le_bytes(length.try_into().unwrap_or_default());
        if sequence == STOP {
            return Ok(());
        }
        let length = usize::try_from(length)
            .ok()
            .filter(|&len| (1..=spec.max_bytes).contains(&len))
            .ok_or_else(|| {
                BenchError::BadMessage(format!(
                    "message {sequence} announces {length} B, outside 1 ..= {} B",
                    spec.max_bytes
                ))
            })?;
        let payload = &mut buffer[..length];
        read_exact_spinning(&mut stream, payload, None, &mut parent_alive)?;
        let ack = ack_word(sequence, payload[0], payload[length - 1]);
        write_all_spinning(&mut stream, &ack.to_le_bytes(), None, &mut parent_alive)?;
    }
}
