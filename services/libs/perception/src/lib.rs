//! jumble-perception: from one organized RGB-D frame to surface patches, the patch graph and
//! learned patch-pair same-object probabilities (the paper's Sec. VI-A, after Richtsfeld et al.).
//!
//! Pipeline ([`Perception::process`]), single-threaded, scratch buffers reused across frames:
//!
//! 0. [`decimate`] (when `decimation` > 1): the frame in k x k blocks, each the mean of its
//!    returns on one surface; the stages below run on that coarse frame, and the patch map is
//!    carried back to every full-resolution return on its block's surface at the end.
//! 1. [`preprocess`]: drop invalid returns, crop to the workspace box, remove the support plane
//!    (known table height, or RANSAC when it is unknown, e.g. for replayed real frames).
//! 2. [`normals`]: per-pixel normals and curvature on the organized cloud.
//! 3. [`segment`]: region growing into smooth, colour-consistent patches; tiny fragments merged;
//!    at most [`MAX_PATCHES`] patches (the largest are kept, `truncated` is set).
//! 4. [`graph`]: patch statistics, 2D adjacency, 3D neighbours, occlusion relations, the paper's
//!    possible direct connections, per-patch border occlusion.
//! 5. [`features`] + [`model`]: patch-pair features and a calibrated logistic model giving
//!    P(same object) for every pair.
//!
//! [`train`] fits the model on labelled pair examples, [`eval`] measures the pipeline against
//! ground-truth labels ([`truth`]). Where the labelled frames come from (simulated scenes) is
//! jumble-lab's business, so this crate links no simulator.

pub mod decimate;
pub mod eval;
pub mod features;
pub mod graph;
pub mod metrics;
pub mod model;
pub mod noise;
pub mod normals;
pub mod patches;
pub mod preprocess;
pub mod segment;
pub mod support;
pub mod train;
pub mod truth;

use std::time::Instant;

use jumble_types::CameraFrame;
use jumble_types::belief::{EdgeRecord, MAX_EDGES, MAX_PATCHES, pair_index};
use serde::{Deserialize, Serialize};

pub use eval::{EvalMetrics, Evaluation};
pub use graph::{PatchAdjacency, PatchGraph, PatchSummary};
pub use model::{ModelError, PairModel, PairModelChoice};
pub use preprocess::{Plane, PlaneSource};
pub use support::{
    SupportCalibration, SupportPlane, SupportPlaneConfig, calibrate_from_plane, find_support_plane,
};
pub use train::{HeldOutScores, PairExamples, PairFit, Split};

/// No patch at this pixel (the same sentinel as the sampler's patch map).
pub const NO_PATCH: u16 = u16::MAX;

/// Give `v` room for `n` elements and write them once (then empty it again), so that its pages
/// are mapped before a frame needs them.
pub(crate) fn prefault<T: Clone>(v: &mut Vec<T>, n: usize, fill: T) {
    if v.capacity() < n {
        v.clear();
        v.resize(n, fill);
        v.clear();
    }
}

/// Largest normal window half size and gap bridged (pixels), after scaling to a frame.
pub(crate) const MAX_WINDOW_RADIUS: u32 = 16;

/// Tuning of the per-frame pipeline. Every field has a default; unknown fields are rejected.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PerceptionConfig {
    /// Points closer than this above the support plane (or below it) are table (m).
    pub plane_margin: f32,
    /// RANSAC hypotheses when the table height is unknown.
    pub ransac_iterations: u32,
    /// RANSAC inlier distance to the plane (m).
    pub ransac_inlier_distance: f32,
    /// A RANSAC plane must have its normal within this angle of world +z (degrees).
    pub ransac_max_tilt_deg: f32,
    /// A RANSAC plane must hold at least this fraction of the workspace points.
    pub ransac_min_inlier_fraction: f32,
    /// Seed of the RANSAC sampler (fixed so the pipeline is deterministic).
    pub ransac_seed: u64,
    /// Half size of the normal estimation window in pixels (window = 2r+1 squared).
    pub normal_radius: u32,
    /// Two neighbouring pixels are on one surface when their depth differs by less than
    /// `depth_step_abs + depth_step_pixels * z / fx` (m): a fixed noise allowance plus a slope
    /// allowance of this many pixel footprints.
    pub depth_step_abs: f32,
    pub depth_step_pixels: f32,
    /// The focal length (pixels) the pixel-valued fields are given for. A frame of focal length
    /// f applies them scaled by s = f / focal_px ([`PerceptionConfig::at_focal_length`]): the
    /// normal window, gaps, thin widths and occluding border counts as lengths (times s),
    /// `min_patch_pixels` as an area (times s squared), and the depth step's pixel footprint is
    /// z / f. So one config segments a scene alike at any resolution of the same field of view.
    pub focal_px: f32,
    /// Region seeds are taken from pixels with curvature below this first.
    pub seed_curvature: f32,
    /// Largest angle between the normals of two neighbouring pixels in one patch (degrees).
    pub pixel_normal_angle_deg: f32,
    /// Largest angle between a pixel's normal and its patch's mean normal (degrees).
    pub region_normal_angle_deg: f32,
    /// Largest RGB distance (channels in [0, 1]) between a pixel and its patch's mean colour.
    pub colour_distance: f32,
    /// Patches smaller than this are merged into a compatible neighbour or dropped (pixels).
    pub min_patch_pixels: u32,
    /// Patches thinner than this are fragments too (pixels; 0: off): merged into the
    /// colour-compatible neighbour with the longest border, kept when there is none. The width
    /// of a patch is 2 pixels / border pixels (a strip w pixels wide has width w). Real
    /// structured-light depth smears the edges of objects into slivers a few pixels wide along
    /// them, whatever the distance; the simulated camera does not, so its default is off.
    pub thin_patch_width: f32,
    /// What becomes of a thin fragment that has no colour-compatible neighbour to join:
    /// `"keep"` it as a patch (the default), `"drop"` it (its pixels get no patch; counted), or
    /// join the neighbour on its surface and plane (mean normals within
    /// `region_normal_angle_deg`) with the longest border, whatever its colour, `"coplanar"`. A
    /// real camera's colour image is registered to its depth to a pixel or two, so the sliver
    /// along a depth edge has the depth and plane of the object in front and the colour of what
    /// lies behind; a thin face of a small object seen edge-on meets its neighbours at an angle.
    pub thin_patch_fallback: ThinFallback,
    /// Neighbouring patches whose common border is a seam inside one surface are joined: the
    /// mean colour difference a few pixels either side of the border at most this (RGB
    /// distance, channels in [0, 1]), the normals across it within `region_normal_angle_deg`
    /// (0: off). Region growing against the patch's mean colour cuts a large face under a
    /// brightness gradient into bands; their borders are such seams. Off by default: the
    /// default simulated camera lights its scenes evenly.
    pub seam_colour_distance: f32,
    /// Returns this many pixels wide on the near side of a depth edge along the image rows are
    /// not foreground (pixels; 0: off): where a camera's depth spills past object outlines
    /// along its baseline ([`crate::noise::EdgeColour`]), those returns have the near depth
    /// and the far colour. Off by default: the simulated camera renders exact edges unless
    /// `[sim.noise] depth_spill_px` says otherwise.
    pub depth_edge_erosion_px: f32,
    /// Runs of up to this many invalid pixels are bridged when looking for a neighbour across a
    /// border (grazing-angle dropouts at brick edges).
    pub gap_pixels: u32,
    /// A border neighbour nearer by more than this occludes the border pixel (m).
    pub occlusion_step: f32,
    /// Adjacent patches whose mean depth step across the border is below this are 3D
    /// neighbours (m).
    pub neighbour_step: f32,
    /// A patch occludes another when at least this many of their border pixel pairs have it in
    /// front.
    pub min_occluding_pixels: u32,
    /// The pair model does not extrapolate: each standardised feature is clamped to this many
    /// standard deviations of its training data before the score (0: no clamp).
    pub pair_feature_limit_sd: f32,
    /// Perceive the frame in blocks of this many pixels squared (1: off, at most 4): each block
    /// the mean of its returns on one surface, the pixel-valued fields scaled to the coarse
    /// focal length, the patches carried back to every full-resolution return on their
    /// block's surface ([`decimate`]). Real 640 x 480 frames of a metre-distant scene have
    /// several times the points a grasp needs; 2 cuts the normals, the segmentation and the
    /// patch graph to about a quarter and averages the sensor's per-pixel noise, at a cost in
    /// purity where touching objects share a block.
    pub decimation: u32,
}

