//! The inference worker thread: pops audio from the capture ring, runs the [`Pipeline`], stamps each frame with
//! the capture time of the newest sample it depends on, and sends it on a bounded channel.
//!
//! Critical path: each step runs [`Pipeline::step_critical`] (resample, encoder, expression), sends the frames,
//! and only then [`Pipeline::run_deferred`] (Pose GPT and the VQ decoder for later frames, whose audio came
//! earlier), so the pose never delays a frame. The step's parts are timed per stage
//! ([`crate::pipeline::timing`]) and per frame (block wait, pickup, critical step) into the worker's own
//! histograms ([`super::stages`]), published every [`STAGE_PUBLISH`] as plain quantiles.
//!
//! Overflow policy: audio waiting beyond `max_backlog` is dropped oldest-first before processing (see
//! [`crate::audio::ring`]); a full frame channel drops the new frame and counts it (the scheduler side stalled).
//!
//! Timing: frames are numbered and timed by the audio clock (`crate::timeline`): a gap in the source's time
//! (a paused writer, a stalled device: samples arriving late for longer than 0.1 s) renumbers the frames after
//! it so they are due when their audio was captured (`gap_resyncs`), instead of counting time from samples since
//! the start, which made every later frame late for the rest of the run.
//!
//! Failure policy: a pipeline step that returns an error or panics loses its chunk of audio; the worker counts it,
//! resets the pipeline (its streaming state may be half-updated) and goes on with the next chunk, continuing the
//! frame count (the scheduler holds the last face over the gap). Only [`MAX_CONSECUTIVE_FAILURES`] failures in a
//! row end the worker, with the last failure's message: a model that always fails is an error, not a stall.
//! When the backlog policy drops audio (the worker fell behind: an overloaded CPU), the pipeline's sample count
//! no longer matches the ring's positions, so the worker resets it the same way (`backlog_resyncs`): frames stay
//! numbered and timed by the audio they show, and after the overload they are on time again.

use super::stages::{StageCell, StageStats};
use crate::audio::ring::CaptureConsumer;
use crate::clock::Clock;
use crate::error::{panic_message, Error};
use crate::frame::{AnimationFrame, FPS};
use crate::pipeline::{timing, Pipeline, PipelineFrame, StreamingStage};
use crate::timeline::{Observed, Timeline};
use crossbeam_channel::{Receiver, TrySendError};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Failed pipeline steps in a row (error or panic) after which the worker gives up: about 0.5 s of audio at the
/// usual 20 ms pops.
pub const MAX_CONSECUTIVE_FAILURES: u32 = 25;

/// Environment variable for fault injection in resilience tests (`tests/resilience.rs`): a comma-separated list
/// of `panic@N` / `error@N` (N = the 1-based pipeline step that fails that way), `panic@all`, or `stall@N:MS`
/// (step N first sleeps MS milliseconds: an overloaded CPU). Unset in normal use; read once when the worker starts.
pub const FAILPOINT_ENV: &str = "ADAMESH_FAILPOINT";

/// How long the worker sleeps when the ring is empty before looking again: a new block waits for the worker
/// up to this long (`pickup` in the stage report).
const IDLE_POLL: Duration = Duration::from_millis(1);

/// The worker thread's name.
const THREAD: &str = "adamesh-inference";

/// Counters the worker publishes.
#[derive(Debug, Default)]
pub struct WorkerCounters {
    pub frames: AtomicU64,
    pub frames_dropped: AtomicU64,
    /// Nanoseconds spent in pipeline steps.
    pub busy_ns: AtomicU64,
    /// Failed pipeline steps (errors and panics), each one recovered from or, the last, fatal.
    pub errors: AtomicU64,
    /// Pipeline resets after a failed step (the run went on).
    pub recoveries: AtomicU64,
    /// Pipeline resets after the backlog policy dropped audio.
    pub backlog_resyncs: AtomicU64,
    /// Gaps in the source's time (audio late by more than a frame for 0.1 s: a paused writer, a stalled device)
    /// after which frames were renumbered to follow the audio clock (see [`crate::timeline`]).
    pub gap_resyncs: AtomicU64,
    /// The per-stage breakdown, published by the worker about every [`STAGE_PUBLISH`].
    pub stages: StageCell,
}

/// How often the worker publishes its [`StageReport`](super::stages::StageReport) (and at its end).
pub const STAGE_PUBLISH: Duration = Duration::from_millis(100);

