//! PCD recording and replay of organized camera frames.
//!
//! # File layout
//!
//! A recorded frame is two files next to each other:
//!
//! * `NAME.pcd`: a PCD v0.7 file, `DATA binary`, organized (`WIDTH x HEIGHT` = the image), with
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
//! * `NAME.pcd.json`: a small JSON sidecar ([`SIDECAR_FORMAT`]) with what PCD cannot hold:
//!   intrinsics, `world_from_camera`, workspace box, table height, frame id, capture time and
//!   the episode/step counters. Real recordings usually have no sidecar; the caller's
//!   [`ReplayDefaults`] fill in the metadata then.
//!
//! Both files are written atomically (temporary file in the same directory, `fsync`, rename),
//! sidecar first, so a crash never leaves half a file under a final name. A crash between the
//! two renames leaves a sidecar without its PCD, which replay ignores (it lists `*.pcd`).
//!
//! # Reading untrusted files
//!
//! pcd-rs parses the header and the `ascii` data and writes the files; `binary` data is decoded
//! here straight from the bytes (pcd-rs' dynamic records allocate per field and point).
//!
//! [`read_frame`] accepts `ascii` and `binary` PCD (not `binary_compressed`), organized or not,
//! with `x y z` as `F 4` or `F 8`, colour as `rgb` (`F 4` or `U 4`, `0x00RRGGBB`) or `rgba`
//! (`U 4`, `0xAARRGGBB`), an optional integer `label` in `0..=65535`, and any other fields
//! (normals, curvature, `_` padding, ...) which are skipped. Every problem -- truncation, a bad
//! header, wrong field types, absurd dimensions, a broken sidecar -- is a [`PcdError`] whose
//! `Display` starts with the file path. A frame whose points are all NaN is valid data.
//!
//! A non-identity `VIEWPOINT` means (PCL convention) that the points are expressed in a frame in
//! which the sensor sits at that pose; such points are re-expressed in the camera frame on read,
//! so [`ReplayedFrame::points`] is always camera-frame.
//!
//! An unorganized cloud (`HEIGHT 1`) is read, but it has no image structure: callers that
//! segment the organized image call [`ReplayedFrame::require_organized`], which returns a clear
//! error for it.

use jumble_types::messages::{CameraHeader, MAX_CLOUD_POINTS, MAX_HEIGHT, MAX_WIDTH, WIRE_VERSION};
use jumble_types::{Aabb, InstanceLabel, Intrinsics, PointXYZRGB, Pose};
use pcd_rs::{DataKind, DynReader, DynRecord, Field, PcdSerialize, ValueKind, WriterInit};
use serde::{Deserialize, Serialize};
use std::fmt;
use std::io::{Cursor, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// Value of the `format` key of every sidecar this module writes (and the only one it reads).
pub const SIDECAR_FORMAT: &str = "jumble-pcd-sidecar/1";

/// Largest PCD file read (a 1280x1024 ascii cloud with a few extra fields is well below this);
/// guards against exhausting memory on a hostile or mistaken file.
pub const MAX_PCD_FILE_BYTES: u64 = 256 << 20;

/// Largest sidecar read: a real one is well under 1 KiB.
const MAX_SIDECAR_BYTES: u64 = 64 << 10;

/// The header must end (its `DATA` line) within this many bytes.
const MAX_HEADER_BYTES: usize = 64 << 10;

/// Bytes per binary record above which the schema is considered corrupt (a realistic PCL
/// record, even with normals, curvature and a 33-bin descriptor, is far below this).
const MAX_RECORD_BYTES: u64 = 4096;

/// Metadata of one camera frame: everything in [`CameraHeader`] that describes the frame itself.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RecordedFrameMeta {
    pub width: u32,
    pub height: u32,
    pub frame_id: u64,
    /// CLOCK_MONOTONIC ns at capture, as recorded (meaningless in another boot; a replaying
    /// sensor stamps frames with its own clock).
    pub capture_ns: u64,
    pub intrinsics: Intrinsics,
    pub world_from_camera: Pose,
    pub workspace: Aabb,
    /// Known table height in the world frame, or NaN when unknown.
    pub table_z: f32,
    pub episode: u32,
    pub step: u32,
}

impl RecordedFrameMeta {
    pub fn from_camera_header(header: &CameraHeader) -> Self {
        RecordedFrameMeta {
            width: header.width,
            height: header.height,
            frame_id: header.frame_id,
            capture_ns: header.capture_ns,
            intrinsics: header.intrinsics,
            world_from_camera: header.world_from_camera,
            workspace: header.workspace,
            table_z: header.table_z,
            episode: header.episode,
            step: header.step,
        }
    }

    /// The `camera/points` header for publishing this frame (stamped with `capture_ns`).
    pub fn to_camera_header(&self, has_labels: bool, capture_ns: u64) -> CameraHeader {
        CameraHeader {
            version: WIRE_VERSION,
            width: self.width,
            height: self.height,
            has_labels: u32::from(has_labels),
            frame_id: self.frame_id,
            capture_ns,
            intrinsics: self.intrinsics,
            world_from_camera: self.world_from_camera,
            workspace: self.workspace,
            table_z: self.table_z,
            episode: self.episode,
            step: self.step,
            _pad: 0,
        }
    }

    /// The same checks a `camera/points` receiver applies (except the dimension limits, which
    /// [`check_dimensions`] applies so that unorganized clouds can be described too).
    fn check_camera(&self) -> Result<(), String> {
        let k = &self.intrinsics;
        if ![k.fx, k.fy, k.cx, k.cy].iter().all(|v| v.is_finite()) || k.fx <= 0.0 || k.fy <= 0.0 {
            return Err(format!(
                "intrinsics {k:?}: focal lengths must be finite and positive"
            ));
        }
        if !self.world_from_camera.is_rigid(1e-3) {
            return Err(format!(
                "world_from_camera {:?} is not a finite rigid transform",
                self.world_from_camera.m
            ));
        }
        if !self.workspace.is_valid() {
            return Err(format!(
                "workspace {:?} is not a finite box with min < max",
                self.workspace
            ));
        }
        if self.table_z.is_infinite() {
            return Err("table_z must be finite or unknown (NaN / null)".to_string());
        }
        Ok(())
    }
}

/// Metadata for frames that have no sidecar (real recordings).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ReplayDefaults {
    pub intrinsics: Intrinsics,
    pub world_from_camera: Pose,
    pub workspace: Aabb,
    /// NaN = unknown (the consumer estimates the table plane).
    pub table_z: f32,
}

impl Default for ReplayDefaults {
    /// Kinect v1 intrinsics, the camera frame as the world frame, and a workspace box of
    /// 1.2 m x 1.0 m x 1.2 m in front of the camera starting 0.4 m away (so the default
    /// "world" is camera-aligned: z forward, y down; a replay that needs a z-up world must
    /// pass its calibrated `world_from_camera`).
    fn default() -> Self {
        ReplayDefaults {
            intrinsics: Intrinsics::KINECT_V1,
            world_from_camera: Pose::IDENTITY,
            workspace: Aabb::new([-0.6, -0.5, 0.4], [0.6, 0.5, 1.6]),
            table_z: f32::NAN,
        }
    }
}

/// Where a replayed frame's metadata came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MetaSource {
    /// The `NAME.pcd.json` sidecar.
    Sidecar,
    /// The caller's [`ReplayDefaults`] (no sidecar); `frame_id` is then the file's index in its
    /// [`ReplayDirectory`] (0 from [`read_frame`]), `capture_ns`, `episode`, `step` are 0.
    Defaults,
}

