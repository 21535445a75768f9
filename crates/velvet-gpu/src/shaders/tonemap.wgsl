// tonemap.wgsl: accumulated radiance to display colour (workgroup 8 x 8).
//
// Bindings (group 0):
//   0 accum: array<vec4f>, read (rgb radiance sum, w = samples), as written by frame.wgsl
//   1 out: texture_storage_2d<rgba8unorm, write>
//   2 params: uniform TonemapUniform (Rust mirror: layout::GpuTonemap)
//
// Colour = sRGB(tonemap(exposure * sum / samples)); the CPU twin is `tonemap::display_rgb`.

struct TonemapUniform {
    width: u32,
    height: u32,
    mode: u32,       // 0 Khronos PBR Neutral, 1 clamp
    pad0: u32,
    exposure: f32,   // linear scale
    pad1: f32,
    pad2: f32,
    pad3: f32,
}

@group(0) @binding(0) var<storage, read> accum_in: array<vec4f>;
@group(0) @binding(1) var out_image: texture_storage_2d<rgba8unorm, write>;
@group(0) @binding(2) var<uniform> tm: TonemapUniform;

// Khronos PBR Neutral tone mapper (Khronos 3D Commerce, 2024).
fn pbr_neutral(c: vec3f) -> vec3f {
    let start = 0.8 - 0.04;
    let desat = 0.15;
    let x = min(c.x, min(c.y, c.z));
    let offset = select(0.04, x - 6.25 * x * x, x < 0.08);
    var col = c - offset;
    let peak = max(col.x, max(col.y, col.z));
    if (peak < start) {
        return col;
    }
    let d = 1.0 - start;
    let new_peak = 1.0 - d * d / (peak + d - start);
    col = col * (new_peak / peak);
    let g = 1.0 - 1.0 / (desat * (peak - new_peak) + 1.0);
    return mix(col, vec3f(new_peak), g);
}

fn srgb_encode(c: vec3f) -> vec3f {
    let x = clamp(c, vec3f(0.0), vec3f(1.0));
    let lo = x * 12.92;
    let hi = 1.055 * pow(x, vec3f(1.0 / 2.4)) - 0.055;
    return select(hi, lo, x <= vec3f(0.0031308));
}

@compute @workgroup_size(8, 8)
fn tonemap(@builtin(global_invocation_id) gid: vec3<u32>) {
    if (gid.x >= tm.width || gid.y >= tm.height) {
        return;
    }
    let a = accum_in[gid.y * tm.width + gid.x];
    let lin = max(a.xyz / max(a.w, 1.0), vec3f(0.0)) * tm.exposure;
    var mapped = clamp(lin, vec3f(0.0), vec3f(1.0));
    if (tm.mode == 0u) {
        mapped = pbr_neutral(lin);
    }
    textureStore(out_image, vec2<i32>(gid.xy), vec4f(srgb_encode(mapped), 1.0));
}
