//! The WGSL kernels against their CPU specifications: SPMM and raw-BTF evaluation at random
//! texels and directions with every component limit (also with the heap split across several
//! bindings), and BVH traversal against brute-force intersection.

mod common;

use std::sync::Arc;

use common::{context, random_spmm_layout, upper};
use glam::Vec3;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use velvet_btf::interp::{BtfInterpolator, Outside, Projection};
use velvet_btf::{Btf, BtfMeta, Sampling, Storage};
use velvet_gpu::basis::gpu_reference;
use velvet_gpu::material::{MaterialData, ResolvedMaterial};
use velvet_gpu::{ALL_COMPONENTS, ContextOptions, EvalQuery, GpuBasis, GpuEvaluator, GpuTracer};
use velvet_scene::bvh::intersect_triangle;
use velvet_scene::{BuiltinScene, Mesh, MeshData, Ray, RenderSettings, SceneGeometry};
use velvet_spmm::model::{BasisPrecision, ResidualLayout, Spmm, TexelPrecision};

/// Relative error of `gpu` against `cpu`: the largest channel difference over the value's
/// magnitude (its largest channel), with the floor `1e-3` on the magnitude (values are
/// reflectance times cosine, typically 0.01 to 1).
fn rel_err(gpu: [f32; 3], cpu: [f32; 3]) -> f32 {
    let mag = cpu.iter().fold(1e-3f32, |m, c| m.max(c.abs()));
    (0..3).map(|c| (gpu[c] - cpu[c]).abs() / mag).fold(0.0, f32::max)
}

fn spmm_material(model: Spmm, residual: bool) -> ResolvedMaterial {
    ResolvedMaterial {
        name: "test".into(),
        data: MaterialData::Spmm {
            model: Arc::new(model),
            tile_mm: 10.0,
            rotation_deg: 0.0,
            residual,
        },
        mirror: Vec3::ZERO,
        file: None,
    }
}

/// Random queries: texels, upper-hemisphere directions (a few below the horizon), every
/// component limit 0..=K and "all".
fn queries(seed: u64, texels: u32, k: u32, n: usize) -> Vec<EvalQuery> {
    let mut rng = Pcg64Mcg::seed_from_u64(seed);
    (0..n)
        .map(|i| {
            let mut wi = upper(&mut rng);
            let wo = upper(&mut rng);
            if i % 50 == 7 {
                wi.z = -wi.z;
            }
            let limit = (i as u32) % (k + 2);
            EvalQuery {
                texel: rng.random_range(0..texels),
                wi,
                wo,
                components: if limit == k + 1 { ALL_COMPONENTS } else { limit },
            }
        })
        .collect()
}

/// `k` components and up to `max_lobes` lobes per texel: the frame keeps up to 4 lobes and 8
/// coefficients of a hit in registers and reads larger texels from the heap; both paths run.
/// The model stores its basis at `precision` and its lobe weights and coefficients at `texel`;
/// the GPU holds the basis as `basis` says. The reference is the CPU evaluation of the model
/// whose values the GPU holds (`gpu_reference`: the dequantised 8-bit basis, and 8-bit
/// coefficients for scalar components; for a model stored as snorm8, and q8 for scalar
/// components, the model itself).
fn check_spmm(
    opts: &ContextOptions,
    precisions: (BasisPrecision, TexelPrecision),
    basis: GpuBasis,
    k: usize,
    max_lobes: usize,
    expect_split: bool,
) {
    let rgb = ResidualLayout::Rgb;
    check_spmm_in(rgb, opts, precisions, basis, k, max_lobes, expect_split, false);
}

/// [`check_spmm`], and with the residual also the same light directions two at a time at one
/// hit (the pair kernel, its own pipeline: compiled only where a check asks for it, since
/// lavapipe takes seconds a pipeline).
fn check_spmm_paired(
    opts: &ContextOptions,
    precisions: (BasisPrecision, TexelPrecision),
    basis: GpuBasis,
    k: usize,
    max_lobes: usize,
) {
    check_spmm_in(ResidualLayout::Rgb, opts, precisions, basis, k, max_lobes, false, true);
}

