//! The quality report: every metric of an SPMM against its BTF, the baselines, plots and image
//! strips, written to a folder as `report.md` (tables and links to the PNGs), `report.json`
//! (every number) and PNG files. Every file is written to a temporary file in the folder and
//! renamed, so an interrupted report never leaves a half-written file.

use std::fmt::Write as _;
use std::io::Write as _;
use std::path::Path;
use std::time::Instant;

use rayon::prelude::*;
use serde::Serialize;
use velvet_brdf::dir_from_theta_phi;
use velvet_btf::interp::BtfInterpolator;
use velvet_btf::{Btf, Sampling};

use crate::error::{Result, SpmmError};
use crate::fit::FitProgress;
use crate::model::Spmm;
use crate::quality::measure::{
    CapturedErrors, HeldOutErrors, Level, LevelError, Truth, captured_errors, check_compatible,
    held_out_errors, rebuild_generator,
};
use crate::quality::pca::{BASELINE_SCALAR_BYTES, Baseline, equal_bytes_baselines};
use crate::quality::plot::{ChartSpec, Series, bytes_label, encode_png, line_chart};
use crate::quality::strip::strip;
use crate::quality::{BaselineSummary, Compression, HeldOutSummary, ReportOptions, ReportSummary};

/// Write `bytes` to `path` through a temporary file in the same folder, renamed into place.
pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let prefix = format!(".{name}.");
    let mut builder = tempfile::Builder::new();
    builder.prefix(&prefix).suffix(".tmp");
    #[cfg(unix)]
    {
        // As `File::create` does: 0o666 less the process umask (the default would be 0o600).
        use std::os::unix::fs::PermissionsExt;
        builder.permissions(std::fs::Permissions::from_mode(0o666));
    }
    let mut tmp = builder.tempfile_in(dir).map_err(|e| SpmmError::io(dir, e))?;
    tmp.write_all(bytes).map_err(|e| SpmmError::io(path, e))?;
    tmp.as_file().sync_all().map_err(|e| SpmmError::io(path, e))?;
    tmp.persist(path).map_err(|e| SpmmError::io(path, e.error))?;
    Ok(())
}

/// Up to three (view, light) pairs showing different looks: both overhead; view at 45 degrees
/// facing a light at 45 degrees on the opposite side (mirror configuration); a grazing view at
/// 60 degrees with a light at 30 degrees from the side. Each is the nearest captured pair;
/// duplicates are dropped.
pub fn default_pairs(views: &Sampling, lights: &Sampling) -> Vec<(usize, usize)> {
    let d = |t: f32, p: f32| dir_from_theta_phi(t.to_radians(), p.to_radians());
    let wanted =
        [(d(0.0, 0.0), d(0.0, 0.0)), (d(45.0, 0.0), d(45.0, 180.0)), (d(60.0, 90.0), d(30.0, 0.0))];
    let mut out = Vec::new();
    for (v, l) in wanted {
        let p = (views.nearest(v), lights.nearest(l));
        if !out.contains(&p) {
            out.push(p);
        }
    }
    out
}

/// Bytes of the same `.spmm` file holding fewer residual components: with `k` components
/// every cluster stores `K - k` fewer basis vectors (with their scales, for snorm8) and every
/// texel the coefficients of `k` components only (one each for RGB components, three for
/// scalar ones, at [`crate::model::TexelPrecision::coefficient_bytes`]); the analytic part alone
/// also drops the means (section padding, at most 8 bytes a section, is ignored).
pub fn spmm_bytes_at(spmm: &Spmm, file_bytes: u64, level: Level) -> u64 {
    let bp = spmm.basis_precision();
    let clusters = spmm.n_clusters() as u64;
    let mean_bytes =
        clusters * (spmm.values_per_texel() as u64 * bp.bytes() as u64 + bp.scale_bytes() as u64);
    let vector_bytes =
        clusters * (spmm.component_len() as u64 * bp.bytes() as u64 + bp.scale_bytes() as u64);
    let k = spmm.components();
    let j = level.unwrap_or(0).min(k);
    let texel_bytes = |n: usize| {
        let a = spmm.residual_layout().coefficients_per_texel(n);
        spmm.texel_count() as u64 * spmm.texel_precision().coefficient_bytes(a) as u64
    };
    let dropped = (k - j) as u64 * vector_bytes + texel_bytes(k) - texel_bytes(j);
    let means = if level.is_none() { mean_bytes } else { 0 };
    file_bytes.saturating_sub(dropped + means)
}

fn level_name(l: Level) -> String {
    match l {
        None => "analytic only".into(),
        Some(k) => format!("{k}"),
    }
}

fn db(x: f64) -> String {
    if x.is_infinite() { "inf".into() } else { format!("{x:.2}") }
}

fn sci(x: f64) -> String {
    format!("{x:.3e}")
}

/// One image strip written.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct StripInfo {
    pub view: usize,
    pub light: usize,
    /// File name in the output folder.
    pub file: String,
    /// (theta, phi) of the view and light directions, degrees.
    pub view_deg: [f64; 2],
    pub light_deg: [f64; 2],
    pub exposure: f32,
    /// Top of the heat map scale and RMS difference of the image (linear units).
    pub max_diff: f32,
    pub rms_diff: f32,
}

/// A point of the SPMM's error-versus-bytes curve.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct SpmmPoint {
    /// None for the analytic part alone.
    pub components: Option<usize>,
    /// File bytes with that many components ([`spmm_bytes_at`]).
    pub bytes: u64,
    pub psnr_db: f64,
    pub rmse: f64,
}

