//! What the viewer shows and edits: the scene, its material slots, the loaded material library,
//! lights, render settings, SPMM edits and the compare mode, with the renderers that draw it.
//!
//! Panels change the plain fields; [`Workspace::sync`] hands every difference to the renderers
//! through their setters (which restart the accumulation). No window code lives here.

use std::path::{Path, PathBuf};
use std::sync::{Arc, mpsc};

use glam::{Vec2, Vec3};
use velvet_brdf::LobeModel;
use velvet_btf::Btf;
use velvet_gpu::{
    FrameTimes, GpuContext, GpuRayCounters, MaterialCache, MaterialData, PreparedScene, Renderer,
    RendererOptions, ResolvedMaterial, ToneMap,
};
use velvet_scene::{
    AmbientLight, Camera, Material, MaterialKind, MeshInstance, MeshSource, PointLight,
    RenderSettings, Scene, SceneGeometry,
};
use velvet_spmm::model::Spmm;

use crate::camera::{CameraController, bounds_radius};
use crate::edit::{SpmmEdit, edited_path, save_edited};
use crate::error::{Result, ViewerError};

/// A scene handed to the viewer, with what the program knows about it.
#[derive(Clone, Debug)]
pub struct LoadedScene {
    /// How the scene was named: a file path or a built-in scene (the window title, and what is
    /// remembered as the last scene).
    pub spec: String,
    /// The scene.
    pub scene: Scene,
    /// The same scene with the raw BTF of each SPMM material (same material names), when
    /// known; compare mode shows it beside the SPMMs.
    pub raw_twin: Option<Scene>,
}

/// The error a [`SceneLoader`] reports.
pub type LoadError = Box<dyn std::error::Error + Send + Sync>;

/// Resolves a scene name (a `.toml` file or a built-in scene) for the viewer; called on a worker
/// thread, so it may take long (building demo materials).
pub type SceneLoader =
    Arc<dyn Fn(&str) -> std::result::Result<LoadedScene, LoadError> + Send + Sync>;

/// Default albedo of the material given to the slots of a dropped mesh.
pub const DEFAULT_ALBEDO: f32 = 0.7;

/// Default tile size of an SPMM or BTF that does not say its own, millimetres.
pub const DEFAULT_TILE_MM: f32 = 20.0;

/// The edit state of an SPMM slot.
#[derive(Clone, Debug)]
pub struct EditState {
    /// The model as loaded: every edit is applied to this.
    pub source: Arc<Spmm>,
    /// The file it came from.
    pub source_file: Option<PathBuf>,
    /// The current edit.
    pub edit: SpmmEdit,
    /// The lobe families the model uses.
    pub families: Vec<LobeModel>,
    /// Where "Save" writes.
    pub save_path: String,
    /// Set after a save was refused because the file exists: the next save overwrites.
    pub confirm_overwrite: bool,
}

impl EditState {
    fn new(source: Arc<Spmm>, file: Option<&Path>, residual: bool) -> EditState {
        let save_path = file
            .map(edited_path)
            .unwrap_or_else(|| PathBuf::from("edited.spmm"))
            .display()
            .to_string();
        EditState {
            families: SpmmEdit::families_in(&source),
            source,
            source_file: file.map(Into::into),
            edit: SpmmEdit { residual, ..Default::default() },
            save_path,
            confirm_overwrite: false,
        }
    }
}

/// One material slot of the scene (material id = index).
#[derive(Clone, Debug)]
pub struct Slot {
    /// The scene material's name.
    pub name: String,
    /// What it renders with (for an SPMM: the edited model).
    pub data: MaterialData,
    /// Linear RGB reflectance of the added mirror reflection (the reflectance of a mirror).
    pub mirror: Vec3,
    /// The material file, if any.
    pub file: Option<PathBuf>,
    /// SPMM edit state.
    pub edit: Option<EditState>,
    /// The raw BTF this slot's SPMM was fitted to (for compare mode), if known.
    pub twin: Option<PathBuf>,
}

impl Slot {
    fn from_resolved(r: ResolvedMaterial, twin: Option<PathBuf>) -> Slot {
        let edit = match &r.data {
            MaterialData::Spmm { model, residual, .. } => {
                Some(EditState::new(model.clone(), r.file.as_deref(), *residual))
            }
            _ => None,
        };
        let twin = twin.or_else(|| match (&r.data, &r.file) {
            (MaterialData::Spmm { model, .. }, Some(f)) => source_btf(model, f),
            _ => None,
        });
        Slot { name: r.name, data: r.data, mirror: r.mirror, file: r.file, edit, twin }
    }

    fn resolved(&self) -> ResolvedMaterial {
        ResolvedMaterial {
            name: self.name.clone(),
            data: self.data.clone(),
            mirror: self.mirror,
            file: self.file.clone(),
        }
    }

    /// A short description of the slot's material.
    pub fn describe(&self) -> String {
        let file = || {
            self.file
                .as_ref()
                .and_then(|f| f.file_name())
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default()
        };
        match &self.data {
            MaterialData::Lambert { .. } => "lambert".into(),
            MaterialData::Ggx { .. } => "ggx".into(),
            MaterialData::Mirror => "mirror".into(),
            MaterialData::Spmm { .. } => format!("spmm {}", file()),
            MaterialData::Btf { .. } => format!("btf {}", file()),
        }
    }
}

/// The raw BTF an SPMM names as its source, if that file exists beside the SPMM.
fn source_btf(model: &Spmm, spmm_file: &Path) -> Option<PathBuf> {
    let source = &model.meta().source;
    if source.is_empty() {
        return None;
    }
    let p = spmm_file.parent().unwrap_or(Path::new("")).join(source);
    p.is_file().then_some(p)
}

/// What the raw BTF loader sends: each file and its BTF, or the first error.
type RawLoaded = std::result::Result<Vec<(PathBuf, Arc<Btf>)>, velvet_gpu::GpuError>;