/// What becomes of a thin fragment without a colour-compatible neighbour
/// ([`PerceptionConfig::thin_patch_fallback`]).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ThinFallback {
    /// It stays a patch of its own.
    #[default]
    Keep,
    /// It is dropped: its pixels get no patch.
    Drop,
    /// It joins the neighbour on its surface and plane with the longest border, whatever the
    /// colour.
    Coplanar,
}

impl Default for PerceptionConfig {
    fn default() -> Self {
        PerceptionConfig {
            plane_margin: 0.005,
            ransac_iterations: 200,
            ransac_inlier_distance: 0.004,
            ransac_max_tilt_deg: 30.0,
            ransac_min_inlier_fraction: 0.1,
            ransac_seed: 0x5eed_7ab1e,
            normal_radius: 3,
            depth_step_abs: 0.003,
            depth_step_pixels: 2.5,
            focal_px: 525.0,
            seed_curvature: 0.02,
            pixel_normal_angle_deg: 12.0,
            region_normal_angle_deg: 18.0,
            colour_distance: 0.12,
            min_patch_pixels: 30,
            thin_patch_width: 0.0,
            thin_patch_fallback: ThinFallback::Keep,
            seam_colour_distance: 0.0,
            depth_edge_erosion_px: 0.0,
            gap_pixels: 3,
            occlusion_step: 0.005,
            neighbour_step: 0.01,
            min_occluding_pixels: 3,
            pair_feature_limit_sd: 0.0,
            decimation: 1,
        }
    }
}

impl PerceptionConfig {
    /// Check every field; the error names the first bad one.
    pub fn validate(&self) -> Result<(), PerceptionError> {
        let positive = [
            ("plane_margin", self.plane_margin),
            ("ransac_inlier_distance", self.ransac_inlier_distance),
            ("depth_step_abs", self.depth_step_abs),
            ("focal_px", self.focal_px),
            ("colour_distance", self.colour_distance),
            ("occlusion_step", self.occlusion_step),
            ("neighbour_step", self.neighbour_step),
        ];
        for (field, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(PerceptionError::Config {
                    field,
                    reason: "must be finite and > 0",
                });
            }
        }
        let angles = [
            ("ransac_max_tilt_deg", self.ransac_max_tilt_deg),
            ("pixel_normal_angle_deg", self.pixel_normal_angle_deg),
            ("region_normal_angle_deg", self.region_normal_angle_deg),
        ];
        for (field, v) in angles {
            if !(v.is_finite() && v > 0.0 && v <= 90.0) {
                return Err(PerceptionError::Config {
                    field,
                    reason: "must be an angle in (0, 90] degrees",
                });
            }
        }
        if !(self.pair_feature_limit_sd.is_finite() && self.pair_feature_limit_sd >= 0.0) {
            return Err(PerceptionError::Config {
                field: "pair_feature_limit_sd",
                reason: "must be finite and >= 0 (0: no clamp)",
            });
        }
        if !(self.seam_colour_distance.is_finite() && self.seam_colour_distance >= 0.0) {
            return Err(PerceptionError::Config {
                field: "seam_colour_distance",
                reason: "must be finite and >= 0 (0: off)",
            });
        }
        if !(self.depth_step_pixels.is_finite() && self.depth_step_pixels >= 0.0) {
            return Err(PerceptionError::Config {
                field: "depth_step_pixels",
                reason: "must be finite and >= 0",
            });
        }
        if !(self.seed_curvature.is_finite() && self.seed_curvature >= 0.0) {
            return Err(PerceptionError::Config {
                field: "seed_curvature",
                reason: "must be finite and >= 0",
            });
        }
        if !(0.0..=1.0).contains(&self.ransac_min_inlier_fraction) {
            return Err(PerceptionError::Config {
                field: "ransac_min_inlier_fraction",
                reason: "must be in [0, 1]",
            });
        }
        if self.normal_radius == 0 || self.normal_radius > MAX_WINDOW_RADIUS {
            return Err(PerceptionError::Config {
                field: "normal_radius",
                reason: "must be in 1..=16 pixels",
            });
        }
        if self.min_patch_pixels == 0 {
            return Err(PerceptionError::Config {
                field: "min_patch_pixels",
                reason: "must be >= 1",
            });
        }
        if !(self.thin_patch_width.is_finite() && (0.0..=64.0).contains(&self.thin_patch_width)) {
            return Err(PerceptionError::Config {
                field: "thin_patch_width",
                reason: "must be in [0, 64] pixels (0: off)",
            });
        }
        if !(self.depth_edge_erosion_px.is_finite()
            && (0.0..=MAX_WINDOW_RADIUS as f32).contains(&self.depth_edge_erosion_px))
        {
            return Err(PerceptionError::Config {
                field: "depth_edge_erosion_px",
                reason: "must be in [0, 16] pixels (0: off)",
            });
        }
        if !(1..=decimate::MAX_DECIMATION).contains(&self.decimation) {
            return Err(PerceptionError::Config {
                field: "decimation",
                reason: "must be in 1..=4 (1: off)",
            });
        }
        if self.gap_pixels > MAX_WINDOW_RADIUS {
            return Err(PerceptionError::Config {
                field: "gap_pixels",
                reason: "must be <= 16",
            });
        }
        Ok(())
    }

    /// This config as it applies to a frame of focal length `fx` (pixels): the pixel-valued
    /// fields scaled by `fx / focal_px` (see [`PerceptionConfig::focal_px`]), and `focal_px`
    /// set to `fx`. At `focal_px` itself it is the config unchanged.
    pub fn at_focal_length(&self, fx: f32) -> PerceptionConfig {
        let s = fx / self.focal_px;
        if !s.is_finite() || s <= 0.0 || (s - 1.0).abs() < 1e-6 {
            return self.clone();
        }
        let length = |v: u32| (v as f32 * s).round() as u32;
        PerceptionConfig {
            focal_px: fx,
            normal_radius: length(self.normal_radius).clamp(1, MAX_WINDOW_RADIUS),
            min_patch_pixels: ((self.min_patch_pixels as f32 * s * s).round() as u32).max(1),
            thin_patch_width: self.thin_patch_width * s,
            depth_edge_erosion_px: self.depth_edge_erosion_px * s,
            gap_pixels: length(self.gap_pixels).min(MAX_WINDOW_RADIUS),
            min_occluding_pixels: length(self.min_occluding_pixels).max(1),
            ..self.clone()
        }
    }

    /// Largest depth difference (m) between neighbouring pixels on one surface at depth `z`.
    #[inline]
    pub fn depth_step_limit(&self, z: f32) -> f32 {
        self.depth_step_abs + self.depth_step_pixels * z / self.focal_px
    }
}