/// Everything `report.json` holds.
#[derive(Debug, Serialize)]
struct ReportJson<'a> {
    summary: &'a ReportSummary,
    units: &'static str,
    btf: serde_json::Value,
    spmm: serde_json::Value,
    options: serde_json::Value,
    captured: &'a CapturedErrors,
    held_out: Option<&'a HeldOutErrors>,
    spmm_bytes_curve: &'a [SpmmPoint],
    pca: Option<&'a Baseline>,
    lpca: Option<&'a Baseline>,
    strips: &'a [StripInfo],
}

const UNITS: &str = "linear RGB reflectance times cosine; PSNR = 10 log10(peak^2 / MSE) dB with \
                     peak 1.0; the 8-bit view multiplies values by 255 (RMSE x 255, same PSNR \
                     with peak 255)";

/// Write the quality report of `spmm` (read from a file of `spmm_file_bytes` bytes) against
/// `btf` into `out_dir` (created if missing): `report.md`, `report.json`,
/// `error_vs_components.png`, `error_vs_bytes.png` (with baselines) and one
/// `strip_vVVV_lLLL.png` per (view, light) pair.
///
/// Held-out directions are tested when the BTF's metadata records the procedural generator's
/// parameters: the generator is rebuilt from them, checked against the stored values at
/// captured directions, and evaluated at fresh random directions. For other BTFs held-out
/// results are reported as unavailable (captured directions are all there is to compare).
pub fn report(
    btf: &Btf,
    spmm: &Spmm,
    spmm_file_bytes: u64,
    opts: &ReportOptions,
    out_dir: &Path,
    progress: &dyn FitProgress,
) -> Result<ReportSummary> {
    let generator = if opts.held_out > 0 { Some(rebuild_generator(btf)) } else { None };
    let truth_fn;
    let truth: std::result::Result<&Truth<'_>, String> = match &generator {
        None => Err("not requested (0 held-out samples)".into()),
        Some(Err(e)) => Err(e.clone()),
        Some(Ok(g)) => {
            truth_fn = |t: usize, wi: glam::Vec3, wo: glam::Vec3| g.evaluate(t, wi, wo);
            Ok(&truth_fn)
        }
    };
    run(btf, spmm, spmm_file_bytes, opts, out_dir, progress, truth)
}

