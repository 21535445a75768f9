//! The flattened scene geometry the GPU reads: triangles in BVH order, per-vertex shading
//! attributes, the BVH nodes and the material table.
//!
//! Buffers (all `#[repr(C)]` + `bytemuck::Pod`, no `vec3` in storage):
//! - [`GpuTriangle`] (64 bytes): world positions `p0..p2` (w = 1), vertex indices, material id.
//! - [`GpuVertex`] (48 bytes): shading normal, tangent + handedness, UV, metres per UV unit.
//! - [`GpuBvhNode`](crate::bvh::GpuBvhNode) (64 bytes, the boxes of an inner node's two
//!   children): see [`crate::bvh`].
//!
//! [`SceneGeometry::surface`] is the CPU form of the attribute interpolation the shader does
//! at a hit.

use std::path::{Path, PathBuf};

use bytemuck::{Pod, Zeroable};
use glam::{Vec2, Vec3, Vec4};

use crate::bvh::{Bvh, GpuTriangle, Hit, Ray};
use crate::error::{Result, SceneError};
use crate::gltf_mesh::load_gltf;
use crate::mesh::{Mesh, orthonormal_tangent};
use crate::obj::load_obj;
use crate::scene::{Material, MeshInstance, MeshSource, Scene};

/// Shading attributes of one vertex (48 bytes, WGSL `struct Vertex { normal: vec4f,
/// tangent: vec4f, uv: vec2f, uv_scale: f32, pad0: u32 }`), world space.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct GpuVertex {
    /// Unit shading normal (xyz); w = 0.
    pub normal: [f32; 4],
    /// Unit tangent along increasing u (xyz, orthogonal to the normal); w = handedness ±1: the
    /// bitangent (increasing v) is `w * cross(normal, tangent)`.
    pub tangent: [f32; 4],
    /// Texture coordinates (v up).
    pub uv: [f32; 2],
    /// Metres of surface per UV unit of this vertex's mesh (see [`Mesh::uv_scale`]).
    pub uv_scale: f32,
    /// Padding to a 16-byte multiple.
    pub _pad0: u32,
}

/// Where a stored triangle came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TriangleOrigin {
    /// Index into [`Scene::meshes`].
    pub mesh: u32,
    /// Triangle index within that mesh.
    pub triangle: u32,
}

/// Interpolated surface attributes at a hit, world space.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SurfacePoint {
    /// Hit position, metres.
    pub position: Vec3,
    /// Unit geometric normal from the winding, `normalize((p1 - p0) x (p2 - p0))`.
    pub geometric_normal: Vec3,
    /// Unit interpolated shading normal.
    pub normal: Vec3,
    /// Unit tangent orthogonal to `normal` (xyz) and handedness (w).
    pub tangent: Vec4,
    /// Interpolated texture coordinates.
    pub uv: Vec2,
    /// Interpolated metres per UV unit.
    pub uv_scale: f32,
    /// Material id (index into [`SceneGeometry::materials`]).
    pub material: u32,
}

/// A scene's geometry ready for upload.
#[derive(Clone, Debug)]
pub struct SceneGeometry {
    /// Triangles in BVH order.
    pub triangles: Vec<GpuTriangle>,
    /// Per-vertex shading attributes, indexed by the triangles.
    pub vertices: Vec<GpuVertex>,
    /// The BVH over `triangles`.
    pub bvh: Bvh,
    /// The material table: `materials[id]` is the scene material with that id (all scene
    /// materials, in name order).
    pub materials: Vec<(String, Material)>,
    /// Per stored triangle, its mesh and index there (not uploaded; for picking and tests).
    pub origins: Vec<TriangleOrigin>,
    /// World bounds `(min, max)` of all triangles, metres (infinite when empty).
    pub bounds: (Vec3, Vec3),
}

/// Loads the mesh of one instance: file, shape or inline mesh, with the material override and
/// the transform applied (world space).
pub fn load_instance(instance: &MeshInstance) -> Result<Mesh> {
    let (mut mesh, origin): (Mesh, PathBuf) = match &instance.source {
        MeshSource::File(path) => (load_mesh_file(path)?, path.clone()),
        MeshSource::Shape(shape) => {
            let slot = instance.material.as_deref().unwrap_or("default");
            (shape.mesh(slot)?, PathBuf::from(format!("<{}>", shape.kind())))
        }
        MeshSource::Inline(mesh) => ((**mesh).clone(), PathBuf::from("<inline mesh>")),
    };
    if let Some(name) = &instance.material {
        mesh.set_single_material(name);
    }
    if instance.transform.is_identity() {
        Ok(mesh)
    } else {
        mesh.transformed(instance.transform.matrix(), &origin)
    }
}

