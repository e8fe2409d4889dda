//! The iceoryx2 side of jumble.
//!
//! - [`open`]: the node of a process and one opener per service, so every process opens a
//!   service with the same quality-of-service settings (iceoryx2 refuses to open a service with
//!   incompatible ones); each data service has a companion event service that wakes consumers.
//! - [`harness`]: the one process harness every service runs in (newest sample, validate or
//!   drop and count, work under a budget, publish, record the stage timings).
//! - [`stats`]: per-stage latency samples on `stats/<process>`.
//!
//! The wire types themselves are `jumble-types` (built here with its `zero-copy` feature).

pub mod access;
pub mod harness;
pub mod open;
pub mod stats;

pub use harness::{Budget, Drops, Input, LatestHistory, Output, Process, Receive, Wake};
pub use open::*;
pub use stats::StatsReporter;
