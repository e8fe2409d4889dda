//! The simulated arm: top-down parallel-jaw grasps acting on the physics world.
//!
//! This module owns the grasp command, its outcome and the arm model; it acts on the [`World`]
//! through the world's own operations (snapshot, camera, moving an object off the table), so
//! it depends on the world and the world knows nothing of it.
//!
//! Model: two finger boxes descend vertically on either side of the grasp
//! centre, `opening / 2 + thickness / 2` away along the closing direction, from above the
//! workspace down to `grasp_z` (the fingertip height). Any object in their way down blocks the
//! grasp. At `grasp_z` each finger is shape-cast towards the other; the first surfaces they
//! touch are what they clamp. Exactly one object clamped on both sides (which implies it fits
//! inside the opening) is lifted; success is then drawn with the occlusion-dependent probability
//! of `SuccessModel`. On success the object leaves the table for its destination and the rest of
//! the pile settles; a failed or rejected grasp moves nothing (the paper's assumption).

use jumble_types::{Destination, GraspStatus, InstanceLabel};
use parry3d::query::details::intersection_test_cuboid_cuboid;
use parry3d::query::{ShapeCastOptions, cast_shapes};
use parry3d::shape::Cuboid;
use rand::Rng;
use rapier3d::math::{Pose as Iso, Rotation, Vector};
use serde::{Deserialize, Serialize};

use crate::config::ArmConfig;
use crate::snapshot::WorldSnapshot;
use crate::world::World;
use jumble_types::Location;

/// A top-down grasp command.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct GraspRequest {
    /// Grasp centre in the world frame: x and y place the vertical grasp axis; z must be finite
    /// but the fingertip height is `grasp_z`.
    pub centre: [f32; 3],
    /// Closing direction (cos yaw, sin yaw, 0) in the world frame (radians).
    pub yaw: f32,
    /// Distance between the fingers' inner faces before closing (metres).
    pub opening: f32,
    /// Fingertip height when closing (world z, metres).
    pub grasp_z: f32,
    pub destination: Destination,
}

/// Why a grasp was refused before anything moved.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GraspRejection {
    /// A field is NaN or infinite.
    NotFinite,
    /// The grasp axis is outside the workspace footprint.
    OutsideWorkspace,
    /// `grasp_z` is below the table or above the workspace.
    HeightOutOfRange,
    /// Opening not positive, or wider than the gripper opens.
    OpeningOutOfRange { opening: f32, max_opening: f32 },
}

/// Why an executed grasp moved nothing.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GraspFailure {
    /// A finger hit this object on its way down.
    Blocked { object: InstanceLabel },
    /// The fingers closed on nothing.
    Empty,
    /// Only one finger touched this object: pushed, not clamped.
    NotClamped { object: InstanceLabel },
    /// The fingers closed on two different objects.
    TwoObjects {
        first: InstanceLabel,
        second: InstanceLabel,
    },
    /// The object between the fingers is thinner than the gripper can hold.
    TooThin { object: InstanceLabel },
    /// Clamped, but the object slipped (the success draw failed).
    Slipped { object: InstanceLabel },
}

/// What the simulated arm did with a grasp: lifted the object, tried and failed (why), or
/// refused the command before moving (why). [`GraspEffect::status`] is its wire status.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GraspEffect {
    Lifted,
    Failed(GraspFailure),
    Refused(GraspRejection),
}

impl GraspEffect {
    pub fn status(self) -> GraspStatus {
        match self {
            GraspEffect::Lifted => GraspStatus::Success,
            GraspEffect::Failed(_) => GraspStatus::Failure,
            GraspEffect::Refused(_) => GraspStatus::Rejected,
        }
    }
}

#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct GraspResult {
    pub effect: GraspEffect,
    /// The object that left the table (only on success).
    pub moved_object: Option<InstanceLabel>,
    /// Distance between the fingers' inner faces after closing (0 when they closed on nothing
    /// or never closed).
    pub closing_width: f32,
    /// Success probability used for the draw (0 when it was not reached).
    pub success_probability: f32,
    /// Physics steps the pile took to settle after the object was removed.
    pub settle_steps: u32,
}

impl GraspResult {
    fn unmoved(effect: GraspEffect, closing_width: f32, success_probability: f32) -> GraspResult {
        GraspResult {
            effect,
            moved_object: None,
            closing_width,
            success_probability,
            settle_steps: 0,
        }
    }

    pub fn is_success(&self) -> bool {
        self.effect == GraspEffect::Lifted
    }
}

