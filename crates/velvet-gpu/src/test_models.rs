//! Small SPMMs for the unit tests of the packer and the 8-bit basis.

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use velvet_brdf::{Lobe, LobeModel};
use velvet_btf::Sampling;
use velvet_spmm::model::{BasisPrecision, Spmm, SpmmCluster, SpmmParts, TexelPrecision};

/// 4 x 2 texels over a 4 x 3 direction grid (12 pairs), 3 clusters with two Blinn-Phong lobes
/// each, 0 to 2 lobes per texel, `k` components; cluster 2's first component is all zero.
pub(crate) fn small_spmm(k: usize, precision: BasisPrecision, texel: TexelPrecision) -> Spmm {
    let mut rng = Pcg64Mcg::seed_from_u64(3);
    let sampling = |n: usize| {
        let a: Vec<[f32; 2]> = (0..n).map(|i| [0.25 * i as f32, 1.1 * i as f32]).collect();
        Sampling::from_angles(&a).unwrap()
    };
    let (views, lights) = (sampling(4), sampling(3));
    let vpt = views.len() * lights.len() * 3;
    let lobe = |t: f32| Lobe::with_tilt(LobeModel::BlinnPhong, [20.0, 0.0, 0.0], t, 0.5);
    let clusters = (0..3)
        .map(|c| SpmmCluster {
            lobes: vec![lobe(0.1), lobe(0.3)],
            mean: (0..vpt).map(|_| rng.random_range(-0.05f32..0.05)).collect(),
            components: (0..k * vpt)
                .map(|i| if c == 2 && i < vpt { 0.0 } else { rng.random_range(-0.3f32..0.3) })
                .collect(),
        })
        .collect();
    let texels = 8;
    let lobe_counts: Vec<u8> = (0..texels).map(|t| (t % 3) as u8).collect();
    let m: usize = lobe_counts.iter().map(|&x| x as usize).sum();
    Spmm::from_parts(SpmmParts {
        width: 4,
        height: 2,
        views,
        lights,
        components: k,
        basis_precision: precision,
        texel_precision: texel,
        residual_layout: Default::default(),
        clusters,
        cluster_ids: (0..texels).map(|t| (t % 3) as u8).collect(),
        lobe_counts,
        lobe_indices: (0..m).map(|i| (i % 2) as u16).collect(),
        lobe_weights: (0..m).map(|_| [0.123_456_7, rng.random(), rng.random()]).collect(),
        coefficients: (0..texels * k).map(|_| rng.random_range(-2.0f32..2.0)).collect(),
        meta: Default::default(),
    })
    .unwrap()
}

/// [`small_spmm`] with `k` scalar components (`ResidualLayout::Scalar`: each component one
/// value per pair, three coefficients per texel and component).
pub(crate) fn small_scalar_spmm(
    k: usize,
    precision: BasisPrecision,
    texel: TexelPrecision,
) -> Spmm {
    let mut rng = Pcg64Mcg::seed_from_u64(5);
    let mut parts = small_spmm(0, precision, TexelPrecision::F32).into_parts();
    let pairs = parts.views.len() * parts.lights.len();
    for cluster in &mut parts.clusters {
        cluster.components = (0..k * pairs).map(|_| rng.random_range(-0.3f32..0.3)).collect();
    }
    let texels = parts.cluster_ids.len();
    // Rows of different magnitudes, so that texels get different power-of-two scales.
    parts.coefficients = (0..texels * 3 * k)
        .map(|i| rng.random_range(-2.0f32..2.0) * (0.5f32).powi((i / (3 * k).max(1)) as i32))
        .collect();
    parts.components = k;
    parts.texel_precision = texel;
    parts.residual_layout = velvet_spmm::model::ResidualLayout::Scalar;
    Spmm::from_parts(parts).unwrap()
}
