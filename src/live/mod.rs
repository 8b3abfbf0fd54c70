//! Live mode: an audio source feeding the capture ring, the inference worker, and the frame scheduler on the
//! calling thread driving the sinks at the output rate. Owns every live-mode thread:
//!
//! - [`sources`]: the file-paced and stdin feeders (the microphone's ring is filled by cpal);
//! - [`supervisor`]: the microphone supervisor (owns the cpal stream, reopens a vanished device);
//! - [`worker`]: the inference worker (its failpoints and failure policy);
//! - [`sink_writer`]: the sinks, off the scheduler's thread;
//! - [`profile_cycler`]: switches profiles on a timer (`--cycle-profiles`);
//! - [`report`]: [`LiveReport`], what a run measured, and its snapshots for the HUD;
//! - `playout`: the live loop itself, the frame scheduler on the calling thread driving the sinks.
//!
//! The file and stdin sources push into the same ring from a feeder thread, so everything after the ring is the
//! microphone path.

pub mod intervals;
mod playout;
pub mod profile_cycler;
pub mod report;
pub mod sink_writer;
pub mod sources;
pub mod stages;
pub mod supervisor;
pub mod worker;

pub use report::{LiveReport, LiveStatsCell, ReportInputs, StatsPublisher, PUBLISH_PERIOD};

use crate::audio::capture::CaptureRequest;
use crate::audio::raw::RawFormat;
use crate::audio::ring::{capture_ring, CaptureConsumer};
use crate::audio::wav::WavStream;
use crate::audio::DecodedAudio;
use crate::clock::MonotonicClock;
use crate::config::Config;
use crate::error::{AudioError, ConfigError, Error};
use crate::pipeline::{Pipeline, PipelineMode};
use crate::scheduler::{FrameScheduler, SchedulerSettings};
use crate::sink::FrameSink;
use playout::LiveLoop;
use profile_cycler::ProfileCycler;
use sink_writer::SinkWriter;
use sources::{PacedInput, SourceCounters};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};
use supervisor::{MicRequest, Reopened};
use worker::{spawn_worker, SourceSwap, WorkerSettings};

pub enum LiveSource {
    Microphone {
        device: Option<String>,
        request: CaptureRequest,
    },
    /// Decoded audio played into the ring at real-time pace.
    PacedAudio(DecodedAudio),
    /// A WAV file played into the ring at real-time pace, decoded block by block as it plays (constant
    /// memory); what the decoder repaired is logged as a warning at its end.
    PacedWav(std::path::PathBuf),
    /// Raw PCM on stdin.
    Stdin {
        rate: u32,
        channels: u16,
        format: RawFormat,
    },
}

#[derive(Debug, Clone)]
pub struct LiveOptions {
    /// Stop after this long (None: until the source ends or Ctrl-C).
    pub duration: Option<Duration>,
    /// Set to stop from outside (Ctrl-C handler).
    pub stop: Arc<AtomicBool>,
    /// Print stats once a second to stderr.
    pub stats: bool,
    /// Switch to the next of these profiles every `profile_period` while running (cross-faded; loading and
    /// binding happen on a helper thread, never on the inference thread).
    pub profile_cycle: Vec<std::path::PathBuf>,
    pub profile_period: Option<Duration>,
    /// Record the run per period (latency, CPU share, memory over time) into this log.
    pub intervals: Option<intervals::IntervalLog>,
}

/// Ring capacity in marks (capture time stamps) for the file and stdin sources.
const FEEDER_MARKS: usize = 1024;

/// Runs live until the source ends, `duration` passes or `stop` is set. Frames played out go to `sinks`.
pub fn run_live(
    cfg: &Config,
    source: LiveSource,
    sinks: Vec<Box<dyn FrameSink + Send>>,
    opts: &LiveOptions,
) -> Result<LiveReport, Error> {
    run_live_with_stats(cfg, source, sinks, opts, None)
}

