//! The roofline sweep: the device's streaming bandwidth and fp32 throughput from the micro
//! kernels, the flops and bytes of one SPMM evaluation (counted from the WGSL), and how far
//! measured evaluation rates are from the bounds they imply.

use std::collections::BTreeMap;
use std::sync::Arc;

use anyhow::{Result, bail};
use glam::Vec3;
use serde_json::json;
use velvet_gpu::micro::{self, KernelTimes, SpmmEvalCost, SpmmStats};
use velvet_gpu::{
    ALL_COMPONENTS, EvalQuery, GpuBasis, GpuContext, GpuEvaluator, MaterialData, ResolvedMaterial,
};
use velvet_spmm::model::Spmm;

use crate::bench::output::print_point;
use crate::bench::record::{MaterialCost, Point, Roofline, Spread};
use crate::bench::sweeps::Runner;
use crate::cmd::demo::DEMO_MATERIALS;

/// How the per-evaluation counts are made (stored in the record).
pub const METHOD: &str = "Flops and bytes of one SPMM evaluation (spmm_eval_hit: the per-light \
part, residual on, all components) and of one hit (spmm_hit: what every light at a hit shares) \
in spmm.wgsl, lobes.wgsl and interp.wgsl: hand counts of each WGSL block \
(velvet_gpu::micro::costs, checked against a naga recount of the parsed shaders by a unit test) \
composed for the material's lobe-model mix per texel (read per light), its K, its GPU basis \
format (`--gpu-basis`: the stored f16 or f32, or snorm8; whole 16-byte loads per tap), 9 \
residual taps, and the mean number of candidate triangles a grid lookup tests (measured on \
4096 hemisphere directions). Rules: f32 add/sub/mul/div 1 flop per component, dot 2n-1, length 2n, \
sqrt/exp2/log2 1, fma 2; min/max/clamp/select/conversions/integer ops 0; every heap word read \
4 bytes, cached or not, so a bandwidth bound assumes every byte comes from memory. The frame \
shader's own work (rotating the light direction, shadow rays) is not counted. Bounds: the \
per-evaluation bound leaves the hit work out (many lights); the kernel does one hit per \
evaluation; the frame shares a hit among its evaluations per hit and shades its lights two at \
a time (spmm_eval_pair: the second direction reads no lobe record and no scalar coefficient \
word), so its bound takes the mean of one evaluation and the second of a pair.";

/// Evaluations per second of the evaluation kernel alone (`spmm_eval.wgsl`) on `queries`
/// pseudo-random (texel, wi, wo) queries, best of three dispatches, wall clock from submission
/// to completion.
pub fn eval_kernel_rate(
    ctx: &GpuContext,
    name: &str,
    model: Arc<Spmm>,
    basis: GpuBasis,
    queries: u32,
) -> Result<f64> {
    let texels = model.texel_count() as u32;
    let material = ResolvedMaterial {
        name: name.into(),
        data: MaterialData::Spmm { model, tile_mm: 10.0, rotation_deg: 0.0, residual: true },
        mirror: Vec3::ZERO,
        file: None,
    };
    let ev = GpuEvaluator::with_basis(ctx, &material, basis)?;
    let u = |i: u32| micro::micro_word(i) as f32 / 4_294_967_296.0;
    let dir = |a: f32, b: f32| {
        let z = 0.02 + 0.98 * a;
        let (s, c) = (std::f32::consts::TAU * b).sin_cos();
        let r = (1.0 - z * z).max(0.0).sqrt();
        Vec3::new(r * c, r * s, z)
    };
    let q: Vec<EvalQuery> = (0..queries.max(1))
        .map(|i| EvalQuery {
            texel: micro::micro_word(5 * i) % texels.max(1),
            wi: dir(u(5 * i + 1), u(5 * i + 2)),
            wo: dir(u(5 * i + 3), u(5 * i + 4)),
            components: ALL_COMPONENTS,
        })
        .collect();
    ev.eval(&q[..q.len().min(1024)])?;
    let mut best = f64::INFINITY;
    for _ in 0..3 {
        let (_, secs) = ev.eval(&q)?;
        best = best.min(secs);
    }
    Ok(q.len() as f64 / best)
}

fn kernel_point(label: String, times: &KernelTimes, extra: &[(&str, f64)]) -> Point {
    Point {
        sweep: "roofline".into(),
        scene: "-".into(),
        label: label.clone(),
        params: [("kernel".to_string(), json!(label.split(' ').next().unwrap_or("")))].into(),
        width: 0,
        height: 0,
        specular_depth: 0,
        ambient_occlusion: false,
        components: None,
        frames: times.ms.len() as u32,
        warmup: 1,
        timing: times.source.name().into(),
        gpu_ms: Spread::of(&times.ms),
        wall_ms: None,
        counts: None,
        rays_per_s: None,
        spmm_evals_per_s: None,
        material_bytes: None,
        warmup_spent_ms: None,
        settled: None,
        extra: extra.iter().map(|(k, v)| (k.to_string(), *v)).collect::<BTreeMap<_, _>>(),
        note: None,
        skipped: None,
    }
}

fn bound(rate: f64, per: f64) -> Option<f64> {
    (rate > 0.0 && per > 0.0).then(|| rate / per)
}

