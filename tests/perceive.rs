//! `jumble perceive` as a user runs it: frames recorded by a real `jumble run --record`, then the
//! perception and belief on those files, and bad input refused with exit code 2.

mod common;

use common::real_frame;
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

/// Width and height of a PNG (its IHDR chunk, right after the signature).
fn png_size(path: &Path) -> (u32, u32) {
    let b = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let be = |k: usize| u32::from_be_bytes([b[k], b[k + 1], b[k + 2], b[k + 3]]);
    assert!(b.len() >= 24 && &b[12..16] == b"IHDR", "{}", path.display());
    (be(16), be(20))
}

/// stdout of `--json`: one JSON object per line, nothing else.
fn json_lines(out: &Output) -> Vec<Value> {
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("not a JSON line {l:?}: {e}")))
        .collect()
}

fn count(v: &Value, key: &str) -> u64 {
    v[key]
        .as_u64()
        .unwrap_or_else(|| panic!("{key} is not a count: {v}"))
}

/// One frame's `--json` line: exactly the keys, each of its type; the plane a unit
/// normal with its inliers among the points, or null; the compositions sorted, probabilities in
/// (0, 1] summing to at most 1, each a partition of the frame's valid patch ids; every stage
/// timed. Returns the number of patches.
fn check_line(line: &Value, file: &Path) -> u64 {
    let keys: Vec<&str> = line
        .as_object()
        .expect("a JSON object")
        .keys()
        .map(String::as_str)
        .collect();
    let mut want = [
        "file",
        "points",
        "patches",
        "connections",
        "truncated",
        "plane",
        "compositions",
        "ms",
    ];
    want.sort_unstable();
    let mut got = keys.clone();
    got.sort_unstable();
    assert_eq!(got, want, "keys of {line}");
    assert_eq!(line["file"].as_str(), file.to_str(), "{line}");
    let points = count(line, "points");
    let patches = count(line, "patches");
    count(line, "connections");
    assert!(line["truncated"].is_boolean(), "{line}");
    assert!(points > 0 && patches <= points, "{line}");
    let plane = &line["plane"];
    if !plane.is_null() {
        let mut keys: Vec<&String> = plane.as_object().expect("plane").keys().collect();
        keys.sort_unstable();
        assert_eq!(keys, ["inliers", "normal", "offset"], "{plane}");
        let normal: Vec<f64> = plane["normal"]
            .as_array()
            .expect("normal")
            .iter()
            .map(|x| x.as_f64().expect("normal component"))
            .collect();
        assert_eq!(normal.len(), 3, "{plane}");
        let norm = normal.iter().map(|x| x * x).sum::<f64>().sqrt();
        assert!((norm - 1.0).abs() < 1e-4, "not a unit normal: {plane}");
        assert!(
            plane["offset"].as_f64().is_some_and(f64::is_finite),
            "{plane}"
        );
        assert!(count(plane, "inliers") <= points, "{plane}");
    }
    let compositions = line["compositions"].as_array().expect("compositions");
    assert!(
        (1..=5).contains(&compositions.len()) || (patches == 0 && compositions.len() <= 1),
        "{line}"
    );
    let probabilities: Vec<f64> = compositions
        .iter()
        .map(|c| c["probability"].as_f64().expect("probability"))
        .collect();
    assert!(
        probabilities.windows(2).all(|w| w[0] >= w[1]),
        "{probabilities:?}"
    );
    assert!(
        probabilities.iter().all(|p| *p > 0.0 && *p <= 1.0),
        "{probabilities:?}"
    );
    assert!(probabilities.iter().sum::<f64>() <= 1.0 + 1e-9);
    for c in compositions {
        let mut keys: Vec<&String> = c.as_object().expect("composition").keys().collect();
        keys.sort_unstable();
        assert_eq!(keys, ["hypotheses", "probability"], "{c}");
        let mut ids: Vec<u64> = c["hypotheses"]
            .as_array()
            .expect("hypotheses")
            .iter()
            .flat_map(|h| h.as_array().expect("a hypothesis").iter())
            .map(|id| id.as_u64().expect("a patch id"))
            .collect();
        ids.sort_unstable();
        assert_eq!(
            ids,
            (0..patches).collect::<Vec<_>>(),
            "not a partition of the patch ids: {c}"
        );
    }
    let ms = line["ms"].as_object().expect("ms");
    for stage in [
        "reading",
        "preprocessing",
        "normals",
        "segmentation",
        "patch_graph",
        "pair_probabilities",
        "belief",
        "total",
    ] {
        let t = ms.get(stage).and_then(Value::as_f64).expect(stage);
        assert!(t >= 0.0 && t.is_finite(), "{stage}: {t}");
    }
    assert_eq!(ms.len(), 8, "{line}");
    patches
}