/// [`run_live`], also publishing [`LiveReport`] snapshots into `stats` every [`PUBLISH_PERIOD`] (for the
/// viewer's HUD).
pub fn run_live_with_stats(
    cfg: &Config,
    source: LiveSource,
    sinks: Vec<Box<dyn FrameSink + Send>>,
    opts: &LiveOptions,
    stats: Option<Arc<LiveStatsCell>>,
) -> Result<LiveReport, Error> {
    let started = Instant::now();
    let writer = SinkWriter::spawn(sinks)?;
    let clock = MonotonicClock::new();
    let opened = open_source(cfg, source, clock, &opts.stop)?;
    let (pipeline, cycler) = start_pipeline(cfg, opened.rate, opts).inspect_err(|_| {
        // The feeder or microphone supervisor already runs: stop it.
        opts.stop.store(true, Ordering::SeqCst);
    })?;
    let models_ready_seconds = started.elapsed().as_secs_f64();
    let algorithmic_latency = pipeline.algorithmic_latency();
    let worker = spawn_worker(
        pipeline,
        opened.consumer,
        clock,
        WorkerSettings {
            max_backlog: (opened.rate as u64 * cfg.audio.max_backlog_ms as u64 / 1000) as usize,
            queue_frames: cfg.scheduler.queue_frames,
            source_done: opened.done.clone(),
            discard_at_start: opened.discard_at_start,
        },
        opened.swap_rx,
    )?;
    opened.go.store(true, Ordering::SeqCst);
    let mut live = LiveLoop {
        sched: FrameScheduler::new(scheduler_settings(cfg, algorithmic_latency)),
        clock,
        started,
        source: opened.counters,
        reopens: opened.reopens,
        algorithmic_latency,
        models_ready_seconds,
        first_frame: None,
        first_audio: None,
        publisher: stats.map(StatsPublisher::new),
        source_rate: opened.rate,
        intervals: opts
            .intervals
            .clone()
            .map(|log| intervals::Intervals::new(log, 0.0)),
    };
    let result = live.run(cfg, opts, &worker, &writer);
    let report = live.report(&worker, &writer);
    opts.stop.store(true, Ordering::SeqCst);
    let worker_result = worker.join();
    // Before the output is finished: nothing of the run (a late profile load) outlives it or logs after it.
    let cycler_result = cycler.map_or(Ok(()), ProfileCycler::stop_and_join);
    writer.finish()?;
    result?;
    worker_result?;
    cycler_result?;
    Ok(report)
}

/// An opened source: the ring the worker reads and what the loop watches.
struct OpenedSource {
    consumer: CaptureConsumer,
    rate: u32,
    counters: SourceCounters,
    /// Set when a file or stdin source ended.
    done: Arc<AtomicBool>,
    /// Set when the worker runs: a paced file starts playing then.
    go: Arc<AtomicBool>,
    /// The microphone: what it captured while the models loaded is dropped when the worker starts.
    discard_at_start: bool,
    /// Reopened devices for the worker (microphone only).
    swap_rx: crossbeam_channel::Receiver<SourceSwap>,
    reopens: Arc<AtomicU64>,
}

/// Opens `source`: starts the microphone supervisor or a feeder thread.
fn open_source(
    cfg: &Config,
    source: LiveSource,
    clock: MonotonicClock,
    stop: &Arc<AtomicBool>,
) -> Result<OpenedSource, Error> {
    let done = Arc::new(AtomicBool::new(false));
    let go = Arc::new(AtomicBool::new(false));
    let discard_at_start = matches!(source, LiveSource::Microphone { .. });
    let (swap_tx, swap_rx) = crossbeam_channel::bounded::<SourceSwap>(1);
    let reopened_counters = Arc::new(parking_lot::Mutex::new(None));
    let reopens = Arc::new(AtomicU64::new(0));
    let ring_seconds = cfg.audio.ring_seconds;
    let feeder_ring = |rate: u32| capture_ring((rate as f32 * ring_seconds) as usize, FEEDER_MARKS);
    let (consumer, rate) = match source {
        LiveSource::Microphone { device, request } => supervisor::spawn_mic_supervisor(
            MicRequest {
                host: cfg.audio.host,
                device: device.or_else(|| cfg.audio.device.clone()),
                request,
                ring_seconds,
                block_ms: cfg.audio.block_ms,
                start: Some(go.clone()),
            },
            clock,
            Reopened {
                swap: swap_tx,
                counters: reopened_counters.clone(),
                reopens: reopens.clone(),
            },
            stop.clone(),
        )?,
        LiveSource::PacedAudio(audio) => {
            let rate = audio.sample_rate;
            let (p, c) = feeder_ring(rate);
            sources::spawn_paced_file(
                PacedInput::Decoded(audio),
                p,
                clock,
                cfg.audio.block_ms,
                go.clone(),
                done.clone(),
                stop.clone(),
            )?;
            (c, rate)
        }
        LiveSource::PacedWav(path) => {
            let wav = WavStream::open(&path)?;
            if wav.frames_bound() == 0 {
                return Err(AudioError::Empty { path }.into());
            }
            let rate = wav.sample_rate();
            let (p, c) = feeder_ring(rate);
            let input = PacedInput::Wav(wav, path);
            let (block, go) = (cfg.audio.block_ms, go.clone());
            sources::spawn_paced_file(input, p, clock, block, go, done.clone(), stop.clone())?;
            (c, rate)
        }
        LiveSource::Stdin {
            rate,
            channels,
            format,
        } => {
            crate::audio::check_rate(rate)?;
            let (p, c) = feeder_ring(rate);
            sources::spawn_stdin(rate, channels, format, p, clock, done.clone())?;
            (c, rate)
        }
    };
    Ok(OpenedSource {
        counters: SourceCounters::new(consumer.counters().clone(), reopened_counters),
        consumer,
        rate,
        go,
        discard_at_start,
        done,
        swap_rx,
        reopens,
    })
}

