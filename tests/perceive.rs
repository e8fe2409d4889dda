//! `jumble perceive` as a user runs it: frames recorded by a real `jumble run --record`, then the
//! perception and belief on those files, and bad input refused with exit code 2.

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

fn jumble() -> Command {
    Command::new(env!("CARGO_BIN_EXE_jumble"))
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// The PCD files of one short recorded episode, made once for all tests of this file (in
/// cargo's scratch directory for integration tests, replaced on every run): a deployment name
/// of its own (the launcher adds its pid), one move per episode.
fn recorded_frames() -> &'static [PathBuf] {
    static FRAMES: OnceLock<Vec<PathBuf>> = OnceLock::new();
    FRAMES.get_or_init(|| {
        let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("perceive-recording");
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("scratch directory");
        let cfg = dir.join("short.toml");
        std::fs::write(
            &cfg,
            "[deployment]\nname = \"perceive-test\"\n\n[sim.episode]\nclearing_max_moves = 1\n",
        )
        .expect("config");
        let rec = dir.join("rec");
        let out = jumble()
            .args([
                "run",
                "--perception",
                "oracle",
                "--episodes",
                "1",
                "--seed",
                "2",
            ])
            .arg("--config")
            .arg(&cfg)
            .arg("--no-frames")
            .arg("--record")
            .arg(&rec)
            .arg("--out")
            .arg(dir.join("run"))
            .output()
            .expect("jumble run");
        assert!(
            out.status.success(),
            "recording run failed: {}",
            stderr(&out)
        );
        let mut files: Vec<PathBuf> = std::fs::read_dir(&rec)
            .expect("recording directory")
            .flatten()
            .map(|e| e.path())
            .filter(|p| p.extension().is_some_and(|x| x == "pcd"))
            .collect();
        files.sort();
        assert!(!files.is_empty(), "the run recorded no frame");
        files.truncate(2);
        files
    })
}

fn perceive(files: &[PathBuf], out: &Path, extra: &[&str]) -> Output {
    jumble()
        .arg("perceive")
        .args(files)
        .arg("--out")
        .arg(out)
        .args(extra)
        .output()
        .expect("jumble perceive")
}

fn is_png(path: &Path) -> bool {
    std::fs::read(path).is_ok_and(|b| b.starts_with(b"\x89PNG\r\n\x1a\n"))
}

/// One frame's summary: counts consistent, compositions sorted probabilities summing to at
/// most 1 whose objects partition exactly the frame's patches, every stage timed.
fn check_frame(frame: &Value) {
    let counts = &frame["counts"];
    let patches = counts["patches"].as_u64().expect("patches");
    assert!(patches > 0, "no patch on a recorded pile: {frame}");
    assert!(counts["patch_points"].as_u64() <= counts["points"].as_u64());
    assert!(counts["patch_points"].as_u64().unwrap() >= patches);
    let edges = frame["edges"].as_array().expect("edges");
    assert_eq!(edges.len() as u64, counts["edges"].as_u64().unwrap());
    for e in edges {
        let (a, b) = (e["a"].as_u64().unwrap(), e["b"].as_u64().unwrap());
        assert!(a < b && b < patches, "edge {e} for {patches} patches");
        let p = e["p"].as_f64().expect("edge probability");
        assert!((0.0..=1.0).contains(&p));
    }
    let compositions = frame["compositions"].as_array().expect("compositions");
    assert!((1..=5).contains(&compositions.len()));
    let probabilities: Vec<f64> = compositions
        .iter()
        .map(|c| c["probability"].as_f64().unwrap())
        .collect();
    assert!(
        probabilities.windows(2).all(|w| w[0] >= w[1]),
        "{probabilities:?}"
    );
    assert!(probabilities.iter().all(|p| (0.0..=1.0).contains(p)));
    assert!(probabilities.iter().sum::<f64>() <= 1.0 + 1e-9);
    for c in compositions {
        let mut ids: Vec<u64> = c["objects"]
            .as_array()
            .unwrap()
            .iter()
            .flat_map(|o| o.as_array().unwrap().iter().map(|id| id.as_u64().unwrap()))
            .collect();
        ids.sort_unstable();
        assert_eq!(
            ids,
            (0..patches).collect::<Vec<_>>(),
            "not a partition: {c}"
        );
    }
    for stage in [
        "reading",
        "preprocessing",
        "segmentation",
        "pair_probabilities",
        "belief",
    ] {
        let ms = frame["stage_ms"][stage].as_f64().expect(stage);
        assert!(ms >= 0.0 && ms.is_finite());
    }
    let dir = Path::new(frame["out"].as_str().unwrap());
    for picture in ["patches.png", "connections.png", "compositions.png"] {
        assert!(is_png(&dir.join(picture)), "{picture} in {}", dir.display());
    }
    let written: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("perceive.json")).unwrap())
            .expect("perceive.json");
    assert_eq!(written["compositions"], frame["compositions"]);
    assert_eq!(written["counts"], frame["counts"]);
}

