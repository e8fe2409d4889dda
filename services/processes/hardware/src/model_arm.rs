//! The model world's arm (`[sim] world = "model"`): the planner's own grasp model decides every
//! grasp, evaluated on the ground-truth composition of what the camera sees.
//!
//! This is the paper's simulated search (Fig. 15, "simulated dynamics and observation
//! probabilities") in jumble's terms. Beside the physics arm it tells planning quality and
//! model mismatch apart: a policy that loses here loses on its own model.
//!
//! Per grasp, the world is rendered (with the step's camera noise) and its ground-truth labels
//! make one patch per visible object, with the borders the sampler's oracle perception gives
//! them ([`jumble_perception::patches`]). Each object is one hypothesis of the true composition,
//! and its PCA grasp (the planner's synthesis) gives its projected footprint. The commanded
//! grasp then acts on the object it has the highest Fig. 8 quality on (none: it closes on
//! nothing), and, as the planner's model has it:
//!
//! 1. it is blocked when another object is in the fingers' way (the model's blocked-way test);
//! 2. otherwise success is drawn with the model's probability: quality x logistic(the object's
//!    border occlusion, the grasp's width, quality, whether the object fits between the fingers
//!    opened for the grasp), 0 for a width the gripper cannot hold. A failed draw on an object
//!    that does not fit is reported as such, any other as a slip.
//!
//! On success the object leaves the table and nothing else moves (the model has no pile
//! dynamics); on failure nothing moves at all.

use jumble_grasp::{
    ConfigError, GraspModel, GraspModelConfig, ObstacleIndex, PatchBorder, PatchCloud,
    hypothesis_occlusion,
};
use jumble_perception::NO_PATCH;
use jumble_perception::patches::build_patches;
use jumble_sim::{GraspEffect, GraspFailure, GraspRequest, GraspResult, World};
use jumble_types::messages::Grasp;
use jumble_types::{InstanceLabel, Location};
use rand::Rng;
use std::ops::Range;

/// Objects with fewer visible points than this are not in the composition (the sampler's
/// default `min_patch_points`: what the planner could ever see as a hypothesis).
const MIN_OBJECT_POINTS: usize = 20;

/// The model world's arm: the planner's grasp model on the true composition.
pub struct ModelArm {
    model: GraspModel,
}

/// The true composition of one frame: one patch per visible object.
struct Truth {
    /// Each patch's border counts, for its occlusion.
    borders: Vec<PatchBorder>,
    /// The object of each patch.
    objects: Vec<InstanceLabel>,
    points: Vec<[f32; 3]>,
    ranges: Vec<Range<u32>>,
}

impl ModelArm {
    pub fn new(config: GraspModelConfig) -> Result<ModelArm, ConfigError> {
        Ok(ModelArm {
            model: GraspModel::new(config)?,
        })
    }

    /// Execute `grasp` (the planner's, as commanded: its width is the width it was made for)
    /// with the fingers opened as `request` says. Refused requests leave the world as it was.
    pub fn execute<R: Rng + ?Sized>(
        &self,
        world: &mut World,
        grasp: &Grasp,
        request: &GraspRequest,
        rng: &mut R,
    ) -> GraspResult {
        if let Err(rejection) = world.check_grasp(request) {
            return GraspResult::unmoved(GraspEffect::Refused(rejection), 0.0, 0.0);
        }
        let truth = Truth::seen(world, rng);
        self.outcome(&truth, grasp, request, world, rng)
    }

