//! Fixed-size messages: camera frame header, plan action, grasp request/response, grasp history
//! entries, world state, per-stage statistics.
//!
//! Every type is `#[repr(C)]`, has no implicit padding (explicit `_pad` fields, checked by
//! `bytemuck::Pod`), and has a `validate()` that a receiver calls before trusting it.

use crate::domain::{Destination, GraspStatus, Location, Task, wire_codes};
use crate::error::{WireError, fail_if};
use crate::geometry::{Aabb, Intrinsics, Pose};
use bytemuck::{Pod, Zeroable};
#[cfg(feature = "zero-copy")]
use iceoryx2::prelude::ZeroCopySend;

/// Bumped whenever a layout changes; a receiver refuses other versions.
pub const WIRE_VERSION: u32 = 3;

/// Largest organized cloud accepted on `camera/points` (Kinect v1 resolution).
pub const MAX_WIDTH: u32 = 1280;
pub const MAX_HEIGHT: u32 = 1024;
pub const MAX_CLOUD_POINTS: usize = (MAX_WIDTH * MAX_HEIGHT) as usize;

/// iceoryx2 requires `Default` user headers (it default-initialises them on loan); a zeroed
/// header is never sent: every field is written before `send`.
macro_rules! zeroed_default {
    ($($t:ty),*) => {
        $(impl Default for $t {
            fn default() -> Self {
                bytemuck::Zeroable::zeroed()
            }
        })*
    };
}
pub(crate) use zeroed_default;

zeroed_default!(
    CameraHeader,
    LabelHeader,
    HistoryHeader,
    WorldHeader,
    StatsHeader
);

pub(crate) fn finite3(v: [f32; 3]) -> bool {
    v.iter().all(|x| x.is_finite())
}

fn check_version(version: u32) -> Result<(), WireError> {
    if version != WIRE_VERSION {
        return Err(WireError::Version {
            got: version,
            want: WIRE_VERSION,
        });
    }
    Ok(())
}

/// The calibration every frame and belief carries: a rigid camera pose and a proper
/// workspace box.
pub(crate) fn check_calibration(
    world_from_camera: &Pose,
    workspace: &Aabb,
) -> Result<(), WireError> {
    fail_if(
        !world_from_camera.is_rigid(1e-3),
        "world_from_camera",
        "not a finite rigid transform",
    )?;
    fail_if(
        !workspace.is_valid(),
        "workspace",
        "not a finite box with min < max",
    )?;
    Ok(())
}

/// An organized image of `width * height` entries: dimensions within the wire caps and a
/// payload of exactly that length.
fn check_image(
    width: u32,
    height: u32,
    payload_len: usize,
    what: &'static str,
) -> Result<(), WireError> {
    if width == 0 || height == 0 || width > MAX_WIDTH || height > MAX_HEIGHT {
        return Err(WireError::Dimensions { width, height });
    }
    let want = width as usize * height as usize;
    if payload_len != want {
        return Err(WireError::Length {
            what,
            got: payload_len,
            want,
        });
    }
    Ok(())
}

/// User header of `camera/points` (payload: `[PointXYZRGB]`, `width * height` long).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
#[cfg_attr(feature = "zero-copy", derive(ZeroCopySend))]
#[cfg_attr(feature = "zero-copy", type_name("jumble::CameraHeader"))]
pub struct CameraHeader {
    pub version: u32,
    pub width: u32,
    pub height: u32,
    /// 1 when a matching `sim/labels` message (ground truth) is published for this frame.
    pub has_labels: u32,
    pub frame_id: u64,
    /// CLOCK_MONOTONIC nanoseconds (shared by all processes on one machine) at capture.
    pub capture_ns: u64,
    pub intrinsics: Intrinsics,
    pub world_from_camera: Pose,
    pub workspace: Aabb,
    /// Known table height in the world frame, or NaN when unknown (replayed real frames).
    pub table_z: f32,
    /// Episode and step counters of the simulated experiment (0 for a real camera).
    pub episode: u32,
    pub step: u32,
    pub _pad: u32,
}

