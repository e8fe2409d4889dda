//! Simulated scenes for training and evaluation: scene (task, seed) is generated, rendered
//! (render noise seeded from the scene seed too) and handed to the perception with the
//! simulator's workspace and table height.

use jumble_perception::{Perception, PerceptionOutput};
use jumble_sim::{Catalogue, Frame, Scene, SimConfig, World};
use jumble_types::{Aabb, CameraFrame, Task};
use rand::SeedableRng;
use rand_xoshiro::Xoshiro256PlusPlus;

use crate::LabError;

/// Salt of the render noise of a scene's first frame (the perception's training scenes and
/// every check over scenes render with it, so they see the same frames).
const RENDER_SALT: u64 = 0xF4A3_E5C1_0B1D_2C37;

/// Generate the world of scene (`task`, `seed`) and render its first frame.
pub fn generate_scene(
    sim: &SimConfig,
    catalogue: &Catalogue,
    task: Task,
    seed: u64,
) -> Result<(World, Frame), LabError> {
    let world = Scene::generate(sim, catalogue, task, seed).map_err(|e| LabError::Sim {
        seed,
        message: e.to_string(),
    })?;
    let mut rng = Xoshiro256PlusPlus::seed_from_u64(seed ^ RENDER_SALT);
    let frame = world.camera().render_frame(&world.snapshot(), &mut rng);
    Ok((world, frame))
}

/// Generate the scene for (`task`, `seed`) and render one frame.
pub fn render_scene(
    sim: &SimConfig,
    catalogue: &Catalogue,
    task: Task,
    seed: u64,
) -> Result<Frame, LabError> {
    Ok(generate_scene(sim, catalogue, task, seed)?.1)
}

/// `frame` as the perception sees it: the `workspace` box, and the table at the workspace
/// floor unless `unknown_table` (NaN, so the RANSAC plane is used as for real frames).
pub fn camera_view(frame: &Frame, workspace: Aabb, unknown_table: bool) -> CameraFrame<'_> {
    let table_z = if unknown_table {
        f32::NAN
    } else {
        workspace.min[2]
    };
    frame.view(workspace, table_z)
}

/// The scenes of one simulator configuration, with the catalogue it chooses.
pub struct Scenes {
    sim: SimConfig,
    catalogue: Catalogue,
    workspace: Aabb,
}

impl Scenes {
    /// `first_seed` names the run in the error when the catalogue cannot be loaded.
    pub fn new(sim: &SimConfig, first_seed: u64) -> Result<Scenes, LabError> {
        let catalogue = sim.catalogue.load().map_err(|e| LabError::Sim {
            seed: first_seed,
            message: e.to_string(),
        })?;
        Ok(Scenes {
            sim: sim.clone(),
            catalogue,
            workspace: sim.workspace.aabb(),
        })
    }

    pub fn render(&self, task: Task, seed: u64) -> Result<Frame, LabError> {
        render_scene(&self.sim, &self.catalogue, task, seed)
    }

    /// `frame` as the perception sees it: the workspace box, and the table at the workspace
    /// floor unless `unknown_table` (NaN, so the RANSAC plane is used as for real frames).
    pub fn view<'a>(&self, frame: &'a Frame, unknown_table: bool) -> CameraFrame<'a> {
        camera_view(frame, self.workspace, unknown_table)
    }

    /// Render scene (`task`, `seed`) and run `perception` on it.
    pub fn perceive(
        &self,
        perception: &mut Perception,
        task: Task,
        seed: u64,
        unknown_table: bool,
    ) -> Result<(Frame, PerceptionOutput), LabError> {
        let frame = self.render(task, seed)?;
        let out = perception.process(&self.view(&frame, unknown_table))?;
        Ok((frame, out))
    }
}

/// The progress line's account of one perceived scene.
pub(crate) fn summary(out: &PerceptionOutput) -> String {
    format!(
        "{} patches, {} connections, {:.1} ms",
        out.patches.len(),
        out.connections.len(),
        out.timings.total_ms
    )
}

