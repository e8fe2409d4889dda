//! Configuration of the simulated world. `Default` holds the values the simulator is run with;
//! unknown fields are rejected so that a typo in a config file is an error, not a silent default.

use jumble_types::{Aabb, Intrinsics};
use rand::Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use crate::SimError;
use crate::catalogue::CatalogueChoice;
use Rule::{Finite, Holds, NonNegative, Positive, Range, Unit};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct SimConfig {
    /// The objects scenes are built from: `"bricks"` (the default), `"household"` or a catalogue
    /// file. Left out of a written config when it is the bricks, so that configs written before
    /// the choice existed read (and hash) the same.
    #[serde(skip_serializing_if = "CatalogueChoice::is_bricks")]
    pub catalogue: CatalogueChoice,
    /// What decides a grasp's outcome: the physics arm (the default) or the planner's own grasp
    /// model on the ground-truth composition ([`WorldKind::Model`]). Left out of a written
    /// config when it is physics, as the catalogue is.
    #[serde(skip_serializing_if = "WorldKind::is_physics")]
    pub world: WorldKind,
    pub camera: CameraConfig,
    pub noise: NoiseConfig,
    /// The region the arm may act in and where scenes must end up (world frame, metres, z up,
    /// table top at z = 0).
    pub workspace: WorkspaceConfig,
    pub table: TableConfig,
    pub scene: SceneConfig,
    pub physics: PhysicsConfig,
    pub arm: ArmConfig,
    pub success: SuccessModel,
    pub episode: EpisodeConfig,
}

/// The world grasps act on (`[sim] world`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WorldKind {
    /// The physics arm: fingers descend, push light neighbours aside and clamp; a held object
    /// slips with the simulator's own success model; the pile settles after every grasp.
    #[default]
    Physics,
    /// The paper's simulated search (Fig. 15: "simulated dynamics and observation
    /// probabilities"): the planner's grasp model decides every grasp, evaluated on the
    /// ground-truth composition of the frame the arm sees, and nothing moves but the lifted
    /// object. Planning quality and the model's mismatch with physics can then be told apart.
    Model,
}

impl WorldKind {
    pub fn is_physics(&self) -> bool {
        *self == WorldKind::Physics
    }

