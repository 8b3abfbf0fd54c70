//! `viewer::headless::render_png_sequence`: numbered PNGs of the right size, one per frame.

use adamesh::arkit::idx;
use adamesh::frame::FaceState;
use adamesh::viewer::headless::render_png_sequence;
use adamesh::viewer::{Avatar, RgbaImage};

#[test]
fn png_sequence_has_one_image_per_frame() {
    let avatar = Avatar::load(Avatar::default_path()).expect("avatar asset");
    let frames: Vec<FaceState> = (0..3)
        .map(|i| {
            let mut f = FaceState::NEUTRAL;
            f.weights[idx::JAW_OPEN] = i as f32 * 0.5;
            f
        })
        .collect();
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("seq");
    let paths = render_png_sequence(&avatar, &frames, &out, 96, 64)
        .unwrap_or_else(|e| panic!("needs a wgpu adapter (Mesa lavapipe): {e}"));
    assert_eq!(paths.len(), 3);
    let imgs: Vec<RgbaImage> = paths
        .iter()
        .map(|p| {
            assert!(p.starts_with(&out), "{}", p.display());
            RgbaImage::read_png(p).expect("png")
        })
        .collect();
    assert_eq!(
        paths[2].file_name().and_then(|n| n.to_str()),
        Some("frame_000002.png")
    );
    for img in &imgs {
        assert_eq!(
            (img.width, img.height, img.pixels.len()),
            (96, 64, 96 * 64 * 4)
        );
    }
    assert_ne!(imgs[0], imgs[2], "jawOpen 0 and 1 must differ");
}
