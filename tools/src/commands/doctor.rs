//! `jumble doctor`: what this machine allows a realtime deployment (cores, the RT limits,
//! `SCHED_FIFO`, `mlockall`, the kernel's RT throttling, `/dev/shm`), what iceoryx2 left behind
//! in shared memory, and what each process of the config asks for against what it will get;
//! with `--latency`, how late a thread with each section's CPUs and priority wakes
//! ([`crate::wakeup`]), against the sampler's and the planner's reserves.

use crate::config::JumbleConfig;
use crate::error::CliResult;
use crate::realtime::{self, Limit, format_cpu_list};
use crate::wakeup;
use jumble_types::services::Deployment;
use serde::Serialize;
use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::PathBuf;
use std::time::Duration;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// The deployment config whose `[realtime]` sections are checked; the defaults when absent.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// The report as JSON.
    #[arg(long)]
    pub json: bool,
    /// Remove the shared-memory files of jumble deployments none of whose processes runs.
    #[arg(long)]
    pub clean: bool,
    /// Also measure, for this many seconds, how late a thread wakes on the CPUs and at the
    /// priority of each process's `[realtime]` section (one thread per distinct pair, waking
    /// every millisecond, as cyclictest does), and check the sampler's and the planner's
    /// reserves against the worst. Run it beside the load the robot PC usually carries.
    #[arg(long, value_name = "SECONDS", value_parser = latency_seconds)]
    pub latency: Option<f64>,
}

fn latency_seconds(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(s) if s.is_finite() && (0.01..=86_400.0).contains(&s) => Ok(s),
        Ok(s) => Err(format!("{s} s: give 0.01 to 86400 seconds")),
        Err(e) => Err(format!("{text:?}: {e}")),
    }
}

#[derive(Debug, Serialize)]
struct Machine {
    cpus_online: Vec<usize>,
    /// The CPUs this process may run on.
    affinity: Vec<usize>,
    euid: u32,
    rlimit_rtprio: Option<Limit>,
    rlimit_memlock: Option<Limit>,
    /// The highest SCHED_FIFO priority a throwaway thread got (and gave back); `None`: none.
    fifo_max_priority: Option<u32>,
    fifo_detail: String,
    mlockall_permitted: bool,
    mlockall_detail: String,
    sched_rt_runtime_us: Option<i64>,
    sched_rt_period_us: Option<i64>,
    kernel_release: Option<String>,
    /// Whether the kernel has the fair server (Linux 6.12+; `None`: the release does not
    /// tell), and its runtime and period on the first CPU when debugfs lets them be read.
    fair_server: Option<bool>,
    fair_server_ns: Option<(u64, u64)>,
    fair_server_detail: String,
    /// CPUs the kernel keeps normal tasks off (`isolcpus=`).
    isolated_cpus: Vec<usize>,
}

#[derive(Debug, Serialize)]
struct Shm {
    path: &'static str,
    size_bytes: Option<u64>,
    free_bytes: Option<u64>,
}

/// The iceoryx2 files of one jumble deployment.
#[derive(Debug, Serialize)]
struct DeploymentFiles {
    deployment: String,
    files: usize,
    /// The files' sizes (iceoryx2 sizes its segments for the worst case; they are sparse).
    bytes: u64,
    /// What they occupy in memory.
    used_bytes: u64,
    alive_nodes: usize,
    dead_nodes: usize,
    /// No process of the deployment runs: the files are leftovers.
    leftover: bool,
    removed: usize,
}

#[derive(Debug, Serialize)]
struct ProcessReport {
    process: String,
    cpus: Vec<usize>,
    priority: Option<u32>,
    mlockall: bool,
    required: bool,
    granted: Vec<String>,
    refused: Vec<String>,
    verdict: String,
    /// Device interrupts delivered to the CPUs it is pinned to: they preempt every thread
    /// there, `SCHED_FIFO` 99 included.
    interrupts: Vec<PinnedInterrupt>,
    /// The CPUs it runs at `SCHED_FIFO` on where normal tasks may wait too, which the fair
    /// server runs ahead of it (empty without the fair server, or when they are isolated).
    shared_with_normal_tasks: Vec<usize>,
}

