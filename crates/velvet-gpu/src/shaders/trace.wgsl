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
