//! [`PcdError`]: every read or write failure, naming the file first.

use jumble_types::WireError;
use jumble_types::messages::{MAX_CLOUD_POINTS, MAX_HEIGHT, MAX_WIDTH};
use std::fmt;
use std::path::{Path, PathBuf};

/// A PCD read or write failure; `Display` names the file first.
#[derive(Debug)]
pub struct PcdError {
    pub path: PathBuf,
    pub problem: PcdProblem,
}

impl PcdError {
    pub(super) fn new(path: &Path, problem: PcdProblem) -> Self {
        PcdError {
            path: path.to_path_buf(),
            problem,
        }
    }
}

impl fmt::Display for PcdError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.path.display(), self.problem)
    }
}

impl std::error::Error for PcdError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match &self.problem {
            PcdProblem::Io(e) => Some(e),
            PcdProblem::Wire(e) => Some(e),
            _ => None,
        }
    }
}

/// What is wrong with a file (see [`PcdError`]).
#[derive(Debug, thiserror::Error)]
pub enum PcdProblem {
    #[error("i/o error: {0}")]
    Io(std::io::Error),
    #[error("file is {bytes} bytes, more than the {max}-byte limit")]
    TooLarge { bytes: u64, max: u64 },
    #[error("bad header: {0}")]
    Header(String),
    #[error(
        "absurd dimensions {width} x {height} (at most {MAX_WIDTH} x {MAX_HEIGHT} organized, \
         or {MAX_CLOUD_POINTS} x 1 unorganized)"
    )]
    Dimensions { width: u64, height: u64 },
    #[error("header declares POINTS {points} but WIDTH x HEIGHT = {width} x {height}")]
    PointCount {
        points: u64,
        width: u64,
        height: u64,
    },
    #[error("field `{field}`: {reason}")]
    Field { field: String, reason: String },
    #[error("truncated: header declares {declared} points, data holds {found}")]
    Truncated { declared: u64, found: u64 },
    #[error("bad data at point {index}: {reason}")]
    Data { index: u64, reason: String },
    #[error("sidecar {}: {reason}", sidecar.display())]
    Sidecar { sidecar: PathBuf, reason: String },
    #[error(
        "unorganized cloud ({width} x {height}): it has no image structure and cannot be used \
         for organized-image segmentation"
    )]
    Unorganized { width: u32, height: u32 },
    #[error("not a valid camera/points frame: {0}")]
    Wire(WireError),
    #[error("cannot write this frame: {0}")]
    InvalidFrame(String),
    #[error("no *.pcd or *.ply files in this directory")]
    NoFrames,
}
