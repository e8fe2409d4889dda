//! `jumble perceive FILE.pcd... --out DIR [--json] [--config FILE] [--seed S]`: jumble's
//! perception and belief on recorded or real frames, without the rest of the system -- what a
//! user with a real camera runs first.
//!
//! Each frame goes through the sampler's own code (`jumble_sampler::learned_perception` and
//! `learned_belief_of`, under the config's `[sampler]` budget and pair model): the
//! oversegmentation into patches, the patch graph with the pair model's P(same object), and the
//! MCMC over compositions. `DIR/<file stem>/` then holds `camera.png` (the camera image, black
//! where there is no return), `patches.png`, `connections.png`, `compositions.png` (the five
//! most likely compositions, particles that are the same composition aggregated) and
//! `perceive.json` (the frame's `--json` line and more: calibration source, counts, MCMC report,
//! the connections with their pair probabilities, and a table of the patches: points, mean
//! pixel, world centroid, lowest and highest z, size, normal, colour, occluded border). The
//! perception is always the learned one (`[sampler] perception = "oracle"` is ignored: the
//! oracle reads ground truth, it does not perceive), and the grasp history is empty.
//!
//! stdout is a table, a line per frame and the medians; with `--json` it is JSON Lines instead:
//! one compact object per frame, in the order of the files, written as each frame is done
//! (`jumble perceive *.pcd --out DIR --json | jq .patches`), with exactly the keys of
//! [`FrameLine`]:
//!
//! ```text
//! {"file", "points", "patches", "connections", "truncated",
//!  "plane": {"normal", "offset", "inliers"} or null,
//!  "compositions": [{"probability", "hypotheses": [[patch id, ...], ...]}, ...],
//!  "ms": {"reading", "preprocessing", "normals", "segmentation", "patch_graph",
//!         "pair_probabilities", "belief", "total"}}
//! ```
//!
//! A frame without a calibration sidecar (`NAME.pcd.json`) is read as `jumble sensor --replay`
//! reads it: with [`ReplayDefaults`] (the world of its support plane, or the fixed defaults
//! when it has none), which is said on stderr. Bad input -- a missing file, not
//! a PCD, an unorganized cloud, a cloud beyond the wire caps, a 640 x 480-less cloud without a
//! sidecar (the default intrinsics are a 640 x 480 Kinect's) -- exits 2 naming the file; the
//! lines of the frames before it are printed.

mod compositions;
mod pictures;

pub use compositions::{Composition, top_compositions};

use crate::config::JumbleConfig;
use crate::error::{BadInput, CliError, CliResult};
use anyhow::Context;
use jumble_ipc::Budget;
use jumble_perception::Plane;
use jumble_sampler::{
    LearnedRequest, encode_belief, learned_belief_of, learned_perception, segmentation_mismatch,
};
use jumble_sensor::pcd::{MetaSource, ReplayDefaults, ReplayedFrame, read_frame, sidecar_path};
use jumble_types::belief::{BeliefView, pair_index};
use serde::Serialize;
use serde_json::{Value, json};
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// How many compositions are drawn and reported per frame.
pub const TOP_COMPOSITIONS: usize = 5;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// PCD files: recorded by `jumble run --record`, or from a real camera.
    #[arg(required = true)]
    pub files: Vec<PathBuf>,
    /// Output directory: one subdirectory per file (its stem).
    #[arg(long)]
    pub out: PathBuf,
    /// Print JSON Lines on stdout instead of the table: one compact object per frame, in the
    /// order of the files, `{"file", "points", "patches", "connections", "truncated", "plane":
    /// {"normal", "offset", "inliers"} or null, "compositions": [{"probability",
    /// "hypotheses"}], "ms": {stage: ms, "total"}}` (the plane in the world frame, normal · p +
    /// offset = height above it; hypotheses as lists of patch ids; the five most likely
    /// compositions).
    #[arg(long)]
    pub json: bool,
    /// Configuration file (TOML): its `[sampler]` section (budget, segmentation, pair model,
    /// MCMC) is used; the built-in defaults when absent.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Seed of the MCMC; each frame's id when absent (as the sampler seeds it).
    #[arg(long)]
    pub seed: Option<u64>,
}

