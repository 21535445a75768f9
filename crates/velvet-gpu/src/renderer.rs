//! The progressive ray-traced frame (`frame.wgsl` then `tonemap.wgsl`), shared by `velvet
//! render`, `velvet bench`, the viewer and the tests.
//!
//! A [`Renderer`] owns the scene's GPU buffers, the accumulation buffer and the output texture.
//! Every change of camera, lights, ambient light, materials or settings restarts the
//! accumulation; [`Renderer::render`] adds frames (several per submission) and tone maps.

use std::sync::Arc;
use std::time::{Duration, Instant};

use glam::Vec3;
use velvet_scene::{
    AmbientLight, Camera, GpuBvhNode, GpuTriangle, GpuVertex, PointLight, RenderSettings,
    SceneGeometry,
};
use velvet_spmm::model::Spmm;

use crate::basis::GpuBasis;
use crate::context::GpuContext;
use crate::error::{GpuError, Result};
use crate::gpu_util::{
    Specialization, compute_pipeline, heap_bind_group, heap_layout, map_read, read_buffer,
    storage_buffer, storage_entry, uniform_entry,
};
use crate::heap::{Heap, HeapSplit};
use crate::layout::{
    ALL_COMPONENTS, FRAME_AO, FRAME_JITTER, FrameTile, GpuFrame, GpuLight, GpuMaterial,
    GpuRayCounters, GpuTonemap,
};
use crate::material::{
    MaterialData, PackedMaterials, ResolvedMaterial, lobe_words, pack_materials,
};
use crate::shaders;
use crate::tonemap::ToneMap;

/// Frames encoded per submission at most (one uniform slot each).
pub const MAX_BATCH: u32 = 64;

/// Bytes per frame-uniform slot (the dynamic-offset alignment every device accepts).
const SLOT: u64 = 256;

/// The output texture's format.
pub const OUTPUT_FORMAT: wgpu::TextureFormat = wgpu::TextureFormat::Rgba8Unorm;

/// Point lights from which the frame kernel takes the incoming directions two at a time
/// (`PAIR_LIGHTS`): a pair traces its two shadow rays in one traversal and reads each lobe
/// record, the scalar coefficient words and every residual tap its directions share once, but
/// holds two lights' residual sums. With two or three lights only a close pair pays (see
/// [`PAIR_CLOSE_DEG`]); lights far apart share no taps and trace diverging shadow rays, and the
/// pair's registers then cost the AO and specular rays more than the pair saves (H100,
/// BENCHMARKS.md).
pub const PAIR_LIGHTS_FROM: usize = 4;

/// With two or three point lights the frame kernel pairs them where the first pair (in
/// [`shading_order`]) is at most this far apart, in degrees, seen from the scene's centre: of
/// the order of half the spacing of captured light directions (15 degrees in UBO2003), so
/// that the two directions mostly share the residual's taps and their shadow rays take
/// similar paths.
pub const PAIR_CLOSE_DEG: f32 = 10.0;

/// Whether the frame kernel shades `lights` two at a time (`PAIR_LIGHTS`), for a scene
/// centred on `centre`: from [`PAIR_LIGHTS_FROM`] lights, or two or three whose first pair is
/// within [`PAIR_CLOSE_DEG`] (a light at the centre is not close to any).
pub fn pair_lights(lights: &[PointLight], centre: Vec3) -> bool {
    if lights.len() >= PAIR_LIGHTS_FROM {
        return true;
    }
    if lights.len() < 2 {
        return false;
    }
    let order = shading_order(lights);
    let (a, b) = (order[0].position - centre, order[1].position - centre);
    if a.length_squared() == 0.0 || b.length_squared() == 0.0 {
        return false;
    }
    a.angle_between(b).to_degrees() <= PAIR_CLOSE_DEG
}

/// The order in which the frame kernel receives `lights` (which it traces in pairs 0 + 1, 2 + 3,
/// ..., and shades in pairs of the unoccluded ones in this order): each light in turn, of those
/// not yet placed, followed by the nearest other one (ties to the first in the list). Lights
/// close together reach a hit from close directions, which often share the captured light
/// directions of the residual's interpolation: an SPMM reads such a tap once for both lights of
/// a pair, and their shadow rays take similar paths. The sum over the lights is the same in any
/// order.
pub fn shading_order(lights: &[PointLight]) -> Vec<PointLight> {
    let mut left: Vec<PointLight> = lights.to_vec();
    let mut out = Vec::with_capacity(left.len());
    while !left.is_empty() {
        let first = left.remove(0);
        let nearest = left
            .iter()
            .enumerate()
            .min_by(|(_, a), (_, b)| {
                let da = a.position.distance_squared(first.position);
                da.total_cmp(&b.position.distance_squared(first.position))
            })
            .map(|(i, _)| i);
        out.push(first);
        if let Some(i) = nearest {
            out.push(left.remove(i));
        }
    }
    out
}

/// Largest-channel tolerance, relative, within which a colour is a multiple of another
/// ([`shared_colour`]): float rounding of the colours themselves.
pub const SHARED_COLOUR_TOLERANCE: f32 = 1e-6;

/// The colour that every one of `colours` (radiant intensities, radiances; each channel >= 0)
/// is a multiple of, largest channel 1, if there is one: each colour is then its largest
/// channel times it, to within [`SHARED_COLOUR_TOLERANCE`] of that channel (black is a multiple
/// of any colour; all black gives white). With the lights and the ambient light sharing a
/// colour, the frame kernel sums an SPMM's scalar-layout residual over a hit's directions, each
/// weighted by its scalar, and weights the sum by the texel's colours once (`FOLD_LIGHTS`):
/// the same sum, fewer operations.
pub fn shared_colour(colours: &[Vec3]) -> Option<Vec3> {
    let tint =
        colours.iter().find(|c| c.max_element() > 0.0).map_or(Vec3::ONE, |c| *c / c.max_element());
    colours
        .iter()
        .all(|c| {
            let s = c.max_element();
            (*c - s * tint).abs().max_element() <= SHARED_COLOUR_TOLERANCE * s
        })
        .then_some(tint)
}

/// The colours [`shared_colour`] is asked about for `lights` and `ambient`: the lights' radiant
/// intensities, and the ambient radiance.
fn light_colours(lights: &[PointLight], ambient: AmbientLight) -> Vec<Vec3> {
    lights.iter().map(PointLight::radiant_intensity).chain([ambient.color]).collect()
}

