//! The egui interface: the image, the menu bar, the panels, and the 3D view's input (camera,
//! picking, light gizmos, the compare divider, keyboard shortcuts).

use std::path::PathBuf;
use std::time::{Duration, Instant};

use egui::{
    Align2, Color32, ComboBox, DragValue, Key, PointerButton, Pos2, Rect, RichText, Sense, Slider,
    Stroke, TextureId, Ui, Vec2 as EVec2,
};
use glam::{Vec2, Vec3};
use velvet_brdf::LobeModel;
use velvet_gpu::{MaterialData, ToneMap};

use crate::camera::CameraMode;
use crate::edit::shape_is_exponent;
use crate::settings::Panels;
use crate::stats::Stats;
use crate::workspace::{Assignment, CompareMode, Workspace};

/// How long a status message stays on screen.
const MESSAGE_TIME: Duration = Duration::from_secs(8);
/// Pointer distance (points) within which a light gizmo or the divider is grabbed.
const GRAB_RADIUS: f32 = 10.0;
/// Zoom factor per point of scrolling.
const ZOOM_PER_POINT: f32 = 0.002;

/// The textures of the rendered images.
#[derive(Clone, Copy, Debug)]
pub struct ViewTextures {
    /// The main renderer's output (the right half in compare mode).
    pub main: TextureId,
    /// The compare renderer's output (the left half).
    pub second: Option<TextureId>,
}

/// What the interface asks the application to do after the pass.
#[derive(Clone, Debug, Default)]
pub struct Actions {
    /// Write a screenshot of the 3D view.
    pub screenshot: bool,
    /// Write a screenshot of the whole window, interface included.
    pub screenshot_ui: bool,
    /// Open this scene.
    pub load: Option<String>,
    /// Close the viewer.
    pub quit: bool,
    /// The user moved something this pass (render one frame per redraw for responsiveness).
    pub interacting: bool,
}

enum Drag {
    None,
    View,
    Light(usize),
    Divider,
}

struct Message {
    at: Instant,
    text: String,
    error: bool,
}

/// Interface state that lives across passes.
pub struct UiState {
    messages: Vec<Message>,
    /// Files dropped on the window, to be handled after the pass.
    pub drops: Vec<PathBuf>,
    /// Whether a dropped mesh replaces the scene's meshes (else it is added).
    pub mesh_replace: bool,
    /// A file is being dragged over the window.
    pub hovering_files: bool,
    open_path: String,
    material_path: String,
    drag: Drag,
    show_help: bool,
    /// Messages posted so far.
    posted: u64,
}

impl std::fmt::Debug for UiState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("UiState").field("messages", &self.messages.len()).finish_non_exhaustive()
    }
}

impl Default for UiState {
    fn default() -> Self {
        UiState {
            messages: Vec::new(),
            drops: Vec::new(),
            mesh_replace: true,
            hovering_files: false,
            open_path: String::new(),
            material_path: String::new(),
            drag: Drag::None,
            show_help: false,
            posted: 0,
        }
    }
}

impl UiState {
    /// Shows an information message (and prints it).
    pub fn info(&mut self, text: impl Into<String>) {
        self.post(text.into(), false);
    }

    /// Shows an error message (and prints it).
    pub fn error(&mut self, text: impl Into<String>) {
        self.post(text.into(), true);
    }

    fn post(&mut self, text: String, error: bool) {
        eprintln!("{}{text}", if error { "error: " } else { "" });
        self.messages.push(Message { at: Instant::now(), text, error });
        self.posted += 1;
    }

    /// Messages posted so far (information and errors).
    pub fn posted(&self) -> u64 {
        self.posted
    }
}

/// Everything a pass reads or edits.
pub struct View<'a> {
    pub ws: &'a mut Workspace,
    pub panels: &'a mut Panels,
    pub stats: &'a Stats,
    pub recent: &'a [String],
    pub textures: ViewTextures,
    /// Seconds since the previous pass.
    pub dt: f32,
    /// The scene being loaded, if any.
    pub loading: Option<&'a str>,
}

/// Builds one pass of the interface.
pub fn show(ui: &mut Ui, v: &mut View<'_>, st: &mut UiState, act: &mut Actions) {
    let full = ui.max_rect();
    paint_image(ui, full, v);
    if v.panels.ui {
        menu_bar(ui, v, st, act);
    }
    let ctx = ui.ctx().clone();
    egui::CentralPanel::default().frame(egui::Frame::NONE).show(ui, |ui| {
        view_input(ui, full, v, st, act);
        if v.panels.ui {
            gizmos(ui, full, v);
        }
    });
    if v.panels.ui {
        windows(&ctx, v, st, act);
        overlay(&ctx, full, v, st);
    }
    shortcuts(&ctx, full, v, st, act);
}

