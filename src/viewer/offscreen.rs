//! Offscreen rendering: a headless wgpu device, a render-target texture, readback to RGBA8 and PNG files.

use super::avatar::Avatar;
use super::hud::{Hud, HudState};
use super::render::{supported_sample_count, AvatarRenderer, RenderError, RenderOptions};
use crate::frame::FaceState;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

/// The offscreen target format (the PNGs hold sRGB-encoded pixels).
pub const FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8UnormSrgb;

/// Why offscreen rendering failed.
#[derive(Debug, thiserror::Error)]
pub enum OffscreenError {
    #[error(
        "no wgpu adapter found ({0}). Install Mesa's Vulkan drivers (lavapipe: apt-get install \
         mesa-vulkan-drivers libvulkan1) or set WGPU_BACKEND=gl with libegl-mesa0"
    )]
    NoAdapter(String),
    #[error("cannot create the wgpu device: {0}")]
    Device(#[from] wgpu::RequestDeviceError),
    #[error(transparent)]
    Render(#[from] RenderError),
    #[error("readback failed: {0}")]
    Readback(String),
    #[error("cannot write {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("PNG encoding of {path} failed: {source}")]
    PngEncode {
        path: PathBuf,
        source: png::EncodingError,
    },
    #[error("PNG decoding of {path} failed: {source}")]
    PngDecode {
        path: PathBuf,
        source: png::DecodingError,
    },
    #[error("{path}: only 8-bit RGBA PNGs are read (got {color:?} {depth:?})")]
    PngFormat {
        path: PathBuf,
        color: png::ColorType,
        depth: png::BitDepth,
    },
}

/// A wgpu device without a window (honours WGPU_BACKEND, WGPU_ADAPTER_NAME and friends).
pub struct Gpu {
    pub instance: wgpu::Instance,
    pub adapter: wgpu::Adapter,
    pub device: wgpu::Device,
    pub queue: wgpu::Queue,
}

impl Gpu {
    pub fn headless() -> Result<Gpu, OffscreenError> {
        let instance =
            wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
        let adapter =
            pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions::default()))
                .map_err(|e| OffscreenError::NoAdapter(e.to_string()))?;
        let (device, queue) =
            pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
                label: Some("adamesh offscreen"),
                ..Default::default()
            }))?;
        Ok(Gpu {
            instance,
            adapter,
            device,
            queue,
        })
    }

    /// "name (backend, device type)" of the adapter.
    pub fn describe(&self) -> String {
        let i = self.adapter.get_info();
        format!("{} ({:?}, {:?})", i.name, i.backend, i.device_type)
    }
}

/// An 8-bit RGBA image, rows top to bottom, no padding.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RgbaImage {
    pub width: u32,
    pub height: u32,
    pub pixels: Vec<u8>,
}

impl RgbaImage {
    /// The pixel at (`x`, `y`); panics outside the image.
    pub fn pixel(&self, x: u32, y: u32) -> [u8; 4] {
        let i = ((y * self.width + x) * 4) as usize;
        [
            self.pixels[i],
            self.pixels[i + 1],
            self.pixels[i + 2],
            self.pixels[i + 3],
        ]
    }