/// A failed step's reason, from `catch_unwind`'s result.
fn failure_of(r: std::thread::Result<Result<(), Error>>) -> Option<String> {
    match r {
        Ok(Ok(())) => None,
        Ok(Err(e)) => Some(crate::error::chain(&e)),
        Err(p) => Some(format!("panic: {}", panic_message(p.as_ref()))),
    }
}

/// Injected failures ([`FAILPOINT_ENV`]).
#[derive(Debug, Default, Clone, PartialEq)]
struct Failpoints {
    panic_at: Vec<u64>,
    error_at: Vec<u64>,
    panic_always: bool,
    /// (step, milliseconds): the step first sleeps that long (an overloaded CPU).
    stall_at: Vec<(u64, u64)>,
}

impl Failpoints {
    fn parse(spec: &str) -> Result<Self, Error> {
        let mut f = Failpoints::default();
        for item in spec.split(',').map(str::trim).filter(|s| !s.is_empty()) {
            let bad = || {
                Error::Failpoint(format!(
                    "{FAILPOINT_ENV}: cannot read {item:?} (panic@N, error@N, panic@all, stall@N:MS)"
                ))
            };
            let (kind, at) = item.split_once('@').ok_or_else(bad)?;
            match (kind, at) {
                ("panic", "all") => f.panic_always = true,
                ("panic", n) => f.panic_at.push(n.parse().map_err(|_| bad())?),
                ("stall", spec) => {
                    let (n, ms) = spec.split_once(':').ok_or_else(bad)?;
                    f.stall_at.push((
                        n.parse().map_err(|_| bad())?,
                        ms.parse().map_err(|_| bad())?,
                    ));
                }
                ("error", n) => f.error_at.push(n.parse().map_err(|_| bad())?),
                _ => return Err(bad()),
            }
        }
        Ok(f)
    }

    fn from_env() -> Result<Option<Self>, Error> {
        match std::env::var(FAILPOINT_ENV) {
            Ok(s) => Self::parse(&s).map(Some),
            Err(_) => Ok(None),
        }
    }

    /// Fails step `n` (1-based) the configured way.
    fn hit(&self, n: u64) -> Result<(), Error> {
        for &(at, ms) in &self.stall_at {
            if at == n {
                std::thread::sleep(Duration::from_millis(ms));
            }
        }
        if self.panic_always || self.panic_at.contains(&n) {
            panic!("injected failure at pipeline step {n} ({FAILPOINT_ENV})");
        }
        if self.error_at.contains(&n) {
            return Err(Error::Failpoint(format!(
                "injected error at pipeline step {n} ({FAILPOINT_ENV})"
            )));
        }
        Ok(())
    }
}

/// Source samples per model frame ([`FPS`]); rates that it does not divide round (only [`restart`] uses it).
fn frame_hop(rate: u32) -> u64 {
    let fps = FPS as u64;
    ((rate as u64 + fps / 2) / fps).max(1)
}

/// Resets the pipeline to start again at the first frame boundary at or after ring position `from` (after a
/// failed step or dropped audio); returns that position, the new ring position of the pipeline's sample 0.
fn restart(pipeline: &mut Pipeline, frames: &mut Vec<PipelineFrame>, from: u64, hop: u64) -> u64 {
    frames.clear();
    pipeline.reset();
    from.div_ceil(hop) * hop
}

/// A new audio source for the worker (after a device was reopened).
pub struct SourceSwap {
    pub consumer: CaptureConsumer,
    pub rate: u32,
}

pub struct WorkerHandle {
    pub counters: Arc<WorkerCounters>,
    pub stop: Arc<AtomicBool>,
    pub frames: Receiver<AnimationFrame>,
    thread: Option<std::thread::JoinHandle<Result<(), Error>>>,
}

impl WorkerHandle {
    /// Asks the worker to stop and waits; returns its result.
    pub fn join(mut self) -> Result<(), Error> {
        self.stop.store(true, Ordering::SeqCst);
        match self.thread.take().map(|t| t.join()) {
            Some(Ok(r)) => r,
            Some(Err(p)) => Err(Error::panicked(THREAD, p.as_ref())),
            None => Ok(()),
        }
    }

    pub fn is_finished(&self) -> bool {
        self.thread.as_ref().is_none_or(|t| t.is_finished())
    }
}

pub struct WorkerSettings {
    pub max_backlog: usize,
    pub queue_frames: usize,
    /// The source will end (file/stdin): flush the pipeline when `source_done` is set and the ring is empty.
    pub source_done: Arc<AtomicBool>,
    /// Drop the audio already waiting when the worker starts (a microphone opened while the models loaded):
    /// otherwise the first frames carry the loading time as latency, up to `max_backlog`, and come late.
    pub discard_at_start: bool,
}

