//! Rendering a 640x480 frame of a 12-object pile (with noise), and the occlusion pass.

use criterion::{Criterion, criterion_group, criterion_main};
use jumble_sim::{Camera, Catalogue, Scene, SimConfig};
use jumble_types::PointXYZRGB;
use jumble_types::Task;
use rand::SeedableRng;
use rand_xoshiro::Xoshiro256PlusPlus;

fn twelve_object_world(config: &SimConfig) -> jumble_sim::World {
    let catalogue = Catalogue::embedded().expect("embedded catalogue");
    let mut config = config.clone();
    config.scene.clearing_objects = [12, 12];
    Scene::generate(&config, &catalogue, Task::Clearing, 1).expect("scene")
}

fn render(c: &mut Criterion) {
    let config = SimConfig::default();
    let world = twelve_object_world(&config);
    let snapshot = world.snapshot();
    let camera = Camera::from_config(&config).expect("camera");
    let pixels = (camera.width() * camera.height()) as usize;
    let mut points = vec![PointXYZRGB::INVALID; pixels];
    let mut labels = vec![0u16; pixels];
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(9);
    c.bench_function("render_640x480_12_objects", |b| {
        b.iter(|| {
            camera
                .render(&snapshot, &mut rng, &mut points, &mut labels)
                .expect("render")
        })
    });
    c.bench_function("occlusion_12_objects", |b| {
        b.iter(|| camera.occlusion(&snapshot))
    });
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(20);
    targets = render
}
criterion_main!(benches);
