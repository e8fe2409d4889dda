//! `jumble run`: start the five processes, supervise them, drive the simulated experiment, and
//! write the run directory (steps.jsonl, summary.json, trace.json, frames/, logs/).

use crate::config::{JumbleConfig, TaskArg};
use crate::supervisor::Supervisor;
use anyhow::Context;
use jumble_types::{Destination, GraspStatus, Task};
use jumble_types::belief::{BeliefHeader, BeliefView};
use jumble_ipc::{self as ipc, IpcContext};
use jumble_types::messages::EpisodeRequest;
use jumble_types::messages::{CameraHeader, HistoryEntry, PlanAction, PolicyKind, WIRE_VERSION, decode_reason};
use jumble_types::services::{self, Deployment};
use jumble_types::{PointXYZRGB, messages::StageSample};
use serde_json::{Value, json};
use std::collections::{BTreeMap, VecDeque};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum PerceptionArg {
    /// Ground-truth patches and composition (an upper bound).
    Oracle,
    /// Oversegmentation, learned pair probabilities, MCMC over compositions.
    Learned,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum PolicyArg {
    /// Greedy on the most likely composition.
    BestSegmentation,
    /// Greedy on the expected immediate reward over the belief.
    MaximumUtility,
    /// Multistep planning on the manipulation POMDP.
    Pomdp,
    /// The POMDP with hidden objects hallucinated behind occluders.
    PomdpHallucination,
}

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Configuration file (TOML); the built-in defaults when absent.
    #[arg(long)]
    pub config: Option<PathBuf>,
    #[arg(long, value_enum)]
    pub task: Option<TaskArg>,
    #[arg(long)]
    pub episodes: Option<u32>,
    #[arg(long)]
    pub seed: Option<u64>,
    #[arg(long, value_enum)]
    pub perception: Option<PerceptionArg>,
    #[arg(long, value_enum)]
    pub policy: Option<PolicyArg>,
    /// The run directory (created; must not already hold a run).
    #[arg(long, default_value = "runs/latest")]
    pub out: PathBuf,
    /// Do not write a PNG per step.
    #[arg(long)]
    pub no_frames: bool,
    /// Also record every camera frame as PCD (with a calibration sidecar) into this directory,
    /// for `jumble sensor --replay`.
    #[arg(long)]
    pub record: Option<PathBuf>,
}

/// The frames, beliefs and actions of the last few frames, kept to draw the step pictures.
#[derive(Default)]
struct Recent {
    frames: VecDeque<(CameraHeader, Vec<PointXYZRGB>)>,
    beliefs: VecDeque<(BeliefHeader, Vec<u128>, usize)>,
    actions: VecDeque<PlanAction>,
}

const RECENT: usize = 4;

fn push<T>(q: &mut VecDeque<T>, v: T) {
    if q.len() == RECENT {
        q.pop_front();
    }
    q.push_back(v);
}

pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let _t = crate::telemetry::init("run", None)?;
    let mut config = JumbleConfig::load(args.config.as_deref())?;
    if let Some(t) = args.task {
        config.experiment.task = t;
    }
    if let Some(n) = args.episodes {
        anyhow::ensure!(n > 0, "--episodes must be at least 1");
        config.experiment.episodes = n;
    }
    if let Some(s) = args.seed {
        config.experiment.seed = s;
    }
    match args.perception {
        Some(PerceptionArg::Oracle) => {
            config.sampler.perception = jumble_sampler::Perception::Oracle
        }
        Some(PerceptionArg::Learned) => {
            config.sampler.perception = jumble_sampler::Perception::Learned
        }
        None => {}
    }
    match args.policy {
        Some(PolicyArg::BestSegmentation) => config.planner.policy = PolicyKind::BestSegmentation,
        Some(PolicyArg::MaximumUtility) => config.planner.policy = PolicyKind::MaximumUtility,
        Some(PolicyArg::Pomdp) => config.planner.policy = PolicyKind::Pomdp,
        Some(PolicyArg::PomdpHallucination) => {
            config.planner.policy = PolicyKind::PomdpHallucination
        }
        None => {}
    }
    if config.planner.policy == PolicyKind::PomdpHallucination {
        // The hidden objects come from the sampler's occlusion model (Sec. IV-D).
        anyhow::ensure!(
            config.sampler.perception == jumble_sampler::Perception::Learned,
            "policy pomdp-hallucination needs --perception learned: the oracle belief carries \
             no hidden-object model"
        );
        config.sampler.belief.hallucinate = true;
    }
    if args.no_frames {
        config.experiment.frames = false;
    }
    config.planner.task = match config.experiment.task {
        TaskArg::Clearing => Task::Clearing,
        TaskArg::Search => Task::Search,
    };
    config.control.max_moves = match config.experiment.task {
        TaskArg::Clearing => config.sim.episode.clearing_max_moves,
        TaskArg::Search => config.sim.episode.search_max_moves,
    };
    // A deployment of its own: two runs (or tests) on one machine never share memory.
    let base: String = config.deployment.name.chars().take(20).collect();
    config.deployment =
        Deployment::new(format!("{base}-{}", std::process::id())).map_err(anyhow::Error::msg)?;
    config.validate()?;

    let out = args.out.clone();
    if out.join("steps.jsonl").exists() {
        anyhow::bail!(
            "{} already holds a run (steps.jsonl); choose another --out or remove it",
            out.display()
        );
    }
    for sub in ["logs", "trace", "frames"] {
        std::fs::create_dir_all(out.join(sub))
            .with_context(|| format!("create {}", out.join(sub).display()))?;
    }
    let config_path = out.join("config.toml");
    std::fs::write(&config_path, config.to_toml()?)
        .with_context(|| format!("write {}", config_path.display()))?;

    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        ctrlc::set_handler(move || stop.store(true, Ordering::SeqCst))
            .context("install the Ctrl-C handler")?;
    }
    let d = config.deployment.clone();
    let mut sup = Supervisor::start(&out, &config_path, &d, args.record.as_deref(), stop.clone())?;
    let result = drive(&config, &d, &out, &mut sup, &stop);
    let restarts = sup.restarts();
    sup.shutdown();
    let cleaned = ipc::cleanup_dead_nodes(&d).unwrap_or(0);
    let leftovers = remove_shm_debris(&d);
    if cleaned > 0 || leftovers > 0 {
        tracing::info!(cleaned, leftovers, "cleaned up shared memory");
    }
    merge_traces(&out.join("trace"), &out.join("trace.json"))
        .unwrap_or_else(|e| tracing::warn!(error = %e, "trace merge"));
    let episodes = result?;
    write_summary(&out, &episodes, &restarts)?;
    if stop.load(Ordering::SeqCst) {
        eprintln!(
            "interrupted: wrote the {} finished episodes to {}",
            episodes.len(),
            out.display()
        );
        return Ok(ExitCode::from(130));
    }
    let rewards: Vec<f64> = episodes.iter().map(|e| e.reward).collect();
    let mean = rewards.iter().sum::<f64>() / rewards.len().max(1) as f64;
    println!(
        "{} episodes, mean reward {mean:.3}; run directory {}",
        episodes.len(),
        out.display()
    );
    Ok(ExitCode::SUCCESS)
}

#[derive(Clone, Debug)]
struct EpisodeResult {
    reward: f64,
    steps: u32,
    end: String,
}

