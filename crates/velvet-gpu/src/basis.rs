//! How the residual basis is stored on the GPU ([`GpuBasis`], chosen at upload), and the CPU
//! specification of the 8-bit basis: [`quantise_vector`] is the quantisation the packer
//! applies (the one of `velvet_spmm::snorm8`, which the `.spmm` format's snorm8 bases use too),
//! [`dequantised`] the model whose basis holds exactly the values the GPU decodes (the
//! reference the GPU is tested against). A model stored with an snorm8 basis already holds the
//! decoded values: quantising them again gives back its stored codes and scales, so it packs
//! as [`BasisFormat::Snorm8`] with [`GpuBasis::Stored`] and is its own reference. The byte
//! layout is in [`crate::layout`].

use std::str::FromStr;

use velvet_spmm::model::{BasisPrecision, ResidualLayout, Spmm, TexelPrecision};
pub use velvet_spmm::snorm8::{Curve, QuantisedVector, quantise_vector};

use crate::error::{GpuError, Result};
use crate::layout::BasisFormat;

/// Which residual basis the GPU holds.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum GpuBasis {
    /// The model's own precision (f16, f32 or snorm8, as stored in the `.spmm` file).
    #[default]
    Stored,
    /// snorm8 with one scale per cluster and vector on the linear curve
    /// ([`BasisFormat::Snorm8`]).
    Snorm8,
    /// The same on the square curve ([`BasisFormat::Snorm8Sq`]).
    Snorm8Sq,
}

impl GpuBasis {
    /// The command-line name: `stored`, `u8` or `u8sq`.
    pub fn name(self) -> &'static str {
        match self {
            GpuBasis::Stored => "stored",
            GpuBasis::Snorm8 => "u8",
            GpuBasis::Snorm8Sq => "u8sq",
        }
    }

    /// The GPU format of a basis stored at `precision`.
    pub fn format(self, precision: BasisPrecision) -> BasisFormat {
        match (self, precision) {
            (GpuBasis::Snorm8, _) => BasisFormat::Snorm8,
            (GpuBasis::Snorm8Sq, _) => BasisFormat::Snorm8Sq,
            (GpuBasis::Stored, BasisPrecision::F16) => BasisFormat::F16,
            (GpuBasis::Stored, BasisPrecision::F32) => BasisFormat::F32,
            (GpuBasis::Stored, BasisPrecision::Snorm8) => BasisFormat::Snorm8,
            (GpuBasis::Stored, BasisPrecision::Snorm8Sq) => BasisFormat::Snorm8Sq,
        }
    }
}

impl FromStr for GpuBasis {
    type Err = GpuError;

    /// `stored`, `u8` (also `snorm8`) or `u8sq` (also `snorm8sq`).
    fn from_str(s: &str) -> Result<GpuBasis> {
        match s {
            "stored" => Ok(GpuBasis::Stored),
            "u8" | "snorm8" => Ok(GpuBasis::Snorm8),
            "u8sq" | "snorm8sq" => Ok(GpuBasis::Snorm8Sq),
            other => Err(GpuError::Invalid(format!(
                "GPU basis `{other}`: expected `stored`, `u8` or `u8sq`"
            ))),
        }
    }
}

/// The snorm8 byte of `code` (two's complement, as `unpack4x8snorm` reads it).
fn byte(code: i8) -> u32 {
    code as u8 as u32
}

/// Packs the K + 1 vectors of one (view, light) pair, vector k channel ch being
/// `code(k, ch)`, into `out` ([`crate::layout::basis_pair_words`]`(k1, Snorm8)` words, zeros
/// beyond the codes): byte `3 k + ch`, 4 bytes per word, low byte first.
///
/// # Panics
/// If `out` has fewer than `ceil(3 k1 / 4)` words.
pub fn pack_snorm8_pair(k1: usize, code: impl Fn(usize, usize) -> i8, out: &mut [u32]) {
    pack_snorm8_bytes(3 * k1, |j| code(j / 3, j % 3), out);
}

