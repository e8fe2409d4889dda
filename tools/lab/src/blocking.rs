//! Does the planner's blocked-way test ([`jumble_grasp::ObstacleIndex::is_blocked`]) say what
//! the simulated arm does? On simulated scenes, with ground-truth patches (one per visible
//! object, so a hypothesis is an object and perception errors do not enter), every object the
//! planner would grasp (its synthesized grasp fits the gripper) gets the planner's verdict and
//! the arm's: the same grasp executed, with the opening control would command, on a copy of the
//! scene's world. The arm "blocks" when a finger could not come down.

use std::ops::Range;

use jumble_grasp::{BlockingConfig, GraspModel, GraspModelConfig, ObstacleIndex, PatchCloud};
use jumble_sim::{GraspEffect, GraspFailure, GraspRequest, Scene, SimConfig, World};
use jumble_types::{Destination, Task};
use rand::SeedableRng;
use rand_xoshiro::Xoshiro256PlusPlus;
use serde::Serialize;

use crate::LabError;

/// The opening control adds to a grasp's width (its default `opening_margin`).
pub const OPENING_MARGIN: f32 = 0.006;

/// The confusion table of "the planner says blocked" against "the arm reports Blocked".
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct Agreement {
    /// Both say blocked.
    pub both_blocked: u32,
    /// The planner says blocked, the arm came down (possibly pushing something aside).
    pub planner_only: u32,
    /// The planner says free, a finger was stopped.
    pub arm_only: u32,
    /// Both say free.
    pub neither: u32,
    /// Grasps the arm refused (e.g. outside its workspace): no verdict.
    pub refused: u32,
    /// Grasps on whose way down the fingers pushed something aside.
    pub pushed: u32,
    /// Of `planner_only`, the grasps whose fingers came down but closed on another object than
    /// the target (the planner's test also counts another hypothesis between the fingers).
    pub planner_only_on_another: u32,
}

impl Agreement {
    pub fn add(&mut self, planner_blocked: bool, arm_blocked: bool) {
        match (planner_blocked, arm_blocked) {
            (true, true) => self.both_blocked += 1,
            (true, false) => self.planner_only += 1,
            (false, true) => self.arm_only += 1,
            (false, false) => self.neither += 1,
        }
    }

    pub fn merge(&mut self, other: &Agreement) {
        self.both_blocked += other.both_blocked;
        self.planner_only += other.planner_only;
        self.arm_only += other.arm_only;
        self.neither += other.neither;
        self.refused += other.refused;
        self.pushed += other.pushed;
        self.planner_only_on_another += other.planner_only_on_another;
    }

    /// Grasps with both verdicts.
    pub fn judged(&self) -> u32 {
        self.both_blocked + self.planner_only + self.arm_only + self.neither
    }

    /// Share of grasps on which the two agree (NaN when none was judged).
    pub fn agreement(&self) -> f64 {
        f64::from(self.both_blocked + self.neither) / f64::from(self.judged())
    }

    /// The table as markdown rows.
    pub fn to_markdown(&self) -> String {
        format!(
            "| | arm: blocked | arm: came down |\n|---|---|---|\n\
             | planner: blocked | {} | {} |\n| planner: free | {} | {} |\n\n\
             agreement {:.1} % of {} grasps ({} refused by the arm; on {} the fingers pushed \
             something aside; of the {} the planner alone calls blocked, the fingers closed on \
             another object than the target on {})\n",
            self.both_blocked,
            self.planner_only,
            self.arm_only,
            self.neither,
            100.0 * self.agreement(),
            self.judged(),
            self.refused,
            self.pushed,
            self.planner_only,
            self.planner_only_on_another
        )
    }
}

/// The agreement over the scenes of `task` with simulator seeds `seeds`, the planner's test
/// set up by `blocking`.
pub fn blocking_agreement(
    sim: &SimConfig,
    blocking: &BlockingConfig,
    task: Task,
    seeds: Range<u64>,
) -> Result<Agreement, LabError> {
    let catalogue = sim.catalogue.load().map_err(|e| LabError::Sim {
        seed: seeds.start,
        message: e.to_string(),
    })?;
    let mut total = Agreement::default();
    for seed in seeds {
        let world = Scene::generate(sim, &catalogue, task, seed).map_err(|e| LabError::Sim {
            seed,
            message: e.to_string(),
        })?;
        total.merge(&world_agreement(&world, blocking, seed)?);
    }
    Ok(total)
}

