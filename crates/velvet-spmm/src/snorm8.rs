//! The 8-bit (snorm8) residual basis: one f32 scale per basis vector and one signed byte per
//! value. [`quantise_vector`] is the quantisation (used by the `.spmm` format's
//! [`crate::model::BasisPrecision::Snorm8`] and by the GPU packer of `velvet-gpu`), [`decode`]
//! the value a code stands for (what WGSL `unpack4x8snorm` times the scale gives).
//!
//! A vector `v` gets the scale `s = max |v|` and codes `round(127 v / s)` in -127..=127, so
//! every value is within `s / 254` of its decoded value `s * (code / 127)`, and the largest
//! one is exact. Vectors whose largest magnitude is below [`MIN_SCALE`] quantise to zero
//! (scale 0, every code 0); for scales from [`MIN_SCALE`] to [`MAX_SCALE`] quantising the
//! decoded values gives back the same scale and codes ([`is_canonical`]), which is what makes
//! a file round trip of an snorm8 model exact.

/// Smallest non-zero scale (2^-100, about 7.9e-31): a vector whose largest magnitude is below
/// it is stored as zero, so that no decoded value is subnormal.
pub const MIN_SCALE: f32 = 7.888_609e-31;
/// Largest scale (2^100, about 1.3e30): `127 v` stays finite for every value of the vector.
pub const MAX_SCALE: f32 = 1.267_650_6e30;
/// The largest code magnitude.
pub const MAX_CODE: i8 = 127;

/// One basis vector quantised to snorm8: entry i decodes to [`decode`]`(codes[i], scale)`.
#[derive(Clone, Debug, PartialEq)]
pub struct QuantisedVector {
    /// `max |v|` (0 for a zero vector, or one below [`MIN_SCALE`]).
    pub scale: f32,
    /// `round(127 v / scale)`, in -127..=127 (0 for a zero vector).
    pub codes: Vec<i8>,
}

impl QuantisedVector {
    /// The decoded values, [`decode`] of every code.
    pub fn decoded(&self) -> Vec<f32> {
        self.codes.iter().map(|&c| decode(c, self.scale)).collect()
    }
}

/// Quantises `v` (all entries finite) with one scale `s = max |v|`: code `round(127 v / s)`,
/// so `|v - decode(code, s)| <= s / 254` up to float rounding. A vector whose largest
/// magnitude is below [`MIN_SCALE`] gives scale 0 and zero codes.
pub fn quantise_vector(v: &[f32]) -> QuantisedVector {
    let scale = v.iter().fold(0f32, |m, x| m.max(x.abs()));
    if scale >= MIN_SCALE {
        let codes =
            v.iter().map(|&x| (127.0 * x / scale).round().clamp(-127.0, 127.0) as i8).collect();
        QuantisedVector { scale, codes }
    } else {
        QuantisedVector { scale: 0.0, codes: vec![0; v.len()] }
    }
}

/// The value `code` stands for at `scale`: `scale * (code / 127)` (WGSL `unpack4x8snorm` gives
/// `code / 127`, which the GPU weights with the scale).
#[inline]
pub fn decode(code: i8, scale: f32) -> f32 {
    scale * (code as f32 / 127.0)
}

/// Rounds `v` in place to the values its quantisation decodes to.
pub fn round_vector(v: &mut [f32]) {
    let q = quantise_vector(v);
    for (x, &c) in v.iter_mut().zip(&q.codes) {
        *x = decode(c, q.scale);
    }
}

/// Whether `scale` and `codes` are what [`quantise_vector`] gives for their own decoded values
/// (bit for bit): the form every stored snorm8 vector must have. True exactly when the scale is
/// 0 with every code 0, or the scale lies in [[`MIN_SCALE`], [`MAX_SCALE`]], every code in
/// -127..=127 and at least one at +-127.
pub fn is_canonical(scale: f32, codes: &[i8]) -> bool {
    let q = quantise_vector(&codes.iter().map(|&c| decode(c, scale)).collect::<Vec<_>>());
    scale.is_finite()
        && scale <= MAX_SCALE
        && q.scale.to_bits() == scale.to_bits()
        && q.codes == codes
}

