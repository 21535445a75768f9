//! Built-in scenes, selectable by name: `cornell`, `plane[:TILT_DEG]`, `spheres[:N]`, `drape`.
//!
//! Every material slot starts as a Lambertian placeholder so the scene renders as it is;
//! callers bind real materials with [`Scene::set_material`] (`wool`, `spmm0`, ...).

use std::collections::BTreeMap;
use std::f32::consts::PI;
use std::fmt;
use std::str::FromStr;
use std::sync::Arc;

use glam::{Vec2, Vec3};

use crate::camera::{Camera, Orbit};
use crate::error::{Result, SceneError};
use crate::mesh::{Mesh, MeshData};
use crate::scene::{
    AmbientLight, Material, MeshInstance, MeshSource, PointLight, RenderSettings, Scene, Transform,
};
use crate::shapes::{DrapeParams, Shape, quad_from_corners};

/// The names accepted by [`BuiltinScene::from_str`] (without their optional parameter).
pub const BUILTIN_SCENES: [&str; 4] = ["cornell", "plane", "spheres", "drape"];

/// A built-in scene and its parameter.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum BuiltinScene {
    /// The Cornell box (published geometry, metres) with two wool spheres, two point lights.
    Cornell,
    /// One material slot (`spmm0`) filling the frame, seen from above, the view tilted from
    /// straight down by `tilt_deg` (0..=60).
    Plane { tilt_deg: f32 },
    /// `count` spheres (1..=1024), slots `spmm0..`, with constant total screen coverage.
    Spheres { count: u32 },
    /// A draped cloth (slot `cloth`) over an invisible support, on a floor (slot `floor`).
    Drape,
}

impl fmt::Display for BuiltinScene {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            BuiltinScene::Cornell => write!(f, "cornell"),
            BuiltinScene::Plane { tilt_deg } => write!(f, "plane:{tilt_deg}"),
            BuiltinScene::Spheres { count } => write!(f, "spheres:{count}"),
            BuiltinScene::Drape => write!(f, "drape"),
        }
    }
}

impl FromStr for BuiltinScene {
    type Err = SceneError;

    /// `cornell`, `plane` (= `plane:0`), `plane:TILT_DEG`, `spheres` (= `spheres:4`),
    /// `spheres:N`, `drape`.
    fn from_str(s: &str) -> Result<BuiltinScene> {
        let (name, arg) = match s.split_once(':') {
            Some((n, a)) => (n, Some(a)),
            None => (s, None),
        };
        let bad = |m: String| SceneError::invalid(format!("built-in scene `{s}`: {m}"));
        match (name, arg) {
            ("cornell", None) => Ok(BuiltinScene::Cornell),
            ("drape", None) => Ok(BuiltinScene::Drape),
            ("plane", None) => Ok(BuiltinScene::Plane { tilt_deg: 0.0 }),
            ("plane", Some(a)) => {
                let t: f32 = a.parse().map_err(|_| bad(format!("`{a}` is not a number")))?;
                if !(0.0..=60.0).contains(&t) {
                    return Err(bad(format!("tilt {t} is outside 0..=60 degrees")));
                }
                Ok(BuiltinScene::Plane { tilt_deg: t })
            }
            ("spheres", None) => Ok(BuiltinScene::Spheres { count: 4 }),
            ("spheres", Some(a)) => {
                let n: u32 = a.parse().map_err(|_| bad(format!("`{a}` is not a count")))?;
                if !(1..=1024).contains(&n) {
                    return Err(bad(format!("count {n} is outside 1..=1024")));
                }
                Ok(BuiltinScene::Spheres { count: n })
            }
            _ => Err(bad(format!(
                "unknown (built-in scenes: {}; plane and spheres take `:N`)",
                BUILTIN_SCENES.join(", ")
            ))),
        }
    }
}

impl BuiltinScene {
    /// The scene, with `render` as its settings (the image aspect shapes the plane and spheres
    /// layouts).
    pub fn scene(&self, render: RenderSettings) -> Result<Scene> {
        render.validate()?;
        let scene = match *self {
            BuiltinScene::Cornell => cornell(render),
            BuiltinScene::Plane { tilt_deg } => plane(render, tilt_deg)?,
            BuiltinScene::Spheres { count } => spheres(render, count)?,
            BuiltinScene::Drape => drape(render),
        };
        scene.validate()?;
        Ok(scene)
    }
}

