//! What a live run measured: [`LiveReport`], one plain-data type for the end-of-run report (`adamesh live
//! --report`, serialised as JSON), the `--stats` lines and the viewer's HUD, which receives snapshots of it
//! through a [`LiveStatsCell`] filled by a [`StatsPublisher`] on the live loop's thread.

use super::sources::SourceCounters;
use super::stages::StageReport;
use super::worker::WorkerCounters;
use crate::scheduler::FrameScheduler;
use parking_lot::Mutex;
use serde::Serialize;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;

/// How often the live loop publishes a snapshot for the HUD (seconds).
pub const PUBLISH_PERIOD: f64 = 0.25;

/// What a live run measured, from its start. Plain `Copy` data (no allocation to copy or publish). The JSON
/// field names are what `scripts/latency-bench.sh` and the tests read.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct LiveReport {
    /// Frames the scheduler emitted (shown or held).
    pub frames_shown: u64,
    /// Slots filled by holding (or decaying) the last face.
    pub held: u64,
    /// Slots whose held face was decaying toward neutral.
    pub decayed: u64,
    /// Frames that arrived after their slot and were discarded.
    pub late: u64,
    /// Frames dropped by the scheduler's queue and by the worker's full channel.
    pub dropped: u64,
    /// Slots skipped because the loop fell behind.
    pub skipped: u64,
    /// Timeline restarts (a reopened device).
    pub timeline_resyncs: u64,
    /// Frames the scheduler received from the worker.
    pub frames_received: u64,
    /// Frames the worker computed (sent or dropped).
    pub frames_from_worker: u64,
    /// Frames the worker could not queue (part of `dropped`).
    pub frames_dropped_by_worker: u64,
    /// Frames in the capture -> shown histogram.
    pub latency_samples: u64,
    /// Capture -> frame-ready latency (ms); None before the first frame.
    pub ready_p50_ms: Option<f64>,
    pub ready_p99_ms: Option<f64>,
    /// Capture of the newest sample a frame needs -> frame ready (processing only, ms).
    pub compute_p99_ms: Option<f64>,
    pub algorithmic_latency_ms: f64,
    pub playout_delay_ms: f64,
    /// Capture -> shown latency (ms); None before the first shown frame.
    pub display_p50_ms: Option<f64>,
    pub display_p99_ms: Option<f64>,
    /// Emission time minus due time (ms).
    pub jitter_p99_ms: Option<f64>,
    /// The worker's pipeline steps, as a share of one core over the run.
    pub worker_cpu_share: f64,
    /// Audio dropped because the ring was full, and by the backlog policy (samples).
    pub audio_dropped_full: u64,
    pub audio_dropped_backlog: u64,
    /// When the first real frame was shown, from start.
    pub first_frame_seconds: Option<f64>,
    /// When the first audio reached the ring (first capture callback or feeder block), from start.
    pub first_audio_seconds: Option<f64>,
    /// When the models were loaded, bound and warmed up, from start.
    pub models_ready_seconds: f64,
    pub wall_seconds: f64,
    pub device_reopens: u64,
    /// Frames the sink writer could not take (its queue was full).
    pub sink_dropped: u64,
    /// Pipeline steps that failed (error or panic) and were recovered from by a reset (worker failure policy).
    pub worker_recoveries: u64,
    /// Pipeline resets after the backlog policy dropped audio (the worker had fallen behind).
    pub backlog_resyncs: u64,
    /// Gaps in the source's time after which frames were renumbered to follow the audio clock (a paused
    /// writer, a stalled device; see `crate::timeline`).
    pub gap_resyncs: u64,
    /// Mean capture block (device period or feeder block) over the run, ms; None before the first block.
    pub block_period_ms: Option<f64>,
    /// Capture blocks delivered.
    pub capture_blocks: u64,
    /// Overruns the capture device reported (the stream went on).
    pub xruns: u64,
    /// Where the time goes: per pipeline stage and per part of the compute latency (see `live::stages`).
    pub stages: StageReport,
}

/// Everything a [`LiveReport`] is made of, borrowed from the live loop.
pub struct ReportInputs<'a> {
    pub scheduler: &'a FrameScheduler,
    pub worker: &'a WorkerCounters,
    pub source: &'a SourceCounters,
    pub device_reopens: u64,
    pub sink_dropped: u64,
    /// Seconds.
    pub algorithmic_latency: f64,
    pub models_ready_seconds: f64,
    pub wall_seconds: f64,
    pub first_frame_seconds: Option<f64>,
    pub first_audio_seconds: Option<f64>,
    /// The source's sample rate (Hz).
    pub source_rate: u32,
}

