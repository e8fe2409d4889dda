//! `jumble bench-ipc`: one-way IPC latency, iceoryx2 against a Unix domain socket copy, from
//! 64 B to a full 640x480 cloud. The method is documented in `jumble_profiling::bench_ipc`.
//!
//! The same subcommand with the hidden `--role echo ...` arguments is the echo peer the
//! benchmark spawns.
use std::path::PathBuf;
use std::process::Command;

use super::print_stdout;
use crate::error::{CliError, CliResult, Exit};
use anyhow::Context;
use jumble_profiling::bench_ipc::{
    BenchConfig, BenchError, DEFAULT_SIZES, EchoSpec, flags, format_table, parse_size, run_bench,
    run_echo,
};

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Print a JSON array of {"transport", "bytes", "p50_us", "p99_us"} instead of the table.
    #[arg(long)]
    json: bool,
    /// Measured round trips per payload size and transport.
    #[arg(long, default_value_t = 1000, value_parser = clap::value_parser!(u32).range(1..=10_000_000))]
    iterations: u32,
    /// Unmeasured warm-up round trips per payload size and transport.
    #[arg(long, default_value_t = 100, value_parser = clap::value_parser!(u32).range(0..=10_000_000))]
    warmup: u32,
    /// Payload sizes, comma separated: bytes, or with a KiB / MiB suffix.
    #[arg(long, value_delimiter = ',', value_parser = parse_size, default_values_t = DEFAULT_SIZES)]
    sizes: Vec<usize>,
    /// Seconds to wait for the echo peer to start or to answer one message.
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u64).range(1..=3600))]
    peer_timeout_s: u64,

    // The echo peer's arguments (see `EchoSpec::to_args`); set only by the benchmark itself.
    #[arg(long, hide = true)]
    role: Option<String>,
    #[arg(long, hide = true)]
    transport: Option<String>,
    #[arg(long, hide = true)]
    iox_prefix: Option<String>,
    #[arg(long, hide = true)]
    iox_root: Option<PathBuf>,
    #[arg(long, hide = true)]
    service_base: Option<String>,
    #[arg(long, hide = true)]
    socket: Option<PathBuf>,
    #[arg(long, hide = true)]
    max_bytes: Option<usize>,
}

fn echo_spec(args: Args) -> anyhow::Result<EchoSpec> {
    anyhow::ensure!(
        args.role.as_deref() == Some(flags::ROLE_ECHO),
        "unknown role {:?} (the only role is {})",
        args.role,
        flags::ROLE_ECHO
    );
    let missing = |flag: &str| anyhow::anyhow!("the echo peer needs {flag}");
    let spec = EchoSpec {
        transport: args
            .transport
            .ok_or_else(|| missing(flags::TRANSPORT))?
            .parse()?,
        iox_prefix: args.iox_prefix.ok_or_else(|| missing(flags::IOX_PREFIX))?,
        iox_root: args.iox_root.ok_or_else(|| missing(flags::IOX_ROOT))?,
        service_base: args
            .service_base
            .ok_or_else(|| missing(flags::SERVICE_BASE))?,
        socket_path: args.socket.ok_or_else(|| missing(flags::SOCKET))?,
        max_bytes: args.max_bytes.ok_or_else(|| missing(flags::MAX_BYTES))?,
    };
    spec.validate()?;
    Ok(spec)
}

/// The benchmark's errors with their exit codes: an argument it cannot use is bad input, a
/// termination signal is an interruption, anything else a runtime failure.
fn cli_error(err: BenchError, context: &str) -> CliError {
    let exit = match err {
        BenchError::InvalidArgument(_) => Exit::BadInput,
        BenchError::Interrupted => Exit::Interrupted,
        _ => Exit::Failure,
    };
    CliError {
        exit,
        error: anyhow::Error::new(err).context(context.to_owned()),
    }
}

pub fn run(args: Args) -> CliResult {
    if args.role.is_some() {
        run_echo(&echo_spec(args)?).map_err(|e| cli_error(e, "bench-ipc echo peer"))?;
        return Ok(());
    }
    let config = BenchConfig {
        sizes: args.sizes,
        iterations: args.iterations as usize,
        warmup: args.warmup as usize,
        peer_timeout: std::time::Duration::from_secs(args.peer_timeout_s),
    };
    let exe = std::env::current_exe().context("cannot find the jumble binary to spawn the peer")?;
    let results = run_bench(&config, &|spec| {
        let mut command = Command::new(&exe);
        command.arg("bench-ipc").args(spec.to_args());
        command
    })
    .map_err(|e| cli_error(e, "bench-ipc"))?;
    if args.json {
        print_stdout(&format!("{}\n", serde_json::to_string_pretty(&results)?))?;
    } else {
        print_stdout(&format!(
            "{}one-way latency = round trip / 2, both peers busy-polling; {} round trips per \
             row after {} warm-up\n",
            format_table(&results),
            config.iterations,
            config.warmup
        ))?;
    }
    Ok(())
}
