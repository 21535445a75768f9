//! Roofline micro-benchmarks (`micro.wgsl`) and the operation counts of one SPMM evaluation.
//!
//! Two kernels bound what a device can do: [`stream_read`] reads a buffer well above the
//! last-level cache once (memory bandwidth, GB/s) and [`fma_chain`] runs independent chains of
//! fused multiply-adds (fp32 throughput, GFLOP/s). Both are timed with GPU timestamps where the
//! device has them, else with the wall clock, and both reduce their work to a checksum the host
//! compares with a CPU reference, so a broken or optimised-away kernel cannot report a speed.
//!
//! [`SpmmEvalCost`] counts the flops and heap bytes of one `spmm_eval` call (`spmm.wgsl`,
//! `lobes.wgsl`, `interp.wgsl`) for a model's lobe mix, residual components and direction
//! tables. The per-block counts in [`costs`] are hand counts of the WGSL under the rules of
//! [`OpCount`]; a test recounts every block from the parsed shaders with naga, so a shader edit
//! that changes them fails until the table follows.

use std::time::Instant;

use bytemuck::{Pod, Zeroable};
use glam::Vec3;
use velvet_btf::interp::{DirectionTable, Outside, Projection, RECORD_LEN, slot};
use velvet_spmm::model::{ResidualLayout, Spmm};
use wgpu::util::DeviceExt;

use crate::basis::GpuBasis;
use crate::context::GpuContext;
use crate::error::{GpuError, Result};
use crate::gpu_util::{compute_pipeline, map_read, read_buffer, storage_entry, uniform_entry};
use crate::layout::BasisFormat;

/// The micro-benchmark shader source.
pub const MICRO_WGSL: &str = include_str!("shaders/micro.wgsl");

/// Invocations per workgroup of every micro kernel (`micro.wgsl`).
pub const WORKGROUP: u32 = 256;

/// Buffer size [`stream_read`] aims for: far above any last-level cache (an H100 has 50 MB).
pub const STREAM_TARGET_BYTES: u64 = 1 << 30;

/// Scalar FMAs per loop trip of `micro_fma` (8 vec4 FMAs).
pub const FMAS_PER_ITERATION: u64 = 32;

/// Largest `micro_fma` trip count: the chains stay exact integers below 2^24.
pub const FMA_MAX_ITERATIONS: u32 = 1 << 20;

/// Largest workgroup count of one dispatch along x that every device accepts.
const MAX_WORKGROUPS: u32 = 65_535;

/// Uniform of the micro kernels (32 bytes; WGSL `MicroParams` in `micro.wgsl`).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct GpuMicroParams {
    /// `vec4<u32>` elements of the data buffer.
    pub count: u32,
    /// Invocations of the dispatch (the grid stride).
    pub threads: u32,
    /// `micro_fma` loop trips.
    pub iterations: u32,
    /// Fill pattern seed.
    pub seed: u32,
    /// FMA multiplier.
    pub mul: f32,
    /// FMA addend.
    pub add: f32,
    pub _pad0: u32,
    pub _pad1: u32,
}

/// How a kernel was timed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum TimeSource {
    /// Timestamps written by the GPU at the start and end of the pass.
    GpuTimestamps,
    /// Submission to completion on the host clock (the device has no timestamps).
    WallClock,
}

impl TimeSource {
    /// `gpu-timestamps` or `wall-clock`.
    pub fn name(self) -> &'static str {
        match self {
            TimeSource::GpuTimestamps => "gpu-timestamps",
            TimeSource::WallClock => "wall-clock",
        }
    }
}

/// Times of the repetitions of one kernel.
#[derive(Clone, Debug, PartialEq)]
pub struct KernelTimes {
    /// Milliseconds per repetition.
    pub ms: Vec<f64>,
    /// How they were measured.
    pub source: TimeSource,
}

impl KernelTimes {
    /// The fastest repetition, milliseconds.
    pub fn best(&self) -> f64 {
        self.ms.iter().copied().fold(f64::INFINITY, f64::min)
    }

    /// The median repetition, milliseconds.
    pub fn median(&self) -> f64 {
        let mut v = self.ms.clone();
        v.sort_by(f64::total_cmp);
        match v.len() {
            0 => f64::NAN,
            n if n % 2 == 1 => v[n / 2],
            n => 0.5 * (v[n / 2 - 1] + v[n / 2]),
        }
    }
}

/// What [`stream_read`] measured.
#[derive(Clone, Debug, PartialEq)]
pub struct StreamResult {
    /// Bytes read per repetition.
    pub bytes: u64,
    /// Workgroups of the dispatch.
    pub workgroups: u32,
    pub times: KernelTimes,
    /// Wrapping u32 sum of every word, as the GPU computed it.
    pub checksum: u32,
    /// The same sum on the CPU ([`stream_checksum_reference`]).
    pub expected: u32,
}

impl StreamResult {
    /// Bandwidth of the fastest repetition, GB/s (10^9 bytes per second).
    pub fn gb_per_s(&self) -> f64 {
        self.bytes as f64 / (self.times.best() * 1e-3) / 1e9
    }

    /// Bandwidth of the median repetition, GB/s.
    pub fn gb_per_s_median(&self) -> f64 {
        self.bytes as f64 / (self.times.median() * 1e-3) / 1e9
    }

    /// Whether the GPU's checksum is the CPU's.
    pub fn checksum_ok(&self) -> bool {
        self.checksum == self.expected
    }
}

/// What [`fma_chain`] measured.
#[derive(Clone, Debug, PartialEq)]
pub struct FmaResult {
    /// Workgroups of the dispatch.
    pub workgroups: u32,
    /// Loop trips per invocation.
    pub iterations: u32,
    pub times: KernelTimes,
    /// Wrapping u32 sum of every chain's final value, as the GPU computed it.
    pub checksum: u32,
    /// The same sum on the CPU ([`fma_checksum_reference`]).
    pub expected: u32,
}

impl FmaResult {
    /// Invocations of the dispatch.
    pub fn threads(&self) -> u64 {
        self.workgroups as u64 * WORKGROUP as u64
    }

    /// Floating-point operations per repetition (an FMA counts as two).
    pub fn flops(&self) -> f64 {
        (self.threads() * self.iterations as u64 * FMAS_PER_ITERATION * 2) as f64
    }

    /// Throughput of the fastest repetition, GFLOP/s.
    pub fn gflop_per_s(&self) -> f64 {
        self.flops() / (self.times.best() * 1e-3) / 1e9
    }

    /// Throughput of the median repetition, GFLOP/s.
    pub fn gflop_per_s_median(&self) -> f64 {
        self.flops() / (self.times.median() * 1e-3) / 1e9
    }

    /// Whether the GPU's checksum is the CPU's.
    pub fn checksum_ok(&self) -> bool {
        self.checksum == self.expected
    }
}

/// Word `v` of the fill pattern before the seed is applied (PCG hash, as `micro_word`).
pub fn micro_word(v: u32) -> u32 {
    let s = v.wrapping_mul(747_796_405).wrapping_add(2_891_336_453);
    let w = ((s >> ((s >> 28) + 4)) ^ s).wrapping_mul(277_803_737);
    (w >> 22) ^ w
}

/// The wrapping u32 sum of the first `words` words of the fill pattern with `seed`.
pub fn stream_checksum_reference(words: u64, seed: u32) -> u32 {
    (0..words).fold(0u32, |acc, i| acc.wrapping_add(micro_word(i as u32 ^ seed)))
}

/// The wrapping u32 sum over `threads` invocations and their 8 chains of the final chain value
/// `(g & 7) + j + 4 * iterations` (closed form of `micro_fma` with mul = add = 1).
pub fn fma_checksum_reference(threads: u64, iterations: u32) -> u32 {
    let trips = 4 * iterations as u64;
    (0..threads).fold(0u32, |acc, g| {
        let lane: u64 = (0..8).map(|j| (g & 7) + j + trips).sum();
        acc.wrapping_add(lane as u32)
    })
}

/// The largest streaming buffer this device allows, up to [`STREAM_TARGET_BYTES`], a multiple
/// of one element per invocation of a workgroup (4 KiB).
pub fn stream_capacity(ctx: &GpuContext) -> u64 {
    let limit = ctx.limits.max_storage_buffer_binding_size.min(ctx.limits.max_buffer_size);
    let unit = 16 * WORKGROUP as u64;
    (STREAM_TARGET_BYTES.min(limit) / unit) * unit
}

fn params_buffer(device: &wgpu::Device, p: &GpuMicroParams) -> wgpu::Buffer {
    device.create_buffer_init(&wgpu::util::BufferInitDescriptor {
        label: Some("velvet micro params"),
        contents: bytemuck::bytes_of(p),
        usage: wgpu::BufferUsages::UNIFORM,
    })
}

fn partials_buffer(device: &wgpu::Device, workgroups: u32) -> wgpu::Buffer {
    device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("velvet micro partials"),
        size: workgroups as u64 * 4,
        usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC,
        mapped_at_creation: false,
    })
}

fn bind_group(
    device: &wgpu::Device,
    layout: &wgpu::BindGroupLayout,
    entries: &[(u32, &wgpu::Buffer)],
) -> wgpu::BindGroup {
    let entries: Vec<wgpu::BindGroupEntry<'_>> = entries
        .iter()
        .map(|(b, buf)| wgpu::BindGroupEntry { binding: *b, resource: buf.as_entire_binding() })
        .collect();
    device.create_bind_group(&wgpu::BindGroupDescriptor {
        label: Some("velvet micro"),
        layout,
        entries: &entries,
    })
}

fn layout(device: &wgpu::Device, entries: &[wgpu::BindGroupLayoutEntry]) -> wgpu::BindGroupLayout {
    device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
        label: Some("velvet micro"),
        entries,
    })
}

