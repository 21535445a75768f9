//! The SPMM model and its CPU evaluation.
//!
//! For texel x, light (incident) direction `wi` and view (outgoing) direction `wo`, both unit
//! vectors in the texel's tangent frame (z = normal, x = +u, y = +v, pointing away from the
//! surface), the model gives linear RGB "reflectance times cosine" (the quantity a BTF stores):
//!
//! ```text
//! B_x(wi, wo) = sum_j alpha_j p_j(wi, wo) + eps_x(wi, wo)
//! p_j(wi, wo) = f_j(k_j, R_j wi, R_j wo) * max(0, n_j . wi)           (Wu et al. 2011)
//! eps_x(v, l) = mean_c(v, l) + sum_{k < K} a_{x,k} u_{c,k}(v, l)       (local PCA, Mueller 2003)
//! ```
//!
//! with `alpha_j` a non-negative RGB weight per lobe, `p_j` a rotated analytic lobe from
//! [`velvet_brdf::Lobe`], and the residual `eps` stored per cluster `c` as an RGB mean and `K`
//! component vectors over the captured (view, light) grid in one of two layouts
//! ([`ResidualLayout`]): RGB components with one coefficient `a_{x,k}` per texel and component
//! ([`ResidualLayout::Rgb`]), or scalar components shared by the three channels with one
//! coefficient per texel, component and channel, `eps_x(v, l)[ch] = mean_c(v, l)[ch] + sum_k
//! a_{x,k,ch} u_{c,k}(v, l)` ([`ResidualLayout::Scalar`]: a component costs a third of the
//! basis bytes). Between captured directions the residual is interpolated with the 9 (view,
//! light) taps of a [`BtfInterpolator`].
//!
//! # Layout
//!
//! Flat arrays with prefix-sum offsets, as the GPU buffers are laid out:
//!
//! * per texel `t` (`t = y * width + x`): `cluster_ids[t]` (u8), lobes
//!   `lobe_offsets[t] .. lobe_offsets[t + 1]` of `lobe_indices` (u16, into the cluster's
//!   dictionary) and `lobe_weights` (RGB f32), coefficients `coefficients[t * C .. (t + 1) * C]`
//!   with `C = K` (RGB layout) or `C = 3 K` (scalar layout, coefficient `3 k + channel`);
//! * per cluster `c`: dictionary lobes `dictionary_offsets[c] .. dictionary_offsets[c + 1]` of
//!   `dictionary`, and the residual basis at `c * (V + K * U)`: the mean, `V = views x lights x
//!   3` values indexed `(view * n_lights + light) * 3 + channel` (the BTF's own texel layout),
//!   then the `K` components of `U` values each: `U = V` (RGB layout) or `U = views x lights`
//!   values indexed `view * n_lights + light` (scalar layout).
//!
//! # Evaluation order (the specification the GPU kernel is tested against)
//!
//! All arithmetic is f32, in this order:
//!
//! 1. `analytic[ch] = 0`, then for each of the texel's lobes in stored order
//!    `p = lobe.eval(wi, wo)` and `analytic[ch] = analytic[ch] + weight[ch] * p` (ch = R, G, B).
//! 2. With a residual of `k` components (`k` clamped to `K`), at a captured pair (v, l):
//!    `r[ch] = mean[i + ch]`, then for `k' = 0..k`: `r[ch] = r[ch] + a[k'] * u_{k'}[i + ch]`
//!    (RGB layout) or `r[ch] = r[ch] + a[3 k' + ch] * u_{k'}[p]` (scalar layout), with
//!    `p = v * n_lights + l` and `i = 3 p`.
//! 3. At a captured pair the result is `analytic[ch] + r[ch]`. At arbitrary directions the 9 taps
//!    `(v_t, l_t, w_t)` of [`BtfInterpolator::taps`]`(wi, wo)` are combined in tap order:
//!    `s[ch] = 0`, `s[ch] = s[ch] + w_t * r_t[ch]`, and the result is `analytic[ch] + s[ch]`.
//!
//! [`Spmm::eval`] returns 0 when `wi` or `wo` lies below the texel's horizon (z <= 0): a BTF is
//! only defined over the upper hemisphere.

use std::sync::OnceLock;

use glam::Vec3;
use half::f16;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use velvet_brdf::{Lobe, LobeModel};
use velvet_btf::Sampling;
use velvet_btf::interp::BtfInterpolator;

use crate::error::{Result, SpmmError};
use crate::snorm8::Curve;

/// Most clusters a model may have (cluster ids are one byte).
pub const MAX_CLUSTERS: usize = 256;
/// Most lobes one cluster's dictionary may hold (lobe indices are u16).
pub const MAX_DICTIONARY_LOBES: usize = 65_535;
/// Most lobes one texel may use (lobe counts are one byte).
pub const MAX_TEXEL_LOBES: usize = 255;
/// Most residual components a model may store.
pub const MAX_COMPONENTS: usize = 1024;
/// Most texels a model may have (2^28, a 16384 x 16384 tile).
pub const MAX_TEXELS: u64 = 1 << 28;

/// How the residual bases (means and components) are stored.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum BasisPrecision {
    /// IEEE binary32.
    F32,
    /// IEEE binary16: half the bytes; the values held in memory are exactly representable in
    /// f16 (rounded to nearest even when the model is built), so a file round trip is exact.
    #[default]
    F16,
    /// One signed byte per value and one f32 scale per basis vector ([`crate::snorm8`]): a
    /// quarter of the f32 bytes. The values held in memory are the decoded ones
    /// (`scale * (code / 127)`, rounded when the model is built), so a file round trip is
    /// exact and the CPU evaluation is of what the file stores. The linear curve
    /// ([`crate::snorm8::Curve::Linear`]).
    Snorm8,
    /// As [`BasisPrecision::Snorm8`] on the square curve ([`crate::snorm8::Curve::Square`]:
    /// `scale * u |u|`, `u = code / 127`), finer near zero, where most of a residual vector's
    /// values lie.
    Snorm8Sq,
}

impl BasisPrecision {
    /// Bytes per stored value (snorm8 vectors also store a scale: [`BasisPrecision::scale_bytes`]).
    pub fn bytes(self) -> usize {
        match self {
            BasisPrecision::F32 => 4,
            BasisPrecision::F16 => 2,
            BasisPrecision::Snorm8 | BasisPrecision::Snorm8Sq => 1,
        }
    }

    /// Bytes stored per basis vector besides its values: 4 for an 8-bit vector's f32 scale.
    pub fn scale_bytes(self) -> usize {
        match self {
            BasisPrecision::Snorm8 | BasisPrecision::Snorm8Sq => 4,
            BasisPrecision::F32 | BasisPrecision::F16 => 0,
        }
    }

    /// Lower-case name (`f32`, `f16`, `snorm8`, `snorm8sq`).
    pub fn name(self) -> &'static str {
        match self {
            BasisPrecision::F32 => "f32",
            BasisPrecision::F16 => "f16",
            BasisPrecision::Snorm8 => "snorm8",
            BasisPrecision::Snorm8Sq => "snorm8sq",
        }
    }

    /// The 8-bit curve of an snorm8 precision (`None` for f32 and f16).
    pub fn curve(self) -> Option<Curve> {
        match self {
            BasisPrecision::Snorm8 => Some(Curve::Linear),
            BasisPrecision::Snorm8Sq => Some(Curve::Square),
            BasisPrecision::F32 | BasisPrecision::F16 => None,
        }
    }

    /// Round one basis vector (all values finite) in place to what this precision stores:
    /// identity for f32, each value to the nearest f16, or the vector's 8-bit quantisation
    /// decoded ([`crate::snorm8::round_vector`]).
    pub fn round_vector(self, v: &mut [f32]) {
        match (self, self.curve()) {
            (_, Some(curve)) => crate::snorm8::round_vector(v, curve),
            (BasisPrecision::F16, None) => {
                v.iter_mut().for_each(|x| *x = f16::from_f32(*x).to_f32())
            }
            (_, None) => {}
        }
    }

    /// Whether the basis vector `v` holds exactly what this precision stores (what
    /// [`BasisPrecision::round_vector`] leaves unchanged).
    pub fn represents(self, v: &[f32]) -> bool {
        match (self, self.curve()) {
            (_, Some(curve)) => crate::snorm8::represents(v, curve),
            (BasisPrecision::F16, None) => v.iter().all(|&x| f16::from_f32(x).to_f32() == x),
            (_, None) => true,
        }
    }
}

impl std::str::FromStr for BasisPrecision {
    type Err = SpmmError;

    /// `f32`, `f16`, `u8` (also `snorm8`) or `u8sq` (also `snorm8sq`).
    fn from_str(s: &str) -> Result<BasisPrecision> {
        match s {
            "f32" => Ok(BasisPrecision::F32),
            "f16" => Ok(BasisPrecision::F16),
            "u8" | "snorm8" => Ok(BasisPrecision::Snorm8),
            "u8sq" | "snorm8sq" => Ok(BasisPrecision::Snorm8Sq),
            other => Err(SpmmError::invalid(format!(
                "basis precision `{other}`: expected f16, f32, u8 (snorm8, linear) or u8sq \
                 (snorm8sq, square curve)"
            ))),
        }
    }
}

/// How the per-texel lobe weights and residual coefficients are stored.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum TexelPrecision {
    /// IEEE binary32.
    #[default]
    F32,
    /// IEEE binary16: half the bytes; the values held in memory are exactly representable in
    /// f16 (rounded to nearest even when the model is built), so a file round trip is exact.
    F16,
    /// Lobe weights in f16; each texel's residual coefficients as 8-bit codes `q` in -127..=127
    /// times one power-of-two scale `2^e` per texel ([`q8_exponent`]), so `A` coefficients take
    /// `A + 1` bytes instead of `2 A`. The values held in memory are `q 2^e` exactly.
    Q8,
}