    pub fn write_png(&self, path: impl AsRef<Path>) -> Result<(), OffscreenError> {
        let path = path.as_ref();
        let file = std::fs::File::create(path).map_err(|source| OffscreenError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let enc_err = |source| OffscreenError::PngEncode {
            path: path.to_path_buf(),
            source,
        };
        let mut enc = png::Encoder::new(BufWriter::new(file), self.width, self.height);
        enc.set_color(png::ColorType::Rgba);
        enc.set_depth(png::BitDepth::Eight);
        enc.set_source_srgb(png::SrgbRenderingIntent::Perceptual);
        let mut w = enc.write_header().map_err(enc_err)?;
        w.write_image_data(&self.pixels).map_err(enc_err)?;
        w.finish().map_err(enc_err)
    }

    pub fn read_png(path: impl AsRef<Path>) -> Result<RgbaImage, OffscreenError> {
        let path = path.as_ref();
        let file = std::fs::File::open(path).map_err(|source| OffscreenError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let dec_err = |source| OffscreenError::PngDecode {
            path: path.to_path_buf(),
            source,
        };
        let mut reader = png::Decoder::new(std::io::BufReader::new(file))
            .read_info()
            .map_err(dec_err)?;
        let (color, depth) = reader.output_color_type();
        if color != png::ColorType::Rgba || depth != png::BitDepth::Eight {
            return Err(OffscreenError::PngFormat {
                path: path.to_path_buf(),
                color,
                depth,
            });
        }
        let size = reader
            .output_buffer_size()
            .ok_or_else(|| OffscreenError::PngFormat {
                path: path.to_path_buf(),
                color,
                depth,
            })?;
        let mut pixels = vec![0; size];
        let info = reader.next_frame(&mut pixels).map_err(dec_err)?;
        pixels.truncate(info.buffer_size());
        Ok(RgbaImage {
            width: info.width,
            height: info.height,
            pixels,
        })
    }
}

/// Renders the avatar into a texture of fixed size and reads the pixels back.
pub struct OffscreenRenderer {
    gpu: Gpu,
    renderer: AvatarRenderer,
    texture: wgpu::Texture,
    view: wgpu::TextureView,
    readback: wgpu::Buffer,
    width: u32,
    height: u32,
    padded_row: u32,
    hud: Option<Hud>,
    /// Seconds given to the HUD (its refresh clock) for the next frame.
    hud_time: f64,
}

impl OffscreenRenderer {
    /// Creates a headless device and a `width` x `height` target. MSAA falls back to what the adapter supports
    /// (see [`supported_sample_count`]).
    pub fn new(
        avatar: Avatar,
        width: u32,
        height: u32,
        options: RenderOptions,
    ) -> Result<Self, OffscreenError> {
        Self::with_gpu(Gpu::headless()?, avatar, width, height, options)
    }

    pub fn with_gpu(
        gpu: Gpu,
        avatar: Avatar,
        width: u32,
        height: u32,
        mut options: RenderOptions,
    ) -> Result<Self, OffscreenError> {
        if width == 0 || height == 0 {
            return Err(RenderError::ZeroSize(width, height).into());
        }
        options.sample_count = supported_sample_count(&gpu.adapter, FORMAT, options.sample_count);
        let renderer = AvatarRenderer::new(&gpu.device, FORMAT, avatar, options)?;
        let texture = gpu.device.create_texture(&wgpu::TextureDescriptor {
            label: Some("offscreen target"),
            size: wgpu::Extent3d {
                width,
                height,
                depth_or_array_layers: 1,
            },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: FORMAT,
            usage: wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC,
            view_formats: &[],
        });
        let view = texture.create_view(&Default::default());
        let align = wgpu::COPY_BYTES_PER_ROW_ALIGNMENT;
        let padded_row = (width * 4).div_ceil(align) * align;
        let readback = gpu.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("offscreen readback"),
            size: padded_row as u64 * height as u64,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        Ok(OffscreenRenderer {
            gpu,
            renderer,
            texture,
            view,
            readback,
            width,
            height,
            padded_row,
            hud: None,
            hud_time: 0.0,
        })
    }

    /// Draws `hud` over every frame from now on (None removes it). Its refresh clock is the frame count
    /// times 1/25 s, so the text refreshes every few frames as in a window.
    pub fn set_hud(&mut self, hud: Option<HudState>) {
        self.hud = hud.map(|state| Hud::new(&self.gpu.device, FORMAT, state));
    }

    pub fn hud_mut(&mut self) -> Option<&mut HudState> {
        self.hud.as_mut().map(|h| &mut h.state)
    }

    fn encode_hud(&mut self, enc: &mut wgpu::CommandEncoder) {
        if let Some(hud) = &mut self.hud {
            hud.encode(
                &self.gpu.queue,
                enc,
                &self.view,
                self.width,
                self.height,
                self.hud_time,
            );
            hud.state.frame_presented();
            self.hud_time += 1.0 / crate::frame::FPS;
        }
    }

    pub fn gpu(&self) -> &Gpu {
        &self.gpu
    }

    pub fn renderer(&self) -> &AvatarRenderer {
        &self.renderer
    }

    pub fn renderer_mut(&mut self) -> &mut AvatarRenderer {
        &mut self.renderer
    }

    pub fn size(&self) -> (u32, u32) {
        (self.width, self.height)
    }

    /// Renders one frame and reads it back.
    pub fn render(&mut self, face: &FaceState) -> Result<RgbaImage, OffscreenError> {
        let (w, h) = (self.width, self.height);
        let g = &self.gpu;
        self.renderer.prepare(&g.device, &g.queue, face, w, h)?;
        let mut enc = g.device.create_command_encoder(&Default::default());
        self.renderer.encode(&mut enc, &self.view);
        self.encode_hud(&mut enc);
        let g = &self.gpu;
        enc.copy_texture_to_buffer(
            wgpu::TexelCopyTextureInfo {
                texture: &self.texture,
                mip_level: 0,
                origin: wgpu::Origin3d::ZERO,
                aspect: wgpu::TextureAspect::All,
            },
            wgpu::TexelCopyBufferInfo {
                buffer: &self.readback,
                layout: wgpu::TexelCopyBufferLayout {
                    offset: 0,
                    bytes_per_row: Some(self.padded_row),
                    rows_per_image: Some(h),
                },
            },
            wgpu::Extent3d {
                width: w,
                height: h,
                depth_or_array_layers: 1,
            },
        );
        g.queue.submit([enc.finish()]);
        let slice = self.readback.slice(..);
        let (tx, rx) = std::sync::mpsc::channel();
        slice.map_async(wgpu::MapMode::Read, move |r| {
            // The receiver lives until recv() below returns.
            let _ = tx.send(r);
        });
        g.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| OffscreenError::Readback(e.to_string()))?;
        rx.recv()
            .map_err(|e| OffscreenError::Readback(e.to_string()))?
            .map_err(|e| OffscreenError::Readback(e.to_string()))?;
        let mut pixels = Vec::with_capacity((w * h * 4) as usize);
        {
            let data = slice
                .get_mapped_range()
                .map_err(|e| OffscreenError::Readback(e.to_string()))?;
            for row in data.chunks_exact(self.padded_row as usize) {
                pixels.extend_from_slice(&row[..(w * 4) as usize]);
            }
        }
        self.readback.unmap();
        Ok(RgbaImage {
            width: w,
            height: h,
            pixels,
        })
    }

    /// Renders one frame without readback and waits for the GPU (for timing the renderer alone).
    pub fn render_only(&mut self, face: &FaceState) -> Result<(), OffscreenError> {
        let g = &self.gpu;
        self.renderer
            .prepare(&g.device, &g.queue, face, self.width, self.height)?;
        let mut enc = g.device.create_command_encoder(&Default::default());
        self.renderer.encode(&mut enc, &self.view);
        self.encode_hud(&mut enc);
        let g = &self.gpu;
        g.queue.submit([enc.finish()]);
        g.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| OffscreenError::Readback(e.to_string()))?;
        Ok(())
    }
}
