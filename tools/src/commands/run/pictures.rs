//! The step pictures of `frames/`: what the system saw and what it decided, readable by a
//! person. Each picture is the workspace's part of the camera frame, enlarged, three times side
//! by side -- the camera image, the most likely composition with the executed grasp, and (with
//! learned perception) the patches with their ids and the best composition outlined -- and a
//! caption: the step, the action and its destination, the planner's success probability, the
//! outcome and the belief's size.

use anyhow::Context;
use jumble_types::belief::{BeliefHeader, BeliefView, PerceptionMode};
use jumble_types::messages::{ACTION_STOP, CameraHeader, HistoryEntry, PlanAction, PolicyKind};
use jumble_types::{Destination, GraspStatus, PointXYZRGB};
use jumble_viz::RgbImage;
use jumble_viz::Zoom;
use std::collections::VecDeque;
use std::path::{Path, PathBuf};

/// Margin (native pixels) kept around the pile (or the workspace's projection).
const MARGIN: u32 = 24;
/// Font scale of captions.
pub(crate) const CAPTION_SCALE: u32 = 2;
/// Grey gap between panels, pixels.
const GAP: u32 = 4;

/// The part of a frame a person needs, enlarged: the pile -- the belief's patch points, which
/// are the points inside the workspace above the table -- with a margin, or the workspace's
/// projection when there is no belief or no patch. (The workspace box alone is not enough: a
/// camera close to the table sees it fill most of the image.)
pub(crate) fn zoom_of(header: &CameraHeader, view: Option<&BeliefView>) -> Zoom {
    view.and_then(|v| {
        Zoom::around(
            header.width,
            header.height,
            v.points.iter().map(|p| p.pixel),
            MARGIN,
        )
    })
    .unwrap_or_else(|| {
        Zoom::workspace(
            header.width,
            header.height,
            &header.intrinsics,
            &header.world_from_camera,
            &header.workspace,
            MARGIN,
        )
    })
}

/// Panels side by side with a thin gap between them.
pub(crate) fn row(panels: &[RgbImage]) -> RgbImage {
    let mut out: Option<RgbImage> = None;
    for panel in panels {
        out = Some(match out {
            None => panel.clone(),
            Some(left) => {
                let gap = RgbImage::from_pixel(GAP, panel.height(), jumble_viz::NO_RETURN);
                jumble_viz::hstack(&jumble_viz::hstack(&left, &gap), panel)
            }
        });
    }
    out.unwrap_or_default()
}

/// A panel with its title written in its top-left corner.
pub(crate) fn titled(mut panel: RgbImage, title: &str) -> RgbImage {
    jumble_viz::draw_text(&mut panel, title, 0, 0, CAPTION_SCALE);
    panel
}

/// The frames, beliefs and actions of the last few frames, kept to draw the step pictures.
#[derive(Default)]
pub struct Recent {
    frames: VecDeque<(CameraHeader, Vec<PointXYZRGB>)>,
    /// The belief bytes in 16-byte aligned storage (the belief sections' alignment), and
    /// their length.
    beliefs: VecDeque<(BeliefHeader, Vec<u128>, usize)>,
    actions: VecDeque<PlanAction>,
}

const RECENT: usize = 4;

fn push<T>(q: &mut VecDeque<T>, v: T) {
    push_keeping(q, v, |_| false);
}

/// Push `v`, making room by dropping the oldest entry that is not `pinned` (the oldest of all
/// when every one is).
fn push_keeping<T>(q: &mut VecDeque<T>, v: T, pinned: impl Fn(&T) -> bool) {
    if q.len() >= RECENT {
        let k = q.iter().position(|x| !pinned(x)).unwrap_or(0);
        q.remove(k);
    }
    q.push_back(v);
}

/// Whether the planner acted on `frame_id`. A frame or belief it acted on stays until newer
/// actions push it out: a step whose grasp takes long (an arm that times out) sees the sensor
/// republish more frames than are kept, and its picture must still find the frame it was
/// planned on.
fn acted_on(actions: &VecDeque<PlanAction>, frame_id: u64) -> bool {
    actions.iter().any(|a| a.frame_id == frame_id)
}

