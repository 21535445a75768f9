// trace.wgsl: BVH traversal, the GPU twin of `velvet_scene::bvh::Bvh::{closest_hit, any_hit}`.
//
// Bindings (group 1):
//   0  triangles: array<Triangle>  (Rust mirror: velvet_scene::GpuTriangle, 64 bytes)
//   1  vertices:  array<Vertex>    (Rust mirror: velvet_scene::GpuVertex, 48 bytes)
//   2  nodes:     array<BvhNode>   (Rust mirror: velvet_scene::GpuBvhNode, 32 bytes)
// An empty scene is uploaded with one degenerate node of count 0 and `node_count` 0 in the frame
// uniform, so the traversal returns at once.

struct Triangle {
    p0: vec4f,
    p1: vec4f,
    p2: vec4f,
    v0: u32,
    v1: u32,
    v2: u32,
    material: u32,
}

struct Vertex {
    normal: vec4f,
    tangent: vec4f,
    uv: vec2f,
    uv_scale: f32,
    pad0: u32,
}

struct BvhNode {
    min: vec4f,
    max: vec4f,
}

@group(1) @binding(0) var<storage, read> triangles: array<Triangle>;
@group(1) @binding(1) var<storage, read> vertices: array<Vertex>;
@group(1) @binding(2) var<storage, read> nodes: array<BvhNode>;

const BVH_MAX_DEPTH: u32 = 64u;
const DET_EPS: f32 = 1e-6;
// Ize 2013, eq. 8: 1 + 2 gamma(3).
const SLAB_ROBUST: f32 = 1.0000003576;

struct Ray {
    origin: vec3f,
    dir: vec3f,
    t_min: f32,
    t_max: f32,
}

struct Hit {
    t: f32,
    triangle: u32,
    u: f32,
    v: f32,
}

fn safe_inverse(d: vec3f) -> vec3f {
    let fx = select(d.x, select(-1e-30, 1e-30, d.x >= 0.0), abs(d.x) < 1e-30);
    let fy = select(d.y, select(-1e-30, 1e-30, d.y >= 0.0), abs(d.y) < 1e-30);
    let fz = select(d.z, select(-1e-30, 1e-30, d.z >= 0.0), abs(d.z) < 1e-30);
    return vec3f(1.0 / fx, 1.0 / fy, 1.0 / fz);
}

// Slab test; the entry distance, or -1 when missed.
fn slab(n: BvhNode, origin: vec3f, inv_dir: vec3f, t_min: f32, t_max: f32) -> f32 {
    return slab_from(n.min.xyz - origin, n.max.xyz - origin, inv_dir, t_min, t_max);
}

// The slab test with the box's corners relative to the ray's origin (`lo_o`, `hi_o`), which
// rays from one origin share.
fn slab_from(lo_o: vec3f, hi_o: vec3f, inv_dir: vec3f, t_min: f32, t_max: f32) -> f32 {
    let t0 = lo_o * inv_dir;
    let t1 = hi_o * inv_dir;
    let lo = min(t0, t1);
    let hi = max(t0, t1);
    let near = max(max(max(lo.x, lo.y), lo.z), t_min);
    let far = min(min(min(hi.x, hi.y), hi.z) * SLAB_ROBUST, t_max);
    return select(-1.0, near, near <= far);
}

// Möller & Trumbore 1997; returns (t, u, v) with t < 0 for no hit.
fn intersect(tri: Triangle, ray: Ray, t_max: f32) -> vec3f {
    let p0 = tri.p0.xyz;
    let e1 = tri.p1.xyz - p0;
    let e2 = tri.p2.xyz - p0;
    let pvec = cross(ray.dir, e2);
    let det = dot(e1, pvec);
    let scale2 = dot(e1, e1) * dot(e2, e2) * dot(ray.dir, ray.dir);
    if (!(det * det > DET_EPS * DET_EPS * scale2)) {
        return vec3f(-1.0);
    }
    let inv_det = 1.0 / det;
    let tvec = ray.origin - p0;
    let u = dot(tvec, pvec) * inv_det;
    if (u < 0.0 || u > 1.0) {
        return vec3f(-1.0);
    }
    let qvec = cross(tvec, e1);
    let v = dot(ray.dir, qvec) * inv_det;
    if (v < 0.0 || u + v > 1.0) {
        return vec3f(-1.0);
    }
    let t = dot(e2, qvec) * inv_det;
    if (t > ray.t_min && t < t_max) {
        return vec3f(t, u, v);
    }
    return vec3f(-1.0);
}

