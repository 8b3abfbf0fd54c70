//! The heads-up display: the window's measured render rate, the live pipeline's capture -> shown latency
//! (p50/p99) and its late, held and dropped frame counts, drawn at the top left over the avatar.
//!
//! - Its numbers: [`LiveReport`] snapshots (plain `Copy` data) that the live loop publishes into a
//!   [`LiveStatsCell`] (see [`crate::live::report`]); the render thread copies the newest out when it refreshes
//!   the text. Neither side waits for the other beyond a copy.
//! - [`HudState`]: the CPU side, testable without a GPU: an fps meter, the text (formatted into fixed buffers,
//!   no allocation) and its 8-bit mask (5x7 glyphs from [`super::hud_font`]), refreshed at most every
//!   [`REFRESH_PERIOD`].
//! - [`Hud`]: the state plus its GPU side: the mask lives in a small `R8Unorm` texture, uploaded only when the
//!   text changed, and one quad (`shaders/hud.wgsl`) is drawn over the resolved frame with premultiplied
//!   alpha, so it shows in every background mode (opaque, chroma key, transparent overlay).

use super::hud_font::{self, GLYPH_H, GLYPH_W};
use crate::live::report::{LiveReport, LiveStatsCell};
use std::fmt::Write as _;
use std::sync::Arc;

const SHADER: &str = include_str!("../../shaders/hud.wgsl");

/// Text columns and rows of the HUD.
pub const COLS: usize = 32;
pub const ROWS: usize = 3;
const CELL_W: u32 = GLYPH_W + 1;
const CELL_H: u32 = GLYPH_H + 2;
/// Box padding around the text, in mask texels.
const PAD: u32 = 3;
/// Mask size in texels (the whole text area; the box drawn is trimmed to the longest line).
pub const MASK_W: u32 = COLS as u32 * CELL_W - 1 + 2 * PAD;
pub const MASK_H: u32 = ROWS as u32 * CELL_H - 2 + 2 * PAD;
/// Distance of the box from the target's top-left corner, in target pixels (times the scale).
const MARGIN: u32 = 6;
/// How often the HUD text is refreshed (seconds).
pub const REFRESH_PERIOD: f64 = 0.25;
/// The fps is measured over the last this many refresh periods.
const FPS_MARKS: usize = 5;

/// Presented frames per second over the last second or so (fixed storage).
#[derive(Debug, Clone)]
pub struct FpsMeter {
    frames: u64,
    /// (time, frames) at the last refreshes, oldest first once full.
    marks: [(f64, u64); FPS_MARKS],
    len: usize,
    head: usize,
}

impl Default for FpsMeter {
    fn default() -> Self {
        FpsMeter {
            frames: 0,
            marks: [(0.0, 0); FPS_MARKS],
            len: 0,
            head: 0,
        }
    }
}

impl FpsMeter {
    pub fn frame(&mut self) {
        self.frames += 1;
    }

    /// Records a mark at `now` and returns the rate since the oldest mark kept (None with fewer than two marks
    /// or no time between them).
    pub fn mark(&mut self, now: f64) -> Option<f64> {
        self.marks[self.head] = (now, self.frames);
        self.head = (self.head + 1) % FPS_MARKS;
        self.len = (self.len + 1).min(FPS_MARKS);
        let oldest = self.marks[(self.head + FPS_MARKS - self.len) % FPS_MARKS];
        let dt = now - oldest.0;
        (self.len >= 2 && dt > 0.0).then(|| (self.frames - oldest.1) as f64 / dt)
    }
}

/// The HUD text: [`ROWS`] lines of at most [`COLS`] ASCII characters, in fixed buffers.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct HudText {
    lines: [[u8; COLS]; ROWS],
    lens: [usize; ROWS],
}

impl Default for HudText {
    fn default() -> Self {
        HudText {
            lines: [[b' '; COLS]; ROWS],
            lens: [0; ROWS],
        }
    }
}

/// `fmt::Write` into one fixed line; what does not fit is cut.
struct LineWriter<'a> {
    buf: &'a mut [u8; COLS],
    len: &'a mut usize,
}

