//! A real Kinect frame as PCL's grabber saved it (`tests/data/real/`, see its README): it
//! decodes, and damaged copies of it are clear errors, never a panic.

use jumble_sensor::pcd::{MetaSource, ReplayDefaults, read_frame};
use std::path::PathBuf;

fn real_frame() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/real/frame_20121214T142255.814212.pcd")
}

#[test]
fn the_real_compressed_frame_decodes() {
    let frame = read_frame(real_frame(), &ReplayDefaults::fixed()).unwrap();
    assert_eq!((frame.header.width, frame.header.height), (640, 480));
    assert_eq!(frame.points.len(), 640 * 480);
    assert_eq!(frame.meta_source, MetaSource::Defaults);
    assert!(frame.labels.is_none());
    let valid: Vec<_> = frame.points.iter().filter(|p| p.is_valid()).collect();
    // 271575 of 307200 returns (88 %), 0.67 m to 1.71 m away: a floor scene seen from above.
    assert_eq!(valid.len(), 271_575);
    assert!(valid.iter().all(|p| (0.6..1.8).contains(&p.z)));
    let coloured = valid.iter().filter(|p| p.rgba[..3] != [0, 0, 0]).count();
    assert!(coloured > valid.len() * 99 / 100, "{coloured}");
    // `rgba` keeps the recorded alpha (PCL writes 255).
    assert!(valid.iter().all(|p| p.rgba[3] == 255));
    frame.camera_frame().unwrap();
}

#[test]
fn truncated_or_corrupted_compressed_frames_are_errors_naming_the_file() {
    let bytes = std::fs::read(real_frame()).unwrap();
    let data_line = b"DATA binary_compressed\n";
    let data = bytes
        .windows(data_line.len())
        .position(|w| w == data_line)
        .unwrap()
        + data_line.len();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("damaged.pcd");
    let read = |contents: &[u8]| {
        std::fs::write(&path, contents).unwrap();
        read_frame(&path, &ReplayDefaults::fixed())
    };
    let named = |e: &dyn std::fmt::Display| {
        let e = e.to_string();
        assert!(e.starts_with(&path.display().to_string()), "{e}");
        e
    };
    let refused = |contents: &[u8], what: &str| match read(contents) {
        Ok(_) => panic!("{what} must be refused"),
        Err(e) => named(&e),
    };
    // PCL pads the file after the stream (3901 bytes here): cut in the stream itself.
    let compressed = u32::from_le_bytes(bytes[data..data + 4].try_into().unwrap()) as usize;
    let stream_end = data + 8 + compressed;
    assert!(stream_end <= bytes.len());
    // Cut in the header, in the sizes, in the stream, one byte short.
    for cut in [
        data - 5,
        data + 3,
        data + 8,
        data + 1000,
        stream_end / 2,
        stream_end - 1,
    ] {
        refused(&bytes[..cut], &format!("a file cut at byte {cut}"));
    }
    // The sizes in front of the stream: a compressed size beyond the file, a wrong uncompressed
    // size.
    for at in [data + 3, data + 6] {
        let mut damaged = bytes.clone();
        damaged[at] ^= 0x40;
        let e = refused(&damaged, &format!("a size with byte {at} flipped"));
        assert!(e.contains("DATA binary_compressed"), "{e}");
    }
    // Flipped bytes inside the LZF stream: either a stream error or (a literal byte changed)
    // a frame of the right size; never a panic.
    let mut stream_errors = 0;
    for k in 1..40 {
        let mut damaged = bytes.clone();
        let at = data + 8 + k * compressed / 41;
        damaged[at] ^= 0xa5;
        match read(&damaged) {
            Ok(frame) => assert_eq!(frame.points.len(), 640 * 480),
            Err(e) => {
                named(&e);
                stream_errors += 1;
            }
        }
    }
    // A changed control byte or back-reference derails the rest of the stream.
    assert!(stream_errors > 0);
}

#[test]
fn without_a_sidecar_the_real_frame_gets_the_world_of_its_floor() {
    let frame = read_frame(real_frame(), &ReplayDefaults::default()).unwrap();
    assert_eq!(frame.meta_source, MetaSource::SupportPlane);
    let support = frame.support.expect("the floor");
    let plane = support.plane;
    eprintln!(
        "floor: normal {:?} offset {:.3} m, inliers {} of {} ({:.1} %), camera tilt {:.1} deg",
        plane.normal,
        plane.offset,
        plane.inliers,
        plane.valid_points,
        100.0 * plane.inlier_fraction(),
        plane.camera_tilt_deg()
    );
    // The carpet fills most of the view; a Kinect looking down at a floor from about a metre.
    assert!(plane.inlier_fraction() > 0.5, "{plane:?}");
    assert!((20.0..80.0).contains(&plane.camera_tilt_deg()), "{plane:?}");
    assert!((0.5..1.5).contains(&plane.offset), "{plane:?}");
    // The header is the plane's world, and a valid camera/points header.
    assert_eq!(frame.header.world_from_camera, support.world_from_camera);
    assert_eq!(frame.header.table_z, 0.0);
    frame.camera_header(1).validate(frame.points.len()).unwrap();
    // The laptop and the box stand above the floor, inside the workspace.
    let camera = frame.camera_frame().unwrap();
    let above = frame
        .points
        .iter()
        .filter(|p| p.is_valid())
        .map(|p| camera.world_from_camera.transform_point(p.xyz()))
        .filter(|w| camera.workspace.contains(*w) && w[2] > 0.05)
        .count();
    assert!(above > 5000, "{above} points above the floor");
}
