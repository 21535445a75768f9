//! `velvet bench`: frame time against the number of point lights, of distinct SPMMs, of rays
//! that evaluate an SPMM (Silva & Santos 2012, Figures 4-5), image size, residual components
//! and shading features, plus roofline micro-benchmarks; on any adapter.
//!
//! Each point: warm-up frames, then timed batches until their medians settle ([`settled`]), then
//! timed frames submitted in batches. GPU time per frame comes
//! from timestamps around the frame pass (wall clock per batch where the adapter has none),
//! wall-clock time per frame is batch time / frames; one counting frame gives the rays and SPMM
//! evaluations, divided by the median GPU frame time for the rates.

pub mod compare;
pub mod derived;
pub mod output;
pub mod plots;
pub mod record;
pub mod roofline;
pub mod sweeps;

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use velvet_gpu::{GpuContext, RendererOptions};

use crate::scenes::DemoCache;
use record::{Adapter, Point, Record, Settings, Spread};

/// A sweep.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Sweep {
    Lights,
    Spmms,
    Coverage,
    Resolution,
    Components,
    Features,
    Viewer,
    Roofline,
}

impl Sweep {
    /// Every sweep, in the order `all` runs them.
    pub const ALL: [Sweep; 8] = [
        Sweep::Lights,
        Sweep::Spmms,
        Sweep::Coverage,
        Sweep::Resolution,
        Sweep::Components,
        Sweep::Features,
        Sweep::Viewer,
        Sweep::Roofline,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Sweep::Lights => "lights",
            Sweep::Spmms => "spmms",
            Sweep::Coverage => "coverage",
            Sweep::Resolution => "resolution",
            Sweep::Components => "components",
            Sweep::Features => "features",
            Sweep::Viewer => "viewer",
            Sweep::Roofline => "roofline",
        }
    }

    /// A comma-separated list of sweep names, or `all`.
    pub fn parse_list(s: &str) -> Result<Vec<Sweep>> {
        let mut out = Vec::new();
        for name in s.split(',').map(str::trim).filter(|n| !n.is_empty()) {
            if name == "all" {
                out.extend(Sweep::ALL);
                continue;
            }
            let Some(w) = Sweep::ALL.iter().find(|w| w.name() == name) else {
                let names: Vec<&str> = Sweep::ALL.iter().map(|w| w.name()).collect();
                bail!("--sweep: unknown sweep `{name}` (one of: {}, all)", names.join(", "));
            };
            out.push(*w);
        }
        if out.is_empty() {
            bail!("--sweep: no sweep named");
        }
        // Keep the first mention of each, in the canonical order.
        Ok(Sweep::ALL.iter().copied().filter(|w| out.contains(w)).collect())
    }
}

/// Where the lights sweep puts its n lights ([`sweeps::lights_around`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LightLayout {
    /// All around the scene's first (key) light: every added light reaches about the pixels
    /// the first one does, so each step measures what one more light of the same kind costs.
    Key,
    /// Around each of the scene's lights in turn (light j from light j mod e): the steps also
    /// measure how many pixels each scene light reaches.
    Scene,
}

impl LightLayout {
    pub fn name(self) -> &'static str {
        match self {
            LightLayout::Key => "key",
            LightLayout::Scene => "scene",
        }
    }
}

/// What to run.
#[derive(Clone, Debug)]
pub struct Options {
    pub sweeps: Vec<Sweep>,
    /// Image sizes of every sweep but `resolution`.
    pub sizes: Vec<(u32, u32)>,
    pub frames: u32,
    pub warmup: u32,
    /// Warm-up continues until this much wall time has passed, milliseconds.
    pub warmup_ms: f64,
    /// Then timed batches until their medians settle, for at most this long, milliseconds
    /// (0: none).
    pub settle_ms: f64,
    pub batch: u32,
    /// Rounds of all the sweeps ([`fastest_rounds`]).
    pub rounds: u32,
    pub scenes: Vec<String>,
    pub light_counts: Vec<u32>,
    pub light_layout: LightLayout,
    pub spmm_counts: Vec<u32>,
    /// Percent.
    pub coverages: Vec<f64>,
    pub resolutions: Vec<(u32, u32)>,
    pub placeholders: bool,
    pub demo: DemoCache,
    /// The renderers' options: GPU residual basis, the AO direction's taps, the frame tile
    /// (the seed 1 of `velvet render`'s default).
    pub renderer: RendererOptions,
    pub stream_mib: u64,
    pub eval_queries: u32,
    /// The heap's binding size cap, MiB, if lowered from the device's limit.
    pub max_binding_mib: Option<u64>,
    pub output: PathBuf,
}

