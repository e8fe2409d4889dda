//! Writing a frame: the binary organized PCD (pcd-rs encodes it) and its sidecar.

use super::compressed::compress_records;
use super::sidecar::{encode_sidecar, sidecar_path};
use super::{PcdError, PcdProblem, check_calibration, check_dimensions, pack_rgb};
use jumble_types::fs::write_atomically;
use jumble_types::messages::CameraHeader;
use jumble_types::{InstanceLabel, PointXYZRGB};
use pcd_rs::{DataKind, PcdSerialize, WriterInit};
use std::io::Cursor;
use std::path::Path;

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

/// How a written PCD stores its points.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PcdData {
    /// `DATA binary`: fastest to read and write.
    Binary,
    /// `DATA binary_compressed` (LZF, column-major), as PCL's grabbers save: about a third of
    /// the size of a Kinect frame's binary file.
    BinaryCompressed,
}

/// Record one frame as `path` (binary organized PCD) plus its sidecar `path.json`.
///
/// `points` (and `labels`, when given) must hold `header.width * header.height` entries,
/// row-major. Without labels the `label` field is omitted (see the module docs). The header's
/// `version` and `has_labels` are not recorded: the file says what `labels` holds.
pub fn write_frame(
    path: impl AsRef<Path>,
    header: &CameraHeader,
    points: &[PointXYZRGB],
    labels: Option<&[InstanceLabel]>,
) -> Result<(), PcdError> {
    write_frame_as(path, header, points, labels, PcdData::Binary)
}

/// [`write_frame`] with the data section stored as `data` says.
pub fn write_frame_as(
    path: impl AsRef<Path>,
    header: &CameraHeader,
    points: &[PointXYZRGB],
    labels: Option<&[InstanceLabel]>,
    data: PcdData,
) -> Result<(), PcdError> {
    let path = path.as_ref();
    let invalid = |reason: String| PcdError::new(path, PcdProblem::InvalidFrame(reason));
    check_dimensions(header.width.into(), header.height.into())
        .map_err(|p| PcdError::new(path, p))?;
    check_lengths(header, points, labels).map_err(invalid)?;
    check_calibration(header).map_err(invalid)?;

    let mut encoded = encode_points(header, points, labels)
        .map_err(|e| invalid(format!("PCD encoding failed: {e}")))?;
    if data == PcdData::BinaryCompressed {
        encoded = compress_pcd(&encoded, points.len(), labels.is_some()).map_err(invalid)?;
    }
    let json = encode_sidecar(header, labels.is_some())
        .map_err(|e| invalid(format!("sidecar encoding failed: {e}")))?;
    let write = |path: &Path, bytes: &[u8]| {
        write_atomically(path, bytes).map_err(|e| PcdError::new(path, PcdProblem::Io(e)))
    };
    write(&sidecar_path(path), &json)?;
    write(path, &encoded)
}

/// `width * height` points and, when given, as many labels.
fn check_lengths(
    header: &CameraHeader,
    points: &[PointXYZRGB],
    labels: Option<&[InstanceLabel]>,
) -> Result<(), String> {
    let n = header.width as usize * header.height as usize;
    if points.len() != n {
        return Err(format!(
            "{} points for a {} x {} frame (want {n})",
            points.len(),
            header.width,
            header.height
        ));
    }
    if let Some(labels) = labels
        && labels.len() != n
    {
        return Err(format!("{} labels for {n} points", labels.len()));
    }
    Ok(())
}

