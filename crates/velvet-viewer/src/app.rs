//! The window: the winit event loop, the wgpu surface, egui, and the frame loop that adds
//! frames to the renderers' accumulation and draws the image and the interface.

use std::path::{Path, PathBuf};
use std::sync::{Arc, mpsc};
use std::time::{Duration, Instant};

use egui::TextureId;
use velvet_gpu::wgpu;
use velvet_gpu::{
    ContextOptions, GpuContext, GpuError, MaterialCache, NO_ADAPTER_HELP, PreparedScene,
    RendererOptions,
};
use winit::application::ApplicationHandler;
use winit::dpi::PhysicalSize;
use winit::event::{StartCause, WindowEvent};
use winit::event_loop::{ActiveEventLoop, ControlFlow, EventLoop};
use winit::window::{Window, WindowId};

use crate::error::{Result, ViewerError};
use crate::fsutil::write_png;
use crate::redraw::{self, LastPass, Shown};
use crate::settings::{self, Panels, ViewerSettings};
use crate::stats::Stats;
use crate::ui::{self, Actions, UiState, View, ViewTextures};
use crate::workspace::{Compare, CompareMode, LoadedScene, SceneLoader, Workspace};

/// How often a frame is rendered with GPU timestamps for the statistics.
const TIMING_INTERVAL: Duration = Duration::from_secs(1);

/// How the viewer starts.
#[derive(Clone, Debug, Default)]
pub struct ViewerOptions {
    /// Inner window size, pixels (default: the remembered size).
    pub size: Option<(u32, u32)>,
    /// Use the first adapter whose name contains this.
    pub adapter: Option<String>,
    /// The renderers' options: seed, GPU residual basis, AO taps (the tone map is the
    /// workspace's).
    pub renderer: RendererOptions,
    /// Write a screenshot after this many accumulated frames (the interface is hidden).
    pub screenshot_after: Option<u32>,
    /// Where screenshots go (default: `velvet-screenshot.png` for the scripted one, numbered
    /// files in the working directory for the interactive ones).
    pub screenshot: Option<PathBuf>,
    /// Close the viewer after the scripted screenshot.
    pub exit_after_screenshot: bool,
    /// The scripted screenshot shows the whole window with the interface.
    pub screenshot_ui: bool,
    /// The settings file (default: [`settings::default_path`]).
    pub settings_path: Option<PathBuf>,
    /// Start in this compare mode (divider in the middle).
    pub compare: Option<(CompareMode, u32)>,
}

impl ViewerOptions {
    fn scripted(&self) -> bool {
        self.screenshot_after.is_some()
    }
}

/// Opens the viewer on the scene `spec` (resolved by `loader`, which also resolves the scenes
/// the user opens later) and runs until the window closes.
///
/// # Errors
/// When no window or GPU is available, the first scene cannot be loaded, or the scripted
/// screenshot cannot be written.
pub fn run(spec: &str, loader: SceneLoader, opts: ViewerOptions) -> Result<()> {
    let settings_path = opts.settings_path.clone().or_else(settings::default_path);
    let (settings, warning) = match &settings_path {
        Some(p) => ViewerSettings::load_or_default(p),
        None => (ViewerSettings::default(), None),
    };
    if let Some(w) = &warning {
        eprintln!("warning: {w}");
    }
    // The display first: without one there is no point in loading materials.
    let event_loop = EventLoop::new().map_err(|e| {
        ViewerError::Window(format!(
            "cannot connect to the display ({e}); the viewer needs X11 or Wayland \
             (DISPLAY or WAYLAND_DISPLAY); use `velvet render` without one"
        ))
    })?;
    let initial = loader(spec)
        .map_err(|e| ViewerError::Load { spec: spec.to_string(), message: describe(e.as_ref()) })?;
    let prepared = PreparedScene::new(initial.scene.clone(), &mut MaterialCache::new())?;
    let mut panels = settings.panels;
    if opts.scripted() && !opts.screenshot_ui {
        panels.ui = false;
    }
    let mut app = App {
        opts,
        settings,
        settings_path,
        panels,
        loader,
        initial: Some((initial, prepared)),
        gfx: None,
        error: None,
        loading: None,
        pending_message: warning,
        scripted_start: None,
        done: false,
    };
    event_loop.run_app(&mut app).map_err(|e| ViewerError::Window(e.to_string()))?;
    if let Some(e) = app.error.take() {
        return Err(e);
    }
    Ok(())
}