pub fn run(args: Args) -> CliResult {
    let config = JumbleConfig::load(args.config.as_deref())?;
    let mut perception = learned_perception(&config.sampler)
        .context("the pair model or segmentation of the config")
        .bad_input()?;
    if let Some(warning) = segmentation_mismatch(perception.model(), &config.sampler) {
        eprintln!("jumble: warning: {warning}");
    }
    let stems = output_names(&args.files)?;
    let mut frames = Vec::new();
    for (k, (path, stem)) in args.files.iter().zip(&stems).enumerate() {
        let dir = args.out.join(stem);
        let work = FrameJob {
            path,
            dir: &dir,
            seed: args.seed,
            config: &config,
        };
        let line = work.run(&mut perception).map_err(|mut e| {
            if args.files.len() > 1 {
                e.error = e
                    .error
                    .context(format!("frame {} of {}", k + 1, args.files.len()));
            }
            e
        })?;
        // One line per frame as soon as it is done, so that a pipe sees the frames stream in.
        if args.json {
            super::print_stdout(&(serde_json::to_string(&line)? + "\n"))?;
        }
        frames.push((stem.as_str(), line));
    }
    if !args.json {
        super::print_stdout(&table(&frames))?;
    }
    Ok(())
}

/// Each file's output directory name (its stem); two files with one stem are refused, since
/// they would write the same directory.
fn output_names(files: &[PathBuf]) -> Result<Vec<String>, CliError> {
    let mut seen = BTreeSet::new();
    let mut names = Vec::new();
    for f in files {
        let stem = f
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .filter(|s| !s.is_empty())
            .ok_or_else(|| {
                CliError::bad_input(anyhow::anyhow!("{}: not a file name", f.display()))
            })?;
        if !seen.insert(stem.clone()) {
            return Err(CliError::bad_input(anyhow::anyhow!(
                "{}: another file has the stem {stem:?}, and both would write {stem}/; rename one",
                f.display()
            )));
        }
        names.push(stem);
    }
    Ok(names)
}

/// One frame as `--json` prints it (one line of JSON Lines) and as its `perceive.json` begins.
#[derive(Clone, Debug, Serialize)]
pub struct FrameLine {
    /// The file as given on the command line.
    pub file: String,
    /// Valid points (a return) of the frame.
    pub points: usize,
    /// Patches and possible direct connections in the belief.
    pub patches: usize,
    pub connections: usize,
    /// Whether patches or connections were dropped to fit the belief message's caps.
    pub truncated: bool,
    /// The support plane the perception removed; `None` (null) when it found none.
    pub plane: Option<RemovedPlane>,
    /// The [`TOP_COMPOSITIONS`] most likely compositions, most likely first.
    pub compositions: Vec<Composition>,
    pub ms: StageMs,
}

/// The support plane removed from a frame, in the world frame: `normal` is a unit vector up,
/// and `normal · p + offset` is the height of a point `p` above the plane.
#[derive(Clone, Copy, Debug, Serialize)]
pub struct RemovedPlane {
    pub normal: [f32; 3],
    pub offset: f32,
    /// Points of the frame on the plane.
    pub inliers: u32,
}

impl From<&Plane> for RemovedPlane {
    fn from(p: &Plane) -> Self {
        RemovedPlane {
            normal: p.normal,
            // + 0.0: a table at height 0 is offset 0, not the -0 of its negation.
            offset: p.offset + 0.0,
            inliers: p.inliers,
        }
    }
}

/// The time of each stage of one frame (ms), in pipeline order, and `total`: the perception and
/// the belief, the sampler's budgeted work (reading the file is outside it).
#[derive(Clone, Copy, Debug, Serialize)]
pub struct StageMs {
    pub reading: f64,
    pub preprocessing: f64,
    pub normals: f64,
    pub segmentation: f64,
    pub patch_graph: f64,
    pub pair_probabilities: f64,
    pub belief: f64,
    pub total: f64,
}

