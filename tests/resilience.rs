//! The inference worker's failure policy (src/live/worker.rs), through the CLI with injected failures
//! (`ADAMESH_FAILPOINT`): a failed or panicking pipeline step loses its chunk, the pipeline is reset and the live
//! run goes on to the end with frames on both sides of the gap; a pipeline that always fails ends the run with a
//! clear error instead of hanging.

mod common;

use common::*;
use std::process::{Command, Output};

fn speech_like(rate: u32, seconds: f32) -> Vec<f32> {
    (0..(rate as f32 * seconds) as usize)
        .map(|i| {
            let t = i as f32 / rate as f32;
            let env = (0.5 + 0.5 * (std::f32::consts::TAU * 3.0 * t).sin()).powi(2);
            0.3 * env * (std::f32::consts::TAU * 180.0 * t).sin()
        })
        .collect()
}

/// A live run (paced, headless) of `seconds` of synthetic speech with `failpoint` set. Returns the process
/// output, the report (None when the run wrote none) and the frames written.
struct Run {
    output: Output,
    report: Option<serde_json::Value>,
    frames: Vec<adamesh::frame::OutputFrame>,
}

impl Run {
    fn stderr(&self) -> String {
        String::from_utf8_lossy(&self.output.stderr).to_string()
    }

    fn report(&self) -> &serde_json::Value {
        self.report.as_ref().expect("the run wrote a report")
    }
}

fn live_run(seconds: f32, failpoint: &str) -> Run {
    let dir = tempfile::tempdir().unwrap();
    let wav = dir.path().join("speech.wav");
    let spec = hound::WavSpec {
        channels: 1,
        sample_rate: 16000,
        bits_per_sample: 16,
        sample_format: hound::SampleFormat::Int,
    };
    write_wav(&wav, spec, &speech_like(16000, seconds));
    let (out, report) = (
        dir.path().join("live.jsonl"),
        dir.path().join("report.json"),
    );
    let output = Command::new(env!("CARGO_BIN_EXE_adamesh"))
        .args([
            "--models",
            fixture_models().to_str().unwrap(),
            "live",
            "--wav",
        ])
        .arg(&wav)
        .args(["--headless", "-o"])
        .arg(&out)
        .arg("--report")
        .arg(&report)
        .args(["--duration", "20"])
        .env("ADAMESH_FAILPOINT", failpoint)
        .output()
        .expect("run adamesh");
    let report = std::fs::read_to_string(&report)
        .ok()
        .map(|t| serde_json::from_str(&t).unwrap());
    let frames = adamesh::sink::jsonl::read_jsonl(&out)
        .map(|(_, f)| f)
        .unwrap_or_default();
    Run {
        output,
        report,
        frames,
    }
}

#[test]
fn failed_and_panicking_steps_are_recovered_and_the_run_goes_on() {
    let run = live_run(3.0, "panic@20,error@21,panic@60");
    let err = run.stderr();
    assert!(run.output.status.success(), "the run must survive: {err}");
    assert!(err.contains("injected failure"), "{err}");
    let r = run.report();
    assert_eq!(r["worker_recoveries"], 3, "{r}");
    let frames = &run.frames;
    // 3 s at 25 fps = 75 frames. The restarted pipeline keeps the frame numbering and the stream clock, so the
    // frames lost over each gap (a chunk and the lookahead refill) are held by the scheduler and the frames after
    // it are on time: the output stays complete and the latency does not jump (the timing was wrong before:
    // every frame after a reset came late).
    assert!(
        frames.len() >= 72,
        "{} frames after three recovered failures",
        frames.len()
    );
    let held = r["held"].as_u64().unwrap();
    assert!((1..=25).contains(&held), "gap frames are held: {r}");
    assert!(
        r["late"].as_u64().unwrap() <= 5,
        "frames after a reset must not come late: {r}"
    );
    assert!(frames.windows(2).all(|w| w[1].index == w[0].index + 1));
    // frames come after the last failure (step 60 is ~1.2 s in)
    let last_t = frames.last().unwrap().time;
    assert!(last_t > 2.0, "last frame at {last_t} s");
    assert!(frames
        .iter()
        .all(|f| f.face.weights.iter().all(|w| w.is_finite())));
}

#[test]
fn a_pipeline_that_always_fails_ends_the_run_with_a_clear_error() {
    let t0 = std::time::Instant::now();
    let run = live_run(3.0, "panic@all");
    let err = run.stderr();
    assert_eq!(run.output.status.code(), Some(1), "{err}");
    assert!(err.contains("error: "), "{err}");
    assert!(err.contains("times in a row"), "{err}");
    // it gives up after MAX_CONSECUTIVE_FAILURES pops (~0.5 s of audio), not at the end of the file or never
    assert!(t0.elapsed().as_secs_f64() < 15.0, "{:?}", t0.elapsed());
}

#[test]
fn a_malformed_failpoint_is_a_clear_error() {
    let run = live_run(0.5, "explode@3");
    let err = run.stderr();
    assert_eq!(run.output.status.code(), Some(1), "{err}");
    assert!(err.contains("ADAMESH_FAILPOINT"), "{err}");
}

#[test]
fn after_an_overload_that_drops_audio_the_frames_are_on_time_again() {
    // A 900 ms stall of one step (an overloaded CPU) lets the backlog exceed audio.max_backlog_ms (400 ms), so
    // the oldest audio is dropped. The worker restarts the pipeline after the gap: the frames after it follow the
    // audio again. Without that resync every later frame came late and capture->ready stayed ~0.5 s too high
    // (measured: 55 late, p50 634 ms; with it: 5 late, p50 134 ms).
    let run = live_run(3.0, "stall@40:900");
    assert!(run.output.status.success(), "{}", run.stderr());
    let r = run.report();
    assert!(
        r["audio_dropped_backlog"].as_u64().unwrap() > 0,
        "the stall must overflow the backlog: {r}"
    );
    assert!(r["backlog_resyncs"].as_u64().unwrap() >= 1, "{r}");
    assert!(
        r["late"].as_u64().unwrap() <= 15,
        "frames after the overload must be on time: {r}"
    );
    let p50 = r["ready_p50_ms"].as_f64().unwrap();
    let algorithmic = r["algorithmic_latency_ms"].as_f64().unwrap();
    assert!(
        p50 < algorithmic + 100.0,
        "capture->ready p50 {p50} ms after the overload: {r}"
    );
}