impl std::fmt::Write for LineWriter<'_> {
    fn write_str(&mut self, s: &str) -> std::fmt::Result {
        for b in s.bytes() {
            if *self.len < COLS {
                self.buf[*self.len] = if b.is_ascii() { b } else { b'?' };
                *self.len += 1;
            }
        }
        Ok(())
    }
}

impl HudText {
    /// Line `i` as text.
    pub fn line(&self, i: usize) -> &str {
        std::str::from_utf8(&self.lines[i][..self.lens[i]]).unwrap_or("")
    }

    /// The longest line's length in characters.
    pub fn columns(&self) -> usize {
        self.lens.iter().copied().max().unwrap_or(0)
    }

    fn writer(&mut self, i: usize) -> LineWriter<'_> {
        self.lens[i] = 0;
        LineWriter {
            buf: &mut self.lines[i],
            len: &mut self.lens[i],
        }
    }

    /// Formats the three lines (no allocation). `stats`: None when the window has no live pipeline,
    /// Some(None) before its first snapshot.
    pub fn format(&mut self, fps: Option<f64>, stats: Option<Option<LiveReport>>) {
        // Writing into a LineWriter cannot fail (it truncates).
        let mut w = self.writer(0);
        let _ = match fps {
            Some(f) => write!(w, "fps {f:.1}"),
            None => write!(w, "fps -"),
        };
        let mut w = self.writer(1);
        let _ = match stats {
            None => write!(w, "latency: no live pipeline"),
            Some(None) => write!(w, "shown p50 - p99 - ms"),
            Some(Some(s)) => match (s.display_p50_ms, s.display_p99_ms) {
                (Some(p50), Some(p99)) => write!(w, "shown p50 {p50:.0} p99 {p99:.0} ms"),
                _ => write!(w, "shown p50 - p99 - ms"),
            },
        };
        let mut w = self.writer(2);
        let _ = match stats {
            Some(Some(s)) => write!(w, "late {} held {} drop {}", s.late, s.held, s.dropped),
            _ => write!(w, "late - held - drop -"),
        };
    }

    /// Draws the text into `mask` ([`MASK_W`] x [`MASK_H`], row-major): 255 on glyph pixels, 0 elsewhere.
    pub fn rasterize(&self, mask: &mut [u8]) {
        mask.fill(0);
        for (row, (line, &len)) in self.lines.iter().zip(&self.lens).enumerate() {
            for (col, &c) in line[..len].iter().enumerate() {
                let x0 = PAD + col as u32 * CELL_W;
                let y0 = PAD + row as u32 * CELL_H;
                let g = hud_font::glyph(c);
                for (gy, bits) in g.iter().enumerate() {
                    let base = ((y0 + gy as u32) * MASK_W + x0) as usize;
                    for gx in 0..GLYPH_W {
                        if bits & (0x10 >> gx) != 0 {
                            if let Some(p) = mask.get_mut(base + gx as usize) {
                                *p = 255;
                            }
                        }
                    }
                }
            }
        }
    }

    /// Size of the box around the text, in mask texels.
    pub fn box_size(&self) -> (u32, u32) {
        let cols = self.columns().max(1) as u32;
        (cols * CELL_W - 1 + 2 * PAD, MASK_H)
    }
}

/// The CPU side of the HUD: visibility, fps, text and mask. No GPU, no allocation after creation.
#[derive(Debug)]
pub struct HudState {
    visible: bool,
    stats: Option<Arc<LiveStatsCell>>,
    fps: FpsMeter,
    text: HudText,
    mask: Vec<u8>,
    next_refresh: f64,
    /// The mask changed since the GPU copy was made.
    dirty: bool,
    refreshes: u64,
}

impl HudState {
    /// `stats`: the live pipeline's snapshot cell (None: the latency lines say there is none).
    pub fn new(visible: bool, stats: Option<Arc<LiveStatsCell>>) -> Self {
        HudState {
            visible,
            stats,
            fps: FpsMeter::default(),
            text: HudText::default(),
            mask: vec![0; (MASK_W * MASK_H) as usize],
            next_refresh: f64::NEG_INFINITY,
            dirty: true,
            refreshes: 0,
        }
    }

    pub fn visible(&self) -> bool {
        self.visible
    }