/// The Cornell box walls of the Cornell University Program of Computer Graphics "Cornell Box
/// Data" page, in millimetres (x from the green right wall at 0 to the red left wall, y up,
/// z from the open front at 0 to the back wall); each list winds so the wall faces the room.
pub const CORNELL_WALLS_MM: [(&str, [[f32; 3]; 4]); 5] = [
    ("floor", [[552.8, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 559.2], [549.6, 0.0, 559.2]]),
    (
        "ceiling",
        [[556.0, 548.8, 0.0], [556.0, 548.8, 559.2], [0.0, 548.8, 559.2], [0.0, 548.8, 0.0]],
    ),
    ("back", [[549.6, 0.0, 559.2], [0.0, 0.0, 559.2], [0.0, 548.8, 559.2], [556.0, 548.8, 559.2]]),
    ("right", [[0.0, 0.0, 559.2], [0.0, 0.0, 0.0], [0.0, 548.8, 0.0], [0.0, 548.8, 559.2]]),
    ("left", [[552.8, 0.0, 0.0], [549.6, 0.0, 559.2], [556.0, 548.8, 559.2], [556.0, 548.8, 0.0]]),
];

/// The published Cornell camera: at (278, 273, -800) mm looking along +z, 35 mm focal length
/// on a 25 mm square film: vertical field of view 2 atan(12.5 / 35) = 39.31 degrees.
pub fn cornell_camera() -> Camera {
    Camera::look_at(
        Vec3::new(0.278, 0.273, -0.800),
        Vec3::new(0.278, 0.273, 0.0),
        Vec3::Y,
        2.0 * (12.5f32 / 35.0).atan().to_degrees(),
    )
}

fn inline(data: MeshData, slot: &str) -> MeshInstance {
    let mut data = data;
    data.material_names = vec![slot.to_string()];
    data.triangle_materials = vec![0; data.triangles.len()];
    // Built-in data is valid by construction; a failure here is a bug caught by the tests.
    let mesh = Mesh::from_data(data, std::path::Path::new("<built-in>"))
        .unwrap_or_else(|e| panic!("built-in mesh is invalid: {e}"));
    MeshInstance::new(MeshSource::Inline(Arc::new(mesh)))
}

fn sphere_at(centre: Vec3, radius: f32, slot: &str, segments: u32) -> MeshInstance {
    MeshInstance {
        source: MeshSource::Shape(Shape::Sphere { radius, segments, rings: segments / 2 }),
        transform: Transform::from_translation(centre),
        material: Some(slot.to_string()),
    }
}

fn base_scene(camera: Camera, render: RenderSettings) -> Scene {
    Scene {
        camera,
        lights: Vec::new(),
        ambient: AmbientLight::default(),
        meshes: Vec::new(),
        materials: BTreeMap::new(),
        bindings: BTreeMap::new(),
        default_material: None,
        render,
    }
}

/// The Cornell box: floor in `floortile`, back wall and ceiling in `wallpaper` (the ceiling
/// has its own slot `ceiling`), side walls in `corduroy`, two spheres in `wool` standing where
/// the original short and tall blocks stand, two point lights under the ceiling light.
fn cornell(render: RenderSettings) -> Scene {
    let mut s = base_scene(cornell_camera(), render);
    for (wall, corners) in CORNELL_WALLS_MM {
        let p = corners.map(|c| Vec3::from_array(c) / 1000.0);
        let slot = match wall {
            "floor" => "floortile",
            "ceiling" => "ceiling",
            "back" => "wallpaper",
            _ => "corduroy",
        };
        s.meshes.push(inline(quad_from_corners(p), slot));
    }
    s.meshes.push(sphere_at(Vec3::new(0.186, 0.100, 0.169), 0.100, "wool", 96));
    s.meshes.push(sphere_at(Vec3::new(0.368, 0.130, 0.351), 0.130, "wool", 96));
    for (name, albedo) in [
        ("wool", Vec3::new(0.75, 0.72, 0.68)),
        ("corduroy", Vec3::new(0.45, 0.30, 0.20)),
        ("wallpaper", Vec3::new(0.70, 0.68, 0.60)),
        ("floortile", Vec3::new(0.55, 0.55, 0.55)),
        ("ceiling", Vec3::splat(0.78)),
    ] {
        s.materials.insert(name.into(), Material::lambert(albedo));
    }
    for dx in [-0.06, 0.06] {
        s.lights.push(PointLight {
            position: Vec3::new(0.278 + dx, 0.500, 0.2795),
            color: Vec3::ONE,
            intensity: 0.12,
        });
    }
    s.ambient = AmbientLight { color: Vec3::splat(0.05), ao_distance: 0.15 };
    s
}

