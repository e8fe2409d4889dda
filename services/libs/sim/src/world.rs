//! The physical world (rapier3d) and scene generation the paper's way: objects are dropped into a
//! box above the table, the box is emptied onto it and the pile settles.
//!
//! This module owns the [`World`] (physics bodies, the objects' locations and poses, the
//! camera that watches them) and [`Scene`] generation. It depends on the catalogue, config,
//! camera and snapshot modules only: the arm ([`crate::arm`]) and the episode
//! ([`crate::task`]) build on it, never the other way round.

use jumble_types::InstanceLabel;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;
use rand_xoshiro::Xoshiro256PlusPlus;
use rapier3d::math::{Pose as Iso, Rotation, Vector};
use rapier3d::prelude::{
    ColliderBuilder, ColliderHandle, PhysicsWorld, RigidBodyBuilder, RigidBodyHandle,
};

use crate::SimError;
use crate::camera::{Camera, ObjectVisibility};
use crate::catalogue::{Catalogue, ObjectKind, Redness};
use crate::config::SimConfig;
use crate::snapshot::{ObjectPose, ObjectState, WorldSnapshot};
use jumble_types::Location;
use jumble_types::Task;

/// Thickness of the table slab collider.
const TABLE_THICKNESS: f32 = 0.02;
/// Wall thickness of the drop box.
const BOX_WALL: f32 = 0.01;
/// Objects whose centre falls below this height have fallen off the table.
const FELL_OFF_Z: f32 = -0.1;
/// Spawn attempts per object before it is stacked above everything instead.
const SPAWN_TRIES: usize = 64;
/// Objects are spawned in waves of this many, with the pile falling between waves, so that no
/// two objects ever start interpenetrating.
const WAVE_SIZE: usize = 4;
/// How much less of a red object a move must leave hidden (a share of its image) to count as
/// revealing it ([`World::red_objects_revealed`]).
pub const REVEAL_MIN_GAIN: f32 = 0.10;
/// Visibility classes reported for a scene.
const FULLY_OCCLUDED: f32 = 0.99;
const PARTLY_OCCLUDED: f32 = 0.1;

#[derive(Clone, Debug)]
struct SimObject {
    pub id: InstanceLabel,
    pub kind: u32,
    pub body: Option<RigidBodyHandle>,
    pub location: Location,
    /// Pose while on the table; the last table pose once it has been moved away.
    pub pose: ObjectPose,
}

/// How a scene came out.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SceneReport {
    pub seed: u64,
    /// Scene attempts used (each a derived seed); the last one was kept.
    pub attempts: u32,
    /// Physics steps spent filling the box and settling after it was emptied (last attempt).
    pub fill_steps: u32,
    pub settle_steps: u32,
    /// Whether everything was asleep at the end (false = the step cap was hit).
    pub settled: bool,
    /// Objects re-placed into the workspace after all attempts had some outside.
    pub replaced_objects: u32,
    /// Objects with occlusion >= 0.99 (hidden) and in (0.1, 0.99) (partly hidden).
    pub fully_occluded: u32,
    pub partly_occluded: u32,
    pub visibility: Vec<ObjectVisibility>,
}

/// Result of letting the pile settle.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SettleOutcome {
    pub steps: u32,
    /// False when the step cap was reached with bodies still moving.
    pub asleep: bool,
}

/// The simulated world: physics plus the objects' bookkeeping. The arm ([`crate::arm`]) acts
/// on it and the episode ([`crate::task`]) reads it; it knows neither.
pub struct World {
    config: SimConfig,
    catalogue: Catalogue,
    task: Task,
    physics: PhysicsWorld,
    objects: Vec<SimObject>,
    camera: Camera,
    report: SceneReport,
}

impl std::fmt::Debug for World {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("World")
            .field("task", &self.task)
            .field("objects", &self.objects)
            .field("report", &self.report)
            .finish_non_exhaustive()
    }
}

/// Scene generation.
pub struct Scene;

