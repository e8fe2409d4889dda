//! The episode driver: for each episode, ask the simulated world for its scene, then follow the
//! control process's history and record every executed step with the stage timings of its
//! frame, until the episode is done, times out or Ctrl-C is pressed.

use super::launcher::Launch;
use super::pictures::{Painter, Recent};
use super::rundir::{RunDir, StepsFile};
use crate::config::JumbleConfig;
use iceoryx2::port::client::Client;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use jumble_ipc::{self as ipc, Ipc, IpcContext, IpcError, OpenTopic};
use jumble_types::PointXYZRGB;
use jumble_types::belief::BeliefHeader;
use jumble_types::messages::{
    CameraHeader, EpisodeReply, EpisodeRequest, HistoryEntry, HistoryHeader, PlanAction,
    StageSample, StatsHeader, decode_reason,
};
use jumble_types::services::{self, Deployment};
use std::collections::BTreeMap;
use std::fmt::Debug;
use std::time::{Duration, Instant};

/// How one episode went, as summary.json reports it, with its steps as steps.jsonl has them.
#[derive(Clone, Debug)]
pub struct EpisodeResult {
    pub reward: f64,
    pub steps: u32,
    /// `done`, `timeout` or `interrupted`.
    pub end: String,
    /// The simulator's ground truth at the end; `None` when the simulated world's state could
    /// not be read.
    pub truth_at_end: Option<TruthAtEnd>,
    /// The episode's lines of steps.jsonl.
    pub lines: Vec<serde_json::Value>,
}

pub fn mean_reward(episodes: &[EpisodeResult]) -> f64 {
    episodes.iter().map(|e| e.reward).sum::<f64>() / episodes.len().max(1) as f64
}

/// The simulator seed of scene `k` of a run or experiment with seed `seed`: distinct per
/// scene, reproducible, and the same rule for `jumble run` (episode k) and `jumble experiment`
/// (scene k), so the two play the same piles.
pub fn scene_seed(seed: u64, k: u32) -> u64 {
    seed.wrapping_mul(1_000_003).wrapping_add(k as u64)
}

/// Runs the experiment's episodes; stops early (with the finished ones) on Ctrl-C.
pub fn drive(
    config: &JumbleConfig,
    run_dir: &RunDir,
    launch: &mut Launch,
) -> anyhow::Result<Vec<EpisodeResult>> {
    let progress = progress_bar(config.experiment.episodes);
    let mut driver = Driver::open(config, run_dir, launch, progress)?;
    let mut results = Vec::new();
    for e in 0..config.experiment.episodes {
        let Some(mut result) = driver.play(e, scene_seed(config.experiment.seed, e))? else {
            break;
        };
        // Its steps are in steps.jsonl: a run of thousands of episodes keeps none in memory
        // (they were 33 kB an episode of the launcher's memory in the 1,000-episode soak).
        result.lines = Vec::new();
        results.push(result);
        driver.progress.inc(1);
    }
    driver.progress.finish_and_clear();
    Ok(results)
}

fn progress_bar(episodes: u32) -> indicatif::ProgressBar {
    let progress = indicatif::ProgressBar::new(episodes as u64);
    progress.set_style(
        indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} episodes  {msg}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    progress
}

/// The simulator's ground truth at the end of an episode.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TruthAtEnd {
    /// Objects on the table that some top-down grasp of the simulated arm could lift.
    pub liftable: u32,
    /// Grasps that lifted a non-red object and so revealed a fully red one
    /// ([`jumble_sim::World::red_objects_revealed`]).
    pub revealed_red: u32,
}

