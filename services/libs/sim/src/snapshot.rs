//! Object states (what crosses process boundaries) and the light `WorldSnapshot` rebuilt from
//! them without physics: the sensor process renders a snapshot of states received over IPC,
//! while the arm process owns the physics.

use jumble_types::{InstanceLabel, Location, Pose};
use rapier3d::math::{Pose as Iso, Rotation, Vector};
use serde::{Deserialize, Serialize};

use crate::SimError;
use crate::catalogue::{Catalogue, Colour};
use crate::config::TableConfig;

/// Pose of an object in the world frame: its bounding-box centre and orientation.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObjectPose {
    pub position: [f32; 3],
    /// Unit quaternion, x y z w.
    pub rotation: [f32; 4],
}

impl ObjectPose {
    pub(crate) fn from_iso(iso: &Iso) -> ObjectPose {
        ObjectPose {
            position: iso.translation.to_array(),
            rotation: iso.rotation.to_array(),
        }
    }

    pub(crate) fn to_iso(self) -> Iso {
        Iso::from_parts(
            Vector::from_array(self.position),
            Rotation::from_array(self.rotation),
        )
    }

    /// `world_from_object` as a row-major 3x4 matrix.
    pub fn to_pose(self) -> Pose {
        iso_to_pose(&self.to_iso())
    }
}

pub(crate) fn iso_to_pose(iso: &Iso) -> Pose {
    let m = rapier3d::math::Matrix::from_quat(iso.rotation);
    let t = iso.translation;
    // glam matrices are column-major: row r, column c is m.col(c)[r].
    let r = [
        [m.x_axis.x, m.y_axis.x, m.z_axis.x],
        [m.x_axis.y, m.y_axis.y, m.z_axis.y],
        [m.x_axis.z, m.y_axis.z, m.z_axis.z],
    ];
    Pose::from_rotation_translation(r, t.to_array())
}

/// The state of one object.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObjectState {
    /// Instance label (>= 1; 0 is the table/background).
    pub id: InstanceLabel,
    /// Index into the catalogue.
    pub kind: u32,
    pub pose: ObjectPose,
    pub location: Location,
}

impl ObjectState {
    /// The catalogue's object `name` on the table, lying flat with its bottom at height
    /// `bottom_z` and its footprint centred on `xy`, turned `yaw` radians about the vertical; a
    /// hand-made scene's building block. `None` when the catalogue has no such object.
    pub fn lying(
        catalogue: &Catalogue,
        id: InstanceLabel,
        name: &str,
        xy: [f32; 2],
        bottom_z: f32,
        yaw: f32,
    ) -> Option<ObjectState> {
        let kind = catalogue.find(name)?;
        let half_height = catalogue.get(kind)?.half_extents()[2];
        Some(ObjectState {
            id,
            kind: kind as u32,
            pose: ObjectPose {
                position: [xy[0], xy[1], bottom_z + half_height],
                rotation: Rotation::from_rotation_z(yaw).to_array(),
            },
            location: Location::OnTable,
        })
    }
}

/// A cuboid part placed in the world.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct PlacedPart {
    pub world_from_part: Iso,
    pub half_extents: Vector,
    pub colour: Colour,
}

/// One object of a snapshot.
#[derive(Clone, Debug, PartialEq)]
pub struct SnapshotObject {
    state: ObjectState,
    pub(crate) parts: Vec<PlacedPart>,
}

impl SnapshotObject {
    pub fn id(&self) -> InstanceLabel {
        self.state.id
    }
    pub fn kind(&self) -> u32 {
        self.state.kind
    }
    pub fn location(&self) -> Location {
        self.state.location
    }
    pub fn state(&self) -> ObjectState {
        self.state
    }
    /// Number of cuboid parts.
    pub fn part_count(&self) -> usize {
        self.parts.len()
    }
}

/// Geometry of the world at one instant, without physics: enough to render and to measure
/// occlusion.
#[derive(Clone, Debug, PartialEq)]
pub struct WorldSnapshot {
    pub(crate) objects: Vec<SnapshotObject>,
    pub(crate) table: TableConfig,
}

/// Quaternions received from elsewhere are renormalised when their norm is within this of 1,
/// rejected otherwise (a corrupt or non-rotation payload).
const QUATERNION_NORM_TOLERANCE: f32 = 1e-2;