/// [`report`] with the held-out truth given (or the reason there is none).
pub(crate) fn run(
    btf: &Btf,
    spmm: &Spmm,
    file_bytes: u64,
    opts: &ReportOptions,
    out_dir: &Path,
    progress: &dyn FitProgress,
    truth: std::result::Result<&Truth<'_>, String>,
) -> Result<ReportSummary> {
    let start = Instant::now();
    check_compatible(btf, spmm)?;
    if opts.texel_step == 0 {
        return Err(SpmmError::invalid("report: texel step must be at least 1"));
    }
    if file_bytes == 0 {
        return Err(SpmmError::invalid("report: the SPMM file size is 0 bytes"));
    }
    if let Some(e) = opts.exposure
        && !(e.is_finite() && e > 0.0)
    {
        return Err(SpmmError::invalid(format!("report: exposure {e} is not a positive number")));
    }
    let pairs = if opts.pairs.is_empty() {
        default_pairs(btf.views(), btf.lights())
    } else {
        opts.pairs.clone()
    };
    for &(v, l) in &pairs {
        if v >= btf.n_views() || l >= btf.n_lights() {
            return Err(SpmmError::invalid(format!(
                "report: pair (view {v}, light {l}) out of range ({} views, {} lights)",
                btf.n_views(),
                btf.n_lights()
            )));
        }
    }
    std::fs::create_dir_all(out_dir).map_err(|e| SpmmError::io(out_dir, e))?;
    let texels: Vec<usize> = (0..btf.texel_count()).step_by(opts.texel_step).collect();
    let kk = spmm.components();

    // Captured directions.
    let captured = captured_errors(btf, spmm, &texels, opts.solid_angle, progress)?;

    // Held-out directions.
    let mut held_out = None;
    let held_out_unavailable = match truth {
        Err(reason) => Some(reason),
        Ok(truth) => {
            let interp =
                BtfInterpolator::new(btf.views(), btf.lights(), opts.projection, opts.outside)?;
            let h = held_out_errors(btf, spmm, &interp, truth, opts.held_out, opts.seed, progress)?;
            let why = (!h.truth_check.ok).then(|| {
                format!(
                    "the generator rebuilt from the metadata does not reproduce the stored values \
                     (RMSE {:.3e} at {} captured samples); held-out numbers are kept in \
                     report.json only",
                    h.truth_check.rmse, h.truth_check.samples
                )
            });
            held_out = Some(h);
            why
        }
    };
    let held_out_ok = held_out.as_ref().filter(|_| held_out_unavailable.is_none());

    // Compression.
    let raw8 = btf.texel_count() as u64 * btf.values_per_texel() as u64;
    let payload = spmm.payload_bytes();
    let compression = Compression {
        file_bytes,
        payload_bytes: payload,
        raw8_bytes: raw8,
        f16_bytes: 2 * raw8,
        ratio_raw8: raw8 as f64 / file_bytes as f64,
        ratio_f16: 2.0 * raw8 as f64 / file_bytes as f64,
        payload_ratio_raw8: if payload == 0 { 0.0 } else { raw8 as f64 / payload as f64 },
    };

    // Baselines.
    let (pca, lpca) = if opts.baselines {
        let clusters = opts.lpca_clusters.unwrap_or(spmm.n_clusters()).max(1);
        let bopts =
            crate::quality::pca::BaselineOptions { seed: opts.seed, ..opts.baseline.clone() };
        progress.stage("baselines", 2);
        let done = std::sync::atomic::AtomicU64::new(0);
        let stage = |d: u64, _t: u64| {
            let prev = done.swap(d, std::sync::atomic::Ordering::Relaxed);
            progress.advance(d.saturating_sub(prev));
        };
        let (p, l) = equal_bytes_baselines(btf, &texels, file_bytes, clusters, &bopts, &stage)?;
        (Some(p), Some(l))
    } else {
        (None, None)
    };

    // SPMM points of the error-versus-bytes curve.
    let spmm_curve: Vec<SpmmPoint> = captured
        .levels
        .iter()
        .map(|l| SpmmPoint {
            components: l.components,
            bytes: spmm_bytes_at(spmm, file_bytes, l.components),
            psnr_db: l.psnr_db,
            rmse: l.rmse,
        })
        .collect();

    // Figures.
    progress.stage("figures", 2 + pairs.len() as u64);
    let mut files = Vec::new();
    let comp_png = components_chart(&captured, held_out_ok, kk)?;
    write_atomic(&out_dir.join("error_vs_components.png"), &comp_png)?;
    files.push("error_vs_components.png".to_string());
    progress.advance(1);
    let bytes_png = bytes_chart(&spmm_curve, pca.as_ref(), lpca.as_ref(), file_bytes)?;
    write_atomic(&out_dir.join("error_vs_bytes.png"), &bytes_png)?;
    files.push("error_vs_bytes.png".to_string());
    progress.advance(1);
    let mut strips = Vec::new();
    for &(v, l) in &pairs {
        let original = btf.image(v, l);
        let recon: Vec<[f32; 3]> = (0..btf.texel_count())
            .into_par_iter()
            .map(|t| spmm.eval_captured(t, v, l, Some(kk)))
            .collect();
        let deg = |s: &Sampling, i: usize| s.angles(i).map(|a| (a as f64).to_degrees());
        let (vd, ld) = (deg(btf.views(), v), deg(btf.lights(), l));
        let spmm_title = format!("SPMM ({kk} components)");
        let (img, st) = strip(
            &original,
            &recon,
            btf.width(),
            btf.height(),
            opts.exposure,
            ["original", &spmm_title, "|SPMM - original|"],
            &format!(
                "view {v} ({:.1}, {:.1} deg)  light {l} ({:.1}, {:.1} deg)",
                vd[0], vd[1], ld[0], ld[1]
            ),
        )?;
        let name = format!("strip_v{v:03}_l{l:03}.png");
        write_atomic(&out_dir.join(&name), &encode_png(&img)?)?;
        files.push(name.clone());
        strips.push(StripInfo {
            view: v,
            light: l,
            file: name,
            view_deg: vd,
            light_deg: ld,
            exposure: st.exposure,
            max_diff: st.max_diff,
            rms_diff: st.rms_diff,
        });
        progress.advance(1);
    }
    files.push("report.json".to_string());
    files.push("report.md".to_string());

    // Summary.
    let by = |f: fn(&LevelError) -> Option<f64>| -> Vec<(usize, f64)> {
        captured.levels.iter().filter_map(|l| Some((l.components?, f(l)?))).collect()
    };
    let analytic = captured.levels[0];
    let summarise = |b: &Baseline| BaselineSummary {
        clusters: b.clusters,
        components: b.components,
        bytes: b.bytes,
        rmse: b.rmse,
        psnr_db: b.psnr_db,
    };
    let mut summary = ReportSummary {
        material: btf.meta.material.clone(),
        texels_measured: texels.len(),
        components: kk,
        analytic_rmse: analytic.rmse,
        analytic_psnr_db: analytic.psnr_db,
        psnr_by_components: by(|l| Some(l.psnr_db)),
        rmse_by_components: by(|l| Some(l.rmse)),
        weighted_psnr_by_components: by(|l| l.weighted_psnr_db),
        held_out: held_out_ok.map(|h| {
            let full = h.spmm.last().copied().unwrap_or(h.spmm[0]);
            HeldOutSummary {
                samples: h.samples,
                spmm_psnr_db: full.psnr_db,
                spmm_rmse: full.rmse,
                spmm_analytic_psnr_db: h.spmm[0].psnr_db,
                table_psnr_db: h.table.psnr_db,
                table_rmse: h.table.rmse,
                reconstruction_psnr_db: h.reconstruction.psnr_db,
            }
        }),
        held_out_unavailable: held_out_unavailable.clone(),
        compression,
        pca: pca.as_ref().map(summarise),
        lpca: lpca.as_ref().map(summarise),
        files,
        seconds: 0.0,
    };
    summary.seconds = start.elapsed().as_secs_f64();

    let json = ReportJson {
        summary: &summary,
        units: UNITS,
        btf: serde_json::json!({
            "width": btf.width(),
            "height": btf.height(),
            "views": btf.n_views(),
            "lights": btf.n_lights(),
            "view_sampling": btf.views().kind().name(),
            "light_sampling": btf.lights().kind().name(),
            "storage": btf.storage().name(),
            "material": btf.meta.material,
            "source": btf.meta.source,
        }),
        spmm: serde_json::json!({
            "clusters": spmm.n_clusters(),
            "components": kk,
            "basis_precision": spmm.basis_precision().name(),
            "texel_precision": spmm.texel_precision().name(),
            "file_bytes": file_bytes,
            "payload_bytes": payload,
            "source": spmm.meta().source,
        }),
        options: serde_json::json!({
            "pairs": pairs,
            "held_out": opts.held_out,
            "seed": opts.seed,
            "baselines": opts.baselines,
            "texel_step": opts.texel_step,
            "lpca_clusters": opts.lpca_clusters,
            "exposure": opts.exposure,
            "solid_angle": opts.solid_angle,
            "projection": opts.projection.name(),
            "outside": opts.outside.name(),
            "baseline": opts.baseline,
        }),
        captured: &captured,
        held_out: held_out.as_ref(),
        spmm_bytes_curve: &spmm_curve,
        pca: pca.as_ref(),
        lpca: lpca.as_ref(),
        strips: &strips,
    };
    let text = serde_json::to_string_pretty(&json)
        .map_err(|e| SpmmError::invalid(format!("report.json: {e}")))?;
    write_atomic(&out_dir.join("report.json"), text.as_bytes())?;
    let md = markdown(
        btf,
        spmm,
        opts,
        &summary,
        &captured,
        held_out.as_ref(),
        &spmm_curve,
        pca.as_ref(),
        lpca.as_ref(),
        &strips,
    );
    write_atomic(&out_dir.join("report.md"), md.as_bytes())?;
    Ok(summary)
}

