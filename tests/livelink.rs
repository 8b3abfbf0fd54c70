//! Live Link Face UDP output checked with decoders we did not write (tests/interop/livelink_check.py: one
//! following Unreal's receiver source, and PyLiveLinkFace), on packets our sender really sent over a local
//! UDP socket: the header, the frame time and rate, and all 61 values by Unreal's names.

mod common;
#[path = "interop/run.rs"]
mod interop;

use adamesh::arkit;
use adamesh::frame::{FaceState, HeadPose, OutputFrame};
use adamesh::sink::livelink::{LiveLinkFaceSink, UNREAL_ORDER};
use adamesh::sink::FrameSink;
use common::*;
use interop::receiver;
use serde_json::json;

/// What Unreal should read for a frame: every weight under its Unreal name, the head angles in degrees / 180.
fn expected(f: &OutputFrame) -> serde_json::Value {
    let mut values = serde_json::Map::new();
    for name in UNREAL_ORDER {
        let i = arkit::index_of(name).unwrap();
        values.insert(name.into(), json!(f.face.weights[i]));
    }
    let h = f.face.head;
    values.insert("HeadYaw".into(), json!(h.yaw / 180.0));
    values.insert("HeadPitch".into(), json!(h.pitch / 180.0));
    values.insert("HeadRoll".into(), json!(h.roll / 180.0));
    json!({"index": f.index, "values": values})
}

#[test]
fn unreal_and_pylivelinkface_decode_every_value() {
    let (rx, addr) = receiver();
    let dir = tempfile::tempdir().unwrap();
    let mut sink = LiveLinkFaceSink::connect(&addr, "Test Face", 30.0).unwrap();
    let mut buf = [0u8; 4096];
    let mut packets = Vec::new();
    let mut frames = Vec::new();
    for k in 0..6u64 {
        let mut face = FaceState::NEUTRAL;
        for (i, w) in face.weights.iter_mut().enumerate() {
            *w = ((i as u64 * 7 + k * 3) % 20) as f32 / 19.0;
        }
        face.head = HeadPose {
            pitch: -10.0 + k as f32 * 3.0,
            yaw: 35.0 - k as f32 * 12.0,
            roll: k as f32 * 4.5 - 9.0,
        };
        let f = OutputFrame {
            index: 1000 + k,
            time: (1000 + k) as f64 / 30.0,
            face,
            latency: None,
        };
        sink.write(&f).unwrap();
        let n = rx.recv(&mut buf).expect("a packet");
        packets.push(interop::hex(&buf[..n]));
        frames.push(expected(&f));
    }
    sink.finish().unwrap();
    interop::check(
        "livelink_check.py",
        &json!({"packets": packets, "expect": {"subject": "Test Face", "fps": [30, 1], "frames": frames}}),
        dir.path(),
    );
}

#[test]
fn live_sends_livelink_face_packets_unreal_reads() {
    let (rx, addr) = receiver();
    let dir = tempfile::tempdir().unwrap();
    let wav = dir.path().join("a.wav");
    let (mono, rate) = demo_mono();
    let spec = hound::WavSpec {
        channels: 1,
        sample_rate: rate,
        bits_per_sample: 16,
        sample_format: hound::SampleFormat::Int,
    };
    write_wav(&wav, spec, &mono[..rate as usize * 2]);
    let jsonl = dir.path().join("o.jsonl");
    let child = std::process::Command::new(env!("CARGO_BIN_EXE_adamesh"))
        .args([
            "--models",
            fixture_models().to_str().unwrap(),
            "live",
            "--headless",
            "--wav",
        ])
        .arg(&wav)
        .args(["--livelink", &addr, "--livelink-subject", "Narrator", "-o"])
        .arg(&jsonl)
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut buf = [0u8; 4096];
    let mut received = Vec::new();
    while received.len() < 10 {
        let n = rx
            .recv(&mut buf)
            .expect("no Live Link Face packet within 20 s");
        received.push(buf[..n].to_vec());
    }
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // The same run's JSONL output holds the frames the packets carry (matched by frame index).
    let (fps, written) = adamesh::sink::jsonl::read_jsonl(&jsonl).unwrap();
    assert_eq!(fps, 25.0);
    let at = 1 + 4 + 36 + 4 + "Narrator".len();
    let frames: Vec<_> = received
        .iter()
        .map(|p| {
            let index = i32::from_be_bytes(p[at..at + 4].try_into().unwrap());
            let f = written
                .iter()
                .find(|f| f.index == index as u64)
                .unwrap_or_else(|| panic!("frame {index} is not in the JSONL output"));
            expected(f)
        })
        .collect();
    let packets: Vec<_> = received.iter().map(|p| interop::hex(p)).collect();
    interop::check(
        "livelink_check.py",
        &json!({"packets": packets, "expect": {"subject": "Narrator", "fps": [25, 1], "frames": frames}}),
        dir.path(),
    );
}
