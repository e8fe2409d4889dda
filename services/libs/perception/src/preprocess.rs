//! Preprocessing: drop invalid returns, crop to the workspace box, remove the support plane.
//!
//! The table height is known in simulation (`table_z`); for replayed real frames it is NaN and
//! the plane is found by RANSAC among the points in (and just below) the workspace, constrained
//! to be roughly horizontal in the world frame so that a large brick face cannot win.

use jumble_types::CameraFrame;
use rand::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;
use serde::{Deserialize, Serialize};

use crate::PerceptionConfig;

/// Where the support plane came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PlaneSource {
    /// The caller's `table_z`.
    Known,
    /// Fitted by RANSAC (table height unknown).
    Ransac,
}

/// The support plane `normal . x + offset = 0` in the world frame, `normal` pointing up.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Plane {
    pub normal: [f32; 3],
    pub offset: f32,
    pub source: PlaneSource,
    /// Points within the inlier distance (RANSAC) or the margin (known plane), of the frame
    /// perceived: with `decimation` on, blocks.
    pub inliers: u32,
}

impl Plane {
    #[inline]
    pub fn height(&self, p: [f32; 3]) -> f32 {
        dot(self.normal, p) + self.offset
    }
}

/// Inclusive pixel rectangle holding every foreground pixel.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Roi {
    pub u0: usize,
    pub u1: usize,
    pub v0: usize,
    pub v1: usize,
}

/// The preprocessed frame (scratch reused across frames).
#[derive(Clone, Debug, Default)]
pub struct Preprocessed {
    pub width: usize,
    pub height: usize,
    /// World-frame point per pixel; meaningful where `foreground` is set.
    pub world: Vec<[f32; 3]>,
    /// The pixel has a return (`PointXYZRGB::is_valid`).
    pub valid: Vec<bool>,
    /// Valid return, inside the workspace, above the support plane.
    pub foreground: Vec<bool>,
    pub n_foreground: usize,
    /// `None` when there is no foreground pixel.
    pub roi: Option<Roi>,
    pub plane: Option<Plane>,
    /// Candidate table points (pixel indices) for RANSAC.
    candidates: Vec<u32>,
}

impl Preprocessed {
    /// Room for a frame of `n` pixels (see `Perception::reserve`).
    pub(crate) fn reserve(&mut self, n: usize) {
        crate::prefault(&mut self.world, n, [0.0; 3]);
        crate::prefault(&mut self.valid, n, false);
        crate::prefault(&mut self.foreground, n, false);
        crate::prefault(&mut self.candidates, n, 0);
    }
}

/// Table points may lie this far below the workspace floor (noise) and still count for RANSAC.
const RANSAC_BELOW_WORKSPACE: f32 = 0.03;
/// RANSAC scores hypotheses on at most this many evenly spaced candidate points.
const RANSAC_SAMPLE: usize = 3000;

/// Classify every pixel of `frame` into `out`: world point, foreground flag, the foreground
/// rectangle, and the support plane that was removed.
pub fn preprocess(cfg: &PerceptionConfig, frame: &CameraFrame<'_>, out: &mut Preprocessed) {
    let (width, height, workspace) = (frame.width, frame.height, &frame.workspace);
    let n = width * height;
    out.width = width;
    out.height = height;
    out.world.resize(n, [0.0; 3]);
    out.foreground.clear();
    out.foreground.resize(n, false);
    out.valid.clear();
    out.valid.extend(frame.points.iter().map(|p| p.is_valid()));
    out.candidates.clear();
    let mut extended = *workspace;
    extended.min[2] -= RANSAC_BELOW_WORKSPACE;
    for (px, p) in frame.points.iter().enumerate() {
        if !out.valid[px] {
            continue;
        }
        let w = frame.world_from_camera.transform_point(p.xyz());
        out.world[px] = w;
        if extended.contains(w) {
            out.candidates.push(px as u32);
        }
    }
    out.plane = if frame.table_z.is_finite() {
        Some(Plane {
            normal: [0.0, 0.0, 1.0],
            offset: -frame.table_z,
            source: PlaneSource::Known,
            inliers: 0,
        })
    } else {
        ransac_plane(cfg, &out.world, &out.candidates)
    };
    let mut inliers = 0u32;
    let mut n_fg = 0usize;
    let (mut u0, mut u1, mut v0, mut v1) = (usize::MAX, 0, usize::MAX, 0);
    for &px in &out.candidates {
        let px = px as usize;
        let w = out.world[px];
        if let Some(pl) = &out.plane
            && pl.height(w) <= cfg.plane_margin
        {
            inliers += 1;
            continue;
        }
        if !workspace.contains(w) {
            continue;
        }
        out.foreground[px] = true;
        n_fg += 1;
        let (u, v) = (px % width, px / width);
        u0 = u0.min(u);
        u1 = u1.max(u);
        v0 = v0.min(v);
        v1 = v1.max(v);
    }
    if let Some(pl) = out.plane.as_mut()
        && pl.source == PlaneSource::Known
    {
        pl.inliers = inliers;
    }
    n_fg -= erode_depth_edges(cfg, frame, &mut out.foreground);
    out.n_foreground = n_fg;
    // After an erosion the rectangle may be a little larger than the foreground: it still
    // holds every foreground pixel, which is what the later stages need.
    out.roi = (n_fg > 0).then_some(Roi { u0, u1, v0, v1 });
}