/// The frame kernel's pipeline constants for `materials`, shading the lights in pairs where
/// `pair` ([`pair_lights`]), summing the residual over them where they also share a colour
/// (`shared`, [`shared_colour`]), and picking the AO direction's light-side corner where
/// `ao_pick` ([`ao_pick`]).
fn frame_specialization(
    materials: &[GpuMaterial],
    split: HeapSplit,
    pair: bool,
    shared: bool,
    ao_pick: bool,
) -> Specialization {
    Specialization {
        pair_lights: Some(pair),
        fold_lights: Some(pair && shared),
        ao_pick: Some(ao_pick),
        ..Specialization::of(materials, split)
    }
}

/// Whether the frame kernel picks the AO direction's light-side corner (`AO_PICK`): with
/// [`AoTaps::Three`] and AO on. Without AO the pick is compiled out, so that frames of point
/// lights alone run the kernel without it.
fn ao_pick(opts: &RendererOptions, settings: &RenderSettings) -> bool {
    opts.ao_taps == AoTaps::Three && settings.ambient_occlusion
}

/// The frame kernel (`trace_frame`) compiled with `spec` for workgroups of `tile`; `layouts`
/// are the heap, scene and accumulation bind group layouts.
fn frame_pipeline(
    device: &wgpu::Device,
    layouts: [&wgpu::BindGroupLayout; 3],
    spec: Specialization,
    tile: FrameTile,
) -> wgpu::ComputePipeline {
    compute_pipeline(
        device,
        "trace_frame",
        &shaders::frame_module_for(tile),
        "trace_frame",
        &layouts,
        Some(spec),
    )
}

/// Frame pipelines a renderer keeps (one per specialization: the material paths, the heap's
/// split, lights in pairs or not, one colour or not), so that switching between a few scenes'
/// worth of lights or materials compiles each kernel once.
const FRAME_PIPELINES_KEPT: usize = 6;

/// The frame kernel compiled for one specialization, and its ray-counting twin once a counting
/// pass needed it.
struct FramePipelines {
    spec: Specialization,
    frame: wgpu::ComputePipeline,
    count: Option<wgpu::ComputePipeline>,
}

/// Renderer options that are not scene settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RendererOptions {
    /// Jitter primary rays within their pixel (anti-aliasing); off gives pixel-centre rays.
    pub jitter: bool,
    /// Seed of the per-pixel random sequences.
    pub seed: u32,
    /// Tone-mapping operator.
    pub tone_map: ToneMap,
    /// How SPMM residual bases are stored on the GPU (kept by [`Renderer::set_materials`]).
    pub basis: GpuBasis,
    /// How many of the 9 residual taps an SPMM reads for the ambient-occlusion direction.
    pub ao_taps: AoTaps,
    /// The pixels a workgroup of the frame kernel shades (the image is the same for every
    /// tile; only the speed differs).
    pub tile: FrameTile,
}

/// The taps of an SPMM's 9-tap residual interpolation read for the ambient-occlusion direction
/// (point lights always read all 9).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum AoTaps {
    /// The three view taps of one light-side corner, picked at random with its interpolation
    /// weight as its probability (`pick_corner` in `spmm.wgsl`): the same expected image as
    /// [`AoTaps::Nine`] (the ambient-occlusion estimate is random anyway), a third of the
    /// scattered basis reads of a direction that no neighbouring pixel shares.
    #[default]
    Three,
    /// All three light-side corners, as for a point light.
    Nine,
}

impl AoTaps {
    /// The command-line name: `3` or `9`.
    pub fn name(self) -> &'static str {
        match self {
            AoTaps::Three => "3",
            AoTaps::Nine => "9",
        }
    }
}

impl std::str::FromStr for AoTaps {
    type Err = GpuError;

    /// `3` or `9`.
    fn from_str(s: &str) -> Result<AoTaps> {
        match s {
            "3" => Ok(AoTaps::Three),
            "9" => Ok(AoTaps::Nine),
            _ => Err(GpuError::Invalid(format!("AO taps {s:?}: expected 3 or 9"))),
        }
    }
}

impl Default for RendererOptions {
    fn default() -> Self {
        RendererOptions {
            jitter: true,
            seed: 1,
            tone_map: ToneMap::PbrNeutral,
            basis: GpuBasis::Stored,
            ao_taps: AoTaps::Three,
            tile: FrameTile::DEFAULT,
        }
    }
}

/// GPU times of the frames of one [`Renderer::render`] call.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FrameTimes {
    /// Per frame, milliseconds of the `trace_frame` pass (from GPU timestamps; empty when the
    /// device has none).
    pub trace_ms: Vec<f64>,
    /// Milliseconds of the final `tonemap` pass (timestamps), if measured.
    pub tonemap_ms: Option<f64>,
    /// Wall-clock time from the first submission to completion.
    pub wall: Duration,
}

struct Timer {
    queries: wgpu::QuerySet,
    resolve: wgpu::Buffer,
    readback: wgpu::Buffer,
    period_ns: f64,
}

/// The GPU half of a scene.
pub struct Renderer {
    device: wgpu::Device,
    queue: wgpu::Queue,
    max_binding: u64,
    opts: RendererOptions,
    heap_layout: wgpu::BindGroupLayout,
    scene_layout: wgpu::BindGroupLayout,
    accum_layout: wgpu::BindGroupLayout,
    tonemap_layout: wgpu::BindGroupLayout,
    /// The frame pipelines built so far, the current specialization's last (at most
    /// [`FRAME_PIPELINES_KEPT`]), so that going back to earlier lights or materials does not
    /// compile the kernel again.
    frame_pipelines: Vec<FramePipelines>,
    /// Frame pipelines compiled so far.
    frame_pipelines_compiled: usize,
    counters: wgpu::Buffer,
    tonemap_pipeline: wgpu::ComputePipeline,
    heap: Heap,
    packed: PackedMaterials,
    /// The materials `packed` was made from (kept so that an edit of data shared by several
    /// slots can re-pack the scene with that slot alone changed).
    resolved: Vec<ResolvedMaterial>,
    materials_buf: wgpu::Buffer,
    heap_group: wgpu::BindGroup,
    triangles: wgpu::Buffer,
    vertices: wgpu::Buffer,
    nodes: wgpu::Buffer,
    lights_buf: wgpu::Buffer,
    scene_group: wgpu::BindGroup,
    uniforms: wgpu::Buffer,
    accum: wgpu::Buffer,
    accum_group: wgpu::BindGroup,
    tonemap_uniform: wgpu::Buffer,
    output: wgpu::Texture,
    tonemap_group: wgpu::BindGroup,
    timer: Option<Timer>,
    node_count: u32,
    ray_offset: f32,
    camera: Camera,
    lights: Vec<PointLight>,
    /// The centre of the geometry's bounds (where [`pair_lights`] measures from).
    centre: Vec3,
    ambient: AmbientLight,
    settings: RenderSettings,
    frame_index: u32,
}

