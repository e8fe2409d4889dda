//! The Tiger problem (Kaelbling, Littman, Cassandra 1998) with reset after opening a door.
//!
//! Listening costs 1 and reports the tiger's side correctly with probability 0.85; opening the
//! door without the tiger pays +10, the tiger's door costs 100. After any opening the tiger is
//! placed uniformly at random again and the observation carries no information. The problem
//! never terminates; episodes are cut at a fixed horizon by the caller. The state carries the
//! net listen count since the last opening, which the rollout policy reads (see
//! `rollout_action` below); [`OptimalPolicy`] is the closed-form optimal policy.

use rand::Rng;

use std::time::Instant;

use crate::belief::ParticleBelief;
use crate::evaluate::{EvalConfig, EvalError, EvalReport, ExactFilter, evaluate};
use crate::model::{PomdpModel, SimRng, Transition};
use crate::{OnlineSolver, PlanStats, Planned};

/// Where the tiger is.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum TigerSide {
    /// Behind the left door.
    Left,
    /// Behind the right door.
    Right,
}

/// A state: the hidden side, and the observable history summary the rollout policy reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct TigerState {
    /// Where the tiger is.
    pub side: TigerSide,
    /// Hear-left minus hear-right since the last opening (saturating at +-100). A function of
    /// the action-observation history only, so every particle of a belief agrees on it.
    pub heard: i8,
}

impl TigerState {
    fn record(&mut self, action: TigerAction, observation: TigerObservation) {
        self.heard = next_heard(self.heard, action, observation);
    }
}

/// The net listen count after `action` and `observation`: +-1 per listen, 0 after an opening,
/// saturating at +-100.
fn next_heard(heard: i8, action: TigerAction, observation: TigerObservation) -> i8 {
    match (action, observation) {
        (TigerAction::Listen, TigerObservation::HearLeft) => heard.saturating_add(1).min(100),
        (TigerAction::Listen, TigerObservation::HearRight) => heard.saturating_sub(1).max(-100),
        _ => 0,
    }
}

/// The optimal choice for the default parameters given the net listen count: open the door
/// away from the side heard twice more, otherwise listen.
fn counting_action(heard: i8) -> TigerAction {
    match heard {
        n if n >= 2 => TigerAction::OpenRight,
        n if n <= -2 => TigerAction::OpenLeft,
        _ => TigerAction::Listen,
    }
}

/// Listen or open a door.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum TigerAction {
    /// Listen (-1, informative).
    Listen,
    /// Open the left door.
    OpenLeft,
    /// Open the right door.
    OpenRight,
}

/// What was heard.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum TigerObservation {
    /// The tiger seems to be on the left.
    HearLeft,
    /// The tiger seems to be on the right.
    HearRight,
}

/// Tiger parameters; `Default` is the standard problem.
#[derive(Clone, Debug)]
pub struct Tiger {
    /// Probability that listening reports the correct side.
    pub listen_accuracy: f64,
    /// Reward of listening.
    pub listen_reward: f64,
    /// Reward of opening the door without the tiger.
    pub treasure_reward: f64,
    /// Reward of opening the tiger's door.
    pub tiger_reward: f64,
    /// Discount factor.
    pub discount: f64,
}

impl Default for Tiger {
    fn default() -> Self {
        Self {
            listen_accuracy: 0.85,
            listen_reward: -1.0,
            treasure_reward: 10.0,
            tiger_reward: -100.0,
            discount: 0.95,
        }
    }
}

impl Tiger {
    /// The infinite-horizon optimal value from the uniform belief for the default parameters
    /// (as computed by exact solvers, e.g. SARSOP / incremental pruning).
    pub const OPTIMAL_VALUE: f64 = 19.37;

    fn random_side(rng: &mut SimRng) -> TigerSide {
        if rng.random::<bool>() {
            TigerSide::Left
        } else {
            TigerSide::Right
        }
    }

    fn heard(side: TigerSide) -> TigerObservation {
        match side {
            TigerSide::Left => TigerObservation::HearLeft,
            TigerSide::Right => TigerObservation::HearRight,
        }
    }

    fn flipped(observation: TigerObservation) -> TigerObservation {
        match observation {
            TigerObservation::HearLeft => TigerObservation::HearRight,
            TigerObservation::HearRight => TigerObservation::HearLeft,
        }
    }

    fn open_reward(&self, side: TigerSide, action: TigerAction) -> f64 {
        let tiger_door = matches!(
            (side, action),
            (TigerSide::Left, TigerAction::OpenLeft) | (TigerSide::Right, TigerAction::OpenRight)
        );
        if tiger_door {
            self.tiger_reward
        } else {
            self.treasure_reward
        }
    }
}

