//! The terminal table, the CSV and JSON files, and what a record says about where it was made.

use std::io::Write;
use std::path::Path;

use anyhow::{Context, Result};

use crate::bench::record::{Derived, LightStep, Point, Record, Roofline};
use crate::display::publish_permissions;

/// Writes `bytes` to `path` through a temporary file in the same folder, renamed into place.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let mut tmp = tempfile::Builder::new()
        .prefix(".velvet-")
        .tempfile_in(dir)
        .with_context(|| format!("cannot create a file in {}", dir.display()))?;
    tmp.write_all(bytes)
        .and_then(|()| tmp.flush())
        .with_context(|| format!("cannot write {}", path.display()))?;
    tmp.persist(path).with_context(|| format!("cannot write {}", path.display()))?;
    publish_permissions(path);
    Ok(())
}

/// A number in at most `digits` significant digits, plain notation (`0.000123`, `1234`).
pub fn sig(x: f64, digits: usize) -> String {
    if !x.is_finite() {
        return "-".into();
    }
    if x == 0.0 {
        return "0".into();
    }
    let mag = x.abs().log10().floor() as i32;
    let decimals = (digits as i32 - 1 - mag).max(0) as usize;
    format!("{x:.decimals$}")
}

/// A count per second in engineering units: `12.3 M`, `4.56 G`.
pub fn per_s(x: f64) -> String {
    let (v, u) = if x >= 1e9 {
        (x / 1e9, "G")
    } else if x >= 1e6 {
        (x / 1e6, "M")
    } else if x >= 1e3 {
        (x / 1e3, "k")
    } else {
        (x, "")
    };
    format!("{}{}{u}", sig(v, 3), if u.is_empty() { "" } else { " " })
}

/// The header of the table [`print_point`] prints rows of.
pub fn print_header(timestamps: bool) {
    println!(
        "{:<10} {:<12} {:<26} {:>9}  {:>24}  {:>9}  {:>10}  {:>12}",
        "sweep",
        "scene",
        "point",
        "size",
        if timestamps { "GPU ms: median [min-max]" } else { "wall ms: median [min-max]" },
        "wall ms",
        "rays/s",
        "SPMM evals/s"
    );
}

/// One row of the table.
pub fn print_point(p: &Point) {
    let size = format!("{}x{}", p.width, p.height);
    let head = format!("{:<10} {:<12} {:<26} {:>9}", p.sweep, p.scene, p.label, size);
    if let Some(why) = &p.skipped {
        println!("{head}  skipped: {why}");
        return;
    }
    let gpu = p.gpu_ms.as_ref().map_or("-".to_string(), |g| {
        format!("{} [{}-{}]", sig(g.median, 4), sig(g.min, 3), sig(g.max, 3))
    });
    let wall = p.wall_ms.as_ref().map_or("-".to_string(), |w| sig(w.median, 4));
    let rays = p.rays_per_s.map_or("-".to_string(), per_s);
    let evals = p.spmm_evals_per_s.map_or("-".to_string(), per_s);
    let mut extra = String::new();
    if let Some(c) = p.extra.get("measured_coverage") {
        extra = format!("  (SPMM on {:.1}% of pixels)", 100.0 * c);
    } else if let Some(g) = p.extra.get("gb_per_s") {
        extra = format!("  ({} GB/s)", sig(*g, 4));
    } else if let Some(g) = p.extra.get("gflop_per_s") {
        extra = format!("  ({} GFLOP/s)", sig(*g, 4));
    } else if p.sweep == "viewer" {
        extra = viewer_note(p);
    }
    println!("{head}  {gpu:>24}  {wall:>9}  {rays:>10}  {evals:>12}{extra}");
}

/// The viewer sweep's figures beyond the wall time per frame: frames per redraw, the ratio to
/// frames only, the interface's CPU and GPU time per frame, egui's passes run and skipped.
fn viewer_note(p: &Point) -> String {
    let get = |k: &str| p.extra.get(k).copied();
    let ms = |k: &str| get(k).map_or("-".to_string(), |v| sig(v, 3));
    let mut s =
        format!("  ({} frames/redraw", get("frames_per_redraw").map_or("-".into(), |v| sig(v, 3)));
    if let Some(r) = get("vs_frames_only") {
        s += &format!(
            "; x{} frames only; interface {} ms CPU, {} ms GPU per frame",
            sig(r, 3),
            ms("ui_cpu_ms_per_frame"),
            ms("ui_gpu_ms_per_frame")
        );
    }
    if let (Some(run), Some(skipped)) = (get("passes_run"), get("passes_skipped")) {
        s += &format!("; passes {run} run, {skipped} skipped");
    }
    s + ")"
}

