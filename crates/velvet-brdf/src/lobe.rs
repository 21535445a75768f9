//! The seven SPMM lobe families (REFERENCE section 2), each a "rotated BRDF".
//!
//! An SPMM texel is a sum of weighted lobes `alpha_j * p_j(wi, wo)` with
//!
//! ```text
//! p_j(wi, wo) = f_j(k_j, R_j wi, R_j wo) * max(0, n_j . wi)
//! ```
//!
//! where `f_j` is one of the analytic BRDFs below with parameters `k_j` ([`Lobe::params`]),
//! `R_j` rotates texel-frame directions into the lobe's own frame whose z axis is the lobe normal
//! `n_j` ([`Lobe::frame`], `R_j w = frame.to_local(w)`), and the lobe carries its own cosine
//! `n_j . wi` (the z of `R_j wi`). [`LobeModel::eval_local`] is `f_j` in the lobe frame;
//! [`Lobe::eval`] is `p_j` in the texel frame. `wi` points to the light, `wo` to the viewer, both
//! unit vectors away from the surface; BRDF values are in 1/sr.
//!
//! # Rotated-BRDF convention
//!
//! A lobe normal is stored as a full [`Frame`] but parameterised by its polar angle and azimuth
//! (`theta`, `phi`, radians, [`Lobe::with_tilt`]): the frame is [`Frame::from_normal`], the
//! *minimal* rotation taking +z to `n_j` (about the axis `z x n_j`), so the lobe's x and y stay
//! as close as that allows to the texture's u and v and the anisotropy axes of Ward and
//! Ashikhmin-Shirley follow the weave. An untilted lobe has the identity frame. Every model is 0
//! when `R_j wi` or `R_j wo` lies below the lobe's horizon, which for a tilted lobe includes
//! directions above the texel's horizon: such a lobe simply has no value there.
//!
//! # The models
//!
//! In the lobe frame, with `c_i = wi.z`, `c_o = wo.z`, `H = wi + wo`, `h = H / |H|`,
//! `cos theta_h = h.z`, `cos theta_d = h . wi = h . wo = |H| / 2`, and `phi_h` the azimuth of `h`.
//! The code uses Cartesian forms of the angle formulas (for example
//! `tan^2 theta_h cos^2 phi_h = H.x^2 / H.z^2`), which need no inverse trigonometry and stay
//! defined at `h = z`, where `phi_h` is not; the tests check them against the angle forms.
//!
//! | model | params (range) | f(wi, wo) | source |
//! | --- | --- | --- | --- |
//! | Lambertian | none | `1 / pi` | Lambert 1760 |
//! | Oren-Nayar | sigma in [0, pi/2] rad | `(A + B max(0, cos(phi_i - phi_o)) sin(a) tan(b)) / pi`, `A = 1 - 0.5 s^2/(s^2 + 0.33)`, `B = 0.45 s^2/(s^2 + 0.09)`, `a = max(theta_i, theta_o)`, `b = min` | Oren & Nayar 1994, qualitative model |
//! | Blinn-Phong | n in [1, 10000] | `(n + 2) / (2 pi) cos^n theta_h` | Blinn 1977 |
//! | Ward | alpha_x, alpha_y in [0.01, 1] | `exp(-tan^2 theta_h (cos^2 phi_h / ax^2 + sin^2 phi_h / ay^2)) / (4 pi ax ay sqrt(c_i c_o))` | Ward 1992, eq. 5a |
//! | Cook-Torrance | m in [0.01, 1], F0 in [0, 1] | `D G F / (4 c_i c_o)`, `D = exp(-tan^2 theta_h / m^2) / (pi m^2 cos^4 theta_h)`, `G = min(1, 2 h.z c_o / cos theta_d, 2 h.z c_i / cos theta_d)`, `F = F0 + (1 - F0)(1 - cos theta_d)^5` | Cook & Torrance 1982; Beckmann D; V-cavity G; Schlick 1994 F |
//! | Lafortune | Cx in [-1, 1], Cz in [0, 1], n in [1, 1000] | `max(0, Cx (wi.x wo.x + wi.y wo.y) + Cz c_i c_o)^n` | Lafortune et al. 1997 (one lobe, Cx = Cy) |
//! | Ashikhmin-Shirley | nu, nv in [1, 10000], Rs in [0, 1] | `sqrt((nu + 1)(nv + 1)) / (8 pi) cos theta_h^(nu cos^2 phi_h + nv sin^2 phi_h) F / (cos theta_d max(c_i, c_o))`, `F` Schlick with `Rs` | Ashikhmin & Shirley 2000, specular term |
//!
//! Parameter meanings: Oren-Nayar `sigma` is the standard deviation of the facet slope angle
//! (0 gives Lambertian). Blinn-Phong `n` and Ashikhmin-Shirley `nu`, `nv` are Phong exponents
//! (`nu` along the lobe's x, `nv` along y; larger is sharper). Ward `alpha_x`, `alpha_y` and
//! Cook-Torrance `m` are RMS facet slopes (smaller is sharper; Ward is isotropic when
//! `alpha_x = alpha_y`). `F0` and `Rs` are the Fresnel reflectance at normal incidence. Lafortune
//! `Cx = -Cz` is a lobe about the mirror direction, `Cx = 0` one about the lobe normal, `Cx > 0`
//! retro-reflection; the magnitude of the coefficients sets the peak value `max(|Cx|, Cz)^n`.
//!
//! Choices made where the sources differ:
//!
//! - Blinn-Phong's `(n + 2) / (2 pi)` normalises the distribution of half vectors
//!   (`integral of f cos theta_h d omega_h = 1`), not the reflected energy: the albedo reaches
//!   about 4 at normal incidence for large `n`. The SPMM weight carries the overall scale.
//! - Cook-Torrance: Cook & Torrance 1982 write `F D G / (pi c_i c_o)` with Beckmann's
//!   `D = exp(-tan^2 / m^2) / (m^2 cos^4)`; with `D` normalised by `1 / pi` that is 4 times the
//!   microfacet form `F D G / (4 c_i c_o)` (Walter et al. 2007, eq. 20) used here, which keeps
//!   the albedo at most 1. The two differ by a constant factor only, which the weight absorbs.
//! - Lafortune uses one coefficient `Cx` for both tangent axes (an isotropic lobe about its
//!   normal); anisotropy comes from the lobe frame and from the other families.
//! - Ward is the anisotropic form; its axes are the lobe frame's x and y.
//!
//! # Properties
//!
//! All seven are reciprocal in the lobe frame (`f(wi, wo) = f(wo, wi)`,
//! [`LobeModel::is_reciprocal`]); the rotated lobe `p_j` is not, because of its cosine.
//! Directional albedo `integral of f cos theta_o d omega_o` ([`LobeModel::is_energy_conserving`],
//! measured by Monte Carlo in the tests):
//!
//! - Lambertian: exactly 1.
//! - Oren-Nayar: at most `A + B/2`, reached at grazing incidence, which exceeds 1 for
//!   `sigma < 0.33` by up to 1.5 % (1.0152 at `sigma = 0.1985`): not energy conserving.
//! - Blinn-Phong: up to about 4 (see above): not energy conserving.
//! - Ward: about `cos theta_i` for narrow lobes, but unbounded as `theta_i` approaches 90
//!   degrees (the `1 / sqrt(c_i)` factor; limited here only by [`COS_EPSILON`]): not energy
//!   conserving.
//! - Cook-Torrance: at most 1 (the V-cavity masking conserves projected area; `G`, `F` <= 1).
//! - Lafortune: unnormalised, about 2 for the `n = 1` mirror lobe: not energy conserving.
//! - Ashikhmin-Shirley: at most 1 (`c_o / max(c_i, c_o) <= 1`, `F <= 1`, and the half-vector
//!   density `sqrt((nu + 1)(nv + 1)) / (2 pi) cos theta_h^e` integrates to 1).
//!
//! # Numerical guards
//!
//! Every model returns a finite value >= 0 for any unit directions and parameters in range,
//! including normal incidence, `wi = wo`, grazing and opposite grazing pairs (`H` almost 0):
//!
//! - the cosines in denominators (`c_i`, `c_o`, `cos theta_d`) are raised to at least
//!   [`COS_EPSILON`] = 1e-4 (0.0057 degrees above the horizon), which bounds Ward's and
//!   Ashikhmin-Shirley's grazing singularities; the horizon test itself uses the true cosines;
//! - at `h = z` Ashikhmin-Shirley's exponent uses `(nu + nv) / 2` (any value gives 1);
//! - `tan^2 theta_h` is `+inf` rather than NaN when `H.z` underflows, and Cook-Torrance caps it
//!   where `exp(-tan^2 / m^2)` is 0 anyway so that `D` is never `0 * inf`;
//! - `x^0 = 1` including `0^0`.
//!
//! `exp`, `ln` and `pow` are evaluated by small polynomial routines (Cephes `expf`/`logf`, about
//! 1 ulp; results below 1.6e-38 flush to 0) instead of the library calls, so that the batched
//! loops vectorise; scalar and batched paths share them and agree bit for bit.
//!
//! # Batched evaluation
//!
//! [`Lobe::eval_many`] (slices of [`Vec3`]) and [`Lobe::eval_many_soa`] ([`DirsSoa`], one array
//! per coordinate) evaluate one lobe over many direction pairs with the model chosen once per
//! call; both compile to SIMD loops. The `lobes` benchmark (`cargo bench -p velvet-brdf --bench
//! lobes`) compares them with scalar [`Lobe::eval`] over the 6561 UBO2003 direction pairs.

use glam::Vec3;
use serde::{Deserialize, Serialize};

use crate::frame::Frame;

use std::f32::consts::{FRAC_1_PI, PI};

/// Smallest cosine used in a denominator (grazing-angle guard of the Ward, Cook-Torrance and
/// Ashikhmin-Shirley models): cosines below it are raised to it, about 0.0057 degrees above the
/// horizon. Only denominators are clamped; the `wi.z > 0 && wo.z > 0` test uses the true values.
pub const COS_EPSILON: f32 = 1e-4;

