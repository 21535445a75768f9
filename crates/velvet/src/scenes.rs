//! Scenes by name or file, with the built-in scenes' material slots bound to the generated
//! demo materials (built into the cache on first use).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use glam::Vec3;
use velvet_btf::generate::MaterialKind;
use velvet_gpu::{AoTaps, FrameTile, GpuBasis, RendererOptions};
use velvet_scene::{
    BuiltinScene, Material, MaterialKind as SceneMaterialKind, RenderSettings, Scene,
};

use crate::cmd::demo::{DEMO_MATERIALS, demo_material, demo_paths};

/// Mirror reflectance of the glazed floor tiles in the built-in scenes.
pub const FLOOR_TILE_MIRROR: f32 = 0.08;

/// Where the demo materials live and how large they are.
#[derive(Clone, Debug)]
pub struct DemoCache {
    /// The cache folder.
    pub dir: PathBuf,
    /// Texels per side.
    pub size: u32,
}

/// The command-line options that locate the demo materials (`velvet render`, `view`, `bench`).
#[derive(Clone, Debug, clap::Args)]
pub struct DemoArgs {
    /// Built-in scenes: texels per side of the demo materials.
    #[arg(long, default_value_t = 64)]
    pub material_size: u32,
    /// Cache folder of the demo materials (default as for `velvet demo`).
    #[arg(long)]
    pub cache: Option<PathBuf>,
}

/// The command-line options of the renderer (`velvet render`, `view`, `bench`): how SPMM
/// residual bases are stored on the GPU, the ambient-occlusion direction's residual taps and
/// the frame kernel's tile.
#[derive(Clone, Copy, Debug, clap::Args)]
pub struct RendererArgs {
    /// GPU residual basis: `stored` (the file's own: f16, f32 or 8-bit), `u8sq` (8-bit on the
    /// square curve, one scale per cluster and basis vector; half the bytes of f16 or less) or
    /// `u8` (the same on the linear curve).
    #[arg(long, default_value = "stored", value_name = "stored|u8sq|u8")]
    pub gpu_basis: GpuBasis,
    /// SPMM residual taps read for the ambient-occlusion direction: `3` (one light-side
    /// corner of the 9-tap interpolation, picked at random with its weight as probability: the
    /// same expected image, a little more noise per frame, fewer scattered reads; faster frames
    /// with AO) or `9` (all, as for a point light).
    #[arg(long, default_value = "3", value_name = "3|9")]
    pub ao_taps: AoTaps,
    /// Pixels a workgroup of the frame kernel shades, WxH: the width a multiple of 8, the
    /// height of 4 (each warp an 8 x 4 block), at most 1024 pixels and what the adapter
    /// allows. The image is the same for every tile; only the speed differs (16x8 measured
    /// fastest on an H100; other GPUs may prefer others).
    #[arg(long, default_value = "16x8", value_name = "WxH")]
    pub tile: FrameTile,
}

impl RendererArgs {
    /// The renderer options these name, with sample sequences of `seed`.
    pub fn options(&self, seed: u32) -> RendererOptions {
        RendererOptions {
            seed,
            basis: self.gpu_basis,
            ao_taps: self.ao_taps,
            tile: self.tile,
            ..Default::default()
        }
    }
}

impl DemoArgs {
    /// The demo cache these options name.
    pub fn cache(&self) -> DemoCache {
        DemoCache {
            dir: self.cache.clone().unwrap_or_else(crate::cmd::demo::default_cache_dir),
            size: self.material_size,
        }
    }
}

impl DemoCache {
    /// The SPMM and BTF files of `kind`; the one that is `needed` (the BTF with `raw`, else
    /// the SPMM) is generated and fitted first if missing.
    pub fn files(&self, kind: MaterialKind, raw: bool) -> Result<(PathBuf, PathBuf)> {
        let (btf, spmm) = demo_paths(kind, self.size, &self.dir);
        let needed = if raw { &btf } else { &spmm };
        if !needed.is_file() {
            std::fs::create_dir_all(&self.dir)
                .with_context(|| format!("cannot create {}", self.dir.display()))?;
            eprintln!("building the {} demo material in {}", kind.name(), self.dir.display());
            demo_material(kind, self.size, &self.dir, false)?;
        }
        Ok((spmm, btf))
    }

