//! The simulated world shared by the simulated sensor and the simulated arm: it stands in for
//! the robot, the Kinect and the brick piles of the experiments of Pajarinen, Lundell, Kyrki,
//! T-RO 2022 (Sec. VI).
//!
//! World frame: metres, z up, table top at z = 0. Camera frame: z forward, x right, y down.
//!
//! - [`Catalogue`]: the Lego/Duplo-like bricks and fused compounds of the experiments, from
//!   `data/catalogue.toml`, or the household objects of `data/household.toml` (chosen by
//!   [`CatalogueChoice`]); [`Redness`] is what the object-search task scores (Sec. VI).
//! - [`Scene::generate`]: the experiments' piles, made the paper's way: objects dropped into a
//!   box above the table, the box emptied onto it (seeded, deterministic); the result is a
//!   [`World`] (rapier3d physics and the objects' bookkeeping).
//! - [`Camera`]: a Kinect v1-like camera rendered by parry3d ray casting, with ground-truth
//!   labels and per-object occlusion ([`ObjectVisibility`]); the real sensor of Sec. VI.
//! - [`World::execute_grasp`]: the top-down parallel-jaw grasp of Sec. V-A acted out on the
//!   physics, with the occlusion-dependent success of [`SuccessModel`]; thin fingers push a
//!   light neighbour under their bevelled tips aside, otherwise a failed grasp moves nothing
//!   (the paper's assumption); [`GraspResult`] says what happened, and
//!   [`World::liftable_objects`] which objects the arm could still lift.
//! - [`Episode`] and [`reward`]: table clearing and object search (Sec. VI), scored with the
//!   shared reward rule (`jumble_types::reward`; the task itself is `jumble_types::Task`).
//! - [`WorldSnapshot`]: the world's state as the sensor sees it, to render without physics.
//! - [`SimConfig`]: every setting, validated, with the values the simulator is run with.
//!
//! Modules depend on each other in one direction: `catalogue`, `config` <- `snapshot` <-
//! `camera` <- `world` <- `arm` <- `task`.

pub mod arm;
pub mod camera;
pub mod catalogue;
pub mod config;
pub mod snapshot;
pub mod task;
pub mod world;

pub use arm::{GraspEffect, GraspFailure, GraspRejection, GraspRequest, GraspResult};
pub use camera::{Camera, Frame, ObjectVisibility, RenderStats};
pub use catalogue::{Catalogue, CatalogueChoice, Colour, ObjectKind, Part, Redness};
pub use config::{
    ArmConfig, CameraConfig, EpisodeConfig, NoiseConfig, PhysicsConfig, SceneConfig, SimConfig,
    SuccessModel, TableConfig, WorkspaceConfig, WorldKind,
};
pub use snapshot::{ObjectPose, ObjectState, SnapshotObject, WorldSnapshot};
pub use task::{Episode, reward};
pub use world::{REVEAL_MIN_GAIN, Scene, SceneReport, SettleOutcome, World};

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
