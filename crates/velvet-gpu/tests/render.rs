//! Rendering tests with known answers: radiometry of a Lambertian plane under a point light,
//! ambient occlusion of an open plane and of a corner, small renders of the built-in scenes
//! against committed golden images, and an SPMM against its raw BTF in the same scene.

mod common;

use std::path::PathBuf;
use std::sync::Arc;

use common::{context, psnr};
use glam::Vec3;
use velvet_gpu::material::{MaterialData, ResolvedMaterial, resolve_materials};
use velvet_gpu::{ContextOptions, MaterialCache, Renderer, RendererOptions, ToneMap};
use velvet_scene::shapes::quad_from_corners;
use velvet_scene::{
    AmbientLight, BuiltinScene, Camera, Material, Mesh, MeshInstance, MeshSource, PointLight,
    RenderSettings, Scene, SceneGeometry,
};

fn settings(size: u32, frames: u32) -> RenderSettings {
    RenderSettings {
        width: size,
        height: size,
        frames,
        specular_depth: 0,
        ambient_occlusion: true,
        residual_components: None,
        exposure: 0.0,
    }
}

fn renderer(
    ctx: &velvet_gpu::GpuContext,
    scene: &Scene,
    jitter: bool,
) -> (Renderer, SceneGeometry) {
    let g = SceneGeometry::build(scene).unwrap();
    let m = resolve_materials(&g.materials, &mut MaterialCache::new()).unwrap();
    let opts =
        RendererOptions { jitter, seed: 1, tone_map: ToneMap::PbrNeutral, ..Default::default() };
    let r = scene_renderer(ctx, &g, &m, scene, opts);
    (r, g)
}

/// A renderer of `g` with materials `m` and `scene`'s camera, lights, ambient light and settings.
fn scene_renderer(
    ctx: &velvet_gpu::GpuContext,
    g: &SceneGeometry,
    m: &[ResolvedMaterial],
    scene: &Scene,
    opts: RendererOptions,
) -> Renderer {
    Renderer::new(ctx, g, m, scene.camera, &scene.lights, scene.ambient, scene.render, opts)
        .unwrap()
}

