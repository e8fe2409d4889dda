//! Algorithms 2 and 3: coupling from the past, then sampling on until the minimum ESS over
//! connections is large enough, under an optional deadline.

use std::time::{Duration, Instant};

use rand::{Rng, RngCore, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;
use serde::{Deserialize, Serialize};

use crate::chain::{ChainState, Kernel, logit};

use crate::composition::Composition;
use crate::ess::ConnectionTraces;
use crate::problem::CompositionProblem;

/// Sampler settings. The defaults are the paper's (Sec. VI): |H| = 2000, N_ESS = 200,
/// N_START = 100, T_MAX = 131072.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SamplerConfig {
    /// |H|: the chain is pruned evenly to this many compositions.
    pub samples: usize,
    /// N_ESS: sampling stops once the minimum ESS over connections reaches this.
    pub n_ess: f64,
    /// N_START: CFTP starting states (all connected, all disconnected, N_START - 2 random).
    pub n_start: usize,
    /// T_MAX: the hard limit on the number of chain states drawn after CFTP; also the
    /// largest CFTP horizon tried.
    pub t_max: usize,
    /// Seed of every random number the sampler uses: equal seeds give equal results.
    pub seed: u64,
    /// With a deadline, the fraction of the time budget CFTP may use before sampling goes on
    /// from one of its chains (reported as not coalesced), so that a tight budget still yields
    /// many samples rather than one. Not in the paper; 1.0 gives the paper's behaviour (CFTP
    /// until it coalesces or the deadline comes). No effect without a deadline.
    pub cftp_budget_fraction: f64,
}

impl Default for SamplerConfig {
    fn default() -> Self {
        Self {
            samples: 2000,
            n_ess: 200.0,
            n_start: 100,
            t_max: 131_072,
            seed: 0,
            cftp_budget_fraction: 0.5,
        }
    }
}

/// Why a configuration was rejected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigError {
    #[error("samples (|H|) must be at least 1")]
    ZeroSamples,
    #[error("n_start must be at least 2 (all connected and all disconnected), got {n_start}")]
    TooFewStarts { n_start: usize },
    #[error("n_ess must be a finite number >= 0, got {n_ess}")]
    BadEss { n_ess: f64 },
    #[error("t_max must be at least 1")]
    ZeroTMax,
    #[error("t_max {t_max} is above the limit of {MAX_T_MAX} chain states")]
    TMaxTooLarge { t_max: usize },
    #[error("cftp_budget_fraction must be in (0, 1], got {fraction}")]
    BadCftpFraction { fraction: f64 },
}

impl SamplerConfig {
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.samples == 0 {
            return Err(ConfigError::ZeroSamples);
        }
        if self.n_start < 2 {
            return Err(ConfigError::TooFewStarts {
                n_start: self.n_start,
            });
        }
        if !(self.n_ess.is_finite() && self.n_ess >= 0.0) {
            return Err(ConfigError::BadEss { n_ess: self.n_ess });
        }
        if self.t_max == 0 {
            return Err(ConfigError::ZeroTMax);
        }
        if self.t_max > MAX_T_MAX {
            return Err(ConfigError::TMaxTooLarge { t_max: self.t_max });
        }
        if !(self.cftp_budget_fraction > 0.0 && self.cftp_budget_fraction <= 1.0) {
            return Err(ConfigError::BadCftpFraction {
                fraction: self.cftp_budget_fraction,
            });
        }
        Ok(())
    }
}

/// Why sampling stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    /// The minimum ESS over connections reached N_ESS.
    EssReached,
    /// T_MAX chain states were drawn.
    SampleLimit,
    /// The deadline came first.
    Deadline,
    /// No possible connections: the composition is deterministic.
    NoConnections,
}

/// Where the time went, in milliseconds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct TimeSplit {
    /// Precomputing the log-odds matrix.
    pub setup_ms: f64,
    /// Algorithm 3.
    pub cftp_ms: f64,
    /// Algorithm 2's chain steps.
    pub sampling_ms: f64,
    /// All ESS evaluations.
    pub ess_ms: f64,
    /// Pruning and turning connection states into labels.
    pub prune_ms: f64,
}

