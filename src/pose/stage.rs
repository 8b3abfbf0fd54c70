//! The pose stage: Pose GPT sampling one VQ code per token with a preallocated, rolling key-value cache, and
//! the causal VQ decoder turning each new code into `w` head-pose frames.
//!
//! Token n produces output frames [n w, (n+1) w); its audio is the window that ends where it starts:
//! encoder and mel frames [2 (n-1) w, 2 n w) (zeros for n = 0). So the pose for a frame is ready before the
//! frame's expression, and the pose adds no latency. The cache holds `max_context` tokens; when full, the
//! oldest entry rolls out (the model was trained with that sliding window, so every step costs the same
//! forever: no latency growth on endless streams).

use super::mel::MelStream;
use super::sampler::Sampler;
use crate::error::{Error, ModelError};
use crate::frame::HeadPose;
use crate::model::onnx::Input;
use crate::model::OnnxModel;
use std::collections::VecDeque;

/// Sampling settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseSampling {
    pub temperature: f32,
    pub top_k: usize,
    pub seed: u64,
}

/// Sizes read from the models' metadata.
#[derive(Debug, Clone, Copy)]
pub struct PoseGeometry {
    pub w: usize,
    pub codebook: usize,
    pub bos: i64,
    pub max_context: usize,
    pub layers: usize,
    pub heads: usize,
    pub head_dim: usize,
    pub feature_dim: usize,
    pub mel_bins: usize,
    pub style_dim: usize,
    pub context_codes: usize,
}

impl PoseGeometry {
    pub fn read(gpt: &OnnxModel, decoder: &OnnxModel) -> Result<PoseGeometry, ModelError> {
        let (g, p) = (&gpt.info, gpt.path.as_path());
        let geo = PoseGeometry {
            w: g.meta_num("frames_per_code", p)?,
            codebook: g.meta_num("codebook_size", p)?,
            bos: g.meta_num("bos_id", p)?,
            max_context: g.meta_num("max_context", p)?,
            layers: g.meta_num("layers", p)?,
            heads: g.meta_num("heads", p)?,
            head_dim: g.meta_num("head_dim", p)?,
            feature_dim: g.meta_num("feature_dim", p)?,
            mel_bins: g.meta_num("mel_bins", p)?,
            style_dim: g.meta_num("style_dim", p)?,
            context_codes: decoder.info.context,
        };
        let dp = decoder.path.as_path();
        let dw: usize = decoder.info.meta_num("frames_per_code", dp)?;
        let dk: usize = decoder.info.meta_num("codebook_size", dp)?;
        if dw != geo.w || dk != geo.codebook {
            return Err(ModelError::Contract {
                path: dp.to_path_buf(),
                mismatch: format!(
                    "frames_per_code {dw} / codebook_size {dk} differ from the Pose GPT's {} / {}",
                    geo.w, geo.codebook
                ),
            });
        }
        Ok(geo)
    }
}

pub struct PoseStage {
    gpt: OnnxModel,
    decoder: OnnxModel,
    geo: PoseGeometry,
    sampler: Sampler,
    style: Vec<f32>,
    mel: MelStream,
    /// Encoder feature rows from `buf_start` on, and mel rows from `mel_start` on.
    feats: Vec<f32>,
    feats_start: u64,
    feats_received: u64,
    mels: Vec<f32>,
    mels_start: u64,
    mels_received: u64,
    next_token: u64,
    prev_code: i64,
    past_len: i64,
    past_key: Vec<f32>,
    past_value: Vec<f32>,
    codes: VecDeque<i64>,
    zeros_feat: Vec<f32>,
    zeros_mel: Vec<f32>,
    /// Decoded frames not yet attached to an expression frame: (output frame index, pose).
    pub ready: VecDeque<(u64, HeadPose)>,
    non_finite: u64,
    /// Codes to use instead of sampling, one per step (replaying a recorded sequence; agreement tests).
    forced: VecDeque<i64>,
    /// Each step's logits, when recording (tests).
    recorded: Option<Vec<Vec<f32>>>,
}

