//! A Kinect v1-like RGB-D camera rendered by parry3d ray casting.
//!
//! Noise model: axial (camera z) Gaussian noise sigma(z) = a + b (z - z0)^2 (the point moves
//! along its ray), optionally a structured-light camera's disparity noise and 1/8-pixel
//! quantization and the driver's millimetre unit (`NoiseConfig::measured_depth`), Gaussian
//! colour noise per channel on top of ambient + Lambertian shading and optional radial
//! vignetting (`NoiseConfig::vignetting_factor`), returns dropped with a
//! probability ramping up at grazing angles between the ray and the surface normal, and no
//! return outside [min_range, max_range] or past the table edge.
//!
//! Dropped returns keep their colour (the colour camera still sees the surface) and their ground
//! truth label; pixels that miss the table get the background colour, NaN and label 0.

use jumble_types::{
    Aabb, CameraFrame, InstanceLabel, Intrinsics, LABEL_BACKGROUND, PointXYZRGB, Pose,
};
use parry3d::query::{Ray, RayCast};
use parry3d::shape::Cuboid;
use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;
use rand_xoshiro::Xoshiro256PlusPlus;
use rapier3d::math::{Pose as Iso, Rotation, Vector};
use rayon::prelude::*;

use crate::SimError;
use crate::catalogue::Colour;
use crate::config::{CameraConfig, NoiseConfig, SimConfig};
use crate::snapshot::{WorldSnapshot, iso_to_pose};

/// Thickness of the table slab used for ray casting (only its top face is ever hit).
const TABLE_THICKNESS: f32 = 0.02;

/// Counts over one rendered frame.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RenderStats {
    /// Pixels with a finite point.
    pub valid: u32,
    /// Pixels whose surface was hit but whose return was dropped at a grazing angle.
    pub dropped_grazing: u32,
    /// Pixels whose surface was nearer than min_range or farther than max_range.
    pub dropped_range: u32,
    /// Pixels whose ray missed the table and every object.
    pub no_hit: u32,
    /// Pixels that see an object (label >= 1), with or without a return.
    pub object_pixels: u32,
}

impl RenderStats {
    fn add(self, o: RenderStats) -> RenderStats {
        RenderStats {
            valid: self.valid + o.valid,
            dropped_grazing: self.dropped_grazing + o.dropped_grazing,
            dropped_range: self.dropped_range + o.dropped_range,
            no_hit: self.no_hit + o.no_hit,
            object_pixels: self.object_pixels + o.object_pixels,
        }
    }
}

/// How much of an object the camera sees.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ObjectVisibility {
    pub id: InstanceLabel,
    /// Pixels (at the occlusion resolution) where this object is the nearest surface.
    pub visible_pixels: u32,
    /// Pixels where this object would be seen if it were alone on the table.
    pub unoccluded_pixels: u32,
}

impl ObjectVisibility {
    /// Fraction of the object's image that other objects hide, in [0, 1]; 1 when the object is
    /// not in the image at all.
    pub fn occlusion(&self) -> f32 {
        if self.unoccluded_pixels == 0 {
            1.0
        } else {
            1.0 - self.visible_pixels as f32 / self.unoccluded_pixels as f32
        }
    }
}

/// One rendered frame, owning its buffers (for tools and tests; the sensor renders into shared
/// memory with `Camera::render`).
#[derive(Clone, Debug)]
pub struct Frame {
    pub width: u32,
    pub height: u32,
    pub intrinsics: Intrinsics,
    pub world_from_camera: Pose,
    /// Row-major, width * height, camera frame.
    pub points: Vec<PointXYZRGB>,
    /// Ground-truth instance label per pixel (0 = table / background).
    pub labels: Vec<InstanceLabel>,
    pub stats: RenderStats,
}

impl Frame {
    /// The frame as perception takes it: its points and calibration, the `workspace` box, and
    /// the table at `table_z` (NaN: unknown, perception finds the plane).
    pub fn view(&self, workspace: Aabb, table_z: f32) -> CameraFrame<'_> {
        CameraFrame {
            points: &self.points,
            width: self.width as usize,
            height: self.height as usize,
            intrinsics: self.intrinsics,
            world_from_camera: self.world_from_camera,
            workspace,
            table_z,
        }
    }

    /// The colour image as packed RGBA8, row-major (e.g. for writing a PNG).
    pub fn rgba8(&self) -> Vec<u8> {
        self.points.iter().flat_map(|p| p.rgba).collect()
    }
}

/// A cuboid in the camera frame, with its screen-space bounding rectangle for culling.
#[derive(Clone, Copy)]
struct CameraPart {
    cuboid: Cuboid,
    /// Ray origin (the camera centre) in the part frame: the same for every pixel.
    origin_in_part: Vector,
    part_from_camera: Rotation,
    camera_from_part: Rotation,
    label: InstanceLabel,
    /// Index of the object in the snapshot (the table has `usize::MAX`).
    object: usize,
    albedo: [f32; 3],
    /// A printed rectangle on every face: its albedo and its share of each side of the face.
    print: Option<([f32; 3], f32)>,
    /// Inclusive pixel rectangle [u0, u1] x [v0, v1] (in the image being rendered).
    u0: i32,
    u1: i32,
    v0: i32,
    v1: i32,
}

impl CameraPart {
    /// Ray `dir` (camera frame, z = 1) against this part: (depth, camera-frame normal).
    #[inline]
    fn cast(&self, dir: Vector, max_depth: f32) -> Option<(f32, Vector)> {
        let ray = Ray::new(self.origin_in_part, self.part_from_camera * dir);
        self.cuboid
            .cast_local_ray_and_get_normal(&ray, max_depth, true)
            .map(|hit| (hit.time_of_impact, self.camera_from_part * hit.normal))
    }

