// spmm.wgsl: SPMM and raw-BTF evaluation, the GPU twin of `velvet_spmm::Spmm::eval_taps`
// (same order of operations) and of `velvet_btf::BtfInterpolator::interpolate`.
//
// No bindings (reads the heap and the material table of heap.wgsl). The packed layout is
// documented on `layout::GpuMaterial` and in docs/FORMATS.md ("GPU material heap").
//
// Light-independent work is split from the per-light work: `spmm_hit` reads once per hit what
// every light needs (the texel's cluster and lobe count, its RGB residual coefficients or
// scalar scales, the view direction's three interpolation weights);
// `spmm_eval_pair` is the per-light part, for two light directions at a time: what depends on
// the texel and the view only (each lobe's index, weight and record and the view direction in
// its frame, the light table's header, the scalar layout's coefficient codes and scales) is
// read once for both, and so is a residual tap the two directions share. `spmm_eval_hit` is
// one direction alone. The frame kernel (its lights and AO ray) and the test kernel go through
// these; both modules declare the pipeline constant PAIR_LIGHTS (whether `spmm_eval_pair` is
// ever called with two directions), which picks the scalar layout's code sums.

// Residual components: all of them.
const ALL_COMPONENTS: u32 = 0xffffffffu;

struct SpmmTexel {
    index: u32,
    cluster: u32,
    count: u32,
}

fn spmm_texel(m: Material, t: u32) -> SpmmTexel {
    return SpmmTexel(t, hbyte(m.clusters, t), hbyte(m.counts, t));
}

// RGB-layout residual coefficients kept in registers per hit (models with more read the heap
// per light). The lobes are not kept: each light direction reads a texel's lobe indices,
// weights and dictionary records again (from the cache), which holds fewer registers across
// the light loop and measured faster than keeping four of them per hit (BENCHMARKS.md).
const SHARED_COEFFS: u32 = 8u;

struct SpmmHit {
    tx: SpmmTexel,
    coeff: array<f32, 8>,    // residual coefficients (components <= SHARED_COEFFS)
    mean: f32,               // the mean's weight: 1, or the mean's scale of an snorm8 basis
    qscale: f32,             // scalar components: the texel's coefficient scale 2^e
    vw: DirWeights,          // the view direction's weights
}

// Coefficient words per texel (`layout::BasisFormat::coeff_stride`): K, and for an snorm8
// basis one more, the texel's cluster mean scale, after the K coefficients (which the packer
// multiplied by their components' scales). Scalar components (`layout::scalar_coeff_stride`):
// 8-bit codes, 16 bytes per group of 4 components (12 codes), word 3 the texel's scale 2^e.
fn coeff_stride(m: Material) -> u32 {
    if ((m.flags & MAT_RESIDUAL_SCALAR) != 0u) {
        return scalar_group_words(m);
    }
    return m.components + select(0u, 1u, (m.flags & MAT_BASIS_SNORM8) != 0u);
}

// Words of a scalar-layout model's groups of 4 components, 4 ceil(K / 4): a texel's
// coefficient codes (`layout::scalar_coeff_stride`), and the component scales of a cluster's
// scale table, the mean's scale after them (`layout::scalar_mean_scale_word`).
fn scalar_group_words(m: Material) -> u32 {
    return 4u * ((m.components + 3u) / 4u);
}

// Heap word of the scale table of cluster `cluster` (scalar components,
// `layout::scalar_scale_stride`): the component scales s_k at words k, the mean's s_0 at word
// `scalar_group_words`.
fn scale_base(m: Material, cluster: u32) -> u32 {
    return m.scales + cluster * (scalar_group_words(m) + 4u);
}

fn spmm_hit(m: Material, t: u32, wo: vec3f) -> SpmmHit {
    var h: SpmmHit;
    h.tx = spmm_texel(m, t);
    let coeff_base = m.coeffs + t * coeff_stride(m);
    // Scalar components read their coefficients per light pair (`spmm_residual_scalar_pair`).
    let rgb = (m.flags & MAT_RESIDUAL_SCALAR) == 0u;
    for (var c = 0u; c < SHARED_COEFFS; c++) {
        if (rgb && c < m.components) {
            h.coeff[c] = hf(coeff_base + c);
        }
    }
    h.mean = 1.0;
    h.qscale = 0.0;
    if (!rgb) {
        h.mean = hf(scale_base(m, h.tx.cluster) + scalar_group_words(m));
        if (m.components > 0u) {
            h.qscale = hf(coeff_base + 3u);
        }
    } else if ((m.flags & MAT_BASIS_SNORM8) != 0u) {
        h.mean = hf(coeff_base + m.components);
    }
    h.vw = dir_weights(m.view_table, wo);
    return h;
}

// Two light directions' results at one hit (`b` is zero where only `a` is evaluated).
struct SpmmPair {
    a: vec3f,
    b: vec3f,
}

fn pair_add(x: SpmmPair, y: SpmmPair) -> SpmmPair {
    return SpmmPair(x.a + y.a, x.b + y.b);
}

// The analytic part at `wia` and, where `two`, `wib`: sum over the texel's lobes of weight *
// p(wi, wo), in stored order.
fn spmm_analytic_pair(m: Material, h: SpmmHit, wia: vec3f, wib: vec3f, wo: vec3f, two: bool) -> SpmmPair {
    var out = SpmmPair(vec3f(0.0), vec3f(0.0));
    let first = hw(m.dict_offsets + h.tx.cluster);
    let slot0 = h.tx.index * m.max_lobes;
    for (var j = 0u; j < h.tx.count; j++) {
        let slot = slot0 + j;
        let rec = m.dict + (first + hu16(m.indices, slot)) * 16u;
        let w = hvec3(m.weights + slot * 3u);
        let p = lobe_eval_pair(rec, wia, wib, wo, two);
        out.a += w * p.x;
        out.b += w * p.y;
    }
    return out;
}

