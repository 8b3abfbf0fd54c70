//! The avatar renderer: draws a [`FaceState`] into any colour target view with wgpu. It owns its GPU resources
//! (buffers, pipeline, MSAA and depth attachments sized to the last target) and knows nothing of windows.

use super::avatar::{Avatar, Material};
use super::blend::Deformer;
use super::camera::Camera;
use crate::frame::FaceState;
use bytemuck::Zeroable;
use glam::Vec3;
use std::ops::Range;

const SHADER: &str = include_str!("../../shaders/avatar.wgsl");
/// Depth behind the lips over which the mouth interior darkens to its deepest shade.
const MOUTH_DEPTH_MM: f32 = 30.0;
const DEPTH_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Depth32Float;

/// What is behind the avatar.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Background {
    /// An opaque colour, linear RGB.
    Color([f64; 3]),
    /// Fully transparent (alpha 0): for overlay windows and compositing.
    Transparent,
    /// Pure green (#00FF00) for chroma keying.
    ChromaKey,
}

impl Default for Background {
    fn default() -> Self {
        Background::Color([0.030, 0.034, 0.045])
    }
}

impl Background {
    fn clear(self) -> wgpu::Color {
        match self {
            Background::Color([r, g, b]) => wgpu::Color { r, g, b, a: 1.0 },
            Background::Transparent => wgpu::Color::TRANSPARENT,
            Background::ChromaKey => wgpu::Color {
                r: 0.0,
                g: 1.0,
                b: 0.0,
                a: 1.0,
            },
        }
    }
}

/// Renderer settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RenderOptions {
    pub background: Background,
    /// MSAA samples: 1 or 4 (0 = automatic where the adapter is known, see [`supported_sample_count`]).
    pub sample_count: u32,
    /// Linear exposure multiplier before tone mapping.
    pub exposure: f32,
}

impl Default for RenderOptions {
    fn default() -> Self {
        RenderOptions {
            background: Background::default(),
            sample_count: 4,
            exposure: 1.0,
        }
    }
}

/// Why the renderer could not be created or could not draw.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    #[error("unsupported MSAA sample count {0} (use 1 or 4)")]
    SampleCount(u32),
    #[error("render target has zero size ({0}x{1})")]
    ZeroSize(u32, u32),
    #[error("wgpu validation error: {0}")]
    Gpu(String),
}

/// The MSAA sample count to use: `wanted` (1 or 4) if the adapter supports it for `format` and depth, else 1.
/// `wanted == 0` means automatic: 4 on GPUs, 1 on CPU rasterizers (lavapipe shades every sample, so 4x costs
/// about three times as much there).
pub fn supported_sample_count(
    adapter: &wgpu::Adapter,
    format: wgpu::TextureFormat,
    wanted: u32,
) -> u32 {
    let wanted = match wanted {
        0 if adapter.get_info().device_type == wgpu::DeviceType::Cpu => 1,
        0 => 4,
        n => n,
    };
    let color = adapter.get_texture_format_features(format).flags;
    let depth = adapter.get_texture_format_features(DEPTH_FORMAT).flags;
    if wanted > 1 && color.sample_count_supported(wanted) && depth.sample_count_supported(wanted) {
        wanted
    } else {
        1
    }
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Globals {
    view_proj: [[f32; 4]; 4],
    eye_pos: [f32; 4],
    pivot: [f32; 4],
    head_rot: [f32; 4],
    options: [f32; 4],
    mouth: [f32; 4],
    brow: [f32; 4],
}

/// Per-frame vertex data (rewritten when the weights change).
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct DynVertex {
    pos: [f32; 3],
    nrm: [f32; 3],
}

/// Per-vertex data that never changes.
#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct StaticVertex {
    eye_dir: [f32; 3],
    /// Neutral position: painted features (eyebrows) are placed in this rest space and follow the skin.
    rest: [f32; 3],
    weights: [f32; 2],
}

struct Attachments {
    size: (u32, u32),
    msaa: Option<wgpu::TextureView>,
    depth: wgpu::TextureView,
}

/// Draws the avatar. Create once per device and target format; call [`AvatarRenderer::render`] per frame.
pub struct AvatarRenderer {
    avatar: Avatar,
    deformer: Deformer,
    camera: Camera,
    options: RenderOptions,
    format: wgpu::TextureFormat,
    one_sided: wgpu::RenderPipeline,
    two_sided: wgpu::RenderPipeline,
    bind_group: wgpu::BindGroup,
    globals: wgpu::Buffer,
    dyn_vertices: wgpu::Buffer,
    static_vertices: wgpu::Buffer,
    indices: wgpu::Buffer,
    /// (index range, material id, two-sided) per part.
    draws: Vec<(Range<u32>, u32, bool)>,
    scratch: Vec<DynVertex>,
    attachments: Option<Attachments>,
    uploaded: bool,
    mouth_front_z: f32,
    /// Eye centre (|x|, y, z) in rest space and 1, or all 0 when the avatar has no two eyes (no eyebrows).
    brow: [f32; 4],
}