/// The smallest exponent of the 8-bit coefficient codes that `2^e * 127` reaches (the largest
/// magnitude of a texel's finite coefficients), at least -126 (2^e stays a normal f32):
/// -126 for a row of zeros, at most 122 (finite values are below 2^128).
pub fn q8_exponent(max_abs: f32) -> i32 {
    let reach = |e: i32| 127.0 * (e as f64).exp2() >= max_abs as f64;
    if reach(-126) {
        return -126;
    }
    let mut e = ((max_abs as f64 / 127.0).log2().ceil() as i32).clamp(-126, 127);
    while e > -126 && reach(e - 1) {
        e -= 1;
    }
    while !reach(e) {
        e += 1;
    }
    e
}

/// `2^e` as an f32, for `e` in -126..=127.
fn pow2(e: i32) -> f32 {
    f32::from_bits(((e + 127) as u32) << 23)
}

/// The exponent of a row of finite coefficients and the code of a value `x` of it:
/// `e = q8_exponent(max |a_i|)`, `code(x) = round(x / 2^e)`, so |code| <= 127.
fn q8_row(row: &[f32]) -> (i32, impl Fn(f32) -> i8 + use<>) {
    let e = q8_exponent(row.iter().fold(0f32, |m, &x| m.max(x.abs())));
    let inv = pow2(-e);
    (e, move |x: f32| (x * inv).round().clamp(-127.0, 127.0) as i8)
}

/// The 8-bit codes and the exponent of a row of finite coefficients: `q_i = round(a_i / 2^e)`
/// with `e = q8_exponent(max |a_i|)`, so |q_i| <= 127.
pub fn q8_encode(row: &[f32], codes: &mut Vec<i8>) -> i32 {
    let (e, code) = q8_row(row);
    codes.clear();
    codes.extend(row.iter().map(|&x| code(x)));
    e
}

/// The coefficient `q 2^e` of a code.
#[inline]
pub fn q8_decode(q: i8, e: i32) -> f32 {
    q as f32 * pow2(e)
}

impl TexelPrecision {
    /// Bytes per stored lobe weight value (and per coefficient for f32 and f16).
    pub fn bytes(self) -> usize {
        match self {
            TexelPrecision::F32 => 4,
            TexelPrecision::F16 | TexelPrecision::Q8 => 2,
        }
    }

    /// Bytes of one texel's `n` residual coefficients: `n` values, plus the exponent byte for
    /// [`TexelPrecision::Q8`] (none when `n` is 0).
    pub fn coefficient_bytes(self, n: usize) -> usize {
        match self {
            TexelPrecision::Q8 => n + usize::from(n > 0),
            p => n * p.bytes(),
        }
    }

    /// Lower-case name (`f32`, `f16`, `q8`).
    pub fn name(self) -> &'static str {
        match self {
            TexelPrecision::F32 => "f32",
            TexelPrecision::F16 => "f16",
            TexelPrecision::Q8 => "q8",
        }
    }

    /// What is stored, in words: `f16 lobe weights and residual coefficients`, or for q8 `f16
    /// lobe weights, 8-bit residual coefficients (a power-of-two scale per texel)`.
    pub fn describe(self) -> &'static str {
        match self {
            TexelPrecision::F32 => "f32 lobe weights and residual coefficients",
            TexelPrecision::F16 => "f16 lobe weights and residual coefficients",
            TexelPrecision::Q8 => {
                "f16 lobe weights, 8-bit residual coefficients (a power-of-two scale per texel)"
            }
        }
    }

    /// The largest finite lobe weight (`f32::MAX`, or 65504 for f16 and q8).
    pub fn max(self) -> f32 {
        match self {
            TexelPrecision::F32 => f32::MAX,
            TexelPrecision::F16 | TexelPrecision::Q8 => f16::MAX.to_f32(),
        }
    }

    /// The largest finite residual coefficient (65504 for f16, `f32::MAX` otherwise).
    pub fn coefficient_max(self) -> f32 {
        match self {
            TexelPrecision::F16 => f16::MAX.to_f32(),
            TexelPrecision::F32 | TexelPrecision::Q8 => f32::MAX,
        }
    }

    /// Round a lobe weight `x` to this precision (identity for f32; values beyond the f16
    /// range become infinite, which validation rejects).
    #[inline]
    pub fn round(self, x: f32) -> f32 {
        match self {
            TexelPrecision::F32 => x,
            TexelPrecision::F16 | TexelPrecision::Q8 => f16::from_f32(x).to_f32(),
        }
    }

    /// Round one texel's residual coefficients to this precision: per value for f32 and f16,
    /// to the 8-bit codes of the row for q8 (rows with non-finite values are left alone, for
    /// validation to report). Rounding a rounded row changes nothing.
    pub fn round_coefficients(self, row: &mut [f32]) {
        match self {
            TexelPrecision::Q8 => {
                if row.iter().all(|x| x.is_finite()) {
                    let (e, code) = q8_row(row);
                    for x in row.iter_mut() {
                        *x = q8_decode(code(*x), e);
                    }
                }
            }
            p => {
                for x in row {
                    *x = p.round(*x);
                }
            }
        }
    }
}

impl std::str::FromStr for TexelPrecision {
    type Err = SpmmError;

    /// `f32`, `f16` or `q8`.
    fn from_str(s: &str) -> Result<TexelPrecision> {
        match s {
            "f32" => Ok(TexelPrecision::F32),
            "f16" => Ok(TexelPrecision::F16),
            "q8" => Ok(TexelPrecision::Q8),
            other => Err(SpmmError::invalid(format!(
                "texel precision `{other}`: expected f16, f32 or q8"
            ))),
        }
    }
}

/// How a model's residual components are laid out (the mean is RGB in both).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum ResidualLayout {
    /// RGB components (`views x lights x 3` values each), one coefficient per texel and
    /// component.
    #[default]
    Rgb,
    /// Scalar components (`views x lights` values each) shared by the three channels, one
    /// coefficient per texel, component and channel: a component takes a third of the basis
    /// bytes of an RGB one and three coefficients instead of one.
    Scalar,
}

impl ResidualLayout {
    /// Lower-case name (`rgb`, `scalar`).
    pub fn name(self) -> &'static str {
        match self {
            ResidualLayout::Rgb => "rgb",
            ResidualLayout::Scalar => "scalar",
        }
    }

    /// Values of one component vector over `pairs` captured (view, light) pairs.
    pub fn component_len(self, pairs: usize) -> usize {
        match self {
            ResidualLayout::Rgb => 3 * pairs,
            ResidualLayout::Scalar => pairs,
        }
    }

    /// Coefficients per texel for `k` components.
    pub fn coefficients_per_texel(self, k: usize) -> usize {
        match self {
            ResidualLayout::Rgb => k,
            ResidualLayout::Scalar => 3 * k,
        }
    }

    /// Adds component `k` (its values `u`) weighted by a texel's coefficients `coef` to that
    /// texel's residual `r` (`views x lights x 3` values), in the evaluation order of the
    /// module documentation: `r[i] += a[k] * u[i]`, or `r[3 p + ch] += a[3 k + ch] * u[p]`.
    pub fn add_component(self, r: &mut [f32], u: &[f32], coef: &[f32], k: usize) {
        match self {
            ResidualLayout::Rgb => {
                for (x, &b) in r.iter_mut().zip(u) {
                    *x += coef[k] * b;
                }
            }
            ResidualLayout::Scalar => {
                let a = &coef[3 * k..3 * k + 3];
                for (x, &b) in r.chunks_exact_mut(3).zip(u) {
                    x[0] += a[0] * b;
                    x[1] += a[1] * b;
                    x[2] += a[2] * b;
                }
            }
        }
    }
}

impl std::str::FromStr for ResidualLayout {
    type Err = SpmmError;

    /// `rgb` or `scalar`.
    fn from_str(s: &str) -> Result<ResidualLayout> {
        match s {
            "rgb" => Ok(ResidualLayout::Rgb),
            "scalar" => Ok(ResidualLayout::Scalar),
            other => Err(SpmmError::invalid(format!(
                "residual layout `{other}`: expected rgb or scalar"
            ))),
        }
    }
}

/// Statistics of a fit, measured by the fitter over every texel, captured (view, light) pair
/// and channel (linear values). Only deterministic quantities are kept (no timings), so the
/// same input and options give the same file.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct FitStats {
    /// Texels fitted.
    pub texels: u64,
    /// Clusters.
    pub clusters: u32,
    /// Dictionary lobes over all clusters.
    pub dictionary_lobes: u64,
    /// Mean lobes per texel.
    pub mean_lobes: f64,
    /// RMSE of the analytic part alone.
    pub rmse_analytic: f64,
    /// RMSE with all stored residual components.
    pub rmse: f64,
    /// Largest value of the source BTF (to relate the RMSE to the data's range).
    pub source_max: f64,
}

impl FitStats {
    /// PSNR in dB against peak `peak` for an RMSE (infinite for an exact fit).
    pub fn psnr(rmse: f64, peak: f64) -> f64 {
        20.0 * (peak / rmse).log10()
    }
}

