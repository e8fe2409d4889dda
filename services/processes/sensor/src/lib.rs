//! The sensor process: publishes organized RGB-D clouds on `camera/points`.
//!
//! Sources: the simulated Kinect (renders the world published on `sim/world`, straight into the
//! shared-memory sample, after every settled world state and again when idle), or a directory
//! of PCD files recorded on a real camera (advanced one file per executed grasp, so a recording
//! drives the loop step by step). Any published frame can also be recorded to PCD.

pub mod pcd;

use anyhow::Context;
use jumble_ipc::StatsReporter;
use jumble_ipc::{self as ipc, IpcContext};
use jumble_sim::{Camera, Catalogue, Location, ObjectPose, ObjectState, SimConfig, WorldSnapshot};
use jumble_types::messages::{
    CameraHeader, LabelHeader, MAX_CLOUD_POINTS, WIRE_VERSION, WorldObject,
};
use jumble_types::services::{self, Deployment};
use jumble_types::time::monotonic_ns;
use jumble_types::{LABEL_BACKGROUND, PointXYZRGB};
use rand::SeedableRng;
use rand_xoshiro::Xoshiro256PlusPlus;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use std::time::{Duration, Instant};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SensorConfig {
    /// Re-render the unchanged world after this long without a new one (a real camera streams;
    /// this keeps the loop alive when a consumer restarted or dropped a frame).
    pub republish_ms: f64,
    /// Render budget per frame (ms).
    pub budget_ms: f64,
    /// Seed of the camera noise.
    pub noise_seed: u64,
}

impl Default for SensorConfig {
    fn default() -> Self {
        SensorConfig {
            republish_ms: 1500.0,
            budget_ms: 100.0,
            noise_seed: 7,
        }
    }
}

pub enum Source {
    /// Render the simulated world.
    Sim {
        sim: Box<SimConfig>,
        catalogue: Catalogue,
    },
    /// Replay the PCD files of a directory in name order.
    Replay {
        dir: PathBuf,
        defaults: pcd::ReplayDefaults,
    },
}

pub struct SensorArgs {
    pub deployment: Deployment,
    pub config: SensorConfig,
    pub source: Source,
    /// Also write every published frame to this directory as PCD.
    pub record: Option<PathBuf>,
}

fn object_state(o: &WorldObject) -> Option<ObjectState> {
    Some(ObjectState {
        id: u16::try_from(o.id).ok()?,
        kind: o.kind,
        pose: ObjectPose {
            position: o.position,
            rotation: o.rotation,
        },
        location: Location::from_u8(o.location)?,
    })
}

pub fn run(args: SensorArgs) -> anyhow::Result<()> {
    match args.source {
        Source::Sim {
            ref sim,
            ref catalogue,
        } => run_sim(&args, sim, catalogue),
        Source::Replay {
            ref dir,
            ref defaults,
        } => run_replay(&args, dir, defaults),
    }
}

fn run_sim(args: &SensorArgs, sim: &SimConfig, catalogue: &Catalogue) -> anyhow::Result<()> {
    let d = &args.deployment;
    let camera = Camera::from_config(sim)?;
    let (width, height) = (camera.width(), camera.height());
    let n = width as usize * height as usize;
    anyhow::ensure!(
        n <= MAX_CLOUD_POINTS,
        "camera {width}x{height} exceeds the wire capacity"
    );
    let node = ipc::node(d, "sensor")?;
    let world_sub = ipc::world(&node, d)?
        .subscriber_builder()
        .create()
        .ctx(|| "world subscriber".into())?;
    let world_listener = ipc::listener(&node, d, services::SIM_WORLD)?;
    let camera_pub = ipc::camera_publisher(&ipc::camera(&node, d)?)?;
    let labels_pub = ipc::labels_publisher(&ipc::labels(&node, d)?)?;
    let camera_notifier = ipc::notifier(&node, d, services::CAMERA_POINTS)?;
    let mut stats = StatsReporter::new(&node, d, "sensor")?;
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(args.config.noise_seed ^ monotonic_ns());
    let mut world: Option<(jumble_types::messages::WorldHeader, WorldSnapshot)> = None;
    let mut last_seq = u64::MAX;
    let mut last_publish = Instant::now();
    let mut dropped_worlds = 0u64;

    while ipc::wait(&node, &world_listener, Duration::from_millis(100)) {
        while let Some(sample) = world_sub.receive().ctx(|| "receive world".into())? {
            let h = *sample.user_header();
            let objects = sample.payload();
            let parsed = h
                .validate(objects, catalogue.len())
                .map_err(|e| e.to_string())
                .and_then(|()| {
                    objects
                        .iter()
                        .map(object_state)
                        .collect::<Option<Vec<_>>>()
                        .ok_or("bad object".to_string())
                })
                .and_then(|states| {
                    WorldSnapshot::from_states(catalogue, &sim.table, &states)
                        .map_err(|e| e.to_string())
                });
            match parsed {
                Ok(snapshot) => world = Some((h, snapshot)),
                Err(e) => {
                    dropped_worlds += 1;
                    tracing::warn!(error = %e, dropped_worlds, "dropped a malformed world state");
                }
            }
        }
        let Some((wh, snapshot)) = &world else {
            continue;
        };
        let fresh = wh.world_seq != last_seq;
        if !fresh && last_publish.elapsed().as_secs_f64() * 1e3 < args.config.republish_ms {
            continue;
        }
        let started = Instant::now();
        let frame_id = monotonic_ns();
        let mut points = camera_pub
            .loan_slice_uninit(n)
            .ctx(|| "loan camera frame".into())?
            .write_from_fn(|_| PointXYZRGB::INVALID);
        let mut labels = labels_pub
            .loan_slice_uninit(n)
            .ctx(|| "loan labels".into())?
            .write_from_fn(|_| LABEL_BACKGROUND);
        let render = camera.render(
            snapshot,
            &mut rng,
            points.payload_mut(),
            labels.payload_mut(),
        )?;
        let header = CameraHeader {
            version: WIRE_VERSION,
            width,
            height,
            has_labels: 1,
            frame_id,
            capture_ns: frame_id,
            intrinsics: camera.intrinsics(),
            world_from_camera: camera.world_from_camera(),
            workspace: sim.workspace.aabb(),
            table_z: 0.0,
            episode: wh.episode,
            step: wh.step,
            _pad: 0,
        };
        *labels.user_header_mut() = LabelHeader {
            version: WIRE_VERSION,
            width,
            height,
            _pad: 0,
            frame_id,
        };
        *points.user_header_mut() = header;
        if let Some(dir) = &args.record {
            let path = dir.join(format!("{frame_id:020}.pcd"));
            pcd::write_frame(&path, &header, points.payload(), Some(labels.payload()))
                .with_context(|| format!("record {}", path.display()))?;
        }
        // Labels first: the oracle sampler pairs them with the frame when the frame arrives.
        labels.send().ctx(|| "send labels".into())?;
        points.send().ctx(|| "send frame".into())?;
        camera_notifier.notify().ctx(|| "notify camera".into())?;
        last_seq = wh.world_seq;
        last_publish = Instant::now();
        tracing::debug!(
            frame = frame_id,
            episode = wh.episode,
            step = wh.step,
            fresh,
            valid = render.valid,
            "published a frame"
        );
        stats.record(frame_id, "render", started, args.config.budget_ms);
        stats.flush(frame_id)?;
    }
    tracing::info!("sensor shutting down");
    Ok(())
}

