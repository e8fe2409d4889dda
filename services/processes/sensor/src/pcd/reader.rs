//! Reading a PCD file: size limits, the header's checks, the data section (binary decoded
//! straight from the bytes, ascii through pcd-rs), the viewpoint, then the sidecar or the
//! defaults for the header.

use super::compressed::decompress_records;
use super::ply::decode_ply;
use super::records::{
    FieldLayout, RawPoint, field_bytes, field_offsets, layout_fields, raw_from_binary,
    raw_from_dyn, record_bytes,
};
use super::sidecar::read_sidecar;
use super::{MetaSource, PcdError, PcdProblem, ReplayDefaults, ReplayedFrame, check_dimensions};
use jumble_types::{InstanceLabel, PointXYZRGB, Pose};
use pcd_rs::{DataKind, DynReader, DynRecord, PcdMeta, Schema};
use std::path::Path;

/// Largest PCD file read (a 1280x1024 ascii cloud with a few extra fields is well below this);
/// guards against exhausting memory on a hostile or mistaken file.
pub const MAX_PCD_FILE_BYTES: u64 = 256 << 20;

/// The header must end (its `DATA` line) within this many bytes.
const MAX_HEADER_BYTES: usize = 64 << 10;

/// Read one frame, PCD or (by its `.ply` extension) PLY; see the module docs for what is
/// accepted. The header comes from the sidecar `path.json` when present, else from `defaults`
/// (frame id 0).
pub fn read_frame(
    path: impl AsRef<Path>,
    defaults: &ReplayDefaults,
) -> Result<ReplayedFrame, PcdError> {
    read(path.as_ref(), defaults, true)
}

/// [`read_frame`] that does not look at the sidecar: the header always comes from `defaults`
/// (for a tool that replaces a sidecar, a broken one included).
pub fn read_frame_without_sidecar(
    path: impl AsRef<Path>,
    defaults: &ReplayDefaults,
) -> Result<ReplayedFrame, PcdError> {
    read(path.as_ref(), defaults, false)
}

fn read(path: &Path, defaults: &ReplayDefaults, sidecar: bool) -> Result<ReplayedFrame, PcdError> {
    let error = |problem| PcdError::new(path, problem);
    let bytes = read_limited(path, MAX_PCD_FILE_BYTES).map_err(error)?;
    let is_ply = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("ply"));
    let cloud = if is_ply {
        decode_ply(&bytes)
    } else {
        decode_pcd(&bytes)
    }
    .map_err(error)?;
    let recorded = if sidecar {
        read_sidecar(path, cloud.width, cloud.height).map_err(error)?
    } else {
        None
    };
    let (mut header, meta_source, support) = match recorded {
        Some(header) => (header, MetaSource::Sidecar, None),
        None => defaults.header_of(&cloud.points, cloud.width, cloud.height),
    };
    // The PCD, not the sidecar, says whether there are labels.
    header.has_labels = u32::from(cloud.labels.is_some());
    Ok(ReplayedFrame {
        path: path.to_path_buf(),
        header,
        meta_source,
        points: cloud.points,
        labels: cloud.labels,
        support,
    })
}

/// The whole file, refused when larger than `max` bytes.
pub(super) fn read_limited(path: &Path, max: u64) -> Result<Vec<u8>, PcdProblem> {
    let bytes = std::fs::metadata(path).map_err(PcdProblem::Io)?.len();
    if bytes > max {
        return Err(PcdProblem::TooLarge { bytes, max });
    }
    std::fs::read(path).map_err(PcdProblem::Io)
}

/// The points of a file, camera-frame; [`read_frame`] adds the header (sidecar or defaults).
pub(super) struct DecodedCloud {
    pub(super) width: u32,
    pub(super) height: u32,
    pub(super) points: Vec<PointXYZRGB>,
    pub(super) labels: Option<Vec<InstanceLabel>>,
}