/// Prints the derived figures.
pub fn print_derived(d: &Derived) {
    if !d.light_scaling.is_empty() {
        println!("\nlight scaling: cost of each added light / shading cost of the first light");
        println!(
            "  = (T(n) - T(m)) / (n - m) / (T(1) - T(0)), T(0) = no light (primary rays only, no shading), direct lighting only"
        );
        // "m->n: ratio" of one step.
        let step = |s: &LightStep| {
            format!("{}->{}: {}", s.from, s.to, s.ratio.map_or("-".into(), |r| sig(r, 3)))
        };
        for l in &d.light_scaling {
            let steps: Vec<String> = l.steps.iter().map(step).collect();
            let paired = l
                .from_paired
                .as_ref()
                .map_or(String::new(), |s| format!("; in one step {}", step(s)));
            println!(
                "  {:<12} {}x{}  T(0) {} ms, first light {} ms; {}; mean {}{paired}",
                l.scene,
                l.width,
                l.height,
                sig(l.t0_ms, 4),
                sig(l.first_light_ms, 3),
                steps.join(", "),
                l.mean_ratio.map_or("-".into(), |m| sig(m, 3))
            );
        }
    }
    if !d.spmm_spread.is_empty() {
        println!("\ndistinct SPMMs: max over N of |T(N) / T(1) - 1|; of the SPMM shading time");
        println!("  S(N) = T(N) - T_lambert(N): max over N of |S(N) / S(1) - 1|");
        for s in &d.spmm_spread {
            let shading = match (s.shading_max_rel_dev, s.shading_at_spmms) {
                (Some(d), Some(n)) => format!("; S: {:.1}% (at N = {n})", 100.0 * d),
                _ => String::new(),
            };
            println!(
                "  {:<8} {}x{}  T(1) {} ms: {:.1}% (at N = {}){shading}",
                s.variant,
                s.width,
                s.height,
                sig(s.t1_ms, 4),
                100.0 * s.max_rel_dev,
                s.at_spmms
            );
        }
    }
    if !d.coverage.is_empty() {
        println!("\nSPMM coverage: least-squares T = base + slope x coverage");
        for c in &d.coverage {
            println!(
                "  {}x{}  base {} ms, + {} ms at 100% SPMM pixels",
                c.width,
                c.height,
                sig(c.base_ms, 4),
                sig(c.full_coverage_ms, 3)
            );
        }
    }
}