/// The ground truth at the end of episode `e` from the world state file at `path` (the
/// hardware process's `world_state.json`), which must be of that episode.
pub fn truth_in(
    path: &std::path::Path,
    e: u32,
    sim: &jumble_sim::SimConfig,
) -> anyhow::Result<TruthAtEnd> {
    #[derive(serde::Deserialize)]
    struct Persisted {
        episode: u32,
        task: jumble_types::Task,
        states: Vec<jumble_sim::ObjectState>,
        #[serde(default)]
        executed: BTreeMap<u64, Executed>,
    }
    #[derive(serde::Deserialize)]
    struct Executed {
        #[serde(default)]
        revealed_red: u32,
    }
    let text = std::fs::read_to_string(path)?;
    let persisted: Persisted = serde_json::from_str(&text)?;
    anyhow::ensure!(
        persisted.episode == e,
        "the state is of episode {}",
        persisted.episode
    );
    let catalogue = sim.catalogue.load()?;
    let world = jumble_sim::World::from_states(sim, &catalogue, persisted.task, &persisted.states)?;
    Ok(TruthAtEnd {
        liftable: world.liftable_objects().len() as u32,
        revealed_red: persisted.executed.values().map(|x| x.revealed_red).sum(),
    })
}

/// The services the driver talks to.
struct Ports {
    episode: Client<Ipc, EpisodeRequest, (), EpisodeReply, ()>,
    /// Wakes the hardware process, which serves `sim/episode` between grasps.
    hardware_inbox: Notifier<Ipc>,
    history: Subscriber<Ipc, [HistoryEntry], HistoryHeader>,
    camera: Subscriber<Ipc, [PointXYZRGB], CameraHeader>,
    belief: Subscriber<Ipc, [u8], BeliefHeader>,
    action: Subscriber<Ipc, PlanAction, ()>,
    /// One per process.
    stats: Vec<Subscriber<Ipc, [StageSample], StatsHeader>>,
    /// Declared last: dropped after the ports.
    _node: Node<Ipc>,
}

fn subscriber<P, H>(
    service: &iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, P, H>,
    what: &str,
) -> Result<Subscriber<Ipc, P, H>, IpcError>
where
    P: IceoryxSend + Debug + ?Sized + 'static,
    H: ZeroCopySend + Debug,
{
    service
        .subscriber_builder()
        .create()
        .ctx(|| format!("{what} subscriber"))
}

impl Ports {
    fn open(d: &Deployment) -> anyhow::Result<Ports> {
        let node = ipc::node_without_signal_handling(d, "run")?;
        let mut stats = Vec::new();
        for p in services::PROCESSES {
            stats.push(subscriber(
                &ipc::stats_topic(p).open(&node, d)?,
                &format!("stats/{p}"),
            )?);
        }
        Ok(Ports {
            episode: ipc::episode(&node, d)?
                .client_builder()
                .create()
                .ctx(|| "episode client".into())?,
            hardware_inbox: ipc::event(&node, d, services::ARM_GRASP)?.notifier()?,
            history: subscriber(&ipc::HISTORY.open(&node, d)?, "history")?,
            camera: subscriber(&ipc::CAMERA.open(&node, d)?, "camera")?,
            belief: subscriber(&ipc::BELIEF.open(&node, d)?, "belief")?,
            action: subscriber(&ipc::ACTION.open(&node, d)?, "action")?,
            stats,
            _node: node,
        })
    }
}

/// The stage timings the processes reported, by frame id (the newest 256 frames).
#[derive(Default)]
struct StageTimings {
    by_frame: BTreeMap<u64, Vec<StageSample>>,
}

impl StageTimings {
    const KEPT_FRAMES: usize = 256;

    fn receive(
        &mut self,
        stats: &[Subscriber<Ipc, [StageSample], StatsHeader>],
    ) -> anyhow::Result<()> {
        for sub in stats {
            while let Some(s) = sub.receive().ctx(|| "receive stats".into())? {
                for st in s.payload() {
                    if st.name().is_ok() {
                        self.by_frame.entry(st.frame_id).or_default().push(*st);
                    }
                }
            }
        }
        Ok(())
    }

    fn forget_old_frames(&mut self) {
        while self.by_frame.len() > Self::KEPT_FRAMES {
            self.by_frame.pop_first();
        }
    }

    fn of(&self, frame_id: u64) -> &[StageSample] {
        self.by_frame.get(&frame_id).map_or(&[][..], |v| v)
    }

