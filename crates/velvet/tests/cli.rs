//! End-to-end tests of the `velvet` program: every subcommand a user reaches from the README,
//! on tiny data.

mod common;

use std::path::Path;

use common::velvet;

fn ok(args: &[&str], dir: &Path) -> String {
    let out = velvet(args, dir);
    assert!(
        out.status.success(),
        "velvet {args:?} failed:\nstdout: {}\nstderr: {}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).expect("utf-8 output")
}

fn fails(args: &[&str], dir: &Path) -> String {
    let out = velvet(args, dir);
    assert!(!out.status.success(), "velvet {args:?} should have failed");
    String::from_utf8(out.stderr).expect("utf-8 errors")
}

fn rgb(line: &str) -> [f32; 3] {
    let v: Vec<f32> = line.split_whitespace().map(|x| x.parse().expect("a number")).collect();
    assert_eq!(v.len(), 3, "three values on one line: {line:?}");
    [v[0], v[1], v[2]]
}

#[test]
fn generate_info_sample_export() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    ok(
        &[
            "generate",
            "analytic",
            "--size",
            "4",
            "--spp",
            "1",
            "--storage",
            "f32",
            "-o",
            "lam.vbtf",
        ],
        d,
    );
    // A white Lambertian patch: B = cos(theta_i) / pi at every texel and view.
    // Light 7 is the first direction of the 30 degree ring of UBO2003.
    let v = rgb(&ok(&["sample", "lam.vbtf", "--texel", "1,2", "--light", "7", "--view", "3"], d));
    let expect = 30f32.to_radians().cos() / std::f32::consts::PI;
    for c in v {
        assert!((c - expect).abs() < 1e-6, "{c} vs {expect}");
    }
    // Free directions are interpolated; at a captured pair they equal the captured value.
    let w = rgb(&ok(&["sample", "lam.vbtf", "--texel", "1,2", "--wi", "30,0", "--wo", "15,0"], d));
    assert!((w[0] - expect).abs() < 1e-5);
    let info = ok(&["info", "lam.vbtf"], d);
    assert!(info.contains("4 x 4") && info.contains("81 directions (ubo2003)"), "{info}");
    let json: serde_json::Value =
        serde_json::from_str(&ok(&["info", "--json", "lam.vbtf"], d)).unwrap();
    assert_eq!(json["width"], 4);
    assert_eq!(json["storage"], "f32");

    ok(&["generate", "wool", "--size", "8", "--spp", "1", "-o", "wool.vbtf"], d);
    ok(&["export", "wool.vbtf", "--image", "0,0", "-o", "img.png"], d);
    ok(&["export", "wool.vbtf", "--image", "10,3", "-o", "img.exr"], d);
    ok(&["export", "wool.vbtf", "--contact-sheet", "-o", "sheet.png"], d);
    for f in ["img.png", "img.exr", "sheet.png"] {
        assert!(image::open(d.join(f)).is_ok(), "{f} is a readable image");
    }
    let img = image::open(d.join("img.png")).unwrap();
    assert_eq!((img.width(), img.height()), (8, 8));

    // Errors name the problem and never panic.
    let e = fails(&["sample", "wool.vbtf", "--texel", "8,0", "--light", "0", "--view", "0"], d);
    assert!(e.contains("outside the 8 x 8"), "{e}");
    let e = fails(&["sample", "wool.vbtf", "--texel", "0,0", "--light", "81", "--view", "0"], d);
    assert!(e.contains("--light 81 is out of range"), "{e}");
    let e = fails(&["generate", "velour", "-o", "x.vbtf"], d);
    assert!(e.contains("unknown material `velour`"), "{e}");
    std::fs::write(d.join("junk.vbtf"), b"VELVBTF\0 not really").unwrap();
    let e = fails(&["info", "junk.vbtf"], d);
    assert!(e.contains("junk.vbtf"), "{e}");
    assert!(!e.contains("panicked"), "{e}");
    let e = fails(&["info", "missing.vbtf"], d);
    assert!(e.contains("missing.vbtf"), "{e}");
    // A damaged .vbtf or .spmm is reported against its own format, not as an unknown Bonn file.
    std::fs::write(d.join("noise.vbtf"), [0x5au8; 64]).unwrap();
    let e = fails(&["info", "noise.vbtf"], d);
    assert!(e.contains("noise.vbtf") && e.contains("not a .vbtf file"), "{e}");
    assert!(!e.contains("Bonn"), "{e}");
    std::fs::write(d.join("cut.spmm"), b"VSPMM").unwrap();
    std::fs::write(d.join("noise.spmm"), [0x5au8; 64]).unwrap();
    for f in ["cut.spmm", "noise.spmm"] {
        for args in
            [&["info", f][..], &["sample", f, "--texel", "0,0", "--light", "0", "--view", "0"]]
        {
            let e = fails(args, d);
            assert!(e.contains(f) && !e.contains("Bonn") && !e.contains("panicked"), "{e}");
        }
    }
    let e = fails(&["info", "noise.spmm"], d);
    assert!(e.contains("not an .spmm file"), "{e}");
    // A model where a BTF is wanted.
    std::fs::write(d.join("model.spmm"), velvet_spmm::format::MAGIC).unwrap();
    let e = fails(&["fit", "model.spmm", "-o", "x.spmm"], d);
    assert!(e.contains("an .spmm file (an SPMM model), not a BTF"), "{e}");
}

