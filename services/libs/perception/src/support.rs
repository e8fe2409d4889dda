//! The dominant support plane of a camera-frame cloud, and the world it implies, for frames that
//! come without a calibration (real recordings).
//!
//! [`find_support_plane`] runs RANSAC on the valid points (seeded, with an iteration cap, so a
//! frame always gives the same plane) and refines the best plane by least squares on its
//! inliers. Depth noise of Kinect-class cameras grows with the square of the distance
//! (Khoshelham and Elberink 2012: sigma ~ 1.4 mm at 1 m), so a point is an inlier within
//! `inlier_distance + depth_noise * z^2` of the plane. Only planes the camera looks down on, or
//! at most level with, can win: a plane whose camera-facing normal points down in the image
//! (a ceiling, the underside of a shelf) is not a support.
//!
//! [`calibrate_from_plane`] turns that plane into the calibration a sidecar holds: "up" is the
//! normal toward the camera, the world origin is on the plane below the centre of the inliers,
//! world x is the camera's x (image right) laid onto the plane, the table height is 0, and the
//! workspace is the box above the inliers' extent up to a configured height.

use jumble_types::{Aabb, PointXYZRGB, Pose};
use rand::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;
use serde::{Deserialize, Serialize};

use crate::preprocess::{cross, dot, norm, scale, sub, upward_normal};

/// RANSAC scores its hypotheses on at most this many evenly spaced valid points.
const SCORE_SAMPLE: usize = 4000;
/// A support plane holds at least this many points: fewer on one plane is a chance alignment
/// (any three points are coplanar), not a surface.
pub const MIN_INLIERS: usize = 100;
/// Least-squares refinements after RANSAC (each re-selects the inliers of the refined plane).
const REFINEMENTS: usize = 2;

/// Settings of the support-plane search and of the world built on it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SupportPlaneConfig {
    /// Seed of the RANSAC sampler.
    pub seed: u64,
    /// RANSAC hypotheses (three points each).
    pub iterations: u32,
    /// Inlier distance for a point at the camera (m): the unevenness of the surface.
    pub inlier_distance: f32,
    /// Inlier distance added per squared metre of depth (m / m^2): three sigma of Kinect-class
    /// depth noise.
    pub depth_noise: f32,
    /// The plane must hold at least this share of the valid points.
    pub min_inlier_fraction: f32,
    /// Height of the workspace box above the plane (m).
    pub workspace_height: f32,
}

impl Default for SupportPlaneConfig {
    fn default() -> Self {
        SupportPlaneConfig {
            seed: 0x5ca1_ab1e,
            iterations: 300,
            inlier_distance: 0.01,
            depth_noise: 0.0043,
            min_inlier_fraction: 0.1,
            workspace_height: 0.30,
        }
    }
}

impl SupportPlaneConfig {
    /// Every setting finite and in range; the message names the setting.
    pub fn validate(&self) -> Result<(), String> {
        let positive = [
            ("inlier_distance", self.inlier_distance),
            ("workspace_height", self.workspace_height),
        ];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!(
                    "{name} must be a positive number of metres, got {v}"
                ));
            }
        }
        if !(self.depth_noise.is_finite() && self.depth_noise >= 0.0) {
            return Err(format!(
                "depth_noise must be finite and >= 0, got {}",
                self.depth_noise
            ));
        }
        if !(self.min_inlier_fraction > 0.0 && self.min_inlier_fraction <= 1.0) {
            return Err(format!(
                "min_inlier_fraction must be in (0, 1], got {}",
                self.min_inlier_fraction
            ));
        }
        if self.iterations == 0 {
            return Err("iterations must be at least 1".to_string());
        }
        Ok(())
    }

    /// Whether camera-frame point `p` is on `plane` within the inlier distance at its depth.
    pub fn is_inlier(&self, plane: &SupportPlane, p: [f32; 3]) -> bool {
        self.inlier((plane.normal, plane.offset), p)
    }

    fn inlier(&self, plane: ([f32; 3], f32), p: [f32; 3]) -> bool {
        (dot(plane.0, p) + plane.1).abs() <= self.inlier_distance + self.depth_noise * p[2] * p[2]
    }
}

/// The plane `normal . p + offset = 0` in the camera frame, `normal` a unit vector toward the
/// camera, so `offset` is the camera's height above the plane.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SupportPlane {
    pub normal: [f32; 3],
    pub offset: f32,
    /// Valid points within the inlier distance.
    pub inliers: u32,
    /// Valid points of the cloud.
    pub valid_points: u32,
}

