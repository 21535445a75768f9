//! LDR-ꟻLIP, the perceptual difference of two sRGB images (Andersson, Nilsson, Akenine-Möller,
//! Oskarsson, Åström & Fairchild, "FLIP: A Difference Evaluator for Alternating Images",
//! HPG 2020), computed as NVIDIA's reference implementation does (`FLIP.h` of
//! github.com/NVlabs/flip, packaged on PyPI as `flip-evaluator` 1.7; the separable filters are
//! derived in that repository's `misc/separatedConvolutions.pdf`).
//!
//! The result is a per-pixel error in [0, 1] (0: indistinguishable) and its mean. Like the
//! reference, every step runs in f32 with the same constants and the same summation order;
//! only the mean is summed in f64 (the reference's f32 accumulator drifts on large images:
//! about 5e-4 on a uniform 256 x 256 error map).
//!
//! # Steps
//!
//! 1. Input: sRGB-encoded values, decoded to linear RGB (IEC 61966-2-1) and clamped to
//!    [0, 1]; linear RGB to CIE XYZ (D65) and to the opponent space YCxCz
//!    (Y = 116 y - 16, Cx = 500 (x - y), Cz = 200 (y - z), with x, y, z = XYZ / D65 white).
//! 2. Colour pipeline: each YCxCz channel is filtered with the paper's contrast sensitivity
//!    functions: a Gaussian `a sqrt(pi / b) exp(-pi^2 r^2 / b)` per channel, r in
//!    degrees, with (a, b) = (1, 0.0047) for Y, (1, 0.0053) for Cx and the sum of (34.1, 0.04)
//!    and (13.5, 0.025) for Cz. The kernels are sampled every 1/ppd degrees out to
//!    radius `ceil(3 sqrt(0.04 / (2 pi^2)) ppd)` pixels and applied separably (x, then y; the
//!    Cz sum as two separable terms, each axis weighted by `sqrt(a sqrt(pi / b))`), with
//!    clamp-to-edge borders; Y and Cx weights sum to 1 per axis, the two Cz weight sets are
//!    scaled by `1 / sqrt(sum1^2 + sum2^2)`. The filtered pixel goes back to linear RGB,
//!    is clamped to [0, 1], and moves to CIELAB with the Hunt adjustment (a and b scaled by
//!    0.01 L). The colour difference is HyAB (`|dL| + sqrt(da^2 + db^2)`) raised to
//!    q_c = 0.7 and remapped: values below p_c = 0.4 of the largest difference c_max (HyAB^q_c
//!    between Hunt-adjusted green and blue) map linearly onto [0, p_t = 0.95], the rest onto
//!    (0.95, 1].
//! 3. Feature pipeline: the achromatic channel, normalised to [0, 1] as (Y + 16) / 116, is
//!    filtered with a Gaussian of standard deviation `0.5 w ppd` pixels (w = 0.082 degrees)
//!    and with its first and second derivatives (radius `ceil(3 sd)`, clamp-to-edge). Gaussian
//!    weights sum to 1; the positive and the negative weights of each derivative sum to 1 and
//!    -1. Edge strength is the length of the first-derivative response (x, y), point strength
//!    that of the second; the feature difference is
//!    `(max(|edge_r - edge_t|, |point_r - point_t|) / sqrt 2)^q_f` with q_f = 0.5.
//! 4. ꟻLIP = colour difference ^ (1 - feature difference) per pixel; the mean is
//!    the plain average over pixels.
//!
//! The default viewing condition, [`DEFAULT_PPD`], is the reference's: a 0.7 m wide monitor
//! of 3840 pixels seen from 0.7 m, `0.7 * (3840 / 0.7) * pi / 180` = 67.02 pixels per degree.
//!
//! # Agreement
//!
//! `tests/flip.rs` compares against `flip-evaluator` 1.7 on the image pairs of
//! `tests/fixtures/flip/` (regenerated, with the reference numbers, by `make_fixtures.py`
//! there) and on a 512 x 512 pair: means agree to 1e-6 with the f64 mean of the reference's
//! map, map values to about 1.2e-5 (f32 rounding of `exp` / `pow`, largest where the error is
//! steep).

use std::f32::consts::PI;

use rayon::prelude::*;

use crate::error::{Result, SpmmError};

