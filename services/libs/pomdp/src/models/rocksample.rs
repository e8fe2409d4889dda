//! RockSample(n, k) (Smith & Simmons 2004) as in Silver & Veness's POMCP code and DESPOT.
//!
//! A rover on an n x n grid knows its position but not which of the k rocks are good. Sampling a
//! good rock pays +10 (the rock turns bad), a bad rock -10; sampling where there is no rock left
//! costs -10 as in DESPOT (it is never legal, so planners only meet it through bad graph
//! actions). Leaving the grid to the east pays +10 and ends the episode. Checking rock i returns
//! its true state with sensor efficiency (1 + 2^(-d/20)) / 2 at Euclidean distance d. Moving
//! against the north, south or west wall is illegal; if executed anyway it is a no-op with
//! reward 0. Discount 0.95.
//!
//! The state also carries, per rock, the net count of good minus bad check results seen so far.
//! It is a function of the action-observation history (identical in every particle of a
//! belief) and is what Silver's "preferred actions" knowledge reads: sample rocks that look good,
//! head towards rocks that do not look bad, check rocks that are still uncertain, and go east
//! once every remaining rock looks bad. It also carries each rock's exact posterior log-odds
//! given the checks, from which the particle filter redraws rock values after every update
//! ([`PomdpModel::rejuvenate`]) so the belief never collapses onto a few configurations.

use rand::Rng;
use rand::SeedableRng;
use thiserror::Error;

use crate::model::{PomdpModel, SimRng, Transition};

/// Largest rock count a state can hold (bit masks are `u32`, evidence arrays are fixed size).
pub const MAX_ROCKS: usize = 16;

/// A rover action.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum RockAction {
    /// y + 1.
    North,
    /// x + 1; leaves the grid (+10, terminal) from the east column.
    East,
    /// y - 1.
    South,
    /// x - 1.
    West,
    /// Sample the rock under the rover.
    Sample,
    /// Check rock `i` with the long-range sensor.
    Check(u8),
}

/// A check result; moves and samples observe `None`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum RockObservation {
    /// Nothing to report.
    None,
    /// The sensor says good.
    Good,
    /// The sensor says bad.
    Bad,
}

/// Rover position, rock values and the history summary used by the rollout knowledge and the
/// particle filter. (`PartialEq` only: the log-odds are floats.)
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RockState {
    /// Column, 0 = west.
    pub x: u8,
    /// Row, 0 = south.
    pub y: u8,
    /// Bit i set: rock i is good.
    pub good: u32,
    /// Bit i set: rock i has been sampled.
    pub collected: u32,
    /// Per rock: good minus bad check results so far (history summary).
    evidence: [i8; MAX_ROCKS],
    /// Per rock: number of checks so far (history summary).
    checks: [u8; MAX_ROCKS],
    /// The rocks whose evidence is positive, not negative, and uncertain (|evidence| < 2 and
    /// fewer than 5 checks), bit i for rock i: what the preferred actions read of the
    /// evidence, kept with it by [`RockState::set_rock_summary`] so a rollout step tests
    /// masks instead of going rock by rock.
    looks_good: u32,
    not_bad: u32,
    uncertain: u32,
    /// Per rock: log P(check results | good) - log P(check results | bad) (history summary).
    /// The rocks are independent a priori (good with probability 1/2) and each check depends
    /// on one rock only, so this is the exact posterior log-odds of the rock being good; the
    /// particle filter redraws rock values from it ([`PomdpModel::rejuvenate`]).
    pub log_odds: [f32; MAX_ROCKS],
}

impl RockState {
    /// Sets rock `rock`'s evidence and check count and the masks read from them (the one
    /// place they change, so they always agree).
    fn set_rock_summary(&mut self, rock: usize, evidence: i8, checks: u8) {
        self.evidence[rock] = evidence;
        self.checks[rock] = checks;
        let bit = 1u32 << rock;
        let set = |mask: &mut u32, on: bool| *mask = (*mask & !bit) | (u32::from(on) << rock);
        set(&mut self.looks_good, evidence > 0);
        set(&mut self.not_bad, evidence >= 0);
        set(
            &mut self.uncertain,
            (-1..=1).contains(&evidence) && checks < 5,
        );
    }
}