impl PoseStage {
    pub fn new(
        gpt: OnnxModel,
        decoder: OnnxModel,
        mel: MelStream,
        style: Vec<f32>,
        sampling: PoseSampling,
    ) -> Result<PoseStage, Error> {
        let geo = PoseGeometry::read(&gpt, &decoder)?;
        if style.len() != geo.style_dim || mel.n_mels() != geo.mel_bins {
            return Err(Error::Stream(format!(
                "pose stage: style width {} / mel bins {} do not fit the Pose GPT's {} / {}",
                style.len(),
                mel.n_mels(),
                geo.style_dim,
                geo.mel_bins
            )));
        }
        let cache = geo.layers * geo.heads * geo.max_context * geo.head_dim;
        Ok(PoseStage {
            gpt,
            decoder,
            sampler: Sampler::new(sampling.temperature, sampling.top_k, sampling.seed),
            style,
            mel,
            feats: Vec::new(),
            feats_start: 0,
            feats_received: 0,
            mels: Vec::new(),
            mels_start: 0,
            mels_received: 0,
            next_token: 0,
            prev_code: geo.bos,
            past_len: 0,
            past_key: vec![0.0; cache],
            past_value: vec![0.0; cache],
            codes: VecDeque::with_capacity(geo.context_codes + 2),
            zeros_feat: vec![0.0; 2 * geo.w * geo.feature_dim],
            zeros_mel: vec![0.0; 2 * geo.w * geo.mel_bins],
            ready: VecDeque::with_capacity(4 * geo.w),
            non_finite: 0,
            forced: VecDeque::new(),
            recorded: None,
            geo,
        })
    }

    pub fn geometry(&self) -> PoseGeometry {
        self.geo
    }

    /// Sampling settings; `None` keeps the current (model default) value. Restarts the seed.
    pub fn configure_sampling(
        &mut self,
        temperature: Option<f32>,
        top_k: Option<usize>,
        seed: u64,
    ) {
        let t = temperature.unwrap_or(self.sampler.temperature);
        let k = top_k.unwrap_or(self.sampler.top_k);
        self.sampler = Sampler::new(t, k, seed);
    }

    pub fn set_style(&mut self, style: &[f32]) -> Result<(), Error> {
        if style.len() != self.geo.style_dim {
            return Err(Error::PoseStyleWidth {
                width: style.len(),
                expected: self.geo.style_dim,
            });
        }
        self.style.copy_from_slice(style);
        Ok(())
    }

    /// Uses these codes, in order, instead of sampling the next steps (teacher forcing / replay).
    pub fn force_codes(&mut self, codes: &[i64]) {
        self.forced.extend(codes.iter().copied());
    }

    /// Starts keeping every step's logits (tests); `take_recorded` returns them.
    pub fn record_logits(&mut self) {
        self.recorded = Some(Vec::new());
    }

    pub fn take_recorded(&mut self) -> Vec<Vec<f32>> {
        self.recorded.take().unwrap_or_default()
    }

    /// Non-finite values the models produced (replaced).
    pub fn non_finite(&self) -> u64 {
        self.non_finite
    }

    /// Adds 16 kHz audio (for the mel) and encoder feature rows (in order, `feature_dim` wide), then samples
    /// every token whose audio window is complete.
    pub fn push(&mut self, audio16k: &[f32], features: &[&[f32]]) -> Result<(), Error> {
        let before = self.mels.len();
        self.mel.push(audio16k, &mut self.mels);
        self.mels_received += ((self.mels.len() - before) / self.geo.mel_bins) as u64;
        self.push_features(features)
    }

    /// Adds precomputed mel rows (`mel_bins` values each, continuing the stream's frames) and feature rows:
    /// for agreement tests with the toolkit's golden vectors, and for callers that compute the mel elsewhere.
    pub fn push_rows(&mut self, mel_rows: &[f32], features: &[&[f32]]) -> Result<(), Error> {
        if !mel_rows.len().is_multiple_of(self.geo.mel_bins) {
            return Err(Error::Stream(format!(
                "pose stage: {} mel values are not whole rows of {}",
                mel_rows.len(),
                self.geo.mel_bins
            )));
        }
        self.mels.extend_from_slice(mel_rows);
        self.mels_received += (mel_rows.len() / self.geo.mel_bins) as u64;
        self.push_features(features)
    }