    /// Control reports last: once its stages are in, the frame's timings are complete.
    fn complete(&self, frame_id: u64) -> bool {
        self.of(frame_id)
            .iter()
            .any(|s| s.name().is_ok_and(|n| n.starts_with("control.")))
    }
}

/// Drives one launched system through episodes, recording their steps.
pub struct Driver<'a> {
    config: &'a JumbleConfig,
    run_dir: &'a RunDir,
    steps: StepsFile,
    launch: &'a mut Launch,
    ports: Ports,
    timings: StageTimings,
    recent: Recent,
    /// Draws the step pictures when the run asks for them.
    painter: Option<Painter>,
    progress: indicatif::ProgressBar,
}

/// The steps of the episode recorded so far.
#[derive(Default)]
struct Tally {
    written: usize,
    reward: f64,
    previous: Option<HistoryEntry>,
    lines: Vec<serde_json::Value>,
}

impl<'a> Driver<'a> {
    /// Connects to the launched system; `progress` shows the steps (hidden when another bar
    /// shows the whole).
    pub fn open(
        config: &'a JumbleConfig,
        run_dir: &'a RunDir,
        launch: &'a mut Launch,
        progress: indicatif::ProgressBar,
    ) -> anyhow::Result<Self> {
        Ok(Driver {
            config,
            run_dir,
            steps: run_dir.steps()?,
            ports: Ports::open(&launch.deployment)?,
            launch,
            timings: StageTimings::default(),
            recent: Recent::default(),
            painter: config.experiment.frames.then(Painter::start),
            progress,
        })
    }

    /// Plays episode `e` (a number new to this system) on the scene of `seed`; `None` when
    /// Ctrl-C came first. An episode Ctrl-C cut short ends `interrupted`.
    pub fn play(&mut self, e: u32, seed: u64) -> anyhow::Result<Option<EpisodeResult>> {
        if self.launch.interrupted() || !self.start_episode(e, seed)? {
            return Ok(None);
        }
        self.follow_episode(e).map(Some)
    }

    /// Asks the simulated world for episode `e`'s scene, retrying while the hardware process
    /// (re)starts. `false` when Ctrl-C was pressed meanwhile.
    fn start_episode(&mut self, e: u32, seed: u64) -> anyhow::Result<bool> {
        let request = EpisodeRequest::new(e, seed, self.config.experiment.task);
        let started = Instant::now();
        let reply = loop {
            if self.launch.interrupted() {
                return Ok(false);
            }
            anyhow::ensure!(
                started.elapsed() < Duration::from_secs(120),
                "the hardware process never answered sim/episode"
            );
            self.launch.supervisor.poll()?;
            if let Some(reply) = self.request_episode(request)? {
                break reply;
            }
        };
        anyhow::ensure!(
            reply.ok == 1,
            "the simulated world could not start episode {e}: {}",
            decode_reason(&reply.reason)
        );
        tracing::info!(
            episode = e,
            objects = reply.objects,
            red = reply.red_objects,
            "episode started"
        );
        Ok(true)
    }

