//! The simulated arm: top-down parallel-jaw grasps acting on the physics world.
//!
//! This module owns the grasp command, its outcome and the arm model; it acts on the [`World`]
//! through the world's own operations (snapshot, camera, moving an object off the table), so
//! it depends on the world and the world knows nothing of it.
//!
//! Model: two thin finger plates descend vertically on either side of the grasp centre,
//! `opening / 2 + thickness / 2` away along the closing direction, from above the workspace down
//! to `grasp_z` (the fingertip height), as a real parallel gripper's do. A fingertip is a flat
//! end surrounded by a bevel (`ArmConfig::tip_bevel`): an object that reaches under the flat end
//! stops the finger (the grasp is blocked); a light one (`max_push_mass`) that only reaches under
//! the bevel slides off its slope and is pushed aside, horizontally, just far enough to clear the
//! finger, if it can slide there without running into another object; the pile then settles and
//! the descent goes on. At `grasp_z` each finger is shape-cast towards the other; the first
//! surfaces they touch are what they clamp. Exactly one object clamped on both sides (which
//! implies it fits inside the opening) is lifted; success is then drawn with the
//! occlusion-dependent probability of `SuccessModel`. On success the object leaves the table for
//! its destination and the rest of the pile settles. A grasp that fails moves nothing but what
//! the fingers pushed aside on their way down.
//!
//! [`World::liftable_objects`] asks the same arm, without changing the world, which objects on
//! the table some top-down grasp could lift: the ground truth of "could the arm still move
//! something?".

use jumble_types::{Destination, GraspStatus, InstanceLabel};
use parry3d::query::details::intersection_test_cuboid_cuboid;
use parry3d::query::{ShapeCastOptions, cast_shapes};
use parry3d::shape::Cuboid;
use rand::Rng;
use rapier3d::math::{Pose as Iso, Rotation, Vector};
use serde::{Deserialize, Serialize};

use crate::config::ArmConfig;
use crate::snapshot::{SnapshotObject, WorldSnapshot};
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
    /// The object is wider along the closing direction than the fingers opened (the model
    /// world's arm; the physics arm finds this as a finger landing on the object).
    DoesNotFit { object: InstanceLabel },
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
    /// Physics steps the pile took to settle after the fingers pushed objects aside and after
    /// the object was removed.
    pub settle_steps: u32,
    /// Objects the fingers pushed aside on their way down (they stay on the table).
    pub pushed: u32,
}

impl GraspResult {
    /// A result that moved nothing.
    pub fn unmoved(
        effect: GraspEffect,
        closing_width: f32,
        success_probability: f32,
    ) -> GraspResult {
        GraspResult {
            effect,
            moved_object: None,
            closing_width,
            success_probability,
            settle_steps: 0,
            pushed: 0,
        }
    }

    pub fn is_success(&self) -> bool {
        self.effect == GraspEffect::Lifted
    }
}

/// Height above the workspace top from which the fingertips start their descent.
const APPROACH_CLEARANCE: f32 = 0.05;
/// How much farther than just clear of the finger a pushed object slides.
const PUSH_CLEARANCE: f32 = 0.0005;
/// Parts closer than this to touching do not count as running into each other when a pushed
/// object slides (resting contacts and the pile's settling tolerance).
const CONTACT_TOLERANCE: f32 = 0.001;
/// Farther than any overlap of a part with a finger: where the shape cast that measures how far
/// a part must slide to clear a finger starts.
const ESCAPE_REACH: f32 = 0.2;
/// The opening margin of the ground-truth probe grasps over the object's width (control's
/// default `opening_margin`).
const PROBE_MARGIN: f32 = 0.006;
/// How far below an object's top the probe grasps close (the planner's `grasp_depth`), and the
/// lowest fingertip height above the table they use (its `table_clearance`).
const PROBE_DEPTH: f32 = 0.007;
const PROBE_TABLE_CLEARANCE: f32 = 0.003;
/// Closing directions the probe grasps try besides the object's own axes.
const PROBE_YAWS: usize = 12;

