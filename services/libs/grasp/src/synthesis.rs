//! Top-down grasp synthesis for one object hypothesis (paper Sec. V-A1, Fig. 7).

use nalgebra::Matrix2;
use serde::{Deserialize, Serialize};

use crate::cloud::{PatchCloud, is_finite_point};
use crate::config::{HistoryConfig, SynthesisConfig, UniformDensity};
use crate::error::{ConfigError, GraspError};
use crate::footprint::{Footprint, cell_index};

/// A top-down parallel-jaw grasp (approach along -z).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GraspCandidate {
    /// Grasp centroid: x, y of the uniform-density projection's centroid; z per Sec. V-A1 step 3.
    pub centre: [f32; 3],
    /// Angle of the closing direction in the xy plane, in (-pi/2, pi/2].
    pub yaw: f32,
    /// Distance between the two contacts in the wrist plane.
    pub width: f32,
    /// The two hypothesis points the finger tips close on.
    pub contacts: [[f32; 3]; 2],
    /// Finger-tip height when closing: `grasp_depth` below the hypothesis top, but at least
    /// `table_clearance` above the table.
    pub grasp_height: f32,
    /// The hypothesis top (the `top_quantile` of its point heights).
    pub hypothesis_top_z: f32,
}

/// Normalises an angle of an undirected line to (-pi/2, pi/2].
pub(crate) fn normalise_line_angle(angle: f32) -> f32 {
    use std::f32::consts::PI;
    let mut a = angle.rem_euclid(PI); // [0, pi)
    if a > PI / 2.0 {
        a -= PI;
    }
    a
}

impl GraspCandidate {
    /// Unit closing direction in the xy plane.
    pub fn closing_direction(&self) -> [f32; 2] {
        [self.yaw.cos(), self.yaw.sin()]
    }

    /// Whether two grasps are the same for the history rule: same centre, closing line and width
    /// within the configured tolerances. Recomputing the grasp of an unchanged hypothesis gives
    /// the same grasp because failed grasps do not move objects (the paper's assumption).
    pub fn is_same_grasp(&self, other: &GraspCandidate, tolerance: &HistoryConfig) -> bool {
        let dx = self.centre[0] - other.centre[0];
        let dy = self.centre[1] - other.centre[1];
        let yaw_difference = normalise_line_angle(self.yaw - other.yaw).abs();
        dx.hypot(dy) <= tolerance.same_position_tolerance
            && yaw_difference <= tolerance.same_yaw_tolerance
            && (self.width - other.width).abs() <= tolerance.same_width_tolerance
    }
}

/// A hypothesis' grasp together with its projected footprint (X-hat), which the grasp quality
/// of other grasps on this hypothesis needs.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct HypothesisGrasp {
    pub candidate: GraspCandidate,
    pub footprint: Footprint,
    /// Finite points of the hypothesis (PC1).
    pub point_count: u32,
    /// Occupied cells, i.e. points of the uniform-density cloud (PC2).
    pub uniform_point_count: u32,
}

impl HypothesisGrasp {
    /// The projected grasp centroid (c-hat).
    pub fn centre_xy(&self) -> [f64; 2] {
        [
            f64::from(self.candidate.centre[0]),
            f64::from(self.candidate.centre[1]),
        ]
    }
}

/// A hypothesis' footprint and its grid size in cells (x, y).
struct ProjectedFootprint {
    footprint: Footprint,
    dims: [u32; 2],
}

/// Reusable grasp synthesiser: holds scratch buffers so that synthesising many hypotheses
/// allocates only for the returned footprints.
#[derive(Debug, Clone)]
pub struct GraspSynthesizer {
    config: SynthesisConfig,
    pc1: Vec<[f32; 3]>,
    /// Local footprint cell of every PC1 point.
    point_cells: Vec<u32>,
    /// (cell, point) pairs sorted by cell.
    cell_order: Vec<(u32, u32)>,
    /// CSR offsets of the points of each footprint cell in `bucketed`.
    cell_start: Vec<u32>,
    fill: Vec<u32>,
    /// Projected points grouped by cell, relative to the first point.
    bucketed: Vec<[f32; 2]>,
    /// PC2: uniform-density points (wrist-plane x, y) and their weights.
    pc2: Vec<[f64; 2]>,
    pc2_weights: Vec<f64>,
    heights: Vec<f32>,
}

impl GraspSynthesizer {
    pub fn new(config: SynthesisConfig) -> Result<Self, ConfigError> {
        let whole = crate::config::GraspModelConfig {
            synthesis: config.clone(),
            ..Default::default()
        };
        whole.validate()?;
        Ok(Self::from_validated(config))
    }

