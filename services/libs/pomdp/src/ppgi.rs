//! Particle policy graph improvement (PPGI; Pajarinen & Kyrki, AIJ 2017; details in the
//! technical report arXiv:2009.02164).
//!
//! The policy is a layered graph: `depth` layers of `width` nodes. A node holds an action and,
//! for each observation, an edge to a node of the next layer; observations without their own
//! edge follow the node's default edge (this is how observations are grouped when there are more
//! than `max_observation_edges`). One improvement pass is
//!
//! 1. forward: particles from the current belief start at the root node and are pushed through
//!    the graph (each node's action, the sampled observation picks the edge); every node keeps
//!    the particles that reached it, a sample of its belief;
//! 2. backward, last layer first: for each node and each legal action, every sampled particle is
//!    stepped once, and the value of continuing in each next-layer node is estimated by running
//!    the (already improved) rest of the graph from the successor state. For each observation
//!    group the best next node is chosen; the action whose chosen edges give the highest
//!    Monte-Carlo value replaces the node's current configuration only if it beats the current
//!    configuration evaluated on the same samples, so a pass never makes a node worse on its
//!    own belief sample;
//! 3. nodes no particle reached are improved on the belief of a sampled history: particles of a
//!    node of the previous layer (reached or itself given a sampled history, so histories
//!    compound layer by layer) stepped with the parent's action or another one (a random one, or
//!    the parent's runner-up: [`SpareHistory`]) and filtered on one sampled observation, so they
//!    become useful alternatives for the edges above them.
//!
//! With [`PpgiConfig::skip_root`] the root's step also values starting now in each node of the
//! second layer, as if the root's action were skipped; when that wins, the graph moves up one
//! layer as after a real step (the one change that leaves "a wasted action, then the plan").
//!
//! Nodes first reached take the rollout policy's action, so the initial graph is as good as the
//! rollout policy. Anytime: passes repeat until the deadline; the clock is read every few
//! samples of a node evaluation, a node cut short is left unchanged, and when only the root's
//! (measured) cost is left the pass skips to the root, which decides the executed action. After
//! a real step the graph is shifted one layer (the edge followed becomes the new root) and a new
//! last layer is appended.
//! Beyond the last layer values come from `leaf_rollout_steps` steps of the model's rollout
//! policy (0 = no tail value).
//!
//! On several search threads the pass stays as it is and the work inside a layer is shared
//! out: the samples and one random stream per sample are drawn for each of the layer's nodes
//! first, then every candidate action of every node is evaluated on its own on a rayon pool (a
//! layer's nodes only read the layers below), and each node takes its best in the actions'
//! order; the graph a number of passes builds is the same on any number of threads.

use std::ops::ControlFlow;
use std::sync::Arc;
use std::time::{Duration, Instant};

use rand::{Rng, SeedableRng};
use rayon::prelude::*;
use statrs::distribution::{ContinuousCDF, Normal};

use crate::belief::ParticleBelief;
use crate::model::{DiscountedReturn, PomdpModel, Rollout, SharedModel, SimRng, rollout_return};
use crate::parallel::{MAX_SEARCH_THREADS, MERGE_RESERVE};
use crate::{OnlineSolver, PlanError, PlanStats, Planned};

/// PPGI parameters.
#[derive(Clone, Debug)]
pub struct PpgiConfig {
    /// Nodes per layer.
    pub width: usize,
    /// Layers (the planning horizon of the graph).
    pub depth: usize,
    /// Particles pushed through the graph in the forward pass.
    pub particles: usize,
    /// Particles per node used to evaluate each action in the backward pass.
    pub samples_per_node: usize,
    /// Particles the root evaluates each action on (the root decides the executed action, so
    /// it is worth a larger sample; capped by `particles`).
    pub root_samples: usize,
    /// Observations with their own edge per node; rarer ones share the default edge.
    pub max_observation_edges: usize,
    /// Rollout steps of the model's rollout policy valued after the last layer.
    pub leaf_rollout_steps: usize,
    /// A node changes only if its gain exceeds this many standard errors of the paired
    /// per-sample difference (0: any in-sample gain).
    pub acceptance_z: f64,
    /// Whether that threshold allows for the number of candidates the node compared.
    pub acceptance_correction: AcceptanceCorrection,
    /// How a candidate action's value with the edges chosen for it is estimated.
    pub action_value: ActionValue,
    /// Whether the root may skip its action: when starting now in a node of the next layer is
    /// worth more than the root's action followed by its edges, the graph is shifted as if the
    /// action had been taken, without taking it (see [`Ppgi::skip_root`]).
    pub skip_root: bool,
    /// Which action the history given to a node no particle reached takes, when it does not
    /// follow its parent's.
    pub spare_history: SpareHistory,
    /// Time kept in reserve before the deadline for returning the answer.
    pub safety_margin: Duration,
    /// Stop after this many complete passes even if time is left (`None`: until the deadline).
    /// With a cap the answer no longer depends on the machine's speed, only on the seed.
    pub max_passes: Option<u64>,
    /// The policy that gives a node reached for the first time its action, and that rolls out
    /// beyond the last layer.
    pub rollout: Rollout,
    /// Seed of the solver's random stream.
    pub seed: u64,
    /// Fit the graph's depth to the time a step has (`None`: always `depth` layers). A pass is
    /// priced from what the last forward pass and each layer's last improvement took; when
    /// this many passes of the graph would not fit in the step's budget, the deepest graph
    /// that would (at least [`MIN_FITTED_DEPTH`] layers) is kept and the layers below it
    /// dropped, as soon as a layer's cost says so, and after a step with room for twice as
    /// many passes of a graph one layer deeper, a layer is added (up to `depth`). A layer
    /// dropped leaves its share of the horizon to the leaf rollout. `plan` fits the depth;
    /// [`Ppgi::improve`] called on its own, before any `plan`, leaves it as it is.
    pub fitted_passes: Option<u32>,
    /// Threads one search runs on (clamped to 1..=[`MAX_SEARCH_THREADS`]): the candidate
    /// actions of a layer's nodes are evaluated on a pool of this many threads, the rest of a
    /// pass stays on one. Every random draw is made before the work is shared out, so the graph a number
    /// of passes builds does not depend on the threads, only how many passes fit the deadline.
    pub search_threads: usize,
}

impl Default for PpgiConfig {
    fn default() -> Self {
        Self {
            width: 5,
            depth: 10,
            particles: 200,
            samples_per_node: 16,
            root_samples: 64,
            max_observation_edges: 8,
            leaf_rollout_steps: 0,
            acceptance_z: 1.0,
            acceptance_correction: AcceptanceCorrection::None,
            action_value: ActionValue::InSample,
            skip_root: false,
            spare_history: SpareHistory::Random,
            safety_margin: Duration::from_micros(150),
            max_passes: None,
            rollout: Rollout::Model,
            seed: 0,
            fitted_passes: None,
            search_threads: 1,
        }
    }
}

/// How a node's acceptance threshold allows for the candidates it compares.
///
/// A node values each of its k candidate actions (with the edges chosen for it) and takes the
/// best when it beats the current configuration by `acceptance_z` standard errors. With k
/// candidates of equal true value, the best of k noisy gains passes a threshold meant for one
/// far more often than 1 - Φ(z): for z = 1 and RockSample's 13 actions, most of the time were
/// the gains independent. Over hundreds of passes a step those false changes random-walk the
/// graph (README, "The PPGI sweep").
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum AcceptanceCorrection {
    /// `acceptance_z` whatever the number of candidates.
    #[default]
    None,
    /// Šidák's correction: the threshold z_k with Φ(z_k)^k = Φ(z), so that the chance of any
    /// of k independent null gains passing it is the chance, 1 - Φ(z), of one passing z
    /// (z = 1: 1.59 for Tiger's 3 actions, 2.22 for RockSample(7,8)'s 13).
    Sidak,
    /// Choose on one sample, judge on another: the best candidate on the node's sample (any
    /// in-sample gain) is valued again, with the current configuration, on a fresh sample
    /// (states drawn anew from the node's particles, new random streams), and replaces it only
    /// if its gain there exceeds `acceptance_z` standard errors. The fresh sample played no
    /// part in the choice, so the gain measured on it carries no selection bias (the winner's
    /// curse is removed rather than outweighed), whatever the number of candidates; the edges
    /// chosen per observation are judged with the action. It costs one or two evaluations more
    /// per node that would change. With few particles at a node the fresh draw repeats some of
    /// the same states; only the random streams are then new.
    Holdout,
}

impl AcceptanceCorrection {
    /// The name on the command line.
    pub fn name(self) -> &'static str {
        match self {
            AcceptanceCorrection::None => "none",
            AcceptanceCorrection::Sidak => "sidak",
            AcceptanceCorrection::Holdout => "holdout",
        }
    }

    /// The threshold, in standard errors, for the best of `candidates` gains on the sample
    /// that chose it, when one gain alone would need `z` (0 for [`AcceptanceCorrection::Holdout`],
    /// which tests `z` on its fresh sample instead).
    pub fn threshold(self, z: f64, candidates: usize) -> f64 {
        match self {
            AcceptanceCorrection::None => z,
            AcceptanceCorrection::Holdout => 0.0,
            AcceptanceCorrection::Sidak if candidates <= 1 || z <= 0.0 => z,
            AcceptanceCorrection::Sidak => {
                let normal = Normal::standard();
                let per_candidate = normal.cdf(z).powf(1.0 / candidates as f64);
                normal.inverse_cdf(per_candidate)
            }
        }
    }
}

/// The action of the history a node no particle reached is improved on, when that history
/// does not follow its parent's action (half the time).
///
/// A node's candidate actions are valued with the edges each can choose into the next layer,
/// and the next layer's reached nodes are fitted to what follows the node's current action.
/// Any other action is valued with nodes made for other beliefs, so it loses against the
/// current one even when it would be worth more with a continuation of its own: the local
/// optimum of improving one node at a time. The unreached nodes are the next layer's spare
/// capacity, and what history they are given decides which alternatives get a continuation
/// fitted to them.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum SpareHistory {
    /// A legal action drawn uniformly (the original PPGI): on RockSample one of 13, so a spare
    /// node rarely fits the alternative its parent would take.
    #[default]
    Random,
    /// The parent's runner-up: the best-valued of the other candidate actions in its last
    /// improvement (a random legal one before it had any), so the alternative closest to
    /// winning is valued next time with a continuation fitted to it.
    RunnerUp,
}

impl SpareHistory {
    /// The name on the command line.
    pub fn name(self) -> &'static str {
        match self {
            SpareHistory::Random => "random",
            SpareHistory::RunnerUp => "runner-up",
        }
    }
}

