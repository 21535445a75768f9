// micro.wgsl: roofline micro-benchmarks (workgroup 256): a fill kernel, a streaming-read kernel
// (memory bandwidth) and an FMA-chain kernel (fp32 throughput). Each kernel reduces what it
// computed to one u32 per workgroup so the host can check a checksum against its reference
// (`micro::stream_checksum_reference`, `micro::fma_checksum_reference`).
//
// Bindings (group 0; each pipeline's layout holds only the bindings its entry point uses):
//   0 fill_dst: array<vec4<u32>>, read-write (micro_fill)
//   1 params: uniform MicroParams (all; Rust mirror: micro::GpuMicroParams)
//   2 stream_src: array<vec4<u32>>, read (micro_stream; the buffer micro_fill wrote)
//   3 partials: array<u32>, read-write, one per workgroup (micro_stream, micro_fma)
//
// All loops are grid-stride loops over `params.threads` invocations (workgroups x 256).

struct MicroParams {
    count: u32,       // vec4<u32> elements of the data buffer (fill, stream)
    threads: u32,     // invocations in the dispatch
    iterations: u32,  // FMA loop trips (8 vec4 FMAs = 32 scalar FMAs each)
    seed: u32,        // fill pattern seed
    mul: f32,         // FMA multiplier (1.0: the chains stay exact integers)
    add: f32,         // FMA addend
    pad0: u32,
    pad1: u32,
}

@group(0) @binding(0) var<storage, read_write> fill_dst: array<vec4<u32>>;
@group(0) @binding(1) var<uniform> params: MicroParams;
@group(0) @binding(2) var<storage, read> stream_src: array<vec4<u32>>;
@group(0) @binding(3) var<storage, read_write> partials: array<u32>;

var<workgroup> group_sum: atomic<u32>;

// PCG hash (Jarzynski & Olano 2020), the pattern's word `i` is micro_word(i ^ seed).
fn micro_word(v: u32) -> u32 {
    let s = v * 747796405u + 2891336453u;
    let w = ((s >> ((s >> 28u) + 4u)) ^ s) * 277803737u;
    return (w >> 22u) ^ w;
}

@compute @workgroup_size(256)
fn micro_fill(@builtin(global_invocation_id) gid: vec3<u32>) {
    for (var i = gid.x; i < params.count; i += params.threads) {
        let w = 4u * i;
        fill_dst[i] = vec4<u32>(
            micro_word(w ^ params.seed),
            micro_word((w + 1u) ^ params.seed),
            micro_word((w + 2u) ^ params.seed),
            micro_word((w + 3u) ^ params.seed),
        );
    }
}

// Adds `v` to the workgroup's sum and has lane 0 write it to partials[wg].
fn reduce_group(v: u32, lane: u32, wg: u32) {
    if (lane == 0u) {
        atomicStore(&group_sum, 0u);
    }
    workgroupBarrier();
    atomicAdd(&group_sum, v);
    workgroupBarrier();
    if (lane == 0u) {
        partials[wg] = atomicLoad(&group_sum);
    }
}

// Reads every element once (coalesced: neighbouring lanes read neighbouring 16-byte elements)
// and sums the words with wrapping u32 addition.
@compute @workgroup_size(256)
fn micro_stream(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(local_invocation_index) lane: u32,
    @builtin(workgroup_id) wid: vec3<u32>,
) {
    var acc = vec4<u32>(0u);
    for (var i = gid.x; i < params.count; i += params.threads) {
        acc = acc + stream_src[i];
    }
    reduce_group(acc.x + acc.y + acc.z + acc.w, lane, wid.x);
}

// Eight independent chains x = fma(x, mul, add), four trips of each per loop iteration. With
// mul = 1 and add = 1 chain j of invocation g ends at (g & 7) + j + 4 * iterations exactly.
@compute @workgroup_size(256)
fn micro_fma(
    @builtin(global_invocation_id) gid: vec3<u32>,
    @builtin(local_invocation_index) lane: u32,
    @builtin(workgroup_id) wid: vec3<u32>,
) {
    let a0 = f32(gid.x & 7u);
    var x = vec4f(a0, a0 + 1.0, a0 + 2.0, a0 + 3.0);
    var y = x + vec4f(4.0);
    let m = vec4f(params.mul);
    let c = vec4f(params.add);
    for (var i = 0u; i < params.iterations; i++) {
        x = fma(x, m, c);
        y = fma(y, m, c);
        x = fma(x, m, c);
        y = fma(y, m, c);
        x = fma(x, m, c);
        y = fma(y, m, c);
        x = fma(x, m, c);
        y = fma(y, m, c);
    }
    let s = vec4<u32>(x) + vec4<u32>(y);
    reduce_group(s.x + s.y + s.z + s.w, lane, wid.x);
}