#[test]
fn fit_report_and_sample_an_spmm() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    ok(&["generate", "leather", "--size", "8", "--spp", "1", "-o", "leather.vbtf"], d);
    ok(&["fit", "leather.vbtf", "--clusters", "2", "--components", "2", "-o", "leather.spmm"], d);
    let info = ok(&["info", "leather.spmm"], d);
    assert!(info.contains("clusters:   2") && info.contains("8 x 8"), "{info}");
    let a =
        rgb(&ok(&["sample", "leather.spmm", "--texel", "2,2", "--light", "20", "--view", "5"], d));
    let b =
        rgb(&ok(&["sample", "leather.vbtf", "--texel", "2,2", "--light", "20", "--view", "5"], d));
    for c in 0..3 {
        assert!((a[c] - b[c]).abs() < 0.05, "SPMM {a:?} close to BTF {b:?}");
    }
    let none = rgb(&ok(
        &[
            "sample",
            "leather.spmm",
            "--texel",
            "2,2",
            "--wi",
            "20,10",
            "--wo",
            "40,200",
            "--components",
            "none",
        ],
        d,
    ));
    assert!(none.iter().all(|x| x.is_finite() && *x >= 0.0));
    let out = ok(&["report", "leather.vbtf", "leather.spmm", "--held-out", "64", "-o", "rep"], d);
    assert!(out.contains("PSNR") && out.contains("held-out"), "{out}");
    assert!(d.join("rep/report.md").is_file());
}