/// How a node values a candidate action followed by the edges chosen for it.
///
/// Each observation group's edge goes to the next-layer node with the highest value over the
/// group's samples. Valued on those same samples, the choice is optimistic (the best of
/// `width` noisy sums), and the more groups an action splits its samples into, the smaller
/// each group and the larger the bias: on RockSample a check (two groups) is overvalued against
/// a move (one group). (README, "Where the checks come from": a smaller effect there than the
/// root's local optimum that [`PpgiConfig::skip_root`] leaves.)
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum ActionValue {
    /// The edges chosen and valued on the same samples (the original PPGI).
    #[default]
    InSample,
    /// Two-fold cross-fitting: the samples are split by the parity of their index, each
    /// half's edges are chosen on the other half, and each sample is valued with the edges of
    /// the half it is not in; a group without samples in the choosing half follows that half's
    /// best node over all its samples. No sample values the choice it made, so the estimate
    /// carries no selection bias (slightly pessimistic: each choice sees half the samples). The
    /// edges kept are still chosen on all samples, and no simulation is added.
    CrossFit,
}

impl ActionValue {
    /// The name on the command line.
    pub fn name(self) -> &'static str {
        match self {
            ActionValue::InSample => "in-sample",
            ActionValue::CrossFit => "cross-fit",
        }
    }
}

#[derive(Clone, Debug)]
struct GraphNode<A, O> {
    action: A,
    /// Not yet given an action by the rollout policy or an improvement.
    fresh: bool,
    edges: Vec<(O, u32)>,
    default_next: u32,
    /// The best-valued other action of the node's last improvement ([`SpareHistory::RunnerUp`]).
    runner_up: Option<A>,
}

impl<A: Copy, O: Copy + Eq> GraphNode<A, O> {
    #[inline]
    fn next(&self, observation: O) -> u32 {
        for &(o, next) in &self.edges {
            if o == observation {
                return next;
            }
        }
        self.default_next
    }
}

/// Result of one improvement pass.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PassOutcome {
    /// Whether the pass ran to the end (false: cut short by the deadline).
    pub complete: bool,
    /// Nodes whose action or edges changed.
    pub nodes_changed: usize,
}

/// A layer whose candidate actions took less thread time than this to evaluate is evaluated on
/// one thread: sharing it out costs a wake-up of the other threads (microseconds), and late in
/// an episode, when simulations end within a step or two, most layers are that cheap.
pub const PARALLEL_MIN_WORK: Duration = Duration::from_micros(50);

/// The fewest layers a depth fitted to the budget ([`PpgiConfig::fitted_passes`]) keeps: the
/// root and one layer below it, so that the root can still skip its action.
pub const MIN_FITTED_DEPTH: usize = 2;

/// An anytime PPGI planner bound to one model.
pub struct Ppgi<'m, M: PomdpModel> {
    model: &'m M,
    config: PpgiConfig,
    rng: SimRng,
    /// `layers[0]` is the current layer; `root` indexes the node matching the current belief.
    layers: Vec<Vec<GraphNode<M::Action, M::Observation>>>,
    root: u32,
    /// Wall time of the last root improvement (for the anytime root reservation).
    root_cost: Duration,
    particles: Vec<Vec<Vec<M::State>>>,
    legal: Vec<M::Action>,
    rollout_scratch: Vec<M::Action>,
    /// The nodes being improved at once: their samples, candidate actions and evaluations
    /// (one node on one thread; a layer's nodes on the pool).
    work: Vec<NodeWork<M::State, M::Action, M::Observation>>,
    /// The nodes of a layer improved at once.
    layer_nodes: Vec<usize>,
    /// The threads a layer's candidate actions are evaluated on (`None`: the calling thread).
    pool: Option<Arc<rayon::ThreadPool>>,
    /// Per layer, the thread time its last evaluation took (its nodes' candidate actions;
    /// `None`: not measured yet); a layer cheaper than [`PARALLEL_MIN_WORK`] is evaluated on
    /// one thread, and on the pool a layer whose share of it would not fit is skipped.
    evaluation_cost: Vec<Option<Duration>>,
    /// Per layer, the wall time of its last improvement that ran to the end of the layer
    /// (`None`: not measured since the layer was added), for pricing a pass at each depth.
    layer_cost: Vec<Option<Duration>>,
    /// Wall time of the last forward pass, with the unreached nodes' history beliefs.
    forward_cost: Duration,
    /// The budget of the step being planned (from `plan` to its deadline), kept between steps
    /// for growing the graph; `None` until the first `plan` after a reset, so that
    /// [`Ppgi::improve`] called on its own leaves the depth as it is.
    step_budget: Option<Duration>,
    /// Nodes whose candidate actions were evaluated on the pool.
    parallel_nodes: u64,
    /// Root actions skipped ([`PpgiConfig::skip_root`]).
    skipped_roots: u64,
    /// The values of starting in each next-layer node, per root sample (for the skip).
    skip_values: Vec<f64>,
    /// The fresh sample and evaluations of [`AcceptanceCorrection::Holdout`].
    holdout: Holdout<M::State, M::Action, M::Observation>,
    /// The holdouts' own random stream: a layer's nodes draw their samples before (on the
    /// pool) or between (node by node) the holdouts, so one stream would make the graph
    /// depend on the number of threads.
    holdout_rng: SimRng,
}

/// Mixed into the seed of the holdouts' random stream.
const HOLDOUT_STREAM: u64 = 0x6a09_e667_f3bc_c908;

/// Mixed into a root sample's stream seed for the runs that value skipping the root's action.
const SKIP_STREAM: u64 = 0xbb67_ae85_84ca_a73b;

impl<'m, M: SharedModel> Ppgi<'m, M> {
    /// A planner; the graph is built on the first `plan`. Width, depth, particle and sample
    /// counts below 1 are raised to 1. With more than one search thread the pool is started
    /// here; if the system refuses its threads the search runs on the calling thread
    /// ([`Ppgi::search_threads`] then says 1).
    pub fn new(model: &'m M, mut config: PpgiConfig) -> Self {
        config.width = config.width.max(1);
        config.depth = config.depth.max(1);
        config.particles = config.particles.max(1);
        config.samples_per_node = config.samples_per_node.max(1);
        // Edge choices per action are kept in a fixed 64-slot array (one slot is overflow).
        config.max_observation_edges = config.max_observation_edges.clamp(1, 63);
        config.search_threads = config.search_threads.clamp(1, MAX_SEARCH_THREADS);
        config.fitted_passes = config.fitted_passes.map(|passes| passes.max(1));
        let pool = (config.search_threads > 1)
            .then(|| {
                rayon::ThreadPoolBuilder::new()
                    .num_threads(config.search_threads)
                    .thread_name(|i| format!("ppgi-search-{i}"))
                    .build()
                    .ok()
            })
            .flatten()
            .map(Arc::new);
        Self {
            model,
            rng: SimRng::seed_from_u64(config.seed),
            holdout_rng: SimRng::seed_from_u64(config.seed ^ HOLDOUT_STREAM),
            config,
            layers: Vec::new(),
            root: 0,
            root_cost: Duration::ZERO,
            particles: Vec::new(),
            legal: Vec::new(),
            rollout_scratch: Vec::new(),
            work: Vec::new(),
            layer_nodes: Vec::new(),
            pool,
            evaluation_cost: Vec::new(),
            layer_cost: Vec::new(),
            forward_cost: Duration::ZERO,
            step_budget: None,
            parallel_nodes: 0,
            skipped_roots: 0,
            skip_values: Vec::new(),
            holdout: Holdout::default(),
        }
    }

    /// The threads one search runs on.
    pub fn search_threads(&self) -> usize {
        self.pool
            .as_ref()
            .map_or(1, |pool| pool.current_num_threads())
    }

    /// Nodes whose candidate actions were evaluated on several threads so far (0 on one thread).
    pub fn parallel_nodes(&self) -> u64 {
        self.parallel_nodes
    }

    /// Root actions skipped so far ([`PpgiConfig::skip_root`]).
    pub fn skipped_roots(&self) -> u64 {
        self.skipped_roots
    }

    /// The root node's action (the one `plan` returns), if the graph exists.
    pub fn root_action(&self) -> Option<M::Action> {
        self.layers
            .first()
            .and_then(|l| l.get(self.root as usize))
            .map(|n| n.action)
    }

    /// Builds the graph for `belief` if there is none yet.
    fn ensure_graph(&mut self, belief: &ParticleBelief<M::State>) -> Result<(), PlanError> {
        if self.layers.is_empty() {
            let probe = belief.particles()[0].clone();
            self.build_graph(&probe)?;
        }
        Ok(())
    }

    fn build_graph(&mut self, probe: &M::State) -> Result<(), PlanError> {
        self.model.legal_actions(probe, &mut self.legal);
        if self.legal.is_empty() {
            return Err(PlanError::NoLegalAction);
        }
        let (width, depth) = (self.config.width, self.config.depth);
        self.layers = (0..depth)
            .map(|_| {
                (0..width)
                    .map(|q| GraphNode {
                        action: self.legal[q % self.legal.len()],
                        fresh: true,
                        edges: Vec::with_capacity(self.config.max_observation_edges),
                        default_next: 0,
                        runner_up: None,
                    })
                    .collect()
            })
            .collect();
        self.particles = (0..depth)
            .map(|_| (0..width).map(|_| Vec::new()).collect())
            .collect();
        self.evaluation_cost = vec![None; depth];
        self.layer_cost = vec![None; depth];
        self.root = 0;
        Ok(())
    }

    /// Monte-Carlo value of the current graph policy from `belief`, averaged over `simulations`
    /// runs with their own random stream seeded by `seed` (so two graphs can be compared on
    /// common random numbers).
    pub fn policy_value(
        &self,
        belief: &ParticleBelief<M::State>,
        simulations: usize,
        seed: u64,
    ) -> f64 {
        if self.layers.is_empty() || simulations == 0 {
            return 0.0;
        }
        let mut rng = SimRng::seed_from_u64(seed);
        let mut scratch = Vec::new();
        let continuation = self.continuation();
        let mut total = 0.0;
        for _ in 0..simulations {
            let mut state = belief.sample(&mut rng).clone();
            total += continuation.value_from(0, self.root, &mut state, &mut scratch, &mut rng);
        }
        total / simulations as f64
    }