type LoadResult = std::result::Result<(LoadedScene, PreparedScene), String>;

struct Loading {
    spec: String,
    rx: mpsc::Receiver<LoadResult>,
}

struct App {
    opts: ViewerOptions,
    settings: ViewerSettings,
    settings_path: Option<PathBuf>,
    panels: Panels,
    loader: SceneLoader,
    initial: Option<(LoadedScene, PreparedScene)>,
    gfx: Option<Gfx>,
    error: Option<ViewerError>,
    loading: Option<Loading>,
    pending_message: Option<String>,
    /// When the scripted run's timing started (after its first frame) and the frames then.
    scripted_start: Option<(Instant, u32)>,
    done: bool,
}

struct Gfx {
    window: Arc<Window>,
    surface: wgpu::Surface<'static>,
    config: wgpu::SurfaceConfiguration,
    reconfigure: bool,
    egui_ctx: egui::Context,
    egui_state: egui_winit::State,
    egui_renderer: egui_wgpu::Renderer,
    tex_main: (wgpu::Texture, TextureId),
    tex_second: Option<(wgpu::Texture, TextureId)>,
    ws: Workspace,
    ui: UiState,
    stats: Stats,
    last_redraw: Instant,
    last_batch: u32,
    /// Whether the user moved something in the last redraw.
    last_interacting: bool,
    /// Window events for egui since its last pass.
    input_pending: bool,
    /// The last egui pass, for deciding whether the next redraw needs one.
    last_pass: Option<LastPass>,
    /// The last pass's paint jobs and the screen they were laid out for: drawn again by the
    /// redraws that skip the pass (egui-wgpu's renderer keeps their vertex and index buffers
    /// from the last `update_buffers`).
    jobs: Vec<egui::ClippedPrimitive>,
    screen: egui_wgpu::ScreenDescriptor,
    /// Scenes opened (the first counts).
    scene: u64,
}

fn title(spec: &str) -> String {
    format!("Velvet - {spec}")
}

