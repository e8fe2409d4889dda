//! PCD recording and replay of organized camera frames (and PLY replay).
//!
//! # File layout
//!
//! A recorded frame is two files next to each other:
//!
//! * `NAME.pcd`: a PCD v0.7 file, `DATA binary` (or `binary_compressed`, see [`PcdData`]),
//!   organized (`WIDTH x HEIGHT` = the image), with
//!   fields `x y z rgb` and, for labelled (simulated) frames only, `label`:
//!   * `x y z`: `F 4`, metres in the camera frame (z forward, x right, y down); NaN = no return,
//!     exactly as PCL writes invalid points of an organized cloud.
//!   * `rgb`: `F 4` whose bit pattern is the usual PCL packing `0x00RRGGBB`. PCL's `rgb` has no
//!     alpha, so alpha is not recorded; replayed points have alpha 255.
//!   * `label`: `U 2`, the ground-truth [`InstanceLabel`] per pixel. When the frame has no labels
//!     the field is *omitted* (not written as 0, which would claim "all background"), so a file
//!     without labels looks exactly like a real recording and replays with `labels: None`.
//!   * `VIEWPOINT` is written as identity: the points are in the camera frame, and PCL tools
//!     interpret a non-identity viewpoint as "the points are in another frame".
//! * `NAME.pcd.json`: a small JSON sidecar ([`SIDECAR_FORMAT`]) with what PCD cannot hold: the
//!   rest of the frame's [`CameraHeader`] (intrinsics, `world_from_camera`, workspace box,
//!   table height, frame id, capture time and the episode/step counters). Real recordings
//!   usually have no sidecar; the caller's [`ReplayDefaults`] fill in the header then: by
//!   default the world of the frame's dominant support plane (z up along its normal, the
//!   table at z = 0, the workspace above the plane in view), see
//!   [`jumble_perception::support`].
//!
//! Both files are written atomically ([`jumble_types::fs::write_atomically`]), sidecar first, so
//! a crash never leaves half a file under a final name. A crash between the two renames leaves
//! a sidecar without its PCD, which replay ignores (it lists `*.pcd` and `*.ply`).
//!
//! # Reading untrusted files
//!
//! pcd-rs parses the header and the `ascii` data and writes the files; `binary` data is decoded
//! here straight from the bytes (pcd-rs' dynamic records allocate per field and point), and
//! `binary_compressed` data (PCL's LZF, column-major) is decompressed by lzf-rust into that
//! layout first, its two sizes checked against the file and the header before allocating.
//!
//! [`read_frame`] accepts `ascii`, `binary` and `binary_compressed` PCD, organized or not,
//! with `x y z` as `F 4` or `F 8`, colour as `rgb` (`F 4` or `U 4`, `0x00RRGGBB`) or `rgba`
//! (`U 4`, `0xAARRGGBB`), an optional integer `label` in `0..=65535`, and any other fields
//! (normals, curvature, `_` padding, ...) which are skipped. Every problem -- truncation, a bad
//! header, wrong field types, absurd dimensions, a broken sidecar -- is a [`PcdError`] whose
//! `Display` starts with the file path. A frame whose points are all NaN is valid data.
//!
//! A `.ply` file is read as a PLY point cloud (Open3D's and RealSense's export, through
//! ply-rs-bw): unorganized unless its header says the image size, see the `ply` module.
//!
//! A non-identity `VIEWPOINT` means (PCL convention) that the points are expressed in a frame in
//! which the sensor sits at that pose; such points are re-expressed in the camera frame on read,
//! so [`ReplayedFrame::points`] is always camera-frame. The one exception is the viewpoint
//! PCL's OpenNI grabbers write on every cloud, `0 0 0 0 1 0 0` (a half turn about x), whose
//! points are camera-frame already: it is read as the identity.
//!
//! An unorganized cloud (`HEIGHT 1`) is read, but it has no image structure: callers that
//! segment the organized image call [`ReplayedFrame::require_organized`] (or
//! [`ReplayedFrame::camera_frame`]), which returns a clear error for it.
//!
//! # Public API
//!
//! * [`write_frame`] records one frame (its `camera/points` header, points, optional labels);
//!   [`write_frame_as`] with a chosen [`PcdData`]; [`write_sidecar`] writes a sidecar alone
//!   (`jumble calibrate`).
//! * [`read_frame`] reads one back as a [`ReplayedFrame`]; [`ReplayDirectory`] lists and reads
//!   the frames of a recording in name order ([`frame_path`] names them).
//! * [`PcdError`] / [`PcdProblem`]: what went wrong, and with which file.
//!
//! The code is split the same way: `writer`, `reader` (the file: header checks, data section,
//! viewpoint), `records` (the field layout and one point record), `compressed` (the LZF data
//! section), `ply`, `sidecar`, `replay`.