/// What can go wrong with an input frame or a configuration.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum PerceptionError {
    #[error("config field {field}: {reason}")]
    Config {
        field: &'static str,
        reason: &'static str,
    },
    #[error("frame is {width}x{height} = {expected} pixels but has {got} points")]
    FrameSize {
        width: usize,
        height: usize,
        expected: usize,
        got: usize,
    },
    #[error("the camera's focal length fx = {0} is not a positive number of pixels")]
    Intrinsics(f32),
    #[error("world_from_camera is not a finite rigid transform")]
    Pose,
    #[error("workspace is not a finite box with min < max")]
    Workspace,
    #[error("table_z is infinite (use NaN for unknown)")]
    TableZ,
    #[error("pair model: {0}")]
    Model(String),
}

/// Milliseconds spent in each stage of one frame.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct StageTimings {
    pub preprocess_ms: f64,
    pub normals_ms: f64,
    pub segment_ms: f64,
    pub graph_ms: f64,
    pub pairs_ms: f64,
    /// The whole: the stages and the copy of the patch graph into the output.
    pub total_ms: f64,
}

/// One patch of the output (world frame).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PatchInfo {
    /// Pixels of the patch in the output's patch map (full resolution, also when decimated).
    pub pixel_count: u32,
    pub centroid: [f32; 3],
    /// Least-squares plane normal, oriented towards the camera.
    pub normal: [f32; 3],
    /// Mean colour, channels in [0, 1].
    pub mean_rgb: [f32; 3],
    pub bbox_min: [f32; 3],
    pub bbox_max: [f32; 3],
    /// Border pixels of the patch, and how many of them have a nearer return next to them.
    pub border_total: u32,
    pub border_occluded: u32,
}

impl PatchInfo {
    /// Fraction of the border that is occluded (0 without a border).
    pub fn occlusion(&self) -> f32 {
        if self.border_total == 0 {
            0.0
        } else {
            self.border_occluded as f32 / self.border_total as f32
        }
    }
}

/// The result of one frame.
#[derive(Clone, Debug, Default)]
pub struct PerceptionOutput {
    pub width: usize,
    pub height: usize,
    /// Patch id per pixel (dense 0..n), [`NO_PATCH`] where there is none. Every patch has at
    /// least `min_patch_pixels` pixels, all inside the workspace, so feeding this map to the
    /// `patches::build_patches` with `min_points <= min_patch_pixels` keeps the same ids.
    pub patch_of_pixel: Vec<u16>,
    pub patches: Vec<PatchInfo>,
    /// Pairs that touch in the image (with their border statistics), sorted by (a, b).
    pub adjacency: Vec<PatchAdjacency>,
    /// The paper's possible direct connections (a < b), sorted: touching pairs and pairs both
    /// occluded by a common patch. At most [`MAX_EDGES`].
    pub connections: Vec<EdgeRecord>,
    /// `occluders[k]` = patches that occlude patch k, for the grasp model and visualisation.
    pub occluders: Vec<Vec<u16>>,
    /// P(same object) for all pairs, upper triangle row-major: index `pair_index(n, i, j)`.
    pub pair_probabilities: Vec<f32>,
    /// The support plane that was removed, if any.
    pub plane: Option<Plane>,
    /// True when patches or connections were dropped to fit the message caps.
    pub truncated: bool,
    /// Patches dropped for [`MAX_PATCHES`] (smallest first).
    pub dropped_patches: usize,
    /// Thin fragments dropped by `thin_patch_fallback = "drop"` (not a truncation).
    pub dropped_thin: usize,
    /// Connections dropped for [`MAX_EDGES`].
    pub dropped_connections: usize,
    pub timings: StageTimings,
}

impl PerceptionOutput {
    pub fn n_patches(&self) -> usize {
        self.patches.len()
    }

    /// P(patches i and j are the same object), i != j, both < n.
    pub fn pair(&self, i: usize, j: usize) -> f32 {
        self.pair_probabilities[pair_index(self.patches.len(), i, j)]
    }
}