    fn push_features(&mut self, features: &[&[f32]]) -> Result<(), Error> {
        for f in features {
            if f.len() != self.geo.feature_dim {
                return Err(Error::Stream(format!(
                    "pose stage: feature row of width {}, expected {}",
                    f.len(),
                    self.geo.feature_dim
                )));
            }
            self.feats.extend_from_slice(f);
            self.feats_received += 1;
        }
        self.run_ready()
    }

    /// End of stream: pads the mel like the encoder pads its input, and covers `total_frames` output frames.
    pub fn finish(&mut self, total_frames: u64) -> Result<(), Error> {
        let frames = self.feats_received;
        if self.mel.frames_done() == self.mels_received {
            // The stage computes its own mel (push): pad it like the encoder's input.
            let before = self.mels.len();
            self.mel.pad_to(frames, &mut self.mels);
            self.mels_received += ((self.mels.len() - before) / self.geo.mel_bins) as u64;
        }
        self.run_ready()?;
        while self.next_token * (self.geo.w as u64) < total_frames {
            let n = self.next_token;
            let end = 2 * n * self.geo.w as u64;
            if end > self.feats_received || end > self.mels_received {
                // Fewer feature frames than output frames (cannot happen with the encoder's padding).
                return Err(Error::Stream(format!(
                    "pose stage: token {n} needs audio frames up to {end}, have {} features / {} mel",
                    self.feats_received, self.mels_received
                )));
            }
            self.run_token()?;
        }
        Ok(())
    }

    fn run_ready(&mut self) -> Result<(), Error> {
        loop {
            let end = 2 * self.next_token * self.geo.w as u64;
            if end > self.feats_received || end > self.mels_received {
                return Ok(());
            }
            self.run_token()?;
        }
    }

    fn run_token(&mut self) -> Result<(), Error> {
        let g = self.geo;
        let n = self.next_token;
        let aw = 2 * g.w;
        let (fa, ma) = if n == 0 {
            (None, None)
        } else {
            let first = 2 * (n - 1) * g.w as u64;
            let f = (first - self.feats_start) as usize * g.feature_dim;
            let m = (first - self.mels_start) as usize * g.mel_bins;
            (Some(f), Some(m))
        };
        let feats = match fa {
            Some(a) => &self.feats[a..a + aw * g.feature_dim],
            None => &self.zeros_feat[..],
        };
        let mels = match ma {
            Some(a) => &self.mels[a..a + aw * g.mel_bins],
            None => &self.zeros_mel[..],
        };
        let code = [self.prev_code];
        let pos = [n as i64];
        let plen = [self.past_len];
        let cache = [g.layers, g.heads, g.max_context, g.head_dim];
        let mut outs = self.gpt.run_typed(
            &[
                Input::I64("code", &[1, 1], &code),
                Input::I64("position", &[1], &pos),
                Input::F32("features", &[1, aw, g.feature_dim], feats),
                Input::F32("mel", &[1, aw, g.mel_bins], mels),
                Input::F32("style", &[1, g.style_dim], &self.style),
                Input::F32("past_key", &cache, &self.past_key),
                Input::F32("past_value", &cache, &self.past_value),
                Input::I64("past_length", &[1], &plen),
            ],
            &["logits", "present_key", "present_value"],
        )?;
        let (_, value) = outs.pop().unwrap_or_default();
        let (_, key) = outs.pop().unwrap_or_default();
        let (_, logits) = outs.pop().unwrap_or_default();
        if key.len() != self.past_key.len()
            || value.len() != self.past_value.len()
            || logits.len() != g.codebook
        {
            return Err(Error::ModelOutput(format!(
                "Pose GPT {} returned {} logits and caches of {}/{} values, expected {} and {}",
                self.gpt.path.display(),
                logits.len(),
                key.len(),
                value.len(),
                g.codebook,
                self.past_key.len()
            )));
        }
        for (dst, src) in [(&mut self.past_key, &key), (&mut self.past_value, &value)] {
            for (d, &s) in dst.iter_mut().zip(src.iter()) {
                *d = if s.is_finite() {
                    s
                } else {
                    self.non_finite += 1;
                    0.0
                };
            }
        }
        if let Some(r) = self.recorded.as_mut() {
            r.push(logits.clone());
        }
        let sampled = self.sampler.sample(&logits) as i64;
        let c = match self.forced.pop_front() {
            Some(f) if (0..g.codebook as i64).contains(&f) => f,
            _ => sampled,
        };
        self.prev_code = c;
        self.past_len = (self.past_len + 1).min(g.max_context as i64);
        self.next_token += 1;
        self.codes.push_back(c);
        while self.codes.len() > g.context_codes + 1 {
            self.codes.pop_front();
        }
        self.decode_newest(n)?;
        // Drop audio rows no later token needs (token n+1 starts at frame 2 n w).
        let keep = 2 * n * g.w as u64;
        if keep > self.feats_start {
            let k = (keep - self.feats_start) as usize;
            self.feats
                .drain(..(k * g.feature_dim).min(self.feats.len()));
            self.feats_start = keep;
        }
        if keep > self.mels_start {
            let k = (keep - self.mels_start) as usize;
            self.mels.drain(..(k * g.mel_bins).min(self.mels.len()));
            self.mels_start = keep;
        }
        Ok(())
    }

