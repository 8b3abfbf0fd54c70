//! `adamesh live --vmc`: played-out frames arrive as VMC bundles (OSC over UDP) at the given address.

mod common;

use common::*;
use std::net::UdpSocket;

#[test]
fn live_sends_vmc_bundles() {
    let rx = UdpSocket::bind("127.0.0.1:0").unwrap();
    rx.set_read_timeout(Some(std::time::Duration::from_secs(20)))
        .unwrap();
    let port = rx.local_addr().unwrap().port();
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
        .args(["--vmc", &format!("127.0.0.1:{port}"), "-o"])
        .arg(dir.path().join("o.jsonl"))
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut buf = [0u8; 65536];
    let mut bundles = 0;
    while bundles < 10 {
        let n = rx.recv(&mut buf).expect("no VMC packet within 20 s");
        let msgs = adamesh::sink::osc::decode_bundle(&buf[..n]).expect("an OSC bundle");
        assert!(msgs
            .iter()
            .any(|(a, v)| a == "/VMC/Ext/Blend/Val" && v[0] == "JawOpen"));
        assert!(msgs
            .iter()
            .any(|(a, v)| a == "/VMC/Ext/Bone/Pos" && v[0] == "Head"));
        bundles += 1;
    }
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}
