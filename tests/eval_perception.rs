//! `jumble eval-perception` as a user runs it: the pairs' weight of the MCMC from the
//! deployment or the flag, said in the report; a weight out of range refused with exit code 2.

mod common;

use common::jumble;
use serde_json::Value;
use std::process::Output;

fn eval_perception(args: &[&str]) -> Output {
    jumble()
        .arg("eval-perception")
        .args(["--scenes", "2", "--task", "clearing", "--quiet"])
        .args(args)
        .output()
        .expect("jumble eval-perception")
}

fn report(out: &Output) -> Value {
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("one JSON object")
}

#[test]
fn the_pairs_weight_comes_from_the_deployment_or_the_flag_and_is_reported() {
    let kinect = concat!(env!("CARGO_MANIFEST_DIR"), "/configs/kinect-v1.toml");
    let profile = report(&eval_perception(&[
        "--deployment",
        kinect,
        "--model",
        "kinect",
        "--json",
    ]));
    assert_eq!(profile["indirect_pair_weight"], 0.0, "{profile}");
    let paper = report(&eval_perception(&[
        "--deployment",
        kinect,
        "--model",
        "kinect",
        "--indirect-pair-weight",
        "1",
        "--json",
    ]));
    assert_eq!(paper["indirect_pair_weight"], 1.0, "{paper}");
    // The same scenes and patches; only the MCMC's weighing differs.
    assert_eq!(profile["patches_per_frame"], paper["patches_per_frame"]);
    for r in [&profile, &paper] {
        let c = &r["compositions"];
        let (most_likely, truth) = (
            c["map_objects_mean"].as_f64().expect("objects"),
            c["true_objects_mean"].as_f64().expect("objects"),
        );
        assert!(most_likely >= 1.0 && truth >= 1.0, "{c}");
    }
    let text = eval_perception(&["--indirect-pair-weight", "0.25"]);
    let text = String::from_utf8_lossy(&text.stdout).into_owned();
    assert!(
        text.contains("cannot be directly connected: 0.25") && text.contains("in the most likely,"),
        "{text}"
    );
}

#[test]
fn a_pairs_weight_out_of_range_is_refused_naming_the_flag() {
    for bad in ["1.5", "-0.1", "NaN"] {
        let out = eval_perception(&[&format!("--indirect-pair-weight={bad}")]);
        assert_eq!(out.status.code(), Some(2), "{bad}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.contains("--indirect-pair-weight") && err.contains("[0, 1]"),
            "{bad}: {err}"
        );
    }
}
