//! Live mode: an audio source feeding the capture ring, the inference worker, and the frame scheduler on the
//! calling thread driving the sinks at the output rate.
//!
//! Sources: a microphone (cpal), a WAV file paced in real time, or raw PCM on stdin. The file and stdin sources
//! push into the same ring from a feeder thread, so everything after the ring is the microphone path.

use crate::audio::capture::{health, Capture, CaptureRequest, REOPEN_INTERVAL};
use crate::audio::raw::{RawFormat, RawPcmReader};
use crate::audio::ring::{capture_ring, CaptureCounters, CaptureProducer};
use crate::audio::DecodedAudio;
use crate::clock::{Clock, MonotonicClock};
use crate::config::Config;
use crate::error::Error;
use crate::frame::OutputFrame;
use crate::pipeline::worker::{spawn_worker, SourceSwap, WorkerSettings};
use crate::pipeline::{Models, Pipeline};
use crate::scheduler::{FrameScheduler, SchedulerSettings, SchedulerStats};
use crate::sink::FrameSink;
use crossbeam_channel::Sender;
use parking_lot::Mutex;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

pub enum LiveSource {
    Microphone {
        device: Option<String>,
        request: crate::audio::capture::CaptureRequest,
    },
    /// Decoded audio played into the ring at real-time pace.
    PacedAudio(DecodedAudio),
    /// Raw PCM on stdin.
    Stdin {
        rate: u32,
        channels: u16,
        format: RawFormat,
    },
}

/// What a live run measured.
#[derive(Debug, Clone)]
pub struct LiveReport {
    pub scheduler: SchedulerStats,
    pub display_p50_ms: Option<f64>,
    pub display_p99_ms: Option<f64>,
    pub ready_p50_ms: Option<f64>,
    pub ready_p99_ms: Option<f64>,
    pub compute_p99_ms: Option<f64>,
    pub algorithmic_latency_ms: f64,
    pub playout_delay_ms: f64,
    pub jitter_p99_ms: Option<f64>,
    pub frames_from_worker: u64,
    pub frames_dropped_by_worker: u64,
    pub audio_dropped_full: u64,
    pub audio_dropped_backlog: u64,
    pub worker_cpu_share: f64,
    pub wall_seconds: f64,
    pub first_frame_seconds: Option<f64>,
    /// When the first audio reached the ring (first capture callback or feeder block), from start.
    pub first_audio_seconds: Option<f64>,
    /// When the models were loaded, bound and warmed up, from start.
    pub models_ready_seconds: f64,
    pub device_reopens: u64,
    /// Frames the sink writer could not take (its queue was full).
    pub sink_dropped: u64,
    /// Pipeline steps that failed (error or panic) and were recovered from by a reset (worker failure policy).
    pub worker_recoveries: u64,
    /// Pipeline resets after the backlog policy dropped audio (the worker had fallen behind).
    pub backlog_resyncs: u64,
}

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
}

/// Switches profiles on a timer: binds each profile off the inference thread and hands it over the
/// pipeline's bounded profile queue (a full queue skips that switch and logs it).
fn spawn_profile_cycler(
    pipeline: &Pipeline,
    paths: Vec<std::path::PathBuf>,
    period: Duration,
    threads: usize,
    stop: Arc<AtomicBool>,
) -> Result<(), Error> {
    let sender = pipeline.profile_sender();
    let base = pipeline.expression_base();
    let pose_width = pipeline.pose_style_width();
    std::thread::Builder::new()
        .name("adamesh-profiles".into())
        .spawn(move || {
            let mut next = 0usize;
            let mut due = std::time::Instant::now() + period;
            while !stop.load(Ordering::SeqCst) {
                if std::time::Instant::now() < due {
                    std::thread::sleep(Duration::from_millis(20));
                    continue;
                }
                due += period;
                let path = &paths[next % paths.len()];
                next += 1;
                let bound = crate::profile::Profile::read(path).and_then(|p| {
                    let expression = p.expression_for(&base, threads)?;
                    let pose_style = p.pose_style()?.map(|s| s.embedding);
                    Ok((p.name(), expression, pose_style))
                });
                match bound {
                    Ok((name, expression, pose_style)) => {
                        if pose_style.as_ref().is_some_and(|s| Some(s.len()) != pose_width) {
                            log::warn!("profile {name}: pose style does not fit these pose models; skipped");
                            continue;
                        }
                        let switch = crate::pipeline::ProfileSwitch {
                            expression,
                            pose_style,
                        };
                        match sender.try_send(switch) {
                            Ok(()) => log::info!("switching to profile {name} ({})", path.display()),
                            Err(_) => log::warn!("profile {name}: a switch is still pending; skipped"),
                        }
                    }
                    Err(e) => log::warn!("profile switch skipped: {e}"),
                }
            }
        })
        .map_err(|e| Error::Pipeline(format!("starting the profile thread: {e}")))?;
    Ok(())
}

