//! The overlay window's alpha as handed to the surface, under Xvfb on wgpu's Vulkan backend (lavapipe): the
//! surface is configured with a transparent (pre- or post-multiplied) alpha mode, and the presented frame, read
//! back with `WindowHandle::capture`, has alpha 0 and black outside the head, opaque alpha on the face and the
//! HUD's translucent box (alpha 0.62). No compositor is involved: whether a desktop compositor blends the window
//! over the desktop is not checked (Xvfb has none). Vulkan is forced (`WGPU_BACKEND=vulkan` unless set) because
//! wgpu's GL backend, which the overlay falls back to on lavapipe for a visible X11 window, offers only an opaque
//! alpha mode and no copy-source surfaces; lavapipe's Vulkan ARGB window itself stays black on screen under
//! Xvfb (see `tests/viewer_window_overlay.rs`), so this test reads the frame back instead of a screenshot.
//! Needs `Xvfb` and a Vulkan adapter (Mesa lavapipe); fails clearly without them.

mod common;

use adamesh::frame::FaceState;
use adamesh::viewer::hud::HudState;
use adamesh::viewer::window::{self, WindowMode, WindowOptions};
use adamesh::viewer::Avatar;
use common::xvfb::start_xvfb;
use std::path::Path;
use std::time::{Duration, Instant};

#[test]
fn overlay_window_hands_transparent_pixels_to_the_surface() {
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
    if std::env::var_os("WGPU_BACKEND").is_none() {
        std::env::set_var("WGPU_BACKEND", "vulkan");
    }
    let shot =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("target/viewer-window/overlay_capture.png");
    std::fs::create_dir_all(shot.parent().expect("parent")).expect("out dir");
    let _ = std::fs::remove_file(&shot);

    let avatar = Avatar::load(Avatar::default_path()).expect("avatar asset");
    let options = WindowOptions {
        title: "overlay alpha test".into(),
        width: 300,
        height: 300,
        mode: WindowMode::Overlay,
        sample_count: 4,
        max_fps: 240.0,
        hud: true,
        stats: None,
        allow_capture: true,
        ..Default::default()
    };
    let (cap_tx, cap_rx) = std::sync::mpsc::channel();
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
                let _ = cap_tx.send(h.capture(Duration::from_secs(20)));
                h.stop();
            });
        },
    );
    drop(xvfb);
    let stats = result.unwrap_or_else(|e| panic!("overlay window failed: {e}"));
    eprintln!("overlay window: {stats:?}");
    assert!(stats.frames >= 10, "{stats:?}");
    assert!(
        matches!(
            stats.alpha_mode,
            wgpu::CompositeAlphaMode::PreMultiplied | wgpu::CompositeAlphaMode::PostMultiplied
        ),
        "a transparent alpha mode: {stats:?}"
    );
    let cap = cap_rx
        .recv()
        .expect("controller")
        .unwrap_or_else(|e| panic!("capture: {e}"));
    cap.write_png(&shot).expect("png");
    assert_eq!((cap.width, cap.height), (300, 300));
    for (x, y) in [(299, 299), (299, 0), (0, 299), (3, 150), (296, 150)] {
        assert_eq!(cap.pixel(x, y), [0, 0, 0, 0], "transparent at ({x},{y})");
    }
    assert_eq!(cap.pixel(150, 150)[3], 255, "opaque face");
    // The HUD box (1x at 300x300, from (6,6)): translucent black where it covers the background.
    let hud = HudState::new(true, None);
    let (_, (bx, by)) = hud.layout(300, 300);
    let a = cap.pixel(bx + 1, by + 1)[3];
    assert!((150..=166).contains(&a), "HUD box alpha {a}");
    let clear = cap.pixels.chunks_exact(4).filter(|p| p[3] == 0).count();
    assert!(clear > 300 * 300 / 4, "mostly transparent: {clear}");
}