/// Packs `n` codes, byte `j` being `code(j)`, into `out` (zeros beyond them): 4 bytes per word,
/// low byte first. The pair of a scalar-layout basis: the mean's 3 codes, then one per
/// component ([`crate::layout::scalar_pair_words`]).
///
/// # Panics
/// If `out` has fewer than `ceil(n / 4)` words.
pub fn pack_snorm8_bytes(n: usize, code: impl Fn(usize) -> i8, out: &mut [u32]) {
    out.fill(0);
    for j in 0..n {
        out[j / 4] |= byte(code(j)) << (8 * (j % 4));
    }
}

/// Per cluster, the K + 1 vectors of `model`'s basis (mean first) quantised on `curve`.
pub fn quantise_basis(model: &Spmm, curve: Curve) -> Vec<Vec<QuantisedVector>> {
    (0..model.n_clusters())
        .map(|c| {
            (0..=model.components())
                .map(|k| {
                    let v = if k == 0 {
                        model.cluster_mean(c)
                    } else {
                        model.cluster_component(c, k - 1)
                    };
                    quantise_vector(v, curve)
                })
                .collect()
        })
        .collect()
}

/// `model` with its residual basis replaced by what the GPU decodes from the 8-bit basis on
/// `curve`, as f32 (every other part unchanged): `velvet_spmm`'s CPU evaluation of it is what
/// the GPU computes with [`GpuBasis::Snorm8`] (linear) or [`GpuBasis::Snorm8Sq`] (square), up
/// to float rounding. For a model stored as snorm8 on the same curve the values are its own.
///
/// # Errors
/// When the rebuilt model does not validate (it always should).
pub fn dequantised(model: &Spmm, curve: Curve) -> Result<Spmm> {
    let q = quantise_basis(model, curve);
    let mut parts = model.clone().into_parts();
    for (cluster, vectors) in parts.clusters.iter_mut().zip(&q) {
        cluster.mean = vectors[0].decoded();
        cluster.components = vectors[1..].iter().flat_map(|v| v.decoded()).collect();
    }
    parts.basis_precision = BasisPrecision::F32;
    Spmm::from_parts(parts).map_err(|e| GpuError::Invalid(format!("dequantised 8-bit basis: {e}")))
}

