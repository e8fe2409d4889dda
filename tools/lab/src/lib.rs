//! jumble-lab: offline work on simulated scenes. The simulator renders labelled frames; the
//! perception is trained and measured on them (later the experiments live here too). The
//! processes never link this crate, so the perception they run carries no physics engine.
//!
//! - [`scene`]: scene (task, seed) generated and rendered deterministically, and seen by the
//!   perception as a [`jumble_types::CameraFrame`].
//! - [`train`](mod@train): the pair model fitted on training scenes (`jumble train-pairs`).
//! - [`eval`]: the perception measured on held-out scenes (`jumble eval-perception`), with
//!   the belief over compositions sampled from it ([`compositions`]).
//! - [`belief_check`]: the belief's colour and hidden-object models against ground truth
//!   (`jumble calibrate-belief`).
//! - [`grasps`]: grasps the planner would consider, executed by the simulated arm.
//! - [`calibration`]: the grasp success model fitted to them ([`logistic`]) and its
//!   calibration (`jumble calibrate-grasps`).
//! - [`blocking`]: the planner's blocked-way test against the simulated arm.

pub mod belief_check;
pub mod blocking;
pub mod calibration;
pub mod compositions;
pub mod eval;
pub mod grasps;
pub mod logistic;
pub mod scene;
pub mod train;

use jumble_perception::{ModelError, PerceptionError};

pub use belief_check::{BeliefCheckOptions, BeliefCheckReport, check_belief};
pub use blocking::{Agreement, blocking_agreement};
pub use eval::{EvalOptions, EvalReport, evaluate};
pub use scene::{Scenes, render_scene};
pub use train::{TrainOptions, TrainReport, train};

/// What can go wrong in a run over scenes.
#[derive(Debug, thiserror::Error)]
pub enum LabError {
    /// A bad option (the caller's input), named as the options struct spells it.
    #[error("option {option}: {reason}")]
    Options {
        option: &'static str,
        reason: String,
    },
    #[error("simulator, seed {seed}: {message}")]
    Sim { seed: u64, message: String },
    #[error("perception: {0}")]
    Perception(#[from] PerceptionError),
    #[error("{0}")]
    Model(#[from] ModelError),
    #[error("sampling compositions, seed {seed}: {message}")]
    Compositions { seed: u64, message: String },
}
