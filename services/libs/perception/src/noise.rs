//! How a depth camera's noise looks on its support plane: the measurement that checks the
//! simulated camera against real frames.
//!
//! A floor or table seen by the camera is a known surface, so the depth of two neighbouring
//! pixels on it differs by the plane's slope plus noise. [`measure_depth_noise`] takes every
//! pair of horizontal and vertical neighbours that are both on the support plane and reports:
//!
//! * the share of pairs with exactly equal depth: a sensor that quantizes disparity (the Kinect
//!   v1 and its kin: 1/8 pixel, so a depth step of about 2.9 mm at 1 m) returns the same depth
//!   for most neighbours on a smooth surface; a sensor with continuous noise never does;
//! * the histogram of |depth step| / z^2 (z the pair's mean depth): quantized depth steps are
//!   multiples of one constant in these units, so the histogram has peaks; continuous noise
//!   gives a smooth decay;
//! * the noise scale sigma / z^2 from the spread of the step residuals (the step minus the
//!   plane's own step along the two rays), robustly (median absolute deviation);
//! * the share of pixels without a return.
//!
//! The pairs are restricted to points on the plane (`SupportPlaneConfig::is_inlier`), so the
//! objects standing on it do not count.

use jumble_types::PointXYZRGB;
use serde::Serialize;

use crate::preprocess::dot;
use crate::support::{SupportPlane, SupportPlaneConfig};

/// Width of one bin of the |step| / z^2 histogram (1 / m).
pub const STEP_BIN: f32 = 0.0005;
/// Bins of the histogram; steps beyond the last bin are counted in it.
pub const STEP_BINS: usize = 16;

/// The depth noise of one frame, measured on its support plane.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct DepthNoise {
    /// Pixels of the frame, and the share of them without a return.
    pub pixels: usize,
    pub missing_share: f64,
    /// Neighbouring pixel pairs with both points on the plane.
    pub plane_pairs: u64,
    /// Share of those pairs with exactly the same depth.
    pub equal_depth_share: f64,
    /// Share of the points on the plane whose depth is a whole number of millimetres (the
    /// OpenNI driver's output unit).
    pub whole_mm_share: f64,
    /// sigma(z) / z^2 of one point's depth, from the step residuals (1 / m).
    pub sigma_per_z2: f64,
    /// Mean depth of the plane pairs (m).
    pub mean_depth: f64,
    /// Share of the pairs per |step| / z^2 bin of [`STEP_BIN`]; the last bin holds the rest.
    pub step_histogram: Vec<f64>,
}

/// The depth noise of an organized `width` x `height` camera-frame cloud on `plane`, or `None`
/// when the cloud is not organized or no neighbouring pair lies on the plane.
pub fn measure_depth_noise(
    points: &[PointXYZRGB],
    width: usize,
    height: usize,
    plane: &SupportPlane,
    cfg: &SupportPlaneConfig,
) -> Option<DepthNoise> {
    if width < 2 || height < 2 || points.len() != width.checked_mul(height)? {
        return None;
    }
    let on_plane: Vec<bool> = points
        .iter()
        .map(|p| p.is_valid() && cfg.is_inlier(plane, p.xyz()))
        .collect();
    let mut histogram = [0u64; STEP_BINS];
    let mut residuals: Vec<f32> = Vec::new();
    let (mut pairs, mut equal, mut depth_sum) = (0u64, 0u64, 0.0f64);
    let mut pair = |a: usize, b: usize| {
        if !(on_plane[a] && on_plane[b]) {
            return;
        }
        let (pa, pb) = (points[a], points[b]);
        let z = 0.5 * (pa.z + pb.z);
        let z2 = z * z;
        let step = pb.z - pa.z;
        pairs += 1;
        depth_sum += f64::from(z);
        if step == 0.0 {
            equal += 1;
        }
        let bin = ((step.abs() / z2) / STEP_BIN) as usize;
        histogram[bin.min(STEP_BINS - 1)] += 1;
        // The plane's own step between the two rays: depth along a ray r (z component 1) is
        // -offset / (n . r).
        let plane_depth =
            |p: PointXYZRGB| -plane.offset / dot(plane.normal, [p.x / p.z, p.y / p.z, 1.0]);
        let expected = plane_depth(pb) - plane_depth(pa);
        if expected.is_finite() {
            residuals.push((step - expected) / z2);
        }
    };
    for v in 0..height {
        for u in 0..width {
            let i = v * width + u;
            if u + 1 < width {
                pair(i, i + 1);
            }
            if v + 1 < height {
                pair(i, i + width);
            }
        }
    }
    if pairs == 0 {
        return None;
    }
    let whole_mm = |z: f32| {
        let mm = f64::from(z) * 1e3;
        (mm - mm.round()).abs() < 1e-3
    };
    let (mut plane_points, mut whole_mm_points) = (0usize, 0usize);
    for (p, _) in points.iter().zip(&on_plane).filter(|(_, on)| **on) {
        plane_points += 1;
        whole_mm_points += usize::from(whole_mm(p.z));
    }
    let missing = points.iter().filter(|p| !p.is_valid()).count();
    Some(DepthNoise {
        pixels: points.len(),
        missing_share: missing as f64 / points.len() as f64,
        plane_pairs: pairs,
        equal_depth_share: equal as f64 / pairs as f64,
        whole_mm_share: whole_mm_points as f64 / plane_points.max(1) as f64,
        // A step residual is the difference of two points' noise: sqrt(2) sigma.
        sigma_per_z2: f64::from(robust_sigma(&mut residuals)) / std::f64::consts::SQRT_2,
        mean_depth: depth_sum / pairs as f64,
        step_histogram: histogram.iter().map(|&n| n as f64 / pairs as f64).collect(),
    })
}