impl AvatarRenderer {
    /// Creates the renderer for targets of `format`.
    pub fn new(
        device: &wgpu::Device,
        format: wgpu::TextureFormat,
        avatar: Avatar,
        options: RenderOptions,
    ) -> Result<AvatarRenderer, RenderError> {
        if options.sample_count != 1 && options.sample_count != 4 {
            return Err(RenderError::SampleCount(options.sample_count));
        }
        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let r = Self::create(device, format, avatar, options);
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(RenderError::Gpu(e.to_string()));
        }
        Ok(r)
    }

    fn create(
        device: &wgpu::Device,
        format: wgpu::TextureFormat,
        avatar: Avatar,
        options: RenderOptions,
    ) -> Self {
        use wgpu::util::DeviceExt;
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some("avatar.wgsl"),
            source: wgpu::ShaderSource::Wgsl(SHADER.into()),
        });
        let bgl = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("avatar globals"),
            entries: &[wgpu::BindGroupLayoutEntry {
                binding: 0,
                visibility: wgpu::ShaderStages::VERTEX_FRAGMENT,
                ty: wgpu::BindingType::Buffer {
                    ty: wgpu::BufferBindingType::Uniform,
                    has_dynamic_offset: false,
                    min_binding_size: None,
                },
                count: None,
            }],
        });
        let layout = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some("avatar"),
            bind_group_layouts: &[Some(&bgl)],
            immediate_size: 0,
        });
        let dyn_layout = wgpu::VertexBufferLayout {
            array_stride: std::mem::size_of::<DynVertex>() as u64,
            step_mode: wgpu::VertexStepMode::Vertex,
            attributes: &wgpu::vertex_attr_array![0 => Float32x3, 1 => Float32x3],
        };
        let static_layout = wgpu::VertexBufferLayout {
            array_stride: std::mem::size_of::<StaticVertex>() as u64,
            step_mode: wgpu::VertexStepMode::Vertex,
            attributes: &wgpu::vertex_attr_array![2 => Float32x3, 4 => Float32x3, 3 => Float32x2],
        };
        let make_pipeline = |cull_mode| {
            device.create_render_pipeline(&wgpu::RenderPipelineDescriptor {
                label: Some("avatar"),
                layout: Some(&layout),
                vertex: wgpu::VertexState {
                    module: &module,
                    entry_point: Some("vs_main"),
                    compilation_options: Default::default(),
                    buffers: &[Some(dyn_layout.clone()), Some(static_layout.clone())],
                },
                primitive: wgpu::PrimitiveState {
                    topology: wgpu::PrimitiveTopology::TriangleList,
                    front_face: wgpu::FrontFace::Ccw,
                    cull_mode,
                    ..Default::default()
                },
                depth_stencil: Some(wgpu::DepthStencilState {
                    format: DEPTH_FORMAT,
                    depth_write_enabled: Some(true),
                    depth_compare: Some(wgpu::CompareFunction::Less),
                    stencil: Default::default(),
                    bias: Default::default(),
                }),
                multisample: wgpu::MultisampleState {
                    count: options.sample_count,
                    ..Default::default()
                },
                fragment: Some(wgpu::FragmentState {
                    module: &module,
                    entry_point: Some("fs_main"),
                    compilation_options: Default::default(),
                    targets: &[Some(wgpu::ColorTargetState {
                        format,
                        blend: None,
                        write_mask: wgpu::ColorWrites::ALL,
                    })],
                }),
                multiview_mask: None,
                cache: None,
            })
        };
        // Closed surfaces are drawn one-sided (half the fragments on a CPU rasterizer); open sheets two-sided.
        let one_sided = make_pipeline(Some(wgpu::Face::Back));
        let two_sided = make_pipeline(None);
        let globals = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("avatar globals"),
            size: std::mem::size_of::<Globals>() as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let bind_group = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("avatar globals"),
            layout: &bgl,
            entries: &[wgpu::BindGroupEntry {
                binding: 0,
                resource: globals.as_entire_binding(),
            }],
        });
        let nv = avatar.vertex_count();
        let dyn_vertices = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("avatar dynamic vertices"),
            size: (nv * std::mem::size_of::<DynVertex>()) as u64,
            usage: wgpu::BufferUsages::VERTEX | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let statics = static_vertices(&avatar);
        let static_vertices = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("avatar static vertices"),
            contents: bytemuck::cast_slice(&statics),
            usage: wgpu::BufferUsages::VERTEX,
        });
        let flat: Vec<u32> = avatar.triangles.iter().flatten().copied().collect();
        let indices = device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("avatar indices"),
            contents: bytemuck::cast_slice(&flat),
            usage: wgpu::BufferUsages::INDEX,
        });
        let draws = avatar
            .parts
            .iter()
            .filter(|p| p.triangle_count > 0)
            .map(|p| {
                let a = p.first_triangle * 3;
                (
                    a..a + p.triangle_count * 3,
                    p.material as u32,
                    p.material.two_sided(),
                )
            })
            .collect();
        let mouth_front_z = mouth_front_z(&avatar);
        let centres = eye_centres(&avatar);
        let brow = match centres.as_slice() {
            [a, b] => [
                0.5 * (a.x.abs() + b.x.abs()),
                0.5 * (a.y + b.y),
                0.5 * (a.z + b.z),
                1.0,
            ],
            _ => [0.0; 4],
        };
        AvatarRenderer {
            deformer: Deformer::new(&avatar),
            camera: Camera::framing(&avatar),
            scratch: vec![DynVertex::zeroed(); nv],
            avatar,
            options,
            format,
            one_sided,
            two_sided,
            bind_group,
            globals,
            dyn_vertices,
            static_vertices,
            indices,
            draws,
            attachments: None,
            uploaded: false,
            mouth_front_z,
            brow,
        }
    }

    pub fn avatar(&self) -> &Avatar {
        &self.avatar
    }

    pub fn camera(&self) -> &Camera {
        &self.camera
    }

    pub fn set_camera(&mut self, camera: Camera) {
        self.camera = camera;
    }

    pub fn options(&self) -> &RenderOptions {
        &self.options
    }

    /// Changes the background (the other options are fixed at creation).
    pub fn set_background(&mut self, background: Background) {
        self.options.background = background;
    }

    /// Uploads the face state (blendshapes on the CPU, head pose as a uniform) for a `width` x `height` target.
    pub fn prepare(
        &mut self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        face: &FaceState,
        width: u32,
        height: u32,
    ) -> Result<(), RenderError> {
        if width == 0 || height == 0 {
            return Err(RenderError::ZeroSize(width, height));
        }
        let face = face.sanitized();
        if self.deformer.apply(&self.avatar, &face.weights) || !self.uploaded {
            for ((dst, p), n) in self
                .scratch
                .iter_mut()
                .zip(self.deformer.positions())
                .zip(self.deformer.normals())
            {
                *dst = DynVertex {
                    pos: p.to_array(),
                    nrm: n.to_array(),
                };
            }
            queue.write_buffer(&self.dyn_vertices, 0, bytemuck::cast_slice(&self.scratch));
            self.uploaded = true;
        }
        let (axis, angle) = face.head.to_quat().normalize().to_axis_angle();
        let axis = if axis.is_finite() && angle.abs() > 1e-6 {
            axis
        } else {
            Vec3::X
        };
        // The shortest way round, so that partial (neck) rotations blend towards the right side.
        let angle = if angle > std::f32::consts::PI {
            angle - std::f32::consts::TAU
        } else {
            angle
        };
        let g = Globals {
            view_proj: self.camera.view_proj(width, height).to_cols_array_2d(),
            eye_pos: self.camera.eye.extend(1.0).to_array(),
            pivot: self.avatar.pivot.extend(1.0).to_array(),
            head_rot: axis.extend(angle).to_array(),
            options: [
                if self.format.is_srgb() { 0.0 } else { 1.0 },
                self.options.exposure,
                0.0,
                0.0,
            ],
            mouth: [self.mouth_front_z, MOUTH_DEPTH_MM, 0.0, 0.0],
            brow: self.brow,
        };
        queue.write_buffer(&self.globals, 0, bytemuck::bytes_of(&g));
        self.ensure_attachments(device, width, height);
        Ok(())
    }

    fn ensure_attachments(&mut self, device: &wgpu::Device, width: u32, height: u32) {
        if self
            .attachments
            .as_ref()
            .is_some_and(|a| a.size == (width, height))
        {
            return;
        }
        let make = |format, label| {
            device
                .create_texture(&wgpu::TextureDescriptor {
                    label: Some(label),
                    size: wgpu::Extent3d {
                        width,
                        height,
                        depth_or_array_layers: 1,
                    },
                    mip_level_count: 1,
                    sample_count: self.options.sample_count,
                    dimension: wgpu::TextureDimension::D2,
                    format,
                    usage: wgpu::TextureUsages::RENDER_ATTACHMENT,
                    view_formats: &[],
                })
                .create_view(&Default::default())
        };
        let msaa = (self.options.sample_count > 1).then(|| make(self.format, "avatar msaa colour"));
        let depth = make(DEPTH_FORMAT, "avatar depth");
        self.attachments = Some(Attachments {
            size: (width, height),
            msaa,
            depth,
        });
    }

    /// Records the draw into `encoder`, resolving into `target` (which must have the size given to
    /// [`AvatarRenderer::prepare`] and the format given at creation).
    pub fn encode(&self, encoder: &mut wgpu::CommandEncoder, target: &wgpu::TextureView) {
        let Some(att) = &self.attachments else {
            return;
        };
        let (view, resolve_target) = match &att.msaa {
            Some(msaa) => (msaa, Some(target)),
            None => (target, None),
        };
        let mut rp = encoder.begin_render_pass(&wgpu::RenderPassDescriptor {
            label: Some("avatar"),
            color_attachments: &[Some(wgpu::RenderPassColorAttachment {
                view,
                depth_slice: None,
                resolve_target,
                ops: wgpu::Operations {
                    load: wgpu::LoadOp::Clear(self.options.background.clear()),
                    store: if resolve_target.is_some() {
                        wgpu::StoreOp::Discard
                    } else {
                        wgpu::StoreOp::Store
                    },
                },
            })],
            depth_stencil_attachment: Some(wgpu::RenderPassDepthStencilAttachment {
                view: &att.depth,
                depth_ops: Some(wgpu::Operations {
                    load: wgpu::LoadOp::Clear(1.0),
                    store: wgpu::StoreOp::Discard,
                }),
                stencil_ops: None,
            }),
            timestamp_writes: None,
            occlusion_query_set: None,
            multiview_mask: None,
        });
        rp.set_bind_group(0, &self.bind_group, &[]);
        rp.set_vertex_buffer(0, self.dyn_vertices.slice(..));
        rp.set_vertex_buffer(1, self.static_vertices.slice(..));
        rp.set_index_buffer(self.indices.slice(..), wgpu::IndexFormat::Uint32);
        for (range, material, two_sided) in &self.draws {
            rp.set_pipeline(if *two_sided {
                &self.two_sided
            } else {
                &self.one_sided
            });
            rp.draw_indexed(range.clone(), 0, *material..*material + 1);
        }
    }

    /// Prepares, encodes and submits one frame into `target`.
    pub fn render(
        &mut self,
        device: &wgpu::Device,
        queue: &wgpu::Queue,
        target: &wgpu::TextureView,
        width: u32,
        height: u32,
        face: &FaceState,
    ) -> Result<(), RenderError> {
        self.prepare(device, queue, face, width, height)?;
        let mut encoder = device.create_command_encoder(&wgpu::CommandEncoderDescriptor {
            label: Some("avatar frame"),
        });
        self.encode(&mut encoder, target);
        queue.submit([encoder.finish()]);
        Ok(())
    }
}