impl LiveReport {
    /// The report of `i`. Walks the latency histograms up to their quantiles (cheap for latencies under a
    /// second); no allocation.
    pub fn assemble(i: &ReportInputs) -> LiveReport {
        let s = i.scheduler;
        let ms = |v: Option<f64>| v.map(|x| x * 1e3);
        let w = i.worker;
        let worker_dropped = w.frames_dropped.load(Ordering::Relaxed);
        let busy = w.busy_ns.load(Ordering::Relaxed) as f64 * 1e-9;
        let (audio_dropped_full, audio_dropped_backlog) = i.source.dropped();
        let (capture_blocks, samples_in, xruns) = i.source.blocks();
        LiveReport {
            frames_shown: s.counters.emitted,
            held: s.counters.held,
            decayed: s.counters.decayed,
            late: s.counters.late,
            dropped: s.counters.dropped + worker_dropped,
            skipped: s.counters.skipped,
            timeline_resyncs: s.counters.resyncs,
            frames_received: s.counters.received,
            frames_from_worker: w.frames.load(Ordering::Relaxed),
            frames_dropped_by_worker: worker_dropped,
            latency_samples: s.display_latency.count(),
            ready_p50_ms: ms(s.ready_latency.quantile(0.5)),
            ready_p99_ms: ms(s.ready_latency.quantile(0.99)),
            compute_p99_ms: ms(s.compute_latency.quantile(0.99)),
            algorithmic_latency_ms: i.algorithmic_latency * 1e3,
            playout_delay_ms: s.settings().playout_delay * 1e3,
            display_p50_ms: ms(s.display_latency.quantile(0.5)),
            display_p99_ms: ms(s.display_latency.quantile(0.99)),
            jitter_p99_ms: ms(s.jitter.quantile(0.99)),
            worker_cpu_share: if i.wall_seconds > 0.0 {
                busy / i.wall_seconds
            } else {
                0.0
            },
            audio_dropped_full,
            audio_dropped_backlog,
            first_frame_seconds: i.first_frame_seconds,
            first_audio_seconds: i.first_audio_seconds,
            models_ready_seconds: i.models_ready_seconds,
            wall_seconds: i.wall_seconds,
            device_reopens: i.device_reopens,
            sink_dropped: i.sink_dropped,
            worker_recoveries: w.recoveries.load(Ordering::Relaxed),
            backlog_resyncs: w.backlog_resyncs.load(Ordering::Relaxed),
            gap_resyncs: w.gap_resyncs.load(Ordering::Relaxed),
            block_period_ms: (capture_blocks > 0 && i.source_rate > 0).then(|| {
                samples_in as f64 / capture_blocks as f64 / f64::from(i.source_rate) * 1e3
            }),
            capture_blocks,
            xruns,
            stages: w.stages.latest(),
        }
    }

    /// The one-line summary `adamesh live` prints at the end.
    pub fn summary(&self) -> String {
        let ms = |v: Option<f64>| v.map_or("-".into(), |x| format!("{x:.1} ms"));
        let secs = |v: Option<f64>| v.map_or("-".into(), |s| format!("{s:.2} s"));
        format!(
            "live: {} frames shown ({} held, {} late, {} dropped, {} skipped) in {:.1} s; capture->ready latency \
             p50 {} p99 {} (algorithmic {:.0} ms, playout delay {:.0} ms); shown latency p99 {}; jitter p99 {}; \
             worker cpu {:.1}%; first frame after {} (models ready {:.2} s, first audio {})",
            self.frames_shown,
            self.held,
            self.late,
            self.dropped,
            self.skipped,
            self.wall_seconds,
            ms(self.ready_p50_ms),
            ms(self.ready_p99_ms),
            self.algorithmic_latency_ms,
            self.playout_delay_ms,
            ms(self.display_p99_ms),
            ms(self.jitter_p99_ms),
            self.worker_cpu_share * 100.0,
            secs(self.first_frame_seconds),
            self.models_ready_seconds,
            secs(self.first_audio_seconds),
        )
    }
}

/// The newest [`LiveReport`] snapshot, shared between the live loop (writer) and the render thread (reader).
/// Neither side waits for the other beyond a copy.
#[derive(Debug, Default)]
pub struct LiveStatsCell {
    latest: Mutex<Option<LiveReport>>,
    version: AtomicU64,
}

impl LiveStatsCell {
    pub fn new() -> Arc<Self> {
        Arc::new(Self::default())
    }

    pub fn publish(&self, report: LiveReport) {
        *self.latest.lock() = Some(report);
        self.version.fetch_add(1, Ordering::Release);
    }