impl CameraHeader {
    pub fn validate(&self, payload_len: usize) -> Result<(), WireError> {
        check_version(self.version)?;
        check_image(
            self.width,
            self.height,
            payload_len,
            "camera/points payload",
        )?;
        let k = &self.intrinsics;
        fail_if(
            ![k.fx, k.fy, k.cx, k.cy].iter().all(|v| v.is_finite()) || k.fx <= 0.0 || k.fy <= 0.0,
            "intrinsics",
            "focal lengths must be finite and positive",
        )?;
        check_calibration(&self.world_from_camera, &self.workspace)?;
        fail_if(
            self.table_z.is_infinite(),
            "table_z",
            "must be finite or NaN (unknown)",
        )?;
        Ok(())
    }
}

/// User header of `sim/labels` (payload: `[u16]` instance labels, `width * height` long).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
#[cfg_attr(feature = "zero-copy", derive(ZeroCopySend))]
#[cfg_attr(feature = "zero-copy", type_name("jumble::LabelHeader"))]
pub struct LabelHeader {
    pub version: u32,
    pub width: u32,
    pub height: u32,
    pub _pad: u32,
    pub frame_id: u64,
}

impl LabelHeader {
    pub fn validate(&self, payload_len: usize) -> Result<(), WireError> {
        check_version(self.version)?;
        check_image(self.width, self.height, payload_len, "sim/labels payload")?;
        Ok(())
    }
}

/// A top-down parallel-jaw grasp in the world frame.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable, serde::Serialize, serde::Deserialize)]
#[cfg_attr(feature = "zero-copy", derive(ZeroCopySend))]
#[cfg_attr(feature = "zero-copy", type_name("jumble::Grasp"))]
pub struct Grasp {
    /// Grasp centre (between the finger tips) in the world frame.
    pub centre: [f32; 3],
    /// Angle of the closing direction in the xy plane, radians.
    pub yaw: f32,
    /// Distance between the two contact points (the object's width across the grasp).
    pub width: f32,
    /// Finger-tip height when closing.
    pub grasp_z: f32,
}

impl Grasp {
    pub fn validate(&self) -> Result<(), WireError> {
        fail_if(
            !finite3(self.centre)
                || !self.yaw.is_finite()
                || !self.width.is_finite()
                || !self.grasp_z.is_finite(),
            "grasp",
            "non-finite number",
        )?;
        fail_if(self.width < 0.0, "grasp.width", "negative width")?;
        Ok(())
    }
}

wire_codes! {
    /// Which of the paper's four methods produced an action (Sec. V-B).
    pub enum PolicyKind: u8, field "policy" {
        BestSegmentation = 0 => "best-segmentation",
        MaximumUtility = 1 => "maximum-utility",
        Pomdp = 2 => "pomdp",
        PomdpHallucination = 3 => "pomdp-hallucination",
    }
}

pub const ACTION_GRASP: u8 = 0;
pub const ACTION_STOP: u8 = 1;

/// Payload of `plan/action`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
#[cfg_attr(feature = "zero-copy", derive(ZeroCopySend))]
#[cfg_attr(feature = "zero-copy", type_name("jumble::PlanAction"))]
pub struct PlanAction {
    pub version: u32,
    /// [`ACTION_GRASP`] or [`ACTION_STOP`].
    pub kind: u8,
    /// [`Destination`] code.
    pub destination: u8,
    /// [`PolicyKind`] code.
    pub policy: u8,
    pub deadline_missed: u8,
    /// Frame the action was planned on, and when that frame was captured.
    pub frame_id: u64,
    pub capture_ns: u64,
    /// CLOCK_MONOTONIC ns when the action was published (for the freshness check).
    pub published_ns: u64,
    pub grasp: Grasp,
    /// Expected success probability of the grasp on its hypothesis, and the policy's value.
    pub success_probability: f32,
    pub expected_value: f32,
    /// Planning wall time and solver effort (simulations or passes).
    pub planning_ms: f32,
    pub solver_iterations: u32,
    /// Patches of the target hypothesis (bit k = patch k, up to 256 patches).
    pub hypothesis_mask: [u64; 4],
    /// Occlusion of the target hypothesis when planned (for the history rule).
    pub target_occlusion: f32,
    pub _pad: u32,
}

impl PlanAction {
    pub fn validate(&self) -> Result<(), WireError> {
        check_version(self.version)?;
        fail_if(self.kind > ACTION_STOP, "kind", "unknown action kind")?;
        Destination::from_code(self.destination)?;
        fail_if(
            self.policy > PolicyKind::PomdpHallucination as u8,
            "policy",
            "unknown policy code",
        )?;
        if self.kind == ACTION_GRASP {
            self.grasp.validate()?;
        }
        fail_if(
            !self.success_probability.is_finite()
                || !(0.0..=1.0).contains(&self.success_probability),
            "success_probability",
            "must be in [0, 1]",
        )?;
        fail_if(
            !self.expected_value.is_finite() || !self.planning_ms.is_finite(),
            "expected_value",
            "non-finite number",
        )?;
        fail_if(
            !self.target_occlusion.is_finite() || !(0.0..=1.0).contains(&self.target_occlusion),
            "target_occlusion",
            "must be in [0, 1]",
        )?;
        Ok(())
    }

