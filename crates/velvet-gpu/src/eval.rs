//! The evaluation kernel (`spmm_eval.wgsl`): one SPMM or raw BTF material evaluated on the GPU
//! at a list of (texel, wi, wo, component limit) queries. Used by the tests that compare the GPU
//! with the CPU specification, and by benchmarks of the evaluation alone.

use std::time::Instant;

use glam::Vec3;
use wgpu::util::DeviceExt;

use crate::basis::GpuBasis;
use crate::context::GpuContext;
use crate::error::{GpuError, Result};
use crate::gpu_util::{
    Specialization, compute_pipeline, heap_bind_group, heap_layout, read_buffer, storage_buffer,
    storage_entry, uniform_entry,
};
use crate::heap::Heap;
use crate::layout::GpuEvalQuery;
use crate::material::{ResolvedMaterial, pack_materials};
use crate::shaders;

/// One query: light `wi` and view `wo` in the texel frame, `texel` index, residual component
/// limit (`layout::ALL_COMPONENTS` for all).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EvalQuery {
    pub texel: u32,
    pub wi: Vec3,
    pub wo: Vec3,
    pub components: u32,
}

/// The corner pick that reads all three light-side corners (`pick_corner` in `spmm.wgsl`).
const NO_PICK: f32 = -1.0;

/// The CPU specification of `pick_corner` in `spmm.wgsl`: for `u` in [0, 1) the one corner of
/// the light-side weights `light` (`DirectionTable::weights`) whose interval of [0, 1), the
/// corners' weights in turn, holds `u` (the last corner for `u` past their sum), at weight 1,
/// so that a uniform `u` picks corner j with probability `light[j].1`; `u < 0` leaves `light`
/// as it is. The picked weights combine with the view side's
/// (`BtfInterpolator::combine`) into the taps of `Spmm::eval_taps`.
pub fn pick_corner(light: [(u32, f32); 3], u: f32) -> [(u32, f32); 3] {
    if u < 0.0 {
        return light;
    }
    let id = if u < light[0].1 {
        light[0].0
    } else if u < light[0].1 + light[1].1 {
        light[1].0
    } else {
        light[2].0
    };
    [(id, 1.0), (id, 0.0), (id, 0.0)]
}

/// That `queries` can be evaluated in pairs: an even number, each pair sharing its texel, view
/// direction and component limit.
fn check_pairs(queries: &[EvalQuery]) -> Result<()> {
    if !queries.len().is_multiple_of(2) {
        return Err(GpuError::Invalid(format!(
            "{} queries: pairs need an even number",
            queries.len()
        )));
    }
    if let Some(i) = queries.chunks_exact(2).position(|p| {
        (p[0].texel, p[0].wo, p[0].components) != (p[1].texel, p[1].wo, p[1].components)
    }) {
        return Err(GpuError::Invalid(format!(
            "queries {} and {}: a pair must share its texel, view direction and component limit",
            2 * i,
            2 * i + 1
        )));
    }
    Ok(())
}

/// A material uploaded with the evaluation pipeline.
#[derive(Debug)]
pub struct GpuEvaluator {
    device: wgpu::Device,
    queue: wgpu::Queue,
    pipeline: wgpu::ComputePipeline,
    /// The pair kernel (`PAIR_LIGHTS`), built on first use.
    pair_pipeline: std::sync::OnceLock<wgpu::ComputePipeline>,
    hl: wgpu::BindGroupLayout,
    spec: Specialization,
    heap_group: wgpu::BindGroup,
    query_layout: wgpu::BindGroupLayout,
    heap: Heap,
}

impl GpuEvaluator {
    /// Uploads `material` (an SPMM or BTF) as material 0, an SPMM with its stored basis.
    ///
    /// # Errors
    /// When packing or uploading fails.
    pub fn new(ctx: &GpuContext, material: &ResolvedMaterial) -> Result<GpuEvaluator> {
        GpuEvaluator::with_basis(ctx, material, GpuBasis::Stored)
    }

