//! The sweeps: scenes built for each point, frames timed, rays counted.

use std::collections::{BTreeMap, HashMap};
use std::sync::Arc;

use anyhow::{Context, Result};
use glam::{Vec2, Vec3};
use serde_json::{Value, json};
use velvet_btf::generate::MaterialKind;
use velvet_gpu::material::max_components;
use velvet_gpu::{
    GpuContext, MaterialCache, MaterialData, PreparedScene, Renderer, ResolvedMaterial,
};
use velvet_scene::{
    BuiltinScene, Material, MeshInstance, MeshSource, PointLight, RenderSettings, Scene, Shape,
    Transform,
};
use velvet_spmm::model::Spmm;

use velvet_viewer::LoadedScene;
use velvet_viewer::headless::{self, HeadlessOptions, Interface, Motion};

use crate::bench::output::print_point;
use crate::bench::record::{Counts, Point, Spread};
use crate::bench::{LightLayout, Options};
use crate::cmd::demo::DEMO_MATERIALS;
use crate::scenes::{DemoMaterials, load_scene};

/// Height of the coverage sweep's SPMM strip above its Lambertian background, metres (the
/// camera is 0.15 m above the background).
pub const STRIP_HEIGHT: f32 = 0.002;

/// How the spheres of the spmms sweep get their materials.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SpmmVariant {
    /// The same spheres at every N (as many as the sweep's largest N), sphere i bound to GPU
    /// copy i % N of the wool SPMM: N distinct SPMMs in GPU memory, nothing else changes.
    Distinct,
    /// N spheres, sphere i: demo material i % 4, each sphere its own GPU copy.
    Cycle,
    /// N spheres, each its own GPU copy of the wool SPMM (copies and smaller spheres together).
    Same,
    /// Every sphere Lambertian: the same geometry and rays without SPMMs (the baseline the
    /// SPMM shading cost is measured against).
    Lambert,
}

impl SpmmVariant {
    pub fn name(self) -> &'static str {
        match self {
            SpmmVariant::Distinct => "distinct",
            SpmmVariant::Cycle => "cycle",
            SpmmVariant::Same => "same",
            SpmmVariant::Lambert => "lambert",
        }
    }
}

/// What identifies a point before it is measured.
#[derive(Clone, Debug)]
pub struct Base {
    pub sweep: &'static str,
    pub scene: String,
    pub label: String,
    pub params: BTreeMap<String, Value>,
}

impl Base {
    /// This point at render settings `s`, nothing measured yet.
    pub fn point(self, s: &RenderSettings) -> Point {
        Point {
            sweep: self.sweep.to_string(),
            scene: self.scene,
            label: self.label,
            params: self.params,
            width: s.width,
            height: s.height,
            specular_depth: s.specular_depth,
            ambient_occlusion: s.ambient_occlusion,
            components: s.residual_components,
            frames: 0,
            warmup: 0,
            timing: String::new(),
            gpu_ms: None,
            wall_ms: None,
            counts: None,
            rays_per_s: None,
            spmm_evals_per_s: None,
            material_bytes: None,
            warmup_spent_ms: None,
            settled: None,
            extra: BTreeMap::new(),
            note: None,
            skipped: None,
        }
    }

    pub fn new(sweep: &'static str, scene: &str, label: String, params: &[(&str, Value)]) -> Base {
        Base {
            sweep,
            scene: scene.to_string(),
            label,
            params: params.iter().map(|(k, v)| (k.to_string(), v.clone())).collect(),
        }
    }
}

/// `n` point lights around `existing` (deterministic): light j starts from existing light
/// j mod e; the first e keep their positions, later rounds sit on a Vogel spiral in the
/// horizontal plane about it, of radius up to a quarter of its distance to `centre`. Each gets
/// its source light's intensity divided by the number of rounds, so whole rounds keep the
/// scene's total intensity.
pub fn lights_around(existing: &[PointLight], n: usize, centre: Vec3) -> Vec<PointLight> {
    let fallback = [PointLight { position: centre + Vec3::Y, color: Vec3::ONE, intensity: 1.0 }];
    let base = if existing.is_empty() { &fallback[..] } else { existing };
    let e = base.len();
    let rounds = n.div_ceil(e).max(1) as f32;
    let golden = std::f32::consts::PI * (3.0 - 5f32.sqrt());
    (0..n)
        .map(|j| {
            let b = base[j % e];
            let round = j / e;
            let mut position = b.position;
            if round > 0 {
                let radius = 0.25 * (b.position - centre).length() * (round as f32 / 16.0).sqrt();
                let angle = golden * round as f32 + (j % e) as f32 * std::f32::consts::FRAC_PI_2;
                position += radius * Vec3::new(angle.cos(), 0.0, angle.sin());
            }
            PointLight { position, color: b.color, intensity: b.intensity / rounds }
        })
        .collect()
}

