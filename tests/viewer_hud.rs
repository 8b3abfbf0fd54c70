//! The HUD and the overlay's transparency, offscreen (no window, no compositor): the frame handed on has alpha 0
//! and black colour outside the head, the HUD box is translucent and its text pixels land exactly where the CPU
//! mask says, in the transparent, opaque and chroma-key backgrounds. Needs a wgpu adapter (Mesa lavapipe).
//! The images are kept in `target/viewer-hud/`.

use adamesh::frame::FaceState;
use adamesh::live::{LiveReport, LiveStatsCell};
use adamesh::viewer::hud::{HudState, MASK_H, MASK_W};
use adamesh::viewer::{Avatar, Background, OffscreenRenderer, RenderOptions, RgbaImage};
use std::path::{Path, PathBuf};

const W: u32 = 640;
const H: u32 = 480;

fn renderer(background: Background) -> OffscreenRenderer {
    let avatar = Avatar::load(Avatar::default_path()).expect("avatar asset");
    let options = RenderOptions {
        background,
        sample_count: 4,
        ..Default::default()
    };
    OffscreenRenderer::new(avatar, W, H, options)
        .unwrap_or_else(|e| panic!("needs a wgpu adapter (Mesa lavapipe): {e}"))
}

fn out_dir() -> PathBuf {
    let d = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/viewer-hud");
    std::fs::create_dir_all(&d).expect("out dir");
    d
}

fn stats() -> LiveReport {
    LiveReport {
        frames_shown: 500,
        late: 7,
        held: 21,
        dropped: 2,
        latency_samples: 472,
        display_p50_ms: Some(151.2),
        display_p99_ms: Some(188.7),
        ..Default::default()
    }
}

fn is_text(p: [u8; 4]) -> bool {
    p[0] >= 235 && p[1] >= 250 && p[2] >= 235 && p[3] == 255
}

/// Pixel rectangle of the HUD box: (x0, y0, x1, y1), exclusive ends.
fn hud_rect(h: &HudState) -> (u32, u32, u32, u32, u32) {
    let (scale, (x, y)) = h.layout(W, H);
    let (bw, bh) = h.text().box_size();
    (x, y, x + bw * scale, y + bh * scale, scale)
}

#[test]
fn overlay_alpha_is_zero_outside_the_head() {
    let mut r = renderer(Background::Transparent);
    let img = r.render(&FaceState::NEUTRAL).expect("frame");
    img.write_png(out_dir().join("overlay.png")).expect("png");
    let (mut clear, mut opaque, mut edge) = (0usize, 0usize, 0usize);
    for y in 0..H {
        for x in 0..W {
            let p = img.pixel(x, y);
            match p[3] {
                0 => {
                    assert_eq!(p, [0, 0, 0, 0], "alpha 0 must be black at ({x},{y})");
                    clear += 1;
                }
                255 => opaque += 1,
                _ => edge += 1,
            }
        }
    }
    let total = (W * H) as usize;
    eprintln!("overlay: {clear} transparent, {opaque} opaque, {edge} partial of {total}");
    // The corners and the sides are background; the head is opaque in the middle.
    for (x, y) in [
        (0, 0),
        (W - 1, 0),
        (0, H - 1),
        (W - 1, H - 1),
        (5, H / 2),
        (W - 6, H / 2),
    ] {
        assert_eq!(img.pixel(x, y)[3], 0, "({x},{y})");
    }
    assert_eq!(img.pixel(W / 2, H / 2)[3], 255, "head at the centre");
    assert!(clear > total / 4, "mostly transparent: {clear}");
    assert!(opaque > total / 10, "a head: {opaque}");
    // Partial alpha only on the silhouette's anti-aliased edge: far fewer than the opaque pixels.
    assert!(edge < opaque / 10, "partial alpha only at edges: {edge}");
}