    /// Uploads `material` as material 0, an SPMM's residual basis as `basis` says.
    ///
    /// # Errors
    /// When packing or uploading fails.
    pub fn with_basis(
        ctx: &GpuContext,
        material: &ResolvedMaterial,
        basis: GpuBasis,
    ) -> Result<GpuEvaluator> {
        let packed = pack_materials(std::slice::from_ref(material), basis)?;
        let device = &ctx.device;
        let heap = Heap::upload(device, packed.heap.words(), ctx.max_binding_bytes())?;
        let materials =
            storage_buffer(device, "velvet materials", bytemuck::cast_slice(&packed.materials));
        let hl = heap_layout(device);
        let query_layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("velvet eval queries"),
            entries: &[storage_entry(0, true), storage_entry(1, false), uniform_entry(2, false)],
        });
        let spec = Specialization::of(&packed.materials, heap.split());
        let pipeline = compute_pipeline(
            device,
            "spmm_eval",
            &shaders::eval_module(),
            "spmm_eval_main",
            &[&hl, &query_layout],
            Some(Specialization { pair_lights: Some(false), ..spec }),
        );
        let heap_group = heap_bind_group(device, &hl, &heap, &materials);
        Ok(GpuEvaluator {
            device: device.clone(),
            queue: ctx.queue.clone(),
            pipeline,
            pair_pipeline: std::sync::OnceLock::new(),
            hl,
            spec,
            heap_group,
            query_layout,
            heap,
        })
    }

    /// The heap as uploaded (its split shows whether the multi-binding path is in use).
    pub fn heap(&self) -> &Heap {
        &self.heap
    }

    /// Evaluates every query; returns linear RGB per query and the GPU wall time of the dispatch
    /// in seconds (submission to completion).
    ///
    /// # Errors
    /// On a device failure.
    pub fn eval(&self, queries: &[EvalQuery]) -> Result<(Vec<[f32; 3]>, f64)> {
        self.dispatch(queries, false, [NO_PICK; 2])
    }

    /// As [`GpuEvaluator::eval`], with an SPMM's residual interpolated on the light side from
    /// the one captured light direction that `pick` (in [0, 1)) chooses among the three of
    /// each query's light direction, as the frame kernel does for the ambient-occlusion
    /// direction (`pick_corner` in `spmm.wgsl`): the corners' interpolation weights in turn
    /// divide [0, 1), and the corner whose interval holds `pick` gets weight 1.
    ///
    /// # Errors
    /// A `pick` outside [0, 1), or a device failure.
    pub fn eval_picked(&self, queries: &[EvalQuery], pick: f32) -> Result<(Vec<[f32; 3]>, f64)> {
        if !(0.0..1.0).contains(&pick) {
            return Err(GpuError::Invalid(format!("corner pick {pick}: expected 0 <= pick < 1")));
        }
        self.dispatch(queries, false, [pick, NO_PICK])
    }

    /// As [`GpuEvaluator::eval`], with queries 2 i and 2 i + 1 evaluated together the way the
    /// frame kernel shades two lights at one hit (`spmm_eval_pair`): each pair must share its
    /// texel, view direction and component limit. A pair with a direction below the horizon,
    /// or a material that is not an SPMM, is evaluated one query at a time.
    ///
    /// # Errors
    /// An odd number of queries, a pair that differs in anything but its light direction, or a
    /// device failure.
    pub fn eval_pairs(&self, queries: &[EvalQuery]) -> Result<(Vec<[f32; 3]>, f64)> {
        check_pairs(queries)?;
        self.dispatch(queries, true, [NO_PICK; 2])
    }

    /// As [`GpuEvaluator::eval_pairs`], with each pair's first and second light direction
    /// picked as [`GpuEvaluator::eval_picked`] says by `picks[0]` and `picks[1]` (negative:
    /// all three corners).
    ///
    /// # Errors
    /// As [`GpuEvaluator::eval_pairs`], or a pick of 1 or more.
    pub fn eval_pairs_picked(
        &self,
        queries: &[EvalQuery],
        picks: [f32; 2],
    ) -> Result<(Vec<[f32; 3]>, f64)> {
        if let Some(p) = picks.iter().find(|p| p.is_nan() || **p >= 1.0) {
            return Err(GpuError::Invalid(format!("corner pick {p}: expected a value below 1")));
        }
        check_pairs(queries)?;
        self.dispatch(queries, true, picks)
    }

    fn dispatch(
        &self,
        queries: &[EvalQuery],
        pairs: bool,
        picks: [f32; 2],
    ) -> Result<(Vec<[f32; 3]>, f64)> {
        if queries.is_empty() {
            return Ok((Vec::new(), 0.0));
        }
        let n =
            u32::try_from(queries.len()).ok().filter(|&n| n <= 65_535 * 64).ok_or_else(|| {
                GpuError::Invalid(format!("{} queries: at most 4194240", queries.len()))
            })?;
        let q: Vec<GpuEvalQuery> = queries
            .iter()
            .map(|q| GpuEvalQuery {
                wi: q.wi.extend(f32::from_bits(q.texel)).to_array(),
                wo: q.wo.extend(f32::from_bits(q.components)).to_array(),
            })
            .collect();
        let d = &self.device;
        let qbuf = storage_buffer(d, "velvet eval queries", bytemuck::cast_slice(&q));
        let size = queries.len() as u64 * 16;
        let results = d.create_buffer(&wgpu::BufferDescriptor {
            label: Some("velvet eval results"),
            size,
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
            mapped_at_creation: false,
        });
        let count = d.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("velvet eval count"),
            contents: bytemuck::cast_slice(&[n, picks[0].to_bits(), picks[1].to_bits(), 0]),
            usage: wgpu::BufferUsages::UNIFORM,
        });
        let group = d.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("velvet eval queries"),
            layout: &self.query_layout,
            entries: &[
                wgpu::BindGroupEntry { binding: 0, resource: qbuf.as_entire_binding() },
                wgpu::BindGroupEntry { binding: 1, resource: results.as_entire_binding() },
                wgpu::BindGroupEntry { binding: 2, resource: count.as_entire_binding() },
            ],
        });
        let mut enc = d.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: None });
        {
            let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("spmm_eval"),
                timestamp_writes: None,
            });
            let pipeline = if pairs {
                self.pair_pipeline.get_or_init(|| {
                    compute_pipeline(
                        d,
                        "spmm_eval_pairs",
                        &shaders::eval_module(),
                        "spmm_eval_main",
                        &[&self.hl, &self.query_layout],
                        Some(Specialization { pair_lights: Some(true), ..self.spec }),
                    )
                })
            } else {
                &self.pipeline
            };
            pass.set_pipeline(pipeline);
            pass.set_bind_group(0, &self.heap_group, &[]);
            pass.set_bind_group(1, &group, &[]);
            let invocations = if pairs { n / 2 } else { n };
            pass.dispatch_workgroups(invocations.div_ceil(64).max(1), 1, 1);
        }
        let start = Instant::now();
        self.queue.submit([enc.finish()]);
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| GpuError::Device(format!("waiting for the GPU: {e}")))?;
        let secs = start.elapsed().as_secs_f64();
        let bytes = read_buffer(d, &self.queue, &results, size)?;
        let v: &[[f32; 4]] = bytemuck::cast_slice(&bytes);
        Ok((v.iter().map(|r| [r[0], r[1], r[2]]).collect(), secs))
    }
}

