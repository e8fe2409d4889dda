//! Grasp synthesis and grasp-model costs at the planner's scale: 40 hypotheses of ~500 points.

use std::hint::black_box;
use std::ops::Range;

use criterion::{Criterion, criterion_group, criterion_main};
use jumble_grasp::synthetic::SyntheticBox;
use jumble_grasp::{
    GraspHistory, GraspModel, GraspModelConfig, GraspRecord, HistoryLikelihood, HypothesisGrasp,
    PatchBorder, PatchCloud, UniformDensity, restricted_action_set,
};

const TABLE_Z: f32 = 0.0;
const HYPOTHESES: usize = 40;

/// 40 bricks (3.2 x 1.6 x 1.9 cm) on an 8 x 5 grid, 2.2 mm sampling: ~500 points each.
fn pile() -> (Vec<[f32; 3]>, Vec<Range<u32>>) {
    let mut points = Vec::new();
    let mut ranges = Vec::new();
    for i in 0..HYPOTHESES {
        let b = SyntheticBox {
            centre: [0.045 * (i % 8) as f32, 0.045 * (i / 8) as f32],
            bottom_z: TABLE_Z,
            yaw: 0.37 * i as f32,
            size: [0.032, 0.016, 0.0192],
        };
        let start = points.len() as u32;
        points.extend(b.sample(0.0022));
        ranges.push(start..points.len() as u32);
    }
    (points, ranges)
}

/// The sum of every grasp's quality on every hypothesis: the planner's quality matrix.
fn quality_sum(model: &GraspModel, grasps: &[HypothesisGrasp]) -> f32 {
    let mut sum = 0.0f32;
    for y in grasps {
        for x in grasps {
            sum += model.grasp_quality(&y.candidate, x);
        }
    }
    sum
}

fn benches(c: &mut Criterion) {
    let (points, ranges) = pile();
    eprintln!(
        "scene: {} hypotheses, {} points ({:.0} per hypothesis)",
        HYPOTHESES,
        points.len(),
        points.len() as f64 / HYPOTHESES as f64
    );
    let cloud = PatchCloud::new(&points, &ranges).expect("valid ranges");
    let hypotheses: Vec<Vec<u32>> = (0..HYPOTHESES as u32).map(|i| vec![i]).collect();
    let model = GraspModel::new(GraspModelConfig::default()).expect("default config");
    let occlusions = vec![0.1f32; HYPOTHESES];

    // One grasp per hypothesis, with each way of making the projected density uniform.
    let mut grid_config = GraspModelConfig::default();
    grid_config.synthesis.uniform_density = UniformDensity::OccupancyGrid;
    let grid_model = GraspModel::new(grid_config).expect("grid config");
    for (name, model) in [
        ("synthesize_40_hypotheses", &model),
        ("synthesize_40_hypotheses_occupancy_grid", &grid_model),
    ] {
        let mut synthesizer = model.synthesizer();
        c.bench_function(name, |b| {
            b.iter(|| {
                for members in &hypotheses {
                    black_box(
                        synthesizer
                            .synthesize(&cloud, members, TABLE_Z)
                            .expect("grasp"),
                    );
                }
            })
        });
    }

    let mut synthesizer = model.synthesizer();
    let grasps: Vec<_> = hypotheses
        .iter()
        .map(|m| synthesizer.synthesize(&cloud, m, TABLE_Z).expect("grasp"))
        .collect();
    c.bench_function("quality_matrix_40x40", |b| {
        b.iter(|| black_box(quality_sum(&model, &grasps)))
    });

    c.bench_function("synthesize_and_quality_matrix_40", |b| {
        b.iter(|| {
            let grasps: Vec<_> = hypotheses
                .iter()
                .map(|m| synthesizer.synthesize(&cloud, m, TABLE_Z).expect("grasp"))
                .collect();
            black_box(quality_sum(&model, &grasps))
        })
    });

    let history = GraspHistory::new();
    c.bench_function("evaluate_40_with_blocking", |b| {
        b.iter(|| {
            black_box(
                model
                    .evaluate(&cloud, &hypotheses, &occlusions, TABLE_Z, &history)
                    .expect("evaluate"),
            )
        })
    });

    let evaluation = model
        .evaluate(&cloud, &hypotheses, &occlusions, TABLE_Z, &history)
        .expect("evaluate");
    let probabilities = vec![0.8f64; HYPOTHESES];
    c.bench_function("restricted_action_set_40x40_k20", |b| {
        b.iter(|| {
            black_box(restricted_action_set(&evaluation.success, &probabilities, 20).expect("set"))
        })
    });

    // Sampler side: 5 failed grasps in the history, log-likelihood of every hypothesis.
    let mut failed = GraspHistory::new();
    for g in grasps.iter().step_by(8) {
        failed.record(
            GraspRecord {
                grasp: g.candidate,
                target_occlusion: 0.1,
                succeeded: false,
            },
            &model.config().history,
        );
    }
    let borders = vec![
        PatchBorder {
            occluded: 10,
            total: 100
        };
        HYPOTHESES
    ];
    let likelihood = HistoryLikelihood::new(model.clone(), cloud, &borders, &[], TABLE_Z, &failed)
        .expect("likelihood");
    c.bench_function("history_log_likelihood_40_hypotheses_5_failures", |b| {
        b.iter(|| {
            let total: f64 = hypotheses
                .iter()
                .map(|m| likelihood.log_likelihood(m))
                .sum();
            black_box(total)
        })
    });
}

criterion_group! {
    name = grasp;
    config = Criterion::default().sample_size(20);
    targets = benches
}
criterion_main!(grasp);
