//! The 8-bit (snorm8) residual basis: one f32 scale per basis vector and one signed byte per
//! value, on one of two curves ([`Curve`]). [`quantise_vector`] is the quantisation (used by
//! the `.spmm` format's [`crate::model::BasisPrecision::Snorm8`] and
//! [`crate::model::BasisPrecision::Snorm8Sq`] bases and by the GPU packer of `velvet-gpu`),
//! [`Curve::decode`] the value a code stands for (what WGSL `unpack4x8snorm`, squared with its
//! sign for [`Curve::Square`], times the scale gives).
//!
//! A vector `v` gets the scale `s = max |v|`. On the linear curve code `c` in -127..=127
//! stands for `s u` with `u = c / 127`: codes `round(127 v / s)`, every value within `s / 254`
//! of its decoded value. On the square curve it stands for `s u |u|`: the steps are
//! `s (2 |c| + 1) / 127^2`, fine near zero and coarse near the peak, so the quantisation error
//! of a value grows with its magnitude (about `s |x|` rather than `s^2`, squared). A residual
//! basis vector is mostly small values with a few large ones (a highlight's peak sets the
//! scale), so the square curve quantises it several times more finely where its energy is; the
//! codes are the nearest of the 255 decoded values. On both curves the largest value is exact.
//! Vectors whose largest magnitude is below [`MIN_SCALE`] quantise to zero (scale 0, every
//! code 0); for scales from [`MIN_SCALE`] to [`MAX_SCALE`] quantising the decoded values gives
//! back the same scale and codes ([`is_canonical`]), which is what makes a file round trip of
//! an 8-bit model exact.

/// Smallest non-zero scale (2^-100, about 7.9e-31): a vector whose largest magnitude is below
/// it is stored as zero, so that no decoded value is subnormal.
pub const MIN_SCALE: f32 = 7.888_609e-31;
/// Largest scale (2^100, about 1.3e30): `127 v` stays finite for every value of the vector.
pub const MAX_SCALE: f32 = 1.267_650_6e30;
/// The largest code magnitude.
pub const MAX_CODE: i8 = 127;

/// What a code stands for, relative to its vector's scale.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Curve {
    /// `u = code / 127`: uniform steps of `scale / 127`.
    Linear,
    /// `u |u|` with `u = code / 127`: steps growing from `scale / 127^2` near zero to
    /// `scale * 253 / 127^2` at the peak.
    Square,
}

impl Curve {
    /// The value `code` stands for at `scale`: `scale * u` (linear) or `scale * (u * |u|)`
    /// (square), `u = code / 127` (WGSL `unpack4x8snorm` gives `u`; the GPU squares it with
    /// its sign for the square curve and weights it with the scale).
    #[inline]
    pub fn decode(self, code: i8, scale: f32) -> f32 {
        let u = code as f32 / 127.0;
        match self {
            Curve::Linear => scale * u,
            Curve::Square => scale * (u * u.abs()),
        }
    }

    /// The code of `x` at `scale` (`scale >= |x|`, `scale >= MIN_SCALE`): the nearest decoded
    /// value (the smaller magnitude on a tie).
    fn code(self, x: f32, scale: f32) -> i8 {
        match self {
            Curve::Linear => (127.0 * x / scale).round().clamp(-127.0, 127.0) as i8,
            Curve::Square => {
                let a = x.abs();
                let t = (127.0 * (a / scale).sqrt()).floor().clamp(0.0, 127.0) as i8;
                // The float square root may land one code off; the nearest is among these,
                // in ascending order, so a tie keeps the smaller.
                let mut best = (f32::INFINITY, 0i8);
                for c in [(t - 1).max(0), t, t.saturating_add(1)] {
                    let e = (self.decode(c, scale) - a).abs();
                    if e < best.0 {
                        best = (e, c);
                    }
                }
                if x.is_sign_negative() { -best.1 } else { best.1 }
            }
        }
    }
}

