//! A one-step bandit for solver tests: three arms with fixed payoffs, then the episode ends.
use std::time::{Duration, Instant};

use crate::belief::ParticleBelief;
use crate::model::{PomdpModel, SimRng, Transition};
use crate::{OnlineSolver, PlanStats};
use rand::Rng;

/// Arm `i` pays `payoffs[i]` plus uniform noise in [-1, 1], then terminates. The arms in
/// `preferred` are reported as the model's preferred actions.
pub(crate) struct Bandit {
    pub(crate) payoffs: Vec<f64>,
    pub(crate) preferred: Vec<usize>,
}

impl Bandit {
    /// Arms paying 1, 5 and 3, none preferred: arm 1 is best.
    pub(crate) fn three_arms() -> Bandit {
        Bandit {
            payoffs: vec![1.0, 5.0, 3.0],
            preferred: Vec::new(),
        }
    }
}

/// What `solver` picks on a bandit after planning for 20 ms.
pub(crate) fn best_arm<S: OnlineSolver<Bandit>>(solver: &mut S) -> (usize, PlanStats) {
    let belief = ParticleBelief::from_particles(vec![()]).expect("non-empty");
    solver
        .plan(&belief, Instant::now() + Duration::from_millis(20))
        .expect("plans")
}

impl PomdpModel for Bandit {
    type State = ();
    type Action = usize;
    type Observation = ();

    fn discount(&self) -> f64 {
        0.95
    }

    fn reward_range(&self) -> (f64, f64) {
        (-1.0, 11.0)
    }

    fn sample_initial_state(&self, _rng: &mut SimRng) {}

    fn step(&self, _state: &mut (), action: usize, rng: &mut SimRng) -> Transition<()> {
        let payoff = self.payoffs.get(action).copied().unwrap_or(0.0);
        Transition {
            observation: (),
            reward: payoff + rng.random_range(-1.0..1.0),
            terminal: true,
        }
    }

    fn legal_actions(&self, _state: &(), out: &mut Vec<usize>) {
        out.clear();
        out.extend(0..self.payoffs.len());
    }

    fn preferred_actions(&self, _state: &(), out: &mut Vec<usize>) {
        out.clear();
        out.extend(self.preferred.iter().copied());
    }
}