/// The largest absolute difference of two images' channels.
fn max_diff(a: &[[f32; 3]], b: &[[f32; 3]]) -> f32 {
    a.iter().flatten().zip(b.iter().flatten()).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

/// Slot `name` bound to `model` at a 4 mm tile, residual on.
fn spmm_slot(name: &str, model: &velvet_spmm::model::Spmm) -> ResolvedMaterial {
    ResolvedMaterial {
        name: name.into(),
        data: MaterialData::Spmm {
            model: Arc::new(model.clone()),
            tile_mm: 4.0,
            rotation_deg: 0.0,
            residual: true,
        },
        mirror: Vec3::ZERO,
        file: None,
    }
}

/// The plane scene with a Lambertian material, one light and no ambient light.
fn lambert_plane(albedo: f32, size: u32) -> Scene {
    let mut s = BuiltinScene::Plane { tilt_deg: 20.0 }.scene(settings(size, 1)).unwrap();
    s.set_material("spmm0", Material::lambert(Vec3::splat(albedo)));
    s.lights = vec![PointLight {
        position: Vec3::new(0.05, 0.12, -0.03),
        color: Vec3::new(1.0, 0.5, 0.25),
        intensity: 0.3,
    }];
    s.ambient = AmbientLight { color: Vec3::ZERO, ao_distance: 0.1 };
    s
}

#[test]
fn lambertian_plane_under_a_point_light_matches_the_closed_form() {
    let Some(ctx) = context(&ContextOptions::default()) else { return };
    let (albedo, size) = (0.6, 48);
    let scene = lambert_plane(albedo, size);
    let (mut r, g) = renderer(&ctx, &scene, false);
    r.render(1, false).unwrap();
    let img = r.read_linear().unwrap();
    let f = scene.camera.frame(1.0);
    let light = scene.lights[0];
    let mut checked = 0;
    for y in 0..size {
        for x in 0..size {
            let ray = f.pixel_ray(x as f32 + 0.5, y as f32 + 0.5, size, size);
            let hit = g.closest_hit(&ray).expect("every pixel sees the plane");
            let p = ray.at(hit.t);
            let to = light.position - p;
            let d2 = to.length_squared();
            let cos = to.normalize().y;
            // L = I cos(theta) / d^2 * albedo / pi.
            let want = light.radiant_intensity() * (cos / d2 * albedo / std::f32::consts::PI);
            let got = Vec3::from_array(img[(y * size + x) as usize]);
            let err = ((got - want).abs() / want.max(Vec3::splat(1e-6))).max_element();
            assert!(err < 1e-3, "pixel ({x}, {y}): {got} vs {want}");
            checked += 1;
        }
    }
    assert_eq!(checked, size * size);
}

#[test]
fn ambient_occlusion_of_an_open_plane_is_one() {
    let Some(ctx) = context(&ContextOptions::default()) else { return };
    let mut scene = lambert_plane(1.0, 32);
    scene.lights.clear();
    scene.ambient = AmbientLight { color: Vec3::ONE, ao_distance: 10.0 };
    let (mut r, _) = renderer(&ctx, &scene, true);
    r.render(16, false).unwrap();
    for (i, p) in r.read_linear().unwrap().iter().enumerate() {
        for c in p {
            assert!((c - 1.0).abs() < 1e-5, "pixel {i}: {p:?}");
        }
    }
}

/// The AO direction's residual from one light-side corner picked at random (`AoTaps::Three`)
/// converges to the image of all 9 taps: the same AO directions in both (same seed), so each
/// frame's difference is the pick's alone, which averages out over frames and over the image
/// (the random model's residual differs wildly between corners: a noisy case).
#[test]
fn ao_from_one_picked_corner_converges_to_all_nine_taps() {
    use velvet_gpu::AoTaps;
    let Some(ctx) = context(&ContextOptions::default()) else { return };
    let mut scene = BuiltinScene::Plane { tilt_deg: 25.0 }.scene(settings(48, 1)).unwrap();
    scene.lights.clear();
    scene.ambient = AmbientLight { color: Vec3::ONE, ao_distance: 10.0 };
    let g = SceneGeometry::build(&scene).unwrap();
    let m = vec![spmm_slot("spmm0", &common::random_q8_scalar(21, 8, 18, 4))];
    let images = |ao_taps: AoTaps| {
        let opts = RendererOptions { jitter: false, ao_taps, ..Default::default() };
        let mut r = scene_renderer(&ctx, &g, &m, &scene, opts);
        r.render(2, false).unwrap();
        let early = r.read_linear().unwrap();
        r.render(254, false).unwrap();
        (early, r.read_linear().unwrap())
    };
    let (all2, all) = images(AoTaps::Nine);
    let (one2, one) = images(AoTaps::Three);
    let mean =
        |v: &[[f32; 3]]| v.iter().flatten().map(|&x| x as f64).sum::<f64>() / (3 * v.len()) as f64;
    let rms = |a: &[[f32; 3]], b: &[[f32; 3]]| {
        let s: f64 =
            a.iter().flatten().zip(b.iter().flatten()).map(|(x, y)| ((x - y) as f64).powi(2)).sum();
        (s / (3 * a.len()) as f64).sqrt()
    };
    let level = mean(&all);
    let (early, late) = (rms(&one2, &all2), rms(&one, &all));
    // The standard error of the image mean of the differences (pixels taken as independent).
    let se = late / ((3 * all.len()) as f64).sqrt();
    let bias = (mean(&one) - level).abs();
    eprintln!(
        "AO level {level:.4}: per-pixel RMS difference {early:.2e} after 2 frames, \
        {late:.2e} after 256; image means differ by {bias:.2e} (standard error {se:.2e})"
    );
    assert!(level > 0.05, "the plane reflects its ambient light ({level})");
    assert!(early > 1e-3 * level, "the picks change the frames ({early:e})");
    // Independent frames would give 1 / 11 of it.
    assert!(late < 0.15 * early, "the difference does not average out: {early:e} -> {late:e}");
    assert!(
        bias < 4.0 * se,
        "the image means differ by {bias:e}, {:.1} standard errors",
        bias / se
    );
}

/// The AO corner pick is compiled into the frame kernel only where it is used (`AoTaps::Three`
/// with AO on, `AO_PICK`): without AO both options run the same kernel and render the same
/// image, and turning AO on and off again reuses the two pipelines.
#[test]
fn the_ao_pick_is_compiled_in_only_with_ao() {
    use velvet_gpu::AoTaps;
    let Some(ctx) = context(&ContextOptions::default()) else { return };
    let scene = BuiltinScene::Plane { tilt_deg: 25.0 }.scene(settings(24, 1)).unwrap();
    let g = SceneGeometry::build(&scene).unwrap();
    let m = vec![spmm_slot("spmm0", &common::random_q8_scalar(21, 8, 18, 4))];
    let ao = |on: bool| RenderSettings { ambient_occlusion: on, ..scene.render };
    let mut direct = Vec::new();
    for taps in [AoTaps::Three, AoTaps::Nine] {
        let opts = RendererOptions { jitter: false, ao_taps: taps, ..Default::default() };
        let mut r = scene_renderer(&ctx, &g, &m, &scene, opts);
        let picks = taps == AoTaps::Three;
        assert_eq!(r.specialization().ao_pick, Some(picks), "{taps:?} with AO");
        r.set_settings(ao(false)).unwrap();
        assert_eq!(r.specialization().ao_pick, Some(false), "{taps:?} without AO");
        r.render(2, false).unwrap();
        direct.push(r.read_linear().unwrap());
        r.set_settings(ao(true)).unwrap();
        assert_eq!(r.specialization().ao_pick, Some(picks), "{taps:?} with AO again");
        r.set_settings(ao(false)).unwrap();
        let compiled = if picks { 2 } else { 1 };
        assert_eq!(r.frame_pipelines_compiled(), compiled, "{taps:?}: pipelines compiled");
    }
    let level = direct[0].iter().flatten().fold(0.0f32, |a, &x| a.max(x));
    assert!(level > 0.0, "the plane is lit");
    assert_eq!(max_diff(&direct[0], &direct[1]), 0.0, "without AO the options render alike");
}

/// The frame kernel's tile changes which invocation shades a pixel, never what it computes:
/// every tile renders the default tile's image bit for bit, on an image whose sides are no
/// multiple of any tile's; a tile of a bad shape or of too many invocations is refused.
#[test]
fn every_frame_tile_renders_the_same_image() {
    use velvet_gpu::FrameTile;
    let Some(ctx) = context(&ContextOptions::default()) else { return };
    let mut scene = BuiltinScene::Plane { tilt_deg: 25.0 }.scene(settings(24, 2)).unwrap();
    scene.render.width = 37;
    scene.render.height = 23;
    scene.render.specular_depth = 1;
    let g = SceneGeometry::build(&scene).unwrap();
    let m = vec![spmm_slot("spmm0", &common::random_q8_scalar(22, 8, 18, 4))];
    let render = |tile: FrameTile| {
        let opts = RendererOptions { tile, ..Default::default() };
        let mut r = scene_renderer(&ctx, &g, &m, &scene, opts);
        r.render(2, false).unwrap();
        r.read_linear().unwrap()
    };
    let reference = render(FrameTile::DEFAULT);
    assert_eq!(reference.len(), 37 * 23);
    assert!(reference.iter().flatten().all(|x| x.is_finite()), "finite");
    let lit = reference.iter().filter(|p| p.iter().any(|&x| x > 0.0)).count();
    assert!(lit > reference.len() / 2, "{lit} of {} pixels lit", reference.len());
    for (w, h) in [(8, 8), (32, 4)] {
        let img = render(FrameTile::new(w, h).unwrap());
        assert_eq!(max_diff(&reference, &img), 0.0, "tile {w}x{h}");
    }
    for (tile, needle) in [
        (FrameTile { width: 12, height: 8 }, "multiple of 8"),
        (FrameTile { width: 64, height: 64 }, "at most"),
    ] {
        let opts = RendererOptions { tile, ..Default::default() };
        let e = Renderer::new(
            &ctx,
            &g,
            &m,
            scene.camera,
            &scene.lights,
            scene.ambient,
            scene.render,
            opts,
        )
        .err()
        .unwrap_or_else(|| panic!("tile {tile:?} accepted"))
        .to_string();
        assert!(e.contains("frame tile") && e.contains(needle), "{tile:?}: {e}");
    }
}

#[test]
fn ambient_occlusion_in_a_corner_converges_to_a_quarter() {
    let Some(ctx) = context(&ContextOptions::default()) else { return };
    // A floor (y = 0) and two tall walls (x = 0 and z = 0) meeting at the origin, 10 m each.
    let l = 10.0;
    let quads = [
        [Vec3::ZERO, Vec3::new(0.0, 0.0, l), Vec3::new(l, 0.0, l), Vec3::new(l, 0.0, 0.0)],
        [Vec3::ZERO, Vec3::new(0.0, l, 0.0), Vec3::new(0.0, l, l), Vec3::new(0.0, 0.0, l)],
        [Vec3::ZERO, Vec3::new(l, 0.0, 0.0), Vec3::new(l, l, 0.0), Vec3::new(0.0, l, 0.0)],
    ];
    let mut scene = lambert_plane(1.0, 40);
    scene.meshes = quads
        .iter()
        .map(|q| MeshInstance {
            material: Some("spmm0".into()),
            ..MeshInstance::new(MeshSource::Inline(Arc::new(
                Mesh::from_data(quad_from_corners(*q), std::path::Path::new("<quad>")).unwrap(),
            )))
        })
        .collect();
    scene.camera =
        Camera::look_at(Vec3::new(0.04, 0.3, 0.04), Vec3::new(0.04, 0.0, 0.04), Vec3::NEG_Z, 12.0);
    scene.lights.clear();
    scene.ambient = AmbientLight { color: Vec3::ONE, ao_distance: 100.0 };
    let (mut r, g) = renderer(&ctx, &scene, false);
    r.render(256, false).unwrap();
    let img = r.read_linear().unwrap();
    let f = scene.camera.frame(1.0);
    let (mut sum, mut n) = (0.0f64, 0);
    for y in 0..40 {
        for x in 0..40 {
            let ray = f.pixel_ray(x as f32 + 0.5, y as f32 + 0.5, 40, 40);
            let Some(hit) = g.closest_hit(&ray) else { continue };
            let p = ray.at(hit.t);
            // Floor points between 3 mm and 8 cm from both walls: for walls of height H the
            // cosine-weighted unoccluded fraction is 1/4 + O(distance / H).
            if p.y.abs() > 1e-4 || p.x < 0.003 || p.z < 0.003 || p.x > 0.08 || p.z > 0.08 {
                continue;
            }
            let v = img[y * 40 + x][0] as f64;
            assert!((v - 0.25).abs() < 0.06, "pixel ({x}, {y}) at {p}: AO {v}");
            sum += v;
            n += 1;
        }
    }
    assert!(n > 200, "{n} corner pixels");
    let mean = sum / n as f64;
    assert!((mean - 0.25).abs() < 0.01, "mean AO {mean} over {n} pixels");
}

fn golden_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/golden")
}

