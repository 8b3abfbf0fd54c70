//! Render time per frame at 640x480 offscreen (prints the numbers; run with `--nocapture` to see them).
//! Fails only on gross slowness (lavapipe on 2 shared CPU cores is the reference machine).

use adamesh::arkit::idx;
use adamesh::frame::FaceState;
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

#[test]
fn render_time_640x480() {
    let avatar = Avatar::load(Avatar::default_path()).expect("avatar asset");

    // CPU blendshapes alone.
    let mut d = Deformer::new(&avatar);
    let n_cpu = 200;
    let t = Instant::now();
    for i in 0..n_cpu {
        d.apply(&avatar, &animated(i).weights);
    }
    let cpu_ms = t.elapsed().as_secs_f64() * 1000.0 / n_cpu as f64;

    let mut r = match OffscreenRenderer::new(avatar, 640, 480, RenderOptions::default()) {
        Ok(r) => r,
        Err(e) => panic!("needs a wgpu adapter (Mesa lavapipe): {e}"),
    };
    r.render(&animated(0)).expect("warm-up frame");
    let n = 60;
    let t = Instant::now();
    for i in 0..n {
        r.render_only(&animated(i)).expect("frame");
    }
    let render_ms = t.elapsed().as_secs_f64() * 1000.0 / n as f64;
    let t = Instant::now();
    for i in 0..n {
        r.render(&animated(i)).expect("frame");
    }
    let readback_ms = t.elapsed().as_secs_f64() * 1000.0 / n as f64;
    println!(
        "viewer perf on {}: 640x480 MSAA {}x: blendshapes+normals {cpu_ms:.3} ms, frame {render_ms:.2} ms, \
         frame with RGBA readback {readback_ms:.2} ms",
        r.gpu().describe(),
        r.renderer().options().sample_count
    );
    assert!(render_ms < 250.0, "frame too slow: {render_ms:.1} ms");
}
