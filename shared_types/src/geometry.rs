//! Small geometric plain-data types shared by every process (no maths library in the wire types:
//! they must be `#[repr(C)]`, `Pod` and `ZeroCopySend`).

use bytemuck::{Pod, Zeroable};
#[cfg(feature = "zero-copy")]
use iceoryx2::prelude::ZeroCopySend;
use serde::{Deserialize, Serialize};

/// An axis-aligned box in the world frame (metres, z up).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable, Serialize, Deserialize)]
#[cfg_attr(feature = "zero-copy", derive(ZeroCopySend))]
#[cfg_attr(feature = "zero-copy", type_name("jumble::Aabb"))]
pub struct Aabb {
    pub min: [f32; 3],
    pub max: [f32; 3],
}

impl Aabb {
    pub const fn new(min: [f32; 3], max: [f32; 3]) -> Self {
        Self { min, max }
    }

    /// True when every coordinate is finite and `min < max` on every axis.
    pub fn is_valid(&self) -> bool {
        (0..3).all(|k| {
            self.min[k].is_finite() && self.max[k].is_finite() && self.min[k] < self.max[k]
        })
    }

    #[inline]
    pub fn contains(&self, p: [f32; 3]) -> bool {
        (0..3).all(|k| p[k] >= self.min[k] && p[k] <= self.max[k])
    }

    pub fn size(&self) -> [f32; 3] {
        [
            self.max[0] - self.min[0],
            self.max[1] - self.min[1],
            self.max[2] - self.min[2],
        ]
    }
}

/// Pinhole intrinsics in pixels.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable, Serialize, Deserialize)]
#[cfg_attr(feature = "zero-copy", derive(ZeroCopySend))]
#[cfg_attr(feature = "zero-copy", type_name("jumble::Intrinsics"))]
pub struct Intrinsics {
    pub fx: f32,
    pub fy: f32,
    pub cx: f32,
    pub cy: f32,
}

impl Intrinsics {
    /// Kinect v1 colour/depth camera at 640x480 (fx = fy = 525, principal point at the centre).
    pub const KINECT_V1: Intrinsics = Intrinsics {
        fx: 525.0,
        fy: 525.0,
        cx: 319.5,
        cy: 239.5,
    };

    /// Project a camera-frame point (z forward, x right, y down) to pixel coordinates.
    #[inline]
    pub fn project(&self, p: [f32; 3]) -> Option<(f32, f32)> {
        if p[2] <= 0.0 {
            return None;
        }
        Some((
            self.fx * p[0] / p[2] + self.cx,
            self.fy * p[1] / p[2] + self.cy,
        ))
    }
}

/// A rigid transform `target_from_source` stored as a row-major 3x4 matrix `[R | t]`.
/// Applying it maps a point expressed in the source frame into the target frame.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable, Serialize, Deserialize)]
#[cfg_attr(feature = "zero-copy", derive(ZeroCopySend))]
#[cfg_attr(feature = "zero-copy", type_name("jumble::Pose"))]
pub struct Pose {
    pub m: [f32; 12],
}

impl Pose {
    pub const IDENTITY: Pose = Pose {
        m: [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0],
    };

    pub fn from_rotation_translation(r: [[f32; 3]; 3], t: [f32; 3]) -> Self {
        Pose {
            m: [
                r[0][0], r[0][1], r[0][2], t[0], //
                r[1][0], r[1][1], r[1][2], t[1], //
                r[2][0], r[2][1], r[2][2], t[2],
            ],
        }
    }

    pub fn rotation(&self) -> [[f32; 3]; 3] {
        let m = &self.m;
        [[m[0], m[1], m[2]], [m[4], m[5], m[6]], [m[8], m[9], m[10]]]
    }

    pub fn translation(&self) -> [f32; 3] {
        [self.m[3], self.m[7], self.m[11]]
    }

    #[inline]
    pub fn transform_point(&self, p: [f32; 3]) -> [f32; 3] {
        let m = &self.m;
        [
            m[0] * p[0] + m[1] * p[1] + m[2] * p[2] + m[3],
            m[4] * p[0] + m[5] * p[1] + m[6] * p[2] + m[7],
            m[8] * p[0] + m[9] * p[1] + m[10] * p[2] + m[11],
        ]
    }

