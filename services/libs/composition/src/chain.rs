//! The Markov chain of Algorithm 1 on bitsets.
//!
//! A chain state is the set of enabled direct connections (one bit per possible connection)
//! plus, per patch, the bitset of its enabled neighbours. The neighbour bitsets make the two
//! questions Algorithm 1 asks cheap without rebuilding the components every step: "are i and
//! j still connected once delta_ij is dropped?" and "which patches U, V would delta_ij join?"
//! are both a breadth-first search over the (tiny) component of i, one bitset OR per member.

use crate::problem::CompositionProblem;

/// A set of patches as a fixed-width bitset (`W` 64-bit words, so at most `64 * W` patches).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub(crate) struct PatchSet<const W: usize>([u64; W]);

impl<const W: usize> PatchSet<W> {
    pub(crate) const EMPTY: Self = Self([0; W]);

    #[inline]
    pub(crate) fn single(i: usize) -> Self {
        let mut set = Self::EMPTY;
        set.insert(i);
        set
    }

    #[inline]
    pub(crate) fn insert(&mut self, i: usize) {
        self.0[i >> 6] |= 1 << (i & 63);
    }

    #[inline]
    pub(crate) fn remove(&mut self, i: usize) {
        self.0[i >> 6] &= !(1 << (i & 63));
    }

    #[inline]
    pub(crate) fn contains(&self, i: usize) -> bool {
        self.0[i >> 6] >> (i & 63) & 1 == 1
    }

    #[inline]
    pub(crate) fn intersects(&self, other: &Self) -> bool {
        self.0.iter().zip(other.0.iter()).any(|(a, b)| a & b != 0)
    }

    /// Exactly one member.
    #[inline]
    pub(crate) fn is_single(&self) -> bool {
        self.0.iter().map(|w| w.count_ones()).sum::<u32>() == 1
    }

    #[inline]
    pub(crate) fn is_empty(&self) -> bool {
        self.0.iter().all(|&w| w == 0)
    }

    #[inline]
    fn union_with(&mut self, other: &Self) {
        for (a, b) in self.0.iter_mut().zip(other.0.iter()) {
            *a |= *b;
        }
    }

    #[inline]
    fn minus(&self, other: &Self) -> Self {
        let mut out = *self;
        for (a, b) in out.0.iter_mut().zip(other.0.iter()) {
            *a &= !*b;
        }
        out
    }

    #[cfg(test)]
    pub(crate) fn len(&self) -> u32 {
        self.0.iter().map(|w| w.count_ones()).sum()
    }

    /// Members in increasing order.
    #[inline]
    pub(crate) fn iter(&self) -> impl Iterator<Item = usize> + '_ {
        self.0.iter().enumerate().flat_map(|(k, &word)| {
            let mut rest = word;
            std::iter::from_fn(move || {
                if rest == 0 {
                    return None;
                }
                let bit = rest.trailing_zeros() as usize;
                rest &= rest - 1;
                Some(k * 64 + bit)
            })
        })
    }
}

/// What Algorithm 1 needs from a problem, precomputed once: the connections and the log-odds
/// matrix `L[u][v] = ln P(c_uv = 1) - ln P(c_uv = 0)`.
///
/// Line 8 of Algorithm 1 is `P1 / (P1 + P0)` with `P1 = prod p_uv`, `P0 = prod (1 - p_uv)`
/// over U x V, i.e. `sigmoid(sum L[u][v])`; comparing it with `q` (line 9) is the same as
/// comparing the sum with `logit(q)`. So a step is one sum over U x V and one comparison, in log
/// space (no underflow for large U, V), and CFTP computes `logit(q)` once per time step for all
/// its chains.
#[derive(Debug, Clone)]
pub(crate) struct Kernel {
    pub(crate) n: usize,
    pub(crate) edges: Vec<[u32; 2]>,
    log_odds: Vec<f64>,
    p_same: Vec<f64>,
}

impl Kernel {
    pub(crate) fn new(problem: &CompositionProblem) -> Self {
        let n = problem.n();
        let p = problem.p_same_matrix();
        // The matrix is symmetric: one logarithm per pair. The diagonal is never read.
        let mut log_odds = vec![0.0; n * n];
        for u in 0..n {
            for v in (u + 1)..n {
                let l = (p[u * n + v] / (1.0 - p[u * n + v])).ln();
                log_odds[u * n + v] = l;
                log_odds[v * n + u] = l;
            }
        }
        Self {
            n,
            edges: problem.edges().to_vec(),
            log_odds,
            p_same: p.to_vec(),
        }
    }

