//! Faults injected into the running system: an arm that hangs, answers late, answers garbage or
//! dies in the middle of a grasp; a camera that stalls, sends frames out of order or with stale
//! timestamps; control killed while the arm has its command; the deployment killed whole, and
//! `kill -9` of a randomly chosen service over seeded runs.
//!
//! The sampler, planner and control are the real binary's processes. The arm and, where the
//! camera misbehaves, the camera are played by this test over the same iceoryx2 services, so a
//! fault can be placed exactly. In every case:
//!
//! - no command reaches the arm twice;
//! - every command the arm received is in control's persisted history (`history.jsonl`), once;
//! - nothing acts on a frame it must not (stale, older, from the future);
//! - the processes keep running (or the run completes), and no shared memory is left behind.

mod common;

use common::{Services, jumble, service_pids, shm_debris};
use jumble_ipc as ipc;
use jumble_types::messages::{
    CameraHeader, GraspCommand, GraspOutcome, WIRE_VERSION, encode_reason,
};
use jumble_types::services::{self, Deployment};
use jumble_types::time::monotonic_ns;
use jumble_types::{GraspStatus, PointXYZRGB};
use rand::{Rng, SeedableRng};
use serde_json::Value;
use std::ffi::OsStr;
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// What the fake arm does with a command.
#[derive(Clone, Copy, Debug)]
enum Answer {
    /// Success, at once.
    Good,
    /// Never answer (the request is held until the arm stops).
    Hang,
    /// Success, after this long.
    Late(Duration),
    /// Outcomes control must not believe: another wire version, an unknown status, a NaN
    /// reward, and a well-formed success for another command id.
    Garbage,
    /// Take the command, then die (every port closed, nothing answered) and come back after
    /// this long.
    Die(Duration),
}

/// The reward every fake success carries, so that a believed garbage or late answer shows in
/// the history.
const FAKE_REWARD: f32 = 7.0;

/// An arm on `arm/grasp` played by a thread of this test: the k-th command gets `script[k]`
/// (the last entry repeats). It records every command id it received.
struct FakeArm {
    received: Arc<Mutex<Vec<u64>>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl FakeArm {
    fn start(deployment: &str, script: Vec<Answer>) -> FakeArm {
        assert!(!script.is_empty());
        let d = Deployment::new(deployment).expect("deployment name");
        let received = Arc::new(Mutex::new(Vec::new()));
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let (received, stop) = (received.clone(), stop.clone());
            std::thread::spawn(move || serve(&d, &script, &received, &stop))
        };
        FakeArm {
            received,
            stop,
            thread: Some(thread),
        }
    }

    fn received(&self) -> Vec<u64> {
        self.received.lock().expect("lock").clone()
    }

    fn wait_received(&self, n: usize, timeout: Duration) -> Vec<u64> {
        let t = Instant::now();
        while self.received().len() < n && t.elapsed() < timeout {
            std::thread::sleep(Duration::from_millis(20));
        }
        self.received()
    }
}

impl Drop for FakeArm {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            t.join().expect("the fake arm's thread panicked");
        }
    }
}

fn serve(d: &Deployment, script: &[Answer], received: &Mutex<Vec<u64>>, stop: &AtomicBool) {
    let mut k = 0usize;
    while !stop.load(Ordering::SeqCst) {
        let node = ipc::node_without_signal_handling(d, "hardware").expect("arm node");
        let server = ipc::grasp(&node, d)
            .expect("arm/grasp")
            .server_builder()
            .create()
            .expect("arm/grasp server");
        let inbox = ipc::event(&node, d, services::ARM_GRASP)
            .expect("arm event")
            .listener()
            .expect("arm listener");
        // Requests held for later: (request, when to answer; None = never).
        let mut held: Vec<(_, Option<Instant>)> = Vec::new();
        let mut died = None;
        while died.is_none() && !stop.load(Ordering::SeqCst) {
            let _ = inbox.timed_wait(|_| {}, Duration::from_millis(10));
            while let Some(request) = server.receive().expect("receive a command") {
                let command = *request.payload();
                received.lock().expect("lock").push(command.command_id);
                let answer = script[k.min(script.len() - 1)];
                k += 1;
                match answer {
                    Answer::Good => {
                        let _ = request.send_copy(success(&command));
                    }
                    Answer::Hang => {
                        // A stuck arm holds the newest command; an older one is let go, still
                        // unanswered (a server may borrow only a few requests at once).
                        held.retain(|(_, due)| due.is_some());
                        held.push((request, None));
                    }
                    Answer::Late(after) => held.push((request, Some(Instant::now() + after))),
                    Answer::Garbage => {
                        for bad in garbage(&command) {
                            let _ = request.send_copy(bad);
                        }
                    }
                    Answer::Die(pause) => {
                        died = Some(pause);
                        break;
                    }
                }
            }
            let now = Instant::now();
            held.retain(|(request, due)| match due {
                Some(due) if *due <= now => {
                    let _ = request.send_copy(success(request.payload()));
                    false
                }
                _ => true,
            });
        }
        // Dying: every port and the node go before the pause.
        drop(held);
        drop((server, inbox, node));
        if let Some(pause) = died {
            std::thread::sleep(pause);
        }
    }
}