fn describe(e: &(dyn std::error::Error + 'static)) -> String {
    let mut s = e.to_string();
    let mut cause = e.source();
    while let Some(c) = cause {
        s += &format!(": {c}");
        cause = c.source();
    }
    s
}

impl App {
    fn init(&mut self, event_loop: &ActiveEventLoop) -> Result<Gfx> {
        let (loaded, prepared) =
            self.initial.take().ok_or_else(|| ViewerError::Invalid("no scene".into()))?;
        let [sw, sh] = self.settings.window_size;
        let (w, h) = self.opts.size.unwrap_or((sw, sh));
        let attrs = Window::default_attributes()
            .with_title(title(&loaded.spec))
            .with_inner_size(PhysicalSize::new(w, h));
        let window = Arc::new(
            event_loop
                .create_window(attrs)
                .map_err(|e| ViewerError::Window(format!("cannot open a window: {e}")))?,
        );
        let instance = wgpu::Instance::new(wgpu::InstanceDescriptor::new_with_display_handle(
            Box::new(event_loop.owned_display_handle()),
        ));
        let surface = instance
            .create_surface(window.clone())
            .map_err(|e| ViewerError::Window(format!("cannot draw into the window: {e}")))?;
        let ctx = match &self.opts.adapter {
            Some(name) => {
                let opts = ContextOptions { adapter: Some(name.clone()), ..Default::default() };
                let c = GpuContext::with_instance(instance, &opts)?;
                if !c.adapter.is_surface_supported(&surface) {
                    return Err(ViewerError::Window(format!(
                        "adapter `{}` cannot draw into this window",
                        c.info.name
                    )));
                }
                c
            }
            None => {
                let adapter =
                    pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions {
                        power_preference: wgpu::PowerPreference::HighPerformance,
                        force_fallback_adapter: false,
                        compatible_surface: Some(&surface),
                        apply_limit_buckets: false,
                    }))
                    .map_err(|e| GpuError::NoAdapter(format!("{NO_ADAPTER_HELP} ({e})")))?;
                GpuContext::from_adapter(instance, adapter, &ContextOptions::default())?
            }
        };
        eprintln!("adapter: {}", ctx.describe());
        let size = window.inner_size();
        let (w, h) = (size.width.max(1), size.height.max(1));
        let mut config = surface.get_default_config(&ctx.adapter, w, h).ok_or_else(|| {
            ViewerError::Window(format!(
                "adapter `{}` cannot present to this window",
                ctx.info.name
            ))
        })?;
        let caps = surface.get_capabilities(&ctx.adapter);
        // egui blends in gamma space: prefer a non-sRGB 8-bit format.
        config.format = [wgpu::TextureFormat::Bgra8Unorm, wgpu::TextureFormat::Rgba8Unorm]
            .into_iter()
            .find(|f| caps.formats.contains(f))
            .unwrap_or(config.format);
        config.present_mode = if self.opts.scripted() {
            wgpu::PresentMode::AutoNoVsync
        } else {
            wgpu::PresentMode::AutoVsync
        };
        config.desired_maximum_frame_latency = 2;
        surface.configure(&ctx.device, &config);

        let egui_ctx = egui::Context::default();
        egui_ctx.set_fonts(crate::fonts::definitions());
        // One pass per redraw: a discarded-and-repeated pass would apply the pointer's camera
        // movement twice.
        egui_ctx.options_mut(|o| o.max_passes = std::num::NonZeroUsize::MIN);
        let egui_state = egui_winit::State::new(
            egui_ctx.clone(),
            egui::ViewportId::ROOT,
            &window,
            Some(window.scale_factor() as f32),
            None,
            Some(ctx.limits.max_texture_dimension_2d as usize),
        );
        let mut egui_renderer = egui_wgpu::Renderer::new(
            &ctx.device,
            config.format,
            egui_wgpu::RendererOptions::default(),
        );
        let mut ws = Workspace::new(&ctx, loaded, prepared, (w, h), self.opts.renderer)?;
        if let Some(n) = self.opts.screenshot_after {
            ws.max_samples = n.max(1);
        }
        if let Some((mode, k)) = self.opts.compare {
            ws.compare = Compare { mode, k, ..Default::default() };
            if !self.opts.scripted() {
                self.panels.compare = true;
            }
        }
        let tex = ws.main_renderer().output_texture().clone();
        let id = register(&mut egui_renderer, &ctx.device, &tex);
        let mut ui = UiState::default();
        if let Some(m) = self.pending_message.take() {
            ui.error(m);
        }
        if !self.opts.scripted() {
            self.settings.remember_scene(&ws.spec);
        }
        Ok(Gfx {
            window,
            surface,
            config,
            reconfigure: false,
            egui_ctx,
            egui_state,
            egui_renderer,
            tex_main: (tex, id),
            tex_second: None,
            ws,
            ui,
            stats: Stats::default(),
            last_redraw: Instant::now(),
            last_batch: 0,
            last_interacting: false,
            input_pending: true,
            last_pass: None,
            jobs: Vec::new(),
            screen: egui_wgpu::ScreenDescriptor { size_in_pixels: [w, h], pixels_per_point: 1.0 },
            scene: 1,
        })
    }

    fn save_settings(&mut self) {
        if self.opts.scripted() {
            return;
        }
        if let Some(g) = &self.gfx {
            let s = g.window.inner_size();
            self.settings.window_size = [s.width.max(64), s.height.max(64)];
        }
        self.settings.panels = self.panels;
        if let Some(p) = &self.settings_path
            && let Err(e) = self.settings.save(p)
        {
            eprintln!("warning: cannot save the viewer settings: {e}");
        }
    }

    fn quit(&mut self, event_loop: &ActiveEventLoop) {
        self.save_settings();
        event_loop.exit();
    }

    fn start_loading(&mut self, spec: String) {
        let (tx, rx) = mpsc::channel();
        let loader = self.loader.clone();
        let s = spec.clone();
        std::thread::spawn(move || {
            let result = loader(&s).map_err(|e| describe(e.as_ref())).and_then(|loaded| {
                PreparedScene::new(loaded.scene.clone(), &mut MaterialCache::new())
                    .map(|p| (loaded, p))
                    .map_err(|e| describe(&e))
            });
            // The viewer may have closed meanwhile.
            let _ = tx.send(result);
        });
        self.loading = Some(Loading { spec, rx });
    }

    fn poll_loading(&mut self) {
        let Some(l) = &self.loading else { return };
        let result = match l.rx.try_recv() {
            Ok(r) => r,
            Err(mpsc::TryRecvError::Empty) => return,
            Err(mpsc::TryRecvError::Disconnected) => Err("the loader stopped".into()),
        };
        let spec = self.loading.take().map(|l| l.spec).unwrap_or_default();
        let Some(g) = &mut self.gfx else { return };
        match result.and_then(|(loaded, prepared)| {
            let view = (g.config.width, g.config.height);
            Workspace::new(g.ws.gpu(), loaded, prepared, view, self.opts.renderer)
                .map_err(|e| describe(&e))
        }) {
            Ok(ws) => {
                g.ws = ws;
                g.scene += 1;
                g.window.set_title(&title(&g.ws.spec));
                g.stats = Stats::default();
                g.ui.info(format!("opened {spec}"));
                self.settings.remember_scene(&g.ws.spec);
            }
            Err(e) => g.ui.error(format!("cannot open {spec}: {e}")),
        }
    }

    fn redraw(&mut self, event_loop: &ActiveEventLoop) {
        self.poll_loading();
        let App { gfx, panels, settings, loading, opts, .. } = self;
        let Some(g) = gfx else { return };
        let now = Instant::now();
        let dt = now.duration_since(g.last_redraw);
        g.last_redraw = now;
        g.stats.redraws.add(now, 1);
        if g.last_batch > 0 {
            let ms = dt.as_secs_f64() * 1e3 / g.last_batch as f64;
            g.stats.frame_ms.add(ms);
            if !g.last_interacting {
                g.stats.still_frame_ms.add(ms);
            }
        }

        // The interface pass, unless nothing it shows can have changed since the last one;
        // then the last pass's paint jobs are drawn again over the new image.
        let shown = shown_now(g, panels, loading.is_some());
        let run = redraw::pass_needed(now, g.input_pending, &shown, g.last_pass.as_ref());
        let t0 = Instant::now();
        let mut act = Actions::default();
        let mut textures_delta = egui::TexturesDelta::default();
        if run {
            g.input_pending = false;
            let mut raw = g.egui_state.take_egui_input(&g.window);
            // Tab shows or hides the interface unless a text field has the keyboard; taken out
            // before egui sees it, which would move the keyboard focus.
            if !g.egui_ctx.egui_wants_keyboard_input() {
                let before = raw.events.len();
                raw.events.retain(|e| {
                    !matches!(
                        e,
                        egui::Event::Key { key: egui::Key::Tab, pressed: true, modifiers, .. }
                            if modifiers.is_none()
                    )
                });
                if raw.events.len() != before {
                    panels.ui = !panels.ui;
                }
            }
            let textures =
                ViewTextures { main: g.tex_main.1, second: g.tex_second.as_ref().map(|t| t.1) };
            let full = {
                let mut view = View {
                    ws: &mut g.ws,
                    panels,
                    stats: &g.stats,
                    recent: &settings.recent_scenes,
                    textures,
                    dt: dt.as_secs_f32(),
                    loading: loading.as_ref().map(|l| l.spec.as_str()),
                };
                let st = &mut g.ui;
                g.egui_ctx.run_ui(raw, |root| ui::show(root, &mut view, st, &mut act))
            };
            g.last_pass = Some(LastPass::from_output(now, g.last_pass.as_ref(), shown, &full));
            g.egui_state.handle_platform_output(&g.window, full.platform_output);
            let ppp = full.pixels_per_point;
            g.jobs = g.egui_ctx.tessellate(full.shapes, ppp);
            g.screen = egui_wgpu::ScreenDescriptor {
                size_in_pixels: [g.config.width, g.config.height],
                pixels_per_point: ppp,
            };
            textures_delta = full.textures_delta;
            g.stats.passes.add(now, 1);
        }
        let mut ui_s = t0.elapsed().as_secs_f64();

        // What the pass asked for.
        for path in std::mem::take(&mut g.ui.drops) {
            handle_drop(g, &path, &mut act);
        }
        if let Err(e) = g.ws.sync() {
            g.ui.error(e.to_string());
        }
        let stats_shown = panels.ui && panels.statistics;
        // Counting costs a frame and restarts the accumulation: once per configuration, when
        // the pointer is released (not on every step of a slider drag).
        let pointer_down = g.egui_ctx.input(|i| i.pointer.any_down());
        if stats_shown && g.stats.rays_version != Some(g.ws.config_version()) && !pointer_down {
            match g.ws.count_rays() {
                Ok(c) => g.stats.rays = Some(c),
                Err(e) => g.ui.error(e.to_string()),
            }
            g.stats.rays_version = Some(g.ws.config_version());
        }
        update_textures(g);

        // Frames to add this redraw.
        let mut frames = redraw::frames_per_redraw(
            act.interacting,
            g.ws.frames_wanted(),
            g.stats.ui_ms.get(),
            g.stats.frame_gpu_ms(),
            g.stats.frame_ms.get(),
        );
        g.last_interacting = act.interacting;
        let mut rendered = 0;
        // Scripted runs time the frames after the first, as `velvet render` times its frames
        // after the setup (the first redraw also compiles the interface's draw state).
        if opts.scripted() && self.scripted_start.is_none() && g.ws.frames_accumulated() > 0 {
            self.scripted_start = Some((Instant::now(), g.ws.frames_accumulated()));
        }
        let timed = frames > 0
            && stats_shown
            && g.ws.gpu().timestamps
            && g.stats.last_timed.is_none_or(|t| t.elapsed() >= TIMING_INTERVAL);
        if timed {
            match g.ws.render_timed() {
                Ok(t) => {
                    let mut v = t.trace_ms.clone();
                    v.sort_by(f64::total_cmp);
                    g.stats.trace_ms = v.get(v.len() / 2).copied();
                    g.stats.tonemap_ms = t.tonemap_ms;
                    g.stats.timed_wall_ms = Some(t.wall.as_secs_f64() * 1e3);
                }
                Err(e) => g.ui.error(e.to_string()),
            }
            g.stats.last_timed = Some(Instant::now());
            frames -= 1;
            rendered += 1;
        }

        // Encode the frames and the interface; present.
        if g.reconfigure {
            g.surface.configure(&g.ws.gpu().device, &g.config);
            g.reconfigure = false;
        }
        let device = g.ws.gpu().device.clone();
        let queue = g.ws.gpu().queue.clone();
        let mut enc = device.create_command_encoder(&wgpu::CommandEncoderDescriptor {
            label: Some("velvet viewer frame"),
        });
        if frames > 0 {
            g.ws.encode(&mut enc, frames);
            rendered += frames;
        }
        let t1 = Instant::now();
        for (id, deltas) in &textures_delta.set {
            for delta in deltas {
                g.egui_renderer.update_texture(&device, &queue, *id, delta);
            }
        }
        let screen = g.screen;
        let extra = if run {
            g.egui_renderer.update_buffers(&device, &queue, &mut enc, &g.jobs, &screen)
        } else {
            Vec::new()
        };
        ui_s += t1.elapsed().as_secs_f64();
        let frame = match g.surface.get_current_texture() {
            wgpu::CurrentSurfaceTexture::Success(f) => Some(f),
            wgpu::CurrentSurfaceTexture::Suboptimal(f) => {
                g.reconfigure = true;
                Some(f)
            }
            wgpu::CurrentSurfaceTexture::Outdated | wgpu::CurrentSurfaceTexture::Lost => {
                g.reconfigure = true;
                None
            }
            _ => None,
        };
        let t2 = Instant::now();
        if let Some(f) = &frame {
            let view = f.texture.create_view(&wgpu::TextureViewDescriptor::default());
            draw_interface(&g.egui_renderer, &mut enc, &view, &g.jobs, &screen, None);
        }
        ui_s += t2.elapsed().as_secs_f64();
        if run {
            g.stats.ui_ms.add(ui_s * 1e3);
        } else {
            g.stats.cached_ui_ms.add(ui_s * 1e3);
        }
        let capture = (act.screenshot_ui
            || (opts.screenshot_ui && scripted_due(opts, g) && !self.done))
            .then(|| Capture::encode(g, &device, &mut enc, &g.jobs, &screen));
        queue.submit(extra.into_iter().chain([enc.finish()]));
        if let Some(f) = frame {
            g.window.pre_present_notify();
            queue.present(f);
        }
        for id in &textures_delta.free {
            g.egui_renderer.free_texture(id);
        }
        g.last_batch = rendered;
        g.stats.samples.add(Instant::now(), rendered);

        // Screenshots.
        if act.screenshot {
            let path = opts.screenshot.clone().unwrap_or_else(next_screenshot_path);
            match write_view(&g.ws, &path) {
                Ok(()) => g.ui.info(format!("wrote {}", path.display())),
                Err(e) => g.ui.error(e.to_string()),
            }
        }
        if let Some(c) = &capture
            && act.screenshot_ui
        {
            let path = next_screenshot_path();
            match c.write(&device, &path) {
                Ok(()) => g.ui.info(format!("wrote {}", path.display())),
                Err(e) => g.ui.error(e.to_string()),
            }
        }
        if scripted_due(opts, g) && !self.done {
            self.done = true;
            let path = opts.screenshot.clone().unwrap_or_else(|| "velvet-screenshot.png".into());
            let _ = device.poll(wgpu::PollType::wait_indefinitely());
            let n = g.ws.frames_accumulated();
            let (elapsed, timed) =
                self.scripted_start.map_or((0.0, 0), |(t, f0)| (t.elapsed().as_secs_f64(), n - f0));
            let written = match &capture {
                Some(c) if opts.screenshot_ui => c.write(&device, &path),
                _ => write_view(&g.ws, &path),
            };
            match written {
                Ok(()) => eprintln!(
                    "{}x{}, {n} frames; the last {timed} in {elapsed:.2} s ({:.2} ms per frame; \
                     interface {:.3} ms per redraw) -> {}",
                    g.ws.settings.width,
                    g.ws.settings.height,
                    elapsed * 1e3 / timed.max(1) as f64,
                    g.stats.ui_ms.get().unwrap_or(0.0),
                    path.display()
                ),
                Err(e) => {
                    self.error = Some(e);
                    event_loop.exit();
                    return;
                }
            }
            if opts.exit_after_screenshot {
                event_loop.exit();
                return;
            }
        }
        if act.quit {
            self.quit(event_loop);
            return;
        }
        if let Some(spec) = act.load {
            self.start_loading(spec);
        }
        // Keep drawing while the image converges, egui animates, or the interface shows
        // something older than what changed since its last pass (a message, the end of the
        // accumulation).
        let g = self.gfx.as_ref().expect("checked above");
        let now = Instant::now();
        let delay = g.last_pass.as_ref().map_or(Duration::MAX, |p| p.repaint_delay(now));
        let stale = g
            .last_pass
            .as_ref()
            .is_some_and(|p| p.shown != shown_now(g, &self.panels, self.loading.is_some()));
        let scripted_waiting = self.opts.scripted() && !self.done;
        if g.ws.frames_wanted() > 0 || delay.is_zero() || scripted_waiting || stale {
            g.window.request_redraw();
            event_loop.set_control_flow(ControlFlow::Wait);
        } else if self.loading.is_some() || g.ws.raw_loading().is_some() {
            // A raw BTF for compare mode is polled at each wake-up (`new_events` redraws).
            event_loop.set_control_flow(ControlFlow::WaitUntil(
                Instant::now() + Duration::from_millis(100),
            ));
        } else if delay < Duration::from_secs(3600) {
            event_loop.set_control_flow(ControlFlow::WaitUntil(Instant::now() + delay));
        } else {
            event_loop.set_control_flow(ControlFlow::Wait);
        }
    }
}