impl StageMs {
    /// `(name, ms)` of every stage in pipeline order, `total` last (the names of the JSON).
    fn entries(&self) -> [(&'static str, f64); 8] {
        [
            ("reading", self.reading),
            ("preprocessing", self.preprocessing),
            ("normals", self.normals),
            ("segmentation", self.segmentation),
            ("patch_graph", self.patch_graph),
            ("pair_probabilities", self.pair_probabilities),
            ("belief", self.belief),
            ("total", self.total),
        ]
    }
}

/// One frame to perceive.
struct FrameJob<'a> {
    path: &'a Path,
    dir: &'a Path,
    seed: Option<u64>,
    config: &'a JumbleConfig,
}

impl FrameJob<'_> {
    /// Read, perceive, draw and write one frame: its line, which `perceive.json` extends.
    fn run(&self, perception: &mut jumble_perception::Perception) -> Result<FrameLine, CliError> {
        let t = Instant::now();
        let frame = read_frame(self.path, &ReplayDefaults::default()).bad_input()?;
        let reading_ms = ms_since(t);
        check_calibration(&frame)?;
        let camera = frame.camera_frame().bad_input()?;
        let sampler = &self.config.sampler;
        let budget = Budget::start(sampler.budget_ms);
        let out = perception
            .process(&camera)
            .with_context(|| format!("{}: perception", self.path.display()))
            .bad_input()?;
        let (timings, plane) = (out.timings, out.plane);
        let (truncated, dropped_connections) = (out.truncated, out.dropped_connections);
        let dropped_thin = out.dropped_thin;
        let request = LearnedRequest {
            history: &[],
            seed: self.seed.unwrap_or(frame.header.frame_id),
            deadline: budget.deadline(sampler.publish_reserve_ms, 1.0),
        };
        let (belief, belief_timings) =
            learned_belief_of(&camera, out, sampler, &self.config.planner.grasp, &request)
                .map_err(|e| {
                    CliError::bad_input(anyhow::anyhow!("{}: {e}", self.path.display()))
                })?;
        let elapsed_ms = budget.elapsed_ms();
        let encoded = encode_belief(&frame.header, &belief)
            .with_context(|| format!("{}: the belief/particles message", self.path.display()))
            .bad_input()?;
        let view = BeliefView::parse(&encoded.header, encoded.bytes())
            .context("the encoded belief does not parse")?;
        let line = FrameLine {
            file: self.path.to_string_lossy().into_owned(),
            points: frame.points.iter().filter(|p| p.is_valid()).count(),
            patches: view.patches.len(),
            connections: view.edges.len(),
            truncated,
            plane: plane.as_ref().map(RemovedPlane::from),
            compositions: top_compositions(
                view.particles
                    .iter()
                    .enumerate()
                    .map(|(k, p)| (f64::from(p.weight), particle_labels(&view, k))),
                TOP_COMPOSITIONS,
            ),
            ms: StageMs {
                reading: reading_ms,
                preprocessing: timings.preprocess_ms,
                normals: timings.normals_ms,
                segmentation: timings.segment_ms,
                patch_graph: timings.graph_ms,
                pair_probabilities: timings.pairs_ms,
                belief: belief_timings.mcmc_ms
                    + belief_timings.condition_ms
                    + belief_timings.hallucinate_ms,
                total: elapsed_ms,
            },
        };
        std::fs::create_dir_all(self.dir)
            .with_context(|| format!("create {}", self.dir.display()))?;
        let t = Instant::now();
        pictures::Pictures::new(&frame.header, &view, &frame.points)?
            .write(self.dir, &line.compositions)?;
        let mut summary = serde_json::to_value(&line)?;
        let details = json!({
            "out": self.dir.to_string_lossy(),
            "frame_id": frame.header.frame_id,
            "calibration": match frame.meta_source {
                MetaSource::Sidecar => "sidecar",
                MetaSource::SupportPlane => "support_plane",
                MetaSource::Defaults => "defaults",
            },
            "plane_source": plane.map(|p| p.source),
            "counts": {
                "patch_points": view.points.len(),
                "particles": view.particles.len(),
                "dropped_patches": belief.set.dropped,
                "dropped_connections": dropped_connections,
                "dropped_thin_fragments": dropped_thin,
            },
            "mcmc": {
                "samples_drawn": belief.report.samples_drawn,
                "min_ess": belief.report.min_ess,
                "coalesced": belief.report.coalesced,
                "deadline_missed": elapsed_ms > sampler.budget_ms,
                "budget_ms": sampler.budget_ms,
            },
            "edges": edges_json(&view),
            "pair_probabilities": pair_rows_json(&view),
            "patch_table": patch_table_json(&view, frame.header.width),
            "pictures_ms": ms_since(t),
        });
        if let (Value::Object(s), Value::Object(d)) = (&mut summary, details) {
            s.extend(d);
        }
        let path = self.dir.join("perceive.json");
        std::fs::write(&path, serde_json::to_string_pretty(&summary)? + "\n")
            .with_context(|| format!("write {}", path.display()))?;
        Ok(line)
    }
}

