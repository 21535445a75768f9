//! The residual local PCA of one cluster (Mueller et al. 2003, "Compression and real-time
//! rendering of measured BTFs using local PCA"): the mean and leading principal components of
//! `eps = B - analytic` over the cluster's texels, rounded to the basis precision (per value
//! for f16, per vector for snorm8: [`crate::snorm8`]), and the least-squares coefficients of one
//! texel against the rounded basis. Because every coefficient is solved against the basis as
//! stored (its `K x K` normal equations use the Gram matrix of the rounded components), the
//! coefficients absorb the part of the rounding error that lies in the span of the components,
//! and a texel's error is never larger than with the coefficients of the unrounded basis.

use rayon::prelude::*;
use velvet_btf::Btf;

use crate::fit::{DictTable, TexelLobes, linalg, pca};
use crate::model::{BasisPrecision, ResidualLayout};

/// A cluster's residual basis as stored (values rounded to the basis precision).
#[derive(Clone, Debug)]
pub(crate) struct ResidualBasis {
    /// Mean residual, `vpt` values.
    pub mean: Vec<f32>,
    /// `k` components of `ulen` values each ([`ResidualLayout::component_len`]), component `q`
    /// at `[q * ulen .. (q + 1) * ulen]` (zero-padded to `k`).
    pub comps: Vec<f32>,
    /// Components kept.
    pub k: usize,
    /// RGB components (one coefficient each) or scalar ones (one coefficient per channel).
    pub layout: ResidualLayout,
    /// Gram matrix of the rounded components, `k x k`.
    gram: Vec<f64>,
}

impl ResidualBasis {
    /// The RGB-layout basis of `mean` and `comps` (already rounded).
    pub fn new(mean: Vec<f32>, comps: Vec<f32>, k: usize) -> ResidualBasis {
        ResidualBasis::with_layout(mean, comps, k, ResidualLayout::Rgb)
    }

    /// The basis of `mean` and `comps` (already rounded) in `layout`.
    pub fn with_layout(
        mean: Vec<f32>,
        comps: Vec<f32>,
        k: usize,
        layout: ResidualLayout,
    ) -> ResidualBasis {
        let ulen = layout.component_len(mean.len() / 3);
        let mut gram = vec![0f64; k * k];
        for a in 0..k {
            for b in 0..=a {
                let v = linalg::dot_f32(
                    &comps[a * ulen..(a + 1) * ulen],
                    &comps[b * ulen..(b + 1) * ulen],
                );
                gram[a * k + b] = v;
                gram[b * k + a] = v;
            }
        }
        ResidualBasis { mean, comps, k, layout, gram }
    }

    /// Values of one component.
    fn ulen(&self) -> usize {
        self.layout.component_len(self.mean.len() / 3)
    }

    /// Gram matrix of the rounded components, `k x k`.
    pub fn gram(&self) -> &[f64] {
        &self.gram
    }

    /// Least-squares coefficients of the residual `e = B - analytic` (overwritten by
    /// `e - mean`) against the components: `k` (RGB layout) or `3 k`, coefficient `3 q +
    /// channel` (scalar layout, each channel solved on its own). Zero coefficients when the
    /// Gram matrix is singular.
    pub fn coefficients(&self, e: &mut [f32]) -> Vec<f32> {
        let ulen = self.ulen();
        for (x, m) in e.iter_mut().zip(&self.mean) {
            *x -= m;
        }
        let comp = |q: usize| &self.comps[q * ulen..(q + 1) * ulen];
        let solve = |mut rhs: Vec<f64>| -> Vec<f32> {
            let mut g = self.gram.clone();
            if self.k > 0 && !linalg::cholesky_solve(&mut g, self.k, &mut rhs) {
                rhs.iter_mut().for_each(|x| *x = 0.0);
            }
            rhs.iter().map(|&x| x as f32).collect()
        };
        match self.layout {
            ResidualLayout::Rgb => {
                solve((0..self.k).map(|q| linalg::dot_f32(comp(q), e)).collect())
            }
            ResidualLayout::Scalar => {
                let per_channel: Vec<Vec<f32>> = (0..3)
                    .map(|ch| {
                        let rhs = (0..self.k)
                            .map(|q| {
                                comp(q)
                                    .iter()
                                    .zip(e.chunks_exact(3))
                                    .map(|(&u, x)| u as f64 * x[ch] as f64)
                                    .sum()
                            })
                            .collect();
                        solve(rhs)
                    })
                    .collect();
                (0..self.k)
                    .flat_map(|q| (0..3).map(move |ch| (q, ch)))
                    .map(|(q, ch)| per_channel[ch][q])
                    .collect()
            }
        }
    }

