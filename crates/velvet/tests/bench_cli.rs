//! End-to-end tests of `velvet bench`: a tiny run on whatever adapter there is (lavapipe in CI)
//! and `--compare` of two records.

mod common;

use std::path::Path;
use std::process::Output;

use common::velvet;

use serde_json::{Value, json};

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

/// Runs `velvet ARGS` (a GPU benchmark) and returns its output when it succeeded; `None`
/// (the test skips) when no GPU adapter is usable, which fails under `CI`.
fn bench_or_skip(args: &[&str], dir: &Path) -> Option<Output> {
    let out = velvet(args, dir);
    let stderr = text(&out.stderr);
    if !out.status.success() && stderr.contains("no GPU adapter") {
        if std::env::var_os("CI").is_some() {
            panic!("CI is set and no GPU adapter is usable:\n{stderr}");
        }
        eprintln!("skipping GPU test: {stderr}");
        return None;
    }
    assert!(out.status.success(), "velvet bench failed:\n{}\n{stderr}", text(&out.stdout));
    Some(out)
}

/// The light counts of the default lights sweep and the scenes it runs.
const LIGHTS: [u64; 6] = [0, 1, 2, 4, 8, 16];
const SCENES: [&str; 4] = ["cornell", "plane", "spheres:4", "drape"];

#[test]
fn tiny_bench_writes_csv_json_and_charts() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let args = [
        "bench",
        "--placeholders",
        "--size",
        "32x32",
        "--frames",
        "2",
        "--warmup",
        "1",
        "--settle-ms",
        "300",
        "--sweep",
        "lights,features",
        "--gpu-basis",
        "u8",
        "--tile",
        "8x4",
        "-o",
        "out",
    ];
    let Some(out) = bench_or_skip(&args, d) else { return };
    let stdout = text(&out.stdout);
    assert!(stdout.contains("light scaling") && stdout.contains("direct+specular+ao"), "{stdout}");

    // The record: every point measured, with counts that fit its configuration.
    let json: Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("out/bench.json")).unwrap()).unwrap();
    assert_eq!(json["settings"]["sweeps"], json!(["lights", "features"]));
    assert_eq!(json["settings"]["gpu_basis"], "u8");
    assert_eq!(json["settings"]["tile"], "8x4");
    assert_eq!(json["command_line"][1], "bench");
    assert!(json["adapter"]["name"].as_str().is_some_and(|n| !n.is_empty()));
    assert!(json["date_utc"].as_str().is_some_and(|t| t.len() == 20 && t.ends_with('Z')));
    let points = json["points"].as_array().unwrap();
    assert_eq!(points.len(), SCENES.len() * (LIGHTS.len() + 3));
    for p in points {
        assert!(p["skipped"].is_null(), "{p}");
        let ms = p["gpu_ms"]["median"].as_f64().unwrap();
        assert!(ms > 0.0 && ms.is_finite(), "{p}");
        assert!(p["gpu_ms"]["min"].as_f64().unwrap() <= ms);
        assert!(p["gpu_ms"]["max"].as_f64().unwrap() >= ms);
        let c = &p["counts"];
        assert_eq!(c["primary"], 32 * 32, "{p}");
        let sum: u64 =
            ["primary", "shadow", "ao", "specular"].iter().map(|k| c[k].as_u64().unwrap()).sum();
        assert_eq!(c["rays"].as_u64().unwrap(), sum);
        assert_eq!(c["spmm_evals"], 0, "placeholders have no SPMM");
        assert!(p["rays_per_s"].as_f64().unwrap() > 0.0);
        // Warm-up: the minimum 200 ms, then settling batches for at most 300 ms more.
        let spent = p["warmup_spent_ms"].as_f64().unwrap();
        assert!((200.0..5000.0).contains(&spent), "{p}");
        assert!(p["settled"].is_boolean(), "{p}");
    }
    assert_eq!(json["settings"]["settle_ms"], 300.0);
    for scene in SCENES {
        let shadow = |n: u64| {
            points
                .iter()
                .find(|p| {
                    p["sweep"] == "lights" && p["scene"] == scene && p["params"]["lights"] == n
                })
                .unwrap_or_else(|| panic!("{scene}: no {n}-light point"))["counts"]["shadow"]
                .as_u64()
                .unwrap()
        };
        // No light, no shadow ray; more lights, more shadow rays (every scene has lit
        // surfaces).
        assert_eq!(shadow(0), 0, "{scene}");
        for w in LIGHTS.windows(2).skip(1) {
            assert!(shadow(w[1]) > shadow(w[0]), "{scene}: {} vs {} lights", w[1], w[0]);
        }
        let direct = points
            .iter()
            .find(|p| p["sweep"] == "features" && p["scene"] == scene && p["label"] == "direct")
            .unwrap();
        assert_eq!(direct["counts"]["ao"], 0);
        assert_eq!(direct["counts"]["specular"], 0);
        assert_eq!(direct["ambient_occlusion"], false);
    }
    let scaling = json["derived"]["light_scaling"].as_array().unwrap();
    assert_eq!(scaling.len(), SCENES.len());
    for s in scaling {
        assert_eq!(s["steps"].as_array().unwrap().len(), LIGHTS.len() - 2, "{s}");
    }

    // The CSV: a header and one row per point, all rows as wide as the header.
    let csv = std::fs::read_to_string(d.join("out/bench.csv")).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines.len(), points.len() + 1);
    let header: Vec<&str> = lines[0].split(',').collect();
    assert_eq!(header[..3], ["sweep", "scene", "label"]);
    let median = header.iter().position(|h| *h == "gpu_ms_median").unwrap();
    for l in &lines[1..] {
        // Quoted fields (notes) may hold commas; these rows have none before the counts.
        let f: Vec<&str> = l.split(',').collect();
        assert!(f.len() >= header.len(), "{l}");
        assert!(f[median].parse::<f64>().unwrap() > 0.0, "{l}");
    }

    // The chart of the lights sweep (features has none).
    let png = image::open(d.join("out/lights.png")).expect("lights.png is an image");
    assert_eq!((png.width(), png.height()), (800, 500));
    assert!(!d.join("out/spmms.png").exists());
    // No temporary file is left behind.
    for e in std::fs::read_dir(d.join("out")).unwrap() {
        let name = e.unwrap().file_name().to_string_lossy().into_owned();
        assert!(!name.starts_with(".velvet-"), "{name}");
    }

    // The record's charts drawn again elsewhere are the same image.
    let out = velvet(&["bench", "--plot", "out/bench.json", "-o", "again"], d);
    assert!(out.status.success(), "{}", text(&out.stderr));
    let again = image::open(d.join("again/lights.png")).expect("lights.png drawn again");
    assert_eq!(again.to_rgb8().as_raw(), png.to_rgb8().as_raw());
    assert!(!d.join("again/spmms.png").exists());
}