// What `intersect` computes from the triangle and the ray's origin alone, which rays from one
// origin share (`intersect_from` is `intersect` with these given: the same operations).
struct TriSetup {
    e1: vec3f,
    e2: vec3f,
    tvec: vec3f,   // origin - p0
    qvec: vec3f,   // tvec x e1
    e1e2: f32,     // |e1|^2 |e2|^2
    t_num: f32,    // e2 . qvec
}

fn tri_setup(tri: Triangle, origin: vec3f) -> TriSetup {
    let p0 = tri.p0.xyz;
    let e1 = tri.p1.xyz - p0;
    let e2 = tri.p2.xyz - p0;
    let tvec = origin - p0;
    let qvec = cross(tvec, e1);
    return TriSetup(e1, e2, tvec, qvec, dot(e1, e1) * dot(e2, e2), dot(e2, qvec));
}

fn intersect_from(s: TriSetup, ray: Ray, t_max: f32) -> vec3f {
    let pvec = cross(ray.dir, s.e2);
    let det = dot(s.e1, pvec);
    let scale2 = s.e1e2 * dot(ray.dir, ray.dir);
    if (!(det * det > DET_EPS * DET_EPS * scale2)) {
        return vec3f(-1.0);
    }
    let inv_det = 1.0 / det;
    let u = dot(s.tvec, pvec) * inv_det;
    if (u < 0.0 || u > 1.0) {
        return vec3f(-1.0);
    }
    let v = dot(ray.dir, s.qvec) * inv_det;
    if (v < 0.0 || u + v > 1.0) {
        return vec3f(-1.0);
    }
    let t = s.t_num * inv_det;
    if (t > ray.t_min && t < t_max) {
        return vec3f(t, u, v);
    }
    return vec3f(-1.0);
}

// Closest hit (any_hit = false) or the first hit found (any_hit = true); `triangle` is
// 0xffffffff when nothing is hit.
fn traverse(ray: Ray, any_hit: bool, node_count: u32) -> Hit {
    var best = Hit(ray.t_max, 0xffffffffu, 0.0, 0.0);
    if (node_count == 0u) {
        return best;
    }
    let inv_dir = safe_inverse(ray.dir);
    if (slab(nodes[0], ray.origin, inv_dir, ray.t_min, best.t) < 0.0) {
        return best;
    }
    var stack: array<u32, BVH_MAX_DEPTH>;
    var sp = 0u;
    var node_index = 0u;
    loop {
        let node = nodes[node_index];
        let index = bitcast<u32>(node.min.w);
        let count = bitcast<u32>(node.max.w);
        if (count > 0u) {
            for (var i = index; i < index + count; i++) {
                let h = intersect(triangles[i], ray, best.t);
                if (h.x >= 0.0 && h.x > ray.t_min) {
                    best = Hit(h.x, i, h.y, h.z);
                    if (any_hit) {
                        return best;
                    }
                }
            }
        } else {
            let left = index;
            let right = index + 1u;
            let tl = slab(nodes[left], ray.origin, inv_dir, ray.t_min, best.t);
            let tr = slab(nodes[right], ray.origin, inv_dir, ray.t_min, best.t);
            if (tl >= 0.0 && tr >= 0.0) {
                let near = select(right, left, tl <= tr);
                let far = select(left, right, tl <= tr);
                stack[sp] = far;
                sp += 1u;
                node_index = near;
                continue;
            }
            if (tl >= 0.0) {
                node_index = left;
                continue;
            }
            if (tr >= 0.0) {
                node_index = right;
                continue;
            }
        }
        if (sp == 0u) {
            break;
        }
        sp -= 1u;
        node_index = stack[sp];
    }
    return best;
}

// Shadow-ray packets: up to SHADOW_PACKET rays from one origin (a hit's point lights) walk the
// BVH together, so that each node is fetched, and each step of the walk taken, once for all of
// them; each ray is still tested only against the boxes and triangles its own walk reaches.
const SHADOW_PACKET: u32 = 8u;