impl Scene {
    /// Generate a scene for `task`, deterministically from `seed`: the same seed (and config and
    /// catalogue) gives bit-identical poses on the same machine.
    pub fn generate(
        config: &SimConfig,
        catalogue: &Catalogue,
        task: Task,
        seed: u64,
    ) -> Result<World, SimError> {
        config.validate()?;
        let scene = &config.scene;
        let mut last: Option<World> = None;
        for attempt in 0..scene.max_attempts {
            let attempt_seed = derive_seed(seed, attempt);
            let mut rng = Xoshiro256PlusPlus::seed_from_u64(attempt_seed);
            let plan = choose_objects(catalogue, task, config, &mut rng)?;
            let mut world = World::empty(config, catalogue, task)?;
            world.report.seed = seed;
            world.report.attempts = attempt + 1;
            world.drop_and_empty_box(&plan, &mut rng);
            let outside = world.objects_outside_workspace().len();
            world.update_visibility();
            let hidden_ok =
                task != Task::Search || world.hidden_objects() >= scene.search_min_hidden;
            if outside == 0 && hidden_ok {
                return Ok(world);
            }
            tracing::debug!(seed, attempt, outside, hidden_ok, "scene attempt rejected");
            last = Some(world);
        }
        // Every attempt had objects outside the workspace (or too little hidden): keep the last
        // one and re-place the strays, as a person would put a stray brick back.
        let mut world = last.ok_or_else(|| SimError::Scene("no scene attempt ran".into()))?;
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(derive_seed(seed, u32::MAX));
        for _round in 0..4 {
            let outside = world.objects_outside_workspace();
            if outside.is_empty() {
                break;
            }
            world.report.replaced_objects += outside.len() as u32;
            for index in outside {
                world.replace_object(index, &mut rng);
            }
            let settle = world.settle(config.scene.max_settle_steps);
            world.report.settle_steps += settle.steps;
            world.report.settled = settle.asleep;
        }
        let stray = world.objects_outside_workspace();
        if !stray.is_empty() {
            return Err(SimError::Scene(format!(
                "seed {seed}: {} objects stay outside the workspace after re-placing; is the workspace too small for the box?",
                stray.len()
            )));
        }
        world.update_visibility();
        Ok(world)
    }
}