fn spawn_feeder_paced(
    audio: DecodedAudio,
    mut producer: CaptureProducer,
    clock: MonotonicClock,
    done: Arc<AtomicBool>,
    stop: Arc<AtomicBool>,
) -> Result<(), Error> {
    std::thread::Builder::new()
        .name("adamesh-file-source".into())
        .spawn(move || {
            let ch = audio.channels.max(1) as usize;
            let block_frames = (audio.sample_rate as usize / 100).max(1);
            let start = Instant::now();
            for (k, block) in audio.samples.chunks(block_frames * ch).enumerate() {
                if stop.load(Ordering::Relaxed) {
                    break;
                }
                // Block k becomes available when its last sample has "been captured".
                let due = Duration::from_secs_f64(
                    (k + 1) as f64 * block_frames as f64 / audio.sample_rate as f64,
                );
                if let Some(wait) = due.checked_sub(start.elapsed()) {
                    std::thread::sleep(wait);
                }
                producer.push_interleaved(block, ch, clock.now(), |s| s);
            }
            done.store(true, Ordering::SeqCst);
        })
        .map_err(|e| Error::Pipeline(format!("cannot start the file source: {e}")))?;
    Ok(())
}

fn spawn_feeder_stdin(
    rate: u32,
    channels: u16,
    format: RawFormat,
    mut producer: CaptureProducer,
    clock: MonotonicClock,
    done: Arc<AtomicBool>,
) -> Result<(), Error> {
    std::thread::Builder::new()
        .name("adamesh-stdin-source".into())
        .spawn(move || {
            let block = (rate as usize / 100).max(1) * channels.max(1) as usize;
            let mut reader = RawPcmReader::new(std::io::stdin().lock(), format, block);
            let mut buf = Vec::with_capacity(block);
            loop {
                buf.clear();
                match reader.read_block(&mut buf) {
                    Ok(more) => {
                        let whole = buf.len() / channels.max(1) as usize * channels.max(1) as usize;
                        if whole > 0 {
                            producer.push_interleaved(
                                &buf[..whole],
                                channels as usize,
                                clock.now(),
                                |s| s,
                            );
                        }
                        if !more {
                            break;
                        }
                    }
                    Err(e) => {
                        log::error!("stdin: {e}");
                        break;
                    }
                }
            }
            done.store(true, Ordering::SeqCst);
        })
        .map_err(|e| Error::Pipeline(format!("cannot start the stdin source: {e}")))?;
    Ok(())
}

/// Runs live until the source ends, `duration` passes or `stop` is set. Frames played out go to `sinks`.
pub fn run_live(
    cfg: &Config,
    source: LiveSource,
    sinks: Vec<Box<dyn FrameSink + Send>>,
    opts: &LiveOptions,
) -> Result<LiveReport, Error> {
    run_live_with_stats(cfg, source, sinks, opts, None)
}

