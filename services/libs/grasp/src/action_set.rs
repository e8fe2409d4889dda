//! Restricted action set (Sec. V-A2, Eq. 3): at most K grasps maximising
//! `sum_i P(h_i) max_{a in A} S[a][i]`, chosen greedily.
//!
//! The objective is a weighted coverage function (monotone submodular), so the greedy choice
//! is within a factor (1 - 1/e) of the optimum (Nemhauser, Wolsey & Fisher 1978).

use serde::{Deserialize, Serialize};

use crate::error::GraspError;
use crate::model::SuccessMatrix;

/// The chosen grasps (indices into the success matrix's actions) in selection order.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RestrictedActionSet {
    pub chosen: Vec<usize>,
    /// `sum_i P(h_i) max_{a in chosen} S[a][i]`.
    pub expected_success: f64,
}

/// The paper's bound on the number of grasps (Sec. V-A2).
pub const DEFAULT_MAX_ACTIONS: usize = 20;

fn success_value(value: f32) -> f64 {
    if value.is_finite() {
        f64::from(value.clamp(0.0, 1.0))
    } else {
        0.0
    }
}

fn check_probabilities(success: &SuccessMatrix, probabilities: &[f64]) -> Result<(), GraspError> {
    GraspError::check_length(
        "hypothesis probabilities",
        success.hypotheses(),
        probabilities.len(),
    )?;
    if let Some((index, &value)) = probabilities
        .iter()
        .enumerate()
        .find(|(_, p)| !(p.is_finite() && **p >= 0.0))
    {
        return Err(GraspError::InvalidProbability { index, value });
    }
    Ok(())
}

/// Expected success of an action set: each hypothesis is grasped with its best action in the set.
pub fn expected_success(
    success: &SuccessMatrix,
    probabilities: &[f64],
    actions: &[usize],
) -> Result<f64, GraspError> {
    check_probabilities(success, probabilities)?;
    Ok(probabilities
        .iter()
        .enumerate()
        .map(|(i, p)| {
            p * actions
                .iter()
                .map(|&a| success_value(success.get(a, i)))
                .fold(0.0, f64::max)
        })
        .sum())
}