impl SupportPlane {
    /// Share of the valid points on the plane.
    pub fn inlier_fraction(&self) -> f64 {
        f64::from(self.inliers) / f64::from(self.valid_points.max(1))
    }

    /// Angle of the optical axis below the plane's horizon (degrees): 0 looking level with the
    /// plane, 90 looking straight down on it.
    pub fn camera_tilt_deg(&self) -> f32 {
        (-self.normal[2]).clamp(-1.0, 1.0).asin().to_degrees()
    }
}

/// The world a support plane implies (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SupportCalibration {
    pub plane: SupportPlane,
    /// z up along the plane normal, origin on the plane below the inliers' centre.
    pub world_from_camera: Pose,
    /// Above the inliers' extent, from the plane up to the configured height.
    pub workspace: Aabb,
    /// Always 0: the plane is the world's z = 0.
    pub table_z: f32,
}

/// The dominant support plane of `points` (camera frame; invalid returns skipped), or `None`
/// when no plane holds `min_inlier_fraction` of the valid points and [`MIN_INLIERS`].
pub fn find_support_plane(
    points: &[PointXYZRGB],
    cfg: &SupportPlaneConfig,
) -> Option<SupportPlane> {
    let valid: Vec<[f32; 3]> = points
        .iter()
        .filter(|p| p.is_valid())
        .map(PointXYZRGB::xyz)
        .collect();
    if valid.len() < 3 {
        return None;
    }
    let stride = valid.len().div_ceil(SCORE_SAMPLE).max(1);
    let sample: Vec<[f32; 3]> = valid.iter().step_by(stride).copied().collect();
    let mut plane = ransac(&sample, cfg)?;
    for _ in 0..REFINEMENTS {
        let inliers = valid.iter().copied().filter(|&p| cfg.inlier(plane, p));
        match least_squares(inliers) {
            Some(refined) => plane = refined,
            None => break,
        }
    }
    let inliers = valid.iter().filter(|&&p| cfg.inlier(plane, p)).count();
    if inliers < MIN_INLIERS || (inliers as f32) < cfg.min_inlier_fraction * valid.len() as f32 {
        return None;
    }
    Some(SupportPlane {
        normal: plane.0,
        offset: plane.1,
        inliers: inliers as u32,
        valid_points: valid.len() as u32,
    })
}