/// The model whose values are exactly those the GPU decodes for `model` packed under `basis`:
/// the CPU specification the GPU evaluation is tested against. Its basis is the dequantised
/// 8-bit basis where the packer stores one ([`crate::material::gpu_basis_format`]), and for
/// scalar residual components each texel's coefficients are rounded to the 8-bit codes of
/// [`TexelPrecision::Q8`] as the GPU holds them (no change for a q8 model). Otherwise it is
/// `model` itself.
///
/// # Errors
/// When the rebuilt model does not validate (it always should).
pub fn gpu_reference(model: &Spmm, basis: GpuBasis) -> Result<Spmm> {
    let mut m = match crate::material::gpu_basis_format(model, basis).curve() {
        Some(curve) => dequantised(model, curve)?,
        None => model.clone(),
    };
    if m.residual_layout() == ResidualLayout::Scalar && m.components() > 0 {
        let mut parts = m.into_parts();
        let row = parts.components * 3;
        for r in parts.coefficients.chunks_exact_mut(row) {
            TexelPrecision::Q8.round_coefficients(r);
        }
        m = Spmm::from_parts(parts)
            .map_err(|e| GpuError::Invalid(format!("8-bit scalar coefficients: {e}")))?;
    }
    Ok(m)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::layout::basis_pair_words;
    use crate::test_models::small_spmm;

    #[test]
    fn a_stored_snorm8_basis_quantises_back_to_its_own_codes_and_scales() {
        let precisions = [
            (BasisPrecision::Snorm8, BasisFormat::Snorm8),
            (BasisPrecision::Snorm8Sq, BasisFormat::Snorm8Sq),
        ];
        for ((precision, format), k) in
            precisions.into_iter().flat_map(|p| [0, 1, 4, 9].map(|k| (p, k)))
        {
            let curve = precision.curve().unwrap();
            assert_eq!(format.curve(), Some(curve));
            let exact = small_spmm(k, BasisPrecision::F32, TexelPrecision::F32);
            let stored = small_spmm(k, precision, TexelPrecision::F16);
            assert_eq!(GpuBasis::Stored.format(stored.basis_precision()), format);
            // The codes and scales the file stores are those of the original values; the
            // packer quantises the decoded values the model holds and gets them back, bit for
            // bit.
            let from_values = quantise_basis(&exact, curve);
            let again = quantise_basis(&stored, curve);
            assert_eq!(again, from_values, "{precision:?} K {k}");
            for (c, vectors) in again.iter().enumerate() {
                for (j, v) in vectors.iter().enumerate() {
                    let held = if j == 0 {
                        stored.cluster_mean(c)
                    } else {
                        stored.cluster_component(c, j - 1)
                    };
                    let bits = |x: &[f32]| x.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
                    assert_eq!(bits(&v.decoded()), bits(held), "K {k} cluster {c} vector {j}");
                }
            }
            if k > 0 {
                assert_eq!(again[2][1].scale, 0.0);
            }
            // Its dequantised model is the model itself (at f32).
            let d = dequantised(&stored, curve).unwrap();
            assert_eq!(d.residual_basis(), stored.residual_basis());
            assert_eq!(d.all_coefficients(), stored.all_coefficients());
        }
    }

    fn unpack(words: &[u32], j: usize) -> f32 {
        let b = (words[j / 4] >> (8 * (j % 4))) as u8 as i8;
        (b as f32 / 127.0).max(-1.0)
    }

    #[test]
    fn pair_words_match_brute_force_packing() {
        for k1 in 1..=40usize {
            let mut buf = vec![0u32; 64];
            // Codes that are all non-zero, so that the last used word is non-zero.
            let code = |k: usize, ch: usize| {
                (1 + (3 * k + ch) % 120) as i8 * if k.is_multiple_of(2) { 1 } else { -1 }
            };
            pack_snorm8_pair(k1, code, &mut buf);
            let used = buf.iter().rposition(|&w| w != 0).unwrap() + 1;
            let words = basis_pair_words(k1, BasisFormat::Snorm8);
            // The fewest words that hold every byte, rounded up to whole 16-byte loads.
            assert_eq!(used, (3 * k1).div_ceil(4), "K + 1 = {k1}");
            assert_eq!(words, used.next_multiple_of(4), "K + 1 = {k1}");
            assert!(words.is_multiple_of(4) && words >= used && words < used + 4);
            // Every byte where the shader looks for it.
            for k in 0..k1 {
                for ch in 0..3 {
                    assert_eq!(unpack(&buf, 3 * k + ch), code(k, ch) as f32 / 127.0);
                }
            }
            // A pair never writes past its words.
            let mut exact = vec![0u32; words];
            pack_snorm8_pair(k1, code, &mut exact);
            assert_eq!(exact[..], buf[..words]);
        }
        // One 16-byte load up to K = 4, two up to K = 9.
        assert_eq!(basis_pair_words(5, BasisFormat::Snorm8), 4);
        assert_eq!(basis_pair_words(6, BasisFormat::Snorm8), 8);
        assert_eq!(basis_pair_words(10, BasisFormat::Snorm8), 8);
        assert_eq!(basis_pair_words(11, BasisFormat::Snorm8), 12);
    }

    #[test]
    fn names_parse_back() {
        for b in [GpuBasis::Stored, GpuBasis::Snorm8, GpuBasis::Snorm8Sq] {
            assert_eq!(b.name().parse::<GpuBasis>().unwrap(), b);
        }
        assert_eq!(GpuBasis::Snorm8Sq.format(BasisPrecision::F16), BasisFormat::Snorm8Sq);
        assert_eq!(GpuBasis::Stored.format(BasisPrecision::Snorm8Sq), BasisFormat::Snorm8Sq);
        assert_eq!(GpuBasis::Snorm8.format(BasisPrecision::Snorm8Sq), BasisFormat::Snorm8);
        assert!("f8".parse::<GpuBasis>().is_err());
        assert_eq!(GpuBasis::Stored.format(BasisPrecision::F16), BasisFormat::F16);
        assert_eq!(GpuBasis::Stored.format(BasisPrecision::F32), BasisFormat::F32);
        assert_eq!(GpuBasis::Snorm8.format(BasisPrecision::F32), BasisFormat::Snorm8);
        assert_eq!(GpuBasis::Stored.format(BasisPrecision::Snorm8), BasisFormat::Snorm8);
        assert_eq!(GpuBasis::Snorm8.format(BasisPrecision::Snorm8), BasisFormat::Snorm8);
    }
}