    /// One request; `None` when no reply came within 5 s.
    fn request_episode(&self, request: EpisodeRequest) -> anyhow::Result<Option<EpisodeReply>> {
        let pending = self
            .ports
            .episode
            .send_copy(request)
            .ctx(|| "send episode request".into())?;
        let _ = self.ports.hardware_inbox.notify();
        let t = Instant::now();
        while t.elapsed() < Duration::from_secs(5) {
            if let Some(r) = pending.receive().ctx(|| "receive episode reply".into())? {
                return Ok(Some(*r.payload()));
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        Ok(None)
    }

    /// Records episode `e`'s steps as the history grows, until it ends.
    fn follow_episode(&mut self, e: u32) -> anyhow::Result<EpisodeResult> {
        let mut tally = Tally::default();
        let started = Instant::now();
        let end = loop {
            if self.launch.interrupted() {
                break "interrupted";
            }
            if started.elapsed().as_secs_f64() > self.config.experiment.episode_timeout_s {
                tracing::warn!(episode = e, "episode timed out");
                break "timeout";
            }
            self.launch.supervisor.poll()?;
            std::thread::sleep(Duration::from_millis(5));
            self.timings.receive(&self.ports.stats)?;
            self.timings.forget_old_frames();
            if self.config.experiment.frames {
                self.receive_pictures()?;
            }
            let (entries, done) = self.newest_history(e)?;
            if let Some(entries) = entries {
                for entry in entries.iter().skip(tally.written) {
                    self.record_step(e, entry, &mut tally)?;
                }
            }
            if done {
                break "done";
            }
        };
        Ok(EpisodeResult {
            reward: tally.reward,
            steps: tally.written as u32,
            end: end.into(),
            truth_at_end: self.truth_at_end(e),
            lines: tally.lines,
        })
    }

    /// The ground truth of episode `e`'s world as the hardware process last persisted it
    /// (after every step, before the episode's end is announced); `None`, with a warning, when
    /// that state is missing, of another episode or unreadable.
    fn truth_at_end(&self, e: u32) -> Option<TruthAtEnd> {
        let path = self.run_dir.path().join("world_state.json");
        let counted = truth_in(&path, e, &self.config.sim);
        if let Err(why) = &counted {
            tracing::warn!(episode = e, path = %path.display(), "no ground truth at the end: {why:#}");
        }
        counted.ok()
    }

    /// The frames, beliefs and actions the step pictures are drawn from.
    fn receive_pictures(&mut self) -> anyhow::Result<()> {
        let ports = &self.ports;
        while let Some(f) = ports.camera.receive().ctx(|| "receive frame".into())? {
            let h = *f.user_header();
            if h.validate(f.payload().len()).is_ok() {
                self.recent.frame(h, f.payload());
            }
        }
        while let Some(b) = ports.belief.receive().ctx(|| "receive belief".into())? {
            self.recent.belief(*b.user_header(), b.payload());
        }
        while let Some(a) = ports.action.receive().ctx(|| "receive action".into())? {
            self.recent.action(*a.payload());
        }
        Ok(())
    }

    /// The newest valid history of episode `e` (every step so far), and whether any history
    /// received said the episode is done.
    fn newest_history(&self, e: u32) -> anyhow::Result<(Option<Vec<HistoryEntry>>, bool)> {
        let mut done = false;
        let mut entries = None;
        while let Some(h) = self
            .ports
            .history
            .receive()
            .ctx(|| "receive history".into())?
        {
            let header = *h.user_header();
            if header.validate(h.payload().len()).is_err() || header.episode != e {
                continue;
            }
            entries = Some(h.payload().to_vec());
            done |= header.episode_done == 1;
        }
        Ok((entries, done))
    }

    /// Writes one step to steps.jsonl (and its picture), after giving the processes a moment
    /// to report its frame's stage timings.
    fn record_step(
        &mut self,
        e: u32,
        entry: &HistoryEntry,
        tally: &mut Tally,
    ) -> anyhow::Result<()> {
        let wait = Instant::now();
        while wait.elapsed() < Duration::from_millis(300) && !self.timings.complete(entry.frame_id)
        {
            self.timings.receive(&self.ports.stats)?;
            // Frames keep coming meanwhile; the camera's subscriber buffers only two.
            if self.config.experiment.frames {
                self.receive_pictures()?;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        let stages = self.timings.of(entry.frame_id);
        let line = self.steps.write(entry, tally.previous.as_ref(), stages)?;
        tally.lines.push(line);
        tally.previous = Some(*entry);
        tally.reward += entry.reward as f64;
        if let Some(painter) = &self.painter {
            let recent = self.recent.of_frame(entry.frame_id);
            painter.paint(recent, *entry, self.run_dir.frame_path(entry));
        }
        tally.written += 1;
        self.progress.set_message(format!(
            "episode {e} step {} reward {:+.0}",
            entry.step + 1,
            tally.reward
        ));
        Ok(())
    }
}
