//! `velvet view`: the interactive viewer on a scene file or built-in scene.

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::Result;
use velvet_scene::RenderSettings;
use velvet_viewer::settings::{ViewerSettings, default_path};
use velvet_viewer::{CompareMode, LoadedScene, ViewerOptions};

use crate::cmd::render::parse_size;
use crate::scenes::{
    DemoArgs, DemoCache, DemoMaterials, RendererArgs, bind_demo_materials, is_builtin, load_scene,
};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// A scene file (.toml) or a built-in scene: cornell, plane[:TILT_DEG], spheres[:N], drape
    /// (default: cornell with the demo materials).
    pub scene: Option<String>,
    /// Window (and image) size WxH in pixels (default: the size the window had last time).
    #[arg(long, value_name = "WxH")]
    pub size: Option<String>,
    /// Use the first GPU adapter whose name contains NAME (see `velvet info --adapters`).
    #[arg(long, value_name = "NAME")]
    pub adapter: Option<String>,
    /// Built-in scenes: keep the Lambertian placeholder materials instead of the demo SPMMs.
    #[arg(long)]
    pub placeholders: bool,
    #[command(flatten)]
    pub demo: DemoArgs,
    #[command(flatten)]
    pub renderer: RendererArgs,
    /// Random seed of the sample sequences (as for `velvet render`).
    #[arg(long, default_value_t = 1)]
    pub seed: u32,
    /// Write a screenshot of the view after N accumulated frames (the interface is hidden).
    #[arg(long, value_name = "N")]
    pub screenshot_after: Option<u32>,
    /// Screenshot file (default: velvet-screenshot.png for --screenshot-after; numbered
    /// velvet-screenshot-N.png files for the P key).
    #[arg(long, value_name = "PATH")]
    pub screenshot: Option<PathBuf>,
    /// Close the viewer after the --screenshot-after screenshot.
    #[arg(long, requires = "screenshot_after")]
    pub exit: bool,
    /// The --screenshot-after screenshot shows the whole window, interface included.
    #[arg(long, requires = "screenshot_after")]
    pub screenshot_ui: bool,
    /// Start in compare mode: `raw` (raw BTFs left, SPMMs right) or a number K (K residual
    /// components left, the render setting right).
    #[arg(long, value_name = "raw|K")]
    pub compare: Option<String>,
    /// Settings file (default: $XDG_CONFIG_HOME/velvet/viewer.json, else
    /// ~/.config/velvet/viewer.json).
    #[arg(long, value_name = "FILE")]
    pub settings: Option<PathBuf>,
}

/// Resolves `spec` as `velvet render` does, with the raw-BTF twin of a built-in scene's demo
/// materials for compare mode; `size` shapes the built-in layouts.
fn load(
    spec: &str,
    size: (u32, u32),
    cache: &DemoCache,
    placeholders: bool,
) -> Result<LoadedScene> {
    let render = RenderSettings { width: size.0, height: size.1, ..Default::default() };
    let materials = if placeholders { DemoMaterials::Placeholders } else { DemoMaterials::Spmm };
    let (scene, builtin) = load_scene(spec, render, cache, materials)?;
    let raw_twin = match builtin {
        Some(which) if !placeholders => {
            let mut twin = scene.clone();
            bind_demo_materials(&mut twin, which, cache, true)?;
            Some(twin)
        }
        _ => None,
    };
    let spec = if is_builtin(spec) {
        spec.to_string()
    } else {
        std::path::absolute(spec).unwrap_or_else(|_| spec.into()).display().to_string()
    };
    Ok(LoadedScene { spec, scene, raw_twin })
}

/// Parses `--compare`.
fn parse_compare(s: &str) -> Result<(CompareMode, u32)> {
    if s.eq_ignore_ascii_case("raw") {
        return Ok((CompareMode::RawVsSpmm, 0));
    }
    let k: u32 = s
        .parse()
        .map_err(|_| anyhow::anyhow!("--compare {s}: expected `raw` or a component count"))?;
    Ok((CompareMode::Components, k))
}

pub fn run(a: Args) -> Result<()> {
    let compare = a.compare.as_deref().map(parse_compare).transpose()?;
    let cache = a.demo.cache();
    let settings_path = a.settings.clone().or_else(default_path);
    let size = match &a.size {
        Some(s) => parse_size(s)?,
        None => {
            let remembered = settings_path.as_deref().and_then(|p| ViewerSettings::load(p).ok());
            let [w, h] = remembered.flatten().unwrap_or_default().window_size;
            (w, h)
        }
    };
    let spec = a.scene.clone().unwrap_or_else(|| "cornell".to_string());
    let placeholders = a.placeholders;
    let loader: velvet_viewer::SceneLoader = Arc::new(move |spec: &str| {
        load(spec, size, &cache, placeholders).map_err(|e| format!("{e:#}").into())
    });
    let opts = ViewerOptions {
        size: a.size.is_some().then_some(size),
        adapter: a.adapter,
        renderer: a.renderer.options(a.seed),
        screenshot_after: a.screenshot_after,
        screenshot: a.screenshot,
        exit_after_screenshot: a.exit,
        screenshot_ui: a.screenshot_ui,
        settings_path,
        compare,
    };
    velvet_viewer::run(&spec, loader, opts)?;
    Ok(())
}