impl Recent {
    pub fn frame(&mut self, header: CameraHeader, points: &[PointXYZRGB]) {
        let actions = &self.actions;
        push_keeping(&mut self.frames, (header, points.to_vec()), |(h, _)| {
            acted_on(actions, h.frame_id)
        });
    }

    pub fn belief(&mut self, header: BeliefHeader, bytes: &[u8]) {
        let mut buf = vec![0u128; bytes.len().div_ceil(16)];
        bytemuck::cast_slice_mut::<u128, u8>(&mut buf)[..bytes.len()].copy_from_slice(bytes);
        let actions = &self.actions;
        push_keeping(
            &mut self.beliefs,
            (header, buf, bytes.len()),
            |(h, _, _)| acted_on(actions, h.frame_id),
        );
    }

    pub fn action(&mut self, action: PlanAction) {
        push(&mut self.actions, action);
    }

    /// The frame, belief and action of `frame_id` alone: what one step's picture is drawn
    /// from, to draw while newer ones arrive.
    pub fn of_frame(&self, frame_id: u64) -> Recent {
        Recent {
            frames: self
                .frames
                .iter()
                .filter(|(h, _)| h.frame_id == frame_id)
                .cloned()
                .collect(),
            beliefs: self
                .beliefs
                .iter()
                .filter(|(h, _, _)| h.frame_id == frame_id)
                .cloned()
                .collect(),
            actions: self
                .actions
                .iter()
                .filter(|a| a.frame_id == frame_id)
                .copied()
                .collect(),
        }
    }
}

/// One step's picture to draw: its data, its entry, its file.
type Job = (Recent, HistoryEntry, PathBuf);

/// Draws the step pictures on a thread of its own, so that the episode driver keeps receiving
/// frames while a picture is encoded: the camera's subscriber buffers two frames, and a slow
/// draw (a debug build takes a good part of a second) would let the frame of the next step be
/// overwritten before it is kept. Dropping the painter waits for the pictures still queued.
pub struct Painter {
    jobs: Option<std::sync::mpsc::Sender<Job>>,
    worker: Option<std::thread::JoinHandle<()>>,
}

impl Painter {
    pub fn start() -> Painter {
        let (jobs, queue) = std::sync::mpsc::channel::<Job>();
        let worker = std::thread::spawn(move || {
            for (recent, entry, path) in queue {
                if let Err(err) = draw_step(&recent, &entry, &path) {
                    tracing::warn!(error = %err, "could not draw the step picture");
                }
            }
        });
        Painter {
            jobs: Some(jobs),
            worker: Some(worker),
        }
    }

    /// Queues the picture of step `entry`, drawn from `recent` (see [`Recent::of_frame`]).
    pub fn paint(&self, recent: Recent, entry: HistoryEntry, path: PathBuf) {
        if let Some(jobs) = &self.jobs
            && jobs.send((recent, entry, path)).is_err()
        {
            tracing::warn!("the picture thread has stopped; the step picture is not drawn");
        }
    }
}

impl Drop for Painter {
    fn drop(&mut self) {
        drop(self.jobs.take());
        if let Some(worker) = self.worker.take()
            && worker.join().is_err()
        {
            tracing::warn!("the picture thread panicked");
        }
    }
}