fn success(command: &GraspCommand) -> GraspOutcome {
    GraspOutcome {
        version: WIRE_VERSION,
        status: GraspStatus::Success as u8,
        _pad: [0; 3],
        command_id: command.command_id,
        closing_width: 0.01,
        duration_ms: 1.0,
        moved_object: 0,
        reward: FAKE_REWARD,
        settled_ns: monotonic_ns(),
        reason: encode_reason("the fake arm lifted it"),
    }
}

fn garbage(command: &GraspCommand) -> [GraspOutcome; 4] {
    let good = success(command);
    [
        GraspOutcome {
            version: WIRE_VERSION + 1,
            ..good
        },
        GraspOutcome {
            status: 200,
            ..good
        },
        GraspOutcome {
            reward: f32::NAN,
            ..good
        },
        GraspOutcome {
            command_id: command.command_id ^ 1,
            ..good
        },
    ]
}

/// A camera on `camera/points` played by this test: the real Kinect frame, published with the
/// frame id and capture time the test chooses.
struct FakeCamera {
    /// The node the publisher lives on.
    _process: ipc::Process,
    out: ipc::Output<[PointXYZRGB], CameraHeader>,
    header: CameraHeader,
    points: Vec<PointXYZRGB>,
}

impl FakeCamera {
    fn open(deployment: &str) -> FakeCamera {
        let d = Deployment::new(deployment).expect("deployment name");
        let frame = jumble_sensor::pcd::read_frame(
            common::real_frame(),
            &jumble_sensor::pcd::ReplayDefaults::default(),
        )
        .expect("the real frame reads");
        let process = ipc::Process::open(&d, "sensor").expect("camera process");
        let out = process.publish(&ipc::CAMERA).expect("camera/points");
        FakeCamera {
            _process: process,
            out,
            header: frame.header,
            points: frame.points,
        }
    }

    fn publish(&self, frame_id: u64, capture_ns: u64) {
        let header = CameraHeader {
            frame_id,
            capture_ns,
            has_labels: 0,
            ..self.header
        };
        header.validate(self.points.len()).expect("a valid frame");
        let mut sample = self
            .out
            .publisher
            .loan_slice_uninit(self.points.len())
            .expect("loan a frame")
            .write_from_slice(&self.points);
        *sample.user_header_mut() = header;
        sample.send().expect("send the frame");
        self.out.notify().expect("notify");
    }
}

/// The sampler, planner and control of one deployment (the real binary), control writing its
/// history to `<tmp>/control`.
struct Rig {
    services: Services,
    control_dir: PathBuf,
}

impl Rig {
    /// With the arm's timeout `arm_timeout_ms`, and action and frame ages generous for a
    /// loaded debug build.
    fn start(tmp: &Path, name: &str, arm_timeout_ms: u32) -> Rig {
        Rig::start_with(
            tmp,
            name,
            &format!(
                "arm_timeout_ms = {arm_timeout_ms}\naction_max_age_ms = 60000\n\
                 frame_max_age_ms = 60000"
            ),
        )
    }

