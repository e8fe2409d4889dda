//! Object compositions: a hypothesis label per patch plus a particle weight.

use serde::{Deserialize, Serialize};

/// One particle of the belief: which hypothesis (object) each patch belongs to.
///
/// `labels[i]` is the hypothesis of patch `i`. Labels are canonical: numbered `0, 1, 2, ...`
/// in order of first appearance along the patch index, so two equal compositions have equal
/// label vectors. `weight` is the particle's normalised probability.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Composition {
    pub labels: Vec<u32>,
    pub weight: f64,
}

/// A label did not fit the wire format's one byte per patch.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error(
    "patch {patch} has hypothesis label {label}, which does not fit in a u8 (at most 256 patches per frame)"
)]
pub struct LabelOverflow {
    pub patch: usize,
    pub label: u32,
}

impl Composition {
    /// Whether every label is below the patch count (true for canonical labels).
    fn labels_in_range(&self) -> bool {
        self.labels
            .iter()
            .all(|&l| (l as usize) < self.labels.len())
    }

    /// Number of hypotheses (objects): `max label + 1` for canonical labels.
    pub fn hypothesis_count(&self) -> usize {
        if self.labels_in_range() {
            self.labels.iter().max().map_or(0, |&m| m as usize + 1)
        } else {
            canonical_labels(&self.labels)
                .iter()
                .max()
                .map_or(0, |&m| m as usize + 1)
        }
    }

    /// The member patches of each hypothesis, each list sorted; indexed by label for canonical
    /// labels (other labels are renumbered canonically first).
    pub fn hypotheses(&self) -> Vec<Vec<u32>> {
        let canonical;
        let labels = if self.labels_in_range() {
            &self.labels
        } else {
            canonical = canonical_labels(&self.labels);
            &canonical
        };
        let count = labels.iter().max().map_or(0, |&m| m as usize + 1);
        let mut out = vec![Vec::new(); count];
        for (patch, &label) in labels.iter().enumerate() {
            out[label as usize].push(patch as u32);
        }
        out
    }

    /// Labels as one byte per patch, for the wire format (frames have at most 256 patches,
    /// so canonical labels are at most 255).
    pub fn labels_u8(&self) -> Result<Vec<u8>, LabelOverflow> {
        self.labels
            .iter()
            .enumerate()
            .map(|(patch, &label)| u8::try_from(label).map_err(|_| LabelOverflow { patch, label }))
            .collect()
    }

    /// Whether patches `a` and `b` belong to the same hypothesis.
    pub fn same_object(&self, a: usize, b: usize) -> bool {
        self.labels[a] == self.labels[b]
    }
}

/// Renumbers arbitrary labels canonically (in order of first appearance).
pub fn canonical_labels(labels: &[u32]) -> Vec<u32> {
    let mut map = std::collections::HashMap::new();
    labels
        .iter()
        .map(|&l| {
            let next = map.len() as u32;
            *map.entry(l).or_insert(next)
        })
        .collect()
}

/// Merges identical compositions, summing their weights; ordered by decreasing weight (ties by
/// labels), so the first entry is the most probable composition.
pub fn merge_duplicates(compositions: &[Composition]) -> Vec<Composition> {
    let mut totals: std::collections::HashMap<&[u32], f64> = std::collections::HashMap::new();
    for c in compositions {
        *totals.entry(&c.labels).or_insert(0.0) += c.weight;
    }
    let mut merged: Vec<Composition> = totals
        .into_iter()
        .map(|(labels, weight)| Composition {
            labels: labels.to_vec(),
            weight,
        })
        .collect();
    merged.sort_by(|a, b| {
        b.weight
            .total_cmp(&a.weight)
            .then_with(|| a.labels.cmp(&b.labels))
    });
    merged
}

/// Weighted probability that patches `i` and `j` are in the same hypothesis, for all pairs:
/// row-major `n x n` (diagonal 1).
pub fn same_object_marginals(compositions: &[Composition], n: usize) -> Vec<f64> {
    let mut out = vec![0.0; n * n];
    let total: f64 = compositions.iter().map(|c| c.weight).sum();
    if total <= 0.0 {
        return out;
    }
    for c in compositions {
        let w = c.weight / total;
        for i in 0..n.min(c.labels.len()) {
            for j in 0..n.min(c.labels.len()) {
                if c.labels[i] == c.labels[j] {
                    out[i * n + j] += w;
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hypotheses_and_wire_labels() {
        let c = Composition {
            labels: vec![0, 0, 1, 2, 1],
            weight: 1.0,
        };
        assert_eq!(c.hypothesis_count(), 3);
        assert_eq!(c.hypotheses(), vec![vec![0, 1], vec![2, 4], vec![3]]);
        assert_eq!(c.labels_u8().expect("small"), vec![0, 0, 1, 2, 1]);
        assert!(c.same_object(2, 4));
        let big = Composition {
            labels: vec![0, 300],
            weight: 1.0,
        };
        assert_eq!(
            big.labels_u8(),
            Err(LabelOverflow {
                patch: 1,
                label: 300
            })
        );
        // Out-of-range labels do not allocate by label value.
        let odd = Composition {
            labels: vec![u32::MAX, 7, u32::MAX],
            weight: 1.0,
        };
        assert_eq!(odd.hypothesis_count(), 2);
        assert_eq!(odd.hypotheses(), vec![vec![0, 2], vec![1]]);
    }

    #[test]
    fn canonical_and_merge() {
        assert_eq!(canonical_labels(&[7, 7, 2, 9, 2]), vec![0, 0, 1, 2, 1]);
        let a = Composition {
            labels: vec![0, 1],
            weight: 0.25,
        };
        let b = Composition {
            labels: vec![0, 0],
            weight: 0.25,
        };
        let merged = merge_duplicates(&[a.clone(), b.clone(), a.clone()]);
        assert_eq!(merged.len(), 2);
        assert_eq!(merged[0].labels, vec![0, 1]);
        assert!((merged[0].weight - 0.5).abs() < 1e-15);
        let m = same_object_marginals(&[a, b], 2);
        assert!((m[1] - 0.5).abs() < 1e-15);
        assert!((m[0] - 1.0).abs() < 1e-15);
    }
}
