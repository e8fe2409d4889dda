//! Measuring the perception against ground-truth labels: patch purity, splits and merges, the
//! best segmentation the pair probabilities give, and the pair scores (jumble-lab runs it over
//! held-out simulated scenes for `jumble eval-perception`).
//!
//! Definitions (all pooled over the frames given):
//! * purity: mean over patches of the fraction of its pixels carrying its majority label;
//! * patches per object: mean over objects that are the majority of at least one patch of the
//!   number of such patches;
//! * an object is *counted* when at least `min_patch_pixels` of its pixels are in patches; it is
//!   *split* by a segmentation when its largest segment holds less than 80 % of its segmented
//!   pixels, and *merged* when that segment has more than 20 % pixels of other labels;
//! * the best segmentation is the connected components of the possible direct connections with
//!   P > 0.5; its object precision / recall match segments to counted objects at IoU > 0.5
//!   (a one-to-one matching, since IoU > 0.5 cannot hold for two objects at once);
//! * pair AUC / Brier / ECE (10 equal-width bins) over the possible direct connections
//!   (`pair_auc`, `brier`, `ece`) and over all pairs (`*_all`), with the target "same majority
//!   label".

use std::collections::HashMap;

use serde::Serialize;

use crate::metrics::{
    ReliabilityBin, brier, expected_calibration_error, percentile, reliability, roc_auc,
};
use crate::segment::find;
use crate::truth::patch_majorities;
use crate::{NO_PATCH, PerceptionOutput, StageTimings};

/// Median per-stage timings (ms).
#[derive(Clone, Debug, Default, Serialize)]
pub struct StageMedians {
    pub preprocess_ms: f64,
    pub normals_ms: f64,
    pub segment_ms: f64,
    pub graph_ms: f64,
    pub pairs_ms: f64,
}

/// The metrics of a set of frames.
#[derive(Clone, Debug, Default, Serialize)]
pub struct EvalMetrics {
    pub frames: usize,
    pub patches: usize,
    pub patches_per_frame: f64,
    pub purity: f64,
    /// Fraction of patches with purity >= 0.95.
    pub pure_patches: f64,
    pub patches_per_object: f64,
    pub objects: usize,
    pub patch_objects_split: f64,
    pub patch_objects_merged: f64,
    pub objects_split: f64,
    pub objects_merged: f64,
    pub best_precision: f64,
    pub best_recall: f64,
    pub connection_pairs: usize,
    pub connection_positives: usize,
    pub pair_auc: Option<f64>,
    pub brier: Option<f64>,
    pub ece: Option<f64>,
    /// Reliability diagram of the connection pairs (10 bins).
    pub reliability: Vec<ReliabilityBin>,
    pub all_pairs: usize,
    pub all_positives: usize,
    pub pair_auc_all: Option<f64>,
    pub brier_all: Option<f64>,
    pub ece_all: Option<f64>,
    pub truncated_frames: usize,
    pub ms_p50: f64,
    pub ms_p90: f64,
    pub ms_max: f64,
    pub stage_ms_p50: StageMedians,
}

/// The running evaluation of a set of frames.
#[derive(Clone, Debug, Default)]
pub struct Evaluation {
    frames: usize,
    purity_sum: f64,
    pure: usize,
    patches: usize,
    patches_per_object: Vec<usize>,
    objects: usize,
    patch_split: usize,
    patch_merged: usize,
    best_split: usize,
    best_merged: usize,
    best_segments: usize,
    best_matched: usize,
    conn_p: Vec<f32>,
    conn_y: Vec<bool>,
    all_p: Vec<f32>,
    all_y: Vec<bool>,
    truncated: usize,
    timings: Vec<StageTimings>,
}