/// One frame read back from disk.
#[derive(Clone, Debug)]
pub struct ReplayedFrame {
    pub path: PathBuf,
    pub meta: RecordedFrameMeta,
    pub meta_source: MetaSource,
    /// `meta.width * meta.height` points, row-major, camera frame.
    pub points: Vec<PointXYZRGB>,
    /// Per-point instance labels when the file has a `label` field.
    pub labels: Option<Vec<InstanceLabel>>,
}

impl ReplayedFrame {
    /// True for an image-structured cloud (PCL's `isOrganized`: `HEIGHT > 1`).
    pub fn is_organized(&self) -> bool {
        self.meta.height > 1
    }

    /// Error unless the cloud is organized and within the `camera/points` limits, for callers
    /// that segment the organized image.
    pub fn require_organized(&self) -> Result<(), PcdError> {
        let (width, height) = (self.meta.width, self.meta.height);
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
}

/// A PCD read or write failure; `Display` names the file first.
#[derive(Debug)]
pub struct PcdError {
    pub path: PathBuf,
    pub problem: PcdProblem,
}

impl PcdError {
    fn new(path: &Path, problem: PcdProblem) -> Self {
        PcdError {
            path: path.to_path_buf(),
            problem,
        }
    }
}

impl fmt::Display for PcdError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.path.display(), self.problem)
    }
}

impl std::error::Error for PcdError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match &self.problem {
            PcdProblem::Io(e) => Some(e),
            _ => None,
        }
    }
}

/// What is wrong with a file (see [`PcdError`]).
#[derive(Debug, thiserror::Error)]
pub enum PcdProblem {
    #[error("i/o error: {0}")]
    Io(std::io::Error),
    #[error("file is {bytes} bytes, more than the {max}-byte limit")]
    TooLarge { bytes: u64, max: u64 },
    #[error("bad header: {0}")]
    Header(String),
    #[error(
        "absurd dimensions {width} x {height} (at most {MAX_WIDTH} x {MAX_HEIGHT} organized, \
         or {MAX_CLOUD_POINTS} x 1 unorganized)"
    )]
    Dimensions { width: u64, height: u64 },
    #[error("header declares POINTS {points} but WIDTH x HEIGHT = {width} x {height}")]
    PointCount {
        points: u64,
        width: u64,
        height: u64,
    },
    #[error("field `{field}`: {reason}")]
    Field { field: String, reason: String },
    #[error("truncated: header declares {declared} points, data holds {found}")]
    Truncated { declared: u64, found: u64 },
    #[error("bad data at point {index}: {reason}")]
    Data { index: u64, reason: String },
    #[error("sidecar {}: {reason}", sidecar.display())]
    Sidecar { sidecar: PathBuf, reason: String },
    #[error(
        "unorganized cloud ({width} x {height}): it has no image structure and cannot be used \
         for organized-image segmentation"
    )]
    Unorganized { width: u32, height: u32 },
    #[error("cannot write this frame: {0}")]
    InvalidFrame(String),
    #[error("no *.pcd files in this directory")]
    NoFrames,
}