#[derive(Debug, Serialize)]
struct PinnedInterrupt {
    irq: u32,
    device: String,
    /// Delivered to these CPUs now.
    cpus: Vec<usize>,
    /// Served on the process's CPUs since boot.
    served: u64,
}

#[derive(Debug, Serialize)]
struct Report {
    config: String,
    machine: Machine,
    shm: Shm,
    deployments: Vec<DeploymentFiles>,
    /// iceoryx2 files that are not jumble's (another prefix).
    other_iceoryx2_files: usize,
    processes: Vec<ProcessReport>,
    /// With `--latency`: the wake-up latency per distinct CPUs and priority of the sections.
    #[serde(skip_serializing_if = "Option::is_none")]
    latency: Option<LatencyReport>,
}

#[derive(Debug, Serialize)]
struct LatencyReport {
    seconds: f64,
    interval_ms: f64,
    threads: Vec<LatencyThread>,
    reserves: Vec<ReserveCheck>,
}

#[derive(Debug, Serialize)]
struct LatencyThread {
    cpus: Vec<usize>,
    priority: Option<u32>,
    /// The processes whose sections ask for these CPUs and this priority.
    processes: Vec<String>,
    /// `None` when the thread could not get them (`refused` says why).
    measured: Option<wakeup::WakeupLatency>,
    refused: Option<String>,
}

/// A process's reserve against the worst wake-up its thread measured.
#[derive(Debug, Serialize)]
struct ReserveCheck {
    process: String,
    setting: &'static str,
    reserve_ms: f64,
    worst_wakeup_ms: f64,
    covered: bool,
    /// The whole number of milliseconds that covers the worst wake-up measured.
    covering_ms: f64,
}

pub fn run(args: Args) -> CliResult {
    let config = JumbleConfig::load(args.config.as_deref())?;
    let machine = machine();
    let report = Report {
        config: args
            .config
            .as_ref()
            .map_or("the defaults".into(), |p| p.display().to_string()),
        processes: processes(&config, &machine),
        machine,
        shm: shm(),
        deployments: deployments(args.clean),
        other_iceoryx2_files: other_iceoryx2_files(),
        latency: args.latency.map(|seconds| latency(&config, seconds)),
    };
    let text = if args.json {
        serde_json::to_string_pretty(&report).map_err(anyhow::Error::from)? + "\n"
    } else {
        format_report(&report)
    };
    super::print_stdout(&text)?;
    Ok(())
}

fn machine() -> Machine {
    let rtprio = realtime::limit(libc::RLIMIT_RTPRIO).ok();
    let (fifo_max_priority, fifo_detail) = match realtime::probe_fifo(99) {
        Ok(()) => (Some(99), "permitted at every priority 1..=99".to_string()),
        Err(why) => match rtprio.and_then(|l| l.soft).filter(|&s| s > 0) {
            Some(soft) => {
                let p = soft.min(99) as u32;
                match realtime::probe_fifo(p) {
                    Ok(()) => (
                        Some(p),
                        format!("permitted up to priority {p} (RLIMIT_RTPRIO)"),
                    ),
                    Err(why) => (None, why),
                }
            }
            None => (None, why),
        },
    };
    let (mlockall_permitted, mlockall_detail) = match realtime::probe_mlockall() {
        Ok(()) => (true, "permitted".to_string()),
        Err(why) => (false, why),
    };
    let kernel_release = realtime::kernel_release();
    let fair_server = kernel_release
        .as_deref()
        .and_then(realtime::has_fair_server);
    let first_cpu = realtime::online_cpus().first().copied().unwrap_or(0);
    let (fair_server_ns, fair_server_detail) = match realtime::fair_server(first_cpu) {
        Ok(ns) => (Some(ns), format!("CPU {first_cpu}")),
        Err(why) => (None, why),
    };
    Machine {
        kernel_release,
        fair_server,
        fair_server_ns,
        fair_server_detail,
        isolated_cpus: realtime::isolated_cpus(),
        cpus_online: realtime::online_cpus(),
        affinity: realtime::affinity().unwrap_or_default(),
        // SAFETY: geteuid has no preconditions.
        euid: unsafe { libc::geteuid() },
        rlimit_rtprio: rtprio,
        rlimit_memlock: realtime::limit(libc::RLIMIT_MEMLOCK).ok(),
        fifo_max_priority,
        fifo_detail,
        mlockall_permitted,
        mlockall_detail,
        sched_rt_runtime_us: realtime::rt_runtime_us(),
        sched_rt_period_us: realtime::rt_period_us(),
    }
}

