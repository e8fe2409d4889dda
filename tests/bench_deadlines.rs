//! `jumble bench-deadlines` as a user runs it: the real binary drives the real sampler and
//! planner processes for a few cycles, with `[realtime]` options that each process applies at
//! start, read back from outside.

mod common;

use common::{jumble, shm_debris};
use serde_json::Value;

/// Whether this machine lets a thread use SCHED_FIFO (root here), tried on a throwaway thread.
fn fifo_permitted() -> bool {
    std::thread::spawn(|| {
        let param = libc::sched_param { sched_priority: 1 };
        // SAFETY: the calling (throwaway) thread only; it ends right after.
        unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) == 0 }
    })
    .join()
    .unwrap_or(false)
}

#[test]
fn a_short_bench_counts_every_cycle_per_stage_and_the_processes_run_as_configured() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let config = tmp.path().join("rt.toml");
    std::fs::write(
        &config,
        "[realtime.sampler]\ncpus = [0]\npriority = 10\n\
         [realtime.planner]\ncpus = [0]\npriority = 10\n",
    )
    .expect("write config");
    let out = tmp.path().join("bench");
    let cycles = 30;
    let fifo = fifo_permitted();
    // The wake-up probe needs SCHED_FIFO; with threshold 0 it records every wake-up.
    let probe: &[&str] = if fifo {
        &["--probe-cpu", "0", "--probe-priority", "20"]
    } else {
        &[]
    };
    let status = jumble()
        .args(["bench-deadlines", "--config", config.to_str().unwrap()])
        .args([
            "--cycles",
            &cycles.to_string(),
            "--warmup",
            "3",
            "--scenes",
            "2",
        ])
        .args(["--perception", "oracle", "--policy", "pomdp"])
        .args(["--sampler-budget-ms", "50", "--planner-budget-ms", "20"])
        .args(["--load", "1", "--json", "--out", out.to_str().unwrap()])
        .args(probe)
        .args(["--probe-threshold-ms", "0"])
        .output()
        .expect("run jumble bench-deadlines");
    let stderr = String::from_utf8_lossy(&status.stderr);
    assert!(status.status.success(), "{stderr}");
    let report: Value = serde_json::from_slice(&status.stdout).expect("JSON report");
    let effective: toml::Value =
        toml::from_str(&std::fs::read_to_string(out.join("config.toml")).expect("config.toml"))
            .expect("TOML");
    let deployment = effective["deployment"]["name"]
        .as_str()
        .expect("deployment")
        .to_string();
    assert!(
        shm_debris(&deployment).is_empty(),
        "shared memory left behind"
    );

    assert_eq!(report["cycles"], cycles);
    assert_eq!(report["load_threads"], 1);
    let stage = |name: &str| stage_of(&report, name);
    for (name, budget) in [("sampler.total", 50.0), ("planner.total", 20.0)] {
        let s = stage(name);
        assert_eq!(s["budget_ms"], budget);
        let lost = report["lost_cycles"].as_u64().unwrap();
        assert_eq!(s["cycles"].as_u64().unwrap() + lost, cycles, "{name}");
        let misses = s["misses"]
            .as_u64()
            .expect("a budgeted stage counts misses");
        assert!(misses <= s["cycles"].as_u64().unwrap());
        let (p50, p99, max) = (
            s["p50_ms"].as_f64().unwrap(),
            s["p99_ms"].as_f64().unwrap(),
            s["max_ms"].as_f64().unwrap(),
        );
        assert!(0.0 < p50 && p50 <= p99 && p99 <= max, "{s}");
    }
    let solver = &report["solver"];
    let lost = report["lost_cycles"].as_u64().unwrap();
    assert_eq!(
        solver["actions"].as_u64().unwrap() + lost,
        cycles,
        "{solver}"
    );
    assert!(
        solver["solved"].as_u64() <= solver["actions"].as_u64(),
        "{solver}"
    );
    assert!(
        stage("sampler.patches")["misses"].is_null(),
        "unbudgeted stages count no misses"
    );
    // The parts of each budget are timed on every cycle their whole is.
    for (part, whole) in [
        ("planner.parse", "planner.total"),
        ("planner.plan", "planner.total"),
        ("planner.publish", "planner.total"),
        ("sampler.publish", "sampler.total"),
    ] {
        assert_eq!(stage(part)["cycles"], stage(whole)["cycles"], "{part}");
    }
    check_misses_and_probe(&report, &out, cycles, fifo);
    assert!(
        report["steal_ms"]
            .as_object()
            .is_some_and(|s| !s.is_empty())
    );

    let observed = report["observed"].as_array().expect("observed");
    assert_eq!(observed.len(), 2, "{observed:?}");
    for o in observed {
        assert_eq!(o["cpus"], "0", "{o}");
        if fifo {
            assert_eq!(o["policy"], "SCHED_FIFO", "{o}");
            assert_eq!(o["priority"], 10, "{o}");
        } else {
            assert_eq!(o["policy"], "SCHED_OTHER", "{o}");
        }
    }
    let logs = std::fs::read_to_string(out.join("logs/planner.log")).expect("planner log");
    assert!(logs.contains("realtime: applied"), "{logs}");
}

