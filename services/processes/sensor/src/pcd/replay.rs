//! Replaying a recording: the `*.pcd` and `*.ply` files of a directory, read in name order.

use super::{MetaSource, PcdError, PcdProblem, ReplayDefaults, ReplayedFrame, read_frame};
use std::path::{Path, PathBuf};

/// The `*.pcd` and `*.ply` files of a directory, in name order (zero-pad names, see [`frame_path`](super::frame_path)).
#[derive(Clone, Debug)]
pub struct ReplayDirectory {
    dir: PathBuf,
    files: Vec<PathBuf>,
}

impl ReplayDirectory {
    /// List `dir/*.pcd` and `dir/*.ply` (extensions case-insensitive; hidden files and
    /// directories skipped). Errors when the directory cannot be read or holds no such file.
    pub fn open(dir: impl AsRef<Path>) -> Result<Self, PcdError> {
        let dir = dir.as_ref();
        let io_err = |e| PcdError::new(dir, PcdProblem::Io(e));
        let mut files = Vec::new();
        for entry in std::fs::read_dir(dir).map_err(io_err)? {
            let entry = entry.map_err(io_err)?;
            let path = entry.path();
            let name = entry.file_name();
            let name = name.to_string_lossy();
            let is_frame = path
                .extension()
                .is_some_and(|e| e.eq_ignore_ascii_case("pcd") || e.eq_ignore_ascii_case("ply"));
            // Follows symlinks: a recording may link frames from elsewhere.
            if is_frame && !name.starts_with('.') && path.is_file() {
                files.push(path);
            }
        }
        if files.is_empty() {
            return Err(PcdError::new(dir, PcdProblem::NoFrames));
        }
        files.sort_by(|a, b| a.file_name().cmp(&b.file_name()));
        Ok(ReplayDirectory {
            dir: dir.to_path_buf(),
            files,
        })
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The frame files in replay order.
    pub fn files(&self) -> &[PathBuf] {
        &self.files
    }

    pub fn len(&self) -> usize {
        self.files.len()
    }

    /// Always false for an opened directory (open refuses empty ones).
    pub fn is_empty(&self) -> bool {
        self.files.is_empty()
    }

    /// Read the frames in order; one `Result` per file, so a caller can skip a corrupt frame
    /// and go on. Frames without a sidecar get `frame_id` = their index in [`Self::files`].
    pub fn frames<'a>(&'a self, defaults: &'a ReplayDefaults) -> ReplayFrames<'a> {
        ReplayFrames {
            files: self.files.iter().enumerate(),
            defaults,
        }
    }
}

/// Iterator over the frames of a [`ReplayDirectory`].
pub struct ReplayFrames<'a> {
    files: std::iter::Enumerate<std::slice::Iter<'a, PathBuf>>,
    defaults: &'a ReplayDefaults,
}

impl Iterator for ReplayFrames<'_> {
    type Item = Result<ReplayedFrame, PcdError>;

    fn next(&mut self) -> Option<Self::Item> {
        let (index, path) = self.files.next()?;
        Some(read_frame(path, self.defaults).map(|mut frame| {
            if frame.meta_source != MetaSource::Sidecar {
                frame.header.frame_id = index as u64;
            }
            frame
        }))
    }

    fn size_hint(&self) -> (usize, Option<usize>) {
        self.files.size_hint()
    }
}

impl ExactSizeIterator for ReplayFrames<'_> {}

#[cfg(test)]
mod tests {
    use super::super::test_support::*;
    use super::super::{frame_path, sidecar_path, write_frame};
    use super::*;

    #[test]
    fn directory_replay_in_name_order() {
        let dir = tempfile::tempdir().unwrap();
        let e = ReplayDirectory::open(dir.path()).unwrap_err().to_string();
        assert_eq!(
            e,
            format!(
                "{}: no *.pcd or *.ply files in this directory",
                dir.path().display()
            )
        );
        std::fs::write(dir.path().join("notes.txt"), "x").unwrap();
        assert!(ReplayDirectory::open(dir.path()).is_err());
        let e = ReplayDirectory::open(dir.path().join("nope"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("nope: i/o error"), "{e}");

        // Recorded with sidecars, out of order; one real-style frame without; one corrupt.
        for (index, frame_id) in [(2u64, 20u64), (0, 0), (1, 10)] {
            let mut m = meta(4, 3);
            m.frame_id = frame_id;
            write_frame(frame_path(dir.path(), index), &m, &points(12), None).unwrap();
        }
        std::fs::remove_file(sidecar_path(&frame_path(dir.path(), 1))).unwrap();
        std::fs::write(frame_path(dir.path(), 3), "not a pcd").unwrap();

        let replay = ReplayDirectory::open(dir.path()).unwrap();
        assert_eq!(replay.len(), 4);
        let defaults = ReplayDefaults::default();
        let frames: Vec<_> = replay.frames(&defaults).collect();
        assert_eq!(frames.len(), 4);
        let ids: Vec<_> = frames[..3]
            .iter()
            .map(|f| f.as_ref().unwrap().header.frame_id)
            .collect();
        // Frame 1 has no sidecar: its id is its index in the directory.
        assert_eq!(ids, [0, 1, 20]);
        assert_eq!(
            frames[1].as_ref().unwrap().meta_source,
            MetaSource::Defaults
        );
        let e = frames[3].as_ref().unwrap_err().to_string();
        assert!(e.contains("000003.pcd: bad header"), "{e}");
    }

    #[test]
    fn ply_frames_are_listed_with_the_pcd_ones() {
        let dir = tempfile::tempdir().unwrap();
        write_frame(frame_path(dir.path(), 0), &meta(4, 3), &points(12), None).unwrap();
        let ply = "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n\
                   property float z\nproperty uchar red\nproperty uchar green\n\
                   property uchar blue\nend_header\n0 0 1 1 2 3\n";
        std::fs::write(dir.path().join("000001.PLY"), ply).unwrap();
        std::fs::write(dir.path().join("000002.plyx"), ply).unwrap();
        let replay = ReplayDirectory::open(dir.path()).unwrap();
        assert_eq!(replay.len(), 2);
        let defaults = ReplayDefaults::default();
        let frames: Vec<_> = replay.frames(&defaults).map(Result::unwrap).collect();
        assert_eq!(frames[1].points[0].rgba, [1, 2, 3, 255]);
        assert_eq!(frames[1].header.frame_id, 1);
    }
}
