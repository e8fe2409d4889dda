//! `jumble calibrate FILE [--out SIDECAR] [--height M] [--force] [--json]`: the world of a
//! recording without calibration, written as its sidecar for the user to check and edit.
//!
//! The dominant support plane of the frame's camera-frame points is found by RANSAC
//! ([`jumble_perception::support`]): "up" is its normal toward the camera, the world origin is on
//! the plane below the centre of its inliers, the table height is 0, and the workspace is the
//! box above the inliers' extent, `--height` metres high. That is what `jumble perceive` and
//! `jumble sensor --replay` assume for a frame without a sidecar; the sidecar makes it explicit
//! and editable. The intrinsics are an existing sidecar's, or the Kinect v1 defaults.
//!
//! It prints the plane (normal and offset in the camera frame), its inliers (count and share of
//! the valid points), and the camera's tilt below the plane's horizon and height above it; with
//! `--json` the same as one JSON object. A file that cannot be read, has no support plane, or
//! whose sidecar exists (without `--force`) exits 2 naming the file; with `--force` a broken
//! sidecar is said and replaced.

use crate::error::{BadInput, CliError, CliResult};
use jumble_perception::{SupportCalibration, SupportPlaneConfig, calibrate_from_plane};
use jumble_sensor::pcd::{
    MetaSource, PcdProblem, ReplayDefaults, ReplayedFrame, read_frame, read_frame_without_sidecar,
    sidecar_path, write_sidecar,
};
use jumble_types::messages::CameraHeader;
use serde_json::{Value, json};
use std::path::{Path, PathBuf};

#[derive(clap::Args, Debug)]
pub struct Args {
    /// The recorded frame (PCD), points in the camera frame.
    pub file: PathBuf,
    /// Where to write the sidecar; FILE.json (the sidecar replay reads) when absent.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Height of the workspace box above the plane (m).
    #[arg(long, allow_negative_numbers = true,
          default_value_t = SupportPlaneConfig::default().workspace_height)]
    pub height: f32,
    /// Replace an existing sidecar.
    #[arg(long)]
    pub force: bool,
    /// Print one JSON object instead of the text report.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: Args) -> CliResult {
    let cfg = SupportPlaneConfig {
        workspace_height: args.height,
        ..SupportPlaneConfig::default()
    };
    cfg.validate()
        .map_err(|e| CliError::bad_input(anyhow::anyhow!("--height: {e}")))?;
    let out = args.out.clone().unwrap_or_else(|| sidecar_path(&args.file));
    if out.exists() && !args.force {
        return Err(CliError::bad_input(anyhow::anyhow!(
            "{}: exists; pass --force to replace it, or --out to write elsewhere",
            out.display()
        )));
    }
    // The points are camera-frame whatever the header says; an existing sidecar only lends its
    // intrinsics.
    let fixed = ReplayDefaults::fixed();
    let frame = match read_frame(&args.file, &fixed) {
        Err(e) if args.force && matches!(e.problem, PcdProblem::Sidecar { .. }) => {
            eprintln!("jumble: {e}; ignored (--force): the Kinect v1 intrinsics are used");
            read_frame_without_sidecar(&args.file, &fixed)
        }
        read => read,
    }
    .bad_input()?;
    let calibration = calibrate_from_plane(&frame.points, &cfg).ok_or_else(|| {
        let valid = frame.points.iter().filter(|p| p.is_valid()).count();
        CliError::bad_input(anyhow::anyhow!(
            "{}: no support plane: no plane holds {:.0} % of the {valid} valid points",
            args.file.display(),
            100.0 * cfg.min_inlier_fraction
        ))
    })?;
    let header = calibrated_header(&frame, &calibration);
    write_sidecar(&out, &header, frame.labels.is_some()).bad_input()?;
    let report = report_json(&frame, &calibration, &out);
    let text = if args.json {
        serde_json::to_string_pretty(&report)? + "\n"
    } else {
        report_text(&report)
    };
    super::print_stdout(&text)?;
    Ok(())
}

/// The frame's header with the plane's world (intrinsics and counters kept).
fn calibrated_header(frame: &ReplayedFrame, c: &SupportCalibration) -> CameraHeader {
    let base = match frame.meta_source {
        MetaSource::Sidecar => frame.header,
        MetaSource::SupportPlane | MetaSource::Defaults => {
            ReplayDefaults::fixed().header(frame.header.width, frame.header.height)
        }
    };
    CameraHeader {
        world_from_camera: c.world_from_camera,
        workspace: c.workspace,
        table_z: c.table_z,
        ..base
    }
}

fn report_json(frame: &ReplayedFrame, c: &SupportCalibration, sidecar: &Path) -> Value {
    let p = &c.plane;
    json!({
        "file": frame.path,
        "sidecar": sidecar,
        "width": frame.header.width,
        "height": frame.header.height,
        "intrinsics_from": match frame.meta_source {
            MetaSource::Sidecar => "sidecar",
            MetaSource::SupportPlane | MetaSource::Defaults => "kinect_v1_defaults",
        },
        "plane": {
            "normal": p.normal,
            "offset": p.offset,
            "inliers": p.inliers,
            "valid_points": p.valid_points,
            "inlier_fraction": p.inlier_fraction(),
        },
        "camera": {
            "tilt_deg": p.camera_tilt_deg(),
            "height_m": p.offset,
        },
        "world_from_camera": c.world_from_camera.m,
        "workspace": {"min": c.workspace.min, "max": c.workspace.max},
        "table_z": c.table_z,
    })
}

fn report_text(r: &Value) -> String {
    let f = |v: &Value| v.as_f64().unwrap_or(f64::NAN);
    let vec3 = |v: &Value| {
        let a: Vec<String> = (0..3).map(|k| format!("{:.3}", f(&v[k]))).collect();
        format!("[{}]", a.join(", "))
    };
    let plane = &r["plane"];
    let intrinsics = match r["intrinsics_from"].as_str() {
        Some("sidecar") => "the existing sidecar's",
        _ => "Kinect v1 defaults (edit them for another camera)",
    };
    format!(
        "{file}: support plane found by RANSAC\n\
         \x20 plane (camera frame): normal {normal}, offset {offset:.3} m (normal . p + offset = 0)\n\
         \x20 inliers: {inliers} of {valid} valid points ({share:.1} %)\n\
         \x20 camera: tilt {tilt:.1} deg below the plane's horizon, {height:.3} m above the plane\n\
         \x20 workspace (world, z up from the plane): {min} .. {max} m\n\
         \x20 intrinsics: {intrinsics}\n\
         wrote {sidecar}: check and edit it; jumble perceive and jumble sensor --replay read it\n",
        file = r["file"].as_str().unwrap_or("?"),
        normal = vec3(&plane["normal"]),
        offset = f(&plane["offset"]),
        inliers = plane["inliers"],
        valid = plane["valid_points"],
        share = 100.0 * f(&plane["inlier_fraction"]),
        tilt = f(&r["camera"]["tilt_deg"]),
        height = f(&r["camera"]["height_m"]),
        min = vec3(&r["workspace"]["min"]),
        max = vec3(&r["workspace"]["max"]),
        sidecar = r["sidecar"].as_str().unwrap_or("?"),
    )
}