/// [`run_live`], also publishing the scheduler's counters and capture -> shown latency into `stats` a few
/// times a second (for the viewer's HUD).
pub fn run_live_with_stats(
    cfg: &Config,
    source: LiveSource,
    sinks: Vec<Box<dyn FrameSink + Send>>,
    opts: &LiveOptions,
    stats: Option<Arc<crate::viewer::LiveStatsCell>>,
) -> Result<LiveReport, Error> {
    let mut publisher = stats.map(crate::viewer::StatsPublisher::new);
    let started = Instant::now();
    let writer = SinkWriter::spawn(sinks)?;
    let clock = MonotonicClock::new();
    let source_done = Arc::new(AtomicBool::new(false));
    let ring_secs = cfg.audio.ring_seconds;
    let device = match &source {
        LiveSource::Microphone { device, .. } => {
            device.clone().or_else(|| cfg.audio.device.clone())
        }
        _ => None,
    };
    let request = match &source {
        LiveSource::Microphone { request, .. } => *request,
        _ => Default::default(),
    };
    let (swap_tx, swap_rx) = crossbeam_channel::bounded::<SourceSwap>(1);
    let live_counters: Arc<Mutex<Option<Arc<CaptureCounters>>>> = Arc::new(Mutex::new(None));
    let reopens = Arc::new(AtomicU64::new(0));
    let (consumer, rate, counters): (_, u32, Arc<CaptureCounters>) = match source {
        LiveSource::Microphone { .. } => {
            let (cons, rate) = spawn_mic_supervisor(
                device.clone(),
                request,
                ring_secs,
                clock,
                swap_tx.clone(),
                live_counters.clone(),
                reopens.clone(),
                opts.stop.clone(),
            )?;
            let counters = cons.counters().clone();
            (cons, rate, counters)
        }
        LiveSource::PacedAudio(audio) => {
            let rate = audio.sample_rate;
            let (p, c) = capture_ring((rate as f32 * ring_secs) as usize, 1024);
            let counters = c.counters().clone();
            spawn_feeder_paced(audio, p, clock, source_done.clone(), opts.stop.clone())?;
            (c, rate, counters)
        }
        LiveSource::Stdin {
            rate,
            channels,
            format,
        } => {
            crate::audio::check_rate(rate)?;
            let (p, c) = capture_ring((rate as f32 * ring_secs) as usize, 1024);
            let counters = c.counters().clone();
            spawn_feeder_stdin(rate, channels, format, p, clock, source_done.clone())?;
            (c, rate, counters)
        }
    };
    let models = Models::load(&cfg.models.dir, cfg.runtime.intra_threads)?;
    let mut pipeline = Pipeline::new(models, rate, &cfg.stream)?;
    pipeline.configure_pose(&cfg.pose);
    if let Some(path) = crate::pipeline::resolve_profile(&cfg.models.dir, &cfg.models.profile)? {
        let name = pipeline.apply_profile_file(&path, cfg.runtime.intra_threads)?;
        log::info!("profile {name} ({})", path.display());
    }
    pipeline.warm_up()?;
    let models_ready = started.elapsed().as_secs_f64();
    if let (false, Some(period)) = (opts.profile_cycle.is_empty(), opts.profile_period) {
        spawn_profile_cycler(
            &pipeline,
            opts.profile_cycle.clone(),
            period,
            cfg.runtime.intra_threads,
            opts.stop.clone(),
        )?;
    }
    let algorithmic = pipeline.algorithmic_latency();
    let max_backlog = (rate as u64 * cfg.audio.max_backlog_ms as u64 / 1000) as usize;
    let worker = spawn_worker(
        pipeline,
        consumer,
        clock,
        WorkerSettings {
            max_backlog,
            queue_frames: cfg.scheduler.queue_frames,
            source_done: source_done.clone(),
        },
        swap_rx,
    )?;
    let sched_settings = SchedulerSettings::from_config(&cfg.scheduler, algorithmic);
    log::info!(
        "algorithmic latency {:.0} ms, playout delay {:.0} ms",
        algorithmic * 1e3,
        sched_settings.playout_delay * 1e3
    );
    let mut sched = FrameScheduler::new(sched_settings);
    let rt = cfg.runtime.scheduler_rt_priority > 0
        && crate::rt::try_realtime(cfg.runtime.scheduler_rt_priority);
    if cfg.runtime.scheduler_rt_priority > 0 && !rt {
        log::warn!(
            "realtime priority for the frame scheduler was refused; running at normal priority"
        );
    }
    let mut first_frame: Option<f64> = None;
    let mut first_audio: Option<f64> = None;
    let mut last_stats = Instant::now();
    let mut busy_at_last_stats = 0u64;
    let result: Result<(), Error> = loop {
        if opts.stop.load(Ordering::Relaxed)
            || opts.duration.is_some_and(|d| started.elapsed() >= d)
        {
            break Ok(());
        }
        while let Ok(f) = worker.frames.try_recv() {
            sched.push(f);
        }
        if first_audio.is_none()
            && current(&counters, &live_counters)
                .callbacks
                .load(Ordering::Relaxed)
                > 0
        {
            first_audio = Some(started.elapsed().as_secs_f64());
        }
        let now = clock.now();
        if let Some(out) = sched.tick(now) {
            if out.latency.is_some() && first_frame.is_none() {
                first_frame = Some(started.elapsed().as_secs_f64());
            }
            writer.send(out);
        }
        if let Some(p) = publisher.as_mut() {
            let worker_dropped = worker.counters.frames_dropped.load(Ordering::Relaxed);
            p.maybe_publish(now, &sched, worker_dropped);
        }
        if worker.is_finished() {
            while let Ok(f) = worker.frames.try_recv() {
                sched.push(f);
            }
            if sched.queued() == 0 {
                break Ok(());
            }
        }
        if opts.stats && last_stats.elapsed() >= Duration::from_secs(1) {
            let busy = worker.counters.busy_ns.load(Ordering::Relaxed);
            let share = (busy - busy_at_last_stats) as f64 / last_stats.elapsed().as_nanos() as f64;
            busy_at_last_stats = busy;
            last_stats = Instant::now();
            eprintln!(
                "stats: capture->ready {} | compute {} | shown {} | late {} held {} dropped {} | audio dropped {} | worker cpu {:.1}%",
                sched.ready_latency.summary_ms(),
                sched.compute_latency.summary_ms(),
                sched.display_latency.summary_ms(),
                sched.stats.late,
                sched.stats.held,
                sched.stats.dropped + worker.counters.frames_dropped.load(Ordering::Relaxed),
                audio_dropped(&counters, &live_counters),
                share * 100.0
            );
        }
        // Sleep until shortly before the next slot (at most 5 ms, to collect frames), then spin the last
        // fraction of a millisecond: wake-up latency would otherwise show as jitter.
        let wait = sched
            .next_due()
            .map(|d| d - clock.now())
            .unwrap_or(0.005)
            .clamp(0.0, 0.005);
        let spin = if rt { 0.0003 } else { 0.0012 };
        if wait > spin {
            std::thread::sleep(Duration::from_secs_f64(wait - spin));
        } else {
            std::hint::spin_loop();
        }
    };
    if rt {
        crate::rt::normal();
    }
    let wall = started.elapsed().as_secs_f64();
    let busy = worker.counters.busy_ns.load(Ordering::Relaxed) as f64 * 1e-9;
    let frames_from_worker = worker.counters.frames.load(Ordering::Relaxed);
    let frames_dropped_by_worker = worker.counters.frames_dropped.load(Ordering::Relaxed);
    let worker_recoveries = worker.counters.clone();
    opts.stop.store(true, Ordering::SeqCst);
    let worker_result = worker.join();
    let sink_dropped = writer.dropped();
    writer.finish()?;
    result?;
    worker_result?;
    let ms = |v: Option<f64>| v.map(|x| x * 1e3);
    Ok(LiveReport {
        scheduler: sched.stats,
        display_p50_ms: ms(sched.display_latency.quantile(0.5)),
        display_p99_ms: ms(sched.display_latency.quantile(0.99)),
        ready_p50_ms: ms(sched.ready_latency.quantile(0.5)),
        ready_p99_ms: ms(sched.ready_latency.quantile(0.99)),
        compute_p99_ms: ms(sched.compute_latency.quantile(0.99)),
        algorithmic_latency_ms: algorithmic * 1e3,
        playout_delay_ms: sched.settings().playout_delay * 1e3,
        jitter_p99_ms: ms(sched.jitter.quantile(0.99)),
        frames_from_worker,
        frames_dropped_by_worker,
        audio_dropped_full: current(&counters, &live_counters)
            .dropped_full
            .load(Ordering::Relaxed),
        audio_dropped_backlog: current(&counters, &live_counters)
            .dropped_backlog
            .load(Ordering::Relaxed),
        worker_cpu_share: if wall > 0.0 { busy / wall } else { 0.0 },
        wall_seconds: wall,
        first_frame_seconds: first_frame,
        first_audio_seconds: first_audio,
        models_ready_seconds: models_ready,
        device_reopens: reopens.load(Ordering::Relaxed),
        sink_dropped,
        worker_recoveries: worker_recoveries.recoveries.load(Ordering::Relaxed),
        backlog_resyncs: worker_recoveries.backlog_resyncs.load(Ordering::Relaxed),
    })
}