#[test]
fn perceive_shows_the_belief_of_recorded_frames() {
    let files = recorded_frames();
    let tmp = tempfile::tempdir().expect("tempdir");
    let out = perceive(files, &tmp.path().join("p"), &["--json"]);
    assert!(out.status.success(), "perceive failed: {}", stderr(&out));
    let summary: Value = serde_json::from_slice(&out.stdout).expect("--json prints JSON");
    let frames = summary["frames"].as_array().expect("frames");
    assert_eq!(frames.len(), files.len());
    for (frame, file) in frames.iter().zip(files) {
        assert_eq!(frame["calibration"], "sidecar");
        let stem = file.file_stem().unwrap();
        assert!(
            frame["out"]
                .as_str()
                .unwrap()
                .ends_with(&*stem.to_string_lossy())
        );
        check_frame(frame);
    }
    assert!(summary["median_ms"]["belief"].as_f64().is_some());

    // The readable table: a line per frame and the median line.
    let out = perceive(&files[..1], &tmp.path().join("t"), &[]);
    assert!(out.status.success(), "{}", stderr(&out));
    let table = String::from_utf8_lossy(&out.stdout);
    assert!(table.lines().any(|l| l.starts_with("median")), "{table}");
}

#[test]
fn a_frame_without_its_sidecar_gets_the_world_of_its_table_and_says_so() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let bare = tmp.path().join("bare.pcd");
    std::fs::copy(&recorded_frames()[0], &bare).expect("copy");
    let out = perceive(&[bare], &tmp.path().join("p"), &["--json"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let err = stderr(&out);
    assert!(
        err.contains("bare.pcd") && err.contains("support plane found by RANSAC"),
        "{err}"
    );
    let summary: Value = serde_json::from_slice(&out.stdout).expect("JSON");
    assert_eq!(summary["frames"][0]["calibration"], "support_plane");
}

#[test]
fn bad_input_exits_2_naming_the_file() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let good = recorded_frames()[0].clone();
    let junk = tmp.path().join("junk.pcd");
    std::fs::write(&junk, "not a point cloud").unwrap();
    let line = tmp.path().join("line.pcd");
    std::fs::write(
        &line,
        "VERSION 0.7\nFIELDS x y z rgb\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\nWIDTH 2\n\
         HEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 2\nDATA ascii\n0 0 1 0\n0 0 1 0\n",
    )
    .unwrap();
    let small = tmp.path().join("small.pcd");
    std::fs::write(
        &small,
        "VERSION 0.7\nFIELDS x y z rgb\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\nWIDTH 2\n\
         HEIGHT 2\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 4\nDATA ascii\n0 0 1 0\n0 0 1 0\n0 0 1 0\n0 0 1 0\n",
    )
    .unwrap();
    // Beyond the `camera/points` caps: refused from the header, before any data is read.
    let huge = tmp.path().join("huge.pcd");
    std::fs::write(
        &huge,
        "VERSION 0.7\nFIELDS x y z rgb\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\nWIDTH 4000\n\
         HEIGHT 3000\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 12000000\nDATA ascii\n",
    )
    .unwrap();
    let cases: [(Vec<PathBuf>, &str); 6] = [
        (vec![tmp.path().join("missing.pcd")], "missing.pcd"),
        (vec![huge], "huge.pcd: absurd dimensions 4000 x 3000"),
        (vec![junk.clone()], "junk.pcd: bad header"),
        (vec![line], "unorganized cloud"),
        (vec![small], "without its calibration sidecar"),
        (vec![good.clone(), junk], "frame 2 of 2"),
    ];
    for (files, want) in cases {
        let out = perceive(&files, &tmp.path().join("p"), &[]);
        let err = stderr(&out);
        assert_eq!(out.status.code(), Some(2), "{files:?}: {err}");
        assert!(err.contains(want), "want {want:?} in {err:?}");
    }
    let out = perceive(&[good.clone(), good], &tmp.path().join("p"), &[]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("stem"), "{}", stderr(&out));
}