/// Whether the scripted screenshot is due: enough frames (with no raw BTF for compare mode
/// still loading: the compare renderer restarts both halves when it comes), and with the
/// interface, enough passes for every window to have been laid out.
fn scripted_due(opts: &ViewerOptions, g: &Gfx) -> bool {
    opts.screenshot_after.is_some_and(|n| g.ws.frames_accumulated() >= n.max(1))
        && g.ws.raw_loading().is_none()
        && (!opts.screenshot_ui || g.last_pass.is_some_and(|p| p.count >= redraw::WARMUP_PASSES))
}

/// What the interface shows besides what its input changes (see [`redraw::pass_needed`]).
fn shown_now(g: &Gfx, panels: &Panels, loading: bool) -> Shown {
    Shown {
        config_version: g.ws.config_version(),
        scene: g.scene,
        size: (g.config.width, g.config.height),
        panels: *panels,
        second_image: g.tex_second.is_some(),
        messages: g.ui.posted(),
        loading: loading || g.ws.raw_loading().is_some(),
        hovering_files: g.ui.hovering_files,
        converged: g.ws.frames_wanted() == 0,
    }
}

/// `velvet-screenshot-N.png` in the working directory, the first N not taken.
fn next_screenshot_path() -> PathBuf {
    (1..)
        .map(|n| PathBuf::from(format!("velvet-screenshot-{n}.png")))
        .find(|p| !p.exists())
        .expect("some number is free")
}

