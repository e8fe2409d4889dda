//! From patches and pair probabilities to weighted composition particles: the MCMC of
//! Algorithms 1-3 under the frame's deadline, conditioning on the grasp history (Eq. 1-2), and
//! hidden-object hallucination (Sec. IV-D).

use crate::patches::PatchSet;
use crate::{Particle, SamplerReport};
use jumble_composition::{
    Composition, CompositionProblem, CompositionSampler, HiddenObjectConfig, HypothesisLikelihood,
    OcclusionModel, PairEvidence, SamplerConfig as McmcConfig, Workspace, condition,
    merge_duplicates,
};
use jumble_grasp::{GraspModel, GraspModelConfig, HistoryLikelihood, PatchCloud};
use jumble_types::CameraFrame;
use jumble_types::belief::{HiddenRecord, MAX_HIDDEN, MAX_PARTICLES, PatchRecord};
use jumble_types::messages::HistoryEntry;
use serde::{Deserialize, Serialize};
use std::ops::Range;
use std::time::Instant;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BeliefConfig {
    /// The paper's MCMC settings (|H|, N_ESS, N_START, T_MAX).
    pub mcmc: McmcConfig,
    /// Hallucinate hidden objects (the "POMDP with hallucination" variant needs them).
    pub hallucinate: bool,
    pub hidden: HiddenObjectConfig,
    /// Pair probabilities are clamped into [eps, 1 - eps] so that the chain stays ergodic
    /// (the paper's condition 0 < P(c_ij) < 1).
    pub probability_epsilon: f64,
    /// Weight in [0, 1] of the log-odds of the pairs that cannot be directly connected, in the
    /// product of Algorithm 1's line 8: 1 (the default) is the paper's chain, smaller trusts
    /// the possible direct connections more (`jumble_composition::PairEvidence`). Left out of
    /// a written config at the paper's 1, so that configs written before it existed read (and
    /// hash, for `jumble experiment`'s resume) the same.
    #[serde(skip_serializing_if = "is_the_papers_weight")]
    pub indirect_pair_weight: f64,
}

fn is_the_papers_weight(weight: &f64) -> bool {
    *weight == PairEvidence::default().indirect_pair_weight
}

impl Default for BeliefConfig {
    fn default() -> Self {
        let evidence = PairEvidence::default();
        BeliefConfig {
            mcmc: McmcConfig::default(),
            hallucinate: false,
            hidden: HiddenObjectConfig::default(),
            probability_epsilon: evidence.probability_epsilon,
            indirect_pair_weight: evidence.indirect_pair_weight,
        }
    }
}

impl BeliefConfig {
    /// How the frame's pair probabilities enter the MCMC.
    pub fn evidence(&self) -> PairEvidence {
        PairEvidence {
            probability_epsilon: self.probability_epsilon,
            indirect_pair_weight: self.indirect_pair_weight,
        }
    }

    /// Every setting in range; the message names the setting.
    pub fn validate(&self) -> Result<(), String> {
        self.mcmc
            .validate()
            .map_err(|e| format!("[sampler.belief.mcmc]: {e}"))?;
        self.evidence()
            .validate()
            .map_err(|e| format!("[sampler.belief]: {e}"))
    }
}

/// What went into and came out of one belief update, for the stage timings.
#[derive(Clone, Debug, Default)]
pub struct BeliefTimings {
    /// The patch set built from the oversegmentation's patch map (its points and patch
    /// statistics; the borders and connections copied from the oversegmentation), before the
    /// MCMC; set by the learned belief, 0 in [`sample_belief`] itself.
    pub patches_ms: f64,
    pub mcmc_ms: f64,
    /// The MCMC's own split (CFTP, sampling, ESS, pruning) and how far it ran past its
    /// deadline (0 when it did not).
    pub mcmc_split: jumble_composition::TimeSplit,
    pub mcmc_overrun_ms: f64,
    pub condition_ms: f64,
    pub hallucinate_ms: f64,
}

/// The failed grasps of the history as the grasp model's likelihood of each hypothesis.
struct History<'a>(HistoryLikelihood<'a>);