    /// Decodes the newest code with its decoder context; appends its w frames to `ready`.
    fn decode_newest(&mut self, token: u64) -> Result<(), Error> {
        let g = self.geo;
        let codes: Vec<i64> = self.codes.iter().copied().collect();
        let mut outs = self
            .decoder
            .run_typed(&[Input::I64("codes", &[1, codes.len()], &codes)], &["pose"])?;
        let (shape, pose) = outs.pop().unwrap_or_default();
        if shape.get(1).copied() != Some(codes.len() * g.w) || pose.len() != codes.len() * g.w * 3 {
            return Err(Error::ModelOutput(format!(
                "VQ decoder {} returned shape {shape:?} for {} codes",
                self.decoder.path.display(),
                codes.len()
            )));
        }
        let first = (codes.len() - 1) * g.w;
        for i in 0..g.w {
            let r = &pose[(first + i) * 3..(first + i + 1) * 3];
            let mut v = [0.0f32; 3];
            for (o, &x) in v.iter_mut().zip(r) {
                *o = if x.is_finite() {
                    x.clamp(-90.0, 90.0)
                } else {
                    self.non_finite += 1;
                    0.0
                };
            }
            self.ready.push_back((
                token * g.w as u64 + i as u64,
                HeadPose {
                    pitch: v[0],
                    yaw: v[1],
                    roll: v[2],
                },
            ));
        }
        Ok(())
    }

    /// The pose of output frame `index`, dropping older ones; the last known pose when it is not decoded.
    pub fn take(&mut self, index: u64) -> Option<HeadPose> {
        while let Some(&(i, p)) = self.ready.front() {
            if i < index {
                self.ready.pop_front();
            } else if i == index {
                self.ready.pop_front();
                return Some(p);
            } else {
                return None;
            }
        }
        None
    }

    pub fn reset(&mut self) {
        self.mel.reset();
        self.feats.clear();
        self.feats_start = 0;
        self.feats_received = 0;
        self.mels.clear();
        self.mels_start = 0;
        self.mels_received = 0;
        self.next_token = 0;
        self.prev_code = self.geo.bos;
        self.past_len = 0;
        self.past_key.iter_mut().for_each(|v| *v = 0.0);
        self.past_value.iter_mut().for_each(|v| *v = 0.0);
        self.codes.clear();
        self.ready.clear();
        self.sampler.reset();
    }
}
