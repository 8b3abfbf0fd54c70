//! Where a live run's time goes: a histogram per pipeline stage ([`crate::pipeline::timing`]) and per part of a
//! frame's compute latency, recorded by the inference worker without allocation or locks (its own
//! [`LatencyHistogram`]s), and published as plain quantiles ([`StageReport`]) a few times a second for the
//! report, `--stats` and the HUD.
//!
//! A frame's compute latency (capture of the newest sample it needs -> ready) splits into
//! `block_wait` (that sample's capture -> the end of the capture block delivering it: the device period),
//! `pickup` (the block's callback -> the worker starting the step that uses it) and `critical_step` (that step's
//! compute up to the frame being sent). `deferred_step` is the pose work run after the frames were sent.

use crate::latency::LatencyHistogram;
use crate::pipeline::timing::{Stage, StepTimes, STAGES};
use parking_lot::Mutex;
use serde::Serialize;
use std::sync::Arc;

/// p50 / p99 of one stage (milliseconds) and how often it was measured.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct StageQuantiles {
    pub p50_ms: Option<f64>,
    pub p99_ms: Option<f64>,
    pub max_ms: Option<f64>,
    pub count: u64,
}

impl StageQuantiles {
    fn of(h: &LatencyHistogram) -> Self {
        let ms = |v: Option<f64>| v.map(|x| x * 1e3);
        let n = h.count();
        StageQuantiles {
            p50_ms: ms(h.quantile(0.5)),
            p99_ms: ms(h.quantile(0.99)),
            max_ms: (n > 0).then(|| h.max() * 1e3),
            count: n,
        }
    }
}

/// The per-stage breakdown of a live run (`stages` in `--report` JSON). Pipeline stages are per run of the stage
/// (a stage that did not run in a step is not recorded for it); their times include the ONNX Runtime overhead,
/// which `ort_overhead` also shows alone (per step, summed over the step's model calls).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct StageReport {
    pub resample: StageQuantiles,
    pub encoder_frontend: StageQuantiles,
    /// The split encoder's context graph, or the whole-window encoder.
    pub encoder_context: StageQuantiles,
    pub expression: StageQuantiles,
    pub pose_mel: StageQuantiles,
    pub pose_gpt: StageQuantiles,
    pub vq_decode: StageQuantiles,
    pub ort_overhead: StageQuantiles,
    /// Per frame: the step's compute up to the frame being sent (resample .. expression).
    pub critical_step: StageQuantiles,
    /// Per step with pose work: the pose stage after the frames were sent (off the critical path).
    pub deferred_step: StageQuantiles,
    /// Per frame: capture of the newest sample it needs -> its capture block's callback (device period).
    pub block_wait: StageQuantiles,
    /// Per frame: that callback -> the worker starting the step (wake-up and queueing).
    pub pickup: StageQuantiles,
}

impl StageReport {
    /// The stages as (name, quantiles), in pipeline order, then the parts of the compute latency.
    pub fn rows(&self) -> [(&'static str, StageQuantiles); 12] {
        [
            ("resample", self.resample),
            ("encoder_frontend", self.encoder_frontend),
            ("encoder_context", self.encoder_context),
            ("expression", self.expression),
            ("pose_mel", self.pose_mel),
            ("pose_gpt", self.pose_gpt),
            ("vq_decode", self.vq_decode),
            ("ort_overhead", self.ort_overhead),
            ("critical_step", self.critical_step),
            ("deferred_step", self.deferred_step),
            ("block_wait", self.block_wait),
            ("pickup", self.pickup),
        ]
    }

    /// One line: `name p50/p99` in milliseconds for every stage that ran (`--stats`, the end-of-run summary).
    pub fn summary(&self) -> String {
        let mut line = String::from("stages p50/p99 ms:");
        for (name, q) in self.rows() {
            if let (Some(a), Some(b)) = (q.p50_ms, q.p99_ms) {
                line.push_str(&format!(" {name} {a:.1}/{b:.1}"));
            }
        }
        line
    }
}

/// Index of the rows after the pipeline stages.
const CRITICAL: usize = STAGES;
const DEFERRED: usize = STAGES + 1;
const BLOCK_WAIT: usize = STAGES + 2;
const PICKUP: usize = STAGES + 3;
const ROWS: usize = STAGES + 4;

/// The worker's histograms (owned by the worker thread; never shared).
pub struct StageStats {
    rows: Vec<LatencyHistogram>,
}

impl Default for StageStats {
    fn default() -> Self {
        Self::new()
    }
}

impl StageStats {
    pub fn new() -> Self {
        StageStats {
            rows: (0..ROWS).map(|_| LatencyHistogram::new()).collect(),
        }
    }

