//! Patch-pair features, in the spirit of Richtsfeld et al. (2014): colour (histogram similarity,
//! mean colour, chromaticity, intensity), size, geometry (normal angle, coplanarity, convexity
//! of the junction, distances, extent of the union) and, for pairs that touch in the image,
//! statistics along the common border (depth step mean and spread, occlusion, colour, normals
//! and curvature across it). Every feature is O(1) per pair from the patch graph, so all
//! n (n - 1) / 2 pairs are cheap. Lengths are in centimetres to keep the numbers O(1).

use crate::graph::{
    COMMON_OCCLUDER, CONNECTION, HIST_BINS, NEIGHBOUR_3D, PatchGraph, PatchSummary, TOUCHING,
};
use crate::preprocess::{dot, norm, sub};
use crate::segment::chroma;

/// Feature names, in vector order (stored in the model file and checked on load).
pub const FEATURE_NAMES: [&str; 30] = [
    "touching",
    "common_occluder",
    "neighbour_3d",
    "log_border_pairs",
    "border_relative",
    "hist_similarity",
    "rgb_distance",
    "chroma_distance",
    "intensity_log_ratio",
    "size_log_ratio",
    "log_size_min",
    "normal_dot",
    "coplanarity_cm",
    "centroid_distance_cm",
    "bbox_gap_cm",
    "union_extent_cm",
    "convexity",
    "height_difference_cm",
    "border_step_mean_cm",
    "border_step_std_cm",
    "border_occlusion",
    "border_colour",
    "border_normal_dot",
    "border_curvature",
    "min_distance_cm",
    "border_bridged",
    "max_plane_curvature",
    "both_up",
    "union_fill",
    "union_flatness",
];

pub const N_FEATURES: usize = FEATURE_NAMES.len();