    pub(crate) fn edge_count(&self) -> usize {
        self.edges.len()
    }

    /// Words needed for one bit per possible connection.
    pub(crate) fn edge_words(&self) -> usize {
        self.edges.len().div_ceil(64)
    }

    /// P(c_uv = 1).
    #[inline]
    fn p(&self, u: usize, v: usize) -> f64 {
        self.p_same[u * self.n + v]
    }

    /// `sum over U x V of L[u][v]`, by bitset iteration.
    #[inline]
    fn cross_log_odds<const W: usize>(&self, us: &PatchSet<W>, vs: &PatchSet<W>) -> f64 {
        let mut sum = 0.0;
        for u in us.iter() {
            let row = &self.log_odds[u * self.n..(u + 1) * self.n];
            for v in vs.iter() {
                sum += row[v];
            }
        }
        sum
    }
}

/// `ln(q / (1 - q))`: the threshold on the log-odds sum equivalent to `P(delta = 1) > q`.
#[inline]
pub(crate) fn logit(q: f64) -> f64 {
    (q / (1.0 - q)).ln()
}

/// Where a breadth-first search from patch `i` ended.
enum Reach<const W: usize> {
    /// `j` is in the component of `i`.
    Connected,
    /// The whole component of `i`, which does not contain `j`.
    Component(PatchSet<W>),
}

/// One chain state: enabled connections, per-patch enabled neighbours, and the components
/// (each named by its lowest patch) with their member sets.
///
/// Keeping the components means a disabled connection needs no search at all: U and V are
/// the member sets of the two endpoints' components (or the pair alone if they coincide).
/// Only an enabled connection needs a search, to learn whether dropping it splits its
/// component; U is then what the search reached and V the rest of the component.
///
/// On top of that, each connection's conditional is remembered together with the versions of
/// its endpoints' components: it depends on nothing else, and most steps change nothing, so
/// most steps are a look-up and a comparison. A disabled connection's conditional depends only
/// on the two components' members (versioned by merges and splits); an enabled one's on the
/// connections inside its component (versioned by every flip inside it), so flips inside an
/// object do not invalidate its neighbours' conditionals.
#[derive(Debug, Clone)]
pub(crate) struct ChainState<const W: usize> {
    on: Vec<u64>,
    neighbours: Vec<PatchSet<W>>,
    /// `component[p]`: the lowest patch of p's component.
    component: Vec<u16>,
    /// `members[c]`: the patches of component c, valid where `component[c] == c`.
    members: Vec<PatchSet<W>>,
    /// `members_version[c]`: the epoch at which component c's members last changed (roots).
    members_version: Vec<u64>,
    /// `structure_version[c]`: the epoch at which any connection inside c last flipped (roots).
    structure_version: Vec<u64>,
    epoch: u64,
    cache: Vec<CachedConditional>,
}

/// Two states are equal when they enable the same connections (the rest follows).
impl<const W: usize> PartialEq for ChainState<W> {
    fn eq(&self, other: &Self) -> bool {
        self.on == other.on
    }
}

impl<const W: usize> Eq for ChainState<W> {}

/// A remembered conditional, valid while the endpoints' components keep these versions.
#[derive(Debug, Clone, Copy)]
struct CachedConditional {
    /// Whether the connection was enabled (which versions apply).
    enabled: bool,
    version_i: u64,
    version_j: u64,
    conditional: Conditional,
}

impl Conditional {
    fn log_odds(sum: f64) -> Self {
        Self::LogOdds {
            sum,
            p: 1.0 / (1.0 + (-sum).exp()),
        }
    }
}

/// No component ever has this version (epochs start at 1).
const NO_VERSION: u64 = 0;

/// Lines 3-8 of Algorithm 1 for one connection, with the connection dropped.
#[derive(Debug, Clone, Copy)]
enum Conditional {
    /// i and j are connected anyway (U = {i}, V = {j}) or are both alone: P(delta = 1) is
    /// `p_ij` itself.
    Pair,
    /// The U x V log-odds sum, and `P(delta = 1) = sigmoid(sum)`.
    LogOdds { sum: f64, p: f64 },
}