/// [`check_spmm`] for a model whose residual components are in `layout`, in pairs too where
/// `pairs` ([`check_spmm_paired`]). Scalar components are always packed with an 8-bit basis,
/// on the square curve for a model stored as f16 or f32.
#[allow(clippy::too_many_arguments)]
fn check_spmm_in(
    layout: ResidualLayout,
    opts: &ContextOptions,
    (precision, texel): (BasisPrecision, TexelPrecision),
    basis: GpuBasis,
    k: usize,
    max_lobes: usize,
    expect_split: bool,
    pairs: bool,
) {
    let Some(ctx) = context(opts) else { return };
    let s = Sampling::ubo2003();
    let mut parts = random_spmm_layout(7, 8, s.clone(), s.clone(), k, max_lobes, precision, layout)
        .into_parts();
    parts.texel_precision = texel;
    let model = Spmm::from_parts(parts).unwrap();
    let reference = gpu_reference(&model, basis).unwrap();
    let interp = BtfInterpolator::new(&s, &s, Projection::default(), Outside::default()).unwrap();
    for residual in [true, false] {
        let material = spmm_material(model.clone(), residual);
        let ev = GpuEvaluator::with_basis(&ctx, &material, basis).unwrap();
        assert_eq!(ev.heap().split().slices > 1, expect_split, "{:?}", ev.heap().split());
        let q = queries(11, model.texel_count() as u32, k as u32, 4000);
        // With the residual and `pairs`: light directions two at a time at one hit (texel,
        // view, limit), as the frame kernel shades its lights from 4 (the analytic part alone
        // takes the same path). The second direction of a pair is an unrelated one, one near
        // the first (their interpolation triangles often share some or all captured
        // directions, whose taps the scalar layout reads once for both) or the first itself.
        let paired: Vec<EvalQuery> = if residual && pairs {
            q.chunks_exact(2)
                .enumerate()
                .flat_map(|(i, p)| {
                    let wi = match i % 3 {
                        0 => p[1].wi,
                        1 => (p[0].wi + 0.15 * p[1].wi).normalize(),
                        _ => p[0].wi,
                    };
                    [p[0], EvalQuery { wi, ..p[0] }]
                })
                .collect()
        } else {
            Vec::new()
        };
        let (single, _) = ev.eval(&q).unwrap();
        let (in_pairs, _) = ev.eval_pairs(&paired).unwrap();
        let (mut worst, mut worst_stored) = (0.0f32, 0.0f32);
        for (how, q, gpu) in [("alone", &q, &single), ("in pairs", &paired, &in_pairs)] {
            for (q, g) in q.iter().zip(gpu) {
                let limit = (q.components != ALL_COMPONENTS).then_some(q.components as usize);
                let (texel, res) =
                    (q.texel as usize, if residual { Some(limit.unwrap_or(k)) } else { None });
                let cpu = reference.eval(&interp, texel, q.wi, q.wo, res);
                let e = rel_err(*g, cpu);
                assert!(e <= 1e-4, "query {q:?} {how}: GPU {g:?} vs CPU {cpu:?} (error {e:e})");
                worst = worst.max(e);
                worst_stored =
                    worst_stored.max(rel_err(*g, model.eval(&interp, texel, q.wi, q.wo, res)));
            }
        }
        // The 8-bit basis is measurably not the stored one: the tolerance tells them apart
        // (with components; the random means alone are too small to show it).
        let requantised = basis.format(precision) != GpuBasis::Stored.format(precision);
        if requantised && residual && k > 0 {
            assert!(worst_stored > 1e-4, "8-bit basis within {worst_stored:e} of the stored one");
        }
        eprintln!(
            "{precision:?} {layout:?} basis ({texel:?} texel data) on the GPU as {} K {k} \
             residual {residual}: worst relative error {worst:e}",
            basis.name()
        );
    }
}

