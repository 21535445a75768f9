//! `velvet bench --compare A.json B.json`: B against A point by point.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context, Result};

use velvet_gpu::renderer::PAIR_LIGHTS_FROM;

use crate::bench::derived::light_scaling;
use crate::bench::output::sig;
use crate::bench::record::{LightScaling, Point, Record};

/// Reads a record written by `velvet bench`.
pub fn read_record(path: &Path) -> Result<Record> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    serde_json::from_str(&text)
        .with_context(|| format!("{} is not a velvet bench record", path.display()))
}

/// One matched point.
#[derive(Clone, Debug, PartialEq)]
pub struct Ratio {
    pub key: String,
    pub a_ms: Option<f64>,
    pub b_ms: Option<f64>,
    /// B / A of the median GPU milliseconds per frame.
    pub ms: Option<f64>,
    /// B / A of the rays per second.
    pub rays: Option<f64>,
}

/// B against A.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Comparison {
    pub ratios: Vec<Ratio>,
    /// Keys of points only A has, and only B has.
    pub only_a: Vec<String>,
    pub only_b: Vec<String>,
}

fn ratio(b: Option<f64>, a: Option<f64>) -> Option<f64> {
    match (a, b) {
        (Some(a), Some(b)) if a > 0.0 && a.is_finite() && b.is_finite() => Some(b / a),
        _ => None,
    }
}

/// Matches the points of `a` and `b` by [`Point::key`] (sweep, scene, parameters, size), in
/// A's order.
pub fn compare(a: &[Point], b: &[Point]) -> Comparison {
    let by_key: BTreeMap<String, &Point> = b.iter().map(|p| (p.key(), p)).collect();
    let a_keys: BTreeMap<String, ()> = a.iter().map(|p| (p.key(), ())).collect();
    let mut out = Comparison::default();
    for pa in a {
        let k = pa.key();
        match by_key.get(&k) {
            Some(pb) => out.ratios.push(Ratio {
                a_ms: pa.median_ms(),
                b_ms: pb.median_ms(),
                ms: ratio(pb.median_ms(), pa.median_ms()),
                rays: ratio(pb.rays_per_s, pa.rays_per_s),
                key: k,
            }),
            None => out.only_a.push(k),
        }
    }
    out.only_b = b.iter().map(Point::key).filter(|k| !a_keys.contains_key(k)).collect();
    out
}

/// Light scaling of one scene and size in A and B, derived again from each record's points
/// (so older records, written before a figure existed, give it too).
#[derive(Clone, Debug, PartialEq)]
pub struct ScalingRow {
    /// Scene and size.
    pub key: String,
    /// Mean of the steps' ratios (added light / first light), A then B.
    pub mean: [Option<f64>; 2],
    /// From `PAIR_LIGHTS_FROM` lights to the most in one step, A then B.
    pub from_paired: [Option<f64>; 2],
}

/// The light-scaling rows of `a` and `b`: every scene and size either has, in A's order, then
/// B's.
pub fn scaling_rows(a: &[Point], b: &[Point]) -> Vec<ScalingRow> {
    let (la, lb) = (light_scaling(a), light_scaling(b));
    let key = |l: &LightScaling| format!("{} {}x{}", l.scene, l.width, l.height);
    let mut rows: Vec<ScalingRow> = Vec::new();
    for (side, list) in [(0, &la), (1, &lb)] {
        for l in list {
            let k = key(l);
            let i = match rows.iter().position(|r| r.key == k) {
                Some(i) => i,
                None => {
                    rows.push(ScalingRow { key: k, mean: [None; 2], from_paired: [None; 2] });
                    rows.len() - 1
                }
            };
            rows[i].mean[side] = l.mean_ratio;
            rows[i].from_paired[side] = l.from_paired.as_ref().and_then(|s| s.ratio);
        }
    }
    rows
}