/// Pixels per degree of visual angle of the reference's default viewing condition (0.7 m from
/// a 0.7 m wide monitor of 3840 pixels): about 67.02.
pub const DEFAULT_PPD: f32 = pixels_per_degree(0.7, 3840.0, 0.7);

/// Largest accepted pixels per degree; the filters grow linearly with it (radius about
/// 0.135 ppd pixels), and no display is viewed anywhere near this finely.
pub const MAX_PPD: f32 = 10_000.0;

/// Exponent q_c of the colour difference.
const GQC: f32 = 0.7;
/// Fraction p_c of the largest colour difference below which errors are compressed.
const GPC: f32 = 0.4;
/// Error p_t that the compressed range maps to.
const GPT: f32 = 0.95;
/// Width w of the feature detectors, degrees.
const GW: f32 = 0.082;
/// Exponent q_f of the feature difference.
const GQF: f32 = 0.5;

/// Contrast sensitivity Gaussians (a, b) per channel (Y, Cx, Cz); the second term is used by
/// Cz only (its Y and Cx amplitudes are 0).
const CSF_A1: [f32; 3] = [1.0, 1.0, 34.1];
const CSF_B1: [f32; 3] = [0.0047, 0.0053, 0.04];
const CSF_A2: [f32; 3] = [0.0, 0.0, 13.5];
const CSF_B2: [f32; 3] = [1.0e-5, 1.0e-5, 0.025];

/// Reciprocal of the D65 white point in XYZ.
const INV_D65: [f32; 3] = [1.052_156_9, 1.0, 0.918_357_7];
/// The D65 white point in XYZ (Y = 1).
const D65: [f32; 3] = [0.950_428_55, 1.0, 1.088_900_4];

/// Pixels per degree of visual angle for a monitor `monitor_width_m` metres wide with
/// `resolution_x` pixels across, seen from `distance_m` metres (the reference's formula, a
/// small-angle approximation).
pub const fn pixels_per_degree(distance_m: f32, resolution_x: f32, monitor_width_m: f32) -> f32 {
    distance_m * (resolution_x / monitor_width_m) * (PI / 180.0)
}

/// The ꟻLIP error of a test image against a reference.
#[derive(Clone, Debug, PartialEq)]
pub struct FlipResult {
    /// Mean of [`FlipResult::map`].
    pub mean: f32,
    /// Per-pixel error in [0, 1], row-major from the top row, `width x height` values.
    pub map: Vec<f32>,
}

/// LDR-ꟻLIP of `test` against `reference`, both sRGB-encoded RGB in [0, 1] (values outside
/// are clamped after decoding, as the reference does), row-major from the top row,
/// `width x height` pixels each, viewed at `pixels_per_degree` (see [`DEFAULT_PPD`]).
///
/// Fails when a size is zero, a slice length is not `width x height`, a value is not finite
/// or `pixels_per_degree` is not in (0, [`MAX_PPD`]].
pub fn flip(
    reference: &[[f32; 3]],
    test: &[[f32; 3]],
    width: u32,
    height: u32,
    pixels_per_degree: f32,
) -> Result<FlipResult> {
    if width == 0 || height == 0 {
        return Err(SpmmError::invalid(format!("flip: image size {width}x{height} has no pixels")));
    }
    let pixels = (width as usize).checked_mul(height as usize).ok_or_else(|| {
        SpmmError::invalid(format!("flip: image size {width}x{height} is too large"))
    })?;
    for (name, image) in [("reference", reference), ("test", test)] {
        if image.len() != pixels {
            return Err(SpmmError::invalid(format!(
                "flip: {name} image has {} pixels, expected {width}x{height} = {pixels}",
                image.len()
            )));
        }
        if let Some(i) = image.iter().position(|p| p.iter().any(|v| !v.is_finite())) {
            return Err(SpmmError::invalid(format!(
                "flip: {name} image pixel ({}, {}) is not finite: {:?}",
                i % width as usize,
                i / width as usize,
                image[i]
            )));
        }
    }
    if !(pixels_per_degree > 0.0 && pixels_per_degree <= MAX_PPD) {
        return Err(SpmmError::invalid(format!(
            "flip: pixels per degree {pixels_per_degree} is not in (0, {MAX_PPD}]"
        )));
    }

    let size = Size { width: width as usize, height: height as usize };
    let (spatial_ycx, spatial_cz) = spatial_filters(pixels_per_degree);
    let feature = feature_filter(pixels_per_degree);
    let cmax = max_distance();
    let pccmax = GPC * cmax;

    let reference: Vec<[f32; 3]> = reference.par_iter().map(|&c| srgb_to_ycxcz(c)).collect();
    let test: Vec<[f32; 3]> = test.par_iter().map(|&c| srgb_to_ycxcz(c)).collect();

    let lab_ref = filtered_lab_hunt(&reference, size, &spatial_ycx, &spatial_cz);
    let lab_test = filtered_lab_hunt(&test, size, &spatial_ycx, &spatial_cz);
    let features_ref = features(&reference, size, &feature);
    let features_test = features(&test, size, &feature);

    let map: Vec<f32> = (0..pixels)
        .into_par_iter()
        .map(|i| {
            let mut color = hyab(lab_ref[i], lab_test[i]).powf(GQC);
            color = if color < pccmax {
                color * (GPT / pccmax)
            } else {
                GPT + ((color - pccmax) / (cmax - pccmax)) * (1.0 - GPT)
            };
            let [edge_r, point_r] = features_ref[i];
            let [edge_t, point_t] = features_test[i];
            let edge = (edge_r - edge_t).abs();
            let point = (point_r - point_t).abs();
            let normalization = 1.0 / 2.0f32.sqrt();
            let feature = (normalization * edge.max(point)).powf(GQF);
            color.powf(1.0 - feature)
        })
        .collect();
    let mean = (map.par_iter().map(|&v| f64::from(v)).sum::<f64>() / pixels as f64) as f32;
    Ok(FlipResult { mean, map })
}