/// The report's row of stage `name`.
fn stage_of<'a>(report: &'a Value, name: &str) -> &'a Value {
    let stages = report["stages"].as_array().expect("stages");
    stages
        .iter()
        .find(|s| s["stage"] == name)
        .unwrap_or_else(|| panic!("no {name} in {stages:?}"))
}

/// Every frame over a budget is in misses.jsonl with the stages both processes reported and,
/// with the probe (`fifo`), how long it stalled; the probe's record matches the stages' misses.
fn check_misses_and_probe(report: &Value, out: &std::path::Path, cycles: u64, fifo: bool) {
    let stage = |name: &str| stage_of(report, name);
    let by_scene: Vec<u64> = report["missed_by_scene"]
        .as_array()
        .expect("missed_by_scene")
        .iter()
        .map(|n| n.as_u64().expect("a count"))
        .collect();
    assert_eq!(by_scene.len(), 2, "one count per scene");
    let misses = std::fs::read_to_string(out.join("misses.jsonl")).expect("misses.jsonl");
    assert_eq!(misses.lines().count() as u64, by_scene.iter().sum::<u64>());
    for line in misses.lines() {
        let frame: Value = serde_json::from_str(line).expect("a JSON line");
        assert!(frame["cycle"].as_u64().expect("cycle") < cycles, "{frame}");
        assert!(frame["scene"].as_u64().expect("scene") < 2, "{frame}");
        assert!(!frame["missed"].as_array().expect("missed").is_empty());
        assert!(frame["stages_ms"]["sampler.total"].is_number(), "{frame}");
        if fifo {
            // The probe stalled (a little) in every window: each miss says how much.
            for process in ["sampler", "planner"] {
                let w = &frame["stalled_ms"][process];
                assert!(w["total"].as_f64().expect("stalled") > 0.0, "{frame}");
            }
        }
    }
    if fifo {
        let p = &report["probe"];
        assert_eq!(
            (p["cpu"].as_u64(), p["priority"].as_u64()),
            (Some(0), Some(20))
        );
        let wakeups = p["latency"]["wakeups"].as_u64().expect("wake-ups");
        assert!(wakeups > 100, "{p}");
        // Threshold 0: every wake-up is a stall, and each is a line of stalls.jsonl.
        let stalls = std::fs::read_to_string(out.join("stalls.jsonl")).expect("stalls.jsonl");
        assert_eq!(stalls.lines().count() as u64, wakeups);
        assert_eq!(p["stalls"].as_u64(), Some(wakeups));
        for (process, total) in [("sampler", "sampler.total"), ("planner", "planner.total")] {
            let m = &p["misses"][process];
            let missed = m["missed"].as_u64().expect("missed");
            assert_eq!(Some(missed), stage(total)["misses"].as_u64(), "{p}");
            assert!(
                m["within_budget_without_stalls"].as_u64() <= Some(missed),
                "{p}"
            );
        }
    } else {
        assert!(report["probe"].is_null());
    }
}

#[test]
fn bad_bench_flags_are_bad_input() {
    let tmp = tempfile::tempdir().expect("tempdir");
    for flags in [
        &["--cycles", "0"][..],
        &["--load-cpus", "1000"][..],
        &["--gap-ms", "-1"][..],
        &["--probe-cpu", "0", "--probe-priority", "0"][..],
        &["--probe-threshold-ms", "-1"][..],
    ] {
        let out = jumble()
            .arg("bench-deadlines")
            .args(flags)
            .args(["--out", tmp.path().join("b").to_str().unwrap()])
            .output()
            .expect("run");
        assert_eq!(out.status.code(), Some(2), "{flags:?}");
    }
}
