//! `jumble bench-deadlines`: deadline adherence of the real sampler and planner processes.
//!
//! The command starts the sampler and the planner as `jumble run` starts them (their own
//! processes, the config's `[realtime]` applied by each at start, over iceoryx2), and plays the
//! camera itself: it renders a few simulated scenes once, then publishes them in turn, one
//! frame per cycle, each with a new frame id, and waits for the planner's action on that frame
//! before the next (the robot's pipeline: one frame, one belief, one plan). The processes report
//! their stage timings on `stats/<process>`; a stage with a budget missed its deadline when it
//! took longer than the budget plus `--tolerance-ms` (0 by default: the same test as the
//! `deadline_missed` flags). Optional busy-loop threads load the machine meanwhile, and an
//! optional wake-up probe ([`wakeup::Probe`]) on the realtime CPU records when the machine let
//! nothing run there, so that each missed frame says how much of it was a stall.

use super::run::episode::scene_seed;
use super::run::launcher::{Spawn, Supervisor, stop_on_ctrl_c};
use super::run::{PerceptionArg, PolicyArg, refuse_training_scenes, settle};
use crate::config::JumbleConfig;
use crate::error::{CliError, CliResult};
use crate::{realtime, wakeup};
use anyhow::Context;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use jumble_ipc::{self as ipc, Ipc, IpcContext, OpenTopic};
use jumble_profiling::stats::{StageAccumulator, StageStats, compare_processes};
use jumble_types::messages::{
    CameraHeader, LabelHeader, PlanAction, StageSample, StatsHeader, WIRE_VERSION,
};
use jumble_types::services;
use jumble_types::time::monotonic_ns;
use jumble_types::{PointXYZRGB, Task};
use serde::Serialize;
use std::collections::{BTreeMap, HashMap};
use std::fmt::Write as _;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Deployment config (TOML): its budgets, perception, `[realtime]` sections; the defaults
    /// when absent.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Measured cycles (one frame, its belief, its plan), after the warm-up.
    #[arg(long, default_value_t = 10_000)]
    pub cycles: u64,
    /// Cycles played first and not measured (page faults, caches, the first connections).
    #[arg(long, default_value_t = 20)]
    pub warmup: u64,
    /// Busy-loop threads that load the machine while it runs (0: none).
    #[arg(long, default_value_t = 0)]
    pub load: usize,
    /// Pin the load threads to these CPUs (comma-separated, one thread per CPU in turn); the
    /// kernel places them when absent.
    #[arg(long, value_delimiter = ',')]
    pub load_cpus: Vec<usize>,
    /// `[sampler] budget_ms` for this run.
    #[arg(long)]
    pub sampler_budget_ms: Option<f64>,
    /// `[sampler] publish_reserve_ms` for this run.
    #[arg(long)]
    pub sampler_reserve_ms: Option<f64>,
    /// `[planner] budget_ms` for this run.
    #[arg(long)]
    pub planner_budget_ms: Option<f64>,
    /// The planner's policy; the POMDP by default, whose solver plans until the deadline (the
    /// greedy policies finish in a few milliseconds and test no deadline).
    #[arg(long, value_enum, default_value = "pomdp")]
    pub policy: PolicyArg,
    /// The sampler's perception (the config's when absent).
    #[arg(long, value_enum)]
    pub perception: Option<PerceptionArg>,
    /// How many simulated scenes the camera plays in turn.
    #[arg(long, default_value_t = 4)]
    pub scenes: u32,
    /// Seed of the scenes (seed S plays scenes S*1000003 + k; 3 and up: the evaluation range).
    #[arg(long, default_value_t = 3)]
    pub seed: u64,
    /// Pause between a cycle's action and the next frame (ms), as a camera's period would; it
    /// also keeps SCHED_FIFO work under the kernel's RT share (`jumble doctor`).
    #[arg(long, default_value_t = 5.0)]
    pub gap_ms: f64,
    /// A stage missed its deadline when it took longer than its budget plus this (ms).
    #[arg(long, default_value_t = 0.0)]
    pub tolerance_ms: f64,
    /// A cycle without an action after this long (s) is counted lost and the next one starts.
    #[arg(long, default_value_t = 10.0)]
    pub cycle_timeout_s: f64,
    /// Run a wake-up probe on this CPU meanwhile: a thread waking every millisecond at
    /// `--probe-priority` that records when it could not run, so that each missed frame says
    /// how long the machine stalled in it (put it on the CPU of the realtime processes).
    #[arg(long)]
    pub probe_cpu: Option<usize>,
    /// `SCHED_FIFO` priority of the probe: above the processes', so that only the kernel,
    /// interrupts or the hypervisor hold it back.
    #[arg(long, default_value_t = 99)]
    pub probe_priority: u32,
    /// The probe records wake-ups later than this (ms).
    #[arg(long, default_value_t = 0.1)]
    pub probe_threshold_ms: f64,
    /// Directory for the effective config, the processes' logs and report.json (created).
    #[arg(long)]
    pub out: PathBuf,
    /// Print the report as JSON.
    #[arg(long)]
    pub json: bool,
}

/// One stage over the measured cycles.
#[derive(Debug, Serialize)]
struct StageRow {
    stage: String,
    /// 0: the stage has no budget of its own.
    budget_ms: f64,
    cycles: u64,
    misses: Option<u64>,
    p50_ms: f64,
    p99_ms: f64,
    max_ms: f64,
    mean_ms: f64,
}

/// What a spawned process actually runs with, read from outside (its main thread).
#[derive(Debug, Serialize)]
struct Observed {
    process: String,
    pid: u32,
    policy: String,
    priority: i32,
    cpus: String,
    /// `VmLck`: the size of the locked mappings (with `MCL_ONFAULT`, not all of it resident).
    locked_kib: Option<u64>,
    /// `VmRSS`: what is resident.
    resident_kib: Option<u64>,
}

