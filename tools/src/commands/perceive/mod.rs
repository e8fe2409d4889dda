//! `jumble perceive FILE.pcd... --out DIR [--json] [--config FILE] [--seed S]`: jumble's
//! perception and belief on recorded or real frames, without the rest of the system -- what a
//! user with a real camera runs first.
//!
//! Each frame goes through the sampler's own code (`jumble_sampler::learned_perception` and
//! `learned_belief_of`, under the config's `[sampler]` budget and pair model): the
//! oversegmentation into patches, the patch graph with the pair model's P(same object), and the
//! MCMC over compositions. `DIR/<file stem>/` then holds `patches.png`, `connections.png`,
//! `compositions.png` (the five most likely compositions, particles that are the same
//! composition aggregated) and `perceive.json` (counts, compositions, stage times in ms).
//! The perception is always the learned one (`[sampler] perception = "oracle"` is ignored: the
//! oracle reads ground truth, it does not perceive), and the grasp history is empty.
//!
//! A frame without a calibration sidecar (`NAME.pcd.json`) is read as `jumble sensor --replay`
//! reads it: with [`ReplayDefaults`] (the world of its support plane, or the fixed defaults
//! when it has none), which is said on stderr. Bad input -- a missing file, not
//! a PCD, an unorganized cloud, a cloud beyond the wire caps, a 640 x 480-less cloud without a
//! sidecar (the default intrinsics are a 640 x 480 Kinect's) -- exits 2 naming the file.

mod compositions;
mod pictures;

pub use compositions::{Composition, top_compositions};

use crate::config::JumbleConfig;
use crate::error::{BadInput, CliError, CliResult};
use anyhow::Context;
use jumble_ipc::Budget;
use jumble_sampler::{LearnedRequest, encode_belief, learned_belief_of, learned_perception};
use jumble_sensor::pcd::{MetaSource, ReplayDefaults, ReplayedFrame, read_frame, sidecar_path};
use jumble_types::belief::{BeliefView, pair_index};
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
    /// Print a JSON summary of all frames on stdout instead of the table.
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

/// The stages timed per frame (ms), in pipeline order, as named in `perceive.json`.
const STAGES: [&str; 7] = [
    "reading",
    "preprocessing",
    "normals",
    "segmentation",
    "patch_graph",
    "pair_probabilities",
    "belief",
];

pub fn run(args: Args) -> CliResult {
    let config = JumbleConfig::load(args.config.as_deref())?;
    let mut perception = learned_perception(&config.sampler)
        .context("the pair model or segmentation of the config")
        .bad_input()?;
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
        let summary = work.run(&mut perception).map_err(|mut e| {
            if args.files.len() > 1 {
                e.error = e
                    .error
                    .context(format!("frame {} of {}", k + 1, args.files.len()));
            }
            e
        })?;
        frames.push(summary);
    }
    let text = if args.json {
        let medians = medians(&frames);
        serde_json::to_string_pretty(&json!({"frames": frames, "median_ms": medians}))? + "\n"
    } else {
        table(&frames)
    };
    super::print_stdout(&text)?;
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

/// One frame to perceive.
struct FrameJob<'a> {
    path: &'a Path,
    dir: &'a Path,
    seed: Option<u64>,
    config: &'a JumbleConfig,
}