/// A frame without a sidecar is perceived with the replay defaults, which is said; the default
/// intrinsics are a 640 x 480 Kinect's, so a cloud of another size cannot use them.
fn check_calibration(frame: &ReplayedFrame) -> Result<(), CliError> {
    if frame.meta_source == MetaSource::Sidecar || !frame.is_organized() {
        return Ok(());
    }
    let d = ReplayDefaults::fixed();
    let (w, h) = (frame.header.width, frame.header.height);
    let sidecar = sidecar_path(&frame.path);
    if (w, h) != (640, 480) {
        return Err(CliError::bad_input(anyhow::anyhow!(
            "{}: a {w} x {h} cloud without its calibration sidecar {}: the default intrinsics \
             are a 640 x 480 Kinect's; write the sidecar (format {}) with this camera's",
            frame.path.display(),
            sidecar.display(),
            jumble_sensor::pcd::SIDECAR_FORMAT,
        )));
    }
    if let Some(support) = &frame.support {
        let plane = &support.plane;
        eprintln!(
            "jumble: {}: no calibration sidecar {}; Kinect v1 intrinsics and the world of the \
             support plane found by RANSAC (camera-frame normal {:.3?}, {:.3} m below the \
             camera, {:.1} % of the valid points, camera tilt {:.1} deg); `jumble calibrate` \
             writes it as the sidecar to check and edit",
            frame.path.display(),
            sidecar.display(),
            plane.normal,
            plane.offset,
            100.0 * plane.inlier_fraction(),
            plane.camera_tilt_deg(),
        );
        return Ok(());
    }
    eprintln!(
        "jumble: {}: no calibration sidecar {}; no support plane found; using the fixed replay \
         defaults: Kinect v1 intrinsics \
         (fx {} fy {} cx {} cy {}), the camera frame as the world frame (z forward, y down), \
         the workspace box {:?}..{:?} m, the table height unknown (a RANSAC plane, horizontal \
         in that world: a table seen at an angle is not, and few or no patches are found); \
         write the sidecar (format {}) with the camera's calibration",
        frame.path.display(),
        sidecar.display(),
        d.intrinsics.fx,
        d.intrinsics.fy,
        d.intrinsics.cx,
        d.intrinsics.cy,
        d.workspace.min,
        d.workspace.max,
        jumble_sensor::pcd::SIDECAR_FORMAT,
    );
    Ok(())
}

fn ms_since(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

/// The labels row of particle `k` (the view is validated, so the row exists).
fn particle_labels<'a>(view: &BeliefView<'a>, k: usize) -> &'a [u16] {
    let n = view.patches.len();
    view.labels.get(k * n..(k + 1) * n).unwrap_or(&[])
}

/// The possible direct connections with their pair probabilities.
fn edges_json(view: &BeliefView) -> Value {
    let n = view.patches.len();
    json!(
        view.edges
            .iter()
            .map(|e| {
                let p = view.pairs.get(pair_index(n, e.a.into(), e.b.into()));
                json!({"a": e.a, "b": e.b, "p": p})
            })
            .collect::<Vec<_>>()
    )
}

