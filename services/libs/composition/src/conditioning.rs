//! Conditioning compositions on the grasp history (paper Eq. 1-2).
//!
//! `P(h | history) ∝ prod over hypotheses h_i of h, prod over grasps k of P(grasp_k | h_i)`:
//! with a failed-grasp history, the weight of a composition is the product over its hypotheses
//! and the failed grasps of `P(grasp_k fails | h_i)`. The grasp model itself lives in
//! `jumble-grasp`; it plugs in here through [`HypothesisLikelihood`].

use std::collections::HashMap;
use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::composition::Composition;

/// `log P(history | h)` for one object hypothesis `h`, given as its member patch indices
/// (sorted, non-empty). Must be `<= 0` or `-inf` (an impossible hypothesis); NaN is rejected.
pub trait HypothesisLikelihood {
    fn log_likelihood(&self, members: &[u32]) -> f64;
}

/// Why conditioning failed. The compositions are left unchanged.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConditionError {
    #[error("the likelihood of hypothesis {members:?} is {value}, which is not a log-probability")]
    BadLikelihood { members: Vec<u32>, value: f64 },
    #[error("composition {index} has weight {weight}; weights must be finite and >= 0")]
    BadWeight { index: usize, weight: f64 },
    #[error("every composition has probability zero given the grasp history")]
    AllImpossible,
    #[error(
        "composition {index}: patch {patch} has label {label}, not below the patch count {patches}"
    )]
    BadLabel {
        index: usize,
        patch: usize,
        label: u32,
        patches: usize,
    },
}

/// What conditioning did.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ConditionStats {
    /// Distinct hypotheses whose likelihood was evaluated.
    pub hypotheses_evaluated: usize,
    /// Look-ups answered from the caches (per hypothesis and per composition).
    pub cache_hits: usize,
    /// Effective number of particles after reweighting, `1 / sum w^2`.
    pub weight_ess: f64,
    pub elapsed_ms: f64,
}

/// Reweights `compositions` by the grasp history and renormalises, all in log space:
/// `log w' = log w + sum_i log P(history | h_i)`, then `w' / sum w'` via log-sum-exp.
///
/// Many particles share hypotheses (and whole compositions), so each distinct hypothesis is
/// evaluated once and each distinct composition's sum is computed once.
pub fn condition(
    compositions: &mut [Composition],
    likelihood: &impl HypothesisLikelihood,
) -> Result<ConditionStats, ConditionError> {
    let started = Instant::now();
    let mut cache: HashMap<Vec<u32>, f64> = HashMap::new();
    let mut by_composition: HashMap<&[u32], f64> = HashMap::new();
    let mut cache_hits = 0;
    let mut log_weights = Vec::with_capacity(compositions.len());
    let mut members_by_label: Vec<Vec<u32>> = Vec::new();
    for (index, composition) in compositions.iter().enumerate() {
        let weight = composition.weight;
        if !(weight.is_finite() && weight >= 0.0) {
            return Err(ConditionError::BadWeight { index, weight });
        }
        if let Some(&sum) = by_composition.get(composition.labels.as_slice()) {
            cache_hits += 1;
            log_weights.push(weight.ln() + sum);
            continue;
        }
        for members in &mut members_by_label {
            members.clear();
        }
        let patches = composition.labels.len();
        for (patch, &label) in composition.labels.iter().enumerate() {
            if label as usize >= patches {
                return Err(ConditionError::BadLabel {
                    index,
                    patch,
                    label,
                    patches,
                });
            }
            let label = label as usize;
            if label >= members_by_label.len() {
                members_by_label.resize_with(label + 1, Vec::new);
            }
            members_by_label[label].push(patch as u32);
        }
        let mut sum = 0.0;
        for members in members_by_label.iter().filter(|m| !m.is_empty()) {
            let value = match cache.get(members.as_slice()) {
                Some(&v) => {
                    cache_hits += 1;
                    v
                }
                None => {
                    let v = likelihood.log_likelihood(members);
                    if v.is_nan() || v > 1e-12 {
                        return Err(ConditionError::BadLikelihood {
                            members: members.clone(),
                            value: v,
                        });
                    }
                    cache.insert(members.clone(), v);
                    v
                }
            };
            sum += value;
        }
        by_composition.insert(&composition.labels, sum);
        log_weights.push(weight.ln() + sum);
    }
    let max = log_weights
        .iter()
        .copied()
        .fold(f64::NEG_INFINITY, f64::max);
    if max == f64::NEG_INFINITY {
        return Err(ConditionError::AllImpossible);
    }
    let log_total = max
        + log_weights
            .iter()
            .map(|&l| (l - max).exp())
            .sum::<f64>()
            .ln();
    let mut sum_sq = 0.0;
    for (composition, &l) in compositions.iter_mut().zip(&log_weights) {
        composition.weight = (l - log_total).exp();
        sum_sq += composition.weight * composition.weight;
    }
    Ok(ConditionStats {
        hypotheses_evaluated: cache.len(),
        cache_hits,
        weight_ess: if sum_sq > 0.0 { 1.0 / sum_sq } else { 0.0 },
        elapsed_ms: started.elapsed().as_secs_f64() * 1e3,
    })
}

