// trace.wgsl: BVH traversal, the GPU twin of `velvet_scene::bvh::Bvh::{closest_hit, any_hit}`.
//
// Bindings (group 1):
//   0  triangles: array<Triangle>  (Rust mirror: velvet_scene::GpuTriangle, 64 bytes)
//   1  vertices:  array<Vertex>    (Rust mirror: velvet_scene::GpuVertex, 48 bytes)
//   2  nodes:     array<BvhNode>   (Rust mirror: velvet_scene::GpuBvhNode, 32 bytes)
//   3  lights:    array<Light>     (Rust mirror: layout::GpuLight, 32 bytes): the point lights
//      (in the frame: `light_count` of them in shading order, then one record per chunk of
//      LIGHT_CHUNK lights whose position is a sphere holding every light of the chunk, xyz its
//      centre and w its radius, `renderer::light_bound`; `occluded_cone` reads these)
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
struct Light {
    position: vec4f,   // metres; w unused (a chunk's bound: the radius)
    intensity: vec4f,  // radiant intensity per channel, W/sr; w = its largest channel
}

@group(1) @binding(2) var<storage, read> nodes: array<BvhNode>;
@group(1) @binding(3) var<storage, read> lights: array<Light>;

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
    var stack: array<u32, BVH_MAX_DEPTH>;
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
                    stack[sp] = (far << 2u) | select(ml, mr, left_first);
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
        node_index = stack[sp] >> 2u;
        mask = stack[sp] & 3u;
    }
    return occ;
}


// The shadow ray from `origin` to a point light at `p`: xyz its unit direction, w its extent
// (the distance, short of the light by 1e-4 of it), with t_min 0.
fn shadow_ray_to(p: vec3f, origin: vec3f) -> vec4f {
    let to = p - origin;
    let d = sqrt(dot(to, to));
    return vec4f(to / d, d * (1.0 - 1e-4));
}

// The entry distance of the axis segment (0, `len`) of a cone (apex `origin`, unit `axis`,
// tangent of its half-angle `tan_t`) into box `n` grown by the cone's radius where the box
// reaches farthest along the axis, plus `margin`; -1 when it misses. A point of the box inside
// the cone (and not beyond `len` along the axis) lies within that radius of the axis point at
// its own depth, so a miss means that the cone, cut at `len`, does not meet the box.
fn cone_slab(n: BvhNode, origin: vec3f, axis: vec3f, inv_axis: vec3f, tan_t: f32, len: f32, margin: f32) -> f32 {
    let c = 0.5 * (n.min.xyz + n.max.xyz);
    let h = 0.5 * (n.max.xyz - n.min.xyz);
    let reach = clamp(dot(c - origin, axis) + dot(h, abs(axis)), 0.0, len);
    let grow = reach * tan_t + margin;
    let grown = BvhNode(vec4f(n.min.xyz - grow, 0.0), vec4f(n.max.xyz + grow, 0.0));
    return slab(grown, origin, inv_axis, 0.0, len);
}

// Whether the plane of `tri` leaves `origin` and the whole sphere `bound` (xyz centre, w
// radius) strictly on one side, beyond the rounding of the products: then no segment from
// `origin` to a point of the sphere meets the triangle at a distance above 0. Degenerate
// triangles, which `intersect` never hits, are skipped too.
fn plane_separates(tri: Triangle, origin: vec3f, bound: vec4f) -> bool {
    let p0 = tri.p0.xyz;
    let e1 = tri.p1.xyz - p0;
    let e2 = tri.p2.xyz - p0;
    let nrm = cross(e1, e2);
    let nl = length(nrm);
    if (nl == 0.0) {
        return true;
    }
    let d = origin - p0;
    let dc = bound.xyz - p0;
    let sp = dot(nrm, d);
    let sc = dot(nrm, dc);
    // A difference of two floats is within one rounding of itself, so each product is within
    // about 8 roundings of |d| |e1| |e2| (resp. |dc| |e1| |e2|): twice that.
    let tol = 1e-6 * (length(d) + length(dc)) * length(e1) * length(e2);
    let far = nl * bound.w + tol;
    return (sp > tol && sc > far) || (sp < -tol && sc < -far);
}

// Which of the shadow rays from `origin` to the lights `first + j`, for the bits j of `up`
// (`shadow_ray_to`, t_min 0), something occludes: each bit of the answer is what
// `traverse(ray, true, ...)` gives for that ray. Every one of those lights lies in the sphere
// `bound` (xyz centre, w radius), and `origin` lies outside it. One traversal of the cone from
// `origin` around the sphere (cut where the sphere ends along its axis) visits the nodes that
// any of the rays may enter (`cone_slab`) instead of one traversal per ray or pair of rays.
// At a leaf, the triangles whose plane separates `origin` from the sphere (`plane_separates`)
// are passed over; at the first other one each open ray is tested against the leaf's box, and
// those that enter it against that triangle and the leaf's later ones. It returns once every
// ray is occluded.
fn occluded_cone(origin: vec3f, first: u32, up: u32, bound: vec4f, node_count: u32) -> u32 {
    var occ = 0u;
    if (node_count == 0u || up == 0u) {
        return occ;
    }
    let to_c = bound.xyz - origin;
    let dist = sqrt(dot(to_c, to_c));
    let r = bound.w;
    let axis = to_c / dist;
    let tan_t = 1.0001 * r / sqrt(max(dist * dist - r * r, 1e-30));
    let len = dist + r;
    let inv_axis = safe_inverse(axis);
    let margin = 4e-6 * (max(abs(origin.x), max(abs(origin.y), abs(origin.z))) + len);
    if (cone_slab(nodes[0], origin, axis, inv_axis, tan_t, len, margin) < 0.0) {
        return occ;
    }
    var stack: array<u32, BVH_MAX_DEPTH>;
    var sp = 0u;
    var node_index = 0u;
    loop {
        let node = nodes[node_index];
        let index = bitcast<u32>(node.min.w);
        let count = bitcast<u32>(node.max.w);
        if (count > 0u) {
            // The open rays that enter the leaf's box, found at its first triangle that the
            // plane test leaves.
            var enter = 0u;
            var entered = false;
            for (var i = index; i < index + count; i++) {
                let tri = triangles[i];
                if (plane_separates(tri, origin, bound)) {
                    continue;
                }
                if (!entered) {
                    entered = true;
                    var rest = up & ~occ;
                    while (rest != 0u) {
                        let j = firstTrailingBit(rest);
                        rest &= rest - 1u;
                        let s = shadow_ray_to(lights[first + j].position.xyz, origin);
                        if (slab(node, origin, safe_inverse(s.xyz), 0.0, s.w) >= 0.0) {
                            enter |= 1u << j;
                        }
                    }
                }
                var open = enter & ~occ;
                if (open == 0u) {
                    break;
                }
                while (open != 0u) {
                    let j = firstTrailingBit(open);
                    open &= open - 1u;
                    let s = shadow_ray_to(lights[first + j].position.xyz, origin);
                    let h = intersect(tri, Ray(origin, s.xyz, 0.0, s.w), s.w);
                    if (h.x > 0.0) {
                        occ |= 1u << j;
                    }
                }
            }
            if (occ == up) {
                return occ;
            }
        } else {
            let left = index;
            let right = index + 1u;
            let tl = cone_slab(nodes[left], origin, axis, inv_axis, tan_t, len, margin);
            let tr = cone_slab(nodes[right], origin, axis, inv_axis, tan_t, len, margin);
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
    return occ;
}