fn run_replay(
    args: &SensorArgs,
    dir: &std::path::Path,
    defaults: &pcd::ReplayDefaults,
) -> anyhow::Result<()> {
    let d = &args.deployment;
    let replay = pcd::ReplayDirectory::open(dir)?;
    let node = ipc::node(d, "sensor")?;
    let history_sub = ipc::history(&node, d)?
        .subscriber_builder()
        .create()
        .ctx(|| "history subscriber".into())?;
    let history_listener = ipc::listener(&node, d, services::CONTROL_HISTORY)?;
    let camera_pub = ipc::camera_publisher(&ipc::camera(&node, d)?)?;
    let labels_pub = ipc::labels_publisher(&ipc::labels(&node, d)?)?;
    let camera_notifier = ipc::notifier(&node, d, services::CAMERA_POINTS)?;
    let mut stats = StatsReporter::new(&node, d, "sensor")?;
    let mut frames = replay.frames(defaults);
    let mut executed_steps = 0u64;
    let mut published_steps = None;
    let mut dropped = 0u64;
    let mut last_publish = Instant::now();
    let mut current: Option<pcd::ReplayedFrame> = None;

    while ipc::wait(&node, &history_listener, Duration::from_millis(100)) {
        while let Some(sample) = history_sub.receive().ctx(|| "receive history".into())? {
            executed_steps = executed_steps.max(sample.payload().len() as u64);
        }
        let advance = published_steps != Some(executed_steps);
        if !advance && last_publish.elapsed().as_secs_f64() * 1e3 < args.config.republish_ms {
            continue;
        }
        if advance {
            // A corrupt or truncated file stops the replay with a message naming it.
            current = match frames.next() {
                Some(frame) => {
                    let frame = frame?;
                    // The oversegmentation works on the image grid: an unorganized cloud is useless.
                    frame.require_organized()?;
                    Some(frame)
                }
                None => {
                    tracing::info!("replay finished: no more PCD files");
                    return Ok(());
                }
            };
        }
        let Some(frame) = &current else { continue };
        let started = Instant::now();
        let n = frame.points.len();
        let frame_id = monotonic_ns();
        let mut header = frame.camera_header(frame_id);
        header.frame_id = frame_id;
        if let Err(e) = header.validate(n) {
            dropped += 1;
            tracing::warn!(error = %e, dropped, "dropped a replayed frame the wire cannot carry");
            published_steps = Some(executed_steps);
            continue;
        }
        if let Some(labels) = &frame.labels {
            let mut l = labels_pub
                .loan_slice_uninit(n)
                .ctx(|| "loan labels".into())?
                .write_from_slice(labels);
            *l.user_header_mut() = LabelHeader {
                version: WIRE_VERSION,
                width: header.width,
                height: header.height,
                _pad: 0,
                frame_id,
            };
            l.send().ctx(|| "send labels".into())?;
        }
        let mut sample = camera_pub
            .loan_slice_uninit(n)
            .ctx(|| "loan camera frame".into())?
            .write_from_slice(&frame.points);
        *sample.user_header_mut() = header;
        sample.send().ctx(|| "send frame".into())?;
        camera_notifier.notify().ctx(|| "notify camera".into())?;
        published_steps = Some(executed_steps);
        last_publish = Instant::now();
        stats.record(frame_id, "replay", started, args.config.budget_ms);
        stats.flush(frame_id)?;
    }
    Ok(())
}
