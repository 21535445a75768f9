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

// The traversal stack, one per invocation, shared by every traversal an invocation runs (they
// never nest). WGSL zero-initialises every variable (naga's SPIR-V gives each a null
// initialiser), so a stack declared in the traversal functions was zeroed at every call, 256
// bytes of stores per ray; a private variable is zeroed once per invocation (0.90 to 0.99
// times the frame time with lights on an H200, BENCHMARKS.md). A traversal reads only the
// entries it pushed.
var<private> bvh_stack: array<u32, BVH_MAX_DEPTH>;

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
    let t0 = (n.min.xyz - origin) * inv_dir;
    let t1 = (n.max.xyz - origin) * inv_dir;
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
                bvh_stack[sp] = far;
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
        node_index = bvh_stack[sp];
    }
    return best;
}

// Whether anything lies on (t_min, t_max_a) along `dir_a` and on (t_min, t_max_b) along
// `dir_b`, both rays from `origin` (the shadow rays of two lights at one hit): one traversal
// for the two, which visits every node either ray enters, reads each node and triangle once
// for both and stops testing a ray once it is occluded. A stack entry is a node index times 4
// plus the mask of the rays that entered it (1 = a, 2 = b). A ray with t_max below t_min is
// not traced (false). Each answer is what `traverse(ray, true, ...)` gives for that ray.
fn occluded_pair(origin: vec3f, t_min: f32, dir_a: vec3f, t_max_a: f32, dir_b: vec3f, t_max_b: f32, node_count: u32) -> vec2<bool> {
    var occ = vec2<bool>(false, false);
    if (node_count == 0u) {
        return occ;
    }
    let inv_a = safe_inverse(dir_a);
    let inv_b = safe_inverse(dir_b);
    let ray_a = Ray(origin, dir_a, t_min, t_max_a);
    let ray_b = Ray(origin, dir_b, t_min, t_max_b);
    let root = nodes[0];
    var mask = select(0u, 1u, slab(root, origin, inv_a, t_min, t_max_a) >= 0.0)
        | select(0u, 2u, slab(root, origin, inv_b, t_min, t_max_b) >= 0.0);
    var sp = 0u;
    var node_index = 0u;
    loop {
        // The rays that entered this node and are not occluded yet.
        mask &= select(0u, 1u, !occ.x) | select(0u, 2u, !occ.y);
        if (mask != 0u) {
            let node = nodes[node_index];
            let index = bitcast<u32>(node.min.w);
            let count = bitcast<u32>(node.max.w);
            if (count > 0u) {
                for (var i = index; i < index + count; i++) {
                    let tri = triangles[i];
                    if ((mask & 1u) != 0u && !occ.x) {
                        let h = intersect(tri, ray_a, t_max_a);
                        occ.x = h.x >= 0.0 && h.x > t_min;
                    }
                    if ((mask & 2u) != 0u && !occ.y) {
                        let h = intersect(tri, ray_b, t_max_b);
                        occ.y = h.x >= 0.0 && h.x > t_min;
                    }
                }
                if (occ.x && occ.y) {
                    return occ;
                }
            } else {
                let left = index;
                let right = index + 1u;
                let nl = nodes[left];
                let nr = nodes[right];
                var tla = -1.0;
                var tra = -1.0;
                var tlb = -1.0;
                var trb = -1.0;
                if ((mask & 1u) != 0u) {
                    tla = slab(nl, origin, inv_a, t_min, t_max_a);
                    tra = slab(nr, origin, inv_a, t_min, t_max_a);
                }
                if ((mask & 2u) != 0u) {
                    tlb = slab(nl, origin, inv_b, t_min, t_max_b);
                    trb = slab(nr, origin, inv_b, t_min, t_max_b);
                }
                let ml = select(0u, 1u, tla >= 0.0) | select(0u, 2u, tlb >= 0.0);
                let mr = select(0u, 1u, tra >= 0.0) | select(0u, 2u, trb >= 0.0);
                if (ml != 0u && mr != 0u) {
                    // The child ray a enters first (ray b's where a enters only one), then the
                    // other from the stack.
                    let left_first = select(tlb <= trb, tla <= tra, (ml & mr & 1u) != 0u);
                    let near = select(right, left, left_first);
                    let far = select(left, right, left_first);
                    bvh_stack[sp] = (far << 2u) | select(ml, mr, left_first);
                    sp += 1u;
                    node_index = near;
                    mask = select(mr, ml, left_first);
                    continue;
                }
                if (ml != 0u) {
                    node_index = left;
                    mask = ml;
                    continue;
                }
                if (mr != 0u) {
                    node_index = right;
                    mask = mr;
                    continue;
                }
            }
        }
        if (sp == 0u) {
            break;
        }
        sp -= 1u;
        node_index = bvh_stack[sp] >> 2u;
        mask = bvh_stack[sp] & 3u;
    }
    return occ;
}
