//! Audio input: WAV and raw PCM decoding, microphone capture, downmixing and resampling to 16 kHz.

pub mod capture;
pub mod host;
pub mod raw;
pub mod resample;
pub mod ring;
pub mod start_probe;
pub mod wav;

/// The sample rate every model stage consumes.
pub const MODEL_RATE: u32 = 16_000;

/// Lowest and highest input rates accepted.
pub const MIN_RATE: u32 = 4_000;
pub const MAX_RATE: u32 = 384_000;

/// Decoded interleaved audio and what was repaired while decoding.
#[derive(Debug, Clone, PartialEq)]
pub struct DecodedAudio {
    pub sample_rate: u32,
    pub channels: u16,
    /// Interleaved samples in [-1, 1].
    pub samples: Vec<f32>,
    pub report: DecodeReport,
}

/// Repairs made while decoding; all zero for a clean file.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DecodeReport {
    /// The data chunk ended before its declared length; the samples before the cut are kept.
    pub truncated: bool,
    /// NaN or infinite samples, replaced by 0.
    pub non_finite: u64,
    /// Float samples outside [-1, 1], clamped.
    pub clipped: u64,
}

impl DecodeReport {
    pub fn is_clean(&self) -> bool {
        !self.truncated && self.non_finite == 0 && self.clipped == 0
    }

    /// A one-line human description, empty when clean.
    pub fn describe(&self) -> String {
        let mut parts = Vec::new();
        if self.truncated {
            parts.push("the file is truncated (kept the samples before the cut)".to_string());
        }
        if self.non_finite > 0 {
            parts.push(format!(
                "{} NaN/infinite samples replaced by silence",
                self.non_finite
            ));
        }
        if self.clipped > 0 {
            parts.push(format!("{} samples outside [-1, 1] clamped", self.clipped));
        }
        parts.join("; ")
    }
}

impl DecodedAudio {
    pub fn frames(&self) -> usize {
        if self.channels == 0 {
            0
        } else {
            self.samples.len() / self.channels as usize
        }
    }

    pub fn duration_seconds(&self) -> f64 {
        self.frames() as f64 / self.sample_rate.max(1) as f64
    }

    /// Mono by averaging channels.
    pub fn to_mono(&self) -> Vec<f32> {
        let mut out = Vec::with_capacity(self.frames());
        downmix_into(&self.samples, self.channels as usize, &mut out);
        out
    }
}

/// Averages interleaved channels into `out` (appending). Never allocates beyond `out`'s growth.
pub fn downmix_into(interleaved: &[f32], channels: usize, out: &mut Vec<f32>) {
    if channels <= 1 {
        out.extend_from_slice(interleaved);
        return;
    }
    let scale = 1.0 / channels as f32;
    out.extend(
        interleaved
            .chunks_exact(channels)
            .map(|f| f.iter().sum::<f32>() * scale),
    );
}

/// Replaces non-finite samples by 0 and clamps to [-1, 1]; returns (non_finite, clipped) counts.
pub fn sanitize(samples: &mut [f32]) -> (u64, u64) {
    let mut non_finite = 0;
    let mut clipped = 0;
    for s in samples.iter_mut() {
        if !s.is_finite() {
            *s = 0.0;
            non_finite += 1;
        } else if s.abs() > 1.0 {
            *s = s.clamp(-1.0, 1.0);
            clipped += 1;
        }
    }
    (non_finite, clipped)
}

/// Checks an input sample rate is in the supported range.
pub fn check_rate(rate: u32) -> Result<(), crate::error::AudioError> {
    if (MIN_RATE..=MAX_RATE).contains(&rate) {
        Ok(())
    } else {
        Err(crate::error::AudioError::SampleRate { rate })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn downmix_averages() {
        let mut out = Vec::new();
        downmix_into(&[1.0, 0.0, 0.5, 0.5, -1.0, 1.0], 2, &mut out);
        assert_eq!(out, vec![0.5, 0.5, 0.0]);
    }

    #[test]
    fn sanitize_counts() {
        let mut s = [0.1, f32::NAN, 2.0, f32::NEG_INFINITY, -0.5];
        assert_eq!(sanitize(&mut s), (2, 1));
        assert_eq!(s, [0.1, 0.0, 1.0, 0.0, -0.5]);
    }

    #[test]
    fn rates() {
        assert!(check_rate(8000).is_ok());
        assert!(check_rate(192_000).is_ok());
        assert!(check_rate(0).is_err());
        assert!(check_rate(1_000_000).is_err());
    }
}