/// The raw BTFs of compare mode, loading on a thread of their own (a measured BTF takes seconds).
struct RawLoading {
    /// Each slot name and file being loaded.
    files: Vec<(String, PathBuf)>,
    /// The loader's answer, when done.
    rx: mpsc::Receiver<RawLoaded>,
}

/// A loaded material file that can be assigned to slots.
#[derive(Clone, Debug)]
pub enum LibraryItem {
    Spmm { path: PathBuf, model: Arc<Spmm> },
    Btf { path: PathBuf, btf: Arc<Btf> },
}

impl LibraryItem {
    /// The file.
    pub fn path(&self) -> &Path {
        match self {
            LibraryItem::Spmm { path, .. } | LibraryItem::Btf { path, .. } => path,
        }
    }

    /// "spmm NAME" or "btf NAME".
    pub fn label(&self) -> String {
        let name = self.path().file_name().map(|n| n.to_string_lossy().into_owned());
        let kind = if matches!(self, LibraryItem::Spmm { .. }) { "spmm" } else { "btf" };
        format!("{kind} {}", name.unwrap_or_default())
    }
}

/// What a slot can be given.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Assignment {
    /// Library entry `i`.
    Library(usize),
    Lambert,
    Ggx,
    Mirror,
}

/// What the two halves of the view show.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum CompareMode {
    /// One image.
    #[default]
    Off,
    /// Left: the raw BTFs the SPMMs were fitted to; right: the SPMMs.
    RawVsSpmm,
    /// Left: SPMMs with `k` residual components; right: the render settings' components.
    Components,
}

/// Compare-mode settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Compare {
    pub mode: CompareMode,
    /// Divider position, fraction of the view width from the left.
    pub divider: f32,
    /// Residual components of the left half in [`CompareMode::Components`].
    pub k: u32,
}

impl Default for Compare {
    fn default() -> Self {
        Compare { mode: CompareMode::Off, divider: 0.5, k: 0 }
    }
}

struct Second {
    renderer: Renderer,
    mode: CompareMode,
    k: u32,
}

/// The viewer's scene, settings and renderers.
pub struct Workspace {
    ctx: GpuContext,
    /// The scene's name (file or built-in).
    pub spec: String,
    /// The scene as loaded (meshes, bindings; lights and camera as they were).
    pub scene: Scene,
    /// The flattened geometry.
    pub geometry: SceneGeometry,
    /// Material slots, by material id.
    pub slots: Vec<Slot>,
    /// Loaded material files.
    pub library: Vec<LibraryItem>,
    cache: MaterialCache,
    raw_loading: Option<RawLoading>,
    /// The camera.
    pub controller: CameraController,
    /// The point lights.
    pub lights: Vec<PointLight>,
    /// The ambient light.
    pub ambient: AmbientLight,
    /// Render settings; width and height follow the view.
    pub settings: RenderSettings,
    /// Tone mapping operator.
    pub tone_map: ToneMap,
    /// Accumulation stops after this many frames.
    pub max_samples: u32,
    /// Compare mode.
    pub compare: Compare,
    /// Selected light.
    pub selected_light: Option<usize>,
    /// Selected material slot (drops of `.spmm` / `.vbtf` go there).
    pub selected_slot: Option<usize>,
    /// Selected mesh instance (index into the scene's meshes).
    pub selected_mesh: Option<u32>,
    /// The renderers' options (seed, GPU basis, AO taps; the tone map is the workspace's).
    renderer_opts: RendererOptions,
    main: Renderer,
    second: Option<Second>,
    materials_dirty: bool,
    spmm_dirty: Vec<usize>,
    version: u64,
    /// The tone map changed after the accumulation stopped: one more frame shows it.
    retonemap: bool,
    /// The tone map the main renderer has.
    main_tone_map: ToneMap,
}

impl std::fmt::Debug for Workspace {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Workspace")
            .field("spec", &self.spec)
            .field("slots", &self.slots.len())
            .field("frames", &self.main.frames_accumulated())
            .finish_non_exhaustive()
    }
}

impl Workspace {
    /// A workspace for a prepared scene, rendered at `view` pixels by renderers with `opts`
    /// (its seed, GPU basis and AO taps; the tone map starts as PBR Neutral).
    ///
    /// # Errors
    /// When the renderer cannot be created (device limits, invalid settings).
    pub fn new(
        ctx: &GpuContext,
        loaded: LoadedScene,
        prepared: PreparedScene,
        view: (u32, u32),
        opts: RendererOptions,
    ) -> Result<Workspace> {
        let renderer_opts = RendererOptions { tone_map: ToneMap::PbrNeutral, ..opts };
        let PreparedScene { scene, geometry, materials } = prepared;
        let twins = twin_files(loaded.raw_twin.as_ref());
        let slots: Vec<Slot> = materials
            .into_iter()
            .map(|r| {
                let twin = twins.iter().find(|(n, _)| *n == r.name).map(|(_, p)| p.clone());
                Slot::from_resolved(r, twin)
            })
            .collect();
        let mut settings = scene.render;
        (settings.width, settings.height) = (view.0.max(1), view.1.max(1));
        let controller = CameraController::new(scene.camera, geometry.bounds);
        let main = Renderer::new(
            ctx,
            &geometry,
            &slots.iter().map(Slot::resolved).collect::<Vec<_>>(),
            controller.camera(),
            &scene.lights,
            scene.ambient,
            settings,
            renderer_opts,
        )?;
        let mut ws = Workspace {
            ctx: ctx.clone(),
            spec: loaded.spec,
            lights: scene.lights.clone(),
            ambient: scene.ambient,
            geometry,
            slots,
            library: Vec::new(),
            cache: MaterialCache::new(),
            raw_loading: None,
            controller,
            settings,
            tone_map: ToneMap::PbrNeutral,
            max_samples: scene.render.frames.max(1024),
            compare: Compare::default(),
            selected_light: None,
            selected_slot: None,
            selected_mesh: None,
            renderer_opts,
            main,
            second: None,
            materials_dirty: false,
            spmm_dirty: Vec::new(),
            version: 0,
            retonemap: false,
            main_tone_map: ToneMap::PbrNeutral,
            scene,
        };
        for i in 0..ws.slots.len() {
            ws.add_to_library(i);
        }
        Ok(ws)
    }