    /// `control` is the `[control]` section's body.
    fn start_with(tmp: &Path, name: &str, control: &str) -> Rig {
        let config = tmp.join("faults.toml");
        std::fs::write(&config, format!("[control]\nmax_moves = 100\n{control}\n"))
            .expect("config");
        let mut services = Services {
            dir: tmp.to_path_buf(),
            config,
            deployment: format!("{name}{}", std::process::id()),
            children: Vec::new(),
        };
        let control_dir = tmp.join("control");
        services.spawn("sampler", &[], "info");
        services.spawn("planner", &[], "info");
        services.spawn(
            "control",
            &[OsStr::new("--run-dir"), control_dir.as_os_str()],
            "info",
        );
        Rig {
            services,
            control_dir,
        }
    }

    fn deployment(&self) -> String {
        self.services.deployment.clone()
    }

    /// The real sensor replaying `frames` copies of the real frame (one per executed step).
    fn replay(&mut self, tmp: &Path, frames: u64) {
        let dir = tmp.join("replay");
        std::fs::create_dir_all(&dir).expect("mkdir");
        for k in 0..frames {
            std::fs::copy(
                common::real_frame(),
                jumble_sensor::pcd::frame_path(&dir, k),
            )
            .expect("copy the real frame");
        }
        self.services
            .spawn("sensor", &[OsStr::new("--replay"), dir.as_os_str()], "info");
    }

    fn history(&self) -> Vec<Value> {
        std::fs::read_to_string(self.control_dir.join("history.jsonl"))
            .unwrap_or_default()
            .lines()
            .filter_map(|l| serde_json::from_str(l).ok())
            .collect()
    }

    fn grasps(&self) -> Vec<Value> {
        let mut h = self.history();
        h.retain(|r| r["type"] == "grasp");
        h
    }

    fn wait_grasps(&self, n: usize, timeout: Duration) -> Vec<Value> {
        let t = Instant::now();
        while self.grasps().len() < n && t.elapsed() < timeout {
            std::thread::sleep(Duration::from_millis(50));
        }
        let grasps = self.grasps();
        assert!(
            grasps.len() >= n,
            "{} of {n} grasps recorded in {timeout:?}: {:?}\n{}",
            grasps.len(),
            self.history(),
            self.services.logs()
        );
        grasps
    }

    /// Every process still runs: none gave up on what it was sent.
    fn assert_running(&mut self) {
        for (name, child) in &mut self.services.children {
            let status = child.try_wait().expect("poll a process");
            assert!(
                status.is_none() || name == "sensor",
                "{name} ended ({status:?})"
            );
        }
    }

    /// Terminates the processes (SIGTERM) and checks what they leave.
    fn finish(mut self, arm: Option<FakeArm>) -> Vec<Value> {
        self.assert_running();
        let history = self.history();
        let received = arm.as_ref().map(FakeArm::received).unwrap_or_default();
        drop(arm);
        let d = self.deployment();
        let logs = self.services.logs();
        self.services.terminate();
        assert_safe(&received, &history, &logs);
        // A deployment that ended cleanly leaves only iceoryx2's management segments.
        let left: Vec<String> = shm_debris(&d)
            .into_iter()
            .filter(|f| !f.ends_with(".global_mgmt"))
            .collect();
        assert!(left.is_empty(), "shared memory left behind: {left:?}");
        history
    }
}

/// No command twice, none lost: every command the arm received is one grasp of the history,
/// and every command control wrote ahead has its outcome.
fn assert_safe(received: &[u64], history: &[Value], logs: &str) {
    let mut unique = received.to_vec();
    unique.sort_unstable();
    unique.dedup();
    assert_eq!(
        unique.len(),
        received.len(),
        "a command reached the arm twice: {received:?}"
    );
    let grasps_of = |id: u64| {
        history
            .iter()
            .filter(|r| r["type"] == "grasp" && r["command_id"].as_u64() == Some(id))
            .count()
    };
    for &id in received {
        assert_eq!(
            grasps_of(id),
            1,
            "command {id} not recorded once: {history:?}\n{logs}"
        );
    }
    for sent in history.iter().filter(|r| r["type"] == "sent") {
        let id = sent["command_id"].as_u64().expect("command id");
        assert_eq!(
            grasps_of(id),
            1,
            "sent command {id} has no outcome: {history:?}"
        );
    }
}

fn statuses(grasps: &[Value]) -> Vec<&str> {
    grasps.iter().filter_map(|g| g["status"].as_str()).collect()
}