/// The per-frame pipeline with its scratch buffers.
pub struct Perception {
    config: PerceptionConfig,
    model: PairModel,
    pre: preprocess::Preprocessed,
    normals: normals::NormalScratch,
    seg: segment::SegmentScratch,
    graph: PatchGraph,
    features: Vec<f32>,
    /// The coarse frame and its patch map when `decimation` is on.
    decimated: decimate::Decimated,
    coarse_map: Vec<u16>,
    counts: Vec<u32>,
}

impl Perception {
    /// A pipeline with a validated config and a pair model whose feature list matches this
    /// build's features.
    pub fn new(config: PerceptionConfig, model: PairModel) -> Result<Perception, PerceptionError> {
        config.validate()?;
        model
            .check_features()
            .map_err(|e| PerceptionError::Model(e.to_string()))?;
        Ok(Perception {
            config,
            model,
            pre: preprocess::Preprocessed::default(),
            normals: normals::NormalScratch::default(),
            seg: segment::SegmentScratch::default(),
            graph: PatchGraph::default(),
            features: Vec::new(),
            decimated: decimate::Decimated::default(),
            coarse_map: Vec::new(),
            counts: Vec::new(),
        })
    }

    /// The default config with the shipped model.
    pub fn with_defaults() -> Result<Perception, PerceptionError> {
        let model = PairModel::embedded().map_err(|e| PerceptionError::Model(e.to_string()))?;
        Perception::new(PerceptionConfig::default(), model)
    }

    pub fn config(&self) -> &PerceptionConfig {
        &self.config
    }

    /// Grow every per-pixel buffer to a `width` x `height` frame and write it once, so that
    /// the first frame of that size does not pay for the pages (on a 640 x 480 real frame that
    /// was 16 ms of its normals, most of the sampler's MCMC time). A larger frame later grows
    /// the buffers again, once.
    pub fn reserve(&mut self, width: usize, height: usize) {
        let k = self.config.decimation as usize;
        let n = width.div_ceil(k).saturating_mul(height.div_ceil(k));
        if k > 1 {
            self.decimated.reserve(n);
            prefault(&mut self.coarse_map, n, NO_PATCH);
        }
        self.pre.reserve(n);
        self.normals.reserve(width.div_ceil(k), n);
        self.seg.reserve(n);
        self.graph.reserve(n);
    }

    pub fn model(&self) -> &PairModel {
        &self.model
    }

    /// The patch graph of the last processed frame.
    pub fn last_graph(&self) -> &PatchGraph {
        &self.graph
    }

    /// Process one frame: `frame.points` row-major `width * height`, camera frame, NaN = no
    /// return; `frame.table_z` the table height in the world frame, NaN when unknown (a RANSAC
    /// plane is fitted then).
    pub fn process(
        &mut self,
        frame: &CameraFrame<'_>,
    ) -> Result<PerceptionOutput, PerceptionError> {
        let mut out = PerceptionOutput::default();
        self.process_into(frame, &mut out)?;
        Ok(out)
    }

    /// [`Perception::process`] into a reused output (no allocation once the buffers have grown).
    pub fn process_into(
        &mut self,
        frame: &CameraFrame<'_>,
        out: &mut PerceptionOutput,
    ) -> Result<(), PerceptionError> {
        check_frame(frame)?;
        let start = Instant::now();
        let k = self.config.decimation as usize;
        let decimated = if k > 1 {
            self.process_decimated(frame, k, out, start)
        } else {
            None
        };
        let t = match decimated {
            Some(t) => t,
            None => {
                let cfg = self.config.at_focal_length(frame.intrinsics.fx);
                let mut map = std::mem::take(&mut out.patch_of_pixel);
                let t = self.stages(&cfg, frame, out, &mut map, start);
                out.patch_of_pixel = map;
                t
            }
        };
        out.width = frame.width;
        out.height = frame.height;
        out.timings = t;
        Ok(())
    }

    /// The stages on `frame` decimated by `k`, the patches carried back to the full frame;
    /// `None` when a patch kept no full-resolution return (see [`decimate::upsample`]).
    fn process_decimated(
        &mut self,
        frame: &CameraFrame<'_>,
        k: usize,
        out: &mut PerceptionOutput,
        start: Instant,
    ) -> Option<StageTimings> {
        let cfg = self.config.at_focal_length(frame.intrinsics.fx / k as f32);
        let mut d = std::mem::take(&mut self.decimated);
        let mut coarse_map = std::mem::take(&mut self.coarse_map);
        decimate::decimate(&cfg, frame, k, &mut d);
        let mut t = self.stages(&cfg, &d.frame(frame), out, &mut coarse_map, start);
        let t_up = Instant::now();
        let up = decimate::Upsampling {
            coarse: &cfg,
            full: frame,
            decimated: &d,
            coarse_map: &coarse_map,
            plane: self.pre.plane,
            k,
        };
        let complete = decimate::upsample(
            &up,
            out.patches.len(),
            &mut self.counts,
            &mut out.patch_of_pixel,
        );
        for (patch, &count) in out.patches.iter_mut().zip(&self.counts) {
            patch.pixel_count = count;
        }
        // The decimation and the upsampling are preprocessing, of the frame and back to it.
        t.preprocess_ms += t_up.elapsed().as_secs_f64() * 1e3;
        t.total_ms = start.elapsed().as_secs_f64() * 1e3;
        self.decimated = d;
        self.coarse_map = coarse_map;
        if !complete {
            tracing::debug!("a decimated patch kept no full-resolution return; full resolution");
            return None;
        }
        Some(t)
    }

    /// Preprocessing to pair probabilities on `frame` (the full frame or its decimation), the
    /// patch map into `map`, everything else into `out`; stage times counted from `start`.
    fn stages(
        &mut self,
        cfg: &PerceptionConfig,
        frame: &CameraFrame<'_>,
        out: &mut PerceptionOutput,
        map: &mut Vec<u16>,
        start: Instant,
    ) -> StageTimings {
        preprocess::preprocess(cfg, frame, &mut self.pre);
        let t_pre = Instant::now();

        normals::compute(cfg, frame.points, &self.pre, &mut self.normals);
        let t_normals = Instant::now();

        let pixel_scale = frame.intrinsics.fx / self.config.focal_px;
        let seg = segment::segment(
            cfg,
            pixel_scale,
            frame.points,
            &self.pre,
            &self.normals,
            &mut self.seg,
            map,
        );
        let t_seg = Instant::now();

        let input = graph::GraphInput {
            cfg,
            frame,
            pre: &self.pre,
            ns: &self.normals,
            patch_of_pixel: map,
            n: seg.n_patches,
            pixel_scale,
        };
        graph::build(&input, &mut self.graph);
        let t_graph = Instant::now();

        self.pair_probabilities(&mut out.pair_probabilities);
        let t_pairs = Instant::now();

        out.plane = self.pre.plane;
        out.copy_graph(&self.graph, seg.dropped);
        out.dropped_thin = seg.dropped_thin;
        let ms = |a: Instant, b: Instant| (b - a).as_secs_f64() * 1e3;
        StageTimings {
            preprocess_ms: ms(start, t_pre),
            normals_ms: ms(t_pre, t_normals),
            segment_ms: ms(t_normals, t_seg),
            graph_ms: ms(t_seg, t_graph),
            pairs_ms: ms(t_graph, t_pairs),
            total_ms: ms(start, Instant::now()),
        }
    }