impl FrameJob<'_> {
    /// Read, perceive, draw and write one frame; its `perceive.json` is the summary returned.
    fn run(&self, perception: &mut jumble_perception::Perception) -> Result<Value, CliError> {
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
        let timings = out.timings;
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
        let top = top_compositions(
            view.particles
                .iter()
                .enumerate()
                .map(|(k, p)| (f64::from(p.weight), particle_labels(&view, k))),
            TOP_COMPOSITIONS,
        );
        let stage_ms = [
            reading_ms,
            timings.preprocess_ms,
            timings.normals_ms,
            timings.segment_ms,
            timings.graph_ms,
            timings.pairs_ms,
            belief_timings.mcmc_ms + belief_timings.condition_ms + belief_timings.hallucinate_ms,
        ];
        std::fs::create_dir_all(self.dir)
            .with_context(|| format!("create {}", self.dir.display()))?;
        let t = Instant::now();
        pictures::Pictures::new(&frame.header, &view, &frame.points)?.write(self.dir, &top)?;
        let mut summary = json!({
            "file": self.path,
            "out": self.dir,
            "frame_id": frame.header.frame_id,
            "calibration": match frame.meta_source {
                MetaSource::Sidecar => "sidecar",
                MetaSource::SupportPlane => "support_plane",
                MetaSource::Defaults => "defaults",
            },
            "counts": {
                "points": frame.points.iter().filter(|p| p.is_valid()).count(),
                "patch_points": view.points.len(),
                "patches": view.patches.len(),
                "edges": view.edges.len(),
                "particles": view.particles.len(),
                "dropped_patches": belief.set.dropped,
            },
            "mcmc": {
                "samples_drawn": belief.report.samples_drawn,
                "min_ess": belief.report.min_ess,
                "coalesced": belief.report.coalesced,
                "deadline_missed": elapsed_ms > sampler.budget_ms,
                "budget_ms": sampler.budget_ms,
            },
            "compositions": top,
            "edges": edges_json(&view),
            "stage_ms": STAGES.iter().zip(stage_ms).map(|(s, ms)| (s.to_string(), json!(ms)))
                .collect::<serde_json::Map<_, _>>(),
            "perception_and_belief_ms": elapsed_ms,
        });
        summary["pictures_ms"] = json!(ms_since(t));
        let path = self.dir.join("perceive.json");
        std::fs::write(&path, serde_json::to_string_pretty(&summary)? + "\n")
            .with_context(|| format!("write {}", path.display()))?;
        Ok(summary)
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

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    match v.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => v[n / 2],
        n => (v[n / 2 - 1] + v[n / 2]) / 2.0,
    }
}

/// Per stage (and for the whole perception and belief), the median over the frames.
fn medians(frames: &[Value]) -> Value {
    let of = |f: &dyn Fn(&Value) -> Option<f64>| median(frames.iter().filter_map(f).collect());
    let mut out = serde_json::Map::new();
    for stage in STAGES {
        out.insert(stage.into(), json!(of(&|v| v["stage_ms"][stage].as_f64())));
    }
    out.insert(
        "perception_and_belief".into(),
        json!(of(&|v| v["perception_and_belief_ms"].as_f64())),
    );
    Value::Object(out)
}

/// One line per frame (counts, stage times, the most likely composition) and a median line.
fn table(frames: &[Value]) -> String {
    let heads = ["read", "prep", "normal", "segm", "graph", "pairs", "belief"];
    let mut s = format!(
        "{:<24} {:>7} {:>7} {:>5}",
        "frame", "points", "patches", "edges"
    );
    for h in heads {
        s += &format!(" {h:>7}");
    }
    s += &format!(" {:>7}  {}\n", "total", "top composition");
    for f in frames {
        let name = f["out"]
            .as_str()
            .and_then(|o| Path::new(o).file_name()?.to_str())
            .unwrap_or("?");
        s += &format!(
            "{:<24} {:>7} {:>7} {:>5}",
            name,
            f["counts"]["points"].as_u64().unwrap_or(0),
            f["counts"]["patches"].as_u64().unwrap_or(0),
            f["counts"]["edges"].as_u64().unwrap_or(0)
        );
        for stage in STAGES {
            s += &format!(
                " {:>7.1}",
                f["stage_ms"][stage].as_f64().unwrap_or(f64::NAN)
            );
        }
        let top = &f["compositions"][0];
        s += &format!(
            " {:>7.1}  p {:.3}, {} objects\n",
            f["perception_and_belief_ms"].as_f64().unwrap_or(f64::NAN),
            top["probability"].as_f64().unwrap_or(0.0),
            top["objects"].as_array().map_or(0, Vec::len)
        );
    }
    let m = medians(frames);
    s += &format!("{:<24} {:>7} {:>7} {:>5}", "median", "", "", "");
    for stage in STAGES {
        s += &format!(" {:>7.1}", m[stage].as_f64().unwrap_or(f64::NAN));
    }
    s += &format!(
        " {:>7.1}\n",
        m["perception_and_belief"].as_f64().unwrap_or(f64::NAN)
    );
    s += "times in ms; total = perception and belief (the sampler's budgeted work)\n";
    s
}