fn paint_image(ui: &Ui, full: Rect, v: &View<'_>) {
    let p = ui.painter();
    let uv = |a: f32, b: f32| Rect::from_min_max(Pos2::new(a, 0.0), Pos2::new(b, 1.0));
    match v.textures.second {
        Some(left) => {
            let d = v.ws.divider_px() as f32 / v.ws.settings.width as f32;
            let x = full.min.x + d * full.width();
            let l = Rect::from_min_max(full.min, Pos2::new(x, full.max.y));
            let r = Rect::from_min_max(Pos2::new(x, full.min.y), full.max);
            p.image(left, l, uv(0.0, d), Color32::WHITE);
            p.image(v.textures.main, r, uv(d, 1.0), Color32::WHITE);
            if v.panels.ui {
                p.line_segment(
                    [Pos2::new(x, full.min.y), Pos2::new(x, full.max.y)],
                    (2.0, Color32::WHITE),
                );
            }
        }
        None => {
            p.image(v.textures.main, full, uv(0.0, 1.0), Color32::WHITE);
        }
    }
}

fn menu_bar(ui: &mut Ui, v: &mut View<'_>, st: &mut UiState, act: &mut Actions) {
    let frame = egui::Frame::new().fill(Color32::from_black_alpha(190)).inner_margin(4);
    egui::Panel::top("menu").frame(frame).show(ui, |ui| {
        egui::MenuBar::new().ui(ui, |ui| {
            ui.menu_button("File", |ui| {
                ui.label("Open a scene (.toml file or built-in: cornell, plane, spheres, drape):");
                ui.horizontal(|ui| {
                    ui.add(egui::TextEdit::singleline(&mut st.open_path).desired_width(260.0));
                    if ui.button("Open").clicked() && !st.open_path.trim().is_empty() {
                        act.load = Some(st.open_path.trim().to_string());
                        ui.close();
                    }
                });
                if !v.recent.is_empty() {
                    ui.separator();
                    ui.label("Recent scenes:");
                    for r in v.recent {
                        if ui.button(r).clicked() {
                            act.load = Some(r.clone());
                            ui.close();
                        }
                    }
                }
                ui.separator();
                if ui.button("Screenshot of the view (P)").clicked() {
                    act.screenshot = true;
                    ui.close();
                }
                if ui.button("Screenshot with the interface").clicked() {
                    act.screenshot_ui = true;
                    ui.close();
                }
                ui.separator();
                if ui.button("Quit").clicked() {
                    act.quit = true;
                }
            });
            ui.menu_button("View", |ui| {
                let p = &mut *v.panels;
                ui.checkbox(&mut p.camera, "Camera");
                ui.checkbox(&mut p.lights, "Lights");
                ui.checkbox(&mut p.rendering, "Rendering");
                ui.checkbox(&mut p.materials, "Materials");
                ui.checkbox(&mut p.edit, "SPMM edit");
                ui.checkbox(&mut p.compare, "Compare");
                ui.checkbox(&mut p.statistics, "Statistics");
                ui.separator();
                if ui.button("Hide the interface (Tab)").clicked() {
                    p.ui = false;
                    ui.close();
                }
            });
            if ui.button("Help").clicked() {
                st.show_help = !st.show_help;
            }
            ui.separator();
            let n = v.ws.frames_accumulated();
            ui.label(format!("{}  |  {n} / {} samples", v.ws.spec, v.ws.max_samples));
        });
    });
}

/// Screen position (points) of a world point, if in front of the camera.
fn to_screen(v: &View<'_>, full: Rect, p: Vec3) -> Option<Pos2> {
    let f = v.ws.controller.camera().frame(v.ws.settings.aspect());
    let (ndc, _) = f.project(p)?;
    Some(Pos2::new(
        full.min.x + (ndc.x + 1.0) * 0.5 * full.width(),
        full.min.y + (1.0 - ndc.y) * 0.5 * full.height(),
    ))
}

fn light_at(v: &View<'_>, full: Rect, pos: Pos2) -> Option<usize> {
    v.ws.lights
        .iter()
        .enumerate()
        .filter_map(|(i, l)| Some((i, to_screen(v, full, l.position)?.distance(pos))))
        .filter(|(_, d)| *d <= GRAB_RADIUS)
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(i, _)| i)
}