/// The cloud in a PCD file's bytes. The header is checked in full (format, dimensions, fields,
/// record size, enough binary data, viewpoint) before any point is decoded.
pub(super) fn decode_pcd(bytes: &[u8]) -> Result<DecodedCloud, PcdProblem> {
    let section = find_data_section(bytes)?;
    let compressed = section.kind == "binary_compressed";
    // pcd-rs does not know `binary_compressed`: its header is parsed as `DATA binary` (pcd-rs
    // reads records lazily, so the header alone suffices) and the data is decompressed here.
    let header_only;
    let reader = if compressed {
        header_only = [&bytes[..section.line_start], b"DATA binary\n"].concat();
        DynReader::from_bytes(&header_only)
    } else {
        DynReader::from_bytes(bytes)
    }
    .map_err(|e| PcdProblem::Header(e.to_string()))?;
    let meta = reader.meta().clone();
    let layout = check_header(&meta)?;
    let record_bytes = record_bytes(&meta.field_defs)?;
    let decompressed;
    let data = if compressed {
        let points = meta.num_points as usize;
        decompressed = decompress_records(
            &bytes[section.data_offset..],
            points,
            &field_bytes(&meta.field_defs),
        )?;
        &decompressed[..]
    } else {
        &bytes[section.data_offset..]
    };
    if meta.data == DataKind::Binary {
        let found = data.len() as u64 / record_bytes;
        if found < meta.num_points {
            return Err(PcdProblem::Truncated {
                declared: meta.num_points,
                found,
            });
        }
    }
    // Reserve for no more records than the data can hold (an ascii record is at least a digit
    // and a separator): a header that lies about its size must not reserve memory for it.
    let min_record_bytes = match meta.data {
        DataKind::Binary => record_bytes,
        DataKind::Ascii => 2,
    };
    let room = (data.len() as u64 / min_record_bytes).min(meta.num_points);
    let mut cloud = CloudBuilder::new(&meta, &layout, room as usize)?;
    match meta.data {
        DataKind::Binary => {
            decode_binary(data, &meta.field_defs, record_bytes, &layout, &mut cloud)?
        }
        DataKind::Ascii => decode_ascii(reader, &layout, &mut cloud)?,
    }
    // Both fit in u32: check_dimensions bounds them by MAX_CLOUD_POINTS.
    cloud.finish(meta.width as u32, meta.height as u32)
}

/// The header's dimensions and point count, and the fields jumble reads.
fn check_header(meta: &PcdMeta) -> Result<FieldLayout, PcdProblem> {
    check_dimensions(meta.width, meta.height)?;
    if meta.num_points != meta.width * meta.height {
        return Err(PcdProblem::PointCount {
            points: meta.num_points,
            width: meta.width,
            height: meta.height,
        });
    }
    layout_fields(&meta.field_defs)
}

/// The binary records (`record_bytes` each), decoded straight from the bytes: pcd-rs'
/// `DynRecord` allocates per field and point, which is several times slower on a full frame.
fn decode_binary(
    data: &[u8],
    schema: &Schema,
    record_bytes: u64,
    layout: &FieldLayout,
    cloud: &mut CloudBuilder,
) -> Result<(), PcdProblem> {
    let offsets = field_offsets(schema);
    let records = data.chunks_exact(record_bytes as usize);
    for (index, record) in records.take(cloud.capacity()).enumerate() {
        let index = index as u64;
        let raw =
            raw_from_binary(record, layout, &offsets, schema).ok_or_else(|| mismatch(index))?;
        cloud.push(index, raw)?;
    }
    Ok(())
}

