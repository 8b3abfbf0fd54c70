//! The sink writer thread: file and network sinks run here so that disk I/O (which can stall for tens of
//! milliseconds when the kernel throttles dirty pages) never delays the frame scheduler.

use crate::error::Error;
use crate::frame::OutputFrame;
use crate::sink::FrameSink;
use crossbeam_channel::Sender;
use std::sync::atomic::{AtomicU64, Ordering};

const THREAD: &str = "adamesh-sink-writer";

/// Frames the writer's queue holds (160 s at 25 fps); when full, a frame is dropped and counted.
const QUEUE_FRAMES: usize = 4096;

/// Owns the sinks on their own thread; [`SinkWriter::send`] never blocks.
pub struct SinkWriter {
    tx: Option<Sender<OutputFrame>>,
    dropped: AtomicU64,
    thread: Option<std::thread::JoinHandle<Result<(), Error>>>,
}

impl SinkWriter {
    /// Starts the writer thread. The first error of a sink stops the writing (later frames are discarded);
    /// every sink is still finished, and that first error is what [`SinkWriter::finish`] returns.
    pub fn spawn(mut sinks: Vec<Box<dyn FrameSink + Send>>) -> Result<SinkWriter, Error> {
        let (tx, rx) = crossbeam_channel::bounded::<OutputFrame>(QUEUE_FRAMES);
        let thread = std::thread::Builder::new()
            .name(THREAD.into())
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
            .map_err(|e| Error::spawn(THREAD, e))?;
        Ok(SinkWriter {
            tx: Some(tx),
            dropped: AtomicU64::new(0),
            thread: Some(thread),
        })
    }

    /// Queues a frame; a full queue drops it (counted in [`SinkWriter::dropped`]).
    pub fn send(&self, f: OutputFrame) {
        if let Some(tx) = &self.tx {
            if tx.try_send(f).is_err() {
                self.dropped.fetch_add(1, Ordering::Relaxed);
            }
        }
    }

    /// Frames the queue could not take.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    /// Closes the queue, waits for the writer to drain it and finish every sink.
    pub fn finish(mut self) -> Result<(), Error> {
        self.tx.take();
        match self.thread.take().map(|t| t.join()) {
            Some(Ok(r)) => r,
            Some(Err(p)) => Err(Error::panicked(THREAD, p.as_ref())),
            None => Ok(()),
        }
    }
}