/// Assembles the pipeline for `rate` Hz input (models, pose settings, profile), warms it up and starts the
/// profile cycler if asked (the caller joins it).
fn start_pipeline(
    cfg: &Config,
    rate: u32,
    opts: &LiveOptions,
) -> Result<(Pipeline, Option<ProfileCycler>), Error> {
    let (mut pipeline, profile) = Pipeline::from_config(cfg, rate, PipelineMode::Live)?;
    check_playout_delay(&cfg.scheduler, pipeline.algorithmic_latency())?;
    if let Some(p) = profile {
        log::info!("profile {} ({})", p.name, p.path.display());
    }
    pipeline.warm_up()?;
    let cycler = match (opts.profile_cycle.is_empty(), opts.profile_period) {
        (false, Some(period)) => Some(profile_cycler::spawn_profile_cycler(
            &pipeline,
            opts.profile_cycle.clone(),
            period,
            cfg.runtime.intra_threads,
            opts.stop.clone(),
        )?),
        _ => None,
    };
    Ok((pipeline, cycler))
}

/// The least compute time a frame needs after its last audio arrives, on top of the algorithmic latency: a
/// fixed playout delay below latency + this makes (nearly) every frame late.
pub const MIN_PLAYOUT_MARGIN_MS: f64 = 10.0;

/// Refuses a fixed `scheduler.playout_delay_ms` the pipeline cannot meet: below its algorithmic latency (known
/// only once the models are loaded) plus [`MIN_PLAYOUT_MARGIN_MS`] every frame would be ready after its
/// playout time. The message gives the minimum and the fix.
pub fn check_playout_delay(
    c: &crate::config::SchedulerConfig,
    algorithmic_latency: f64,
) -> Result<(), ConfigError> {
    let Some(delay) = c.playout_delay_ms else {
        return Ok(());
    };
    let latency_ms = algorithmic_latency * 1e3;
    let minimum = (latency_ms + MIN_PLAYOUT_MARGIN_MS).ceil();
    if delay >= minimum {
        return Ok(());
    }
    Err(ConfigError::Invalid {
        field: "scheduler.playout_delay_ms",
        reason: format!(
            "{delay} ms is below this pipeline's minimum {minimum:.0} ms (algorithmic latency {latency_ms:.0} ms + \
             {MIN_PLAYOUT_MARGIN_MS:.0} ms to compute), so every frame would be late: omit the key for the automatic \
             delay (latency + scheduler.playout_margin_ms = {:.0} ms) or set it to at least {minimum:.0}",
            latency_ms + c.playout_margin_ms
        ),
    })
}

fn scheduler_settings(cfg: &Config, algorithmic_latency: f64) -> SchedulerSettings {
    let s = SchedulerSettings::from_config(&cfg.scheduler, algorithmic_latency);
    log::info!(
        "algorithmic latency {:.0} ms, playout delay {:.0} ms",
        algorithmic_latency * 1e3,
        s.playout_delay * 1e3
    );
    s
}

const LIVE_THREAD: &str = "adamesh-live";

/// Runs live on an `adamesh-live` thread while `front` runs on the calling thread (a window must own the main
/// thread), publishing [`LiveReport`] snapshots for `front`'s HUD. `front` gets the snapshot cell and a
/// receiver that gets a message when the run ends (the source ended, `duration` passed); when `front` returns
/// (the window was closed), the run is stopped. Returns the run's report and what `front` returned.
pub fn run_live_beside<T>(
    cfg: &Config,
    source: LiveSource,
    sinks: Vec<Box<dyn FrameSink + Send>>,
    opts: &LiveOptions,
    front: impl FnOnce(Arc<LiveStatsCell>, crossbeam_channel::Receiver<()>) -> T,
) -> Result<(LiveReport, T), Error> {
    let (done_tx, done_rx) = crossbeam_channel::bounded::<()>(1);
    let cell = LiveStatsCell::new();
    let live = {
        let (cfg, opts, cell) = (cfg.clone(), opts.clone(), cell.clone());
        std::thread::Builder::new()
            .name(LIVE_THREAD.into())
            .spawn(move || {
                let r = run_live_with_stats(&cfg, source, sinks, &opts, Some(cell));
                let _ = done_tx.send(());
                r
            })
            .map_err(|e| Error::spawn(LIVE_THREAD, e))?
    };
    let shown = front(cell, done_rx);
    opts.stop.store(true, Ordering::SeqCst);
    let report = live
        .join()
        .map_err(|p| Error::panicked(LIVE_THREAD, p.as_ref()))??;
    Ok((report, shown))
}
