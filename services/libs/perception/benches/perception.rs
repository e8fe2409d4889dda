//! Per-frame pipeline on recorded 640x480 simulator frames (rendered once in the setup):
//! preprocessing + normals + oversegmentation + patch graph + all pair probabilities, with the
//! shipped model, single-threaded; and the belief's patch set built from its patch map, with
//! and without the border scan.

use criterion::{Criterion, criterion_group, criterion_main};
use jumble_perception::Perception;
use jumble_perception::patches::{build_patch_points, build_patches};
use jumble_sim::{Catalogue, Frame, Scene, SimConfig};
use jumble_types::Task;
use rand::SeedableRng;
use rand_xoshiro::Xoshiro256PlusPlus;

/// The scene of (`task`, `seed`) rendered with the render-noise seed jumble-lab's scenes use, so
/// that these are the frames `jumble eval-perception` sees for the same seeds.
fn render(sim: &SimConfig, catalogue: &Catalogue, task: Task, seed: u64) -> Frame {
    let world = Scene::generate(sim, catalogue, task, seed).expect("scene");
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed ^ 0xF4A3_E5C1_0B1D_2C37);
    world.camera().render_frame(&world.snapshot(), &mut rng)
}

fn frames() -> Vec<(Frame, Task)> {
    let sim = SimConfig::default();
    let catalogue = Catalogue::embedded().expect("embedded catalogue");
    [
        (Task::Clearing, 3_000_000u64),
        (Task::Search, 3_000_001),
        (Task::Clearing, 3_000_002),
        (Task::Search, 3_000_003),
    ]
    .into_iter()
    .map(|(task, seed)| (render(&sim, &catalogue, task, seed), task))
    .collect()
}

fn bench(c: &mut Criterion) {
    let sim = SimConfig::default();
    let workspace = sim.workspace.aabb();
    let recorded = frames();
    let mut perception = Perception::with_defaults().expect("default model");
    let mut out = Default::default();
    let mut group = c.benchmark_group("perception_frame");
    for (k, (frame, task)) in recorded.iter().enumerate() {
        for (label, table_z) in [("known_table", 0.0f32), ("ransac_table", f32::NAN)] {
            let name = format!("{task:?}_{k}_{label}");
            let view = frame.view(workspace, table_z);
            group.bench_function(name, |b| {
                b.iter(|| {
                    perception
                        .process_into(&view, &mut out)
                        .expect("valid frame");
                    std::hint::black_box(out.pair_probabilities.len())
                })
            });
        }
    }
    group.finish();

    // The belief's patch set from the oversegmentation's patch map: with the border scan (the
    // oracle's and the model arm's) and without it (the learned sampler, which has the borders
    // from the oversegmentation).
    let mut group = c.benchmark_group("patch_set");
    for (k, (frame, task)) in recorded.iter().enumerate() {
        let view = frame.view(workspace, 0.0);
        perception
            .process_into(&view, &mut out)
            .expect("valid frame");
        let map = out.patch_of_pixel.clone();
        group.bench_function(format!("{task:?}_{k}_with_borders"), |b| {
            b.iter(|| std::hint::black_box(build_patches(&view, &map, 1).patches.len()))
        });
        group.bench_function(format!("{task:?}_{k}_points_only"), |b| {
            b.iter(|| std::hint::black_box(build_patch_points(&view, &map, 1).patches.len()))
        });
    }
    group.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(20);
    targets = bench
}
criterion_main!(benches);
