//! Synthetic box-shaped objects as point clouds, for tests and benchmarks of grasp synthesis
//! here and in the crates that use it (planner, sampler).

use serde::{Deserialize, Serialize};

/// A box resting on the table (like the paper's toy bricks), yawed about z.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SyntheticBox {
    /// x, y of the centre of the footprint.
    pub centre: [f32; 2],
    /// Height of the bottom face.
    pub bottom_z: f32,
    /// Angle of the long (local x) axis from world x.
    pub yaw: f32,
    /// Extent along local x, local y and z.
    pub size: [f32; 3],
}

impl SyntheticBox {
    /// Points on the top face and the four side faces on a grid of the given spacing, as a
    /// depth camera above the table would see (the bottom face is hidden). Side points project
    /// onto the outline in the wrist plane, so the projected density is deliberately uneven.
    pub fn sample(&self, spacing: f32) -> Vec<[f32; 3]> {
        let mut points = Vec::new();
        if !(spacing.is_finite() && spacing > 0.0) {
            return points;
        }
        let [length, width, height] = self.size;
        let steps = |extent: f32| ((extent / spacing).round() as usize).max(1);
        let (nx, ny, nz) = (steps(length), steps(width), steps(height));
        let (cos, sin) = (self.yaw.cos(), self.yaw.sin());
        let mut push = |u: f32, v: f32, z: f32| {
            points.push([
                self.centre[0] + cos * u - sin * v,
                self.centre[1] + sin * u + cos * v,
                self.bottom_z + z,
            ]);
        };
        for i in 0..=nx {
            for j in 0..=ny {
                let u = -length / 2.0 + length * i as f32 / nx as f32;
                let v = -width / 2.0 + width * j as f32 / ny as f32;
                push(u, v, height);
            }
        }
        for k in 0..nz {
            let z = height * k as f32 / nz as f32;
            for i in 0..=nx {
                let u = -length / 2.0 + length * i as f32 / nx as f32;
                push(u, -width / 2.0, z);
                push(u, width / 2.0, z);
            }
            for j in 1..ny {
                let v = -width / 2.0 + width * j as f32 / ny as f32;
                push(-length / 2.0, v, z);
                push(length / 2.0, v, z);
            }
        }
        points
    }

    /// Top face height.
    pub fn top_z(&self) -> f32 {
        self.bottom_z + self.size[2]
    }
}