/// The analytic model families of the SPMM dictionary.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[repr(u8)]
pub enum LobeModel {
    /// 1/pi. No parameters.
    Lambertian = 0,
    /// Oren-Nayar 1994 (qualitative model). `params[0]` = sigma (radians).
    OrenNayar = 1,
    /// Normalised Blinn-Phong. `params[0]` = exponent n.
    BlinnPhong = 2,
    /// Ward 1992, anisotropic. `params[0]` = alpha_x, `params[1]` = alpha_y.
    Ward = 3,
    /// Cook-Torrance 1982, Beckmann D, Schlick F. `params[0]` = m, `params[1]` = F0.
    CookTorrance = 4,
    /// One generalised-cosine Lafortune 1997 lobe. `params = [Cx, Cz, n]`.
    Lafortune = 5,
    /// Ashikhmin-Shirley 2000 specular. `params = [nu, nv, Rs]`.
    AshikhminShirley = 6,
}

impl LobeModel {
    /// All families, in id order.
    pub const ALL: [LobeModel; 7] = [
        LobeModel::Lambertian,
        LobeModel::OrenNayar,
        LobeModel::BlinnPhong,
        LobeModel::Ward,
        LobeModel::CookTorrance,
        LobeModel::Lafortune,
        LobeModel::AshikhminShirley,
    ];

    /// Stable numeric id (the enum discriminant), used by file formats and the GPU.
    pub fn id(self) -> u8 {
        self as u8
    }

    /// The family with numeric id `id`.
    pub fn from_id(id: u8) -> Option<LobeModel> {
        Self::ALL.get(id as usize).copied()
    }
}

/// One rotated lobe: a model, its parameters and its own frame (z = the lobe normal n_j).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Lobe {
    pub model: LobeModel,
    /// Model parameters; unused entries are 0. Meaning per [`LobeModel`] variant.
    pub params: [f32; 3],
    /// The lobe's frame in the texel's tangent frame.
    pub frame: Frame,
}

// ---------------------------------------------------------------------------------------------
// Kernels: one small struct per model holding the constants derived from its parameters, with
// an `f(wi, wo)` that evaluates the BRDF in the lobe frame. The scalar and the batched paths call
// the same kernel, so they give identical results.
// ---------------------------------------------------------------------------------------------

/// A model with its parameter-derived constants, evaluated in the lobe frame.
trait Kernel: Copy {
    /// f(wi, wo) in 1/sr, lobe frame, 0 below the lobe horizon. No cosine.
    fn f(&self, wi: Vec3, wo: Vec3) -> f32;
}

/// `v` where both directions are above the horizon, else 0 (a select, not a branch).
#[inline(always)]
fn above(wi: Vec3, wo: Vec3, v: f32) -> f32 {
    if wi.z > 0.0 && wo.z > 0.0 { v } else { 0.0 }
}

/// Half-vector quantities from the unnormalised H = wi + wo, all finite for any pair of unit
/// directions above the horizon (H.z = wi.z + wo.z > 0).
#[derive(Clone, Copy)]
struct Half {
    /// H.x^2 + H.y^2.
    hxy2: f32,
    /// cos(theta_h) = H.z / |H| in (0, 1].
    cos_h: f32,
    /// tan^2(theta_h) = (H.x^2 + H.y^2) / H.z^2, finite or +inf (never NaN).
    tan2_h: f32,
    /// h . wi = h . wo = |H| / 2.
    cos_d: f32,
}

#[inline(always)]
fn half(wi: Vec3, wo: Vec3) -> Half {
    let h = wi + wo;
    let hxy2 = h.x * h.x + h.y * h.y;
    let hz = h.z.max(0.0);
    let hz2 = (hz * hz).max(f32::MIN_POSITIVE);
    // |H| >= H.z holds exactly; the max guards underflow of |H|^2 near wi = -wo.
    let len = (hxy2 + hz * hz).sqrt().max(hz).max(f32::MIN_POSITIVE);
    Half { hxy2, cos_h: (hz / len).min(1.0), tan2_h: hxy2 / hz2, cos_d: 0.5 * len }
}

/// e^x in f32 for any x (NaN excepted), written with plain arithmetic and bit operations so that
/// loops calling it vectorise (the library `exp` is an opaque call). Cody-Waite range reduction
/// and the Cephes `expf` minimax polynomial: about 1 ulp on [-87, 88]. Results below
/// e^-87 (about 1.6e-38) flush to 0; x > 88 gives e^88.
#[inline(always)]
fn exp_f32(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    // 1.5 * 2^23: adding and subtracting it rounds to the nearest integer.
    const SHIFTER: f32 = 12_582_912.0;
    let xc = x.clamp(-87.0, 88.0);
    let v = xc * LOG2E + SHIFTER;
    let n = v - SHIFTER;
    // ln 2 split in two (Cephes): 0.693359375 is exact in 9 bits.
    let r = (xc - n * 0.693_359_4) - n * -2.121_944_4e-4;
    let mut p = 1.987_569_2e-4f32;
    p = p * r + 1.398_199_9e-3;
    p = p * r + 8.333_452e-3;
    p = p * r + 4.166_579_6e-2;
    p = p * r + 0.166_666_65;
    p = p * r + 0.5;
    let e = p * r * r + r + 1.0;
    // v's low mantissa bits hold n + 2^22; 2^n = (n + 127) << 23.
    let k = v.to_bits().wrapping_sub(SHIFTER.to_bits());
    let scale = f32::from_bits(k.wrapping_add(127) << 23);
    if x < -87.0 { 0.0 } else { e * scale }
}

/// Natural logarithm in f32 for x >= f32::MIN_POSITIVE (smaller x, zero included, are raised to
/// it: ln gives -87.34), vectorisable like [`exp_f32`]. Cephes `logf`: about 1 ulp.
#[inline(always)]
fn ln_f32(x: f32) -> f32 {
    let bits = x.max(f32::MIN_POSITIVE).to_bits();
    let mut e = ((bits >> 23) as i32 - 127) as f32;
    let mut m = f32::from_bits((bits & 0x007f_ffff) | 0x3f80_0000);
    // Centre the mantissa on 1: m in [sqrt(1/2), sqrt(2)).
    let big = m > std::f32::consts::SQRT_2;
    m = if big { 0.5 * m } else { m };
    e = if big { e + 1.0 } else { e };
    let f = m - 1.0;
    let z = f * f;
    let mut y = 7.037_683_6e-2f32;
    y = y * f - 0.115_146_1;
    y = y * f + 0.116_769_99;
    y = y * f - 0.124_201_41;
    y = y * f + 0.142_493_23;
    y = y * f - 0.166_680_58;
    y = y * f + 0.200_007_15;
    y = y * f - 0.249_999_94;
    y = y * f + 0.333_333_3;
    y = y * f * z;
    y += e * -2.121_944_4e-4;
    y -= 0.5 * z;
    f + y + e * 0.693_359_4
}

/// x^y for x >= 0 and finite y >= 0, as e^(y ln x) with [`exp_f32`] and [`ln_f32`]; 0^0 = 1
/// and 0^y = 0 for y >= 1. Relative error about |y ln x| * 1.2e-7 (at most 1e-5 where the result
/// is not flushed to 0).
#[inline(always)]
fn pow_f32(x: f32, y: f32) -> f32 {
    exp_f32(y * ln_f32(x))
}

/// Schlick 1994 Fresnel approximation F(c) = F0 + (1 - F0)(1 - c)^5.
#[inline(always)]
fn schlick(f0: f32, c: f32) -> f32 {
    let m = (1.0 - c).clamp(0.0, 1.0);
    let m2 = m * m;
    f0 + (1.0 - f0) * (m2 * m2 * m)
}

#[derive(Clone, Copy)]
struct LambertianK;

impl Kernel for LambertianK {
    #[inline(always)]
    fn f(&self, wi: Vec3, wo: Vec3) -> f32 {
        above(wi, wo, FRAC_1_PI)
    }
}

#[derive(Clone, Copy)]
struct OrenNayarK {
    /// A / pi.
    a: f32,
    /// B / pi.
    b: f32,
}

impl OrenNayarK {
    fn new(p: &[f32; 3]) -> Self {
        let s2 = p[0] * p[0];
        let a = 1.0 - 0.5 * s2 / (s2 + 0.33);
        let b = 0.45 * s2 / (s2 + 0.09);
        OrenNayarK { a: a * FRAC_1_PI, b: b * FRAC_1_PI }
    }
}

impl Kernel for OrenNayarK {
    #[inline(always)]
    fn f(&self, wi: Vec3, wo: Vec3) -> f32 {
        // max(0, cos(phi_i - phi_o)) sin(alpha) tan(beta) with alpha = max(theta_i, theta_o),
        // beta = min: sin_i sin_o cos(dphi) = xi xo + yi yo and cos(beta) = max(cos_i, cos_o).
        let c = (wi.x * wo.x + wi.y * wo.y).max(0.0);
        let d = wi.z.max(wo.z).max(f32::MIN_POSITIVE);
        above(wi, wo, self.a + self.b * (c / d))
    }
}

#[derive(Clone, Copy)]
struct BlinnPhongK {
    n: f32,
    /// (n + 2) / (2 pi).
    norm: f32,
}

impl BlinnPhongK {
    fn new(p: &[f32; 3]) -> Self {
        BlinnPhongK { n: p[0], norm: (p[0] + 2.0) * (0.5 * FRAC_1_PI) }
    }
}

impl Kernel for BlinnPhongK {
    #[inline(always)]
    fn f(&self, wi: Vec3, wo: Vec3) -> f32 {
        let h = half(wi, wo);
        above(wi, wo, self.norm * pow_f32(h.cos_h, self.n))
    }
}

#[derive(Clone, Copy)]
struct WardK {
    inv_ax2: f32,
    inv_ay2: f32,
    /// 1 / (4 pi ax ay).
    norm: f32,
}

impl WardK {
    fn new(p: &[f32; 3]) -> Self {
        let (ax, ay) = (p[0], p[1]);
        WardK {
            inv_ax2: 1.0 / (ax * ax),
            inv_ay2: 1.0 / (ay * ay),
            norm: 1.0 / (4.0 * PI * ax * ay),
        }
    }
}