    /// The albedo where ray `dir` hits this part at `depth` with camera-frame `normal`: the
    /// print's inside its rectangle on the face hit, the part's own elsewhere.
    #[inline]
    fn albedo_at(&self, dir: Vector, depth: f32, normal: Vector) -> [f32; 3] {
        let Some((print, share)) = self.print else {
            return self.albedo;
        };
        let hit = (self.origin_in_part + self.part_from_camera * dir * depth).to_array();
        let n = (self.part_from_camera * normal).abs().to_array();
        let half = self.cuboid.half_extents.to_array();
        let face = if n[0] >= n[1] && n[0] >= n[2] {
            0
        } else if n[1] >= n[2] {
            1
        } else {
            2
        };
        let inside = (0..3)
            .filter(|&k| k != face)
            .all(|k| hit[k].abs() < share * half[k]);
        if inside { print } else { self.albedo }
    }
}

/// Whether part `part` of the object labelled `label` with these half extents is printed, and
/// how (see `NoiseConfig::print_fraction`): a hash of the three, so fixed for the object.
fn print_of(
    fraction: f32,
    label: InstanceLabel,
    part: usize,
    half_extents: Vector,
    colour: Colour,
) -> Option<([f32; 3], f32)> {
    if fraction <= 0.0 {
        return None;
    }
    let mut h = u64::from(label) << 32 ^ part as u64;
    for v in half_extents.to_array() {
        h = splitmix(h ^ u64::from(v.to_bits()));
    }
    let unit = |bits: u64| (bits & 0xff_ffff) as f32 / 16_777_216.0;
    if unit(h) >= fraction {
        return None;
    }
    // One of the other colours: an index over all but the part's own.
    let own = Colour::ALL.iter().position(|&c| c == colour).unwrap_or(0);
    let mut k = (h >> 24) as usize % (Colour::ALL.len() - 1);
    if k >= own {
        k += 1;
    }
    Some((Colour::ALL[k].albedo(), 0.4 + 0.4 * unit(h >> 40)))
}

/// Every pixel of the row-major `points` (`width` wide) takes the colour of the pixel
/// `offset` away from it (clamped to the image): the colour camera's registration error.
fn shift_colours(points: &mut [PointXYZRGB], width: usize, offset: [i32; 2]) {
    let height = points.len() / width.max(1);
    let colours: Vec<[u8; 4]> = points.iter().map(|p| p.rgba).collect();
    let at = |i: usize, d: i32, n: usize| (i as i64 + i64::from(d)).clamp(0, n as i64 - 1) as usize;
    for (i, p) in points.iter_mut().enumerate() {
        let (u, v) = (i % width, i / width);
        p.rgba = colours[at(v, offset[1], height) * width + at(u, offset[0], width)];
    }
}

/// A depth edge for [`spill_depth_along_rows`]: neighbours whose depths differ by more than
/// this share of the nearer one.
const SPILL_EDGE: f32 = 0.02;

/// The `spill` pixels of the far side next to each depth edge along the rows report the near
/// surface's depth, moved along their own rays; their colour and label stay the far side's
/// (see `NoiseConfig::depth_spill_px`). The edges are found on the depths as rendered, and a
/// pixel only ever moves nearer, so two edges spilling onto one pixel leave the nearer depth.
fn spill_depth_along_rows(points: &mut [PointXYZRGB], width: usize, spill: usize) {
    if width < 2 {
        return;
    }
    let depth: Vec<f32> = points
        .iter()
        .map(|p| if p.is_valid() { p.z } else { f32::NAN })
        .collect();
    for (row, d) in points
        .chunks_exact_mut(width)
        .zip(depth.chunks_exact(width))
    {
        for u in 0..width - 1 {
            let (a, b) = (d[u], d[u + 1]);
            let near = a.min(b);
            if !(a.is_finite() && b.is_finite()) || (a - b).abs() <= SPILL_EDGE * near {
                continue;
            }
            let (edge, outward) = if a < b { (u + 1, 1) } else { (u, -1) };
            for k in 0..spill as isize {
                let Some(t) = edge.checked_add_signed(outward * k).filter(|&t| t < width) else {
                    break;
                };
                // The far surface only: the spill ends where it does.
                if !(d[t].is_finite() && d[t] > near * (1.0 + SPILL_EDGE)) {
                    break;
                }
                let p = &mut row[t];
                if near < p.z {
                    let s = near / p.z;
                    p.x *= s;
                    p.y *= s;
                    p.z = near;
                }
            }
        }
    }
}

/// SplitMix64's finaliser: a well-mixed 64-bit hash step.
fn splitmix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

#[derive(Clone, Copy, Debug)]
struct ImageGeometry {
    width: u32,
    height: u32,
    intrinsics: Intrinsics,
}

impl ImageGeometry {
    /// Camera-frame ray direction through pixel (u, v), scaled so that its z is 1 (the ray
    /// parameter is then the depth).
    #[inline]
    fn ray(&self, u: u32, v: u32) -> Vector {
        let k = &self.intrinsics;
        Vector::new((u as f32 - k.cx) / k.fx, (v as f32 - k.cy) / k.fy, 1.0)
    }
}

/// What every row of one frame is rendered against: the image, the parts seen in it, the
/// light (camera frame, unit) and the colour of pixels that see past the table.
#[derive(Clone, Copy)]
struct FrameScene<'a> {
    geometry: &'a ImageGeometry,
    parts: &'a [CameraPart],
    light: Vector,
    background: [u8; 4],
}

/// The simulated Kinect.
#[derive(Clone, Debug)]
pub struct Camera {
    config: CameraConfig,
    noise: NoiseConfig,
    world_from_camera: Iso,
    camera_from_world: Iso,
}