/// Descriptive metadata carried with a model (stored as JSON in the file).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SpmmMeta {
    /// Material name (e.g. `wool`).
    pub material: String,
    /// Physical size of one tile along x, millimetres.
    pub tile_mm: f32,
    /// The source BTF: its file name (or, when fitted from memory, its own `source` field).
    pub source: String,
    /// Size in bytes of the source (the file, or the BTF's value array when fitted from memory).
    pub source_bytes: u64,
    /// CRC-32 (IEEE) of the source (the file, or the BTF's value array as stored, little-endian).
    pub source_crc32: u32,
    /// The fitting parameters ([`crate::fit::FitOptions`] as JSON), or null.
    pub fit_params: serde_json::Value,
    /// Statistics of the fit, when the model was fitted.
    pub fit_stats: Option<FitStats>,
}

/// One cluster of an [`SpmmParts`]: its lobe dictionary and residual basis.
#[derive(Clone, Debug, PartialEq)]
pub struct SpmmCluster {
    /// The dictionary: lobes the cluster's texels index with u16.
    pub lobes: Vec<Lobe>,
    /// Residual mean, `views x lights x 3` values.
    pub mean: Vec<f32>,
    /// `K` residual components, component `k` at `[k * U .. (k + 1) * U]`, `U = views x lights
    /// x 3` (RGB layout) or `views x lights` (scalar layout).
    pub components: Vec<f32>,
}

/// Everything an [`Spmm`] is made of, in plain vectors; [`Spmm::from_parts`] validates it.
#[derive(Clone, Debug, PartialEq)]
pub struct SpmmParts {
    pub width: u32,
    pub height: u32,
    /// View (outgoing) directions of the residual grid.
    pub views: Sampling,
    /// Light (incident) directions of the residual grid.
    pub lights: Sampling,
    /// `K`, residual components stored per cluster and coefficients per texel.
    pub components: usize,
    /// How the residual bases are stored (values are rounded to it by `from_parts`).
    pub basis_precision: BasisPrecision,
    /// How the lobe weights and residual coefficients are stored (values are rounded to it by
    /// `from_parts`).
    pub texel_precision: TexelPrecision,
    /// RGB or scalar residual components.
    pub residual_layout: ResidualLayout,
    /// The clusters (1 to 256).
    pub clusters: Vec<SpmmCluster>,
    /// Per texel: its cluster.
    pub cluster_ids: Vec<u8>,
    /// Per texel: how many lobes it uses.
    pub lobe_counts: Vec<u8>,
    /// The texels' lobes in texel order (`sum(lobe_counts)` entries): indices into the texel's
    /// cluster dictionary.
    pub lobe_indices: Vec<u16>,
    /// Linear RGB weight (non-negative) of each entry of `lobe_indices`.
    pub lobe_weights: Vec<[f32; 3]>,
    /// Per texel its residual coefficients (`texels x C`, texel-major; `C = K` for the RGB
    /// layout, `3 K` for the scalar one, coefficient `3 k + channel`).
    pub coefficients: Vec<f32>,
    pub meta: SpmmMeta,
}

/// A Sparse Parametric Mixture Model of a BTF. See the module documentation for the model, the
/// layout and the evaluation order.
#[derive(Debug)]
pub struct Spmm {
    width: u32,
    height: u32,
    views: Sampling,
    lights: Sampling,
    components: usize,
    basis_precision: BasisPrecision,
    texel_precision: TexelPrecision,
    residual_layout: ResidualLayout,
    cluster_ids: Vec<u8>,
    /// texels + 1 prefix sums into `lobe_indices` / `lobe_weights`.
    lobe_offsets: Vec<u32>,
    lobe_indices: Vec<u16>,
    lobe_weights: Vec<[f32; 3]>,
    coefficients: Vec<f32>,
    /// clusters + 1 prefix sums into `dictionary`.
    dictionary_offsets: Vec<u32>,
    dictionary: Vec<Lobe>,
    /// Per cluster the mean (values per texel) and `K` components ([`Spmm::component_len`]
    /// values each).
    basis: Vec<f32>,
    meta: SpmmMeta,
    /// Per cluster: its dictionary evaluated over the captured grid (lobe-major, `views x
    /// lights` values per lobe), built on first use by [`Spmm::eval_texel_captured`] and dropped
    /// by any mutable access to the lobes.
    captured: Vec<OnceLock<Vec<f32>>>,
}

impl Clone for Spmm {
    fn clone(&self) -> Self {
        Spmm {
            width: self.width,
            height: self.height,
            views: self.views.clone(),
            lights: self.lights.clone(),
            components: self.components,
            basis_precision: self.basis_precision,
            texel_precision: self.texel_precision,
            residual_layout: self.residual_layout,
            cluster_ids: self.cluster_ids.clone(),
            lobe_offsets: self.lobe_offsets.clone(),
            lobe_indices: self.lobe_indices.clone(),
            lobe_weights: self.lobe_weights.clone(),
            coefficients: self.coefficients.clone(),
            dictionary_offsets: self.dictionary_offsets.clone(),
            dictionary: self.dictionary.clone(),
            basis: self.basis.clone(),
            meta: self.meta.clone(),
            captured: (0..self.n_clusters()).map(|_| OnceLock::new()).collect(),
        }
    }
}

impl PartialEq for Spmm {
    /// Equality of the model (the evaluation cache is ignored). Floats compare with `==`.
    fn eq(&self, o: &Self) -> bool {
        self.width == o.width
            && self.height == o.height
            && self.views == o.views
            && self.lights == o.lights
            && self.components == o.components
            && self.basis_precision == o.basis_precision
            && self.texel_precision == o.texel_precision
            && self.residual_layout == o.residual_layout
            && self.cluster_ids == o.cluster_ids
            && self.lobe_offsets == o.lobe_offsets
            && self.lobe_indices == o.lobe_indices
            && self.lobe_weights == o.lobe_weights
            && self.coefficients == o.coefficients
            && self.dictionary_offsets == o.dictionary_offsets
            && self.dictionary == o.dictionary
            && self.basis == o.basis
            && self.meta == o.meta
    }
}

fn check(ok: bool, message: impl FnOnce() -> String) -> Result<()> {
    if ok { Ok(()) } else { Err(SpmmError::invalid(message())) }
}

impl Spmm {
    /// Build a model from its parts, validating everything (see [`Spmm::validate`]). Residual
    /// bases are rounded to `parts.basis_precision` (per vector), lobe weights and residual
    /// coefficients to `parts.texel_precision`.
    pub fn from_parts(parts: SpmmParts) -> Result<Spmm> {
        let SpmmParts {
            width,
            height,
            views,
            lights,
            components,
            basis_precision,
            texel_precision,
            residual_layout,
            clusters,
            cluster_ids,
            lobe_counts,
            lobe_indices,
            mut lobe_weights,
            mut coefficients,
            meta,
        } = parts;
        let texels = width as u64 * height as u64;
        check(width > 0 && height > 0 && texels <= MAX_TEXELS, || {
            format!("{width} x {height} texels (need 1 to {MAX_TEXELS})")
        })?;
        let texels = texels as usize;
        check((1..=MAX_CLUSTERS).contains(&clusters.len()), || {
            format!("{} clusters (need 1 to {MAX_CLUSTERS})", clusters.len())
        })?;
        check(components <= MAX_COMPONENTS, || {
            format!("{components} residual components (at most {MAX_COMPONENTS})")
        })?;
        check(cluster_ids.len() == texels && lobe_counts.len() == texels, || {
            format!(
                "{} cluster ids and {} lobe counts for {texels} texels",
                cluster_ids.len(),
                lobe_counts.len()
            )
        })?;
        let vpt = views.len() * lights.len() * 3;
        let mut lobe_offsets = Vec::with_capacity(texels + 1);
        let mut total = 0u64;
        lobe_offsets.push(0u32);
        for &m in &lobe_counts {
            total += m as u64;
            check(total <= u32::MAX as u64, || "more than 2^32 - 1 texel lobes".to_string())?;
            lobe_offsets.push(total as u32);
        }
        check(lobe_indices.len() as u64 == total && lobe_weights.len() as u64 == total, || {
            format!(
                "lobe counts add up to {total}, but {} indices and {} weights given",
                lobe_indices.len(),
                lobe_weights.len()
            )
        })?;
        let per_texel = residual_layout.coefficients_per_texel(components);
        check(coefficients.len() == texels * per_texel, || {
            format!(
                "{} coefficients for {texels} texels x {per_texel} ({components} {} components)",
                coefficients.len(),
                residual_layout.name()
            )
        })?;
        let ulen = residual_layout.component_len(vpt / 3);
        let mut dictionary_offsets = Vec::with_capacity(clusters.len() + 1);
        dictionary_offsets.push(0u32);
        let mut dictionary = Vec::new();
        let mut basis = Vec::new();
        for (c, cl) in clusters.into_iter().enumerate() {
            check(cl.lobes.len() <= MAX_DICTIONARY_LOBES, || {
                format!("cluster {c}: {} lobes (at most {MAX_DICTIONARY_LOBES})", cl.lobes.len())
            })?;
            check(cl.mean.len() == vpt && cl.components.len() == components * ulen, || {
                format!(
                    "cluster {c}: residual mean of {} and components of {} values; need {vpt} \
                     and {components} x {ulen}",
                    cl.mean.len(),
                    cl.components.len()
                )
            })?;
            // Checked before rounding: a quantised vector would hide a NaN.
            if let Some(i) = cl.mean.iter().position(|x| !x.is_finite()) {
                return Err(SpmmError::invalid(format!(
                    "cluster {c} residual mean value {i}: {} is not finite",
                    cl.mean[i]
                )));
            }
            if let Some(i) = cl.components.iter().position(|x| !x.is_finite()) {
                return Err(SpmmError::invalid(format!(
                    "cluster {c} residual basis vector {} value {}: {} is not finite",
                    i / ulen.max(1) + 1,
                    i % ulen.max(1),
                    cl.components[i]
                )));
            }
            dictionary.extend_from_slice(&cl.lobes);
            dictionary_offsets.push(dictionary.len() as u32);
            let start = basis.len();
            basis.extend_from_slice(&cl.mean);
            basis_precision.round_vector(&mut basis[start..]);
            let start = basis.len();
            basis.extend_from_slice(&cl.components);
            for v in basis[start..].chunks_exact_mut(ulen.max(1)) {
                basis_precision.round_vector(v);
            }
        }
        let max = texel_precision.max();
        if let Some(i) = lobe_weights.iter().flatten().position(|x| x.abs() > max) {
            return Err(SpmmError::invalid(format!(
                "lobe weight value {i} = {} is outside the {} range (at most {max})",
                lobe_weights[i / 3][i % 3],
                texel_precision.name()
            )));
        }
        let cmax = texel_precision.coefficient_max();
        if let Some(i) = coefficients.iter().position(|x| x.abs() > cmax) {
            return Err(SpmmError::invalid(format!(
                "residual coefficient {i} = {} is outside the {} range (at most {cmax} in \
                 magnitude)",
                coefficients[i],
                texel_precision.name()
            )));
        }
        for w in lobe_weights.iter_mut().flatten() {
            *w = texel_precision.round(*w);
        }
        for row in coefficients.chunks_mut(per_texel.max(1)) {
            texel_precision.round_coefficients(row);
        }
        let n_clusters = dictionary_offsets.len() - 1;
        let spmm = Spmm {
            width,
            height,
            views,
            lights,
            components,
            basis_precision,
            texel_precision,
            residual_layout,
            cluster_ids,
            lobe_offsets,
            lobe_indices,
            lobe_weights,
            coefficients,
            dictionary_offsets,
            dictionary,
            basis,
            meta,
            captured: (0..n_clusters).map(|_| OnceLock::new()).collect(),
        };
        spmm.validate()?;
        Ok(spmm)
    }