impl std::fmt::Debug for Renderer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Renderer")
            .field("size", &(self.settings.width, self.settings.height))
            .field("frames", &self.frame_index)
            .field("heap_bytes", &self.heap.bytes())
            .finish_non_exhaustive()
    }
}

impl Renderer {
    /// Uploads `geometry` and `materials` (material id = index, as in
    /// [`SceneGeometry::materials`]) and prepares `settings.width x settings.height` buffers.
    ///
    /// # Errors
    /// When the settings are invalid, the data exceeds the device or the layout.
    #[expect(clippy::too_many_arguments, reason = "one argument per part of a scene")]
    pub fn new(
        ctx: &GpuContext,
        geometry: &SceneGeometry,
        materials: &[ResolvedMaterial],
        camera: Camera,
        lights: &[PointLight],
        ambient: AmbientLight,
        settings: RenderSettings,
        opts: RendererOptions,
    ) -> Result<Renderer> {
        settings.validate()?;
        camera.validate()?;
        // The fields are public: the shape is checked again, then against the adapter.
        FrameTile::new(opts.tile.width, opts.tile.height)?;
        let lim = &ctx.limits;
        let most = lim.max_compute_invocations_per_workgroup.min(lim.max_compute_workgroup_size_x);
        if opts.tile.invocations() > most {
            return Err(GpuError::Invalid(format!(
                "frame tile {}: {} invocations a workgroup, this adapter allows at most {most}",
                opts.tile.name(),
                opts.tile.invocations()
            )));
        }
        let device = ctx.device.clone();
        let d = &device;
        let max_binding = ctx.max_binding_bytes();
        let heap_layout = heap_layout(d);
        let scene_layout = d.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("velvet scene"),
            entries: &[
                storage_entry(0, true),
                storage_entry(1, true),
                storage_entry(2, true),
                storage_entry(3, true),
            ],
        });
        let accum_layout = d.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("velvet accumulation"),
            entries: &[storage_entry(0, false), uniform_entry(1, true), storage_entry(2, false)],
        });
        let tonemap_layout = d.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("velvet tonemap"),
            entries: &[
                storage_entry(0, true),
                wgpu::BindGroupLayoutEntry {
                    binding: 1,
                    visibility: wgpu::ShaderStages::COMPUTE,
                    ty: wgpu::BindingType::StorageTexture {
                        access: wgpu::StorageTextureAccess::WriteOnly,
                        format: OUTPUT_FORMAT,
                        view_dimension: wgpu::TextureViewDimension::D2,
                    },
                    count: None,
                },
                uniform_entry(2, false),
            ],
        });

        let (lo, hi) = geometry.bounds;
        let finite = lo.is_finite() && hi.is_finite();
        let centre = if finite { 0.5 * (lo + hi) } else { Vec3::ZERO };
        let packed = pack_materials(materials, opts.basis)?;
        let heap = Heap::upload(d, packed.heap.words(), max_binding)?;
        let materials_buf =
            storage_buffer(d, "velvet materials", bytemuck::cast_slice(&packed.materials));
        let heap_group = heap_bind_group(d, &heap_layout, &heap, &materials_buf);
        let spec = frame_specialization(
            &packed.materials,
            heap.split(),
            pair_lights(lights, centre),
            shared_colour(&light_colours(lights, ambient)).is_some(),
            ao_pick(&opts, &settings),
        );
        let frame_pipeline =
            frame_pipeline(d, [&heap_layout, &scene_layout, &accum_layout], spec, opts.tile);
        let tonemap_pipeline = compute_pipeline(
            d,
            "tonemap",
            &shaders::tonemap_module(),
            "tonemap",
            &[&tonemap_layout],
            None,
        );

        let check = |what: &str, bytes: usize| -> Result<()> {
            if bytes as u64 > max_binding {
                return Err(GpuError::TooLarge(format!(
                    "the scene's {what} take {} MiB, more than this device's {} MiB binding limit",
                    bytes >> 20,
                    max_binding >> 20
                )));
            }
            Ok(())
        };
        check("triangles", std::mem::size_of_val(&geometry.triangles[..]))?;
        check("vertices", std::mem::size_of_val(&geometry.vertices[..]))?;
        let nodes_data: &[GpuBvhNode] = &geometry.bvh.nodes;
        check("BVH nodes", std::mem::size_of_val(nodes_data))?;
        let triangles: &[GpuTriangle] = &geometry.triangles;
        let vertices: &[GpuVertex] = &geometry.vertices;
        let triangles = storage_buffer(d, "velvet triangles", bytemuck::cast_slice(triangles));
        let vertices = storage_buffer(d, "velvet vertices", bytemuck::cast_slice(vertices));
        let nodes = storage_buffer(d, "velvet bvh", bytemuck::cast_slice(nodes_data));
        let lights_buf = Self::make_lights(d, lights);
        let scene_group =
            Self::make_scene_group(d, &scene_layout, &triangles, &vertices, &nodes, &lights_buf);
        let uniforms = d.create_buffer(&wgpu::BufferDescriptor {
            label: Some("velvet frame uniforms"),
            size: SLOT * MAX_BATCH as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let tonemap_uniform = d.create_buffer(&wgpu::BufferDescriptor {
            label: Some("velvet tonemap uniform"),
            size: std::mem::size_of::<GpuTonemap>() as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let (accum, output) = Self::make_targets(d, settings.width, settings.height, max_binding)?;
        let counters = d.create_buffer(&wgpu::BufferDescriptor {
            label: Some("velvet ray counters"),
            size: std::mem::size_of::<GpuRayCounters>() as u64,
            usage: wgpu::BufferUsages::STORAGE
                | wgpu::BufferUsages::COPY_SRC
                | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let accum_group = Self::make_accum_group(d, &accum_layout, &accum, &uniforms, &counters);
        let tonemap_group =
            Self::make_tonemap_group(d, &tonemap_layout, &accum, &output, &tonemap_uniform);
        let timer = ctx.timestamps.then(|| {
            let count = 2 * (MAX_BATCH + 1);
            Timer {
                queries: d.create_query_set(&wgpu::QuerySetDescriptor {
                    label: Some("velvet timestamps"),
                    ty: wgpu::QueryType::Timestamp,
                    count,
                }),
                resolve: d.create_buffer(&wgpu::BufferDescriptor {
                    label: Some("velvet timestamp resolve"),
                    size: count as u64 * 8,
                    usage: wgpu::BufferUsages::QUERY_RESOLVE | wgpu::BufferUsages::COPY_SRC,
                    mapped_at_creation: false,
                }),
                readback: d.create_buffer(&wgpu::BufferDescriptor {
                    label: Some("velvet timestamp readback"),
                    size: count as u64 * 8,
                    usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
                    mapped_at_creation: false,
                }),
                period_ns: ctx.queue.get_timestamp_period() as f64,
            }
        });
        let extent = if finite {
            (hi - lo).max_element().max(lo.abs().max_element()).max(hi.abs().max_element())
        } else {
            1.0
        };
        Ok(Renderer {
            device: device.clone(),
            queue: ctx.queue.clone(),
            max_binding,
            opts,
            heap_layout,
            scene_layout,
            accum_layout,
            tonemap_layout,
            frame_pipelines: vec![FramePipelines { spec, frame: frame_pipeline, count: None }],
            frame_pipelines_compiled: 1,
            counters,
            tonemap_pipeline,
            heap,
            packed,
            resolved: materials.to_vec(),
            materials_buf,
            heap_group,
            triangles,
            vertices,
            nodes,
            lights_buf,
            scene_group,
            uniforms,
            accum,
            accum_group,
            tonemap_uniform,
            output,
            tonemap_group,
            timer,
            node_count: nodes_data.len() as u32,
            ray_offset: (extent * 1e-5).max(1e-7),
            camera,
            lights: lights.to_vec(),
            centre,
            ambient,
            settings,
            frame_index: 0,
        })
    }

    fn make_lights(d: &wgpu::Device, lights: &[PointLight]) -> wgpu::Buffer {
        let l: Vec<GpuLight> = shading_order(lights)
            .iter()
            .map(|l| GpuLight {
                position: l.position.extend(1.0).to_array(),
                intensity: {
                    let i = l.radiant_intensity();
                    i.extend(i.max_element()).to_array()
                },
            })
            .collect();
        storage_buffer(d, "velvet lights", bytemuck::cast_slice(&l))
    }

    fn make_scene_group(
        d: &wgpu::Device,
        layout: &wgpu::BindGroupLayout,
        triangles: &wgpu::Buffer,
        vertices: &wgpu::Buffer,
        nodes: &wgpu::Buffer,
        lights: &wgpu::Buffer,
    ) -> wgpu::BindGroup {
        d.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("velvet scene"),
            layout,
            entries: &[
                wgpu::BindGroupEntry { binding: 0, resource: triangles.as_entire_binding() },
                wgpu::BindGroupEntry { binding: 1, resource: vertices.as_entire_binding() },
                wgpu::BindGroupEntry { binding: 2, resource: nodes.as_entire_binding() },
                wgpu::BindGroupEntry { binding: 3, resource: lights.as_entire_binding() },
            ],
        })
    }

    fn make_targets(
        d: &wgpu::Device,
        width: u32,
        height: u32,
        max_binding: u64,
    ) -> Result<(wgpu::Buffer, wgpu::Texture)> {
        let bytes = width as u64 * height as u64 * 16;
        if bytes > max_binding {
            return Err(GpuError::TooLarge(format!(
                "a {width}x{height} accumulation buffer ({} MiB) exceeds this device's {} MiB \
                 binding limit",
                bytes >> 20,
                max_binding >> 20
            )));
        }
        let accum = d.create_buffer(&wgpu::BufferDescriptor {
            label: Some("velvet accumulation"),
            size: bytes,
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
            mapped_at_creation: false,
        });
        let output = d.create_texture(&wgpu::TextureDescriptor {
            label: Some("velvet output"),
            size: wgpu::Extent3d { width, height, depth_or_array_layers: 1 },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format: OUTPUT_FORMAT,
            usage: wgpu::TextureUsages::STORAGE_BINDING
                | wgpu::TextureUsages::TEXTURE_BINDING
                | wgpu::TextureUsages::COPY_SRC,
            view_formats: &[],
        });
        Ok((accum, output))
    }

    fn make_accum_group(
        d: &wgpu::Device,
        layout: &wgpu::BindGroupLayout,
        accum: &wgpu::Buffer,
        uniforms: &wgpu::Buffer,
        counters: &wgpu::Buffer,
    ) -> wgpu::BindGroup {
        d.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("velvet accumulation"),
            layout,
            entries: &[
                wgpu::BindGroupEntry { binding: 0, resource: accum.as_entire_binding() },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                        buffer: uniforms,
                        offset: 0,
                        size: wgpu::BufferSize::new(std::mem::size_of::<GpuFrame>() as u64),
                    }),
                },
                wgpu::BindGroupEntry { binding: 2, resource: counters.as_entire_binding() },
            ],
        })
    }

    fn make_tonemap_group(
        d: &wgpu::Device,
        layout: &wgpu::BindGroupLayout,
        accum: &wgpu::Buffer,
        output: &wgpu::Texture,
        uniform: &wgpu::Buffer,
    ) -> wgpu::BindGroup {
        let view = output.create_view(&wgpu::TextureViewDescriptor::default());
        d.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("velvet tonemap"),
            layout,
            entries: &[
                wgpu::BindGroupEntry { binding: 0, resource: accum.as_entire_binding() },
                wgpu::BindGroupEntry {
                    binding: 1,
                    resource: wgpu::BindingResource::TextureView(&view),
                },
                wgpu::BindGroupEntry { binding: 2, resource: uniform.as_entire_binding() },
            ],
        })
    }

    /// Restarts the accumulation (the next frame overwrites it).
    pub fn restart(&mut self) {
        self.frame_index = 0;
    }

    /// Frames accumulated since the last restart.
    pub fn frames_accumulated(&self) -> u32 {
        self.frame_index
    }

    /// The current settings.
    pub fn settings(&self) -> &RenderSettings {
        &self.settings
    }

    /// The current camera.
    pub fn camera(&self) -> &Camera {
        &self.camera
    }

    /// The current lights.
    pub fn lights(&self) -> &[PointLight] {
        &self.lights
    }

    /// The current ambient light.
    pub fn ambient(&self) -> AmbientLight {
        self.ambient
    }

    /// The packed material table (for statistics and tests).
    pub fn materials(&self) -> &[GpuMaterial] {
        &self.packed.materials
    }

    /// Bytes of GPU memory the materials use.
    pub fn material_bytes(&self) -> u64 {
        self.heap.bytes() + self.materials_buf.size()
    }

    /// The output texture (`OUTPUT_FORMAT`, the settings' size), tone mapped and sRGB encoded.
    pub fn output_texture(&self) -> &wgpu::Texture {
        &self.output
    }

    /// Changes the camera; restarts.
    pub fn set_camera(&mut self, camera: Camera) -> Result<()> {
        camera.validate()?;
        self.camera = camera;
        self.restart();
        Ok(())
    }

    /// Replaces the lights; restarts.
    pub fn set_lights(&mut self, lights: &[PointLight]) {
        let before = self.specialization();
        self.lights = lights.to_vec();
        if self.specialization() != before {
            self.rebuild_frame_pipeline();
        }
        self.lights_buf = Self::make_lights(&self.device, lights);
        self.scene_group = Self::make_scene_group(
            &self.device,
            &self.scene_layout,
            &self.triangles,
            &self.vertices,
            &self.nodes,
            &self.lights_buf,
        );
        self.restart();
    }

    /// Changes the ambient light; restarts.
    pub fn set_ambient(&mut self, ambient: AmbientLight) {
        let before = self.specialization();
        self.ambient = ambient;
        if self.specialization() != before {
            self.rebuild_frame_pipeline();
        }
        self.restart();
    }

    /// Changes the settings (a new size reallocates the targets); restarts.
    pub fn set_settings(&mut self, settings: RenderSettings) -> Result<()> {
        settings.validate()?;
        if (settings.width, settings.height) != (self.settings.width, self.settings.height) {
            let (accum, output) = Self::make_targets(
                &self.device,
                settings.width,
                settings.height,
                self.max_binding,
            )?;
            self.accum_group = Self::make_accum_group(
                &self.device,
                &self.accum_layout,
                &accum,
                &self.uniforms,
                &self.counters,
            );
            self.tonemap_group = Self::make_tonemap_group(
                &self.device,
                &self.tonemap_layout,
                &accum,
                &output,
                &self.tonemap_uniform,
            );
            self.accum = accum;
            self.output = output;
        }
        let before = self.specialization();
        self.settings = settings;
        if self.specialization() != before {
            self.rebuild_frame_pipeline();
        }
        self.restart();
        Ok(())
    }

    /// The pipeline constants the frame kernel is compiled with for the current materials,
    /// lights and settings.
    pub fn specialization(&self) -> Specialization {
        frame_specialization(
            &self.packed.materials,
            self.heap.split(),
            self.pair(),
            self.shared(),
            ao_pick(&self.opts, &self.settings),
        )
    }

    /// Whether the current lights and ambient light share a colour ([`shared_colour`]).
    fn shared(&self) -> bool {
        self.tint().is_some()
    }

    /// The colour the current lights and ambient light share ([`shared_colour`]).
    fn tint(&self) -> Option<Vec3> {
        shared_colour(&light_colours(&self.lights, self.ambient))
    }

    /// How many frame pipelines this renderer has compiled (a specialization it had before
    /// reuses its pipeline; for statistics and tests).
    pub fn frame_pipelines_compiled(&self) -> usize {
        self.frame_pipelines_compiled
    }

    /// Whether the frame kernel shades the current lights in pairs ([`pair_lights`]).
    pub fn pair(&self) -> bool {
        pair_lights(&self.lights, self.centre)
    }

    /// The frame pipeline for the current specialization: one built before where there is
    /// one, else compiled (and kept, the least recently used dropped past
    /// [`FRAME_PIPELINES_KEPT`]).
    fn rebuild_frame_pipeline(&mut self) {
        let spec = self.specialization();
        let current = match self.frame_pipelines.iter().position(|p| p.spec == spec) {
            Some(i) => self.frame_pipelines.remove(i),
            None => {
                self.frame_pipelines_compiled += 1;
                let frame = frame_pipeline(
                    &self.device,
                    [&self.heap_layout, &self.scene_layout, &self.accum_layout],
                    spec,
                    self.opts.tile,
                );
                FramePipelines { spec, frame, count: None }
            }
        };
        if self.frame_pipelines.len() >= FRAME_PIPELINES_KEPT {
            self.frame_pipelines.remove(0);
        }
        self.frame_pipelines.push(current);
    }

    /// The current specialization's pipelines (the last kept).
    fn current(&self) -> &FramePipelines {
        self.frame_pipelines.last().expect("a renderer keeps its current frame pipeline")
    }

    fn current_mut(&mut self) -> &mut FramePipelines {
        self.frame_pipelines.last_mut().expect("a renderer keeps its current frame pipeline")
    }

    /// Changes the tone-mapping operator (no restart: it is applied after accumulation).
    pub fn set_tone_map(&mut self, op: ToneMap) {
        self.opts.tone_map = op;
    }

    /// Re-packs and uploads all materials (same ids); restarts.
    ///
    /// # Errors
    /// As [`Renderer::new`].
    pub fn set_materials(&mut self, materials: &[ResolvedMaterial]) -> Result<()> {
        let packed = pack_materials(materials, self.opts.basis)?;
        let heap = Heap::upload(&self.device, packed.heap.words(), self.max_binding)?;
        let before = self.specialization();
        self.materials_buf = storage_buffer(
            &self.device,
            "velvet materials",
            bytemuck::cast_slice(&packed.materials),
        );
        self.heap_group =
            heap_bind_group(&self.device, &self.heap_layout, &heap, &self.materials_buf);
        self.heap = heap;
        self.packed = packed;
        self.resolved = materials.to_vec();
        if self.specialization() != before {
            self.rebuild_frame_pipeline();
        }
        self.restart();
        Ok(())
    }

    /// Uploads the lobe weights and dictionary of material `id` from `model`, which must have
    /// the layout of the SPMM packed there (an edit of it: same texels, lobe counts and
    /// dictionary sizes). Only those arrays travel; restarts. Where other slots share the
    /// packed data with `id` (bound to the same loaded SPMM), the scene is re-packed instead
    /// with `id` alone bound to a copy of `model`, so that the others stay as they were.
    ///
    /// # Errors
    /// When `id` is not an SPMM material or the layouts differ.
    pub fn update_spmm(&mut self, id: usize, model: &Spmm, residual: bool) -> Result<()> {
        let own = self.packed.spmm.get(id).copied().flatten();
        let shared =
            own.is_some() && self.packed.spmm.iter().enumerate().any(|(j, o)| j != id && *o == own);
        if shared && let MaterialData::Spmm { tile_mm, rotation_deg, .. } = self.resolved[id].data {
            let mut materials = self.resolved.clone();
            materials[id].data = MaterialData::Spmm {
                model: Arc::new(model.clone()),
                tile_mm,
                rotation_deg,
                residual,
            };
            return self.set_materials(&materials);
        }
        let g = *self
            .packed
            .materials
            .get(id)
            .ok_or_else(|| GpuError::Invalid(format!("no material {id}")))?;
        let off = self
            .packed
            .spmm
            .get(id)
            .copied()
            .flatten()
            .ok_or_else(|| GpuError::Invalid(format!("material {id} is not an SPMM")))?;
        let max_lobes = g.max_lobes as usize;
        if model.texel_count() != (g.width * g.height) as usize
            || model.dictionary().len() * crate::layout::LOBE_WORDS != (g.basis - g.dict) as usize
            || (0..model.texel_count()).any(|t| model.lobe_count(t) > max_lobes)
        {
            return Err(GpuError::Invalid(format!(
                "material {id}: the edited SPMM does not have the uploaded layout"
            )));
        }
        let mut weights = vec![0u32; model.texel_count() * max_lobes * 3];
        for t in 0..model.texel_count() {
            for (j, i) in model.lobe_range(t).enumerate() {
                let s = (t * max_lobes + j) * 3;
                for ch in 0..3 {
                    weights[s + ch] = model.lobe_weights()[i][ch].to_bits();
                }
            }
        }
        let dict: Vec<u32> = model.dictionary().iter().flat_map(lobe_words).collect();
        self.heap.write(&self.queue, off.weights as usize, &weights);
        self.heap.write(&self.queue, off.dict as usize, &dict);
        let words = self.packed.heap.words_mut();
        words[off.weights as usize..off.weights as usize + weights.len()].copy_from_slice(&weights);
        words[off.dict as usize..off.dict as usize + dict.len()].copy_from_slice(&dict);
        let flags = &mut self.packed.materials[id].flags;
        if residual {
            *flags &= !crate::layout::MAT_RESIDUAL_OFF;
        } else {
            *flags |= crate::layout::MAT_RESIDUAL_OFF;
        }
        self.queue.write_buffer(
            &self.materials_buf,
            (id * std::mem::size_of::<GpuMaterial>()) as u64,
            bytemuck::bytes_of(&self.packed.materials[id]),
        );
        self.restart();
        Ok(())
    }

    fn frame_uniform(&self, frame_index: u32) -> GpuFrame {
        let s = &self.settings;
        let f = self.camera.frame(s.aspect());
        let ext = |v: Vec3, w: f32| v.extend(w).to_array();
        let mut flags = 0;
        if s.ambient_occlusion {
            flags |= FRAME_AO;
        }
        if self.opts.jitter {
            flags |= FRAME_JITTER;
        }
        let tint = self.tint().unwrap_or(Vec3::ONE);
        GpuFrame {
            origin: ext(f.origin, f.tan_half_fov_y),
            forward: ext(f.forward, f.aspect),
            right: ext(f.right, self.ambient.color.max_element()),
            up: ext(f.up, self.ray_offset),
            ambient: ext(self.ambient.color, self.ambient.ao_distance),
            width: s.width,
            height: s.height,
            frame_index,
            light_count: self.lights.len() as u32,
            specular_depth: s.specular_depth,
            flags,
            components: s.residual_components.unwrap_or(ALL_COMPONENTS),
            node_count: self.node_count,
            seed: self.opts.seed,
            tint_r: tint.x,
            tint_g: tint.y,
            tint_b: tint.z,
        }
    }

    /// Encodes `frames` (1..=[`MAX_BATCH`]) frames and the tone-mapping pass into `enc`, with
    /// timestamps when `timed` and available. Advances the frame counter.
    pub fn encode(&mut self, enc: &mut wgpu::CommandEncoder, frames: u32, timed: bool) {
        let frames = frames.clamp(1, MAX_BATCH);
        let s = self.settings;
        for i in 0..frames {
            let u = self.frame_uniform(self.frame_index + i);
            self.queue.write_buffer(&self.uniforms, i as u64 * SLOT, bytemuck::bytes_of(&u));
        }
        let timer = if timed { self.timer.as_ref() } else { None };
        for i in 0..frames {
            let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("trace_frame"),
                timestamp_writes: timer.map(|t| wgpu::ComputePassTimestampWrites {
                    query_set: &t.queries,
                    beginning_of_pass_write_index: Some(2 * i),
                    end_of_pass_write_index: Some(2 * i + 1),
                }),
            });
            pass.set_pipeline(&self.current().frame);
            pass.set_bind_group(0, &self.heap_group, &[]);
            pass.set_bind_group(1, &self.scene_group, &[]);
            pass.set_bind_group(2, &self.accum_group, &[(i as u64 * SLOT) as u32]);
            let (x, y) = self.opts.tile.workgroups(s.width, s.height);
            pass.dispatch_workgroups(x, y, 1);
        }
        self.frame_index += frames;
        let tm = GpuTonemap {
            width: s.width,
            height: s.height,
            mode: self.opts.tone_map.mode(),
            exposure: 2f32.powf(s.exposure),
            ..Default::default()
        };
        self.queue.write_buffer(&self.tonemap_uniform, 0, bytemuck::bytes_of(&tm));
        {
            let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("tonemap"),
                timestamp_writes: timer.map(|t| wgpu::ComputePassTimestampWrites {
                    query_set: &t.queries,
                    beginning_of_pass_write_index: Some(2 * MAX_BATCH),
                    end_of_pass_write_index: Some(2 * MAX_BATCH + 1),
                }),
            });
            pass.set_pipeline(&self.tonemap_pipeline);
            pass.set_bind_group(0, &self.tonemap_group, &[]);
            pass.dispatch_workgroups(s.width.div_ceil(8), s.height.div_ceil(8), 1);
        }
        if let Some(t) = timer {
            let n = 2 * (MAX_BATCH + 1);
            enc.resolve_query_set(&t.queries, 0..n, &t.resolve, 0);
            enc.copy_buffer_to_buffer(&t.resolve, 0, &t.readback, 0, n as u64 * 8);
        }
    }

    /// Renders `frames` more frames (in submissions of up to [`MAX_BATCH`]), tone maps, and
    /// waits for the GPU. With `timed`, returns per-frame GPU times from timestamps.
    ///
    /// # Errors
    /// On a device failure.
    pub fn render(&mut self, frames: u32, timed: bool) -> Result<FrameTimes> {
        let mut out = FrameTimes::default();
        let start = Instant::now();
        let mut left = frames;
        while left > 0 {
            let n = left.min(MAX_BATCH);
            let mut enc =
                self.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: None });
            self.encode(&mut enc, n, timed);
            self.queue.submit([enc.finish()]);
            if timed && let Some(t) = &self.timer {
                let bytes = map_read(&self.device, &t.readback)?;
                let ticks: &[u64] = bytemuck::cast_slice(&bytes);
                for i in 0..n as usize {
                    let dt = ticks[2 * i + 1].saturating_sub(ticks[2 * i]);
                    out.trace_ms.push(dt as f64 * t.period_ns * 1e-6);
                }
                let m = 2 * MAX_BATCH as usize;
                out.tonemap_ms =
                    Some(ticks[m + 1].saturating_sub(ticks[m]) as f64 * t.period_ns * 1e-6);
            }
            left -= n;
        }
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| GpuError::Device(format!("waiting for the GPU: {e}")))?;
        out.wall = start.elapsed();
        Ok(out)
    }

    /// Renders one frame with the counting pipeline (slower: atomics) and returns how many rays
    /// of each kind and how many material evaluations it made. The frame is not accumulated
    /// (the accumulation restarts).
    ///
    /// # Errors
    /// On a device failure.
    pub fn count_rays(&mut self) -> Result<GpuRayCounters> {
        if self.current().count.is_none() {
            let module = shaders::frame_module_for(self.opts.tile)
                .replace("override COUNT_RAYS: bool = false;", "override COUNT_RAYS: bool = true;");
            let count = compute_pipeline(
                &self.device,
                "trace_frame_count",
                &module,
                "trace_frame",
                &[&self.heap_layout, &self.scene_layout, &self.accum_layout],
                Some(self.specialization()),
            );
            self.current_mut().count = Some(count);
        }
        self.queue.write_buffer(&self.counters, 0, bytemuck::bytes_of(&GpuRayCounters::default()));
        let u = self.frame_uniform(0);
        self.queue.write_buffer(&self.uniforms, 0, bytemuck::bytes_of(&u));
        let s = self.settings;
        let mut enc =
            self.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: None });
        {
            let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("trace_frame_count"),
                timestamp_writes: None,
            });
            pass.set_pipeline(self.current().count.as_ref().expect("built above"));
            pass.set_bind_group(0, &self.heap_group, &[]);
            pass.set_bind_group(1, &self.scene_group, &[]);
            pass.set_bind_group(2, &self.accum_group, &[0]);
            let (x, y) = self.opts.tile.workgroups(s.width, s.height);
            pass.dispatch_workgroups(x, y, 1);
        }
        self.queue.submit([enc.finish()]);
        let bytes = read_buffer(&self.device, &self.queue, &self.counters, self.counters.size())?;
        self.restart();
        Ok(*bytemuck::from_bytes(&bytes))
    }

    /// The tone-mapped image, RGBA8 sRGB, rows top to bottom.
    ///
    /// # Errors
    /// On a device failure.
    pub fn read_rgba8(&self) -> Result<Vec<u8>> {
        let (w, h) = (self.settings.width, self.settings.height);
        let row = (w * 4).div_ceil(wgpu::COPY_BYTES_PER_ROW_ALIGNMENT)
            * wgpu::COPY_BYTES_PER_ROW_ALIGNMENT;
        let staging = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("velvet image readback"),
            size: row as u64 * h as u64,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let mut enc =
            self.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: None });
        enc.copy_texture_to_buffer(
            wgpu::TexelCopyTextureInfo {
                texture: &self.output,
                mip_level: 0,
                origin: wgpu::Origin3d::ZERO,
                aspect: wgpu::TextureAspect::All,
            },
            wgpu::TexelCopyBufferInfo {
                buffer: &staging,
                layout: wgpu::TexelCopyBufferLayout {
                    offset: 0,
                    bytes_per_row: Some(row),
                    rows_per_image: Some(h),
                },
            },
            wgpu::Extent3d { width: w, height: h, depth_or_array_layers: 1 },
        );
        self.queue.submit([enc.finish()]);
        let bytes = map_read(&self.device, &staging)?;
        let mut out = Vec::with_capacity((w * h * 4) as usize);
        for y in 0..h as usize {
            out.extend_from_slice(&bytes[y * row as usize..y * row as usize + w as usize * 4]);
        }
        Ok(out)
    }

    /// The accumulated linear radiance per pixel (the mean over the frames so far, before
    /// exposure and tone mapping), rows top to bottom.
    ///
    /// # Errors
    /// On a device failure.
    pub fn read_linear(&self) -> Result<Vec<[f32; 3]>> {
        let bytes = read_buffer(&self.device, &self.queue, &self.accum, self.accum.size())?;
        let v: &[[f32; 4]] = bytemuck::cast_slice(&bytes);
        Ok(v.iter()
            .map(|p| {
                let n = p[3].max(1.0);
                [p[0] / n, p[1] / n, p[2] / n]
            })
            .collect())
    }
}

