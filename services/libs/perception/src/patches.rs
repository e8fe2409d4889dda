//! From a per-pixel patch map to the patch records of the belief message: world-frame points,
//! centroid, normal, colour, redness, 2D adjacency and border occlusion.
//!
//! The patch map comes from ground truth (the sampler's `oracle` mode, the model world's arm)
//! or from the oversegmentation (`learned` mode); everything downstream is the same.

pub use crate::NO_PATCH;
use jumble_types::belief::{
    EdgeRecord, MAX_BELIEF_POINTS, MAX_PATCHES, OccluderRecord, PATCH_OCCLUDERS, PatchPoint,
    PatchRecord,
};
use jumble_types::{CameraFrame, PointXYZRGB};

/// Patches of one frame, ready to be written into a belief message.
#[derive(Clone, Debug, Default)]
pub struct PatchSet {
    pub patches: Vec<PatchRecord>,
    pub points: Vec<PatchPoint>,
    /// Pairs of patches that share a border in the image (including occlusion borders).
    pub edges: Vec<EdgeRecord>,
    /// Patches dropped because the frame had more than [`MAX_PATCHES`] (the smallest go first).
    pub dropped: usize,
    /// Points left out to fit [`MAX_BELIEF_POINTS`]: every patch keeps every k-th of its points
    /// (its statistics are of all of them), so a frame of more pixels degrades evenly.
    pub thinned_points: usize,
}

/// Depth step (m) above which a neighbouring pixel counts as occluding the patch border.
const OCCLUSION_STEP: f32 = 0.005;

/// Is this colour red? A hue-free test that is robust to the shading of the simulated camera
/// and of a Kinect: red clearly dominates green and blue.
pub fn is_red(rgba: [u8; 4]) -> bool {
    let (r, g, b) = (rgba[0] as f32, rgba[1] as f32, rgba[2] as f32);
    r > 60.0 && r > 1.6 * g && r > 1.6 * b
}

/// Build patches from `patch_of_pixel` (one entry per pixel of `frame`; [`NO_PATCH`] = none).
/// Points outside the workspace or without a return are left out. Patches with fewer than
/// `min_points` points are dropped, and beyond [`MAX_PATCHES`] the smallest.
pub fn build_patches(frame: &CameraFrame, patch_of_pixel: &[u16], min_points: usize) -> PatchSet {
    patch_set(frame, patch_of_pixel, min_points, true)
}

/// [`build_patches`] without the borders: every patch's border counts and occluders are left
/// empty, and so are the edges. For a caller that has them already, as the learned perception's
/// oversegmentation does (it measures them on the frame as it segments it); the border scan it
/// saves is 0.1–0.6 ms of a simulated 640×480 frame (`cargo bench -p jumble-perception --bench
/// perception -- patch_set`).
pub fn build_patch_points(
    frame: &CameraFrame,
    patch_of_pixel: &[u16],
    min_points: usize,
) -> PatchSet {
    patch_set(frame, patch_of_pixel, min_points, false)
}

fn patch_set(
    frame: &CameraFrame,
    patch_of_pixel: &[u16],
    min_points: usize,
    with_borders: bool,
) -> PatchSet {
    let n_pixels = frame.points.len().min(patch_of_pixel.len());
    let map = PatchMap::new(frame, &patch_of_pixel[..n_pixels], min_points);
    let (starts, points) = map.group_points();
    let borders = with_borders.then(|| map.borders(frame.points));
    let patches = (0..map.n)
        .map(|k| {
            let range = starts[k] as usize..starts[k + 1] as usize;
            let mut record = patch_record(&points[range], frame.points);
            record.point_start = starts[k];
            record.point_count = starts[k + 1] - starts[k];
            if let Some(borders) = &borders {
                record.border_total = borders.total[k];
                record.border_occluded = borders.occluded[k];
                record.occluders = borders.occluders[k];
            }
            record
        })
        .collect();
    let mut set = PatchSet {
        patches,
        points,
        edges: borders.map(|b| b.edges).unwrap_or_default(),
        dropped: map.dropped,
        thinned_points: 0,
    };
    set.thin_to(MAX_BELIEF_POINTS);
    set
}

