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
use crate::model::contract::{PoseGptInfo, PoseVqDecoderInfo};
use crate::model::onnx::Input;
use crate::model::{names, OnnxModel};
use crate::pipeline::stage::{FeatureFrame, StageError, StreamingStage};
use crate::pipeline::timing::{self, Stage};
use crate::pipeline::window::{Span, StreamWindow, Window};
use std::collections::VecDeque;

/// Sampling settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseSampling {
    pub temperature: f32,
    pub top_k: usize,
    pub seed: u64,
}

/// The Pose GPT's and the VQ decoder's typed contract info, checked to fit each other.
pub fn pose_pair(
    gpt: &OnnxModel,
    decoder: &OnnxModel,
) -> Result<(PoseGptInfo, PoseVqDecoderInfo), ModelError> {
    let wrong_role = |m: &OnnxModel, want: crate::model::Role| ModelError::Contract {
        path: m.path.clone(),
        mismatch: format!("role is {}, expected {want}", m.info.role),
    };
    let g = gpt
        .info
        .pose_gpt()
        .ok_or_else(|| wrong_role(gpt, crate::model::Role::PoseGpt))?;
    let d = decoder
        .info
        .pose_vq_decoder()
        .ok_or_else(|| wrong_role(decoder, crate::model::Role::PoseVqDecoder))?;
    if d.token_frames != g.token_frames || d.codebook != g.codebook {
        return Err(ModelError::Contract {
            path: decoder.path.clone(),
            mismatch: format!(
                "frames_per_code {} / codebook_size {} differ from the Pose GPT's {} / {}",
                d.token_frames, d.codebook, g.token_frames, g.codebook
            ),
        });
    }
    Ok((g.clone(), d))
}

/// One decoded head-pose frame: the output frame (25 fps) it belongs to.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseFrame {
    pub index: u64,
    pub head: HeadPose,
}

/// The pose stage's input for one step: 16 kHz audio (for the mel) and the speech encoder's new frames.
#[derive(Debug, Clone, Copy)]
pub struct PoseInput<'a> {
    pub audio_16k: &'a [f32],
    pub features: &'a [FeatureFrame],
}

/// The pose of output frame `index` out of `poses` (in frame order), dropping older ones; `None` when it is
/// not decoded yet.
pub fn take_pose(poses: &mut Vec<PoseFrame>, index: u64) -> Option<HeadPose> {
    let older = poses.iter().take_while(|p| p.index < index).count();
    let found = poses
        .get(older)
        .filter(|p| p.index == index)
        .map(|p| p.head);
    poses.drain(..older + usize::from(found.is_some()));
    found
}

/// Token n's audio window in encoder / mel frames: one token of left context, none ahead, so the window is
/// [2 w (n - 1), 2 w n) (empty for n = 0, which sees zeros).
fn token_window(token_frames: usize) -> (Window, usize) {
    let win = Window {
        context: 1,
        step: 1,
        lookahead: 0,
    };
    (win, 2 * token_frames)
}

pub struct PoseStage {
    gpt: OnnxModel,
    decoder: OnnxModel,
    info: PoseGptInfo,
    context_codes: usize,
    sampler: Sampler,
    style: Vec<f32>,
    mel: MelStream,
    /// Encoder feature rows and mel rows, each token's window of them.
    feats: StreamWindow,
    mels: StreamWindow,
    prev_code: i64,
    past_len: i64,
    past_key: Vec<f32>,
    past_value: Vec<f32>,
    codes: VecDeque<i64>,
    zeros_feat: Vec<f32>,
    zeros_mel: Vec<f32>,
    non_finite: u64,
    /// Codes to use instead of sampling, one per step (replaying a recorded sequence; agreement tests).
    forced: VecDeque<i64>,
    /// Each step's logits, when recording (tests).
    recorded: Option<Vec<Vec<f32>>>,
}

const STAGE: &str = "pose";