    pub fn destination(&self) -> Destination {
        Destination::from_code(self.destination).unwrap_or(Destination::Away)
    }
}

/// Request of `arm/grasp`.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
#[cfg_attr(feature = "zero-copy", derive(ZeroCopySend))]
#[cfg_attr(feature = "zero-copy", type_name("jumble::GraspCommand"))]
pub struct GraspCommand {
    pub version: u32,
    pub destination: u8,
    pub _pad: [u8; 3],
    /// Unique per executed command; the arm refuses to execute a command id twice.
    pub command_id: u64,
    pub frame_id: u64,
    pub grasp: Grasp,
    /// Gripper opening before closing (grasp width plus a margin).
    pub opening: f32,
    pub _pad2: u32,
}

impl GraspCommand {
    pub fn validate(&self) -> Result<(), WireError> {
        check_version(self.version)?;
        Destination::from_code(self.destination)?;
        self.grasp.validate()?;
        fail_if(
            !self.opening.is_finite() || self.opening <= 0.0,
            "opening",
            "must be finite and positive",
        )?;
        Ok(())
    }
}

pub const REASON_LEN: usize = 64;

/// Request of `sim/episode`: start episode `episode` of `task` from scene `seed`.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, bytemuck::Pod, bytemuck::Zeroable)]
#[cfg_attr(feature = "zero-copy", derive(ZeroCopySend))]
#[cfg_attr(feature = "zero-copy", type_name("jumble::EpisodeRequest"))]
pub struct EpisodeRequest {
    pub version: u32,
    pub episode: u32,
    pub seed: u64,
    /// [`Task`] code: read it with [`EpisodeRequest::task`], which refuses unknown codes.
    pub task: u32,
    pub _pad: u32,
}

/// Reply of `sim/episode`.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
#[cfg_attr(feature = "zero-copy", derive(ZeroCopySend))]
#[cfg_attr(feature = "zero-copy", type_name("jumble::EpisodeReply"))]
pub struct EpisodeReply {
    pub version: u32,
    pub episode: u32,
    /// Objects on the table, and fully red ones among them.
    pub objects: u32,
    pub red_objects: u32,
    pub ok: u32,
    pub _pad: u32,
    pub world_seq: u64,
    pub reason: [u8; REASON_LEN],
}

impl EpisodeRequest {
    pub fn new(episode: u32, seed: u64, task: Task) -> EpisodeRequest {
        EpisodeRequest {
            version: WIRE_VERSION,
            episode,
            seed,
            task: task.code(),
            _pad: 0,
        }
    }

    pub fn validate(&self) -> Result<(), WireError> {
        check_version(self.version)?;
        Task::from_code(self.task)?;
        Ok(())
    }

    /// The requested task; an unknown code is an error.
    pub fn task(&self) -> Result<Task, WireError> {
        Task::from_code(self.task)
    }
}

/// A short, NUL-padded UTF-8 reason text.
pub fn encode_reason(text: &str) -> [u8; REASON_LEN] {
    let mut out = [0u8; REASON_LEN];
    let mut end = text.len().min(REASON_LEN);
    while !text.is_char_boundary(end) {
        end -= 1;
    }
    out[..end].copy_from_slice(&text.as_bytes()[..end]);
    out
}

pub fn decode_reason(bytes: &[u8; REASON_LEN]) -> String {
    let end = bytes.iter().position(|&b| b == 0).unwrap_or(REASON_LEN);
    String::from_utf8_lossy(&bytes[..end]).into_owned()
}

