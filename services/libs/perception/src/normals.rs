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
//!
//! The gradients, both box filters and the normals run as one pass down the rectangle: a row's
//! gradients are filtered along the row into a ring of the 2r + 2 rows the column window
//! needs, and each row's normals are taken from the column sums as soon as its window is
//! complete. The sums are added and subtracted in the same order as two whole-image passes
//! would, so the normals are the same; only the ring (130 kB at r = 3 on a 640-wide frame) is
//! touched instead of three image-sized arrays of eight channels.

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
    window: BoxWindow,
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
    let (rw, rh, r) = (out.rw, out.rh, cfg.normal_radius as usize);
    let mut window = std::mem::take(&mut out.window);
    window.run(
        (rw, rh, r),
        |y, row| gradients(cfg, points, pre, roi, y, row),
        |y, sums| out.normals_from_gradients(points, pre, y, sums),
    );
    out.window = window;
    out.curvature(cfg, points, pre.width);
}

impl NormalScratch {
    /// Room for a rectangle of `n` pixels, `width` a row at most (see `Perception::reserve`).
    pub(crate) fn reserve(&mut self, width: usize, n: usize) {
        self.window
            .reserve(width, crate::MAX_WINDOW_RADIUS as usize);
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
        self.normal.clear();
        self.normal.resize(n, [0.0; 3]);
        self.valid.clear();
        self.valid.resize(n, false);
        self.curvature.clear();
        self.curvature.resize(n, 1.0);
    }

    /// The normal of each foreground pixel of the rectangle's row `y` from its box-filtered
    /// gradients `sums`, facing the camera.
    fn normals_from_gradients(
        &mut self,
        points: &[PointXYZRGB],
        pre: &Preprocessed,
        y: usize,
        sums: &[[f32; 8]],
    ) {
        let (roi, width) = (self.roi, pre.width);
        let v = roi.v0 + y;
        for (x, g) in sums.iter().enumerate() {
            let px = v * width + roi.u0 + x;
            if !pre.foreground[px] {
                continue;
            }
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
            let i = y * self.rw + x;
            self.normal[i] = nrm;
            self.valid[i] = true;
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

/// The rectangle's row `y` of per-pixel 3D differences to the right and lower neighbour on the
/// same surface into `row` (zero where there is none): channels 0..3 horizontal difference, 3
/// its count, 4..7 vertical, 7 count.
fn gradients(
    cfg: &PerceptionConfig,
    points: &[PointXYZRGB],
    pre: &Preprocessed,
    roi: Roi,
    y: usize,
    row: &mut [[f32; 8]],
) {
    let (width, fg) = (pre.width, &pre.foreground);
    let v = roi.v0 + y;
    for (x, g) in row.iter_mut().enumerate() {
        *g = [0.0; 8];
        let u = roi.u0 + x;
        let px = v * width + u;
        if !fg[px] {
            continue;
        }
        let p = points[px];
        let limit = cfg.depth_step_limit(p.z);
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

/// A (2r+1) x (2r+1) box filter streamed down a `rw` x `rh` grid of eight channels: each row
/// is filtered along itself (sliding sums) into a ring of the last 2r + 2 rows, and the column
/// sums slide over the ring. Rows in, filtered rows out, in order; the same sums in the same
/// order as filtering the whole grid along the rows and then along the columns.
#[derive(Clone, Debug, Default)]
struct BoxWindow {
    /// One unfiltered row.
    raw: Vec<[f32; 8]>,
    /// Row-filtered rows, row y in slot y mod (2r + 2).
    ring: Vec<[f32; 8]>,
    /// Column sums over the window of the current row.
    columns: Vec<[f32; 8]>,
}

impl BoxWindow {
    fn reserve(&mut self, width: usize, max_radius: usize) {
        crate::prefault(&mut self.raw, width, [0.0; 8]);
        crate::prefault(&mut self.ring, (2 * max_radius + 2) * width, [0.0; 8]);
        crate::prefault(&mut self.columns, width, [0.0; 8]);
    }

    /// Filter the grid `(rw, rh, r)`: `row(y, buf)` writes row y's values into `buf` (each row
    /// is asked for once, in order), `out(y, sums)` receives row y's window sums.
    fn run(
        &mut self,
        (rw, rh, r): (usize, usize, usize),
        mut row: impl FnMut(usize, &mut [[f32; 8]]),
        mut out: impl FnMut(usize, &[[f32; 8]]),
    ) {
        let slots = 2 * r + 2;
        self.raw.clear();
        self.raw.resize(rw, [0.0; 8]);
        self.ring.clear();
        self.ring.resize(slots * rw, [0.0; 8]);
        self.columns.clear();
        self.columns.resize(rw, [0.0; 8]);
        let mut fetch = |this: &mut Self, y: usize| {
            row(y, &mut this.raw);
            let slot = (y % slots) * rw;
            box_filter_row(&this.raw, &mut this.ring[slot..slot + rw], r);
        };
        for y in 0..r.min(rh) {
            fetch(self, y);
            let slot = (y % slots) * rw;
            add_row(&mut self.columns, &self.ring[slot..slot + rw]);
        }
        for y in 0..rh {
            if y + r < rh {
                fetch(self, y + r);
                let slot = ((y + r) % slots) * rw;
                add_row(&mut self.columns, &self.ring[slot..slot + rw]);
            }
            if y > r {
                let slot = ((y - r - 1) % slots) * rw;
                for (acc, x) in self.columns.iter_mut().zip(&self.ring[slot..slot + rw]) {
                    sub8(acc, x);
                }
            }
            out(y, &self.columns);
        }
    }
}

fn add_row(acc: &mut [[f32; 8]], row: &[[f32; 8]]) {
    for (a, x) in acc.iter_mut().zip(row) {
        add(a, x);
    }
}

/// Sliding-window sums of half width r along one row.
fn box_filter_row(s: &[[f32; 8]], d: &mut [[f32; 8]], r: usize) {
    let rw = s.len();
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

// Both through a copy, whole: the compiler then adds the eight lanes as vectors.
#[inline]
fn add(a: &mut [f32; 8], b: &[f32; 8]) {
    let (x, y) = (*a, *b);
    *a = std::array::from_fn(|k| x[k] + y[k]);
}

#[inline]
fn sub8(a: &mut [f32; 8], b: &[f32; 8]) {
    let (x, y) = (*a, *b);
    *a = std::array::from_fn(|k| x[k] - y[k]);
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
        let mut dst = vec![[0.0; 8]; rw * rh];
        let mut asked = Vec::new();
        BoxWindow::default().run(
            (rw, rh, r),
            |y, row| {
                asked.push(y);
                row.copy_from_slice(&src[y * rw..(y + 1) * rw]);
            },
            |y, sums| dst[y * rw..(y + 1) * rw].copy_from_slice(sums),
        );
        assert_eq!(asked, (0..rh).collect::<Vec<_>>());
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