// Heap words of one (view, light) pair of the cluster basis (`layout::basis_pair_words`): f16
// packs the K + 1 RGB vectors 3 halves each, f32 stores them RGBA, snorm8 3 bytes each; a
// multiple of 4 words.
fn basis_pair_words(m: Material) -> u32 {
    let k1 = m.components + 1u;
    var words = 4u * k1;
    if ((m.flags & MAT_BASIS_F16) != 0u) {
        words = (3u * k1 + 1u) / 2u;
    }
    if ((m.flags & MAT_BASIS_SNORM8) != 0u) {
        words = (3u * k1 + 3u) / 4u;
    }
    return (words + 3u) & ~3u;
}

// RGB of basis vector `k` (0 = mean) of the pair at heap word `pair_base`, word by word (the
// path of models with more than SHARED_COEFFS components); an snorm8 vector comes without its
// scale (code / 127 on its curve).
fn basis_rgb(m: Material, pair_base: u32, k: u32) -> vec3f {
    let j = 3u * k;
    if ((m.flags & MAT_BASIS_F16) != 0u) {
        return vec3f(hhalf(pair_base, j), hhalf(pair_base, j + 1u), hhalf(pair_base, j + 2u));
    }
    if ((m.flags & MAT_BASIS_SNORM8) != 0u) {
        let square = (m.flags & MAT_BASIS_SQUARE) != 0u;
        return vec3f(
            hsnorm8(pair_base, j, square),
            hsnorm8(pair_base, j + 1u, square),
            hsnorm8(pair_base, j + 2u, square),
        );
    }
    return hvec3(pair_base + k * 4u);
}

// One tap of an f16 basis: sum over vectors k <= kk of a_k * vector k, where a_0 = 1 (the
// mean) and a_1..a_8 = `ca`, `cb` (zero beyond kk), for K <= SHARED_COEFFS. The pair's words
// are read 16 bytes at a time, only as many loads as kk needs (ceil(ceil(3 (kk + 1) / 2) / 4));
// half j of the pair is channel j % 3 of vector j / 3. Written out in full (no arrays, no
// dynamic indices) so that everything stays in registers.
fn tap_f16(pair_base: u32, ca: vec4f, cb: vec4f, kk: u32) -> vec3f {
    let loads = ((3u * (kk + 1u) + 1u) / 2u + 3u) / 4u;
    var s = vec3f(0.0);
    if (loads > 0u) {
        let q = hw4(pair_base + 0u);
        let v0 = unpack2x16float(q.x);
        s.x += 1.0 * v0.x;
        s.y += 1.0 * v0.y;
        let v1 = unpack2x16float(q.y);
        s.z += 1.0 * v1.x;
        s.x += ca.x * v1.y;
        let v2 = unpack2x16float(q.z);
        s.y += ca.x * v2.x;
        s.z += ca.x * v2.y;
        let v3 = unpack2x16float(q.w);
        s.x += ca.y * v3.x;
        s.y += ca.y * v3.y;
    }
    if (loads > 1u) {
        let q = hw4(pair_base + 4u);
        let v0 = unpack2x16float(q.x);
        s.z += ca.y * v0.x;
        s.x += ca.z * v0.y;
        let v1 = unpack2x16float(q.y);
        s.y += ca.z * v1.x;
        s.z += ca.z * v1.y;
        let v2 = unpack2x16float(q.z);
        s.x += ca.w * v2.x;
        s.y += ca.w * v2.y;
        let v3 = unpack2x16float(q.w);
        s.z += ca.w * v3.x;
        s.x += cb.x * v3.y;
    }
    if (loads > 2u) {
        let q = hw4(pair_base + 8u);
        let v0 = unpack2x16float(q.x);
        s.y += cb.x * v0.x;
        s.z += cb.x * v0.y;
        let v1 = unpack2x16float(q.y);
        s.x += cb.y * v1.x;
        s.y += cb.y * v1.y;
        let v2 = unpack2x16float(q.z);
        s.z += cb.y * v2.x;
        s.x += cb.z * v2.y;
        let v3 = unpack2x16float(q.w);
        s.y += cb.z * v3.x;
        s.z += cb.z * v3.y;
    }
    if (loads > 3u) {
        let q = hw4(pair_base + 12u);
        let v0 = unpack2x16float(q.x);
        s.x += cb.w * v0.x;
        s.y += cb.w * v0.y;
        let v1 = unpack2x16float(q.y);
        s.z += cb.w * v1.x;
    }
    return s;
}

// One tap of an f32 basis: as `tap_f16`, one 16-byte load (RGBA) per vector k <= kk.
fn tap_f32(pair_base: u32, ca: vec4f, cb: vec4f, kk: u32) -> vec3f {
    var s = vec3f(0.0);
    if (kk >= 0u) {
        s += 1.0 * hf4(pair_base + 0u).xyz;
    }
    if (kk >= 1u) {
        s += ca.x * hf4(pair_base + 4u).xyz;
    }
    if (kk >= 2u) {
        s += ca.y * hf4(pair_base + 8u).xyz;
    }
    if (kk >= 3u) {
        s += ca.z * hf4(pair_base + 12u).xyz;
    }
    if (kk >= 4u) {
        s += ca.w * hf4(pair_base + 16u).xyz;
    }
    if (kk >= 5u) {
        s += cb.x * hf4(pair_base + 20u).xyz;
    }
    if (kk >= 6u) {
        s += cb.y * hf4(pair_base + 24u).xyz;
    }
    if (kk >= 7u) {
        s += cb.z * hf4(pair_base + 28u).xyz;
    }
    if (kk >= 8u) {
        s += cb.w * hf4(pair_base + 32u).xyz;
    }
    return s;
}