impl Evaluation {
    /// Pool the frames of `o` into these.
    pub fn merge(&mut self, o: &Evaluation) {
        self.frames += o.frames;
        self.purity_sum += o.purity_sum;
        self.pure += o.pure;
        self.patches += o.patches;
        self.patches_per_object
            .extend_from_slice(&o.patches_per_object);
        self.objects += o.objects;
        self.patch_split += o.patch_split;
        self.patch_merged += o.patch_merged;
        self.best_split += o.best_split;
        self.best_merged += o.best_merged;
        self.best_segments += o.best_segments;
        self.best_matched += o.best_matched;
        self.conn_p.extend_from_slice(&o.conn_p);
        self.conn_y.extend_from_slice(&o.conn_y);
        self.all_p.extend_from_slice(&o.all_p);
        self.all_y.extend_from_slice(&o.all_y);
        self.truncated += o.truncated;
        self.timings.extend_from_slice(&o.timings);
    }

    /// Score one processed frame against its per-pixel instance `labels`; objects with fewer
    /// than `min_pixels` segmented pixels are not counted.
    pub fn add_frame(&mut self, out: &PerceptionOutput, labels: &[u16], min_pixels: u32) {
        self.frames += 1;
        self.truncated += usize::from(out.truncated);
        self.timings.push(out.timings);
        let n = out.patches.len();
        let major = patch_majorities(out, labels);
        for &(_, maj, total) in &major {
            let purity = maj as f64 / total.max(1) as f64;
            self.purity_sum += purity;
            self.pure += usize::from(purity >= 0.95);
        }
        self.patches += n;
        let mut per_object: HashMap<u16, usize> = HashMap::new();
        for &(l, _, _) in &major {
            if l != 0 {
                *per_object.entry(l).or_default() += 1;
            }
        }
        let mut counts: Vec<usize> = per_object.into_values().collect();
        counts.sort_unstable();
        self.patches_per_object.extend(counts);

        // Label histogram per patch: (patch, label) -> pixels.
        let mut cells: HashMap<(u16, u16), u32> = HashMap::new();
        for (&p, &l) in out.patch_of_pixel.iter().zip(labels) {
            if p != NO_PATCH {
                *cells.entry((p, l)).or_default() += 1;
            }
        }
        let identity: Vec<u32> = (0..n as u32).collect();
        let (ps, pm, _, _, objects) = segmentation_scores(&cells, &identity, n, min_pixels);
        self.patch_split += ps;
        self.patch_merged += pm;
        self.objects += objects;

        // Best segmentation: components over connections with P > 0.5.
        let mut parent: Vec<u32> = (0..n as u32).collect();
        for e in &out.connections {
            if out.pair(e.a as usize, e.b as usize) > 0.5 {
                let (ra, rb) = (find(&mut parent, e.a as u32), find(&mut parent, e.b as u32));
                if ra != rb {
                    parent[ra.max(rb) as usize] = ra.min(rb);
                }
            }
        }
        let segment: Vec<u32> = (0..n as u32).map(|k| find(&mut parent, k)).collect();
        let (bs, bm, segs, matched, _) = segmentation_scores(&cells, &segment, n, min_pixels);
        self.best_split += bs;
        self.best_merged += bm;
        self.best_segments += segs;
        self.best_matched += matched;

        for a in 0..n {
            for b in a + 1..n {
                let p = out.pair(a, b);
                let y = major[a].0 == major[b].0;
                self.all_p.push(p);
                self.all_y.push(y);
            }
        }
        for e in &out.connections {
            let (a, b) = (e.a as usize, e.b as usize);
            self.conn_p.push(out.pair(a, b));
            self.conn_y.push(major[a].0 == major[b].0);
        }
    }

