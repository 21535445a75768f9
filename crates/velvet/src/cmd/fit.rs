//! `velvet fit`: BTF to SPMM.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, anyhow};
use velvet_spmm::fit::{FitOptions, fit};

use crate::progress::Stages;

#[derive(Debug, clap::Args)]
pub struct Args {
    /// The BTF to fit: a .vbtf or Bonn file / archive / folder.
    pub input: PathBuf,
    /// Output .spmm file.
    #[arg(short, long)]
    pub output: PathBuf,
    /// Texel clusters (1 to 256).
    #[arg(long)]
    pub clusters: Option<usize>,
    /// Most lobes per texel.
    #[arg(long)]
    pub max_lobes: Option<usize>,
    /// Residual PCA components kept per cluster.
    #[arg(long)]
    pub components: Option<usize>,
    /// Representative texels fully fitted per cluster.
    #[arg(long)]
    pub representatives: Option<usize>,
    /// Storage of the residual bases: f16, f32, u8sq (also `snorm8sq`: one signed byte per
    /// value on a square curve, fine near zero, and an f32 scale per basis vector) or u8 (also
    /// `snorm8`: the same bytes on a linear curve).
    #[arg(long, value_name = "f16|f32|u8sq|u8")]
    pub basis: Option<String>,
    /// Storage of the per-texel lobe weights and residual coefficients: q8 (f16 weights, and
    /// each texel's coefficients as 8-bit codes with one power-of-two scale), f16 or f32.
    #[arg(long, value_name = "q8|f16|f32")]
    pub texel_precision: Option<String>,
    /// Layout of the residual components: rgb (an RGB vector and one coefficient per texel
    /// each) or scalar (a vector shared by the three channels and three coefficients per texel
    /// each: a third of the basis bytes).
    #[arg(long, value_name = "rgb|scalar")]
    pub residual_layout: Option<String>,
    /// Narrowest lobe, as a fraction of the captured directions' spacing (default 0.5; 0: no
    /// bound). Lobes narrower than the sampling can pin down peak unseen between samples.
    #[arg(long, value_name = "FRACTION")]
    pub min_lobe_width: Option<f32>,
    /// Seed of every random choice.
    #[arg(long)]
    pub seed: Option<u64>,
    /// Every fitting setting as a JSON file (the `fit_params` that `velvet info --json` shows);
    /// the options above override it.
    #[arg(long, value_name = "FILE")]
    pub settings: Option<PathBuf>,
}

/// The fitting options the arguments ask for.
pub fn options(a: &Args) -> Result<FitOptions> {
    let mut o = match &a.settings {
        Some(p) => {
            let text = std::fs::read_to_string(p)
                .with_context(|| format!("cannot read {}", p.display()))?;
            serde_json::from_str(&text)
                .with_context(|| format!("{}: invalid settings", p.display()))?
        }
        None => FitOptions::default(),
    };
    if let Some(v) = a.clusters {
        o.clusters = v;
    }
    if let Some(v) = a.max_lobes {
        o.max_lobes = v;
    }
    if let Some(v) = a.components {
        o.components = v;
    }
    if let Some(v) = a.representatives {
        o.representatives = v;
    }
    if let Some(v) = a.seed {
        o.seed = v;
    }
    if let Some(v) = a.min_lobe_width {
        o.min_lobe_width = v;
    }
    if let Some(b) = &a.basis {
        o.basis_precision = b.parse().map_err(|e| anyhow!("--basis: {e}"))?;
    }
    if let Some(t) = &a.texel_precision {
        o.texel_precision = t.parse().map_err(|e| anyhow!("--texel-precision: {e}"))?;
    }
    if let Some(l) = &a.residual_layout {
        o.residual_layout = l.parse().map_err(|e| anyhow!("--residual-layout: {e}"))?;
    }
    o.validate()?;
    Ok(o)
}

pub fn run(a: Args) -> Result<()> {
    let opts = options(&a)?;
    let start = Instant::now();
    let btf = super::load_btf(&a.input)?;
    let load_s = start.elapsed().as_secs_f64();
    let stages = Stages::default();
    let mut spmm = fit(&btf, &opts, &stages)?;
    stages.finish();
    let fit_s = start.elapsed().as_secs_f64() - load_s;
    if let Some(name) = a.input.file_name() {
        spmm.meta_mut().source = name.to_string_lossy().into_owned();
    }
    drop(btf);
    velvet_spmm::format::write(&a.output, &spmm)
        .with_context(|| format!("cannot write {}", a.output.display()))?;
    let bytes = std::fs::metadata(&a.output).map(|m| m.len()).unwrap_or(0);
    let raw8 =
        spmm.texel_count() as u64 * spmm.views().len() as u64 * spmm.lights().len() as u64 * 3;
    eprint!(
        "{}: {} x {} texels, {} clusters, {} {} components ({} basis, {} texel data), {:.2} MB \
         (1:{:.0} against 8-bit)",
        a.output.display(),
        spmm.width(),
        spmm.height(),
        spmm.n_clusters(),
        spmm.components(),
        spmm.residual_layout().name(),
        spmm.basis_precision().name(),
        spmm.texel_precision().name(),
        bytes as f64 / 1e6,
        raw8 as f64 / bytes.max(1) as f64,
    );
    if let Some(s) = &spmm.meta().fit_stats {
        let peak = 1.0;
        eprint!(
            ", {:.2} lobes/texel, PSNR {:.2} dB ({:.2} dB analytic only)",
            s.mean_lobes,
            velvet_spmm::model::FitStats::psnr(s.rmse, peak),
            velvet_spmm::model::FitStats::psnr(s.rmse_analytic, peak)
        );
    }
    eprintln!(", fitted in {fit_s:.1} s (+{load_s:.1} s to read)");
    Ok(())
}