// One tap of an snorm8 basis: as `tap_f16` with the mean weighted by `a0` (the mean's scale)
// and `ca`, `cb` the coefficients times their components' scales, all three divided by 127
// (linear curve) or 127^2 (square curve, `square`) since the bytes come as unscaled codes
// (`codes8x4`). Byte j of the pair is channel j % 3 of vector j / 3; the 3 (kk + 1) bytes take
// one 16-byte load up to kk = 4, two up to kk = 8 (ceil(ceil(3 (kk + 1) / 4) / 4)).
fn tap_snorm8(pair_base: u32, a0: f32, ca: vec4f, cb: vec4f, kk: u32, square: bool) -> vec3f {
    let loads = ((3u * (kk + 1u) + 3u) / 4u + 3u) / 4u;
    var s = vec3f(0.0);
    if (loads > 0u) {
        let q = hw4(pair_base + 0u);
        let v0 = codes8x4(q.x, square);
        s.x += a0 * v0.x;
        s.y += a0 * v0.y;
        s.z += a0 * v0.z;
        s.x += ca.x * v0.w;
        let v1 = codes8x4(q.y, square);
        s.y += ca.x * v1.x;
        s.z += ca.x * v1.y;
        s.x += ca.y * v1.z;
        s.y += ca.y * v1.w;
        let v2 = codes8x4(q.z, square);
        s.z += ca.y * v2.x;
        s.x += ca.z * v2.y;
        s.y += ca.z * v2.z;
        s.z += ca.z * v2.w;
        let v3 = codes8x4(q.w, square);
        s.x += ca.w * v3.x;
        s.y += ca.w * v3.y;
        s.z += ca.w * v3.z;
        s.x += cb.x * v3.w;
    }
    if (loads > 1u) {
        let q = hw4(pair_base + 4u);
        let v0 = codes8x4(q.x, square);
        s.y += cb.x * v0.x;
        s.z += cb.x * v0.y;
        s.x += cb.y * v0.z;
        s.y += cb.y * v0.w;
        let v1 = codes8x4(q.y, square);
        s.z += cb.y * v1.x;
        s.x += cb.z * v1.y;
        s.y += cb.z * v1.z;
        s.z += cb.z * v1.w;
        let v2 = codes8x4(q.z, square);
        s.x += cb.w * v2.x;
        s.y += cb.w * v2.y;
        s.z += cb.w * v2.z;
    }
    return s;
}

// The residual interpolated with the 9 taps (view weights `h.vw`, light weights `lw`), with the
// first `k_limit` components (clamped to K); taps of weight 0 are skipped.
fn spmm_residual(m: Material, h: SpmmHit, lw: DirWeights, k_limit: u32) -> vec3f {
    let kk = min(k_limit, m.components);
    let f16_basis = (m.flags & MAT_BASIS_F16) != 0u;
    let snorm8_basis = (m.flags & MAT_BASIS_SNORM8) != 0u;
    let square = (m.flags & MAT_BASIS_SQUARE) != 0u;
    let per_pair = basis_pair_words(m);
    let pairs = m.n_views * m.n_lights;
    let cluster_base = m.basis + h.tx.cluster * pairs * per_pair;
    let coeff_base = m.coeffs + h.tx.index * coeff_stride(m);
    let in_registers = m.components <= SHARED_COEFFS;
    // The kept coefficients as the taps' weights of vectors 1..=8; zero beyond kk.
    let ca = vec4f(
        select(0.0, h.coeff[0], kk >= 1u),
        select(0.0, h.coeff[1], kk >= 2u),
        select(0.0, h.coeff[2], kk >= 3u),
        select(0.0, h.coeff[3], kk >= 4u),
    );
    let cb = vec4f(
        select(0.0, h.coeff[4], kk >= 5u),
        select(0.0, h.coeff[5], kk >= 6u),
        select(0.0, h.coeff[6], kk >= 7u),
        select(0.0, h.coeff[7], kk >= 8u),
    );
    // An snorm8 tap reads unscaled codes: its weights carry the curve's 1 / 127 or 1 / 127^2.
    let code_scale = select(1.0 / 127.0, 1.0 / 16129.0, square);
    let a0_codes = h.mean * code_scale;
    let ca_codes = ca * code_scale;
    let cb_codes = cb * code_scale;
    var s = vec3f(0.0);
    for (var va = 0u; va < 3u; va++) {
        for (var lb = 0u; lb < 3u; lb++) {
            let w = h.vw.w[va] * lw.w[lb];
            if (w == 0.0) {
                continue;
            }
            let pair_base = cluster_base + (h.vw.ids[va] * m.n_lights + lw.ids[lb]) * per_pair;
            // Formats and paths no bound material uses are compiled out (BASIS_FORMATS,
            // WIDE_COMPONENTS).
            var r = vec3f(0.0);
            if (!WIDE_COMPONENTS || in_registers) {
                if ((BASIS_FORMATS & 1u) != 0u && f16_basis) {
                    r = tap_f16(pair_base, ca, cb, kk);
                } else if ((BASIS_FORMATS & 4u) != 0u && snorm8_basis) {
                    r = tap_snorm8(pair_base, a0_codes, ca_codes, cb_codes, kk, square);
                } else if ((BASIS_FORMATS & 2u) != 0u) {
                    r = tap_f32(pair_base, ca, cb, kk);
                }
            } else {
                r = h.mean * basis_rgb(m, pair_base, 0u);
                for (var c = 0u; c < kk; c++) {
                    r = r + hf(coeff_base + c) * basis_rgb(m, pair_base, c + 1u);
                }
            }
            s = s + w * r;
        }
    }
    return s;
}

