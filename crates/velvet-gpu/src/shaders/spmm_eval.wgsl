// spmm_eval.wgsl: evaluates material 0 (an SPMM or a raw BTF) at a list of queries; the kernel
// the GPU-versus-CPU tests and the `spmm_eval` benchmark run (workgroup 64).
//
// Bindings: group 0 as heap.wgsl; group 1:
//   0 queries: array<EvalQuery>, read (Rust mirror: layout::GpuEvalQuery)
//   1 results: array<vec4f>, read-write (rgb; w unused)
//   2 count: uniform vec4<u32> (x = number of queries)

struct EvalQuery {
    wi: vec4f,   // light direction, texel frame; w = bits of the texel index
    wo: vec4f,   // view direction, texel frame; w = bits of the component limit
}

@group(1) @binding(0) var<storage, read> queries: array<EvalQuery>;
@group(1) @binding(1) var<storage, read_write> results: array<vec4f>;
@group(1) @binding(2) var<uniform> query_count: vec4<u32>;

@compute @workgroup_size(64)
fn spmm_eval_main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x;
    if (i >= query_count.x) {
        return;
    }
    let q = queries[i];
    let m = materials[0];
    let texel = bitcast<u32>(q.wi.w);
    let k = bitcast<u32>(q.wo.w);
    var v = vec3f(0.0);
    if (m.kind == KIND_SPMM) {
        let h = spmm_hit(m, texel, q.wo.xyz);
        v = spmm_eval_hit(m, h, q.wi.xyz, q.wo.xyz, k);
    } else if (m.kind == KIND_BTF) {
        if (q.wo.z > 0.0) {
            let vw = dir_weights(m.view_table, q.wo.xyz);
            v = btf_eval(m, texel, vw, load_table(m.light_table), q.wi.xyz);
        }
    }
    results[i] = vec4f(v, 0.0);
}