/// What the fingers meet on their way down to `grasp_z`.
#[derive(Debug, PartialEq)]
enum Descent {
    /// Nothing in the way.
    Clear,
    /// Objects the fingers' bevels push aside, each with its horizontal shift.
    Pushes(Vec<(InstanceLabel, Vector)>),
    /// This object stops a finger.
    Blocked(InstanceLabel),
}

/// The two fingers of one grasp, placed around the grasp axis in the world frame.
struct Fingers {
    rotation: Rotation,
    /// Unit closing direction (cos yaw, sin yaw, 0).
    closing: Vector,
    /// One finger box (half extents along closing, across, up).
    finger: Cuboid,
    /// The box a finger sweeps from the approach height down to `grasp_z`.
    sweep: Cuboid,
    /// The sweep of the fingertip's flat end: the sweep without the bevel around it.
    core: Cuboid,
    /// For each finger: which side of the axis it is on (+1 or -1) and its xy position (z is
    /// `grasp_z`).
    sides: [(f32, Vector); 2],
    grasp_z: f32,
    opening: f32,
}

/// Whether two cuboids at their poses overlap.
fn overlap(pose_a: &Iso, a: &Cuboid, pose_b: &Iso, b: &Cuboid) -> bool {
    intersection_test_cuboid_cuboid(&pose_a.inv_mul(pose_b), a, b)
}

/// `part` shrunk by `by` on every side (never below zero).
fn shrunk(part: &Cuboid, by: f32) -> Cuboid {
    Cuboid::new((part.half_extents - Vector::splat(by)).max(Vector::ZERO))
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
        let core = Cuboid::new(Vector::new(
            (finger.half_extents.x - arm.tip_bevel).max(0.0),
            (finger.half_extents.y - arm.tip_bevel).max(0.0),
            sweep_half_z,
        ));
        let sides = [1.0f32, -1.0].map(|side| (side, centre + side * finger_offset * closing));
        Fingers {
            rotation,
            closing,
            finger,
            sweep,
            core,
            sides,
            grasp_z: request.grasp_z,
            opening: request.opening,
        }
    }

    fn sweep_poses(&self) -> [Iso; 2] {
        let half_z = self.sweep.half_extents.z;
        self.sides.map(|(_, xy)| {
            Iso::from_parts(
                Vector::new(xy.x, xy.y, self.grasp_z + half_z),
                self.rotation,
            )
        })
    }

    /// The first object (in snapshot order) a finger hits on its way down, if any.
    fn blocker(&self, snapshot: &WorldSnapshot) -> Option<InstanceLabel> {
        for pose in self.sweep_poses() {
            for object in snapshot.on_table() {
                let hit = object.parts.iter().any(|part| {
                    overlap(
                        &pose,
                        &self.sweep,
                        &part.world_from_part,
                        &Cuboid::new(part.half_extents),
                    )
                });
                if hit {
                    return Some(object.id());
                }
            }
        }
        None
    }

    /// The fingers' way down: clear, blocked by an object under a flat fingertip (or one that
    /// cannot be pushed), or the objects the bevels push aside. `pushable` says whether an
    /// object is light enough to push.
    fn descend(
        &self,
        snapshot: &WorldSnapshot,
        pushable: impl Fn(&SnapshotObject) -> bool,
    ) -> Descent {
        let mut pushes: Vec<(InstanceLabel, Vector)> = Vec::new();
        for pose in self.sweep_poses() {
            for object in snapshot.on_table() {
                let hit: Vec<(Iso, Cuboid)> = object
                    .parts
                    .iter()
                    .map(|p| (p.world_from_part, Cuboid::new(p.half_extents)))
                    .filter(|(part_pose, part)| overlap(&pose, &self.sweep, part_pose, part))
                    .collect();
                if hit.is_empty() {
                    continue;
                }
                let under_flat_end = hit
                    .iter()
                    .any(|(part_pose, part)| overlap(&pose, &self.core, part_pose, part));
                // An object under both fingers would be pushed two ways at once: it is squeezed
                // between them and holds them up.
                let twice = pushes.iter().any(|(id, _)| *id == object.id());
                if under_flat_end || twice || !pushable(object) {
                    return Descent::Blocked(object.id());
                }
                pushes.push((object.id(), self.push_out(&pose, &hit)));
            }
        }
        if pushes.is_empty() {
            return Descent::Clear;
        }
        for (id, shift) in &pushes {
            let Some(object) = snapshot.on_table().find(|o| o.id() == *id) else {
                continue;
            };
            if self.stays_in_the_way(object, *shift) || runs_into_another(snapshot, object, *shift)
            {
                return Descent::Blocked(*id);
            }
        }
        Descent::Pushes(pushes)
    }

    /// The shortest horizontal slide, across a face of the finger, that takes every `hit` part
    /// clear of the finger's sweep at `pose`.
    fn push_out(&self, pose: &Iso, hit: &[(Iso, Cuboid)]) -> Vector {
        let across = self.rotation * Vector::Y;
        let directions = [self.closing, -self.closing, across, -across];
        let mut best = (f32::INFINITY, self.closing);
        for direction in directions {
            let needed = hit
                .iter()
                .map(|(part_pose, part)| self.escape(pose, part_pose, part, direction))
                .fold(0.0f32, f32::max);
            if needed < best.0 {
                best = (needed, direction);
            }
        }
        best.1 * (best.0 + PUSH_CLEARANCE)
    }

    /// How far `part` must slide along `direction` to clear the finger's sweep at `pose`: cast
    /// it back from far along `direction` until it touches the sweep.
    fn escape(&self, pose: &Iso, part_pose: &Iso, part: &Cuboid, direction: Vector) -> f32 {
        let start = Iso::from_parts(
            part_pose.translation + ESCAPE_REACH * direction,
            part_pose.rotation,
        );
        let options = ShapeCastOptions::with_max_time_of_impact(ESCAPE_REACH);
        match cast_shapes(
            &start,
            -direction,
            part,
            pose,
            Vector::ZERO,
            &self.sweep,
            options,
        ) {
            Ok(Some(hit)) => ESCAPE_REACH - hit.time_of_impact,
            // It touches the sweep where it stands, so the cast always hits; if it did not, the
            // part is as good as clear.
            _ => 0.0,
        }
    }

    /// Whether `object` slid by `shift` is still in either finger's way.
    fn stays_in_the_way(&self, object: &SnapshotObject, shift: Vector) -> bool {
        self.sweep_poses().iter().any(|pose| {
            object.parts.iter().any(|p| {
                let moved = Iso::from_parts(
                    p.world_from_part.translation + shift,
                    p.world_from_part.rotation,
                );
                overlap(pose, &self.sweep, &moved, &Cuboid::new(p.half_extents))
            })
        })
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

    /// What closing on `snapshot` holds, with the arm's thinnest hold applied.
    fn hold(
        &self,
        snapshot: &WorldSnapshot,
        min_closing_width: f32,
    ) -> Result<(InstanceLabel, f32), (GraspFailure, f32)> {
        let (object, width) = self.clamped(self.close(snapshot))?;
        if width < min_closing_width {
            return Err((GraspFailure::TooThin { object }, width));
        }
        Ok((object, width))
    }
}

