//! LDR-ꟻLIP against NVIDIA's implementation (`flip-evaluator` 1.7 on PyPI) on the image pairs
//! in `tests/fixtures/flip/` (written by `make_fixtures.py` there, which also prints the
//! reference numbers below).

use std::path::PathBuf;
use std::time::Instant;

use velvet_spmm::quality::flip::{DEFAULT_PPD, FlipResult, flip};

/// A fixture pair and the reference's numbers for it.
struct Case {
    name: &'static str,
    /// `flip_evaluator.evaluate(ref, test, "LDR")` mean (f32 accumulation).
    mean: f32,
    /// The same map's mean summed in f64.
    mean_f64: f32,
    /// (x, y, value) of the reference map.
    pixels: &'static [(usize, usize, f32)],
}

const CASES: &[Case] = &[
    Case {
        name: "gradient",
        mean: 0.109_265_7,
        mean_f64: 0.109_265_7,
        pixels: &[
            (0, 0, 0.089_727_1),
            (32, 32, 0.094_220_5),
            (63, 63, 0.322_445_5),
            (34, 63, 0.460_630_9),
        ],
    },
    Case {
        name: "edges",
        mean: 0.280_184_3,
        mean_f64: 0.280_184_1,
        pixels: &[
            (0, 0, 0.984_908_5),
            (32, 32, 0.259_359_7),
            (63, 63, 0.105_941_2),
            (8, 20, 0.532_609),
        ],
    },
    Case {
        name: "colour",
        mean: 0.400_220_8,
        mean_f64: 0.400_221_8,
        pixels: &[(0, 0, 0.0), (32, 32, 0.965_953_1), (63, 63, 0.505_417_3), (45, 39, 0.994_398_8)],
    },
    Case {
        name: "blocks",
        mean: 0.304_622_3,
        mean_f64: 0.304_622_6,
        pixels: &[
            (0, 0, 0.139_541_1),
            (40, 24, 0.395_816_6),
            (79, 47, 0.073_420_6),
            (49, 17, 0.766_555_5),
        ],
    },
];

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/flip").join(name)
}

/// An 8-bit sRGB PNG as values in [0, 1], and its size.
fn load_rgb(name: &str) -> (Vec<[f32; 3]>, u32, u32) {
    let path = fixture(name);
    let image = image::open(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display())).to_rgb8();
    let pixels = image.pixels().map(|p| p.0.map(|v| f32::from(v) / 255.0)).collect();
    (pixels, image.width(), image.height())
}

/// The reference error map stored as 16-bit grey (value x 65535).
fn load_map(name: &str) -> Vec<f32> {
    let path = fixture(name);
    let image =
        image::open(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display())).to_luma16();
    image.pixels().map(|p| f32::from(p.0[0]) / 65535.0).collect()
}

fn run(case: &Case) -> (FlipResult, u32, u32) {
    let (reference, w, h) = load_rgb(&format!("{}_ref.png", case.name));
    let (test, tw, th) = load_rgb(&format!("{}_test.png", case.name));
    assert_eq!((w, h), (tw, th), "{}: fixture sizes differ", case.name);
    (flip(&reference, &test, w, h, DEFAULT_PPD).unwrap(), w, h)
}

#[test]
fn mean_matches_the_reference() {
    for case in CASES {
        let (result, _, _) = run(case);
        let d64 = (result.mean - case.mean_f64).abs();
        let d32 = (result.mean - case.mean).abs();
        println!(
            "{}: mean {:.7}, reference {:.7} (f64 sum {:.7}): differences {d32:.1e}, {d64:.1e}",
            case.name, result.mean, case.mean, case.mean_f64
        );
        assert!(d64 < 1e-5, "{}: mean {} vs {}", case.name, result.mean, case.mean_f64);
        assert!(d32 < 1e-4, "{}: mean {} vs {}", case.name, result.mean, case.mean);
    }
}

