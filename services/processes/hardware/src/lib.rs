//! The hardware adapter process: the server of `arm/grasp`.
//!
//! The embedded default is the simulated arm acting on the physics world of `jumble-sim`; it
//! also serves `sim/episode` (new scenes for the experiment runner) and publishes `sim/world`
//! after every settled step. Without a scene (no episode was requested, as when the sensor
//! replays a recording) it rejects every command with that reason. A real arm driver replaces
//! this process behind the same request/response contract: it must re-check every command
//! exactly as [`check_command`] does.
//!
//! The world state is persisted after every step (atomically), so a restarted process carries on
//! with the same pile, and a command id it already executed is answered from its record instead
//! of being executed twice.

mod model_arm;

pub use model_arm::ModelArm;

use anyhow::Context;
use jumble_grasp::GraspModelConfig;
use jumble_ipc::{self as ipc, IpcContext, Output, Process};
use jumble_sim::{
    Catalogue, GraspEffect, GraspFailure, GraspRejection, GraspRequest, ObjectState, Scene,
    SimConfig, World, WorldKind,
};
use jumble_types::messages::{
    EpisodeReply, EpisodeRequest, GraspCommand, GraspOutcome, WIRE_VERSION, WorldHeader,
    WorldObject, encode_reason,
};
use jumble_types::services::{self, Deployment};
use jumble_types::time::monotonic_ns;
use jumble_types::{Destination, GraspStatus, Task};
use rand::SeedableRng;
use rand_xoshiro::Xoshiro256PlusPlus;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

pub struct HardwareArgs {
    pub deployment: Deployment,
    pub sim: SimConfig,
    pub catalogue: Catalogue,
    /// The planner's grasp model: the model world's arm (`[sim] world = "model"`) decides
    /// grasps with it.
    pub grasp: GraspModelConfig,
    pub run_dir: PathBuf,
}

/// The simulated world's state in the run directory, and its last good copy.
const STATE_FILE: &str = "world_state.json";
const STATE_BACKUP_FILE: &str = "world_state.backup.json";

/// What survives a restart of the hardware process.
#[derive(Clone, Debug, Serialize, Deserialize)]
struct PersistedWorld {
    episode: u32,
    seed: u64,
    task: Task,
    step: u32,
    world_seq: u64,
    states: Vec<ObjectState>,
    /// Outcomes of executed command ids of this episode.
    executed: BTreeMap<u64, PersistedOutcome>,
    /// SHA-256 (hex) of this state written without it: a file that does not match was
    /// damaged after it was written. Absent in files written before it was recorded.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    checksum: Option<String>,
}

impl PersistedWorld {
    fn digest(&self) -> anyhow::Result<String> {
        use sha2::{Digest, Sha256};
        let unsigned = PersistedWorld {
            checksum: None,
            ..self.clone()
        };
        let text = serde_json::to_string(&unsigned)?;
        Ok(Sha256::digest(text.as_bytes())
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect())
    }

    /// The state as written: with its checksum.
    fn to_signed_json(&self) -> anyhow::Result<String> {
        let signed = PersistedWorld {
            checksum: Some(self.digest()?),
            ..self.clone()
        };
        Ok(serde_json::to_string(&signed)?)
    }

    /// Parse a written state and check its checksum.
    fn from_signed_json(text: &str) -> anyhow::Result<PersistedWorld> {
        let p: PersistedWorld = serde_json::from_str(text).context("not a world state")?;
        if let Some(written) = &p.checksum {
            let actual = p.digest()?;
            anyhow::ensure!(
                *written == actual,
                "checksum mismatch (written {written}, content {actual}): damaged after writing"
            );
        }
        Ok(p)
    }
}

#[derive(Clone, Copy, Debug, Serialize, Deserialize)]
struct PersistedOutcome {
    status: u8,
    closing_width: f32,
    moved_object: u32,
    reward: f32,
    /// Fully red objects this grasp revealed (ground truth, [`World::red_objects_revealed`]):
    /// a non-red object was lifted and a red one became visible. Absent in state files written
    /// before it was recorded.
    #[serde(default)]
    revealed_red: u32,
}