impl<const W: usize> ChainState<W> {
    /// The state with exactly the connections whose bit is set in `bits` enabled.
    pub(crate) fn from_bits(kernel: &Kernel, bits: &[u64]) -> Self {
        debug_assert!(kernel.n <= 64 * W);
        let n = kernel.n;
        let mut state = Self {
            on: vec![0; kernel.edge_words()],
            neighbours: vec![PatchSet::EMPTY; n],
            component: (0..n as u16).collect(),
            members: (0..n).map(PatchSet::single).collect(),
            members_version: vec![1; n],
            structure_version: vec![1; n],
            epoch: 1,
            cache: vec![
                CachedConditional {
                    enabled: false,
                    version_i: NO_VERSION,
                    version_j: NO_VERSION,
                    conditional: Conditional::Pair,
                };
                kernel.edge_count()
            ],
        };
        for (edge, &[a, b]) in kernel.edges.iter().enumerate() {
            if bits
                .get(edge >> 6)
                .is_some_and(|w| w >> (edge & 63) & 1 == 1)
            {
                state.on[edge >> 6] |= 1 << (edge & 63);
                state.neighbours[a as usize].insert(b as usize);
                state.neighbours[b as usize].insert(a as usize);
            }
        }
        state.rebuild_components();
        state
    }

    /// All possible connections enabled (`true`) or disabled (`false`).
    pub(crate) fn uniform(kernel: &Kernel, enabled: bool) -> Self {
        let word = if enabled { u64::MAX } else { 0 };
        Self::from_bits(kernel, &vec![word; kernel.edge_words()])
    }

    fn rebuild_components(&mut self) {
        let n = self.neighbours.len();
        let mut done = PatchSet::<W>::EMPTY;
        for p in 0..n {
            if done.contains(p) {
                continue;
            }
            let set = self.search(p);
            for q in set.iter() {
                self.component[q] = p as u16;
                done.insert(q);
            }
            self.members[p] = set;
        }
    }

    /// The enabled-connection bits (bits past the last connection are zero).
    pub(crate) fn bits(&self) -> &[u64] {
        &self.on
    }

    #[inline]
    fn is_on(&self, edge: usize) -> bool {
        self.on[edge >> 6] >> (edge & 63) & 1 == 1
    }

    /// Names `set` (a whole component) by its lowest patch.
    #[inline]
    fn adopt(&mut self, set: PatchSet<W>) {
        if let Some(root) = set.iter().next() {
            for p in set.iter() {
                self.component[p] = root as u16;
            }
            self.members[root] = set;
        }
    }

    /// Enables a disabled connection, merging the components it joins.
    #[inline]
    fn enable(&mut self, edge: usize, i: usize, j: usize) {
        self.neighbours[i].insert(j);
        self.neighbours[j].insert(i);
        self.on[edge >> 6] |= 1 << (edge & 63);
        let (ci, cj) = (self.component[i] as usize, self.component[j] as usize);
        let keep = ci.min(cj);
        self.epoch += 1;
        if ci != cj {
            let absorbed = self.members[ci.max(cj)];
            for p in absorbed.iter() {
                self.component[p] = keep as u16;
            }
            self.members[keep].union_with(&absorbed);
            self.members_version[keep] = self.epoch;
        }
        self.structure_version[keep] = self.epoch;
    }

    /// Disables an enabled connection, splitting its component if nothing else holds it
    /// together.
    #[inline]
    fn disable(&mut self, edge: usize, i: usize, j: usize) {
        self.neighbours[i].remove(j);
        self.neighbours[j].remove(i);
        self.on[edge >> 6] &= !(1 << (edge & 63));
        self.epoch += 1;
        let root = self.component[i] as usize;
        match self.reach(i, j) {
            Reach::Connected => self.structure_version[root] = self.epoch,
            Reach::Component(us) => {
                let vs = self.members[root].minus(&us);
                self.adopt(us);
                self.adopt(vs);
                for root in [self.component[i] as usize, self.component[j] as usize] {
                    self.members_version[root] = self.epoch;
                    self.structure_version[root] = self.epoch;
                }
            }
        }
    }

