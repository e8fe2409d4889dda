//! The patch graph: per-patch statistics, 2D adjacency with border statistics, 3D neighbours,
//! occlusion relations, per-patch border occlusion and the paper's possible direct connections
//! (Sec. IV: patches that touch in the image, including across occlusion borders, or that are
//! both occluded by a common patch).
//!
//! Borders are found by scanning every row and every column of the foreground rectangle once.
//! Along a line, consecutive valid returns are neighbours when at most `gap_pixels` invalid
//! pixels lie between them: grazing-angle dropouts at brick edges would otherwise cut patches of
//! one brick apart. A patch pixel is a border pixel when such a neighbour belongs to another
//! patch or to no patch, or when the line runs into a longer stretch of invalid pixels; it is
//! occluded when that neighbour is nearer to the camera by more than `occlusion_step`.

use jumble_types::CameraFrame;
use jumble_types::belief::{MAX_EDGES, pair_index};

use crate::normals::NormalScratch;
use crate::preprocess::{Preprocessed, Roi, dot, norm, sub};
use crate::segment::{chroma, rgb};
use crate::{NO_PATCH, PatchInfo, PerceptionConfig};

/// Chromaticity histogram: (r, g) / (r + g + b) on a HIST_SIDE x HIST_SIDE grid.
pub const HIST_SIDE: usize = 6;
pub const HIST_BINS: usize = HIST_SIDE * HIST_SIDE;

/// Statistics of one patch (world frame unless noted).
#[derive(Clone, Debug)]
pub struct PatchSummary {
    pub count: u32,
    pub centroid: [f32; 3],
    /// Least-squares plane normal, oriented towards the camera.
    pub normal: [f32; 3],
    /// Surface variation lambda_min / (lambda_0 + lambda_1 + lambda_2) of the point covariance.
    pub plane_curvature: f32,
    /// Standard deviation along the largest and the middle principal axis (m).
    pub extent: [f32; 2],
    /// Mean pixel curvature (normals stage).
    pub mean_curvature: f32,
    pub mean_rgb: [f32; 3],
    /// Normalised chromaticity histogram.
    pub hist: [f32; HIST_BINS],
    pub bbox_min: [f32; 3],
    pub bbox_max: [f32; 3],
    /// Mean camera-frame depth (m).
    pub depth: f32,
    /// Surface area (m^2): the sum of the pixel footprints, foreshortened by the pixel normals.
    pub area: f32,
    /// Raw moments of the world points: count, x, y, z, xx, xy, xz, yy, yz, zz.
    pub moments: [f64; 10],
    pub border_total: u32,
    pub border_occluded: u32,
}

impl PatchSummary {
    fn empty() -> PatchSummary {
        PatchSummary {
            count: 0,
            centroid: [0.0; 3],
            normal: [0.0, 0.0, 1.0],
            plane_curvature: 0.0,
            extent: [0.0; 2],
            mean_curvature: 0.0,
            mean_rgb: [0.0; 3],
            hist: [0.0; HIST_BINS],
            bbox_min: [f32::INFINITY; 3],
            bbox_max: [f32::NEG_INFINITY; 3],
            depth: 0.0,
            area: 0.0,
            moments: [0.0; 10],
            border_total: 0,
            border_occluded: 0,
        }
    }

    pub fn info(&self) -> PatchInfo {
        PatchInfo {
            pixel_count: self.count,
            centroid: self.centroid,
            normal: self.normal,
            mean_rgb: self.mean_rgb,
            bbox_min: self.bbox_min,
            bbox_max: self.bbox_max,
            border_total: self.border_total,
            border_occluded: self.border_occluded,
        }
    }
}

