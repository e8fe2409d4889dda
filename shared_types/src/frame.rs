//! [`CameraFrame`]: one organized point cloud with everything needed to interpret it, borrowed
//! from wherever the points live (a shared-memory sample, a file, the simulator's buffer).

use crate::error::WireError;
use crate::geometry::{Aabb, Intrinsics, PointXYZRGB, Pose};
use crate::messages::CameraHeader;

/// An organized cloud (row-major, `width * height` points in the camera frame, NaN for no
/// return) and its calibration: where the camera is, the workspace box the task happens in, and
/// the table height (NaN when unknown, e.g. an uncalibrated recording).
#[derive(Clone, Copy, Debug)]
pub struct CameraFrame<'a> {
    pub points: &'a [PointXYZRGB],
    pub width: usize,
    pub height: usize,
    /// The camera's pinhole model: perception scales its pixel-valued parameters by the focal
    /// length.
    pub intrinsics: Intrinsics,
    pub world_from_camera: Pose,
    pub workspace: Aabb,
    pub table_z: f32,
}

impl<'a> CameraFrame<'a> {
    /// The frame a validated `camera/points` header describes. The header is checked again
    /// here (dimensions against the payload, calibration), so an unchecked one is an error.
    pub fn from_header(
        header: &CameraHeader,
        points: &'a [PointXYZRGB],
    ) -> Result<CameraFrame<'a>, WireError> {
        header.validate(points.len())?;
        Ok(CameraFrame {
            points,
            width: header.width as usize,
            height: header.height as usize,
            intrinsics: header.intrinsics,
            world_from_camera: header.world_from_camera,
            workspace: header.workspace,
            table_z: header.table_z,
        })
    }
}
