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
use crate::{NO_PATCH, PerceptionConfig, ThinFallback};

const UNSET: u32 = u32::MAX;

/// Scratch of the region growing (reused across frames).
#[derive(Clone, Debug, Default)]
pub struct SegmentScratch {
    pixels: RectPixels,
    label: Vec<u32>,
    queue: Vec<u32>,
    count: Vec<u32>,
    normal_sum: Vec<[f32; 3]>,
    colour_sum: Vec<[f32; 3]>,
    /// Per region: its mean colour while pixels without a normal join.
    mean: Vec<[f32; 3]>,
    parent: Vec<u32>,
    /// (fragment, other region, border pixel pairs) of one merging round, sorted.
    links: Vec<(u32, u32, u32)>,
    /// Per region: its root in this merging round.
    root: Vec<u32>,
    /// The region borders at pixel level, gathered once before the merging rounds.
    borders: Borders,
    /// Per region root: border pixels (thin-fragment test), and whether it is a thin fragment
    /// in this merging round.
    border: Vec<u32>,
    thin: Vec<bool>,
    dense: Vec<u16>,
    /// Border pixel pairs between regions for the continuity merge, and the region pairs it
    /// joins (mean colour difference, a, b).
    seams: Vec<Seam>,
    joins: Vec<(f32, u32, u32)>,
}

/// Where the regions meet, pixel by pixel, as the merging rounds need it: merging only unites
/// regions, so a pixel inside its region stays inside, and the border pixel pairs between two
/// merged regions are the sums of their parts' (the rounds then work on regions, not pixels).
#[derive(Clone, Debug, Default)]
struct Borders {
    /// Per region: its pixels that stay border pixels whatever merges (on the rectangle's
    /// edge, or next to a pixel of no region).
    fixed: Vec<u32>,
    /// The other border pixels: (region, its four neighbours' regions), each either another
    /// region or its own. Such a pixel is on its region's border while a neighbour's region
    /// has another root.
    open: Vec<(u32, [u32; 4])>,
    /// Neighbouring pixel pairs on one surface in two regions, one entry per pixel pair
    /// (a < b; gathered only when the seams, which are the same pairs, are off), then
    /// (a, b, pixel pairs) per region pair, sorted.
    pairs: Vec<(u32, u32)>,
    contacts: Vec<(u32, u32, u32)>,
}

/// One border pixel pair between regions `a` < `b` (continuity merge): the colour difference
/// b - a a few pixels either side of the border, and the dot of the two pixels' normals (NaN
/// when either has none).
#[derive(Clone, Copy, Debug)]
struct Seam {
    a: u32,
    b: u32,
    colour: [f32; 3],
    normal_dot: f32,
}

/// How many patches were made and how many were dropped for the message cap.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SegmentResult {
    pub n_patches: usize,
    pub dropped: usize,
    /// Thin fragments dropped (`thin_patch_fallback = "drop"`).
    pub dropped_thin: usize,
}

#[inline]
pub(crate) fn rgb(p: &PointXYZRGB) -> [f32; 3] {
    rgb_of(p.rgba)
}

#[inline]
fn rgb_of(rgba: [u8; 4]) -> [f32; 3] {
    [
        rgba[0] as f32 * (1.0 / 255.0),
        rgba[1] as f32 * (1.0 / 255.0),
        rgba[2] as f32 * (1.0 / 255.0),
    ]
}

/// Chromaticity (r, g) / (r + g + b) of a colour; grey for (near) black.
#[inline]
pub(crate) fn chroma(c: [f32; 3]) -> [f32; 2] {
    let s = c[0] + c[1] + c[2];
    if s > 0.05 {
        [c[0] / s, c[1] / s]
    } else {
        [1.0 / 3.0, 1.0 / 3.0]
    }
}

/// The mean of `count` colours summing to `sum`.
#[inline]
fn mean_of(sum: [f32; 3], count: u32) -> [f32; 3] {
    let inv = 1.0 / count as f32;
    [sum[0] * inv, sum[1] * inv, sum[2] * inv]
}

