//! Live timing follows the audio clock through gaps (src/timeline.rs, the inference worker): a paced stdin stream
//! that pauses, or a microphone whose server stalls, makes the face hold and then ease to neutral during the
//! gap, and after it the frames are on time again within 0.5 s (a `gap_resyncs` count in the report).
//!
//! Before the timeline, frame time was counted from samples since the start, so every frame after a pause came
//! late for the rest of the run (248 of 264 frames after a 0.5 s pause), with exit status 0.

mod common;

use common::vmic::VirtualMic;
use common::*;
use std::io::Write;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const RATE: u32 = 16_000;

fn speech_like(n: usize, from: usize) -> Vec<i16> {
    (from..from + n)
        .map(|i| {
            let t = i as f32 / RATE as f32;
            let env = (0.5 + 0.5 * (std::f32::consts::TAU * 3.0 * t).sin()).powi(2);
            (0.3 * env * (std::f32::consts::TAU * 180.0 * t).sin() * 32767.0) as i16
        })
        .collect()
}

struct GapRun {
    report: serde_json::Value,
    frames: Vec<adamesh::frame::OutputFrame>,
}

/// Streams `before` s of audio to `adamesh live --stdin` at real-time pace, pauses `pause` s, then streams
/// `after` s more at pace (the samples after the pause are late by `pause`: a writer that stopped, as a network
/// peer or a stalled process does).
fn stdin_run(before: f64, pause: f64, after: f64) -> GapRun {
    let dir = tempfile::tempdir().unwrap();
    let (out, report) = (dir.path().join("live.jsonl"), dir.path().join("r.json"));
    let mut child = Command::new(env!("CARGO_BIN_EXE_adamesh"))
        .args(["--models", fixture_models().to_str().unwrap(), "live", "--stdin"])
        .args(["--rate", "16000", "--channels", "1", "--format", "i16", "--headless", "-o"])
        .arg(&out)
        .arg("--report")
        .arg(&report)
        .stdin(Stdio::piped())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("run adamesh");
    let mut stdin = child.stdin.take().unwrap();
    let block = RATE as usize / 100;
    let start = Instant::now();
    let mut sent = 0usize;
    let mut write_until = |stdin: &mut std::process::ChildStdin, until_s: f64, shift_s: f64| {
        while (sent as f64) < until_s * RATE as f64 {
            let bytes: Vec<u8> = speech_like(block, sent)
                .iter()
                .flat_map(|s| s.to_le_bytes())
                .collect();
            stdin.write_all(&bytes).unwrap();
            sent += block;
            let due = Duration::from_secs_f64(sent as f64 / RATE as f64 + shift_s);
            if let Some(w) = due.checked_sub(start.elapsed()) {
                std::thread::sleep(w);
            }
        }
    };
    write_until(&mut stdin, before, 0.0);
    std::thread::sleep(Duration::from_secs_f64(pause));
    write_until(&mut stdin, before + after, pause);
    drop(stdin);
    let o = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr).to_string();
    assert!(o.status.success(), "live failed: {err}");
    let report = serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    let frames = adamesh::sink::jsonl::read_jsonl(&out).unwrap().1;
    GapRun { report, frames }
}

/// Output frames (at 25 fps from the first) whose slot time lies in [from, to) seconds of wall time after the
/// first frame, and how many of them showed real frames (not held).
fn shown_between(frames: &[adamesh::frame::OutputFrame], from: f64, to: f64) -> (usize, usize) {
    let window: Vec<_> = frames
        .iter()
        .filter(|f| f.time >= from && f.time < to)
        .collect();
    let shown = window.iter().filter(|f| f.latency.is_some()).count();
    (window.len(), shown)
}

fn check_gap(pause: f64) {
    let (before, after) = (1.5, 2.5);
    let r = stdin_run(before, pause, after);
    let rep = &r.report;
    eprintln!("pause {pause}: report {rep}");
    assert!(
        rep["gap_resyncs"].as_u64().unwrap() >= 1,
        "pause {pause}: no resync counted: {rep}"
    );
    // Late frames: only those in flight at the pause and those of the detection window (0.1 s).
    assert!(
        rep["late"].as_u64().unwrap() <= 8,
        "pause {pause}: frames after the gap came late: {rep}"
    );
    // The output clock runs on through the gap: from 0.5 s after the audio resumed to the end, nearly every slot
    // shows a real frame.
    let resumed = before + pause;
    let (n, shown) = shown_between(&r.frames, resumed + 0.5, resumed + after - 0.3);
    assert!(n >= 40, "pause {pause}: only {n} slots after the gap");
    assert!(
        shown as f64 >= 0.9 * n as f64,
        "pause {pause}: {shown} of {n} slots after the gap showed real frames"
    );
    // During a long gap the face holds, then eases to neutral.
    if pause >= 3.0 {
        let mid: Vec<_> = r
            .frames
            .iter()
            .filter(|f| f.time > before + 1.5 && f.time < before + pause - 0.2)
            .collect();
        assert!(!mid.is_empty());
        assert!(mid.iter().all(|f| f.latency.is_none()), "frames shown in the gap");
        let last = mid.last().unwrap();
        let energy: f32 = last.face.weights.iter().map(|w| w.abs()).sum();
        assert!(energy < 0.05, "the face did not ease to neutral: {energy}");
    }
}

#[test]
fn a_short_stdin_pause_does_not_make_later_frames_late() {
    check_gap(0.1);
}

#[test]
fn a_half_second_stdin_pause_does_not_make_later_frames_late() {
    check_gap(0.5);
}

#[test]
fn a_three_second_stdin_pause_holds_eases_and_resumes_on_time() {
    check_gap(3.0);
}

#[test]
fn a_stalled_audio_server_does_not_make_later_frames_late() {
    let mic = VirtualMic::start(&demo_wav());
    let dir = tempfile::tempdir().unwrap();
    let (out, report) = (dir.path().join("live.jsonl"), dir.path().join("r.json"));
    let child = Command::new(env!("CARGO_BIN_EXE_adamesh"))
        .args(["--models", fixture_models().to_str().unwrap(), "live", "--device", "wavmic"])
        .args(["--rate", "16000", "--channels", "1", "--format", "i16", "--headless"])
        .arg("-o")
        .arg(&out)
        .args(["--duration", "9", "--report"])
        .arg(&report)
        .envs(mic.env())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_secs(4));
    // The server stops scheduling (SIGSTOP) for 1 s: shorter than the supervisor's 2 s stall limit, so the
    // device is not reopened; capture resumes with its samples late by the stall.
    mic.stall(Duration::from_secs(1));
    let o = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "live failed: {err}");
    let rep: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    eprintln!("report: {rep}");
    let frames = adamesh::sink::jsonl::read_jsonl(&out).unwrap().1;
    // The stall is at 4..5 s of the 9 s run; the first frame comes ~2 s after start (PulseAudio's first
    // callback), so in output time it lies at about 2..3 s. The last 3 s of output start ~0.7 s after it ended.
    let total = frames.last().map_or(0.0, |f| f.time);
    let (n, shown) = shown_between(&frames, total - 3.3, total - 0.3);
    assert!(n >= 70, "only {n} slots after the stall");
    assert!(
        shown as f64 >= 0.9 * n as f64,
        "{shown} of {n} slots after the stall showed real frames: {rep}"
    );
    assert!(rep["held"].as_u64().unwrap() >= 10, "the stall did not show: {rep}");
    assert_eq!(rep["device_reopens"], 0, "a 1 s stall must not reopen: {rep}");
}