fn wait(device: &wgpu::Device) -> Result<()> {
    device
        .poll(wgpu::PollType::wait_indefinitely())
        .map(|_| ())
        .map_err(|e| GpuError::Device(format!("waiting for the GPU: {e}")))
}

/// Runs `reps` passes of one dispatch of `pipeline` and returns their times: from timestamps
/// when the device has them (all passes in one submission), else one submission per pass on
/// the host clock.
fn time_dispatches(
    ctx: &GpuContext,
    pipeline: &wgpu::ComputePipeline,
    group: &wgpu::BindGroup,
    workgroups: u32,
    reps: u32,
) -> Result<KernelTimes> {
    let reps = reps.max(1);
    let d = &ctx.device;
    let record = |enc: &mut wgpu::CommandEncoder,
                  ts: Option<wgpu::ComputePassTimestampWrites<'_>>| {
        let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
            label: Some("velvet micro"),
            timestamp_writes: ts,
        });
        pass.set_pipeline(pipeline);
        pass.set_bind_group(0, group, &[]);
        pass.dispatch_workgroups(workgroups, 1, 1);
    };
    if ctx.timestamps {
        let count = 2 * reps;
        let queries = d.create_query_set(&wgpu::QuerySetDescriptor {
            label: Some("velvet micro timestamps"),
            ty: wgpu::QueryType::Timestamp,
            count,
        });
        let size = count as u64 * 8;
        let resolve = d.create_buffer(&wgpu::BufferDescriptor {
            label: Some("velvet micro timestamp resolve"),
            size,
            usage: wgpu::BufferUsages::QUERY_RESOLVE | wgpu::BufferUsages::COPY_SRC,
            mapped_at_creation: false,
        });
        let readback = d.create_buffer(&wgpu::BufferDescriptor {
            label: Some("velvet micro timestamp readback"),
            size,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let mut enc = d.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: None });
        for r in 0..reps {
            record(
                &mut enc,
                Some(wgpu::ComputePassTimestampWrites {
                    query_set: &queries,
                    beginning_of_pass_write_index: Some(2 * r),
                    end_of_pass_write_index: Some(2 * r + 1),
                }),
            );
        }
        enc.resolve_query_set(&queries, 0..count, &resolve, 0);
        enc.copy_buffer_to_buffer(&resolve, 0, &readback, 0, size);
        ctx.queue.submit([enc.finish()]);
        let bytes = map_read(d, &readback)?;
        let ticks: &[u64] = bytemuck::cast_slice(&bytes);
        let period_ns = ctx.queue.get_timestamp_period() as f64;
        let ms = (0..reps as usize)
            .map(|r| ticks[2 * r + 1].saturating_sub(ticks[2 * r]) as f64 * period_ns * 1e-6)
            .collect();
        return Ok(KernelTimes { ms, source: TimeSource::GpuTimestamps });
    }
    let mut ms = Vec::with_capacity(reps as usize);
    for _ in 0..reps {
        let mut enc = d.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: None });
        record(&mut enc, None);
        let start = Instant::now();
        ctx.queue.submit([enc.finish()]);
        wait(d)?;
        ms.push(start.elapsed().as_secs_f64() * 1e3);
    }
    Ok(KernelTimes { ms, source: TimeSource::WallClock })
}

/// Wrapping sum of the u32 partials the last pass wrote.
fn read_checksum(ctx: &GpuContext, partials: &wgpu::Buffer) -> Result<u32> {
    let bytes = read_buffer(&ctx.device, &ctx.queue, partials, partials.size())?;
    let words: &[u32] = bytemuck::cast_slice(&bytes);
    Ok(words.iter().fold(0u32, |a, &w| a.wrapping_add(w)))
}

/// Fills a buffer of `bytes` (rounded down to 4 KiB, at most [`stream_capacity`]) with the
/// seeded pattern on the GPU, then reads all of it `reps` times with `micro_stream` and checks
/// the wrapping sum of its words against the CPU.
///
/// # Errors
/// When `bytes` is below 4 KiB or on a device failure. A wrong checksum is reported in the
/// result, not as an error.
pub fn stream_read(ctx: &GpuContext, bytes: u64, reps: u32) -> Result<StreamResult> {
    let unit = 16 * WORKGROUP as u64;
    let bytes = (bytes.min(stream_capacity(ctx)) / unit) * unit;
    if bytes == 0 {
        return Err(GpuError::Invalid(format!(
            "stream benchmark: at least {unit} bytes are needed (device allows {})",
            stream_capacity(ctx)
        )));
    }
    let count = u32::try_from(bytes / 16)
        .map_err(|_| GpuError::Invalid(format!("stream benchmark: {bytes} bytes is too many")))?;
    // About eight elements per invocation.
    let workgroups = count.div_ceil(WORKGROUP * 8).clamp(1, MAX_WORKGROUPS);
    let threads = workgroups * WORKGROUP;
    let seed = 0x5eed_u32;
    let d = &ctx.device;
    let data = d.create_buffer(&wgpu::BufferDescriptor {
        label: Some("velvet micro stream data"),
        size: bytes,
        usage: wgpu::BufferUsages::STORAGE,
        mapped_at_creation: false,
    });
    let params = params_buffer(
        d,
        &GpuMicroParams { count, threads, seed, mul: 1.0, add: 1.0, ..Default::default() },
    );
    let partials = partials_buffer(d, workgroups);

    let fill_layout = layout(d, &[storage_entry(0, false), uniform_entry(1, false)]);
    let fill = compute_pipeline(d, "micro_fill", MICRO_WGSL, "micro_fill", &[&fill_layout], None);
    let fill_group = bind_group(d, &fill_layout, &[(0, &data), (1, &params)]);
    let stream_layout =
        layout(d, &[uniform_entry(1, false), storage_entry(2, true), storage_entry(3, false)]);
    let stream =
        compute_pipeline(d, "micro_stream", MICRO_WGSL, "micro_stream", &[&stream_layout], None);
    let stream_group = bind_group(d, &stream_layout, &[(1, &params), (2, &data), (3, &partials)]);

    let mut enc = d.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: None });
    {
        let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
            label: Some("micro_fill"),
            timestamp_writes: None,
        });
        pass.set_pipeline(&fill);
        pass.set_bind_group(0, &fill_group, &[]);
        pass.dispatch_workgroups(workgroups, 1, 1);
    }
    ctx.queue.submit([enc.finish()]);
    // One untimed pass first: caches, clocks and lazily compiled pipelines settle.
    time_dispatches(ctx, &stream, &stream_group, workgroups, 1)?;
    let times = time_dispatches(ctx, &stream, &stream_group, workgroups, reps)?;
    let checksum = read_checksum(ctx, &partials)?;
    let expected = stream_checksum_reference(bytes / 4, seed);
    Ok(StreamResult { bytes, workgroups, times, checksum, expected })
}

/// Runs `micro_fma` with `workgroups` (1..=65535) workgroups of `iterations`
/// (1..=[`FMA_MAX_ITERATIONS`]) loop trips, `reps` times, and checks its checksum.
///
/// # Errors
/// On arguments out of range or a device failure.
pub fn fma_chain(
    ctx: &GpuContext,
    workgroups: u32,
    iterations: u32,
    reps: u32,
) -> Result<FmaResult> {
    if !(1..=MAX_WORKGROUPS).contains(&workgroups)
        || !(1..=FMA_MAX_ITERATIONS).contains(&iterations)
    {
        return Err(GpuError::Invalid(format!(
            "FMA benchmark: {workgroups} workgroups x {iterations} iterations is out of range \
             (1..={MAX_WORKGROUPS} x 1..={FMA_MAX_ITERATIONS})"
        )));
    }
    let d = &ctx.device;
    let params = params_buffer(
        d,
        &GpuMicroParams {
            threads: workgroups * WORKGROUP,
            iterations,
            mul: 1.0,
            add: 1.0,
            ..Default::default()
        },
    );
    let partials = partials_buffer(d, workgroups);
    let fma_layout = layout(d, &[uniform_entry(1, false), storage_entry(3, false)]);
    let fma = compute_pipeline(d, "micro_fma", MICRO_WGSL, "micro_fma", &[&fma_layout], None);
    let group = bind_group(d, &fma_layout, &[(1, &params), (3, &partials)]);
    time_dispatches(ctx, &fma, &group, workgroups, 1)?;
    let times = time_dispatches(ctx, &fma, &group, workgroups, reps)?;
    let checksum = read_checksum(ctx, &partials)?;
    let threads = workgroups as u64 * WORKGROUP as u64;
    Ok(FmaResult {
        workgroups,
        iterations,
        times,
        checksum,
        expected: fma_checksum_reference(threads, iterations),
    })
}

/// [`fma_chain`] sized for this device: starting small, the workgroups (up to 8192) and then
/// the iterations grow until one repetition takes at least `target_ms`.
///
/// # Errors
/// As [`fma_chain`].
pub fn fma_calibrated(ctx: &GpuContext, target_ms: f64, reps: u32) -> Result<FmaResult> {
    const MAX_GROUPS: u32 = 8192;
    let (mut workgroups, mut iterations) = (64u32, 256u32);
    loop {
        let probe = fma_chain(ctx, workgroups, iterations, 1)?;
        let t = probe.times.best();
        if t >= target_ms || (workgroups >= MAX_GROUPS && iterations >= FMA_MAX_ITERATIONS) {
            break;
        }
        let grow = (target_ms / t.max(1e-6)).ceil().clamp(2.0, 16.0) as u32;
        if workgroups < MAX_GROUPS {
            workgroups = (workgroups * grow).min(MAX_GROUPS);
        } else {
            iterations = (iterations * grow).min(FMA_MAX_ITERATIONS);
        }
    }
    fma_chain(ctx, workgroups, iterations, reps)
}

