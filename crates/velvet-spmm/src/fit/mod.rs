//! Fitting a BTF to an SPMM, on the CPU with rayon, seeded and deterministic (the same input and
//! options give the same model, bit for bit, whatever the number of threads).
//!
//! Stages ([`fit`]):
//!
//! 1. **features**: every texel's ABRDF at [`FitOptions::feature_pairs`] captured (view, light)
//!    pairs spread over the grid ([`spread_pairs`]; by default all of them, since a glossy
//!    texel's highlight lies at the few pairs near the mirror configuration), RGB, projected on
//!    the leading [`FitOptions::feature_dims`] principal components of a seeded subsample of at
//!    most 4096 texels. Rows are read from the BTF as needed.
//! 2. **clustering** (two levels): k-means (k-means++ seeding, [`FitOptions::kmeans_restarts`]
//!    seeded restarts) on a seeded subsample of at most [`FitOptions::kmeans_sample`] texels,
//!    then all texels are assigned to the nearest centroid and Lloyd iterations continue on the
//!    full set. Empty clusters are dropped.
//! 3. **candidates**: the dictionary of rotated lobes the representatives are fitted over: the
//!    seven families x coarse parameter grids ([`candidates::param_grid`]) x lobe normals on
//!    rings of [`FitOptions::tilt_step_deg`] ([`candidates::tilt_grid`]), each a unit column of
//!    p_j over all captured pairs, with their Gram matrix. Parameters stay within
//!    [`candidates::LobeBounds`]: no lobe narrower than [`FitOptions::min_lobe_width`] times
//!    the sampling's spacing, here and in every later stage.
//! 4. **representatives**: per cluster the texel nearest the centroid plus texels spread by
//!    farthest-point sampling (among the 80% nearest the centroid, so outliers are not chosen);
//!    each gets a full sparse fit of its luminance: BLasso over the candidates, Nelder-Mead
//!    refinement of every selected lobe's parameters and normal with the weights re-solved by
//!    NNLS, and a search over the other families for the strongest lobes
//!    ([`refine::fit_representative`]). The union of the lobes found, deduplicated, is the
//!    cluster's dictionary.
//! 5. **texels**: every texel picks at most [`FitOptions::max_lobes`] lobes of its cluster's
//!    dictionary by greedy non-negative orthogonal matching pursuit on the dictionary's Gram
//!    matrix (the best few candidates by correlation with the residual are each tried with a
//!    full NNLS, the best is kept; stop when the squared error falls by less than
//!    [`FitOptions::min_gain`] of the texel's energy), then swaps of one chosen lobe for another
//!    while the error falls; RGB weights by NNLS. No weight may exceed the largest the texel
//!    precision stores (65504 for f16): a choice that needs more (a lobe whose values over the
//!    grid are tiny) is passed over here, in stage 7 and in stage 8, since clamping it later
//!    would leave the texel far from its fit and its cluster's basis fitted to another
//!    residual (the floor tile's bevel clusters fell to 11 to 12 dB that way).
//! 6. **residual**: per cluster, eps = B - analytic over the captured grid; mean and
//!    [`FitOptions::components`] principal components by subspace iteration ([`pca`]), rounded
//!    to the basis precision (f16 per value; snorm8 and snorm8sq per vector, one scale each). Every later
//!    stage fits against the rounded basis.
//! 7. **refinement** ([`FitOptions::rounds`]): every texel's lobes are selected again, this time
//!    jointly with the residual basis (lobe weights and residual coefficients minimise the
//!    error with all components together), in its own cluster and in the
//!    [`FitOptions::reassign_candidates`] - 1 nearest others; it keeps the best fit (its previous
//!    one included), so texels move to the cluster that represents them best, as in local PCA
//!    (Mueller et al. 2003); the changed clusters' residual bases are recomputed.
//! 8. **sharp** ([`FitOptions::sharp_lattice_deg`]): against the texel less its residual part,
//!    every sharp lobe the texel uses (one whose energy lies within 10 degrees of its normal)
//!    moves its normal, within [`FitOptions::sharp_reach_deg`], to the point of a fine lattice
//!    of normals that explains the texel best, and sharp lobes are added (or replace the
//!    weakest) at the normals of the largest peaks left unexplained; changes are kept only
//!    where the texel's error falls (`sharp`). Per cluster the
//!    [`FitOptions::sharp_max_lobes`] moved lobes proposed by the most texels join the
//!    dictionary; texels whose proposal needs another keep their lobes. The changed clusters'
//!    residual bases are recomputed (RGB layout; scalar bases are all fitted at stage 9).
//! 9. **coefficients**: lobe weights rounded to [`FitOptions::texel_precision`] (within its
//!    range by stage 5's bound; clamped as a safeguard); with the scalar residual layout
//!    ([`FitOptions::residual_layout`]) each cluster's bases are replaced by its RGB mean and
//!    [`FitOptions::components`] scalar components, the principal components of the residual
//!    the rounded lobes leave with every texel's three channels as three rows over the pairs;
//!    then per texel the residual
//!    coefficients by least squares against its cluster's rounded basis (a `K x K` system of
//!    the rounded components' Gram matrix, one per channel for scalar components), so they absorb
//!    part of the basis' rounding or quantisation error and of the weights' rounding, and are
//!    rounded in turn. The fit statistics are those of the model as stored.

pub mod blasso;
pub mod candidates;
pub mod kmeans;
pub mod linalg;
pub mod pca;
pub mod refine;
mod residual;
mod sharp;
mod texel;

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use velvet_brdf::Lobe;
use velvet_btf::{Btf, BtfData};

use crate::error::{Result, SpmmError};
use crate::model::{
    BasisPrecision, FitStats, MAX_CLUSTERS, MAX_COMPONENTS, MAX_TEXEL_LOBES, ResidualLayout, Spmm,
    SpmmCluster, SpmmMeta, SpmmParts, TexelPrecision,
};
use candidates::{Candidates, Grid};
use refine::{RefineOptions, fit_representative};
use residual::{ResidualBasis, ResidualOptions};
use sharp::{AimedLobe, AimedLobes, SharpOptions};
use texel::{JointTerms, fit_texel};

/// One texel's lobes: indices into its cluster's dictionary with their RGB weights.
type TexelLobes = Vec<(u16, [f32; 3])>;

/// Rec. 709 luminance weights (linear RGB), the channel representatives are fitted on.
pub const LUMINANCE: [f32; 3] = [0.2126, 0.7152, 0.0722];

/// The fitter's revision: raised whenever the same BTF and [`FitOptions`] give another model
/// (a fix or an improvement of a stage), so caches keyed on the settings can tell a model of
/// an older fitter from a current one.
pub const REVISION: u32 = 3;