    #[inline]
    pub fn transform_vector(&self, v: [f32; 3]) -> [f32; 3] {
        let m = &self.m;
        [
            m[0] * v[0] + m[1] * v[1] + m[2] * v[2],
            m[4] * v[0] + m[5] * v[1] + m[6] * v[2],
            m[8] * v[0] + m[9] * v[1] + m[10] * v[2],
        ]
    }

    /// The inverse transform (`source_from_target`).
    pub fn inverse(&self) -> Pose {
        let r = self.rotation();
        let t = self.translation();
        let rt = [
            [r[0][0], r[1][0], r[2][0]],
            [r[0][1], r[1][1], r[2][1]],
            [r[0][2], r[1][2], r[2][2]],
        ];
        let ti = [
            -(rt[0][0] * t[0] + rt[0][1] * t[1] + rt[0][2] * t[2]),
            -(rt[1][0] * t[0] + rt[1][1] * t[1] + rt[1][2] * t[2]),
            -(rt[2][0] * t[0] + rt[2][1] * t[1] + rt[2][2] * t[2]),
        ];
        Pose::from_rotation_translation(rt, ti)
    }

    /// True when all entries are finite and the rotation is orthonormal with determinant +1
    /// (within `tol`).
    pub fn is_rigid(&self, tol: f32) -> bool {
        if !self.m.iter().all(|v| v.is_finite()) {
            return false;
        }
        let r = self.rotation();
        for i in 0..3 {
            for j in 0..3 {
                let dot: f32 = (0..3).map(|k| r[i][k] * r[j][k]).sum();
                let want = if i == j { 1.0 } else { 0.0 };
                if (dot - want).abs() > tol {
                    return false;
                }
            }
        }
        let det = r[0][0] * (r[1][1] * r[2][2] - r[1][2] * r[2][1])
            - r[0][1] * (r[1][0] * r[2][2] - r[1][2] * r[2][0])
            + r[0][2] * (r[1][0] * r[2][1] - r[1][1] * r[2][0]);
        (det - 1.0).abs() <= tol
    }
}

/// One organized-cloud point: 16 bytes, xyz in the camera frame (metres; NaN = no return) and
/// colour as RGBA.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable)]
#[cfg_attr(feature = "zero-copy", derive(ZeroCopySend))]
#[cfg_attr(feature = "zero-copy", type_name("jumble::PointXYZRGB"))]
pub struct PointXYZRGB {
    pub x: f32,
    pub y: f32,
    pub z: f32,
    pub rgba: [u8; 4],
}

impl PointXYZRGB {
    pub const INVALID: PointXYZRGB = PointXYZRGB {
        x: f32::NAN,
        y: f32::NAN,
        z: f32::NAN,
        rgba: [0, 0, 0, 0],
    };

    #[inline]
    pub fn is_valid(&self) -> bool {
        self.x.is_finite() && self.y.is_finite() && self.z.is_finite() && self.z > 0.0
    }

    #[inline]
    pub fn xyz(&self) -> [f32; 3] {
        [self.x, self.y, self.z]
    }
}

/// Ground-truth instance label of a pixel (simulation and labelled recordings only):
/// 0 = background / table, k >= 1 = object k.
pub type InstanceLabel = u16;
pub const LABEL_BACKGROUND: InstanceLabel = 0;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn point_is_16_bytes() {
        assert_eq!(std::mem::size_of::<PointXYZRGB>(), 16);
    }

    #[test]
    fn pose_inverse_round_trips() {
        let c = 0.3f32.cos();
        let s = 0.3f32.sin();
        let pose = Pose::from_rotation_translation(
            [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]],
            [0.1, -0.2, 0.7],
        );
        assert!(pose.is_rigid(1e-5));
        let p = [0.3, 0.4, 0.5];
        let q = pose.inverse().transform_point(pose.transform_point(p));
        for k in 0..3 {
            assert!((p[k] - q[k]).abs() < 1e-5);
        }
        let mut bad = pose;
        bad.m[0] = 2.0;
        assert!(!bad.is_rigid(1e-3));
    }

    #[test]
    fn aabb_validity() {
        assert!(Aabb::new([0.0; 3], [1.0; 3]).is_valid());
        assert!(!Aabb::new([0.0; 3], [0.0, 1.0, 1.0]).is_valid());
        assert!(!Aabb::new([f32::NAN, 0.0, 0.0], [1.0; 3]).is_valid());
    }
}