/// Prints the comparison of the records at `a` and `b`.
pub fn run(a_path: &Path, b_path: &Path) -> Result<()> {
    let (a, b) = (read_record(a_path)?, read_record(b_path)?);
    println!("A: {} ({}, {}, {})", a_path.display(), a.adapter.name, a.date_utc, commit(&a));
    println!("B: {} ({}, {}, {})", b_path.display(), b.adapter.name, b.date_utc, commit(&b));
    let c = compare(&a.points, &b.points);
    let opt = |x: Option<f64>, d: usize| x.map_or("-".to_string(), |v| sig(v, d));
    println!("\n{:<64} {:>10} {:>10} {:>9} {:>9}", "point", "A ms", "B ms", "B/A ms", "B/A rays/s");
    for r in &c.ratios {
        println!(
            "{:<64} {:>10} {:>10} {:>9} {:>9}",
            r.key,
            opt(r.a_ms, 4),
            opt(r.b_ms, 4),
            opt(r.ms, 3),
            opt(r.rays, 3)
        );
    }
    let logs: Vec<f64> = c.ratios.iter().filter_map(|r| r.ms).map(f64::ln).collect();
    if !logs.is_empty() {
        let g = (logs.iter().sum::<f64>() / logs.len() as f64).exp();
        println!("\n{} matched points; geometric mean B/A of GPU ms: {}", logs.len(), sig(g, 3));
    }
    let rows = scaling_rows(&a.points, &b.points);
    if !rows.is_empty() {
        println!(
            "\nlight scaling, added light / first light: the mean of the steps, and from \
             {PAIR_LIGHTS_FROM} lights to the most in one step"
        );
        let from = format!("from {PAIR_LIGHTS_FROM}");
        println!(
            "{:<32} {:>8} {:>8} {:>9} {:>9}",
            "scene",
            "A mean",
            "B mean",
            format!("A {from}"),
            format!("B {from}")
        );
        for r in &rows {
            println!(
                "{:<32} {:>8} {:>8} {:>9} {:>9}",
                r.key,
                opt(r.mean[0], 3),
                opt(r.mean[1], 3),
                opt(r.from_paired[0], 3),
                opt(r.from_paired[1], 3)
            );
        }
    }
    for (name, keys) in [("only in A", &c.only_a), ("only in B", &c.only_b)] {
        if !keys.is_empty() {
            println!("\nunmatched, {name}:");
            for k in keys {
                println!("  {k}");
            }
        }
    }
    Ok(())
}

fn commit(r: &Record) -> String {
    let short = |c: &str| c[..c.len().min(10)].to_string();
    let tree = match (&r.git_commit, r.git_dirty) {
        (Some(c), Some(true)) => format!("{} + changes", short(c)),
        (Some(c), _) => short(c),
        (None, _) => "no commit".into(),
    };
    match &r.build_commit {
        Some(b) if r.git_commit.as_deref() != Some(b.as_str()) => {
            format!("built at {}, run in {tree}", short(b))
        }
        _ => tree,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn light_scaling_is_derived_again_from_both_records() {
        // A record of the tree and one of the start tree, from the same H100 call: the rows
        // are what each record's own derived figures say, and old records get the step from
        // 4 lights too.
        let read = |name: &str| {
            let path = format!("{}/../../docs/bench/{name}.json", env!("CARGO_MANIFEST_DIR"));
            read_record(Path::new(&path)).unwrap()
        };
        let (a, b) = (read("h100-2026-12-24-tree-base-d"), read("h100-2026-12-24-tree-head-d"));
        let rows = scaling_rows(&a.points, &b.points);
        assert_eq!(rows.len(), 4);
        for (side, r) in [(0, &a), (1, &b)] {
            for l in &r.derived.light_scaling {
                let key = format!("{} {}x{}", l.scene, l.width, l.height);
                let row = rows.iter().find(|x| x.key == key).unwrap();
                // The records hold the medians to JSON's precision: the same to 1e-12.
                assert!((row.mean[side].unwrap() - l.mean_ratio.unwrap()).abs() < 1e-12, "{key}");
                let t = |n: u32| {
                    r.points
                        .iter()
                        .find(|p| {
                            p.sweep == "lights"
                                && p.scene == l.scene
                                && p.params.get("lights").and_then(|v| v.as_u64()) == Some(n as u64)
                        })
                        .and_then(Point::median_ms)
                        .unwrap()
                };
                let want = (t(16) - t(4)) / 12.0 / (t(1) - t(0));
                assert!((row.from_paired[side].unwrap() - want).abs() < 1e-12, "{key}");
            }
        }
        // A scene only one record has keeps the other side empty.
        let only_a: Vec<Point> = a.points.iter().filter(|p| p.scene == "plane").cloned().collect();
        let rows = scaling_rows(&only_a, &[]);
        assert_eq!(rows.len(), 1);
        assert!(rows[0].mean[0].is_some() && rows[0].mean[1].is_none());
    }

    #[test]
    fn commits_name_the_build_where_it_differs_from_the_tree() {
        let json = std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../docs/bench/h200-2026-12-13-a7a65f9.json"
        ))
        .unwrap();
        let mut r: Record = serde_json::from_str(&json).unwrap();
        // Records made before the build commit was kept read as None.
        assert_eq!(r.build_commit, None);
        assert_eq!(commit(&r), "7164984251 + changes");
        r.build_commit = Some("a7a65f9aaaaaaaaa".into());
        assert_eq!(commit(&r), "built at a7a65f9aaa, run in 7164984251 + changes");
        r.build_commit = r.git_commit.clone();
        assert_eq!(commit(&r), "7164984251 + changes");
    }
}
