//! The sensor process: publishes organized RGB-D clouds on `camera/points`.
//!
//! Sources: the simulated Kinect (renders the world published on `sim/world`, straight into the
//! shared-memory sample, after every settled world state and again when idle), or a directory
//! of PCD files recorded on a real camera (advanced one file per executed grasp, so a recording
//! drives the loop step by step). Any published frame can also be recorded to PCD.

pub mod pcd;

use anyhow::Context;
use iceoryx2::port::publisher::Publisher;
use jumble_ipc::{self as ipc, Ipc, IpcContext, OpenTopic, Output, Process};
use jumble_sim::{Camera, Catalogue, ObjectPose, ObjectState, SimConfig, WorldSnapshot};
use jumble_types::Location;
use jumble_types::messages::{
    CameraHeader, LabelHeader, MAX_CLOUD_POINTS, WIRE_VERSION, WorldHeader, WorldObject,
};
use jumble_types::services::Deployment;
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
        location: Location::from_code(o.location).ok()?,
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

/// What the sensor publishes: the cloud on `camera/points` (with its event) and the
/// ground-truth labels on `sim/labels` when the source has them.
struct CameraOut {
    frames: Output<[PointXYZRGB], CameraHeader>,
    labels: Publisher<Ipc, [u16], LabelHeader>,
}

impl CameraOut {
    fn open(process: &Process) -> anyhow::Result<CameraOut> {
        let labels = ipc::LABELS.open(&process.node, &process.deployment)?;
        Ok(CameraOut {
            frames: process.publish(&ipc::CAMERA)?,
            labels: ipc::LABELS.publisher(&labels)?,
        })
    }
}

fn label_header(camera: &CameraHeader) -> LabelHeader {
    LabelHeader {
        version: WIRE_VERSION,
        width: camera.width,
        height: camera.height,
        _pad: 0,
        frame_id: camera.frame_id,
    }
}

/// The newest world state on `sim/world` as a renderable snapshot, or why it is malformed.
fn snapshot_of(
    header: &WorldHeader,
    objects: &[WorldObject],
    sim: &SimConfig,
    catalogue: &Catalogue,
) -> Result<WorldSnapshot, String> {
    header
        .validate(objects, catalogue.len())
        .map_err(|e| e.to_string())?;
    let states = objects
        .iter()
        .map(object_state)
        .collect::<Option<Vec<_>>>()
        .ok_or("an object with a bad id or location")?;
    WorldSnapshot::from_states(catalogue, &sim.table, &states).map_err(|e| e.to_string())
}

/// The simulated Kinect: renders every new world state, and the unchanged one again after
/// `republish_ms`, straight into the shared-memory samples.
fn run_sim(args: &SensorArgs, sim: &SimConfig, catalogue: &Catalogue) -> anyhow::Result<()> {
    let d = &args.deployment;
    let camera = Camera::from_config(sim)?;
    let (width, height) = (camera.width(), camera.height());
    anyhow::ensure!(
        width as usize * height as usize <= MAX_CLOUD_POINTS,
        "camera {width}x{height} exceeds the wire capacity"
    );
    let mut process = Process::open(d, "sensor")?;
    let worlds = process.subscribe(&ipc::WORLD)?;
    let out = CameraOut::open(&process)?;
    let mut world: Option<(WorldHeader, WorldSnapshot)> = None;
    let mut last_seq = u64::MAX;
    // Frames rendered of the current world state (0 for the first, then republications).
    let mut repeat = 0u64;
    let mut last_publish = Instant::now();

    while process.wait(&worlds, Duration::from_millis(100)) {
        // The world state held after this drain was the world's at least until this instant.
        let before_drain = monotonic_ns();
        worlds.drain(|sample| {
            let h = *sample.user_header();
            match snapshot_of(&h, sample.payload(), sim, catalogue) {
                Ok(snapshot) => world = Some((h, snapshot)),
                Err(e) => {
                    process.drops.record(worlds.what(), e);
                }
            }
        })?;
        let Some((wh, snapshot)) = &world else {
            continue;
        };
        let fresh = wh.world_seq != last_seq;
        if !fresh && last_publish.elapsed().as_secs_f64() * 1e3 < args.config.republish_ms {
            continue;
        }
        let started = Instant::now();
        let mut header = CameraHeader {
            version: WIRE_VERSION,
            width,
            height,
            has_labels: 1,
            frame_id: before_drain,
            capture_ns: before_drain,
            intrinsics: camera.intrinsics(),
            world_from_camera: camera.world_from_camera(),
            workspace: sim.workspace.aabb(),
            table_z: 0.0,
            episode: wh.episode,
            step: wh.step,
            _pad: 0,
        };
        repeat = if fresh { 0 } else { repeat + 1 };
        let mut rng =
            Xoshiro256PlusPlus::seed_from_u64(noise_seed(args.config.noise_seed, wh, repeat));
        // Control takes a frame captured after the arm's motion ended, and the arm stamps that
        // end just after sending the new world state. So a new state's frame is stamped once
        // rendered (well after that stamp), a republished one at `before_drain` (before any
        // newer state was visible): neither can pass for a picture it is not.
        let stamp = (!fresh).then_some(before_drain);
        let valid = render_frame(
            &camera,
            snapshot,
            &mut rng,
            (&mut header, stamp),
            &out,
            args,
        )?;
        last_seq = wh.world_seq;
        last_publish = Instant::now();
        tracing::debug!(
            frame = header.frame_id,
            episode = wh.episode,
            step = wh.step,
            fresh,
            valid,
            "published a frame"
        );
        let stats = &mut process.stats;
        stats.record(header.frame_id, "render", started, args.config.budget_ms);
        stats.flush(header.frame_id)?;
    }
    process.finish();
    Ok(())
}

