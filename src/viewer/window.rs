//! A winit window showing the avatar: normal, overlay (transparent, undecorated, always on top) and
//! chroma-key modes. Handles resizes, zero-size (minimised) windows and lost or outdated surfaces through
//! [`super::surface::SurfaceState`]. Key H (or [`WindowHandle::toggle_hud`]) shows and hides the HUD
//! ([`super::hud`]): measured fps and, with [`WindowOptions::stats`], the live pipeline's capture -> shown
//! latency and late frames.
//!
//! The face shown each frame comes from a caller-supplied source closure, called with the seconds since the
//! window opened (wire it to the frame scheduler's latest output, e.g. with [`latest_from`]). [`run`] blocks
//! until the window closes or a [`WindowHandle`] stops it.
//!
//! Overlay transparency needs a compositor. With Mesa lavapipe (Vulkan) a window with the 32-bit ARGB visual
//! stays black under Xvfb, so on a CPU Vulkan adapter the overlay switches to wgpu's GL backend (llvmpipe
//! through EGL) unless `WGPU_BACKEND` is set. wgpu's GL backend reports only an opaque alpha mode, but the
//! alpha it renders into the window's ARGB visual reaches the compositor: under Xvfb with xcompmgr the window
//! below shows around the head (`tests/overlay_transparency.rs`).

use super::avatar::Avatar;
use super::hud::{Hud, HudState};
use super::offscreen::RgbaImage;
use super::render::{
    supported_sample_count, AvatarRenderer, Background, RenderError, RenderOptions,
};
use super::surface::{Acquire, Next, PresentSurface, SurfaceError, SurfaceState};
use crate::frame::FaceState;
use crate::live::LiveStatsCell;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Instant;
use winit::application::ApplicationHandler;
use winit::dpi::PhysicalSize;
use winit::event::{ElementState, WindowEvent};
use winit::event_loop::{ActiveEventLoop, ControlFlow, EventLoop, EventLoopProxy};
use winit::window::{Window, WindowId, WindowLevel};

/// How the window looks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum WindowMode {
    /// Decorated window with the default background.
    #[default]
    Normal,
    /// Transparent background, no decorations, always on top (needs a compositor for real transparency).
    Overlay,
    /// Pure green background for chroma keying in streaming software.
    ChromaKey,
}

/// Window settings.
#[derive(Debug, Clone)]
pub struct WindowOptions {
    pub title: String,
    pub width: u32,
    pub height: u32,
    pub mode: WindowMode,
    /// MSAA samples wanted: 1, 4, or 0 for automatic (4 on GPUs, 1 on CPU rasterizers such as lavapipe).
    pub sample_count: u32,
    /// Redraws per second at most (the animation comes at 25 fps; drawing faster only burns the CPU that
    /// inference needs, especially on a CPU rasterizer).
    pub max_fps: f64,
    /// Show the HUD from the start (key H toggles it).
    pub hud: bool,
    /// The live pipeline's statistics for the HUD (None: the HUD shows the fps only).
    pub stats: Option<Arc<LiveStatsCell>>,
    /// Let [`WindowHandle::capture`] read presented frames back (adds copy-source usage to the surface
    /// where the adapter offers it).
    pub allow_capture: bool,
    /// Draw only when the face changed (a new animation frame), the HUD's text is due ([`HUD_REDRAW`]), or a
    /// resize, HUD toggle, visibility change or capture asks for it: a still face costs no rendering. Off: every
    /// paced redraw draws.
    pub redraw_on_change: bool,
    /// Niceness (Linux: 0..=19, higher yields the CPU) given to the window's thread before the graphics
    /// adapter is created, so a CPU rasterizer's worker threads (lavapipe), which inherit it, yield to the
    /// inference too; 0 leaves it.
    pub nice: i32,
}

/// With [`WindowOptions::redraw_on_change`] and the HUD shown, the longest time between draws (its text refresh).
pub const HUD_REDRAW: f64 = 0.25;

impl Default for WindowOptions {
    fn default() -> Self {
        WindowOptions {
            title: "AdaMesh Live".into(),
            width: 640,
            height: 480,
            mode: WindowMode::Normal,
            sample_count: 0,
            max_fps: 30.0,
            hud: false,
            stats: None,
            allow_capture: false,
            redraw_on_change: false,
            nice: 0,
        }
    }
}

