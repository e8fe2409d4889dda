//! The generative-model interface every solver plans over.
//!
//! A model is a simulator, not a table: solvers only ever sample start states, step a state with
//! an action, and ask which actions are legal. Nothing here allocates, so a solver's inner loop
//! stays allocation-free as long as `State::clone` does not allocate.

use std::fmt::Debug;
use std::hash::Hash;

use rand_xoshiro::Xoshiro256PlusPlus;

/// The random-number generator handed to models. One concrete, fast, seedable type keeps the
/// trait object-free and the hot path monomorphic.
pub type SimRng = Xoshiro256PlusPlus;

/// A model one search can share between threads: the model by reference, its states, actions
/// and observations moved and read across them. Every plain-data model is one.
pub trait SharedModel:
    PomdpModel<State: Send + Sync, Action: Send + Sync, Observation: Send + Sync> + Sync
{
}

impl<M> SharedModel for M
where
    M: PomdpModel + Sync,
    M::State: Send + Sync,
    M::Action: Send + Sync,
    M::Observation: Send + Sync,
{
}

/// Outcome of one simulated step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Transition<O> {
    /// Observation emitted after the action.
    pub observation: O,
    /// Immediate reward R(s, a).
    pub reward: f64,
    /// True when the episode ended with this step (no further reward can be earned).
    pub terminal: bool,
}

/// A POMDP given as a generative model.
///
/// Conventions the solvers rely on:
/// * the legal action set is a function of the observable history only, so any particle of a
///   belief gives the same answer (the solvers ask one particle);
/// * actions and observations are small `Copy` values compared with `==` (indices or tiny
///   enums); solvers store them in trees and graphs by value.
pub trait PomdpModel {
    /// World state. Cloned once per simulation from a belief particle.
    type State: Clone;
    /// Action; small and `Copy`.
    type Action: Copy + Eq + Hash + Debug;
    /// Observation; small and `Copy`.
    type Observation: Copy + Eq + Hash + Debug;

    /// Discount factor in (0, 1].
    fn discount(&self) -> f64;

    /// Lowest and highest immediate reward; the default UCB exploration constant is their
    /// difference.
    fn reward_range(&self) -> (f64, f64);

    /// Draws a state from the initial belief.
    fn sample_initial_state(&self, rng: &mut SimRng) -> Self::State;

    /// Advances `state` in place under `action` and returns the observation and reward.
    fn step(
        &self,
        state: &mut Self::State,
        action: Self::Action,
        rng: &mut SimRng,
    ) -> Transition<Self::Observation>;

    /// Writes the actions legal in `state` into `out` (cleared first). Must not be empty for a
    /// non-terminal state.
    fn legal_actions(&self, state: &Self::State, out: &mut Vec<Self::Action>);

    /// Domain knowledge: actions worth trying first in `state` (written into `out`, cleared
    /// first). The default rollout policy picks among them, and POMCP gives them a prior in new
    /// tree nodes when `PomcpConfig::preferred_prior` is set. Empty (the default) means no
    /// preference.
    fn preferred_actions(&self, _state: &Self::State, out: &mut Vec<Self::Action>) {
        out.clear();
    }

    /// Rollout policy used to estimate the value of new leaves. The default picks uniformly
    /// among the preferred actions, or among the legal actions when there are none. `scratch`
    /// is a reusable buffer so the call does not allocate.
    fn rollout_action(
        &self,
        state: &Self::State,
        scratch: &mut Vec<Self::Action>,
        rng: &mut SimRng,
    ) -> Option<Self::Action> {
        use rand::Rng;
        self.preferred_actions(state, scratch);
        if scratch.is_empty() {
            self.legal_actions(state, scratch);
        }
        if scratch.is_empty() {
            return None;
        }
        Some(scratch[rng.random_range(0..scratch.len())])
    }

