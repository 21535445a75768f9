//! How the residual basis is stored on the GPU ([`GpuBasis`], chosen at upload), and the CPU
//! specification of the 8-bit basis: [`quantise_vector`] is the quantisation the packer
//! applies, [`dequantised`] the model whose basis holds exactly the values the GPU decodes (the
//! reference the GPU is tested against). The byte layout is in [`crate::layout`].

use std::str::FromStr;

use velvet_spmm::model::{BasisPrecision, Spmm};

use crate::error::{GpuError, Result};
use crate::layout::BasisFormat;

/// Which residual basis the GPU holds.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum GpuBasis {
    /// The model's own precision (f16 or f32, as stored in the `.spmm` file).
    #[default]
    Stored,
    /// snorm8 with one scale per cluster and vector ([`BasisFormat::Snorm8`]).
    Snorm8,
}

impl GpuBasis {
    /// The command-line name: `stored` or `u8`.
    pub fn name(self) -> &'static str {
        match self {
            GpuBasis::Stored => "stored",
            GpuBasis::Snorm8 => "u8",
        }
    }

    /// The GPU format of a basis stored at `precision`.
    pub fn format(self, precision: BasisPrecision) -> BasisFormat {
        match (self, precision) {
            (GpuBasis::Snorm8, _) => BasisFormat::Snorm8,
            (GpuBasis::Stored, BasisPrecision::F16) => BasisFormat::F16,
            (GpuBasis::Stored, BasisPrecision::F32) => BasisFormat::F32,
        }
    }
}

impl FromStr for GpuBasis {
    type Err = GpuError;

    /// `stored`, or `u8` (also `snorm8`).
    fn from_str(s: &str) -> Result<GpuBasis> {
        match s {
            "stored" => Ok(GpuBasis::Stored),
            "u8" | "snorm8" => Ok(GpuBasis::Snorm8),
            other => {
                Err(GpuError::Invalid(format!("GPU basis `{other}`: expected `stored` or `u8`")))
            }
        }
    }
}

/// One basis vector quantised to snorm8: entry i decodes to [`decode`]`(codes[i], scale)`.
#[derive(Clone, Debug, PartialEq)]
pub struct QuantisedVector {
    /// `max |v|` (0 for a zero vector).
    pub scale: f32,
    /// `round(127 v / scale)`, in -127..=127 (0 for a zero vector).
    pub codes: Vec<i8>,
}

/// Quantises `v` (all entries finite) with one scale `s = max |v|`: code `round(127 v / s)`,
/// so `|v - decode(code, s)| <= s / 254` up to float rounding.
pub fn quantise_vector(v: &[f32]) -> QuantisedVector {
    let scale = v.iter().fold(0f32, |m, x| m.max(x.abs()));
    let codes = if scale > 0.0 {
        v.iter().map(|&x| (127.0 * x / scale).round().clamp(-127.0, 127.0) as i8).collect()
    } else {
        vec![0; v.len()]
    };
    QuantisedVector { scale, codes }
}

/// The value the GPU decodes from `code` at `scale`: WGSL `unpack4x8snorm` gives `code / 127`,
/// which the taps weight with the coefficient times `scale`.
pub fn decode(code: i8, scale: f32) -> f32 {
    scale * (code as f32 / 127.0)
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
    out.fill(0);
    for k in 0..k1 {
        for ch in 0..3 {
            let j = 3 * k + ch;
            out[j / 4] |= byte(code(k, ch)) << (8 * (j % 4));
        }
    }
}

/// Per cluster, the quantised K + 1 vectors of `model`'s basis (mean first).
pub fn quantise_basis(model: &Spmm) -> Vec<Vec<QuantisedVector>> {
    (0..model.n_clusters())
        .map(|c| {
            (0..=model.components())
                .map(|k| {
                    quantise_vector(if k == 0 {
                        model.cluster_mean(c)
                    } else {
                        model.cluster_component(c, k - 1)
                    })
                })
                .collect()
        })
        .collect()
}

/// `model` with its residual basis replaced by what the GPU decodes from the 8-bit basis, as
/// f32 (every other part unchanged): `velvet_spmm`'s CPU evaluation of it is what the GPU
/// computes with [`GpuBasis::Snorm8`], up to float rounding.
///
/// # Errors
/// When the rebuilt model does not validate (it always should).
pub fn dequantised(model: &Spmm) -> Result<Spmm> {
    let q = quantise_basis(model);
    let mut parts = model.clone().into_parts();
    let dec =
        |v: &QuantisedVector| -> Vec<f32> { v.codes.iter().map(|&c| decode(c, v.scale)).collect() };
    for (cluster, vectors) in parts.clusters.iter_mut().zip(&q) {
        cluster.mean = dec(&vectors[0]);
        cluster.components = vectors[1..].iter().flat_map(dec).collect();
    }
    parts.basis_precision = BasisPrecision::F32;
    Spmm::from_parts(parts).map_err(|e| GpuError::Invalid(format!("dequantised 8-bit basis: {e}")))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::layout::basis_pair_words;
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64Mcg;

    #[test]
    fn quantisation_error_is_within_half_a_step() {
        let mut rng = Pcg64Mcg::seed_from_u64(5);
        for trial in 0..200 {
            let n = rng.random_range(1..300);
            let mag: f32 = 10f32.powf(rng.random_range(-6.0..2.0));
            let v: Vec<f32> = (0..n).map(|_| mag * rng.random_range(-1.0f32..1.0)).collect();
            let q = quantise_vector(&v);
            let max = v.iter().fold(0f32, |m, x| m.max(x.abs()));
            assert_eq!(q.scale, max);
            for (x, &c) in v.iter().zip(&q.codes) {
                let err = (x - decode(c, q.scale)).abs();
                // Half a step, plus a few ulps of the division, rounding and decoding.
                let bound = q.scale / 254.0 + 4.0 * f32::EPSILON * q.scale;
                assert!(err <= bound, "trial {trial}: {x} -> {c}: error {err:e} > {bound:e}");
                assert!((-127..=127).contains(&c));
            }
            // The largest entry decodes exactly to itself.
            let i = v.iter().position(|x| x.abs() == max).unwrap();
            assert_eq!(decode(q.codes[i], q.scale).abs(), max);
        }
    }

    #[test]
    fn a_zero_vector_quantises_to_zero() {
        let q = quantise_vector(&[0.0; 17]);
        assert_eq!(q.scale, 0.0);
        assert!(q.codes.iter().all(|&c| c == 0));
        assert!(q.codes.iter().all(|&c| decode(c, q.scale) == 0.0));
        let q = quantise_vector(&[-0.0, 0.0]);
        assert_eq!((q.scale, q.codes), (0.0, vec![0, 0]));
    }

    /// Unpacks byte `j` of a pair as WGSL `unpack4x8snorm` does (`max(code / 127, -1)`).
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
        for b in [GpuBasis::Stored, GpuBasis::Snorm8] {
            assert_eq!(b.name().parse::<GpuBasis>().unwrap(), b);
        }
        assert!("f8".parse::<GpuBasis>().is_err());
        assert_eq!(GpuBasis::Stored.format(BasisPrecision::F16), BasisFormat::F16);
        assert_eq!(GpuBasis::Stored.format(BasisPrecision::F32), BasisFormat::F32);
        assert_eq!(GpuBasis::Snorm8.format(BasisPrecision::F32), BasisFormat::Snorm8);
    }
}
