//! Streaming resampling of mono audio to the model rate with rubato.
//!
//! Rates whose ratio to 16 kHz reduces to a short period (44.1, 48, 22.05, 8, 96, 192 kHz ...) use rubato's
//! synchronous FFT resampler; other rates use its windowed-sinc resampler. Input is consumed in fixed chunks,
//! so the output depends only on the sample sequence, never on how it was split into pushes: live capture and
//! offline rendering of the same audio give the same 16 kHz samples. The resampler's delay is removed, so
//! output sample `n` is aligned with input time `n / 16000`.

use crate::error::AudioError;
use rubato::{
    FftFixedInOut, Resampler, SincFixedIn, SincInterpolationParameters, SincInterpolationType,
    WindowFunction,
};

enum Engine {
    Passthrough,
    Fft(Box<FftFixedInOut<f32>>),
    Sinc(Box<SincFixedIn<f32>>),
}

pub struct StreamResampler {
    engine: Engine,
    in_rate: u32,
    out_rate: u32,
    chunk_in: usize,
    pending: Vec<f32>,
    out_buf: Vec<Vec<f32>>,
    delay_left: usize,
    total_in: u64,
    total_out: u64,
    pending_is_padding: bool,
}

fn gcd(a: u64, b: u64) -> u64 {
    if b == 0 {
        a
    } else {
        gcd(b, a % b)
    }
}

impl StreamResampler {
    /// A resampler from `in_rate` to `out_rate` for mono audio, aligned so that output sample `n` is at input
    /// time `n / out_rate`.
    pub fn new(in_rate: u32, out_rate: u32) -> Result<Self, AudioError> {
        let mut probe = Self::build(in_rate, out_rate)?;
        if matches!(probe.engine, Engine::Passthrough) {
            return Ok(probe);
        }
        // Measure the delay with a pulse rather than trusting the reported one (rubato's sinc resampler
        // reports its delay in a way that is off by half its filter at some ratios).
        probe.delay_left = 0;
        let at = in_rate as usize / 10;
        let mut pulse = vec![0.0f32; in_rate as usize / 4];
        pulse[at] = 1.0;
        let mut out = Vec::with_capacity(out_rate as usize / 2);
        probe.push(&pulse, &mut out)?;
        let peak = (0..out.len())
            .max_by(|&a, &b| out[a].total_cmp(&out[b]))
            .unwrap_or(0);
        let expected = (at as u64 * out_rate as u64 / in_rate as u64) as usize;
        let mut r = Self::build(in_rate, out_rate)?;
        r.delay_left = peak.saturating_sub(expected);
        Ok(r)
    }

    fn build(in_rate: u32, out_rate: u32) -> Result<Self, AudioError> {
        super::check_rate(in_rate)?;
        let err = |e: rubato::ResamplerConstructionError| AudioError::Resample(e.to_string());
        let g = gcd(in_rate as u64, out_rate as u64);
        let period_in = (in_rate as u64 / g) as usize;
        // Chunk of about 10 ms.
        let target_chunk = (in_rate as usize / 100).max(1);
        let (engine, chunk_in) = if in_rate == out_rate {
            (Engine::Passthrough, target_chunk)
        } else if period_in <= (in_rate as usize / 25).max(1) {
            let r = FftFixedInOut::<f32>::new(in_rate as usize, out_rate as usize, target_chunk, 1)
                .map_err(err)?;
            let chunk = r.input_frames_next();
            (Engine::Fft(Box::new(r)), chunk)
        } else {
            let params = SincInterpolationParameters {
                sinc_len: 128,
                f_cutoff: rubato::calculate_cutoff(128, WindowFunction::BlackmanHarris2),
                interpolation: SincInterpolationType::Linear,
                oversampling_factor: 128,
                window: WindowFunction::BlackmanHarris2,
            };
            let r = SincFixedIn::<f32>::new(
                out_rate as f64 / in_rate as f64,
                1.0,
                params,
                target_chunk,
                1,
            )
            .map_err(err)?;
            (Engine::Sinc(Box::new(r)), target_chunk)
        };
        let (max_out, delay) = match &engine {
            Engine::Passthrough => (chunk_in, 0),
            Engine::Fft(r) => (r.output_frames_max(), r.output_delay()),
            Engine::Sinc(r) => (r.output_frames_max(), r.output_delay()),
        };
        Ok(Self {
            engine,
            in_rate,
            out_rate,
            chunk_in,
            pending: Vec::with_capacity(chunk_in),
            out_buf: vec![vec![0.0; max_out]],
            delay_left: delay,
            total_in: 0,
            total_out: 0,
            pending_is_padding: false,
        })
    }

    pub fn in_rate(&self) -> u32 {
        self.in_rate
    }

    /// Output samples that correspond to all input so far (exact length at `finish`).
    fn expected_out(&self) -> u64 {
        (self.total_in as u128 * self.out_rate as u128 / self.in_rate as u128) as u64
    }