/// How a run went.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SamplerStats {
    /// Chain states drawn after CFTP (|H| before pruning), the coalesced state included.
    pub samples_drawn: usize,
    /// Compositions returned (after pruning).
    pub samples_returned: usize,
    /// Minimum over the non-constant connections of Gelman et al.'s ESS of the returned chain.
    /// Connections that never changed in the chain are left out (their variance is zero, so
    /// their autocorrelation is undefined); if every connection was constant the chain is one
    /// composition repeated and this is `samples_drawn`. When the deadline stopped the
    /// sampling this is the ESS of the chain at its last evaluation before it, which the
    /// returned chain extends (evaluating the longer chain could take milliseconds past the
    /// deadline).
    pub min_ess: f64,
    /// How many connections never changed in the chain.
    pub constant_connections: usize,
    /// Whether CFTP's chains coalesced (false if T_MAX or the deadline came first; sampling
    /// then starts from one of its chains).
    pub coalesced: bool,
    /// The CFTP horizon T reached.
    pub cftp_horizon: usize,
    /// Single-chain updates CFTP performed (the work; it shrinks as chains merge).
    pub cftp_chain_updates: u64,
    pub stop_reason: StopReason,
    pub elapsed_ms: f64,
    /// Whether the call returned after its deadline.
    pub overran_deadline: bool,
    /// By how much, in milliseconds (0 if it did not).
    pub overrun_ms: f64,
    pub time: TimeSplit,
}

/// The sampler's output: the pruned chain, each composition with weight 1 / |H| (identical
/// compositions are *not* merged, so the list is the paper's particle set; see
/// [`crate::merge_duplicates`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SampleResult {
    pub compositions: Vec<Composition>,
    pub stats: SamplerStats,
}

/// Largest accepted T_MAX (chain positions are stored as `u32`).
pub const MAX_T_MAX: usize = 1 << 30;

/// Chain updates between deadline checks in CFTP (about 5-15 us of work in a release build).
const CFTP_CHECK_UPDATES: u64 = 256;
/// Chain steps between deadline checks while sampling (about 10-20 us of work).
const SAMPLING_CHECK_STEPS: usize = 256;
/// CFTP time steps between merges of identical chains.
const DEDUP_EVERY: usize = 8;
/// Estimated cost of turning one chain state into labels, per patch, when reserving time
/// before a deadline for the final pruning (measured: about 2-4 ns; doubled for safety).
const PRUNE_NS_PER_PATCH: f64 = 8.0;

/// The anytime composition sampler (Algorithms 1-3).
#[derive(Debug, Clone, Copy, Default)]
pub struct CompositionSampler;

impl CompositionSampler {
    /// Samples compositions for `problem`. With a deadline it stops where it is when the
    /// deadline comes and returns what it has; it checks the clock every batch of work (256
    /// CFTP chain updates, rounded up to a whole time step, or 256 sampling steps), keeps back
    /// the time the final ESS and
    /// pruning are predicted to need, and reports in the stats whether it still overran.
    pub fn sample(
        problem: &CompositionProblem,
        config: &SamplerConfig,
        deadline: Option<Instant>,
    ) -> Result<SampleResult, ConfigError> {
        config.validate()?;
        let started = Instant::now();
        if problem.edges().is_empty() {
            let labels = (0..problem.n() as u32).collect();
            let elapsed = started.elapsed();
            return Ok(SampleResult {
                compositions: vec![Composition {
                    labels,
                    weight: 1.0,
                }],
                stats: SamplerStats {
                    samples_drawn: 1,
                    samples_returned: 1,
                    min_ess: 1.0,
                    constant_connections: 0,
                    coalesced: true,
                    cftp_horizon: 0,
                    cftp_chain_updates: 0,
                    stop_reason: StopReason::NoConnections,
                    elapsed_ms: ms(elapsed),
                    overran_deadline: false,
                    overrun_ms: 0.0,
                    time: TimeSplit::default(),
                },
            });
        }
        let kernel = Kernel::new(problem);
        let setup_ms = ms(started.elapsed());
        let words = problem.n().div_ceil(64).max(1);
        let mut result = match words {
            1 => run::<1>(&kernel, config, deadline),
            2 => run::<2>(&kernel, config, deadline),
            3 | 4 => run::<4>(&kernel, config, deadline),
            // CompositionProblem caps n at MAX_PROBLEM_PATCHES = 1024 = 16 words.
            _ => run::<16>(&kernel, config, deadline),
        };
        result.stats.time.setup_ms = setup_ms;
        let finished = Instant::now();
        result.stats.elapsed_ms = ms(finished - started);
        if let Some(deadline) = deadline
            && finished > deadline
        {
            result.stats.overran_deadline = true;
            result.stats.overrun_ms = ms(finished - deadline);
        }
        Ok(result)
    }
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

/// The deadline for the work loops: the caller's deadline minus the time kept back for
/// finishing (final ESS and pruning).
struct WorkClock {
    deadline: Option<Instant>,
    /// When CFTP must stop (its share of the budget).
    cftp_deadline: Option<Instant>,
    /// The predicted time of the final pruning.
    prune_estimate: Duration,
    /// The time kept back now: the pruning, and once an ESS was timed, one more of it.
    reserve: Duration,
}

impl WorkClock {
    /// The clock for a run keeping `prune_estimate` back for the end; CFTP gets
    /// `cftp_budget_fraction` of the time left before the deadline.
    fn new(
        deadline: Option<Instant>,
        cftp_budget_fraction: f64,
        prune_estimate: Duration,
    ) -> WorkClock {
        let now = Instant::now();
        WorkClock {
            deadline,
            cftp_deadline: deadline.map(|d| {
                now + d
                    .saturating_duration_since(now)
                    .mul_f64(cftp_budget_fraction)
            }),
            prune_estimate,
            reserve: prune_estimate,
        }
    }

