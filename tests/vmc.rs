//! VMC output checked with an outside decoder: datagrams our sender really sent over a local UDP socket,
//! decoded and checked by python-osc (tests/interop/vmc_check.py): every datagram at most 1,400 bytes and an
//! OSC bundle, each frame `OK, T, bones, Blend/Val..., Apply` with Apply last, the names `--vmc-blendshapes`
//! asks for, the Head position, and per axis the Unity rotation that turns a VRM head the same way.

mod common;
#[path = "interop/run.rs"]
mod interop;

use adamesh::frame::{FaceState, HeadPose, OutputFrame};
use adamesh::sink::vmc::{BlendshapeNames, VmcOptions, VmcSink};
use adamesh::sink::FrameSink;
use common::*;
use interop::receiver;
use serde_json::json;

/// Sends one frame per pose through a sink with `options` and returns every datagram as received.
fn send_poses(options: VmcOptions, poses: &[(&str, f32)]) -> Vec<String> {
    let (rx, addr) = receiver();
    let mut sink = VmcSink::connect(&addr, options).unwrap();
    let mut grams = Vec::new();
    let mut buf = [0u8; 65536];
    for (i, &(axis, deg)) in poses.iter().enumerate() {
        let mut face = FaceState::NEUTRAL;
        face.weights[17] = 0.5; // jawOpen
        face.weights[0] = 0.8; // eyeBlinkLeft
        face.head = match axis {
            "yaw" => HeadPose {
                pitch: 0.0,
                yaw: deg,
                roll: 0.0,
            },
            "pitch" => HeadPose {
                pitch: deg,
                yaw: 0.0,
                roll: 0.0,
            },
            "roll" => HeadPose {
                pitch: 0.0,
                yaw: 0.0,
                roll: deg,
            },
            _ => HeadPose::default(),
        };
        let f = OutputFrame {
            index: i as u64,
            time: i as f64 * 0.04,
            face,
            latency: None,
        };
        let n = sink.encode(&f).count();
        sink.write(&f).unwrap();
        for _ in 0..n {
            let len = rx.recv(&mut buf).expect("a datagram");
            grams.push(interop::hex(&buf[..len]));
        }
    }
    sink.finish().unwrap();
    grams
}

const TURNS: [(&str, f32); 7] = [
    ("yaw", 30.0),
    ("pitch", 20.0),
    ("roll", 15.0),
    ("none", 0.0),
    ("yaw", -25.0),
    ("pitch", -12.0),
    ("roll", -20.0),
];

fn turns_json() -> serde_json::Value {
    json!(TURNS.iter().map(|(a, d)| json!([a, d])).collect::<Vec<_>>())
}

#[test]
fn python_osc_decodes_each_axis_as_the_unity_rotation_of_a_vrm_head() {
    let dir = tempfile::tempdir().unwrap();
    let grams = send_poses(VmcOptions::default(), &TURNS);
    let summary = interop::check(
        "vmc_check.py",
        &json!({
            "datagrams": grams,
            "expect": {"names": "arkit", "head_position": [0.0, 0.1, 0.0], "neck": false, "turns": turns_json()},
        }),
        dir.path(),
    );
    assert_eq!(summary["frames"], 7);
    // 52 perfect-sync weights do not fit one 1,400-byte datagram: the frame is split.
    assert!(summary["datagrams"].as_u64().unwrap() >= 14, "{summary}");
}

#[test]
fn python_osc_sees_the_neck_share_names_and_positions_asked_for() {
    let dir = tempfile::tempdir().unwrap();
    let cases = [
        (
            VmcOptions {
                blendshapes: BlendshapeNames::Both,
                neck_share: 0.4,
                head_position: Some([0.0, 0.08, 0.01]),
                ..VmcOptions::default()
            },
            json!({"names": "both", "head_position": [0.0, 0.08, 0.01], "neck": true}),
        ),
        (
            VmcOptions {
                blendshapes: BlendshapeNames::Vrm0,
                head_position: None,
                ..VmcOptions::default()
            },
            json!({"names": "vrm0", "head_position": null, "neck": false}),
        ),
        (
            VmcOptions {
                blendshapes: BlendshapeNames::Vrm1,
                ..VmcOptions::default()
            },
            json!({"names": "vrm1", "head_position": [0.0, 0.1, 0.0], "neck": false}),
        ),
    ];
    for (options, mut expect) in cases {
        expect["turns"] = turns_json();
        let grams = send_poses(options, &TURNS);
        interop::check(
            "vmc_check.py",
            &json!({"datagrams": grams, "expect": expect}),
            dir.path(),
        );
    }
}

#[test]
fn live_sends_vmc_that_python_osc_decodes() {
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
    let child = std::process::Command::new(env!("CARGO_BIN_EXE_adamesh"))
        .args([
            "--models",
            fixture_models().to_str().unwrap(),
            "live",
            "--headless",
            "--wav",
        ])
        .arg(&wav)
        .args([
            "--vmc",
            &addr,
            "--vmc-blendshapes",
            "vrm1",
            "--vmc-head-pos",
            "0,0.09,-0.01",
            "-o",
        ])
        .arg(dir.path().join("o.jsonl"))
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut buf = [0u8; 65536];
    let mut grams = Vec::new();
    let mut frames = 0;
    while frames < 10 {
        let n = rx.recv(&mut buf).expect("no VMC datagram within 20 s");
        let msgs = adamesh::sink::osc::decode_bundle(&buf[..n]).expect("an OSC bundle");
        frames += msgs
            .iter()
            .filter(|(a, _)| a == "/VMC/Ext/Blend/Apply")
            .count();
        grams.push(interop::hex(&buf[..n]));
    }
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let summary = interop::check(
        "vmc_check.py",
        &json!({
            "datagrams": grams,
            "expect": {"names": "vrm1", "head_position": [0.0, 0.09, -0.01], "neck": false},
        }),
        dir.path(),
    );
    assert_eq!(summary["frames"], 10);
}