const F16: (BasisPrecision, TexelPrecision) = (BasisPrecision::F16, TexelPrecision::F32);
const F32: (BasisPrecision, TexelPrecision) = (BasisPrecision::F32, TexelPrecision::F32);

#[test]
fn spmm_eval_matches_the_cpu_specification() {
    let o = ContextOptions::default();
    check_spmm_paired(&o, F16, GpuBasis::Stored, 4, 4);
    check_spmm(&o, F32, GpuBasis::Stored, 4, 4, false);
    check_spmm_paired(&o, F16, GpuBasis::Stored, 10, 7);
    // f16 lobe weights and coefficients.
    check_spmm(&o, (BasisPrecision::F16, TexelPrecision::F16), GpuBasis::Stored, 5, 4, false);
}

#[test]
fn spmm_eval_with_the_8bit_basis_matches_the_dequantised_model() {
    // The mean alone (K = 0), one 16-byte load per tap (K = 4), two (K = 5, 8), and the heap
    // path past 8 components; from an f16 and an f32 model.
    let o = ContextOptions::default();
    check_spmm(&o, F16, GpuBasis::Snorm8, 0, 2, false);
    check_spmm(&o, F16, GpuBasis::Snorm8, 4, 4, false);
    check_spmm_paired(&o, F32, GpuBasis::Snorm8, 5, 4);
    check_spmm(&o, F16, GpuBasis::Snorm8, 8, 4, false);
    check_spmm(&o, F16, GpuBasis::Snorm8, 10, 7, false);
    // The square curve, on both paths.
    check_spmm(&o, F16, GpuBasis::Snorm8Sq, 0, 2, false);
    check_spmm(&o, F32, GpuBasis::Snorm8Sq, 5, 4, false);
    check_spmm(&o, F16, GpuBasis::Snorm8Sq, 8, 4, false);
    check_spmm_paired(&o, F16, GpuBasis::Snorm8Sq, 10, 7);
}

#[test]
fn spmm_eval_of_a_model_stored_with_an_8bit_basis_matches_the_model() {
    // Stored as snorm8 (with f32 and f16 texel data), packed as it is: the GPU evaluation
    // matches the CPU evaluation of the model itself, in registers (K <= 8) and from the heap.
    let o = ContextOptions::default();
    let (s32, s16) = (
        (BasisPrecision::Snorm8, TexelPrecision::F32),
        (BasisPrecision::Snorm8, TexelPrecision::F16),
    );
    check_spmm(&o, s32, GpuBasis::Stored, 4, 4, false);
    check_spmm(&o, s16, GpuBasis::Stored, 0, 2, false);
    check_spmm(&o, s16, GpuBasis::Stored, 8, 4, false);
    check_spmm_paired(&o, s16, GpuBasis::Stored, 12, 7);
    check_spmm(&o, s16, GpuBasis::Snorm8, 8, 4, false);
    // On the square curve; re-quantised to the linear one at upload.
    let q16 = (BasisPrecision::Snorm8Sq, TexelPrecision::F16);
    check_spmm(&o, (BasisPrecision::Snorm8Sq, TexelPrecision::F32), GpuBasis::Stored, 4, 4, false);
    check_spmm(&o, q16, GpuBasis::Stored, 8, 4, false);
    check_spmm(&o, q16, GpuBasis::Stored, 12, 7, false);
    check_spmm(&o, q16, GpuBasis::Snorm8, 8, 4, false);
}

