//! Top-down parallel-jaw grasps for object hypotheses and the grasp model shared by the belief
//! sampler and the planner (Pajarinen, Lundell, Kyrki, T-RO 2022, Sec. IV-C and V-A).
//!
//! Conventions: world frame, metres, z up, table at `table_z`; grasps approach along -z, so
//! the wrist plane is horizontal and projecting onto it drops z.
//!
//! - [`GraspSynthesizer::synthesize`]: one grasp per hypothesis (Sec. V-A1).
//! - [`ObstacleIndex`]: the blocked-way check against other hypotheses.
//! - [`GraspModel`]: grasp quality (Fig. 8), success probability (Sec. V-A3), the history
//!   likelihood (Eq. 2) and the planner's success matrix; [`GraspHistory`] the history rule.
//!   The success probability's terms ([`OcclusionModel`], [`WidthModel`], [`QualityModel`])
//!   are fitted to the simulated arm by `jumble calibrate-grasps`.
//! - [`HistoryLikelihood::log_likelihood`]: what the composition sampler calls per hypothesis.
//! - [`restricted_action_set`]: greedy Eq. 3.
//! - [`hypothesis_occlusion`]: a hypothesis' occlusion from per-patch border counts.

mod action_set;
mod blocking;
mod cloud;
mod config;
mod error;
mod footprint;
mod model;
mod occlusion;
mod synthesis;
pub mod synthetic;
pub mod wire;

#[cfg(test)]
mod tests;

pub use action_set::{
    DEFAULT_MAX_ACTIONS, RestrictedActionSet, expected_success, restricted_action_set,
};
pub use blocking::ObstacleIndex;
pub use cloud::PatchCloud;
pub use config::{
    BlockingConfig, GraspModelConfig, HistoryConfig, OcclusionModel, QualityModel, SynthesisConfig,
    UniformDensity, WidthModel, logistic,
};
pub use error::{ConfigError, GraspError};
pub use footprint::Footprint;
pub use model::{
    GraspConstraints, GraspEvaluation, GraspHistory, GraspModel, GraspRecord, HistoryLikelihood,
    SuccessMatrix,
};
pub use occlusion::{PatchBorder, SharedBorder, hypothesis_occlusion};
pub use synthesis::{GraspCandidate, GraspSynthesizer, HypothesisGrasp};
