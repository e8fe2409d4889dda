//! `jumble doctor` as a user runs it: the real binary, on the defaults and on a config whose
//! `[realtime]` asks for a CPU this machine does not have.

mod common;

use common::jumble;
use serde_json::Value;
use std::process::Output;

fn doctor(args: &[&str]) -> Output {
    jumble()
        .arg("doctor")
        .args(args)
        .output()
        .expect("run jumble doctor")
}

fn stdout(out: &Output) -> String {
    String::from_utf8_lossy(&out.stdout).into_owned()
}

#[test]
fn plain_doctor_reports_the_machine_and_every_process_section() {
    let out = doctor(&[]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = stdout(&out);
    for section in [
        "machine",
        "CPUs online",
        "RLIMIT_RTPRIO",
        "RLIMIT_MEMLOCK",
        "SCHED_FIFO",
        "RT throttling",
        "/dev/shm",
        "iceoryx2 shared memory",
        "realtime options per process",
    ] {
        assert!(text.contains(section), "no {section:?} in:\n{text}");
    }
    for process in ["sensor", "sampler", "planner", "control", "hardware"] {
        assert!(
            text.lines()
                .any(|l| l.trim_start().starts_with(process) && l.contains("nothing asked")),
            "{process} asks for nothing by default:\n{text}"
        );
    }
}

#[test]
fn doctor_says_when_the_config_asks_for_a_cpu_that_does_not_exist() {
    let dir = tempfile::tempdir().expect("tempdir");
    let config = dir.path().join("rt.toml");
    std::fs::write(
        &config,
        "[realtime.planner]\ncpus = [1000]\nrequired = true\n[realtime.sampler]\ncpus = [0]\n",
    )
    .expect("write config");
    let path = config.to_str().expect("utf-8 path");
    let out = doctor(&["--config", path]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = stdout(&out);
    assert!(
        text.contains("CPU 1000: not on this machine"),
        "the missing CPU is named:\n{text}"
    );
    assert!(text.contains("will NOT start (required = true)"), "{text}");

    let out = doctor(&["--config", path, "--json"]);
    assert!(out.status.success());
    let report: Value = serde_json::from_slice(&out.stdout).expect("JSON");
    let processes = report["processes"].as_array().expect("processes");
    let by_name = |name: &str| {
        processes
            .iter()
            .find(|p| p["process"] == name)
            .unwrap_or_else(|| panic!("no {name}"))
    };
    let planner = by_name("planner");
    assert_eq!(planner["cpus"], serde_json::json!([1000]));
    assert!(planner["refused"][0].as_str().unwrap().contains("CPU 1000"));
    let sampler = by_name("sampler");
    assert_eq!(sampler["granted"], serde_json::json!(["CPUs 0"]));
    assert!(
        !report["machine"]["cpus_online"]
            .as_array()
            .unwrap()
            .is_empty()
    );
}

#[test]
fn doctor_measures_the_wake_up_latency_of_each_section_and_checks_the_reserves() {
    let dir = tempfile::tempdir().expect("tempdir");
    let config = dir.path().join("rt.toml");
    // The planner's reserve far above any wake-up (covered), the sampler's on CPU 0 alone.
    std::fs::write(
        &config,
        "[realtime.sampler]\ncpus = [0]\n[planner.pomdp]\nreserve_ms = 150.0\n",
    )
    .expect("write config");
    let path = config.to_str().expect("utf-8 path");
    let out = doctor(&["--config", path, "--latency", "0.3", "--json"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: Value = serde_json::from_slice(&out.stdout).expect("JSON");
    let threads = report["latency"]["threads"].as_array().expect("threads");
    // The sampler's CPUs, and any CPU for the four that ask for nothing.
    assert_eq!(threads.len(), 2, "{threads:?}");
    let sampler = threads
        .iter()
        .find(|t| t["processes"] == serde_json::json!(["sampler"]))
        .expect("the sampler's thread");
    assert_eq!(sampler["cpus"], serde_json::json!([0]));
    for t in threads {
        let wakeups = t["measured"]["wakeups"].as_u64().expect("measured");
        assert!((30..=300).contains(&wakeups), "{t}");
        assert!(
            t["measured"]["max_ms"].as_f64().unwrap() >= t["measured"]["p50_ms"].as_f64().unwrap()
        );
    }
    let reserves = report["latency"]["reserves"].as_array().expect("reserves");
    let planner = reserves
        .iter()
        .find(|r| r["process"] == "planner")
        .expect("the planner's reserve");
    assert_eq!(planner["reserve_ms"], 150.0);
    assert_eq!(planner["covered"], true, "{planner}");
    assert_eq!(reserves.len(), 2);

    let out = doctor(&["--config", path, "--latency", "0.3"]);
    let text = stdout(&out);
    assert!(text.contains("wake-up latency"), "{text}");
    assert!(
        text.contains("[planner.pomdp] reserve_ms = 150 covers the worst wake-up measured"),
        "{text}"
    );

    let out = doctor(&["--latency", "0"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("give 0.01 to 86400 seconds"));
}

#[test]
fn a_realtime_value_out_of_range_is_bad_input_naming_it() {
    let dir = tempfile::tempdir().expect("tempdir");
    let config = dir.path().join("rt.toml");
    std::fs::write(&config, "[realtime.planner]\npriority = 150\n").expect("write config");
    let out = doctor(&["--config", config.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("[realtime.planner] priority 150"),
        "{stderr}"
    );
}

/// A process whose `[realtime]` section is `required` and cannot be granted does not start,
/// and says which process and what it did not get (before it opens any shared memory).
#[test]
fn a_process_refused_its_required_realtime_options_does_not_start() {
    let dir = tempfile::tempdir().expect("tempdir");
    let config = dir.path().join("rt.toml");
    std::fs::write(
        &config,
        "[realtime.planner]\ncpus = [1000]\nrequired = true\n",
    )
    .expect("write config");
    let deployment = format!("rt{}", std::process::id());
    let out = jumble()
        .args(["planner", "--config", config.to_str().unwrap()])
        .args(["--deployment", &deployment])
        .output()
        .expect("run jumble planner");
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("the planner process did not get its realtime options")
            && stderr.contains("CPU 1000"),
        "{stderr}"
    );
    let prefix = format!("jmb_{deployment}_");
    let debris: Vec<_> = std::fs::read_dir("/dev/shm")
        .expect("/dev/shm")
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with(&prefix))
        .collect();
    assert!(debris.is_empty(), "it opened shared memory: {debris:?}");
}