    /// What the model says the grasp does on the true composition, with the closing width (the
    /// object's extent once clamped, the opening when the fingers never closed, 0 on nothing)
    /// and the success probability of the draw (0 when it was not reached). A lift is carried
    /// out on `world`.
    fn outcome<R: Rng + ?Sized>(
        &self,
        truth: &Truth,
        grasp: &Grasp,
        request: &GraspRequest,
        world: &mut World,
        rng: &mut R,
    ) -> GraspResult {
        let unmoved = GraspResult::unmoved;
        let unclosed = |f| unmoved(GraspEffect::Failed(f), request.opening, 0.0);
        let empty = GraspEffect::Failed(GraspFailure::Empty);
        let Ok(cloud) = PatchCloud::new(&truth.points, &truth.ranges) else {
            return unmoved(empty, 0.0, 0.0);
        };
        let candidate = jumble_grasp::wire::candidate_of(grasp);
        let table_z = world.config().workspace.min[2];
        let mut synthesizer = self.model.synthesizer();
        let target = (0..truth.objects.len() as u32)
            .filter_map(|k| {
                let own = synthesizer.synthesize(&cloud, &[k], table_z).ok()?;
                let quality = self.model.grasp_quality(&candidate, &own);
                (quality > 0.0).then_some((k, quality, own))
            })
            .max_by(|a, b| a.1.total_cmp(&b.1));
        let Some((k, quality, own)) = target else {
            return unmoved(empty, 0.0, 0.0);
        };
        let object = truth.objects[k as usize];
        let index = ObstacleIndex::build(&cloud, &self.model.config().blocking);
        let mut blockers = Vec::new();
        if !index
            .blocking_patches(&candidate, &[k], &mut blockers)
            .unwrap_or(false)
        {
            // Non-finite grasp geometry: blocked whatever moves.
            return unclosed(GraspFailure::Blocked { object });
        }
        if let Some(&b) = blockers.first() {
            let blocker = truth.objects[b as usize];
            return unclosed(GraspFailure::Blocked { object: blocker });
        }
        let occlusion = hypothesis_occlusion(&[k], &truth.borders, &[]).unwrap_or(1.0);
        let fits = self.model.fits(&candidate, &own);
        let probability = self.model.success_of(quality, occlusion, grasp.width, fits);
        let extent = truth.extent_along(k, grasp.yaw).min(request.opening);
        // `random::<f32>()` is in [0, 1): probability 1 always succeeds, 0 never does.
        if rng.random::<f32>() >= probability {
            let failure = if fits {
                GraspFailure::Slipped { object }
            } else {
                GraspFailure::DoesNotFit { object }
            };
            let closing = if fits { extent } else { request.opening };
            return unmoved(GraspEffect::Failed(failure), closing, probability);
        }
        let destination = Location::from(request.destination);
        if !world.lift_without_dynamics(object, destination) {
            // The labels came from this world's objects, so this cannot happen; fail safe.
            return unmoved(empty, extent, probability);
        }
        GraspResult {
            moved_object: Some(object),
            ..unmoved(GraspEffect::Lifted, extent, probability)
        }
    }
}

impl Truth {
    /// The objects of a frame rendered from `world` now, as the oracle perception sees them.
    fn seen<R: Rng + ?Sized>(world: &World, rng: &mut R) -> Truth {
        let frame = world.camera().render_frame(&world.snapshot(), rng);
        let workspace = world.config().workspace.aabb();
        let view = frame.view(workspace, workspace.min[2]);
        // Label 0 is the table; object `o` is patch id `o - 1` (as the oracle perception has it).
        let patch_of_pixel: Vec<u16> = frame
            .labels
            .iter()
            .map(|&o| if o == 0 { NO_PATCH } else { o - 1 })
            .collect();
        let set = build_patches(&view, &patch_of_pixel, MIN_OBJECT_POINTS);
        let objects = set
            .patches
            .iter()
            .map(|p| {
                let pixel = set.points[p.point_start as usize].pixel as usize;
                frame.labels[pixel]
            })
            .collect();
        let points = set.points.iter().map(|p| p.xyz).collect();
        let ranges = set.patches.iter().map(|p| p.point_range()).collect();
        Truth {
            borders: jumble_grasp::wire::patch_borders(&set.patches),
            objects,
            points,
            ranges,
        }
    }