/// One slot `spmm0` on a quad at y = 0 large enough that every pixel sees it: the camera is
/// 0.15 m above the origin looking down (image up = -z = increasing v), tilted by `tilt_deg`
/// about x; the quad is the bounding rectangle of the four corner rays' hits, plus 5 %.
fn plane(render: RenderSettings, tilt_deg: f32) -> Result<Scene> {
    let height = 0.15;
    let t = tilt_deg.to_radians();
    let camera = Camera::look_at(
        Vec3::new(0.0, height * t.cos(), height * t.sin()),
        Vec3::ZERO,
        Vec3::NEG_Z,
        40.0,
    );
    camera.validate()?;
    let frame = camera.frame(render.aspect());
    let (mut lo, mut hi) = (Vec2::splat(f32::INFINITY), Vec2::splat(f32::NEG_INFINITY));
    for (x, y) in [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)] {
        let d = frame.direction(Vec2::new(x, y));
        if d.y > -0.05 {
            return Err(SceneError::invalid(format!(
                "plane: tilt {tilt_deg} degrees makes the view reach the horizon"
            )));
        }
        let p = frame.origin + d * (-frame.origin.y / d.y);
        lo = lo.min(Vec2::new(p.x, p.z));
        hi = hi.max(Vec2::new(p.x, p.z));
    }
    let (centre, half) = (0.5 * (lo + hi), 0.5 * (hi - lo) * 1.05);
    let mut s = base_scene(camera, render);
    s.meshes.push(MeshInstance {
        source: MeshSource::Shape(Shape::Quad { size: 2.0 * half }),
        transform: Transform::from_translation(Vec3::new(centre.x, 0.0, centre.y)),
        material: Some("spmm0".into()),
    });
    s.materials.insert("spmm0".into(), Material::lambert(Vec3::splat(0.6)));
    s.lights.push(PointLight {
        position: frame.origin + Vec3::new(0.08, 0.10, 0.02),
        color: Vec3::ONE,
        intensity: 0.04,
    });
    s.ambient = AmbientLight { color: Vec3::splat(0.03), ao_distance: 0.05 };
    Ok(s)
}

/// Image-plane area (at unit focal distance) of a sphere of radius `r` whose centre is at
/// distance `l` from the eye and depth `z` along the view axis (Quilez, "Sphere projection":
/// `pi r^2 sqrt((l^2 - r^2) / (z^2 - r^2)) / (z^2 - r^2)`, an ellipse).
pub fn projected_sphere_area(r: f32, l: f32, z: f32) -> f32 {
    let (r2, l2, z2) = ((r * r) as f64, (l * l) as f64, (z * z) as f64);
    (PI as f64 * r2 * ((l2 - r2) / (z2 - r2)).sqrt() / (z2 - r2)) as f32
}

/// Fraction of the image the `spheres` scene covers, whatever the count.
pub const SPHERES_COVERAGE: f32 = 0.25;