/// The sidecar path of a PCD file: `NAME.pcd` -> `NAME.pcd.json`.
pub fn sidecar_path(pcd_path: &Path) -> PathBuf {
    let mut name = pcd_path.as_os_str().to_owned();
    name.push(".json");
    PathBuf::from(name)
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

// ---------------------------------------------------------------------------------------------
// Writing

#[derive(PcdSerialize)]
struct LabelledRecord {
    x: f32,
    y: f32,
    z: f32,
    rgb: f32,
    label: u16,
}

#[derive(PcdSerialize)]
struct UnlabelledRecord {
    x: f32,
    y: f32,
    z: f32,
    rgb: f32,
}

/// PCL's packed colour: the bits of the `rgb` float are `0x00RRGGBB`.
fn pack_rgb(rgba: [u8; 4]) -> f32 {
    f32::from_bits((u32::from(rgba[0]) << 16) | (u32::from(rgba[1]) << 8) | u32::from(rgba[2]))
}

fn unpack_rgb(bits: u32, alpha: u8) -> [u8; 4] {
    [(bits >> 16) as u8, (bits >> 8) as u8, bits as u8, alpha]
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Sidecar {
    format: String,
    width: u32,
    height: u32,
    frame_id: u64,
    capture_ns: u64,
    intrinsics: Intrinsics,
    world_from_camera: Pose,
    workspace: Aabb,
    /// `null` when unknown (JSON has no NaN).
    table_z: Option<f32>,
    episode: u32,
    step: u32,
    /// Informational: whether the PCD has a `label` field.
    has_labels: bool,
}

/// Encode a whole PCD file in memory: an in-memory writer cannot fail half-way, so
/// `pcd_rs::Writer` (which panics when dropped unfinished) is always finished.
fn encode_pcd<R: PcdSerialize>(
    width: u32,
    height: u32,
    records: impl Iterator<Item = R>,
) -> Result<Vec<u8>, pcd_rs::Error> {
    let mut buffer = Cursor::new(Vec::new());
    let mut writer = WriterInit {
        width: width.into(),
        height: height.into(),
        viewpoint: Default::default(),
        data_kind: DataKind::Binary,
        schema: None,
    }
    .build_from_writer::<R, _>(&mut buffer)?;
    let mut pushed = Ok(());
    for record in records {
        pushed = writer.push(&record);
        if pushed.is_err() {
            break;
        }
    }
    // Finish even after a failed push so that the writer is never dropped unfinished.
    let finished = writer.finish();
    pushed?;
    finished?;
    Ok(buffer.into_inner())
}

/// Write `bytes` to `path` atomically (see [`jumble_types::fs::write_atomically`]).
fn write_atomically(path: &Path, bytes: &[u8]) -> Result<(), PcdError> {
    jumble_types::fs::write_atomically(path, bytes).map_err(|e| PcdError::new(path, PcdProblem::Io(e)))
}

/// Record one frame as `path` (binary organized PCD) plus its sidecar `path.json`.
///
/// `points` (and `labels`, when given) must hold `header.width * header.height` entries,
/// row-major. Without labels the `label` field is omitted (see the module docs).
pub fn write_frame(
    path: impl AsRef<Path>,
    header: &RecordedFrameMeta,
    points: &[PointXYZRGB],
    labels: Option<&[InstanceLabel]>,
) -> Result<(), PcdError> {
    let path = path.as_ref();
    let invalid = |reason: String| PcdError::new(path, PcdProblem::InvalidFrame(reason));
    check_dimensions(header.width.into(), header.height.into())
        .map_err(|p| PcdError::new(path, p))?;
    let n = header.width as usize * header.height as usize;
    if points.len() != n {
        return Err(invalid(format!(
            "{} points for a {} x {} frame (want {n})",
            points.len(),
            header.width,
            header.height
        )));
    }
    if let Some(labels) = labels
        && labels.len() != n
    {
        return Err(invalid(format!("{} labels for {n} points", labels.len())));
    }
    header.check_camera().map_err(invalid)?;

    let encoded = match labels {
        Some(labels) => encode_pcd(
            header.width,
            header.height,
            points.iter().zip(labels).map(|(p, &label)| LabelledRecord {
                x: p.x,
                y: p.y,
                z: p.z,
                rgb: pack_rgb(p.rgba),
                label,
            }),
        ),
        None => encode_pcd(
            header.width,
            header.height,
            points.iter().map(|p| UnlabelledRecord {
                x: p.x,
                y: p.y,
                z: p.z,
                rgb: pack_rgb(p.rgba),
            }),
        ),
    }
    .map_err(|e| invalid(format!("PCD encoding failed: {e}")))?;

    let sidecar = Sidecar {
        format: SIDECAR_FORMAT.to_string(),
        width: header.width,
        height: header.height,
        frame_id: header.frame_id,
        capture_ns: header.capture_ns,
        intrinsics: header.intrinsics,
        world_from_camera: header.world_from_camera,
        workspace: header.workspace,
        table_z: (!header.table_z.is_nan()).then_some(header.table_z),
        episode: header.episode,
        step: header.step,
        has_labels: labels.is_some(),
    };
    let json = serde_json::to_vec_pretty(&sidecar)
        .map_err(|e| invalid(format!("sidecar encoding failed: {e}")))?;
    write_atomically(&sidecar_path(path), &json)?;
    write_atomically(path, &encoded)
}

// ---------------------------------------------------------------------------------------------
// Reading

/// Byte offset of the data section (just after the `DATA` line) and the `DATA` keyword.
fn find_data_section(bytes: &[u8]) -> Result<(usize, String), PcdProblem> {
    let mut start = 0usize;
    while start < bytes.len() && start < MAX_HEADER_BYTES {
        let end = bytes[start..]
            .iter()
            .position(|&b| b == b'\n')
            .map_or(bytes.len(), |i| start + i + 1);
        let line = String::from_utf8_lossy(&bytes[start..end]);
        let content = line.split('#').next().unwrap_or("");
        let mut tokens = content.split_ascii_whitespace();
        if tokens.next() == Some("DATA") {
            return Ok((end, tokens.next().unwrap_or("").to_string()));
        }
        start = end;
    }
    Err(PcdProblem::Header(format!(
        "no DATA line within the first {} bytes (not a PCD file?)",
        bytes.len().min(MAX_HEADER_BYTES)
    )))
}

fn value_size(kind: ValueKind) -> u64 {
    match kind {
        ValueKind::U8 | ValueKind::I8 => 1,
        ValueKind::U16 | ValueKind::I16 => 2,
        ValueKind::U32 | ValueKind::I32 | ValueKind::F32 => 4,
        ValueKind::F64 => 8,
    }
}

fn kind_name(kind: ValueKind) -> &'static str {
    match kind {
        ValueKind::U8 => "U 1",
        ValueKind::U16 => "U 2",
        ValueKind::U32 => "U 4",
        ValueKind::I8 => "I 1",
        ValueKind::I16 => "I 2",
        ValueKind::I32 => "I 4",
        ValueKind::F32 => "F 4",
        ValueKind::F64 => "F 8",
    }
}

/// How the colour of a point is stored.
#[derive(Clone, Copy)]
enum ColourField {
    /// `rgb`, `F 4` or `U 4`: `0x00RRGGBB`.
    Rgb(usize),
    /// `rgba`, `U 4`: `0xAARRGGBB`.
    Rgba(usize),
}

/// Indices of the fields this module uses, checked against the types it accepts.
struct FieldLayout {
    xyz: [usize; 3],
    colour: ColourField,
    label: Option<usize>,
}

fn field_problem(field: &str, reason: impl Into<String>) -> PcdProblem {
    PcdProblem::Field {
        field: field.to_string(),
        reason: reason.into(),
    }
}

fn layout_fields(schema: &pcd_rs::Schema) -> Result<FieldLayout, PcdProblem> {
    let find = |name: &str| schema.iter().position(|f| f.name == name);
    let check = |name: &str, index: usize, allowed: &[ValueKind]| -> Result<usize, PcdProblem> {
        let def = &schema[index];
        if def.count != 1 {
            return Err(field_problem(name, format!("COUNT {} (want 1)", def.count)));
        }
        if !allowed.contains(&def.kind) {
            let want: Vec<_> = allowed.iter().map(|&k| kind_name(k)).collect();
            return Err(field_problem(
                name,
                format!(
                    "TYPE/SIZE {} not supported (want {})",
                    kind_name(def.kind),
                    want.join(" or ")
                ),
            ));
        }
        Ok(index)
    };
    let floats = [ValueKind::F32, ValueKind::F64];
    let mut xyz = [0usize; 3];
    for (slot, name) in xyz.iter_mut().zip(["x", "y", "z"]) {
        let index = find(name).ok_or_else(|| field_problem(name, "missing"))?;
        *slot = check(name, index, &floats)?;
    }
    let colour = match (find("rgb"), find("rgba")) {
        (Some(i), _) => ColourField::Rgb(check("rgb", i, &[ValueKind::F32, ValueKind::U32])?),
        (None, Some(i)) => ColourField::Rgba(check("rgba", i, &[ValueKind::U32])?),
        (None, None) => {
            return Err(field_problem(
                "rgb",
                "missing (need colour: an `rgb` or `rgba` field)",
            ));
        }
    };
    let label = match find("label") {
        Some(i) => Some(check(
            "label",
            i,
            &[
                ValueKind::U8,
                ValueKind::U16,
                ValueKind::U32,
                ValueKind::I8,
                ValueKind::I16,
                ValueKind::I32,
            ],
        )?),
        None => None,
    };
    Ok(FieldLayout { xyz, colour, label })
}

fn float_of(field: &Field) -> Option<f32> {
    match field {
        Field::F32(v) => v.first().copied(),
        Field::F64(v) => v.first().map(|&x| x as f32),
        _ => None,
    }
}

fn label_of(field: &Field) -> Option<i64> {
    match field {
        Field::U8(v) => v.first().map(|&x| x.into()),
        Field::U16(v) => v.first().map(|&x| x.into()),
        Field::U32(v) => v.first().map(|&x| x.into()),
        Field::I8(v) => v.first().map(|&x| x.into()),
        Field::I16(v) => v.first().map(|&x| x.into()),
        Field::I32(v) => v.first().map(|&x| x.into()),
        _ => None,
    }
}

fn colour_of(record: &DynRecord, colour: ColourField) -> Option<[u8; 4]> {
    match colour {
        ColourField::Rgb(i) => match record.0.get(i)? {
            Field::F32(v) => v.first().map(|c| unpack_rgb(c.to_bits(), 255)),
            Field::U32(v) => v.first().map(|&c| unpack_rgb(c, 255)),
            _ => None,
        },
        ColourField::Rgba(i) => match record.0.get(i)? {
            Field::U32(v) => v.first().map(|&c| unpack_rgb(c, (c >> 24) as u8)),
            _ => None,
        },
    }
}

/// `camera_from_points` for a PCD `VIEWPOINT` (the sensor pose in the points' frame), or `None`
/// when it is the identity.
fn camera_from_viewpoint(vp: &pcd_rs::ViewPoint) -> Result<Option<Pose>, PcdProblem> {
    let values = [vp.tx, vp.ty, vp.tz, vp.qw, vp.qx, vp.qy, vp.qz];
    if !values.iter().all(|v| v.is_finite()) {
        return Err(PcdProblem::Header(format!(
            "VIEWPOINT {values:?} is not finite"
        )));
    }
    let norm = (vp.qw * vp.qw + vp.qx * vp.qx + vp.qy * vp.qy + vp.qz * vp.qz).sqrt();
    if norm < 1e-6 {
        return Err(PcdProblem::Header(format!(
            "VIEWPOINT quaternion {:?} has zero length",
            &values[3..]
        )));
    }
    let (w, x, y, z) = (vp.qw / norm, vp.qx / norm, vp.qy / norm, vp.qz / norm);
    let identity = [vp.tx, vp.ty, vp.tz, x, y, z]
        .iter()
        .all(|v| v.abs() < 1e-9);
    if identity {
        return Ok(None);
    }
    let r = [
        [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - w * z),
            2.0 * (x * z + w * y),
        ],
        [
            2.0 * (x * y + w * z),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - w * x),
        ],
        [
            2.0 * (x * z - w * y),
            2.0 * (y * z + w * x),
            1.0 - 2.0 * (x * x + y * y),
        ],
    ];
    let r32 = r.map(|row| row.map(|v| v as f32));
    let points_from_camera =
        Pose::from_rotation_translation(r32, [vp.tx as f32, vp.ty as f32, vp.tz as f32]);
    Ok(Some(points_from_camera.inverse()))
}

