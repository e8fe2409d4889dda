//! Block decimation: perceive a frame at 1/k of its resolution, and carry the patches back.
//!
//! A k x k block of pixels becomes one pixel: the mean of the block's returns that lie on the
//! surface of its median-depth return (within the coarse frame's surface-continuity limit), so
//! the block averages depth and colour noise over up to k^2 returns without mixing a foreground
//! edge with what lies behind it. The coarse frame has the intrinsics of a camera with 1/k the
//! focal length, so every pixel-valued parameter is scaled by
//! [`PerceptionConfig::at_focal_length`] as for any other camera: one config segments a scene
//! alike whatever the decimation, the stages after this one at about 1/k^2 of their cost (the
//! decimation and the carrying back are passes over the full frame).
//!
//! [`upsample`] gives every full-resolution return the patch of its block when it lies on that
//! block's surface and in the foreground (inside the workspace, above the support plane); the
//! others (a flying pixel at an edge, the floor beside an object's foot) stay without a patch.
//! Borders are placed to the block: choosing each border pixel's patch by colour among the
//! neighbouring blocks' was tried and lowered the purity on simulated scenes.

use jumble_types::{CameraFrame, Intrinsics, PointXYZRGB};

use crate::preprocess::Plane;
use crate::{NO_PATCH, PerceptionConfig};

/// Largest block side (pixels).
pub const MAX_DECIMATION: u32 = 4;

/// The coarse frame of the last decimation (reused across frames).
#[derive(Clone, Debug)]
pub struct Decimated {
    pub points: Vec<PointXYZRGB>,
    pub width: usize,
    pub height: usize,
    pub intrinsics: Intrinsics,
    block: Vec<(f32, usize)>,
}

impl Default for Decimated {
    fn default() -> Self {
        Decimated {
            points: Vec::new(),
            width: 0,
            height: 0,
            intrinsics: Intrinsics::KINECT_V1,
            block: Vec::new(),
        }
    }
}

impl Decimated {
    /// Room for a coarse frame of `n` pixels.
    pub(crate) fn reserve(&mut self, n: usize) {
        crate::prefault(&mut self.points, n, PointXYZRGB::INVALID);
    }

    /// The coarse frame as a [`CameraFrame`] with the pose, workspace and table of `full`.
    pub fn frame<'a>(&'a self, full: &CameraFrame<'_>) -> CameraFrame<'a> {
        CameraFrame {
            points: &self.points,
            width: self.width,
            height: self.height,
            intrinsics: self.intrinsics,
            world_from_camera: full.world_from_camera,
            workspace: full.workspace,
            table_z: full.table_z,
        }
    }
}

/// The intrinsics of `full` seen through k x k blocks: block (bu, bv) is centred on full pixel
/// (k bu + (k - 1) / 2, k bv + (k - 1) / 2).
pub fn decimated_intrinsics(full: Intrinsics, k: usize) -> Intrinsics {
    let kf = k as f32;
    let half = (kf - 1.0) / 2.0;
    Intrinsics {
        fx: full.fx / kf,
        fy: full.fy / kf,
        cx: (full.cx - half) / kf,
        cy: (full.cy - half) / kf,
    }
}

/// Decimate `frame` by `k` (>= 2) into `out`; `coarse` is the config at the coarse focal
/// length (its depth-step limit decides which returns share the median's surface). Blocks at
/// the right and lower edges may be partial.
pub fn decimate(coarse: &PerceptionConfig, frame: &CameraFrame<'_>, k: usize, out: &mut Decimated) {
    let (w, h) = (frame.width, frame.height);
    let (cw, ch) = (w.div_ceil(k), h.div_ceil(k));
    out.width = cw;
    out.height = ch;
    out.intrinsics = decimated_intrinsics(frame.intrinsics, k);
    out.points.clear();
    out.points.reserve(cw * ch);
    for bv in 0..ch {
        for bu in 0..cw {
            out.block.clear();
            for v in bv * k..((bv + 1) * k).min(h) {
                for u in bu * k..((bu + 1) * k).min(w) {
                    let px = v * w + u;
                    let p = &frame.points[px];
                    if p.is_valid() {
                        out.block.push((p.z, px));
                    }
                }
            }
            out.points
                .push(block_mean(coarse, frame.points, &mut out.block));
        }
    }
}

