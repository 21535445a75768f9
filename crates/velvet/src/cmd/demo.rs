//! `velvet demo`: build the Cornell-box materials (cached) and show each beside its SPMM.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result};
use velvet_btf::Btf;
use velvet_btf::generate::{GenerateOptions, MaterialKind, generate};
use velvet_spmm::fit::{FitOptions, fit};
use velvet_spmm::model::Spmm;
use velvet_spmm::quality::ReportSummary;

use crate::display::{DEFAULT_EXPOSURE, contact_sheet, write_image};
use crate::progress::{Callback, Stages};

/// The materials of the paper's Cornell box (Figure 3): wool spheres; corduroy, wallpaper and
/// floor-tile walls.
pub const DEMO_MATERIALS: [MaterialKind; 4] =
    [MaterialKind::Wool, MaterialKind::Corduroy, MaterialKind::Wallpaper, MaterialKind::FloorTile];

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Output image: the Cornell box ray traced with the demo SPMMs.
    #[arg(short, long, default_value = "demo.png")]
    pub output: PathBuf,
    /// Also write a sheet of every material beside its SPMM (three lighting set-ups each).
    #[arg(long, value_name = "FILE", default_value = "demo-materials.png")]
    pub sheet: PathBuf,
    /// Image size WxH of the render.
    #[arg(long, value_name = "WxH", default_value = "512x512")]
    pub image_size: String,
    /// Frames to accumulate (default: 16 on a CPU adapter such as lavapipe, 256 on a GPU).
    #[arg(long, value_name = "N")]
    pub frames: Option<u32>,
    /// Use the first GPU adapter whose name contains NAME.
    #[arg(long, value_name = "NAME")]
    pub adapter: Option<String>,
    /// Texels per side of the demo materials.
    #[arg(long, default_value_t = 64)]
    pub size: u32,
    /// Cache folder for the generated and fitted materials (default: $VELVET_CACHE, else
    /// $XDG_CACHE_HOME/velvet, else ~/.cache/velvet).
    #[arg(long)]
    pub cache: Option<PathBuf>,
    /// Rebuild the materials even if the cache has them.
    #[arg(long)]
    pub rebuild: bool,
}

/// The cache folder Velvet uses by default.
pub fn default_cache_dir() -> PathBuf {
    if let Some(p) = std::env::var_os("VELVET_CACHE").filter(|p| !p.is_empty()) {
        return PathBuf::from(p);
    }
    if let Some(p) = std::env::var_os("XDG_CACHE_HOME").filter(|p| !p.is_empty()) {
        return PathBuf::from(p).join("velvet");
    }
    match std::env::var_os("HOME").filter(|p| !p.is_empty()) {
        Some(h) => PathBuf::from(h).join(".cache").join("velvet"),
        None => std::env::temp_dir().join("velvet-cache"),
    }
}

/// The cache paths of one demo material: its BTF and its SPMM. The file names carry what
/// determines their content, so changed settings never reuse a stale file.
pub fn demo_paths(kind: MaterialKind, size: u32, cache: &Path) -> (PathBuf, PathBuf) {
    let gen_opts = GenerateOptions { size, ..GenerateOptions::for_material(kind) };
    let fit_opts = FitOptions::default();
    let stem = format!("{}-{size}-spp{}-seed{}", kind.name(), gen_opts.spp, gen_opts.seed);
    let btf_path = cache.join(format!("{stem}.vbtf"));
    // The checksum of the fitting settings and the fitter's revision in the name: a fitter
    // with other defaults, new settings or a changed stage fits anew instead of reusing an
    // SPMM made by the old one.
    let settings = format!(
        "{} r{}",
        serde_json::to_string(&fit_opts).expect("fit options serialise"),
        velvet_spmm::fit::REVISION
    );
    let spmm_path = cache.join(format!(
        "{stem}-c{}-k{}-f{:08x}.spmm",
        fit_opts.clusters,
        fit_opts.components,
        crc32fast::hash(settings.as_bytes())
    ));
    (btf_path, spmm_path)
}

/// Generate (or read from the cache) one demo BTF and its SPMM.
pub fn demo_material(
    kind: MaterialKind,
    size: u32,
    cache: &Path,
    rebuild: bool,
) -> Result<(Btf, Spmm)> {
    let gen_opts = GenerateOptions { size, ..GenerateOptions::for_material(kind) };
    let fit_opts = FitOptions::default();
    let (btf_path, spmm_path) = demo_paths(kind, size, cache);
    let btf = match (rebuild, velvet_btf::vbtf::read(&btf_path)) {
        (false, Ok(b)) => b,
        _ => {
            let cb = Callback::new(&format!("gen {}", kind.name()));
            let b = generate(kind, &gen_opts, &|d, t| cb.report(d, t))?;
            cb.finish();
            velvet_btf::vbtf::write(&btf_path, &b)?;
            b
        }
    };
    let spmm = match (rebuild, velvet_spmm::format::read(&spmm_path)) {
        (false, Ok(s)) => s,
        _ => {
            let stages = Stages::default();
            let mut s = fit(&btf, &fit_opts, &stages)?;
            stages.finish();
            s.meta_mut().source =
                btf_path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
            velvet_spmm::format::write(&spmm_path, &s)?;
            s
        }
    };
    Ok((btf, spmm))
}

