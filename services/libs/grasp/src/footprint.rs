//! A hypothesis' projection onto the wrist plane (the paper's X-hat) as an occupancy bitmap on
//! a world-aligned grid, with exact grid traversal of rays and segments.

use serde::Serialize;

/// Occupied cells of the projected cloud. Cell (i, j) covers
/// `[i * cell, (i + 1) * cell) x [j * cell, (j + 1) * cell)` in world x, y.
///
/// Serialisable for inspection only: deserialising could break the bitmap's invariants.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Footprint {
    cell_size: f64,
    /// Global index of the bitmap's lower-left cell.
    origin: [i64; 2],
    dims: [u32; 2],
    /// Row-major (y outer) bitset.
    occupied: Vec<u64>,
    occupied_count: u32,
}

/// Global cell index of a coordinate; the one definition used everywhere so that footprints,
/// traversal and synthesis agree on boundaries.
pub(crate) fn cell_index(coordinate: f64, cell_size: f64) -> i64 {
    // floor() without SSE4.1 is a libm call; truncate-and-correct is the same for finite
    // values and saturates like `as` for huge ones.
    let scaled = coordinate / cell_size;
    let truncated = scaled as i64;
    if (truncated as f64) > scaled {
        // Saturating: below i64::MIN (a coordinate of -1e30 m) stays there.
        truncated.saturating_sub(1)
    } else {
        truncated
    }
}

impl Footprint {
    /// An empty bitmap covering `dims` cells starting at global cell `origin`.
    pub(crate) fn empty(cell_size: f64, origin: [i64; 2], dims: [u32; 2]) -> Self {
        let cells = dims[0] as usize * dims[1] as usize;
        Self {
            cell_size,
            origin,
            dims,
            occupied: vec![0; cells.div_ceil(64)],
            occupied_count: 0,
        }
    }

    /// Marks a cell given by its local (bitmap) coordinates; ignores cells outside.
    pub(crate) fn mark_local(&mut self, local_x: u32, local_y: u32) {
        if local_x >= self.dims[0] || local_y >= self.dims[1] {
            return;
        }
        let bit = local_y as usize * self.dims[0] as usize + local_x as usize;
        let word = &mut self.occupied[bit / 64];
        let mask = 1u64 << (bit % 64);
        if *word & mask == 0 {
            *word |= mask;
            self.occupied_count += 1;
        }
    }

    pub fn cell_size(&self) -> f64 {
        self.cell_size
    }

    pub fn occupied_count(&self) -> u32 {
        self.occupied_count
    }

    /// Projected area covered by occupied cells (m^2).
    pub fn area(&self) -> f64 {
        f64::from(self.occupied_count) * self.cell_size * self.cell_size
    }

    /// Axis-aligned bounds of the bitmap in world coordinates: `[min_x, min_y, max_x, max_y]`.
    pub fn bounds(&self) -> [f64; 4] {
        let c = self.cell_size;
        [
            self.origin[0] as f64 * c,
            self.origin[1] as f64 * c,
            (self.origin[0] + i64::from(self.dims[0])) as f64 * c,
            (self.origin[1] + i64::from(self.dims[1])) as f64 * c,
        ]
    }

    /// The footprint's extent along the unit direction `dir`: the distance between the centres
    /// of its two occupied cells farthest apart along it (0 when it has at most one cell). From
    /// cell centres, so it errs short by up to one cell, never long.
    pub fn extent_along(&self, dir: [f64; 2]) -> f64 {
        let c = self.cell_size;
        let width = self.dims[0] as usize;
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for (w, &word) in self.occupied.iter().enumerate() {
            let mut bits = word;
            while bits != 0 {
                let bit = w * 64 + bits.trailing_zeros() as usize;
                bits &= bits - 1;
                let x = (self.origin[0] + (bit % width) as i64) as f64 + 0.5;
                let y = (self.origin[1] + (bit / width) as i64) as f64 + 0.5;
                let along = (x * dir[0] + y * dir[1]) * c;
                lo = lo.min(along);
                hi = hi.max(along);
            }
        }
        if hi >= lo { hi - lo } else { 0.0 }
    }

    /// Whether the global cell is occupied.
    pub fn contains_cell(&self, cell_x: i64, cell_y: i64) -> bool {
        let local_x = cell_x - self.origin[0];
        let local_y = cell_y - self.origin[1];
        if local_x < 0
            || local_y < 0
            || local_x >= i64::from(self.dims[0])
            || local_y >= i64::from(self.dims[1])
        {
            return false;
        }
        let bit = local_y as usize * self.dims[0] as usize + local_x as usize;
        self.occupied[bit / 64] & (1u64 << (bit % 64)) != 0
    }