/// Prints the roofline figures.
pub fn print_roofline(r: &Roofline) {
    println!("\nroofline ({})", r.timing);
    println!(
        "  streaming read of {} MiB: {} GB/s best, {} GB/s median (checksum {})",
        r.stream_bytes >> 20,
        sig(r.stream_gb_per_s, 4),
        sig(r.stream_gb_per_s_median, 4),
        if r.stream_checksum_ok { "ok" } else { "WRONG" }
    );
    println!(
        "  FMA chains, {} GFLOP: {} GFLOP/s best, {} GFLOP/s median (checksum {})",
        sig(r.fma_flops / 1e9, 3),
        sig(r.fma_gflop_per_s, 4),
        sig(r.fma_gflop_per_s_median, 4),
        if r.fma_checksum_ok { "ok" } else { "WRONG" }
    );
    println!("  machine balance {} flops/byte", sig(r.balance, 3));
    if r.materials.is_empty() {
        println!("  no SPMM materials (--placeholders): no per-evaluation figures");
        return;
    }
    println!(
        "  per evaluation (per light), every byte from memory; per hit (shared by its lights):"
    );
    println!(
        "  {:<10} {:>5} {:>2} {:>6} {:>6} {:>7} {:>10} {:>10} {:>8} {:>8}",
        "material",
        "lobes",
        "K",
        "flops",
        "bytes",
        "flops/B",
        "BW bound/s",
        "FMA bound/s",
        "hit fl",
        "hit B"
    );
    for m in r.materials.iter().chain(r.mean.iter()) {
        println!(
            "  {:<10} {:>5.2} {:>2} {:>6.0} {:>6.0} {:>7.3} {:>10} {:>10} {:>8.0} {:>8.0}",
            m.name,
            m.lobes_per_texel,
            m.components,
            m.flops,
            m.bytes,
            m.flops / m.bytes,
            m.bandwidth_bound.map_or("-".into(), per_s),
            m.compute_bound.map_or("-".into(), per_s),
            m.hit_flops,
            m.hit_bytes
        );
    }
    let pct = |x: Option<f64>, b: Option<f64>| match (x, b) {
        (Some(x), Some(b)) if b > 0.0 => format!("{:.1}%", 100.0 * x / b),
        _ => "-".into(),
    };
    println!("  evaluation kernel (one hit + one evaluation per query, wall clock):");
    for m in r.materials.iter().chain(r.mean.iter()) {
        println!(
            "  {:<10} {:>10} evals/s = {} of its bandwidth bound ({}), {} of its FMA bound ({})",
            m.name,
            m.kernel_evals_per_s.map_or("-".into(), per_s),
            pct(m.kernel_evals_per_s, m.kernel_bandwidth_bound),
            m.kernel_bandwidth_bound.map_or("-".into(), per_s),
            pct(m.kernel_evals_per_s, m.kernel_compute_bound),
            m.kernel_compute_bound.map_or("-".into(), per_s),
        );
    }
    if let (Some(label), Some(mat), Some(e)) =
        (&r.frame_point, &r.frame_material, r.frame_evals_per_s)
    {
        println!(
            "  in a frame ({label}, {mat}, {} evals per hit): {} evals/s = {} of the bandwidth \
             bound ({}), {} of the FMA bound ({})",
            r.frame_evals_per_hit.map_or("-".into(), |x| sig(x, 3)),
            per_s(e),
            pct(Some(e), r.frame_bandwidth_bound),
            r.frame_bandwidth_bound.map_or("-".into(), per_s),
            pct(Some(e), r.frame_compute_bound),
            r.frame_compute_bound.map_or("-".into(), per_s),
        );
    }
}

fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n']) { format!("\"{}\"", s.replace('"', "\"\"")) } else { s.into() }
}

/// The CSV header.
pub const CSV_HEADER: &str = "sweep,scene,label,params,width,height,specular_depth,\
ambient_occlusion,components,frames,warmup,timing,gpu_ms_median,gpu_ms_min,gpu_ms_q1,gpu_ms_q3,\
gpu_ms_max,wall_ms_median,wall_ms_min,wall_ms_max,primary,shadow,ao,specular,spmm_evals,\
btf_evals,hits,rays,rays_per_s,spmm_evals_per_s,material_bytes,warmup_spent_ms,settled,extra,note,skipped";

/// The CSV of the points: one row per point.
pub fn csv(points: &[Point]) -> String {
    let mut out = String::from(CSV_HEADER);
    out.push('\n');
    let num = |x: Option<f64>| x.map_or(String::new(), |v| format!("{v}"));
    for p in points {
        let params: Vec<String> = p
            .params
            .iter()
            .map(|(k, v)| format!("{k}={}", v.as_str().map_or(v.to_string(), String::from)))
            .collect();
        let extra: Vec<String> = p.extra.iter().map(|(k, v)| format!("{k}={v}")).collect();
        let g = p.gpu_ms.as_ref();
        let w = p.wall_ms.as_ref();
        let c = p.counts.as_ref();
        let cnt = |f: fn(&crate::bench::record::Counts) -> u64| {
            c.map_or(String::new(), |c| f(c).to_string())
        };
        let row = [
            csv_field(&p.sweep),
            csv_field(&p.scene),
            csv_field(&p.label),
            csv_field(&params.join(";")),
            p.width.to_string(),
            p.height.to_string(),
            p.specular_depth.to_string(),
            p.ambient_occlusion.to_string(),
            p.components.map_or(String::new(), |k| k.to_string()),
            p.frames.to_string(),
            p.warmup.to_string(),
            csv_field(&p.timing),
            num(g.map(|g| g.median)),
            num(g.map(|g| g.min)),
            num(g.map(|g| g.q1)),
            num(g.map(|g| g.q3)),
            num(g.map(|g| g.max)),
            num(w.map(|w| w.median)),
            num(w.map(|w| w.min)),
            num(w.map(|w| w.max)),
            cnt(|c| c.primary),
            cnt(|c| c.shadow),
            cnt(|c| c.ao),
            cnt(|c| c.specular),
            cnt(|c| c.spmm_evals),
            cnt(|c| c.btf_evals),
            cnt(|c| c.hits),
            cnt(|c| c.rays),
            num(p.rays_per_s),
            num(p.spmm_evals_per_s),
            p.material_bytes.map_or(String::new(), |b| b.to_string()),
            num(p.warmup_spent_ms),
            p.settled.map_or(String::new(), |b| b.to_string()),
            csv_field(&extra.join(";")),
            csv_field(p.note.as_deref().unwrap_or("")),
            csv_field(p.skipped.as_deref().unwrap_or("")),
        ];
        out.push_str(&row.join(","));
        out.push('\n');
    }
    out
}

