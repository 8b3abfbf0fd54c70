//! Hostile inputs through the CLI: every case ends with a clear error (exit 1, "error: ..." naming the input)
//! or with correct output, never a panic.

mod common;

use common::*;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn adamesh(args: &[&str], envs: &[(&str, &str)]) -> Output {
    let mut c = Command::new(env!("CARGO_BIN_EXE_adamesh"));
    c.args(args);
    for (k, v) in envs {
        c.env(k, v);
    }
    c.output().expect("run adamesh")
}

fn render(input: &Path, out: &Path) -> Output {
    adamesh(
        &[
            "--models",
            fixture_models().to_str().unwrap(),
            "render",
            input.to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
        ],
        &[],
    )
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).to_string()
}

fn assert_clean_error(o: &Output, must_contain: &[&str]) {
    let e = stderr(o);
    assert_eq!(
        o.status.code(),
        Some(1),
        "expected a clean error exit, got {:?}: {e}",
        o.status
    );
    assert!(!e.contains("panicked"), "panic: {e}");
    assert!(e.starts_with("error: "), "{e}");
    for m in must_contain {
        assert!(e.contains(m), "stderr should mention {m:?}: {e}");
    }
}

fn frames_in(path: &Path) -> usize {
    adamesh::sink::jsonl::read_jsonl(path)
        .expect("jsonl")
        .1
        .len()
}

fn spec(ch: u16, rate: u32, bits: u16, fmt: hound::SampleFormat) -> hound::WavSpec {
    hound::WavSpec {
        channels: ch,
        sample_rate: rate,
        bits_per_sample: bits,
        sample_format: fmt,
    }
}

fn speechy(rate: u32, secs: f32) -> Vec<f32> {
    let (mono, r) = demo_mono();
    let n = (r as f32 * secs) as usize;
    adamesh::audio::resample::resample_all(&mono[..n], r, rate).unwrap()
}

#[test]
fn corrupt_truncated_and_empty_files() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("o.jsonl");

    let garbage = dir.path().join("garbage.wav");
    std::fs::write(&garbage, b"RIFF\x10\x00\x00\x00WAVEjunkjunkjunk").unwrap();
    assert_clean_error(&render(&garbage, &out), &["garbage.wav"]);

    let zero = dir.path().join("zero.wav");
    std::fs::write(&zero, b"").unwrap();
    assert_clean_error(&render(&zero, &out), &["zero.wav"]);

    let header_only = dir.path().join("header_only.wav");
    write_wav(
        &header_only,
        spec(1, 16000, 16, hound::SampleFormat::Int),
        &[],
    );
    assert_clean_error(
        &render(&header_only, &out),
        &["header_only.wav", "no audio"],
    );

    let missing = dir.path().join("missing.wav");
    assert_clean_error(&render(&missing, &out), &["missing.wav"]);

    // Truncated mid-data: the samples before the cut are rendered, with a warning.
    let full = dir.path().join("full.wav");
    write_wav(
        &full,
        spec(1, 16000, 16, hound::SampleFormat::Int),
        &speechy(16000, 2.0),
    );
    let mut bytes = std::fs::read(&full).unwrap();
    bytes.truncate(bytes.len() / 2 + 1);
    let cut = dir.path().join("cut.wav");
    std::fs::write(&cut, bytes).unwrap();
    let o = render(&cut, &out);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("truncated"), "{}", stderr(&o));
    assert_eq!(frames_in(&out), 25);
}

#[test]
fn odd_but_valid_audio_renders() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("o.jsonl");
    // 8 kHz stereo 16-bit, 192 kHz mono float, 24-bit 44.1 kHz with 6 channels, 8-bit.
    let cases: Vec<(&str, hound::WavSpec)> = vec![
        ("stereo8k.wav", spec(2, 8000, 16, hound::SampleFormat::Int)),
        (
            "hi192k.wav",
            spec(1, 192000, 32, hound::SampleFormat::Float),
        ),
        ("six24.wav", spec(6, 44100, 24, hound::SampleFormat::Int)),
        ("u8.wav", spec(1, 22050, 8, hound::SampleFormat::Int)),
    ];
    for (name, sp) in cases {
        let mono = speechy(sp.sample_rate, 1.0);
        let inter: Vec<f32> = mono
            .iter()
            .flat_map(|&s| std::iter::repeat_n(s, sp.channels as usize))
            .collect();
        let p = dir.path().join(name);
        write_wav(&p, sp, &inter);
        let o = render(&p, &out);
        assert!(o.status.success(), "{name}: {}", stderr(&o));
        assert_eq!(frames_in(&out), 25, "{name}");
    }
}

