//! Fitting the pair model on labelled pair examples (jumble-lab renders the scenes they come
//! from).
//!
//! A pair's target is whether both patches' majority ground-truth labels agree. The possible
//! direct connections and the other pairs feed two separate logistic models; every connection
//! of a frame is an example, the other pairs (most of the n (n - 1) / 2) are subsampled
//! uniformly and reweighted to stand for all of them. The examples of the fit frames fit the
//! logistic weights, those of the calibration frames (held out from the weights) the Platt
//! calibration. Everything is deterministic for the same frames and subsampling seeds.

use jumble_types::belief::pair_index;
use rand::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;
use serde::Serialize;

use crate::PerceptionOutput;
use crate::features::{FEATURE_NAMES, N_FEATURES, pair_features};
use crate::graph::PatchGraph;
use crate::metrics::{brier, expected_calibration_error, roc_auc};
use crate::model::{
    LogisticModel, MODEL_FORMAT, MODEL_VERSION, ModelError, PairModel, TrainingInfo,
    default_interactions, fit_logistic, fit_platt,
};
use crate::truth::patch_majorities;

/// Which part of training a frame's examples go to.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Split {
    /// Fits the logistic weights.
    Fit,
    /// Fits the Platt calibration, and gives the held-out scores.
    Calibration,
}

/// Scores of one model on its held-out calibration examples (after calibration).
#[derive(Clone, Debug, Default, Serialize)]
pub struct HeldOutScores {
    pub pairs: usize,
    pub positives: usize,
    pub auc: Option<f64>,
    pub brier: Option<f64>,
    pub ece: Option<f64>,
}

/// Examples of one model: expanded feature rows, targets and sample weights.
#[derive(Default)]
struct Rows {
    x: Vec<f32>,
    y: Vec<bool>,
    w: Vec<f32>,
}

impl Rows {
    fn push(&mut self, f: &[f32], y: bool, w: f32) {
        self.x.extend_from_slice(f);
        self.y.push(y);
        self.w.push(w);
    }

    /// (examples, positive examples).
    fn counts(&self) -> (u64, u64) {
        (
            self.y.len() as u64,
            self.y.iter().filter(|&&y| y).count() as u64,
        )
    }
}

/// The trained model's feature layout (base features plus their interaction products), with
/// the buffers to compute one pair's row.
struct Layout {
    model: PairModel,
    feats: Vec<f32>,
    expanded: Vec<f32>,
}

impl Layout {
    fn dim(&self) -> usize {
        self.model.dim()
    }

    /// The expanded feature row of pair (a, b).
    fn row(&mut self, graph: &PatchGraph, a: usize, b: usize) -> &[f32] {
        pair_features(graph, a, b, &mut self.feats);
        self.model.expand(&self.feats, &mut self.expanded);
        &self.expanded
    }
}

/// Labelled pair examples for the two models, split into weight fitting and calibration.
pub struct PairExamples {
    layout: Layout,
    /// `[fit, calibration][connected, other]`.
    sets: [[Rows; 2]; 2],
}

impl Default for PairExamples {
    fn default() -> Self {
        let mut model = PairModel::neutral();
        model.interactions = default_interactions();
        let dim = model.dim();
        PairExamples {
            layout: Layout {
                model,
                feats: vec![0.0; N_FEATURES],
                expanded: vec![0.0; dim],
            },
            sets: Default::default(),
        }
    }
}

/// The trained model and its held-out scores.
#[derive(Clone, Debug)]
pub struct PairFit {
    pub model: PairModel,
    pub connected: HeldOutScores,
    pub other: HeldOutScores,
}

