//! Oversegmentation by region growing into smooth, colour-consistent patches.
//!
//! A region grows over 4-neighbours that are on the same surface (depth step within the
//! continuity limit), whose normal is close to the neighbour it is reached from *and* to the
//! region's mean normal (so a region cannot creep around a brick edge in small steps), and whose
//! colour is close to the region's mean colour (so it cannot drift across a gradual colour
//! change). Seeds are taken from flat pixels first (curvature below `seed_curvature`), so regions
//! start inside faces rather than on edges. Pixels without a normal are then attached to a
//! neighbouring region of the same colour on the same surface. Tiny fragments (crease bands,
//! noise) are merged into the colour-compatible neighbour with the longest shared border, or
//! dropped when there is none: a patch must almost never straddle two objects, because the MCMC
//! can join patches but never split one.

use jumble_types::PointXYZRGB;
use jumble_types::belief::MAX_PATCHES;

use crate::normals::NormalScratch;
use crate::preprocess::{Preprocessed, dot};
use crate::{NO_PATCH, PerceptionConfig};

const UNSET: u32 = u32::MAX;

/// Scratch of the region growing (reused across frames).
#[derive(Clone, Debug, Default)]
pub struct SegmentScratch {
    label: Vec<u32>,
    queue: Vec<u32>,
    count: Vec<u32>,
    normal_sum: Vec<[f32; 3]>,
    colour_sum: Vec<[f32; 3]>,
    parent: Vec<u32>,
    links: Vec<(u32, u32)>,
    dense: Vec<u16>,
}

/// How many patches were made and how many were dropped for the message cap.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SegmentResult {
    pub n_patches: usize,
    pub dropped: usize,
}

#[inline]
pub(crate) fn rgb(p: &PointXYZRGB) -> [f32; 3] {
    [
        p.rgba[0] as f32 * (1.0 / 255.0),
        p.rgba[1] as f32 * (1.0 / 255.0),
        p.rgba[2] as f32 * (1.0 / 255.0),
    ]
}