/// Renders `name` at 64 x 64 with its Lambertian placeholders and compares with the committed
/// golden image (`VELVET_UPDATE_GOLDEN=1` rewrites it).
fn check_golden(name: &str) {
    let Some(ctx) = context(&ContextOptions::default()) else { return };
    let which: BuiltinScene = name.parse().unwrap();
    let mut s = settings(64, 8);
    s.specular_depth = 2;
    let mut scene = which.scene(s).unwrap();
    if which == BuiltinScene::Cornell {
        // Glazed floor: exercises the specular rays.
        scene.materials.get_mut("floortile").unwrap().mirror = Vec3::splat(0.3);
    }
    let (mut r, _) = renderer(&ctx, &scene, true);
    r.render(8, false).unwrap();
    let rgba = r.read_rgba8().unwrap();
    let path = golden_dir().join(format!("{}.png", name.replace(':', "-")));
    if std::env::var_os("VELVET_UPDATE_GOLDEN").is_some() {
        std::fs::create_dir_all(golden_dir()).unwrap();
        image::RgbaImage::from_raw(64, 64, rgba.clone()).unwrap().save(&path).unwrap();
    }
    let golden = image::open(&path)
        .unwrap_or_else(|e| panic!("{}: {e} (VELVET_UPDATE_GOLDEN=1 writes it)", path.display()))
        .to_rgba8();
    let to_rgb = |b: &[u8]| -> Vec<[f32; 3]> {
        b.chunks(4)
            .map(|p| [p[0] as f32 / 255.0, p[1] as f32 / 255.0, p[2] as f32 / 255.0])
            .collect()
    };
    let (a, b) = (to_rgb(&rgba), to_rgb(golden.as_raw()));
    let p = psnr(&a, &b, 1.0);
    assert!(p >= 40.0, "{name}: PSNR {p:.1} dB against {}", path.display());
    let flip =
        velvet_spmm::quality::flip::flip(&b, &a, 64, 64, velvet_spmm::quality::flip::DEFAULT_PPD)
            .unwrap()
            .mean;
    assert!(flip <= 0.02, "{name}: mean FLIP {flip:.4} against {}", path.display());
}