impl Camera {
    pub fn new(config: &CameraConfig, noise: &NoiseConfig) -> Result<Camera, SimError> {
        // Validate with the rest of the config at its defaults: the checks live in one place.
        let whole = SimConfig {
            camera: *config,
            noise: *noise,
            ..SimConfig::default()
        };
        whole.validate()?;
        let world_from_camera = look_at(config);
        Ok(Camera {
            config: *config,
            noise: *noise,
            world_from_camera,
            camera_from_world: world_from_camera.inverse(),
        })
    }

    pub fn from_config(config: &SimConfig) -> Result<Camera, SimError> {
        Camera::new(&config.camera, &config.noise)
    }

    pub fn width(&self) -> u32 {
        self.config.width
    }

    pub fn height(&self) -> u32 {
        self.config.height
    }

    pub fn intrinsics(&self) -> Intrinsics {
        self.config.intrinsics
    }

    pub fn noise(&self) -> &NoiseConfig {
        &self.noise
    }

    /// The camera pose: maps camera-frame points (z forward, x right, y down) to the world.
    pub fn world_from_camera(&self) -> Pose {
        iso_to_pose(&self.world_from_camera)
    }

    fn full_geometry(&self) -> ImageGeometry {
        ImageGeometry {
            width: self.config.width,
            height: self.config.height,
            intrinsics: self.config.intrinsics,
        }
    }

    /// Render a frame into caller-provided buffers (each width * height long, row-major).
    /// Noise is drawn from a per-row generator seeded from `rng`, so the result does not depend
    /// on how rayon schedules the rows.
    pub fn render<R: Rng + ?Sized>(
        &self,
        snapshot: &WorldSnapshot,
        rng: &mut R,
        points: &mut [PointXYZRGB],
        labels: &mut [InstanceLabel],
    ) -> Result<RenderStats, SimError> {
        let geometry = self.full_geometry();
        let pixels = geometry.width as usize * geometry.height as usize;
        if points.len() != pixels {
            return Err(SimError::BufferSize {
                what: "points",
                expected: pixels,
                got: points.len(),
            });
        }
        if labels.len() != pixels {
            return Err(SimError::BufferSize {
                what: "labels",
                expected: pixels,
                got: labels.len(),
            });
        }
        let parts = self.camera_parts(snapshot, &geometry, true);
        let frame_seed = rng.next_u64();
        let width = geometry.width as usize;
        let light = {
            let l =
                self.camera_from_world.rotation * Vector::from_array(self.noise.light_direction);
            l.normalize()
        };
        let background = to_rgba(snapshot.table.background_colour);
        let scene = FrameScene {
            geometry: &geometry,
            parts: &parts,
            light,
            background,
        };
        let stats = points
            .par_chunks_mut(width)
            .zip(labels.par_chunks_mut(width))
            .enumerate()
            .map(|(v, (row_points, row_labels))| {
                let mut row_rng = Xoshiro256PlusPlus::seed_from_u64(
                    frame_seed
                        ^ (v as u64)
                            .wrapping_add(1)
                            .wrapping_mul(0x9E37_79B9_7F4A_7C15),
                );
                self.render_row(v as u32, &scene, &mut row_rng, row_points, row_labels)
            })
            .reduce(RenderStats::default, RenderStats::add);
        let [dx, dy] = self.noise.colour_offset_px;
        if dx != 0 || dy != 0 {
            shift_colours(points, width, [dx, dy]);
        }
        if self.noise.depth_spill_px > 0 {
            spill_depth_along_rows(points, width, self.noise.depth_spill_px as usize);
        }
        Ok(stats)
    }

    /// Render into new buffers.
    pub fn render_frame<R: Rng + ?Sized>(&self, snapshot: &WorldSnapshot, rng: &mut R) -> Frame {
        let pixels = self.config.width as usize * self.config.height as usize;
        let mut points = vec![PointXYZRGB::INVALID; pixels];
        let mut labels = vec![LABEL_BACKGROUND; pixels];
        // The buffers are sized right here, so render cannot fail.
        let stats = self
            .render(snapshot, rng, &mut points, &mut labels)
            .unwrap_or_default();
        Frame {
            width: self.config.width,
            height: self.config.height,
            intrinsics: self.config.intrinsics,
            world_from_camera: self.world_from_camera(),
            points,
            labels,
            stats,
        }
    }