// The rays of `live` that enter box `n`: bit i for ray i; `first` is the entry distance of
// the lowest of them (the walk's near-child order).
struct PacketSlab {
    mask: u32,
    first: f32,
}

fn packet_slab(
    n: BvhNode,
    origin: vec3f,
    rays: ptr<function, array<vec4f, SHADOW_PACKET>>,
    inv: ptr<function, array<vec3f, SHADOW_PACKET>>,
    live: u32,
    t_min: f32,
) -> PacketSlab {
    var out = PacketSlab(0u, 3.0e38);
    let lo_o = n.min.xyz - origin;
    let hi_o = n.max.xyz - origin;
    for (var i = 0u; i < SHADOW_PACKET; i++) {
        if (((live >> i) & 1u) != 0u) {
            let t = slab_from(lo_o, hi_o, (*inv)[i], t_min, (*rays)[i].w);
            if (t >= 0.0) {
                if (out.mask == 0u) {
                    out.first = t;
                }
                out.mask |= 1u << i;
            }
        }
    }
    return out;
}

// Any-hit queries of the rays of `want` (bit i: ray i) from `origin` along the unit
// directions `rays[i].xyz` over (t_min, rays[i].w); bit i of the result is set when ray i of
// `want` hits nothing. Every ray meets the same boxes and triangles, with the same arithmetic,
// as `traverse(ray, true, ..)` on its own, so the answers are the same.
fn any_hit_packet(
    origin: vec3f,
    rays: ptr<function, array<vec4f, SHADOW_PACKET>>,
    want: u32,
    t_min: f32,
    node_count: u32,
) -> u32 {
    if (node_count == 0u || want == 0u) {
        return want;
    }
    var inv: array<vec3f, SHADOW_PACKET>;
    for (var i = 0u; i < SHADOW_PACKET; i++) {
        inv[i] = safe_inverse((*rays)[i].xyz);
    }
    var visible = want;
    var mask = packet_slab(nodes[0], origin, rays, &inv, want, t_min).mask;
    // (node, rays that entered it)
    var stack: array<vec2<u32>, BVH_MAX_DEPTH>;
    var sp = 0u;
    var node_index = 0u;
    loop {
        // Rays found occluded since this node was pushed are done.
        mask &= visible;
        if (mask != 0u) {
            let node = nodes[node_index];
            let index = bitcast<u32>(node.min.w);
            let count = bitcast<u32>(node.max.w);
            if (count > 0u) {
                // `mask` keeps the rays of this leaf not yet blocked.
                let entered = mask;
                for (var k = index; k < index + count; k++) {
                    let setup = tri_setup(triangles[k], origin);
                    for (var i = 0u; i < SHADOW_PACKET; i++) {
                        if (((mask >> i) & 1u) != 0u) {
                            let r = (*rays)[i];
                            let h = intersect_from(setup, Ray(origin, r.xyz, t_min, r.w), r.w);
                            if (h.x >= 0.0 && h.x > t_min) {
                                mask &= ~(1u << i);
                            }
                        }
                    }
                    if (mask == 0u) {
                        break;
                    }
                }
                visible &= ~(entered & ~mask);
            } else {
                let left = index;
                let right = index + 1u;
                let sl = packet_slab(nodes[left], origin, rays, &inv, mask, t_min);
                let sr = packet_slab(nodes[right], origin, rays, &inv, mask, t_min);
                if (sl.mask != 0u && sr.mask != 0u) {
                    let left_first = sl.first <= sr.first;
                    stack[sp] = select(vec2<u32>(left, sl.mask), vec2<u32>(right, sr.mask), left_first);
                    sp += 1u;
                    node_index = select(right, left, left_first);
                    mask = select(sr.mask, sl.mask, left_first);
                    continue;
                }
                if (sl.mask != 0u) {
                    node_index = left;
                    mask = sl.mask;
                    continue;
                }
                if (sr.mask != 0u) {
                    node_index = right;
                    mask = sr.mask;
                    continue;
                }
            }
        }
        if (visible == 0u || sp == 0u) {
            break;
        }
        sp -= 1u;
        node_index = stack[sp].x;
        mask = stack[sp].y;
    }
    return visible;
}