/// One point as stored, before the viewpoint transform and the label range check.
struct RawPoint {
    xyz: [f32; 3],
    rgba: [u8; 4],
    label: Option<i64>,
}

fn raw_from_dyn(record: &DynRecord, layout: &FieldLayout) -> Option<RawPoint> {
    let mut xyz = [0.0f32; 3];
    for (value, &i) in xyz.iter_mut().zip(&layout.xyz) {
        *value = float_of(record.0.get(i)?)?;
    }
    let label = match layout.label {
        Some(i) => Some(label_of(record.0.get(i)?)?),
        None => None,
    };
    Some(RawPoint {
        xyz,
        rgba: colour_of(record, layout.colour)?,
        label,
    })
}

fn le<const N: usize>(record: &[u8], offset: usize) -> Option<[u8; N]> {
    record.get(offset..offset.checked_add(N)?)?.try_into().ok()
}

/// Decode one little-endian binary record (`offsets[i]` = byte offset of field `i`).
fn raw_from_binary(
    record: &[u8],
    layout: &FieldLayout,
    offsets: &[usize],
    schema: &pcd_rs::Schema,
) -> Option<RawPoint> {
    let field = |i: usize| Some((schema.fields.get(i)?.kind, *offsets.get(i)?));
    let mut xyz = [0.0f32; 3];
    for (value, &i) in xyz.iter_mut().zip(&layout.xyz) {
        *value = match field(i)? {
            (ValueKind::F32, off) => f32::from_le_bytes(le(record, off)?),
            (ValueKind::F64, off) => f64::from_le_bytes(le(record, off)?) as f32,
            _ => return None,
        };
    }
    // `F 4` and `U 4` colours share the same bit pattern.
    let rgba = match layout.colour {
        ColourField::Rgb(i) => unpack_rgb(u32::from_le_bytes(le(record, field(i)?.1)?), 255),
        ColourField::Rgba(i) => {
            let c = u32::from_le_bytes(le(record, field(i)?.1)?);
            unpack_rgb(c, (c >> 24) as u8)
        }
    };
    let label = match layout.label {
        Some(i) => Some(match field(i)? {
            (ValueKind::U8, off) => u8::from_le_bytes(le(record, off)?).into(),
            (ValueKind::U16, off) => u16::from_le_bytes(le(record, off)?).into(),
            (ValueKind::U32, off) => u32::from_le_bytes(le(record, off)?).into(),
            (ValueKind::I8, off) => i8::from_le_bytes(le(record, off)?).into(),
            (ValueKind::I16, off) => i16::from_le_bytes(le(record, off)?).into(),
            (ValueKind::I32, off) => i32::from_le_bytes(le(record, off)?).into(),
            _ => return None,
        }),
        None => None,
    };
    Some(RawPoint { xyz, rgba, label })
}

struct DecodedCloud {
    width: u32,
    height: u32,
    points: Vec<PointXYZRGB>,
    labels: Option<Vec<InstanceLabel>>,
}

fn decode_pcd(bytes: &[u8]) -> Result<DecodedCloud, PcdProblem> {
    let (data_offset, data_kind) = find_data_section(bytes)?;
    if data_kind == "binary_compressed" {
        return Err(PcdProblem::Header(
            "DATA binary_compressed is not supported (re-save the cloud as binary or ascii)"
                .to_string(),
        ));
    }
    let reader = DynReader::from_bytes(bytes).map_err(|e| PcdProblem::Header(e.to_string()))?;
    let meta = reader.meta().clone();
    check_dimensions(meta.width, meta.height)?;
    if meta.num_points != meta.width * meta.height {
        return Err(PcdProblem::PointCount {
            points: meta.num_points,
            width: meta.width,
            height: meta.height,
        });
    }
    let declared = meta.num_points;
    let layout = layout_fields(&meta.field_defs)?;
    let record_bytes = meta
        .field_defs
        .iter()
        .try_fold(0u64, |acc, f| {
            f.count
                .checked_mul(value_size(f.kind))
                .and_then(|b| acc.checked_add(b))
        })
        .filter(|&b| b <= MAX_RECORD_BYTES)
        .ok_or_else(|| {
            PcdProblem::Header(format!(
                "a point record would exceed {MAX_RECORD_BYTES} bytes (corrupt COUNT/SIZE?)"
            ))
        })?;
    if meta.data == DataKind::Binary {
        let found = (bytes.len() - data_offset) as u64 / record_bytes;
        if found < declared {
            return Err(PcdProblem::Truncated { declared, found });
        }
    }
    let camera_from_points = camera_from_viewpoint(&meta.viewpoint)?;

    // Bounded by check_dimensions.
    let n = declared as usize;
    let mut points = Vec::with_capacity(n);
    let mut labels = layout.label.map(|_| Vec::with_capacity(n));
    let mut push = |index: u64, raw: RawPoint| -> Result<(), PcdProblem> {
        let xyz = match &camera_from_points {
            Some(camera_from_points) => camera_from_points.transform_point(raw.xyz),
            None => raw.xyz,
        };
        points.push(PointXYZRGB {
            x: xyz[0],
            y: xyz[1],
            z: xyz[2],
            rgba: raw.rgba,
        });
        if let (Some(labels), Some(label)) = (labels.as_mut(), raw.label) {
            let label = InstanceLabel::try_from(label).map_err(|_| PcdProblem::Data {
                index,
                reason: format!("label {label} outside 0..=65535"),
            })?;
            labels.push(label);
        }
        Ok(())
    };
    let mismatch = |index: u64| PcdProblem::Data {
        index,
        reason: "record does not match the header".to_string(),
    };
    match meta.data {
        // Decoded straight from the bytes: pcd-rs' DynRecord allocates per field and point,
        // which is several times slower on a full frame.
        DataKind::Binary => {
            let offsets: Vec<usize> = meta
                .field_defs
                .iter()
                .scan(0usize, |offset, f| {
                    let start = *offset;
                    // Cannot overflow: the sum is bounded by MAX_RECORD_BYTES above.
                    *offset += (f.count * value_size(f.kind)) as usize;
                    Some(start)
                })
                .collect();
            let data = &bytes[data_offset..];
            for (index, record) in data.chunks_exact(record_bytes as usize).take(n).enumerate() {
                let index = index as u64;
                let raw = raw_from_binary(record, &layout, &offsets, &meta.field_defs)
                    .ok_or_else(|| mismatch(index))?;
                push(index, raw)?;
            }
        }
        DataKind::Ascii => {
            for (index, record) in reader.take(n).enumerate() {
                let index = index as u64;
                let record = match record {
                    Ok(record) => record,
                    // An empty line: the data ended early.
                    Err(pcd_rs::Error::TextTokenMismatchError { found: 0, .. }) => {
                        return Err(PcdProblem::Truncated {
                            declared,
                            found: index,
                        });
                    }
                    Err(e) => {
                        return Err(PcdProblem::Data {
                            index,
                            reason: e.to_string(),
                        });
                    }
                };
                let raw = raw_from_dyn(&record, &layout).ok_or_else(|| mismatch(index))?;
                push(index, raw)?;
            }
        }
    }
    if (points.len() as u64) < declared {
        return Err(PcdProblem::Truncated {
            declared,
            found: points.len() as u64,
        });
    }
    Ok(DecodedCloud {
        // Both fit in u32: check_dimensions bounds them by MAX_CLOUD_POINTS.
        width: meta.width as u32,
        height: meta.height as u32,
        points,
        labels,
    })
}

