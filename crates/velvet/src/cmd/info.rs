//! `velvet info`: describe a BTF or SPMM file.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use velvet_btf::bonn;
use velvet_btf::vbtf::{VbtfHeader, VbtfReader};
use velvet_btf::{BtfMeta, Sampling};

#[derive(Debug, clap::Args)]
pub struct Args {
    /// A .vbtf, .spmm, or Bonn file / archive / folder.
    #[arg(required_unless_present = "adapters")]
    pub file: Option<PathBuf>,
    /// List the GPU adapters this machine offers (names for `--adapter`) instead.
    #[arg(long)]
    pub adapters: bool,
    /// Skip the pass over the values (value range, non-finite count).
    #[arg(long)]
    pub no_stats: bool,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

/// [`Args`] with the file present.
struct ResolvedArgs {
    file: PathBuf,
    no_stats: bool,
    json: bool,
}

fn sampling_line(s: &Sampling) -> String {
    let rings: Vec<String> = s.rings().iter().map(|r| r.2.to_string()).collect();
    format!(
        "{} directions ({}), {} rings [{}], theta up to {:.1} deg",
        s.len(),
        s.kind().name(),
        rings.len(),
        rings.join(" "),
        s.max_theta().to_degrees()
    )
}

fn file_len(path: &Path) -> u64 {
    std::fs::metadata(path).map(|m| m.len()).unwrap_or(0)
}

fn fmt_bytes(b: u64) -> String {
    const U: [&str; 5] = ["B", "KiB", "MiB", "GiB", "TiB"];
    let mut v = b as f64;
    let mut i = 0;
    while v >= 1024.0 && i < U.len() - 1 {
        v /= 1024.0;
        i += 1;
    }
    if i == 0 { format!("{b} B") } else { format!("{v:.2} {}", U[i]) }
}

/// Value range of a `.vbtf` file by one streaming pass (memory: one block of texels).
/// Per-channel minimum, maximum and mean, and the count of non-finite values.
type ValueStats = ([f32; 3], [f32; 3], [f64; 3], u64);

fn vbtf_stats(path: &Path) -> Result<ValueStats> {
    let mut r = VbtfReader::open(path)?;
    let vpt = r.header().values_per_texel();
    let block = (4 << 20) / (vpt * 4).max(1);
    let block = block.max(1);
    let mut buf = vec![0f32; block * vpt];
    let (mut min, mut max, mut sum, mut bad) =
        ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3], [0f64; 3], 0u64);
    let mut count = 0u64;
    while r.texels_left() > 0 {
        let n = (r.texels_left() as usize).min(block);
        let out = &mut buf[..n * vpt];
        r.read_texels_f32(out)?;
        for px in out.chunks_exact(3) {
            for c in 0..3 {
                let x = px[c];
                if x.is_finite() {
                    min[c] = min[c].min(x);
                    max[c] = max[c].max(x);
                    sum[c] += x as f64;
                } else {
                    bad += 1;
                }
            }
            count += 1;
        }
    }
    let mean = sum.map(|s| if count > 0 { s / count as f64 } else { 0.0 });
    Ok((min, max, mean, bad))
}

/// What `info` prints of any BTF.
struct BtfSummary<'a> {
    format: &'a str,
    width: u32,
    height: u32,
    views: &'a Sampling,
    lights: &'a Sampling,
    storage: &'a str,
    meta: &'a BtfMeta,
}

fn print_btf_header(path: &Path, b: &BtfSummary<'_>) {
    println!("file:      {} ({})", path.display(), fmt_bytes(file_len(path)));
    println!("format:    {}", b.format);
    println!("material:  {}", if b.meta.material.is_empty() { "-" } else { &b.meta.material });
    println!("texels:    {} x {}", b.width, b.height);
    println!("tile:      {} mm", b.meta.tile_mm);
    println!("views:     {}", sampling_line(b.views));
    println!("lights:    {}", sampling_line(b.lights));
    println!("storage:   {}", b.storage);
    let raw8 = b.width as u64 * b.height as u64 * b.views.len() as u64 * b.lights.len() as u64 * 3;
    println!("raw size:  {} as 8-bit, {} as f16", fmt_bytes(raw8), fmt_bytes(raw8 * 2));
    if !b.meta.source.is_empty() {
        println!("source:    {}", b.meta.source);
    }
    if !b.meta.params.is_null() {
        println!("params:    {}", b.meta.params);
    }
}