#[inline]
fn dist2(a: [f32; 3], b: [f32; 3]) -> f32 {
    let d = [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    dot(d, d)
}

fn find(parent: &mut [u32], mut x: u32) -> u32 {
    while parent[x as usize] != x {
        let p = parent[x as usize];
        parent[x as usize] = parent[p as usize];
        x = p;
    }
    x
}

/// Segment the foreground into patches and write the full-image patch map (`NO_PATCH` where
/// there is none, dense ids 0..n in raster order of each patch's first pixel).
pub fn segment(
    cfg: &PerceptionConfig,
    points: &[PointXYZRGB],
    pre: &Preprocessed,
    ns: &NormalScratch,
    s: &mut SegmentScratch,
    patch_of_pixel: &mut Vec<u16>,
) -> SegmentResult {
    let width = pre.width;
    patch_of_pixel.clear();
    patch_of_pixel.resize(pre.width * pre.height, NO_PATCH);
    let Some(roi) = pre.roi else {
        return SegmentResult::default();
    };
    let (rw, rh) = (ns.rw, ns.rh);
    let n = rw * rh;
    s.label.clear();
    s.label.resize(n, UNSET);
    s.count.clear();
    s.normal_sum.clear();
    s.colour_sum.clear();
    let cos_pixel = cfg.pixel_normal_angle_deg.to_radians().cos();
    let cos_region = cfg.region_normal_angle_deg.to_radians().cos();
    let colour2 = cfg.colour_distance * cfg.colour_distance;
    let full = |i: usize| (roi.v0 + i / rw) * width + roi.u0 + i % rw;

    // 1. Region growing from flat seeds first, then from any pixel with a normal.
    for pass in 0..2 {
        for seed in 0..n {
            if s.label[seed] != UNSET || !ns.valid[seed] {
                continue;
            }
            if pass == 0 && ns.curvature[seed] > cfg.seed_curvature {
                continue;
            }
            let region = s.count.len() as u32;
            s.label[seed] = region;
            s.count.push(1);
            s.normal_sum.push(ns.normal[seed]);
            s.colour_sum.push(rgb(&points[full(seed)]));
            s.queue.clear();
            s.queue.push(seed as u32);
            let mut head = 0;
            while head < s.queue.len() {
                let i = s.queue[head] as usize;
                head += 1;
                let p = points[full(i)];
                let limit = cfg.depth_step_limit(p.z);
                let (x, y) = (i % rw, i / rw);
                let nbrs = [
                    (x > 0).then(|| i - 1),
                    (x + 1 < rw).then(|| i + 1),
                    (y > 0).then(|| i - rw),
                    (y + 1 < rh).then(|| i + rw),
                ];
                for j in nbrs.into_iter().flatten() {
                    if s.label[j] != UNSET || !ns.valid[j] {
                        continue;
                    }
                    let q = points[full(j)];
                    if (q.z - p.z).abs() >= limit {
                        continue;
                    }
                    let nq = ns.normal[j];
                    if dot(nq, ns.normal[i]) < cos_pixel {
                        continue;
                    }
                    let r = region as usize;
                    let sum = s.normal_sum[r];
                    let len = dot(sum, sum).sqrt();
                    if dot(nq, sum) < cos_region * len {
                        continue;
                    }
                    let c = rgb(&q);
                    let inv = 1.0 / s.count[r] as f32;
                    let cs = s.colour_sum[r];
                    if dist2(c, [cs[0] * inv, cs[1] * inv, cs[2] * inv]) > colour2 {
                        continue;
                    }
                    s.label[j] = region;
                    s.count[r] += 1;
                    for k in 0..3 {
                        s.normal_sum[r][k] += nq[k];
                        s.colour_sum[r][k] += c[k];
                    }
                    s.queue.push(j as u32);
                }
            }
        }
    }

    // 2. Foreground pixels without a normal join a same-coloured region on the same surface
    //    (multi-source breadth-first from the labelled pixels).
    s.queue.clear();
    for i in 0..n {
        if s.label[i] != UNSET {
            s.queue.push(i as u32);
        }
    }
    let mut head = 0;
    while head < s.queue.len() {
        let i = s.queue[head] as usize;
        head += 1;
        let region = s.label[i] as usize;
        let p = points[full(i)];
        let limit = cfg.depth_step_limit(p.z);
        let (x, y) = (i % rw, i / rw);
        let nbrs = [
            (x > 0).then(|| i - 1),
            (x + 1 < rw).then(|| i + 1),
            (y > 0).then(|| i - rw),
            (y + 1 < rh).then(|| i + rw),
        ];
        for j in nbrs.into_iter().flatten() {
            if s.label[j] != UNSET || !pre.foreground[full(j)] {
                continue;
            }
            let q = points[full(j)];
            if (q.z - p.z).abs() >= limit {
                continue;
            }
            let inv = 1.0 / s.count[region] as f32;
            let cs = s.colour_sum[region];
            let c = rgb(&q);
            if dist2(c, [cs[0] * inv, cs[1] * inv, cs[2] * inv]) > colour2 {
                continue;
            }
            s.label[j] = region as u32;
            s.count[region] += 1;
            for (sum, ck) in s.colour_sum[region].iter_mut().zip(c) {
                *sum += ck;
            }
            s.queue.push(j as u32);
        }
    }

    // 3. Merge small fragments into the colour-compatible neighbour with the longest border.
    let n_regions = s.count.len();
    s.parent.clear();
    s.parent.extend(0..n_regions as u32);
    let min = cfg.min_patch_pixels;
    let merge_colour2 = 2.25 * colour2;
    for _round in 0..3 {
        // Border pixel pairs between a small region and any other region on the same surface.
        s.links.clear();
        for i in 0..n {
            let a = s.label[i];
            if a == UNSET {
                continue;
            }
            let (x, y) = (i % rw, i / rw);
            let z = points[full(i)].z;
            let limit = cfg.depth_step_limit(z);
            for j in [(x + 1 < rw).then(|| i + 1), (y + 1 < rh).then(|| i + rw)]
                .into_iter()
                .flatten()
            {
                let b = s.label[j];
                if b == UNSET {
                    continue;
                }
                let (ra, rb) = (find(&mut s.parent, a), find(&mut s.parent, b));
                if ra == rb || (points[full(j)].z - z).abs() >= limit {
                    continue;
                }
                if s.count[ra as usize] < min {
                    s.links.push((ra, rb));
                }
                if s.count[rb as usize] < min {
                    s.links.push((rb, ra));
                }
            }
        }
        if s.links.is_empty() {
            break;
        }
        s.links.sort_unstable();
        let mut merged_any = false;
        let mut k = 0;
        while k < s.links.len() {
            let small = s.links[k].0;
            // Best neighbour of `small`: longest shared border, then the larger region.
            let mut best: Option<(u32, usize, u32)> = None;
            while k < s.links.len() && s.links[k].0 == small {
                let other = s.links[k].1;
                let mut run = 0usize;
                while k < s.links.len() && s.links[k] == (small, other) {
                    run += 1;
                    k += 1;
                }
                let cs = s.colour_sum[small as usize];
                let co = s.colour_sum[other as usize];
                let (is, io) = (
                    1.0 / s.count[small as usize] as f32,
                    1.0 / s.count[other as usize] as f32,
                );
                let compatible = dist2(
                    [cs[0] * is, cs[1] * is, cs[2] * is],
                    [co[0] * io, co[1] * io, co[2] * io],
                ) <= merge_colour2;
                if !compatible {
                    continue;
                }
                let size = s.count[other as usize];
                let better = match best {
                    None => true,
                    Some((_, r, sz)) => run > r || (run == r && size > sz),
                };
                if better {
                    best = Some((other, run, size));
                }
            }
            let Some((other, _, _)) = best else { continue };
            let (rs, ro) = (find(&mut s.parent, small), find(&mut s.parent, other));
            if rs == ro || s.count[rs as usize] >= min {
                continue;
            }
            // Union into the larger root so that its statistics stay the representative ones.
            let (keep, gone) = if s.count[ro as usize] >= s.count[rs as usize] {
                (ro, rs)
            } else {
                (rs, ro)
            };
            s.parent[gone as usize] = keep;
            s.count[keep as usize] += s.count[gone as usize];
            for c in 0..3 {
                let add = s.colour_sum[gone as usize][c];
                s.colour_sum[keep as usize][c] += add;
            }
            merged_any = true;
        }
        if !merged_any {
            break;
        }
    }

    // 4. Dense ids over the kept patches (>= min pixels), the largest MAX_PATCHES of them.
    let mut roots: Vec<(u32, u32)> = Vec::new(); // (root, size) in raster order of first pixel
    s.dense.clear();
    s.dense.resize(n_regions, NO_PATCH);
    const SEEN: u16 = NO_PATCH - 1;
    for i in 0..n {
        let a = s.label[i];
        if a == UNSET {
            continue;
        }
        let r = find(&mut s.parent, a);
        if s.dense[r as usize] == NO_PATCH {
            s.dense[r as usize] = SEEN;
            if s.count[r as usize] >= min {
                roots.push((r, s.count[r as usize]));
            }
        }
    }
    let dropped = roots.len().saturating_sub(MAX_PATCHES);
    if dropped > 0 {
        let mut by_size: Vec<usize> = (0..roots.len()).collect();
        by_size.sort_by(|&a, &b| roots[b].1.cmp(&roots[a].1).then(a.cmp(&b)));
        let mut keep = vec![false; roots.len()];
        for &k in by_size.iter().take(MAX_PATCHES) {
            keep[k] = true;
        }
        let mut k = 0;
        roots.retain(|_| {
            let kept = keep[k];
            k += 1;
            kept
        });
    }
    for d in s.dense.iter_mut() {
        *d = NO_PATCH;
    }
    for (id, &(r, _)) in roots.iter().enumerate() {
        s.dense[r as usize] = id as u16;
    }
    for i in 0..n {
        let a = s.label[i];
        if a == UNSET {
            continue;
        }
        let r = find(&mut s.parent, a);
        patch_of_pixel[full(i)] = s.dense[r as usize];
    }
    SegmentResult {
        n_patches: roots.len(),
        dropped,
    }
}