fn shm() -> Shm {
    let path = "/dev/shm";
    // SAFETY: statvfs writes into a zeroed struct; the path is a NUL-terminated literal.
    let stat = unsafe {
        let mut s: libc::statvfs = std::mem::zeroed();
        (libc::statvfs(c"/dev/shm".as_ptr(), &mut s) == 0).then_some(s)
    };
    Shm {
        path,
        size_bytes: stat.map(|s| s.f_blocks * s.f_frsize),
        free_bytes: stat.map(|s| s.f_bavail * s.f_frsize),
    }
}

/// The deployment a jumble iceoryx2 file belongs to: `jmb_<name>_<40 hex digits>...`.
fn deployment_of(file: &str) -> Option<&str> {
    let rest = file.strip_prefix("jmb_")?;
    rest.match_indices('_')
        .map(|(i, _)| i)
        .find(|&i| {
            let tail = rest.as_bytes().get(i + 1..i + 41);
            tail.is_some_and(|t| t.iter().all(u8::is_ascii_hexdigit))
        })
        .map(|i| &rest[..i])
}

/// Every jumble deployment with files in /dev/shm or this user's iceoryx2 root
/// (`jumble_ipc::access::root_dir`), and whether any of its
/// processes still runs; with `clean`, the files of those none of whose processes runs are
/// removed.
fn deployments(clean: bool) -> Vec<DeploymentFiles> {
    use std::os::unix::fs::MetadataExt;
    let mut found: BTreeMap<String, (usize, u64, u64)> = BTreeMap::new();
    let root = jumble_ipc::access::root_dir();
    for dir in [
        std::path::Path::new(jumble_ipc::access::SHM_DIR),
        root.as_path(),
    ] {
        for entry in std::fs::read_dir(dir).into_iter().flatten().flatten() {
            let name = entry.file_name().to_string_lossy().into_owned();
            let Some(deployment) = deployment_of(&name) else {
                continue;
            };
            let (bytes, used) = entry
                .metadata()
                .map(|m| (m.len(), m.blocks() * 512))
                .unwrap_or((0, 0));
            let slot = found.entry(deployment.to_string()).or_default();
            slot.0 += 1;
            slot.1 += bytes;
            slot.2 += used;
        }
    }
    found
        .into_iter()
        .map(|(name, (files, bytes, used_bytes))| {
            let d = Deployment::new(name.clone()).ok();
            let census = d.as_ref().and_then(|d| jumble_ipc::node_census(d).ok());
            let (alive_nodes, dead_nodes) = census.unwrap_or((1, 0));
            let leftover = census.is_some() && alive_nodes == 0;
            let removed = match (&d, clean && leftover) {
                (Some(d), true) => jumble_ipc::remove_stopped_deployment(d).1,
                _ => 0,
            };
            DeploymentFiles {
                deployment: name,
                files,
                bytes,
                used_bytes,
                alive_nodes,
                dead_nodes,
                leftover,
                removed,
            }
        })
        .collect()
}

/// iceoryx2 files of other prefixes (iceoryx2's default is `iox2_`).
fn other_iceoryx2_files() -> usize {
    std::fs::read_dir("/dev/shm")
        .into_iter()
        .flatten()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with("iox2_"))
        .count()
}