/// Greedy Eq. 3: repeatedly adds the action with the largest gain in expected success, until
/// `max_actions` are chosen or no action adds anything. Ties go to the lower index, so the
/// result is deterministic.
pub fn restricted_action_set(
    success: &SuccessMatrix,
    probabilities: &[f64],
    max_actions: usize,
) -> Result<RestrictedActionSet, GraspError> {
    check_probabilities(success, probabilities)?;
    let n = success.hypotheses();
    let mut best = vec![0.0f64; n];
    let mut taken = vec![false; success.actions()];
    let mut chosen = Vec::new();
    let mut total = 0.0;
    while chosen.len() < max_actions {
        let mut pick = None;
        let mut pick_gain = 0.0;
        for (action, _) in taken.iter().enumerate().filter(|(_, t)| !**t) {
            let gain: f64 = success
                .row(action)
                .iter()
                .zip(probabilities)
                .zip(&best)
                .map(|((&s, &p), &b)| p * (success_value(s) - b).max(0.0))
                .sum();
            if gain > pick_gain {
                pick_gain = gain;
                pick = Some(action);
            }
        }
        let Some(action) = pick else { break };
        taken[action] = true;
        chosen.push(action);
        total += pick_gain;
        for (b, &s) in best.iter_mut().zip(success.row(action)) {
            *b = b.max(success_value(s));
        }
    }
    Ok(RestrictedActionSet {
        chosen,
        expected_success: total,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// SplitMix64: deterministic test randomness without a dependency.
    struct SplitMix(u64);
    impl SplitMix {
        fn next_f64(&mut self) -> f64 {
            self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    fn brute_force(success: &SuccessMatrix, probabilities: &[f64], k: usize) -> f64 {
        let a = success.actions();
        let mut best = 0.0f64;
        for mask in 0u32..(1 << a) {
            if mask.count_ones() as usize > k {
                continue;
            }
            let set: Vec<usize> = (0..a).filter(|i| mask & (1 << i) != 0).collect();
            best = best.max(expected_success(success, probabilities, &set).unwrap());
        }
        best
    }

    #[test]
    fn greedy_matches_brute_force_within_the_submodular_bound() {
        let mut rng = SplitMix(7);
        let (mut exact, trials) = (0, 200);
        for _ in 0..trials {
            let actions = 4 + (rng.next_f64() * 7.0) as usize; // 4..=10
            let hypotheses = 3 + (rng.next_f64() * 8.0) as usize;
            let k = 1 + (rng.next_f64() * 3.0) as usize;
            // Sparse, structured like real matrices: a grasp works on a few hypotheses.
            let values: Vec<f32> = (0..actions * hypotheses)
                .map(|_| {
                    if rng.next_f64() < 0.35 {
                        rng.next_f64() as f32
                    } else {
                        0.0
                    }
                })
                .collect();
            let probabilities: Vec<f64> = (0..hypotheses).map(|_| rng.next_f64()).collect();
            let matrix = SuccessMatrix::from_rows(actions, hypotheses, values).unwrap();
            let greedy = restricted_action_set(&matrix, &probabilities, k).unwrap();
            let optimum = brute_force(&matrix, &probabilities, k);
            let recomputed = expected_success(&matrix, &probabilities, &greedy.chosen).unwrap();
            assert!((recomputed - greedy.expected_success).abs() < 1e-9);
            assert!(greedy.chosen.len() <= k);
            assert!(greedy.expected_success <= optimum + 1e-9);
            assert!(
                greedy.expected_success >= (1.0 - (-1.0f64).exp()) * optimum - 1e-9,
                "greedy {} optimum {optimum}",
                greedy.expected_success
            );
            if (greedy.expected_success - optimum).abs() < 1e-9 {
                exact += 1;
            }
        }
        eprintln!("greedy optimal on {exact} of {trials} instances");
        assert!(
            exact * 10 >= trials * 8,
            "greedy exact on only {exact} of {trials}"
        );
    }

    #[test]
    fn greedy_stops_when_nothing_helps_and_prefers_coverage() {
        // Action 0 covers both hypotheses moderately, 1 and 2 each cover one well.
        let matrix = SuccessMatrix::from_rows(3, 2, vec![0.6, 0.6, 0.9, 0.0, 0.0, 0.9]).unwrap();
        let one = restricted_action_set(&matrix, &[0.5, 0.5], 1).unwrap();
        assert_eq!(one.chosen, vec![0]);
        assert!((one.expected_success - 0.6).abs() < 1e-6);
        // Greedy is not optimal here: with K = 2 it keeps action 0 (0.75) where {1, 2} gives 0.9.
        let two = restricted_action_set(&matrix, &[0.5, 0.5], 2).unwrap();
        assert_eq!(two.chosen, vec![0, 1]);
        assert!((two.expected_success - 0.75).abs() < 1e-6);
        assert!((brute_force(&matrix, &[0.5, 0.5], 2) - 0.9).abs() < 1e-6);
        let all = restricted_action_set(&matrix, &[0.5, 0.5], 5).unwrap();
        assert_eq!(all.chosen, vec![0, 1, 2]);
        assert!((all.expected_success - 0.9).abs() < 1e-6);
        let none = restricted_action_set(&SuccessMatrix::zeros(3, 2), &[0.5, 0.5], 5).unwrap();
        assert!(none.chosen.is_empty());
        assert!(matches!(
            restricted_action_set(&matrix, &[0.5], 5),
            Err(GraspError::LengthMismatch { .. })
        ));
        assert!(matches!(
            restricted_action_set(&matrix, &[0.5, f64::NAN], 5),
            Err(GraspError::InvalidProbability { index: 1, .. })
        ));
    }
}
