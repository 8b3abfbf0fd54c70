//! WAV decoding (hound): 8/16/24/32-bit integer PCM and 32-bit float, any rate, any channel count.
//!
//! Damage is repaired and reported rather than fatal where the audio is still usable: a truncated data chunk keeps
//! the samples before the cut, NaN/infinite samples become silence. Files that are not WAV, empty files and
//! unsupported encodings are clear errors.

use super::{check_rate, sanitize, DecodeReport, DecodedAudio};
use crate::error::AudioError;
use std::io::Read;
use std::path::Path;

/// Longest audio [`read_wav`] decodes into memory (seconds); longer inputs are streamed ([`WavStream`]) or
/// refused. At 48 kHz stereo an hour is 1.4 GB of f32, beyond the runtime's memory budget.
pub const MAX_WHOLE_FILE_SECONDS: f64 = 3600.0;

/// Decodes a whole WAV file into memory (at most [`MAX_WHOLE_FILE_SECONDS`]).
pub fn read_wav(path: &Path) -> Result<DecodedAudio, AudioError> {
    read_wav_limited(path, MAX_WHOLE_FILE_SECONDS)
}

/// Decodes a whole WAV file of at most `max_seconds` (its header's length and its real length both count).
pub fn read_wav_limited(path: &Path, max_seconds: f64) -> Result<DecodedAudio, AudioError> {
    let mut stream = WavStream::open(path)?;
    stream.collect_all(max_seconds)
}

/// Decodes WAV data from a reader; `path` only names the input in errors.
pub fn read_wav_from<R: Read>(reader: R, path: &Path) -> Result<DecodedAudio, AudioError> {
    WavStream::from_reader(reader, path, None)?.collect_all(MAX_WHOLE_FILE_SECONDS)
}

/// A WAV file decoded block by block in constant memory (offline render of any length).
///
/// The header's sample count is untrusted: it only bounds what is read, never what is allocated, and a data
/// chunk that claims more bytes than the file holds is reported as truncated where it ends.
pub struct WavStream<R: Read = std::io::BufReader<std::fs::File>> {
    reader: hound::WavReader<R>,
    spec: hound::WavSpec,
    path: std::path::PathBuf,
    /// Frames the header declares, capped by what the file's length can hold.
    frames_bound: u64,
    /// Whether `frames_bound` is capped by a known file length (else it is only the header's claim).
    length_known: bool,
    report: DecodeReport,
    ended: bool,
    /// Interleaved samples decoded but not yet handed out (less than one frame, at a block end).
    partial: Vec<f32>,
}

impl WavStream {
    /// Opens a regular WAV file (a FIFO or device is refused).
    pub fn open(path: &Path) -> Result<WavStream, AudioError> {
        let (file, len) =
            crate::safe_io::open_regular(path, u64::MAX).map_err(|e| AudioError::InvalidWav {
                path: path.to_path_buf(),
                reason: crate::error::chain(&e),
            })?;
        WavStream::from_reader(std::io::BufReader::new(file), path, Some(len))
    }
}