/// Runs the sweeps on `ctx`, prints the table and writes the record, CSV and charts into
/// `opts.output`.
///
/// A CPU adapter's timestamps are not used: on Mesa lavapipe they came out hundreds to
/// thousands of times below the wall-clock frame time (they do not time the dispatches), so
/// there, as on adapters without timestamps, every time is wall clock.
/// Settling batches considered together ([`settled`]).
pub const SETTLE_BATCHES: usize = 3;
/// How far the last [`SETTLE_BATCHES`] batch medians may lie above their smallest.
pub const SETTLE_TOLERANCE: f64 = 0.03;
/// How far the last batch medians may lie above the fastest batch of the whole series.
pub const SETTLE_BEST_TOLERANCE: f64 = 0.10;
/// Fewest frames in a settling batch.
pub const SETTLE_MIN_BATCH: u32 = 8;

/// A timed series is disturbed ([`disturbed`]) where its interquartile range is more than
/// this fraction of its first quartile.
pub const DISTURBED_IQR: f64 = 0.25;
/// How many times a point whose timed frames are disturbed is timed again.
pub const RETIMES: u32 = 2;

/// Whether a point's frame times are of two speeds, as where the GPU runs slower for part of
/// the series (on a shared machine, for instance): its interquartile range over
/// [`DISTURBED_IQR`] of its first quartile (a steady series spreads by a few percent).
pub fn disturbed(s: &Spread) -> bool {
    s.relative_iqr() > DISTURBED_IQR
}

/// Whether a series of batch medians (milliseconds per frame, oldest first) has settled: its
/// last [`SETTLE_BATCHES`] lie within [`SETTLE_TOLERANCE`] of their smallest (a series still
/// falling, as while clocks ramp up, has not), and that smallest within
/// [`SETTLE_BEST_TOLERANCE`] of the fastest batch of the series (a slow stretch after fast
/// batches has not settled either).
pub fn settled(medians: &[f64]) -> bool {
    if medians.len() < SETTLE_BATCHES || medians.iter().any(|m| !(m.is_finite() && *m > 0.0)) {
        return false;
    }
    let last = &medians[medians.len() - SETTLE_BATCHES..];
    let lo = last.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = last.iter().copied().fold(0.0, f64::max);
    let best = medians.iter().copied().fold(f64::INFINITY, f64::min);
    hi <= lo * (1.0 + SETTLE_TOLERANCE) && lo <= best * (1.0 + SETTLE_BEST_TOLERANCE)
}