    pub fn name(self) -> &'static str {
        match self {
            WorldKind::Physics => "physics",
            WorldKind::Model => "model",
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct WorkspaceConfig {
    pub min: [f32; 3],
    pub max: [f32; 3],
}

impl Default for WorkspaceConfig {
    fn default() -> Self {
        WorkspaceConfig {
            min: [-0.20, -0.15, 0.0],
            max: [0.20, 0.15, 0.15],
        }
    }
}

impl WorkspaceConfig {
    pub fn aabb(&self) -> Aabb {
        Aabb::new(self.min, self.max)
    }
}

/// A Kinect v1-like pinhole camera placed on a sphere around `target`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CameraConfig {
    pub width: u32,
    pub height: u32,
    pub intrinsics: Intrinsics,
    /// The world point the optical axis goes through.
    pub target: [f32; 3],
    /// Distance from the camera centre to `target` (metres).
    pub distance: f32,
    /// Angle of the optical axis below the horizontal (degrees; 90 = straight down).
    pub elevation_deg: f32,
    /// Direction the camera stands in, seen from the target: 0 = in front (-y side, looking
    /// towards +y), 90 = on the +x side (degrees, counter-clockwise about z).
    pub azimuth_deg: f32,
    /// Returns nearer than this are dropped (Kinect v1: about 0.4 m).
    pub min_range: f32,
    /// Returns farther than this are dropped.
    pub max_range: f32,
    /// `occlusion()` renders at width / factor x height / factor.
    pub occlusion_downsample: u32,
}

impl Default for CameraConfig {
    fn default() -> Self {
        CameraConfig {
            width: 640,
            height: 480,
            intrinsics: Intrinsics::KINECT_V1,
            target: [0.0, 0.0, 0.02],
            distance: 0.45,
            elevation_deg: 65.0,
            azimuth_deg: 0.0,
            min_range: 0.4,
            max_range: 4.0,
            occlusion_downsample: 4,
        }
    }
}

/// Sensor noise of the simulated Kinect.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NoiseConfig {
    /// Axial (camera z) noise sigma(z) = a + b (z - z0)^2 metres (Nguyen et al. 2012 for the
    /// Kinect v1).
    pub depth_sigma_a: f32,
    pub depth_sigma_b: f32,
    pub depth_sigma_z0: f32,
    /// Structured-light depth (Kinect v1 and its kin) is triangulated from a disparity that the
    /// sensor measures with some noise and reports in fixed steps (1/8 pixel): inverse depth
    /// 1 / z gets Gaussian noise of `disparity_sigma` and is then rounded to a multiple of
    /// `disparity_quantum` (both 1 / m; the Kinect v1's step is 1 / (8 f b) = 0.0029 / m for
    /// f = 580 px and a 7.5 cm baseline, so depth comes in steps of 0.0029 z^2). 0 turns
    /// either off. Applied after the axial noise above (set it to 0 for a pure disparity model).
    pub disparity_sigma: f32,
    pub disparity_quantum: f32,
    /// Depth reported in whole units of this size (m; OpenNI reports millimetres: 0.001).
    /// 0: unrounded.
    pub depth_unit: f32,
    /// Gaussian noise per colour channel (fraction of full scale, e.g. 6/255).
    pub colour_sigma: f32,
    /// Brightness falls off towards the image corners as 1 - vignetting * r^2, r the distance
    /// from the principal point over half the image diagonal (lens vignetting and an uneven
    /// light: a large flat face is not one colour). 0: uniform; must be below 1.
    pub vignetting: f32,
    /// Fraction of object parts that are printed (0: every part one plain colour): a printed
    /// part carries a rectangle of another colour centred on each face, over 40-80 % of the
    /// face's sides, as packaging print, a label or a logo does. Which parts, which colour and
    /// how large are fixed per object and part, so an object looks the same in every frame.
    pub print_fraction: f32,
    /// The colour image's registration error against the depth, in pixels (x right, y down):
    /// the colour a pixel reports is the one seen at (u + dx, v + dy). A Kinect v1's colour
    /// camera sits beside its depth camera and is registered to it to a pixel or two, so along a
    /// depth edge a strip of the object in front gets the colour of what lies behind it. [0, 0]:
    /// exact.
    pub colour_offset_px: [i32; 2],
    /// Pixels the near depth spills past a depth edge along the image rows (0: none). A
    /// structured-light or stereo camera matches windows along its baseline, and a window
    /// straddling a depth edge takes the near surface's depth, so the first pixels of what
    /// lies behind an object's left and right outline report the object's depth with the
    /// background's colour. `jumble depth-noise` measures it on recordings (the colour
    /// outline lies further inside objects along the rows than along the columns).
    pub depth_spill_px: u32,
    /// Dropout probability ramps linearly from 0 at this angle between the ray and the surface
    /// normal ...
    pub dropout_start_deg: f32,
    /// ... to 1 at this angle (grazing returns are lost).
    pub dropout_full_deg: f32,
    /// Fraction of light that is ambient; the rest is Lambertian from `light_direction`.
    pub ambient: f32,
    /// Direction towards the light (world frame; normalised on use).
    pub light_direction: [f32; 3],
}

impl Default for NoiseConfig {
    fn default() -> Self {
        NoiseConfig {
            depth_sigma_a: 0.0012,
            depth_sigma_b: 0.0019,
            depth_sigma_z0: 0.4,
            disparity_sigma: 0.0,
            disparity_quantum: 0.0,
            depth_unit: 0.0,
            colour_sigma: 6.0 / 255.0,
            vignetting: 0.0,
            print_fraction: 0.0,
            colour_offset_px: [0, 0],
            depth_spill_px: 0,
            dropout_start_deg: 70.0,
            dropout_full_deg: 85.0,
            ambient: 0.45,
            light_direction: [0.2, -0.4, 1.0],
        }
    }
}

/// No reported depth is nearer than this (m): noise cannot move a point behind the camera.
const MIN_DEPTH: f32 = 1e-3;

impl NoiseConfig {
    /// No depth or colour noise and no dropouts (shading stays): for ground-truth renders.
    pub fn noiseless() -> NoiseConfig {
        NoiseConfig {
            depth_sigma_a: 0.0,
            depth_sigma_b: 0.0,
            colour_sigma: 0.0,
            dropout_start_deg: 90.0,
            dropout_full_deg: 90.0,
            ..NoiseConfig::default()
        }
    }

    /// Axial depth noise sigma at camera depth `z` (metres).
    pub fn depth_sigma(&self, z: f32) -> f32 {
        let d = z - self.depth_sigma_z0;
        self.depth_sigma_a + self.depth_sigma_b * d * d
    }

