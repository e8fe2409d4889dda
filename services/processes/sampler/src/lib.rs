//! The belief sampler process: per camera frame, patches and pair probabilities, composition
//! particles, published on `belief/particles` within the sampler's budget.
//!
//! Perception modes: `oracle` builds the patches and the single composition from the
//! ground-truth labels of the simulator (an upper bound for the experiments). The learned
//! oversegmentation and the MCMC over compositions plug in behind the same message.

pub mod belief;
pub mod publish;

use jumble_ipc::{self as ipc, Budget, LatestHistory, Process};
pub use jumble_perception::patches;
use jumble_types::CameraFrame;
use jumble_types::belief::{HiddenRecord, PerceptionMode, pair_index};
use jumble_types::messages::{CameraHeader, HistoryEntry};
use jumble_types::services::Deployment;
use patches::{NO_PATCH, PatchSet, build_patch_points, build_patches};
pub use publish::{EncodedBelief, encode_belief, publish_belief};
use serde::{Deserialize, Serialize};
use std::time::Duration;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Perception {
    /// Patches and one composition from the simulator's ground truth (an upper bound).
    Oracle,
    /// Oversegmentation, learned pair probabilities and the MCMC over compositions.
    Learned,
}

impl Perception {
    /// The name the configuration and the command line use.
    pub fn name(self) -> &'static str {
        match self {
            Perception::Oracle => "oracle",
            Perception::Learned => "learned",
        }
    }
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
    /// Learned mode: the pair model, `"in-domain"` (the default: shipped, trained on the
    /// bricks), `"transfer"` (shipped, trained on household objects) or a model file (JSON).
    /// Left out of a written config when it is the default, so that configs written before the
    /// named choice existed read (and hash) the same.
    #[serde(skip_serializing_if = "jumble_perception::PairModelChoice::is_in_domain")]
    pub pair_model: jumble_perception::PairModelChoice,
    /// Learned mode: MCMC, conditioning and hallucination.
    pub belief: belief::BeliefConfig,
    /// The camera's frame size [width, height] in pixels: the perception's buffers are made
    /// for it at start, so that the first frame's time goes to the MCMC and not to mapping
    /// pages. A larger frame grows them once on arrival. `jumble run` sets it to the simulated
    /// camera's; left out of a written config at its default.
    #[serde(skip_serializing_if = "is_default_frame_size")]
    pub frame_size: [u32; 2],
}

/// The frame size of the default (Kinect v1) camera.
pub const DEFAULT_FRAME_SIZE: [u32; 2] = [640, 480];

fn is_default_frame_size(size: &[u32; 2]) -> bool {
    *size == DEFAULT_FRAME_SIZE
}