/// Height above the workspace top from which the fingertips start their descent.
const APPROACH_CLEARANCE: f32 = 0.05;

/// The two fingers of one grasp, placed around the grasp axis in the world frame.
struct Fingers {
    rotation: Rotation,
    /// Unit closing direction (cos yaw, sin yaw, 0).
    closing: Vector,
    /// One finger box (half extents along closing, across, up).
    finger: Cuboid,
    /// The box a finger sweeps from the approach height down to `grasp_z`.
    sweep: Cuboid,
    /// For each finger: which side of the axis it is on (+1 or -1) and its xy position (z is
    /// `grasp_z`).
    sides: [(f32, Vector); 2],
    grasp_z: f32,
    opening: f32,
}

impl Fingers {
    fn new(request: &GraspRequest, arm: &ArmConfig, workspace_top: f32) -> Fingers {
        let rotation = Rotation::from_rotation_z(request.yaw);
        let closing = rotation * Vector::X;
        let centre = Vector::new(request.centre[0], request.centre[1], request.grasp_z);
        let finger_offset = 0.5 * request.opening + 0.5 * arm.finger_thickness;
        let finger = Cuboid::new(Vector::new(
            0.5 * arm.finger_thickness,
            0.5 * arm.finger_width,
            0.5 * arm.finger_length,
        ));
        let top = workspace_top + APPROACH_CLEARANCE + arm.finger_length;
        let sweep_half_z = 0.5 * (top - request.grasp_z);
        let sweep = Cuboid::new(Vector::new(
            finger.half_extents.x,
            finger.half_extents.y,
            sweep_half_z,
        ));
        let sides = [1.0f32, -1.0].map(|side| (side, centre + side * finger_offset * closing));
        Fingers {
            rotation,
            closing,
            finger,
            sweep,
            sides,
            grasp_z: request.grasp_z,
            opening: request.opening,
        }
    }

    /// The first object (in snapshot order) a finger hits on its way down, if any.
    fn blocker(&self, snapshot: &WorldSnapshot) -> Option<InstanceLabel> {
        let sweep_half_z = self.sweep.half_extents.z;
        for (_, xy) in self.sides {
            let sweep_pose = Iso::from_parts(
                Vector::new(xy.x, xy.y, self.grasp_z + sweep_half_z),
                self.rotation,
            );
            for object in snapshot.on_table() {
                for part in &object.parts {
                    let pos12 = sweep_pose.inv_mul(&part.world_from_part);
                    if intersection_test_cuboid_cuboid(
                        &pos12,
                        &self.sweep,
                        &Cuboid::new(part.half_extents),
                    ) {
                        return Some(object.id());
                    }
                }
            }
        }
        None
    }

    /// Close: each finger moves towards the other until it touches something; per finger the
    /// distance it travelled and the object it touched.
    fn close(&self, snapshot: &WorldSnapshot) -> [Option<(f32, InstanceLabel)>; 2] {
        let mut contacts: [Option<(f32, InstanceLabel)>; 2] = [None, None];
        for (slot, (side, xy)) in self.sides.into_iter().enumerate() {
            let finger_pose = Iso::from_parts(
                Vector::new(xy.x, xy.y, self.grasp_z + self.finger.half_extents.z),
                self.rotation,
            );
            let velocity = -side * self.closing;
            let options = ShapeCastOptions::with_max_time_of_impact(self.opening);
            for object in snapshot.on_table() {
                for part in &object.parts {
                    let hit = cast_shapes(
                        &finger_pose,
                        velocity,
                        &self.finger,
                        &part.world_from_part,
                        Vector::ZERO,
                        &Cuboid::new(part.half_extents),
                        options,
                    );
                    if let Ok(Some(hit)) = hit
                        && contacts[slot].is_none_or(|(toi, _)| hit.time_of_impact < toi)
                    {
                        contacts[slot] = Some((hit.time_of_impact, object.id()));
                    }
                }
            }
        }
        contacts
    }

    /// What the closed fingers hold: one object clamped from both sides and the width left
    /// between the fingers, or why nothing is held (with the closing width to report).
    fn clamped(
        &self,
        contacts: [Option<(f32, InstanceLabel)>; 2],
    ) -> Result<(InstanceLabel, f32), (GraspFailure, f32)> {
        match contacts {
            [None, None] => Err((GraspFailure::Empty, 0.0)),
            [Some((ta, a)), Some((tb, b))] if a == b => Ok((a, (self.opening - ta - tb).max(0.0))),
            [Some((ta, a)), Some((tb, b))] => Err((
                GraspFailure::TwoObjects {
                    first: a.min(b),
                    second: a.max(b),
                },
                (self.opening - ta - tb).max(0.0),
            )),
            // Both fingers sweep the same prism, so one-sided contact only happens at the
            // numerical edge of a contact: the object is pushed, not clamped.
            [Some((_, a)), None] | [None, Some((_, a))] => {
                Err((GraspFailure::NotClamped { object: a }, 0.0))
            }
        }
    }
}

