//! The sampling problem: patches, their pairwise same-object probabilities and the possible
//! direct connections (paper Sec. IV-A).

use serde::{Deserialize, Serialize};

/// Most patches one problem may have: the MCMC's own limit, because the sampler keeps patch
/// sets as fixed-width bitsets of at most 16 words. The wire caps a frame lower, at
/// `jumble_types::belief::MAX_PATCHES`; problems from files and benches may go up to this.
pub const MAX_PROBLEM_PATCHES: usize = 1024;

/// Most possible direct connections one problem may have (edge indices are stored as `u32`).
/// The wire's cap is `jumble_types::belief::MAX_EDGES`.
pub const MAX_PROBLEM_EDGES: usize = 1 << 24;

/// Why a problem was rejected. Every variant names the offending entry.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ProblemError {
    #[error("too many patches: {n} (at most {MAX_PROBLEM_PATCHES})")]
    TooManyPatches { n: usize },
    #[error("too many possible direct connections: {count} (at most {MAX_PROBLEM_EDGES})")]
    TooManyEdges { count: usize },
    #[error("p_same has {rows} rows but n is {n}")]
    WrongRowCount { rows: usize, n: usize },
    #[error("p_same row {row} has {len} entries but n is {n} (the matrix must be n x n)")]
    WrongRowLength { row: usize, len: usize, n: usize },
    #[error("p_same has {len} entries but n * n is {expected}")]
    WrongMatrixSize { len: usize, expected: usize },
    #[error("p_same[{row}][{col}] is not a number")]
    NotANumber { row: usize, col: usize },
    #[error(
        "p_same[{row}][{col}] = {value} is outside the open interval (0, 1); \
         the chain is only ergodic for non-deterministic probabilities"
    )]
    ProbabilityOutOfRange { row: usize, col: usize, value: f64 },
    #[error(
        "p_same is not symmetric: p_same[{row}][{col}] = {value} but p_same[{col}][{row}] = {mirror}"
    )]
    Asymmetric {
        row: usize,
        col: usize,
        value: f64,
        mirror: f64,
    },
    #[error("edge {index} = [{a}, {b}] names a patch outside 0..{n}")]
    EdgeOutOfRange {
        index: usize,
        a: i64,
        b: i64,
        n: usize,
    },
    #[error("edge {index} = [{a}, {a}] connects a patch to itself")]
    SelfEdge { index: usize, a: usize },
    #[error("{len} packed pair probabilities, but {n} patches have n (n - 1) / 2 = {expected}")]
    WrongPairCount {
        len: usize,
        n: usize,
        expected: usize,
    },
    #[error("pair evidence: {0}")]
    BadEvidence(String),
    #[error("edge {index} = [{a}, {b}] repeats edge {first}")]
    DuplicateEdge {
        index: usize,
        first: usize,
        a: usize,
        b: usize,
    },
}

/// Two entries `p[i][j]` and `p[j][i]` count as equal when they differ by at most this much
/// (absolute); the stored matrix is their mean, so it is exactly symmetric.
pub const SYMMETRY_TOLERANCE: f64 = 1e-9;

/// How a frame's pair probabilities P(c_uv = 1) enter the chain.
///
/// Line 8 of Algorithm 1 multiplies the probabilities of every pair of the two patch sets a
/// connection would join, as if each pair were independent evidence. They are not: the pairs
/// of two large patch sets share their patches, and a model that is calibrated pair by pair
/// is, multiplied over tens of pairs, far too sure. On an object broken into many patches
/// (a laptop in 11-14, a box in 18-23, in the real recordings of docs/real/) the product over the
/// pairs that cannot touch keeps it apart whatever the touching pairs say. `indirect_pair_weight`
/// scales the log-odds of those pairs (the ones that are not possible direct connections):
/// 1 is the paper's product, 0 leaves the decision to the possible direct connections alone.
/// The scaled problem is an ordinary one (every probability still inside (0, 1)), so the
/// chain, its ergodicity and CFTP are unchanged.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairEvidence {
    /// Probabilities are clamped into [probability_epsilon, 1 - probability_epsilon], so that
    /// the chain stays ergodic (the paper's condition 0 < P(c_ij) < 1).
    pub probability_epsilon: f64,
    /// Weight in [0, 1] of the log-odds of the pairs that are not possible direct connections.
    pub indirect_pair_weight: f64,
}

