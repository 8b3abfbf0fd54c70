//! WAV decoding (hound): 8/16/24/32-bit integer PCM and 32-bit float, any rate, any channel count.
//!
//! Damage is repaired and reported rather than fatal where the audio is still usable: a truncated data chunk keeps
//! the samples before the cut, NaN/infinite samples become silence. Files that are not WAV, empty files and
//! unsupported encodings are clear errors.

use super::{check_rate, sanitize, DecodeReport, DecodedAudio};
use crate::error::AudioError;
use std::io::Read;
use std::path::Path;

/// Decodes a WAV file.
pub fn read_wav(path: &Path) -> Result<DecodedAudio, AudioError> {
    let file = std::fs::File::open(path).map_err(|source| AudioError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    read_wav_from(std::io::BufReader::new(file), path)
}

/// Decodes WAV data from a reader; `path` only names the input in errors.
pub fn read_wav_from<R: Read>(reader: R, path: &Path) -> Result<DecodedAudio, AudioError> {
    let invalid = |reason: String| AudioError::InvalidWav {
        path: path.to_path_buf(),
        reason,
    };
    let unsupported = |reason: String| AudioError::UnsupportedFormat {
        path: path.to_path_buf(),
        reason,
    };
    let mut reader = hound::WavReader::new(reader).map_err(|e| match e {
        hound::Error::Unsupported => {
            unsupported("an encoding hound cannot decode (compressed or 64-bit float?)".into())
        }
        other => invalid(other.to_string()),
    })?;
    let spec = reader.spec();
    if spec.channels == 0 {
        return Err(invalid("zero channels".into()));
    }
    check_rate(spec.sample_rate).map_err(|_| {
        unsupported(format!(
            "sample rate {} Hz (supported: {}..={} Hz)",
            spec.sample_rate,
            super::MIN_RATE,
            super::MAX_RATE
        ))
    })?;
    let declared = reader.len() as usize;
    let mut samples = Vec::with_capacity(declared.min(1 << 28));
    let mut truncated = false;
    match (spec.sample_format, spec.bits_per_sample) {
        (hound::SampleFormat::Float, 32) => {
            for s in reader.samples::<f32>() {
                match s {
                    Ok(v) => samples.push(v),
                    Err(e) => {
                        truncated = classify_read_error(e, &invalid)?;
                        break;
                    }
                }
            }
        }
        (hound::SampleFormat::Int, bits @ (8 | 16 | 24 | 32)) => {
            let scale = 1.0 / (1u64 << (bits - 1)) as f32;
            for s in reader.samples::<i32>() {
                match s {
                    Ok(v) => samples.push(v as f32 * scale),
                    Err(e) => {
                        truncated = classify_read_error(e, &invalid)?;
                        break;
                    }
                }
            }
        }
        (fmt, bits) => return Err(unsupported(format!("{fmt:?} with {bits} bits per sample"))),
    }
    // Keep whole frames only.
    let ch = spec.channels as usize;
    let whole = samples.len() / ch * ch;
    if whole != samples.len() {
        truncated = true;
        samples.truncate(whole);
    }
    if samples.is_empty() {
        return Err(AudioError::Empty {
            path: path.to_path_buf(),
        });
    }
    let (non_finite, clipped) = sanitize(&mut samples);
    Ok(DecodedAudio {
        sample_rate: spec.sample_rate,
        channels: spec.channels,
        samples,
        report: DecodeReport {
            truncated,
            non_finite,
            clipped,
        },
    })
}

/// An I/O end-of-data error means truncation (keep what was read); anything else is invalid data.
fn classify_read_error(
    e: hound::Error,
    invalid: &dyn Fn(String) -> AudioError,
) -> Result<bool, AudioError> {
    match e {
        hound::Error::IoError(io) if io.kind() == std::io::ErrorKind::UnexpectedEof => Ok(true),
        hound::Error::UnfinishedSample => Ok(true),
        // hound reports a data chunk that ends early as an I/O error of kind Other.
        hound::Error::IoError(io) if io.to_string().contains("enough bytes") => Ok(true),
        other => Err(invalid(other.to_string())),
    }
}

/// Writes mono 16-bit PCM (used by tests and tools).
pub fn write_wav_i16(path: &Path, rate: u32, samples: &[f32]) -> Result<(), AudioError> {
    let spec = hound::WavSpec {
        channels: 1,
        sample_rate: rate,
        bits_per_sample: 16,
        sample_format: hound::SampleFormat::Int,
    };
    let io = |e: hound::Error| AudioError::InvalidWav {
        path: path.to_path_buf(),
        reason: e.to_string(),
    };
    let mut w = hound::WavWriter::create(path, spec).map_err(io)?;
    for &s in samples {
        w.write_sample((s.clamp(-1.0, 1.0) * 32767.0).round() as i16)
            .map_err(io)?;
    }
    w.finalize().map_err(io)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Cursor;

    fn wav_bytes(
        spec: hound::WavSpec,
        write: impl Fn(&mut hound::WavWriter<&mut Cursor<Vec<u8>>>),
    ) -> Vec<u8> {
        let mut cur = Cursor::new(Vec::new());
        {
            let mut w = hound::WavWriter::new(&mut cur, spec).unwrap();
            write(&mut w);
            w.finalize().unwrap();
        }
        cur.into_inner()
    }

    fn spec(ch: u16, rate: u32, bits: u16, fmt: hound::SampleFormat) -> hound::WavSpec {
        hound::WavSpec {
            channels: ch,
            sample_rate: rate,
            bits_per_sample: bits,
            sample_format: fmt,
        }
    }

    #[test]
    fn decodes_int_formats_with_full_scale() {
        for bits in [8u16, 16, 24, 32] {
            let full = (1i64 << (bits - 1)) - 1;
            let bytes = wav_bytes(spec(1, 16000, bits, hound::SampleFormat::Int), |w| {
                w.write_sample(full as i32).unwrap();
                w.write_sample(0i32).unwrap();
                w.write_sample(-(full as i32)).unwrap();
            });
            let a = read_wav_from(Cursor::new(bytes), Path::new("t.wav")).unwrap();
            assert_eq!(a.samples.len(), 3, "bits {bits}");
            assert!(
                (a.samples[0] - 1.0).abs() < 0.01,
                "bits {bits}: {}",
                a.samples[0]
            );
            assert!((a.samples[2] + 1.0).abs() < 0.01);
            assert!(a.report.is_clean());
        }
    }

    #[test]
    fn float_nan_is_repaired_and_reported() {
        let bytes = wav_bytes(spec(2, 8000, 32, hound::SampleFormat::Float), |w| {
            for v in [0.5f32, f32::NAN, 1.5, -0.25] {
                w.write_sample(v).unwrap();
            }
        });
        let a = read_wav_from(Cursor::new(bytes), Path::new("t.wav")).unwrap();
        assert_eq!(a.channels, 2);
        assert_eq!(a.samples, vec![0.5, 0.0, 1.0, -0.25]);
        assert_eq!(a.report.non_finite, 1);
        assert_eq!(a.report.clipped, 1);
        assert_eq!(a.to_mono(), vec![0.25, 0.375]);
    }

    #[test]
    fn truncated_keeps_prefix() {
        let mut bytes = wav_bytes(spec(1, 16000, 16, hound::SampleFormat::Int), |w| {
            for i in 0..1000 {
                w.write_sample((i % 100) as i16).unwrap();
            }
        });
        bytes.truncate(bytes.len() - 601); // cut mid-sample
        let a = read_wav_from(Cursor::new(bytes), Path::new("t.wav")).unwrap();
        assert!(a.report.truncated);
        assert_eq!(a.samples.len(), 699);
    }

    #[test]
    fn garbage_and_empty_are_errors() {
        let e = read_wav_from(
            Cursor::new(b"not a wav file at all".to_vec()),
            Path::new("g.wav"),
        )
        .unwrap_err();
        assert!(matches!(e, AudioError::InvalidWav { .. }), "{e}");
        let e = read_wav_from(Cursor::new(Vec::new()), Path::new("z.wav")).unwrap_err();
        assert!(matches!(e, AudioError::InvalidWav { .. }), "{e}");
        let bytes = wav_bytes(spec(1, 16000, 16, hound::SampleFormat::Int), |_| {});
        let e = read_wav_from(Cursor::new(bytes), Path::new("e.wav")).unwrap_err();
        assert!(matches!(e, AudioError::Empty { .. }), "{e}");
    }

    #[test]
    fn absurd_rate_is_unsupported() {
        let bytes = wav_bytes(spec(1, 1_000_000, 16, hound::SampleFormat::Int), |w| {
            w.write_sample(1i16).unwrap();
        });
        let e = read_wav_from(Cursor::new(bytes), Path::new("r.wav")).unwrap_err();
        assert!(matches!(e, AudioError::UnsupportedFormat { .. }), "{e}");
    }
}