/// Whether `object` slid by `shift` would run into an object it does not already touch: then it
/// is wedged and cannot slide.
fn runs_into_another(snapshot: &WorldSnapshot, object: &SnapshotObject, shift: Vector) -> bool {
    let touches = |other: &SnapshotObject, shift: Vector| {
        object.parts.iter().any(|p| {
            let moved = Iso::from_parts(
                p.world_from_part.translation + shift,
                p.world_from_part.rotation,
            );
            let part = shrunk(&Cuboid::new(p.half_extents), CONTACT_TOLERANCE);
            other.parts.iter().any(|q| {
                let other_part = shrunk(&Cuboid::new(q.half_extents), CONTACT_TOLERANCE);
                overlap(&moved, &part, &q.world_from_part, &other_part)
            })
        })
    };
    snapshot
        .on_table()
        .filter(|other| other.id() != object.id())
        .any(|other| touches(other, shift) && !touches(other, Vector::ZERO))
}

/// What closing the fingers comes to: the object held and the closing width, or why none is
/// held and the closing width to report.
type Hold = Result<(InstanceLabel, f32), (GraspFailure, f32)>;

/// The extent of `points` along the unit `direction`: (lowest, highest) projection.
fn extent(points: &[Vector], direction: Vector) -> (f32, f32) {
    points
        .iter()
        .map(|p| p.dot(direction))
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        })
}

