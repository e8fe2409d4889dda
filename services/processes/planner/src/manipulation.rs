//! The manipulation POMDP of the paper (Sec. III-A and V-B) over one belief, as a generative
//! model for the anytime solvers of `jumble-pomdp`.
//!
//! A state is one composition particle of the belief (its object hypotheses) together with what
//! planning has done to it: which hypotheses were moved, which grasps failed since the last
//! successful move, and, with hallucination, which hidden objects exist behind which hypotheses
//! and what colour they are (drawn from the sampler's hidden-object records when the state is
//! sampled). An action grasps with one grasp of the restricted action set (Eq. 3) and puts what
//! it lifts at a destination; a grasp acts on the hypothesis of the particle it is most likely
//! to lift (Sec. V-B1), succeeds with the grasp model's probability, and a failed grasp cannot
//! succeed again until something else has moved (the occlusion it was planned for may then have
//! changed; the real history rule is already in the success matrix). The observation is which
//! hypothesis moved (or that nothing did) and, after a move, the colour of the object revealed
//! behind it, if any (Sec. V-B2). An object revealed during planning has no synthesised grasp;
//! it is grasped with a fixed success probability, and only inside the plan: the executed first
//! action is always a real grasp of the restricted set, or stop.
//!
//! Rewards are the task's rule [`jumble_types::reward`], the one the simulator scores with.

use jumble_pomdp::{PomdpModel, SimRng, Transition};
use jumble_types::{Destination, Task};
use rand::Rng;
use serde::{Deserialize, Serialize};

/// Hypotheses a problem may hold (moved sets are 64-bit masks).
pub const MAX_HYPOTHESES: usize = 64;
/// Grasps a problem may hold (failed sets are 32-bit masks; the paper's set has 20).
pub const MAX_GRASPS: usize = 32;

/// The destinations the model plans with, per task. The green box is left out on purpose: it
/// earns nothing in either task (the same as moving aside, [`Destination::Away`]), so offering
/// it would only widen the action set the solvers search.
fn destinations(task: Task) -> &'static [Destination] {
    match task {
        Task::Clearing => &[Destination::Away],
        Task::Search => &[Destination::RedBox, Destination::Away],
    }
}

/// A POMDP action.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ManipulationAction {
    /// Grasp number `grasp` of the restricted action set, put what it lifts at `to`.
    Grasp {
        /// Index into [`ManipulationProblem::grasps`].
        grasp: u8,
        /// Destination (one of the task's planned destinations).
        to: Destination,
    },
    /// Grasp the object revealed behind hypothesis `behind` (only legal once revealed).
    GraspRevealed {
        /// The hypothesis that hid it.
        behind: u8,
        /// Destination (one of the task's planned destinations).
        to: Destination,
    },
    /// End the episode.
    Stop,
}

/// What a move revealed behind the moved hypothesis.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Revealed {
    /// No object was hidden there.
    Nothing,
    /// An object that is not red.
    NotRed,
    /// A red object.
    Red,
}

/// A POMDP observation.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ManipulationObservation {
    /// The grasp lifted nothing.
    Failed,
    /// Hypothesis `hypothesis` moved; `behind` is what its removal uncovered.
    Moved {
        /// Index into the problem's hypotheses.
        hypothesis: u8,
        /// What was uncovered.
        behind: Revealed,
    },
    /// A revealed object moved.
    MovedRevealed,
    /// The episode ended.
    Stopped,
}

/// One planning state.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ManipulationState {
    particle: u32,
    moved: u64,
    failed: u32,
    hidden: u64,
    hidden_red: u64,
    revealed: u64,
    stopped: bool,
}

/// A hidden object behind a hypothesis of one particle (Sec. IV-D).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct HiddenObject {
    /// Index of the hypothesis hiding it.
    pub behind: usize,
    /// Probability that it exists.
    pub p_exists: f64,
    /// Probability that it is red, given that it exists.
    pub p_red: f64,
}

