//! `velvet bench --compare A.json B.json`: B against A point by point.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context, Result};

use crate::bench::output::sig;
use crate::bench::record::{Point, Record};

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