/// A depth edge for the erosion: neighbours whose depths differ by more than this share of the
/// nearer one (and by more than the surface-continuity limit).
const EROSION_EDGE: f32 = 0.02;

/// Clear the foreground flag of the returns `depth_edge_erosion_px` wide on the near side of
/// every depth edge along the image rows (see [`PerceptionConfig::depth_edge_erosion_px`]);
/// how many foreground pixels it cleared. Only the near surface is eroded, up to where it
/// ends; the depths read are the frame's, so an eroded pixel makes no new edge.
fn erode_depth_edges(cfg: &PerceptionConfig, frame: &CameraFrame<'_>, fg: &mut [bool]) -> usize {
    let k = cfg.depth_edge_erosion_px.round() as usize;
    if k == 0 || frame.width < 2 {
        return 0;
    }
    let mut cleared = 0;
    let rows = frame.points.chunks_exact(frame.width);
    for (row, fg) in rows.zip(fg.chunks_exact_mut(frame.width)) {
        for u in 0..row.len() - 1 {
            let (a, b) = (&row[u], &row[u + 1]);
            if !(a.is_valid() && b.is_valid()) {
                continue;
            }
            let near_z = a.z.min(b.z);
            let limit = cfg.depth_step_limit(near_z);
            if (a.z - b.z).abs() <= limit.max(EROSION_EDGE * near_z) {
                continue;
            }
            // The near side's pixels, from the edge inward.
            let (edge, inward) = if a.z < b.z { (u, -1) } else { (u + 1, 1) };
            for step in 0..k as isize {
                let Some(t) = edge
                    .checked_add_signed(inward * step)
                    .filter(|&t| t < row.len())
                else {
                    break;
                };
                let p = &row[t];
                if !(p.is_valid() && (p.z - near_z).abs() <= limit) {
                    break;
                }
                if fg[t] {
                    fg[t] = false;
                    cleared += 1;
                }
            }
        }
    }
    cleared
}

/// RANSAC for a near-horizontal plane, refined by least squares on its inliers. Deterministic
/// (seeded); `None` when no plane holds enough of the candidates.
fn ransac_plane(cfg: &PerceptionConfig, world: &[[f32; 3]], candidates: &[u32]) -> Option<Plane> {
    if candidates.len() < 3 {
        return None;
    }
    let stride = candidates.len().div_ceil(RANSAC_SAMPLE).max(1);
    let sample: Vec<[f32; 3]> = candidates
        .iter()
        .step_by(stride)
        .map(|&px| world[px as usize])
        .collect();
    let columns = Columns::new(&sample);
    let cos_tilt = cfg.ransac_max_tilt_deg.to_radians().cos();
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(cfg.ransac_seed);
    let mut best: Option<([f32; 3], f32, usize)> = None;
    for _ in 0..cfg.ransac_iterations {
        let i = rng.random_range(0..sample.len());
        let j = rng.random_range(0..sample.len());
        let k = rng.random_range(0..sample.len());
        let (a, b, c) = (sample[i], sample[j], sample[k]);
        let nrm = cross(sub(b, a), sub(c, a));
        let len = norm(nrm);
        if len < 1e-9 {
            continue;
        }
        let mut nrm = scale(nrm, 1.0 / len);
        if nrm[2] < 0.0 {
            nrm = scale(nrm, -1.0);
        }
        if nrm[2] < cos_tilt {
            continue;
        }
        let d = -dot(nrm, a);
        let count = columns.within(nrm, d, cfg.ransac_inlier_distance);
        // Prefer more inliers; among equals the lower plane (the table is under the objects).
        let better = match best {
            None => true,
            Some((_, bd, bc)) => count > bc || (count == bc && d > bd),
        };
        if better {
            best = Some((nrm, d, count));
        }
    }
    let (nrm, d, count) = best?;
    if (count as f32) < cfg.ransac_min_inlier_fraction * sample.len() as f32 || count < 3 {
        return None;
    }
    // Least-squares refinement on the inliers (covariance's smallest eigenvector).
    let inl: Vec<[f32; 3]> = sample
        .iter()
        .copied()
        .filter(|p| (dot(nrm, *p) + d).abs() <= cfg.ransac_inlier_distance)
        .collect();
    let (normal, offset) = fit_plane(&inl).unwrap_or((nrm, d));
    let (normal, offset) = if normal[2] < cos_tilt {
        (nrm, d)
    } else {
        (normal, offset)
    };
    let inliers = candidates
        .iter()
        .filter(|&&px| {
            (dot(normal, world[px as usize]) + offset).abs() <= cfg.ransac_inlier_distance
        })
        .count() as u32;
    Some(Plane {
        normal,
        offset,
        source: PlaneSource::Ransac,
        inliers,
    })
}

