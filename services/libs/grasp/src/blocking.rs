//! "Blocked way" check (last paragraph of Sec. V-A1): a grasp gets success probability zero if
//! another hypothesis blocks the direct path up from its two contact points, i.e. the way down
//! of the finger outside each contact. As the simulated arm's fingers do, a finger is stopped by
//! what reaches under the flat end of its tip (its footprint eroded by the tip's bevel); what
//! only reaches under the bevel is pushed aside.
//!
//! The scene is indexed once per frame as a coarse xy grid that stores, per cell, the highest
//! point of every patch present in it. A query for a grasp on a hypothesis then scans only the
//! cells under the fingers and skips the hypothesis' own patches, so one index serves every
//! (grasp, hypothesis) pair of the planner's success matrix.

use crate::cloud::{PatchCloud, is_finite_point};
use crate::config::BlockingConfig;
use crate::error::GraspError;
use crate::footprint::cell_index;
use crate::synthesis::GraspCandidate;

/// Per-cell, per-patch maximum heights of the whole scene.
#[derive(Debug, Clone)]
pub struct ObstacleIndex {
    config: BlockingConfig,
    cell_size: f64,
    origin: [i64; 2],
    dims: [u32; 2],
    /// CSR: entries of cell `c` are `entries[offsets[c]..offsets[c + 1]]`.
    offsets: Vec<u32>,
    /// (patch, highest z of that patch in the cell), sorted by patch within a cell.
    entries: Vec<(u32, f32)>,
}

impl ObstacleIndex {
    /// Indexes every finite point of the cloud. A scene wider than `max_cells_per_axis` cells
    /// gets proportionally coarser cells (the check then becomes more conservative).
    pub fn build(cloud: &PatchCloud<'_>, config: &BlockingConfig) -> Self {
        let (mut min_x, mut min_y, mut max_x, mut max_y) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
        for p in cloud.points().iter().filter(|p| is_finite_point(p)) {
            min_x = min_x.min(f64::from(p[0]));
            min_y = min_y.min(f64::from(p[1]));
            max_x = max_x.max(f64::from(p[0]));
            max_y = max_y.max(f64::from(p[1]));
        }
        if min_x > max_x {
            return Self {
                config: config.clone(),
                cell_size: f64::from(config.cell_size),
                origin: [0, 0],
                dims: [0, 0],
                offsets: vec![0],
                entries: Vec::new(),
            };
        }
        let limit = f64::from(config.max_cells_per_axis.max(1));
        let widest = (max_x - min_x).max(max_y - min_y);
        let cell_size = f64::from(config.cell_size).max(widest / (limit - 1.0).max(1.0));
        let origin = [cell_index(min_x, cell_size), cell_index(min_y, cell_size)];
        let dims = [
            (cell_index(max_x, cell_size) - origin[0] + 1).clamp(1, limit as i64) as u32,
            (cell_index(max_y, cell_size) - origin[1] + 1).clamp(1, limit as i64) as u32,
        ];
        let mut keyed: Vec<(u32, u32, f32)> = Vec::with_capacity(cloud.points().len());
        for patch in 0..cloud.patch_count() as u32 {
            let Some(points) = cloud.patch(patch) else {
                continue;
            };
            for p in points.iter().filter(|p| is_finite_point(p)) {
                let cx = (cell_index(f64::from(p[0]), cell_size) - origin[0])
                    .clamp(0, i64::from(dims[0]) - 1);
                let cy = (cell_index(f64::from(p[1]), cell_size) - origin[1])
                    .clamp(0, i64::from(dims[1]) - 1);
                keyed.push((cy as u32 * dims[0] + cx as u32, patch, p[2]));
            }
        }
        keyed.sort_unstable_by_key(|k| (k.0, k.1));
        let cell_count = dims[0] as usize * dims[1] as usize;
        let mut offsets = vec![0u32; cell_count + 1];
        let mut entries: Vec<(u32, f32)> = Vec::new();
        let mut i = 0;
        while i < keyed.len() {
            let (cell, patch, mut z) = keyed[i];
            let mut j = i + 1;
            while j < keyed.len() && keyed[j].0 == cell && keyed[j].1 == patch {
                z = z.max(keyed[j].2);
                j += 1;
            }
            entries.push((patch, z));
            offsets[cell as usize + 1] += 1;
            i = j;
        }
        for c in 0..cell_count {
            offsets[c + 1] += offsets[c];
        }
        Self {
            config: config.clone(),
            cell_size,
            origin,
            dims,
            offsets,
            entries,
        }
    }