/// Two patches that touch in the image, with statistics over their border pixel pairs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PatchAdjacency {
    pub a: u16,
    pub b: u16,
    /// Border pixel pairs (one per row/column crossing).
    pub pairs: u32,
    /// Pairs where a (resp. b) is nearer to the camera by more than the occlusion step.
    pub a_front: u32,
    pub b_front: u32,
    /// Pairs bridged across invalid pixels.
    pub bridged: u32,
    /// Sum and sum of squares of the camera depth step z_b - z_a (m).
    pub step_sum: f32,
    pub step_sq: f32,
    /// Sum of RGB distances between the two pixels of each pair.
    pub colour_sum: f32,
    /// Sum of pixel normal dot products, over `normal_pairs` pairs with both normals.
    pub normal_sum: f32,
    pub normal_pairs: u32,
    /// Sum of the mean pixel curvature of each pair.
    pub curvature_sum: f32,
    /// Smallest world-frame distance between the two pixels of a pair (m).
    pub min_distance: f32,
    /// RMS depth step across the border below `neighbour_step`: the patches touch in 3D.
    pub neighbour_3d: bool,
    /// The patch in front along the border (the occluder), if either is.
    pub front: Option<u16>,
}

impl PatchAdjacency {
    fn new(a: u16, b: u16) -> PatchAdjacency {
        PatchAdjacency {
            a,
            b,
            pairs: 0,
            a_front: 0,
            b_front: 0,
            bridged: 0,
            step_sum: 0.0,
            step_sq: 0.0,
            colour_sum: 0.0,
            normal_sum: 0.0,
            normal_pairs: 0,
            curvature_sum: 0.0,
            min_distance: f32::INFINITY,
            neighbour_3d: false,
            front: None,
        }
    }

    pub fn mean_step(&self) -> f32 {
        self.step_sum / self.pairs.max(1) as f32
    }

    pub fn step_std(&self) -> f32 {
        let m = self.mean_step();
        (self.step_sq / self.pairs.max(1) as f32 - m * m)
            .max(0.0)
            .sqrt()
    }

    /// Root-mean-square depth step (m): small for 3D neighbours, large across occlusions.
    pub fn rms_step(&self) -> f32 {
        (self.step_sq / self.pairs.max(1) as f32).max(0.0).sqrt()
    }
}

/// Pair flags (dense upper triangle).
pub const TOUCHING: u8 = 1;
pub const COMMON_OCCLUDER: u8 = 2;
pub const CONNECTION: u8 = 4;
pub const NEIGHBOUR_3D: u8 = 8;
const NO_ADJ: u32 = u32::MAX;

/// The patch graph of one frame (scratch reused across frames).
#[derive(Clone, Debug, Default)]
pub struct PatchGraph {
    pub n: usize,
    pub patches: Vec<PatchSummary>,
    /// Touching pairs, sorted by (a, b).
    pub adjacency: Vec<PatchAdjacency>,
    /// `occluders[k]`: patches that occlude patch k (sorted).
    pub occluders: Vec<Vec<u16>>,
    /// Possible direct connections (a < b), sorted, at most [`MAX_EDGES`].
    pub connections: Vec<(u16, u16)>,
    /// Connections dropped to fit [`MAX_EDGES`].
    pub dropped_connections: usize,
    /// Flags per pair, upper triangle row-major.
    pub flags: Vec<u8>,
    /// [`GraphInput::pixel_scale`] of the frame the graph was built from.
    pub pixel_scale: f32,
    adj_index: Vec<u32>,
    border_flags: Vec<u8>,
    sums: Vec<[f64; 10]>,
}

impl PatchGraph {
    /// Room for a rectangle of `n` pixels (see `Perception::reserve`).
    pub(crate) fn reserve(&mut self, n: usize) {
        crate::prefault(&mut self.border_flags, n, 0);
    }

    #[inline]
    pub fn pair_flags(&self, a: usize, b: usize) -> u8 {
        self.flags[pair_index(self.n, a, b)]
    }

    #[inline]
    pub fn is_connection(&self, a: usize, b: usize) -> bool {
        self.pair_flags(a, b) & CONNECTION != 0
    }

    pub fn adjacency_of(&self, a: usize, b: usize) -> Option<&PatchAdjacency> {
        let k = self.adj_index[pair_index(self.n, a, b)];
        (k != NO_ADJ).then(|| &self.adjacency[k as usize])
    }
}