/// Response of `arm/grasp`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
#[cfg_attr(feature = "zero-copy", derive(ZeroCopySend))]
#[cfg_attr(feature = "zero-copy", type_name("jumble::GraspOutcome"))]
pub struct GraspOutcome {
    pub version: u32,
    /// [`GraspStatus`] code.
    pub status: u8,
    pub _pad: [u8; 3],
    pub command_id: u64,
    pub closing_width: f32,
    pub duration_ms: f32,
    /// Simulation only: the ground-truth object that moved (0 = none) and the task reward.
    pub moved_object: u32,
    pub reward: f32,
    /// When the arm was done and the world still again (monotonic ns): a camera frame captured
    /// after this shows the world after the grasp. Control waits for no timer beyond it.
    pub settled_ns: u64,
    pub reason: [u8; REASON_LEN],
}

impl GraspOutcome {
    pub fn validate(&self) -> Result<(), WireError> {
        check_version(self.version)?;
        GraspStatus::from_code(self.status)?;
        fail_if(
            !self.closing_width.is_finite()
                || !self.duration_ms.is_finite()
                || !self.reward.is_finite(),
            "grasp outcome",
            "non-finite number",
        )?;
        Ok(())
    }
    pub fn status(&self) -> GraspStatus {
        GraspStatus::from_code(self.status).unwrap_or(GraspStatus::Fault)
    }
}

/// One executed grasp and its outcome: an entry of the grasp history (`control/history`, and
/// the persisted `history.jsonl`). The belief sampler conditions on the failed ones (Eq. 2).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
#[cfg_attr(feature = "zero-copy", derive(ZeroCopySend))]
#[cfg_attr(feature = "zero-copy", type_name("jumble::HistoryEntry"))]
pub struct HistoryEntry {
    pub command_id: u64,
    pub frame_id: u64,
    pub episode: u32,
    pub step: u32,
    pub grasp: Grasp,
    pub target_occlusion: f32,
    pub status: u8,
    pub destination: u8,
    pub _pad: [u8; 2],
    pub reward: f32,
    pub moved_object: u32,
    /// When the grasp's motion ended (monotonic ns; for a grasp control refused, when it was
    /// refused): the time from one step's end to the next is the system's step latency.
    pub settled_ns: u64,
}

impl HistoryEntry {
    pub fn validate(&self) -> Result<(), WireError> {
        self.grasp.validate()?;
        GraspStatus::from_code(self.status)?;
        Destination::from_code(self.destination)?;
        fail_if(
            !self.target_occlusion.is_finite() || !self.reward.is_finite(),
            "history entry",
            "non-finite number",
        )?;
        Ok(())
    }
}

/// User header of `control/history` (payload: `[HistoryEntry]` of the current episode).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
#[cfg_attr(feature = "zero-copy", derive(ZeroCopySend))]
#[cfg_attr(feature = "zero-copy", type_name("jumble::HistoryHeader"))]
pub struct HistoryHeader {
    pub version: u32,
    pub episode: u32,
    /// Total executed steps in this episode, and 1 when the episode is over (stop or limit).
    pub steps: u32,
    pub episode_done: u32,
    /// The frame whose action was executed last (0 = none yet).
    pub last_frame_id: u64,
    pub cumulative_reward: f32,
    pub _pad: u32,
}

impl HistoryHeader {
    pub fn validate(&self, payload_len: usize) -> Result<(), WireError> {
        check_version(self.version)?;
        if payload_len > MAX_HISTORY {
            return Err(WireError::Capacity {
                what: "grasp history entries",
                got: payload_len,
                max: MAX_HISTORY,
            });
        }
        fail_if(
            !self.cumulative_reward.is_finite(),
            "cumulative_reward",
            "non-finite",
        )?;
        Ok(())
    }
}

pub const MAX_HISTORY: usize = 256;

/// One object of `sim/world`.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
#[cfg_attr(feature = "zero-copy", derive(ZeroCopySend))]
#[cfg_attr(feature = "zero-copy", type_name("jumble::WorldObject"))]
pub struct WorldObject {
    /// Instance label (>= 1).
    pub id: u32,
    /// Index into the object catalogue.
    pub kind: u32,
    pub position: [f32; 3],
    /// Unit quaternion x, y, z, w.
    pub rotation: [f32; 4],
    pub location: u8,
    pub _pad: [u8; 3],
}

/// User header of `sim/world` (payload: `[WorldObject]`).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
#[cfg_attr(feature = "zero-copy", derive(ZeroCopySend))]
#[cfg_attr(feature = "zero-copy", type_name("jumble::WorldHeader"))]
pub struct WorldHeader {
    pub version: u32,
    pub episode: u32,
    pub step: u32,
    /// [`Task`] code (0 clearing, 1 search); an unknown code is refused.
    pub task: u32,
    /// Increases with every published world state.
    pub world_seq: u64,
    pub settled_ns: u64,
    /// The seed the episode's scene was generated from. The simulated camera seeds its noise
    /// with it, so that a scene renders alike for every method that plays it.
    pub scene_seed: u64,
}