    /// Whether the world point (x, y) falls in an occupied cell.
    pub fn contains_point(&self, x: f64, y: f64) -> bool {
        self.contains_cell(cell_index(x, self.cell_size), cell_index(y, self.cell_size))
    }

    /// Whether the segment a-b (world xy) passes through an occupied cell.
    pub fn intersects_segment(&self, a: [f64; 2], b: [f64; 2]) -> bool {
        let d = [b[0] - a[0], b[1] - a[1]];
        let length = d[0].hypot(d[1]);
        if !(length.is_finite() && a[0].is_finite() && a[1].is_finite()) {
            return false;
        }
        if length < 1e-12 {
            return self.contains_point(a[0], a[1]);
        }
        let dir = [d[0] / length, d[1] / length];
        let mut hit = false;
        self.traverse(a, dir, length, |cx, cy, _, _| {
            hit = self.contains_cell(cx, cy);
            !hit
        });
        hit
    }

    /// Distance along the unit ray from `origin` to where it leaves the last occupied cell it
    /// crosses (the far edge of the footprint along the ray); `None` if it crosses none.
    pub fn last_exit_along_ray(&self, origin: [f64; 2], dir: [f64; 2]) -> Option<f64> {
        let b = self.bounds();
        // Longer than any chord of the bitmap from any point inside or near it.
        let reach = (b[2] - b[0]).hypot(b[3] - b[1])
            + (origin[0] - b[0]).abs().max((origin[0] - b[2]).abs())
            + (origin[1] - b[1]).abs().max((origin[1] - b[3]).abs());
        let mut last = None;
        self.traverse(origin, dir, reach, |cx, cy, _, t_exit| {
            if self.contains_cell(cx, cy) {
                last = Some(t_exit);
            }
            true
        });
        last
    }

