//! Logging and tracing for every process: human-readable logs on stderr, and (when a trace
//! directory is given) a Chrome/Perfetto trace of the process's spans, merged per run by the
//! launcher.

use jumble_types::time::monotonic_ns;
use std::path::Path;
use tracing_subscriber::layer::SubscriberExt;
use tracing_subscriber::util::SubscriberInitExt;
use tracing_subscriber::{EnvFilter, Layer};

/// Keeps the trace file open; dropping it flushes the trace.
pub struct Telemetry {
    _chrome: Option<tracing_chrome::FlushGuard>,
}

pub fn init(process: &str, trace_dir: Option<&Path>) -> anyhow::Result<Telemetry> {
    init_at(process, trace_dir, "info")
}

/// [`init`] with another log level than `info` when `JUMBLE_LOG` does not set one (a command
/// with a progress bar logs only warnings).
pub fn init_at(process: &str, trace_dir: Option<&Path>, level: &str) -> anyhow::Result<Telemetry> {
    let filter = EnvFilter::try_from_env("JUMBLE_LOG").unwrap_or_else(|_| EnvFilter::new(level));
    let fmt = tracing_subscriber::fmt::layer()
        .with_writer(std::io::stderr)
        .with_target(false)
        .with_filter(filter);
    let mut guard = None;
    let chrome = match trace_dir {
        Some(dir) => {
            std::fs::create_dir_all(dir)?;
            let pid = std::process::id();
            let file = dir.join(format!("{process}-{pid}.json"));
            // The trace's timestamps count from the layer's creation: record that instant on the
            // shared monotonic clock so the launcher can align the processes' traces.
            std::fs::write(
                dir.join(format!("{process}-{pid}.start")),
                monotonic_ns().to_string(),
            )?;
            let (layer, g) = tracing_chrome::ChromeLayerBuilder::new()
                .file(file)
                .include_args(true)
                .build();
            guard = Some(g);
            Some(layer.with_filter(EnvFilter::new("info")))
        }
        None => None,
    };
    tracing_subscriber::registry()
        .with(fmt)
        .with(chrome)
        .try_init()
        .ok();
    Ok(Telemetry { _chrome: guard })
}