    /// One forward and backward pass, stopping early at `deadline`.
    pub fn improve(
        &mut self,
        belief: &ParticleBelief<M::State>,
        deadline: Instant,
    ) -> Result<PassOutcome, PlanError> {
        self.ensure_graph(belief)?;
        let reserve = self.config.safety_margin;
        let mut outcome = PassOutcome {
            complete: false,
            nodes_changed: 0,
        };
        let forward_deadline = deadline.checked_sub(reserve).unwrap_or(deadline);
        let started = Instant::now();
        if !self.forward(belief, forward_deadline) {
            return Ok(outcome);
        }
        let depth = self.layers.len();
        // Unreached nodes get the belief of a sampled history, layer by layer from the top so
        // that histories compound (a node below a generated one can extend its history).
        for layer in 1..depth {
            for node in 0..self.config.width {
                if self.particles[layer][node].is_empty() {
                    self.sample_history_belief(layer, node);
                }
            }
        }
        self.forward_cost = started.elapsed();
        let mut skipped = false;
        for layer in (0..depth).rev() {
            if skipped && layer > 0 {
                continue;
            }
            let in_time = if self.pool.is_some() {
                self.improve_layer_at_once(layer, deadline, &mut skipped, &mut outcome)
            } else {
                self.improve_layer_node_by_node(layer, deadline, &mut skipped, &mut outcome)
            };
            if !in_time {
                return Ok(outcome);
            }
            if layer > 0 && self.fit_depth() {
                // The graph was cut below this layer: the pass ends here, unfinished, and the
                // next one runs on the fitted graph.
                return Ok(outcome);
            }
        }
        outcome.complete = !skipped;
        Ok(outcome)
    }

    /// The backward pass at `layer` on one thread, node by node: the clock is read before each
    /// node, and when only the root's (measured) cost is left the rest of the pass is skipped
    /// (`skipped`) so that the root, which decides the action, is still improved. False if the
    /// deadline passed.
    fn improve_layer_node_by_node(
        &mut self,
        layer: usize,
        deadline: Instant,
        skipped: &mut bool,
        outcome: &mut PassOutcome,
    ) -> bool {
        let reserve = self.config.safety_margin;
        let layer_started = Instant::now();
        let nodes = if layer == 0 { 1 } else { self.config.width };
        for slot in 0..nodes {
            let node = if layer == 0 { self.root as usize } else { slot };
            if let ControlFlow::Break(in_time) =
                self.may_start(layer, deadline, Duration::ZERO, skipped)
            {
                return in_time;
            }
            if self.particles[layer][node].is_empty() {
                continue;
            }
            let started = Instant::now();
            let work_deadline = deadline.checked_sub(reserve).unwrap_or(deadline);
            match self.improve_nodes(layer, &[node], false, work_deadline) {
                Some(changed) => outcome.nodes_changed += changed,
                None => return false,
            }
            if layer == 0 {
                self.root_cost = started.elapsed();
            }
        }
        self.layer_cost[layer] = Some(layer_started.elapsed());
        true
    }

    /// The backward pass at `layer` on the pool: every reached node's candidate actions are
    /// evaluated together (the nodes of a layer only read the layers below them), then each
    /// node takes its best in node order, as node by node does. The layer is skipped when its
    /// last cost, shared over the threads, and the root's would not fit before the deadline.
    /// False if the deadline passed.
    fn improve_layer_at_once(
        &mut self,
        layer: usize,
        deadline: Instant,
        skipped: &mut bool,
        outcome: &mut PassOutcome,
    ) -> bool {
        let reserve = self.config.safety_margin;
        let started = Instant::now();
        let last_cost = self.evaluation_cost[layer];
        let share = last_cost.unwrap_or_default() / self.search_threads() as u32;
        if let ControlFlow::Break(in_time) = self.may_start(layer, deadline, share, skipped) {
            return in_time;
        }
        let mut nodes = std::mem::take(&mut self.layer_nodes);
        nodes.clear();
        if layer == 0 {
            nodes.push(self.root as usize);
        } else {
            nodes.extend((0..self.config.width).filter(|&n| !self.particles[layer][n].is_empty()));
        }
        let parallel = last_cost.is_none_or(|cost| cost >= PARALLEL_MIN_WORK);
        let work_deadline = deadline.checked_sub(reserve).unwrap_or(deadline);
        let changed = self.improve_nodes(layer, &nodes, parallel, work_deadline);
        self.layer_nodes = nodes;
        if layer == 0 {
            self.root_cost = started.elapsed();
        }
        let Some(changed) = changed else {
            return false;
        };
        self.layer_cost[layer] = Some(started.elapsed());
        outcome.nodes_changed += changed;
        true
    }

    /// Whether work expected to take `work` may start at `layer` of the backward pass before
    /// `deadline`: `Continue`, or `Break` with what the layer loop returns: false when the
    /// safety margin is reached; true, with `skipped` set, when the time left would only cover
    /// the root (anytime: the root decides the action, so the rest of the pass is skipped and
    /// the root improved on the graph as it is).
    fn may_start(
        &self,
        layer: usize,
        deadline: Instant,
        work: Duration,
        skipped: &mut bool,
    ) -> ControlFlow<bool> {
        let now = Instant::now() + self.config.safety_margin;
        if now >= deadline {
            ControlFlow::Break(false)
        } else if layer > 0 && now + self.root_cost.mul_f64(1.5) + work >= deadline {
            *skipped = true;
            ControlFlow::Break(true)
        } else {
            ControlFlow::Continue(())
        }
    }

    /// Improvement passes until `deadline` (or the pass cap) on the calling thread, then the
    /// root's action.
    fn plan_here(
        &mut self,
        belief: &ParticleBelief<M::State>,
        deadline: Instant,
    ) -> Planned<M::Action> {
        let started = Instant::now();
        self.ensure_graph(belief)?;
        self.step_budget = Some(deadline.saturating_duration_since(started));
        let mut passes = 0u64;
        let cap = self.config.max_passes.unwrap_or(u64::MAX);
        while passes < cap && Instant::now() + self.config.safety_margin < deadline {
            if self.improve(belief, deadline)?.complete {
                passes += 1;
            }
        }
        // The graph may hold an action that is illegal in this belief (a shifted layer built for
        // other histories) if no pass reached the root in time: fall back to a legal one.
        let probe = &belief.particles()[0];
        self.model.legal_actions(probe, &mut self.legal);
        let mut action = self.root_action().ok_or(PlanError::NoLegalAction)?;
        if !self.legal.contains(&action) {
            action = *self.legal.first().ok_or(PlanError::NoLegalAction)?;
        }
        let stats = PlanStats {
            iterations: passes,
            elapsed: started.elapsed(),
            tree_size: self.config.width * self.layers.len(),
            depth: self.layers.len(),
        };
        Ok((action, stats))
    }

    /// Pushes belief particles through the graph; false if the deadline passed.
    fn forward(&mut self, belief: &ParticleBelief<M::State>, deadline: Instant) -> bool {
        for layer in &mut self.particles {
            layer.iter_mut().for_each(Vec::clear);
        }
        let root = self.root as usize;
        for _ in 0..self.config.particles {
            let state = belief.sample(&mut self.rng).clone();
            self.particles[0][root].push(state);
        }
        let depth = self.layers.len();
        for layer in 0..depth {
            if Instant::now() >= deadline {
                return false;
            }
            let (current, rest) = self.particles.split_at_mut(layer + 1);
            let mut no_next: Vec<Vec<M::State>> = Vec::new();
            let next_layer = rest.first_mut().unwrap_or(&mut no_next);
            for (node, states) in current[layer].iter().enumerate() {
                let graph_node = &mut self.layers[layer][node];
                // A node reached for the first time starts from the rollout policy's choice, so
                // the initial graph is as good as the rollout policy along the reached paths.
                if graph_node.fresh && !states.is_empty() {
                    graph_node.fresh = false;
                    if let Some(action) = self.config.rollout.action(
                        self.model,
                        &states[0],
                        &mut self.rollout_scratch,
                        &mut self.rng,
                    ) {
                        graph_node.action = action;
                    }
                }
                let graph_node = &self.layers[layer][node];
                if layer + 1 == depth {
                    continue;
                }
                for state in states {
                    let mut next = state.clone();
                    let t = self.model.step(&mut next, graph_node.action, &mut self.rng);
                    if !t.terminal {
                        next_layer[graph_node.next(t.observation) as usize].push(next);
                    }
                }
            }
        }
        true
    }

    /// Gives unreached node (`layer` >= 1, `node`) the belief of a sampled history: a node of
    /// the previous layer holding particles, an action, one sampled observation. False if none.
    fn sample_history_belief(&mut self, layer: usize, node: usize) -> bool {
        let width = self.config.width;
        let start = self.rng.random_range(0..width);
        let Some(parent) = (0..width)
            .map(|i| (start + i) % width)
            .find(|&p| !self.particles[layer - 1][p].is_empty())
        else {
            return false;
        };
        let (before, after) = self.particles.split_at_mut(layer);
        let source = &before[layer - 1][parent];
        let target = &mut after[0][node];
        self.model.legal_actions(&source[0], &mut self.legal);
        if self.legal.is_empty() {
            return false;
        }
        // Half the time follow the parent's own action (histories the graph could produce),
        // otherwise explore another one (SpareHistory).
        let parent_node = &self.layers[layer - 1][parent];
        let runner_up = parent_node
            .runner_up
            .filter(|_| self.config.spare_history == SpareHistory::RunnerUp)
            .filter(|a| self.legal.contains(a));
        let action = if self.rng.random::<bool>() {
            parent_node.action
        } else if let Some(action) = runner_up {
            action
        } else {
            self.legal[self.rng.random_range(0..self.legal.len())]
        };
        let mut first = source[self.rng.random_range(0..source.len())].clone();
        let t = self.model.step(&mut first, action, &mut self.rng);
        if t.terminal {
            return false;
        }
        let wanted = t.observation;
        target.push(first);
        let tries = 4 * self.config.samples_per_node;
        for _ in 0..tries {
            if target.len() >= self.config.samples_per_node {
                break;
            }
            let mut state = source[self.rng.random_range(0..source.len())].clone();
            let t = self.model.step(&mut state, action, &mut self.rng);
            if !t.terminal && t.observation == wanted {
                target.push(state);
            }
        }
        true
    }

