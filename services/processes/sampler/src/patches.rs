//! From a per-pixel patch map to the patch records of the belief message: world-frame points,
//! centroid, normal, colour, redness, 2D adjacency and border occlusion.
//!
//! The patch map comes from ground truth in `oracle` mode and from the oversegmentation in
//! `learned` mode; everything downstream is the same.

use jumble_types::belief::{EdgeRecord, MAX_PATCHES, PatchPoint, PatchRecord};
use jumble_types::{Aabb, PointXYZRGB, Pose};

/// No patch at this pixel.
pub const NO_PATCH: u16 = u16::MAX;

/// Patches of one frame, ready to be written into a belief message.
#[derive(Clone, Debug, Default)]
pub struct PatchSet {
    pub patches: Vec<PatchRecord>,
    pub points: Vec<PatchPoint>,
    /// Pairs of patches that share a border in the image (including occlusion borders).
    pub edges: Vec<EdgeRecord>,
    /// Patches dropped because the frame had more than [`MAX_PATCHES`] (the smallest go first).
    pub dropped: usize,
}

/// Depth step (m) above which a neighbouring pixel counts as occluding the patch border.
const OCCLUSION_STEP: f32 = 0.005;

/// Is this colour red? A hue-free test that is robust to the shading of the simulated camera
/// and of a Kinect: red clearly dominates green and blue.
pub fn is_red(rgba: [u8; 4]) -> bool {
    let (r, g, b) = (rgba[0] as f32, rgba[1] as f32, rgba[2] as f32);
    r > 60.0 && r > 1.6 * g && r > 1.6 * b
}