/// What the graph is built from: the frame, its preprocessing and normals, and the patch map.
pub struct GraphInput<'a> {
    pub cfg: &'a PerceptionConfig,
    pub frame: &'a CameraFrame<'a>,
    pub pre: &'a Preprocessed,
    pub ns: &'a NormalScratch,
    /// Patch id per image pixel, [`NO_PATCH`] where there is none.
    pub patch_of_pixel: &'a [u16],
    /// Patches in the map (ids 0..n).
    pub n: usize,
    /// The frame's focal length over the config's reference one: pixel counts of the features
    /// are normalised by it (lengths) or its square (areas), so that the pair model sees the
    /// same numbers at any resolution.
    pub pixel_scale: f32,
}

const BORDER: u8 = 1;
const OCCLUDED: u8 = 2;

/// Build the patch graph of one segmented frame into `g`.
pub fn build(input: &GraphInput, g: &mut PatchGraph) {
    g.reset(input.n);
    g.pixel_scale = input.pixel_scale;
    let Some(roi) = input.pre.roi else { return };
    if input.n == 0 {
        return;
    }
    g.border_flags.clear();
    g.border_flags.resize(input.ns.rw * input.ns.rh, 0);
    let sums = accumulate_patches(input, roi, g);
    g.summarise_patches(&sums, input.frame.world_from_camera.translation());
    scan_borders(input, roi, g);
    count_border_pixels(input, roi, g);
    g.adjacency.sort_by_key(|e| (e.a, e.b));
    for (k, e) in g.adjacency.iter().enumerate() {
        g.adj_index[pair_index(input.n, e.a as usize, e.b as usize)] = k as u32;
    }
    let occludees = g.relate_neighbours(input.cfg);
    g.select_connections(&occludees);
}

/// Per-patch sums besides the point moments (which stay in the graph's scratch).
struct PatchSums {
    rgb: Vec<[f32; 3]>,
    curvature: Vec<f32>,
    depth: Vec<f32>,
    area: Vec<f32>,
}

impl PatchGraph {
    /// An empty graph of `n` patches: no statistics, relations or connections yet.
    fn reset(&mut self, n: usize) {
        self.n = n;
        self.patches.clear();
        self.patches.resize(n, PatchSummary::empty());
        self.adjacency.clear();
        self.occluders.clear();
        self.occluders.resize(n, Vec::new());
        self.connections.clear();
        self.dropped_connections = 0;
        let n_pairs = n * n.saturating_sub(1) / 2;
        self.flags.clear();
        self.flags.resize(n_pairs, 0);
        self.adj_index.clear();
        self.adj_index.resize(n_pairs, NO_ADJ);
    }

    /// Centroid, plane normal (towards `eye`), shape and the means of each patch from its sums.
    fn summarise_patches(&mut self, sums: &PatchSums, eye: [f32; 3]) {
        for k in 0..self.n {
            let s = self.sums[k];
            let m = s[0].max(1.0);
            let (c, cov) = moments_covariance(&s, m);
            let p = &mut self.patches[k];
            p.count = s[0] as u32;
            p.centroid = [c[0] as f32, c[1] as f32, c[2] as f32];
            let eig = cov.symmetric_eigen();
            let mut order = [0usize, 1, 2];
            order.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
            let l: Vec<f64> = order.iter().map(|&i| eig.eigenvalues[i].max(0.0)).collect();
            let total = l[0] + l[1] + l[2];
            p.plane_curvature = if total > 0.0 {
                (l[0] / total) as f32
            } else {
                0.0
            };
            p.extent = [l[2].sqrt() as f32, l[1].sqrt() as f32];
            let col = eig.eigenvectors.column(order[0]);
            let mut nrm = [col[0] as f32, col[1] as f32, col[2] as f32];
            if !nrm.iter().all(|x| x.is_finite()) || norm(nrm) < 0.5 {
                nrm = [0.0, 0.0, 1.0];
            }
            if dot(nrm, sub(eye, p.centroid)) < 0.0 {
                nrm = [-nrm[0], -nrm[1], -nrm[2]];
            }
            p.normal = nrm;
            let inv = 1.0 / m as f32;
            let rgb = sums.rgb[k];
            p.mean_rgb = [
                (rgb[0] * inv).clamp(0.0, 1.0),
                (rgb[1] * inv).clamp(0.0, 1.0),
                (rgb[2] * inv).clamp(0.0, 1.0),
            ];
            for h in p.hist.iter_mut() {
                *h *= inv;
            }
            p.mean_curvature = sums.curvature[k] * inv;
            p.depth = sums.depth[k] * inv;
            p.area = sums.area[k];
            p.moments = s;
        }
    }