    pub(crate) fn from_validated(config: SynthesisConfig) -> Self {
        Self {
            config,
            pc1: Vec::new(),
            point_cells: Vec::new(),
            cell_order: Vec::new(),
            cell_start: Vec::new(),
            fill: Vec::new(),
            bucketed: Vec::new(),
            pc2: Vec::new(),
            pc2_weights: Vec::new(),
            heights: Vec::new(),
        }
    }

    pub fn config(&self) -> &SynthesisConfig {
        &self.config
    }

    /// Synthesises the grasp of the hypothesis made of `members` (strictly increasing patch
    /// indices). Non-finite points are skipped; too few finite points is an error.
    pub fn synthesize(
        &mut self,
        cloud: &PatchCloud<'_>,
        members: &[u32],
        table_z: f32,
    ) -> Result<HypothesisGrasp, GraspError> {
        cloud.validate_members(members)?;
        GraspError::check_table(table_z)?;
        let config = self.config.clone();
        let cell = f64::from(config.cell_size);

        self.collect_points(cloud, members)?;
        // Step 1: project onto the wrist plane (drop z); the footprint is its occupancy grid.
        let footprint = self.project(cell)?;
        // Step 2: make the projected density uniform -> PC2 (weighted points in the wrist plane).
        match config.uniform_density {
            UniformDensity::OccupancyGrid => self.occupancy_grid_means(),
            UniformDensity::InverseLocalDensity => self.inverse_local_density(cell, footprint.dims),
        }
        let hypothesis_top_z = self.top_height();
        let grasp_height =
            (hypothesis_top_z - config.grasp_depth).max(table_z + config.table_clearance);
        // Step 3: the grasp centroid, the closing direction and the contacts.
        let (pc2_centroid, pc2_weight) = self.pc2_centroid();
        let centre = self.grasp_centre(pc2_centroid, hypothesis_top_z);
        let e2 = self.minor_axis(pc2_centroid, pc2_weight);
        let contacts = self.contacts(pc2_centroid, e2, cell);
        let width = (contacts[0][0] - contacts[1][0]).hypot(contacts[0][1] - contacts[1][1]);
        let yaw = normalise_line_angle(e2[1].atan2(e2[0]) as f32);

        Ok(HypothesisGrasp {
            candidate: GraspCandidate {
                centre,
                yaw,
                width,
                contacts,
                grasp_height,
                hypothesis_top_z,
            },
            footprint: footprint.footprint,
            point_count: self.pc1.len() as u32,
            uniform_point_count: self.pc2.len() as u32,
        })
    }

    /// PC1: the hypothesis' finite points; fewer than `min_points` is an error.
    fn collect_points(
        &mut self,
        cloud: &PatchCloud<'_>,
        members: &[u32],
    ) -> Result<(), GraspError> {
        self.pc1.clear();
        let mut non_finite = 0usize;
        for p in cloud.hypothesis_points(members) {
            if is_finite_point(p) {
                self.pc1.push(*p);
            } else {
                non_finite += 1;
            }
        }
        if self.pc1.len() < self.config.min_points {
            return Err(GraspError::TooFewPoints {
                found: self.pc1.len(),
                non_finite,
                required: self.config.min_points,
            });
        }
        Ok(())
    }

    /// The footprint (X-hat): the world-aligned occupancy grid of PC1's projection, which
    /// also records every point's cell in `point_cells`. An extent over `max_cells_per_axis`
    /// is an error.
    fn project(&mut self, cell: f64) -> Result<ProjectedFootprint, GraspError> {
        let (mut min_x, mut min_y, mut max_x, mut max_y) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
        for p in &self.pc1 {
            let (x, y) = (f64::from(p[0]), f64::from(p[1]));
            min_x = min_x.min(x);
            min_y = min_y.min(y);
            max_x = max_x.max(x);
            max_y = max_y.max(y);
        }
        let origin = [cell_index(min_x, cell), cell_index(min_y, cell)];
        // Saturating: a point far away (finite, but 1e30 m) is an extent too large, not an
        // overflow.
        let cells = |max: f64, origin: i64| {
            cell_index(max, cell)
                .saturating_sub(origin)
                .saturating_add(1) as u64
        };
        let (cells_x, cells_y) = (cells(max_x, origin[0]), cells(max_y, origin[1]));
        let limit = self.config.max_cells_per_axis;
        if cells_x > u64::from(limit) || cells_y > u64::from(limit) {
            return Err(GraspError::ExtentTooLarge {
                cells_x,
                cells_y,
                limit,
            });
        }
        let dims = [cells_x as u32, cells_y as u32];
        let mut footprint = Footprint::empty(cell, origin, dims);
        self.point_cells.clear();
        for p in &self.pc1 {
            let local_x =
                (cell_index(f64::from(p[0]), cell) - origin[0]).clamp(0, cells_x as i64 - 1) as u32;
            let local_y =
                (cell_index(f64::from(p[1]), cell) - origin[1]).clamp(0, cells_y as i64 - 1) as u32;
            footprint.mark_local(local_x, local_y);
            self.point_cells.push(local_y * dims[0] + local_x);
        }
        Ok(ProjectedFootprint { footprint, dims })
    }

