//! The viewer's redraw without a window, timed: what the interface costs where there is no
//! window system (`velvet bench --sweep viewer`).
//!
//! Each redraw does what the windowed viewer's does, in the same order: the egui pass over the
//! same panels ([`crate::ui::show`]), tessellation, the frames added to the accumulation, the
//! interface's vertex upload and its render pass over the image, one submission; only the
//! target is an off-screen texture instead of the window's surface. As with a surface of
//! frame latency 2, the CPU prepares a redraw while the GPU runs the previous one: at most two
//! submissions are in flight. [`Interface::Off`] is the `velvet render` loop for comparison
//! (frames only, no egui at all).

use std::time::Instant;

use velvet_gpu::wgpu;
use velvet_gpu::{GpuBasis, GpuContext, GpuError, PreparedScene, map_read};

use crate::error::Result;
use crate::settings::Panels;
use crate::stats::Stats;
use crate::ui::{self, Actions, UiState, View, ViewTextures};
use crate::workspace::{LoadedScene, Workspace};

/// What a headless redraw draws besides the frames.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Interface {
    /// Frames only, as `velvet render` renders them.
    Off,
    /// The viewer with its interface hidden (Tab): the image drawn through egui.
    Image,
    /// The viewer with the menu bar and the camera, lights, rendering, materials, SPMM
    /// editing, compare and statistics panels open.
    Panels,
}

impl Interface {
    /// Every mode, in the order the benchmark runs them.
    pub const ALL: [Interface; 3] = [Interface::Off, Interface::Image, Interface::Panels];

    pub fn name(self) -> &'static str {
        match self {
            Interface::Off => "frames only",
            Interface::Image => "viewer, interface hidden",
            Interface::Panels => "viewer, all panels",
        }
    }
}

/// How to run a headless measurement.
#[derive(Clone, Copy, Debug)]
pub struct HeadlessOptions {
    /// Image (and interface) size, pixels.
    pub size: (u32, u32),
    /// Frames added per redraw: 1 is the viewer while the camera moves; while the image
    /// converges it adds up to 16 (as many as fit in 40 ms).
    pub frames_per_redraw: u32,
    /// Untimed redraws first (egui lays new windows out unseen in its first passes).
    pub warmup: u32,
    /// Timed redraws.
    pub redraws: u32,
    pub interface: Interface,
    /// Seed of the sample sequence.
    pub seed: u32,
    /// How SPMM residual bases are stored on the GPU.
    pub gpu_basis: GpuBasis,
}

/// What a headless measurement measured.
#[derive(Clone, Debug, Default)]
pub struct HeadlessTimes {
    /// Wall-clock milliseconds per redraw in the steady state (time between the ends of
    /// successive redraws, two submissions in flight), one sample per timed redraw.
    pub redraw_ms: Vec<f64>,
    /// CPU milliseconds of the interface per redraw: egui's pass, tessellation, the upload of
    /// its vertices and textures and the recording of its render pass (empty for
    /// [`Interface::Off`]; the frames' own recording is not included).
    pub ui_cpu_ms: Vec<f64>,
    /// GPU milliseconds of the interface's render pass, from timestamps, one sample per redraw
    /// of a second, serial run (empty without timestamps or for [`Interface::Off`]).
    pub ui_gpu_ms: Vec<f64>,
}

/// The target format (the windowed viewer prefers it too: egui blends in gamma space).
const FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8Unorm;

struct Egui {
    ctx: egui::Context,
    renderer: egui_wgpu::Renderer,
    image: egui::TextureId,
    target: wgpu::TextureView,
    panels: Panels,
    ui: UiState,
    stats: Stats,
    started: Instant,
    timer: Option<PassTimer>,
}

struct PassTimer {
    queries: wgpu::QuerySet,
    resolve: wgpu::Buffer,
    readback: wgpu::Buffer,
    period_ns: f64,
}