    /// `mean + sum_q coef_q u_q` into `out` (f32, in the evaluation order of
    /// [`crate::model::Spmm::eval_texel_captured`]).
    pub fn reconstruct(&self, coef: &[f32], out: &mut [f32]) {
        let ulen = self.ulen();
        out.copy_from_slice(&self.mean);
        // `coef` holds the coefficients of its components, one or three each.
        for q in 0..coef.len() / self.layout.coefficients_per_texel(1) {
            self.layout.add_component(out, &self.comps[q * ulen..(q + 1) * ulen], coef, q);
        }
    }

    /// Squared error `|b - (analytic + mean + sum_q coef_q u_q)|^2` in the evaluation order of
    /// [`crate::model::Spmm::eval_texel_captured`] (f32, the residual summed first).
    pub fn error(&self, b: &[f32], analytic: &[f32], coef: &[f32], scratch: &mut [f32]) -> f64 {
        self.reconstruct(coef, scratch);
        b.iter()
            .zip(analytic)
            .zip(scratch.iter())
            .map(|((&bv, &av), &rv)| ((av + rv) - bv) as f64)
            .map(|d| d * d)
            .sum()
    }
}

/// Settings of the residual PCA.
#[derive(Clone, Copy, Debug)]
pub(crate) struct ResidualOptions {
    pub components: usize,
    pub precision: BasisPrecision,
    pub oversample: usize,
    pub iters: usize,
    pub seed: u64,
}

/// The residuals `eps = B - analytic` of one cluster's texels, held in memory when they take at
/// most 1 GiB, else computed again for every read.
struct ClusterResiduals<'a> {
    btf: &'a Btf,
    table: &'a DictTable,
    members: &'a [usize],
    lobes: &'a [TexelLobes],
    cached: Option<Vec<f32>>,
}

impl<'a> ClusterResiduals<'a> {
    fn new(
        btf: &'a Btf,
        table: &'a DictTable,
        members: &'a [usize],
        lobes: &'a [TexelLobes],
    ) -> ClusterResiduals<'a> {
        let mut r = ClusterResiduals { btf, table, members, lobes, cached: None };
        let vpt = btf.values_per_texel();
        if members.len() * vpt * 4 <= 1 << 30 {
            let mut all = vec![0f32; members.len() * vpt];
            all.par_chunks_mut(vpt)
                .enumerate()
                .for_each_init(|| vec![0f32; vpt], |a, (i, row)| r.compute(i, row, a));
            r.cached = Some(all);
        }
        r
    }

    /// Member `i`'s residual into `out`, with `a` as scratch.
    fn compute(&self, i: usize, out: &mut [f32], a: &mut [f32]) {
        let t = self.members[i];
        self.table.analytic(&self.lobes[t], a);
        self.btf.texel_abrdf(t, out);
        for (o, x) in out.iter_mut().zip(a.iter()) {
            *o -= x;
        }
    }

    /// Member `i`'s residual into `out` (values per texel).
    fn row(&self, i: usize, out: &mut [f32]) {
        let mut scratch = Vec::new();
        out.copy_from_slice(self.row_ref(i, &mut scratch));
    }

    /// Member `i`'s residual: the held row, or computed into `scratch` (which allocates only
    /// then).
    fn row_ref<'s>(&'s self, i: usize, scratch: &'s mut Vec<f32>) -> &'s [f32] {
        let vpt = self.btf.values_per_texel();
        match &self.cached {
            Some(all) => &all[i * vpt..(i + 1) * vpt],
            None => {
                scratch.resize(2 * vpt, 0.0);
                let (out, a) = scratch.split_at_mut(vpt);
                self.compute(i, out, a);
                &scratch[..vpt]
            }
        }
    }
}

