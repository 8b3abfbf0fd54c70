//! Log-mel spectrogram for Pose GPT's prosody input, equal to `training/adamesh_train/pose/mel.py`:
//! 16 kHz; frame t = samples [320 t, 320 t + 400) (the speech encoder's frames, no centering or padding);
//! periodic Hann of 400; 512-point FFT (zero padded); power; HTK-scale triangular filters over 0-8000 Hz on
//! the exact bin frequencies, no area normalisation; natural log with a floor of 1e-10. Computed in f64.

use rustfft::num_complex::Complex;
use rustfft::{Fft, FftPlanner};
use std::sync::Arc;

pub const HOP: usize = 320;
pub const WIN: usize = 400;
pub const N_FFT: usize = 512;
const SAMPLE_RATE: f64 = 16000.0;
const LOG_FLOOR: f64 = 1e-10;

fn hz_to_mel(f: f64) -> f64 {
    2595.0 * (1.0 + f / 700.0).log10()
}

fn mel_to_hz(m: f64) -> f64 {
    700.0 * (10f64.powf(m / 2595.0) - 1.0)
}

/// One filter: its first bin and weights over consecutive bins.
struct Filter {
    first: usize,
    weights: Vec<f64>,
}

pub struct MelSpectrogram {
    n_mels: usize,
    fft: Arc<dyn Fft<f64>>,
    window: Vec<f64>,
    filters: Vec<Filter>,
    buf: Vec<Complex<f64>>,
    scratch: Vec<Complex<f64>>,
    power: Vec<f64>,
}

impl MelSpectrogram {
    pub fn new(n_mels: usize, fmin: f64, fmax: f64) -> MelSpectrogram {
        let fft = FftPlanner::<f64>::new().plan_fft_forward(N_FFT);
        let window = (0..WIN)
            .map(|n| 0.5 - 0.5 * (2.0 * std::f64::consts::PI * n as f64 / WIN as f64).cos())
            .collect();
        let (m0, m1) = (hz_to_mel(fmin), hz_to_mel(fmax));
        let h: Vec<f64> = (0..n_mels + 2)
            .map(|i| mel_to_hz(m0 + (m1 - m0) * i as f64 / (n_mels + 1) as f64))
            .collect();
        let bins = N_FFT / 2 + 1;
        let filters = (0..n_mels)
            .map(|j| {
                let w: Vec<f64> = (0..bins)
                    .map(|k| {
                        let f = k as f64 * SAMPLE_RATE / N_FFT as f64;
                        let up = (f - h[j]) / (h[j + 1] - h[j]);
                        let down = (h[j + 2] - f) / (h[j + 2] - h[j + 1]);
                        up.min(down).max(0.0)
                    })
                    .collect();
                let first = w.iter().position(|&x| x > 0.0).unwrap_or(0);
                let last = w.iter().rposition(|&x| x > 0.0).unwrap_or(0);
                Filter {
                    first,
                    weights: w[first..=last.max(first)].to_vec(),
                }
            })
            .collect();
        let scratch = vec![Complex::default(); fft.get_inplace_scratch_len()];
        MelSpectrogram {
            n_mels,
            fft,
            window,
            filters,
            buf: vec![Complex::default(); N_FFT],
            scratch,
            power: vec![0.0; bins],
        }
    }

    pub fn n_mels(&self) -> usize {
        self.n_mels
    }

    /// One frame of exactly [`WIN`] samples -> `out` (n_mels values).
    pub fn frame(&mut self, samples: &[f32], out: &mut [f32]) {
        for (i, c) in self.buf.iter_mut().enumerate() {
            let x = if i < WIN {
                samples.get(i).copied().unwrap_or(0.0) as f64 * self.window[i]
            } else {
                0.0
            };
            *c = Complex::new(x, 0.0);
        }
        self.fft
            .process_with_scratch(&mut self.buf, &mut self.scratch);
        for (p, c) in self.power.iter_mut().zip(&self.buf) {
            *p = c.re * c.re + c.im * c.im;
        }
        for (o, f) in out.iter_mut().zip(&self.filters) {
            let e: f64 = f
                .weights
                .iter()
                .zip(&self.power[f.first..])
                .map(|(w, p)| w * p)
                .sum();
            *o = e.max(LOG_FLOOR).ln() as f32;
        }
    }