    /// Improves `nodes` of `layer` on their particle samples. `Some(nodes changed)`, or `None`
    /// if the deadline passed (the nodes are then left as they were).
    ///
    /// Sample `j` of a node gets one random stream used for every action and every candidate
    /// next node, so all configurations are compared on common random numbers; per-sample
    /// values are then paired and a change must win by `acceptance_z` standard errors of the
    /// paired difference (on top of winning in-sample at all), which keeps Monte-Carlo noise
    /// from churning the graph. Every random draw is made here, in node order, before any
    /// action is evaluated; each candidate action is then evaluated on its own into its own
    /// buffer (on the pool when `parallel`), and each node takes the best in the actions'
    /// order, so one thread and several make the same choices.
    fn improve_nodes(
        &mut self,
        layer: usize,
        nodes: &[usize],
        parallel: bool,
        deadline: Instant,
    ) -> Option<usize> {
        let mut work = std::mem::take(&mut self.work);
        if work.len() < nodes.len() {
            work.resize_with(nodes.len(), NodeWork::default);
        }
        let work_used = &mut work[..nodes.len()];
        for (slot, &node) in work_used.iter_mut().zip(nodes) {
            self.prepare(layer, node, slot);
        }
        let parallel = parallel && self.pool.is_some();
        if parallel {
            self.parallel_nodes += nodes.len() as u64;
        }
        let in_time = {
            let continuation = self.continuation();
            let (layers, config) = (&self.layers, &self.config);
            let gamma = self.model.discount();
            let evaluate_node = |slot: &mut NodeWork<M::State, M::Action, M::Observation>| {
                let NodeWork {
                    node,
                    samples,
                    streams,
                    actions,
                    evaluations,
                } = slot;
                let current = &layers[layer][*node];
                let sample = (&samples[..], &streams[..]);
                let context = NodeContext::new(
                    config,
                    gamma,
                    (layer, layers.len()),
                    current,
                    sample,
                    deadline,
                );
                let evaluate = |(out, &action): (&mut Evaluation<_, _>, &M::Action)| {
                    continuation.evaluate(&context, action, out)
                };
                let used = &mut evaluations[..actions.len()];
                if parallel {
                    used.par_iter_mut()
                        .zip(actions.par_iter())
                        .with_max_len(1)
                        .all(evaluate)
                } else {
                    used.iter_mut().zip(actions.iter()).all(evaluate)
                }
            };
            match self.pool.as_deref().filter(|_| parallel) {
                Some(pool) => {
                    pool.install(|| work_used.par_iter_mut().with_max_len(1).all(evaluate_node))
                }
                None => work_used.iter_mut().all(evaluate_node),
            }
        };
        let outcome = in_time.then(|| {
            let mut cost: Duration = work_used
                .iter()
                .flat_map(|slot| slot.evaluations[..slot.actions.len()].iter())
                .map(|e| e.cost)
                .sum();
            let mut changed = 0;
            for slot in work_used.iter() {
                let evaluated = &slot.evaluations[..slot.actions.len()];
                let started = Instant::now();
                if layer == 0
                    && self.config.skip_root
                    && let Some(next) = self.skip_root(slot, evaluated, deadline)
                {
                    self.shift(next);
                    self.skipped_roots += 1;
                    changed += 1;
                    cost += started.elapsed();
                    continue;
                }
                let applied = self.apply_best(layer, slot.node, &slot.actions, evaluated, deadline);
                if applied.is_some() {
                    let target = &mut self.layers[layer][slot.node];
                    target.runner_up = runner_up(&slot.actions, evaluated, target.action);
                }
                cost += started.elapsed();
                match applied {
                    Some(true) => changed += 1,
                    Some(false) => {}
                    // The deadline came in a holdout: the nodes left keep their configuration.
                    None => break,
                }
            }
            self.evaluation_cost[layer] = Some(cost);
            changed
        });
        self.work = work;
        outcome
    }

    /// Takes the best of the evaluated `actions` (the first of equal values, in order) in place
    /// of node (`layer`, `node`)'s configuration if the gain over the current one is
    /// significant (with [`AcceptanceCorrection::Holdout`], on a fresh sample too); whether it
    /// did, or `None` if the deadline passed in the holdout (the node then keeps its own).
    fn apply_best(
        &mut self,
        layer: usize,
        node: usize,
        actions: &[M::Action],
        evaluations: &[Evaluation<M::Action, M::Observation>],
        deadline: Instant,
    ) -> Option<bool> {
        let mut best: Option<usize> = None;
        for (index, evaluation) in evaluations.iter().enumerate() {
            if evaluation.value > best.map_or(f64::NEG_INFINITY, |b| evaluations[b].value) {
                best = Some(index);
            }
        }
        let current = evaluations.iter().find(|e| e.is_current);
        let (Some(best), Some(current)) = (best, current) else {
            return Some(false);
        };
        let chosen = &evaluations[best];
        if !self.is_significant_gain(chosen, current, evaluations.len()) {
            return Some(false);
        }
        if self.config.acceptance_correction == AcceptanceCorrection::Holdout
            && !self.holds_out(layer, node, actions[best], chosen, deadline)?
        {
            return Some(false);
        }
        let target = &mut self.layers[layer][node];
        target.fresh = false;
        target.action = actions[best];
        target.edges.clear();
        target.edges.extend(chosen.edges.iter().copied());
        target.default_next = chosen.default_next;
        Some(true)
    }

    /// The next-layer node to start in now instead of taking the root's action, if that is
    /// worth more ([`PpgiConfig::skip_root`]).
    ///
    /// Improving one node at a time settles easily in a local optimum: a root action that
    /// changes little (a check whose answer the graph below ignores, a move undone later)
    /// followed by a plan. Any other root action, followed by nodes fitted to what comes after
    /// the current one, is worth less, and "the plan now" would need every layer below moved
    /// up by one, which no single node's change can do. So each next-layer
    /// node is also valued from the root's own samples, as if the root's action were skipped;
    /// the best of them on the even-numbered samples is judged on the odd-numbered ones, paired
    /// against the root's current configuration, by `acceptance_z` standard errors (no sample
    /// judges the choice it made). `None` if the current configuration holds, the sample is too
    /// small to split, or the deadline passed.
    fn skip_root(
        &mut self,
        slot: &NodeWork<M::State, M::Action, M::Observation>,
        evaluations: &[Evaluation<M::Action, M::Observation>],
        deadline: Instant,
    ) -> Option<u32> {
        let current = evaluations.iter().find(|e| e.is_current)?;
        let (width, n) = (self.config.width, slot.samples.len());
        if self.layers.len() < 2 || n < 4 {
            return None;
        }
        let mut values = std::mem::take(&mut self.skip_values);
        values.clear();
        values.resize(n * width, 0.0);
        let in_time = {
            let continuation = self.continuation();
            let mut scratch = Vec::new();
            slot.samples
                .iter()
                .zip(&slot.streams)
                .enumerate()
                .all(|(j, (state, &seed))| {
                    if j % 4 == 3 && Instant::now() >= deadline {
                        return false;
                    }
                    for q in 0..width {
                        let mut state = state.clone();
                        let mut crn = SimRng::seed_from_u64(seed ^ SKIP_STREAM);
                        values[j * width + q] = continuation.value_from(
                            1,
                            q as u32,
                            &mut state,
                            &mut scratch,
                            &mut crn,
                        );
                    }
                    true
                })
        };
        let verdict = in_time.then(|| {
            let chosen: Vec<f64> = (0..width)
                .map(|q| (0..n).step_by(2).map(|j| values[j * width + q]).sum())
                .collect();
            let q = argmax(&chosen).0;
            let new: Vec<f64> = (1..n).step_by(2).map(|j| values[j * width + q]).collect();
            let old: Vec<f64> = (1..n)
                .step_by(2)
                .map(|j| current.current_per_sample[j])
                .collect();
            self.is_gain(&new, &old, self.config.acceptance_z)
                .then_some(q as u32)
        });
        self.skip_values = values;
        verdict.flatten()
    }

    /// Whether `action` with `chosen`'s edges, the best configuration on node (`layer`,
    /// `node`)'s own sample, also beats the node's current configuration on a fresh sample by
    /// `acceptance_z` standard errors of the paired difference (the two compared on common
    /// random numbers); `None` if the deadline passed.
    fn holds_out(
        &mut self,
        layer: usize,
        node: usize,
        action: M::Action,
        chosen: &Evaluation<M::Action, M::Observation>,
        deadline: Instant,
    ) -> Option<bool> {
        let mut h = std::mem::take(&mut self.holdout);
        let states = &self.particles[layer][node];
        h.samples.clear();
        h.streams.clear();
        for _ in 0..self.sample_size(layer) {
            let rng = &mut self.holdout_rng;
            h.samples
                .push(states[rng.random_range(0..states.len())].clone());
            h.streams.push(rng.random::<u64>());
        }
        let verdict = {
            let context = NodeContext::new(
                &self.config,
                self.model.discount(),
                (layer, self.layers.len()),
                &self.layers[layer][node],
                (&h.samples, &h.streams),
                deadline,
            );
            let continuation = self.continuation();
            let [new, old] = &mut h.evaluations;
            let (new_values, old_values) = (&mut h.new_values, &mut h.old_values);
            let mut judge = || {
                continuation
                    .step_samples(&context, action, new)
                    .then_some(())?;
                let follow =
                    |j| context.next_by(&chosen.edges, chosen.default_next, new.observations[j]);
                new.sample_values(&context, follow, new_values);
                let old_stepped = if action == context.current_action {
                    &*new
                } else {
                    continuation
                        .step_samples(&context, context.current_action, old)
                        .then_some(())?;
                    &*old
                };
                let follow = |j| context.current_next(old_stepped.observations[j]);
                old_stepped.sample_values(&context, follow, old_values);
                Some(self.is_gain(new_values, old_values, self.config.acceptance_z))
            };
            judge()
        };
        self.holdout = h;
        verdict
    }

    /// The evaluation sample's size at `layer`: the root, which decides the executed action,
    /// gets the larger one.
    fn sample_size(&self, layer: usize) -> usize {
        if layer == 0 {
            self.config.root_samples.max(self.config.samples_per_node)
        } else {
            self.config.samples_per_node
        }
    }

    /// Running the graph (and the leaf rollout beyond it) from a state.
    fn continuation(&self) -> Continuation<'_, M> {
        Continuation {
            model: self.model,
            layers: &self.layers,
            leaf_steps: self.config.leaf_rollout_steps,
            rollout: self.config.rollout,
        }
    }

    /// Gets (`layer`, `node`) ready to be improved in `slot`: its evaluation sample (all its
    /// particles if there are few enough), one random stream seed per sample, and its
    /// candidate actions (the legal ones and its current one).
    fn prepare(
        &mut self,
        layer: usize,
        node: usize,
        slot: &mut NodeWork<M::State, M::Action, M::Observation>,
    ) {
        slot.node = node;
        slot.samples.clear();
        let wanted = self.sample_size(layer);
        let states = &self.particles[layer][node];
        if states.len() <= wanted {
            slot.samples.extend(states.iter().cloned());
        } else {
            for _ in 0..wanted {
                slot.samples
                    .push(states[self.rng.random_range(0..states.len())].clone());
            }
        }
        slot.streams.clear();
        for _ in 0..slot.samples.len() {
            slot.streams.push(self.rng.random::<u64>());
        }
        self.model
            .legal_actions(&slot.samples[0], &mut slot.actions);
        let current_action = self.layers[layer][node].action;
        if !slot.actions.contains(&current_action) {
            slot.actions.push(current_action);
        }
        if slot.evaluations.len() < slot.actions.len() {
            slot.evaluations
                .resize_with(slot.actions.len(), Evaluation::default);
        }
    }

    /// Replace only on an in-sample improvement of `chosen`, the best of `candidates`, over the
    /// node's current configuration (valued in `current`) that is also significant on their
    /// paired per-sample differences: never worse on the node's own samples.
    fn is_significant_gain(
        &self,
        chosen: &Evaluation<M::Action, M::Observation>,
        current: &Evaluation<M::Action, M::Observation>,
        candidates: usize,
    ) -> bool {
        let z = self
            .config
            .acceptance_correction
            .threshold(self.config.acceptance_z, candidates);
        self.is_gain(&chosen.per_sample, &current.current_per_sample, z)
    }

    /// Whether the per-sample values `new` beat `old` (paired: the same samples, common random
    /// numbers) in the mean, and by more than `z` standard errors of the paired difference.
    fn is_gain(&self, new: &[f64], old: &[f64], z: f64) -> bool {
        let count = new.len();
        let gain = mean(new) - mean(old);
        let tolerance = 1e-9 * (1.0 + mean(old).abs());
        let mut accept = gain > tolerance;
        if accept && count > 1 && z > 0.0 {
            let mut sum_sq = 0.0;
            for (b, c) in new.iter().zip(old) {
                sum_sq += (b - c - gain).powi(2);
            }
            let standard_error = (sum_sq / (count - 1) as f64 / count as f64).sqrt();
            accept = gain > z * standard_error;
        }
        accept
    }
}