impl World {
    /// Execute a grasp. Rejected or failed grasps leave the world exactly as it was.
    pub fn execute_grasp<R: Rng + ?Sized>(
        &mut self,
        request: &GraspRequest,
        rng: &mut R,
    ) -> GraspResult {
        if let Err(rejection) = self.check_grasp(request) {
            return GraspResult::unmoved(GraspEffect::Refused(rejection), 0.0, 0.0);
        }
        let arm = self.config().arm;
        let snapshot = self.snapshot();
        let fingers = Fingers::new(request, &arm, self.config().workspace.max[2]);
        if let Some(object) = fingers.blocker(&snapshot) {
            let failure = GraspFailure::Blocked { object };
            return GraspResult::unmoved(GraspEffect::Failed(failure), request.opening, 0.0);
        }
        let (object, closing_width) = match fingers.clamped(fingers.close(&snapshot)) {
            Ok(held) => held,
            Err((failure, width)) => {
                return GraspResult::unmoved(GraspEffect::Failed(failure), width, 0.0);
            }
        };
        if closing_width < arm.min_closing_width {
            return GraspResult::unmoved(
                GraspEffect::Failed(GraspFailure::TooThin { object }),
                closing_width,
                0.0,
            );
        }

        let occlusion = self
            .camera()
            .occlusion(&snapshot)
            .iter()
            .find(|v| v.id == object)
            .map_or(1.0, |v| v.occlusion());
        let probability = self.config().success.probability(occlusion);
        // `random::<f32>()` is in [0, 1): probability 1 always succeeds, 0 never does.
        if rng.random::<f32>() >= probability {
            return GraspResult::unmoved(
                GraspEffect::Failed(GraspFailure::Slipped { object }),
                closing_width,
                probability,
            );
        }

        let destination = Location::from(request.destination);
        let Some(settle) = self.move_off_table(object, destination, arm.max_settle_steps) else {
            // The snapshot came from these objects, so this cannot happen; fail safe.
            return GraspResult::unmoved(
                GraspEffect::Failed(GraspFailure::Empty),
                closing_width,
                probability,
            );
        };
        GraspResult {
            effect: GraspEffect::Lifted,
            moved_object: Some(object),
            closing_width,
            success_probability: probability,
            settle_steps: settle.steps,
        }
    }

