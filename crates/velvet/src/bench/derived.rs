//! Figures derived from the points: light scaling, the spread over distinct SPMMs, the cost of
//! SPMM coverage.

use std::collections::BTreeMap;

use velvet_gpu::renderer::PAIR_LIGHTS_FROM;

use crate::bench::record::{CoverageFit, Derived, LightScaling, LightStep, Point, SpmmSpread};

fn param_u32(p: &Point, key: &str) -> Option<u32> {
    p.params.get(key).and_then(serde_json::Value::as_u64).map(|v| v as u32)
}

/// (x, median ms) of the measured points of `sweep`, grouped by `group`, sorted by x.
fn series<K: Ord>(
    points: &[Point],
    sweep: &str,
    group: impl Fn(&Point) -> Option<K>,
    x: impl Fn(&Point) -> Option<f64>,
) -> BTreeMap<K, Vec<(f64, f64)>> {
    let mut out: BTreeMap<K, Vec<(f64, f64)>> = BTreeMap::new();
    for p in points.iter().filter(|p| p.sweep == sweep) {
        if let (Some(k), Some(x), Some(t)) = (group(p), x(p), p.median_ms()) {
            out.entry(k).or_default().push((x, t));
        }
    }
    for v in out.values_mut() {
        v.sort_by(|a, b| a.0.total_cmp(&b.0));
    }
    out
}

/// Per scene and size: (T(n) - T(m)) / (n - m) / (T(1) - T(0)) for consecutive light counts
/// m < n from 1 on, and for m = `PAIR_LIGHTS_FROM` and the largest n. Needs the 0- and 1-light
/// points.
pub fn light_scaling(points: &[Point]) -> Vec<LightScaling> {
    let groups = series(
        points,
        "lights",
        |p| Some((p.scene.clone(), p.width, p.height)),
        |p| param_u32(p, "lights").map(f64::from),
    );
    let mut out = Vec::new();
    for ((scene, width, height), v) in groups {
        let at = |n: f64| v.iter().find(|(x, _)| *x == n).map(|(_, t)| *t);
        let (Some(t0), Some(t1)) = (at(0.0), at(1.0)) else { continue };
        let first = t1 - t0;
        let step = |(m, tm): (f64, f64), (n, tn): (f64, f64)| {
            let per = (tn - tm) / (n - m);
            LightStep {
                from: m as u32,
                to: n as u32,
                per_light_ms: per,
                ratio: (first > 0.0).then(|| per / first),
            }
        };
        let steps: Vec<LightStep> =
            v.windows(2).filter(|w| w[0].0 >= 1.0).map(|w| step(w[0], w[1])).collect();
        let paired = PAIR_LIGHTS_FROM as f64;
        let from_paired = match (at(paired), v.last()) {
            (Some(tp), Some(&last)) if last.0 > paired => Some(step((paired, tp), last)),
            _ => None,
        };
        let ratios: Vec<f64> = steps.iter().filter_map(|s| s.ratio).collect();
        let mean_ratio =
            (!ratios.is_empty()).then(|| ratios.iter().sum::<f64>() / ratios.len() as f64);
        out.push(LightScaling {
            scene,
            width,
            height,
            t0_ms: t0,
            t1_ms: t1,
            first_light_ms: first,
            steps,
            mean_ratio,
            from_paired,
        });
    }
    out
}

/// max over the points of |y / y(1) - 1| and the x where it is reached; `None` without a
/// positive y(1).
fn max_rel_dev(v: &[(f64, f64)]) -> Option<(f64, f64)> {
    let &(_, y1) = v.iter().find(|(x, _)| *x == 1.0)?;
    if y1 <= 0.0 {
        return None;
    }
    Some(
        v.iter()
            .map(|&(n, y)| (n, (y / y1 - 1.0).abs()))
            .fold((1.0, 0.0), |best, c| if c.1 > best.1 { c } else { best }),
    )
}

/// Per variant and size: max over N of |T(N) / T(1) - 1|, and of the SPMM shading time
/// S(N) = T(N) - T_lambert(N) where the lambert variant was measured at every N.
pub fn spmm_spread(points: &[Point]) -> Vec<SpmmSpread> {
    let groups = series(
        points,
        "spmms",
        |p| {
            let v = p.params.get("variant")?.as_str()?.to_string();
            Some((v, p.width, p.height))
        },
        |p| param_u32(p, "spmms").map(f64::from),
    );
    let mut out = Vec::new();
    for ((variant, width, height), v) in &groups {
        let Some((at, dev)) = max_rel_dev(v) else { continue };
        let t1 = v.iter().find(|(x, _)| *x == 1.0).map_or(0.0, |p| p.1);
        let shading = groups
            .get(&("lambert".to_string(), *width, *height))
            // The distinct variant keeps its spheres at every N: T itself is the figure.
            .filter(|_| variant != "lambert" && variant != "distinct")
            .and_then(|base| {
                let s: Option<Vec<(f64, f64)>> = v
                    .iter()
                    .map(|&(n, t)| base.iter().find(|b| b.0 == n).map(|b| (n, t - b.1)))
                    .collect();
                max_rel_dev(&s?)
            });
        out.push(SpmmSpread {
            variant: variant.clone(),
            width: *width,
            height: *height,
            t1_ms: t1,
            max_rel_dev: dev,
            at_spmms: at as u32,
            shading_max_rel_dev: shading.map(|s| s.1),
            shading_at_spmms: shading.map(|s| s.0 as u32),
        });
    }
    out
}