fn read_limited(path: &Path, max: u64) -> Result<Vec<u8>, PcdProblem> {
    let bytes = std::fs::metadata(path).map_err(PcdProblem::Io)?.len();
    if bytes > max {
        return Err(PcdProblem::TooLarge { bytes, max });
    }
    std::fs::read(path).map_err(PcdProblem::Io)
}

/// The sidecar of `pcd_path`, or `None` when there is none.
fn read_sidecar(
    pcd_path: &Path,
    width: u32,
    height: u32,
) -> Result<Option<RecordedFrameMeta>, PcdProblem> {
    let path = sidecar_path(pcd_path);
    let problem = |reason: String| PcdProblem::Sidecar {
        sidecar: path.clone(),
        reason,
    };
    let bytes = match read_limited(&path, MAX_SIDECAR_BYTES) {
        Ok(bytes) => bytes,
        Err(PcdProblem::Io(e)) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(other) => return Err(problem(other.to_string())),
    };
    let sidecar: Sidecar =
        serde_json::from_slice(&bytes).map_err(|e| problem(format!("bad JSON: {e}")))?;
    if sidecar.format != SIDECAR_FORMAT {
        return Err(problem(format!(
            "format {:?} (want {SIDECAR_FORMAT:?})",
            sidecar.format
        )));
    }
    if (sidecar.width, sidecar.height) != (width, height) {
        return Err(problem(format!(
            "describes a {} x {} frame but the PCD is {width} x {height} (sidecar of another frame?)",
            sidecar.width, sidecar.height
        )));
    }
    let meta = RecordedFrameMeta {
        width,
        height,
        frame_id: sidecar.frame_id,
        capture_ns: sidecar.capture_ns,
        intrinsics: sidecar.intrinsics,
        world_from_camera: sidecar.world_from_camera,
        workspace: sidecar.workspace,
        table_z: sidecar.table_z.unwrap_or(f32::NAN),
        episode: sidecar.episode,
        step: sidecar.step,
    };
    meta.check_camera().map_err(problem)?;
    Ok(Some(meta))
}

/// Read one frame (see the module docs for what is accepted). Metadata comes from the
/// sidecar `path.json` when present, else from `defaults` (frame id 0).
pub fn read_frame(
    path: impl AsRef<Path>,
    defaults: &ReplayDefaults,
) -> Result<ReplayedFrame, PcdError> {
    let path = path.as_ref();
    let error = |problem| PcdError::new(path, problem);
    let bytes = read_limited(path, MAX_PCD_FILE_BYTES).map_err(error)?;
    let cloud = decode_pcd(&bytes).map_err(error)?;
    let (meta, meta_source) = match read_sidecar(path, cloud.width, cloud.height).map_err(error)? {
        Some(meta) => (meta, MetaSource::Sidecar),
        None => (
            RecordedFrameMeta {
                width: cloud.width,
                height: cloud.height,
                frame_id: 0,
                capture_ns: 0,
                intrinsics: defaults.intrinsics,
                world_from_camera: defaults.world_from_camera,
                workspace: defaults.workspace,
                table_z: defaults.table_z,
                episode: 0,
                step: 0,
            },
            MetaSource::Defaults,
        ),
    };
    Ok(ReplayedFrame {
        path: path.to_path_buf(),
        meta,
        meta_source,
        points: cloud.points,
        labels: cloud.labels,
    })
}

// ---------------------------------------------------------------------------------------------
// Replaying a directory

/// The `*.pcd` files of a directory, in name order (zero-pad names, see [`frame_path`]).
#[derive(Clone, Debug)]
pub struct ReplayDirectory {
    dir: PathBuf,
    files: Vec<PathBuf>,
}

impl ReplayDirectory {
    /// List `dir/*.pcd` (extension case-insensitive; hidden files and directories skipped).
    /// Errors when the directory cannot be read or holds no PCD file.
    pub fn open(dir: impl AsRef<Path>) -> Result<Self, PcdError> {
        let dir = dir.as_ref();
        let io_err = |e| PcdError::new(dir, PcdProblem::Io(e));
        let mut files = Vec::new();
        for entry in std::fs::read_dir(dir).map_err(io_err)? {
            let entry = entry.map_err(io_err)?;
            let path = entry.path();
            let name = entry.file_name();
            let name = name.to_string_lossy();
            let is_pcd = path
                .extension()
                .is_some_and(|e| e.eq_ignore_ascii_case("pcd"));
            // Follows symlinks: a recording may link frames from elsewhere.
            if is_pcd && !name.starts_with('.') && path.is_file() {
                files.push(path);
            }
        }
        if files.is_empty() {
            return Err(PcdError::new(dir, PcdProblem::NoFrames));
        }
        files.sort_by(|a, b| a.file_name().cmp(&b.file_name()));
        Ok(ReplayDirectory {
            dir: dir.to_path_buf(),
            files,
        })
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The PCD files in replay order.
    pub fn files(&self) -> &[PathBuf] {
        &self.files
    }

    pub fn len(&self) -> usize {
        self.files.len()
    }

    /// Always false for an opened directory (open refuses empty ones).
    pub fn is_empty(&self) -> bool {
        self.files.is_empty()
    }

    /// Read the frames in order; one `Result` per file, so a caller can skip a corrupt frame
    /// and go on. Frames without a sidecar get `frame_id` = their index in [`Self::files`].
    pub fn frames<'a>(&'a self, defaults: &'a ReplayDefaults) -> ReplayFrames<'a> {
        ReplayFrames {
            files: self.files.iter().enumerate(),
            defaults,
        }
    }
}

/// Iterator over the frames of a [`ReplayDirectory`].
pub struct ReplayFrames<'a> {
    files: std::iter::Enumerate<std::slice::Iter<'a, PathBuf>>,
    defaults: &'a ReplayDefaults,
}

impl Iterator for ReplayFrames<'_> {
    type Item = Result<ReplayedFrame, PcdError>;

    fn next(&mut self) -> Option<Self::Item> {
        let (index, path) = self.files.next()?;
        Some(read_frame(path, self.defaults).map(|mut frame| {
            if frame.meta_source == MetaSource::Defaults {
                frame.meta.frame_id = index as u64;
            }
            frame
        }))
    }

    fn size_hint(&self) -> (usize, Option<usize>) {
        self.files.size_hint()
    }
}

impl ExactSizeIterator for ReplayFrames<'_> {}

#[cfg(test)]
mod tests {
    use super::*;

    fn meta(width: u32, height: u32) -> RecordedFrameMeta {
        let c = 0.8f32.cos();
        let s = 0.8f32.sin();
        RecordedFrameMeta {
            width,
            height,
            frame_id: 42,
            capture_ns: 123_456_789_012,
            intrinsics: Intrinsics {
                fx: 525.5,
                fy: 524.25,
                cx: 319.75,
                cy: 239.125,
            },
            world_from_camera: Pose::from_rotation_translation(
                [[1.0, 0.0, 0.0], [0.0, -c, s], [0.0, -s, -c]],
                [0.1, -0.7, 1.3],
            ),
            workspace: Aabb::new([-0.3, -0.4, 0.7], [0.35, 0.45, 1.1]),
            table_z: 0.72,
            episode: 3,
            step: 9,
        }
    }