/// The residual basis of the texels `members` of one cluster whose analytic parts are
/// `lobes[t]` over `table`.
pub(crate) fn cluster_basis(
    btf: &Btf,
    table: &DictTable,
    members: &[usize],
    lobes: &[TexelLobes],
    opts: &ResidualOptions,
) -> ResidualBasis {
    let vpt = btf.values_per_texel();
    let k = opts.components;
    let residuals = ClusterResiduals::new(btf, table, members, lobes);
    let rows = |i: usize, out: &mut [f32]| residuals.row(i, out);
    let p = pca::pca(members.len(), vpt, &rows, k, opts.oversample, opts.iters, opts.seed);
    let prec = opts.precision;
    let mut mean = p.mean;
    prec.round_vector(&mut mean);
    let mut comps = p.components;
    comps.resize(k * vpt, 0.0);
    for v in comps.chunks_exact_mut(vpt) {
        prec.round_vector(v);
    }
    ResidualBasis::new(mean, comps, k)
}

/// The scalar-layout residual basis of the texels `members` of one cluster
/// ([`ResidualLayout::Scalar`]): the RGB mean of `eps = B - analytic` over the texels, then the
/// `opts.components` leading principal components of the centred residual with each texel's
/// three channels as three rows over the captured pairs, rounded to the basis precision.
pub(crate) fn scalar_cluster_basis(
    btf: &Btf,
    table: &DictTable,
    members: &[usize],
    lobes: &[TexelLobes],
    opts: &ResidualOptions,
) -> ResidualBasis {
    let vpt = btf.values_per_texel();
    let pairs = vpt / 3;
    let k = opts.components;
    let residuals = ClusterResiduals::new(btf, table, members, lobes);
    // The RGB mean over the texels.
    let n = members.len();
    let mean64 = (0..n)
        .into_par_iter()
        .fold(
            || (vec![0f64; vpt], Vec::new()),
            |(mut acc, mut scratch), i| {
                let row = residuals.row_ref(i, &mut scratch);
                acc.iter_mut().zip(row).for_each(|(a, &x)| *a += x as f64);
                (acc, scratch)
            },
        )
        .map(|(acc, _)| acc)
        .reduce(|| vec![0f64; vpt], |a, b| a.iter().zip(&b).map(|(x, y)| x + y).collect());
    let mut mean: Vec<f32> = mean64.iter().map(|&x| (x / n.max(1) as f64) as f32).collect();
    let prec = opts.precision;
    prec.round_vector(&mut mean);
    // Channel rows of the residual less the (rounded) mean: row 3 i + ch is texel i's channel ch
    // over the pairs.
    let channel_row = |r: usize, out: &mut [f32]| {
        let mut scratch = Vec::new();
        let row = residuals.row_ref(r / 3, &mut scratch);
        let ch = r % 3;
        for (p, o) in out.iter_mut().enumerate() {
            *o = row[3 * p + ch] - mean[3 * p + ch];
        }
    };
    let p = pca::pca(3 * n, pairs, &channel_row, k, opts.oversample, opts.iters, opts.seed);
    let mut comps = p.components;
    comps.resize(k * pairs, 0.0);
    for v in comps.chunks_exact_mut(pairs.max(1)) {
        prec.round_vector(v);
    }
    ResidualBasis::with_layout(mean, comps, k, ResidualLayout::Scalar)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fit::candidates::Grid;
    use crate::model::test_models::small_sampling;
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64Mcg;
    use velvet_brdf::{Lobe, LobeModel};
    use velvet_btf::{BtfMeta, Storage};

    #[test]
    fn coefficients_are_least_squares_and_error_matches_a_direct_sum() {
        let (vpt, k) = (90, 3);
        let mut rng = Pcg64Mcg::seed_from_u64(4);
        let mean: Vec<f32> = (0..vpt).map(|_| rng.random_range(-0.1f32..0.1)).collect();
        let comps: Vec<f32> = (0..k * vpt).map(|_| rng.random_range(-0.2f32..0.2)).collect();
        let basis = ResidualBasis::new(mean.clone(), comps.clone(), k);
        let b: Vec<f32> = (0..vpt).map(|_| rng.random_range(0.0f32..1.0)).collect();
        let a: Vec<f32> = (0..vpt).map(|_| rng.random_range(0.0f32..0.5)).collect();
        let mut e: Vec<f32> = b.iter().zip(&a).map(|(x, y)| x - y).collect();
        let coef = basis.coefficients(&mut e);
        // Least squares: the remaining error is orthogonal to every component.
        let r: Vec<f64> = (0..vpt)
            .map(|i| {
                b[i] as f64
                    - a[i] as f64
                    - mean[i] as f64
                    - (0..k).map(|q| coef[q] as f64 * comps[q * vpt + i] as f64).sum::<f64>()
            })
            .collect();
        for q in 0..k {
            let dot: f64 = (0..vpt).map(|i| r[i] * comps[q * vpt + i] as f64).sum();
            assert!(dot.abs() < 1e-4, "component {q}: residual . u = {dot}");
        }
        let direct: f64 = r.iter().map(|x| x * x).sum();
        let mut scratch = vec![0f32; vpt];
        let err = basis.error(&b, &a, &coef, &mut scratch);
        assert!((err - direct).abs() < 1e-5 * direct, "{err} vs {direct}");
    }

    #[test]
    fn residuals_in_a_low_dimensional_affine_space_are_reproduced() {
        let (views, lights) = (small_sampling(7, 0.1), small_sampling(6, 0.5));
        let grid = Grid::new(&views, &lights);
        let lobe = Lobe::with_tilt(LobeModel::Lambertian, [0.0; 3], 0.1, 0.5);
        let table = DictTable::new(&grid, vec![lobe]);
        let mut btf =
            Btf::zeros(5, 4, views.clone(), lights.clone(), Storage::F32, BtfMeta::default())
                .unwrap();
        let vpt = btf.values_per_texel();
        let mut rng = Pcg64Mcg::seed_from_u64(8);
        let shapes: Vec<Vec<f32>> =
            (0..3).map(|_| (0..vpt).map(|_| rng.random_range(-0.1f32..0.1)).collect()).collect();
        let weights: Vec<[f32; 3]> = (0..20).map(|t| [0.2 + 0.01 * t as f32, 0.3, 0.1]).collect();
        btf.par_fill_texels(|t, out| {
            let mut a = vec![0f32; vpt];
            table.analytic(&[(0, weights[t])], &mut a);
            let (s1, s2) = ((t as f32 * 0.7).sin(), (t as f32 * 1.3).cos());
            for i in 0..vpt {
                out[i] = a[i] + shapes[0][i] + s1 * shapes[1][i] + s2 * shapes[2][i];
            }
        });
        let lobes: Vec<Vec<(u16, [f32; 3])>> = (0..20).map(|t| vec![(0, weights[t])]).collect();
        let members: Vec<usize> = (0..20).collect();
        let opts = ResidualOptions {
            components: 2,
            precision: BasisPrecision::F32,
            oversample: 4,
            iters: 4,
            seed: 1,
        };
        let basis = cluster_basis(&btf, &table, &members, &lobes, &opts);
        let (mut b, mut a, mut scratch) = (vec![0f32; vpt], vec![0f32; vpt], vec![0f32; vpt]);
        for t in 0..20 {
            btf.texel_abrdf(t, &mut b);
            table.analytic(&lobes[t], &mut a);
            let mut e: Vec<f32> = b.iter().zip(&a).map(|(x, y)| x - y).collect();
            let coef = basis.coefficients(&mut e);
            let err = basis.error(&b, &a, &coef, &mut scratch);
            assert!(err < 1e-9, "texel {t}: error {err}");
        }
        // With f16 storage the basis holds f16 values.
        let h = cluster_basis(
            &btf,
            &table,
            &members,
            &lobes,
            &ResidualOptions { precision: BasisPrecision::F16, ..opts },
        );
        assert!(BasisPrecision::F16.represents(&h.mean));
        assert!(BasisPrecision::F16.represents(&h.comps));
    }

    /// A cluster of texels whose residuals span more dimensions than the basis keeps, with its
    /// table, lobes and members.
    fn noisy_cluster() -> (Btf, DictTable, Vec<TexelLobes>, Vec<usize>) {
        let (views, lights) = (small_sampling(9, 0.1), small_sampling(8, 0.5));
        let grid = Grid::new(&views, &lights);
        let lobe = Lobe::with_tilt(LobeModel::Lambertian, [0.0; 3], 0.1, 0.5);
        let table = DictTable::new(&grid, vec![lobe]);
        let mut btf =
            Btf::zeros(8, 6, views.clone(), lights.clone(), Storage::F32, BtfMeta::default())
                .unwrap();
        let vpt = btf.values_per_texel();
        let mut rng = Pcg64Mcg::seed_from_u64(21);
        // A few strong shapes, one with a peak that sets its vector's snorm8 scale, and noise.
        let mut shapes: Vec<Vec<f32>> =
            (0..4).map(|_| (0..vpt).map(|_| rng.random_range(-0.05f32..0.05)).collect()).collect();
        shapes[0][7] = 0.6;
        let weights: Vec<[f32; 3]> = (0..48).map(|t| [0.2 + 0.005 * t as f32, 0.3, 0.1]).collect();
        let noise: Vec<f32> = (0..48 * vpt).map(|_| rng.random_range(-0.004f32..0.004)).collect();
        btf.par_fill_texels(|t, out| {
            let mut a = vec![0f32; vpt];
            table.analytic(&[(0, weights[t])], &mut a);
            let s = [1.0, (t as f32 * 0.7).sin(), (t as f32 * 1.3).cos(), (t as f32 * 0.3).sin()];
            for i in 0..vpt {
                out[i] = a[i] + noise[t * vpt + i];
                for (q, shape) in shapes.iter().enumerate() {
                    out[i] += s[q] * shape[i];
                }
            }
        });
        let lobes: Vec<TexelLobes> = (0..48).map(|t| vec![(0, weights[t])]).collect();
        (btf, table, lobes, (0..48).collect())
    }

    #[test]
    fn coefficients_refitted_to_the_snorm8_basis_are_never_worse_than_the_old_ones() {
        let (btf, table, lobes, members) = noisy_cluster();
        let vpt = btf.values_per_texel();
        for (precision, k) in [BasisPrecision::Snorm8, BasisPrecision::Snorm8Sq]
            .into_iter()
            .flat_map(|p| [1, 2, 3, 5].map(|k| (p, k)))
        {
            let curve = precision.curve().unwrap();
            let opts = ResidualOptions {
                components: k,
                precision: BasisPrecision::F32,
                oversample: 4,
                iters: 4,
                seed: 3,
            };
            let exact = cluster_basis(&btf, &table, &members, &lobes, &opts);
            let q = cluster_basis(
                &btf,
                &table,
                &members,
                &lobes,
                &ResidualOptions { precision, ..opts },
            );
            // The same principal components, quantised one vector at a time.
            let mut mean = exact.mean.clone();
            crate::snorm8::round_vector(&mut mean, curve);
            assert_eq!(q.mean, mean);
            for (a, b) in q.comps.chunks_exact(vpt).zip(exact.comps.chunks_exact(vpt)) {
                assert_eq!(a, &crate::snorm8::quantise_vector(b, curve).decoded()[..]);
                assert!(precision.represents(a));
            }
            let (mut b, mut a, mut scratch) = (vec![0f32; vpt], vec![0f32; vpt], vec![0f32; vpt]);
            let (mut sum_old, mut sum_new) = (0.0, 0.0);
            for &t in &members {
                btf.texel_abrdf(t, &mut b);
                table.analytic(&lobes[t], &mut a);
                let e: Vec<f32> = b.iter().zip(&a).map(|(x, y)| x - y).collect();
                let old = exact.coefficients(&mut e.clone());
                let new = q.coefficients(&mut e.clone());
                let err_old = q.error(&b, &a, &old, &mut scratch);
                let err_new = q.error(&b, &a, &new, &mut scratch);
                assert!(
                    err_new <= err_old * (1.0 + 1e-5) + 1e-12,
                    "{precision:?} K {k} texel {t}: refitted {err_new:e} > kept {err_old:e}"
                );
                sum_old += err_old;
                sum_new += err_new;
            }
            assert!(
                sum_new < sum_old,
                "{precision:?} K {k}: refitting gains nothing ({sum_new} vs {sum_old})"
            );
            eprintln!("{precision:?} K {k}: squared error {sum_old:e} kept, {sum_new:e} refitted");
        }
    }
}