    /// The depth the camera reports for a surface at camera depth `depth`: axial noise, then
    /// disparity noise and quantization, then rounding to the depth unit. Draws from `rng` only
    /// for the noise terms that are on.
    pub fn measured_depth<R: Rng + ?Sized>(&self, depth: f32, rng: &mut R) -> f32 {
        let mut z = depth;
        let sigma = self.depth_sigma(depth);
        if sigma > 0.0 {
            z += sigma * rng.sample::<f32, _>(StandardNormal);
        }
        if self.disparity_sigma > 0.0 || self.disparity_quantum > 0.0 {
            let mut w = 1.0 / z.max(MIN_DEPTH);
            if self.disparity_sigma > 0.0 {
                w += self.disparity_sigma * rng.sample::<f32, _>(StandardNormal);
            }
            if self.disparity_quantum > 0.0 {
                w = (w / self.disparity_quantum).round().max(1.0) * self.disparity_quantum;
            }
            z = 1.0 / w.max(f32::MIN_POSITIVE);
        }
        if self.depth_unit > 0.0 {
            z = (z / self.depth_unit).round() * self.depth_unit;
        }
        z.max(MIN_DEPTH)
    }

    /// Brightness factor at pixel (u, v) of a camera with these intrinsics and size.
    pub fn vignetting_factor(
        &self,
        u: f32,
        v: f32,
        intrinsics: &Intrinsics,
        size: [u32; 2],
    ) -> f32 {
        if self.vignetting == 0.0 {
            return 1.0;
        }
        let half_diagonal2 = 0.25 * ((size[0] * size[0] + size[1] * size[1]) as f32);
        let (du, dv) = (u - intrinsics.cx, v - intrinsics.cy);
        let r2 = ((du * du + dv * dv) / half_diagonal2).min(1.0);
        1.0 - self.vignetting * r2
    }

    /// Probability that a return at `angle_deg` between ray and normal is dropped.
    pub fn dropout_probability(&self, angle_deg: f32) -> f32 {
        if angle_deg <= self.dropout_start_deg {
            0.0
        } else if angle_deg >= self.dropout_full_deg {
            1.0
        } else {
            (angle_deg - self.dropout_start_deg) / (self.dropout_full_deg - self.dropout_start_deg)
        }
    }
}

/// The table: a rectangle at z = 0 (larger than the workspace). Rays that miss it return NaN.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TableConfig {
    pub min_xy: [f32; 2],
    pub max_xy: [f32; 2],
    /// Table colour, linear RGB in [0, 1].
    pub colour: [f32; 3],
    /// Colour of pixels that see past the table (the floor); their points are NaN.
    pub background_colour: [f32; 3],
}

impl Default for TableConfig {
    fn default() -> Self {
        TableConfig {
            min_xy: [-0.30, -0.22],
            max_xy: [0.30, 0.30],
            colour: [0.62, 0.58, 0.52],
            background_colour: [0.15, 0.15, 0.17],
        }
    }
}

/// Scene generation: objects dropped into a box above the table, the box emptied onto it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SceneConfig {
    /// Number of bricks in a table-clearing scene, inclusive range.
    pub clearing_objects: [u32; 2],
    /// Number of objects in an object-search scene, inclusive range.
    pub search_objects: [u32; 2],
    /// Fully red objects among them (including the hidden ones).
    pub search_fully_red: [u32; 2],
    /// Partly red compounds among them.
    pub search_partly_red: [u32; 2],
    /// Small fully red bricks dropped first so that the pile covers them.
    pub search_hidden_red: [u32; 2],
    /// A search scene is retried (with a derived seed) unless at least this many objects are at
    /// least `hidden_occlusion` occluded.
    pub search_min_hidden: u32,
    pub hidden_occlusion: f32,
    /// Inner footprint of the drop box (x, y) and its centre on the table.
    pub box_size_xy: [f32; 2],
    pub box_centre_xy: [f32; 2],
    /// Height of the box floor above the table: the pile falls this far when the box is emptied.
    pub box_floor_z: f32,
    /// Objects spawn between these heights above the box floor.
    pub spawn_height: [f32; 2],
    /// Random initial speeds (m/s) and spin (rad/s) at spawn: the shake.
    pub spawn_speed: f32,
    pub spawn_spin: f32,
    /// Physics steps for the pile to settle inside the box (a cap; stops early when asleep).
    pub fill_steps: u32,
    /// Cap on steps after emptying the box.
    pub max_settle_steps: u32,
    /// Attempts (derived seeds) before out-of-workspace objects are re-placed instead.
    pub max_attempts: u32,
}