    /// A deterministic frame with NaN holes and varied colours (alpha 255: not recorded).
    fn points(n: usize) -> Vec<PointXYZRGB> {
        (0..n)
            .map(|i| {
                if i % 5 == 3 {
                    PointXYZRGB {
                        rgba: [0, 0, 0, 255],
                        ..PointXYZRGB::INVALID
                    }
                } else {
                    let f = i as f32;
                    PointXYZRGB {
                        x: -0.25 + 0.013 * f,
                        y: 0.1 / (f + 1.0),
                        z: 0.6 + f.sqrt() * 0.1,
                        rgba: [
                            (i * 37) as u8,
                            (i * 91 + 5) as u8,
                            (255 - i % 256) as u8,
                            255,
                        ],
                    }
                }
            })
            .collect()
    }

    fn assert_points_bit_equal(a: &[PointXYZRGB], b: &[PointXYZRGB]) {
        assert_eq!(a.len(), b.len());
        for (i, (p, q)) in a.iter().zip(b).enumerate() {
            assert_eq!(
                [p.x.to_bits(), p.y.to_bits(), p.z.to_bits()],
                [q.x.to_bits(), q.y.to_bits(), q.z.to_bits()],
                "point {i}"
            );
            assert_eq!(p.rgba, q.rgba, "colour of point {i}");
        }
    }

    fn assert_meta_bit_equal(a: &RecordedFrameMeta, b: &RecordedFrameMeta) {
        assert_eq!((a.width, a.height), (b.width, b.height));
        assert_eq!((a.frame_id, a.capture_ns), (b.frame_id, b.capture_ns));
        assert_eq!((a.episode, a.step), (b.episode, b.step));
        let k = |i: &Intrinsics| [i.fx, i.fy, i.cx, i.cy].map(f32::to_bits);
        assert_eq!(k(&a.intrinsics), k(&b.intrinsics));
        assert_eq!(
            a.world_from_camera.m.map(f32::to_bits),
            b.world_from_camera.m.map(f32::to_bits)
        );
        assert_eq!(
            a.workspace.min.map(f32::to_bits),
            b.workspace.min.map(f32::to_bits)
        );
        assert_eq!(
            a.workspace.max.map(f32::to_bits),
            b.workspace.max.map(f32::to_bits)
        );
        assert_eq!(a.table_z.to_bits(), b.table_z.to_bits());
    }

    fn error_text(result: Result<ReplayedFrame, PcdError>) -> String {
        result.expect_err("must be rejected").to_string()
    }

    #[test]
    fn round_trip_is_bit_exact() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("000000.pcd");
        let m = meta(8, 6);
        let pts = points(48);
        let labels: Vec<u16> = (0..48).map(|i| (i % 4) as u16 * 1000).collect();
        write_frame(&path, &m, &pts, Some(&labels)).unwrap();

        let frame = read_frame(&path, &ReplayDefaults::default()).unwrap();
        assert_eq!(frame.meta_source, MetaSource::Sidecar);
        assert_meta_bit_equal(&frame.meta, &m);
        assert_points_bit_equal(&frame.points, &pts);
        assert_eq!(frame.labels.as_deref(), Some(&labels[..]));
        assert!(frame.is_organized());
        frame.require_organized().unwrap();