/// An arm that never answers: each command is sent once, each grasp is a timeout, and the loop
/// goes on to the next frame.
#[test]
fn an_arm_that_hangs_gets_each_command_once_and_each_grasp_times_out() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let mut rig = Rig::start(tmp.path(), "fh", 800);
    let arm = FakeArm::start(&rig.deployment(), vec![Answer::Hang]);
    rig.replay(tmp.path(), 3);
    let grasps = rig.wait_grasps(3, Duration::from_secs(120));
    assert_eq!(statuses(&grasps), ["timeout"; 3], "{grasps:?}");
    rig.finish(Some(arm));
}

/// An answer after the timeout is neither taken for its own command (already recorded as a
/// timeout) nor for the next one.
#[test]
fn an_answer_after_the_timeout_is_never_believed() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let mut rig = Rig::start(tmp.path(), "fl", 800);
    let arm = FakeArm::start(
        &rig.deployment(),
        vec![Answer::Late(Duration::from_millis(1100))],
    );
    rig.replay(tmp.path(), 3);
    let grasps = rig.wait_grasps(3, Duration::from_secs(120));
    assert_eq!(statuses(&grasps), ["timeout"; 3], "{grasps:?}");
    assert!(grasps.iter().all(|g| g["reward"] == 0.0), "{grasps:?}");
    rig.finish(Some(arm));
}

/// Malformed outcomes and an outcome for another command are ignored (the grasp times out);
/// the next well-formed answer is taken.
#[test]
fn garbage_from_the_arm_is_ignored_and_the_next_good_answer_is_taken() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let mut rig = Rig::start(tmp.path(), "fg", 800);
    let arm = FakeArm::start(&rig.deployment(), vec![Answer::Garbage, Answer::Good]);
    rig.replay(tmp.path(), 2);
    let grasps = rig.wait_grasps(2, Duration::from_secs(120));
    assert_eq!(statuses(&grasps), ["timeout", "success"], "{grasps:?}");
    assert_eq!(grasps[0]["reward"], 0.0, "{grasps:?}");
    assert_eq!(grasps[1]["reward"], f64::from(FAKE_REWARD), "{grasps:?}");
    rig.finish(Some(arm));
}

/// The arm dies with a command in hand and comes back: that grasp times out, the next command
/// goes to the arm that came back, and nothing is sent again.
#[test]
fn an_arm_that_dies_mid_grasp_and_comes_back_gets_no_command_twice() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let mut rig = Rig::start(tmp.path(), "fd", 800);
    let arm = FakeArm::start(
        &rig.deployment(),
        vec![Answer::Die(Duration::from_millis(500)), Answer::Good],
    );
    rig.replay(tmp.path(), 3);
    let grasps = rig.wait_grasps(3, Duration::from_secs(120));
    assert_eq!(
        statuses(&grasps),
        ["timeout", "success", "success"],
        "{grasps:?}"
    );
    rig.finish(Some(arm));
}

/// Control is killed (SIGKILL) while the arm has its command. Its restart finds the command
/// written ahead without an outcome, records it as a timeout whose outcome is unknown, and
/// never sends it again; the loop goes on.
#[test]
fn control_killed_while_the_arm_has_its_command_records_it_once_and_goes_on() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let mut rig = Rig::start(tmp.path(), "fc", 20000);
    let arm = FakeArm::start(
        &rig.deployment(),
        vec![Answer::Late(Duration::from_secs(3)), Answer::Good],
    );
    rig.replay(tmp.path(), 3);
    let first = arm.wait_received(1, Duration::from_secs(120));
    assert_eq!(
        first.len(),
        1,
        "no command reached the arm\n{}",
        rig.services.logs()
    );
    let control = rig
        .services
        .children
        .iter_mut()
        .find(|(name, _)| name == "control")
        .map(|(_, child)| child)
        .expect("control");
    // SAFETY: SIGKILL to a process of this test.
    unsafe { libc::kill(control.id() as i32, libc::SIGKILL) };
    let _ = control.wait();
    assert!(
        rig.grasps().is_empty(),
        "control recorded the grasp before the arm answered"
    );
    assert!(rig.history().iter().any(|r| r["type"] == "sent"));
    let control_dir = rig.control_dir.clone();
    rig.services.children.retain(|(name, _)| name != "control");
    rig.services.spawn(
        "control",
        &[OsStr::new("--run-dir"), control_dir.as_os_str()],
        "info",
    );
    let grasps = rig.wait_grasps(2, Duration::from_secs(120));
    assert_eq!(grasps[0]["command_id"].as_u64(), Some(first[0]));
    assert_eq!(grasps[0]["status"], "timeout");
    assert_eq!(
        grasps[0]["reason"].as_str(),
        Some(jumble_control::history::OUTCOME_UNKNOWN)
    );
    assert_eq!(grasps[1]["status"], "success", "{grasps:?}");
    rig.finish(Some(arm));
}