impl PatchSet {
    /// Keep every k-th point of each patch, k the smallest stride that brings the points to at
    /// most `max` (each patch keeps at least its first point).
    fn thin_to(&mut self, max: usize) {
        let total = self.points.len();
        // Each patch rounds its share up by at most one point.
        let room = max.saturating_sub(self.patches.len());
        if total <= max || room == 0 {
            return;
        }
        let stride = total.div_ceil(room);
        let mut kept = Vec::with_capacity(max);
        for record in &mut self.patches {
            let start = record.point_start as usize;
            let end = start + record.point_count as usize;
            let first = kept.len();
            kept.extend(self.points[start..end].iter().step_by(stride).copied());
            record.point_start = first as u32;
            record.point_count = (kept.len() - first) as u32;
        }
        self.thinned_points = total - kept.len();
        self.points = kept;
    }
}

/// The patch map of one frame after the workspace test, the size filter and the wire cap:
/// which kept patch (densely renumbered) each pixel belongs to.
struct PatchMap<'a> {
    ids: &'a [u16],
    /// World-frame point of every valid pixel inside the workspace.
    world: Vec<Option<[f32; 3]>>,
    /// Dense index of each original patch id, or [`NO_PATCH`] when it was dropped.
    dense: Vec<u16>,
    n: usize,
    dropped: usize,
    width: usize,
    height: usize,
}