/// Runs `opts.warmup + opts.redraws` viewer redraws of `loaded` off screen on `ctx` and times
/// them (see the module documentation).
///
/// # Errors
/// When the renderer cannot be created or the device fails.
pub fn measure(
    ctx: &GpuContext,
    loaded: LoadedScene,
    prepared: PreparedScene,
    opts: &HeadlessOptions,
) -> Result<HeadlessTimes> {
    let (w, h) = (opts.size.0.max(1), opts.size.1.max(1));
    let mut ws = Workspace::new(ctx, loaded, prepared, (w, h), opts.seed, opts.gpu_basis)?;
    let mut egui = (opts.interface != Interface::Off).then(|| Egui::new(ctx, &ws, (w, h), opts));
    let frames = opts.frames_per_redraw.max(1);
    let mut out = HeadlessTimes::default();
    let mut in_flight: std::collections::VecDeque<wgpu::SubmissionIndex> = Default::default();
    let mut last_end = None;
    for i in 0..opts.warmup + opts.redraws {
        let (index, ui_cpu_ms) = redraw(ctx, &mut ws, egui.as_mut(), (w, h), frames, false)?;
        let timed = i >= opts.warmup;
        if timed && let Some(ms) = ui_cpu_ms {
            out.ui_cpu_ms.push(ms);
        }
        in_flight.push_back(index);
        // Two redraws in flight, as with the window's surface.
        if in_flight.len() > 1 {
            let index = in_flight.pop_front().expect("two in flight");
            wait(&ctx.device, Some(index))?;
        }
        let end = Instant::now();
        if timed && let Some(prev) = last_end {
            out.redraw_ms.push(end.duration_since(prev).as_secs_f64() * 1e3);
        }
        last_end = Some(end);
    }
    wait(&ctx.device, None)?;
    // The interface's GPU time: serial redraws, each read back.
    if let Some(e) = &mut egui
        && e.timer.is_some()
    {
        for _ in 0..opts.redraws.min(64) {
            redraw(ctx, &mut ws, Some(&mut *e), (w, h), frames, true)?;
            let t = e.timer.as_ref().expect("checked above");
            let bytes = map_read(&ctx.device, &t.readback)?;
            let ticks: &[u64] = bytemuck::cast_slice(&bytes);
            out.ui_gpu_ms.push(ticks[1].saturating_sub(ticks[0]) as f64 * t.period_ns * 1e-6);
        }
    }
    Ok(out)
}

/// One redraw: the interface pass (if any), the frames, the interface's upload and render pass
/// (with timestamps when `timed`), one submission. Returns the submission and the interface's
/// CPU milliseconds (its pass, upload and recording; not the frames' recording).
fn redraw(
    ctx: &GpuContext,
    ws: &mut Workspace,
    egui: Option<&mut Egui>,
    size: (u32, u32),
    frames: u32,
    timed: bool,
) -> Result<(wgpu::SubmissionIndex, Option<f64>)> {
    let (device, queue) = (&ctx.device, &ctx.queue);
    let mut enc = device.create_command_encoder(&wgpu::CommandEncoderDescriptor {
        label: Some("velvet headless redraw"),
    });
    let t0 = Instant::now();
    let mut egui = egui.map(|e| {
        let pass = e.pass(ws, size);
        (e, pass)
    });
    let pass_s = t0.elapsed().as_secs_f64();
    ws.sync()?;
    ws.encode(&mut enc, frames);
    let mut extra = Vec::new();
    let mut ui_cpu_ms = None;
    if let Some((e, (jobs, screen, deltas))) = &mut egui {
        let t1 = Instant::now();
        for (id, d) in &deltas.set {
            for delta in d {
                e.renderer.update_texture(device, queue, *id, delta);
            }
        }
        extra = e.renderer.update_buffers(device, queue, &mut enc, jobs, screen);
        e.draw(&mut enc, jobs, screen, timed);
        ui_cpu_ms = Some((pass_s + t1.elapsed().as_secs_f64()) * 1e3);
    }
    let index = queue.submit(extra.into_iter().chain([enc.finish()]));
    if let Some((e, (_, _, deltas))) = &mut egui {
        for id in &deltas.free {
            e.renderer.free_texture(id);
        }
    }
    Ok((index, ui_cpu_ms))
}

fn wait(device: &wgpu::Device, index: Option<wgpu::SubmissionIndex>) -> Result<()> {
    device
        .poll(wgpu::PollType::Wait { submission_index: index, timeout: None })
        .map_err(|e| GpuError::Device(format!("waiting for the GPU: {e}")))?;
    Ok(())
}

type Pass = (Vec<egui::ClippedPrimitive>, egui_wgpu::ScreenDescriptor, egui::TexturesDelta);