/// RANSAC's sample as one column per coordinate, so that scoring a hypothesis runs over
/// contiguous lanes (the compiler vectorises it).
struct Columns {
    x: Vec<f32>,
    y: Vec<f32>,
    z: Vec<f32>,
}

impl Columns {
    fn new(points: &[[f32; 3]]) -> Self {
        Self {
            x: points.iter().map(|p| p[0]).collect(),
            y: points.iter().map(|p| p[1]).collect(),
            z: points.iter().map(|p| p[2]).collect(),
        }
    }

    /// How many points lie within `distance` of the plane `normal . p + offset = 0`: the same
    /// arithmetic, in the same order, as `(dot(normal, p) + offset).abs() <= distance`.
    fn within(&self, normal: [f32; 3], offset: f32, distance: f32) -> usize {
        let mut count = 0u32;
        for ((&x, &y), &z) in self.x.iter().zip(&self.y).zip(&self.z) {
            let h = normal[0] * x + normal[1] * y + normal[2] * z + offset;
            count += u32::from(h.abs() <= distance);
        }
        count as usize
    }
}

/// Least-squares plane through points, normal pointing up (+z).
fn fit_plane(points: &[[f32; 3]]) -> Option<([f32; 3], f32)> {
    if points.len() < 3 {
        return None;
    }
    let m = points.len() as f64;
    let mut c = [0.0f64; 3];
    for p in points {
        for k in 0..3 {
            c[k] += p[k] as f64 / m;
        }
    }
    let mut cov = nalgebra::Matrix3::<f64>::zeros();
    for p in points {
        let d = nalgebra::Vector3::new(p[0] as f64 - c[0], p[1] as f64 - c[1], p[2] as f64 - c[2]);
        cov += d * d.transpose();
    }
    let n = upward_normal(cov)?;
    let c32 = [c[0] as f32, c[1] as f32, c[2] as f32];
    Some((n, -dot(n, c32)))
}

/// The normal of the least-squares plane of a point covariance (its smallest eigenvector),
/// oriented up (+z); `None` when it is not finite. The sampler's patch normals use it too.
pub fn upward_normal(cov: nalgebra::Matrix3<f64>) -> Option<[f32; 3]> {
    let eig = cov.symmetric_eigen();
    let k = eig.eigenvalues.imin();
    let v = eig.eigenvectors.column(k);
    let sign = if v[2] < 0.0 { -1.0 } else { 1.0 };
    let n = [
        (sign * v[0]) as f32,
        (sign * v[1]) as f32,
        (sign * v[2]) as f32,
    ];
    n.iter().all(|x| x.is_finite()).then_some(n)
}

