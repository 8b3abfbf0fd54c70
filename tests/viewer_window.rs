//! The viewer window under Xvfb: opens in chroma-key mode, renders, is resized, and is screenshot with
//! ImageMagick's `import -window root`. Needs `Xvfb` and `import` (apt: xvfb imagemagick) and a wgpu
//! adapter (Mesa lavapipe); fails with a clear message when one is missing.
//! The screenshot is kept at `target/viewer-window/screenshot.png`.

use adamesh::arkit::idx;
use adamesh::frame::FaceState;
use adamesh::viewer::window::{self, WindowMode, WindowOptions};
use adamesh::viewer::{Avatar, RgbaImage};
mod common;

use common::xvfb::start_xvfb;
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

fn wait_frames(h: &window::WindowHandle, n: u64, what: &str) {
    let t = Instant::now();
    while h.frames() < n {
        assert!(
            t.elapsed() < Duration::from_secs(60),
            "window stuck before {what}: {} frames",
            h.frames()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn window_chroma_key_resize_and_screenshot() {
    let xvfb = start_xvfb();
    let runtime = tempfile::Builder::new()
        .prefix("xdg")
        .tempdir()
        .expect("tempdir");
    std::fs::set_permissions(
        runtime.path(),
        std::os::unix::fs::PermissionsExt::from_mode(0o700),
    )
    .ok();
    // This test binary holds this one test, so changing the environment races with nothing.
    std::env::set_var("DISPLAY", &xvfb.display);
    std::env::remove_var("WAYLAND_DISPLAY");
    std::env::set_var("XDG_RUNTIME_DIR", runtime.path());

    let out_dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/viewer-window");
    std::fs::create_dir_all(&out_dir).expect("out dir");
    let shot = out_dir.join("screenshot.png");
    let _ = std::fs::remove_file(&shot);

    let avatar = Avatar::load(Avatar::default_path()).expect("avatar asset");
    let options = WindowOptions {
        title: "viewer test".into(),
        width: 400,
        height: 400,
        mode: WindowMode::ChromaKey,
        sample_count: 4,
        max_fps: 240.0,
        ..Default::default()
    };
    let source = Box::new(|t: f64| {
        let mut f = FaceState::NEUTRAL;
        f.weights[idx::JAW_OPEN] = (0.3 + 0.3 * (t * 6.0).sin()) as f32;
        f.head.yaw = (10.0 * (t * 2.0).sin()) as f32;
        f
    });
    let display = xvfb.display.clone();
    let shot_path = shot.clone();
    let (tx, rx) = std::sync::mpsc::channel();
    let stats = window::run(avatar, options, source, move |h| {
        std::thread::spawn(move || {
            let result = std::panic::catch_unwind(|| {
                wait_frames(&h, 5, "the resize");
                let (t, n0) = (Instant::now(), h.frames());
                wait_frames(&h, n0 + 10, "the timing");
                eprintln!(
                    "window 400x400 MSAA 4x under Xvfb: {:.1} ms/frame",
                    t.elapsed().as_secs_f64() * 1000.0 / (h.frames() - n0) as f64
                );
                h.resize(320, 240);
                let n = h.frames();
                wait_frames(&h, n + 10, "the screenshot");
                let st = Command::new("import")
                    .args(["-window", "root"])
                    .arg(format!("PNG32:{}", shot_path.display()))
                    .env("DISPLAY", &display)
                    .status()
                    .unwrap_or_else(|e| {
                        panic!("cannot run import (apt-get install imagemagick): {e}")
                    });
                assert!(st.success(), "import failed: {st}");
            });
            h.stop();
            let _ = tx.send(result.is_ok());
        });
    })
    .unwrap_or_else(|e| panic!("window failed: {e}"));
    assert_eq!(
        rx.recv_timeout(Duration::from_secs(5)),
        Ok(true),
        "controller thread failed"
    );
    eprintln!("window stats: {stats:?}");
    assert!(stats.frames >= 25, "{stats:?}");
    assert!(
        stats.configures >= 2,
        "the resize should reconfigure the surface: {stats:?}"
    );

    let img = RgbaImage::read_png(&shot).expect("screenshot");
    assert_eq!((img.width, img.height), (800, 600));
    // No window manager: the window sits at the top left, now 320x240; the rest of the root is black.
    let green = |p: [u8; 4]| p[1] > 200 && p[0] < 60 && p[2] < 60;
    let skin = |p: [u8; 4]| p[0] > 90 && p[0] > p[1] && p[1] > p[2];
    assert!(
        green(img.pixel(5, 5)) && green(img.pixel(314, 234)),
        "chroma-key background expected"
    );
    assert!(!green(img.pixel(400, 300)), "outside the resized window");
    let mut skin_px = 0;
    for y in 40..200 {
        for x in 100..220 {
            skin_px += usize::from(skin(img.pixel(x, y)));
        }
    }
    assert!(
        skin_px > 3000,
        "the face should be in the middle of the window: {skin_px} skin pixels"
    );
}