#[test]
fn nan_samples_are_repaired_and_reported() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("o.csv");
    let mut x = speechy(16000, 1.0);
    for i in (0..x.len()).step_by(97) {
        x[i] = f32::NAN;
    }
    x[5] = f32::INFINITY;
    let p = dir.path().join("nan.wav");
    write_wav(&p, spec(1, 16000, 32, hound::SampleFormat::Float), &x);
    let o = render(&p, &out);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("NaN"), "{}", stderr(&o));
    let csv = std::fs::read_to_string(&out).unwrap();
    assert_eq!(csv.lines().count(), 1 + 25);
    assert!(!csv.contains("NaN") && !csv.contains("nan"));
}

fn copy_fixtures(dir: &Path) -> PathBuf {
    let m = dir.join("models");
    std::fs::create_dir_all(&m).unwrap();
    for f in std::fs::read_dir(fixture_models()).unwrap() {
        let f = f.unwrap().path();
        std::fs::copy(&f, m.join(f.file_name().unwrap())).unwrap();
    }
    m
}

#[test]
fn missing_and_mismatched_models_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("o.jsonl");
    let wav = demo_wav();
    let run = |models: &Path| {
        adamesh(
            &[
                "--models",
                models.to_str().unwrap(),
                "render",
                wav.to_str().unwrap(),
                "-o",
                out.to_str().unwrap(),
            ],
            &[],
        )
    };
    // No manifest at all.
    assert_clean_error(&run(&dir.path().join("nowhere")), &["manifest.toml"]);

    // A corrupted model file: checksum mismatch names the file.
    let m = copy_fixtures(dir.path());
    let enc = m.join("fixture_speech_encoder.onnx");
    let mut bytes = std::fs::read(&enc).unwrap();
    let n = bytes.len();
    bytes[n / 2] ^= 0xff;
    std::fs::write(&enc, &bytes).unwrap();
    assert_clean_error(&run(&m), &["fixture_speech_encoder.onnx", "sha256"]);

    // Roles swapped in the manifest: the contract check names the file and the role.
    let m2 = copy_fixtures(&dir.path().join("b"));
    let manifest = std::fs::read_to_string(m2.join("manifest.toml")).unwrap();
    let swapped = manifest
        .replace("role = \"speech_encoder\"", "role = \"TMP\"")
        .replace("role = \"expression\"", "role = \"speech_encoder\"")
        .replace("role = \"TMP\"", "role = \"expression\"");
    std::fs::write(m2.join("manifest.toml"), swapped).unwrap();
    assert_clean_error(&run(&m2), &["fixture_", "role is"]);

    // A file that is not ONNX at all, with a matching checksum.
    let m3 = copy_fixtures(&dir.path().join("c"));
    std::fs::write(m3.join("fixture_expression.onnx"), b"not a model").unwrap();
    let manifest = std::fs::read_to_string(m3.join("manifest.toml")).unwrap();
    let sha = adamesh::model::manifest::sha256_file(&m3.join("fixture_expression.onnx")).unwrap();
    let mut fixed = String::new();
    let mut in_expr = false;
    for line in manifest.lines() {
        if line.starts_with("role") {
            in_expr = line.contains("expression");
        }
        if in_expr && line.starts_with("bytes") {
            fixed.push_str("bytes = 11\n");
        } else if in_expr && line.starts_with("sha256") {
            fixed.push_str(&format!("sha256 = \"{sha}\"\n"));
        } else {
            fixed.push_str(line);
            fixed.push('\n');
        }
    }
    std::fs::write(m3.join("manifest.toml"), fixed).unwrap();
    assert_clean_error(
        &run(&m3),
        &["fixture_expression.onnx", "not a loadable ONNX model"],
    );
}

#[test]
fn missing_onnx_runtime_library_says_how_to_fix() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("o.jsonl");
    let o = adamesh(
        &[
            "--models",
            fixture_models().to_str().unwrap(),
            "render",
            demo_wav().to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
        ],
        &[("ADAMESH_ORT_DYLIB", "/nonexistent/libonnxruntime.so")],
    );
    assert_clean_error(&o, &["/nonexistent/libonnxruntime.so"]);
}

#[test]
fn bad_config_and_output_names() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("c.toml");
    std::fs::write(&cfg, "[stream]\nhop_frames = 3\n").unwrap();
    let o = adamesh(&["--config", cfg.to_str().unwrap(), "models"], &[]);
    assert_clean_error(&o, &["stream.hop_frames"]);
    let o = adamesh(
        &[
            "--models",
            fixture_models().to_str().unwrap(),
            "render",
            demo_wav().to_str().unwrap(),
            "-o",
            dir.path().join("anim.mp3").to_str().unwrap(),
        ],
        &[],
    );
    assert_clean_error(&o, &["anim.mp3", "unknown format"]);
    let o = adamesh(&["--lookahead-ms", "30", "models"], &[]);
    assert_clean_error(&o, &["stream.lookahead_ms"]);
}