/// The agreement on one world, its frame rendered with noise seeded by `seed`.
pub fn world_agreement(
    world: &World,
    blocking: &BlockingConfig,
    seed: u64,
) -> Result<Agreement, LabError> {
    let sim_error = |message: String| LabError::Sim { seed, message };
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed ^ 0xF4A3_E5C1_0B1D_2C37);
    let frame = world.camera().render_frame(&world.snapshot(), &mut rng);
    // Ground-truth patches: the world-frame points of each visible object.
    let mut by_label: std::collections::BTreeMap<u16, Vec<[f32; 3]>> = Default::default();
    for (p, &label) in frame.points.iter().zip(&frame.labels) {
        if label != 0 && p.is_valid() {
            let point = frame.world_from_camera.transform_point(p.xyz());
            by_label.entry(label).or_default().push(point);
        }
    }
    let mut points = Vec::new();
    let mut ranges = Vec::new();
    for patch in by_label.values() {
        let start = points.len() as u32;
        points.extend_from_slice(patch);
        ranges.push(start..points.len() as u32);
    }
    let cloud = PatchCloud::new(&points, &ranges).map_err(|e| sim_error(e.to_string()))?;
    let config = GraspModelConfig {
        blocking: blocking.clone(),
        ..GraspModelConfig::default()
    };
    let model = GraspModel::new(config).map_err(|e| sim_error(e.to_string()))?;
    let index = ObstacleIndex::build(&cloud, &model.config().blocking);
    let mut synthesizer = model.synthesizer();
    let table_z = world.config().workspace.min[2];
    let mut agreement = Agreement::default();
    let labels: Vec<u16> = by_label.keys().copied().collect();
    for (patch, &target) in (0u32..).zip(&labels) {
        let Ok(grasp) = synthesizer.synthesize(&cloud, &[patch], table_z) else {
            continue;
        };
        let candidate = grasp.candidate;
        if !model.fits_gripper(&candidate) {
            continue;
        }
        let planner = index
            .is_blocked(&candidate, &[patch])
            .map_err(|e| sim_error(e.to_string()))?;
        let request = GraspRequest {
            centre: candidate.centre,
            yaw: candidate.yaw,
            opening: (candidate.width + OPENING_MARGIN).min(world.config().arm.max_opening),
            grasp_z: candidate.grasp_height,
            destination: Destination::Away,
        };
        let mut copy = World::from_states(
            world.config(),
            world.catalogue(),
            world.task(),
            &world.object_states(),
        )
        .map_err(|e| sim_error(e.to_string()))?;
        let result = copy.execute_grasp(&request, &mut rng);
        if result.pushed > 0 {
            agreement.pushed += 1;
        }
        let another = match result.effect {
            GraspEffect::Failed(GraspFailure::TwoObjects { .. }) => true,
            GraspEffect::Failed(
                GraspFailure::NotClamped { object }
                | GraspFailure::TooThin { object }
                | GraspFailure::Slipped { object },
            ) => object != target,
            GraspEffect::Lifted => result.moved_object != Some(target),
            _ => false,
        };
        match result.effect {
            GraspEffect::Refused(_) => agreement.refused += 1,
            GraspEffect::Failed(GraspFailure::Blocked { .. }) => agreement.add(planner, true),
            _ => {
                agreement.add(planner, false);
                if planner && another {
                    agreement.planner_only_on_another += 1;
                }
            }
        }
    }
    Ok(agreement)
}

#[cfg(test)]
mod tests {
    use super::*;
    use jumble_sim::{Catalogue, ObjectState};

    /// A brick lying at `position`, its long side along y.
    fn lying(cat: &Catalogue, id: u16, name: &str, position: [f32; 2]) -> ObjectState {
        let yaw = std::f32::consts::FRAC_PI_2;
        ObjectState::lying(cat, id, name, position, 0.0, yaw).expect("kind")
    }

    /// Two Duplo 2x4 side by side, long in y (across the camera's view), each grasped across its 32 mm (fingers' inner
    /// faces 3 mm and outer faces 11 mm beyond the contacts, the flat end of the tip 6 to 8 mm
    /// beyond them): touching, each lands squarely on the other; 9.5 mm apart, only the bevel
    /// meets the other's edge and pushes it; 38 mm apart, nothing is in the way.
    #[test]
    fn the_planner_and_the_arm_agree_on_neighbours_beside_a_brick() {
        let cat = Catalogue::embedded().expect("catalogue");
        let sim = SimConfig::default();
        let cases = [
            (
                0.032,
                Agreement {
                    both_blocked: 2,
                    ..Agreement::default()
                },
            ),
            (
                0.0415,
                Agreement {
                    neither: 2,
                    pushed: 2,
                    ..Agreement::default()
                },
            ),
            (
                0.070,
                Agreement {
                    neither: 2,
                    ..Agreement::default()
                },
            ),
        ];
        for (offset, want) in cases {
            let states = [
                lying(&cat, 1, "duplo_2x4/red", [-0.5 * offset, 0.0]),
                lying(&cat, 2, "duplo_2x4/blue", [0.5 * offset, 0.0]),
            ];
            let world = World::from_states(&sim, &cat, Task::Clearing, &states).expect("world");
            let got = world_agreement(&world, &BlockingConfig::default(), 7).expect("agreement");
            assert_eq!(got, want, "bricks {offset} m apart (centres)");
        }
    }
}
