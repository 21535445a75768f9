//! Scenes for Velvet: the scene description (camera, lights, meshes, materials, render
//! settings), the TOML scene file format, mesh loading (OBJ + MTL, glTF 2.0), procedural shapes
//! and built-in scenes, the flattened triangle data the GPU reads, and the BVH over it.
//!
//! Units and frames: world space is right-handed, in metres; the built-in scenes put +y up.
//! Tangent frames follow the project convention (x = increasing u, y = increasing v, z = shading
//! normal). Colours are linear RGB. Materials reference their SPMM / BTF files by path only.
//!
//! Typical use: [`Scene::from_file`] or [`BuiltinScene::scene`], then
//! [`SceneGeometry::build`] for the GPU arrays and the BVH.

pub mod builtin;
pub mod bvh;
pub mod camera;
pub mod error;
pub mod geometry;
pub mod gltf_mesh;
pub mod mesh;
pub mod obj;
pub mod scene;
pub mod scene_file;
pub mod shapes;

pub use builtin::{BUILTIN_SCENES, BuiltinScene};
pub use bvh::{
    BVH_MAX_DEPTH, Bvh, BvhBuilder, BvhChild, BvhStats, GpuBvhNode, GpuTriangle, Hit, Ray,
};
pub use camera::{Camera, CameraFrame, Orbit};
pub use error::{Location, Result, SceneError};
pub use geometry::{
    GpuVertex, SceneGeometry, SurfacePoint, TriangleOrigin, load_instance, load_mesh_file,
};
pub use mesh::{Mesh, MeshData};
pub use scene::{
    AmbientLight, Material, MaterialKind, MeshInstance, MeshSource, PointLight, RenderSettings,
    Scene, Transform,
};
pub use shapes::{DrapeParams, Shape};