/// One composition particle.
#[derive(Clone, Debug, PartialEq)]
pub struct ProblemParticle {
    /// Weight (normalised by the model).
    pub weight: f64,
    /// Indices of its hypotheses.
    pub hypotheses: Vec<usize>,
    /// Hidden objects behind its hypotheses (empty without hallucination).
    pub hidden: Vec<HiddenObject>,
}

/// The data of one planning problem, built by the planner from a belief.
#[derive(Clone, Debug, PartialEq)]
pub struct ManipulationProblem {
    /// Reward structure.
    pub task: Task,
    /// Per hypothesis: observed red (search's reward).
    pub red: Vec<bool>,
    /// Grasps of the restricted action set: `success[g * red.len() + h]` is the probability
    /// that grasp `g` lifts hypothesis `h`.
    pub success: Vec<f32>,
    /// Number of grasps.
    pub grasps: usize,
    /// The belief's particles.
    pub particles: Vec<ProblemParticle>,
}

/// Settings of the model the paper leaves open.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ManipulationConfig {
    /// Discount per move.
    pub discount: f64,
    /// Success probability of grasping an object revealed during planning (it has no
    /// synthesised grasp yet; 0.7 is about the success rate of first grasps in the simulated
    /// clearing runs).
    pub revealed_grasp_success: f64,
}

impl Default for ManipulationConfig {
    fn default() -> Self {
        ManipulationConfig {
            discount: 0.95,
            revealed_grasp_success: 0.7,
        }
    }
}

/// A problem that cannot be planned on.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ManipulationError {
    /// Too many hypotheses or grasps, or none.
    #[error("{what}: {count} (allowed 1..={max})")]
    Size {
        /// What is out of range.
        what: &'static str,
        /// How many there are.
        count: usize,
        /// The limit.
        max: usize,
    },
    /// The success table does not match the sizes.
    #[error("success table has {got} entries, expected {grasps} grasps x {hypotheses} hypotheses")]
    SuccessShape {
        /// Entries given.
        got: usize,
        /// Grasps.
        grasps: usize,
        /// Hypotheses.
        hypotheses: usize,
    },
    /// A number outside its range.
    #[error("{what} = {value} is outside [0, 1] or not finite")]
    Probability {
        /// Which number.
        what: &'static str,
        /// Its value.
        value: f64,
    },
    /// A particle refers to a hypothesis that does not exist.
    #[error("particle {particle} refers to hypothesis {hypothesis} of {hypotheses}")]
    Hypothesis {
        /// Particle index.
        particle: usize,
        /// The bad index.
        hypothesis: usize,
        /// Number of hypotheses.
        hypotheses: usize,
    },
    /// The belief has no particle.
    #[error("the belief has no particle")]
    NoParticles,
    /// Weights are negative, not finite, or all zero.
    #[error("particle weights must be finite, non-negative and not all zero")]
    Weights,
    /// The discount is not in (0, 1].
    #[error("discount {0} must be in (0, 1]")]
    Discount(f64),
}

/// The generative model.
#[derive(Clone, Debug)]
pub struct ManipulationPomdp {
    task: Task,
    red: u64,
    hypotheses: usize,
    grasps: usize,
    success: Vec<f32>,
    cumulative: Vec<f64>,
    particle_hypotheses: Vec<u64>,
    hidden: Vec<Vec<HiddenObject>>,
    config: ManipulationConfig,
}

fn check_probability(what: &'static str, value: f64) -> Result<(), ManipulationError> {
    if value.is_finite() && (0.0..=1.0).contains(&value) {
        Ok(())
    } else {
        Err(ManipulationError::Probability { what, value })
    }
}