fn view_input(ui: &mut Ui, full: Rect, v: &mut View<'_>, st: &mut UiState, act: &mut Actions) {
    let resp = ui.allocate_rect(ui.max_rect(), Sense::click_and_drag());
    // Points to view pixels.
    let scale = v.ws.settings.width as f32 / full.width().max(1.0);
    let (shift, scroll, zoom) =
        ui.ctx().input(|i| (i.modifiers.shift, i.smooth_scroll_delta.y, i.zoom_delta()));
    let divider_x = full.min.x + v.ws.compare.divider * full.width();
    if resp.drag_started() {
        // Where the button went down: the drag is only recognised after some movement.
        let pos = ui
            .ctx()
            .input(|i| i.pointer.press_origin())
            .or(resp.interact_pointer_pos())
            .unwrap_or_default();
        st.drag = if !resp.dragged_by(PointerButton::Primary) {
            Drag::View
        } else if let Some(i) = v.panels.ui.then(|| light_at(v, full, pos)).flatten() {
            v.ws.selected_light = Some(i);
            Drag::Light(i)
        } else if v.textures.second.is_some() && (pos.x - divider_x).abs() <= GRAB_RADIUS {
            Drag::Divider
        } else {
            Drag::View
        };
    }
    let delta = resp.drag_delta();
    let d = Vec2::new(delta.x, delta.y) * scale;
    if delta != EVec2::ZERO {
        act.interacting = true;
        let c = &mut v.ws.controller;
        let height = v.ws.settings.height as f32;
        match st.drag {
            Drag::Light(i) => v.ws.drag_light(i, d),
            Drag::Divider => {
                if let Some(p) = resp.interact_pointer_pos() {
                    v.ws.compare.divider = ((p.x - full.min.x) / full.width()).clamp(0.0, 1.0);
                }
            }
            _ if resp.dragged_by(PointerButton::Secondary)
                || resp.dragged_by(PointerButton::Middle)
                || shift =>
            {
                c.pan(d, height)
            }
            _ => match c.mode {
                CameraMode::Orbit => c.orbit(d),
                CameraMode::Fly => c.look(d),
            },
        }
    }
    if resp.drag_stopped() {
        st.drag = Drag::None;
    }
    if resp.clicked() {
        let pos = resp.interact_pointer_pos().unwrap_or_default();
        if let Some(i) = v.panels.ui.then(|| light_at(v, full, pos)).flatten() {
            v.ws.selected_light = Some(i);
        } else {
            let px = (pos.x - full.min.x) * scale;
            let py = (pos.y - full.min.y) * scale;
            v.ws.selected_light = None;
            match v.ws.pick(px, py) {
                Some((slot, mesh)) => {
                    v.ws.selected_slot = Some(slot);
                    v.ws.selected_mesh = Some(mesh);
                }
                None => {
                    v.ws.selected_slot = None;
                    v.ws.selected_mesh = None;
                }
            }
        }
    }
    if resp.hovered() {
        let mut factor = 1.0;
        if scroll != 0.0 {
            factor *= (-scroll * ZOOM_PER_POINT).exp();
        }
        if zoom != 1.0 && zoom > 0.0 {
            factor /= zoom;
        }
        if factor != 1.0 {
            v.ws.controller.zoom(factor);
            act.interacting = true;
        }
    }
}

fn gizmos(ui: &Ui, full: Rect, v: &View<'_>) {
    let p = ui.painter();
    for (i, l) in v.ws.lights.iter().enumerate() {
        let Some(at) = to_screen(v, full, l.position) else { continue };
        let c = l.color / l.color.max_element().max(1e-6);
        let fill = Color32::from_rgb((c.x * 255.0) as u8, (c.y * 255.0) as u8, (c.z * 255.0) as u8);
        let selected = v.ws.selected_light == Some(i);
        p.circle(at, 6.0, fill, Stroke::new(if selected { 3.0 } else { 1.5 }, Color32::BLACK));
        if selected {
            p.circle_stroke(at, 9.0, Stroke::new(1.5, Color32::YELLOW));
        }
        p.text(
            at + EVec2::new(10.0, -10.0),
            Align2::LEFT_BOTTOM,
            format!("{}", i + 1),
            egui::FontId::proportional(13.0),
            Color32::WHITE,
        );
    }
}

