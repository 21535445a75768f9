//! What the 8-bit GPU basis costs and saves, per material: PSNR of the SPMM against its BTF at
//! the captured directions with the stored basis and with the dequantised 8-bit basis (the
//! CPU evaluation, which the GPU matches), GPU heap bytes of both layouts, and the naga cost
//! model's bytes per residual tap and per evaluation (an added light). Needs no GPU.
//!
//!     cargo run --release -p velvet-gpu --example basis_quality -- A.vbtf A.spmm [B.vbtf B.spmm ...]

use std::path::Path;
use std::sync::Arc;

use glam::Vec3;
use velvet_gpu::basis::{Curve, GpuBasis, dequantised, quantise_basis};
use velvet_gpu::layout::basis_pair_words;
use velvet_gpu::material::{MaterialData, ResolvedMaterial, pack_materials};
use velvet_gpu::micro::{SpmmEvalCost, SpmmStats};
use velvet_spmm::fit::NoProgress;
use velvet_spmm::model::Spmm;
use velvet_spmm::quality::measure::captured_errors;

type Error = Box<dyn std::error::Error>;

fn resolved(name: &str, model: Arc<Spmm>) -> ResolvedMaterial {
    ResolvedMaterial {
        name: name.into(),
        data: MaterialData::Spmm { model, tile_mm: 10.0, rotation_deg: 0.0, residual: true },
        mirror: Vec3::ZERO,
        file: None,
    }
}

/// Heap bytes of `materials` packed with `basis`.
fn heap_bytes(materials: &[ResolvedMaterial], basis: GpuBasis) -> Result<u64, Error> {
    Ok(pack_materials(materials, basis)?.heap.words().len() as u64 * 4)
}

fn mib(bytes: u64) -> f64 {
    bytes as f64 / (1 << 20) as f64
}

fn main() -> Result<(), Error> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.is_empty() || !args.len().is_multiple_of(2) {
        return Err("usage: basis_quality A.vbtf A.spmm [B.vbtf B.spmm ...]".into());
    }
    let mut all = Vec::new();
    println!(
        "| material | K | clusters | PSNR analytic | PSNR stored basis | PSNR u8 basis | \
         PSNR u8sq basis | weighted PSNR stored / u8 / u8sq | largest u8 basis error / scale |"
    );
    println!("| --- | --- | --- | --- | --- | --- | --- | --- | --- |");
    for pair in args.chunks(2) {
        let (btf_path, spmm_path) = (Path::new(&pair[0]), Path::new(&pair[1]));
        let name = spmm_path.file_stem().and_then(|s| s.to_str()).unwrap_or("spmm").to_string();
        let btf =
            velvet_btf::vbtf::read(btf_path).map_err(|e| format!("{}: {e}", btf_path.display()))?;
        let model = velvet_spmm::format::read(spmm_path)
            .map_err(|e| format!("{}: {e}", spmm_path.display()))?;
        let deq = dequantised(&model, Curve::Linear)?;
        let deq_sq = dequantised(&model, Curve::Square)?;
        let texels: Vec<usize> = (0..model.texel_count()).collect();
        let stored = captured_errors(&btf, &model, &texels, true, &NoProgress)?;
        let u8e = captured_errors(&btf, &deq, &texels, true, &NoProgress)?;
        let sqe = captured_errors(&btf, &deq_sq, &texels, true, &NoProgress)?;
        let full = |e: &velvet_spmm::quality::CapturedErrors| e.levels.last().cloned().unwrap();
        let (fs, fu, fq) = (full(&stored), full(&u8e), full(&sqe));
        // Largest |B - deq(B)| over the vector's scale, over every vector (bound: 1/254).
        let q = quantise_basis(&model, Curve::Linear);
        let mut worst = 0f64;
        for (c, vectors) in q.iter().enumerate() {
            for (k, v) in vectors.iter().enumerate() {
                let b =
                    if k == 0 { model.cluster_mean(c) } else { model.cluster_component(c, k - 1) };
                let d = if k == 0 { deq.cluster_mean(c) } else { deq.cluster_component(c, k - 1) };
                if v.scale > 0.0 {
                    let e = b.iter().zip(d).map(|(x, y)| (x - y).abs()).fold(0f32, f32::max);
                    worst = worst.max((e / v.scale) as f64);
                }
            }
        }
        println!(
            "| {name} | {} | {} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} / {:.2} / {:.2} | 1/{:.1} |",
            model.components(),
            model.n_clusters(),
            stored.levels[0].psnr_db,
            fs.psnr_db,
            fu.psnr_db,
            fq.psnr_db,
            fs.weighted_psnr_db.unwrap_or(f64::NAN),
            fu.weighted_psnr_db.unwrap_or(f64::NAN),
            fq.weighted_psnr_db.unwrap_or(f64::NAN),
            1.0 / worst
        );
        all.push((name, Arc::new(model)));
    }

    println!();
    println!(
        "| material | basis | basis pair bytes | basis MiB | heap MiB | tap bytes | bytes per \
         evaluation (added light) | bytes per hit |"
    );
    println!("| --- | --- | --- | --- | --- | --- | --- | --- |");
    for (name, model) in &all {
        let one = [resolved(name, model.clone())];
        for basis in [GpuBasis::Stored, GpuBasis::Snorm8, GpuBasis::Snorm8Sq] {
            let format = basis.format(model.basis_precision());
            let pair = basis_pair_words(model.components() + 1, format) * 4;
            let pairs = model.views().len() * model.lights().len();
            let basis_bytes = (model.n_clusters() * pairs * pair) as u64;
            let cost = SpmmEvalCost::of(&SpmmStats::of(model, basis)?, None);
            println!(
                "| {name} | {} | {pair} | {:.2} | {:.2} | {:.0} | {:.0} | {:.0} |",
                format.name(),
                mib(basis_bytes),
                mib(heap_bytes(&one, basis)?),
                cost.tap_bytes,
                cost.bytes,
                cost.hit_bytes
            );
        }
    }
    let every: Vec<ResolvedMaterial> = all.iter().map(|(n, m)| resolved(n, m.clone())).collect();
    let (s, u) = (heap_bytes(&every, GpuBasis::Stored)?, heap_bytes(&every, GpuBasis::Snorm8)?);
    println!();
    println!(
        "all {} materials in one heap: stored {:.2} MiB, u8 {:.2} MiB ({:.1} %)",
        every.len(),
        mib(s),
        mib(u),
        100.0 * u as f64 / s as f64
    );
    Ok(())
}