/// One object of a `sim/world` message.
/// The `sim/world` message of a persisted state, stamped `settled_ns`.
fn world_message_of(p: &PersistedWorld, settled_ns: u64) -> (WorldHeader, Vec<WorldObject>) {
    let header = WorldHeader {
        version: WIRE_VERSION,
        episode: p.episode,
        step: p.step,
        task: p.task.code(),
        world_seq: p.world_seq,
        settled_ns,
        scene_seed: p.seed,
    };
    (header, p.states.iter().map(world_object).collect())
}

fn world_object(s: &ObjectState) -> WorldObject {
    WorldObject {
        id: s.id as u32,
        kind: s.kind,
        position: s.pose.position,
        rotation: s.pose.rotation,
        location: s.location.code(),
        _pad: [0; 3],
    }
}

/// The arm's own re-check of a command, independent of what control checked: finite numbers,
/// inside the workspace box, opening within the gripper's range. `Err` = rejected, with a reason.
pub fn check_command(command: &GraspCommand, sim: &SimConfig) -> Result<(), String> {
    command
        .validate()
        .map_err(|e| format!("malformed command: {e}"))?;
    let ws = sim.workspace.aabb();
    let g = &command.grasp;
    if !ws.contains([
        g.centre[0],
        g.centre[1],
        ws.min[2].max(g.centre[2].min(ws.max[2])),
    ]) || g.grasp_z < ws.min[2]
        || g.grasp_z > ws.max[2]
    {
        return Err(format!(
            "grasp at ({:.3}, {:.3}) z {:.3} is outside the workspace",
            g.centre[0], g.centre[1], g.grasp_z
        ));
    }
    if command.opening > sim.arm.max_opening {
        return Err(format!(
            "opening {:.3} m exceeds the gripper's {:.3} m",
            command.opening, sim.arm.max_opening
        ));
    }
    Ok(())
}

fn describe_failure(f: &GraspFailure) -> String {
    match f {
        GraspFailure::Blocked { object } => format!("finger blocked by object {object}"),
        GraspFailure::Empty => "closed on nothing".into(),
        GraspFailure::NotClamped { object } => {
            format!("object {object} touched by one finger only")
        }
        GraspFailure::TwoObjects { first, second } => {
            format!("closed on two objects {first} and {second}")
        }
        GraspFailure::TooThin { object } => format!("object {object} too thin to hold"),
        GraspFailure::Slipped { object } => format!("object {object} slipped"),
        GraspFailure::DoesNotFit { object } => {
            format!("object {object} is wider than the opening")
        }
    }
}

fn describe_rejection(r: &GraspRejection) -> String {
    match r {
        GraspRejection::NotFinite => "non-finite command".into(),
        GraspRejection::OutsideWorkspace => "outside the workspace".into(),
        GraspRejection::HeightOutOfRange => "grasp height out of range".into(),
        GraspRejection::OpeningOutOfRange {
            opening,
            max_opening,
        } => {
            format!("opening {opening:.3} m out of range (max {max_opening:.3} m)")
        }
    }
}

/// Why a command is rejected when no episode has given the simulated arm a scene.
const NO_SCENE: &str = "no simulated scene: no episode started (a replay has none)";

struct SimArm {
    sim: SimConfig,
    /// `Some` in the model world: grasps are decided by the grasp model, not by physics.
    model_arm: Option<ModelArm>,
    catalogue: Catalogue,
    state_path: PathBuf,
    world: Option<World>,
    persisted: Option<PersistedWorld>,
}

impl SimArm {
    fn load(
        sim: SimConfig,
        catalogue: Catalogue,
        grasp: GraspModelConfig,
        run_dir: &Path,
    ) -> anyhow::Result<Self> {
        let state_path = run_dir.join(STATE_FILE);
        let model_arm = match sim.world {
            WorldKind::Physics => None,
            WorldKind::Model => {
                Some(ModelArm::new(grasp).context("the model world's grasp model")?)
            }
        };
        let mut arm = SimArm {
            sim,
            model_arm,
            catalogue,
            state_path,
            world: None,
            persisted: None,
        };
        if arm.state_path.exists() {
            let backup = run_dir.join(STATE_BACKUP_FILE);
            let (p, world) = match arm.restore(&arm.state_path) {
                Ok(restored) => restored,
                Err(damage) => {
                    let restored = arm.restore(&backup).map_err(|e| {
                        anyhow::anyhow!(
                            "{}: corrupt world state ({damage:#}), and its last good copy {}: \
                             {e:#}; no command is executed from a damaged state (move both \
                             files away to start the simulated world afresh)",
                            arm.state_path.display(),
                            backup.display()
                        )
                    })?;
                    tracing::warn!(
                        "{}: corrupt world state ({damage:#}); restored its last good copy {}",
                        arm.state_path.display(),
                        backup.display()
                    );
                    restored
                }
            };
            tracing::info!(
                episode = p.episode,
                step = p.step,
                "restored the simulated world after a restart"
            );
            arm.world = Some(world);
            arm.persisted = Some(p);
        }
        Ok(arm)
    }