impl WorldSnapshot {
    /// Rebuild a snapshot from states (untrusted: every field is checked).
    pub fn from_states(
        catalogue: &Catalogue,
        table: &TableConfig,
        states: &[ObjectState],
    ) -> Result<WorldSnapshot, SimError> {
        let mut objects = Vec::with_capacity(states.len());
        for (i, state) in states.iter().enumerate() {
            let bad = |message: String| SimError::InvalidState {
                index: i,
                id: state.id,
                message,
            };
            if state.id == 0 {
                return Err(bad("id 0 is reserved for the background".into()));
            }
            if states[..i].iter().any(|s| s.id == state.id) {
                return Err(bad("duplicate id".into()));
            }
            let kind = catalogue.get(state.kind as usize).ok_or_else(|| {
                bad(format!(
                    "kind {} is not in the catalogue ({} kinds)",
                    state.kind,
                    catalogue.len()
                ))
            })?;
            if !state
                .pose
                .position
                .iter()
                .all(|v| v.is_finite() && v.abs() < 1e3)
            {
                return Err(bad(format!(
                    "position {:?} is not finite or absurdly far",
                    state.pose.position
                )));
            }
            let q = state.pose.rotation;
            let norm = q.iter().map(|v| v * v).sum::<f32>().sqrt();
            if !norm.is_finite() || (norm - 1.0).abs() > QUATERNION_NORM_TOLERANCE {
                return Err(bad(format!(
                    "rotation {q:?} is not a unit quaternion (norm {norm})"
                )));
            }
            let mut state = *state;
            state.pose.rotation = q.map(|v| v / norm);
            let world_from_object = state.pose.to_iso();
            let parts = kind
                .parts
                .iter()
                .map(|p| PlacedPart {
                    world_from_part: world_from_object
                        * Iso::from_translation(Vector::from_array(p.offset)),
                    half_extents: Vector::from_array(p.half_extents),
                    colour: p.colour,
                })
                .collect();
            objects.push(SnapshotObject { state, parts });
        }
        Ok(WorldSnapshot {
            objects,
            table: *table,
        })
    }

    pub fn objects(&self) -> &[SnapshotObject] {
        &self.objects
    }

    pub fn table(&self) -> &TableConfig {
        &self.table
    }

    pub fn states(&self) -> Vec<ObjectState> {
        self.objects.iter().map(|o| o.state).collect()
    }

    pub(crate) fn on_table(&self) -> impl Iterator<Item = &SnapshotObject> {
        self.objects
            .iter()
            .filter(|o| o.state.location == Location::OnTable)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state(id: u16, kind: u32) -> ObjectState {
        ObjectState {
            id,
            kind,
            pose: ObjectPose {
                position: [0.0, 0.0, 0.01],
                rotation: [0.0, 0.0, 0.0, 1.0],
            },
            location: Location::OnTable,
        }
    }

    #[test]
    fn bad_states_are_rejected_with_their_index() {
        let cat = Catalogue::embedded().unwrap();
        let table = TableConfig::default();
        assert!(WorldSnapshot::from_states(&cat, &table, &[state(1, 0), state(2, 1)]).is_ok());
        let err = WorldSnapshot::from_states(&cat, &table, &[state(1, 0), state(1, 1)])
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("duplicate") && err.contains("index 1"),
            "{err}"
        );
        assert!(WorldSnapshot::from_states(&cat, &table, &[state(0, 0)]).is_err());
        assert!(WorldSnapshot::from_states(&cat, &table, &[state(1, 10_000)]).is_err());
        let mut s = state(1, 0);
        s.pose.rotation = [0.0, 0.0, 0.0, 2.0];
        assert!(WorldSnapshot::from_states(&cat, &table, &[s]).is_err());
        s.pose.rotation = [f32::NAN, 0.0, 0.0, 1.0];
        assert!(WorldSnapshot::from_states(&cat, &table, &[s]).is_err());
        let mut s = state(1, 0);
        s.pose.position[2] = f32::INFINITY;
        assert!(WorldSnapshot::from_states(&cat, &table, &[s]).is_err());
    }

    #[test]
    fn pose_conversion_matches_the_quaternion() {
        let q = Rotation::from_rotation_z(0.5) * Rotation::from_rotation_x(0.3);
        let pose = ObjectPose {
            position: [0.1, 0.2, 0.3],
            rotation: q.to_array(),
        };
        let m = pose.to_pose();
        assert!(m.is_rigid(1e-5));
        let p = Vector::new(0.01, -0.02, 0.03);
        let want = pose.to_iso().transform_point(p);
        let got = m.transform_point(p.to_array());
        for k in 0..3 {
            assert!((want[k] - got[k]).abs() < 1e-6);
        }
    }
}