#[inline]
fn dist2(a: [f32; 3], b: [f32; 3]) -> f32 {
    let d = [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    dot(d, d)
}

/// Root of `x` in a union-find forest (with path halving).
pub(crate) fn find(parent: &mut [u32], mut x: u32) -> u32 {
    while parent[x as usize] != x {
        let p = parent[x as usize];
        parent[x as usize] = parent[p as usize];
        x = p;
    }
    x
}

/// The foreground rectangle as a grid: rectangle index to image pixel, and 4-neighbours.
#[derive(Clone, Copy)]
struct Grid {
    width: usize,
    u0: usize,
    v0: usize,
    rw: usize,
    rh: usize,
}

impl Grid {
    /// The image pixels of the rectangle's row `y`.
    #[inline]
    fn row(&self, y: usize) -> std::ops::Range<usize> {
        let start = (self.v0 + y) * self.width + self.u0;
        start..start + self.rw
    }

    /// Left, right, upper and lower neighbour inside the rectangle.
    #[inline]
    fn neighbours(&self, i: usize) -> [Option<usize>; 4] {
        let (x, y) = (i % self.rw, i / self.rw);
        [
            (x > 0).then(|| i - 1),
            (x + 1 < self.rw).then(|| i + 1),
            (y > 0).then(|| i - self.rw),
            (y + 1 < self.rh).then(|| i + self.rw),
        ]
    }
}

/// The rectangle's pixels as the growing steps read them, in rectangle order (one copy per
/// frame, so that the steps read neither the image-sized cloud nor its index arithmetic): the
/// depth with its surface-continuity limit, and the colour.
#[derive(Clone, Debug, Default)]
struct RectPixels {
    depth: Vec<[f32; 2]>,
    rgba: Vec<[u8; 4]>,
    foreground: Vec<bool>,
}

impl RectPixels {
    fn fill(
        &mut self,
        cfg: &PerceptionConfig,
        points: &[PointXYZRGB],
        pre: &Preprocessed,
        grid: Grid,
    ) {
        self.depth.clear();
        self.rgba.clear();
        self.foreground.clear();
        for y in 0..grid.rh {
            let row = grid.row(y);
            for p in &points[row.clone()] {
                self.depth.push([p.z, cfg.depth_step_limit(p.z)]);
                self.rgba.push(p.rgba);
            }
            self.foreground.extend_from_slice(&pre.foreground[row]);
        }
    }
}

/// What the growing steps read: the rectangle's pixels, the grid and the thresholds of the
/// config.
struct Growth<'a> {
    cfg: &'a PerceptionConfig,
    pixels: &'a RectPixels,
    grid: Grid,
    cos_pixel: f32,
    cos_region: f32,
    colour2: f32,
    pixel_scale: f32,
}

impl Growth<'_> {
    #[inline]
    fn colour(&self, i: usize) -> [f32; 3] {
        rgb_of(self.pixels.rgba[i])
    }

    /// Pixels `i` and `j` are on one surface (depth step within the continuity limit of
    /// `i`'s depth).
    #[inline]
    fn same_surface(&self, i: usize, j: usize) -> bool {
        let [z, limit] = self.pixels.depth[i];
        (self.pixels.depth[j][0] - z).abs() < limit
    }
}

impl SegmentScratch {
    /// Room for a rectangle of `n` pixels (see `Perception::reserve`).
    pub(crate) fn reserve(&mut self, n: usize) {
        crate::prefault(&mut self.label, n, UNSET);
        crate::prefault(&mut self.pixels.depth, n, [0.0; 2]);
        crate::prefault(&mut self.pixels.rgba, n, [0; 4]);
        crate::prefault(&mut self.pixels.foreground, n, false);
        crate::prefault(&mut self.queue, n, 0);
    }

    fn reset(&mut self, n: usize) {
        self.label.clear();
        self.label.resize(n, UNSET);
        self.count.clear();
        self.normal_sum.clear();
        self.colour_sum.clear();
    }

    #[inline]
    fn mean_colour(&self, region: usize) -> [f32; 3] {
        mean_of(self.colour_sum[region], self.count[region])
    }
}