/// The counters of the capture in use (a reopened device has new ones).
fn current(
    first: &Arc<CaptureCounters>,
    live: &Arc<Mutex<Option<Arc<CaptureCounters>>>>,
) -> Arc<CaptureCounters> {
    live.lock().clone().unwrap_or_else(|| first.clone())
}

fn audio_dropped(
    first: &Arc<CaptureCounters>,
    live: &Arc<Mutex<Option<Arc<CaptureCounters>>>>,
) -> u64 {
    let c = current(first, live);
    c.dropped_full.load(Ordering::Relaxed) + c.dropped_backlog.load(Ordering::Relaxed)
}

/// Opens the microphone on a supervisor thread that owns the cpal stream (streams are not `Send` on every
/// platform), hands the ring's consumer back, then checks the device every 500 ms and, when it vanished, reopens
/// it (retrying every 500 ms) and hands the new ring to the worker. Neither the scheduler nor the worker ever
/// waits for a device.
#[allow(clippy::too_many_arguments)]
fn spawn_mic_supervisor(
    device: Option<String>,
    request: CaptureRequest,
    ring_secs: f32,
    clock: MonotonicClock,
    swap: Sender<SourceSwap>,
    live_counters: Arc<Mutex<Option<Arc<CaptureCounters>>>>,
    reopens: Arc<AtomicU64>,
    stop: Arc<AtomicBool>,
) -> Result<(crate::audio::ring::CaptureConsumer, u32), Error> {
    let (first_tx, first_rx) = crossbeam_channel::bounded(1);
    std::thread::Builder::new()
        .name("adamesh-mic-supervisor".into())
        .spawn(move || {
            let open = || -> Result<(Capture, crate::audio::ring::CaptureConsumer), crate::error::AudioError> {
                let mut c = Capture::open(device.as_deref(), request, ring_secs, clock)?;
                let cons = std::mem::replace(&mut c.consumer, capture_ring(1, 2).1);
                Ok((c, cons))
            };
            let opening = Instant::now();
            let mut capture = match open() {
                Ok((c, cons)) => {
                    log::info!(
                        "capturing from {} at {} Hz, {} channels, {} frames per callback (opened in {:.0} ms)",
                        c.device_id,
                        c.sample_rate,
                        c.channels,
                        c.period_frames.map_or("?".into(), |p| p.to_string()),
                        opening.elapsed().as_secs_f64() * 1e3
                    );
                    let _ = first_tx.send(Ok((cons, c.sample_rate)));
                    Some(c)
                }
                Err(e) => {
                    let _ = first_tx.send(Err(e));
                    return;
                }
            };
            // A stream whose callbacks stop for 2 s, or that delivers nothing for 4 s after opening (the first
            // callback can take ~2 s), is treated as gone too: some backends never report a lost server.
            const STALL: Duration = Duration::from_secs(2);
            const FIRST: Duration = Duration::from_secs(4);
            let mut seen = (0u64, Instant::now());
            while !stop.load(Ordering::Relaxed) {
                std::thread::sleep(REOPEN_INTERVAL);
                let stalled = capture.as_ref().is_some_and(|c| {
                    let n = c.callbacks();
                    if n != seen.0 {
                        seen = (n, Instant::now());
                    }
                    seen.1.elapsed() > if n > 0 { STALL } else { FIRST }
                });
                let gone = stalled || capture.as_ref().is_none_or(|c| c.health() == health::DEVICE_GONE);
                if !gone {
                    continue;
                }
                if capture.take().is_some() {
                    log::warn!("audio device vanished; holding the face and retrying every 500 ms");
                }
                if let Ok((c, cons)) = open() {
                    seen = (0, Instant::now());
                    *live_counters.lock() = Some(cons.counters().clone());
                    let rate = c.sample_rate;
                    if swap.send(SourceSwap { consumer: cons, rate }).is_err() {
                        return;
                    }
                    reopens.fetch_add(1, Ordering::Relaxed);
                    log::info!("audio device reopened: {}", c.device_id);
                    capture = Some(c);
                }
            }
        })
        .map_err(|e| Error::Pipeline(format!("cannot start the microphone supervisor: {e}")))?;
    match first_rx.recv() {
        Ok(Ok(v)) => Ok(v),
        Ok(Err(e)) => Err(e.into()),
        Err(_) => Err(Error::Pipeline(
            "the microphone supervisor ended before opening the device".into(),
        )),
    }
}