// Heap words of one (view, light) pair of a scalar-layout basis (`layout::scalar_pair_words`):
// the mean's 3 codes and K more, padded to a multiple of 4 words.
fn scalar_pair_words(m: Material) -> u32 {
    return (((3u + m.components + 3u) / 4u) + 3u) & ~3u;
}

// Heap word of the scalar-layout basis of the hit's cluster.
fn scalar_cluster_base(m: Material, h: SpmmHit) -> u32 {
    return m.basis + h.tx.cluster * m.n_views * m.n_lights * scalar_pair_words(m);
}

// Components the scalar taps read in at most two 16-byte loads a pair
// (`layout::SCALAR_FAST_COMPONENTS`).
const SCALAR_FAST_COMPONENTS: u32 = 29u;

// The RGB coefficient codes of group `g` (components 4 g to 4 g + 3): one 16-byte load of
// its 12 codes, component-major, channel-minor (`qa` = component 4 g and the red of 4 g + 1,
// ...; word 3 is not a code).
struct GroupWords {
    qa: vec4f,
    qb: vec4f,
    qc: vec4f,
}

fn group_words(coeff_base: u32, g: u32) -> GroupWords {
    let q = hw4(coeff_base + 4u * g);
    return GroupWords(vec4f(unpack4xI8(q.x)), vec4f(unpack4xI8(q.y)), vec4f(unpack4xI8(q.z)));
}

// Components 4 g to 4 g + 3 below `kk` weighted by their RGB coefficient codes `q`: `sums`
// holds the 4 components' code sums over the taps times their scales. Components past `kk`
// (the live limit) are selected away.
fn group_rgb(q: GroupWords, j0: u32, kk: u32, sums: vec4f) -> vec3f {
    var s = q.qa.xyz * sums.x;
    s += select(vec3f(0.0), vec3f(q.qa.w, q.qb.x, q.qb.y) * sums.y, kk > j0 + 1u);
    s += select(vec3f(0.0), vec3f(q.qb.z, q.qb.w, q.qc.x) * sums.z, kk > j0 + 2u);
    s += select(vec3f(0.0), q.qc.yzw * sums.w, kk > j0 + 3u);
    return s;
}

// Group `g` of the scalar layout for both light directions (`sa`, and `sb` where `two`): its
// coefficient codes and its four component scales are read once; none, and no load, where
// `kk <= 4 g`.
fn scalar_group_pair(coeff_base: u32, scales: u32, g: u32, kk: u32, sa: vec4f, sb: vec4f, two: bool) -> SpmmPair {
    let j0 = 4u * g;
    var out = SpmmPair(vec3f(0.0), vec3f(0.0));
    if (kk <= j0 || SCALAR_COMPONENTS <= j0) {
        return out;
    }
    let q = group_words(coeff_base, g);
    let sc = hf4(scales + 4u * g);
    out.a = group_rgb(q, j0, kk, sa * sc);
    if (two) {
        out.b = group_rgb(q, j0, kk, sb * sc);
    }
    return out;
}

// The code sums of a light direction's 9 taps in the scalar layout (K <=
// SCALAR_FAST_COMPONENTS): `b0` = (mean, component 0), `b1`..`b3` = components 1 to 12 (a
// pair's first 16 bytes), `b4`..`b7` = components 13 to 28 (its second 16 bytes, read only
// from K = 14); each sum only where `kk` reaches it.
struct ScalarSums {
    b0: vec4f,
    b1: vec4f,
    b2: vec4f,
    b3: vec4f,
    b4: vec4f,
    b5: vec4f,
    b6: vec4f,
    b7: vec4f,
}

// `s` plus `x` times the codes of the (view, light) pair at heap word `pair_base`, each word
// added as soon as it is decoded; only the loads and sums `kk` reaches.
fn tap_fma(s: ScalarSums, pair_base: u32, x: f32, kk: u32, square: bool) -> ScalarSums {
    var o = s;
    let q = hw4(pair_base);
    o.b0 += x * codes8x4(q.x, square);
    if (SCALAR_COMPONENTS > 1u && kk > 1u) {
        o.b1 += x * codes8x4(q.y, square);
    }
    if (SCALAR_COMPONENTS > 5u && kk > 5u) {
        o.b2 += x * codes8x4(q.z, square);
    }
    if (SCALAR_COMPONENTS > 9u && kk > 9u) {
        o.b3 += x * codes8x4(q.w, square);
    }
    if (SCALAR_COMPONENTS > 13u && kk > 13u) {
        let r = hw4(pair_base + 4u);
        o.b4 += x * codes8x4(r.x, square);
        if (SCALAR_COMPONENTS > 17u && kk > 17u) {
            o.b5 += x * codes8x4(r.y, square);
        }
        if (SCALAR_COMPONENTS > 21u && kk > 21u) {
            o.b6 += x * codes8x4(r.z, square);
        }
        if (SCALAR_COMPONENTS > 25u && kk > 25u) {
            o.b7 += x * codes8x4(r.w, square);
        }
    }
    return o;
}

