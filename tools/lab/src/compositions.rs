//! The belief over compositions on evaluation frames: the MCMC of the sampler process
//! (Algorithms 1-3 with the paper's settings, without a deadline so that the numbers are
//! deterministic) on each frame's patches, connections and pair probabilities, and how much of
//! its mass goes to the most likely composition and to the true one. This is what decides
//! whether a belief is needed at all: when the most likely composition is nearly certain and
//! right, best segmentation is as good as reasoning over the distribution (the paper's Fig. 13
//! scene had a most likely composition of probability 0.271).

use jumble_composition::{
    Composition, CompositionProblem, CompositionSampler, PairEvidence, SamplerConfig,
    canonical_labels, merge_duplicates,
};
use jumble_perception::PerceptionOutput;
use jumble_perception::truth::patch_majorities;
use serde::Serialize;

use crate::LabError;

/// The composition statistics of a set of frames, added up frame by frame.
#[derive(Clone, Debug, Default)]
pub struct CompositionTally {
    /// Probability of each frame's most likely composition.
    map_probability: Vec<f64>,
    /// Sum over frames of the probability of the true composition.
    truth_probability: f64,
    /// Frames whose most likely composition is the true one.
    map_is_truth: u32,
    /// Sum over frames of the number of distinct compositions sampled.
    distinct: u64,
    /// Sums over frames of the objects of the most likely composition and of the true one.
    map_objects: u64,
    true_objects: u64,
}

/// The composition statistics, over the frames that had patches.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CompositionMetrics {
    pub frames: u32,
    /// Mean and median over frames of the most likely composition's probability.
    pub map_probability_mean: f64,
    pub map_probability_median: f64,
    /// Fraction of frames whose most likely composition is the true one (every patch grouped
    /// with exactly the patches its ground-truth object covers most).
    pub map_is_truth: f64,
    /// Mean probability of the true composition.
    pub truth_probability_mean: f64,
    /// Mean number of distinct compositions sampled per frame.
    pub compositions_mean: f64,
    /// Mean objects per frame of the most likely composition, and of the true composition
    /// (the objects that have a patch).
    pub map_objects_mean: f64,
    pub true_objects_mean: f64,
}

impl CompositionTally {
    /// Sample the compositions of one perceived frame (`labels`: its ground-truth instance
    /// labels) with `seed`, its pair probabilities weighed as the sampler process weighs them
    /// (`evidence`), and count them. A frame without patches is skipped.
    pub fn add_frame(
        &mut self,
        out: &PerceptionOutput,
        labels: &[u16],
        seed: u64,
        evidence: &PairEvidence,
    ) -> Result<(), LabError> {
        let n = out.patches.len();
        if n == 0 {
            return Ok(());
        }
        let edges: Vec<[i64; 2]> = out
            .connections
            .iter()
            .map(|e| [i64::from(e.a), i64::from(e.b)])
            .collect();
        let failed = |e: String| LabError::Compositions { seed, message: e };
        let problem =
            CompositionProblem::from_packed_pairs(n, &out.pair_probabilities, &edges, evidence)
                .map_err(|e| failed(e.to_string()))?;
        let config = SamplerConfig {
            seed,
            ..SamplerConfig::default()
        };
        let result = CompositionSampler::sample(&problem, &config, None)
            .map_err(|e| failed(e.to_string()))?;
        let merged = merge_duplicates(&result.compositions);
        let total: f64 = merged.iter().map(|c| c.weight).sum();
        let truth: Vec<u32> = patch_majorities(out, labels)
            .iter()
            .map(|&(label, _, _)| u32::from(label))
            .collect();
        let truth = Composition {
            labels: canonical_labels(&truth),
            weight: 1.0,
        };
        let truth_weight: f64 = merged
            .iter()
            .filter(|c| canonical_labels(&c.labels) == truth.labels)
            .map(|c| c.weight)
            .sum();
        let Some(map) = merged.first() else {
            return Err(failed("the sampler returned no composition".into()));
        };
        self.map_probability.push(map.weight / total);
        self.truth_probability += truth_weight / total;
        if canonical_labels(&map.labels) == truth.labels {
            self.map_is_truth += 1;
        }
        self.distinct += merged.len() as u64;
        self.map_objects += map.hypothesis_count() as u64;
        self.true_objects += truth.hypothesis_count() as u64;
        Ok(())
    }

    pub fn merge(&mut self, other: &CompositionTally) {
        self.map_probability.extend(&other.map_probability);
        self.truth_probability += other.truth_probability;
        self.map_is_truth += other.map_is_truth;
        self.distinct += other.distinct;
        self.map_objects += other.map_objects;
        self.true_objects += other.true_objects;
    }

    pub fn metrics(&self) -> CompositionMetrics {
        let frames = self.map_probability.len();
        let per_frame = |sum: f64| {
            if frames == 0 {
                0.0
            } else {
                sum / frames as f64
            }
        };
        let mut sorted = self.map_probability.clone();
        sorted.sort_by(f64::total_cmp);
        let median = match frames {
            0 => 0.0,
            f if f % 2 == 1 => sorted[f / 2],
            f => 0.5 * (sorted[f / 2 - 1] + sorted[f / 2]),
        };
        CompositionMetrics {
            frames: frames as u32,
            map_probability_mean: per_frame(self.map_probability.iter().sum()),
            map_probability_median: median,
            map_is_truth: per_frame(f64::from(self.map_is_truth)),
            truth_probability_mean: per_frame(self.truth_probability),
            compositions_mean: per_frame(self.distinct as f64),
            map_objects_mean: per_frame(self.map_objects as f64),
            true_objects_mean: per_frame(self.true_objects as f64),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn metrics_of_no_frames_are_zero_and_the_median_is_the_middle() {
        let empty = CompositionTally::default().metrics();
        assert_eq!(empty.frames, 0);
        assert_eq!(empty.map_probability_mean, 0.0);
        let mut tally = CompositionTally {
            map_probability: vec![0.9, 0.2, 0.4],
            truth_probability: 1.2,
            map_is_truth: 2,
            distinct: 30,
            map_objects: 12,
            true_objects: 9,
        };
        let m = tally.metrics();
        assert_eq!(m.frames, 3);
        assert!((m.map_probability_median - 0.4).abs() < 1e-12);
        assert!((m.map_probability_mean - 0.5).abs() < 1e-12);
        assert!((m.map_is_truth - 2.0 / 3.0).abs() < 1e-12);
        assert!((m.truth_probability_mean - 0.4).abs() < 1e-12);
        assert!((m.map_objects_mean - 4.0).abs() < 1e-12);
        assert!((m.true_objects_mean - 3.0).abs() < 1e-12);
        let odd = Composition {
            labels: vec![3, 0, 3, 7],
            weight: 1.0,
        };
        assert_eq!(odd.hypothesis_count(), 3, "the objects a tally counts");
        tally.merge(&CompositionTally {
            map_probability: vec![1.0],
            ..CompositionTally::default()
        });
        assert!((tally.metrics().map_probability_median - 0.65).abs() < 1e-12);
    }
}
