//! Shared helpers of the GPU tests.
#![allow(dead_code)]

use std::f32::consts::TAU;

use glam::Vec3;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use velvet_brdf::{Lobe, LobeModel};
use velvet_btf::Sampling;
use velvet_gpu::{ContextOptions, GpuContext};
use velvet_spmm::model::{
    BasisPrecision, ResidualLayout, Spmm, SpmmCluster, SpmmMeta, SpmmParts, TexelPrecision,
};

/// A GPU context, or `None` (with a message) when the machine has no adapter. Under `CI` a
/// missing adapter fails the test instead.
pub fn context(opts: &ContextOptions) -> Option<GpuContext> {
    velvet_gpu::context_or_skip(opts)
}

/// A direction on the upper hemisphere, uniform in solid angle.
pub fn upper(rng: &mut Pcg64Mcg) -> Vec3 {
    let z: f32 = rng.random_range(0.02..1.0);
    let phi: f32 = rng.random_range(0.0..TAU);
    let r = (1.0 - z * z).sqrt();
    Vec3::new(r * phi.cos(), r * phi.sin(), z)
}

/// A random lobe with parameters inside their ranges (exponents at most 50).
pub fn random_lobe(rng: &mut Pcg64Mcg) -> Lobe {
    let model = LobeModel::ALL[rng.random_range(0..7)];
    let mut params = [0f32; 3];
    for (i, p) in params.iter_mut().enumerate().take(model.param_count()) {
        let (lo, hi) = model.param_range(i);
        let hi = hi.min(lo.abs().max(1.0) * 50.0);
        *p = rng.random_range(lo..=hi);
    }
    Lobe::with_tilt(model, params, rng.random_range(0.0..0.6), rng.random_range(0.0..TAU))
}

/// A random valid SPMM over `views` x `lights` with `k` RGB components and at most
/// `max_lobes` lobes per texel.
pub fn random_spmm(
    seed: u64,
    size: u32,
    views: Sampling,
    lights: Sampling,
    k: usize,
    max_lobes: usize,
    precision: BasisPrecision,
) -> Spmm {
    random_spmm_layout(seed, size, views, lights, k, max_lobes, precision, ResidualLayout::Rgb)
}

/// [`random_spmm`] with the residual components in `layout`.
#[allow(clippy::too_many_arguments, dead_code)]
pub fn random_spmm_layout(
    seed: u64,
    size: u32,
    views: Sampling,
    lights: Sampling,
    k: usize,
    max_lobes: usize,
    precision: BasisPrecision,
    layout: ResidualLayout,
) -> Spmm {
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    let vpt = views.len() * lights.len() * 3;
    let ulen = layout.component_len(vpt / 3);
    let n_clusters = 3;
    let clusters: Vec<SpmmCluster> = (0..n_clusters)
        .map(|_| {
            let n = rng.random_range(1..max_lobes + 2);
            SpmmCluster {
                lobes: (0..n).map(|_| random_lobe(&mut rng)).collect(),
                mean: (0..vpt).map(|_| rng.random_range(-0.01..0.01)).collect(),
                components: (0..k * ulen).map(|_| rng.random_range(-0.1..0.1)).collect(),
            }
        })
        .collect();
    let texels = (size * size) as usize;
    let cluster_ids: Vec<u8> = (0..texels).map(|_| rng.random_range(0..n_clusters) as u8).collect();
    let mut lobe_counts = Vec::new();
    let mut lobe_indices = Vec::new();
    let mut lobe_weights = Vec::new();
    for &c in &cluster_ids {
        let dict = clusters[c as usize].lobes.len();
        let m = rng.random_range(0..=dict.min(max_lobes));
        lobe_counts.push(m as u8);
        for _ in 0..m {
            lobe_indices.push(rng.random_range(0..dict) as u16);
            lobe_weights.push([
                rng.random_range(0.0..0.5),
                rng.random_range(0.0..0.5),
                rng.random_range(0.0..0.5),
            ]);
        }
    }
    let coefficients = (0..texels * layout.coefficients_per_texel(k))
        .map(|_| rng.random_range(-1.0..1.0))
        .collect();
    Spmm::from_parts(SpmmParts {
        width: size,
        height: size,
        views,
        lights,
        components: k,
        basis_precision: precision,
        texel_precision: TexelPrecision::F32,
        residual_layout: layout,
        clusters,
        cluster_ids,
        lobe_counts,
        lobe_indices,
        lobe_weights,
        coefficients,
        meta: SpmmMeta { material: "random".into(), tile_mm: 10.0, ..Default::default() },
    })
    .unwrap()
}

/// A random scalar-layout model ([`random_spmm_layout`], `size` x `size` texels, UBO2003,
/// snorm8sq basis) with `k` components, up to `max_lobes` lobes and q8 coefficients, as the GPU
/// holds scalar ones.
pub fn random_q8_scalar(seed: u64, size: u32, k: usize, max_lobes: usize) -> Spmm {
    let s = Sampling::ubo2003();
    let mut parts = random_spmm_layout(
        seed,
        size,
        s.clone(),
        s,
        k,
        max_lobes,
        BasisPrecision::Snorm8Sq,
        ResidualLayout::Scalar,
    )
    .into_parts();
    parts.texel_precision = TexelPrecision::Q8;
    Spmm::from_parts(parts).unwrap()
}

/// PSNR (dB) of two images of RGB values against `peak`.
pub fn psnr(a: &[[f32; 3]], b: &[[f32; 3]], peak: f32) -> f64 {
    assert_eq!(a.len(), b.len());
    let mse: f64 = a
        .iter()
        .zip(b)
        .flat_map(|(x, y)| (0..3).map(move |c| ((x[c] - y[c]) as f64).powi(2)))
        .sum::<f64>()
        / (a.len() * 3) as f64;
    if mse == 0.0 { f64::INFINITY } else { 20.0 * (peak as f64 / mse.sqrt()).log10() }
}