impl Default for PairEvidence {
    /// The paper's chain: every pair counts fully.
    fn default() -> Self {
        PairEvidence {
            probability_epsilon: 1e-4,
            indirect_pair_weight: 1.0,
        }
    }
}

impl PairEvidence {
    /// `probability_epsilon` in (0, 0.5), `indirect_pair_weight` in [0, 1]; the message
    /// names the setting.
    pub fn validate(&self) -> Result<(), String> {
        let epsilon = self.probability_epsilon;
        if !(epsilon > 0.0 && epsilon < 0.5) {
            return Err(format!(
                "probability_epsilon must be in (0, 0.5), got {epsilon}"
            ));
        }
        let weight = self.indirect_pair_weight;
        if !(0.0..=1.0).contains(&weight) {
            return Err(format!(
                "indirect_pair_weight must be in [0, 1], got {weight}"
            ));
        }
        Ok(())
    }

    /// The probability the chain uses for a pair with model probability `p`.
    fn apply(&self, p: f64, direct: bool) -> f64 {
        let p = if p.is_nan() { 0.5 } else { p };
        let p = p.clamp(self.probability_epsilon, 1.0 - self.probability_epsilon);
        if direct || self.indirect_pair_weight == 1.0 {
            return p;
        }
        let log_odds = self.indirect_pair_weight * (p / (1.0 - p)).ln();
        1.0 / (1.0 + (-log_odds).exp())
    }
}

/// A validated composition-sampling problem.
///
/// * `n` patches (segments), indices `0..n`;
/// * `p_same[i][j]` = P(c_ij = 1), the probability that patches i and j belong to the same
///   object, for i != j, strictly inside (0, 1) and symmetric; the diagonal is ignored;
/// * `edges`: the possible direct connections delta_ij (the only connections the chain flips).
///   Stored with `a < b`, in the given order.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CompositionProblem {
    n: usize,
    /// Row-major n x n, exactly symmetric, diagonal set to 0.5 (never read by the sampler).
    p_same: Vec<f64>,
    edges: Vec<[u32; 2]>,
}

impl CompositionProblem {
    /// Builds a problem from a row-major `n * n` matrix and edge list, validating everything.
    pub fn new(n: usize, p_same: Vec<f64>, edges: &[[i64; 2]]) -> Result<Self, ProblemError> {
        if n > MAX_PROBLEM_PATCHES {
            return Err(ProblemError::TooManyPatches { n });
        }
        let expected = n * n;
        if p_same.len() != expected {
            return Err(ProblemError::WrongMatrixSize {
                len: p_same.len(),
                expected,
            });
        }
        if edges.len() > MAX_PROBLEM_EDGES {
            return Err(ProblemError::TooManyEdges { count: edges.len() });
        }
        let mut p = p_same;
        for row in 0..n {
            for col in 0..n {
                if row == col {
                    continue;
                }
                let value = p[row * n + col];
                if value.is_nan() {
                    return Err(ProblemError::NotANumber { row, col });
                }
                if !(value > 0.0 && value < 1.0) {
                    return Err(ProblemError::ProbabilityOutOfRange { row, col, value });
                }
            }
        }
        for row in 0..n {
            for col in (row + 1)..n {
                let value = p[row * n + col];
                let mirror = p[col * n + row];
                if (value - mirror).abs() > SYMMETRY_TOLERANCE {
                    return Err(ProblemError::Asymmetric {
                        row,
                        col,
                        value,
                        mirror,
                    });
                }
                let mean = 0.5 * (value + mirror);
                p[row * n + col] = mean;
                p[col * n + row] = mean;
            }
            p[row * n + row] = 0.5;
        }
        let mut checked = Vec::with_capacity(edges.len());
        let mut first_index = std::collections::HashMap::with_capacity(edges.len());
        for (index, &[a, b]) in edges.iter().enumerate() {
            let in_range = |x: i64| x >= 0 && (x as u64) < n as u64;
            if !in_range(a) || !in_range(b) {
                return Err(ProblemError::EdgeOutOfRange { index, a, b, n });
            }
            let (a, b) = (a as usize, b as usize);
            if a == b {
                return Err(ProblemError::SelfEdge { index, a });
            }
            let key = (a.min(b) as u32, a.max(b) as u32);
            if let Some(&first) = first_index.get(&key) {
                return Err(ProblemError::DuplicateEdge { index, first, a, b });
            }
            first_index.insert(key, index);
            checked.push([key.0, key.1]);
        }
        Ok(Self {
            n,
            p_same: p,
            edges: checked,
        })
    }

