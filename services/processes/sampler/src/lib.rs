//! The belief sampler process: per camera frame, patches and pair probabilities, composition
//! particles, published on `belief/particles` within the sampler's budget.
//!
//! Perception modes: `oracle` builds the patches and the single composition from the
//! ground-truth labels of the simulator (an upper bound for the experiments). The learned
//! oversegmentation and the MCMC over compositions plug in behind the same message.

pub mod belief;
pub mod patches;

use anyhow::Context;
use jumble_types::belief::{
    BeliefCounts, BeliefHeader, HiddenRecord, MAX_PARTICLES, ParticleRecord, PerceptionMode,
    pair_index, sections_mut,
};
use jumble_ipc::{self as ipc, Ipc, IpcContext};
use jumble_types::messages::{CameraHeader, WIRE_VERSION};
use jumble_types::services::{self, Deployment};
use jumble_ipc::StatsReporter;
use jumble_types::time::monotonic_ns;
use patches::{NO_PATCH, PatchSet, build_patches};
use serde::{Deserialize, Serialize};
use std::time::{Duration, Instant};

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Perception {
    /// Patches and one composition from the simulator's ground truth (an upper bound).
    Oracle,
    /// Oversegmentation, learned pair probabilities and the MCMC over compositions.
    Learned,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SamplerConfig {
    pub perception: Perception,
    /// Hard budget per frame (ms), from the frame's arrival to the belief's publication.
    pub budget_ms: f64,
    /// Of the budget, this much (ms) is kept for writing and publishing the message after the
    /// MCMC stops.
    pub publish_reserve_ms: f64,
    /// Oracle mode: patches with fewer points are dropped (slivers at object borders).
    pub min_patch_points: usize,
    /// Learned mode: the oversegmentation.
    pub segmentation: jumble_perception::PerceptionConfig,
    /// Learned mode: the pair model file (JSON); the model shipped in the repository when absent.
    pub pair_model: Option<std::path::PathBuf>,
    /// Learned mode: MCMC, conditioning and hallucination.
    pub belief: belief::BeliefConfig,
}

impl Default for SamplerConfig {
    fn default() -> Self {
        SamplerConfig {
            perception: Perception::Learned,
            budget_ms: 100.0,
            publish_reserve_ms: 10.0,
            min_patch_points: 20,
            segmentation: jumble_perception::PerceptionConfig::default(),
            pair_model: None,
            belief: belief::BeliefConfig::default(),
        }
    }
}

/// One weighted composition: the hypothesis label of every patch.
#[derive(Clone, Debug, PartialEq)]
pub struct Particle {
    pub weight: f32,
    pub labels: Vec<u16>,
    pub hidden: Vec<HiddenRecord>,
}

/// The oracle's composition: ground truth makes every patch one object, so the single particle
/// labels each patch as its own hypothesis and every pair probability is 0.
pub fn oracle_particle(n_patches: usize) -> Particle {
    Particle {
        weight: 1.0,
        labels: (0..n_patches as u16).collect(),
        hidden: Vec::new(),
    }
}

/// Quality report of the sampler for the header.
#[derive(Clone, Copy, Debug, Default)]
pub struct SamplerReport {
    pub samples_drawn: u64,
    pub min_ess: f32,
    pub coalesced: bool,
    pub deadline_missed: bool,
    pub elapsed_ms: f32,
}

pub struct SamplerArgs {
    pub deployment: Deployment,
    pub config: SamplerConfig,
    /// The planner's grasp model: the history conditioning must judge grasps as it does.
    pub grasp: jumble_grasp::GraspModelConfig,
}

pub fn run(args: SamplerArgs) -> anyhow::Result<()> {
    let SamplerArgs {
        deployment: d,
        config,
        grasp,
    } = args;
    let mut perception = match config.perception {
        Perception::Oracle => None,
        Perception::Learned => {
            let model = match &config.pair_model {
                Some(path) => jumble_perception::PairModel::load(path)?,
                None => jumble_perception::PairModel::embedded()?,
            };
            Some(jumble_perception::Perception::new(
                config.segmentation.clone(),
                model,
            )?)
        }
    };
    let node = ipc::node(&d, "sampler")?;
    let history_sub = ipc::history(&node, &d)?
        .subscriber_builder()
        .create()
        .ctx(|| "history subscriber".into())?;
    let mut history: Vec<jumble_types::messages::HistoryEntry> = Vec::new();
    let mut history_episode = u32::MAX;
    let camera_sub = ipc::camera(&node, &d)?
        .subscriber_builder()
        .create()
        .ctx(|| "camera subscriber".into())?;
    let labels_sub = ipc::labels(&node, &d)?
        .subscriber_builder()
        .create()
        .ctx(|| "labels subscriber".into())?;
    let camera_listener = ipc::listener(&node, &d, services::CAMERA_POINTS)?;
    let belief_pub = ipc::belief_publisher(&ipc::belief(&node, &d)?)?;
    let belief_notifier = ipc::notifier(&node, &d, services::BELIEF_PARTICLES)?;
    let mut stats = StatsReporter::new(&node, &d, "sampler")?;
    let mut labels: Option<(u64, Vec<u16>)> = None;
    let mut dropped_frames = 0u64;

    while ipc::wait(&node, &camera_listener, Duration::from_millis(200)) {
        while let Some(sample) = history_sub.receive().ctx(|| "receive history".into())? {
            let h = *sample.user_header();
            let entries = sample.payload();
            if h.validate(entries.len()).is_ok() && entries.iter().all(|e| e.validate().is_ok()) {
                history = entries.to_vec();
                history_episode = h.episode;
            } else {
                tracing::warn!("dropped a malformed grasp history");
            }
        }
        while let Some(sample) = labels_sub.receive().ctx(|| "receive labels".into())? {
            let h = *sample.user_header();
            match h.validate(sample.payload().len()) {
                Ok(()) => labels = Some((h.frame_id, sample.payload().to_vec())),
                Err(e) => tracing::warn!(error = %e, "dropped malformed labels"),
            }
        }
        // Only the newest frame matters: older ones in the buffer are skipped.
        let mut newest = None;
        while let Some(sample) = camera_sub.receive().ctx(|| "receive frame".into())? {
            newest = Some(sample);
        }
        let Some(frame) = newest else { continue };
        let started = Instant::now();
        let header = *frame.user_header();
        if let Err(e) = header.validate(frame.payload().len()) {
            dropped_frames += 1;
            tracing::warn!(error = %e, dropped_frames, "dropped a malformed camera frame");
            continue;
        }
        let points = frame.payload();
        if !points.iter().any(|p| p.is_valid()) {
            dropped_frames += 1;
            tracing::warn!(
                frame = header.frame_id,
                dropped_frames,
                "dropped a frame without a single valid return"
            );
            continue;
        }
        let _span = tracing::info_span!("sampler.frame", frame = header.frame_id).entered();
        let episode_history: &[jumble_types::messages::HistoryEntry] =
            if history_episode == header.episode {
                &history
            } else {
                &[]
            };
        let (set, pairs, particles, report, mode) = match perception.as_mut() {
            None => {
                let patch_map: Vec<u16> = match &labels {
                    Some((id, l)) if *id == header.frame_id && l.len() == points.len() => l
                        .iter()
                        .map(|&o| if o == 0 { NO_PATCH } else { o - 1 })
                        .collect(),
                    _ => {
                        tracing::warn!(
                            frame = header.frame_id,
                            "oracle perception needs ground-truth labels for this frame; skipped"
                        );
                        continue;
                    }
                };
                let t = Instant::now();
                let set = build_patches(
                    points,
                    header.width as usize,
                    &patch_map,
                    &header.world_from_camera,
                    &header.workspace,
                    config.min_patch_points,
                );
                stats.record(header.frame_id, "patches", t, 0.0);
                let particles = vec![oracle_particle(set.patches.len())];
                let pairs =
                    vec![0.0f32; set.patches.len() * set.patches.len().saturating_sub(1) / 2];
                let elapsed_ms = started.elapsed().as_secs_f64() * 1e3;
                let report = SamplerReport {
                    samples_drawn: 1,
                    min_ess: 1.0,
                    coalesced: true,
                    deadline_missed: elapsed_ms > config.budget_ms,
                    elapsed_ms: elapsed_ms as f32,
                };
                (set, pairs, particles, report, PerceptionMode::Oracle)
            }
            Some(p) => {
                let deadline = started
                    + Duration::from_secs_f64(
                        (config.budget_ms - config.publish_reserve_ms).max(1.0) / 1e3,
                    );
                let out = match p.process(&jumble_types::CameraFrame {
                    points,
                    width: header.width as usize,
                    height: header.height as usize,
                    world_from_camera: header.world_from_camera,
                    workspace: header.workspace,
                    table_z: header.table_z,
                }) {
                    Ok(out) => out,
                    Err(e) => {
                        dropped_frames += 1;
                        tracing::warn!(error = %e, dropped_frames, "perception failed on a frame; dropped");
                        continue;
                    }
                };
                let t = &out.timings;
                stats.record_ns(
                    header.frame_id,
                    "preprocess",
                    (t.preprocess_ms * 1e6) as u64,
                    0.0,
                );
                stats.record_ns(header.frame_id, "normals", (t.normals_ms * 1e6) as u64, 0.0);
                stats.record_ns(
                    header.frame_id,
                    "segmentation",
                    (t.segment_ms * 1e6) as u64,
                    0.0,
                );
                stats.record_ns(header.frame_id, "graph", (t.graph_ms * 1e6) as u64, 0.0);
                stats.record_ns(header.frame_id, "pairs", (t.pairs_ms * 1e6) as u64, 0.0);
                if out.truncated {
                    tracing::warn!(
                        patches = out.dropped_patches,
                        connections = out.dropped_connections,
                        "frame exceeds the belief message caps; the smallest patches were dropped"
                    );
                }
                let mut set = build_patches(
                    points,
                    header.width as usize,
                    &out.patch_of_pixel,
                    &header.world_from_camera,
                    &header.workspace,
                    1,
                );
                if set.patches.len() != out.n_patches() {
                    dropped_frames += 1;
                    tracing::warn!(
                        got = set.patches.len(),
                        want = out.n_patches(),
                        "patch renumbering mismatch; frame dropped"
                    );
                    continue;
                }
                // The oversegmentation's border statistics bridge dropout gaps: use them.
                for (rec, info) in set.patches.iter_mut().zip(&out.patches) {
                    rec.border_total = info.border_total;
                    rec.border_occluded = info.border_occluded.min(info.border_total);
                }
                set.edges = out.connections.clone();
                set.dropped = out.dropped_patches;
                let seed = header.frame_id;
                let sampled = belief::sample_belief(
                    &set,
                    &out.pair_probabilities,
                    &out.connections,
                    episode_history,
                    &grasp,
                    &header.world_from_camera,
                    &header.workspace,
                    header.table_z,
                    &config.belief,
                    seed,
                    deadline,
                );
                // A frame the belief cannot be built for is dropped, not a crash loop.
                let (particles, mut report, timings) = match sampled {
                    Ok(s) => s,
                    Err(e) => {
                        dropped_frames += 1;
                        tracing::warn!(error = %format!("{e:#}"), dropped_frames, "belief sampling failed; frame dropped");
                        continue;
                    }
                };
                stats.record_ns(header.frame_id, "mcmc", (timings.mcmc_ms * 1e6) as u64, 0.0);
                stats.record_ns(
                    header.frame_id,
                    "conditioning",
                    (timings.condition_ms * 1e6) as u64,
                    0.0,
                );
                stats.record_ns(
                    header.frame_id,
                    "hallucination",
                    (timings.hallucinate_ms * 1e6) as u64,
                    0.0,
                );
                report.elapsed_ms = (started.elapsed().as_secs_f64() * 1e3) as f32;
                report.deadline_missed |= report.elapsed_ms as f64 > config.budget_ms;
                (
                    set,
                    out.pair_probabilities,
                    particles,
                    report,
                    PerceptionMode::Learned,
                )
            }
        };
        drop(frame);
        publish_belief(
            &belief_pub,
            &header,
            &set,
            &pairs,
            &particles,
            mode,
            &report,
        )
        .with_context(|| format!("publish belief for frame {}", header.frame_id))?;
        belief_notifier.notify().ctx(|| "notify belief".into())?;
        stats.record(header.frame_id, "total", started, config.budget_ms);
        stats.flush(header.frame_id)?;
    }
    tracing::info!(dropped_frames, "sampler shutting down");
    Ok(())
}

/// Write one belief message straight into shared memory.
pub fn publish_belief(
    publisher: &iceoryx2::port::publisher::Publisher<Ipc, [u8], BeliefHeader>,
    frame: &CameraHeader,
    set: &PatchSet,
    pairs: &[f32],
    particles: &[Particle],
    perception: PerceptionMode,
    report: &SamplerReport,
) -> anyhow::Result<()> {
    let n = set.patches.len();
    let particles = &particles[..particles.len().min(MAX_PARTICLES)];
    let counts = BeliefCounts {
        patches: n,
        points: set.points.len(),
        edges: set.edges.len(),
        particles: particles.len(),
        hidden: particles.iter().map(|p| p.hidden.len()).sum(),
    };
    anyhow::ensure!(
        pairs.len() == counts.pairs(),
        "pair probabilities: {} for {n} patches",
        pairs.len()
    );
    let (sections, bytes) = counts.layout()?;
    let sample = publisher
        .loan_slice_uninit(bytes)
        .ctx(|| "loan belief".into())?;
    let mut sample = sample.write_from_fn(|_| 0u8);
    {
        let s = sections_mut(sample.payload_mut(), &sections)?;
        s.patches.copy_from_slice(&set.patches);
        s.points.copy_from_slice(&set.points);
        s.pairs.copy_from_slice(pairs);
        s.edges.copy_from_slice(&set.edges);
        let total: f64 = particles.iter().map(|p| p.weight as f64).sum();
        let mut hidden_at = 0usize;
        for (k, p) in particles.iter().enumerate() {
            anyhow::ensure!(
                p.labels.len() == n,
                "particle {k} labels {} patches, the frame has {n}",
                p.labels.len()
            );
            let n_hyp = p.labels.iter().map(|&l| l as usize + 1).max().unwrap_or(0);
            s.particles[k] = ParticleRecord {
                weight: if total > 0.0 {
                    (p.weight as f64 / total) as f32
                } else {
                    1.0 / particles.len() as f32
                },
                n_hypotheses: n_hyp as u16,
                n_hidden: p.hidden.len() as u16,
                hidden_start: hidden_at as u32,
            };
            s.labels[k * n..(k + 1) * n].copy_from_slice(&p.labels);
            s.hidden[hidden_at..hidden_at + p.hidden.len()].copy_from_slice(&p.hidden);
            hidden_at += p.hidden.len();
        }
    }
    let best = particles
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.weight.total_cmp(&b.1.weight))
        .map_or(0, |(k, _)| k as u32);
    *sample.user_header_mut() = BeliefHeader {
        version: WIRE_VERSION,
        n_patches: n as u32,
        n_points: counts.points as u32,
        n_edges: counts.edges as u32,
        n_particles: counts.particles as u32,
        n_hidden: counts.hidden as u32,
        best_particle: best,
        perception: perception as u8,
        coalesced: u8::from(report.coalesced),
        deadline_missed: u8::from(report.deadline_missed),
        truncated: u8::from(set.dropped > 0),
        frame_id: frame.frame_id,
        capture_ns: frame.capture_ns,
        published_ns: monotonic_ns(),
        samples_drawn: report.samples_drawn,
        min_ess: report.min_ess,
        elapsed_ms: report.elapsed_ms,
        width: frame.width,
        height: frame.height,
        world_from_camera: frame.world_from_camera,
        workspace: frame.workspace,
        table_z: frame.table_z,
        episode: frame.episode,
        step: frame.step,
        _pad: 0,
        sections,
    };
    sample.send().ctx(|| "send belief".into())?;
    Ok(())
}

/// P(same object) of patches `i` and `j` in a packed pair array.
pub fn pair(pairs: &[f32], n: usize, i: usize, j: usize) -> f32 {
    pairs[pair_index(n, i, j)]
}