impl Kernel for WardK {
    #[inline(always)]
    fn f(&self, wi: Vec3, wo: Vec3) -> f32 {
        // tan^2(theta_h) (cos^2 phi_h / ax^2 + sin^2 phi_h / ay^2) = (Hx^2/ax^2 + Hy^2/ay^2)/Hz^2
        // for the unnormalised H = wi + wo (Ward 1992, eq. 5a); no azimuth needed.
        let h = wi + wo;
        let hz2 = (h.z * h.z).max(f32::MIN_POSITIVE);
        let e = (h.x * h.x * self.inv_ax2 + h.y * h.y * self.inv_ay2) / hz2;
        let ci = wi.z.max(COS_EPSILON);
        let co = wo.z.max(COS_EPSILON);
        above(wi, wo, self.norm * exp_f32(-e) / (ci * co).sqrt())
    }
}

#[derive(Clone, Copy)]
struct CookTorranceK {
    inv_m2: f32,
    /// 1 / (pi m^2), the Beckmann normalisation.
    norm: f32,
    f0: f32,
}

impl CookTorranceK {
    fn new(p: &[f32; 3]) -> Self {
        let m2 = p[0] * p[0];
        CookTorranceK { inv_m2: 1.0 / m2, norm: FRAC_1_PI / m2, f0: p[1] }
    }
}

impl Kernel for CookTorranceK {
    #[inline(always)]
    fn f(&self, wi: Vec3, wo: Vec3) -> f32 {
        let h = half(wi, wo);
        // Beckmann D = exp(-tan^2 / m^2) / (pi m^2 cos^4) with 1 / cos^4 = (1 + tan^2)^2; the
        // tangent is capped where exp(-t / m^2) is 0 anyway, so the product stays finite.
        let t = h.tan2_h.min(1e12);
        let sec2 = 1.0 + t;
        let d = self.norm * exp_f32(-t * self.inv_m2) * (sec2 * sec2);
        // V-cavity G = min(1, 2 (n.h)(n.wo) / (wo.h), 2 (n.h)(n.wi) / (wo.h)) (Cook & Torrance
        // 1982; Blinn 1977).
        let ci = wi.z.max(COS_EPSILON);
        let co = wo.z.max(COS_EPSILON);
        let g = (2.0 * h.cos_h * ci.min(co) / h.cos_d.max(COS_EPSILON)).min(1.0);
        let f = schlick(self.f0, h.cos_d);
        above(wi, wo, d * g * f / (4.0 * ci * co))
    }
}

#[derive(Clone, Copy)]
struct LafortuneK {
    cx: f32,
    cz: f32,
    n: f32,
}

impl LafortuneK {
    fn new(p: &[f32; 3]) -> Self {
        LafortuneK { cx: p[0], cz: p[1], n: p[2] }
    }
}

impl Kernel for LafortuneK {
    #[inline(always)]
    fn f(&self, wi: Vec3, wo: Vec3) -> f32 {
        // Lafortune et al. 1997, eq. 4, with Cx = Cy (isotropic lobe).
        let b = self.cx * (wi.x * wo.x + wi.y * wo.y) + self.cz * (wi.z * wo.z);
        above(wi, wo, pow_f32(b.max(0.0), self.n))
    }
}

#[derive(Clone, Copy)]
struct AshikhminShirleyK {
    nu: f32,
    nv: f32,
    /// (nu + nv) / 2, the exponent at h = z where phi_h is undefined (any value gives 1).
    n_mid: f32,
    /// sqrt((nu + 1)(nv + 1)) / (8 pi).
    norm: f32,
    rs: f32,
}

impl AshikhminShirleyK {
    fn new(p: &[f32; 3]) -> Self {
        let (nu, nv) = (p[0], p[1]);
        AshikhminShirleyK {
            nu,
            nv,
            n_mid: 0.5 * (nu + nv),
            norm: ((nu + 1.0) * (nv + 1.0)).sqrt() / (8.0 * PI),
            rs: p[2],
        }
    }
}

impl Kernel for AshikhminShirleyK {
    #[inline(always)]
    fn f(&self, wi: Vec3, wo: Vec3) -> f32 {
        let hv = wi + wo;
        let h = half(wi, wo);
        // nu cos^2(phi_h) + nv sin^2(phi_h) = (nu Hx^2 + nv Hy^2) / (Hx^2 + Hy^2).
        let e = if h.hxy2 > f32::MIN_POSITIVE {
            (self.nu * hv.x * hv.x + self.nv * hv.y * hv.y) / h.hxy2
        } else {
            self.n_mid
        };
        let ci = wi.z.max(COS_EPSILON);
        let co = wo.z.max(COS_EPSILON);
        let den = h.cos_d.max(COS_EPSILON) * ci.max(co);
        let f = schlick(self.rs, h.cos_d);
        above(wi, wo, self.norm * pow_f32(h.cos_h, e) * f / den)
    }
}

/// Evaluates `$body` with `$k` bound to the kernel of model `$model` with parameters `$params`
/// (one monomorphised copy per model, so a batch branches on the model once).
macro_rules! with_kernel {
    ($model:expr, $params:expr, $k:ident => $body:expr) => {{
        let p: &[f32; 3] = $params;
        match $model {
            LobeModel::Lambertian => {
                let $k = LambertianK;
                $body
            }
            LobeModel::OrenNayar => {
                let $k = OrenNayarK::new(p);
                $body
            }
            LobeModel::BlinnPhong => {
                let $k = BlinnPhongK::new(p);
                $body
            }
            LobeModel::Ward => {
                let $k = WardK::new(p);
                $body
            }
            LobeModel::CookTorrance => {
                let $k = CookTorranceK::new(p);
                $body
            }
            LobeModel::Lafortune => {
                let $k = LafortuneK::new(p);
                $body
            }
            LobeModel::AshikhminShirley => {
                let $k = AshikhminShirleyK::new(p);
                $body
            }
        }
    }};
}

impl LobeModel {
    /// BRDF value f(wi, wo) in 1/sr with both directions already in the lobe's own frame
    /// (z = lobe normal); 0 when either direction is below the lobe's horizon. No cosine.
    pub fn eval_local(self, params: &[f32; 3], wi: Vec3, wo: Vec3) -> f32 {
        with_kernel!(self, params, k => k.f(wi, wo))
    }

    /// The constants a kernel derives from `params`, as the GPU reads them (the renderer stores
    /// them with each dictionary lobe so that no shader recomputes them):
    ///
    /// | model | constants |
    /// | --- | --- |
    /// | Lambertian | none |
    /// | Oren-Nayar | `A / pi`, `B / pi` |
    /// | Blinn-Phong | `n`, `(n + 2) / (2 pi)` |
    /// | Ward | `1 / ax^2`, `1 / ay^2`, `1 / (4 pi ax ay)` |
    /// | Cook-Torrance | `1 / m^2`, `1 / (pi m^2)`, `F0` |
    /// | Lafortune | `Cx`, `Cz`, `n` |
    /// | Ashikhmin-Shirley | `nu`, `nv`, `(nu + nv) / 2`, `sqrt((nu + 1)(nv + 1)) / (8 pi)`, `Rs` |
    ///
    /// Unused entries are 0.
    pub fn kernel_constants(self, params: &[f32; 3]) -> [f32; 5] {
        match self {
            LobeModel::Lambertian => [0.0; 5],
            LobeModel::OrenNayar => {
                let k = OrenNayarK::new(params);
                [k.a, k.b, 0.0, 0.0, 0.0]
            }
            LobeModel::BlinnPhong => {
                let k = BlinnPhongK::new(params);
                [k.n, k.norm, 0.0, 0.0, 0.0]
            }
            LobeModel::Ward => {
                let k = WardK::new(params);
                [k.inv_ax2, k.inv_ay2, k.norm, 0.0, 0.0]
            }
            LobeModel::CookTorrance => {
                let k = CookTorranceK::new(params);
                [k.inv_m2, k.norm, k.f0, 0.0, 0.0]
            }
            LobeModel::Lafortune => {
                let k = LafortuneK::new(params);
                [k.cx, k.cz, k.n, 0.0, 0.0]
            }
            LobeModel::AshikhminShirley => {
                let k = AshikhminShirleyK::new(params);
                [k.nu, k.nv, k.n_mid, k.norm, k.rs]
            }
        }
    }
}

impl Lobe {
    /// A lobe whose normal has polar angle `theta` and azimuth `phi` (radians) in the texel frame.
    pub fn with_tilt(model: LobeModel, params: [f32; 3], theta: f32, phi: f32) -> Lobe {
        Lobe { model, params, frame: Frame::from_tilt(theta, phi) }
    }

    /// The rotated lobe p_j(wi, wo) = f_j(R_j wi, R_j wo) * max(0, n_j . wi), with `wi`, `wo` unit
    /// directions in the texel's tangent frame.
    pub fn eval(&self, wi: Vec3, wo: Vec3) -> f32 {
        let li = self.frame.to_local(wi);
        let lo = self.frame.to_local(wo);
        // n_j . wi is the local z of wi; f is 0 unless it is positive.
        self.model.eval_local(&self.params, li, lo) * li.z.max(0.0)
    }
}

/// The error of parsing a [`LobeModel`] name.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("unknown lobe model `{0}` (one of: {names})", names = LobeModel::NAMES.join(", "))]
pub struct ParseLobeModelError(pub String);

impl LobeModel {
    /// The canonical names, in id order.
    pub const NAMES: [&'static str; 7] = [
        "lambertian",
        "oren-nayar",
        "blinn-phong",
        "ward",
        "cook-torrance",
        "lafortune",
        "ashikhmin-shirley",
    ];