/// One basis vector quantised to snorm8: entry i decodes to
/// `curve.decode(codes[i], scale)` ([`Curve::decode`]).
#[derive(Clone, Debug, PartialEq)]
pub struct QuantisedVector {
    /// `max |v|` (0 for a zero vector, or one below [`MIN_SCALE`]).
    pub scale: f32,
    /// The nearest codes on the curve, in -127..=127 (0 for a zero vector).
    pub codes: Vec<i8>,
    /// The curve the codes are on.
    pub curve: Curve,
}

impl QuantisedVector {
    /// The decoded values, [`Curve::decode`] of every code.
    pub fn decoded(&self) -> Vec<f32> {
        self.codes.iter().map(|&c| self.curve.decode(c, self.scale)).collect()
    }
}

/// Quantises `v` (all entries finite) on `curve` with one scale `s = max |v|`: each code is
/// that of the nearest decoded value (linear: `round(127 v / s)`, so
/// `|v - decode| <= s / 254` up to float rounding). A vector whose largest magnitude is below
/// [`MIN_SCALE`] gives scale 0 and zero codes.
pub fn quantise_vector(v: &[f32], curve: Curve) -> QuantisedVector {
    let scale = v.iter().fold(0f32, |m, x| m.max(x.abs()));
    if scale >= MIN_SCALE {
        let codes = v.iter().map(|&x| curve.code(x, scale)).collect();
        QuantisedVector { scale, codes, curve }
    } else {
        QuantisedVector { scale: 0.0, codes: vec![0; v.len()], curve }
    }
}

/// Rounds `v` in place to the values its quantisation on `curve` decodes to.
pub fn round_vector(v: &mut [f32], curve: Curve) {
    let q = quantise_vector(v, curve);
    for (x, &c) in v.iter_mut().zip(&q.codes) {
        *x = curve.decode(c, q.scale);
    }
}

/// Whether `scale` and `codes` are what [`quantise_vector`] on `curve` gives for their own
/// decoded values (bit for bit): the form every stored snorm8 vector must have. True exactly
/// when the scale is 0 with every code 0, or the scale lies in [[`MIN_SCALE`], [`MAX_SCALE`]],
/// every code in -127..=127 and at least one at +-127.
pub fn is_canonical(scale: f32, codes: &[i8], curve: Curve) -> bool {
    let decoded: Vec<f32> = codes.iter().map(|&c| curve.decode(c, scale)).collect();
    let q = quantise_vector(&decoded, curve);
    scale.is_finite()
        && scale <= MAX_SCALE
        && q.scale.to_bits() == scale.to_bits()
        && q.codes == codes
}