    pub fn set_visible(&mut self, visible: bool) {
        if visible && !self.visible {
            // Show fresh numbers at once.
            self.next_refresh = f64::NEG_INFINITY;
        }
        self.visible = visible;
    }

    pub fn toggle(&mut self) {
        self.set_visible(!self.visible);
    }

    /// Counts one presented frame (for the fps; counted while hidden too).
    pub fn frame_presented(&mut self) {
        self.fps.frame();
    }

    /// Refreshes the text and mask if [`REFRESH_PERIOD`] has passed at `now` (seconds); true if the mask
    /// changed. The fps is measured even while hidden; the text is formatted only while visible.
    pub fn refresh(&mut self, now: f64) -> bool {
        if now < self.next_refresh {
            return false;
        }
        self.next_refresh = now + REFRESH_PERIOD;
        let fps = self.fps.mark(now);
        if !self.visible {
            return false;
        }
        self.refreshes += 1;
        let before = self.text.clone();
        let stats = self.stats.as_ref().map(|c| c.latest());
        self.text.format(fps, stats);
        if self.text != before || self.refreshes == 1 {
            self.text.rasterize(&mut self.mask);
            self.dirty = true;
        }
        self.dirty
    }

    pub fn text(&self) -> &HudText {
        &self.text
    }

    pub fn mask(&self) -> &[u8] {
        &self.mask
    }

    /// Integer scale and top-left corner of the box for a `width` x `height` target: 2x and more on large
    /// targets, never wider than the target allows (down to 1x).
    pub fn layout(&self, width: u32, height: u32) -> (u32, (u32, u32)) {
        let (bw, bh) = self.text.box_size();
        let mut scale = (width / 320).min(height / 240).clamp(1, 4);
        while scale > 1 && (bw + 2 * MARGIN) * scale > width {
            scale -= 1;
        }
        let _ = bh;
        (scale, (MARGIN * scale, MARGIN * scale))
    }
}

#[repr(C)]
#[derive(Clone, Copy, PartialEq, bytemuck::Pod, bytemuck::Zeroable)]
struct Uniforms {
    origin_scale: [f32; 4],
    target_box: [f32; 4],
}

/// The HUD with its GPU resources. Create once per device and target format.
pub struct Hud {
    pub state: HudState,
    pipeline: wgpu::RenderPipeline,
    bind_group: wgpu::BindGroup,
    uniforms: wgpu::Buffer,
    texture: wgpu::Texture,
    last_uniforms: Option<Uniforms>,
}