/// A point of a record as `velvet bench` writes it.
fn point(sweep: &str, scene: &str, params: Value, ms: f64, rays_per_s: f64) -> Value {
    let spread = json!({ "median": ms, "min": ms, "q1": ms, "q3": ms, "max": ms, "n": 1 });
    json!({
        "sweep": sweep, "scene": scene, "label": "p", "params": params,
        "width": 64, "height": 64, "specular_depth": 2, "ambient_occlusion": true,
        "components": null, "frames": 1, "warmup": 0, "timing": "gpu-timestamps",
        "gpu_ms": spread, "wall_ms": spread, "counts": null,
        "rays_per_s": rays_per_s, "spmm_evals_per_s": null, "material_bytes": null,
    })
}

fn record(adapter: &str, points: Vec<Value>) -> Value {
    json!({
        "velvet_version": "0.1.0", "git_commit": "0123456789abcdef", "git_dirty": false,
        "date_utc": "2026-12-13T00:00:00Z", "command_line": ["velvet", "bench"],
        "adapter": {
            "name": adapter, "backend": "Vulkan", "device_type": "DiscreteGpu", "driver": "d",
            "driver_info": "", "timestamps": true, "max_storage_binding_bytes": 1u64 << 30,
        },
        "settings": {
            "sweeps": ["lights"], "sizes": [[64, 64]], "frames": 1, "warmup": 0, "batch": 1,
            "scenes": ["cornell"], "light_counts": [0, 1], "spmm_counts": [1],
            "coverages": [0.0], "resolutions": [[64, 64]], "placeholders": false,
            "material_size": 64, "stream_mib": 1, "eval_queries": 1,
        },
        "notes": [], "points": points,
        "derived": { "light_scaling": [], "spmm_spread": [], "coverage": [] },
        "roofline": null,
    })
}