pub fn run(ctx: &GpuContext, opts: &Options) -> Result<Record> {
    std::fs::create_dir_all(&opts.output)
        .with_context(|| format!("cannot create {}", opts.output.display()))?;
    // The tree as the run starts (the closest this binary knows to what it was built from).
    let (git_commit, git_dirty) = output::git_state();
    let date_utc = output::now_utc();
    let mut ctx = ctx.clone();
    let mut note = None;
    if ctx.timestamps && ctx.info.device_type == velvet_gpu::wgpu::DeviceType::Cpu {
        ctx.timestamps = false;
        note = Some(format!(
            "{} is a CPU adapter, whose timestamps do not time the dispatches (on lavapipe they \
             read hundreds to thousands of times below the wall-clock frame time): every GPU \
             time is wall clock per batch of frames",
            ctx.info.name
        ));
    } else if !ctx.timestamps {
        note = Some(format!(
            "{} has no GPU timestamps: every GPU time is wall clock per batch of frames",
            ctx.info.name
        ));
    }
    let ctx = &ctx;
    let mut runner = sweeps::Runner::new(ctx, opts);
    if let Some(n) = note {
        eprintln!("note: {n}");
        runner.notes.push(n);
    }
    let mut roofline = None;
    let mut rounds = Vec::new();
    for round in 0..opts.rounds {
        if opts.rounds > 1 {
            eprintln!("round {} of {}", round + 1, opts.rounds);
        }
        output::print_header(ctx.timestamps);
        run_round(&mut runner, opts, &mut roofline)?;
        rounds.push(std::mem::take(&mut runner.points));
    }
    runner.points = fastest_rounds(rounds)?;
    // Each round says what its sweeps did: once is enough.
    let mut seen = std::collections::HashSet::new();
    runner.notes.retain(|n| seen.insert(n.clone()));
    if opts.rounds > 1 {
        runner.notes.push(format!(
            "--rounds {}: each point the round with the smallest median frame time (`round` \
             in its extra figures; `round_max_ratio` the slowest round's median over it)",
            opts.rounds
        ));
        eprintln!("each point's fastest of {} rounds:", opts.rounds);
        output::print_header(ctx.timestamps);
        for p in &runner.points {
            output::print_point(p);
        }
    }
    if opts.placeholders {
        runner.notes.push("--placeholders: Lambertian materials, no SPMM".into());
    }
    let derived = derived::derive(&runner.points);
    output::print_derived(&derived);
    if let Some(r) = &roofline {
        output::print_roofline(r);
    }
    let i = &ctx.info;
    let record = Record {
        velvet_version: env!("CARGO_PKG_VERSION").into(),
        git_commit,
        git_dirty,
        build_commit: Some(env!("VELVET_BUILD_COMMIT")).filter(|c| !c.is_empty()).map(String::from),
        date_utc,
        command_line: std::env::args().collect(),
        adapter: Adapter {
            name: i.name.clone(),
            backend: format!("{:?}", i.backend),
            device_type: format!("{:?}", i.device_type),
            driver: i.driver.clone(),
            driver_info: i.driver_info.clone(),
            timestamps: ctx.timestamps,
            max_storage_binding_bytes: ctx.max_binding_bytes(),
        },
        settings: Settings {
            sweeps: opts.sweeps.iter().map(|s| s.name().to_string()).collect(),
            sizes: opts.sizes.iter().map(|&(w, h)| [w, h]).collect(),
            frames: opts.frames,
            warmup: opts.warmup,
            warmup_ms: opts.warmup_ms,
            settle_ms: opts.settle_ms,
            batch: opts.batch,
            rounds: opts.rounds,
            scenes: opts.scenes.clone(),
            light_counts: opts.light_counts.clone(),
            light_layout: opts.light_layout.name().into(),
            spmm_counts: opts.spmm_counts.clone(),
            coverages: opts.coverages.clone(),
            resolutions: opts.resolutions.iter().map(|&(w, h)| [w, h]).collect(),
            placeholders: opts.placeholders,
            material_size: opts.demo.size,
            gpu_basis: opts.renderer.basis.name().into(),
            ao_taps: opts.renderer.ao_taps.name().into(),
            tile: opts.renderer.tile.name(),
            stream_mib: opts.stream_mib,
            eval_queries: opts.eval_queries,
            max_binding_mib: opts.max_binding_mib,
        },
        notes: runner.notes,
        points: runner.points,
        derived,
        roofline,
    };
    output::write_record(&opts.output, &record)?;
    let plots = plots::write_plots(&opts.output, &record.points)?;
    eprintln!(
        "wrote {} points to {} (bench.json, bench.csv{})",
        record.points.len(),
        opts.output.display(),
        plots
            .iter()
            .filter_map(|p| p.file_name().map(|n| format!(", {}", n.to_string_lossy())))
            .collect::<String>()
    );
    Ok(record)
}

