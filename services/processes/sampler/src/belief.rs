//! From patches and pair probabilities to weighted composition particles: the MCMC of
//! Algorithms 1-3 under the frame's deadline, conditioning on the grasp history (Eq. 1-2), and
//! hidden-object hallucination (Sec. IV-D).

use crate::patches::PatchSet;
use crate::{Particle, SamplerReport};
use jumble_composition::{
    Composition, CompositionProblem, CompositionSampler, HiddenObjectConfig, HypothesisLikelihood,
    OcclusionModel, SamplerConfig as McmcConfig, Workspace, condition, merge_duplicates,
};
use jumble_grasp::{GraspModel, GraspModelConfig, HistoryLikelihood, PatchBorder, PatchCloud};
use jumble_types::belief::{EdgeRecord, HiddenRecord, pair_index};
use jumble_types::messages::HistoryEntry;
use jumble_types::{Aabb, Pose};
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
}

impl Default for BeliefConfig {
    fn default() -> Self {
        BeliefConfig {
            mcmc: McmcConfig::default(),
            hallucinate: false,
            hidden: HiddenObjectConfig::default(),
            probability_epsilon: 1e-4,
        }
    }
}

/// What went into and came out of one belief update, for the stage timings.
#[derive(Clone, Debug, Default)]
pub struct BeliefTimings {
    pub mcmc_ms: f64,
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

/// Sample the belief of one frame. `pairs` is the packed upper triangle over `set.patches`,
/// `edges` the possible direct connections. Stops sampling at `deadline` with what it has.
#[allow(clippy::too_many_arguments)]
pub fn sample_belief(
    set: &PatchSet,
    pairs: &[f32],
    edges: &[EdgeRecord],
    history: &[HistoryEntry],
    grasp: &GraspModelConfig,
    camera: &Pose,
    workspace: &Aabb,
    table_z: f32,
    config: &BeliefConfig,
    seed: u64,
    deadline: Instant,
) -> anyhow::Result<(Vec<Particle>, SamplerReport, BeliefTimings)> {
    let n = set.patches.len();
    let started = Instant::now();
    let mut timings = BeliefTimings::default();
    if n == 0 {
        let report = SamplerReport {
            samples_drawn: 0,
            min_ess: 0.0,
            coalesced: true,
            deadline_missed: false,
            elapsed_ms: 0.0,
        };
        return Ok((Vec::new(), report, timings));
    }
    anyhow::ensure!(
        pairs.len() == n * (n - 1) / 2,
        "{} pair probabilities for {n} patches",
        pairs.len()
    );
    let eps = config.probability_epsilon;
    let mut full = vec![0.5f64; n * n];
    for i in 0..n {
        for j in i + 1..n {
            let p = (pairs[pair_index(n, i, j)] as f64).clamp(eps, 1.0 - eps);
            full[i * n + j] = p;
            full[j * n + i] = p;
        }
    }
    let edge_list: Vec<[i64; 2]> = edges.iter().map(|e| [e.a as i64, e.b as i64]).collect();
    let problem = CompositionProblem::new(n, full, &edge_list)?;
    let mcmc = McmcConfig {
        seed,
        ..config.mcmc.clone()
    };
    let result = CompositionSampler::sample(&problem, &mcmc, Some(deadline))?;
    timings.mcmc_ms = started.elapsed().as_secs_f64() * 1e3;
    let mut compositions: Vec<Composition> = merge_duplicates(&result.compositions);

    // Eq. 1-2: weight by the probability of the failed grasps given each hypothesis.
    let t = Instant::now();
    let points: Vec<[f32; 3]> = set.points.iter().map(|p| p.xyz).collect();
    let ranges: Vec<Range<u32>> = set
        .patches
        .iter()
        .map(|p| p.point_start..p.point_start + p.point_count)
        .collect();
    let borders: Vec<PatchBorder> = set
        .patches
        .iter()
        .map(|p| PatchBorder {
            occluded: p.border_occluded,
            total: p.border_total,
        })
        .collect();
    let failed: Vec<&HistoryEntry> = history
        .iter()
        .filter(|e| e.status == jumble_types::GraspStatus::Failure as u8)
        .collect();
    if !failed.is_empty() {
        let cloud = PatchCloud::new(&points, &ranges)?;
        let model = GraspModel::new(grasp.clone())?;
        let entries: Vec<HistoryEntry> = failed.into_iter().copied().collect();
        let grasp_history = jumble_grasp::wire::history_from_entries(&entries, &grasp.history);
        let likelihood =
            HistoryLikelihood::new(model, cloud, &borders, &[], table_z, &grasp_history)?;
        condition(&mut compositions, &History(likelihood))?;
    }
    timings.condition_ms = t.elapsed().as_secs_f64() * 1e3;

    // Sec. IV-D: hidden objects behind hypotheses.
    let t = Instant::now();
    let hidden: Vec<Vec<HiddenRecord>> = if config.hallucinate {
        let patch_points: Vec<&[[f32; 3]]> = ranges
            .iter()
            .map(|r| &points[r.start as usize..r.end as usize])
            .collect();
        let redness: Vec<f32> = set.patches.iter().map(|p| p.redness).collect();
        let model = OcclusionModel::new(
            &patch_points,
            &redness,
            camera.translation(),
            Workspace {
                min: workspace.min,
                max: workspace.max,
            },
            config.hidden,
        )?;
        let h = model.hallucinate(&compositions, seed ^ 0x5eed)?;
        let volumes = model.patch_hidden_volume();
        h.hidden
            .iter()
            .zip(&compositions)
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
            .collect()
    } else {
        vec![Vec::new(); compositions.len()]
    };
    timings.hallucinate_ms = t.elapsed().as_secs_f64() * 1e3;

    let particles = compositions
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
    let s = &result.stats;
    let elapsed_ms = started.elapsed().as_secs_f64() * 1e3;
    let report = SamplerReport {
        samples_drawn: s.samples_drawn as u64,
        min_ess: s.min_ess as f32,
        coalesced: s.coalesced,
        deadline_missed: Instant::now() > deadline,
        elapsed_ms: elapsed_ms as f32,
    };
    Ok((particles, report, timings))
}

#[cfg(test)]
mod tests {
    use super::*;
    use jumble_types::belief::{PatchPoint, PatchRecord};
    use std::time::Duration;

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
            _pad: 0,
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
        }
    }

    #[test]
    fn particles_follow_the_pair_probabilities() {
        let set = three_patches();
        // Patches 0 and 1 very likely the same object, 1 and 2 very likely not.
        let pairs = [0.95f32, 0.5, 0.05];
        let deadline = Instant::now() + Duration::from_secs(5);
        let (particles, report, _) = sample_belief(
            &set,
            &pairs,
            &set.edges,
            &[],
            &GraspModelConfig::default(),
            &Pose::IDENTITY,
            &Aabb::new([-0.2, -0.2, 0.0], [0.2, 0.2, 0.2]),
            0.0,
            &BeliefConfig::default(),
            1,
            deadline,
        )
        .expect("sampled");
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
        let (particles, _, _) = sample_belief(
            &set,
            &[],
            &[],
            &[],
            &GraspModelConfig::default(),
            &Pose::IDENTITY,
            &Aabb::new([-0.2, -0.2, 0.0], [0.2, 0.2, 0.2]),
            0.0,
            &BeliefConfig::default(),
            1,
            Instant::now(),
        )
        .expect("empty is fine");
        assert!(particles.is_empty());
    }
}