// The code sums of one light direction (`spmm_eval_hit`, and every evaluation of a pipeline
// built without PAIR_LIGHTS).
fn scalar_sums(m: Material, h: SpmmHit, lw: DirWeights, kk: u32) -> ScalarSums {
    let square = (m.flags & MAT_BASIS_SQUARE) != 0u;
    let per_pair = scalar_pair_words(m);
    let cluster_base = scalar_cluster_base(m, h);
    var s: ScalarSums;
    for (var va = 0u; va < 3u; va++) {
        for (var lb = 0u; lb < 3u; lb++) {
            let w = h.vw.w[va] * lw.w[lb];
            if (w == 0.0) {
                continue;
            }
            s = tap_fma(s, cluster_base + (h.vw.ids[va] * m.n_lights + lw.ids[lb]) * per_pair, w,
                kk, square);
        }
    }
    return s;
}

struct ScalarSumsPair {
    a: ScalarSums,
    b: ScalarSums,
}

// As `tap_fma` for two directions' sums at once, `xa` into `s.a` and `xb` into `s.b`, from
// one load and one decoding of each word.
fn tap_fma_pair(s: ScalarSumsPair, pair_base: u32, xa: f32, xb: f32, kk: u32, square: bool) -> ScalarSumsPair {
    var o = s;
    let q = hw4(pair_base);
    let v0 = codes8x4(q.x, square);
    o.a.b0 += xa * v0;
    o.b.b0 += xb * v0;
    if (SCALAR_COMPONENTS > 1u && kk > 1u) {
        let v = codes8x4(q.y, square);
        o.a.b1 += xa * v;
        o.b.b1 += xb * v;
    }
    if (SCALAR_COMPONENTS > 5u && kk > 5u) {
        let v = codes8x4(q.z, square);
        o.a.b2 += xa * v;
        o.b.b2 += xb * v;
    }
    if (SCALAR_COMPONENTS > 9u && kk > 9u) {
        let v = codes8x4(q.w, square);
        o.a.b3 += xa * v;
        o.b.b3 += xb * v;
    }
    if (SCALAR_COMPONENTS > 13u && kk > 13u) {
        let r = hw4(pair_base + 4u);
        let v4 = codes8x4(r.x, square);
        o.a.b4 += xa * v4;
        o.b.b4 += xb * v4;
        if (SCALAR_COMPONENTS > 17u && kk > 17u) {
            let v = codes8x4(r.y, square);
            o.a.b5 += xa * v;
            o.b.b5 += xb * v;
        }
        if (SCALAR_COMPONENTS > 21u && kk > 21u) {
            let v = codes8x4(r.z, square);
            o.a.b6 += xa * v;
            o.b.b6 += xb * v;
        }
        if (SCALAR_COMPONENTS > 25u && kk > 25u) {
            let v = codes8x4(r.w, square);
            o.a.b7 += xa * v;
            o.b.b7 += xb * v;
        }
    }
    return o;
}

// The slot (0 to 2) of the first of `ids` equal to `id`, 3 where none is.
fn first_slot(ids: vec3<u32>, id: u32) -> u32 {
    return select(select(select(3u, 2u, ids.z == id), 1u, ids.y == id), 0u, ids.x == id);
}

// `s` plus the view taps of captured light direction `light`, each at its view weight times
// `wl` (a tap of weight 0 skipped), the cluster's basis at heap word `cluster_base`.
fn light_taps(s: ScalarSums, m: Material, h: SpmmHit, cluster_base: u32, light: u32, wl: f32, kk: u32, square: bool) -> ScalarSums {
    let per_pair = scalar_pair_words(m);
    var o = s;
    for (var va = 0u; va < 3u; va++) {
        let x = h.vw.w[va] * wl;
        if (x == 0.0) {
            continue;
        }
        o = tap_fma(o, cluster_base + (h.vw.ids[va] * m.n_lights + light) * per_pair, x, kk,
            square);
    }
    return o;
}

// Where each of `lwb`'s light slots goes among `lwa`'s: the first of a's slots with its
// direction, or none (3).
fn slots_in_a(lwa: DirWeights, lwb: DirWeights) -> vec3<u32> {
    return vec3<u32>(
        first_slot(lwa.ids, lwb.ids.x),
        first_slot(lwa.ids, lwb.ids.y),
        first_slot(lwa.ids, lwb.ids.z),
    );
}

// `lwb`'s weight on `lwa`'s light slot `lb`: the sum of its slots that go there (`into_a`,
// `slots_in_a`).
fn weight_in_a(lwb: DirWeights, into_a: vec3<u32>, lb: u32) -> f32 {
    return select(0.0, lwb.w.x, into_a.x == lb) + select(0.0, lwb.w.y, into_a.y == lb)
        + select(0.0, lwb.w.z, into_a.z == lb);
}

// The code sums of light directions `lwa` and, where `two`, `lwb` (zero otherwise), in a
// pipeline built with PAIR_LIGHTS. The two share the view taps, and often light taps too
// (nearby lights fall in the same triangle of captured directions, or share a corner of it):
// each captured light direction of `a` is read once for both, with `b`'s weight where `b` has
// it (0 where not), then the light directions only `b` has. A tap of weight 0 is skipped. Nine
// taps' loads and decoding instead of eighteen where the triangles are the same; eighteen
// where they share no corner.
fn scalar_sums_pair(m: Material, h: SpmmHit, lwa: DirWeights, lwb: DirWeights, kk: u32, two: bool) -> ScalarSumsPair {
    let square = (m.flags & MAT_BASIS_SQUARE) != 0u;
    let per_pair = scalar_pair_words(m);
    let cluster_base = scalar_cluster_base(m, h);
    let into_a = slots_in_a(lwa, lwb);
    var s: ScalarSumsPair;
    for (var lb = 0u; lb < 3u; lb++) {
        var wb = 0.0;
        if (two) {
            wb = weight_in_a(lwb, into_a, lb);
        }
        let wa = lwa.w[lb];
        let light = lwa.ids[lb];
        for (var va = 0u; va < 3u; va++) {
            let xa = h.vw.w[va] * wa;
            let xb = h.vw.w[va] * wb;
            if (xa == 0.0 && xb == 0.0) {
                continue;
            }
            s = tap_fma_pair(s, cluster_base + (h.vw.ids[va] * m.n_lights + light) * per_pair, xa,
                xb, kk, square);
        }
    }
    if (two) {
        for (var lb = 0u; lb < 3u; lb++) {
            if (into_a[lb] != 3u) {
                continue;
            }
            let wb = lwb.w[lb];
            let light = lwb.ids[lb];
            for (var va = 0u; va < 3u; va++) {
                let xb = h.vw.w[va] * wb;
                if (xb == 0.0) {
                    continue;
                }
                s.b = tap_fma(s.b, cluster_base + (h.vw.ids[va] * m.n_lights + light) * per_pair,
                    xb, kk, square);
            }
        }
    }
    return s;
}