        // Only the two final files remain: no temporary files left behind.
        let mut names: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect();
        names.sort();
        assert_eq!(names, ["000000.pcd", "000000.pcd.json"]);
    }

    #[test]
    fn unlabelled_frame_omits_the_label_field_and_keeps_unknown_table() {
        let dir = tempfile::tempdir().unwrap();
        let path = frame_path(dir.path(), 7);
        let mut m = meta(4, 3);
        m.table_z = f32::NAN;
        let pts = points(12);
        write_frame(&path, &m, &pts, None).unwrap();

        let bytes = std::fs::read(&path).unwrap();
        let header = String::from_utf8_lossy(&bytes[..200]);
        assert!(header.contains("FIELDS x y z rgb\n"), "{header}");
        assert!(header.contains("WIDTH 4\nHEIGHT 3\n"), "{header}");
        assert!(header.contains("DATA binary\n"), "{header}");

        let frame = read_frame(&path, &ReplayDefaults::default()).unwrap();
        assert!(frame.labels.is_none());
        assert!(frame.meta.table_z.is_nan());
        assert_points_bit_equal(&frame.points, &pts);
        let camera = frame.meta.to_camera_header(false, 5);
        camera.validate(frame.points.len()).unwrap();
    }

    #[test]
    fn overwriting_a_frame_replaces_it() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.pcd");
        write_frame(&path, &meta(4, 3), &points(12), None).unwrap();
        let mut second = points(12);
        second[0].x = 9.5;
        write_frame(&path, &meta(4, 3), &second, None).unwrap();
        let frame = read_frame(&path, &ReplayDefaults::default()).unwrap();
        assert_eq!(frame.points[0].x, 9.5);
    }

    #[test]
    fn write_rejects_inconsistent_frames() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bad.pcd");
        let e = write_frame(&path, &meta(4, 3), &points(11), None).unwrap_err();
        assert!(e.to_string().contains("11 points for a 4 x 3 frame"), "{e}");
        let e = write_frame(&path, &meta(4, 3), &points(12), Some(&[0; 5])).unwrap_err();
        assert!(e.to_string().contains("5 labels for 12 points"), "{e}");
        let mut m = meta(4, 3);
        m.intrinsics.fx = -1.0;
        let e = write_frame(&path, &m, &points(12), None).unwrap_err();
        assert!(e.to_string().contains("intrinsics"), "{e}");
        let e = write_frame(&path, &meta(2000, 2), &points(4000), None).unwrap_err();
        assert!(e.to_string().contains("absurd dimensions 2000 x 2"), "{e}");
        assert!(!path.exists() && !sidecar_path(&path).exists());
    }

    /// The bits of a PCL `rgb` float, written the way an ascii PCD holds it.
    fn ascii_rgb(r: u8, g: u8, b: u8) -> String {
        format!("{:e}", pack_rgb([r, g, b, 0]))
    }

    #[test]
    fn hand_written_ascii_is_read_with_defaults() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("hand.pcd");
        // Extra fields (a padding `_` and a normal) are skipped; rgb as a float; F 8 z.
        let text = format!(
            "# .PCD v0.7 - Point Cloud Data file format\n\
             VERSION 0.7\n\
             FIELDS x y z _ rgb normal_z\n\
             SIZE 4 4 8 4 4 4\n\
             TYPE F F F U F F\n\
             COUNT 1 1 1 1 1 1\n\
             WIDTH 3\n\
             HEIGHT 2\n\
             VIEWPOINT 0 0 0 1 0 0 0\n\
             POINTS 6\n\
             DATA ascii\n\
             0.1 0.2 0.8 7 {} 1\n\
             nan nan nan 7 {} 1\n\
             -0.1 0.25 0.9 7 {} 1\n\
             0 0 1 7 {} 1\n\
             0.5 -0.5 1.5 7 {} 1\n\
             1e-3 2e-3 0.75 7 {} 0\n",
            ascii_rgb(255, 0, 0),
            ascii_rgb(0, 0, 0),
            ascii_rgb(1, 2, 3),
            ascii_rgb(0, 255, 0),
            ascii_rgb(0, 0, 255),
            ascii_rgb(128, 64, 32),
        );
        std::fs::write(&path, text).unwrap();
        let defaults = ReplayDefaults::default();
        let frame = read_frame(&path, &defaults).unwrap();
        assert_eq!(frame.meta_source, MetaSource::Defaults);
        assert_eq!((frame.meta.width, frame.meta.height), (3, 2));
        assert_eq!(frame.meta.intrinsics, Intrinsics::KINECT_V1);
        assert_eq!(frame.meta.world_from_camera, Pose::IDENTITY);
        assert!(frame.labels.is_none());
        assert_eq!(frame.points.len(), 6);
        assert_eq!(frame.points[0].xyz(), [0.1, 0.2, 0.8]);
        assert_eq!(frame.points[0].rgba, [255, 0, 0, 255]);
        assert!(!frame.points[1].is_valid());
        assert_eq!(frame.points[2].rgba, [1, 2, 3, 255]);
        assert_eq!(frame.points[5].rgba, [128, 64, 32, 255]);
        assert_eq!(frame.points[5].xyz(), [1e-3, 2e-3, 0.75]);
        // Default metadata is a valid camera header.
        frame
            .meta
            .to_camera_header(false, 1)
            .validate(frame.points.len())
            .unwrap();
    }

    fn ascii_pcd(
        fields: &str,
        sizes: &str,
        types: &str,
        wh: (u64, u64),
        points: u64,
        rows: &[&str],
    ) -> String {
        let counts = vec!["1"; fields.split_whitespace().count()].join(" ");
        let mut text = format!(
            "VERSION .7\nFIELDS {fields}\nSIZE {sizes}\nTYPE {types}\nCOUNT {counts}\n\
             WIDTH {}\nHEIGHT {}\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {points}\nDATA ascii\n",
            wh.0, wh.1
        );
        for row in rows {
            text.push_str(row);
            text.push('\n');
        }
        text
    }

    #[test]
    fn hand_written_binary_with_mixed_types() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("mixed.pcd");
        let header = "VERSION 0.7\nFIELDS x y z normal_x rgba label\nSIZE 4 4 8 4 4 4\n\
                      TYPE F F F F U I\nCOUNT 1 1 1 1 1 1\nWIDTH 2\nHEIGHT 2\n\
                      VIEWPOINT 0 0 0 1 0 0 0\nPOINTS 4\nDATA binary\n";
        let mut bytes = header.as_bytes().to_vec();
        for i in 0..4i32 {
            let f = i as f32;
            bytes.extend((0.5 * f).to_le_bytes());
            bytes.extend((-0.25 * f).to_le_bytes());
            bytes.extend((1.0 + 0.125 * f as f64).to_le_bytes());
            bytes.extend(9.0f32.to_le_bytes());
            bytes.extend((0x80_10_20_30u32 + i as u32).to_le_bytes());
            bytes.extend((i * 7).to_le_bytes());
        }
        std::fs::write(&path, &bytes).unwrap();
        let frame = read_frame(&path, &ReplayDefaults::default()).unwrap();
        assert_eq!(frame.points[3].xyz(), [1.5, -0.75, 1.375]);
        assert_eq!(frame.points[2].rgba, [0x10, 0x20, 0x32, 0x80]);
        assert_eq!(frame.labels.as_deref(), Some(&[0, 7, 14, 21][..]));

        // A negative label in the last record.
        let last_label = bytes.len() - 4;
        bytes[last_label..].copy_from_slice(&(-3i32).to_le_bytes());
        std::fs::write(&path, &bytes).unwrap();
        let e = error_text(read_frame(&path, &ReplayDefaults::default()));
        assert!(
            e.ends_with("bad data at point 3: label -3 outside 0..=65535"),
            "{e}"
        );
    }

    #[test]
    fn unorganized_cloud_is_read_but_not_organized() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("scan.pcd");
        let rows = [
            "0 0 1 16711680 3",
            "0 1 1 65280 3",
            "1 0 1 255 0",
            "1 1 1 0 1",
            "2 2 2 1 2",
        ];
        let text = ascii_pcd(
            "x y z rgba label",
            "4 4 4 4 4",
            "F F F U U",
            (5, 1),
            5,
            &rows,
        );
        std::fs::write(&path, text).unwrap();
        let frame = read_frame(&path, &ReplayDefaults::default()).unwrap();
        assert!(!frame.is_organized());
        assert_eq!(frame.labels.as_deref(), Some(&[3, 3, 0, 1, 2][..]));
        // rgba keeps its alpha byte (0 here).
        assert_eq!(frame.points[0].rgba, [255, 0, 0, 0]);
        let e = frame.require_organized().unwrap_err().to_string();
        assert!(e.starts_with(&path.display().to_string()), "{e}");
        assert!(e.contains("unorganized cloud (5 x 1)"), "{e}");
    }

    #[test]
    fn nan_only_frame_is_valid_data() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("empty_view.pcd");
        let pts = vec![PointXYZRGB::INVALID; 6];
        write_frame(&path, &meta(3, 2), &pts, None).unwrap();
        let frame = read_frame(&path, &ReplayDefaults::default()).unwrap();
        assert!(frame.points.iter().all(|p| !p.is_valid()));
    }

    #[test]
    fn truncated_binary_names_file_and_counts() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("0003.pcd");
        write_frame(&path, &meta(8, 6), &points(48), Some(&[1; 48])).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        // Records are 18 bytes (4 x f32 + u16): cut into the 11th record.
        std::fs::write(&path, &bytes[..bytes.len() - 48 * 18 + 10 * 18 + 7]).unwrap();
        let e = error_text(read_frame(&path, &ReplayDefaults::default()));
        let want = format!(
            "{}: truncated: header declares 48 points, data holds 10",
            path.display()
        );
        assert_eq!(e, want);
    }

    #[test]
    fn truncated_ascii_is_reported() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("short.pcd");
        let rows = ["0 0 1 0", "0 1 1 0", "1 0 1 0"];
        let text = ascii_pcd("x y z rgb", "4 4 4 4", "F F F U", (2, 2), 4, &rows);
        std::fs::write(&path, text).unwrap();
        let e = error_text(read_frame(&path, &ReplayDefaults::default()));
        assert!(
            e.ends_with("truncated: header declares 4 points, data holds 3"),
            "{e}"
        );
    }

    #[test]
    fn garbage_and_bad_headers_are_errors() {
        let dir = tempfile::tempdir().unwrap();
        let defaults = ReplayDefaults::default();
        let path = dir.path().join("garbage.pcd");
        let garbage: Vec<u8> = (0..5000u32)
            .map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8)
            .collect();
        std::fs::write(&path, &garbage).unwrap();
        let e = error_text(read_frame(&path, &defaults));
        assert!(
            e.starts_with(&format!("{}: bad header:", path.display())),
            "{e}"
        );

        std::fs::write(&path, "VERSION 0.7\nFIELDS x y z\nDATA ascii\n").unwrap();
        let e = error_text(read_frame(&path, &defaults));
        assert!(e.contains("bad header:"), "{e}");

        let compressed = ascii_pcd("x y z rgb", "4 4 4 4", "F F F F", (1, 1), 1, &[])
            .replace("DATA ascii", "DATA binary_compressed");
        std::fs::write(&path, compressed).unwrap();
        let e = error_text(read_frame(&path, &defaults));
        assert!(e.contains("binary_compressed is not supported"), "{e}");

        let e = error_text(read_frame(dir.path().join("missing.pcd"), &defaults));
        assert!(e.contains("missing.pcd: i/o error"), "{e}");
    }

    #[test]
    fn wrong_fields_and_dimensions_are_errors() {
        let dir = tempfile::tempdir().unwrap();
        let defaults = ReplayDefaults::default();
        let path = dir.path().join("f.pcd");
        let cases = [
            (
                ascii_pcd("x y z rgb", "1 4 4 4", "U F F F", (1, 1), 1, &["1 0 1 0"]),
                "field `x`: TYPE/SIZE U 1 not supported",
            ),
            (
                ascii_pcd("x y rgb", "4 4 4", "F F F", (1, 1), 1, &["1 0 0"]),
                "field `z`: missing",
            ),
            (
                ascii_pcd("x y z", "4 4 4", "F F F", (1, 1), 1, &["1 0 1"]),
                "field `rgb`: missing",
            ),
            (
                ascii_pcd(
                    "x y z rgb label",
                    "4 4 4 4 4",
                    "F F F F F",
                    (1, 1),
                    1,
                    &["0 0 1 0 1"],
                ),
                "field `label`: TYPE/SIZE F 4",
            ),
            (
                ascii_pcd(
                    "x y z rgb",
                    "4 4 4 4",
                    "F F F F",
                    (5000, 5000),
                    25_000_000,
                    &[],
                ),
                "absurd dimensions 5000 x 5000",
            ),
            (
                ascii_pcd("x y z rgb", "4 4 4 4", "F F F F", (0, 1), 0, &[]),
                "absurd dimensions 0 x 1",
            ),
            (
                ascii_pcd("x y z rgb", "4 4 4 4", "F F F F", (2, 2), 3, &[]),
                "header declares POINTS 3 but WIDTH x HEIGHT = 2 x 2",
            ),
            (
                ascii_pcd(
                    "x y z rgb label",
                    "4 4 4 4 4",
                    "F F F F I",
                    (1, 2),
                    2,
                    &["0 0 1 0 1", "0 0 1 0 -1"],
                ),
                "bad data at point 1: label -1 outside",
            ),
            (
                ascii_pcd(
                    "x y z rgb",
                    "4 4 4 4",
                    "F F F F",
                    (1, 2),
                    2,
                    &["0 0 1 0", "0 zero 1 0"],
                ),
                "bad data at point 1",
            ),
        ];
        for (text, want) in cases {
            std::fs::write(&path, &text).unwrap();
            let e = error_text(read_frame(&path, &defaults));
            assert!(e.starts_with(&path.display().to_string()), "{e}");
            assert!(e.contains(want), "want {want:?} in {e:?}");
        }
        let huge_count = ascii_pcd("x y z rgb", "4 4 4 4", "F F F F", (1, 1), 1, &["0 0 1 0"])
            .replace("COUNT 1 1 1 1", "COUNT 1 1 1 1000000000000");
        std::fs::write(&path, huge_count).unwrap();
        let e = error_text(read_frame(&path, &defaults));
        assert!(
            e.contains("field `rgb`: COUNT 1000000000000 (want 1)"),
            "{e}"
        );
        // A skipped field with an absurd COUNT: the record size is refused before reading.
        let huge_skipped = ascii_pcd(
            "x y z rgb pad",
            "4 4 4 4 8",
            "F F F F F",
            (1, 1),
            1,
            &["0 0 1 0 0"],
        )
        .replace("COUNT 1 1 1 1 1", "COUNT 1 1 1 1 4611686018427387904");
        std::fs::write(&path, huge_skipped).unwrap();
        let e = error_text(read_frame(&path, &defaults));
        assert!(e.contains("a point record would exceed 4096 bytes"), "{e}");
    }

    #[test]
    fn broken_or_mismatched_sidecar_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let defaults = ReplayDefaults::default();
        let path = dir.path().join("s.pcd");
        write_frame(&path, &meta(4, 3), &points(12), None).unwrap();
        let sidecar = sidecar_path(&path);
        let good = std::fs::read_to_string(&sidecar).unwrap();

        std::fs::write(&sidecar, &good[..good.len() / 2]).unwrap();
        let e = error_text(read_frame(&path, &defaults));
        assert!(e.contains("s.pcd.json: bad JSON"), "{e}");

        std::fs::write(&sidecar, good.replace("\"width\": 4", "\"width\": 5")).unwrap();
        let e = error_text(read_frame(&path, &defaults));
        assert!(
            e.contains("describes a 5 x 3 frame but the PCD is 4 x 3"),
            "{e}"
        );

        std::fs::write(&sidecar, good.replace("\"fx\": 525.5", "\"fx\": 0.0")).unwrap();
        let e = error_text(read_frame(&path, &defaults));
        assert!(
            e.contains("focal lengths must be finite and positive"),
            "{e}"
        );

        std::fs::remove_file(&sidecar).unwrap();
        let frame = read_frame(&path, &defaults).unwrap();
        assert_eq!(frame.meta_source, MetaSource::Defaults);
    }

    #[test]
    fn viewpoint_points_are_re_expressed_in_the_camera_frame() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("vp.pcd");
        // Sensor at (1, 2, 3) rotated 90 degrees about z: points_from_camera.
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let text = ascii_pcd(
            "x y z rgb",
            "4 4 4 4",
            "F F F U",
            (1, 2),
            2,
            &["1 2 4 0", "1 3 3 0"],
        )
        .replace(
            "VIEWPOINT 0 0 0 1 0 0 0",
            &format!("VIEWPOINT 1 2 3 {h} 0 0 {h}"),
        );
        std::fs::write(&path, text).unwrap();
        let frame = read_frame(&path, &ReplayDefaults::default()).unwrap();
        let close = |a: [f32; 3], b: [f32; 3]| (0..3).all(|k| (a[k] - b[k]).abs() < 1e-6);
        // Straight ahead of the sensor.
        assert!(
            close(frame.points[0].xyz(), [0.0, 0.0, 1.0]),
            "{:?}",
            frame.points[0]
        );
        // World +y is camera +x after a 90 degree yaw.
        assert!(
            close(frame.points[1].xyz(), [1.0, 0.0, 0.0]),
            "{:?}",
            frame.points[1]
        );
    }

    #[test]
    fn directory_replay_in_name_order() {
        let dir = tempfile::tempdir().unwrap();
        let e = ReplayDirectory::open(dir.path()).unwrap_err().to_string();
        assert_eq!(
            e,
            format!("{}: no *.pcd files in this directory", dir.path().display())
        );
        std::fs::write(dir.path().join("notes.txt"), "x").unwrap();
        assert!(ReplayDirectory::open(dir.path()).is_err());
        let e = ReplayDirectory::open(dir.path().join("nope"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("nope: i/o error"), "{e}");

        // Recorded with sidecars, out of order; one real-style frame without; one corrupt.
        for (index, frame_id) in [(2u64, 20u64), (0, 0), (1, 10)] {
            let mut m = meta(4, 3);
            m.frame_id = frame_id;
            write_frame(frame_path(dir.path(), index), &m, &points(12), None).unwrap();
        }
        std::fs::remove_file(sidecar_path(&frame_path(dir.path(), 1))).unwrap();
        std::fs::write(frame_path(dir.path(), 3), "not a pcd").unwrap();

        let replay = ReplayDirectory::open(dir.path()).unwrap();
        assert_eq!(replay.len(), 4);
        let defaults = ReplayDefaults::default();
        let frames: Vec<_> = replay.frames(&defaults).collect();
        assert_eq!(frames.len(), 4);
        let ids: Vec<_> = frames[..3]
            .iter()
            .map(|f| f.as_ref().unwrap().meta.frame_id)
            .collect();
        // Frame 1 has no sidecar: its id is its index in the directory.
        assert_eq!(ids, [0, 1, 20]);
        assert_eq!(
            frames[1].as_ref().unwrap().meta_source,
            MetaSource::Defaults
        );
        let e = frames[3].as_ref().unwrap_err().to_string();
        assert!(e.contains("000003.pcd: bad header"), "{e}");
    }
}