impl ManipulationPomdp {
    /// Validates `problem` and builds the model.
    pub fn new(
        problem: ManipulationProblem,
        config: ManipulationConfig,
    ) -> Result<Self, ManipulationError> {
        let hypotheses = problem.red.len();
        if hypotheses == 0 || hypotheses > MAX_HYPOTHESES {
            return Err(ManipulationError::Size {
                what: "hypotheses",
                count: hypotheses,
                max: MAX_HYPOTHESES,
            });
        }
        if problem.grasps == 0 || problem.grasps > MAX_GRASPS {
            return Err(ManipulationError::Size {
                what: "grasps",
                count: problem.grasps,
                max: MAX_GRASPS,
            });
        }
        if problem.success.len() != problem.grasps * hypotheses {
            return Err(ManipulationError::SuccessShape {
                got: problem.success.len(),
                grasps: problem.grasps,
                hypotheses,
            });
        }
        for &p in &problem.success {
            check_probability("grasp success", p as f64)?;
        }
        if !(config.discount > 0.0 && config.discount <= 1.0) {
            return Err(ManipulationError::Discount(config.discount));
        }
        check_probability("revealed_grasp_success", config.revealed_grasp_success)?;
        if problem.particles.is_empty() {
            return Err(ManipulationError::NoParticles);
        }
        let mut cumulative = Vec::with_capacity(problem.particles.len());
        let mut total = 0.0;
        let mut particle_hypotheses = Vec::with_capacity(problem.particles.len());
        let mut hidden = Vec::with_capacity(problem.particles.len());
        for (k, particle) in problem.particles.into_iter().enumerate() {
            if !(particle.weight.is_finite() && particle.weight >= 0.0) {
                return Err(ManipulationError::Weights);
            }
            total += particle.weight;
            cumulative.push(total);
            let mut mask = 0u64;
            for &h in &particle.hypotheses {
                if h >= hypotheses {
                    return Err(ManipulationError::Hypothesis {
                        particle: k,
                        hypothesis: h,
                        hypotheses,
                    });
                }
                mask |= 1 << h;
            }
            for object in &particle.hidden {
                if object.behind >= hypotheses || mask & (1 << object.behind) == 0 {
                    return Err(ManipulationError::Hypothesis {
                        particle: k,
                        hypothesis: object.behind,
                        hypotheses,
                    });
                }
                check_probability("hidden p_exists", object.p_exists)?;
                check_probability("hidden p_red", object.p_red)?;
            }
            particle_hypotheses.push(mask);
            hidden.push(particle.hidden);
        }
        if total <= 0.0 || !total.is_finite() {
            return Err(ManipulationError::Weights);
        }
        let red = problem
            .red
            .iter()
            .enumerate()
            .fold(0u64, |m, (h, &r)| if r { m | 1 << h } else { m });
        Ok(ManipulationPomdp {
            task: problem.task,
            red,
            hypotheses,
            grasps: problem.grasps,
            success: problem.success,
            cumulative,
            particle_hypotheses,
            hidden,
            config,
        })
    }

    /// Number of grasps in the action set.
    pub fn grasps(&self) -> usize {
        self.grasps
    }

    fn reward(&self, red: bool, to: Destination) -> f64 {
        f64::from(jumble_types::reward(self.task, red, to))
    }

    /// Whether hypothesis `h` was observed red.
    fn is_red(&self, h: usize) -> bool {
        self.red & (1 << h) != 0
    }

    /// The hypothesis still on the table that grasp `grasp` is most likely to lift in `state`,
    /// with that probability.
    fn target(&self, state: &ManipulationState, grasp: usize) -> Option<(usize, f64)> {
        let row = &self.success[grasp * self.hypotheses..(grasp + 1) * self.hypotheses];
        let mut remaining = self.particle_hypotheses[state.particle as usize] & !state.moved;
        let mut best: Option<(usize, f64)> = None;
        while remaining != 0 {
            let h = remaining.trailing_zeros() as usize;
            remaining &= remaining - 1;
            let p = row[h] as f64;
            if p > 0.0 && best.is_none_or(|(_, q)| p > q) {
                best = Some((h, p));
            }
        }
        best
    }