#[test]
fn golden_cornell() {
    check_golden("cornell");
}

#[test]
fn golden_plane() {
    check_golden("plane");
}

#[test]
fn golden_spheres() {
    check_golden("spheres:4");
}

#[test]
fn golden_drape() {
    check_golden("drape");
}

#[test]
fn spmm_renders_close_to_its_raw_btf() {
    use velvet_btf::generate::{GenerateOptions, MaterialKind, generate};
    let Some(ctx) = context(&ContextOptions::default()) else { return };
    let kind = MaterialKind::Wool;
    let opts = GenerateOptions { size: 16, ..GenerateOptions::for_material(kind) };
    let btf = generate(kind, &opts, &|_, _| {}).unwrap();
    let spmm =
        velvet_spmm::fit::fit(&btf, &Default::default(), &velvet_spmm::fit::NoProgress).unwrap();
    let mut scene = BuiltinScene::Plane { tilt_deg: 30.0 }.scene(settings(48, 4)).unwrap();
    scene.ambient = AmbientLight { color: Vec3::splat(0.05), ao_distance: 0.05 };
    let g = SceneGeometry::build(&scene).unwrap();
    let mat = |data: MaterialData| {
        vec![ResolvedMaterial { name: "spmm0".into(), data, mirror: Vec3::ZERO, file: None }]
    };
    let tile_mm = 4.0;
    let raw = mat(MaterialData::Btf { btf: Arc::new(btf), tile_mm, rotation_deg: 0.0 });
    let fitted = mat(MaterialData::Spmm {
        model: Arc::new(spmm),
        tile_mm,
        rotation_deg: 0.0,
        residual: true,
    });
    let render = |m: &[ResolvedMaterial]| {
        let mut r = scene_renderer(
            &ctx,
            &g,
            m,
            &scene,
            RendererOptions {
                jitter: true,
                seed: 3,
                tone_map: ToneMap::PbrNeutral,
                ..Default::default()
            },
        );
        r.render(4, false).unwrap();
        r.read_linear().unwrap()
    };
    let (a, b) = (render(&raw), render(&fitted));
    let peak = a.iter().flatten().fold(0.0f32, |m, &v| m.max(v));
    assert!(peak > 0.01, "the raw BTF render is lit (peak {peak})");
    let p = psnr(&a, &b, peak);
    eprintln!("SPMM vs raw BTF render: PSNR {p:.1} dB (peak {peak:.3})");
    assert!(p >= 30.0, "SPMM render PSNR {p:.1} dB against the raw BTF");
}

#[test]
fn the_8bit_basis_renders_as_its_dequantised_model() {
    use velvet_gpu::GpuBasis;
    use velvet_gpu::basis::{Curve, dequantised};
    use velvet_spmm::model::BasisPrecision;
    let Some(ctx) = context(&ContextOptions::default()) else { return };
    let s = velvet_btf::Sampling::ubo2003();
    let model = common::random_spmm(9, 8, s.clone(), s, 5, 3, BasisPrecision::F16);
    let mut scene = BuiltinScene::Plane { tilt_deg: 30.0 }.scene(settings(32, 1)).unwrap();
    scene.ambient = AmbientLight { color: Vec3::splat(0.05), ao_distance: 0.05 };
    let g = SceneGeometry::build(&scene).unwrap();
    let render = |model: &velvet_spmm::model::Spmm, basis: GpuBasis| {
        let m = vec![spmm_slot("spmm0", model)];
        let opts = RendererOptions { seed: 3, basis, ..Default::default() };
        let mut r = scene_renderer(&ctx, &g, &m, &scene, opts);
        r.render(1, false).unwrap();
        r.read_linear().unwrap()
    };
    let stored = render(&model, GpuBasis::Stored);
    for (basis, curve) in [(GpuBasis::Snorm8, Curve::Linear), (GpuBasis::Snorm8Sq, Curve::Square)] {
        let u8_image = render(&model, basis);
        let reference = render(&dequantised(&model, curve).unwrap(), GpuBasis::Stored);
        let peak = reference.iter().flatten().fold(0.0f32, |m, &v| m.max(v.abs()));
        assert!(peak > 0.01, "the plane is lit (peak {peak})");
        let (d_ref, d_stored) = (max_diff(&u8_image, &reference), max_diff(&u8_image, &stored));
        eprintln!(
            "8-bit basis ({curve:?}) render: {d_ref:e} from the dequantised model, {d_stored:e} \
             from f16"
        );
        assert!(d_ref <= 1e-4 * peak, "{curve:?}: {d_ref:e} from its reference (peak {peak})");
        assert!(d_stored > d_ref, "{curve:?}: no closer to its reference than to f16");
    }
}