/// Whether the values `v` are exactly what their own quantisation decodes to (the values an
/// snorm8 model holds in memory), with a scale of at most [`MAX_SCALE`].
pub fn represents(v: &[f32]) -> bool {
    let q = quantise_vector(v);
    q.scale <= MAX_SCALE && v.iter().zip(&q.codes).all(|(&x, &c)| decode(c, q.scale) == x)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64Mcg;

    #[test]
    fn limits_are_the_powers_of_two_they_claim() {
        assert_eq!(MIN_SCALE, 2f32.powi(-100));
        assert_eq!(MAX_SCALE, 2f32.powi(100));
    }

    #[test]
    fn quantisation_is_within_half_a_step_and_keeps_the_largest_value() {
        let mut rng = Pcg64Mcg::seed_from_u64(5);
        for trial in 0..300 {
            let n = rng.random_range(1..300);
            let mag: f32 = 10f32.powf(rng.random_range(-28.0..28.0));
            let v: Vec<f32> = (0..n).map(|_| mag * rng.random_range(-1.0f32..1.0)).collect();
            let q = quantise_vector(&v);
            let max = v.iter().fold(0f32, |m, x| m.max(x.abs()));
            assert_eq!(q.scale, max);
            for (x, &c) in v.iter().zip(&q.codes) {
                let err = (x - decode(c, q.scale)).abs();
                let bound = q.scale / 254.0 + 4.0 * f32::EPSILON * q.scale;
                assert!(err <= bound, "trial {trial}: {x} -> {c}: error {err:e} > {bound:e}");
                assert!((-127..=127).contains(&c));
            }
            let i = v.iter().position(|x| x.abs() == max).unwrap();
            assert_eq!(decode(q.codes[i], q.scale).abs(), max);
        }
    }

    #[test]
    fn decoded_values_quantise_back_to_the_same_codes_and_scale() {
        // Every code at scales spread over the whole range: decoding then quantising again is
        // the identity, and rounding decoded values changes nothing.
        let mut rng = Pcg64Mcg::seed_from_u64(11);
        let codes: Vec<i8> = (-127..=127).collect();
        let mut scales = vec![MIN_SCALE, MAX_SCALE, 1.0, 0.5, 127.0, 1.0 / 127.0];
        scales.extend((0..20_000).map(|_| 2f32.powf(rng.random_range(-100.0..100.0))));
        for &s in &scales {
            let s = s.clamp(MIN_SCALE, MAX_SCALE);
            for shift in [0usize, 17, 100] {
                let mut c = codes.clone();
                c.rotate_left(shift);
                let q = QuantisedVector { scale: s, codes: c };
                assert!(is_canonical(q.scale, &q.codes), "scale {s:e}");
                let d = q.decoded();
                assert_eq!(quantise_vector(&d), q, "scale {s:e}");
                assert!(represents(&d), "scale {s:e}");
                let mut r = d.clone();
                round_vector(&mut r);
                assert_eq!(
                    r.iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
                    d.iter().map(|x| x.to_bits()).collect::<Vec<_>>()
                );
            }
        }
        // Random vectors: once rounded, they are a fixed point.
        for _ in 0..500 {
            let mag: f32 = 10f32.powf(rng.random_range(-29.0..29.0));
            let mut v: Vec<f32> = (0..50).map(|_| mag * rng.random_range(-1.0f32..1.0)).collect();
            round_vector(&mut v);
            assert!(represents(&v));
            let q = quantise_vector(&v);
            assert!(is_canonical(q.scale, &q.codes));
        }
    }

    #[test]
    fn non_canonical_encodings_are_recognised() {
        assert!(is_canonical(0.0, &[0, 0, 0]));
        assert!(is_canonical(0.25, &[0, -127, 5]));
        assert!(!is_canonical(0.25, &[0, 100, 5]), "no code at +-127");
        assert!(!is_canonical(0.0, &[0, 127]), "codes with a zero scale");
        assert!(!is_canonical(0.25, &[0, 0]), "a scale with zero codes");
        assert!(!is_canonical(-0.25, &[127]), "negative scale");
        assert!(!is_canonical(-0.0, &[0]), "negative zero scale");
        assert!(!is_canonical(f32::NAN, &[127]));
        assert!(!is_canonical(f32::INFINITY, &[127]));
        assert!(!is_canonical(1e-35, &[127]), "scale below the smallest");
        assert!(!is_canonical(1e35, &[127]), "scale above the largest");
        assert!(!is_canonical(1.0, &[-128, 127]), "code -128");
    }

    #[test]
    fn tiny_vectors_quantise_to_zero() {
        let q = quantise_vector(&[0.0; 17]);
        assert_eq!((q.scale, q.codes.iter().all(|&c| c == 0)), (0.0, true));
        let q = quantise_vector(&[-0.0, 0.0]);
        assert_eq!((q.scale, q.codes), (0.0, vec![0, 0]));
        let q = quantise_vector(&[1e-32, -3e-31]);
        assert_eq!((q.scale, q.codes), (0.0, vec![0, 0]));
        assert!(!represents(&[1e-32, 0.0]));
        assert!(represents(&[0.0, -0.0]));
        assert!(!represents(&[1e31, 1.0]), "scale above the largest");
    }
}