// The 8-bit code of component `j`, channel `ch` of a scalar-layout texel whose coefficients
// start at `coeff_base` (byte 3 (j % 4) + ch of group j / 4).
fn coeff_code(coeff_base: u32, j: u32, ch: u32) -> f32 {
    let b = 3u * (j & 3u) + ch;
    return f32(unpack4xI8(hw(coeff_base + 4u * (j >> 2u) + (b >> 2u)))[b & 3u]);
}

// The scalar-layout residual of one light direction for models past SCALAR_FAST_COMPONENTS,
// byte by byte (`hsnorm8`), first `kk` components.
fn scalar_bytewise(m: Material, h: SpmmHit, lw: DirWeights, kk: u32) -> vec3f {
    let square = (m.flags & MAT_BASIS_SQUARE) != 0u;
    let per_pair = scalar_pair_words(m);
    let cluster_base = scalar_cluster_base(m, h);
    let coeff_base = m.coeffs + h.tx.index * coeff_stride(m);
    let scales = scale_base(m, h.tx.cluster);
    var s = vec3f(0.0);
    for (var va = 0u; va < 3u; va++) {
        for (var lb = 0u; lb < 3u; lb++) {
            let w = h.vw.w[va] * lw.w[lb];
            if (w == 0.0) {
                continue;
            }
            let pair_base = cluster_base + (h.vw.ids[va] * m.n_lights + lw.ids[lb]) * per_pair;
            var r = h.mean * vec3f(
                hsnorm8(pair_base, 0u, square),
                hsnorm8(pair_base, 1u, square),
                hsnorm8(pair_base, 2u, square),
            );
            for (var j = 0u; j < kk; j++) {
                let c = vec3f(coeff_code(coeff_base, j, 0u), coeff_code(coeff_base, j, 1u), coeff_code(coeff_base, j, 2u));
                r = r + c * (h.qscale * hf(scales + j) * hsnorm8(pair_base, 3u + j, square));
            }
            s = s + w * r;
        }
    }
    return s;
}

// `scalar_bytewise` at `lwa` and, where `two`, at `lwb` (`b` = 0 otherwise).
fn scalar_bytewise_pair(m: Material, h: SpmmHit, lwa: DirWeights, lwb: DirWeights, kk: u32, two: bool) -> SpmmPair {
    var r = SpmmPair(scalar_bytewise(m, h, lwa, kk), vec3f(0.0));
    if (two) {
        r.b = scalar_bytewise(m, h, lwb, kk);
    }
    return r;
}

// The RGB-layout residual (`spmm_residual`) at `lwa` and, where `two`, at `lwb` (`b` = 0
// otherwise).
fn spmm_residual_rgb_pair(m: Material, h: SpmmHit, lwa: DirWeights, lwb: DirWeights, k_limit: u32, two: bool) -> SpmmPair {
    var r = SpmmPair(spmm_residual(m, h, lwa, k_limit), vec3f(0.0));
    if (two) {
        r.b = spmm_residual(m, h, lwb, k_limit);
    }
    return r;
}

// Light-side interpolation weights of two directions (`b` = `a` where only one is evaluated).
struct LightWeightsPair {
    a: DirWeights,
    b: DirWeights,
}

// The light-side weights of `wia` and, where `two`, `wib`, each of them through `pick_corner`
// with its pick (`pa`, `pb`; negative: all three corners). The light table's header is read
// here, once for both directions, rather than held in registers across the light loop.
fn light_weights_pair(m: Material, wia: vec3f, wib: vec3f, two: bool, pa: f32, pb: f32) -> LightWeightsPair {
    let lt = load_table(m.light_table);
    let a = pick_corner(dir_weights_t(lt, wia), pa);
    var b = a;
    if (two) {
        b = pick_corner(dir_weights_t(lt, wib), pb);
    }
    return LightWeightsPair(a, b);
}

// Stochastic interpolation of the light side (the ambient-occlusion direction's, whose
// estimate is random anyway): for `u` in [0, 1), the one corner of `lw` whose interval of
// [0, 1) (the corners' weights in turn) holds `u`, at weight 1, so that a uniform `u` picks
// corner j with probability w_j and the residual's expectation over `u` is its interpolation
// over the three corners; its 3 view taps are read instead of 9. `u` < 0: `lw` itself.
fn pick_corner(lw: DirWeights, u: f32) -> DirWeights {
    if (u < 0.0) {
        return lw;
    }
    var id = lw.ids.z;
    if (u < lw.w.x) {
        id = lw.ids.x;
    } else if (u < lw.w.x + lw.w.y) {
        id = lw.ids.y;
    }
    return DirWeights(vec3<u32>(id), vec3f(1.0, 0.0, 0.0));
}