/// The coverage sweep's scene: the built-in plane's view straight down onto a Lambertian
/// background (slot `background`), and, unless `fraction` is 0, a quad `STRIP_HEIGHT` above it
/// (slot `spmm0`, bound to `strip`) covering the image from its left edge to `fraction` of its
/// width, full height (the view is perpendicular to the quad, so that is `fraction` of the
/// pixels).
pub fn coverage_scene(
    render: RenderSettings,
    fraction: f64,
    strip: Option<Material>,
) -> Result<Scene> {
    let mut s = BuiltinScene::Plane { tilt_deg: 0.0 }.scene(render)?;
    for m in &mut s.meshes {
        m.material = Some("background".into());
    }
    s.materials.clear();
    s.materials.insert("background".into(), Material::lambert(Vec3::splat(0.5)));
    let f = fraction.clamp(0.0, 1.0) as f32;
    if f > 0.0 {
        let frame = s.camera.frame(render.aspect());
        let at = |x: f32, y: f32| {
            let d = frame.direction(Vec2::new(x, y));
            frame.origin + d * ((STRIP_HEIGHT - frame.origin.y) / d.y)
        };
        // Image corners on the strip's plane (image right = +x, image up = -z).
        let (left, right) = (at(-1.0, 0.0).x, at(1.0, 0.0).x);
        let (top, bottom) = (at(0.0, 1.0).z, at(0.0, -1.0).z);
        let width = right - left;
        let margin = 0.05 * width;
        let x0 = left - margin;
        let x1 = if f >= 1.0 { right + margin } else { left + f * width };
        let (z0, z1) = (top.min(bottom) - margin, top.max(bottom) + margin);
        s.meshes.push(MeshInstance {
            source: MeshSource::Shape(Shape::Quad { size: Vec2::new(x1 - x0, z1 - z0) }),
            transform: Transform::from_translation(Vec3::new(
                0.5 * (x0 + x1),
                STRIP_HEIGHT,
                0.5 * (z0 + z1),
            )),
            material: Some("spmm0".into()),
        });
        s.materials.insert("spmm0".into(), strip.unwrap_or(Material::lambert(Vec3::splat(0.6))));
    }
    s.validate()?;
    Ok(s)
}

/// Runs the sweeps, collecting points.
pub struct Runner<'a> {
    pub ctx: &'a GpuContext,
    pub opts: &'a Options,
    pub cache: MaterialCache,
    pub points: Vec<Point>,
    pub notes: Vec<String>,
}

impl std::fmt::Debug for Runner<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Runner").field("points", &self.points.len()).finish_non_exhaustive()
    }
}

/// Binds SPMM slot `spmm{k}` of `materials` to GPU copy `group(k)` of its model: slots of one
/// group share one copy of the data, different groups get separate copies (packing shares the
/// data of slots bound to one loaded model).
fn gpu_copies(materials: &mut [ResolvedMaterial], group: impl Fn(usize) -> usize) {
    let mut copies: HashMap<(usize, usize), Arc<Spmm>> = HashMap::new();
    for m in materials {
        let Some(k) = m.name.strip_prefix("spmm").and_then(|s| s.parse::<usize>().ok()) else {
            continue;
        };
        if let MaterialData::Spmm { model, .. } = &mut m.data {
            let key = (Arc::as_ptr(model) as usize, group(k));
            *model = copies.entry(key).or_insert_with(|| Arc::new((**model).clone())).clone();
        }
    }
}

fn settings(size: (u32, u32)) -> RenderSettings {
    RenderSettings { width: size.0, height: size.1, ..Default::default() }
}

