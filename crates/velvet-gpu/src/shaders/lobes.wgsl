// lobes.wgsl: the seven SPMM lobe families, the GPU twin of `velvet_brdf::lobe`.
//
// No bindings. A dictionary lobe is 16 heap words (`layout::LOBE_WORDS`), 4-word aligned:
//   0      model id (`velvet_brdf::LobeModel::id`)
//   1..6   the kernel constants (`LobeModel::kernel_constants`)
//   6..9   the lobe frame's x axis, 9..12 its y axis, 12..15 its z axis (the lobe normal), all in
//          the texel's tangent frame
//   15     unused
//
// The formulas, guards and their sources are documented in velvet-brdf's lobe module. Where the
// CPU uses polynomial exp/ln (so that its loops vectorise) the GPU uses the hardware exp2/log2;
// the two agree to about 1e-6 relative for the exponents in range.

const COS_EPSILON: f32 = 1e-4;

fn fast_exp(x: f32) -> f32 {
    return select(exp2(max(x, -87.0) * LOG2_E), 0.0, x < -87.0);
}

// x^y for x >= 0, y >= 0; 0^0 = 1 (as the CPU's pow_f32).
fn fast_pow(x: f32, y: f32) -> f32 {
    let e = y * log2(max(x, MIN_POSITIVE));
    return select(exp2(max(e, -126.0)), 0.0, e < -125.5);
}

fn schlick(f0: f32, c: f32) -> f32 {
    let m = clamp(1.0 - c, 0.0, 1.0);
    let m2 = m * m;
    return f0 + (1.0 - f0) * (m2 * m2 * m);
}

struct HalfVec {
    hxy2: f32,
    cos_h: f32,
    tan2_h: f32,
    cos_d: f32,
}

fn half_vec(wi: vec3f, wo: vec3f) -> HalfVec {
    let h = wi + wo;
    let hxy2 = h.x * h.x + h.y * h.y;
    let hz = max(h.z, 0.0);
    let hz2 = max(hz * hz, MIN_POSITIVE);
    let len = max(max(sqrt(hxy2 + hz * hz), hz), MIN_POSITIVE);
    return HalfVec(hxy2, min(hz / len, 1.0), hxy2 / hz2, 0.5 * len);
}

// f(wi, wo) of model `model` with constants `c` (lobe frame), both directions above the horizon.
fn lobe_f(model: u32, c0: f32, c1: f32, c2: f32, c3: f32, c4: f32, wi: vec3f, wo: vec3f) -> f32 {
    switch (model) {
        case 0u: {
            return FRAC_1_PI;
        }
        case 1u: {
            // Oren-Nayar 1994, qualitative model: A/pi + B/pi max(0, cos dphi) sin a tan b.
            let c = max(wi.x * wo.x + wi.y * wo.y, 0.0);
            let d = max(max(wi.z, wo.z), MIN_POSITIVE);
            return c0 + c1 * (c / d);
        }
        case 2u: {
            // Normalised Blinn-Phong.
            let h = half_vec(wi, wo);
            return c1 * fast_pow(h.cos_h, c0);
        }
        case 3u: {
            // Ward 1992, eq. 5a, Cartesian form.
            let h = wi + wo;
            let hz2 = max(h.z * h.z, MIN_POSITIVE);
            let e = (h.x * h.x * c0 + h.y * h.y * c1) / hz2;
            let ci = max(wi.z, COS_EPSILON);
            let co = max(wo.z, COS_EPSILON);
            return c2 * fast_exp(-e) / sqrt(ci * co);
        }
        case 4u: {
            // Cook-Torrance: Beckmann D, V-cavity G, Schlick F, / (4 ci co).
            let h = half_vec(wi, wo);
            let t = min(h.tan2_h, 1e12);
            let sec2 = 1.0 + t;
            let d = c1 * fast_exp(-t * c0) * (sec2 * sec2);
            let ci = max(wi.z, COS_EPSILON);
            let co = max(wo.z, COS_EPSILON);
            let g = min(2.0 * h.cos_h * min(ci, co) / max(h.cos_d, COS_EPSILON), 1.0);
            let f = schlick(c2, h.cos_d);
            return d * g * f / (4.0 * ci * co);
        }
        case 5u: {
            // Lafortune et al. 1997, one lobe with Cx = Cy.
            let b = c0 * (wi.x * wo.x + wi.y * wo.y) + c1 * (wi.z * wo.z);
            return fast_pow(max(b, 0.0), c2);
        }
        default: {
            // Ashikhmin & Shirley 2000, specular term.
            let hv = wi + wo;
            let h = half_vec(wi, wo);
            var e = c2;
            if (h.hxy2 > MIN_POSITIVE) {
                e = (c0 * hv.x * hv.x + c1 * hv.y * hv.y) / h.hxy2;
            }
            let ci = max(wi.z, COS_EPSILON);
            let co = max(wo.z, COS_EPSILON);
            let den = max(h.cos_d, COS_EPSILON) * max(ci, co);
            let f = schlick(c4, h.cos_d);
            return c3 * fast_pow(h.cos_h, e) * f / den;
        }
    }
}

// A dictionary lobe record as the evaluation reads it: model, constants, frame axes.
struct LobeRec {
    model: u32,
    c: vec3f,    // constants 0 to 2
    c34: vec2f,  // constants 3 and 4
    fx: vec3f,
    fy: vec3f,
    fz: vec3f,   // the lobe normal
}

// The record at heap word `rec` (a multiple of 4: four 16-byte loads).
fn lobe_load(rec: u32) -> LobeRec {
    let q0 = hw4(rec);
    let q1 = hf4(rec + 4u);
    let q2 = hf4(rec + 8u);
    let q3 = hf4(rec + 12u);
    return LobeRec(q0.x, bitcast<vec3f>(q0.yzw), q1.xy, vec3f(q1.z, q1.w, q2.x), q2.yzw, q3.xyz);
}

// A texel-frame direction in the lobe's frame.
fn lobe_dir(r: LobeRec, d: vec3f) -> vec3f {
    return vec3f(dot(r.fx, d), dot(r.fy, d), dot(r.fz, d));
}

// f(li, lo) max(0, li.z) for directions already in the lobe's frame.
fn lobe_at(r: LobeRec, li: vec3f, lo: vec3f) -> f32 {
    if (li.z <= 0.0 || lo.z <= 0.0) {
        return 0.0;
    }
    return lobe_f(r.model, r.c.x, r.c.y, r.c.z, r.c34.x, r.c34.y, li, lo) * li.z;
}

// The rotated lobe p(wi, wo) = f(R wi, R wo) max(0, n . wi) of the dictionary lobe at heap
// word `rec` at two light directions and one view direction (x: `wia`, y: `wib`, 0 unless
// `two`), all in the texel frame: the record is read and `wo` rotated once for both.
fn lobe_eval_pair(rec: u32, wia: vec3f, wib: vec3f, wo: vec3f, two: bool) -> vec2f {
    let r = lobe_load(rec);
    let lo = lobe_dir(r, wo);
    var p = vec2f(lobe_at(r, lobe_dir(r, wia), lo), 0.0);
    if (two) {
        p.y = lobe_at(r, lobe_dir(r, wib), lo);
    }
    return p;
}