impl<R: Read> WavStream<R> {
    /// Starts decoding `reader`; `file_len` (when known) caps the frames the header may claim.
    pub fn from_reader(reader: R, path: &Path, file_len: Option<u64>) -> Result<Self, AudioError> {
        let invalid = |reason: String| AudioError::InvalidWav {
            path: path.to_path_buf(),
            reason,
        };
        let unsupported = |reason: String| AudioError::UnsupportedFormat {
            path: path.to_path_buf(),
            reason,
        };
        let reader = hound::WavReader::new(reader).map_err(|e| match e {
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
        match (spec.sample_format, spec.bits_per_sample) {
            (hound::SampleFormat::Float, 32) | (hound::SampleFormat::Int, 8 | 16 | 24 | 32) => {}
            (fmt, bits) => return Err(unsupported(format!("{fmt:?} with {bits} bits per sample"))),
        }
        let declared = reader.duration() as u64;
        let bytes_per_frame = (spec.bits_per_sample as u64).div_ceil(8) * spec.channels as u64;
        let frames_bound = match file_len {
            Some(len) => declared.min(len / bytes_per_frame.max(1)),
            None => declared,
        };
        Ok(WavStream {
            reader,
            spec,
            path: path.to_path_buf(),
            frames_bound,
            length_known: file_len.is_some(),
            report: DecodeReport::default(),
            ended: false,
            partial: Vec::new(),
        })
    }

    pub fn sample_rate(&self) -> u32 {
        self.spec.sample_rate
    }

    pub fn channels(&self) -> u16 {
        self.spec.channels
    }

    /// Frames the file can hold at most (the header's count, capped by the file's length).
    pub fn frames_bound(&self) -> u64 {
        self.frames_bound
    }

    /// What was repaired so far.
    pub fn report(&self) -> DecodeReport {
        self.report
    }

    /// Appends up to `max_frames` whole frames of interleaved, repaired samples to `out`; returns how many
    /// frames were appended (0 at the end).
    pub fn read_interleaved(
        &mut self,
        max_frames: usize,
        out: &mut Vec<f32>,
    ) -> Result<usize, AudioError> {
        let ch = self.spec.channels as usize;
        let start = out.len();
        out.append(&mut self.partial);
        let want = max_frames.saturating_mul(ch);
        if !self.ended {
            let invalid = |reason: String| AudioError::InvalidWav {
                path: self.path.clone(),
                reason,
            };
            let missing = want.saturating_sub(out.len() - start);
            match (self.spec.sample_format, self.spec.bits_per_sample) {
                (hound::SampleFormat::Float, _) => {
                    for s in self.reader.samples::<f32>().take(missing) {
                        match s {
                            Ok(v) => out.push(v),
                            Err(e) => {
                                self.report.truncated |= classify_read_error(e, &invalid)?;
                                self.ended = true;
                                break;
                            }
                        }
                    }
                }
                (_, bits) => {
                    let scale = 1.0 / (1u64 << (bits - 1)) as f32;
                    for s in self.reader.samples::<i32>().take(missing) {
                        match s {
                            Ok(v) => out.push(v as f32 * scale),
                            Err(e) => {
                                self.report.truncated |= classify_read_error(e, &invalid)?;
                                self.ended = true;
                                break;
                            }
                        }
                    }
                }
            }
            if out.len() - start < want {
                self.ended = true;
            }
        }
        let got = out.len() - start;
        let whole = got / ch * ch;
        if whole != got {
            if self.ended {
                self.report.truncated = true;
                out.truncate(start + whole);
            } else {
                self.partial.extend_from_slice(&out[start + whole..]);
                out.truncate(start + whole);
            }
        }
        let (non_finite, clipped) = sanitize(&mut out[start..]);
        self.report.non_finite += non_finite;
        self.report.clipped += clipped;
        Ok(whole / ch)
    }

    /// Appends up to `max_frames` frames downmixed to mono to `out` (no copy for mono files beyond `out`);
    /// `scratch` holds the interleaved block. Returns the frames appended (0 at the end).
    pub fn read_mono(
        &mut self,
        max_frames: usize,
        scratch: &mut Vec<f32>,
        out: &mut Vec<f32>,
    ) -> Result<usize, AudioError> {
        if self.spec.channels == 1 {
            return self.read_interleaved(max_frames, out);
        }
        scratch.clear();
        let n = self.read_interleaved(max_frames, scratch)?;
        super::downmix_into(scratch, self.spec.channels as usize, out);
        Ok(n)
    }

    /// Decodes the rest into memory, refusing more than `max_seconds` before allocating for it.
    pub fn collect_all(&mut self, max_seconds: f64) -> Result<DecodedAudio, AudioError> {
        let rate = self.spec.sample_rate as f64;
        let max_frames = (max_seconds.max(0.0) * rate) as u64;
        let path = self.path.clone();
        let too_long = |frames: u64| AudioError::TooLong {
            path: path.clone(),
            seconds: frames as f64 / rate,
            limit_seconds: max_seconds,
        };
        if self.length_known && self.frames_bound > max_frames {
            return Err(too_long(self.frames_bound));
        }
        let ch = self.spec.channels as usize;
        // Without a known file length the header's count is only a claim: reserve at most 10 s for it.
        let reserve = if self.length_known {
            self.frames_bound
        } else {
            self.frames_bound.min(self.spec.sample_rate as u64 * 10)
        };
        let mut samples = Vec::with_capacity(reserve as usize * ch);
        let block = (self.spec.sample_rate as usize).max(1);
        let mut frames = 0u64;
        loop {
            let n = self.read_interleaved(block, &mut samples)?;
            if n == 0 {
                break;
            }
            frames += n as u64;
            if frames > max_frames {
                return Err(too_long(frames));
            }
        }
        if samples.is_empty() {
            return Err(AudioError::Empty {
                path: self.path.clone(),
            });
        }
        Ok(DecodedAudio {
            sample_rate: self.spec.sample_rate,
            channels: self.spec.channels,
            samples,
            report: self.report,
        })
    }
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

    #[test]
    fn a_header_claiming_hours_in_a_tiny_file_allocates_only_what_is_there() {
        let mut bytes = wav_bytes(spec(2, 48000, 16, hound::SampleFormat::Int), |w| {
            for i in 0..4800 {
                w.write_sample((i % 100) as i16).unwrap();
            }
        });
        // data chunk size -> 0xFFFF_FFF0 bytes (about 6 h at 48 kHz stereo 16-bit)
        let data = bytes.windows(4).position(|w| w == b"data").unwrap();
        bytes[data + 4..data + 8].copy_from_slice(&0xFFFF_FFF0u32.to_le_bytes());
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("liar.wav");
        std::fs::write(&p, &bytes).unwrap();
        let mut s = WavStream::open(&p).unwrap();
        assert!(
            s.frames_bound() <= bytes.len() as u64 / 4,
            "{}",
            s.frames_bound()
        );
        let a = s.collect_all(60.0).unwrap();
        assert_eq!(a.samples.len(), 4800);
        assert!(a.samples.capacity() <= bytes.len() / 2);
        assert!(a.report.truncated);
        // Through a reader of unknown length the header still bounds nothing it allocates.
        let a = read_wav_from(Cursor::new(bytes), Path::new("t.wav")).unwrap();
        assert_eq!(a.samples.len(), 4800);
    }

    #[test]
    fn too_long_for_memory_is_refused_before_decoding() {
        let bytes = wav_bytes(spec(1, 8000, 16, hound::SampleFormat::Int), |w| {
            for _ in 0..8000 * 3 {
                w.write_sample(0i16).unwrap();
            }
        });
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("long.wav");
        std::fs::write(&p, &bytes).unwrap();
        let e = read_wav_limited(&p, 2.0).unwrap_err();
        assert!(matches!(e, AudioError::TooLong { .. }), "{e}");
        assert!(read_wav_limited(&p, 3.0).is_ok());
    }

    #[test]
    fn streaming_mono_equals_whole_file_downmix() {
        let bytes = wav_bytes(spec(3, 16000, 32, hound::SampleFormat::Float), |w| {
            for i in 0..3 * 1001 {
                w.write_sample(((i * 7919) % 200) as f32 / 100.0 - 1.0)
                    .unwrap();
            }
        });
        let whole = read_wav_from(Cursor::new(bytes.clone()), Path::new("t.wav"))
            .unwrap()
            .to_mono();
        let mut s = WavStream::from_reader(Cursor::new(bytes), Path::new("t.wav"), None).unwrap();
        let (mut scratch, mut out) = (Vec::new(), Vec::new());
        while s.read_mono(97, &mut scratch, &mut out).unwrap() > 0 {}
        assert_eq!(out, whole);
    }

    #[cfg(unix)]
    #[test]
    fn fifos_and_devices_are_refused() {
        let e = WavStream::open(Path::new("/dev/zero")).err().unwrap();
        assert!(e.to_string().contains("character device"), "{e}");
    }
}