/// The calibration of [`find_support_plane`]'s plane, or `None` when there is no plane.
pub fn calibrate_from_plane(
    points: &[PointXYZRGB],
    cfg: &SupportPlaneConfig,
) -> Option<SupportCalibration> {
    let plane = find_support_plane(points, cfg)?;
    let (n, d) = (plane.normal, plane.offset);
    let inliers: Vec<[f32; 3]> = points
        .iter()
        .filter(|p| p.is_valid())
        .map(PointXYZRGB::xyz)
        .filter(|&p| cfg.inlier((n, d), p))
        .collect();
    let count = inliers.len().max(1) as f64;
    let mut mean = [0.0f64; 3];
    for p in &inliers {
        for k in 0..3 {
            mean[k] += f64::from(p[k]) / count;
        }
    }
    let mean = mean.map(|v| v as f32);
    let origin = sub(mean, scale(n, dot(n, mean) + d));
    // World x: image right laid onto the plane (the optical axis when the camera is rolled a
    // quarter turn against the plane).
    let x = [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
        .into_iter()
        .map(|axis| sub(axis, scale(n, dot(n, axis))))
        .find(|v| norm(*v) > 0.1)?;
    let x = scale(x, 1.0 / norm(x));
    let y = cross(n, x);
    let rotation = [x, y, n];
    let world_from_camera = Pose::from_rotation_translation(rotation, {
        let r = [dot(x, origin), dot(y, origin), dot(n, origin)];
        [-r[0], -r[1], -r[2]]
    });
    let (mut lo, mut hi) = ([f32::MAX; 2], [f32::MIN; 2]);
    for p in &inliers {
        let w = world_from_camera.transform_point(*p);
        for k in 0..2 {
            lo[k] = lo[k].min(w[k]);
            hi[k] = hi[k].max(w[k]);
        }
    }
    let workspace = Aabb::new([lo[0], lo[1], 0.0], [hi[0], hi[1], cfg.workspace_height]);
    workspace.is_valid().then_some(SupportCalibration {
        plane,
        world_from_camera,
        workspace,
        table_z: 0.0,
    })
}

/// The plane of most sample inliers among `iterations` three-point hypotheses, normal toward
/// the camera and not pointing down in the image.
fn ransac(sample: &[[f32; 3]], cfg: &SupportPlaneConfig) -> Option<([f32; 3], f32)> {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(cfg.seed);
    let mut best: Option<(([f32; 3], f32), usize)> = None;
    for _ in 0..cfg.iterations {
        let [a, b, c] = [(); 3].map(|_| sample[rng.random_range(0..sample.len())]);
        let Some(plane) = facing_camera(cross(sub(b, a), sub(c, a)), a) else {
            continue;
        };
        let count = sample.iter().filter(|&&p| cfg.inlier(plane, p)).count();
        if best.is_none_or(|(_, most)| count > most) {
            best = Some((plane, count));
        }
    }
    best.map(|(plane, _)| plane)
}

/// The plane through `at` with normal direction `normal`, oriented toward the camera (the
/// origin); `None` for a degenerate normal, a plane through the camera, or one whose
/// camera-facing normal points down in the image (+y).
fn facing_camera(normal: [f32; 3], at: [f32; 3]) -> Option<([f32; 3], f32)> {
    let len = norm(normal);
    if len.is_nan() || len <= 1e-9 {
        return None;
    }
    let mut n = scale(normal, 1.0 / len);
    let mut d = -dot(n, at);
    if d < 0.0 {
        n = scale(n, -1.0);
        d = -d;
    }
    (d > 1e-3 && n[1] <= 0.0).then_some((n, d))
}

/// The least-squares plane of `points` (its covariance's smallest eigenvector), oriented as
/// [`facing_camera`] does.
fn least_squares(points: impl Iterator<Item = [f32; 3]> + Clone) -> Option<([f32; 3], f32)> {
    let (mut count, mut sum) = (0usize, [0.0f64; 3]);
    for p in points.clone() {
        count += 1;
        for k in 0..3 {
            sum[k] += f64::from(p[k]);
        }
    }
    if count < 3 {
        return None;
    }
    let c = sum.map(|s| s / count as f64);
    let mut cov = nalgebra::Matrix3::<f64>::zeros();
    for p in points {
        let v = nalgebra::Vector3::new(
            f64::from(p[0]) - c[0],
            f64::from(p[1]) - c[1],
            f64::from(p[2]) - c[2],
        );
        cov += v * v.transpose();
    }
    let n = upward_normal(cov)?;
    facing_camera(n, c.map(|v| v as f32))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A floor 1.2 m below a camera pitched `tilt_deg` down, with a 0.3 m box on it, seen as an
    /// organized 160 x 120 cloud (Kinect-like focal length, a little depth noise).
    fn floor_and_box(tilt_deg: f32) -> (Vec<PointXYZRGB>, Pose) {
        let (w, h, f) = (160usize, 120usize, 130.0f32);
        let t = tilt_deg.to_radians();
        // Camera axes in a z-up world: x right, y down-and-forward, z forward-and-down.
        let (s, c) = (t.sin(), t.cos());
        let world_from_camera = Pose::from_rotation_translation(
            [[1.0, 0.0, 0.0], [0.0, -s, c], [0.0, -c, -s]],
            [0.0, 0.0, 1.2],
        );
        let camera_from_world = world_from_camera.inverse();
        let eye = world_from_camera.translation();
        let box_min = [-0.15, 1.0, 0.0];
        let box_max = [0.15, 1.3, 0.3];
        let mut pts = Vec::with_capacity(w * h);
        let mut noise = Xoshiro256PlusPlus::seed_from_u64(3);
        for v in 0..h {
            for u in 0..w {
                let ray_c = [(u as f32 - 80.0) / f, (v as f32 - 60.0) / f, 1.0];
                let ray = world_from_camera.transform_vector(ray_c);
                let floor = (ray[2] < 0.0).then(|| -eye[2] / ray[2]);
                let hit_box = slab(eye, ray, box_min, box_max);
                let Some(t) = [floor, hit_box].into_iter().flatten().reduce(f32::min) else {
                    pts.push(PointXYZRGB::INVALID);
                    continue;
                };
                let hit = [
                    eye[0] + t * ray[0],
                    eye[1] + t * ray[1],
                    eye[2] + t * ray[2],
                ];
                let mut p = camera_from_world.transform_point(hit);
                p[2] += noise.random_range(-0.002..0.002);
                if p[2] > 4.0 {
                    pts.push(PointXYZRGB::INVALID);
                    continue;
                }
                pts.push(PointXYZRGB {
                    x: p[0],
                    y: p[1],
                    z: p[2],
                    rgba: [90, 90, 90, 255],
                });
            }
        }
        (pts, world_from_camera)
    }

    /// Entry distance of a ray into an axis-aligned box.
    fn slab(o: [f32; 3], d: [f32; 3], lo: [f32; 3], hi: [f32; 3]) -> Option<f32> {
        let (mut t0, mut t1) = (0.0f32, f32::MAX);
        for k in 0..3 {
            let (a, b) = ((lo[k] - o[k]) / d[k], (hi[k] - o[k]) / d[k]);
            t0 = t0.max(a.min(b));
            t1 = t1.min(a.max(b));
        }
        (t0 <= t1).then_some(t0)
    }

    #[test]
    fn the_floor_under_a_box_is_found_with_the_camera_tilt_and_height() {
        let cfg = SupportPlaneConfig::default();
        for tilt in [25.0f32, 45.0, 70.0] {
            let (pts, truth) = floor_and_box(tilt);
            let plane = find_support_plane(&pts, &cfg).expect("a floor");
            // The floor's normal in the camera frame is world +z seen from the camera.
            let up = truth.inverse().transform_vector([0.0, 0.0, 1.0]);
            assert!(
                dot(plane.normal, up) > 0.9995,
                "{tilt}: {plane:?} vs {up:?}"
            );
            assert!((plane.offset - 1.2).abs() < 0.01, "{tilt}: {plane:?}");
            assert!(
                (plane.camera_tilt_deg() - tilt).abs() < 1.0,
                "{tilt}: {plane:?}"
            );
            // The box's faces are not on the floor.
            assert!(plane.inlier_fraction() < 0.99, "{plane:?}");
            assert!(plane.inlier_fraction() > 0.6, "{plane:?}");
        }
    }

    #[test]
    fn the_calibration_puts_the_floor_at_z_0_and_the_box_above_it() {
        let cfg = SupportPlaneConfig::default();
        let (pts, _) = floor_and_box(40.0);
        let cal = calibrate_from_plane(&pts, &cfg).expect("a calibration");
        assert!(cal.world_from_camera.is_rigid(1e-4));
        // The camera is 1.2 m above the floor.
        let eye = cal.world_from_camera.translation();
        assert!((eye[2] - 1.2).abs() < 0.01, "{eye:?}");
        let heights: Vec<f32> = pts
            .iter()
            .filter(|p| p.is_valid())
            .map(|p| cal.world_from_camera.transform_point(p.xyz())[2])
            .collect();
        let top = heights.iter().copied().fold(f32::MIN, f32::max);
        assert!((top - 0.3).abs() < 0.02, "box top at {top}");
        assert!(
            heights.iter().all(|&z| z > -0.02),
            "nothing under the floor"
        );
        assert_eq!(cal.table_z, 0.0);
        assert_eq!((cal.workspace.min[2], cal.workspace.max[2]), (0.0, 0.30));
        // The box stands inside the workspace's footprint; world x is image right.
        let centre = cal
            .world_from_camera
            .transform_point(pts[60 * 160 + 80].xyz());
        assert!(
            cal.workspace.contains([centre[0], centre[1], 0.1]),
            "{cal:?}"
        );
        let right = cal.world_from_camera.transform_vector([1.0, 0.0, 0.0]);
        assert!(right[0] > 0.999, "{right:?}");
    }

    #[test]
    fn no_plane_in_too_few_or_scattered_points() {
        let cfg = SupportPlaneConfig::default();
        assert!(find_support_plane(&[PointXYZRGB::INVALID; 10], &cfg).is_none());
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(1);
        let scattered: Vec<PointXYZRGB> = (0..3000)
            .map(|_| PointXYZRGB {
                x: rng.random_range(-1.0..1.0),
                y: rng.random_range(-1.0..1.0),
                z: rng.random_range(0.5..3.0),
                rgba: [0; 4],
            })
            .collect();
        assert!(find_support_plane(&scattered, &cfg).is_none());
        assert!(calibrate_from_plane(&scattered, &cfg).is_none());
    }

    #[test]
    fn bad_settings_are_named() {
        let bad = SupportPlaneConfig {
            workspace_height: -1.0,
            ..SupportPlaneConfig::default()
        };
        let e = bad.validate().unwrap_err();
        assert!(e.contains("workspace_height"), "{e}");
        SupportPlaneConfig::default().validate().unwrap();
    }
}