/// Segment the foreground into patches and write the full-image patch map (`NO_PATCH` where
/// there is none, dense ids 0..n in raster order of each patch's first pixel). `cfg` is the
/// config at the frame's focal length, `pixel_scale` that focal length over the config's
/// reference one (see `PerceptionConfig::at_focal_length`).
pub fn segment(
    cfg: &PerceptionConfig,
    pixel_scale: f32,
    points: &[PointXYZRGB],
    pre: &Preprocessed,
    ns: &NormalScratch,
    s: &mut SegmentScratch,
    patch_of_pixel: &mut Vec<u16>,
) -> SegmentResult {
    patch_of_pixel.clear();
    patch_of_pixel.resize(pre.width * pre.height, NO_PATCH);
    let Some(roi) = pre.roi else {
        return SegmentResult::default();
    };
    let grid = Grid {
        width: pre.width,
        u0: roi.u0,
        v0: roi.v0,
        rw: ns.rw,
        rh: ns.rh,
    };
    let mut pixels = std::mem::take(&mut s.pixels);
    pixels.fill(cfg, points, pre, grid);
    let growth = Growth {
        cfg,
        pixels: &pixels,
        grid,
        cos_pixel: cfg.pixel_normal_angle_deg.to_radians().cos(),
        cos_region: cfg.region_normal_angle_deg.to_radians().cos(),
        colour2: cfg.colour_distance * cfg.colour_distance,
        pixel_scale,
    };
    s.reset(ns.rw * ns.rh);
    grow_regions(&growth, ns, s);
    attach_pixels_without_normal(&growth, s);
    s.parent.clear();
    s.parent.extend(0..s.count.len() as u32);
    let seams = cfg.seam_colour_distance > 0.0;
    scan_region_borders(&growth, ns, s, seams);
    if seams {
        merge_continuous_seams(&growth, s);
    }
    merge_fragments(&growth, s);
    let result = write_patch_map(&growth, s, patch_of_pixel);
    s.pixels = pixels;
    result
}

/// Region growing from flat seeds first, then from any pixel with a normal.
fn grow_regions(g: &Growth, ns: &NormalScratch, s: &mut SegmentScratch) {
    let n = s.label.len();
    for pass in 0..2 {
        for seed in 0..n {
            if s.label[seed] != UNSET || !ns.valid[seed] {
                continue;
            }
            if pass == 0 && ns.curvature[seed] > g.cfg.seed_curvature {
                continue;
            }
            grow_region(g, ns, s, seed);
        }
    }
}

/// Grow one region breadth-first from `seed` over neighbours on the same surface whose normal
/// is close to the pixel they are reached from and to the region's mean normal, and whose
/// colour is close to the region's mean colour.
fn grow_region(g: &Growth, ns: &NormalScratch, s: &mut SegmentScratch, seed: usize) {
    let region = s.count.len() as u32;
    s.label[seed] = region;
    // The region's sums, and what the tests read of them (updated as each pixel joins).
    let mut count = 1u32;
    let mut normal_sum = ns.normal[seed];
    let mut colour_sum = g.colour(seed);
    let mut normal_len = dot(normal_sum, normal_sum).sqrt();
    let mut mean_colour = mean_of(colour_sum, count);
    s.queue.clear();
    s.queue.push(seed as u32);
    let mut head = 0;
    while head < s.queue.len() {
        let i = s.queue[head] as usize;
        head += 1;
        for j in g.grid.neighbours(i).into_iter().flatten() {
            if s.label[j] != UNSET || !ns.valid[j] || !g.same_surface(i, j) {
                continue;
            }
            let nq = ns.normal[j];
            if dot(nq, ns.normal[i]) < g.cos_pixel {
                continue;
            }
            if dot(nq, normal_sum) < g.cos_region * normal_len {
                continue;
            }
            let c = g.colour(j);
            if dist2(c, mean_colour) > g.colour2 {
                continue;
            }
            s.label[j] = region;
            count += 1;
            for k in 0..3 {
                normal_sum[k] += nq[k];
                colour_sum[k] += c[k];
            }
            normal_len = dot(normal_sum, normal_sum).sqrt();
            mean_colour = mean_of(colour_sum, count);
            s.queue.push(j as u32);
        }
    }
    s.count.push(count);
    s.normal_sum.push(normal_sum);
    s.colour_sum.push(colour_sum);
}

