//! Three layouts of an SPMM's residual at equal bytes, on the residual its lobes leave:
//!
//! - `rgb`: per cluster, RGB basis vectors with one coefficient per texel and component (the
//!   current layout);
//! - `scalar`: per cluster, scalar basis vectors shared by the three channels, with one
//!   coefficient per texel, channel and component;
//! - `L local + global`: the first L `rgb` components (argument LOCAL, default 0; their bytes
//!   are those of the `rgb` rows), then RGB basis vectors shared by all clusters (one global
//!   basis), fitted on every fourth texel and scored on another fourth.
//!
//! All keep the RGB cluster mean. Prints the PSNR (linear, peak 1) over the captured directions
//! against the bytes the components take (1 byte a basis value, 2 bytes a coefficient),
//! unquantised, then for 8 `rgb`, 12 `scalar` and 28 shared components with each basis vector
//! rounded to the 8-bit square curve (the local components of the third layout unrounded).
//! Needs the BTF the SPMM was fitted to.
//!
//!     cargo run --release -p velvet-spmm --example basis_layout -- m.vbtf m.spmm [LOCAL]

use rayon::prelude::*;
use velvet_spmm::fit::linalg::{cholesky_solve, dot_f32};
use velvet_spmm::fit::pca::pca;
use velvet_spmm::snorm8::{Curve, round_vector};

mod common;

use common::Error;

const MAX_RGB: usize = 16;
const MAX_SCALAR: usize = 32;
/// Components of the global basis (third layout), and the texel stride of its sample.
const MAX_GLOBAL: usize = 64;
const GLOBAL_STRIDE: usize = 4;

/// Components of each layout whose 8-bit quantisation is checked: RGB per cluster, scalar per
/// cluster, shared.
const QUANTISED: (usize, usize, usize) = (8, 12, 28);

/// Squared error left of the `rows` (`n x d`, row-major) by least squares on the first `k` of
/// `components` (`k x d`), each rounded to the 8-bit square curve first.
fn quantised_error(rows: &[f32], d: usize, components: &[f32], k: usize) -> f64 {
    let k = k.min(components.len() / d);
    let q: Vec<Vec<f32>> = (0..k)
        .map(|j| {
            let mut v = components[j * d..(j + 1) * d].to_vec();
            round_vector(&mut v, Curve::Square);
            v
        })
        .collect();
    let mut g = vec![0f64; k * k];
    for a in 0..k {
        for b in 0..k {
            g[a * k + b] = dot_f32(&q[a], &q[b]);
        }
    }
    rows.par_chunks(d)
        .map(|r| {
            let mut c: Vec<f64> = q.iter().map(|u| dot_f32(u, r)).collect();
            let proj = c.clone();
            let mut f = g.clone();
            let explained = if k > 0 && cholesky_solve(&mut f, k, &mut c) {
                c.iter().zip(&proj).map(|(a, b)| a * b).sum::<f64>()
            } else {
                0.0
            };
            (dot_f32(r, r) - explained).max(0.0)
        })
        .sum()
}

