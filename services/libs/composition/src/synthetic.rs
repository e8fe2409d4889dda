//! Synthetic patch graphs shaped like real ones, for benchmarks, tests and demos.

use rand::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;

use crate::problem::{CompositionProblem, ProblemError};

/// A random planar-ish patch graph: `n` patch centroids uniform in the unit square, grouped
/// into about n/3 objects (nearest of n/3 random object centres); the possible direct
/// connections are the `edge_target` shortest centroid pairs (short links rarely cross, like
/// patches that touch in the image). `p_same` is near 0.8-0.95 within an object and
/// 0.05-0.2 across objects, with 10% of pairs ambiguous (0.3-0.7). Deterministic per seed.
/// Fails only if `n` exceeds [`crate::MAX_PROBLEM_PATCHES`].
pub fn patch_graph(
    n: usize,
    edge_target: usize,
    seed: u64,
) -> Result<CompositionProblem, ProblemError> {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
    let points: Vec<[f64; 2]> = (0..n).map(|_| [rng.random(), rng.random()]).collect();
    let objects = (n / 3).max(1);
    let centres: Vec<[f64; 2]> = (0..objects).map(|_| [rng.random(), rng.random()]).collect();
    let dist2 = |a: [f64; 2], b: [f64; 2]| (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2);
    let object: Vec<usize> = points
        .iter()
        .map(|&p| {
            (0..objects)
                .min_by(|&a, &b| dist2(p, centres[a]).total_cmp(&dist2(p, centres[b])))
                .unwrap_or(0)
        })
        .collect();
    let mut p = vec![0.5; n * n];
    for i in 0..n {
        for j in (i + 1)..n {
            let value = if rng.random_bool(0.1) {
                rng.random_range(0.3..0.7)
            } else if object[i] == object[j] {
                rng.random_range(0.8..0.95)
            } else {
                rng.random_range(0.05..0.2)
            };
            p[i * n + j] = value;
            p[j * n + i] = value;
        }
    }
    let mut pairs: Vec<(f64, usize, usize)> = (0..n)
        .flat_map(|i| ((i + 1)..n).map(move |j| (i, j)))
        .map(|(i, j)| (dist2(points[i], points[j]), i, j))
        .collect();
    pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
    let edges: Vec<[i64; 2]> = pairs
        .iter()
        .take(edge_target)
        .map(|&(_, i, j)| [i as i64, j as i64])
        .collect();
    CompositionProblem::new(n, p, &edges)
}

#[cfg(test)]
mod tests {
    #[test]
    fn graphs_have_the_requested_shape() {
        let g = super::patch_graph(40, 100, 1).expect("valid");
        assert_eq!(g.n(), 40);
        assert_eq!(g.edges().len(), 100);
        assert_eq!(super::patch_graph(40, 100, 1), Ok(g));
    }
}