    /// The greedy choice in `state`: the move with the highest expected immediate reward, where
    /// moving a non-red object aside in search is worth a little (it may uncover something).
    fn greedy(&self, state: &ManipulationState) -> ManipulationAction {
        const ASIDE: f64 = 0.05;
        let mut best = (ManipulationAction::Stop, 0.0);
        for g in 0..self.grasps {
            if state.failed & (1 << g) != 0 {
                continue;
            }
            if let Some((h, p)) = self.target(state, g) {
                let (to, value) = self.best_destination(self.is_red(h), p, ASIDE);
                if value > best.1 {
                    best = (ManipulationAction::Grasp { grasp: g as u8, to }, value);
                }
            }
        }
        let mut revealed = state.revealed;
        while revealed != 0 {
            let h = revealed.trailing_zeros() as usize;
            revealed &= revealed - 1;
            let red = state.hidden_red & (1 << h) != 0;
            let (to, value) = self.best_destination(red, self.config.revealed_grasp_success, ASIDE);
            if value > best.1 {
                best = (
                    ManipulationAction::GraspRevealed {
                        behind: h as u8,
                        to,
                    },
                    value,
                );
            }
        }
        best.0
    }

    /// Where an object lifted with probability `p` is best put, and the expected reward of
    /// doing so; a move that earns nothing is worth `p * aside` instead (moving aside may
    /// uncover something).
    fn best_destination(&self, red: bool, p: f64, aside: f64) -> (Destination, f64) {
        let mut best = (Destination::Away, f64::NEG_INFINITY);
        for &to in destinations(self.task) {
            let reward = self.reward(red, to);
            if reward > best.1 {
                best = (to, reward);
            }
        }
        let (to, reward) = best;
        if reward > 0.0 {
            (to, p * reward)
        } else {
            (to, p * aside)
        }
    }
}

/// Moving hypothesis `h` uncovers the object hidden behind it, if the state has one.
fn reveal_behind(state: &mut ManipulationState, h: usize) -> Revealed {
    let bit = 1u64 << h;
    if state.hidden & bit == 0 {
        return Revealed::Nothing;
    }
    state.revealed |= bit;
    if state.hidden_red & bit != 0 {
        Revealed::Red
    } else {
        Revealed::NotRed
    }
}

impl PomdpModel for ManipulationPomdp {
    type State = ManipulationState;
    type Action = ManipulationAction;
    type Observation = ManipulationObservation;

    fn discount(&self) -> f64 {
        self.config.discount
    }

    fn reward_range(&self) -> (f64, f64) {
        match self.task {
            Task::Clearing => (0.0, 1.0),
            Task::Search => (-1.0, 1.0),
        }
    }

    fn sample_initial_state(&self, rng: &mut SimRng) -> ManipulationState {
        let total = *self.cumulative.last().unwrap_or(&1.0);
        let u = rng.random::<f64>() * total;
        let particle = self
            .cumulative
            .partition_point(|&c| c <= u)
            .min(self.cumulative.len() - 1);
        let (mut hidden, mut hidden_red) = (0u64, 0u64);
        for object in &self.hidden[particle] {
            let bit = 1u64 << object.behind;
            // Several records behind one hypothesis count as one object that exists if any does.
            if hidden & bit == 0 && rng.random::<f64>() < object.p_exists {
                hidden |= bit;
                if rng.random::<f64>() < object.p_red {
                    hidden_red |= bit;
                }
            }
        }
        ManipulationState {
            particle: particle as u32,
            moved: 0,
            failed: 0,
            hidden,
            hidden_red,
            revealed: 0,
            stopped: false,
        }
    }