/// Writes `bench.json` and `bench.csv` into `dir`.
pub fn write_record(dir: &Path, record: &Record) -> Result<()> {
    let json = serde_json::to_string_pretty(record).context("cannot encode the record")?;
    write_atomic(&dir.join("bench.json"), json.as_bytes())?;
    write_atomic(&dir.join("bench.csv"), csv(&record.points).as_bytes())?;
    Ok(())
}

/// Days since 1970-01-01 to (year, month, day) in the proleptic Gregorian calendar (Hinnant,
/// "chrono-Compatible Low-Level Date Algorithms", `civil_from_days`).
pub fn civil_from_days(z: i64) -> (i64, u32, u32) {
    let z = z + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let y = yoe + era * 400;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let m = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    (if m <= 2 { y + 1 } else { y }, m, d)
}

/// Seconds since the Unix epoch as ISO 8601 UTC (`2026-12-13T10:20:30Z`).
pub fn iso8601_utc(secs: u64) -> String {
    let (days, rem) = ((secs / 86_400) as i64, secs % 86_400);
    let (y, m, d) = civil_from_days(days);
    format!("{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}Z", rem / 3600, rem % 3600 / 60, rem % 60)
}

/// Now, ISO 8601 UTC.
pub fn now_utc() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    iso8601_utc(secs)
}

/// The commit `git rev-parse HEAD` names and whether tracked files differ from it, asked in
/// the current folder, else in the folder of the executable (a build inside its checkout);
/// `None` outside a repository or without git.
pub fn git_state() -> (Option<String>, Option<bool>) {
    let here = std::path::PathBuf::from(".");
    let exe_dir = std::env::current_exe().ok().and_then(|p| p.parent().map(Path::to_path_buf));
    for dir in std::iter::once(here).chain(exe_dir) {
        let state = git_state_in(&dir);
        if state.0.is_some() {
            return state;
        }
    }
    (None, None)
}

fn git_state_in(dir: &Path) -> (Option<String>, Option<bool>) {
    let run = |args: &[&str]| {
        std::process::Command::new("git")
            .arg("-C")
            .arg(dir)
            .args(args)
            .stderr(std::process::Stdio::null())
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
    };
    let commit = run(&["rev-parse", "HEAD"]).filter(|c| !c.is_empty());
    let dirty = commit
        .as_ref()
        .and_then(|_| run(&["status", "--porcelain", "--untracked-files=no"]))
        .map(|s| !s.is_empty());
    (commit, dirty)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dates_match_known_days() {
        assert_eq!(civil_from_days(0), (1970, 1, 1));
        assert_eq!(civil_from_days(-1), (1969, 12, 31));
        assert_eq!(civil_from_days(11_016), (2000, 2, 29));
        assert_eq!(civil_from_days(19_782), (2024, 2, 29));
        assert_eq!(iso8601_utc(951_782_400 + 3661), "2000-02-29T01:01:01Z");
        assert_eq!(iso8601_utc(1_798_000_000), "2026-12-23T04:26:40Z");
    }

    #[test]
    fn numbers_print_compactly() {
        assert_eq!(sig(0.000123456, 3), "0.000123");
        assert_eq!(sig(1234.4, 3), "1234");
        assert_eq!(sig(12.345, 3), "12.3");
        assert_eq!(sig(f64::NAN, 3), "-");
        assert_eq!(per_s(1.5e9), "1.50 G");
        assert_eq!(per_s(2.25e6), "2.25 M");
        assert_eq!(per_s(12.0), "12.0");
        assert_eq!(csv_field("a,b"), "\"a,b\"");
        assert_eq!(csv_field("x\"y"), "\"x\"\"y\"");
        assert_eq!(csv_field("plain"), "plain");
    }
}