/// `count` spheres on a grid of `cols = ceil(sqrt(count * aspect))` columns (the last row
/// centred), all at 3 m depth, each sized so its exact perspective projection covers
/// `SPHERES_COVERAGE / count` of the image: the radius shrinks like 1/sqrt(N) and is corrected
/// off-axis, so the total screen coverage is constant as N changes.
fn spheres(render: RenderSettings, count: u32) -> Result<Scene> {
    let depth = 3.0f32;
    let camera = Camera::look_at(Vec3::new(0.0, 0.0, depth), Vec3::ZERO, Vec3::Y, 30.0);
    let frame = camera.frame(render.aspect());
    let aspect = render.aspect();
    let tan = frame.tan_half_fov_y;
    let image_area = 4.0 * aspect * tan * tan;
    let target = SPHERES_COVERAGE * image_area / count as f32;
    let n = count as usize;
    let cols = ((n as f32 * aspect).sqrt().ceil() as usize).clamp(1, n);
    let rows = n.div_ceil(cols);
    // A sphere must fit its cell: its on-axis radius on the image plane versus the cell.
    let cell = (2.0 * aspect * tan / cols as f32).min(2.0 * tan / rows as f32);
    if 2.0 * (target / PI).sqrt() > 0.9 * cell {
        return Err(SceneError::invalid(format!(
            "spheres: {count} spheres do not fit a {aspect:.2}:1 image at the fixed coverage"
        )));
    }
    let mut s = base_scene(camera, render);
    // The total triangle count stays about constant too (64 x 32 quads for one sphere), so the
    // scene varies the number of materials, not the geometry's cost.
    let segments = ((64.0 / (count as f32).sqrt()).round() as u32).max(12);
    for k in 0..n {
        let (row, col) = (k / cols, k % cols);
        let in_row = if row == rows - 1 { n - cols * (rows - 1) } else { cols };
        let x = -1.0 + (2.0 * col as f32 + 1.0 + (cols - in_row) as f32) / cols as f32;
        let y = 1.0 - (2.0 * row as f32 + 1.0) / rows as f32;
        let dir = frame.direction(Vec2::new(x, y));
        let centre = frame.origin + dir * (depth / dir.dot(frame.forward));
        let l = (centre - frame.origin).length();
        // Bisection on the radius: the projected area grows monotonically with it.
        let (mut a, mut b) = (0.0f32, 0.5 * depth);
        for _ in 0..60 {
            let m = 0.5 * (a + b);
            if projected_sphere_area(m, l, depth) < target { a = m } else { b = m }
        }
        let slot = format!("spmm{k}");
        // The tessellated silhouette is about an inscribed `segments`-gon: enlarge the radius so
        // that its area is the circle's (n-gon area = (n / 2) r^2 sin(2 pi / n)).
        let step = std::f32::consts::TAU / segments as f32;
        let radius = 0.5 * (a + b) * (step / step.sin()).sqrt();
        s.meshes.push(sphere_at(centre, radius, &slot, segments));
        let grey = 0.45 + 0.3 * (k as f32 / n.max(2) as f32);
        s.materials.insert(slot, Material::lambert(Vec3::splat(grey)));
    }
    s.lights.push(PointLight {
        position: Vec3::new(1.0, 1.5, 2.5),
        color: Vec3::ONE,
        intensity: 4.0,
    });
    s.lights.push(PointLight {
        position: Vec3::new(-1.5, 0.5, 2.0),
        color: Vec3::ONE,
        intensity: 1.5,
    });
    s.ambient = AmbientLight { color: Vec3::splat(0.03), ao_distance: 0.2 };
    Ok(s)
}