    /// Keep back time for one more ESS evaluation on a chain up to twice as long (the last
    /// one took `ess_time`), and the final pruning.
    fn reserve_for_ess(&mut self, ess_time: Duration) {
        self.reserve = self.prune_estimate + ess_time * 2;
    }

    /// When an ESS evaluation must give up: the time of the final pruning before the deadline.
    fn ess_deadline(&self) -> Option<Instant> {
        self.deadline
            .map(|d| d.checked_sub(self.prune_estimate).unwrap_or(d))
    }

    fn expired(&self) -> bool {
        self.deadline
            .is_some_and(|d| Instant::now() + self.reserve >= d)
    }

    fn cftp_expired(&self) -> bool {
        self.cftp_deadline
            .is_some_and(|d| Instant::now() + self.reserve >= d)
    }
}

struct CftpOutcome<const W: usize> {
    state: ChainState<W>,
    horizon: usize,
    coalesced: bool,
    interrupted: bool,
    chain_updates: u64,
}

impl<const W: usize> CftpOutcome<W> {
    /// The outcome with the first of the last run's `chains` as its state (the one chain left
    /// when they coalesced), or the first start state when no run could be made.
    fn from_chains(
        mut chains: Vec<ChainState<W>>,
        mut initial: Vec<ChainState<W>>,
        horizon: usize,
        coalesced: bool,
        interrupted: bool,
        chain_updates: u64,
    ) -> Self {
        let state = if chains.is_empty() {
            initial.swap_remove(0)
        } else {
            chains.swap_remove(0)
        };
        CftpOutcome {
            state,
            horizon,
            coalesced,
            interrupted,
            chain_updates,
        }
    }
}

/// Merges identical chains (same connections means same state from here on).
fn merge_identical<const W: usize>(chains: &mut Vec<ChainState<W>>) {
    if chains.len() < 2 {
        return;
    }
    chains.sort_unstable_by(|a, b| a.bits().cmp(b.bits()));
    chains.dedup_by(|a, b| a.bits() == b.bits());
}

/// A random connection state: each connection on with probability 1/2.
fn random_state<const W: usize>(kernel: &Kernel, rng: &mut Xoshiro256PlusPlus) -> ChainState<W> {
    let bits: Vec<u64> = (0..kernel.edge_words()).map(|_| rng.next_u64()).collect();
    ChainState::from_bits(kernel, &bits)
}

/// Algorithm 3. The random numbers for time -t are `randoms[t - 1]`, drawn once and reused
/// by every later (longer) run, as CFTP requires; each doubling draws those for the new,
/// earlier half.
fn cftp<const W: usize>(
    kernel: &Kernel,
    config: &SamplerConfig,
    randoms_rng: &mut Xoshiro256PlusPlus,
    starts_rng: &mut Xoshiro256PlusPlus,
    clock: &WorkClock,
) -> CftpOutcome<W> {
    let edge_count = kernel.edge_count();
    let mut initial = Vec::with_capacity(config.n_start);
    initial.push(ChainState::uniform(kernel, true));
    initial.push(ChainState::uniform(kernel, false));
    for _ in 2..config.n_start {
        initial.push(random_state(kernel, starts_rng));
    }
    merge_identical(&mut initial);

    // (connection, q, logit(q)) for time -(t + 1).
    let mut randoms: Vec<(u32, f64, f64)> = Vec::new();
    // Runs whose horizon does not pick every connection at least once cannot coalesce (an
    // unpicked connection keeps its start value, on in one chain and off in another), so they
    // are skipped: the result is exactly Algorithm 3's, minus the futile work.
    let mut picked = vec![false; edge_count];
    let mut unpicked = edge_count;
    let mut all_picked_by: Option<usize> = None;
    let mut chains: Vec<ChainState<W>> = Vec::with_capacity(initial.len());
    let mut horizon = 1usize;
    let mut updates = 0u64;
    let mut next_check = CFTP_CHECK_UPDATES;
    let horizon_cap = config.t_max.max(2);
    loop {
        if horizon * 2 > horizon_cap {
            // T_MAX reached without coalescing.
            return CftpOutcome::from_chains(chains, initial, horizon, false, false, updates);
        }
        horizon *= 2;
        while randoms.len() < horizon {
            let edge = randoms_rng.random_range(0..edge_count);
            let q: f64 = randoms_rng.random();
            randoms.push((edge as u32, q, logit(q)));
            if !picked[edge] {
                picked[edge] = true;
                unpicked -= 1;
                if unpicked == 0 {
                    all_picked_by = Some(randoms.len());
                }
            }
        }
        if all_picked_by.is_none_or(|t| t > horizon) {
            continue;
        }
        if clock.cftp_expired() {
            // Out of time before this run could start.
            return CftpOutcome::from_chains(chains, initial, horizon, false, true, updates);
        }
        chains.clone_from(&initial);
        for t in (0..horizon).rev() {
            let (edge, q, logit_q) = randoms[t];
            for chain in chains.iter_mut() {
                chain.update(kernel, edge as usize, q, Some(logit_q));
            }
            updates += chains.len() as u64;
            if chains.len() > 1 && t.is_multiple_of(DEDUP_EVERY) {
                merge_identical(&mut chains);
            }
            if updates >= next_check {
                next_check = updates + CFTP_CHECK_UPDATES;
                if clock.cftp_expired() {
                    return CftpOutcome::from_chains(
                        chains, initial, horizon, false, true, updates,
                    );
                }
            }
        }
        merge_identical(&mut chains);
        if chains.len() == 1 {
            return CftpOutcome::from_chains(chains, initial, horizon, true, false, updates);
        }
    }
}

/// The sampler's three independent random streams, all from `config.seed`: CFTP's per-time-step
/// randoms, CFTP's random start states and Algorithm 2's chain steps.
struct Streams {
    cftp_randoms: Xoshiro256PlusPlus,
    cftp_starts: Xoshiro256PlusPlus,
    chain: Xoshiro256PlusPlus,
}

impl Streams {
    fn new(seed: u64) -> Streams {
        let cftp_randoms = Xoshiro256PlusPlus::seed_from_u64(seed);
        let mut cftp_starts = cftp_randoms.clone();
        cftp_starts.jump();
        let mut chain = cftp_starts.clone();
        chain.jump();
        Streams {
            cftp_randoms,
            cftp_starts,
            chain,
        }
    }
}

/// Algorithm 2's chain. H[0] is the CFTP state; H[t] is recorded as the flips that lead to it,
/// so the chain costs memory only when it changes; `traces` keeps every `stride`-th state
/// bit-packed per connection for the ESS.
struct RecordedChain<const W: usize> {
    first: ChainState<W>,
    state: ChainState<W>,
    traces: ConnectionTraces,
    /// (position, connection) of every change of state.
    flips: Vec<(u32, u32)>,
    /// States drawn so far, H[0] included.
    len: usize,
    stride: usize,
}

impl<const W: usize> RecordedChain<W> {
    fn new(kernel: &Kernel, start: &ChainState<W>) -> Self {
        let edge_count = kernel.edge_count();
        // A connection can only change when it is picked (probability 1/E per step), so its
        // integrated autocorrelation time is about 2E steps or more (2E - 1 if each update were
        // independent of the rest); autocorrelations on the trace thinned by E/4 then lose
        // under 1% of the estimated ESS (thinning never raises it) and cost 4/E as much.
        let stride = (edge_count / 4).max(1);
        let mut traces = ConnectionTraces::new(edge_count);
        traces.push(start.bits());
        RecordedChain {
            first: start.clone(),
            state: start.clone(),
            traces,
            flips: Vec::new(),
            len: 1,
            stride,
        }
    }