/// The RGB-layout model with 3 K components equal to the scalar-layout `model`: component
/// `3 k + ch` is the scalar component `k` in channel `ch` (zeros in the others), with the same
/// coefficients in the same order.
fn scalar_as_rgb(model: &velvet_spmm::model::Spmm) -> velvet_spmm::model::Spmm {
    use velvet_spmm::model::ResidualLayout;
    let k = model.components();
    let mut parts = model.clone().into_parts();
    for (c, cluster) in parts.clusters.iter_mut().enumerate() {
        let pairs = model.component_len();
        let mut rgb = vec![0f32; 3 * k * 3 * pairs];
        for kk in 0..k {
            let u = model.cluster_component(c, kk);
            for ch in 0..3 {
                let v = &mut rgb[(3 * kk + ch) * 3 * pairs..(3 * kk + ch + 1) * 3 * pairs];
                for (p, &x) in u.iter().enumerate() {
                    v[3 * p + ch] = x;
                }
            }
        }
        cluster.components = rgb;
    }
    parts.components = 3 * k;
    parts.residual_layout = ResidualLayout::Rgb;
    velvet_spmm::model::Spmm::from_parts(parts).unwrap()
}

#[test]
fn scalar_components_render_as_their_rgb_equivalent_beside_rgb_materials() {
    // A scalar model (q8 coefficients, so that the RGB model holds the same values) and the
    // RGB model that equals it, both packed with the 8-bit square-curve basis: a scalar vector
    // and its RGB copy quantise to the same codes and scales, so the renders agree to
    // rounding, whether the scene's other material is scalar or RGB (one pipeline with both
    // residual paths, or the RGB path alone).
    use velvet_gpu::GpuBasis;
    use velvet_spmm::model::BasisPrecision;
    let Some(ctx) = context(&ContextOptions::default()) else { return };
    let s = velvet_btf::Sampling::ubo2003();
    let scalar = common::random_q8_scalar(9, 8, 4, 3);
    let rgb = scalar_as_rgb(&scalar);
    let other = common::random_spmm(10, 8, s.clone(), s, 3, 2, BasisPrecision::Snorm8Sq);
    let mut scene = BuiltinScene::Spheres { count: 2 }.scene(settings(48, 1)).unwrap();
    scene.ambient = AmbientLight { color: Vec3::splat(0.05), ao_distance: 0.05 };
    let g = SceneGeometry::build(&scene).unwrap();
    let render = |a: &velvet_spmm::model::Spmm, b: &velvet_spmm::model::Spmm| {
        let opts = RendererOptions { seed: 3, basis: GpuBasis::Stored, ..Default::default() };
        let m = [spmm_slot("spmm0", a), spmm_slot("spmm1", b)];
        let mut r = scene_renderer(&ctx, &g, &m, &scene, opts);
        r.render(1, false).unwrap();
        r.read_linear().unwrap()
    };
    let reference = render(&other, &rgb);
    let peak = reference.iter().flatten().fold(0.0f32, |m, &v| m.max(v.abs()));
    assert!(peak > 0.01, "the spheres are lit (peak {peak})");
    let mixed = render(&other, &scalar);
    let d = max_diff(&mixed, &reference);
    eprintln!("scalar beside RGB: {d:e} from the RGB equivalent (peak {peak})");
    assert!(d <= 1e-4 * peak, "scalar beside RGB: {d:e} (peak {peak})");
    let both = render(&scalar, &scalar);
    let both_ref = render(&rgb, &rgb);
    let d = max_diff(&both, &both_ref);
    assert!(d <= 1e-4 * peak, "scalar alone: {d:e} (peak {peak})");
    // The two layouts are not confused: the scalar model is not the other material.
    assert!(max_diff(&render(&other, &other), &reference) > 1e-3 * peak);
}

/// The pipeline is compiled for the most scalar components of the bound materials
/// (`SCALAR_COMPONENTS`): a 5-component material beside an 18-component one renders as it does
/// beside a Lambertian sphere, which compiles the pipeline for 5. Direct light only, so that
/// each pixel depends on its own sphere's material: the pair of SPMMs is the sum of each beside
/// the Lambertian sphere, less the two Lambertian spheres.
#[test]
fn scalar_materials_of_different_component_counts_render_as_each_alone() {
    use velvet_gpu::GpuBasis;
    let Some(ctx) = context(&ContextOptions::default()) else { return };
    let (a5, b18) = (common::random_q8_scalar(21, 8, 5, 3), common::random_q8_scalar(22, 8, 18, 3));
    let mut scene = BuiltinScene::Spheres { count: 2 }.scene(settings(48, 1)).unwrap();
    scene.render.ambient_occlusion = false;
    scene.ambient = AmbientLight { color: Vec3::ZERO, ao_distance: 0.05 };
    let g = SceneGeometry::build(&scene).unwrap();
    let lambert = |name: &str| ResolvedMaterial {
        name: name.into(),
        data: MaterialData::Lambert { albedo: Vec3::splat(0.4) },
        mirror: Vec3::ZERO,
        file: None,
    };
    let render = |m: &[ResolvedMaterial]| {
        let opts = RendererOptions { seed: 5, basis: GpuBasis::Stored, ..Default::default() };
        let mut r = scene_renderer(&ctx, &g, m, &scene, opts);
        let k = r.specialization().scalar_components;
        r.render(1, false).unwrap();
        (k, r.read_linear().unwrap())
    };
    let (k_both, both) = render(&[spmm_slot("spmm0", &a5), spmm_slot("spmm1", &b18)]);
    let (k_a, a) = render(&[spmm_slot("spmm0", &a5), lambert("spmm1")]);
    let (k_b, b) = render(&[lambert("spmm0"), spmm_slot("spmm1", &b18)]);
    let (_, l) = render(&[lambert("spmm0"), lambert("spmm1")]);
    assert_eq!((k_both, k_a, k_b), (18, 5, 18), "compiled for the most components bound");
    let sum: Vec<[f32; 3]> =
        (0..both.len()).map(|i| std::array::from_fn(|c| a[i][c] + b[i][c] - l[i][c])).collect();
    let peak = both.iter().flatten().fold(0.0f32, |m, &v| m.max(v.abs()));
    assert!(peak > 0.01, "the spheres are lit (peak {peak})");
    let d = max_diff(&both, &sum);
    eprintln!("5 and 18 scalar components together: {d:e} from each alone (peak {peak})");
    assert!(d <= 1e-4 * peak, "5 and 18 components together: {d:e} (peak {peak})");
    // Both SPMMs show: neither sphere is the Lambertian one.
    assert!(max_diff(&both, &a) > 1e-3 * peak && max_diff(&both, &b) > 1e-3 * peak);
}

