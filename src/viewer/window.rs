//! A winit window showing the avatar: normal, overlay (transparent, undecorated, always on top) and
//! chroma-key modes. Handles resizes, zero-size (minimised) windows and lost or outdated surfaces.
//!
//! The face shown each frame comes from a caller-supplied source closure, called with the seconds since the
//! window opened (wire it to the frame scheduler's latest output, e.g. with [`latest_from`]). [`run`] blocks
//! until the window closes or a [`WindowHandle`] stops it.
//!
//! Overlay transparency needs a compositor. With Mesa lavapipe (Vulkan) a window with the 32-bit ARGB visual
//! stays black under Xvfb, so on a CPU Vulkan adapter the overlay switches to wgpu's GL backend (llvmpipe
//! through EGL) unless `WGPU_BACKEND` is set.

use super::avatar::Avatar;
use super::render::{
    supported_sample_count, AvatarRenderer, Background, RenderError, RenderOptions,
};
use crate::frame::FaceState;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Instant;
use winit::application::ApplicationHandler;
use winit::dpi::PhysicalSize;
use winit::event::WindowEvent;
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
#[derive(Debug, Clone, PartialEq)]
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
}

impl Default for WindowOptions {
    fn default() -> Self {
        WindowOptions {
            title: "AdaMesh Live".into(),
            width: 640,
            height: 480,
            mode: WindowMode::Normal,
            sample_count: 0,
            max_fps: 30.0,
        }
    }
}