    /// Flips one connection (used to replay a recorded chain).
    pub(crate) fn toggle(&mut self, kernel: &Kernel, edge: usize) {
        let [a, b] = kernel.edges[edge];
        let (i, j) = (a as usize, b as usize);
        if self.is_on(edge) {
            self.disable(edge, i, j);
        } else {
            self.enable(edge, i, j);
        }
    }

    /// Breadth-first search over enabled connections from `start`, stopping early at `target`.
    #[inline]
    fn reach(&self, start: usize, target: usize) -> Reach<W> {
        let mut component = PatchSet::single(start);
        let mut frontier = component;
        loop {
            let mut next = PatchSet::EMPTY;
            for u in frontier.iter() {
                next.union_with(&self.neighbours[u]);
            }
            let next = next.minus(&component);
            if next.is_empty() {
                return Reach::Component(component);
            }
            if next.contains(target) {
                return Reach::Connected;
            }
            component.union_with(&next);
            frontier = next;
        }
    }

    /// All patches connected to `start`, by search (not from the component table).
    fn search(&self, start: usize) -> PatchSet<W> {
        match self.reach(start, start) {
            Reach::Component(set) => set,
            // `start` is excluded from every `next`, so the search never "finds" it.
            Reach::Connected => PatchSet::single(start),
        }
    }

    /// Lines 3-8 of Algorithm 1 for connection (i, j) of `edge`, as if it were disabled.
    /// Leaves the state unchanged.
    #[inline]
    fn conditional(&mut self, kernel: &Kernel, edge: usize, i: usize, j: usize) -> Conditional {
        let (ci, cj) = (self.component[i] as usize, self.component[j] as usize);
        if !self.is_on(edge) {
            if ci == cj {
                return Conditional::Pair;
            }
            let (us, vs) = (&self.members[ci], &self.members[cj]);
            if us.is_single() && vs.is_single() {
                return Conditional::Pair;
            }
            return Conditional::log_odds(kernel.cross_log_odds(us, vs));
        }
        // A common neighbour closes a triangle: i and j stay connected without (i, j). This
        // settles most enabled connections inside an object without a search.
        if self.neighbours[i].intersects(&self.neighbours[j]) {
            return Conditional::Pair;
        }
        self.neighbours[i].remove(j);
        self.neighbours[j].remove(i);
        let reach = self.reach(i, j);
        self.neighbours[i].insert(j);
        self.neighbours[j].insert(i);
        match reach {
            // U = {i}, V = {j}: only the pair's own probability counts (Fig. 5b).
            Reach::Connected => Conditional::Pair,
            Reach::Component(us) => {
                let vs = self.members[ci].minus(&us);
                if us.is_single() && vs.is_single() {
                    return Conditional::Pair;
                }
                Conditional::log_odds(kernel.cross_log_odds(&us, &vs))
            }
        }
    }

    /// [`Self::conditional`] through the per-connection cache.
    #[inline]
    fn cached_conditional(
        &mut self,
        kernel: &Kernel,
        edge: usize,
        i: usize,
        j: usize,
    ) -> Conditional {
        let enabled = self.is_on(edge);
        let versions = if enabled {
            &self.structure_version
        } else {
            &self.members_version
        };
        let version_i = versions[self.component[i] as usize];
        let version_j = versions[self.component[j] as usize];
        let entry = self.cache[edge];
        if entry.enabled == enabled && entry.version_i == version_i && entry.version_j == version_j
        {
            return entry.conditional;
        }
        let conditional = self.conditional(kernel, edge, i, j);
        self.cache[edge] = CachedConditional {
            enabled,
            version_i,
            version_j,
            conditional,
        };
        conditional
    }

    /// Algorithm 1: drop connection `edge`, then enable it iff `P(delta = 1 | h*) > q`.
    /// `logit_q`, if given, must be `logit(q)` (CFTP shares it between chains); otherwise it is
    /// computed only when needed. Returns whether the connection changed.
    #[inline]
    pub(crate) fn update(
        &mut self,
        kernel: &Kernel,
        edge: usize,
        q: f64,
        logit_q: Option<f64>,
    ) -> bool {
        let [a, b] = kernel.edges[edge];
        let (i, j) = (a as usize, b as usize);
        let was_on = self.is_on(edge);
        let now_on = match self.cached_conditional(kernel, edge, i, j) {
            Conditional::Pair => kernel.p(i, j) > q,
            Conditional::LogOdds { sum, p } => match logit_q {
                Some(threshold) => sum > threshold,
                None => p > q,
            },
        };
        match (was_on, now_on) {
            (false, true) => self.enable(edge, i, j),
            (true, false) => self.disable(edge, i, j),
            _ => {}
        }
        now_on != was_on
    }