impl Default for SceneConfig {
    fn default() -> Self {
        SceneConfig {
            clearing_objects: [8, 12],
            search_objects: [10, 13],
            search_fully_red: [2, 4],
            search_partly_red: [1, 3],
            search_hidden_red: [1, 2],
            search_min_hidden: 1,
            hidden_occlusion: 0.6,
            box_size_xy: [0.15, 0.12],
            box_centre_xy: [0.0, 0.0],
            box_floor_z: 0.03,
            spawn_height: [0.01, 0.25],
            spawn_speed: 0.15,
            spawn_spin: 3.0,
            fill_steps: 600,
            max_settle_steps: 2400,
            max_attempts: 6,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PhysicsConfig {
    /// Integration step (seconds).
    pub timestep: f32,
    /// Effective density (kg/m^3): bricks are hollow ABS shells, much lighter than solid ABS.
    pub density: f32,
    pub friction: f32,
    pub restitution: f32,
    /// rapier's length unit: typical object size, scales its tolerances and sleep thresholds.
    pub length_unit: f32,
    pub solver_iterations: u32,
}

impl Default for PhysicsConfig {
    fn default() -> Self {
        PhysicsConfig {
            timestep: 1.0 / 120.0,
            density: 400.0,
            friction: 0.6,
            restitution: 0.05,
            length_unit: 0.02,
            solver_iterations: 4,
        }
    }
}

/// The simulated parallel-jaw gripper (top-down grasps).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ArmConfig {
    /// Maximum opening between the fingers' inner faces (metres).
    pub max_opening: f32,
    /// Finger size along the closing direction (a real parallel gripper's fingers are thin
    /// plates).
    pub finger_thickness: f32,
    /// Finger size across the closing direction.
    pub finger_width: f32,
    /// Horizontal width of the bevel around a fingertip's flat end. An object edge that the
    /// descending finger meets under the bevel slides off its slope and is pushed aside; one
    /// under the flat end (the fingertip eroded by the bevel) stops the finger.
    pub tip_bevel: f32,
    /// Heaviest object a descending finger pushes aside (kg); a heavier one stops it.
    pub max_push_mass: f32,
    /// Vertical length of the fingers (their contact faces span grasp_z .. grasp_z + length).
    pub finger_length: f32,
    /// The closed fingers must be at least this far apart to hold an object.
    pub min_closing_width: f32,
    /// Cap on physics steps for the pile to settle after an object was removed.
    pub max_settle_steps: u32,
}

impl Default for ArmConfig {
    fn default() -> Self {
        ArmConfig {
            max_opening: 0.04,
            finger_thickness: 0.008,
            finger_width: 0.02,
            tip_bevel: 0.003,
            max_push_mass: 0.1,
            finger_length: 0.05,
            min_closing_width: 0.003,
            max_settle_steps: 1200,
        }
    }
}

/// Success probability of a grasp that clamps one object that fits:
/// p = unoccluded - (unoccluded - fully_occluded) * occlusion, with occlusion in [0, 1] the
/// fraction of the object's unoccluded image area that other objects hide.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SuccessModel {
    pub unoccluded: f32,
    pub fully_occluded: f32,
}

impl Default for SuccessModel {
    fn default() -> Self {
        SuccessModel {
            unoccluded: 0.95,
            fully_occluded: 0.5,
        }
    }
}

impl SuccessModel {
    pub fn probability(&self, occlusion: f32) -> f32 {
        let occ = if occlusion.is_finite() {
            occlusion.clamp(0.0, 1.0)
        } else {
            1.0
        };
        (self.unoccluded - (self.unoccluded - self.fully_occluded) * occ).clamp(0.0, 1.0)
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EpisodeConfig {
    /// The paper's table clearing: at most six moves per scene.
    pub clearing_max_moves: u32,
    pub search_max_moves: u32,
}

impl Default for EpisodeConfig {
    fn default() -> Self {
        EpisodeConfig {
            clearing_max_moves: 6,
            search_max_moves: 12,
        }
    }
}

/// What a config value must satisfy. Each section's validation is a list of (field, rule)
/// checked in order ([`check_all`]); the first rule that fails is the error, naming the field.
/// The whole list is built before any rule is checked, so its conditions must not panic on
/// any value (hence `saturating_add` where counts are summed).
enum Rule<'a> {
    /// Finite and > 0.
    Positive(f32),
    /// Finite and >= 0.
    NonNegative(f32),
    /// Every value finite.
    Finite(&'a [f32]),
    /// In [0, 1]; the text says what the value is ("a probability", "in [0, 1]").
    Unit(f32, &'static str),
    /// An inclusive range of counts, min <= max.
    Range([u32; 2]),
    /// A condition of its own, and what to say when it does not hold.
    Holds(bool, &'static str),
}

impl Rule<'_> {
    fn check(&self, field: &str) -> Result<(), SimError> {
        let (ok, message) = match *self {
            Rule::Positive(v) => (
                v.is_finite() && v > 0.0,
                format!("must be positive and finite, got {v}"),
            ),
            Rule::NonNegative(v) => (v.is_finite() && v >= 0.0, format!("must be >= 0, got {v}")),
            Rule::Finite(values) => (
                values.iter().all(|v| v.is_finite()),
                "must be finite".to_string(),
            ),
            Rule::Unit(v, what) => ((0.0..=1.0).contains(&v), format!("must be {what}")),
            Rule::Range(r) => (r[0] <= r[1], format!("range {r:?} has min > max")),
            Rule::Holds(ok, message) => (ok, message.to_string()),
        };
        if ok {
            Ok(())
        } else {
            Err(SimError::Config {
                field: field.to_string(),
                message,
            })
        }
    }
}

fn check_all(rules: &[(&str, Rule)]) -> Result<(), SimError> {
    rules.iter().try_for_each(|(field, rule)| rule.check(field))
}

impl SimConfig {
    /// Parse a TOML config (unknown fields are errors) and validate it.
    pub fn from_toml_str(text: &str) -> Result<SimConfig, SimError> {
        let config: SimConfig = toml::from_str(text).map_err(|e| SimError::Config {
            field: "sim config".into(),
            message: e.to_string(),
        })?;
        config.validate()?;
        Ok(config)
    }

    /// Check every value, section by section; the error names the field.
    pub fn validate(&self) -> Result<(), SimError> {
        if let CatalogueChoice::File(path) = &self.catalogue {
            // Caught when the config is read rather than when a process first builds a scene.
            if !path.is_file() {
                return Err(SimError::Config {
                    field: "catalogue".into(),
                    message: format!("no catalogue file {}", path.display()),
                });
            }
        }
        self.camera.validate()?;
        self.noise.validate()?;
        self.workspace.validate()?;
        self.table.validate(&self.workspace)?;
        self.scene.validate()?;
        self.physics.validate()?;
        self.arm.validate()?;
        self.success.validate()
    }
}

impl CameraConfig {
    fn validate(&self) -> Result<(), SimError> {
        let i = &self.intrinsics;
        check_all(&[
            (
                "camera.width/height",
                Holds(
                    self.width > 0 && self.height > 0 && self.width <= 8192 && self.height <= 8192,
                    "must be 1..=8192",
                ),
            ),
            ("camera.intrinsics.fx", Positive(i.fx)),
            ("camera.intrinsics.fy", Positive(i.fy)),
            ("camera.intrinsics.cx/cy", Finite(&[i.cx, i.cy])),
            ("camera.target", Finite(&self.target)),
            ("camera.distance", Positive(self.distance)),
            (
                "camera.elevation_deg",
                Holds(
                    self.elevation_deg.is_finite()
                        && self.elevation_deg > 0.0
                        && self.elevation_deg <= 90.0,
                    "must be in (0, 90]",
                ),
            ),
            ("camera.azimuth_deg", Finite(&[self.azimuth_deg])),
            ("camera.min_range", NonNegative(self.min_range)),
            (
                "camera.max_range",
                Holds(
                    self.max_range.is_finite() && self.max_range > self.min_range,
                    "must exceed min_range",
                ),
            ),
            (
                "camera.occlusion_downsample",
                Holds(
                    self.occlusion_downsample >= 1
                        && self.occlusion_downsample <= self.width.min(self.height),
                    "must be >= 1 and leave at least one pixel",
                ),
            ),
        ])
    }
}

impl NoiseConfig {
    fn validate(&self) -> Result<(), SimError> {
        let (start, full) = (self.dropout_start_deg, self.dropout_full_deg);
        let light = &self.light_direction;
        check_all(&[
            ("noise.depth_sigma_a", NonNegative(self.depth_sigma_a)),
            ("noise.depth_sigma_b", NonNegative(self.depth_sigma_b)),
            ("noise.disparity_sigma", NonNegative(self.disparity_sigma)),
            (
                "noise.disparity_quantum",
                NonNegative(self.disparity_quantum),
            ),
            ("noise.depth_unit", NonNegative(self.depth_unit)),
            ("noise.colour_sigma", NonNegative(self.colour_sigma)),
            (
                "noise.vignetting",
                Holds(
                    self.vignetting.is_finite() && (0.0..1.0).contains(&self.vignetting),
                    "must be in [0, 1)",
                ),
            ),
            (
                "noise.print_fraction",
                Holds(
                    (0.0..=1.0).contains(&self.print_fraction),
                    "must be in [0, 1]",
                ),
            ),
            (
                "noise.colour_offset_px",
                Holds(
                    self.colour_offset_px.iter().all(|d| d.abs() <= 8),
                    "each must be in -8..=8 pixels",
                ),
            ),
            (
                "noise.depth_spill_px",
                Holds(self.depth_spill_px <= 8, "must be in 0..=8 pixels"),
            ),
            ("noise.depth_sigma_z0", Finite(&[self.depth_sigma_z0])),
            (
                "noise.dropout_start_deg/dropout_full_deg",
                Holds(
                    start.is_finite() && full.is_finite() && 0.0 <= start && start <= full,
                    "need 0 <= start <= full",
                ),
            ),
            ("noise.ambient", Unit(self.ambient, "in [0, 1]")),
            (
                "noise.light_direction",
                Holds(
                    light.iter().all(|v| v.is_finite()) && light.iter().any(|v| *v != 0.0),
                    "must be finite and non-zero",
                ),
            ),
        ])
    }
}

impl WorkspaceConfig {
    fn validate(&self) -> Result<(), SimError> {
        check_all(&[
            (
                "workspace",
                Holds(
                    self.aabb().is_valid(),
                    "needs finite min < max on every axis",
                ),
            ),
            (
                "workspace.min",
                Holds(self.min[2] >= 0.0, "z must be >= 0 (the table top)"),
            ),
        ])
    }
}

impl TableConfig {
    /// The table must also hold the workspace's footprint.
    fn validate(&self, workspace: &WorkspaceConfig) -> Result<(), SimError> {
        let (min, max) = (self.min_xy, self.max_xy);
        let channels = |rgb: [f32; 3]| rgb.iter().all(|v| (0.0..=1.0).contains(v));
        check_all(&[
            (
                "table.min_xy/max_xy",
                Holds(
                    min.iter().chain(&max).all(|v| v.is_finite())
                        && min[0] < max[0]
                        && min[1] < max[1],
                    "need finite min < max",
                ),
            ),
            (
                "table",
                Holds(
                    min[0] <= workspace.min[0]
                        && min[1] <= workspace.min[1]
                        && max[0] >= workspace.max[0]
                        && max[1] >= workspace.max[1],
                    "must contain the workspace footprint",
                ),
            ),
            (
                "table.colour",
                Holds(channels(self.colour), "channels must be in [0, 1]"),
            ),
            (
                "table.background_colour",
                Holds(
                    channels(self.background_colour),
                    "channels must be in [0, 1]",
                ),
            ),
        ])
    }
}

impl SceneConfig {
    fn validate(&self) -> Result<(), SimError> {
        self.validate_counts()?;
        let spawn = self.spawn_height;
        check_all(&[
            (
                "scene.hidden_occlusion",
                Unit(self.hidden_occlusion, "in [0, 1]"),
            ),
            ("scene.box_size_xy", Positive(self.box_size_xy[0])),
            ("scene.box_size_xy", Positive(self.box_size_xy[1])),
            ("scene.box_centre_xy", Finite(&self.box_centre_xy)),
            ("scene.box_floor_z", NonNegative(self.box_floor_z)),
            (
                "scene.spawn_height",
                Holds(
                    spawn.iter().all(|v| v.is_finite() && *v >= 0.0) && spawn[0] <= spawn[1],
                    "need 0 <= min <= max",
                ),
            ),
            ("scene.spawn_speed", NonNegative(self.spawn_speed)),
            ("scene.spawn_spin", NonNegative(self.spawn_spin)),
            (
                "scene.max_settle_steps",
                Holds(self.max_settle_steps >= 1, "must be >= 1"),
            ),
            (
                "scene.max_attempts",
                Holds(self.max_attempts >= 1, "must be >= 1"),
            ),
        ])
    }

    /// The object-count ranges, and that the red and hidden counts fit inside them.
    fn validate_counts(&self) -> Result<(), SimError> {
        let (clearing, search) = (self.clearing_objects, self.search_objects);
        let (fully_red, partly_red) = (self.search_fully_red, self.search_partly_red);
        check_all(&[
            ("scene.clearing_objects", Range(clearing)),
            ("scene.search_objects", Range(search)),
            ("scene.search_fully_red", Range(fully_red)),
            ("scene.search_partly_red", Range(partly_red)),
            ("scene.search_hidden_red", Range(self.search_hidden_red)),
            (
                "scene.*_objects",
                Holds(
                    clearing[0] >= 1 && search[0] >= 1,
                    "need at least one object",
                ),
            ),
            (
                "scene.*_objects",
                Holds(
                    clearing[1] <= 64 && search[1] <= 64,
                    "at most 64 objects (a toy-brick pile, not a stress test)",
                ),
            ),
            (
                "scene.search_fully_red/search_partly_red",
                Holds(
                    fully_red[0].saturating_add(partly_red[0]) <= search[0],
                    "minimum red objects exceed the minimum object count",
                ),
            ),
            (
                "scene.search_hidden_red",
                Holds(
                    self.search_hidden_red[1] <= fully_red[0],
                    "hidden red bricks count as fully red: max must be <= search_fully_red min",
                ),
            ),
        ])
    }
}

impl PhysicsConfig {
    fn validate(&self) -> Result<(), SimError> {
        check_all(&[
            (
                "physics.timestep",
                Holds(
                    self.timestep.is_finite() && self.timestep > 0.0 && self.timestep <= 0.05,
                    "must be in (0, 0.05]",
                ),
            ),
            ("physics.density", Positive(self.density)),
            ("physics.friction", NonNegative(self.friction)),
            ("physics.restitution", Unit(self.restitution, "in [0, 1]")),
            ("physics.length_unit", Positive(self.length_unit)),
            (
                "physics.solver_iterations",
                Holds((1..=64).contains(&self.solver_iterations), "must be 1..=64"),
            ),
        ])
    }
}

impl ArmConfig {
    fn validate(&self) -> Result<(), SimError> {
        let closing = self.min_closing_width;
        check_all(&[
            ("arm.max_opening", Positive(self.max_opening)),
            ("arm.finger_thickness", Positive(self.finger_thickness)),
            ("arm.finger_width", Positive(self.finger_width)),
            (
                "arm.tip_bevel",
                Holds(
                    self.tip_bevel.is_finite()
                        && self.tip_bevel >= 0.0
                        && 2.0 * self.tip_bevel < self.finger_thickness.min(self.finger_width),
                    "must be >= 0 and leave the fingertip a flat end (2 * tip_bevel < finger_thickness, finger_width)",
                ),
            ),
            ("arm.max_push_mass", NonNegative(self.max_push_mass)),
            ("arm.finger_length", Positive(self.finger_length)),
            (
                "arm.min_closing_width",
                Holds(
                    closing.is_finite() && closing >= 0.0 && closing < self.max_opening,
                    "must be in [0, max_opening)",
                ),
            ),
        ])
    }
}

impl SuccessModel {
    fn validate(&self) -> Result<(), SimError> {
        check_all(&[
            ("success.unoccluded", Unit(self.unoccluded, "a probability")),
            (
                "success.fully_occluded",
                Unit(self.fully_occluded, "a probability"),
            ),
        ])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn default_is_valid_and_round_trips() {
        let config = SimConfig::default();
        let text = toml::to_string(&config).expect("serialises");
        // Parsing validates: the default passes every check.
        let parsed = SimConfig::from_toml_str(&text).expect("the default config is valid");
        assert_eq!(parsed, config);
    }

    #[test]
    fn the_catalogue_is_chosen_by_name_or_file() {
        // The default is the bricks and is left out of a written config.
        let text = toml::to_string(&SimConfig::default()).expect("serialises");
        assert!(!text.contains("catalogue"), "{text}");
        let household = SimConfig::from_toml_str("catalogue = \"household\"\n").expect("named");
        assert_eq!(household.catalogue, CatalogueChoice::Household);
        let written = toml::to_string(&household).expect("serialises");
        assert_eq!(
            SimConfig::from_toml_str(&written).expect("parses"),
            household
        );
        let err = SimConfig::from_toml_str("catalogue = \"duplo\"\n")
            .unwrap_err()
            .to_string();
        assert!(err.contains("unknown catalogue \"duplo\""), "{err}");
        let err = SimConfig::from_toml_str("catalogue = \"/nonexistent/objects.toml\"\n")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("catalogue") && err.contains("/nonexistent/objects.toml"),
            "{err}"
        );
    }

    #[test]
    fn unknown_and_bad_fields_are_rejected() {
        let err = SimConfig::from_toml_str("[camera]\nfocal = 3.0\n")
            .unwrap_err()
            .to_string();
        assert!(err.contains("focal"), "{err}");
        let err = SimConfig::from_toml_str("[arm]\nmax_opening = -0.04\n")
            .unwrap_err()
            .to_string();
        assert!(err.contains("arm.max_opening"), "{err}");
        // A bevel as wide as half the 8 mm finger leaves no flat end to land on.
        let err = SimConfig::from_toml_str("[arm]\ntip_bevel = 0.004\n")
            .unwrap_err()
            .to_string();
        assert!(err.contains("arm.tip_bevel"), "{err}");
        let err = SimConfig::from_toml_str("[scene]\nclearing_objects = [5, 2]\n")
            .unwrap_err()
            .to_string();
        assert!(err.contains("scene.clearing_objects"), "{err}");
    }

    /// The Kinect v1's disparity steps: inverse depth on a grid of 0.0029 / m, reported in
    /// millimetres. Depth then comes in steps of about 0.0029 z^2 (2.9 mm at 1 m), a surface
    /// moved by less than a step reports the same depth, and every depth is whole millimetres.
    #[test]
    fn quantized_disparity_reports_depth_in_steps_growing_with_its_square() {
        let n = NoiseConfig {
            depth_sigma_a: 0.0,
            depth_sigma_b: 0.0,
            disparity_quantum: 0.0029,
            depth_unit: 0.001,
            ..NoiseConfig::default()
        };
        let mut rng = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(1);
        let mut reported: Vec<f32> = (0..2000)
            .map(|k| n.measured_depth(0.95 + 0.1 * k as f32 / 2000.0, &mut rng))
            .collect();
        for z in &reported {
            let mm = z * 1e3;
            assert!((mm - mm.round()).abs() < 1e-3, "{z} is not whole mm");
        }
        reported.dedup();
        // 10 cm at about 1 m in steps of 2.9 mm: about 35 distinct depths.
        assert!((30..=40).contains(&reported.len()), "{}", reported.len());
        // One disparity step each, rounded to the millimetre: 2 to 4 mm, 2.9 mm on average.
        let steps: Vec<f32> = reported.windows(2).map(|w| w[1] - w[0]).collect();
        for s in &steps {
            assert!((0.0015..=0.0045).contains(s), "step {s}");
        }
        let mean = steps.iter().sum::<f32>() / steps.len() as f32;
        assert!((mean - 0.0029).abs() < 0.0003, "mean step {mean}");
        let bad = NoiseConfig {
            disparity_quantum: -1.0,
            ..NoiseConfig::default()
        };
        assert!(bad.validate().is_err());
    }

    #[test]
    fn noise_model_matches_the_kinect_formula() {
        let n = NoiseConfig::default();
        assert!((n.depth_sigma(0.4) - 0.0012).abs() < 1e-7);
        assert!((n.depth_sigma(1.4) - (0.0012 + 0.0019)).abs() < 1e-6);
        assert_eq!(n.dropout_probability(60.0), 0.0);
        assert!((n.dropout_probability(77.5) - 0.5).abs() < 1e-6);
        assert_eq!(n.dropout_probability(89.0), 1.0);
        // Off by default: the axial model alone, untouched by the disparity and unit terms.
        let mut rng = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(3);
        let mut again = rand_xoshiro::Xoshiro256PlusPlus::seed_from_u64(3);
        let z = n.measured_depth(1.0, &mut rng);
        let axial: f32 = again.sample(StandardNormal);
        assert_eq!(z, 1.0 + n.depth_sigma(1.0) * axial);
        let m = SuccessModel::default();
        assert!((m.probability(0.0) - 0.95).abs() < 1e-6);
        assert!((m.probability(1.0) - 0.5).abs() < 1e-6);
        assert!((m.probability(f32::NAN) - 0.5).abs() < 1e-6);
    }
}
