//! Real cpal capture through the virtual microphone: the captured samples equal the WAV's, and `adamesh live`
//! from it writes frames equal to an offline render of the same audio.

mod common;

use adamesh::audio::capture::{Capture, CaptureRequest};
use adamesh::clock::MonotonicClock;
use common::vmic::VirtualMic;
use common::*;
use std::process::Command;
use std::time::{Duration, Instant};

#[test]
fn capture_is_bit_exact_and_live_run_matches_offline() {
    let wav = demo_wav();
    let mic = VirtualMic::start(&wav);
    for (k, v) in mic.env() {
        // Single test in this binary: no other thread reads the environment concurrently.
        std::env::set_var(k, v);
    }
    // 1. In-process capture of ~4 s through cpal.
    let req = CaptureRequest {
        sample_rate: Some(16000),
        channels: Some(1),
        format: Some(cpal::SampleFormat::I16),
    };
    let mut cap =
        Capture::open(Some("wavmic"), req, 10.0, MonotonicClock::new()).expect("open wavmic");
    assert_eq!((cap.sample_rate, cap.channels), (16000, 1));
    let mut got: Vec<f32> = Vec::new();
    let mut buf = vec![0.0f32; 4096];
    let t = Instant::now();
    while got.len() < 16000 * 4 && t.elapsed() < Duration::from_secs(15) {
        let (n, _) = cap.consumer.pop(&mut buf);
        got.extend_from_slice(&buf[..n]);
        std::thread::sleep(Duration::from_millis(10));
    }
    drop(cap);
    let got_i16: Vec<i16> = got.iter().map(|&s| (s * 32768.0).round() as i16).collect();
    let first = got_i16
        .iter()
        .position(|&s| s != 0)
        .expect("captured only silence");
    let ref_first = mic.samples.iter().position(|&s| s != 0).unwrap();
    assert!(first >= ref_first, "capture starts before the file?");
    let lead = first - ref_first;
    let n = (got_i16.len() - first).min(mic.samples.len() - ref_first);
    assert!(n > 16000 * 3, "only {n} samples captured");
    let same = (0..n)
        .filter(|&i| got_i16[first + i] == mic.samples[ref_first + i])
        .count();
    assert_eq!(
        same, n,
        "captured samples differ from the WAV ({same} of {n} equal, lead {lead})"
    );
    eprintln!("capture: {n} samples bit-exact after {lead} leading samples");

    // 2. `adamesh live` from the virtual mic to JSONL, compared with an offline render.
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("live.jsonl");
    let report = dir.path().join("report.json");
    let mic2 = VirtualMic::start(&wav);
    // A generous playout margin: this test is about capture and equality; latency is the harness's job.
    let cfg = dir.path().join("c.toml");
    std::fs::write(&cfg, "[scheduler]\nplayout_margin_ms = 300.0\n").unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_adamesh"))
        .args([
            "--models",
            fixture_models().to_str().unwrap(),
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
            "9",
            "--report",
            report.to_str().unwrap(),
        ])
        .envs(mic2.env())
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "live failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    eprintln!("live report: {r}");
    assert_eq!(r["audio_dropped_full"], 0);
    assert_eq!(r["audio_dropped_backlog"], 0);
    let (_, live) = adamesh::sink::jsonl::read_jsonl(&out).unwrap();
    let shown: Vec<_> = live.iter().filter(|f| f.latency.is_some()).collect();
    let from_worker = r["frames_from_worker"].as_u64().unwrap() as usize;
    // The first callback comes within milliseconds of the open (the virtual mic's sink is kept awake; up to ~2 s
    // where it idles): expect >= 5 s of frames.
    assert!(
        from_worker > 125,
        "only {from_worker} frames computed in 9 s"
    );
    assert!(
        shown.len() * 10 >= from_worker * 8,
        "only {} of {from_worker} frames shown on time",
        shown.len()
    );
    // Offline render of exactly what the mic delivered: `lead` samples of silence, then the file. The audio
    // captured while the models loaded is dropped when the worker starts, and the pipeline starts fresh at the
    // frame boundary after it, keeping the stream's frame numbers: the first frame shown is stream frame `k0`,
    // so render offline from its first sample on.
    let mut audio = vec![0.0f32; lead];
    audio.extend(mic.samples.iter().map(|&s| s as f32 / 32768.0));
    let k0 = shown.first().map_or(0, |f| f.index as usize);
    let hop = 16000 / 25;
    assert!(
        k0 * hop < audio.len() / 2,
        "the live run started at frame {k0}"
    );
    let offline = offline_frames(&fixture_config(), &audio[k0 * hop..], 16000, 16000);
    let mut compared = 0;
    for f in &shown {
        let j = f.index as usize - k0;
        if let Some(o) = offline.get(j) {
            if j < offline.len() - 2 {
                assert_eq!(
                    f.face, o.face,
                    "frame {} differs between live capture and offline render",
                    f.index
                );
                compared += 1;
            }
        }
    }
    assert!(compared > 100, "compared {compared} frames");
}

/// A float device that delivers anything: the virtual mic opened at its default configuration (48 kHz stereo
/// f32) hands the raw s16 file's bytes over as f32 bit patterns, i.e. NaN, inf and values up to 3.4e38. Before
/// the capture ring clamped them, such values overflowed the resampler's FFT and panicked the inference worker.
#[test]
fn garbage_from_a_float_device_is_clamped_and_the_run_survives() {
    let wav = demo_wav();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("garbage.jsonl");
    let mic = VirtualMic::start(&wav);
    let o = Command::new(env!("CARGO_BIN_EXE_adamesh"))
        .args(["--models", fixture_models().to_str().unwrap()])
        .args([
            "live",
            "--device",
            "wavmic",
            "--format",
            "f32",
            "--headless",
        ])
        .args(["-o", out.to_str().unwrap(), "--duration", "5"])
        .envs(mic.env())
        .output()
        .unwrap();
    mic.stop();
    assert!(
        o.status.success(),
        "live failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let (_, frames) = adamesh::sink::jsonl::read_jsonl(&out).unwrap();
    assert!(
        frames.iter().any(|f| f.latency.is_some()),
        "no frames computed"
    );
    assert!(frames
        .iter()
        .all(|f| f.face.weights.iter().all(|w| w.is_finite())));
}