/// A seed for attempt `attempt` of a scene (SplitMix64 finaliser: nearby seeds decorrelate).
fn derive_seed(seed: u64, attempt: u32) -> u64 {
    let mut z = seed ^ (attempt as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// One object to drop: its kind, and whether it goes in first (to be buried by the rest).
#[derive(Clone, Copy, Debug)]
struct Planned {
    kind: u32,
    first: bool,
}

fn draw_count<R: Rng>(rng: &mut R, range: [u32; 2]) -> u32 {
    rng.random_range(range[0]..=range[1])
}

fn pick<R: Rng>(rng: &mut R, pool: &[u32], what: &str) -> Result<u32, SimError> {
    if pool.is_empty() {
        return Err(SimError::Scene(format!(
            "the catalogue has no {what} objects"
        )));
    }
    Ok(pool[rng.random_range(0..pool.len())])
}

fn choose_objects<R: Rng>(
    catalogue: &Catalogue,
    task: Task,
    config: &SimConfig,
    rng: &mut R,
) -> Result<Vec<Planned>, SimError> {
    let s = &config.scene;
    let kinds: Vec<(u32, &ObjectKind)> = catalogue
        .kinds()
        .iter()
        .enumerate()
        .map(|(i, k)| (i as u32, k))
        .collect();
    let pool = |pred: &dyn Fn(&ObjectKind) -> bool| {
        kinds
            .iter()
            .filter(|(_, k)| pred(k))
            .map(|(i, _)| *i)
            .collect::<Vec<u32>>()
    };
    match task {
        Task::Clearing => {
            let bricks = pool(&|k| !k.is_compound());
            let n = draw_count(rng, s.clearing_objects);
            (0..n)
                .map(|_| {
                    Ok(Planned {
                        kind: pick(rng, &bricks, "single-brick")?,
                        first: false,
                    })
                })
                .collect()
        }
        Task::Search => {
            let n_total = draw_count(rng, s.search_objects);
            let n_full = draw_count(rng, s.search_fully_red);
            let n_partly = draw_count(rng, s.search_partly_red);
            let n_hidden = draw_count(rng, s.search_hidden_red).min(n_full);
            let n_other = n_total.saturating_sub(n_full + n_partly);
            // Small red bricks are the ones that can disappear under the pile.
            let small_red = pool(&|k| {
                !k.is_compound()
                    && k.redness() == Redness::FullyRed
                    && k.half_extents().iter().all(|h| *h <= 0.0161)
            });
            let fully_red = pool(&|k| k.redness() == Redness::FullyRed);
            let partly_red = pool(&|k| k.redness() == Redness::PartlyRed);
            let not_red = pool(&|k| k.redness() == Redness::NotRed);
            let mut plan = Vec::new();
            for _ in 0..n_hidden {
                plan.push(Planned {
                    kind: pick(rng, &small_red, "small fully red")?,
                    first: true,
                });
            }
            let mut rest = Vec::new();
            for _ in n_hidden..n_full {
                rest.push(Planned {
                    kind: pick(rng, &fully_red, "fully red")?,
                    first: false,
                });
            }
            for _ in 0..n_partly {
                rest.push(Planned {
                    kind: pick(rng, &partly_red, "partly red")?,
                    first: false,
                });
            }
            for _ in 0..n_other {
                rest.push(Planned {
                    kind: pick(rng, &not_red, "non-red")?,
                    first: false,
                });
            }
            rest.shuffle(rng);
            plan.extend(rest);
            Ok(plan)
        }
    }
}

/// A uniformly random rotation (normalised 4D Gaussian).
fn random_rotation<R: Rng>(rng: &mut R) -> Rotation {
    loop {
        let q: [f32; 4] = std::array::from_fn(|_| rng.sample::<f32, _>(StandardNormal));
        let norm = q.iter().map(|v| v * v).sum::<f32>().sqrt();
        if norm > 1e-3 {
            return Rotation::from_array(q.map(|v| v / norm));
        }
    }
}

fn random_vector<R: Rng>(rng: &mut R, scale: f32) -> Vector {
    Vector::new(
        rng.random_range(-1.0..=1.0),
        rng.random_range(-1.0..=1.0),
        rng.random_range(-1.0..=1.0),
    ) * scale
}

/// Radius of the sphere around the object's centre that contains it.
fn bounding_radius(kind: &ObjectKind) -> f32 {
    let h = kind.half_extents();
    (h[0] * h[0] + h[1] * h[1] + h[2] * h[2]).sqrt()
}

impl World {
    /// An empty world: the table only.
    fn empty(config: &SimConfig, catalogue: &Catalogue, task: Task) -> Result<World, SimError> {
        let mut physics = PhysicsWorld::new();
        physics.gravity = Vector::new(0.0, 0.0, -9.81);
        let p = &config.physics;
        physics.integration_parameters.dt = p.timestep;
        physics.integration_parameters.length_unit = p.length_unit;
        physics.integration_parameters.num_solver_iterations = p.solver_iterations as usize;
        let t = &config.table;
        physics.insert_collider(
            ColliderBuilder::cuboid(
                0.5 * (t.max_xy[0] - t.min_xy[0]),
                0.5 * (t.max_xy[1] - t.min_xy[1]),
                0.5 * TABLE_THICKNESS,
            )
            .translation(Vector::new(
                0.5 * (t.min_xy[0] + t.max_xy[0]),
                0.5 * (t.min_xy[1] + t.max_xy[1]),
                -0.5 * TABLE_THICKNESS,
            ))
            .friction(p.friction)
            .restitution(p.restitution),
            None,
        );
        Ok(World {
            config: config.clone(),
            catalogue: catalogue.clone(),
            task,
            physics,
            objects: Vec::new(),
            camera: Camera::from_config(config)?,
            report: SceneReport::default(),
        })
    }

    /// Build a world from given object states (e.g. a hand-made test scene or a recorded one).
    /// Objects on the table get physics bodies at their poses; the others are bookkeeping only.
    /// The pile is not settled: call `settle` if the poses may interpenetrate or float.
    pub fn from_states(
        config: &SimConfig,
        catalogue: &Catalogue,
        task: Task,
        states: &[ObjectState],
    ) -> Result<World, SimError> {
        config.validate()?;
        // Validates ids, kinds and poses.
        let snapshot = WorldSnapshot::from_states(catalogue, &config.table, states)?;
        let mut world = World::empty(config, catalogue, task)?;
        for object in snapshot.objects() {
            let state = object.state();
            let body = if state.location == Location::OnTable {
                Some(world.insert_body(state.kind, state.pose.to_iso(), Vector::ZERO, Vector::ZERO))
            } else {
                None
            };
            world.objects.push(SimObject {
                id: state.id,
                kind: state.kind,
                body,
                location: state.location,
                pose: state.pose,
            });
        }
        world.update_visibility();
        Ok(world)
    }

    fn insert_body(
        &mut self,
        kind: u32,
        pose: Iso,
        linvel: Vector,
        angvel: Vector,
    ) -> RigidBodyHandle {
        let p = self.config.physics;
        let handle = self.physics.insert_body(
            RigidBodyBuilder::dynamic()
                .pose(pose)
                .linvel(linvel)
                .angvel(angvel)
                .ccd_enabled(true),
        );
        if let Some(kind) = self.catalogue.get(kind as usize) {
            for part in &kind.parts {
                let h = part.half_extents;
                self.physics.insert_collider(
                    ColliderBuilder::cuboid(h[0], h[1], h[2])
                        .translation(Vector::from_array(part.offset))
                        .density(p.density)
                        .friction(p.friction)
                        .restitution(p.restitution),
                    Some(handle),
                );
            }
        }
        handle
    }

    /// The paper's procedure: drop the objects into a box, let them settle, empty the box.
    fn drop_and_empty_box<R: Rng>(&mut self, plan: &[Planned], rng: &mut R) {
        let s = self.config.scene;
        let [bx, by] = s.box_centre_xy;
        let [hx, hy] = s.box_size_xy.map(|v| 0.5 * v);
        let floor_z = s.box_floor_z;
        let wall_top = floor_z + s.spawn_height[1] + 0.1;
        let wall_hz = 0.5 * (wall_top - floor_z + BOX_WALL);
        let wall_cz = floor_z - BOX_WALL + wall_hz;
        let half_wall = 0.5 * BOX_WALL;
        // (half extents, centre) of the box's floor and its -x, +x, -y and +y walls.
        let slabs = [
            (
                [hx + BOX_WALL, hy + BOX_WALL, half_wall],
                [bx, by, floor_z - half_wall],
            ),
            (
                [half_wall, hy + BOX_WALL, wall_hz],
                [bx - hx - half_wall, by, wall_cz],
            ),
            (
                [half_wall, hy + BOX_WALL, wall_hz],
                [bx + hx + half_wall, by, wall_cz],
            ),
            ([hx, half_wall, wall_hz], [bx, by - hy - half_wall, wall_cz]),
            ([hx, half_wall, wall_hz], [bx, by + hy + half_wall, wall_cz]),
        ];
        let physics = self.config.physics;
        let box_colliders: Vec<ColliderHandle> = slabs
            .into_iter()
            .map(|([x, y, z], centre)| {
                let slab = ColliderBuilder::cuboid(x, y, z)
                    .friction(physics.friction)
                    .restitution(physics.restitution)
                    .translation(Vector::from_array(centre));
                self.physics.insert_collider(slab, None)
            })
            .collect();

        // The objects that go in first are spawned low, alone, so the rest buries them.
        let first: Vec<Planned> = plan.iter().copied().filter(|p| p.first).collect();
        let later: Vec<Planned> = plan.iter().copied().filter(|p| !p.first).collect();
        let waves = std::iter::once(first).chain(later.chunks(WAVE_SIZE).map(|c| c.to_vec()));
        let steps_per_wave = (s.fill_steps / (plan.len().div_ceil(WAVE_SIZE) as u32 + 1)).max(1);
        let mut fill_steps = 0;
        for wave in waves {
            if wave.is_empty() {
                continue;
            }
            for planned in wave {
                self.spawn_in_box(
                    planned.kind,
                    rng,
                    [bx, by],
                    [hx, hy],
                    floor_z,
                    planned.first,
                );
            }
            fill_steps += self.settle(steps_per_wave).steps;
        }
        // Shaken: let the pile come to rest in the box before it is emptied.
        fill_steps += self.settle(s.fill_steps).steps;

        for handle in box_colliders {
            self.physics.remove_collider(handle);
        }
        self.physics.wake_up_all(true);
        let settle = self.settle(s.max_settle_steps);
        self.report.fill_steps = fill_steps;
        self.report.settle_steps = settle.steps;
        self.report.settled = settle.asleep;
    }

    fn spawn_in_box<R: Rng>(
        &mut self,
        kind: u32,
        rng: &mut R,
        centre: [f32; 2],
        half: [f32; 2],
        floor_z: f32,
        low: bool,
    ) {
        let Some(object_kind) = self.catalogue.get(kind as usize) else {
            return;
        };
        let radius = bounding_radius(object_kind);
        let s = self.config.scene;
        let others: Vec<(Vector, f32)> = self
            .objects
            .iter()
            .filter_map(|o| {
                let body = self.physics.bodies.get(o.body?)?;
                Some((
                    body.translation(),
                    self.catalogue
                        .get(o.kind as usize)
                        .map_or(0.05, bounding_radius),
                ))
            })
            .collect();
        let margin_x = (half[0] - radius).max(0.0);
        let margin_y = (half[1] - radius).max(0.0);
        let (z_lo, z_hi) = if low {
            (floor_z + radius, floor_z + radius + 0.01)
        } else {
            (
                floor_z + s.spawn_height[0] + radius,
                floor_z + s.spawn_height[1] + radius,
            )
        };
        let mut position = None;
        for _ in 0..SPAWN_TRIES {
            let candidate = Vector::new(
                centre[0] + rng.random_range(-1.0f32..=1.0) * margin_x,
                centre[1] + rng.random_range(-1.0f32..=1.0) * margin_y,
                rng.random_range(z_lo..=z_hi),
            );
            if others
                .iter()
                .all(|(p, r)| (*p - candidate).length() > r + radius)
            {
                position = Some(candidate);
                break;
            }
        }
        let position = position.unwrap_or_else(|| {
            // Crowded: stack it above everything.
            let top = others.iter().map(|(p, r)| p.z + r).fold(z_hi, f32::max);
            Vector::new(centre[0], centre[1], top + radius + 1e-3)
        });
        let rotation = random_rotation(rng);
        let linvel = if low {
            Vector::ZERO
        } else {
            random_vector(rng, s.spawn_speed)
        };
        let angvel = if low {
            Vector::ZERO
        } else {
            random_vector(rng, s.spawn_spin)
        };
        let pose = Iso::from_parts(position, rotation);
        let body = self.insert_body(kind, pose, linvel, angvel);
        let id = self.objects.len() as InstanceLabel + 1;
        self.objects.push(SimObject {
            id,
            kind,
            body: Some(body),
            location: Location::OnTable,
            pose: ObjectPose::from_iso(&pose),
        });
    }

    /// Put a stray object back: dropped from above at a random spot in the inner workspace.
    fn replace_object<R: Rng>(&mut self, index: usize, rng: &mut R) {
        let ws = self.config.workspace;
        let Some(object) = self.objects.get(index) else {
            return;
        };
        let radius = self
            .catalogue
            .get(object.kind as usize)
            .map_or(0.05, bounding_radius);
        let top = self
            .objects
            .iter()
            .filter_map(|o| self.physics.bodies.get(o.body?).map(|b| b.translation().z))
            .fold(0.0f32, f32::max);
        let mut inner = |lo: f32, hi: f32| {
            let m = 0.25 * (hi - lo);
            rng.random_range(lo + m..=hi - m)
        };
        let position = Vector::new(
            inner(ws.min[0], ws.max[0]),
            inner(ws.min[1], ws.max[1]),
            top + 2.0 * radius + 0.02,
        );
        let pose = Iso::from_parts(position, random_rotation(rng));
        match self.objects[index]
            .body
            .and_then(|h| self.physics.bodies.get_mut(h))
        {
            Some(body) => {
                body.set_position(pose, true);
                body.set_linvel(Vector::ZERO, true);
                body.set_angvel(Vector::ZERO, true);
            }
            None => {
                // It fell off the table: it gets a new body.
                let kind = self.objects[index].kind;
                let handle = self.insert_body(kind, pose, Vector::ZERO, Vector::ZERO);
                self.objects[index].body = Some(handle);
            }
        }
        self.objects[index].location = Location::OnTable;
        self.objects[index].pose = ObjectPose::from_iso(&pose);
        self.physics.wake_up_all(true);
    }

    /// Step the physics until every body sleeps or `max_steps` is reached. Objects that fall off
    /// the table are removed from physics and marked `Away`.
    pub fn settle(&mut self, max_steps: u32) -> SettleOutcome {
        let mut steps = 0;
        let mut asleep = self.all_asleep();
        while !asleep && steps < max_steps {
            self.physics.step();
            steps += 1;
            // Checking every step is cheap next to a physics step.
            asleep = self.all_asleep();
        }
        self.sync_poses();
        SettleOutcome { steps, asleep }
    }

    fn all_asleep(&self) -> bool {
        self.objects
            .iter()
            .filter_map(|o| o.body)
            .all(|h| self.physics.bodies.get(h).is_none_or(|b| b.is_sleeping()))
    }

    /// Copy body poses into the bookkeeping; remove objects that fell off the table.
    fn sync_poses(&mut self) {
        let mut fallen = Vec::new();
        for object in &mut self.objects {
            let Some(handle) = object.body else { continue };
            let Some(body) = self.physics.bodies.get(handle) else {
                continue;
            };
            object.pose = ObjectPose::from_iso(body.position());
            if body.translation().z < FELL_OFF_Z {
                fallen.push(handle);
                object.body = None;
                object.location = Location::Away;
            }
        }
        for handle in fallen {
            self.physics.remove_body(handle);
        }
    }

    /// Indices of objects whose centre is outside the workspace or that fell off the table
    /// (only called during scene generation, before anything was moved on purpose).
    fn objects_outside_workspace(&self) -> Vec<usize> {
        let ws = self.config.workspace.aabb();
        self.objects
            .iter()
            .enumerate()
            .filter(|(_, o)| {
                o.location == Location::Away
                    || (o.location == Location::OnTable && !ws.contains(o.pose.position))
            })
            .map(|(i, _)| i)
            .collect()
    }

    /// Take object `id` off the table to `location` (a destination) and let the rest of the pile
    /// settle for at most `max_settle_steps`; `None` when no object has that id.
    pub(crate) fn move_off_table(
        &mut self,
        id: InstanceLabel,
        location: Location,
        max_settle_steps: u32,
    ) -> Option<SettleOutcome> {
        let index = self.objects.iter().position(|o| o.id == id)?;
        if let Some(handle) = self.objects[index].body.take() {
            self.physics.remove_body(handle);
        }
        self.objects[index].location = location;
        self.physics.wake_up_all(true);
        let settle = self.settle(max_settle_steps);
        self.update_visibility();
        Some(settle)
    }

    /// Slide objects on the table by horizontal `shifts` (a finger pushing them aside on its
    /// way down) and let the pile settle for at most `max_settle_steps`. Ids that are not on
    /// the table are skipped.
    pub(crate) fn shift_objects(
        &mut self,
        shifts: &[(InstanceLabel, Vector)],
        max_settle_steps: u32,
    ) -> SettleOutcome {
        for (id, shift) in shifts {
            let body = self
                .objects
                .iter()
                .find(|o| o.id == *id)
                .and_then(|o| o.body);
            if let Some(body) = body.and_then(|h| self.physics.bodies.get_mut(h)) {
                let moved = body.translation() + *shift;
                body.set_translation(moved, true);
            }
        }
        self.physics.wake_up_all(true);
        let settle = self.settle(max_settle_steps);
        self.update_visibility();
        settle
    }

    fn update_visibility(&mut self) {
        let visibility = self.camera.occlusion(&self.snapshot());
        self.report.fully_occluded = visibility
            .iter()
            .filter(|v| v.occlusion() >= FULLY_OCCLUDED)
            .count() as u32;
        self.report.partly_occluded = visibility
            .iter()
            .filter(|v| v.occlusion() > PARTLY_OCCLUDED && v.occlusion() < FULLY_OCCLUDED)
            .count() as u32;
        self.report.visibility = visibility;
    }

    fn hidden_objects(&self) -> u32 {
        let threshold = self.config.scene.hidden_occlusion;
        self.report
            .visibility
            .iter()
            .filter(|v| v.occlusion() >= threshold)
            .count() as u32
    }

    /// States of all objects (on the table or moved), in id order.
    pub fn object_states(&self) -> Vec<ObjectState> {
        self.objects
            .iter()
            .map(|o| ObjectState {
                id: o.id,
                kind: o.kind,
                pose: o.pose,
                location: o.location,
            })
            .collect()
    }

    /// A physics-free snapshot for rendering.
    pub fn snapshot(&self) -> WorldSnapshot {
        // The states come from this world's own catalogue and are valid by construction; an
        // empty snapshot would only follow a bookkeeping bug.
        WorldSnapshot::from_states(&self.catalogue, &self.config.table, &self.object_states())
            .unwrap_or_else(|_| WorldSnapshot {
                objects: Vec::new(),
                table: self.config.table,
            })
    }

    pub fn catalogue(&self) -> &Catalogue {
        &self.catalogue
    }

    pub fn config(&self) -> &SimConfig {
        &self.config
    }

    pub fn camera(&self) -> &Camera {
        &self.camera
    }

    pub fn task(&self) -> Task {
        self.task
    }

    pub fn scene_report(&self) -> &SceneReport {
        &self.report
    }

    /// Objects still on the table.
    pub fn objects_on_table(&self) -> usize {
        self.objects
            .iter()
            .filter(|o| o.location == Location::OnTable)
            .count()
    }

    /// Fully red objects still on the table (object search is over when there are none).
    pub fn red_objects_on_table(&self) -> usize {
        self.objects
            .iter()
            .filter(|o| o.location == Location::OnTable && self.is_fully_red(o.kind))
            .count()
    }

    fn is_fully_red(&self, kind: u32) -> bool {
        self.catalogue
            .get(kind as usize)
            .is_some_and(|k| k.redness() == Redness::FullyRed)
    }

    /// Whether object `id` is fully red (`false` for an unknown id).
    pub fn object_is_fully_red(&self, id: InstanceLabel) -> bool {
        self.objects
            .iter()
            .any(|o| o.id == id && self.is_fully_red(o.kind))
    }

    /// The fully red objects on the table that are at least [`REVEAL_MIN_GAIN`] less occluded
    /// now than in `before` (the `visibility` of an earlier [`SceneReport`]): what a move since
    /// then revealed. An object that was not in `before` counts as fully occluded then.
    pub fn red_objects_revealed(&self, before: &[ObjectVisibility]) -> usize {
        self.report
            .visibility
            .iter()
            .filter(|now| self.object_is_fully_red(now.id))
            .filter(|now| {
                let was = before
                    .iter()
                    .find(|v| v.id == now.id)
                    .map_or(1.0, ObjectVisibility::occlusion);
                was - now.occlusion() >= REVEAL_MIN_GAIN
            })
            .count()
    }

    /// Lift object `id` off the table to `location` and let nothing else move: the model
    /// world's success, where the model has no pile dynamics (what rested on the object stays
    /// where it was). `false` when the object is not on the table.
    pub fn lift_without_dynamics(&mut self, id: InstanceLabel, location: Location) -> bool {
        let on_table = self
            .objects
            .iter()
            .any(|o| o.id == id && o.location == Location::OnTable);
        on_table && self.move_off_table(id, location, 0).is_some()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose_bits(world: &World) -> Vec<[u32; 7]> {
        world
            .object_states()
            .iter()
            .map(|s| {
                let p = s.pose.position;
                let q = s.pose.rotation;
                [p[0], p[1], p[2], q[0], q[1], q[2], q[3]].map(f32::to_bits)
            })
            .collect()
    }

    #[test]
    fn scenes_are_deterministic_per_seed() {
        let config = SimConfig::default();
        let cat = Catalogue::embedded().unwrap();
        let a = Scene::generate(&config, &cat, Task::Clearing, 42).unwrap();
        let b = Scene::generate(&config, &cat, Task::Clearing, 42).unwrap();
        let c = Scene::generate(&config, &cat, Task::Clearing, 43).unwrap();
        assert_eq!(pose_bits(&a), pose_bits(&b));
        assert_ne!(pose_bits(&a), pose_bits(&c));
        let n = a.object_states().len();
        assert!((8..=12).contains(&n), "{n} objects");
        // Everything ended on the table inside the workspace and at rest.
        let ws = config.workspace.aabb();
        for s in a.object_states() {
            assert_eq!(s.location, Location::OnTable);
            assert!(
                ws.contains(s.pose.position),
                "object {} at {:?}",
                s.id,
                s.pose.position
            );
            assert!(s.pose.position[2] > 0.0 && s.pose.position[2] < 0.1);
            assert!(
                !cat.get(s.kind as usize).unwrap().is_compound(),
                "clearing uses bricks only"
            );
        }
        assert!(a.scene_report().settled, "{:?}", a.scene_report());
    }

    #[test]
    fn search_scenes_mix_red_objects_and_hide_some() {
        let config = SimConfig::default();
        let cat = Catalogue::embedded().unwrap();
        let world = Scene::generate(&config, &cat, Task::Search, 7).unwrap();
        let kinds: Vec<&ObjectKind> = world
            .object_states()
            .iter()
            .map(|s| cat.get(s.kind as usize).unwrap())
            .collect();
        let full = kinds
            .iter()
            .filter(|k| k.redness() == Redness::FullyRed)
            .count();
        let partly = kinds
            .iter()
            .filter(|k| k.redness() == Redness::PartlyRed)
            .count();
        assert!((2..=4).contains(&full), "{full} fully red");
        assert!((1..=3).contains(&partly), "{partly} partly red");
        assert!(kinds.iter().any(|k| k.is_compound()));
        let report = world.scene_report();
        assert_eq!(report.visibility.len(), kinds.len());
        let hidden = report
            .visibility
            .iter()
            .filter(|v| v.occlusion() >= config.scene.hidden_occlusion)
            .count();
        assert!(
            hidden >= 1 || report.attempts == config.scene.max_attempts,
            "{report:?}"
        );
    }

    #[test]
    fn many_seeds_give_valid_settled_scenes() {
        let config = SimConfig::default();
        let cat = Catalogue::embedded().unwrap();
        let ws = config.workspace.aabb();
        for seed in 100..106 {
            for task in [Task::Clearing, Task::Search] {
                let world = Scene::generate(&config, &cat, task, seed).unwrap();
                let report = world.scene_report();
                for s in world.object_states() {
                    assert_eq!(s.location, Location::OnTable);
                    assert!(
                        ws.contains(s.pose.position),
                        "seed {seed} {task:?}: {:?}",
                        s.pose.position
                    );
                }
                // The sensor's rebuilt snapshot matches the arm's.
                let rebuilt =
                    WorldSnapshot::from_states(&cat, &config.table, &world.object_states())
                        .unwrap();
                assert_eq!(rebuilt, world.snapshot());
                eprintln!(
                    "seed {seed} {task:?}: {} objects, attempts {}, steps {}+{}, settled {}, hidden {}, partly {}",
                    world.object_states().len(),
                    report.attempts,
                    report.fill_steps,
                    report.settle_steps,
                    report.settled,
                    report.fully_occluded,
                    report.partly_occluded
                );
            }
        }
    }

    #[test]
    fn from_states_round_trips_and_settles() {
        let config = SimConfig::default();
        let cat = Catalogue::embedded().unwrap();
        let kind = cat.find("duplo_2x2/green").unwrap() as u32;
        let states = [ObjectState {
            id: 1,
            kind,
            // Slightly above the table: it falls and rests with its centre at half its height.
            pose: ObjectPose {
                position: [0.0, 0.0, 0.02],
                rotation: [0.0, 0.0, 0.0, 1.0],
            },
            location: Location::OnTable,
        }];
        let mut world = World::from_states(&config, &cat, Task::Clearing, &states).unwrap();
        assert_eq!(world.object_states(), states.to_vec());
        let outcome = world.settle(2000);
        assert!(outcome.asleep && outcome.steps > 0, "{outcome:?}");
        let z = world.object_states()[0].pose.position[2];
        assert!((z - 0.0096).abs() < 1e-3, "resting height {z}");
    }

    #[test]
    fn lifting_an_occluder_reveals_the_red_brick_under_it() {
        let config = SimConfig::default();
        let cat = Catalogue::embedded().unwrap();
        let red = ObjectState::lying(&cat, 1, "duplo_2x4/red", [0.0, 0.0], 0.0, 0.0).unwrap();
        let top = 2.0 * cat.get(red.kind as usize).unwrap().half_extents()[2];
        let blue = ObjectState::lying(&cat, 2, "duplo_2x4/blue", [0.0, 0.0], top, 0.0).unwrap();
        let mut world = World::from_states(&config, &cat, Task::Search, &[red, blue]).unwrap();
        let before = world.scene_report().visibility.clone();
        assert!(world.object_is_fully_red(1) && !world.object_is_fully_red(2));
        assert_eq!(world.red_objects_revealed(&before), 0, "nothing moved yet");
        assert!(world.lift_without_dynamics(2, Location::Away));
        assert_eq!(world.red_objects_revealed(&before), 1);
        assert!(
            !world.lift_without_dynamics(2, Location::Away),
            "already off the table"
        );
        // Nothing else moved: the red brick is where it was.
        assert_eq!(world.object_states()[0], red);
    }
}
