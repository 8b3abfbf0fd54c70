//! The non-microphone sources: a decoded file played into the capture ring at real-time pace, and raw PCM read
//! from stdin. Both push from a feeder thread into the same ring a microphone would fill, so everything after the
//! ring is the microphone path. Also [`SourceCounters`], the capture counters of whichever source is in use.

use crate::audio::raw::{RawFormat, RawPcmReader};
use crate::audio::ring::{CaptureCounters, CaptureProducer};
use crate::audio::DecodedAudio;
use crate::clock::{Clock, MonotonicClock};
use crate::error::Error;
use parking_lot::Mutex;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

const FILE_THREAD: &str = "adamesh-file-source";
const STDIN_THREAD: &str = "adamesh-stdin-source";

/// The capture counters of the source in use: the first ring's, or those of the ring of a reopened device
/// (which the microphone supervisor stores in `reopened`).
#[derive(Debug, Clone)]
pub struct SourceCounters {
    first: Arc<CaptureCounters>,
    reopened: Arc<Mutex<Option<Arc<CaptureCounters>>>>,
}

impl SourceCounters {
    pub fn new(
        first: Arc<CaptureCounters>,
        reopened: Arc<Mutex<Option<Arc<CaptureCounters>>>>,
    ) -> Self {
        SourceCounters { first, reopened }
    }

    /// The counters of the ring in use.
    pub fn current(&self) -> Arc<CaptureCounters> {
        self.reopened
            .lock()
            .clone()
            .unwrap_or_else(|| self.first.clone())
    }

    /// True once the source delivered its first block.
    pub fn started(&self) -> bool {
        self.current().callbacks.load(Ordering::Relaxed) > 0
    }

    /// Audio dropped because the ring was full, and by the backlog policy.
    pub fn dropped(&self) -> (u64, u64) {
        let c = self.current();
        (
            c.dropped_full.load(Ordering::Relaxed),
            c.dropped_backlog.load(Ordering::Relaxed),
        )
    }
}

/// Plays `audio` into the ring in 10 ms blocks, each when its last sample "has been captured"; sets `done` at
/// the end (or when `stop` is set).
pub fn spawn_paced_file(
    audio: DecodedAudio,
    mut producer: CaptureProducer,
    clock: MonotonicClock,
    done: Arc<AtomicBool>,
    stop: Arc<AtomicBool>,
) -> Result<(), Error> {
    std::thread::Builder::new()
        .name(FILE_THREAD.into())
        .spawn(move || {
            let ch = audio.channels.max(1) as usize;
            let block_frames = (audio.sample_rate as usize / 100).max(1);
            let start = Instant::now();
            for (k, block) in audio.samples.chunks(block_frames * ch).enumerate() {
                if stop.load(Ordering::Relaxed) {
                    break;
                }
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
        .map_err(|e| Error::spawn(FILE_THREAD, e))?;
    Ok(())
}

/// Reads raw PCM from stdin in 10 ms blocks into the ring as it arrives; sets `done` at its end (or on a read
/// error, which is logged).
pub fn spawn_stdin(
    rate: u32,
    channels: u16,
    format: RawFormat,
    mut producer: CaptureProducer,
    clock: MonotonicClock,
    done: Arc<AtomicBool>,
) -> Result<(), Error> {
    std::thread::Builder::new()
        .name(STDIN_THREAD.into())
        .spawn(move || {
            let ch = channels.max(1) as usize;
            let block = (rate as usize / 100).max(1) * ch;
            let mut reader = RawPcmReader::new(std::io::stdin().lock(), format, block);
            let mut buf = Vec::with_capacity(block);
            loop {
                buf.clear();
                match reader.read_block(&mut buf) {
                    Ok(more) => {
                        let whole = buf.len() / ch * ch;
                        if whole > 0 {
                            producer.push_interleaved(&buf[..whole], ch, clock.now(), |s| s);
                        }
                        if !more {
                            break;
                        }
                    }
                    Err(e) => {
                        log::error!("stdin: {}", crate::error::chain(&e));
                        break;
                    }
                }
            }
            done.store(true, Ordering::SeqCst);
        })
        .map_err(|e| Error::spawn(STDIN_THREAD, e))?;
    Ok(())
}