    /// A scene material for `kind`: its SPMM (or, with `raw`, its BTF) at the material's
    /// physical tile size.
    pub fn material(&self, kind: MaterialKind, raw: bool) -> Result<Material> {
        let (spmm, btf) = self.files(kind, raw)?;
        let tile_mm = velvet_btf::generate::GenerateOptions::for_material(kind).tile_mm;
        let mut m = if raw {
            Material::new(SceneMaterialKind::Btf { file: btf, tile_mm, rotation_deg: 0.0 })
        } else {
            Material::new(SceneMaterialKind::Spmm { file: spmm, tile_mm, rotation_deg: 0.0 })
        };
        if kind == MaterialKind::FloorTile {
            m.mirror = Vec3::splat(FLOOR_TILE_MIRROR);
        }
        Ok(m)
    }
}

/// Whether `spec` names a built-in scene rather than a file.
pub fn is_builtin(spec: &str) -> bool {
    !Path::new(spec).exists() && spec.parse::<BuiltinScene>().is_ok()
}

/// Binds the demo materials to the slots of a built-in scene: Cornell box as in the paper
/// (wool spheres, corduroy, wallpaper and floor-tile walls, a plain white ceiling); `spmm0..`
/// cycle through the four demo materials; the drape is wool on a tiled floor.
pub fn bind_demo_materials(
    scene: &mut Scene,
    which: BuiltinScene,
    cache: &DemoCache,
    raw: bool,
) -> Result<()> {
    match which {
        BuiltinScene::Cornell => {
            for kind in DEMO_MATERIALS {
                scene.set_material(kind.name(), cache.material(kind, raw)?);
            }
        }
        BuiltinScene::Plane { .. } | BuiltinScene::Spheres { .. } => {
            let slots: Vec<String> =
                scene.materials.keys().filter(|k| k.starts_with("spmm")).cloned().collect();
            for slot in slots {
                let i: usize = slot[4..].parse().unwrap_or(0);
                let kind = DEMO_MATERIALS[i % DEMO_MATERIALS.len()];
                scene.set_material(&slot, cache.material(kind, raw)?);
            }
        }
        BuiltinScene::Drape => {
            scene.set_material("cloth", cache.material(MaterialKind::Wool, raw)?);
            scene.set_material("floor", cache.material(MaterialKind::FloorTile, raw)?);
        }
    }
    Ok(())
}

/// Which materials a built-in scene gets.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum DemoMaterials {
    /// The demo SPMMs.
    #[default]
    Spmm,
    /// The raw generated BTFs the SPMMs were fitted to (the ground truth).
    RawBtf,
    /// The scene's Lambertian placeholders (no files, fast).
    Placeholders,
}

/// Loads a scene file, or builds a built-in scene (`cornell`, `plane[:TILT]`, `spheres[:N]`,
/// `drape`) with `render` settings and the chosen materials.
pub fn load_scene(
    spec: &str,
    render: RenderSettings,
    cache: &DemoCache,
    materials: DemoMaterials,
) -> Result<(Scene, Option<BuiltinScene>)> {
    if is_builtin(spec) {
        let which: BuiltinScene = spec.parse()?;
        let mut scene = which.scene(render)?;
        match materials {
            DemoMaterials::Spmm => bind_demo_materials(&mut scene, which, cache, false)?,
            DemoMaterials::RawBtf => bind_demo_materials(&mut scene, which, cache, true)?,
            DemoMaterials::Placeholders => {}
        }
        return Ok((scene, Some(which)));
    }
    let path = Path::new(spec);
    if !path.exists() {
        // Something that looks like a path is a missing file; a bare word, a misspelt scene.
        if path.extension().is_some() || spec.contains(std::path::MAIN_SEPARATOR) {
            anyhow::bail!(
                "{spec}: no such scene file (or a built-in scene: one of {})",
                velvet_scene::BUILTIN_SCENES.join(", ")
            );
        }
        anyhow::bail!(
            "`{spec}` is neither a scene file nor a built-in scene (one of: {})",
            velvet_scene::BUILTIN_SCENES.join(", ")
        );
    }
    let scene = Scene::from_file(path)?;
    Ok((scene, None))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_missing_scene_file_and_a_misspelt_scene_are_told_apart() {
        let cache = DemoCache { dir: PathBuf::from("/nonexistent/velvet-cache"), size: 8 };
        let load = |spec: &str| {
            load_scene(spec, RenderSettings::default(), &cache, DemoMaterials::Placeholders)
                .map(|_| ())
                .unwrap_err()
                .to_string()
        };
        let e = load("scenes/nothere.toml");
        assert!(e.contains("scenes/nothere.toml: no such scene file"), "{e}");
        let e = load("cornel");
        assert!(e.contains("`cornel` is neither a scene file nor a built-in scene"), "{e}");
        assert!(e.contains("cornell"), "{e}");
    }
}
