//! The grasp history as it crosses process boundaries (`control/history` entries).

use crate::config::HistoryConfig;
use crate::model::{GraspHistory, GraspRecord};
use crate::occlusion::PatchBorder;
use crate::synthesis::GraspCandidate;
use jumble_types::GraspStatus;
use jumble_types::belief::PatchRecord;
use jumble_types::messages::{Grasp, HistoryEntry};

/// Whether the arm executed the grasp of `entry` (it succeeded or failed); a refused or
/// timed-out command moved nothing.
pub fn is_executed(entry: &HistoryEntry) -> bool {
    matches!(
        GraspStatus::from_code(entry.status),
        Ok(GraspStatus::Success | GraspStatus::Failure)
    )
}

/// The border counts of the belief's patches, for [`crate::hypothesis_occlusion`].
pub fn patch_borders(patches: &[PatchRecord]) -> Vec<PatchBorder> {
    patches
        .iter()
        .map(|p| PatchBorder {
            occluded: p.border_occluded,
            total: p.border_total,
        })
        .collect()
}

/// A grasp as it was commanded, as the grasp model's candidate: the contacts are rebuilt from
/// the centre, yaw and width, at the finger-tip height.
pub fn candidate_of(g: &Grasp) -> GraspCandidate {
    let (c, s) = (g.yaw.cos(), g.yaw.sin());
    let h = g.width / 2.0;
    GraspCandidate {
        centre: g.centre,
        yaw: g.yaw,
        width: g.width,
        contacts: [
            [g.centre[0] - c * h, g.centre[1] - s * h, g.grasp_z],
            [g.centre[0] + c * h, g.centre[1] + s * h, g.grasp_z],
        ],
        grasp_height: g.grasp_z,
        hypothesis_top_z: g.centre[2].max(g.grasp_z),
    }
}

/// The executed grasps (successes and failures; refused or timed-out commands moved nothing
/// and say nothing about a hypothesis) as the grasp model's history ([`candidate_of`] the
/// executed grasps).
pub fn history_from_entries(entries: &[HistoryEntry], tolerance: &HistoryConfig) -> GraspHistory {
    let mut history = GraspHistory::new();
    for e in entries.iter().filter(|e| is_executed(e)) {
        let succeeded = e.status == GraspStatus::Success as u8;
        let candidate = candidate_of(&e.grasp);
        history.record(
            GraspRecord {
                grasp: candidate,
                target_occlusion: e.target_occlusion,
                succeeded,
            },
            tolerance,
        );
    }
    history
}