/// The mean of the returns on the median return's surface (`INVALID` for an empty block).
fn block_mean(
    coarse: &PerceptionConfig,
    points: &[PointXYZRGB],
    block: &mut [(f32, usize)],
) -> PointXYZRGB {
    if block.is_empty() {
        return PointXYZRGB::INVALID;
    }
    block.sort_unstable_by(|a, b| a.0.total_cmp(&b.0));
    let median = block[(block.len() - 1) / 2].0;
    let limit = coarse.depth_step_limit(median);
    let (mut xyz, mut rgb, mut n) = ([0.0f32; 3], [0u32; 3], 0u32);
    for &(z, px) in block.iter() {
        if (z - median).abs() >= limit {
            continue;
        }
        let p = &points[px];
        xyz[0] += p.x;
        xyz[1] += p.y;
        xyz[2] += p.z;
        for (sum, &c) in rgb.iter_mut().zip(&p.rgba) {
            *sum += u32::from(c);
        }
        n += 1;
    }
    let inv = 1.0 / n as f32;
    let colour = |c: usize| ((rgb[c] + n / 2) / n).min(255) as u8;
    PointXYZRGB {
        x: xyz[0] * inv,
        y: xyz[1] * inv,
        z: xyz[2] * inv,
        rgba: [colour(0), colour(1), colour(2), 255],
    }
}

/// What [`upsample`] checks a full-resolution return against.
pub struct Upsampling<'a> {
    pub coarse: &'a PerceptionConfig,
    pub full: &'a CameraFrame<'a>,
    pub decimated: &'a Decimated,
    /// The patch map of the coarse frame.
    pub coarse_map: &'a [u16],
    /// The support plane removed from the coarse frame.
    pub plane: Option<Plane>,
    pub k: usize,
}