pub const MAX_WORLD_OBJECTS: usize = 128;

impl WorldHeader {
    pub fn validate(&self, objects: &[WorldObject], catalogue_len: usize) -> Result<(), WireError> {
        check_version(self.version)?;
        Task::from_code(self.task)?;
        if objects.len() > MAX_WORLD_OBJECTS {
            return Err(WireError::Capacity {
                what: "world objects",
                got: objects.len(),
                max: MAX_WORLD_OBJECTS,
            });
        }
        for o in objects {
            fail_if(
                o.id == 0 || o.id > u16::MAX as u32,
                "world object id",
                "must be in 1..=65535",
            )?;
            fail_if(
                o.kind as usize >= catalogue_len,
                "world object kind",
                "not in the catalogue",
            )?;
            fail_if(
                !finite3(o.position) || !o.rotation.iter().all(|v| v.is_finite()),
                "world object pose",
                "non-finite number",
            )?;
            let n2: f32 = o.rotation.iter().map(|v| v * v).sum();
            fail_if(
                (n2 - 1.0).abs() > 1e-3,
                "world object rotation",
                "not a unit quaternion",
            )?;
            fail_if(
                Location::from_code(o.location).is_err(),
                "world object location",
                "unknown location",
            )?;
        }
        Ok(())
    }
}

/// Stage names on `stats/<process>` are short fixed ASCII strings.
pub const STAGE_NAME_LEN: usize = 24;

/// One measured stage of one frame (`stats/<process>`).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
#[cfg_attr(feature = "zero-copy", derive(ZeroCopySend))]
#[cfg_attr(feature = "zero-copy", type_name("jumble::StageSample"))]
pub struct StageSample {
    pub frame_id: u64,
    pub duration_ns: u64,
    /// 0 when the stage has no budget.
    pub budget_ns: u64,
    pub name: [u8; STAGE_NAME_LEN],
    pub missed: u8,
    pub _pad: [u8; 7],
}

impl StageSample {
    pub fn new(frame_id: u64, name: &str, duration_ns: u64, budget_ns: u64) -> Self {
        let mut n = [0u8; STAGE_NAME_LEN];
        let bytes = name.as_bytes();
        let len = bytes.len().min(STAGE_NAME_LEN);
        n[..len].copy_from_slice(&bytes[..len]);
        StageSample {
            frame_id,
            duration_ns,
            budget_ns,
            name: n,
            missed: u8::from(budget_ns > 0 && duration_ns > budget_ns),
            _pad: [0; 7],
        }
    }

    pub fn name(&self) -> Result<&str, WireError> {
        let end = self
            .name
            .iter()
            .position(|&b| b == 0)
            .unwrap_or(STAGE_NAME_LEN);
        let s = std::str::from_utf8(&self.name[..end]).map_err(|_| WireError::Field {
            field: "stage name",
            reason: "not UTF-8",
        })?;
        fail_if(
            s.is_empty()
                || !s
                    .bytes()
                    .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'.'),
            "stage name",
            "must be [A-Za-z0-9_.]+",
        )?;
        Ok(s)
    }
}

/// User header of `stats/<process>` (payload: `[StageSample]`).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable)]
#[cfg_attr(feature = "zero-copy", derive(ZeroCopySend))]
#[cfg_attr(feature = "zero-copy", type_name("jumble::StatsHeader"))]
pub struct StatsHeader {
    pub version: u32,
    pub _pad: u32,
    pub frame_id: u64,
}

pub const MAX_STAGES_PER_MESSAGE: usize = 32;

#[cfg(test)]
mod tests {
    use super::*;

    fn camera_header() -> CameraHeader {
        crate::fixtures::camera_header(1)
    }

    #[test]
    fn camera_header_accepts_a_good_frame() {
        assert!(camera_header().validate(640 * 480).is_ok());
    }