/// Of each point, the round (one list of points per round, in the same order) whose median
/// GPU frame time (wall clock for a point without GPU times, as the viewer sweep's) is the
/// smallest, with `round` (1-based), `rounds` and `round_max_ratio` (the
/// slowest round's median over the kept one's) among its extra figures where there are several
/// rounds; a point no round measured is kept as the first round has it.
///
/// # Errors
/// When the rounds do not hold the same points in the same order.
pub fn fastest_rounds(rounds: Vec<Vec<Point>>) -> Result<Vec<Point>> {
    let n = rounds.len();
    let mut rounds = rounds.into_iter();
    let Some(first) = rounds.next() else { return Ok(Vec::new()) };
    let rest: Vec<Vec<Point>> = rounds.collect();
    if let Some(r) = rest.iter().position(|r| r.len() != first.len()) {
        bail!("round {} has {} points, round 1 {}", r + 2, rest[r].len(), first.len());
    }
    if rest.is_empty() {
        return Ok(first);
    }
    // Every round as long as the first: each yields its i-th point at step i.
    let mut rest: Vec<std::vec::IntoIter<Point>> = rest.into_iter().map(Vec::into_iter).collect();
    let median = |p: &Point| {
        p.gpu_ms.as_ref().or(p.wall_ms.as_ref()).map(|g| g.median).filter(|m| m.is_finite())
    };
    let mut out = Vec::with_capacity(first.len());
    for (i, p) in first.into_iter().enumerate() {
        let mut all = vec![p];
        for (r, round) in rest.iter_mut().enumerate() {
            let q = round.next().expect("the rounds have the same length (checked above)");
            let a = &all[0];
            if (&q.sweep, &q.scene, &q.label, q.width, q.height)
                != (&a.sweep, &a.scene, &a.label, a.width, a.height)
            {
                bail!(
                    "round {} differs from round 1 at point {}: {} {} {} against {} {} {}",
                    r + 2,
                    i + 1,
                    q.sweep,
                    q.scene,
                    q.label,
                    a.sweep,
                    a.scene,
                    a.label
                );
            }
            all.push(q);
        }
        let measured: Vec<(usize, f64)> =
            all.iter().enumerate().filter_map(|(k, p)| median(p).map(|m| (k, m))).collect();
        let Some(&(best, m)) = measured.iter().min_by(|a, b| a.1.total_cmp(&b.1)) else {
            out.push(all.swap_remove(0));
            continue;
        };
        let slowest = measured.iter().map(|x| x.1).fold(m, f64::max);
        let mut p = all.swap_remove(best);
        p.extra.insert("round".into(), (best + 1) as f64);
        p.extra.insert("rounds".into(), n as f64);
        if m > 0.0 {
            p.extra.insert("round_max_ratio".into(), slowest / m);
        }
        out.push(p);
    }
    Ok(out)
}

/// One round: every sweep of `opts` in turn, its points into `runner.points` (the roofline
/// sweep's figures into `roofline` in the first round; later rounds measure its points only).
fn run_round(
    runner: &mut sweeps::Runner<'_>,
    opts: &Options,
    roofline: &mut Option<record::Roofline>,
) -> Result<()> {
    for &sweep in &opts.sweeps {
        match sweep {
            Sweep::Resolution => runner.resolution()?,
            Sweep::Roofline => {
                let r = roofline::roofline(runner, opts.sizes[0])?;
                roofline.get_or_insert(r);
            }
            _ => {
                for &size in &opts.sizes {
                    match sweep {
                        Sweep::Lights => runner.lights(size)?,
                        Sweep::Spmms => runner.spmms(size)?,
                        Sweep::Coverage => runner.coverage(size)?,
                        Sweep::Components => runner.components(size)?,
                        Sweep::Features => runner.features(size)?,
                        Sweep::Viewer => runner.viewer(size)?,
                        Sweep::Resolution | Sweep::Roofline => unreachable!("handled above"),
                    }
                }
            }
        }
    }
    Ok(())
}