impl HypothesisLikelihood for History<'_> {
    fn log_likelihood(&self, members: &[u32]) -> f64 {
        self.0.log_likelihood(members)
    }
}

/// One frame's input to the belief update.
pub struct BeliefRequest<'a> {
    /// The camera frame (for its calibration: camera position, workspace, table height).
    pub frame: &'a CameraFrame<'a>,
    /// The frame's patches and their possible direct connections (`set.edges`).
    pub set: &'a PatchSet,
    /// P(same object) of every patch pair, the packed upper triangle over `set.patches`.
    pub pairs: &'a [f32],
    /// This episode's grasp history.
    pub history: &'a [HistoryEntry],
    pub seed: u64,
    /// Sampling stops here with what it has.
    pub deadline: Instant,
}

/// Sample the belief of one frame: the MCMC over compositions, conditioning on the failed
/// grasps of the history, hidden objects when configured.
pub fn sample_belief(
    request: &BeliefRequest,
    config: &BeliefConfig,
    grasp: &GraspModelConfig,
) -> anyhow::Result<(Vec<Particle>, SamplerReport, BeliefTimings)> {
    let set = request.set;
    let started = Instant::now();
    let mut timings = BeliefTimings::default();
    if set.patches.is_empty() {
        let report = SamplerReport {
            samples_drawn: 0,
            min_ess: 0.0,
            coalesced: true,
            deadline_missed: false,
            elapsed_ms: 0.0,
        };
        return Ok((Vec::new(), report, timings));
    }
    let edges: Vec<[i64; 2]> = set.edges.iter().map(|e| [e.a as i64, e.b as i64]).collect();
    let problem = CompositionProblem::from_packed_pairs(
        set.patches.len(),
        request.pairs,
        &edges,
        &config.evidence(),
    )?;
    let mcmc = McmcConfig {
        seed: request.seed,
        ..config.mcmc.clone()
    };
    let result = CompositionSampler::sample(&problem, &mcmc, Some(request.deadline))?;
    timings.mcmc_ms = started.elapsed().as_secs_f64() * 1e3;
    timings.mcmc_split = result.stats.time;
    timings.mcmc_overrun_ms = result.stats.overrun_ms;
    let mut compositions: Vec<Composition> = merge_duplicates(&result.compositions);

    let t = Instant::now();
    let cloud = PatchPoints::of(set);
    condition_on_history(&mut compositions, &cloud, request, grasp)?;
    timings.condition_ms = t.elapsed().as_secs_f64() * 1e3;

    let t = Instant::now();
    let hidden: Vec<Vec<HiddenRecord>> = if config.hallucinate {
        hallucinate(&compositions, &cloud, request, config)?
    } else {
        vec![Vec::new(); compositions.len()]
    };
    timings.hallucinate_ms = t.elapsed().as_secs_f64() * 1e3;

    let mut particles: Vec<Particle> = compositions
        .iter()
        .zip(hidden)
        .map(|(c, hidden)| Particle {
            weight: c.weight as f32,
            labels: c
                .labels
                .iter()
                .map(|&l| l.min(u16::MAX as u32) as u16)
                .collect(),
            hidden,
        })
        .collect();
    let left_out = clamp_hidden(&mut particles, MAX_HIDDEN);
    if left_out > 0 {
        tracing::warn!(
            left_out,
            "more hidden objects than the belief message holds; each particle keeps its most \
             likely"
        );
    }
    let s = &result.stats;
    let report = SamplerReport {
        samples_drawn: s.samples_drawn as u64,
        min_ess: s.min_ess as f32,
        coalesced: s.coalesced,
        deadline_missed: Instant::now() > request.deadline,
        elapsed_ms: (started.elapsed().as_secs_f64() * 1e3) as f32,
    };
    Ok((particles, report, timings))
}

/// Keep at most `max` hidden objects over the particles a belief message carries (the first
/// [`MAX_PARTICLES`]): each keeps its most likely, an equal share. Returns how many were left
/// out.
fn clamp_hidden(particles: &mut [Particle], max: usize) -> usize {
    let n = particles.len().min(MAX_PARTICLES);
    let sent = &mut particles[..n];
    let total: usize = sent.iter().map(|p| p.hidden.len()).sum();
    if total <= max || sent.is_empty() {
        return 0;
    }
    let share = max / sent.len();
    let mut left_out = 0;
    for p in sent {
        if p.hidden.len() > share {
            p.hidden.sort_by(|a, b| b.p_exists.total_cmp(&a.p_exists));
            left_out += p.hidden.len() - share;
            p.hidden.truncate(share);
        }
    }
    left_out
}

