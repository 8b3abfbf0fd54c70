//! `adamesh live --overlay` is transparent through a compositor: under Xvfb (24-bit, with the Composite
//! extension) and Debian's `xcompmgr`, a window with a red/blue checkerboard lies below the overlay; a
//! screenshot of the screen (`import -window root`) must show that checkerboard unchanged everywhere in the
//! overlay's area except the head, and the head where it is. Also: the overlay starts without the warning that
//! the surface has no transparent alpha mode (on lavapipe the overlay renders through wgpu's GL backend, which
//! reports only an opaque mode, yet its ARGB visual carries the alpha). Needs `Xvfb`, `xcompmgr`, ImageMagick
//! (`display`, `import`) and `xwininfo` (scripts/apt-packages.txt, scripts/apt-packages.d/overlay.txt); fails
//! clearly without them.

mod common;

use adamesh::viewer::RgbaImage;
use common::xvfb::start_xvfb_with;
use common::*;
use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// A child process killed on drop.
struct Killed(Child);

impl Drop for Killed {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn spawn(what: &str, cmd: &mut Command) -> Killed {
    Killed(
        cmd.stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap_or_else(|e| {
                panic!("cannot start {what} (see scripts/apt-packages.d/overlay.txt): {e}")
            }),
    )
}

/// The geometry (x, y, width, height) of the window named `name`, once it is mapped.
fn window_geometry(display: &str, name: &str, limit: Duration) -> (u32, u32, u32, u32) {
    let t = Instant::now();
    loop {
        let out = Command::new("xwininfo")
            .args(["-name", name])
            .env("DISPLAY", display)
            .output()
            .expect("xwininfo (x11-utils)");
        let text = String::from_utf8_lossy(&out.stdout);
        let field = |k: &str| {
            text.lines()
                .find_map(|l| l.trim().strip_prefix(k))
                .and_then(|v| v.trim().parse::<u32>().ok())
        };
        let viewable = text.contains("Map State: IsViewable");
        if let (true, Some(x), Some(y), Some(w), Some(h)) = (
            viewable,
            field("Absolute upper-left X:"),
            field("Absolute upper-left Y:"),
            field("Width:"),
            field("Height:"),
        ) {
            return (x, y, w, h);
        }
        assert!(
            t.elapsed() < limit,
            "no mapped window {name:?} within {limit:?}"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
}

fn screenshot(display: &str, path: &Path) -> RgbaImage {
    let st = Command::new("import")
        .args(["-window", "root"])
        .arg(format!("PNG32:{}", path.display()))
        .env("DISPLAY", display)
        .status()
        .expect("import (imagemagick)");
    assert!(st.success(), "import failed");
    RgbaImage::read_png(path).expect("screenshot")
}

#[test]
fn overlay_shows_the_window_below_around_the_head() {
    let xvfb = start_xvfb_with(&["+extension", "Composite"]);
    let display = xvfb.display.clone();
    let dir = tempfile::tempdir().unwrap();
    let runtime = dir.path().join("runtime");
    std::fs::create_dir(&runtime).unwrap();
    std::fs::set_permissions(
        &runtime,
        std::os::unix::fs::PermissionsExt::from_mode(0o700),
    )
    .unwrap();
    let _compositor = spawn(
        "xcompmgr",
        Command::new("xcompmgr").env("DISPLAY", &display),
    );

    // The window below: a red/blue checkerboard of 16-pixel squares covering the screen.
    let (sw, sh) = (800u32, 600u32);
    let mut pixels = Vec::with_capacity((sw * sh * 4) as usize);
    for y in 0..sh {
        for x in 0..sw {
            let red = ((x / 16) + (y / 16)) % 2 == 0;
            pixels.extend_from_slice(if red {
                &[220, 30, 30, 255]
            } else {
                &[30, 30, 220, 255]
            });
        }
    }
    let pattern = dir.path().join("checker.png");
    RgbaImage {
        width: sw,
        height: sh,
        pixels,
    }
    .write_png(&pattern)
    .unwrap();
    let _below = spawn(
        "display (imagemagick)",
        Command::new("display")
            .args(["-geometry", "+0+0", "-title", "below"])
            .arg(&pattern)
            .env("DISPLAY", &display),
    );
    window_geometry(&display, "below", Duration::from_secs(20));
    std::thread::sleep(Duration::from_millis(500));
    let before = screenshot(&display, &dir.path().join("before.png"));
    assert_eq!(
        before.pixel(5, 5)[..3],
        [220, 30, 30],
        "the checkerboard is on screen"
    );

    let mut live = Command::new(env!("CARGO_BIN_EXE_adamesh"));
    live.args([
        "--models",
        fixture_models().to_str().unwrap(),
        "live",
        "--overlay",
        "--wav",
    ])
    .arg(demo_wav())
    .args(["--duration", "20"])
    .env("DISPLAY", &display)
    .env("XDG_RUNTIME_DIR", &runtime)
    .env_remove("WAYLAND_DISPLAY")
    .env_remove("WGPU_BACKEND")
    .env("RUST_LOG", "warn")
    .stdout(Stdio::null())
    .stderr(Stdio::piped());
    // Not killed: stopped with Ctrl-C (SIGINT) after the screenshot, or by --duration when an assertion fails.
    let live = live.spawn().expect("adamesh");
    let (wx, wy, ww, wh) = window_geometry(&display, "AdaMesh Live", Duration::from_secs(60));
    // Frames are being presented once the head shows (the window may map before its first frame).
    let shots = dir.path().join("after.png");
    let t = Instant::now();
    let after = loop {
        std::thread::sleep(Duration::from_millis(500));
        let a = screenshot(&display, &shots);
        let (cx, cy) = (wx + ww / 2, wy + wh / 2);
        if a.pixel(cx, cy) != before.pixel(cx, cy) || t.elapsed() > Duration::from_secs(15) {
            break a;
        }
    };
    // SAFETY: kill(2) on our own child's pid; no memory is involved.
    unsafe { libc::kill(live.id() as libc::pid_t, libc::SIGINT) };
    let out = live.wait_with_output().expect("adamesh ends");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    let _ = std::fs::copy(
        &shots,
        Path::new(env!("CARGO_MANIFEST_DIR")).join("target/overlay_transparency.png"),
    );

    // Pixels of the overlay's area that differ from the window below: the head, near the middle.
    let (mut differ, mut min_x, mut max_x, mut min_y) = (0u64, u32::MAX, 0u32, u32::MAX);
    for y in wy..wy + wh {
        for x in wx..wx + ww {
            if after.pixel(x, y)[..3] != before.pixel(x, y)[..3] {
                differ += 1;
                min_x = min_x.min(x - wx);
                max_x = max_x.max(x - wx);
                min_y = min_y.min(y - wy);
            }
        }
    }
    let area = u64::from(ww) * u64::from(wh);
    assert!(
        differ > area / 20,
        "the head is not drawn: {differ} of {area} pixels differ from the window below"
    );
    assert!(
        differ < area / 2,
        "the background is not transparent: {differ} of {area} pixels differ from the window below"
    );
    // Outside the head's columns (the outer fifth on each side) the window below shows exactly.
    assert!(
        min_x > ww / 5 && max_x < ww - ww / 5,
        "pixels outside the head differ from the window below (columns {min_x}..={max_x} of {ww})"
    );
    assert!(
        min_y > wh / 16,
        "pixels above the head differ from the window below (from row {min_y} of {wh})"
    );
    let centre = after.pixel(wx + ww / 2, wy + wh / 2);
    assert_ne!(
        centre[..3],
        before.pixel(wx + ww / 2, wy + wh / 2)[..3],
        "the head covers the centre"
    );
    assert!(
        !err.contains("no transparent alpha mode"),
        "the overlay warns of an opaque background: {err}"
    );
    drop(xvfb);
}
