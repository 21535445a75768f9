// frame.wgsl: one progressive frame, one invocation per pixel (a workgroup a tile of pixels).
//
// Bindings:
//   group 0: the material heap and table (heap.wgsl)
//   group 1: 0..=2 geometry (trace.wgsl); 3 lights: array<Light> (Rust mirror: layout::GpuLight)
//   group 2: 0 accum: array<vec4f>, read-write, one per pixel (rgb radiance sum, w = samples)
//            1 frame: uniform FrameUniform with a dynamic offset (Rust mirror: layout::GpuFrame)
//            2 counters: RayCounters, read-write (Rust mirror: layout::GpuRayCounters); written
//              only by the pipeline built with COUNT_RAYS = true (the benchmark's counting pass)
//
// Per pixel and frame: a jittered primary ray; at each hit one shadow ray per point light and one
// ambient-occlusion ray (cosine-distributed, stratified over frames by a per-pixel rotated R2
// sequence; with AO_PICK an SPMM's residual in its direction from one light-side corner
// picked at random, `pick_corner`), and the light-independent shading work (surface frame, texel,
// view-side interpolation weights) once. With PAIR_LIGHTS every shadow ray of a chunk of 32 lights
// is traced first, two point lights' in one traversal (`occluded_pair`; lights 0 and 1, 2 and 3,
// ...; the renderer sends the lights in nearest-neighbour pairs), with the AO ray, into a mask of
// the directions that reach the hit; only then the light-independent work, so that it holds no
// registers during the traversals; the directions of the mask are then shaded two at a time, the AO
// direction last (`shade_eval_pair`: an SPMM reads what depends on the texel and the view once for
// both). Where the lights and the ambient light share a colour (FOLD_LIGHTS), an SPMM's
// scalar-layout residual is not evaluated per direction: its code sums, each direction's weighted
// by its irradiance over that colour, are summed over the chunk's directions and weighted by the
// texel's coefficients once. Without PAIR_LIGHTS the light-independent work comes first and each
// direction is traced and shaded in turn.
// Then an ideal specular reflection ray while the material has a mirror reflectance and the
// depth allows. Frame 0 overwrites the accumulation; later frames add to it.

struct Light {
    position: vec4f,   // metres; w unused
    intensity: vec4f,  // radiant intensity per channel, W/sr; w = its largest channel
}

const FRAME_AO: u32 = 1u;
const FRAME_JITTER: u32 = 2u;
const NO_HIT: u32 = 0xffffffffu;

struct FrameUniform {
    origin: vec4f,     // camera position; w = tan(fov_y / 2)
    forward: vec4f,    // w = width / height
    right: vec4f,      // w = the ambient radiance's largest channel
    up: vec4f,         // w = ray offset, metres
    ambient: vec4f,    // ambient radiance (rgb); w = AO distance, metres
    width: u32,
    height: u32,
    frame_index: u32,
    light_count: u32,
    specular_depth: u32,
    flags: u32,
    components: u32,   // residual component limit (ALL_COMPONENTS for all)
    node_count: u32,
    seed: u32,
    tint_r: f32,       // with FOLD_LIGHTS the colour every light and the ambient light share,
    tint_g: f32,       // largest channel 1: their radiant intensity and radiance are
    tint_b: f32,       // `intensity.w` and `right.w` times it
}

override COUNT_RAYS: bool = false;
// Shade the incoming directions two at a time (`renderer::PAIR_LIGHTS_FROM`).
override PAIR_LIGHTS: bool = true;
// With PAIR_LIGHTS: the lights (and the ambient light) share a colour (`renderer::shared_colour`),
// so an SPMM's scalar-layout residual is summed over the hit's directions before the texel's
// colours weight it (`spmm_eval_pair_fold`), once per chunk of lights instead of per pair.
override FOLD_LIGHTS: bool = false;
// The AO direction's SPMM residual from one light-side corner picked at random (`pick_corner`)
// instead of all three (`AoTaps::Three` with AO on). Off, every pick is the constant "none", so
// the compiler removes the pick from the point lights' path.
override AO_PICK: bool = false;
// Point lights per visibility mask (bits of a u32).
const LIGHT_CHUNK: u32 = 32u;