// The scalar-layout residual interpolated with the 9 taps at light weights `lwa` and, where
// `two`, `lwb`, first `k_limit` components (clamped to K). Linear in the taps: each
// component's code is summed over the taps with the taps' weights first (`scalar_sums_pair`,
// which reads a tap the two directions share once), then times its component's scale and
// weighted by the texel's RGB coefficient codes (both read once for both directions), that sum
// times the texel's 2^e, and the mean by its scale; the curve's 1 / 127 or 1 / 127^2 is
// applied once at the end. Models with more components read byte by byte (`scalar_bytewise`).
fn spmm_residual_scalar_pair(m: Material, h: SpmmHit, lwa: DirWeights, lwb: DirWeights, k_limit: u32, two: bool) -> SpmmPair {
    let kk = min(k_limit, m.components);
    if (SCALAR_COMPONENTS > SCALAR_FAST_COMPONENTS && m.components > SCALAR_FAST_COMPONENTS) {
        return scalar_bytewise_pair(m, h, lwa, lwb, kk, two);
    }
    // A pipeline that shades one direction at a time keeps the one-direction sums (and their
    // registers).
    var sums: ScalarSumsPair;
    if (PAIR_LIGHTS) {
        sums = scalar_sums_pair(m, h, lwa, lwb, kk, two);
    } else {
        sums.a = scalar_sums(m, h, lwa, kk);
    }
    return scalar_combine(m, h, sums.a, sums.b, kk, two);
}

// The scalar-layout residual from code sums `sa` (and `sb` where `two`): each component's sum
// times its scale, weighted by the texel's RGB coefficient codes, times the texel's 2^e, plus
// the mean by its scale, times the curve's 1 / 127 or 1 / 127^2.
fn scalar_combine(m: Material, h: SpmmHit, sa: ScalarSums, sb: ScalarSums, kk: u32, two: bool) -> SpmmPair {
    let coeff_base = m.coeffs + h.tx.index * coeff_stride(m);
    let scales = scale_base(m, h.tx.cluster);
    var s = SpmmPair(vec3f(0.0), vec3f(0.0));
    s = pair_add(s, scalar_group_pair(coeff_base, scales, 0u, kk, vec4f(sa.b0.w, sa.b1.xyz), vec4f(sb.b0.w, sb.b1.xyz), two));
    s = pair_add(s, scalar_group_pair(coeff_base, scales, 1u, kk, vec4f(sa.b1.w, sa.b2.xyz), vec4f(sb.b1.w, sb.b2.xyz), two));
    s = pair_add(s, scalar_group_pair(coeff_base, scales, 2u, kk, vec4f(sa.b2.w, sa.b3.xyz), vec4f(sb.b2.w, sb.b3.xyz), two));
    s = pair_add(s, scalar_group_pair(coeff_base, scales, 3u, kk, vec4f(sa.b3.w, sa.b4.xyz), vec4f(sb.b3.w, sb.b4.xyz), two));
    s = pair_add(s, scalar_group_pair(coeff_base, scales, 4u, kk, vec4f(sa.b4.w, sa.b5.xyz), vec4f(sb.b4.w, sb.b5.xyz), two));
    s = pair_add(s, scalar_group_pair(coeff_base, scales, 5u, kk, vec4f(sa.b5.w, sa.b6.xyz), vec4f(sb.b5.w, sb.b6.xyz), two));
    s = pair_add(s, scalar_group_pair(coeff_base, scales, 6u, kk, vec4f(sa.b6.w, sa.b7.xyz), vec4f(sb.b6.w, sb.b7.xyz), two));
    s = pair_add(s, scalar_group_pair(coeff_base, scales, 7u, kk, vec4f(sa.b7.w, 0.0, 0.0, 0.0), vec4f(sb.b7.w, 0.0, 0.0, 0.0), two));
    s = SpmmPair(h.mean * sa.b0.xyz + h.qscale * s.a, h.mean * sb.b0.xyz + h.qscale * s.b);
    let code_scale = select(1.0 / 127.0, 1.0 / 16129.0, (m.flags & MAT_BASIS_SQUARE) != 0u);
    return SpmmPair(s.a * code_scale, s.b * code_scale);
}

// An SPMM at light directions `wia` and, where `two`, `wib` (`b` = 0 otherwise), view
// direction `wo`, all three above the horizon (the callers check); `k_limit` residual
// components (ALL_COMPONENTS for all); the material's MAT_RESIDUAL_OFF flag drops the
// residual; `pa` and `pb` pick each direction's light-side corner (`pick_corner`; negative:
// all three). Each direction's result is what `spmm_eval_hit` gives for it alone.
fn spmm_eval_pair(m: Material, h: SpmmHit, wia: vec3f, wib: vec3f, wo: vec3f, k_limit: u32, two: bool, pa: f32, pb: f32) -> SpmmPair {
    var out = spmm_analytic_pair(m, h, wia, wib, wo, two);
    if ((m.flags & MAT_RESIDUAL_OFF) == 0u) {
        let lw = light_weights_pair(m, wia, wib, two, pa, pb);
        var r: SpmmPair;
        if ((BASIS_FORMATS & 8u) != 0u && (m.flags & MAT_RESIDUAL_SCALAR) != 0u) {
            r = spmm_residual_scalar_pair(m, h, lw.a, lw.b, k_limit, two);
        } else {
            r = spmm_residual_rgb_pair(m, h, lw.a, lw.b, k_limit, two);
        }
        out = pair_add(out, r);
    }
    return out;
}