/// Flops and 32-bit heap words of a piece of WGSL.
///
/// Counting rules (the same for the hand counts in [`costs`] and for the naga recount in the
/// tests): an f32 add, subtract, multiply or divide counts one flop per vector component;
/// `dot` of n components 2n - 1; `length` of n components 2n (squares, sums, square root);
/// `sqrt`, `exp2`, `log2` one; `fma` two per component. Negation, comparisons, `min`, `max`,
/// `clamp`, `abs`, `select`, conversions, `unpack2x16float`, `unpack4x8snorm`, `unpack4xI8` and integer
/// arithmetic count nothing. Every call of `hw` (one word of the material heap, `heap.wgsl`)
/// reads 4 bytes and every call of `hw4` (four aligned words in one load) 16; the helpers built
/// on them (`hf`, `hvec3`, `hbyte`, `hu16`, `hhalf`, `hsnorm8`, `hf4`) count their calls.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct OpCount {
    pub flops: u32,
    pub words: u32,
}

impl OpCount {
    const fn new(flops: u32, words: u32) -> OpCount {
        OpCount { flops, words }
    }
}

/// Hand counts of the blocks of the SPMM evaluation (rules: [`OpCount`]). A block's count
/// leaves out the calls it makes to the functions [`SpmmEvalCost`] composes itself: `lobe_f`,
/// `lobe_eval_pair`, `basis_rgb`, `tap_f16`, `tap_f32`, `tap_snorm8`, `load_table`,
/// `dir_weights`, `dir_weights_t`, `spmm_analytic_pair`, `spmm_residual`, `scalar_sums`,
/// `scalar_sums_pair`, `scalar_bytewise` and `spmm_residual_scalar_pair`.
///
/// The evaluation is split as in `spmm.wgsl`: `spmm_hit` reads once per hit what every light
/// needs (texel, up to [`SHARED_COEFFS`] residual coefficients, the view direction's weights);
/// `spmm_eval_pair` is the per-light part, for one light direction or two at once: it reads
/// the texel's lobes (indices, weights, dictionary records), and models with more components
/// the rest of their coefficients (the `_HEAP` blocks). The blocks count one direction; the
/// `_SECOND` blocks what a second direction evaluated with it adds (the lobe records, the view
/// direction in each lobe's frame and the scalar coefficient words come from the first).
pub mod costs {
    use super::OpCount;

    /// Residual coefficients `spmm_hit` keeps per hit (`SHARED_COEFFS` in `spmm.wgsl`).
    pub const SHARED_COEFFS: u32 = 8;

    /// `lobe_f` in `lobes.wgsl`, per `switch` case (the lobe model id): lambertian,
    /// Oren-Nayar, Blinn-Phong, Ward, Cook-Torrance, Lafortune, Ashikhmin-Shirley. The shared
    /// helpers `half_vec` (13 flops), `schlick` (7), `fast_exp` (2) and `fast_pow` (3) are
    /// counted in the cases that call them.
    pub const LOBE_F: [OpCount; 7] = [
        OpCount::new(0, 0),
        OpCount::new(6, 0),
        OpCount::new(17, 0),
        OpCount::new(16, 0),
        OpCount::new(35, 0),
        OpCount::new(10, 0),
        OpCount::new(36, 0),
    ];
    /// `lobe_eval_pair` for one direction without `lobe_f`: the 16-word record in four 16-byte
    /// loads (model, constants, frame), two directions rotated into the lobe frame (6 dots)
    /// and the cosine factor.
    pub const LOBE_EVAL: OpCount = OpCount::new(31, 16);
    /// What a second light direction adds to `lobe_eval_pair`: its rotation (3 dots) and its
    /// cosine factor.
    pub const LOBE_EVAL_SECOND: OpCount = OpCount::new(16, 0);
    /// `spmm_analytic_pair` per lobe, one direction: index (u16), RGB weight, `out.a +=`.
    pub const ANALYTIC_PER_LOBE: OpCount = OpCount::new(6, 4);
    /// What a second direction adds per lobe: `out.b += w * p.y`.
    pub const ANALYTIC_PER_LOBE_SECOND: OpCount = OpCount::new(6, 0);
    /// `spmm_analytic_pair` outside its loop: the cluster's first dictionary lobe.
    pub const ANALYTIC_SETUP: OpCount = OpCount::new(0, 1);
    /// `load_table`: the 10 words of a direction table's 12-word header the lookup uses.
    pub const LOAD_TABLE: OpCount = OpCount::new(0, 10);
    /// `dir_weights_t` before its loop for a direction above the horizon: projection, grid
    /// cell, the cell's candidate range (2 words).
    pub const DIR_SETUP: OpCount = OpCount::new(14, 2);
    /// `dir_weights_t`: what the below-horizon branch of the projection adds (not on the
    /// evaluation path: both directions are above the horizon there).
    pub const DIR_BELOW_HORIZON: OpCount = OpCount::new(6, 0);
    /// `dir_weights_t` per candidate triangle of the grid cell: reference, the 16-float record
    /// in four 16-byte loads, barycentric weights.
    pub const DIR_PER_CANDIDATE: OpCount = OpCount::new(12, 17);
    /// `dir_weights_t` after its loop: the rounding fallback when no candidate contains the
    /// point (rare; not on the modelled path).
    pub const DIR_FALLBACK: OpCount = OpCount::new(5, 3);
    /// `spmm_residual` outside its loops: the mean's weight and the 8 coefficients divided by
    /// 127 or 127^2 for the unscaled codes of an snorm8 tap (computed whatever the format).
    pub const RESIDUAL_SETUP: OpCount = OpCount::new(9, 0);
    /// `spmm_residual` per (view, light) tap, without the tap functions and the heap
    /// component loop: tap weight, `s += w * r`.
    pub const RESIDUAL_PER_TAP: OpCount = OpCount::new(7, 0);
    /// `spmm_residual` per tap and component with the coefficient read from the heap
    /// (K > [`SHARED_COEFFS`]), without `basis_rgb`: `r += c * b`.
    pub const RESIDUAL_PER_COMPONENT_HEAP: OpCount = OpCount::new(6, 1);
    /// `spmm_residual` per tap with the coefficients read from the heap: the mean times its
    /// weight (1, or an snorm8 basis' mean scale).
    pub const RESIDUAL_MEAN_HEAP: OpCount = OpCount::new(3, 0);
    /// `basis_rgb` of an f16 basis (three halves, one word each).
    pub const BASIS_F16: OpCount = OpCount::new(0, 3);
    /// `basis_rgb` of an f32 basis (three words).
    pub const BASIS_F32: OpCount = OpCount::new(0, 3);
    /// `basis_rgb` of an snorm8 basis (three bytes, one word each, each times 1 or its
    /// magnitude for the curve).
    pub const BASIS_SNORM8: OpCount = OpCount::new(3, 3);
    /// `tap_f16` per 16-byte load of the pair (four words).
    pub const TAP_F16_PER_LOAD: OpCount = OpCount::new(0, 4);
    /// `tap_f16` per half it combines (`s.c += a * h`; the halves of a load past vector
    /// [`SHARED_COEFFS`] are not combined).
    pub const TAP_F16_PER_HALF: OpCount = OpCount::new(2, 0);
    /// Halves `tap_f16` can combine: 3 x ([`SHARED_COEFFS`] + 1).
    pub const TAP_F16_HALVES: u32 = 27;
    /// Loads `tap_f16` can make.
    pub const TAP_F16_LOADS: u32 = 4;
    /// `tap_snorm8` per 16-byte load of the pair (four words).
    pub const TAP_SNORM8_PER_LOAD: OpCount = OpCount::new(0, 4);
    /// `tap_snorm8` per byte it combines (`s.c += a * v`; the padding bytes of the second
    /// load are not combined).
    pub const TAP_SNORM8_PER_BYTE: OpCount = OpCount::new(2, 0);
    /// Bytes `tap_snorm8` can combine: 3 x ([`SHARED_COEFFS`] + 1).
    pub const TAP_SNORM8_BYTES: u32 = 27;
    /// Loads `tap_snorm8` can make.
    pub const TAP_SNORM8_LOADS: u32 = 2;
    /// `tap_snorm8` per word it unpacks (`codes8x4`: the four codes times 1, or their
    /// magnitudes on the square curve; computed on both curves).
    pub const TAP_SNORM8_PER_WORD: OpCount = OpCount::new(4, 0);
    /// Words `tap_snorm8` can unpack: ceil([`TAP_SNORM8_BYTES`] / 4).
    pub const TAP_SNORM8_WORDS: u32 = 7;
    /// `tap_f32` per vector: one 16-byte load, `s += a * v`.
    pub const TAP_F32_PER_VECTOR: OpCount = OpCount::new(6, 4);
    /// `spmm_eval_pair` itself, per direction: analytic + residual (`pair_add`).
    pub const EVAL: OpCount = OpCount::new(3, 0);
    /// `spmm_hit` outside its loop: the texel's cluster and lobe count.
    pub const HIT_SETUP: OpCount = OpCount::new(0, 2);
    /// `spmm_hit` per kept residual coefficient.
    pub const HIT_PER_COEFF: OpCount = OpCount::new(0, 1);
    /// `spmm_hit`: the mean's scale of an RGB-layout snorm8 basis (one coefficient word).
    pub const HIT_MEAN_SCALE: OpCount = OpCount::new(0, 1);
    /// `spmm_hit` for scalar components: the mean's scale from the cluster's scale table and
    /// the texel's coefficient scale `2^e`.
    pub const HIT_SCALAR_SCALES: OpCount = OpCount::new(0, 2);
    /// (view, light) taps of the residual: 3 view weights x 3 light weights (a tap of weight
    /// exactly 0 is skipped; inside a triangle none is).
    pub const TAPS: u32 = 9;
    /// `scalar_sums` per tap (K <= [`SCALAR_FAST_COMPONENTS`]) besides its groups: the tap's
    /// weight and the 16-byte load of the mean's codes and components 0 to 12 (`tap_fma`);
    /// the same for a tap only the second direction of `scalar_sums_pair` has.
    pub const SCALAR_PER_TAP: OpCount = OpCount::new(1, 4);
    /// The second 16-byte load of a tap (components 13 to 28), where the limit passes 13.
    pub const SCALAR_SECOND_LOAD: OpCount = OpCount::new(0, 4);
    /// `tap_fma` per group of 4 codes it sums (`codes8x4`, `b += w * v`): the mean's 3 codes
    /// and component 0, then components 1 to 4, 5 to 8, ..., 25 to 28, each group only where
    /// the component limit reaches it.
    pub const SCALAR_PER_GROUP: OpCount = OpCount::new(12, 0);
    /// `scalar_sums_pair` per tap of the first direction (`tap_fma_pair`): the second
    /// direction's weight at the same tap (0 where it lacks the tap).
    pub const SCALAR_SHARED_WEIGHT: OpCount = OpCount::new(1, 0);
    /// `scalar_sums_pair` per light slot of the first direction, with two: the second
    /// direction's weight at that captured direction (a sum of three selects).
    pub const SCALAR_SHARED_SLOT: OpCount = OpCount::new(2, 0);
    /// `tap_fma_pair` per group of codes besides [`SCALAR_PER_GROUP`]: the second
    /// direction's `b += w * v` from the same decoded codes (weight 0 where it lacks the tap).
    pub const SCALAR_SHARED_GROUP: OpCount = OpCount::new(8, 0);
    /// Groups of codes a scalar tap can sum.
    pub const SCALAR_GROUPS: u32 = 8;
    /// `spmm_residual_scalar_pair` per direction after its taps besides the components: the
    /// mean's scale times its code sums, the texel's `2^e` times the components' sum, their
    /// sum, the curve's scale at the end.
    pub const SCALAR_COMBINE: OpCount = OpCount::new(12, 0);
    /// `group_rgb`, per direction and group of 4 components the limit reaches
    /// (`scalar_group_pair` returns at once for the others; components past the limit are
    /// selected away): 4 RGB coefficients times their code sums.
    pub const SCALAR_PER_COEFF_GROUP: OpCount = OpCount::new(21, 0);
    /// `spmm_residual_scalar_pair`'s `pair_add` of every group's result, reached or not, per
    /// direction.
    pub const SCALAR_GROUP_ADD: OpCount = OpCount::new(3, 0);
    /// Groups of components the scalar path can weigh.
    pub const SCALAR_COEFF_GROUPS: u32 = 8;
    /// `group_words`: the 16-byte load of a group's 12 coefficient codes, once for both
    /// directions, for each group the component limit reaches.
    pub const SCALAR_COEFF_LOAD: OpCount = OpCount::new(0, 4);
    /// `scalar_group_pair`: the 16-byte load of a group's four component scales from the
    /// cluster's table, once for both directions.
    pub const SCALAR_SCALE_LOAD: OpCount = OpCount::new(0, 4);
    /// `scalar_group_pair` per direction: the group's code sums times their scales.
    pub const SCALAR_SCALE_SUMS: OpCount = OpCount::new(4, 0);
    /// Components the scalar taps read in at most two loads (`SCALAR_FAST_COMPONENTS` in
    /// `spmm.wgsl`).
    pub const SCALAR_FAST_COMPONENTS: u32 = 29;
    /// `scalar_bytewise` (past [`SCALAR_FAST_COMPONENTS`]), per tap besides its components:
    /// the weight, the mean's 3 codes (`hsnorm8`) times its scale, `s += w * r`.
    pub const SCALAR_HEAP_PER_TAP: OpCount = OpCount::new(13, 3);
    /// The same per tap and component: the RGB coefficient codes (3 words), the component's
    /// scale (1 word) times the texel's `2^e` and the tap's code, times the codes.
    pub const SCALAR_HEAP_PER_COMPONENT: OpCount = OpCount::new(9, 5);
}

