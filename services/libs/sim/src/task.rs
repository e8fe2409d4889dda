//! Episodes of the two tasks of the paper's Sec. VI, scored with the shared reward rule.
//!
//! This module owns an episode's bookkeeping (moves, successes, reward, its end). It reads the
//! [`World`] and the arm's [`GraspResult`]; neither of them knows about episodes.

use serde::{Deserialize, Serialize};

use jumble_types::{Destination, Task};

use crate::arm::GraspResult;
use crate::catalogue::{ObjectKind, Redness};
use crate::config::EpisodeConfig;
use crate::world::World;

/// The simulator's score for putting an object of `kind` at `destination`: the shared rule
/// [`jumble_types::reward`], with the object's redness from the catalogue.
pub fn reward(task: Task, kind: &ObjectKind, destination: Destination) -> i32 {
    jumble_types::reward(task, kind.redness() == Redness::FullyRed, destination)
}

/// Bookkeeping of one episode: steps, reward, end.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Episode {
    pub task: Task,
    pub max_moves: u32,
    /// Grasp commands executed so far, whatever their outcome (one time step each).
    pub moves: u32,
    pub successes: u32,
    pub total_reward: i32,
}

impl Episode {
    pub fn new(task: Task, config: &EpisodeConfig) -> Episode {
        let max_moves = match task {
            Task::Clearing => config.clearing_max_moves,
            Task::Search => config.search_max_moves,
        };
        Episode {
            task,
            max_moves,
            moves: 0,
            successes: 0,
            total_reward: 0,
        }
    }

    /// Account for one executed grasp on `world` (after `execute_grasp` returned `result`);
    /// returns this step's reward.
    pub fn record(&mut self, world: &World, result: &GraspResult) -> i32 {
        self.moves += 1;
        let Some(id) = result.moved_object else {
            return 0;
        };
        let Some(state) = world.object_states().into_iter().find(|s| s.id == id) else {
            return 0;
        };
        let Some(kind) = world.catalogue().get(state.kind as usize) else {
            return 0;
        };
        let Some(destination) = state.location.destination() else {
            return 0;
        };
        self.successes += 1;
        let r = reward(self.task, kind, destination);
        self.total_reward += r;
        r
    }

    /// Over when the move budget is spent, the table is empty (clearing) or no fully red
    /// object is left on the table (search; uses ground truth, for evaluation).
    pub fn is_done(&self, world: &World) -> bool {
        self.moves >= self.max_moves
            || match self.task {
                Task::Clearing => world.objects_on_table() == 0,
                Task::Search => world.red_objects_on_table() == 0,
            }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::arm::{GraspEffect, GraspRequest};
    use crate::catalogue::Catalogue;
    use crate::config::SimConfig;
    use crate::snapshot::{ObjectPose, ObjectState};
    use jumble_types::Location;
    use rand::SeedableRng;
    use rand_xoshiro::Xoshiro256PlusPlus;

    #[test]
    fn rewards_per_task() {
        let cat = Catalogue::embedded().unwrap();
        let kind = |name: &str| cat.get(cat.find(name).unwrap()).unwrap();
        let red = kind("duplo_2x2/red");
        let partly = kind("red_duplo_2x2_on_blue_duplo_2x4");
        let blue = kind("duplo_2x2/blue");
        let red_compound = kind("red_duplo_2x2_on_red_duplo_2x4");
        for k in [red, partly, blue] {
            assert_eq!(reward(Task::Clearing, k, Destination::Away), 1);
            assert_eq!(reward(Task::Search, k, Destination::GreenBox), 0);
        }
        assert_eq!(reward(Task::Search, red, Destination::RedBox), 1);
        assert_eq!(reward(Task::Search, red_compound, Destination::RedBox), 1);
        assert_eq!(reward(Task::Search, partly, Destination::RedBox), -1);
        assert_eq!(reward(Task::Search, blue, Destination::RedBox), -1);
    }

    #[test]
    fn episode_counts_moves_and_ends() {
        let mut config = SimConfig::default();
        config.success.unoccluded = 1.0;
        config.success.fully_occluded = 1.0;
        let cat = Catalogue::embedded().unwrap();
        // A Duplo 2x2 lying flat on the table at (x, 0).
        let brick = |id, name: &str, x| ObjectState {
            id,
            kind: cat.find(name).unwrap() as u32,
            pose: ObjectPose {
                position: [x, 0.0, 0.0096],
                rotation: [0.0, 0.0, 0.0, 1.0],
            },
            location: Location::OnTable,
        };
        let states = [
            brick(1, "duplo_2x2/red", 0.0),
            brick(2, "duplo_2x2/blue", 0.1),
        ];
        let mut world = World::from_states(&config, &cat, Task::Search, &states).unwrap();
        let mut episode = Episode::new(Task::Search, &config.episode);
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(3);
        assert!(!episode.is_done(&world));
        let grasp = |x: f32, destination| GraspRequest {
            centre: [x, 0.0, 0.01],
            yaw: 0.0,
            opening: 0.04,
            grasp_z: 0.005,
            destination,
        };
        // The blue brick into the red box costs a point; a miss earns nothing.
        let result = world.execute_grasp(&grasp(0.1, Destination::RedBox), &mut rng);
        assert_eq!(result.effect, GraspEffect::Lifted);
        assert_eq!(episode.record(&world, &result), -1);
        let result = world.execute_grasp(&grasp(-0.1, Destination::RedBox), &mut rng);
        assert!(!result.is_success());
        assert_eq!(episode.record(&world, &result), 0);
        assert!(!episode.is_done(&world));
        let result = world.execute_grasp(&grasp(0.0, Destination::RedBox), &mut rng);
        assert_eq!(episode.record(&world, &result), 1);
        assert_eq!(
            (episode.moves, episode.successes, episode.total_reward),
            (3, 2, 0)
        );
        assert!(episode.is_done(&world), "no red object left");
    }
}