    /// Canonical lower-case name ("lambertian", "oren-nayar", "blinn-phong", "ward",
    /// "cook-torrance", "lafortune", "ashikhmin-shirley").
    pub fn name(self) -> &'static str {
        Self::NAMES[self as usize]
    }

    /// The family called `name`: a canonical [`LobeModel::name`] or a short alias ("lambert",
    /// "on", "phong", "bp", "ct", "laf", "as", ...), ignoring case, with `_` or ` ` accepted
    /// for `-`.
    pub fn from_name(name: &str) -> Option<LobeModel> {
        let key: String = name
            .trim()
            .chars()
            .map(|c| if c == '_' || c == ' ' { '-' } else { c.to_ascii_lowercase() })
            .collect();
        let model = match key.as_str() {
            "lambertian" | "lambert" | "diffuse" => LobeModel::Lambertian,
            "oren-nayar" | "orennayar" | "on" => LobeModel::OrenNayar,
            "blinn-phong" | "blinnphong" | "blinn" | "phong" | "bp" => LobeModel::BlinnPhong,
            "ward" => LobeModel::Ward,
            "cook-torrance" | "cooktorrance" | "ct" => LobeModel::CookTorrance,
            "lafortune" | "laf" => LobeModel::Lafortune,
            "ashikhmin-shirley" | "ashikhminshirley" | "ashikhmin" | "as" => {
                LobeModel::AshikhminShirley
            }
            _ => return None,
        };
        Some(model)
    }

    /// Number of meaningful entries at the front of [`Lobe::params`].
    pub fn param_count(self) -> usize {
        self.param_names().len()
    }

    /// Names of the parameters, in order (see [`LobeModel::param_range`] for units and ranges).
    pub fn param_names(self) -> &'static [&'static str] {
        match self {
            LobeModel::Lambertian => &[],
            LobeModel::OrenNayar => &["sigma"],
            LobeModel::BlinnPhong => &["n"],
            LobeModel::Ward => &["alpha_x", "alpha_y"],
            LobeModel::CookTorrance => &["m", "f0"],
            LobeModel::Lafortune => &["cx", "cz", "n"],
            LobeModel::AshikhminShirley => &["nu", "nv", "rs"],
        }
    }

    /// Mid-range parameters (unused entries 0).
    pub fn default_params(self) -> [f32; 3] {
        match self {
            LobeModel::Lambertian => [0.0; 3],
            LobeModel::OrenNayar => [0.3, 0.0, 0.0],
            LobeModel::BlinnPhong => [32.0, 0.0, 0.0],
            LobeModel::Ward => [0.2, 0.2, 0.0],
            LobeModel::CookTorrance => [0.3, 0.05, 0.0],
            LobeModel::Lafortune => [-1.0, 1.0, 20.0],
            LobeModel::AshikhminShirley => [100.0, 100.0, 0.05],
        }
    }

    /// Valid closed range `(min, max)` of parameter `i`; `(0, 0)` for an unused entry
    /// (`i >= param_count()`), which must then be 0.
    ///
    /// | model | parameter | range | meaning |
    /// | --- | --- | --- | --- |
    /// | Oren-Nayar | sigma | [0, pi/2] | standard deviation of the facet slope angle, radians |
    /// | Blinn-Phong | n | [1, 10000] | exponent of cos(theta_h) |
    /// | Ward | alpha_x, alpha_y | [0.01, 1] | RMS slope along lobe x and y |
    /// | Cook-Torrance | m | [0.01, 1] | Beckmann RMS slope |
    /// | Cook-Torrance | F0 | [0, 1] | Fresnel reflectance at normal incidence |
    /// | Lafortune | Cx | [-1, 1] | tangential coefficient (< 0: forward, > 0: retro) |
    /// | Lafortune | Cz | [0, 1] | normal coefficient |
    /// | Lafortune | n | [1, 1000] | exponent |
    /// | Ashikhmin-Shirley | nu, nv | [1, 10000] | exponents along lobe x and y |
    /// | Ashikhmin-Shirley | Rs | [0, 1] | Fresnel reflectance at normal incidence |
    pub fn param_range(self, i: usize) -> (f32, f32) {
        let ranges: &[(f32, f32)] = match self {
            LobeModel::Lambertian => &[],
            LobeModel::OrenNayar => &[(0.0, std::f32::consts::FRAC_PI_2)],
            LobeModel::BlinnPhong => &[(1.0, 10000.0)],
            LobeModel::Ward => &[(0.01, 1.0), (0.01, 1.0)],
            LobeModel::CookTorrance => &[(0.01, 1.0), (0.0, 1.0)],
            LobeModel::Lafortune => &[(-1.0, 1.0), (0.0, 1.0), (1.0, 1000.0)],
            LobeModel::AshikhminShirley => &[(1.0, 10000.0), (1.0, 10000.0), (0.0, 1.0)],
        };
        ranges.get(i).copied().unwrap_or((0.0, 0.0))
    }

    /// The parameters that set how narrow the lobe is, each with the lobe axis it narrows
    /// (0: the frame's x, 1: y) and whether a larger value is narrower: Blinn-Phong n, Ward
    /// alpha_x and alpha_y, Cook-Torrance m, Lafortune n, Ashikhmin-Shirley nu and nv.
    pub fn width_params(self) -> &'static [(usize, usize, bool)] {
        match self {
            LobeModel::Lambertian | LobeModel::OrenNayar => &[],
            LobeModel::BlinnPhong => &[(0, 0, true)],
            LobeModel::Ward => &[(0, 0, false), (1, 1, false)],
            LobeModel::CookTorrance => &[(0, 0, false)],
            LobeModel::Lafortune => &[(2, 0, true)],
            LobeModel::AshikhminShirley => &[(0, 0, true), (1, 1, true)],
        }
    }

    /// The lobe's angular half width at half maximum, radians, along lobe axis `axis` (0: x,
    /// 1: y): with the light at the lobe normal, the angle from the peak of f(n, wo) over views
    /// `wo` in the plane of the normal and that axis to where it first falls to half the peak
    /// (the smaller of the two sides). pi / 2 for a lobe that stays above half over the whole
    /// plane (Lambertian, broad lobes). Found on a 0.01 degree grid.
    pub fn half_width(self, params: &[f32; 3], axis: usize) -> f32 {
        const STEPS: usize = 9000;
        let (ca, sa) = if axis == 0 { (1.0, 0.0) } else { (0.0, 1.0) };
        let at = |k: usize| {
            let theta = (k as f32 / STEPS as f32 - 0.5) * PI;
            let wo = Vec3::new(theta.sin() * ca, theta.sin() * sa, theta.cos());
            self.eval_local(params, Vec3::Z, wo)
        };
        let values: Vec<f32> = (0..=STEPS).map(at).collect();
        let (peak_k, peak) = values
            .iter()
            .copied()
            .enumerate()
            .fold((STEPS / 2, 0.0f32), |best, (k, v)| if v > best.1 { (k, v) } else { best });
        if peak.is_nan() || peak <= 0.0 {
            return std::f32::consts::FRAC_PI_2;
        }
        let half = 0.5 * peak;
        // A fall at the horizon itself (the plane's ends) does not count.
        let up = (peak_k..STEPS).find(|&k| values[k] < half).map(|k| k - peak_k);
        let down = (1..=peak_k).rev().find(|&k| values[k] < half).map(|k| peak_k - k);
        match up.into_iter().chain(down).min() {
            Some(k) => k as f32 * PI / STEPS as f32,
            None => std::f32::consts::FRAC_PI_2,
        }
    }

    /// [`LobeModel::default_params`] with the Fresnel reflectance (Cook-Torrance F0,
    /// Ashikhmin-Shirley Rs) at 1, so that Schlick's factor is 1 and the lobe's shape is that
    /// of its distribution alone: the parameters [`LobeModel::resolvable_range`] measures
    /// widths at. (A small F0 makes the lobe vanish at the mirror direction and turn towards
    /// grazing angles; that is not a narrower distribution.) Each width parameter narrows its
    /// axis independently of the others at these values.
    pub fn width_reference_params(self) -> [f32; 3] {
        let mut p = self.default_params();
        match self {
            LobeModel::CookTorrance => p[1] = 1.0,
            LobeModel::AshikhminShirley => p[2] = 1.0,
            _ => {}
        }
        p
    }

    /// The range of parameter `i` narrowed so that the lobe's [`LobeModel::half_width`] along
    /// the axis the parameter narrows is at least `min_half_width` radians (the other
    /// parameters at [`LobeModel::width_reference_params`]): the bound is the first value wide enough
    /// coming from the narrow end of the range. [`LobeModel::param_range`] for a parameter that
    /// sets no width or a bound of 0. When no value is wide enough, the range collapses to the
    /// broad end.
    pub fn resolvable_range(self, i: usize, min_half_width: f32) -> (f32, f32) {
        let (lo, hi) = self.param_range(i);
        let Some(&(_, axis, larger_is_narrower)) = self.width_params().iter().find(|w| w.0 == i)
        else {
            return (lo, hi);
        };
        if min_half_width.is_nan() || min_half_width <= 0.0 {
            return (lo, hi);
        }
        let width = |v: f32| {
            let mut p = self.width_reference_params();
            p[i] = v;
            self.half_width(&p, axis)
        };
        let (broad, narrow) = if larger_is_narrower { (lo, hi) } else { (hi, lo) };
        if width(narrow) >= min_half_width {
            return (lo, hi);
        }
        // From the narrow end towards the broad one, the first value wide enough (the width
        // need not grow all the way: Ward's lobe turns towards the horizon when very broad),
        // then bisection in log space between it and the step before.
        let at = |k: usize| (narrow.ln() + (broad.ln() - narrow.ln()) * k as f32 / 64.0).exp();
        let Some(k) = (1..=64).find(|&k| width(at(k)) >= min_half_width) else {
            return (broad, broad);
        };
        let (mut ok, mut bad) = (at(k).ln(), at(k - 1).ln());
        for _ in 0..30 {
            let mid = 0.5 * (ok + bad);
            if width(mid.exp()) >= min_half_width {
                ok = mid;
            } else {
                bad = mid;
            }
        }
        let bound = ok.exp().clamp(lo, hi);
        if larger_is_narrower { (lo, bound) } else { (bound, hi) }
    }

    /// Whether f(wi, wo) = f(wo, wi) for all directions (true for all seven families in their
    /// own frame; the rotated lobe p_j, which carries the cosine n_j . wi, is not symmetric).
    pub fn is_reciprocal(self) -> bool {
        match self {
            LobeModel::Lambertian
            | LobeModel::OrenNayar
            | LobeModel::BlinnPhong
            | LobeModel::Ward
            | LobeModel::CookTorrance
            | LobeModel::Lafortune
            | LobeModel::AshikhminShirley => true,
        }
    }

    /// Whether the directional albedo, the integral of f(wi, wo) cos(theta_o) over the
    /// hemisphere of `wo`, is at most 1 for every `wi` and all parameters in range (see the
    /// module documentation for the models that are not).
    pub fn is_energy_conserving(self) -> bool {
        match self {
            LobeModel::Lambertian | LobeModel::CookTorrance | LobeModel::AshikhminShirley => true,
            LobeModel::OrenNayar
            | LobeModel::BlinnPhong
            | LobeModel::Ward
            | LobeModel::Lafortune => false,
        }
    }
}