fn shortcuts(
    ctx: &egui::Context,
    full: Rect,
    v: &mut View<'_>,
    st: &mut UiState,
    act: &mut Actions,
) {
    if ctx.egui_wants_keyboard_input() {
        return;
    }
    let none = egui::Modifiers::NONE;
    let aspect = full.width() / full.height().max(1.0);
    ctx.input_mut(|i| {
        if i.consume_key(none, Key::F) {
            let b = v.ws.selection_bounds();
            v.ws.controller.frame_bounds(b, aspect);
            act.interacting = true;
        }
        if i.consume_key(none, Key::R) {
            v.ws.controller.reset();
            act.interacting = true;
        }
        if i.consume_key(none, Key::P) {
            act.screenshot = true;
        }
        if i.consume_key(none, Key::V) {
            let c = &mut v.ws.controller;
            c.mode = match c.mode {
                CameraMode::Orbit => CameraMode::Fly,
                CameraMode::Fly => CameraMode::Orbit,
            };
        }
        if i.consume_key(none, Key::H) || i.consume_key(none, Key::F1) {
            st.show_help = !st.show_help;
        }
        if i.consume_key(none, Key::Escape) {
            v.ws.selected_light = None;
            v.ws.selected_slot = None;
            v.ws.selected_mesh = None;
        }
        if i.consume_key(none, Key::Delete)
            && let Some(l) = v.ws.selected_light
        {
            v.ws.remove_light(l);
        }
        let axis = |pos: Key, neg: Key| (i.key_down(pos) as i32 - i.key_down(neg) as i32) as f32;
        let m = Vec3::new(axis(Key::D, Key::A), axis(Key::E, Key::Q), axis(Key::W, Key::S));
        if m != Vec3::ZERO {
            v.ws.controller.fly(m, v.dt.min(0.5), i.modifiers.shift);
            act.interacting = true;
        }
    });
    if act.interacting {
        ctx.request_repaint();
    }
}

fn overlay(ctx: &egui::Context, full: Rect, v: &View<'_>, st: &mut UiState) {
    let now = Instant::now();
    st.messages.retain(|m| now.duration_since(m.at) < MESSAGE_TIME);
    let mut lines: Vec<(String, Color32)> = Vec::new();
    if let Some(spec) = v.loading {
        lines.push((format!("loading {spec} ..."), Color32::LIGHT_BLUE));
    }
    if let Some(n) = v.ws.raw_loading() {
        let what = if n == 1 { "the raw BTF".to_string() } else { format!("{n} raw BTFs") };
        lines.push((format!("loading {what} to compare ..."), Color32::LIGHT_BLUE));
    }
    if st.hovering_files {
        lines.push((
            "drop: .obj/.gltf/.glb (mesh), .spmm/.vbtf (selected slot), .toml (scene)".into(),
            Color32::LIGHT_BLUE,
        ));
    }
    for m in st.messages.iter().rev().take(5) {
        let c = if m.error { Color32::from_rgb(255, 120, 110) } else { Color32::WHITE };
        lines.push((m.text.clone(), c));
    }
    if !lines.is_empty() {
        egui::Area::new(egui::Id::unique("velvet status"))
            .fixed_pos(Pos2::new(full.min.x + 8.0, full.max.y - 8.0))
            .pivot(Align2::LEFT_BOTTOM)
            .interactable(false)
            .show(ctx, |ui| {
                egui::Frame::new()
                    .fill(Color32::from_black_alpha(170))
                    .inner_margin(6)
                    .corner_radius(4)
                    .show(ui, |ui| {
                        for (t, c) in lines {
                            ui.label(RichText::new(t).color(c));
                        }
                    });
            });
    }
    if st.show_help {
        let mut open = true;
        egui::Window::new("Help").open(&mut open).collapsible(false).show(ctx, |ui| {
            egui::Grid::new("keys").striped(true).show(ui, |ui| {
                for (k, what) in HELP {
                    ui.monospace(*k);
                    ui.label(*what);
                    ui.end_row();
                }
            });
        });
        st.show_help = open;
    }
}

/// Keys and mouse actions, as the help window lists them.
pub const HELP: &[(&str, &str)] = &[
    ("left drag", "orbit about the target (fly mode: look around); drag a light to move it"),
    ("right / middle / shift drag", "pan"),
    ("wheel, pinch", "zoom"),
    ("W A S D, Q E", "fly forward, left, back, right, down, up (shift: faster)"),
    ("click", "select the material slot and mesh under the pointer, or a light"),
    ("F", "frame the selection (or the whole scene)"),
    ("R", "reset the camera"),
    ("V", "switch between orbit and fly mode"),
    ("P", "screenshot of the view (PNG, window size)"),
    ("Tab", "hide or show the interface"),
    ("Delete", "remove the selected light"),
    ("Esc", "clear the selection"),
    ("H, F1", "this help"),
];