    /// The hypothesis top: the `top_quantile` of PC1's heights.
    fn top_height(&mut self) -> f32 {
        self.heights.clear();
        self.heights.extend(self.pc1.iter().map(|p| p[2]));
        let top_rank = ((f64::from(self.config.top_quantile) * (self.heights.len() - 1) as f64)
            .ceil() as usize)
            .min(self.heights.len() - 1);
        let (_, top, _) = self
            .heights
            .select_nth_unstable_by(top_rank, f32::total_cmp);
        *top
    }

    /// PC2's weighted centroid (x, y) and its total weight.
    fn pc2_centroid(&self) -> ([f64; 2], f64) {
        let n2: f64 = self.pc2_weights.iter().sum();
        let mut c2 = [0.0f64; 2];
        for (q, w) in self.pc2.iter().zip(&self.pc2_weights) {
            c2[0] += w * q[0];
            c2[1] += w * q[1];
        }
        c2.iter_mut().for_each(|c| *c /= n2);
        (c2, n2)
    }

    /// The grasp centroid. PC2 lies in the wrist plane, which we put at the hypothesis top
    /// (its height only matters through the distance below). Literally per Sec. V-A1: the
    /// grasp centroid is PC2's centroid moved along the plane normal towards PC1 (downwards)
    /// by the distance between PC1's and PC2's centroids. Its x, y are PC2's centroid; its z
    /// is PC1's centroid height when the two centroids share x, y, and slightly lower
    /// otherwise.
    fn grasp_centre(&self, c2: [f64; 2], hypothesis_top_z: f32) -> [f32; 3] {
        let n1 = self.pc1.len() as f64;
        let mut c1 = [0.0f64; 3];
        for p in &self.pc1 {
            for axis in 0..3 {
                c1[axis] += f64::from(p[axis]);
            }
        }
        c1.iter_mut().for_each(|c| *c /= n1);
        let wrist_plane_z = f64::from(hypothesis_top_z);
        let centroid_distance =
            ((c1[0] - c2[0]).powi(2) + (c1[1] - c2[1]).powi(2) + (c1[2] - wrist_plane_z).powi(2))
                .sqrt();
        [
            c2[0] as f32,
            c2[1] as f32,
            (wrist_plane_z - centroid_distance) as f32,
        ]
    }

    /// The closing direction: PC2's second principal axis (smaller variance: the width of a
    /// long, narrow object), unit length; (1, 0) when it is degenerate.
    fn minor_axis(&self, c2: [f64; 2], n2: f64) -> [f64; 2] {
        let (mut sxx, mut sxy, mut syy) = (0.0f64, 0.0f64, 0.0f64);
        for (q, w) in self.pc2.iter().zip(&self.pc2_weights) {
            let (dx, dy) = (q[0] - c2[0], q[1] - c2[1]);
            sxx += w * dx * dx;
            sxy += w * dx * dy;
            syy += w * dy * dy;
        }
        let eigen = Matrix2::new(sxx / n2, sxy / n2, sxy / n2, syy / n2).symmetric_eigen();
        let minor = if eigen.eigenvalues[0] <= eigen.eigenvalues[1] {
            0
        } else {
            1
        };
        let e2 = [
            eigen.eigenvectors[(0, minor)],
            eigen.eigenvectors[(1, minor)],
        ];
        let norm = e2[0].hypot(e2[1]);
        if norm.is_finite() && norm > 0.0 {
            [e2[0] / norm, e2[1] / norm]
        } else {
            [1.0, 0.0]
        }
    }

    /// Contacts: project a point from the centroid along +e2 and one along -e2, each as far
    /// as PC2 extends on that side plus half a cell (with grid means the real edge can be up
    /// to half a cell further out). This is generous enough to reach the edge, and the
    /// closest PC1 points (in the wrist plane) are then the edge points on the line.
    fn contacts(&self, c2: [f64; 2], e2: [f64; 2], cell: f64) -> [[f32; 3]; 2] {
        let (mut s_min, mut s_max) = (0.0f64, 0.0f64);
        for q in &self.pc2 {
            let s = (q[0] - c2[0]) * e2[0] + (q[1] - c2[1]) * e2[1];
            s_min = s_min.min(s);
            s_max = s_max.max(s);
        }
        let reach_plus = s_max + 0.5 * cell;
        let reach_minus = s_min - 0.5 * cell;
        let targets = [
            [c2[0] + e2[0] * reach_plus, c2[1] + e2[1] * reach_plus],
            [c2[0] + e2[0] * reach_minus, c2[1] + e2[1] * reach_minus],
        ];
        let mut contacts = [self.pc1[0]; 2];
        for (contact, target) in contacts.iter_mut().zip(targets) {
            let mut best = f64::INFINITY;
            for p in &self.pc1 {
                let d =
                    (f64::from(p[0]) - target[0]).powi(2) + (f64::from(p[1]) - target[1]).powi(2);
                if d < best {
                    best = d;
                    *contact = *p;
                }
            }
        }
        contacts
    }