/// Invalid RockSample parameters.
#[derive(Debug, Error, PartialEq, Eq)]
pub enum RockSampleError {
    /// The grid must be between 2 and 64 cells wide.
    #[error("RockSample grid size {0} is out of range (2..=64)")]
    BadSize(usize),
    /// Rock count out of range.
    #[error("RockSample rock count {rocks} is out of range (1..={max}, and at most n*n - 1)")]
    BadRockCount {
        /// Requested rocks.
        rocks: usize,
        /// Largest allowed.
        max: usize,
    },
}

/// RockSample(n, k) with a fixed layout.
#[derive(Clone, Debug)]
pub struct RockSample {
    size: usize,
    start: (u8, u8),
    rocks: Vec<(u8, u8)>,
    /// Rock index at each cell (x + y * size), or -1.
    rock_at: Vec<i8>,
    /// Sensor efficiency for rock i seen from cell c at `efficiency[i * size * size + c]`.
    efficiency: Vec<f64>,
    /// ln(efficiency / (1 - efficiency)), same layout: the log-odds change of one check.
    check_log_odds: Vec<f32>,
    /// Per cell, the rocks that lie north, east, south and west of it (bit i: rock i), in
    /// that order: the preferred actions' moves towards rocks are one mask test each.
    rocks_towards: Vec<[u32; 4]>,
    /// Bit i set for every rock i.
    all_rocks: u32,
    discount: f64,
}

impl RockSample {
    /// Sensor half-efficiency distance.
    pub const HALF_EFFICIENCY_DISTANCE: f64 = 20.0;

    /// RockSample(n, k): the published fixed layouts for (7, 8) and (11, 11), otherwise a
    /// random layout drawn from `layout_seed` (start at (0, n/2), rocks on distinct cells).
    pub fn new(size: usize, rocks: usize, layout_seed: u64) -> Result<Self, RockSampleError> {
        if !(2..=64).contains(&size) {
            return Err(RockSampleError::BadSize(size));
        }
        let max = MAX_ROCKS.min(size * size - 1);
        if rocks == 0 || rocks > max {
            return Err(RockSampleError::BadRockCount { rocks, max });
        }
        let (start, positions) = match (size, rocks) {
            (7, 8) => (
                (0, 3),
                vec![
                    (2, 0),
                    (0, 1),
                    (3, 1),
                    (6, 3),
                    (2, 4),
                    (3, 4),
                    (5, 5),
                    (1, 6),
                ],
            ),
            (11, 11) => (
                (0, 5),
                vec![
                    (0, 3),
                    (0, 7),
                    (1, 8),
                    (2, 4),
                    (3, 3),
                    (3, 8),
                    (4, 3),
                    (5, 8),
                    (6, 1),
                    (9, 3),
                    (9, 9),
                ],
            ),
            _ => {
                let mut rng = SimRng::seed_from_u64(layout_seed);
                let start = (0u8, (size / 2) as u8);
                let mut positions: Vec<(u8, u8)> = Vec::with_capacity(rocks);
                while positions.len() < rocks {
                    let cell = (
                        rng.random_range(0..size) as u8,
                        rng.random_range(0..size) as u8,
                    );
                    if cell != start && !positions.contains(&cell) {
                        positions.push(cell);
                    }
                }
                (start, positions)
            }
        };
        Ok(Self::from_layout(size, start, positions))
    }