/// The ascii records, through pcd-rs.
fn decode_ascii(
    records: impl Iterator<Item = pcd_rs::Result<DynRecord>>,
    layout: &FieldLayout,
    cloud: &mut CloudBuilder,
) -> Result<(), PcdProblem> {
    for (index, record) in records.take(cloud.capacity()).enumerate() {
        let index = index as u64;
        let record = match record {
            Ok(record) => record,
            // An empty line: the data ended early.
            Err(pcd_rs::Error::TextTokenMismatchError { found: 0, .. }) => {
                return Err(PcdProblem::Truncated {
                    declared: cloud.declared,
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
        let raw = raw_from_dyn(&record, layout).ok_or_else(|| mismatch(index))?;
        cloud.push(index, raw)?;
    }
    Ok(())
}

fn mismatch(index: u64) -> PcdProblem {
    PcdProblem::Data {
        index,
        reason: "record does not match the header".to_string(),
    }
}

/// The points (and labels) read so far, in the camera frame.
struct CloudBuilder {
    declared: u64,
    camera_from_points: Option<Pose>,
    points: Vec<PointXYZRGB>,
    labels: Option<Vec<InstanceLabel>>,
}

impl CloudBuilder {
    /// Room for `room` points (at most the header's, which check_dimensions bounds); the
    /// viewpoint is checked here.
    fn new(meta: &PcdMeta, layout: &FieldLayout, room: usize) -> Result<Self, PcdProblem> {
        let camera_from_points = camera_from_viewpoint(&meta.viewpoint)?;
        let n = room;
        Ok(CloudBuilder {
            declared: meta.num_points,
            camera_from_points,
            points: Vec::with_capacity(n),
            labels: layout.label.map(|_| Vec::with_capacity(n)),
        })
    }

    /// How many points the header declares.
    fn capacity(&self) -> usize {
        self.declared as usize
    }

    /// Add point `index`, re-expressed in the camera frame, its label range-checked.
    fn push(&mut self, index: u64, raw: RawPoint) -> Result<(), PcdProblem> {
        let xyz = match &self.camera_from_points {
            Some(camera_from_points) => camera_from_points.transform_point(raw.xyz),
            None => raw.xyz,
        };
        self.points.push(PointXYZRGB {
            x: xyz[0],
            y: xyz[1],
            z: xyz[2],
            rgba: raw.rgba,
        });
        if let (Some(labels), Some(label)) = (self.labels.as_mut(), raw.label) {
            let label = InstanceLabel::try_from(label).map_err(|_| PcdProblem::Data {
                index,
                reason: format!("label {label} outside 0..=65535"),
            })?;
            labels.push(label);
        }
        Ok(())
    }

    /// The cloud, unless the data held fewer points than declared.
    fn finish(self, width: u32, height: u32) -> Result<DecodedCloud, PcdProblem> {
        if (self.points.len() as u64) < self.declared {
            return Err(PcdProblem::Truncated {
                declared: self.declared,
                found: self.points.len() as u64,
            });
        }
        Ok(DecodedCloud {
            width,
            height,
            points: self.points,
            labels: self.labels,
        })
    }
}

/// Where the data section starts, and how it is stored.
struct DataSection {
    /// Byte offset of the `DATA` line.
    line_start: usize,
    /// Byte offset just after the `DATA` line.
    data_offset: usize,
    /// The `DATA` keyword: `ascii`, `binary` or `binary_compressed`.
    kind: String,
}

fn find_data_section(bytes: &[u8]) -> Result<DataSection, PcdProblem> {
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
            return Ok(DataSection {
                line_start: start,
                data_offset: end,
                kind: tokens.next().unwrap_or("").to_string(),
            });
        }
        start = end;
    }
    Err(PcdProblem::Header(format!(
        "no DATA line within the first {} bytes (not a PCD file?)",
        bytes.len().min(MAX_HEADER_BYTES)
    )))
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
    let at_origin = [vp.tx, vp.ty, vp.tz].iter().all(|v| v.abs() < 1e-9);
    let identity = at_origin && [x, y, z].iter().all(|v| v.abs() < 1e-9);
    // PCL's OpenNI grabbers stamp every cloud with the orientation (w 0, x 1, y 0, z 0), a half
    // turn about x, while their points are in the camera's optical frame (z forward, y down):
    // re-expressing them would put the whole scene behind the camera.
    let openni_grabber = at_origin && (x.abs() - 1.0).abs() < 1e-9;
    if identity || openni_grabber {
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

#[cfg(test)]
mod tests {
    use super::super::test_support::*;
    use super::super::{pack_rgb, write_frame};
    use super::*;
    use jumble_types::{Intrinsics, Pose};

    /// The bits of a PCL `rgb` float, written the way an ascii PCD holds it.
    fn ascii_rgb(r: u8, g: u8, b: u8) -> String {
        format!("{:e}", pack_rgb([r, g, b, 0]))
    }

    #[test]
    fn hand_written_ascii_is_read_with_defaults() {
        let (_dir, path) = temp_file("hand.pcd");
        // Extra fields (a padding `_` and a normal) are skipped; rgb as a float; F 8 z.
        let mut text = String::from(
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
             DATA ascii\n",
        );
        // x y z, then the padding, the colour and normal_z.
        let rows = [
            ("0.1 0.2 0.8", [255, 0, 0], 1),
            ("nan nan nan", [0, 0, 0], 1),
            ("-0.1 0.25 0.9", [1, 2, 3], 1),
            ("0 0 1", [0, 255, 0], 1),
            ("0.5 -0.5 1.5", [0, 0, 255], 1),
            ("1e-3 2e-3 0.75", [128, 64, 32], 0),
        ];
        for (xyz, [r, g, b], normal_z) in rows {
            text.push_str(&format!("{xyz} 7 {} {normal_z}\n", ascii_rgb(r, g, b)));
        }
        std::fs::write(&path, text).unwrap();
        let defaults = ReplayDefaults::default();
        let frame = read_frame(&path, &defaults).unwrap();
        assert_eq!(frame.meta_source, MetaSource::Defaults);
        assert_eq!((frame.header.width, frame.header.height), (3, 2));
        assert_eq!(frame.header.intrinsics, Intrinsics::KINECT_V1);
        assert_eq!(frame.header.world_from_camera, Pose::IDENTITY);
        assert!(frame.labels.is_none());
        assert_eq!(frame.points.len(), 6);
        assert_eq!(frame.points[0].xyz(), [0.1, 0.2, 0.8]);
        assert_eq!(frame.points[0].rgba, [255, 0, 0, 255]);
        assert!(!frame.points[1].is_valid());
        assert_eq!(frame.points[2].rgba, [1, 2, 3, 255]);
        assert_eq!(frame.points[5].rgba, [128, 64, 32, 255]);
        assert_eq!(frame.points[5].xyz(), [1e-3, 2e-3, 0.75]);
        // Default metadata is a valid camera header.
        frame.camera_header(1).validate(frame.points.len()).unwrap();
    }

    #[test]
    fn unorganized_cloud_is_read_but_not_organized() {
        let (_dir, path) = temp_file("scan.pcd");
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
        let e = frame.camera_frame().unwrap_err().to_string();
        assert!(e.contains("unorganized cloud (5 x 1)"), "{e}");
    }

    #[test]
    fn nan_only_frame_is_valid_data() {
        let (_dir, path) = temp_file("empty_view.pcd");
        let pts = vec![PointXYZRGB::INVALID; 6];
        write_frame(&path, &meta(3, 2), &pts, None).unwrap();
        let frame = read_frame(&path, &ReplayDefaults::default()).unwrap();
        assert!(frame.points.iter().all(|p| !p.is_valid()));
    }

    #[test]
    fn truncated_binary_names_file_and_counts() {
        let (_dir, path) = temp_file("0003.pcd");
        write_frame(&path, &meta(8, 6), &points(48), Some(&[1; 48])).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        // Records are 18 bytes (4 x f32 + u16): cut into the 11th record.
        let e = rejection(&path, &bytes[..bytes.len() - 48 * 18 + 10 * 18 + 7]);
        let want = format!(
            "{}: truncated: header declares 48 points, data holds 10",
            path.display()
        );
        assert_eq!(e, want);
    }

    #[test]
    fn truncated_ascii_is_reported() {
        let (_dir, path) = temp_file("short.pcd");
        let rows = ["0 0 1 0", "0 1 1 0", "1 0 1 0"];
        let text = ascii_pcd("x y z rgb", "4 4 4 4", "F F F U", (2, 2), 4, &rows);
        let e = rejection(&path, text);
        assert!(
            e.ends_with("truncated: header declares 4 points, data holds 3"),
            "{e}"
        );
    }

    #[test]
    fn garbage_and_bad_headers_are_errors() {
        let (dir, path) = temp_file("garbage.pcd");
        let defaults = ReplayDefaults::default();
        let garbage: Vec<u8> = (0..5000u32)
            .map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8)
            .collect();
        let e = rejection(&path, &garbage);
        assert!(
            e.starts_with(&format!("{}: bad header:", path.display())),
            "{e}"
        );

        let e = rejection(&path, "VERSION 0.7\nFIELDS x y z\nDATA ascii\n");
        assert!(e.contains("bad header:"), "{e}");

        let compressed = ascii_pcd("x y z rgb", "4 4 4 4", "F F F F", (1, 1), 1, &[])
            .replace("DATA ascii", "DATA binary_compressed");
        let e = rejection(&path, compressed);
        assert!(
            e.contains("bad header: DATA binary_compressed: 0 data bytes, fewer than the 8"),
            "{e}"
        );

        let e = error_text(read_frame(dir.path().join("missing.pcd"), &defaults));
        assert!(e.contains("missing.pcd: i/o error"), "{e}");
    }

    #[test]
    fn wrong_fields_and_dimensions_are_errors() {
        let (_dir, path) = temp_file("f.pcd");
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
            let e = rejection(&path, &text);
            assert!(e.starts_with(&path.display().to_string()), "{e}");
            assert!(e.contains(want), "want {want:?} in {e:?}");
        }
        let huge_count = ascii_pcd("x y z rgb", "4 4 4 4", "F F F F", (1, 1), 1, &["0 0 1 0"])
            .replace("COUNT 1 1 1 1", "COUNT 1 1 1 1000000000000");
        let e = rejection(&path, huge_count);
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
        let e = rejection(&path, huge_skipped);
        assert!(e.contains("a point record would exceed 4096 bytes"), "{e}");
    }

    #[test]
    fn the_openni_grabber_viewpoint_keeps_the_points_as_they_are() {
        let (_dir, path) = temp_file("openni.pcd");
        let text = ascii_pcd(
            "x y z rgb",
            "4 4 4 4",
            "F F F U",
            (1, 2),
            2,
            &["1 2 4 0", "0 -1 3 0"],
        )
        .replace("VIEWPOINT 0 0 0 1 0 0 0", "VIEWPOINT 0 0 0 0 1 0 0");
        std::fs::write(&path, text).unwrap();
        let frame = read_frame(&path, &ReplayDefaults::default()).unwrap();
        assert_eq!(frame.points[0].xyz(), [1.0, 2.0, 4.0]);
        assert_eq!(frame.points[1].xyz(), [0.0, -1.0, 3.0]);
    }

    #[test]
    fn viewpoint_points_are_re_expressed_in_the_camera_frame() {
        let (_dir, path) = temp_file("vp.pcd");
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
}