/// The BVH traversal kernel on its own (`trace_test.wgsl`): closest and any hit of given rays
/// against a scene's geometry (the GPU half of the traversal tests).
#[derive(Debug)]
pub struct GpuTracer {
    device: wgpu::Device,
    queue: wgpu::Queue,
    pipeline: wgpu::ComputePipeline,
    ray_layout: wgpu::BindGroupLayout,
    scene_group: wgpu::BindGroup,
    node_count: u32,
}

/// A GPU hit: `triangle` is `u32::MAX` for a miss.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GpuHit {
    pub t: f32,
    pub triangle: u32,
    pub u: f32,
    pub v: f32,
    /// The any-hit query's answer.
    pub any: bool,
    /// `occluded_pair` of this ray and its partner (ray `i ^ 1`, or this ray itself for the
    /// last of an odd count), both from this ray's origin and `t_min`: this ray's answer and
    /// the partner direction's.
    pub pair: [bool; 2],
}

impl GpuTracer {
    /// Uploads `geometry`'s triangles, vertices and nodes.
    pub fn new(ctx: &GpuContext, geometry: &velvet_scene::SceneGeometry) -> GpuTracer {
        let d = &ctx.device;
        let scene_layout = d.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("velvet trace test scene"),
            entries: &[storage_entry(0, true), storage_entry(1, true), storage_entry(2, true)],
        });
        let ray_layout = d.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some("velvet trace test rays"),
            entries: &[
                storage_entry(0, true),
                storage_entry(1, false),
                storage_entry(2, false),
                uniform_entry(3, false),
            ],
        });
        let pipeline = compute_pipeline(
            d,
            "trace_test",
            &shaders::trace_test_module(),
            "trace_test_main",
            &[&ray_layout, &scene_layout],
            None,
        );
        let t = storage_buffer(d, "triangles", bytemuck::cast_slice(&geometry.triangles));
        let v = storage_buffer(d, "vertices", bytemuck::cast_slice(&geometry.vertices));
        let n = storage_buffer(d, "nodes", bytemuck::cast_slice(&geometry.bvh.nodes));
        let scene_group = d.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("velvet trace test scene"),
            layout: &scene_layout,
            entries: &[
                wgpu::BindGroupEntry { binding: 0, resource: t.as_entire_binding() },
                wgpu::BindGroupEntry { binding: 1, resource: v.as_entire_binding() },
                wgpu::BindGroupEntry { binding: 2, resource: n.as_entire_binding() },
            ],
        });
        GpuTracer {
            device: d.clone(),
            queue: ctx.queue.clone(),
            pipeline,
            ray_layout,
            scene_group,
            node_count: geometry.bvh.nodes.len() as u32,
        }
    }

    /// Traces `rays` (at most 4194240).
    ///
    /// # Errors
    /// On a device failure or too many rays.
    pub fn trace(&self, rays: &[velvet_scene::Ray]) -> Result<Vec<GpuHit>> {
        if rays.is_empty() {
            return Ok(Vec::new());
        }
        let n = u32::try_from(rays.len())
            .ok()
            .filter(|&n| n <= 65_535 * 64)
            .ok_or_else(|| GpuError::Invalid(format!("{} rays: at most 4194240", rays.len())))?;
        let r: Vec<crate::layout::GpuTestRay> = rays
            .iter()
            .map(|r| crate::layout::GpuTestRay {
                origin: r.origin.extend(r.t_min).to_array(),
                dir: r.dir.extend(r.t_max).to_array(),
            })
            .collect();
        let d = &self.device;
        let rbuf = storage_buffer(d, "rays", bytemuck::cast_slice(&r));
        let mk = |size: u64| {
            d.create_buffer(&wgpu::BufferDescriptor {
                label: Some("velvet trace test out"),
                size,
                usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
                mapped_at_creation: false,
            })
        };
        let closest = mk(rays.len() as u64 * 16);
        let any = mk(rays.len() as u64 * 4);
        let params = d.create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some("velvet trace test params"),
            contents: bytemuck::cast_slice(&[n, self.node_count, 0, 0]),
            usage: wgpu::BufferUsages::UNIFORM,
        });
        let group = d.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some("velvet trace test rays"),
            layout: &self.ray_layout,
            entries: &[
                wgpu::BindGroupEntry { binding: 0, resource: rbuf.as_entire_binding() },
                wgpu::BindGroupEntry { binding: 1, resource: closest.as_entire_binding() },
                wgpu::BindGroupEntry { binding: 2, resource: any.as_entire_binding() },
                wgpu::BindGroupEntry { binding: 3, resource: params.as_entire_binding() },
            ],
        });
        let mut enc = d.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: None });
        {
            let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("trace_test"),
                timestamp_writes: None,
            });
            pass.set_pipeline(&self.pipeline);
            pass.set_bind_group(0, &group, &[]);
            pass.set_bind_group(1, &self.scene_group, &[]);
            pass.dispatch_workgroups(n.div_ceil(64), 1, 1);
        }
        self.queue.submit([enc.finish()]);
        let c = read_buffer(d, &self.queue, &closest, closest.size())?;
        let a = read_buffer(d, &self.queue, &any, any.size())?;
        let c: &[[f32; 4]] = bytemuck::cast_slice(&c);
        let a: &[u32] = bytemuck::cast_slice(&a);
        Ok(c.iter()
            .zip(a)
            .map(|(h, &any)| GpuHit {
                t: h[0],
                triangle: h[1].to_bits(),
                u: h[2],
                v: h[3],
                any: any & 1 != 0,
                pair: [any & 2 != 0, any & 4 != 0],
            })
            .collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_uniform_pick_chooses_each_corner_with_its_weight() {
        let light = [(7, 0.2), (3, 0.5), (9, 0.3)];
        let n = 10_000;
        let mut count = std::collections::HashMap::new();
        for i in 0..n {
            let picked = pick_corner(light, (i as f32 + 0.5) / n as f32);
            assert_eq!((picked[0].1, picked[1].1, picked[2].1), (1.0, 0.0, 0.0));
            assert!(picked.iter().all(|p| p.0 == picked[0].0), "{picked:?}");
            *count.entry(picked[0].0).or_insert(0) += 1;
        }
        for (id, w) in light {
            let f = count[&id] as f32 / n as f32;
            assert!((f - w).abs() <= 2.0 / n as f32, "corner {id}: {f} of the picks, weight {w}");
        }
        // A zero weight is never picked; no pick leaves the weights alone.
        let edge = [(1, 0.0), (2, 1.0), (3, 0.0)];
        assert!((0..100).all(|i| pick_corner(edge, i as f32 / 100.0)[0].0 == 2));
        assert_eq!(pick_corner(light, -1.0), light);
    }
}
