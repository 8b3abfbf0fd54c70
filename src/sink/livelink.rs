//! Live Link Face sender: every frame as one UDP packet in the layout the Live Link Face iPhone app sends and
//! Unreal's Live Link "Apple ARKit Face" source (`FAppleARKitLiveLinkRemoteListener`) reads, on port 11111 by
//! default. From Unreal Engine's Engine/Plugins/Runtime/AR/AppleAR/AppleARKitFaceSupport/Source/
//! AppleARKitFaceSupport/Private/AppleARKitLiveLinkSource.cpp (`BLEND_SHAPE_PACKET_VER` 6,
//! `FAppleARKitLiveLinkRemotePublisher::PublishBlendShapes` and the listener's `Tick`), serialized with
//! `FNboSerializeToBuffer`, i.e. network byte order (big-endian):
//!
//! | field | bytes |
//! |---|---|
//! | packet version, `uint8` 6 | 1 |
//! | device id (`FName` as `FString`: `int32` byte length, then the UTF-8 bytes, no terminator) | 4 + 36 |
//! | subject name, the same way | 4 + n |
//! | `FQualifiedFrameTime`: frame number `int32`, subframe `float`, rate numerator and denominator `int32` | 16 |
//! | value count, `uint8` 61 (`EARFaceBlendShape::MAX`) | 1 |
//! | 61 `float`s in `EARFaceBlendShape` order: the 52 ARKit weights ([`UNREAL_ORDER`]), then HeadYaw, HeadPitch, HeadRoll, LeftEyeYaw, LeftEyePitch, LeftEyeRoll, RightEyeYaw, RightEyePitch, RightEyeRoll | 244 |
//!
//! Units: weights in [0, 1]; rotations are the angle in degrees divided by 180, in [-1, 1], as Unreal's
//! ARKit face code makes them (AppleARKitFaceSupport/Private/AppleARKitFaceMeshConversion.h,
//! `ToBlendShapeMap`: "Map the -180..180 range to -1..1", `TrackedRot.Yaw / 180.f`). The head angles keep the
//! signs of this project's head pose, which reads LiveLink Face recordings' HeadYaw/HeadPitch/HeadRoll as
//! its own yaw/pitch/roll (`track`); the eyes are sent at 0 (the model predicts no gaze).
//!
//! The frame time is the output frame index at the output rate (subframe 0). The device id is a UUID derived
//! from the subject name, so the same subject keeps one device in Unreal's Live Link panel across runs.
//! UDP is fire-and-forget as for VMC: send failures are counted and never stop the run.

use super::FrameSink;
use crate::arkit;
use crate::error::SinkError;
use crate::frame::OutputFrame;
use std::net::{SocketAddr, UdpSocket};

pub const DEFAULT_PORT: u16 = 11111;
/// `BLEND_SHAPE_PACKET_VER`.
pub const PACKET_VERSION: u8 = 6;
/// `EARFaceBlendShape::MAX`: 52 weights and 9 angles.
pub const VALUE_COUNT: u8 = 61;
/// The longest subject name, in UTF-8 bytes (Unreal's receive buffer holds 256 characters per name).
pub const MAX_SUBJECT_BYTES: usize = 255;
pub const DEFAULT_SUBJECT: &str = "AdaMesh";

/// The 52 weights in Unreal's `EARFaceBlendShape` order (ARKitTypes / ARTrackable.h), which differs from this
/// project's ARKit order (`arkit::NAMES`) for jaw and mouth left/right.
pub const UNREAL_ORDER: [&str; arkit::COUNT] = [
    "EyeBlinkLeft",
    "EyeLookDownLeft",
    "EyeLookInLeft",
    "EyeLookOutLeft",
    "EyeLookUpLeft",
    "EyeSquintLeft",
    "EyeWideLeft",
    "EyeBlinkRight",
    "EyeLookDownRight",
    "EyeLookInRight",
    "EyeLookOutRight",
    "EyeLookUpRight",
    "EyeSquintRight",
    "EyeWideRight",
    "JawForward",
    "JawLeft",
    "JawRight",
    "JawOpen",
    "MouthClose",
    "MouthFunnel",
    "MouthPucker",
    "MouthLeft",
    "MouthRight",
    "MouthSmileLeft",
    "MouthSmileRight",
    "MouthFrownLeft",
    "MouthFrownRight",
    "MouthDimpleLeft",
    "MouthDimpleRight",
    "MouthStretchLeft",
    "MouthStretchRight",
    "MouthRollLower",
    "MouthRollUpper",
    "MouthShrugLower",
    "MouthShrugUpper",
    "MouthPressLeft",
    "MouthPressRight",
    "MouthLowerDownLeft",
    "MouthLowerDownRight",
    "MouthUpperUpLeft",
    "MouthUpperUpRight",
    "BrowDownLeft",
    "BrowDownRight",
    "BrowInnerUp",
    "BrowOuterUpLeft",
    "BrowOuterUpRight",
    "CheekPuff",
    "CheekSquintLeft",
    "CheekSquintRight",
    "NoseSneerLeft",
    "NoseSneerRight",
    "TongueOut",
];