fn write_view(ws: &Workspace, path: &Path) -> Result<()> {
    let (w, h, rgba) = ws.image()?;
    write_png(path, w, h, &rgba)
}

pub(crate) fn register(
    r: &mut egui_wgpu::Renderer,
    device: &wgpu::Device,
    tex: &wgpu::Texture,
) -> TextureId {
    let view = tex.create_view(&wgpu::TextureViewDescriptor::default());
    r.register_native_texture(device, &view, wgpu::FilterMode::Nearest)
}

/// Points the image textures at the renderers' current outputs (new after a resize or a new
/// scene; a compare renderer comes and goes).
fn update_textures(g: &mut Gfx) {
    let device = g.ws.gpu().device.clone();
    let main = g.ws.main_renderer().output_texture();
    if *main != g.tex_main.0 {
        let view = main.create_view(&wgpu::TextureViewDescriptor::default());
        g.egui_renderer.update_egui_texture_from_wgpu_texture(
            &device,
            &view,
            wgpu::FilterMode::Nearest,
            g.tex_main.1,
        );
        g.tex_main.0 = main.clone();
    }
    match (g.ws.compare_renderer().map(|r| r.output_texture().clone()), &mut g.tex_second) {
        (None, None) => {}
        (None, Some((_, id))) => {
            g.egui_renderer.free_texture(id);
            g.tex_second = None;
        }
        (Some(t), None) => {
            let id = register(&mut g.egui_renderer, &device, &t);
            g.tex_second = Some((t, id));
        }
        (Some(t), Some((old, id))) => {
            if t != *old {
                let view = t.create_view(&wgpu::TextureViewDescriptor::default());
                g.egui_renderer.update_egui_texture_from_wgpu_texture(
                    &device,
                    &view,
                    wgpu::FilterMode::Nearest,
                    *id,
                );
                *old = t;
            }
        }
    }
}