/// The frame's output directory: the four pictures, and `perceive.json` holding its line (every
/// key with the same value) and the rest (calibration source, MCMC report, connections).
fn check_written(dir: &Path, line: &Value) -> Value {
    for picture in [
        "camera.png",
        "patches.png",
        "connections.png",
        "compositions.png",
    ] {
        assert!(is_png(&dir.join(picture)), "{picture} in {}", dir.display());
    }
    let written: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("perceive.json")).unwrap())
            .expect("perceive.json");
    for (key, value) in line.as_object().unwrap() {
        if key != "ms" {
            assert_eq!(&written[key], value, "{key} in perceive.json");
        }
    }
    assert!(written["mcmc"]["samples_drawn"].as_u64().is_some());
    let edges = written["edges"].as_array().expect("edges");
    let patches = count(line, "patches");
    assert_eq!(edges.len() as u64, count(line, "connections"));
    for e in edges {
        let (a, b) = (e["a"].as_u64().unwrap(), e["b"].as_u64().unwrap());
        assert!(a < b && b < patches, "edge {e} for {patches} patches");
        let p = e["p"].as_f64().expect("edge probability");
        assert!((0.0..=1.0).contains(&p));
        // The same probability in the rows of all pairs (rounded there to 4 decimals).
        let row = written["pair_probabilities"][a as usize]
            .as_array()
            .expect("a row");
        let q = row[(b - a - 1) as usize]
            .as_f64()
            .expect("a pair probability");
        assert!(
            (p - q).abs() <= 5e-5,
            "pair ({a}, {b}): {p} in edges, {q} in the rows"
        );
    }
    let rows = written["pair_probabilities"].as_array().expect("pair rows");
    assert_eq!(rows.len() as u64, patches);
    for (i, row) in rows.iter().enumerate() {
        assert_eq!(row.as_array().unwrap().len() as u64, patches - 1 - i as u64);
    }
    written
}

#[test]
fn perceive_prints_one_json_line_per_recorded_frame() {
    let files = recorded_frames();
    let tmp = tempfile::tempdir().expect("tempdir");
    let out_dir = tmp.path().join("p");
    let out = perceive(files, &out_dir, &["--json"]);
    assert!(out.status.success(), "perceive failed: {}", stderr(&out));
    let lines = json_lines(&out);
    assert_eq!(lines.len(), files.len(), "one line per frame");
    for (line, file) in lines.iter().zip(files) {
        let patches = check_line(line, file);
        assert!(patches > 0, "no patch on a recorded pile: {line}");
        // The simulated table is known, so it is the plane removed.
        assert!(!line["plane"].is_null(), "{line}");
        let stem = file.file_stem().unwrap();
        let written = check_written(&out_dir.join(stem), line);
        assert_eq!(written["calibration"], "sidecar");
        assert_eq!(written["plane_source"], "known");
    }

    // The readable table: a line per frame and the median line.
    let out = perceive(&files[..1], &tmp.path().join("t"), &[]);
    assert!(out.status.success(), "{}", stderr(&out));
    let table = String::from_utf8_lossy(&out.stdout);
    assert!(table.lines().any(|l| l.starts_with("median")), "{table}");
    assert!(serde_json::from_str::<Value>(&table).is_err(), "{table}");
}

#[test]
fn the_real_kinect_frame_has_its_floor_removed_and_patches_above_it() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let frame = real_frame();
    let out_dir = tmp.path().join("p");
    let out = perceive(std::slice::from_ref(&frame), &out_dir, &["--json"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let lines = json_lines(&out);
    assert_eq!(lines.len(), 1, "{lines:?}");
    let line = &lines[0];
    let patches = check_line(line, &frame);
    assert!(patches > 0, "{line}");
    let plane = &line["plane"];
    assert!(!plane.is_null(), "the floor was not found: {line}");
    // The floor is most of what the camera sees.
    assert!(
        count(plane, "inliers") * 2 > count(line, "points"),
        "{line}"
    );
    let dir = out_dir.join(frame.file_stem().unwrap());
    let written = check_written(&dir, line);
    assert_eq!(written["calibration"], "support_plane");
    // The plain camera image is the sensor's; the compositions' caption (a hundred objects
    // here) wraps to the three panels instead of widening the picture.
    assert_eq!(png_size(&dir.join("camera.png")), (640, 480));
    let (two_panels, _) = png_size(&dir.join("patches.png"));
    let (compositions, _) = png_size(&dir.join("compositions.png"));
    assert!(
        2 * compositions <= 3 * two_panels + 16,
        "{compositions} px wide"
    );
}

#[test]
fn the_kinect_config_joins_the_real_frames_slivers_and_a_model_of_another_segmentation_is_warned() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let frame = real_frame();
    let kinect = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/kinect-v1.toml");
    let run = |name: &str, extra: &[&str]| {
        let mut args = vec!["--json"];
        args.extend_from_slice(extra);
        let out = perceive(std::slice::from_ref(&frame), &tmp.path().join(name), &args);
        assert!(out.status.success(), "{}", stderr(&out));
        let lines = json_lines(&out);
        (count(&lines[0], "patches"), stderr(&out))
    };
    let (default, _) = run("default", &[]);
    let (joined, err) = run("kinect", &["--config", kinect]);
    assert!(
        joined > 0 && 2 * joined < default,
        "{joined} patches with the kinect config, {default} without"
    );
    assert!(!err.contains("warning"), "{err}");
    // Dropping the slivers that find no neighbour: fewer patches, the drop counted.
    let dropping = tmp.path().join("dropping.toml");
    let profile = std::fs::read_to_string(kinect).expect("the profile");
    // [sampler.segmentation] is the profile's last section.
    std::fs::write(
        &dropping,
        format!("{profile}\nthin_patch_fallback = \"drop\"\n"),
    )
    .expect("write");
    let (dropped, _) = run("dropping", &["--config", dropping.to_str().unwrap()]);
    let stem = frame.file_stem().unwrap();
    let written: Value = serde_json::from_str(
        &std::fs::read_to_string(tmp.path().join("dropping").join(stem).join("perceive.json"))
            .expect("perceive.json"),
    )
    .expect("json");
    let thin = count(&written["counts"], "dropped_thin_fragments");
    assert!(
        thin > 0 && dropped < joined,
        "{thin} dropped, {dropped} patches against {joined}"
    );
    // The kinect model with the default segmentation: the difference is named.
    let mismatched = tmp.path().join("mismatched.toml");
    std::fs::write(&mismatched, "[sampler]\npair_model = \"kinect\"\n").expect("write");
    let (_, err) = run("mismatched", &["--config", mismatched.to_str().unwrap()]);
    assert!(
        err.contains("warning") && err.contains("thin_patch_width = 0 (trained with 6)"),
        "{err}"
    );
}