/// Publishes fresh frames with ids after `id` until the arm receives a command (the processes
/// may still be starting); the id of the last frame published. Fails after two minutes.
fn fresh_frames_until_a_command(camera: &FakeCamera, arm: &FakeArm, rig: &Rig, mut id: u64) -> u64 {
    let t = Instant::now();
    while arm.received().is_empty() && t.elapsed() < Duration::from_secs(120) {
        id += 1;
        camera.publish(id, monotonic_ns());
        std::thread::sleep(Duration::from_millis(700));
    }
    let received = arm.wait_received(1, Duration::from_secs(5));
    assert!(
        !received.is_empty(),
        "no command on fresh frames\n{}",
        rig.services.logs()
    );
    id
}

/// How long a frame that must not be acted on is given to be (wrongly) acted on.
const GRACE: Duration = Duration::from_secs(4);

/// A camera that stops sending: nothing is sent to the arm without a new frame, and the loop
/// resumes when frames come again.
#[test]
fn a_stalled_camera_pauses_the_loop_and_it_resumes() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let rig = Rig::start(tmp.path(), "fs", 2000);
    let arm = FakeArm::start(&rig.deployment(), vec![Answer::Good]);
    let camera = FakeCamera::open(&rig.deployment());
    let id = fresh_frames_until_a_command(&camera, &arm, &rig, 0);
    let before = arm.received();
    std::thread::sleep(GRACE);
    assert_eq!(arm.received(), before, "a command without a new frame");
    camera.publish(id + 100, monotonic_ns());
    let after = arm.wait_received(before.len() + 1, Duration::from_secs(60));
    assert_eq!(
        after.last(),
        Some(&(id + 100)),
        "the loop did not resume: {after:?}"
    );
    drop(camera);
    rig.finish(Some(arm));
}

/// A frame older (by id) than one already seen arrives last: the sampler and planner work on
/// it, but control acts only on the newest frame it has seen.
#[test]
fn a_frame_out_of_order_is_never_acted_on() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let rig = Rig::start(tmp.path(), "fo", 2000);
    let arm = FakeArm::start(&rig.deployment(), vec![Answer::Good]);
    let camera = FakeCamera::open(&rig.deployment());
    let id = fresh_frames_until_a_command(&camera, &arm, &rig, 1_000);
    let before = arm.received();
    // Older ids, captured now.
    for old in [5, 500] {
        camera.publish(old, monotonic_ns());
        std::thread::sleep(GRACE / 2);
    }
    assert_eq!(
        arm.received(),
        before,
        "acted on a frame older than the newest"
    );
    camera.publish(id + 1, monotonic_ns());
    let after = arm.wait_received(before.len() + 1, Duration::from_secs(60));
    assert_eq!(after.last(), Some(&(id + 1)), "{after:?}");
    drop(camera);
    rig.finish(Some(arm));
}

/// Frames whose capture time is long past, or in the future, are never acted on; a fresh one
/// is.
#[test]
fn frames_with_stale_or_future_timestamps_are_never_acted_on() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let rig = Rig::start_with(
        tmp.path(),
        "ft",
        "arm_timeout_ms = 2000\naction_max_age_ms = 60000\nframe_max_age_ms = 20000",
    );
    let arm = FakeArm::start(&rig.deployment(), vec![Answer::Good]);
    let camera = FakeCamera::open(&rig.deployment());
    let minute = 60_000_000_000u64;
    // Long enough for the processes to come up and plan on them.
    let t = Instant::now();
    let mut id = 0;
    while t.elapsed() < Duration::from_secs(8) {
        id += 1;
        let now = monotonic_ns();
        let capture = if id % 2 == 0 {
            now + minute
        } else {
            now.saturating_sub(minute)
        };
        camera.publish(id, capture);
        std::thread::sleep(Duration::from_millis(700));
    }
    assert!(
        arm.received().is_empty(),
        "acted on a stale frame: {:?}",
        arm.received()
    );
    fresh_frames_until_a_command(&camera, &arm, &rig, id);
    drop(camera);
    rig.finish(Some(arm));
}

