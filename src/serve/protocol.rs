//! The `/v1/stream` wire protocol: the client's text messages (`start`, `end`), its binary PCM, and the
//! server's messages (`header`, `frame`, `done`, `error`) with the close codes each failure ends with.
//!
//! ```text
//! client: {"type":"start","sample_rate":16000,"channels":1,"format":"s16le",
//!          "profile":"default","lookahead_ms":40,"frames":"json"}      (all but type/sample_rate optional)
//! client: <binary PCM, interleaved, little-endian> ...
//! client: {"type":"end"}
//! server: {"type":"header", <the JSONL header's fields>, "session":..., "sample_rate":..., ...}
//! server: {"type":"frame","frame":0,"time":0.0,"blendshapes":[52],"head":{"pitch","yaw","roll"},"latency_ms":..}
//! server: {"type":"done","frames":N,"frames_sent":..,"frames_dropped":..,...}   then close 1000
//! server: {"type":"error","message":"..."}                                       then close with a code below
//! ```
//!
//! With `"frames":"f32"` each frame is a binary message instead: [`F32_FRAME_BYTES`] bytes, all
//! little-endian: the frame index as u32, then f32 time (s), the 52 weights, pitch, yaw, roll (degrees) and
//! latency (ms).

use crate::arkit;
use crate::audio::raw::RawFormat;
use crate::frame::{HeadPose, FPS};
use tungstenite::protocol::frame::coding::CloseCode;

/// Sample rates a client may stream (Hz); the pipeline resamples to 16 kHz.
pub const RATES: std::ops::RangeInclusive<u32> = 8_000..=48_000;
/// Channel counts a client may stream (downmixed to mono).
pub const MAX_CHANNELS: u16 = 2;
/// Lookaheads a client may ask for, ms (multiples of 20, as `stream.lookahead_ms`).
pub const MAX_LOOKAHEAD_MS: u32 = 200;
/// Longest profile name a client may send.
pub const MAX_PROFILE_NAME: usize = 64;
/// Bytes of one `"frames":"f32"` binary frame: u32 index + (time, 52 weights, 3 angles, latency) as f32.
pub const F32_FRAME_BYTES: usize = 4 + 4 * (1 + arkit::COUNT + 3 + 1);

/// How the server sends frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum FrameEncoding {
    #[default]
    Json,
    F32,
}

/// A client's text message, as parsed (unknown fields refused).
#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
#[serde(tag = "type", rename_all = "lowercase", deny_unknown_fields)]
pub enum ClientMessage {
    Start(StartRequest),
    End {},
}

/// The `start` message's fields.
#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StartRequest {
    pub sample_rate: u32,
    #[serde(default = "one")]
    pub channels: u16,
    #[serde(default = "s16le")]
    pub format: String,
    pub profile: Option<String>,
    pub lookahead_ms: Option<u32>,
    #[serde(default)]
    pub frames: FrameEncoding,
}

fn one() -> u16 {
    1
}

fn s16le() -> String {
    "s16le".into()
}

/// A validated `start`.
#[derive(Debug, Clone, PartialEq)]
pub struct Start {
    pub sample_rate: u32,
    pub channels: u16,
    pub format: RawFormat,
    /// A name from the server's profile catalog (checked there), or None for the server's default.
    pub profile: Option<String>,
    pub lookahead_ms: Option<u32>,
    pub frames: FrameEncoding,
}

/// Why a session ends abnormally: the message sent in the `error` message and the close code.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ProtocolError {
    /// Not valid JSON, or not a message this protocol has (1007: inconsistent data).
    #[error("cannot read the message: {0}")]
    BadJson(String),
    /// A message out of order: binary before `start`, a second `start`, anything after `end` (1002).
    #[error("{0}")]
    Order(String),
    /// A `start` the server cannot serve: rate, channels, format, lookahead (1003: unsupported data).
    #[error("{0}")]
    Unsupported(String),
    /// A profile name the server does not have (1008: policy).
    #[error("unknown profile {0:?} (GET /v1/profiles lists the names this server has)")]
    UnknownProfile(String),
    /// A message beyond the size limit (1009).
    #[error("message larger than {limit} bytes")]
    TooBig { limit: usize },
    /// A PCM message that does not hold whole samples of every channel (1007).
    #[error("binary message of {bytes} bytes is not a whole number of {frame}-byte sample frames")]
    PartialSample { bytes: usize, frame: usize },
    /// Nothing from the client for too long (1008).
    #[error("no message for {0} s")]
    Idle(u64),
    /// The session's audio reached the length limit (1008).
    #[error("session longer than {0} s of audio")]
    TooLong(u64),
    /// The server is at capacity (1013: try again later).
    #[error("server at capacity ({0} sessions); try again later")]
    Capacity(usize),
    /// The server is shutting down (1013 before start; 1001 for a running session cut at the drain limit).
    #[error("server is draining; try another replica")]
    Draining,
    /// The server cut a running session at the end of its drain time (1001: going away).
    #[error("server shutting down")]
    Shutdown,
    /// The session's inference failed (1011).
    #[error("internal error: {0}")]
    Internal(String),
}