    /// The newest snapshot; None before the first.
    pub fn latest(&self) -> Option<LiveReport> {
        *self.latest.lock()
    }

    /// Snapshots published so far.
    pub fn version(&self) -> u64 {
        self.version.load(Ordering::Acquire)
    }
}

/// Publishes report snapshots into a [`LiveStatsCell`] at most every [`PUBLISH_PERIOD`].
#[derive(Debug)]
pub struct StatsPublisher {
    cell: Arc<LiveStatsCell>,
    next: f64,
}

impl StatsPublisher {
    pub fn new(cell: Arc<LiveStatsCell>) -> Self {
        StatsPublisher {
            cell,
            next: f64::NEG_INFINITY,
        }
    }

    /// Publishes `report()` if the period has passed at `now` (seconds, any monotonic origin); true if it did.
    pub fn maybe_publish(&mut self, now: f64, report: impl FnOnce() -> LiveReport) -> bool {
        if now < self.next {
            return false;
        }
        self.next = now + PUBLISH_PERIOD;
        self.cell.publish(report());
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::audio::ring::capture_ring;
    use crate::frame::{AnimationFrame, FaceState};
    use crate::scheduler::SchedulerSettings;

    #[test]
    fn publisher_reads_the_scheduler_at_most_four_times_a_second() {
        let mut sched = FrameScheduler::new(SchedulerSettings {
            fps: 25.0,
            model_fps: 25.0,
            playout_delay: 0.1,
            hold: 0.2,
            decay: 0.3,
            queue_frames: 16,
        });
        let worker = WorkerCounters::default();
        worker.frames_dropped.store(2, Ordering::Relaxed);
        let (_, consumer) = capture_ring(16, 4);
        let source = SourceCounters::new(consumer.counters().clone(), Default::default());
        let cell = LiveStatsCell::new();
        let mut p = StatsPublisher::new(cell.clone());
        assert_eq!(cell.latest(), None);
        for i in 0..10u64 {
            let t = i as f64 * 0.04;
            sched.push(AnimationFrame {
                index: i,
                face: FaceState::NEUTRAL,
                audio_time: t,
                capture_time: t + 0.02,
                ready_time: t + 0.05,
            });
        }
        let report = |sched: &FrameScheduler| {
            LiveReport::assemble(&ReportInputs {
                scheduler: sched,
                worker: &worker,
                source: &source,
                device_reopens: 0,
                sink_dropped: 0,
                algorithmic_latency: 0.08,
                models_ready_seconds: 0.0,
                wall_seconds: 1.0,
                first_frame_seconds: None,
                first_audio_seconds: None,
                source_rate: 16_000,
            })
        };
        let mut published = 0;
        let mut t = 0.0;
        while t < 1.0 {
            sched.tick(t);
            if p.maybe_publish(t, || report(&sched)) {
                published += 1;
            }
            t += 0.01;
        }
        assert_eq!(published, 4);
        assert_eq!(cell.version(), 4);
        assert!(cell.latest().expect("published").frames_shown <= sched.counters.emitted);
        assert!(p.maybe_publish(1.5, || report(&sched)));
        let s = cell.latest().expect("published");
        assert_eq!(s.frames_shown, sched.counters.emitted);
        assert_eq!(s.dropped, sched.counters.dropped + 2);
        assert_eq!(s.latency_samples, sched.display_latency.count());
        assert!(s.latency_samples > 0 && s.display_p50_ms.is_some());
        assert_eq!(s.algorithmic_latency_ms, 80.0);
    }

    #[test]
    fn the_json_has_the_fields_scripts_read() {
        let j = serde_json::to_value(LiveReport::default()).expect("serialises");
        for field in [
            "frames_shown",
            "held",
            "late",
            "dropped",
            "skipped",
            "frames_from_worker",
            "ready_p50_ms",
            "ready_p99_ms",
            "compute_p99_ms",
            "algorithmic_latency_ms",
            "playout_delay_ms",
            "display_p50_ms",
            "display_p99_ms",
            "jitter_p99_ms",
            "worker_cpu_share",
            "audio_dropped_full",
            "audio_dropped_backlog",
            "first_frame_seconds",
            "first_audio_seconds",
            "models_ready_seconds",
            "wall_seconds",
            "device_reopens",
            "sink_dropped",
            "worker_recoveries",
            "backlog_resyncs",
            "gap_resyncs",
            "block_period_ms",
            "xruns",
            "stages",
        ] {
            assert!(j.get(field).is_some(), "{field} missing from {j}");
        }
    }
}