    /// Every whole frame of `audio` -> [T, n_mels].
    pub fn frames(&mut self, audio: &[f32]) -> Vec<f32> {
        let t = if audio.len() < WIN {
            0
        } else {
            (audio.len() - WIN) / HOP + 1
        };
        let mut out = vec![0.0f32; t * self.n_mels];
        let n = self.n_mels;
        for (i, row) in out.chunks_exact_mut(n).enumerate() {
            self.frame(&audio[i * HOP..i * HOP + WIN], row);
        }
        out
    }
}

/// Mel frames of a 16 kHz stream, in order, as samples arrive.
pub struct MelStream {
    spec: MelSpectrogram,
    buf: Vec<f32>,
    buf_start: u64,
    received: u64,
    next_frame: u64,
    row: Vec<f32>,
}

impl MelStream {
    pub fn new(spec: MelSpectrogram) -> MelStream {
        let n = spec.n_mels();
        MelStream {
            spec,
            buf: Vec::with_capacity(16_000),
            buf_start: 0,
            received: 0,
            next_frame: 0,
            row: vec![0.0; n],
        }
    }

    pub fn n_mels(&self) -> usize {
        self.spec.n_mels()
    }

    /// Frames made so far.
    pub fn frames_done(&self) -> u64 {
        self.next_frame
    }

    /// Appends samples; pushes each newly complete frame's values onto `out`.
    pub fn push(&mut self, samples: &[f32], out: &mut Vec<f32>) {
        self.buf.extend_from_slice(samples);
        self.received += samples.len() as u64;
        while self.next_frame * HOP as u64 + WIN as u64 <= self.received {
            let a = (self.next_frame * HOP as u64 - self.buf_start) as usize;
            self.spec.frame(&self.buf[a..a + WIN], &mut self.row);
            out.extend_from_slice(&self.row);
            self.next_frame += 1;
        }
        let keep = self.next_frame * HOP as u64;
        if keep > self.buf_start {
            let n = ((keep - self.buf_start) as usize).min(self.buf.len());
            self.buf.drain(..n);
            self.buf_start += n as u64;
        }
    }

    /// Pads silence until at least `frames` frames exist (the end of a stream, like the encoder's padding).
    pub fn pad_to(&mut self, frames: u64, out: &mut Vec<f32>) {
        if self.next_frame >= frames {
            return;
        }
        let need = (frames - 1) * HOP as u64 + WIN as u64;
        let pad = need.saturating_sub(self.received) as usize;
        self.push(&vec![0.0; pad], out);
    }

    pub fn reset(&mut self) {
        self.buf.clear();
        self.buf_start = 0;
        self.received = 0;
        self.next_frame = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streaming_equals_whole_and_silence_hits_the_floor() {
        let x: Vec<f32> = (0..8000)
            .map(|i| (i as f32 * 0.05).sin() * 0.3 + (i as f32 * 0.31).cos() * 0.1)
            .collect();
        let whole = MelSpectrogram::new(40, 0.0, 8000.0).frames(&x);
        let mut s = MelStream::new(MelSpectrogram::new(40, 0.0, 8000.0));
        let mut got = Vec::new();
        for c in x.chunks(333) {
            s.push(c, &mut got);
        }
        assert_eq!(got, whole);
        assert_eq!(whole.len(), ((8000 - 400) / 320 + 1) * 40);
        let silent = MelSpectrogram::new(40, 0.0, 8000.0).frames(&[0.0; 400]);
        assert!(silent
            .iter()
            .all(|&v| (v - (1e-10f64).ln() as f32).abs() < 1e-6));
    }
}