fn processes(config: &JumbleConfig, machine: &Machine) -> Vec<ProcessReport> {
    let irqs: Vec<(realtime::Interrupt, Vec<usize>)> = realtime::interrupts()
        .into_iter()
        .filter_map(|irq| realtime::interrupt_cpus(irq.irq).map(|cpus| (irq, cpus)))
        .collect();
    config
        .realtime
        .sections()
        .into_iter()
        .map(|(name, _)| {
            let request = config.realtime.request(name);
            let outcome = realtime::predict(&request);
            let verdict = if !request.asks() {
                "nothing asked: the normal scheduler, any CPU".to_string()
            } else if outcome.refused.is_empty() {
                "gets everything it asks for".to_string()
            } else if request.required {
                "will NOT start (required = true)".to_string()
            } else {
                "starts with a warning, without what was refused".to_string()
            };
            let interrupts = pinned_interrupts(&irqs, &request.cpus);
            let shared_with_normal_tasks =
                if request.priority.is_some() && machine.fair_server == Some(true) {
                    realtime::shared_with_normal_tasks(
                        &request.cpus,
                        &machine.cpus_online,
                        &machine.isolated_cpus,
                    )
                } else {
                    Vec::new()
                };
            ProcessReport {
                shared_with_normal_tasks,
                interrupts,
                process: name.to_string(),
                cpus: request.cpus.clone(),
                priority: request.priority,
                mlockall: request.mlockall,
                required: request.required,
                granted: outcome.granted,
                refused: outcome.refused,
                verdict,
            }
        })
        .collect()
}

/// The interrupts delivered to any of `cpus` that were served there at least once.
fn pinned_interrupts(
    irqs: &[(realtime::Interrupt, Vec<usize>)],
    cpus: &[usize],
) -> Vec<PinnedInterrupt> {
    irqs.iter()
        .filter(|(_, to)| to.iter().any(|c| cpus.contains(c)))
        .filter_map(|(irq, to)| {
            let served = irq
                .per_cpu
                .iter()
                .filter(|(cpu, _)| cpus.contains(cpu))
                .map(|&(_, n)| n)
                .sum();
            (served > 0).then(|| PinnedInterrupt {
                irq: irq.irq,
                device: irq.device.clone(),
                cpus: to.clone(),
                served,
            })
        })
        .collect()
}

/// Wake-up latency per distinct (CPUs, priority) of the config's sections, measured at the
/// same time (one thread each), and the two reserves checked against their thread's worst.
fn latency(config: &JumbleConfig, seconds: f64) -> LatencyReport {
    const INTERVAL: Duration = Duration::from_millis(1);
    let mut groups: Vec<(Vec<usize>, Option<u32>, Vec<String>)> = Vec::new();
    for (name, _) in config.realtime.sections() {
        let request = config.realtime.request(name);
        match groups
            .iter_mut()
            .find(|(c, p, _)| *c == request.cpus && *p == request.priority)
        {
            Some(group) => group.2.push(name.to_string()),
            None => groups.push((request.cpus, request.priority, vec![name.to_string()])),
        }
    }
    let duration = Duration::from_secs_f64(seconds);
    let measured: Vec<Result<wakeup::WakeupLatency, String>> = std::thread::scope(|scope| {
        let handles: Vec<_> = groups
            .iter()
            .map(|(cpus, priority, _)| {
                let schedule = wakeup::Schedule {
                    cpus: cpus.clone(),
                    priority: *priority,
                    interval: INTERVAL,
                    duration,
                };
                scope.spawn(move || wakeup::measure(&schedule))
            })
            .collect();
        handles
            .into_iter()
            .map(|h| {
                h.join()
                    .unwrap_or_else(|_| Err("the thread panicked".into()))
            })
            .collect()
    });
    let threads: Vec<LatencyThread> = groups
        .into_iter()
        .zip(measured)
        .map(|((cpus, priority, processes), m)| LatencyThread {
            cpus,
            priority,
            processes,
            refused: m.as_ref().err().cloned(),
            measured: m.ok(),
        })
        .collect();
    let reserves = [
        (
            "sampler",
            "[sampler] publish_reserve_ms",
            config.sampler.publish_reserve_ms,
        ),
        (
            "planner",
            "[planner.pomdp] reserve_ms",
            config.planner.pomdp.reserve_ms,
        ),
    ]
    .into_iter()
    .filter_map(|(process, setting, reserve_ms)| {
        let worst = threads
            .iter()
            .find(|t| t.processes.iter().any(|p| p == process))?
            .measured
            .as_ref()?
            .max_ms;
        let (covered, covering_ms) = wakeup::reserve_covers(reserve_ms, worst);
        Some(ReserveCheck {
            process: process.to_string(),
            setting,
            reserve_ms,
            worst_wakeup_ms: worst,
            covered,
            covering_ms,
        })
    })
    .collect();
    LatencyReport {
        seconds,
        interval_ms: INTERVAL.as_secs_f64() * 1e3,
        threads,
        reserves,
    }
}

