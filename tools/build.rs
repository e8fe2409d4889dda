//! Records the git revision the binary was built from (`JUMBLE_GIT_REVISION`), so an
//! experiment's manifest can say which code produced its numbers: the commit checked out when
//! the binary was built (uncommitted edits are not seen), or `unknown` outside a git checkout.

use std::process::Command;

fn git(args: &[&str]) -> Option<String> {
    let out = Command::new("git").args(args).output().ok()?;
    out.status
        .success()
        .then(|| String::from_utf8_lossy(&out.stdout).trim().to_string())
}

fn main() {
    let revision = match git(&["rev-parse", "HEAD"]) {
        Some(commit) if !commit.is_empty() => commit,
        _ => "unknown".to_string(),
    };
    println!("cargo:rustc-env=JUMBLE_GIT_REVISION={revision}");
    // A new commit or checkout moves HEAD or the branch it names.
    if let Some(dir) = git(&["rev-parse", "--absolute-git-dir"]) {
        for path in ["HEAD", "refs/heads", "packed-refs"] {
            // A path that does not exist would make cargo rerun this script on every build.
            let path = std::path::Path::new(&dir).join(path);
            if path.exists() {
                println!("cargo:rerun-if-changed={}", path.display());
            }
        }
    }
    println!("cargo:rerun-if-changed=build.rs");
}