    fn add_to_library(&mut self, slot: usize) {
        let s = &self.slots[slot];
        let item = match (&s.data, &s.file, &s.edit) {
            (MaterialData::Spmm { .. }, Some(p), Some(e)) => {
                LibraryItem::Spmm { path: p.clone(), model: e.source.clone() }
            }
            (MaterialData::Btf { btf, .. }, Some(p), _) => {
                LibraryItem::Btf { path: p.clone(), btf: btf.clone() }
            }
            _ => return,
        };
        if !self.library.iter().any(|l| l.path() == item.path()) {
            self.library.push(item);
        }
    }

    /// The GPU context.
    pub fn gpu(&self) -> &GpuContext {
        &self.ctx
    }

    /// The renderer of the right half (the whole view outside compare mode).
    pub fn main_renderer(&self) -> &Renderer {
        &self.main
    }

    /// The renderer of the left half in compare mode.
    pub fn compare_renderer(&self) -> Option<&Renderer> {
        self.second.as_ref().map(|s| &s.renderer)
    }

    /// Frames accumulated since the last change.
    pub fn frames_accumulated(&self) -> u32 {
        self.main.frames_accumulated()
    }

    /// Frames still to render before the accumulation stops (at least one after a tone-map
    /// change, which only shows with the next frame's tone-mapping pass).
    pub fn frames_wanted(&self) -> u32 {
        self.max_samples.saturating_sub(self.frames_accumulated()).max(self.retonemap as u32)
    }

    /// Bytes of GPU memory the materials use (both renderers).
    pub fn material_bytes(&self) -> u64 {
        self.main.material_bytes() + self.second.as_ref().map_or(0, |s| s.renderer.material_bytes())
    }

    /// Changes whenever the rendered configuration (materials, settings, lights) changes; camera
    /// moves do not count.
    pub fn config_version(&self) -> u64 {
        self.version
    }

    /// The residual components of the SPMM slots: the largest `K`.
    pub fn max_components(&self) -> u32 {
        velvet_gpu::material::max_components(self.slots.iter().map(|s| &s.data))
    }

    /// Whether any SPMM slot has a raw BTF to compare with.
    pub fn has_raw_twins(&self) -> bool {
        self.slots.iter().any(|s| s.twin.is_some() && matches!(s.data, MaterialData::Spmm { .. }))
    }

    /// Sets the view size in pixels (reallocates the render targets).
    pub fn set_view_size(&mut self, width: u32, height: u32) {
        self.settings.width = width.max(1);
        self.settings.height = height.max(1);
    }

    /// Marks the materials for re-packing (after a slot's data changed).
    pub fn materials_changed(&mut self) {
        self.materials_dirty = true;
    }

    /// Re-applies slot `i`'s SPMM edit to its source and schedules the upload.
    ///
    /// # Errors
    /// When the edit is invalid.
    pub fn edit_changed(&mut self, i: usize) -> Result<()> {
        let slot = &mut self.slots[i];
        let Some(e) = &mut slot.edit else { return Ok(()) };
        e.confirm_overwrite = false;
        let edited = Arc::new(e.edit.apply(&e.source)?);
        if let MaterialData::Spmm { model, residual, .. } = &mut slot.data {
            *model = edited;
            *residual = e.edit.residual;
        }
        if !self.spmm_dirty.contains(&i) {
            self.spmm_dirty.push(i);
        }
        Ok(())
    }

    /// Resets slot `i`'s SPMM edit.
    pub fn reset_edit(&mut self, i: usize) {
        if let Some(e) = &mut self.slots[i].edit {
            e.edit = SpmmEdit::default();
        }
        // The default edit is always valid.
        let _ = self.edit_changed(i);
    }

    /// Saves slot `i`'s edited SPMM to its save path; refuses to replace an existing file
    /// (the source included) until asked twice. Returns what happened, for the status line.
    ///
    /// # Errors
    /// Write errors naming the file.
    pub fn save_edit(&mut self, i: usize) -> Result<String> {
        let slot = &mut self.slots[i];
        let (Some(e), MaterialData::Spmm { model, .. }) = (&mut slot.edit, &slot.data) else {
            return Err(ViewerError::Invalid(format!("`{}` is not an SPMM material", slot.name)));
        };
        let path = PathBuf::from(e.save_path.trim());
        if path.as_os_str().is_empty() {
            return Err(ViewerError::Invalid("give a file name to save to".into()));
        }
        match save_edited(&path, model, e.confirm_overwrite) {
            Ok(()) => {
                e.confirm_overwrite = false;
                Ok(format!("saved {}", path.display()))
            }
            Err(ViewerError::WouldOverwrite(p)) => {
                e.confirm_overwrite = true;
                let what = if e.source_file.as_deref().is_some_and(|s| same_file(s, &p)) {
                    "is the loaded source file"
                } else {
                    "exists"
                };
                Ok(format!("{} {what}: press Save again to overwrite it", p.display()))
            }
            Err(err) => Err(err),
        }
    }

