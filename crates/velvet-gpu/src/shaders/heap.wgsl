// heap.wgsl: the material heap and the material table (bind group 0).
//
// Bindings (group 0):
//   0..=7  heap0..heap7: array<u32>, read-only storage. One logical array of u32 words split
//          into slices of 2^HEAP_SHIFT words each (`crate::heap::Heap`); unused slices are bound
//          to a one-word dummy buffer.
//   8      materials: array<Material>, read-only storage (Rust mirror: `layout::GpuMaterial`).
//   9      heap_v4: heap0 again, as array<vec4<u32>>, for 16-byte loads (`hw4`) of the records
//          the layout aligns to 4 words; used only when the heap is one slice.
//
// Pipeline constants (overrides): HEAP_SHIFT (log2 of words per slice), HEAP_SLICES (1..=8).
// Every offset stored in a Material or a table header is a word index into the logical heap.

override HEAP_SHIFT: u32 = 28u;
override HEAP_SLICES: u32 = 1u;
// What the bound materials use (`gpu_util::Specialization`): code for anything else is left
// out when the pipeline is compiled. MATERIAL_KINDS: bit 1 << KIND_* per kind present;
// BASIS_FORMATS: 1 f16, 2 f32, 4 snorm8 per SPMM basis format present, 8 where some SPMM has
// scalar residual components; WIDE_COMPONENTS: some SPMM with RGB components has more than
// SHARED_COEFFS; SCALAR_COMPONENTS: the most components of an SPMM with scalar ones (the
// scalar path's accumulators, loads and groups past it are left out). The defaults compile
// everything.
override MATERIAL_KINDS: u32 = 0x1fu;
override BASIS_FORMATS: u32 = 15u;
override WIDE_COMPONENTS: bool = true;
override SCALAR_COMPONENTS: u32 = 0xffffffffu;

const PI: f32 = 3.14159265358979;
const FRAC_1_PI: f32 = 0.318309886183791;
const LOG2_E: f32 = 1.44269504088896;
const MIN_POSITIVE: f32 = 1.17549435e-38;

// Material kinds (`layout::MaterialKindId`).
const KIND_LAMBERT: u32 = 0u;
const KIND_GGX: u32 = 1u;
const KIND_MIRROR: u32 = 2u;
const KIND_SPMM: u32 = 3u;
const KIND_BTF: u32 = 4u;

// Material flags.
const MAT_BASIS_F16: u32 = 1u;
const MAT_RESIDUAL_OFF: u32 = 2u;
const MAT_BASIS_SNORM8: u32 = 4u;
const MAT_BASIS_SQUARE: u32 = 8u;
const MAT_RESIDUAL_SCALAR: u32 = 16u;

// One material, 36 words (Rust mirror: `layout::GpuMaterial`).
struct Material {
    kind: u32,
    flags: u32,
    width: u32,
    height: u32,
    albedo: vec4f,      // lambert / ggx diffuse albedo (rgb); w = GGX alpha
    f0: vec4f,          // ggx Schlick F0 (rgb); w = 1 / tile size in metres
    mirror: vec4f,      // added ideal mirror reflectance (rgb); w = cos(pattern rotation)
    rot_sin: f32,       // sin(pattern rotation)
    n_views: u32,
    n_lights: u32,
    components: u32,    // K, residual components stored
    max_lobes: u32,     // lobe slots per texel (the fixed stride)
    clusters: u32,      // u8 per texel: cluster id
    counts: u32,        // u8 per texel: lobe count m
    indices: u32,       // u16 per lobe slot: index into the cluster's dictionary
    weights: u32,       // 3 f32 per lobe slot: RGB weight
    coeffs: u32,        // K f32 per texel: residual coefficients (snorm8 basis: K + 1; scalar: 8-bit, see spmm.wgsl)
    dict_offsets: u32,  // u32 per cluster: first lobe of its dictionary
    dict: u32,          // 16 words per dictionary lobe (`layout::LOBE_WORDS`)
    basis: u32,         // per cluster, per (view, light) pair, K + 1 RGB vectors (f16, f32 or snorm8)
    view_table: u32,    // direction table header (`layout::TABLE_WORDS` words)
    light_table: u32,
    btf: u32,           // raw BTF: per texel, per (view, light) pair, RGB f16 (3 halves)
    scales: u32,        // scalar SPMM: per cluster its component scales, then the mean's (spmm.wgsl)
    pad0: u32,
    pad1: u32,
    pad2: u32,
}