/// Per size: the least-squares line through (coverage, T), coverage measured where it was
/// (else nominal), as fractions.
pub fn coverage_fit(points: &[Point]) -> Vec<CoverageFit> {
    let groups = series(
        points,
        "coverage",
        |p| Some((p.width, p.height)),
        |p| p.extra.get("measured_coverage").or(p.extra.get("nominal_coverage")).copied(),
    );
    let mut out = Vec::new();
    for ((width, height), v) in groups {
        let n = v.len() as f64;
        if v.len() < 2 {
            continue;
        }
        let (mx, my) =
            (v.iter().map(|p| p.0).sum::<f64>() / n, v.iter().map(|p| p.1).sum::<f64>() / n);
        let sxx: f64 = v.iter().map(|p| (p.0 - mx).powi(2)).sum();
        if sxx <= 0.0 {
            continue;
        }
        let sxy: f64 = v.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
        let slope = sxy / sxx;
        out.push(CoverageFit { width, height, base_ms: my - slope * mx, full_coverage_ms: slope });
    }
    out
}

/// All derived figures.
pub fn derive(points: &[Point]) -> Derived {
    Derived {
        light_scaling: light_scaling(points),
        spmm_spread: spmm_spread(points),
        coverage: coverage_fit(points),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bench::record::Spread;
    use crate::bench::sweeps::Base;
    use serde_json::json;

    fn point(
        sweep: &'static str,
        scene: &str,
        params: &[(&str, serde_json::Value)],
        ms: f64,
    ) -> Point {
        let s = velvet_scene::RenderSettings {
            width: 8,
            height: 8,
            specular_depth: 0,
            ambient_occlusion: false,
            residual_components: None,
            ..Default::default()
        };
        Point {
            frames: 1,
            timing: "gpu-timestamps".into(),
            gpu_ms: Spread::of(&[ms]),
            ..Base::new(sweep, scene, String::new(), params).point(&s)
        }
    }

    #[test]
    fn light_scaling_of_a_linear_cost_is_one() {
        // T(n) = 2 + 0.5 n: every added light costs what the first did.
        let mut pts: Vec<Point> = [0u32, 1, 2, 4, 8, 16]
            .iter()
            .map(|&n| point("lights", "a", &[("lights", json!(n))], 2.0 + 0.5 * n as f64))
            .collect();
        // A second scene where lights after the first cost a quarter as much.
        for (n, t) in [(0u32, 1.0), (1, 3.0), (2, 3.5), (4, 4.5)] {
            pts.push(point("lights", "b", &[("lights", json!(n))], t));
        }
        pts.push(point("spmms", "a", &[("spmms", json!(1))], 1.0));
        let l = light_scaling(&pts);
        assert_eq!(l.len(), 2);
        assert_eq!(l[0].scene, "a");
        assert_eq!((l[0].t0_ms, l[0].first_light_ms), (2.0, 0.5));
        assert_eq!(l[0].steps.len(), 4);
        assert_eq!((l[0].steps[1].from, l[0].steps[1].to), (2, 4));
        for s in &l[0].steps {
            assert!((s.ratio.unwrap() - 1.0).abs() < 1e-12);
        }
        assert!((l[1].mean_ratio.unwrap() - 0.25).abs() < 1e-12);
        // From 4 lights to the most: scene a's 4 to 16; scene b stops at 4.
        assert_eq!(PAIR_LIGHTS_FROM, 4);
        let fp = l[0].from_paired.as_ref().unwrap();
        assert_eq!((fp.from, fp.to), (4, 16));
        assert!((fp.per_light_ms - 0.5).abs() < 1e-12 && (fp.ratio.unwrap() - 1.0).abs() < 1e-12);
        assert!(l[1].from_paired.is_none());
        // Without the 0-light point there is no figure.
        let no_zero = pts[1..].to_vec();
        assert!(light_scaling(&no_zero).iter().all(|l| l.scene != "a"));
    }

    #[test]
    fn spread_and_coverage_fit() {
        let mut pts = Vec::new();
        for (n, t) in [(1u32, 10.0), (2, 10.5), (4, 9.0), (8, 10.2)] {
            pts.push(point("spmms", "s", &[("spmms", json!(n)), ("variant", json!("cycle"))], t));
        }
        let s = spmm_spread(&pts);
        assert_eq!(s.len(), 1);
        assert!((s[0].max_rel_dev - 0.1).abs() < 1e-12);
        assert_eq!(s[0].at_spmms, 4);
        assert_eq!(s[0].shading_max_rel_dev, None);
        // With the Lambertian baseline: S = T - T_lambert = 2, 2.5, 1, 2.2.
        for (n, t) in [(1u32, 8.0), (2, 8.0), (4, 8.0), (8, 8.0)] {
            pts.push(point("spmms", "s", &[("spmms", json!(n)), ("variant", json!("lambert"))], t));
        }
        let s = spmm_spread(&pts);
        assert_eq!(s.len(), 2);
        let cycle = s.iter().find(|x| x.variant == "cycle").unwrap();
        assert!((cycle.shading_max_rel_dev.unwrap() - 0.5).abs() < 1e-12);
        assert_eq!(cycle.shading_at_spmms, Some(4));
        let lambert = s.iter().find(|x| x.variant == "lambert").unwrap();
        assert_eq!((lambert.max_rel_dev, lambert.shading_max_rel_dev), (0.0, None));
        for (f, t) in [(0.0, 1.0), (0.5, 2.0), (1.0, 3.0)] {
            let mut p = point("coverage", "plane", &[], t);
            p.extra.insert("measured_coverage".into(), f);
            pts.push(p);
        }
        let c = coverage_fit(&pts);
        assert_eq!(c.len(), 1);
        assert!((c[0].base_ms - 1.0).abs() < 1e-12 && (c[0].full_coverage_ms - 2.0).abs() < 1e-12);
        let d = derive(&pts);
        assert!(d.light_scaling.is_empty() && d.spmm_spread.len() == 2 && d.coverage.len() == 1);
    }
}