/// Foreground pixels without a normal join a same-coloured region on the same surface
/// (multi-source breadth-first from the labelled pixels).
fn attach_pixels_without_normal(g: &Growth, s: &mut SegmentScratch) {
    // The sources in raster order, only those next to a pixel they could take: the others
    // would take nothing when their turn came (labels are only ever set), so leaving them out
    // changes no pixel's region.
    s.queue.clear();
    let (rw, rh) = (g.grid.rw, g.grid.rh);
    let open = |j: usize| s.label[j] == UNSET && g.pixels.foreground[j];
    for y in 0..rh {
        for x in 0..rw {
            let i = y * rw + x;
            if s.label[i] == UNSET {
                continue;
            }
            let next_to_open = (x > 0 && open(i - 1))
                || (x + 1 < rw && open(i + 1))
                || (y > 0 && open(i - rw))
                || (y + 1 < rh && open(i + rw));
            if next_to_open {
                s.queue.push(i as u32);
            }
        }
    }
    s.mean.clear();
    for r in 0..s.count.len() {
        let mean = s.mean_colour(r);
        s.mean.push(mean);
    }
    let mut head = 0;
    while head < s.queue.len() {
        let i = s.queue[head] as usize;
        head += 1;
        let region = s.label[i] as usize;
        for j in g.grid.neighbours(i).into_iter().flatten() {
            if s.label[j] != UNSET || !g.pixels.foreground[j] || !g.same_surface(i, j) {
                continue;
            }
            let c = g.colour(j);
            if dist2(c, s.mean[region]) > g.colour2 {
                continue;
            }
            s.label[j] = region as u32;
            s.count[region] += 1;
            for (sum, ck) in s.colour_sum[region].iter_mut().zip(c) {
                *sum += ck;
            }
            s.mean[region] = s.mean_colour(region);
            s.queue.push(j as u32);
        }
    }
}

/// Merge small (and, when `thin_patch_width` is on, thin) fragments into the colour-compatible
/// neighbour with the longest border, in up to three rounds (a merged fragment can still be
/// small).
fn merge_fragments(g: &Growth, s: &mut SegmentScratch) {
    for _round in 0..3 {
        cache_roots(s);
        mark_thin_regions(g, s);
        collect_small_borders(g, s);
        if s.links.is_empty() || !merge_small_regions(g, s) {
            break;
        }
    }
    // What is still thin now found no neighbour to join: measured once more for the drop.
    s.thin.clear();
    if g.cfg.thin_patch_fallback == ThinFallback::Drop {
        cache_roots(s);
        mark_thin_regions(g, s);
    }
}

/// How far either side of a border the continuity merge reads the colours (pixels at the
/// reference focal length): past the pixels the camera's blur mixes across the border.
const SEAM_OFFSET: f32 = 2.0;
/// A seam shorter than this many pixel pairs (at the reference focal length) does not merge.
const MIN_SEAM_PAIRS: f32 = 8.0;

/// One pass over the pixels where regions meet, before any merging: `s.borders` (the merging
/// rounds' borders) and, with `seams`, the continuity merge's border pixel pairs `s.seams`.
fn scan_region_borders(g: &Growth, ns: &NormalScratch, s: &mut SegmentScratch, seams: bool) {
    let (rw, rh) = (g.grid.rw, g.grid.rh);
    let offset = (SEAM_OFFSET * g.pixel_scale).round().max(1.0) as usize;
    let b = &mut s.borders;
    b.fixed.clear();
    b.fixed.resize(s.count.len(), 0);
    b.open.clear();
    b.pairs.clear();
    s.seams.clear();
    let label = &s.label;
    for y in 0..rh {
        for x in 0..rw {
            let i = y * rw + x;
            let a = label[i];
            if a == UNSET {
                continue;
            }
            // Left, right, upper, lower; outside the rectangle counts as no region.
            let around = [
                if x > 0 { label[i - 1] } else { UNSET },
                if x + 1 < rw { label[i + 1] } else { UNSET },
                if y > 0 { label[i - rw] } else { UNSET },
                if y + 1 < rh { label[i + rw] } else { UNSET },
            ];
            if around == [a; 4] {
                continue;
            }
            if around.contains(&UNSET) {
                b.fixed[a as usize] += 1;
            } else {
                b.open.push((a, around));
            }
            // The right and the lower neighbour: each pixel pair once. `room`: the pixels
            // `offset` further out on either side are inside the rectangle.
            let forward = [
                (around[1], 1, x >= offset && x + 1 + offset < rw),
                (around[3], rw, y >= offset && y + 1 + offset < rh),
            ];
            for (o, step, room) in forward {
                let j = i + step;
                if o == UNSET || o == a || !g.same_surface(i, j) {
                    continue;
                }
                if seams {
                    s.seams
                        .push(seam(g, ns, label, (i, j), step, room.then_some(offset)));
                } else {
                    b.pairs.push((a.min(o), a.max(o)));
                }
            }
        }
    }
    // The seams are these pixel pairs too: with them on, their order gives the counts.
    b.contacts.clear();
    if seams {
        s.seams.sort_unstable_by_key(|m| (m.a, m.b));
        count_runs(s.seams.iter().map(|m| (m.a, m.b)), &mut b.contacts);
    } else {
        b.pairs.sort_unstable();
        count_runs(b.pairs.iter().copied(), &mut b.contacts);
    }
}