/// Starts the worker thread.
pub fn spawn_worker<C: Clock + Clone + 'static>(
    mut pipeline: Pipeline,
    mut consumer: CaptureConsumer,
    clock: C,
    settings: WorkerSettings,
    swap_rx: Receiver<SourceSwap>,
) -> Result<WorkerHandle, Error> {
    let (tx, rx) = crossbeam_channel::bounded::<AnimationFrame>(settings.queue_frames.max(4));
    let counters = Arc::new(WorkerCounters::default());
    let stop = Arc::new(AtomicBool::new(false));
    let (c2, s2) = (counters.clone(), stop.clone());
    let failpoints = Failpoints::from_env()?;
    if failpoints.is_some() {
        log::warn!("{FAILPOINT_ENV} is set: the inference worker will fail on purpose");
    }
    let thread = std::thread::Builder::new()
        .name(THREAD.into())
        .spawn(move || -> Result<(), Error> {
            let mut rate = pipeline.source_rate();
            let mut buf = vec![0.0f32; (rate as usize / 50).max(64)];
            let mut frames: Vec<PipelineFrame> = Vec::with_capacity(16);
            // Capture time of ring position 0 and the frames added by gaps in the audio (see crate::timeline).
            let mut timeline = Timeline::new(rate);
            let mut index_offset = 0u64;
            let mut next_index = 0u64;
            // Ring position of the pipeline's sample 0: 0, or after a reset (a failed step, dropped audio) the
            // first frame boundary after the gap, so that the pipeline's frame k is the source's frame
            // position_offset / hop + k (same index, same audio time, as if nothing had happened).
            let mut position_offset = 0u64;
            let mut hop = frame_hop(rate);
            let mut steps = 0u64;
            let mut failures_in_a_row = 0u32;
            if settings.discard_at_start {
                let n = consumer.discard_waiting();
                if n > 0 {
                    position_offset = restart(&mut pipeline, &mut frames, consumer.position(), hop);
                    log::info!(
                        "inference worker: {:.0} ms of audio captured while the models loaded dropped",
                        n as f64 * 1e3 / f64::from(rate)
                    );
                }
            }
            let mut stats = StageStats::new();
            let mut published = Instant::now();
            // `step_start`: when the step that computed the frame started (clock time), for the breakdown.
            let send = |f: &PipelineFrame,
                        consumer: &mut CaptureConsumer,
                        timeline: &Timeline,
                        (index_offset, position_offset, hop, rate): (u64, u64, u64, u32),
                        stats: &mut StageStats,
                        step_start: Option<f64>| {
                let audio_time = timeline.frame_time(f.index + position_offset / hop);
                let newest = f.newest_source_sample + position_offset;
                let capture_time = consumer.capture_time(newest, rate).unwrap_or(audio_time);
                let index = f.index + position_offset / hop + index_offset + timeline.frame_shift();
                let ready_time = clock.now();
                if let (Some(started), Some(callback)) = (step_start, consumer.callback_time(newest)) {
                    stats.record_frame(
                        callback - capture_time,
                        started - callback,
                        ready_time - started,
                    );
                }
                let af = AnimationFrame {
                    index,
                    audio_time,
                    capture_time,
                    ready_time,
                    face: f.face.sanitized(),
                };
                c2.frames.fetch_add(1, Ordering::Relaxed);
                match tx.try_send(af) {
                    Ok(()) => {}
                    Err(TrySendError::Full(_)) => {
                        c2.frames_dropped.fetch_add(1, Ordering::Relaxed);
                    }
                    Err(TrySendError::Disconnected(_)) => {}
                }
                index + 1
            };
            loop {
                if published.elapsed() >= STAGE_PUBLISH {
                    c2.stages.publish(stats.report());
                    published = Instant::now();
                }
                if s2.load(Ordering::SeqCst) {
                    c2.stages.publish(stats.report());
                    return Ok(());
                }
                if let Ok(new) = swap_rx.try_recv() {
                    // The old source's last frames (waiting for lookahead that will never come) would be seconds
                    // late: drop them, reset, and continue the frame count on the new source.
                    pipeline.reset();
                    if new.rate != rate {
                        pipeline = pipeline.with_source_rate(new.rate)?;
                        rate = new.rate;
                        buf = vec![0.0f32; (rate as usize / 50).max(64)];
                    }
                    consumer = new.consumer;
                    timeline = Timeline::new(rate);
                    index_offset = next_index;
                    position_offset = 0;
                    hop = frame_hop(rate);
                    log::info!("inference worker: new audio source at {rate} Hz, frames continue at {index_offset}");
                }
                if consumer.enforce_backlog(settings.max_backlog) > 0 {
                    // Audio was dropped: restart the pipeline at the next frame boundary after the gap, so that
                    // frame numbers and times keep following the audio (the frames of the gap never come).
                    position_offset = restart(&mut pipeline, &mut frames, consumer.position(), hop);
                    c2.backlog_resyncs.fetch_add(1, Ordering::Relaxed);
                }
                let (n, start) = consumer.pop(&mut buf);
                if n == 0 {
                    if settings.source_done.load(Ordering::SeqCst) && consumer.backlog() == 0 {
                        pipeline.finish(&mut frames)?;
                        let at = (index_offset, position_offset, hop, rate);
                        for f in frames.drain(..) {
                            send(&f, &mut consumer, &timeline, at, &mut stats, None);
                        }
                        c2.stages.publish(stats.report());
                        return Ok(());
                    }
                    std::thread::sleep(IDLE_POLL);
                    continue;
                }
                // The stream's time follows the audio clock: earlier-looking blocks refine the zero (callbacks
                // can be late, never early); blocks late for longer than timeline::GAP_CONFIRM mean time passed
                // without samples (a paused writer, a stalled device): frames after it are renumbered to be due
                // when their audio was captured, and the scheduler holds over the frames that never come.
                let end = start + n as u64 - 1;
                if let Some(t) = consumer.capture_time(end, rate) {
                    if let Observed::Gap { seconds, frames } = timeline.observe(end, t) {
                        c2.gap_resyncs.fetch_add(1, Ordering::Relaxed);
                        log::info!(
                            "audio arrived {:.0} ms late (a gap in the source); frames continue {frames} later",
                            seconds * 1e3
                        );
                    }
                }
                // After a reset, the samples before the next frame boundary are not fed.
                let skip = position_offset.saturating_sub(start).min(n as u64) as usize;
                if skip == n {
                    consumer.forget_before(start);
                    continue;
                }
                steps += 1;
                let t0 = Instant::now();
                let step_start = clock.now();
                let _ = timing::take();
                let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                    if let Some(fp) = &failpoints {
                        fp.hit(steps)?;
                    }
                    pipeline.step_critical(&buf[skip..n], &mut frames)
                }));
                let mut failure = failure_of(r);
                if failure.is_none() {
                    // The frames go out first; the pose work for later frames runs after (off the critical
                    // path). A deferred step that fails is a failed step like any other.
                    let at = (index_offset, position_offset, hop, rate);
                    for f in frames.drain(..) {
                        next_index =
                            send(&f, &mut consumer, &timeline, at, &mut stats, Some(step_start));
                    }
                    let td = Instant::now();
                    let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                        pipeline.run_deferred()
                    }));
                    failure = failure_of(r);
                    if pipeline.has_pose() {
                        stats.record_deferred(td.elapsed().as_secs_f64());
                    }
                }
                stats.record_step(&timing::take());
                c2.busy_ns
                    .fetch_add(t0.elapsed().as_nanos() as u64, Ordering::Relaxed);
                if let Some(why) = failure {
                    c2.errors.fetch_add(1, Ordering::Relaxed);
                    failures_in_a_row += 1;
                    if failures_in_a_row >= MAX_CONSECUTIVE_FAILURES {
                        return Err(Error::InferenceFailed {
                            failures: failures_in_a_row,
                            last: why,
                        });
                    }
                    log::warn!(
                        "inference step {steps} failed ({why}); {n} samples lost, pipeline reset, going on"
                    );
                    // The streaming state may be half-updated: start over at the next frame boundary, keeping the
                    // frame count and the stream clock (the frames in between never come; the scheduler holds).
                    position_offset = restart(&mut pipeline, &mut frames, end + 1, hop);
                    c2.recoveries.fetch_add(1, Ordering::Relaxed);
                    consumer.forget_before(start);
                    continue;
                }
                failures_in_a_row = 0;
                consumer.forget_before(start);
            }
        })
        .map_err(|e| Error::spawn(THREAD, e))?;
    Ok(WorkerHandle {
        counters,
        stop,
        frames: rx,
        thread: Some(thread),
    })
}