struct RayCounters {
    primary: atomic<u32>,
    shadow: atomic<u32>,
    ao: atomic<u32>,
    specular: atomic<u32>,
    spmm_evals: atomic<u32>,
    btf_evals: atomic<u32>,
    hits: atomic<u32>,
    pad0: atomic<u32>,
}

@group(1) @binding(3) var<storage, read> lights: array<Light>;
@group(2) @binding(2) var<storage, read_write> counters: RayCounters;
@group(2) @binding(0) var<storage, read_write> accum: array<vec4f>;
@group(2) @binding(1) var<uniform> frame: FrameUniform;

fn pcg(v: u32) -> u32 {
    let s = v * 747796405u + 2891336453u;
    let w = ((s >> ((s >> 28u) + 4u)) ^ s) * 277803737u;
    return (w >> 22u) ^ w;
}

fn u01(x: u32) -> f32 {
    return f32(x >> 8u) * (1.0 / 16777216.0);
}

// Point `n` of the R2 sequence (Roberts 2018) rotated by `offset` (Cranley-Patterson).
fn r2(n: u32, offset: vec2f) -> vec2f {
    return fract(offset + f32(n) * vec2f(0.7548776662466927, 0.5698402909980532));
}

// Light-independent shading state of a hit.
struct Shade {
    mat: u32,         // material id: the per-light code reads its record again (`materials`)
                      // rather than holding it in registers across the light loop
    n: vec3f,         // shading normal, facing the viewer
    x: vec3f,         // material frame x (texture u rotated by the pattern rotation)
    y: vec3f,         // material frame y
    wo: vec3f,        // view direction, material frame
    texel: u32,
    spmm: SpmmHit,    // SPMM: everything every light needs (spmm.wgsl)
    vw: DirWeights,   // raw BTF: the view direction's weights
}

fn make_shade(mat: u32, n: vec3f, t: vec3f, b: vec3f, uv: vec2f, uv_scale: f32, wo_world: vec3f) -> Shade {
    var sh: Shade;
    let m = materials[mat];
    sh.mat = mat;
    sh.n = n;
    let c = m.mirror.w;
    let s = m.rot_sin;
    sh.x = c * t + s * b;
    sh.y = -s * t + c * b;
    sh.wo = vec3f(dot(wo_world, sh.x), dot(wo_world, sh.y), dot(wo_world, n));
    sh.texel = 0u;
    if ((MATERIAL_KINDS & ((1u << KIND_SPMM) | (1u << KIND_BTF))) != 0u
        && (m.kind == KIND_SPMM || m.kind == KIND_BTF)) {
        // Texture-space metres to tiles, rotated with the pattern; v up, texel row 0 on top.
        let st = uv * (uv_scale * m.f0.w);
        let a = c * st.x + s * st.y;
        let bb = -s * st.x + c * st.y;
        let tx = min(u32(fract(a) * f32(m.width)), m.width - 1u);
        let ty = min(u32((1.0 - fract(bb)) * f32(m.height)), m.height - 1u);
        sh.texel = ty * m.width + tx;
        if ((MATERIAL_KINDS & (1u << KIND_SPMM)) != 0u && m.kind == KIND_SPMM) {
            sh.spmm = spmm_hit(m, sh.texel, sh.wo);
        } else if ((MATERIAL_KINDS & (1u << KIND_BTF)) != 0u) {
            sh.vw = dir_weights(m.view_table, sh.wo);
        }
    }
    return sh;
}

