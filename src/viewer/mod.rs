//! Avatar viewer: loads the `.amav` head (see `training/adamesh_train/avatar.py`), applies the 52 ARKit
//! blendshapes on the CPU and the head pose in the vertex shader, and renders with wgpu into a window, an
//! offscreen texture (with readback to RGBA/PNG) or a PNG sequence.
//!
//! - [`avatar`]: the file loader ([`Avatar`]).
//! - [`blend`]: CPU blendshapes and normals ([`Deformer`]).
//! - [`camera`]: the head framing.
//! - [`render`]: [`AvatarRenderer`], which draws into any `wgpu::TextureView`.
//! - [`offscreen`]: headless device, render-to-texture and readback ([`OffscreenRenderer`], [`RgbaImage`]).
//! - [`headless`]: PNG sequences.
//! - [`window`]: a winit window (normal, overlay, chroma key).
//! - [`surface`]: the window's surface acquire / resize state machine (lost, outdated, zero-size).
//! - [`hud`]: the HUD (fps, capture -> shown latency, late frames), drawn from the live report snapshots
//!   ([`crate::live::LiveReport`]) it reads;
//!   [`hud_font`]: its 5x7 ASCII bitmap font.
//!
//! ```no_run
//! use adamesh::frame::FaceState;
//! use adamesh::viewer::{Avatar, OffscreenRenderer, RenderOptions};
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let avatar = Avatar::load(Avatar::default_path())?;
//! let mut r = OffscreenRenderer::new(avatar, 256, 256, RenderOptions::default())?;
//! let mut face = FaceState::NEUTRAL;
//! face.weights[adamesh::arkit::idx::JAW_OPEN] = 0.8;
//! face.head.yaw = 15.0;
//! r.render(&face)?.write_png("face.png")?;
//! # Ok(())
//! # }
//! ```
//!
//! Tests: `tests/viewer_golden.rs` (golden PNGs in `tests/golden/`, regenerate with `ADAMESH_UPDATE_GOLDEN=1`),
//! `tests/viewer_headless.rs`, `tests/viewer_window.rs` and `tests/viewer_window_overlay.rs` (Xvfb),
//! `tests/viewer_perf.rs` (timings; `--release --nocapture`), `tests/viewer_hud.rs` (HUD and overlay alpha,
//! offscreen), `tests/viewer_live_stats.rs` (the live loop feeds the HUD's snapshot),
//! `tests/viewer_window_overlay_alpha.rs` (Xvfb, Vulkan: the alpha handed to the overlay surface) and
//! `tests/viewer_window_resize.rs` (Xvfb: resizes, 1x1, hide / show, HUD toggle, capture).

pub mod avatar;
pub mod blend;
pub mod camera;
pub mod headless;
pub mod hud;
pub mod hud_font;
pub mod offscreen;
pub mod render;
pub mod surface;
pub mod window;

pub use avatar::{Avatar, AvatarError, Material};
pub use blend::Deformer;
pub use camera::Camera;
pub use hud::{Hud, HudState};
pub use offscreen::{Gpu, OffscreenError, OffscreenRenderer, RgbaImage};
pub use render::{AvatarRenderer, Background, RenderError, RenderOptions};
pub use window::{WindowError, WindowHandle, WindowMode, WindowOptions, WindowStats};