#[test]
fn spmm_eval_of_scalar_components_matches_the_cpu_specification() {
    // The mean alone (K = 0), one 16-byte load per tap at every count of the fast path's
    // groups (K = 1, 5, 9, 12, 13), two loads (K = 14, 18 and 29, the most the fast path
    // takes), and the byte-by-byte path past 29 components; stored as snorm8 on either curve,
    // or as f16 and quantised at upload; coefficients in f16 or as 8-bit codes.
    let o = ContextOptions::default();
    let sq16 = (BasisPrecision::Snorm8Sq, TexelPrecision::F16);
    let sq8 = (BasisPrecision::Snorm8Sq, TexelPrecision::Q8);
    let s8 = (BasisPrecision::Snorm8, TexelPrecision::F32);
    let scalar = ResidualLayout::Scalar;
    // In pairs: one load a tap, two, and past the fast path.
    for k in [0, 1, 5, 9, 12, 13, 14, 29] {
        let pairs = [5, 14, 29].contains(&k);
        check_spmm_in(scalar, &o, sq16, GpuBasis::Stored, k, 4, false, pairs);
    }
    check_spmm_in(scalar, &o, sq8, GpuBasis::Stored, 18, 4, false, true);
    check_spmm_in(scalar, &o, sq8, GpuBasis::Stored, 30, 7, false, true);
    check_spmm_in(scalar, &o, s8, GpuBasis::Stored, 12, 4, false, false);
    check_spmm_in(scalar, &o, F16, GpuBasis::Stored, 12, 4, false, false);
    check_spmm_in(scalar, &o, F32, GpuBasis::Snorm8, 6, 4, false, false);
}

#[test]
fn spmm_eval_with_the_heap_split_across_bindings() {
    // The test model's heap is about 1 MB: 256 KiB bindings split it into several slices.
    let opts = ContextOptions { max_binding_bytes: Some(256 << 10), ..Default::default() };
    check_spmm(&opts, F16, GpuBasis::Stored, 4, 4, true);
    check_spmm(&opts, F16, GpuBasis::Snorm8, 4, 4, true);
    check_spmm(&opts, (BasisPrecision::Snorm8, TexelPrecision::F16), GpuBasis::Stored, 8, 4, true);
    check_spmm(
        &opts,
        (BasisPrecision::Snorm8Sq, TexelPrecision::F16),
        GpuBasis::Stored,
        8,
        4,
        true,
    );
}

/// The light side of one corner (the ambient-occlusion direction's `pick_corner`): the GPU,
/// alone and in pairs (either direction of a pair picked, or both), against the CPU
/// evaluation with the taps of the corner the CPU specification picks, for RGB components in
/// f16 and scalar components with 8-bit codes.
#[test]
fn picked_light_corners_match_the_cpu_specification() {
    use velvet_gpu::eval::pick_corner;
    let Some(ctx) = context(&ContextOptions::default()) else { return };
    let s = Sampling::ubo2003();
    let interp = BtfInterpolator::new(&s, &s, Projection::default(), Outside::default()).unwrap();
    let models = [
        (
            "rgb",
            random_spmm_layout(
                3,
                8,
                s.clone(),
                s.clone(),
                4,
                4,
                BasisPrecision::F16,
                ResidualLayout::Rgb,
            ),
        ),
        ("scalar", common::random_q8_scalar(4, 8, 18, 4)),
    ];
    for (name, model) in models {
        let reference = gpu_reference(&model, GpuBasis::Stored).unwrap();
        let ev = GpuEvaluator::new(&ctx, &spmm_material(model.clone(), true)).unwrap();
        let q = queries(5, model.texel_count() as u32, model.components() as u32, 2000);
        // Pairs: an unrelated second direction, or one near the first.
        let paired: Vec<EvalQuery> = q
            .chunks_exact(2)
            .enumerate()
            .flat_map(|(i, p)| {
                let wi = if i % 2 == 0 { p[1].wi } else { (p[0].wi + 0.15 * p[1].wi).normalize() };
                [p[0], EvalQuery { wi, ..p[0] }]
            })
            .collect();
        let cpu = |q: &EvalQuery, u: f32| {
            let limit = (q.components != ALL_COMPONENTS).then_some(q.components as usize);
            let light = pick_corner(interp.lights().weights(q.wi), u);
            let taps = BtfInterpolator::combine(interp.views().weights(q.wo), light);
            let res = Some(limit.unwrap_or(model.components()));
            reference.eval_taps(q.texel as usize, q.wi, q.wo, &taps, res)
        };
        // A pick within 1e-4 of a corner's boundary may fall on either side of it in f32.
        let near_edge = |q: &EvalQuery, u: f32| {
            let w = interp.lights().weights(q.wi);
            u >= 0.0 && [w[0].1, w[0].1 + w[1].1].iter().any(|c| (u - c).abs() < 1e-4)
        };
        let mut differed = 0;
        for u in [0.1f32, 0.5, 0.93] {
            let (gpu, _) = ev.eval_picked(&q, u).unwrap();
            for (q, g) in q.iter().zip(&gpu) {
                if near_edge(q, u) {
                    continue;
                }
                let c = cpu(q, u);
                let e = rel_err(*g, c);
                assert!(e <= 1e-4, "{name} {q:?} pick {u}: GPU {g:?} vs CPU {c:?} ({e:e})");
                differed += usize::from(rel_err(c, cpu(q, -1.0)) > 1e-3);
            }
            for picks in [[u, -1.0], [-1.0, u], [u, 1.0 - u]] {
                let (gpu, _) = ev.eval_pairs_picked(&paired, picks).unwrap();
                for (i, (q, g)) in paired.iter().zip(&gpu).enumerate() {
                    let u = picks[i % 2];
                    if near_edge(q, u) {
                        continue;
                    }
                    let c = cpu(q, u);
                    let e = rel_err(*g, c);
                    assert!(
                        e <= 1e-4,
                        "{name} {q:?} in pairs, picks {picks:?}: GPU {g:?} vs \
                        CPU {c:?} ({e:e})"
                    );
                }
            }
        }
        // The picks changed most values: the residual of one corner is not the interpolation.
        assert!(differed > q.len(), "{name}: only {differed} picked values differ from all taps'");
        assert!(
            ev.eval_picked(&q, 1.0).is_err() && ev.eval_pairs_picked(&paired, [0.5, 1.0]).is_err()
        );
    }
}