/// Image dimensions in pixels.
#[derive(Clone, Copy, Debug)]
struct Size {
    width: usize,
    height: usize,
}

/// sRGB-encoded value to linear (IEC 61966-2-1).
fn srgb_to_linear(c: f32) -> f32 {
    if c <= 0.04045 { c / 12.92 } else { ((c + 0.055) / 1.055).powf(2.4) }
}

/// Linear sRGB to CIE XYZ (D65), the exact rational matrix of the reference.
fn linear_rgb_to_xyz(c: [f32; 3]) -> [f32; 3] {
    const M: [[f32; 3]; 3] = [
        [10135552.0 / 24577794.0, 8788810.0 / 24577794.0, 4435075.0 / 24577794.0],
        [2613072.0 / 12288897.0, 8788810.0 / 12288897.0, 887015.0 / 12288897.0],
        [1425312.0 / 73733382.0, 8788810.0 / 73733382.0, 70074185.0 / 73733382.0],
    ];
    mat3(&M, c)
}

/// CIE XYZ (D65) to linear sRGB.
fn xyz_to_linear_rgb(c: [f32; 3]) -> [f32; 3] {
    const M: [[f32; 3]; 3] = [
        [3.241_003_3, -1.537_398_9, -0.498_615_87],
        [-0.969_224_3, 1.875_930_1, 0.041_554_224],
        [0.055_639_423, -0.204_011_2, 1.057_148_9],
    ];
    mat3(&M, c)
}

fn mat3(m: &[[f32; 3]; 3], c: [f32; 3]) -> [f32; 3] {
    [
        m[0][0] * c[0] + m[0][1] * c[1] + m[0][2] * c[2],
        m[1][0] * c[0] + m[1][1] * c[1] + m[1][2] * c[2],
        m[2][0] * c[0] + m[2][1] * c[1] + m[2][2] * c[2],
    ]
}

/// XYZ to YCxCz (a linearised CIELAB: Y = 116 y - 16, Cx = 500 (x - y), Cz = 200 (y - z)).
fn xyz_to_ycxcz(c: [f32; 3]) -> [f32; 3] {
    let x = c[0] * INV_D65[0];
    let y = c[1] * INV_D65[1];
    let z = c[2] * INV_D65[2];
    [116.0 * y - 16.0, 500.0 * (x - y), 200.0 * (y - z)]
}

/// Inverse of [`xyz_to_ycxcz`].
fn ycxcz_to_xyz(c: [f32; 3]) -> [f32; 3] {
    let y = (c[0] + 16.0) / 116.0;
    let cx = c[1] / 500.0;
    let cz = c[2] / 200.0;
    [(y + cx) * D65[0], y * D65[1], (y - cz) * D65[2]]
}