    /// Builds a problem from a frame's pair probabilities, packed as the belief message packs
    /// them (the upper triangle row by row: (0, 1), (0, 2), ..., (1, 2), ...), weighed by
    /// `evidence`. A probability that is not a number counts as 0.5 (no evidence).
    pub fn from_packed_pairs(
        n: usize,
        pairs: &[f32],
        edges: &[[i64; 2]],
        evidence: &PairEvidence,
    ) -> Result<Self, ProblemError> {
        evidence.validate().map_err(ProblemError::BadEvidence)?;
        if n > MAX_PROBLEM_PATCHES {
            return Err(ProblemError::TooManyPatches { n });
        }
        let expected = n * n.saturating_sub(1) / 2;
        if pairs.len() != expected {
            return Err(ProblemError::WrongPairCount {
                len: pairs.len(),
                n,
                expected,
            });
        }
        let direct: std::collections::HashSet<(i64, i64)> =
            edges.iter().map(|&[a, b]| (a.min(b), a.max(b))).collect();
        let mut p_same = vec![0.5f64; n * n];
        let mut packed = pairs.iter();
        for i in 0..n {
            for j in i + 1..n {
                let p = packed.next().map_or(0.5, |&p| f64::from(p));
                let p = evidence.apply(p, direct.contains(&(i as i64, j as i64)));
                p_same[i * n + j] = p;
                p_same[j * n + i] = p;
            }
        }
        Self::new(n, p_same, edges)
    }

    /// Builds a problem from a matrix given as rows (as in the CLI's JSON file).
    pub fn from_rows(
        n: usize,
        rows: &[Vec<f64>],
        edges: &[[i64; 2]],
    ) -> Result<Self, ProblemError> {
        if rows.len() != n {
            return Err(ProblemError::WrongRowCount {
                rows: rows.len(),
                n,
            });
        }
        let mut flat = Vec::with_capacity(n * n);
        for (row, values) in rows.iter().enumerate() {
            if values.len() != n {
                return Err(ProblemError::WrongRowLength {
                    row,
                    len: values.len(),
                    n,
                });
            }
            flat.extend_from_slice(values);
        }
        Self::new(n, flat, edges)
    }

    /// Number of patches.
    pub fn n(&self) -> usize {
        self.n
    }

    /// The possible direct connections, each `[a, b]` with `a < b`.
    pub fn edges(&self) -> &[[u32; 2]] {
        &self.edges
    }

    /// P(c_ij = 1) for `i != j` (0.5 on the diagonal, which has no meaning).
    ///
    /// # Panics
    /// If `i` or `j` is not below `n()`.
    pub fn p_same(&self, i: usize, j: usize) -> f64 {
        self.p_same[i * self.n + j]
    }

    /// The whole row-major matrix.
    pub fn p_same_matrix(&self) -> &[f64] {
        &self.p_same
    }
}

/// The JSON shape of a problem file: `{"n": 5, "p_same": [[...], ...], "edges": [[0, 1], ...]}`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProblemFile {
    pub n: usize,
    pub p_same: Vec<Vec<f64>>,
    pub edges: Vec<[i64; 2]>,
}

