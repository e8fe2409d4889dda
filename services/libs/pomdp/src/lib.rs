//! Anytime online POMDP solvers over generative models.
//!
//! * [`PomdpModel`]: the model interface (sample, step, legal and preferred actions, discount).
//! * [`Pomcp`]: PO-UCT with particle beliefs, rollouts, tree reuse and incremental freeing.
//! * [`ParallelPomcp`]: one POMCP search on several threads (root parallelisation).
//! * [`Ppgi`]: particle policy graph improvement (Pajarinen & Kyrki 2017; tech report
//!   arXiv:2009.02164): a layered policy graph improved by forward/backward Monte-Carlo passes,
//!   on one thread or with a layer's candidate actions evaluated in parallel.
//! * [`SharedModel`]: what a model needs for one search to run on several threads.
//! * [`ParticleBelief`]: the belief both solvers plan from, with a filter that never runs dry.
//! * [`evaluate`]: runs episodes under a hard per-step deadline and reports returns and timing.
//! * [`models`]: Tiger and RockSample(n, k) benchmarks.
//!
//! Every solver is anytime: `plan` reads the clock between units of work (one simulation for
//! POMCP, one node-action evaluation for PPGI) and returns the best answer so far before the
//! deadline.

mod arena;
pub mod belief;
pub mod evaluate;
pub mod model;
pub mod models;
pub mod parallel;
pub mod pomcp;
pub mod ppgi;
pub mod suite;

#[cfg(test)]
mod test_support {
    use std::time::{Duration, Instant};

    use crate::{OnlineSolver, ParticleBelief, PlanStats, PomdpModel};

    /// Plans once with `budget` and checks that `plan` returned within it.
    pub(crate) fn plan_within<M: PomdpModel, S: OnlineSolver<M>>(
        solver: &mut S,
        belief: &ParticleBelief<M::State>,
        budget: Duration,
    ) -> (M::Action, PlanStats) {
        let start = Instant::now();
        let planned = solver.plan(belief, start + budget).expect("plans");
        // Loose: test machines are shared and unoptimised; the CLI runs give hard numbers.
        assert!(
            start.elapsed() < budget + Duration::from_millis(100),
            "took {:?}",
            start.elapsed()
        );
        planned
    }
}

use std::time::{Duration, Instant};

pub use belief::{ParticleBelief, UpdateOutcome};
pub use evaluate::{
    EpisodeReport, Estimate, EvalConfig, EvalError, EvalReport, ExactFilter, TimingSummary,
    evaluate,
};
pub use model::{PomdpModel, Rollout, SharedModel, SimRng, Transition};
pub use parallel::{MAX_SEARCH_THREADS, MERGE_RESERVE, ParallelPomcp};
pub use pomcp::{Pomcp, PomcpConfig};
pub use ppgi::{AcceptanceCorrection, ActionValue, Ppgi, PpgiConfig, SpareHistory};

/// What one `plan` call did.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PlanStats {
    /// Units of work completed: simulations (POMCP) or complete improvement passes (PPGI).
    pub iterations: u64,
    /// Wall time spent inside `plan`.
    pub elapsed: Duration,
    /// Belief nodes in the tree (POMCP) or nodes in the policy graph (PPGI).
    pub tree_size: usize,
    /// Deepest tree level a simulation reached (POMCP) or graph depth (PPGI).
    pub depth: usize,
}

/// Why a solver could not return an action.
#[derive(Debug, thiserror::Error, Clone, PartialEq, Eq)]
pub enum PlanError {
    /// The model reported no legal action for the belief's states.
    #[error("the model reports no legal action in the current belief")]
    NoLegalAction,
}

/// What `plan` returns: the action to take and what the call did.
pub type Planned<A> = Result<(A, PlanStats), PlanError>;

/// An online planner: plan from a belief until a deadline, then follow the real step.
pub trait OnlineSolver<M: PomdpModel> {
    /// Forgets everything learnt (new episode).
    fn reset(&mut self);
    /// Best action for `belief` found before `deadline`.
    fn plan(&mut self, belief: &ParticleBelief<M::State>, deadline: Instant) -> Planned<M::Action>;
    /// The real system executed `action` and returned `observation`: keep what still applies
    /// (POMCP's subtree, PPGI's shifted graph).
    fn advance(&mut self, action: M::Action, observation: M::Observation);
}