fn format_latency(out: &mut String, r: &LatencyReport) {
    let _ = writeln!(
        out,
        "
wake-up latency ({} s, a thread per CPUs and priority below waking every {} ms; \
         beside whatever else runs now)",
        r.seconds, r.interval_ms
    );
    for t in &r.threads {
        let cpus = if t.cpus.is_empty() {
            "any CPU".to_string()
        } else {
            format!("CPUs {}", format_cpu_list(&t.cpus))
        };
        let priority = t
            .priority
            .map_or("the normal scheduler".into(), |p| format!("SCHED_FIFO {p}"));
        let _ = writeln!(out, "  {cpus}, {priority} ({})", t.processes.join(", "));
        match (&t.measured, &t.refused) {
            (Some(m), _) => {
                let _ = writeln!(
                    out,
                    "    {} wake-ups, late by p50 {:.3} ms, p99 {:.3}, p99.9 {:.3}, p99.99 {:.3}, \
                     max {:.3} ms; {} over 1 ms, {} over 2 ms, {} over 5 ms",
                    m.wakeups,
                    m.p50_ms,
                    m.p99_ms,
                    m.p999_ms,
                    m.p9999_ms,
                    m.max_ms,
                    m.over_1_ms,
                    m.over_2_ms,
                    m.over_5_ms
                );
            }
            (None, why) => {
                let _ = writeln!(
                    out,
                    "    not measured: {}",
                    why.as_deref().unwrap_or("no answer")
                );
            }
        }
    }
    for c in &r.reserves {
        if c.covered {
            let _ = writeln!(
                out,
                "  {}: {} = {} covers the worst wake-up measured ({:.2} ms)",
                c.process, c.setting, c.reserve_ms, c.worst_wakeup_ms
            );
        } else {
            let _ = writeln!(
                out,
                "  ! {}: {} = {} is below the worst wake-up measured ({:.2} ms): a stall after \
                 its work's deadline can take it past its budget; {} covers what was measured",
                c.process, c.setting, c.reserve_ms, c.worst_wakeup_ms, c.covering_ms
            );
        }
    }
}

fn bytes(b: u64) -> String {
    const GIB: f64 = (1u64 << 30) as f64;
    const MIB: f64 = (1u64 << 20) as f64;
    let b = b as f64;
    if b >= GIB {
        format!("{:.1} GiB", b / GIB)
    } else if b >= MIB {
        format!("{:.1} MiB", b / MIB)
    } else {
        format!("{:.1} KiB", b / 1024.0)
    }
}

fn limit_text(limit: Option<Limit>, unit_bytes: bool) -> String {
    let one = |v: Option<u64>| match v {
        None => "unlimited".to_string(),
        Some(v) if unit_bytes => bytes(v),
        Some(v) => v.to_string(),
    };
    limit.map_or("unreadable".into(), |l| {
        format!("{} (soft) / {} (hard)", one(l.soft), one(l.hard))
    })
}