#[test]
fn map_matches_the_reference() {
    for case in CASES {
        let (result, w, _) = run(case);
        for &(x, y, expected) in case.pixels {
            let v = result.map[y * w as usize + x];
            assert!((v - expected).abs() < 3e-5, "{} ({x}, {y}): {v} vs {expected}", case.name);
        }
        let reference = load_map(&format!("{}_flip.png", case.name));
        assert_eq!(reference.len(), result.map.len(), "{}: map sizes differ", case.name);
        let worst =
            result.map.iter().zip(&reference).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        println!("{}: largest map difference {worst:.1e}", case.name);
        // The stored map is quantised to 1/65535 (half a step: 7.6e-6); f32 rounding differs
        // from the reference's by up to about 1.2e-5 where the error is steep.
        assert!(worst < 5e-5, "{}: largest map difference {worst}", case.name);
    }
}

#[test]
fn swapped_or_identical_pairs() {
    let case = &CASES[0];
    let (reference, w, h) = load_rgb(&format!("{}_ref.png", case.name));
    let same = flip(&reference, &reference, w, h, DEFAULT_PPD).unwrap();
    assert!(same.map.iter().all(|&v| v == 0.0));
    assert_eq!(same.mean, 0.0);
    // A larger viewing distance (more pixels per degree) hides pixel noise: the error drops.
    let (test, _, _) = load_rgb(&format!("{}_test.png", case.name));
    let near = flip(&reference, &test, w, h, DEFAULT_PPD / 2.0).unwrap();
    let far = flip(&reference, &test, w, h, DEFAULT_PPD * 2.0).unwrap();
    assert!(far.mean < case.mean_f64 && case.mean_f64 < near.mean, "{} {}", near.mean, far.mean);
}

/// A 512 x 512 pair built from integer formulas (so that both implementations see the same
/// 8-bit values): stripes, an XOR pattern and a checkerboard; the test shifts the red stripes
/// by one pixel, adds a fixed pseudo-random pattern to green and inverts blue in a rectangle.
fn large_pair() -> (Vec<[f32; 3]>, Vec<[f32; 3]>) {
    let (w, h) = (512i64, 512i64);
    let mut reference = Vec::with_capacity((w * h) as usize);
    let mut test = Vec::with_capacity((w * h) as usize);
    let unit = |v: i64| v as f32 / 255.0;
    for y in 0..h {
        for x in 0..w {
            let g = (x ^ y) & 255;
            let b = ((x / 32 + y / 32) % 2) * 200 + 20;
            reference.push([unit((3 * x + y) % 256), unit(g), unit(b)]);
            let noise = (x * 7919 + y * 104_729) % 31 - 15;
            let inside = (200..300).contains(&x) && (100..180).contains(&y);
            test.push([
                unit((3 * (x + 1) + y) % 256),
                unit((g + noise).clamp(0, 255)),
                unit(if inside { 255 - b } else { b }),
            ]);
        }
    }
    (reference, test)
}

#[test]
fn large_image_matches_the_reference() {
    let (reference, test) = large_pair();
    let start = Instant::now();
    let result = flip(&reference, &test, 512, 512, DEFAULT_PPD).unwrap();
    let ms = start.elapsed().as_secs_f64() * 1e3;
    println!("512x512 LDR-FLIP: {ms:.1} ms, mean {:.7} (reference 0.1106843)", result.mean);
    // flip-evaluator 1.7: mean 0.1106856 (f32 accumulation), 0.1106843 summed in f64.
    assert!((result.mean - 0.110_684_3).abs() < 1e-5, "mean {}", result.mean);
    for (x, y, expected) in
        [(0, 0, 0.032_795_2), (256, 256, 0.525_755_7), (511, 0, 0.756_643_8), (250, 140, 0.946_48)]
    {
        let v = result.map[y * 512 + x];
        assert!((v - expected).abs() < 3e-5, "({x}, {y}): {v} vs {expected}");
    }
}