/// Fitting settings. The defaults aim at about 1:100 compression of an 81 x 81 direction BTF
/// at 256 x 256 texels with a PSNR of 38 dB or more on the generated materials.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FitOptions {
    /// Texel clusters (1 to 256; a cluster id is one byte). Default 48 (the paper uses 32; the
    /// 8-bit basis leaves room for more at the same bytes).
    pub clusters: usize,
    /// Representative texels fully fitted per cluster. Default 4.
    pub representatives: usize,
    /// Most lobes per texel (1 to 255). Default 4.
    pub max_lobes: usize,
    /// Most lobes BLasso selects for one representative. Default 6.
    pub representative_lobes: usize,
    /// Residual principal components kept per cluster. Default 18 scalar components (at 256 x
    /// 256 texels, 48 clusters, an 8-bit basis and 8-bit coefficients, an 81 x 81 direction
    /// BTF's file stays within 1:100 of the 8-bit table; the GPU reads a (view, light) pair of
    /// the mean and up to 13 components in one 16-byte load, up to 29 in two); with f16
    /// coefficients 13 fit the same budget, with RGB components 8.
    pub components: usize,
    /// Storage of the residual bases. Default snorm8sq (one byte per value on the square curve
    /// and an f32 scale per vector: the error of a value `x` is up to about
    /// `sqrt(s |x|) / 127` for the vector's largest magnitude `s`, fine where most values lie,
    /// and the coefficients, solved against the quantised basis, partly absorb it); snorm8
    /// (the linear curve, up to `s / 254` everywhere) takes the same bytes, f16 (about 5e-4
    /// relative) twice, f32 four times.
    pub basis_precision: BasisPrecision,
    /// Storage of the per-texel lobe weights and residual coefficients. Default q8: f16 lobe
    /// weights (2^-11 relative rounding, far below the fit error) and each texel's
    /// coefficients as 8-bit codes times a power-of-two scale (an error of at most half a step,
    /// 1/128 to 1/254 of the texel's largest coefficient; measured on a 256 x 256 material,
    /// 3e-4 more squared error than f16 coefficients), `3 K + 1` bytes a texel instead of
    /// `6 K`; f16 keeps the coefficients in f16 too, f32 takes twice the bytes of f16.
    pub texel_precision: TexelPrecision,
    /// Layout of the stored residual components: `rgb` (one RGB vector and one coefficient per
    /// texel each) or `scalar` (one scalar vector shared by the channels and three coefficients
    /// per texel each: a third of the basis bytes). Stages 6 to 8 fit with RGB components
    /// whatever the layout ([`FitOptions::working_components`] of them); with `scalar`, stage 9
    /// replaces them by scalar components fitted to the final residual. Default scalar (at the
    /// same bytes 13 scalar components give 0.8 to 3.6 dB more than 8 RGB ones on the
    /// generated materials, BENCHMARKS.md).
    pub residual_layout: ResidualLayout,
    /// Seed of every random choice. Default 1.
    pub seed: u64,
    /// Dimensions of the clustering features. Default 24.
    pub feature_dims: usize,
    /// Captured (view, light) pairs the clustering features look at, spread evenly
    /// ([`spread_pairs`]); all pairs when the BTF has fewer. Default 8192 (all 6561 pairs of
    /// UBO2003: a glossy texel's highlight lies at few pairs, which a subset misses).
    pub feature_pairs: usize,
    /// Texels the first clustering level runs on. Default 8192.
    pub kmeans_sample: usize,
    /// Seeded k-means++ restarts of the first level. Default 3.
    pub kmeans_restarts: usize,
    /// Most Lloyd iterations per level. Default 25.
    pub kmeans_iters: usize,
    /// BLasso step as a fraction of the representative's luminance norm. Default 0.01.
    pub blasso_step: f64,
    /// BLasso stops when lambda reaches this fraction of its start. Default 0.001.
    pub blasso_lambda_ratio: f64,
    /// Polar step of the candidate normals, degrees. Default 12.
    pub tilt_step_deg: f32,
    /// Rings of candidate normals (ring k at k x step, 6k normals). Default 5 (61 normals, up
    /// to 48 degrees).
    pub tilt_rings: usize,
    /// Nelder-Mead evaluations per lobe and sweep. Default 160.
    pub refine_evals: usize,
    /// Refinement sweeps over a representative's lobes. Default 2.
    pub refine_sweeps: usize,
    /// Strongest lobes per representative that try the other families. Default 2.
    pub family_search: usize,
    /// A texel adds a lobe only if its squared error falls by at least this fraction of the
    /// texel's energy. Default 1e-4.
    pub min_gain: f64,
    /// Rounds of refinement after the first residual fit. In each, every texel's lobes are
    /// refitted jointly with its cluster's residual basis (lobe weights and residual
    /// coefficients minimising the error together), and also to each of the
    /// [`FitOptions::reassign_candidates`] - 1 nearest other clusters; the texel keeps whichever
    /// represents it with the least error (its previous fit included), and the residual bases
    /// of the clusters that changed are recomputed (texels reassigned as in local PCA, Mueller
    /// et al. 2003). Default 2.
    pub rounds: usize,
    /// Clusters a texel is fitted to in each refinement round: its own and the nearest others
    /// by feature centroid (1: its own only). Default 2.
    pub reassign_candidates: usize,
    /// Lattice step of the normals sharp lobes are aimed at, degrees (slope space; see
    /// [`FitOptions::sharp_reach_deg`]); 0 turns the aiming off. Default 0.4.
    pub sharp_lattice_deg: f32,
    /// After the refinement rounds, every sharp lobe a texel uses (one whose energy lies
    /// within 10 degrees of its normal) may move its normal by up to this angle, degrees, to
    /// the lattice point that explains the texel best; the moved lobes join the cluster's
    /// dictionary. Default 4.
    pub sharp_reach_deg: f32,
    /// Most aimed lobes added to one cluster's dictionary: those proposed by the most texels.
    /// Default 96 (about 160 kB for 32 clusters).
    pub sharp_max_lobes: usize,
    /// The narrowest lobe the fit may use, as a fraction of the sampling's spacing (the median
    /// angle between a captured direction and its nearest neighbour, the coarser of the view
    /// and light samplings; [`candidates::sampling_spacing`]): every lobe's half width at half
    /// maximum ([`velvet_brdf::LobeModel::half_width`]) is at least this times the spacing.
    /// Narrower lobes fit the captured values but peak, unseen, between them. 0 removes the
    /// bound. Default 0.5 (7.5 degrees for UBO2003's 15-degree spacing).
    pub min_lobe_width: f32,
    /// Subspace iterations of the residual PCA. Default 3.
    pub pca_iters: usize,
    /// Extra columns of the residual PCA's subspace. Default 8.
    pub pca_oversample: usize,
}

impl Default for FitOptions {
    fn default() -> Self {
        FitOptions {
            clusters: 48,
            representatives: 4,
            max_lobes: 4,
            representative_lobes: 6,
            components: 18,
            basis_precision: BasisPrecision::Snorm8Sq,
            texel_precision: TexelPrecision::Q8,
            residual_layout: ResidualLayout::Scalar,
            seed: 1,
            feature_dims: 24,
            feature_pairs: 8192,
            kmeans_sample: 8192,
            kmeans_restarts: 3,
            kmeans_iters: 25,
            blasso_step: 0.01,
            blasso_lambda_ratio: 1e-3,
            tilt_step_deg: 12.0,
            tilt_rings: 5,
            refine_evals: 160,
            refine_sweeps: 2,
            family_search: 2,
            min_gain: 1e-4,
            rounds: 2,
            reassign_candidates: 2,
            sharp_lattice_deg: 0.4,
            sharp_reach_deg: 4.0,
            sharp_max_lobes: 96,
            min_lobe_width: 0.5,
            pca_iters: 3,
            pca_oversample: 8,
        }
    }
}

impl FitOptions {
    /// RGB residual components of the working bases of stages 6 to 8: `components` for the
    /// RGB layout; for the scalar layout two thirds of them (rounded up), about the basis
    /// bytes of the stored scalar components.
    pub fn working_components(&self) -> usize {
        match self.residual_layout {
            ResidualLayout::Rgb => self.components,
            ResidualLayout::Scalar => (2 * self.components).div_ceil(3),
        }
    }

    /// Check the ranges of every setting.
    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(SpmmError::invalid(m));
        if !(1..=MAX_CLUSTERS).contains(&self.clusters) {
            return bad(format!("clusters = {} (need 1 to {MAX_CLUSTERS})", self.clusters));
        }
        if !(1..=MAX_TEXEL_LOBES).contains(&self.max_lobes) {
            return bad(format!("max_lobes = {} (need 1 to {MAX_TEXEL_LOBES})", self.max_lobes));
        }
        if self.components > MAX_COMPONENTS {
            return bad(format!("components = {} (at most {MAX_COMPONENTS})", self.components));
        }
        if self.representatives == 0 || self.representative_lobes == 0 {
            return bad("representatives and representative_lobes must be at least 1".into());
        }
        if self.feature_dims == 0 || self.feature_pairs == 0 || self.kmeans_sample == 0 {
            return bad("feature_dims, feature_pairs and kmeans_sample must be at least 1".into());
        }
        if !(self.blasso_step > 0.0 && self.blasso_step < 1.0) {
            return bad(format!("blasso_step = {} (need 0 < step < 1)", self.blasso_step));
        }
        if !(0.0..1.0).contains(&self.blasso_lambda_ratio) {
            return bad(format!(
                "blasso_lambda_ratio = {} (need [0, 1))",
                self.blasso_lambda_ratio
            ));
        }
        if !(self.tilt_step_deg > 0.0 && self.tilt_step_deg * self.tilt_rings as f32 <= 90.0)
            || self.tilt_rings == 0
        {
            return bad(format!(
                "tilt_step_deg = {} x tilt_rings = {} must lie in (0, 90] degrees",
                self.tilt_step_deg, self.tilt_rings
            ));
        }
        if self.reassign_candidates == 0 {
            return bad("reassign_candidates must be at least 1 (the texel's own cluster)".into());
        }
        if !(0.0..=5.0).contains(&self.sharp_lattice_deg)
            || !(0.0..=20.0).contains(&self.sharp_reach_deg)
        {
            return bad(format!(
                "sharp_lattice_deg = {} (need [0, 5]) or sharp_reach_deg = {} (need [0, 20])",
                self.sharp_lattice_deg, self.sharp_reach_deg
            ));
        }
        if !(0.0..=2.0).contains(&self.min_lobe_width) {
            return bad(format!("min_lobe_width = {} (need [0, 2])", self.min_lobe_width));
        }
        if !(0.0..1.0).contains(&self.min_gain) {
            return bad(format!("min_gain = {} (need [0, 1))", self.min_gain));
        }
        Ok(())
    }
}

/// Progress of a long fit: `stage` starts a stage of `total` units, `advance` reports units done
/// (from any thread).
pub trait FitProgress: Sync {
    fn stage(&self, name: &str, total: u64);
    fn advance(&self, n: u64);
}

/// A [`FitProgress`] that reports nothing.
#[derive(Clone, Copy, Debug, Default)]
pub struct NoProgress;

impl FitProgress for NoProgress {
    fn stage(&self, _name: &str, _total: u64) {}
    fn advance(&self, _n: u64) {}
}

/// A cluster's dictionary over the captured grid.
struct DictTable {
    lobes: Vec<Lobe>,
    /// Pair-major `pairs x L`: lobe `j` at pair `p` is `cols[p * L + j]`.
    cols: Vec<f32>,
    /// `L x L` Gram matrix, f64; empty for a table from [`DictTable::extended`], which serves
    /// evaluation only.
    gram: Vec<f64>,
}