impl PomdpModel for Tiger {
    type State = TigerState;
    type Action = TigerAction;
    type Observation = TigerObservation;

    fn discount(&self) -> f64 {
        self.discount
    }

    fn reward_range(&self) -> (f64, f64) {
        (self.tiger_reward, self.treasure_reward)
    }

    fn sample_initial_state(&self, rng: &mut SimRng) -> TigerState {
        TigerState {
            side: Self::random_side(rng),
            heard: 0,
        }
    }

    fn step(
        &self,
        state: &mut TigerState,
        action: TigerAction,
        rng: &mut SimRng,
    ) -> Transition<TigerObservation> {
        match action {
            TigerAction::Listen => {
                let truthful = rng.random::<f64>() < self.listen_accuracy;
                let observation = if truthful {
                    Self::heard(state.side)
                } else {
                    Self::flipped(Self::heard(state.side))
                };
                state.record(action, observation);
                Transition {
                    observation,
                    reward: self.listen_reward,
                    terminal: false,
                }
            }
            TigerAction::OpenLeft | TigerAction::OpenRight => {
                let reward = self.open_reward(state.side, action);
                state.side = Self::random_side(rng);
                let observation = Self::heard(Self::random_side(rng));
                state.record(action, observation);
                Transition {
                    observation,
                    reward,
                    terminal: false,
                }
            }
        }
    }

    fn legal_actions(&self, _state: &TigerState, out: &mut Vec<TigerAction>) {
        out.clear();
        out.extend([
            TigerAction::Listen,
            TigerAction::OpenLeft,
            TigerAction::OpenRight,
        ]);
    }

    /// Rollouts follow the history: listen until one side was heard twice more than the other,
    /// then open the other door (Silver and Veness's "preferred actions" kind of domain
    /// knowledge, read from the observable summary in the state, never from the hidden side).
    /// A uniformly random rollout opens a door two steps in three, so its return has a standard
    /// deviation of hundreds; always listening values every leaf at -1 / (1 - gamma) = -20,
    /// which undervalues the reset after an opening and so biases the tree toward opening late.
    fn rollout_action(
        &self,
        state: &TigerState,
        _scratch: &mut Vec<TigerAction>,
        _rng: &mut SimRng,
    ) -> Option<TigerAction> {
        Some(counting_action(state.heard))
    }

    fn step_with_observation(
        &self,
        state: &mut TigerState,
        action: TigerAction,
        observation: TigerObservation,
        rng: &mut SimRng,
    ) -> Option<f64> {
        let likelihood = match action {
            TigerAction::Listen => {
                if Self::heard(state.side) == observation {
                    self.listen_accuracy
                } else {
                    1.0 - self.listen_accuracy
                }
            }
            TigerAction::OpenLeft | TigerAction::OpenRight => {
                state.side = Self::random_side(rng);
                0.5
            }
        };
        state.record(action, observation);
        Some(likelihood)
    }
}

/// The exact Tiger belief `[P(left), P(right)]`: listening is a Bayes update with the listen
/// accuracy; any opening resets it to uniform (the tiger is placed again and the observation
/// after an opening carries no information).
impl ExactFilter<Tiger> for Tiger {
    fn initial(&self) -> Vec<f64> {
        vec![0.5, 0.5]
    }

    fn update(&self, belief: &mut Vec<f64>, action: TigerAction, observation: TigerObservation) {
        belief.resize(2, 0.5);
        match action {
            TigerAction::Listen => {
                let (left, right) = match observation {
                    TigerObservation::HearLeft => {
                        (self.listen_accuracy, 1.0 - self.listen_accuracy)
                    }
                    TigerObservation::HearRight => {
                        (1.0 - self.listen_accuracy, self.listen_accuracy)
                    }
                };
                let (l, r) = (belief[0] * left, belief[1] * right);
                let total = l + r;
                if total > 0.0 {
                    belief[0] = l / total;
                    belief[1] = r / total;
                }
            }
            TigerAction::OpenLeft | TigerAction::OpenRight => {
                belief[0] = 0.5;
                belief[1] = 0.5;
            }
        }
    }

    fn expected_reward(&self, belief: &[f64], action: TigerAction) -> f64 {
        let (left, right) = (belief[0], belief[1]);
        match action {
            TigerAction::Listen => self.listen_reward,
            TigerAction::OpenLeft => left * self.tiger_reward + right * self.treasure_reward,
            TigerAction::OpenRight => right * self.tiger_reward + left * self.treasure_reward,
        }
    }
}

/// The optimal Tiger policy in closed form (for the default parameters): listen until one side
/// was heard twice more than the other since the last opening, then open the other door. The
/// reference a solver's score on the same worlds is compared with.
#[derive(Clone, Copy, Debug, Default)]
pub struct OptimalPolicy {
    heard: i8,
}

