//! Valid example messages for tests (the `fixtures` feature, turned on only from
//! dev-dependencies): a test starts from one of these and changes the fields it is about, so
//! every test of a receiver starts from the same message that passes validation.

use crate::domain::GraspStatus;
use crate::geometry::{Aabb, Intrinsics, Pose};
use crate::messages::{
    ACTION_GRASP, CameraHeader, Grasp, GraspOutcome, PlanAction, PolicyKind, WIRE_VERSION,
    encode_reason,
};

/// A valid 640 x 480 Kinect frame header: identity camera pose, a 40 x 30 x 15 cm workspace
/// around the origin, the table at z = 0, captured at 1000 ns.
pub fn camera_header(frame_id: u64) -> CameraHeader {
    CameraHeader {
        version: WIRE_VERSION,
        width: 640,
        height: 480,
        has_labels: 0,
        frame_id,
        capture_ns: 1000,
        intrinsics: Intrinsics::KINECT_V1,
        world_from_camera: Pose::IDENTITY,
        workspace: Aabb::new([-0.2, -0.15, 0.0], [0.2, 0.15, 0.15]),
        table_z: 0.0,
        episode: 0,
        step: 0,
        _pad: 0,
    }
}

/// A valid best-segmentation grasp of the frame `frame_id` of [`camera_header`]: a 16 mm grasp
/// at the centre of its workspace, moved away, published at 2000 ns.
pub fn plan_action(frame_id: u64) -> PlanAction {
    PlanAction {
        version: WIRE_VERSION,
        kind: ACTION_GRASP,
        destination: 0,
        policy: PolicyKind::BestSegmentation as u8,
        deadline_missed: 0,
        frame_id,
        capture_ns: 1000,
        published_ns: 2000,
        grasp: Grasp {
            centre: [0.0, 0.0, 0.01],
            yaw: 0.0,
            width: 0.016,
            grasp_z: 0.005,
        },
        success_probability: 0.9,
        expected_value: 0.9,
        planning_ms: 1.0,
        solver_iterations: 0,
        hypothesis_mask: [1, 0, 0, 0],
        target_occlusion: 0.0,
        _pad: 0,
    }
}

/// A valid answer of the arm to command `command_id`: lifted and moved, 3 cm closing width,
/// 40 ms, object 3 moved for a reward of 1, the motion ended at 1500 ns.
pub fn grasp_outcome(command_id: u64) -> GraspOutcome {
    GraspOutcome {
        version: WIRE_VERSION,
        status: GraspStatus::Success as u8,
        _pad: [0; 3],
        command_id,
        closing_width: 0.03,
        duration_ms: 40.0,
        moved_object: 3,
        reward: 1.0,
        settled_ns: 1500,
        reason: encode_reason("lifted and moved"),
    }
}