    /// A written state and the world rebuilt from it.
    fn restore(&self, path: &Path) -> anyhow::Result<(PersistedWorld, World)> {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("read {}", path.display()))?;
        let p = PersistedWorld::from_signed_json(&text)?;
        // What is restored is published on `sim/world`: it must be what its receivers accept.
        let (header, objects) = world_message_of(&p, 0);
        header
            .validate(&objects, self.catalogue.len())
            .map_err(|e| anyhow::anyhow!("not a valid world: {e}"))?;
        let world = World::from_states(&self.sim, &self.catalogue, p.task, &p.states)
            .context("rebuild the world from it")?;
        Ok((p, world))
    }

    /// Write the state, then its copy: each atomically, so that one of the two is always the
    /// newest or the one before it, whole.
    fn persist(&self) -> anyhow::Result<()> {
        let Some(p) = &self.persisted else {
            return Ok(());
        };
        let text = p.to_signed_json()?;
        let backup = self.state_path.with_file_name(STATE_BACKUP_FILE);
        for path in [&self.state_path, &backup] {
            jumble_types::fs::write_atomically(path, text.as_bytes())
                .with_context(|| format!("write {}", path.display()))?;
        }
        Ok(())
    }

    fn new_episode(&mut self, req: &EpisodeRequest) -> anyhow::Result<EpisodeReply> {
        let task = req.task()?;
        let already = self
            .persisted
            .as_ref()
            .is_some_and(|p| p.episode == req.episode && p.seed == req.seed);
        if !already {
            let world = Scene::generate(&self.sim, &self.catalogue, task, req.seed)
                .with_context(|| format!("generate scene for seed {}", req.seed))?;
            let world_seq = self.persisted.as_ref().map_or(0, |p| p.world_seq) + 1;
            self.persisted = Some(PersistedWorld {
                episode: req.episode,
                seed: req.seed,
                task,
                step: 0,
                world_seq,
                states: world.object_states(),
                executed: BTreeMap::new(),
                checksum: None,
            });
            self.world = Some(world);
            self.persist()?;
        }
        let world = self.world.as_ref().context("no world")?;
        let p = self.persisted.as_ref().context("no world state")?;
        Ok(EpisodeReply {
            version: WIRE_VERSION,
            episode: req.episode,
            objects: world.objects_on_table() as u32,
            red_objects: world.red_objects_on_table() as u32,
            ok: 1,
            _pad: 0,
            world_seq: p.world_seq,
            reason: encode_reason(""),
        })
    }

    fn execute(&mut self, command: &GraspCommand) -> anyhow::Result<GraspOutcome> {
        let started = Instant::now();
        let mut outcome = GraspOutcome {
            version: WIRE_VERSION,
            status: GraspStatus::Rejected as u8,
            _pad: [0; 3],
            command_id: command.command_id,
            closing_width: 0.0,
            duration_ms: 0.0,
            moved_object: 0,
            reward: 0.0,
            settled_ns: 0,
            reason: [0; jumble_types::messages::REASON_LEN],
        };
        // Without a scene there is nothing to grasp in (the command came from a replayed
        // recording, or before any episode): refused before anything moves, not a fault of the
        // arm, and checking it against the simulated workspace would blame the wrong thing.
        let (Some(world), Some(p)) = (self.world.as_mut(), self.persisted.as_mut()) else {
            tracing::warn!(
                command = command.command_id,
                "rejected a grasp command: no simulated scene"
            );
            outcome.reason = encode_reason(NO_SCENE);
            return Ok(outcome);
        };
        if let Err(why) = check_command(command, &self.sim) {
            tracing::warn!(command = command.command_id, why = %why, "rejected a grasp command");
            outcome.reason = encode_reason(&why);
            return Ok(outcome);
        }
        if let Some(done) = p.executed.get(&command.command_id) {
            tracing::warn!(
                command = command.command_id,
                "command id already executed; answering from the record"
            );
            outcome.status = done.status;
            outcome.closing_width = done.closing_width;
            outcome.moved_object = done.moved_object;
            outcome.reward = done.reward;
            outcome.reason = encode_reason("already executed");
            return Ok(outcome);
        }
        let destination =
            Destination::from_code(command.destination).map_err(|e| anyhow::anyhow!("{e}"))?;
        let request = GraspRequest {
            centre: command.grasp.centre,
            yaw: command.grasp.yaw,
            opening: command.opening,
            grasp_z: command.grasp.grasp_z,
            destination,
        };
        // Each step of a scene draws from its own stream: a restart neither replays nor skips
        // draws, and the same scene and step give the same outcome in every run.
        let mut rng = Xoshiro256PlusPlus::seed_from_u64(jumble_types::seed::mix(&[
            p.seed,
            u64::from(p.step),
        ]));
        let before = world.scene_report().visibility.clone();
        let result = match &self.model_arm {
            Some(model) => model.execute(world, &command.grasp, &request, &mut rng),
            None => world.execute_grasp(&request, &mut rng),
        };
        let revealed_red = match result.moved_object {
            Some(id) if !world.object_is_fully_red(id) => world.red_objects_revealed(&before),
            _ => 0,
        } as u32;
        outcome.closing_width = result.closing_width;
        outcome.status = result.effect.status() as u8;
        match result.effect {
            GraspEffect::Lifted => {
                let id = result.moved_object.unwrap_or(0);
                outcome.moved_object = id as u32;
                let kind = world
                    .object_states()
                    .into_iter()
                    .find(|s| s.id == id)
                    .and_then(|s| world.catalogue().get(s.kind as usize).cloned());
                if let Some(kind) = kind {
                    outcome.reward =
                        jumble_sim::reward(world.task(), &kind, request.destination) as f32;
                }
                outcome.reason = encode_reason("lifted and moved");
            }
            GraspEffect::Failed(f) => {
                outcome.reason = encode_reason(&describe_failure(&f));
            }
            GraspEffect::Refused(r) => {
                outcome.reason = encode_reason(&describe_rejection(&r));
            }
        }
        p.step += 1;
        p.world_seq += 1;
        p.states = world.object_states();
        p.executed.insert(
            command.command_id,
            PersistedOutcome {
                status: outcome.status,
                closing_width: outcome.closing_width,
                moved_object: outcome.moved_object,
                reward: outcome.reward,
                revealed_red,
            },
        );
        self.persist()?;
        outcome.duration_ms = started.elapsed().as_secs_f32() * 1e3;
        Ok(outcome)
    }

    /// The answer to an episode request: the new scene, or why there is none. A malformed
    /// request (wire version, unknown task) is answered, never the end of the process.
    fn episode_reply(&mut self, req: &EpisodeRequest) -> EpisodeReply {
        if let Err(e) = req.validate() {
            tracing::warn!(error = %e, "refused a malformed episode request");
            return error_reply(req, &e.to_string());
        }
        self.new_episode(req).unwrap_or_else(|e| {
            tracing::error!(error = %format!("{e:#}"), "could not start the episode");
            error_reply(req, &format!("{e:#}"))
        })
    }

    fn world_message(&self) -> Option<(WorldHeader, Vec<WorldObject>)> {
        let p = self.persisted.as_ref()?;
        Some(world_message_of(p, monotonic_ns()))
    }
}