impl<'a> PatchMap<'a> {
    fn new(frame: &CameraFrame, ids: &'a [u16], min_points: usize) -> PatchMap<'a> {
        let n_ids = ids
            .iter()
            .filter(|&&p| p != NO_PATCH)
            .map(|&p| p as usize + 1)
            .max()
            .unwrap_or(0);
        let mut world: Vec<Option<[f32; 3]>> = vec![None; ids.len()];
        let mut counts = vec![0usize; n_ids];
        for (px, &id) in ids.iter().enumerate() {
            let point = &frame.points[px];
            if id == NO_PATCH || !point.is_valid() {
                continue;
            }
            let w = frame.world_from_camera.transform_point(point.xyz());
            if frame.workspace.contains(w) {
                world[px] = Some(w);
                counts[id as usize] += 1;
            }
        }
        // Keep the largest patches up to the wire cap; renumber densely in id order.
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
        PatchMap {
            ids,
            world,
            dense,
            n: order.len(),
            dropped,
            width: frame.width,
            height: ids.len().checked_div(frame.width).unwrap_or(0),
        }
    }

    /// The kept patch of pixel `px`.
    fn patch_at(&self, px: usize) -> Option<usize> {
        let id = self.ids[px];
        if id == NO_PATCH || self.world[px].is_none() {
            return None;
        }
        let d = self.dense[id as usize];
        (d != NO_PATCH).then_some(d as usize)
    }

    /// The points grouped by patch: patch `k` owns `points[starts[k]..starts[k + 1]]`.
    fn group_points(&self) -> (Vec<u32>, Vec<PatchPoint>) {
        let n = self.n;
        let mut starts = vec![0u32; n + 1];
        for px in 0..self.ids.len() {
            if let Some(k) = self.patch_at(px) {
                starts[k + 1] += 1;
            }
        }
        for k in 0..n {
            starts[k + 1] += starts[k];
        }
        let mut fill = starts.clone();
        let mut points = vec![
            PatchPoint {
                xyz: [0.0; 3],
                pixel: 0
            };
            starts[n] as usize
        ];
        for (px, w) in self.world.iter().enumerate() {
            if let (Some(k), Some(w)) = (self.patch_at(px), *w) {
                points[fill[k] as usize] = PatchPoint {
                    xyz: w,
                    pixel: px as u32,
                };
                fill[k] += 1;
            }
        }
        (starts, points)
    }

    /// Borders: a patch pixel with a 4-neighbour outside the patch. The border is occluded
    /// when that neighbour is another patch (or any return) nearer to the camera; an occluded
    /// pixel is charged to the first occluding patch among its neighbours. Patches that share
    /// a border are adjacent.
    fn borders(&self, points: &[PointXYZRGB]) -> Borders {
        let (width, height) = (self.width, self.height);
        let mut total = vec![0u32; self.n];
        let mut occluded_count = vec![0u32; self.n];
        let mut by: std::collections::BTreeMap<(usize, u16), u32> = Default::default();
        let mut adjacent = std::collections::BTreeSet::new();
        for v in 0..height {
            for u in 0..width {
                let px = v * width + u;
                let Some(k) = self.patch_at(px) else { continue };
                let z = points[px].z;
                let mut on_border = false;
                let mut occluded = false;
                let mut occluder = None;
                let neighbours = [
                    (u > 0).then(|| px - 1),
                    (u + 1 < width).then(|| px + 1),
                    (v > 0).then(|| px - width),
                    (v + 1 < height).then(|| px + width),
                ];
                for q in neighbours.into_iter().flatten() {
                    if self.patch_at(q) == Some(k) {
                        continue;
                    }
                    on_border = true;
                    if let Some(j) = self.patch_at(q) {
                        adjacent.insert((k.min(j) as u16, k.max(j) as u16));
                    }
                    if points[q].is_valid() && points[q].z < z - OCCLUSION_STEP {
                        occluded = true;
                        occluder = occluder.or(self.patch_at(q));
                    }
                }
                if on_border {
                    total[k] += 1;
                    occluded_count[k] += u32::from(occluded);
                    if let Some(j) = occluder {
                        *by.entry((k, j as u16)).or_default() += 1;
                    }
                }
            }
        }
        let mut counts: Vec<Vec<(u16, u32)>> = vec![Vec::new(); self.n];
        for ((k, j), pixels) in by {
            counts[k].push((j, pixels));
        }
        let occluders = counts
            .iter()
            .zip(&occluded_count)
            .map(|(c, &occluded)| OccluderRecord::top(c, occluded))
            .collect();
        Borders {
            total,
            occluded: occluded_count,
            occluders,
            edges: adjacent
                .into_iter()
                .map(|(a, b)| EdgeRecord { a, b })
                .collect(),
        }
    }
}

/// Border pixel counts per patch and the adjacency they imply.
struct Borders {
    total: Vec<u32>,
    occluded: Vec<u32>,
    occluders: Vec<[OccluderRecord; PATCH_OCCLUDERS]>,
    edges: Vec<EdgeRecord>,
}

/// Centroid, normal, colour, redness and bounding box of one patch's points (the point range
/// and border fields are left for the caller).
fn patch_record(pts: &[PatchPoint], image: &[PointXYZRGB]) -> PatchRecord {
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
        let c = image[p.pixel as usize].rgba;
        for a in 0..3 {
            rgb[a] += c[a] as f64 / 255.0;
        }
        red += usize::from(is_red(c));
    }
    let m = pts.len() as f64;
    let mean = |v: [f64; 3]| [(v[0] / m) as f32, (v[1] / m) as f32, (v[2] / m) as f32];
    let centroid = mean(sum);
    PatchRecord {
        centroid,
        normal: plane_normal(pts, centroid),
        mean_rgb: mean(rgb),
        redness: (red as f64 / m) as f32,
        bbox_min: lo,
        bbox_max: hi,
        point_start: 0,
        point_count: 0,
        border_total: 0,
        border_occluded: 0,
        hidden_volume: 0.0,
        occluders: [OccluderRecord::NONE; PATCH_OCCLUDERS],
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
    const UP: [f32; 3] = [0.0, 0.0, 1.0];
    if points.len() < 3 {
        return UP;
    }
    crate::preprocess::upward_normal(cov).unwrap_or(UP)
}

#[cfg(test)]
mod tests {
    use super::*;
    use jumble_types::{Aabb, Pose};