/// Every process of a deployment is killed (SIGKILL: its shared memory stays behind); started
/// again under the same name, they clean up what the dead left and go on from the history.
#[test]
fn a_deployment_killed_whole_starts_again_over_its_leftovers() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let mut rig = Rig::start(tmp.path(), "fk", 2000);
    let arm = FakeArm::start(&rig.deployment(), vec![Answer::Good]);
    rig.replay(tmp.path(), 4);
    rig.wait_grasps(1, Duration::from_secs(120));
    for (_, child) in &mut rig.services.children {
        // SAFETY: SIGKILL to a process of this test.
        unsafe { libc::kill(child.id() as i32, libc::SIGKILL) };
        let _ = child.wait();
    }
    rig.services.children.clear();
    assert!(
        shm_debris(&rig.deployment()).len() > 2,
        "a killed deployment should leave its segments: {:?}",
        shm_debris(&rig.deployment())
    );
    let executed = rig.grasps().len();
    let control_dir = rig.control_dir.clone();
    for (process, args) in [
        ("sampler", vec![]),
        ("planner", vec![]),
        (
            "control",
            vec![OsStr::new("--run-dir"), control_dir.as_os_str()],
        ),
    ] {
        rig.services.spawn(process, &args, "info");
    }
    // The replay starts from the first file again; the history says how far the episode got.
    rig.replay(tmp.path(), 4);
    rig.wait_grasps(executed + 1, Duration::from_secs(120));
    rig.finish(Some(arm));
}

/// Another user of the machine can open none of a running deployment's services: a control
/// process started as `nobody` on a live deployment is refused at once, naming the owner, and
/// the deployment goes on. (Switching users needs root, as CI runs; otherwise nothing to test.)
#[test]
fn another_user_cannot_join_a_running_deployment() {
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        eprintln!("not root: cannot run a process as another user; skipped");
        return;
    }
    let tmp = tempfile::tempdir().expect("tempdir");
    let mut rig = Rig::start(tmp.path(), "fu", 2000);
    let arm = FakeArm::start(&rig.deployment(), vec![Answer::Good]);
    rig.replay(tmp.path(), 2);
    rig.wait_grasps(1, Duration::from_secs(120));
    // The intruder's own iceoryx2 root, removed after it unless it was there before.
    let intruder_root = Path::new("/tmp/jumble-65534");
    let root_was_there = intruder_root.exists();
    // A directory the intruder may write (the test's own is closed to it).
    let intruder_dir = std::env::temp_dir().join(format!("jumble-intruder-{}", std::process::id()));
    std::fs::create_dir_all(&intruder_dir).expect("mkdir");
    std::os::unix::fs::chown(&intruder_dir, Some(65534), Some(65534)).expect("chown");
    let out = {
        use std::os::unix::process::CommandExt;
        jumble()
            .args(["control", "--deployment", &rig.deployment(), "--run-dir"])
            .arg(&intruder_dir)
            .uid(65534)
            .gid(65534)
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .output()
            .expect("run the intruder")
    };
    let _ = std::fs::remove_dir_all(&intruder_dir);
    if !root_was_there {
        let _ = std::fs::remove_dir_all(intruder_root);
    }
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success(),
        "another user joined the deployment: {stderr}"
    );
    assert!(stderr.contains("belongs to uid 0"), "{stderr}");
    rig.wait_grasps(2, Duration::from_secs(120));
    rig.finish(Some(arm));
}