/// 1.4826 x the median absolute deviation from the median: sigma for Gaussian samples, and
/// unmoved by the few steps across a carpet's pile or a plane's edge.
fn robust_sigma(values: &mut [f32]) -> f32 {
    if values.is_empty() {
        return 0.0;
    }
    let median = |v: &mut [f32]| {
        let mid = v.len() / 2;
        *v.select_nth_unstable_by(mid, f32::total_cmp).1
    };
    let m = median(values);
    for v in values.iter_mut() {
        *v = (*v - m).abs();
    }
    1.4826 * median(values)
}

/// Offsets from a depth edge into its near side at which [`EdgeColour`] reads the colour.
pub const EDGE_OFFSETS: usize = 7;
/// A depth edge for [`measure_edge_colour`]: neighbours this much apart in depth (m).
const EDGE_STEP: f32 = 0.04;
/// Pixels of the near side that must be on one surface beyond the edge (the reference for its
/// own colour is read at the last three of them), and of the far side before it.
const EDGE_NEAR_RUN: usize = 10;
const EDGE_FAR_RUN: usize = 3;
/// The near surface within this depth of its edge pixel, the far one of its own (m).
const EDGE_NEAR_DEPTH: f32 = 0.02;
const EDGE_FAR_DEPTH: f32 = 0.03;
/// Edges whose two sides differ by less than this in grey (0-255) say nothing of the colour.
const EDGE_MIN_CONTRAST: f32 = 40.0;

/// Where a camera's colour outline of an object lies against its depth outline, along the
/// image rows and along the columns.
///
/// At each depth edge (neighbours [`EDGE_STEP`] apart, a clean run of surface either side,
/// enough contrast) the grey of the near side's pixels at offsets 0, 1, ... from the edge is
/// read as a fraction from the far side's grey (0) to the near surface's own further in (1).
/// With registered colour and exact depth the fraction is near 1 from offset 0 on (less the
/// colour image's blur). A structured-light or stereo camera, which matches windows along its
/// baseline (the rows), spills the near depth past the object's outline along the rows: the
/// first near-depth pixels there have the far colour, the fraction starts near 0 and rises
/// over the spill's width, while along the columns it does not.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct EdgeColour {
    pub rows: EdgeProfile,
    pub columns: EdgeProfile,
}

/// The mean colour fraction at each offset of the edges found in one direction.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct EdgeProfile {
    pub edges: u32,
    pub fraction: [f64; EDGE_OFFSETS],
}

impl EdgeProfile {
    /// The offset (pixels from the edge, interpolated between the fraction 0 at the edge and
    /// each pixel's at its centre, k + 0.5) where the colour is half-way to the near
    /// surface's: a quarter of a pixel with the colour where the depth is, more by the width of
    /// a spill. `None` without edges or when it never gets there.
    pub fn half_way_px(&self) -> Option<f64> {
        if self.edges == 0 {
            return None;
        }
        let f = &self.fraction;
        if f[0] >= 0.5 {
            return Some(0.25 / f[0]);
        }
        (1..EDGE_OFFSETS).find(|&k| f[k] >= 0.5).map(|k| {
            let (a, b) = (f[k - 1], f[k]);
            (k - 1) as f64 + (0.5 - a) / (b - a) + 0.5
        })
    }
}