fn throttling_text(runtime: Option<i64>, period: Option<i64>) -> String {
    match (runtime, period) {
        (Some(-1), _) => "OFF (sched_rt_runtime_us = -1): a runaway FIFO thread can starve \
                          the machine"
            .into(),
        (Some(r), Some(p)) if p > 0 => format!(
            "sched_rt_runtime_us {r} of sched_rt_period_us {p}: RT threads get at most {:.1} % \
             of each CPU, {:.1} % stays for the others",
            100.0 * r as f64 / p as f64,
            100.0 - 100.0 * r as f64 / p as f64
        ),
        _ => "unreadable".into(),
    }
}

/// The fair server's share in words: how long normal tasks may run ahead of `SCHED_FIFO`.
fn fair_server_text(m: &Machine) -> String {
    let release = m.kernel_release.as_deref().unwrap_or("?");
    match (m.fair_server, m.fair_server_ns) {
        (Some(true), Some((runtime, period))) => format!(
            "Linux {release}: normal tasks waiting on a CPU run ahead of SCHED_FIFO there for up \
             to {:.0} ms of every {:.0} ms ({})",
            runtime as f64 / 1e6,
            period as f64 / 1e6,
            m.fair_server_detail
        ),
        (Some(true), None) => format!(
            "Linux {release}: normal tasks waiting on a CPU run ahead of SCHED_FIFO there for up \
             to 50 ms of every second by default ({})",
            m.fair_server_detail
        ),
        (Some(false), _) => format!("none (Linux {release}: RT throttling above is the limit)"),
        (None, _) => format!("unknown (kernel release {release})"),
    }
}

fn format_report(r: &Report) -> String {
    let mut out = String::new();
    let _ = writeln!(out, "jumble doctor (config: {})\n\nmachine", r.config);
    format_machine(&mut out, &r.machine, &r.shm);
    format_shm_files(&mut out, r);
    format_processes(&mut out, &r.processes);
    if let Some(latency) = &r.latency {
        format_latency(&mut out, latency);
    }
    out
}

fn format_machine(out: &mut String, m: &Machine, shm: &Shm) {
    let mut row = |k: &str, v: String| {
        let _ = writeln!(out, "  {k:<22} {v}");
    };
    row(
        "CPUs online",
        format!(
            "{} ({})",
            m.cpus_online.len(),
            format_cpu_list(&m.cpus_online)
        ),
    );
    row("this process may use", format_cpu_list(&m.affinity));
    row(
        "user",
        if m.euid == 0 {
            "root (euid 0): its capabilities, when it has them, lift the two limits below".into()
        } else {
            format!("euid {}", m.euid)
        },
    );
    row("RLIMIT_RTPRIO", limit_text(m.rlimit_rtprio, false));
    row("RLIMIT_MEMLOCK", limit_text(m.rlimit_memlock, true));
    row(
        "SCHED_FIFO",
        format!(
            "{} ({}; tried on a throwaway thread and restored)",
            if m.fifo_max_priority.is_some() {
                "yes"
            } else {
                "NO"
            },
            m.fifo_detail
        ),
    );
    row(
        "mlockall",
        format!(
            "{} ({})",
            if m.mlockall_permitted { "yes" } else { "NO" },
            m.mlockall_detail
        ),
    );
    row(
        "RT throttling",
        if m.fair_server == Some(true) {
            format!(
                "none: the fair server below replaced it (sched_rt_runtime_us {} of \
                 sched_rt_period_us {} only bounds what SCHED_DEADLINE may reserve)",
                m.sched_rt_runtime_us.map_or("?".into(), |v| v.to_string()),
                m.sched_rt_period_us.map_or("?".into(), |v| v.to_string())
            )
        } else {
            throttling_text(m.sched_rt_runtime_us, m.sched_rt_period_us)
        },
    );
    row("fair server", fair_server_text(m));
    row(
        "isolated CPUs",
        if m.isolated_cpus.is_empty() {
            "none (the kernel's `isolcpus=` keeps normal tasks off CPUs)".into()
        } else {
            format_cpu_list(&m.isolated_cpus)
        },
    );
    row(
        "/dev/shm",
        match (shm.size_bytes, shm.free_bytes) {
            (Some(size), Some(free)) => format!("{} size, {} free", bytes(size), bytes(free)),
            _ => "cannot stat /dev/shm".into(),
        },
    );
}