/// The full-resolution patch map of a coarse one (see the module docs) into `out`, and the
/// full-resolution pixels of each of the coarse map's `n_patches` patches into `counts`;
/// whether every patch kept a pixel. A patch can lose them all only where its blocks straddle
/// the workspace's walls or the plane's margin, and then the caller perceives the frame at full
/// resolution instead.
pub fn upsample(
    up: &Upsampling<'_>,
    n_patches: usize,
    counts: &mut Vec<u32>,
    out: &mut Vec<u16>,
) -> bool {
    let (w, h, k) = (up.full.width, up.full.height, up.k);
    let cw = up.decimated.width;
    out.clear();
    out.resize(w * h, NO_PATCH);
    counts.clear();
    counts.resize(n_patches, 0);
    for v in 0..h {
        for u in 0..w {
            let b = (v / k) * cw + u / k;
            let id = up.coarse_map[b];
            if id == NO_PATCH {
                continue;
            }
            let p = &up.full.points[v * w + u];
            let zb = up.decimated.points[b].z;
            if !p.is_valid() || (p.z - zb).abs() >= up.coarse.depth_step_limit(zb) {
                continue;
            }
            let world = up.full.world_from_camera.transform_point(p.xyz());
            let above = up
                .plane
                .is_none_or(|pl| pl.height(world) > up.coarse.plane_margin);
            if above && up.full.workspace.contains(world) {
                out[v * w + u] = id;
                if let Some(c) = counts.get_mut(id as usize) {
                    *c += 1;
                }
            }
        }
    }
    counts.iter().all(|&c| c > 0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use jumble_types::{Aabb, Pose};

    fn point(u: usize, v: usize, z: f32, grey: u8) -> PointXYZRGB {
        let i = Intrinsics::KINECT_V1;
        PointXYZRGB {
            x: (u as f32 - i.cx) * z / i.fx,
            y: (v as f32 - i.cy) * z / i.fy,
            z,
            rgba: [grey, grey, grey, 255],
        }
    }

    fn frame(points: &[PointXYZRGB], width: usize, height: usize) -> CameraFrame<'_> {
        CameraFrame {
            points,
            width,
            height,
            intrinsics: Intrinsics::KINECT_V1,
            world_from_camera: Pose::IDENTITY,
            workspace: Aabb::new([-5.0; 3], [5.0; 3]),
            table_z: f32::NAN,
        }
    }

    #[test]
    fn a_coarse_pixel_projects_where_its_block_does() {
        let full = Intrinsics::KINECT_V1;
        let coarse = decimated_intrinsics(full, 2);
        // The centre of block (10, 7) is full pixel (20.5, 14.5).
        let p = [
            (20.5 - full.cx) * 0.8 / full.fx,
            (14.5 - full.cy) * 0.8 / full.fy,
            0.8,
        ];
        let (u, v) = coarse.project(p).unwrap();
        assert!(
            (u - 10.0).abs() < 1e-4 && (v - 7.0).abs() < 1e-4,
            "({u}, {v})"
        );
    }

    /// A 2 x 2 frame: three returns near 1 m, one far behind (an edge's flying pixel).
    fn edge_block() -> Vec<PointXYZRGB> {
        vec![
            point(0, 0, 1.000, 100),
            point(1, 0, 1.002, 110),
            point(0, 1, 1.004, 120),
            point(1, 1, 1.600, 250),
        ]
    }

    #[test]
    fn a_block_averages_its_surface_and_ignores_a_flying_pixel() {
        let pts = edge_block();
        let cfg = PerceptionConfig::default().at_focal_length(525.0 / 2.0);
        let mut d = Decimated::default();
        decimate(&cfg, &frame(&pts, 2, 2), 2, &mut d);
        assert_eq!((d.width, d.height, d.points.len()), (1, 1, 1));
        let p = d.points[0];
        assert!((p.z - 1.002).abs() < 1e-5, "{}", p.z);
        assert_eq!(p.rgba, [110, 110, 110, 255]);
    }

    #[test]
    fn partial_and_empty_blocks() {
        // 3 x 1: block 0 = pixels 0, 1 (pixel 1 invalid); block 1 = pixel 2 alone.
        let pts = vec![
            point(0, 0, 0.5, 10),
            PointXYZRGB::INVALID,
            point(2, 0, 0.7, 30),
        ];
        let cfg = PerceptionConfig::default();
        let mut d = Decimated::default();
        decimate(&cfg, &frame(&pts, 3, 1), 2, &mut d);
        assert_eq!((d.width, d.height), (2, 1));
        assert_eq!(d.points[0].z, 0.5);
        assert_eq!(d.points[1].z, 0.7);
        let empty = vec![PointXYZRGB::INVALID; 4];
        decimate(&cfg, &frame(&empty, 2, 2), 2, &mut d);
        assert!(!d.points[0].is_valid());
    }

    #[test]
    fn upsampling_keeps_the_blocks_surface_only() {
        let pts = edge_block();
        let full = frame(&pts, 2, 2);
        let cfg = PerceptionConfig::default().at_focal_length(525.0 / 2.0);
        let mut d = Decimated::default();
        decimate(&cfg, &full, 2, &mut d);
        let (mut map, mut counts) = (Vec::new(), Vec::new());
        let up = Upsampling {
            coarse: &cfg,
            full: &full,
            decimated: &d,
            coarse_map: &[0],
            plane: None,
            k: 2,
        };
        assert!(upsample(&up, 1, &mut counts, &mut map));
        assert_eq!(counts, vec![3]);
        assert_eq!(map, vec![0, 0, 0, NO_PATCH]);
        // Outside the workspace nothing is labelled.
        let mut away = full;
        away.workspace = Aabb::new([10.0; 3], [11.0; 3]);
        let up = Upsampling { full: &away, ..up };
        assert!(
            !upsample(&up, 1, &mut counts, &mut map),
            "the patch lost every pixel"
        );
        assert!(map.iter().all(|&id| id == NO_PATCH));
    }
}
