//! The overlay window (transparent, undecorated, always on top) under Xvfb. Xvfb has no compositor, so this
//! checks that the window opens with a transparent-capable surface, renders and is screenshot (by window name)
//! with the face on a dark (alpha 0) background and the HUD (shown from the start) at the top left. Needs
//! `Xvfb`, `import` and a wgpu adapter; fails clearly without them. The alpha handed to the surface is checked
//! by `tests/viewer_window_overlay_alpha.rs` (Vulkan) and `tests/viewer_hud.rs` (offscreen).
//!
//! With lavapipe's Vulkan X11 swapchain a window with the 32-bit ARGB visual that transparency needs stays
//! black under Xvfb (seen with Mesa 22/LLVM 15); the overlay then falls back to wgpu's GL backend by itself,
//! which this test exercises (WGPU_BACKEND is removed).

mod common;

use adamesh::frame::FaceState;
use adamesh::viewer::window::{self, WindowMode, WindowOptions};
use adamesh::viewer::{Avatar, RgbaImage};
use common::xvfb::start_xvfb;
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

#[test]
fn overlay_window_renders() {
    let _ = env_logger::builder().is_test(true).try_init();
    let xvfb = start_xvfb();
    let display = xvfb.display.clone();
    let runtime = tempfile::tempdir().expect("tempdir");
    std::fs::set_permissions(
        runtime.path(),
        std::os::unix::fs::PermissionsExt::from_mode(0o700),
    )
    .ok();
    // This test binary holds this one test, so changing the environment races with nothing.
    std::env::set_var("DISPLAY", &display);
    std::env::remove_var("WAYLAND_DISPLAY");
    std::env::set_var("XDG_RUNTIME_DIR", runtime.path());
    std::env::remove_var("WGPU_BACKEND");
    let shot = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/viewer-window/overlay.png");
    std::fs::create_dir_all(shot.parent().expect("parent")).expect("out dir");
    let _ = std::fs::remove_file(&shot);

    let avatar = Avatar::load(Avatar::default_path()).expect("avatar asset");
    let options = WindowOptions {
        title: "overlay test".into(),
        width: 300,
        height: 300,
        mode: WindowMode::Overlay,
        sample_count: 4,
        max_fps: 240.0,
        hud: true,
        ..Default::default()
    };
    let (shot2, display2) = (shot.clone(), display.clone());
    let result = window::run(
        avatar,
        options,
        Box::new(|_| FaceState::NEUTRAL),
        move |h| {
            std::thread::spawn(move || {
                let t = Instant::now();
                while h.frames() < 10 && t.elapsed() < Duration::from_secs(60) {
                    std::thread::sleep(Duration::from_millis(20));
                }
                let _ = Command::new("import")
                    .args(["-window", "overlay test"])
                    .arg(format!("PNG32:{}", shot2.display()))
                    .env("DISPLAY", &display2)
                    .status();
                h.stop();
            });
        },
    );
    drop(xvfb);
    let stats = result.unwrap_or_else(|e| panic!("overlay window failed: {e}"));
    assert!(stats.frames >= 10, "{stats:?}");
    let img = RgbaImage::read_png(&shot).expect("screenshot (is imagemagick installed?)");
    let corner = img.pixel(3, 3);
    assert!(
        corner[0] < 40 && corner[1] < 40 && corner[2] < 40,
        "transparent background expected: {corner:?}"
    );
    let centre = img.pixel(150, 110);
    assert!(
        centre[0] > 90 && centre[0] > centre[2],
        "face expected at the centre: {centre:?}"
    );
    let white = (6..200)
        .flat_map(|x| (6..37).map(move |y| (x, y)))
        .filter(|&(x, y)| img.pixel(x, y).iter().take(3).all(|&c| c > 220))
        .count();
    assert!(
        white > 150,
        "HUD text at the top left: {white} white pixels"
    );
}