fn windows(ctx: &egui::Context, v: &mut View<'_>, st: &mut UiState, act: &mut Actions) {
    let rect = ctx.content_rect();
    // Left column: lights, rendering, camera; right column: materials and statistics, with
    // SPMM edit and compare beside them. Bottom windows grow upwards from the bottom edge.
    let (left, right, second) = (rect.min.x + 8.0, rect.max.x - 8.0, rect.max.x - 310.0);
    let (top, bottom) = (rect.min.y + 36.0, rect.max.y - 8.0);
    let mut p = *v.panels;
    let window = |title: &'static str, pivot: Align2, pos: [f32; 2], width: f32| {
        egui::Window::new(title).pivot(pivot).default_pos(pos).default_width(width)
    };
    window("Lights", Align2::LEFT_TOP, [left, top], 260.0)
        .open(&mut p.lights)
        .show(ctx, |ui| lights_panel(ui, v));
    window("Rendering", Align2::LEFT_TOP, [left, top + 0.3 * (bottom - top)], 260.0)
        .open(&mut p.rendering)
        .show(ctx, |ui| rendering_panel(ui, v));
    window("Camera", Align2::LEFT_BOTTOM, [left, bottom], 260.0)
        .open(&mut p.camera)
        .show(ctx, |ui| camera_panel(ui, v, act));
    window("Materials", Align2::RIGHT_TOP, [right, top], 280.0)
        .open(&mut p.materials)
        .show(ctx, |ui| materials_panel(ui, v, st));
    window("SPMM edit", Align2::RIGHT_TOP, [second, top], 300.0)
        .open(&mut p.edit)
        .show(ctx, |ui| edit_panel(ui, v, st));
    window("Statistics", Align2::RIGHT_BOTTOM, [right, bottom], 280.0)
        .open(&mut p.statistics)
        .show(ctx, |ui| statistics_panel(ui, v));
    window("Compare", Align2::RIGHT_BOTTOM, [second, bottom], 260.0)
        .open(&mut p.compare)
        .show(ctx, |ui| compare_panel(ui, v));
    p.ui = v.panels.ui;
    *v.panels = p;
}

fn camera_panel(ui: &mut Ui, v: &mut View<'_>, act: &mut Actions) {
    let c = &mut v.ws.controller;
    ui.horizontal(|ui| {
        ui.radio_value(&mut c.mode, CameraMode::Orbit, "Orbit");
        ui.radio_value(&mut c.mode, CameraMode::Fly, "Fly");
        ui.weak("(V)");
    });
    let mut fov = c.fov_y_deg();
    if ui.add(Slider::new(&mut fov, 5.0..=120.0).text("vertical field of view, deg")).changed() {
        c.set_fov_y_deg(fov);
        act.interacting = true;
    }
    ui.horizontal(|ui| {
        if ui.button("Frame selection (F)").clicked() {
            let b = v.ws.selection_bounds();
            let aspect = v.ws.settings.aspect();
            v.ws.controller.frame_bounds(b, aspect);
        }
        if ui.button("Reset (R)").clicked() {
            v.ws.controller.reset();
        }
    });
    let c = &v.ws.controller;
    let t = c.target();
    ui.label(format!("target {:.3}, {:.3}, {:.3} m", t.x, t.y, t.z));
    ui.label(format!(
        "distance {:.3} m, azimuth {:.1} deg, elevation {:.1} deg",
        c.distance(),
        c.azimuth_deg(),
        c.elevation_deg()
    ));
}

fn lights_panel(ui: &mut Ui, v: &mut View<'_>) {
    let ws = &mut *v.ws;
    ui.horizontal(|ui| {
        if ui.button("Add").clicked() {
            ws.add_light();
        }
        let sel = ws.selected_light;
        if ui.add_enabled(sel.is_some(), egui::Button::new("Remove")).clicked()
            && let Some(i) = sel
        {
            ws.remove_light(i);
        }
    });
    for (i, l) in ws.lights.iter().enumerate() {
        let text = format!("light {}: {:.3} W/sr", i + 1, l.intensity);
        if ui.selectable_label(ws.selected_light == Some(i), text).clicked() {
            ws.selected_light = Some(i);
        }
    }
    let step = 0.005 * ws.controller.scene_radius();
    if let Some(l) = ws.selected_light.and_then(|i| ws.lights.get_mut(i)) {
        ui.separator();
        ui.horizontal(|ui| {
            ui.label("position, m");
            for k in 0..3 {
                ui.add(DragValue::new(&mut l.position[k]).speed(step).max_decimals(4));
            }
        });
        ui.horizontal(|ui| {
            let mut c = l.color.to_array();
            if ui.color_edit_button_rgb(&mut c).changed() {
                l.color = Vec3::from_array(c);
            }
            ui.label("colour");
            ui.add(
                DragValue::new(&mut l.intensity)
                    .speed(0.002)
                    .range(0.0..=1.0e6)
                    .max_decimals(4)
                    .suffix(" W/sr"),
            );
        });
        ui.weak("drag the light's marker in the view to move it");
    }
    ui.separator();
    ui.horizontal(|ui| {
        let mut c = ws.ambient.color.to_array();
        if ui.color_edit_button_rgb(&mut c).changed() {
            ws.ambient.color = Vec3::from_array(c);
        }
        ui.label("ambient radiance");
    });
}