/// What an SPMM looks like to the cost model.
#[derive(Clone, Debug, PartialEq)]
pub struct SpmmStats {
    /// Mean lobes per texel.
    pub lobes_per_texel: f64,
    /// Mean lobes per texel of each model (by id; sums to `lobes_per_texel`).
    pub lobe_mix: [f64; 7],
    /// Residual components K stored.
    pub components: u32,
    /// How the residual basis is stored on the GPU.
    pub basis: BasisFormat,
    /// Scalar residual components (`velvet_spmm::model::ResidualLayout::Scalar`).
    pub scalar: bool,
    /// Mean candidate triangles `dir_weights_t` tests in the light table (see
    /// [`mean_candidates`]).
    pub light_candidates: f64,
    /// The same for the view table.
    pub view_candidates: f64,
}

/// Mean number of candidate triangles the grid lookup of `table` (the loop of
/// `dir_weights_t`) tests before it finds the containing one, over 4096 directions spread
/// uniformly in solid angle over the upper hemisphere (a Fibonacci lattice). A direction whose
/// triangle is not found among its cell's candidates counts all of them.
pub fn mean_candidates(table: &DirectionTable) -> f64 {
    const N: usize = 4096;
    let grid = table.grid();
    let origin = glam::Vec2::from_array(grid.origin);
    let inv_cell = glam::Vec2::from_array(grid.inv_cell_size);
    let res = grid.resolution;
    let (starts, refs, records) = (table.cell_starts(), table.cell_refs(), table.triangles());
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    let mut total = 0usize;
    for i in 0..N {
        let z = 1.0 - (i as f64 + 0.5) / N as f64;
        let r = (1.0 - z * z).sqrt();
        let phi = golden * i as f64;
        let d = Vec3::new((r * phi.cos()) as f32, (r * phi.sin()) as f32, z as f32);
        let p = table.project(d);
        let c = (p - origin) * inv_cell;
        let cx = (c.x as i32).clamp(0, res[0] as i32 - 1) as usize;
        let cy = (c.y as i32).clamp(0, res[1] as i32 - 1) as usize;
        let k = cy * res[0] as usize + cx;
        let (s, e) = (starts[k] as usize, starts[k + 1] as usize);
        let ids = table.weights(d).map(|(id, _)| id);
        let record_ids = |rec: &[f32; RECORD_LEN]| {
            [rec[slot::IDS] as u32, rec[slot::IDS + 1] as u32, rec[slot::IDS + 2] as u32]
        };
        let found = refs[s..e].iter().position(|&r| record_ids(&records[r as usize]) == ids);
        total += found.map_or(e - s, |j| j + 1);
    }
    total as f64 / N as f64
}

impl SpmmStats {
    /// The statistics of `model` with its residual basis uploaded as `basis` says.
    ///
    /// # Errors
    /// When a direction table cannot be built from the model's samplings.
    pub fn of(model: &Spmm, basis: GpuBasis) -> Result<SpmmStats> {
        let n = model.texel_count().max(1) as f64;
        let mut mix = [0f64; 7];
        for t in 0..model.texel_count() {
            for (lobe, _) in model.lobes_of(t) {
                mix[(lobe.model.id() as usize).min(6)] += 1.0;
            }
        }
        let table = |s| {
            DirectionTable::new(s, Projection::default(), Outside::default())
                .map_err(|e| GpuError::Invalid(format!("direction table: {e}")))
        };
        Ok(SpmmStats {
            lobes_per_texel: mix.iter().sum::<f64>() / n,
            lobe_mix: mix.map(|c| c / n),
            components: model.components() as u32,
            basis: crate::material::gpu_basis_format(model, basis),
            scalar: model.residual_layout() == ResidualLayout::Scalar,
            light_candidates: mean_candidates(&table(model.lights())?),
            view_candidates: mean_candidates(&table(model.views())?),
        })
    }

    /// The mean of several models' statistics (costs are linear in them, so the cost of the
    /// mean is the mean cost while the models agree on K and basis format). `None` for an
    /// empty list.
    pub fn mean(all: &[SpmmStats]) -> Option<SpmmStats> {
        let n = all.len() as f64;
        let first = all.first()?;
        let avg = |f: &dyn Fn(&SpmmStats) -> f64| all.iter().map(f).sum::<f64>() / n;
        Some(SpmmStats {
            lobes_per_texel: avg(&|s| s.lobes_per_texel),
            lobe_mix: std::array::from_fn(|m| avg(&|s| s.lobe_mix[m])),
            components: (avg(&|s| s.components as f64)).round() as u32,
            basis: first.basis,
            scalar: first.scalar,
            light_candidates: avg(&|s| s.light_candidates),
            view_candidates: avg(&|s| s.view_candidates),
        })
    }
}

/// Flops and bytes of one SPMM evaluation (`spmm_eval_hit` with the residual on), of a second
/// one evaluated with it (`spmm_eval_pair`, as the frame shades its lights two at a time), and
/// of the light-independent work per hit (`spmm_hit`) that every evaluation at that hit shares.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SpmmEvalCost {
    /// Flops per evaluation.
    pub flops: f64,
    /// Heap bytes read per evaluation (every word the WGSL reads, cached or not).
    pub bytes: f64,
    /// Of `bytes`, what the dictionary lobe records and the light table's records contribute
    /// (a few kB per material, cache resident in practice).
    pub table_bytes: f64,
    /// Of `bytes`, what one of the [`costs::TAPS`] residual taps reads (basis, and with more
    /// than [`costs::SHARED_COEFFS`] components the coefficients).
    pub tap_bytes: f64,
    /// Flops a second light direction adds to an evaluation (`spmm_eval_pair` with `two`).
    pub second_flops: f64,
    /// Heap bytes it adds: its light lookup and residual taps (the lobe records and the scalar
    /// coefficient words come from the first).
    pub second_bytes: f64,
    /// Flops per hit: the view-side `dir_weights`.
    pub hit_flops: f64,
    /// Heap bytes per hit: texel, kept coefficients, both tables' headers, the view-side
    /// lookup.
    pub hit_bytes: f64,
}