impl<'a> Runner<'a> {
    pub fn new(ctx: &'a GpuContext, opts: &'a Options) -> Runner<'a> {
        Runner { ctx, opts, cache: MaterialCache::new(), points: Vec::new(), notes: Vec::new() }
    }

    fn note(&mut self, n: String) {
        if !self.notes.contains(&n) {
            eprintln!("note: {n}");
            self.notes.push(n);
        }
    }

    /// A built-in scene (with the demo materials unless placeholders) or a scene file, at
    /// `size`.
    fn scene(&self, spec: &str, size: (u32, u32)) -> Result<Scene> {
        self.scene_with(spec, size, DemoMaterials::Spmm)
    }

    /// [`Runner::scene`] with `materials` (placeholders whatever it says under
    /// `--placeholders`).
    fn scene_with(&self, spec: &str, size: (u32, u32), materials: DemoMaterials) -> Result<Scene> {
        let materials =
            if self.opts.placeholders { DemoMaterials::Placeholders } else { materials };
        let (mut scene, _) = load_scene(spec, settings(size), &self.opts.demo, materials)?;
        (scene.render.width, scene.render.height) = size;
        scene.render.validate()?;
        Ok(scene)
    }

    fn prepare(&mut self, scene: Scene) -> Result<PreparedScene> {
        Ok(PreparedScene::new(scene, &mut self.cache)?)
    }

    fn renderer(&self, prepared: &PreparedScene) -> velvet_gpu::Result<Renderer> {
        Renderer::for_scene(self.ctx, prepared, self.opts.renderer)
    }

    /// Records a point that could not be measured.
    fn skip(&mut self, base: Base, s: RenderSettings, why: String) {
        eprintln!("skipped {} {} {}: {why}", base.sweep, base.scene, base.label);
        let p = Point { skipped: Some(why), ..base.point(&s) };
        print_point(&p);
        self.points.push(p);
    }

    /// Warm-up frames (at least `--warmup`, for at least `--warmup-ms`), then timed batches
    /// until their medians settle ([`settled`], at most `--settle-ms`), then the timed frames in
    /// batches and one counting frame; records and prints the point and returns its index.
    fn measure(&mut self, r: &mut Renderer, base: Base) -> Result<usize> {
        let o = self.opts;
        let ts = self.ctx.timestamps;
        let start = std::time::Instant::now();
        let elapsed_ms = || start.elapsed().as_secs_f64() * 1e3;
        if o.warmup > 0 {
            r.render(o.warmup, false)?;
        }
        // Until the GPU has worked long enough to leave its idle clocks.
        while o.warmup > 0 && elapsed_ms() < o.warmup_ms {
            r.render(o.warmup.max(o.batch), false)?;
        }
        // Until consecutive batches agree: a GPU whose clocks are still ramping up after an
        // idle gap gives batches that keep getting faster.
        let mut settled = None;
        if o.warmup > 0 && o.settle_ms > 0.0 {
            let limit = elapsed_ms() + o.settle_ms;
            let mut medians = Vec::new();
            settled = Some(false);
            while elapsed_ms() < limit {
                let n = o.batch.max(super::SETTLE_MIN_BATCH);
                let t = r.render(n, ts)?;
                let per_frame = [t.wall.as_secs_f64() * 1e3 / n as f64];
                let samples =
                    if ts && !t.trace_ms.is_empty() { &t.trace_ms[..] } else { &per_frame };
                medians.extend(Spread::of(samples).map(|s| s.median));
                if super::settled(&medians) {
                    settled = Some(true);
                    break;
                }
            }
            if settled == Some(false) {
                self.note(format!(
                    "{} {} {}: the frame time had not settled after {:.0} ms of settling \
                     batches (last medians {})",
                    base.sweep,
                    base.scene,
                    base.label,
                    o.settle_ms,
                    medians
                        .iter()
                        .rev()
                        .take(super::SETTLE_BATCHES)
                        .rev()
                        .map(|m| format!("{m:.3}"))
                        .collect::<Vec<_>>()
                        .join(", ")
                ));
            }
        }
        let warmup_spent_ms = (o.warmup > 0).then(elapsed_ms);
        // The timed frames: GPU times per frame, wall times per frame of each batch.
        let time = |r: &mut Renderer| -> Result<(Vec<f64>, Vec<f64>)> {
            let (mut gpu, mut wall) = (Vec::new(), Vec::new());
            let mut left = o.frames;
            while left > 0 {
                let n = left.min(o.batch);
                let t = r.render(n, ts)?;
                gpu.extend(t.trace_ms);
                wall.push(t.wall.as_secs_f64() * 1e3 / n as f64);
                left -= n;
            }
            Ok((gpu, wall))
        };
        let spread = |t: &(Vec<f64>, Vec<f64>)| Spread::of(if ts { &t.0 } else { &t.1 });
        // Frames of two speeds (a GPU slowed for part of the series, whatever the cause) are
        // timed again, and the series least spread kept.
        let mut timed = time(r)?;
        let mut gpu_ms = spread(&timed);
        let mut retimed = 0;
        while retimed < super::RETIMES && gpu_ms.as_ref().is_some_and(super::disturbed) {
            let again = time(r)?;
            let again_ms = spread(&again);
            retimed += 1;
            let iqr = |g: &Option<Spread>| g.as_ref().map_or(f64::INFINITY, Spread::relative_iqr);
            if iqr(&again_ms) < iqr(&gpu_ms) {
                (timed, gpu_ms) = (again, again_ms);
            }
        }
        let (_, wall) = &timed;
        if retimed > 0 {
            self.note(format!(
                "{} {} {}: frames of two speeds (interquartile range over {:.0} % of the first \
                 quartile), timed {} times, the least spread series kept (interquartile range \
                 {:.0} %)",
                base.sweep,
                base.scene,
                base.label,
                100.0 * super::DISTURBED_IQR,
                retimed + 1,
                gpu_ms.as_ref().map_or(0.0, |g| 100.0 * g.relative_iqr())
            ));
        }
        let counts: Counts = r.count_rays()?.into();
        let per_s = |n: u64| {
            gpu_ms.as_ref().filter(|g| g.median > 0.0).map(|g| n as f64 / (g.median * 1e-3))
        };
        let s = *r.settings();
        let p = Point {
            frames: o.frames,
            warmup: o.warmup,
            timing: if ts { "gpu-timestamps" } else { "wall-clock" }.to_string(),
            rays_per_s: per_s(counts.rays),
            spmm_evals_per_s: per_s(counts.spmm_evals),
            gpu_ms,
            wall_ms: Spread::of(wall),
            counts: Some(counts),
            material_bytes: Some(r.material_bytes()),
            warmup_spent_ms,
            settled,
            extra: (retimed > 0)
                .then(|| ("retimed".to_string(), retimed as f64))
                .into_iter()
                .collect(),
            ..base.point(&s)
        };
        print_point(&p);
        self.points.push(p);
        Ok(self.points.len() - 1)
    }

    /// Frame time against the number of point lights, per scene: 0 (primary rays only) and
    /// the requested counts, placed by [`lights_around`]. Direct lighting only (no AO, no
    /// specular rays): with no light the frame does no shading work at all, so T(1) - T(0) is
    /// the whole shading cost of the first light, light-independent work included, and each
    /// added light shows what it costs on top.
    pub fn lights(&mut self, size: (u32, u32)) -> Result<()> {
        let opts = self.opts;
        for spec in &opts.scenes {
            let mut scene = self.scene(spec, size)?;
            scene.render.ambient_occlusion = false;
            scene.render.specular_depth = 0;
            let existing = match opts.light_layout {
                LightLayout::Key => scene.lights[..scene.lights.len().min(1)].to_vec(),
                LightLayout::Scene => scene.lights.clone(),
            };
            let prepared = self.prepare(scene)?;
            let (lo, hi) = prepared.geometry.bounds;
            let centre = 0.5 * (lo + hi);
            let mut r = self.renderer(&prepared)?;
            for &n in &opts.light_counts {
                r.set_lights(&lights_around(&existing, n as usize, centre));
                let base = Base::new(
                    "lights",
                    spec,
                    format!("{n} light{}", if n == 1 { "" } else { "s" }),
                    &[("lights", json!(n))],
                );
                self.measure(&mut r, base)?;
            }
        }
        let layout = match opts.light_layout {
            LightLayout::Key => {
                "every light starts from the scene's first light: the first sits there, the \
                 others on a spiral around it, with 1/n of its intensity each"
            }
            LightLayout::Scene => {
                "light j starts from the scene's light j mod e (e lights); later rounds sit on \
                 a spiral around it; whole rounds keep the scene's total intensity"
            }
        };
        self.note(format!(
            "lights sweep: direct lighting only (no AO, no specular rays; with no light no \
             shading work is done); layout `{}`: {layout}",
            opts.light_layout.name()
        ));
        Ok(())
    }

    /// Frame time against the number of distinct SPMMs at constant SPMM coverage: the same
    /// spheres bound to N distinct GPU copies (variant `distinct`), and `spheres:N` with every
    /// sphere its own copy (`cycle`, `same`), with the Lambertian spheres as their baseline.
    pub fn spmms(&mut self, size: (u32, u32)) -> Result<()> {
        let opts = self.opts;
        let variants: &[SpmmVariant] = if opts.placeholders {
            &[SpmmVariant::Lambert]
        } else {
            &[SpmmVariant::Distinct, SpmmVariant::Cycle, SpmmVariant::Same, SpmmVariant::Lambert]
        };
        let max_binding = self.ctx.max_binding_bytes();
        let spheres = opts.spmm_counts.iter().copied().max().unwrap_or(1);
        for &variant in variants {
            for &n in &opts.spmm_counts {
                let spec = match variant {
                    SpmmVariant::Distinct => format!("spheres:{spheres}"),
                    _ => format!("spheres:{n}"),
                };
                let label = match variant {
                    SpmmVariant::Distinct => format!("{spheres} spheres, {n} SPMMs (distinct)"),
                    _ => {
                        format!("{n} sphere{} ({})", if n == 1 { "" } else { "s" }, variant.name())
                    }
                };
                let base = Base::new(
                    "spmms",
                    &spec,
                    label,
                    &[("spmms", json!(n)), ("variant", json!(variant.name()))],
                );
                let materials = match variant {
                    SpmmVariant::Lambert => DemoMaterials::Placeholders,
                    _ => DemoMaterials::Spmm,
                };
                let mut scene = match self.scene_with(&spec, size, materials) {
                    Ok(s) => s,
                    Err(e) => {
                        self.skip(base, settings(size), format!("{e:#}"));
                        continue;
                    }
                };
                if matches!(variant, SpmmVariant::Same | SpmmVariant::Distinct) {
                    let wool = opts.demo.material(MaterialKind::Wool, false)?;
                    let slots = if variant == SpmmVariant::Distinct { spheres } else { n };
                    for k in 0..slots {
                        scene.set_material(&format!("spmm{k}"), wool.clone());
                    }
                }
                let mut prepared = self.prepare(scene)?;
                match variant {
                    SpmmVariant::Distinct => {
                        gpu_copies(&mut prepared.materials, |k| k % n as usize);
                    }
                    SpmmVariant::Cycle | SpmmVariant::Same => {
                        gpu_copies(&mut prepared.materials, |k| k);
                    }
                    SpmmVariant::Lambert => {}
                }
                let mut r = self.renderer(&prepared)?;
                let i = self.measure(&mut r, base)?;
                let (distinct, copies) = match variant {
                    SpmmVariant::Distinct => (1, n),
                    SpmmVariant::Cycle => (n.min(DEMO_MATERIALS.len() as u32), n),
                    SpmmVariant::Same => (1, n),
                    SpmmVariant::Lambert => (0, 0),
                };
                let p = &mut self.points[i];
                p.extra.insert("gpu_copies".into(), copies as f64);
                p.extra.insert("distinct_models".into(), distinct as f64);
                let bytes = p.material_bytes.unwrap_or(0);
                p.extra.insert("heap_bindings_at_least".into(), bytes.div_ceil(max_binding) as f64);
                let spmms = if n == 1 { "1 SPMM".to_string() } else { format!("{n} SPMMs") };
                let split = if bytes > max_binding {
                    format!(
                        "; the heap ({} MiB) exceeds the {} MiB binding limit and is split",
                        bytes >> 20,
                        max_binding >> 20
                    )
                } else {
                    String::new()
                };
                p.note = Some(match variant {
                    SpmmVariant::Distinct => format!(
                        "{spheres} spheres, sphere i bound to GPU copy i % {n} of wool: \
                         {spmms} in GPU memory{split}"
                    ),
                    SpmmVariant::Cycle => format!(
                        "sphere i has demo material i % 4 ({distinct} distinct of 4), each \
                         sphere its own GPU copy: {spmms} in GPU memory{split}"
                    ),
                    SpmmVariant::Same => {
                        format!(
                            "every sphere its own GPU copy of wool: {spmms} in GPU memory{split}"
                        )
                    }
                    SpmmVariant::Lambert => "Lambertian spheres: no SPMM (baseline)".into(),
                });
            }
        }
        self.note(format!(
            "spmms sweep: only the four demo materials exist, so N distinct SPMMs are N \
             separate GPU copies (slots bound to one copy share its data). Variant distinct: \
             the same {spheres} spheres at every N, sphere i bound to copy i % N of wool (only \
             the number of SPMMs in GPU memory changes). Variants cycle and same: N spheres \
             (smaller as N grows), sphere i its own copy of demo material i % 4 (cycle) or of \
             wool (same); variant lambert renders those spheres Lambertian (the cost of the \
             geometry and rays alone). The spheres' total screen coverage is constant"
        ));
        Ok(())
    }

    /// Frame time against the fraction of pixels whose primary ray hits an SPMM, measured
    /// with a counting frame (one light, no AO, no specular rays: one evaluation per SPMM
    /// hit).
    pub fn coverage(&mut self, size: (u32, u32)) -> Result<()> {
        let strip = if self.opts.placeholders {
            None
        } else {
            Some(self.opts.demo.material(MaterialKind::Wool, false)?)
        };
        let opts = self.opts;
        for &pct in &opts.coverages {
            let scene = coverage_scene(settings(size), pct / 100.0, strip.clone())?;
            let lights = scene.lights.clone();
            let prepared = self.prepare(scene)?;
            let mut r = self.renderer(&prepared)?;
            let s = *r.settings();
            r.set_settings(RenderSettings { ambient_occlusion: false, specular_depth: 0, ..s })?;
            r.set_lights(&lights[..lights.len().min(1)]);
            let c = r.count_rays()?;
            let measured = c.spmm_evals as f64 / c.primary.max(1) as f64;
            r.set_settings(s)?;
            r.set_lights(&lights);
            let base = Base::new(
                "coverage",
                "plane",
                format!("{pct}% nominal"),
                &[("coverage_pct", json!(pct))],
            );
            let i = self.measure(&mut r, base)?;
            let p = &mut self.points[i];
            p.extra.insert("nominal_coverage".into(), pct / 100.0);
            if strip.is_some() {
                p.extra.insert("measured_coverage".into(), measured);
            }
        }
        self.note(format!(
            "coverage sweep: the plane scene's view straight down onto a Lambertian background \
             with a wool SPMM quad {STRIP_HEIGHT} m above it covering the left part of the \
             image; the covered fraction is measured as SPMM evaluations / primary rays of a \
             counting frame with one light, no AO and no specular rays"
        ));
        Ok(())
    }

    /// Frame time against image size (the Cornell box).
    pub fn resolution(&mut self) -> Result<()> {
        let opts = self.opts;
        let Some(&first) = opts.resolutions.first() else { return Ok(()) };
        let scene = self.scene("cornell", first)?;
        let mut prepared = self.prepare(scene)?;
        let mut r: Option<Renderer> = None;
        for &(w, h) in &opts.resolutions {
            let s = settings((w, h));
            let base = Base::new(
                "resolution",
                "cornell",
                format!("{w}x{h}"),
                &[("width", json!(w)), ("height", json!(h))],
            );
            let ready = match r.as_mut() {
                Some(rr) => rr.set_settings(s),
                None => {
                    prepared.scene.render = s;
                    self.renderer(&prepared).map(|x| r = Some(x))
                }
            };
            if let Err(e) = ready {
                self.skip(base, s, e.to_string());
                continue;
            }
            let rr = r.as_mut().expect("set above");
            let i = self.measure(rr, base)?;
            self.points[i].extra.insert("megapixels".into(), w as f64 * h as f64 / 1e6);
        }
        Ok(())
    }

    /// Frame time against the residual components evaluated (the plane scene: every pixel an
    /// SPMM), from the analytic part alone through 0..=K.
    pub fn components(&mut self, size: (u32, u32)) -> Result<()> {
        let scene = self.scene("plane", size)?;
        let prepared = self.prepare(scene)?;
        let k_max = max_components(prepared.materials.iter().map(|m| &m.data));
        let has_spmm =
            prepared.materials.iter().any(|m| matches!(m.data, MaterialData::Spmm { .. }));
        let mut r = self.renderer(&prepared)?;
        let s = *r.settings();
        if has_spmm {
            let off: Vec<ResolvedMaterial> = prepared
                .materials
                .iter()
                .cloned()
                .map(|mut m| {
                    if let MaterialData::Spmm { residual, .. } = &mut m.data {
                        *residual = false;
                    }
                    m
                })
                .collect();
            r.set_materials(&off)?;
            let base = Base::new(
                "components",
                "plane",
                "analytic only".into(),
                &[("components", json!("off"))],
            );
            self.measure(&mut r, base)?;
            r.set_materials(&prepared.materials)?;
        }
        for k in 0..=k_max {
            r.set_settings(RenderSettings { residual_components: Some(k), ..s })?;
            let base = Base::new(
                "components",
                "plane",
                format!("K = {k}{}", if k == k_max { " (all)" } else { "" }),
                &[("components", json!(k))],
            );
            self.measure(&mut r, base)?;
        }
        Ok(())
    }

    /// Frame time of the shading features, per scene: direct light only (no AO, no specular
    /// rays), + specular rays (the default depth), + ambient occlusion.
    pub fn features(&mut self, size: (u32, u32)) -> Result<()> {
        let opts = self.opts;
        for spec in &opts.scenes {
            let scene = self.scene(spec, size)?;
            let prepared = self.prepare(scene)?;
            let mut r = self.renderer(&prepared)?;
            let s = *r.settings();
            let depth = RenderSettings::default().specular_depth;
            for (name, ao, d) in [
                ("direct", false, 0),
                ("direct+specular", false, depth),
                ("direct+specular+ao", true, depth),
            ] {
                r.set_settings(RenderSettings { ambient_occlusion: ao, specular_depth: d, ..s })?;
                let base = Base::new("features", spec, name.into(), &[("features", json!(name))]);
                self.measure(&mut r, base)?;
            }
        }
        Ok(())
    }

    /// The viewer's redraw off screen (`velvet_viewer::headless`) on the Cornell box, while
    /// the image converges (16 frames per redraw, no input: egui's pass runs only when the
    /// statistics are due) and while the camera moves (an orbit step and pointer input every
    /// redraw, the frames per redraw of the viewer's policy): frames only (the `velvet render`
    /// loop), the viewer with its interface hidden, and with every panel open. Wall-clock time
    /// per frame; in `extra` the ratio to frames only, the interface's CPU and GPU time per
    /// frame and per redraw, the passes run and skipped.
    pub fn viewer(&mut self, size: (u32, u32)) -> Result<()> {
        let o = self.opts;
        let scene = self.scene("cornell", size)?;
        let prepared = self.prepare(scene.clone())?;
        for motion in Motion::ALL {
            let mut base_ms = None;
            for mode in Interface::ALL {
                let loaded =
                    LoadedScene { spec: "cornell".into(), scene: scene.clone(), raw_twin: None };
                let hopts = HeadlessOptions {
                    size,
                    motion,
                    frames_per_redraw: 16,
                    warmup: o.warmup.max(4),
                    redraws: o.frames.max(8),
                    interface: mode,
                    renderer: o.renderer,
                };
                let t = headless::measure(self.ctx, loaded, prepared.clone(), &hopts)?;
                let wall = Spread::of(&t.frame_ms());
                let median = |v: &[f64]| Spread::of(v).map(|s| s.median);
                let mean_frames = t.mean_frames().unwrap_or(1.0);
                let mut extra = BTreeMap::new();
                let mut put = |k: &str, v: Option<f64>| {
                    if let Some(v) = v {
                        extra.insert(k.to_string(), v);
                    }
                };
                put("frames_per_redraw", Some(mean_frames));
                put("redraw_ms", median(&t.redraw_ms));
                put("ui_cpu_ms", median(&t.ui_cpu_ms));
                put("ui_cpu_ms_per_frame", t.ui_cpu_ms_per_frame());
                put("ui_pass_cpu_ms", median(&t.ui_cpu_ms_where(true)));
                put("ui_cached_cpu_ms", median(&t.ui_cpu_ms_where(false)));
                let gpu = median(&t.ui_gpu_ms);
                put("ui_gpu_ms", gpu);
                put("ui_gpu_ms_per_frame", gpu.map(|g| g / mean_frames));
                put("policy_frame_gpu_ms", t.frame_gpu_ms);
                if mode != Interface::Off {
                    let (run, skipped) = t.passes();
                    put("passes_run", Some(run as f64));
                    put("passes_skipped", Some(skipped as f64));
                }
                let frame_ms = wall.as_ref().map(|w| w.median);
                if mode == Interface::Off {
                    base_ms = frame_ms;
                } else if let (Some(b), Some(f)) = (base_ms, frame_ms)
                    && b > 0.0
                {
                    put("vs_frames_only", Some(f / b));
                }
                let base = Base::new(
                    "viewer",
                    "cornell",
                    format!("{}, {}", mode.name(), motion.name()),
                    &[("interface", json!(mode.name())), ("motion", json!(motion.name()))],
                );
                let frames: u32 = t.frames.iter().sum();
                let p = Point {
                    frames,
                    warmup: hopts.warmup,
                    timing: "wall-clock".into(),
                    wall_ms: wall,
                    extra,
                    ..base.point(&scene.render)
                };
                print_point(&p);
                self.points.push(p);
            }
        }
        Ok(())
    }

    /// The frame the roofline sweep compares with its bounds: the plane scene (every pixel
    /// wool), 16 lights, direct light only, so SPMM evaluation dominates. Returns the point's
    /// index.
    pub fn roofline_frame(&mut self, size: (u32, u32)) -> Result<usize> {
        let scene = self.scene("plane", size)?;
        let existing = scene.lights.clone();
        let prepared = self.prepare(scene)?;
        let (lo, hi) = prepared.geometry.bounds;
        let mut r = self.renderer(&prepared)?;
        let s = *r.settings();
        r.set_settings(RenderSettings { ambient_occlusion: false, specular_depth: 0, ..s })?;
        r.set_lights(&lights_around(&existing, 16, 0.5 * (lo + hi)));
        let base = Base::new(
            "roofline",
            "plane",
            "frame: 16 lights, direct".into(),
            &[("lights", json!(16)), ("features", json!("direct"))],
        );
        self.measure(&mut r, base).context("the roofline sweep's frame")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gpu_copies_binds_each_group_to_its_own_copy() {
        use velvet_btf::generate::{GenerateOptions, generate};
        let kind = MaterialKind::Wool;
        let btf = generate(
            kind,
            &GenerateOptions { size: 4, ..GenerateOptions::for_material(kind) },
            &|_, _| {},
        )
        .unwrap();
        let fit = velvet_spmm::fit::FitOptions { clusters: 2, ..Default::default() };
        let model =
            Arc::new(velvet_spmm::fit::fit(&btf, &fit, &velvet_spmm::fit::NoProgress).unwrap());
        let slot = |name: &str| ResolvedMaterial {
            name: name.into(),
            data: MaterialData::Spmm {
                model: model.clone(),
                tile_mm: 10.0,
                rotation_deg: 0.0,
                residual: true,
            },
            mirror: Vec3::ZERO,
            file: None,
        };
        let ptr = |m: &ResolvedMaterial| match &m.data {
            MaterialData::Spmm { model, .. } => Arc::as_ptr(model),
            _ => std::ptr::null(),
        };
        let mut slots: Vec<ResolvedMaterial> = (0..6).map(|k| slot(&format!("spmm{k}"))).collect();
        slots.push(slot("floor"));
        gpu_copies(&mut slots, |k| k % 3);
        let p: Vec<_> = slots.iter().map(ptr).collect();
        for k in 0..6 {
            assert_ne!(p[k], Arc::as_ptr(&model), "slot {k} has a copy, not the loaded model");
            for j in 0..6 {
                assert_eq!(p[k] == p[j], k % 3 == j % 3, "slots {k} and {j}");
            }
        }
        assert_eq!(p[6], Arc::as_ptr(&model), "a slot not named spmmK keeps its model");
    }

    #[test]
    fn lights_around_keeps_the_scene_lights_and_their_total() {
        let existing = [
            PointLight { position: Vec3::new(1.0, 2.0, 0.0), color: Vec3::ONE, intensity: 3.0 },
            PointLight { position: Vec3::new(-1.0, 2.0, 0.0), color: Vec3::X, intensity: 1.0 },
        ];
        let centre = Vec3::ZERO;
        assert!(lights_around(&existing, 0, centre).is_empty());
        for n in [1usize, 2, 3, 4, 8, 16] {
            let l = lights_around(&existing, n, centre);
            assert_eq!(l.len(), n);
            let total: f32 = l.iter().map(|x| x.intensity).sum();
            // Whole rounds of both lights keep the total exactly; a partial round is short of
            // the missing lights' share.
            if n % 2 == 0 {
                assert!((total - 4.0).abs() < 1e-5, "{n}: {total}");
            }
            assert_eq!(l[0].position, existing[0].position);
            if n >= 2 {
                assert_eq!(l[1].position, existing[1].position);
                assert_eq!(l[1].color, Vec3::X);
            }
            // All at the source height, within a quarter of the distance to the centre, and
            // no two at one place.
            for (j, x) in l.iter().enumerate() {
                let src = existing[j % 2].position;
                assert_eq!(x.position.y, src.y);
                assert!((x.position - src).length() <= 0.25 * src.length() + 1e-6);
                for y in &l[..j] {
                    assert!((x.position - y.position).length() > 1e-3, "{n}: {j}");
                }
            }
        }
        // Same input, same lights.
        assert_eq!(lights_around(&existing, 16, centre), lights_around(&existing, 16, centre));
        // A scene without lights still gets n lights.
        assert_eq!(lights_around(&[], 4, centre).len(), 4);
    }

    #[test]
    fn coverage_strip_covers_the_requested_fraction_of_the_image() {
        let render = RenderSettings { width: 64, height: 48, ..Default::default() };
        let s0 = coverage_scene(render, 0.0, None).unwrap();
        assert_eq!(s0.meshes.len(), 1);
        assert!(!s0.materials.contains_key("spmm0"));
        for f in [0.1, 0.25, 0.5, 1.0] {
            let s = coverage_scene(render, f, None).unwrap();
            assert_eq!(s.meshes.len(), 2);
            let MeshSource::Shape(Shape::Quad { size }) = &s.meshes[1].source else {
                panic!("the strip is a quad")
            };
            let c = s.meshes[1].transform.translate;
            assert_eq!(c.y, STRIP_HEIGHT);
            let frame = s.camera.frame(render.aspect());
            // The strip's right edge projects to x = 2 f - 1 (or beyond the image at 100 %),
            // its left edge and its top and bottom beyond the image.
            let (right, _) = frame.project(Vec3::new(c.x + 0.5 * size.x, c.y, c.z)).unwrap();
            let (left, _) = frame.project(Vec3::new(c.x - 0.5 * size.x, c.y, c.z)).unwrap();
            let (top, _) = frame.project(Vec3::new(0.0, c.y, c.z - 0.5 * size.y)).unwrap();
            let (bottom, _) = frame.project(Vec3::new(0.0, c.y, c.z + 0.5 * size.y)).unwrap();
            if f < 1.0 {
                assert!((right.x - (2.0 * f as f32 - 1.0)).abs() < 1e-4, "{f}: {right}");
            } else {
                assert!(right.x > 1.0);
            }
            assert!(left.x < -1.0);
            assert!(top.y.abs() > 1.0 && bottom.y.abs() > 1.0 && top.y * bottom.y < 0.0);
            assert!(s.materials.contains_key("spmm0") && s.materials.contains_key("background"));
        }
    }
}
