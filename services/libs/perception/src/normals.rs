//! Per-pixel normals and curvature on the organized cloud.
//!
//! Method: PCL's "average 3D gradient" normals computed with box filters. For each pixel the
//! horizontal and vertical 3D differences to the next pixel are kept when both pixels are
//! foreground and the depth step is within the surface-continuity limit; a (2r+1)^2 box filter
//! (separable running sums) averages them, and the normal is the cross product of the two mean
//! gradients. Why this and not k-NN PCA: the organized grid already gives the neighbourhood, the
//! box filter costs O(1) per pixel whatever the window size (a 7x7 window costs the same as
//! 3x3), it needs no eigen-decomposition per pixel, and dropping differences across depth steps
//! keeps the averages from mixing surfaces at occlusion boundaries. The mean of telescoping
//! differences over a row is (end - start) / length, so the effective baseline is the window
//! width and the Kinect's axial noise is averaged down by about sqrt(window) * window.
//!
//! Curvature is the mean of (1 - n . n_q) over the four pixels q at distance r on the same
//! surface: zero on a plane, large on creases and noisy edges (region seeds avoid it).

use jumble_types::PointXYZRGB;

use crate::PerceptionConfig;
use crate::preprocess::{Preprocessed, Roi, cross, dot, norm};

/// Normals (camera frame, facing the camera) and curvature over the foreground rectangle.
#[derive(Clone, Debug, Default)]
pub struct NormalScratch {
    pub roi: Roi,
    /// Row length of the ROI arrays.
    pub rw: usize,
    pub rh: usize,
    pub normal: Vec<[f32; 3]>,
    /// A normal was estimated (enough valid differences in the window).
    pub valid: Vec<bool>,
    pub curvature: Vec<f32>,
    grad: Vec<[f32; 8]>,
    tmp: Vec<[f32; 8]>,
}

impl NormalScratch {
    /// ROI index of full-image pixel (u, v), which must lie inside the ROI.
    #[inline]
    pub fn index(&self, u: usize, v: usize) -> usize {
        (v - self.roi.v0) * self.rw + (u - self.roi.u0)
    }
}

/// Fewer valid differences than this along either axis of the window: no normal.
const MIN_DIFFERENCES: f32 = 3.0;

/// Normals and curvature of the foreground pixels of `pre` (none without a foreground).
pub fn compute(
    cfg: &PerceptionConfig,
    points: &[PointXYZRGB],
    pre: &Preprocessed,
    out: &mut NormalScratch,
) {
    let Some(roi) = pre.roi else {
        out.rw = 0;
        out.rh = 0;
        out.normal.clear();
        out.valid.clear();
        out.curvature.clear();
        return;
    };
    out.reset(roi);
    out.gradients(cfg, points, pre);
    let (rw, rh, r) = (out.rw, out.rh, cfg.normal_radius as usize);
    box_filter_rows(&out.grad, &mut out.tmp, rw, rh, r);
    box_filter_cols(&out.tmp, &mut out.grad, rw, rh, r);
    out.normals_from_gradients(points, pre);
    out.curvature(cfg, points, pre.width);
}

impl NormalScratch {
    /// Room for a rectangle of `n` pixels (see `Perception::reserve`).
    pub(crate) fn reserve(&mut self, n: usize) {
        crate::prefault(&mut self.grad, n, [0.0; 8]);
        crate::prefault(&mut self.tmp, n, [0.0; 8]);
        crate::prefault(&mut self.normal, n, [0.0; 3]);
        crate::prefault(&mut self.valid, n, false);
        crate::prefault(&mut self.curvature, n, 0.0);
    }

    /// Size every array to the rectangle `roi`, no normal anywhere yet.
    fn reset(&mut self, roi: Roi) {
        let rw = roi.u1 - roi.u0 + 1;
        let rh = roi.v1 - roi.v0 + 1;
        let n = rw * rh;
        self.roi = roi;
        self.rw = rw;
        self.rh = rh;
        self.grad.clear();
        self.grad.resize(n, [0.0; 8]);
        self.tmp.clear();
        self.tmp.resize(n, [0.0; 8]);
        self.normal.clear();
        self.normal.resize(n, [0.0; 3]);
        self.valid.clear();
        self.valid.resize(n, false);
        self.curvature.clear();
        self.curvature.resize(n, 1.0);
    }