impl PoseStage {
    pub fn new(
        gpt: OnnxModel,
        decoder: OnnxModel,
        mel: MelStream,
        style: Vec<f32>,
        sampling: PoseSampling,
    ) -> Result<PoseStage, Error> {
        let (info, dec) = pose_pair(&gpt, &decoder)?;
        for (what, width, expected) in [
            ("style", style.len(), info.style_dim),
            ("mel", mel.n_mels(), info.mel_bins),
        ] {
            if width != expected {
                return Err(StageError::Width {
                    stage: STAGE,
                    what,
                    width,
                    expected,
                }
                .into());
            }
        }
        let cache = info.cache_len();
        let (win, hop) = token_window(info.token_frames);
        Ok(PoseStage {
            gpt,
            decoder,
            sampler: Sampler::new(sampling.temperature, sampling.top_k, sampling.seed),
            style,
            mel,
            feats: StreamWindow::new(win, hop, 0, info.feature_dim, 0),
            mels: StreamWindow::new(win, hop, 0, info.mel_bins, 0),
            prev_code: info.bos,
            past_len: 0,
            past_key: vec![0.0; cache],
            past_value: vec![0.0; cache],
            codes: VecDeque::with_capacity(dec.context_codes + 2),
            zeros_feat: vec![0.0; hop * info.feature_dim],
            zeros_mel: vec![0.0; hop * info.mel_bins],
            non_finite: 0,
            forced: VecDeque::new(),
            recorded: None,
            context_codes: dec.context_codes,
            info,
        })
    }