// GGX (Walter et al. 2007) with separable Smith G1 and Schlick F over a Lambertian base.
fn ggx_brdf(m: Material, wi: vec3f, wo: vec3f) -> vec3f {
    let a2 = max(m.albedo.w * m.albedo.w, 1e-8);
    let h = normalize(wi + wo);
    let nh = max(h.z, 0.0);
    let d = a2 / (PI * pow((nh * nh) * (a2 - 1.0) + 1.0, 2.0));
    let g1i = 2.0 * wi.z / (wi.z + sqrt(a2 + (1.0 - a2) * wi.z * wi.z));
    let g1o = 2.0 * wo.z / (wo.z + sqrt(a2 + (1.0 - a2) * wo.z * wo.z));
    let c = clamp(1.0 - dot(h, wi), 0.0, 1.0);
    let c2 = c * c;
    let f = m.f0.xyz + (vec3f(1.0) - m.f0.xyz) * (c2 * c2 * c);
    return m.albedo.xyz * FRAC_1_PI + f * (d * g1i * g1o / (4.0 * wi.z * wo.z));
}

// "Reflectance times cosine" of a hit that is not an SPMM, light direction `wi` in the
// material frame.
fn shade_eval_dir(m: Material, sh: Shade, wi: vec3f) -> vec3f {
    if (wi.z <= 0.0 || sh.wo.z <= 0.0) {
        return vec3f(0.0);
    }
    switch (m.kind) {
        case 0u: {
            return m.albedo.xyz * (FRAC_1_PI * wi.z);
        }
        // Kinds no bound material has are compiled out (MATERIAL_KINDS).
        case 1u: {
            if ((MATERIAL_KINDS & (1u << KIND_GGX)) != 0u) {
                return ggx_brdf(m, wi, sh.wo) * wi.z;
            }
            return vec3f(0.0);
        }
        case 4u: {
            if ((MATERIAL_KINDS & (1u << KIND_BTF)) != 0u) {
                return btf_eval(m, sh.texel, sh.vw, load_table(m.light_table), wi);
            }
            return vec3f(0.0);
        }
        default: {
            return vec3f(0.0);
        }
    }
}

// A point light seen from a hit's ray origin `offset` (geometric normal `ng`): the unit
// direction, the squared distance, and the shadow ray's extent (short of the light by 1e-4 of
// the distance), -1 where the light is behind the surface or at the point.
struct LightSample {
    wi: vec3f,
    d2: f32,
    t_max: f32,
}

fn light_sample(lt: Light, offset: vec3f, ng: vec3f) -> LightSample {
    let to_light = lt.position.xyz - offset;
    let d2 = dot(to_light, to_light);
    let d = sqrt(d2);
    let wi = to_light / d;
    let up = dot(wi, ng) > 0.0 && d2 > 0.0;
    return LightSample(wi, d2, select(-1.0, d * (1.0 - 1e-4), up));
}

// The AO ray's direction for the pair of uniforms `u`: cosine-distributed about `n` (Malley's
// method) in the frame (`t`, `b`, `n`); w = its cosine to `n` in that frame.
fn ao_direction(u: vec2f, t: vec3f, b: vec3f, n: vec3f) -> vec4f {
    let r = sqrt(u.x);
    let phi = 2.0 * PI * u.y;
    let local = vec3f(r * cos(phi), r * sin(phi), sqrt(max(0.0, 1.0 - u.x)));
    return vec4f(normalize(local.x * t + local.y * b + local.z * n), local.z);
}

// The incoming directions of a group that reach the hit (`got`, at most 2), each with its
// irradiance factor and its light-side corner pick (`pick_corner`).
struct Gathered {
    got: u32,
    wa: vec3f,
    ea: vec3f,
    xa: f32,
    pa: f32,
    wb: vec3f,
    eb: vec3f,
    xb: f32,
    pb: f32,
}