/// A stable device id for a subject: a UUID (RFC 9562 version 8, "custom") made of the first 16 bytes of
/// SHA-256("adamesh-livelink:" + subject), 36 characters.
pub fn device_id(subject: &str) -> String {
    use sha2::{Digest, Sha256};
    let h = Sha256::digest(format!("adamesh-livelink:{subject}").as_bytes());
    let mut b = [0u8; 16];
    b.copy_from_slice(&h[..16]);
    b[6] = (b[6] & 0x0f) | 0x80;
    b[8] = (b[8] & 0x3f) | 0x80;
    let hex: String = b.iter().map(|x| format!("{x:02x}")).collect();
    format!(
        "{}-{}-{}-{}-{}",
        &hex[..8],
        &hex[8..12],
        &hex[12..16],
        &hex[16..20],
        &hex[20..]
    )
}

/// An output rate as Unreal's `FFrameRate` (numerator, denominator): whole rates as n/1, others (29.97) in
/// thousandths, reduced.
pub fn frame_rate(fps: f64) -> (i32, i32) {
    let r = fps.round();
    if (fps - r).abs() < 1e-9 && r >= 1.0 {
        return (r.min(f64::from(i32::MAX)) as i32, 1);
    }
    let num = (fps * 1000.0).round().clamp(1.0, 1e9) as i64;
    let den = 1000i64;
    let g = gcd(num, den);
    ((num / g) as i32, (den / g) as i32)
}

fn gcd(a: i64, b: i64) -> i64 {
    if b == 0 {
        a.max(1)
    } else {
        gcd(b, a % b)
    }
}

fn put_string(buf: &mut Vec<u8>, s: &str) {
    buf.extend_from_slice(&(s.len() as i32).to_be_bytes());
    buf.extend_from_slice(s.as_bytes());
}

pub struct LiveLinkFaceSink {
    socket: UdpSocket,
    target: SocketAddr,
    packet: Vec<u8>,
    /// The packet up to the frame time (version, device id, subject): the same for every frame.
    header_len: usize,
    rate: (i32, i32),
    /// `order[k]`: this project's index of Unreal's k-th weight.
    order: [usize; arkit::COUNT],
    pub sent: u64,
    pub send_errors: u64,
}

impl LiveLinkFaceSink {
    /// `target`: "host:port" (port 11111 when only a host is given); `fps`: the output frame rate.
    pub fn connect(target: &str, subject: &str, fps: f64) -> Result<LiveLinkFaceSink, SinkError> {
        let (socket, target) = super::udp_to(target, DEFAULT_PORT, "livelink")?;
        if subject.is_empty() || subject.len() > MAX_SUBJECT_BYTES {
            return Err(SinkError::Io {
                path: format!("livelink://{target}").into(),
                source: std::io::Error::new(
                    std::io::ErrorKind::InvalidInput,
                    format!(
                        "the subject name must be 1 to {MAX_SUBJECT_BYTES} bytes, not {}",
                        subject.len()
                    ),
                ),
            });
        }
        let mut order = [0usize; arkit::COUNT];
        for (o, name) in order.iter_mut().zip(UNREAL_ORDER) {
            *o = arkit::index_of(name).ok_or_else(|| SinkError::Io {
                path: format!("livelink://{target}").into(),
                source: std::io::Error::other(format!("no ARKit weight named {name}")),
            })?;
        }
        let mut packet = Vec::with_capacity(512);
        packet.push(PACKET_VERSION);
        put_string(&mut packet, &device_id(subject));
        put_string(&mut packet, subject);
        let header_len = packet.len();
        Ok(LiveLinkFaceSink {
            socket,
            target,
            packet,
            header_len,
            rate: frame_rate(fps),
            order,
            sent: 0,
            send_errors: 0,
        })
    }