#[derive(Debug, Serialize)]
struct Report {
    cycles: u64,
    lost_cycles: u64,
    warmup: u64,
    load_threads: usize,
    load_cpus: Vec<usize>,
    tolerance_ms: f64,
    gap_ms: f64,
    policy: String,
    perception: String,
    sampler_budget_ms: f64,
    planner_budget_ms: f64,
    restarts: BTreeMap<String, u32>,
    observed: Vec<Observed>,
    loadavg_before: String,
    loadavg_after: String,
    wall_s: f64,
    stages: Vec<StageRow>,
    solver: SolverRow,
    /// Frames with at least one stage over its budget, by scene (index into the played scenes);
    /// each one's stages are in `misses.jsonl`.
    missed_by_scene: Vec<u64>,
    /// CPU time the hypervisor took from each CPU over the measured cycles (`steal` of
    /// /proc/stat, 10 ms resolution), by CPU.
    steal_ms: BTreeMap<usize, f64>,
    /// The wake-up probe's record (`--probe-cpu`).
    probe: Option<ProbeReport>,
}

/// What the wake-up probe saw, and how much of the misses it explains.
#[derive(Debug, Serialize)]
struct ProbeReport {
    cpu: usize,
    priority: u32,
    threshold_ms: f64,
    latency: wakeup::WakeupLatency,
    stalls: usize,
    stalls_not_kept: u64,
    /// Per process: measured frames over its total budget, and how many of them would have
    /// met it without the time the probe could not run in the frame's window.
    misses: BTreeMap<String, MissesExplained>,
}

#[derive(Debug, Default, Serialize)]
struct MissesExplained {
    missed: u64,
    within_budget_without_stalls: u64,
    /// Frames (missed or not) whose window held a stall of at least 1 ms: what the budget
    /// absorbed.
    frames_with_a_stall_over_1_ms: u64,
}

/// One measured frame that missed a budget: every stage either process reported for it, so
/// that what took the time can be read (one line of `misses.jsonl`).
#[derive(Debug, Serialize)]
struct MissedFrame {
    #[serde(skip)]
    frame_id: u64,
    /// Measured cycle (0: the first after the warm-up).
    cycle: u64,
    /// The scene played (index into the `--scenes` played in turn).
    scene: usize,
    /// The stages over their budget.
    missed: Vec<String>,
    stages_ms: BTreeMap<String, f64>,
    /// Per process (`sampler`, `planner`): how long the probe could not run in its window of
    /// this frame, and its longest stall there (ms; `--probe-cpu`).
    #[serde(skip_serializing_if = "BTreeMap::is_empty")]
    stalled_ms: BTreeMap<String, StallInWindow>,
}

