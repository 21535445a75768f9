//! `velvet bench`: the GPU scalability benchmarks (see [`crate::bench`]).

use std::path::PathBuf;

use anyhow::{Result, bail};
use velvet_gpu::{ContextOptions, GpuContext};

use crate::bench::{self, LightLayout, Options, Sweep};
use crate::cmd::render::{gpu, parse_size};
use crate::scenes::{DemoArgs, RendererArgs};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// Sweeps, comma-separated: lights, spmms, coverage, resolution, components, features,
    /// viewer, roofline, or all.
    #[arg(long, default_value = "all", value_name = "LIST")]
    pub sweep: String,
    /// Image sizes WxH of every sweep but resolution, comma-separated.
    #[arg(long, default_value = "512x512", value_name = "WxH[,WxH...]")]
    pub size: String,
    /// Timed frames per point.
    #[arg(long, default_value_t = 32, value_name = "N")]
    pub frames: u32,
    /// Untimed frames before each point.
    #[arg(long, default_value_t = 8, value_name = "N")]
    pub warmup: u32,
    /// Untimed frames continue until the GPU has rendered this long, milliseconds: a GPU
    /// comes out of the idle between points (pipeline builds, uploads) at low clocks and takes
    /// a while to reach its working ones. No warm-up at all with `--warmup 0`.
    #[arg(long, default_value_t = 200.0, value_name = "MS")]
    pub warmup_ms: f64,
    /// Then timed batches (of at least 8 frames) run until the medians of the last three lie
    /// within 3 % of their smallest, for at most this long, milliseconds; a point that does
    /// not settle is measured anyway and flagged (`settled: false` in the record). 0: none.
    #[arg(long, default_value_t = 2000.0, value_name = "MS")]
    pub settle_ms: f64,
    /// Frames per submission (one wall-clock sample each).
    #[arg(long, default_value_t = 8, value_name = "N")]
    pub batch: u32,
    /// Run all the sweeps this many times, one round after the other, and keep of each point
    /// the round with the smallest median frame time (GPU, else wall clock): on a GPU slowed at
    /// times, a disturbed stretch then costs one round's points, not the figures.
    #[arg(long, default_value_t = 1, value_name = "N")]
    pub rounds: u32,
    /// Use the first GPU adapter whose name contains NAME (see `velvet info --adapters`).
    #[arg(long, value_name = "NAME")]
    pub adapter: Option<String>,
    /// Output folder: bench.json, bench.csv and the charts.
    #[arg(short, long, default_value = "bench-out")]
    pub output: PathBuf,
    /// Lambertian placeholder materials instead of the demo SPMMs (quick tests).
    #[arg(long)]
    pub placeholders: bool,
    #[command(flatten)]
    pub demo: DemoArgs,
    #[command(flatten)]
    pub renderer: RendererArgs,
    /// Scenes of the lights and features sweeps: built-in names or scene files.
    #[arg(long, default_value = "cornell,plane,spheres:4,drape", value_name = "LIST")]
    pub scenes: String,
    /// Point-light counts of the lights sweep (include 0 and 1 for the scaling figure).
    #[arg(long, default_value = "0,1,2,4,8,16", value_name = "LIST")]
    pub lights: String,
    /// Where the lights sweep puts its lights: `key` (all on a small spiral around the scene's
    /// first light, so that every added light reaches about the same pixels as the first) or
    /// `scene` (around each of the scene's lights in turn).
    #[arg(long, default_value = "key", value_name = "key|scene")]
    pub light_layout: String,
    /// Sphere counts of the spmms sweep, 1..=16 (include 1 for the spread figure).
    #[arg(long, default_value = "1,2,4,8,16", value_name = "LIST")]
    pub spmms: String,
    /// Nominal SPMM coverages of the coverage sweep, percent.
    #[arg(long, default_value = "0,10,25,50,75,100", value_name = "LIST")]
    pub coverage: String,
    /// Image sizes of the resolution sweep.
    #[arg(
        long,
        default_value = "256x256,512x512,1024x1024,1920x1080,2560x1440,3840x2160",
        value_name = "LIST"
    )]
    pub resolutions: String,
    /// Streaming-read buffer of the roofline sweep, MiB (capped by the device's binding
    /// limit).
    #[arg(long, default_value_t = 1024, value_name = "MIB")]
    pub stream_mib: u64,
    /// Queries per dispatch of the roofline sweep's evaluation-kernel measurement.
    #[arg(long, default_value_t = 1 << 20, value_name = "N")]
    pub eval_queries: u32,
    /// Split the material heap into storage bindings of at most MIB MiB (default: the
    /// device's limit), to measure the multi-binding path.
    #[arg(long, value_name = "MIB")]
    pub max_binding_mib: Option<u64>,
    /// Compare two records instead of measuring: B / A point by point.
    #[arg(long, num_args = 2, value_names = ["A.json", "B.json"])]
    pub compare: Option<Vec<PathBuf>>,
    /// Draw the charts of a record (`bench.json`) into `--output` instead of measuring.
    #[arg(long, value_name = "RECORD.json", conflicts_with = "compare")]
    pub plot: Option<PathBuf>,
}