    /// `P(delta_edge = 1 | rest of the state)` (lines 3-8 of Algorithm 1), for tests.
    #[cfg(test)]
    pub(crate) fn probability_on(&self, kernel: &Kernel, edge: usize) -> f64 {
        let [a, b] = kernel.edges[edge];
        let (i, j) = (a as usize, b as usize);
        match self.clone().conditional(kernel, edge, i, j) {
            Conditional::Pair => kernel.p(i, j),
            Conditional::LogOdds { p, .. } => p,
        }
    }

    /// Canonical per-patch hypothesis labels: the components numbered in order of their lowest
    /// patch, which is their order of first appearance.
    pub(crate) fn labels(&self) -> Vec<u32> {
        let mut labels = vec![0u32; self.component.len()];
        let mut next = 0;
        for p in 0..labels.len() {
            let root = self.component[p] as usize;
            if root == p {
                labels[p] = next;
                next += 1;
            } else {
                labels[p] = labels[root];
            }
        }
        labels
    }

    /// Checks the component table against a fresh search (tests).
    #[cfg(test)]
    pub(crate) fn components_consistent(&self) -> bool {
        (0..self.component.len()).all(|p| {
            let set = self.search(p);
            let root = self.component[p] as usize;
            set.iter().next() == Some(root) && self.members[root] == set
        })
    }