mod compressed;
mod error;
#[cfg(test)]
mod fuzz;
mod ply;
mod reader;
mod records;
mod replay;
mod sidecar;
mod writer;

#[cfg(test)]
mod test_support;

pub use error::{PcdError, PcdProblem};
pub use reader::{MAX_PCD_FILE_BYTES, read_frame, read_frame_without_sidecar};
pub use replay::{ReplayDirectory, ReplayFrames};
pub use sidecar::{SIDECAR_FORMAT, sidecar_path, write_sidecar};
pub use writer::{PcdData, write_frame, write_frame_as};

use jumble_perception::{SupportCalibration, SupportPlaneConfig, calibrate_from_plane};
use jumble_types::messages::{CameraHeader, MAX_CLOUD_POINTS, MAX_HEIGHT, MAX_WIDTH, WIRE_VERSION};
use jumble_types::{Aabb, CameraFrame, InstanceLabel, Intrinsics, PointXYZRGB, Pose};
use std::path::{Path, PathBuf};

/// Metadata for frames that have no sidecar (real recordings).
///
/// The intrinsics always come from here. The world (`world_from_camera`, workspace, table
/// height) comes from the frame's dominant support plane when [`Self::support_plane`] is set
/// and a plane is found ([`MetaSource::SupportPlane`]), from the fixed fields otherwise
/// ([`MetaSource::Defaults`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ReplayDefaults {
    pub intrinsics: Intrinsics,
    pub world_from_camera: Pose,
    pub workspace: Aabb,
    /// NaN = unknown (the consumer estimates the table plane).
    pub table_z: f32,
    /// How to find the support plane of a frame without a sidecar; `None` = always the fixed
    /// fields.
    pub support_plane: Option<SupportPlaneConfig>,
}

impl Default for ReplayDefaults {
    /// Kinect v1 intrinsics and the world of the frame's support plane
    /// ([`SupportPlaneConfig::default`]: a workspace 0.30 m high), or, when a frame has no
    /// plane, the fixed world of [`Self::fixed`].
    fn default() -> Self {
        ReplayDefaults {
            support_plane: Some(SupportPlaneConfig::default()),
            ..Self::fixed()
        }
    }
}

impl ReplayDefaults {
    /// Kinect v1 intrinsics, the camera frame as the world frame, and a workspace box of
    /// 1.2 m x 1.0 m x 1.2 m in front of the camera starting 0.4 m away (so this "world" is
    /// camera-aligned: z forward, y down), whatever the frame shows.
    pub fn fixed() -> Self {
        ReplayDefaults {
            intrinsics: Intrinsics::KINECT_V1,
            world_from_camera: Pose::IDENTITY,
            workspace: Aabb::new([-0.6, -0.5, 0.4], [0.6, 0.5, 1.6]),
            table_z: f32::NAN,
            support_plane: None,
        }
    }

    /// The header of a `width x height` frame without a sidecar: frame id, capture time and
    /// counters 0, no labels.
    pub fn header(&self, width: u32, height: u32) -> CameraHeader {
        CameraHeader {
            version: WIRE_VERSION,
            width,
            height,
            has_labels: 0,
            frame_id: 0,
            capture_ns: 0,
            intrinsics: self.intrinsics,
            world_from_camera: self.world_from_camera,
            workspace: self.workspace,
            table_z: self.table_z,
            episode: 0,
            step: 0,
            _pad: 0,
        }
    }

    /// The header of a frame without a sidecar, with the world of its support plane when one
    /// is looked for and found.
    fn header_of(
        &self,
        points: &[PointXYZRGB],
        width: u32,
        height: u32,
    ) -> (CameraHeader, MetaSource, Option<SupportCalibration>) {
        let mut header = self.header(width, height);
        let calibration = self
            .support_plane
            .and_then(|cfg| calibrate_from_plane(points, &cfg));
        match calibration {
            Some(c) => {
                header.world_from_camera = c.world_from_camera;
                header.workspace = c.workspace;
                header.table_z = c.table_z;
                (header, MetaSource::SupportPlane, Some(c))
            }
            None => (header, MetaSource::Defaults, None),
        }
    }
}

/// Where a replayed frame's header came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MetaSource {
    /// The `NAME.pcd.json` sidecar.
    Sidecar,
    /// No sidecar: the world from the frame's support plane, the intrinsics from the caller's
    /// [`ReplayDefaults`]; `frame_id`, `capture_ns`, `episode`, `step` as for
    /// [`Self::Defaults`].
    SupportPlane,
    /// The caller's fixed [`ReplayDefaults`] (no sidecar, no support plane); `frame_id` is then
    /// the file's index in its [`ReplayDirectory`] (0 from [`read_frame`]), `capture_ns`,
    /// `episode`, `step` are 0.
    Defaults,
}