/// (a, b, how many) per run of equal keys of sorted `keys`, appended to `runs`.
fn count_runs(keys: impl Iterator<Item = (u32, u32)>, runs: &mut Vec<(u32, u32, u32)>) {
    for (a, b) in keys {
        match runs.last_mut() {
            Some(last) if (last.0, last.1) == (a, b) => last.2 += 1,
            _ => runs.push((a, b, 1)),
        }
    }
}

/// The seam record of border pixels `i` (region a) and `j` = i + `step` (region b): the colours
/// `offset` pixels further out on either side when both are still in their regions, else
/// the pixels' own.
fn seam(
    g: &Growth,
    ns: &NormalScratch,
    label: &[u32],
    (i, j): (usize, usize),
    step: usize,
    offset: Option<usize>,
) -> Seam {
    let (ra, rb) = (label[i], label[j]);
    let (oi, oj) = match offset {
        Some(offset) => (i - offset * step, j + offset * step),
        None => (i, j),
    };
    let (oi, oj) = if label[oi] == ra && label[oj] == rb {
        (oi, oj)
    } else {
        (i, j)
    };
    let (ci, cj) = (g.colour(oi), g.colour(oj));
    let normal_dot = if ns.valid[i] && ns.valid[j] {
        dot(ns.normal[i], ns.normal[j])
    } else {
        f32::NAN
    };
    let (a, b, colour) = if ra < rb {
        (ra, rb, [cj[0] - ci[0], cj[1] - ci[1], cj[2] - ci[2]])
    } else {
        (rb, ra, [ci[0] - cj[0], ci[1] - cj[1], ci[2] - cj[2]])
    };
    Seam {
        a,
        b,
        colour,
        normal_dot,
    }
}

/// Join neighbouring regions whose common border is a seam inside one surface rather than an
/// edge between two: the colours just either side of it agree (mean difference within
/// `seam_colour_distance`), and so do the normals across it (mean dot within the region normal
/// angle). Region growing compares each pixel with its region's mean colour, so that it cannot
/// drift across a gradual colour change; that cuts a large face under a brightness gradient (a
/// real camera's vignetting, a lamp) into bands whose borders are such seams. Two objects of
/// different colour side by side meet at a colour step, and two faces of one object at a
/// normal step, so neither is a seam. Seams are joined from the most continuous one, in one
/// round.
fn merge_continuous_seams(g: &Growth, s: &mut SegmentScratch) {
    let min_pairs = (MIN_SEAM_PAIRS * g.pixel_scale).max(2.0);
    // `s.seams` comes sorted by region pair from `scan_region_borders`.
    // Per region pair: (mean colour difference, a, b) of the seams that qualify.
    s.joins.clear();
    let limit = g.cfg.seam_colour_distance;
    let mut k = 0;
    while k < s.seams.len() {
        let (a, b) = (s.seams[k].a, s.seams[k].b);
        let end = k + s.seams[k..].partition_point(|m| (m.a, m.b) == (a, b));
        let run = &s.seams[k..end];
        k = end;
        let n = run.len() as f32;
        if n < min_pairs {
            continue;
        }
        let mut colour = [0.0f32; 3];
        let (mut normal_sum, mut normals) = (0.0f32, 0u32);
        for m in run {
            for (sum, c) in colour.iter_mut().zip(m.colour) {
                *sum += c;
            }
            if !m.normal_dot.is_nan() {
                normal_sum += m.normal_dot;
                normals += 1;
            }
        }
        let difference = dot(colour, colour).sqrt() / n;
        let normals_agree = normals > 0 && normal_sum / normals as f32 >= g.cos_region;
        if difference <= limit && normals_agree {
            s.joins.push((difference, a, b));
        }
    }
    s.joins.sort_by(|x, y| x.0.total_cmp(&y.0));
    for k in 0..s.joins.len() {
        let (_, a, b) = s.joins[k];
        let (ra, rb) = (find(&mut s.parent, a), find(&mut s.parent, b));
        if ra != rb {
            join_roots(s, ra, rb);
        }
    }
}