    fn from_layout(size: usize, start: (u8, u8), rocks: Vec<(u8, u8)>) -> Self {
        let cells = size * size;
        let mut rock_at = vec![-1i8; cells];
        let mut efficiency = vec![0.0; rocks.len() * cells];
        let mut check_log_odds = vec![0.0f32; rocks.len() * cells];
        let mut rocks_towards = vec![[0u32; 4]; cells];
        let all_rocks = (1u32 << rocks.len()) - 1;
        for (i, &(rx, ry)) in rocks.iter().enumerate() {
            rock_at[rx as usize + ry as usize * size] = i as i8;
            for cell in 0..cells {
                let (x, y) = ((cell % size) as u8, (cell / size) as u8);
                for (direction, lies) in [ry > y, rx > x, ry < y, rx < x].into_iter().enumerate() {
                    rocks_towards[cell][direction] |= u32::from(lies) << i;
                }
                let (cx, cy) = (f64::from(x), f64::from(y));
                let distance = ((cx - rx as f64).powi(2) + (cy - ry as f64).powi(2)).sqrt();
                let eta = (1.0 + (-distance / Self::HALF_EFFICIENCY_DISTANCE).exp2()) / 2.0;
                efficiency[i * cells + cell] = eta;
                // eta = 1 at the rock itself: a perfect reading; keep the log-odds finite (a
                // later contrary reading is impossible there, so the cap is never tested).
                check_log_odds[i * cells + cell] = (eta / (1.0 - eta)).ln().min(30.0) as f32;
            }
        }
        Self {
            size,
            start,
            rocks,
            rock_at,
            efficiency,
            check_log_odds,
            rocks_towards,
            all_rocks,
            discount: 0.95,
        }
    }

    /// Grid width n.
    pub fn size(&self) -> usize {
        self.size
    }

    /// Rock positions (x, y).
    pub fn rocks(&self) -> &[(u8, u8)] {
        &self.rocks
    }

    /// Rover start (x, y).
    pub fn start(&self) -> (u8, u8) {
        self.start
    }

    fn rock_under(&self, state: &RockState) -> Option<usize> {
        let index = self.rock_at[state.x as usize + state.y as usize * self.size];
        (index >= 0).then_some(index as usize)
    }

    fn sensor_efficiency(&self, rock: usize, state: &RockState) -> f64 {
        let cells = self.size * self.size;
        self.efficiency[rock * cells + state.x as usize + state.y as usize * self.size]
    }

    fn record_check(&self, state: &mut RockState, rock: usize, observation: RockObservation) {
        let cells = self.size * self.size;
        let step =
            self.check_log_odds[rock * cells + state.x as usize + state.y as usize * self.size];
        let (delta, log_odds) = if observation == RockObservation::Good {
            (1, step)
        } else {
            (-1, -step)
        };
        state.log_odds[rock] += log_odds;
        state.set_rock_summary(
            rock,
            state.evidence[rock].saturating_add(delta),
            state.checks[rock].saturating_add(1),
        );
    }

    const NORTH_BIT: u32 = 1 << 0;
    const EAST_BIT: u32 = 1 << 1;
    const SOUTH_BIT: u32 = 1 << 2;
    const WEST_BIT: u32 = 1 << 3;
    const SAMPLE_BIT: u32 = 1 << 4;
    const CHECK_SHIFT: u32 = 5;

    fn action_of_bit(bit: u32) -> RockAction {
        match bit {
            0 => RockAction::North,
            1 => RockAction::East,
            2 => RockAction::South,
            3 => RockAction::West,
            4 => RockAction::Sample,
            b => RockAction::Check((b - Self::CHECK_SHIFT) as u8),
        }
    }

    /// Silver's preferred actions as a bit mask (bit 0-3 moves N/E/S/W, 4 sample, 5+i check i):
    /// sample a rock under the rover that looks good; if every remaining rock looks bad, go
    /// east; otherwise move towards rocks that do not look bad and check rocks still uncertain
    /// (|evidence| < 2, fewer than 5 checks).
    ///
    /// This runs at every rollout step and is most of a rollout's cost, so it works on masks
    /// of rocks rather than rock by rock: the state keeps which rocks look good, not bad and
    /// uncertain, and each move is one test against the cell's precomputed rocks in that
    /// direction.
    fn preferred_mask(&self, state: &RockState) -> u32 {
        let uncollected = !state.collected & self.all_rocks;
        if let Some(rock) = self.rock_under(state)
            && uncollected & state.looks_good & (1 << rock) != 0
        {
            return Self::SAMPLE_BIT;
        }
        let towards_rocks = uncollected & state.not_bad;
        if towards_rocks == 0 {
            return Self::EAST_BIT;
        }
        let [north, east, south, west] =
            self.rocks_towards[state.x as usize + state.y as usize * self.size];
        let mut mask = (uncollected & state.uncertain) << Self::CHECK_SHIFT;
        for (rocks, bit) in [
            (north, Self::NORTH_BIT),
            (east, Self::EAST_BIT),
            (south, Self::SOUTH_BIT),
            (west, Self::WEST_BIT),
        ] {
            mask |= bit * u32::from(towards_rocks & rocks != 0);
        }
        mask
    }