    /// Flags of the touching pairs (3D neighbours), the occlusion relations along their borders;
    /// returns `occludees[k]`, the patches k occludes (sorted).
    fn relate_neighbours(&mut self, cfg: &PerceptionConfig) -> Vec<Vec<u16>> {
        let n = self.n;
        let mut occludees: Vec<Vec<u16>> = vec![Vec::new(); n];
        for e in self.adjacency.iter_mut() {
            let k = pair_index(n, e.a as usize, e.b as usize);
            self.flags[k] |= TOUCHING;
            if e.rms_step() < cfg.neighbour_step {
                self.flags[k] |= NEIGHBOUR_3D;
                e.neighbour_3d = true;
            }
            if e.a_front >= cfg.min_occluding_pixels && e.a_front > e.b_front {
                self.occluders[e.b as usize].push(e.a);
                occludees[e.a as usize].push(e.b);
                e.front = Some(e.a);
            } else if e.b_front >= cfg.min_occluding_pixels && e.b_front > e.a_front {
                self.occluders[e.a as usize].push(e.b);
                occludees[e.b as usize].push(e.a);
                e.front = Some(e.b);
            }
        }
        for list in self.occluders.iter_mut().chain(occludees.iter_mut()) {
            list.sort_unstable();
        }
        occludees
    }

    /// The possible direct connections: touching pairs and pairs occluded by a common patch,
    /// at most [`MAX_EDGES`] of them.
    fn select_connections(&mut self, occludees: &[Vec<u16>]) {
        let n = self.n;
        for list in occludees {
            for (x, &i) in list.iter().enumerate() {
                for &j in &list[x + 1..] {
                    self.flags[pair_index(n, i as usize, j as usize)] |= COMMON_OCCLUDER;
                }
            }
        }
        let mut touching = Vec::new();
        let mut common = Vec::new();
        for a in 0..n {
            for b in a + 1..n {
                let f = self.flags[pair_index(n, a, b)];
                if f & TOUCHING != 0 {
                    touching.push((a as u16, b as u16));
                } else if f & COMMON_OCCLUDER != 0 {
                    common.push((a as u16, b as u16));
                }
            }
        }
        // Over the cap: keep the touching pairs with the longest borders first, then the
        // common-occluder pairs in order.
        if touching.len() + common.len() > MAX_EDGES {
            self.dropped_connections = touching.len() + common.len() - MAX_EDGES;
            let border = |&(a, b): &(u16, u16)| {
                self.adj_index[pair_index(n, a as usize, b as usize)] as usize
            };
            touching.sort_by(|x, y| {
                self.adjacency[border(y)]
                    .pairs
                    .cmp(&self.adjacency[border(x)].pairs)
                    .then(x.cmp(y))
            });
            touching.truncate(MAX_EDGES);
            common.truncate(MAX_EDGES - touching.len());
        }
        self.connections.extend(touching);
        self.connections.extend(common);
        self.connections.sort_unstable();
        for &(a, b) in &self.connections {
            self.flags[pair_index(n, a as usize, b as usize)] |= CONNECTION;
        }
    }
}