#[test]
fn pairs_that_are_not_pairs_are_refused() {
    let Some(ctx) = context(&ContextOptions::default()) else { return };
    let s = Sampling::ubo2003();
    let model =
        random_spmm_layout(5, 4, s.clone(), s, 2, 2, BasisPrecision::F16, ResidualLayout::Rgb);
    let ev = GpuEvaluator::new(&ctx, &spmm_material(model, true)).unwrap();
    let q = queries(3, 16, 2, 4);
    let e = ev.eval_pairs(&q[..3]).unwrap_err().to_string();
    assert!(e.contains("3 queries"), "{e}");
    let e = ev.eval_pairs(&q).unwrap_err().to_string();
    assert!(e.contains("queries 0 and 1"), "{e}");
    let pair = [q[0], EvalQuery { wi: q[1].wi, ..q[0] }];
    let (got, _) = ev.eval_pairs(&pair).unwrap();
    let (alone, _) = ev.eval(&pair).unwrap();
    assert_eq!(got.len(), 2);
    for (g, a) in got.iter().zip(&alone) {
        assert!(rel_err(*g, *a) <= 1e-6, "{g:?} in a pair, {a:?} alone");
    }
}

#[test]
fn btf_eval_matches_cpu_interpolation() {
    let Some(ctx) = context(&ContextOptions::default()) else { return };
    let s = Sampling::ubo2003();
    let mut btf = Btf::zeros(4, 4, s.clone(), s.clone(), Storage::F16, BtfMeta::default()).unwrap();
    let mut rng = Pcg64Mcg::seed_from_u64(3);
    for t in 0..16 {
        for v in 0..s.len() {
            for l in 0..s.len() {
                btf.set(t, v, l, [rng.random(), rng.random(), rng.random()]);
            }
        }
    }
    let interp = BtfInterpolator::for_btf(&btf, Projection::default(), Outside::default()).unwrap();
    let btf = Arc::new(btf);
    let m = ResolvedMaterial {
        name: "raw".into(),
        data: MaterialData::Btf { btf: btf.clone(), tile_mm: 10.0, rotation_deg: 0.0 },
        mirror: Vec3::ZERO,
        file: None,
    };
    let ev = GpuEvaluator::new(&ctx, &m).unwrap();
    let q: Vec<EvalQuery> = (0..3000)
        .map(|_| EvalQuery {
            texel: rng.random_range(0..16),
            wi: upper(&mut rng),
            wo: upper(&mut rng),
            components: 0,
        })
        .collect();
    let (gpu, _) = ev.eval(&q).unwrap();
    for (q, g) in q.iter().zip(&gpu) {
        let cpu = btf.interpolate(&interp, q.texel as usize, q.wi, q.wo);
        let e = rel_err(*g, cpu);
        assert!(e <= 1e-4, "{q:?}: GPU {g:?} vs CPU {cpu:?}");
    }
}