    #[test]
    fn camera_header_rejects_bad_fields() {
        let h = camera_header();
        assert!(matches!(h.validate(100), Err(WireError::Length { .. })));
        let mut bad = h;
        bad.width = 0;
        assert!(matches!(bad.validate(0), Err(WireError::Dimensions { .. })));
        let mut bad = h;
        bad.width = 100_000;
        assert!(matches!(
            bad.validate(100_000 * 480),
            Err(WireError::Dimensions { .. })
        ));
        let bad_field = |change: fn(&mut CameraHeader)| {
            let mut bad = h;
            change(&mut bad);
            match bad.validate(640 * 480) {
                Err(WireError::Field { field, .. }) => field,
                other => panic!("not a field error: {other:?}"),
            }
        };
        assert_eq!(bad_field(|h| h.intrinsics.fx = f32::NAN), "intrinsics");
        assert_eq!(
            bad_field(|h| h.world_from_camera.m[0] = 3.0),
            "world_from_camera"
        );
        assert_eq!(bad_field(|h| h.workspace.max[2] = -1.0), "workspace");
        let mut bad = h;
        bad.version = 99;
        assert!(matches!(
            bad.validate(640 * 480),
            Err(WireError::Version { .. })
        ));
        let mut unknown_table = h;
        unknown_table.table_z = f32::NAN;
        assert!(unknown_table.validate(640 * 480).is_ok());
    }

    fn action() -> PlanAction {
        crate::fixtures::plan_action(3)
    }

    #[test]
    fn action_validation() {
        assert!(action().validate().is_ok());
        let mut a = action();
        a.grasp.centre[1] = f32::INFINITY;
        assert!(a.validate().is_err());
        let mut a = action();
        a.destination = 9;
        assert!(a.validate().is_err());
        let mut a = action();
        a.kind = 7;
        assert!(a.validate().is_err());
        let mut a = action();
        a.success_probability = 1.5;
        assert!(a.validate().is_err());
        // A stop action does not need a valid grasp.
        let mut a = action();
        a.kind = ACTION_STOP;
        a.grasp.centre[0] = f32::NAN;
        assert!(a.validate().is_ok());
    }

    #[test]
    fn grasp_command_and_outcome_validation() {
        let cmd = GraspCommand {
            version: WIRE_VERSION,
            destination: 0,
            _pad: [0; 3],
            command_id: 1,
            frame_id: 1,
            grasp: action().grasp,
            opening: 0.03,
            _pad2: 0,
        };
        assert!(cmd.validate().is_ok());
        let mut bad = cmd;
        bad.opening = -1.0;
        assert!(bad.validate().is_err());
        let mut bad = cmd;
        bad.grasp.yaw = f32::NAN;
        assert!(bad.validate().is_err());
        let out = GraspOutcome {
            status: GraspStatus::Rejected as u8,
            reason: encode_reason("outside the workspace"),
            ..crate::fixtures::grasp_outcome(1)
        };
        assert!(out.validate().is_ok());
        assert_eq!(decode_reason(&out.reason), "outside the workspace");
        let mut bad = out;
        bad.status = 200;
        assert!(bad.validate().is_err());
    }

    #[test]
    fn reason_is_truncated_on_a_char_boundary() {
        let long = "é".repeat(100);
        let enc = encode_reason(&long);
        let dec = decode_reason(&enc);
        assert!(dec.len() <= REASON_LEN);
        assert!(dec.chars().all(|c| c == 'é'));
    }

    #[test]
    fn world_validation() {
        let header = WorldHeader {
            version: WIRE_VERSION,
            episode: 0,
            step: 0,
            task: 0,
            world_seq: 1,
            settled_ns: 0,
            scene_seed: 0,
        };
        let obj = WorldObject {
            id: 1,
            kind: 0,
            position: [0.0, 0.0, 0.01],
            rotation: [0.0, 0.0, 0.0, 1.0],
            location: 0,
            _pad: [0; 3],
        };
        assert!(header.validate(&[obj], 3).is_ok());
        let mut bad = obj;
        bad.kind = 3;
        assert!(header.validate(&[bad], 3).is_err());
        let mut bad = obj;
        bad.rotation = [0.0, 0.0, 0.0, 2.0];
        assert!(header.validate(&[bad], 3).is_err());
        let mut bad = obj;
        bad.id = 0;
        assert!(header.validate(&[bad], 3).is_err());
    }

    #[test]
    fn stage_sample_names() {
        let s = StageSample::new(1, "sampler.mcmc", 10, 5);
        assert_eq!(s.name().ok(), Some("sampler.mcmc"));
        assert_eq!(s.missed, 1);
        let mut bad = s;
        bad.name[0] = b' ';
        assert!(bad.name().is_err());
    }
}
