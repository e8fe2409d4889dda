//! Fuzzing of what `jumble experiment report` reads (proptest; `JUMBLE_FUZZ_CASES` raises the
//! case counts, see the README's "Fuzzing"): an experiment directory's `manifest.json` and
//! `results.jsonl`, valid ones with values replaced, keys deleted or added, lines cut or
//! repeated, and `--shard` texts. The property: reading never panics and a refusal is bad
//! input; what is read can be reported (statistics, JSON, Markdown, plots) without a panic.

use super::plan::{MANIFEST_FORMAT, MANIFEST_VERSION, Manifest, Pinned, Shard, sha256_hex};
use super::report::{Merged, Report};
use super::results::ResultLine;
use super::results::tests::line;
use crate::error::Exit;
use crate::fuzz::{edit_json, edits, fuzz_config};
use proptest::prelude::*;
use std::collections::BTreeMap;
use std::path::Path;

fn manifest(shard: Shard) -> Manifest {
    Manifest {
        format: MANIFEST_FORMAT.into(),
        version: MANIFEST_VERSION,
        command: vec!["jumble".into(), "experiment".into()],
        task: "clearing".into(),
        perception: "learned".into(),
        world: "physics".into(),
        methods: vec!["pomdp".into(), "best-segmentation".into()],
        scenes: 4,
        seed: 3,
        shard,
        config: Pinned {
            path: "config.toml".into(),
            sha256: sha256_hex(b"a"),
        },
        models: BTreeMap::new(),
        git_revision: "abc".into(),
    }
}

/// Results of `scenes` scenes for both methods, with step timings and outcomes.
fn lines(scenes: u32, shard: Shard) -> Vec<ResultLine> {
    let mut out = Vec::new();
    for scene in (0..scenes).filter(|s| shard.plays(*s)) {
        for (k, method) in ["pomdp", "best-segmentation"].into_iter().enumerate() {
            let mut l = line(scene, method, f64::from(scene % 3) - k as f64 * 0.5);
            l.revealed_red = Some(scene % 2);
            l.liftable_at_stop = Some(1);
            l.deadline_misses.insert("planner.total".into(), 1);
            l.steps = vec![BTreeMap::from([
                ("sampler.total".to_string(), 40.0 + f64::from(scene)),
                ("planner.total".to_string(), 20.0),
            ])];
            l.steps_grasp_to_grasp_ms = vec![Some(900.0)];
            out.push(l);
        }
    }
    out
}

/// One experiment directory: the manifest and the results, as JSON values to mutate.
fn directory(shard: Shard) -> serde_json::Value {
    serde_json::json!({
        "manifest": manifest(shard),
        "lines": lines(4, shard),
    })
}

fn write_directory(dir: &Path, value: &serde_json::Value, cut: Option<usize>, repeat: bool) {
    std::fs::create_dir_all(dir).expect("mkdir");
    std::fs::write(dir.join("manifest.json"), value["manifest"].to_string()).expect("write");
    let mut text = String::new();
    match &value["lines"] {
        serde_json::Value::Array(lines) => {
            for l in lines {
                text.push_str(&l.to_string());
                text.push('\n');
            }
            if repeat && let Some(first) = lines.first() {
                text.push_str(&first.to_string());
                text.push('\n');
            }
        }
        other => {
            text.push_str(&other.to_string());
            text.push('\n');
        }
    }
    if let Some(cut) = cut {
        let mut at = cut % (text.len() + 1);
        while !text.is_char_boundary(at) {
            at -= 1;
        }
        text.truncate(at);
    }
    std::fs::write(dir.join("results.jsonl"), text).expect("write");
}

/// Load `dirs` and report them: a refusal is bad input, a report is made without a panic.
fn check_report(dirs: &[std::path::PathBuf], out: &Path) -> Result<(), TestCaseError> {
    let merged = match Merged::load(dirs) {
        Ok(merged) => merged,
        Err(e) => {
            let message = format!("{:#}", e.error);
            prop_assert!(e.exit == Exit::BadInput, "not bad input: {}", message);
            return Ok(());
        }
    };
    prop_assert!(merged.missing_shards.len() < Shard::MAX_COUNT as usize);
    for shard in &merged.missing_shards {
        prop_assert!(shard.check().is_ok());
    }
    let report = match Report::compute(&merged) {
        Ok(report) => report,
        Err(e) => {
            let message = format!("{:#}", e.error);
            prop_assert!(e.exit == Exit::BadInput, "not bad input: {}", message);
            return Ok(());
        }
    };
    let json = report.json(&merged);
    prop_assert!(json.is_object());
    prop_assert!(!report.markdown(&merged).is_empty());
    if let Err(e) = report.draw(out, "fuzz") {
        prop_assert!(!e.to_string().is_empty());
    }
    Ok(())
}