/// Recomputes with `basis_of` the residual basis of every cluster marked in `changed`, as a
/// "residual" progress stage of one step per cluster.
fn refit_bases(
    progress: &dyn FitProgress,
    changed: &[bool],
    bases: &mut [ResidualBasis],
    basis_of: impl Fn(usize) -> ResidualBasis,
) {
    debug_assert_eq!(changed.len(), bases.len());
    progress.stage("residual", changed.len() as u64);
    for (c, basis) in bases.iter_mut().enumerate() {
        if changed[c] {
            *basis = basis_of(c);
        }
        progress.advance(1);
    }
}

/// Each lobe's values over `grid` (one column per lobe).
fn lobe_columns(grid: &Grid, lobes: &[Lobe]) -> Vec<Vec<f32>> {
    lobes
        .par_iter()
        .map(|lobe| {
            let mut c = vec![0f32; grid.pairs()];
            grid.column(lobe, &mut c);
            c
        })
        .collect()
}

impl DictTable {
    fn new(grid: &Grid, lobes: Vec<Lobe>) -> DictTable {
        let l = lobes.len();
        let pairs = grid.pairs();
        let lobe_major = lobe_columns(grid, &lobes);
        let mut cols = vec![0f32; pairs * l];
        for (j, c) in lobe_major.iter().enumerate() {
            for (p, &x) in c.iter().enumerate() {
                cols[p * l + j] = x;
            }
        }
        let mut gram = vec![0f64; l * l];
        for a in 0..l {
            for b in 0..=a {
                let v: f64 = lobe_major[a]
                    .iter()
                    .zip(&lobe_major[b])
                    .map(|(x, y)| *x as f64 * *y as f64)
                    .sum();
                gram[a * l + b] = v;
                gram[b * l + a] = v;
            }
        }
        DictTable { lobes, cols, gram }
    }

    /// This table with `extra` lobes appended (their columns over `grid`), without a Gram
    /// matrix: for [`DictTable::analytic`] and [`DictTable::correlate`] only.
    fn extended(&self, grid: &Grid, extra: &[Lobe]) -> DictTable {
        let (l0, pairs) = (self.len(), grid.pairs());
        let l = l0 + extra.len();
        let extra_cols = lobe_columns(grid, extra);
        let mut cols = vec![0f32; pairs * l];
        for (p, row) in cols.chunks_exact_mut(l).enumerate() {
            row[..l0].copy_from_slice(&self.cols[p * l0..(p + 1) * l0]);
            for (x, c) in row[l0..].iter_mut().zip(&extra_cols) {
                *x = c[p];
            }
        }
        let mut lobes = self.lobes.clone();
        lobes.extend_from_slice(extra);
        DictTable { lobes, cols, gram: Vec::new() }
    }

    fn len(&self) -> usize {
        self.lobes.len()
    }

    /// `D^T b` per channel for a texel ABRDF `b` (pair-major RGB): `out[j * 3 + ch]`.
    fn correlate(&self, b: &[f32]) -> Vec<f64> {
        let l = self.len();
        let mut out = vec![0f64; l * 3];
        let mut acc = vec![0f32; l * 3];
        let pairs = b.len() / 3;
        for block in (0..pairs).step_by(128) {
            acc.fill(0.0);
            for p in block..(block + 128).min(pairs) {
                let row = &self.cols[p * l..(p + 1) * l];
                let (r, g, bl) = (b[p * 3], b[p * 3 + 1], b[p * 3 + 2]);
                for (j, &d) in row.iter().enumerate() {
                    acc[j * 3] += d * r;
                    acc[j * 3 + 1] += d * g;
                    acc[j * 3 + 2] += d * bl;
                }
            }
            for (o, &a) in out.iter_mut().zip(&acc) {
                *o += a as f64;
            }
        }
        out
    }

    /// Analytic part of a texel over the grid, in the order of [`Spmm::eval_texel_captured`].
    fn analytic(&self, lobes: &[(u16, [f32; 3])], out: &mut [f32]) {
        let l = self.len();
        out.fill(0.0);
        for &(j, w) in lobes {
            let j = j as usize;
            for (p, o) in out.chunks_exact_mut(3).enumerate() {
                let x = self.cols[p * l + j];
                o[0] += w[0] * x;
                o[1] += w[1] * x;
                o[2] += w[2] * x;
            }
        }
    }
}

/// Whether two lobes are the same for the dictionary (same family, normals within 0.25
/// degrees, parameters within 1e-3 relative).
fn same_lobe(a: &Lobe, b: &Lobe) -> bool {
    a.model == b.model
        && a.frame.z.dot(b.frame.z) > 0.25f32.to_radians().cos()
        && a.frame.x.dot(b.frame.x) > 0.9999
        && a.params
            .iter()
            .zip(&b.params)
            .all(|(x, y)| (x - y).abs() <= 1e-3 * x.abs().max(y.abs()).max(1e-3))
}

/// CRC-32 of the BTF's value array as stored (little-endian).
fn data_crc(btf: &Btf) -> u32 {
    let mut h = crc32fast::Hasher::new();
    if cfg!(target_endian = "little") {
        match btf.data() {
            BtfData::F32(v) => h.update(bytemuck::cast_slice(v)),
            BtfData::F16(v) => h.update(bytemuck::cast_slice(v)),
        }
    } else {
        match btf.data() {
            BtfData::F32(v) => v.iter().for_each(|x| h.update(&x.to_le_bytes())),
            BtfData::F16(v) => v.iter().for_each(|x| h.update(&x.to_le_bytes())),
        }
    }
    h.finalize()
}

/// Indices of `n` of the `pairs` captured pairs, spread evenly: one in each of `n` equal
/// intervals, at a position inside it that varies from interval to interval (by the golden
/// ratio), so that a regular grid of pairs (a light set repeating every `n_lights` pairs) is not
/// aliased onto a few lights. All pairs when `n >= pairs`.
pub fn spread_pairs(pairs: usize, n: usize) -> Vec<usize> {
    if n >= pairs {
        return (0..pairs).collect();
    }
    const PHI: f64 = 0.618_033_988_749_894_8;
    (0..n)
        .map(|i| {
            let jitter = (i as f64 * PHI).fract();
            (((i as f64 + jitter) * pairs as f64 / n as f64) as usize).min(pairs - 1)
        })
        .collect()
}

/// Clustering features of every texel (`texels x d`, row-major, `d >= 1`): its ABRDF at
/// [`FitOptions::feature_pairs`] pairs ([`spread_pairs`]), RGB, projected on the leading
/// [`FitOptions::feature_dims`] principal components of a seeded subsample of at most 4096
/// texels. Rows are read from the BTF as needed, so memory stays at the features and one block
/// of rows per thread.
fn texel_features(btf: &Btf, opts: &FitOptions, progress: &dyn FitProgress) -> Vec<f32> {
    let n_texels = btf.texel_count();
    let pairs = btf.n_views() * btf.n_lights();
    let vpt = pairs * 3;
    let pair_idx = spread_pairs(pairs, opts.feature_pairs);
    let fdim = 3 * pair_idx.len();
    let all = pair_idx.len() == pairs;
    let gather = |t: usize, buf: &mut [f32], out: &mut [f32]| {
        if all {
            btf.texel_abrdf(t, out);
        } else {
            btf.texel_abrdf(t, buf);
            for (o, &p) in out.chunks_exact_mut(3).zip(&pair_idx) {
                o.copy_from_slice(&buf[3 * p..3 * p + 3]);
            }
        }
    };
    let sample: Vec<usize> = {
        let m = n_texels.min(4096);
        let mut rng = Pcg64Mcg::seed_from_u64(opts.seed ^ 0xfea7);
        let mut idx: Vec<usize> = (0..n_texels).collect();
        for i in 0..m {
            let j = rng.random_range(i..n_texels);
            idx.swap(i, j);
        }
        let mut s = idx[..m].to_vec();
        s.sort_unstable();
        s
    };
    let sample_row = |i: usize, out: &mut [f32]| {
        let mut buf = if all { Vec::new() } else { vec![0f32; vpt] };
        gather(sample[i], &mut buf, out);
    };
    let fd = opts.feature_dims.min(fdim);
    let fpca = pca::pca(sample.len(), fdim, &sample_row, fd, 8, 3, opts.seed ^ 0xfeed);
    let fd = fpca.components.len() / fdim;
    if fd == 0 {
        return vec![0f32; n_texels];
    }
    // Features = (row - mean) U^T, in independent blocks of texels.
    let ut = faer::MatRef::from_row_major_slice(&fpca.components, fd, fdim).transpose();
    let offset: Vec<f32> = (0..fd)
        .map(|k| linalg::dot_f32(&fpca.components[k * fdim..(k + 1) * fdim], &fpca.mean) as f32)
        .collect();
    const B: usize = 64;
    let mut features = vec![0f32; n_texels * fd];
    features.par_chunks_mut(B * fd).enumerate().for_each_init(
        || (vec![0f32; B * fdim], if all { Vec::new() } else { vec![0f32; vpt] }),
        |(rows, buf), (blk, f)| {
            let b = f.len() / fd;
            for (k, row) in rows.chunks_exact_mut(fdim).take(b).enumerate() {
                gather(blk * B + k, buf, row);
            }
            let dst = faer::MatMut::from_row_major_slice_mut(f, b, fd);
            let src = faer::MatRef::from_row_major_slice(&rows[..b * fdim], b, fdim);
            faer::linalg::matmul::matmul(dst, faer::Accum::Replace, src, ut, 1.0, faer::Par::Seq);
            for row in f.chunks_exact_mut(fd) {
                for (x, o) in row.iter_mut().zip(&offset) {
                    *x -= o;
                }
            }
            progress.advance(b as u64);
        },
    );
    features
}