impl ProtocolError {
    /// The WebSocket close code this error ends the session with.
    pub fn close_code(&self) -> CloseCode {
        match self {
            ProtocolError::BadJson(_) | ProtocolError::PartialSample { .. } => CloseCode::Invalid,
            ProtocolError::Order(_) => CloseCode::Protocol,
            ProtocolError::Unsupported(_) => CloseCode::Unsupported,
            ProtocolError::UnknownProfile(_)
            | ProtocolError::Idle(_)
            | ProtocolError::TooLong(_) => CloseCode::Policy,
            ProtocolError::TooBig { .. } => CloseCode::Size,
            ProtocolError::Capacity(_) | ProtocolError::Draining => CloseCode::Again,
            ProtocolError::Shutdown => CloseCode::Away,
            ProtocolError::Internal(_) => CloseCode::Error,
        }
    }

    /// The label of this error in `/metrics` (`adamesh_serve_session_errors_total{reason=...}`).
    pub fn reason(&self) -> &'static str {
        match self {
            ProtocolError::BadJson(_) => "bad_json",
            ProtocolError::Order(_) => "order",
            ProtocolError::Unsupported(_) => "unsupported",
            ProtocolError::UnknownProfile(_) => "unknown_profile",
            ProtocolError::TooBig { .. } => "too_big",
            ProtocolError::PartialSample { .. } => "partial_sample",
            ProtocolError::Idle(_) => "idle",
            ProtocolError::TooLong(_) => "too_long",
            ProtocolError::Capacity(_) => "capacity",
            ProtocolError::Draining => "draining",
            ProtocolError::Shutdown => "shutdown",
            ProtocolError::Internal(_) => "internal",
        }
    }
}

/// Parses a client text message.
pub fn parse_client(text: &str) -> Result<ClientMessage, ProtocolError> {
    serde_json::from_str(text).map_err(|e| ProtocolError::BadJson(e.to_string()))
}

impl StartRequest {
    /// Checks the fields a server can check without its catalog (the profile name's spelling, not its
    /// existence).
    pub fn validate(self) -> Result<Start, ProtocolError> {
        if !RATES.contains(&self.sample_rate) {
            return Err(ProtocolError::Unsupported(format!(
                "sample_rate {} Hz is not supported (use {}..={} Hz; 16000 needs no resampling)",
                self.sample_rate,
                RATES.start(),
                RATES.end()
            )));
        }
        if !(1..=MAX_CHANNELS).contains(&self.channels) {
            return Err(ProtocolError::Unsupported(format!(
                "channels {} is not supported (use 1 or 2)",
                self.channels
            )));
        }
        let format = match self.format.as_str() {
            "s16le" => RawFormat::S16le,
            "f32le" => RawFormat::F32le,
            other => {
                return Err(ProtocolError::Unsupported(format!(
                    "format {other:?} is not supported (use \"s16le\" or \"f32le\")"
                )))
            }
        };
        if let Some(l) = self.lookahead_ms {
            if !l.is_multiple_of(20) || l > MAX_LOOKAHEAD_MS {
                return Err(ProtocolError::Unsupported(format!(
                    "lookahead_ms {l} is not supported (a multiple of 20 up to {MAX_LOOKAHEAD_MS})"
                )));
            }
        }
        if let Some(p) = &self.profile {
            if !valid_profile_name(p) {
                return Err(ProtocolError::UnknownProfile(p.clone()));
            }
        }
        Ok(Start {
            sample_rate: self.sample_rate,
            channels: self.channels,
            format,
            profile: self.profile,
            lookahead_ms: self.lookahead_ms,
            frames: self.frames,
        })
    }
}

/// A profile name as the catalog holds them: 1..=64 of ASCII letters, digits, `-`, `_` (never a path).
pub fn valid_profile_name(name: &str) -> bool {
    (1..=MAX_PROFILE_NAME).contains(&name.len())
        && name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_')
}

