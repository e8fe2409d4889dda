//! The vocabulary of jumble, shared by every crate.
//!
//! - [`domain`]: the tasks, destinations, grasp statuses and the reward rule.
//! - [`geometry`], [`frame`]: points, poses, boxes, and a camera frame with its calibration.
//! - [`messages`], [`belief`]: every message that crosses a process boundary, as `#[repr(C)]`
//!   plain data (`bytemuck::Pod`; with the `zero-copy` feature also iceoryx2's `ZeroCopySend`),
//!   together with the validation a receiver runs before it trusts a payload. Nothing here
//!   allocates on the hot path or panics on bad input: validation returns a typed [`WireError`].
//! - [`services`]: the service names of one deployment.
//! - `fixtures` (the `fixtures` feature, for tests only): valid example messages.
//!
//! No IPC here: the iceoryx2 side lives in `jumble-ipc`, so the algorithm crates build without it.

pub mod belief;
pub mod domain;
pub mod error;
#[cfg(any(test, feature = "fixtures"))]
pub mod fixtures;
pub mod frame;
pub mod fs;
#[cfg(test)]
mod fuzz;
pub mod geometry;
pub mod messages;
pub mod seed;
pub mod services;
pub mod time;

pub use domain::{Destination, GraspStatus, Location, Task, reward};
pub use error::WireError;
pub use frame::CameraFrame;
pub use geometry::{Aabb, InstanceLabel, Intrinsics, LABEL_BACKGROUND, PointXYZRGB, Pose};
