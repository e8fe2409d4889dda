//! Writing one belief straight into a shared-memory sample of `belief/particles`.
//!
//! The message is laid out and checked before anything is loaned: a belief that does not fit
//! the wire caps (or is inconsistent) is refused with a [`BeliefError`], so the caller drops
//! that frame and the process goes on, as it does when no sample is free to loan. Only a
//! failure to send is an error of the process.

use crate::{Belief, SamplerReport};
use jumble_ipc::{Ipc, IpcContext, IpcError};
use jumble_types::WireError;
use jumble_types::belief::{
    BeliefCounts, BeliefHeader, MAX_PARTICLES, N_SECTIONS, ParticleRecord, Section, sections_mut,
};
use jumble_types::messages::CameraHeader;
use jumble_types::time::monotonic_ns;

/// Why a belief cannot be sent.
#[derive(Debug, thiserror::Error)]
pub enum BeliefError {
    #[error("belief layout: {0}")]
    Layout(#[from] WireError),
    #[error("{0}")]
    Inconsistent(String),
    /// No shared-memory sample to write it into (every one is still held by a reader, or the
    /// pool is exhausted): this belief is dropped; the next frame tries again.
    #[error("no belief sample free to write into: {0}")]
    NoSample(String),
}

/// Publish `belief` of `frame`. The outer error is iceoryx2's failure to send; the inner one
/// says why this belief was refused (nothing was sent), including when no sample could be
/// loaned, which is a reason to drop this frame's belief, not to end the sampler.
pub fn publish_belief(
    publisher: &iceoryx2::port::publisher::Publisher<Ipc, [u8], BeliefHeader>,
    frame: &CameraHeader,
    belief: &Belief,
) -> Result<Result<(), BeliefError>, IpcError> {
    let layout = match Layout::of(belief) {
        Ok(layout) => layout,
        Err(e) => return Ok(Err(e)),
    };
    let sample = match publisher.loan_slice_uninit(layout.bytes) {
        Ok(sample) => sample,
        Err(e) => return Ok(Err(BeliefError::NoSample(format!("{e:?}")))),
    };
    let mut sample = sample.write_from_fn(|_| 0u8);
    if let Err(e) = layout.write(belief, sample.payload_mut()) {
        // Dropping the unsent sample returns it to the pool.
        return Ok(Err(e));
    }
    *sample.user_header_mut() = header(frame, belief, &layout);
    sample.send().ctx(|| "send belief".into())?;
    Ok(Ok(()))
}

/// One belief laid out as the `belief/particles` message, in memory (for pictures and tools
/// that read a belief without the shared memory).
pub struct EncodedBelief {
    pub header: BeliefHeader,
    /// The payload in 16-byte aligned storage (the sections' alignment).
    storage: Vec<u128>,
    len: usize,
}

impl EncodedBelief {
    /// The payload bytes, as [`jumble_types::belief::BeliefView::parse`] takes them.
    pub fn bytes(&self) -> &[u8] {
        &bytemuck::cast_slice::<u128, u8>(&self.storage)[..self.len]
    }
}

/// Lay `belief` of `frame` out exactly as [`publish_belief`] would send it; a belief beyond the
/// wire caps (or inconsistent) is refused the same way.
pub fn encode_belief(frame: &CameraHeader, belief: &Belief) -> Result<EncodedBelief, BeliefError> {
    let layout = Layout::of(belief)?;
    let mut storage = vec![0u128; layout.bytes.div_ceil(16)];
    let payload = &mut bytemuck::cast_slice_mut::<u128, u8>(&mut storage)[..layout.bytes];
    layout.write(belief, payload)?;
    Ok(EncodedBelief {
        header: header(frame, belief, &layout),
        storage,
        len: layout.bytes,
    })
}

/// The section table of one belief message, and what it holds.
struct Layout {
    counts: BeliefCounts,
    sections: [Section; N_SECTIONS],
    bytes: usize,
}

impl Layout {
    /// Particles beyond the wire cap ([`MAX_PARTICLES`]) are left out.
    fn of(belief: &Belief) -> Result<Layout, BeliefError> {
        let set = &belief.set;
        let particles = &belief.particles[..belief.particles.len().min(MAX_PARTICLES)];
        let counts = BeliefCounts {
            patches: set.patches.len(),
            points: set.points.len(),
            edges: set.edges.len(),
            particles: particles.len(),
            hidden: particles.iter().map(|p| p.hidden.len()).sum(),
        };
        if belief.pairs.len() != counts.pairs() {
            return Err(BeliefError::Inconsistent(format!(
                "pair probabilities: {} for {} patches",
                belief.pairs.len(),
                counts.patches
            )));
        }
        let n = counts.patches;
        if let Some((k, p)) = particles
            .iter()
            .enumerate()
            .find(|(_, p)| p.labels.len() != n)
        {
            return Err(BeliefError::Inconsistent(format!(
                "particle {k} labels {} patches, the frame has {n}",
                p.labels.len()
            )));
        }
        let (sections, bytes) = counts.layout()?;
        Ok(Layout {
            counts,
            sections,
            bytes,
        })
    }