/// Union region roots `ra` != `rb` into the larger one, so that its statistics stay the
/// representative ones; the root kept.
fn join_roots(s: &mut SegmentScratch, ra: u32, rb: u32) -> u32 {
    let (keep, gone) = if s.count[ra as usize] >= s.count[rb as usize] {
        (ra as usize, rb as usize)
    } else {
        (rb as usize, ra as usize)
    };
    s.parent[gone] = keep as u32;
    s.count[keep] += s.count[gone];
    for c in 0..3 {
        let add = s.colour_sum[gone][c];
        s.colour_sum[keep][c] += add;
        let add = s.normal_sum[gone][c];
        s.normal_sum[keep][c] += add;
    }
    keep as u32
}

/// `s.root`: every region's root, fixed until the round's merging starts.
fn cache_roots(s: &mut SegmentScratch) {
    s.root.clear();
    for a in 0..s.count.len() as u32 {
        let r = find(&mut s.parent, a);
        s.root.push(r);
    }
}

/// `s.thin[r]` for every region root thinner than `thin_patch_width` (all false when off): its
/// width 2 pixels / border pixels, a border pixel being one with a 4-neighbour outside the
/// region (or outside the rectangle).
fn mark_thin_regions(g: &Growth, s: &mut SegmentScratch) {
    let n = s.count.len();
    s.thin.clear();
    s.thin.resize(n, false);
    let width = g.cfg.thin_patch_width;
    if width <= 0.0 {
        return;
    }
    s.border.clear();
    s.border.resize(n, 0);
    let (root, b) = (&s.root, &s.borders);
    for (a, &fixed) in b.fixed.iter().enumerate() {
        s.border[root[a] as usize] += fixed;
    }
    for &(a, around) in &b.open {
        let ra = root[a as usize];
        if around.iter().any(|&o| root[o as usize] != ra) {
            s.border[ra as usize] += 1;
        }
    }
    for r in 0..n {
        let border = s.border[r];
        s.thin[r] = border > 0 && (2.0 * s.count[r] as f32 / border as f32) < width;
    }
}

/// Whether region root `r` is a fragment to merge: below `min_patch_pixels`, or thin.
#[inline]
fn is_fragment(g: &Growth, s: &SegmentScratch, r: u32) -> bool {
    s.count[r as usize] < g.cfg.min_patch_pixels || s.thin[r as usize]
}

/// `s.links`, sorted: per fragment ([`is_fragment`]) and other region root, the border pixel
/// pairs between them on the same surface.
fn collect_small_borders(g: &Growth, s: &mut SegmentScratch) {
    s.links.clear();
    for &(a, b, pairs) in &s.borders.contacts {
        let (ra, rb) = (s.root[a as usize], s.root[b as usize]);
        if ra == rb {
            continue;
        }
        if is_fragment(g, s, ra) {
            s.links.push((ra, rb, pairs));
        }
        if is_fragment(g, s, rb) {
            s.links.push((rb, ra, pairs));
        }
    }
    s.links.sort_unstable();
    // One entry per (fragment, other): the region pairs of one root pair summed.
    s.links.dedup_by(|next, kept| {
        let same = (next.0, next.1) == (kept.0, kept.1);
        if same {
            kept.2 += next.2;
        }
        same
    });
}

/// One merging round over `s.links`; whether anything was merged.
fn merge_small_regions(g: &Growth, s: &mut SegmentScratch) -> bool {
    let mut merged_any = false;
    let mut k = 0;
    while k < s.links.len() {
        let small = s.links[k].0;
        let end = k + s.links[k..].partition_point(|l| l.0 == small);
        let mut best = best_neighbour(s, k..end, Compatible::Colour(2.25 * g.colour2));
        if best.is_none()
            && s.thin[small as usize]
            && g.cfg.thin_patch_fallback == ThinFallback::Coplanar
        {
            best = best_neighbour(s, k..end, Compatible::Plane(g.cos_region));
        }
        k = end;
        let Some(other) = best else { continue };
        let (rs, ro) = (find(&mut s.parent, small), find(&mut s.parent, other));
        if rs == ro || !is_fragment(g, s, rs) {
            continue;
        }
        let keep = join_roots(s, ro, rs);
        // A merged thin fragment is measured again next round, not merged twice in this one.
        s.thin[keep as usize] = false;
        merged_any = true;
    }
    merged_any
}