    /// The model's parts (the inverse of [`Spmm::from_parts`]).
    pub fn into_parts(self) -> SpmmParts {
        let vpt = self.values_per_texel();
        let stride = self.cluster_basis_len();
        let clusters = (0..self.n_clusters())
            .map(|c| {
                let b = &self.basis[c * stride..(c + 1) * stride];
                SpmmCluster {
                    lobes: self.cluster_lobes(c).to_vec(),
                    mean: b[..vpt].to_vec(),
                    components: b[vpt..].to_vec(),
                }
            })
            .collect();
        let lobe_counts = self.lobe_offsets.windows(2).map(|w| (w[1] - w[0]) as u8).collect();
        SpmmParts {
            width: self.width,
            height: self.height,
            views: self.views,
            lights: self.lights,
            components: self.components,
            basis_precision: self.basis_precision,
            texel_precision: self.texel_precision,
            residual_layout: self.residual_layout,
            clusters,
            cluster_ids: self.cluster_ids,
            lobe_counts,
            lobe_indices: self.lobe_indices,
            lobe_weights: self.lobe_weights,
            coefficients: self.coefficients,
            meta: self.meta,
        }
    }

    /// Check every invariant: array sizes agree, cluster ids and lobe indices are in range, at
    /// most [`MAX_TEXEL_LOBES`] lobes per texel, lobes valid ([`Lobe::validate`]), weights finite
    /// and non-negative, coefficients and bases finite, bases representable in their precision
    /// (per vector for snorm8), lobe weights and coefficients representable in the texel
    /// precision, metadata floats finite. Call it after editing through the `_mut` accessors.
    pub fn validate(&self) -> Result<()> {
        let texels = self.texel_count();
        let n_clusters = self.n_clusters();
        check((1..=MAX_CLUSTERS).contains(&n_clusters), || {
            format!("{n_clusters} clusters (need 1 to {MAX_CLUSTERS})")
        })?;
        check(self.cluster_ids.len() == texels && self.lobe_offsets.len() == texels + 1, || {
            "per-texel arrays disagree with the texel count".to_string()
        })?;
        check(
            self.lobe_offsets[texels] as usize == self.lobe_indices.len()
                && self.lobe_indices.len() == self.lobe_weights.len(),
            || "lobe offsets disagree with the lobe arrays".to_string(),
        )?;
        check(self.coefficients.len() == texels * self.coefficients_per_texel(), || {
            "coefficient array disagrees with texels x coefficients per texel".to_string()
        })?;
        check(
            self.dictionary_offsets.len() == n_clusters + 1
                && self.dictionary_offsets[n_clusters] as usize == self.dictionary.len()
                && self.basis.len() == n_clusters * self.cluster_basis_len(),
            || "cluster arrays disagree with the cluster count".to_string(),
        )?;
        for c in 0..n_clusters {
            let (a, b) = (self.dictionary_offsets[c], self.dictionary_offsets[c + 1]);
            check(a <= b && (b - a) as usize <= MAX_DICTIONARY_LOBES, || {
                format!("cluster {c}: bad dictionary range {a}..{b}")
            })?;
            for (j, lobe) in self.cluster_lobes(c).iter().enumerate() {
                lobe.validate()
                    .map_err(|e| SpmmError::invalid(format!("cluster {c} lobe {j}: {e}")))?;
            }
        }
        for c in 0..n_clusters {
            for k in 0..=self.components {
                let v = self.basis_vector(c, k);
                if let Some(i) = v.iter().position(|x| !x.is_finite()) {
                    return Err(SpmmError::invalid(format!(
                        "cluster {c} residual basis vector {k} value {i}: {} is not finite",
                        v[i]
                    )));
                }
                check(self.basis_precision.represents(v), || {
                    format!(
                        "cluster {c} residual basis vector {k}: values not representable in {}",
                        self.basis_precision.name()
                    )
                })?;
            }
        }
        let tp = self.texel_precision;
        // Non-finite values are reported by the checks below.
        let unrepresentable = |x: f32| x.is_finite() && tp.round(x) != x;
        if let Some(i) = self.lobe_weights.iter().flatten().position(|&x| unrepresentable(x)) {
            return Err(SpmmError::invalid(format!(
                "lobe weight value {i} = {} is not representable in {}",
                self.lobe_weights[i / 3][i % 3],
                tp.name()
            )));
        }
        let per_texel = self.coefficients_per_texel().max(1);
        let mut rounded = Vec::with_capacity(per_texel);
        for (t, row) in self.coefficients.chunks(per_texel).enumerate() {
            rounded.clear();
            rounded.extend_from_slice(row);
            tp.round_coefficients(&mut rounded);
            if let Some(j) = (0..row.len()).find(|&j| row[j].is_finite() && rounded[j] != row[j]) {
                let i = t * per_texel + j;
                return Err(SpmmError::invalid(format!(
                    "residual coefficient {i} = {} is not representable in {}",
                    self.coefficients[i],
                    tp.name()
                )));
            }
        }
        for t in 0..texels {
            let c = self.cluster_ids[t] as usize;
            check(c < n_clusters, || format!("texel {t}: cluster {c} of {n_clusters}"))?;
            let (a, b) = (self.lobe_offsets[t], self.lobe_offsets[t + 1]);
            check(a <= b && (b - a) as usize <= MAX_TEXEL_LOBES, || {
                format!("texel {t}: bad lobe range {a}..{b}")
            })?;
            let dict = self.cluster_lobes(c).len();
            for i in a as usize..b as usize {
                let j = self.lobe_indices[i] as usize;
                check(j < dict, || {
                    format!("texel {t}: lobe index {j} but cluster {c} has {dict} lobes")
                })?;
                let w = self.lobe_weights[i];
                check(w.iter().all(|x| x.is_finite() && *x >= 0.0), || {
                    format!("texel {t}: lobe weight {w:?} is negative or not finite")
                })?;
            }
            for (k, &x) in self.coefficients(t).iter().enumerate() {
                check(x.is_finite(), || format!("texel {t}: coefficient {k} = {x} is not finite"))?;
            }
        }
        check(self.meta.tile_mm.is_finite(), || "tile size is not finite".to_string())?;
        if let Some(s) = &self.meta.fit_stats {
            let all = [s.mean_lobes, s.rmse_analytic, s.rmse, s.source_max];
            check(all.iter().all(|x| x.is_finite()), || {
                "fit statistics hold a non-finite number".to_string()
            })?;
        }
        Ok(())
    }

    // ----------------------------------------------------------------------------------------
    // Dimensions
    // ----------------------------------------------------------------------------------------

    /// Texels along x.
    pub fn width(&self) -> u32 {
        self.width
    }

    /// Texels along y.
    pub fn height(&self) -> u32 {
        self.height
    }

    /// width x height.
    pub fn texel_count(&self) -> usize {
        self.cluster_ids.len()
    }

    /// View (outgoing) directions of the residual grid.
    pub fn views(&self) -> &Sampling {
        &self.views
    }

    /// Light (incident) directions of the residual grid.
    pub fn lights(&self) -> &Sampling {
        &self.lights
    }

    /// Values of one residual vector: views x lights x 3.
    pub fn values_per_texel(&self) -> usize {
        self.views.len() * self.lights.len() * 3
    }

    /// Number of clusters.
    pub fn n_clusters(&self) -> usize {
        self.dictionary_offsets.len() - 1
    }

    /// `K`: residual components stored per cluster.
    pub fn components(&self) -> usize {
        self.components
    }

    /// RGB or scalar residual components.
    pub fn residual_layout(&self) -> ResidualLayout {
        self.residual_layout
    }

    /// Values of one residual component: `views x lights x 3` (RGB layout) or `views x lights`
    /// (scalar layout).
    pub fn component_len(&self) -> usize {
        self.residual_layout.component_len(self.views.len() * self.lights.len())
    }