// `g` with direction `wi` of factor `e` added, `x` its factor over the throughput times the
// shared colour (FOLD_LIGHTS), `pick` its corner pick (negative: none).
fn gather(g: Gathered, wi: vec3f, e: vec3f, x: f32, pick: f32) -> Gathered {
    var o = g;
    if (g.got == 0u) {
        o.wa = wi;
        o.ea = e;
        o.xa = x;
        o.pa = pick;
    } else {
        o.wb = wi;
        o.eb = e;
        o.xb = x;
        o.pb = pick;
    }
    o.got = g.got + 1u;
    return o;
}

// "Reflectance times cosine" of the hit for light directions `wia_world` and, where `two`,
// `wib_world` (unit; `b` = 0 otherwise). An SPMM evaluates both at once (`spmm_eval_pair`),
// each direction's residual from the light-side corner its pick chooses (`pa`, `pb`;
// negative: all three); a direction below the surface gives 0. With FOLD_LIGHTS an SPMM's
// scalar residual is left out and its code sums, times `xa` and `xb`, added to `acc`
// (`spmm_eval_pair_fold`).
fn shade_eval_pair(sh: Shade, wia_world: vec3f, wib_world: vec3f, two: bool, xa: f32, xb: f32, pa: f32, pb: f32, acc: ptr<function, ScalarSums>) -> SpmmPair {
    let wia = vec3f(dot(wia_world, sh.x), dot(wia_world, sh.y), dot(wia_world, sh.n));
    let wib = vec3f(dot(wib_world, sh.x), dot(wib_world, sh.y), dot(wib_world, sh.n));
    let m = materials[sh.mat];
    if ((MATERIAL_KINDS & (1u << KIND_SPMM)) != 0u && m.kind == KIND_SPMM) {
        let a_up = wia.z > 0.0 && sh.wo.z > 0.0;
        let b_up = two && wib.z > 0.0 && sh.wo.z > 0.0;
        if (!a_up && !b_up) {
            return SpmmPair(vec3f(0.0), vec3f(0.0));
        }
        // One direction below: the other alone, in `a`, then where it belongs.
        var r: SpmmPair;
        if (FOLD_LIGHTS) {
            r = spmm_eval_pair_fold(m, sh.spmm, select(wib, wia, a_up), wib, sh.wo,
                frame.components, a_up && b_up, select(pb, pa, a_up), pb, select(xb, xa, a_up),
                xb, acc);
        } else {
            r = spmm_eval_pair(m, sh.spmm, select(wib, wia, a_up), wib, sh.wo,
                frame.components, a_up && b_up, select(pb, pa, a_up), pb);
        }
        if (a_up) {
            return r;
        }
        return SpmmPair(vec3f(0.0), r.a);
    }
    var out = SpmmPair(shade_eval_dir(m, sh, wia), vec3f(0.0));
    if (two) {
        out.b = shade_eval_dir(m, sh, wib);
    }
    return out;
}

// The frame's tile: a workgroup shades TILE_W x TILE_H pixels (`layout::FrameTile`), each 32
// invocations (a warp) an 8 x 4 block of it, the blocks row by row.
const TILE_W: u32 = 16u;
const TILE_H: u32 = 8u;