    fn render_row(
        &self,
        v: u32,
        scene: &FrameScene<'_>,
        rng: &mut Xoshiro256PlusPlus,
        points: &mut [PointXYZRGB],
        labels: &mut [InstanceLabel],
    ) -> RenderStats {
        let FrameScene {
            geometry,
            parts,
            light,
            background,
        } = *scene;
        let vi = v as i32;
        let row_parts: Vec<&CameraPart> =
            parts.iter().filter(|p| p.v0 <= vi && vi <= p.v1).collect();
        let mut stats = RenderStats::default();
        let max_depth = self.config.max_range * 2.0;
        let noise = &self.noise;
        for (u, (point, label)) in points.iter_mut().zip(labels.iter_mut()).enumerate() {
            let ui = u as i32;
            let dir = geometry.ray(u as u32, v);
            let mut best: Option<(f32, Vector, &CameraPart)> = None;
            for part in row_parts.iter().filter(|p| p.u0 <= ui && ui <= p.u1) {
                let limit = best.map_or(max_depth, |b| b.0);
                if let Some((depth, normal)) = part.cast(dir, limit)
                    && best.is_none_or(|b| depth < b.0)
                {
                    best = Some((depth, normal, part));
                }
            }
            let Some((depth, normal, part)) = best else {
                *point = PointXYZRGB {
                    rgba: background,
                    ..PointXYZRGB::INVALID
                };
                *label = LABEL_BACKGROUND;
                stats.no_hit += 1;
                continue;
            };
            *label = part.label;
            if part.label != LABEL_BACKGROUND {
                stats.object_pixels += 1;
            }
            let dir_len = dir.length();
            let facing = -normal.dot(dir) / dir_len;
            // The normal from the cast faces the ray origin for a hit from outside; abs guards
            // against a flipped face.
            let cos_angle = facing.abs().min(1.0);
            let shade = (noise.ambient + (1.0 - noise.ambient) * normal.dot(light).max(0.0))
                * noise.vignetting_factor(
                    u as f32,
                    v as f32,
                    &self.config.intrinsics,
                    [self.config.width, self.config.height],
                );
            let albedo = part.albedo_at(dir, depth, normal);
            let mut rgb = [0.0f32; 3];
            for (c, out) in rgb.iter_mut().enumerate() {
                let n: f32 = if noise.colour_sigma > 0.0 {
                    rng.sample(StandardNormal)
                } else {
                    0.0
                };
                *out = albedo[c] * shade + noise.colour_sigma * n;
            }
            let rgba = to_rgba(rgb);
            if depth < self.config.min_range || depth > self.config.max_range {
                *point = PointXYZRGB {
                    rgba,
                    ..PointXYZRGB::INVALID
                };
                stats.dropped_range += 1;
                continue;
            }
            let angle_deg = cos_angle.acos().to_degrees();
            let p_drop = noise.dropout_probability(angle_deg);
            if p_drop > 0.0 && rng.random::<f32>() < p_drop {
                *point = PointXYZRGB {
                    rgba,
                    ..PointXYZRGB::INVALID
                };
                stats.dropped_grazing += 1;
                continue;
            }
            let z = noise.measured_depth(depth, rng);
            *point = PointXYZRGB {
                x: dir.x * z,
                y: dir.y * z,
                z,
                rgba,
            };
            stats.valid += 1;
        }
        stats
    }

    /// Per-object visibility, rendered without noise at width / occlusion_downsample.
    /// Only objects on the table are listed, in snapshot order.
    pub fn occlusion(&self, snapshot: &WorldSnapshot) -> Vec<ObjectVisibility> {
        let f = self.config.occlusion_downsample.max(1);
        let k = self.config.intrinsics;
        let scale = 1.0 / f as f32;
        let geometry = ImageGeometry {
            width: (self.config.width / f).max(1),
            height: (self.config.height / f).max(1),
            // Pixel centres: low-res pixel i covers high-res pixels [i f, (i + 1) f).
            intrinsics: Intrinsics {
                fx: k.fx * scale,
                fy: k.fy * scale,
                cx: (k.cx + 0.5) * scale - 0.5,
                cy: (k.cy + 0.5) * scale - 0.5,
            },
        };
        let parts = self.camera_parts(snapshot, &geometry, false);
        let n_objects = snapshot.objects.len();
        let max_depth = self.config.max_range * 2.0;
        let counts = (0..geometry.height)
            .into_par_iter()
            .map(|v| {
                let vi = v as i32;
                let row_parts: Vec<&CameraPart> =
                    parts.iter().filter(|p| p.v0 <= vi && vi <= p.v1).collect();
                let mut counts = vec![[0u32; 2]; n_objects];
                let mut nearest = vec![f32::INFINITY; n_objects];
                for u in 0..geometry.width {
                    let ui = u as i32;
                    let dir = geometry.ray(u, v);
                    let mut touched: Vec<usize> = Vec::new();
                    for part in row_parts.iter().filter(|p| p.u0 <= ui && ui <= p.u1) {
                        if let Some((depth, _)) = part.cast(dir, max_depth) {
                            if !nearest[part.object].is_finite() {
                                touched.push(part.object);
                            }
                            nearest[part.object] = nearest[part.object].min(depth);
                        }
                    }
                    if let Some(&front) = touched
                        .iter()
                        .min_by(|a, b| nearest[**a].total_cmp(&nearest[**b]))
                    {
                        counts[front][0] += 1;
                    }
                    for &o in &touched {
                        counts[o][1] += 1;
                        nearest[o] = f32::INFINITY;
                    }
                }
                counts
            })
            .reduce(
                || vec![[0u32; 2]; n_objects],
                |mut a, b| {
                    for (x, y) in a.iter_mut().zip(b) {
                        x[0] += y[0];
                        x[1] += y[1];
                    }
                    a
                },
            );
        snapshot
            .objects
            .iter()
            .zip(counts)
            .filter(|(o, _)| o.location() == jumble_types::Location::OnTable)
            .map(|(o, c)| ObjectVisibility {
                id: o.id(),
                visible_pixels: c[0],
                unoccluded_pixels: c[1],
            })
            .collect()
    }

    /// The on-table parts (and optionally the table) in the camera frame, with screen rectangles.
    fn camera_parts(
        &self,
        snapshot: &WorldSnapshot,
        geometry: &ImageGeometry,
        with_table: bool,
    ) -> Vec<CameraPart> {
        let mut parts = Vec::new();
        for (index, object) in snapshot.objects.iter().enumerate() {
            if object.location() != jumble_types::Location::OnTable {
                continue;
            }
            for (k, part) in object.parts.iter().enumerate() {
                let mut camera_part = self.camera_part(
                    &part.world_from_part,
                    part.half_extents,
                    object.id(),
                    index,
                    part.colour.albedo(),
                    geometry,
                );
                camera_part.print = print_of(
                    self.noise.print_fraction,
                    object.id(),
                    k,
                    part.half_extents,
                    part.colour,
                );
                parts.push(camera_part);
            }
        }
        if with_table {
            let t = &snapshot.table;
            let centre = Vector::new(
                0.5 * (t.min_xy[0] + t.max_xy[0]),
                0.5 * (t.min_xy[1] + t.max_xy[1]),
                -0.5 * TABLE_THICKNESS,
            );
            let half = Vector::new(
                0.5 * (t.max_xy[0] - t.min_xy[0]),
                0.5 * (t.max_xy[1] - t.min_xy[1]),
                0.5 * TABLE_THICKNESS,
            );
            parts.push(self.camera_part(
                &Iso::from_translation(centre),
                half,
                LABEL_BACKGROUND,
                usize::MAX,
                t.colour,
                geometry,
            ));
        }
        parts
    }