impl Hud {
    pub fn new(device: &wgpu::Device, format: wgpu::TextureFormat, state: HudState) -> Hud {
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("hud.wgsl"),
            source: wgpu::ShaderSource::Wgsl(SHADER.into()),
        });
        let bgl = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("hud"),
            entries: &[
                wgpu::BindGroupLayoutEntry {
                    binding: 0,
                    visibility: wgpu::ShaderStages::VERTEX_FRAGMENT,
                    ty: wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Uniform,
                        has_dynamic_offset: false,
                        min_binding_size: None,
                    },
                    count: None,
                },
                wgpu::BindGroupLayoutEntry {
                    binding: 1,
                    visibility: wgpu::ShaderStages::FRAGMENT,
                    ty: wgpu::BindingType::Texture {
                        sample_type: wgpu::TextureSampleType::Float { filterable: false },
                        view_dimension: wgpu::TextureViewDimension::D2,
                        multisampled: false,
                    },
                    count: None,
                },
            ],
        });
        let layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("hud"),
            bind_group_layouts: &[Some(&bgl)],
            immediate_size: 0,
        });
        let premultiplied = wgpu::BlendComponent {
            src_factor: wgpu::BlendFactor::One,
            dst_factor: wgpu::BlendFactor::OneMinusSrcAlpha,
            operation: wgpu::BlendOperation::Add,
        };
        let pipeline = device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
            label: Some("hud"),
            layout: Some(&layout),
            vertex: wgpu::VertexState {
                module: &module,
                entry_point: Some("vs_main"),
                compilation_options: Default::default(),
                buffers: &[],
            },
            primitive: wgpu::PrimitiveState::default(),
            depth_stencil: None,
            multisample: wgpu::MultisampleState::default(),
            fragment: Some(wgpu::FragmentState {
                module: &module,
                entry_point: Some("fs_main"),
                compilation_options: Default::default(),
                targets: &[Some(wgpu::ColorTargetState {
                    format,
                    blend: Some(wgpu::BlendState {
                        color: premultiplied,
                        alpha: premultiplied,
                    }),
                    write_mask: wgpu::ColorWrites::ALL,
                })],
            }),
            multiview_mask: None,
            cache: None,
        });
        let uniforms = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("hud uniforms"),
            size: std::mem::size_of::<Uniforms>() as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let texture = device.create_texture(&wgpu::TextureDescriptor {
            label: Some("hud mask"),
            size: wgpu::Extent3d {
                width: MASK_W,
                height: MASK_H,
                depth_or_array_layers: 1,
            },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: wgpu::TextureFormat::R8Unorm,
            usage: wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST,
            view_formats: &[],
        });
        let view = texture.create_view(&Default::default());
        let bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("hud"),
            layout: &bgl,
            entries: &[
                wgpu::BindGroupEntry {
                    binding: 0,
                    resource: uniforms.as_entire_binding(),
                },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: wgpu::BindingResource::TextureView(&view),
                },
            ],
        });
        Hud {
            state,
            pipeline,
            bind_group,
            uniforms,
            texture,
            last_uniforms: None,
        }
    }

    /// Refreshes the text if due (uploading the mask when it changed) and, when visible, records the HUD pass
    /// over `target` (`width` x `height`, already holding the frame). `now`: seconds, monotonic.
    pub fn encode(
        &mut self,
        queue: &wgpu::Queue,
        encoder: &mut wgpu::CommandEncoder,
        target: &wgpu::TextureView,
        width: u32,
        height: u32,
        now: f64,
    ) {
        if self.state.refresh(now) && self.state.dirty {
            queue.write_texture(
                wgpu::TexelCopyTextureInfo {
                    texture: &self.texture,
                    mip_level: 0,
                    origin: wgpu::Origin3d::ZERO,
                    aspect: wgpu::TextureAspect::All,
                },
                &self.state.mask,
                wgpu::TexelCopyBufferLayout {
                    offset: 0,
                    bytes_per_row: Some(MASK_W),
                    rows_per_image: Some(MASK_H),
                },
                wgpu::Extent3d {
                    width: MASK_W,
                    height: MASK_H,
                    depth_or_array_layers: 1,
                },
            );
            self.state.dirty = false;
        }
        if !self.state.visible || width == 0 || height == 0 {
            return;
        }
        let (scale, (x, y)) = self.state.layout(width, height);
        let (bw, bh) = self.state.text.box_size();
        let u = Uniforms {
            origin_scale: [x as f32, y as f32, scale as f32, 0.0],
            target_box: [width as f32, height as f32, bw as f32, bh as f32],
        };
        if self.last_uniforms != Some(u) {
            queue.write_buffer(&self.uniforms, 0, bytemuck::bytes_of(&u));
            self.last_uniforms = Some(u);
        }
        let mut rp = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
            label: Some("hud"),
            color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                view: target,
                depth_slice: None,
                resolve_target: None,
                ops: wgpu::Operations {
                    load: wgpu::LoadOp::Load,
                    store: wgpu::StoreOp::Store,
                },
            })],
            depth_stencil_attachment: None,
            timestamp_writes: None,
            occlusion_query_set: None,
            multiview_mask: None,
        });
        rp.set_pipeline(&self.pipeline);
        rp.set_bind_group(0, &self.bind_group, &[]);
        rp.draw(0..6, 0..1);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn stats() -> LiveReport {
        LiveReport {
            frames_shown: 250,
            late: 3,
            held: 12,
            dropped: 1,
            latency_samples: 238,
            display_p50_ms: Some(142.3),
            display_p99_ms: Some(168.9),
            ..Default::default()
        }
    }

    #[test]
    fn text_lines() {
        let mut t = HudText::default();
        t.format(Some(29.94), Some(Some(stats())));
        assert_eq!(t.line(0), "fps 29.9");
        assert_eq!(t.line(1), "shown p50 142 p99 169 ms");
        assert_eq!(t.line(2), "late 3 held 12 drop 1");
        t.format(None, Some(None));
        assert_eq!(t.line(0), "fps -");
        assert_eq!(t.line(1), "shown p50 - p99 - ms");
        t.format(Some(30.0), None);
        assert_eq!(t.line(1), "latency: no live pipeline");
        let mut big = stats();
        big.late = u64::MAX;
        big.held = u64::MAX;
        t.format(Some(1e9), Some(Some(big)));
        assert_eq!(t.line(2).len(), COLS, "cut at the line length");
    }

    #[test]
    fn formatting_and_rasterizing_do_not_allocate() {
        let cell = LiveStatsCell::new();
        cell.publish(stats());
        let mut h = HudState::new(true, Some(cell.clone()));
        h.frame_presented();
        assert!(h.refresh(0.0));
        let mut t = 0.0;
        assert_no_alloc::assert_no_alloc(|| {
            for i in 0..100 {
                t += 0.3;
                h.frame_presented();
                let mut s = stats();
                s.late = i;
                cell.publish(s);
                h.refresh(t);
            }
        });
        assert_eq!(h.text().line(2), "late 99 held 12 drop 1");
    }

    #[test]
    fn mask_has_the_glyph_pixels() {
        let mut t = HudText::default();
        t.format(Some(30.0), None);
        let mut mask = vec![7u8; (MASK_W * MASK_H) as usize];
        t.rasterize(&mut mask);
        // 'f' at column 0, row 0: glyph row 0 is "..##." -> texels (PAD+2, PAD) and (PAD+3, PAD).
        let at = |x: u32, y: u32| mask[(y * MASK_W + x) as usize];
        assert_eq!(at(PAD + 2, PAD), 255);
        assert_eq!(at(PAD + 3, PAD), 255);
        assert_eq!(at(PAD, PAD), 0);
        assert_eq!(at(0, 0), 0, "padding is box, not text");
        let set = mask.iter().filter(|&&v| v == 255).count();
        let expected: u32 = (0..ROWS)
            .flat_map(|r| t.line(r).bytes().collect::<Vec<_>>())
            .map(|c| {
                hud_font::glyph(c)
                    .iter()
                    .map(|b| b.count_ones())
                    .sum::<u32>()
            })
            .sum();
        assert_eq!(set as u32, expected);
        assert!(mask.iter().all(|&v| v == 0 || v == 255));
        let (bw, bh) = t.box_size();
        assert!(bw <= MASK_W && bh == MASK_H);
    }

    #[test]
    fn refresh_is_rate_limited_and_fps_is_measured() {
        let mut h = HudState::new(true, None);
        assert!(h.refresh(0.0), "first refresh draws");
        // 30 frames per second for 2 s.
        let mut changed = 0;
        for i in 1..=60 {
            h.frame_presented();
            if h.refresh(i as f64 / 30.0) {
                changed += 1;
            }
        }
        assert!(
            (7..=9).contains(&changed),
            "about 4 refreshes a second: {changed}"
        );
        let fps: f64 = h.text().line(0)[4..].parse().expect("fps number");
        assert!((fps - 30.0).abs() < 1.5, "{fps}");
    }

    #[test]
    fn hidden_hud_does_not_draw_and_shows_fresh_text() {
        let mut h = HudState::new(false, None);
        assert!(!h.refresh(0.0));
        assert_eq!(h.text().line(0), "", "not formatted while hidden");
        h.toggle();
        assert!(h.visible());
        assert!(h.refresh(0.01), "refreshes at once when shown");
        assert_eq!(
            h.text().line(0),
            "fps 0.0",
            "measured while hidden: no frames"
        );
        h.toggle();
        assert!(!h.visible());
    }

    #[test]
    fn layout_scales_with_the_target_and_fits() {
        let mut h = HudState::new(true, None);
        h.refresh(0.0);
        assert_eq!(h.layout(320, 240).0, 1);
        assert_eq!(h.layout(640, 480).0, 2);
        assert_eq!(h.layout(1920, 1080).0, 4);
        let (bw, _) = h.text().box_size();
        for w in [100, 200, 400, 700] {
            let (s, (x, _)) = h.layout(w, 2000);
            assert!(s == 1 || x + bw * s <= w, "{w}: scale {s}");
        }
    }
}