impl std::fmt::Display for LobeModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for LobeModel {
    type Err = ParseLobeModelError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        LobeModel::from_name(s).ok_or_else(|| ParseLobeModelError(s.to_string()))
    }
}

impl Lobe {
    /// Checks that every parameter is finite and within [`LobeModel::param_range`] (unused
    /// entries 0) and that the frame is orthonormal and right-handed (tolerance 1e-4).
    pub fn validate(&self) -> Result<(), String> {
        let m = self.model;
        let names = m.param_names();
        for (i, &v) in self.params.iter().enumerate() {
            let (lo, hi) = m.param_range(i);
            let name = names.get(i).copied().unwrap_or("unused");
            if !v.is_finite() {
                return Err(format!("{m} parameter {i} ({name}) is not finite: {v}"));
            }
            if !(lo..=hi).contains(&v) {
                return Err(if i < names.len() {
                    format!("{m} parameter {i} ({name}) = {v} is outside [{lo}, {hi}]")
                } else {
                    format!(
                        "{m} takes {} parameter(s); unused entry {i} must be 0, got {v}",
                        names.len()
                    )
                });
            }
        }
        let f = &self.frame;
        let axes = [("x", f.x), ("y", f.y), ("z", f.z)];
        for (name, a) in axes {
            if !a.is_finite() {
                return Err(format!("lobe frame axis {name} is not finite: {a}"));
            }
            if (a.length() - 1.0).abs() > 1e-4 {
                return Err(format!(
                    "lobe frame axis {name} = {a} is not unit (length {})",
                    a.length()
                ));
            }
        }
        let dots = [f.x.dot(f.y), f.y.dot(f.z), f.z.dot(f.x)];
        if dots.iter().any(|d| d.abs() > 1e-4) {
            return Err(format!("lobe frame is not orthogonal (x.y, y.z, z.x = {dots:?})"));
        }
        if (f.x.cross(f.y) - f.z).length() > 1e-4 {
            return Err("lobe frame is left-handed (x cross y != z)".to_string());
        }
        Ok(())
    }
}

/// Directions stored as a struct of arrays (one slice per coordinate), the layout
/// [`Lobe::eval_many_soa`] reads.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct DirsSoa {
    pub x: Vec<f32>,
    pub y: Vec<f32>,
    pub z: Vec<f32>,
}

impl DirsSoa {
    /// The coordinates of `dirs`, split into three arrays.
    pub fn from_dirs(dirs: &[Vec3]) -> DirsSoa {
        DirsSoa {
            x: dirs.iter().map(|d| d.x).collect(),
            y: dirs.iter().map(|d| d.y).collect(),
            z: dirs.iter().map(|d| d.z).collect(),
        }
    }

    /// Number of directions (the length of the shortest coordinate array).
    pub fn len(&self) -> usize {
        self.x.len().min(self.y.len()).min(self.z.len())
    }

    /// Whether there are no directions.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Direction `i`, if there is one.
    pub fn get(&self, i: usize) -> Option<Vec3> {
        Some(Vec3::new(*self.x.get(i)?, *self.y.get(i)?, *self.z.get(i)?))
    }
}

/// p(wi, wo) for matching slices, the model fixed by `k` so that the loop has no branch on it.
#[inline(always)]
fn many_aos<K: Kernel>(k: K, fr: &Frame, wi: &[Vec3], wo: &[Vec3], out: &mut [f32]) {
    for ((o, &a), &b) in out.iter_mut().zip(wi).zip(wo) {
        let li = fr.to_local(a);
        let lo = fr.to_local(b);
        *o = k.f(li, lo) * li.z.max(0.0);
    }
}

/// [`many_aos`] over coordinate arrays.
#[inline(always)]
fn many_soa<K: Kernel>(k: K, fr: &Frame, wi: &DirsSoa, wo: &DirsSoa, out: &mut [f32]) {
    let n = out.len();
    let (ix, iy, iz) = (&wi.x[..n], &wi.y[..n], &wi.z[..n]);
    let (ox, oy, oz) = (&wo.x[..n], &wo.y[..n], &wo.z[..n]);
    for j in 0..n {
        let li = fr.to_local(Vec3::new(ix[j], iy[j], iz[j]));
        let lo = fr.to_local(Vec3::new(ox[j], oy[j], oz[j]));
        out[j] = k.f(li, lo) * li.z.max(0.0);
    }
}

impl Lobe {
    /// [`Lobe::eval`] for every pair `(wi[k], wo[k])`, written to `out[k]`; gives the same
    /// values as `eval`, bit for bit.
    ///
    /// # Panics
    ///
    /// If `wi`, `wo` and `out` differ in length.
    pub fn eval_many(&self, wi: &[Vec3], wo: &[Vec3], out: &mut [f32]) {
        assert!(
            wi.len() == out.len() && wo.len() == out.len(),
            "eval_many: wi, wo and out must have one length (got {}, {}, {})",
            wi.len(),
            wo.len(),
            out.len()
        );
        let fr = &self.frame;
        with_kernel!(self.model, &self.params, k => many_aos(k, fr, wi, wo, out))
    }