#[test]
fn slots_bound_to_one_spmm_share_its_data_and_are_edited_apart() {
    use velvet_spmm::model::BasisPrecision;
    let Some(ctx) = context(&ContextOptions::default()) else { return };
    let s = velvet_btf::Sampling::ubo2003();
    let model = Arc::new(common::random_spmm(8, 8, s.clone(), s, 3, 2, BasisPrecision::F16));
    let mut scene = BuiltinScene::Spheres { count: 2 }.scene(settings(32, 1)).unwrap();
    scene.ambient = AmbientLight { color: Vec3::splat(0.05), ao_distance: 0.05 };
    let g = SceneGeometry::build(&scene).unwrap();
    let slot = |name: &str, model: &Arc<velvet_spmm::model::Spmm>, tile_mm: f32| ResolvedMaterial {
        name: name.into(),
        data: MaterialData::Spmm {
            model: model.clone(),
            tile_mm,
            rotation_deg: 0.0,
            residual: true,
        },
        mirror: Vec3::ZERO,
        file: None,
    };
    let new = |m: &[ResolvedMaterial]| {
        let opts = RendererOptions { seed: 3, ..Default::default() };
        let mut r = scene_renderer(&ctx, &g, m, &scene, opts);
        r.render(1, false).unwrap();
        let image = r.read_linear().unwrap();
        (r, image)
    };
    let copy = Arc::new((*model).clone());
    let (mut shared, shared_image) = new(&[slot("spmm0", &model, 4.0), slot("spmm1", &model, 6.0)]);
    let (apart, apart_image) = new(&[slot("spmm0", &model, 4.0), slot("spmm1", &copy, 6.0)]);
    let one_copy = model.payload_bytes();
    assert!(
        apart.material_bytes() >= shared.material_bytes() + one_copy / 2,
        "two slots of one SPMM take {} bytes, of two copies {}",
        shared.material_bytes(),
        apart.material_bytes()
    );
    let d = max_diff(&shared_image, &apart_image);
    assert_eq!(d, 0.0, "shared data renders as two copies do (max difference {d:e})");
    // An edit of one slot of the shared data: the other slot keeps the original.
    let mut edited = (*model).clone();
    edited.scale_weights(|_| [0.25, 0.5, 2.0]);
    shared.update_spmm(0, &edited, true).unwrap();
    shared.render(1, false).unwrap();
    let edited_image = shared.read_linear().unwrap();
    let edited = Arc::new(edited);
    let (_, want) = new(&[slot("spmm0", &edited, 4.0), slot("spmm1", &model, 6.0)]);
    assert!(max_diff(&edited_image, &shared_image) > 1e-3, "the edit shows");
    let d = max_diff(&edited_image, &want);
    assert_eq!(d, 0.0, "the edit changed slot 0 only (max difference {d:e})");
}

/// Lights are shaded two at a time (an SPMM reads what depends on the texel and the view once
/// for both): five lights (two pairs and one alone), two close lights (a pair), and 37 lights
/// (two visibility masks) render as the sum of each light alone, for RGB and for scalar
/// residual components; with AO, as the lights alone plus AO alone. Both with lights of
/// different colours and with lights (and an ambient light) of one colour, whose scalar
/// residual is summed over a hit's directions before the texel's colours weight it
/// (`FOLD_LIGHTS`).
#[test]
fn lights_add_up() {
    use velvet_spmm::model::BasisPrecision;
    let Some(ctx) = context(&ContextOptions::default()) else { return };
    let s = velvet_btf::Sampling::ubo2003();
    let rgb = common::random_spmm(8, 8, s.clone(), s, 3, 3, BasisPrecision::F16);
    let scalar = common::random_q8_scalar(9, 8, 18, 6);
    for (name, model) in [("rgb", rgb), ("scalar", scalar)] {
        lights_add_up_for(&ctx, name, Arc::new(model));
    }
}

