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
}