#[test]
fn compare_gives_ratios_of_matched_points_and_lists_the_rest() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let a = record(
        "card A",
        vec![
            point("lights", "cornell", json!({ "lights": 0 }), 2.0, 4e9),
            point("lights", "cornell", json!({ "lights": 1 }), 4.0, 2e9),
            point("features", "plane", json!({ "features": "direct" }), 1.0, 1e9),
        ],
    );
    let b = record(
        "card B",
        vec![
            // Same points in another order, twice as slow and half the rays per second.
            point("lights", "cornell", json!({ "lights": 1 }), 8.0, 1e9),
            point("lights", "cornell", json!({ "lights": 0 }), 4.0, 2e9),
            point("lights", "cornell", json!({ "lights": 16 }), 9.0, 1e9),
        ],
    );
    std::fs::write(d.join("a.json"), a.to_string()).unwrap();
    std::fs::write(d.join("b.json"), b.to_string()).unwrap();
    let out = velvet(&["bench", "--compare", "a.json", "b.json"], d);
    let stdout = text(&out.stdout);
    assert!(out.status.success(), "{stdout}\n{}", text(&out.stderr));
    assert!(stdout.contains("card A") && stdout.contains("card B"), "{stdout}");
    let row = |needle: &str| -> Vec<String> {
        let line = stdout
            .lines()
            .find(|l| l.starts_with(needle))
            .unwrap_or_else(|| panic!("no row `{needle}` in\n{stdout}"));
        line.split_whitespace().map(String::from).collect()
    };
    // Columns: key words..., A ms, B ms, B/A ms, B/A rays/s.
    for needle in ["lights cornell [lights=0] 64x64", "lights cornell [lights=1] 64x64"] {
        let r = row(needle);
        let n = r.len();
        assert_eq!(r[n - 2].parse::<f64>().unwrap(), 2.0, "{needle}: {r:?}");
        assert_eq!(r[n - 1].parse::<f64>().unwrap(), 0.5, "{needle}: {r:?}");
    }
    assert!(stdout.contains("2 matched points; geometric mean B/A of GPU ms: 2.00"), "{stdout}");
    let only_a = stdout.split("only in A:").nth(1).expect("an only-in-A list");
    assert!(only_a.contains("features plane [features=direct] 64x64"), "{stdout}");
    let only_b = stdout.split("only in B:").nth(1).expect("an only-in-B list");
    assert!(only_b.contains("lights cornell [lights=16] 64x64"), "{stdout}");

    // A file that is not a record is refused with its name.
    std::fs::write(d.join("bad.json"), "{\"points\": 3}").unwrap();
    let out = velvet(&["bench", "--compare", "a.json", "bad.json"], d);
    assert!(!out.status.success());
    assert!(text(&out.stderr).contains("bad.json"), "{}", text(&out.stderr));
}

/// `--rounds 2`: every sweep twice, each point the faster round's, marked so in the record.
#[test]
fn rounds_keep_each_points_faster_round() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let line = "bench --placeholders --size 16x16 --frames 2 --warmup 0 --sweep lights \
                --scenes plane --lights 1 --rounds 2 -o out";
    let args: Vec<&str> = line.split_whitespace().collect();
    let Some(out) = bench_or_skip(&args, d) else { return };
    assert!(text(&out.stderr).contains("round 2 of 2"), "{}", text(&out.stderr));
    let json: Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("out/bench.json")).unwrap()).unwrap();
    assert_eq!(json["settings"]["rounds"], 2);
    let points = json["points"].as_array().unwrap();
    assert_eq!(points.len(), 1, "one point per configuration, not per round");
    for p in points {
        let round = p["extra"]["round"].as_f64().unwrap();
        assert!(round == 1.0 || round == 2.0, "{p}");
        assert_eq!(p["extra"]["rounds"], 2.0, "{p}");
        assert!(p["extra"]["round_max_ratio"].as_f64().unwrap() >= 1.0, "{p}");
    }
    let notes = json["notes"].as_array().unwrap();
    let unique: std::collections::HashSet<&str> =
        notes.iter().map(|n| n.as_str().unwrap()).collect();
    assert_eq!(unique.len(), notes.len(), "each note once: {notes:?}");
    assert!(notes.iter().any(|n| n.as_str().unwrap().starts_with("--rounds 2")), "{notes:?}");
}