/// Build patches from `patch_of_pixel` (same size as the image; [`NO_PATCH`] = none).
/// Points outside the workspace or without a return are left out. Patches with fewer than
/// `min_points` points are dropped.
pub fn build_patches(
    points: &[PointXYZRGB],
    width: usize,
    patch_of_pixel: &[u16],
    world_from_camera: &Pose,
    workspace: &Aabb,
    min_points: usize,
) -> PatchSet {
    let n_pixels = points.len().min(patch_of_pixel.len());
    let height = n_pixels.checked_div(width).unwrap_or(0);
    let n_ids = patch_of_pixel[..n_pixels]
        .iter()
        .filter(|&&p| p != NO_PATCH)
        .map(|&p| p as usize + 1)
        .max()
        .unwrap_or(0);

    // World-frame point of every valid pixel inside the workspace.
    let mut world: Vec<Option<[f32; 3]>> = vec![None; n_pixels];
    let mut counts = vec![0usize; n_ids];
    for px in 0..n_pixels {
        let id = patch_of_pixel[px];
        if id == NO_PATCH || !points[px].is_valid() {
            continue;
        }
        let w = world_from_camera.transform_point(points[px].xyz());
        if workspace.contains(w) {
            world[px] = Some(w);
            counts[id as usize] += 1;
        }
    }
    // Keep the largest patches up to the wire cap; renumber densely.
    let mut order: Vec<usize> = (0..n_ids)
        .filter(|&i| counts[i] >= min_points.max(1))
        .collect();
    order.sort_by(|&a, &b| counts[b].cmp(&counts[a]).then(a.cmp(&b)));
    let dropped = order.len().saturating_sub(MAX_PATCHES);
    order.truncate(MAX_PATCHES);
    order.sort_unstable();
    let mut dense = vec![NO_PATCH; n_ids];
    for (k, &id) in order.iter().enumerate() {
        dense[id] = k as u16;
    }
    let n = order.len();
    let patch_at = |px: usize| -> Option<usize> {
        let id = patch_of_pixel[px];
        if id == NO_PATCH || world[px].is_none() {
            return None;
        }
        let d = dense[id as usize];
        (d != NO_PATCH).then_some(d as usize)
    };

    // Points grouped by patch.
    let mut starts = vec![0u32; n + 1];
    for px in 0..n_pixels {
        if let Some(k) = patch_at(px) {
            starts[k + 1] += 1;
        }
    }
    for k in 0..n {
        starts[k + 1] += starts[k];
    }
    let mut fill = starts.clone();
    let mut out_points = vec![
        PatchPoint {
            xyz: [0.0; 3],
            pixel: 0
        };
        starts[n] as usize
    ];
    for (px, w) in world.iter().enumerate() {
        if let (Some(k), Some(w)) = (patch_at(px), *w) {
            out_points[fill[k] as usize] = PatchPoint {
                xyz: w,
                pixel: px as u32,
            };
            fill[k] += 1;
        }
    }

    // Borders: a patch pixel with a 4-neighbour outside the patch. The border is occluded when
    // that neighbour is another patch (or any return) nearer to the camera.
    let mut border_total = vec![0u32; n];
    let mut border_occluded = vec![0u32; n];
    let mut adjacent = std::collections::BTreeSet::new();
    for v in 0..height {
        for u in 0..width {
            let px = v * width + u;
            let Some(k) = patch_at(px) else { continue };
            let z = points[px].z;
            let mut on_border = false;
            let mut occluded = false;
            let neighbours = [
                (u > 0).then(|| px - 1),
                (u + 1 < width).then(|| px + 1),
                (v > 0).then(|| px - width),
                (v + 1 < height).then(|| px + width),
            ];
            for q in neighbours.into_iter().flatten() {
                if patch_at(q) == Some(k) {
                    continue;
                }
                on_border = true;
                if let Some(j) = patch_at(q) {
                    adjacent.insert((k.min(j) as u16, k.max(j) as u16));
                }
                if points[q].is_valid() && points[q].z < z - OCCLUSION_STEP {
                    occluded = true;
                }
            }
            if on_border {
                border_total[k] += 1;
                border_occluded[k] += u32::from(occluded);
            }
        }
    }

    let mut patches = Vec::with_capacity(n);
    for k in 0..n {
        let pts = &out_points[starts[k] as usize..starts[k + 1] as usize];
        let mut sum = [0.0f64; 3];
        let mut rgb = [0.0f64; 3];
        let mut red = 0usize;
        let mut lo = [f32::INFINITY; 3];
        let mut hi = [f32::NEG_INFINITY; 3];
        for p in pts {
            for a in 0..3 {
                sum[a] += p.xyz[a] as f64;
                lo[a] = lo[a].min(p.xyz[a]);
                hi[a] = hi[a].max(p.xyz[a]);
            }
            let c = points[p.pixel as usize].rgba;
            for a in 0..3 {
                rgb[a] += c[a] as f64 / 255.0;
            }
            red += usize::from(is_red(c));
        }
        let m = pts.len() as f64;
        let centroid = [
            (sum[0] / m) as f32,
            (sum[1] / m) as f32,
            (sum[2] / m) as f32,
        ];
        patches.push(PatchRecord {
            centroid,
            normal: plane_normal(pts, centroid),
            mean_rgb: [
                (rgb[0] / m) as f32,
                (rgb[1] / m) as f32,
                (rgb[2] / m) as f32,
            ],
            redness: (red as f64 / m) as f32,
            bbox_min: lo,
            bbox_max: hi,
            point_start: starts[k],
            point_count: starts[k + 1] - starts[k],
            border_total: border_total[k],
            border_occluded: border_occluded[k],
            hidden_volume: 0.0,
            _pad: 0,
        });
    }
    let edges = adjacent
        .into_iter()
        .map(|(a, b)| EdgeRecord { a, b })
        .collect();
    PatchSet {
        patches,
        points: out_points,
        edges,
        dropped,
    }
}