/// Brute force: the closest hit over every triangle.
fn brute_force(g: &SceneGeometry, ray: &Ray) -> Option<(f32, u32)> {
    let mut best: Option<(f32, u32)> = None;
    for (i, tri) in g.triangles.iter().enumerate() {
        let t_max = best.map_or(ray.t_max, |b| b.0);
        if let Some((t, _, _)) = intersect_triangle(tri, ray, t_max) {
            best = Some((t, i as u32));
        }
    }
    best
}

/// GPU traversal of `rays` (closest hit, any hit, and the two-ray any hit of each ray with its
/// partner) against brute force; more than `min_hits` of them (a fraction) hit something.
fn check_traversal(g: &SceneGeometry, rays: &[Ray], min_hits: f64) {
    let Some(ctx) = context(&ContextOptions::default()) else { return };
    let tracer = GpuTracer::new(&ctx, g);
    let hits = tracer.trace(rays).unwrap();
    let mut hit_count = 0;
    for (i, (ray, h)) in rays.iter().zip(&hits).enumerate() {
        let want = brute_force(g, ray);
        assert_eq!(h.any, want.is_some(), "any-hit of {ray:?}");
        // The two-ray traversal: this ray and its partner's direction and interval from this
        // ray's origin.
        let p = &rays[if i ^ 1 < rays.len() { i ^ 1 } else { i }];
        let partner = Ray { dir: p.dir, t_max: p.t_max, ..*ray };
        let pair = [want.is_some(), brute_force(g, &partner).is_some()];
        assert_eq!(h.pair, pair, "occluded_pair of {ray:?} and {partner:?}");
        match want {
            None => assert_eq!(h.triangle, u32::MAX, "{ray:?} should miss"),
            Some((t, tri)) => {
                hit_count += 1;
                assert!(h.triangle != u32::MAX, "{ray:?} should hit triangle {tri} at {t}");
                // Ties between triangles sharing an edge may pick either; t must agree.
                assert!((h.t - t).abs() <= 1e-5 * t.max(1.0), "{ray:?}: t {} vs {t}", h.t);
            }
        }
    }
    let n = rays.len() as f64;
    assert!(hit_count as f64 > min_hits * n, "the test rays hit something ({hit_count})");
}

/// Shadow rays in pairs, as the frame traces two lights at a hit: from points on the Cornell
/// box's surfaces toward two points inside it, close together (coherent rays, mostly through
/// the same nodes), equal, or unrelated, each ray ending short of its point.
#[test]
fn shadow_ray_pairs_match_brute_force() {
    let scene = BuiltinScene::Cornell.scene(RenderSettings::default()).unwrap();
    let g = SceneGeometry::build(&scene).unwrap();
    let mut rng = Pcg64Mcg::seed_from_u64(8);
    let (lo, hi) = g.bounds;
    let inside =
        |rng: &mut Pcg64Mcg| lo + (hi - lo) * Vec3::new(rng.random(), rng.random(), rng.random());
    let mut rays = Vec::new();
    for k in 0..1500 {
        let t = &g.triangles[rng.random_range(0..g.triangles.len())];
        let (a, b) = (rng.random::<f32>(), rng.random::<f32>());
        let (a, b) = if a + b > 1.0 { (1.0 - a, 1.0 - b) } else { (a, b) };
        let v = |q: &[f32; 4]| Vec3::from_slice(&q[..3]);
        let p = v(&t.p0) * (1.0 - a - b) + v(&t.p1) * a + v(&t.p2) * b;
        let l0 = inside(&mut rng);
        let l1 = match k % 3 {
            0 => l0 + 0.02 * (inside(&mut rng) - lo) / (hi - lo).max_element(),
            1 => l0,
            _ => inside(&mut rng),
        };
        for l in [l0, l1] {
            let d = l - p;
            let len = d.length().max(1e-6);
            let mut r = Ray::new(p, d / len);
            r.t_min = 1e-4;
            r.t_max = len * (1.0 - 1e-4);
            rays.push(r);
        }
    }
    check_traversal(&g, &rays, 0.1);
    let misses = rays.iter().filter(|r| brute_force(&g, r).is_none()).count();
    assert!(misses as f64 > 0.1 * rays.len() as f64, "{misses} unoccluded shadow rays");
}