/// The ground-truth probe grasps on `object` (see [`World::liftable_objects`]): one per
/// closing direction across which the object fits the gripper.
fn probe_grasps(object: &SnapshotObject, arm: &ArmConfig) -> Vec<GraspRequest> {
    let corners: Vec<Vector> = object
        .parts
        .iter()
        .flat_map(|p| {
            (0..8u8).map(move |i| {
                let sign = |bit: u8| if i & bit == 0 { -1.0 } else { 1.0 };
                let corner = Vector::new(sign(1), sign(2), sign(4)) * p.half_extents;
                p.world_from_part.transform_point(corner)
            })
        })
        .collect();
    let top = corners
        .iter()
        .map(|c| c.z)
        .fold(f32::NEG_INFINITY, f32::max);
    let grasp_z = (top - PROBE_DEPTH).max(PROBE_TABLE_CLEARANCE);
    let own_axes = object.parts.iter().flat_map(|p| {
        [Vector::X, Vector::Y].map(|axis| {
            let a = p.world_from_part.rotation * axis;
            a.y.atan2(a.x)
        })
    });
    let others = (0..PROBE_YAWS).map(|k| k as f32 * std::f32::consts::PI / PROBE_YAWS as f32);
    own_axes
        .chain(others)
        .filter_map(|yaw| {
            let closing = Vector::new(yaw.cos(), yaw.sin(), 0.0);
            let across = Vector::new(-yaw.sin(), yaw.cos(), 0.0);
            let (lo, hi) = extent(&corners, closing);
            if hi - lo > arm.max_opening {
                return None;
            }
            let (lo_across, hi_across) = extent(&corners, across);
            let centre = closing * 0.5 * (lo + hi) + across * 0.5 * (lo_across + hi_across);
            Some(GraspRequest {
                centre: [centre.x, centre.y, grasp_z],
                yaw,
                opening: (hi - lo + PROBE_MARGIN).min(arm.max_opening),
                grasp_z,
                destination: Destination::Away,
            })
        })
        .collect()
}

/// What the fingers pushed aside on a grasp's way down, and the physics steps the pile took to
/// settle afterwards.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct Pushing {
    pushed: u32,
    settle_steps: u32,
}

impl World {
    /// Execute a grasp. Refused grasps leave the world exactly as it was; failed ones leave it
    /// as it was but for the objects the fingers pushed aside on their way down.
    pub fn execute_grasp<R: Rng + ?Sized>(
        &mut self,
        request: &GraspRequest,
        rng: &mut R,
    ) -> GraspResult {
        if let Err(rejection) = self.check_grasp(request) {
            return GraspResult::unmoved(GraspEffect::Refused(rejection), 0.0, 0.0);
        }
        let fingers = Fingers::new(request, &self.config().arm, self.config().workspace.max[2]);
        let (held, pushing) = self.reach_and_close(&fingers);
        let mut result = match held {
            Ok((object, closing_width)) => self.lift(request, object, closing_width, rng),
            Err((failure, width)) => GraspResult::unmoved(GraspEffect::Failed(failure), width, 0.0),
        };
        result.pushed = pushing.pushed;
        result.settle_steps += pushing.settle_steps;
        result
    }

    /// The fingers' way down (pushing light objects aside) and their closing: the object they
    /// hold and the closing width, or why they hold nothing.
    fn reach_and_close(&mut self, fingers: &Fingers) -> (Hold, Pushing) {
        let arm = self.config().arm;
        let mut snapshot = self.snapshot();
        let mut pushing = Pushing::default();
        match fingers.descend(&snapshot, |o| self.pushable(o)) {
            Descent::Clear => {}
            Descent::Blocked(object) => {
                let blocked = GraspFailure::Blocked { object };
                return (Err((blocked, fingers.opening)), pushing);
            }
            Descent::Pushes(shifts) => {
                let settle = self.shift_objects(&shifts, arm.max_settle_steps);
                pushing = Pushing {
                    pushed: shifts.len() as u32,
                    settle_steps: settle.steps,
                };
                snapshot = self.snapshot();
                // The settling pile may slide an object back under a finger.
                if let Some(object) = fingers.blocker(&snapshot) {
                    let blocked = GraspFailure::Blocked { object };
                    return (Err((blocked, fingers.opening)), pushing);
                }
            }
        }
        (fingers.hold(&snapshot, arm.min_closing_width), pushing)
    }