fn rendering_panel(ui: &mut Ui, v: &mut View<'_>) {
    let ws = &mut *v.ws;
    let s = &mut ws.settings;
    ui.horizontal(|ui| {
        ui.checkbox(&mut s.ambient_occlusion, "ambient occlusion");
        ui.add_enabled(
            s.ambient_occlusion,
            DragValue::new(&mut ws.ambient.ao_distance)
                .speed(0.002)
                .range(1e-4..=1e3)
                .max_decimals(4)
                .suffix(" m"),
        );
    });
    ui.add(Slider::new(&mut s.specular_depth, 0..=16).text("specular bounces"));
    let max_k = ws.slots.iter().filter_map(|x| match &x.data {
        MaterialData::Spmm { model, .. } => Some(model.components() as u32),
        _ => None,
    });
    let max_k = max_k.max().unwrap_or(0);
    ui.horizontal(|ui| {
        let mut all = s.residual_components.is_none();
        if ui.checkbox(&mut all, "all components").changed() {
            s.residual_components = if all { None } else { Some(max_k) };
        }
        if let Some(k) = &mut s.residual_components {
            ui.add(Slider::new(k, 0..=max_k).text("residual components"));
        }
    });
    ui.add(Slider::new(&mut s.exposure, -10.0..=10.0).text("exposure, stops"));
    ComboBox::from_label("tone map")
        .selected_text(match ws.tone_map {
            ToneMap::PbrNeutral => "PBR Neutral",
            ToneMap::Clamp => "clamp",
        })
        .show_ui(ui, |ui| {
            ui.selectable_value(&mut ws.tone_map, ToneMap::PbrNeutral, "PBR Neutral");
            ui.selectable_value(&mut ws.tone_map, ToneMap::Clamp, "clamp");
        });
    ui.horizontal(|ui| {
        ui.label("stop after");
        ui.add(DragValue::new(&mut ws.max_samples).range(1..=1_000_000).speed(8.0));
        ui.label("samples");
    });
    let n = ws.frames_accumulated();
    ui.add(
        egui::ProgressBar::new(n as f32 / ws.max_samples.max(1) as f32)
            .text(format!("{n} sample{} accumulated", if n == 1 { "" } else { "s" })),
    );
}