/// Why the window could not run.
#[derive(Debug, thiserror::Error)]
pub enum WindowError {
    #[error("event loop (is DISPLAY or WAYLAND_DISPLAY set?)")]
    EventLoop(#[from] winit::error::EventLoopError),
    #[error("cannot create the window")]
    CreateWindow(#[from] winit::error::OsError),
    #[error("cannot create the wgpu surface")]
    CreateSurface(#[from] wgpu::CreateSurfaceError),
    #[error("no wgpu adapter can present to this window: {0}")]
    NoAdapter(String),
    #[error("cannot create the wgpu device")]
    Device(#[from] wgpu::RequestDeviceError),
    #[error("the surface cannot be configured for this adapter")]
    SurfaceUnsupported,
    #[error(transparent)]
    Surface(#[from] SurfaceError),
    #[error(transparent)]
    Render(#[from] RenderError),
    #[error("the window was initialised twice")]
    AlreadyStarted,
}

/// What [`WindowHandle::capture`] gets back.
type CaptureReply = crossbeam_channel::Sender<Result<RgbaImage, String>>;

/// Commands from other threads.
#[derive(Debug, Clone)]
pub enum Command {
    Stop,
    /// Ask the window system for a new inner size (physical pixels).
    Resize(u32, u32),
    /// Show (true) or hide the window (X11: map / unmap).
    SetVisible(bool),
    /// Show or hide the HUD.
    SetHud(bool),
    ToggleHud,
    /// Read the next presented frame back.
    Capture(CaptureReply),
}

/// Controls a running window from another thread.
#[derive(Clone)]
pub struct WindowHandle {
    proxy: EventLoopProxy<Command>,
    frames: Arc<AtomicU64>,
    hud_visible: Arc<AtomicBool>,
}

impl WindowHandle {
    /// Asks the window to close; false if it is already gone.
    pub fn stop(&self) -> bool {
        self.proxy.send_event(Command::Stop).is_ok()
    }

    pub fn resize(&self, width: u32, height: u32) -> bool {
        self.proxy
            .send_event(Command::Resize(width, height))
            .is_ok()
    }

    /// Shows or hides the window.
    pub fn set_visible(&self, visible: bool) -> bool {
        self.proxy.send_event(Command::SetVisible(visible)).is_ok()
    }

    pub fn set_hud(&self, visible: bool) -> bool {
        self.proxy.send_event(Command::SetHud(visible)).is_ok()
    }

    /// What key H does.
    pub fn toggle_hud(&self) -> bool {
        self.proxy.send_event(Command::ToggleHud).is_ok()
    }

    /// The next frame presented, as handed to the surface (colour and alpha, before any compositor), read
    /// back. Needs [`WindowOptions::allow_capture`] and a surface that can be copied from; waits up to
    /// `timeout` for a frame to be drawn.
    pub fn capture(&self, timeout: std::time::Duration) -> Result<RgbaImage, String> {
        let (tx, rx) = crossbeam_channel::bounded(1);
        self.proxy
            .send_event(Command::Capture(tx))
            .map_err(|_| "the window is closed".to_string())?;
        rx.recv_timeout(timeout)
            .map_err(|e| format!("no frame captured: {e}"))?
    }

    /// Whether the HUD is shown now.
    pub fn hud_visible(&self) -> bool {
        self.hud_visible.load(Ordering::Relaxed)
    }

    /// Frames presented so far.
    pub fn frames(&self) -> u64 {
        self.frames.load(Ordering::Relaxed)
    }
}

/// Where the window's start-up went: when each step ended, milliseconds after [`run`] was called.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct StartupSteps {
    /// The event loop (connection to the display server).
    pub event_loop_ms: u64,
    /// The window itself.
    pub window_ms: u64,
    /// The wgpu instance, the window's surface and an adapter that presents to it.
    pub adapter_ms: u64,
    /// The wgpu device and queue.
    pub device_ms: u64,
    /// The avatar's renderer (shaders, pipelines, mesh buffers) and the HUD.
    pub renderer_ms: u64,
    /// The first frame drawn and handed to the surface (with [`WindowStats::first_present_ms`]).
    pub first_present_ms: u64,
}

impl StartupSteps {
    /// "event loop 12, window 3, adapter 80, device 40, renderer 200, first frame 30 ms": each step's own time.
    pub fn describe(&self) -> String {
        let steps = [
            ("event loop", self.event_loop_ms),
            ("window", self.window_ms),
            ("adapter", self.adapter_ms),
            ("device", self.device_ms),
            ("renderer", self.renderer_ms),
            ("first frame", self.first_present_ms),
        ];
        let mut prev = 0;
        let parts: Vec<String> = steps
            .iter()
            .map(|&(name, end)| {
                let own = end.saturating_sub(prev);
                prev = prev.max(end);
                format!("{name} {own}")
            })
            .collect();
        format!("{} ms", parts.join(", "))
    }
}

/// What happened while the window ran.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct WindowStats {
    pub frames: u64,
    /// When the first frame was presented, milliseconds after [`run`] was called (the window's start-up).
    pub first_present_ms: Option<u64>,
    /// The start-up's steps (complete once a frame was presented).
    pub startup: StartupSteps,
    /// Surface (re)configurations, the first one included.
    pub configures: u64,
    /// Frames skipped because the surface was lost, outdated, timed out, occluded or zero-sized.
    pub skipped: u64,
    /// Of those, frames skipped because the window had a zero size.
    pub zero_size: u64,
    /// Surfaces recreated after being lost.
    pub recreations: u64,
    /// How the surface's alpha is composited (overlay: premultiplied or postmultiplied where offered).
    pub alpha_mode: wgpu::CompositeAlphaMode,
}

/// Source of the face to show; called once per frame with the seconds since the window opened.
pub type FaceSource = Box<dyn FnMut(f64) -> FaceState>;

/// A [`FaceSource`] showing the newest state received on `rx` (the previous one while none is new; neutral
/// before the first).
pub fn latest_from(rx: crossbeam_channel::Receiver<FaceState>) -> FaceSource {
    let mut last = FaceState::NEUTRAL;
    Box::new(move |_| {
        while let Ok(f) = rx.try_recv() {
            last = f;
        }
        last
    })
}

/// The window's wgpu surface as a [`PresentSurface`].
struct Presenter {
    instance: wgpu::Instance,
    window: Arc<Window>,
    surface: wgpu::Surface<'static>,
    device: wgpu::Device,
    config: wgpu::SurfaceConfiguration,
}

impl PresentSurface for Presenter {
    type Frame = wgpu::SurfaceTexture;

    fn configure(&mut self, width: u32, height: u32) {
        // Beyond the device's limit configure would fail validation (and panic): clamp.
        let max = self.device.limits().max_texture_dimension_2d;
        self.config.width = width.min(max);
        self.config.height = height.min(max);
        self.surface.configure(&self.device, &self.config);
    }

    fn recreate(&mut self) -> Result<(), SurfaceError> {
        log::warn!("window: surface lost; recreating it");
        self.surface = self
            .instance
            .create_surface(self.window.clone())
            .map_err(|e| SurfaceError::Recreate(e.to_string()))?;
        Ok(())
    }

    fn acquire(&mut self) -> Acquire<wgpu::SurfaceTexture> {
        match self.surface.get_current_texture() {
            wgpu::CurrentSurfaceTexture::Success(f) => Acquire::Ok(f),
            wgpu::CurrentSurfaceTexture::Suboptimal(f) => Acquire::Suboptimal(f),
            wgpu::CurrentSurfaceTexture::Timeout => Acquire::Timeout,
            wgpu::CurrentSurfaceTexture::Occluded => Acquire::Occluded,
            wgpu::CurrentSurfaceTexture::Outdated => Acquire::Outdated,
            wgpu::CurrentSurfaceTexture::Lost => Acquire::Lost,
            wgpu::CurrentSurfaceTexture::Validation => Acquire::Validation,
        }
    }
}

struct Gfx {
    present: Presenter,
    queue: wgpu::Queue,
    renderer: AvatarRenderer,
    hud: Hud,
    surface: SurfaceState,
    /// Pending [`WindowHandle::capture`] requests, answered with the next frame.
    captures: Vec<CaptureReply>,
}

struct App {
    avatar: Option<Avatar>,
    options: WindowOptions,
    source: FaceSource,
    gfx: Option<Gfx>,
    error: Option<WindowError>,
    stats: WindowStats,
    frames: Arc<AtomicU64>,
    hud_visible: Arc<AtomicBool>,
    t0: Instant,
    next_redraw: Instant,
    /// The face last drawn, and when (seconds since `t0`), for [`WindowOptions::redraw_on_change`].
    last_drawn: Option<(FaceState, f64)>,
    /// A resize, command or first frame asks for a draw even if the face did not change.
    force_draw: bool,
    /// When [`run`] was called.
    opened: Instant,
}

/// Opens the window and runs until it is closed. `on_start` gets a [`WindowHandle`] before the loop starts
/// (move it to another thread to stop or resize the window). On Linux the loop may run on any thread.
pub fn run(
    avatar: Avatar,
    options: WindowOptions,
    source: FaceSource,
    on_start: impl FnOnce(WindowHandle),
) -> Result<WindowStats, WindowError> {
    let opened = Instant::now();
    let mut builder = EventLoop::<Command>::with_user_event();
    #[cfg(any(target_os = "linux", target_os = "freebsd"))]
    {
        use winit::platform::x11::EventLoopBuilderExtX11;
        EventLoopBuilderExtX11::with_any_thread(&mut builder, true);
    }
    let event_loop = builder.build()?;
    let event_loop_ms = opened.elapsed().as_millis() as u64;
    event_loop.set_control_flow(ControlFlow::Poll);
    if options.nice != 0 {
        match crate::rt::set_thread_nice(options.nice) {
            Ok(()) => log::info!(
                "window: render thread at niceness {} (the inference goes first)",
                options.nice
            ),
            Err(e) => log::warn!(
                "window: cannot set the render thread's niceness to {}: {e}",
                options.nice
            ),
        }
    }
    let frames = Arc::new(AtomicU64::new(0));
    let hud_visible = Arc::new(AtomicBool::new(options.hud));
    on_start(WindowHandle {
        proxy: event_loop.create_proxy(),
        frames: frames.clone(),
        hud_visible: hud_visible.clone(),
    });
    let mut app = App {
        avatar: Some(avatar),
        options,
        source,
        gfx: None,
        error: None,
        stats: WindowStats {
            startup: StartupSteps {
                event_loop_ms,
                ..Default::default()
            },
            ..Default::default()
        },
        frames,
        hud_visible,
        t0: Instant::now(),
        next_redraw: Instant::now(),
        last_drawn: None,
        force_draw: true,
        opened,
    };
    event_loop.run_app(&mut app)?;
    match app.error.take() {
        Some(e) => Err(e),
        None => Ok(app.stats),
    }
}

impl App {
    fn init(&mut self, el: &ActiveEventLoop) -> Result<(), WindowError> {
        let o = &self.options;
        let mut attrs = Window::default_attributes()
            .with_title(o.title.clone())
            .with_inner_size(PhysicalSize::new(o.width.max(1), o.height.max(1)));
        if o.mode == WindowMode::Overlay {
            attrs = attrs
                .with_transparent(true)
                .with_decorations(false)
                .with_window_level(WindowLevel::AlwaysOnTop);
        }
        let window = Arc::new(el.create_window(attrs)?);
        let ms = |t: Instant| t.elapsed().as_millis() as u64;
        self.stats.startup.window_ms = ms(self.opened);
        let (instance, surface, adapter) = window_adapter(el, &window, o.mode)?;
        // lavapipe's Vulkan X11 swapchain shows nothing in a 32-bit (transparent) window: use GL there.
        let info = adapter.get_info();
        let (instance, surface, adapter) = if o.mode == WindowMode::Overlay
            && info.device_type == wgpu::DeviceType::Cpu
            && info.backend == wgpu::Backend::Vulkan
            && std::env::var_os("WGPU_BACKEND").is_none()
        {
            drop(surface);
            drop(instance);
            match surface_and_adapter(el, &window, Some(wgpu::Backends::GL)) {
                Ok(gl) => gl,
                Err(e) => {
                    log::warn!(
                        "overlay: GL fallback failed ({}); using {}",
                        crate::error::chain(&e),
                        info.name
                    );
                    surface_and_adapter(el, &window, None)?
                }
            }
        } else {
            (instance, surface, adapter)
        };
        self.stats.startup.adapter_ms = ms(self.opened);
        let (device, queue) =
            pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
                label: Some("adamesh window"),
                ..Default::default()
            }))?;
        self.stats.startup.device_ms = ms(self.opened);
        let size = window.inner_size();
        let mut config = surface
            .get_default_config(&adapter, size.width.max(1), size.height.max(1))
            .ok_or(WindowError::SurfaceUnsupported)?;
        let caps = surface.get_capabilities(&adapter);
        if o.allow_capture {
            if caps.usages.contains(wgpu::TextureUsages::COPY_SRC) {
                config.usage |= wgpu::TextureUsages::COPY_SRC;
            } else {
                log::warn!("window: this surface cannot be read back; captures will fail");
            }
        }
        if o.mode == WindowMode::Overlay {
            match overlay_alpha(adapter.get_info().backend, &caps.alpha_modes) {
                OverlayAlpha::Mode(m) => config.alpha_mode = m,
                OverlayAlpha::ArgbVisual => log::info!(
                    "overlay: GL surface (alpha modes {:?}): the window's ARGB visual carries the alpha to the \
                     compositor",
                    caps.alpha_modes
                ),
                OverlayAlpha::None => log::warn!(
                    "overlay: the surface offers no transparent alpha mode ({:?}); the background shows black",
                    caps.alpha_modes
                ),
            }
        }
        let background = match o.mode {
            WindowMode::Normal => Background::default(),
            WindowMode::Overlay => Background::Transparent,
            WindowMode::ChromaKey => Background::ChromaKey,
        };
        let options = RenderOptions {
            background,
            sample_count: supported_sample_count(&adapter, config.format, o.sample_count),
            ..Default::default()
        };
        let avatar = self.avatar.take().ok_or(WindowError::AlreadyStarted)?;
        let renderer = AvatarRenderer::new(&device, config.format, avatar, options)?;
        let hud = Hud::new(
            &device,
            config.format,
            HudState::new(o.hud, o.stats.clone()),
        );
        self.stats.startup.renderer_ms = ms(self.opened);
        let info = adapter.get_info();
        log::info!(
            "window: adapter {} ({:?}), surface {:?} {:?} {}x{}, MSAA {}",
            info.name,
            info.backend,
            config.format,
            config.alpha_mode,
            config.width,
            config.height,
            options.sample_count
        );
        let mut gfx = Gfx {
            present: Presenter {
                instance,
                window,
                surface,
                device,
                config,
            },
            queue,
            renderer,
            hud,
            surface: SurfaceState::new(),
            captures: Vec::new(),
        };
        self.stats.alpha_mode = gfx.present.config.alpha_mode;
        gfx.surface
            .resize(&mut gfx.present, size.width, size.height);
        gfx.present.window.request_redraw();
        self.gfx = Some(gfx);
        self.sync_stats();
        Ok(())
    }

    fn sync_stats(&mut self) {
        if let Some(g) = &self.gfx {
            let c = g.surface.counters;
            self.stats.configures = c.configures;
            self.stats.skipped = c.skipped;
            self.stats.zero_size = c.zero_size;
            self.stats.recreations = c.recreations;
            self.hud_visible
                .store(g.hud.state.visible(), Ordering::Relaxed);
        }
    }

    fn redraw(&mut self) -> Result<(), WindowError> {
        let r = self.draw();
        self.sync_stats();
        r
    }

    fn draw(&mut self) -> Result<(), WindowError> {
        let Some(g) = self.gfx.as_mut() else {
            return Ok(());
        };
        let now = self.t0.elapsed().as_secs_f64();
        let face = (self.source)(now);
        if self.options.redraw_on_change && !self.force_draw && g.captures.is_empty() {
            let hud_due =
                g.hud.state.visible() && self.last_drawn.is_none_or(|(_, t)| now - t >= HUD_REDRAW);
            if !hud_due && self.last_drawn.is_some_and(|(f, _)| f == face) {
                return Ok(());
            }
        }
        let size = g.present.window.inner_size();
        let frame = match g.surface.acquire(&mut g.present, size.width, size.height)? {
            Next::Draw(f) => f,
            // Zero-sized: nothing to draw until the next resize (the paced redraws keep coming).
            Next::Skip(_) => return Ok(()),
        };
        self.force_draw = false;
        self.last_drawn = Some((face, now));
        let view = frame.texture.create_view(&Default::default());
        let (w, h) = (frame.texture.width(), frame.texture.height());
        let device = &g.present.device;
        g.renderer.prepare(device, &g.queue, &face, w, h)?;
        let mut encoder = device.create_command_encoder(&wgpu::CommandEncoderDescriptor {
            label: Some("window frame"),
        });
        g.renderer.encode(&mut encoder, &view);
        g.hud.encode(&g.queue, &mut encoder, &view, w, h, now);
        let readback = if g.captures.is_empty() {
            None
        } else {
            Some(copy_out(
                device,
                &mut encoder,
                &frame.texture,
                &g.present.config,
            ))
        };
        g.queue.submit([encoder.finish()]);
        g.present.window.pre_present_notify();
        g.queue.present(frame);
        if let Some(r) = readback {
            let image = r.and_then(|r| r.finish(device, g.present.config.format));
            for reply in g.captures.drain(..) {
                let _ = reply.send(image.clone());
            }
        }
        g.hud.state.frame_presented();
        if self.stats.first_present_ms.is_none() {
            let at = self.opened.elapsed().as_millis() as u64;
            self.stats.first_present_ms = Some(at);
            self.stats.startup.first_present_ms = at;
        }
        self.stats.frames += 1;
        self.frames.store(self.stats.frames, Ordering::Relaxed);
        // The next redraw is requested by about_to_wait at the paced time.
        Ok(())
    }

    fn fail(&mut self, el: &ActiveEventLoop, e: WindowError) {
        log::error!("window: {}", crate::error::chain(&e));
        self.error = Some(e);
        el.exit();
    }
}

/// A surface for `window` and an adapter that can present to it (`backends` overrides the environment's).
/// How an overlay's transparent background reaches the screen.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum OverlayAlpha {
    /// Configure the surface with this (pre-multiplied, post-multiplied or inherited) alpha mode.
    Mode(wgpu::CompositeAlphaMode),
    /// wgpu's GL backend reports only an opaque mode, yet renders into the window's 32-bit ARGB visual
    /// (`with_transparent`), whose alpha a compositor uses: the background is transparent (checked under
    /// xcompmgr by `tests/overlay_transparency.rs`).
    ArgbVisual,
    /// No way to transparency: the background shows black.
    None,
}