/// The patches' world points and point ranges, as the grasp and occlusion models take them.
struct PatchPoints {
    points: Vec<[f32; 3]>,
    ranges: Vec<Range<u32>>,
}

impl PatchPoints {
    fn of(set: &PatchSet) -> PatchPoints {
        PatchPoints {
            points: set.points.iter().map(|p| p.xyz).collect(),
            ranges: set.patches.iter().map(PatchRecord::point_range).collect(),
        }
    }
}

/// Eq. 1-2: weight each composition by the probability of the failed grasps of the history
/// given its hypotheses.
fn condition_on_history(
    compositions: &mut [Composition],
    cloud: &PatchPoints,
    request: &BeliefRequest,
    grasp: &GraspModelConfig,
) -> anyhow::Result<()> {
    let failed: Vec<HistoryEntry> = request
        .history
        .iter()
        .filter(|e| e.status == jumble_types::GraspStatus::Failure as u8)
        .copied()
        .collect();
    if failed.is_empty() {
        return Ok(());
    }
    let borders = jumble_grasp::wire::patch_borders(&request.set.patches);
    let patch_cloud = PatchCloud::new(&cloud.points, &cloud.ranges)?;
    let model = GraspModel::new(grasp.clone())?;
    let grasp_history = jumble_grasp::wire::history_from_entries(&failed, &grasp.history);
    let likelihood = HistoryLikelihood::new(
        model,
        patch_cloud,
        &borders,
        &[],
        request.frame.table_z,
        &grasp_history,
    )?;
    condition(compositions, &History(likelihood))?;
    Ok(())
}