/// The interface's render pass into `view` (cleared first), with `timestamps` if given.
pub(crate) fn draw_interface(
    r: &egui_wgpu::Renderer,
    enc: &mut wgpu::CommandEncoder,
    view: &wgpu::TextureView,
    jobs: &[egui::ClippedPrimitive],
    screen: &egui_wgpu::ScreenDescriptor,
    timestamps: Option<wgpu::RenderPassTimestampWrites<'_>>,
) {
    let pass = enc.begin_render_pass(&wgpu::RenderPassDescriptor {
        label: Some("velvet interface"),
        color_attachments: &[Some(wgpu::RenderPassColorAttachment {
            view,
            resolve_target: None,
            ops: wgpu::Operations {
                load: wgpu::LoadOp::Clear(wgpu::Color::BLACK),
                store: wgpu::StoreOp::Store,
            },
            depth_slice: None,
        })],
        depth_stencil_attachment: None,
        timestamp_writes: timestamps,
        occlusion_query_set: None,
        multiview_mask: None,
    });
    r.render(&mut pass.forget_lifetime(), jobs, screen);
}

/// A copy of the whole window (image and interface) rendered off screen.
struct Capture {
    buffer: wgpu::Buffer,
    width: u32,
    height: u32,
    row_bytes: u32,
    bgra: bool,
}

