//! Speed of the composition sampler at the paper's settings (|H| = 2000, N_ESS = 200,
//! N_START = 100, T_MAX = 131072) on synthetic patch graphs of 10-80 patches with 2.5 n
//! possible connections, plus conditioning and hallucination on the 40-patch result.
//!
//! Run: `cargo bench -p jumble-composition --bench sampler -- --warm-up-time 1 --measurement-time 5`
//! Before the criterion groups it prints, per graph, the mean time split over 20 runs.
//!
//! The machine this is developed on is shared (load averages of 10 on 2 cores are common), so
//! wall time mostly measures waiting for a core. Each sampler benchmark is therefore run twice:
//! `sample/N` in wall time and `sample_cpu/N` in this thread's CPU time (what one core spends;
//! criterion prints it like wall time), which is what the 20 ms / 10 ms targets are about.

use std::hint::black_box;
use std::time::Duration;

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use jumble_composition::{
    CompositionSampler, FailedGrasp, FailedGraspTable, HiddenObjectConfig, OcclusionModel,
    SamplerConfig, TimeSplit, Workspace, condition, synthetic,
};
use jumble_types::time::thread_cpu_ns;
use rand::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;

const SIZES: [usize; 4] = [10, 20, 40, 80];

fn graph(n: usize) -> jumble_composition::CompositionProblem {
    synthetic::patch_graph(n, n * 5 / 2, n as u64).expect("valid synthetic graph")
}

fn print_time_split() {
    let config = SamplerConfig::default();
    for n in SIZES {
        let problem = graph(n);
        let runs = 20;
        let mut sum = TimeSplit::default();
        let mut elapsed = 0.0;
        let mut drawn = 0usize;
        let mut ess = 0.0;
        let mut horizon = 0usize;
        let mut coalesced = 0;
        for seed in 0..runs {
            let config = SamplerConfig {
                seed,
                ..config.clone()
            };
            let r = CompositionSampler::sample(&problem, &config, None).expect("samples");
            let t = r.stats.time;
            sum.setup_ms += t.setup_ms;
            sum.cftp_ms += t.cftp_ms;
            sum.sampling_ms += t.sampling_ms;
            sum.ess_ms += t.ess_ms;
            sum.prune_ms += t.prune_ms;
            elapsed += r.stats.elapsed_ms;
            drawn += r.stats.samples_drawn;
            ess += r.stats.min_ess;
            horizon += r.stats.cftp_horizon;
            coalesced += usize::from(r.stats.coalesced);
        }
        let k = runs as f64;
        eprintln!(
            "n = {n:2}, E = {:3}: mean {:.2} ms = setup {:.3} + CFTP {:.2} + sampling {:.2} + ESS {:.3} + prune {:.3}; \
             drawn {:.0} states ({:.1} M steps/s in sampling), min ESS {:.0}, CFTP T {:.0}, coalesced {coalesced}/{runs}",
            problem.edges().len(),
            elapsed / k,
            sum.setup_ms / k,
            sum.cftp_ms / k,
            sum.sampling_ms / k,
            sum.ess_ms / k,
            sum.prune_ms / k,
            drawn as f64 / k,
            drawn as f64 / sum.sampling_ms.max(1e-9) / 1e3,
            ess / k,
            horizon as f64 / k,
        );
    }
}

/// `name/N`: one full sampler run per iteration on the graph of N patches, a new seed each time,
/// timed by the wall clock or, with `cpu`, by this thread's CPU clock.
fn sampler_group(c: &mut Criterion, name: &str, cpu: bool) {
    let mut group = c.benchmark_group(name);
    group.sample_size(20);
    for n in SIZES {
        let problem = graph(n);
        let mut seed = 0;
        group.bench_with_input(BenchmarkId::from_parameter(n), &problem, |b, problem| {
            let mut run = || {
                seed += 1;
                let config = SamplerConfig {
                    seed,
                    ..SamplerConfig::default()
                };
                black_box(CompositionSampler::sample(problem, &config, None).expect("samples"))
            };
            if cpu {
                b.iter_custom(|iters| {
                    let started = thread_cpu_ns();
                    for _ in 0..iters {
                        run();
                    }
                    Duration::from_nanos(thread_cpu_ns() - started)
                });
            } else {
                b.iter(run);
            }
        });
    }
    group.finish();
}

fn bench_sampler_cpu(c: &mut Criterion) {
    sampler_group(c, "sample_cpu", true);
}

fn bench_sampler(c: &mut Criterion) {
    print_time_split();
    sampler_group(c, "sample", false);
}

/// Patch points for the 40-patch scene: a 2 cm square of 64 points per patch at a random place
/// and height in a 40 x 40 x 30 cm workspace seen from 1 m above.
fn scene_points(n: usize) -> (Vec<Vec<[f32; 3]>>, Vec<f32>) {
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(5);
    let patches = (0..n)
        .map(|_| {
            let (x, y, z): (f32, f32, f32) = (
                rng.random_range(-0.18..0.18),
                rng.random_range(-0.18..0.18),
                rng.random_range(0.0..0.12),
            );
            (0..64)
                .map(|k| [x + (k % 8) as f32 * 0.0025, y + (k / 8) as f32 * 0.0025, z])
                .collect()
        })
        .collect();
    let redness = (0..n).map(|_| rng.random_range(0.0..1.0)).collect();
    (patches, redness)
}

fn bench_post(c: &mut Criterion) {
    let n = 40;
    let problem = graph(n);
    let result =
        CompositionSampler::sample(&problem, &SamplerConfig::default(), None).expect("samples");
    // Three failed grasps, each on the hypotheses of one composition.
    let grasps = (0..3)
        .map(|k| FailedGrasp {
            failure_probability: result.compositions[k * 500]
                .hypotheses()
                .into_iter()
                .map(|h| (h, 0.3))
                .collect(),
            default_failure_probability: 0.95,
        })
        .collect();
    let table = FailedGraspTable { grasps };
    c.bench_function("condition/40", |b| {
        b.iter(|| {
            let mut compositions = result.compositions.clone();
            black_box(condition(&mut compositions, &table).expect("conditions"))
        })
    });
    let (patches, redness) = scene_points(n);
    let workspace = Workspace {
        min: [-0.2, -0.2, 0.0],
        max: [0.2, 0.2, 0.3],
    };
    c.bench_function("occlusion_model/40", |b| {
        b.iter(|| {
            black_box(
                OcclusionModel::new(
                    &patches,
                    &redness,
                    [0.0, 0.0, 1.0],
                    workspace,
                    HiddenObjectConfig::default(),
                )
                .expect("valid"),
            )
        })
    });
    let model = OcclusionModel::new(
        &patches,
        &redness,
        [0.0, 0.0, 1.0],
        workspace,
        HiddenObjectConfig::default(),
    )
    .expect("valid");
    c.bench_function("hallucinate/40", |b| {
        b.iter(|| {
            black_box(
                model
                    .hallucinate(&result.compositions)
                    .expect("hallucinates"),
            )
        })
    });
}

criterion_group!(benches, bench_sampler, bench_post, bench_sampler_cpu);
criterion_main!(benches);
