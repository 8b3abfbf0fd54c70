//! The viewer window under Xvfb through resizes (several sizes, down to 1x1), being hidden and shown again
//! (unmapped / mapped) and HUD toggles: rendering must continue after each step, the surface must be
//! reconfigured for each new size, and a final screenshot (ImageMagick `import -window root`) must show the
//! chroma-key background, the face and the HUD text, as must the last frame read back from the surface
//! (`WindowHandle::capture`, where the surface can be copied from). Needs `Xvfb`, `import` and a wgpu adapter (lavapipe).
//! X11 does not allow a 0x0 window; the zero-size path is covered by `viewer::surface`'s unit tests.
//! The screenshot is kept at `target/viewer-window/resize.png`.

mod common;

use adamesh::frame::FaceState;
use adamesh::viewer::window::{self, WindowHandle, WindowMode, WindowOptions};
use adamesh::viewer::{Avatar, RgbaImage};
use common::xvfb::start_xvfb;
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

fn wait_until(what: &str, mut ok: impl FnMut() -> bool) {
    let t = Instant::now();
    while !ok() {
        assert!(
            t.elapsed() < Duration::from_secs(60),
            "window stuck: {what}"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

fn more_frames(h: &WindowHandle, n: u64, what: &str) {
    let start = h.frames();
    wait_until(&format!("{what} ({start} frames)"), || {
        h.frames() >= start + n
    });
}

#[test]
fn window_survives_resizes_hiding_and_hud_toggles() {
    let _ = env_logger::builder().is_test(true).try_init();
    let xvfb = start_xvfb();
    let runtime = tempfile::tempdir().expect("tempdir");
    std::fs::set_permissions(
        runtime.path(),
        std::os::unix::fs::PermissionsExt::from_mode(0o700),
    )
    .ok();
    // This test binary holds this one test, so changing the environment races with nothing.
    std::env::set_var("DISPLAY", &xvfb.display);
    std::env::remove_var("WAYLAND_DISPLAY");
    std::env::set_var("XDG_RUNTIME_DIR", runtime.path());
    let shot = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/viewer-window/resize.png");
    std::fs::create_dir_all(shot.parent().expect("parent")).expect("out dir");
    let _ = std::fs::remove_file(&shot);

    let avatar = Avatar::load(Avatar::default_path()).expect("avatar asset");
    let options = WindowOptions {
        title: "resize test".into(),
        width: 400,
        height: 300,
        mode: WindowMode::ChromaKey,
        sample_count: 1,
        max_fps: 240.0,
        hud: true,
        stats: None,
        allow_capture: true,
        ..Default::default()
    };
    let sizes = [
        (640, 480),
        (1, 1),
        (200, 150),
        (1, 1),
        (500, 375),
        (320, 240),
    ];
    let display = xvfb.display.clone();
    let shot_path = shot.clone();
    let (tx, rx) = std::sync::mpsc::channel();
    let (cap_tx, cap_rx) = std::sync::mpsc::channel();
    let stats = window::run(
        avatar,
        options,
        Box::new(|_| FaceState::NEUTRAL),
        move |h| {
            std::thread::spawn(move || {
                let result = std::panic::catch_unwind(|| {
                    more_frames(&h, 5, "first frames");
                    assert!(h.hud_visible(), "--hud: shown from the start");
                    for (w, hh) in sizes {
                        h.resize(w, hh);
                        more_frames(&h, 5, &format!("after the resize to {w}x{hh}"));
                    }
                    h.set_visible(false);
                    std::thread::sleep(Duration::from_millis(300));
                    h.set_visible(true);
                    more_frames(&h, 5, "after hiding and showing");
                    h.toggle_hud();
                    wait_until("HUD hidden", || !h.hud_visible());
                    more_frames(&h, 3, "with the HUD hidden");
                    h.toggle_hud();
                    wait_until("HUD shown", || h.hud_visible());
                    // Let the HUD refresh (every 0.25 s) and a few frames land.
                    std::thread::sleep(Duration::from_millis(400));
                    more_frames(&h, 5, "before the screenshot");
                    let st = Command::new("import")
                        .args(["-window", "root"])
                        .arg(format!("PNG32:{}", shot_path.display()))
                        .env("DISPLAY", &display)
                        .status()
                        .unwrap_or_else(|e| {
                            panic!("cannot run import (apt-get install imagemagick): {e}")
                        });
                    assert!(st.success(), "import failed: {st}");
                    let _ = cap_tx.send(h.capture(Duration::from_secs(20)));
                });
                h.stop();
                let _ = tx.send(result.is_ok());
            });
        },
    )
    .unwrap_or_else(|e| panic!("window failed: {e}"));
    assert_eq!(
        rx.recv_timeout(Duration::from_secs(5)),
        Ok(true),
        "controller thread failed"
    );
    eprintln!("window stats: {stats:?}");
    assert!(
        stats.configures >= sizes.len() as u64,
        "each new size reconfigures: {stats:?}"
    );

    let img = RgbaImage::read_png(&shot).expect("screenshot");
    // No window manager: the window sits at the top left, now 320x240; the rest of the root is black.
    let green = |p: [u8; 4]| p[1] > 200 && p[0] < 60 && p[2] < 60;
    let skin = |p: [u8; 4]| p[0] > 90 && p[0] > p[1] && p[1] > p[2];
    let white = |p: [u8; 4]| p[0] > 220 && p[1] > 220 && p[2] > 220;
    assert!(green(img.pixel(316, 236)), "chroma key at the bottom right");
    assert!(!green(img.pixel(330, 250)), "outside the window");
    let count = |x0: u32, x1: u32, y0: u32, y1: u32, f: &dyn Fn([u8; 4]) -> bool| {
        (y0..y1)
            .flat_map(|y| (x0..x1).map(move |x| (x, y)))
            .filter(|&(x, y)| f(img.pixel(x, y)))
            .count()
    };
    let skin_px = count(100, 220, 60, 220, &skin);
    assert!(skin_px > 3000, "the face after the resizes: {skin_px}");
    // The HUD box at the top left (1x at 320x240): white text on a darkened box, not green.
    let text_px = count(6, 200, 6, 37, &white);
    assert!(text_px > 150, "HUD text pixels: {text_px}");
    assert!(!green(img.pixel(7, 7)), "HUD box over the background");

    // The window's own last frame: same size, background, face and HUD. Surfaces that cannot be copied from
    // (wgpu's GL backend) say so; lavapipe's Vulkan surfaces can.
    match cap_rx.recv().expect("capture reply") {
        Ok(cap) => {
            assert_eq!((cap.width, cap.height), (320, 240));
            assert_eq!(cap.pixel(316, 236), [0, 255, 0, 255], "chroma key");
            let skin = (60..220)
                .flat_map(|y| (100..220).map(move |x| (x, y)))
                .filter(|&(x, y)| skin(cap.pixel(x, y)))
                .count();
            assert!(skin > 3000, "face in the captured frame: {skin}");
            assert!(!green(cap.pixel(7, 7)), "HUD box in the captured frame");
        }
        Err(e) => {
            assert!(
                e.contains("cannot be read back"),
                "capture failed for another reason: {e}"
            );
            eprintln!("capture not available on this surface: {e}");
        }
    }
}