    /// The rock a check of an existing rock looks at. A check of a rock that does not exist is
    /// a no-op that observes nothing, which is what [`Self::apply_physical`] does with it.
    fn checked_rock(&self, action: RockAction) -> Option<usize> {
        match action {
            RockAction::Check(rock) if usize::from(rock) < self.rocks.len() => Some(rock.into()),
            _ => None,
        }
    }

    /// Applies a move or sample (everything but checks, which change no state and pay
    /// nothing); returns (reward, terminal).
    fn apply_physical(&self, state: &mut RockState, action: RockAction) -> (f64, bool) {
        let last = (self.size - 1) as u8;
        match action {
            RockAction::North if state.y < last => state.y += 1,
            RockAction::South if state.y > 0 => state.y -= 1,
            RockAction::West if state.x > 0 => state.x -= 1,
            RockAction::East if state.x < last => state.x += 1,
            RockAction::East => return (10.0, true),
            RockAction::Sample => {
                return match self.rock_under(state) {
                    Some(rock) if state.collected & (1 << rock) == 0 => {
                        let bit = 1u32 << rock;
                        let good = state.good & bit != 0;
                        state.collected |= bit;
                        state.good &= !bit;
                        (if good { 10.0 } else { -10.0 }, false)
                    }
                    _ => (-10.0, false),
                };
            }
            _ => {}
        }
        (0.0, false)
    }
}

impl PomdpModel for RockSample {
    type State = RockState;
    type Action = RockAction;
    type Observation = RockObservation;

    fn discount(&self) -> f64 {
        self.discount
    }

    fn reward_range(&self) -> (f64, f64) {
        (-10.0, 10.0)
    }

    fn sample_initial_state(&self, rng: &mut SimRng) -> RockState {
        let mask = if self.rocks.len() >= 32 {
            u32::MAX
        } else {
            (1u32 << self.rocks.len()) - 1
        };
        RockState {
            x: self.start.0,
            y: self.start.1,
            good: rng.random::<u32>() & mask,
            collected: 0,
            evidence: [0; MAX_ROCKS],
            checks: [0; MAX_ROCKS],
            looks_good: 0,
            not_bad: u32::MAX,
            uncertain: u32::MAX,
            log_odds: [0.0; MAX_ROCKS],
        }
    }

    /// `code`: bit i set when rock i is good; no bit above the last rock.
    fn impose_world(&self, state: &mut RockState, code: u64) -> bool {
        if code >> self.rocks.len() != 0 {
            return false;
        }
        // At most MAX_ROCKS (< 32) rocks, so the checked code fits.
        state.good = code as u32;
        true
    }

    fn step(
        &self,
        state: &mut RockState,
        action: RockAction,
        rng: &mut SimRng,
    ) -> Transition<RockObservation> {
        if let Some(rock) = self.checked_rock(action) {
            let truthful = rng.random::<f64>() < self.sensor_efficiency(rock, state);
            let good = state.good & (1 << rock) != 0;
            let observation = if good == truthful {
                RockObservation::Good
            } else {
                RockObservation::Bad
            };
            self.record_check(state, rock, observation);
            return Transition {
                observation,
                reward: 0.0,
                terminal: false,
            };
        }
        let (reward, terminal) = self.apply_physical(state, action);
        Transition {
            observation: RockObservation::None,
            reward,
            terminal,
        }
    }