/// The alpha handling for an overlay on `backend` whose surface offers `offered`: the first transparent mode
/// offered (pre-multiplied first: the transparent clear (0, 0, 0, 0) around
/// the opaque face, averaged by MSAA at its edges, is pre-multiplied colour).
fn overlay_alpha(backend: wgpu::Backend, offered: &[wgpu::CompositeAlphaMode]) -> OverlayAlpha {
    let wanted = [
        wgpu::CompositeAlphaMode::PreMultiplied,
        wgpu::CompositeAlphaMode::PostMultiplied,
        wgpu::CompositeAlphaMode::Inherit,
    ];
    match wanted.into_iter().find(|m| offered.contains(m)) {
        Some(m) => OverlayAlpha::Mode(m),
        None if backend == wgpu::Backend::Gl => OverlayAlpha::ArgbVisual,
        None => OverlayAlpha::None,
    }
}

/// The surface and adapter for a window in `mode`. Without `WGPU_BACKEND`, a normal or chroma-key window first
/// asks the primary backends only (Vulkan, Metal, DX12): their adapter is taken when it is a GPU, or when it is a
/// CPU rasterizer and no DRM device node exists ([`gl_could_offer_a_gpu`]), where the GL backend could only add
/// another CPU rasterizer; starting GL (EGL, a second llvmpipe) took ~0.1-0.3 s of the window's start-up on
/// lavapipe. Otherwise (and for the overlay) every backend the environment allows is asked, as before.
fn window_adapter(
    el: &ActiveEventLoop,
    window: &Arc<Window>,
    mode: WindowMode,
) -> Result<(wgpu::Instance, wgpu::Surface<'static>, wgpu::Adapter), WindowError> {
    if mode != WindowMode::Overlay && std::env::var_os("WGPU_BACKEND").is_none() {
        if let Ok((instance, surface, adapter)) =
            surface_and_adapter(el, window, Some(wgpu::Backends::PRIMARY))
        {
            let cpu = adapter.get_info().device_type == wgpu::DeviceType::Cpu;
            if !cpu || !gl_could_offer_a_gpu(std::path::Path::new("/dev/dri")) {
                return Ok((instance, surface, adapter));
            }
            drop(surface);
            drop(instance);
        }
    }
    surface_and_adapter(el, window, None)
}

