//! The server's loaded pipelines: model sets with their streaming state, lent to one session at a time and
//! reset when it ends.
//!
//! Why not one model set shared by every session: `ort`'s `Session::run` takes `&mut self`, so one ONNX
//! session serves one caller at a time; sharing it would need a lock around every model call, which
//! serialises all sessions on each model and leaves the second core idle between stages. The streaming state
//! (encoder and expression windows, Pose GPT cache, profile) lives in the stages beside their models.
//! So each running session holds its own [`Pipeline`]; what sessions share is the pool: a pipeline is loaded
//! once, warmed up, and handed to the next session after a reset, so a session start costs no model load
//! once the pool is warm, and memory is bounded by `capacity` pipelines (measured in README: the RSS per
//! additional pipeline).
//!
//! Pipelines are keyed by lookahead (it fixes the encoder's window); a session asking for a lookahead no
//! idle pipeline has gets a new one while fewer than `max_loaded` exist, else an idle one of another
//! lookahead is dropped and replaced.

use crate::config::Config;
use crate::error::Error;
use crate::pipeline::{Models, Pipeline, StreamingStage};
use parking_lot::Mutex;

/// A pipeline lent to a session.
pub struct Lease {
    pub pipeline: Pipeline,
    pub lookahead_ms: u32,
}

struct Inner {
    idle: Vec<Lease>,
    /// Pipelines that exist: idle, lent, or being built.
    loaded: usize,
}

pub struct PipelinePool {
    cfg: Config,
    max_loaded: usize,
    inner: Mutex<Inner>,
}

impl PipelinePool {
    pub fn new(cfg: Config, max_loaded: usize) -> PipelinePool {
        PipelinePool {
            cfg,
            max_loaded: max_loaded.max(1),
            inner: Mutex::new(Inner {
                idle: Vec::new(),
                loaded: 0,
            }),
        }
    }

    /// The server's default lookahead (`stream.lookahead_ms`).
    pub fn default_lookahead(&self) -> u32 {
        self.cfg.stream.lookahead_ms
    }

    /// Pipelines that exist now.
    pub fn loaded(&self) -> usize {
        self.inner.lock().loaded
    }

    /// Pipelines idle now.
    pub fn idle(&self) -> usize {
        self.inner.lock().idle.len()
    }

    fn build(&self, lookahead_ms: u32) -> Result<Pipeline, Error> {
        let mut stream = self.cfg.stream.clone();
        stream.lookahead_ms = lookahead_ms;
        let models = Models::load_with(
            &self.cfg.models.dir,
            self.cfg.runtime.intra_threads,
            self.cfg.pose.enabled,
        )?;
        let mut p = Pipeline::new(models, crate::audio::MODEL_RATE, &stream)?;
        p.configure_pose(&self.cfg.pose);
        p.warm_up()?;
        Ok(p)
    }

    /// Loads `n` pipelines of the default lookahead ahead of the first sessions (at most `max_loaded`).
    pub fn preload(&self, n: usize) -> Result<(), Error> {
        let leases = (0..n.min(self.max_loaded))
            .map(|_| self.take(self.default_lookahead()))
            .collect::<Result<Vec<_>, _>>()?;
        for l in leases {
            self.give_back(l);
        }
        Ok(())
    }

    /// A pipeline for `lookahead_ms`, reset, for 16 kHz input: an idle one, else a new one (slow: loads the
    /// models). The caller holds a session permit, so at most `max_loaded` leases are out.
    pub fn take(&self, lookahead_ms: u32) -> Result<Lease, Error> {
        {
            let mut inner = self.inner.lock();
            if let Some(i) = inner
                .idle
                .iter()
                .position(|l| l.lookahead_ms == lookahead_ms)
            {
                return Ok(inner.idle.swap_remove(i));
            }
            if inner.loaded < self.max_loaded {
                inner.loaded += 1;
            } else if !inner.idle.is_empty() {
                // Drop an idle pipeline of another lookahead: its models are freed before the new load.
                drop(inner.idle.swap_remove(0));
            } else {
                return Err(Error::Stream(format!(
                    "all {} pipelines are in use",
                    self.max_loaded
                )));
            }
        }
        match self.build(lookahead_ms) {
            Ok(pipeline) => Ok(Lease {
                pipeline,
                lookahead_ms,
            }),
            Err(e) => {
                self.inner.lock().loaded -= 1;
                Err(e)
            }
        }
    }

    /// Returns a lease after its session: reset (streams start from scratch), kept for the next session.
    pub fn give_back(&self, mut lease: Lease) {
        lease.pipeline.reset();
        self.inner.lock().idle.push(lease);
    }

    /// Forgets a lease whose pipeline was lost (its session's thread panicked or its step failed).
    pub fn discard(&self) {
        let mut inner = self.inner.lock();
        inner.loaded = inner.loaded.saturating_sub(1);
    }
}