    fn legal_actions(&self, state: &RockState, out: &mut Vec<RockAction>) {
        out.clear();
        let last = (self.size - 1) as u8;
        if state.y < last {
            out.push(RockAction::North);
        }
        out.push(RockAction::East);
        if state.y > 0 {
            out.push(RockAction::South);
        }
        if state.x > 0 {
            out.push(RockAction::West);
        }
        if let Some(rock) = self.rock_under(state)
            && state.collected & (1 << rock) == 0
        {
            out.push(RockAction::Sample);
        }
        for rock in 0..self.rocks.len() {
            if state.collected & (1 << rock) == 0 {
                out.push(RockAction::Check(rock as u8));
            }
        }
    }

    fn preferred_actions(&self, state: &RockState, out: &mut Vec<RockAction>) {
        out.clear();
        let mut mask = self.preferred_mask(state);
        while mask != 0 {
            out.push(Self::action_of_bit(mask.trailing_zeros()));
            mask &= mask - 1;
        }
    }

    /// Uniform among the preferred actions, straight from the bit mask (no list is built:
    /// this runs at every rollout step and dominates POMCP's cost).
    fn rollout_action(
        &self,
        state: &RockState,
        _scratch: &mut Vec<RockAction>,
        rng: &mut SimRng,
    ) -> Option<RockAction> {
        let mut mask = self.preferred_mask(state);
        let count = mask.count_ones();
        if count == 0 {
            return Some(RockAction::East);
        }
        for _ in 0..rng.random_range(0..count) {
            mask &= mask - 1;
        }
        Some(Self::action_of_bit(mask.trailing_zeros()))
    }

    /// Redraws every uncollected rock from its exact posterior given the checks so far (the
    /// rocks are independent given the history), so the particle set never loses a rock
    /// hypothesis the evidence still allows.
    fn rejuvenate(&self, state: &mut RockState, rng: &mut SimRng) -> bool {
        let mut redrawn = false;
        for rock in 0..self.rocks.len() {
            let bit = 1u32 << rock;
            if state.collected & bit != 0 {
                continue;
            }
            let probability_good = 1.0 / (1.0 + (-f64::from(state.log_odds[rock])).exp());
            if rng.random::<f64>() < probability_good {
                state.good |= bit;
            } else {
                state.good &= !bit;
            }
            redrawn = true;
        }
        redrawn
    }