#[inline]
pub(crate) fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
#[inline]
pub(crate) fn sub(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
#[inline]
pub(crate) fn cross(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}
#[inline]
pub(crate) fn norm(a: [f32; 3]) -> f32 {
    dot(a, a).sqrt()
}
#[inline]
pub(crate) fn scale(a: [f32; 3], s: f32) -> [f32; 3] {
    [a[0] * s, a[1] * s, a[2] * s]
}

#[cfg(test)]
mod tests {
    use super::*;
    use jumble_types::{Aabb, PointXYZRGB, Pose};

    fn frame<'a>(
        points: &'a [PointXYZRGB],
        (width, height): (usize, usize),
        world_from_camera: Pose,
        workspace: Aabb,
        table_z: f32,
    ) -> CameraFrame<'a> {
        CameraFrame {
            points,
            width,
            height,
            intrinsics: jumble_types::Intrinsics::KINECT_V1,
            world_from_camera,
            workspace,
            table_z,
        }
    }

    /// A flat table at world z = `table` seen straight down from 0.5 m above it, with a 10 x 10
    /// pixel box of height 2 cm in the middle. Camera frame = world frame rotated 180 deg about x.
    pub(crate) fn table_frame(w: usize, h: usize, table: f32) -> (Vec<PointXYZRGB>, Pose) {
        let pose = Pose::from_rotation_translation(
            [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]],
            [0.0, 0.0, 0.5 + table],
        );
        let mut pts = Vec::with_capacity(w * h);
        for v in 0..h {
            for u in 0..w {
                let on_box =
                    (u as i64 - w as i64 / 2).abs() < 5 && (v as i64 - h as i64 / 2).abs() < 5;
                let z = if on_box { 0.48 } else { 0.5 };
                pts.push(PointXYZRGB {
                    x: (u as f32 - w as f32 / 2.0) * z / 525.0,
                    y: (v as f32 - h as f32 / 2.0) * z / 525.0,
                    z,
                    rgba: [200, 30, 30, 255],
                });
            }
        }
        (pts, pose)
    }

    #[test]
    fn known_and_ransac_planes_remove_the_table() {
        let (pts, pose) = table_frame(60, 40, 0.1);
        let ws = Aabb::new([-1.0, -1.0, 0.1], [1.0, 1.0, 0.3]);
        let cfg = PerceptionConfig::default();
        let mut out = Preprocessed::default();
        preprocess(&cfg, &frame(&pts, (60, 40), pose, ws, 0.1), &mut out);
        assert_eq!(out.n_foreground, 81);
        let mut out2 = Preprocessed::default();
        preprocess(&cfg, &frame(&pts, (60, 40), pose, ws, f32::NAN), &mut out2);
        let plane = out2.plane.expect("a table plane");
        assert_eq!(plane.source, PlaneSource::Ransac);
        assert!(plane.normal[2] > 0.99 && (plane.offset + 0.1).abs() < 1e-3);
        assert_eq!(out2.foreground, out.foreground);
        let roi = out.roi.expect("foreground");
        assert_eq!((roi.u0, roi.u1, roi.v0, roi.v1), (26, 34, 16, 24));
    }

    #[test]
    fn depth_edges_along_the_rows_erode_the_near_side_only() {
        // The 9 x 9 box (columns 26..=34, rows 16..=24) stands 2 cm nearer than the table.
        let (pts, pose) = table_frame(60, 40, 0.1);
        let ws = Aabb::new([-1.0, -1.0, 0.1], [1.0, 1.0, 0.3]);
        let cfg = PerceptionConfig {
            depth_edge_erosion_px: 2.0,
            ..PerceptionConfig::default()
        };
        let mut out = Preprocessed::default();
        preprocess(&cfg, &frame(&pts, (60, 40), pose, ws, 0.1), &mut out);
        // Two columns off each side edge of every row; the top and bottom rows keep the rest.
        assert_eq!(out.n_foreground, 81 - 2 * 2 * 9);
        for v in 16..=24 {
            let kept: Vec<usize> = (0..60).filter(|&u| out.foreground[v * 60 + u]).collect();
            assert_eq!(kept, (28..=32).collect::<Vec<_>>(), "row {v}");
        }
        assert_eq!(
            out.foreground.iter().filter(|&&f| f).count(),
            out.n_foreground
        );
        // Wider than half the box: nothing of it is left, and no rectangle either.
        let cfg = PerceptionConfig {
            depth_edge_erosion_px: 5.0,
            ..cfg
        };
        preprocess(&cfg, &frame(&pts, (60, 40), pose, ws, 0.1), &mut out);
        assert_eq!(out.n_foreground, 0);
        assert!(out.roi.is_none());
    }

    #[test]
    fn all_nan_and_empty_workspace() {
        let cfg = PerceptionConfig::default();
        let pts = vec![PointXYZRGB::INVALID; 12];
        let mut out = Preprocessed::default();
        let ws = Aabb::new([-1.0; 3], [1.0; 3]);
        preprocess(
            &cfg,
            &frame(&pts, (4, 3), Pose::IDENTITY, ws, f32::NAN),
            &mut out,
        );
        assert_eq!(out.n_foreground, 0);
        assert!(out.roi.is_none() && out.plane.is_none());
        let (pts, pose) = table_frame(20, 10, 0.0);
        let far = Aabb::new([5.0; 3], [6.0; 3]);
        preprocess(&cfg, &frame(&pts, (20, 10), pose, far, f32::NAN), &mut out);
        assert_eq!(out.n_foreground, 0);
    }
}
