use super::*;
use std::cell::RefCell;
use std::collections::BTreeSet;

/// The test binary plays the echo peer: it re-runs itself with only [`echo_peer_process`]
/// selected and the spec in this variable (a JSON array of the peer's arguments).
const ECHO_ARGS_ENV: &str = "JUMBLE_BENCH_IPC_ECHO_ARGS";
/// If set, the peer aborts this many milliseconds after starting: a crash mid-run.
const ECHO_ABORT_ENV: &str = "JUMBLE_BENCH_IPC_ECHO_ABORT_AFTER_MS";

#[test]
#[ignore = "the echo peer process of the bench tests below; they spawn it, it does nothing alone"]
fn echo_peer_process() {
    let Ok(json) = std::env::var(ECHO_ARGS_ENV) else {
        return;
    };
    let args: Vec<String> = serde_json::from_str(&json).expect("peer arguments are JSON");
    let spec = EchoSpec::from_args(args).expect("valid peer arguments");
    if let Some(ms) = std::env::var(ECHO_ABORT_ENV)
        .ok()
        .and_then(|v| v.parse().ok())
    {
        std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(ms));
            std::process::abort();
        });
    }
    run_echo(&spec).expect("echo peer failed");
}

fn self_as_peer(spec: &EchoSpec) -> Command {
    let exe = std::env::current_exe().expect("test binary path");
    let mut command = Command::new(exe);
    command.args([
        "bench_ipc::tests::echo_peer_process",
        "--exact",
        "--ignored",
        "--test-threads=1",
        "--quiet",
    ]);
    let args: Vec<String> = spec
        .to_args()
        .into_iter()
        .map(|a| a.into_string().expect("UTF-8 test paths"))
        .collect();
    command.env(ECHO_ARGS_ENV, serde_json::to_string(&args).expect("json"));
    command.env_remove(ECHO_ABORT_ENV);
    command
}

fn shm_entries() -> BTreeSet<String> {
    std::fs::read_dir("/dev/shm")
        .map(|dir| {
            dir.filter_map(Result::ok)
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .collect()
        })
        .unwrap_or_default()
}

/// No shared memory of a benchmark run appeared in /dev/shm since `before`.
fn assert_no_new_bench_shm(before: &BTreeSet<String>) {
    let leftover: Vec<String> = shm_entries()
        .difference(before)
        .filter(|n| n.starts_with("jbipc_"))
        .cloned()
        .collect();
    assert!(leftover.is_empty(), "debris in /dev/shm: {leftover:?}");
}

fn temp_entries() -> BTreeSet<String> {
    std::fs::read_dir(std::env::temp_dir())
        .map(|dir| {
            dir.filter_map(Result::ok)
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|name| name.starts_with("jumble-bench-ipc-"))
                .collect()
        })
        .unwrap_or_default()
}

fn this_runs_shm_prefix() -> String {
    format!("jbipc_{}_", std::process::id())
}

/// The bench tests share /dev/shm and the temp dir observations; run them one at a time.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

#[test]
fn small_run_measures_both_transports_and_cleans_up() {
    let _serial = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let shm_before = shm_entries();
    let temp_before = temp_entries();
    let shm_during = RefCell::new(BTreeSet::new());
    let config = BenchConfig {
        sizes: vec![64, 32 * 1024],
        iterations: 100,
        warmup: 10,
        peer_timeout: Duration::from_secs(10),
    };
    let results = run_bench(&config, &|spec| {
        let prefix = this_runs_shm_prefix();
        shm_during
            .borrow_mut()
            .extend(shm_entries().into_iter().filter(|n| n.starts_with(&prefix)));
        self_as_peer(spec)
    })
    .expect("bench run");

    assert_eq!(results.len(), 4);
    let expected_order = [
        (Transport::Iceoryx2, 64),
        (Transport::Iceoryx2, 32 * 1024),
        (Transport::UnixSocket, 64),
        (Transport::UnixSocket, 32 * 1024),
    ];
    for (result, (transport, bytes)) in results.iter().zip(expected_order) {
        assert_eq!((result.transport, result.bytes), (transport, bytes));
        // Sane: positive, ordered, and below a generous bound (a loaded 2-core machine).
        assert!(result.p50_us > 0.0, "{result:?}");
        assert!(result.p99_us >= result.p50_us, "{result:?}");
        assert!(result.p50_us < 50_000.0, "{result:?}");
    }
    // No ratio check here: on a loaded 2-core machine both transports can be dominated by
    // scheduling. The full `bench-ipc` run reports the ratio.
    // The run's shared memory existed while it ran (so the check below is not vacuous) and
    // is gone afterwards, as is its temporary directory.
    assert!(
        !shm_during.borrow().is_empty(),
        "expected iceoryx2 segments with the run prefix in /dev/shm during the run"
    );
    assert_no_new_bench_shm(&shm_before);
    let temp_leftover: Vec<String> = temp_entries().difference(&temp_before).cloned().collect();
    assert!(
        temp_leftover.is_empty(),
        "debris in the temp dir: {temp_leftover:?}"
    );
}