/// Decodes a binary PCM message to mono f32 (appended to `out`): interleaved `channels`, `format`.
pub fn decode_pcm(
    bytes: &[u8],
    format: RawFormat,
    channels: u16,
    out: &mut Vec<f32>,
) -> Result<(), ProtocolError> {
    let width = format.bytes_per_sample();
    let frame = width * channels as usize;
    if !bytes.len().is_multiple_of(frame) {
        return Err(ProtocolError::PartialSample {
            bytes: bytes.len(),
            frame,
        });
    }
    let decode = |s: &[u8]| -> f32 {
        match format {
            RawFormat::S16le => i16::from_le_bytes([s[0], s[1]]) as f32 / 32768.0,
            RawFormat::F32le => f32::from_le_bytes([s[0], s[1], s[2], s[3]]),
        }
    };
    out.reserve(bytes.len() / frame);
    for f in bytes.chunks_exact(frame) {
        let sum: f32 = f.chunks_exact(width).map(decode).sum();
        out.push(sum / channels as f32);
    }
    Ok(())
}

/// The server's `header` message: the JSONL header's fields ([`crate::sink::jsonl`]) and the session's.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Header {
    pub format: String,
    pub version: u32,
    pub fps: f64,
    pub blendshape_names: Vec<String>,
    pub head_units: String,
    /// The session's number on this server (also in its log lines).
    pub session: u64,
    pub sample_rate: u32,
    pub lookahead_ms: u32,
    /// The audio after a frame's time stamp (its start) that must arrive before it can be computed, ms
    /// ([`crate::pipeline::Pipeline::algorithmic_latency`]); a frame's `latency_ms`, counted from the end of
    /// its own 40 ms, is at least this minus 40 plus the compute time.
    pub algorithmic_latency_ms: f64,
    /// The profile applied (its name), or None for the neutral style.
    pub profile: Option<String>,
    pub frames: FrameEncoding,
}

impl Header {
    pub fn new(
        session: u64,
        start: &Start,
        lookahead_ms: u32,
        algorithmic_latency_ms: f64,
        profile: Option<String>,
    ) -> Header {
        Header {
            format: "adamesh-animation".into(),
            version: 1,
            fps: FPS,
            blendshape_names: arkit::NAMES.iter().map(|s| s.to_string()).collect(),
            head_units: "degrees".into(),
            session,
            sample_rate: start.sample_rate,
            lookahead_ms,
            algorithmic_latency_ms,
            profile,
            frames: start.frames,
        }
    }
}

/// One frame: the JSONL frame's fields.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FrameMsg {
    pub frame: u64,
    pub time: f64,
    pub blendshapes: Vec<f32>,
    pub head: HeadPose,
    /// From the arrival of the end of this frame's own audio to now (just before it is written), ms.
    pub latency_ms: Option<f64>,
}

/// The session's counts, sent after `end`.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Done {
    /// Frames the pipeline produced.
    pub frames: u64,
    /// Frames written to the connection.
    pub frames_sent: u64,
    /// Frames dropped because this client did not read fast enough (its queue was full).
    pub frames_dropped: u64,
    pub audio_samples: u64,
    pub audio_seconds: f64,
    /// Latency of the frames sent (see [`FrameMsg::latency_ms`]), ms; None without frames.
    pub latency_p50_ms: Option<f64>,
    pub latency_p99_ms: Option<f64>,
}

/// What the server sends as text.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(tag = "type", rename_all = "lowercase")]
pub enum ServerMessage {
    Header(Header),
    Frame(FrameMsg),
    Done(Done),
    Error { message: String },
}

