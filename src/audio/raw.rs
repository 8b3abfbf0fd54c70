//! Raw headerless PCM (e.g. on stdin): s16le or f32le, interleaved, at a given rate and channel count.

use crate::error::AudioError;
use std::io::Read;
use std::str::FromStr;

#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RawFormat {
    S16le,
    F32le,
}

impl RawFormat {
    pub fn bytes_per_sample(self) -> usize {
        match self {
            RawFormat::S16le => 2,
            RawFormat::F32le => 4,
        }
    }
}

impl FromStr for RawFormat {
    type Err = AudioError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.to_ascii_lowercase().as_str() {
            "s16le" | "s16" => Ok(RawFormat::S16le),
            "f32le" | "f32" => Ok(RawFormat::F32le),
            other => Err(AudioError::RawPcm(format!(
                "unknown raw format {other:?} (use s16le or f32le)"
            ))),
        }
    }
}

/// Reads raw PCM in blocks and converts to f32, keeping a partial sample between reads.
pub struct RawPcmReader<R: Read> {
    inner: R,
    format: RawFormat,
    bytes: Vec<u8>,
    carry: usize,
}

impl<R: Read> RawPcmReader<R> {
    pub fn new(inner: R, format: RawFormat, block_samples: usize) -> Self {
        Self {
            inner,
            format,
            bytes: vec![0; block_samples.max(1) * format.bytes_per_sample()],
            carry: 0,
        }
    }

    /// Reads up to one block; appends decoded samples to `out`. Returns Ok(false) at end of input.
    pub fn read_block(&mut self, out: &mut Vec<f32>) -> Result<bool, AudioError> {
        let n = loop {
            match self.inner.read(&mut self.bytes[self.carry..]) {
                Ok(n) => break n,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
                Err(e) => return Err(AudioError::RawPcm(e.to_string())),
            }
        };
        let have = self.carry + n;
        let bps = self.format.bytes_per_sample();
        let whole = have / bps * bps;
        for c in self.bytes[..whole].chunks_exact(bps) {
            let v = match self.format {
                RawFormat::S16le => i16::from_le_bytes([c[0], c[1]]) as f32 / 32768.0,
                RawFormat::F32le => {
                    let v = f32::from_le_bytes([c[0], c[1], c[2], c[3]]);
                    if v.is_finite() {
                        v.clamp(-1.0, 1.0)
                    } else {
                        0.0
                    }
                }
            };
            out.push(v);
        }
        self.bytes.copy_within(whole..have, 0);
        self.carry = have - whole;
        Ok(n > 0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn s16_across_odd_reads() {
        let data: Vec<u8> = [1000i16, -1000, 32767]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        // A reader that returns one byte at a time.
        struct OneByte(Vec<u8>, usize);
        impl Read for OneByte {
            fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
                if self.1 >= self.0.len() || buf.is_empty() {
                    return Ok(0);
                }
                buf[0] = self.0[self.1];
                self.1 += 1;
                Ok(1)
            }
        }
        let mut r = RawPcmReader::new(OneByte(data, 0), RawFormat::S16le, 4);
        let mut out = Vec::new();
        while r.read_block(&mut out).unwrap() {}
        assert_eq!(out.len(), 3);
        assert!((out[0] - 1000.0 / 32768.0).abs() < 1e-6);
    }

    #[test]
    fn f32_nan_becomes_silence() {
        let data: Vec<u8> = [0.5f32, f32::NAN]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        let mut r = RawPcmReader::new(&data[..], RawFormat::F32le, 16);
        let mut out = Vec::new();
        while r.read_block(&mut out).unwrap() {}
        assert_eq!(out, vec![0.5, 0.0]);
        assert!("wav".parse::<RawFormat>().is_err());
    }
}
