//! The live loop: the frame scheduler on the calling thread, playing the worker's frames out to the sink writer at
//! the output rate, measuring the run and publishing its snapshots.

use super::intervals::Intervals;
use super::report::{LiveReport, ReportInputs, StatsPublisher};
use super::sink_writer::SinkWriter;
use super::sources::SourceCounters;
use super::worker::WorkerHandle;
use super::LiveOptions;
use crate::clock::{Clock, MonotonicClock};
use crate::config::Config;
use crate::error::Error;
use crate::scheduler::FrameScheduler;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// The loop sleeps at most this long between checks (seconds), to collect frames from the worker.
const MAX_SLEEP: f64 = 0.005;
/// The last fraction of a wait before a slot is spun, not slept (seconds): wake-up latency would otherwise
/// show as jitter. Shorter with a realtime priority (prompt wake-ups).
const SPIN_RT: f64 = 0.0003;
const SPIN: f64 = 0.0012;

/// The frame scheduler's loop on the calling thread, and what it measures.
pub(super) struct LiveLoop {
    pub(super) sched: FrameScheduler,
    pub(super) clock: MonotonicClock,
    pub(super) started: Instant,
    pub(super) source: SourceCounters,
    pub(super) reopens: Arc<AtomicU64>,
    pub(super) algorithmic_latency: f64,
    pub(super) models_ready_seconds: f64,
    pub(super) first_frame: Option<f64>,
    pub(super) first_audio: Option<f64>,
    pub(super) publisher: Option<StatsPublisher>,
    /// The source's sample rate (Hz).
    pub(super) source_rate: u32,
    /// The run over time, when asked for.
    pub(super) intervals: Option<Intervals>,
}

impl LiveLoop {
    /// Plays frames out until the run ends (stop, duration, or the worker finished and every frame is out).
    pub(super) fn run(
        &mut self,
        cfg: &Config,
        opts: &LiveOptions,
        worker: &WorkerHandle,
        writer: &SinkWriter,
    ) -> Result<(), Error> {
        let priority = cfg.runtime.scheduler_rt_priority;
        let rt = priority > 0 && crate::rt::try_realtime(priority);
        if priority > 0 && !rt {
            log::warn!(
                "realtime priority for the frame scheduler was refused; running at normal priority"
            );
        }
        let mut printer = opts.stats.then(StatsPrinter::new);
        loop {
            if opts.stop.load(Ordering::Relaxed)
                || opts.duration.is_some_and(|d| self.started.elapsed() >= d)
            {
                break;
            }
            if self.tick(worker, writer) {
                break;
            }
            if let Some(p) = printer.as_mut() {
                p.maybe_print(&self.sched, worker, &self.source);
            }
            self.close_interval(worker, false);
            self.wait_for_next_slot(if rt { SPIN_RT } else { SPIN });
        }
        if rt {
            crate::rt::normal();
        }
        self.close_interval(worker, true);
        Ok(())
    }

    /// One pass: collects the worker's frames, emits the due slot, publishes a snapshot if due. True when the
    /// worker finished and every frame has been played out.
    /// Closes the interval log's period if it is over (or, with `force`, the last one).
    fn close_interval(&mut self, worker: &WorkerHandle, force: bool) {
        if let Some(iv) = self.intervals.as_mut() {
            let now = self.started.elapsed().as_secs_f64();
            let busy = worker.counters.busy_ns.load(Ordering::Relaxed);
            iv.maybe_close(now, force, &self.sched.counters, busy);
        }
    }

    fn receive(&mut self, worker: &WorkerHandle) {
        while let Ok(f) = worker.frames.try_recv() {
            if let Some(iv) = self.intervals.as_mut() {
                iv.record(&f);
            }
            self.sched.push(f);
        }
    }

    fn tick(&mut self, worker: &WorkerHandle, writer: &SinkWriter) -> bool {
        self.receive(worker);
        if self.first_audio.is_none() && self.source.started() {
            // The first block's own time stamp (the clock starts with the run), which may precede the loop.
            self.first_audio = Some(
                self.source
                    .first_block()
                    .unwrap_or_else(|| self.started.elapsed().as_secs_f64()),
            );
        }
        let now = self.clock.now();
        if let Some(out) = self.sched.tick(now) {
            if out.latency.is_some() && self.first_frame.is_none() {
                self.first_frame = Some(self.started.elapsed().as_secs_f64());
            }
            writer.send(out);
        }
        if let Some(mut p) = self.publisher.take() {
            p.maybe_publish(now, || self.report(worker, writer));
            self.publisher = Some(p);
        }
        if worker.is_finished() {
            self.receive(worker);
            return self.sched.queued() == 0;
        }
        false
    }

    /// Sleeps until shortly before the next slot (at most [`MAX_SLEEP`], to collect frames), then spins the last
    /// `spin` seconds.
    fn wait_for_next_slot(&self, spin: f64) {
        let wait = self
            .sched
            .next_due()
            .map(|d| d - self.clock.now())
            .unwrap_or(MAX_SLEEP)
            .clamp(0.0, MAX_SLEEP);
        if wait > spin {
            std::thread::sleep(Duration::from_secs_f64(wait - spin));
        } else {
            std::hint::spin_loop();
        }
    }

    /// The report so far.
    pub(super) fn report(&self, worker: &WorkerHandle, writer: &SinkWriter) -> LiveReport {
        LiveReport::assemble(&ReportInputs {
            scheduler: &self.sched,
            worker: &worker.counters,
            source: &self.source,
            device_reopens: self.reopens.load(Ordering::Relaxed),
            sink_dropped: writer.dropped(),
            algorithmic_latency: self.algorithmic_latency,
            models_ready_seconds: self.models_ready_seconds,
            wall_seconds: self.started.elapsed().as_secs_f64(),
            first_frame_seconds: self.first_frame,
            first_audio_seconds: self.first_audio,
            source_rate: self.source_rate,
        })
    }
}

/// `--stats`: one line a second on stderr.
struct StatsPrinter {
    last: Instant,
    busy_at_last: u64,
}

impl StatsPrinter {
    const PERIOD: Duration = Duration::from_secs(1);

    fn new() -> Self {
        StatsPrinter {
            last: Instant::now(),
            busy_at_last: 0,
        }
    }

    fn maybe_print(
        &mut self,
        sched: &FrameScheduler,
        worker: &WorkerHandle,
        source: &SourceCounters,
    ) {
        if self.last.elapsed() < Self::PERIOD {
            return;
        }
        let busy = worker.counters.busy_ns.load(Ordering::Relaxed);
        let share = (busy - self.busy_at_last) as f64 / self.last.elapsed().as_nanos() as f64;
        self.busy_at_last = busy;
        self.last = Instant::now();
        let (full, backlog) = source.dropped();
        eprintln!(
            "stats: capture->ready {} | compute {} | shown {} | late {} held {} dropped {} | audio dropped {} | worker cpu {:.1}%",
            sched.ready_latency.summary_ms(),
            sched.compute_latency.summary_ms(),
            sched.display_latency.summary_ms(),
            sched.counters.late,
            sched.counters.held,
            sched.counters.dropped + worker.counters.frames_dropped.load(Ordering::Relaxed),
            full + backlog,
            share * 100.0
        );
        eprintln!("stats: {}", worker.counters.stages.latest().summary());
    }
}