/// Vertices of each eye part with the centre of its bounds (neutral pose).
fn eyes(avatar: &Avatar) -> Vec<(Vec<usize>, Vec3)> {
    let mut out = Vec::new();
    for (pi, part) in avatar.parts.iter().enumerate() {
        if part.material != Material::Eye {
            continue;
        }
        let verts: Vec<usize> = (0..avatar.vertex_count())
            .filter(|&i| avatar.vertex_part[i] as usize == pi)
            .collect();
        if verts.is_empty() {
            continue;
        }
        let (lo, hi) = verts.iter().fold(
            (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY)),
            |(lo, hi), &i| (lo.min(avatar.positions[i]), hi.max(avatar.positions[i])),
        );
        out.push((verts, 0.5 * (lo + hi)));
    }
    out
}

fn eye_centres(avatar: &Avatar) -> Vec<Vec3> {
    eyes(avatar).into_iter().map(|(_, c)| c).collect()
}

/// Eye directions (unit vector from each eye's centre, neutral pose; zero elsewhere), rest positions and
/// weights.
fn static_vertices(avatar: &Avatar) -> Vec<StaticVertex> {
    let mut out: Vec<StaticVertex> = avatar
        .lip_weight
        .iter()
        .zip(&avatar.head_weight)
        .zip(&avatar.positions)
        .map(|((&lip, &head), p)| StaticVertex {
            eye_dir: [0.0; 3],
            rest: p.to_array(),
            weights: [lip, head],
        })
        .collect();
    for (verts, centre) in eyes(avatar) {
        for i in verts {
            out[i].eye_dir = (avatar.positions[i] - centre)
                .normalize_or(Vec3::Z)
                .to_array();
        }
    }
    out
}

/// Model-space z of the front of the lips (the lips region's most forward vertex), or of the skin.
fn mouth_front_z(avatar: &Avatar) -> f32 {
    let lips = avatar.regions.get("lips").filter(|r| !r.is_empty());
    match lips {
        Some(r) => r
            .iter()
            .map(|&i| avatar.positions[i as usize].z)
            .fold(f32::NEG_INFINITY, f32::max),
        None => avatar.bounds(Material::Skin).map_or(0.0, |(_, hi)| hi.z),
    }
}
