//! The microphone supervisor thread: owns the cpal stream, watches the device and reopens it when it vanishes.

use super::worker::SourceSwap;
use crate::audio::capture::{health, Capture, CaptureRequest, REOPEN_INTERVAL};
use crate::audio::host::AudioHost;
use crate::audio::ring::{capture_ring, CaptureConsumer, CaptureCounters};
use crate::clock::MonotonicClock;
use crate::error::{AudioError, Error, ThreadFailure};
use crossbeam_channel::Sender;
use parking_lot::Mutex;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

const THREAD: &str = "adamesh-mic-supervisor";

/// A stream whose callbacks stop for this long is treated as gone (some backends never report a lost server).
const STALL: Duration = Duration::from_secs(2);
/// A stream that delivers nothing for this long after opening is treated as gone (the first callback can take
/// about 2 s, e.g. from the monitor of an idle PulseAudio null sink).
const FIRST: Duration = Duration::from_secs(4);

/// The device to open and how.
pub struct MicRequest {
    /// The audio host(s) to look for the device on (`audio.host`).
    pub host: AudioHost,
    /// Substring of the device's name; None: the system's default input.
    pub device: Option<String>,
    pub request: CaptureRequest,
    /// Capture ring capacity in seconds.
    pub ring_seconds: f32,
    /// The capture block asked of the device, milliseconds (`audio.block_ms`).
    pub block_ms: u32,
    /// Start capturing only once this is set (the pipeline is ready): the device is opened paused to learn its
    /// rate, then opened afresh and started, so no audio is captured while the models load and the first callback
    /// is one the worker takes; None: at once. Reopened streams start at once.
    pub start: Option<Arc<AtomicBool>>,
}

/// Where the supervisor hands a reopened device: its ring to the worker, its counters to the live loop.
pub struct Reopened {
    pub swap: Sender<SourceSwap>,
    pub counters: Arc<Mutex<Option<Arc<CaptureCounters>>>>,
    /// Reopens so far.
    pub reopens: Arc<AtomicU64>,
}

/// Opens the microphone on a supervisor thread that owns the cpal stream (streams are not `Send` on every
/// platform), hands the ring's consumer back, then checks the device every 500 ms and, when it vanished, reopens
/// it (retrying every 500 ms) and hands the new ring to the worker. Neither the scheduler nor the worker ever
/// waits for a device.
pub fn spawn_mic_supervisor(
    mic: MicRequest,
    clock: MonotonicClock,
    reopened: Reopened,
    stop: Arc<AtomicBool>,
) -> Result<(CaptureConsumer, u32), Error> {
    let MicRequest {
        host,
        device,
        request,
        ring_seconds: ring_secs,
        block_ms,
        start,
    } = mic;
    let Reopened {
        swap,
        counters: live_counters,
        reopens,
    } = reopened;
    let (first_tx, first_rx) = crossbeam_channel::bounded(1);
    std::thread::Builder::new()
        .name(THREAD.into())
        .spawn(move || {
            let open = |paused: bool| -> Result<(Capture, CaptureConsumer), AudioError> {
                let mut c = Capture::open_paused(
                    host,
                    device.as_deref(),
                    request,
                    ring_secs,
                    block_ms,
                    clock,
                )?;
                if !paused {
                    c.play()?;
                }
                let cons = std::mem::replace(&mut c.consumer, capture_ring(1, 2).1);
                Ok((c, cons))
            };
            let opening = Instant::now();
            let mut capture = match open(start.is_some()) {
                Ok((c, cons)) => {
                    log::info!(
                        "capturing from {} ({}) at {} Hz, {} channels, {} frames per callback (opened in {:.0} ms)",
                        c.device_id,
                        c.host,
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
            if let Some(go) = &start {
                while !go.load(Ordering::SeqCst) && !stop.load(Ordering::Relaxed) {
                    std::thread::sleep(Duration::from_millis(1));
                }
                // The paused stream told the pipeline the device's rate. Opened while the models loaded, it may
                // already hold audio from then (ALSA's pulse plugin records from the moment it is opened, and
                // delivers that backlog in a burst on start): close it and open the device afresh, handing the
                // new ring to the worker the way a reopen does. If that fails, the stall check below reopens.
                drop(capture.take());
                match open(false) {
                    Ok((c, cons)) => {
                        *live_counters.lock() = Some(cons.counters().clone());
                        let rate = c.sample_rate;
                        if swap.send(SourceSwap { consumer: cons, rate }).is_err() {
                            return;
                        }
                        capture = Some(c);
                    }
                    Err(e) => log::warn!("audio device: {e}; retrying every 500 ms"),
                }
            }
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
                if let Ok((c, cons)) = open(false) {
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
        .map_err(|e| Error::spawn(THREAD, e))?;
    match first_rx.recv() {
        Ok(Ok(v)) => Ok(v),
        Ok(Err(e)) => Err(e.into()),
        Err(_) => Err(Error::Thread {
            name: THREAD,
            source: ThreadFailure::EndedEarly,
        }),
    }
}
