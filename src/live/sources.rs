//! The non-microphone sources: a file (decoded, or streamed from a WAV) played into the capture ring at real-time pace, and raw PCM read
//! from stdin. Both push from a feeder thread into the same ring a microphone would fill, so everything after the
//! ring is the microphone path. Also [`SourceCounters`], the capture counters of whichever source is in use.

use crate::audio::raw::{RawFormat, RawPcmReader};
use crate::audio::ring::{CaptureCounters, CaptureProducer};
use crate::audio::wav::WavStream;
use crate::audio::{DecodeReport, DecodedAudio};
use crate::clock::{Clock, MonotonicClock};
use crate::error::AudioError;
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

    /// The clock time of the source's first block (the first ring's), once one came.
    pub fn first_block(&self) -> Option<f64> {
        self.first.first_block()
    }

    /// Capture blocks delivered, samples in them, and device overruns (xruns) reported.
    pub fn blocks(&self) -> (u64, u64, u64) {
        let c = self.current();
        (
            c.callbacks.load(Ordering::Relaxed),
            c.samples_in.load(Ordering::Relaxed),
            c.xruns.load(Ordering::Relaxed),
        )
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

/// Audio a paced feeder plays: decoded in memory, or a WAV file decoded block by block as it is played
/// (constant memory, any length).
pub enum PacedInput {
    Decoded(DecodedAudio),
    /// The stream and its file (names it in messages).
    Wav(WavStream, std::path::PathBuf),
}

impl PacedInput {
    fn sample_rate(&self) -> u32 {
        match self {
            PacedInput::Decoded(a) => a.sample_rate,
            PacedInput::Wav(w, _) => w.sample_rate(),
        }
    }

    fn channels(&self) -> usize {
        match self {
            PacedInput::Decoded(a) => a.channels,
            PacedInput::Wav(w, _) => w.channels(),
        }
        .max(1) as usize
    }
}

/// Reads a [`PacedInput`] in blocks of whole interleaved frames.
struct PacedReader {
    input: PacedInput,
    /// Next sample of a decoded input.
    pos: usize,
}

impl PacedReader {
    /// Replaces `out` with up to `frames` interleaved frames; returns false at the end.
    fn next_block(&mut self, frames: usize, out: &mut Vec<f32>) -> Result<bool, AudioError> {
        out.clear();
        let ch = self.input.channels();
        match &mut self.input {
            PacedInput::Decoded(a) => {
                let end = (self.pos + frames * ch).min(a.samples.len());
                out.extend_from_slice(&a.samples[self.pos..end]);
                self.pos = end;
            }
            PacedInput::Wav(w, _) => {
                w.read_interleaved(frames, out)?;
            }
        }
        Ok(!out.is_empty())
    }

    /// What the decoder repaired (a decoded input was reported when it was read).
    fn report(&self) -> Option<(&std::path::Path, DecodeReport)> {
        match &self.input {
            PacedInput::Decoded(_) => None,
            PacedInput::Wav(w, path) => Some((path.as_path(), w.report())),
        }
    }
}

/// Plays `input` into the ring in `block_ms` blocks, each when its last sample "has been captured", from when
/// `go` is set (the pipeline is ready: a file's audio does not pile up while the models load); sets `done` at
/// the end (or when `stop` is set). A streamed WAV's repairs are logged as a warning at its end; a decoding
/// error ends the source and is logged.
pub fn spawn_paced_file(
    input: PacedInput,
    mut producer: CaptureProducer,
    clock: MonotonicClock,
    block_ms: u32,
    go: Arc<AtomicBool>,
    done: Arc<AtomicBool>,
    stop: Arc<AtomicBool>,
) -> Result<(), Error> {
    std::thread::Builder::new()
        .name(FILE_THREAD.into())
        .spawn(move || {
            while !go.load(Ordering::SeqCst) && !stop.load(Ordering::Relaxed) {
                std::thread::sleep(Duration::from_millis(1));
            }
            let ch = input.channels();
            let rate = input.sample_rate();
            let block_frames = (rate as usize * block_ms.max(1) as usize / 1000).max(1);
            let mut reader = PacedReader { input, pos: 0 };
            let mut block = Vec::with_capacity(block_frames * ch);
            let start = Instant::now();
            for k in 0u64.. {
                if stop.load(Ordering::Relaxed) {
                    break;
                }
                match reader.next_block(block_frames, &mut block) {
                    Ok(true) => {}
                    Ok(false) => break,
                    Err(e) => {
                        log::error!("{}", crate::error::chain(&e));
                        break;
                    }
                }
                let due =
                    Duration::from_secs_f64((k + 1) as f64 * block_frames as f64 / f64::from(rate));
                if let Some(wait) = due.checked_sub(start.elapsed()) {
                    std::thread::sleep(wait);
                }
                producer.push_interleaved(&block, ch, clock.now(), |s| s);
            }
            if let Some((path, report)) = reader.report().filter(|(_, r)| !r.is_clean()) {
                log::warn!("{}: {}", path.display(), report.describe());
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