/// The hardware loop: serve `sim/episode` and `arm/grasp`, publish the world after every
/// change; returns when the process is asked to terminate.
pub fn run(args: HardwareArgs) -> anyhow::Result<()> {
    let HardwareArgs {
        deployment: d,
        sim,
        catalogue,
        grasp,
        run_dir,
    } = args;
    std::fs::create_dir_all(&run_dir)
        .with_context(|| format!("create run dir {}", run_dir.display()))?;
    let mut arm = SimArm::load(sim, catalogue, grasp, &run_dir)?;
    let mut process = Process::open(&d, "hardware")?;
    let node = &process.node;
    let grasps = ipc::grasp(node, &d)?
        .server_builder()
        .create()
        .ctx(|| "arm/grasp server".into())?;
    let episodes = ipc::episode(node, &d)?
        .server_builder()
        .create()
        .ctx(|| "sim/episode server".into())?;
    // Clients notify `arm/grasp`'s event after a request to either service.
    let inbox = ipc::event(node, &d, services::ARM_GRASP)?.listener()?;
    let world = process.publish(&ipc::WORLD)?;
    publish_world(&world, &arm)?;

    while process.wait(&inbox, Duration::from_millis(100)) {
        // A sensor that subscribed after the last world was sent gets it now (else an episode
        // whose world went out before the sensor was up would never be seen).
        world.deliver_history()?;
        while let Some(request) = episodes
            .receive()
            .ctx(|| "receive episode request".into())?
        {
            let reply = arm.episode_reply(request.payload());
            request
                .send_copy(reply)
                .ctx(|| "answer episode request".into())?;
            publish_world(&world, &arm)?;
        }
        while let Some(request) = grasps.receive().ctx(|| "receive grasp command".into())? {
            let command = *request.payload();
            let started = Instant::now();
            let mut outcome = arm.execute(&command)?;
            // Publish the new world before answering: the next frame must show the new pile.
            // The motion's end is stamped once the new world is visible and before anyone is
            // woken for it, so a frame captured after the stamp cannot show the old pile.
            send_world(&world, &arm)?;
            outcome.settled_ns = monotonic_ns();
            world.notify()?;
            request
                .send_copy(outcome)
                .ctx(|| "answer grasp command".into())?;
            tracing::info!(
                command = command.command_id,
                status = outcome.status().name(),
                reason = %jumble_types::messages::decode_reason(&outcome.reason),
                "grasp"
            );
            process
                .stats
                .record(command.frame_id, "execute", started, 0.0);
            process.stats.flush(command.frame_id)?;
        }
    }
    process.finish();
    Ok(())
}