/// One failed grasp: its failure probability for particular hypotheses, and for every other
/// hypothesis.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FailedGrasp {
    /// `P(grasp fails | h)` for listed hypotheses (member lists sorted).
    pub failure_probability: Vec<(Vec<u32>, f64)>,
    /// `P(grasp fails | h)` for hypotheses not listed (e.g. 1.0: a grasp aimed at another
    /// object leaves this one where it is).
    pub default_failure_probability: f64,
}

/// A table of failed grasps, each with fixed per-hypothesis failure probabilities: a simple
/// [`HypothesisLikelihood`] for tests and for callers without a grasp model.
/// `log P(history | h) = sum_k log P(grasp_k fails | h)`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct FailedGraspTable {
    pub grasps: Vec<FailedGrasp>,
}

impl HypothesisLikelihood for FailedGraspTable {
    fn log_likelihood(&self, members: &[u32]) -> f64 {
        self.grasps
            .iter()
            .map(|grasp| {
                grasp
                    .failure_probability
                    .iter()
                    .find(|(h, _)| h.as_slice() == members)
                    .map_or(grasp.default_failure_probability, |&(_, p)| p)
                    .ln()
            })
            .sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::cell::Cell;

    fn comp(labels: &[u32], weight: f64) -> Composition {
        Composition {
            labels: labels.to_vec(),
            weight,
        }
    }

    /// Fig. 4: four compositions of four patches; objects {0,1} ("object 2" of the figure)
    /// appear in compositions 1 and 3. A failed, normally reliable grasp on {0,1} must lower
    /// exactly the compositions containing it, and by the failure probability's ratio.
    #[test]
    fn a_failed_grasp_lowers_compositions_containing_its_hypothesis() {
        let mut compositions = vec![
            comp(&[0, 0, 1, 1], 0.25),
            comp(&[0, 1, 2, 2], 0.25),
            comp(&[0, 0, 1, 2], 0.25),
            comp(&[0, 1, 1, 2], 0.25),
        ];
        let table = FailedGraspTable {
            grasps: vec![FailedGrasp {
                failure_probability: vec![(vec![0, 1], 0.2)],
                default_failure_probability: 1.0,
            }],
        };
        let stats = condition(&mut compositions, &table).expect("conditions");
        let with = 0.2 / (2.0 * 0.2 + 2.0);
        let without = 1.0 / (2.0 * 0.2 + 2.0);
        for (i, c) in compositions.iter().enumerate() {
            let expected = if i % 2 == 0 { with } else { without };
            assert!((c.weight - expected).abs() < 1e-12, "{i}: {}", c.weight);
        }
        assert!(compositions[0].weight < 0.25 && compositions[1].weight > 0.25);
        let total: f64 = compositions.iter().map(|c| c.weight).sum();
        assert!((total - 1.0).abs() < 1e-12);
        assert!(stats.cache_hits > 0);
        assert!(stats.weight_ess < 4.0);
    }

    struct Counting<'a> {
        calls: &'a Cell<usize>,
        value: f64,
    }

    impl HypothesisLikelihood for Counting<'_> {
        fn log_likelihood(&self, _members: &[u32]) -> f64 {
            self.calls.set(self.calls.get() + 1);
            self.value
        }
    }

    #[test]
    fn each_distinct_hypothesis_is_evaluated_once_and_tiny_weights_survive() {
        let calls = Cell::new(0);
        // 2000 log-units per hypothesis: exp() of the raw weights would underflow to zero.
        let likelihood = Counting {
            calls: &calls,
            value: -2000.0,
        };
        let mut compositions = vec![comp(&[0, 1, 1], 0.5); 100];
        compositions.push(comp(&[0, 0, 0], 0.5));
        condition(&mut compositions, &likelihood).expect("conditions");
        // Hypotheses {0}, {1,2}, {0,1,2}.
        assert_eq!(calls.get(), 3);
        // One hypothesis (-2000) beats two (-4000) overwhelmingly.
        assert!((compositions[100].weight - 1.0).abs() < 1e-12);
    }

    #[test]
    fn bad_input_is_rejected() {
        let table = FailedGraspTable {
            grasps: vec![FailedGrasp {
                failure_probability: vec![],
                default_failure_probability: 0.0,
            }],
        };
        let mut compositions = vec![comp(&[0, 0], 1.0)];
        assert_eq!(
            condition(&mut compositions, &table),
            Err(ConditionError::AllImpossible)
        );
        let calls = Cell::new(0);
        let nan = Counting {
            calls: &calls,
            value: f64::NAN,
        };
        assert!(matches!(
            condition(&mut compositions, &nan),
            Err(ConditionError::BadLikelihood { .. })
        ));
        let mut bad = vec![comp(&[0], -1.0)];
        assert!(matches!(
            condition(&mut bad, &table),
            Err(ConditionError::BadWeight { index: 0, .. })
        ));
        let mut huge = vec![comp(&[0, u32::MAX], 1.0)];
        assert!(matches!(
            condition(&mut huge, &table),
            Err(ConditionError::BadLabel {
                index: 0,
                patch: 1,
                ..
            })
        ));
    }
}