/// Whether a GL driver could offer a GPU here: Mesa's hardware drivers need a DRM node (`card*` or `renderD*`)
/// under `dri` (`/dev/dri`); other platforms have no such test and answer true.
fn gl_could_offer_a_gpu(dri: &std::path::Path) -> bool {
    if !cfg!(any(target_os = "linux", target_os = "freebsd")) {
        return true;
    }
    match std::fs::read_dir(dri) {
        Ok(entries) => entries.flatten().any(|e| {
            let name = e.file_name();
            let name = name.to_string_lossy();
            name.starts_with("card") || name.starts_with("renderD")
        }),
        Err(_) => false,
    }
}

fn surface_and_adapter(
    el: &ActiveEventLoop,
    window: &Arc<Window>,
    backends: Option<wgpu::Backends>,
) -> Result<(wgpu::Instance, wgpu::Surface<'static>, wgpu::Adapter), WindowError> {
    let mut desc = wgpu::InstanceDescriptor::new_with_display_handle_from_env(Box::new(
        el.owned_display_handle(),
    ));
    if let Some(b) = backends {
        desc.backends = b;
    }
    let instance = wgpu::Instance::new(desc);
    let surface = instance.create_surface(window.clone())?;
    let adapter = pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions {
        compatible_surface: Some(&surface),
        ..Default::default()
    }))
    .map_err(|e| WindowError::NoAdapter(e.to_string()))?;
    Ok((instance, surface, adapter))
}