/// The best-valued of the evaluated `actions` other than `kept` (the first of equal values).
fn runner_up<A: Copy + Eq, O>(
    actions: &[A],
    evaluations: &[Evaluation<A, O>],
    kept: A,
) -> Option<A> {
    let mut best: Option<(A, f64)> = None;
    for (&action, evaluation) in actions.iter().zip(evaluations) {
        if action != kept && best.is_none_or(|(_, value)| evaluation.value > value) {
            best = Some((action, evaluation.value));
        }
    }
    best.map(|(action, _)| action)
}

fn mean(values: &[f64]) -> f64 {
    if values.is_empty() {
        0.0
    } else {
        values.iter().sum::<f64>() / values.len() as f64
    }
}

fn argmax(values: &[f64]) -> (usize, f64) {
    let mut best = (0, f64::NEG_INFINITY);
    for (i, &v) in values.iter().enumerate() {
        if v > best.1 {
            best = (i, v);
        }
    }
    best
}

/// One candidate action evaluated on a node's sample: per sample `j` its reward, observation
/// and end, and in `values[j * width + q]` the value of continuing from next-layer node `q`;
/// then the observation groups, the best next node for each, and what the action followed by
/// them is worth.
struct Evaluation<A, O> {
    rewards: Vec<f64>,
    observations: Vec<O>,
    terminal: Vec<bool>,
    values: Vec<f64>,
    /// The rollout policy's buffer (one per evaluation, so parallel ones share none).
    scratch: Vec<A>,
    /// (observation, non-terminal samples) per group; the kept ones first when there are more
    /// than `max_observation_edges`.
    groups: Vec<(O, usize)>,
    /// Each sample's group (at most `kept`: the overflow group).
    group_of: Vec<usize>,
    group_sums: Vec<f64>,
    overall_sums: Vec<f64>,
    /// The chosen edges of the kept groups, and the default edge.
    edges: Vec<(O, u32)>,
    default_next: u32,
    /// The action followed by the chosen edges: mean value.
    value: f64,
    /// ... and per sample.
    per_sample: Vec<f64>,
    /// Whether this is the node's current action; then its current configuration (the same
    /// action, the node's edges) valued on the same samples: mean ...
    is_current: bool,
    current_value: f64,
    /// ... and per sample.
    current_per_sample: Vec<f64>,
    /// The thread time the evaluation took.
    cost: Duration,
}

impl<A, O> Default for Evaluation<A, O> {
    fn default() -> Self {
        Self {
            rewards: Vec::new(),
            observations: Vec::new(),
            terminal: Vec::new(),
            values: Vec::new(),
            scratch: Vec::new(),
            groups: Vec::new(),
            group_of: Vec::new(),
            group_sums: Vec::new(),
            overall_sums: Vec::new(),
            edges: Vec::new(),
            default_next: 0,
            value: f64::NEG_INFINITY,
            per_sample: Vec::new(),
            is_current: false,
            current_value: f64::NEG_INFINITY,
            current_per_sample: Vec::new(),
            cost: Duration::ZERO,
        }
    }
}

/// A node being improved: its evaluation sample, one random stream seed per sample, its
/// candidate actions and one evaluation buffer per action.
struct NodeWork<S, A, O> {
    node: usize,
    samples: Vec<S>,
    streams: Vec<u64>,
    actions: Vec<A>,
    evaluations: Vec<Evaluation<A, O>>,
}

impl<S, A, O> Default for NodeWork<S, A, O> {
    fn default() -> Self {
        Self {
            node: 0,
            samples: Vec::new(),
            streams: Vec::new(),
            actions: Vec::new(),
            evaluations: Vec::new(),
        }
    }
}

/// The fresh sample a change is judged on ([`AcceptanceCorrection::Holdout`]): states, one
/// random stream each, the chosen and the current action stepped on them, and the two
/// configurations' values per sample.
struct Holdout<S, A, O> {
    samples: Vec<S>,
    streams: Vec<u64>,
    evaluations: [Evaluation<A, O>; 2],
    new_values: Vec<f64>,
    old_values: Vec<f64>,
}

impl<S, A, O> Default for Holdout<S, A, O> {
    fn default() -> Self {
        Self {
            samples: Vec::new(),
            streams: Vec::new(),
            evaluations: [Evaluation::default(), Evaluation::default()],
            new_values: Vec::new(),
            old_values: Vec::new(),
        }
    }
}

/// What a node's candidate actions are evaluated against: its sample (state `j` stepped on its
/// own stream `streams[j]`), the `width` nodes of `next_layer` (or the leaf rollout when there
/// is none), and its current configuration; all read-only, so actions can be evaluated on any
/// thread.
struct NodeContext<'a, S, A, O> {
    states: &'a [S],
    streams: &'a [u64],
    next_layer: Option<usize>,
    width: usize,
    gamma: f64,
    max_observation_edges: usize,
    action_value: ActionValue,
    current_action: A,
    current_edges: &'a [(O, u32)],
    current_default: u32,
    deadline: Instant,
}

impl<'a, S, A: Copy, O> NodeContext<'a, S, A, O> {
    /// The context of node `current` at `layer` of a graph of `depth` layers and `config`'s
    /// width (`gamma` the model's discount), evaluated on `sample`'s states, each stepped on
    /// its stream.
    fn new(
        config: &PpgiConfig,
        gamma: f64,
        (layer, depth): (usize, usize),
        current: &'a GraphNode<A, O>,
        (states, streams): (&'a [S], &'a [u64]),
        deadline: Instant,
    ) -> Self {
        let has_next = layer + 1 < depth;
        NodeContext {
            states,
            streams,
            next_layer: has_next.then_some(layer + 1),
            width: if has_next { config.width } else { 1 },
            gamma,
            max_observation_edges: config.max_observation_edges,
            action_value: config.action_value,
            current_action: current.action,
            current_edges: &current.edges,
            current_default: current.default_next,
            deadline,
        }
    }
}

impl<S, A, O: Copy + Eq> NodeContext<'_, S, A, O> {
    /// The next-layer node the current configuration follows after observation `o`.
    fn current_next(&self, o: O) -> usize {
        self.next_by(self.current_edges, self.current_default, o)
    }

    /// The next-layer node a configuration with `edges` and `default` follows after `o`.
    fn next_by(&self, edges: &[(O, u32)], default: u32, o: O) -> usize {
        let q = if self.next_layer.is_some() {
            edges
                .iter()
                .find(|&&(eo, _)| eo == o)
                .map_or(default, |&(_, q)| q) as usize
        } else {
            0
        };
        q.min(self.width - 1)
    }
}

impl<A: Copy + Eq, O: Copy + Eq> Evaluation<A, O> {
    /// After stepping `action`: the current configuration's value if `action` is the node's,
    /// the observation groups, the best next node per group, and the value of `action`
    /// followed by them.
    fn choose<S>(&mut self, context: &NodeContext<'_, S, A, O>, action: A) {
        let width = context.width;
        self.is_current = action == context.current_action;
        if self.is_current {
            let mut per_sample = std::mem::take(&mut self.current_per_sample);
            self.current_value = self.sample_values(
                context,
                |j| context.current_next(self.observations[j]),
                &mut per_sample,
            );
            self.current_per_sample = per_sample;
        }
        let kept = self.group_observations(context.max_observation_edges);
        let chosen = self.best_next_nodes(kept, width);
        // Before cross-fitting reuses the sums: the default edge reads them.
        self.record_edges(context.next_layer.is_some(), &chosen, kept);
        let mut per_sample = std::mem::take(&mut self.per_sample);
        self.value = match context.action_value {
            ActionValue::InSample => self.sample_values(
                context,
                |j| chosen[self.group_of[j].min(kept)] as usize,
                &mut per_sample,
            ),
            ActionValue::CrossFit => {
                let folds = [0, 1].map(|fold| self.best_next_nodes_without(fold, kept, width));
                self.sample_values(
                    context,
                    |j| folds[j % 2][self.group_of[j].min(kept)] as usize,
                    &mut per_sample,
                )
            }
        };
        self.per_sample = per_sample;
    }

    /// Groups the stepped samples by observation into `groups` and `group_of`; when there are
    /// more than `limit` groups, the most frequent keep their own edge and the rest share one
    /// overflow group served by the default edge. Returns the number of groups kept.
    fn group_observations(&mut self, limit: usize) -> usize {
        self.groups.clear();
        self.group_of.clear();
        for (j, &o) in self.observations.iter().enumerate() {
            let g = match self.groups.iter().position(|&(go, _)| go == o) {
                Some(g) => g,
                None => {
                    self.groups.push((o, 0));
                    self.groups.len() - 1
                }
            };
            if !self.terminal[j] {
                self.groups[g].1 += 1;
            }
            self.group_of.push(g);
        }
        let kept = self.groups.len().min(limit);
        if self.groups.len() > limit {
            // Rank groups by frequency; rank[g] < kept means g keeps its own edge.
            let mut order: Vec<usize> = (0..self.groups.len()).collect();
            order.sort_by(|&a, &b| self.groups[b].1.cmp(&self.groups[a].1));
            let mut rank = vec![0usize; self.groups.len()];
            for (r, &g) in order.iter().enumerate() {
                rank[g] = r;
            }
            for g in self.group_of.iter_mut() {
                *g = rank[*g].min(kept);
            }
            let reordered: Vec<_> = order.iter().map(|&g| self.groups[g]).collect();
            self.groups.clear();
            self.groups.extend(reordered);
        }
        kept
    }