#[test]
fn bad_options_are_refused_by_name() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    for (args, needle) in [
        (vec!["bench", "--sweep", "lights,nope"], "nope"),
        (vec!["bench", "--spmms", "1,17"], "--spmms"),
        (vec!["bench", "--coverage", "120"], "--coverage"),
        (vec!["bench", "--size", "0x10"], "--size"),
        (vec!["bench", "--frames", "0"], "--frames"),
        (vec!["bench", "--light-layout", "ring"], "--light-layout"),
        (vec!["bench", "--gpu-basis", "f8"], "--gpu-basis"),
        (vec!["bench", "--rounds", "0"], "--rounds"),
        (vec!["bench", "--rounds", "17"], "--rounds"),
        (vec!["bench", "--tile", "12x8"], "multiple of 8"),
        (vec!["bench", "--tile", "64x32"], "at most 1024"),
        (vec!["bench", "--tile", "16"], "WxH"),
    ] {
        let out = velvet(&args, d);
        assert!(!out.status.success(), "{args:?} should fail");
        let e = text(&out.stderr);
        assert!(e.contains(needle) && !e.contains("panicked"), "{args:?}: {e}");
    }
}

#[test]
fn viewer_sweep_times_the_interface_off_screen() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let args = [
        "bench",
        "--placeholders",
        "--size",
        "48x32",
        "--frames",
        "2",
        "--warmup",
        "1",
        "--sweep",
        "viewer",
        "-o",
        "out",
    ];
    if bench_or_skip(&args, d).is_none() {
        return;
    }
    let json: Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("out/bench.json")).unwrap()).unwrap();
    let points = json["points"].as_array().unwrap();
    // Three interface modes, converging and moving.
    assert_eq!(points.len(), 6, "{points:?}");
    for p in points {
        assert_eq!(p["sweep"], "viewer");
        assert_eq!((p["width"].as_u64(), p["height"].as_u64()), (Some(48), Some(32)));
        let ms = p["wall_ms"]["median"].as_f64().unwrap();
        assert!(ms > 0.0 && ms.is_finite(), "{p}");
        let per_redraw = p["extra"]["frames_per_redraw"].as_f64().unwrap();
        let moving = p["params"]["motion"] == "moving";
        if moving {
            // The policy: enough frames to cover the interface, a few at most.
            let cap = velvet_viewer::redraw::MAX_FRAMES_WHILE_MOVING as f64;
            assert!((1.0..=cap).contains(&per_redraw), "{p}");
        } else {
            assert_eq!(p["params"]["motion"], "converging", "{p}");
            assert_eq!(per_redraw, 16.0, "{p}");
        }
        let redraw = p["extra"]["redraw_ms"].as_f64().unwrap();
        assert!(redraw >= ms && redraw.is_finite(), "{p}");
        let frames_only = p["params"]["interface"] == "frames only";
        // The interface's CPU time exists exactly where there is an interface.
        assert_eq!(p["extra"]["ui_cpu_ms"].as_f64().is_some_and(|t| t > 0.0), !frames_only, "{p}");
        let per_frame = p["extra"]["ui_cpu_ms_per_frame"].as_f64();
        assert_eq!(per_frame.is_some_and(|t| t > 0.0 && t.is_finite()), !frames_only, "{p}");
        // egui's passes: every redraw while moving; while converging with the interface
        // hidden, none after the first ones.
        let run = p["extra"]["passes_run"].as_f64();
        let skipped = p["extra"]["passes_skipped"].as_f64();
        if frames_only {
            assert!(run.is_none() && skipped.is_none(), "{p}");
        } else {
            assert_eq!(run.unwrap() + skipped.unwrap(), 8.0, "{p}");
            if moving {
                assert_eq!(skipped, Some(0.0), "{p}");
            } else if p["params"]["interface"] == "viewer, interface hidden" {
                assert_eq!(skipped, Some(8.0), "{p}");
                assert!(p["extra"]["ui_cached_cpu_ms"].as_f64().is_some_and(|t| t > 0.0), "{p}");
            }
        }
        assert_eq!(p["extra"]["vs_frames_only"].is_number(), !frames_only, "{p}");
    }
}
