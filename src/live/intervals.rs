//! A live run over time: one [`IntervalRow`] per period (latency quantiles of the frames received in it, frame
//! counts, the worker's CPU share and the process's resident memory), for long runs (`latency-bench.sh
//! --minutes`: flat or not) and `adamesh bench`'s plots. Kept by the live loop; the histograms are preallocated
//! and reused, one row is pushed per period.

use crate::frame::AnimationFrame;
use crate::latency::LatencyHistogram;
use crate::scheduler::SchedulerCounters;
use parking_lot::Mutex;
use serde::Serialize;
use std::sync::Arc;
use std::time::Duration;

/// One period of a live run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct IntervalRow {
    /// End of the period, seconds since the live loop started.
    pub end_seconds: f64,
    /// Frames the scheduler received from the worker in the period.
    pub frames: u64,
    /// Capture -> ready of those frames (ms).
    pub ready_p50_ms: Option<f64>,
    pub ready_p99_ms: Option<f64>,
    pub ready_max_ms: Option<f64>,
    /// Capture of the newest needed sample -> ready (ms).
    pub compute_p99_ms: Option<f64>,
    /// Late, held and dropped (scheduler queue) slots in the period.
    pub late: u64,
    pub held: u64,
    pub dropped: u64,
    /// The worker's pipeline steps as a share of one core over the period.
    pub worker_cpu_share: f64,
    /// The process's resident memory at the end of the period (MB; None where /proc is absent).
    pub rss_mb: Option<f64>,
}

/// One frame as the scheduler received it (`adamesh bench`'s per-frame plot).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FrameSample {
    /// Stream time of the audio the frame shows (seconds, the capture clock).
    pub audio_time: f64,
    /// Capture -> ready and newest-sample -> ready (ms).
    pub ready_ms: f64,
    pub compute_ms: f64,
}

/// Where a run's rows go: the period, and lists the caller reads after the run.
#[derive(Debug, Clone)]
pub struct IntervalLog {
    pub period: Duration,
    pub rows: Arc<Mutex<Vec<IntervalRow>>>,
    /// Every frame's latencies, up to the capacity given to [`IntervalLog::with_frames`] (reserved up front:
    /// no allocation while the run goes).
    pub frames: Arc<Mutex<Vec<FrameSample>>>,
}

impl IntervalLog {
    pub fn new(period: Duration) -> Self {
        Self::with_frames(period, 0)
    }

    /// Also keeps the first `frames` frames' latencies.
    pub fn with_frames(period: Duration, frames: usize) -> Self {
        IntervalLog {
            period,
            rows: Arc::new(Mutex::new(Vec::new())),
            frames: Arc::new(Mutex::new(Vec::with_capacity(frames))),
        }
    }

    /// The rows so far.
    pub fn rows(&self) -> Vec<IntervalRow> {
        self.rows.lock().clone()
    }

    /// The frames kept so far.
    pub fn frames(&self) -> Vec<FrameSample> {
        self.frames.lock().clone()
    }
}

/// The process's resident set size in MB (Linux /proc/self/statm).
pub fn rss_mb() -> Option<f64> {
    let statm = std::fs::read_to_string("/proc/self/statm").ok()?;
    let pages: f64 = statm.split_whitespace().nth(1)?.parse().ok()?;
    // SAFETY: sysconf has no preconditions.
    let page = unsafe { libc::sysconf(libc::_SC_PAGESIZE) };
    (page > 0).then(|| pages * page as f64 / 1e6)
}

/// The live loop's state for an [`IntervalLog`].
pub(super) struct Intervals {
    log: IntervalLog,
    ready: LatencyHistogram,
    compute: LatencyHistogram,
    frames: u64,
    start: f64,
    busy_at_start: u64,
    at_start: SchedulerCounters,
}

impl Intervals {
    pub(super) fn new(log: IntervalLog, now: f64) -> Self {
        Intervals {
            log,
            ready: LatencyHistogram::new(),
            compute: LatencyHistogram::new(),
            frames: 0,
            start: now,
            busy_at_start: 0,
            at_start: SchedulerCounters::default(),
        }
    }