/// XYZ to CIELAB with the D65 white.
fn xyz_to_cielab(c: [f32; 3]) -> [f32; 3] {
    let delta = 6.0f32 / 29.0;
    let delta_square = delta * delta;
    let delta_cube = delta * delta_square;
    let factor = 1.0 / (3.0 * delta_square);
    let term = 4.0f32 / 29.0;
    let f = |v: f32| if v > delta_cube { v.powf(1.0 / 3.0) } else { factor * v + term };
    let x = f(c[0] * INV_D65[0]);
    let y = f(c[1] * INV_D65[1]);
    let z = f(c[2] * INV_D65[2]);
    [116.0 * y - 16.0, 500.0 * (x - y), 200.0 * (y - z)]
}

/// CIELAB with the Hunt adjustment: chroma scaled by 0.01 L.
fn hunt(lab: [f32; 3]) -> [f32; 3] {
    [lab[0], 0.01 * lab[0] * lab[1], 0.01 * lab[0] * lab[2]]
}

/// HyAB distance: city-block in L, Euclidean in (a, b).
fn hyab(a: [f32; 3], b: [f32; 3]) -> f32 {
    let da = a[1] - b[1];
    let db = a[2] - b[2];
    (a[0] - b[0]).abs() + (da * da + db * db).sqrt()
}

/// The largest colour difference c_max: HyAB^q_c between Hunt-adjusted green and blue.
fn max_distance() -> f32 {
    let green = hunt(xyz_to_cielab(linear_rgb_to_xyz([0.0, 1.0, 0.0])));
    let blue = hunt(xyz_to_cielab(linear_rgb_to_xyz([0.0, 0.0, 1.0])));
    hyab(green, blue).powf(GQC)
}

/// One sRGB pixel to YCxCz (decoded, clamped to [0, 1] in linear RGB).
fn srgb_to_ycxcz(c: [f32; 3]) -> [f32; 3] {
    let linear = c.map(|v| srgb_to_linear(v).clamp(0.0, 1.0));
    xyz_to_ycxcz(linear_rgb_to_xyz(linear))
}

/// Contrast sensitivity Gaussian `a sqrt(pi / b) exp(-pi^2 x2 / b)` (x2 in square degrees).
fn csf_gaussian(x2: f32, a: f32, b: f32) -> f32 {
    a * (PI / b).sqrt() * (-(PI * PI) * x2 / b).exp()
}

/// One axis of a separated 2D [`csf_gaussian`]: `sqrt(a sqrt(pi / b)) exp(-pi^2 x2 / b)`.
fn csf_gaussian_sqrt(x2: f32, a: f32, b: f32) -> f32 {
    (a * (PI / b).sqrt()).sqrt() * (-(PI * PI) * x2 / b).exp()
}

/// Radius in pixels of the spatial filters: three standard deviations of the widest CSF
/// Gaussian.
fn spatial_filter_radius(ppd: f32) -> usize {
    let widest = CSF_B1.iter().chain(&CSF_B2).fold(0.0f32, |m, &b| m.max(b));
    (3.0 * (widest / (2.0 * (PI * PI))).sqrt() * ppd).ceil() as usize
}

/// Separable spatial filters: per tap, (Y, Cx) weights and the two Cz term weights.
fn spatial_filters(ppd: f32) -> (Vec<[f32; 2]>, Vec<[f32; 2]>) {
    let radius = spatial_filter_radius(ppd) as isize;
    let delta = 1.0 / ppd;
    let mut ycx = Vec::with_capacity(2 * radius as usize + 1);
    let mut cz = Vec::with_capacity(2 * radius as usize + 1);
    let (mut sum_ycx, mut sum_cz) = ([0.0f32; 2], [0.0f32; 2]);
    for i in -radius..=radius {
        let x = i as f32 * delta;
        let x2 = x * x;
        let w_ycx =
            [csf_gaussian(x2, CSF_A1[0], CSF_B1[0]), csf_gaussian(x2, CSF_A1[1], CSF_B1[1])];
        let w_cz = [
            csf_gaussian_sqrt(x2, CSF_A1[2], CSF_B1[2]),
            csf_gaussian_sqrt(x2, CSF_A2[2], CSF_B2[2]),
        ];
        for k in 0..2 {
            sum_ycx[k] += w_ycx[k];
            sum_cz[k] += w_cz[k];
        }
        ycx.push(w_ycx);
        cz.push(w_cz);
    }
    let norm_ycx = [1.0 / sum_ycx[0], 1.0 / sum_ycx[1]];
    let norm_cz = 1.0 / (sum_cz[0] * sum_cz[0] + sum_cz[1] * sum_cz[1]).sqrt();
    for w in &mut ycx {
        *w = [w[0] * norm_ycx[0], w[1] * norm_ycx[1]];
    }
    for w in &mut cz {
        *w = [w[0] * norm_cz, w[1] * norm_cz];
    }
    (ycx, cz)
}