    fn step_with_observation(
        &self,
        state: &mut RockState,
        action: RockAction,
        observation: RockObservation,
        _rng: &mut SimRng,
    ) -> Option<f64> {
        if let Some(rock) = self.checked_rock(action) {
            if observation == RockObservation::None {
                return Some(0.0);
            }
            let efficiency = self.sensor_efficiency(rock, state);
            let good = state.good & (1 << rock) != 0;
            let says_good = observation == RockObservation::Good;
            self.record_check(state, rock, observation);
            return Some(if good == says_good {
                efficiency
            } else {
                1.0 - efficiency
            });
        }
        self.apply_physical(state, action);
        Some(if observation == RockObservation::None {
            1.0
        } else {
            0.0
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The preferred actions rock by rock, as Silver's knowledge states them: the reference
    /// the mask arithmetic of [`RockSample::preferred_mask`] is checked against.
    fn preferred_mask_rock_by_rock(rs: &RockSample, state: &RockState) -> u32 {
        if let Some(rock) = rs.rock_under(state)
            && state.collected & (1 << rock) == 0
            && state.evidence[rock] > 0
        {
            return RockSample::SAMPLE_BIT;
        }
        let mut mask = 0u32;
        let mut all_bad = true;
        for (rock, &(rx, ry)) in rs.rocks.iter().enumerate() {
            if state.collected & (1 << rock) != 0 {
                continue;
            }
            let evidence = state.evidence[rock];
            if evidence >= 0 {
                all_bad = false;
                if ry > state.y {
                    mask |= RockSample::NORTH_BIT;
                }
                if ry < state.y {
                    mask |= RockSample::SOUTH_BIT;
                }
                if rx > state.x {
                    mask |= RockSample::EAST_BIT;
                }
                if rx < state.x {
                    mask |= RockSample::WEST_BIT;
                }
            }
            if evidence.abs() < 2 && state.checks[rock] < 5 {
                mask |= 1 << (RockSample::CHECK_SHIFT + rock as u32);
            }
        }
        if all_bad {
            return RockSample::EAST_BIT;
        }
        mask
    }

    #[test]
    fn the_preferred_mask_is_the_rock_by_rock_rule() {
        let mut rng = SimRng::seed_from_u64(5);
        for rs in [
            RockSample::new(7, 8, 0).expect("valid"),
            RockSample::new(11, 11, 0).expect("valid"),
            RockSample::new(15, 15, 3).expect("valid"),
            RockSample::new(5, MAX_ROCKS, 1).expect("valid"),
        ] {
            let rocks = rs.rocks().len();
            let all = (1u32 << rocks) - 1;
            let mut preferred = Vec::new();
            for _ in 0..20_000 {
                let mut state = rs.sample_initial_state(&mut rng);
                state.x = rng.random_range(0..rs.size()) as u8;
                state.y = rng.random_range(0..rs.size()) as u8;
                state.collected = rng.random::<u32>() & rng.random::<u32>() & all;
                for rock in 0..rocks {
                    let checks = rng.random_range(0..=6);
                    let evidence = rng.random_range(-3..=3);
                    state.set_rock_summary(rock, evidence, checks);
                }
                // Then a few steps of the model itself (checks update the masks as they go).
                for _ in 0..4 {
                    let expected = preferred_mask_rock_by_rock(&rs, &state);
                    assert_eq!(rs.preferred_mask(&state), expected, "{state:?}");
                    rs.preferred_actions(&state, &mut preferred);
                    assert_eq!(preferred.len(), expected.count_ones() as usize);
                    let action = if rng.random_bool(0.7) {
                        RockAction::Check(rng.random_range(0..rocks) as u8)
                    } else {
                        [RockAction::North, RockAction::South, RockAction::West]
                            [rng.random_range(0..3)]
                    };
                    rs.step(&mut state, action, &mut rng);
                }
            }
        }
    }

    #[test]
    fn fixed_layouts_match_the_published_ones() {
        let rs = RockSample::new(7, 8, 0).expect("valid");
        assert_eq!(rs.start(), (0, 3));
        assert_eq!(rs.rocks()[3], (6, 3));
        let rs = RockSample::new(11, 11, 0).expect("valid");
        assert_eq!(rs.start(), (0, 5));
        assert_eq!(rs.rocks()[10], (9, 9));
        let a = RockSample::new(15, 15, 7).expect("valid");
        let b = RockSample::new(15, 15, 7).expect("valid");
        assert_eq!(a.rocks(), b.rocks());
        assert_eq!(a.rocks().len(), 15);
    }

    #[test]
    fn bad_parameters_are_typed_errors() {
        assert_eq!(
            RockSample::new(1, 1, 0).unwrap_err(),
            RockSampleError::BadSize(1)
        );
        assert!(matches!(
            RockSample::new(7, 17, 0),
            Err(RockSampleError::BadRockCount { .. })
        ));
    }

    #[test]
    fn sampling_exiting_and_sensor_follow_the_rules() {
        let rs = RockSample::new(7, 8, 0).expect("valid");
        let mut rng = SimRng::seed_from_u64(5);
        let mut state = rs.sample_initial_state(&mut rng);
        state.good = 1 << 1; // rock 1 at (0, 1) good, everything else bad
        state.y = 1;
        let t = rs.step(&mut state, RockAction::Sample, &mut rng);
        assert_eq!((t.reward, t.terminal), (10.0, false));
        assert_eq!(
            rs.step(&mut state, RockAction::Sample, &mut rng).reward,
            -10.0
        );
        // Sensor right at the rock is perfect; far away it is close to a coin flip.
        let mut at_rock = state;
        at_rock.x = 2;
        at_rock.y = 0;
        let trials = 4000;
        let correct = (0..trials)
            .filter(|_| {
                rs.step(&mut at_rock.clone(), RockAction::Check(0), &mut rng)
                    .observation
                    == RockObservation::Bad
            })
            .count();
        assert_eq!(correct, trials);
        state.x = 6;
        let t = rs.step(&mut state, RockAction::East, &mut rng);
        assert_eq!((t.reward, t.terminal), (10.0, true));
    }

    #[test]
    fn preferred_actions_sample_good_looking_rocks_and_leave_when_all_look_bad() {
        let rs = RockSample::new(7, 8, 0).expect("valid");
        let mut rng = SimRng::seed_from_u64(6);
        let mut state = rs.sample_initial_state(&mut rng);
        let mut out = Vec::new();
        state.y = 1; // on rock 1
        state.set_rock_summary(1, 2, 2);
        rs.preferred_actions(&state, &mut out);
        assert_eq!(out, vec![RockAction::Sample]);
        for rock in 0..MAX_ROCKS {
            state.set_rock_summary(rock, -1, 1);
        }
        rs.preferred_actions(&state, &mut out);
        assert_eq!(out, vec![RockAction::East]);
    }

    /// Exact posterior P(rock good | checks) computed from scratch (independent rocks, uniform
    /// prior), against the particle filter's marginals. Resampling without rejuvenation
    /// collapsed the 1000 particles onto 2-7 rock configurations after 24 checks, lost the
    /// true one in 4 of 40 worlds and put marginals up to 0.84 away from the exact posterior:
    /// the planner then believed rocks it had just seen contradicted.
    #[test]
    fn particle_filter_marginals_track_the_exact_rock_posterior() {
        use crate::belief::{ParticleBelief, UpdateOutcome};
        use std::time::{Duration, Instant};

        let rs = RockSample::new(7, 8, 0).expect("valid");
        let particles = 1000;
        let mut worst = 0.0f64;
        for seed in 0..20u64 {
            let mut rng = SimRng::seed_from_u64(seed);
            let mut world = rs.sample_initial_state(&mut rng);
            let mut belief = ParticleBelief::from_initial(&rs, particles, &mut rng);
            let mut log_odds = [0.0f64; 8];
            // Three rounds of checks from two places: near and far readings mixed.
            for round in 0..3 {
                if round == 1 {
                    for _ in 0..3 {
                        rs.step(&mut world, RockAction::East, &mut rng);
                        let outcome = belief.update(
                            &rs,
                            RockAction::East,
                            RockObservation::None,
                            &mut rng,
                            Instant::now() + Duration::from_secs(1),
                        );
                        assert_eq!(outcome, UpdateOutcome::Resampled);
                    }
                }
                for rock in 0..8u8 {
                    let eta = rs.sensor_efficiency(rock as usize, &world);
                    let t = rs.step(&mut world, RockAction::Check(rock), &mut rng);
                    let step = (eta / (1.0 - eta)).ln();
                    log_odds[rock as usize] += if t.observation == RockObservation::Good {
                        step
                    } else {
                        -step
                    };
                    belief.update(
                        &rs,
                        RockAction::Check(rock),
                        t.observation,
                        &mut rng,
                        Instant::now() + Duration::from_secs(1),
                    );
                }
            }
            assert!(
                belief.particles().iter().any(|p| p.good == world.good),
                "seed {seed}: the true rock configuration left the belief"
            );
            for (rock, &odds) in log_odds.iter().enumerate() {
                let exact = 1.0 / (1.0 + (-odds).exp());
                let good = belief
                    .particles()
                    .iter()
                    .filter(|p| p.good & (1 << rock) != 0)
                    .count();
                worst = worst.max((exact - good as f64 / particles as f64).abs());
            }
        }
        // 160 marginals, each with standard deviation <= 0.016 at 1000 particles.
        assert!(worst < 0.07, "worst marginal error {worst}");
    }
}