    /// The success draw for a held object, and on success the object's move off the table.
    fn lift<R: Rng + ?Sized>(
        &mut self,
        request: &GraspRequest,
        object: InstanceLabel,
        closing_width: f32,
        rng: &mut R,
    ) -> GraspResult {
        let occlusion = self
            .camera()
            .occlusion(&self.snapshot())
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
        let max_settle_steps = self.config().arm.max_settle_steps;
        let Some(settle) = self.move_off_table(object, destination, max_settle_steps) else {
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
            pushed: 0,
        }
    }

    /// Whether a descending finger can push `object` aside: it is light enough.
    fn pushable(&self, object: &SnapshotObject) -> bool {
        let density = self.config().physics.density;
        self.catalogue()
            .get(object.kind() as usize)
            .is_some_and(|kind| kind.volume() * density <= self.config().arm.max_push_mass)
    }

    /// The objects on the table (in id order) that some top-down grasp of this arm would lift,
    /// success draw aside: for each object, grasps across its own horizontal axes and
    /// `PROBE_YAWS` other directions, centred on its footprint, closing `PROBE_DEPTH` below its
    /// top with the opening control would command. A grasp that pushes objects aside is tried
    /// on a copy of the world restored from its states; this world does not change.
    pub fn liftable_objects(&self) -> Vec<InstanceLabel> {
        let snapshot = self.snapshot();
        let mut liftable = Vec::new();
        for object in snapshot.on_table() {
            let lifts = probe_grasps(object, &self.config().arm)
                .iter()
                .any(|request| self.would_hold(&snapshot, request, object.id()));
            if lifts {
                liftable.push(object.id());
            }
        }
        liftable.sort_unstable();
        liftable
    }

    /// Whether `request` would end with the fingers holding `target`, without changing this
    /// world.
    fn would_hold(
        &self,
        snapshot: &WorldSnapshot,
        request: &GraspRequest,
        target: InstanceLabel,
    ) -> bool {
        if self.check_grasp(request).is_err() {
            return false;
        }
        let fingers = Fingers::new(request, &self.config().arm, self.config().workspace.max[2]);
        let min_width = self.config().arm.min_closing_width;
        let held = match fingers.descend(snapshot, |o| self.pushable(o)) {
            Descent::Blocked(_) => return false,
            Descent::Clear => fingers.hold(snapshot, min_width),
            Descent::Pushes(_) => {
                let copy = World::from_states(
                    self.config(),
                    self.catalogue(),
                    self.task(),
                    &self.object_states(),
                );
                let Ok(mut copy) = copy else { return false };
                copy.reach_and_close(&fingers).0
            }
        };
        held.is_ok_and(|(object, _)| object == target)
    }

