//! Anytime MCMC over object compositions (Pajarinen, Lundell, Kyrki, T-RO 2022, Sec. IV).
//!
//! - [`CompositionProblem`]: n patches, `p_same` (P(c_ij = 1)), the possible direct
//!   connections (Sec. IV-A); at most [`MAX_PROBLEM_PATCHES`] patches, the MCMC's own limit.
//! - [`CompositionSampler::sample`]: Algorithm 3 (coupling from the past from all-connected,
//!   all-disconnected and N_START - 2 random states) then Algorithm 2 (sampling on, doubling the
//!   horizon until the minimum ESS over connections reaches N_ESS or T_MAX states are drawn),
//!   pruned evenly to |H|; each step is Algorithm 1. Anytime: with a deadline it returns what it
//!   has, and says how good it is ([`SamplerStats`]). [`SamplerConfig`]'s defaults are the
//!   paper's settings (Sec. VI).
//! - [`Composition`]: one particle, patch labels and weight; [`merge_duplicates`] and
//!   [`same_object_marginals`] summarise a particle set.
//! - [`condition`]: reweighting by the grasp history (Eq. 1-2) through a
//!   [`HypothesisLikelihood`].
//! - [`OcclusionModel::hallucinate`]: hidden objects behind hypotheses (Sec. IV-D).
//! - [`exact`]: the chain's exact stationary distribution for small problems (validation).
//! - [`synthetic`]: random patch graphs for tests and benchmarks.
//!
//! No IPC here: data and a deadline in, data out.
//!
//! # Choices where the paper leaves room
//!
//! * **T_MAX** caps the number of chain states drawn after CFTP (the text: "a hard limit on the
//!   number of generated samples"); Algorithm 2's loop read literally would stop at T_MAX / 2.
//! * **CFTP** (Algorithm 3) uses one stream of random numbers per time step shared by all
//!   chains, merges identical chains every 8 time steps, and skips horizons whose random
//!   numbers do not pick every connection at least once (such runs cannot coalesce, so the
//!   result is exactly Algorithm 3's). The horizon is capped at T_MAX; past it (or past its
//!   share of a deadline, [`SamplerConfig::cftp_budget_fraction`]) sampling goes on from one of
//!   its chains and the result says `coalesced: false`.
//! * **ESS**: Gelman et al.'s single-chain estimate (variogram autocorrelations, truncated at
//!   the first odd lag T where rho_{T+1} + rho_{T+2} < 0), computed on connection traces
//!   thinned by E/4 steps (a connection only changes when picked, so its autocorrelation time
//!   is about 2E steps or more and the thinning loses < 1%), capped at the trace length.
//!   Connections constant over the whole chain are left out of the minimum (zero variance);
//!   if all are constant, the minimum is the number of states drawn.
//! * **Output**: the pruned chain, one [`Composition`] per kept state with weight 1 / |H|;
//!   identical compositions are not merged ([`merge_duplicates`] does that).
//! * **Hidden volume**: each voxel is an `a x a` square facing the camera, and its hidden volume
//!   the truncated pyramid from it to the workspace boundary along the camera rays; d is the
//!   mean patch height above the floor; n_objects the weighted mean number of hypotheses per
//!   composition (at least 1); a hypothesis's expected hidden objects use the sum of its
//!   patches' hidden volumes; V_visible is kept at least 5% of V_total.

mod chain;
mod composition;
mod conditioning;
mod ess;
pub mod exact;
mod hidden;
mod problem;
mod sampler;
pub mod synthetic;

pub use composition::{
    Composition, LabelOverflow, canonical_labels, merge_duplicates, same_object_marginals,
};
pub use conditioning::{
    ConditionError, ConditionStats, FailedGrasp, FailedGraspTable, HypothesisLikelihood, condition,
};
pub use hidden::{
    Hallucination, HiddenObject, HiddenObjectConfig, HiddenObjectError, HiddenVolumeSummary,
    OcclusionModel, Workspace, hidden_object_probability,
};
pub use problem::{
    CompositionProblem, MAX_PROBLEM_EDGES, MAX_PROBLEM_PATCHES, PairEvidence, ProblemError,
    ProblemFile, SYMMETRY_TOLERANCE,
};
pub use sampler::{
    CompositionSampler, ConfigError, MAX_T_MAX, SampleResult, SamplerConfig, SamplerStats,
    StopReason, TimeSplit,
};