    /// Cell size actually used (may exceed the configured one for very wide scenes).
    pub fn cell_size(&self) -> f64 {
        self.cell_size
    }

    /// Whether a patch outside `members` is more than `height_margin` above the grasp height
    /// under the flat end of either fingertip as the fingers come down (in at least `min_cells`
    /// grid cells that may overlap it): for each contact (half the grasp width from the
    /// grasp centre along the closing direction, where the closed fingers touch), the rectangle
    /// from `finger_gap` to `finger_reach` beyond it along the closing line and `finger_radius`
    /// to either side, eroded by `tip_bevel`; or between the fingers, where they would close on
    /// it instead of the hypothesis. `members` must be strictly increasing (as for synthesis).
    pub fn is_blocked(&self, grasp: &GraspCandidate, members: &[u32]) -> Result<bool, GraspError> {
        let mut blocked = false;
        self.scan(grasp, members, &mut |_| {
            blocked = true;
            true
        })?;
        Ok(blocked)
    }

    /// The patches outside `members` that block `grasp` ([`Self::is_blocked`]'s test), sorted
    /// and distinct, into `out` (cleared first), and true; false (and `out` empty) for a grasp
    /// of non-finite geometry, which no move clears. The planner uses them to know which moves
    /// would clear the way.
    pub fn blocking_patches(
        &self,
        grasp: &GraspCandidate,
        members: &[u32],
        out: &mut Vec<u32>,
    ) -> Result<bool, GraspError> {
        out.clear();
        let finite = self.scan(grasp, members, &mut |patch| {
            out.push(patch);
            false
        })?;
        if !finite {
            out.clear();
        }
        out.sort_unstable();
        out.dedup();
        Ok(finite)
    }

    /// Calls `found(patch)` for every patch that blocks `grasp` (a patch may come more than
    /// once) until it returns true. Returns false, having called nothing, for a grasp of
    /// non-finite geometry (blocked whatever moves).
    fn scan(
        &self,
        grasp: &GraspCandidate,
        members: &[u32],
        found: &mut dyn FnMut(u32) -> bool,
    ) -> Result<bool, GraspError> {
        if let Some(position) = members.windows(2).position(|w| w[0] >= w[1]) {
            return Err(GraspError::UnsortedMembers {
                position: position + 1,
                patch: members[position + 1],
            });
        }
        if self.entries.is_empty() {
            return Ok(true);
        }
        // The fingers come down where the arm puts them: symmetric about the grasp centre,
        // `width / 2 + finger_gap` from it along the closing direction (control opens the
        // gripper `2 * finger_gap` wider than the grasp).
        let centre = [f64::from(grasp.centre[0]), f64::from(grasp.centre[1])];
        let half = 0.5 * f64::from(grasp.width);
        let threshold = grasp.grasp_height + self.config.height_margin;
        let (ux, uy) = (f64::from(grasp.yaw.cos()), f64::from(grasp.yaw.sin()));
        if !(centre.iter().all(|v| v.is_finite())
            && half.is_finite()
            && ux.is_finite()
            && threshold.is_finite())
        {
            // A grasp with non-finite geometry cannot be executed safely.
            found(u32::MAX);
            return Ok(false);
        }
        let a = [centre[0] - half * ux, centre[1] - half * uy];
        let b = [centre[0] + half * ux, centre[1] + half * uy];
        let c = &self.config;
        let bevel = f64::from(c.tip_bevel);
        // The flat end's extent beyond a contact along the outward closing direction, and to
        // either side of the closing line.
        let near = f64::from(c.finger_gap) + bevel;
        let far = (f64::from(c.finger_reach) - bevel).max(near);
        let half_width = (f64::from(c.finger_radius) - bevel).max(0.0);
        for (contact, outward) in [(a, [-ux, -uy]), (b, [ux, uy])] {
            let centre = [
                contact[0] + outward[0] * 0.5 * (near + far),
                contact[1] + outward[1] * 0.5 * (near + far),
            ];
            let tip = FlatEnd {
                centre,
                along: outward,
                half_length: 0.5 * (far - near),
                half_width,
            };
            if self.blocks(&tip, threshold, members, found) {
                return Ok(true);
            }
        }
        // Another hypothesis between the fingers is what they would close on instead.
        let between = FlatEnd {
            centre,
            along: [ux, uy],
            half_length: half + f64::from(c.finger_gap),
            half_width: f64::from(c.finger_radius),
        };
        self.blocks(&between, threshold, members, found);
        Ok(true)
    }