/// A few lines of headline numbers of a report.
pub fn summary_text(s: &ReportSummary) -> String {
    let mut out = String::new();
    let psnrs: Vec<String> =
        s.psnr_by_components.iter().map(|(k, p)| format!("{k}: {p:.2}")).collect();
    out += &format!(
        "{}: PSNR (linear, peak 1) analytic only {:.2} dB; with components {} dB\n",
        if s.material.is_empty() { "material" } else { &s.material },
        s.analytic_psnr_db,
        psnrs.join(", ")
    );
    out += &format!(
        "compression 1:{:.0} against 8-bit, 1:{:.0} against f16 ({} bytes)\n",
        s.compression.ratio_raw8, s.compression.ratio_f16, s.compression.file_bytes
    );
    match (&s.held_out, &s.held_out_unavailable) {
        (Some(h), _) => {
            out += &format!(
                "held-out directions ({} samples): SPMM {:.2} dB, 9-tap table interpolation \
                 {:.2} dB, SPMM's captured values interpolated {:.2} dB\n",
                h.samples, h.spmm_psnr_db, h.table_psnr_db, h.reconstruction_psnr_db
            )
        }
        (None, Some(why)) => out += &format!("held-out directions: {why}\n"),
        (None, None) => {}
    }
    if let Some(b) = &s.pca {
        out += &format!("PCA at equal bytes ({} components): {:.2} dB\n", b.components, b.psnr_db);
    }
    if let Some(b) = &s.lpca {
        out += &format!(
            "LPCA at equal bytes ({} clusters x {} components): {:.2} dB\n",
            b.clusters, b.components, b.psnr_db
        );
    }
    out.trim_end().to_string()
}

pub fn run(a: Args) -> Result<()> {
    let start = Instant::now();
    let cache = a.cache.clone().unwrap_or_else(default_cache_dir);
    std::fs::create_dir_all(&cache)
        .with_context(|| format!("cannot create {}", cache.display()))?;
    eprintln!("demo materials in {}", cache.display());
    let mut tiles = Vec::new();
    let mut size = (0, 0);
    for kind in DEMO_MATERIALS {
        let (btf, spmm) = demo_material(kind, a.size, &cache, a.rebuild)
            .with_context(|| format!("cannot build the {} demo material", kind.name()))?;
        size = (btf.width(), btf.height());
        let pairs = super::export::default_pairs(&btf);
        // Per material: originals on one row, their SPMMs below, at three lighting set-ups.
        let chosen = [pairs[0], pairs[2], pairs[7]];
        let texels = spmm.texel_count();
        for &(l, v) in &chosen {
            tiles.push(btf.image(v, l));
        }
        for &(l, v) in &chosen {
            tiles
                .push((0..texels).map(|t| spmm.eval_captured(t, v, l, Some(usize::MAX))).collect());
        }
        match &spmm.meta().fit_stats {
            Some(s) => eprintln!(
                "{:>10}: {:.2} lobes/texel, PSNR {:.2} dB (analytic only {:.2} dB)",
                kind.name(),
                s.mean_lobes,
                velvet_spmm::model::FitStats::psnr(s.rmse, 1.0),
                velvet_spmm::model::FitStats::psnr(s.rmse_analytic, 1.0)
            ),
            None => eprintln!("{:>10}: fitted", kind.name()),
        }
    }
    let scale = (192 / size.0.max(size.1)).max(1);
    let (w, h, px) = contact_sheet(&tiles, size.0, size.1, 3, scale, 4);
    write_image(&a.sheet, w, h, &px, DEFAULT_EXPOSURE)?;
    eprintln!(
        "{}: each material as two rows (generated BTF above, its SPMM below): light at 0 and \
         60 degrees seen from above, light at 75 degrees seen from 45 degrees",
        a.sheet.display(),
    );
    render_cornell(&a, &cache)?;
    eprintln!("demo done in {:.1} s", start.elapsed().as_secs_f64());
    Ok(())
}

/// Ray traces the paper's Cornell box (Figure 3) with the demo SPMMs into `a.output`.
fn render_cornell(a: &Args, cache: &Path) -> Result<()> {
    use velvet_gpu::{MaterialCache, PreparedScene, Renderer, RendererOptions};
    let (width, height) = crate::cmd::render::parse_size(&a.image_size)?;
    let ctx = crate::cmd::render::gpu(a.adapter.clone())?;
    let frames = a.frames.unwrap_or(match ctx.info.device_type {
        velvet_gpu::wgpu::DeviceType::Cpu => 16,
        _ => 256,
    });
    let render = velvet_scene::RenderSettings { width, height, frames, ..Default::default() };
    let demo = crate::scenes::DemoCache { dir: cache.to_path_buf(), size: a.size };
    let (scene, _) =
        crate::scenes::load_scene("cornell", render, &demo, crate::scenes::DemoMaterials::Spmm)?;
    let prepared = PreparedScene::new(scene, &mut MaterialCache::new())?;
    let mut renderer = Renderer::for_scene(&ctx, &prepared, RendererOptions::default())?;
    let t = Instant::now();
    let cb = Callback::new("render");
    let mut done = 0;
    while done < frames {
        let n = (frames - done).min(if ctx.info.device_type == velvet_gpu::wgpu::DeviceType::Cpu {
            1
        } else {
            velvet_gpu::MAX_BATCH
        });
        renderer.render(n, false)?;
        done += n;
        cb.report(done as u64, frames as u64);
    }
    cb.finish();
    let rgba = renderer.read_rgba8()?;
    crate::display::write_png_rgba8(&a.output, width, height, &rgba)?;
    eprintln!(
        "{}: the Cornell box with the demo SPMMs, {width}x{height}, {frames} frames in {:.1} s",
        a.output.display(),
        t.elapsed().as_secs_f64()
    );
    Ok(())
}