fn drive(
    config: &JumbleConfig,
    d: &Deployment,
    out: &Path,
    sup: &mut Supervisor,
    stop: &AtomicBool,
) -> anyhow::Result<Vec<EpisodeResult>> {
    let node = ipc::node_without_signal_handling(d, "run")?;
    let episode_client = ipc::episode(&node, d)?
        .client_builder()
        .create()
        .ctx(|| "episode client".into())?;
    let hardware_inbox = ipc::notifier(&node, d, services::ARM_GRASP)?;
    let history_sub = ipc::history(&node, d)?
        .subscriber_builder()
        .create()
        .ctx(|| "history subscriber".into())?;
    let camera_sub = ipc::camera(&node, d)?
        .subscriber_builder()
        .create()
        .ctx(|| "camera subscriber".into())?;
    let belief_sub = ipc::belief(&node, d)?
        .subscriber_builder()
        .create()
        .ctx(|| "belief subscriber".into())?;
    let action_sub = ipc::action(&node, d)?
        .subscriber_builder()
        .create()
        .ctx(|| "action subscriber".into())?;
    let mut stats_subs = Vec::new();
    for p in services::PROCESSES {
        stats_subs.push(
            ipc::stats(&node, d, p)?
                .subscriber_builder()
                .create()
                .ctx(|| format!("stats/{p} subscriber"))?,
        );
    }
    let mut steps_file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(out.join("steps.jsonl"))
        .with_context(|| format!("open {}", out.join("steps.jsonl").display()))?;
    let task_code = match config.experiment.task {
        TaskArg::Clearing => 0,
        TaskArg::Search => 1,
    };
    let progress = indicatif::ProgressBar::new(config.experiment.episodes as u64);
    progress.set_style(
        indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} episodes  {msg}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let mut stage_samples: BTreeMap<u64, Vec<StageSample>> = BTreeMap::new();
    let mut recent = Recent::default();
    let mut results = Vec::new();

    for e in 0..config.experiment.episodes {
        if stop.load(Ordering::SeqCst) {
            break;
        }
        let seed = config
            .experiment
            .seed
            .wrapping_mul(1_000_003)
            .wrapping_add(e as u64);
        // Ask the simulated world for the scene; retry while the hardware (re)starts.
        let started = Instant::now();
        let reply = loop {
            anyhow::ensure!(!stop.load(Ordering::SeqCst), "interrupted");
            anyhow::ensure!(
                started.elapsed() < Duration::from_secs(120),
                "the hardware process never answered sim/episode"
            );
            sup.poll();
            let pending = episode_client
                .send_copy(EpisodeRequest {
                    version: WIRE_VERSION,
                    episode: e,
                    seed,
                    task: task_code,
                    _pad: 0,
                })
                .ctx(|| "send episode request".into())?;
            let _ = hardware_inbox.notify();
            let t = Instant::now();
            let mut got = None;
            while t.elapsed() < Duration::from_secs(5) && got.is_none() {
                if let Some(r) = pending.receive().ctx(|| "receive episode reply".into())? {
                    got = Some(*r.payload());
                }
                std::thread::sleep(Duration::from_millis(2));
            }
            if let Some(r) = got {
                break r;
            }
        };
        anyhow::ensure!(
            reply.ok == 1,
            "the simulated world could not start episode {e}: {}",
            decode_reason(&reply.reason)
        );
        tracing::info!(
            episode = e,
            objects = reply.objects,
            red = reply.red_objects,
            "episode started"
        );
        let mut written = 0usize;
        let mut reward = 0.0f64;
        let mut end = String::from("timeout");
        let episode_started = Instant::now();
        let mut done_at: Option<Instant> = None;
        'episode: loop {
            if stop.load(Ordering::SeqCst) {
                end = "interrupted".into();
                break;
            }
            if episode_started.elapsed().as_secs_f64() > config.experiment.episode_timeout_s {
                tracing::warn!(episode = e, "episode timed out");
                break;
            }
            sup.poll();
            std::thread::sleep(Duration::from_millis(5));
            for sub in &stats_subs {
                while let Some(s) = sub.receive().ctx(|| "receive stats".into())? {
                    for st in s.payload() {
                        if st.name().is_ok() {
                            stage_samples.entry(st.frame_id).or_default().push(*st);
                        }
                    }
                }
            }
            while stage_samples.len() > 256 {
                stage_samples.pop_first();
            }
            if config.experiment.frames {
                while let Some(f) = camera_sub.receive().ctx(|| "receive frame".into())? {
                    let h = *f.user_header();
                    if h.validate(f.payload().len()).is_ok() {
                        push(&mut recent.frames, (h, f.payload().to_vec()));
                    }
                }
                while let Some(b) = belief_sub.receive().ctx(|| "receive belief".into())? {
                    let bytes = b.payload();
                    let mut buf = vec![0u128; bytes.len().div_ceil(16)];
                    bytemuck::cast_slice_mut::<u128, u8>(&mut buf)[..bytes.len()]
                        .copy_from_slice(bytes);
                    push(&mut recent.beliefs, (*b.user_header(), buf, bytes.len()));
                }
                while let Some(a) = action_sub.receive().ctx(|| "receive action".into())? {
                    push(&mut recent.actions, *a.payload());
                }
            }
            let mut episode_done = false;
            let mut entries: Option<Vec<HistoryEntry>> = None;
            while let Some(h) = history_sub.receive().ctx(|| "receive history".into())? {
                let hh = *h.user_header();
                if hh.validate(h.payload().len()).is_err() || hh.episode != e {
                    continue;
                }
                entries = Some(h.payload().to_vec());
                episode_done |= hh.episode_done == 1;
            }
            if let Some(entries) = entries {
                for entry in entries.iter().skip(written) {
                    // Give the processes a moment to report this frame's stage timings.
                    let wait = Instant::now();
                    while wait.elapsed() < Duration::from_millis(300)
                        && !stage_samples.get(&entry.frame_id).is_some_and(|v| {
                            v.iter()
                                .any(|s| s.name().is_ok_and(|n| n.starts_with("control.")))
                        })
                    {
                        for sub in &stats_subs {
                            while let Some(s) = sub.receive().ctx(|| "receive stats".into())? {
                                for st in s.payload() {
                                    stage_samples.entry(st.frame_id).or_default().push(*st);
                                }
                            }
                        }
                        std::thread::sleep(Duration::from_millis(2));
                    }
                    let line = step_line(
                        entry,
                        stage_samples.get(&entry.frame_id).map_or(&[][..], |v| v),
                    );
                    writeln!(steps_file, "{line}").context("write steps.jsonl")?;
                    steps_file.flush().context("flush steps.jsonl")?;
                    reward += entry.reward as f64;
                    if config.experiment.frames {
                        let path = out
                            .join("frames")
                            .join(format!("e{:03}_s{:02}.png", entry.episode, entry.step));
                        if let Err(err) = draw_step(&recent, entry, &path) {
                            tracing::warn!(error = %err, "could not draw the step picture");
                        }
                    }
                    written += 1;
                    progress.set_message(format!(
                        "episode {e} step {} reward {reward:+.0}",
                        entry.step + 1
                    ));
                }
            }
            if episode_done {
                done_at.get_or_insert_with(Instant::now);
            }
            if done_at.is_some() {
                end = "done".into();
                break 'episode;
            }
        }
        progress.inc(1);
        results.push(EpisodeResult {
            reward,
            steps: written as u32,
            end,
        });
    }
    progress.finish_and_clear();
    Ok(results)
}

