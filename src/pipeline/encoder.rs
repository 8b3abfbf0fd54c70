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

/// The incremental form of the encoder: the conv front-end runs once per new frame, on new samples only; the
/// context graph (position conv + band-limited transformer) runs on the window of cached frame features.
pub struct SplitEncoder {
    pub frontend: OnnxModel,
    pub context: OnnxModel,
}

struct SplitState {
    frontend: OnnxModel,
    context: OnnxModel,
    /// Frame-feature rows from `rows_start` on; `rows_done` frames computed so far.
    rows: Vec<f32>,
    rows_start: u64,
    rows_done: u64,
}

pub struct EncoderStage {
    model: OnnxModel,
    split: Option<SplitState>,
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
            split: None,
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

    /// Runs incrementally with the split graphs (same features up to float rounding; tested).
    pub fn with_split(mut self, split: SplitEncoder) -> Self {
        self.split = Some(SplitState {
            frontend: split.frontend,
            context: split.context,
            rows: Vec::with_capacity(64 * self.model.info.feature_dim),
            rows_start: 0,
            rows_done: 0,
        });
        self
    }

    pub fn is_incremental(&self) -> bool {
        self.split.is_some()
    }

    /// Front-end rows for every frame up to `upto` (exclusive) whose samples are in the buffer.
    fn frontend_rows(&mut self, upto: u64) -> Result<(), Error> {
        let (hop, rf, d) = (self.hop as u64, self.rf as u64, self.model.info.feature_dim);
        let Some(sp) = self.split.as_mut() else {
            return Ok(());
        };
        if upto <= sp.rows_done {
            return Ok(());
        }
        let (f0, f1) = (sp.rows_done, upto);
        let (a, b) = (
            f0 * hop - self.buf_start,
            (f1 - 1) * hop + rf - self.buf_start,
        );
        let seg = &self.buf[a as usize..b as usize];
        let (shape, data) = sp
            .frontend
            .run(&[("input_values", &[1, seg.len()], seg)], "frame_features")?;
        let n = (f1 - f0) as usize;
        if shape.get(1).copied() != Some(n) || data.len() != n * d {
            return Err(Error::ModelOutput(format!(
                "speech encoder front-end {} returned shape {shape:?} for {} samples; expected [1, {n}, {d}]",
                sp.frontend.path.display(),
                seg.len()
            )));
        }
        sp.rows.extend_from_slice(&data);
        sp.rows_done = f1;
        Ok(())
    }

    /// The context graph on rows [w_frame, last + lookahead]; returns [T, D].
    fn context_window(
        &mut self,
        w_frame: u64,
        end_frame: u64,
    ) -> Result<(Vec<usize>, Vec<f32>), Error> {
        self.frontend_rows(end_frame)?;
        let d = self.model.info.feature_dim;
        let Some(sp) = self.split.as_mut() else {
            return Err(Error::Stream("speech encoder: no split graphs".into()));
        };
        let a = (w_frame - sp.rows_start) as usize * d;
        let b = (end_frame - sp.rows_start) as usize * d;
        let rows = &sp.rows[a..b];
        let t = (end_frame - w_frame) as usize;
        let r = sp
            .context
            .run(&[("frame_features", &[1, t, d], rows)], "last_hidden_state")?;
        Ok(r)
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
        let window_len = to - from;
        let (shape, data) = if self.split.is_some() {
            // Frames [w_frame, last + lookahead]: the last one ends at w_end.
            let end_frame = (w_end - self.rf as u64) / self.hop as u64 + 1;
            self.context_window(w_frame, end_frame)?
        } else {
            let window = &self.buf[from..to];
            self.model.run(
                &[("input_values", &[1, window.len()], window)],
                "last_hidden_state",
            )?
        };
        let (t, d) = (
            shape.get(1).copied().unwrap_or(0),
            shape.get(2).copied().unwrap_or(0),
        );
        let offset = (first - w_frame) as usize;
        if d != self.model.info.feature_dim || t < offset + count {
            return Err(Error::ModelOutput(format!(
                "speech encoder {} returned shape {shape:?} for {} samples; expected [1, >={}, {}]",
                self.model.path.display(),
                window_len,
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
        if let Some(sp) = self.split.as_mut() {
            let keep = (first + count as u64).saturating_sub(self.win.context as u64);
            if keep > sp.rows_start {
                let n = ((keep - sp.rows_start) as usize * self.model.info.feature_dim)
                    .min(sp.rows.len());
                sp.rows.drain(..n);
                sp.rows_start = keep;
            }
        }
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
            return Err(Error::Stream(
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
        if let Some(sp) = self.split.as_mut() {
            sp.rows.clear();
            sp.rows_start = 0;
            sp.rows_done = 0;
        }
        self.buf.clear();
        self.buf_start = 0;
        self.received = 0;
        self.next_frame = 0;
        self.finished = false;
    }
}