impl Capture {
    fn encode(
        g: &Gfx,
        device: &wgpu::Device,
        enc: &mut wgpu::CommandEncoder,
        jobs: &[egui::ClippedPrimitive],
        screen: &egui_wgpu::ScreenDescriptor,
    ) -> Capture {
        let (width, height) = (g.config.width, g.config.height);
        let size = wgpu::Extent3d { width, height, depth_or_array_layers: 1 };
        let texture = device.create_texture(&wgpu::TextureDescriptor {
            label: Some("velvet window capture"),
            size,
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: g.config.format,
            usage: wgpu::TextureUsages::RENDER_ATTACHMENT | wgpu::TextureUsages::COPY_SRC,
            view_formats: &[],
        });
        let view = texture.create_view(&wgpu::TextureViewDescriptor::default());
        draw_interface(&g.egui_renderer, enc, &view, jobs, screen, None);
        let row_bytes = (width * 4).div_ceil(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT)
            * wgpu::COPY_BYTES_PER_ROW_ALIGNMENT;
        let buffer = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("velvet window capture readback"),
            size: row_bytes as u64 * height as u64,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        enc.copy_texture_to_buffer(
            wgpu::TexelCopyTextureInfo {
                texture: &texture,
                mip_level: 0,
                origin: wgpu::Origin3d::ZERO,
                aspect: wgpu::TextureAspect::All,
            },
            wgpu::TexelCopyBufferInfo {
                buffer: &buffer,
                layout: wgpu::TexelCopyBufferLayout {
                    offset: 0,
                    bytes_per_row: Some(row_bytes),
                    rows_per_image: Some(height),
                },
            },
            size,
        );
        let bgra = matches!(
            g.config.format,
            wgpu::TextureFormat::Bgra8Unorm | wgpu::TextureFormat::Bgra8UnormSrgb
        );
        Capture { buffer, width, height, row_bytes, bgra }
    }

