//! Frames, headers and hand-written PCD text shared by the tests of the pcd modules.

use super::{PcdError, ReplayDefaults, ReplayedFrame, read_frame};
use jumble_types::messages::{CameraHeader, WIRE_VERSION};
use jumble_types::{Aabb, Intrinsics, PointXYZRGB, Pose};
use std::path::{Path, PathBuf};

/// A fresh temporary directory and the path `name` in it (the file is gone when the directory
/// is dropped).
pub fn temp_file(name: &str) -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join(name);
    (dir, path)
}

/// A calibrated header (a tilted camera, a known table) with non-trivial bits everywhere.
pub fn meta(width: u32, height: u32) -> CameraHeader {
    let c = 0.8f32.cos();
    let s = 0.8f32.sin();
    CameraHeader {
        version: WIRE_VERSION,
        width,
        height,
        has_labels: 0,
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
        _pad: 0,
    }
}

/// A deterministic frame with NaN holes and varied colours (alpha 255: not recorded).
pub fn points(n: usize) -> Vec<PointXYZRGB> {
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

pub fn assert_points_bit_equal(a: &[PointXYZRGB], b: &[PointXYZRGB]) {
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

pub fn assert_header_bit_equal(a: &CameraHeader, b: &CameraHeader) {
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

pub fn error_text(result: Result<ReplayedFrame, PcdError>) -> String {
    result.expect_err("must be rejected").to_string()
}

pub fn ascii_pcd(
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

/// Write `contents` as `path` and read it back with the default metadata: the error's text.
pub fn rejection(path: &Path, contents: impl AsRef<[u8]>) -> String {
    std::fs::write(path, contents).unwrap();
    error_text(read_frame(path, &ReplayDefaults::default()))
}