fn step_line(entry: &HistoryEntry, stages: &[StageSample]) -> Value {
    let mut latency = serde_json::Map::new();
    let mut missed = serde_json::Map::new();
    for s in stages {
        let Ok(name) = s.name() else { continue };
        latency.insert(name.to_string(), json!(s.duration_ns as f64 / 1e6));
        let process = name.split('.').next().unwrap_or(name).to_string();
        let was = missed
            .get(&process)
            .and_then(Value::as_bool)
            .unwrap_or(false);
        missed.insert(process, json!(was || s.missed == 1));
    }
    let status = GraspStatus::from_u8(entry.status).unwrap_or(GraspStatus::Fault);
    let destination = Destination::from_u8(entry.destination).unwrap_or(Destination::Away);
    json!({
        "episode": entry.episode,
        "step": entry.step,
        "frame_id": entry.frame_id,
        "action": {
            "kind": "grasp",
            "centre": entry.grasp.centre,
            "yaw": entry.grasp.yaw,
            "width": entry.grasp.width,
            "grasp_z": entry.grasp.grasp_z,
            "destination": destination.name(),
            "target_occlusion": entry.target_occlusion,
        },
        "outcome": status.name(),
        "moved_object": entry.moved_object,
        "reward": entry.reward,
        "latency_ms": latency,
        "deadline_missed": missed,
    })
}

fn draw_step(recent: &Recent, entry: &HistoryEntry, path: &Path) -> anyhow::Result<()> {
    let (header, points) = recent
        .frames
        .iter()
        .find(|(h, _)| h.frame_id == entry.frame_id)
        .context("the frame of this step was not kept")?;
    let camera = jumble_viz::camera_image(header.width, header.height, points)?;
    let mut img = camera.clone();
    // The learned mode also gets the paper's Fig. 11 panel: every patch coloured, the most
    // likely composition outlined, patch ids.
    let mut patches_panel = None;
    if let Some((bh, buf, len)) = recent
        .beliefs
        .iter()
        .find(|(h, _, _)| h.frame_id == entry.frame_id)
    {
        let bytes = &bytemuck::cast_slice::<u128, u8>(buf)[..*len];
        if let Ok(view) = BeliefView::parse(bh, bytes) {
            jumble_viz::draw_belief(&mut img, &view, view.header.best_particle as usize)?;
            if view.header.perception == jumble_types::belief::PerceptionMode::Learned as u8 {
                let mut panel = camera.clone();
                jumble_viz::draw_patches(&mut panel, &view)?;
                jumble_viz::draw_patch_ids(&mut panel, &view)?;
                patches_panel = Some(panel);
            }
        }
    }
    let grasp = recent
        .actions
        .iter()
        .find(|a| a.frame_id == entry.frame_id)
        .map_or(entry.grasp, |a| a.grasp);
    jumble_viz::draw_grasp(
        &mut img,
        &grasp,
        &header.intrinsics,
        &header.world_from_camera,
    );
    if let Some(panel) = patches_panel {
        img = jumble_viz::hstack(&img, &panel);
    }
    jumble_viz::save_png(&img, path)?;
    Ok(())
}