#[test]
fn fit_with_an_8bit_basis_and_f16_texel_data() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    ok(&["generate", "leather", "--size", "6", "--spp", "1", "-o", "l.vbtf"], d);
    let fit = [
        "fit",
        "l.vbtf",
        "--clusters",
        "2",
        "--components",
        "3",
        "--basis",
        "u8",
        "--texel-precision",
        "f16",
        "-o",
        "a.spmm",
    ];
    ok(&fit, d);
    let info = ok(&["info", "a.spmm"], d);
    assert!(info.contains("3 scalar components per cluster (snorm8 basis)"), "{info}");
    assert!(info.contains("texel data: f16"), "{info}");
    let j: serde_json::Value = serde_json::from_str(&ok(&["info", "--json", "a.spmm"], d)).unwrap();
    assert_eq!((&j["basis"], &j["texel_precision"]), (&"snorm8".into(), &"f16".into()));
    assert_eq!(j["residual_layout"], "scalar");
    let params = &j["meta"]["fit_params"];
    assert_eq!(
        (&params["basis_precision"], &params["texel_precision"]),
        (&"Snorm8".into(), &"F16".into())
    );
    // The stored settings fit the same file again; `snorm8` is the same as `u8`.
    std::fs::write(d.join("s.json"), params.to_string()).unwrap();
    ok(&["fit", "l.vbtf", "--settings", "s.json", "-o", "b.spmm"], d);
    let mut again = fit;
    (again[7], again[11]) = ("snorm8", "c.spmm");
    ok(&again, d);
    let a = std::fs::read(d.join("a.spmm")).unwrap();
    assert_eq!(a, std::fs::read(d.join("b.spmm")).unwrap());
    assert_eq!(a, std::fs::read(d.join("c.spmm")).unwrap());
    let e = fails(&["fit", "l.vbtf", "--basis", "f8", "-o", "x.spmm"], d);
    assert!(e.contains("--basis") && e.contains("expected f16, f32, u8"), "{e}");
    // The square curve: another precision tag.
    let mut square = fit;
    (square[7], square[11]) = ("u8sq", "q.spmm");
    ok(&square, d);
    let info = ok(&["info", "q.spmm"], d);
    assert!(info.contains("3 scalar components per cluster (snorm8sq basis)"), "{info}");
    let q = std::fs::read(d.join("q.spmm")).unwrap();
    assert_eq!((q[12], a[12]), (3, 2), "basis precision tags");
    let e = fails(&["fit", "l.vbtf", "--texel-precision", "u8", "-o", "x.spmm"], d);
    assert!(e.contains("--texel-precision") && e.contains("expected f16, f32 or q8"), "{e}");
    // 8-bit coefficients (the default): another per-texel tag, 3 K + 1 bytes of coefficients
    // a texel instead of 6 K.
    let mut q8 = fit;
    (q8[9], q8[11]) = ("q8", "c8.spmm");
    ok(&q8, d);
    let info = ok(&["info", "c8.spmm"], d);
    assert!(info.contains("f16 lobe weights, 8-bit residual coefficients"), "{info}");
    let c8 = std::fs::read(d.join("c8.spmm")).unwrap();
    assert_eq!((c8[13], a[13]), (2, 1), "per-texel precision tags");
    assert!(c8.len() < a.len(), "q8 {} vs f16 {} bytes", c8.len(), a.len());
    // RGB components: the other layout tag, K coefficients per texel instead of 3 K.
    let mut rgb_fit = fit.to_vec();
    rgb_fit[11] = "r.spmm";
    rgb_fit.extend(["--residual-layout", "rgb"]);
    ok(&rgb_fit, d);
    let info = ok(&["info", "r.spmm"], d);
    assert!(info.contains("3 rgb components per cluster (snorm8 basis)"), "{info}");
    let r = std::fs::read(d.join("r.spmm")).unwrap();
    assert_eq!((r[14], a[14]), (0, 1), "residual layout tags");
    // With 36 texels the basis dominates: RGB components take three times its bytes.
    assert!(r.len() > a.len(), "RGB {} vs scalar {} bytes", r.len(), a.len());
    let e = fails(&["fit", "l.vbtf", "--residual-layout", "grb", "-o", "x.spmm"], d);
    assert!(e.contains("--residual-layout") && e.contains("expected rgb or scalar"), "{e}");
}

#[test]
fn export_and_import_bonn_formats() {
    let tmp = tempfile::tempdir().unwrap();
    let d = tmp.path();
    ok(
        &[
            "generate",
            "wallpaper",
            "--size",
            "4",
            "--spp",
            "1",
            "--storage",
            "f32",
            "-o",
            "wp.vbtf",
        ],
        d,
    );
    ok(&["export", "wp.vbtf", "--format", "ubo2003", "--encoding", "png16", "-o", "wp.zip"], d);
    ok(&["import", "wp.zip", "-o", "wp-back.vbtf"], d);
    ok(
        &[
            "export",
            "wp.vbtf",
            "--format",
            "btf",
            "--components",
            "16",
            "--scalar",
            "f32",
            "-o",
            "wp.btf",
        ],
        d,
    );
    ok(&["import", "wp.btf", "-o", "wp-btf.vbtf"], d);
    // The content decides, not the name: a Bonn file named like Velvet's own formats.
    std::fs::copy(d.join("wp.btf"), d.join("wp-named.spmm")).unwrap();
    std::fs::copy(d.join("wp.zip"), d.join("wp-named.vbtf")).unwrap();
    let orig =
        rgb(&ok(&["sample", "wp.vbtf", "--texel", "1,1", "--light", "30", "--view", "12"], d));
    for f in ["wp-back.vbtf", "wp.zip", "wp.btf", "wp-named.spmm", "wp-named.vbtf"] {
        let v = rgb(&ok(&["sample", f, "--texel", "1,1", "--light", "30", "--view", "12"], d));
        for c in 0..3 {
            assert!((v[c] - orig[c]).abs() < 2e-3 + 0.01 * orig[c], "{f}: {v:?} vs {orig:?}");
        }
    }
    let info = ok(&["info", "wp.btf"], d);
    assert!(info.contains("4 x 4"), "{info}");
}
