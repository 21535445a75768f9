//! The viewer's redraw without a window, timed: what the interface costs where there is no
//! window system (`velvet bench --sweep viewer`).
//!
//! Each redraw does what the windowed viewer's does, in the same order and with the same
//! policy ([`crate::redraw`]): the egui pass over the same panels ([`crate::ui::show`]) and its
//! tessellation unless nothing it shows can have changed, the frames added to the
//! accumulation, the interface's vertex upload (after a pass) and its render pass over the
//! image, one submission; only the target is an off-screen texture instead of the window's
//! surface. As with a surface of frame latency 2, the CPU prepares a redraw while the GPU runs
//! the previous one: at most two submissions are in flight. [`Interface::Off`] is the
//! `velvet render` loop for comparison (frames only, no egui at all).
//!
//! [`Motion::Converging`] is the viewer while nothing moves: no input, a fixed number of frames
//! per redraw, egui's pass skipped except when the statistics are due. [`Motion::Moving`] is a
//! camera drag: every redraw orbits the camera a little (the accumulation restarts), egui gets
//! pointer movements (so its pass runs every redraw, as in the window), and the frames per
//! redraw follow [`crate::redraw::frames_per_redraw`].

use std::time::Instant;

use glam::Vec2;
use velvet_gpu::wgpu;
use velvet_gpu::{GpuContext, GpuError, PreparedScene, RendererOptions, map_read};

use crate::error::Result;
use crate::redraw::{self, LastPass, Shown};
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

/// What the camera does during a headless measurement.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Motion {
    /// Nothing moves: the image converges.
    Converging,
    /// The camera orbits a little every redraw, as under a pointer drag.
    Moving,
}

impl Motion {
    /// Both, in the order the benchmark runs them.
    pub const ALL: [Motion; 2] = [Motion::Converging, Motion::Moving];

    pub fn name(self) -> &'static str {
        match self {
            Motion::Converging => "converging",
            Motion::Moving => "moving",
        }
    }
}

/// Pointer movement per redraw of [`Motion::Moving`], pixels (the camera orbits as for a drag
/// of this length).
pub const ORBIT_STEP_PX: f32 = 4.0;

/// How to run a headless measurement.
#[derive(Clone, Copy, Debug)]
pub struct HeadlessOptions {
    /// Image (and interface) size, pixels.
    pub size: (u32, u32),
    pub motion: Motion,
    /// Frames added per redraw while converging (the viewer adds up to
    /// [`redraw::MAX_FRAMES_PER_REDRAW`], as many as fit in [`redraw::TARGET_REDRAW_MS`]);
    /// while moving the policy decides.
    pub frames_per_redraw: u32,
    /// Untimed redraws first, at least 1 (egui lays new windows out unseen in its first
    /// passes).
    pub warmup: u32,
    /// Timed redraws.
    pub redraws: u32,
    pub interface: Interface,
    /// The renderers' options: seed, GPU residual basis, AO taps (the tone map is the
    /// workspace's).
    pub renderer: RendererOptions,
}

/// What a headless measurement measured, one entry per timed redraw where not said otherwise.
#[derive(Clone, Debug, Default)]
pub struct HeadlessTimes {
    /// Wall-clock milliseconds per redraw in the steady state (time between the ends of
    /// successive redraws, two submissions in flight).
    pub redraw_ms: Vec<f64>,
    /// Frames each redraw added.
    pub frames: Vec<u32>,
    /// CPU milliseconds of the interface: after a pass, the pass, tessellation, the upload of
    /// its vertices and textures and the recording of its render pass; for a skipped pass, the
    /// decision and the recording of the cached jobs' render pass (empty for
    /// [`Interface::Off`]; the frames' own recording is not included).
    pub ui_cpu_ms: Vec<f64>,
    /// Whether each redraw ran egui's pass (empty for [`Interface::Off`]).
    pub pass_ran: Vec<bool>,
    /// GPU milliseconds of the interface's render pass, from timestamps, one sample per redraw
    /// of a second, serial run (empty without timestamps or for [`Interface::Off`]).
    pub ui_gpu_ms: Vec<f64>,
    /// The GPU time of one frame the frames-per-redraw policy used, milliseconds
    /// ([`Motion::Moving`] with an interface only).
    pub frame_gpu_ms: Option<f64>,
    /// Frames accumulated after the timed redraws (while moving, the last redraw's: every
    /// move restarts the accumulation).
    pub accumulated: u32,
}

