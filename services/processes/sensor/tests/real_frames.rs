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
    // Cut in the header, in the sizes, in the stream, one byte short.
    for cut in [data - 5, data + 3, data + 8, data + 1000, bytes.len() / 2, bytes.len() - 1] {
        let e = read(&bytes[..cut]).expect_err("a truncated file must be refused");
        named(&e);
    }
    // The sizes in front of the stream: a compressed size beyond the file, a wrong uncompressed
    // size.
    for at in [data + 3, data + 6] {
        let mut damaged = bytes.clone();
        damaged[at] ^= 0x40;
        let e = read(&damaged).expect_err("a wrong size must be refused");
        assert!(named(&e).contains("DATA binary_compressed"), "{e}");
    }
    // Flipped bytes inside the LZF stream: either a stream error or (a literal byte changed)
    // a frame of the right size; never a panic.
    let mut refused = 0;
    for k in 1..40 {
        let mut damaged = bytes.clone();
        let at = data + 8 + k * (bytes.len() - data - 8) / 41;
        damaged[at] ^= 0xa5;
        match read(&damaged) {
            Ok(frame) => assert_eq!(frame.points.len(), 640 * 480),
            Err(e) => {
                named(&e);
                refused += 1;
            }
        }
    }
    // A changed control byte or back-reference derails the rest of the stream.
    assert!(refused > 0);
}