    /// The visible extent of object patch `k` along the closing direction `yaw`, metres.
    fn extent_along(&self, k: u32, yaw: f32) -> f32 {
        let (c, s) = (yaw.cos(), yaw.sin());
        let range = self.ranges[k as usize].clone();
        let (lo, hi) = self.points[range.start as usize..range.end as usize]
            .iter()
            .map(|p| p[0] * c + p[1] * s)
            .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), d| {
                (lo.min(d), hi.max(d))
            });
        if lo.is_finite() { hi - lo } else { 0.0 }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use jumble_sim::{Catalogue, ObjectState, SimConfig};
    use jumble_types::{Destination, Task};
    use rand::SeedableRng;
    use rand_xoshiro::Xoshiro256PlusPlus;
    use std::f32::consts::FRAC_PI_2;

    /// A duplo 2x4 brick lying flat at `xy`, its long (64 mm) side along x.
    fn brick(cat: &Catalogue, id: u16, xy: [f32; 2]) -> ObjectState {
        ObjectState::lying(cat, id, "duplo_2x4/red", xy, 0.0, 0.0).expect("the catalogue has it")
    }

    /// A grasp at `xy` closing along `yaw` on a `width` grasp, 7 mm below the brick's top, and
    /// the request that opens the fingers `opening` wide.
    fn grasp(xy: [f32; 2], yaw: f32, width: f32, opening: f32) -> (Grasp, GraspRequest) {
        let grasp_z = 0.019 - 0.007;
        let grasp = Grasp {
            centre: [xy[0], xy[1], 0.019],
            yaw,
            width,
            grasp_z,
        };
        let request = GraspRequest {
            centre: grasp.centre,
            yaw,
            opening,
            grasp_z,
            destination: Destination::Away,
        };
        (grasp, request)
    }

    /// A grasp model under which a clean grasp always holds.
    fn certain_model() -> ModelArm {
        let mut config = GraspModelConfig::default();
        config.occlusion.intercept = 40.0;
        ModelArm::new(config).expect("model")
    }

    fn world(states: &[ObjectState]) -> World {
        let cat = Catalogue::embedded().expect("catalogue");
        World::from_states(&SimConfig::default(), &cat, Task::Clearing, states).expect("world")
    }

    #[test]
    fn a_clean_grasp_lifts_its_object_and_nothing_else_moves() {
        let cat = Catalogue::embedded().expect("catalogue");
        let states = [brick(&cat, 1, [0.0, -0.02]), brick(&cat, 2, [0.0, 0.06])];
        let mut world = world(&states);
        let (g, request) = grasp([0.0, -0.02], FRAC_PI_2, 0.032, 0.038);
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(1);
        let result = certain_model().execute(&mut world, &g, &request, &mut rng);
        assert_eq!(result.effect, GraspEffect::Lifted, "{result:?}");
        assert_eq!(result.moved_object, Some(1));
        // The model's quality: the visible centroid is a little off the grasp centre.
        assert!(result.success_probability > 0.9, "{result:?}");
        let after = world.object_states();
        assert_eq!(after[0].location, Location::Away);
        assert_eq!(after[1], states[1], "the other brick did not move");
    }

    #[test]
    fn the_outcome_is_drawn_with_the_models_probability() {
        let cat = Catalogue::embedded().expect("catalogue");
        let states = [brick(&cat, 1, [0.0, 0.0])];
        let arm = ModelArm::new(GraspModelConfig::default()).expect("model");
        let (g, request) = grasp([0.0, 0.0], FRAC_PI_2, 0.032, 0.038);
        let mut lifted = 0;
        let mut probability = 0.0;
        for seed in 0..200 {
            let mut world = world(&states);
            let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed);
            let result = arm.execute(&mut world, &g, &request, &mut rng);
            probability = result.success_probability;
            match result.effect {
                GraspEffect::Lifted => lifted += 1,
                GraspEffect::Failed(GraspFailure::Slipped { object: 1 }) => {}
                other => panic!("an unoccluded brick either lifts or slips: {other:?}"),
            }
        }
        assert!(probability > 0.3 && probability < 0.99, "{probability}");
        let share = f64::from(lifted) / 200.0;
        // Binomial(200, p): four standard deviations are at most 0.15.
        assert!(
            (share - f64::from(probability)).abs() < 0.15,
            "{share} vs {probability}"
        );
    }

    #[test]
    fn an_object_wider_than_the_open_fingers_fails_as_the_model_says() {
        let cat = Catalogue::embedded().expect("catalogue");
        let mut world = world(&[brick(&cat, 1, [0.0, 0.0])]);
        // Closing along the brick's 64 mm side on a 32 mm grasp: the fingers open 38 mm.
        let (g, request) = grasp([0.0, 0.0], 0.0, 0.032, 0.038);
        let mut config = GraspModelConfig::default();
        config.occlusion.intercept = 40.0;
        config.quality.unfit = -80.0;
        let arm = ModelArm::new(config).expect("model");
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(1);
        let result = arm.execute(&mut world, &g, &request, &mut rng);
        assert_eq!(
            result.effect,
            GraspEffect::Failed(GraspFailure::DoesNotFit { object: 1 })
        );
        assert!(result.success_probability < 1e-6, "{result:?}");
        assert_eq!(world.object_states()[0].location, Location::OnTable);
        // The same grasp across the brick's 32 mm side fits and lifts it.
        let (g, request) = grasp([0.0, 0.0], FRAC_PI_2, 0.032, 0.038);
        let result = arm.execute(&mut world, &g, &request, &mut rng);
        assert_eq!(result.effect, GraspEffect::Lifted, "{result:?}");
    }

    #[test]
    fn a_neighbour_in_the_fingers_way_blocks_and_empty_space_holds_nothing() {
        let cat = Catalogue::embedded().expect("catalogue");
        // 34 mm between the centres along y: a finger beside brick 1 comes down on brick 2.
        let states = [brick(&cat, 1, [0.0, -0.017]), brick(&cat, 2, [0.0, 0.017])];
        let mut world = world(&states);
        let arm = certain_model();
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(1);
        let (g, request) = grasp([0.0, -0.017], FRAC_PI_2, 0.032, 0.038);
        let result = arm.execute(&mut world, &g, &request, &mut rng);
        assert_eq!(
            result.effect,
            GraspEffect::Failed(GraspFailure::Blocked { object: 2 })
        );
        let (g, request) = grasp([0.12, 0.1], FRAC_PI_2, 0.032, 0.038);
        let result = arm.execute(&mut world, &g, &request, &mut rng);
        assert_eq!(result.effect, GraspEffect::Failed(GraspFailure::Empty));
        assert_eq!(world.object_states(), states.to_vec(), "nothing moved");
    }
}