    /// Residual coefficients per texel: `K` (RGB layout) or `3 K` (scalar layout).
    pub fn coefficients_per_texel(&self) -> usize {
        self.residual_layout.coefficients_per_texel(self.components)
    }

    /// Values of one cluster's residual basis: the mean and the `K` components.
    fn cluster_basis_len(&self) -> usize {
        self.values_per_texel() + self.components * self.component_len()
    }

    /// How the residual bases are stored.
    pub fn basis_precision(&self) -> BasisPrecision {
        self.basis_precision
    }

    /// How the lobe weights and residual coefficients are stored.
    pub fn texel_precision(&self) -> TexelPrecision {
        self.texel_precision
    }

    pub fn meta(&self) -> &SpmmMeta {
        &self.meta
    }

    pub fn meta_mut(&mut self) -> &mut SpmmMeta {
        &mut self.meta
    }

    /// Bytes of the model as stored in a `.spmm` file, metadata excluded (see
    /// [`crate::format::payload_bytes`]).
    pub fn payload_bytes(&self) -> u64 {
        crate::format::payload_bytes(self)
    }

    // ----------------------------------------------------------------------------------------
    // Per-texel and per-cluster access
    // ----------------------------------------------------------------------------------------

    /// The cluster of `texel`.
    ///
    /// # Panics
    /// If `texel >= texel_count()` (as for every per-texel accessor).
    pub fn cluster_of(&self, texel: usize) -> usize {
        self.cluster_ids[texel] as usize
    }

    /// Number of lobes `texel` uses.
    pub fn lobe_count(&self, texel: usize) -> usize {
        (self.lobe_offsets[texel + 1] - self.lobe_offsets[texel]) as usize
    }

    /// Range of `texel`'s entries in [`Spmm::lobe_indices`] / [`Spmm::lobe_weights`].
    pub fn lobe_range(&self, texel: usize) -> std::ops::Range<usize> {
        self.lobe_offsets[texel] as usize..self.lobe_offsets[texel + 1] as usize
    }

    /// `texel`'s lobes with their linear RGB weights, in stored (evaluation) order.
    pub fn lobes_of(&self, texel: usize) -> impl Iterator<Item = (Lobe, [f32; 3])> + '_ {
        let dict = self.cluster_lobes(self.cluster_of(texel));
        let r = self.lobe_range(texel);
        self.lobe_indices[r.clone()]
            .iter()
            .zip(&self.lobe_weights[r])
            .map(move |(&j, &w)| (dict[j as usize], w))
    }

    /// `texel`'s residual coefficients: `K` (RGB layout) or `3 K`, coefficient `3 k + channel`
    /// (scalar layout).
    pub fn coefficients(&self, texel: usize) -> &[f32] {
        let n = self.coefficients_per_texel();
        &self.coefficients[texel * n..(texel + 1) * n]
    }

    /// `texel`'s residual coefficients, mutably (keep them finite and representable in the texel
    /// precision).
    pub fn coefficients_mut(&mut self, texel: usize) -> &mut [f32] {
        let n = self.coefficients_per_texel();
        &mut self.coefficients[texel * n..(texel + 1) * n]
    }

    /// The lobe dictionary of cluster `c`.
    ///
    /// # Panics
    /// If `c >= n_clusters()` (as for every per-cluster accessor).
    pub fn cluster_lobes(&self, c: usize) -> &[Lobe] {
        &self.dictionary
            [self.dictionary_offsets[c] as usize..self.dictionary_offsets[c + 1] as usize]
    }

    /// The lobe dictionary of cluster `c`, mutably (for editing: parameters, frames). Call
    /// [`Spmm::validate`] after editing.
    pub fn cluster_lobes_mut(&mut self, c: usize) -> &mut [Lobe] {
        self.captured[c] = OnceLock::new();
        let r = self.dictionary_offsets[c] as usize..self.dictionary_offsets[c + 1] as usize;
        &mut self.dictionary[r]
    }

    /// Residual mean of cluster `c`, `views x lights x 3` values.
    pub fn cluster_mean(&self, c: usize) -> &[f32] {
        self.basis_vector(c, 0)
    }

    /// Residual component `k` (`k < K`) of cluster `c`, [`Spmm::component_len`] values.
    ///
    /// # Panics
    /// If `k >= components()`.
    pub fn cluster_component(&self, c: usize, k: usize) -> &[f32] {
        assert!(k < self.components, "component {k} of {}", self.components);
        self.basis_vector(c, k + 1)
    }

    /// Vector `k` of cluster `c`'s basis: 0 the mean, `k >= 1` component `k - 1`.
    fn basis_vector(&self, c: usize, k: usize) -> &[f32] {
        let vpt = self.values_per_texel();
        let ulen = self.component_len();
        let base = c * self.cluster_basis_len();
        if k == 0 {
            &self.basis[base..base + vpt]
        } else {
            let s = base + vpt + (k - 1) * ulen;
            &self.basis[s..s + ulen]
        }
    }

    // ----------------------------------------------------------------------------------------
    // Flat arrays (the GPU layout; see the module documentation)
    // ----------------------------------------------------------------------------------------

    /// Per texel: its cluster id.
    pub fn cluster_ids(&self) -> &[u8] {
        &self.cluster_ids
    }

    /// texels + 1 prefix sums into [`Spmm::lobe_indices`] and [`Spmm::lobe_weights`].
    pub fn lobe_offsets(&self) -> &[u32] {
        &self.lobe_offsets
    }

    /// All texels' lobe indices (into their cluster's dictionary), texel order.
    pub fn lobe_indices(&self) -> &[u16] {
        &self.lobe_indices
    }

    /// All texels' lobe weights (linear RGB), texel order.
    pub fn lobe_weights(&self) -> &[[f32; 3]] {
        &self.lobe_weights
    }

    /// All texels' lobe weights, mutably (for editing; keep them finite, non-negative and
    /// representable in the texel precision).
    pub fn lobe_weights_mut(&mut self) -> &mut [[f32; 3]] {
        &mut self.lobe_weights
    }

    /// `texel`'s lobe weights, mutably (as [`Spmm::lobe_weights_mut`]).
    pub fn weights_mut(&mut self, texel: usize) -> &mut [[f32; 3]] {
        let r = self.lobe_range(texel);
        &mut self.lobe_weights[r]
    }

    /// All coefficients, `texels x` [`Spmm::coefficients_per_texel`], texel-major.
    pub fn all_coefficients(&self) -> &[f32] {
        &self.coefficients
    }

    /// clusters + 1 prefix sums into [`Spmm::dictionary`].
    pub fn dictionary_offsets(&self) -> &[u32] {
        &self.dictionary_offsets
    }

    /// All clusters' dictionaries, cluster order.
    pub fn dictionary(&self) -> &[Lobe] {
        &self.dictionary
    }

    /// All clusters' dictionaries, mutably (for global edits such as scaling every lobe's
    /// roughness or tilt). Call [`Spmm::validate`] after editing.
    pub fn dictionary_mut(&mut self) -> &mut [Lobe] {
        self.captured.iter_mut().for_each(|c| *c = OnceLock::new());
        &mut self.dictionary
    }

    /// All residual bases: per cluster the mean (`views x lights x 3` values), then the `K`
    /// components ([`Spmm::component_len`] values each).
    pub fn residual_basis(&self) -> &[f32] {
        &self.basis
    }

    /// Multiply every texel's lobe weight by `scale(lobe)` (per channel), e.g. to brighten all
    /// Blinn-Phong lobes, rounding the products to the texel precision (and clamping them to
    /// its largest value, [`TexelPrecision::max`]). Scales must be finite and non-negative.
    ///
    /// # Panics
    /// If a scale is negative or not finite.
    pub fn scale_weights(&mut self, scale: impl Fn(&Lobe) -> [f32; 3]) {
        for t in 0..self.texel_count() {
            let dict_start = self.dictionary_offsets[self.cluster_of(t)] as usize;
            for i in self.lobe_range(t) {
                let lobe = &self.dictionary[dict_start + self.lobe_indices[i] as usize];
                let s = scale(lobe);
                assert!(s.iter().all(|x| x.is_finite() && *x >= 0.0), "bad weight scale {s:?}");
                for ch in 0..3 {
                    let w = &mut self.lobe_weights[i][ch];
                    *w = self.texel_precision.round((*w * s[ch]).min(self.texel_precision.max()));
                }
            }
        }
    }

    /// Multiply the weights of every lobe of family `model` by `scale` (per channel).
    pub fn scale_model_weights(&mut self, model: LobeModel, scale: [f32; 3]) {
        self.scale_weights(|l| if l.model == model { scale } else { [1.0; 3] });
    }

    // ----------------------------------------------------------------------------------------
    // Evaluation
    // ----------------------------------------------------------------------------------------

    /// Residual (mean + first `k` components, `k` already clamped) of `texel` at value index
    /// `i = (view * n_lights + light) * 3` (step 2 of the evaluation order).
    #[inline]
    fn residual_at(&self, texel: usize, i: usize, k: usize) -> [f32; 3] {
        let vpt = self.values_per_texel();
        let ulen = self.component_len();
        let c = self.cluster_of(texel);
        let base = c * self.cluster_basis_len();
        let a = self.coefficients(texel);
        let mut r = [self.basis[base + i], self.basis[base + i + 1], self.basis[base + i + 2]];
        match self.residual_layout {
            ResidualLayout::Rgb => {
                for (kk, &ak) in a.iter().enumerate().take(k) {
                    let u = base + vpt + kk * ulen + i;
                    for ch in 0..3 {
                        r[ch] += ak * self.basis[u + ch];
                    }
                }
            }
            ResidualLayout::Scalar => {
                for (kk, ak) in a.chunks_exact(3).enumerate().take(k) {
                    let u = self.basis[base + vpt + kk * ulen + i / 3];
                    for ch in 0..3 {
                        r[ch] += ak[ch] * u;
                    }
                }
            }
        }
        r
    }

    /// Analytic part of `texel` at (wi, wo) (step 1 of the evaluation order).
    #[inline]
    fn analytic(&self, texel: usize, wi: Vec3, wo: Vec3) -> [f32; 3] {
        let mut out = [0.0f32; 3];
        for (lobe, w) in self.lobes_of(texel) {
            let p = lobe.eval(wi, wo);
            for ch in 0..3 {
                out[ch] += w[ch] * p;
            }
        }
        out
    }

    /// Linear RGB "reflectance times cosine" of `texel` at captured view `view` and light
    /// `light`. `residual`: `None` for the analytic part only, `Some(k)` for analytic + mean +
    /// the first `k` components (`k` clamped to `K`).
    ///
    /// # Panics
    /// If an index is out of range.
    pub fn eval_captured(
        &self,
        texel: usize,
        view: usize,
        light: usize,
        residual: Option<usize>,
    ) -> [f32; 3] {
        assert!(view < self.views.len() && light < self.lights.len(), "direction out of range");
        let wi = self.lights.direction(light);
        let wo = self.views.direction(view);
        let mut out = self.analytic(texel, wi, wo);
        if let Some(k) = residual {
            let r = self.residual_at(
                texel,
                (view * self.lights.len() + light) * 3,
                k.min(self.components),
            );
            for ch in 0..3 {
                out[ch] += r[ch];
            }
        }
        out
    }

    /// The whole captured ABRDF of `texel` into `out` (`views x lights x 3` values, index
    /// `(view * n_lights + light) * 3 + channel`), bit-identical to calling
    /// [`Spmm::eval_captured`] for every value. The cluster's lobes over the captured grid are
    /// tabulated on first use (and dropped when lobes are edited).
    ///
    /// # Panics
    /// If `texel` is out of range or `out.len() != values_per_texel()`.
    pub fn eval_texel_captured(&self, texel: usize, residual: Option<usize>, out: &mut [f32]) {
        let vpt = self.values_per_texel();
        assert_eq!(out.len(), vpt, "output length");
        let pairs = vpt / 3;
        let c = self.cluster_of(texel);
        let table = self.captured_table(c);
        out.fill(0.0);
        for i in self.lobe_range(texel) {
            let j = self.lobe_indices[i] as usize;
            let w = self.lobe_weights[i];
            let col = &table[j * pairs..(j + 1) * pairs];
            for (o, &p) in out.chunks_exact_mut(3).zip(col) {
                o[0] += w[0] * p;
                o[1] += w[1] * p;
                o[2] += w[2] * p;
            }
        }
        if let Some(k) = residual {
            let k = k.min(self.components);
            let mut r = self.cluster_mean(c).to_vec();
            let a = self.coefficients(texel);
            for kk in 0..k {
                self.residual_layout.add_component(&mut r, self.cluster_component(c, kk), a, kk);
            }
            for (o, x) in out.iter_mut().zip(&r) {
                *o += x;
            }
        }
    }

    /// Cluster `c`'s dictionary over the captured grid: lobe `j`, pair `v * n_lights + l` at
    /// `j * views * lights + v * n_lights + l`, each value `lobe.eval(light l, view v)`.
    fn captured_table(&self, c: usize) -> &[f32] {
        self.captured[c].get_or_init(|| {
            let lobes = self.cluster_lobes(c);
            let (nv, nl) = (self.views.len(), self.lights.len());
            let mut table = vec![0.0f32; lobes.len() * nv * nl];
            table.par_chunks_mut((nv * nl).max(1)).zip(lobes).for_each(|(col, lobe)| {
                for v in 0..nv {
                    let wo = self.views.direction(v);
                    for l in 0..nl {
                        col[v * nl + l] = lobe.eval(self.lights.direction(l), wo);
                    }
                }
            });
            table
        })
    }

    /// Linear RGB "reflectance times cosine" of `texel` at light direction `wi` and view
    /// direction `wo` (unit vectors in the texel's tangent frame): the analytic part at the
    /// exact directions plus the residual interpolated with the 9 taps of `interp` (which must
    /// be built over this model's view and light samplings). 0 when `wi.z <= 0` or `wo.z <= 0`.
    /// See the module documentation for the exact order of operations.
    pub fn eval(
        &self,
        interp: &BtfInterpolator,
        texel: usize,
        wi: Vec3,
        wo: Vec3,
        residual: Option<usize>,
    ) -> [f32; 3] {
        match residual {
            None if wi.z > 0.0 && wo.z > 0.0 => self.analytic(texel, wi, wo),
            None => [0.0; 3],
            Some(_) => self.eval_taps(texel, wi, wo, &interp.taps(wi, wo), residual),
        }
    }

    /// [`Spmm::eval`] with the 9 taps `(view, light, weight)` given (as the GPU computes them).
    ///
    /// # Panics
    /// If a tap index is out of range.
    pub fn eval_taps(
        &self,
        texel: usize,
        wi: Vec3,
        wo: Vec3,
        taps: &[(u32, u32, f32); 9],
        residual: Option<usize>,
    ) -> [f32; 3] {
        if wi.z <= 0.0 || wo.z <= 0.0 {
            return [0.0; 3];
        }
        let mut out = self.analytic(texel, wi, wo);
        if let Some(k) = residual {
            let k = k.min(self.components);
            let nl = self.lights.len();
            let mut s = [0.0f32; 3];
            for &(v, l, w) in taps {
                let (v, l) = (v as usize, l as usize);
                assert!(v < self.views.len() && l < nl, "tap ({v}, {l}) out of range");
                let r = self.residual_at(texel, (v * nl + l) * 3, k);
                for ch in 0..3 {
                    s[ch] += w * r[ch];
                }
            }
            for ch in 0..3 {
                out[ch] += s[ch];
            }
        }
        out
    }
}

