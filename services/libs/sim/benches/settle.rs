//! Scene generation from a seed until the pile sleeps: 12 bricks dropped into the box, the box
//! emptied, settled.

use criterion::{Criterion, criterion_group, criterion_main};
use jumble_sim::{Catalogue, Scene, SimConfig};
use jumble_types::Task;

fn settle(c: &mut Criterion) {
    let catalogue = Catalogue::embedded().expect("embedded catalogue");
    let mut config = SimConfig::default();
    config.scene.clearing_objects = [12, 12];
    let mut seed = 0u64;
    c.bench_function("generate_and_settle_12_bricks", |b| {
        b.iter(|| {
            seed += 1;
            Scene::generate(&config, &catalogue, Task::Clearing, seed).expect("scene")
        })
    });
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(10);
    targets = settle
}
criterion_main!(benches);