    fn step(
        &self,
        state: &mut ManipulationState,
        action: ManipulationAction,
        rng: &mut SimRng,
    ) -> Transition<ManipulationObservation> {
        let failed = Transition {
            observation: ManipulationObservation::Failed,
            reward: 0.0,
            terminal: false,
        };
        if state.stopped {
            return Transition {
                observation: ManipulationObservation::Stopped,
                reward: 0.0,
                terminal: true,
            };
        }
        match action {
            ManipulationAction::Stop => {
                state.stopped = true;
                Transition {
                    observation: ManipulationObservation::Stopped,
                    reward: 0.0,
                    terminal: true,
                }
            }
            ManipulationAction::Grasp { grasp, to } => {
                let g = grasp as usize;
                if g >= self.grasps || state.failed & (1 << g) != 0 {
                    return failed;
                }
                match self.target(state, g) {
                    Some((h, p)) if rng.random::<f64>() < p => {
                        state.moved |= 1 << h;
                        state.failed = 0;
                        let behind = reveal_behind(state, h);
                        Transition {
                            observation: ManipulationObservation::Moved {
                                hypothesis: h as u8,
                                behind,
                            },
                            reward: self.reward(self.is_red(h), to),
                            terminal: false,
                        }
                    }
                    _ => {
                        state.failed |= 1 << g;
                        failed
                    }
                }
            }
            ManipulationAction::GraspRevealed { behind, to } => {
                let bit = 1u64.checked_shl(behind as u32).unwrap_or(0);
                if state.revealed & bit == 0 {
                    return failed;
                }
                if rng.random::<f64>() < self.config.revealed_grasp_success {
                    state.revealed &= !bit;
                    state.hidden &= !bit;
                    state.failed = 0;
                    Transition {
                        observation: ManipulationObservation::MovedRevealed,
                        reward: self.reward(state.hidden_red & bit != 0, to),
                        terminal: false,
                    }
                } else {
                    failed
                }
            }
        }
    }

    fn legal_actions(&self, state: &ManipulationState, out: &mut Vec<ManipulationAction>) {
        out.clear();
        for g in 0..self.grasps {
            for &to in destinations(self.task) {
                out.push(ManipulationAction::Grasp { grasp: g as u8, to });
            }
        }
        let mut revealed = state.revealed;
        while revealed != 0 {
            let h = revealed.trailing_zeros();
            revealed &= revealed - 1;
            for &to in destinations(self.task) {
                out.push(ManipulationAction::GraspRevealed {
                    behind: h as u8,
                    to,
                });
            }
        }
        out.push(ManipulationAction::Stop);
    }