/// Small synthetic models for tests.
#[cfg(test)]
pub(crate) mod test_models {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64Mcg;

    /// A small custom sampling of `n` directions on the upper hemisphere (theta up to 70 deg).
    pub fn small_sampling(n: usize, offset: f32) -> Sampling {
        let angles: Vec<[f32; 2]> = (0..n)
            .map(|i| {
                let t = (i as f32 / n.max(2) as f32 * 70.0).to_radians();
                [t, offset + i as f32 * 2.4]
            })
            .collect();
        Sampling::from_angles(&angles).unwrap()
    }

    /// A random lobe with parameters inside their ranges.
    pub fn random_lobe(rng: &mut Pcg64Mcg) -> Lobe {
        let model = LobeModel::ALL[rng.random_range(0..7)];
        let mut params = [0f32; 3];
        for (i, p) in params.iter_mut().enumerate().take(model.param_count()) {
            let (lo, hi) = model.param_range(i);
            let hi = hi.min(lo.abs().max(1.0) * 50.0);
            *p = rng.random_range(lo..=hi);
        }
        Lobe::with_tilt(
            model,
            params,
            rng.random_range(0.0..0.6),
            rng.random_range(0.0..std::f32::consts::TAU),
        )
    }

    /// A random valid model over the given samplings (RGB residual layout).
    #[expect(clippy::too_many_arguments, reason = "test helper with one argument per dimension")]
    pub fn random_spmm(
        seed: u64,
        width: u32,
        height: u32,
        views: Sampling,
        lights: Sampling,
        n_clusters: usize,
        k: usize,
        precision: BasisPrecision,
    ) -> Spmm {
        random_spmm_layout(
            seed,
            width,
            height,
            views,
            lights,
            n_clusters,
            k,
            precision,
            ResidualLayout::Rgb,
        )
    }

    /// [`random_spmm`] with the given residual layout.
    #[expect(clippy::too_many_arguments, reason = "test helper with one argument per dimension")]
    pub fn random_spmm_layout(
        seed: u64,
        width: u32,
        height: u32,
        views: Sampling,
        lights: Sampling,
        n_clusters: usize,
        k: usize,
        precision: BasisPrecision,
        layout: ResidualLayout,
    ) -> Spmm {
        let mut rng = Pcg64Mcg::seed_from_u64(seed);
        let vpt = views.len() * lights.len() * 3;
        let ulen = layout.component_len(vpt / 3);
        let clusters: Vec<SpmmCluster> = (0..n_clusters)
            .map(|_| {
                let n = rng.random_range(1..6);
                SpmmCluster {
                    lobes: (0..n).map(|_| random_lobe(&mut rng)).collect(),
                    mean: (0..vpt).map(|_| rng.random_range(-0.01..0.01)).collect(),
                    components: (0..k * ulen).map(|_| rng.random_range(-0.1..0.1)).collect(),
                }
            })
            .collect();
        let texels = (width * height) as usize;
        let cluster_ids: Vec<u8> =
            (0..texels).map(|_| rng.random_range(0..n_clusters) as u8).collect();
        let mut lobe_counts = Vec::new();
        let mut lobe_indices = Vec::new();
        let mut lobe_weights = Vec::new();
        for &c in &cluster_ids {
            let dict = clusters[c as usize].lobes.len();
            let m = rng.random_range(0..=dict.min(4));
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
            width,
            height,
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
            meta: SpmmMeta {
                material: "test".into(),
                tile_mm: 12.5,
                source: "synthetic".into(),
                source_bytes: 1234,
                source_crc32: 0xdead_beef,
                fit_params: serde_json::json!({ "seed": seed, "ratio": 0.1 }),
                fit_stats: Some(FitStats { mean_lobes: 1.5, rmse: 0.01, ..FitStats::default() }),
            },
        })
        .unwrap()
    }
}

