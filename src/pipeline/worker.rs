//! The inference worker thread: pops audio from the capture ring, runs the [`Pipeline`], stamps each frame with
//! the capture time of the newest sample it depends on, and sends it on a bounded channel.
//!
//! Overflow policy: audio waiting beyond `max_backlog` is dropped oldest-first before processing (see
//! [`crate::audio::ring`]); a full frame channel drops the new frame and counts it (the scheduler side stalled).

use super::{Pipeline, PipelineFrame, StreamingStage};
use crate::audio::ring::CaptureConsumer;
use crate::clock::Clock;
use crate::error::Error;
use crate::frame::AnimationFrame;
use crossbeam_channel::{Receiver, TrySendError};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Counters the worker publishes.
#[derive(Debug, Default)]
pub struct WorkerCounters {
    pub frames: AtomicU64,
    pub frames_dropped: AtomicU64,
    /// Nanoseconds spent in pipeline steps.
    pub busy_ns: AtomicU64,
    pub errors: AtomicU64,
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
            Some(Err(_)) => Err(Error::Pipeline("inference worker panicked".into())),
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
    let thread = std::thread::Builder::new()
        .name("adamesh-inference".into())
        .spawn(move || -> Result<(), Error> {
            let mut rate = pipeline.source_rate();
            let mut buf = vec![0.0f32; (rate as usize / 50).max(64)];
            let mut frames: Vec<PipelineFrame> = Vec::with_capacity(16);
            let mut origin: Option<f64> = None;
            let mut index_offset = 0u64;
            let mut next_index = 0u64;
            let send = |f: &PipelineFrame,
                        consumer: &mut CaptureConsumer,
                        origin: f64,
                        index_offset: u64,
                        rate: u32| {
                let capture_time = consumer
                    .capture_time(f.newest_source_sample, rate)
                    .unwrap_or(origin);
                let index = f.index + index_offset;
                let af = AnimationFrame {
                    index,
                    audio_time: origin + f.index as f64 / 25.0,
                    capture_time,
                    ready_time: clock.now(),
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
                if s2.load(Ordering::SeqCst) {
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
                    origin = None;
                    index_offset = next_index;
                    log::info!("inference worker: new audio source at {rate} Hz, frames continue at {index_offset}");
                }
                consumer.enforce_backlog(settings.max_backlog);
                let (n, start) = consumer.pop(&mut buf);
                if n == 0 {
                    if settings.source_done.load(Ordering::SeqCst) && consumer.backlog() == 0 {
                        pipeline.finish(&mut frames)?;
                        let o = origin.unwrap_or_default();
                        for f in frames.drain(..) {
                            send(&f, &mut consumer, o, index_offset, rate);
                        }
                        return Ok(());
                    }
                    std::thread::sleep(Duration::from_millis(2));
                    continue;
                }
                // Stream origin: the earliest-looking estimate of when position 0 was captured (callbacks can be
                // late, never early).
                let end = start + n as u64 - 1;
                if let Some(t) = consumer.capture_time(end, rate) {
                    let o = t - end as f64 / rate as f64;
                    origin = Some(origin.map_or(o, |p: f64| p.min(o)));
                }
                let t0 = Instant::now();
                let r = pipeline.step(&buf[..n], &mut frames);
                c2.busy_ns
                    .fetch_add(t0.elapsed().as_nanos() as u64, Ordering::Relaxed);
                if let Err(e) = r {
                    c2.errors.fetch_add(1, Ordering::Relaxed);
                    return Err(e);
                }
                let o = origin.unwrap_or_default();
                for f in frames.drain(..) {
                    next_index = send(&f, &mut consumer, o, index_offset, rate);
                }
                consumer.forget_before(start);
            }
        })
        .map_err(|e| Error::Pipeline(format!("cannot start the inference worker: {e}")))?;
    Ok(WorkerHandle {
        counters,
        stop,
        frames: rx,
        thread: Some(thread),
    })
}