/// A frame's copy into a mappable buffer.
struct Readback {
    buffer: wgpu::Buffer,
    width: u32,
    height: u32,
    padded_row: u32,
}

/// Records a copy of `texture` into a new buffer (captures only: not per frame).
fn copy_out(
    device: &wgpu::Device,
    encoder: &mut wgpu::CommandEncoder,
    texture: &wgpu::Texture,
    config: &wgpu::SurfaceConfiguration,
) -> Result<Readback, String> {
    if !config.usage.contains(wgpu::TextureUsages::COPY_SRC) {
        return Err("the surface cannot be read back (allow_capture is off or unsupported)".into());
    }
    if !matches!(
        config.format.remove_srgb_suffix(),
        wgpu::TextureFormat::Rgba8Unorm | wgpu::TextureFormat::Bgra8Unorm
    ) {
        return Err(format!(
            "capture of {:?} surfaces is not supported",
            config.format
        ));
    }
    let (width, height) = (texture.width(), texture.height());
    let align = wgpu::COPY_BYTES_PER_ROW_ALIGNMENT;
    let padded_row = (width * 4).div_ceil(align) * align;
    let buffer = device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("window capture"),
        size: padded_row as u64 * height as u64,
        usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    });
    encoder.copy_texture_to_buffer(
        texture.as_image_copy(),
        wgpu::TexelCopyBufferInfo {
            buffer: &buffer,
            layout: wgpu::TexelCopyBufferLayout {
                offset: 0,
                bytes_per_row: Some(padded_row),
                rows_per_image: Some(height),
            },
        },
        texture.size(),
    );
    Ok(Readback {
        buffer,
        width,
        height,
        padded_row,
    })
}

