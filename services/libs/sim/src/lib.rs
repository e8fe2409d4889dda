//! jumble-sim: the simulated world shared by the simulated sensor and the simulated arm.
//!
//! * [`catalogue`]: Lego/Duplo-like bricks and fused compounds, from `data/catalogue.toml`.
//! * [`world`]: rapier3d physics; [`Scene::generate`] drops objects into a box and empties it
//!   onto the table (seeded, deterministic).
//! * [`camera`]: a Kinect v1-like camera rendered by parry3d ray casting, with ground-truth
//!   labels and per-object occlusion.
//! * [`arm`]: top-down parallel-jaw grasps on the physics world.
//! * [`task`]: episodes of table clearing and object search, scored with the shared reward rule
//!   (`jumble_types::reward`; the task itself is `jumble_types::Task`).
//!
//! World frame: metres, z up, table top at z = 0. Camera frame: z forward, x right, y down.

pub mod arm;
pub mod camera;
pub mod catalogue;
pub mod config;
pub mod snapshot;
pub mod task;
pub mod world;

pub use arm::{GraspEffect, GraspFailure, GraspRejection, GraspRequest, GraspResult};
pub use camera::{Camera, Frame, ObjectVisibility, RenderStats};
pub use catalogue::{Catalogue, Colour, ObjectKind, Part, Redness};
pub use config::{
    ArmConfig, CameraConfig, EpisodeConfig, NoiseConfig, PhysicsConfig, SceneConfig, SimConfig,
    SuccessModel, TableConfig, WorkspaceConfig,
};
pub use snapshot::{Location, ObjectPose, ObjectState, SnapshotObject, WorldSnapshot};
pub use task::{Episode, reward};
pub use world::{Scene, SceneReport, SettleOutcome, World};

/// Errors of the simulated world; each names what is wrong and where.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("{entry}: {message}")]
    Catalogue { entry: String, message: String },
    #[error("config field {field}: {message}")]
    Config { field: String, message: String },
    #[error("reading {what}: {message}")]
    Io { what: String, message: String },
    #[error("object state at index {index} (id {id}): {message}")]
    InvalidState {
        index: usize,
        id: u16,
        message: String,
    },
    #[error("{what} buffer has {got} elements, the camera needs width * height = {expected}")]
    BufferSize {
        what: &'static str,
        expected: usize,
        got: usize,
    },
    #[error("scene generation: {0}")]
    Scene(String),
}