fn lights_add_up_for(
    ctx: &velvet_gpu::GpuContext,
    name: &str,
    model: Arc<velvet_spmm::model::Spmm>,
) {
    let mut scene = BuiltinScene::Plane { tilt_deg: 25.0 }.scene(settings(40, 1)).unwrap();
    scene.ambient = AmbientLight { color: Vec3::ZERO, ao_distance: 0.05 };
    let g = SceneGeometry::build(&scene).unwrap();
    let m = vec![ResolvedMaterial {
        name: "spmm0".into(),
        data: MaterialData::Spmm { model, tile_mm: 5.0, rotation_deg: 0.0, residual: true },
        mirror: Vec3::ZERO,
        file: None,
    }];
    let light = |x: f32, z: f32, color: Vec3| PointLight {
        position: Vec3::new(x, 0.15, z),
        color,
        intensity: 0.2,
    };
    // Two lights a millimetre apart (the same light-side triangle nearly everywhere), then one
    // far away, then one next to the first again, then one low over the plane's far side
    // (below the horizon of part of it).
    let lights = [
        light(0.02, 0.01, Vec3::new(1.0, 0.5, 0.25)),
        light(0.021, 0.01, Vec3::new(0.25, 1.0, 0.5)),
        light(-0.1, -0.08, Vec3::new(0.5, 0.25, 1.0)),
        light(0.02, 0.011, Vec3::ONE),
        PointLight {
            position: Vec3::new(0.3, 0.02, 0.0),
            color: Vec3::new(1.0, 0.8, 0.6),
            intensity: 0.1,
        },
    ];
    let mut r = scene_renderer(
        ctx,
        &g,
        &m,
        &scene,
        RendererOptions { jitter: false, ..Default::default() },
    );
    let (all, sum, _) = each_light_alone(&mut r, &lights);
    let peak = sum.iter().flatten().fold(0.0f32, |m, &v| m.max(v.abs()));
    assert!(peak > 0.01, "{name}: the plane is lit (peak {peak})");
    assert_sum(name, &all, &sum);
    // Two lights close together are shaded as a pair too; two far apart one at a time.
    for (lights, pair) in [(&lights[..2], true), (&lights[1..3], false)] {
        r.set_lights(lights);
        assert_eq!(r.pair(), pair, "{name}: lights {lights:?} in pairs");
        let (all, sum, _) = each_light_alone(&mut r, lights);
        assert_sum(&format!("{name}, two lights (pair {pair})"), &all, &sum);
    }
    // More lights than one visibility mask holds (32 a chunk): 37 on a spiral, the second
    // chunk's count odd.
    let many: Vec<PointLight> = (0..37)
        .map(|i| {
            let (a, rr) = (i as f32 * 2.4, 0.01 + 0.005 * i as f32);
            let color = Vec3::new(1.0, 0.3 + 0.02 * i as f32, 1.0 - 0.02 * i as f32);
            PointLight { intensity: 0.02, ..light(rr * a.cos(), rr * a.sin(), color) }
        })
        .collect();
    r.set_lights(&many);
    assert!(r.pair(), "{name}: 37 lights in pairs");
    assert_eq!(r.specialization().fold_lights, Some(false), "{name}: colours differ");
    let (all, sum, _) = each_light_alone(&mut r, &many);
    assert_sum(&format!("{name}, 37 lights"), &all, &sum);
    // The AO direction is shaded after the lights that reach a hit, the second of a pair where
    // their count is odd, else alone (five and four lights; the fifth is below part of the
    // plane's horizon): lights with AO render as the lights without it plus AO without lights.
    for count in [5, 4] {
        let (both, sum) = with_and_without_ao(&mut r, &lights[..count], 0.05, Vec3::splat(0.3));
        assert_sum(&format!("{name}, {count} lights and AO"), &both, &sum);
    }
    // The same lights in one colour, at different intensities; the AO's ambient light in it too.
    let tint = Vec3::new(1.0, 0.7, 0.4);
    let one_colour = |ls: &[PointLight]| -> Vec<PointLight> {
        let scale = |i: usize| 0.5 + 0.3 * (i % 4) as f32;
        ls.iter().enumerate().map(|(i, l)| PointLight { color: tint * scale(i), ..*l }).collect()
    };
    r.set_ambient(AmbientLight { color: Vec3::ZERO, ao_distance: 0.05 });
    for (ls, label) in [(one_colour(&lights), "5"), (one_colour(&many), "37")] {
        r.set_lights(&ls);
        assert_eq!(r.specialization().fold_lights, Some(true), "{name}: one colour");
        let (all, sum, _) = each_light_alone(&mut r, &ls);
        assert_sum(&format!("{name}, {label} lights of one colour"), &all, &sum);
    }
    for count in [5, 4] {
        let ls = one_colour(&lights[..count]);
        let (both, sum) = with_and_without_ao(&mut r, &ls, 0.05, 0.3 * tint);
        assert_sum(&format!("{name}, {count} lights of one colour and AO"), &both, &sum);
    }
}

/// One frame of `r` with `lights` and AO (ambient radiance `ambient`, `ao_distance`), and the
/// sum of one frame with the lights alone and one with AO alone (asserted to light something).
fn with_and_without_ao(
    r: &mut Renderer,
    lights: &[PointLight],
    ao_distance: f32,
    ambient: Vec3,
) -> (Vec<[f32; 3]>, Vec<[f32; 3]>) {
    let mut render = |lights: &[PointLight], color: Vec3| {
        r.set_lights(lights);
        r.set_ambient(AmbientLight { color, ao_distance });
        r.render(1, false).unwrap();
        r.read_linear().unwrap()
    };
    let both = render(lights, ambient);
    let lit = render(lights, Vec3::ZERO);
    let ao = render(&[], ambient);
    assert!(ao.iter().flatten().any(|&v| v > 0.01), "AO alone lights something");
    let sum = lit.iter().zip(&ao).map(|(a, b)| [a[0] + b[0], a[1] + b[1], a[2] + b[2]]).collect();
    (both, sum)
}