impl Egui {
    fn new(ctx: &GpuContext, ws: &Workspace, size: (u32, u32), opts: &HeadlessOptions) -> Egui {
        let device = &ctx.device;
        let ectx = egui::Context::default();
        ectx.set_fonts(crate::fonts::definitions());
        ectx.options_mut(|o| o.max_passes = std::num::NonZeroUsize::MIN);
        let mut renderer =
            egui_wgpu::Renderer::new(device, FORMAT, egui_wgpu::RendererOptions::default());
        let image =
            crate::app::register(&mut renderer, device, ws.main_renderer().output_texture());
        let target = device
            .create_texture(&wgpu::TextureDescriptor {
                label: Some("velvet headless window"),
                size: wgpu::Extent3d { width: size.0, height: size.1, depth_or_array_layers: 1 },
                mip_level_count: 1,
                sample_count: 1,
                dimension: wgpu::TextureDimension::D2,
                format: FORMAT,
                usage: wgpu::TextureUsages::RENDER_ATTACHMENT,
                view_formats: &[],
            })
            .create_view(&wgpu::TextureViewDescriptor::default());
        let panels = match opts.interface {
            Interface::Panels => Panels {
                ui: true,
                camera: true,
                lights: true,
                rendering: true,
                materials: true,
                edit: true,
                compare: true,
                statistics: true,
            },
            _ => Panels { ui: false, ..Panels::default() },
        };
        let timer = ctx.timestamps.then(|| PassTimer {
            queries: device.create_query_set(&wgpu::QuerySetDescriptor {
                label: Some("velvet interface timestamps"),
                ty: wgpu::QueryType::Timestamp,
                count: 2,
            }),
            resolve: device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("velvet interface timestamp resolve"),
                size: 16,
                usage: wgpu::BufferUsages::QUERY_RESOLVE | wgpu::BufferUsages::COPY_SRC,
                mapped_at_creation: false,
            }),
            readback: device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("velvet interface timestamp readback"),
                size: 16,
                usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            }),
            period_ns: ctx.queue.get_timestamp_period() as f64,
        });
        Egui {
            ctx: ectx,
            renderer,
            image,
            target,
            panels,
            ui: UiState::default(),
            stats: Stats::default(),
            started: Instant::now(),
            timer,
        }
    }

    /// One interface pass and its tessellation.
    fn pass(&mut self, ws: &mut Workspace, size: (u32, u32)) -> Pass {
        let rect =
            egui::Rect::from_min_size(egui::Pos2::ZERO, egui::vec2(size.0 as f32, size.1 as f32));
        let raw = egui::RawInput {
            screen_rect: Some(rect),
            time: Some(self.started.elapsed().as_secs_f64()),
            focused: true,
            ..Default::default()
        };
        let mut act = Actions::default();
        let mut view = View {
            ws,
            panels: &mut self.panels,
            stats: &self.stats,
            recent: &[],
            textures: ViewTextures { main: self.image, second: None },
            dt: 1.0 / 60.0,
            loading: None,
        };
        let st = &mut self.ui;
        let full = self.ctx.run_ui(raw, |root| ui::show(root, &mut view, st, &mut act));
        let ppp = full.pixels_per_point;
        let jobs = self.ctx.tessellate(full.shapes, ppp);
        let screen =
            egui_wgpu::ScreenDescriptor { size_in_pixels: [size.0, size.1], pixels_per_point: ppp };
        (jobs, screen, full.textures_delta)
    }

    /// The interface's render pass over the image, with timestamps when `timed`.
    fn draw(
        &self,
        enc: &mut wgpu::CommandEncoder,
        jobs: &[egui::ClippedPrimitive],
        screen: &egui_wgpu::ScreenDescriptor,
        timed: bool,
    ) {
        let timer = self.timer.as_ref().filter(|_| timed);
        crate::app::draw_interface(
            &self.renderer,
            enc,
            &self.target,
            jobs,
            screen,
            timer.map(|t| wgpu::RenderPassTimestampWrites {
                query_set: &t.queries,
                beginning_of_pass_write_index: Some(0),
                end_of_pass_write_index: Some(1),
            }),
        );
        if let Some(t) = timer {
            enc.resolve_query_set(&t.queries, 0..2, &t.resolve, 0);
            enc.copy_buffer_to_buffer(&t.resolve, 0, &t.readback, 0, 16);
        }
    }
}