/// Sec. IV-D: the hidden objects behind each composition's hypotheses, with the volume each
/// hides.
fn hallucinate(
    compositions: &[Composition],
    cloud: &PatchPoints,
    request: &BeliefRequest,
    config: &BeliefConfig,
) -> anyhow::Result<Vec<Vec<HiddenRecord>>> {
    let patch_points: Vec<&[[f32; 3]]> = cloud
        .ranges
        .iter()
        .map(|r| &cloud.points[r.start as usize..r.end as usize])
        .collect();
    let redness: Vec<f32> = request.set.patches.iter().map(|p| p.redness).collect();
    let workspace = &request.frame.workspace;
    let model = OcclusionModel::new(
        &patch_points,
        &redness,
        request.frame.world_from_camera.translation(),
        Workspace {
            min: workspace.min,
            max: workspace.max,
        },
        config.hidden,
    )?;
    let h = model.hallucinate(compositions)?;
    let volumes = model.patch_hidden_volume();
    Ok(h.hidden
        .iter()
        .zip(compositions)
        .map(|(objs, c)| {
            objs.iter()
                .map(|o| {
                    let volume: f64 = c
                        .labels
                        .iter()
                        .zip(volumes)
                        .filter(|(l, _)| **l == o.behind)
                        .map(|(_, v)| *v)
                        .sum();
                    HiddenRecord {
                        behind_hypothesis: o.behind as u16,
                        _pad: 0,
                        p_attribute: o.red_probability as f32,
                        hidden_volume: volume as f32,
                        p_exists: o.probability as f32,
                    }
                })
                .collect()
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use jumble_types::belief::{
        EdgeRecord, OccluderRecord, PATCH_OCCLUDERS, PatchPoint, PatchRecord,
    };
    use jumble_types::{Aabb, Pose};
    use std::time::Duration;

    fn empty_frame() -> CameraFrame<'static> {
        CameraFrame {
            points: &[],
            width: 0,
            height: 0,
            intrinsics: jumble_types::Intrinsics::KINECT_V1,
            world_from_camera: Pose::IDENTITY,
            workspace: Aabb::new([-0.2, -0.2, 0.0], [0.2, 0.2, 0.2]),
            table_z: 0.0,
        }
    }

    fn sample(set: &PatchSet, pairs: &[f32], deadline: Instant) -> (Vec<Particle>, SamplerReport) {
        let request = BeliefRequest {
            frame: &empty_frame(),
            set,
            pairs,
            history: &[],
            seed: 1,
            deadline,
        };
        let (particles, report, _) = sample_belief(
            &request,
            &BeliefConfig::default(),
            &GraspModelConfig::default(),
        )
        .expect("sampled");
        (particles, report)
    }

    fn patch(x: f32, start: u32) -> PatchRecord {
        PatchRecord {
            centroid: [x, 0.0, 0.01],
            normal: [0.0, 0.0, 1.0],
            mean_rgb: [0.5; 3],
            redness: 0.0,
            bbox_min: [x - 0.008, -0.016, 0.0],
            bbox_max: [x + 0.008, 0.016, 0.0192],
            point_start: start,
            point_count: 4,
            border_total: 10,
            border_occluded: 0,
            hidden_volume: 0.0,
            occluders: [OccluderRecord::NONE; PATCH_OCCLUDERS],
        }
    }

    fn three_patches() -> PatchSet {
        let mut points = Vec::new();
        for i in 0..3 {
            for k in 0..4 {
                points.push(PatchPoint {
                    xyz: [i as f32 * 0.016 + k as f32 * 0.002, 0.0, 0.0192],
                    pixel: 0,
                });
            }
        }
        PatchSet {
            patches: (0..3).map(|i| patch(i as f32 * 0.016, 4 * i)).collect(),
            points,
            edges: vec![EdgeRecord { a: 0, b: 1 }, EdgeRecord { a: 1, b: 2 }],
            dropped: 0,
            thinned_points: 0,
        }
    }

    #[test]
    fn particles_follow_the_pair_probabilities() {
        let set = three_patches();
        // Patches 0 and 1 very likely the same object, 1 and 2 very likely not.
        let pairs = [0.95f32, 0.5, 0.05];
        let deadline = Instant::now() + Duration::from_secs(5);
        let (particles, report) = sample(&set, &pairs, deadline);
        assert!(report.samples_drawn > 0);
        let total: f32 = particles.iter().map(|p| p.weight).sum();
        assert!((total - 1.0).abs() < 1e-3);
        let together: f32 = particles
            .iter()
            .filter(|p| p.labels[0] == p.labels[1])
            .map(|p| p.weight)
            .sum();
        let apart: f32 = particles
            .iter()
            .filter(|p| p.labels[1] != p.labels[2])
            .map(|p| p.weight)
            .sum();
        assert!(together > 0.8, "P(0~1) = {together}");
        assert!(apart > 0.8, "P(1!~2) = {apart}");
    }

    #[test]
    fn an_empty_frame_gives_no_particles() {
        let set = PatchSet::default();
        let (particles, _) = sample(&set, &[], Instant::now());
        assert!(particles.is_empty());
    }

    #[test]
    fn hidden_objects_beyond_the_message_cap_keep_each_particles_most_likely() {
        let hidden = |k: usize| HiddenRecord {
            behind_hypothesis: k as u16,
            _pad: 0,
            p_attribute: 0.5,
            hidden_volume: 1e-4,
            p_exists: k as f32 / 10.0,
        };
        let particle = |n: usize| Particle {
            weight: 1.0,
            labels: vec![0; 3],
            hidden: (0..n).map(hidden).collect(),
        };
        let mut within = vec![particle(4), particle(4)];
        assert_eq!(clamp_hidden(&mut within, 8), 0);
        assert_eq!(within[0].hidden.len(), 4);
        let mut over = vec![particle(10), particle(2), particle(6)];
        assert_eq!(clamp_hidden(&mut over, 9), 10);
        let kept: Vec<Vec<u16>> = over
            .iter()
            .map(|p| p.hidden.iter().map(|h| h.behind_hypothesis).collect())
            .collect();
        assert_eq!(kept, [vec![9, 8, 7], vec![0, 1], vec![5, 4, 3]]);
        assert!(over.iter().map(|p| p.hidden.len()).sum::<usize>() <= 9);
    }
}