/// Normal of the least-squares plane through the points (the covariance's smallest
/// eigenvector), oriented up (+z); +z when degenerate.
fn plane_normal(points: &[PatchPoint], c: [f32; 3]) -> [f32; 3] {
    let mut cov = nalgebra::Matrix3::<f64>::zeros();
    for p in points {
        let d = nalgebra::Vector3::new(
            (p.xyz[0] - c[0]) as f64,
            (p.xyz[1] - c[1]) as f64,
            (p.xyz[2] - c[2]) as f64,
        );
        cov += d * d.transpose();
    }
    if points.len() < 3 {
        return [0.0, 0.0, 1.0];
    }
    let eig = cov.symmetric_eigen();
    let (mut best, mut best_val) = (0usize, f64::INFINITY);
    for k in 0..3 {
        if eig.eigenvalues[k] < best_val {
            best_val = eig.eigenvalues[k];
            best = k;
        }
    }
    let n = eig.eigenvectors.column(best);
    let sign = if n[2] < 0.0 { -1.0 } else { 1.0 };
    let out = [
        (sign * n[0]) as f32,
        (sign * n[1]) as f32,
        (sign * n[2]) as f32,
    ];
    if out.iter().all(|v| v.is_finite()) {
        out
    } else {
        [0.0, 0.0, 1.0]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 6x4 image: patch 0 on the left (z = 1.0), patch 1 on the right nearer (z = 0.9).
    fn scene() -> (Vec<PointXYZRGB>, Vec<u16>) {
        let (w, h) = (6usize, 4usize);
        let mut pts = Vec::new();
        let mut ids = Vec::new();
        for v in 0..h {
            for u in 0..w {
                let left = u < 3;
                let z = if left { 1.0 } else { 0.9 };
                let rgba = if left {
                    [200, 20, 20, 255]
                } else {
                    [20, 20, 200, 255]
                };
                pts.push(PointXYZRGB {
                    x: u as f32 * 0.01,
                    y: v as f32 * 0.01,
                    z,
                    rgba,
                });
                ids.push(if left { 0 } else { 1 });
            }
        }
        (pts, ids)
    }

    #[test]
    fn two_patches_with_an_occlusion_border() {
        let (pts, ids) = scene();
        let ws = Aabb::new([-10.0; 3], [10.0; 3]);
        let set = build_patches(&pts, 6, &ids, &Pose::IDENTITY, &ws, 1);
        assert_eq!(set.patches.len(), 2);
        assert_eq!(set.edges, vec![EdgeRecord { a: 0, b: 1 }]);
        let (left, right) = (&set.patches[0], &set.patches[1]);
        assert_eq!(left.point_count, 12);
        assert!(left.redness > 0.99 && right.redness < 0.01);
        // The left patch is farther: its border column next to the right patch is occluded.
        assert_eq!(left.border_occluded, 4);
        assert_eq!(right.border_occluded, 0);
        assert!(left.normal[2] > 0.99 || left.normal[2] < -0.99 || left.normal == [0.0, 0.0, 1.0]);
    }

    #[test]
    fn small_patches_and_outside_points_are_dropped() {
        let (mut pts, ids) = scene();
        let ws = Aabb::new([-10.0; 3], [10.0; 3]);
        let set = build_patches(&pts, 6, &ids, &Pose::IDENTITY, &ws, 13);
        assert!(set.patches.is_empty());
        for p in pts.iter_mut() {
            *p = PointXYZRGB::INVALID;
        }
        let set = build_patches(&pts, 6, &ids, &Pose::IDENTITY, &ws, 1);
        assert!(set.patches.is_empty() && set.points.is_empty());
    }

    #[test]
    fn mismatched_sizes_do_not_panic() {
        let (pts, ids) = scene();
        let ws = Aabb::new([-10.0; 3], [10.0; 3]);
        let set = build_patches(&pts, 6, &ids[..5], &Pose::IDENTITY, &ws, 1);
        assert!(set.patches.len() <= 2);
        let set = build_patches(&pts, 0, &ids, &Pose::IDENTITY, &ws, 1);
        assert!(set.edges.is_empty());
    }
}