fn components_chart(
    captured: &CapturedErrors,
    held_out: Option<&HeldOutErrors>,
    k: usize,
) -> Result<Vec<u8>> {
    let pts = |ls: &[LevelError], f: fn(&LevelError) -> Option<f64>| -> Vec<(f64, f64)> {
        ls.iter().filter_map(|l| Some((l.components? as f64, f(l)?))).collect()
    };
    let flat = |y: f64| vec![(0.0, y), (k.max(1) as f64, y)];
    let mut series = vec![
        Series {
            label: "SPMM, captured directions".into(),
            color: (31, 119, 180),
            points: pts(&captured.levels, |l| Some(l.psnr_db)),
            dashed: false,
        },
        Series {
            label: "analytic only, captured".into(),
            color: (127, 127, 127),
            points: flat(captured.levels[0].psnr_db),
            dashed: true,
        },
    ];
    if captured.levels[0].weighted_psnr_db.is_some() {
        series.push(Series {
            label: "SPMM, captured, solid-angle weighted".into(),
            color: (44, 160, 44),
            points: pts(&captured.levels, |l| l.weighted_psnr_db),
            dashed: false,
        });
    }
    if let Some(h) = held_out {
        series.push(Series {
            label: "SPMM, held-out directions".into(),
            color: (214, 39, 40),
            points: pts(&h.spmm, |l| Some(l.psnr_db)),
            dashed: false,
        });
        series.push(Series {
            label: "9-tap table interpolation, held-out".into(),
            color: (255, 127, 14),
            points: flat(h.table.psnr_db),
            dashed: true,
        });
    }
    let spec = ChartSpec {
        title: "PSNR vs residual components".into(),
        x_label: "residual components".into(),
        y_label: "PSNR (dB, peak 1.0 linear)".into(),
        log_x: false,
        size: (900, 560),
        legend_upper_left: false,
    };
    encode_png(&line_chart(&spec, &series, &|x| {
        if (x - x.round()).abs() < 1e-6 { format!("{}", x.round()) } else { String::new() }
    })?)
}

fn bytes_chart(
    spmm: &[SpmmPoint],
    pca: Option<&Baseline>,
    lpca: Option<&Baseline>,
    file_bytes: u64,
) -> Result<Vec<u8>> {
    let mut series = vec![Series {
        label: "SPMM (0, 1, 2, 4 ... components)".into(),
        color: (31, 119, 180),
        points: spmm
            .iter()
            .filter(|p| p.components.is_some())
            .map(|p| (p.bytes as f64, p.psnr_db))
            .collect(),
        dashed: false,
    }];
    let curve = |b: &Baseline| -> Vec<(f64, f64)> {
        // Leave out the mean-only point (0 components): it flattens the interesting range.
        b.curve.iter().skip(1).map(|p| (p.bytes as f64, p.psnr_db)).collect()
    };
    if let Some(b) = pca {
        series.push(Series {
            label: "PCA (f32)".into(),
            color: (255, 127, 14),
            points: curve(b),
            dashed: false,
        });
    }
    if let Some(b) = lpca {
        series.push(Series {
            label: format!("LPCA, {} clusters (f32)", b.clusters),
            color: (148, 103, 189),
            points: curve(b),
            dashed: false,
        });
    }
    let ys: Vec<f64> = series
        .iter()
        .flat_map(|s| s.points.iter().map(|p| p.1))
        .filter(|y| y.is_finite())
        .collect();
    if !ys.is_empty() {
        let (lo, hi) =
            ys.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |a, &y| (a.0.min(y), a.1.max(y)));
        series.push(Series {
            label: "SPMM file size".into(),
            color: (90, 90, 90),
            points: vec![(file_bytes as f64, lo), (file_bytes as f64, hi)],
            dashed: true,
        });
    }
    let spec = ChartSpec {
        title: "PSNR vs bytes".into(),
        x_label: "bytes (log scale)".into(),
        y_label: "PSNR (dB, peak 1.0 linear)".into(),
        log_x: true,
        size: (900, 560),
        legend_upper_left: true,
    };
    encode_png(&line_chart(&spec, &series, &|b| bytes_label(b))?)
}