impl HeadlessTimes {
    /// Wall-clock milliseconds per frame of each timed redraw.
    pub fn frame_ms(&self) -> Vec<f64> {
        self.redraw_ms.iter().zip(&self.frames).map(|(ms, &n)| ms / n.max(1) as f64).collect()
    }

    /// Frames per redraw on average.
    pub fn mean_frames(&self) -> Option<f64> {
        (!self.frames.is_empty())
            .then(|| self.frames.iter().sum::<u32>() as f64 / self.frames.len() as f64)
    }

    /// The interface's CPU milliseconds per frame: all of it over all frames.
    pub fn ui_cpu_ms_per_frame(&self) -> Option<f64> {
        let frames: u32 = self.frames.iter().sum();
        (!self.ui_cpu_ms.is_empty() && frames > 0)
            .then(|| self.ui_cpu_ms.iter().sum::<f64>() / frames as f64)
    }

    /// The CPU milliseconds of the redraws that ran egui's pass (`true`) or skipped it.
    pub fn ui_cpu_ms_where(&self, ran: bool) -> Vec<f64> {
        self.ui_cpu_ms
            .iter()
            .zip(&self.pass_ran)
            .filter(|(_, r)| **r == ran)
            .map(|(t, _)| *t)
            .collect()
    }

    /// egui passes run and skipped.
    pub fn passes(&self) -> (usize, usize) {
        let run = self.pass_ran.iter().filter(|r| **r).count();
        (run, self.pass_ran.len() - run)
    }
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
    last_pass: Option<LastPass>,
    jobs: Vec<egui::ClippedPrimitive>,
    screen: egui_wgpu::ScreenDescriptor,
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
    let mut ws = Workspace::new(ctx, loaded, prepared, (w, h), opts.renderer)?;
    // The accumulation never stops on its own here.
    ws.max_samples = u32::MAX;
    let mut egui = (opts.interface != Interface::Off).then(|| Egui::new(ctx, &ws, (w, h), opts));
    let mut out = HeadlessTimes::default();
    if opts.motion == Motion::Moving
        && let Some(e) = &mut egui
    {
        time_frames(&mut ws, &mut e.stats)?;
        out.frame_gpu_ms = e.stats.frame_gpu_ms();
    }
    let mut in_flight: std::collections::VecDeque<wgpu::SubmissionIndex> = Default::default();
    let mut last_end = None;
    let warmup = opts.warmup.max(1);
    for i in 0..warmup + opts.redraws {
        let r = redraw(ctx, &mut ws, egui.as_mut(), (w, h), opts, i, out.frame_gpu_ms, false)?;
        let timed = i >= warmup;
        if timed {
            out.frames.push(r.frames);
            if let Some((ms, ran)) = r.ui {
                out.ui_cpu_ms.push(ms);
                out.pass_ran.push(ran);
            }
        }
        in_flight.push_back(r.index);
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
    out.accumulated = ws.frames_accumulated();
    // The interface's GPU time: serial redraws, each read back.
    if let Some(e) = &mut egui
        && e.timer.is_some()
    {
        for i in 0..opts.redraws.min(64) {
            redraw(ctx, &mut ws, Some(&mut *e), (w, h), opts, i, out.frame_gpu_ms, true)?;
            let t = e.timer.as_ref().expect("checked above");
            let bytes = map_read(&ctx.device, &t.readback)?;
            let ticks: &[u64] = bytemuck::cast_slice(&bytes);
            out.ui_gpu_ms.push(ticks[1].saturating_sub(ticks[0]) as f64 * t.period_ns * 1e-6);
        }
    }
    Ok(out)
}

/// Times a few frames into `stats` as the window's statistics do (the last of three: the
/// first compiles), for the frames-per-redraw policy.
fn time_frames(ws: &mut Workspace, stats: &mut Stats) -> Result<()> {
    ws.sync()?;
    for _ in 0..3 {
        let t = ws.render_timed()?;
        let mut v = t.trace_ms.clone();
        v.sort_by(f64::total_cmp);
        stats.trace_ms = v.get(v.len() / 2).copied();
        stats.tonemap_ms = t.tonemap_ms;
        stats.timed_wall_ms = Some(t.wall.as_secs_f64() * 1e3);
    }
    stats.last_timed = Some(Instant::now());
    Ok(())
}

/// What one headless redraw did.
struct Redrawn {
    index: wgpu::SubmissionIndex,
    frames: u32,
    /// The interface's CPU milliseconds and whether egui's pass ran.
    ui: Option<(f64, bool)>,
}

/// Redraw `step`: the camera's move (when moving), the interface pass unless it can be
/// skipped, the frames, the interface's upload (after a pass) and render pass (with
/// timestamps when `timed`), one submission.
#[expect(clippy::too_many_arguments, reason = "one redraw's inputs, each used once")]
fn redraw(
    ctx: &GpuContext,
    ws: &mut Workspace,
    egui: Option<&mut Egui>,
    size: (u32, u32),
    opts: &HeadlessOptions,
    step: u32,
    frame_gpu_ms: Option<f64>,
    timed: bool,
) -> Result<Redrawn> {
    let (device, queue) = (&ctx.device, &ctx.queue);
    let moving = opts.motion == Motion::Moving;
    if moving {
        ws.controller.orbit(Vec2::new(ORBIT_STEP_PX, 0.0));
    }
    let mut enc = device.create_command_encoder(&wgpu::CommandEncoderDescriptor {
        label: Some("velvet headless redraw"),
    });
    let t0 = Instant::now();
    // A pointer moving over the image while it drags: new input for every pass.
    let pointer = moving.then(|| {
        let x = 0.5 * size.0 as f32 + ORBIT_STEP_PX * (step % 8) as f32;
        egui::pos2(x, 0.5 * size.1 as f32)
    });
    let mut egui = egui.map(|e| {
        let pass = e.pass(ws, size, pointer);
        (e, pass)
    });
    let pass_s = t0.elapsed().as_secs_f64();
    ws.sync()?;
    let interacting = moving || egui.as_ref().is_some_and(|(_, p)| p.interacting);
    let frames = if interacting {
        let ui_ms = egui.as_ref().and_then(|(e, _)| e.stats.ui_ms.get());
        redraw::frames_per_redraw(true, u32::MAX, ui_ms, frame_gpu_ms, None)
    } else {
        opts.frames_per_redraw.max(1)
    };
    ws.encode(&mut enc, frames);
    let mut extra = Vec::new();
    let mut ui = None;
    if let Some((e, pass)) = &mut egui {
        let t1 = Instant::now();
        for (id, d) in &pass.textures.set {
            for delta in d {
                e.renderer.update_texture(device, queue, *id, delta);
            }
        }
        if pass.ran {
            extra = e.renderer.update_buffers(device, queue, &mut enc, &e.jobs, &e.screen);
        }
        e.draw(&mut enc, timed);
        let ms = (pass_s + t1.elapsed().as_secs_f64()) * 1e3;
        let now = Instant::now();
        if pass.ran {
            e.stats.ui_ms.add(ms);
            e.stats.passes.add(now, 1);
        } else {
            e.stats.cached_ui_ms.add(ms);
        }
        e.stats.redraws.add(now, 1);
        e.stats.samples.add(now, frames);
        ui = Some((ms, pass.ran));
    }
    let index = queue.submit(extra.into_iter().chain([enc.finish()]));
    if let Some((e, pass)) = &mut egui {
        for id in &pass.textures.free {
            e.renderer.free_texture(id);
        }
    }
    Ok(Redrawn { index, frames, ui })
}

fn wait(device: &wgpu::Device, index: Option<wgpu::SubmissionIndex>) -> Result<()> {
    device
        .poll(wgpu::PollType::Wait { submission_index: index, timeout: None })
        .map_err(|e| GpuError::Device(format!("waiting for the GPU: {e}")))?;
    Ok(())
}

/// What [`Egui::pass`] did.
struct Pass {
    ran: bool,
    textures: egui::TexturesDelta,
    interacting: bool,
}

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
            last_pass: None,
            jobs: Vec::new(),
            screen: egui_wgpu::ScreenDescriptor {
                size_in_pixels: [size.0, size.1],
                pixels_per_point: 1.0,
            },
        }
    }

    /// One interface pass and its tessellation, unless [`redraw::pass_needed`] finds nothing
    /// new (`pointer`: the pointer moved there since the last pass).
    fn pass(&mut self, ws: &mut Workspace, size: (u32, u32), pointer: Option<egui::Pos2>) -> Pass {
        let now = Instant::now();
        let shown = Shown {
            config_version: ws.config_version(),
            scene: 1,
            size,
            panels: self.panels,
            second_image: false,
            messages: self.ui.posted(),
            loading: false,
            hovering_files: false,
            converged: ws.frames_wanted() == 0,
        };
        let skip = Pass { ran: false, textures: Default::default(), interacting: false };
        if !redraw::pass_needed(now, pointer.is_some(), &shown, self.last_pass.as_ref()) {
            return skip;
        }
        let rect =
            egui::Rect::from_min_size(egui::Pos2::ZERO, egui::vec2(size.0 as f32, size.1 as f32));
        let raw = egui::RawInput {
            screen_rect: Some(rect),
            time: Some(self.started.elapsed().as_secs_f64()),
            focused: true,
            events: pointer.into_iter().map(egui::Event::PointerMoved).collect(),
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
        self.last_pass = Some(LastPass::from_output(now, self.last_pass.as_ref(), shown, &full));
        let ppp = full.pixels_per_point;
        self.jobs = self.ctx.tessellate(full.shapes, ppp);
        self.screen =
            egui_wgpu::ScreenDescriptor { size_in_pixels: [size.0, size.1], pixels_per_point: ppp };
        Pass { ran: true, textures: full.textures_delta, interacting: act.interacting }
    }

    /// The interface's render pass (the last pass's jobs) over the image, with timestamps
    /// when `timed`.
    fn draw(&self, enc: &mut wgpu::CommandEncoder, timed: bool) {
        let timer = self.timer.as_ref().filter(|_| timed);
        crate::app::draw_interface(
            &self.renderer,
            enc,
            &self.target,
            &self.jobs,
            &self.screen,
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

#[cfg(test)]
mod tests {
    use super::*;
    use velvet_gpu::{ContextOptions, GpuBasis, MaterialCache};
    use velvet_scene::{BuiltinScene, RenderSettings};

    fn run(ctx: &GpuContext, interface: Interface, motion: Motion) -> HeadlessTimes {
        let render = RenderSettings { width: 48, height: 32, frames: 2, ..Default::default() };
        let scene = BuiltinScene::Cornell.scene(render).unwrap();
        let prepared = PreparedScene::new(scene.clone(), &mut MaterialCache::new()).unwrap();
        let loaded = LoadedScene { spec: "cornell".into(), scene, raw_twin: None };
        let opts = HeadlessOptions {
            size: (48, 32),
            motion,
            frames_per_redraw: 2,
            warmup: 4,
            redraws: 6,
            interface,
            renderer: RendererOptions { seed: 1, basis: GpuBasis::Stored, ..Default::default() },
        };
        measure(ctx, loaded, prepared, &opts).unwrap()
    }

    #[test]
    fn converging_skips_passes_and_moving_runs_every_one() {
        let Some(ctx) = velvet_gpu::context_or_skip(&ContextOptions::default()) else { return };
        // Every interface while moving; while converging, the hidden interface (every pass
        // skipped) and all panels (passes when the statistics are due).
        for (interface, motion) in [
            (Interface::Image, Motion::Converging),
            (Interface::Panels, Motion::Converging),
            (Interface::Off, Motion::Moving),
            (Interface::Image, Motion::Moving),
            (Interface::Panels, Motion::Moving),
        ] {
            let t = run(&ctx, interface, motion);
            let what = format!("{} {}: {t:?}", interface.name(), motion.name());
            assert_eq!((t.redraw_ms.len(), t.frames.len()), (6, 6), "{what}");
            assert!(t.frame_ms().iter().all(|ms| *ms > 0.0 && ms.is_finite()), "{what}");
            let (run, skipped) = t.passes();
            if interface == Interface::Off {
                assert!(t.ui_cpu_ms.is_empty() && t.pass_ran.is_empty(), "{what}");
                assert_eq!(t.ui_cpu_ms_per_frame(), None, "{what}");
            } else {
                assert_eq!(run + skipped, 6, "{what}");
                assert!(t.ui_cpu_ms.iter().all(|ms| *ms > 0.0), "{what}");
                assert!(t.ui_cpu_ms_per_frame().is_some(), "{what}");
            }
            match motion {
                Motion::Converging => {
                    // The given batch; nothing restarts the accumulation.
                    assert!(t.frames.iter().all(|&n| n == 2), "{what}");
                    assert_eq!(t.accumulated, 2 * (4 + 6), "{what}");
                    // Hidden, the interface shows nothing that changes on its own: after
                    // the first passes, every pass is skipped. With the panels, passes
                    // run when the statistics are due.
                    if interface == Interface::Image {
                        assert_eq!((run, skipped), (0, 6), "{what}");
                    }
                    assert_eq!(t.frame_gpu_ms, None, "{what}");
                }
                Motion::Moving => {
                    assert_eq!(skipped, 0, "{what}");
                    let cap = redraw::MAX_FRAMES_WHILE_MOVING;
                    assert!(t.frames.iter().all(|&n| (1..=cap).contains(&n)), "{what}");
                    // Every redraw restarted the accumulation.
                    assert_eq!(Some(&t.accumulated), t.frames.last(), "{what}");
                    if interface == Interface::Off {
                        assert!(t.frames.iter().all(|&n| n == 1), "{what}");
                    } else {
                        assert!(t.frame_gpu_ms.is_some_and(|ms| ms > 0.0), "{what}");
                    }
                }
            }
        }
    }

    #[test]
    fn times_summarise_per_frame() {
        let t = HeadlessTimes {
            redraw_ms: vec![4.0, 6.0, 9.0],
            frames: vec![2, 3, 1],
            ui_cpu_ms: vec![1.0, 0.1, 0.2],
            pass_ran: vec![true, false, false],
            ..Default::default()
        };
        assert_eq!(t.frame_ms(), vec![2.0, 2.0, 9.0]);
        assert_eq!(t.mean_frames(), Some(2.0));
        assert!((t.ui_cpu_ms_per_frame().unwrap() - 1.3 / 6.0).abs() < 1e-12);
        assert_eq!(t.passes(), (1, 2));
        assert_eq!(t.ui_cpu_ms_where(true), vec![1.0]);
        assert_eq!(t.ui_cpu_ms_where(false), vec![0.1, 0.2]);
        assert_eq!(HeadlessTimes::default().mean_frames(), None);
    }
}
