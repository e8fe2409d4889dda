//! The JSON sidecar `NAME.pcd.json`: the part of a frame's [`CameraHeader`] that PCD cannot
//! hold (calibration, workspace, table, frame id, capture time, counters).

use super::reader::read_limited;
use super::{PcdError, PcdProblem, check_calibration};
use jumble_types::fs::write_atomically;
use jumble_types::messages::{CameraHeader, WIRE_VERSION};
use jumble_types::{Aabb, Intrinsics, Pose};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Value of the `format` key of every sidecar this module writes (and the only one it reads).
pub const SIDECAR_FORMAT: &str = "jumble-pcd-sidecar/1";

/// Largest sidecar read: a real one is well under 1 KiB.
const MAX_SIDECAR_BYTES: u64 = 64 << 10;

/// The sidecar path of a PCD file: `NAME.pcd` -> `NAME.pcd.json`.
pub fn sidecar_path(pcd_path: &Path) -> PathBuf {
    let mut name = pcd_path.as_os_str().to_owned();
    name.push(".json");
    PathBuf::from(name)
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Sidecar {
    format: String,
    width: u32,
    height: u32,
    frame_id: u64,
    capture_ns: u64,
    intrinsics: Intrinsics,
    world_from_camera: Pose,
    workspace: Aabb,
    /// `null` when unknown (JSON has no NaN).
    table_z: Option<f32>,
    episode: u32,
    step: u32,
    /// Informational: whether the PCD has a `label` field.
    has_labels: bool,
}

impl Sidecar {
    fn of_header(header: &CameraHeader, has_labels: bool) -> Self {
        Sidecar {
            format: SIDECAR_FORMAT.to_string(),
            width: header.width,
            height: header.height,
            frame_id: header.frame_id,
            capture_ns: header.capture_ns,
            intrinsics: header.intrinsics,
            world_from_camera: header.world_from_camera,
            workspace: header.workspace,
            table_z: (!header.table_z.is_nan()).then_some(header.table_z),
            episode: header.episode,
            step: header.step,
            has_labels,
        }
    }

    fn into_header(self) -> CameraHeader {
        CameraHeader {
            version: WIRE_VERSION,
            width: self.width,
            height: self.height,
            has_labels: u32::from(self.has_labels),
            frame_id: self.frame_id,
            capture_ns: self.capture_ns,
            intrinsics: self.intrinsics,
            world_from_camera: self.world_from_camera,
            workspace: self.workspace,
            table_z: self.table_z.unwrap_or(f32::NAN),
            episode: self.episode,
            step: self.step,
            _pad: 0,
        }
    }
}

/// The sidecar JSON of a frame with this header (its `version` and `has_labels` are not
/// recorded: `has_labels` says whether the PCD has a `label` field).
pub(super) fn encode_sidecar(
    header: &CameraHeader,
    has_labels: bool,
) -> serde_json::Result<Vec<u8>> {
    serde_json::to_vec_pretty(&Sidecar::of_header(header, has_labels))
}

/// Write `header` as the sidecar JSON `path` (atomically), for a PCD with or without a `label`
/// field; the calibration is checked first, as [`read_frame`](super::read_frame) checks it.
pub fn write_sidecar(path: &Path, header: &CameraHeader, has_labels: bool) -> Result<(), PcdError> {
    let invalid = |reason: String| PcdError::new(path, PcdProblem::InvalidFrame(reason));
    check_calibration(header).map_err(invalid)?;
    let json = encode_sidecar(header, has_labels)
        .map_err(|e| invalid(format!("sidecar encoding failed: {e}")))?;
    write_atomically(path, &json).map_err(|e| PcdError::new(path, PcdProblem::Io(e)))
}

/// The header recorded in the sidecar of `pcd_path` (a `width x height` cloud), or `None` when
/// there is no sidecar. The PCD is the authority on labels: the caller sets `has_labels`.
pub(super) fn read_sidecar(
    pcd_path: &Path,
    width: u32,
    height: u32,
) -> Result<Option<CameraHeader>, PcdProblem> {
    let path = sidecar_path(pcd_path);
    let problem = |reason: String| PcdProblem::Sidecar {
        sidecar: path.clone(),
        reason,
    };
    let bytes = match read_limited(&path, MAX_SIDECAR_BYTES) {
        Ok(bytes) => bytes,
        Err(PcdProblem::Io(e)) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(other) => return Err(problem(other.to_string())),
    };
    let sidecar: Sidecar =
        serde_json::from_slice(&bytes).map_err(|e| problem(format!("bad JSON: {e}")))?;
    if sidecar.format != SIDECAR_FORMAT {
        return Err(problem(format!(
            "format {:?} (want {SIDECAR_FORMAT:?})",
            sidecar.format
        )));
    }
    if (sidecar.width, sidecar.height) != (width, height) {
        return Err(problem(format!(
            "describes a {} x {} frame but the PCD is {width} x {height} (sidecar of another frame?)",
            sidecar.width, sidecar.height
        )));
    }
    let header = sidecar.into_header();
    check_calibration(&header).map_err(problem)?;
    Ok(Some(header))
}

#[cfg(test)]
mod tests {
    use super::super::test_support::*;
    use super::super::{MetaSource, ReplayDefaults, read_frame, write_frame};
    use super::*;

    #[test]
    fn broken_or_mismatched_sidecar_is_an_error() {
        let (_dir, path) = temp_file("s.pcd");
        let defaults = ReplayDefaults::default();
        write_frame(&path, &meta(4, 3), &points(12), None).unwrap();
        let sidecar = sidecar_path(&path);
        let good = std::fs::read_to_string(&sidecar).unwrap();

        let cases = [
            (good[..good.len() / 2].to_string(), "s.pcd.json: bad JSON"),
            (
                good.replace("\"width\": 4", "\"width\": 5"),
                "describes a 5 x 3 frame but the PCD is 4 x 3",
            ),
            (
                good.replace("\"fx\": 525.5", "\"fx\": 0.0"),
                "focal lengths must be finite and positive",
            ),
        ];
        for (contents, want) in cases {
            std::fs::write(&sidecar, contents).unwrap();
            let e = error_text(read_frame(&path, &defaults));
            assert!(e.contains(want), "want {want:?} in {e:?}");
        }

        std::fs::remove_file(&sidecar).unwrap();
        let frame = read_frame(&path, &defaults).unwrap();
        assert_eq!(frame.meta_source, MetaSource::Defaults);
    }
}