impl Default for SamplerConfig {
    fn default() -> Self {
        SamplerConfig {
            perception: Perception::Learned,
            budget_ms: 100.0,
            publish_reserve_ms: 10.0,
            min_patch_points: 20,
            segmentation: jumble_perception::PerceptionConfig::default(),
            pair_model: jumble_perception::PairModelChoice::InDomain,
            belief: belief::BeliefConfig::default(),
            frame_size: DEFAULT_FRAME_SIZE,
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

/// One frame's belief, ready to be written into a message.
pub struct Belief {
    pub set: PatchSet,
    pub pairs: Vec<f32>,
    pub particles: Vec<Particle>,
    pub report: SamplerReport,
    pub mode: PerceptionMode,
}

/// How long a frame of the world after grasp k waits for the history that records grasp k
/// (control publishes it a moment after the arm answers; a recording's step may never come).
const HISTORY_WAIT: Duration = Duration::from_millis(100);

/// The sampler loop: for the newest valid camera frame, build the belief within `budget_ms`
/// and publish it; returns when the process is asked to terminate.
pub fn run(args: SamplerArgs) -> anyhow::Result<()> {
    let config = args.config;
    let mut stage = Stage::new(&config, args.grasp)?;
    let mut process = Process::open(&args.deployment, "sampler")?;
    let frames = process.subscribe(&ipc::CAMERA)?;
    let labels = process.subscribe(&ipc::LABELS)?;
    let mut history = LatestHistory::subscribe(&process)?;
    let beliefs = process.publish(&ipc::BELIEF)?;
    let mut truth: Option<(u64, Vec<u16>)> = None;

    while process.wait(&frames, Duration::from_millis(200)) {
        history.refresh(&mut process.drops)?;
        labels.drain(|sample| {
            let h = *sample.user_header();
            match h.validate(sample.payload().len()) {
                Ok(()) => truth = Some((h.frame_id, sample.payload().to_vec())),
                Err(e) => {
                    process.drops.record(labels.what(), e);
                }
            }
        })?;
        let Some(sample) = frames.take_newest()? else {
            continue;
        };
        let header = *sample.user_header();
        let (episode, steps) = (header.episode, header.step as usize);
        if !history.await_steps(&mut process, episode, steps, HISTORY_WAIT)? {
            tracing::debug!(
                frame = header.frame_id,
                steps,
                "the history of this frame's grasps did not arrive; conditioning on the older one"
            );
        }
        let budget = Budget::start(config.budget_ms);
        // Validates the header against the payload: a bad frame is dropped, never the end.
        let frame = match CameraFrame::from_header(&header, sample.payload()) {
            Ok(frame) => frame,
            Err(e) => {
                process.drops.record(frames.what(), e);
                continue;
            }
        };
        if !frame.points.iter().any(|p| p.is_valid()) {
            process
                .drops
                .record(frames.what(), "not a single valid return");
            continue;
        }
        let _span = tracing::info_span!("sampler.frame", frame = header.frame_id).entered();
        let work = FrameWork {
            header: &header,
            frame: &frame,
            history: history.for_episode(header.episode),
            truth: truth.as_ref(),
            budget,
        };
        let belief = match stage.belief(&work, &mut process.stats) {
            Ok(belief) => belief,
            Err(why) => {
                process.drops.record(frames.what(), why);
                continue;
            }
        };
        drop(sample);
        let published = std::time::Instant::now();
        match publish_belief(&beliefs.publisher, &header, &belief)? {
            Ok(()) => beliefs.notify()?,
            Err(e) => {
                process.drops.record("belief", e);
                continue;
            }
        }
        process
            .stats
            .record(header.frame_id, "publish", published, 0.0);
        process
            .stats
            .record(header.frame_id, "total", budget.started, config.budget_ms);
        process.stats.flush(header.frame_id)?;
    }
    process.finish();
    Ok(())
}

/// One frame and what the belief of it depends on.
struct FrameWork<'a> {
    header: &'a CameraHeader,
    frame: &'a CameraFrame<'a>,
    history: &'a [HistoryEntry],
    /// The newest ground-truth labels and their frame id (oracle perception).
    truth: Option<&'a (u64, Vec<u16>)>,
    budget: Budget,
}

/// The pair model the learned perception uses: the configured shipped model or file.
pub fn pair_model(
    config: &SamplerConfig,
) -> Result<jumble_perception::PairModel, jumble_perception::ModelError> {
    config.pair_model.load()
}

/// The sampler's work on a frame, oracle or learned.
struct Stage {
    config: SamplerConfig,
    grasp: jumble_grasp::GraspModelConfig,
    perception: Option<jumble_perception::Perception>,
}

impl Stage {
    fn new(config: &SamplerConfig, grasp: jumble_grasp::GraspModelConfig) -> anyhow::Result<Stage> {
        let perception = match config.perception {
            Perception::Oracle => None,
            Perception::Learned => Some(learned_perception(config)?),
        };
        Ok(Stage {
            config: config.clone(),
            grasp,
            perception,
        })
    }

    /// The belief of one frame, or why the frame is dropped.
    fn belief(
        &mut self,
        work: &FrameWork,
        stats: &mut jumble_ipc::StatsReporter,
    ) -> Result<Belief, String> {
        match self.perception.as_mut() {
            None => oracle_belief(work, &self.config, stats),
            Some(perception) => {
                let deadline = work.budget.deadline(self.config.publish_reserve_ms, 1.0);
                let out = perception
                    .process(work.frame)
                    .map_err(|e| format!("perception failed: {e}"))?;
                record_perception(stats, work.header.frame_id, &out.timings);
                learned_belief(work, out, &self.config, &self.grasp, deadline, stats)
            }
        }
    }
}

/// The learned perception of `config`: its oversegmentation with its pair model.
pub fn learned_perception(config: &SamplerConfig) -> anyhow::Result<jumble_perception::Perception> {
    let model = pair_model(config)?;
    if let Some(warning) = segmentation_mismatch(&model, config) {
        tracing::warn!("{warning}");
    }
    let mut perception = jumble_perception::Perception::new(config.segmentation.clone(), model)?;
    let [width, height] = config.frame_size;
    perception.reserve(width as usize, height as usize);
    Ok(perception)
}

/// A warning when the pair model was trained on another segmentation than the config's: its
/// probabilities then describe patches other than the ones it is given.
pub fn segmentation_mismatch(
    model: &jumble_perception::PairModel,
    config: &SamplerConfig,
) -> Option<String> {
    let differences = model
        .training
        .segmentation_differences(&config.segmentation);
    (!differences.is_empty()).then(|| {
        format!(
            "pair model {} was trained on another segmentation than [sampler.segmentation]: {}",
            config.pair_model.name(),
            differences.join(", ")
        )
    })
}

/// Oracle perception: patches from the simulator's ground-truth labels of this very frame,
/// and the one true composition.
fn oracle_belief(
    work: &FrameWork,
    config: &SamplerConfig,
    stats: &mut jumble_ipc::StatsReporter,
) -> Result<Belief, String> {
    let frame_id = work.header.frame_id;
    let patch_map: Vec<u16> = match work.truth {
        Some((id, l)) if *id == frame_id && l.len() == work.frame.points.len() => l
            .iter()
            .map(|&o| if o == 0 { NO_PATCH } else { o - 1 })
            .collect(),
        _ => return Err("oracle perception needs the ground-truth labels of the frame".into()),
    };
    let t = std::time::Instant::now();
    let set = build_patches(work.frame, &patch_map, config.min_patch_points);
    warn_thinned(&set);
    stats.record(frame_id, "patches", t, 0.0);
    let n = set.patches.len();
    let elapsed_ms = work.budget.elapsed_ms();
    Ok(Belief {
        particles: vec![oracle_particle(n)],
        pairs: vec![0.0f32; n * n.saturating_sub(1) / 2],
        set,
        report: SamplerReport {
            samples_drawn: 1,
            min_ess: 1.0,
            coalesced: true,
            deadline_missed: elapsed_ms > config.budget_ms,
            elapsed_ms: elapsed_ms as f32,
        },
        mode: PerceptionMode::Oracle,
    })
}

fn record_perception(
    stats: &mut jumble_ipc::StatsReporter,
    frame_id: u64,
    t: &jumble_perception::StageTimings,
) {
    for (stage, ms) in [
        ("preprocess", t.preprocess_ms),
        ("normals", t.normals_ms),
        ("segmentation", t.segment_ms),
        ("graph", t.graph_ms),
        ("pairs", t.pairs_ms),
        // The five above and the copy of their graph into the output.
        ("perception", t.total_ms),
    ] {
        stats.record_ns(frame_id, stage, (ms * 1e6) as u64, 0.0);
    }
}

/// Learned perception in the sampler loop: [`learned_belief_of`], its stage timings recorded,
/// and the report's elapsed time measured from the frame's arrival.
fn learned_belief(
    work: &FrameWork,
    out: jumble_perception::PerceptionOutput,
    config: &SamplerConfig,
    grasp: &jumble_grasp::GraspModelConfig,
    deadline: std::time::Instant,
    stats: &mut jumble_ipc::StatsReporter,
) -> Result<Belief, String> {
    let frame_id = work.header.frame_id;
    let request = LearnedRequest {
        history: work.history,
        seed: frame_id,
        deadline,
    };
    let (mut belief, timings) = learned_belief_of(work.frame, out, config, grasp, &request)?;
    let split = &timings.mcmc_split;
    for (stage, ms) in [
        ("patches", timings.patches_ms),
        ("mcmc", timings.mcmc_ms),
        ("mcmc_cftp", split.cftp_ms),
        ("mcmc_sampling", split.sampling_ms),
        ("mcmc_ess", split.ess_ms),
        ("mcmc_prune", split.prune_ms),
        ("mcmc_overrun", timings.mcmc_overrun_ms),
        ("conditioning", timings.condition_ms),
        ("hallucination", timings.hallucinate_ms),
    ] {
        stats.record_ns(frame_id, stage, (ms * 1e6) as u64, 0.0);
    }
    let report = &mut belief.report;
    report.elapsed_ms = work.budget.elapsed_ms() as f32;
    report.deadline_missed |= report.elapsed_ms as f64 > config.budget_ms;
    Ok(belief)
}

/// What the learned belief of a frame depends on besides the frame and its oversegmentation.
pub struct LearnedRequest<'a> {
    /// This episode's grasp history (empty for a single frame).
    pub history: &'a [HistoryEntry],
    /// The MCMC's seed (the sampler uses the frame id).
    pub seed: u64,
    /// The MCMC stops here with what it has.
    pub deadline: std::time::Instant,
}

/// Learned perception without a process around it (the sampler loop and `jumble perceive` both
/// call this): the oversegmentation's patches, the pair model's probabilities, and the MCMC's
/// particles conditioned on the grasp history. The report's `elapsed_ms` is the belief
/// sampling's own time; the caller knows when its budget started.
pub fn learned_belief_of(
    frame: &CameraFrame,
    out: jumble_perception::PerceptionOutput,
    config: &SamplerConfig,
    grasp: &jumble_grasp::GraspModelConfig,
    request: &LearnedRequest,
) -> Result<(Belief, belief::BeliefTimings), String> {
    if out.truncated {
        tracing::warn!(
            patches = out.dropped_patches,
            connections = out.dropped_connections,
            "frame exceeds the belief message caps; the smallest patches were dropped"
        );
    }
    if out.dropped_thin > 0 {
        tracing::debug!(
            fragments = out.dropped_thin,
            "thin fragments without a colour-compatible neighbour dropped (thin_patch_fallback)"
        );
    }
    let started = std::time::Instant::now();
    // The oversegmentation measured the borders; the patch set takes them from it below.
    let mut set = build_patch_points(frame, &out.patch_of_pixel, 1);
    warn_thinned(&set);
    if set.patches.len() != out.n_patches() {
        return Err(format!(
            "patch renumbering mismatch: {} patches, the oversegmentation has {}",
            set.patches.len(),
            out.n_patches()
        ));
    }
    // The oversegmentation's border statistics bridge dropout gaps: use them, and charge each
    // patch's occluded border to the touching patches in front of it.
    let mut in_front: Vec<Vec<(u16, u32)>> = vec![Vec::new(); set.patches.len()];
    for e in &out.adjacency {
        let (a, b) = (e.a as usize, e.b as usize);
        if a < in_front.len() && b < in_front.len() {
            in_front[b].push((e.a, e.a_front));
            in_front[a].push((e.b, e.b_front));
        }
    }
    for ((rec, info), front) in set.patches.iter_mut().zip(&out.patches).zip(&in_front) {
        rec.border_total = info.border_total;
        rec.border_occluded = info.border_occluded.min(info.border_total);
        rec.occluders = jumble_types::belief::OccluderRecord::top(front, rec.border_occluded);
    }
    set.edges = out.connections.clone();
    set.dropped = out.dropped_patches;
    let patches_ms = started.elapsed().as_secs_f64() * 1e3;
    let belief_request = belief::BeliefRequest {
        frame,
        set: &set,
        pairs: &out.pair_probabilities,
        history: request.history,
        seed: request.seed,
        deadline: request.deadline,
    };
    let (particles, report, mut timings) =
        belief::sample_belief(&belief_request, &config.belief, grasp)
            .map_err(|e| format!("belief sampling failed: {e:#}"))?;
    timings.patches_ms = patches_ms;
    let belief = Belief {
        set,
        pairs: out.pair_probabilities,
        particles,
        report,
        mode: PerceptionMode::Learned,
    };
    Ok((belief, timings))
}

/// P(same object) of patches `i` and `j` in a packed pair array.
/// A frame of more pixels than the belief message holds points keeps every k-th point of
/// each patch: said once per frame.
fn warn_thinned(set: &PatchSet) {
    if set.thinned_points > 0 {
        tracing::warn!(
            left_out = set.thinned_points,
            kept = set.points.len(),
            "frame has more patch points than the belief message holds; each patch keeps every \
             k-th of its points"
        );
    }
}

pub fn pair(pairs: &[f32], n: usize, i: usize, j: usize) -> f32 {
    pairs[pair_index(n, i, j)]
}