    /// A frame the scheduler is about to receive.
    pub(super) fn record(&mut self, f: &AnimationFrame) {
        let (ready, compute) = (f.ready_time - f.audio_time, f.ready_time - f.capture_time);
        self.ready.record(ready);
        self.compute.record(compute);
        self.frames += 1;
        let mut kept = self.log.frames.lock();
        if kept.len() < kept.capacity() {
            kept.push(FrameSample {
                audio_time: f.audio_time,
                ready_ms: ready * 1e3,
                compute_ms: compute * 1e3,
            });
        }
    }

    /// Closes the period if it is over at `now` (seconds since the loop started), or always with `force` (the
    /// run's end, if the period saw frames).
    pub(super) fn maybe_close(
        &mut self,
        now: f64,
        force: bool,
        counters: &SchedulerCounters,
        busy_ns: u64,
    ) {
        let elapsed = now - self.start;
        if !(elapsed >= self.log.period.as_secs_f64() || (force && self.frames > 0)) {
            return;
        }
        let ms = |v: Option<f64>| v.map(|x| x * 1e3);
        let row = IntervalRow {
            end_seconds: now,
            frames: self.frames,
            ready_p50_ms: ms(self.ready.quantile(0.5)),
            ready_p99_ms: ms(self.ready.quantile(0.99)),
            ready_max_ms: (self.frames > 0).then(|| self.ready.max() * 1e3),
            compute_p99_ms: ms(self.compute.quantile(0.99)),
            late: counters.late - self.at_start.late,
            held: counters.held - self.at_start.held,
            dropped: counters.dropped - self.at_start.dropped,
            worker_cpu_share: if elapsed > 0.0 {
                busy_ns.saturating_sub(self.busy_at_start) as f64 * 1e-9 / elapsed
            } else {
                0.0
            },
            rss_mb: rss_mb(),
        };
        self.log.rows.lock().push(row);
        self.ready.clear();
        self.compute.clear();
        self.frames = 0;
        self.start = now;
        self.busy_at_start = busy_ns;
        self.at_start = *counters;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::FaceState;

    #[test]
    fn one_row_per_period_with_the_periods_own_frames() {
        let log = IntervalLog::with_frames(Duration::from_secs(1), 3);
        let mut iv = Intervals::new(log.clone(), 0.0);
        let mut c = SchedulerCounters::default();
        for i in 0..25u64 {
            let t = i as f64 * 0.04;
            iv.record(&AnimationFrame {
                index: i,
                face: FaceState::NEUTRAL,
                audio_time: t,
                capture_time: t + 0.08,
                ready_time: t + 0.09,
            });
            iv.maybe_close(t, false, &c, 0);
        }
        c.late = 2;
        iv.maybe_close(1.0, false, &c, 100_000_000);
        iv.record(&AnimationFrame {
            index: 25,
            face: FaceState::NEUTRAL,
            audio_time: 1.0,
            capture_time: 1.2,
            ready_time: 1.25,
        });
        iv.maybe_close(1.3, true, &c, 130_000_000);
        iv.maybe_close(1.4, true, &c, 130_000_000);
        let rows = log.rows();
        assert_eq!(rows.len(), 2, "{rows:?}");
        let kept = log.frames();
        assert_eq!(kept.len(), 3, "only as many as reserved");
        assert!((kept[1].ready_ms - 90.0).abs() < 1e-6 && (kept[1].compute_ms - 10.0).abs() < 1e-6);
        assert_eq!(rows[0].frames, 25);
        assert_eq!(rows[0].late, 2);
        assert!((rows[0].ready_p99_ms.expect("frames") - 90.1).abs() < 0.11);
        assert!((rows[0].worker_cpu_share - 0.1).abs() < 1e-9);
        assert_eq!(rows[1].frames, 1);
        assert_eq!(rows[1].late, 0);
        assert!((rows[1].ready_p50_ms.expect("one") - 250.1).abs() < 0.11);
        #[cfg(target_os = "linux")]
        assert!(rows[1].rss_mb.is_some_and(|m| m > 1.0));
    }
}