    /// Gives slot `slot` a library material or an analytic one.
    pub fn assign(&mut self, slot: usize, what: Assignment) {
        let s = &mut self.slots[slot];
        let (tile_mm, rotation_deg) = match &s.data {
            MaterialData::Spmm { tile_mm, rotation_deg, .. }
            | MaterialData::Btf { tile_mm, rotation_deg, .. } => (Some(*tile_mm), *rotation_deg),
            _ => (None, 0.0),
        };
        let tile = |own: f32| tile_mm.unwrap_or(if own > 0.0 { own } else { DEFAULT_TILE_MM });
        s.edit = None;
        s.twin = None;
        match what {
            Assignment::Library(i) => match &self.library[i] {
                LibraryItem::Spmm { path, model } => {
                    s.data = MaterialData::Spmm {
                        model: model.clone(),
                        tile_mm: tile(model.meta().tile_mm),
                        rotation_deg,
                        residual: true,
                    };
                    s.edit = Some(EditState::new(model.clone(), Some(path), true));
                    s.twin = source_btf(model, path);
                    s.file = Some(path.clone());
                }
                LibraryItem::Btf { path, btf } => {
                    s.data = MaterialData::Btf {
                        btf: btf.clone(),
                        tile_mm: tile(btf.meta.tile_mm),
                        rotation_deg,
                    };
                    s.file = Some(path.clone());
                }
            },
            Assignment::Lambert => {
                s.data = MaterialData::Lambert { albedo: Vec3::splat(DEFAULT_ALBEDO) };
                s.file = None;
            }
            Assignment::Ggx => {
                s.data = MaterialData::Ggx {
                    albedo: Vec3::splat(0.5),
                    roughness: 0.4,
                    f0: Vec3::splat(0.04),
                };
                s.file = None;
            }
            Assignment::Mirror => {
                s.data = MaterialData::Mirror;
                if s.mirror == Vec3::ZERO {
                    s.mirror = Vec3::splat(0.9);
                }
                s.file = None;
            }
        }
        self.materials_dirty = true;
    }

    /// Loads a material file into the library: `.spmm`, or a BTF (`.vbtf` or a Bonn format).
    /// Returns its library index.
    ///
    /// # Errors
    /// When the file cannot be read.
    pub fn load_material(&mut self, path: &Path) -> Result<usize> {
        if let Some(i) = self.library.iter().position(|l| l.path() == path) {
            return Ok(i);
        }
        let name = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
        let is_spmm = path.extension().is_some_and(|e| e.eq_ignore_ascii_case("spmm"));
        let item = if is_spmm {
            LibraryItem::Spmm { path: path.into(), model: self.cache.spmm(&name, path)? }
        } else {
            LibraryItem::Btf { path: path.into(), btf: self.cache.btf(&name, path)? }
        };
        self.library.push(item);
        Ok(self.library.len() - 1)
    }

    /// Adds a mesh file (`.obj`, `.gltf`, `.glb`) to the scene, or replaces all meshes with it
    /// (then frames it). Its material slots that the scene does not define get a grey
    /// Lambertian material.
    ///
    /// # Errors
    /// When the mesh cannot be loaded or the scene cannot be rebuilt.
    pub fn add_mesh(&mut self, path: &Path, replace: bool) -> Result<String> {
        let mesh = velvet_scene::load_mesh_file(path)?;
        let mut scene = self.scene.clone();
        if replace {
            scene.meshes.clear();
            scene.bindings.clear();
            scene.default_material = None;
            scene.materials.retain(|k, _| mesh.material_names.contains(k));
        }
        scene.meshes.push(MeshInstance::new(MeshSource::File(path.into())));
        for name in &mesh.material_names {
            if scene.resolve_slot(name).is_none() {
                scene.set_material(name, Material::lambert(Vec3::splat(DEFAULT_ALBEDO)));
            }
        }
        let geometry = SceneGeometry::build(&scene)?;
        let mut old: Vec<Slot> = std::mem::take(&mut self.slots);
        let mut slots = Vec::with_capacity(geometry.materials.len());
        for (name, m) in &geometry.materials {
            match old.iter().position(|s| s.name == *name) {
                Some(i) => slots.push(old.swap_remove(i)),
                None => {
                    let r = velvet_gpu::resolve_materials(
                        &[(name.clone(), m.clone())],
                        &mut self.cache,
                    )?;
                    slots.extend(r.into_iter().map(|r| Slot::from_resolved(r, None)));
                }
            }
        }
        let camera = if replace {
            let mut c = CameraController::new(self.controller.camera(), geometry.bounds);
            c.frame_bounds(geometry.bounds, self.settings.aspect());
            c.camera()
        } else {
            self.controller.camera()
        };
        let main = Renderer::new(
            &self.ctx,
            &geometry,
            &slots.iter().map(Slot::resolved).collect::<Vec<_>>(),
            camera,
            &self.lights,
            self.ambient,
            self.settings,
            RendererOptions { tone_map: self.tone_map, ..self.renderer_opts },
        )?;
        if replace || bounds_radius(geometry.bounds) != bounds_radius(self.geometry.bounds) {
            let mode = self.controller.mode;
            let fov = self.controller.fov_y_deg();
            self.controller = CameraController::new(camera, geometry.bounds);
            self.controller.mode = mode;
            self.controller.set_fov_y_deg(fov);
        }
        scene.camera = camera;
        self.scene = scene;
        self.geometry = geometry;
        self.slots = slots;
        self.main = main;
        self.second = None;
        self.selected_mesh = None;
        self.selected_slot = None;
        self.version += 1;
        Ok(format!(
            "{} {} ({} triangles, slots: {})",
            if replace { "replaced the meshes with" } else { "added" },
            path.display(),
            mesh.triangle_count(),
            mesh.material_names.join(", ")
        ))
    }

    /// Adds a light near the camera (a copy of the selected one, or a white one); selects it.
    pub fn add_light(&mut self) {
        let cam = self.controller.camera();
        let f = cam.frame(1.0);
        let r = self.controller.scene_radius();
        let light = match self.selected_light.and_then(|i| self.lights.get(i)) {
            Some(l) => PointLight { position: l.position + f.right * 0.1 * r, ..*l },
            None => PointLight {
                position: cam.target + (f.up - f.forward) * 0.5 * self.controller.distance(),
                color: Vec3::ONE,
                intensity: self.lights.first().map_or(1.0, |l| l.intensity),
            },
        };
        self.lights.push(light);
        self.selected_light = Some(self.lights.len() - 1);
    }

    /// Removes light `i`.
    pub fn remove_light(&mut self, i: usize) {
        if i < self.lights.len() {
            self.lights.remove(i);
            self.selected_light = match self.selected_light {
                Some(s) if s == i => None,
                Some(s) if s > i => Some(s - 1),
                s => s,
            };
        }
    }

