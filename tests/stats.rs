//! `jumble stats` as a user runs it: the real binary on the fixture `rewards.jsonl` (four
//! methods, twelve scenes, lines interleaved), its JSON checked against the SciPy and
//! scikit-posthocs values that `tools/stats/fixtures/generate.py` computed for the same file.

use serde_json::Value;
use std::path::PathBuf;
use std::process::{Command, Output};

const REFERENCE: &str = include_str!("../tools/stats/fixtures/reference.json");

fn fixture() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tools/stats/fixtures/rewards.jsonl")
}

fn jumble_stats(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_jumble"))
        .arg("stats")
        .args(args)
        .output()
        .expect("run jumble stats")
}

/// Every number in `expected` equals the one at the same place in `ours`, to
/// `1e-6 · max(1, |expected|)`; strings and `null`s exactly. Keys only in `ours` (the extra
/// `median`, `method`) are not compared.
fn assert_matches(ours: &Value, expected: &Value, at: &str) {
    match expected {
        Value::Number(e) => {
            let e = e.as_f64().expect("f64");
            let o = ours
                .as_f64()
                .unwrap_or_else(|| panic!("{at}: {ours} is not a number"));
            assert!(
                (o - e).abs() <= 1e-6 * e.abs().max(1.0),
                "{at}: ours {o}, SciPy {e}"
            );
        }
        Value::Array(items) => {
            let ours = ours
                .as_array()
                .unwrap_or_else(|| panic!("{at}: not an array"));
            assert_eq!(ours.len(), items.len(), "{at}");
            for (i, (o, e)) in ours.iter().zip(items).enumerate() {
                assert_matches(o, e, &format!("{at}[{i}]"));
            }
        }
        Value::Object(fields) => {
            for (key, e) in fields {
                let o = ours.get(key).unwrap_or_else(|| panic!("{at}: no {key:?}"));
                assert_matches(o, e, &format!("{at}.{key}"));
            }
        }
        other => assert_eq!(ours, other, "{at}"),
    }
}

#[test]
fn the_binary_prints_scipys_numbers_for_the_fixture_file() {
    let reference: Value = serde_json::from_str(REFERENCE).expect("reference.json");
    let case = reference["cases"]
        .as_array()
        .expect("cases")
        .iter()
        .find(|c| c["name"] == "rewards.jsonl")
        .expect("the fixture file's case");
    let path = fixture();
    let out = jumble_stats(&[
        "--input",
        path.to_str().expect("utf-8"),
        "--json",
        "--paired",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let ours: Value = serde_json::from_slice(&out.stdout).expect("stdout is one JSON object");
    assert_matches(&ours, &case["analysis"], "analysis");
    assert_matches(&ours["paired"], &case["paired"], "paired");
    let methods: Vec<&str> = ours["methods"]
        .as_array()
        .expect("methods")
        .iter()
        .map(|m| m["method"].as_str().expect("name"))
        .collect();
    assert_eq!(
        methods,
        [
            "best-segmentation",
            "maximum-utility",
            "pomdp",
            "pomdp-hallucination"
        ],
        "order of first appearance"
    );
    assert_eq!(ours["conover"].as_array().expect("conover").len(), 6);
}

#[test]
fn a_non_numeric_reward_exits_2_naming_the_file_and_line() {
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("rewards.jsonl");
    std::fs::write(
        &path,
        "{\"method\": \"pomdp\", \"reward\": 3}\n{\"method\": \"maximum-utility\", \"reward\": \"3\"}\n",
    )
    .expect("write");
    let out = jumble_stats(&["--input", path.to_str().expect("utf-8"), "--json"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(out.stdout.is_empty());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains(&format!("{} line 2", path.display()))
            && stderr.contains("\"reward\" must be a number"),
        "{stderr}"
    );
}