    fn write(&self, belief: &Belief, payload: &mut [u8]) -> Result<(), BeliefError> {
        let set = &belief.set;
        let n = self.counts.patches;
        let particles = &belief.particles[..self.counts.particles];
        let s = sections_mut(payload, &self.sections)?;
        s.patches.copy_from_slice(&set.patches);
        s.points.copy_from_slice(&set.points);
        s.pairs.copy_from_slice(&belief.pairs);
        s.edges.copy_from_slice(&set.edges);
        let total: f64 = particles.iter().map(|p| p.weight as f64).sum();
        let mut hidden_at = 0usize;
        for (k, p) in particles.iter().enumerate() {
            let n_hyp = p.labels.iter().map(|&l| l as usize + 1).max().unwrap_or(0);
            s.particles[k] = ParticleRecord {
                weight: if total > 0.0 {
                    (p.weight as f64 / total) as f32
                } else {
                    1.0 / particles.len() as f32
                },
                n_hypotheses: n_hyp as u16,
                n_hidden: p.hidden.len() as u16,
                hidden_start: hidden_at as u32,
            };
            s.labels[k * n..(k + 1) * n].copy_from_slice(&p.labels);
            s.hidden[hidden_at..hidden_at + p.hidden.len()].copy_from_slice(&p.hidden);
            hidden_at += p.hidden.len();
        }
        Ok(())
    }
}

fn header(frame: &CameraHeader, belief: &Belief, layout: &Layout) -> BeliefHeader {
    let counts = &layout.counts;
    let report: &SamplerReport = &belief.report;
    let best = belief.particles[..counts.particles]
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.weight.total_cmp(&b.1.weight))
        .map_or(0, |(k, _)| k as u32);
    BeliefHeader {
        best_particle: best,
        perception: belief.mode as u8,
        coalesced: u8::from(report.coalesced),
        deadline_missed: u8::from(report.deadline_missed),
        truncated: u8::from(belief.set.dropped > 0),
        frame_id: frame.frame_id,
        capture_ns: frame.capture_ns,
        published_ns: monotonic_ns(),
        samples_drawn: report.samples_drawn,
        min_ess: report.min_ess,
        elapsed_ms: report.elapsed_ms,
        width: frame.width,
        height: frame.height,
        world_from_camera: frame.world_from_camera,
        workspace: frame.workspace,
        table_z: frame.table_z,
        episode: frame.episode,
        step: frame.step,
        ..counts.header(layout.sections)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use jumble_types::belief::PerceptionMode;
    use jumble_types::services::Deployment;

    #[test]
    fn with_every_sample_held_the_belief_is_dropped_with_its_reason_and_the_next_one_sent() {
        let d = Deployment::new(format!("s{}noloan", std::process::id())).unwrap();
        let process = jumble_ipc::Process::open(&d, "sampler").unwrap();
        let out = process.publish(&jumble_ipc::BELIEF).unwrap();
        // The publisher may hold two loans at once (the frames' quality of service).
        let held: Vec<_> = (0..2)
            .map(|_| out.publisher.loan_slice_uninit(64).expect("a loan"))
            .collect();
        let belief = Belief {
            set: Default::default(),
            pairs: Vec::new(),
            particles: Vec::new(),
            report: SamplerReport::default(),
            mode: PerceptionMode::Learned,
        };
        let header: CameraHeader = bytemuck::Zeroable::zeroed();
        match publish_belief(&out.publisher, &header, &belief) {
            Ok(Err(BeliefError::NoSample(why))) => assert!(!why.is_empty()),
            other => panic!("expected a dropped belief, got {other:?}"),
        }
        drop(held);
        assert!(matches!(
            publish_belief(&out.publisher, &header, &belief),
            Ok(Ok(()))
        ));
        drop(out);
        drop(process);
        jumble_ipc::remove_leftover_files(&d);
    }
}