    /// Size of the largest component (for diagnostics).
    #[cfg(test)]
    pub(crate) fn largest_component(&self) -> u32 {
        (0..self.neighbours.len())
            .map(|p| self.search(p).len())
            .max()
            .unwrap_or(0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn chain_problem(n: usize, p: f64) -> CompositionProblem {
        let edges: Vec<[i64; 2]> = (0..n as i64 - 1).map(|i| [i, i + 1]).collect();
        CompositionProblem::new(n, vec![p; n * n], &edges).expect("valid")
    }

    /// `steps` random updates of a chain over `kernel`, from one seeded generator: the step, a
    /// uniformly chosen connection, then a uniform number in [0, 1).
    fn random_updates(
        kernel: &Kernel,
        seed: u64,
        steps: usize,
    ) -> impl Iterator<Item = (usize, usize, f64)> {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(seed);
        let edges = kernel.edge_count();
        (0..steps).map(move |step| {
            let edge = rng.random_range(0..edges);
            (step, edge, rng.random::<f64>())
        })
    }

    #[test]
    fn patch_set_iterates_members_in_order() {
        let mut set = PatchSet::<2>::EMPTY;
        for i in [3, 64, 0, 127, 70] {
            set.insert(i);
        }
        assert_eq!(set.iter().collect::<Vec<_>>(), vec![0, 3, 64, 70, 127]);
        assert_eq!(set.len(), 5);
        set.remove(64);
        assert!(!set.contains(64));
        assert!(set.contains(70));
    }

    #[test]
    fn labels_are_components_numbered_by_first_patch() {
        let problem = chain_problem(5, 0.3);
        let kernel = Kernel::new(&problem);
        // Edges 0-1 and 3-4 on.
        let state = ChainState::<1>::from_bits(&kernel, &[0b1001]);
        assert_eq!(state.labels(), vec![0, 0, 1, 2, 2]);
        assert_eq!(ChainState::<1>::uniform(&kernel, true).labels(), vec![0; 5]);
        assert_eq!(
            ChainState::<1>::uniform(&kernel, false).labels(),
            vec![0, 1, 2, 3, 4]
        );
    }

    #[test]
    fn update_on_a_bridge_uses_the_whole_components() {
        // Chain 0-1-2-3 with 0-1 and 2-3 on; updating 1-2 must use U = {0,1}, V = {2,3}.
        let n = 4;
        let mut p = vec![0.5; n * n];
        let set = |p: &mut Vec<f64>, a: usize, b: usize, v: f64| {
            p[a * n + b] = v;
            p[b * n + a] = v;
        };
        set(&mut p, 0, 2, 0.2);
        set(&mut p, 0, 3, 0.3);
        set(&mut p, 1, 2, 0.6);
        set(&mut p, 1, 3, 0.7);
        let problem = CompositionProblem::new(n, p, &[[0, 1], [1, 2], [2, 3]]).expect("valid");
        let kernel = Kernel::new(&problem);
        let state = ChainState::<1>::from_bits(&kernel, &[0b101]);
        let p1: f64 = 0.2 * 0.3 * 0.6 * 0.7;
        let p0: f64 = 0.8 * 0.7 * 0.4 * 0.3;
        let expected = p1 / (p1 + p0);
        assert!((state.probability_on(&kernel, 1) - expected).abs() < 1e-12);
    }

    #[test]
    fn update_inside_a_cycle_uses_only_the_pair() {
        // Triangle all on: dropping 0-1 leaves 0 and 1 connected through 2.
        let n = 3;
        let mut p = vec![0.1; n * n];
        p[1] = 0.8;
        p[n] = 0.8;
        let problem = CompositionProblem::new(n, p, &[[0, 1], [1, 2], [0, 2]]).expect("valid");
        let kernel = Kernel::new(&problem);
        let state = ChainState::<1>::uniform(&kernel, true);
        assert!((state.probability_on(&kernel, 0) - 0.8).abs() < 1e-12);
    }

    #[test]
    fn component_table_stays_consistent_through_random_updates() {
        let problem = crate::synthetic::patch_graph(70, 180, 3).expect("valid");
        let kernel = Kernel::new(&problem);
        let mut state = ChainState::<2>::uniform(&kernel, true);
        assert!(state.components_consistent());
        for (step, edge, u) in random_updates(&kernel, 1, 20_000) {
            // Biased q so that components both grow and split.
            let q = if step % 2 == 0 { u } else { u * 0.02 };
            state.update(&kernel, edge, q, None);
            if step % 97 == 0 {
                assert!(state.components_consistent(), "step {step}");
                let rebuilt = ChainState::<2>::from_bits(&kernel, state.bits());
                assert_eq!(rebuilt.labels(), state.labels());
            }
        }
        // Replaying flips with toggle gives the same state.
        let mut replay = ChainState::<2>::uniform(&kernel, false);
        for edge in 0..kernel.edge_count() {
            if state.is_on(edge) {
                replay.toggle(&kernel, edge);
            }
        }
        assert_eq!(replay.labels(), state.labels());
        assert!(replay.components_consistent());
    }

    /// The per-connection cache never changes a decision: a chain using it and a chain rebuilt
    /// from scratch before every step (empty cache) stay identical.
    #[test]
    fn cached_updates_decide_like_fresh_ones() {
        let problem = crate::synthetic::patch_graph(30, 75, 8).expect("valid");
        let kernel = Kernel::new(&problem);
        let mut cached = ChainState::<1>::uniform(&kernel, true);
        for (step, edge, q) in random_updates(&kernel, 2, 5000) {
            let mut fresh = ChainState::<1>::from_bits(&kernel, cached.bits());
            let a = cached.update(&kernel, edge, q, None);
            let b = fresh.update(&kernel, edge, q, None);
            assert_eq!(a, b, "step {step}");
            assert_eq!(cached.bits(), fresh.bits(), "step {step}");
        }
        assert!(cached.components_consistent());
    }

    #[test]
    fn update_sets_the_connection_by_comparing_with_q() {
        let problem = chain_problem(3, 0.3);
        let kernel = Kernel::new(&problem);
        let mut state = ChainState::<1>::uniform(&kernel, false);
        // P(delta_01 = 1) = 0.3 for lone patches.
        assert!(!state.update(&kernel, 0, 0.31, None));
        assert!(state.update(&kernel, 0, 0.29, Some(logit(0.29))));
        assert_eq!(state.bits(), &[0b01]);
        assert_eq!(state.largest_component(), 2);
        // Toggle and replay agree.
        let mut replay = ChainState::<1>::uniform(&kernel, false);
        replay.toggle(&kernel, 0);
        assert_eq!(replay, state);
    }
}
