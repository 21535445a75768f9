//! The viewer in a virtual X server (Xvfb): it opens the Cornell box, accumulates frames, writes
//! a screenshot of the 3D view and exits; the screenshot matches a headless `velvet render` of
//! the same view, size, frames and seed. With `CI` set, a missing `xvfb-run` or GPU adapter is a
//! failure (scripts/deps.sh installs Xvfb and Mesa's lavapipe).

mod common;

use std::path::Path;
use std::process::{Command, Output};

use common::velvet;

fn ci() -> bool {
    std::env::var_os("CI").is_some_and(|v| !v.is_empty())
}

fn have_xvfb() -> bool {
    Command::new("xvfb-run").arg("--help").output().is_ok()
}

/// Runs `velvet ARGS` in `dir` under `xvfb-run` with a private config and cache folder.
fn under_xvfb(args: &[&str], dir: &Path) -> Output {
    Command::new("xvfb-run")
        .args(["-a", "-s", "-screen 0 1024x768x24", env!("CARGO_BIN_EXE_velvet")])
        .args(args)
        .current_dir(dir)
        .env("XDG_CONFIG_HOME", dir.join("config"))
        .env("VELVET_CACHE", dir.join("cache"))
        .env_remove("WAYLAND_DISPLAY")
        .output()
        .expect("run xvfb-run")
}

/// `Some(stderr)` on success; `None` (skip) when there is no display server or adapter outside
/// CI; panics otherwise.
fn succeeded(what: &str, out: &Output) -> Option<String> {
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    if out.status.success() {
        return Some(stderr);
    }
    let no_gpu = stderr.contains("no GPU adapter");
    if no_gpu && !ci() {
        eprintln!("skipping the viewer test: {stderr}");
        return None;
    }
    panic!("{what} failed ({}):\n{stderr}", out.status);
}

fn rgb(path: &Path) -> (u32, u32, Vec<u8>) {
    let img = image::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display())).to_rgb8();
    (img.width(), img.height(), img.into_raw())
}

fn psnr(a: &[u8], b: &[u8]) -> f64 {
    assert_eq!(a.len(), b.len());
    let mse =
        a.iter().zip(b).map(|(&x, &y)| (x as f64 - y as f64).powi(2)).sum::<f64>() / a.len() as f64;
    if mse == 0.0 { f64::INFINITY } else { 10.0 * (255.0f64 * 255.0 / mse).log10() }
}

#[test]
fn viewer_screenshot_matches_a_headless_render() {
    if !have_xvfb() {
        assert!(!ci(), "xvfb-run is missing: run scripts/deps.sh (installs xvfb and xauth)");
        eprintln!("skipping the viewer test: xvfb-run is not installed");
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    // A corrupt settings file is reported, ignored, and (scripted runs save nothing) kept.
    let settings = d.join("config").join("velvet").join("viewer.json");
    std::fs::create_dir_all(settings.parent().unwrap()).unwrap();
    std::fs::write(&settings, "{ \"window_size\": [1, ").unwrap();
    let common = ["cornell", "--placeholders", "--size", "96x80", "--seed", "7"];
    let mut view = vec!["view"];
    view.extend(common);
    view.extend(["--screenshot-after", "6", "--exit", "--screenshot", "view.png"]);
    let Some(stderr) = succeeded("velvet view", &under_xvfb(&view, d)) else { return };
    assert!(
        stderr.contains("ignoring settings") && stderr.contains("viewer.json"),
        "the corrupt settings file is reported:\n{stderr}"
    );
    assert_eq!(std::fs::read_to_string(&settings).unwrap(), "{ \"window_size\": [1, ");

    let mut render = vec!["render"];
    render.extend(common);
    render.extend(["--frames", "6", "-o", "render.png"]);
    succeeded("velvet render", &velvet(&render, d)).expect("render has the same adapter");

    let (vw, vh, v) = rgb(&d.join("view.png"));
    let (rw, rh, r) = rgb(&d.join("render.png"));
    assert_eq!((vw, vh), (96, 80), "the screenshot has the window's size");
    assert_eq!((rw, rh), (96, 80));
    let p = psnr(&v, &r);
    assert!(p >= 40.0, "viewer vs render PSNR {p:.1} dB");
    // Not a blank image: the box's walls and spheres are lit.
    let mean = v.iter().map(|&x| x as f64).sum::<f64>() / v.len() as f64;
    assert!(mean > 20.0, "mean {mean}");

    // Another seed gives another noise pattern: the comparison above is not vacuous.
    let mut other = vec!["render"];
    other.extend(["cornell", "--placeholders", "--size", "96x80", "--seed", "8"]);
    other.extend(["--frames", "6", "-o", "other.png"]);
    succeeded("velvet render", &velvet(&other, d)).expect("render works");
    let (_, _, o) = rgb(&d.join("other.png"));
    assert!(psnr(&v, &o) < p, "a different seed differs more");
}

#[test]
fn viewer_screenshot_with_the_interface() {
    if !have_xvfb() {
        assert!(!ci(), "xvfb-run is missing: run scripts/deps.sh (installs xvfb and xauth)");
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    let args = [
        "view",
        "plane",
        "--placeholders",
        "--size",
        "800x600",
        "--screenshot-after",
        "1",
        "--exit",
        "--screenshot-ui",
        "--screenshot",
        "ui.png",
    ];
    let Some(_) = succeeded("velvet view --screenshot-ui", &under_xvfb(&args, d)) else { return };
    let plain = ["view", "plane", "--placeholders", "--size", "800x600"];
    let mut plain = plain.to_vec();
    plain.extend(["--screenshot-after", "1", "--exit", "--screenshot", "view.png"]);
    succeeded("velvet view", &under_xvfb(&plain, d)).expect("same machine");
    let (w, h, ui) = rgb(&d.join("ui.png"));
    let (_, _, view) = rgb(&d.join("view.png"));
    assert_eq!((w, h), (800, 600));
    // The menu bar covers the top rows: they differ from the plain view there, while the
    // centre of the image (between the panel columns) is the same render, up to the
    // interface pass's dithering.
    let row = |img: &[u8], y: usize| img[y * w as usize * 3..(y + 1) * w as usize * 3].to_vec();
    assert_ne!(row(&ui, 8), row(&view, 8), "the menu bar is drawn");
    let mid = h as usize / 2;
    let (a, b) = (row(&ui, mid), row(&view, mid));
    let x = w as usize / 2 * 3;
    for c in 0..3 {
        let diff = (a[x + c] as i32 - b[x + c] as i32).abs();
        assert!(diff <= 1, "centre pixel {:?} vs {:?}", &a[x..x + 3], &b[x..x + 3]);
    }
}