impl OptimalPolicy {
    /// The optimal policy's report on `model` through [`evaluate`], with the exact filter (so
    /// the report carries the conditional estimate): the reference for a solver run on the
    /// same worlds, which `config.seed` fixes.
    pub fn evaluate(model: &Tiger, config: &EvalConfig) -> Result<EvalReport, EvalError> {
        evaluate(
            model,
            config,
            |_| OptimalPolicy::default(),
            Some(model),
            &|_, _| {},
        )
    }
}

impl OnlineSolver<Tiger> for OptimalPolicy {
    fn reset(&mut self) {
        self.heard = 0;
    }

    fn plan(
        &mut self,
        _belief: &ParticleBelief<TigerState>,
        _deadline: Instant,
    ) -> Planned<TigerAction> {
        Ok((counting_action(self.heard), PlanStats::default()))
    }

    fn advance(&mut self, action: TigerAction, observation: TigerObservation) {
        self.heard = next_heard(self.heard, action, observation);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn the_model_rollout_is_the_counting_policy_and_the_random_one_is_uniform() {
        use crate::Rollout;
        let model = Tiger::default();
        let mut rng = SimRng::seed_from_u64(3);
        let mut scratch = Vec::new();
        // Nothing heard yet: the counting (optimal) policy always listens.
        let state = TigerState {
            side: TigerSide::Left,
            heard: 0,
        };
        let mut counts = [0usize; 3];
        for _ in 0..3000 {
            let by_model = Rollout::Model.action(&model, &state, &mut scratch, &mut rng);
            assert_eq!(by_model, Some(TigerAction::Listen));
            let random = Rollout::Random
                .action(&model, &state, &mut scratch, &mut rng)
                .expect("an action");
            counts[match random {
                TigerAction::Listen => 0,
                TigerAction::OpenLeft => 1,
                TigerAction::OpenRight => 2,
            }] += 1;
        }
        for c in counts {
            assert!((900..1100).contains(&c), "{counts:?}");
        }
    }

    #[test]
    fn listening_is_accurate_at_the_configured_rate() {
        let model = Tiger::default();
        let mut rng = SimRng::seed_from_u64(1);
        let trials = 20_000;
        let mut correct = 0;
        for _ in 0..trials {
            let mut state = TigerState {
                side: TigerSide::Left,
                heard: 0,
            };
            let t = model.step(&mut state, TigerAction::Listen, &mut rng);
            assert_eq!(t.reward, -1.0);
            assert_eq!(state.side, TigerSide::Left);
            assert_eq!(state.heard.abs(), 1, "the summary records the observation");
            if t.observation == TigerObservation::HearLeft {
                correct += 1;
            }
        }
        let rate = correct as f64 / trials as f64;
        assert!((rate - 0.85).abs() < 0.01, "rate {rate}");
    }

    #[test]
    fn opening_pays_and_resets() {
        let model = Tiger::default();
        let mut rng = SimRng::seed_from_u64(2);
        let mut left_after = 0;
        for _ in 0..2000 {
            let left = TigerState {
                side: TigerSide::Left,
                heard: 2,
            };
            let mut state = left;
            assert_eq!(
                model
                    .step(&mut state, TigerAction::OpenRight, &mut rng)
                    .reward,
                10.0
            );
            assert_eq!(state.heard, 0);
            if state.side == TigerSide::Left {
                left_after += 1;
            }
            let mut state = left;
            assert_eq!(
                model
                    .step(&mut state, TigerAction::OpenLeft, &mut rng)
                    .reward,
                -100.0
            );
        }
        assert!(
            (800..1200).contains(&left_after),
            "reset not uniform: {left_after}"
        );
    }

    #[test]
    fn the_exact_belief_follows_bayes_and_resets_on_opening() {
        let model = Tiger::default();
        let mut belief = model.initial();
        model.update(&mut belief, TigerAction::Listen, TigerObservation::HearLeft);
        assert!((belief[0] - 0.85).abs() < 1e-12);
        model.update(&mut belief, TigerAction::Listen, TigerObservation::HearLeft);
        // 0.85^2 / (0.85^2 + 0.15^2)
        assert!((belief[0] - 0.7225 / 0.745).abs() < 1e-12);
        let open_right = model.expected_reward(&belief, TigerAction::OpenRight);
        assert!((open_right - (belief[0] * 10.0 - belief[1] * 100.0)).abs() < 1e-12);
        assert_eq!(model.expected_reward(&belief, TigerAction::Listen), -1.0);
        model.update(
            &mut belief,
            TigerAction::OpenRight,
            TigerObservation::HearRight,
        );
        assert_eq!(belief, vec![0.5, 0.5]);
    }
}