impl PairExamples {
    /// Add the pairs of one processed frame with its per-pixel ground-truth `labels`: every
    /// possible direct connection, and at most `other_pairs` other pairs drawn uniformly with
    /// `subsample_seed`.
    pub fn add_frame(
        &mut self,
        graph: &PatchGraph,
        out: &PerceptionOutput,
        labels: &[u16],
        split: Split,
        other_pairs: usize,
        subsample_seed: u64,
    ) {
        let major = patch_majorities(out, labels);
        let same = |a: usize, b: usize| major[a].0 == major[b].0;
        let [connected, other] = &mut self.sets[usize::from(split == Split::Calibration)];
        let n = out.patches.len();
        let mut others = Vec::new();
        for a in 0..n {
            for b in a + 1..n {
                if graph.is_connection(a, b) {
                    connected.push(self.layout.row(graph, a, b), same(a, b), 1.0);
                } else {
                    others.push((a, b));
                }
            }
        }
        // Uniform subsample of the other pairs, reweighted to stand for all of them.
        let keep = other_pairs.min(others.len());
        if keep > 0 {
            let mut rng = Xoshiro256PlusPlus::seed_from_u64(subsample_seed);
            for k in 0..keep {
                let j = rng.random_range(k..others.len());
                others.swap(k, j);
            }
            let w = others.len() as f32 / keep as f32;
            others.truncate(keep);
            others.sort_unstable_by_key(|&(a, b)| pair_index(n, a, b));
            for &(a, b) in &others {
                other.push(self.layout.row(graph, a, b), same(a, b), w);
            }
        }
    }

    /// (pairs, positives) of the fit examples of the connection model, then of the other-pair
    /// model.
    pub fn fit_counts(&self) -> [(u64, u64); 2] {
        [self.sets[0][0].counts(), self.sets[0][1].counts()]
    }

    /// Fit both models with L2 penalty `l2` (per unit of sample weight) and calibrate them;
    /// `training` is recorded in the model file.
    pub fn fit(&self, l2: f64, training: TrainingInfo) -> Result<PairFit, ModelError> {
        let [fit, calibration] = &self.sets;
        let dim = self.layout.dim();
        let connected = fit_calibrated(&fit[0], &calibration[0], dim, l2, "connected")?;
        let other = fit_calibrated(&fit[1], &calibration[1], dim, l2, "other")?;
        Ok(PairFit {
            model: PairModel {
                format: MODEL_FORMAT.into(),
                version: MODEL_VERSION,
                features: FEATURE_NAMES.iter().map(|s| s.to_string()).collect(),
                interactions: self.layout.model.interactions.clone(),
                connected: connected.0,
                other: other.0,
                training,
            },
            connected: connected.1,
            other: other.1,
        })
    }
}

/// A logistic model fitted on `fit`, Platt-calibrated on `calibration`, and its scores there.
fn fit_calibrated(
    fit: &Rows,
    calibration: &Rows,
    dim: usize,
    l2: f64,
    name: &str,
) -> Result<(LogisticModel, HeldOutScores), ModelError> {
    let mut m = fit_logistic(&fit.x, dim, &fit.y, &fit.w, l2)
        .map_err(|e| ModelError::Fit(format!("{name} pairs: {e}")))?;
    let c = calibration;
    let raw: Vec<f32> = (0..c.y.len())
        .map(|r| m.score(&c.x[r * dim..(r + 1) * dim]))
        .collect();
    let (a, b) = fit_platt(&raw, &c.y, &c.w);
    m.platt_a = a;
    m.platt_b = b;
    let scores = held_out(&m, c, dim);
    Ok((m, scores))
}

fn held_out(m: &LogisticModel, rows: &Rows, dim: usize) -> HeldOutScores {
    let p: Vec<f32> = (0..rows.y.len())
        .map(|r| m.probability(&rows.x[r * dim..(r + 1) * dim]))
        .collect();
    HeldOutScores {
        pairs: rows.y.len(),
        positives: rows.y.iter().filter(|&&y| y).count(),
        auc: roc_auc(&p, &rows.y),
        brier: brier(&p, &rows.y),
        ece: expected_calibration_error(&p, &rows.y, 10),
    }
}