/// Why the window could not run.
#[derive(Debug, thiserror::Error)]
pub enum WindowError {
    #[error("event loop: {0} (is DISPLAY or WAYLAND_DISPLAY set?)")]
    EventLoop(#[from] winit::error::EventLoopError),
    #[error("cannot create the window: {0}")]
    CreateWindow(#[from] winit::error::OsError),
    #[error("cannot create the wgpu surface: {0}")]
    CreateSurface(#[from] wgpu::CreateSurfaceError),
    #[error("no wgpu adapter can present to this window: {0}")]
    NoAdapter(String),
    #[error("cannot create the wgpu device: {0}")]
    Device(#[from] wgpu::RequestDeviceError),
    #[error("the surface cannot be configured for this adapter")]
    SurfaceUnsupported,
    #[error("surface validation error")]
    SurfaceValidation,
    #[error(transparent)]
    Render(#[from] RenderError),
    #[error("the window was initialised twice")]
    AlreadyStarted,
}

/// Commands from other threads.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Command {
    Stop,
    /// Ask the window system for a new inner size (physical pixels).
    Resize(u32, u32),
}

/// Controls a running window from another thread.
#[derive(Clone)]
pub struct WindowHandle {
    proxy: EventLoopProxy<Command>,
    frames: Arc<AtomicU64>,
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

    /// Frames presented so far.
    pub fn frames(&self) -> u64 {
        self.frames.load(Ordering::Relaxed)
    }
}

/// What happened while the window ran.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct WindowStats {
    pub frames: u64,
    /// Surface (re)configurations, the first one included.
    pub configures: u64,
    /// Frames skipped because the surface was lost, outdated, timed out, occluded or zero-sized.
    pub skipped: u64,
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

struct Gfx {
    window: Arc<Window>,
    surface: wgpu::Surface<'static>,
    device: wgpu::Device,
    queue: wgpu::Queue,
    config: wgpu::SurfaceConfiguration,
    renderer: AvatarRenderer,
    /// The last frame was suboptimal: reconfigure before the next.
    stale: bool,
}

struct App {
    avatar: Option<Avatar>,
    options: WindowOptions,
    source: FaceSource,
    gfx: Option<Gfx>,
    error: Option<WindowError>,
    stats: WindowStats,
    frames: Arc<AtomicU64>,
    t0: Instant,
    next_redraw: Instant,
}

/// Opens the window and runs until it is closed. `on_start` gets a [`WindowHandle`] before the loop starts
/// (move it to another thread to stop or resize the window). On Linux the loop may run on any thread.
pub fn run(
    avatar: Avatar,
    options: WindowOptions,
    source: FaceSource,
    on_start: impl FnOnce(WindowHandle),
) -> Result<WindowStats, WindowError> {
    let mut builder = EventLoop::<Command>::with_user_event();
    #[cfg(any(target_os = "linux", target_os = "freebsd"))]
    {
        use winit::platform::x11::EventLoopBuilderExtX11;
        EventLoopBuilderExtX11::with_any_thread(&mut builder, true);
    }
    let event_loop = builder.build()?;
    event_loop.set_control_flow(ControlFlow::Poll);
    let frames = Arc::new(AtomicU64::new(0));
    on_start(WindowHandle {
        proxy: event_loop.create_proxy(),
        frames: frames.clone(),
    });
    let mut app = App {
        avatar: Some(avatar),
        options,
        source,
        gfx: None,
        error: None,
        stats: WindowStats::default(),
        frames,
        t0: Instant::now(),
        next_redraw: Instant::now(),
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
        let (surface, adapter) = surface_and_adapter(el, &window, None)?;
        // lavapipe's Vulkan X11 swapchain shows nothing in a 32-bit (transparent) window: use GL there.
        let info = adapter.get_info();
        let (surface, adapter) = if o.mode == WindowMode::Overlay
            && info.device_type == wgpu::DeviceType::Cpu
            && info.backend == wgpu::Backend::Vulkan
            && std::env::var_os("WGPU_BACKEND").is_none()
        {
            drop(surface);
            match surface_and_adapter(el, &window, Some(wgpu::Backends::GL)) {
                Ok(gl) => gl,
                Err(e) => {
                    log::warn!("overlay: GL fallback failed ({e}); using {}", info.name);
                    surface_and_adapter(el, &window, None)?
                }
            }
        } else {
            (surface, adapter)
        };
        let (device, queue) =
            pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
                label: Some("adamesh window"),
                ..Default::default()
            }))?;
        let size = window.inner_size();
        let mut config = surface
            .get_default_config(&adapter, size.width.max(1), size.height.max(1))
            .ok_or(WindowError::SurfaceUnsupported)?;
        let caps = surface.get_capabilities(&adapter);
        if o.mode == WindowMode::Overlay {
            let wanted = [
                wgpu::CompositeAlphaMode::PreMultiplied,
                wgpu::CompositeAlphaMode::PostMultiplied,
                wgpu::CompositeAlphaMode::Inherit,
            ];
            match wanted.into_iter().find(|m| caps.alpha_modes.contains(m)) {
                Some(m) => config.alpha_mode = m,
                None => log::warn!(
                    "overlay: the surface has no transparent alpha mode; background is black"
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
            window,
            surface,
            device,
            queue,
            config,
            renderer,
            stale: false,
        };
        if size.width > 0 && size.height > 0 {
            configure(&mut gfx, &mut self.stats);
        }
        gfx.window.request_redraw();
        self.gfx = Some(gfx);
        Ok(())
    }

    fn redraw(&mut self) -> Result<(), WindowError> {
        let Some(g) = self.gfx.as_mut() else {
            return Ok(());
        };
        let size = g.window.inner_size();
        if size.width == 0 || size.height == 0 {
            // Minimised or zero-sized: nothing to draw until the next resize.
            self.stats.skipped += 1;
            return Ok(());
        }
        if g.stale || (size.width, size.height) != (g.config.width, g.config.height) {
            configure(g, &mut self.stats);
        }
        let frame = match g.surface.get_current_texture() {
            wgpu::CurrentSurfaceTexture::Success(f) => f,
            wgpu::CurrentSurfaceTexture::Suboptimal(f) => {
                // Draw this one, reconfigure before the next.
                g.stale = true;
                f
            }
            wgpu::CurrentSurfaceTexture::Outdated | wgpu::CurrentSurfaceTexture::Lost => {
                configure(g, &mut self.stats);
                self.stats.skipped += 1;
                g.window.request_redraw();
                return Ok(());
            }
            wgpu::CurrentSurfaceTexture::Timeout | wgpu::CurrentSurfaceTexture::Occluded => {
                self.stats.skipped += 1;
                g.window.request_redraw();
                return Ok(());
            }
            wgpu::CurrentSurfaceTexture::Validation => return Err(WindowError::SurfaceValidation),
        };
        let face = (self.source)(self.t0.elapsed().as_secs_f64());
        let view = frame.texture.create_view(&Default::default());
        let (w, h) = (frame.texture.width(), frame.texture.height());
        g.renderer.render(&g.device, &g.queue, &view, w, h, &face)?;
        g.window.pre_present_notify();
        g.queue.present(frame);
        self.stats.frames += 1;
        self.frames.store(self.stats.frames, Ordering::Relaxed);
        // The next redraw is requested by about_to_wait at the paced time.
        Ok(())
    }

    fn fail(&mut self, el: &ActiveEventLoop, e: WindowError) {
        log::error!("window: {e}");
        self.error = Some(e);
        el.exit();
    }
}

/// A surface for `window` and an adapter that can present to it (`backends` overrides the environment's).
fn surface_and_adapter(
    el: &ActiveEventLoop,
    window: &Arc<Window>,
    backends: Option<wgpu::Backends>,
) -> Result<(wgpu::Surface<'static>, wgpu::Adapter), WindowError> {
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
    Ok((surface, adapter))
}

fn configure(g: &mut Gfx, stats: &mut WindowStats) {
    let size = g.window.inner_size();
    if size.width == 0 || size.height == 0 {
        return;
    }
    g.config.width = size.width;
    g.config.height = size.height;
    g.surface.configure(&g.device, &g.config);
    g.stale = false;
    stats.configures += 1;
}

impl ApplicationHandler<Command> for App {
    fn about_to_wait(&mut self, el: &ActiveEventLoop) {
        let period =
            std::time::Duration::from_secs_f64(1.0 / self.options.max_fps.clamp(1.0, 240.0));
        let now = Instant::now();
        if now >= self.next_redraw {
            if let Some(g) = &self.gfx {
                g.window.request_redraw();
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
        match cmd {
            Command::Stop => el.exit(),
            Command::Resize(w, h) => {
                if let Some(g) = &self.gfx {
                    let _ = g.window.request_inner_size(PhysicalSize::new(w, h));
                    g.window.request_redraw();
                }
            }
        }
    }

    fn window_event(&mut self, el: &ActiveEventLoop, _id: WindowId, ev: WindowEvent) {
        match ev {
            WindowEvent::CloseRequested => el.exit(),
            WindowEvent::Resized(size) => {
                if let Some(g) = self.gfx.as_mut() {
                    if size.width > 0 && size.height > 0 {
                        configure(g, &mut self.stats);
                    }
                    g.window.request_redraw();
                }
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
}