    /// The Pose GPT's sizes.
    pub fn geometry(&self) -> &PoseGptInfo {
        &self.info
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
        if style.len() != self.info.style_dim {
            return Err(StageError::Width {
                stage: STAGE,
                what: "style",
                width: style.len(),
                expected: self.info.style_dim,
            }
            .into());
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

    /// Adds precomputed mel rows (`mel_bins` values each, continuing the stream's frames) and feature rows,
    /// then samples every token whose audio window is complete: for agreement tests with the toolkit's golden
    /// vectors, and for callers that compute the mel elsewhere.
    pub fn push_rows(
        &mut self,
        mel_rows: &[f32],
        features: &[&[f32]],
        out: &mut Vec<PoseFrame>,
    ) -> Result<(), Error> {
        if !mel_rows.len().is_multiple_of(self.info.mel_bins) {
            return Err(StageError::PartialRows {
                stage: STAGE,
                values: mel_rows.len(),
                width: self.info.mel_bins,
            }
            .into());
        }
        self.mels.push(mel_rows);
        self.push_features(features.iter().copied())?;
        self.run_ready(out)
    }

    fn push_features<'a>(
        &mut self,
        features: impl Iterator<Item = &'a [f32]>,
    ) -> Result<(), Error> {
        for f in features {
            if f.len() != self.info.feature_dim {
                return Err(StageError::Width {
                    stage: STAGE,
                    what: "feature row",
                    width: f.len(),
                    expected: self.info.feature_dim,
                }
                .into());
            }
            self.feats.push(f);
        }
        Ok(())
    }

    /// Token n's window when both its features and its mel are complete.
    fn next_ready(&self) -> Option<(Span, Span)> {
        Some((self.feats.next_full()?, self.mels.next_full()?))
    }

    fn run_ready(&mut self, out: &mut Vec<PoseFrame>) -> Result<(), Error> {
        while let Some((f, m)) = self.next_ready() {
            self.run_token(f, m, out)?;
        }
        Ok(())
    }

    fn run_token(&mut self, fs: Span, ms: Span, out: &mut Vec<PoseFrame>) -> Result<(), Error> {
        let n = fs.first;
        let (w, d, mb, sd) = (
            self.info.token_frames,
            self.info.feature_dim,
            self.info.mel_bins,
            self.info.style_dim,
        );
        let aw = 2 * w;
        let (feats, mels) = if n == 0 {
            (&self.zeros_feat[..], &self.zeros_mel[..])
        } else {
            (self.feats.values(&fs), self.mels.values(&ms))
        };
        let code = [self.prev_code];
        let pos = [n as i64];
        let plen = [self.past_len];
        let cache = [
            self.info.layers,
            self.info.heads,
            self.info.max_context,
            self.info.head_dim,
        ];
        let t_gpt = std::time::Instant::now();
        let outs = self.gpt.run_typed(
            &[
                Input::I64(names::CODE, &[1, 1], &code),
                Input::I64(names::POSITION, &[1], &pos),
                Input::F32(names::FEATURES, &[1, aw, d], feats),
                Input::F32(names::MEL, &[1, aw, mb], mels),
                Input::F32(names::STYLE, &[1, sd], &self.style),
                Input::F32(names::PAST_KEY, &cache, &self.past_key),
                Input::F32(names::PAST_VALUE, &cache, &self.past_value),
                Input::I64(names::PAST_LENGTH, &[1], &plen),
            ],
            &[names::LOGITS, names::PRESENT_KEY, names::PRESENT_VALUE],
        );
        timing::add_since(Stage::PoseGpt, t_gpt);
        let mut outs = outs?;
        let (_, value) = outs.pop().unwrap_or_default();
        let (_, key) = outs.pop().unwrap_or_default();
        let (_, logits) = outs.pop().unwrap_or_default();
        if key.len() != self.past_key.len()
            || value.len() != self.past_value.len()
            || logits.len() != self.info.codebook
        {
            return Err(StageError::Output {
                what: "Pose GPT",
                model: self.gpt.path.clone(),
                got: format!(
                    "{} logits and caches of {}/{} values",
                    logits.len(),
                    key.len(),
                    value.len()
                ),
                expected: format!("{} and {}", self.info.codebook, self.past_key.len()),
            }
            .into());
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
            Some(f) if (0..self.info.codebook as i64).contains(&f) => f,
            _ => sampled,
        };
        self.prev_code = c;
        self.past_len = (self.past_len + 1).min(self.info.max_context as i64);
        self.codes.push_back(c);
        while self.codes.len() > self.context_codes + 1 {
            self.codes.pop_front();
        }
        self.decode_newest(n, out)?;
        // Drop audio rows no later token needs (token n+1 starts at frame 2 n w).
        self.feats.complete(&fs);
        self.mels.complete(&ms);
        Ok(())
    }

    /// Decodes the newest code with its decoder context; appends its w frames to `out`.
    fn decode_newest(&mut self, token: u64, out: &mut Vec<PoseFrame>) -> Result<(), Error> {
        let w = self.info.token_frames;
        let codes = self.codes.make_contiguous();
        let n_codes = codes.len();
        let decoder = &mut self.decoder;
        let mut outs = timing::timed(Stage::VqDecode, || {
            decoder.run_typed(
                &[Input::I64(names::CODES, &[1, n_codes], codes)],
                &[names::POSE],
            )
        })?;
        let (shape, pose) = outs.pop().unwrap_or_default();
        if shape.get(1).copied() != Some(n_codes * w) || pose.len() != n_codes * w * 3 {
            return Err(StageError::OutputShape {
                what: "VQ decoder",
                model: self.decoder.path.clone(),
                shape,
                input: format!("{n_codes} codes"),
                expected: format!("[1, {}, 3]", n_codes * w),
            }
            .into());
        }
        let first = (n_codes - 1) * w;
        for i in 0..w {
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
            out.push(PoseFrame {
                index: token * w as u64 + i as u64,
                head: HeadPose {
                    pitch: v[0],
                    yaw: v[1],
                    roll: v[2],
                },
            });
        }
        Ok(())
    }
}

impl StreamingStage for PoseStage {
    type Input<'a> = PoseInput<'a>;
    type Output = PoseFrame;