impl Readback {
    /// Waits for the copy and returns RGBA8 pixels (BGRA surfaces swizzled).
    fn finish(
        self,
        device: &wgpu::Device,
        format: wgpu::TextureFormat,
    ) -> Result<RgbaImage, String> {
        let slice = self.buffer.slice(..);
        let (tx, rx) = std::sync::mpsc::channel();
        slice.map_async(wgpu::MapMode::Read, move |r| {
            let _ = tx.send(r);
        });
        device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| e.to_string())?;
        rx.recv()
            .map_err(|e| e.to_string())?
            .map_err(|e| e.to_string())?;
        let bgra = format.remove_srgb_suffix() == wgpu::TextureFormat::Bgra8Unorm;
        let mut pixels = Vec::with_capacity((self.width * self.height * 4) as usize);
        {
            let data = slice.get_mapped_range().map_err(|e| e.to_string())?;
            for row in data.chunks_exact(self.padded_row as usize) {
                for p in row[..(self.width * 4) as usize].chunks_exact(4) {
                    if bgra {
                        pixels.extend_from_slice(&[p[2], p[1], p[0], p[3]]);
                    } else {
                        pixels.extend_from_slice(p);
                    }
                }
            }
        }
        Ok(RgbaImage {
            width: self.width,
            height: self.height,
            pixels,
        })
    }
}

