//! Unweighted particle beliefs and their update after a real step.

use std::time::Instant;

use rand::Rng;

use crate::model::{PomdpModel, SimRng};

/// How a belief update ended. Reported so callers can see when the filter had to improvise.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum UpdateOutcome {
    /// Importance resampling with the model's observation likelihood.
    Resampled,
    /// Rejection sampling produced the full particle count.
    Rejection,
    /// Rejection sampling found some but too few consistent particles; the rest were
    /// reinvigorated by duplicating consistent ones (each duplicate is then stepped with fresh
    /// randomness by the planner, so duplicates diverge).
    Reinvigorated,
    /// No particle explained the observation: the belief was replaced by the predicted
    /// (transition-only) particles so planning can continue. Never fatal.
    Deprived,
}

/// A belief represented by equally weighted state particles.
#[derive(Clone, Debug)]
pub struct ParticleBelief<S> {
    particles: Vec<S>,
    scratch: Vec<S>,
    weights: Vec<f64>,
}

impl<S: Clone> ParticleBelief<S> {
    /// A belief from explicit particles. Returns `None` when `particles` is empty, because an
    /// empty belief cannot be sampled.
    pub fn from_particles(particles: Vec<S>) -> Option<Self> {
        if particles.is_empty() {
            return None;
        }
        Some(Self {
            particles,
            scratch: Vec::new(),
            weights: Vec::new(),
        })
    }

    /// `count` (at least 1) particles drawn from the model's initial belief.
    pub fn from_initial<M: PomdpModel<State = S>>(
        model: &M,
        count: usize,
        rng: &mut SimRng,
    ) -> Self {
        let particles = (0..count.max(1))
            .map(|_| model.sample_initial_state(rng))
            .collect();
        Self {
            particles,
            scratch: Vec::new(),
            weights: Vec::new(),
        }
    }

    /// The particles (never empty).
    pub fn particles(&self) -> &[S] {
        &self.particles
    }

    /// Number of particles.
    pub fn len(&self) -> usize {
        self.particles.len()
    }

    /// Always false: a belief holds at least one particle.
    pub fn is_empty(&self) -> bool {
        self.particles.is_empty()
    }