/// File sinks run on their own thread so that disk I/O (which can stall for tens of milliseconds when the
/// kernel throttles dirty pages) never delays the scheduler. Queue: 4096 frames (160 s at 25 fps); when full the
/// frame is dropped and counted.
struct SinkWriter {
    tx: Option<Sender<OutputFrame>>,
    dropped: AtomicU64,
    thread: Option<std::thread::JoinHandle<Result<(), Error>>>,
}

impl SinkWriter {
    fn spawn(mut sinks: Vec<Box<dyn FrameSink + Send>>) -> Result<SinkWriter, Error> {
        let (tx, rx) = crossbeam_channel::bounded::<OutputFrame>(4096);
        let thread = std::thread::Builder::new()
            .name("adamesh-sink-writer".into())
            .spawn(move || -> Result<(), Error> {
                let mut first_err: Option<Error> = None;
                for f in rx.iter() {
                    if first_err.is_some() {
                        continue;
                    }
                    for s in sinks.iter_mut() {
                        if let Err(e) = s.write(&f) {
                            first_err = Some(e.into());
                            break;
                        }
                    }
                }
                for s in sinks.iter_mut() {
                    let r = s.finish();
                    if first_err.is_none() {
                        r?;
                    }
                }
                first_err.map_or(Ok(()), Err)
            })
            .map_err(|e| Error::Pipeline(format!("cannot start the sink writer: {e}")))?;
        Ok(SinkWriter {
            tx: Some(tx),
            dropped: AtomicU64::new(0),
            thread: Some(thread),
        })
    }

    fn send(&self, f: OutputFrame) {
        if let Some(tx) = &self.tx {
            if tx.try_send(f).is_err() {
                self.dropped.fetch_add(1, Ordering::Relaxed);
            }
        }
    }

    fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    /// Closes the queue, waits for the writer to drain it and finish every sink.
    fn finish(mut self) -> Result<(), Error> {
        self.tx.take();
        match self.thread.take().map(|t| t.join()) {
            Some(Ok(r)) => r,
            Some(Err(_)) => Err(Error::Pipeline("the sink writer panicked".into())),
            None => Ok(()),
        }
    }
}