/// What a neighbour must share with a fragment to take it in.
#[derive(Clone, Copy)]
enum Compatible {
    /// A mean colour within this squared distance.
    Colour(f32),
    /// A mean normal within this cosine, whatever the colour.
    Plane(f32),
}

/// Among the links `range` of one small region (one per other region, in its order), the
/// compatible neighbour with the longest shared border, then the larger one.
fn best_neighbour(
    s: &SegmentScratch,
    range: std::ops::Range<usize>,
    compatible: Compatible,
) -> Option<u32> {
    let small = s.links[range.start].0 as usize;
    let mut best: Option<(u32, u32, u32)> = None;
    for &(_, other, run) in &s.links[range] {
        let fits = match compatible {
            Compatible::Colour(colour2) => {
                dist2(s.mean_colour(small), s.mean_colour(other as usize)) <= colour2
            }
            Compatible::Plane(cos) => {
                let (a, b) = (s.normal_sum[small], s.normal_sum[other as usize]);
                let len = (dot(a, a) * dot(b, b)).sqrt();
                len > 0.0 && dot(a, b) >= cos * len
            }
        };
        if !fits {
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
    best.map(|(other, _, _)| other)
}

/// Dense ids over the kept patches (>= `min_patch_pixels`), the largest [`MAX_PATCHES`] of
/// them, in raster order of their first pixel, written into the image-sized patch map.
fn write_patch_map(
    g: &Growth,
    s: &mut SegmentScratch,
    patch_of_pixel: &mut [u16],
) -> SegmentResult {
    let min = g.cfg.min_patch_pixels;
    let n = s.label.len();
    let mut roots: Vec<(u32, u32)> = Vec::new(); // (root, size) in raster order of first pixel
    let mut dropped_thin = 0;
    cache_roots(s);
    s.dense.clear();
    s.dense.resize(s.count.len(), NO_PATCH);
    const SEEN: u16 = NO_PATCH - 1;
    for i in 0..n {
        let a = s.label[i];
        if a == UNSET {
            continue;
        }
        let r = s.root[a as usize];
        if s.dense[r as usize] == NO_PATCH {
            s.dense[r as usize] = SEEN;
            if s.thin.get(r as usize).copied().unwrap_or(false) {
                dropped_thin += 1;
            } else if s.count[r as usize] >= min {
                roots.push((r, s.count[r as usize]));
            }
        }
    }
    let dropped = roots.len().saturating_sub(MAX_PATCHES);
    if dropped > 0 {
        keep_largest(&mut roots, MAX_PATCHES);
    }
    for d in s.dense.iter_mut() {
        *d = NO_PATCH;
    }
    for (id, &(r, _)) in roots.iter().enumerate() {
        s.dense[r as usize] = id as u16;
    }
    // From here on `s.root` maps each region to its patch id.
    for r in s.root.iter_mut() {
        *r = u32::from(s.dense[*r as usize]);
    }
    let grid = g.grid;
    for (y, labels) in s.label.chunks_exact(grid.rw).enumerate() {
        for (out, &a) in patch_of_pixel[grid.row(y)].iter_mut().zip(labels) {
            if a != UNSET {
                *out = s.root[a as usize] as u16;
            }
        }
    }
    SegmentResult {
        n_patches: roots.len(),
        dropped,
        dropped_thin,
    }
}

/// Keep the `cap` largest of the (root, size) entries (the earlier on ties), in their order.
fn keep_largest(roots: &mut Vec<(u32, u32)>, cap: usize) {
    let mut by_size: Vec<usize> = (0..roots.len()).collect();
    by_size.sort_by(|&a, &b| roots[b].1.cmp(&roots[a].1).then(a.cmp(&b)));
    let mut keep = vec![false; roots.len()];
    for &k in by_size.iter().take(cap) {
        keep[k] = true;
    }
    let mut k = 0;
    roots.retain(|_| {
        let kept = keep[k];
        k += 1;
        kept
    });
}
