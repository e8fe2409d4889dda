//! The manipulation POMDP of the paper (Sec. III-A and V-B) over one belief, as a generative
//! model for the anytime solvers of `jumble-pomdp`.
//!
//! A state is one composition particle of the belief (its object hypotheses) together with
//! what is true but unseen and what planning has done to it:
//!
//! - the true colour of each hypothesis (fully red or not), drawn from the occlusion-dependent
//!   [`ColourModel`], and for a not fully red hypothesis that looks red the occlusion below
//!   which its hidden other colour shows;
//! - with hallucination, which hidden objects exist behind which hypotheses and their colour
//!   (drawn once per state from the sampler's probabilities);
//! - which hypotheses were moved, which grasps failed, and how many moves the episode has left.
//!
//! An action grasps with one grasp of the restricted action set (Eq. 3) and puts what it lifts
//! at a destination. It acts on the hypothesis of the particle it is most likely to lift
//! (Sec. V-B1), and succeeds with the grasp model's probability **in the current state**:
//! moving a hypothesis uncovers the border it occluded (the occlusion of every hypothesis is
//! recomputed from the per-patch occluders of the belief) and clears the way of the grasps it
//! blocked, so removing an occluder or a blocker has a modelled value. A failed grasp cannot
//! succeed again until something that occluded or blocked its own hypothesis moves (the
//! paper's history rule). Every attempt spends one of the episode's remaining moves; with none
//! left the episode ends, so a long shot costs the move it takes.
//!
//! The observation is which hypothesis moved (or that nothing did); after a move, the colour of
//! the object revealed behind it, if any, and whether the looks-red hypothesis it uncovered
//! most still looks red (Sec. V-B2: "the attributes of a limited number of objects behind the
//! moved object"). An object revealed during planning has no synthesised grasp; it is grasped
//! with a fixed success probability, and only inside the plan: the executed first action is
//! always a real grasp of the restricted set, or stop.
//!
//! Rewards are the task's rule [`jumble_types::reward`], the one the simulator scores with.

use crate::colour::{ColourModel, ColourModelError};
use jumble_pomdp::{PomdpModel, SimRng, Transition};
use jumble_types::seed::mix;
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
        /// Index into the problem's grasps.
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

/// What a move showed of the looks-red hypothesis it uncovered most.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Uncovered {
    /// The move uncovered no hypothesis that looked red.
    Nothing,
    /// Hypothesis `0` still looks red.
    StillRed(u8),
    /// Hypothesis `0` now shows another colour: it is not fully red.
    NotRed(u8),
}

/// A POMDP observation.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ManipulationObservation {
    /// The grasp lifted nothing.
    Failed,
    /// Hypothesis `hypothesis` moved.
    Moved {
        /// Index into the problem's hypotheses.
        hypothesis: u8,
        /// What its removal uncovered behind it.
        behind: Revealed,
        /// The colour check of the hypothesis it uncovered most.
        uncovered: Uncovered,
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
    /// Seed of the per-hypothesis thresholds below which a hidden other colour shows.
    colour_seed: u32,
    moved: u64,
    failed: u32,
    fully_red: u64,
    /// Looks-red hypotheses whose other colour has shown.
    unmasked: u64,
    hidden: u64,
    hidden_red: u64,
    revealed: u64,
    moves_left: u16,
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

/// What the camera saw of one hypothesis.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct HypothesisView {
    /// At least the planner's red fraction of its visible points is red.
    pub looks_red: bool,
    /// Border pixels, and how many of them are occluded.
    pub border: u32,
    pub occluded: u32,
    /// Occluded border pixels per occluding hypothesis `(hypothesis, pixels)`: moving that
    /// hypothesis uncovers them.
    pub occluders: Vec<(usize, u32)>,
}

impl HypothesisView {
    /// Occluded share of the border after the hypotheses in `moved` left.
    fn occlusion(&self, moved: u64) -> f64 {
        if self.border == 0 {
            return 0.0;
        }
        f64::from(self.occluded) / f64::from(self.border) - self.uncovered(moved)
    }

    /// Share of its border that the hypotheses in `moved` uncovered: how far its occlusion
    /// dropped.
    fn uncovered(&self, moved: u64) -> f64 {
        if self.border == 0 {
            return 0.0;
        }
        let pixels: u32 = self
            .occluders
            .iter()
            .filter(|(j, _)| moved & (1 << j) != 0)
            .map(|&(_, px)| px)
            .sum();
        f64::from(pixels.min(self.occluded)) / f64::from(self.border)
    }