/// Whether the values `v` are exactly what their own quantisation on `curve` decodes to (the
/// values an 8-bit model holds in memory), with a scale of at most [`MAX_SCALE`].
pub fn represents(v: &[f32], curve: Curve) -> bool {
    let q = quantise_vector(v, curve);
    q.scale <= MAX_SCALE && v.iter().zip(&q.codes).all(|(&x, &c)| curve.decode(c, q.scale) == x)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64Mcg;

    const CURVES: [Curve; 2] = [Curve::Linear, Curve::Square];

    #[test]
    fn limits_are_the_powers_of_two_they_claim() {
        assert_eq!(MIN_SCALE, 2f32.powi(-100));
        assert_eq!(MAX_SCALE, 2f32.powi(100));
    }

    #[test]
    fn the_curves_decode_as_their_formulas() {
        assert_eq!(Curve::Linear.decode(127, 3.0), 3.0);
        assert_eq!(Curve::Square.decode(127, 3.0), 3.0);
        assert_eq!(Curve::Square.decode(-127, 3.0), -3.0);
        assert_eq!(Curve::Linear.decode(0, 3.0), 0.0);
        assert_eq!(Curve::Square.decode(0, 3.0), 0.0);
        for c in -127i8..=127 {
            let u = c as f64 / 127.0;
            let (lin, sq) =
                (Curve::Linear.decode(c, 2.5) as f64, Curve::Square.decode(c, 2.5) as f64);
            assert!((lin - 2.5 * u).abs() <= 1e-6, "{c}");
            assert!((sq - 2.5 * u * u.abs()).abs() <= 1e-6, "{c}");
        }
        // Monotone, so distinct codes decode to distinct values.
        for curve in CURVES {
            for c in -127i8..127 {
                assert!(curve.decode(c, 1.0) < curve.decode(c + 1, 1.0), "{curve:?} {c}");
            }
        }
    }

    #[test]
    fn codes_are_the_nearest_of_all_255_within_half_a_step_and_keep_the_largest_value() {
        let mut rng = Pcg64Mcg::seed_from_u64(5);
        for curve in CURVES {
            for trial in 0..300 {
                let n = rng.random_range(1..300);
                let mag: f32 = 10f32.powf(rng.random_range(-28.0..28.0));
                let v: Vec<f32> = (0..n).map(|_| mag * rng.random_range(-1.0f32..1.0)).collect();
                let q = quantise_vector(&v, curve);
                let s = q.scale;
                assert_eq!(s, v.iter().fold(0f32, |m, x| m.max(x.abs())));
                for (&x, &c) in v.iter().zip(&q.codes) {
                    assert!((-127..=127).contains(&c));
                    let err = (x - curve.decode(c, s)).abs();
                    // Brute force over every code.
                    let best = (-127i8..=127)
                        .map(|b| (x - curve.decode(b, s)).abs())
                        .fold(f32::INFINITY, f32::min);
                    assert!(err <= best, "{curve:?} trial {trial}: {x} -> {c}: {err:e} > {best:e}");
                    // Half the step from |c| to the next code, whichever side x lies on.
                    let step = match curve {
                        Curve::Linear => s / 127.0,
                        Curve::Square => s * (2.0 * c.unsigned_abs() as f32 + 1.0) / 16129.0,
                    };
                    let bound = 0.5 * step + 4.0 * f32::EPSILON * s;
                    assert!(err <= bound, "{curve:?} {trial}: {x} -> {c}: {err:e} > {bound:e}");
                }
                let i = v.iter().position(|x| x.abs() == s).unwrap();
                assert_eq!(curve.decode(q.codes[i], s).abs(), s);
            }
        }
    }

    #[test]
    fn the_square_curve_quantises_peaked_vectors_more_finely() {
        // Gaussian values (Box-Muller) and the same with a few peaks 30 times larger, as a
        // highlight puts in a residual vector: the squared error of the square curve is below
        // the linear one's, by far with the peaks.
        let mut rng = Pcg64Mcg::seed_from_u64(9);
        let gauss = |rng: &mut Pcg64Mcg| {
            let (a, b): (f32, f32) = (rng.random_range(1e-7..1.0), rng.random_range(0.0..1.0));
            (-2.0 * a.ln()).sqrt() * (std::f32::consts::TAU * b).cos()
        };
        let mut v: Vec<f32> = (0..20_000).map(|_| gauss(&mut rng)).collect();
        let sq_err = |v: &[f32], curve| {
            let q = quantise_vector(v, curve);
            v.iter().zip(q.decoded()).map(|(a, b)| ((a - b) as f64).powi(2)).sum::<f64>()
        };
        let ratio = sq_err(&v, Curve::Square) / sq_err(&v, Curve::Linear);
        assert!(ratio < 0.9, "gaussian: square / linear squared error {ratio}");
        for i in 0..20 {
            v[i * 997] = 30.0 * (1.0 + gauss(&mut rng).abs());
        }
        let ratio = sq_err(&v, Curve::Square) / sq_err(&v, Curve::Linear);
        assert!(ratio < 0.1, "peaked: square / linear squared error {ratio}");
    }

    #[test]
    fn decoded_values_quantise_back_to_the_same_codes_and_scale() {
        // Every code at scales spread over the whole range: decoding then quantising again is
        // the identity, and rounding decoded values changes nothing.
        let mut rng = Pcg64Mcg::seed_from_u64(11);
        let codes: Vec<i8> = (-127..=127).collect();
        let mut scales = vec![MIN_SCALE, MAX_SCALE, 1.0, 0.5, 127.0, 1.0 / 127.0];
        scales.extend((0..5_000).map(|_| 2f32.powf(rng.random_range(-100.0..100.0))));
        for curve in CURVES {
            for &s in &scales {
                let s = s.clamp(MIN_SCALE, MAX_SCALE);
                for shift in [0usize, 17, 100] {
                    let mut c = codes.clone();
                    c.rotate_left(shift);
                    let q = QuantisedVector { scale: s, codes: c, curve };
                    assert!(is_canonical(q.scale, &q.codes, curve), "{curve:?} scale {s:e}");
                    let d = q.decoded();
                    assert_eq!(quantise_vector(&d, curve), q, "{curve:?} scale {s:e}");
                    assert!(represents(&d, curve), "{curve:?} scale {s:e}");
                    let mut r = d.clone();
                    round_vector(&mut r, curve);
                    assert_eq!(
                        r.iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
                        d.iter().map(|x| x.to_bits()).collect::<Vec<_>>()
                    );
                }
            }
            // Random vectors: once rounded, they are a fixed point.
            for _ in 0..500 {
                let mag: f32 = 10f32.powf(rng.random_range(-29.0..29.0));
                let mut v: Vec<f32> =
                    (0..50).map(|_| mag * rng.random_range(-1.0f32..1.0)).collect();
                round_vector(&mut v, curve);
                assert!(represents(&v, curve));
                let q = quantise_vector(&v, curve);
                assert!(is_canonical(q.scale, &q.codes, curve));
            }
        }
        // The two curves hold different values: a linear vector is not a square one.
        let lin = QuantisedVector { scale: 1.0, codes: vec![127, 64], curve: Curve::Linear };
        assert!(!represents(&lin.decoded(), Curve::Square));
    }

    #[test]
    fn non_canonical_encodings_are_recognised() {
        for curve in CURVES {
            assert!(is_canonical(0.0, &[0, 0, 0], curve));
            assert!(is_canonical(0.25, &[0, -127, 5], curve));
            assert!(!is_canonical(0.25, &[0, 100, 5], curve), "no code at +-127");
            assert!(!is_canonical(0.0, &[0, 127], curve), "codes with a zero scale");
            assert!(!is_canonical(0.25, &[0, 0], curve), "a scale with zero codes");
            assert!(!is_canonical(-0.25, &[127], curve), "negative scale");
            assert!(!is_canonical(-0.0, &[0], curve), "negative zero scale");
            assert!(!is_canonical(f32::NAN, &[127], curve));
            assert!(!is_canonical(f32::INFINITY, &[127], curve));
            assert!(!is_canonical(1e-35, &[127], curve), "scale below the smallest");
            assert!(!is_canonical(1e35, &[127], curve), "scale above the largest");
            assert!(!is_canonical(1.0, &[-128, 127], curve), "code -128");
        }
    }

    #[test]
    fn tiny_vectors_quantise_to_zero() {
        for curve in CURVES {
            let q = quantise_vector(&[0.0; 17], curve);
            assert_eq!((q.scale, q.codes.iter().all(|&c| c == 0)), (0.0, true));
            let q = quantise_vector(&[-0.0, 0.0], curve);
            assert_eq!((q.scale, q.codes), (0.0, vec![0, 0]));
            let q = quantise_vector(&[1e-32, -3e-31], curve);
            assert_eq!((q.scale, q.codes), (0.0, vec![0, 0]));
            assert!(!represents(&[1e-32, 0.0], curve));
            assert!(represents(&[0.0, -0.0], curve));
            assert!(!represents(&[1e31, 1.0], curve), "scale above the largest");
        }
    }
}