impl ProblemFile {
    /// Validates the file's contents into a problem.
    pub fn into_problem(self) -> Result<CompositionProblem, ProblemError> {
        CompositionProblem::from_rows(self.n, &self.p_same, &self.edges)
    }
}

impl From<&CompositionProblem> for ProblemFile {
    fn from(problem: &CompositionProblem) -> Self {
        let n = problem.n;
        Self {
            n,
            p_same: (0..n)
                .map(|i| problem.p_same[i * n..(i + 1) * n].to_vec())
                .collect(),
            edges: problem
                .edges
                .iter()
                .map(|&[a, b]| [i64::from(a), i64::from(b)])
                .collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rows(n: usize, p: f64) -> Vec<Vec<f64>> {
        vec![vec![p; n]; n]
    }

    #[test]
    fn accepts_a_valid_problem_and_ignores_the_diagonal() {
        let mut m = rows(3, 0.3);
        m[1][1] = f64::NAN;
        m[0][0] = 7.0;
        let problem = CompositionProblem::from_rows(3, &m, &[[1, 0], [1, 2]]).expect("valid");
        assert_eq!(problem.edges(), &[[0, 1], [1, 2]]);
        assert_eq!(problem.p_same(0, 2), 0.3);
    }

    #[test]
    fn rejects_each_kind_of_bad_problem() {
        let good = rows(3, 0.3);
        let bad_row = vec![vec![0.3; 3], vec![0.3; 2], vec![0.3; 3]];
        assert!(matches!(
            CompositionProblem::from_rows(3, &bad_row, &[]),
            Err(ProblemError::WrongRowLength {
                row: 1,
                len: 2,
                n: 3
            })
        ));
        assert!(matches!(
            CompositionProblem::from_rows(4, &good, &[]),
            Err(ProblemError::WrongRowCount { rows: 3, n: 4 })
        ));
        let mut out = good.clone();
        out[0][2] = 1.0;
        out[2][0] = 1.0;
        assert!(matches!(
            CompositionProblem::from_rows(3, &out, &[]),
            Err(ProblemError::ProbabilityOutOfRange { row: 0, col: 2, .. })
        ));
        let mut zero = good.clone();
        zero[1][0] = 0.0;
        assert!(matches!(
            CompositionProblem::from_rows(3, &zero, &[]),
            Err(ProblemError::ProbabilityOutOfRange { row: 1, col: 0, .. })
        ));
        let mut nan = good.clone();
        nan[2][1] = f64::NAN;
        assert!(matches!(
            CompositionProblem::from_rows(3, &nan, &[]),
            Err(ProblemError::NotANumber { row: 2, col: 1 })
        ));
        let mut asym = good.clone();
        asym[0][1] = 0.4;
        assert!(matches!(
            CompositionProblem::from_rows(3, &asym, &[]),
            Err(ProblemError::Asymmetric { row: 0, col: 1, .. })
        ));
        assert!(matches!(
            CompositionProblem::from_rows(3, &good, &[[0, 3]]),
            Err(ProblemError::EdgeOutOfRange { index: 0, .. })
        ));
        assert!(matches!(
            CompositionProblem::from_rows(3, &good, &[[0, 1], [-1, 2]]),
            Err(ProblemError::EdgeOutOfRange { index: 1, .. })
        ));
        assert!(matches!(
            CompositionProblem::from_rows(3, &good, &[[2, 2]]),
            Err(ProblemError::SelfEdge { index: 0, a: 2 })
        ));
        assert!(matches!(
            CompositionProblem::from_rows(3, &good, &[[0, 1], [1, 2], [1, 0]]),
            Err(ProblemError::DuplicateEdge {
                index: 2,
                first: 0,
                ..
            })
        ));
        assert!(matches!(
            CompositionProblem::new(2, vec![0.5; 3], &[]),
            Err(ProblemError::WrongMatrixSize {
                len: 3,
                expected: 4
            })
        ));
        assert!(matches!(
            CompositionProblem::new(MAX_PROBLEM_PATCHES + 1, Vec::new(), &[]),
            Err(ProblemError::TooManyPatches { .. })
        ));
    }

    #[test]
    fn problem_file_round_trips() {
        let problem =
            CompositionProblem::from_rows(3, &rows(3, 0.2), &[[0, 1], [1, 2]]).expect("valid");
        let file = ProblemFile::from(&problem);
        let json = serde_json::to_string(&file).expect("serialise");
        let back: ProblemFile = serde_json::from_str(&json).expect("parse");
        assert_eq!(back.into_problem().expect("valid"), problem);
    }

    #[test]
    fn packed_pairs_fill_the_matrix_in_order_and_only_indirect_pairs_are_weighed() {
        // Pairs (0,1), (0,2), (0,3), (1,2), (1,3), (2,3); (0,1) and (2,3) can touch.
        let pairs = [0.9f32, 0.02, 0.3, 0.6, f32::NAN, 0.0];
        let edges = [[1, 0], [2, 3]];
        let paper =
            CompositionProblem::from_packed_pairs(4, &pairs, &edges, &PairEvidence::default())
                .expect("valid");
        let close = |a: f64, b: f64| (a - b).abs() < 1e-6;
        assert!(close(paper.p_same(0, 1), 0.9) && close(paper.p_same(1, 0), 0.9));
        assert!(close(paper.p_same(0, 2), 0.02) && close(paper.p_same(1, 2), 0.6));
        assert!(
            close(paper.p_same(1, 3), 0.5),
            "not a number is no evidence"
        );
        assert!(close(paper.p_same(2, 3), 1e-4), "clamped into (0, 1)");
        assert_eq!(paper.edges(), &[[0, 1], [2, 3]]);

        let weigh = |w: f64| {
            let evidence = PairEvidence {
                indirect_pair_weight: w,
                ..PairEvidence::default()
            };
            CompositionProblem::from_packed_pairs(4, &pairs, &edges, &evidence).expect("valid")
        };
        let direct_only = weigh(0.0);
        for (i, j) in [(0, 2), (0, 3), (1, 2), (1, 3)] {
            assert!(close(direct_only.p_same(i, j), 0.5), "({i}, {j})");
        }
        assert!(close(direct_only.p_same(0, 1), 0.9));
        assert!(close(direct_only.p_same(2, 3), 1e-4));
        // Half the log-odds: 0.02 (odds 1:49) becomes odds 1:7.
        let half = weigh(0.5);
        assert!(close(half.p_same(0, 2), 1.0 / 8.0), "{}", half.p_same(0, 2));
        assert!(close(half.p_same(0, 1), 0.9));
    }

    #[test]
    fn packed_pairs_of_the_wrong_count_or_bad_evidence_are_refused_naming_it() {
        let evidence = PairEvidence::default();
        let err = CompositionProblem::from_packed_pairs(4, &[0.5; 5], &[], &evidence)
            .expect_err("5 pairs for 4 patches");
        assert_eq!(
            err.to_string(),
            "5 packed pair probabilities, but 4 patches have n (n - 1) / 2 = 6"
        );
        assert!(CompositionProblem::from_packed_pairs(0, &[], &[], &evidence).is_ok());
        for (epsilon, weight, named) in [
            (0.5, 1.0, "probability_epsilon"),
            (0.0, 1.0, "probability_epsilon"),
            (f64::NAN, 1.0, "probability_epsilon"),
            (1e-4, -0.1, "indirect_pair_weight"),
            (1e-4, f64::NAN, "indirect_pair_weight"),
            (1e-4, 1.5, "indirect_pair_weight"),
        ] {
            let bad = PairEvidence {
                probability_epsilon: epsilon,
                indirect_pair_weight: weight,
            };
            let err = CompositionProblem::from_packed_pairs(2, &[0.5], &[], &bad)
                .expect_err("bad evidence")
                .to_string();
            assert!(err.contains(named), "{err}");
        }
    }
}