/// A 1 m cloth draped over an invisible sphere (see [`crate::shapes::drape`]) standing on a
/// 3 m floor, seen from a three-quarter view above.
fn drape(render: RenderSettings) -> Scene {
    let orbit = Orbit {
        target: Vec3::new(0.0, 0.42, 0.0),
        distance: 2.1,
        azimuth_deg: 30.0,
        elevation_deg: 20.0,
    };
    let mut s = base_scene(Camera::orbit(&orbit, 40.0), render);
    s.meshes.push(MeshInstance {
        source: MeshSource::Shape(Shape::Drape(DrapeParams::default())),
        transform: Transform::default(),
        material: Some("cloth".into()),
    });
    s.meshes.push(MeshInstance {
        source: MeshSource::Shape(Shape::Quad { size: Vec2::splat(3.0) }),
        transform: Transform::default(),
        material: Some("floor".into()),
    });
    s.materials.insert("cloth".into(), Material::lambert(Vec3::new(0.60, 0.22, 0.20)));
    s.materials.insert("floor".into(), Material::lambert(Vec3::splat(0.5)));
    s.lights.push(PointLight {
        position: Vec3::new(1.0, 1.8, 1.2),
        color: Vec3::ONE,
        intensity: 2.5,
    });
    s.lights.push(PointLight {
        position: Vec3::new(-1.2, 1.2, 0.8),
        color: Vec3::ONE,
        intensity: 1.0,
    });
    s.ambient = AmbientLight { color: Vec3::splat(0.04), ao_distance: 0.25 };
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::SceneGeometry;

    #[test]
    fn names_parse_and_print() {
        for (s, want) in [
            ("cornell", BuiltinScene::Cornell),
            ("drape", BuiltinScene::Drape),
            ("plane", BuiltinScene::Plane { tilt_deg: 0.0 }),
            ("plane:25", BuiltinScene::Plane { tilt_deg: 25.0 }),
            ("spheres", BuiltinScene::Spheres { count: 4 }),
            ("spheres:16", BuiltinScene::Spheres { count: 16 }),
        ] {
            let got: BuiltinScene = s.parse().unwrap();
            assert_eq!(got, want);
            assert_eq!(got.to_string().parse::<BuiltinScene>().unwrap(), want);
        }
        for bad in ["box", "spheres:0", "spheres:x", "plane:80", "cornell:2"] {
            let e = bad.parse::<BuiltinScene>().unwrap_err().to_string();
            assert!(e.contains(bad), "{e}");
        }
    }

    #[test]
    fn cornell_box_has_the_published_dimensions() {
        let scene = BuiltinScene::Cornell.scene(RenderSettings::default()).unwrap();
        let g = SceneGeometry::build(&scene).unwrap();
        // The room: 556.0 x 548.8 x 559.2 mm at its largest, starting at the origin.
        let (lo, hi) = g.bounds;
        assert!(lo.abs().max_element() < 1e-6, "{lo}");
        assert!((hi - Vec3::new(0.556, 0.5488, 0.5592)).abs().max_element() < 1e-6, "{hi}");
        // Every published vertex is a vertex of a wall triangle.
        let verts: Vec<Vec3> = g.triangles.iter().flat_map(|t| t.positions()).collect();
        for (wall, corners) in CORNELL_WALLS_MM {
            for c in corners {
                let p = Vec3::from_array(c) / 1000.0;
                assert!(verts.iter().any(|v| (*v - p).length() < 1e-6), "{wall} corner {p}");
            }
        }
        // Walls face the room centre.
        let centre = Vec3::new(0.278, 0.274, 0.2796);
        for t in g.triangles.iter().filter(|t| g.materials[t.material as usize].0 != "wool") {
            let [a, b, c] = t.positions();
            let n = (b - a).cross(c - a);
            assert!(n.dot(centre - a) > 0.0);
        }
        // The camera of the data page, and the slots callers bind.
        assert_eq!(scene.camera.position, Vec3::new(0.278, 0.273, -0.8));
        assert!((scene.camera.fov_y_deg - 39.3077).abs() < 1e-3);
        for slot in ["wool", "corduroy", "wallpaper", "floortile"] {
            assert!(g.material_id(slot).is_some(), "{slot}");
        }
        assert_eq!(scene.lights.len(), 2);
        // The spheres rest on the floor inside the room: a ray straight down from above each
        // sphere's top hits the sphere at its top and then nothing until the floor.
        for m in scene.meshes.iter().filter(|m| m.material.as_deref() == Some("wool")) {
            let (c, r) = match &m.source {
                MeshSource::Shape(Shape::Sphere { radius, .. }) => (m.transform.translate, *radius),
                _ => unreachable!(),
            };
            assert!((c.y - r).abs() < 1e-6, "touches the floor");
            assert!(c.x - r > 0.0 && c.x + r < 0.5496 && c.z - r > 0.0 && c.z + r < 0.5592);
            let ray = crate::bvh::Ray::new(Vec3::new(c.x, 0.54, c.z), Vec3::NEG_Y);
            let h = g.closest_hit(&ray).unwrap();
            assert!((ray.at(h.t).y - (c.y + r)).abs() < 1e-3);
            assert_eq!(g.materials[g.triangles[h.triangle as usize].material as usize].0, "wool");
        }
        // A ray above the spheres through the middle column hits the back wall.
        let f = scene.camera.frame(1.0);
        let h = g.closest_hit(&f.pixel_ray(256.0, 200.0, 512, 512)).unwrap();
        assert_eq!(g.materials[g.triangles[h.triangle as usize].material as usize].0, "wallpaper");
    }

    /// Fraction of a `w x h` grid of primary rays that hit geometry.
    fn coverage(scene: &Scene, w: u32, h: u32) -> f32 {
        let g = SceneGeometry::build(scene).unwrap();
        let f = scene.camera.frame(w as f32 / h as f32);
        let mut hits = 0u32;
        for y in 0..h {
            for x in 0..w {
                if g.any_hit(&f.pixel_ray(x as f32 + 0.5, y as f32 + 0.5, w, h)) {
                    hits += 1;
                }
            }
        }
        hits as f32 / (w * h) as f32
    }

    #[test]
    fn spheres_scene_coverage_is_constant_in_n() {
        let render = RenderSettings { width: 256, height: 256, ..Default::default() };
        let mut seen = Vec::new();
        for n in [1u32, 2, 3, 5, 9, 16] {
            let scene = BuiltinScene::Spheres { count: n }.scene(render).unwrap();
            assert_eq!(scene.meshes.len(), n as usize);
            assert!(scene.materials.contains_key(&format!("spmm{}", n - 1)));
            let c = coverage(&scene, 256, 256);
            seen.push((n, c));
        }
        for &(n, c) in &seen {
            assert!((c - SPHERES_COVERAGE).abs() < 0.006, "N = {n}: coverage {c}, all {seen:?}");
        }
        let (lo, hi) =
            seen.iter().fold((1.0f32, 0.0f32), |(lo, hi), &(_, c)| (lo.min(c), hi.max(c)));
        assert!(hi - lo < 0.008, "{seen:?}");
        // A wide image keeps the same coverage.
        let wide = RenderSettings { width: 320, height: 192, ..Default::default() };
        let c = coverage(&BuiltinScene::Spheres { count: 7 }.scene(wide).unwrap(), 320, 192);
        assert!((c - SPHERES_COVERAGE).abs() < 0.006, "wide: {c}");
    }

    #[test]
    fn projected_sphere_area_matches_ray_casting() {
        // An off-axis sphere: count image-plane samples inside the cone, at unit focal length.
        let (r, centre) = (0.3f32, Vec3::new(0.9, 0.5, -3.0));
        let (l, z) = (centre.length(), -centre.z);
        let want = projected_sphere_area(r, l, z);
        let (mut inside, n, half) = (0u32, 800u32, 0.5f32);
        let step = 2.0 * half / n as f32;
        for j in 0..n {
            for i in 0..n {
                let p = Vec3::new(
                    centre.x / z - half + (i as f32 + 0.5) * step,
                    centre.y / z - half + (j as f32 + 0.5) * step,
                    -1.0,
                );
                let d = p.normalize();
                let b = d.dot(centre);
                if b * b - (centre.length_squared() - r * r) >= 0.0 {
                    inside += 1;
                }
            }
        }
        let got = inside as f32 * step * step;
        assert!((got - want).abs() < 0.002 * want.max(0.01) + 2.0 * step, "{got} vs {want}");
    }

    #[test]
    fn plane_fills_the_frame() {
        for tilt in [0.0f32, 30.0] {
            let render = RenderSettings { width: 96, height: 64, ..Default::default() };
            let scene = BuiltinScene::Plane { tilt_deg: tilt }.scene(render).unwrap();
            assert!((coverage(&scene, 96, 64) - 1.0).abs() < 1e-6, "tilt {tilt}");
            let g = SceneGeometry::build(&scene).unwrap();
            assert_eq!(g.materials.len(), 1);
            assert_eq!(g.materials[0].0, "spmm0");
            // Straight down: the image centre sees the origin with the texture upright (image
            // up = +v, image right = +u).
            if tilt == 0.0 {
                let f = scene.camera.frame(1.5);
                let ray = f.pixel_ray(48.0, 32.0, 96, 64);
                let h = g.closest_hit(&ray).unwrap();
                let sp = g.surface(&ray, &h);
                assert!(sp.position.length() < 1e-4);
                assert!((sp.tangent.truncate() - f.right).length() < 1e-5);
                let b = sp.tangent.w * sp.normal.cross(sp.tangent.truncate());
                assert!((b - f.up).length() < 1e-5);
            }
        }
    }

    #[test]
    fn drape_scene_builds_and_is_seen() {
        let render = RenderSettings { width: 64, height: 64, ..Default::default() };
        let scene = BuiltinScene::Drape.scene(render).unwrap();
        let g = SceneGeometry::build(&scene).unwrap();
        let cloth = g.material_id("cloth").unwrap();
        let f = scene.camera.frame(1.0);
        let h = g.closest_hit(&f.pixel_ray(32.0, 32.0, 64, 64)).unwrap();
        assert_eq!(g.triangles[h.triangle as usize].material, cloth, "the cloth is in the centre");
    }
}
