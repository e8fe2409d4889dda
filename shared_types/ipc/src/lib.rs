//! The iceoryx2 side of jumble: every process opens its services here, with the same
//! quality-of-service settings (iceoryx2 refuses to open a service with incompatible ones).
//!
//! - [`open`]: the node of a process and one opener per service.
//! - [`stats`]: per-stage latency samples on `stats/<process>`.

pub mod open;
pub mod stats;

pub use open::*;
pub use stats::StatsReporter;