fn material_cost(
    name: &str,
    s: &SpmmStats,
    gbs: f64,
    gflops: f64,
    kernel: Option<f64>,
) -> MaterialCost {
    let c = SpmmEvalCost::of(s, None);
    MaterialCost {
        name: name.into(),
        lobes_per_texel: s.lobes_per_texel,
        lobe_mix: s.lobe_mix,
        components: s.components,
        light_candidates: s.light_candidates,
        view_candidates: s.view_candidates,
        flops: c.flops,
        bytes: c.bytes,
        table_bytes: c.table_bytes,
        second_flops: c.second_flops,
        second_bytes: c.second_bytes,
        hit_flops: c.hit_flops,
        hit_bytes: c.hit_bytes,
        bandwidth_bound: bound(gbs * 1e9, c.bytes),
        compute_bound: bound(gflops * 1e9, c.flops),
        kernel_evals_per_s: kernel,
        kernel_bandwidth_bound: bound(gbs * 1e9, c.bytes + c.hit_bytes),
        kernel_compute_bound: bound(gflops * 1e9, c.flops + c.hit_flops),
    }
}

/// Runs the roofline sweep; the frame point is measured at `size`.
pub fn roofline(runner: &mut Runner<'_>, size: (u32, u32)) -> Result<Roofline> {
    let (ctx, o) = (runner.ctx, runner.opts);
    eprintln!("roofline: streaming read and FMA kernels");
    let stream = micro::stream_read(ctx, o.stream_mib << 20, 5)?;
    if !stream.checksum_ok() {
        bail!(
            "the streaming-read kernel's checksum is wrong ({:#x}, expected {:#x}): its speed \
             means nothing on this adapter",
            stream.checksum,
            stream.expected
        );
    }
    let fma = micro::fma_calibrated(ctx, 20.0, 5)?;
    if !fma.checksum_ok() {
        bail!(
            "the FMA kernel's checksum is wrong ({:#x}, expected {:#x}): its speed means \
             nothing on this adapter",
            fma.checksum,
            fma.expected
        );
    }
    let (gbs, gflops) = (stream.gb_per_s(), fma.gflop_per_s());
    for p in [
        kernel_point(
            format!("stream {} MiB", stream.bytes >> 20),
            &stream.times,
            &[("bytes", stream.bytes as f64), ("gb_per_s", gbs)],
        ),
        kernel_point(
            format!("fma {:.3} GFLOP", fma.flops() / 1e9),
            &fma.times,
            &[("flops", fma.flops()), ("gflop_per_s", gflops)],
        ),
    ] {
        print_point(&p);
        runner.points.push(p);
    }

    let mut materials = Vec::new();
    let mut all_stats = Vec::new();
    let mut inverse_rates = Vec::new();
    if !o.placeholders {
        for kind in DEMO_MATERIALS {
            let (spmm, _) = o.demo.files(kind, false)?;
            let model = runner.cache.spmm(kind.name(), &spmm)?;
            let stats = SpmmStats::of(&model, o.renderer.basis)?;
            eprintln!("roofline: evaluation kernel on {}", kind.name());
            let rate = eval_kernel_rate(ctx, kind.name(), model, o.renderer.basis, o.eval_queries)?;
            inverse_rates.push(1.0 / rate);
            materials.push(material_cost(kind.name(), &stats, gbs, gflops, Some(rate)));
            all_stats.push(stats);
        }
    }
    // Equal numbers of evaluations of each material: the harmonic mean of their rates.
    let mean_rate = (!inverse_rates.is_empty())
        .then(|| inverse_rates.len() as f64 / inverse_rates.iter().sum::<f64>());
    let mean =
        SpmmStats::mean(&all_stats).map(|s| material_cost("mean", &s, gbs, gflops, mean_rate));

    let (mut frame_point, mut frame_material, mut frame_evals_per_s) = (None, None, None);
    let (mut frame_evals_per_hit, mut frame_bandwidth_bound, mut frame_compute_bound) =
        (None, None, None);
    if !o.placeholders {
        let i = runner.roofline_frame(size)?;
        let p = &runner.points[i];
        frame_point = Some(p.label.clone());
        frame_material = Some("wool".to_string());
        frame_evals_per_s = p.spmm_evals_per_s;
        // Every hit of the plane scene is wool: the hit work is shared by evals / hits, and
        // the evaluations come in pairs (16 lights, no shadows).
        if let (Some(c), Some(wool)) = (p.counts, materials.iter().find(|m| m.name == "wool"))
            && c.spmm_evals > 0
        {
            let per_hit = c.spmm_evals as f64 / c.hits.max(1) as f64;
            frame_evals_per_hit = Some(per_hit);
            let bytes = 0.5 * (wool.bytes + wool.second_bytes);
            let flops = 0.5 * (wool.flops + wool.second_flops);
            frame_bandwidth_bound = bound(gbs * 1e9, bytes + wool.hit_bytes / per_hit);
            frame_compute_bound = bound(gflops * 1e9, flops + wool.hit_flops / per_hit);
        }
    }
    Ok(Roofline {
        stream_bytes: stream.bytes,
        stream_gb_per_s: gbs,
        stream_gb_per_s_median: stream.gb_per_s_median(),
        stream_checksum_ok: stream.checksum_ok(),
        fma_flops: fma.flops(),
        fma_gflop_per_s: gflops,
        fma_gflop_per_s_median: fma.gflop_per_s_median(),
        fma_checksum_ok: fma.checksum_ok(),
        timing: stream.times.source.name().into(),
        balance: if gbs > 0.0 { gflops / gbs } else { 0.0 },
        materials,
        mean,
        frame_point,
        frame_material,
        frame_evals_per_s,
        frame_evals_per_hit,
        frame_bandwidth_bound,
        frame_compute_bound,
        method: METHOD.into(),
    })
}