#[cfg(test)]
mod tests {
    use super::test_models::*;
    use super::*;
    use velvet_btf::interp::{Outside, Projection};

    fn model() -> Spmm {
        model_in(ResidualLayout::Rgb, BasisPrecision::F16)
    }

    fn model_in(layout: ResidualLayout, precision: BasisPrecision) -> Spmm {
        random_spmm_layout(
            3,
            4,
            3,
            small_sampling(9, 0.3),
            small_sampling(7, 1.1),
            3,
            3,
            precision,
            layout,
        )
    }

    const LAYOUTS: [ResidualLayout; 2] = [ResidualLayout::Rgb, ResidualLayout::Scalar];

    #[test]
    fn texel_evaluation_equals_per_value_evaluation_bit_for_bit() {
        for layout in LAYOUTS {
            texel_evaluation_equals_per_value_evaluation_in(layout);
        }
    }

    fn texel_evaluation_equals_per_value_evaluation_in(layout: ResidualLayout) {
        let m = model_in(layout, BasisPrecision::F16);
        let mut out = vec![0f32; m.values_per_texel()];
        for t in 0..m.texel_count() {
            for residual in [None, Some(0), Some(1), Some(3), Some(99)] {
                m.eval_texel_captured(t, residual, &mut out);
                for v in 0..m.views().len() {
                    for l in 0..m.lights().len() {
                        let e = m.eval_captured(t, v, l, residual);
                        let i = (v * m.lights().len() + l) * 3;
                        for ch in 0..3 {
                            assert_eq!(
                                out[i + ch].to_bits(),
                                e[ch].to_bits(),
                                "t {t} {residual:?}"
                            );
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn captured_evaluation_follows_the_formula() {
        for layout in LAYOUTS {
            captured_evaluation_follows_the_formula_in(layout);
        }
    }

    fn captured_evaluation_follows_the_formula_in(layout: ResidualLayout) {
        let m = model_in(layout, BasisPrecision::F16);
        let t = (0..m.texel_count()).find(|&t| m.lobe_count(t) > 0).unwrap();
        let (v, l) = (4, 2);
        let (wi, wo) = (m.lights().direction(l), m.views().direction(v));
        let c = m.cluster_of(t);
        let i = (v * m.lights().len() + l) * 3;
        let mut expect = [0f64; 3];
        for (lobe, w) in m.lobes_of(t) {
            for ch in 0..3 {
                expect[ch] += w[ch] as f64 * lobe.eval(wi, wo) as f64;
            }
        }
        let analytic = m.eval_captured(t, v, l, None);
        for ch in 0..3 {
            expect[ch] += m.cluster_mean(c)[i + ch] as f64;
            for k in 0..2 {
                let (a, u) = match layout {
                    ResidualLayout::Rgb => {
                        (m.coefficients(t)[k], m.cluster_component(c, k)[i + ch])
                    }
                    ResidualLayout::Scalar => {
                        (m.coefficients(t)[3 * k + ch], m.cluster_component(c, k)[i / 3])
                    }
                };
                expect[ch] += a as f64 * u as f64;
            }
        }
        let got = m.eval_captured(t, v, l, Some(2));
        for ch in 0..3 {
            assert!((got[ch] as f64 - expect[ch]).abs() < 1e-5, "{got:?} {expect:?}");
        }
        assert_ne!(analytic, got);
    }

    #[test]
    fn eval_at_captured_directions_equals_eval_captured() {
        for layout in LAYOUTS {
            eval_at_captured_directions_equals_eval_captured_in(layout);
        }
    }

    fn eval_at_captured_directions_equals_eval_captured_in(layout: ResidualLayout) {
        let m = model_in(layout, BasisPrecision::F16);
        for projection in [Projection::Parabolic, Projection::Orthographic] {
            let interp =
                BtfInterpolator::new(m.views(), m.lights(), projection, Outside::Clamp).unwrap();
            for t in 0..m.texel_count() {
                for v in 0..m.views().len() {
                    for l in 0..m.lights().len() {
                        let (wi, wo) = (m.lights().direction(l), m.views().direction(v));
                        for residual in [None, Some(1), Some(3)] {
                            let a = m.eval(&interp, t, wi, wo, residual);
                            let b = m.eval_captured(t, v, l, residual);
                            for ch in 0..3 {
                                assert!(
                                    (a[ch] - b[ch]).abs() <= 1e-5 * (1.0 + b[ch].abs()),
                                    "t {t} v {v} l {l} {residual:?}: {a:?} vs {b:?}"
                                );
                            }
                        }
                    }
                }
            }
            // Below the horizon the model is 0.
            assert_eq!(m.eval(&interp, 0, Vec3::new(0.0, 0.6, -0.8), Vec3::Z, Some(3)), [0.0; 3]);
        }
    }

    #[test]
    fn q8_exponent_is_the_smallest_that_reaches_the_row() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(8);
        let reach = |e: i32, m: f32| 127.0 * 2f64.powi(e) >= m as f64;
        let mut cases = vec![0.0, f32::MIN_POSITIVE, 1e-38, 127.0, 127.0001, 63.5, 1.0, f32::MAX];
        cases.extend((0..2000).map(|_| 2f32.powf(rng.random_range(-140.0..127.0))));
        for m in cases {
            let e = q8_exponent(m);
            assert!((-126..=122).contains(&e), "{m}: {e}");
            assert!(reach(e, m), "{m}: {e}");
            assert!(e == -126 || !reach(e - 1, m), "{m}: {e}");
        }
        assert_eq!((q8_exponent(127.0), q8_exponent(127.5), q8_exponent(0.0)), (0, 1, -126));
    }

    #[test]
    fn q8_coefficients_round_to_their_codes_once() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(9);
        let q8 = TexelPrecision::Q8;
        for trial in 0..500 {
            let n = rng.random_range(1..40);
            let scale = 2f32.powf(rng.random_range(-135.0..100.0));
            let mut row: Vec<f32> =
                (0..n).map(|_| rng.random_range(-1.0f32..1.0) * scale).collect();
            if trial % 50 == 0 {
                row.iter_mut().for_each(|x| *x = 0.0);
            }
            let m = row.iter().fold(0f32, |a, x| a.max(x.abs()));
            let e = q8_exponent(m);
            let mut r = row.clone();
            q8.round_coefficients(&mut r);
            for (a, b) in row.iter().zip(&r) {
                // Within half a step of the codes' scale, and the largest code reaches 64.
                assert!((a - b).abs() as f64 <= 0.5 * 2f64.powi(e), "{a} -> {b} (e {e})");
                assert_eq!(b / 2f32.powi(e), (b / 2f32.powi(e)).round());
            }
            if e > -126 {
                assert!(r.iter().any(|x| (x / 2f32.powi(e)).abs() >= 64.0), "{row:?} -> {r:?}");
            }
            let mut again = r.clone();
            q8.round_coefficients(&mut again);
            assert_eq!(
                again.iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
                r.iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
                "{row:?}"
            );
        }
        // Rows with a non-finite value are left for validation to report.
        let mut bad = vec![1.0, f32::NAN];
        q8.round_coefficients(&mut bad);
        assert_eq!(bad[0], 1.0);
        assert_eq!(q8.coefficient_bytes(6), 7);
        assert_eq!(q8.coefficient_bytes(0), 0);
        assert_eq!("q8".parse::<TexelPrecision>().unwrap(), q8);
    }

    #[test]
    fn q8_models_hold_their_codes() {
        let mut parts = model().into_parts();
        parts.texel_precision = TexelPrecision::Q8;
        let before = parts.coefficients.clone();
        let k = parts.components;
        let mut m = Spmm::from_parts(parts).unwrap();
        for t in 0..m.texel_count() {
            let row = m.coefficients(t);
            let e =
                q8_exponent(before[t * k..(t + 1) * k].iter().fold(0f32, |a, x| a.max(x.abs())));
            for (a, b) in before[t * k..(t + 1) * k].iter().zip(row) {
                assert!((a - b).abs() <= 0.5 * 2f32.powi(e), "{a} {b}");
            }
        }
        // Lobe weights are f16.
        for w in m.lobe_weights().iter().flatten() {
            assert_eq!(half::f16::from_f32(*w).to_f32(), *w);
        }
        m.validate().unwrap();
        // A value between two codes is not representable.
        let row = m.coefficients_mut(2);
        let j = (0..row.len()).max_by(|&a, &b| row[a].abs().total_cmp(&row[b].abs())).unwrap();
        row[j] *= 1.0 + 1.0 / 300.0;
        let e = m.validate().unwrap_err().to_string();
        assert!(e.contains("not representable in q8"), "{e}");
    }

    #[test]
    fn parts_round_trip_and_f16_rounding() {
        let m = model();
        let parts = m.clone().into_parts();
        let again = Spmm::from_parts(parts.clone()).unwrap();
        assert_eq!(m, again);
        for &x in m.residual_basis() {
            assert_eq!(half::f16::from_f32(x).to_f32(), x);
        }
        assert_eq!(m.texel_precision(), TexelPrecision::F32);
        let mut p32 = parts;
        p32.basis_precision = BasisPrecision::F32;
        p32.clusters[0].mean[0] = 0.1234567;
        assert_eq!(Spmm::from_parts(p32).unwrap().cluster_mean(0)[0], 0.1234567);
        assert_eq!(m.components(), 3);
        assert_eq!(m.coefficients(5).len(), 3);
        assert_eq!(m.lobes_of(2).count(), m.lobe_count(2));
    }

    #[test]
    fn scalar_layout_sizes_round_trip_and_rounding() {
        for precision in [BasisPrecision::F16, BasisPrecision::Snorm8Sq] {
            let m = model_in(ResidualLayout::Scalar, precision);
            let pairs = m.views().len() * m.lights().len();
            assert_eq!(m.residual_layout(), ResidualLayout::Scalar);
            assert_eq!((m.component_len(), m.coefficients_per_texel()), (pairs, 9));
            assert_eq!(m.cluster_mean(1).len(), 3 * pairs);
            assert_eq!(m.cluster_component(1, 2).len(), pairs);
            assert_eq!(m.coefficients(5).len(), 9);
            assert_eq!(m.residual_basis().len(), m.n_clusters() * (3 * pairs + 3 * pairs));
            // Every vector is held as its precision stores it, the mean and each component on
            // its own (one scale each for snorm8).
            for c in 0..m.n_clusters() {
                assert!(precision.represents(m.cluster_mean(c)));
                for k in 0..3 {
                    assert!(precision.represents(m.cluster_component(c, k)));
                }
            }
            let again = Spmm::from_parts(m.clone().into_parts()).unwrap();
            assert_eq!(m, again);
        }
        // Sizes are checked against the layout.
        let mut p = model_in(ResidualLayout::Scalar, BasisPrecision::F32).into_parts();
        p.coefficients.truncate(p.coefficients.len() - 1);
        let e = Spmm::from_parts(p).unwrap_err().to_string();
        assert!(e.contains("scalar"), "{e}");
        let mut p = model_in(ResidualLayout::Scalar, BasisPrecision::F32).into_parts();
        p.residual_layout = ResidualLayout::Rgb;
        assert!(Spmm::from_parts(p).is_err(), "scalar parts read as RGB");
        assert_eq!("scalar".parse::<ResidualLayout>().unwrap(), ResidualLayout::Scalar);
        assert_eq!("rgb".parse::<ResidualLayout>().unwrap(), ResidualLayout::Rgb);
        assert!("grb".parse::<ResidualLayout>().is_err());
    }

    #[test]
    fn snorm8_and_f16_texel_rounding() {
        for p in [BasisPrecision::Snorm8, BasisPrecision::Snorm8Sq] {
            snorm8_and_f16_texel_rounding_at(p);
        }
    }

    fn snorm8_and_f16_texel_rounding_at(precision: BasisPrecision) {
        let curve = precision.curve().unwrap();
        let m = model();
        let mut parts = m.clone().into_parts();
        parts.basis_precision = precision;
        parts.texel_precision = TexelPrecision::F16;
        // A vector too small to quantise.
        parts.clusters[1].components[..m.values_per_texel()].fill(1e-33);
        let q = Spmm::from_parts(parts.clone()).unwrap();
        assert_eq!(q.basis_precision(), precision);
        assert_eq!(q.texel_precision(), TexelPrecision::F16);
        for c in 0..q.n_clusters() {
            for k in 0..=q.components() {
                let v = if k == 0 { q.cluster_mean(c) } else { q.cluster_component(c, k - 1) };
                let src = if k == 0 {
                    &parts.clusters[c].mean[..]
                } else {
                    let vpt = q.values_per_texel();
                    &parts.clusters[c].components[(k - 1) * vpt..k * vpt]
                };
                let qv = crate::snorm8::quantise_vector(src, curve);
                assert_eq!(v, &qv.decoded()[..], "cluster {c} vector {k}");
                assert_eq!(crate::snorm8::quantise_vector(v, curve), qv);
            }
        }
        assert!(q.cluster_component(1, 0).iter().all(|&x| x == 0.0));
        for (&x, &y) in q.all_coefficients().iter().zip(&parts.coefficients) {
            assert_eq!(x, half::f16::from_f32(y).to_f32());
        }
        for (x, y) in q.lobe_weights().iter().flatten().zip(parts.lobe_weights.iter().flatten()) {
            assert_eq!(*x, half::f16::from_f32(*y).to_f32());
        }
        // Building again from the model's own parts changes nothing.
        assert_eq!(Spmm::from_parts(q.clone().into_parts()).unwrap(), q);
        // Weight edits stay in f16.
        let mut e = q.clone();
        e.scale_weights(|_| [1.1, 0.3, 1.0]);
        e.validate().unwrap();
        // Values that f16 cannot hold, and a non-finite value that quantisation would hide.
        let mut big = q.clone().into_parts();
        big.coefficients[0] = -1e6;
        let e = Spmm::from_parts(big).unwrap_err().to_string();
        assert!(e.contains("outside the f16 range"), "{e}");
        let mut big = q.clone().into_parts();
        big.lobe_weights[0][1] = 70_000.0;
        let e = Spmm::from_parts(big).unwrap_err().to_string();
        assert!(e.contains("lobe weight value 1 = 70000 is outside the f16 range"), "{e}");
        let mut e = q.clone();
        e.scale_weights(|_| [1e9, 1.0, 1.0]);
        e.validate().unwrap();
        let mut nan = q.clone().into_parts();
        nan.clusters[0].components[3] = f32::NAN;
        let e = Spmm::from_parts(nan).unwrap_err().to_string();
        assert!(e.contains("not finite"), "{e}");
        let mut huge = q.into_parts();
        huge.clusters[0].mean[0] = 1e35;
        assert!(Spmm::from_parts(huge).is_err());
    }

    #[test]
    fn precisions_parse_from_their_names() {
        for p in [
            BasisPrecision::F32,
            BasisPrecision::F16,
            BasisPrecision::Snorm8,
            BasisPrecision::Snorm8Sq,
        ] {
            assert_eq!(p.name().parse::<BasisPrecision>().unwrap(), p);
        }
        assert_eq!("u8".parse::<BasisPrecision>().unwrap(), BasisPrecision::Snorm8);
        assert_eq!("u8sq".parse::<BasisPrecision>().unwrap(), BasisPrecision::Snorm8Sq);
        assert!("f8".parse::<BasisPrecision>().is_err());
        for p in [TexelPrecision::F32, TexelPrecision::F16] {
            assert_eq!(p.name().parse::<TexelPrecision>().unwrap(), p);
        }
        assert!("u8".parse::<TexelPrecision>().is_err());
        assert_eq!((BasisPrecision::Snorm8.bytes(), BasisPrecision::Snorm8.scale_bytes()), (1, 4));
        assert_eq!(BasisPrecision::F16.scale_bytes(), 0);
    }

    #[test]
    fn invalid_parts_are_rejected() {
        let base = model().into_parts();
        type Edit = Box<dyn Fn(&mut SpmmParts)>;
        let cases: Vec<(&str, Edit)> = vec![
            ("cluster id", Box::new(|p| p.cluster_ids[0] = 3)),
            (
                "lobe index",
                Box::new(|p| {
                    let t = p.lobe_counts.iter().position(|&m| m > 0).unwrap();
                    let i: usize = p.lobe_counts[..t].iter().map(|&m| m as usize).sum();
                    p.lobe_indices[i] = 60_000;
                }),
            ),
            ("negative weight", Box::new(|p| p.lobe_weights[0][1] = -0.1)),
            ("NaN weight", Box::new(|p| p.lobe_weights[0][0] = f32::NAN)),
            ("NaN coefficient", Box::new(|p| p.coefficients[3] = f32::NAN)),
            ("infinite basis", Box::new(|p| p.clusters[1].components[2] = f32::INFINITY)),
            (
                "coefficient count",
                Box::new(|p| {
                    p.coefficients.pop();
                }),
            ),
            ("lobe count", Box::new(|p| p.lobe_counts[0] += 1)),
            (
                "mean length",
                Box::new(|p| {
                    p.clusters[0].mean.push(0.0);
                }),
            ),
            ("no clusters", Box::new(|p| p.clusters.clear())),
            ("zero width", Box::new(|p| p.width = 0)),
            ("bad lobe param", Box::new(|p| p.clusters[0].lobes[0].params[2] = 1e9)),
            ("bad frame", Box::new(|p| p.clusters[0].lobes[0].frame.x = Vec3::new(2.0, 0.0, 0.0))),
            ("NaN tile", Box::new(|p| p.meta.tile_mm = f32::NAN)),
        ];
        for (name, f) in cases {
            let mut p = base.clone();
            f(&mut p);
            assert!(Spmm::from_parts(p).is_err(), "{name} accepted");
        }
    }

    #[test]
    fn editing_lobes_and_weights_changes_the_evaluation() {
        let mut m = model();
        let t = (0..m.texel_count()).find(|&t| m.lobe_count(t) > 0).unwrap();
        let mut before = vec![0f32; m.values_per_texel()];
        m.eval_texel_captured(t, None, &mut before);
        let model = m.lobes_of(t).next().unwrap().0.model;
        m.scale_model_weights(model, [2.0, 2.0, 2.0]);
        let mut after = vec![0f32; m.values_per_texel()];
        m.eval_texel_captured(t, None, &mut after);
        assert!(before.iter().zip(&after).any(|(a, b)| a != b));
        // Editing a lobe drops the tabulated dictionary.
        let c = m.cluster_of(t);
        for lobe in m.cluster_lobes_mut(c) {
            *lobe = Lobe::with_tilt(LobeModel::Lambertian, [0.0; 3], 0.0, 0.0);
        }
        m.validate().unwrap();
        m.eval_texel_captured(t, None, &mut after);
        for v in 0..m.views().len() {
            for l in 0..m.lights().len() {
                let e = m.eval_captured(t, v, l, None);
                assert_eq!(after[(v * m.lights().len() + l) * 3], e[0]);
            }
        }
        m.weights_mut(t)[0] = [-1.0, 0.0, 0.0];
        assert!(m.validate().is_err());
    }
}