    /// Per-pixel 3D differences to the right and lower neighbour on the same surface: channels
    /// 0..3 horizontal difference, 3 its count, 4..7 vertical, 7 count.
    fn gradients(&mut self, cfg: &PerceptionConfig, points: &[PointXYZRGB], pre: &Preprocessed) {
        let (roi, width, fg) = (self.roi, pre.width, &pre.foreground);
        for v in roi.v0..=roi.v1 {
            for u in roi.u0..=roi.u1 {
                let px = v * width + u;
                if !fg[px] {
                    continue;
                }
                let p = points[px];
                let limit = cfg.depth_step_limit(p.z);
                let i = self.index(u, v);
                let g = &mut self.grad[i];
                if u < roi.u1 && fg[px + 1] {
                    let q = points[px + 1];
                    if (q.z - p.z).abs() < limit {
                        g[0] = q.x - p.x;
                        g[1] = q.y - p.y;
                        g[2] = q.z - p.z;
                        g[3] = 1.0;
                    }
                }
                if v < roi.v1 && fg[px + width] {
                    let q = points[px + width];
                    if (q.z - p.z).abs() < limit {
                        g[4] = q.x - p.x;
                        g[5] = q.y - p.y;
                        g[6] = q.z - p.z;
                        g[7] = 1.0;
                    }
                }
            }
        }
    }

    /// The normal of each foreground pixel from its box-filtered gradients, facing the camera.
    fn normals_from_gradients(&mut self, points: &[PointXYZRGB], pre: &Preprocessed) {
        let (roi, width) = (self.roi, pre.width);
        for v in roi.v0..=roi.v1 {
            for u in roi.u0..=roi.u1 {
                let px = v * width + u;
                if !pre.foreground[px] {
                    continue;
                }
                let i = self.index(u, v);
                let g = self.grad[i];
                if g[3] < MIN_DIFFERENCES || g[7] < MIN_DIFFERENCES {
                    continue;
                }
                let gx = [g[0], g[1], g[2]];
                let gy = [g[4], g[5], g[6]];
                let c = cross(gy, gx);
                let len = norm(c);
                if len.is_nan() || len <= 1e-12 {
                    continue;
                }
                let mut nrm = [c[0] / len, c[1] / len, c[2] / len];
                let p = points[px].xyz();
                if dot(nrm, p) > 0.0 {
                    nrm = [-nrm[0], -nrm[1], -nrm[2]];
                }
                self.normal[i] = nrm;
                self.valid[i] = true;
            }
        }
    }

    /// Curvature from the normal change to the four pixels at distance r on the same surface.
    fn curvature(&mut self, cfg: &PerceptionConfig, points: &[PointXYZRGB], width: usize) {
        let (roi, r) = (self.roi, cfg.normal_radius as usize);
        for v in roi.v0..=roi.v1 {
            for u in roi.u0..=roi.u1 {
                let i = self.index(u, v);
                if !self.valid[i] {
                    continue;
                }
                let z = points[v * width + u].z;
                let limit = cfg.depth_step_limit(z) * r as f32;
                let nrm = self.normal[i];
                let mut sum = 0.0f32;
                let mut count = 0u32;
                let candidates = [
                    (u >= roi.u0 + r).then(|| (u - r, v)),
                    (u + r <= roi.u1).then(|| (u + r, v)),
                    (v >= roi.v0 + r).then(|| (u, v - r)),
                    (v + r <= roi.v1).then(|| (u, v + r)),
                ];
                for (qu, qv) in candidates.into_iter().flatten() {
                    let j = self.index(qu, qv);
                    if self.valid[j] && (points[qv * width + qu].z - z).abs() < limit {
                        sum += 1.0 - dot(nrm, self.normal[j]);
                        count += 1;
                    }
                }
                self.curvature[i] = if count > 0 { sum / count as f32 } else { 1.0 };
            }
        }
    }
}