impl SpmmEvalCost {
    /// The cost for `stats` with `components` residual components evaluated (clamped to the
    /// model's K; `None` = all).
    pub fn of(stats: &SpmmStats, components: Option<u32>) -> SpmmEvalCost {
        use costs::*;
        let k = components.map_or(stats.components, |c| c.min(stats.components)) as f64;
        let f = |c: OpCount| c.flops as f64;
        let w = |c: OpCount| c.words as f64;
        // Analytic part: per lobe the lobe itself plus the loop's index, weight and sum; a
        // second direction its own rotation, lobe function and sum, no words.
        let (mut analytic_flops, mut analytic_words) = (0.0, w(ANALYTIC_SETUP));
        let mut second_analytic_flops = 0.0;
        for m in 0..7 {
            let all = stats.lobe_mix[m];
            analytic_flops += all * (f(LOBE_EVAL) + f(LOBE_F[m]) + f(ANALYTIC_PER_LOBE));
            second_analytic_flops +=
                all * (f(LOBE_EVAL_SECOND) + f(LOBE_F[m]) + f(ANALYTIC_PER_LOBE_SECOND));
            analytic_words += all * (w(LOBE_EVAL) + w(ANALYTIC_PER_LOBE));
        }
        let dir = |cands: f64| {
            (
                f(DIR_SETUP) + cands * f(DIR_PER_CANDIDATE),
                w(DIR_SETUP) + cands * w(DIR_PER_CANDIDATE),
            )
        };
        let (light_flops, light_words) = dir(stats.light_candidates);
        // The second direction reads everything of the residual again but the scalar
        // coefficient words.
        let (residual_flops, residual_words, tap_words, shared_words, second_residual_flops) =
            if stats.scalar {
                scalar_residual_cost(stats, k)
            } else {
                let (flops, words, tap) = rgb_residual_cost(stats, k);
                (flops, words, tap, 0.0, flops)
            };
        let (view_flops, view_words) = dir(stats.view_candidates);
        let kept_coeffs =
            if stats.scalar { 0.0 } else { stats.components.min(SHARED_COEFFS) as f64 };
        let mean_scale = if stats.scalar {
            w(HIT_SCALAR_SCALES)
        } else if stats.basis.curve().is_some() {
            w(HIT_MEAN_SCALE)
        } else {
            0.0
        };
        let hit_words =
            w(HIT_SETUP) + mean_scale + kept_coeffs * w(HIT_PER_COEFF) + w(LOAD_TABLE) + view_words;
        // The light table's header: read per evaluation (once for a pair), the view table's
        // per hit.
        let header = w(LOAD_TABLE);
        SpmmEvalCost {
            flops: f(EVAL) + analytic_flops + light_flops + residual_flops,
            bytes: 4.0 * (w(EVAL) + header + analytic_words + light_words + residual_words),
            table_bytes: 4.0 * (stats.lobes_per_texel * w(LOBE_EVAL) + header + light_words),
            tap_bytes: 4.0 * tap_words,
            second_flops: f(EVAL) + second_analytic_flops + light_flops + second_residual_flops,
            second_bytes: 4.0 * (w(EVAL) + light_words + residual_words - shared_words),
            hit_flops: view_flops,
            hit_bytes: 4.0 * hit_words,
        }
    }

    /// Flops per byte read.
    pub fn intensity(&self) -> f64 {
        self.flops / self.bytes
    }
}

/// Flops, heap words and words per tap of `spmm_residual` (RGB components) with `k` of them.
fn rgb_residual_cost(stats: &SpmmStats, k: f64) -> (f64, f64, f64) {
    use costs::*;
    let f = |c: OpCount| c.flops as f64;
    let w = |c: OpCount| c.words as f64;
    // Per tap: the vectors 0..=k from registers-held coefficients (K <= SHARED_COEFFS), or
    // word by word with the coefficients from the heap.
    let (tap_flops, tap_words) = if stats.components <= SHARED_COEFFS {
        match stats.basis {
            BasisFormat::F16 => {
                // Whole loads: every half of a load is combined (with weight 0 beyond k).
                let loads = ((3.0 * (k + 1.0) / 2.0).ceil() / 4.0).ceil();
                let halves = (8.0 * loads).min(TAP_F16_HALVES as f64);
                (halves * f(TAP_F16_PER_HALF), loads * w(TAP_F16_PER_LOAD))
            }
            BasisFormat::Snorm8 | BasisFormat::Snorm8Sq => {
                // Whole loads as for f16, 16 bytes each.
                let loads = ((3.0 * (k + 1.0) / 4.0).ceil() / 4.0).ceil();
                let bytes = (16.0 * loads).min(TAP_SNORM8_BYTES as f64);
                let unpacked = (4.0 * loads).min(TAP_SNORM8_WORDS as f64);
                (
                    bytes * f(TAP_SNORM8_PER_BYTE) + unpacked * f(TAP_SNORM8_PER_WORD),
                    loads * w(TAP_SNORM8_PER_LOAD),
                )
            }
            BasisFormat::F32 => {
                ((k + 1.0) * f(TAP_F32_PER_VECTOR), (k + 1.0) * w(TAP_F32_PER_VECTOR))
            }
        }
    } else {
        let basis = match stats.basis {
            BasisFormat::F16 => BASIS_F16,
            BasisFormat::Snorm8 | BasisFormat::Snorm8Sq => BASIS_SNORM8,
            BasisFormat::F32 => BASIS_F32,
        };
        let (comp, mean) = (RESIDUAL_PER_COMPONENT_HEAP, RESIDUAL_MEAN_HEAP);
        (
            f(mean) + f(basis) + k * (f(comp) + f(basis)),
            w(mean) + w(basis) + k * (w(comp) + w(basis)),
        )
    };
    let taps = TAPS as f64;
    (
        f(RESIDUAL_SETUP) + taps * (f(RESIDUAL_PER_TAP) + tap_flops),
        w(RESIDUAL_SETUP) + taps * (w(RESIDUAL_PER_TAP) + tap_words),
        w(RESIDUAL_PER_TAP) + tap_words,
    )
}

