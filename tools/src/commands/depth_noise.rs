//! `jumble depth-noise [FILE.pcd...] [--simulated N] [--config FILE] [--json]`: the depth noise
//! of a camera measured on its support plane, for real recordings and for the simulated camera
//! side by side.
//!
//! Each frame's dominant plane is found by RANSAC in the camera frame (as `jumble calibrate`
//! does) and [`jumble_perception::noise::measure_depth_noise`] reports, over the neighbouring
//! pixel pairs on it: the share with exactly equal depth (disparity quantization), the noise
//! scale sigma / z^2, the share of whole-millimetre depths, the share of pixels without a return,
//! and the histogram of |depth step| / z^2; and over the whole frame, where the colour outline
//! of objects lies against their depth outline along the rows and the columns
//! ([`jumble_perception::noise::measure_edge_colour`]). `--simulated N` renders N scenes with
//! the config's camera and noise (`[sim.camera]`, `[sim.noise]`; seeds from `--seed`) and
//! measures them the same way, so one command shows real and simulated noise together. A file
//! that cannot be read or has no support plane exits 2 naming it.

use crate::config::JumbleConfig;
use crate::error::{BadInput, CliError, CliResult};
use jumble_lab::scene::Scenes;
use jumble_perception::noise::{
    DepthNoise, EdgeColour, STEP_BIN, STEP_BINS, measure_depth_noise, measure_edge_colour,
};
use jumble_perception::{SupportPlaneConfig, find_support_plane};
use jumble_sensor::pcd::{ReplayDefaults, read_frame_without_sidecar};
use jumble_types::{PointXYZRGB, Task};
use serde_json::json;
use std::fmt::Write as _;
use std::path::PathBuf;

/// First scene seed of `--simulated` (the perception's evaluation range).
const DEFAULT_SEED: u64 = 5_500_000;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Recorded frames (PCD or PLY), points in the camera frame.
    pub files: Vec<PathBuf>,
    /// Also render this many simulated search scenes and measure them.
    #[arg(long, default_value_t = 0)]
    pub simulated: u32,
    /// First scene seed of the simulated frames.
    #[arg(long, default_value_t = DEFAULT_SEED)]
    pub seed: u64,
    /// Configuration file (TOML) whose `[sim]` camera and noise render the simulated frames.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Print one JSON object per frame (JSON Lines) instead of the table.
    #[arg(long)]
    pub json: bool,
}

/// One measured frame.
struct Measured {
    name: String,
    noise: DepthNoise,
    edges: EdgeColour,
}

pub fn run(args: Args) -> CliResult {
    if args.files.is_empty() && args.simulated == 0 {
        return Err(CliError::bad_input(anyhow::anyhow!(
            "nothing to measure: give PCD files, --simulated N, or both"
        )));
    }
    let cfg = SupportPlaneConfig::default();
    let mut measured = Vec::new();
    for path in &args.files {
        let frame = read_frame_without_sidecar(path, &ReplayDefaults::fixed()).bad_input()?;
        let (w, h) = (frame.header.width as usize, frame.header.height as usize);
        let (noise, edges) = measure(&frame.points, w, h, &cfg)
            .map_err(|why| CliError::bad_input(anyhow::anyhow!("{}: {why}", path.display())))?;
        measured.push(Measured {
            name: path.display().to_string(),
            noise,
            edges,
        });
    }
    if args.simulated > 0 {
        let config = JumbleConfig::load(args.config.as_deref())?;
        let scenes = Scenes::new(&config.sim, args.seed).bad_input()?;
        for k in 0..u64::from(args.simulated) {
            let seed = args.seed.checked_add(k).ok_or_else(|| {
                CliError::bad_input(anyhow::anyhow!("--seed {} + {k} overflows", args.seed))
            })?;
            let frame = scenes.render(Task::Search, seed).bad_input()?;
            let (w, h) = (frame.width as usize, frame.height as usize);
            let (noise, edges) = measure(&frame.points, w, h, &cfg).map_err(|why| {
                CliError::bad_input(anyhow::anyhow!("simulated scene {seed}: {why}"))
            })?;
            measured.push(Measured {
                name: format!("simulated scene {seed}"),
                noise,
                edges,
            });
        }
    }
    let text = if args.json {
        let mut text = String::new();
        for m in &measured {
            let line = json!({
                "frame": m.name,
                "step_bin": STEP_BIN,
                "noise": m.noise,
                "edge_colour": {
                    "rows": m.edges.rows,
                    "columns": m.edges.columns,
                    "half_way_px": [m.edges.rows.half_way_px(), m.edges.columns.half_way_px()],
                },
            });
            text += &(serde_json::to_string(&line)? + "\n");
        }
        text
    } else {
        table(&measured)
    };
    super::print_stdout(&text)?;
    Ok(())
}

fn measure(
    points: &[PointXYZRGB],
    width: usize,
    height: usize,
    cfg: &SupportPlaneConfig,
) -> Result<(DepthNoise, EdgeColour), String> {
    let plane = find_support_plane(points, cfg).ok_or("no support plane")?;
    let noise = measure_depth_noise(points, width, height, &plane, cfg)
        .ok_or("not an organized cloud, or no neighbouring pixels on its plane")?;
    let edges = measure_edge_colour(points, width, height).ok_or("not an organized cloud")?;
    Ok((noise, edges))
}

fn table(measured: &[Measured]) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "{:<44} {:>6} {:>8} {:>7} {:>7} {:>9} {:>8} {:>11}  |step| / z^2 histogram (% per {} / m bin)",
        "frame",
        "z (m)",
        "pairs",
        "equal%",
        "mm%",
        "sigma/z^2",
        "missing%",
        "edge px r/c",
        STEP_BIN
    );
    for m in measured {
        let n = &m.noise;
        let bins: Vec<String> = n
            .step_histogram
            .iter()
            .map(|s| format!("{:.0}", 100.0 * s))
            .collect();
        // The end of a long name (its file), counted in characters: a byte index could fall
        // inside a non-ASCII character of the path.
        let chars = m.name.chars().count();
        let name = if chars > 44 {
            let tail: String = m.name.chars().skip(chars - 41).collect();
            format!("...{tail}")
        } else {
            m.name.clone()
        };
        let half = |p: &jumble_perception::noise::EdgeProfile| {
            p.half_way_px()
                .map_or("-".to_string(), |x| format!("{x:.1}"))
        };
        let edge = format!("{}/{}", half(&m.edges.rows), half(&m.edges.columns));
        let _ = writeln!(
            out,
            "{name:<44} {:>6.2} {:>8} {:>7.1} {:>7.1} {:>9.4} {:>8.1} {edge:>11}  {}",
            n.mean_depth,
            n.plane_pairs,
            100.0 * n.equal_depth_share,
            100.0 * n.whole_mm_share,
            n.sigma_per_z2,
            100.0 * n.missing_share,
            bins.join(" ")
        );
    }
    let _ = writeln!(
        out,
        "equal%: neighbouring plane pixels of equal depth; mm%: depths in whole millimetres; \
         sigma/z^2: depth noise per squared metre (m / m^2); edge px r/c: how far into an \
         object from its depth outline its colour is half-way from the background's to its own, \
         along the rows and along the columns (pixels; a depth spill along the camera's \
         baseline makes the first larger); the last of the {STEP_BINS} bins holds every larger \
         step"
    );
    out
}
