//! The exact stationary distribution of Algorithm 1's chain, for small problems.
//!
//! With `w` uniform over the E possible connections and `q` uniform on [0, 1), the chain's
//! transition probabilities are exactly computable: from state s, connection e is picked with
//! probability 1/E and then enabled with probability `P(delta_e = 1 | s without e)` (lines 3-8).
//! The 2^E x 2^E matrix is applied by power iteration until the distribution stops changing.
//!
//! This is written independently of the sampler's bitset code (union-find, plain products
//! instead of log-odds sums) so that comparing the two tests both.

use serde::{Deserialize, Serialize};

use crate::composition::Composition;
use crate::problem::CompositionProblem;

/// Largest problem the exact computation accepts (2^16 states x 16 transitions).
pub const MAX_EXACT_EDGES: usize = 16;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ExactError {
    #[error("{edges} possible connections: the exact chain is limited to {MAX_EXACT_EDGES}")]
    TooManyEdges { edges: usize },
    #[error("power iteration did not converge in {iterations} iterations (change {change:e})")]
    NotConverged { iterations: usize, change: f64 },
}

/// The stationary distribution over compositions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ExactDistribution {
    /// Distinct compositions with their stationary probability, most probable first.
    pub compositions: Vec<Composition>,
    /// Stationary probability of each connection state (bit e of the index = connection e).
    pub state_probabilities: Vec<f64>,
    pub iterations: usize,
    /// L1 change of the last iteration.
    pub final_change: f64,
}

fn find(parent: &mut [usize], mut x: usize) -> usize {
    while parent[x] != x {
        parent[x] = parent[parent[x]];
        x = parent[x];
    }
    x
}

/// Components of the connections set in `state` (as union-find roots per patch).
fn roots(problem: &CompositionProblem, state: u32) -> Vec<usize> {
    let n = problem.n();
    let mut parent: Vec<usize> = (0..n).collect();
    for (e, &[a, b]) in problem.edges().iter().enumerate() {
        if state >> e & 1 == 1 {
            let (ra, rb) = (find(&mut parent, a as usize), find(&mut parent, b as usize));
            parent[ra] = rb;
        }
    }
    (0..n).map(|x| find(&mut parent, x)).collect()
}

/// `P(delta_e = 1 | state without e)`, straight from Algorithm 1.
pub fn probability_on(problem: &CompositionProblem, state: u32, edge: usize) -> f64 {
    let dropped = state & !(1 << edge);
    let root = roots(problem, dropped);
    let [i, j] = problem.edges()[edge];
    let (i, j) = (i as usize, j as usize);
    if root[i] == root[j] {
        return problem.p_same(i, j);
    }
    let us: Vec<usize> = (0..problem.n()).filter(|&u| root[u] == root[i]).collect();
    let vs: Vec<usize> = (0..problem.n()).filter(|&v| root[v] == root[j]).collect();
    let mut p1 = 1.0;
    let mut p0 = 1.0;
    for &u in &us {
        for &v in &vs {
            p1 *= problem.p_same(u, v);
            p0 *= 1.0 - problem.p_same(u, v);
        }
    }
    p1 / (p1 + p0)
}

/// Canonical labels of a connection state.
pub fn state_labels(problem: &CompositionProblem, state: u32) -> Vec<u32> {
    let root = roots(problem, state);
    let mut label_of_root = std::collections::HashMap::new();
    root.iter()
        .map(|r| {
            let next = label_of_root.len() as u32;
            *label_of_root.entry(*r).or_insert(next)
        })
        .collect()
}

/// Computes the stationary distribution to an L1 change below `tolerance` per iteration.
pub fn stationary_distribution(
    problem: &CompositionProblem,
    tolerance: f64,
    max_iterations: usize,
) -> Result<ExactDistribution, ExactError> {
    let edges = problem.edges().len();
    if edges > MAX_EXACT_EDGES {
        return Err(ExactError::TooManyEdges { edges });
    }
    let states = 1usize << edges;
    let p_on: Vec<f64> = (0..states)
        .flat_map(|s| (0..edges).map(move |e| (s, e)))
        .map(|(s, e)| probability_on(problem, s as u32, e))
        .collect();
    let mut pi = vec![1.0 / states as f64; states];
    let mut next = vec![0.0; states];
    let pick = 1.0 / edges.max(1) as f64;
    let mut iterations = 0;
    let mut change = f64::INFINITY;
    while change > tolerance {
        if iterations == max_iterations {
            return Err(ExactError::NotConverged { iterations, change });
        }
        next.iter_mut().for_each(|x| *x = 0.0);
        if edges == 0 {
            next[0] = 1.0;
        }
        for s in 0..states {
            let mass = pi[s] * pick;
            for e in 0..edges {
                let p = p_on[s * edges + e];
                next[s | 1 << e] += mass * p;
                next[s & !(1 << e)] += mass * (1.0 - p);
            }
        }
        change = pi.iter().zip(&next).map(|(a, b)| (a - b).abs()).sum();
        std::mem::swap(&mut pi, &mut next);
        iterations += 1;
    }
    let mut by_labels: std::collections::HashMap<Vec<u32>, f64> = std::collections::HashMap::new();
    for (s, &p) in pi.iter().enumerate() {
        *by_labels
            .entry(state_labels(problem, s as u32))
            .or_insert(0.0) += p;
    }
    let mut compositions: Vec<Composition> = by_labels
        .into_iter()
        .map(|(labels, weight)| Composition { labels, weight })
        .collect();
    compositions.sort_by(|a, b| {
        b.weight
            .total_cmp(&a.weight)
            .then_with(|| a.labels.cmp(&b.labels))
    });
    Ok(ExactDistribution {
        compositions,
        state_probabilities: pi,
        iterations,
        final_change: change,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::chain::{ChainState, Kernel};

    #[test]
    fn single_edge_is_the_pair_probability() {
        let problem =
            CompositionProblem::new(2, vec![0.5, 0.3, 0.3, 0.5], &[[0, 1]]).expect("valid");
        let exact = stationary_distribution(&problem, 1e-14, 10_000).expect("converges");
        assert!((exact.state_probabilities[1] - 0.3).abs() < 1e-12);
        assert_eq!(exact.compositions[0].labels, vec![0, 1]);
    }

    /// The bitset chain's conditional probability equals the reference one in every state.
    #[test]
    fn fast_kernel_agrees_with_the_reference_in_every_state() {
        let problem = crate::synthetic::patch_graph(7, 10, 9).expect("valid");
        let kernel = Kernel::new(&problem);
        let edges = problem.edges().len();
        for s in 0..1u32 << edges {
            let state = ChainState::<1>::from_bits(&kernel, &[u64::from(s)]);
            assert_eq!(state.labels(), state_labels(&problem, s));
            for e in 0..edges {
                let fast = state.probability_on(&kernel, e);
                let slow = probability_on(&problem, s, e);
                assert!(
                    (fast - slow).abs() < 1e-12,
                    "state {s:b} edge {e}: {fast} vs {slow}"
                );
            }
        }
    }
}
