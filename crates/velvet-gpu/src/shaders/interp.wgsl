// interp.wgsl: direction interpolation weights, the GPU twin of
// `velvet_btf::interp::DirectionTable::weights` (projection, compact grid, 16-float records).
//
// No bindings. A direction table header is `layout::TABLE_WORDS` heap words:
//   0..2 grid origin (f32 x, y)   2..4 cell size   4..6 1 / cell size   6..8 resolution (u32 x, y)
//   8    z weight of the projection (1 parabolic, 0 orthographic, f32)
//   9    word offset of the records (16 f32 each: T^-1, origin v3, ids, v1, v2, masks, kind)
//   10   word offset of the cell starts (u32, cells + 1)
//   11   word offset of the cell references (u32 record indices)

struct DirWeights {
    ids: vec3<u32>,
    w: vec3f,
}

// A direction table's header, read once per hit and shared by every light.
struct DirTable {
    origin: vec2f,
    inv_cell: vec2f,
    res: vec2<u32>,
    z_weight: f32,
    records: u32,
    starts: u32,
    refs: u32,
}

fn load_table(table: u32) -> DirTable {
    return DirTable(
        vec2f(hf(table), hf(table + 1u)),
        vec2f(hf(table + 4u), hf(table + 5u)),
        vec2<u32>(hw(table + 6u), hw(table + 7u)),
        hf(table + 8u),
        hw(table + 9u),
        hw(table + 10u),
        hw(table + 11u),
    );
}

// Interpolation weights of direction `d` (tangent frame, need not be unit) over the captured
// directions of the table at heap word `table`.
fn dir_weights(table: u32, d: vec3f) -> DirWeights {
    return dir_weights_t(load_table(table), d);
}

fn dir_weights_t(t: DirTable, d: vec3f) -> DirWeights {
    var p = vec2f(0.0);
    if (d.z >= 0.0) {
        p = d.xy / (length(d) + t.z_weight * d.z);
    } else {
        // Below the surface: the horizon at the same azimuth.
        let l = length(d.xy);
        if (l > 0.0) {
            p = d.xy / l;
        }
    }
    // NaN or infinity (a zero direction): the normal.
    if (!(abs(p.x) <= 3.0e38 && abs(p.y) <= 3.0e38)) {
        p = vec2f(0.0);
    }
    let c = (p - t.origin) * t.inv_cell;
    let cx = u32(clamp(i32(c.x), 0, i32(t.res.x) - 1));
    let cy = u32(clamp(i32(c.y), 0, i32(t.res.y) - 1));
    let cell = cy * t.res.x + cx;
    let records = t.records;
    let starts = t.starts;
    let refs = t.refs;
    let s = hw(starts + cell);
    let e = hw(starts + cell + 1u);
    var best_margin = -3.0e38;
    var best_rec = 0u;
    var best_w = vec3f(0.0, 0.0, 1.0);
    for (var i = s; i < e; i++) {
        // A record is 16 floats at a multiple of 4 words: four 16-byte loads.
        let r = records + hw(refs + i) * 16u;
        let t_inv = hf4(r);
        let q1 = hf4(r + 4u);
        let q2 = hf4(r + 8u);
        let q3 = hf4(r + 12u);
        let dx = p.x - q1.x;
        let dy = p.y - q1.y;
        let l1 = t_inv.x * dx + t_inv.y * dy;
        let l2 = t_inv.z * dx + t_inv.w * dy;
        let w1 = q3.y * l1;
        let w2 = q3.z * l2;
        let w3 = 1.0 - w1 - w2;
        let ids = vec3<u32>(u32(q1.z), u32(q1.w), u32(q2.x));
        if (l1 >= 0.0 && l2 >= 0.0 && w3 >= 0.0) {
            return DirWeights(ids, vec3f(w1, w2, w3));
        }
        let margin = min(min(l1, l2), w3);
        if (margin > best_margin) {
            best_margin = margin;
            best_rec = r;
            best_w = vec3f(w1, w2, w3);
        }
    }
    // f32 rounding on a shared edge: the best candidate, weights clamped and renormalised.
    if (e == s) {
        return DirWeights(vec3<u32>(0u), vec3f(0.0, 0.0, 1.0));
    }
    let ids = vec3<u32>(u32(hf(best_rec + 6u)), u32(hf(best_rec + 7u)), u32(hf(best_rec + 8u)));
    let w = max(best_w, vec3f(0.0));
    let sum = w.x + w.y + w.z;
    if (sum > 0.0) {
        return DirWeights(ids, w / sum);
    }
    return DirWeights(ids, vec3f(0.0, 0.0, 1.0));
}