    /// Waits for the copy and writes it as PNG (after submission).
    fn write(&self, device: &wgpu::Device, path: &Path) -> Result<()> {
        let data = velvet_gpu::map_read(device, &self.buffer)?;
        let mut rgba = Vec::with_capacity((self.width * self.height * 4) as usize);
        for y in 0..self.height as usize {
            let row = &data[y * self.row_bytes as usize..][..self.width as usize * 4];
            for px in row.chunks_exact(4) {
                if self.bgra {
                    rgba.extend_from_slice(&[px[2], px[1], px[0], 255]);
                } else {
                    rgba.extend_from_slice(&[px[0], px[1], px[2], 255]);
                }
            }
        }
        write_png(path, self.width, self.height, &rgba)
    }
}

/// A file dropped on the window: a mesh, a material or a scene.
fn handle_drop(g: &mut Gfx, path: &Path, act: &mut Actions) {
    let ext = path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
    let shown = path.display().to_string();
    match ext.as_deref() {
        Some("obj" | "gltf" | "glb") => match g.ws.add_mesh(path, g.ui.mesh_replace) {
            Ok(m) => g.ui.info(m),
            Err(e) => g.ui.error(format!("cannot add {shown}: {e}")),
        },
        Some("spmm" | "vbtf") => match g.ws.load_material(path) {
            Ok(i) => match g.ws.selected_slot {
                Some(slot) => {
                    g.ws.assign(slot, crate::workspace::Assignment::Library(i));
                    let name = g.ws.slots[slot].name.clone();
                    g.ui.info(format!("{shown} -> slot `{name}`"));
                }
                None => g.ui.info(format!(
                    "loaded {shown}; click an object (or pick a slot in Materials) to assign it"
                )),
            },
            Err(e) => g.ui.error(format!("cannot load {shown}: {e}")),
        },
        Some("toml") => act.load = Some(shown),
        _ => g.ui.error(format!(
            "{shown}: not a mesh (.obj, .gltf, .glb), material (.spmm, .vbtf) or scene (.toml)"
        )),
    }
}

impl ApplicationHandler for App {
    fn resumed(&mut self, event_loop: &ActiveEventLoop) {
        if self.gfx.is_some() || self.error.is_some() {
            return;
        }
        match self.init(event_loop) {
            Ok(g) => {
                g.window.request_redraw();
                self.gfx = Some(g);
            }
            Err(e) => {
                self.error = Some(e);
                event_loop.exit();
            }
        }
    }

    fn window_event(&mut self, event_loop: &ActiveEventLoop, _id: WindowId, event: WindowEvent) {
        let Some(g) = &mut self.gfx else { return };
        let response = g.egui_state.on_window_event(&g.window, &event);
        match event {
            WindowEvent::CloseRequested => {
                self.quit(event_loop);
                return;
            }
            WindowEvent::Resized(size) if size.width > 0 && size.height > 0 => {
                g.config.width = size.width;
                g.config.height = size.height;
                g.reconfigure = true;
                g.ws.set_view_size(size.width, size.height);
            }
            WindowEvent::HoveredFile(_) => g.ui.hovering_files = true,
            WindowEvent::HoveredFileCancelled => g.ui.hovering_files = false,
            WindowEvent::DroppedFile(p) => {
                g.ui.hovering_files = false;
                g.ui.drops.push(p);
                g.window.request_redraw();
            }
            WindowEvent::RedrawRequested => {
                self.redraw(event_loop);
                return;
            }
            _ => {}
        }
        if response.repaint {
            g.input_pending = true;
            g.window.request_redraw();
        }
    }

    fn new_events(&mut self, _event_loop: &ActiveEventLoop, cause: StartCause) {
        // The time egui asked to be asked again (a tooltip's delay, an animation) has come.
        if let StartCause::ResumeTimeReached { .. } = cause
            && let Some(g) = &self.gfx
        {
            g.window.request_redraw();
        }
    }

    fn about_to_wait(&mut self, _event_loop: &ActiveEventLoop) {
        if let Some(g) = &self.gfx
            && self.loading.is_some()
        {
            g.window.request_redraw();
        }
    }
}