    /// A uniformly drawn particle.
    pub fn sample<'a>(&'a self, rng: &mut SimRng) -> &'a S {
        &self.particles[rng.random_range(0..self.particles.len())]
    }

    /// Bayes update after executing `action` and receiving `observation`, keeping the particle
    /// count. Uses importance resampling when the model provides likelihoods, rejection sampling
    /// otherwise; rejection stops at `deadline` or after `20 x count` tries.
    pub fn update<M: PomdpModel<State = S>>(
        &mut self,
        model: &M,
        action: M::Action,
        observation: M::Observation,
        rng: &mut SimRng,
        deadline: Instant,
    ) -> UpdateOutcome {
        let count = self.particles.len();
        if self.update_by_importance(model, action, observation, rng) {
            self.rejuvenate(model, rng);
            return UpdateOutcome::Resampled;
        }
        self.scratch.clear();
        let max_tries = count.saturating_mul(20);
        let mut tries = 0usize;
        while self.scratch.len() < count && tries < max_tries {
            // The clock is read every 64 tries: cheap, and the update cannot overrun by more
            // than 64 model steps.
            if tries.is_multiple_of(64) && Instant::now() >= deadline {
                break;
            }
            tries += 1;
            let mut state = self.sample(rng).clone();
            let transition = model.step(&mut state, action, rng);
            if transition.observation == observation {
                self.scratch.push(state);
            }
        }
        let accepted = self.scratch.len();
        let outcome = if accepted >= count {
            UpdateOutcome::Rejection
        } else if accepted > 0 {
            while self.scratch.len() < count {
                let pick = rng.random_range(0..accepted);
                let duplicate = self.scratch[pick].clone();
                self.scratch.push(duplicate);
            }
            UpdateOutcome::Reinvigorated
        } else {
            for i in 0..count {
                let mut state = self.particles[i].clone();
                model.step(&mut state, action, rng);
                self.scratch.push(state);
            }
            UpdateOutcome::Deprived
        };
        std::mem::swap(&mut self.particles, &mut self.scratch);
        self.rejuvenate(model, rng);
        outcome
    }

    /// Lets the model redraw each particle's hidden part from the posterior its history
    /// implies, so the duplicates resampling made diverge again (see
    /// [`PomdpModel::rejuvenate`]).
    fn rejuvenate<M: PomdpModel<State = S>>(&mut self, model: &M, rng: &mut SimRng) {
        for particle in &mut self.particles {
            if !model.rejuvenate(particle, rng) {
                // The model has no rejuvenation (or nothing to redraw): every particle would
                // answer the same, so stop asking.
                break;
            }
        }
    }

    /// Sampling-importance-resampling; false when the model gives no likelihoods or every
    /// likelihood is zero.
    fn update_by_importance<M: PomdpModel<State = S>>(
        &mut self,
        model: &M,
        action: M::Action,
        observation: M::Observation,
        rng: &mut SimRng,
    ) -> bool {
        let count = self.particles.len();
        self.scratch.clear();
        self.weights.clear();
        let mut total = 0.0;
        for i in 0..count {
            let mut state = self.particles[i].clone();
            let Some(likelihood) =
                model.step_with_observation(&mut state, action, observation, rng)
            else {
                return false;
            };
            let likelihood = if likelihood.is_finite() && likelihood > 0.0 {
                likelihood
            } else {
                0.0
            };
            total += likelihood;
            self.weights.push(total);
            self.scratch.push(state);
        }
        if total <= 0.0 {
            return false;
        }
        // Systematic resampling: one uniform offset, count evenly spaced pointers.
        let step = total / count as f64;
        let mut pointer = rng.random::<f64>() * step;
        let mut source = 0usize;
        let mut resampled = Vec::new();
        std::mem::swap(&mut resampled, &mut self.particles);
        resampled.clear();
        for _ in 0..count {
            while source + 1 < count && self.weights[source] <= pointer {
                source += 1;
            }
            resampled.push(self.scratch[source].clone());
            pointer += step;
        }
        self.particles = resampled;
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::models::tiger::{Tiger, TigerAction, TigerObservation, TigerSide, TigerState};
    use rand::SeedableRng;
    use std::time::Duration;

    /// Particles that put the tiger behind the left door.
    fn tiger_on_the_left(belief: &ParticleBelief<TigerState>) -> usize {
        belief
            .particles()
            .iter()
            .filter(|s| s.side == TigerSide::Left)
            .count()
    }

    #[test]
    fn two_consistent_listens_concentrate_the_tiger_belief() {
        let model = Tiger::default();
        let mut rng = SimRng::seed_from_u64(3);
        let mut belief = ParticleBelief::from_initial(&model, 4000, &mut rng);
        let deadline = Instant::now() + Duration::from_secs(1);
        for _ in 0..2 {
            let outcome = belief.update(
                &model,
                TigerAction::Listen,
                TigerObservation::HearLeft,
                &mut rng,
                deadline,
            );
            assert_eq!(outcome, UpdateOutcome::Resampled);
        }
        let left = tiger_on_the_left(&belief);
        let fraction = left as f64 / belief.len() as f64;
        // Exact posterior: 0.85^2 / (0.85^2 + 0.15^2) = 0.9698.
        assert!((fraction - 0.9698).abs() < 0.02, "fraction {fraction}");
    }

    /// Tiger without likelihoods and with `u8` observations, to drive the rejection path.
    struct OpaqueTiger(Tiger);

    impl PomdpModel for OpaqueTiger {
        type State = TigerState;
        type Action = TigerAction;
        type Observation = u8;
        fn discount(&self) -> f64 {
            self.0.discount()
        }
        fn reward_range(&self) -> (f64, f64) {
            self.0.reward_range()
        }
        fn sample_initial_state(&self, rng: &mut SimRng) -> TigerState {
            self.0.sample_initial_state(rng)
        }
        fn step(
            &self,
            s: &mut TigerState,
            a: TigerAction,
            rng: &mut SimRng,
        ) -> crate::Transition<u8> {
            let t = self.0.step(s, a, rng);
            crate::Transition {
                observation: u8::from(t.observation == TigerObservation::HearRight),
                reward: t.reward,
                terminal: t.terminal,
            }
        }
        fn legal_actions(&self, s: &TigerState, out: &mut Vec<TigerAction>) {
            self.0.legal_actions(s, out)
        }
    }

    #[test]
    fn rejection_filters_and_an_impossible_observation_never_empties_the_belief() {
        let model = OpaqueTiger(Tiger::default());
        let mut rng = SimRng::seed_from_u64(9);
        let mut belief = ParticleBelief::from_initial(&model, 2000, &mut rng);
        let deadline = Instant::now() + Duration::from_secs(1);
        let outcome = belief.update(&model, TigerAction::Listen, 0, &mut rng, deadline);
        assert_eq!(outcome, UpdateOutcome::Rejection);
        let left = tiger_on_the_left(&belief);
        assert!((left as f64 / 2000.0 - 0.85).abs() < 0.03, "left {left}");
        // Observation 7 never happens: the filter must keep going instead of dying.
        let outcome = belief.update(&model, TigerAction::Listen, 7, &mut rng, deadline);
        assert_eq!(outcome, UpdateOutcome::Deprived);
        assert_eq!(belief.len(), 2000);
    }

    #[test]
    fn empty_particles_are_rejected() {
        assert!(ParticleBelief::<u8>::from_particles(Vec::new()).is_none());
    }
}