    /// For each of the `kept` groups and the overflow group, the next-layer node with the
    /// highest summed value over the group's samples (sums in `group_sums`, and over all
    /// samples in `overall_sums`).
    fn best_next_nodes(&mut self, kept: usize, width: usize) -> [u32; 64] {
        self.sum_next_values(kept, width, |_| true);
        let mut chosen = [0u32; 64];
        for (g, slot) in chosen.iter_mut().enumerate().take(kept + 1) {
            *slot = argmax(&self.group_sums[g * width..(g + 1) * width]).0 as u32;
        }
        chosen
    }

    /// Like [`Evaluation::best_next_nodes`], on the samples whose index has the other parity
    /// than `fold` (the half that does not value the choice); a group with none of them follows
    /// the node best over all of them. Uses `group_sums` and `overall_sums` as scratch.
    fn best_next_nodes_without(&mut self, fold: usize, kept: usize, width: usize) -> [u32; 64] {
        let counts = self.sum_next_values(kept, width, |j| j % 2 != fold);
        let overall = argmax(&self.overall_sums).0 as u32;
        let mut chosen = [overall; 64];
        for (g, slot) in chosen.iter_mut().enumerate().take(kept + 1) {
            if counts[g] > 0 {
                *slot = argmax(&self.group_sums[g * width..(g + 1) * width]).0 as u32;
            }
        }
        chosen
    }

    /// Sums each next node's value over the non-terminal samples `j` with `include(j)`, per
    /// group into `group_sums` (the `kept` groups, then the overflow group) and over all of
    /// them into `overall_sums`; how many samples each group got.
    fn sum_next_values(
        &mut self,
        kept: usize,
        width: usize,
        include: impl Fn(usize) -> bool,
    ) -> [u32; 64] {
        self.group_sums.clear();
        self.group_sums.resize((kept + 1) * width, 0.0);
        self.overall_sums.clear();
        self.overall_sums.resize(width, 0.0);
        let mut counts = [0u32; 64];
        for j in (0..self.observations.len()).filter(|&j| include(j)) {
            if self.terminal[j] {
                continue;
            }
            let g = self.group_of[j].min(kept);
            counts[g] += 1;
            for q in 0..width {
                let value = self.values[j * width + q];
                self.group_sums[g * width + q] += value;
                self.overall_sums[q] += value;
            }
        }
        counts
    }

    /// Per stepped sample (into `out`) the value of its step followed by next-layer node
    /// `next(j)`; returns their mean.
    fn sample_values<S>(
        &self,
        context: &NodeContext<'_, S, A, O>,
        next: impl Fn(usize) -> usize,
        out: &mut Vec<f64>,
    ) -> f64 {
        out.clear();
        for j in 0..self.rewards.len() {
            let mut v = self.rewards[j];
            if !self.terminal[j] {
                v += context.gamma * self.values[j * context.width + next(j)];
            }
            out.push(v);
        }
        mean(out)
    }

    /// Keeps the `chosen` edges of the kept groups in `edges` and sets the default edge: the
    /// overflow group's choice if some sample fell into it, else the node best over all
    /// samples.
    fn record_edges(&mut self, has_next: bool, chosen: &[u32; 64], kept: usize) {
        self.edges.clear();
        if !has_next {
            self.default_next = 0;
            return;
        }
        for (group, &next) in self.groups.iter().zip(chosen.iter()).take(kept) {
            self.edges.push((group.0, next));
        }
        let overflow_used = self.group_of.iter().any(|&g| g >= kept);
        self.default_next = if overflow_used {
            chosen[kept]
        } else {
            argmax(&self.overall_sums).0 as u32
        };
    }
}

/// What running the policy from a state needs: the graph below a node, then `leaf_steps` steps
/// of the model's rollout policy beyond the last layer.
struct Continuation<'g, M: PomdpModel> {
    model: &'g M,
    layers: &'g [Vec<GraphNode<M::Action, M::Observation>>],
    leaf_steps: usize,
    rollout: Rollout,
}

impl<M: PomdpModel> Continuation<'_, M> {
    /// Evaluates `action` at the node of `context` into `out` ([`Evaluation`]). A function of
    /// its inputs alone. False if the deadline passed.
    fn evaluate(
        &self,
        context: &NodeContext<'_, M::State, M::Action, M::Observation>,
        action: M::Action,
        out: &mut Evaluation<M::Action, M::Observation>,
    ) -> bool {
        let started = Instant::now();
        if !self.step_samples(context, action, out) {
            return false;
        }
        out.choose(context, action);
        out.cost = started.elapsed();
        true
    }

    /// Steps every state of the node's sample once with `action` and values continuing from
    /// each next node into `out`. False if the deadline passed.
    fn step_samples(
        &self,
        context: &NodeContext<'_, M::State, M::Action, M::Observation>,
        action: M::Action,
        out: &mut Evaluation<M::Action, M::Observation>,
    ) -> bool {
        let (width, deadline) = (context.width, context.deadline);
        if Instant::now() >= deadline {
            return false;
        }
        out.rewards.clear();
        out.observations.clear();
        out.terminal.clear();
        out.values.clear();
        out.values.resize(context.states.len() * width, 0.0);
        for (j, (state, &seed)) in context.states.iter().zip(context.streams).enumerate() {
            // One sample costs `width` graph simulations: reading the clock here bounds the
            // overrun to that, even at the root where every forward particle is a sample.
            if j % 4 == 3 && Instant::now() >= deadline {
                return false;
            }
            let mut next = state.clone();
            let mut stream = SimRng::seed_from_u64(seed);
            let t = self.model.step(&mut next, action, &mut stream);
            out.rewards.push(t.reward);
            out.observations.push(t.observation);
            out.terminal.push(t.terminal);
            if t.terminal {
                continue;
            }
            let continuation_seed = stream.random::<u64>();
            for q in 0..width {
                let mut state = next.clone();
                let mut crn = SimRng::seed_from_u64(continuation_seed);
                out.values[j * width + q] = match context.next_layer {
                    Some(layer) => {
                        self.value_from(layer, q as u32, &mut state, &mut out.scratch, &mut crn)
                    }
                    None => self.beyond_graph(&mut state, &mut out.scratch, &mut crn),
                };
            }
        }
        true
    }

    /// Discounted return of following the graph from (`layer`, `node`) in `state`, plus the
    /// leaf rollout beyond the last layer.
    fn value_from(
        &self,
        layer: usize,
        node: u32,
        state: &mut M::State,
        scratch: &mut Vec<M::Action>,
        rng: &mut SimRng,
    ) -> f64 {
        let mut ret = DiscountedReturn::new(self.model.discount());
        let mut node = node as usize;
        for graph_layer in &self.layers[layer..] {
            let graph_node = &graph_layer[node];
            let t = self.model.step(state, graph_node.action, rng);
            if !ret.add(t.reward, t.terminal) {
                return ret.total;
            }
            node = graph_node.next(t.observation) as usize;
        }
        ret.total + ret.discount * self.beyond_graph(state, scratch, rng)
    }

    /// Discounted return of the leaf rollout from `state`.
    fn beyond_graph(
        &self,
        state: &mut M::State,
        scratch: &mut Vec<M::Action>,
        rng: &mut SimRng,
    ) -> f64 {
        rollout_return(
            self.model,
            self.rollout,
            state,
            self.leaf_steps,
            scratch,
            rng,
        )
    }
}

impl<M: SharedModel> OnlineSolver<M> for Ppgi<'_, M> {
    fn reset(&mut self) {
        self.layers.clear();
        self.particles.clear();
        self.evaluation_cost.clear();
        self.layer_cost.clear();
        self.step_budget = None;
        self.root = 0;
    }

    fn plan(&mut self, belief: &ParticleBelief<M::State>, deadline: Instant) -> Planned<M::Action> {
        match self.pool.clone() {
            // The whole search runs on the pool (the caller waits), so a node's actions are
            // shared out to threads that are already awake; handing the answer back to the
            // caller costs a wake-up, which the reserve covers.
            Some(pool) => {
                let deadline = deadline.checked_sub(MERGE_RESERVE).unwrap_or(deadline);
                pool.install(|| self.plan_here(belief, deadline))
            }
            None => self.plan_here(belief, deadline),
        }
    }

    fn advance(&mut self, action: M::Action, observation: M::Observation) {
        if self.layers.is_empty() {
            return;
        }
        let root = &self.layers[0][self.root as usize];
        let next = if root.action == action {
            root.next(observation)
        } else {
            0
        };
        self.shift(next);
        self.grow_if_room();
    }
}

impl<M: PomdpModel> Ppgi<'_, M> {
    /// Moves the graph up one layer with node `next` of the second layer as the new root (the
    /// old first layer becomes the last: the actions of the layer above it, no edges).
    fn shift(&mut self, next: u32) {
        let depth = self.layers.len();
        if depth == 1 {
            // A one-layer graph has nothing to shift into; keep it as is.
            self.root = 0;
            return;
        }
        self.layers.rotate_left(1);
        self.particles.rotate_left(1);
        self.evaluation_cost.rotate_left(1);
        self.evaluation_cost[depth - 1] = None;
        self.layer_cost.rotate_left(1);
        self.layer_cost[depth - 1] = None;
        // The old first layer is now last: give it the actions of the layer above (a reasonable
        // start) and no edges (there is no layer after it).
        let (upper, last) = self.layers.split_at_mut(depth - 1);
        restart_below(&mut last[0], &upper[depth - 2]);
        // The previous last layer had no successors; its default edges point at node 0.
        self.root = next;
    }

    /// What a pass through the first `layers` layers costs, from the last forward pass and each
    /// layer's last improvement; a layer not measured yet is priced at the mean of the layers
    /// below the root that were (of the root, if none was: after a shift of a two-layer
    /// graph). `None` while nothing has been measured.
    fn pass_price(&self, layers: usize) -> Option<Duration> {
        let mean = |costs: &[Option<Duration>]| {
            let (sum, count) = costs
                .iter()
                .flatten()
                .fold((Duration::ZERO, 0u32), |(sum, count), &cost| {
                    (sum + cost, count + 1)
                });
            (count > 0).then(|| sum / count)
        };
        let below_root = self.layer_cost.get(1..).unwrap_or_default();
        let typical = mean(below_root).or_else(|| mean(&self.layer_cost))?;
        let layer = |l: usize| self.layer_cost.get(l).copied().flatten().unwrap_or(typical);
        Some(self.forward_cost + (0..layers).map(layer).sum::<Duration>())
    }

    /// Whether a pass through `layers` layers fits `passes` times in `budget`; `None` if a pass
    /// cannot be priced yet.
    fn fits(&self, layers: usize, passes: u32, budget: Duration) -> Option<bool> {
        let price = self.pass_price(layers)?;
        Some(price.checked_mul(passes).is_some_and(|time| time <= budget))
    }

    /// Cuts the graph to the deepest one ([`MIN_FITTED_DEPTH`] layers at least) whose pass
    /// fits [`PpgiConfig::fitted_passes`] times in the step's budget; whether it cut.
    fn fit_depth(&mut self) -> bool {
        let (Some(passes), Some(budget)) = (self.config.fitted_passes, self.step_budget) else {
            return false;
        };
        let depth = self.layers.len();
        let mut keep = depth;
        while keep > MIN_FITTED_DEPTH && self.fits(keep, passes, budget) == Some(false) {
            keep -= 1;
        }
        if keep == depth {
            return false;
        }
        self.layers.truncate(keep);
        self.particles.truncate(keep);
        self.evaluation_cost.truncate(keep);
        self.layer_cost.truncate(keep);
        // The new last layer's edges point into the layers dropped; nothing follows them now.
        true
    }

    /// Adds a layer below the last (up to [`PpgiConfig::depth`]) when the last step's budget
    /// had room for twice [`PpgiConfig::fitted_passes`] passes of the deeper graph (twice, so
    /// that a depth just cut to fit is not grown back at once).
    fn grow_if_room(&mut self) {
        let (Some(passes), Some(budget)) = (self.config.fitted_passes, self.step_budget) else {
            return;
        };
        let depth = self.layers.len();
        if depth == 0
            || depth >= self.config.depth
            || self.fits(depth + 1, passes.saturating_mul(2), budget) != Some(true)
        {
            return;
        }
        let mut layer = self.layers[depth - 1].clone();
        restart_below(&mut layer, &self.layers[depth - 1]);
        self.layers.push(layer);
        self.particles
            .push((0..self.config.width).map(|_| Vec::new()).collect());
        self.evaluation_cost.push(None);
        self.layer_cost.push(None);
    }
}