/// Sliding-window sums of half width r along each row.
fn box_filter_rows(src: &[[f32; 8]], dst: &mut [[f32; 8]], rw: usize, rh: usize, r: usize) {
    for row in 0..rh {
        let s = &src[row * rw..(row + 1) * rw];
        let d = &mut dst[row * rw..(row + 1) * rw];
        let mut acc = [0.0f32; 8];
        for x in s.iter().take(r.min(rw)) {
            add(&mut acc, x);
        }
        for u in 0..rw {
            if u + r < rw {
                add(&mut acc, &s[u + r]);
            }
            if u > r {
                sub8(&mut acc, &s[u - r - 1]);
            }
            d[u] = acc;
        }
    }
}

/// Sliding-window sums of half width r along each column (row-major, processed row by row so
/// that memory is read sequentially).
fn box_filter_cols(src: &[[f32; 8]], dst: &mut [[f32; 8]], rw: usize, rh: usize, r: usize) {
    let mut acc = vec![[0.0f32; 8]; rw];
    for row in 0..r.min(rh) {
        for u in 0..rw {
            add(&mut acc[u], &src[row * rw + u]);
        }
    }
    for row in 0..rh {
        if row + r < rh {
            let base = (row + r) * rw;
            for u in 0..rw {
                add(&mut acc[u], &src[base + u]);
            }
        }
        if row > r {
            let base = (row - r - 1) * rw;
            for u in 0..rw {
                sub8(&mut acc[u], &src[base + u]);
            }
        }
        dst[row * rw..(row + 1) * rw].copy_from_slice(&acc);
    }
}

#[inline]
fn add(a: &mut [f32; 8], b: &[f32; 8]) {
    for k in 0..8 {
        a[k] += b[k];
    }
}

#[inline]
fn sub8(a: &mut [f32; 8], b: &[f32; 8]) {
    for k in 0..8 {
        a[k] -= b[k];
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::preprocess::preprocess;
    use jumble_types::{Aabb, CameraFrame, Pose};

    #[test]
    fn box_filter_matches_brute_force() {
        let (rw, rh, r) = (7usize, 5usize, 2usize);
        let src: Vec<[f32; 8]> = (0..rw * rh).map(|i| [i as f32; 8]).collect();
        let mut tmp = vec![[0.0; 8]; rw * rh];
        let mut dst = vec![[0.0; 8]; rw * rh];
        box_filter_rows(&src, &mut tmp, rw, rh, r);
        box_filter_cols(&tmp, &mut dst, rw, rh, r);
        for v in 0..rh {
            for u in 0..rw {
                let mut want = 0.0;
                for y in v.saturating_sub(r)..=(v + r).min(rh - 1) {
                    for x in u.saturating_sub(r)..=(u + r).min(rw - 1) {
                        want += src[y * rw + x][0];
                    }
                }
                assert!((dst[v * rw + u][0] - want).abs() < 1e-3, "({u},{v})");
            }
        }
    }

    #[test]
    fn tilted_plane_normal_and_flat_curvature() {
        // A plane z = 0.5 + 0.5 x in the camera frame: normal ~ (0.447, 0, -0.894).
        let (w, h) = (40usize, 30usize);
        let mut pts = Vec::new();
        for v in 0..h {
            for u in 0..w {
                let (a, b) = ((u as f32 - 20.0) / 525.0, (v as f32 - 15.0) / 525.0);
                let z = 0.5 / (1.0 - 0.5 * a);
                pts.push(PointXYZRGB {
                    x: a * z,
                    y: b * z,
                    z,
                    rgba: [0, 0, 0, 255],
                });
            }
        }
        let cfg = PerceptionConfig::default();
        let mut pre = Preprocessed::default();
        let ws = Aabb::new([-5.0; 3], [5.0; 3]);
        let frame = CameraFrame {
            points: &pts,
            width: w,
            height: h,
            intrinsics: jumble_types::Intrinsics::KINECT_V1,
            world_from_camera: Pose::IDENTITY,
            workspace: ws,
            table_z: -10.0,
        };
        preprocess(&cfg, &frame, &mut pre);
        let mut ns = NormalScratch::default();
        compute(&cfg, &pts, &pre, &mut ns);
        let i = ns.index(20, 15);
        assert!(ns.valid[i]);
        let n = ns.normal[i];
        let want = [0.5f32 / 1.25f32.sqrt(), 0.0, -1.0 / 1.25f32.sqrt()];
        assert!(dot(n, want) > 0.999, "{n:?}");
        assert!(ns.curvature[i] < 1e-3);
    }
}