/// Whether a key event is the HUD toggle: H (either case, any layout that types it), pressed, not a repeat.
fn is_hud_toggle(key: &winit::keyboard::Key, state: ElementState, repeat: bool) -> bool {
    state == ElementState::Pressed
        && !repeat
        && matches!(key, winit::keyboard::Key::Character(c) if c.eq_ignore_ascii_case("h"))
}

impl ApplicationHandler<Command> for App {
    fn about_to_wait(&mut self, el: &ActiveEventLoop) {
        let period =
            std::time::Duration::from_secs_f64(1.0 / self.options.max_fps.clamp(1.0, 240.0));
        let now = Instant::now();
        if now >= self.next_redraw {
            if let Some(g) = &self.gfx {
                g.present.window.request_redraw();
            }
            self.next_redraw = (self.next_redraw + period).max(now);
        }
        el.set_control_flow(ControlFlow::WaitUntil(self.next_redraw));
    }

    fn resumed(&mut self, el: &ActiveEventLoop) {
        if self.gfx.is_some() || self.error.is_some() {
            return;
        }
        if let Err(e) = self.init(el) {
            self.fail(el, e);
        }
    }

    fn user_event(&mut self, el: &ActiveEventLoop, cmd: Command) {
        if matches!(cmd, Command::Stop) {
            el.exit();
            return;
        }
        let Some(g) = self.gfx.as_mut() else {
            return;
        };
        match cmd {
            Command::Stop => {}
            Command::Resize(w, h) => {
                let _ = g.present.window.request_inner_size(PhysicalSize::new(w, h));
            }
            Command::SetVisible(v) => g.present.window.set_visible(v),
            Command::SetHud(v) => g.hud.state.set_visible(v),
            Command::ToggleHud => g.hud.state.toggle(),
            Command::Capture(reply) => g.captures.push(reply),
        }
        self.force_draw = true;
        g.present.window.request_redraw();
        self.sync_stats();
    }

