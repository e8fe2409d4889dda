//! Per-stage latency reporting on `stats/<process>`, and the matching tracing spans.

use crate::open::{self as ipc, Ipc, IpcContext, IpcError, OpenTopic};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::prelude::*;
use jumble_types::messages::{MAX_STAGES_PER_MESSAGE, StageSample, StatsHeader, WIRE_VERSION};
use jumble_types::services::Deployment;
use std::time::Instant;

/// Collects the stage timings of one frame and publishes them together.
pub struct StatsReporter {
    publisher: Publisher<Ipc, [StageSample], StatsHeader>,
    pending: Vec<StageSample>,
    prefix: String,
}

impl StatsReporter {
    pub fn new(node: &Node<Ipc>, deployment: &Deployment, process: &str) -> Result<Self, IpcError> {
        let topic = ipc::stats_topic(process);
        let service = topic.open(node, deployment)?;
        Ok(StatsReporter {
            publisher: topic.publisher(&service)?,
            pending: Vec::with_capacity(MAX_STAGES_PER_MESSAGE),
            prefix: process.to_string(),
        })
    }

    /// Record `process.stage` for `frame_id`; returns whether its budget was missed.
    pub fn record(&mut self, frame_id: u64, stage: &str, started: Instant, budget_ms: f64) -> bool {
        let duration_ns = started.elapsed().as_nanos() as u64;
        self.record_ns(frame_id, stage, duration_ns, budget_ms)
    }

    pub fn record_ns(
        &mut self,
        frame_id: u64,
        stage: &str,
        duration_ns: u64,
        budget_ms: f64,
    ) -> bool {
        let budget_ns = (budget_ms.max(0.0) * 1e6) as u64;
        let sample = StageSample::new(
            frame_id,
            &format!("{}.{stage}", self.prefix),
            duration_ns,
            budget_ns,
        );
        let missed = sample.missed == 1;
        if self.pending.len() < MAX_STAGES_PER_MESSAGE {
            self.pending.push(sample);
        }
        missed
    }

    /// Publish what was recorded for `frame_id`.
    pub fn flush(&mut self, frame_id: u64) -> Result<(), IpcError> {
        if self.pending.is_empty() {
            return Ok(());
        }
        let pending = std::mem::take(&mut self.pending);
        let mut sample = self
            .publisher
            .loan_slice_uninit(pending.len())
            .ctx(|| "loan stats".into())?;
        *sample.user_header_mut() = StatsHeader {
            version: WIRE_VERSION,
            _pad: 0,
            frame_id,
        };
        let sample = sample.write_from_slice(&pending);
        sample.send().ctx(|| "send stats".into())?;
        self.pending = pending;
        self.pending.clear();
        Ok(())
    }
}