fn grey(p: &PointXYZRGB) -> f32 {
    (f32::from(p.rgba[0]) + f32::from(p.rgba[1]) + f32::from(p.rgba[2])) / 3.0
}

/// [`EdgeColour`] of an organized `width` x `height` cloud (`None` when it is not organized).
pub fn measure_edge_colour(
    points: &[PointXYZRGB],
    width: usize,
    height: usize,
) -> Option<EdgeColour> {
    if width < 2 || height < 2 || points.len() != width * height {
        return None;
    }
    let rows = edge_profile(width, height, |line, t| points[line * width + t]);
    let columns = edge_profile(height, width, |line, t| points[t * width + line]);
    Some(EdgeColour { rows, columns })
}

/// The profile over `lines` lines of `len` pixels each, `at(line, t)` the t-th of a line.
fn edge_profile(len: usize, lines: usize, at: impl Fn(usize, usize) -> PointXYZRGB) -> EdgeProfile {
    let mut sum = [0.0f64; EDGE_OFFSETS];
    let mut edges = 0u32;
    let margin = EDGE_NEAR_RUN.max(EDGE_FAR_RUN + 1);
    for line in 0..lines {
        for t in margin..len.saturating_sub(margin + 1) {
            let (a, b) = (at(line, t), at(line, t + 1));
            if !(a.is_valid() && b.is_valid()) || (a.z - b.z).abs() < EDGE_STEP {
                continue;
            }
            // From the edge into the near side (d) and into the far side (-d).
            let (near0, far0, d): (usize, usize, isize) = if a.z < b.z {
                (t, t + 1, -1)
            } else {
                (t + 1, t, 1)
            };
            let step = |from: usize, k: usize, dir: isize| {
                at(line, from.wrapping_add_signed(dir * k as isize))
            };
            let z_near = at(line, near0).z;
            let z_far = at(line, far0).z;
            let near_ok = (0..EDGE_NEAR_RUN).all(|k| {
                let p = step(near0, k, d);
                p.is_valid() && (p.z - z_near).abs() <= EDGE_NEAR_DEPTH
            });
            let far_ok = (0..EDGE_FAR_RUN).all(|k| {
                let p = step(far0, k, -d);
                p.is_valid() && (p.z - z_far).abs() <= EDGE_FAR_DEPTH
            });
            if !(near_ok && far_ok) {
                continue;
            }
            let mean = |ks: std::ops::Range<usize>, from: usize, dir: isize| {
                let n = ks.len() as f32;
                ks.map(|k| grey(&step(from, k, dir))).sum::<f32>() / n
            };
            let g_far = mean(0..EDGE_FAR_RUN, far0, -d);
            let g_near = mean(EDGE_NEAR_RUN - 3..EDGE_NEAR_RUN, near0, d);
            if (g_near - g_far).abs() < EDGE_MIN_CONTRAST {
                continue;
            }
            edges += 1;
            for (k, s) in sum.iter_mut().enumerate() {
                *s += f64::from((grey(&step(near0, k, d)) - g_far) / (g_near - g_far));
            }
        }
    }
    let n = f64::from(edges.max(1));
    EdgeProfile {
        edges,
        fraction: sum.map(|s| s / n),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::support::find_support_plane;
    use rand::{Rng, SeedableRng};
    use rand_distr::StandardNormal;
    use rand_xoshiro::Xoshiro256PlusPlus;

    const W: usize = 160;
    const H: usize = 120;
    const F: f32 = 525.0;

    /// A floor 0.8 m below a camera looking down at 45 degrees, its depth perturbed by `noise`.
    fn floor(mut noise: impl FnMut(f32) -> f32) -> Vec<PointXYZRGB> {
        let (s, c) = std::f32::consts::FRAC_PI_4.sin_cos();
        // Camera frame: y down, z forward; the floor's normal toward the camera.
        let normal = [0.0, -c, -s];
        let offset = 0.8;
        let mut points = Vec::with_capacity(W * H);
        for v in 0..H {
            for u in 0..W {
                let ray = [(u as f32 - 80.0) / F, (v as f32 - 60.0) / F, 1.0];
                let z = -offset / dot(normal, ray);
                if !(z.is_finite() && z > 0.0) {
                    points.push(PointXYZRGB::INVALID);
                    continue;
                }
                let z = noise(z);
                points.push(PointXYZRGB {
                    x: ray[0] * z,
                    y: ray[1] * z,
                    z,
                    rgba: [0; 4],
                });
            }
        }
        points
    }

    fn measure(points: &[PointXYZRGB]) -> DepthNoise {
        let cfg = SupportPlaneConfig::default();
        let plane = find_support_plane(points, &cfg).expect("the floor is found");
        measure_depth_noise(points, W, H, &plane, &cfg).expect("pairs on the floor")
    }

    #[test]
    fn gaussian_noise_is_measured_at_its_scale_and_never_repeats_a_depth() {
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(1);
        let k = 0.002;
        let points = floor(|z| z + k * z * z * rng.sample::<f32, _>(StandardNormal));
        let noise = measure(&points);
        assert!(noise.plane_pairs > 10_000, "{noise:?}");
        assert!(
            (noise.sigma_per_z2 - f64::from(k)).abs() < 0.15 * f64::from(k),
            "{noise:?}"
        );
        assert!(noise.equal_depth_share < 0.01, "{noise:?}");
        assert_eq!(noise.missing_share, 0.0);
    }

    #[test]
    fn quantized_inverse_depth_repeats_depths_and_steps_by_its_quantum() {
        // Inverse depth on a grid of 0.0029 / m: depth steps of 0.0029 z^2.
        let quantum = 0.0029f32;
        let points = floor(|z| 1.0 / ((1.0 / z / quantum).round() * quantum));
        let noise = measure(&points);
        assert!(noise.equal_depth_share > 0.3, "{noise:?}");
        // Every non-zero step is one quantum (the surface is smooth): the bins around
        // 0.0029 (bins 5 and 6) hold all of them.
        let around: f64 = noise.step_histogram[5..=6].iter().sum();
        assert!(
            (around + noise.step_histogram[0] - 1.0).abs() < 1e-9,
            "{:?}",
            noise.step_histogram
        );
    }

    #[test]
    fn a_cloud_that_is_not_organized_or_has_no_plane_pair_gives_nothing() {
        let points = floor(|z| z);
        let cfg = SupportPlaneConfig::default();
        let plane = find_support_plane(&points, &cfg).expect("floor");
        assert!(measure_depth_noise(&points, W + 1, H, &plane, &cfg).is_none());
        let far = SupportPlane {
            offset: 50.0,
            ..plane
        };
        assert!(measure_depth_noise(&points, W, H, &far, &cfg).is_none());
    }

    /// A grey background 1 m away with a bright box 0.8 m away in columns 40..80, rows 30..70;
    /// the box's depth spills `spill` pixels past its left and right outline.
    fn box_on_wall(spill: usize) -> Vec<PointXYZRGB> {
        let (w, h) = (120usize, 100usize);
        let mut points = Vec::with_capacity(w * h);
        for v in 0..h {
            for u in 0..w {
                let on_box = (30..70).contains(&v) && (40..80).contains(&u);
                let spilt = (30..70).contains(&v) && (40 - spill..80 + spill).contains(&u);
                let z = if spilt { 0.8 } else { 1.0 };
                let g = if on_box { 200 } else { 50 };
                let ray = [(u as f32 - 60.0) / F, (v as f32 - 50.0) / F];
                points.push(PointXYZRGB {
                    x: ray[0] * z,
                    y: ray[1] * z,
                    z,
                    rgba: [g, g, g, 255],
                });
            }
        }
        points
    }

    #[test]
    fn a_depth_spill_along_the_rows_moves_the_colour_outline_inward_there_only() {
        let exact = measure_edge_colour(&box_on_wall(0), 120, 100).expect("organized");
        // Both side edges of 40 rows, the top and bottom edges of 40 columns.
        assert_eq!((exact.rows.edges, exact.columns.edges), (80, 80));
        for profile in [&exact.rows, &exact.columns] {
            assert!(
                profile.fraction.iter().all(|&f| (f - 1.0).abs() < 1e-6),
                "{exact:?}"
            );
            assert!(profile.half_way_px().unwrap() < 0.5);
        }
        let spilt = measure_edge_colour(&box_on_wall(2), 120, 100).expect("organized");
        assert_eq!(spilt.rows.fraction[..3], [0.0, 0.0, 1.0]);
        assert!(
            (spilt.rows.half_way_px().unwrap() - 2.0).abs() < 1e-9,
            "{spilt:?}"
        );
        assert!(spilt.columns.half_way_px().unwrap() < 0.5, "{spilt:?}");
        assert!(measure_edge_colour(&box_on_wall(0), 119, 100).is_none());
    }
}
