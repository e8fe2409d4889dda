//! Perception on a real Kinect frame with the deployment profile `configs/kinect-v1.toml`: the
//! recording in the repository (640x480, a laptop and a box on a floor), decoded once in the
//! setup; preprocessing to pair probabilities, single-threaded, as the sampler runs it. The
//! stage medians of the measured iterations are printed after the group (criterion times the
//! whole).
//!
//! `JUMBLE_REAL_FRAMES=DIR` adds every `*.pcd` of DIR (for example the other recordings of the
//! same sequence).

use criterion::{Criterion, criterion_group, criterion_main};
use jumble_perception::{PerceptionOutput, StageTimings};
use jumble_sensor::pcd::{ReplayDefaults, ReplayedFrame, read_frame};
use jumble_tools::config::JumbleConfig;
use std::path::{Path, PathBuf};

fn frame_files() -> Vec<PathBuf> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let mut files = vec![
        root.join("services/processes/sensor/tests/data/real/frame_20121214T142255.814212.pcd"),
    ];
    if let Some(dir) = std::env::var_os("JUMBLE_REAL_FRAMES") {
        let mut more: Vec<PathBuf> = std::fs::read_dir(&dir)
            .expect("JUMBLE_REAL_FRAMES: a directory")
            .flatten()
            .map(|e| e.path())
            .filter(|p| p.extension().is_some_and(|x| x == "pcd"))
            .filter(|p| p.file_name() != files[0].file_name())
            .collect();
        more.sort();
        files.extend(more);
    }
    files
}

fn bench(c: &mut Criterion) {
    let profile = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/kinect-v1.toml");
    let config = JumbleConfig::load(Some(&profile)).expect("the kinect profile");
    let mut perception =
        jumble_sampler::learned_perception(&config.sampler).expect("the profile's model");
    let frames: Vec<(String, ReplayedFrame)> = frame_files()
        .into_iter()
        .map(|path| {
            let name = path
                .file_stem()
                .expect("a name")
                .to_string_lossy()
                .into_owned();
            let frame = read_frame(&path, &ReplayDefaults::default()).expect("a real frame");
            (name, frame)
        })
        .collect();
    let mut out = PerceptionOutput::default();
    let mut group = c.benchmark_group("real_frame");
    for (name, frame) in &frames {
        let camera = frame.camera_frame().expect("an organized frame");
        let mut timings: Vec<StageTimings> = Vec::new();
        group.bench_function(name.as_str(), |b| {
            b.iter(|| {
                perception
                    .process_into(&camera, &mut out)
                    .expect("valid frame");
                timings.push(out.timings);
                std::hint::black_box(out.pair_probabilities.len())
            })
        });
        let stage = |f: fn(&StageTimings) -> f64| {
            jumble_stats::median(&timings.iter().map(f).collect::<Vec<_>>())
        };
        eprintln!(
            "{name}: {} patches; stage medians over {} runs (ms): preprocess {:.2}, normals {:.2}, \
             segmentation {:.2}, patch graph {:.2}, pairs {:.2}, total {:.2}",
            out.patches.len(),
            timings.len(),
            stage(|t| t.preprocess_ms),
            stage(|t| t.normals_ms),
            stage(|t| t.segment_ms),
            stage(|t| t.graph_ms),
            stage(|t| t.pairs_ms),
            stage(|t| t.total_ms),
        );
    }
    group.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(30);
    targets = bench
}
criterion_main!(benches);