fn info_vbtf(a: &ResolvedArgs) -> Result<()> {
    let h: VbtfHeader = velvet_btf::vbtf::read_header(&a.file)?;
    let stats = if a.no_stats { None } else { Some(vbtf_stats(&a.file)?) };
    if a.json {
        let mut j = serde_json::json!({
            "file": a.file, "format": "vbtf", "bytes": file_len(&a.file),
            "width": h.width, "height": h.height,
            "views": h.views.len(), "view_sampling": h.views.kind().name(),
            "lights": h.lights.len(), "light_sampling": h.lights.kind().name(),
            "storage": h.storage.name(), "meta": h.meta,
        });
        if let Some((min, max, mean, bad)) = stats {
            j["min"] = serde_json::json!(min);
            j["max"] = serde_json::json!(max);
            j["mean"] = serde_json::json!(mean);
            j["non_finite"] = serde_json::json!(bad);
        }
        println!("{}", serde_json::to_string_pretty(&j)?);
        return Ok(());
    }
    let summary = BtfSummary {
        format: "vbtf",
        width: h.width,
        height: h.height,
        views: &h.views,
        lights: &h.lights,
        storage: h.storage.name(),
        meta: &h.meta,
    };
    print_btf_header(&a.file, &summary);
    if let Some((min, max, mean, bad)) = stats {
        println!("min:       {:.6} {:.6} {:.6}", min[0], min[1], min[2]);
        println!("max:       {:.6} {:.6} {:.6}", max[0], max[1], max[2]);
        println!("mean:      {:.6} {:.6} {:.6}", mean[0], mean[1], mean[2]);
        println!("non-finite: {bad}");
    }
    Ok(())
}

fn info_spmm(a: &ResolvedArgs) -> Result<()> {
    let spmm = velvet_spmm::format::read(&a.file)?;
    let texels = spmm.texel_count();
    let lobes: usize = (0..texels).map(|t| spmm.lobe_count(t)).sum();
    let dict: usize = (0..spmm.n_clusters()).map(|c| spmm.cluster_lobes(c).len()).sum();
    let mut families = [0usize; 7];
    for t in 0..texels {
        for (lobe, _) in spmm.lobes_of(t) {
            families[lobe.model.id() as usize] += 1;
        }
    }
    let bytes = file_len(&a.file);
    let raw8 = texels as u64 * spmm.views().len() as u64 * spmm.lights().len() as u64 * 3;
    let ratio = raw8 as f64 / bytes.max(1) as f64;
    if a.json {
        let fam: serde_json::Map<String, serde_json::Value> = velvet_brdf::LobeModel::ALL
            .iter()
            .map(|m| (m.name().to_string(), serde_json::json!(families[m.id() as usize])))
            .collect();
        let j = serde_json::json!({
            "file": a.file, "format": "spmm", "bytes": bytes, "payload_bytes": spmm.payload_bytes(),
            "width": spmm.width(), "height": spmm.height(),
            "views": spmm.views().len(), "lights": spmm.lights().len(),
            "clusters": spmm.n_clusters(), "components": spmm.components(),
            "dictionary_lobes": dict, "mean_lobes_per_texel": lobes as f64 / texels.max(1) as f64,
            "lobe_families": fam, "compression_vs_8bit": ratio,
            "basis": spmm.basis_precision().name(),
            "residual_layout": spmm.residual_layout().name(),
            "texel_precision": spmm.texel_precision().name(),
            "meta": serde_json::to_value(spmm.meta())?,
        });
        println!("{}", serde_json::to_string_pretty(&j)?);
        return Ok(());
    }
    let m = spmm.meta();
    println!("file:       {} ({})", a.file.display(), fmt_bytes(bytes));
    println!("format:     spmm");
    println!("material:   {}", if m.material.is_empty() { "-" } else { &m.material });
    println!("texels:     {} x {}", spmm.width(), spmm.height());
    println!("tile:       {} mm", m.tile_mm);
    println!("views:      {}", sampling_line(spmm.views()));
    println!("lights:     {}", sampling_line(spmm.lights()));
    println!("clusters:   {}", spmm.n_clusters());
    println!("dictionary: {dict} lobes in all clusters");
    println!("lobes:      {:.2} per texel on average", lobes as f64 / texels.max(1) as f64);
    let fam: Vec<String> = velvet_brdf::LobeModel::ALL
        .iter()
        .filter(|m| families[m.id() as usize] > 0)
        .map(|m| format!("{} {}", m.name(), families[m.id() as usize]))
        .collect();
    println!("families:   {}", fam.join(", "));
    println!(
        "residual:   {} {} components per cluster ({} basis)",
        spmm.components(),
        spmm.residual_layout().name(),
        spmm.basis_precision().name()
    );
    println!("texel data: {}", spmm.texel_precision().describe());
    println!("payload:    {}", fmt_bytes(spmm.payload_bytes()));
    println!("ratio:      1:{ratio:.0} against the 8-bit BTF ({})", fmt_bytes(raw8));
    if !m.source.is_empty() {
        println!("source:     {}", m.source);
    }
    Ok(())
}

