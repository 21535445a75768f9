// spmm_eval.wgsl: evaluates material 0 (an SPMM or a raw BTF) at a list of queries; the kernel
// the GPU-versus-CPU tests and the `spmm_eval` benchmark run (workgroup 64).
//
// Bindings: group 0 as heap.wgsl; group 1:
//   0 queries: array<EvalQuery>, read (Rust mirror: layout::GpuEvalQuery)
//   1 results: array<vec4f>, read-write (rgb; w unused)
//   2 count: uniform vec4<u32> (x = number of queries; y, z = bits of the f32 corner picks of
//     a query's light direction and, in pairs, of the second one's: `pick_corner`, negative for
//     all three corners)
//
// Pipeline constant PAIR_LIGHTS: in pairs, invocation i evaluating queries 2 i and 2 i + 1 at
// once through `spmm_eval_pair`, with the texel, view direction and component limit of query
// 2 i (a separate pipeline, so that the single kernel keeps its registers).

struct EvalQuery {
    wi: vec4f,   // light direction, texel frame; w = bits of the texel index
    wo: vec4f,   // view direction, texel frame; w = bits of the component limit
}

@group(1) @binding(0) var<storage, read> queries: array<EvalQuery>;
@group(1) @binding(1) var<storage, read_write> results: array<vec4f>;
@group(1) @binding(2) var<uniform> query_count: vec4<u32>;

fn eval_one(m: Material, q: EvalQuery, pick: f32) -> vec3f {
    let texel = bitcast<u32>(q.wi.w);
    if (m.kind == KIND_SPMM) {
        let h = spmm_hit(m, texel, q.wo.xyz);
        return spmm_eval_hit(m, h, q.wi.xyz, q.wo.xyz, bitcast<u32>(q.wo.w), pick);
    }
    if (m.kind == KIND_BTF && q.wo.z > 0.0) {
        let vw = dir_weights(m.view_table, q.wo.xyz);
        return btf_eval(m, texel, vw, load_table(m.light_table), q.wi.xyz);
    }
    return vec3f(0.0);
}

override PAIR_LIGHTS: bool = false;

@compute @workgroup_size(64)
fn spmm_eval_main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let m = materials[0];
    let pa = bitcast<f32>(query_count.y);
    let pb = bitcast<f32>(query_count.z);
    if (!PAIR_LIGHTS) {
        if (gid.x < query_count.x) {
            results[gid.x] = vec4f(eval_one(m, queries[gid.x], pa), 0.0);
        }
        return;
    }
    let i = 2u * gid.x;
    if (i + 1u >= query_count.x) {
        return;
    }
    let qa = queries[i];
    let qb = queries[i + 1u];
    if (m.kind != KIND_SPMM || qa.wi.z <= 0.0 || qb.wi.z <= 0.0 || qa.wo.z <= 0.0) {
        results[i] = vec4f(eval_one(m, qa, pa), 0.0);
        results[i + 1u] = vec4f(eval_one(m, qb, pb), 0.0);
        return;
    }
    let h = spmm_hit(m, bitcast<u32>(qa.wi.w), qa.wo.xyz);
    let r = spmm_eval_pair(m, h, qa.wi.xyz, qb.wi.xyz, qa.wo.xyz, bitcast<u32>(qa.wo.w), true,
        pa, pb);
    results[i] = vec4f(r.a, 0.0);
    results[i + 1u] = vec4f(r.b, 0.0);
}
