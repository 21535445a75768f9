// trace.wgsl: BVH traversal, the GPU twin of `velvet_scene::bvh::Bvh::{closest_hit, any_hit}`.
//
// Bindings (group 1):
//   0  triangles: array<Triangle>  (Rust mirror: velvet_scene::GpuTriangle, 64 bytes)
//   1  vertices:  array<Vertex>    (Rust mirror: velvet_scene::GpuVertex, 48 bytes)
//   2  nodes:     array<BvhNode>   (Rust mirror: velvet_scene::GpuBvhNode, 64 bytes: the boxes
//                                   of an inner node's two children, node 0 the root's)
// An empty scene is uploaded with one zeroed node and `node_count` 0 in the frame uniform, so the
// traversal returns at once.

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

// Child a's box in a_min.xyz / a_max.xyz, the bits of its index in a_min.w and of its count in
// a_max.w (count 0: inner node `index`; else a leaf of triangles index .. index + count); child b
// likewise.
struct BvhNode {
    a_min: vec4f,
    a_max: vec4f,
    b_min: vec4f,
    b_max: vec4f,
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

// Slab test of the box lo..hi; the entry distance, or -1 when missed.
fn slab(lo: vec3f, hi: vec3f, origin: vec3f, inv_dir: vec3f, t_min: f32, t_max: f32) -> f32 {
    let t0 = (lo - origin) * inv_dir;
    let t1 = (hi - origin) * inv_dir;
    let lo3 = min(t0, t1);
    let hi3 = max(t0, t1);
    let near = max(max(max(lo3.x, lo3.y), lo3.z), t_min);
    let far = min(min(min(hi3.x, hi3.y), hi3.z) * SLAB_ROBUST, t_max);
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

// A traversal visits either a node or a leaf's triangles: (index, count) with count 0 for node
// `index`, count 1 ..= 8 for triangles index .. index + count. A stack entry packs them as index
// times 16 plus count (for `occluded_pair`, times 4 plus the mask of its rays). So a visit to an
// inner node reads that node alone (both children's boxes), and a leaf's triangles are read
// without a node; indices stay below 2^26 (`velvet_scene::bvh`).

// Closest hit (any_hit = false) or the first hit found (any_hit = true); `triangle` is
// 0xffffffff when nothing is hit. At an inner node: test both children's boxes, go to the nearer
// hit child (node or leaf) and push the farther one.
fn traverse(ray: Ray, any_hit: bool, node_count: u32) -> Hit {
    var best = Hit(ray.t_max, 0xffffffffu, 0.0, 0.0);
    if (node_count == 0u) {
        return best;
    }
    let inv_dir = safe_inverse(ray.dir);
    var sp = 0u;
    var index = 0u;
    var count = 0u;
    loop {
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
            let node = nodes[index];
            let ta = slab(node.a_min.xyz, node.a_max.xyz, ray.origin, inv_dir, ray.t_min, best.t);
            let tb = slab(node.b_min.xyz, node.b_max.xyz, ray.origin, inv_dir, ray.t_min, best.t);
            let ea = (bitcast<u32>(node.a_min.w) << 4u) | bitcast<u32>(node.a_max.w);
            let eb = (bitcast<u32>(node.b_min.w) << 4u) | bitcast<u32>(node.b_max.w);
            var next = 0xffffffffu;
            if (ta >= 0.0 && tb >= 0.0) {
                let a_first = ta <= tb;
                bvh_stack[sp] = select(ea, eb, a_first);
                sp += 1u;
                next = select(eb, ea, a_first);
            } else if (ta >= 0.0) {
                next = ea;
            } else if (tb >= 0.0) {
                next = eb;
            }
            if (next != 0xffffffffu) {
                index = next >> 4u;
                count = next & 15u;
                continue;
            }
        }
        if (sp == 0u) {
            break;
        }
        sp -= 1u;
        index = bvh_stack[sp] >> 4u;
        count = bvh_stack[sp] & 15u;
    }
    return best;
}

// Whether anything lies on (t_min, t_max_a) along `dir_a` and on (t_min, t_max_b) along
// `dir_b`, both rays from `origin` (the shadow rays of two lights at one hit): one traversal
// for the two, which visits every node and leaf either ray enters, reads each node and triangle
// once for both and stops testing a ray once it is occluded. The mask of the rays that entered
// what is visited: 1 = a, 2 = b. A ray with t_max below t_min is not traced (false). Each answer
// is what `traverse(ray, true, ...)` gives for that ray.
fn occluded_pair(origin: vec3f, t_min: f32, dir_a: vec3f, t_max_a: f32, dir_b: vec3f, t_max_b: f32, node_count: u32) -> vec2<bool> {
    var occ = vec2<bool>(false, false);
    if (node_count == 0u) {
        return occ;
    }
    let inv_a = safe_inverse(dir_a);
    let inv_b = safe_inverse(dir_b);
    let ray_a = Ray(origin, dir_a, t_min, t_max_a);
    let ray_b = Ray(origin, dir_b, t_min, t_max_b);
    var mask = select(0u, 1u, t_max_a >= t_min) | select(0u, 2u, t_max_b >= t_min);
    var sp = 0u;
    var index = 0u;
    var count = 0u;
    loop {
        // The rays that entered what is visited and are not occluded yet.
        mask &= select(0u, 1u, !occ.x) | select(0u, 2u, !occ.y);
        if (mask != 0u) {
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
                let node = nodes[index];
                var taa = -1.0;
                var tba = -1.0;
                var tab = -1.0;
                var tbb = -1.0;
                if ((mask & 1u) != 0u) {
                    taa = slab(node.a_min.xyz, node.a_max.xyz, origin, inv_a, t_min, t_max_a);
                    tba = slab(node.b_min.xyz, node.b_max.xyz, origin, inv_a, t_min, t_max_a);
                }
                if ((mask & 2u) != 0u) {
                    tab = slab(node.a_min.xyz, node.a_max.xyz, origin, inv_b, t_min, t_max_b);
                    tbb = slab(node.b_min.xyz, node.b_max.xyz, origin, inv_b, t_min, t_max_b);
                }
                // The rays that enter child a (ma) and child b (mb), and the children's entries.
                let ma = select(0u, 1u, taa >= 0.0) | select(0u, 2u, tab >= 0.0);
                let mb = select(0u, 1u, tba >= 0.0) | select(0u, 2u, tbb >= 0.0);
                let ea = (bitcast<u32>(node.a_min.w) << 6u) | (bitcast<u32>(node.a_max.w) << 2u);
                let eb = (bitcast<u32>(node.b_min.w) << 6u) | (bitcast<u32>(node.b_max.w) << 2u);
                var next = 0u;
                if (ma != 0u && mb != 0u) {
                    // The child ray a enters first (ray b's where a enters only one), then the
                    // other from the stack.
                    let a_first = select(tab <= tbb, taa <= tba, (ma & mb & 1u) != 0u);
                    bvh_stack[sp] = select(ea | ma, eb | mb, a_first);
                    sp += 1u;
                    next = select(eb | mb, ea | ma, a_first);
                } else if (ma != 0u) {
                    next = ea | ma;
                } else if (mb != 0u) {
                    next = eb | mb;
                }
                if (next != 0u) {
                    index = next >> 6u;
                    count = (next >> 2u) & 15u;
                    mask = next & 3u;
                    continue;
                }
            }
        }
        if (sp == 0u) {
            break;
        }
        sp -= 1u;
        index = bvh_stack[sp] >> 6u;
        count = (bvh_stack[sp] >> 2u) & 15u;
        mask = bvh_stack[sp] & 3u;
    }
    return occ;
}