fn list<T: std::str::FromStr>(s: &str, what: &str) -> Result<Vec<T>> {
    let v: Vec<T> = s
        .split(',')
        .map(str::trim)
        .filter(|x| !x.is_empty())
        .map(|x| x.parse().map_err(|_| anyhow::anyhow!("{what}: `{x}` is not a valid value")))
        .collect::<Result<_>>()?;
    if v.is_empty() {
        bail!("{what}: the list is empty");
    }
    Ok(v)
}

fn sizes(s: &str, what: &str) -> Result<Vec<(u32, u32)>> {
    let v: Vec<(u32, u32)> =
        list::<String>(s, what)?.iter().map(|x| parse_size(x)).collect::<Result<_>>()?;
    Ok(v)
}

/// The benchmark options of `a`.
pub fn options(a: &Args) -> Result<Options> {
    if a.frames == 0 || a.batch == 0 || a.rounds == 0 {
        bail!("--frames, --batch and --rounds must be at least 1");
    }
    if a.rounds > 16 {
        bail!("--rounds: {} rounds is more than 16", a.rounds);
    }
    let spmm_counts: Vec<u32> = list(&a.spmms, "--spmms")?;
    if let Some(n) = spmm_counts.iter().find(|n| !(1..=16).contains(*n)) {
        bail!("--spmms: {n} is outside 1..=16");
    }
    let coverages: Vec<f64> = list(&a.coverage, "--coverage")?;
    if let Some(c) = coverages.iter().find(|c| !(0.0..=100.0).contains(*c)) {
        bail!("--coverage: {c} is outside 0..=100 percent");
    }
    let light_counts: Vec<u32> = list(&a.lights, "--lights")?;
    if let Some(n) = light_counts.iter().find(|n| **n > 1024) {
        bail!("--lights: {n} lights is more than 1024");
    }
    let light_layout = match a.light_layout.as_str() {
        "key" => LightLayout::Key,
        "scene" => LightLayout::Scene,
        other => bail!("--light-layout: `{other}` is neither `key` nor `scene`"),
    };
    Ok(Options {
        sweeps: Sweep::parse_list(&a.sweep)?,
        sizes: sizes(&a.size, "--size")?,
        frames: a.frames,
        warmup: a.warmup,
        warmup_ms: a.warmup_ms,
        settle_ms: a.settle_ms.max(0.0),
        batch: a.batch,
        rounds: a.rounds,
        scenes: list(&a.scenes, "--scenes")?,
        light_counts,
        light_layout,
        spmm_counts,
        coverages,
        resolutions: sizes(&a.resolutions, "--resolutions")?,
        placeholders: a.placeholders,
        demo: a.demo.cache(),
        renderer: a.renderer.options(1),
        stream_mib: a.stream_mib.max(1),
        eval_queries: a.eval_queries.clamp(1, 65_535 * 64),
        max_binding_mib: a.max_binding_mib,
        output: a.output.clone(),
    })
}

pub fn run(a: Args) -> Result<()> {
    if let Some(files) = &a.compare {
        return bench::compare::run(&files[0], &files[1]);
    }
    if let Some(record) = &a.plot {
        return bench::replot(record, &a.output);
    }
    let opts = options(&a)?;
    let ctx = match a.max_binding_mib {
        None => gpu(a.adapter.clone())?,
        Some(mib) => {
            if mib == 0 {
                bail!("--max-binding-mib must be at least 1");
            }
            let ctx = GpuContext::new(&ContextOptions {
                adapter: a.adapter.clone(),
                max_binding_bytes: Some(mib << 20),
            })?;
            eprintln!("adapter: {}", ctx.describe());
            ctx
        }
    };
    bench::run(&ctx, &opts)?;
    Ok(())
}
