//! `jumble calibrate` as a user runs it on a real Kinect frame without calibration: the floor's
//! plane reported and written as the frame's sidecar, which replay then reads; bad input refused
//! with exit code 2.

mod common;

use common::real_frame;
use jumble_sensor::pcd::{MetaSource, ReplayDefaults, read_frame};
use serde_json::Value;
use std::process::{Command, Output};

fn jumble() -> Command {
    Command::new(env!("CARGO_BIN_EXE_jumble"))
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

fn calibrate(args: &[&std::ffi::OsStr]) -> Output {
    jumble()
        .arg("calibrate")
        .args(args)
        .output()
        .expect("jumble calibrate")
}

#[test]
fn the_floor_of_a_real_frame_becomes_its_sidecar() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let frame = tmp.path().join("kinect.pcd");
    std::fs::copy(real_frame(), &frame).expect("copy");
    let out = calibrate(&[frame.as_os_str(), "--json".as_ref()]);
    assert!(out.status.success(), "{}", stderr(&out));
    let report: Value = serde_json::from_slice(&out.stdout).expect("one JSON object");
    let share = report["plane"]["inlier_fraction"].as_f64().unwrap();
    let tilt = report["camera"]["tilt_deg"].as_f64().unwrap();
    let height = report["camera"]["height_m"].as_f64().unwrap();
    // The carpet covers most of the view of a Kinect looking down at it from under a metre.
    assert!(share > 0.5, "{report}");
    assert!((20.0..80.0).contains(&tilt), "{report}");
    assert!((0.4..1.2).contains(&height), "{report}");
    assert_eq!(report["table_z"], 0.0);
    assert_eq!(report["intrinsics_from"], "kinect_v1_defaults");

    // Replay reads the sidecar now, with the world calibrate reported.
    let replayed = read_frame(&frame, &ReplayDefaults::default()).expect("frame with sidecar");
    assert_eq!(replayed.meta_source, MetaSource::Sidecar);
    let reported: Vec<f32> = report["world_from_camera"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap() as f32)
        .collect();
    assert_eq!(replayed.header.world_from_camera.m[..], reported[..]);
    assert_eq!(replayed.header.workspace.max[2], 0.30);

    // A sidecar is not replaced unless asked; --force keeps its intrinsics and sets the height.
    let again = calibrate(&[frame.as_os_str()]);
    assert_eq!(again.status.code(), Some(2), "{}", stderr(&again));
    assert!(
        stderr(&again).contains("kinect.pcd.json: exists"),
        "{}",
        stderr(&again)
    );
    let forced = calibrate(&[
        frame.as_os_str(),
        "--force".as_ref(),
        "--height".as_ref(),
        "0.5".as_ref(),
    ]);
    assert!(forced.status.success(), "{}", stderr(&forced));
    let text = String::from_utf8_lossy(&forced.stdout);
    assert!(
        text.contains("camera: tilt") && text.contains("the existing sidecar's"),
        "{text}"
    );
    let replayed = read_frame(&frame, &ReplayDefaults::default()).expect("frame with sidecar");
    assert_eq!(replayed.header.workspace.max[2], 0.5);

    // A broken sidecar is refused, and replaced with --force.
    let sidecar = tmp.path().join("kinect.pcd.json");
    std::fs::write(&sidecar, "{ not json").unwrap();
    let broken = calibrate(&[
        frame.as_os_str(),
        "--out".as_ref(),
        tmp.path().join("x.json").as_os_str(),
    ]);
    assert_eq!(broken.status.code(), Some(2), "{}", stderr(&broken));
    assert!(
        stderr(&broken).contains("kinect.pcd.json: bad JSON"),
        "{}",
        stderr(&broken)
    );
    let replaced = calibrate(&[frame.as_os_str(), "--force".as_ref()]);
    assert!(replaced.status.success(), "{}", stderr(&replaced));
    assert!(
        stderr(&replaced).contains("ignored (--force)"),
        "{}",
        stderr(&replaced)
    );
    let replayed = read_frame(&frame, &ReplayDefaults::default()).expect("frame with sidecar");
    assert_eq!(replayed.meta_source, MetaSource::Sidecar);
}

#[test]
fn bad_files_and_flags_exit_2_naming_the_problem() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let junk = tmp.path().join("junk.pcd");
    std::fs::write(&junk, "not a point cloud").unwrap();
    let cut = tmp.path().join("cut.pcd");
    let bytes = std::fs::read(real_frame()).unwrap();
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let out_of = |name: &str| tmp.path().join(name).into_os_string();
    let cases: [(Vec<std::ffi::OsString>, &str); 4] = [
        (
            vec![junk.clone().into(), "--out".into(), out_of("a.json")],
            "junk.pcd: bad header",
        ),
        (
            vec![cut.clone().into(), "--out".into(), out_of("b.json")],
            "cut.pcd: bad header: DATA binary_compressed",
        ),
        (
            vec![tmp.path().join("missing.pcd").into()],
            "missing.pcd: i/o error",
        ),
        (
            vec![
                real_frame().into(),
                "--height".into(),
                "-1".into(),
                "--out".into(),
                out_of("c.json"),
            ],
            "--height: workspace_height must be a positive number of metres",
        ),
    ];
    for (args, want) in cases {
        let args: Vec<&std::ffi::OsStr> = args.iter().map(|a| a.as_os_str()).collect();
        let out = calibrate(&args);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {}", stderr(&out));
        assert!(
            stderr(&out).contains(want),
            "want {want:?} in {}",
            stderr(&out)
        );
    }
    // Nothing was written for the refused inputs.
    assert!(!tmp.path().join("a.json").exists() && !tmp.path().join("c.json").exists());
}