/// Per-patch sums over the rectangle: the point moments (world, f64 for the covariance) into
/// `g.sums`, the bounding boxes and chromaticity histograms into `g.patches`, and the colour,
/// curvature, depth and area sums returned.
fn accumulate_patches(input: &GraphInput, roi: Roi, g: &mut PatchGraph) -> PatchSums {
    let (n, pre, ns, points) = (input.n, input.pre, input.ns, input.frame.points);
    g.sums.clear();
    g.sums.resize(n, [0.0; 10]);
    let mut sums = PatchSums {
        rgb: vec![[0.0f32; 3]; n],
        curvature: vec![0.0f32; n],
        depth: vec![0.0f32; n],
        area: vec![0.0f32; n],
    };
    for v in roi.v0..=roi.v1 {
        for u in roi.u0..=roi.u1 {
            let px = v * pre.width + u;
            let id = input.patch_of_pixel[px];
            if id == NO_PATCH {
                continue;
            }
            let k = id as usize;
            let w = pre.world[px];
            add_moments(&mut g.sums[k], w);
            let c = rgb(&points[px]);
            for (sum, ca) in sums.rgb[k].iter_mut().zip(c) {
                *sum += ca;
            }
            let p = &mut g.patches[k];
            for (a, &wa) in w.iter().enumerate() {
                p.bbox_min[a] = p.bbox_min[a].min(wa);
                p.bbox_max[a] = p.bbox_max[a].max(wa);
            }
            let [cr, cg] = chroma(c);
            let bin = |x: f32| ((x * HIST_SIDE as f32) as usize).min(HIST_SIDE - 1);
            p.hist[bin(cr) * HIST_SIDE + bin(cg)] += 1.0;
            let i = ns.index(u, v);
            sums.curvature[k] += if ns.valid[i] { ns.curvature[i] } else { 0.0 };
            let pt = points[px];
            sums.depth[k] += pt.z;
            // Footprint of the pixel on the surface: (z / f)^2 / cos(angle to the ray).
            let cos = if ns.valid[i] {
                (dot(ns.normal[i], pt.xyz()) / norm(pt.xyz()).max(1e-6))
                    .abs()
                    .max(0.2)
            } else {
                1.0
            };
            let foot = pt.z / input.cfg.focal_px;
            sums.area[k] += foot * foot / cos;
        }
    }
    sums
}

/// Add point `w` to the moment sums `[count, x, y, z, xx, xy, xz, yy, yz, zz]`.
#[inline]
fn add_moments(s: &mut [f64; 10], w: [f32; 3]) {
    let (x, y, z) = (w[0] as f64, w[1] as f64, w[2] as f64);
    s[0] += 1.0;
    s[1] += x;
    s[2] += y;
    s[3] += z;
    s[4] += x * x;
    s[5] += x * y;
    s[6] += x * z;
    s[7] += y * y;
    s[8] += y * z;
    s[9] += z * z;
}

/// Borders, row by row and column by column over the rectangle plus a margin.
fn scan_borders(input: &GraphInput, roi: Roi, g: &mut PatchGraph) {
    let (width, height) = (input.pre.width, input.pre.height);
    let margin = input.cfg.gap_pixels as usize + 1;
    let (ua, ub) = (
        roi.u0.saturating_sub(margin),
        (roi.u1 + margin).min(width - 1),
    );
    let (va, vb) = (
        roi.v0.saturating_sub(margin),
        (roi.v1 + margin).min(height - 1),
    );
    for v in roi.v0..=roi.v1 {
        scan_line(input, g, (ua..=ub).map(|u| v * width + u), ua == 0);
    }
    for u in roi.u0..=roi.u1 {
        scan_line(input, g, (va..=vb).map(|v| v * width + u), va == 0);
    }
}

/// Each patch's border pixels, and how many of them are occluded.
fn count_border_pixels(input: &GraphInput, roi: Roi, g: &mut PatchGraph) {
    for v in roi.v0..=roi.v1 {
        for u in roi.u0..=roi.u1 {
            let id = input.patch_of_pixel[v * input.pre.width + u];
            if id == NO_PATCH {
                continue;
            }
            let f = g.border_flags[input.ns.index(u, v)];
            let p = &mut g.patches[id as usize];
            p.border_total += u32::from(f & BORDER != 0);
            p.border_occluded += u32::from(f & OCCLUDED != 0);
        }
    }
}

/// Centroid and covariance from point moment sums `[count, x, y, z, xx, xy, xz, yy, yz, zz]`,
/// normalised by `m`.
pub(crate) fn moments_covariance(s: &[f64; 10], m: f64) -> ([f64; 3], nalgebra::Matrix3<f64>) {
    let c = [s[1] / m, s[2] / m, s[3] / m];
    let cov = nalgebra::Matrix3::new(
        s[4] / m - c[0] * c[0],
        s[5] / m - c[0] * c[1],
        s[6] / m - c[0] * c[2],
        s[5] / m - c[0] * c[1],
        s[7] / m - c[1] * c[1],
        s[8] / m - c[1] * c[2],
        s[6] / m - c[0] * c[2],
        s[8] / m - c[1] * c[2],
        s[9] / m - c[2] * c[2],
    );
    (c, cov)
}