    /// P(same object) of every pair of the last graph, upper triangle row-major.
    fn pair_probabilities(&mut self, probabilities: &mut Vec<f32>) {
        let n = self.graph.n;
        probabilities.clear();
        probabilities.resize(n * n.saturating_sub(1) / 2, 0.0);
        let nf = features::N_FEATURES;
        self.features.resize(nf, 0.0);
        let limit = match self.config.pair_feature_limit_sd {
            0.0 => f32::INFINITY,
            sd => sd,
        };
        for a in 0..n {
            for b in a + 1..n {
                let k = pair_index(n, a, b);
                let connected = self.graph.is_connection(a, b);
                features::pair_features(&self.graph, a, b, &mut self.features[..nf]);
                probabilities[k] =
                    self.model
                        .probability_within(&self.features[..nf], connected, limit);
            }
        }
    }
}

/// The frame's size, pose, workspace and table height are usable.
fn check_frame(frame: &CameraFrame<'_>) -> Result<(), PerceptionError> {
    let (width, height, got) = (frame.width, frame.height, frame.points.len());
    let expected = width
        .checked_mul(height)
        .ok_or(PerceptionError::FrameSize {
            width,
            height,
            expected: usize::MAX,
            got,
        })?;
    if got != expected {
        return Err(PerceptionError::FrameSize {
            width,
            height,
            expected,
            got,
        });
    }
    if !frame.world_from_camera.is_rigid(1e-3) {
        return Err(PerceptionError::Pose);
    }
    let fx = frame.intrinsics.fx;
    if !(fx.is_finite() && fx > 0.0) {
        return Err(PerceptionError::Intrinsics(fx));
    }
    if !frame.workspace.is_valid() {
        return Err(PerceptionError::Workspace);
    }
    if frame.table_z.is_infinite() {
        return Err(PerceptionError::TableZ);
    }
    Ok(())
}

