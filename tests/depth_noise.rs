//! `jumble depth-noise` as a user runs it: a real Kinect frame shows its quantized depth, the
//! default simulated camera does not, the Kinect model of the simulated camera does; the real
//! frame's depth spills past object outlines along the rows, the simulated camera's does when
//! told to; bad input is refused with exit code 2.

mod common;

use common::real_frame;
use serde_json::Value;
use std::path::Path;
use std::process::{Command, Output};

fn jumble() -> Command {
    Command::new(env!("CARGO_BIN_EXE_jumble"))
}

fn depth_noise(args: &[&std::ffi::OsStr]) -> Output {
    jumble()
        .arg("depth-noise")
        .args(args)
        .output()
        .expect("jumble depth-noise")
}

/// The `noise` object of each JSON line.
fn measured(out: &Output) -> Vec<Value> {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| {
            serde_json::from_str::<Value>(l).expect("one JSON object per line")["noise"].clone()
        })
        .collect()
}

/// The half-way offsets of the colour from the depth outline (rows, columns) of each line.
fn edge_offsets(out: &Output) -> Vec<(f64, f64)> {
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| {
            let line: Value = serde_json::from_str(l).expect("one JSON object per line");
            let half = &line["edge_colour"]["half_way_px"];
            let px = |k: usize| half[k].as_f64().unwrap_or_else(|| panic!("{line}"));
            (px(0), px(1))
        })
        .collect()
}

#[test]
fn the_real_kinect_spills_depth_along_its_rows_and_the_simulated_camera_only_when_told() {
    let dir = tempfile::tempdir().expect("tempdir");
    let spill = dir.path().join("spill.toml");
    std::fs::write(&spill, "[sim.noise]\ndepth_spill_px = 2\n").expect("config");
    let real = real_frame();
    let args = [
        real.as_os_str(),
        "--simulated".as_ref(),
        "1".as_ref(),
        "--json".as_ref(),
    ];
    let out = depth_noise(&args);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let offsets = edge_offsets(&out);
    let ((real_rows, real_columns), (sim_rows, sim_columns)) = (offsets[0], offsets[1]);
    assert!(real_rows - real_columns > 1.0, "{offsets:?}");
    assert!((sim_rows - sim_columns).abs() < 0.5, "{offsets:?}");
    let out = depth_noise(&[
        "--simulated".as_ref(),
        "1".as_ref(),
        "--config".as_ref(),
        spill.as_os_str(),
        "--json".as_ref(),
    ]);
    let (rows, columns) = edge_offsets(&out)[0];
    assert!(rows - columns > 1.0, "{rows} {columns}");
}

fn share(noise: &Value, key: &str) -> f64 {
    noise[key]
        .as_f64()
        .unwrap_or_else(|| panic!("{key} in {noise}"))
}

#[test]
fn the_real_kinect_quantizes_depth_and_the_default_simulated_camera_does_not() {
    let real = real_frame();
    let out = depth_noise(&[
        real.as_os_str(),
        "--simulated".as_ref(),
        "1".as_ref(),
        "--json".as_ref(),
    ]);
    let rows = measured(&out);
    assert_eq!(rows.len(), 2);
    let (real, sim) = (&rows[0], &rows[1]);
    assert!(
        real["plane_pairs"].as_u64().unwrap_or(0) > 100_000,
        "{real}"
    );
    assert!(share(real, "equal_depth_share") > 0.5, "{real}");
    assert!(share(real, "whole_mm_share") > 0.99, "{real}");
    assert!(share(sim, "equal_depth_share") < 0.05, "{sim}");
    assert!(share(sim, "whole_mm_share") < 0.05, "{sim}");
    let bins = real["step_histogram"].as_array().expect("histogram");
    let total: f64 = bins.iter().filter_map(Value::as_f64).sum();
    assert!((total - 1.0).abs() < 1e-9, "{bins:?}");
}

#[test]
fn the_kinect_model_gives_the_simulated_camera_equal_depths_in_whole_millimetres() {
    let dir = tempfile::tempdir().expect("tempdir");
    let cfg = dir.path().join("kinect.toml");
    std::fs::write(
        &cfg,
        "[sim.noise]\ndepth_sigma_a = 0.0\ndepth_sigma_b = 0.0\ndisparity_quantum = 0.00287\n\
         disparity_sigma = 0.0011\ndepth_unit = 0.001\n",
    )
    .expect("config");
    let out = depth_noise(&[
        "--simulated".as_ref(),
        "1".as_ref(),
        "--config".as_ref(),
        cfg.as_os_str(),
        "--json".as_ref(),
    ]);
    let rows = measured(&out);
    assert_eq!(rows.len(), 1);
    assert!(share(&rows[0], "equal_depth_share") > 0.3, "{}", rows[0]);
    assert!(share(&rows[0], "whole_mm_share") > 0.99, "{}", rows[0]);
}

#[test]
fn nothing_to_measure_or_a_missing_file_is_a_clear_error() {
    let out = depth_noise(&[]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("nothing to measure"));
    let missing = Path::new("/nonexistent/frame.pcd");
    let out = depth_noise(&[missing.as_os_str()]);
    assert_eq!(out.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("/nonexistent/frame.pcd"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}