    /// Half greedy (the best expected immediate reward in this state), half a random grasp
    /// put where its target in this state belongs; stop when nothing can be lifted.
    fn rollout_action(
        &self,
        state: &ManipulationState,
        _scratch: &mut Vec<ManipulationAction>,
        rng: &mut SimRng,
    ) -> Option<ManipulationAction> {
        if state.stopped {
            return None;
        }
        if rng.random::<bool>() {
            return Some(self.greedy(state));
        }
        let g = rng.random_range(0..self.grasps);
        match self.target(state, g) {
            Some((h, p)) if state.failed & (1 << g) == 0 => {
                let (to, _) = self.best_destination(self.is_red(h), p, 0.0);
                Some(ManipulationAction::Grasp { grasp: g as u8, to })
            }
            _ => Some(self.greedy(state)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use jumble_pomdp::{OnlineSolver, ParticleBelief, Pomcp, PomcpConfig, Ppgi, PpgiConfig};
    use rand::SeedableRng;
    use std::time::{Duration, Instant};

    fn particle(weight: f64, hypotheses: &[usize]) -> ProblemParticle {
        ProblemParticle {
            weight,
            hypotheses: hypotheses.to_vec(),
            hidden: Vec::new(),
        }
    }

    /// Search: hypothesis 0 is a tall non-red occluder (grasp 0 lifts it surely); hypothesis 1
    /// is a non-red brick that nothing hides (grasp 1). Behind the occluder a hidden object
    /// exists with probability 0.9 and is red with probability 0.8.
    fn occluder_problem(hallucinate: bool) -> ManipulationProblem {
        let mut p = particle(1.0, &[0, 1]);
        if hallucinate {
            p.hidden.push(HiddenObject {
                behind: 0,
                p_exists: 0.9,
                p_red: 0.8,
            });
        }
        ManipulationProblem {
            task: Task::Search,
            red: vec![false, false],
            success: vec![1.0, 0.0, 0.0, 0.9],
            grasps: 2,
            particles: vec![p],
        }
    }

    fn plan_with<S: OnlineSolver<ManipulationPomdp>>(
        model: &ManipulationPomdp,
        solver: &mut S,
        budget_ms: u64,
    ) -> ManipulationAction {
        let mut rng = SimRng::seed_from_u64(3);
        let belief = ParticleBelief::from_initial(model, 400, &mut rng);
        let deadline = Instant::now() + Duration::from_millis(budget_ms);
        solver.plan(&belief, deadline).expect("plans").0
    }

    #[test]
    fn a_grasp_lifts_the_most_likely_hypothesis_of_the_particle_and_a_failure_sticks() {
        let problem = ManipulationProblem {
            task: Task::Clearing,
            red: vec![false, false],
            // Grasp 0 lifts hypothesis 0 with 0.3 and hypothesis 1 with 0.6.
            success: vec![0.3, 0.6],
            grasps: 1,
            particles: vec![particle(1.0, &[0, 1])],
        };
        let model = ManipulationPomdp::new(problem, ManipulationConfig::default()).expect("ok");
        let mut rng = SimRng::seed_from_u64(1);
        let (mut moved_1, mut trials) = (0, 0);
        for _ in 0..4000 {
            let mut state = model.sample_initial_state(&mut rng);
            let action = ManipulationAction::Grasp {
                grasp: 0,
                to: Destination::Away,
            };
            let t = model.step(&mut state, action, &mut rng);
            trials += 1;
            match t.observation {
                ManipulationObservation::Moved { hypothesis, .. } => {
                    assert_eq!(hypothesis, 1, "acts on the likelier target");
                    assert_eq!(t.reward, 1.0);
                    moved_1 += 1;
                }
                ManipulationObservation::Failed => {
                    let again = model.step(&mut state, action, &mut rng);
                    assert_eq!(again.observation, ManipulationObservation::Failed);
                }
                other => panic!("unexpected {other:?}"),
            }
        }
        let rate = moved_1 as f64 / trials as f64;
        assert!((rate - 0.6).abs() < 0.03, "success rate {rate}");
    }

    #[test]
    fn bad_problems_are_refused() {
        let good = occluder_problem(true);
        let config = ManipulationConfig::default();
        let mut p = good.clone();
        p.success.pop();
        assert!(matches!(
            ManipulationPomdp::new(p, config),
            Err(ManipulationError::SuccessShape { .. })
        ));
        let mut p = good.clone();
        p.success[0] = 1.5;
        assert!(matches!(
            ManipulationPomdp::new(p, config),
            Err(ManipulationError::Probability { .. })
        ));
        let mut p = good.clone();
        p.particles[0].hypotheses.push(7);
        assert!(matches!(
            ManipulationPomdp::new(p, config),
            Err(ManipulationError::Hypothesis { .. })
        ));
        let mut p = good.clone();
        p.particles[0].weight = f64::NAN;
        assert_eq!(
            ManipulationPomdp::new(p, config).unwrap_err(),
            ManipulationError::Weights
        );
        let mut p = good.clone();
        p.particles.clear();
        assert_eq!(
            ManipulationPomdp::new(p, config).unwrap_err(),
            ManipulationError::NoParticles
        );
        let mut p = good.clone();
        p.red = vec![false; 65];
        assert!(matches!(
            ManipulationPomdp::new(p, config),
            Err(ManipulationError::Size { .. })
        ));
        assert!(
            ManipulationPomdp::new(
                good,
                ManipulationConfig {
                    discount: 0.0,
                    ..config
                }
            )
            .is_err()
        );
    }

    /// Fig. 17: with hallucination, removing the occluder is worth it (a red object is likely
    /// behind it); without, nothing red is known to exist and moving things earns nothing.
    #[test]
    fn hallucination_makes_removing_the_occluder_worth_it() {
        for hallucinate in [false, true] {
            let model = ManipulationPomdp::new(
                occluder_problem(hallucinate),
                ManipulationConfig::default(),
            )
            .expect("ok");
            let mut ppgi = Ppgi::new(
                &model,
                PpgiConfig {
                    width: 3,
                    depth: 4,
                    leaf_rollout_steps: 2,
                    ..PpgiConfig::default()
                },
            );
            let mut pomcp = Pomcp::new(&model, PomcpConfig::default());
            for action in [
                plan_with(&model, &mut ppgi, 150),
                plan_with(&model, &mut pomcp, 150),
            ] {
                if hallucinate {
                    assert_eq!(
                        action,
                        ManipulationAction::Grasp {
                            grasp: 0,
                            to: Destination::Away
                        },
                        "the occluder goes aside first"
                    );
                } else {
                    assert!(
                        !matches!(
                            action,
                            ManipulationAction::Grasp {
                                to: Destination::RedBox,
                                ..
                            }
                        ),
                        "nothing red: {action:?}"
                    );
                }
            }
        }
    }

    /// Composition uncertainty: in 40% of the belief grasp 0 lifts a red object and in 60% a
    /// non-red one; grasp 1 lifts a red object surely. With discount 0.8 the values are: grasp 1
    /// into the box first 0.95; grasp 0 aside first (to learn which composition holds) 0.76;
    /// grasp 0 into the box first 0.58. Both solvers box grasp 1's object first.
    #[test]
    fn the_sure_red_object_goes_in_the_box_first() {
        let problem = ManipulationProblem {
            task: Task::Search,
            red: vec![true, false, true],
            success: vec![0.9, 0.9, 0.0, 0.0, 0.0, 0.95],
            grasps: 2,
            particles: vec![particle(0.4, &[0, 2]), particle(0.6, &[1, 2])],
        };
        let config = ManipulationConfig {
            discount: 0.8,
            ..ManipulationConfig::default()
        };
        let model = ManipulationPomdp::new(problem, config).expect("ok");
        let mut ppgi = Ppgi::new(&model, PpgiConfig::default());
        let mut pomcp = Pomcp::new(&model, PomcpConfig::default());
        for action in [
            plan_with(&model, &mut ppgi, 150),
            plan_with(&model, &mut pomcp, 150),
        ] {
            assert_eq!(
                action,
                ManipulationAction::Grasp {
                    grasp: 1,
                    to: Destination::RedBox
                }
            );
        }
    }

    #[test]
    fn a_revealed_object_can_be_grasped_only_after_it_was_revealed() {
        let model = ManipulationPomdp::new(occluder_problem(true), ManipulationConfig::default())
            .expect("ok");
        let mut rng = SimRng::seed_from_u64(9);
        let mut legal = Vec::new();
        let mut state = ManipulationState {
            particle: 0,
            moved: 0,
            failed: 0,
            hidden: 1,
            hidden_red: 1,
            revealed: 0,
            stopped: false,
        };
        model.legal_actions(&state, &mut legal);
        assert!(
            !legal
                .iter()
                .any(|a| matches!(a, ManipulationAction::GraspRevealed { .. }))
        );
        let reveal = ManipulationAction::GraspRevealed {
            behind: 0,
            to: Destination::RedBox,
        };
        assert_eq!(
            model.step(&mut state, reveal, &mut rng).observation,
            ManipulationObservation::Failed
        );
        let t = model.step(
            &mut state,
            ManipulationAction::Grasp {
                grasp: 0,
                to: Destination::Away,
            },
            &mut rng,
        );
        assert_eq!(
            t.observation,
            ManipulationObservation::Moved {
                hypothesis: 0,
                behind: Revealed::Red
            }
        );
        assert_eq!(t.reward, 0.0);
        model.legal_actions(&state, &mut legal);
        assert!(legal.contains(&reveal));
        let mut reward = 0.0;
        for _ in 0..50 {
            let t = model.step(&mut state, reveal, &mut rng);
            reward += t.reward;
            if t.observation == ManipulationObservation::MovedRevealed {
                break;
            }
        }
        assert_eq!(reward, 1.0);
        assert_eq!(state.revealed, 0);
    }
}