    /// The slot and mesh seen at pixel `(px, py)` of the view (pixel units, top-left origin).
    pub fn pick(&self, px: f32, py: f32) -> Option<(usize, u32)> {
        let cam = self.controller.camera();
        let (w, h) = (self.settings.width, self.settings.height);
        let ray = cam.frame(self.settings.aspect()).pixel_ray(px, py, w, h);
        let hit = self.geometry.closest_hit(&ray)?;
        let tri = &self.geometry.triangles[hit.triangle as usize];
        let origin = self.geometry.origins[hit.triangle as usize];
        Some((tri.material as usize, origin.mesh))
    }

    /// Bounds of the selection (light, mesh), or of the whole scene.
    pub fn selection_bounds(&self) -> (Vec3, Vec3) {
        if let Some(l) = self.selected_light.and_then(|i| self.lights.get(i)) {
            let r = Vec3::splat(0.1 * self.controller.scene_radius());
            return (l.position - r, l.position + r);
        }
        if let Some(m) = self.selected_mesh {
            let mut lo = Vec3::splat(f32::INFINITY);
            let mut hi = Vec3::splat(f32::NEG_INFINITY);
            for (t, o) in self.geometry.triangles.iter().zip(&self.geometry.origins) {
                if o.mesh == m {
                    for p in t.positions() {
                        lo = lo.min(p);
                        hi = hi.max(p);
                    }
                }
            }
            if lo.cmple(hi).all() {
                return (lo, hi);
            }
        }
        self.geometry.bounds
    }

    /// Moves light `i` by a pointer drag of `delta_px` in the view.
    pub fn drag_light(&mut self, i: usize, delta_px: Vec2) {
        let view = Vec2::new(self.settings.width as f32, self.settings.height as f32);
        let cam = self.controller.camera();
        if let Some(l) = self.lights.get_mut(i) {
            l.position = crate::camera::move_in_view_plane(&cam, view, l.position, delta_px);
        }
    }

    /// How many raw BTFs for compare mode are loading, if any are.
    pub fn raw_loading(&self) -> Option<usize> {
        self.raw_loading.as_ref().map(|l| l.files.len())
    }

    /// Whether the raw BTF of every SPMM slot that has one is loaded. If not, starts loading
    /// those missing on a thread of their own (once), and takes them in once they are loaded.
    ///
    /// # Errors
    /// The first raw BTF that could not be loaded, naming its material and file.
    fn raw_twins_loaded(&mut self) -> Result<bool> {
        if let Some(l) = &self.raw_loading {
            let loaded = match l.rx.try_recv() {
                Ok(r) => r,
                Err(mpsc::TryRecvError::Empty) => return Ok(false),
                Err(mpsc::TryRecvError::Disconnected) => {
                    let (name, file) = l.files[0].clone();
                    Err(velvet_gpu::GpuError::Material {
                        name,
                        file,
                        message: "the raw BTF loader stopped before loading it".into(),
                    })
                }
            };
            self.raw_loading = None;
            for (file, btf) in loaded? {
                self.cache.insert_btf(&file, btf);
            }
        }
        let mut missing: Vec<(String, PathBuf)> = Vec::new();
        for s in &self.slots {
            if let (MaterialData::Spmm { .. }, Some(twin)) = (&s.data, &s.twin)
                && !self.cache.has_btf(twin)
                && !missing.iter().any(|(_, f)| f == twin)
            {
                missing.push((s.name.clone(), twin.clone()));
            }
        }
        if missing.is_empty() {
            return Ok(true);
        }
        let (tx, rx) = mpsc::channel();
        let files = missing.clone();
        std::thread::spawn(move || {
            let mut cache = MaterialCache::new();
            let loaded = missing
                .iter()
                .map(|(name, file)| cache.btf(name, file).map(|b| (file.clone(), b)))
                .collect();
            // The workspace may be gone meanwhile.
            let _ = tx.send(loaded);
        });
        self.raw_loading = Some(RawLoading { files, rx });
        Ok(false)
    }

    fn second_materials(&mut self, mode: CompareMode) -> Result<Vec<ResolvedMaterial>> {
        let mut out = Vec::with_capacity(self.slots.len());
        for s in &self.slots {
            let mut r = s.resolved();
            if mode == CompareMode::RawVsSpmm
                && let (MaterialData::Spmm { tile_mm, rotation_deg, .. }, Some(twin)) =
                    (&s.data, &s.twin)
            {
                let btf = self.cache.btf(&s.name, twin)?;
                r.data = MaterialData::Btf { btf, tile_mm: *tile_mm, rotation_deg: *rotation_deg };
                r.file = Some(twin.clone());
            }
            out.push(r);
        }
        Ok(out)
    }

    fn second_settings(&self, mode: CompareMode, k: u32) -> RenderSettings {
        let mut s = self.settings;
        if mode == CompareMode::Components {
            s.residual_components = Some(k);
        }
        s
    }