/// (frame id, process) to the stall in that window.
type StallsByWindow = HashMap<(u64, &'static str), StallInWindow>;

#[derive(Clone, Copy, Debug, Serialize)]
struct StallInWindow {
    total: f64,
    longest: f64,
}

/// The solver's work per measured action (PPGI passes or POMCP simulations; 0 when the
/// policy has no solver or fell back to its greedy answer).
#[derive(Debug, Serialize)]
struct SolverRow {
    actions: usize,
    /// Actions whose solver completed at least one iteration.
    solved: usize,
    mean_iterations: f64,
    median_iterations: f64,
}

impl SolverRow {
    fn of(iterations: &[u32]) -> SolverRow {
        let values: Vec<f64> = iterations.iter().map(|&n| f64::from(n)).collect();
        let summary = jumble_stats::describe(&values);
        // No action measured: 0 rather than describe's NaN.
        let or_zero = |x: f64| if values.is_empty() { 0.0 } else { x };
        SolverRow {
            actions: values.len(),
            solved: iterations.iter().filter(|&&n| n > 0).count(),
            mean_iterations: or_zero(summary.mean),
            median_iterations: or_zero(summary.median),
        }
    }
}

pub fn run(args: Args) -> CliResult {
    let _t = crate::telemetry::init("bench-deadlines", None)?;
    let config = effective_config(&args)?;
    let seeds: Vec<u64> = (0..args.scenes).map(|k| scene_seed(args.seed, k)).collect();
    refuse_training_scenes(&config, &seeds)?;
    check_load_cpus(&args.load_cpus)?;
    std::fs::create_dir_all(args.out.join("logs"))
        .with_context(|| format!("create {}", args.out.display()))?;
    let config_path = args.out.join("config.toml");
    std::fs::write(&config_path, config.to_toml()?)
        .with_context(|| format!("write {}", config_path.display()))?;
    let frames = render_frames(&config, &seeds)?;
    let stop = stop_on_ctrl_c()?;
    let d = config.deployment.clone();
    let result = (|| {
        // Before the processes, so that a probe refused stops the bench before they start.
        let probe = start_probe(&args)?;
        let ports = Ports::open(&d)?;
        let mut supervisor = Supervisor::start(
            Spawn {
                run_dir: &args.out,
                config: &config_path,
                deployment: &d,
                record: None,
                processes: &["sampler", "planner"],
            },
            config.supervisor.clone(),
            stop.clone(),
        )?;
        let load = Load::start(args.load, &args.load_cpus);
        let outcome = drive(&args, &frames, &ports, &mut supervisor, &stop);
        load.stop();
        let probe = probe
            .map(|p| {
                p.finish()
                    .map_err(|e| anyhow::anyhow!("the wake-up probe: {e}"))
            })
            .transpose()?;
        let outcome = outcome.map(|o| (o, probe));
        let restarts = supervisor.restarts();
        supervisor.shutdown();
        outcome.map(|o| (o, restarts))
    })();
    ipc::remove_stopped_deployment(&d);
    let ((mut m, probe), restarts) = result?;
    if stop.load(Ordering::SeqCst) {
        return Err(CliError::interrupted("no report written"));
    }
    if let Some(record) = &probe {
        write_stalls(&args.out, record)?;
    }
    let probe = probe.map(|record| {
        let (misses, stalled) = explain(&record, &m.windows);
        for f in &mut m.missed_frames {
            for process in ["sampler", "planner"] {
                if let Some(&w) = stalled.get(&(f.frame_id, process)) {
                    f.stalled_ms.insert(process.to_string(), w);
                }
            }
        }
        ProbeReport {
            cpu: args.probe_cpu.unwrap_or_default(),
            priority: args.probe_priority,
            threshold_ms: record.threshold_ms,
            latency: record.latency.clone(),
            stalls: record.stalls.len(),
            stalls_not_kept: record.stalls_not_kept,
            misses,
        }
    });
    write_misses(&args.out, &m.missed_frames)?;
    let mut missed_by_scene = vec![0u64; frames.len()];
    for f in &m.missed_frames {
        missed_by_scene[f.scene] += 1;
    }
    let report = Report {
        missed_by_scene,
        steal_ms: m.steal_ms,
        probe,
        cycles: args.cycles,
        lost_cycles: m.lost_cycles,
        observed: m.observed,
        loadavg_before: m.loadavg_before,
        loadavg_after: m.loadavg_after,
        wall_s: m.wall_s,
        stages: m.stages,
        solver: m.solver,
        restarts,
        policy: format!("{:?}", config.planner.policy),
        perception: config.sampler.perception.name().into(),
        sampler_budget_ms: config.sampler.budget_ms,
        planner_budget_ms: config.planner.budget_ms,
        load_threads: args.load,
        load_cpus: args.load_cpus.clone(),
        tolerance_ms: args.tolerance_ms,
        gap_ms: args.gap_ms,
        warmup: args.warmup,
    };
    let json = serde_json::to_string_pretty(&report).map_err(anyhow::Error::from)? + "\n";
    let report_path = args.out.join("report.json");
    std::fs::write(&report_path, &json)
        .with_context(|| format!("write {}", report_path.display()))?;
    let text = if args.json {
        json
    } else {
        format_report(&report)
    };
    super::print_stdout(&text)?;
    Ok(())
}

/// The wake-up probe of `--probe-cpu`, started; an error when it cannot have its CPU or
/// priority (a probe elsewhere would explain nothing).
fn start_probe(args: &Args) -> anyhow::Result<Option<wakeup::Probe>> {
    let Some(cpu) = args.probe_cpu else {
        return Ok(None);
    };
    let threshold = Duration::from_secs_f64(args.probe_threshold_ms / 1e3);
    wakeup::Probe::start(
        &[cpu],
        Some(args.probe_priority),
        Duration::from_millis(1),
        threshold,
    )
    .map(Some)
    .map_err(|e| anyhow::anyhow!("--probe-cpu {cpu}: {e}"))
}

/// Per process, its misses and how many of them the probe's stalls explain (the frame would
/// have met its budget without the time the probe could not run in its window); and per
/// window (frame id, process) the stall in it.
fn explain(
    record: &wakeup::ProbeRecord,
    windows: &[Window],
) -> (BTreeMap<String, MissesExplained>, StallsByWindow) {
    let mut misses: BTreeMap<String, MissesExplained> = BTreeMap::new();
    let mut stalled = HashMap::new();
    for w in windows {
        let (total, longest) = record.stalled_within(w.from_ns, w.to_ns);
        let m = misses.entry(w.process.to_string()).or_default();
        m.frames_with_a_stall_over_1_ms += u64::from(longest >= 1.0);
        if let Some(over) = w.over_ms {
            m.missed += 1;
            m.within_budget_without_stalls += u64::from(total >= over);
        }
        stalled.insert((w.frame_id, w.process), StallInWindow { total, longest });
    }
    (misses, stalled)
}

/// `DIR/stalls.jsonl`: the probe's late wake-ups, one `{"due_ns", "late_ns"}` per line in time
/// order (CLOCK_MONOTONIC, the clock of the frame ids).
fn write_stalls(out: &std::path::Path, record: &wakeup::ProbeRecord) -> anyhow::Result<()> {
    let path = out.join("stalls.jsonl");
    let mut text = String::with_capacity(record.stalls.len() * 48);
    for s in &record.stalls {
        let _ = writeln!(text, "{}", serde_json::to_string(s)?);
    }
    std::fs::write(&path, text).with_context(|| format!("write {}", path.display()))
}

/// Per CPU, the `steal` column of /proc/stat in ms (empty when unreadable).
fn steal_ms_by_cpu() -> BTreeMap<usize, f64> {
    let text = std::fs::read_to_string("/proc/stat").unwrap_or_default();
    parse_steal_ms(&text, ticks_per_second())
}

fn ticks_per_second() -> f64 {
    // SAFETY: sysconf only reads a constant of the system.
    let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
    if hz > 0 { hz as f64 } else { 100.0 }
}

/// The `steal` column (the 8th number) of each `cpuN` line of /proc/stat, in ms.
fn parse_steal_ms(stat: &str, ticks_per_second: f64) -> BTreeMap<usize, f64> {
    stat.lines()
        .filter_map(|line| {
            let mut fields = line.split_whitespace();
            let cpu = fields.next()?.strip_prefix("cpu")?.parse::<usize>().ok()?;
            let steal = fields.nth(7)?.parse::<f64>().ok()?;
            Some((cpu, steal * 1e3 / ticks_per_second))
        })
        .collect()
}

/// `DIR/misses.jsonl`: one line per frame that missed a budget, in cycle order.
fn write_misses(out: &std::path::Path, missed: &[MissedFrame]) -> anyhow::Result<()> {
    let path = out.join("misses.jsonl");
    let mut text = String::new();
    for f in missed {
        text += &serde_json::to_string(f)?;
        text.push('\n');
    }
    std::fs::write(&path, text).with_context(|| format!("write {}", path.display()))
}

/// The config file with the flags applied, a deployment of its own, validated.
fn effective_config(args: &Args) -> Result<JumbleConfig, CliError> {
    crate::ensure_input!(args.cycles > 0, "--cycles must be at least 1");
    crate::ensure_input!(
        (1..=64).contains(&args.scenes),
        "--scenes must be in 1..=64"
    );
    crate::ensure_input!(args.load <= 256, "--load must be at most 256 threads");
    for (v, flag) in [
        (args.gap_ms, "--gap-ms"),
        (args.tolerance_ms, "--tolerance-ms"),
    ] {
        crate::ensure_input!(
            v.is_finite() && (0.0..=60_000.0).contains(&v),
            "{flag} must be a number of milliseconds in 0..=60000, got {v}"
        );
    }
    crate::ensure_input!(
        args.cycle_timeout_s.is_finite() && args.cycle_timeout_s > 0.0,
        "--cycle-timeout-s must be a positive number of seconds"
    );
    crate::ensure_input!(
        (1..=99).contains(&args.probe_priority),
        "--probe-priority must be a SCHED_FIFO priority in 1..=99, got {}",
        args.probe_priority
    );
    crate::ensure_input!(
        args.probe_threshold_ms.is_finite() && (0.0..=1000.0).contains(&args.probe_threshold_ms),
        "--probe-threshold-ms must be a number of milliseconds in 0..=1000, got {}",
        args.probe_threshold_ms
    );
    let mut config = JumbleConfig::load(args.config.as_deref())?;
    if let Some(ms) = args.sampler_budget_ms {
        config.sampler.budget_ms = ms;
    }
    if let Some(ms) = args.sampler_reserve_ms {
        config.sampler.publish_reserve_ms = ms;
    }
    if let Some(ms) = args.planner_budget_ms {
        config.planner.budget_ms = ms;
    }
    if let Some(perception) = args.perception {
        config.sampler.perception = perception.into();
    }
    config.planner.policy = args.policy.into();
    if config.planner.policy == jumble_types::messages::PolicyKind::PomdpHallucination {
        config.sampler.belief.hallucinate = true;
    }
    let base = config.deployment.name.clone();
    config.deployment.name = format!("bd{}", base.chars().take(8).collect::<String>());
    settle(&mut config, &std::process::id().to_string())?;
    Ok(config)
}

fn check_load_cpus(cpus: &[usize]) -> CliResult {
    let allowed = realtime::affinity().unwrap_or_default();
    for &cpu in cpus {
        crate::ensure_input!(
            allowed.contains(&cpu),
            "--load-cpus: CPU {cpu} is not one this process may use ({})",
            realtime::format_cpu_list(&allowed)
        );
    }
    Ok(())
}

/// One rendered frame of a scene: the camera header (frame id set per cycle), points, labels.
struct Frame {
    header: CameraHeader,
    points: Vec<PointXYZRGB>,
    labels: Vec<u16>,
}

fn render_frames(config: &JumbleConfig, seeds: &[u64]) -> anyhow::Result<Vec<Frame>> {
    let sim = &config.sim;
    let catalogue = sim.catalogue.load().context("load the catalogue")?;
    let task: Task = config.experiment.task;
    seeds
        .iter()
        .map(|&seed| {
            let frame = jumble_lab::scene::render_scene(sim, &catalogue, task, seed)
                .map_err(|e| anyhow::anyhow!("render scene {seed}: {e}"))?;
            let header = CameraHeader {
                version: WIRE_VERSION,
                width: frame.width,
                height: frame.height,
                has_labels: 1,
                frame_id: 0,
                capture_ns: 0,
                intrinsics: frame.intrinsics,
                world_from_camera: frame.world_from_camera,
                workspace: sim.workspace.aabb(),
                table_z: 0.0,
                episode: 0,
                step: 0,
                _pad: 0,
            };
            header
                .validate(frame.points.len())
                .map_err(|e| anyhow::anyhow!("scene {seed}: {e}"))?;
            Ok(Frame {
                header,
                points: frame.points,
                labels: frame.labels,
            })
        })
        .collect()
}

/// The bench's side of the bus: it publishes the camera (and its labels) and reads the actions
/// and the stage timings.
struct Ports {
    camera: Publisher<Ipc, [PointXYZRGB], CameraHeader>,
    camera_event: iceoryx2::port::notifier::Notifier<Ipc>,
    labels: Publisher<Ipc, [u16], LabelHeader>,
    actions: Subscriber<Ipc, PlanAction, ()>,
    action_event: Listener<Ipc>,
    stats: Vec<Subscriber<Ipc, [StageSample], StatsHeader>>,
    node: Node<Ipc>,
}

impl Ports {
    fn open(d: &services::Deployment) -> anyhow::Result<Ports> {
        let node = ipc::node_without_signal_handling(d, "bench")?;
        let mut stats = Vec::new();
        for p in ["sampler", "planner"] {
            let topic = ipc::stats_topic(p);
            stats.push(
                topic
                    .open(&node, d)?
                    .subscriber_builder()
                    .create()
                    .ctx(|| format!("stats/{p} subscriber"))?,
            );
        }
        Ok(Ports {
            camera: ipc::CAMERA.publisher(&ipc::CAMERA.open(&node, d)?)?,
            camera_event: ipc::event(&node, d, services::CAMERA_POINTS)?.notifier()?,
            labels: ipc::LABELS.publisher(&ipc::LABELS.open(&node, d)?)?,
            actions: ipc::ACTION
                .open(&node, d)?
                .subscriber_builder()
                .create()
                .ctx(|| "action subscriber".into())?,
            action_event: ipc::event(&node, d, services::PLAN_ACTION)?.listener()?,
            stats,
            node,
        })
    }

    /// Publish `frame` as frame `frame_id`: labels first, then the cloud, then the event.
    fn publish(&self, frame: &Frame, frame_id: u64) -> anyhow::Result<()> {
        let header = CameraHeader {
            frame_id,
            capture_ns: frame_id,
            ..frame.header
        };
        let mut labels = self
            .labels
            .loan_slice_uninit(frame.labels.len())
            .ctx(|| "loan labels".into())?
            .write_from_slice(&frame.labels);
        *labels.user_header_mut() = LabelHeader {
            version: WIRE_VERSION,
            width: header.width,
            height: header.height,
            _pad: 0,
            frame_id,
        };
        labels.send().ctx(|| "send labels".into())?;
        let mut points = self
            .camera
            .loan_slice_uninit(frame.points.len())
            .ctx(|| "loan camera frame".into())?
            .write_from_slice(&frame.points);
        *points.user_header_mut() = header;
        points.send().ctx(|| "send camera frame".into())?;
        self.camera_event.notify().ctx(|| "notify camera".into())?;
        Ok(())
    }

    /// Every pending stage timing of the measured frames (ids from `from`) into `stages`.
    fn drain_stats(&self, from: u64, stages: &mut Stages) -> anyhow::Result<()> {
        for sub in &self.stats {
            while let Some(s) = sub.receive().ctx(|| "receive stats".into())? {
                for st in s.payload().iter().filter(|st| st.frame_id >= from) {
                    stages.record(st);
                }
            }
        }
        Ok(())
    }

    /// Waits up to `timeout` for the action on `frame_id`, collecting stage timings meanwhile;
    /// the action's solver iterations (its publication time into `stages`), or `None` when it
    /// did not come.
    fn await_action(
        &self,
        frame_id: u64,
        timeout: Duration,
        from: u64,
        stages: &mut Stages,
    ) -> anyhow::Result<Option<u32>> {
        let deadline = Instant::now() + timeout;
        loop {
            self.drain_stats(from, stages)?;
            while let Some(a) = self.actions.receive().ctx(|| "receive action".into())? {
                let action = a.payload();
                if action.frame_id == frame_id {
                    stages.answered.insert(frame_id, action.published_ns);
                    return Ok(Some(action.solver_iterations));
                }
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Ok(None);
            }
            ipc::wait(
                &self.node,
                &self.action_event,
                left.min(Duration::from_millis(50)),
            );
        }
    }
}

/// Stage name to its latencies and misses; and each frame's stages, to explain its misses.
struct Stages {
    tolerance_ns: u64,
    by_name: BTreeMap<String, (StageAccumulator, u64, u64)>,
    by_frame: HashMap<u64, BTreeMap<String, f64>>,
    /// Frame id to the stages it missed.
    missed: BTreeMap<u64, Vec<String>>,
    /// Frame id to when its action was published (CLOCK_MONOTONIC ns).
    answered: HashMap<u64, u64>,
}

/// When one process worked on a measured frame, on CLOCK_MONOTONIC, and by how much its
/// total was over its budget (`None`: within it).
#[derive(Clone, Copy, Debug, PartialEq)]
struct Window {
    frame_id: u64,
    process: &'static str,
    from_ns: u64,
    to_ns: u64,
    over_ms: Option<f64>,
}

impl Stages {
    fn record(&mut self, st: &StageSample) {
        let Ok(name) = st.name() else { return };
        let (acc, budget_ns, misses) = self
            .by_name
            .entry(name.to_string())
            .or_insert_with(|| (StageAccumulator::new(), 0, 0));
        let ms = st.duration_ns as f64 / 1e6;
        acc.record(ms);
        self.by_frame
            .entry(st.frame_id)
            .or_default()
            .insert(name.to_string(), ms);
        if st.budget_ns > 0 {
            *budget_ns = st.budget_ns;
            if st.duration_ns > st.budget_ns.saturating_add(self.tolerance_ns) {
                *misses += 1;
                self.missed
                    .entry(st.frame_id)
                    .or_default()
                    .push(name.to_string());
            }
        }
    }

    /// The frames that missed a budget, in cycle order; `cycles` maps a frame id to its
    /// measured cycle and scene.
    fn missed_frames(&self, cycles: &HashMap<u64, (u64, usize)>) -> Vec<MissedFrame> {
        let mut frames: Vec<MissedFrame> = self
            .missed
            .iter()
            .filter_map(|(id, missed)| {
                let &(cycle, scene) = cycles.get(id)?;
                Some(MissedFrame {
                    frame_id: *id,
                    cycle,
                    scene,
                    missed: missed.clone(),
                    stages_ms: self.by_frame.get(id).cloned().unwrap_or_default(),
                    stalled_ms: BTreeMap::new(),
                })
            })
            .collect();
        frames.sort_by_key(|f| f.cycle);
        frames
    }

    /// Each answered measured frame's windows: the planner's is its total up to its action's
    /// publication, the sampler's from the frame's publication (its id) to the planner's start.
    fn windows(&self, cycles: &HashMap<u64, (u64, usize)>) -> Vec<Window> {
        let budget_ms = |stage: &str| {
            self.by_name
                .get(stage)
                .map_or(0.0, |(_, budget_ns, _)| *budget_ns as f64 / 1e6)
        };
        let mut out = Vec::new();
        for &id in cycles.keys() {
            let (Some(&published), Some(stages)) = (self.answered.get(&id), self.by_frame.get(&id))
            else {
                continue;
            };
            let Some(&planner_ms) = stages.get("planner.total") else {
                continue;
            };
            let planner_from = published.saturating_sub((planner_ms * 1e6) as u64).max(id);
            for (process, from_ns, to_ns) in [
                ("sampler", id, planner_from),
                ("planner", planner_from, published),
            ] {
                let total = format!("{process}.total");
                let missed = self.missed.get(&id).is_some_and(|m| m.contains(&total));
                let over_ms = missed
                    .then(|| stages.get(&total).map(|ms| ms - budget_ms(&total)))
                    .flatten();
                out.push(Window {
                    frame_id: id,
                    process,
                    from_ns,
                    to_ns,
                    over_ms,
                });
            }
        }
        out.sort_by_key(|w| (w.from_ns, w.process));
        out
    }

    fn rows(&self) -> Vec<StageRow> {
        let mut rows: Vec<StageRow> = self
            .by_name
            .iter()
            .map(|(name, (acc, budget_ns, misses))| {
                let s: StageStats = acc.finish();
                StageRow {
                    stage: name.clone(),
                    budget_ms: *budget_ns as f64 / 1e6,
                    cycles: s.count,
                    misses: (*budget_ns > 0).then_some(*misses),
                    p50_ms: s.p50,
                    p99_ms: s.p99,
                    max_ms: s.max,
                    mean_ms: s.mean,
                }
            })
            .collect();
        rows.sort_by(|a, b| {
            let (pa, sa) = a.stage.split_once('.').unwrap_or((&a.stage, ""));
            let (pb, sb) = b.stage.split_once('.').unwrap_or((&b.stage, ""));
            compare_processes(pa, pb)
                .then((sa == "total").cmp(&(sb == "total")))
                .then(sa.cmp(sb))
        });
        rows
    }
}

/// Busy-loop threads (normal priority) until stopped.
struct Load {
    stop: Arc<AtomicBool>,
    threads: Vec<std::thread::JoinHandle<()>>,
}

impl Load {
    fn start(n: usize, cpus: &[usize]) -> Load {
        let stop = Arc::new(AtomicBool::new(false));
        let threads = (0..n)
            .map(|k| {
                let stop = stop.clone();
                let cpu = (!cpus.is_empty()).then(|| cpus[k % cpus.len()]);
                std::thread::spawn(move || {
                    if let Some(cpu) = cpu
                        && let Err(e) = realtime::set_affinity(&[cpu])
                    {
                        tracing::warn!(cpu, error = %e, "could not pin a load thread");
                    }
                    let mut x = 1u64;
                    while !stop.load(Ordering::Relaxed) {
                        for _ in 0..10_000 {
                            x = std::hint::black_box(
                                x.wrapping_mul(6_364_136_223_846_793_005).wrapping_add(1),
                            );
                        }
                    }
                })
            })
            .collect();
        Load { stop, threads }
    }

    fn stop(self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads {
            let _ = t.join();
        }
    }
}

/// The scheduling, CPUs and locked memory of each spawned process's main thread.
fn observe(supervisor: &Supervisor) -> Vec<Observed> {
    supervisor
        .pids()
        .into_iter()
        .map(|(name, pid)| {
            let (policy, priority) = realtime::scheduler_of(pid as i32);
            let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap_or_default();
            let kib = |key: &str| {
                status
                    .lines()
                    .find_map(|l| l.strip_prefix(key))
                    .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
            };
            Observed {
                process: name.to_string(),
                pid,
                policy: realtime::policy_name(policy).into(),
                priority,
                cpus: realtime::affinity_of(pid as i32)
                    .map_or("?".into(), |c| realtime::format_cpu_list(&c)),
                locked_kib: kib("VmLck:"),
                resident_kib: kib("VmRSS:"),
            }
        })
        .collect()
}

fn loadavg() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.trim().to_string())
        .unwrap_or_default()
}