/// Fit `btf` to an SPMM (see the module documentation for the stages).
pub fn fit(btf: &Btf, opts: &FitOptions, progress: &dyn FitProgress) -> Result<Spmm> {
    opts.validate()?;
    let n_texels = btf.texel_count();
    let grid = Grid::new(btf.views(), btf.lights());
    let pairs = grid.pairs();
    let vpt = pairs * 3;

    // 1. Features.
    progress.stage("features", n_texels as u64);
    let features = texel_features(btf, opts, progress);
    let fd = features.len() / n_texels;

    // 2. Clustering.
    progress.stage("clustering", 1);
    let km = kmeans::kmeans_two_level(
        &features,
        fd,
        opts.clusters.min(n_texels),
        opts.seed,
        opts.kmeans_sample,
        opts.kmeans_iters,
        opts.kmeans_restarts,
    );
    let k0 = km.centroids.len() / fd;
    let mut members: Vec<Vec<usize>> = vec![Vec::new(); k0];
    for (t, &a) in km.assignment.iter().enumerate() {
        members[a as usize].push(t);
    }
    let kept: Vec<usize> = (0..k0).filter(|&c| !members[c].is_empty()).collect();
    let mut relabel = vec![0u8; k0];
    for (new, &old) in kept.iter().enumerate() {
        relabel[old] = new as u8;
    }
    let cluster_ids: Vec<u8> = km.assignment.iter().map(|&a| relabel[a as usize]).collect();
    let members: Vec<Vec<usize>> = kept.iter().map(|&c| std::mem::take(&mut members[c])).collect();
    let centroids: Vec<&[f32]> =
        kept.iter().map(|&c| &km.centroids[c * fd..(c + 1) * fd]).collect();
    progress.advance(1);

    // 3. Candidates.
    let tilts = candidates::tilt_grid(opts.tilt_step_deg, opts.tilt_rings);
    progress.stage("candidates", 1);
    let bounds =
        candidates::LobeBounds::for_samplings(btf.views(), btf.lights(), opts.min_lobe_width);
    let cand = Candidates::build(&grid, &tilts, &bounds);
    progress.advance(1);

    // 4. Representatives and dictionaries.
    let dist2 = |t: usize, c: &[f32]| -> f32 {
        features[t * fd..(t + 1) * fd].iter().zip(c).map(|(a, b)| (a - b) * (a - b)).sum()
    };
    let reps: Vec<(usize, usize)> = members
        .iter()
        .enumerate()
        .flat_map(|(c, m)| {
            let mut by_dist: Vec<(f32, usize)> =
                m.iter().map(|&t| (dist2(t, centroids[c]), t)).collect();
            by_dist.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
            let pool: Vec<usize> =
                by_dist[..(by_dist.len() * 4).div_ceil(5).max(1)].iter().map(|x| x.1).collect();
            let mut chosen = vec![pool[0]];
            while chosen.len() < opts.representatives.min(pool.len()) {
                let far = pool
                    .iter()
                    .copied()
                    .filter(|t| !chosen.contains(t))
                    .max_by(|&a, &b| {
                        let da = chosen
                            .iter()
                            .map(|&s| dist2(a, &features[s * fd..(s + 1) * fd]))
                            .fold(f32::INFINITY, f32::min);
                        let db = chosen
                            .iter()
                            .map(|&s| dist2(b, &features[s * fd..(s + 1) * fd]))
                            .fold(f32::INFINITY, f32::min);
                        da.total_cmp(&db).then(b.cmp(&a))
                    })
                    .expect("pool larger than chosen");
                chosen.push(far);
            }
            chosen.into_iter().map(move |t| (c, t))
        })
        .collect();
    progress.stage("representatives", reps.len() as u64);
    let ropts = RefineOptions {
        step: opts.blasso_step,
        lambda_ratio: opts.blasso_lambda_ratio,
        max_lobes: opts.representative_lobes,
        evals: opts.refine_evals,
        sweeps: opts.refine_sweeps,
        family_search: opts.family_search,
    };
    let rep_lobes: Vec<Vec<(Lobe, f64)>> = reps
        .par_iter()
        .map(|&(_, t)| {
            let abrdf = btf.texel_abrdf_vec(t);
            let y: Vec<f32> = abrdf
                .chunks_exact(3)
                .map(|p| LUMINANCE[0] * p[0] + LUMINANCE[1] * p[1] + LUMINANCE[2] * p[2])
                .collect();
            let r = fit_representative(&grid, &cand, &y, &ropts);
            progress.advance(1);
            r
        })
        .collect();
    drop(cand);
    let mut dictionaries: Vec<Vec<Lobe>> = vec![Vec::new(); members.len()];
    for (&(c, _), lobes) in reps.iter().zip(&rep_lobes) {
        for (lobe, _) in lobes {
            if !dictionaries[c].iter().any(|d| same_lobe(d, lobe))
                && dictionaries[c].len() < crate::model::MAX_DICTIONARY_LOBES
            {
                dictionaries[c].push(*lobe);
            }
        }
    }

    // 5. Per-texel sparse weights, none beyond what the texel precision stores.
    let max_weight = opts.texel_precision.max() as f64;
    progress.stage("texels", n_texels as u64);
    let mut tables: Vec<DictTable> =
        dictionaries.into_par_iter().map(|d| DictTable::new(&grid, d)).collect();
    let mut cluster_ids = cluster_ids;
    let mut texel_lobes: Vec<TexelLobes> = (0..n_texels)
        .into_par_iter()
        .map_init(
            || vec![0f32; vpt],
            |buf, t| {
                btf.texel_abrdf(t, buf);
                let table = &tables[cluster_ids[t] as usize];
                let r = fit_texel(table, None, buf, opts.max_lobes, opts.min_gain, max_weight);
                progress.advance(1);
                r
            },
        )
        .collect();

    // 6. Residual local PCA (RGB working bases; see `FitOptions::residual_layout`).
    let ropts = |c: usize| ResidualOptions {
        components: opts.working_components(),
        precision: opts.basis_precision,
        oversample: opts.pca_oversample,
        iters: opts.pca_iters,
        seed: opts.seed ^ ((c as u64 + 1) << 32),
    };
    let mut members = members;
    progress.stage("residual", members.len() as u64);
    let mut bases: Vec<ResidualBasis> = Vec::with_capacity(members.len());
    for (c, m) in members.iter().enumerate() {
        bases.push(residual::cluster_basis(btf, &tables[c], m, &texel_lobes, &ropts(c)));
        progress.advance(1);
    }
    // 7. Refinement: joint refits, and texels moved to the cluster that represents them best.
    let others = opts.reassign_candidates - 1;
    for _round in 0..opts.rounds {
        progress.stage("refinement", n_texels as u64);
        let terms: Vec<Option<JointTerms>> =
            tables.par_iter().zip(&bases).map(|(t, b)| JointTerms::new(t, b)).collect();
        // Candidate clusters of a texel: its own and the nearest others by feature centroid.
        let nc = members.len();
        let centroids: Vec<Vec<f32>> = members
            .iter()
            .map(|m| {
                let mut c = vec![0f64; fd];
                for &t in m {
                    for (a, &x) in c.iter_mut().zip(&features[t * fd..(t + 1) * fd]) {
                        *a += x as f64;
                    }
                }
                c.iter().map(|&x| (x / m.len().max(1) as f64) as f32).collect()
            })
            .collect();
        let moves: Vec<Option<(u8, TexelLobes)>> = (0..n_texels)
            .into_par_iter()
            .map_init(
                || (vec![0f32; vpt], vec![0f32; vpt], vec![0f32; vpt], vec![0f32; vpt]),
                |(b, a, e, scratch), t| {
                    let own = cluster_ids[t] as usize;
                    let f = &features[t * fd..(t + 1) * fd];
                    let mut near: Vec<(f32, usize)> = (0..nc)
                        .filter(|&c| others > 0 && c != own && !members[c].is_empty())
                        .map(|c| {
                            let d: f32 =
                                f.iter().zip(&centroids[c]).map(|(x, y)| (x - y) * (x - y)).sum();
                            (d, c)
                        })
                        .collect();
                    near.sort_by(|x, y| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1)));
                    btf.texel_abrdf(t, b);
                    let mut error_in = |c: usize, lobes: &[(u16, [f32; 3])]| {
                        tables[c].analytic(lobes, a);
                        for ((x, &bv), &av) in e.iter_mut().zip(b.iter()).zip(a.iter()) {
                            *x = bv - av;
                        }
                        let coef = bases[c].coefficients(e);
                        bases[c].error(b, a, &coef, scratch)
                    };
                    let mut best = (error_in(own, &texel_lobes[t]), None);
                    for c in std::iter::once(own).chain(near.iter().take(others).map(|x| x.1)) {
                        let jt = terms[c].as_ref().map(|jt| (&bases[c], jt));
                        let lobes =
                            fit_texel(&tables[c], jt, b, opts.max_lobes, opts.min_gain, max_weight);
                        let err = error_in(c, &lobes);
                        if err < best.0 {
                            best = (err, Some((c as u8, lobes)));
                        }
                    }
                    progress.advance(1);
                    best.1
                },
            )
            .collect();
        let mut changed = vec![false; nc];
        for (t, mv) in moves.into_iter().enumerate() {
            if let Some((c, lobes)) = mv {
                changed[cluster_ids[t] as usize] = true;
                changed[c as usize] = true;
                cluster_ids[t] = c;
                texel_lobes[t] = lobes;
            }
        }
        if !changed.iter().any(|&x| x) {
            break;
        }
        for m in members.iter_mut() {
            m.clear();
        }
        for (t, &c) in cluster_ids.iter().enumerate() {
            members[c as usize].push(t);
        }
        refit_bases(progress, &changed, &mut bases, |c| {
            residual::cluster_basis(btf, &tables[c], &members[c], &texel_lobes, &ropts(c))
        });
    }
    // 8. Sharp lobes aimed at every texel's own normals, against the texel less its residual
    // part; the moved lobes join their cluster's dictionary and the residual bases are refitted.
    if opts.sharp_lattice_deg > 0.0 {
        let sopts = SharpOptions {
            lattice_deg: opts.sharp_lattice_deg,
            reach_deg: opts.sharp_reach_deg,
            max_weight,
        };
        let halves = sharp::half_vectors(&grid);
        let flags: Vec<Vec<bool>> =
            tables.par_iter().map(|t| sharp::sharp_lobes(t, &halves)).collect();
        progress.stage("sharp", n_texels as u64);
        let aimed: Vec<Option<AimedLobes>> = (0..n_texels)
            .into_par_iter()
            .map_init(
                || (vec![0f32; vpt], vec![0f32; vpt], vec![0f32; vpt]),
                |(b, a, e), t| {
                    let c = cluster_ids[t] as usize;
                    let r = if flags[c].iter().any(|&x| x) {
                        btf.texel_abrdf(t, b);
                        tables[c].analytic(&texel_lobes[t], a);
                        for ((x, &bv), &av) in e.iter_mut().zip(b.iter()).zip(a.iter()) {
                            *x = bv - av;
                        }
                        let coef = bases[c].coefficients(e);
                        bases[c].reconstruct(&coef, a);
                        for (x, &rv) in b.iter_mut().zip(a.iter()) {
                            *x -= rv;
                        }
                        sharp::aim_texel(
                            &grid,
                            &halves,
                            &tables[c],
                            &flags[c],
                            b,
                            &texel_lobes[t],
                            opts.max_lobes,
                            opts.min_gain,
                            &sopts,
                        )
                    } else {
                        None
                    };
                    progress.advance(1);
                    r
                },
            )
            .collect();
        let step = sharp::lattice_step(&sopts);
        let nc = tables.len();
        // Per cluster, the moved lobes proposed by the most texels join the dictionary (at most
        // `sharp_max_lobes`, and within the index range); a texel whose proposal uses any other
        // keeps its lobes.
        let mut uses: Vec<std::collections::BTreeMap<AimedLobe, usize>> =
            vec![std::collections::BTreeMap::new(); nc];
        for (t, a) in aimed.iter().enumerate() {
            for (al, _) in a.iter().flatten().filter(|x| x.0.lattice.is_some()) {
                *uses[cluster_ids[t] as usize].entry(*al).or_default() += 1;
            }
        }
        let mut extra: Vec<Vec<Lobe>> = vec![Vec::new(); nc];
        let mut index: Vec<std::collections::BTreeMap<AimedLobe, u16>> =
            vec![std::collections::BTreeMap::new(); nc];
        for c in 0..nc {
            let mut ranked: Vec<(usize, AimedLobe)> =
                uses[c].iter().map(|(&al, &n)| (n, al)).collect();
            ranked.sort_by(|x, y| y.0.cmp(&x.0).then(x.1.cmp(&y.1)));
            let room = crate::model::MAX_DICTIONARY_LOBES - tables[c].len();
            for (_, al) in ranked.into_iter().take(opts.sharp_max_lobes.min(room)) {
                index[c].insert(al, (tables[c].len() + extra[c].len()) as u16);
                extra[c].push(al.lobe(&tables[c], step));
            }
        }
        let mut changed = vec![false; nc];
        for (t, a) in aimed.into_iter().enumerate() {
            let Some(a) = a else { continue };
            let c = cluster_ids[t] as usize;
            let lobes: Option<TexelLobes> = a
                .into_iter()
                .map(|(al, w)| match al.lattice {
                    None => Some((al.source, w)),
                    Some(_) => index[c].get(&al).map(|&j| (j, w)),
                })
                .collect();
            if let Some(lobes) = lobes {
                texel_lobes[t] = lobes;
                changed[c] = true;
            }
        }
        for c in 0..nc {
            if !extra[c].is_empty() {
                tables[c] = tables[c].extended(&grid, &extra[c]);
            }
        }
        // Scalar components are fitted anew for every cluster at stage 9.
        if opts.residual_layout == ResidualLayout::Rgb {
            refit_bases(progress, &changed, &mut bases, |c| {
                residual::cluster_basis(btf, &tables[c], &members[c], &texel_lobes, &ropts(c))
            });
        }
    }

    // Drop clusters left without texels.
    let keep: Vec<bool> = members.iter().map(|m| !m.is_empty()).collect();
    if keep.contains(&false) {
        let mut relabel = vec![0u8; keep.len()];
        let mut next = 0u8;
        for (c, &kc) in keep.iter().enumerate() {
            if kc {
                relabel[c] = next;
                next += 1;
            }
        }
        for c in cluster_ids.iter_mut() {
            *c = relabel[*c as usize];
        }
        tables = tables.into_iter().zip(&keep).filter(|x| *x.1).map(|x| x.0).collect();
        bases = bases.into_iter().zip(&keep).filter(|x| *x.1).map(|x| x.0).collect();
        members.retain(|m| !m.is_empty());
    }

    // 9. Lobe weights at the texel precision (clamped to its range: a lobe whose values over
    // the grid are tiny can take a weight beyond f16's 65504); coefficients and errors of
    // every texel against its cluster's (rounded) basis, the coefficients rounded too.
    let tp = opts.texel_precision;
    let clamp = |x: f32| tp.round(x.clamp(-tp.max(), tp.max()));
    for w in texel_lobes.iter_mut().flatten() {
        w.1 = w.1.map(clamp);
    }
    let k = opts.components;
    if opts.residual_layout == ResidualLayout::Scalar {
        // The stored scalar components, fitted to the residual the final (rounded) lobes leave.
        progress.stage("scalar residual", members.len() as u64);
        let sopts = |c: usize| ResidualOptions { components: k, ..ropts(c) };
        bases = members
            .iter()
            .enumerate()
            .map(|(c, m)| {
                let b = residual::scalar_cluster_basis(btf, &tables[c], m, &texel_lobes, &sopts(c));
                progress.advance(1);
                b
            })
            .collect();
    }
    let per_texel = opts.residual_layout.coefficients_per_texel(k);
    progress.stage("coefficients", n_texels as u64);
    let results: Vec<(Vec<f32>, f64, f64, f32)> = (0..n_texels)
        .into_par_iter()
        .map_init(
            || (vec![0f32; vpt], vec![0f32; vpt], vec![0f32; vpt], vec![0f32; vpt]),
            |(b, a, e, scratch), t| {
                let c = cluster_ids[t] as usize;
                btf.texel_abrdf(t, b);
                tables[c].analytic(&texel_lobes[t], a);
                for ((x, &bv), &av) in e.iter_mut().zip(b.iter()).zip(a.iter()) {
                    *x = bv - av;
                }
                let ea = linalg::dot_f32(e, e);
                let cmax = tp.coefficient_max();
                let mut coef: Vec<f32> =
                    bases[c].coefficients(e).iter().map(|&x| x.clamp(-cmax, cmax)).collect();
                tp.round_coefficients(&mut coef);
                let ef = bases[c].error(b, a, &coef, scratch);
                let bmax = b.iter().fold(0f32, |a, &x| a.max(x));
                progress.advance(1);
                (coef, ea, ef, bmax)
            },
        )
        .collect();
    let mut coefficients = vec![0f32; n_texels * per_texel];
    let mut err_analytic = vec![0f64; n_texels];
    let mut err_full = vec![0f64; n_texels];
    let mut source_max = 0f32;
    for (t, (coef, ea, ef, bmax)) in results.into_iter().enumerate() {
        source_max = source_max.max(bmax);
        coefficients[t * per_texel..(t + 1) * per_texel].copy_from_slice(&coef);
        err_analytic[t] = ea;
        err_full[t] = ef;
    }
    let clusters: Vec<SpmmCluster> = tables
        .into_iter()
        .zip(bases)
        .map(|(table, basis)| SpmmCluster {
            lobes: table.lobes,
            mean: basis.mean,
            components: basis.comps,
        })
        .collect();

    let n_values = (n_texels * vpt) as f64;
    let total_lobes: usize = texel_lobes.iter().map(|l| l.len()).sum();
    let stats = FitStats {
        texels: n_texels as u64,
        clusters: clusters.len() as u32,
        dictionary_lobes: clusters.iter().map(|c| c.lobes.len() as u64).sum(),
        mean_lobes: total_lobes as f64 / n_texels as f64,
        rmse_analytic: (err_analytic.iter().sum::<f64>() / n_values).sqrt(),
        rmse: (err_full.iter().sum::<f64>() / n_values).sqrt(),
        source_max: source_max as f64,
    };
    let meta = SpmmMeta {
        material: btf.meta.material.clone(),
        tile_mm: btf.meta.tile_mm,
        source: btf.meta.source.clone(),
        source_bytes: btf.data_bytes(),
        source_crc32: data_crc(btf),
        fit_params: serde_json::to_value(opts).map_err(|e| SpmmError::invalid(e.to_string()))?,
        fit_stats: Some(stats),
    };
    let mut lobe_counts = Vec::with_capacity(n_texels);
    let mut lobe_indices = Vec::with_capacity(total_lobes);
    let mut lobe_weights = Vec::with_capacity(total_lobes);
    for l in &texel_lobes {
        lobe_counts.push(l.len() as u8);
        for &(j, w) in l {
            lobe_indices.push(j);
            lobe_weights.push(w);
        }
    }
    Spmm::from_parts(SpmmParts {
        width: btf.width(),
        height: btf.height(),
        views: btf.views().clone(),
        lights: btf.lights().clone(),
        components: k,
        basis_precision: opts.basis_precision,
        texel_precision: opts.texel_precision,
        residual_layout: opts.residual_layout,
        clusters,
        cluster_ids,
        lobe_counts,
        lobe_indices,
        lobe_weights,
        coefficients,
        meta,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::test_models::small_sampling;
    use glam::Vec3;
    use rand_pcg::Pcg64Mcg;
    use velvet_brdf::LobeModel;
    use velvet_btf::generate::{AnalyticParams, GenerateOptions, MaterialKind, generate};
    use velvet_btf::{BtfMeta, Sampling, Storage};

    /// Squared errors of `spmm` against `btf` over every texel and captured value, with the
    /// residual setting `residual`; returns the RMSE.
    fn rmse(spmm: &Spmm, btf: &Btf, residual: Option<usize>) -> f64 {
        let vpt = btf.values_per_texel();
        let (mut a, mut b) = (vec![0f32; vpt], vec![0f32; vpt]);
        let mut sum = 0.0;
        for t in 0..btf.texel_count() {
            spmm.eval_texel_captured(t, residual, &mut a);
            btf.texel_abrdf(t, &mut b);
            sum += a.iter().zip(&b).map(|(x, y)| (*x as f64 - *y as f64).powi(2)).sum::<f64>();
        }
        (sum / (btf.texel_count() * vpt) as f64).sqrt()
    }

    fn psnr(rmse: f64) -> f64 {
        FitStats::psnr(rmse, 1.0)
    }

    #[test]
    fn single_analytic_lobes_are_recovered() {
        let cases: [(LobeModel, [f32; 3], f32, f32); 7] = [
            (LobeModel::Lambertian, [0.0; 3], 0.30, 1.0),
            (LobeModel::OrenNayar, [0.5, 0.0, 0.0], 0.20, 2.0),
            (LobeModel::BlinnPhong, [40.0, 0.0, 0.0], 0.25, 0.7),
            (LobeModel::Ward, [0.15, 0.3, 0.0], 0.20, 4.0),
            (LobeModel::CookTorrance, [0.25, 0.3, 0.0], 0.30, 5.0),
            (LobeModel::Lafortune, [-0.9, 0.8, 15.0], 0.15, 3.0),
            (LobeModel::AshikhminShirley, [80.0, 30.0, 0.1], 0.20, 1.5),
        ];
        let opts = FitOptions { clusters: 1, representatives: 1, ..FitOptions::default() };
        for (model, params, theta, phi) in cases {
            let gopts = GenerateOptions {
                size: 2,
                spp: 1,
                storage: Storage::F32,
                analytic: AnalyticParams {
                    model,
                    params,
                    color: [0.7, 0.5, 0.3],
                    tilt_theta: theta,
                    tilt_phi: phi,
                },
                ..GenerateOptions::default()
            };
            let btf = generate(MaterialKind::Analytic, &gopts, &|_, _| {}).unwrap();
            let spmm = fit(&btf, &opts, &NoProgress).unwrap();
            let truth = velvet_brdf::dir_from_theta_phi(theta, phi);
            for t in 0..spmm.texel_count() {
                // The strongest lobe (by weight x peak of its column) is the true one.
                let (lobe, _) = spmm
                    .lobes_of(t)
                    .max_by(|a, b| (a.1[1] * col_norm(&a.0)).total_cmp(&(b.1[1] * col_norm(&b.0))))
                    .expect("at least one lobe");
                let angle = lobe.frame.z.dot(truth).clamp(-1.0, 1.0).acos().to_degrees();
                assert_eq!(lobe.model, model, "texel {t}: {lobe:?}");
                assert!(angle < 2.0, "{model}: normal off by {angle} degrees");
            }
            let p = psnr(rmse(&spmm, &btf, None));
            assert!(p >= 50.0, "{model}: PSNR {p:.1} dB without residual");
        }
    }

    #[test]
    fn glossy_tile_is_no_worse_than_the_table_between_samples() {
        // The glazed floor tile's highlight (GGX alpha 0.05) is far narrower than UBO2003's
        // 15-degree spacing. Fitted lobes keep to the width bound, and at fresh directions the
        // SPMM is no worse than interpolating the raw table (without the bound, lobes as
        // narrow as the glaze peak unseen between samples: -36 dB against the table's 9.5 dB
        // at 64 x 64).
        let gopts = GenerateOptions { size: 16, spp: 4, ..GenerateOptions::default() };
        let btf = generate(MaterialKind::FloorTile, &gopts, &|_, _| {}).unwrap();
        let opts = FitOptions { clusters: 4, ..FitOptions::default() };
        let spmm = fit(&btf, &opts, &NoProgress).unwrap();
        let bounds =
            candidates::LobeBounds::for_samplings(btf.views(), btf.lights(), opts.min_lobe_width);
        for t in 0..spmm.texel_count() {
            for (lobe, _) in spmm.lobes_of(t) {
                for &(i, axis, _) in lobe.model.width_params() {
                    let (lo, hi) = bounds.range(lobe.model, i);
                    assert!((lo..=hi).contains(&lobe.params[i]), "texel {t}: {lobe:?}");
                    // As wide as the bound at the reference parameters.
                    let mut p = lobe.model.width_reference_params();
                    p[i] = lobe.params[i];
                    let w = lobe.model.half_width(&p, axis);
                    assert!(w >= bounds.min_half_width - 1e-5, "texel {t}: {lobe:?}: {w} rad");
                }
            }
        }
        let g = crate::quality::measure::rebuild_generator(&btf).unwrap();
        let truth = |t: usize, wi: Vec3, wo: Vec3| g.evaluate(t, wi, wo);
        let interp = velvet_btf::interp::BtfInterpolator::new(
            btf.views(),
            btf.lights(),
            Default::default(),
            Default::default(),
        )
        .unwrap();
        let h = crate::quality::measure::held_out_errors(
            &btf,
            &spmm,
            &interp,
            &truth,
            2048,
            3,
            &NoProgress,
        )
        .unwrap();
        let spmm_rmse = h.spmm.last().unwrap().rmse;
        assert!(
            spmm_rmse <= h.table.rmse,
            "held-out RMSE {spmm_rmse} against the table's {}",
            h.table.rmse
        );
    }

    fn col_norm(lobe: &Lobe) -> f32 {
        let s = Sampling::ubo2003();
        let mut n = 0.0;
        for v in s.directions() {
            for l in s.directions() {
                n += lobe.eval(*l, *v).powi(2);
            }
        }
        n.sqrt()
    }

    /// A BTF made from known lobes in two groups of texels, plus seeded Gaussian-like noise.
    fn known_lobe_btf(noise: f32) -> Btf {
        let s = Sampling::ubo2003();
        let group_a = [
            Lobe::with_tilt(LobeModel::Lambertian, [0.0; 3], 0.0, 0.0),
            Lobe::with_tilt(LobeModel::BlinnPhong, [30.0, 0.0, 0.0], 0.15, 1.0),
        ];
        let group_b = [
            Lobe::with_tilt(LobeModel::OrenNayar, [0.4, 0.0, 0.0], 0.1, 3.0),
            Lobe::with_tilt(LobeModel::Ward, [0.2, 0.2, 0.0], 0.25, 4.5),
        ];
        let mut btf =
            Btf::zeros(8, 8, s.clone(), s.clone(), Storage::F32, BtfMeta::default()).unwrap();
        let dirs = s.directions().to_vec();
        btf.par_fill_texels(|t, out| {
            let (x, y) = (t % 8, t / 8);
            let lobes = if x < 4 { &group_a } else { &group_b };
            let f = (x + 8 * y) as f32 / 64.0;
            let w = [[0.5 + 0.2 * f, 0.4, 0.3 - 0.1 * f], [0.2 + 0.1 * f, 0.2, 0.25]];
            let mut rng = Pcg64Mcg::seed_from_u64(t as u64);
            for (v, wo) in dirs.iter().enumerate() {
                for (l, wi) in dirs.iter().enumerate() {
                    for ch in 0..3 {
                        let mut b = 0.0;
                        for (lobe, w) in lobes.iter().zip(&w) {
                            b += w[ch] * lobe.eval(*wi, *wo);
                        }
                        // Sum of uniforms: zero mean, standard deviation `noise`.
                        let u: f32 = (0..3).map(|_| rng.random_range(-1.0f32..1.0)).sum();
                        out[(v * dirs.len() + l) * 3 + ch] = b + noise * u;
                    }
                }
            }
        });
        btf
    }

    #[test]
    fn known_lobes_are_fitted_to_the_noise_level() {
        let sigma = 0.002;
        let btf = known_lobe_btf(sigma);
        let opts = FitOptions { clusters: 2, representatives: 2, ..FitOptions::default() };
        let spmm = fit(&btf, &opts, &NoProgress).unwrap();
        let stats = spmm.meta().fit_stats.clone().unwrap();
        let ra = rmse(&spmm, &btf, None);
        let rf = rmse(&spmm, &btf, Some(opts.components));
        assert!((ra - stats.rmse_analytic).abs() < 1e-6 && (rf - stats.rmse).abs() < 1e-6);
        assert!(ra < 1.3 * sigma as f64, "analytic RMSE {ra} for noise {sigma}");
        assert!(rf <= ra && rf > 0.8 * sigma as f64, "RMSE {rf} below the noise {sigma}");
        // The two groups of texels are told apart.
        for t in 0..64 {
            let same = (0..64).filter(|&u| (u % 8 < 4) == (t % 8 < 4));
            for u in same {
                assert_eq!(spmm.cluster_of(t), spmm.cluster_of(u));
            }
        }
        assert_eq!(spmm.n_clusters(), 2);
    }

    #[test]
    fn residual_error_falls_with_components_and_vanishes_with_all() {
        // 16 texels: 16 RGB components span the centred texels, 48 scalar ones their 48
        // channel rows.
        residual_error_falls_in(ResidualLayout::Rgb, 16);
        residual_error_falls_in(ResidualLayout::Scalar, 48);
    }

    fn residual_error_falls_in(layout: ResidualLayout, all: usize) {
        let (views, lights) = (small_sampling(9, 0.2), small_sampling(7, 0.7));
        let mut btf =
            Btf::zeros(4, 4, views.clone(), lights.clone(), Storage::F32, BtfMeta::default())
                .unwrap();
        let lobe = Lobe::with_tilt(LobeModel::Lambertian, [0.0; 3], 0.1, 0.5);
        btf.par_fill_texels(|t, out| {
            let mut rng = Pcg64Mcg::seed_from_u64(100 + t as u64);
            for (v, wo) in views.directions().iter().enumerate() {
                for (l, wi) in lights.directions().iter().enumerate() {
                    for ch in 0..3 {
                        let i = (v * lights.len() + l) * 3 + ch;
                        out[i] = 0.3 * lobe.eval(*wi, *wo)
                            + 0.05 * rng.random_range(0.0f32..1.0)
                            + 0.02 * (wo.x * wi.y * t as f32).sin();
                    }
                }
            }
        });
        let opts = FitOptions {
            clusters: 1,
            representatives: 1,
            components: all,
            basis_precision: BasisPrecision::F32,
            texel_precision: TexelPrecision::F32,
            residual_layout: layout,
            ..FitOptions::default()
        };
        let spmm = fit(&btf, &opts, &NoProgress).unwrap();
        assert_eq!(spmm.residual_layout(), layout);
        assert_eq!(spmm.coefficients_per_texel(), layout.coefficients_per_texel(all));
        let errors: Vec<f64> = (0..=all).map(|k| rmse(&spmm, &btf, Some(k))).collect();
        let analytic = rmse(&spmm, &btf, None);
        assert!(errors[0] <= analytic + 1e-9, "mean alone {} vs analytic {analytic}", errors[0]);
        for w in errors.windows(2) {
            assert!(w[1] <= w[0] + 1e-9, "{layout:?}: {errors:?}");
        }
        assert!(errors[all] < 1e-5, "{layout:?}, all components: {}", errors[all]);
        assert!(errors[4] < errors[0] * 0.9, "{layout:?}: {errors:?}");
        // The statistics are those of the model as stored.
        let stats = spmm.meta().fit_stats.clone().unwrap();
        assert!((stats.rmse - errors[all]).abs() <= 1e-6 * (1.0 + errors[all]), "{stats:?}");
    }

    #[test]
    fn fitting_is_deterministic_and_thread_independent() {
        let (views, lights) = (small_sampling(12, 0.1), small_sampling(10, 0.4));
        let mut btf =
            Btf::zeros(6, 5, views.clone(), lights.clone(), Storage::F16, BtfMeta::default())
                .unwrap();
        let lobes = [
            Lobe::with_tilt(LobeModel::CookTorrance, [0.3, 0.1, 0.0], 0.2, 1.0),
            Lobe::with_tilt(LobeModel::Lambertian, [0.0; 3], 0.1, 2.0),
        ];
        btf.par_fill_texels(|t, out| {
            for (v, wo) in views.directions().iter().enumerate() {
                for (l, wi) in lights.directions().iter().enumerate() {
                    let p = (t as f32 * 0.05 + 0.2) * lobes[0].eval(*wi, *wo)
                        + 0.3 * lobes[1].eval(*wi, *wo);
                    let i = (v * lights.len() + l) * 3;
                    out[i..i + 3].copy_from_slice(&[p, 0.8 * p, 0.5 * p]);
                }
            }
        });
        let opts = FitOptions { clusters: 3, representatives: 2, ..FitOptions::default() };
        let a = crate::format::to_bytes(&fit(&btf, &opts, &NoProgress).unwrap()).unwrap();
        let b = crate::format::to_bytes(&fit(&btf, &opts, &NoProgress).unwrap()).unwrap();
        assert_eq!(a, b);
        let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
        let c = pool
            .install(|| crate::format::to_bytes(&fit(&btf, &opts, &NoProgress).unwrap()).unwrap());
        assert_eq!(a, c);
        let other = FitOptions { seed: 99, ..opts.clone() };
        let d = crate::format::to_bytes(&fit(&btf, &other, &NoProgress).unwrap()).unwrap();
        assert_ne!(a, d);
    }

    #[test]
    fn spread_pairs_cover_the_lights_of_a_regular_grid() {
        assert_eq!(spread_pairs(100, 200), (0..100).collect::<Vec<_>>());
        let p = spread_pairs(81 * 81, 729);
        assert_eq!(p.len(), 729);
        for (i, &x) in p.iter().enumerate() {
            assert!((9 * i..9 * (i + 1)).contains(&x), "pair {i}: {x}");
        }
        // A stride of 9 would see lights 0, 9, ..., 72 only.
        let mut lights: Vec<usize> = p.iter().map(|x| x % 81).collect();
        lights.sort_unstable();
        lights.dedup();
        assert!(lights.len() >= 72, "{} distinct lights", lights.len());
    }

    #[test]
    fn snorm8_bases_and_f16_texel_data_are_fitted_as_stored() {
        for layout in [ResidualLayout::Rgb, ResidualLayout::Scalar] {
            snorm8_bases_and_f16_texel_data_are_fitted_as_stored_in(layout);
        }
    }

    fn snorm8_bases_and_f16_texel_data_are_fitted_as_stored_in(layout: ResidualLayout) {
        let btf = known_lobe_btf(0.01);
        let base = FitOptions {
            clusters: 2,
            representatives: 1,
            components: 3,
            basis_precision: BasisPrecision::F16,
            texel_precision: TexelPrecision::F32,
            residual_layout: layout,
            ..Default::default()
        };
        let a = fit(&btf, &base, &NoProgress).unwrap();
        for (precision, name) in
            [(BasisPrecision::Snorm8, "Snorm8"), (BasisPrecision::Snorm8Sq, "Snorm8Sq")]
        {
            let small = FitOptions {
                basis_precision: precision,
                texel_precision: TexelPrecision::F16,
                ..base.clone()
            };
            let b = fit(&btf, &small, &NoProgress).unwrap();
            assert_eq!(
                (b.basis_precision(), b.texel_precision()),
                (precision, TexelPrecision::F16)
            );
            assert_eq!(b.meta().fit_params["texel_precision"], "F16");
            assert_eq!(b.meta().fit_params["basis_precision"], name);
            eightbit_fit_is_as_stored(&btf, &a, &b, small.components);
        }
    }

    /// `b`, fitted with an 8-bit basis and f16 texel data, is consistent with its statistics
    /// and its quantised basis, and costs little against `a` (f16 basis, f32 texel data).
    fn eightbit_fit_is_as_stored(btf: &Btf, a: &Spmm, b: &Spmm, components: usize) {
        // The statistics are those of the stored model.
        let stats = b.meta().fit_stats.clone().unwrap();
        let k = Some(components);
        let (ra, rf) = (rmse(b, btf, None), rmse(b, btf, k));
        assert!((ra - stats.rmse_analytic).abs() < 1e-6 && (rf - stats.rmse).abs() < 1e-6);
        // Each texel's coefficients solve its least-squares problem against the stored
        // (quantised) basis, up to their f16 rounding: one problem per texel for RGB
        // components, one per texel and channel for scalar ones.
        let vpt = btf.values_per_texel();
        let scalar = b.residual_layout() == ResidualLayout::Scalar;
        let (mut bv, mut av) = (vec![0f32; vpt], vec![0f32; vpt]);
        for t in 0..b.texel_count() {
            let c = b.cluster_of(t);
            btf.texel_abrdf(t, &mut bv);
            b.eval_texel_captured(t, None, &mut av);
            let e: Vec<f64> = (0..vpt)
                .map(|i| bv[i] as f64 - av[i] as f64 - b.cluster_mean(c)[i] as f64)
                .collect();
            let kk = b.components();
            for ch in 0..if scalar { 3 } else { 1 } {
                // The problem's rows: all values (RGB), or channel ch's (scalar).
                let rows: Vec<(usize, usize)> = if scalar {
                    (0..vpt / 3).map(|p| (p, 3 * p + ch)).collect()
                } else {
                    (0..vpt).map(|i| (i, i)).collect()
                };
                let mut g = vec![0f64; kk * kk];
                let mut rhs = vec![0f64; kk];
                for p in 0..kk {
                    let up = b.cluster_component(c, p);
                    rhs[p] = rows.iter().map(|&(u, i)| up[u] as f64 * e[i]).sum();
                    for q in 0..kk {
                        let uq = b.cluster_component(c, q);
                        g[p * kk + q] =
                            rows.iter().map(|&(u, _)| up[u] as f64 * uq[u] as f64).sum();
                    }
                }
                assert!(linalg::cholesky_solve(&mut g, kk, &mut rhs));
                for (q, &y) in rhs.iter().enumerate() {
                    let x = b.coefficients(t)[if scalar { 3 * q + ch } else { q }];
                    assert!(
                        (x as f64 - y).abs() <= 2e-3 * y.abs() + 1e-4,
                        "texel {t} coefficient {q} channel {ch}: stored {x}, least squares {y}"
                    );
                }
            }
        }
        // A quarter of the basis bytes and half the texel bytes cost little.
        let r16 = rmse(a, btf, k);
        let p = b.basis_precision().name();
        assert!(rf <= 1.1 * r16, "{p} + f16 RMSE {rf} against {r16}");
        assert!(b.payload_bytes() < a.payload_bytes());
        eprintln!("RMSE f16 basis {r16:e}, {p} basis + f16 texel data {rf:e}");
    }

    #[test]
    fn f16_texel_data_stays_within_its_range() {
        // A Lambertian texel 10^5 times too bright needs a weight beyond f16's 65504: the
        // texel fit passes that lobe over, and the coefficients are clamped.
        let (views, lights) = (small_sampling(9, 0.2), small_sampling(7, 0.7));
        let mut btf =
            Btf::zeros(2, 2, views.clone(), lights.clone(), Storage::F32, BtfMeta::default())
                .unwrap();
        let lobe = Lobe::with_tilt(LobeModel::Lambertian, [0.0; 3], 0.0, 0.0);
        btf.par_fill_texels(|t, out| {
            for (v, wo) in views.directions().iter().enumerate() {
                for (l, wi) in lights.directions().iter().enumerate() {
                    let i = (v * lights.len() + l) * 3;
                    let x = (1.0 + t as f32) * 1e5 * lobe.eval(*wi, *wo);
                    out[i..i + 3].copy_from_slice(&[x, 0.5 * x, 0.2 * x]);
                }
            }
        });
        let opts = FitOptions {
            clusters: 1,
            representatives: 1,
            components: 2,
            texel_precision: TexelPrecision::F16,
            ..FitOptions::default()
        };
        let spmm = fit(&btf, &opts, &NoProgress).unwrap();
        let max = half::f16::MAX.to_f32();
        assert!(spmm.lobe_weights().iter().flatten().all(|&x| (0.0..=max).contains(&x)));
        assert!(spmm.all_coefficients().iter().all(|x| x.abs() <= max));
        assert!(spmm.all_coefficients().iter().any(|x| x.abs() == max), "clamped");
        spmm.validate().unwrap();
    }

    #[test]
    fn refinement_rounds_do_not_raise_the_error() {
        let btf = known_lobe_btf(0.01);
        let base =
            FitOptions { clusters: 3, representatives: 1, rounds: 0, ..FitOptions::default() };
        let k = Some(base.components);
        let r0 = rmse(&fit(&btf, &base, &NoProgress).unwrap(), &btf, k);
        for (rounds, candidates) in [(1, 1), (2, 3)] {
            let o = FitOptions { rounds, reassign_candidates: candidates, ..base.clone() };
            let r = rmse(&fit(&btf, &o, &NoProgress).unwrap(), &btf, k);
            assert!(r <= r0 * (1.0 + 1e-4), "{rounds} rounds x {candidates}: {r} vs {r0}");
        }
    }

    #[test]
    fn sharp_lobes_are_aimed_at_each_texels_normal() {
        // Every texel: a glossy coat (Cook-Torrance, m = 0.05) whose normal leans by its own
        // 0.5 to 3 degrees, over a Lambertian base; more texels than one residual component
        // can follow. (How near the aimed normals come is tested in `sharp`.)
        let s = Sampling::ubo2003();
        let mut btf =
            Btf::zeros(6, 6, s.clone(), s.clone(), Storage::F32, BtfMeta::default()).unwrap();
        let dirs = s.directions().to_vec();
        let normal = |t: usize| {
            let theta = (0.5 + 2.5 * t as f32 / 35.0).to_radians();
            velvet_brdf::dir_from_theta_phi(theta, 0.4 * t as f32)
        };
        let base = Lobe::with_tilt(LobeModel::Lambertian, [0.0; 3], 0.0, 0.0);
        btf.par_fill_texels(|t, out| {
            let coat = Lobe {
                model: LobeModel::CookTorrance,
                params: [0.05, 0.05, 0.0],
                frame: velvet_brdf::Frame::from_normal(normal(t)),
            };
            for (v, wo) in dirs.iter().enumerate() {
                for (l, wi) in dirs.iter().enumerate() {
                    let (c, d) = (coat.eval(*wi, *wo), base.eval(*wi, *wo));
                    let i = (v * dirs.len() + l) * 3;
                    out[i..i + 3].copy_from_slice(&[c + 0.3 * d, c + 0.2 * d, c + 0.1 * d]);
                }
            }
        });
        let on =
            FitOptions { clusters: 1, representatives: 1, components: 1, ..FitOptions::default() };
        let off = FitOptions { sharp_lattice_deg: 0.0, ..on.clone() };
        let (a, b) = (fit(&btf, &on, &NoProgress).unwrap(), fit(&btf, &off, &NoProgress).unwrap());
        let (ra, rb) = (rmse(&a, &btf, Some(on.components)), rmse(&b, &btf, Some(on.components)));
        assert!(ra < 0.5 * rb, "RMSE with aiming {ra}, without {rb}");
        assert!(a.dictionary().len() > b.dictionary().len());
        // Each texel's strongest lobe is its coat.
        for t in 0..36 {
            let (lobe, _) = a
                .lobes_of(t)
                .max_by(|x, y| (x.1[2] * col_norm(&x.0)).total_cmp(&(y.1[2] * col_norm(&y.0))))
                .expect("at least one lobe");
            assert_eq!(lobe.model, LobeModel::CookTorrance, "texel {t}");
        }
    }

    #[test]
    fn options_are_validated() {
        let btf = Btf::zeros(
            2,
            2,
            small_sampling(3, 0.0),
            small_sampling(3, 0.0),
            Storage::F32,
            BtfMeta::default(),
        )
        .unwrap();
        for bad in [
            FitOptions { clusters: 0, ..FitOptions::default() },
            FitOptions { clusters: 300, ..FitOptions::default() },
            FitOptions { max_lobes: 0, ..FitOptions::default() },
            FitOptions { blasso_step: 0.0, ..FitOptions::default() },
            FitOptions { tilt_step_deg: 40.0, ..FitOptions::default() },
            FitOptions { components: 5000, ..FitOptions::default() },
            FitOptions { reassign_candidates: 0, ..FitOptions::default() },
        ] {
            assert!(fit(&btf, &bad, &NoProgress).is_err());
        }
        // An all-black BTF fits to a model of zero lobes.
        let spmm = fit(&btf, &FitOptions::default(), &NoProgress).unwrap();
        assert_eq!(spmm.lobe_indices().len(), 0);
        let mut out = vec![1f32; spmm.values_per_texel()];
        spmm.eval_texel_captured(0, Some(4), &mut out);
        assert!(out.iter().all(|&x| x == 0.0));
        let _ = Vec3::Z;
    }
}
