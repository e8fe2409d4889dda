//! The most likely compositions of a belief: particles that are the same composition under
//! another numbering of their hypotheses are one composition, with their weights summed.

use serde::Serialize;
use std::collections::BTreeMap;

/// One composition: its object hypotheses (each the sorted list of its patch ids; hypotheses in
/// the order of their smallest patch id) and its probability under the belief.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Composition {
    pub probability: f64,
    pub hypotheses: Vec<Vec<u16>>,
}

impl Composition {
    /// The hypothesis of every patch of an `n`-patch frame: the index of its object.
    pub fn labels(&self, n: usize) -> Vec<u16> {
        let mut labels = vec![0u16; n];
        for (k, hypothesis) in self.hypotheses.iter().enumerate() {
            for &patch in hypothesis {
                if let Some(slot) = labels.get_mut(usize::from(patch)) {
                    *slot = k as u16;
                }
            }
        }
        labels
    }
}

/// The objects of one particle (`labels[i]` = the hypothesis of patch `i`) in canonical form:
/// the same partition of the patches gives the same objects whatever the hypothesis numbers.
fn canonical(labels: &[u16]) -> Vec<Vec<u16>> {
    let mut by_label: BTreeMap<u16, Vec<u16>> = BTreeMap::new();
    for (patch, &label) in labels.iter().enumerate() {
        by_label.entry(label).or_default().push(patch as u16);
    }
    // Patches are visited in order, so every object is sorted and starts at its smallest id.
    let mut objects: Vec<Vec<u16>> = by_label.into_values().collect();
    objects.sort();
    objects
}

/// The `k` most likely compositions of weighted particles (`(weight, labels)`), probabilities
/// normalized over all particles, most likely first (ties in canonical order). A weight that is
/// negative or not finite counts as 0; if no weight is positive the particles are equally
/// likely.
pub fn top_compositions<'a>(
    particles: impl IntoIterator<Item = (f64, &'a [u16])>,
    k: usize,
) -> Vec<Composition> {
    let mut weights: BTreeMap<Vec<Vec<u16>>, (f64, usize)> = BTreeMap::new();
    for (weight, labels) in particles {
        let w = if weight.is_finite() && weight > 0.0 {
            weight
        } else {
            0.0
        };
        let slot = weights.entry(canonical(labels)).or_insert((0.0, 0));
        slot.0 += w;
        slot.1 += 1;
    }
    let total: f64 = weights.values().map(|(w, _)| w).sum();
    let count: usize = weights.values().map(|(_, n)| n).sum();
    let mut out: Vec<Composition> = weights
        .into_iter()
        .map(|(hypotheses, (w, n))| Composition {
            probability: if total > 0.0 {
                w / total
            } else {
                n as f64 / count as f64
            },
            hypotheses,
        })
        .collect();
    // Stable: equal probabilities keep the canonical (map) order.
    out.sort_by(|a, b| b.probability.total_cmp(&a.probability));
    out.truncate(k);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn top(particles: &[(f64, &[u16])], k: usize) -> Vec<Composition> {
        top_compositions(particles.iter().copied(), k)
    }

    #[test]
    fn renumbered_particles_are_one_composition_with_their_weights_summed() {
        let particles: [(f64, &[u16]); 4] = [
            (0.1, &[0, 0, 1]),
            (0.2, &[1, 1, 0]),
            (0.3, &[0, 1, 2]),
            (0.4, &[5, 5, 9]),
        ];
        let t = top(&particles, 5);
        assert_eq!(t.len(), 2);
        assert_eq!(t[0].hypotheses, vec![vec![0, 1], vec![2]]);
        assert!((t[0].probability - 0.7).abs() < 1e-12);
        assert_eq!(t[1].hypotheses, vec![vec![0], vec![1], vec![2]]);
        assert!((t[1].probability - 0.3).abs() < 1e-12);
        assert_eq!(t[0].labels(3), vec![0, 0, 1]);
    }

    #[test]
    fn only_the_k_most_likely_are_kept_sorted_with_ties_in_canonical_order() {
        let particles: [(f64, &[u16]); 4] = [
            (1.0, &[0, 1, 2]),
            (3.0, &[0, 0, 0]),
            (1.0, &[0, 0, 1]),
            (2.0, &[0, 1, 1]),
        ];
        let t = top(&particles, 3);
        assert_eq!(t.len(), 3);
        let p: Vec<f64> = t.iter().map(|c| c.probability).collect();
        assert_eq!(p, [3.0 / 7.0, 2.0 / 7.0, 1.0 / 7.0]);
        assert_eq!(t[0].hypotheses, vec![vec![0, 1, 2]]);
        // [0][1][2] and [0 1][2] tie; [0][1][2] sorts first ([0] < [0 1]) and is kept.
        assert_eq!(t[2].hypotheses, vec![vec![0], vec![1], vec![2]]);
    }

    #[test]
    fn bad_or_zero_weights_never_give_a_probability_outside_the_unit_interval() {
        let particles: [(f64, &[u16]); 3] = [(f64::NAN, &[0, 1]), (-1.0, &[0, 0]), (0.0, &[1, 0])];
        let t = top(&particles, 5);
        // No positive weight: every particle counts the same, and [0][1] is two of three.
        assert_eq!(t[0].hypotheses, vec![vec![0], vec![1]]);
        assert!((t[0].probability - 2.0 / 3.0).abs() < 1e-12);
        let sum: f64 = t.iter().map(|c| c.probability).sum();
        assert!((sum - 1.0).abs() < 1e-12);
        let particles: [(f64, &[u16]); 2] = [(f64::INFINITY, &[0, 1]), (1.0, &[0, 0])];
        let t = top(&particles, 5);
        assert_eq!(t[0].probability, 1.0);
        assert_eq!(t[1].probability, 0.0);
        assert!(top(&[], 5).is_empty());
        // Labels of a patch id beyond the frame are ignored, never a panic.
        let c = Composition {
            probability: 1.0,
            hypotheses: vec![vec![0, 7]],
        };
        assert_eq!(c.labels(2), vec![0, 0]);
    }
}