fn format_shm_files(out: &mut String, r: &Report) {
    let leftovers: Vec<&DeploymentFiles> = r.deployments.iter().filter(|d| d.leftover).collect();
    let running: Vec<&DeploymentFiles> = r.deployments.iter().filter(|d| !d.leftover).collect();
    let _ = writeln!(out, "\niceoryx2 shared memory");
    let _ = writeln!(
        out,
        "  {} jumble deployment(s) running, {} left over (no process of theirs runs){}",
        running.len(),
        leftovers.len(),
        if r.other_iceoryx2_files > 0 {
            format!(
                "; {} iceoryx2 files of other prefixes",
                r.other_iceoryx2_files
            )
        } else {
            String::new()
        }
    );
    for d in running.iter().chain(&leftovers) {
        let _ = writeln!(
            out,
            "  {:<32} {:>3} files {:>10} sized {:>10} used  {}",
            d.deployment,
            d.files,
            bytes(d.bytes),
            bytes(d.used_bytes),
            if d.leftover {
                if d.removed > 0 {
                    format!("leftover, {} files removed", d.removed)
                } else {
                    format!("leftover ({} dead nodes)", d.dead_nodes)
                }
            } else {
                format!("running ({} live nodes)", d.alive_nodes)
            }
        );
    }
    if !leftovers.is_empty() && leftovers.iter().all(|d| d.removed == 0) {
        let _ = writeln!(out, "  (`jumble doctor --clean` removes the leftovers)");
    }
}