    /// [`Lobe::eval_many`] with directions as coordinate arrays.
    ///
    /// # Panics
    ///
    /// If `wi.len()`, `wo.len()` and `out.len()` differ.
    pub fn eval_many_soa(&self, wi: &DirsSoa, wo: &DirsSoa, out: &mut [f32]) {
        let ok = [&wi.x, &wi.y, &wi.z, &wo.x, &wo.y, &wo.z].iter().all(|v| v.len() == out.len());
        assert!(ok, "eval_many_soa: every coordinate array must have out's length {}", out.len());
        let fr = &self.frame;
        with_kernel!(self.model, &self.params, k => many_soa(k, fr, wi, wo, out))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::dir_from_theta_phi;
    use glam::{DVec3, Quat};
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64Mcg;
    use std::f32::consts::{FRAC_PI_2, FRAC_PI_6};
    use std::f64::consts::PI as PI64;

    #[test]
    fn half_width_matches_closed_forms() {
        // Blinn-Phong at normal incidence: f ~ cos^n(theta_o / 2), half at
        // theta_o = 2 acos(2^(-1/n)).
        for n in [5.0f32, 40.0, 300.0, 3000.0] {
            let w = LobeModel::BlinnPhong.half_width(&[n, 0.0, 0.0], 0);
            let exact = 2.0 * 0.5f32.powf(1.0 / n).acos();
            assert!((w - exact).abs() < 4e-4, "n = {n}: {w} vs {exact}");
        }
        // Lafortune [-1, 1, n] at normal incidence: f ~ cos^n(theta_o).
        let w = LobeModel::Lafortune.half_width(&[-1.0, 1.0, 20.0], 1);
        let exact = 0.5f32.powf(1.0 / 20.0).acos();
        assert!((w - exact).abs() < 4e-4, "{w} vs {exact}");
        assert_eq!(LobeModel::Lambertian.half_width(&[0.0; 3], 0), std::f32::consts::FRAC_PI_2);
    }

    #[test]
    fn half_width_is_where_the_lobe_halves() {
        // Brute force: at the returned angle from the peak the value is half the peak (to the
        // grid's resolution), for every model and axis with a width parameter.
        for m in LobeModel::ALL {
            for &(i, axis, _) in m.width_params() {
                let mut p = m.default_params();
                let (lo, hi) = m.param_range(i);
                p[i] = (lo * hi).sqrt();
                let w = m.half_width(&p, axis);
                let dir = |t: f32| {
                    let s = t.sin();
                    if axis == 0 { Vec3::new(s, 0.0, t.cos()) } else { Vec3::new(0.0, s, t.cos()) }
                };
                let f = |t: f32| m.eval_local(&p, Vec3::Z, dir(t));
                let (mut tp, mut peak) = (0.0, 0.0);
                for k in 0..=20000 {
                    let t = (k as f32 / 20000.0 - 0.5) * PI;
                    if f(t) > peak {
                        (tp, peak) = (t, f(t));
                    }
                }
                let near = [f(tp + w - 2e-4), f(tp - w + 2e-4)];
                assert!(
                    near.iter().all(|&v| v >= 0.5 * peak * 0.98),
                    "{m} axis {axis}: {near:?} inside vs peak {peak}"
                );
                let beyond = [f(tp + w + 4e-4), f(tp - w - 4e-4)];
                assert!(
                    beyond.iter().any(|&v| v < 0.5 * peak),
                    "{m} axis {axis}: {beyond:?} beyond vs peak {peak}"
                );
            }
        }
    }

    #[test]
    fn resolvable_range_bounds_the_width() {
        let min = 7.5f32.to_radians();
        for m in LobeModel::ALL {
            for i in 0..m.param_count() {
                let (lo, hi) = m.resolvable_range(i, min);
                let (flo, fhi) = m.param_range(i);
                assert!(flo <= lo && lo <= hi && hi <= fhi, "{m} {i}: [{lo}, {hi}]");
                let Some(&(_, axis, larger)) = m.width_params().iter().find(|w| w.0 == i) else {
                    assert_eq!((lo, hi), (flo, fhi), "{m} {i} sets no width");
                    continue;
                };
                let mut p = m.width_reference_params();
                p[i] = if larger { hi } else { lo };
                let w = m.half_width(&p, axis);
                // At the bound the lobe is as narrow as allowed (within the bisection and the
                // width grid), and no narrower.
                assert!(w >= min - 1e-6 && w < min + 0.01, "{m} {i}: width {w} at the bound");
            }
        }
        assert_eq!(LobeModel::BlinnPhong.resolvable_range(0, 0.0), (1.0, 10000.0));
    }

    fn rng(seed: u64) -> Pcg64Mcg {
        Pcg64Mcg::seed_from_u64(seed)
    }

    /// A direction uniformly distributed on the upper hemisphere.
    fn upper(r: &mut Pcg64Mcg) -> Vec3 {
        let z: f32 = r.random_range(0.0..1.0);
        let phi: f32 = r.random_range(0.0..std::f32::consts::TAU);
        dir_from_theta_phi(z.acos(), phi)
    }

    /// Parameters drawn uniformly from the documented ranges.
    fn random_params(m: LobeModel, r: &mut Pcg64Mcg) -> [f32; 3] {
        let mut p = [0.0; 3];
        for (i, v) in p.iter_mut().enumerate().take(m.param_count()) {
            let (lo, hi) = m.param_range(i);
            *v = r.random_range(lo..=hi);
        }
        p
    }

    fn close(a: f64, b: f64, rel: f64) -> bool {
        (a - b).abs() <= rel * a.abs().max(b.abs()) + 1e-12
    }

    #[test]
    fn fast_math_matches_std() {
        let mut worst = [0.0f64; 3];
        for i in 0..=200_000 {
            let x = -87.0 + 175.0 * i as f32 / 200_000.0;
            let e = (exp_f32(x) as f64 - (x as f64).exp()).abs() / (x as f64).exp();
            worst[0] = worst[0].max(e);
            let y = 10f32.powf(-37.0 + 37.5 * i as f32 / 200_000.0);
            let l = ln_f32(y) as f64;
            let ln = (y as f64).ln();
            worst[1] = worst[1].max((l - ln).abs() / ln.abs().max(1.0));
            let c = 0.5 + 0.5 * i as f32 / 200_000.0;
            let p = pow_f32(c, 300.0) as f64;
            let pr = (c as f64).powf(300.0);
            if pr > 1e-30 {
                worst[2] = worst[2].max((p - pr).abs() / pr);
            }
        }
        assert!(worst[0] < 3e-7 && worst[1] < 3e-7 && worst[2] < 2e-5, "{worst:?}");
        assert_eq!(exp_f32(0.0), 1.0);
        assert_eq!(ln_f32(1.0), 0.0);
        assert_eq!(pow_f32(1.0, 1e4), 1.0);
        assert_eq!(pow_f32(0.0, 0.0), 1.0);
        assert_eq!(pow_f32(0.0, 1.0), 0.0);
        assert_eq!(exp_f32(-1e30), 0.0);
        assert_eq!(exp_f32(f32::NEG_INFINITY), 0.0);
        assert!(exp_f32(1e30).is_finite());
    }

    // ---- Independent references: the formulas written with angles, in f64. ----

    /// Spherical angles of a pair: (theta_i, phi_i, theta_o, phi_o).
    type Angles = (f64, f64, f64, f64);

    fn dir64(t: f64, p: f64) -> DVec3 {
        DVec3::new(t.sin() * p.cos(), t.sin() * p.sin(), t.cos())
    }

    /// cos of the angle between wi and wo from the spherical law of cosines.
    fn cos_gamma(a: Angles) -> f64 {
        let (ti, pi, to, po) = a;
        ti.cos() * to.cos() + ti.sin() * to.sin() * (pi - po).cos()
    }

    /// (theta_h, phi_h, theta_d) of the half vector: theta_d is half the angle between wi and wo;
    /// theta_h from cos(theta_h) = (cos ti + cos to) / (2 cos theta_d); phi_h from the
    /// tangential components.
    fn half_angles(a: Angles) -> (f64, f64, f64) {
        let (ti, pi, to, po) = a;
        let td = 0.5 * cos_gamma(a).clamp(-1.0, 1.0).acos();
        let th = ((ti.cos() + to.cos()) / (2.0 * td.cos())).clamp(-1.0, 1.0).acos();
        let hx = ti.sin() * pi.cos() + to.sin() * po.cos();
        let hy = ti.sin() * pi.sin() + to.sin() * po.sin();
        (th, hy.atan2(hx), td)
    }

    fn ref_brdf(m: LobeModel, p: [f64; 3], a: Angles) -> f64 {
        let (ti, pi, to, po) = a;
        let (th, ph, td) = half_angles(a);
        let schlick = |f0: f64| f0 + (1.0 - f0) * (1.0 - td.cos()).powi(5);
        match m {
            LobeModel::Lambertian => 1.0 / PI64,
            LobeModel::OrenNayar => {
                // Oren & Nayar 1994, the qualitative model.
                let s2 = p[0] * p[0];
                let aa = 1.0 - 0.5 * s2 / (s2 + 0.33);
                let bb = 0.45 * s2 / (s2 + 0.09);
                let (al, be) = (ti.max(to), ti.min(to));
                (aa + bb * (pi - po).cos().max(0.0) * al.sin() * be.tan()) / PI64
            }
            LobeModel::BlinnPhong => (p[0] + 2.0) / (2.0 * PI64) * th.cos().powf(p[0]),
            LobeModel::Ward => {
                let (ax, ay) = (p[0], p[1]);
                let e = th.tan().powi(2)
                    * (ph.cos().powi(2) / (ax * ax) + ph.sin().powi(2) / (ay * ay));
                (-e).exp() / (4.0 * PI64 * ax * ay * (ti.cos() * to.cos()).sqrt())
            }
            LobeModel::CookTorrance => {
                let mm = p[0];
                let d = (-(th.tan() / mm).powi(2)).exp() / (PI64 * mm * mm * th.cos().powi(4));
                let g1 = 2.0 * th.cos() * to.cos() / td.cos();
                let g2 = 2.0 * th.cos() * ti.cos() / td.cos();
                let g = 1f64.min(g1).min(g2);
                d * g * schlick(p[1]) / (4.0 * ti.cos() * to.cos())
            }
            LobeModel::Lafortune => {
                let b = p[0] * ti.sin() * to.sin() * (pi - po).cos() + p[1] * ti.cos() * to.cos();
                b.max(0.0).powf(p[2])
            }
            LobeModel::AshikhminShirley => {
                let (nu, nv) = (p[0], p[1]);
                let e = nu * ph.cos().powi(2) + nv * ph.sin().powi(2);
                ((nu + 1.0) * (nv + 1.0)).sqrt() / (8.0 * PI64) * th.cos().powf(e)
                    / (td.cos() * ti.cos().max(to.cos()))
                    * schlick(p[2])
            }
        }
    }

    const PAIRS: [Angles; 5] = [
        (0.3, 0.2, 0.5, 2.9),
        (1.0, 0.0, 0.7, 3.4),
        (0.8, 1.1, 0.8, 1.1),
        (1.2, 5.0, 0.4, 0.5),
        (0.6, 4.0, 0.65, 0.9),
    ];

    fn params_for_closed_form(m: LobeModel) -> Vec<[f32; 3]> {
        match m {
            LobeModel::Lambertian => vec![[0.0; 3]],
            LobeModel::OrenNayar => vec![[0.2, 0., 0.], [0.6, 0., 0.], [1.5, 0., 0.]],
            LobeModel::BlinnPhong => vec![[1., 0., 0.], [5., 0., 0.], [40., 0., 0.]],
            LobeModel::Ward => vec![[0.3, 0.6, 0.], [0.9, 0.9, 0.], [0.5, 0.2, 0.]],
            LobeModel::CookTorrance => vec![[0.4, 0.1, 0.], [0.8, 0.9, 0.], [1.0, 0.0, 0.]],
            LobeModel::Lafortune => vec![[-0.9, 0.8, 3.], [0.7, 0.5, 2.], [-1.0, 1.0, 1.]],
            LobeModel::AshikhminShirley => vec![[20., 80., 0.1], [5., 5., 1.0], [50., 2., 0.]],
        }
    }

    #[test]
    fn every_model_matches_angle_form_reference() {
        for m in LobeModel::ALL {
            for p in params_for_closed_form(m) {
                let p64 = p.map(f64::from);
                let mut nonzero = 0;
                for a in PAIRS {
                    let (ti, pi, to, po) = a;
                    let wi = dir64(ti, pi).as_vec3();
                    let wo = dir64(to, po).as_vec3();
                    let got = m.eval_local(&p, wi, wo) as f64;
                    let want = ref_brdf(m, p64, a);
                    assert!(close(got, want, 2e-5), "{m} {p:?} {a:?}: {got} vs {want}");
                    nonzero += usize::from(want > 1e-6);
                }
                assert!(nonzero >= 3, "{m} {p:?}: too few informative pairs");
            }
        }
    }

    #[test]
    fn values_at_normal_incidence_and_mirror() {
        let z = Vec3::Z;
        let inv_pi = 1.0 / PI64;
        let at = |m: LobeModel, p: [f32; 3]| m.eval_local(&p, z, z) as f64;
        assert!(close(at(LobeModel::Lambertian, [0.; 3]), inv_pi, 1e-6));
        // Oren-Nayar at wi = z: beta = 0 so only A remains; sigma = 0 is Lambertian.
        let s2 = 0.25f64;
        let a = 1.0 - 0.5 * s2 / (s2 + 0.33);
        assert!(close(at(LobeModel::OrenNayar, [0.5, 0., 0.]), a * inv_pi, 1e-6));
        assert!(close(at(LobeModel::OrenNayar, [0.0, 0., 0.]), inv_pi, 1e-6));
        assert!(close(at(LobeModel::BlinnPhong, [30., 0., 0.]), 32.0 / (2.0 * PI64), 1e-6));
        assert!(close(at(LobeModel::Ward, [0.1, 0.4, 0.]), 1.0 / (4.0 * PI64 * 0.04), 1e-6));
        // Cook-Torrance at wi = wo = z: D = 1 / (pi m^2), G = 1, F = F0.
        let ct = 0.2 / (4.0 * PI64 * 0.25);
        assert!(close(at(LobeModel::CookTorrance, [0.5, 0.2, 0.]), ct, 1e-6));
        assert!(close(at(LobeModel::Lafortune, [-0.5, 0.9, 4.]), 0.9f64.powi(4), 1e-6));
        let asv = (11.0f64 * 101.0).sqrt() / (8.0 * PI64) * 0.3;
        assert!(close(at(LobeModel::AshikhminShirley, [10., 100., 0.3]), asv, 1e-6));
        // Mirror pair at 60 degrees: h = z for all half-vector models.
        let wi = dir_from_theta_phi(PI / 3.0, 0.4);
        let wo = Vec3::new(-wi.x, -wi.y, wi.z);
        let bp = LobeModel::BlinnPhong.eval_local(&[100., 0., 0.], wi, wo) as f64;
        assert!(close(bp, 102.0 / (2.0 * PI64), 1e-5), "{bp}");
        let ward = LobeModel::Ward.eval_local(&[0.2, 0.3, 0.], wi, wo) as f64;
        assert!(close(ward, 1.0 / (4.0 * PI64 * 0.06 * 0.5), 1e-5), "{ward}");
        // Lafortune mirror lobe (Cx = -1, Cz = 1) peaks at 1 on the mirror direction.
        let laf = LobeModel::Lafortune.eval_local(&[-1., 1., 50.], wi, wo) as f64;
        assert!(close(laf, 1.0, 1e-5), "{laf}");
    }

    #[test]
    fn reciprocity_on_random_pairs() {
        let mut r = rng(7);
        for m in LobeModel::ALL.into_iter().filter(|m| m.is_reciprocal()) {
            for _ in 0..2000 {
                let p = random_params(m, &mut r);
                let (a, b) = (upper(&mut r), upper(&mut r));
                let (fab, fba) = (m.eval_local(&p, a, b), m.eval_local(&p, b, a));
                assert!(close(fab as f64, fba as f64, 1e-6), "{m} {p:?} {a} {b}: {fab} {fba}");
            }
        }
    }

    /// Stratified Monte Carlo estimate of the directional albedo, the integral of
    /// f(wi, wo) cos(theta_o) over the hemisphere of wo, at `wi` (lobe frame). Half vectors are
    /// drawn from the density (k + 1)/(2 pi) cos^k(theta_h) on an n x n jittered grid and mapped
    /// to wo = reflect(wi, h), whose density is pdf_h / (4 h.wi); k matches the lobe's width.
    fn albedo(m: LobeModel, p: &[f32; 3], wi: Vec3, k: f64, n: usize, seed: u64) -> f64 {
        let mut r = rng(seed);
        let wi64 = wi.as_dvec3();
        let mut sum = 0.0;
        for a in 0..n {
            for b in 0..n {
                let u1 = (a as f64 + r.random::<f64>()) / n as f64;
                let u2 = (b as f64 + r.random::<f64>()) / n as f64;
                let ct = (1.0 - u1).powf(1.0 / (k + 1.0));
                let h = dir64(ct.clamp(-1.0, 1.0).acos(), 2.0 * PI64 * u2);
                let hw = h.dot(wi64);
                let wo = 2.0 * hw * h - wi64;
                if hw <= 0.0 || wo.z <= 0.0 {
                    continue;
                }
                let pdf_o = (k + 1.0) / (2.0 * PI64) * ct.powf(k) / (4.0 * hw);
                sum += m.eval_local(p, wi, wo.as_vec3()) as f64 * wo.z / pdf_o;
            }
        }
        sum / (n * n) as f64
    }

    /// A Phong exponent for the half-vector density that roughly matches the lobe's width.
    fn sampling_exponent(m: LobeModel, p: &[f32; 3]) -> f64 {
        let p = p.map(f64::from);
        match m {
            LobeModel::Lambertian | LobeModel::OrenNayar => 0.0,
            LobeModel::BlinnPhong => p[0],
            LobeModel::Ward => (1.0 / (p[0].max(p[1]).powi(2)) - 1.0).max(0.0),
            LobeModel::CookTorrance => (1.0 / (p[0] * p[0]) - 1.0).max(0.0),
            LobeModel::Lafortune => p[2] / 4.0,
            LobeModel::AshikhminShirley => p[0].min(p[1]),
        }
    }

    /// max over sigma of A + B/2, the Oren-Nayar albedo at grazing incidence (at sigma = 0.1985).
    const ON_MAX_ALBEDO: f64 = 1.0152;

    const ALBEDO_THETAS: [f32; 6] = [0.0, 0.6, 1.1, 1.4, 1.55, FRAC_PI_2 - 1e-4];

    #[test]
    fn lambertian_albedo_is_one() {
        for (j, &t) in ALBEDO_THETAS.iter().enumerate() {
            let wi = dir_from_theta_phi(t, 0.3);
            let a = albedo(LobeModel::Lambertian, &[0.; 3], wi, 0.0, 200, j as u64);
            assert!((a - 1.0).abs() < 1e-2, "theta {t}: {a}");
            // A sharper proposal must give the same integral (checks the estimator itself).
            if t < 1.2 {
                let a2 = albedo(LobeModel::Lambertian, &[0.; 3], wi, 2.0, 200, 9 + j as u64);
                assert!((a2 - 1.0).abs() < 1e-2, "theta {t}, k 2: {a2}");
            }
        }
    }

    #[test]
    fn energy_conserving_models_have_albedo_at_most_one() {
        let cases: [(LobeModel, &[[f32; 3]]); 2] = [
            (
                LobeModel::CookTorrance,
                &[[0.05, 1.0, 0.], [0.2, 1.0, 0.], [0.5, 1.0, 0.], [1.0, 1.0, 0.], [0.3, 0.04, 0.]],
            ),
            (
                LobeModel::AshikhminShirley,
                &[[1., 1., 1.], [10., 10., 1.], [20., 200., 1.], [300., 100., 1.], [50., 50., 0.]],
            ),
        ];
        for (m, ps) in cases {
            assert!(m.is_energy_conserving());
            for p in ps {
                let k = sampling_exponent(m, p);
                for (j, &t) in ALBEDO_THETAS.iter().enumerate() {
                    let a = albedo(m, p, dir_from_theta_phi(t, 0.3), k, 200, 100 + j as u64);
                    assert!(a <= 1.0 + 1e-2 && a > 0.0, "{m} {p:?} theta {t}: albedo {a}");
                }
            }
        }
        // Known values: Cook-Torrance with F = 1 and a narrow lobe reflects everything at normal
        // incidence; Ashikhmin-Shirley with nu = nv = 1 and Rs = 1 is the constant 1/(4 pi) at
        // normal incidence (h.z cancels h.wi, max(cos) = 1), so its albedo is 1/4.
        let ct = albedo(LobeModel::CookTorrance, &[0.05, 1.0, 0.], Vec3::Z, 399.0, 200, 3);
        assert!((ct - 1.0).abs() < 1e-2, "{ct}");
        let as1 = albedo(LobeModel::AshikhminShirley, &[1., 1., 1.], Vec3::Z, 1.0, 200, 4);
        assert!((as1 - 0.25).abs() < 1e-2, "{as1}");
    }

    #[test]
    fn energy_flags_match_albedo() {
        // Each model marked not energy conserving exceeds 1 somewhere in range.
        let over = |m: LobeModel, p: [f32; 3], t: f32| {
            albedo(m, &p, dir_from_theta_phi(t, 0.0), sampling_exponent(m, &p), 200, 5)
        };
        // Blinn-Phong's NDF normalisation tends to an albedo of 4 at normal incidence.
        assert!(over(LobeModel::BlinnPhong, [100., 0., 0.], 0.0) > 3.5);
        // Ward's 1 / sqrt(cos_i cos_o) grows without bound at grazing incidence.
        let w = over(LobeModel::Ward, [0.5, 0.5, 0.], 1.5706);
        assert!(w > 2.0, "{w}");
        assert!(over(LobeModel::Lafortune, [-1.0, 1.0, 1.0], 0.3) > 1.5);
        // Oren-Nayar: A + B/2 > 1 at grazing incidence for small sigma, at most ON_MAX_ALBEDO.
        let on = over(LobeModel::OrenNayar, [0.1985, 0., 0.], FRAC_PI_2 - 1e-4);
        assert!((on - ON_MAX_ALBEDO).abs() < 2e-3, "{on}");
        for s in [0.05f32, 0.1, 0.2, 0.3, 0.8, 1.5] {
            for t in ALBEDO_THETAS {
                let a = over(LobeModel::OrenNayar, [s, 0., 0.], t);
                assert!(a < ON_MAX_ALBEDO + 1e-2, "sigma {s} theta {t}: {a}");
            }
        }
        for m in
            [LobeModel::BlinnPhong, LobeModel::Ward, LobeModel::Lafortune, LobeModel::OrenNayar]
        {
            assert!(!m.is_energy_conserving(), "{m}");
        }
    }

    #[test]
    fn ward_with_equal_alphas_is_isotropic() {
        let mut r = rng(11);
        for _ in 0..500 {
            let a: f32 = r.random_range(0.01..=1.0);
            let (wi, wo) = (upper(&mut r), upper(&mut r));
            let q = Quat::from_rotation_z(r.random_range(0.0..std::f32::consts::TAU));
            let f0 = LobeModel::Ward.eval_local(&[a, a, 0.], wi, wo) as f64;
            let f1 = LobeModel::Ward.eval_local(&[a, a, 0.], q * wi, q * wo) as f64;
            assert!(close(f0, f1, 1e-4), "alpha {a}: {f0} {f1}");
        }
        // The same check fails for an anisotropic lobe (so the test can fail).
        let wi = dir_from_theta_phi(0.5, 0.0);
        let wo = dir_from_theta_phi(0.5, 2.5);
        let q = Quat::from_rotation_z(1.0);
        let p = [0.1, 0.5, 0.];
        let (f0, f1) = (
            LobeModel::Ward.eval_local(&p, wi, wo),
            LobeModel::Ward.eval_local(&p, q * wi, q * wo),
        );
        assert!(!close(f0 as f64, f1 as f64, 1e-2), "{f0} {f1}");
    }

    #[test]
    fn rotated_lobe_is_the_model_on_rotated_directions() {
        let mut r = rng(13);
        for m in LobeModel::ALL {
            for _ in 0..300 {
                let theta: f32 = r.random_range(0.01..1.2);
                let phi: f32 = r.random_range(0.0..std::f32::consts::TAU);
                let p = random_params(m, &mut r);
                let lobe = Lobe::with_tilt(m, p, theta, phi);
                // The rotation taking +z to the lobe normal about the axis z x n, built apart
                // from Frame::from_normal.
                let n = dir_from_theta_phi(theta, phi);
                let q = Quat::from_axis_angle(Vec3::Z.cross(n).normalize(), theta);
                assert!((q * Vec3::Z - n).length() < 1e-5);
                let (wi, wo) = (upper(&mut r), upper(&mut r));
                let (li, lo) = (q.inverse() * wi, q.inverse() * wo);
                let want = m.eval_local(&p, li, lo) as f64 * (n.dot(wi).max(0.0) as f64);
                let got = lobe.eval(wi, wo) as f64;
                // The two rotations differ by a few 1e-7, which moves sharp lobes: the tolerance
                // follows the lobe's slope, measured by nudging both directions by 1e-6.
                let mut slope: f64 = 0.0;
                for e in [Vec3::X, Vec3::Y, Vec3::Z, -Vec3::X, -Vec3::Y, -Vec3::Z] {
                    let (ni, no) = ((li + 1e-6 * e).normalize(), (lo - 1e-6 * e).normalize());
                    let v = m.eval_local(&p, ni, no) as f64 * (ni.z.max(0.0) as f64);
                    slope = slope.max((v - want).abs());
                }
                let tol = 1e-4 * want.abs() + 2.0 * slope + 1e-7;
                assert!((got - want).abs() <= tol, "{m} {p:?} n {n}: {got} vs {want}");
            }
            // Above the texel horizon but below the lobe's: 0.
            let lobe = Lobe::with_tilt(m, m.default_params(), 0.8, 0.0);
            let below = dir_from_theta_phi(1.4, std::f32::consts::PI);
            assert!(below.z > 0.0 && lobe.frame.z.dot(below) < 0.0);
            assert_eq!(lobe.eval(below, Vec3::Z), 0.0, "{m}");
            assert_eq!(lobe.eval(Vec3::Z, below), 0.0, "{m}");
        }
        // eval carries the lobe's own cosine: a tilted Lambertian lobe is cos(n, wi) / pi.
        let lobe = Lobe::with_tilt(LobeModel::Lambertian, [0.; 3], 0.5, 1.0);
        let wi = dir_from_theta_phi(0.9, 2.0);
        let want = lobe.frame.z.dot(wi) / PI;
        assert!((lobe.eval(wi, Vec3::Z) - want).abs() < 1e-6);
    }

    /// The parameter sets at the corners of the documented ranges, plus the defaults.
    fn extreme_params(m: LobeModel) -> Vec<[f32; 3]> {
        let k = m.param_count();
        let mut out = vec![m.default_params()];
        for bits in 0..(1u32 << k) {
            let mut p = [0.0; 3];
            for (i, v) in p.iter_mut().enumerate().take(k) {
                let (lo, hi) = m.param_range(i);
                *v = if bits >> i & 1 == 1 { hi } else { lo };
            }
            out.push(p);
        }
        out
    }

    /// Directions on a dense grid plus the special ones: the normal, just above and on the
    /// horizon, and components at the edge of f32.
    fn test_directions() -> Vec<Vec3> {
        let mut d = vec![Vec3::Z, Vec3::new(1.0, 0.0, 1e-30), Vec3::new(0.0, -1.0, 1e-7)];
        let thetas =
            [0.0, 1e-6, 1e-3, 0.2, 0.5, 0.8, 1.0, 1.2, 1.4, 1.5, 1.56, FRAC_PI_2 - 1e-4, FRAC_PI_2];
        for t in thetas {
            for k in 0..12 {
                d.push(dir_from_theta_phi(t, k as f32 * FRAC_PI_6 + 0.01));
            }
        }
        d
    }

    #[test]
    fn finite_and_non_negative_everywhere() {
        let dirs = test_directions();
        let tilts = [Frame::IDENTITY, Frame::from_tilt(0.7, 2.0), Frame::from_tilt(1.5, 0.3)];
        for m in LobeModel::ALL {
            for p in extreme_params(m) {
                for &a in &dirs {
                    let special = [
                        a,
                        Vec3::new(-a.x, -a.y, a.z),
                        -a,
                        Vec3::new(a.x, a.y, -a.z),
                        Vec3::new(-a.x, -a.y, 0.0).normalize_or(Vec3::X).with_z(1e-30),
                    ];
                    for &b in dirs.iter().chain(&special) {
                        let f = m.eval_local(&p, a, b);
                        assert!(f.is_finite() && f >= 0.0, "{m} {p:?} {a} {b}: {f}");
                        if a.z <= 0.0 || b.z <= 0.0 {
                            assert_eq!(f, 0.0, "{m} below the horizon");
                        }
                    }
                }
                for frame in tilts {
                    let lobe = Lobe { model: m, params: p, frame };
                    for &a in dirs.iter().step_by(5) {
                        for &b in &dirs {
                            let v = lobe.eval(a, b);
                            assert!(v.is_finite() && v >= 0.0, "{m} {p:?} {a} {b}: {v}");
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn eval_many_matches_eval_bit_for_bit() {
        let mut r = rng(17);
        let wi: Vec<Vec3> = (0..777).map(|_| upper(&mut r)).collect();
        let mut wo: Vec<Vec3> = (0..777).map(|_| upper(&mut r)).collect();
        wo[0] = -wo[0];
        let (si, so) = (DirsSoa::from_dirs(&wi), DirsSoa::from_dirs(&wo));
        assert_eq!(si.len(), 777);
        assert_eq!(si.get(5), Some(wi[5]));
        let mut a = vec![0.0; wi.len()];
        let mut b = vec![0.0; wi.len()];
        for m in LobeModel::ALL {
            for _ in 0..4 {
                let lobe = Lobe::with_tilt(m, random_params(m, &mut r), 0.4, 1.0);
                lobe.eval_many(&wi, &wo, &mut a);
                lobe.eval_many_soa(&si, &so, &mut b);
                for k in 0..wi.len() {
                    let e = lobe.eval(wi[k], wo[k]);
                    assert_eq!(a[k].to_bits(), e.to_bits(), "{m} eval_many [{k}]");
                    assert_eq!(b[k].to_bits(), e.to_bits(), "{m} eval_many_soa [{k}]");
                }
            }
        }
    }

    #[test]
    #[should_panic(expected = "one length")]
    fn eval_many_rejects_mismatched_lengths() {
        let lobe = Lobe::with_tilt(LobeModel::Lambertian, [0.; 3], 0.0, 0.0);
        lobe.eval_many(&[Vec3::Z; 3], &[Vec3::Z; 2], &mut [0.0; 3]);
    }

    #[test]
    fn names_aliases_and_parsing() {
        for m in LobeModel::ALL {
            assert_eq!(LobeModel::from_id(m.id()), Some(m));
            assert_eq!(LobeModel::from_name(m.name()), Some(m));
            assert_eq!(m.to_string().parse::<LobeModel>(), Ok(m));
            assert_eq!(m.to_string().to_uppercase().parse::<LobeModel>(), Ok(m));
            assert_eq!(m.param_names().len(), m.param_count());
        }
        assert_eq!(LobeModel::from_id(7), None);
        let aliases = [
            ("lambert", LobeModel::Lambertian),
            ("on", LobeModel::OrenNayar),
            ("oren_nayar", LobeModel::OrenNayar),
            ("phong", LobeModel::BlinnPhong),
            ("bp", LobeModel::BlinnPhong),
            ("ct", LobeModel::CookTorrance),
            ("laf", LobeModel::Lafortune),
            ("as", LobeModel::AshikhminShirley),
            (" Ward ", LobeModel::Ward),
        ];
        for (s, m) in aliases {
            assert_eq!(LobeModel::from_name(s), Some(m), "{s}");
        }
        let err = "gauss".parse::<LobeModel>().unwrap_err();
        assert!(err.to_string().contains("gauss") && err.to_string().contains("lafortune"));
        assert_eq!(LobeModel::from_name(""), None);
    }

    #[test]
    fn defaults_validate_and_ranges_are_ordered() {
        for m in LobeModel::ALL {
            let p = m.default_params();
            Lobe::with_tilt(m, p, 0.3, 1.0).validate().unwrap();
            for (i, &v) in p.iter().enumerate() {
                let (lo, hi) = m.param_range(i);
                assert!(lo <= hi && lo.is_finite() && hi.is_finite(), "{m} {i}");
                if i >= m.param_count() {
                    assert_eq!((lo, hi), (0.0, 0.0));
                    assert_eq!(v, 0.0);
                } else {
                    assert!(lo < hi && (lo..=hi).contains(&v), "{m} {i}");
                }
            }
            for p in extreme_params(m) {
                Lobe::with_tilt(m, p, 1.5, 4.0).validate().unwrap();
            }
        }
        assert_eq!(LobeModel::BlinnPhong.param_range(0), (1.0, 10000.0));
        assert_eq!(LobeModel::Ward.param_range(1), (0.01, 1.0));
        assert_eq!(LobeModel::CookTorrance.param_range(1), (0.0, 1.0));
        assert_eq!(LobeModel::Lafortune.param_range(2), (1.0, 1000.0));
        assert_eq!(LobeModel::AshikhminShirley.param_range(0), (1.0, 10000.0));
    }

    #[test]
    fn validate_rejects_bad_lobes() {
        let good = Lobe::with_tilt(LobeModel::Ward, [0.2, 0.3, 0.0], 0.2, 0.0);
        let bad = |f: &dyn Fn(&mut Lobe), what: &str| {
            let mut l = good;
            f(&mut l);
            let e = l.validate().unwrap_err();
            assert!(e.contains(what), "{e}");
        };
        bad(&|l| l.params[0] = f32::NAN, "not finite");
        bad(&|l| l.params[1] = 0.001, "outside [0.01, 1]");
        bad(&|l| l.params[1] = f32::INFINITY, "not finite");
        bad(&|l| l.params[2] = 1.0, "unused entry 2");
        bad(&|l| l.frame.z *= 1.1, "not unit");
        bad(&|l| l.frame.x = -l.frame.x, "left-handed");
        bad(&|l| l.frame.y = l.frame.z, "not orthogonal");
        bad(&|l| l.frame.x = Vec3::NAN, "not finite");
        good.validate().unwrap();
    }
}