/// The camera noise of a frame: a function of the scene, the step and how many frames of this
/// world state came before, so a scene renders alike for every method and every run that plays
/// it (the paired design of `jumble experiment`), and a republication is a new exposure.
fn noise_seed(seed: u64, world: &WorldHeader, repeat: u64) -> u64 {
    jumble_types::seed::mix(&[seed, world.scene_seed, u64::from(world.step), repeat])
}

/// Render `snapshot` into loaned samples, stamp the header with `stamp` (or the moment the
/// render is done), record it when asked, publish labels then cloud (the oracle sampler pairs
/// the labels with the frame when the frame arrives). Returns the number of valid returns.
fn render_frame(
    camera: &Camera,
    snapshot: &WorldSnapshot,
    rng: &mut Xoshiro256PlusPlus,
    (header, stamp): (&mut CameraHeader, Option<u64>),
    out: &CameraOut,
    args: &SensorArgs,
) -> anyhow::Result<u32> {
    let n = header.width as usize * header.height as usize;
    let mut points = out
        .frames
        .publisher
        .loan_slice_uninit(n)
        .ctx(|| "loan camera frame".into())?
        .write_from_fn(|_| PointXYZRGB::INVALID);
    let mut labels = out
        .labels
        .loan_slice_uninit(n)
        .ctx(|| "loan labels".into())?
        .write_from_fn(|_| LABEL_BACKGROUND);
    let render = camera.render(snapshot, rng, points.payload_mut(), labels.payload_mut())?;
    let captured = stamp.unwrap_or_else(monotonic_ns);
    (header.frame_id, header.capture_ns) = (captured, captured);
    *labels.user_header_mut() = label_header(header);
    *points.user_header_mut() = *header;
    if let Some(dir) = &args.record {
        let path = dir.join(format!("{:020}.pcd", header.frame_id));
        pcd::write_frame(&path, header, points.payload(), Some(labels.payload()))
            .with_context(|| format!("record {}", path.display()))?;
    }
    labels.send().ctx(|| "send labels".into())?;
    points.send().ctx(|| "send frame".into())?;
    out.frames.notify()?;
    Ok(render.valid)
}

/// A recording: one PCD file per executed grasp (the grasp history's length says how many
/// were executed), the current one again after `republish_ms`.
fn run_replay(
    args: &SensorArgs,
    dir: &std::path::Path,
    defaults: &pcd::ReplayDefaults,
) -> anyhow::Result<()> {
    let d = &args.deployment;
    let replay = pcd::ReplayDirectory::open(dir)?;
    let mut process = Process::open(d, "sensor")?;
    let history = process.subscribe(&ipc::HISTORY)?;
    let out = CameraOut::open(&process)?;
    let mut frames = replay.frames(defaults);
    let mut executed_steps = 0u64;
    let mut published_steps = None;
    let mut last_publish = Instant::now();
    let mut current: Option<pcd::ReplayedFrame> = None;

    while process.wait(&history, Duration::from_millis(100)) {
        history.drain(|sample| {
            executed_steps = executed_steps.max(sample.payload().len() as u64);
        })?;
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
                    if let Some(support) = &frame.support {
                        let plane = &support.plane;
                        tracing::info!(
                            "{}: no sidecar; the world of its support plane ({:.1} % of the \
                             points, camera {:.3} m above it, tilted {:.1} deg)",
                            frame.path.display(),
                            100.0 * plane.inlier_fraction(),
                            plane.offset,
                            plane.camera_tilt_deg()
                        );
                    }
                    Some(frame)
                }
                None => {
                    tracing::info!("replay finished: no more PCD files");
                    process.finish();
                    return Ok(());
                }
            };
        }
        let Some(frame) = &current else { continue };
        let started = Instant::now();
        let frame_id = monotonic_ns();
        published_steps = Some(executed_steps);
        let header = CameraHeader {
            frame_id,
            ..frame.camera_header(frame_id)
        };
        if let Err(e) = header.validate(frame.points.len()) {
            process.drops.record("replayed frame", e);
            continue;
        }
        publish_copy(&out, &header, &frame.points, frame.labels.as_deref())?;
        last_publish = Instant::now();
        let stats = &mut process.stats;
        stats.record(frame_id, "replay", started, args.config.budget_ms);
        stats.flush(frame_id)?;
    }
    process.finish();
    Ok(())
}

/// Publish a frame held in memory (a replayed file): labels first, then the cloud.
fn publish_copy(
    out: &CameraOut,
    header: &CameraHeader,
    points: &[PointXYZRGB],
    labels: Option<&[u16]>,
) -> anyhow::Result<()> {
    if let Some(labels) = labels {
        let mut sample = out
            .labels
            .loan_slice_uninit(labels.len())
            .ctx(|| "loan labels".into())?
            .write_from_slice(labels);
        *sample.user_header_mut() = label_header(header);
        sample.send().ctx(|| "send labels".into())?;
    }
    let mut sample = out
        .frames
        .publisher
        .loan_slice_uninit(points.len())
        .ctx(|| "loan camera frame".into())?
        .write_from_slice(points);
    *sample.user_header_mut() = *header;
    sample.send().ctx(|| "send frame".into())?;
    out.frames.notify()?;
    Ok(())
}
