//! PNG charts of the sweeps (frame time against lights, SPMMs, coverage, resolution,
//! components), drawn with the quality report's plotters line charts.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::Result;
use velvet_spmm::quality::plot::{ChartSpec, Series, encode_png, line_chart};

use crate::bench::output::write_atomic;
use crate::bench::record::Point;

/// Distinct line colours, 8-bit sRGB.
const COLORS: [(u8, u8, u8); 8] = [
    (31, 119, 180),
    (214, 39, 40),
    (44, 160, 44),
    (255, 127, 14),
    (148, 103, 189),
    (140, 86, 75),
    (227, 119, 194),
    (23, 190, 207),
];

/// Milliseconds, or microseconds when every value is below 1 ms (the chart's tick labels show
/// one decimal). Returns the scale factor and the unit.
fn unit(series: &[Series]) -> (f64, &'static str) {
    let max = series.iter().flat_map(|s| s.points.iter().map(|p| p.1)).fold(0.0, f64::max);
    if max < 1.0 { (1e3, "us") } else { (1.0, "ms") }
}

/// Which clock timed the points of `sweep`: "wall-clock" where any of them was timed by it.
fn clock(points: &[Point], sweep: &str) -> &'static str {
    let wall = points.iter().any(|p| p.sweep == sweep && p.timing == "wall-clock");
    if wall { "wall-clock" } else { "GPU" }
}

fn chart(
    dir: &Path,
    file: &str,
    title: &str,
    x_label: &str,
    log_x: bool,
    clock: &str,
    mut series: Vec<Series>,
) -> Result<Option<PathBuf>> {
    if series.iter().all(|s| s.points.is_empty()) {
        return Ok(None);
    }
    let (scale, unit) = unit(&series);
    for s in &mut series {
        for p in &mut s.points {
            p.1 *= scale;
        }
    }
    let spec = ChartSpec {
        title: title.into(),
        x_label: x_label.into(),
        y_label: format!("median {clock} time per frame ({unit})"),
        log_x,
        size: (800, 500),
        legend_upper_left: true,
    };
    let img = line_chart(&spec, &series, &|x| {
        if x >= 100.0 || x.fract() == 0.0 { format!("{x:.0}") } else { format!("{x:.2}") }
    })?;
    let path = dir.join(file);
    write_atomic(&path, &encode_png(&img)?)?;
    Ok(Some(path))
}

/// One series per group of the measured points of `sweep`, sorted by x.
fn grouped(
    points: &[Point],
    sweep: &str,
    label: impl Fn(&Point) -> Option<String>,
    x: impl Fn(&Point) -> Option<f64>,
) -> Vec<Series> {
    let mut groups: BTreeMap<String, Vec<(f64, f64)>> = BTreeMap::new();
    for p in points.iter().filter(|p| p.sweep == sweep) {
        if let (Some(l), Some(x), Some(t)) = (label(p), x(p), p.median_ms()) {
            groups.entry(l).or_default().push((x, t));
        }
    }
    groups
        .into_iter()
        .enumerate()
        .map(|(i, (label, mut points))| {
            points.sort_by(|a, b| a.0.total_cmp(&b.0));
            Series { label, color: COLORS[i % COLORS.len()], points, dashed: false }
        })
        .collect()
}

fn param(p: &Point, key: &str) -> Option<f64> {
    p.params.get(key).and_then(serde_json::Value::as_f64)
}

fn size(p: &Point) -> String {
    format!("{}x{}", p.width, p.height)
}

/// Writes the charts of the sweeps present in `points` into `dir`; returns their paths.
pub fn write_plots(dir: &Path, points: &[Point]) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    let lights = grouped(
        points,
        "lights",
        |p| Some(format!("{} {}", p.scene, size(p))),
        |p| param(p, "lights"),
    );
    out.extend(chart(
        dir,
        "lights.png",
        "Frame time vs point lights",
        "point lights",
        false,
        clock(points, "lights"),
        lights,
    )?);
    let spmms = grouped(
        points,
        "spmms",
        |p| Some(format!("{} {}", p.params.get("variant")?.as_str()?, size(p))),
        |p| param(p, "spmms"),
    );
    out.extend(chart(
        dir,
        "spmms.png",
        "Frame time vs distinct SPMMs (constant coverage)",
        "SPMMs (distinct: the same 16 spheres; cycle, same, lambert: N spheres)",
        false,
        clock(points, "spmms"),
        spmms,
    )?);
    let coverage = grouped(
        points,
        "coverage",
        |p| Some(size(p)),
        |p| p.extra.get("measured_coverage").or(p.extra.get("nominal_coverage")).map(|c| 100.0 * c),
    );
    out.extend(chart(
        dir,
        "coverage.png",
        "Frame time vs SPMM coverage",
        "pixels whose primary ray hits an SPMM (%)",
        false,
        clock(points, "coverage"),
        coverage,
    )?);
    let resolution = grouped(
        points,
        "resolution",
        |p| Some(p.scene.clone()),
        |p| p.extra.get("megapixels").copied(),
    );
    out.extend(chart(
        dir,
        "resolution.png",
        "Frame time vs resolution",
        "megapixels",
        true,
        clock(points, "resolution"),
        resolution,
    )?);
    let mut components = grouped(
        points,
        "components",
        |p| Some(format!("{} {}", p.scene, size(p))),
        |p| param(p, "components"),
    );
    // The analytic-only points as dashed levels across the component range.
    let levels: Vec<Series> = components
        .iter()
        .filter_map(|s| {
            let (lo, hi) = (s.points.first()?.0, s.points.last()?.0);
            let off = points.iter().find(|p| {
                p.sweep == "components"
                    && format!("{} {}", p.scene, size(p)) == s.label
                    && p.params.get("components").and_then(|v| v.as_str()) == Some("off")
            })?;
            let t = off.median_ms()?;
            Some(Series {
                label: format!("{} analytic only", s.label),
                color: s.color,
                points: vec![(lo, t), (hi.max(lo + 1.0), t)],
                dashed: true,
            })
        })
        .collect();
    components.extend(levels);
    out.extend(chart(
        dir,
        "components.png",
        "Frame time vs residual components",
        "residual components K",
        false,
        clock(points, "components"),
        components,
    )?);
    Ok(out)
}