fn format_processes(out: &mut String, processes: &[ProcessReport]) {
    let _ = writeln!(
        out,
        "\nrealtime options per process ([realtime] of the config)\n  {:<9} {:<6} {:<9} {:<9} \
         {:<9} will get",
        "process", "cpus", "priority", "mlockall", "required"
    );
    for p in processes {
        let cpus = if p.cpus.is_empty() {
            "-".into()
        } else {
            format_cpu_list(&p.cpus)
        };
        let priority = p.priority.map_or("-".into(), |v| format!("FIFO {v}"));
        let yes = |b: bool| if b { "yes" } else { "no" };
        let _ = writeln!(
            out,
            "  {:<9} {:<6} {:<9} {:<9} {:<9} {}",
            p.process,
            cpus,
            priority,
            yes(p.mlockall),
            yes(p.required),
            p.verdict
        );
        for g in &p.granted {
            let _ = writeln!(out, "  {:<46}   + {g}", "");
        }
        for why in &p.refused {
            let _ = writeln!(out, "  {:<46}   - {why}", "");
        }
        if !p.shared_with_normal_tasks.is_empty() {
            let _ = writeln!(
                out,
                "  {:<46}   ! normal tasks waiting on CPUs {} run ahead of it (the fair server \
                 above): keep other work off them (`isolcpus=`, a cpuset, or `taskset` / \
                 systemd `CPUAffinity=` for the other services)",
                "",
                format_cpu_list(&p.shared_with_normal_tasks)
            );
        }
        for irq in &p.interrupts {
            let _ = writeln!(
                out,
                "  {:<46}   ! IRQ {} ({}) is delivered to CPUs {}: {} served on this process's \
                 CPUs since boot",
                "",
                irq.irq,
                irq.device,
                format_cpu_list(&irq.cpus),
                irq.served
            );
        }
    }
    if processes.iter().any(|p| !p.interrupts.is_empty()) {
        let pinned: Vec<usize> = processes.iter().flat_map(|p| p.cpus.clone()).collect();
        let others: Vec<usize> = realtime::online_cpus()
            .into_iter()
            .filter(|c| !pinned.contains(c))
            .collect();
        let _ = writeln!(
            out,
            "  (an interrupt preempts every thread on its CPU, SCHED_FIFO 99 included; as root \
             `echo {} > /proc/irq/N/smp_affinity_list` moves IRQ N {}, unless the kernel manages \
             it (a multi-queue device's queue interrupt: the write is refused); irqbalance, if \
             it runs, may move it back)",
            if others.is_empty() {
                "<CPUs>".to_string()
            } else {
                format_cpu_list(&others)
            },
            if others.is_empty() {
                "to <CPUs> (every CPU here is pinned)"
            } else {
                "off the pinned CPUs"
            }
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_interrupts_served_on_a_pinned_cpu_are_reported() {
        let irq = |irq, device: &str, per_cpu: [u64; 2]| realtime::Interrupt {
            irq,
            device: device.into(),
            per_cpu: vec![(0, per_cpu[0]), (1, per_cpu[1])],
        };
        let irqs = [
            (irq(36, "virtio1-req.0", [0, 86582]), vec![1]),
            (irq(38, "virtio2-input.0", [3197, 0]), vec![0]),
            (irq(42, "never-fired", [0, 0]), vec![1]),
            (irq(44, "moved-away", [0, 17]), vec![0]),
        ];
        let on_1 = pinned_interrupts(&irqs, &[1]);
        assert_eq!(on_1.len(), 1, "{on_1:?}");
        assert_eq!((on_1[0].irq, on_1[0].served), (36, 86582));
        assert_eq!(on_1[0].device, "virtio1-req.0");
        assert!(pinned_interrupts(&irqs, &[]).is_empty());
        assert_eq!(pinned_interrupts(&irqs, &[0])[0].irq, 38);
    }

    #[test]
    fn a_file_names_its_deployment_even_with_underscores() {
        let hash = "9204dd183d1c4d8e1ff592a30766ffa6765aa8b5";
        assert_eq!(
            deployment_of(&format!("jmb_default-x1_{hash}_node.0_10_0.global_mgmt")),
            Some("default-x1")
        );
        assert_eq!(
            deployment_of(&format!("jmb_my_robot_{hash}.service")),
            Some("my_robot")
        );
        assert_eq!(deployment_of("jmb_nohash_here"), None);
        assert_eq!(deployment_of(&format!("iox2_{hash}")), None);
    }

    #[test]
    fn the_fair_server_is_named_with_its_share_or_why_it_is_unread() {
        let mut m = machine();
        m.kernel_release = Some("6.12.8".into());
        m.fair_server = Some(true);
        m.fair_server_ns = Some((50_000_000, 1_000_000_000));
        m.fair_server_detail = "CPU 0".into();
        assert!(
            fair_server_text(&m).contains("up to 50 ms of every 1000 ms (CPU 0)"),
            "{}",
            fair_server_text(&m)
        );
        m.fair_server_ns = None;
        m.fair_server_detail = "not readable (the kernel's lockdown)".into();
        assert!(fair_server_text(&m).contains("by default (not readable"));
        m.fair_server = Some(false);
        m.kernel_release = Some("6.6.1".into());
        assert!(fair_server_text(&m).starts_with("none (Linux 6.6.1"));
    }

    #[test]
    fn throttling_and_limits_read_plainly() {
        assert!(throttling_text(Some(950_000), Some(1_000_000)).contains("5.0 % stays"));
        assert!(throttling_text(Some(-1), Some(1_000_000)).starts_with("OFF"));
        let l = Limit {
            soft: Some(8 << 20),
            hard: None,
        };
        assert_eq!(
            limit_text(Some(l), true),
            "8.0 MiB (soft) / unlimited (hard)"
        );
    }
}