    fn frame(points: &[PointXYZRGB], width: usize) -> CameraFrame<'_> {
        CameraFrame {
            points,
            width,
            height: points.len().checked_div(width).unwrap_or(0),
            intrinsics: jumble_types::Intrinsics::KINECT_V1,
            world_from_camera: Pose::IDENTITY,
            workspace: Aabb::new([-10.0; 3], [10.0; 3]),
            table_z: 0.0,
        }
    }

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
        let set = build_patches(&frame(&pts, 6), &ids, 1);
        assert_eq!(set.patches.len(), 2);
        assert_eq!(set.edges, vec![EdgeRecord { a: 0, b: 1 }]);
        let (left, right) = (&set.patches[0], &set.patches[1]);
        assert_eq!(left.point_count, 12);
        assert!(left.redness > 0.99 && right.redness < 0.01);
        // The left patch is farther: its border column next to the right patch is occluded.
        assert_eq!(left.border_occluded, 4);
        assert_eq!(right.border_occluded, 0);
        // The right patch is the one in front.
        assert_eq!(
            left.occluders[0],
            OccluderRecord {
                patch: 1,
                pixels: 4
            }
        );
        assert!(left.occluders[1..].iter().all(OccluderRecord::is_none));
        assert!(right.occluders.iter().all(OccluderRecord::is_none));
        assert!(left.normal[2] > 0.99 || left.normal[2] < -0.99 || left.normal == [0.0, 0.0, 1.0]);
    }

    #[test]
    fn the_points_alone_are_the_full_set_less_its_borders() {
        let (pts, ids) = scene();
        let full = build_patches(&frame(&pts, 6), &ids, 1);
        let points = build_patch_points(&frame(&pts, 6), &ids, 1);
        assert!(points.edges.is_empty());
        assert_eq!(points.points, full.points);
        assert_eq!(points.patches.len(), full.patches.len());
        for (p, f) in points.patches.iter().zip(&full.patches) {
            assert_eq!((p.border_total, p.border_occluded), (0, 0));
            assert!(p.occluders.iter().all(OccluderRecord::is_none));
            let without_borders = PatchRecord {
                border_total: 0,
                border_occluded: 0,
                occluders: p.occluders,
                ..*f
            };
            assert_eq!(*p, without_borders);
        }
    }

    #[test]
    fn small_patches_and_outside_points_are_dropped() {
        let (mut pts, ids) = scene();
        let set = build_patches(&frame(&pts, 6), &ids, 13);
        assert!(set.patches.is_empty());
        for p in pts.iter_mut() {
            *p = PointXYZRGB::INVALID;
        }
        let set = build_patches(&frame(&pts, 6), &ids, 1);
        assert!(set.patches.is_empty() && set.points.is_empty());
    }

    #[test]
    fn mismatched_sizes_do_not_panic() {
        let (pts, ids) = scene();
        let set = build_patches(&frame(&pts, 6), &ids[..5], 1);
        assert!(set.patches.len() <= 2);
        let set = build_patches(&frame(&pts, 0), &ids, 1);
        assert!(set.edges.is_empty());
    }

    #[test]
    fn points_beyond_the_cap_are_thinned_evenly_and_the_statistics_kept() {
        let (pts, ids) = scene();
        let mut set = build_patches(&frame(&pts, 6), &ids, 1);
        let before = set.patches.clone();
        set.thin_to(24);
        assert_eq!(set.thinned_points, 0, "within the cap nothing changes");
        for max in [5, 7, 10, 23] {
            let mut thin = set.clone();
            thin.thin_to(max);
            assert!(
                thin.points.len() <= max,
                "{} points for a cap of {max}",
                thin.points.len()
            );
            assert_eq!(thin.thinned_points, 24 - thin.points.len());
            let mut next = 0;
            for (p, full) in thin.patches.iter().zip(&before) {
                assert_eq!(p.point_start as usize, next, "patches stay contiguous");
                assert!(p.point_count >= 1 && p.point_count <= full.point_count);
                next += p.point_count as usize;
                // Each patch keeps its own points, and its statistics of all of them.
                let own = &set.points[full.point_start as usize..][..full.point_count as usize];
                let kept = &thin.points[p.point_start as usize..][..p.point_count as usize];
                assert!(kept.iter().all(|k| own.contains(k)));
                assert_eq!(p.centroid, full.centroid);
                assert_eq!(p.border_total, full.border_total);
            }
            assert_eq!(next, thin.points.len());
        }
    }
}