    /// Pixels of its border that hypothesis `j` occludes.
    fn occluded_by(&self, j: usize) -> u32 {
        self.occluders
            .iter()
            .filter(|&&(k, _)| k == j)
            .map(|&(_, px)| px)
            .sum()
    }
}

/// One grasp of the restricted action set.
#[derive(Clone, Debug, PartialEq)]
pub struct ProblemGrasp {
    /// The hypothesis it was synthesised for.
    pub hypothesis: usize,
    /// Per hypothesis: the grasp's quality on it (Fig. 8), 0 where the grasp misses it or
    /// cannot succeed at all (the gripper cannot make it, or the history rules it out).
    pub quality: Vec<f32>,
    /// Per hypothesis: the grasp model's logit at the hypothesis' current occlusion; its success
    /// is `quality * logistic(logit + occlusion_slope * (occlusion now - occlusion at first))`
    /// (the fitted model of `jumble_grasp`, evaluated as planned moves uncover it).
    pub logit: Vec<f32>,
    /// Per hypothesis: the hypotheses that hold the patches in the fingers' way (0: the way is
    /// clear). In a state the grasp can act on it only once every one of them that is in the
    /// state's particle has moved (a patch is in exactly one hypothesis of a particle).
    pub blockers: Vec<u64>,
}