fn scan_line(
    ctx: &GraphInput,
    g: &mut PatchGraph,
    pixels: impl Iterator<Item = usize>,
    starts_at_image_edge: bool,
) {
    let gap = ctx.cfg.gap_pixels as usize;
    let mut prev: Option<(usize, usize)> = None; // (position, pixel)
    let mut last_pos = 0usize;
    for (pos, px) in pixels.enumerate() {
        last_pos = pos;
        if !ctx.pre.valid[px] {
            continue;
        }
        match prev {
            Some((ppos, ppx)) if pos - ppos - 1 <= gap => {
                handle_pair(ctx, g, ppx, px, pos - ppos > 1);
            }
            Some((_, ppx)) => {
                mark(ctx, g, ppx, BORDER);
                mark(ctx, g, px, BORDER);
            }
            None if pos > 0 || !starts_at_image_edge => mark(ctx, g, px, BORDER),
            None => {}
        }
        prev = Some((pos, px));
    }
    if let Some((ppos, ppx)) = prev
        && ppos < last_pos
    {
        mark(ctx, g, ppx, BORDER);
    }
}

#[inline]
fn mark(ctx: &GraphInput, g: &mut PatchGraph, px: usize, flag: u8) {
    if ctx.patch_of_pixel[px] == NO_PATCH {
        return;
    }
    let (u, v) = (px % ctx.pre.width, px / ctx.pre.width);
    let i = ctx.ns.index(u, v);
    g.border_flags[i] |= flag;
}

fn handle_pair(ctx: &GraphInput, g: &mut PatchGraph, p: usize, q: usize, bridged: bool) {
    let (ip, iq) = (ctx.patch_of_pixel[p], ctx.patch_of_pixel[q]);
    if ip == iq {
        return;
    }
    let (zp, zq) = (ctx.frame.points[p].z, ctx.frame.points[q].z);
    let step = ctx.cfg.occlusion_step;
    let p_occluded = zq < zp - step;
    let q_occluded = zp < zq - step;
    mark(ctx, g, p, BORDER | if p_occluded { OCCLUDED } else { 0 });
    mark(ctx, g, q, BORDER | if q_occluded { OCCLUDED } else { 0 });
    if ip == NO_PATCH || iq == NO_PATCH {
        return;
    }
    // Orient the pair as (a, b) with a < b.
    let (a, b, pa, pb) = if ip < iq {
        (ip, iq, p, q)
    } else {
        (iq, ip, q, p)
    };
    let k = pair_index(ctx.n, a as usize, b as usize);
    if g.adj_index[k] == NO_ADJ {
        g.adj_index[k] = g.adjacency.len() as u32;
        g.adjacency.push(PatchAdjacency::new(a, b));
    }
    let width = ctx.pre.width;
    let (ia, ib) = (
        ctx.ns.index(pa % width, pa / width),
        ctx.ns.index(pb % width, pb / width),
    );
    let (za, zb) = (ctx.frame.points[pa].z, ctx.frame.points[pb].z);
    let ca = rgb(&ctx.frame.points[pa]);
    let cb = rgb(&ctx.frame.points[pb]);
    let dc = sub(ca, cb);
    let dist = norm(sub(ctx.pre.world[pa], ctx.pre.world[pb]));
    let e = &mut g.adjacency[g.adj_index[k] as usize];
    e.pairs += 1;
    e.a_front += u32::from(za < zb - step);
    e.b_front += u32::from(zb < za - step);
    e.bridged += u32::from(bridged);
    let d = zb - za;
    e.step_sum += d;
    e.step_sq += d * d;
    e.colour_sum += norm(dc);
    if ctx.ns.valid[ia] && ctx.ns.valid[ib] {
        e.normal_sum += dot(ctx.ns.normal[ia], ctx.ns.normal[ib]);
        e.normal_pairs += 1;
    }
    let curv = |i: usize| {
        if ctx.ns.valid[i] {
            ctx.ns.curvature[i]
        } else {
            1.0
        }
    };
    e.curvature_sum += 0.5 * (curv(ia) + curv(ib));
    e.min_distance = e.min_distance.min(dist);
}