// Scalar-layout residuals summed over a hit's light directions before the texel's colours
// (the frame kernel's FOLD_LIGHTS, where every direction's irradiance is one colour times a
// scalar): the residual is linear in the code sums, and the code sums are linear in the taps'
// weights, so the sum over directions of (scalar x residual) is one `scalar_combine` of the
// directions' code sums, each weighted by its scalar. `acc` holds the sums between the
// directions; `spmm_fold_residual` turns them into the residual once per hit.

// `acc` plus `xa` times the code sums of light direction `lwa` and, where `two`, `xb` times
// those of `lwb`, each tap that the two share read once (as `scalar_sums_pair`, one set of
// sums); a tap of weight 0 is skipped.
fn scalar_sums_fold(m: Material, h: SpmmHit, lwa: DirWeights, lwb: DirWeights, xa: f32, xb: f32, kk: u32, two: bool, acc: ScalarSums) -> ScalarSums {
    let square = (m.flags & MAT_BASIS_SQUARE) != 0u;
    let cluster_base = scalar_cluster_base(m, h);
    let into_a = slots_in_a(lwa, lwb);
    var s = acc;
    for (var lb = 0u; lb < 3u; lb++) {
        var wl = xa * lwa.w[lb];
        if (two) {
            wl += xb * weight_in_a(lwb, into_a, lb);
        }
        s = light_taps(s, m, h, cluster_base, lwa.ids[lb], wl, kk, square);
    }
    if (two) {
        for (var lb = 0u; lb < 3u; lb++) {
            if (into_a[lb] == 3u) {
                s = light_taps(s, m, h, cluster_base, lwb.ids[lb], xb * lwb.w[lb], kk, square);
            }
        }
    }
    return s;
}

// Whether `spmm_eval_pair_fold` sums material `m`'s residual into its `acc` (a scalar layout
// read in 16-byte loads, residual on) rather than returning it.
fn spmm_folds(m: Material) -> bool {
    return (BASIS_FORMATS & 8u) != 0u && (MATERIAL_KINDS & (1u << KIND_SPMM)) != 0u
        && m.kind == KIND_SPMM
        && (m.flags & MAT_RESIDUAL_SCALAR) != 0u && (m.flags & MAT_RESIDUAL_OFF) == 0u
        && !(SCALAR_COMPONENTS > SCALAR_FAST_COMPONENTS && m.components > SCALAR_FAST_COMPONENTS);
}

// As `spmm_eval_pair`, but where `spmm_folds(m)` the residual is not in the result: its code
// sums, times `xa` (and `xb` for `wib` where `two`), are added to `acc` instead. Other
// residual layouts are in the result as in `spmm_eval_pair` (and never read the pair's sums).
fn spmm_eval_pair_fold(m: Material, h: SpmmHit, wia: vec3f, wib: vec3f, wo: vec3f, k_limit: u32, two: bool, pa: f32, pb: f32, xa: f32, xb: f32, acc: ptr<function, ScalarSums>) -> SpmmPair {
    let out = spmm_analytic_pair(m, h, wia, wib, wo, two);
    if ((m.flags & MAT_RESIDUAL_OFF) != 0u) {
        return out;
    }
    let lw = light_weights_pair(m, wia, wib, two, pa, pb);
    let kk = min(k_limit, m.components);
    if (spmm_folds(m)) {
        *acc = scalar_sums_fold(m, h, lw.a, lw.b, xa, xb, kk, two, *acc);
        return out;
    }
    if ((BASIS_FORMATS & 8u) != 0u && (m.flags & MAT_RESIDUAL_SCALAR) != 0u) {
        return pair_add(out, scalar_bytewise_pair(m, h, lw.a, lw.b, kk, two));
    }
    return pair_add(out, spmm_residual_rgb_pair(m, h, lw.a, lw.b, k_limit, two));
}

// The residual of the code sums `acc` that `spmm_eval_pair_fold` summed at a hit of material
// `m` (where `spmm_folds(m)`), first `k_limit` components.
fn spmm_fold_residual(m: Material, h: SpmmHit, acc: ScalarSums, k_limit: u32) -> vec3f {
    var none: ScalarSums;
    return scalar_combine(m, h, acc, none, min(k_limit, m.components), false).a;
}

// An SPMM at (wi, wo), one light direction alone, its light side picked by `pick`
// (`pick_corner`; negative: all three corners).
fn spmm_eval_hit(m: Material, h: SpmmHit, wi: vec3f, wo: vec3f, k_limit: u32, pick: f32) -> vec3f {
    if (wi.z <= 0.0 || wo.z <= 0.0) {
        return vec3f(0.0);
    }
    return spmm_eval_pair(m, h, wi, wi, wo, k_limit, false, pick, pick).a;
}

// A raw BTF (f16 RGB per texel and (view, light) pair) at (wi, wo) by 9-tap interpolation.
fn btf_eval(m: Material, t: u32, vw: DirWeights, lt: DirTable, wi: vec3f) -> vec3f {
    if (wi.z <= 0.0) {
        return vec3f(0.0);
    }
    let lw = dir_weights_t(lt, wi);
    let pairs = m.n_views * m.n_lights;
    let base = t * pairs * 3u;
    var s = vec3f(0.0);
    for (var a = 0u; a < 3u; a++) {
        for (var b = 0u; b < 3u; b++) {
            let w = vw.w[a] * lw.w[b];
            if (w == 0.0) {
                continue;
            }
            let i = base + (vw.ids[a] * m.n_lights + lw.ids[b]) * 3u;
            s = s + w * vec3f(hhalf(m.btf, i), hhalf(m.btf, i + 1u), hhalf(m.btf, i + 2u));
        }
    }
    return s;
}
