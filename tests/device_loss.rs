//! The microphone vanishes mid-stream and comes back: `adamesh live` neither crashes nor stalls; it holds and
//! decays the face while the device is gone, reopens it, and goes on.

mod common;

use common::vmic::VirtualMic;
use common::*;
use std::process::{Command, Stdio};
use std::time::Duration;

#[test]
fn live_survives_device_loss_and_reopens() {
    let mic = VirtualMic::start(&demo_wav());
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("live.jsonl");
    let report = dir.path().join("report.json");
    let child = Command::new(env!("CARGO_BIN_EXE_adamesh"))
        .args([
            "--models",
            fixture_models().to_str().unwrap(),
            "-v",
            "live",
            "--device",
            "wavmic",
        ])
        .args([
            "--rate",
            "16000",
            "--channels",
            "1",
            "--format",
            "i16",
            "--headless",
        ])
        .args([
            "-o",
            out.to_str().unwrap(),
            "--duration",
            "14",
            "--report",
            report.to_str().unwrap(),
        ])
        .envs(mic.env())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_secs(5));
    mic.stop();
    std::thread::sleep(Duration::from_secs(3));
    mic.restart();
    let o = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "live failed after device loss: {err}");
    assert!(err.contains("vanished"), "no device-loss message: {err}");
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    eprintln!("report: {r}");
    for l in err
        .lines()
        .filter(|l| l.contains("device") || l.contains("capturing") || l.contains("worker"))
    {
        eprintln!("log: {l}");
    }
    assert!(
        r["device_reopens"].as_u64().unwrap() >= 1,
        "device not reopened: {r}"
    );
    assert!(
        r["held"].as_u64().unwrap() > 10,
        "no frames held during the gap: {r}"
    );
    // Frames kept coming out at 25 fps through the gap: the output covers the run.
    let (_, frames) = adamesh::sink::jsonl::read_jsonl(&out).unwrap();
    let before = err
        .lines()
        .find_map(|l| l.split("frames continue at ").nth(1))
        .and_then(|n| n.trim().parse::<usize>().ok())
        .expect("the worker logs where frames continue");
    let shown_after_gap = frames
        .iter()
        .filter(|f| f.latency.is_some() && f.index as usize >= before)
        .count();
    assert!(
        shown_after_gap > 25,
        "too few live frames after the device came back: {shown_after_gap}"
    );
}