fn materials_panel(ui: &mut Ui, v: &mut View<'_>, st: &mut UiState) {
    let ws = &mut *v.ws;
    ui.label("Scene slots (click an object to select its slot):");
    egui::ScrollArea::vertical().max_height(120.0).id_salt("slots").show(ui, |ui| {
        for (i, s) in ws.slots.iter().enumerate() {
            let text = format!("{} - {}", s.name, s.describe());
            if ui.selectable_label(ws.selected_slot == Some(i), text).clicked() {
                ws.selected_slot = Some(i);
            }
        }
    });
    ui.separator();
    if let Some(i) = ws.selected_slot.filter(|i| *i < ws.slots.len()) {
        let mut choice = None;
        ui.label(RichText::new(&ws.slots[i].name).strong());
        ComboBox::from_id_salt("assign")
            .selected_text(ellipsize(&ws.slots[i].describe(), 34))
            .width(250.0)
            .show_ui(ui, |ui| {
                for (j, item) in ws.library.iter().enumerate() {
                    if ui.selectable_label(false, item.label()).clicked() {
                        choice = Some(Assignment::Library(j));
                    }
                }
                for (a, name) in [
                    (Assignment::Lambert, "lambert"),
                    (Assignment::Ggx, "ggx"),
                    (Assignment::Mirror, "mirror"),
                ] {
                    if ui.selectable_label(false, name).clicked() {
                        choice = Some(a);
                    }
                }
            });
        if let Some(a) = choice {
            ws.assign(i, a);
        }
        let mut changed = false;
        let slot = &mut ws.slots[i];
        let rgb = |ui: &mut Ui, v: &mut Vec3, label: &str| -> bool {
            let mut c = v.to_array();
            let r = ui.horizontal(|ui| {
                let r = ui.color_edit_button_rgb(&mut c);
                ui.label(label);
                r
            });
            *v = Vec3::from_array(c);
            r.inner.changed()
        };
        match &mut slot.data {
            MaterialData::Lambert { albedo } => changed |= rgb(ui, albedo, "albedo"),
            MaterialData::Ggx { albedo, roughness, f0 } => {
                changed |= rgb(ui, albedo, "diffuse albedo");
                changed |= ui.add(Slider::new(roughness, 0.0..=1.0).text("roughness")).changed();
                changed |= rgb(ui, f0, "F0");
            }
            MaterialData::Mirror => {}
            MaterialData::Spmm { tile_mm, rotation_deg, .. }
            | MaterialData::Btf { tile_mm, rotation_deg, .. } => {
                changed |= ui
                    .add(
                        DragValue::new(tile_mm)
                            .speed(0.1)
                            .range(0.1..=10_000.0)
                            .prefix("tile ")
                            .suffix(" mm"),
                    )
                    .changed();
                changed |= ui
                    .add(Slider::new(rotation_deg, -180.0..=180.0).text("pattern rotation, deg"))
                    .changed();
            }
        }
        let label = if matches!(slot.data, MaterialData::Mirror) {
            "reflectance"
        } else {
            "added mirror reflection"
        };
        changed |= rgb(ui, &mut slot.mirror, label);
        if changed {
            ws.materials_changed();
        }
    } else {
        ui.weak("no slot selected");
    }
    ui.separator();
    ui.horizontal(|ui| {
        ui.label("load");
        ui.add(egui::TextEdit::singleline(&mut st.material_path).desired_width(170.0));
        if ui.button("Open").clicked() && !st.material_path.trim().is_empty() {
            st.drops.push(PathBuf::from(st.material_path.trim()));
        }
    });
    ui.horizontal(|ui| {
        ui.label("dropped meshes:");
        ui.radio_value(&mut st.mesh_replace, true, "replace");
        ui.radio_value(&mut st.mesh_replace, false, "add");
    });
    ui.weak("drop .spmm / .vbtf files to assign them to the selected slot");
}

/// `text` cut to `max` characters with an ellipsis in the middle.
fn ellipsize(text: &str, max: usize) -> String {
    let chars: Vec<char> = text.chars().collect();
    if chars.len() <= max {
        return text.to_string();
    }
    let half = (max - 1) / 2;
    let head: String = chars[..half].iter().collect();
    let tail: String = chars[chars.len() - (max - 1 - half)..].iter().collect();
    format!("{head}\u{2026}{tail}")
}

fn edit_panel(ui: &mut Ui, v: &mut View<'_>, st: &mut UiState) {
    let ws = &mut *v.ws;
    let Some(i) = ws.selected_slot.filter(|&i| ws.slots.get(i).is_some_and(|s| s.edit.is_some()))
    else {
        ui.weak("select an SPMM material slot");
        return;
    };
    ui.label(RichText::new(&ws.slots[i].name).strong());
    let e = ws.slots[i].edit.as_mut().expect("checked above");
    let mut changed = ui.checkbox(&mut e.edit.residual, "residual (mean and components)").changed();
    egui::Grid::new("families").striped(true).num_columns(5).show(ui, |ui| {
        ui.label("family");
        ui.label("weight");
        ui.label("tint");
        ui.label("shape");
        ui.label("tilt");
        ui.end_row();
        for &m in &e.families {
            let f = e.edit.family_mut(m);
            ui.label(m.name());
            changed |=
                ui.add(DragValue::new(&mut f.weight).speed(0.01).range(0.0..=20.0)).changed();
            changed |= ui.color_edit_button_rgb(&mut f.tint).changed();
            if m == LobeModel::Lambertian {
                ui.label("");
            } else {
                let hint =
                    if shape_is_exponent(m) { "exponent factor" } else { "roughness factor" };
                changed |= ui
                    .add(DragValue::new(&mut f.shape).speed(0.01).range(0.05..=20.0))
                    .on_hover_text(hint)
                    .changed();
            }
            changed |= ui
                .add(DragValue::new(&mut f.tilt).speed(0.01).range(0.0..=4.0))
                .on_hover_text("factor on the polar angle of the lobe normals")
                .changed();
            ui.end_row();
        }
    });
    let (save, reset) = ui
        .horizontal(|ui| {
            ui.add(egui::TextEdit::singleline(&mut e.save_path).desired_width(170.0));
            let label = if e.confirm_overwrite { "Overwrite" } else { "Save" };
            (ui.button(label).clicked(), ui.button("Reset").clicked())
        })
        .inner;
    if changed && let Err(err) = ws.edit_changed(i) {
        st.error(err.to_string());
    }
    if reset {
        ws.reset_edit(i);
    }
    if save {
        match ws.save_edit(i) {
            Ok(m) => st.info(m),
            Err(err) => st.error(err.to_string()),
        }
    }
}