    fn camera_part(
        &self,
        world_from_part: &Iso,
        half_extents: Vector,
        label: InstanceLabel,
        object: usize,
        albedo: [f32; 3],
        geometry: &ImageGeometry,
    ) -> CameraPart {
        let camera_from_part = self.camera_from_world * *world_from_part;
        let part_from_camera = camera_from_part.inverse();
        let (mut u0, mut u1, mut v0, mut v1) = (i32::MAX, i32::MIN, i32::MAX, i32::MIN);
        let mut behind = false;
        for corner in 0..8 {
            let sign = |bit: u32| if corner & bit == 0 { -1.0 } else { 1.0 };
            let local = Vector::new(
                sign(1) * half_extents.x,
                sign(2) * half_extents.y,
                sign(4) * half_extents.z,
            );
            let p = camera_from_part.transform_point(local);
            match geometry.intrinsics.project(p.to_array()) {
                Some((u, v)) if p.z > 1e-3 => {
                    u0 = u0.min(u.floor() as i32 - 1);
                    u1 = u1.max(u.ceil() as i32 + 1);
                    v0 = v0.min(v.floor() as i32 - 1);
                    v1 = v1.max(v.ceil() as i32 + 1);
                }
                _ => behind = true,
            }
        }
        if behind {
            // A corner behind the camera: the projected rectangle is unbounded, test every pixel.
            (u0, u1, v0, v1) = (i32::MIN, i32::MAX, i32::MIN, i32::MAX);
        }
        let (w, h) = (geometry.width as i32, geometry.height as i32);
        CameraPart {
            cuboid: Cuboid::new(half_extents),
            origin_in_part: part_from_camera.translation,
            part_from_camera: part_from_camera.rotation,
            camera_from_part: camera_from_part.rotation,
            label,
            object,
            albedo,
            print: None,
            u0: u0.max(0),
            u1: u1.min(w - 1),
            v0: v0.max(0),
            v1: v1.min(h - 1),
        }
    }
}

fn to_rgba(rgb: [f32; 3]) -> [u8; 4] {
    let q = |v: f32| (v.clamp(0.0, 1.0) * 255.0).round() as u8;
    [q(rgb[0]), q(rgb[1]), q(rgb[2]), 255]
}