#[expect(clippy::too_many_arguments, reason = "one argument per section of the report")]
fn markdown(
    btf: &Btf,
    spmm: &Spmm,
    opts: &ReportOptions,
    s: &ReportSummary,
    captured: &CapturedErrors,
    held_out: Option<&HeldOutErrors>,
    spmm_curve: &[SpmmPoint],
    pca: Option<&Baseline>,
    lpca: Option<&Baseline>,
    strips: &[StripInfo],
) -> String {
    let mut m = String::new();
    let name = if btf.meta.material.is_empty() { "BTF" } else { btf.meta.material.as_str() };
    let _ = writeln!(m, "# SPMM quality report: {name}\n");
    let _ = writeln!(
        m,
        "BTF: {} x {} texels, {} views x {} lights ({} / {}), {} storage, source `{}`.  ",
        btf.width(),
        btf.height(),
        btf.n_views(),
        btf.n_lights(),
        btf.views().kind().name(),
        btf.lights().kind().name(),
        btf.storage().name(),
        btf.meta.source
    );
    let _ = writeln!(
        m,
        "SPMM: {} clusters, {} {} residual components, residual bases in {}, {}, file {} \
         bytes.  ",
        spmm.n_clusters(),
        spmm.components(),
        spmm.residual_layout().name(),
        spmm.basis_precision().name(),
        spmm.texel_precision().describe(),
        s.compression.file_bytes
    );
    let _ = writeln!(
        m,
        "Measured on {} of {} texels (every {}), all captured directions and channels; {:.1} s.\n",
        captured.texels,
        btf.texel_count(),
        opts.texel_step,
        s.seconds
    );
    let _ = writeln!(
        m,
        "Units: {UNITS}. The measured BTF values range up to {:.4} (mean {:.4}).\n",
        captured.data_max, captured.data_mean
    );

    let c = &s.compression;
    let _ = writeln!(m, "## Compression\n");
    let _ = writeln!(m, "| representation | bytes | ratio |");
    let _ = writeln!(m, "| --- | ---: | ---: |");
    let _ = writeln!(m, "| raw BTF, 8-bit | {} | 1 |", c.raw8_bytes);
    let _ = writeln!(m, "| raw BTF, f16 | {} | 0.5 |", c.f16_bytes);
    let _ = writeln!(
        m,
        "| `.spmm` file | {} | {:.1} : 1 (f16: {:.1} : 1) |",
        c.file_bytes, c.ratio_raw8, c.ratio_f16
    );
    let _ = writeln!(
        m,
        "| SPMM payload (no metadata) | {} | {:.1} : 1 |\n",
        c.payload_bytes, c.payload_ratio_raw8
    );
    let _ = writeln!(m, "Ratios are raw bytes / compressed bytes.\n");

    let _ = writeln!(m, "## Captured directions\n");
    let weighted = captured.levels[0].weighted_psnr_db.is_some();
    let _ = write!(
        m,
        "| residual components | file bytes | RMSE | PSNR (dB) | RMSE (8-bit) | max abs error |"
    );
    if weighted {
        let _ = write!(m, " weighted RMSE | weighted PSNR (dB) |");
    }
    let _ = writeln!(m);
    let _ = write!(m, "| --- | ---: | ---: | ---: | ---: | ---: |");
    if weighted {
        let _ = write!(m, " ---: | ---: |");
    }
    let _ = writeln!(m);
    for (l, p) in captured.levels.iter().zip(spmm_curve) {
        let _ = write!(
            m,
            "| {} | {} | {} | {} | {:.3} | {} |",
            level_name(l.components),
            p.bytes,
            sci(l.rmse),
            db(l.psnr_db),
            l.rmse_8bit,
            sci(l.max_abs)
        );
        if let (Some(wr), Some(wp)) = (l.weighted_rmse, l.weighted_psnr_db) {
            let _ = write!(m, " {} | {} |", sci(wr), db(wp));
        }
        let _ = writeln!(m);
    }
    let _ = writeln!(
        m,
        "\n\"analytic only\" is the sum of the weighted lobes; a count k adds the cluster's \
         residual mean and its first k components. File bytes for fewer components are those of \
         the same file without the dropped basis vectors and coefficients."
    );
    if weighted {
        let _ = writeln!(
            m,
            "Weighted figures weigh each (view, light) value by the product of the two \
             directions' solid angles: a third of the area of the spherical Delaunay triangles \
             around each captured direction (the Delaunay triangulation of the parabolic \
             projection, which is the spherical one)."
        );
    }
    let _ = writeln!(m, "\n### Per cluster\n");
    let _ = writeln!(
        m,
        "| cluster | texels | RMSE analytic | PSNR analytic (dB) | RMSE all | PSNR all (dB) |"
    );
    let _ = writeln!(m, "| ---: | ---: | ---: | ---: | ---: | ---: |");
    for ce in &captured.clusters {
        let _ = writeln!(
            m,
            "| {} | {} | {} | {} | {} | {} |",
            ce.cluster,
            ce.texels,
            sci(ce.analytic.rmse),
            db(ce.analytic.psnr_db),
            sci(ce.full.rmse),
            db(ce.full.psnr_db)
        );
    }

    let _ = writeln!(m, "\n## Held-out directions\n");
    match (held_out, &s.held_out_unavailable) {
        (Some(h), None) => {
            let _ = writeln!(
                m,
                "{} random (texel, light, view) samples (seed {}) never fitted: texels uniform, \
                 directions uniform in solid angle up to {:.1} deg (lights) and {:.1} deg \
                 (views). Truth: the procedural generator rebuilt from the BTF's metadata, \
                 which reproduces the stored table at {} captured samples (RMSE {}).\n",
                h.samples,
                h.seed,
                h.max_theta_light_deg,
                h.max_theta_view_deg,
                h.truth_check.samples,
                sci(h.truth_check.rmse)
            );
            let _ = writeln!(m, "| model | RMSE | PSNR (dB) | max abs error |");
            let _ = writeln!(m, "| --- | ---: | ---: | ---: |");
            for l in &h.spmm {
                let _ = writeln!(
                    m,
                    "| SPMM, {} | {} | {} | {} |",
                    match l.components {
                        None => "analytic only".to_string(),
                        Some(1) => "1 component".to_string(),
                        Some(k) => format!("{k} components"),
                    },
                    sci(l.rmse),
                    db(l.psnr_db),
                    sci(l.max_abs)
                );
            }
            let _ = writeln!(
                m,
                "| raw table, 9-tap interpolation | {} | {} | {} |",
                sci(h.table.rmse),
                db(h.table.psnr_db),
                sci(h.table.max_abs)
            );
            let _ = writeln!(
                m,
                "| SPMM at the captured pairs, 9-tap interpolation | {} | {} | {} |",
                sci(h.reconstruction.rmse),
                db(h.reconstruction.psnr_db),
                sci(h.reconstruction.max_abs)
            );
            let _ = writeln!(
                m,
                "\nThe SPMM evaluates its lobes at the exact directions and interpolates its \
                 residual with the same 9 taps ({} projection, `{}` outside the hull). The last \
                 row interpolates the SPMM's own values (lobes and all components) at the \
                 captured pairs like the table: the difference to the SPMM row is what the \
                 lobes' shape between the captured directions gains (or costs), the difference \
                 to the table row what the compression costs there.",
                opts.projection.name(),
                opts.outside.name()
            );
        }
        (_, Some(why)) => {
            let _ = writeln!(m, "Unavailable: {why}.");
        }
        (None, None) => {
            let _ = writeln!(m, "Unavailable.");
        }
    }

    let _ = writeln!(m, "\n## Baselines at equal bytes\n");
    match (pca, lpca) {
        (Some(p), Some(l)) => {
            let _ = writeln!(
                m,
                "| method | clusters | components | bytes | ratio (8-bit) | RMSE | PSNR (dB) |"
            );
            let _ = writeln!(m, "| --- | ---: | ---: | ---: | ---: | ---: | ---: |");
            let full = captured.levels.last().unwrap_or(&captured.levels[0]);
            let _ = writeln!(
                m,
                "| SPMM | {} | {} | {} | {:.1} | {} | {} |",
                spmm.n_clusters(),
                spmm.components(),
                c.file_bytes,
                c.ratio_raw8,
                sci(full.rmse),
                db(full.psnr_db)
            );
            for b in [p, l] {
                let _ = writeln!(
                    m,
                    "| {} | {} | {} | {} | {:.1} | {} | {} |",
                    b.method.to_uppercase(),
                    b.clusters,
                    b.components,
                    b.bytes,
                    c.raw8_bytes as f64 / b.bytes.max(1) as f64,
                    sci(b.rmse),
                    db(b.psnr_db)
                );
            }
            let _ = writeln!(
                m,
                "\nPCA: texels as samples, ABRDFs ({} values) as dimensions; stored as a mean, K \
                 directions and K coefficients per texel. LPCA (Mueller et al. 2003): k-means \
                 clusters (k-means++ seeding, Lloyd iterations) on the texels' coordinates in the \
                 top {} global principal directions, then a mean and K directions per cluster, a \
                 one-byte cluster id and K coefficients per texel. All their numbers count as \
                 {}-byte f32; K is the count whose size is closest to the SPMM file. Both are \
                 fitted to and measured on the same texels as the SPMM (exact eigenvectors where \
                 a side of the data is at most 2048, else randomized subspace iteration, Halko et \
                 al. 2011, with {} power iterations).",
                btf.values_per_texel(),
                opts.baseline.kmeans_features,
                BASELINE_SCALAR_BYTES,
                opts.baseline.power_iterations
            );
        }
        _ => {
            let _ = writeln!(m, "Not computed.");
        }
    }

    let _ = writeln!(m, "\n## Plots\n");
    let _ = writeln!(m, "![PSNR vs residual components](error_vs_components.png)\n");
    let _ = writeln!(m, "![PSNR vs bytes](error_vs_bytes.png)\n");

    let _ = writeln!(m, "## Image strips\n");
    let _ = writeln!(
        m,
        "Original, SPMM with all components, and the per-texel RMS difference over the channels \
         (viridis, 0 to the maximum given). Tone mapping: exposure, then sRGB.\n"
    );
    for st in strips {
        let _ = writeln!(
            m,
            "### View {} ({:.1}, {:.1} deg), light {} ({:.1}, {:.1} deg)\n",
            st.view, st.view_deg[0], st.view_deg[1], st.light, st.light_deg[0], st.light_deg[1]
        );
        let _ = writeln!(m, "![strip]({})\n", st.file);
        let _ = writeln!(
            m,
            "Exposure {:.3}; RMS difference {}, heat map maximum {}.\n",
            st.exposure,
            sci(st.rms_diff as f64),
            sci(st.max_diff as f64)
        );
    }
    m
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fit::NoProgress;
    use crate::model::BasisPrecision;
    use crate::model::test_models::{random_spmm, small_sampling};
    use velvet_btf::{BtfMeta, Storage};

    /// A BTF equal to `spmm` with all components plus `delta` times a +-1 pattern, named.
    fn btf_of(spmm: &Spmm, delta: f32) -> Btf {
        let mut btf = crate::quality::measure::tests::btf_of(spmm, delta);
        btf.meta = BtfMeta { material: "test".into(), ..BtfMeta::default() };
        btf
    }

    #[test]
    fn truncated_file_sizes() {
        let spmm = random_spmm(
            1,
            4,
            3,
            small_sampling(3, 0.0),
            small_sampling(2, 0.5),
            2,
            4,
            BasisPrecision::F16,
        );
        // Per component: 2 clusters x 18 values x 2 bytes + 12 texels x 4 bytes = 120 bytes.
        assert_eq!(spmm_bytes_at(&spmm, 10_000, Some(4)), 10_000);
        assert_eq!(spmm_bytes_at(&spmm, 10_000, Some(1)), 10_000 - 3 * 120);
        assert_eq!(spmm_bytes_at(&spmm, 10_000, None), 10_000 - 4 * 120 - 72);
        assert_eq!(spmm_bytes_at(&spmm, 10, None), 0);
        // snorm8 bases and f16 texel data: 2 x (18 + 4) + 12 x 2 = 68 bytes per component,
        // and the same difference between the real files.
        let mut parts = spmm.into_parts();
        parts.basis_precision = BasisPrecision::Snorm8;
        parts.texel_precision = crate::model::TexelPrecision::F16;
        let small = Spmm::from_parts(parts.clone()).unwrap();
        assert_eq!(spmm_bytes_at(&small, 10_000, Some(1)), 10_000 - 3 * 68);
        assert_eq!(spmm_bytes_at(&small, 10_000, None), 10_000 - 4 * 68 - 44);
        for k in [1, 3] {
            let mut p = parts.clone();
            p.components = k;
            for c in &mut p.clusters {
                c.components.truncate(k * 18);
            }
            p.coefficients = p.coefficients.chunks_exact(4).flat_map(|a| a[..k].to_vec()).collect();
            let fewer = Spmm::from_parts(p).unwrap();
            let (full, less) = (small.payload_bytes(), fewer.payload_bytes());
            let estimate = spmm_bytes_at(&small, full, Some(k));
            // Within the section padding (at most 7 bytes in each of 3 sections).
            assert!(estimate.abs_diff(less) <= 21, "K {k}: {estimate} vs {less}");
        }
        // Scalar components: 2 x (6 + 4) + 12 x 3 x 2 = 92 bytes per component, against the
        // real files with fewer components.
        let mut scalar = parts.clone();
        scalar.residual_layout = crate::model::ResidualLayout::Scalar;
        for c in &mut scalar.clusters {
            c.components.truncate(4 * 6);
        }
        scalar.coefficients = (0..12 * 12).map(|i| (i % 7) as f32 * 0.1 - 0.3).collect();
        let scalar = Spmm::from_parts(scalar).unwrap();
        assert_eq!(spmm_bytes_at(&scalar, 10_000, Some(1)), 10_000 - 3 * 92);
        assert_eq!(spmm_bytes_at(&scalar, 10_000, None), 10_000 - 4 * 92 - 44);
        // The estimate against the real file of the same scalar model with k of its 4
        // components (6 values each, 12 coefficients a texel).
        let against_real_files = |full: &Spmm, what: &str| {
            for k in [0, 1, 3] {
                let mut p = full.clone().into_parts();
                p.components = k;
                for c in &mut p.clusters {
                    c.components.truncate(k * 6);
                }
                p.coefficients =
                    p.coefficients.chunks_exact(12).flat_map(|a| a[..3 * k].to_vec()).collect();
                let fewer = Spmm::from_parts(p).unwrap();
                let estimate = spmm_bytes_at(full, full.payload_bytes(), Some(k));
                let less = fewer.payload_bytes();
                assert!(estimate.abs_diff(less) <= 21, "{what} K {k}: {estimate} vs {less}");
            }
        };
        against_real_files(&scalar, "scalar");
        // 8-bit coefficients: 2 x (6 + 4) + 12 x 3 = 56 bytes per component, and each texel's
        // exponent byte goes with its last component; against the real files.
        let mut q8 = scalar.clone().into_parts();
        q8.texel_precision = crate::model::TexelPrecision::Q8;
        let q8 = Spmm::from_parts(q8).unwrap();
        assert_eq!(spmm_bytes_at(&q8, 10_000, Some(1)), 10_000 - 3 * 56);
        assert_eq!(spmm_bytes_at(&q8, 10_000, Some(0)), 10_000 - 4 * 56 - 12);
        assert_eq!(spmm_bytes_at(&q8, 10_000, None), 10_000 - 4 * 56 - 12 - 44);
        against_real_files(&q8, "q8");
    }

    #[test]
    fn default_pairs_are_distinct_captured_pairs() {
        let s = Sampling::ubo2003();
        let p = default_pairs(&s, &s);
        assert_eq!(p.len(), 3);
        assert_eq!(p[0], (0, 0));
        // 45 deg view at phi 0 is index 1 + 6 + 12 = 19; the light at phi 180 is 19 + 9.
        assert_eq!(p[1], (19, 28));
        let one = Sampling::from_angles(&[[0.0, 0.0]]).unwrap();
        assert_eq!(default_pairs(&one, &one), vec![(0, 0)]);
    }

    #[test]
    fn report_on_a_generated_btf_tests_held_out_directions() {
        use velvet_btf::generate::{GenerateOptions, MaterialKind, generate};
        let s = small_sampling(7, 0.4);
        let mut g = GenerateOptions {
            size: 4,
            views: s.clone(),
            lights: s.clone(),
            spp: 1,
            storage: Storage::F16,
            ..GenerateOptions::for_material(MaterialKind::Analytic)
        };
        g.analytic.model = velvet_brdf::LobeModel::BlinnPhong;
        g.analytic.params = [12.0, 0.0, 0.0];
        g.analytic.color = [0.6, 0.5, 0.4];
        let btf = generate(MaterialKind::Analytic, &g, &|_, _| {}).unwrap();
        let spmm = random_spmm(2, 4, 4, s.clone(), s, 2, 2, BasisPrecision::F32);
        let dir = tempfile::tempdir().unwrap();
        let opts = ReportOptions { held_out: 64, baselines: false, ..ReportOptions::default() };
        let sum = report(&btf, &spmm, 5000, &opts, dir.path(), &NoProgress).unwrap();
        assert_eq!(sum.held_out_unavailable, None);
        let h = sum.held_out.unwrap();
        assert_eq!(h.samples, 64);
        // The table of a smooth lobe interpolates it far better than a random model does.
        assert!(h.table_rmse < h.spmm_rmse, "{h:?}");
        let json: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.path().join("report.json")).unwrap())
                .unwrap();
        assert_eq!(json["held_out"]["truth_check"]["ok"], true);
        assert_eq!(json["summary"]["material"], "analytic");
    }

    #[test]
    fn report_on_a_tiny_synthetic_btf_writes_all_files() {
        let s = Sampling::ubo2003();
        let spmm = random_spmm(9, 6, 5, s.clone(), s.clone(), 3, 4, BasisPrecision::F16);
        let btf = btf_of(&spmm, 0.004);
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("nested").join("report");
        let opts = ReportOptions { held_out: 200, ..ReportOptions::default() };
        let interp = BtfInterpolator::new(&s, &s, opts.projection, opts.outside).unwrap();
        // Truth: the table's own 9-tap interpolation (it reproduces the table at captured
        // directions, so the truth check passes).
        let truth = |t: usize, wi: glam::Vec3, wo: glam::Vec3| btf.interpolate(&interp, t, wi, wo);
        let file_bytes = crate::format::to_bytes(&spmm).unwrap().len() as u64;
        let sum = run(&btf, &spmm, file_bytes, &opts, &out, &NoProgress, Ok(&truth)).unwrap();
        let lay = crate::quality::strip::strip_layout(6, 5);
        for f in &sum.files {
            let p = out.join(f);
            assert!(p.is_file(), "{f} missing");
            if f.ends_with(".png") {
                let img = image::open(&p).unwrap();
                let want =
                    if f.starts_with("strip_") { (lay.width, lay.height) } else { (900, 560) };
                assert_eq!((img.width(), img.height()), want, "{f}");
            }
        }
        assert_eq!(sum.files.iter().filter(|f| f.starts_with("strip_")).count(), 3);
        assert!(sum.files.contains(&"error_vs_bytes.png".to_string()));
        // Headline numbers: all components leave only the +-0.004 pattern (f16 basis rounding
        // is inside the model, so the BTF built from it matches it exactly).
        assert_eq!(sum.components, 4);
        assert_eq!(
            sum.psnr_by_components.iter().map(|p| p.0).collect::<Vec<_>>(),
            vec![0, 1, 2, 4]
        );
        let (_, rmse) = *sum.rmse_by_components.last().unwrap();
        assert!((rmse - 0.004).abs() < 1e-6, "{rmse}");
        assert!(sum.analytic_rmse > rmse);
        assert_eq!(sum.weighted_psnr_by_components.len(), 4);
        // Held-out against the table's own interpolation: the table is exact, the SPMM is not.
        let h = sum.held_out.expect("held-out result");
        assert_eq!(h.table_rmse, 0.0);
        assert!(h.spmm_rmse > 0.0);
        assert_eq!(sum.held_out_unavailable, None);
        // Compression against the raw 8-bit BTF: 30 texels x 81 x 81 x 3 bytes.
        assert_eq!(sum.compression.raw8_bytes, 30 * 81 * 81 * 3);
        assert!((sum.compression.ratio_raw8 - 590_490.0 / file_bytes as f64).abs() < 1e-9);
        let (p, l) = (sum.pca.unwrap(), sum.lpca.unwrap());
        let step = crate::quality::pca::pca_bytes(30, 19683, 1)
            - crate::quality::pca::pca_bytes(30, 19683, 0);
        assert!(p.bytes.abs_diff(file_bytes) <= step / 2, "{} vs {file_bytes}", p.bytes);
        assert_eq!(l.clusters, 3);
        // The JSON parses and carries the summary.
        let json: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap())
                .unwrap();
        assert_eq!(json["summary"]["components"], 4);
        assert!(json["captured"]["clusters"].as_array().unwrap().len() <= 3);
        let md = std::fs::read_to_string(out.join("report.md")).unwrap();
        assert!(md.contains("![PSNR vs bytes](error_vs_bytes.png)"));
        assert!(md.contains("strip_v000_l000.png"));
        // Without a generator the public entry point says held-out is unavailable.
        let quick = ReportOptions { baselines: false, held_out: 10, texel_step: 2, ..opts };
        let sum2 = report(&btf, &spmm, file_bytes, &quick, &out, &NoProgress).unwrap();
        assert!(sum2.held_out.is_none());
        assert!(
            sum2.held_out_unavailable.unwrap().contains("not made by the procedural generator")
        );
        assert_eq!(sum2.texels_measured, 15);
        assert!(sum2.pca.is_none());
        // Bad options are refused before anything is written.
        let bad = ReportOptions { pairs: vec![(81, 0)], ..ReportOptions::default() };
        assert!(report(&btf, &spmm, file_bytes, &bad, &out, &NoProgress).is_err());
        assert!(report(&btf, &spmm, 0, &ReportOptions::default(), &out, &NoProgress).is_err());
    }
}
