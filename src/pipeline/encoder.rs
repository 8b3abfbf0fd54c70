//! Speech encoder stage: 16 kHz samples -> 50 Hz feature frames, in windows of left context + new hop +
//! lookahead, so that live chunks see exactly what offline rendering sees.

use super::stage::{FeatureFrame, StreamingStage};
use crate::error::Error;
use crate::model::OnnxModel;

/// Window geometry, in encoder frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EncoderWindow {
    pub context: usize,
    pub step: usize,
    pub lookahead: usize,
}

pub struct EncoderStage {
    model: OnnxModel,
    win: EncoderWindow,
    hop: usize,
    rf: usize,
    /// 16 kHz samples from stream position `buf_start` on.
    buf: Vec<f32>,
    buf_start: u64,
    /// Total samples received.
    received: u64,
    /// Next frame to emit.
    next_frame: u64,
    finished: bool,
}

impl EncoderStage {
    pub fn new(model: OnnxModel, win: EncoderWindow) -> Self {
        let hop = model.info.hop;
        let rf = model.info.receptive_field;
        Self {
            model,
            win: EncoderWindow {
                step: win.step.max(1),
                ..win
            },
            hop,
            rf,
            buf: Vec::with_capacity(16_000 * 4),
            buf_start: 0,
            received: 0,
            next_frame: 0,
            finished: false,
        }
    }

    pub fn feature_dim(&self) -> usize {
        self.model.info.feature_dim
    }

    /// (hop, receptive field) in samples.
    pub fn geometry(&self) -> (usize, usize) {
        (self.hop, self.rf)
    }

    pub fn window(&self) -> EncoderWindow {
        self.win
    }

    /// Samples needed (stream position end, exclusive) to emit frames up to `last` (inclusive) with lookahead.
    fn needed_end(&self, last: u64) -> u64 {
        (last + self.win.lookahead as u64) * self.hop as u64 + self.rf as u64
    }

    fn run_window(
        &mut self,
        first: u64,
        count: usize,
        out: &mut Vec<FeatureFrame>,
    ) -> Result<(), Error> {
        let last = first + count as u64 - 1;
        let w_frame = first.saturating_sub(self.win.context as u64);
        let w_start = w_frame * self.hop as u64;
        let w_end = self.needed_end(last);
        let from = (w_start - self.buf_start) as usize;
        let to = (w_end - self.buf_start) as usize;
        let window = &self.buf[from..to];
        let (shape, data) = self.model.run(
            &[("input_values", &[1, window.len()], window)],
            "last_hidden_state",
        )?;
        let (t, d) = (
            shape.get(1).copied().unwrap_or(0),
            shape.get(2).copied().unwrap_or(0),
        );
        let offset = (first - w_frame) as usize;
        if d != self.model.info.feature_dim || t < offset + count {
            return Err(Error::Pipeline(format!(
                "speech encoder {} returned shape {shape:?} for {} samples; expected [1, >={}, {}]",
                self.model.path.display(),
                window.len(),
                offset + count,
                self.model.info.feature_dim
            )));
        }
        for j in 0..count {
            let row = &data[(offset + j) * d..(offset + j + 1) * d];
            let mut values = row.to_vec();
            for v in values.iter_mut() {
                if !v.is_finite() {
                    *v = 0.0;
                }
            }
            out.push(FeatureFrame {
                index: first + j as u64,
                values,
                newest_sample: w_end - 1,
            });
        }
        // Drop samples no later window needs.
        let keep_from =
            (first + count as u64).saturating_sub(self.win.context as u64) * self.hop as u64;
        if keep_from > self.buf_start {
            let n = ((keep_from - self.buf_start) as usize).min(self.buf.len());
            self.buf.drain(..n);
            self.buf_start += n as u64;
        }
        Ok(())
    }

    fn emit_ready(&mut self, out: &mut Vec<FeatureFrame>) -> Result<(), Error> {
        loop {
            let last = self.next_frame + self.win.step as u64 - 1;
            if self.needed_end(last) > self.received {
                return Ok(());
            }
            let first = self.next_frame;
            self.run_window(first, self.win.step, out)?;
            self.next_frame += self.win.step as u64;
        }
    }
}

impl StreamingStage for EncoderStage {
    type Input = [f32];
    type Output = FeatureFrame;

    fn step(&mut self, input: &[f32], out: &mut Vec<FeatureFrame>) -> Result<(), Error> {
        if self.finished {
            return Err(Error::Pipeline(
                "speech encoder stage: step after finish (call reset)".into(),
            ));
        }
        self.buf.extend_from_slice(input);
        self.received += input.len() as u64;
        self.emit_ready(out)
    }

    /// Emits every frame whose start lies inside the audio, padding the lookahead with silence.
    fn finish(&mut self, out: &mut Vec<FeatureFrame>) -> Result<(), Error> {
        if self.finished {
            return Ok(());
        }
        // Every frame that saw audio, rounded up to whole 25 fps output frames (2 encoder frames each). The
        // tail runs in windows of at most `step` frames, the last one shorter: no compute on padding beyond it.
        let want_frames = self.received.div_ceil(self.hop as u64).next_multiple_of(2);
        if want_frames > self.next_frame {
            let end = self.needed_end(want_frames - 1);
            if end > self.received {
                let pad = (end - self.received) as usize;
                self.buf.resize(self.buf.len() + pad, 0.0);
                self.received = end;
            }
            self.emit_ready(out)?;
            while self.next_frame < want_frames {
                let count = ((want_frames - self.next_frame) as usize).min(self.win.step);
                let first = self.next_frame;
                self.run_window(first, count, out)?;
                self.next_frame += count as u64;
            }
        }
        self.finished = true;
        Ok(())
    }

    fn reset(&mut self) {
        self.buf.clear();
        self.buf_start = 0;
        self.received = 0;
        self.next_frame = 0;
        self.finished = false;
    }
}
