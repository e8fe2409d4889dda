//! The grasp history as it crosses process boundaries (`control/history` entries).

use crate::config::HistoryConfig;
use crate::model::{GraspHistory, GraspRecord};
use crate::synthesis::GraspCandidate;
use jumble_types::GraspStatus;
use jumble_types::messages::HistoryEntry;

/// The executed grasps (successes and failures; refused or timed-out commands moved nothing
/// and say nothing about a hypothesis) as the grasp model's history. The contacts are rebuilt
/// from the centre, yaw and width that were executed.
pub fn history_from_entries(entries: &[HistoryEntry], tolerance: &HistoryConfig) -> GraspHistory {
    let mut history = GraspHistory::new();
    for e in entries {
        let status = GraspStatus::from_u8(e.status).unwrap_or(GraspStatus::Fault);
        if !matches!(status, GraspStatus::Success | GraspStatus::Failure) {
            continue;
        }
        let g = e.grasp;
        let (c, s) = (g.yaw.cos(), g.yaw.sin());
        let h = g.width / 2.0;
        let candidate = GraspCandidate {
            centre: g.centre,
            yaw: g.yaw,
            width: g.width,
            contacts: [
                [g.centre[0] - c * h, g.centre[1] - s * h, g.grasp_z],
                [g.centre[0] + c * h, g.centre[1] + s * h, g.grasp_z],
            ],
            grasp_height: g.grasp_z,
            hypothesis_top_z: g.centre[2].max(g.grasp_z),
        };
        history.record(
            GraspRecord {
                grasp: candidate,
                target_occlusion: e.target_occlusion,
                succeeded: status == GraspStatus::Success,
            },
            tolerance,
        );
    }
    history
}