/// Checks every run over scenes shares: at least one task, and seeds `seed..seed + scenes`
/// that do not overflow. Returns the end of the seed range.
pub(crate) fn check_seed_range(seed: u64, scenes: u32, tasks: &[Task]) -> Result<u64, LabError> {
    if tasks.is_empty() {
        return Err(LabError::Options {
            option: "tasks",
            reason: "at least one task".into(),
        });
    }
    seed.checked_add(scenes as u64).ok_or(LabError::Options {
        option: "seed",
        reason: "seed + scenes overflows".into(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use jumble_perception::truth::patch_majorities;
    use jumble_perception::{NO_PATCH, PlaneSource};

    /// One rendered search scene through the pipeline: pure patches, deterministic output, and
    /// the same result without the table height (RANSAC, as for a replayed unlabelled PCD).
    #[test]
    fn simulated_frame_pure_deterministic_and_replayable() {
        let scenes = Scenes::new(&SimConfig::default(), 4_000_000).expect("embedded catalogue");
        let f = scenes.render(Task::Search, 4_000_000).expect("scene");
        let known = CameraFrame {
            table_z: 0.0,
            ..scenes.view(&f, false)
        };
        let mut p = Perception::with_defaults().expect("shipped model");
        let out = p.process(&known).expect("valid frame");
        assert!(out.patches.len() >= 5, "{} patches", out.patches.len());
        let major = patch_majorities(&out, &f.labels);
        let purity: f64 = major
            .iter()
            .map(|&(_, m, t)| m as f64 / t as f64)
            .sum::<f64>()
            / major.len() as f64;
        assert!(purity > 0.97, "purity {purity}");
        assert!(!out.connections.is_empty());
        let again = p.process(&known).expect("valid frame");
        assert_eq!(again.patch_of_pixel, out.patch_of_pixel);
        assert_eq!(again.pair_probabilities, out.pair_probabilities);
        // No labels, no table height: the RANSAC plane is the table and the patches barely move.
        let replay = p.process(&scenes.view(&f, true)).expect("valid frame");
        let plane = replay.plane.expect("table plane");
        assert_eq!(plane.source, PlaneSource::Ransac);
        assert!(
            plane.offset.abs() < 0.003 && plane.normal[2] > 0.99,
            "{plane:?}"
        );
        let same = replay
            .patch_of_pixel
            .iter()
            .zip(&out.patch_of_pixel)
            .filter(|(a, b)| (**a == NO_PATCH) == (**b == NO_PATCH))
            .count();
        assert!(same as f64 > 0.99 * out.patch_of_pixel.len() as f64);
    }

    /// The same scenes seen by a camera of twice the resolution (and focal length) segment
    /// alike: the pixel-valued parameters scale with the focal length, so the patch count, the
    /// purity and the pair model's view barely change, where unscaled they gave about twice the
    /// patches (and 256-patch truncation at 1280 x 1024).
    #[test]
    fn twice_the_resolution_segments_the_same_scenes_alike() {
        let double = {
            let mut sim = SimConfig::default();
            let c = &mut sim.camera;
            c.width *= 2;
            c.height *= 2;
            let k = &mut c.intrinsics;
            (k.fx, k.fy) = (2.0 * k.fx, 2.0 * k.fy);
            (k.cx, k.cy) = (2.0 * k.cx + 0.5, 2.0 * k.cy + 0.5);
            sim
        };
        let mut p = Perception::with_defaults().expect("shipped model");
        let (mut patches, mut purity) = ([0usize; 2], [0f64; 2]);
        for (k, sim) in [SimConfig::default(), double].iter().enumerate() {
            let scenes = Scenes::new(sim, 4_000_100).expect("embedded catalogue");
            for seed in 4_000_100..4_000_104 {
                let f = scenes.render(Task::Clearing, seed).expect("scene");
                let out = p.process(&scenes.view(&f, false)).expect("valid frame");
                assert_eq!(out.dropped_patches, 0);
                patches[k] += out.patches.len();
                let major = patch_majorities(&out, &f.labels);
                let pure: f64 = major.iter().map(|&(_, m, t)| m as f64 / t as f64).sum();
                purity[k] += pure / major.len() as f64 / 4.0;
            }
        }
        let ratio = patches[1] as f64 / patches[0] as f64;
        assert!((0.8..=1.25).contains(&ratio), "patches {patches:?}");
        assert!(purity[1] > 0.99 && purity[0] > 0.99, "purity {purity:?}");
    }

    /// The household catalogue makes piles the way the bricks do: both tasks' scenes settle
    /// inside the workspace, the search scene holds multi-part objects, and the camera sees
    /// most of the objects.
    #[test]
    fn household_scenes_build_settle_and_render() {
        let sim = SimConfig {
            catalogue: jumble_sim::CatalogueChoice::Household,
            ..SimConfig::default()
        };
        let catalogue = sim.catalogue.load().expect("household catalogue");
        let workspace = sim.workspace.aabb();
        for (task, seed) in [(Task::Clearing, 4_600_000), (Task::Search, 4_600_001)] {
            let world = Scene::generate(&sim, &catalogue, task, seed).expect("a scene");
            assert!(world.scene_report().settled, "{task:?} settles");
            let states = world.object_states();
            assert!(states.len() >= 8, "{task:?}: {} objects", states.len());
            assert_eq!(world.objects_on_table(), states.len());
            for state in &states {
                let p = state.pose.position;
                assert!(
                    (0..3).all(|k| workspace.min[k] <= p[k] && p[k] <= workspace.max[k]),
                    "{task:?} object {} at {p:?}",
                    state.id
                );
            }
            let multi_part = states
                .iter()
                .filter(|s| {
                    catalogue
                        .get(s.kind as usize)
                        .is_some_and(|k| k.is_compound())
                })
                .count();
            match task {
                Task::Clearing => assert_eq!(multi_part, 0),
                Task::Search => assert!(multi_part > 0),
            }
            let frame = Scenes::new(&sim, seed)
                .expect("scenes")
                .render(task, seed)
                .expect("frame");
            let mut seen: Vec<u16> = frame.labels.iter().copied().filter(|&l| l != 0).collect();
            seen.sort_unstable();
            seen.dedup();
            assert!(
                2 * seen.len() >= states.len(),
                "{task:?}: {} of {} objects seen",
                seen.len(),
                states.len()
            );
        }
    }
}