    /// Draws states until the chain holds `target`; false if the clock ran out first.
    fn extend_to(
        &mut self,
        target: usize,
        kernel: &Kernel,
        rng: &mut Xoshiro256PlusPlus,
        clock: &WorkClock,
    ) -> bool {
        let edge_count = kernel.edge_count();
        while self.len < target {
            let edge = rng.random_range(0..edge_count);
            let q: f64 = rng.random();
            if self.state.update(kernel, edge, q, None) {
                self.flips.push((self.len as u32, edge as u32));
            }
            if self.len.is_multiple_of(self.stride) {
                self.traces.push(self.state.bits());
            }
            self.len += 1;
            if self.len.is_multiple_of(SAMPLING_CHECK_STEPS) && clock.expired() {
                return false;
            }
        }
        true
    }

    /// Prune evenly: keep H[floor(k * len / keep)], k = 0..keep (H[0], the CFTP sample,
    /// first), each with weight 1 / keep, by replaying the flips from H[0].
    fn prune(&self, kernel: &Kernel, keep: usize) -> Vec<Composition> {
        let weight = 1.0 / keep as f64;
        let mut compositions = Vec::with_capacity(keep);
        let mut replay = self.first.clone();
        let mut next_flip = 0;
        let mut labels = replay.labels();
        for k in 0..keep {
            let index = k * self.len / keep;
            let mut changed = false;
            while let Some(&(at, edge)) = self.flips.get(next_flip) {
                if at as usize > index {
                    break;
                }
                replay.toggle(kernel, edge as usize);
                next_flip += 1;
                changed = true;
            }
            if changed {
                labels = replay.labels();
            }
            compositions.push(Composition {
                labels: labels.clone(),
                weight,
            });
        }
        compositions
    }
}

/// Where Algorithm 2 stopped: why, and the minimum ESS (and constant connections) it last saw.
struct SamplingOutcome {
    stop_reason: StopReason,
    min_ess: f64,
    constant_connections: usize,
}

/// Algorithm 2: doubles the chain (from the CFTP horizon) until the minimum ESS over
/// connections reaches N_ESS, T_MAX states are drawn, or the clock runs out.
fn sample_on<const W: usize>(
    chain: &mut RecordedChain<W>,
    kernel: &Kernel,
    config: &SamplerConfig,
    rng: &mut Xoshiro256PlusPlus,
    clock: &mut WorkClock,
    cftp: &CftpOutcome<W>,
    time: &mut TimeSplit,
) -> SamplingOutcome {
    let mut horizon = cftp.horizon.max(2);
    // CFTP may have been stopped by its share of the budget only: sample on if time is left.
    let mut interrupted = cftp.interrupted && clock.expired();
    // The chain's ESS at its last evaluation.
    let mut last: Option<(f64, usize)> = None;
    loop {
        // Once the deadline stopped the chain it is not evaluated again: the ESS reported is
        // then that of the chain at its last check (the chain returned is longer). The first
        // evaluation, of the state CFTP returned, always runs; it costs nothing.
        let deadline = last.is_some().then(|| clock.ess_deadline()).flatten();
        let ess_started = Instant::now();
        let ess = if interrupted && last.is_some() {
            None
        } else {
            chain.traces.min_ess_before(deadline)
        };
        let ess_time = ess_started.elapsed();
        time.ess_ms += ms(ess_time);
        let Some(ess) = ess else {
            let (min_ess, constant_connections) = last.unwrap_or((0.0, 0));
            return SamplingOutcome {
                stop_reason: StopReason::Deadline,
                min_ess,
                constant_connections,
            };
        };
        let min_ess = ess.min_over_varying.unwrap_or(chain.len as f64);
        last = Some((min_ess, ess.constant));
        clock.reserve_for_ess(ess_time);
        let stop_reason = if interrupted {
            Some(StopReason::Deadline)
        } else if min_ess >= config.n_ess {
            Some(StopReason::EssReached)
        } else if chain.len >= config.t_max {
            Some(StopReason::SampleLimit)
        } else {
            None
        };
        if let Some(stop_reason) = stop_reason {
            return SamplingOutcome {
                stop_reason,
                min_ess,
                constant_connections: ess.constant,
            };
        }
        let phase = Instant::now();
        interrupted = !chain.extend_to(horizon.min(config.t_max), kernel, rng, clock);
        time.sampling_ms += ms(phase.elapsed());
        horizon = horizon.saturating_mul(2);
    }
}

fn run<const W: usize>(
    kernel: &Kernel,
    config: &SamplerConfig,
    deadline: Option<Instant>,
) -> SampleResult {
    let mut time = TimeSplit::default();
    let mut streams = Streams::new(config.seed);
    let keep_max = config.samples.min(config.t_max);
    let prune_estimate =
        Duration::from_secs_f64(keep_max as f64 * kernel.n as f64 * PRUNE_NS_PER_PATCH * 1e-9);
    let mut clock = WorkClock::new(deadline, config.cftp_budget_fraction, prune_estimate);

    let phase = Instant::now();
    let cftp = cftp::<W>(
        kernel,
        config,
        &mut streams.cftp_randoms,
        &mut streams.cftp_starts,
        &clock,
    );
    time.cftp_ms = ms(phase.elapsed());

    let mut chain = RecordedChain::new(kernel, &cftp.state);
    let sampling = sample_on(
        &mut chain,
        kernel,
        config,
        &mut streams.chain,
        &mut clock,
        &cftp,
        &mut time,
    );

    let phase = Instant::now();
    let keep = config.samples.min(chain.len);
    let compositions = chain.prune(kernel, keep);
    time.prune_ms = ms(phase.elapsed());

    SampleResult {
        compositions,
        stats: SamplerStats {
            samples_drawn: chain.len,
            samples_returned: keep,
            min_ess: sampling.min_ess,
            constant_connections: sampling.constant_connections,
            coalesced: cftp.coalesced,
            cftp_horizon: cftp.horizon,
            cftp_chain_updates: cftp.chain_updates,
            stop_reason: sampling.stop_reason,
            elapsed_ms: 0.0,
            overran_deadline: false,
            overrun_ms: 0.0,
            time,
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::composition::{merge_duplicates, same_object_marginals};
    use crate::exact::stationary_distribution;
    use std::collections::HashMap;

    /// False-alarm rate of each statistical check below.
    const ALPHA: f64 = 1e-4;

    fn problem(
        n: usize,
        pairs: &[(usize, usize, f64)],
        default: f64,
        edges: &str,
    ) -> CompositionProblem {
        let mut p = vec![default; n * n];
        for &(a, b, v) in pairs {
            p[a * n + b] = v;
            p[b * n + a] = v;
        }
        let edges: Vec<[i64; 2]> = edges
            .split_whitespace()
            .map(|pair| patch_pair(pair).map(|i| i as i64))
            .collect();
        CompositionProblem::new(n, p, &edges).expect("valid test problem")
    }

    /// `"0-1:0.3 1-2:0.7"` as `[(0, 1, 0.3), (1, 2, 0.7)]`: P(same object) of patch pairs.
    fn same_object(text: &str) -> Vec<(usize, usize, f64)> {
        text.split_whitespace()
            .map(|piece| {
                let (pair, p) = piece.split_once(':').expect("a-b:p");
                let [a, b] = patch_pair(pair);
                (a, b, p.parse().expect("a probability"))
            })
            .collect()
    }

    /// `"a-b"` as `[a, b]`.
    fn patch_pair(text: &str) -> [usize; 2] {
        let (a, b) = text.split_once('-').expect("a-b");
        [a, b].map(|i| i.parse().expect("a patch index"))
    }

    fn chain_graph() -> CompositionProblem {
        problem(
            6,
            &same_object("0-1:0.3 1-2:0.7 2-3:0.5 3-4:0.2 4-5:0.8 0-2:0.4 3-5:0.6"),
            0.15,
            "0-1 1-2 2-3 3-4 4-5",
        )
    }

    fn triangle_with_tail() -> CompositionProblem {
        problem(
            5,
            &same_object("0-1:0.6 1-2:0.5 0-2:0.7 2-3:0.4 3-4:0.55 1-3:0.3"),
            0.2,
            "0-1 1-2 0-2 2-3 3-4",
        )
    }

    fn two_clusters() -> CompositionProblem {
        let mut pairs = Vec::new();
        for a in 0..4 {
            for b in (a + 1)..4 {
                pairs.push((a, b, 0.75));
                pairs.push((a + 4, b + 4, 0.7));
            }
        }
        pairs.push((3, 4, 0.3));
        problem(
            8,
            &pairs,
            0.1,
            "0-1 1-2 2-3 0-3 0-2 4-5 5-6 6-7 4-7 5-7 3-4",
        )
    }

    fn near_deterministic() -> CompositionProblem {
        problem(
            6,
            &same_object("0-1:0.98 1-2:0.97 0-2:0.99 2-3:0.02 3-4:0.98 4-5:0.03 3-5:0.02"),
            0.02,
            "0-1 1-2 0-2 2-3 3-4 4-5 3-5",
        )
    }

    /// The sampler without a deadline, on a valid configuration.
    fn sample(problem: &CompositionProblem, config: &SamplerConfig) -> SampleResult {
        CompositionSampler::sample(problem, config, None).expect("samples")
    }

    /// A bound on the TV distance of the empirical distribution of N independent draws from
    /// `exact`, exceeded with probability at most ALPHA: the smaller of
    /// * Bretagnolle-Huber-Carol, P(TV >= eps) <= 2^K exp(-2 N eps^2) (good for few outcomes);
    /// * E[TV] <= 1/2 sum_k sqrt(p_k (1 - p_k) / N) (Jensen) plus McDiarmid (TV moves by at
    ///   most 1/N per draw), P(TV - E[TV] >= t) <= exp(-2 N t^2) (good for many small p_k).
    fn tv_bound(exact: &[Composition], n: f64) -> f64 {
        let k = exact.len() as f64;
        let bhc = ((k * std::f64::consts::LN_2 + (1.0 / ALPHA).ln()) / (2.0 * n)).sqrt();
        let mean = 0.5
            * exact
                .iter()
                .map(|c| (c.weight * (1.0 - c.weight) / n).sqrt())
                .sum::<f64>();
        let mcdiarmid = mean + ((1.0 / ALPHA).ln() / (2.0 * n)).sqrt();
        bhc.min(mcdiarmid)
    }

    /// Hoeffding with a Bonferroni correction over `pairs` marginals.
    fn marginal_bound(pairs: usize, n: f64) -> f64 {
        ((2.0 * pairs as f64 / ALPHA).ln() / (2.0 * n)).sqrt()
    }

    fn tv(exact: &[Composition], sampled: &[Composition]) -> f64 {
        let mut diff: HashMap<&[u32], f64> = HashMap::new();
        for c in exact {
            *diff.entry(&c.labels).or_insert(0.0) += c.weight;
        }
        for c in sampled {
            *diff.entry(&c.labels).or_insert(0.0) -= c.weight;
        }
        0.5 * diff.values().map(|d| d.abs()).sum::<f64>()
    }

    fn max_marginal_error(exact: &[Composition], sampled: &[Composition], n: usize) -> f64 {
        let a = same_object_marginals(exact, n);
        let b = same_object_marginals(sampled, n);
        a.iter()
            .zip(&b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max)
    }

    /// Runs the full sampler (CFTP + Algorithm 2 + pruning) and compares with the exact
    /// stationary distribution. The effective number of independent draws is taken as
    /// min(min ESS over connections, |H|): the assumption is that composition indicators mix
    /// no slower than the slowest connection.
    fn check_against_exact(name: &str, problem: &CompositionProblem, seed: u64) {
        let exact = stationary_distribution(problem, 1e-13, 200_000).expect("exact converges");
        let config = SamplerConfig {
            samples: 4000,
            n_ess: 1000.0,
            t_max: 1 << 20,
            seed,
            ..SamplerConfig::default()
        };
        let result = sample(problem, &config);
        let stats = &result.stats;
        assert_eq!(
            stats.stop_reason,
            StopReason::EssReached,
            "{name}: {stats:?}"
        );
        assert!(stats.coalesced, "{name}: CFTP did not coalesce");
        let sampled = merge_duplicates(&result.compositions);
        let n_eff = stats.min_ess.min(result.compositions.len() as f64);
        let measured_tv = tv(&exact.compositions, &sampled);
        let tv_tol = tv_bound(&exact.compositions, n_eff);
        let n = problem.n();
        let measured_marginal = max_marginal_error(&exact.compositions, &sampled, n);
        let marginal_tol = marginal_bound(n * (n - 1) / 2, n_eff);
        eprintln!(
            "{name}: E = {}, compositions = {}, drawn = {}, min ESS = {:.0}, TV = {measured_tv:.4} \
             (bound {tv_tol:.4}), max marginal error = {measured_marginal:.4} (bound {marginal_tol:.4}), \
             CFTP T = {}",
            problem.edges().len(),
            exact.compositions.len(),
            stats.samples_drawn,
            stats.min_ess,
            stats.cftp_horizon
        );
        assert!(measured_tv < tv_tol, "{name}: TV {measured_tv} >= {tv_tol}");
        assert!(
            measured_marginal < marginal_tol,
            "{name}: marginal error {measured_marginal} >= {marginal_tol}"
        );
    }

    #[test]
    fn small_problems_match_the_exact_distribution() {
        let synthetic = crate::synthetic::patch_graph(9, 12, 21).expect("valid");
        let cases = [
            ("chain", chain_graph(), 1),
            ("triangle+tail", triangle_with_tail(), 2),
            ("two clusters", two_clusters(), 3),
            ("near-deterministic", near_deterministic(), 4),
            ("synthetic 9 patches", synthetic, 5),
        ];
        for (name, problem, seed) in cases {
            check_against_exact(name, &problem, seed);
        }
    }

    /// CFTP's coalesced state alone, over independent seeds, is (nearly) an exact draw: with
    /// 100 starting states on 32 connection states almost every state is a start.
    #[test]
    fn cftp_samples_are_exact_draws() {
        let problem = triangle_with_tail();
        let exact = stationary_distribution(&problem, 1e-13, 200_000).expect("converges");
        let runs = 1500;
        let mut draws = Vec::with_capacity(runs);
        for seed in 0..runs as u64 {
            let config = SamplerConfig {
                samples: 1,
                n_ess: 0.0,
                seed: 1000 + seed,
                ..SamplerConfig::default()
            };
            let result = sample(&problem, &config);
            assert!(result.stats.coalesced);
            assert_eq!(result.compositions.len(), 1);
            draws.push(Composition {
                labels: result.compositions[0].labels.clone(),
                weight: 1.0 / runs as f64,
            });
        }
        let measured = tv(&exact.compositions, &merge_duplicates(&draws));
        let bound = tv_bound(&exact.compositions, runs as f64);
        eprintln!("CFTP draws: TV = {measured:.4} (bound {bound:.4}) over {runs} seeds");
        assert!(measured < bound, "CFTP TV {measured} >= {bound}");
    }

    #[test]
    fn same_seed_same_result_and_pruning_is_even() {
        let problem = two_clusters();
        let config = SamplerConfig {
            samples: 100,
            seed: 9,
            ..SamplerConfig::default()
        };
        let a = sample(&problem, &config);
        let b = sample(&problem, &config);
        assert_eq!(a.compositions, b.compositions);
        assert_eq!(a.stats.samples_drawn, b.stats.samples_drawn);
        assert_eq!(a.compositions.len(), 100.min(a.stats.samples_drawn));
        let total: f64 = a.compositions.iter().map(|c| c.weight).sum();
        assert!((total - 1.0).abs() < 1e-9);
        for c in &a.compositions {
            assert_eq!(c.labels, crate::composition::canonical_labels(&c.labels));
        }
        // Algorithm 2 draws whole doublings of the CFTP horizon.
        let ratio = a.stats.samples_drawn / a.stats.cftp_horizon;
        assert!(ratio.is_power_of_two(), "{:?}", a.stats);
    }

    #[test]
    fn t_max_caps_the_chain() {
        let config = SamplerConfig {
            n_ess: 1e9,
            t_max: 5000,
            ..SamplerConfig::default()
        };
        let result = sample(&two_clusters(), &config);
        assert_eq!(result.stats.stop_reason, StopReason::SampleLimit);
        assert_eq!(result.stats.samples_drawn, 5000);
        assert_eq!(result.compositions.len(), 2000);
    }

    #[test]
    fn deadline_returns_what_it_has() {
        let problem = crate::synthetic::patch_graph(80, 200, 7).expect("valid");
        let budget = Duration::from_millis(5);
        let started = Instant::now();
        let result =
            CompositionSampler::sample(&problem, &SamplerConfig::default(), Some(started + budget))
                .expect("samples");
        let elapsed = started.elapsed();
        eprintln!(
            "80 patches, 5 ms budget (debug build): {elapsed:?}, {:?}",
            result.stats
        );
        // Loose: unoptimised test builds are ~20x slower per batch of work, and the machine may
        // be shared. The work-based guarantee is checked exactly below.
        assert!(elapsed < budget + Duration::from_millis(200), "{elapsed:?}");
        assert!(!result.compositions.is_empty());
        assert!(result.compositions.iter().all(|c| c.labels.len() == 80));
        if result.stats.stop_reason == StopReason::Deadline {
            assert!(result.stats.samples_drawn >= 1);
        }
        assert_eq!(
            result.stats.overran_deadline,
            elapsed > budget || result.stats.overran_deadline
        );
        // A deadline already past still returns a valid composition.
        let past =
            CompositionSampler::sample(&problem, &SamplerConfig::default(), Some(Instant::now()))
                .expect("samples");
        assert_eq!(past.stats.stop_reason, StopReason::Deadline);
        assert!(!past.stats.coalesced);
        assert_eq!(past.compositions.len(), 1);
        // At most one batch of work after the deadline: one check interval, rounded up to a
        // whole time step of at most N_START chains.
        assert!(
            past.stats.cftp_chain_updates <= CFTP_CHECK_UPDATES + 100,
            "{:?}",
            past.stats
        );
        assert_eq!(past.stats.samples_drawn, 1);
    }

    #[test]
    fn no_connections_and_bad_config() {
        let problem = CompositionProblem::new(3, vec![0.5; 9], &[]).expect("valid");
        let result = sample(&problem, &SamplerConfig::default());
        assert_eq!(
            result.compositions,
            vec![Composition {
                labels: vec![0, 1, 2],
                weight: 1.0
            }]
        );
        assert_eq!(result.stats.stop_reason, StopReason::NoConnections);
        let bad =
            |config: SamplerConfig| CompositionSampler::sample(&problem, &config, None).map(|_| ());
        assert_eq!(
            bad(SamplerConfig {
                samples: 0,
                ..Default::default()
            }),
            Err(ConfigError::ZeroSamples)
        );
        assert_eq!(
            bad(SamplerConfig {
                n_start: 1,
                ..Default::default()
            }),
            Err(ConfigError::TooFewStarts { n_start: 1 })
        );
        assert!(matches!(
            bad(SamplerConfig {
                n_ess: f64::NAN,
                ..Default::default()
            }),
            Err(ConfigError::BadEss { .. })
        ));
        assert_eq!(
            bad(SamplerConfig {
                t_max: 0,
                ..Default::default()
            }),
            Err(ConfigError::ZeroTMax)
        );
        assert!(matches!(
            bad(SamplerConfig {
                cftp_budget_fraction: 0.0,
                ..Default::default()
            }),
            Err(ConfigError::BadCftpFraction { .. })
        ));
    }
}
