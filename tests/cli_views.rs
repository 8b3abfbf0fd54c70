//! The CLI's views: `render --png-dir` writes avatar frames, and `live` (no --headless) opens the avatar window
//! under Xvfb, plays a file through the live path and closes when it ends.

mod common;

use common::xvfb::start_xvfb;
use common::*;
use std::process::Command;

fn short_wav(dir: &std::path::Path, secs: f32) -> std::path::PathBuf {
    let (mono, rate) = demo_mono();
    let p = dir.join("short.wav");
    adamesh::audio::wav::write_wav_i16(&p, rate, &mono[..(rate as f32 * secs) as usize]).unwrap();
    p
}

#[test]
fn render_writes_png_frames() {
    let dir = tempfile::tempdir().unwrap();
    let wav = short_wav(dir.path(), 1.0);
    let frames = dir.path().join("frames");
    let o = Command::new(env!("CARGO_BIN_EXE_adamesh"))
        .args([
            "--models",
            fixture_models().to_str().unwrap(),
            "render",
            wav.to_str().unwrap(),
        ])
        .args([
            "-o",
            dir.path().join("a.jsonl").to_str().unwrap(),
            "--size",
            "128x96",
        ])
        .args(["--png-dir", frames.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let n = std::fs::read_dir(&frames).unwrap().count();
    assert_eq!(n, 25);
    let img = adamesh::viewer::RgbaImage::read_png(frames.join("frame_000012.png")).unwrap();
    assert_eq!((img.width, img.height), (128, 96));
    // Not a blank image: the face differs from the background in the centre.
    assert_ne!(img.pixel(64, 48), img.pixel(2, 2));
    let o = Command::new(env!("CARGO_BIN_EXE_adamesh"))
        .args([
            "--models",
            fixture_models().to_str().unwrap(),
            "render",
            wav.to_str().unwrap(),
        ])
        .args([
            "-o",
            dir.path().join("a.jsonl").to_str().unwrap(),
            "--size",
            "huge",
        ])
        .args(["--png-dir", frames.to_str().unwrap()])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--size"));
}

#[test]
fn render_writes_a_video_with_the_audio() {
    let dir = tempfile::tempdir().unwrap();
    let wav = short_wav(dir.path(), 1.0);
    let video = dir.path().join("a.mp4");
    let o = Command::new(env!("CARGO_BIN_EXE_adamesh"))
        .args([
            "--models",
            fixture_models().to_str().unwrap(),
            "render",
            wav.to_str().unwrap(),
        ])
        .args([
            "-o",
            dir.path().join("a.jsonl").to_str().unwrap(),
            "--size",
            "128x96",
        ])
        .args(["--video", video.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let probe = Command::new("ffprobe")
        .args([
            "-v",
            "error",
            "-show_entries",
            "stream=codec_type,codec_name",
            "-of",
            "csv=p=0",
        ])
        .arg(&video)
        .output()
        .expect("ffprobe (apt-get install ffmpeg)");
    let streams = String::from_utf8_lossy(&probe.stdout);
    assert!(
        streams.contains("h264,video") && streams.contains("aac,audio"),
        "{streams}"
    );
}

#[test]
fn live_opens_the_window_and_closes_at_the_end() {
    let xvfb = start_xvfb();
    let runtime = tempfile::tempdir().unwrap();
    std::fs::set_permissions(
        runtime.path(),
        std::os::unix::fs::PermissionsExt::from_mode(0o700),
    )
    .unwrap();
    let dir = tempfile::tempdir().unwrap();
    let wav = short_wav(dir.path(), 3.0);
    let out = dir.path().join("live.jsonl");
    let o = Command::new(env!("CARGO_BIN_EXE_adamesh"))
        .args([
            "--models",
            fixture_models().to_str().unwrap(),
            "live",
            "--wav",
            wav.to_str().unwrap(),
        ])
        .args(["-o", out.to_str().unwrap(), "--duration", "20"])
        .env("DISPLAY", &xvfb.display)
        .env_remove("WAYLAND_DISPLAY")
        .env("XDG_RUNTIME_DIR", runtime.path())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    let presented: u64 = err
        .lines()
        .find_map(|l| l.strip_prefix("window: "))
        .and_then(|l| l.split_whitespace().next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no window line: {err}"));
    assert!(
        presented > 10,
        "window presented only {presented} frames: {err}"
    );
    let (_, frames) = adamesh::sink::jsonl::read_jsonl(&out).unwrap();
    assert!(frames.len() >= 40, "{} frames in the file", frames.len());
}