#[test]
fn a_peer_crashing_mid_run_is_an_error_and_leaves_no_shared_memory() {
    let _serial = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let shm_before = shm_entries();
    let config = BenchConfig {
        sizes: vec![1024],
        // Far more than fit into the 300 ms before the peer aborts.
        iterations: 5_000_000,
        warmup: 0,
        peer_timeout: Duration::from_secs(10),
    };
    let err = run_bench(&config, &|spec| {
        let mut command = self_as_peer(spec);
        command.env(ECHO_ABORT_ENV, "300");
        command
    })
    .expect_err("the peer aborts");
    assert!(
        matches!(
            err,
            BenchError::PeerExited {
                transport: Transport::Iceoryx2,
                ..
            }
        ),
        "{err}"
    );
    assert_no_new_bench_shm(&shm_before);
}

#[test]
fn a_peer_that_never_starts_is_reported() {
    let _serial = SERIAL.lock().unwrap_or_else(|p| p.into_inner());
    let config = BenchConfig {
        sizes: vec![64],
        iterations: 1,
        warmup: 0,
        peer_timeout: Duration::from_secs(5),
    };
    let err = run_bench(&config, &|_| Command::new("/bin/false")).expect_err("no peer");
    assert!(matches!(err, BenchError::PeerExited { .. }), "{err}");
    let err =
        run_bench(&config, &|_| Command::new("/nonexistent/jumble-peer")).expect_err("no binary");
    assert!(matches!(err, BenchError::SpawnPeer { .. }), "{err}");
}

#[test]
fn invalid_configs_are_rejected_before_spawning() {
    let spawned = RefCell::new(false);
    let spawn = |_: &EchoSpec| {
        *spawned.borrow_mut() = true;
        Command::new("/bin/false")
    };
    for config in [
        BenchConfig {
            sizes: vec![],
            ..BenchConfig::default()
        },
        BenchConfig {
            sizes: vec![0],
            ..BenchConfig::default()
        },
        BenchConfig {
            sizes: vec![MAX_PAYLOAD_BYTES + 1],
            ..BenchConfig::default()
        },
        BenchConfig {
            iterations: 0,
            ..BenchConfig::default()
        },
    ] {
        assert!(matches!(
            run_bench(&config, &spawn),
            Err(BenchError::InvalidArgument(_))
        ));
    }
    assert!(!*spawned.borrow());
}

#[test]
fn sizes_parse_with_binary_units() {
    assert_eq!(parse_size("64").expect("plain"), 64);
    assert_eq!(parse_size("16KiB").expect("KiB"), 16 * 1024);
    assert_eq!(parse_size("1M").expect("M"), 1024 * 1024);
    assert_eq!(parse_size(" 4915200 B ").expect("B"), 4_915_200);
    for bad in [
        "",
        "0",
        "12kb",
        "-5",
        "1.5M",
        "65MiB",
        "99999999999999999999999",
    ] {
        assert!(parse_size(bad).is_err(), "{bad:?} should be rejected");
    }
}

#[test]
fn echo_spec_round_trips_through_its_arguments() {
    let spec = EchoSpec {
        transport: Transport::UnixSocket,
        iox_prefix: "jbipc_1_abc_".to_owned(),
        iox_root: PathBuf::from("/tmp/x/iceoryx2"),
        service_base: "jumble/bench-ipc/1_abc".to_owned(),
        socket_path: PathBuf::from("/tmp/x/echo.sock"),
        max_bytes: 4_915_200,
    };
    assert_eq!(
        EchoSpec::from_args(spec.to_args()).expect("round trip"),
        spec
    );
    let mut args = spec.to_args();
    args.truncate(args.len() - 2);
    assert!(EchoSpec::from_args(args).is_err(), "missing --max-bytes");
    assert!(EchoSpec::from_args(["--role", "echo", "--bogus", "1"]).is_err());
    let mut args = spec.to_args();
    let last = args.len() - 1;
    args[last] = "0".into();
    assert!(EchoSpec::from_args(args).is_err(), "zero max bytes");
}

#[test]
fn table_pairs_transports_by_size_with_the_ratio() {
    let results = [
        IpcLatency {
            transport: Transport::Iceoryx2,
            bytes: 64,
            p50_us: 1.0,
            p99_us: 2.0,
        },
        IpcLatency {
            transport: Transport::Iceoryx2,
            bytes: 4_915_200,
            p50_us: 1.5,
            p99_us: 3.0,
        },
        IpcLatency {
            transport: Transport::UnixSocket,
            bytes: 64,
            p50_us: 3.0,
            p99_us: 6.0,
        },
        IpcLatency {
            transport: Transport::UnixSocket,
            bytes: 4_915_200,
            p50_us: 600.0,
            p99_us: 900.0,
        },
    ];
    let table = format_table(&results);
    let lines: Vec<&str> = table.lines().collect();
    assert_eq!(lines.len(), 3, "{table}");
    assert!(
        lines[1].starts_with("64 B") && lines[1].ends_with("3.0x"),
        "{table}"
    );
    assert!(
        lines[2].starts_with("4.9 MB") && lines[2].ends_with("400.0x"),
        "{table}"
    );
    let json = serde_json::to_value(results[3]).expect("json");
    assert_eq!(
        json,
        serde_json::json!({"transport": "uds", "bytes": 4915200, "p50_us": 600.0, "p99_us": 900.0})
    );
}