    /// PC2 as one point per occupied footprint cell at the mean of its points, all weighted
    /// equally. Simple, but the grid's staircase over-weights partly covered edge cells, which
    /// biases the principal axes towards the grid axes (see `UniformDensity`).
    fn occupancy_grid_means(&mut self) {
        self.cell_order.clear();
        self.cell_order.extend(
            self.point_cells
                .iter()
                .enumerate()
                .map(|(index, &cell)| (cell, index as u32)),
        );
        self.cell_order.sort_unstable();
        self.pc2.clear();
        self.pc2_weights.clear();
        for run in self.cell_order.chunk_by(|a, b| a.0 == b.0) {
            let (mut sum_x, mut sum_y) = (0.0f64, 0.0f64);
            for &(_, index) in run {
                let p = self.pc1[index as usize];
                sum_x += f64::from(p[0]);
                sum_y += f64::from(p[1]);
            }
            let count = run.len() as f64;
            self.pc2.push([sum_x / count, sum_y / count]);
            self.pc2_weights.push(1.0);
        }
    }

    /// PC2 as the projected points, each weighted by the inverse of the number of projected
    /// points within `radius` of it (itself included): every unit of covered area then carries
    /// about the same weight however densely it was sampled (near vs far surfaces, side walls
    /// that project onto the outline), without quantising positions to a grid.
    fn inverse_local_density(&mut self, radius: f64, dims: [u32; 2]) {
        // Bucket the projected points by footprint cell (counting sort, CSR layout) so that the
        // three cells of a neighbour row are one contiguous run.
        let cell_count = dims[0] as usize * dims[1] as usize;
        self.cell_start.clear();
        self.cell_start.resize(cell_count + 1, 0);
        for &cell in &self.point_cells {
            self.cell_start[cell as usize + 1] += 1;
        }
        for c in 0..cell_count {
            self.cell_start[c + 1] += self.cell_start[c];
        }
        // Coordinates relative to the first point keep f32 precise at any world offset.
        let anchor = [f64::from(self.pc1[0][0]), f64::from(self.pc1[0][1])];
        let relative = |p: &[f32; 3]| {
            [
                (f64::from(p[0]) - anchor[0]) as f32,
                (f64::from(p[1]) - anchor[1]) as f32,
            ]
        };
        self.bucketed.clear();
        self.bucketed.resize(self.pc1.len(), [0.0; 2]);
        self.fill.clear();
        self.fill.extend_from_slice(&self.cell_start[..cell_count]);
        for (p, &cell) in self.pc1.iter().zip(&self.point_cells) {
            let slot = &mut self.fill[cell as usize];
            self.bucketed[*slot as usize] = relative(p);
            *slot += 1;
        }
        self.pc2.clear();
        self.pc2_weights.clear();
        let radius_sq = (radius * radius) as f32;
        let (width, height) = (i64::from(dims[0]), i64::from(dims[1]));
        for (p, &cell) in self.pc1.iter().zip(&self.point_cells) {
            let [x, y] = relative(p);
            let (cx, cy) = (i64::from(cell % dims[0]), i64::from(cell / dims[0]));
            // The radius equals the cell size, so all neighbours are in the 3 x 3 block.
            let (first_x, last_x) = ((cx - 1).max(0), (cx + 1).min(width - 1));
            let mut neighbours = 0u32;
            for ny in (cy - 1).max(0)..=(cy + 1).min(height - 1) {
                let start = self.cell_start[(ny * width + first_x) as usize] as usize;
                let end = self.cell_start[(ny * width + last_x) as usize + 1] as usize;
                neighbours += self.bucketed[start..end]
                    .iter()
                    .map(|q| {
                        u32::from((q[0] - x) * (q[0] - x) + (q[1] - y) * (q[1] - y) <= radius_sq)
                    })
                    .sum::<u32>();
            }
            self.pc2.push([f64::from(p[0]), f64::from(p[1])]);
            self.pc2_weights.push(1.0 / f64::from(neighbours.max(1)));
        }
    }
}