fn publish_world(out: &Output<[WorldObject], WorldHeader>, arm: &SimArm) -> anyhow::Result<()> {
    send_world(out, arm)?;
    out.notify()?;
    Ok(())
}

/// Sends the world state without waking the consumers.
fn send_world(out: &Output<[WorldObject], WorldHeader>, arm: &SimArm) -> anyhow::Result<()> {
    let Some((header, objects)) = arm.world_message() else {
        return Ok(());
    };
    let mut sample = out
        .publisher
        .loan_slice_uninit(objects.len())
        .ctx(|| "loan world".into())?;
    *sample.user_header_mut() = header;
    sample
        .write_from_slice(&objects)
        .send()
        .ctx(|| "send world".into())?;
    Ok(())
}

fn error_reply(req: &EpisodeRequest, why: &str) -> EpisodeReply {
    EpisodeReply {
        version: WIRE_VERSION,
        episode: req.episode,
        objects: 0,
        red_objects: 0,
        ok: 0,
        _pad: 0,
        world_seq: 0,
        reason: encode_reason(why),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use jumble_types::messages::Grasp;

    fn command(centre: [f32; 3], opening: f32) -> GraspCommand {
        GraspCommand {
            version: WIRE_VERSION,
            destination: 0,
            _pad: [0; 3],
            command_id: 1,
            frame_id: 1,
            grasp: Grasp {
                centre,
                yaw: 0.0,
                width: 0.02,
                grasp_z: 0.01,
            },
            opening,
            _pad2: 0,
        }
    }

    #[test]
    fn the_arm_rechecks_every_command() {
        let sim = SimConfig::default();
        assert!(check_command(&command([0.0, 0.0, 0.01], 0.03), &sim).is_ok());
        assert!(check_command(&command([5.0, 0.0, 0.01], 0.03), &sim).is_err());
        assert!(check_command(&command([0.0, 0.0, 0.01], 0.5), &sim).is_err());
        assert!(check_command(&command([f32::NAN, 0.0, 0.01], 0.03), &sim).is_err());
        let mut bad = command([0.0, 0.0, 0.01], 0.03);
        bad.destination = 9;
        assert!(check_command(&bad, &sim).is_err());
    }

    /// The simulated arm of the default config and the embedded catalogue, persisting in `dir`
    /// (a second load from the same `dir` is a restart).
    fn default_arm(dir: &std::path::Path) -> SimArm {
        let catalogue = Catalogue::embedded().expect("catalogue");
        SimArm::load(
            SimConfig::default(),
            catalogue,
            GraspModelConfig::default(),
            dir,
        )
        .expect("arm")
    }

    /// Episode 0 of seed 3, table clearing.
    fn start_episode(arm: &mut SimArm) {
        arm.new_episode(&EpisodeRequest {
            version: WIRE_VERSION,
            episode: 0,
            seed: 3,
            task: 0,
            _pad: 0,
        })
        .expect("episode");
    }

    #[test]
    fn a_command_outside_the_workspace_never_moves_the_world() {
        let dir = tempfile::tempdir().expect("tempdir");
        let mut arm = default_arm(dir.path());
        start_episode(&mut arm);
        let before = arm.world.as_ref().expect("world").object_states();
        let out = arm
            .execute(&command([5.0, 0.0, 0.01], 0.03))
            .expect("execute");
        assert_eq!(out.status(), GraspStatus::Rejected);
        assert_eq!(arm.world.as_ref().expect("world").object_states(), before);
    }

    #[test]
    fn without_a_scene_every_command_is_rejected_saying_so_and_nothing_is_persisted() {
        let dir = tempfile::tempdir().expect("tempdir");
        let mut arm = default_arm(dir.path());
        // Inside the simulated workspace, and outside it (as a replayed real frame's may be):
        // the missing scene is the reason either way.
        for centre in [[0.0, 0.0, 0.01], [0.65, 0.19, 0.10]] {
            let out = arm.execute(&command(centre, 0.03)).expect("execute");
            assert_eq!(out.status(), GraspStatus::Rejected, "{centre:?}");
            assert_eq!(
                jumble_types::messages::decode_reason(&out.reason),
                NO_SCENE,
                "{centre:?}"
            );
        }
        assert!(!dir.path().join("world_state.json").exists());
    }

    #[test]
    fn the_world_survives_a_restart_and_commands_are_not_executed_twice() {
        let dir = tempfile::tempdir().expect("tempdir");
        let mut arm = default_arm(dir.path());
        start_episode(&mut arm);
        let target = arm.world.as_ref().expect("world").object_states()[0]
            .pose
            .position;
        let first = arm
            .execute(&command([target[0], target[1], 0.01], 0.04))
            .expect("execute");
        let states = arm.world.as_ref().expect("world").object_states();
        let mut restarted = default_arm(dir.path());
        assert_eq!(
            restarted
                .world
                .as_ref()
                .expect("restored")
                .object_states()
                .len(),
            states.len()
        );
        let again = restarted
            .execute(&command([target[0], target[1], 0.01], 0.04))
            .expect("execute");
        assert_eq!(again.status, first.status);
        assert_eq!(
            jumble_types::messages::decode_reason(&again.reason),
            "already executed"
        );
    }

    #[test]
    fn a_damaged_world_state_is_restored_from_its_copy_or_refused_naming_both_files() {
        let dir = tempfile::tempdir().expect("tempdir");
        let mut arm = default_arm(dir.path());
        start_episode(&mut arm);
        // The world as a restart from the undamaged state rebuilds it.
        let states = default_arm(dir.path())
            .world
            .expect("restored")
            .object_states();
        let (main, backup) = (
            dir.path().join(STATE_FILE),
            dir.path().join(STATE_BACKUP_FILE),
        );
        let written = std::fs::read_to_string(&main).expect("state written");
        assert_eq!(
            std::fs::read_to_string(&backup).expect("copy written"),
            written
        );
        assert!(written.contains("\"checksum\""), "{written}");

        // Truncated, or one digit changed so that it still parses: the copy is used.
        let flipped = {
            let at = written.find("\"seed\":").expect("seed") + "\"seed\":".len();
            let digit = written.as_bytes()[at];
            let other = if digit == b'9' {
                '8'
            } else {
                (digit + 1) as char
            };
            format!("{}{other}{}", &written[..at], &written[at + 1..])
        };
        for damaged in [&written[..written.len() / 2], flipped.as_str()] {
            std::fs::write(&main, damaged).expect("damage");
            let restarted = default_arm(dir.path());
            assert_eq!(
                restarted.world.as_ref().expect("restored").object_states(),
                states
            );
        }

        // Both damaged: the arm does not start, and says which files and why.
        std::fs::write(&main, &flipped).expect("damage");
        std::fs::write(&backup, "{").expect("damage");
        let error = SimArm::load(
            SimConfig::default(),
            Catalogue::embedded().expect("catalogue"),
            GraspModelConfig::default(),
            dir.path(),
        )
        .err()
        .expect("refused");
        let message = format!("{error:#}");
        for part in [
            main.to_str().unwrap(),
            backup.to_str().unwrap(),
            "checksum mismatch",
            "no command is executed",
        ] {
            assert!(message.contains(part), "{part}: {message}");
        }
    }
}

/// Fuzzing of `world_state.json` (proptest; `JUMBLE_FUZZ_CASES` raises the case count, see the
/// README's "Fuzzing"): the state of a started episode with values replaced, keys deleted or
/// added, then signed again (so that the checksum does not stop every change) or left with a
/// stale or no checksum. The property: a restart restores it or refuses with an error naming
/// the file, never a panic; a restored world publishes a `sim/world` message its receivers
/// accept.
#[cfg(test)]
mod fuzz {
    use super::*;
    use jumble_types::fixtures::{edit, edit_json, fuzz_config};
    use proptest::prelude::*;
    use std::sync::OnceLock;

    /// The signed state of episode 0 of seed 3 (a physics pile: made once).
    fn valid_state() -> &'static str {
        static STATE: OnceLock<String> = OnceLock::new();
        STATE.get_or_init(|| {
            let dir = tempfile::tempdir().expect("tempdir");
            let mut arm = arm(dir.path()).expect("arm");
            arm.new_episode(&EpisodeRequest::new(0, 3, Task::Clearing))
                .expect("episode");
            std::fs::read_to_string(dir.path().join(STATE_FILE)).expect("state written")
        })
    }

    fn arm(dir: &Path) -> anyhow::Result<SimArm> {
        SimArm::load(
            SimConfig::default(),
            Catalogue::embedded().expect("catalogue"),
            GraspModelConfig::default(),
            dir,
        )
    }

    /// Found by the long run of `fuzz_world_state_mutated`: a re-signed state with one
    /// quaternion component set to 0 was restored, and every `sim/world` message after it was
    /// refused by the sensor ("not a unit quaternion").
    #[test]
    fn a_state_the_world_receivers_would_refuse_is_not_restored() {
        let mut p = PersistedWorld::from_signed_json(valid_state()).expect("valid");
        p.states[0].pose.rotation = [0.0, 0.0, 0.5, 0.5];
        let dir = tempfile::tempdir().expect("tempdir");
        std::fs::write(
            dir.path().join(STATE_FILE),
            p.to_signed_json().expect("signs"),
        )
        .expect("write");
        let e = format!("{:#}", arm(dir.path()).err().expect("refused"));
        assert!(
            e.contains(STATE_FILE) && e.contains("not a unit quaternion"),
            "{e}"
        );
    }

    proptest! {
        #![proptest_config(fuzz_config(60))]

        #[test]
        fn fuzz_world_state_mutated(
            edits in proptest::collection::vec(edit(), 1..4),
            signing in 0u8..3,
            with_backup in any::<bool>(),
        ) {
            let mut value: serde_json::Value =
                serde_json::from_str(valid_state()).expect("the state is JSON");
            edit_json(&mut value, &edits);
            let text = match signing {
                // Signed again: the edit gets past the checksum when it still parses.
                0 => match serde_json::from_value::<PersistedWorld>(value.clone()) {
                    Ok(p) => p.to_signed_json().expect("signs"),
                    Err(_) => value.to_string(),
                },
                1 => {
                    if let Some(o) = value.as_object_mut() {
                        o.remove("checksum");
                    }
                    value.to_string()
                }
                _ => value.to_string(),
            };
            let dir = tempfile::tempdir().expect("tempdir");
            std::fs::write(dir.path().join(STATE_FILE), &text).expect("write");
            if with_backup {
                std::fs::write(dir.path().join(STATE_BACKUP_FILE), valid_state()).expect("write");
            }
            match arm(dir.path()) {
                Ok(arm) => {
                    let (header, objects) = arm.world_message().expect("a restored episode");
                    let valid = header.validate(&objects, arm.catalogue.len());
                    prop_assert!(valid.is_ok(), "restored {}: {:?}", text, valid.err());
                }
                Err(e) => prop_assert!(format!("{e:#}").contains(STATE_FILE), "{:#}", e),
            }
        }
    }
}