@group(0) @binding(0) var<storage, read> heap0: array<u32>;
@group(0) @binding(1) var<storage, read> heap1: array<u32>;
@group(0) @binding(2) var<storage, read> heap2: array<u32>;
@group(0) @binding(3) var<storage, read> heap3: array<u32>;
@group(0) @binding(4) var<storage, read> heap4: array<u32>;
@group(0) @binding(5) var<storage, read> heap5: array<u32>;
@group(0) @binding(6) var<storage, read> heap6: array<u32>;
@group(0) @binding(7) var<storage, read> heap7: array<u32>;
@group(0) @binding(8) var<storage, read> materials: array<Material>;
@group(0) @binding(9) var<storage, read> heap_v4: array<vec4<u32>>;

// Word `i` of the logical heap.
fn hw(i: u32) -> u32 {
    if (HEAP_SLICES == 1u) {
        return heap0[i];
    }
    let j = i & ((1u << HEAP_SHIFT) - 1u);
    switch (i >> HEAP_SHIFT) {
        case 0u: { return heap0[j]; }
        case 1u: { return heap1[j]; }
        case 2u: { return heap2[j]; }
        case 3u: { return heap3[j]; }
        case 4u: { return heap4[j]; }
        case 5u: { return heap5[j]; }
        case 6u: { return heap6[j]; }
        default: { return heap7[j]; }
    }
}

// Words `i..i + 4` of the logical heap in one load; `i` must be a multiple of 4 (slices hold a
// multiple of 4 words, so the four never straddle two).
fn hw4(i: u32) -> vec4<u32> {
    if (HEAP_SLICES == 1u) {
        return heap_v4[i >> 2u];
    }
    return vec4<u32>(hw(i), hw(i + 1u), hw(i + 2u), hw(i + 3u));
}

fn hf4(i: u32) -> vec4f {
    return bitcast<vec4f>(hw4(i));
}

fn hf(i: u32) -> f32 {
    return bitcast<f32>(hw(i));
}

fn hvec3(i: u32) -> vec3f {
    return vec3f(hf(i), hf(i + 1u), hf(i + 2u));
}

// Byte `i` of the byte array starting at word `base`.
fn hbyte(base: u32, i: u32) -> u32 {
    return (hw(base + (i >> 2u)) >> ((i & 3u) * 8u)) & 0xffu;
}

// u16 number `i` of the u16 array starting at word `base`.
fn hu16(base: u32, i: u32) -> u32 {
    return (hw(base + (i >> 1u)) >> ((i & 1u) * 16u)) & 0xffffu;
}

// f16 number `i` of the f16 array starting at word `base`.
fn hhalf(base: u32, i: u32) -> f32 {
    let v = unpack2x16float(hw(base + (i >> 1u)));
    return select(v.x, v.y, (i & 1u) == 1u);
}

// The four signed bytes of word `q` as numbers, unscaled: the code c (linear curve) or c |c|
// (square curve), that is 127 u or 127^2 u |u| with u = code / 127 (`hsnorm8`). The
// residual taps multiply their weights by 1 / 127 or 1 / 127^2 once instead (no divide, no
// clamp per byte; codes are -127..=127, `velvet_spmm::snorm8`).
fn codes8x4(q: u32, square: bool) -> vec4f {
    let c = vec4f(unpack4xI8(q));
    return c * select(vec4f(1.0), abs(c), square);
}

// snorm8 number `i` of the byte array starting at word `base` on its curve: u = code / 127
// (`unpack4x8snorm`), or u |u| on the square curve (`velvet_spmm::snorm8::Curve`).
fn hsnorm8(base: u32, i: u32, square: bool) -> f32 {
    let u = unpack4x8snorm(hw(base + (i >> 2u)))[i & 3u];
    return u * select(1.0, abs(u), square);
}