/// Feature filter per tap: (Gaussian, first derivative, second derivative), normalised.
fn feature_filter(ppd: f32) -> Vec<[f32; 3]> {
    let sd = 0.5 * GW * ppd;
    let radius = (3.0 * sd).ceil() as isize;
    let mut taps = Vec::with_capacity(2 * radius as usize + 1);
    let mut g_sum = 0.0f32;
    let (mut dg_pos, mut dg_neg, mut ddg_pos, mut ddg_neg) = (0.0f32, 0.0f32, 0.0f32, 0.0f32);
    for i in -radius..=radius {
        let x = i as f32;
        let g = (-(x * x) / (2.0 * sd * sd)).exp();
        g_sum += g;
        let dg = -x * g;
        if dg > 0.0 {
            dg_pos += dg;
        } else {
            dg_neg -= dg;
        }
        let ddg = (x * x / (sd * sd) - 1.0) * g;
        if ddg > 0.0 {
            ddg_pos += ddg;
        } else {
            ddg_neg -= ddg;
        }
        taps.push([g, dg, ddg]);
    }
    for t in &mut taps {
        *t = [
            t[0] / g_sum,
            t[1] / if t[1] > 0.0 { dg_pos } else { dg_neg },
            t[2] / if t[2] > 0.0 { ddg_pos } else { ddg_neg },
        ];
    }
    taps
}

/// Filters every row: `acc(&mut out, tap, &src[x'])` for the taps of x in order, x' clamped
/// to the row.
fn filter_rows<T, U>(
    src: &[T],
    size: Size,
    taps: usize,
    acc: impl Fn(&mut U, usize, &T) + Sync,
) -> Vec<U>
where
    T: Sync,
    U: Default + Clone + Send,
{
    let radius = (taps / 2) as isize;
    let last = size.width as isize - 1;
    let mut out = vec![U::default(); src.len()];
    out.par_chunks_mut(size.width).zip(src.par_chunks(size.width)).for_each(|(dst, row)| {
        for (x, d) in dst.iter_mut().enumerate() {
            for t in 0..taps {
                let xx = (x as isize + t as isize - radius).clamp(0, last) as usize;
                acc(d, t, &row[xx]);
            }
        }
    });
    out
}

/// Filters every column (taps in order, rows clamped to the image), then maps each sum
/// through `finish`.
fn filter_columns<T, U, V>(
    src: &[T],
    size: Size,
    taps: usize,
    acc: impl Fn(&mut U, usize, &T) + Sync,
    finish: impl Fn(&U) -> V + Sync,
) -> Vec<V>
where
    T: Sync,
    U: Default + Clone + Send,
    V: Default + Clone + Send,
{
    let radius = (taps / 2) as isize;
    let last = size.height as isize - 1;
    let mut out = vec![V::default(); src.len()];
    out.par_chunks_mut(size.width).enumerate().for_each_init(
        || vec![U::default(); size.width],
        |sums, (y, dst)| {
            sums.fill(U::default());
            for t in 0..taps {
                let yy = (y as isize + t as isize - radius).clamp(0, last) as usize;
                let row = &src[yy * size.width..(yy + 1) * size.width];
                for (s, v) in sums.iter_mut().zip(row) {
                    acc(s, t, v);
                }
            }
            for (d, s) in dst.iter_mut().zip(sums.iter()) {
                *d = finish(s);
            }
        },
    );
    out
}