/// What [`drive`] measured.
struct Measured {
    solver: SolverRow,
    lost_cycles: u64,
    observed: Vec<Observed>,
    loadavg_before: String,
    loadavg_after: String,
    wall_s: f64,
    stages: Vec<StageRow>,
    missed_frames: Vec<MissedFrame>,
    windows: Vec<Window>,
    steal_ms: BTreeMap<usize, f64>,
}

/// Waits for the first action (the processes start, load their models and connect), then plays
/// the warm-up and the measured cycles.
fn drive(
    args: &Args,
    frames: &[Frame],
    ports: &Ports,
    supervisor: &mut Supervisor,
    stop: &AtomicBool,
) -> anyhow::Result<Measured> {
    let mut stages = Stages {
        tolerance_ns: (args.tolerance_ms * 1e6) as u64,
        by_name: BTreeMap::new(),
        by_frame: HashMap::new(),
        missed: BTreeMap::new(),
        answered: HashMap::new(),
    };
    let mut cycles = HashMap::with_capacity(args.cycles as usize);
    let started = Instant::now();
    loop {
        anyhow::ensure!(
            started.elapsed() < Duration::from_secs(120),
            "the sampler and planner did not answer a frame within 120 s; their logs are in {}",
            args.out.join("logs").display()
        );
        if stop.load(Ordering::SeqCst) {
            return Err(anyhow::anyhow!("interrupted"));
        }
        supervisor.poll()?;
        let id = monotonic_ns();
        ports.publish(&frames[0], id)?;
        if ports
            .await_action(id, Duration::from_millis(1000), u64::MAX, &mut stages)?
            .is_some()
        {
            break;
        }
    }
    let bar = indicatif::ProgressBar::new(args.warmup + args.cycles).with_style(
        indicatif::ProgressStyle::with_template(
            "{msg} [{elapsed_precise}] {wide_bar} {pos}/{len} cycles (eta {eta})",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    bar.set_message("bench-deadlines");
    let timeout = Duration::from_secs_f64(args.cycle_timeout_s);
    let gap = Duration::from_secs_f64(args.gap_ms / 1e3);
    let (mut from, mut lost, mut lost_in_a_row) = (u64::MAX, 0u64, 0u32);
    let mut observed = Vec::new();
    let mut loadavg_before = String::new();
    let mut steal_before = BTreeMap::new();
    let mut measured_since = Instant::now();
    let mut iterations = Vec::with_capacity(args.cycles as usize);
    for cycle in 0..args.warmup + args.cycles {
        if stop.load(Ordering::SeqCst) {
            break;
        }
        supervisor.poll()?;
        let id = monotonic_ns();
        if cycle == args.warmup {
            from = id;
            observed = observe(supervisor);
            loadavg_before = loadavg();
            steal_before = steal_ms_by_cpu();
            measured_since = Instant::now();
        }
        let scene = cycle as usize % frames.len();
        if cycle >= args.warmup {
            cycles.insert(id, (cycle - args.warmup, scene));
        }
        ports.publish(&frames[scene], id)?;
        if let Some(n) = ports.await_action(id, timeout, from, &mut stages)? {
            lost_in_a_row = 0;
            if cycle >= args.warmup {
                iterations.push(n);
            }
        } else {
            lost += u64::from(cycle >= args.warmup);
            lost_in_a_row += 1;
            tracing::warn!(cycle, "no action within {:?}", timeout);
            anyhow::ensure!(
                lost_in_a_row < 3,
                "three cycles in a row without an action; the processes' logs are in {}",
                args.out.join("logs").display()
            );
        }
        if !gap.is_zero() {
            std::thread::sleep(gap);
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    // The planner reports its stages just after its action: collect the last ones.
    let settle_until = Instant::now() + Duration::from_millis(500);
    while Instant::now() < settle_until {
        ports.drain_stats(from, &mut stages)?;
        std::thread::sleep(Duration::from_millis(20));
    }
    Ok(Measured {
        lost_cycles: lost,
        observed,
        loadavg_before,
        loadavg_after: loadavg(),
        wall_s: measured_since.elapsed().as_secs_f64(),
        stages: stages.rows(),
        missed_frames: stages.missed_frames(&cycles),
        windows: stages.windows(&cycles),
        steal_ms: steal_ms_by_cpu()
            .into_iter()
            .map(|(cpu, ms)| (cpu, ms - steal_before.get(&cpu).copied().unwrap_or(ms)))
            .collect(),
        solver: SolverRow::of(&iterations),
    })
}

fn format_report(r: &Report) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "{} cycles ({} lost), {} warm-up; load: {} busy-loop thread(s){}; policy {}, perception \
         {}; budgets sampler {} ms, planner {} ms; a miss is over budget + {} ms; {:.0} s",
        r.cycles,
        r.lost_cycles,
        r.warmup,
        r.load_threads,
        if r.load_cpus.is_empty() {
            String::new()
        } else {
            format!(" on CPUs {}", realtime::format_cpu_list(&r.load_cpus))
        },
        r.policy,
        r.perception,
        r.sampler_budget_ms,
        r.planner_budget_ms,
        r.tolerance_ms,
        r.wall_s
    );
    for o in &r.observed {
        let _ = writeln!(
            out,
            "  {:<8} pid {:<7} {} {} on CPUs {}, {} KiB mapped locked, {} KiB resident",
            o.process,
            o.pid,
            o.policy,
            o.priority,
            o.cpus,
            o.locked_kib.map_or("?".into(), |k| k.to_string()),
            o.resident_kib.map_or("?".into(), |k| k.to_string())
        );
    }
    let _ = writeln!(
        out,
        "  solver: {} of {} actions planned, iterations per action mean {:.1}, median {:.1}",
        r.solver.solved, r.solver.actions, r.solver.mean_iterations, r.solver.median_iterations
    );
    if r.missed_by_scene.iter().any(|&n| n > 0) {
        let _ = writeln!(
            out,
            "  frames over a budget, by scene: {:?} (their stages: misses.jsonl)",
            r.missed_by_scene
        );
    }
    if let Some(p) = &r.probe {
        let l = &p.latency;
        let _ = writeln!(
            out,
            "  probe on CPU {} (FIFO {}): {} wake-ups, p50 {:.3} / p99 {:.3} / p99.99 {:.3} / max \
             {:.3} ms late; {} stalls over {} ms",
            p.cpu,
            p.priority,
            l.wakeups,
            l.p50_ms,
            l.p99_ms,
            l.p9999_ms,
            l.max_ms,
            p.stalls,
            p.threshold_ms
        );
        for (process, m) in &p.misses {
            let _ = writeln!(
                out,
                "    {process}: {} frames over budget, {} of them within it without the \
                 machine's stalls; {} frames held a stall of 1 ms or more",
                m.missed, m.within_budget_without_stalls, m.frames_with_a_stall_over_1_ms
            );
        }
    }
    if !r.steal_ms.is_empty() {
        let steal: Vec<String> = r
            .steal_ms
            .iter()
            .map(|(cpu, ms)| format!("CPU {cpu} {ms:.0} ms"))
            .collect();
        let _ = writeln!(out, "  stolen by the hypervisor: {}", steal.join(", "));
    }
    let restarted: u32 = r.restarts.values().sum();
    if restarted > 0 {
        let _ = writeln!(out, "  restarts: {:?}", r.restarts);
    }
    let _ = writeln!(
        out,
        "  loadavg before {} / after {}\n\n{:<24} {:>9} {:>7} {:>7} {:>9} {:>9} {:>9}",
        r.loadavg_before,
        r.loadavg_after,
        "stage",
        "budget",
        "cycles",
        "misses",
        "p50 ms",
        "p99 ms",
        "max ms"
    );
    for s in &r.stages {
        let _ = writeln!(
            out,
            "{:<24} {:>9} {:>7} {:>7} {:>9.2} {:>9.2} {:>9.2}",
            s.stage,
            if s.budget_ms > 0.0 {
                format!("{} ms", s.budget_ms)
            } else {
                "-".into()
            },
            s.cycles,
            s.misses.map_or("-".into(), |m| m.to_string()),
            s.p50_ms,
            s.p99_ms,
            s.max_ms
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::{SolverRow, Stages, explain, parse_steal_ms};
    use crate::wakeup;
    use jumble_types::messages::StageSample;
    use std::collections::{BTreeMap, HashMap};

    #[test]
    fn a_frame_over_its_budget_is_listed_with_every_stage_it_reported() {
        let mut stages = Stages {
            tolerance_ns: 1_000,
            by_name: BTreeMap::new(),
            by_frame: HashMap::new(),
            missed: BTreeMap::new(),
            answered: HashMap::new(),
        };
        let budget = 20_000_000;
        for (frame, total) in [(7u64, 19_000_000u64), (8, 20_000_500), (9, 25_000_000)] {
            stages.record(&StageSample::new(frame, "sampler.preprocess", 4_000_000, 0));
            stages.record(&StageSample::new(frame, "sampler.total", total, budget));
        }
        // Frame 10 missed but was not measured (a warm-up frame): not listed.
        stages.record(&StageSample::new(10, "sampler.total", 30_000_000, budget));
        let cycles = HashMap::from([(7, (0, 0)), (8, (1, 1)), (9, (2, 2))]);
        let missed = stages.missed_frames(&cycles);
        assert_eq!(missed.len(), 1, "within the tolerance is no miss");
        let f = &missed[0];
        assert_eq!((f.cycle, f.scene), (2, 2));
        assert_eq!(f.missed, ["sampler.total"]);
        assert_eq!(f.stages_ms["sampler.preprocess"], 4.0);
        assert_eq!(f.stages_ms["sampler.total"], 25.0);
    }

    #[test]
    fn each_answered_frame_has_a_sampler_and_a_planner_window_and_its_overrun() {
        let mut stages = Stages {
            tolerance_ns: 0,
            by_name: BTreeMap::new(),
            by_frame: HashMap::new(),
            missed: BTreeMap::new(),
            answered: HashMap::new(),
        };
        // Frame 100 ms: sampler 30 ms, planner 210 ms of a 200 ms budget, action at 400 ms.
        let (ms, budget) = (1_000_000u64, 200_000_000u64);
        let id = 100 * ms;
        stages.record(&StageSample::new(id, "sampler.total", 30 * ms, 100 * ms));
        stages.record(&StageSample::new(id, "planner.total", 210 * ms, budget));
        stages.answered.insert(id, 400 * ms);
        // Frame 500 ms: not answered, so no window.
        stages.record(&StageSample::new(
            500 * ms,
            "planner.total",
            10 * ms,
            budget,
        ));
        let cycles = HashMap::from([(id, (0, 0)), (500 * ms, (1, 1))]);
        let windows = stages.windows(&cycles);
        assert_eq!(windows.len(), 2, "{windows:?}");
        let (sampler, planner) = (windows[0], windows[1]);
        assert_eq!(
            (sampler.process, sampler.from_ns, sampler.to_ns),
            ("sampler", 100 * ms, 190 * ms)
        );
        assert_eq!(sampler.over_ms, None);
        assert_eq!(
            (planner.process, planner.from_ns, planner.to_ns),
            ("planner", 190 * ms, 400 * ms)
        );
        assert!((planner.over_ms.expect("missed") - 10.0).abs() < 1e-9);

        // A probe that stalled 12 ms in the planner's window explains its miss; 8 ms would not.
        for (late_ms, explained) in [(12u64, 1u64), (8, 0)] {
            let record = wakeup::ProbeRecord {
                latency: wakeup::WakeupLatency::default(),
                threshold_ms: 0.1,
                stalls: vec![wakeup::Stall {
                    due_ns: 300 * ms,
                    late_ns: late_ms * ms,
                }],
                stalls_not_kept: 0,
            };
            let (misses, stalled) = explain(&record, &windows);
            let planner = &misses["planner"];
            assert_eq!(planner.missed, 1);
            assert_eq!(
                planner.within_budget_without_stalls, explained,
                "{late_ms} ms"
            );
            assert_eq!(planner.frames_with_a_stall_over_1_ms, 1);
            assert_eq!(misses["sampler"].missed, 0);
            assert_eq!(misses["sampler"].frames_with_a_stall_over_1_ms, 0);
            assert_eq!(stalled[&(id, "planner")].total, late_ms as f64);
        }
    }

    #[test]
    fn steal_is_read_per_cpu_from_proc_stat() {
        let stat = "cpu  10 0 5 100 0 0 0 7 0 0\n\
                    cpu0 5 0 2 50 0 0 0 3 0 0\n\
                    cpu1 5 0 3 50 0 0 0 4 0 0\n\
                    intr 12345\n";
        let steal = parse_steal_ms(stat, 100.0);
        assert_eq!(steal, BTreeMap::from([(0, 30.0), (1, 40.0)]));
        assert!(
            parse_steal_ms("cpu0 1 2\n", 100.0).is_empty(),
            "a short line"
        );
    }

    #[test]
    fn the_solver_row_counts_planned_actions_and_summarises_their_iterations() {
        let row = SolverRow::of(&[0, 10, 30, 20]);
        assert_eq!((row.actions, row.solved), (4, 3));
        assert_eq!(row.mean_iterations, 15.0);
        assert_eq!(row.median_iterations, 15.0);
        let none = SolverRow::of(&[]);
        assert_eq!(
            (none.actions, none.mean_iterations, none.median_iterations),
            (0, 0.0, 0.0)
        );
    }
}
