//! What the integration tests share. Each test crate uses a part of it.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

/// The real Kinect frame the repository keeps (PCL's test data: a laptop and a box on a carpet;
/// source and licence in its directory's README).
pub fn real_frame() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("services/processes/sensor/tests/data/real/frame_20121214T142255.814212.pcd")
}

/// The `jumble` binary under test.
pub fn jumble() -> Command {
    Command::new(env!("CARGO_BIN_EXE_jumble"))
}

/// Pids of the processes of a deployment whose command line starts with `jumble <service>`.
pub fn service_pids(deployment: &str, service: &str) -> Vec<i32> {
    let mut out = Vec::new();
    let Ok(rd) = std::fs::read_dir("/proc") else {
        return out;
    };
    for entry in rd.flatten() {
        let Ok(pid) = entry.file_name().to_string_lossy().parse::<i32>() else {
            continue;
        };
        let Ok(cmdline) = std::fs::read(entry.path().join("cmdline")) else {
            continue;
        };
        let args: Vec<String> = cmdline
            .split(|&b| b == 0)
            .map(|a| String::from_utf8_lossy(a).into_owned())
            .collect();
        if args.get(1).is_some_and(|a| a == service) && args.iter().any(|a| a == deployment) {
            out.push(pid);
        }
    }
    out
}

/// The deployment's files in `/dev/shm`.
pub fn shm_debris(deployment: &str) -> Vec<String> {
    let prefix = format!("jmb_{deployment}_");
    std::fs::read_dir("/dev/shm")
        .map(|rd| {
            rd.flatten()
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.starts_with(&prefix))
                .collect()
        })
        .unwrap_or_default()
}

/// The processes of one deployment started one by one, as on a robot PC; each one's stderr goes
/// to `<dir>/<process>.log`. Dropping it terminates them all (SIGTERM, then wait).
pub struct Services {
    pub dir: PathBuf,
    pub config: PathBuf,
    pub deployment: String,
    pub children: Vec<(String, Child)>,
}

impl Services {
    pub fn spawn(&mut self, process: &str, args: &[&std::ffi::OsStr], log_level: &str) {
        let log = std::fs::File::create(self.log(process)).expect("log file");
        let child = jumble()
            .arg(process)
            .args(args)
            .arg("--config")
            .arg(&self.config)
            .args(["--deployment", &self.deployment])
            .env("JUMBLE_LOG", log_level)
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .expect("spawn service");
        self.children.push((process.to_string(), child));
    }

    pub fn log(&self, process: &str) -> PathBuf {
        self.dir.join(format!("{process}.log"))
    }

    /// The last lines of every process's log, for a failure message.
    pub fn logs(&self) -> String {
        let mut s = String::new();
        for (name, _) in &self.children {
            let text = std::fs::read_to_string(self.log(name)).unwrap_or_default();
            let lines: Vec<&str> = text.lines().collect();
            let tail = &lines[lines.len().saturating_sub(15)..];
            s += &format!("--- {name}\n{}\n", tail.join("\n"));
        }
        s
    }
}

impl Services {
    /// SIGTERM to every process, then wait for them all.
    pub fn terminate(&mut self) {
        for (_, child) in &mut self.children {
            // SAFETY: SIGTERM to a process this test started.
            unsafe { libc::kill(child.id() as i32, libc::SIGTERM) };
        }
        for (_, child) in &mut self.children {
            let _ = child.wait();
        }
    }
}

impl Drop for Services {
    fn drop(&mut self) {
        self.terminate();
        for f in shm_debris(&self.deployment) {
            let _ = std::fs::remove_file(Path::new("/dev/shm").join(f));
        }
    }
}