/// The PCD file of the points (with a `label` field only when `labels` is given).
pub(super) fn encode_points(
    header: &CameraHeader,
    points: &[PointXYZRGB],
    labels: Option<&[InstanceLabel]>,
) -> Result<Vec<u8>, pcd_rs::Error> {
    match labels {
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
}

/// A `DATA binary` file of [`encode_points`] re-encoded as `DATA binary_compressed`.
pub(super) fn compress_pcd(
    binary: &[u8],
    points: usize,
    labelled: bool,
) -> Result<Vec<u8>, String> {
    const DATA_LINE: &[u8] = b"DATA binary\n";
    let at = binary
        .windows(DATA_LINE.len())
        .position(|w| w == DATA_LINE)
        .ok_or("the encoded PCD has no `DATA binary` line")?;
    let field_bytes: &[usize] = if labelled {
        &[4, 4, 4, 4, 2]
    } else {
        &[4, 4, 4, 4]
    };
    let data = compress_records(&binary[at + DATA_LINE.len()..], points, field_bytes)?;
    let mut out = binary[..at].to_vec();
    out.extend_from_slice(b"DATA binary_compressed\n");
    out.extend(data);
    Ok(out)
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

#[cfg(test)]
mod tests {
    use super::super::test_support::*;
    use super::super::{MetaSource, ReplayDefaults, frame_path, read_frame};
    use super::*;

    #[test]
    fn round_trip_is_bit_exact() {
        let (dir, path) = temp_file("000000.pcd");
        let m = meta(8, 6);
        let pts = points(48);
        let labels: Vec<u16> = (0..48).map(|i| (i % 4) as u16 * 1000).collect();
        write_frame(&path, &m, &pts, Some(&labels)).unwrap();

        let frame = read_frame(&path, &ReplayDefaults::default()).unwrap();
        assert_eq!(frame.meta_source, MetaSource::Sidecar);
        assert_header_bit_equal(&frame.header, &m);
        assert_points_bit_equal(&frame.points, &pts);
        assert_eq!(frame.labels.as_deref(), Some(&labels[..]));
        assert!(frame.is_organized());
        frame.require_organized().unwrap();
        let camera = frame.camera_frame().unwrap();
        assert_eq!((camera.width, camera.height, camera.table_z), (8, 6, 0.72));

        // Only the two final files remain: no temporary files left behind.
        let mut names: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect();
        names.sort();
        assert_eq!(names, ["000000.pcd", "000000.pcd.json"]);
    }

    #[test]
    fn compressed_round_trip_is_bit_exact_and_smaller() {
        let (dir, path) = temp_file("c.pcd");
        let m = meta(64, 48);
        let pts = points(64 * 48);
        let labels: Vec<u16> = (0..64 * 48).map(|i| (i / 100) as u16).collect();
        for labels in [Some(&labels[..]), None] {
            write_frame_as(&path, &m, &pts, labels, PcdData::BinaryCompressed).unwrap();
            let bytes = std::fs::read(&path).unwrap();
            assert!(
                String::from_utf8_lossy(&bytes[..300]).contains("DATA binary_compressed\n"),
                "{:?}",
                String::from_utf8_lossy(&bytes[..300])
            );
            let frame = read_frame(&path, &ReplayDefaults::default()).unwrap();
            assert_header_bit_equal(&frame.header, &m);
            assert_points_bit_equal(&frame.points, &pts);
            assert_eq!(frame.labels.as_deref(), labels);
            let plain = dir.path().join("plain.pcd");
            write_frame(&plain, &m, &pts, labels).unwrap();
            assert!(bytes.len() < std::fs::metadata(&plain).unwrap().len() as usize);
        }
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
        assert!(frame.header.table_z.is_nan());
        assert_points_bit_equal(&frame.points, &pts);
        let camera = frame.camera_header(5);
        camera.validate(frame.points.len()).unwrap();
    }

    #[test]
    fn overwriting_a_frame_replaces_it() {
        let (_dir, path) = temp_file("a.pcd");
        write_frame(&path, &meta(4, 3), &points(12), None).unwrap();
        let mut second = points(12);
        second[0].x = 9.5;
        write_frame(&path, &meta(4, 3), &second, None).unwrap();
        let frame = read_frame(&path, &ReplayDefaults::default()).unwrap();
        assert_eq!(frame.points[0].x, 9.5);
    }

    #[test]
    fn write_rejects_inconsistent_frames() {
        let (_dir, path) = temp_file("bad.pcd");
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
}