/// Flops, heap words, words per tap and words a second direction shares of
/// `spmm_residual_scalar_pair` with `k` components, and the flops of a second direction
/// evaluated with it whose taps are all its own (as for random queries): up to
/// [`costs::SCALAR_FAST_COMPONENTS`] one or two loads a tap, the groups of codes, the groups of
/// components and the coefficient loads the component limit reaches (the guards of
/// `spmm.wgsl`; the coefficient loads shared), else byte by byte (nothing shared).
fn scalar_residual_cost(stats: &SpmmStats, k: f64) -> (f64, f64, f64, f64, f64) {
    use costs::*;
    let f = |c: OpCount| c.flops as f64;
    let w = |c: OpCount| c.words as f64;
    let taps = TAPS as f64;
    if stats.components > SCALAR_FAST_COMPONENTS {
        let (t, c) = (SCALAR_HEAP_PER_TAP, SCALAR_HEAP_PER_COMPONENT);
        let tap_w = w(t) + k * w(c);
        let flops = taps * (f(t) + k * f(c));
        return (flops, taps * tap_w, tap_w, 0.0, flops);
    }
    let reached = |after: &mut dyn Iterator<Item = u32>| after.filter(|&t| k > t as f64).count();
    let code_groups = reached(&mut (0..SCALAR_GROUPS).map(|g| if g == 0 { 0 } else { 4 * g - 3 }));
    let coeff_groups = reached(&mut (0..SCALAR_COEFF_GROUPS).map(|g| 4 * g)) as f64;
    let tap_w = w(SCALAR_PER_TAP) + if k > 13.0 { w(SCALAR_SECOND_LOAD) } else { 0.0 };
    let tap_f = f(SCALAR_PER_TAP) + code_groups as f64 * f(SCALAR_PER_GROUP);
    let combine = f(SCALAR_COMBINE)
        + coeff_groups * (f(SCALAR_PER_COEFF_GROUP) + f(SCALAR_SCALE_SUMS))
        + SCALAR_COEFF_GROUPS as f64 * f(SCALAR_GROUP_ADD);
    let coeff_w = coeff_groups * (w(SCALAR_COEFF_LOAD) + w(SCALAR_SCALE_LOAD));
    // A second direction: its weights at the first's light slots and taps and its share of
    // their decoded codes (here none), then its own taps.
    let shared = f(SCALAR_SHARED_WEIGHT) + code_groups as f64 * f(SCALAR_SHARED_GROUP);
    let second = combine + 3.0 * f(SCALAR_SHARED_SLOT) + taps * (shared + tap_f);
    (combine + taps * tap_f, coeff_w + taps * tap_w, tap_w, coeff_w, second)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::context::ContextOptions;
    use naga::valid::{Capabilities, ValidationFlags, Validator};

    fn context() -> Option<GpuContext> {
        crate::context::context_or_skip(&ContextOptions::default())
    }

    /// The value of `const NAME: u32 = ...u;` in `spmm.wgsl`.
    fn konst_wgsl(name: &str) -> u32 {
        let line = crate::shaders::SPMM
            .lines()
            .find(|l| l.starts_with(&format!("const {name}:")))
            .unwrap_or_else(|| panic!("no const {name} in spmm.wgsl"));
        line.split('=')
            .nth(1)
            .unwrap()
            .trim()
            .trim_end_matches(';')
            .trim_end_matches('u')
            .parse()
            .unwrap()
    }

    fn parse(src: &str) -> (naga::Module, naga::valid::ModuleInfo) {
        let module = naga::front::wgsl::parse_str(src)
            .unwrap_or_else(|e| panic!("WGSL parse error:\n{}", e.emit_to_string(src)));
        let info = Validator::new(ValidationFlags::all(), Capabilities::all())
            .validate(&module)
            .unwrap_or_else(|e| panic!("WGSL validation error:\n{}", e.emit_to_string(src)));
        (module, info)
    }

    #[test]
    fn micro_params_match_the_wgsl_struct() {
        let (module, _) = parse(MICRO_WGSL);
        let (_, ty) = module
            .types
            .iter()
            .find(|(_, t)| t.name.as_deref() == Some("MicroParams"))
            .expect("struct MicroParams");
        let naga::TypeInner::Struct { members, span } = &ty.inner else {
            panic!("MicroParams is not a struct")
        };
        assert_eq!(*span as usize, std::mem::size_of::<GpuMicroParams>());
        let want = [
            ("count", std::mem::offset_of!(GpuMicroParams, count)),
            ("threads", std::mem::offset_of!(GpuMicroParams, threads)),
            ("iterations", std::mem::offset_of!(GpuMicroParams, iterations)),
            ("seed", std::mem::offset_of!(GpuMicroParams, seed)),
            ("mul", std::mem::offset_of!(GpuMicroParams, mul)),
            ("add", std::mem::offset_of!(GpuMicroParams, add)),
            ("pad0", std::mem::offset_of!(GpuMicroParams, _pad0)),
            ("pad1", std::mem::offset_of!(GpuMicroParams, _pad1)),
        ];
        assert_eq!(members.len(), want.len());
        for (m, (name, off)) in members.iter().zip(want) {
            assert_eq!(m.name.as_deref(), Some(name));
            assert_eq!(m.offset as usize, off, "{name}");
        }
        // The workgroup size the host divides by is the shader's.
        for ep in &module.entry_points {
            assert_eq!(ep.workgroup_size, [WORKGROUP, 1, 1], "{}", ep.name);
        }
    }

    #[test]
    fn references_match_brute_force() {
        // The pattern sum against a direct loop with the seed applied per word.
        let mut s = 0u32;
        for i in 0..1000u32 {
            s = s.wrapping_add(micro_word(i ^ 7));
        }
        assert_eq!(stream_checksum_reference(1000, 7), s);
        assert_ne!(micro_word(1), micro_word(2));
        // The closed form against simulating the chains with f32 fused multiply-adds.
        let (threads, iterations) = (40u64, 37u32);
        let mut sum = 0u32;
        for g in 0..threads {
            for j in 0..8u64 {
                let mut x = ((g & 7) + j) as f32;
                for _ in 0..4 * iterations {
                    x = x.mul_add(1.0, 1.0);
                }
                sum = sum.wrapping_add(x as u32);
            }
        }
        assert_eq!(fma_checksum_reference(threads, iterations), sum);
    }

    #[test]
    fn micro_kernels_compute_their_checksums() {
        let Some(ctx) = context() else { return };
        // Three workgroups' worth of elements plus a partial one: the grid-stride loop and the
        // bounds check both matter.
        let s = stream_read(&ctx, 16 * WORKGROUP as u64 * 3 + 4096, 2).unwrap();
        assert_eq!(s.bytes, 16 * WORKGROUP as u64 * 4);
        assert_eq!(s.checksum, stream_checksum_reference(s.bytes / 4, 0x5eed));
        assert!(s.checksum_ok());
        assert_eq!(s.times.ms.len(), 2);
        assert!(s.times.ms.iter().all(|t| t.is_finite() && *t >= 0.0));
        let f = fma_chain(&ctx, 3, 50, 2).unwrap();
        assert_eq!(f.checksum, fma_checksum_reference(3 * WORKGROUP as u64, 50));
        assert!(f.checksum_ok());
        assert_eq!(f.flops(), (3 * 256 * 50 * 32 * 2) as f64);
        assert!(fma_chain(&ctx, 0, 1, 1).is_err());
        assert!(stream_read(&ctx, 100, 1).is_err());
    }

    /// Counts flops and `hw` calls of naga blocks under the rules of [`OpCount`].
    struct Counter<'a> {
        module: &'a naga::Module,
        info: &'a naga::valid::ModuleInfo,
        /// Functions whose calls count nothing (composed by the cost model).
        excluded: &'a [&'a str],
    }

    impl Counter<'_> {
        fn function(&self, name: &str) -> (naga::Handle<naga::Function>, &naga::Function) {
            self.module
                .functions
                .iter()
                .find(|(_, f)| f.name.as_deref() == Some(name))
                .unwrap_or_else(|| panic!("no WGSL function {name}"))
        }

        fn total(&self, name: &str) -> OpCount {
            let (h, f) = self.function(name);
            self.block(h, &f.body)
        }

        fn components(&self, inner: &naga::TypeInner) -> u32 {
            match inner {
                naga::TypeInner::Scalar(s) if s.kind == naga::ScalarKind::Float => 1,
                naga::TypeInner::Vector { size, scalar }
                    if scalar.kind == naga::ScalarKind::Float =>
                {
                    *size as u32
                }
                _ => 0,
            }
        }

        fn expr(&self, fh: naga::Handle<naga::Function>, e: naga::Handle<naga::Expression>) -> u32 {
            use naga::{BinaryOperator as B, Expression as E, MathFunction as M};
            let f = &self.module.functions[fh];
            let ty = |h: naga::Handle<naga::Expression>| {
                self.components(self.info[fh][h].ty.inner_with(&self.module.types))
            };
            match &f.expressions[e] {
                E::Binary { op: B::Add | B::Subtract | B::Multiply | B::Divide, .. } => ty(e),
                E::Math { fun, arg, .. } => match fun {
                    M::Dot => 2 * ty(*arg) - 1,
                    M::Length => 2 * ty(*arg),
                    M::Sqrt | M::Exp2 | M::Log2 | M::InverseSqrt => ty(e),
                    M::Fma => 2 * ty(e),
                    M::Min
                    | M::Max
                    | M::Clamp
                    | M::Abs
                    | M::Unpack2x16float
                    | M::Unpack4x8snorm
                    | M::Unpack4xI8
                    | M::Saturate => 0,
                    other => panic!("no counting rule for {other:?}"),
                },
                _ => 0,
            }
        }

        fn block(&self, fh: naga::Handle<naga::Function>, block: &naga::Block) -> OpCount {
            use naga::Statement as S;
            let mut c = OpCount::default();
            let mut add = |o: OpCount| {
                c.flops += o.flops;
                c.words += o.words;
            };
            for st in block.iter() {
                match st {
                    S::Emit(range) => {
                        for e in range.clone() {
                            add(OpCount::new(self.expr(fh, e), 0));
                        }
                    }
                    S::Block(b) => add(self.block(fh, b)),
                    S::If { accept, reject, .. } => {
                        add(self.block(fh, accept));
                        add(self.block(fh, reject));
                    }
                    S::Switch { cases, .. } => {
                        for case in cases {
                            add(self.block(fh, &case.body));
                        }
                    }
                    S::Loop { body, continuing, .. } => {
                        add(self.block(fh, body));
                        add(self.block(fh, continuing));
                    }
                    S::Call { function, .. } => {
                        let name = self.module.functions[*function].name.as_deref().unwrap_or("");
                        if name == "hw" {
                            add(OpCount::new(0, 1));
                        } else if name == "hw4" {
                            add(OpCount::new(0, 4));
                        } else if !self.excluded.contains(&name) {
                            add(self.total(name));
                        }
                    }
                    _ => {}
                }
            }
            c
        }

        /// Bodies (with continuing blocks) of the loops of `name`, outermost first, in order.
        fn loops(&self, name: &str) -> Vec<OpCount> {
            fn walk<'b>(b: &'b naga::Block, out: &mut Vec<(&'b naga::Block, &'b naga::Block)>) {
                for st in b.iter() {
                    match st {
                        naga::Statement::Loop { body, continuing, .. } => {
                            out.push((body, continuing));
                            walk(body, out);
                        }
                        naga::Statement::Block(x) => walk(x, out),
                        naga::Statement::If { accept, reject, .. } => {
                            walk(accept, out);
                            walk(reject, out);
                        }
                        naga::Statement::Switch { cases, .. } => {
                            cases.iter().for_each(|c| walk(&c.body, out))
                        }
                        _ => {}
                    }
                }
            }
            let (h, f) = self.function(name);
            let mut found = Vec::new();
            walk(&f.body, &mut found);
            found
                .into_iter()
                .map(|(b, c)| {
                    let (x, y) = (self.block(h, b), self.block(h, c));
                    OpCount::new(x.flops + y.flops, x.words + y.words)
                })
                .collect()
        }

        /// Counts of the cases of the first `switch` in `name`, by case order.
        fn switch_cases(&self, name: &str) -> Vec<OpCount> {
            let (h, f) = self.function(name);
            let cases = f
                .body
                .iter()
                .find_map(|st| match st {
                    naga::Statement::Switch { cases, .. } => Some(cases),
                    _ => None,
                })
                .unwrap_or_else(|| panic!("{name} has no switch at its top level"));
            cases.iter().map(|c| self.block(h, &c.body)).collect()
        }
    }

    fn sub(a: OpCount, b: OpCount) -> OpCount {
        OpCount::new(a.flops - b.flops, a.words - b.words)
    }

    fn sum(parts: &[OpCount]) -> OpCount {
        parts
            .iter()
            .fold(OpCount::default(), |a, b| OpCount::new(a.flops + b.flops, a.words + b.words))
    }

    /// The hand counts of [`costs`] are what the WGSL does.
    #[test]
    fn cost_table_matches_the_wgsl() {
        use costs::*;
        let src = crate::shaders::eval_module();
        let (module, info) = parse(&src);
        let excluded = [
            "lobe_f",
            "lobe_eval_pair",
            "basis_rgb",
            "tap_f16",
            "tap_f32",
            "tap_snorm8",
            "load_table",
            "dir_weights",
            "dir_weights_t",
            // The ambient-occlusion direction's corner pick: not part of a point light's
            // evaluation (with no pick it compares and returns).
            "pick_corner",
            "spmm_analytic_pair",
            "spmm_residual",
            "scalar_sums",
            "scalar_sums_pair",
            "scalar_bytewise",
            "spmm_residual_scalar_pair",
        ];
        let c = Counter { module: &module, info: &info, excluded: &excluded };
        for (name, want) in [("half_vec", 13), ("schlick", 7), ("fast_exp", 2), ("fast_pow", 3)] {
            assert_eq!(c.total(name), OpCount::new(want, 0), "{name}");
        }
        // lobe_f: one case per model id, in order, the last being `default`.
        assert_eq!(c.switch_cases("lobe_f"), LOBE_F.to_vec(), "lobe_f cases");
        assert_eq!(c.total("lobe_eval_pair"), sum(&[LOBE_EVAL, LOBE_EVAL_SECOND]), "lobe pair");
        assert_eq!(sum(&[c.total("lobe_dir"), c.total("lobe_at")]), LOBE_EVAL_SECOND);
        assert_eq!(c.total("load_table"), LOAD_TABLE);

        let hit = c.loops("spmm_hit");
        assert_eq!(hit.len(), 1, "spmm_hit: the coefficient loop");
        assert_eq!(hit[0], HIT_PER_COEFF, "spmm_hit loop");
        assert_eq!(
            sub(c.total("spmm_hit"), sum(&hit)),
            sum(&[HIT_SETUP, HIT_MEAN_SCALE, HIT_SCALAR_SCALES]),
            "spmm_hit outside its loops (both layouts' scales)"
        );

        let analytic = c.loops("spmm_analytic_pair");
        assert_eq!(analytic.len(), 1, "spmm_analytic_pair: the lobe loop");
        let second = ANALYTIC_PER_LOBE_SECOND;
        assert_eq!(analytic[0], sum(&[ANALYTIC_PER_LOBE, second]), "lobe loop");
        assert_eq!(sub(c.total("spmm_analytic_pair"), sum(&analytic)), ANALYTIC_SETUP);

        let dir = c.loops("dir_weights_t");
        assert_eq!(dir.len(), 1);
        assert_eq!(dir[0], DIR_PER_CANDIDATE, "dir_weights_t loop");
        assert_eq!(
            c.total("dir_weights_t"),
            sum(&[DIR_SETUP, DIR_BELOW_HORIZON, DIR_PER_CANDIDATE, DIR_FALLBACK]),
            "dir_weights_t total"
        );
        assert_eq!(
            c.total("basis_rgb"),
            sum(&[BASIS_F16, BASIS_SNORM8, BASIS_F32]),
            "basis_rgb, all three branches"
        );
        // The taps are written out without loops: every load and every half or byte once.
        for tap in ["tap_f16", "tap_f32", "tap_snorm8"] {
            assert!(c.loops(tap).is_empty(), "{tap} has a loop");
        }
        let all_f16 = OpCount::new(
            TAP_F16_HALVES * TAP_F16_PER_HALF.flops,
            TAP_F16_LOADS * TAP_F16_PER_LOAD.words,
        );
        assert_eq!(c.total("tap_f16"), all_f16, "tap_f16");
        let all_f32 = OpCount::new(
            (SHARED_COEFFS + 1) * TAP_F32_PER_VECTOR.flops,
            (SHARED_COEFFS + 1) * TAP_F32_PER_VECTOR.words,
        );
        assert_eq!(c.total("tap_f32"), all_f32, "tap_f32");
        assert_eq!(TAP_SNORM8_WORDS, TAP_SNORM8_BYTES.div_ceil(4));
        let all_snorm8 = OpCount::new(
            TAP_SNORM8_BYTES * TAP_SNORM8_PER_BYTE.flops
                + TAP_SNORM8_WORDS * TAP_SNORM8_PER_WORD.flops,
            TAP_SNORM8_LOADS * TAP_SNORM8_PER_LOAD.words,
        );
        assert_eq!(c.total("codes8x4"), TAP_SNORM8_PER_WORD, "codes8x4");
        assert_eq!(c.total("tap_snorm8"), all_snorm8, "tap_snorm8");

        let res = c.loops("spmm_residual");
        assert_eq!(res.len(), 3, "spmm_residual: view, light, heap component loops");
        assert_eq!(res[2], RESIDUAL_PER_COMPONENT_HEAP, "heap-coefficient loop");
        assert_eq!(
            sub(res[1], res[2]),
            sum(&[RESIDUAL_PER_TAP, RESIDUAL_MEAN_HEAP]),
            "light loop less components"
        );
        assert_eq!(sub(res[0], res[1]), OpCount::default(), "view loop adds nothing");
        assert_eq!(sub(c.total("spmm_residual"), res[0]), RESIDUAL_SETUP);
        assert_eq!(c.total("spmm_eval_pair"), sum(&[EVAL, EVAL]), "spmm_eval_pair");
        assert_eq!(c.total("spmm_eval_hit"), sum(&[EVAL, EVAL]), "spmm_eval_hit adds nothing");

        // The scalar layout: the byte-by-byte path (view, light, component loops), the fast
        // path's taps (view, light loops), then the combination with the coefficient loads,
        // read once for both directions.
        let sc = c.loops("scalar_bytewise");
        assert_eq!(sc.len(), 3, "scalar_bytewise loops");
        assert_eq!(sc[2], SCALAR_HEAP_PER_COMPONENT, "scalar heap component loop");
        assert_eq!(sub(sc[1], sc[2]), SCALAR_HEAP_PER_TAP, "scalar heap tap");
        assert_eq!((sc[0], c.total("scalar_bytewise")), (sc[1], sc[1]), "nothing outside taps");
        // The fast path, one direction (view, light loops).
        let fast = c.loops("scalar_sums");
        assert_eq!(fast.len(), 2, "scalar_sums loops");
        assert_eq!((fast[0], c.total("scalar_sums")), (fast[1], fast[1]), "only the taps");
        let groups = OpCount::new(SCALAR_GROUPS * SCALAR_PER_GROUP.flops, 0);
        let tap = sum(&[SCALAR_PER_TAP, SCALAR_SECOND_LOAD, groups]);
        assert_eq!(fast[1], tap, "scalar tap");
        assert_eq!(c.total("codes8x4").flops * 3, SCALAR_PER_GROUP.flops, "group: 4 + 8 flops");
        // Two: the first direction's light slots and their view taps (each read once for
        // both), then the light slots only the second has.
        let pair = c.loops("scalar_sums_pair");
        assert_eq!(pair.len(), 4, "scalar_sums_pair loops");
        let shared = OpCount::new(SCALAR_GROUPS * SCALAR_SHARED_GROUP.flops, 0);
        assert_eq!(pair[1], sum(&[tap, SCALAR_SHARED_WEIGHT, shared]), "first direction's tap");
        assert_eq!(pair[0], sum(&[pair[1], SCALAR_SHARED_SLOT]), "first direction's slot");
        assert_eq!((pair[2], pair[3]), (tap, tap), "second direction's own taps");
        assert_eq!(c.total("scalar_sums_pair"), sum(&[pair[0], pair[2]]), "only the taps");
        assert_eq!(c.total("group_rgb"), SCALAR_PER_COEFF_GROUP, "group_rgb");
        let words = c.total("group_words");
        assert_eq!(words, SCALAR_COEFF_LOAD, "group_words: one load");
        let rgb2 = sum(&[SCALAR_PER_COEFF_GROUP, SCALAR_PER_COEFF_GROUP]);
        let scales2 = sum(&[SCALAR_SCALE_LOAD, SCALAR_SCALE_SUMS, SCALAR_SCALE_SUMS]);
        assert_eq!(c.total("scalar_group_pair"), sum(&[words, rgb2, scales2]), "scalar_group_pair");
        let per_group = sum(&[rgb2, words, scales2, SCALAR_GROUP_ADD, SCALAR_GROUP_ADD]);
        let groups = OpCount::new(
            SCALAR_COEFF_GROUPS * per_group.flops,
            SCALAR_COEFF_GROUPS * per_group.words,
        );
        assert_eq!(
            c.total("spmm_residual_scalar_pair"),
            sum(&[SCALAR_COMBINE, SCALAR_COMBINE, groups]),
            "spmm_residual_scalar_pair outside its taps"
        );
        assert_eq!(konst_wgsl("SCALAR_FAST_COMPONENTS"), SCALAR_FAST_COMPONENTS);
        assert_eq!(SCALAR_FAST_COMPONENTS, crate::layout::SCALAR_FAST_COMPONENTS);
        // The last group's load ends at the coefficient stride of the largest fast model.
        let last = crate::layout::scalar_coeff_stride(SCALAR_FAST_COMPONENTS as usize);
        assert_eq!(4 * SCALAR_COEFF_GROUPS as usize, last);

        // The per-hit limits are the shader's.
        let konst = |name: &str| -> u32 {
            let line = crate::shaders::SPMM
                .lines()
                .find(|l| l.starts_with(&format!("const {name}:")))
                .unwrap_or_else(|| panic!("no const {name} in spmm.wgsl"));
            line.split('=')
                .nth(1)
                .unwrap()
                .trim()
                .trim_end_matches(';')
                .trim_end_matches('u')
                .parse()
                .unwrap()
        };
        assert_eq!(konst("SHARED_COEFFS"), SHARED_COEFFS);
    }

    fn stats(mix: [f64; 7], components: u32) -> SpmmStats {
        let lobes: f64 = mix.iter().sum();
        SpmmStats {
            lobes_per_texel: lobes,
            lobe_mix: mix,
            components,
            basis: BasisFormat::F16,
            scalar: false,
            light_candidates: 1.0,
            view_candidates: 2.0,
        }
    }

    #[test]
    fn eval_cost_composes_the_blocks() {
        // One Lambertian lobe, no residual components, one light-side candidate, f16 basis.
        let mut mix = [0.0; 7];
        mix[0] = 1.0;
        let s = stats(mix, 0);
        let c = SpmmEvalCost::of(&s, None);
        // eval 3 + analytic (6 + 31 + 0) + light lookup (14 + 12) + residual setup 9 (the
        // snorm8 code scale, computed whatever the format) + 9 taps x (7 + one load's 8 halves
        // x 2).
        assert_eq!(c.flops, 3.0 + 37.0 + 26.0 + 9.0 + 9.0 * 23.0);
        // words: analytic 1 + the lobe's index and weight 4 + its record 16, the light table's
        // header 10, light lookup 2 + 17, taps 9 x one 16-byte load.
        assert_eq!(c.bytes, 4.0 * (21.0 + 10.0 + 19.0 + 36.0));
        assert_eq!(c.table_bytes, 4.0 * (16.0 + 10.0 + 19.0));
        // Per hit: view lookup (14 + 2 x 12) flops; texel 2 + the view table's header 10 + view
        // lookup 2 + 2 x 17 words.
        assert_eq!(c.hit_flops, 14.0 + 24.0);
        assert_eq!(c.hit_bytes, 4.0 * (2.0 + 10.0 + 36.0));
        // A second direction with it: the lobe's rotation of wi, its cosine and sum (16 + 6),
        // its own light lookup and residual; no lobe index, weight or record, no table header.
        assert_eq!(c.second_flops, 3.0 + 22.0 + 26.0 + 9.0 + 9.0 * 23.0);
        assert_eq!(c.second_bytes, 4.0 * (19.0 + 36.0));
        // Twelve scalar components: per tap one load and four groups of codes (1 + 48 flops);
        // after the taps the combination (12 + 3 groups of components x (21 + 4 for the
        // scales) flops + 8 adds of 3) and per group one 16-byte load of its codes and one of
        // its scales (24 words).
        let s12 = SpmmStats { scalar: true, basis: BasisFormat::Snorm8Sq, ..stats(mix, 12) };
        let c12 = SpmmEvalCost::of(&s12, None);
        assert_eq!(c12.flops, 3.0 + 37.0 + 26.0 + 111.0 + 9.0 * 49.0);
        assert_eq!(c12.bytes, 4.0 * (21.0 + 10.0 + 19.0 + 24.0 + 9.0 * 4.0));
        assert_eq!(c12.tap_bytes, 16.0);
        // Eighteen: two loads and six groups of codes a tap (1 + 72 flops), five groups of
        // components (12 + 125 + 24 flops) and ten loads (the five groups' codes in the 20
        // coefficient words of a texel, and their scales).
        let s18 = SpmmStats { scalar: true, basis: BasisFormat::Snorm8Sq, ..stats(mix, 18) };
        let c18 = SpmmEvalCost::of(&s18, None);
        assert_eq!(c18.flops, 3.0 + 37.0 + 26.0 + 161.0 + 9.0 * 73.0);
        assert_eq!(c18.bytes, 4.0 * (21.0 + 10.0 + 19.0 + 9.0 * 8.0 + 40.0));
        assert_eq!(c18.tap_bytes, 32.0);
        // Its second direction, sharing no tap with the first: its weights at the first's
        // three light slots (3 x 2 flops) and nine taps, the zero-weighted sums of their six
        // groups of codes (1 + 48 flops a tap), and its own taps (1 + 72 flops each); not the
        // coefficient codes and scales.
        assert_eq!(c18.second_flops, 3.0 + 22.0 + 26.0 + 161.0 + 6.0 + 9.0 * 49.0 + 9.0 * 73.0);
        assert_eq!(c18.second_bytes, 4.0 * (19.0 + 9.0 * 8.0));
        assert_eq!(crate::layout::scalar_coeff_stride(18), 20);
        // The hit reads the mean's scale and the texel's 2^e.
        assert_eq!(c18.hit_bytes, c.hit_bytes + 4.0 * 2.0);
        // Four components: 15 halves in two loads (16 halves, 32 flops) per tap instead of one
        // (16 flops), and a coefficient per hit; the limit clamps to K.
        let s4 = stats(mix, 4);
        let c4 = SpmmEvalCost::of(&s4, None);
        assert_eq!(c4.flops - c.flops, 9.0 * 16.0);
        assert_eq!(c4.bytes - c.bytes, 4.0 * 9.0 * 4.0);
        assert_eq!(c4.hit_bytes - c.hit_bytes, 4.0 * 4.0);
        assert_eq!(SpmmEvalCost::of(&s4, Some(9)), c4);
        assert_eq!(SpmmEvalCost::of(&s4, Some(0)).flops, c.flops);
        // More components than the hit keeps: word by word, each component reading its
        // coefficient per tap (3 + 10 x (1 + 3) words per tap instead of one 4-word load).
        let s10 = stats(mix, 10);
        let c10 = SpmmEvalCost::of(&s10, None);
        assert_eq!(c10.bytes - c.bytes, 4.0 * 9.0 * (43.0 - 4.0));
        assert_eq!(c10.hit_bytes - c.hit_bytes, 4.0 * 8.0);
        // An snorm8 basis: K = 4 fits one 16-byte load per tap (16 bytes combined, 32 flops,
        // and 16 for the curve on the 4 words; f16 needs two loads), and the hit reads the
        // mean's scale after the coefficients. Both curves cost the same.
        for basis in [BasisFormat::Snorm8, BasisFormat::Snorm8Sq] {
            let u4 = SpmmStats { basis, ..s4.clone() };
            let cu4 = SpmmEvalCost::of(&u4, None);
            assert_eq!(cu4.bytes, c.bytes);
            assert_eq!((c4.tap_bytes, cu4.tap_bytes), (32.0, 16.0));
            assert_eq!(cu4.flops - c.flops, 9.0 * (16.0 + 16.0));
            assert_eq!(cu4.hit_bytes - c4.hit_bytes, 4.0);
            // K = 8: 27 bytes in two loads, 7 words unpacked (f16: 27 halves in four loads).
            let (f8, u8) = (stats(mix, 8), SpmmStats { basis, ..stats(mix, 8) });
            let (cf8, cu8) = (SpmmEvalCost::of(&f8, None), SpmmEvalCost::of(&u8, None));
            assert_eq!(cf8.bytes - c.bytes, 4.0 * 9.0 * 12.0);
            assert_eq!(cu8.bytes - c.bytes, 4.0 * 9.0 * 4.0);
            assert_eq!(cu8.flops - c.flops, 9.0 * (54.0 + 28.0 - 16.0));
            assert_eq!(cu8.flops - cf8.flops, 9.0 * 28.0);
            // Past SHARED_COEFFS, byte by byte: the same words as f16, the mean scaled per tap,
            // one flop per value for the curve.
            let u10 = SpmmStats { basis, ..s10.clone() };
            let cu10 = SpmmEvalCost::of(&u10, None);
            assert_eq!(cu10.bytes, c10.bytes);
            assert_eq!(cu10.flops - c10.flops, 9.0 * 11.0 * 3.0);
            assert_eq!(cu10.hit_bytes - c10.hit_bytes, 4.0);
        }
        // Six lobes: five more records, indices and weights per light, nothing more per hit.
        let six = stats([6.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], 0);
        let c6 = SpmmEvalCost::of(&six, None);
        assert_eq!(c6.bytes - c.bytes, 4.0 * 5.0 * (16.0 + 4.0));
        assert_eq!(c6.flops - c.flops, 5.0 * 37.0);
        assert_eq!(c6.hit_bytes, c.hit_bytes);
        // The mean of two statistics costs the mean of their costs.
        let mut mix6 = [0.0; 7];
        mix6[6] = 3.0;
        let t = stats(mix6, 0);
        let m = SpmmStats::mean(&[s.clone(), t.clone()]).unwrap();
        let (a, b, cm) =
            (SpmmEvalCost::of(&s, None), SpmmEvalCost::of(&t, None), SpmmEvalCost::of(&m, None));
        assert!((cm.flops - 0.5 * (a.flops + b.flops)).abs() < 1e-9);
        assert!((cm.bytes - 0.5 * (a.bytes + b.bytes)).abs() < 1e-9);
        assert!((cm.hit_bytes - 0.5 * (a.hit_bytes + b.hit_bytes)).abs() < 1e-9);
        assert!(SpmmStats::mean(&[]).is_none());
    }

    #[test]
    fn candidates_of_a_real_table_are_few_and_at_least_one() {
        let s = velvet_btf::Sampling::ubo2003();
        let t = DirectionTable::new(&s, Projection::default(), Outside::default()).unwrap();
        let c = mean_candidates(&t);
        let max_cell = t.cell_starts().windows(2).map(|w| w[1] - w[0]).max().unwrap();
        assert!(c >= 1.0 && c <= max_cell as f64, "{c} (largest cell {max_cell})");
    }
}