/// One frame read back from disk.
#[derive(Clone, Debug)]
pub struct ReplayedFrame {
    pub path: PathBuf,
    /// The frame's `camera/points` header as recorded (or from the defaults, see
    /// [`Self::meta_source`]). `has_labels` says whether [`Self::labels`] is present;
    /// `capture_ns` is the recorded CLOCK_MONOTONIC time, meaningless in another boot (a
    /// replaying sensor stamps frames with its own clock, see [`Self::camera_header`]).
    pub header: CameraHeader,
    pub meta_source: MetaSource,
    /// `header.width * header.height` points, row-major, camera frame.
    pub points: Vec<PointXYZRGB>,
    /// Per-point instance labels when the file has a `label` field.
    pub labels: Option<Vec<InstanceLabel>>,
    /// The support plane and the world built on it ([`MetaSource::SupportPlane`] only).
    pub support: Option<SupportCalibration>,
}

impl ReplayedFrame {
    /// True for an image-structured cloud (PCL's `isOrganized`: `HEIGHT > 1`).
    pub fn is_organized(&self) -> bool {
        self.header.height > 1
    }

    /// Error unless the cloud is organized and within the `camera/points` limits, for callers
    /// that segment the organized image.
    pub fn require_organized(&self) -> Result<(), PcdError> {
        let (width, height) = (self.header.width, self.header.height);
        if !self.is_organized() {
            return Err(PcdError::new(
                &self.path,
                PcdProblem::Unorganized { width, height },
            ));
        }
        if width > MAX_WIDTH || height > MAX_HEIGHT {
            return Err(PcdError::new(
                &self.path,
                PcdProblem::Dimensions {
                    width: width.into(),
                    height: height.into(),
                },
            ));
        }
        Ok(())
    }

    /// The `camera/points` header for publishing this frame, stamped with `capture_ns`.
    pub fn camera_header(&self, capture_ns: u64) -> CameraHeader {
        CameraHeader {
            capture_ns,
            ..self.header
        }
    }

    /// The frame as perception consumes it; errors as [`Self::require_organized`] does.
    pub fn camera_frame(&self) -> Result<CameraFrame<'_>, PcdError> {
        self.require_organized()?;
        CameraFrame::from_header(&self.header, &self.points)
            .map_err(|e| PcdError::new(&self.path, PcdProblem::Wire(e)))
    }
}

/// Conventional name of the `index`-th frame of a recording, zero-padded so that name order is
/// recording order: `dir/000042.pcd`.
pub fn frame_path(dir: &Path, index: u64) -> PathBuf {
    dir.join(format!("{index:06}.pcd"))
}

/// Organized clouds within the `camera/points` limits, or unorganized (`height == 1`) clouds of
/// at most [`MAX_CLOUD_POINTS`] points.
fn check_dimensions(width: u64, height: u64) -> Result<(), PcdProblem> {
    let organized_ok = (1..=u64::from(MAX_WIDTH)).contains(&width)
        && (2..=u64::from(MAX_HEIGHT)).contains(&height);
    let unorganized_ok = height == 1 && (1..=MAX_CLOUD_POINTS as u64).contains(&width);
    if organized_ok || unorganized_ok {
        Ok(())
    } else {
        Err(PcdProblem::Dimensions { width, height })
    }
}

/// The calibration checks a `camera/points` receiver applies (the dimension limits are
/// [`check_dimensions`]', so that unorganized clouds can be described too).
fn check_calibration(header: &CameraHeader) -> Result<(), String> {
    let k = &header.intrinsics;
    if ![k.fx, k.fy, k.cx, k.cy].iter().all(|v| v.is_finite()) || k.fx <= 0.0 || k.fy <= 0.0 {
        return Err(format!(
            "intrinsics {k:?}: focal lengths must be finite and positive"
        ));
    }
    if !header.world_from_camera.is_rigid(1e-3) {
        return Err(format!(
            "world_from_camera {:?} is not a finite rigid transform",
            header.world_from_camera.m
        ));
    }
    if !header.workspace.is_valid() {
        return Err(format!(
            "workspace {:?} is not a finite box with min < max",
            header.workspace
        ));
    }
    if header.table_z.is_infinite() {
        return Err("table_z must be finite or unknown (NaN / null)".to_string());
    }
    Ok(())
}

/// PCL's packed colour: the bits of the `rgb` float are `0x00RRGGBB`.
fn pack_rgb(rgba: [u8; 4]) -> f32 {
    f32::from_bits((u32::from(rgba[0]) << 16) | (u32::from(rgba[1]) << 8) | u32::from(rgba[2]))
}

fn unpack_rgb(bits: u32, alpha: u8) -> [u8; 4] {
    [(bits >> 16) as u8, (bits >> 8) as u8, bits as u8, alpha]
}