/// The camera pose looking at `target` from `distance`, `elevation_deg` below the horizontal,
/// standing at `azimuth_deg` (0 = in front, on the -y side). Image x points right, y down.
fn look_at(config: &CameraConfig) -> Iso {
    let elevation = config.elevation_deg.to_radians();
    let azimuth = config.azimuth_deg.to_radians();
    // Horizontal direction from the target to the camera.
    let back = Vector::new(azimuth.sin(), -azimuth.cos(), 0.0);
    let target = Vector::from_array(config.target);
    let eye = target
        + config.distance * (elevation.cos() * back + Vector::new(0.0, 0.0, elevation.sin()));
    let forward = (target - eye).normalize();
    // Straight down has no horizontal forward: take "right" from the azimuth instead.
    let right = {
        let r = forward.cross(Vector::Z);
        if r.length() > 1e-4 {
            r.normalize()
        } else {
            Vector::new(azimuth.cos(), azimuth.sin(), 0.0)
        }
    };
    let down = forward.cross(right);
    let rotation = Rotation::from_mat3(&rapier3d::math::Matrix::from_cols(right, down, forward));
    Iso::from_parts(eye, rotation)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::catalogue::Catalogue;
    use crate::config::TableConfig;
    use crate::snapshot::{ObjectPose, ObjectState};
    use jumble_types::Location;

    fn snapshot_of(states: &[ObjectState]) -> WorldSnapshot {
        WorldSnapshot::from_states(
            &Catalogue::embedded().unwrap(),
            &TableConfig::default(),
            states,
        )
        .unwrap()
    }

    fn brick(cat: &Catalogue, id: u16, name: &str, position: [f32; 3], yaw: f32) -> ObjectState {
        ObjectState {
            id,
            kind: cat.find(name).unwrap() as u32,
            pose: ObjectPose {
                position,
                rotation: Rotation::from_rotation_z(yaw).to_array(),
            },
            location: Location::OnTable,
        }
    }

    #[test]
    fn camera_looks_at_the_workspace() {
        let config = SimConfig::default();
        let camera = Camera::from_config(&config).unwrap();
        let pose = camera.world_from_camera();
        assert!(pose.is_rigid(1e-5));
        // The optical axis (camera z) points at the target.
        let eye = pose.translation();
        let axis = pose.transform_vector([0.0, 0.0, 1.0]);
        let to_target: Vec<f32> = (0..3).map(|k| config.camera.target[k] - eye[k]).collect();
        let dist = to_target.iter().map(|v| v * v).sum::<f32>().sqrt();
        assert!((dist - config.camera.distance).abs() < 1e-4);
        for k in 0..3 {
            assert!((axis[k] - to_target[k] / dist).abs() < 1e-4);
        }
        // Image right is world +x for a camera in front; image down points away from the table's far side.
        let right = pose.transform_vector([1.0, 0.0, 0.0]);
        assert!(right[0] > 0.99);
        // All workspace corners on the table project into the image.
        let camera_from_world = pose.inverse();
        let ws = config.workspace;
        for x in [ws.min[0], ws.max[0]] {
            for y in [ws.min[1], ws.max[1]] {
                let p = camera_from_world.transform_point([x, y, 0.0]);
                let (u, v) = config.camera.intrinsics.project(p).unwrap();
                assert!(
                    (0.0..640.0).contains(&u) && (0.0..480.0).contains(&v),
                    "corner ({x}, {y}) -> ({u}, {v})"
                );
            }
        }
    }

    #[test]
    fn render_checks_buffer_sizes() {
        let camera = Camera::from_config(&SimConfig::default()).unwrap();
        let snapshot = snapshot_of(&[]);
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(1);
        let mut points = vec![PointXYZRGB::INVALID; 640 * 480 - 1];
        let mut labels = vec![0; 640 * 480];
        assert!(matches!(
            camera.render(&snapshot, &mut rng, &mut points, &mut labels),
            Err(SimError::BufferSize { what: "points", .. })
        ));
        points.push(PointXYZRGB::INVALID);
        labels.pop();
        assert!(matches!(
            camera.render(&snapshot, &mut rng, &mut points, &mut labels),
            Err(SimError::BufferSize { what: "labels", .. })
        ));
    }

    #[test]
    fn depth_noise_on_the_table_matches_sigma() {
        let camera = Camera::from_config(&SimConfig::default()).unwrap();
        let frame =
            camera.render_frame(&snapshot_of(&[]), &mut Xoshiro256PlusPlus::seed_from_u64(7));
        assert_eq!(frame.points.len(), 640 * 480);
        let world_from_camera = frame.world_from_camera;
        // A patch around the image centre sees the flat table top (z = 0). A point is moved
        // along its ray `d` (camera z = 1) by the axial error e, so its world z is e * (R d).z.
        let mut errors = Vec::new();
        let mut depth_sum = 0.0;
        for v in 200..280 {
            for u in 280..360 {
                let p = frame.points[v * 640 + u];
                assert!(p.is_valid(), "table pixel ({u}, {v}) has no return");
                assert_eq!(frame.labels[v * 640 + u], 0);
                let w = world_from_camera.transform_point(p.xyz());
                let ray_up = world_from_camera.transform_vector([p.x / p.z, p.y / p.z, 1.0])[2];
                errors.push(w[2] / ray_up);
                depth_sum += p.z;
            }
        }
        let n = errors.len() as f32;
        let mean = errors.iter().sum::<f32>() / n;
        let std = (errors.iter().map(|e| (e - mean) * (e - mean)).sum::<f32>() / n).sqrt();
        let sigma = camera.noise().depth_sigma(depth_sum / n);
        assert!(mean.abs() < 0.2 * sigma, "bias {mean} vs sigma {sigma}");
        assert!(
            (std / sigma - 1.0).abs() < 0.1,
            "measured std {std} vs sigma(z) {sigma}"
        );
    }

    #[test]
    fn vignetting_darkens_the_table_towards_the_corners_as_configured() {
        let config = SimConfig::default();
        let plain = NoiseConfig {
            colour_sigma: 0.0,
            ..config.noise
        };
        let vignetted = NoiseConfig {
            vignetting: 0.6,
            ..plain
        };
        let render = |noise: &NoiseConfig| {
            Camera::new(&config.camera, noise)
                .unwrap()
                .render_frame(&snapshot_of(&[]), &mut Xoshiro256PlusPlus::seed_from_u64(7))
        };
        let (a, b) = (render(&plain), render(&vignetted));
        let mut checked = 0;
        for (i, (p, q)) in a.points.iter().zip(&b.points).enumerate() {
            if !p.is_valid() || a.labels[i] != 0 {
                continue;
            }
            let (u, v) = ((i % 640) as f32, (i / 640) as f32);
            let factor = vignetted.vignetting_factor(u, v, &config.camera.intrinsics, [640, 480]);
            assert!((0.4..=1.0).contains(&factor));
            for c in 0..3 {
                let expected = f32::from(p.rgba[c]) * factor;
                assert!(
                    (f32::from(q.rgba[c]) - expected).abs() <= 1.0,
                    "pixel ({u}, {v}) channel {c}: {} against {expected}",
                    q.rgba[c]
                );
            }
            checked += 1;
        }
        assert!(checked > 100_000, "only {checked} table pixels");
        // At the principal point nothing changes; half way to a corner, 1 - 0.6 / 4.
        let k = &config.camera.intrinsics;
        assert_eq!(vignetted.vignetting_factor(k.cx, k.cy, k, [640, 480]), 1.0);
        let half = vignetted.vignetting_factor(k.cx + 160.0, k.cy + 120.0, k, [640, 480]);
        assert!((half - 0.85).abs() < 1e-5, "{half}");
    }

    #[test]
    fn labels_match_the_object_hit_and_points_lie_on_it() {
        let cat = Catalogue::embedded().unwrap();
        let config = SimConfig::default();
        let camera = Camera::new(&config.camera, &NoiseConfig::noiseless()).unwrap();
        let states = [
            brick(&cat, 1, "duplo_2x4/blue", [-0.06, 0.0, 0.0096], 0.3),
            brick(&cat, 2, "duplo_2x2/red", [0.06, 0.02, 0.0096], -0.2),
        ];
        let snapshot = snapshot_of(&states);
        let frame = camera.render_frame(&snapshot, &mut Xoshiro256PlusPlus::seed_from_u64(3));
        let world_from_camera = frame.world_from_camera;
        let mut seen = [0u32; 3];
        for (p, &label) in frame.points.iter().zip(&frame.labels) {
            if !p.is_valid() {
                continue;
            }
            let w = world_from_camera.transform_point(p.xyz());
            match label {
                0 => assert!(w[2].abs() < 1e-4, "table point at z {}", w[2]),
                id @ (1 | 2) => {
                    // The point is on the brick's surface: inside its box (with a tolerance).
                    let s = &states[id as usize - 1];
                    let local = s.pose.to_pose().inverse().transform_point(w);
                    let h = cat.get(s.kind as usize).unwrap().half_extents();
                    for k in 0..3 {
                        assert!(
                            local[k].abs() <= h[k] + 1e-4,
                            "label {id} point outside its brick: {local:?}"
                        );
                    }
                    // Shading darkens, but the brick's own channel dominates (blue 1, red 2).
                    let [r, g, b, _] = p.rgba.map(|c| c as u32);
                    let dominant = if id == 1 {
                        b > r + 40 && b > g
                    } else {
                        r > 2 * g && r > 2 * b
                    };
                    assert!(dominant, "colour {:?} for label {id}", p.rgba);
                }
                other => panic!("unexpected label {other}"),
            }
            seen[label as usize] += 1;
        }
        assert!(seen[1] > 500 && seen[2] > 300, "object pixels {seen:?}");
        assert_eq!(
            frame.stats.object_pixels,
            frame.labels.iter().filter(|l| **l > 0).count() as u32
        );
        // Valid points after the transform lie mostly inside the workspace footprint.
        let valid: Vec<[f32; 3]> = frame
            .points
            .iter()
            .filter(|p| p.is_valid())
            .map(|p| world_from_camera.transform_point(p.xyz()))
            .collect();
        let ws = config.workspace;
        let inside = valid
            .iter()
            .filter(|w| {
                (0..2).all(|k| ws.min[k] <= w[k] && w[k] <= ws.max[k])
                    && w[2] > -0.005
                    && w[2] < ws.max[2]
            })
            .count();
        eprintln!(
            "{inside} of {} valid points inside the workspace",
            valid.len()
        );
        assert!(
            inside as f32 > 0.5 * valid.len() as f32,
            "{inside} of {} inside",
            valid.len()
        );
    }

    #[test]
    fn a_depth_spill_moves_the_background_beside_an_object_to_its_depth_along_the_rows() {
        let cat = Catalogue::embedded().unwrap();
        let config = SimConfig::default();
        let states = [brick(&cat, 1, "duplo_2x4/blue", [0.0, 0.0, 0.0096], 0.3)];
        let snapshot = snapshot_of(&states);
        let render = |noise: &NoiseConfig| {
            let camera = Camera::new(&config.camera, noise).unwrap();
            camera.render_frame(&snapshot, &mut Xoshiro256PlusPlus::seed_from_u64(1))
        };
        let plain = render(&NoiseConfig::noiseless());
        let spilt = render(&NoiseConfig {
            depth_spill_px: 2,
            ..NoiseConfig::noiseless()
        });
        let width = plain.width as usize;
        let mut moved = 0;
        for (i, (p, q)) in plain.points.iter().zip(&spilt.points).enumerate() {
            assert_eq!(p.rgba, q.rgba, "colours stay");
            assert_eq!(plain.labels[i], spilt.labels[i], "labels stay");
            if p.z.to_bits() == q.z.to_bits() {
                continue;
            }
            // A pixel moved nearer, along its own ray, to the depth of a pixel at most 2
            // pixels away in its row.
            assert!(q.z < p.z);
            assert!((q.x / q.z - p.x / p.z).abs() < 1e-5 && (q.y / q.z - p.y / p.z).abs() < 1e-5);
            let (u, row) = (i % width, i - i % width);
            let window = || (u.saturating_sub(2)..=(u + 2).min(width - 1)).map(|t| row + t);
            let source = window().find(|&j| plain.points[j].z.to_bits() == q.z.to_bits());
            assert!(source.is_some(), "pixel {i} got no neighbour's depth");
            // Background beside the brick (the brick's own studs spill onto its top too).
            if plain.labels[i] != 1 && window().any(|j| plain.labels[j] == 1) {
                moved += 1;
            }
        }
        // Beside the brick's side edges: at most two pixels at each of every row it covers,
        // and on most rows some.
        let rows = (0..plain.labels.len() / width)
            .filter(|&v| plain.labels[v * width..(v + 1) * width].contains(&1))
            .count();
        assert!(
            moved >= rows && moved <= 4 * rows,
            "{moved} moved, {rows} rows"
        );
    }

    #[test]
    fn a_printed_part_shows_its_print_inside_each_face_and_the_same_print_every_frame() {
        let cat = Catalogue::embedded().unwrap();
        let config = SimConfig::default();
        let printed = NoiseConfig {
            print_fraction: 1.0,
            ..NoiseConfig::noiseless()
        };
        let states = [brick(&cat, 1, "duplo_2x4/blue", [0.0, 0.0, 0.0096], 0.3)];
        let snapshot = snapshot_of(&states);
        // (pixels of the brick, of them not the plain render's colour)
        let render = |noise: &NoiseConfig, seed: u64| {
            let camera = Camera::new(&config.camera, noise).unwrap();
            camera.render_frame(&snapshot, &mut Xoshiro256PlusPlus::seed_from_u64(seed))
        };
        let plain = render(&NoiseConfig::noiseless(), 1);
        let (a, b) = (render(&printed, 1), render(&printed, 2));
        let same = a
            .points
            .iter()
            .zip(&b.points)
            .all(|(p, q)| p.rgba == q.rgba && p.z.to_bits() == q.z.to_bits());
        assert!(same, "the print is fixed, not drawn per frame");
        let (mut brick_pixels, mut print_pixels) = (0, 0);
        for ((p, q), &label) in plain.points.iter().zip(&a.points).zip(&plain.labels) {
            if label == 1 {
                brick_pixels += 1;
                print_pixels += usize::from(p.rgba != q.rgba);
            } else {
                assert_eq!(p.rgba, q.rgba, "only object parts are printed");
            }
        }
        // The print covers 16-64 % of each face, so of the brick's pixels about as much.
        let share = print_pixels as f32 / brick_pixels as f32;
        assert!(
            (0.1..0.7).contains(&share),
            "{print_pixels} of {brick_pixels}"
        );
        let none = print_of(0.0, 1, 0, Vector::new(0.01, 0.02, 0.03), Colour::Blue);
        assert!(none.is_none());
        let (albedo, extent) =
            print_of(1.0, 1, 0, Vector::new(0.01, 0.02, 0.03), Colour::Blue).unwrap();
        assert!(albedo != Colour::Blue.albedo() && (0.4..=0.8).contains(&extent));
    }

    #[test]
    fn a_colour_offset_moves_the_colours_and_not_the_depth() {
        let cat = Catalogue::embedded().unwrap();
        let config = SimConfig::default();
        let states = [brick(&cat, 1, "duplo_2x4/blue", [0.0, 0.0, 0.0096], 0.3)];
        let snapshot = snapshot_of(&states);
        let render = |colour_offset_px: [i32; 2]| {
            let noise = NoiseConfig {
                colour_offset_px,
                ..NoiseConfig::noiseless()
            };
            let camera = Camera::new(&config.camera, &noise).unwrap();
            camera.render_frame(&snapshot, &mut Xoshiro256PlusPlus::seed_from_u64(1))
        };
        let (exact, shifted) = (render([0, 0]), render([2, -1]));
        let w = config.camera.width as usize;
        let h = config.camera.height as usize;
        for v in 1..h {
            for u in 0..w - 2 {
                let (p, q) = (
                    &shifted.points[v * w + u],
                    &exact.points[(v - 1) * w + u + 2],
                );
                assert_eq!(p.rgba, q.rgba, "pixel ({u}, {v})");
                let own = &exact.points[v * w + u];
                assert_eq!(p.z.to_bits(), own.z.to_bits(), "the depth stays");
            }
        }
        assert_eq!(shifted.labels, exact.labels);
        let bad = NoiseConfig {
            colour_offset_px: [9, 0],
            ..NoiseConfig::default()
        };
        assert!(Camera::new(&config.camera, &bad).is_err());
    }

    #[test]
    fn grazing_views_drop_returns() {
        let mut config = SimConfig::default();
        let snapshot = snapshot_of(&[]);
        let steep = Camera::from_config(&config)
            .unwrap()
            .render_frame(&snapshot, &mut Xoshiro256PlusPlus::seed_from_u64(5));
        // Seen from 60 degrees, the table is far from grazing: essentially no dropouts.
        assert_eq!(steep.stats.dropped_grazing, 0);
        config.camera.elevation_deg = 10.0;
        config.camera.distance = 0.8;
        let grazing = Camera::from_config(&config)
            .unwrap()
            .render_frame(&snapshot, &mut Xoshiro256PlusPlus::seed_from_u64(5));
        let table_pixels = grazing.stats.valid + grazing.stats.dropped_grazing;
        assert!(
            grazing.stats.dropped_grazing as f32 > 0.3 * table_pixels as f32,
            "grazing view dropped {} of {table_pixels}",
            grazing.stats.dropped_grazing
        );
    }

    #[test]
    fn occlusion_counts_hidden_parts() {
        let cat = Catalogue::embedded().unwrap();
        let camera = Camera::from_config(&SimConfig::default()).unwrap();
        let lone = snapshot_of(&[brick(&cat, 1, "lego_2x2/red", [0.0, 0.0, 0.0048], 0.0)]);
        let v = camera.occlusion(&lone);
        assert_eq!(v.len(), 1);
        assert!(v[0].unoccluded_pixels > 10);
        assert_eq!(v[0].visible_pixels, v[0].unoccluded_pixels);
        assert_eq!(v[0].occlusion(), 0.0);
        // A Duplo 2x4 lying on top of the small brick hides it completely.
        let covered = snapshot_of(&[
            brick(&cat, 1, "lego_2x2/red", [0.0, 0.0, 0.0048], 0.0),
            brick(
                &cat,
                2,
                "duplo_2x4/blue",
                [0.0, 0.0, 0.0096 + 0.0096 + 0.0001],
                0.0,
            ),
        ]);
        let v = camera.occlusion(&covered);
        assert_eq!(v[0].visible_pixels, 0, "{v:?}");
        assert!(v[0].occlusion() > 0.99);
        assert_eq!(v[1].occlusion(), 0.0);
    }

    #[test]
    fn rendering_is_deterministic_per_seed() {
        let cat = Catalogue::embedded().unwrap();
        let camera = Camera::from_config(&SimConfig::default()).unwrap();
        let snapshot = snapshot_of(&[brick(&cat, 1, "duplo_2x4/blue", [0.0, 0.0, 0.0096], 0.3)]);
        let a = camera.render_frame(&snapshot, &mut Xoshiro256PlusPlus::seed_from_u64(11));
        let b = camera.render_frame(&snapshot, &mut Xoshiro256PlusPlus::seed_from_u64(11));
        let c = camera.render_frame(&snapshot, &mut Xoshiro256PlusPlus::seed_from_u64(12));
        let bits = |f: &Frame| {
            f.points
                .iter()
                .map(|p| (p.z.to_bits(), p.rgba))
                .collect::<Vec<_>>()
        };
        assert_eq!(bits(&a), bits(&b));
        assert_ne!(bits(&a), bits(&c));
    }
}