    /// Pushes input samples; appends resampled output to `out`.
    pub fn push(&mut self, mut input: &[f32], out: &mut Vec<f32>) -> Result<(), AudioError> {
        self.total_in += input.len() as u64;
        if matches!(self.engine, Engine::Passthrough) {
            out.extend_from_slice(input);
            self.total_out += input.len() as u64;
            return Ok(());
        }
        while !input.is_empty() {
            let take = (self.chunk_in - self.pending.len()).min(input.len());
            self.pending.extend_from_slice(&input[..take]);
            input = &input[take..];
            if self.pending.len() == self.chunk_in {
                self.process_pending(out)?;
            }
        }
        Ok(())
    }

    fn process_pending(&mut self, out: &mut Vec<f32>) -> Result<(), AudioError> {
        let wave_in = [&self.pending[..]];
        let (_, n_out) = match &mut self.engine {
            Engine::Passthrough => Ok((0, 0)),
            Engine::Fft(r) => r.process_into_buffer(&wave_in, &mut self.out_buf, None),
            Engine::Sinc(r) => r.process_into_buffer(&wave_in, &mut self.out_buf, None),
        }
        .map_err(|e| AudioError::Resample(e.to_string()))?;
        self.pending.clear();
        let produced = &self.out_buf[0][..n_out];
        let skip = self.delay_left.min(produced.len());
        self.delay_left -= skip;
        let produced = &produced[skip..];
        // Never emit past the exact length the input so far allows (matters only at finish).
        let room = self.expected_out().saturating_sub(self.total_out) as usize;
        let produced = if self.flushing() {
            &produced[..produced.len().min(room)]
        } else {
            produced
        };
        out.extend_from_slice(produced);
        self.total_out += produced.len() as u64;
        Ok(())
    }

    fn flushing(&self) -> bool {
        self.pending_is_padding
    }

    /// Flushes: pads with silence until every input sample has its output; exact total length
    /// `round_down(total_in * out_rate / in_rate)`.
    pub fn finish(&mut self, out: &mut Vec<f32>) -> Result<(), AudioError> {
        if matches!(self.engine, Engine::Passthrough) {
            return Ok(());
        }
        self.pending_is_padding = true;
        let mut guard = 0;
        while self.total_out < self.expected_out() && guard < 1000 {
            let fill = self.chunk_in - self.pending.len();
            self.pending.extend(std::iter::repeat_n(0.0, fill));
            self.process_pending(out)?;
            guard += 1;
        }
        self.pending_is_padding = false;
        Ok(())
    }

    /// Back to the freshly built state.
    pub fn reset(&mut self) -> Result<(), AudioError> {
        *self = Self::new(self.in_rate, self.out_rate)?;
        Ok(())
    }
}

/// Resamples a whole mono signal.
pub fn resample_all(input: &[f32], in_rate: u32, out_rate: u32) -> Result<Vec<f32>, AudioError> {
    let mut r = StreamResampler::new(in_rate, out_rate)?;
    let mut out = Vec::with_capacity(input.len() * out_rate as usize / in_rate as usize + 16);
    r.push(input, &mut out)?;
    r.finish(&mut out)?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sine(rate: u32, freq: f32, secs: f32) -> Vec<f32> {
        (0..(rate as f32 * secs) as usize)
            .map(|i| (2.0 * std::f32::consts::PI * freq * i as f32 / rate as f32).sin() * 0.5)
            .collect()
    }

    #[test]
    fn lengths_are_exact_and_signal_preserved() {
        for rate in [
            8000u32, 16000, 22050, 44100, 48000, 96000, 192000, 11025, 44099,
        ] {
            let x = sine(rate, 440.0, 1.0);
            let y = resample_all(&x, rate, 16000).unwrap();
            let expect = (x.len() as u64 * 16000 / rate as u64) as usize;
            assert_eq!(y.len(), expect, "rate {rate}");
            // Compare with the ideal 16 kHz sine in the middle (delay removed => aligned).
            let ideal = sine(16000, 440.0, 1.0);
            let err: f32 = (2000..14000)
                .map(|i| (y[i] - ideal[i]).abs())
                .fold(0.0, f32::max);
            // The resampler's delay is compensated to a whole output sample; the fraction left (under one
            // sample, 62 us) shows as a phase error on a 440 Hz tone of amplitude 0.5: at most
            // 0.5 * 2 pi * 440 / 16000 = 0.086. Frames are 40 ms, so this alignment is far finer than needed.
            assert!(err < 0.086, "rate {rate}: max error {err}");
        }
    }

    #[test]
    fn chunking_does_not_change_output() {
        let x = sine(44100, 300.0, 0.7);
        let whole = resample_all(&x, 44100, 16000).unwrap();
        let mut r = StreamResampler::new(44100, 16000).unwrap();
        let mut out = Vec::new();
        let mut i = 0;
        let sizes = [1usize, 7, 441, 1000, 13, 4096];
        let mut k = 0;
        while i < x.len() {
            let n = sizes[k % sizes.len()].min(x.len() - i);
            r.push(&x[i..i + n], &mut out).unwrap();
            i += n;
            k += 1;
        }
        r.finish(&mut out).unwrap();
        assert_eq!(out, whole);
    }
}