    /// The arm's own check of a request before anything moves: finite, inside the workspace,
    /// an opening the gripper can make.
    pub fn check_grasp(&self, request: &GraspRequest) -> Result<(), GraspRejection> {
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
    use crate::snapshot::ObjectState;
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
        ObjectState::lying(cat, id, name, position, 0.0, yaw).unwrap()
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
    fn a_finger_on_the_edge_of_a_light_brick_pushes_it_aside() {
        let cat = Catalogue::embedded().unwrap();
        // A 2x2 brick with a second one next to it along the closing direction: the finger on
        // that side (inner face at 19 mm, 8 mm thick) comes down on the neighbour's edge, 2 mm
        // of it under the 3 mm bevel.
        let states = [
            lying(&cat, 1, "duplo_2x2/blue", [0.0, 0.0], 0.0),
            lying(&cat, 2, "duplo_2x2/yellow", [0.041, 0.0], 0.0),
        ];
        let mut trial = Trial::certain(&cat, Task::Clearing, &states);
        let result = trial.expect(request([0.0, 0.0], 0.0, 0.038, 0.005), GraspEffect::Lifted);
        assert_eq!(result.moved_object, Some(1));
        assert_eq!(result.pushed, 1);
        let pushed = trial.world.object_states()[1];
        assert_eq!(pushed.location, Location::OnTable);
        let x = pushed.pose.position[0];
        // Just clear of the finger's outer face at 27 mm: its near edge 16 mm from its centre.
        assert!(
            x > 0.043 && x < 0.046,
            "the neighbour slid outwards to x = {x}"
        );
    }

    #[test]
    fn a_finger_landing_squarely_on_a_brick_is_blocked() {
        let cat = Catalogue::embedded().unwrap();
        // The neighbour reaches under the whole fingertip.
        let states = [
            lying(&cat, 1, "duplo_2x2/blue", [0.0, 0.0], 0.0),
            lying(&cat, 2, "duplo_2x2/yellow", [0.034, 0.0], 0.0),
        ];
        let mut trial = Trial::certain(&cat, Task::Clearing, &states);
        let blocked = GraspEffect::Failed(GraspFailure::Blocked { object: 2 });
        let result = trial.expect(request([0.0, 0.0], 0.0, 0.038, 0.005), blocked);
        assert_eq!(result.pushed, 0);
        assert_eq!(
            trial.world.object_states(),
            states.to_vec(),
            "nothing moved"
        );
        // Closing along y instead is free on both sides.
        let along_y = request([0.0, 0.0], FRAC_PI_2, 0.038, 0.005);
        let result = trial.expect(along_y, GraspEffect::Lifted);
        assert_eq!(result.moved_object, Some(1));
    }

    #[test]
    fn a_wedged_or_heavy_neighbour_is_not_pushed() {
        let cat = Catalogue::embedded().unwrap();
        let mut states = vec![
            lying(&cat, 1, "duplo_2x2/blue", [0.0, 0.0], 0.0),
            lying(&cat, 2, "duplo_2x2/yellow", [0.041, 0.0], 0.0),
        ];
        // Too heavy to push.
        let mut heavy = certain_config();
        heavy.arm.max_push_mass = 0.001;
        let mut trial = Trial::new(&heavy, &cat, Task::Clearing, &states);
        let blocked = GraspEffect::Failed(GraspFailure::Blocked { object: 2 });
        trial.expect(request([0.0, 0.0], 0.0, 0.038, 0.005), blocked);
        assert_eq!(trial.world.object_states(), states.to_vec());
        // Light, but a third brick right behind it leaves it no room to slide.
        states.push(lying(&cat, 3, "duplo_2x2/green", [0.073, 0.0], 0.0));
        let mut trial = Trial::certain(&cat, Task::Clearing, &states);
        trial.expect(request([0.0, 0.0], 0.0, 0.038, 0.005), blocked);
        assert_eq!(trial.world.object_states(), states);
    }

    #[test]
    fn liftable_objects_is_the_arm_on_each_object_and_changes_nothing() {
        let cat = Catalogue::embedded().unwrap();
        let square = "red_blue_duplo_2x4_square";
        // 1, 2: two Duplo 2x4 side by side, touching: a finger across either's narrow side lands
        // on the other. 3: the fused square fits no way. 4: a lone Duplo 2x2.
        let states = [
            lying(&cat, 1, "duplo_2x4/red", [-0.1, 0.0], 0.0),
            lying(&cat, 2, "duplo_2x4/blue", [-0.1, 0.032], 0.0),
            lying(&cat, 3, square, [0.1, 0.0], 0.3),
            lying(&cat, 4, "duplo_2x2/green", [0.0, -0.08], 0.0),
        ];
        let trial = Trial::certain(&cat, Task::Clearing, &states);
        assert_eq!(trial.world.liftable_objects(), vec![4]);
        assert_eq!(
            trial.world.object_states(),
            states.to_vec(),
            "nothing moved"
        );
        // 9 mm apart, the neighbour is only under the bevel: pushed aside, each can be lifted.
        let mut apart = states;
        apart[1].pose.position[1] = 0.041;
        let trial = Trial::certain(&cat, Task::Clearing, &apart);
        assert_eq!(trial.world.liftable_objects(), vec![1, 2, 4]);
        assert_eq!(trial.world.object_states(), apart.to_vec(), "nothing moved");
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