proptest! {
    #![proptest_config(fuzz_config(120))]

    /// One or two shards' directories, the first with its manifest and results edited.
    #[test]
    fn fuzz_experiment_results_mutated(
        edits in edits(3),
        two_shards in any::<bool>(),
        cut in prop_oneof![4 => Just(None), 1 => any::<usize>().prop_map(Some)],
        repeat in prop_oneof![9 => Just(false), 1 => Just(true)],
    ) {
        let tmp = tempfile::tempdir().expect("temp dir");
        let count = if two_shards { 2 } else { 1 };
        let mut first = directory(Shard { index: 0, count });
        let valid = first.clone();
        edit_json(&mut first, &edits);
        let a = tmp.path().join("a");
        write_directory(&a, &first, cut, repeat);
        let mut dirs = vec![a];
        if two_shards {
            let b = tmp.path().join("b");
            write_directory(&b, &directory(Shard { index: 1, count }), None, false);
            dirs.push(b);
        }
        let out = tmp.path().join("out");
        std::fs::create_dir_all(&out).expect("mkdir");
        check_report(&dirs, &out)?;
        // The unedited directory is read.
        let c = tmp.path().join("c");
        write_directory(&c, &valid, None, false);
        prop_assert!(Merged::load(&[c]).is_ok());
    }

    /// `--shard K/N` texts: parsed into a shard that can be played, or refused.
    #[test]
    fn fuzz_shard_text(
        k in prop_oneof![Just("0".to_string()), Just("-1".to_string()), Just("4294967296".to_string()), (0u32..5).prop_map(|v| v.to_string())],
        n in prop_oneof![Just("0".to_string()), Just(" 2".to_string()), Just("x".to_string()), (0u32..5).prop_map(|v| v.to_string())],
        sep in prop_oneof![Just("/"), Just("//"), Just(""), Just(" / ")],
        scene in any::<u32>(),
    ) {
        if let Ok(shard) = Shard::parse(&format!("{k}{sep}{n}")) {
            prop_assert!(shard.index < shard.count && shard.count <= Shard::MAX_COUNT);
            prop_assert!(shard.check().is_ok());
            let _ = shard.plays(scene);
        }
    }
}

/// Found by `fuzz_experiment_results_mutated`: one results line with `grasps` (or `restarts`,
/// `revealed_red`, a deadline-miss count) at its type's maximum overflowed the method's sum:
/// a panic in a debug build, a wrapped count in a release one.
#[test]
fn counts_at_their_maximum_are_summed_without_overflow() {
    let tmp = tempfile::tempdir().expect("temp dir");
    let shard = Shard::WHOLE;
    let mut value = directory(shard);
    let first = &mut value["lines"][0];
    first["grasps"] = serde_json::json!(u32::MAX);
    first["grasps_succeeded"] = serde_json::json!(u32::MAX);
    first["restarts"] = serde_json::json!(u32::MAX);
    first["revealed_red"] = serde_json::json!(u32::MAX);
    first["deadline_misses"]["planner.total"] = serde_json::json!(u64::MAX);
    let dir = tmp.path().join("a");
    write_directory(&dir, &value, None, false);
    let merged = Merged::load(&[dir]).expect("a valid directory");
    let report = Report::compute(&merged).expect("a report");
    let json = report.json(&merged);
    let pomdp = json.to_string();
    assert!(
        pomdp.contains(&format!("\"deadline_misses\":{}", u64::MAX)),
        "{pomdp}"
    );
    assert!(
        pomdp.contains(&format!("\"restarts\":{}", u64::from(u32::MAX))),
        "{pomdp}"
    );
}

/// Found by `fuzz_experiment_results_mutated`: a step timing of `-9223372036854775808` ms made
/// plotters overflow (a panic in a debug build) mapping the bar outside the chart. Times out of
/// range (and absurd rewards) are now refused on reading, naming the file, line and field.
#[test]
fn a_negative_or_absurd_time_or_reward_is_refused_naming_the_line() {
    let tmp = tempfile::tempdir().expect("temp dir");
    let cases = [
        (
            "steps",
            serde_json::json!([{"planner.total": i64::MIN}]),
            "steps[0].planner.total",
        ),
        ("wall_s", serde_json::json!(-1.0), "wall_s -1"),
        (
            "steps_grasp_to_grasp_ms",
            serde_json::json!([1e300]),
            "steps_grasp_to_grasp_ms[0]",
        ),
        (
            "reward",
            serde_json::json!(1e300),
            "is not a number within 1000000 of zero",
        ),
    ];
    for (k, (field, bad, want)) in cases.into_iter().enumerate() {
        let mut value = directory(Shard::WHOLE);
        value["lines"][1][field] = bad;
        let dir = tmp.path().join(k.to_string());
        write_directory(&dir, &value, None, false);
        let e = Merged::load(&[dir]).err().expect("refused");
        assert_eq!(e.exit, Exit::BadInput);
        let message = format!("{:#}", e.error);
        assert!(
            message.contains("results.jsonl:2: ") && message.contains(want),
            "{message}"
        );
    }
}

/// Seen while writing `fuzz_experiment_results_mutated` (its CI cases had not reached it): a
/// manifest's shard was not checked, so `"count": 4294967295` made the report list four
/// billion missing shards (34 GB), and `"count": 0` would divide by zero where a shard plays.
#[test]
fn a_manifest_with_an_impossible_shard_is_refused_naming_it() {
    let tmp = tempfile::tempdir().expect("temp dir");
    for (k, (index, count)) in [(0, u32::MAX), (0, 0), (3, 2)].into_iter().enumerate() {
        let mut value = directory(Shard::WHOLE);
        value["manifest"]["shard"] = serde_json::json!({"index": index, "count": count});
        let dir = tmp.path().join(k.to_string());
        write_directory(&dir, &value, None, false);
        let e = Merged::load(&[dir]).err().expect("refused");
        assert_eq!(e.exit, Exit::BadInput);
        let message = format!("{:#}", e.error);
        assert!(
            message.contains("manifest.json: ")
                && message.contains(&format!("shard {index}/{count} is not K/N")),
            "{message}"
        );
    }
    assert!(Shard::parse("0/65537").is_err());
    assert!(Shard::parse("65535/65536").is_ok());
}