    /// Records the stages that ran in one step.
    pub fn record_step(&mut self, t: &StepTimes) {
        for s in Stage::ALL {
            if let Some(v) = t.seconds(s) {
                self.rows[s as usize].record(v);
            }
        }
    }

    /// Records one frame's split of its compute latency (seconds).
    pub fn record_frame(&mut self, block_wait: f64, pickup: f64, critical: f64) {
        self.rows[BLOCK_WAIT].record(block_wait);
        self.rows[PICKUP].record(pickup);
        self.rows[CRITICAL].record(critical);
    }

    /// Records the deferred (pose) part of a step (seconds).
    pub fn record_deferred(&mut self, seconds: f64) {
        self.rows[DEFERRED].record(seconds);
    }

    /// The quantiles so far. Walks each histogram up to its p99 bucket (cheap for millisecond values).
    pub fn report(&self) -> StageReport {
        let q = |i: usize| StageQuantiles::of(&self.rows[i]);
        let s = |st: Stage| q(st as usize);
        StageReport {
            resample: s(Stage::Resample),
            encoder_frontend: s(Stage::EncoderFrontend),
            encoder_context: s(Stage::EncoderContext),
            expression: s(Stage::Expression),
            pose_mel: s(Stage::PoseMel),
            pose_gpt: s(Stage::PoseGpt),
            vq_decode: s(Stage::VqDecode),
            ort_overhead: s(Stage::OrtOverhead),
            critical_step: q(CRITICAL),
            deferred_step: q(DEFERRED),
            block_wait: q(BLOCK_WAIT),
            pickup: q(PICKUP),
        }
    }

    pub fn clear(&mut self) {
        self.rows.iter_mut().for_each(LatencyHistogram::clear);
    }
}

/// The newest [`StageReport`], shared between the worker (writer) and the live loop (reader): a copy under a
/// short lock.
#[derive(Debug, Default)]
pub struct StageCell(Mutex<StageReport>);

impl StageCell {
    pub fn new() -> Arc<Self> {
        Arc::new(Self::default())
    }

    pub fn publish(&self, r: StageReport) {
        *self.0.lock() = r;
    }

    pub fn latest(&self) -> StageReport {
        *self.0.lock()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn records_only_stages_that_ran_and_frame_parts() {
        let mut s = StageStats::new();
        let mut t = StepTimes::default();
        t.ns[Stage::Expression as usize] = 2_000_000;
        t.runs[Stage::Expression as usize] = 1;
        s.record_step(&t);
        s.record_step(&StepTimes::default());
        s.record_frame(0.004, 0.001, 0.003);
        s.record_deferred(0.002);
        let r = s.report();
        assert_eq!(r.expression.count, 1);
        assert!((r.expression.p50_ms.expect("ran") - 2.1).abs() < 0.11);
        assert_eq!(r.pose_gpt.count, 0);
        assert_eq!(r.pose_gpt.p99_ms, None);
        assert_eq!(r.block_wait.count, 1);
        assert!((r.block_wait.p99_ms.expect("one") - 4.1).abs() < 0.11);
        assert_eq!(r.critical_step.count, 1);
        assert_eq!(r.deferred_step.count, 1);
        let line = r.summary();
        assert!(line.contains("expression 2.1/2.1"), "{line}");
        assert!(!line.contains("pose_gpt"), "{line}");
        let cell = StageCell::new();
        cell.publish(r);
        assert_eq!(cell.latest(), r);
        s.clear();
        assert_eq!(s.report().expression.count, 0);
    }

    #[test]
    fn recording_and_reporting_do_not_allocate() {
        let mut s = StageStats::new();
        let cell = StageCell::new();
        crate::pipeline::timing::add(Stage::Resample, 1);
        let _ = crate::pipeline::timing::take();
        assert_no_alloc::assert_no_alloc(|| {
            crate::pipeline::timing::add(Stage::PoseGpt, 1_500_000);
            let t = crate::pipeline::timing::take();
            s.record_step(&t);
            s.record_frame(0.003, 0.0005, 0.006);
            s.record_deferred(0.001);
            cell.publish(s.report());
        });
        assert_eq!(cell.latest().pose_gpt.count, 1);
    }

    #[test]
    fn the_json_names_every_stage() {
        let j = serde_json::to_value(StageReport::default()).expect("serialises");
        for s in Stage::ALL {
            assert!(j.get(s.name()).is_some(), "{} missing", s.name());
        }
        for k in ["critical_step", "deferred_step", "block_wait", "pickup"] {
            let v = j.get(k).expect("present");
            assert!(v.get("p50_ms").is_some() && v.get("p99_ms").is_some());
        }
    }
}