#[test]
fn traversal_matches_brute_force_on_random_rays() {
    let scene = BuiltinScene::Cornell.scene(RenderSettings::default()).unwrap();
    let g = SceneGeometry::build(&scene).unwrap();
    let mut rng = Pcg64Mcg::seed_from_u64(5);
    let (lo, hi) = g.bounds;
    let rays: Vec<Ray> = (0..3000)
        .map(|i| {
            let o = lo + (hi - lo) * Vec3::new(rng.random(), rng.random(), rng.random());
            let d = Vec3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
            )
            .normalize_or(Vec3::Y);
            let mut r = Ray::new(o, d);
            if i % 3 == 0 {
                r.t_max = rng.random_range(0.01..0.3);
            }
            r
        })
        .collect();
    check_traversal(&g, &rays, 0.25);
}

#[test]
fn traversal_of_a_mesh_with_degenerate_triangles() {
    // A grid of triangles where every third one is degenerate (collinear or repeated vertices).
    let mut positions = Vec::new();
    let mut triangles = Vec::new();
    for i in 0..20 {
        for j in 0..20 {
            let base = positions.len() as u32;
            let (x, z) = (i as f32 * 0.05, j as f32 * 0.05);
            positions.push(Vec3::new(x, 0.0, z));
            positions.push(Vec3::new(x + 0.05, 0.01 * i as f32, z));
            positions.push(Vec3::new(x, 0.0, z + 0.05));
            positions.push(Vec3::new(x + 0.1, 0.0, z + 0.1));
            match (i + j) % 3 {
                0 => triangles.push([base, base, base + 1]),
                1 => triangles.push([base, base + 3, base + 3]),
                _ => {}
            }
            triangles.push([base, base + 1, base + 2]);
        }
    }
    let triangle_materials = vec![0; triangles.len()];
    let mesh = Mesh::from_data(
        MeshData {
            positions,
            normals: None,
            uvs: None,
            triangles,
            triangle_materials,
            material_names: vec!["spmm0".into()],
        },
        std::path::Path::new("<degenerate>"),
    )
    .unwrap();
    let mut scene = BuiltinScene::Plane { tilt_deg: 0.0 }.scene(RenderSettings::default()).unwrap();
    scene.meshes = vec![velvet_scene::MeshInstance {
        material: Some("spmm0".into()),
        ..velvet_scene::MeshInstance::new(velvet_scene::MeshSource::Inline(Arc::new(mesh)))
    }];
    let g = SceneGeometry::build(&scene).unwrap();
    let mut rng = Pcg64Mcg::seed_from_u64(9);
    let rays: Vec<Ray> = (0..2000)
        .map(|_| {
            let o = Vec3::new(rng.random_range(-0.1..1.1), 0.5, rng.random_range(-0.1..1.1));
            let d = Vec3::new(rng.random_range(-0.3..0.3), -1.0, rng.random_range(-0.3..0.3));
            Ray::new(o, d.normalize())
        })
        .collect();
    check_traversal(&g, &rays, 0.25);
}