    /// Adds the step's 16 kHz audio (for the mel) and encoder feature frames (in order), then samples every
    /// token whose audio window is complete.
    fn step(&mut self, input: &PoseInput<'_>, out: &mut Vec<PoseFrame>) -> Result<(), Error> {
        let mel = &mut self.mel;
        let mels = &mut self.mels;
        timing::timed(Stage::PoseMel, || {
            mels.push_with(|rows| mel.push(input.audio_16k, rows))
        });
        self.push_features(input.features.iter().map(|f| f.values.as_slice()))?;
        self.run_ready(out)
    }

    /// End of stream: pads the mel like the encoder pads its input, and covers every output frame of the
    /// features received (two feature frames each).
    fn finish(&mut self, out: &mut Vec<PoseFrame>) -> Result<(), Error> {
        let frames = self.feats.received();
        let total_frames = frames / 2;
        if self.mel.frames_done() == self.mels.received() {
            // The stage computes its own mel (step): pad it like the encoder's input.
            let mel = &mut self.mel;
            self.mels.push_with(|rows| mel.pad_to(frames, rows));
        }
        self.run_ready(out)?;
        while self.feats.next_frame() * (self.info.token_frames as u64) < total_frames {
            let Some((f, m)) = self.next_ready() else {
                // Fewer feature frames than output frames (cannot happen with the encoder's padding).
                let n = self.feats.next_frame();
                return Err(StageError::MissingAudio {
                    stage: STAGE,
                    token: n,
                    end: 2 * n * self.info.token_frames as u64,
                    features: self.feats.received(),
                    mel: self.mels.received(),
                }
                .into());
            };
            self.run_token(f, m, out)?;
        }
        Ok(())
    }

    fn reset(&mut self) {
        self.mel.reset();
        self.feats.reset();
        self.mels.reset();
        self.prev_code = self.info.bos;
        self.past_len = 0;
        self.past_key.iter_mut().for_each(|v| *v = 0.0);
        self.past_value.iter_mut().for_each(|v| *v = 0.0);
        self.codes.clear();
        self.sampler.reset();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn token_windows_are_the_previous_tokens_audio() {
        let w = 4;
        let (win, hop) = token_window(w);
        let mut s = StreamWindow::new(win, hop, 0, 1, 0);
        let span = s.next_full().unwrap();
        assert_eq!(
            (span.first, span.from, span.to),
            (0, 0, 0),
            "token 0 sees no audio"
        );
        s.complete(&span);
        assert_eq!(s.next_full(), None, "token 1 needs frames [0, 8)");
        s.push(&(0..8).map(|v| v as f32).collect::<Vec<_>>());
        let span = s.next_full().unwrap();
        assert_eq!(s.values(&span), &[0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0]);
        s.complete(&span);
        s.push(&(8..16).map(|v| v as f32).collect::<Vec<_>>());
        let span = s.next_full().unwrap();
        assert_eq!(span.first, 2);
        assert_eq!(
            s.values(&span)[0],
            8.0,
            "frames [8, 16) for token 2; older ones dropped"
        );
    }

    #[test]
    fn take_pose_drops_older_frames_and_waits_for_newer() {
        let f = |index, yaw| PoseFrame {
            index,
            head: HeadPose {
                pitch: 0.0,
                yaw,
                roll: 0.0,
            },
        };
        let mut poses = vec![f(3, 3.0), f(4, 4.0), f(6, 6.0)];
        assert_eq!(take_pose(&mut poses, 4).map(|h| h.yaw), Some(4.0));
        assert_eq!(poses, vec![f(6, 6.0)]);
        assert_eq!(take_pose(&mut poses, 5), None);
        assert_eq!(poses.len(), 1, "a newer frame stays");
        assert_eq!(take_pose(&mut poses, 7), None);
        assert!(poses.is_empty());
    }
}