fn main() -> Result<(), Error> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (btf_path, spmm_path, local) = match &args[..] {
        [b, s] => (b, s, 0),
        [b, s, k] => (b, s, k.parse::<usize>().map_err(|e| format!("LOCAL {k}: {e}"))?),
        _ => return Err("usage: basis_layout M.vbtf M.spmm [LOCAL]".into()),
    };
    if local > MAX_RGB {
        return Err(format!("LOCAL is at most {MAX_RGB}").into());
    }
    let (btf, m) = common::read_pair(btf_path, spmm_path)?;
    let vpt = m.values_per_texel();
    let pairs = vpt / 3;
    let n = m.texel_count();
    let nc = m.n_clusters();
    // Squared error left with 0..=MAX components: RGB and scalar per cluster.
    let mut rgb_left = [0f64; MAX_RGB + 1];
    let mut sc_left = [0f64; MAX_SCALAR + 1];
    // Squared error with quantised bases: RGB and scalar per cluster.
    let (mut rgb_q, mut sc_q) = (0f64, 0f64);
    // Every GLOBAL_STRIDE-th texel's residual less its cluster mean, for the global basis.
    let mut sample: Vec<f32> = Vec::new();
    // Every GLOBAL_STRIDE-th texel from 1: the global basis is scored on these.
    let mut test: Vec<f32> = Vec::new();
    for c in 0..nc {
        let texels: Vec<usize> = (0..n).filter(|&t| m.cluster_of(t) == c).collect();
        let nt = texels.len();
        if nt == 0 {
            continue;
        }
        let resid: Vec<f32> = texels
            .par_iter()
            .flat_map_iter(|&t| {
                let mut b = vec![0f32; vpt];
                let mut a = vec![0f32; vpt];
                btf.texel_abrdf(t, &mut b);
                m.eval_texel_captured(t, None, &mut a);
                b.iter().zip(&a).map(|(x, y)| x - y).collect::<Vec<f32>>()
            })
            .collect();
        let rgb = pca(
            nt,
            vpt,
            &|i, out: &mut [f32]| out.copy_from_slice(&resid[i * vpt..(i + 1) * vpt]),
            MAX_RGB,
            8,
            3,
            1,
        );
        // The residual less the cluster mean, each layout's input.
        let centred: Vec<f32> = resid
            .chunks(vpt)
            .flat_map(|r| r.iter().zip(&rgb.mean).map(|(x, m)| x - m).collect::<Vec<f32>>())
            .collect();
        let total: f64 = centred.par_iter().map(|&x| (x as f64).powi(2)).sum();
        let kl = local.min(rgb.components.len() / vpt);
        for (row, &t) in centred.chunks(vpt).zip(&texels) {
            if t % GLOBAL_STRIDE > 1 {
                continue;
            }
            // Less the projection on the first `local` cluster components.
            let mut row = row.to_vec();
            for k in 0..kl {
                let u = &rgb.components[k * vpt..(k + 1) * vpt];
                let a = dot_f32(u, &row);
                for (r, &x) in row.iter_mut().zip(u) {
                    *r -= (a * x as f64) as f32;
                }
            }
            if t % GLOBAL_STRIDE == 0 { sample.extend(row) } else { test.extend(row) }
        }
        // Scalar layout: each texel's three channels are three rows over the pairs.
        let channels: Vec<f32> = centred
            .chunks(vpt)
            .flat_map(|r| (0..3).flat_map(move |ch| (0..pairs).map(move |p| r[3 * p + ch])))
            .collect();
        let sc = pca(
            3 * nt,
            pairs,
            &|i, out: &mut [f32]| out.copy_from_slice(&channels[i * pairs..(i + 1) * pairs]),
            MAX_SCALAR,
            8,
            3,
            1,
        );
        rgb_q += quantised_error(&centred, vpt, &rgb.components, QUANTISED.0);
        sc_q += quantised_error(&channels, pairs, &sc.components, QUANTISED.1);
        let mut left = total;
        rgb_left[0] += total;
        for k in 0..MAX_RGB {
            left -= rgb.variances.get(k).copied().unwrap_or(0.0);
            rgb_left[k + 1] += left.max(0.0);
        }
        let mut left = total;
        sc_left[0] += total;
        for k in 0..MAX_SCALAR {
            left -= sc.variances.get(k).copied().unwrap_or(0.0);
            sc_left[k + 1] += left.max(0.0);
        }
        let k8: f64 = total - rgb.variances.iter().take(8).sum::<f64>();
        eprintln!(
            "cluster {c}: {nt} texels, PSNR with 8 RGB components {:.2} dB",
            -10.0 * (k8.max(0.0) / (nt * vpt) as f64).log10()
        );
    }
    // Third layout: the cluster means, then one basis shared by all clusters (RGB, one
    // coefficient per texel and component), fitted to the sampled texels and scored on them.
    let ns = sample.len() / vpt;
    let global = pca(
        ns,
        vpt,
        &|i, out: &mut [f32]| out.copy_from_slice(&sample[i * vpt..(i + 1) * vpt]),
        MAX_GLOBAL,
        8,
        3,
        1,
    );
    // Squared error left on the test texels with the first k components, k = 0..=MAX_GLOBAL
    // (the components are orthonormal, so each takes its squared projection away).
    let kg = global.components.len() / vpt;
    let nt = test.len() / vpt;
    let gl_left: Vec<f64> = (0..nt)
        .into_par_iter()
        .map(|i| {
            let row = &test[i * vpt..(i + 1) * vpt];
            let mut left = vec![row.iter().map(|&x| (x as f64).powi(2)).sum::<f64>()];
            for k in 0..MAX_GLOBAL {
                let p = if k < kg {
                    let u = &global.components[k * vpt..(k + 1) * vpt];
                    u.iter().zip(row).map(|(&a, &b)| a as f64 * b as f64).sum::<f64>()
                } else {
                    0.0
                };
                left.push(left[k] - p * p);
            }
            left
        })
        .reduce(
            || vec![0f64; MAX_GLOBAL + 1],
            |a, b| a.iter().zip(&b).map(|(x, y)| x + y).collect(),
        );
    // Over all texels (the per-cluster layouts) and over the test texels (the shared basis).
    let psnr_of = |sq: f64, texels: usize| -10.0 * (sq.max(0.0) / (texels * vpt) as f64).log10();
    let psnr = |sq: f64| psnr_of(sq, n);
    let psnr_s = |sq: f64| psnr_of(sq, nt);
    println!("| layout | components | component bytes | PSNR (dB) |");
    println!("| --- | ---: | ---: | ---: |");
    for (k, &sq) in rgb_left.iter().enumerate() {
        let bytes = k * (nc * vpt + 2 * n);
        println!("| rgb | {k} | {:.2} MB | {:.2} |", bytes as f64 / 1e6, psnr(sq));
    }
    for (k, &sq) in sc_left.iter().enumerate() {
        let bytes = k * (nc * pairs + 6 * n);
        println!("| scalar | {k} | {:.2} MB | {:.2} |", bytes as f64 / 1e6, psnr(sq));
    }
    let name = format!("{local} local + global");
    for (k, &sq) in gl_left.iter().enumerate() {
        let bytes = k * (vpt + 2 * n);
        println!("| {name} | {k} | {:.2} MB | {:.2} |", bytes as f64 / 1e6, psnr_s(sq));
    }
    let gl_q = quantised_error(&test, vpt, &global.components, QUANTISED.2);
    println!();
    println!("Bases rounded to the 8-bit square curve, coefficients by least squares:");
    println!("| layout | components | PSNR (dB) |");
    println!("| --- | ---: | ---: |");
    println!("| rgb | {} | {:.2} |", QUANTISED.0, psnr(rgb_q));
    println!("| scalar | {} | {:.2} |", QUANTISED.1, psnr(sc_q));
    println!("| {name} | {} | {:.2} |", QUANTISED.2, psnr_s(gl_q));
    Ok(())
}