@compute @workgroup_size(128)
fn trace_frame(@builtin(workgroup_id) wg: vec3<u32>, @builtin(local_invocation_index) li: u32) {
    let block = li >> 5u;
    let gid = vec2<u32>(wg.x * TILE_W + (block % (TILE_W / 8u)) * 8u + (li & 7u),
        wg.y * TILE_H + (block / (TILE_W / 8u)) * 4u + ((li >> 3u) & 3u));
    if (gid.x >= frame.width || gid.y >= frame.height) {
        return;
    }
    let pix = gid.y * frame.width + gid.x;
    let h0 = pcg(pix ^ pcg(frame.seed));
    let h1 = pcg(h0);
    let h2 = pcg(h1);
    let h3 = pcg(h2);
    var jitter = vec2f(0.5);
    if ((frame.flags & FRAME_JITTER) != 0u) {
        jitter = r2(frame.frame_index, vec2f(u01(h0), u01(h1)));
    }
    let ao_u = r2(frame.frame_index, vec2f(u01(h2), u01(h3)));
    // The AO direction's corner pick: a per-pixel rotation of the golden-ratio sequence over
    // frames (in 32-bit fixed point), or none.
    var ao_pick = -1.0;
    if (AO_PICK) {
        ao_pick = u01(pcg(h3) + frame.frame_index * 2654435769u);
    }
    let px = f32(gid.x) + jitter.x;
    let py = f32(gid.y) + jitter.y;
    let ndc = vec2f(2.0 * px / f32(frame.width) - 1.0, 1.0 - 2.0 * py / f32(frame.height));
    let tf = frame.origin.w;
    let dir = normalize(frame.forward.xyz + (ndc.x * frame.forward.w * tf) * frame.right.xyz
        + (ndc.y * tf) * frame.up.xyz);
    var ray = Ray(frame.origin.xyz, dir, 0.0, 3.0e38);
    var throughput = vec3f(1.0);
    var radiance = vec3f(0.0);
    let eps = frame.up.w;
    var n_shadow = 0u;
    var n_ao = 0u;
    var n_specular = 0u;
    var n_evals = 0u;
    var n_hits = 0u;
    var n_spmm = 0u;
    var n_btf = 0u;
    for (var depth = 0u; depth <= frame.specular_depth; depth++) {
        let hit = traverse(ray, false, frame.node_count);
        if (hit.triangle == NO_HIT) {
            break;
        }
        n_hits += 1u;
        let tri = triangles[hit.triangle];
        let w = vec3f(1.0 - hit.u - hit.v, hit.u, hit.v);
        let va = vertices[tri.v0];
        let vb = vertices[tri.v1];
        let vc = vertices[tri.v2];
        var ng = cross(tri.p1.xyz - tri.p0.xyz, tri.p2.xyz - tri.p0.xyz);
        ng = select(vec3f(0.0, 1.0, 0.0), normalize(ng), dot(ng, ng) > 0.0);
        let ns = w.x * va.normal.xyz + w.y * vb.normal.xyz + w.z * vc.normal.xyz;
        var n = select(ng, normalize(ns), dot(ns, ns) > 0.0);
        let wo_world = -ray.dir;
        // Two-sided surfaces: face the viewer.
        if (dot(ng, wo_world) < 0.0) {
            ng = -ng;
            n = -n;
        }
        let tl = w.x * va.tangent.xyz + w.y * vb.tangent.xyz + w.z * vc.tangent.xyz;
        var t = tl - n * dot(n, tl);
        if (dot(t, t) < 1e-12) {
            t = select(vec3f(1.0, 0.0, 0.0), vec3f(0.0, 1.0, 0.0), abs(n.x) > 0.9);
            t = t - n * dot(n, t);
        }
        t = normalize(t);
        let b = va.tangent.w * cross(n, t);
        let uv = w.x * va.uv + w.y * vb.uv + w.z * vc.uv;
        let uv_scale = w.x * va.uv_scale + w.y * vb.uv_scale + w.z * vc.uv_scale;
        let pos = ray.origin + hit.t * ray.dir;
        let offset = pos + ng * eps;
        let mat_id = tri.material;
        let mat = materials[mat_id];
        let evals_before = n_evals;
        let ao_on = (frame.flags & FRAME_AO) != 0u
            && max(frame.ambient.x, max(frame.ambient.y, frame.ambient.z)) > 0.0;
        // Shading work only where something consumes it (no lights and no AO: none).
        let shaded = mat.kind != KIND_MIRROR && (frame.light_count > 0u || ao_on);
        if (PAIR_LIGHTS && shaded) {
            // The point lights in chunks of LIGHT_CHUNK: first every shadow ray of the chunk
            // (two point lights' in one traversal, `occluded_pair`; an odd last one alone), and
            // the AO ray with the first chunk, into a mask of the directions that reach the
            // hit; only then the hit's shading state (`make_shade`, not live during the
            // traversals), and the directions of the mask shaded two at a time.
            let group = 2u;
            for (var chunk = 0u; chunk == 0u || chunk < frame.light_count; chunk += LIGHT_CHUNK) {
                let end = min(chunk + LIGHT_CHUNK, frame.light_count);
                var vis = 0u;
                for (var i = chunk; i < end; i += group) {
                    let sa = light_sample(lights[i], offset, ng);
                    if (i + 1u < end) {
                        let sb = light_sample(lights[i + 1u], offset, ng);
                        let up_a = sa.t_max >= 0.0;
                        let up_b = sb.t_max >= 0.0;
                        n_shadow += select(0u, 1u, up_a) + select(0u, 1u, up_b);
                        let occ = occluded_pair(offset, 0.0, sa.wi, sa.t_max, sb.wi, sb.t_max,
                            frame.node_count);
                        vis |= select(0u, 1u << (i - chunk), up_a && !occ.x)
                            | select(0u, 2u << (i - chunk), up_b && !occ.y);
                    } else if (sa.t_max >= 0.0) {
                        n_shadow += 1u;
                        let shadow = traverse(Ray(offset, sa.wi, 0.0, sa.t_max), true,
                            frame.node_count);
                        vis |= select(0u, 1u << (i - chunk), shadow.triangle == NO_HIT);
                    }
                }
                // The AO ray with the first chunk (its direction computed again where shaded).
                var ao_dir = false;
                if (ao_on && chunk == 0u) {
                    let ao = ao_direction(ao_u, t, b, n);
                    if (dot(ao.xyz, ng) > 0.0) {
                        let occl = traverse(Ray(offset, ao.xyz, 0.0, frame.ambient.w), true,
                            frame.node_count);
                        n_ao += 1u;
                        // Estimator of the ambient integral with pdf cos / pi: pi B / cos (for
                        // a Lambertian surface exactly its albedo, added here; elsewhere the
                        // cosine is kept above 0.05 against the variance of grazing samples).
                        if (occl.triangle == NO_HIT) {
                            let ml = materials[mat_id];
                            if (ml.kind == KIND_LAMBERT) {
                                radiance = radiance
                                    + throughput * frame.ambient.xyz * ml.albedo.xyz;
                            } else {
                                ao_dir = true;
                            }
                        }
                    }
                }
                if (vis == 0u && !ao_dir) {
                    continue;
                }
                let sh = make_shade(mat_id, n, t, b, uv, uv_scale, wo_world);
                var rest = vis;
                var acc: ScalarSums;
                loop {
                    // The next one or two directions of the mask, lights first, then AO's.
                    var g = Gathered(0u, vec3f(0.0), vec3f(0.0), 0.0, -1.0, vec3f(0.0),
                        vec3f(0.0), 0.0, -1.0);
                    for (var k = 0u; k < group; k++) {
                        if (rest != 0u) {
                            let lt = lights[chunk + firstTrailingBit(rest)];
                            rest &= rest - 1u;
                            let ls = light_sample(lt, offset, ng);
                            g = gather(g, ls.wi, throughput * lt.intensity.xyz / ls.d2,
                                lt.intensity.w / ls.d2, -1.0);
                        } else if (ao_dir) {
                            ao_dir = false;
                            let d = ao_direction(ao_u, t, b, n);
                            let ae = PI / max(d.w, 0.05);
                            g = gather(g, d.xyz, throughput * frame.ambient.xyz * ae,
                                frame.right.w * ae, ao_pick);
                        }
                    }
                    if (g.got == 0u) {
                        break;
                    }
                    n_evals += g.got;
                    let f = shade_eval_pair(sh, g.wa, g.wb, g.got == 2u, g.xa, g.xb, g.pa, g.pb,
                        &acc);
                    radiance = radiance + g.ea * f.a + g.eb * f.b;
                }
                if (FOLD_LIGHTS) {
                    let ms = materials[mat_id];
                    if (spmm_folds(ms)) {
                        let tint = vec3f(frame.tint_r, frame.tint_g, frame.tint_b);
                        radiance = radiance + throughput * tint
                            * spmm_fold_residual(ms, sh.spmm, acc, frame.components);
                    }
                }
            }
        }
        if (!PAIR_LIGHTS && shaded) {
            // One direction at a time: the hit's shading state first, then the point lights
            // (each its shadow ray, then its shading), then the AO ray's. (Shadow rays first,
            // as above, measured no faster here: BENCHMARKS.md.)
            let sh = make_shade(mat_id, n, t, b, uv, uv_scale, wo_world);
            let dirs = frame.light_count + select(0u, 1u, ao_on);
            for (var i = 0u; i < dirs; i++) {
                var wi: vec3f;
                var e: vec3f;
                var pick = -1.0;
                if (i < frame.light_count) {
                    let lt = lights[i];
                    let ls = light_sample(lt, offset, ng);
                    if (ls.t_max < 0.0) {
                        continue;
                    }
                    wi = ls.wi;
                    let shadow = traverse(Ray(offset, wi, 0.0, ls.t_max), true, frame.node_count);
                    n_shadow += 1u;
                    if (shadow.triangle != NO_HIT) {
                        continue;
                    }
                    e = throughput * lt.intensity.xyz / ls.d2;
                } else {
                    let ao = ao_direction(ao_u, t, b, n);
                    wi = ao.xyz;
                    if (dot(wi, ng) <= 0.0) {
                        continue;
                    }
                    let occl = traverse(Ray(offset, wi, 0.0, frame.ambient.w), true,
                        frame.node_count);
                    n_ao += 1u;
                    if (occl.triangle != NO_HIT) {
                        continue;
                    }
                    // The ambient estimator as above.
                    let amb = throughput * frame.ambient.xyz;
                    let ml = materials[sh.mat];
                    if (ml.kind == KIND_LAMBERT) {
                        radiance = radiance + amb * ml.albedo.xyz;
                        continue;
                    }
                    e = amb * (PI / max(ao.w, 0.05));
                    pick = ao_pick;
                }
                n_evals += 1u;
                var unused: ScalarSums;
                let f = shade_eval_pair(sh, wi, wi, false, 0.0, 0.0, pick, pick, &unused);
                radiance = radiance + e * f.a;
            }
        }
        // The record again after the light loop, rather than held across it.
        let after = materials[mat_id];
        if (after.kind == KIND_SPMM) {
            n_spmm += n_evals - evals_before;
        } else if (after.kind == KIND_BTF) {
            n_btf += n_evals - evals_before;
        }
        let mirror = after.mirror.xyz;
        if (depth == frame.specular_depth || max(mirror.x, max(mirror.y, mirror.z)) <= 0.0) {
            break;
        }
        throughput = throughput * mirror;
        n_specular += 1u;
        var rd = reflect(ray.dir, n);
        if (dot(rd, ng) <= 0.0) {
            rd = reflect(ray.dir, ng);
        }
        ray = Ray(offset, rd, 0.0, 3.0e38);
    }
    if (COUNT_RAYS) {
        atomicAdd(&counters.primary, 1u);
        atomicAdd(&counters.shadow, n_shadow);
        atomicAdd(&counters.ao, n_ao);
        atomicAdd(&counters.specular, n_specular);
        atomicAdd(&counters.spmm_evals, n_spmm);
        atomicAdd(&counters.btf_evals, n_btf);
        atomicAdd(&counters.hits, n_hits);
    }
    let prev = select(accum[pix], vec4f(0.0), frame.frame_index == 0u);
    accum[pix] = prev + vec4f(radiance, 1.0);
}