impl PerceptionOutput {
    /// The patches, relations and connections of `graph`, and the truncation counts (with a
    /// warning when anything was dropped for the message caps).
    fn copy_graph(&mut self, graph: &PatchGraph, dropped_patches: usize) {
        self.patches.clear();
        self.patches.extend(graph.patches.iter().map(|p| p.info()));
        self.adjacency.clear();
        self.adjacency.extend_from_slice(&graph.adjacency);
        self.occluders.clear();
        self.occluders.extend(graph.occluders.iter().cloned());
        self.connections.clear();
        self.connections
            .extend(graph.connections.iter().map(|&(a, b)| EdgeRecord { a, b }));
        self.dropped_connections = graph.dropped_connections;
        self.dropped_patches = dropped_patches;
        self.truncated = dropped_patches > 0 || self.dropped_connections > 0;
        if self.truncated {
            tracing::warn!(
                dropped_patches,
                dropped_connections = self.dropped_connections,
                max_patches = MAX_PATCHES,
                max_edges = MAX_EDGES,
                "perception output truncated to the belief message caps"
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use jumble_types::{Aabb, PointXYZRGB, Pose};

    const W: usize = 640;
    const H: usize = 480;

    /// Camera 0.5 m above the table looking straight down: world = (x, -y, 0.5 - z).
    fn down_pose() -> Pose {
        Pose::from_rotation_translation(
            [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]],
            [0.0, 0.0, 0.5],
        )
    }

    fn workspace() -> Aabb {
        Aabb::new([-1.0, -1.0, 0.0], [1.0, 1.0, 0.3])
    }

    /// A frame from a per-pixel (depth, colour) function; depth 0.5 is the table top.
    fn frame(f: impl Fn(usize, usize) -> Option<(f32, [u8; 3])>) -> Vec<PointXYZRGB> {
        let mut pts = Vec::with_capacity(W * H);
        for v in 0..H {
            for u in 0..W {
                pts.push(match f(u, v) {
                    Some((z, c)) => PointXYZRGB {
                        x: (u as f32 - 319.5) * z / 525.0,
                        y: (v as f32 - 239.5) * z / 525.0,
                        z,
                        rgba: [c[0], c[1], c[2], 255],
                    },
                    None => PointXYZRGB::INVALID,
                });
            }
        }
        pts
    }

    const RED: [u8; 3] = [200, 20, 20];
    const BLUE: [u8; 3] = [20, 60, 200];
    const GREEN: [u8; 3] = [30, 160, 50];
    const TABLE: [u8; 3] = [160, 150, 130];

    fn inside(u: usize, v: usize, u0: usize, u1: usize, v0: usize, v1: usize) -> bool {
        (u0..u1).contains(&u) && (v0..v1).contains(&v)
    }

    /// Red and blue box tops touching at the same height, a green one nearer that overlaps the
    /// blue one's lower edge (occluding it), on a table.
    fn boxes() -> Vec<PointXYZRGB> {
        frame(|u, v| {
            Some(if inside(u, v, 250, 320, 300, 330) {
                (0.44, GREEN)
            } else if inside(u, v, 100, 200, 200, 300) {
                (0.46, RED)
            } else if inside(u, v, 200, 300, 200, 300) {
                (0.46, BLUE)
            } else {
                (0.5, TABLE)
            })
        })
    }

    /// A W x H frame seen from [`down_pose`] over [`workspace`].
    fn view(points: &[PointXYZRGB], table_z: f32) -> CameraFrame<'_> {
        CameraFrame {
            points,
            width: W,
            height: H,
            intrinsics: jumble_types::Intrinsics::KINECT_V1,
            world_from_camera: down_pose(),
            workspace: workspace(),
            table_z,
        }
    }

    fn run(pts: &[PointXYZRGB], table_z: f32) -> PerceptionOutput {
        let mut p = Perception::with_defaults().expect("shipped model");
        p.process(&view(pts, table_z)).expect("valid frame")
    }

    /// `pts` on a table at height 0 through a pipeline with `config` and the shipped model,
    /// its invariants checked.
    fn run_with(config: PerceptionConfig, pts: &[PointXYZRGB]) -> PerceptionOutput {
        let mut p = Perception::new(config, PairModel::embedded().unwrap()).unwrap();
        let out = p.process(&view(pts, 0.0)).expect("valid frame");
        check_invariants(&out);
        out
    }

    fn check_invariants(out: &PerceptionOutput) {
        let n = out.patches.len();
        assert!(n <= MAX_PATCHES);
        assert_eq!(out.patch_of_pixel.len(), out.width * out.height);
        let mut counts = vec![0u32; n];
        for &id in &out.patch_of_pixel {
            if id != NO_PATCH {
                assert!((id as usize) < n);
                counts[id as usize] += 1;
            }
        }
        for (k, p) in out.patches.iter().enumerate() {
            assert_eq!(p.pixel_count, counts[k]);
            assert!(p.border_occluded <= p.border_total);
            assert!(p.mean_rgb.iter().all(|c| (0.0..=1.0).contains(c)));
        }
        assert_eq!(out.pair_probabilities.len(), n * n.saturating_sub(1) / 2);
        assert!(out.pair_probabilities.iter().all(|p| *p > 0.0 && *p < 1.0));
        assert!(out.connections.len() <= MAX_EDGES);
        for w in out.connections.windows(2) {
            assert!((w[0].a, w[0].b) < (w[1].a, w[1].b));
        }
        for e in &out.connections {
            assert!(e.a < e.b && (e.b as usize) < n);
        }
    }

    #[test]
    fn boxes_become_patches_with_adjacency_and_occlusion() {
        let out = run(&boxes(), 0.0);
        check_invariants(&out);
        assert_eq!(out.patches.len(), 3, "{:?}", out.patches);
        // Raster order of first pixels: red (100, 200), blue (200, 200), green (250, 300).
        let id = |u: usize, v: usize| out.patch_of_pixel[v * W + u];
        let (red, blue, green) = (id(150, 250), id(250, 250), id(280, 315));
        assert_eq!((red, blue, green), (0, 1, 2));
        // The table is gone; the patch borders are exact.
        assert_eq!(id(50, 50), NO_PATCH);
        assert_eq!(out.patches[0].pixel_count, 100 * 100);
        // Touching pairs are connections; red-green do not touch and share no occluder.
        let edges: Vec<(u16, u16)> = out.connections.iter().map(|e| (e.a, e.b)).collect();
        assert_eq!(edges, vec![(0, 1), (1, 2)]);
        // Green occludes blue, nobody occludes green.
        assert_eq!(out.occluders[1], vec![2]);
        assert!(out.occluders[2].is_empty());
        assert!(out.patches[1].border_occluded > 0);
        assert_eq!(out.patches[2].border_occluded, 0);
        let e = &out.adjacency[0];
        assert_eq!((e.a, e.b, e.pairs), (0, 1, 100));
        assert!(e.mean_step().abs() < 1e-4);
        assert!(e.neighbour_3d && e.front.is_none());
        let e = &out.adjacency[1];
        assert_eq!((e.a, e.b), (1, 2));
        assert!(!e.neighbour_3d && e.front == Some(2));
        assert_eq!(out.plane.map(|p| p.source), Some(PlaneSource::Known));
    }

    #[test]
    fn unknown_table_height_uses_ransac() {
        let known = run(&boxes(), 0.0);
        let ransac = run(&boxes(), f32::NAN);
        let plane = ransac.plane.expect("plane found");
        assert_eq!(plane.source, PlaneSource::Ransac);
        assert!(plane.offset.abs() < 1e-3 && plane.normal[2] > 0.999);
        assert_eq!(known.patch_of_pixel, ransac.patch_of_pixel);
    }

    #[test]
    fn empty_workspace_all_nan_and_single_patch() {
        let pts = boxes();
        let mut p = Perception::with_defaults().expect("shipped model");
        let far = Aabb::new([5.0, 5.0, 0.0], [6.0, 6.0, 1.0]);
        let out = p
            .process(&CameraFrame {
                workspace: far,
                ..view(&pts, 0.0)
            })
            .expect("valid frame");
        check_invariants(&out);
        assert!(out.patches.is_empty() && out.pair_probabilities.is_empty());
        assert!(out.patch_of_pixel.iter().all(|&id| id == NO_PATCH));

        let nan = vec![PointXYZRGB::INVALID; W * H];
        for table_z in [0.0, f32::NAN] {
            let out = p.process(&view(&nan, table_z)).expect("valid frame");
            check_invariants(&out);
            assert!(out.patches.is_empty() && out.connections.is_empty());
        }

        let single = frame(|u, v| {
            Some(if inside(u, v, 300, 340, 200, 240) {
                (0.45, RED)
            } else {
                (0.5, TABLE)
            })
        });
        let out = p.process(&view(&single, 0.0)).expect("valid frame");
        check_invariants(&out);
        assert_eq!(out.patches.len(), 1);
        assert!(out.pair_probabilities.is_empty() && out.connections.is_empty());
        assert_eq!(out.patches[0].border_total, 4 * 40 - 4);
    }

    #[test]
    fn a_decimated_frame_gives_the_same_patches_at_full_resolution() {
        let pts = boxes();
        let config = PerceptionConfig {
            decimation: 2,
            ..PerceptionConfig::default()
        };
        let mut p = Perception::new(config, PairModel::embedded().unwrap()).unwrap();
        p.reserve(W, H);
        let out = p.process(&view(&pts, 0.0)).expect("valid frame");
        check_invariants(&out);
        let full = run(&pts, 0.0);
        assert_eq!(out.patches.len(), full.patches.len());
        // The map agrees with the full-resolution one on every pixel: the block edges fall on
        // the boxes' (even) edges, so no block mixes two surfaces.
        assert_eq!(out.patch_of_pixel, full.patch_of_pixel);
        let edges = |o: &PerceptionOutput| -> Vec<(u16, u16)> {
            o.connections.iter().map(|e| (e.a, e.b)).collect()
        };
        assert_eq!(edges(&out), edges(&full));
        assert_eq!(out.occluders, full.occluders);
        for (a, b) in out.patches.iter().zip(&full.patches) {
            for k in 0..3 {
                assert!((a.centroid[k] - b.centroid[k]).abs() < 2e-3, "{a:?} {b:?}");
            }
        }
        // The pair probabilities are of the same patches, seen coarser: close, not equal.
        for (a, b) in out.pair_probabilities.iter().zip(&full.pair_probabilities) {
            assert!((a - b).abs() < 0.2, "{a} {b}");
        }
    }

    #[test]
    fn a_face_under_a_brightness_gradient_is_one_patch_when_seams_are_joined() {
        // A box top whose red fades from 230 to 70 left to right (more than twice the colour
        // limit), beside a blue one and under a green one as in `boxes`.
        let pts = frame(|u, v| {
            Some(if inside(u, v, 250, 320, 300, 330) {
                (0.44, GREEN)
            } else if inside(u, v, 100, 200, 200, 300) {
                let red = 230.0 - 160.0 * (u - 100) as f32 / 99.0;
                (0.46, [red as u8, 20, 20])
            } else if inside(u, v, 200, 300, 200, 300) {
                (0.46, BLUE)
            } else {
                (0.5, TABLE)
            })
        });
        let segment = |seam_colour_distance: f32| {
            let config = PerceptionConfig {
                seam_colour_distance,
                ..PerceptionConfig::default()
            };
            let out = run_with(config, &pts);
            let id = |u: usize, v: usize| out.patch_of_pixel[v * W + u];
            (
                out.patches.len(),
                id(105, 250) == id(195, 250),
                id(195, 250) == id(250, 250),
            )
        };
        let (bands, joined, into_blue) = segment(0.0);
        assert!(bands >= 4 && !joined && !into_blue, "{bands} patches");
        // Joined: the red face, the blue and the green top; the colour step to the blue top
        // and the depth step to the green one are edges, not seams.
        assert_eq!(segment(0.05), (3, true, false));
    }

    #[test]
    fn thin_fragments_merge_into_their_compatible_neighbour_only_when_asked() {
        // A red box top with a 3-pixel strip of darker red along its lower edge (a smeared
        // edge), a compact darker-red square inside it, and a blue strip along its upper edge.
        const DARK_RED: [u8; 3] = [160, 20, 20];
        let pts = frame(|u, v| {
            Some(if inside(u, v, 100, 200, 197, 200) {
                (0.46, BLUE)
            } else if inside(u, v, 100, 200, 300, 303) || inside(u, v, 140, 160, 240, 260) {
                (0.46, DARK_RED)
            } else if inside(u, v, 100, 200, 200, 300) {
                (0.46, RED)
            } else {
                (0.5, TABLE)
            })
        });
        // (patches, pixels of the box's patch, the red strip is in it, pixels of the square)
        let segment = |thin_patch_width: f32| {
            let config = PerceptionConfig {
                thin_patch_width,
                ..PerceptionConfig::default()
            };
            let out = run_with(config, &pts);
            let id = |u: usize, v: usize| out.patch_of_pixel[v * W + u];
            let pixels = |u: usize, v: usize| out.patches[id(u, v) as usize].pixel_count;
            let joined = id(120, 250) == id(150, 301);
            (
                out.patches.len(),
                pixels(120, 250),
                joined,
                pixels(150, 250),
            )
        };
        // Off (the default): box, red strip, square and blue strip are four patches.
        assert_eq!(segment(0.0), (4, 100 * 100 - 400, false, 400));
        // On: the red strip (width about 3) joins the box; the square (width about 10) stays,
        // and so does the blue strip, whose colour is not compatible.
        assert_eq!(segment(6.0), (3, 100 * 100 - 400 + 300, true, 400));
        let negative = PerceptionConfig {
            thin_patch_width: -1.0,
            ..PerceptionConfig::default()
        };
        assert!(negative.validate().is_err());

        // The blue strip without a colour-compatible neighbour: kept, dropped, or joined to
        // the box it is coplanar with. (patches, the strip's patch, dropped thin fragments)
        let fallback = |thin_patch_fallback: ThinFallback| {
            let config = PerceptionConfig {
                thin_patch_width: 6.0,
                thin_patch_fallback,
                ..PerceptionConfig::default()
            };
            let out = run_with(config, &pts);
            let id = |u: usize, v: usize| out.patch_of_pixel[v * W + u];
            let strip = match id(150, 198) {
                NO_PATCH => None,
                s => Some(s == id(120, 250)),
            };
            (out.patches.len(), strip, out.dropped_thin)
        };
        assert_eq!(fallback(ThinFallback::Keep), (3, Some(false), 0));
        assert_eq!(fallback(ThinFallback::Drop), (2, None, 1));
        assert_eq!(fallback(ThinFallback::Coplanar), (2, Some(true), 0));
        // A strip on the box's plane but facing another way (a face seen edge-on) stays.
        let tilted = frame(|u, v| {
            Some(if inside(u, v, 100, 200, 197, 200) {
                (0.46 - 0.004 * (200 - v) as f32, BLUE)
            } else if inside(u, v, 100, 200, 200, 300) {
                (0.46, RED)
            } else {
                (0.5, TABLE)
            })
        });
        let config = PerceptionConfig {
            thin_patch_width: 6.0,
            thin_patch_fallback: ThinFallback::Coplanar,
            ..PerceptionConfig::default()
        };
        let mut p = Perception::new(config, PairModel::embedded().unwrap()).unwrap();
        let out = p.process(&view(&tilted, 0.0)).expect("valid frame");
        let id = |u: usize, v: usize| out.patch_of_pixel[v * W + u];
        assert_ne!(
            id(150, 198),
            id(120, 250),
            "the tilted strip joined the box"
        );
    }

    #[test]
    fn reserving_for_a_frame_size_changes_no_result() {
        let pts = boxes();
        let plain = run(&pts, 0.0);
        let mut p = Perception::with_defaults().expect("shipped model");
        p.reserve(W, H);
        let reserved = p.process(&view(&pts, 0.0)).expect("valid frame");
        assert_eq!(reserved.patch_of_pixel, plain.patch_of_pixel);
        assert_eq!(reserved.pair_probabilities, plain.pair_probabilities);
        // A smaller reservation than the frame only means the frame grows the buffers.
        let mut p = Perception::with_defaults().expect("shipped model");
        p.reserve(16, 16);
        let grown = p.process(&view(&pts, 0.0)).expect("valid frame");
        assert_eq!(grown.patch_of_pixel, plain.patch_of_pixel);
    }

    #[test]
    fn more_patches_than_the_message_holds_are_capped() {
        // A 16-pixel checkerboard of red and blue tiles: 40 x 30 = 1200 patches.
        let pts = frame(|u, v| {
            Some((
                0.46,
                if (u / 16 + v / 16) % 2 == 0 {
                    RED
                } else {
                    BLUE
                },
            ))
        });
        let out = run(&pts, 0.0);
        check_invariants(&out);
        assert!(out.truncated);
        assert_eq!(out.patches.len(), MAX_PATCHES);
        assert_eq!(out.dropped_patches, 1200 - MAX_PATCHES);
        assert!(!out.connections.is_empty());
    }

    #[test]
    fn bad_frames_are_typed_errors() {
        let pts = boxes();
        let mut p = Perception::with_defaults().expect("shipped model");
        let frame = view(&pts, 0.0);
        assert!(matches!(
            p.process(&view(&pts[..100], 0.0)),
            Err(PerceptionError::FrameSize { .. })
        ));
        assert!(matches!(
            p.process(&CameraFrame {
                width: usize::MAX,
                height: 2,
                ..frame
            }),
            Err(PerceptionError::FrameSize { .. })
        ));
        let mut bad = down_pose();
        bad.m[0] = f32::NAN;
        assert_eq!(
            p.process(&CameraFrame {
                world_from_camera: bad,
                ..frame
            })
            .err(),
            Some(PerceptionError::Pose)
        );
        let flat = Aabb::new([0.0; 3], [1.0, 1.0, 0.0]);
        assert_eq!(
            p.process(&CameraFrame {
                workspace: flat,
                ..frame
            })
            .err(),
            Some(PerceptionError::Workspace)
        );
        assert_eq!(
            p.process(&CameraFrame {
                table_z: f32::INFINITY,
                ..frame
            })
            .err(),
            Some(PerceptionError::TableZ)
        );
        // Zero-sized frames are fine and empty.
        let out = p
            .process(&CameraFrame {
                width: 0,
                height: 0,
                ..view(&[], 0.0)
            })
            .expect("empty frame");
        assert!(out.patches.is_empty());
    }

    #[test]
    fn pixel_valued_fields_scale_with_the_focal_length_and_nothing_else_does() {
        let cfg = PerceptionConfig {
            thin_patch_width: 6.0,
            ..PerceptionConfig::default()
        };
        assert_eq!(cfg.at_focal_length(cfg.focal_px), cfg);
        let double = cfg.at_focal_length(2.0 * cfg.focal_px);
        assert_eq!(double.normal_radius, 2 * cfg.normal_radius);
        assert_eq!(double.min_patch_pixels, 4 * cfg.min_patch_pixels);
        assert_eq!(double.thin_patch_width, 2.0 * cfg.thin_patch_width);
        assert_eq!(double.gap_pixels, 2 * cfg.gap_pixels);
        assert_eq!(double.min_occluding_pixels, 2 * cfg.min_occluding_pixels);
        // The depth step at a depth is the same slope: the footprint halves with the pixels.
        let z = 0.5;
        let slope_allowance = |c: &PerceptionConfig| c.depth_step_limit(z) - c.depth_step_abs;
        assert!((slope_allowance(&double) - slope_allowance(&cfg) / 2.0).abs() < 1e-7);
        let metric = PerceptionConfig {
            normal_radius: cfg.normal_radius,
            min_patch_pixels: cfg.min_patch_pixels,
            thin_patch_width: cfg.thin_patch_width,
            gap_pixels: cfg.gap_pixels,
            min_occluding_pixels: cfg.min_occluding_pixels,
            focal_px: cfg.focal_px,
            ..double.clone()
        };
        assert_eq!(metric, cfg, "only the pixel-valued fields change");
        // A far wider lens never asks for more than the window the pipeline allows.
        let huge = cfg.at_focal_length(20.0 * cfg.focal_px);
        assert_eq!(huge.normal_radius, MAX_WINDOW_RADIUS);
        assert_eq!(huge.gap_pixels, MAX_WINDOW_RADIUS);
        // A focal length that is not a positive number is refused on the frame.
        let mut p = Perception::with_defaults().expect("shipped model");
        let pts = vec![PointXYZRGB::INVALID; W * H];
        let frame = CameraFrame {
            intrinsics: jumble_types::Intrinsics {
                fx: f32::NAN,
                ..jumble_types::Intrinsics::KINECT_V1
            },
            ..view(&pts, 0.0)
        };
        assert!(matches!(
            p.process(&frame),
            Err(PerceptionError::Intrinsics(_))
        ));
    }

    #[test]
    fn config_validation_and_serde() {
        let cfg = PerceptionConfig::default();
        cfg.validate().expect("defaults are valid");
        let text = serde_json::to_string(&cfg).expect("serialise");
        let back: PerceptionConfig = serde_json::from_str(&text).expect("parse");
        assert_eq!(back, cfg);
        assert!(serde_json::from_str::<PerceptionConfig>(r#"{"colour_distanse": 0.1}"#).is_err());
        let partial: PerceptionConfig =
            serde_json::from_str(r#"{"min_patch_pixels": 50}"#).expect("partial config");
        assert_eq!(partial.min_patch_pixels, 50);
        let bad = PerceptionConfig {
            normal_radius: 0,
            ..PerceptionConfig::default()
        };
        assert!(matches!(
            bad.validate(),
            Err(PerceptionError::Config {
                field: "normal_radius",
                ..
            })
        ));
        let bad = PerceptionConfig {
            colour_distance: f32::NAN,
            ..PerceptionConfig::default()
        };
        assert!(Perception::new(bad, PairModel::neutral()).is_err());
        for (bad, field) in [
            (
                PerceptionConfig {
                    decimation: 0,
                    ..PerceptionConfig::default()
                },
                "decimation",
            ),
            (
                PerceptionConfig {
                    decimation: 5,
                    ..PerceptionConfig::default()
                },
                "decimation",
            ),
            (
                PerceptionConfig {
                    seam_colour_distance: -0.1,
                    ..PerceptionConfig::default()
                },
                "seam_colour_distance",
            ),
        ] {
            assert!(
                matches!(bad.validate(), Err(PerceptionError::Config { field: f, .. }) if f == field),
                "{field}"
            );
        }
        let text = r#"{"thin_patch_fallback": "coplanar", "decimation": 2}"#;
        let parsed: PerceptionConfig = serde_json::from_str(text).expect("the new fields parse");
        assert_eq!(parsed.thin_patch_fallback, ThinFallback::Coplanar);
        assert!(
            serde_json::from_str::<PerceptionConfig>(r#"{"thin_patch_fallback": "x"}"#).is_err()
        );
    }
}
