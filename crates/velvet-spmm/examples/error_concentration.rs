//! How concentrated an SPMM's error at the captured directions is: the PSNR (linear, peak 1)
//! left if each texel's S worst (view, light) pairs were stored exactly, for S = 0, 1, 2, 4,
//! ..., 64, and what that would cost at 8 bytes a pair (a u16 pair index and RGB f16). Needs
//! the BTF the SPMM was fitted to.
//!
//!     cargo run --release -p velvet-spmm --example error_concentration -- m.vbtf m.spmm

use rayon::prelude::*;

mod common;

use common::Error;

fn main() -> Result<(), Error> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [btf_path, spmm_path] = &args[..] else {
        return Err("usage: error_concentration M.vbtf M.spmm".into());
    };
    let (btf, m) = common::read_pair(btf_path, spmm_path)?;
    let vpt = m.values_per_texel();
    let pairs = vpt / 3;
    let worst = [0usize, 1, 2, 4, 8, 16, 32, 64];
    let n = m.texel_count();
    let all = Some(m.components());
    // Per S, the squared error left over all texels.
    let left: Vec<f64> = (0..n)
        .into_par_iter()
        .map_init(
            || (vec![0f32; vpt], vec![0f32; vpt], vec![0f64; pairs]),
            |(b, a, e), t| {
                btf.texel_abrdf(t, b);
                m.eval_texel_captured(t, all, a);
                for (p, ep) in e.iter_mut().enumerate() {
                    *ep = (3 * p..3 * p + 3).map(|i| ((b[i] - a[i]) as f64).powi(2)).sum();
                }
                e.sort_unstable_by(|x, y| y.total_cmp(x));
                let total: f64 = e.iter().sum();
                worst.iter().map(|&s| total - e[..s.min(pairs)].iter().sum::<f64>()).collect()
            },
        )
        .reduce(|| vec![0f64; worst.len()], |a, b| a.iter().zip(&b).map(|(x, y)| x + y).collect());
    println!("| worst pairs per texel stored exactly | PSNR (dB) | added bytes |");
    println!("| ---: | ---: | ---: |");
    for (s, sq) in worst.iter().zip(&left) {
        let mse = sq / (n * vpt) as f64;
        println!("| {s} | {:.2} | {:.2} MB |", -10.0 * mse.log10(), (8 * s * n) as f64 / 1e6);
    }
    Ok(())
}