/// Makes `layer` a fresh last layer below `above`: each node takes the action of the node
/// above it (a reasonable start) and has no edges (there is no layer after it).
fn restart_below<A: Copy, O>(layer: &mut [GraphNode<A, O>], above: &[GraphNode<A, O>]) {
    for (node, template) in layer.iter_mut().zip(above) {
        node.action = template.action;
        node.fresh = true;
        node.edges.clear();
        node.default_next = 0;
        node.runner_up = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::models::bandit::{Bandit, best_arm};
    use crate::models::rocksample::RockSample;
    use crate::models::tiger::{Tiger, TigerAction, TigerObservation, TigerSide};
    use crate::test_support::plan_within;

    fn tiger_config(seed: u64) -> PpgiConfig {
        PpgiConfig {
            width: 3,
            depth: 4,
            particles: 400,
            samples_per_node: 256,
            root_samples: 400,
            seed,
            ..Default::default()
        }
    }

    fn far() -> Instant {
        Instant::now() + Duration::from_secs(30)
    }

    #[test]
    fn picks_the_best_bandit_arm() {
        let model = Bandit::three_arms();
        let mut ppgi = Ppgi::new(
            &model,
            PpgiConfig {
                seed: 1,
                ..Default::default()
            },
        );
        let (action, _) = best_arm(&mut ppgi);
        assert_eq!(action, 1);
    }

    #[test]
    fn tiger_opens_right_after_two_left_listens() {
        let model = Tiger::default();
        let mut rng = SimRng::seed_from_u64(5);
        let mut belief = ParticleBelief::from_initial(&model, 2000, &mut rng);
        let mut ppgi = Ppgi::new(&model, tiger_config(5));
        for _ in 0..5 {
            ppgi.improve(&belief, far()).expect("improves");
        }
        assert_eq!(ppgi.root_action(), Some(TigerAction::Listen));
        for _ in 0..2 {
            belief.update(
                &model,
                TigerAction::Listen,
                TigerObservation::HearLeft,
                &mut rng,
                far(),
            );
        }
        assert!(
            belief
                .particles()
                .iter()
                .filter(|s| s.side == TigerSide::Left)
                .count()
                > 1800
        );
        let mut ppgi = Ppgi::new(
            &model,
            PpgiConfig {
                particles: 2000,
                root_samples: 2000,
                ..tiger_config(6)
            },
        );
        for _ in 0..5 {
            ppgi.improve(&belief, far()).expect("improves");
        }
        assert_eq!(ppgi.root_action(), Some(TigerAction::OpenRight));
    }

    #[test]
    fn passes_improve_the_policy_monotonically() {
        let model = Tiger::default();
        let mut rng = SimRng::seed_from_u64(7);
        let belief = ParticleBelief::from_initial(&model, 2000, &mut rng);
        let mut ppgi = Ppgi::new(&model, tiger_config(7));
        ppgi.improve(&belief, Instant::now())
            .expect("builds the graph");
        let evaluations = 20_000;
        let initial = ppgi.policy_value(&belief, evaluations, 99);
        let mut previous = initial;
        for pass in 0..12 {
            let outcome = ppgi.improve(&belief, far()).expect("improves");
            assert!(outcome.complete);
            let value = ppgi.policy_value(&belief, evaluations, 99);
            // A pass never gets worse on its own samples; measured out of sample (20k runs on
            // common random numbers) the value may only wobble by Monte-Carlo noise.
            assert!(
                value >= previous - 0.25,
                "pass {pass}: {value} < {previous}"
            );
            previous = value;
        }
        // Exact 4-step optimum from the uniform belief (finite-horizon DP over listen counts).
        let optimum = 1.796;
        assert!(
            previous > initial + 3.0,
            "no real improvement: {initial} -> {previous}"
        );
        assert!(
            previous > optimum - 0.6,
            "stuck far from the optimum: {previous} vs {optimum}"
        );
    }

    #[test]
    fn the_sidak_threshold_grows_with_the_candidates_compared() {
        let sidak = AcceptanceCorrection::Sidak;
        assert_eq!(AcceptanceCorrection::None.threshold(1.0, 13), 1.0);
        assert_eq!(sidak.threshold(1.0, 1), 1.0);
        assert_eq!(sidak.threshold(0.0, 13), 0.0);
        assert!((sidak.threshold(1.0, 3) - 1.59).abs() < 0.01);
        assert!((sidak.threshold(1.0, 13) - 2.22).abs() < 0.01);
        // Φ(z_k)^k = Φ(z): the best of k independent null gains passes as often as one.
        let normal = Normal::standard();
        for k in [2, 5, 13, 40] {
            let z_k = sidak.threshold(1.0, k);
            assert!((normal.cdf(z_k).powi(k as i32) - normal.cdf(1.0)).abs() < 1e-9);
            assert!(z_k > sidak.threshold(1.0, k - 1));
        }
    }

    /// PPGI with the suite's RockSample(7,8) settings and seed 5, changed by `change`.
    fn suite_rocksample_ppgi(
        model: &RockSample,
        change: impl FnOnce(&mut PpgiConfig),
    ) -> Ppgi<'_, RockSample> {
        let mut config = PpgiConfig {
            seed: 5,
            ..crate::suite::ppgi_config(crate::suite::Problem::RockSample { size: 7, rocks: 8 })
        };
        change(&mut config);
        Ppgi::new(model, config)
    }

    /// On RockSample the rover's position is known, so where a second-layer particle stands
    /// tells which root action made it. With runner-up histories every one stands where the
    /// root's action or its runner-up (both as they were when the pass began) leaves the rover;
    /// with random ones other places turn up.
    #[test]
    fn runner_up_histories_give_spare_nodes_the_best_alternative_of_their_parent() {
        let model = RockSample::new(7, 8, 0).expect("valid");
        let mut rng = SimRng::seed_from_u64(9);
        let belief = ParticleBelief::from_initial(&model, 500, &mut rng);
        let run = |spare_history| {
            let mut ppgi = suite_rocksample_ppgi(&model, |c| c.spare_history = spare_history);
            let (mut elsewhere, mut at_runner_up) = (0, 0);
            for _ in 0..20 {
                ppgi.improve(&belief, far()).expect("a pass");
                let root = &ppgi.layers[0][ppgi.root as usize];
                let Some(runner_up) = root.runner_up else {
                    continue;
                };
                assert_ne!(runner_up, root.action, "the runner-up is another action");
                let place = |action| {
                    let mut state = belief.particles()[0];
                    model.step(&mut state, action, &mut SimRng::seed_from_u64(1));
                    (state.x, state.y)
                };
                let (taken, alternative) = (place(root.action), place(runner_up));
                ppgi.improve(&belief, far()).expect("a pass");
                for state in ppgi.particles[1].iter().flatten() {
                    let here = (state.x, state.y);
                    elsewhere += usize::from(here != taken && here != alternative);
                    at_runner_up += usize::from(alternative != taken && here == alternative);
                }
            }
            (elsewhere, at_runner_up)
        };
        let (elsewhere, at_runner_up) = run(SpareHistory::RunnerUp);
        assert_eq!(elsewhere, 0, "a spare node followed neither action");
        assert!(
            at_runner_up > 0,
            "no spare node followed a runner-up that moves elsewhere"
        );
        let (elsewhere, _) = run(SpareHistory::Random);
        assert!(elsewhere > 0, "random histories never went elsewhere");
    }

    #[test]
    fn the_corrected_threshold_changes_fewer_nodes() {
        let model = RockSample::new(7, 8, 0).expect("valid");
        let mut rng = SimRng::seed_from_u64(9);
        let belief = ParticleBelief::from_initial(&model, 500, &mut rng);
        let changes = |correction| {
            let mut ppgi = suite_rocksample_ppgi(&model, |c| c.acceptance_correction = correction);
            (0..20)
                .map(|_| ppgi.improve(&belief, far()).expect("a pass").nodes_changed)
                .sum::<usize>()
        };
        let (plain, corrected) = (
            changes(AcceptanceCorrection::None),
            changes(AcceptanceCorrection::Sidak),
        );
        assert!(corrected > 0, "the corrected graph never changed");
        assert!(
            corrected < plain,
            "Šidák changed {corrected} nodes, the plain threshold {plain}"
        );
    }

    #[test]
    fn the_holdout_changes_fewer_nodes_and_still_finds_what_is_better() {
        let holdout = AcceptanceCorrection::Holdout;
        assert_eq!(holdout.threshold(1.0, 13), 0.0, "in-sample: any gain");
        let model = Bandit::three_arms();
        let mut ppgi = Ppgi::new(
            &model,
            PpgiConfig {
                seed: 1,
                acceptance_correction: holdout,
                ..Default::default()
            },
        );
        assert_eq!(best_arm(&mut ppgi).0, 1);

        let model = RockSample::new(7, 8, 0).expect("valid");
        let mut rng = SimRng::seed_from_u64(9);
        let belief = ParticleBelief::from_initial(&model, 500, &mut rng);
        let run = |correction| {
            let mut ppgi = suite_rocksample_ppgi(&model, |c| c.acceptance_correction = correction);
            let initial = {
                ppgi.improve(&belief, Instant::now()).expect("builds");
                ppgi.policy_value(&belief, 4000, 99)
            };
            let changed: usize = (0..20)
                .map(|_| ppgi.improve(&belief, far()).expect("a pass").nodes_changed)
                .sum();
            (changed, initial, ppgi.policy_value(&belief, 4000, 99))
        };
        let (plain, _, _) = run(AcceptanceCorrection::None);
        let (held_out, initial, value) = run(holdout);
        assert!(held_out > 0, "the held-out graph never changed");
        assert!(
            held_out < plain,
            "the holdout changed {held_out} nodes, the plain threshold {plain}"
        );
        // 4,000 common simulations: a standard error of about 0.1 on RockSample's returns.
        assert!(
            value > initial + 0.5,
            "20 passes gained nothing: {initial} -> {value}"
        );
    }

    /// In-sample edges are the best of `width` noisy sums per observation group, so the more
    /// groups, the more optimistic; cross-fitted edges never value their own choice.
    #[test]
    fn cross_fitted_edges_carry_no_selection_bias() {
        let (width, samples, groups) = (4usize, 16usize, 8u8);
        let config = PpgiConfig {
            width,
            depth: 3,
            max_observation_edges: groups as usize,
            ..PpgiConfig::default()
        };
        let node = GraphNode {
            action: 0u8,
            fresh: false,
            edges: Vec::new(),
            default_next: 0,
            runner_up: None,
        };
        let states = vec![(); samples];
        let streams = vec![0u64; samples];
        let mut rng = SimRng::seed_from_u64(3);
        let mut estimate = |action_value| {
            let config = PpgiConfig {
                action_value,
                ..config.clone()
            };
            let context = NodeContext::new(
                &config,
                1.0,
                (0, config.depth),
                &node,
                (&states, &streams),
                far(),
            );
            let mut total = 0.0;
            let trials = 2000;
            for _ in 0..trials {
                let mut e = Evaluation::<u8, u8>::default();
                for j in 0..samples {
                    e.rewards.push(0.0);
                    e.observations.push(j as u8 % groups);
                    e.terminal.push(false);
                    // Every next node is worth 0 in truth: all noise.
                    e.values
                        .extend((0..width).map(|_| rng.random::<f64>() * 2.0 - 1.0));
                }
                e.choose(&context, 1);
                total += e.value;
            }
            total / trials as f64
        };
        // Uniform on [-1, 1]: sd 0.58, so the mean of 2,000 values of 16 has an sd of 0.003.
        let in_sample = estimate(ActionValue::InSample);
        let cross_fit = estimate(ActionValue::CrossFit);
        assert!(in_sample > 0.3, "in-sample bias {in_sample}");
        assert!(cross_fit.abs() < 0.02, "cross-fit bias {cross_fit}");
    }

    /// With the model's rollouts the graph's root spends its first passes on checks (the
    /// rollout policy's favourite): any other action, followed by nodes fitted to what follows
    /// the check, is worth less. Skipping the root's action lets the plan start now, and the
    /// graph is worth more for it.
    #[test]
    fn skipping_the_root_starts_the_plan_now_and_the_graph_is_worth_more() {
        let model = RockSample::new(7, 8, 0).expect("valid");
        let mut rng = SimRng::seed_from_u64(9);
        let belief = ParticleBelief::from_initial(&model, 500, &mut rng);
        let run = |skip_root| {
            let mut ppgi = suite_rocksample_ppgi(&model, |c| c.skip_root = skip_root);
            for _ in 0..60 {
                ppgi.improve(&belief, far()).expect("a pass");
            }
            let value = ppgi.policy_value(&belief, 4000, 99);
            (ppgi.skipped_roots(), value)
        };
        let (none, plain) = run(false);
        let (skipped, value) = run(true);
        assert_eq!(none, 0);
        assert!(skipped > 0, "the root was never skipped");
        // 4,000 common simulations: a standard error of about 0.1 (12.3 -> 13.3 when written).
        assert!(
            value > plain + 0.5,
            "skipping gained nothing: {plain} -> {value}"
        );
    }

    #[test]
    fn a_pass_cap_makes_the_answer_a_function_of_the_seed_alone() {
        let model = RockSample::new(7, 8, 0).expect("valid");
        let mut rng = SimRng::seed_from_u64(9);
        let belief = ParticleBelief::from_initial(&model, 500, &mut rng);
        let config = PpgiConfig {
            width: 4,
            depth: 8,
            max_passes: Some(7),
            seed: 3,
            ..Default::default()
        };
        let plan = || {
            Ppgi::new(&model, config.clone())
                .plan(&belief, far())
                .expect("plans")
        };
        let (first, stats) = plan();
        assert_eq!(stats.iterations, 7);
        assert!(stats.elapsed < Duration::from_secs(10), "{stats:?}");
        for _ in 0..3 {
            let (again, again_stats) = plan();
            assert_eq!(again, first);
            assert_eq!(again_stats.iterations, 7);
        }
    }

    #[test]
    fn two_search_threads_build_the_graph_one_thread_builds() {
        let model = RockSample::new(7, 8, 0).expect("valid");
        let mut rng = SimRng::seed_from_u64(9);
        let belief = ParticleBelief::from_initial(&model, 500, &mut rng);
        for correction in [AcceptanceCorrection::None, AcceptanceCorrection::Holdout] {
            let mut rng = SimRng::seed_from_u64(10);
            let config = |search_threads| PpgiConfig {
                width: 4,
                depth: 8,
                max_passes: Some(5),
                leaf_rollout_steps: 10,
                seed: 4,
                search_threads,
                acceptance_correction: correction,
                ..Default::default()
            };
            one_and_two_threads_agree(&model, &belief, config, &mut rng);
        }
    }

    /// Plans two steps with `config(1)` and `config(2)` and checks they choose the same.
    fn one_and_two_threads_agree(
        model: &RockSample,
        belief: &ParticleBelief<<RockSample as PomdpModel>::State>,
        config: impl Fn(usize) -> PpgiConfig,
        rng: &mut SimRng,
    ) {
        let mut one = Ppgi::new(model, config(1));
        let mut two = Ppgi::new(model, config(2));
        assert_eq!((one.search_threads(), two.search_threads()), (1, 2));
        let mut parallel_nodes = 0;
        // Two steps, so the second plans on a shifted graph.
        for _ in 0..2 {
            let (a, a_stats) = one.plan(belief, far()).expect("plans");
            let (b, b_stats) = two.plan(belief, far()).expect("plans");
            assert_eq!(a, b);
            assert_eq!(a_stats.iterations, b_stats.iterations);
            assert_eq!(
                one.policy_value(belief, 300, 5).to_bits(),
                two.policy_value(belief, 300, 5).to_bits(),
                "the same graph, valued on the same random numbers"
            );
            let observation = model.step(&mut belief.particles()[0].clone(), a, rng);
            one.advance(a, observation.observation);
            two.advance(a, observation.observation);
            assert!(
                two.parallel_nodes() > parallel_nodes,
                "the pool stepped nodes"
            );
            parallel_nodes = two.parallel_nodes();
        }
        assert_eq!(one.parallel_nodes(), 0);
    }

    #[test]
    fn two_search_threads_keep_a_tight_deadline() {
        let model = RockSample::new(7, 8, 0).expect("valid");
        let mut rng = SimRng::seed_from_u64(8);
        let belief = ParticleBelief::from_initial(&model, 500, &mut rng);
        let mut ppgi = Ppgi::new(
            &model,
            PpgiConfig {
                search_threads: 2,
                leaf_rollout_steps: 40,
                ..Default::default()
            },
        );
        let (action, _) = plan_within(&mut ppgi, &belief, Duration::from_millis(3));
        assert!(ppgi.root_action().is_some());
        let mut legal = Vec::new();
        model.legal_actions(&belief.particles()[0], &mut legal);
        assert!(legal.contains(&action));
    }

    #[test]
    fn respects_a_tiny_deadline_and_shifts_the_graph() {
        let model = RockSample::new(7, 8, 0).expect("valid");
        let mut rng = SimRng::seed_from_u64(8);
        let belief = ParticleBelief::from_initial(&model, 500, &mut rng);
        let config = PpgiConfig {
            width: 4,
            depth: 12,
            leaf_rollout_steps: 20,
            ..Default::default()
        };
        let mut ppgi = Ppgi::new(&model, config);
        for _ in 0..10 {
            let (action, _) = plan_within(&mut ppgi, &belief, Duration::from_millis(3));
            ppgi.advance(action, crate::models::rocksample::RockObservation::None);
            assert_eq!(ppgi.layers.len(), 12);
        }
    }

    #[test]
    fn a_depth_fitted_to_the_budget_is_cut_to_what_fits_and_grows_back() {
        let model = RockSample::new(7, 8, 0).expect("valid");
        let mut rng = SimRng::seed_from_u64(8);
        let belief = ParticleBelief::from_initial(&model, 500, &mut rng);
        let shape = |ppgi: &Ppgi<'_, RockSample>| {
            let depth = ppgi.layers.len();
            assert_eq!(ppgi.particles.len(), depth);
            assert_eq!(ppgi.evaluation_cost.len(), depth);
            assert_eq!(ppgi.layer_cost.len(), depth);
            depth
        };
        // Far more passes than a step can hold: cut to the fewest layers as soon as a layer
        // below the root has been priced (the last layer, within the first step on any but a
        // very slow machine; two steps leave room for one).
        let mut ppgi = suite_rocksample_ppgi(&model, |c| c.fitted_passes = Some(1_000_000));
        let (action, _) = plan_within(&mut ppgi, &belief, Duration::from_millis(40));
        let (again, stats) = plan_within(&mut ppgi, &belief, Duration::from_millis(40));
        assert_eq!(shape(&ppgi), MIN_FITTED_DEPTH, "never below the fewest");
        assert_eq!(stats.depth, MIN_FITTED_DEPTH);
        let mut legal = Vec::new();
        model.legal_actions(&belief.particles()[0], &mut legal);
        assert!(legal.contains(&action) && legal.contains(&again));
        // With room for many more passes than asked (one pass a step, in a budget of
        // seconds), a layer comes back after each step, up to the configured depth and no
        // further.
        ppgi.config.fitted_passes = Some(1);
        ppgi.config.max_passes = Some(1);
        let none = crate::models::rocksample::RockObservation::None;
        let mut action = again;
        for expected in MIN_FITTED_DEPTH + 1..=13 {
            ppgi.advance(action, none);
            assert_eq!(shape(&ppgi), expected.min(12));
            let (next, stats) = plan_within(&mut ppgi, &belief, Duration::from_secs(5));
            assert_eq!(stats.iterations, 1);
            action = next;
        }
        // Without a fitted depth the graph keeps its layers whatever a pass costs.
        let mut fixed = suite_rocksample_ppgi(&model, |_| {});
        let (_, stats) = plan_within(&mut fixed, &belief, Duration::from_millis(40));
        assert_eq!((shape(&fixed), stats.depth), (12, 12));
    }
}
