// trace_test.wgsl: closest and any hit of a list of rays (the traversal tests; workgroup 64).
//
// Bindings: group 1 as trace.wgsl; group 0:
//   0 test_rays: array<TestRay>, read (Rust mirror: layout::GpuTestRay)
//   1 closest: array<vec4f>, read-write (t, bits of the triangle index, u, v)
//   2 any: array<u32>, read-write: bit 0 when the ray hits anything in its interval; bits 1 and
//     2 `occluded_pair` of this ray and its partner (ray i ^ 1, or i itself for the last of an
//     odd count) taken from this ray's origin with this ray's t_min
//   3 test_params: uniform vec4<u32> (x = number of rays, y = BVH nodes)

struct TestRay {
    origin: vec4f,   // w = t_min
    dir: vec4f,      // w = t_max
}

@group(0) @binding(0) var<storage, read> test_rays: array<TestRay>;
@group(0) @binding(1) var<storage, read_write> closest: array<vec4f>;
@group(0) @binding(2) var<storage, read_write> any: array<u32>;
@group(0) @binding(3) var<uniform> test_params: vec4<u32>;

@compute @workgroup_size(64)
fn trace_test_main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    if (i >= test_params.x) {
        return;
    }
    let r = test_rays[i];
    let ray = Ray(r.origin.xyz, r.dir.xyz, r.origin.w, r.dir.w);
    let h = traverse(ray, false, test_params.y);
    closest[i] = vec4f(h.t, bitcast<f32>(h.triangle), h.u, h.v);
    let alone = select(0u, 1u, traverse(ray, true, test_params.y).triangle != 0xffffffffu);
    let p = test_rays[select(i ^ 1u, i, (i ^ 1u) >= test_params.x)];
    let pair = occluded_pair(r.origin.xyz, r.origin.w, r.dir.xyz, r.dir.w, p.dir.xyz, p.dir.w,
        test_params.y);
    any[i] = alone | select(0u, 2u, pair.x) | select(0u, 4u, pair.y);
}