/// `kill -9` of one randomly chosen service at a random moment of a `jumble run`, over 20 seeded
/// runs: each run completes its episodes, the killed service was restarted, no grasp is in the
/// history twice, and the launcher leaves no shared memory.
#[test]
fn twenty_seeded_runs_survive_a_random_kill() {
    let services = ["sensor", "sampler", "planner", "control", "hardware"];
    let mut rng = rand::rngs::StdRng::seed_from_u64(13);
    // Long enough a run that a moment up to 0.5 s after its first step is well inside it on a
    // fast machine (an oracle step takes 40 ms there: 60 steps), so the launcher is still
    // supervising when the victim dies.
    const EPISODES: usize = 10;
    let mut killed_at_all = 0;
    for run in 0..20u32 {
        let victim = services[rng.random_range(0..services.len())];
        let delay = Duration::from_millis(rng.random_range(0..500));
        let tmp = tempfile::tempdir().expect("tempdir");
        let dir = tmp.path().join("run");
        let config = tmp.path().join("kill.toml");
        std::fs::write(&config, "[supervisor]\nrestart_delay_ms = 50\n").expect("config");
        let mut child = jumble()
            .args([
                "run",
                "--perception",
                "oracle",
                "--episodes",
                &EPISODES.to_string(),
                "--no-frames",
            ])
            .args(["--seed", &(300 + run).to_string()])
            .arg("--config")
            .arg(&config)
            .arg("--out")
            .arg(&dir)
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("start jumble run");
        let d = wait_deployment(&dir, &mut child);
        // The moment counts from the first step: before it, the processes are starting.
        let t = Instant::now();
        while std::fs::metadata(dir.join("steps.jsonl")).map_or(true, |m| m.len() == 0)
            && t.elapsed() < Duration::from_secs(60)
            && child.try_wait().expect("poll").is_none()
        {
            std::thread::sleep(Duration::from_millis(5));
        }
        let t = Instant::now();
        while t.elapsed() < delay && child.try_wait().expect("poll").is_none() {
            std::thread::sleep(Duration::from_millis(5));
        }
        let pids = service_pids(&d, victim);
        if let Some(&pid) = pids.first() {
            // SAFETY: SIGKILL to a process of this test's run.
            unsafe { libc::kill(pid, libc::SIGKILL) };
            killed_at_all += 1;
        }
        let out = child.wait_with_output().expect("wait for the run");
        let stderr = String::from_utf8_lossy(&out.stderr);
        let what = format!("run {run}: {victim} killed after {delay:?}");
        assert!(out.status.success(), "{what}: the run failed: {stderr}");
        let summary: Value = serde_json::from_str(
            &std::fs::read_to_string(dir.join("summary.json")).expect("summary"),
        )
        .expect("summary JSON");
        assert_eq!(
            summary["episodes"].as_array().map(Vec::len),
            Some(EPISODES),
            "{what}: {summary}"
        );
        if !pids.is_empty() {
            let restarts = summary["restarts"][victim].as_u64().unwrap_or(0);
            assert!(restarts >= 1, "{what}: not restarted: {summary}");
        }
        let history: Vec<Value> = std::fs::read_to_string(dir.join("history.jsonl"))
            .expect("history")
            .lines()
            .filter_map(|l| serde_json::from_str(l).ok())
            .collect();
        let mut frames: Vec<u64> = history
            .iter()
            .filter(|r| r["type"] == "grasp")
            .filter_map(|r| r["frame_id"].as_u64())
            .collect();
        let n = frames.len();
        frames.sort_unstable();
        frames.dedup();
        assert_eq!(frames.len(), n, "{what}: a grasp was executed twice");
        assert_safe(&[], &history, &what);
        assert!(
            shm_debris(&d).is_empty(),
            "{what}: shared memory left behind"
        );
    }
    assert!(
        killed_at_all >= 18,
        "only {killed_at_all} of 20 runs had a victim to kill"
    );
}

/// The deployment `jumble run` chose, from the effective config it writes first.
fn wait_deployment(dir: &Path, child: &mut std::process::Child) -> String {
    let t = Instant::now();
    loop {
        if let Some(d) = std::fs::read_to_string(dir.join("config.toml"))
            .ok()
            .and_then(|text| toml::from_str::<toml::Value>(&text).ok())
            .and_then(|v| {
                v.get("deployment")?
                    .get("name")?
                    .as_str()
                    .map(str::to_string)
            })
        {
            return d;
        }
        assert!(
            t.elapsed() < Duration::from_secs(60) && child.try_wait().expect("poll").is_none(),
            "the run wrote no config"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
}