    /// The metrics of the frames so far.
    pub fn metrics(&self) -> EvalMetrics {
        let frames = self.frames.max(1) as f64;
        let stage = |f: fn(&StageTimings) -> f64| {
            let v: Vec<f64> = self.timings.iter().map(f).collect();
            percentile(&v, 0.5).unwrap_or(0.0)
        };
        let totals: Vec<f64> = self.timings.iter().map(|t| t.total_ms).collect();
        let objects = self.objects.max(1) as f64;
        EvalMetrics {
            frames: self.frames,
            patches: self.patches,
            patches_per_frame: self.patches as f64 / frames,
            purity: self.purity_sum / self.patches.max(1) as f64,
            pure_patches: self.pure as f64 / self.patches.max(1) as f64,
            patches_per_object: self.patches_per_object.iter().sum::<usize>() as f64
                / self.patches_per_object.len().max(1) as f64,
            objects: self.objects,
            patch_objects_split: self.patch_split as f64 / objects,
            patch_objects_merged: self.patch_merged as f64 / objects,
            objects_split: self.best_split as f64 / objects,
            objects_merged: self.best_merged as f64 / objects,
            best_precision: self.best_matched as f64 / self.best_segments.max(1) as f64,
            best_recall: self.best_matched as f64 / objects,
            connection_pairs: self.conn_y.len(),
            connection_positives: self.conn_y.iter().filter(|&&y| y).count(),
            pair_auc: roc_auc(&self.conn_p, &self.conn_y),
            brier: brier(&self.conn_p, &self.conn_y),
            ece: expected_calibration_error(&self.conn_p, &self.conn_y, 10),
            reliability: reliability(&self.conn_p, &self.conn_y, 10),
            all_pairs: self.all_y.len(),
            all_positives: self.all_y.iter().filter(|&&y| y).count(),
            pair_auc_all: roc_auc(&self.all_p, &self.all_y),
            brier_all: brier(&self.all_p, &self.all_y),
            ece_all: expected_calibration_error(&self.all_p, &self.all_y, 10),
            truncated_frames: self.truncated,
            ms_p50: percentile(&totals, 0.5).unwrap_or(0.0),
            ms_p90: percentile(&totals, 0.9).unwrap_or(0.0),
            ms_max: percentile(&totals, 1.0).unwrap_or(0.0),
            stage_ms_p50: StageMedians {
                preprocess_ms: stage(|t| t.preprocess_ms),
                normals_ms: stage(|t| t.normals_ms),
                segment_ms: stage(|t| t.segment_ms),
                graph_ms: stage(|t| t.graph_ms),
                pairs_ms: stage(|t| t.pairs_ms),
            },
        }
    }
}

/// Split / merge / matching counts of a segmentation given as `segment_of_patch`, from the
/// (patch, label) pixel counts. Returns (split objects, merged objects, segments, segments
/// matched at IoU > 0.5, counted objects).
fn segmentation_scores(
    cells: &HashMap<(u16, u16), u32>,
    segment_of_patch: &[u32],
    n: usize,
    min_pixels: u32,
) -> (usize, usize, usize, usize, usize) {
    let mut seg_label: HashMap<(u32, u16), u64> = HashMap::new();
    let mut seg_size = vec![0u64; n];
    let mut obj_size: HashMap<u16, u64> = HashMap::new();
    for (&(p, l), &c) in cells {
        let s = segment_of_patch[p as usize];
        *seg_label.entry((s, l)).or_default() += c as u64;
        seg_size[s as usize] += c as u64;
        *obj_size.entry(l).or_default() += c as u64;
    }
    // Largest segment of each object.
    let mut best_of: HashMap<u16, (u64, u32)> = HashMap::new();
    let mut entries: Vec<(&(u32, u16), &u64)> = seg_label.iter().collect();
    entries.sort_unstable();
    for &(&(s, l), &c) in &entries {
        let e = best_of.entry(l).or_insert((0, s));
        if c > e.0 {
            *e = (c, s);
        }
    }
    let (mut split, mut merged, mut counted) = (0, 0, 0);
    for (&l, &size) in &obj_size {
        if l == 0 || size < min_pixels as u64 {
            continue;
        }
        counted += 1;
        let (c, s) = best_of[&l];
        if (c as f64) < 0.8 * size as f64 {
            split += 1;
        }
        if (c as f64) < 0.8 * seg_size[s as usize] as f64 {
            merged += 1;
        }
    }
    let segments = (0..n)
        .filter(|&s| segment_of_patch[s] as usize == s && seg_size[s] > 0)
        .count();
    let mut matched = 0;
    for &(&(s, l), &c) in &entries {
        if l == 0 || obj_size[&l] < min_pixels as u64 {
            continue;
        }
        let union = seg_size[s as usize] + obj_size[&l] - c;
        if c as f64 > 0.5 * union as f64 {
            matched += 1;
        }
    }
    (split, merged, segments, matched, counted)
}