    /// Visits, in order, the bitmap cells crossed by `origin + t * dir` for `t` in
    /// `[0, t_max]` (dir a unit vector), with the entry and exit parameters of each cell
    /// (Amanatides & Woo grid traversal). `visit` returns false to stop.
    fn traverse(
        &self,
        origin: [f64; 2],
        dir: [f64; 2],
        t_max: f64,
        mut visit: impl FnMut(i64, i64, f64, f64) -> bool,
    ) {
        let bounds = self.bounds();
        // Clip the parameter range to the bitmap's bounds (slab method).
        let (mut t0, mut t1) = (0.0f64, t_max);
        for axis in 0..2 {
            let (lo, hi) = (bounds[axis], bounds[axis + 2]);
            if dir[axis].abs() < 1e-15 {
                if origin[axis] < lo || origin[axis] >= hi {
                    return;
                }
            } else {
                let ta = (lo - origin[axis]) / dir[axis];
                let tb = (hi - origin[axis]) / dir[axis];
                t0 = t0.max(ta.min(tb));
                t1 = t1.min(ta.max(tb));
            }
        }
        // Also catches NaN parameters.
        if t0
            .partial_cmp(&t1)
            .is_none_or(|o| o == std::cmp::Ordering::Greater)
        {
            return;
        }
        let c = self.cell_size;
        let lo_cell = [self.origin[0], self.origin[1]];
        let hi_cell = [
            self.origin[0] + i64::from(self.dims[0]) - 1,
            self.origin[1] + i64::from(self.dims[1]) - 1,
        ];
        let start = [origin[0] + dir[0] * t0, origin[1] + dir[1] * t0];
        let mut cell = [0i64; 2];
        let mut step = [0i64; 2];
        let mut t_next = [f64::INFINITY; 2];
        let mut t_delta = [f64::INFINITY; 2];
        for axis in 0..2 {
            cell[axis] = cell_index(start[axis], c).clamp(lo_cell[axis], hi_cell[axis]);
            if dir[axis] > 1e-15 {
                step[axis] = 1;
                t_next[axis] = ((cell[axis] + 1) as f64 * c - origin[axis]) / dir[axis];
                t_delta[axis] = c / dir[axis];
            } else if dir[axis] < -1e-15 {
                step[axis] = -1;
                t_next[axis] = (cell[axis] as f64 * c - origin[axis]) / dir[axis];
                t_delta[axis] = -c / dir[axis];
            }
        }
        let mut t_enter = t0;
        let max_steps = u64::from(self.dims[0]) + u64::from(self.dims[1]) + 2;
        for _ in 0..max_steps {
            let axis = if t_next[0] <= t_next[1] { 0 } else { 1 };
            let t_exit = t_next[axis].min(t1).max(t_enter);
            if !visit(cell[0], cell[1], t_enter, t_exit) || t_exit >= t1 {
                return;
            }
            cell[axis] += step[axis];
            if cell[axis] < lo_cell[axis] || cell[axis] > hi_cell[axis] {
                return;
            }
            t_enter = t_exit;
            t_next[axis] += t_delta[axis];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 10 x 4 cell rectangle of 1 cm cells with its lower-left corner at the world origin.
    fn rectangle() -> Footprint {
        let mut f = Footprint::empty(0.01, [0, 0], [10, 4]);
        for y in 0..4 {
            for x in 0..10 {
                f.mark_local(x, y);
            }
        }
        f
    }

    #[test]
    fn cell_index_is_floor() {
        for v in [-2.5f64, -2.0, -0.001, 0.0, 0.001, 1.999, 2.0, 7.3e6, -7.3e6] {
            assert_eq!(cell_index(v, 1.0), v.floor() as i64, "{v}");
        }
        assert_eq!(cell_index(-0.004, 0.004), -1);
        // Found by the planner's fuzzing: these overflowed.
        assert_eq!(cell_index(-1e30, 0.004), i64::MIN);
        assert_eq!(cell_index(1e30, 0.004), i64::MAX);
        assert_eq!(cell_index(0.0039, 0.004), 0);
    }

    #[test]
    fn point_and_segment_queries() {
        let f = rectangle();
        assert_eq!(f.occupied_count(), 40);
        assert!(f.contains_point(0.005, 0.035));
        assert!(!f.contains_point(0.005, 0.045));
        assert!(!f.contains_point(-0.001, 0.01));
        assert!(f.intersects_segment([-0.05, 0.02], [0.2, 0.02]));
        assert!(f.intersects_segment([0.05, -0.1], [0.05, 0.1]));
        assert!(!f.intersects_segment([-0.05, 0.05], [0.2, 0.05]));
        assert!(!f.intersects_segment([0.2, 0.0], [0.3, 0.04]));
        // A diagonal that only clips the corner region outside the rectangle.
        assert!(!f.intersects_segment([0.11, 0.0], [0.13, 0.04]));
    }

    #[test]
    fn extent_is_measured_between_cell_centres_along_any_direction() {
        let f = rectangle();
        assert!((f.extent_along([1.0, 0.0]) - 0.09).abs() < 1e-9);
        assert!((f.extent_along([0.0, -1.0]) - 0.03).abs() < 1e-9);
        let s = std::f64::consts::FRAC_1_SQRT_2;
        assert!((f.extent_along([s, s]) - 0.12 * s).abs() < 1e-9);
        let mut one = Footprint::empty(0.01, [-3, 5], [4, 4]);
        assert_eq!(one.extent_along([1.0, 0.0]), 0.0, "empty");
        one.mark_local(2, 1);
        assert_eq!(one.extent_along([1.0, 0.0]), 0.0, "one cell");
        // Two cells of a bitmap at a negative origin.
        one.mark_local(0, 3);
        assert!((one.extent_along([1.0, 0.0]) - 0.02).abs() < 1e-9);
        assert!((one.extent_along([0.0, 1.0]) - 0.02).abs() < 1e-9);
    }

    #[test]
    fn last_exit_finds_the_far_edge() {
        let f = rectangle();
        let t = f.last_exit_along_ray([0.05, 0.02], [1.0, 0.0]).unwrap();
        assert!((t - 0.05).abs() < 1e-9, "{t}");
        let t = f.last_exit_along_ray([0.05, 0.02], [0.0, -1.0]).unwrap();
        assert!((t - 0.02).abs() < 1e-9, "{t}");
        let s = std::f64::consts::FRAC_1_SQRT_2;
        let t = f.last_exit_along_ray([0.05, 0.02], [s, s]).unwrap();
        assert!((t - 0.02 * 2f64.sqrt()).abs() < 1e-9, "{t}");
        // A hole does not stop the walk: the far edge is the last occupied cell.
        let mut holed = Footprint::empty(0.01, [0, 0], [10, 1]);
        for x in [0, 1, 2, 6, 7] {
            holed.mark_local(x, 0);
        }
        let t = holed
            .last_exit_along_ray([0.015, 0.005], [1.0, 0.0])
            .unwrap();
        assert!((t - 0.065).abs() < 1e-9, "{t}");
        assert!(
            holed
                .last_exit_along_ray([0.085, 0.005], [1.0, 0.0])
                .is_none()
        );
    }
}