/// The hypotheses of the most likely composition that hold a patch of the laptop or the box of
/// the shared real frame: patches whose centroid lies in front of the chair, the cardboard box
/// and the bins at the image's top and right border (world x < 0.45 m, y < 0.3 m in the world
/// of the frame's support plane, read off its patch table), and the patch count of each.
fn foreground_hypotheses(written: &Value) -> Vec<usize> {
    let centroids: Vec<[f64; 2]> = written["patch_table"]
        .as_array()
        .expect("a patch table")
        .iter()
        .map(|p| [0, 1].map(|k| p["centroid_m"][k].as_f64().expect("a centroid")))
        .collect();
    let in_front = |id: &Value| {
        let [x, y] = centroids[id.as_u64().expect("a patch id") as usize];
        x < 0.45 && y < 0.3
    };
    written["compositions"][0]["hypotheses"]
        .as_array()
        .expect("hypotheses")
        .iter()
        .map(|h| h.as_array().expect("a hypothesis"))
        .filter(|h| h.iter().any(in_front))
        .map(Vec::len)
        .collect()
}

#[test]
fn the_kinect_profile_sees_the_real_laptop_and_box_as_an_object_each() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let frame = real_frame();
    let kinect = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/kinect-v1.toml");
    let profile = std::fs::read_to_string(kinect).expect("the profile");
    assert!(
        profile.contains("\nindirect_pair_weight = 0.0\n"),
        "{profile}"
    );
    let paper = tmp.path().join("paper.toml");
    let paper_profile = profile.replace(
        "\nindirect_pair_weight = 0.0\n",
        "\nindirect_pair_weight = 1.0\n",
    );
    std::fs::write(&paper, paper_profile).expect("write");
    let foreground = |name: &str, config: &str| {
        let dir = tmp.path().join(name);
        let out = perceive(std::slice::from_ref(&frame), &dir, &["--config", config]);
        assert!(out.status.success(), "{}", stderr(&out));
        let stem = frame.file_stem().expect("a file name");
        let written: Value = serde_json::from_str(
            &std::fs::read_to_string(dir.join(stem).join("perceive.json")).expect("perceive.json"),
        )
        .expect("json");
        foreground_hypotheses(&written)
    };
    // The laptop (its lid, chamfer, logo and sides) and the box (top and sides) are an object
    // each, with at most a sliver between them of its own.
    let joined = foreground("kinect", kinect);
    let large = joined.iter().filter(|&&patches| patches >= 5).count();
    assert!(
        large == 2 && joined.len() <= 4,
        "patches of each foreground hypothesis: {joined:?}"
    );
    // The paper's product over all pairs keeps both in pieces.
    let apart = foreground("paper", paper.to_str().expect("utf-8"));
    assert!(
        apart.len() >= 6,
        "patches of each foreground hypothesis: {apart:?}"
    );
}

#[test]
fn a_frame_without_its_sidecar_gets_the_world_of_its_table_and_says_so() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let bare = tmp.path().join("bare.pcd");
    std::fs::copy(&recorded_frames()[0], &bare).expect("copy");
    let out_dir = tmp.path().join("p");
    let out = perceive(std::slice::from_ref(&bare), &out_dir, &["--json"]);
    assert!(out.status.success(), "{}", stderr(&out));
    let err = stderr(&out);
    assert!(
        err.contains("bare.pcd") && err.contains("support plane found by RANSAC"),
        "{err}"
    );
    let lines = json_lines(&out);
    check_line(&lines[0], &bare);
    let written = check_written(&out_dir.join("bare"), &lines[0]);
    assert_eq!(written["calibration"], "support_plane");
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