fn write_summary(
    out: &Path,
    episodes: &[EpisodeResult],
    restarts: &BTreeMap<String, u32>,
) -> anyhow::Result<()> {
    let steps = jumble_profiling::read_steps(out.join("steps.jsonl")).unwrap_or_default();
    let latency = jumble_profiling::summarize(&steps);
    let mut summary = jumble_profiling::summary_json(&latency);
    let rewards: Vec<f64> = episodes.iter().map(|e| e.reward).collect();
    let mean = rewards.iter().sum::<f64>() / rewards.len().max(1) as f64;
    if let Value::Object(map) = &mut summary {
        map.insert(
            "episodes".into(),
            json!(
                episodes
                    .iter()
                    .map(|e| json!({"reward": e.reward, "steps": e.steps, "end": e.end}))
                    .collect::<Vec<_>>()
            ),
        );
        map.insert("mean_reward".into(), json!(mean));
        map.insert("restarts".into(), json!(restarts));
    }
    let path = out.join("summary.json");
    std::fs::write(&path, serde_json::to_string_pretty(&summary)?)
        .with_context(|| format!("write {}", path.display()))?;
    if !steps.is_empty() {
        jumble_profiling::write_latency_svg(&out.join("latency.svg"), &steps).ok();
    }
    Ok(())
}

/// Shared-memory files of this deployment that survived its processes (there should be none).
fn remove_shm_debris(d: &Deployment) -> usize {
    let prefix = d.iceoryx_prefix();
    let mut removed = 0;
    for dir in ["/dev/shm", "/tmp/iceoryx2"] {
        let Ok(rd) = std::fs::read_dir(dir) else {
            continue;
        };
        for entry in rd.flatten() {
            if entry.file_name().to_string_lossy().starts_with(&prefix) {
                let p = entry.path();
                let ok = if p.is_dir() {
                    std::fs::remove_dir_all(&p).is_ok()
                } else {
                    std::fs::remove_file(&p).is_ok()
                };
                removed += usize::from(ok);
            }
        }
    }
    removed
}

/// Merge the per-process Chrome traces into one, on the shared monotonic clock.
fn merge_traces(dir: &Path, out: &Path) -> anyhow::Result<()> {
    let mut files: Vec<(String, u64, Vec<Value>)> = Vec::new();
    for entry in std::fs::read_dir(dir)?.flatten() {
        let path = entry.path();
        if path.extension().is_none_or(|x| x != "json") {
            continue;
        }
        let stem = path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        let start: u64 = std::fs::read_to_string(path.with_extension("start"))
            .ok()
            .and_then(|s| s.trim().parse().ok())
            .unwrap_or(0);
        let text = std::fs::read_to_string(&path)?;
        // A process killed with -9 leaves an unterminated array: close it.
        let events: Vec<Value> = serde_json::from_str(&text)
            .or_else(|_| {
                serde_json::from_str(&format!("{}]", text.trim_end().trim_end_matches(',')))
            })
            .unwrap_or_default();
        files.push((stem, start, events));
    }
    let t0 = files
        .iter()
        .map(|f| f.1)
        .filter(|&s| s > 0)
        .min()
        .unwrap_or(0);
    let mut merged = Vec::new();
    for (pid, (name, start, events)) in files.into_iter().enumerate() {
        let offset_us = start.saturating_sub(t0) as f64 / 1e3;
        merged.push(json!({"name": "process_name", "ph": "M", "pid": pid, "args": {"name": name}}));
        for mut ev in events {
            if let Value::Object(m) = &mut ev {
                if let Some(ts) = m.get("ts").and_then(Value::as_f64) {
                    m.insert("ts".into(), json!(ts + offset_us));
                }
                m.insert("pid".into(), json!(pid));
            }
            merged.push(ev);
        }
    }
    std::fs::write(out, serde_json::to_string(&merged)?)?;
    Ok(())
}