/// P(same object) of every pair as rows: row `i` holds the pairs `(i, j)` for `j > i`, so a
/// person can ask why two patches that do not touch stay apart (Algorithm 1 joins two groups on
/// the product over all their pairs, not only the connected ones).
fn pair_rows_json(view: &BeliefView) -> Value {
    let n = view.patches.len();
    let round = |p: f32| (f64::from(p) * 1e4).round() / 1e4;
    json!(
        (0..n)
            .map(|i| {
                ((i + 1)..n)
                    .map(|j| view.pairs.get(pair_index(n, i, j)).copied().map(round))
                    .collect::<Vec<_>>()
            })
            .collect::<Vec<_>>()
    )
}

/// Per patch what a person checking the segmentation asks of it: its points, where it is in
/// the image (the mean pixel) and in the world (its centroid and its lowest and highest world
/// z: heights above the plane when the world is the support plane's), its size, normal and
/// colour, and how much of its border a nearer patch hides.
fn patch_table_json(view: &BeliefView, width: u32) -> Value {
    let width = width.max(1);
    let round = |v: [f32; 3], scale: f32| v.map(|x| (x * scale).round() / scale);
    json!(
        view.patches
            .iter()
            .enumerate()
            .map(|(id, p)| {
                let start = p.point_start as usize;
                let points = view
                    .points
                    .get(start..start + p.point_count as usize)
                    .unwrap_or(&[]);
                let (mut u, mut v) = (0.0f64, 0.0f64);
                for q in points {
                    u += f64::from(q.pixel % width);
                    v += f64::from(q.pixel / width);
                }
                let n = points.len().max(1) as f64;
                let size = [0, 1, 2].map(|k| p.bbox_max[k] - p.bbox_min[k]);
                json!({
                    "id": id,
                    "points": p.point_count,
                    "pixel": [(u / n).round(), (v / n).round()],
                    "centroid_m": round(p.centroid, 1000.0),
                    "z_range_m": [round(p.bbox_min, 1000.0)[2], round(p.bbox_max, 1000.0)[2]],
                    "size_m": round(size, 1000.0),
                    "normal": round(p.normal, 100.0),
                    "rgb": round(p.mean_rgb, 100.0),
                    "border_occluded": if p.border_total == 0 {
                        0.0
                    } else {
                        f64::from(p.border_occluded) / f64::from(p.border_total)
                    },
                })
            })
            .collect::<Vec<_>>()
    )
}

/// One line per frame (its output directory, counts, stage times, the most likely composition)
/// and the medians over the frames.
fn table(frames: &[(&str, FrameLine)]) -> String {
    let heads = [
        "read", "prep", "normal", "segm", "graph", "pairs", "belief", "total",
    ];
    let w = frames
        .iter()
        .map(|(name, _)| name.len())
        .fold(24, usize::max);
    let mut s = format!(
        "{:<w$} {:>7} {:>7} {:>5}",
        "frame", "points", "patches", "edges"
    );
    for h in heads {
        s += &format!(" {h:>7}");
    }
    s += "  top composition\n";
    for (name, f) in frames {
        s += &format!(
            "{name:<w$} {:>7} {:>7} {:>5}",
            f.points, f.patches, f.connections
        );
        for (_, ms) in f.ms.entries() {
            s += &format!(" {ms:>7.1}");
        }
        s += &match f.compositions.first() {
            Some(top) => format!(
                "  p {:.3}, {} objects\n",
                top.probability,
                top.hypotheses.len()
            ),
            None => "  none (no patch)\n".to_string(),
        };
    }
    s += &format!("{:<w$} {:>7} {:>7} {:>5}", "median", "", "", "");
    for k in 0..heads.len() {
        let ms: Vec<f64> = frames.iter().map(|(_, f)| f.ms.entries()[k].1).collect();
        let m = jumble_stats::median(&ms);
        s += &format!(" {m:>7.1}");
    }
    s += "\ntimes in ms; total = perception and belief (the sampler's budgeted work)\n";
    s
}