    /// The packet for one frame (also used by tests).
    pub fn encode(&mut self, f: &OutputFrame) -> &[u8] {
        let p = &mut self.packet;
        p.truncate(self.header_len);
        let frame = (f.index % (i32::MAX as u64 + 1)) as i32;
        p.extend_from_slice(&frame.to_be_bytes());
        p.extend_from_slice(&0f32.to_be_bytes());
        p.extend_from_slice(&self.rate.0.to_be_bytes());
        p.extend_from_slice(&self.rate.1.to_be_bytes());
        p.push(VALUE_COUNT);
        for &i in &self.order {
            p.extend_from_slice(&f.face.weights[i].to_be_bytes());
        }
        let h = f.face.head;
        for a in [h.yaw, h.pitch, h.roll] {
            p.extend_from_slice(&(a / 180.0).clamp(-1.0, 1.0).to_be_bytes());
        }
        for _ in 0..6 {
            p.extend_from_slice(&0f32.to_be_bytes());
        }
        &self.packet
    }
}

impl FrameSink for LiveLinkFaceSink {
    fn write(&mut self, f: &OutputFrame) -> Result<(), SinkError> {
        self.encode(f);
        match self.socket.send_to(&self.packet, self.target) {
            Ok(_) => self.sent += 1,
            Err(_) => self.send_errors += 1,
        }
        Ok(())
    }

    fn finish(&mut self) -> Result<(), SinkError> {
        if self.send_errors > 0 {
            log::warn!(
                "Live Link Face sink {}: {} of {} frames could not be sent",
                self.target,
                self.send_errors,
                self.sent + self.send_errors
            );
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::{FaceState, HeadPose};

    fn be_f32(b: &[u8], at: usize) -> f32 {
        f32::from_be_bytes(b[at..at + 4].try_into().unwrap())
    }

    #[test]
    fn a_packet_has_the_unreal_layout() {
        let rx = UdpSocket::bind("127.0.0.1:0").unwrap();
        rx.set_read_timeout(Some(std::time::Duration::from_secs(2)))
            .unwrap();
        let mut sink =
            LiveLinkFaceSink::connect(&rx.local_addr().unwrap().to_string(), "Face", 25.0).unwrap();
        let mut face = FaceState::NEUTRAL;
        face.weights[arkit::index_of("jawLeft").unwrap()] = 0.25;
        face.weights[arkit::index_of("mouthRight").unwrap()] = 0.5;
        face.head = HeadPose {
            pitch: -9.0,
            yaw: 45.0,
            roll: 18.0,
        };
        sink.write(&OutputFrame {
            index: 77,
            time: 3.08,
            face,
            latency: None,
        })
        .unwrap();
        let mut buf = [0u8; 2048];
        let n = rx.recv(&mut buf).unwrap();
        let b = &buf[..n];
        assert_eq!(n, 1 + 4 + 36 + 4 + 4 + 16 + 1 + 61 * 4);
        assert_eq!(b[0], 6);
        assert_eq!(&b[1..5], &36i32.to_be_bytes());
        assert_eq!(std::str::from_utf8(&b[5..41]).unwrap(), device_id("Face"));
        assert_eq!(&b[41..45], &4i32.to_be_bytes());
        assert_eq!(&b[45..49], b"Face");
        assert_eq!(&b[49..53], &77i32.to_be_bytes());
        assert_eq!(be_f32(b, 53), 0.0);
        assert_eq!(&b[57..61], &25i32.to_be_bytes());
        assert_eq!(&b[61..65], &1i32.to_be_bytes());
        assert_eq!(b[65], 61);
        let v = |k: usize| be_f32(b, 66 + 4 * k);
        assert_eq!(v(15), 0.25, "JawLeft is Unreal's 16th value");
        assert_eq!(v(22), 0.5, "MouthRight is Unreal's 23rd value");
        assert_eq!(v(52), 0.25, "HeadYaw: 45 degrees / 180");
        assert_eq!(v(53), -0.05);
        assert_eq!(v(54), 0.1);
        assert!((55..61).all(|k| v(k) == 0.0));
    }

    #[test]
    fn ids_rates_and_names() {
        let id = device_id("AdaMesh");
        assert_eq!(id.len(), 36);
        assert_eq!(id, device_id("AdaMesh"));
        assert_ne!(id, device_id("Other"));
        assert_eq!(&id[14..15], "8");
        assert_eq!(frame_rate(25.0), (25, 1));
        assert_eq!(frame_rate(60.0), (60, 1));
        assert_eq!(frame_rate(29.97), (2997, 100));
        assert_eq!(frame_rate(12.5), (25, 2));
        assert!(LiveLinkFaceSink::connect("127.0.0.1:9", "", 25.0).is_err());
        assert!(LiveLinkFaceSink::connect("127.0.0.1:9", &"x".repeat(256), 25.0).is_err());
        let mut seen = [false; arkit::COUNT];
        for n in UNREAL_ORDER {
            seen[arkit::index_of(n).unwrap()] = true;
        }
        assert!(seen.iter().all(|&s| s));
    }
}