/// One frame of `r` with all of `lights`, the sum of its frames with each light alone, and the
/// number of pixels each light alone leaves black, summed over the lights.
fn each_light_alone(
    r: &mut Renderer,
    lights: &[PointLight],
) -> (Vec<[f32; 3]>, Vec<[f32; 3]>, usize) {
    let mut render = |lights: &[PointLight]| {
        r.set_lights(lights);
        r.render(1, false).unwrap();
        r.read_linear().unwrap()
    };
    let all = render(lights);
    let mut sum = vec![[0.0f32; 3]; all.len()];
    let mut dark = 0;
    for l in lights {
        let one = render(std::slice::from_ref(l));
        dark += one.iter().filter(|v| v.iter().all(|&c| c == 0.0)).count();
        for (s, v) in sum.iter_mut().zip(one) {
            for c in 0..3 {
                s[c] += v[c];
            }
        }
    }
    (all, sum, dark)
}

/// `all` is `sum` within 1e-5 of its peak.
fn assert_sum(name: &str, all: &[[f32; 3]], sum: &[[f32; 3]]) {
    let peak = sum.iter().flatten().fold(0.0f32, |m, &v| m.max(v.abs()));
    let d = max_diff(all, sum);
    eprintln!(
        "{name}: the lights against the sum of each alone: max difference {d:e} (peak {peak})"
    );
    assert!(d <= 1e-5 * peak, "{name}: {d:e} from the sum of single-light renders (peak {peak})");
}

/// Going back to lights the renderer had before takes the frame pipeline it compiled for them,
/// and renders what it rendered then.
#[test]
fn earlier_lights_reuse_their_frame_pipeline() {
    let Some(ctx) = context(&ContextOptions::default()) else { return };
    let scene = BuiltinScene::Cornell.scene(settings(24, 1)).unwrap();
    let (mut r, _) = renderer(&ctx, &scene, false);
    let two = scene.lights.clone();
    let five: Vec<PointLight> = (0..5)
        .map(|i| PointLight { position: two[0].position + 0.02 * i as f32 * Vec3::X, ..two[0] })
        .collect();
    let image = |r: &mut Renderer, lights: &[PointLight]| {
        r.set_lights(lights);
        r.render(1, false).unwrap();
        r.read_linear().unwrap()
    };
    let first = image(&mut r, &two);
    let pair_before = r.pair();
    let many = image(&mut r, &five);
    assert!(r.pair() && !pair_before, "five lights in pairs, the scene's two far apart");
    assert_eq!(r.frame_pipelines_compiled(), 2);
    assert_eq!(max_diff(&image(&mut r, &two), &first), 0.0, "the two lights again");
    assert_eq!(max_diff(&image(&mut r, &five), &many), 0.0, "the five lights again");
    assert_eq!(r.frame_pipelines_compiled(), 2, "no pipeline compiled again");
}

/// Two point lights trace their shadow rays in one traversal (`occluded_pair`): in the Cornell
/// box (Lambertian placeholders; its blocks cast shadows on the floor and walls) five lights,
/// two pairs and one alone (a pair a centimetre apart, a pair across the box), and 35 lights
/// (two visibility masks) render as the sum of each light alone; with AO, as the lights alone
/// plus AO alone.
#[test]
fn shadowed_lights_add_up() {
    let Some(ctx) = context(&ContextOptions::default()) else { return };
    let mut scene = BuiltinScene::Cornell.scene(settings(48, 1)).unwrap();
    scene.ambient = AmbientLight { color: Vec3::ZERO, ao_distance: 0.05 };
    let (lo, hi) = SceneGeometry::build(&scene).unwrap().bounds;
    let at = |x: f32, y: f32, z: f32, color: Vec3| PointLight {
        position: lo + (hi - lo) * Vec3::new(x, y, z),
        color,
        intensity: 0.5,
    };
    let lights = [
        at(0.5, 0.9, 0.5, Vec3::new(1.0, 0.5, 0.25)),
        at(0.52, 0.9, 0.5, Vec3::new(0.25, 1.0, 0.5)),
        at(0.15, 0.6, 0.2, Vec3::new(0.5, 0.25, 1.0)),
        at(0.85, 0.3, 0.8, Vec3::ONE),
        at(0.3, 0.95, 0.7, Vec3::new(1.0, 0.8, 0.6)),
    ];
    let (mut r, _) = renderer(&ctx, &scene, false);
    let (all, sum, dark) = each_light_alone(&mut r, &lights);
    // Some pixels are left black by some light alone (shadowed or facing away), so that the
    // sum is not of five everywhere-lit images.
    assert!(dark > all.len() / 20, "{dark} pixels left black by a light alone, over five");
    assert_sum("shadowed", &all, &sum);
    // 35 lights, two visibility masks (the second of three lights), all over the box, so that
    // the blocks shadow lights of both masks.
    let many: Vec<PointLight> = (0..35)
        .map(|i| {
            let f = i as f32;
            let color = Vec3::new(1.0, 0.4 + 0.015 * f, 0.9 - 0.02 * f);
            let x = 0.1 + 0.8 * (0.618 * f).fract();
            let z = 0.1 + 0.8 * (0.382 * f + 0.2).fract();
            PointLight { intensity: 0.05, ..at(x, 0.3 + 0.6 * (0.271 * f).fract(), z, color) }
        })
        .collect();
    r.set_lights(&many);
    assert!(r.pair(), "35 lights in pairs");
    let (all, sum, dark) = each_light_alone(&mut r, &many);
    assert!(dark > 0, "some pixels left black by a light alone, over 35");
    assert_sum("shadowed, 35 lights", &all, &sum);
    // With AO over the Lambertian box (added where the AO ray is traced, with the first mask):
    // the lights and AO render as the lights alone plus AO alone.
    let (both, sum) = with_and_without_ao(&mut r, &many, 0.05, Vec3::splat(0.3));
    assert_sum("shadowed, 35 lights and AO", &both, &sum);
}
