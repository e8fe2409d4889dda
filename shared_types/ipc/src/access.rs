//! Who may touch a deployment's shared memory: the user who runs it, and nobody else.
//!
//! iceoryx2 creates its data segments owner-only (mode 0600, or 0400 read-only), but keeps two
//! things open to every user of the machine: the management segment of a file prefix
//! (`/dev/shm/<prefix>…global_mgmt`, mode 0666, it numbers the nodes), and one directory of
//! node and service records (`/tmp/iceoryx2/`) shared by every user, which whoever comes first
//! owns. jumble closes both:
//!
//! - each user's iceoryx2 records live in a root of their own, [`root_dir`] (`/tmp/jumble-<uid>/`,
//!   mode 0700, refused when it belongs to someone else or others may write it);
//! - once a process's node exists, [`secure_segments`] makes every segment of its deployment
//!   owner-only, and refuses a segment another user owns (someone may have planted it).
//!
//! So another user can neither open a deployment's services (to send the arm a command, or to
//! read a frame) nor write its management segment.

use crate::open::IpcError;
use jumble_types::services::Deployment;
use std::os::unix::fs::{MetadataExt, PermissionsExt};
use std::path::{Path, PathBuf};

/// Where the shared-memory segments live on Linux.
pub const SHM_DIR: &str = "/dev/shm";

/// The iceoryx2 root (node and service records) of the user running this process.
pub fn root_dir() -> PathBuf {
    PathBuf::from(format!("/tmp/jumble-{}/", effective_uid()))
}

fn effective_uid() -> u32 {
    // SAFETY: geteuid has no preconditions and cannot fail.
    unsafe { libc::geteuid() }
}

fn refused(context: String, detail: impl Into<String>) -> IpcError {
    IpcError {
        context,
        detail: detail.into(),
    }
}

/// Creates [`root_dir`] (mode 0700) or checks the one there: it must be a directory of this
/// user that nobody else may write.
pub fn prepare_root() -> Result<PathBuf, IpcError> {
    let root = root_dir();
    let context = || format!("iceoryx2 root {}", root.display());
    match std::fs::create_dir(&root) {
        Ok(()) => {
            std::fs::set_permissions(&root, std::fs::Permissions::from_mode(0o700))
                .map_err(|e| refused(context(), e.to_string()))?;
        }
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
        Err(e) => return Err(refused(context(), e.to_string())),
    }
    let meta = std::fs::symlink_metadata(&root).map_err(|e| refused(context(), e.to_string()))?;
    check_own(&root, &meta).map_err(|why| refused(context(), why))?;
    if !meta.is_dir() {
        return Err(refused(context(), "is not a directory"));
    }
    if meta.mode() & 0o022 != 0 {
        return Err(refused(
            context(),
            format!(
                "mode {:o} lets other users write it; make it 0700 (chmod 700 {})",
                meta.mode() & 0o777,
                root.display()
            ),
        ));
    }
    Ok(root)
}

/// `path` must belong to the user running this process.
fn check_own(path: &Path, meta: &std::fs::Metadata) -> Result<(), String> {
    let me = effective_uid();
    if meta.uid() != me {
        return Err(format!(
            "{} belongs to uid {}, not to this user (uid {me}): another user may be \
             interfering; remove it if it is stale",
            path.display(),
            meta.uid()
        ));
    }
    Ok(())
}

/// Makes every shared-memory segment of `deployment` owner-only, and refuses one that belongs
/// to another user. Run after the process's node exists (its management segment is then there).
pub fn secure_segments(deployment: &Deployment) -> Result<(), IpcError> {
    let prefix = deployment.iceoryx_prefix();
    let context = || format!("shared memory of deployment {:?}", deployment.name);
    let entries = std::fs::read_dir(SHM_DIR).map_err(|e| refused(context(), e.to_string()))?;
    for entry in entries.flatten() {
        if !entry.file_name().to_string_lossy().starts_with(&prefix) {
            continue;
        }
        let path = entry.path();
        // A segment removed meanwhile (its process ended) is nothing to secure.
        let Ok(meta) = std::fs::symlink_metadata(&path) else {
            continue;
        };
        check_own(&path, &meta).map_err(|why| refused(context(), why))?;
        let mode = meta.mode() & 0o777;
        if mode & 0o077 != 0 {
            let owner_only = std::fs::Permissions::from_mode(mode & 0o700);
            match std::fs::set_permissions(&path, owner_only) {
                Ok(()) => {}
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                Err(e) => return Err(refused(context(), format!("{}: {e}", path.display()))),
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_root_is_this_users_and_closed_to_others() {
        let root = prepare_root().expect("the root");
        let meta = std::fs::metadata(&root).expect("stat");
        assert_eq!(meta.uid(), effective_uid());
        assert_eq!(meta.mode() & 0o022, 0, "mode {:o}", meta.mode());
        assert!(
            root.to_string_lossy().ends_with('/'),
            "iceoryx2 wants a trailing /"
        );
    }

    #[test]
    fn a_segment_open_to_others_is_closed_and_one_of_another_user_refused() {
        let d = Deployment::new(format!("acc{}", std::process::id())).expect("name");
        let path = Path::new(SHM_DIR).join(format!("{}test.segment", d.iceoryx_prefix()));
        std::fs::write(&path, b"x").expect("create a segment");
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o666)).expect("chmod");
        secure_segments(&d).expect("secured");
        let mode = std::fs::metadata(&path).expect("stat").mode() & 0o777;
        assert_eq!(mode, 0o600);
        // As root, hand the file to another user: it is then refused, naming it.
        let other = if effective_uid() == 0 {
            let c = std::ffi::CString::new(path.to_string_lossy().as_bytes()).expect("path");
            // SAFETY: chown of a file this test created, with a valid C string.
            unsafe { libc::chown(c.as_ptr(), 65534, 65534) == 0 }
        } else {
            false
        };
        let result = secure_segments(&d);
        std::fs::remove_file(&path).expect("clean up");
        if other {
            let err = result.expect_err("refused").to_string();
            assert!(
                err.contains("uid 65534") && err.contains("test.segment"),
                "{err}"
            );
        } else {
            result.expect("own segments are fine");
        }
    }
}
