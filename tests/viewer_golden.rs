//! Offscreen golden images of the avatar at 256x256 (Mesa lavapipe on CI machines).
//!
//! Regenerate the references with `ADAMESH_UPDATE_GOLDEN=1 cargo test --test viewer_golden` and look at them.
//! On a mismatch the rendered image is written to `target/golden-actual/<name>.png`.
//! These tests never skip: without a wgpu adapter they fail and say what to install.

use adamesh::arkit::idx;
use adamesh::frame::FaceState;
use adamesh::viewer::{Avatar, OffscreenRenderer, RenderOptions, RgbaImage};
use std::path::{Path, PathBuf};
use std::sync::{Mutex, OnceLock};

const SIZE: u32 = 256;
/// A pixel differs when a channel differs by more than this.
const CHANNEL_TOLERANCE: u8 = 24;
/// At most this share of pixels may differ.
const MAX_DIFFERING: f64 = 0.005;
/// Mean absolute channel difference allowed.
const MAX_MEAN_ABS: f64 = 1.0;

fn renderer() -> &'static Mutex<OffscreenRenderer> {
    static R: OnceLock<Mutex<OffscreenRenderer>> = OnceLock::new();
    R.get_or_init(|| {
        let avatar = match Avatar::load(Avatar::default_path()) {
            Ok(a) => a,
            Err(e) => panic!("cannot load the avatar asset: {e}"),
        };
        match OffscreenRenderer::new(avatar, SIZE, SIZE, RenderOptions::default()) {
            Ok(r) => {
                eprintln!("viewer_golden: adapter {}", r.gpu().describe());
                Mutex::new(r)
            }
            Err(e) => panic!(
                "viewer golden tests need a wgpu adapter and do not skip. On a machine without a GPU install \
                 Mesa lavapipe (apt-get install mesa-vulkan-drivers libvulkan1). Error: {e}"
            ),
        }
    })
}

fn render(face: &FaceState) -> RgbaImage {
    let mut r = renderer().lock().unwrap_or_else(|e| e.into_inner());
    match r.render(face) {
        Ok(img) => img,
        Err(e) => panic!("offscreen render failed: {e}"),
    }
}

fn golden_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/golden")
}

fn check_golden(name: &str, img: &RgbaImage) {
    let path = golden_dir().join(format!("{name}.png"));
    if std::env::var("ADAMESH_UPDATE_GOLDEN").as_deref() == Ok("1") {
        img.write_png(&path).expect("write golden");
        eprintln!("updated {}", path.display());
        return;
    }
    let want = RgbaImage::read_png(&path).unwrap_or_else(|e| {
        panic!(
            "missing golden {}: {e} (run with ADAMESH_UPDATE_GOLDEN=1)",
            path.display()
        )
    });
    assert_eq!(
        (want.width, want.height),
        (img.width, img.height),
        "{name}: size"
    );
    let mut differing = 0usize;
    let mut sum = 0u64;
    for (a, b) in img.pixels.chunks_exact(4).zip(want.pixels.chunks_exact(4)) {
        let d = a
            .iter()
            .zip(b)
            .map(|(x, y)| x.abs_diff(*y))
            .max()
            .unwrap_or(0);
        differing += usize::from(d > CHANNEL_TOLERANCE);
        sum += a
            .iter()
            .zip(b)
            .map(|(x, y)| u64::from(x.abs_diff(*y)))
            .sum::<u64>();
    }
    let n = (img.width * img.height) as f64;
    let share = differing as f64 / n;
    let mean = sum as f64 / (n * 4.0);
    if share > MAX_DIFFERING || mean > MAX_MEAN_ABS {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/golden-actual");
        let _ = std::fs::create_dir_all(&dir);
        let actual = dir.join(format!("{name}.png"));
        let _ = img.write_png(&actual);
        panic!(
            "{name}: {:.3}% pixels differ by more than {CHANNEL_TOLERANCE}, mean abs diff {mean:.3}; \
             actual image: {}",
            share * 100.0,
            actual.display()
        );
    }
}

/// Share of pixels that differ from the background colour (the corner pixel).
fn coverage(img: &RgbaImage) -> f64 {
    let bg = img.pixel(0, 0);
    let n = img.pixels.chunks_exact(4).filter(|p| **p != bg).count();
    n as f64 / (img.width * img.height) as f64
}

fn changed_pixels(a: &RgbaImage, b: &RgbaImage, x0: u32, y0: u32, x1: u32, y1: u32) -> usize {
    let mut n = 0;
    for y in y0..y1 {
        for x in x0..x1 {
            let (p, q) = (a.pixel(x, y), b.pixel(x, y));
            n += usize::from(p.iter().zip(&q).any(|(u, v)| u.abs_diff(*v) > 24));
        }
    }
    n
}

fn neutral() -> FaceState {
    FaceState::NEUTRAL
}

fn jaw_open() -> FaceState {
    let mut f = FaceState::NEUTRAL;
    f.weights[idx::JAW_OPEN] = 1.0;
    f
}

fn smile_blink() -> FaceState {
    let mut f = FaceState::NEUTRAL;
    f.weights[idx::MOUTH_SMILE_LEFT] = 1.0;
    f.weights[idx::MOUTH_SMILE_RIGHT] = 1.0;
    f.weights[idx::EYE_BLINK_LEFT] = 1.0;
    f.weights[idx::EYE_BLINK_RIGHT] = 1.0;
    f
}

fn yaw20() -> FaceState {
    let mut f = FaceState::NEUTRAL;
    f.head.yaw = 20.0;
    f
}

#[test]
fn golden_neutral() {
    let img = render(&neutral());
    check_golden("neutral", &img);
    let c = coverage(&img);
    assert!(
        (0.2..0.8).contains(&c),
        "the head should fill a good part of the frame: {c:.2}"
    );
}

#[test]
fn golden_jaw_open() {
    let img = render(&jaw_open());
    check_golden("jaw_open", &img);
    let base = render(&neutral());
    // The mouth is in the lower middle of the frame.
    let n = changed_pixels(&img, &base, 88, 130, 168, 230);
    assert!(
        n > 400,
        "jawOpen should change the mouth region: {n} pixels"
    );
}

#[test]
fn golden_smile_blink() {
    let img = render(&smile_blink());
    check_golden("smile_blink", &img);
    let base = render(&neutral());
    let eyes = changed_pixels(&img, &base, 60, 60, 196, 130);
    let mouth = changed_pixels(&img, &base, 60, 130, 196, 220);
    assert!(
        eyes > 40 && mouth > 100,
        "blink and smile: eyes {eyes}, mouth {mouth}"
    );
}

#[test]
fn golden_head_yaw_20() {
    let img = render(&yaw20());
    check_golden("head_yaw_20", &img);
    let base = render(&neutral());
    let n = changed_pixels(&img, &base, 0, 0, SIZE, SIZE);
    assert!(n > 2000, "a 20 degree yaw should move the head: {n} pixels");
}