    /// Calls `found` for each patch outside `members` higher than `threshold` in at least
    /// `min_cells` cells that may lie under `tip`; true as soon as `found` does.
    fn blocks(
        &self,
        tip: &FlatEnd,
        threshold: f32,
        members: &[u32],
        found: &mut dyn FnMut(u32) -> bool,
    ) -> bool {
        let c = self.cell_size;
        // A cell counts when any part of it may lie under the flat end: its centre within half
        // a (nominal) cell diagonal of it. This also keeps a cloud sparser than the flat end is
        // wide from slipping through it.
        let pad = f64::from(self.config.cell_size).min(c) * std::f64::consts::FRAC_1_SQRT_2;
        let (half_length, half_width) = (tip.half_length + pad, tip.half_width + pad);
        let radius = half_length.hypot(half_width);
        let lo = [
            (cell_index(tip.centre[0] - radius, c) - self.origin[0]).max(0),
            (cell_index(tip.centre[1] - radius, c) - self.origin[1]).max(0),
        ];
        let hi = [
            (cell_index(tip.centre[0] + radius, c) - self.origin[0])
                .min(i64::from(self.dims[0]) - 1),
            (cell_index(tip.centre[1] + radius, c) - self.origin[1])
                .min(i64::from(self.dims[1]) - 1),
        ];
        let [ux, uy] = tip.along;
        let min_cells = self.config.min_cells.max(1);
        // (patch, cells) of the patches met so far.
        let mut counts: Vec<(u32, u32)> = Vec::new();
        for cy in lo[1]..=hi[1] {
            for cx in lo[0]..=hi[0] {
                let px = (self.origin[0] + cx) as f64 * c + 0.5 * c - tip.centre[0];
                let py = (self.origin[1] + cy) as f64 * c + 0.5 * c - tip.centre[1];
                if (px * ux + py * uy).abs() > half_length || (px * uy - py * ux).abs() > half_width
                {
                    continue;
                }
                let cell = cy as usize * self.dims[0] as usize + cx as usize;
                let range = self.offsets[cell] as usize..self.offsets[cell + 1] as usize;
                for &(patch, z) in &self.entries[range] {
                    if z <= threshold || members.binary_search(&patch).is_ok() {
                        continue;
                    }
                    let count = match counts.iter_mut().find(|(p, _)| *p == patch) {
                        Some((_, n)) => {
                            *n += 1;
                            *n
                        }
                        None => {
                            counts.push((patch, 1));
                            1
                        }
                    };
                    if count == min_cells && found(patch) {
                        return true;
                    }
                }
            }
        }
        false
    }
}

/// A rectangle in the wrist plane (the flat end of one fingertip, or the space between the
/// fingers) around `centre`, `along` the (unit) closing direction.
struct FlatEnd {
    centre: [f64; 2],
    along: [f64; 2],
    half_length: f64,
    half_width: f64,
}