#[test]
fn hud_over_transparent_background_matches_the_mask() {
    let mut r = renderer(Background::Transparent);
    let plain = r.render(&FaceState::NEUTRAL).expect("frame");
    let cell = LiveStatsCell::new();
    cell.publish(stats());
    r.set_hud(Some(HudState::new(true, Some(cell))));
    let img = r.render(&FaceState::NEUTRAL).expect("frame with HUD");
    img.write_png(out_dir().join("overlay_hud.png"))
        .expect("png");
    let hud = r.hud_mut().expect("hud");
    assert_eq!(hud.text().line(1), "shown p50 151 p99 189 ms");
    assert_eq!(hud.text().line(2), "late 7 held 21 drop 2");
    let (x0, y0, x1, y1, s) = hud_rect(hud);
    assert_eq!(s, 2, "2x at 640x480");
    let mask = hud.mask().to_vec();
    assert_eq!(mask.len(), (MASK_W * MASK_H) as usize);
    // Every texel of the box, sampled at the centre of its s x s block.
    let (mut text, mut boxed) = (0, 0);
    for y in y0..y1 {
        for x in x0..x1 {
            let (tx, ty) = ((x - x0) / s, (y - y0) / s);
            let p = img.pixel(x, y);
            let m = mask[(ty * MASK_W + tx) as usize];
            if m == 255 {
                assert!(is_text(p), "text texel ({tx},{ty}) at ({x},{y}): {p:?}");
                text += 1;
            } else {
                assert!(!is_text(p), "box texel ({tx},{ty}) at ({x},{y}): {p:?}");
                if plain.pixel(x, y)[3] == 0 {
                    // Over the transparent background: the box's own alpha (0.62) and black.
                    assert!((150..=166).contains(&p[3]) && p[0] < 3, "({x},{y}) {p:?}");
                    boxed += 1;
                }
            }
        }
    }
    assert!(text > 500 && boxed > 5000, "text {text} box {boxed}");
    // Outside the box the frame is what it was without the HUD.
    for y in 0..H {
        for x in 0..W {
            if !(x0..x1).contains(&x) || !(y0..y1).contains(&y) {
                assert_eq!(
                    img.pixel(x, y),
                    plain.pixel(x, y),
                    "({x},{y}) outside the HUD"
                );
            }
        }
    }
    // Hidden: the frame is the plain one again.
    r.hud_mut().expect("hud").set_visible(false);
    assert_eq!(r.render(&FaceState::NEUTRAL).expect("frame"), plain);
}

#[test]
fn hud_over_opaque_and_chroma_key_backgrounds() {
    for (name, bg) in [
        ("normal", Background::default()),
        ("chroma", Background::ChromaKey),
    ] {
        let mut r = renderer(bg);
        let plain = r.render(&FaceState::NEUTRAL).expect("frame");
        r.set_hud(Some(HudState::new(true, None)));
        let img: RgbaImage = r.render(&FaceState::NEUTRAL).expect("frame with HUD");
        img.write_png(out_dir().join(format!("{name}_hud.png")))
            .expect("png");
        let hud = r.hud_mut().expect("hud");
        assert_eq!(hud.text().line(1), "latency: no live pipeline");
        let (x0, y0, x1, y1, _) = hud_rect(hud);
        let mut text = 0;
        for y in y0..y1 {
            for x in x0..x1 {
                let p = img.pixel(x, y);
                assert_eq!(p[3], 255, "{name}: opaque stays opaque");
                if is_text(p) {
                    text += 1;
                } else {
                    let q = plain.pixel(x, y);
                    assert!(
                        p[1] <= q[1],
                        "{name}: the box darkens ({x},{y}) {p:?} vs {q:?}"
                    );
                }
            }
        }
        assert!(text > 300, "{name}: {text} text pixels");
        // Chroma key: the box is not green (it would be keyed out), the rest is.
        if bg == Background::ChromaKey {
            let p = img.pixel(x0 + 1, y0 + 1);
            assert!(p[1] < 200 && p[0] < 10, "box over green: {p:?}");
            assert_eq!(img.pixel(W - 2, H - 2), [0, 255, 0, 255]);
        }
    }
}