/// Colour pipeline of one image: the CSF-filtered YCxCz, back to linear RGB, clamped, as
/// Hunt-adjusted CIELAB.
fn filtered_lab_hunt(
    ycxcz: &[[f32; 3]],
    size: Size,
    w_ycx: &[[f32; 2]],
    w_cz: &[[f32; 2]],
) -> Vec<[f32; 3]> {
    let taps = w_ycx.len();
    let rows = filter_rows(ycxcz, size, taps, |s: &mut [f32; 4], t, c: &[f32; 3]| {
        s[0] += w_ycx[t][0] * c[0];
        s[1] += w_ycx[t][1] * c[1];
        s[2] += w_cz[t][0] * c[2];
        s[3] += w_cz[t][1] * c[2];
    });
    filter_columns(
        &rows,
        size,
        taps,
        |s: &mut [f32; 4], t, c: &[f32; 4]| {
            s[0] += w_ycx[t][0] * c[0];
            s[1] += w_ycx[t][1] * c[1];
            s[2] += w_cz[t][0] * c[2];
            s[3] += w_cz[t][1] * c[3];
        },
        |s| {
            let rgb = xyz_to_linear_rgb(ycxcz_to_xyz([s[0], s[1], s[2] + s[3]]));
            hunt(xyz_to_cielab(linear_rgb_to_xyz(rgb.map(|v| v.clamp(0.0, 1.0)))))
        },
    )
}