    fn check_grasp(&self, request: &GraspRequest) -> Result<(), GraspRejection> {
        let finite = request.centre.iter().all(|v| v.is_finite())
            && request.yaw.is_finite()
            && request.opening.is_finite()
            && request.grasp_z.is_finite();
        if !finite {
            return Err(GraspRejection::NotFinite);
        }
        let ws = &self.config().workspace;
        let [x, y, _] = request.centre;
        if x < ws.min[0] || x > ws.max[0] || y < ws.min[1] || y > ws.max[1] {
            return Err(GraspRejection::OutsideWorkspace);
        }
        if request.grasp_z < ws.min[2] || request.grasp_z > ws.max[2] {
            return Err(GraspRejection::HeightOutOfRange);
        }
        let max_opening = self.config().arm.max_opening;
        if request.opening <= 0.0 || request.opening > max_opening {
            return Err(GraspRejection::OpeningOutOfRange {
                opening: request.opening,
                max_opening,
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::catalogue::Catalogue;
    use crate::config::SimConfig;
    use crate::snapshot::{ObjectPose, ObjectState};
    use jumble_types::Task;
    use rand::SeedableRng;
    use rand_xoshiro::Xoshiro256PlusPlus;
    use std::f32::consts::FRAC_PI_2;

    fn certain_config() -> SimConfig {
        let mut config = SimConfig::default();
        config.success.unoccluded = 1.0;
        config.success.fully_occluded = 1.0;
        config
    }

    /// A world of `states` and the generator its grasps draw from.
    struct Trial {
        world: World,
        rng: Xoshiro256PlusPlus,
    }

    impl Trial {
        fn new(config: &SimConfig, cat: &Catalogue, task: Task, states: &[ObjectState]) -> Trial {
            Trial {
                world: World::from_states(config, cat, task, states).unwrap(),
                rng: Xoshiro256PlusPlus::seed_from_u64(1),
            }
        }

        /// Every clean grasp holds.
        fn certain(cat: &Catalogue, task: Task, states: &[ObjectState]) -> Trial {
            Trial::new(&certain_config(), cat, task, states)
        }

        fn grasp(&mut self, request: GraspRequest) -> GraspResult {
            self.world.execute_grasp(&request, &mut self.rng)
        }

        /// Grasps, checks the effect, and gives the result for further checks.
        fn expect(&mut self, request: GraspRequest, effect: GraspEffect) -> GraspResult {
            let result = self.grasp(request);
            assert_eq!(result.effect, effect, "{result:?}");
            result
        }
    }

    fn lying(cat: &Catalogue, id: u16, name: &str, position: [f32; 2], yaw: f32) -> ObjectState {
        let kind = cat.find(name).unwrap();
        let hz = cat.get(kind).unwrap().half_extents()[2];
        ObjectState {
            id,
            kind: kind as u32,
            pose: ObjectPose {
                position: [position[0], position[1], hz],
                rotation: Rotation::from_rotation_z(yaw).to_array(),
            },
            location: Location::OnTable,
        }
    }

    fn request(centre: [f32; 2], yaw: f32, opening: f32, grasp_z: f32) -> GraspRequest {
        GraspRequest {
            centre: [centre[0], centre[1], 0.01],
            yaw,
            opening,
            grasp_z,
            destination: Destination::Away,
        }
    }

    #[test]
    fn a_lone_duplo_2x4_is_grasped_across_its_narrow_side() {
        let cat = Catalogue::embedded().unwrap();
        let states = [lying(&cat, 1, "duplo_2x4/red", [0.02, -0.01], 0.0)];
        let mut trial = Trial::certain(&cat, Task::Clearing, &states);
        // The brick's long axis is x: close along y (yaw 90 degrees) across its 32 mm.
        let across = request([0.02, -0.01], FRAC_PI_2, 0.04, 0.005);
        let result = trial.expect(across, GraspEffect::Lifted);
        assert_eq!(result.moved_object, Some(1));
        assert!(
            (result.closing_width - 0.032).abs() < 5e-4,
            "closing width {}",
            result.closing_width
        );
        assert_eq!(trial.world.object_states()[0].location, Location::Away);
        assert_eq!(trial.world.objects_on_table(), 0);
    }

    #[test]
    fn the_long_side_does_not_fit() {
        let cat = Catalogue::embedded().unwrap();
        let states = [lying(&cat, 1, "duplo_2x4/red", [0.0, 0.0], 0.0)];
        let mut trial = Trial::certain(&cat, Task::Clearing, &states);
        // Across the 64 mm side with the widest opening: the fingers land on the brick.
        let blocked = GraspEffect::Failed(GraspFailure::Blocked { object: 1 });
        trial.expect(request([0.0, 0.0], 0.0, 0.04, 0.005), blocked);
        // Asking for a 70 mm opening is refused.
        let result = trial.grasp(request([0.0, 0.0], 0.0, 0.07, 0.005));
        assert!(
            matches!(
                result.effect,
                GraspEffect::Refused(GraspRejection::OpeningOutOfRange { .. })
            ),
            "{result:?}"
        );
        assert_eq!(
            trial.world.object_states(),
            states.to_vec(),
            "nothing moved"
        );
    }

    #[test]
    fn bad_requests_are_rejected_and_move_nothing() {
        let cat = Catalogue::embedded().unwrap();
        let states = [lying(&cat, 1, "duplo_2x2/blue", [0.0, 0.0], 0.0)];
        let mut trial = Trial::certain(&cat, Task::Clearing, &states);
        let cases = [
            (
                request([0.5, 0.0], 0.0, 0.04, 0.005),
                GraspRejection::OutsideWorkspace,
            ),
            (
                request([f32::NAN, 0.0], 0.0, 0.04, 0.005),
                GraspRejection::NotFinite,
            ),
            (
                request([0.0, 0.0], f32::INFINITY, 0.04, 0.005),
                GraspRejection::NotFinite,
            ),
            (
                request([0.0, 0.0], 0.0, 0.04, -0.01),
                GraspRejection::HeightOutOfRange,
            ),
            (
                request([0.0, 0.0], 0.0, 0.0, 0.005),
                GraspRejection::OpeningOutOfRange {
                    opening: 0.0,
                    max_opening: 0.04,
                },
            ),
        ];
        for (req, want) in cases {
            let result = trial.expect(req, GraspEffect::Refused(want));
            assert_eq!(result.moved_object, None);
        }
        assert_eq!(trial.world.object_states(), states.to_vec());
    }

    #[test]
    fn a_finger_landing_on_a_neighbour_is_blocked() {
        let cat = Catalogue::embedded().unwrap();
        // A 2x2 brick with a second one right next to it along the closing direction: the
        // finger on that side comes down on the neighbour.
        let states = [
            lying(&cat, 1, "duplo_2x2/blue", [0.0, 0.0], 0.0),
            lying(&cat, 2, "duplo_2x2/yellow", [0.04, 0.0], 0.0),
        ];
        let mut trial = Trial::certain(&cat, Task::Clearing, &states);
        let blocked = GraspEffect::Failed(GraspFailure::Blocked { object: 2 });
        trial.expect(request([0.0, 0.0], 0.0, 0.038, 0.005), blocked);
        // Closing along y instead is free on both sides.
        let along_y = request([0.0, 0.0], FRAC_PI_2, 0.038, 0.005);
        let result = trial.expect(along_y, GraspEffect::Lifted);
        assert_eq!(result.moved_object, Some(1));
    }

    #[test]
    fn empty_two_objects_and_slipping_move_nothing() {
        let cat = Catalogue::embedded().unwrap();
        let states = [
            lying(&cat, 1, "lego_2x2/red", [-0.009, 0.0], 0.0),
            lying(&cat, 2, "lego_2x2/blue", [0.009, 0.0], 0.0),
            lying(&cat, 3, "duplo_2x2/green", [0.1, 0.0], 0.0),
        ];
        let mut config = certain_config();
        let mut trial = Trial::new(&config, &cat, Task::Clearing, &states);
        let empty = GraspEffect::Failed(GraspFailure::Empty);
        trial.expect(request([-0.1, 0.05], 0.0, 0.04, 0.002), empty);
        // Two Lego 2x2 side by side (34 mm together) between the fingers.
        let two = GraspEffect::Failed(GraspFailure::TwoObjects {
            first: 1,
            second: 2,
        });
        let result = trial.expect(request([0.0, 0.0], 0.0, 0.04, 0.002), two);
        assert!(
            (result.closing_width - 0.034).abs() < 5e-4,
            "{}",
            result.closing_width
        );
        assert_eq!(trial.world.object_states(), states.to_vec());
        // With success probability 0 a clean grasp slips (the generator goes on).
        config.success.unoccluded = 0.0;
        config.success.fully_occluded = 0.0;
        trial.world = World::from_states(&config, &cat, Task::Clearing, &states).unwrap();
        let slipped = GraspEffect::Failed(GraspFailure::Slipped { object: 3 });
        trial.expect(request([0.1, 0.0], 0.0, 0.04, 0.005), slipped);
        assert_eq!(trial.world.object_states(), states.to_vec());
    }

    #[test]
    fn the_fused_square_fits_no_way() {
        let cat = Catalogue::embedded().unwrap();
        let name = "red_blue_duplo_2x4_square";
        let states = [lying(&cat, 1, name, [0.0, 0.0], 0.3)];
        let mut trial = Trial::certain(&cat, Task::Search, &states);
        for step in 0..12 {
            let yaw = step as f32 * std::f32::consts::PI / 12.0;
            let result = trial.grasp(request([0.0, 0.0], yaw, 0.04, 0.005));
            assert!(!result.is_success(), "yaw {yaw}: {result:?}");
        }
    }

    #[test]
    fn a_successful_grasp_lets_the_pile_settle() {
        let cat = Catalogue::embedded().unwrap();
        let base = lying(&cat, 1, "duplo_2x2/blue", [0.0, 0.0], 0.0);
        // A Lego 2x4 lying on a Duplo 2x2, its long side along y.
        let mut top = lying(&cat, 2, "lego_2x4/white", [0.0, 0.0], FRAC_PI_2);
        top.pose.position[2] = 0.0192 + 0.0048;
        let mut trial = Trial::certain(&cat, Task::Clearing, &[base, top]);
        trial.world.settle(500);
        // Grasp the base below the overhanging brick: close along x at 5 mm height.
        let result = trial.expect(request([0.0, 0.0], 0.0, 0.04, 0.005), GraspEffect::Lifted);
        assert_eq!(result.moved_object, Some(1));
        assert!(result.settle_steps > 0);
        let z = trial.world.object_states()[1].pose.position[2];
        assert!(z < 0.01, "the top brick fell to the table, z = {z}");
    }
}