#[test]
fn models_command_validates_fixtures() {
    let o = adamesh(
        &["--models", fixture_models().to_str().unwrap(), "models"],
        &[],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let s = String::from_utf8_lossy(&o.stdout);
    assert!(
        s.contains("speech_encoder") && s.contains("expression") && s.contains("sha256 ok"),
        "{s}"
    );
}

/// `adamesh live --stdin ARGS --headless -o OUT` with the fixture models, fed `bytes` on stdin until EOF.
fn live_from_stdin(args: &[&str], bytes: &[u8], out: &Path) -> std::process::Output {
    use std::io::Write;
    let mut child = Command::new(env!("CARGO_BIN_EXE_adamesh"))
        .args([
            "--models",
            fixture_models().to_str().unwrap(),
            "live",
            "--stdin",
        ])
        .args(args)
        .args([
            "--headless",
            "-o",
            out.to_str().unwrap(),
            "--duration",
            "20",
        ])
        .stdin(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    child.stdin.take().unwrap().write_all(bytes).unwrap();
    child.wait_with_output().unwrap()
}

#[test]
fn raw_pcm_on_stdin_runs_live_until_eof() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("stdin.jsonl");
    let mono = speechy(16000, 2.0);
    let bytes: Vec<u8> = mono
        .iter()
        .flat_map(|&s| ((s * 32767.0) as i16).to_le_bytes())
        .collect();
    let o = live_from_stdin(&["--rate", "16000"], &bytes, &out);
    assert!(o.status.success(), "{}", stderr(&o));
    // Fed faster than real time: the backlog policy may drop the oldest audio, but the run ends at EOF with frames.
    let n = frames_in(&out);
    assert!(n > 0, "no frames from stdin");
    // A bad raw format name is a clean error.
    let o = adamesh(&["live", "--stdin", "--format", "mp3", "--headless"], &[]);
    assert_clean_error(&o, &["mp3"]);
}

#[test]
fn garbage_float_pcm_on_stdin_does_not_crash_the_resampler() {
    // 48 kHz stereo f32 whose values are anything a broken device or pipe can send: huge finite values, NaN, inf
    // (this pattern did not reproduce the resampler panic; tests/virtual_mic.rs and tests/pipeline.rs do).
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("garbage.jsonl");
    let mut bytes = Vec::new();
    for i in 0..48000u32 * 2 {
        let v = match i % 7 {
            0 => 1e30f32,
            1 => -3.0e38,
            2 => f32::NAN,
            3 => f32::INFINITY,
            _ => ((i as f32) * 0.01).sin() * 0.3,
        };
        bytes.extend_from_slice(&v.to_le_bytes());
    }
    let o = live_from_stdin(
        &["--rate", "48000", "--channels", "2", "--format", "f32"],
        &bytes,
        &out,
    );
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(frames_in(&out) > 0, "no frames from garbage input");
    let text = std::fs::read_to_string(&out).unwrap();
    for line in text.lines().skip(1) {
        let v: serde_json::Value = serde_json::from_str(line).unwrap();
        let ok = v["blendshapes"].as_array().is_some_and(|a| {
            a.len() == 52 && a.iter().all(|x| x.as_f64().is_some_and(f64::is_finite))
        });
        assert!(ok, "non-finite or missing weights: {line}");
    }
}

#[test]
fn shipped_models_validate_and_fit_together() {
    let o = adamesh(
        &[
            "--models",
            root().join("models").to_str().unwrap(),
            "models",
        ],
        &[],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let s = String::from_utf8_lossy(&o.stdout);
    assert!(s.contains("fit together"), "{s}");
}

/// A usage error from clap: exit 2, the flag named, the reason given, no panic.
fn assert_usage_error(o: &Output, flag: &str, reason: &str) {
    let e = stderr(o);
    assert_eq!(o.status.code(), Some(2), "expected a usage error: {e}");
    assert!(!e.contains("panicked"), "panic: {e}");
    assert!(e.starts_with("error: "), "{e}");
    assert!(e.contains(flag), "stderr should name {flag}: {e}");
    assert!(e.contains(reason), "stderr should say {reason:?}: {e}");
}

#[test]
fn out_of_range_numbers_on_the_command_line_are_usage_errors() {
    let live = |extra: &[&str]| {
        let mut args = vec![
            "live",
            "--stdin",
            "--headless",
            "-o",
            "/nonexistent/x.jsonl",
        ];
        args.extend_from_slice(extra);
        adamesh(&args, &[])
    };
    for bad in [
        "-1", "0", "nan", "NaN", "inf", "-inf", "1e300", "604801", "abc", "",
    ] {
        let o = live(&[&format!("--duration={bad}")]);
        assert_usage_error(
            &o,
            "--duration",
            if bad == "abc" || bad.is_empty() {
                "expected a number"
            } else {
                "seconds"
            },
        );
    }
    for bad in ["inf", "nan", "0.4", "0", "-3", "3601", "1e300"] {
        let o = live(&[&format!("--cycle-seconds={bad}")]);
        assert_usage_error(&o, "--cycle-seconds", "seconds within 0.5..=3600");
    }
    for bad in ["0", "33", "65536", "-1"] {
        let o = live(&[&format!("--channels={bad}")]);
        assert_usage_error(&o, "--channels", "1..=32");
    }
    for bad in ["0", "3999", "384001", "99999999999"] {
        let o = live(&[&format!("--rate={bad}")]);
        assert_usage_error(&o, "--rate", "4000..=384000");
    }
    for bad in ["1020", "-20", "99999999999"] {
        let o = adamesh(
            &[
                "render",
                "x.wav",
                "-o",
                "x.jsonl",
                &format!("--lookahead-ms={bad}"),
            ],
            &[],
        );
        assert_usage_error(&o, "--lookahead-ms", "0..=1000");
    }
    // The bounds themselves are accepted: these runs get past parsing (and stop at the missing output folder).
    let o = live(&[
        "--duration=604800",
        "--cycle-seconds=0.5",
        "--channels=32",
        "--rate=4000",
    ]);
    assert_ne!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(!stderr(&o).contains("panicked"), "{}", stderr(&o));
}

#[test]
fn playout_delay_below_the_pipeline_latency_is_refused_with_the_fix() {
    let dir = tempfile::tempdir().unwrap();
    let live = |delay: &str| {
        let cfg = dir.path().join("c.toml");
        std::fs::write(&cfg, format!("[scheduler]\nplayout_delay_ms = {delay}\n")).unwrap();
        Command::new(env!("CARGO_BIN_EXE_adamesh"))
            .args(["--config", cfg.to_str().unwrap()])
            .args(["--models", fixture_models().to_str().unwrap()])
            .args(["live", "--stdin", "--headless", "-o"])
            .arg(dir.path().join("o.jsonl"))
            .stdin(std::process::Stdio::null())
            .output()
            .unwrap()
    };
    // The fixture pipeline's algorithmic latency is 125 ms: the minimum is 135 ms.
    for bad in ["0.0", "100.0", "134.0"] {
        let o = live(bad);
        assert_clean_error(
            &o,
            &[
                "scheduler.playout_delay_ms",
                "minimum 135 ms",
                "algorithmic latency 125 ms",
                "omit the key",
            ],
        );
        assert!(
            !dir.path().join("o.jsonl").exists() || frames_in(&dir.path().join("o.jsonl")) == 0
        );
    }
    let o = live("135.0");
    assert!(o.status.success(), "{}", stderr(&o));
}

#[test]
fn live_wav_streams_a_file_longer_than_fits_in_memory() {
    // Over an hour (beyond wav::MAX_WHOLE_FILE_SECONDS, which a whole-file decode refuses) at the smallest
    // rate and sample size: 14.4 MB on disk. `live --wav` decodes it as it plays.
    let dir = tempfile::tempdir().unwrap();
    let wav = dir.path().join("long.wav");
    let rate = adamesh::audio::MIN_RATE;
    let seconds = adamesh::audio::wav::MAX_WHOLE_FILE_SECONDS as u32 + 1;
    let mut w = hound::WavWriter::create(&wav, spec(1, rate, 8, hound::SampleFormat::Int)).unwrap();
    for i in 0..rate * seconds {
        w.write_sample(((i as f32 * 0.3).sin() * 60.0) as i8)
            .unwrap();
    }
    w.finalize().unwrap();
    let out = dir.path().join("live.jsonl");
    let o = adamesh(
        &[
            "--models",
            fixture_models().to_str().unwrap(),
            "live",
            "--wav",
            wav.to_str().unwrap(),
            "--headless",
            "-o",
            out.to_str().unwrap(),
            "--duration",
            "2",
        ],
        &[],
    );
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(frames_in(&out) > 0, "no frames: {}", stderr(&o));
}