    /// Hands every change of camera, lights, settings, materials and compare mode to the
    /// renderers.
    ///
    /// # Errors
    /// When a renderer rejects a change (it keeps its previous state) or a raw BTF for compare
    /// mode cannot be loaded (compare mode is then turned off).
    pub fn sync(&mut self) -> Result<()> {
        // Compare renderer: created, replaced or dropped to match the mode.
        let want = self.compare.mode;
        let stale = match &self.second {
            None => want != CompareMode::Off,
            Some(s) => s.mode != want || self.materials_dirty,
        };
        if stale {
            self.second = None;
            // The raw BTFs load on a thread; until they are in, the view shows the SPMMs alone.
            let ready = match want {
                CompareMode::Off => false,
                CompareMode::RawVsSpmm => match self.raw_twins_loaded() {
                    Ok(ready) => ready,
                    Err(e) => {
                        self.compare.mode = CompareMode::Off;
                        return Err(e);
                    }
                },
                CompareMode::Components => true,
            };
            if ready {
                let materials = match self.second_materials(want) {
                    Ok(m) => m,
                    Err(e) => {
                        self.compare.mode = CompareMode::Off;
                        return Err(e);
                    }
                };
                let renderer = Renderer::new(
                    &self.ctx,
                    &self.geometry,
                    &materials,
                    self.controller.camera(),
                    &self.lights,
                    self.ambient,
                    self.second_settings(want, self.compare.k),
                    RendererOptions { tone_map: self.tone_map, ..self.renderer_opts },
                )?;
                self.second = Some(Second { renderer, mode: want, k: self.compare.k });
                self.main.restart();
            }
        }
        let camera: Camera = self.controller.camera();
        let settings = self.settings;
        let mut restart_both = false;
        if *self.main.camera() != camera {
            self.main.set_camera(camera)?;
            restart_both = true;
        }
        if self.main.lights() != self.lights.as_slice() {
            if self.main.lights().len() != self.lights.len() {
                self.version += 1;
            }
            self.main.set_lights(&self.lights);
            restart_both = true;
        }
        if self.main.ambient() != self.ambient {
            self.main.set_ambient(self.ambient);
            restart_both = true;
        }
        if *self.main.settings() != settings {
            self.main.set_settings(settings)?;
            self.version += 1;
            restart_both = true;
        }
        if self.main_tone_map != self.tone_map {
            self.main.set_tone_map(self.tone_map);
            self.main_tone_map = self.tone_map;
            self.retonemap = true;
        }
        if self.materials_dirty {
            self.main.set_materials(&self.slots.iter().map(Slot::resolved).collect::<Vec<_>>())?;
            self.materials_dirty = false;
            self.spmm_dirty.clear();
            self.version += 1;
            restart_both = true;
        }
        let dirty = std::mem::take(&mut self.spmm_dirty);
        for &i in &dirty {
            if let MaterialData::Spmm { model, residual, .. } = &self.slots[i].data {
                self.main.update_spmm(i, model, *residual)?;
                restart_both = true;
            }
        }
        if !dirty.is_empty() {
            self.version += 1;
        }
        let second_settings = self.second_settings(want, self.compare.k);
        if let Some(s) = &mut self.second {
            let r = &mut s.renderer;
            if *r.camera() != camera {
                r.set_camera(camera)?;
            }
            if r.lights() != self.lights.as_slice() {
                r.set_lights(&self.lights);
            }
            if r.ambient() != self.ambient {
                r.set_ambient(self.ambient);
            }
            if *r.settings() != second_settings {
                r.set_settings(second_settings)?;
                s.k = self.compare.k;
                restart_both = true;
            }
            r.set_tone_map(self.tone_map);
            for &i in &dirty {
                let slot = &self.slots[i];
                let raw = s.mode == CompareMode::RawVsSpmm && slot.twin.is_some();
                if let (MaterialData::Spmm { model, residual, .. }, false) = (&slot.data, raw) {
                    r.update_spmm(i, model, *residual)?;
                }
            }
            if restart_both {
                r.restart();
                self.main.restart();
            }
        }
        Ok(())
    }

    /// Encodes `frames` more frames of every renderer into `enc`.
    pub fn encode(&mut self, enc: &mut velvet_gpu::wgpu::CommandEncoder, frames: u32) {
        self.retonemap = false;
        self.main.encode(enc, frames, false);
        if let Some(s) = &mut self.second {
            s.renderer.encode(enc, frames, false);
        }
    }

    /// Renders one frame of every renderer now, with GPU timestamps of the main one (waits for
    /// the GPU).
    ///
    /// # Errors
    /// On a device failure.
    pub fn render_timed(&mut self) -> Result<FrameTimes> {
        self.retonemap = false;
        let t = self.main.render(1, true)?;
        if let Some(s) = &mut self.second {
            s.renderer.render(1, false)?;
        }
        Ok(t)
    }

    /// Counts one frame's rays (restarts the accumulation of every renderer).
    ///
    /// # Errors
    /// On a device failure.
    pub fn count_rays(&mut self) -> Result<GpuRayCounters> {
        let c = self.main.count_rays()?;
        if let Some(s) = &mut self.second {
            s.renderer.restart();
        }
        Ok(c)
    }

    /// The displayed image, RGBA8 sRGB rows top to bottom: in compare mode the left part of the
    /// compare renderer's and the right part of the main renderer's, split at the divider.
    ///
    /// # Errors
    /// On a device failure.
    pub fn image(&self) -> Result<(u32, u32, Vec<u8>)> {
        let (w, h) = (self.settings.width, self.settings.height);
        let mut right = self.main.read_rgba8()?;
        if let Some(s) = &self.second {
            let left = s.renderer.read_rgba8()?;
            let split = self.divider_px() as usize;
            for y in 0..h as usize {
                let row = y * w as usize * 4;
                right[row..row + split * 4].copy_from_slice(&left[row..row + split * 4]);
            }
        }
        Ok((w, h, right))
    }

    /// The divider's column in pixels (0 outside compare mode).
    pub fn divider_px(&self) -> u32 {
        if self.second.is_none() {
            return 0;
        }
        (self.compare.divider.clamp(0.0, 1.0) * self.settings.width as f32).round() as u32
    }
}

/// Slot name -> raw BTF file of a scene's BTF materials.
fn twin_files(twin: Option<&Scene>) -> Vec<(String, PathBuf)> {
    let Some(t) = twin else { return Vec::new() };
    t.materials
        .iter()
        .filter_map(|(name, m)| match &m.kind {
            MaterialKind::Btf { file, .. } => Some((name.clone(), file.clone())),
            _ => None,
        })
        .collect()
}

