//! `velvet render`: a still image of a scene file or built-in scene, ray traced on the GPU.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use velvet_gpu::{ContextOptions, GpuContext, MaterialCache, PreparedScene, Renderer};

use crate::display::{parse_pair, write_image, write_png_rgba8};
use crate::scenes::{DemoArgs, DemoMaterials, RendererArgs, load_scene};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// A scene file (.toml) or a built-in scene: cornell, plane[:TILT_DEG], spheres[:N], drape.
    pub scene: String,
    /// Output PNG (tone mapped, sRGB).
    #[arg(short, long, default_value = "render.png")]
    pub output: PathBuf,
    /// Also write the linear radiance (before exposure and tone mapping) as OpenEXR.
    #[arg(long, value_name = "FILE")]
    pub exr: Option<PathBuf>,
    /// Image size WxH (default: the scene's; 512x512 for built-in scenes).
    #[arg(long, value_name = "WxH")]
    pub size: Option<String>,
    /// Frames to accumulate (default: the scene's).
    #[arg(long, value_name = "N")]
    pub frames: Option<u32>,
    /// Residual components to evaluate (default: all).
    #[arg(long, value_name = "K")]
    pub components: Option<u32>,
    /// Maximum number of specular bounces.
    #[arg(long, value_name = "N")]
    pub specular_depth: Option<u32>,
    /// Turn ambient occlusion off.
    #[arg(long)]
    pub no_ao: bool,
    /// Exposure in stops.
    #[arg(long)]
    pub exposure: Option<f32>,
    /// Use the first GPU adapter whose name contains NAME (see `velvet info --adapters`).
    #[arg(long, value_name = "NAME")]
    pub adapter: Option<String>,
    /// Built-in scenes: keep the Lambertian placeholder materials instead of the demo SPMMs.
    #[arg(long, conflicts_with = "raw_btf")]
    pub placeholders: bool,
    /// Built-in scenes: render the raw generated BTFs (the ground truth) instead of their SPMMs.
    #[arg(long)]
    pub raw_btf: bool,
    #[command(flatten)]
    pub demo: DemoArgs,
    #[command(flatten)]
    pub renderer: RendererArgs,
    /// Random seed of the sample sequences.
    #[arg(long, default_value_t = 1)]
    pub seed: u32,
}

/// Parses `WxH`.
pub fn parse_size(s: &str) -> Result<(u32, u32)> {
    let (w, h) = parse_pair::<u32>(&s.replace(['x', 'X'], ","), "--size")?;
    if !(1..=16384).contains(&w) || !(1..=16384).contains(&h) {
        bail!("--size {s}: each side must be 1..=16384");
    }
    Ok((w, h))
}

/// A GPU context, with the adapter shown on stderr.
pub fn gpu(adapter: Option<String>) -> Result<GpuContext> {
    let ctx = GpuContext::new(&ContextOptions { adapter, ..Default::default() })?;
    eprintln!("adapter: {}", ctx.describe());
    Ok(ctx)
}

pub fn run(a: Args) -> Result<()> {
    let cache = a.demo.cache();
    let mut defaults = velvet_scene::RenderSettings::default();
    if let Some(s) = &a.size {
        (defaults.width, defaults.height) = parse_size(s)?;
    }
    let which = if a.placeholders {
        DemoMaterials::Placeholders
    } else if a.raw_btf {
        DemoMaterials::RawBtf
    } else {
        DemoMaterials::Spmm
    };
    let (mut scene, _) = load_scene(&a.scene, defaults, &cache, which)?;
    let r = &mut scene.render;
    if let Some(s) = &a.size {
        (r.width, r.height) = parse_size(s)?;
    }
    if let Some(f) = a.frames {
        r.frames = f;
    }
    if let Some(k) = a.components {
        r.residual_components = Some(k);
    }
    if let Some(d) = a.specular_depth {
        r.specular_depth = d;
    }
    if a.no_ao {
        r.ambient_occlusion = false;
    }
    if let Some(e) = a.exposure {
        r.exposure = e;
    }
    r.validate()?;
    let settings = *r;
    let ctx = gpu(a.adapter.clone())?;
    let t0 = Instant::now();
    let prepared = PreparedScene::new(scene, &mut MaterialCache::new())?;
    let mut renderer = Renderer::for_scene(&ctx, &prepared, a.renderer.options(a.seed))?;
    let setup = t0.elapsed();
    let times = renderer.render(settings.frames, ctx.timestamps)?;
    let rgba = renderer.read_rgba8()?;
    write_png_rgba8(&a.output, settings.width, settings.height, &rgba)?;
    if let Some(exr) = &a.exr {
        let lin = renderer.read_linear()?;
        write_image(exr, settings.width, settings.height, &lin, 1.0)
            .with_context(|| format!("cannot write {}", exr.display()))?;
    }
    let per_frame = times.wall.as_secs_f64() * 1e3 / settings.frames as f64;
    // A CPU adapter's timestamps (lavapipe) do not time the work: report wall clock only.
    let gpu_ms =
        if times.trace_ms.is_empty() || ctx.info.device_type == velvet_gpu::wgpu::DeviceType::Cpu {
            String::new()
        } else {
            let mut v = times.trace_ms.clone();
            v.sort_by(f64::total_cmp);
            format!(", GPU trace median {:.3} ms", v[v.len() / 2])
        };
    eprintln!(
        "{}x{}, {} frames in {:.2} s ({per_frame:.2} ms per frame{gpu_ms}; setup {:.2} s), \
         {} triangles, {} MiB of materials -> {}",
        settings.width,
        settings.height,
        settings.frames,
        times.wall.as_secs_f64(),
        setup.as_secs_f64(),
        prepared.geometry.triangles.len(),
        renderer.material_bytes() >> 20,
        a.output.display()
    );
    Ok(())
}