/// Loads an `.obj`, `.gltf` or `.glb` file by its extension.
pub fn load_mesh_file(path: &Path) -> Result<Mesh> {
    let ext = path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
    match ext.as_deref() {
        Some("obj") => load_obj(path),
        Some("gltf" | "glb") => load_gltf(path),
        _ => Err(SceneError::file(path, "unknown mesh format (expected .obj, .gltf or .glb)")),
    }
}

impl SceneGeometry {
    /// Loads every mesh of `scene`, resolves material slots, flattens and builds the BVH.
    pub fn build(scene: &Scene) -> Result<SceneGeometry> {
        scene.validate()?;
        let materials: Vec<(String, Material)> =
            scene.materials.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
        let mut triangles = Vec::new();
        let mut vertices: Vec<GpuVertex> = Vec::new();
        let mut origins = Vec::new();
        for (mi, instance) in scene.meshes.iter().enumerate() {
            let mesh = load_instance(instance)?;
            let describe = || match &instance.source {
                MeshSource::File(p) => format!("mesh {mi} ({})", p.display()),
                MeshSource::Shape(s) => format!("mesh {mi} ({})", s.kind()),
                MeshSource::Inline(_) => format!("mesh {mi}"),
            };
            let ids: Vec<u32> = mesh
                .material_names
                .iter()
                .map(|slot| {
                    let target = scene.resolve_slot(slot).ok_or_else(|| {
                        SceneError::invalid(format!(
                            "{}: material slot `{slot}` has no scene material: define \
                             [material.{slot}], add it to [bind], or set default_material",
                            describe()
                        ))
                    })?;
                    Ok(materials.iter().position(|(n, _)| n == target).unwrap_or(0) as u32)
                })
                .collect::<Result<_>>()?;
            let base = vertices.len();
            if base + mesh.positions.len() > u32::MAX as usize {
                return Err(SceneError::invalid("the scene has more than 2^32 vertices"));
            }
            let scale = mesh.uv_scale();
            for ((n, t), uv) in mesh.normals.iter().zip(&mesh.tangents).zip(&mesh.uvs) {
                vertices.push(GpuVertex {
                    normal: [n.x, n.y, n.z, 0.0],
                    tangent: t.to_array(),
                    uv: uv.to_array(),
                    uv_scale: scale,
                    _pad0: 0,
                });
            }
            for (t, tri) in mesh.triangles.iter().enumerate() {
                let p = tri.map(|i| {
                    let q = mesh.positions[i as usize];
                    [q.x, q.y, q.z, 1.0]
                });
                triangles.push(GpuTriangle {
                    p0: p[0],
                    p1: p[1],
                    p2: p[2],
                    v0: base as u32 + tri[0],
                    v1: base as u32 + tri[1],
                    v2: base as u32 + tri[2],
                    material: ids[mesh.triangle_materials[t] as usize],
                });
                origins.push(TriangleOrigin { mesh: mi as u32, triangle: t as u32 });
            }
        }
        let positions: Vec<[Vec3; 3]> = triangles.iter().map(GpuTriangle::positions).collect();
        let (bvh, order) = Bvh::build(&positions)?;
        let triangles: Vec<GpuTriangle> = order.iter().map(|&i| triangles[i as usize]).collect();
        let origins: Vec<TriangleOrigin> = order.iter().map(|&i| origins[i as usize]).collect();
        let bounds =
            positions.iter().flatten().fold(
                (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY)),
                |(lo, hi), p| (lo.min(*p), hi.max(*p)),
            );
        Ok(SceneGeometry { triangles, vertices, bvh, materials, origins, bounds })
    }

    /// The closest hit of `ray`.
    pub fn closest_hit(&self, ray: &Ray) -> Option<Hit> {
        self.bvh.closest_hit(&self.triangles, ray)
    }

    /// Whether `ray` hits anything within its interval.
    pub fn any_hit(&self, ray: &Ray) -> bool {
        self.bvh.any_hit(&self.triangles, ray)
    }

    /// The material id of a scene material name.
    pub fn material_id(&self, name: &str) -> Option<u32> {
        self.materials.iter().position(|(n, _)| n == name).map(|i| i as u32)
    }

    /// Interpolated surface attributes at `hit`: barycentric interpolation of normal, tangent,
    /// UV and UV scale; the normal renormalised, the tangent made orthogonal to it
    /// (Gram-Schmidt, falling back to any orthogonal vector) with the handedness of vertex 0.
    pub fn surface(&self, ray: &Ray, hit: &Hit) -> SurfacePoint {
        let tri = &self.triangles[hit.triangle as usize];
        let w = [1.0 - hit.u - hit.v, hit.u, hit.v];
        let vs = [tri.v0, tri.v1, tri.v2].map(|i| &self.vertices[i as usize]);
        let lerp4 = |f: fn(&GpuVertex) -> [f32; 4]| -> Vec4 {
            (0..3).map(|k| Vec4::from_array(f(vs[k])) * w[k]).sum()
        };
        let [p0, p1, p2] = tri.positions();
        let geometric_normal = (p1 - p0).cross(p2 - p0).normalize_or(Vec3::Y);
        let normal = lerp4(|v| v.normal).truncate().normalize_or(geometric_normal);
        let t = lerp4(|v| v.tangent).truncate();
        let t = (t - normal * normal.dot(t))
            .try_normalize()
            .unwrap_or_else(|| orthonormal_tangent(normal));
        let uv = (0..3).map(|k| Vec2::from_array(vs[k].uv) * w[k]).sum();
        let uv_scale = (0..3).map(|k| vs[k].uv_scale * w[k]).sum();
        SurfacePoint {
            position: ray.at(hit.t),
            geometric_normal,
            normal,
            tangent: t.extend(vs[0].tangent[3]),
            uv,
            uv_scale,
            material: tri.material,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::builtin::BuiltinScene;
    use crate::scene::RenderSettings;

    #[test]
    fn gpu_structs_have_the_documented_layout() {
        assert_eq!(std::mem::size_of::<GpuVertex>(), 48);
        assert_eq!(std::mem::offset_of!(GpuVertex, tangent), 16);
        assert_eq!(std::mem::offset_of!(GpuVertex, uv), 32);
        assert_eq!(std::mem::offset_of!(GpuVertex, uv_scale), 40);
        assert_eq!(std::mem::size_of::<GpuTriangle>(), 64);
        assert_eq!(std::mem::offset_of!(GpuTriangle, v0), 48);
        assert_eq!(std::mem::offset_of!(GpuTriangle, material), 60);
        assert_eq!(std::mem::size_of::<crate::bvh::GpuBvhNode>(), 64);
    }

    #[test]
    fn surface_attributes_interpolate_on_a_sphere() {
        let render = RenderSettings { width: 64, height: 64, ..Default::default() };
        let scene = BuiltinScene::Spheres { count: 1 }.scene(render).unwrap();
        let g = SceneGeometry::build(&scene).unwrap();
        let centre = scene.meshes[0].transform.translate;
        let f = scene.camera.frame(1.0);
        let mut checked = 0;
        for (x, y) in [(32.0, 32.0), (28.0, 30.0), (36.0, 35.0), (30.0, 37.0)] {
            let ray = f.pixel_ray(x, y, 64, 64);
            let Some(h) = g.closest_hit(&ray) else { continue };
            let sp = g.surface(&ray, &h);
            let radial = (sp.position - centre).normalize();
            assert!(sp.normal.dot(radial) > 0.999, "smooth normal is radial");
            assert!(sp.geometric_normal.dot(radial) > 0.99);
            assert!(sp.tangent.truncate().dot(sp.normal).abs() < 1e-5);
            // dP/du = direction of increasing azimuth about +y: y x radial.
            let want = Vec3::Y.cross(radial).normalize();
            assert!(sp.tangent.truncate().dot(want) > 0.999, "{} vs {want}", sp.tangent);
            // The UV follows the azimuth: u = phi / 2 pi with phi = atan2(x, z).
            let phi = radial.x.atan2(radial.z).rem_euclid(std::f32::consts::TAU);
            let d = (sp.uv.x - phi / std::f32::consts::TAU).rem_euclid(1.0);
            assert!(d.min(1.0 - d) < 2e-3, "u {} vs phi {phi}", sp.uv.x);
            // Metres per UV unit, one value per mesh: sqrt(sphere area / UV area) =
            // sqrt(4 pi r^2 / 1) = 2 r sqrt(pi).
            let r = (sp.position - centre).length();
            let want = 2.0 * r * std::f32::consts::PI.sqrt();
            // (The pole triangles cover half their UV quad: a few per cent above the ideal.)
            assert!((sp.uv_scale / want - 1.0).abs() < 0.03, "{} vs {want}", sp.uv_scale);
            checked += 1;
        }
        assert_eq!(checked, 4);
    }
}