impl ServerMessage {
    /// The message as JSON text (serialising these plain structs cannot fail; a failure would be reported
    /// as an `error` message body).
    pub fn to_text(&self) -> String {
        serde_json::to_string(self).unwrap_or_else(|e| {
            format!(r#"{{"type":"error","message":"cannot serialise a message: {e}"}}"#)
        })
    }
}

/// A frame as a `"frames":"f32"` binary message ([`F32_FRAME_BYTES`] bytes).
pub fn frame_f32(f: &FrameMsg) -> Vec<u8> {
    let mut out = Vec::with_capacity(F32_FRAME_BYTES);
    out.extend_from_slice(&(f.frame.min(u32::MAX as u64) as u32).to_le_bytes());
    out.extend_from_slice(&(f.time as f32).to_le_bytes());
    for w in &f.blendshapes {
        out.extend_from_slice(&w.to_le_bytes());
    }
    for a in [f.head.pitch, f.head.yaw, f.head.roll] {
        out.extend_from_slice(&a.to_le_bytes());
    }
    let lat = f.latency_ms.map_or(f32::NAN, |l| l as f32);
    out.extend_from_slice(&lat.to_le_bytes());
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn start_defaults_and_validation() {
        let m = parse_client(r#"{"type":"start","sample_rate":16000}"#).unwrap();
        let ClientMessage::Start(s) = m else {
            panic!("not a start")
        };
        let s = s.validate().unwrap();
        assert_eq!((s.channels, s.format), (1, RawFormat::S16le));
        assert_eq!(s.frames, FrameEncoding::Json);
        assert_eq!(
            parse_client(r#"{"type":"end"}"#).unwrap(),
            ClientMessage::End {}
        );
        for (text, code) in [
            (
                r#"{"type":"start","sample_rate":1000}"#,
                CloseCode::Unsupported,
            ),
            (
                r#"{"type":"start","sample_rate":16000,"format":"mp3"}"#,
                CloseCode::Unsupported,
            ),
            (
                r#"{"type":"start","sample_rate":16000,"channels":3}"#,
                CloseCode::Unsupported,
            ),
            (
                r#"{"type":"start","sample_rate":16000,"lookahead_ms":30}"#,
                CloseCode::Unsupported,
            ),
            (
                r#"{"type":"start","sample_rate":16000,"profile":"../../etc/passwd"}"#,
                CloseCode::Policy,
            ),
        ] {
            let ClientMessage::Start(s) = parse_client(text).unwrap() else {
                panic!()
            };
            assert_eq!(s.validate().unwrap_err().close_code(), code, "{text}");
        }
        for bad in [
            "not json",
            r#"{"type":"hello"}"#,
            r#"{"type":"start"}"#,
            r#"{"type":"start","sample_rate":16000,"extra":1}"#,
        ] {
            assert_eq!(
                parse_client(bad).unwrap_err().close_code(),
                CloseCode::Invalid,
                "{bad}"
            );
        }
    }

    #[test]
    fn pcm_decodes_and_partial_samples_are_refused() {
        let mut out = Vec::new();
        let bytes: Vec<u8> = [0i16, 16384, -32768, 32767]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        decode_pcm(&bytes, RawFormat::S16le, 1, &mut out).unwrap();
        assert_eq!(out, vec![0.0, 0.5, -1.0, 32767.0 / 32768.0]);
        out.clear();
        decode_pcm(&bytes, RawFormat::S16le, 2, &mut out).unwrap();
        assert_eq!(out, vec![0.25, (-1.0 + 32767.0 / 32768.0) / 2.0]);
        let f: Vec<u8> = [0.25f32, -0.5]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        out.clear();
        decode_pcm(&f, RawFormat::F32le, 1, &mut out).unwrap();
        assert_eq!(out, vec![0.25, -0.5]);
        let e = decode_pcm(&bytes[..3], RawFormat::S16le, 1, &mut out).unwrap_err();
        assert_eq!(e.close_code(), CloseCode::Invalid);
    }

    #[test]
    fn profile_names_are_never_paths() {
        assert!(valid_profile_name("default"));
        assert!(valid_profile_name("anna_2-b"));
        for bad in ["", "a/b", "..", "a.profile", "/etc", &"x".repeat(65)] {
            assert!(!valid_profile_name(bad), "{bad}");
        }
    }

    #[test]
    fn server_messages_carry_their_type_and_f32_frames_their_size() {
        let f = FrameMsg {
            frame: 3,
            time: 0.12,
            blendshapes: vec![0.5; arkit::COUNT],
            head: HeadPose::default(),
            latency_ms: Some(12.0),
        };
        let v: serde_json::Value =
            serde_json::from_str(&ServerMessage::Frame(f.clone()).to_text()).unwrap();
        assert_eq!(v["type"], "frame");
        assert_eq!(v["frame"], 3);
        assert_eq!(v["blendshapes"].as_array().unwrap().len(), arkit::COUNT);
        let b = frame_f32(&f);
        assert_eq!(b.len(), F32_FRAME_BYTES);
        assert_eq!(u32::from_le_bytes([b[0], b[1], b[2], b[3]]), 3);
        let e = ServerMessage::Error {
            message: "x".into(),
        };
        assert_eq!(e.to_text(), r#"{"type":"error","message":"x"}"#);
    }
}