/// Draw the picture of the step `entry` into `path` (see the module doc).
pub fn draw_step(recent: &Recent, entry: &HistoryEntry, path: &Path) -> anyhow::Result<()> {
    let (header, points) = recent
        .frames
        .iter()
        .find(|(h, _)| h.frame_id == entry.frame_id)
        .context("the frame of this step was not kept")?;
    let view = recent
        .beliefs
        .iter()
        .find(|(h, _, _)| h.frame_id == entry.frame_id)
        .and_then(|(bh, buf, len)| {
            BeliefView::parse(bh, &bytemuck::cast_slice::<u128, u8>(buf)[..*len]).ok()
        });
    let zoom = zoom_of(header, view.as_ref());
    let camera = zoom.image(&jumble_viz::camera_image(
        header.width,
        header.height,
        points,
    )?);
    let action = recent.actions.iter().find(|a| a.frame_id == entry.frame_id);
    let mut best = camera.clone();
    let mut patches = None;
    let mut belief_line = "NO BELIEF KEPT FOR THIS FRAME".to_string();
    if let Some(view) = &view {
        let k = view.header.best_particle as usize;
        jumble_viz::draw_belief(&mut best, view, k, &zoom)?;
        belief_line = belief_caption(view);
        if view.header.perception == PerceptionMode::Learned as u8 {
            let mut panel = camera.clone();
            jumble_viz::draw_patches(&mut panel, view, &zoom)?;
            jumble_viz::draw_patch_ids(&mut panel, view, &zoom)?;
            patches = Some(titled(panel, "PATCHES"));
        }
    }
    let grasp = action.map_or(entry.grasp, |a| a.grasp);
    jumble_viz::draw_grasp(
        &mut best,
        &grasp,
        &zoom.intrinsics(&header.intrinsics),
        &header.world_from_camera,
    );
    // The ids last, so that the grasp never hides one.
    if let Some(view) = &view {
        let k = view.header.best_particle as usize;
        jumble_viz::draw_hypothesis_ids(&mut best, view, k, &zoom)?;
    }
    let mut panels = vec![titled(camera, "CAMERA"), titled(best, "BEST + GRASP")];
    panels.extend(patches);
    let caption = [
        format!(
            "EPISODE {} STEP {} FRAME {}",
            entry.episode, entry.step, entry.frame_id
        ),
        action_caption(entry, action),
        belief_line,
    ];
    let img = jumble_viz::with_caption(&row(&panels), &caption, CAPTION_SCALE);
    jumble_viz::save_png(&img, path)?;
    Ok(())
}

/// The action (from the planner when its message was kept) and its outcome.
fn action_caption(entry: &HistoryEntry, action: Option<&PlanAction>) -> String {
    let destination = Destination::from_code(entry.destination).map_or("?", |d| d.name());
    let outcome = GraspStatus::from_code(entry.status).map_or("?", |s| s.name());
    let planned = match action {
        Some(a) if a.kind == ACTION_STOP => "STOP PLANNED".to_string(),
        Some(a) => format!(
            "P(SUCCESS) {:.2}, VALUE {:.2} ({})",
            a.success_probability,
            a.expected_value,
            PolicyKind::from_code(a.policy).map_or("?", |p| p.name())
        ),
        None => "PLAN NOT KEPT".to_string(),
    };
    format!(
        "GRASP TO {}, {planned}: {}, REWARD {:.2}",
        destination.replace('_', " "),
        outcome,
        entry.reward
    )
}

/// The belief's size and the weight of its most likely composition.
fn belief_caption(view: &BeliefView) -> String {
    let best = view
        .particles
        .get(view.header.best_particle as usize)
        .map_or(0.0, |p| p.weight);
    format!(
        "{} PATCHES, {} COMPOSITIONS, BEST {:.2} ({} OBJECTS)",
        view.patches.len(),
        view.particles.len(),
        best,
        view.particles
            .get(view.header.best_particle as usize)
            .map_or(0, |p| p.n_hypotheses)
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use jumble_types::fixtures::{camera_header, plan_action};

    #[test]
    fn the_frame_acted_on_outlives_the_frames_republished_while_its_grasp_runs() {
        let mut recent = Recent::default();
        let points = [PointXYZRGB::INVALID; 4];
        recent.frame(camera_header(1), &points);
        recent.action(plan_action(1));
        for id in 2..20 {
            recent.frame(camera_header(id), &points);
        }
        let step = recent.of_frame(1);
        assert_eq!(step.frames.len(), 1, "the acted-on frame was evicted");
        assert_eq!(step.actions.len(), 1);
        assert_eq!(recent.frames.len(), RECENT);
        assert_eq!(recent.frames.back().map(|(h, _)| h.frame_id), Some(19));
        // Frames no action names go oldest first.
        assert!(recent.of_frame(2).frames.is_empty());
    }
}