fn info_bonn(a: &ResolvedArgs) -> Result<()> {
    let format = bonn::detect(&a.file)?;
    let btf = bonn::open(&a.file, &bonn::ImportOptions::default())
        .with_context(|| format!("cannot read {}", a.file.display()))?;
    let st = btf.stats();
    if a.json {
        let j = serde_json::json!({
            "file": a.file, "format": format.describe(), "bytes": file_len(&a.file),
            "width": btf.width(), "height": btf.height(),
            "views": btf.n_views(), "lights": btf.n_lights(), "meta": btf.meta,
            "min": st.min, "max": st.max, "mean": st.mean, "non_finite": st.non_finite,
        });
        println!("{}", serde_json::to_string_pretty(&j)?);
        return Ok(());
    }
    let described = format.describe();
    let summary = BtfSummary {
        format: &described,
        width: btf.width(),
        height: btf.height(),
        views: btf.views(),
        lights: btf.lights(),
        storage: "(decoded as f16)",
        meta: &btf.meta,
    };
    print_btf_header(&a.file, &summary);
    println!("min:       {:.6} {:.6} {:.6}", st.min[0], st.min[1], st.min[2]);
    println!("max:       {:.6} {:.6} {:.6}", st.max[0], st.max[1], st.max[2]);
    println!("mean:      {:.6} {:.6} {:.6}", st.mean[0], st.mean[1], st.mean[2]);
    println!("non-finite: {}", st.non_finite);
    Ok(())
}

pub fn run(a: Args) -> Result<()> {
    if a.adapters {
        let list = velvet_gpu::list_adapters();
        if list.is_empty() {
            anyhow::bail!("{}", velvet_gpu::NO_ADAPTER_HELP);
        }
        for i in list {
            println!(
                "{} ({:?}, {:?}, driver {} {})",
                i.name, i.backend, i.device_type, i.driver, i.driver_info
            );
        }
        return Ok(());
    }
    let file = a.file.clone().expect("clap requires a file without --adapters");
    let a = ResolvedArgs { file, no_stats: a.no_stats, json: a.json };
    match super::file_kind(&a.file) {
        super::FileKind::Vbtf => info_vbtf(&a),
        super::FileKind::Spmm => info_spmm(&a),
        super::FileKind::Bonn => info_bonn(&a),
    }
}
