//! Render time per frame at 640x480 offscreen, MSAA 4x and 1x (run with `--nocapture` to see the numbers;
//! `--release` for representative ones). Reports wall time and the process's CPU time per frame (lavapipe
//! renders on the CPU, so on a shared machine the CPU time is the steadier number), and the same with the HUD
//! shown. Fails only on gross slowness. `ADAMESH_PERF_FRAMES` sets the frames timed per mode (default 20).
//! Run: `cargo test --release --test viewer_perf -- --nocapture`.

use adamesh::arkit::idx;
use adamesh::frame::FaceState;
use adamesh::live::{LiveReport, LiveStatsCell};
use adamesh::viewer::hud::HudState;
use adamesh::viewer::{Avatar, Deformer, OffscreenRenderer, RenderOptions};
use std::time::Instant;

fn animated(i: usize) -> FaceState {
    let t = i as f32 / 25.0;
    let mut f = FaceState::NEUTRAL;
    f.weights[idx::JAW_OPEN] = 0.5 + 0.5 * (t * 7.0).sin();
    f.weights[idx::MOUTH_SMILE_LEFT] = 0.5 + 0.5 * (t * 1.3).sin();
    f.weights[idx::MOUTH_SMILE_RIGHT] = 0.5 + 0.5 * (t * 1.1).sin();
    f.weights[idx::EYE_BLINK_LEFT] = if i % 40 < 4 { 1.0 } else { 0.0 };
    f.weights[idx::EYE_BLINK_RIGHT] = f.weights[idx::EYE_BLINK_LEFT];
    f.weights[idx::MOUTH_FUNNEL] = 0.3 + 0.3 * (t * 3.0).cos();
    f.head.yaw = 15.0 * (t * 0.7).sin();
    f.head.pitch = 5.0 * (t * 0.9).sin();
    f
}

/// User + system CPU time of this process (all threads, lavapipe's included), seconds.
fn cpu_seconds() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let after = stat.rsplit(')').next().unwrap_or("");
    let f: Vec<f64> = after
        .split_whitespace()
        .filter_map(|x| x.parse().ok())
        .collect();
    // Fields after the command: state(skipped, not a number), ppid, ... utime is the 12th, stime the 13th.
    match (f.get(10), f.get(11)) {
        (Some(u), Some(s)) => (u + s) / 100.0,
        _ => f64::NAN,
    }
}

struct Timings {
    msaa: u32,
    wall: f64,
    cpu: f64,
    readback: f64,
    hud_wall: f64,
    hud_cpu: f64,
}

fn measure(avatar: &Avatar, sample_count: u32) -> Timings {
    let options = RenderOptions {
        sample_count,
        ..Default::default()
    };
    let mut r = match OffscreenRenderer::new(avatar.clone(), 640, 480, options) {
        Ok(r) => r,
        Err(e) => panic!("needs a wgpu adapter (Mesa lavapipe): {e}"),
    };
    r.render(&animated(0)).expect("warm-up frame");
    let n: usize = std::env::var("ADAMESH_PERF_FRAMES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(20);
    let (t, c) = (Instant::now(), cpu_seconds());
    for i in 0..n {
        r.render_only(&animated(i)).expect("frame");
    }
    let wall = t.elapsed().as_secs_f64() * 1000.0 / n as f64;
    let cpu = (cpu_seconds() - c) * 1000.0 / n as f64;
    let t = Instant::now();
    for i in 0..n {
        r.render(&animated(i)).expect("frame");
    }
    let readback = t.elapsed().as_secs_f64() * 1000.0 / n as f64;
    let cell = LiveStatsCell::new();
    cell.publish(LiveReport {
        display_p50_ms: Some(150.0),
        display_p99_ms: Some(180.0),
        ..Default::default()
    });
    r.set_hud(Some(HudState::new(true, Some(cell))));
    r.render_only(&animated(0)).expect("HUD warm-up frame");
    let (t, c) = (Instant::now(), cpu_seconds());
    for i in 0..n {
        r.render_only(&animated(i)).expect("frame with HUD");
    }
    let hud_wall = t.elapsed().as_secs_f64() * 1000.0 / n as f64;
    let hud_cpu = (cpu_seconds() - c) * 1000.0 / n as f64;
    eprintln!("adapter: {}", r.gpu().describe());
    Timings {
        msaa: r.renderer().options().sample_count,
        wall,
        cpu,
        readback,
        hud_wall,
        hud_cpu,
    }
}

#[test]
fn render_time_640x480() {
    let avatar = Avatar::load(Avatar::default_path()).expect("avatar asset");
    let mut d = Deformer::new(&avatar);
    let n_cpu = 500;
    let t = Instant::now();
    for i in 0..n_cpu {
        d.apply(&avatar, &animated(i).weights);
    }
    let blend_ms = t.elapsed().as_secs_f64() * 1000.0 / n_cpu as f64;
    println!("viewer perf: blendshapes + normals on the CPU {blend_ms:.3} ms/frame");
    for wanted in [4, 1] {
        let Timings {
            msaa,
            wall,
            cpu,
            readback,
            hud_wall,
            hud_cpu,
        } = measure(&avatar, wanted);
        println!(
            "viewer perf: 640x480 MSAA {msaa}x: {wall:.2} ms/frame wall, {cpu:.2} ms/frame process CPU, \
             {readback:.2} ms/frame wall with RGBA readback; with the HUD shown {hud_wall:.2} ms/frame wall, \
             {hud_cpu:.2} ms/frame process CPU"
        );
        assert!(wall < 500.0, "frame too slow: {wall:.1} ms");
        assert!(
            hud_wall < 500.0,
            "frame with HUD too slow: {hud_wall:.1} ms"
        );
    }
}