/// A scene with its geometry built and its material files loaded: everything a [`Renderer`]
/// needs from the CPU side.
#[derive(Clone, Debug)]
pub struct PreparedScene {
    /// The scene description.
    pub scene: velvet_scene::Scene,
    /// Flattened triangles, vertices and BVH.
    pub geometry: SceneGeometry,
    /// One entry per material id of `geometry.materials`.
    pub materials: Vec<ResolvedMaterial>,
}

impl PreparedScene {
    /// Builds the geometry and loads the materials of `scene` (files through `cache`).
    ///
    /// # Errors
    /// Scene and mesh errors with their location; material errors naming the file.
    pub fn new(
        scene: velvet_scene::Scene,
        cache: &mut crate::material::MaterialCache,
    ) -> Result<PreparedScene> {
        let geometry = SceneGeometry::build(&scene)?;
        let materials = crate::material::resolve_materials(&geometry.materials, cache)?;
        Ok(PreparedScene { scene, geometry, materials })
    }
}

impl Renderer {
    /// A renderer for a prepared scene with its own camera, lights, ambient light and settings.
    ///
    /// # Errors
    /// As [`Renderer::new`].
    pub fn for_scene(
        ctx: &GpuContext,
        prepared: &PreparedScene,
        opts: RendererOptions,
    ) -> Result<Renderer> {
        let s = &prepared.scene;
        Renderer::new(
            ctx,
            &prepared.geometry,
            &prepared.materials,
            s.camera,
            &s.lights,
            s.ambient,
            s.render,
            opts,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(x: f32) -> PointLight {
        PointLight { position: Vec3::new(x, 1.0, 0.0), color: Vec3::ONE, intensity: x + 1.0 }
    }

    #[test]
    fn shared_colour_is_the_colour_every_one_is_a_multiple_of() {
        let tint = Vec3::new(1.0, 0.5, 0.25);
        let got = shared_colour(&[Vec3::ZERO, 2.0 * tint, 0.3 * tint, Vec3::ZERO]);
        assert_eq!(got, Some(tint));
        // White by default; black is a multiple of anything.
        assert_eq!(shared_colour(&[]), Some(Vec3::ONE));
        assert_eq!(shared_colour(&[Vec3::ZERO, Vec3::ZERO]), Some(Vec3::ONE));
        assert_eq!(shared_colour(&[Vec3::splat(0.12), Vec3::splat(0.04)]), Some(Vec3::ONE));
        // A channel off by more than the tolerance of the largest, or another hue: none.
        let off = 2.0 * tint + Vec3::new(0.0, 0.0, 4.0 * SHARED_COLOUR_TOLERANCE);
        assert_eq!(shared_colour(&[tint, off]), None);
        let near = 2.0 * tint + Vec3::new(0.0, 0.0, 0.5 * SHARED_COLOUR_TOLERANCE);
        assert_eq!(shared_colour(&[tint, near]), Some(tint));
        assert_eq!(shared_colour(&[tint, Vec3::new(0.25, 0.5, 1.0)]), None);
        // The ambient light counts like the lights.
        let white = [at(0.0), at(1.0)];
        let grey = AmbientLight { color: Vec3::splat(0.03), ao_distance: 0.1 };
        assert!(shared_colour(&light_colours(&white, grey)).is_some());
        let blue = AmbientLight { color: Vec3::new(0.0, 0.0, 0.1), ..grey };
        assert!(shared_colour(&light_colours(&white, blue)).is_none());
    }

    #[test]
    fn shading_order_pairs_each_light_with_its_nearest_neighbour() {
        let xs = [0.0, 10.0, 1.0, 11.0, 5.0];
        let order: Vec<f32> = shading_order(&xs.map(at)).iter().map(|l| l.position.x).collect();
        assert_eq!(order, [0.0, 1.0, 10.0, 11.0, 5.0]);
        // A permutation: every light once, with its own intensity.
        let mut got: Vec<(f32, f32)> =
            shading_order(&xs.map(at)).iter().map(|l| (l.position.x, l.intensity)).collect();
        got.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut want: Vec<(f32, f32)> = xs.iter().map(|&x| (x, x + 1.0)).collect();
        want.sort_by(|a, b| a.0.total_cmp(&b.0));
        assert_eq!(got, want);
        // Ties go to the first in the list; nothing and one light stay as they are.
        let tied: Vec<f32> =
            shading_order(&[0.0, 2.0, -2.0].map(at)).iter().map(|l| l.position.x).collect();
        assert_eq!(tied, [0.0, 2.0, -2.0]);
        assert!(shading_order(&[]).is_empty());
        assert_eq!(shading_order(&[at(3.0)]).len(), 1);
    }

    #[test]
    fn two_or_three_lights_pair_only_when_close() {
        let light = |x: f32, z: f32| PointLight {
            position: Vec3::new(x, 1.0, z),
            color: Vec3::ONE,
            intensity: 1.0,
        };
        let c = Vec3::ZERO;
        assert!(!pair_lights(&[], c));
        assert!(!pair_lights(&[light(0.0, 0.0)], c));
        // 0.1 m apart 1 m from the centre: 5.7 degrees; 0.2 m: 11.3.
        assert!(pair_lights(&[light(0.0, 0.0), light(0.1, 0.0)], c));
        assert!(!pair_lights(&[light(0.0, 0.0), light(0.2, 0.0)], c));
        // Three: the first pair in shading order (the first light and its nearest) decides.
        assert!(pair_lights(&[light(0.0, 0.0), light(-3.0, 0.0), light(0.0, 0.1)], c));
        assert!(!pair_lights(&[light(0.0, 0.0), light(-3.0, 0.0), light(3.0, 0.0)], c));
        // A light at the centre is close to none; from four lights, always pairs.
        assert!(!pair_lights(&[light(0.0, 0.0), light(0.0, 0.0)], Vec3::Y));
        let far = [light(0.0, 0.0), light(-3.0, 0.0), light(3.0, 0.0), light(0.0, 3.0)];
        assert!(pair_lights(&far, c));
    }
}