fn compare_panel(ui: &mut Ui, v: &mut View<'_>) {
    let ws = &mut *v.ws;
    let raw = ws.has_raw_twins();
    let c = &mut ws.compare;
    ui.radio_value(&mut c.mode, CompareMode::Off, "off");
    ui.add_enabled_ui(raw, |ui| {
        ui.radio_value(&mut c.mode, CompareMode::RawVsSpmm, "raw BTF | SPMM");
    });
    ui.radio_value(&mut c.mode, CompareMode::Components, "K components | render setting");
    let max_k = ws.max_components();
    let c = &mut ws.compare;
    if c.mode == CompareMode::Components {
        c.k = c.k.min(max_k);
        ui.add(Slider::new(&mut c.k, 0..=max_k).text("K (left half)"));
    }
    if c.mode != CompareMode::Off {
        ui.add(Slider::new(&mut c.divider, 0.0..=1.0).text("divider"));
        ui.weak("or drag the divider in the view");
    }
    if let Some(n) = ws.raw_loading() {
        ui.horizontal(|ui| {
            ui.spinner();
            ui.label(format!("loading {n} raw BTF{} ...", if n == 1 { "" } else { "s" }));
        });
    }
    if !raw {
        ui.weak("raw BTF compare needs SPMMs whose source BTF is known");
    }
}

fn statistics_panel(ui: &mut Ui, v: &mut View<'_>) {
    let s = v.stats;
    let ws = &*v.ws;
    let gpu = &ws.gpu().info;
    ui.label(format!("{} ({:?})", gpu.name, gpu.backend));
    ui.label(format!(
        "{} x {} pixels, {} triangles",
        ws.settings.width,
        ws.settings.height,
        ws.geometry.triangles.len()
    ));
    ui.label(format!("{} / {} samples", ws.frames_accumulated(), ws.max_samples));
    ui.label(format!("{:.1} redraws/s, {:.1} samples/s", s.redraws.rate(), s.samples.rate()));
    match (s.trace_ms, s.tonemap_ms) {
        (Some(t), tm) => {
            let tm = tm.map(|x| format!(", tonemap {x:.3} ms")).unwrap_or_default();
            ui.label(format!("GPU timestamps: trace_frame {t:.2} ms{tm}"));
            if s.timestamps_implausible() {
                ui.weak("(below the wall clock: this driver's timestamps are not used)");
            }
        }
        _ if !ws.gpu().timestamps => {
            ui.weak("no GPU timestamps on this device");
        }
        _ => {
            ui.weak("GPU times: waiting for a timed frame");
        }
    }
    if let Some(w) = s.timed_wall_ms {
        ui.label(format!("one frame, wall clock: {w:.2} ms"));
    }
    if let Some(ms) = s.ui_ms.get() {
        let cached =
            s.cached_ui_ms.get().map(|c| format!(", {c:.3} ms unchanged")).unwrap_or_default();
        ui.label(format!("interface (CPU) {ms:.2} ms per pass{cached}"));
        ui.label(format!(
            "{:.1} interface passes/s (figures refresh {:.0} times a second)",
            s.passes.rate(),
            1.0 / crate::redraw::STATS_INTERVAL.as_secs_f64()
        ));
    }
    if let Some(r) = &s.rays {
        ui.label(format!(
            "rays per frame: {} primary, {} shadow, {} AO, {} specular",
            r.primary, r.shadow, r.ao, r.specular
        ));
        ui.label(format!("material evaluations: {} SPMM, {} BTF", r.spmm_evals, r.btf_evals));
        if let Some(rps) = s.rays_per_second() {
            ui.label(format!("{:.2} M rays/s", rps * 1e-6));
        }
    }
    ui.label(format!("materials: {:.1} MiB", ws.material_bytes() as f64 / (1 << 20) as f64));
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ellipsize_keeps_both_ends() {
        assert_eq!(ellipsize("short", 10), "short");
        let e = ellipsize("spmm wool-64-spp4-seed1-c32-k4.spmm", 12);
        assert_eq!(e.chars().count(), 12);
        assert!(e.starts_with("spmm ") && e.ends_with(".spmm"), "{e}");
    }
}