/// Whether two paths name the same file.
fn same_file(a: &Path, b: &Path) -> bool {
    match (a.canonicalize(), b.canonicalize()) {
        (Ok(x), Ok(y)) => x == y,
        _ => a == b,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use velvet_gpu::ContextOptions;
    use velvet_scene::BuiltinScene;

    /// The GPU, or `None` (skip) outside CI when there is none.
    fn context() -> Option<GpuContext> {
        velvet_gpu::context_or_skip(&ContextOptions::default())
    }

    const SIZE: (u32, u32) = (32, 24);

    fn workspace(ctx: &GpuContext, which: BuiltinScene) -> Workspace {
        let render =
            RenderSettings { width: SIZE.0, height: SIZE.1, frames: 2, ..Default::default() };
        let scene = which.scene(render).unwrap();
        let prepared = PreparedScene::new(scene.clone(), &mut MaterialCache::new()).unwrap();
        let loaded = LoadedScene { spec: which.to_string(), scene, raw_twin: None };
        let opts = RendererOptions { seed: 3, ..Default::default() };
        Workspace::new(ctx, loaded, prepared, SIZE, opts).unwrap()
    }

    fn render(ws: &mut Workspace, frames: u32) -> Vec<u8> {
        ws.sync().unwrap();
        for _ in 0..frames {
            ws.render_timed().unwrap();
        }
        ws.image().unwrap().2
    }

    #[test]
    fn spmm_edits_upload_like_a_full_repack() {
        let Some(ctx) = context() else { return };
        let dir = tempfile::tempdir().unwrap();
        let src = dir.path().join("m.spmm");
        velvet_spmm::format::write(&src, &crate::edit::tests::test_spmm(7)).unwrap();
        let plane = BuiltinScene::Plane { tilt_deg: 30.0 };

        let mut a = workspace(&ctx, plane);
        let slot = a.slots.iter().position(|s| s.name == "spmm0").unwrap();
        let lib = a.load_material(&src).unwrap();
        a.assign(slot, Assignment::Library(lib));
        let before = render(&mut a, 2);
        let e = a.slots[slot].edit.as_mut().unwrap();
        e.edit.family_mut(LobeModel::BlinnPhong).weight = 3.0;
        e.edit.family_mut(LobeModel::Lambertian).tint = [0.2, 1.0, 0.5];
        e.edit.family_mut(LobeModel::Ward).tilt = 1.5;
        e.edit.residual = false;
        a.edit_changed(slot).unwrap();
        let edited = render(&mut a, 2);
        assert_ne!(before, edited, "the edit shows");
        assert_eq!(a.frames_accumulated(), 2, "the edit restarted the accumulation");

        // The same edit saved, loaded into a fresh workspace and packed whole.
        let e = a.slots[slot].edit.as_mut().unwrap();
        e.save_path = dir.path().join("m-edited.spmm").display().to_string();
        let msg = a.save_edit(slot).unwrap();
        assert!(msg.starts_with("saved"), "{msg}");
        let mut b = workspace(&ctx, plane);
        let lib = b.load_material(&dir.path().join("m-edited.spmm")).unwrap();
        b.assign(slot, Assignment::Library(lib));
        let b_slot = b.slots[slot].edit.as_mut().unwrap();
        b_slot.edit.residual = false;
        b.edit_changed(slot).unwrap();
        assert_eq!(render(&mut b, 2), edited, "update_spmm equals a full re-pack");

        // Reset returns to the unedited image; saving over the source needs a second press.
        a.reset_edit(slot);
        assert_eq!(render(&mut a, 2), before);
        let e = a.slots[slot].edit.as_mut().unwrap();
        e.save_path = src.display().to_string();
        let src_bytes = std::fs::read(&src).unwrap();
        let msg = a.save_edit(slot).unwrap();
        assert!(msg.contains("loaded source file"), "{msg}");
        assert_eq!(std::fs::read(&src).unwrap(), src_bytes);
    }

    #[test]
    fn compare_mode_shows_both_settings_side_by_side() {
        let Some(ctx) = context() else { return };
        let dir = tempfile::tempdir().unwrap();
        let src = dir.path().join("m.spmm");
        velvet_spmm::format::write(&src, &crate::edit::tests::test_spmm(8)).unwrap();
        let plane = BuiltinScene::Plane { tilt_deg: 20.0 };
        let setup = |k: Option<u32>| {
            let mut ws = workspace(&ctx, plane);
            let lib = ws.load_material(&src).unwrap();
            ws.assign(0, Assignment::Library(lib));
            ws.settings.residual_components = k;
            ws
        };
        let all = render(&mut setup(None), 2);
        let none = render(&mut setup(Some(0)), 2);
        assert_ne!(all, none, "the residual components change the image");

        let mut ws = setup(None);
        ws.compare = Compare { mode: CompareMode::Components, divider: 0.25, k: 0 };
        let split = render(&mut ws, 2);
        assert!(ws.compare_renderer().is_some());
        let w = SIZE.0 as usize;
        let cut = ws.divider_px() as usize;
        assert_eq!(cut, 8);
        for y in 0..SIZE.1 as usize {
            let row =
                |img: &[u8], a: usize, b: usize| img[(y * w + a) * 4..(y * w + b) * 4].to_vec();
            assert_eq!(row(&split, 0, cut), row(&none, 0, cut), "left: K = 0");
            assert_eq!(row(&split, cut, w), row(&all, cut, w), "right: all components");
        }
        // Camera moves reach both halves and restart both.
        ws.controller.orbit(Vec2::new(30.0, 0.0));
        ws.sync().unwrap();
        assert_eq!(ws.frames_accumulated(), 0);
        assert_eq!(ws.compare_renderer().unwrap().frames_accumulated(), 0);
        ws.compare.mode = CompareMode::Off;
        ws.sync().unwrap();
        assert!(ws.compare_renderer().is_none());
        assert_eq!(ws.divider_px(), 0);
    }

    /// Syncs until the compare renderer exists or `sync` fails, for at most a minute.
    fn sync_until_compared(ws: &mut Workspace) -> Result<()> {
        let start = std::time::Instant::now();
        while ws.compare_renderer().is_none() {
            ws.sync()?;
            assert!(start.elapsed().as_secs() < 60, "the raw BTF never arrived");
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        Ok(())
    }

    #[test]
    fn raw_btfs_for_compare_mode_load_off_the_interface_thread() {
        let Some(ctx) = context() else { return };
        let dir = tempfile::tempdir().unwrap();
        // A small generated BTF, and an SPMM that names it as its source.
        let sampling = |n: usize| {
            let a: Vec<[f32; 2]> =
                (0..n).map(|i| [(i as f32 * 11.0).to_radians(), i as f32 * 1.7]).collect();
            velvet_btf::Sampling::from_angles(&a).unwrap()
        };
        let opts = velvet_btf::generate::GenerateOptions {
            size: 8,
            views: sampling(5),
            lights: sampling(6),
            spp: 1,
            ..Default::default()
        };
        let btf = velvet_btf::generate::generate(
            velvet_btf::generate::MaterialKind::Wool,
            &opts,
            &|_, _| {},
        )
        .unwrap();
        velvet_btf::vbtf::write(&dir.path().join("m.vbtf"), &btf).unwrap();
        let mut model = crate::edit::tests::test_spmm(9);
        model.meta_mut().source = "m.vbtf".into();
        let src = dir.path().join("m.spmm");
        velvet_spmm::format::write(&src, &model).unwrap();
        let plane = BuiltinScene::Plane { tilt_deg: 20.0 };
        let setup = || {
            let mut ws = workspace(&ctx, plane);
            let lib = ws.load_material(&src).unwrap();
            ws.assign(0, Assignment::Library(lib));
            assert!(ws.has_raw_twins());
            ws
        };

        let mut ws = setup();
        ws.compare = Compare { mode: CompareMode::RawVsSpmm, divider: 0.5, k: 0 };
        ws.sync().unwrap();
        // The first sync starts the load and returns: the view shows the SPMM alone meanwhile.
        assert_eq!(ws.raw_loading(), Some(1));
        assert!(ws.compare_renderer().is_none());
        sync_until_compared(&mut ws).unwrap();
        assert_eq!(ws.raw_loading(), None);
        assert_eq!(ws.compare.mode, CompareMode::RawVsSpmm);
        let split = render(&mut ws, 2);
        assert!(ws.divider_px() > 0);
        // The loaded BTF stays: off and on again compares at once.
        ws.compare.mode = CompareMode::Off;
        ws.sync().unwrap();
        ws.compare.mode = CompareMode::RawVsSpmm;
        ws.sync().unwrap();
        assert_eq!(ws.raw_loading(), None);
        assert!(ws.compare_renderer().is_some());
        assert_eq!(render(&mut ws, 2), split);

        // A raw BTF that cannot be read: compare mode turns off, the error names the file.
        std::fs::write(dir.path().join("m.vbtf"), b"not a BTF").unwrap();
        let mut ws = setup();
        ws.compare = Compare { mode: CompareMode::RawVsSpmm, divider: 0.5, k: 0 };
        let err = sync_until_compared(&mut ws).unwrap_err().to_string();
        assert!(err.contains("m.vbtf"), "{err}");
        assert_eq!(ws.compare.mode, CompareMode::Off);
        assert_eq!(ws.raw_loading(), None);
        assert!(ws.compare_renderer().is_none());
        ws.sync().unwrap();
    }

    #[test]
    fn a_tone_map_change_after_convergence_shows_with_one_more_frame() {
        let Some(ctx) = context() else { return };
        let mut ws = workspace(&ctx, BuiltinScene::Cornell);
        ws.max_samples = 2;
        let neutral = render(&mut ws, 2);
        assert_eq!(ws.frames_wanted(), 0);
        ws.tone_map = ToneMap::Clamp;
        ws.sync().unwrap();
        assert_eq!(ws.frames_wanted(), 1, "no restart, one frame to re-tone-map");
        let clamped = render(&mut ws, 1);
        assert_eq!(ws.frames_accumulated(), 3);
        assert_eq!(ws.frames_wanted(), 0);
        assert_ne!(neutral, clamped);
    }

    #[test]
    fn dropped_meshes_replace_or_add_with_default_materials() {
        let Some(ctx) = context() else { return };
        let dir = tempfile::tempdir().unwrap();
        let obj = dir.path().join("quad.obj");
        std::fs::write(
            &obj,
            "v -1 -1 0\nv 1 -1 0\nv 1 1 0\nv -1 1 0\nusemtl upper\nf 1 3 2\nf 1 4 3\n",
        )
        .unwrap();
        let mut ws = workspace(&ctx, BuiltinScene::Cornell);
        let slots_before = ws.slots.len();
        let msg = ws.add_mesh(&obj, false).unwrap();
        assert!(msg.contains("added") && msg.contains("upper"), "{msg}");
        assert_eq!(ws.scene.meshes.len(), 8);
        assert_eq!(ws.slots.len(), slots_before + 1);
        let upper = ws.slots.iter().find(|s| s.name == "upper").unwrap();
        assert!(
            matches!(upper.data, MaterialData::Lambert { albedo } if albedo == Vec3::splat(DEFAULT_ALBEDO))
        );
        render(&mut ws, 1);

        let msg = ws.add_mesh(&obj, true).unwrap();
        assert!(msg.contains("replaced"), "{msg}");
        assert_eq!(ws.scene.meshes.len(), 1);
        assert_eq!(ws.geometry.triangles.len(), 2);
        assert_eq!(ws.slots.iter().map(|s| s.name.as_str()).collect::<Vec<_>>(), ["upper"]);
        // The new mesh is framed: its centre is the target and the middle pixel sees it.
        assert!(ws.controller.target().length() < 1e-5, "{}", ws.controller.target());
        let (w, h) = (SIZE.0 as f32, SIZE.1 as f32);
        assert_eq!(ws.pick(0.5 * w, 0.5 * h).map(|(s, _)| s), Some(0));
        render(&mut ws, 1);
        assert!(ws.add_mesh(&dir.path().join("missing.obj"), false).is_err());
        assert_eq!(ws.geometry.triangles.len(), 2, "a failed drop changes nothing");
    }
}