    fn window_event(&mut self, el: &ActiveEventLoop, _id: WindowId, ev: WindowEvent) {
        match ev {
            WindowEvent::CloseRequested => el.exit(),
            WindowEvent::Resized(size) => {
                if let Some(g) = self.gfx.as_mut() {
                    g.surface.resize(&mut g.present, size.width, size.height);
                    g.present.window.request_redraw();
                }
                self.force_draw = true;
                self.sync_stats();
            }
            WindowEvent::KeyboardInput { event, .. }
                if is_hud_toggle(&event.logical_key, event.state, event.repeat) =>
            {
                if let Some(g) = self.gfx.as_mut() {
                    g.hud.state.toggle();
                    g.present.window.request_redraw();
                }
                self.force_draw = true;
                self.sync_stats();
            }
            WindowEvent::RedrawRequested => {
                if let Err(e) = self.redraw() {
                    self.fail(el, e);
                }
            }
            _ => {}
        }
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn gl_gpu_needs_a_drm_node() {
        let dir = tempfile::tempdir().unwrap();
        let dri = dir.path().join("dri");
        if cfg!(any(target_os = "linux", target_os = "freebsd")) {
            assert!(!super::gl_could_offer_a_gpu(&dri), "no dri folder");
            std::fs::create_dir(&dri).unwrap();
            std::fs::write(dri.join("by-path"), b"").unwrap();
            assert!(!super::gl_could_offer_a_gpu(&dri), "no card or render node");
            std::fs::write(dri.join("renderD128"), b"").unwrap();
            assert!(super::gl_could_offer_a_gpu(&dri));
            std::fs::remove_file(dri.join("renderD128")).unwrap();
            std::fs::write(dri.join("card0"), b"").unwrap();
            assert!(super::gl_could_offer_a_gpu(&dri));
        } else {
            assert!(super::gl_could_offer_a_gpu(&dri));
        }
    }

    #[test]
    fn startup_steps_give_each_steps_own_time() {
        let s = super::StartupSteps {
            event_loop_ms: 12,
            window_ms: 15,
            adapter_ms: 95,
            device_ms: 135,
            renderer_ms: 335,
            first_present_ms: 365,
        };
        assert_eq!(
            s.describe(),
            "event loop 12, window 3, adapter 80, device 40, renderer 200, first frame 30 ms"
        );
        // Before the first present the missing steps read 0 rather than wrapping.
        let early = super::StartupSteps {
            event_loop_ms: 12,
            ..Default::default()
        };
        assert_eq!(
            early.describe(),
            "event loop 12, window 0, adapter 0, device 0, renderer 0, first frame 0 ms"
        );
    }

    #[test]
    fn overlay_alpha_prefers_transparent_modes_and_trusts_gl_argb_visuals() {
        use super::{overlay_alpha, OverlayAlpha};
        use wgpu::{Backend, CompositeAlphaMode as M};
        assert_eq!(
            overlay_alpha(
                Backend::Vulkan,
                &[M::Opaque, M::PostMultiplied, M::PreMultiplied]
            ),
            OverlayAlpha::Mode(M::PreMultiplied)
        );
        assert_eq!(
            overlay_alpha(Backend::Vulkan, &[M::Opaque, M::Inherit]),
            OverlayAlpha::Mode(M::Inherit)
        );
        assert_eq!(
            overlay_alpha(Backend::Gl, &[M::Opaque]),
            OverlayAlpha::ArgbVisual
        );
        assert_eq!(
            overlay_alpha(Backend::Vulkan, &[M::Opaque]),
            OverlayAlpha::None
        );
    }

    use super::*;

    #[test]
    fn latest_from_keeps_the_newest_state() {
        let (tx, rx) = crossbeam_channel::unbounded();
        let mut src = latest_from(rx);
        assert_eq!(src(0.0), FaceState::NEUTRAL);
        let mut a = FaceState::NEUTRAL;
        a.head.yaw = 5.0;
        let mut b = a;
        b.head.yaw = 9.0;
        tx.send(a).unwrap();
        tx.send(b).unwrap();
        assert_eq!(src(0.1).head.yaw, 9.0);
        assert_eq!(src(0.2).head.yaw, 9.0, "holds the last state");
    }

    #[test]
    fn h_toggles_the_hud() {
        use winit::keyboard::{Key, NamedKey};
        let h = Key::Character("h".into());
        let big_h = Key::Character("H".into());
        assert!(is_hud_toggle(&h, ElementState::Pressed, false));
        assert!(is_hud_toggle(&big_h, ElementState::Pressed, false));
        assert!(!is_hud_toggle(&h, ElementState::Released, false));
        assert!(
            !is_hud_toggle(&h, ElementState::Pressed, true),
            "key repeat"
        );
        assert!(!is_hud_toggle(
            &Key::Character("j".into()),
            ElementState::Pressed,
            false
        ));
        assert!(!is_hud_toggle(
            &Key::Named(NamedKey::Home),
            ElementState::Pressed,
            false
        ));
    }
}