/// `velvet bench --plot RECORD.json -o DIR`: the charts of a record drawn again into `dir`
/// (created if missing), as the run that measured it drew them.
///
/// # Errors
/// When the record cannot be read or a chart cannot be written.
pub fn replot(record: &std::path::Path, dir: &std::path::Path) -> Result<()> {
    let r = compare::read_record(record)?;
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let plots = plots::write_plots(dir, &r.points)?;
    if plots.is_empty() {
        bail!("{} has no points of a charted sweep", record.display());
    }
    for p in &plots {
        eprintln!("wrote {}", p.display());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_point_keeps_its_fastest_round() {
        let s = velvet_scene::RenderSettings { width: 8, height: 8, ..Default::default() };
        let point = |label: &str, ms: Option<f64>| Point {
            gpu_ms: ms.and_then(|m| Spread::of(&[m])),
            ..sweeps::Base::new("lights", "a", label.into(), &[]).point(&s)
        };
        let one = |a, b, c| vec![point("x", a), point("y", b), point("z", c)];
        // A point timed by the wall clock alone (the viewer sweep) is compared by it.
        let wall = |ms: f64| Point { wall_ms: Spread::of(&[ms]), ..point("w", None) };
        let kept = fastest_rounds(vec![vec![wall(3.0)], vec![wall(2.0)]]).unwrap();
        assert_eq!(kept[0].extra["round"], 2.0);
        let rounds = vec![
            one(Some(2.0), Some(1.0), None),
            one(Some(1.0), Some(3.0), None),
            one(Some(4.0), Some(1.5), None),
        ];
        let kept = fastest_rounds(rounds).unwrap();
        let med = |p: &Point| p.gpu_ms.as_ref().map(|g| g.median);
        assert_eq!(kept.iter().map(med).collect::<Vec<_>>(), [Some(1.0), Some(1.0), None]);
        assert_eq!(kept[0].extra["round"], 2.0);
        assert_eq!(kept[0].extra["round_max_ratio"], 4.0);
        assert_eq!(kept[1].extra["round"], 1.0);
        assert_eq!(kept[1].extra["rounds"], 3.0);
        assert!(kept[2].extra.is_empty(), "a point no round measured");
        // One round: the points as they are.
        let single = fastest_rounds(vec![one(Some(2.0), None, None)]).unwrap();
        assert!(single[0].extra.is_empty());
        // Rounds that measured different points are an error, not a merge.
        let other = vec![point("x", Some(1.0)), point("w", Some(1.0)), point("z", None)];
        let e = fastest_rounds(vec![one(None, None, None), other]).unwrap_err().to_string();
        assert!(e.contains("round 2 differs from round 1 at point 2"), "{e}");
        let short = vec![point("x", Some(1.0))];
        let e = fastest_rounds(vec![one(None, None, None), short]).unwrap_err().to_string();
        assert!(e.contains("round 2 has 1 points, round 1 3"), "{e}");
    }

    #[test]
    fn a_series_of_two_speeds_is_disturbed() {
        let steady: Vec<f64> = (0..64).map(|i| 0.20 + 0.001 * (i % 7) as f64).collect();
        assert!(!disturbed(&Spread::of(&steady).unwrap()));
        // A third of the frames four times slower (the GPU slowed for part of the series).
        let two: Vec<f64> = (0..64).map(|i| if i % 3 == 0 { 0.8 } else { 0.2 }).collect();
        assert!(disturbed(&Spread::of(&two).unwrap()));
        // A few slow frames leave the quartiles alone.
        let spikes: Vec<f64> = (0..64).map(|i| if i % 16 == 0 { 0.8 } else { 0.2 }).collect();
        assert!(!disturbed(&Spread::of(&spikes).unwrap()));
        assert!(!disturbed(&Spread::of(&[0.0, 0.0, 1.0]).unwrap()));
    }

    #[test]
    fn a_series_settles_once_three_batches_agree_near_its_best() {
        assert!(!settled(&[]));
        assert!(!settled(&[1.0, 1.0]));
        assert!(settled(&[1.0, 1.0, 1.0]));
        // Within 3 % of the smallest of the three.
        assert!(settled(&[0.50, 0.51, 0.505]));
        assert!(!settled(&[0.50, 0.52, 0.505]));
        // Clocks ramping up: every batch faster than the last by more than the tolerance.
        assert!(!settled(&[2.0, 1.5, 1.1, 0.8, 0.6]));
        assert!(!settled(&[0.70, 0.66, 0.62, 0.58]));
        assert!(settled(&[2.0, 1.5, 1.1, 0.8, 0.6, 0.6, 0.61, 0.6]));
        // Noise: a lucky batch 5 % below the rest does not hold the series back.
        assert!(settled(&[0.95, 1.0, 1.01, 1.0]));
        // A slow stretch after a fast one: the last three agree, but far above the best.
        assert!(!settled(&[0.3, 0.3, 0.9, 0.9, 0.9]));
        assert!(settled(&[0.3, 0.3, 0.9, 0.9, 0.9, 0.3, 0.3, 0.3]));
        // Non-finite or zero medians never settle.
        assert!(!settled(&[1.0, f64::NAN, 1.0, 1.0]));
        assert!(!settled(&[0.0, 0.0, 0.0]));
    }
}