    /// Particle rejuvenation: redraws the hidden part of `state` from a kernel that leaves the
    /// posterior given the state's own history summary invariant (ideally from that posterior
    /// itself). The particle filter calls it on every particle after each update: resampling
    /// only duplicates particles, so without it a static hidden variable (RockSample's rock
    /// values) loses hypotheses with every informative observation and the belief collapses
    /// onto a few, possibly wrong, states that later contrary observations cannot move.
    ///
    /// Returns false when there is nothing to redraw; that depends only on the model and the
    /// observable history, so the filter then skips the belief's remaining particles. The
    /// default does nothing, which suits models whose hidden state the transition refreshes
    /// (Tiger after an opening).
    fn rejuvenate(&self, _state: &mut Self::State, _rng: &mut SimRng) -> bool {
        false
    }

    /// Sets the part of a drawn initial `state` that makes one world different from another
    /// from `code`, so that episodes can start in worlds given from outside (another solver's
    /// runs, to compare paired by world). Its meaning is the model's (RockSample: which rocks
    /// are good, bit i for rock i). False when the model has no such code or `code` is not one
    /// of its worlds; the default has none.
    fn impose_world(&self, _state: &mut Self::State, _code: u64) -> bool {
        false
    }

    /// Steps `state` under `action` as if `observation` had been received, and returns the
    /// likelihood P(observation | next state, action); the state's own history bookkeeping (if it
    /// keeps any) must record `observation`, not a sampled one. Used by the particle filter for
    /// importance resampling, which never runs out of particles. `None` (the default) means the
    /// model cannot do this and the filter falls back to rejection sampling.
    fn step_with_observation(
        &self,
        _state: &mut Self::State,
        _action: Self::Action,
        _observation: Self::Observation,
        _rng: &mut SimRng,
    ) -> Option<f64> {
        None
    }
}

/// A discounted return summed step by step.
pub(crate) struct DiscountedReturn {
    /// The return so far.
    pub total: f64,
    /// The discount the next step's reward gets.
    pub discount: f64,
    gamma: f64,
}

impl DiscountedReturn {
    pub fn new(gamma: f64) -> Self {
        DiscountedReturn {
            total: 0.0,
            discount: 1.0,
            gamma,
        }
    }

    /// Adds one step's reward; false when the episode ended with that step.
    pub fn add(&mut self, reward: f64, terminal: bool) -> bool {
        self.total += self.discount * reward;
        if terminal {
            return false;
        }
        self.discount *= self.gamma;
        true
    }
}

/// The policy a solver follows where it does not search: POMCP's rollouts from new leaves,
/// PPGI's first action at a node and its rollouts beyond the last layer.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Rollout {
    /// The model's [`PomdpModel::rollout_action`]: its domain knowledge (for Tiger the
    /// closed-form optimal policy, for RockSample the preferred actions).
    #[default]
    Model,
    /// Uniform over the legal actions: the published baselines' setting.
    Random,
}

impl Rollout {
    /// The name on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Rollout::Model => "model",
            Rollout::Random => "random",
        }
    }

    /// The action this policy takes in `state`; `None` when there is none.
    pub fn action<M: PomdpModel>(
        self,
        model: &M,
        state: &M::State,
        scratch: &mut Vec<M::Action>,
        rng: &mut SimRng,
    ) -> Option<M::Action> {
        match self {
            Rollout::Model => model.rollout_action(state, scratch, rng),
            Rollout::Random => {
                use rand::Rng;
                model.legal_actions(state, scratch);
                (!scratch.is_empty()).then(|| scratch[rng.random_range(0..scratch.len())])
            }
        }
    }
}

/// Discounted return of at most `steps` steps of the rollout policy from `state` (the value
/// both solvers give a state beyond what they search).
pub(crate) fn rollout_return<M: PomdpModel>(
    model: &M,
    rollout: Rollout,
    state: &mut M::State,
    steps: usize,
    scratch: &mut Vec<M::Action>,
    rng: &mut SimRng,
) -> f64 {
    let mut ret = DiscountedReturn::new(model.discount());
    for _ in 0..steps {
        let Some(action) = rollout.action(model, state, scratch, rng) else {
            break;
        };
        let t = model.step(state, action, rng);
        if !ret.add(t.reward, t.terminal) {
            break;
        }
    }
    ret.total
}