/// Feature pipeline of one image: (edge, point) strength of the normalised achromatic
/// channel.
fn features(ycxcz: &[[f32; 3]], size: Size, w: &[[f32; 3]]) -> Vec<[f32; 2]> {
    let taps = w.len();
    let one_over_116 = 1.0f32 / 116.0;
    let sixteen_over_116 = 16.0f32 / 116.0;
    // Per pixel: (x derivative, x second derivative, Gaussian) along x.
    let rows = filter_rows(ycxcz, size, taps, |s: &mut [f32; 3], t, c: &[f32; 3]| {
        let y = c[0] * one_over_116 + sixteen_over_116;
        s[0] += w[t][1] * y;
        s[1] += w[t][2] * y;
        s[2] += w[t][0] * y;
    });
    // Per pixel: (dx, ddx, dy, ddy).
    filter_columns(
        &rows,
        size,
        taps,
        |s: &mut [f32; 4], t, c: &[f32; 3]| {
            s[0] += w[t][0] * c[0];
            s[1] += w[t][0] * c[1];
            s[2] += w[t][1] * c[2];
            s[3] += w[t][2] * c[2];
        },
        |s| [(s[0] * s[0] + s[2] * s[2]).sqrt(), (s[1] * s[1] + s[3] * s[3]).sqrt()],
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    /// ꟻLIP of black against white, uniform over the image, from `flip-evaluator` 1.7
    /// (`flip_evaluator.evaluate(black, white, "LDR", applyMagma=False)`, default ppd).
    const BLACK_WHITE: f32 = 0.967_388_33;

    fn uniform(value: f32, n: usize) -> Vec<[f32; 3]> {
        vec![[value; 3]; n]
    }

    #[test]
    fn default_ppd_is_the_reference_value() {
        // flip-evaluator 1.7 reports ppd 67.02064514160156 by default.
        assert_eq!(DEFAULT_PPD, 67.020_645_f32);
        assert_eq!(spatial_filter_radius(DEFAULT_PPD), 10);
        assert_eq!(feature_filter(DEFAULT_PPD).len(), 19);
    }

    #[test]
    fn identical_images_give_zero_everywhere() {
        let (w, h) = (23, 17);
        let image: Vec<[f32; 3]> = (0..w * h)
            .map(|i| {
                let x = (i % w) as f32 / w as f32;
                let y = (i / w) as f32 / h as f32;
                [x, y, (x * 7.0 + y * 3.0).fract()]
            })
            .collect();
        let r = flip(&image, &image, w as u32, h as u32, DEFAULT_PPD).unwrap();
        assert_eq!(r.map.len(), w * h);
        assert!(r.map.iter().all(|&v| v == 0.0), "non-zero error of identical images");
        assert_eq!(r.mean, 0.0);
    }

    #[test]
    fn black_against_white_is_the_reference_value() {
        let (w, h) = (32, 20);
        let r = flip(&uniform(0.0, w * h), &uniform(1.0, w * h), w as u32, h as u32, DEFAULT_PPD)
            .unwrap();
        for &v in &r.map {
            assert!((v - BLACK_WHITE).abs() < 1e-6, "map value {v} vs {BLACK_WHITE}");
        }
        assert!((r.mean - BLACK_WHITE).abs() < 1e-6, "mean {} vs {BLACK_WHITE}", r.mean);
        // White against black at 10 pixels per degree: the same error up to the f32 rounding
        // of the filter weights, which the reference shares (it gives 0.9673832).
        let s = flip(&uniform(1.0, w * h), &uniform(0.0, w * h), w as u32, h as u32, 10.0).unwrap();
        assert!((s.mean - 0.967_383_2).abs() < 1e-6, "mean {} vs 0.9673832", s.mean);
    }

    #[test]
    fn black_against_white_matches_the_closed_form() {
        // Uniform images: the filters preserve the colour, the features are zero, so the
        // error is the remapped HyAB^q_c of black (L = 0) and white (L = 100, a = b = 0 up to
        // the white point's rounding), computed here in f64 from the paper's formulas.
        let lab = |rgb: [f64; 3]| {
            let m = [
                [0.412_390_8, 0.357_584_3, 0.180_480_8],
                [0.212_639, 0.715_168_7, 0.072_192_3],
                [0.019_330_8, 0.119_194_8, 0.950_532_2],
            ];
            let xyz: Vec<f64> =
                m.iter().map(|r| r[0] * rgb[0] + r[1] * rgb[1] + r[2] * rgb[2]).collect();
            let white = [0.950_428_5, 1.0, 1.088_900_4];
            let f = |t: f64| {
                let d: f64 = 6.0 / 29.0;
                if t > d.powi(3) { t.cbrt() } else { t / (3.0 * d * d) + 4.0 / 29.0 }
            };
            let (fx, fy, fz) = (f(xyz[0] / white[0]), f(xyz[1] / white[1]), f(xyz[2] / white[2]));
            let l = 116.0 * fy - 16.0;
            [l, 0.01 * l * 500.0 * (fx - fy), 0.01 * l * 200.0 * (fy - fz)]
        };
        let hyab = |a: [f64; 3], b: [f64; 3]| {
            (a[0] - b[0]).abs() + ((a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
        };
        let cmax = hyab(lab([0.0, 1.0, 0.0]), lab([0.0, 0.0, 1.0])).powf(0.7);
        let d = hyab(lab([0.0; 3]), lab([1.0; 3])).powf(0.7);
        let pc = 0.4 * cmax;
        assert!(d > pc);
        let expected = 0.95 + (d - pc) / (cmax - pc) * 0.05;
        assert!((f64::from(max_distance()) - cmax).abs() < 1e-3 * cmax);
        let r = flip(&uniform(0.0, 64), &uniform(1.0, 64), 8, 8, DEFAULT_PPD).unwrap();
        assert!((f64::from(r.mean) - expected).abs() < 1e-5, "{} vs {expected}", r.mean);
    }

    #[test]
    fn colour_conversions_invert() {
        for c in [[0.2, 0.5, 0.9], [1.0, 0.0, 0.3], [0.0, 0.0, 0.0]] {
            let back = xyz_to_linear_rgb(ycxcz_to_xyz(xyz_to_ycxcz(linear_rgb_to_xyz(c))));
            for k in 0..3 {
                assert!((back[k] - c[k]).abs() < 1e-5, "{back:?} vs {c:?}");
            }
        }
        // sRGB decoding against the standard's values.
        assert!((srgb_to_linear(0.5) - 0.214_041_14).abs() < 1e-6);
        assert_eq!(srgb_to_linear(0.04), 0.04 / 12.92);
    }

    #[test]
    fn filters_are_normalised() {
        for ppd in [5.0, DEFAULT_PPD, 150.0] {
            let (ycx, cz) = spatial_filters(ppd);
            assert_eq!(ycx.len(), 2 * spatial_filter_radius(ppd) + 1);
            for k in 0..2 {
                let s: f32 = ycx.iter().map(|w| w[k]).sum();
                assert!((s - 1.0).abs() < 1e-5, "YCx sum {s}");
            }
            // The two Cz terms' per-axis sums form a unit vector.
            let s1: f32 = cz.iter().map(|w| w[0]).sum();
            let s2: f32 = cz.iter().map(|w| w[1]).sum();
            assert!((s1 * s1 + s2 * s2 - 1.0).abs() < 1e-5);
            let f = feature_filter(ppd);
            let g: f32 = f.iter().map(|w| w[0]).sum();
            assert!((g - 1.0).abs() < 1e-5);
            for k in 1..3 {
                let pos: f32 = f.iter().map(|w| w[k]).filter(|&v| v > 0.0).sum();
                let neg: f32 = f.iter().map(|w| w[k]).filter(|&v| v < 0.0).sum();
                assert!((pos - 1.0).abs() < 1e-5 && (neg + 1.0).abs() < 1e-5, "{pos} {neg}");
            }
        }
    }

    #[test]
    fn separable_filtering_matches_direct_convolution() {
        // The separated Cz filter (two separable terms) against the 2D sum of the two CSF
        // Gaussians `a sqrt(pi / b) exp(-pi^2 r^2 / b)` (the kernel of the reference before it
        // was separated), normalised to the same total, on an impulse away from the borders.
        let ppd = 12.0;
        let (_, cz) = spatial_filters(ppd);
        let r = spatial_filter_radius(ppd);
        let n = 2 * r + 1;
        let size = Size { width: n, height: n };
        let mut image = vec![[0.0f32; 3]; n * n];
        image[r * n + r] = [0.0, 0.0, 1.0];
        let rows = filter_rows(&image, size, n, |s: &mut [f32; 2], t, c: &[f32; 3]| {
            s[0] += cz[t][0] * c[2];
            s[1] += cz[t][1] * c[2];
        });
        let out = filter_columns(
            &rows,
            size,
            n,
            |s: &mut [f32; 2], t, c: &[f32; 2]| {
                s[0] += cz[t][0] * c[0];
                s[1] += cz[t][1] * c[1];
            },
            |s| s[0] + s[1],
        );
        let direct: Vec<f64> = (0..n * n)
            .map(|i| {
                let dx = (i % n) as f64 - r as f64;
                let dy = (i / n) as f64 - r as f64;
                let r2 = (dx * dx + dy * dy) / f64::from(ppd * ppd);
                let pi = std::f64::consts::PI;
                let g = |a: f64, b: f64| a * (pi / b).sqrt() * (-pi * pi * r2 / b).exp();
                g(34.1, 0.04) + g(13.5, 0.025)
            })
            .collect();
        let total_direct: f64 = direct.iter().sum();
        let total: f64 = out.iter().map(|&v| f64::from(v)).sum();
        for i in 0..n * n {
            let expected = direct[i] / total_direct * total;
            assert!((f64::from(out[i]) - expected).abs() < 1e-6, "{i}: {} {expected}", out[i]);
        }
    }

    #[test]
    fn bad_input_is_rejected() {
        let a = uniform(0.5, 12);
        assert!(flip(&a, &a, 0, 12, DEFAULT_PPD).is_err());
        assert!(flip(&a, &a, 3, 0, DEFAULT_PPD).is_err());
        let e = flip(&a, &a[..11], 3, 4, DEFAULT_PPD).unwrap_err().to_string();
        assert!(e.contains("test image has 11 pixels"), "{e}");
        let e = flip(&a, &a, 4, 4, DEFAULT_PPD).unwrap_err().to_string();
        assert!(e.contains("reference image has 12 pixels"), "{e}");
        let mut nan = a.clone();
        nan[7][1] = f32::NAN;
        let e = flip(&a, &nan, 3, 4, DEFAULT_PPD).unwrap_err().to_string();
        assert!(e.contains("pixel (1, 2)"), "{e}");
        for ppd in [0.0, -1.0, f32::NAN, f32::INFINITY, MAX_PPD * 2.0] {
            assert!(flip(&a, &a, 3, 4, ppd).is_err(), "ppd {ppd} accepted");
        }
        assert!(flip(&a, &a, u32::MAX, u32::MAX, DEFAULT_PPD).is_err());
    }

    #[test]
    fn out_of_range_values_are_clamped() {
        let (w, h) = (9, 7);
        let (w32, h32) = (w as u32, h as u32);
        let r = flip(&uniform(-0.5, w * h), &uniform(2.0, w * h), w32, h32, 30.0).unwrap();
        let clamped = flip(&uniform(0.0, w * h), &uniform(1.0, w * h), w32, h32, 30.0).unwrap();
        assert_eq!(r, clamped);
        // flip-evaluator 1.7 gives 0.9673844 for both pairs at 30 pixels per degree.
        assert!((r.mean - 0.967_384_4).abs() < 1e-6, "{}", r.mean);
    }

    #[test]
    fn one_pixel_images_work() {
        let r = flip(&[[0.0; 3]], &[[1.0; 3]], 1, 1, DEFAULT_PPD).unwrap();
        assert!((r.mean - BLACK_WHITE).abs() < 1e-6, "{}", r.mean);
    }
}