/// The data of one planning problem, built by the planner from a belief.
#[derive(Clone, Debug, PartialEq)]
pub struct ManipulationProblem {
    /// Reward structure.
    pub task: Task,
    /// Per hypothesis: what the camera saw of it.
    pub hypotheses: Vec<HypothesisView>,
    /// The restricted action set.
    pub grasps: Vec<ProblemGrasp>,
    /// The grasp model's occlusion slope (its logit per unit of border occlusion).
    pub occlusion_slope: f64,
    /// The attribute observation model.
    pub colour: ColourModel,
    /// The belief's particles.
    pub particles: Vec<ProblemParticle>,
    /// Moves the episode has left (at least 1 to plan).
    pub moves_left: u16,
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
    /// A grasp's tables do not match the hypotheses.
    #[error("grasp {grasp}: {what} has {got} entries for {hypotheses} hypotheses")]
    GraspShape {
        /// Grasp index.
        grasp: usize,
        /// Which table.
        what: &'static str,
        /// Entries given.
        got: usize,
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
    /// A particle, grasp or occluder refers to a hypothesis that does not exist.
    #[error("{what} {index} refers to hypothesis {hypothesis} of {hypotheses}")]
    Hypothesis {
        /// What refers to it.
        what: &'static str,
        /// Its index.
        index: usize,
        /// The bad index.
        hypothesis: usize,
        /// Number of hypotheses.
        hypotheses: usize,
    },
    /// A hypothesis has more occluded border than border.
    #[error("hypothesis {0}: occluded border exceeds its border")]
    Border(usize),
    /// The belief has no particle.
    #[error("the belief has no particle")]
    NoParticles,
    /// Weights are negative, not finite, or all zero.
    #[error("particle weights must be finite, non-negative and not all zero")]
    Weights,
    /// The discount is not in (0, 1].
    #[error("discount {0} must be in (0, 1]")]
    Discount(f64),
    /// No move is left.
    #[error("the episode has no move left")]
    NoMoves,
    /// The colour model is invalid.
    #[error(transparent)]
    Colour(#[from] ColourModelError),
}

/// The generative model.
#[derive(Clone, Debug)]
pub struct ManipulationPomdp {
    task: Task,
    hypotheses: Vec<HypothesisView>,
    grasps: Vec<ProblemGrasp>,
    occlusion_slope: f64,
    cumulative: Vec<f64>,
    particle_hypotheses: Vec<u64>,
    hidden: Vec<Vec<HiddenObject>>,
    looks_red: u64,
    colour: ColourModel,
    moves_left: u16,
    config: ManipulationConfig,
}

fn check_probability(what: &'static str, value: f64) -> Result<(), ManipulationError> {
    if value.is_finite() && (0.0..=1.0).contains(&value) {
        Ok(())
    } else {
        Err(ManipulationError::Probability { what, value })
    }
}

fn check_size(what: &'static str, count: usize, max: usize) -> Result<(), ManipulationError> {
    if count == 0 || count > max {
        return Err(ManipulationError::Size { what, count, max });
    }
    Ok(())
}

/// The hypotheses and grasps of `problem` are consistent.
fn check_tables(problem: &ManipulationProblem) -> Result<(), ManipulationError> {
    let n = problem.hypotheses.len();
    check_size("hypotheses", n, MAX_HYPOTHESES)?;
    check_size("grasps", problem.grasps.len(), MAX_GRASPS)?;
    let bad = |what, index, hypothesis| ManipulationError::Hypothesis {
        what,
        index,
        hypothesis,
        hypotheses: n,
    };
    for (h, view) in problem.hypotheses.iter().enumerate() {
        if view.occluded > view.border {
            return Err(ManipulationError::Border(h));
        }
        if let Some(&(j, _)) = view.occluders.iter().find(|&&(j, _)| j >= n || j == h) {
            return Err(bad("occluder of hypothesis", h, j));
        }
    }
    for (g, grasp) in problem.grasps.iter().enumerate() {
        if grasp.hypothesis >= n {
            return Err(bad("grasp", g, grasp.hypothesis));
        }
        for (what, got) in [
            ("quality", grasp.quality.len()),
            ("logit", grasp.logit.len()),
            ("blockers", grasp.blockers.len()),
        ] {
            if got != n {
                return Err(ManipulationError::GraspShape {
                    grasp: g,
                    what,
                    got,
                    hypotheses: n,
                });
            }
        }
        for &q in &grasp.quality {
            check_probability("grasp quality", f64::from(q))?;
        }
        if let Some(&z) = grasp.logit.iter().find(|z| z.is_nan()) {
            return Err(ManipulationError::Probability {
                what: "grasp logit",
                value: f64::from(z),
            });
        }
        let all = if n == 64 { u64::MAX } else { (1u64 << n) - 1 };
        if let Some(h) = grasp.blockers.iter().position(|&b| b & !all != 0) {
            return Err(bad("blockers of grasp", g, h));
        }
    }
    Ok(())
}

impl ManipulationPomdp {
    /// Validates `problem` and builds the model.
    pub fn new(
        problem: ManipulationProblem,
        config: ManipulationConfig,
    ) -> Result<Self, ManipulationError> {
        check_tables(&problem)?;
        let n = problem.hypotheses.len();
        if !(config.discount > 0.0 && config.discount <= 1.0) {
            return Err(ManipulationError::Discount(config.discount));
        }
        check_probability("revealed_grasp_success", config.revealed_grasp_success)?;
        if !problem.occlusion_slope.is_finite() {
            return Err(ManipulationError::Probability {
                what: "occlusion slope",
                value: problem.occlusion_slope,
            });
        }
        problem.colour.validate()?;
        if problem.moves_left == 0 {
            return Err(ManipulationError::NoMoves);
        }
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
            let bad = |hypothesis| ManipulationError::Hypothesis {
                what: "particle",
                index: k,
                hypothesis,
                hypotheses: n,
            };
            let mut mask = 0u64;
            for &h in &particle.hypotheses {
                if h >= n {
                    return Err(bad(h));
                }
                mask |= 1 << h;
            }
            for object in &particle.hidden {
                if object.behind >= n || mask & (1 << object.behind) == 0 {
                    return Err(bad(object.behind));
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
        let looks_red = problem
            .hypotheses
            .iter()
            .enumerate()
            .fold(0u64, |m, (h, v)| if v.looks_red { m | 1 << h } else { m });
        Ok(ManipulationPomdp {
            task: problem.task,
            hypotheses: problem.hypotheses,
            grasps: problem.grasps,
            occlusion_slope: problem.occlusion_slope,
            cumulative,
            particle_hypotheses,
            hidden,
            looks_red,
            colour: problem.colour,
            moves_left: problem.moves_left,
            config,
        })
    }

    /// Number of grasps in the action set.
    pub fn grasps(&self) -> usize {
        self.grasps.len()
    }

    fn reward(&self, fully_red: bool, to: Destination) -> f64 {
        f64::from(jumble_types::reward(self.task, fully_red, to))
    }

    /// Probability that grasp `g` lifts hypothesis `h` in `state` (its occlusion and the way
    /// of the fingers as they are after the moves so far).
    fn success(&self, state: &ManipulationState, g: usize, h: usize) -> f64 {
        let grasp = &self.grasps[g];
        let quality = f64::from(grasp.quality[h]);
        let in_particle = self.particle_hypotheses[state.particle as usize];
        if quality <= 0.0 || grasp.blockers[h] & in_particle & !state.moved != 0 {
            return 0.0;
        }
        let uncovered = self.hypotheses[h].uncovered(state.moved);
        let z = f64::from(grasp.logit[h]) - self.occlusion_slope * uncovered;
        quality / (1.0 + (-z).exp())
    }

    /// The hypothesis still on the table that grasp `grasp` is most likely to lift in `state`,
    /// with that probability.
    fn target(&self, state: &ManipulationState, grasp: usize) -> Option<(usize, f64)> {
        let mut remaining = self.particle_hypotheses[state.particle as usize] & !state.moved;
        let mut best: Option<(usize, f64)> = None;
        while remaining != 0 {
            let h = remaining.trailing_zeros() as usize;
            remaining &= remaining - 1;
            let p = self.success(state, grasp, h);
            if p > 0.0 && best.is_none_or(|(_, q)| p > q) {
                best = Some((h, p));
            }
        }
        best
    }

    /// What the planner believes of hypothesis `h`'s colour in `state` (not its true colour):
    /// the colour model at its current occlusion, 0 once its other colour showed.
    fn p_fully_red(&self, state: &ManipulationState, h: usize) -> f64 {
        if state.unmasked & (1 << h) != 0 {
            return 0.0;
        }
        let occlusion = self.hypotheses[h].occlusion(state.moved);
        self.colour
            .p_fully_red(self.looks_red & (1 << h) != 0, occlusion)
    }

    /// The greedy choice in `state` from what the planner can see in it: the move with the
    /// highest expected immediate reward, where moving a non-red object aside in search is
    /// worth a little (it may uncover something).
    fn greedy(&self, state: &ManipulationState) -> ManipulationAction {
        const ASIDE: f64 = 0.05;
        let mut best = (ManipulationAction::Stop, 0.0);
        for g in 0..self.grasps.len() {
            if state.failed & (1 << g) != 0 {
                continue;
            }
            if let Some((h, p)) = self.target(state, g) {
                let (to, value) = self.best_destination(self.p_fully_red(state, h), p, ASIDE);
                if value > best.1 {
                    best = (ManipulationAction::Grasp { grasp: g as u8, to }, value);
                }
            }
        }
        let mut revealed = state.revealed;
        while revealed != 0 {
            let h = revealed.trailing_zeros() as usize;
            revealed &= revealed - 1;
            let red = if state.hidden_red & (1 << h) != 0 {
                1.0
            } else {
                0.0
            };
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

    /// Where an object that is fully red with probability `p_red` and lifted with probability
    /// `p` is best put, and the expected reward of doing so; a move that earns nothing is
    /// worth `p * aside` instead (moving aside may uncover something).
    fn best_destination(&self, p_red: f64, p: f64, aside: f64) -> (Destination, f64) {
        let mut best = (Destination::Away, f64::NEG_INFINITY);
        for &to in destinations(self.task) {
            let reward = p_red * self.reward(true, to) + (1.0 - p_red) * self.reward(false, to);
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

    /// Uniform number `which` in `[0, 1)` of hypothesis `h` in `state` (a pure function of the
    /// state, so that states stay small and copies agree).
    fn threshold(state: &ManipulationState, h: usize, which: u64) -> f64 {
        let bits = mix(&[u64::from(state.colour_seed), h as u64, which]);
        (bits >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Hypothesis `j` moved in `state`: uncover what it occluded, clear the grasps it
    /// occluded or blocked, and report the colour check of the looks-red hypothesis it
    /// uncovered most.
    fn uncover(&self, state: &mut ManipulationState, j: usize) -> Uncovered {
        state.moved |= 1 << j;
        for (g, grasp) in self.grasps.iter().enumerate() {
            let own = grasp.hypothesis;
            if self.hypotheses[own].occluded_by(j) > 0 || grasp.blockers[own] & (1 << j) != 0 {
                state.failed &= !(1 << g);
            }
        }
        let candidates =
            self.particle_hypotheses[state.particle as usize] & !state.moved & self.looks_red;
        let mut best: Option<(usize, u32)> = None;
        let mut rest = candidates & !state.unmasked;
        while rest != 0 {
            let h = rest.trailing_zeros() as usize;
            rest &= rest - 1;
            let px = self.hypotheses[h].occluded_by(j);
            if px > 0 && best.is_none_or(|(_, q)| px > q) {
                best = Some((h, px));
            }
        }
        let Some((h, _)) = best else {
            return Uncovered::Nothing;
        };
        if state.fully_red & (1 << h) != 0 {
            return Uncovered::StillRed(h as u8);
        }
        // If it looked red because its other colour is hidden, that colour shows once the
        // occlusion drops below its threshold, uniform in [0, initial occlusion].
        let view = &self.hypotheses[h];
        let initial = view.occlusion(0);
        let hidden_colour = Self::threshold(state, h, 1) < self.colour.hidden_share(initial);
        if hidden_colour && view.occlusion(state.moved) < Self::threshold(state, h, 0) * initial {
            state.unmasked |= 1 << h;
            Uncovered::NotRed(h as u8)
        } else {
            Uncovered::StillRed(h as u8)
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

/// An attempt spends one of the episode's moves; true when it was the last.
fn spend_move(state: &mut ManipulationState) -> bool {
    state.moves_left = state.moves_left.saturating_sub(1);
    state.stopped = state.moves_left == 0;
    state.stopped
}

/// A grasp that lifted nothing.
fn failed(last: bool) -> Transition<ManipulationObservation> {
    Transition {
        observation: ManipulationObservation::Failed,
        reward: 0.0,
        terminal: last,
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
        let mut fully_red = 0u64;
        let mut members = self.particle_hypotheses[particle];
        while members != 0 {
            let h = members.trailing_zeros() as usize;
            members &= members - 1;
            let looks_red = self.looks_red & (1 << h) != 0;
            let p = self
                .colour
                .p_fully_red(looks_red, self.hypotheses[h].occlusion(0));
            if rng.random::<f64>() < p {
                fully_red |= 1 << h;
            }
        }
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
            colour_seed: rng.random(),
            moved: 0,
            failed: 0,
            fully_red,
            unmasked: 0,
            hidden,
            hidden_red,
            revealed: 0,
            moves_left: self.moves_left,
            stopped: false,
        }
    }

    fn step(
        &self,
        state: &mut ManipulationState,
        action: ManipulationAction,
        rng: &mut SimRng,
    ) -> Transition<ManipulationObservation> {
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
                let last = spend_move(state);
                let g = grasp as usize;
                if g >= self.grasps.len() || state.failed & (1 << g) != 0 {
                    return failed(last);
                }
                match self.target(state, g) {
                    Some((h, p)) if rng.random::<f64>() < p => {
                        let behind = reveal_behind(state, h);
                        let uncovered = self.uncover(state, h);
                        Transition {
                            observation: ManipulationObservation::Moved {
                                hypothesis: h as u8,
                                behind,
                                uncovered,
                            },
                            reward: self.reward(state.fully_red & (1 << h) != 0, to),
                            terminal: last,
                        }
                    }
                    _ => {
                        state.failed |= 1 << g;
                        failed(last)
                    }
                }
            }
            ManipulationAction::GraspRevealed { behind, to } => {
                let last = spend_move(state);
                let bit = 1u64.checked_shl(behind as u32).unwrap_or(0);
                if state.revealed & bit == 0 {
                    return failed(last);
                }
                if rng.random::<f64>() < self.config.revealed_grasp_success {
                    state.revealed &= !bit;
                    state.hidden &= !bit;
                    Transition {
                        observation: ManipulationObservation::MovedRevealed,
                        reward: self.reward(state.hidden_red & bit != 0, to),
                        terminal: last,
                    }
                } else {
                    failed(last)
                }
            }
        }
    }

    fn legal_actions(&self, state: &ManipulationState, out: &mut Vec<ManipulationAction>) {
        out.clear();
        for g in 0..self.grasps.len() {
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

    /// Half greedy (the best expected immediate reward from what can be seen in this state),
    /// half a random grasp put where its target belongs by the same estimate; stop when
    /// nothing can be lifted.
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
        let g = rng.random_range(0..self.grasps.len());
        match self.target(state, g) {
            Some((h, p)) if state.failed & (1 << g) == 0 => {
                let (to, _) = self.best_destination(self.p_fully_red(state, h), p, 0.0);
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

    /// A hypothesis with a 100-pixel border, `occluded` of it by the given hypotheses.
    fn seen(looks_red: bool, occluders: &[(usize, u32)]) -> HypothesisView {
        HypothesisView {
            looks_red,
            border: 100,
            occluded: occluders.iter().map(|o| o.1).sum(),
            occluders: occluders.to_vec(),
        }
    }

    /// A grasp synthesised for `hypothesis` that succeeds with `p[h]` on hypothesis h whatever
    /// its occlusion, unblocked.
    fn grasp(hypothesis: usize, p: &[f32]) -> ProblemGrasp {
        ProblemGrasp {
            hypothesis,
            quality: p.to_vec(),
            logit: vec![40.0; p.len()],
            blockers: vec![0; p.len()],
        }
    }

    fn problem(
        task: Task,
        hypotheses: Vec<HypothesisView>,
        grasps: Vec<ProblemGrasp>,
        particles: Vec<ProblemParticle>,
    ) -> ManipulationProblem {
        ManipulationProblem {
            task,
            hypotheses,
            grasps,
            occlusion_slope: 0.0,
            colour: ColourModel {
                prior_fully_red: 0.7,
                seen_red_when_fully_red: 0.98,
                false_red_unoccluded: 0.0,
                hidden_part_slope: 1.0,
            },
            particles,
            moves_left: 12,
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
        problem(
            Task::Search,
            vec![seen(false, &[]), seen(false, &[])],
            vec![grasp(0, &[1.0, 0.0]), grasp(1, &[0.0, 0.9])],
            vec![p],
        )
    }

    fn plan_with<S: OnlineSolver<ManipulationPomdp>>(
        model: &ManipulationPomdp,
        solver: &mut S,
    ) -> ManipulationAction {
        let mut rng = SimRng::seed_from_u64(3);
        let belief = ParticleBelief::from_initial(model, 400, &mut rng);
        // The solvers stop at their iteration caps; the deadline only guards against a hang.
        let deadline = Instant::now() + Duration::from_secs(60);
        solver.plan(&belief, deadline).expect("plans").0
    }

    /// Both solvers' choice on `model`, after a fixed effort (the same on a busy machine).
    fn both_plan(model: &ManipulationPomdp, ppgi: PpgiConfig) -> [ManipulationAction; 2] {
        let mut ppgi = Ppgi::new(
            model,
            PpgiConfig {
                max_passes: Some(200),
                ..ppgi
            },
        );
        let mut pomcp = Pomcp::new(
            model,
            PomcpConfig {
                max_simulations: Some(20_000),
                ..PomcpConfig::default()
            },
        );
        [plan_with(model, &mut ppgi), plan_with(model, &mut pomcp)]
    }

    const AWAY_0: ManipulationAction = ManipulationAction::Grasp {
        grasp: 0,
        to: Destination::Away,
    };

    #[test]
    fn a_grasp_lifts_the_most_likely_hypothesis_of_the_particle_and_a_failure_sticks() {
        let p = problem(
            Task::Clearing,
            vec![seen(false, &[]), seen(false, &[])],
            // Grasp 0 lifts hypothesis 0 with 0.3 and hypothesis 1 with 0.6.
            vec![grasp(0, &[0.3, 0.6])],
            vec![particle(1.0, &[0, 1])],
        );
        let model = ManipulationPomdp::new(p, ManipulationConfig::default()).expect("ok");
        let mut rng = SimRng::seed_from_u64(1);
        let (mut moved_1, mut trials) = (0, 0);
        for _ in 0..4000 {
            let mut state = model.sample_initial_state(&mut rng);
            let t = model.step(&mut state, AWAY_0, &mut rng);
            trials += 1;
            match t.observation {
                ManipulationObservation::Moved { hypothesis, .. } => {
                    assert_eq!(hypothesis, 1, "acts on the likelier target");
                    assert_eq!(t.reward, 1.0);
                    moved_1 += 1;
                }
                ManipulationObservation::Failed => {
                    let again = model.step(&mut state, AWAY_0, &mut rng);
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
        let refused = |p: ManipulationProblem| ManipulationPomdp::new(p, config).unwrap_err();
        let mut p = good.clone();
        p.grasps[0].quality.pop();
        assert!(matches!(refused(p), ManipulationError::GraspShape { .. }));
        let mut p = good.clone();
        p.grasps[0].quality[0] = 1.5;
        assert!(matches!(refused(p), ManipulationError::Probability { .. }));
        let mut p = good.clone();
        p.particles[0].hypotheses.push(7);
        assert!(matches!(refused(p), ManipulationError::Hypothesis { .. }));
        let mut p = good.clone();
        p.hypotheses[1].occluders.push((1, 5));
        assert!(matches!(refused(p), ManipulationError::Hypothesis { .. }));
        let mut p = good.clone();
        p.hypotheses[1].occluded = 101;
        assert_eq!(refused(p), ManipulationError::Border(1));
        let mut p = good.clone();
        p.grasps[1].blockers[0] = 1 << 9;
        assert!(matches!(refused(p), ManipulationError::Hypothesis { .. }));
        let mut p = good.clone();
        p.particles[0].weight = f64::NAN;
        assert_eq!(refused(p), ManipulationError::Weights);
        let mut p = good.clone();
        p.particles.clear();
        assert_eq!(refused(p), ManipulationError::NoParticles);
        let mut p = good.clone();
        p.moves_left = 0;
        assert_eq!(refused(p), ManipulationError::NoMoves);
        let mut p = good.clone();
        p.hypotheses = vec![seen(false, &[]); 65];
        assert!(matches!(refused(p), ManipulationError::Size { .. }));
        let zero = ManipulationConfig {
            discount: 0.0,
            ..config
        };
        assert!(ManipulationPomdp::new(good, zero).is_err());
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
            let ppgi = PpgiConfig {
                width: 3,
                depth: 4,
                leaf_rollout_steps: 2,
                ..PpgiConfig::default()
            };
            for action in both_plan(&model, ppgi) {
                if hallucinate {
                    assert_eq!(action, AWAY_0, "the occluder goes aside first");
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
        let p = problem(
            Task::Search,
            vec![seen(true, &[]), seen(false, &[]), seen(true, &[])],
            vec![grasp(0, &[0.9, 0.9, 0.0]), grasp(2, &[0.0, 0.0, 0.95])],
            vec![particle(0.4, &[0, 2]), particle(0.6, &[1, 2])],
        );
        let config = ManipulationConfig {
            discount: 0.8,
            ..ManipulationConfig::default()
        };
        let model = ManipulationPomdp::new(p, config).expect("ok");
        for action in both_plan(&model, PpgiConfig::default()) {
            assert_eq!(
                action,
                ManipulationAction::Grasp {
                    grasp: 1,
                    to: Destination::RedBox
                }
            );
        }
    }

    /// Fig. 19: the red patch (hypothesis 0) is a red brick of its own in half the belief, and
    /// in the other half part of the large blue object (hypothesis 2 = red patch + blue part,
    /// which does not look red). Boxing the red patch now is worth about 0.5 - 0.5 = 0. Moving the blue part (hypothesis 1, or 2 where they are one object)
    /// aside first is free and tells which holds: then the red brick, if it is still there, goes
    /// into the box.
    #[test]
    fn the_blue_part_goes_aside_when_the_red_patch_may_belong_to_it() {
        let p = problem(
            Task::Search,
            vec![seen(true, &[]), seen(false, &[]), seen(false, &[])],
            vec![
                // Grasp 0, for the red patch: lifts it alone, or the merged object.
                grasp(0, &[0.9, 0.0, 0.9]),
                // Grasp 1, for the blue part: lifts it alone, or the merged object.
                grasp(1, &[0.0, 0.9, 0.9]),
            ],
            vec![particle(0.5, &[0, 1]), particle(0.5, &[2])],
        );
        let model = ManipulationPomdp::new(p, ManipulationConfig::default()).expect("ok");
        for action in both_plan(&model, PpgiConfig::default()) {
            assert_eq!(
                action,
                ManipulationAction::Grasp {
                    grasp: 1,
                    to: Destination::Away
                },
                "the blue part goes aside first"
            );
        }
    }

    /// Clearing: three hypotheses of one particle, each with its own sure grasp; hypothesis 0
    /// occludes `pixels` of hypothesis 1's 100 border pixels.
    fn three_hypotheses(pixels: u32) -> ManipulationProblem {
        problem(
            Task::Clearing,
            vec![
                seen(false, &[]),
                seen(false, &[(0, pixels)]),
                seen(false, &[]),
            ],
            vec![
                grasp(0, &[1.0, 0.0, 0.0]),
                grasp(1, &[0.0, 1.0, 0.0]),
                grasp(2, &[0.0, 0.0, 1.0]),
            ],
            vec![particle(1.0, &[0, 1, 2])],
        )
    }

    /// Hypothesis 1 is half occluded by hypothesis 0: with the grasp model's occlusion factor
    /// its grasp succeeds less often until hypothesis 0 has moved; and a grasp blocked by
    /// hypothesis 0 succeeds only after it moved.
    #[test]
    fn moving_an_occluder_raises_the_success_of_what_it_covered() {
        let mut p = three_hypotheses(50);
        // The grasp model: logit 2.2 - 2.6 * occlusion.
        p.occlusion_slope = -2.6;
        for g in &mut p.grasps {
            for (h, z) in g.logit.iter_mut().enumerate() {
                *z = if h == 1 { 2.2 - 2.6 * 0.5 } else { 2.2 };
            }
        }
        p.grasps[2].blockers[2] = 1 << 0;
        let model = ManipulationPomdp::new(p, ManipulationConfig::default()).expect("ok");
        let mut state = model.sample_initial_state(&mut SimRng::seed_from_u64(2));
        let covered = model.success(&state, 1, 1);
        assert_eq!(model.success(&state, 2, 2), 0.0, "blocked");
        let unoccluded = model.success(&state, 0, 0);
        model.uncover(&mut state, 0);
        let uncovered = model.success(&state, 1, 1);
        assert!(covered < uncovered, "{covered} -> {uncovered}");
        // Equal up to the f32 logits.
        assert!((uncovered - unoccluded).abs() < 1e-6);
        assert!(
            (model.success(&state, 2, 2) - unoccluded).abs() < 1e-9,
            "way clear"
        );
    }

    /// A failed grasp stays failed until something that occluded or blocked its hypothesis
    /// moves; a move elsewhere does not clear it.
    #[test]
    fn a_failure_is_cleared_only_by_a_move_that_changes_its_hypothesis() {
        let p = three_hypotheses(30);
        let model = ManipulationPomdp::new(p, ManipulationConfig::default()).expect("ok");
        let mut state = model.sample_initial_state(&mut SimRng::seed_from_u64(2));
        state.failed = 0b110;
        model.uncover(&mut state, 0);
        assert_eq!(
            state.failed, 0b100,
            "grasp 1's hypothesis was occluded by 0"
        );
    }

    /// The episode's moves are part of the state: every attempt spends one, and the last ends
    /// the episode whatever it did.
    #[test]
    fn the_last_move_ends_the_episode() {
        let mut p = occluder_problem(false);
        p.moves_left = 2;
        let model = ManipulationPomdp::new(p, ManipulationConfig::default()).expect("ok");
        let mut rng = SimRng::seed_from_u64(4);
        let mut state = model.sample_initial_state(&mut rng);
        let fail = ManipulationAction::Grasp {
            grasp: 1,
            to: Destination::Away,
        };
        // Grasp 1 never lifts hypothesis 0; it lifts hypothesis 1 with 0.9.
        let first = model.step(&mut state, fail, &mut rng);
        assert!(!first.terminal);
        let second = model.step(&mut state, AWAY_0, &mut rng);
        assert!(second.terminal, "{second:?}");
        assert!(model.step(&mut state, AWAY_0, &mut rng).terminal);
    }

    /// A looks-red hypothesis half occluded by hypothesis 0 is fully red with probability
    /// P = colour(looks red, 0.5); moving hypothesis 0 aside uncovers all of its occlusion, and
    /// a not fully red one then shows its other colour with probability 1 - 0 / 0.5 = 1. So the
    /// check after the move says "not red" with probability 1 - P, and the true colour agrees.
    #[test]
    fn uncovering_a_red_looking_hypothesis_checks_its_colour() {
        let p = problem(
            Task::Search,
            vec![seen(false, &[]), seen(true, &[(0, 50)])],
            vec![grasp(0, &[1.0, 0.0]), grasp(1, &[0.0, 1.0])],
            vec![particle(1.0, &[0, 1])],
        );
        let want = p.colour.p_fully_red(true, 0.5);
        let model = ManipulationPomdp::new(p, ManipulationConfig::default()).expect("ok");
        let mut rng = SimRng::seed_from_u64(5);
        let (mut still_red, n) = (0usize, 4000usize);
        for _ in 0..n {
            let mut state = model.sample_initial_state(&mut rng);
            let t = model.step(&mut state, AWAY_0, &mut rng);
            let ManipulationObservation::Moved { uncovered, .. } = t.observation else {
                panic!("grasp 0 is sure: {t:?}");
            };
            let fully_red = state.fully_red & 0b10 != 0;
            match uncovered {
                Uncovered::StillRed(1) => {
                    assert!(fully_red);
                    still_red += 1;
                }
                Uncovered::NotRed(1) => assert!(!fully_red),
                other => panic!("{other:?}"),
            }
        }
        let rate = still_red as f64 / n as f64;
        assert!((rate - want).abs() < 0.03, "{rate} vs {want}");
    }

    /// The planner draws a hidden object's existence once per state, with its probability.
    #[test]
    fn a_hidden_object_exists_in_the_share_of_states_it_is_likely() {
        let mut p = occluder_problem(true);
        p.particles[0].hidden[0].p_exists = 0.3;
        let model = ManipulationPomdp::new(p, ManipulationConfig::default()).expect("ok");
        let mut rng = SimRng::seed_from_u64(6);
        let n = 4000;
        let exists = (0..n)
            .filter(|_| model.sample_initial_state(&mut rng).hidden & 1 != 0)
            .count();
        let rate = exists as f64 / n as f64;
        assert!((rate - 0.3).abs() < 0.03, "{rate}");
    }

    #[test]
    fn a_revealed_object_can_be_grasped_only_after_it_was_revealed() {
        let model = ManipulationPomdp::new(occluder_problem(true), ManipulationConfig::default())
            .expect("ok");
        let mut rng = SimRng::seed_from_u64(9);
        let mut legal = Vec::new();
        let mut state = model.sample_initial_state(&mut rng);
        state.hidden = 1;
        state.hidden_red = 1;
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
        let t = model.step(&mut state, AWAY_0, &mut rng);
        assert_eq!(
            t.observation,
            ManipulationObservation::Moved {
                hypothesis: 0,
                behind: Revealed::Red,
                uncovered: Uncovered::Nothing,
            }
        );
        assert_eq!(t.reward, 0.0);
        model.legal_actions(&state, &mut legal);
        assert!(legal.contains(&reveal));
        let mut reward = 0.0;
        for _ in 0..9 {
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