/// Write the features of pair (a, b), a != b, into `out` (length [`N_FEATURES`]).
pub fn pair_features(g: &PatchGraph, a: usize, b: usize, out: &mut [f32]) {
    let (pa, pb) = (&g.patches[a], &g.patches[b]);
    let flags = g.pair_flags(a, b);
    let flag = |f: u8| if flags & f != 0 { 1.0 } else { 0.0 };

    let mut bc = 0.0f32;
    for k in 0..HIST_BINS {
        bc += (pa.hist[k] * pb.hist[k]).sqrt();
    }
    let rgb_distance = norm(sub(pa.mean_rgb, pb.mean_rgb));
    let (ca, cb) = (chroma(pa.mean_rgb), chroma(pb.mean_rgb));
    let chroma_distance = ((ca[0] - cb[0]).powi(2) + (ca[1] - cb[1]).powi(2)).sqrt();
    let ia = pa.mean_rgb.iter().sum::<f32>().max(0.01);
    let ib = pb.mean_rgb.iter().sum::<f32>().max(0.01);
    let (small, large) = (
        pa.count.min(pb.count).max(1) as f32,
        pa.count.max(pb.count).max(1) as f32,
    );
    let d = sub(pb.centroid, pa.centroid);
    let dist = norm(d);
    let coplanarity = 0.5 * (dot(d, pa.normal).abs() + dot(d, pb.normal).abs());
    let mut gap2 = 0.0f32;
    let mut union2 = 0.0f32;
    for k in 0..3 {
        let gk = (pa.bbox_min[k] - pb.bbox_max[k])
            .max(pb.bbox_min[k] - pa.bbox_max[k])
            .max(0.0);
        gap2 += gk * gk;
        let uk = pa.bbox_max[k].max(pb.bbox_max[k]) - pa.bbox_min[k].min(pb.bbox_min[k]);
        union2 += uk * uk;
    }
    let gap = gap2.sqrt();
    // LCCP's convexity criterion: (n_a - n_b) . (c_a - c_b) > 0 for a convex junction.
    let convexity = if dist > 1e-6 {
        -dot(sub(pa.normal, pb.normal), d) / dist
    } else {
        0.0
    };

    out[0] = flag(TOUCHING);
    out[1] = flag(COMMON_OCCLUDER);
    out[2] = flag(NEIGHBOUR_3D);
    out[5] = bc;
    out[6] = rgb_distance;
    out[7] = chroma_distance;
    out[8] = (ia / ib).ln().abs();
    out[9] = (small / large).ln();
    // Pixel counts at the reference focal length (see `GraphInput::pixel_scale`).
    let s = g.pixel_scale;
    out[10] = (small / (s * s)).ln();
    out[11] = dot(pa.normal, pb.normal);
    out[12] = 100.0 * coplanarity;
    out[13] = 100.0 * dist;
    out[14] = 100.0 * gap;
    out[15] = 100.0 * union2.sqrt();
    out[16] = convexity;
    out[17] = 100.0 * (pa.centroid[2] - pb.centroid[2]).abs();
    out[26] = pa.plane_curvature.max(pb.plane_curvature);
    out[27] = pa.normal[2].max(0.0) * pb.normal[2].max(0.0);
    // Shape of the union, for connections only (one 3x3 eigen-decomposition per pair): how well
    // the two patches fill the rectangle their joint point spread spans (fused compound parts
    // are flush and aligned, chance contacts rarely are), and how flat the union is.
    if flags & CONNECTION != 0 {
        let (fill, flatness) = union_shape(pa, pb);
        out[28] = fill;
        out[29] = flatness;
    } else {
        out[28] = 0.0;
        out[29] = 0.0;
    }
    match g.adjacency_of(a, b) {
        Some(e) => {
            let m = e.pairs.max(1) as f32;
            out[3] = (1.0 + e.pairs as f32 / s).ln();
            out[4] = e.pairs as f32 / small.sqrt();
            out[18] = 100.0 * e.mean_step().abs();
            out[19] = 100.0 * e.step_std();
            out[20] = (e.a_front + e.b_front) as f32 / m;
            out[21] = e.colour_sum / m;
            out[22] = if e.normal_pairs > 0 {
                e.normal_sum / e.normal_pairs as f32
            } else {
                1.0
            };
            out[23] = e.curvature_sum / m;
            out[24] = 100.0 * e.min_distance.min(1.0);
            out[25] = e.bridged as f32 / m;
        }
        None => {
            out[3] = 0.0;
            out[4] = 0.0;
            out[18] = 0.0;
            out[19] = 0.0;
            out[20] = 0.0;
            out[21] = 0.0;
            out[22] = 0.0;
            out[23] = 0.0;
            out[24] = 100.0 * gap;
            out[25] = 0.0;
        }
    }
}

/// (area / area of the rectangle spanned by the two largest principal axes, smallest
/// eigenvalue / trace) of the union of two patches' points. A uniform rectangle of sides L, W
/// has variances L^2 / 12 and W^2 / 12, so its area is 12 sqrt(l1 l2).
fn union_shape(pa: &PatchSummary, pb: &PatchSummary) -> (f32, f32) {
    let s: [f64; 10] = std::array::from_fn(|k| pa.moments[k] + pb.moments[k]);
    let m = s[0];
    if m < 3.0 {
        return (0.0, 0.0);
    }
    let (_, cov) = crate::graph::moments_covariance(&s, m);
    let mut l: Vec<f64> = cov
        .symmetric_eigenvalues()
        .iter()
        .map(|&v| v.max(0.0))
        .collect();
    l.sort_by(f64::total_cmp);
    let rect = 12.0 * (l[1] * l[2]).sqrt();
    let total = l[0] + l[1] + l[2];
    let fill = if rect > 1e-12 {
        ((pa.area + pb.area) as f64 / rect).min(2.0)
    } else {
        0.0
    };
    let flat = if total > 0.0 { l[0] / total } else { 0.0 };
    (fill as f32, flat as f32)
}
