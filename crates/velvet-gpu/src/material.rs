//! Scene materials resolved to data ([`MaterialData`]: files loaded) and packed into the heap
//! ([`pack_materials`]); see [`crate::layout`] for the packed layout.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use glam::Vec3;
use half::f16;
use velvet_btf::interp::{DirectionTable, Outside, Projection, RECORD_LEN};
use velvet_btf::{Btf, BtfData, Sampling};
use velvet_scene::{Material, MaterialKind};
use velvet_spmm::model::{ResidualLayout, Spmm, q8_decode, q8_encode};

use crate::basis::{GpuBasis, pack_snorm8_bytes, pack_snorm8_pair, quantise_basis};
use crate::error::{GpuError, Result};
use crate::heap::HeapBuilder;
use crate::layout::{
    BasisFormat, GpuMaterial, LOBE_WORDS, MAT_RESIDUAL_OFF, MAT_RESIDUAL_SCALAR, MaterialKindId,
    TABLE_WORDS, basis_pair_words, scalar_coeff_stride, scalar_mean_scale_word, scalar_pair_words,
    scalar_scale_stride,
};

/// What a material slot renders with, files loaded.
#[derive(Clone, Debug)]
pub enum MaterialData {
    /// Lambertian, linear RGB albedo.
    Lambert { albedo: Vec3 },
    /// GGX over Lambert (see [`velvet_scene::MaterialKind::Ggx`]).
    Ggx { albedo: Vec3, roughness: f32, f0: Vec3 },
    /// Ideal mirror (its reflectance is the material's `mirror`).
    Mirror,
    /// An SPMM tiled every `tile_mm` millimetres, rotated by `rotation_deg`; `residual: false`
    /// evaluates the analytic part only.
    Spmm { model: Arc<Spmm>, tile_mm: f32, rotation_deg: f32, residual: bool },
    /// A raw BTF (the ground truth), tiled like an SPMM.
    Btf { btf: Arc<Btf>, tile_mm: f32, rotation_deg: f32 },
}

/// The largest residual component count K among `materials`' SPMMs (0 without any).
pub fn max_components<'a>(materials: impl IntoIterator<Item = &'a MaterialData>) -> u32 {
    materials
        .into_iter()
        .filter_map(|m| match m {
            MaterialData::Spmm { model, .. } => Some(model.components() as u32),
            _ => None,
        })
        .max()
        .unwrap_or(0)
}

/// One material slot of the scene.
#[derive(Clone, Debug)]
pub struct ResolvedMaterial {
    /// The scene material's name.
    pub name: String,
    /// Its data.
    pub data: MaterialData,
    /// Linear RGB reflectance of the added ideal mirror reflection.
    pub mirror: Vec3,
    /// The file it came from, if any.
    pub file: Option<PathBuf>,
}

/// Loaded material files, shared between slots that name the same file.
#[derive(Debug, Default)]
pub struct MaterialCache {
    spmm: HashMap<PathBuf, Arc<Spmm>>,
    btf: HashMap<PathBuf, Arc<Btf>>,
}

impl MaterialCache {
    /// An empty cache.
    pub fn new() -> MaterialCache {
        MaterialCache::default()
    }

    /// The SPMM in `file` (loaded once).
    pub fn spmm(&mut self, name: &str, file: &Path) -> Result<Arc<Spmm>> {
        if let Some(m) = self.spmm.get(file) {
            return Ok(m.clone());
        }
        let m = Arc::new(velvet_spmm::format::read(file).map_err(|e| GpuError::Material {
            name: name.into(),
            file: file.into(),
            message: e.to_string(),
        })?);
        self.spmm.insert(file.into(), m.clone());
        Ok(m)
    }

    /// Whether the BTF in `file` is loaded.
    pub fn has_btf(&self, file: &Path) -> bool {
        self.btf.contains_key(file)
    }

    /// Takes `btf`, loaded elsewhere (another cache, on another thread), as the BTF in `file`.
    pub fn insert_btf(&mut self, file: &Path, btf: Arc<Btf>) {
        self.btf.insert(file.into(), btf);
    }

    /// The BTF in `file` (`.vbtf`, or any Bonn format; loaded once, as f16).
    pub fn btf(&mut self, name: &str, file: &Path) -> Result<Arc<Btf>> {
        if let Some(b) = self.btf.get(file) {
            return Ok(b.clone());
        }
        let err =
            |e: String| GpuError::Material { name: name.into(), file: file.into(), message: e };
        let is_vbtf = file.extension().is_some_and(|e| e.eq_ignore_ascii_case("vbtf"));
        let btf = if is_vbtf {
            velvet_btf::vbtf::read(file).map_err(|e| err(e.to_string()))?
        } else {
            velvet_btf::bonn::open(file, &Default::default()).map_err(|e| err(e.to_string()))?
        };
        let b = Arc::new(btf);
        self.btf.insert(file.into(), b.clone());
        Ok(b)
    }
}

/// Resolves scene materials (name, material) to data, loading files through `cache`.
///
/// # Errors
/// [`GpuError::Material`] naming the material and file that failed.
pub fn resolve_materials(
    materials: &[(String, Material)],
    cache: &mut MaterialCache,
) -> Result<Vec<ResolvedMaterial>> {
    materials
        .iter()
        .map(|(name, m)| {
            let data = match &m.kind {
                MaterialKind::Lambert { albedo } => MaterialData::Lambert { albedo: *albedo },
                MaterialKind::Ggx { albedo, roughness, f0 } => {
                    MaterialData::Ggx { albedo: *albedo, roughness: *roughness, f0: *f0 }
                }
                MaterialKind::Mirror { .. } => MaterialData::Mirror,
                MaterialKind::Spmm { file, tile_mm, rotation_deg } => MaterialData::Spmm {
                    model: cache.spmm(name, file)?,
                    tile_mm: *tile_mm,
                    rotation_deg: *rotation_deg,
                    residual: true,
                },
                MaterialKind::Btf { file, tile_mm, rotation_deg } => MaterialData::Btf {
                    btf: cache.btf(name, file)?,
                    tile_mm: *tile_mm,
                    rotation_deg: *rotation_deg,
                },
            };
            let mirror = match &m.kind {
                MaterialKind::Mirror { reflectance } => *reflectance,
                _ => m.mirror,
            };
            Ok(ResolvedMaterial {
                name: name.clone(),
                data,
                mirror,
                file: m.file().map(Into::into),
            })
        })
        .collect()
}

/// Direction tables already packed, by sampling (materials over the same sampling share them).
#[derive(Default)]
struct TableCache {
    tables: Vec<(Sampling, u32)>,
}

impl TableCache {
    fn get(&mut self, heap: &mut HeapBuilder, sampling: &Sampling) -> Result<u32> {
        if let Some((_, at)) = self.tables.iter().find(|(s, _)| s == sampling) {
            return Ok(*at);
        }
        let table = DirectionTable::new(sampling, Projection::default(), Outside::default())
            .map_err(|e| GpuError::Invalid(format!("direction table: {e}")))?;
        let at = pack_table(heap, &table)?;
        self.tables.push((sampling.clone(), at));
        Ok(at)
    }
}

/// Packs a direction table: header, records, cell starts, cell references. Returns the
/// header's offset.
pub fn pack_table(heap: &mut HeapBuilder, table: &DirectionTable) -> Result<u32> {
    let header = heap.push_zeros(TABLE_WORDS, "direction table")?;
    let records: Vec<f32> = table.triangles().iter().flatten().copied().collect();
    debug_assert_eq!(records.len() % RECORD_LEN, 0);
    heap.align(4, "direction table")?;
    let rec = heap.push_f32s(&records, "direction table")?;
    let starts = heap.push_u32s(table.cell_starts(), "direction table")?;
    let refs = heap.push_u32s(table.cell_refs(), "direction table")?;
    let g = table.grid();
    let z_weight = match table.projection() {
        Projection::Parabolic => 1.0f32,
        Projection::Orthographic => 0.0,
    };
    let h = [
        g.origin[0].to_bits(),
        g.origin[1].to_bits(),
        g.cell_size[0].to_bits(),
        g.cell_size[1].to_bits(),
        g.inv_cell_size[0].to_bits(),
        g.inv_cell_size[1].to_bits(),
        g.resolution[0],
        g.resolution[1],
        z_weight.to_bits(),
        rec,
        starts,
        refs,
    ];
    heap.words_mut()[header as usize..header as usize + TABLE_WORDS].copy_from_slice(&h);
    Ok(header)
}

/// The 16 heap words of a dictionary lobe (`lobes.wgsl`).
pub fn lobe_words(lobe: &velvet_brdf::Lobe) -> [u32; LOBE_WORDS] {
    let mut w = [0u32; LOBE_WORDS];
    w[0] = lobe.model.id() as u32;
    for (i, c) in lobe.model.kernel_constants(&lobe.params).iter().enumerate() {
        w[1 + i] = c.to_bits();
    }
    for (a, axis) in [lobe.frame.x, lobe.frame.y, lobe.frame.z].iter().enumerate() {
        for k in 0..3 {
            w[6 + 3 * a + k] = axis[k].to_bits();
        }
    }
    w
}

/// Where an SPMM's edit-able arrays live in the heap (for in-place updates).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct SpmmOffsets {
    /// Offset of the lobe weights (3 f32 per slot).
    pub weights: u32,
    /// Offset of the dictionary (16 words per lobe).
    pub dict: u32,
}

/// How `m`'s residual basis is packed under `basis`: [`GpuBasis::format`], except that scalar
/// components are always packed with an 8-bit basis (on the square curve for a model stored as
/// f16 or f32; `layout`).
pub fn gpu_basis_format(m: &Spmm, basis: GpuBasis) -> BasisFormat {
    match basis.format(m.basis_precision()) {
        BasisFormat::F16 | BasisFormat::F32 if m.residual_layout() == ResidualLayout::Scalar => {
            BasisFormat::Snorm8Sq
        }
        f => f,
    }
}

/// The 8-bit coefficient words of a scalar-layout model, [`scalar_coeff_stride`] per texel
/// (`layout`): each texel's `3 K` coefficients as the codes and power-of-two scale of
/// `TexelPrecision::Q8` (for a q8 model the codes it stores, since rounding its decoded values
/// gives them back), in 16-byte groups of four components, `2^e` in word 3.
fn scalar_coefficient_words(m: &Spmm) -> Vec<u32> {
    let k = m.components();
    let stride = scalar_coeff_stride(k);
    let mut words = vec![0u32; m.texel_count() * stride];
    if k == 0 {
        return words;
    }
    let mut codes = Vec::with_capacity(3 * k);
    for (t, out) in words.chunks_exact_mut(stride).enumerate() {
        let e = q8_encode(m.coefficients(t), &mut codes);
        for (i, &q) in codes.iter().enumerate() {
            let (group, byte) = (i / 12, i % 12);
            out[4 * group + byte / 4] |= (q as u8 as u32) << (8 * (byte % 4));
        }
        out[3] = q8_decode(1, e).to_bits();
    }
    words
}

/// Packs one SPMM with its basis as `basis` says; fills the SPMM fields of `g`.
fn pack_spmm(
    heap: &mut HeapBuilder,
    tables: &mut TableCache,
    name: &str,
    m: &Spmm,
    basis: GpuBasis,
    g: &mut GpuMaterial,
) -> Result<SpmmOffsets> {
    let n = m.texel_count();
    let max_lobes = (0..n).map(|t| m.lobe_count(t)).max().unwrap_or(0).max(1);
    let slots =
        n.checked_mul(max_lobes).filter(|s| *s < u32::MAX as usize / 3).ok_or_else(|| {
            GpuError::TooLarge(format!("material `{name}`: too many lobe slots for the GPU layout"))
        })?;
    let mut counts = Vec::with_capacity(n);
    let mut indices = vec![0u16; slots];
    let mut weights = vec![0f32; slots * 3];
    for t in 0..n {
        let r = m.lobe_range(t);
        counts.push(r.len() as u8);
        for (j, i) in r.enumerate() {
            let s = t * max_lobes + j;
            indices[s] = m.lobe_indices()[i];
            weights[s * 3..s * 3 + 3].copy_from_slice(&m.lobe_weights()[i]);
        }
    }
    g.kind = MaterialKindId::Spmm as u32;
    g.width = m.width();
    g.height = m.height();
    g.n_views = m.views().len() as u32;
    g.n_lights = m.lights().len() as u32;
    g.components = m.components() as u32;
    g.max_lobes = max_lobes as u32;
    let what = format!("material `{name}`");
    g.clusters = heap.push_bytes(m.cluster_ids(), &what)?;
    g.counts = heap.push_bytes(&counts, &what)?;
    g.indices = heap.push_u16s(&indices, &what)?;
    g.weights = heap.push_f32s(&weights, &what)?;
    let scalar = m.residual_layout() == ResidualLayout::Scalar;
    let format = gpu_basis_format(m, basis);
    let k = m.components();
    // The 8-bit basis: per cluster its K + 1 quantised vectors; the texels' coefficients carry
    // the component scales, and the mean's scale follows them (see `layout`). A model stored
    // as snorm8 holds the decoded values, which quantise back to its stored codes and scales.
    // Lobe weights and coefficients stored as f16 are held as the f32 values they are. Scalar
    // components keep 8-bit coefficients (a q8 model's own codes) and a scale table per
    // cluster instead.
    let curve = format.curve();
    let snorm8 = curve.is_some();
    let quantised = curve.map(|c| quantise_basis(m, c)).unwrap_or_default();
    g.coeffs = if scalar {
        let words = scalar_coefficient_words(m);
        heap.align(4, &what)?;
        let at = heap.push_u32s(&words, &what)?;
        let stride = scalar_scale_stride(k);
        let mut scales = vec![0f32; m.n_clusters() * stride];
        for (out, vectors) in scales.chunks_exact_mut(stride).zip(&quantised) {
            for (o, v) in out[..k].iter_mut().zip(&vectors[1..]) {
                *o = v.scale;
            }
            out[scalar_mean_scale_word(k)] = vectors[0].scale;
        }
        heap.align(4, &what)?;
        g.scales = heap.push_f32s(&scales, &what)?;
        at
    } else if snorm8 {
        let mut coeffs = Vec::with_capacity(n * (k + 1));
        for t in 0..n {
            let vectors = &quantised[m.cluster_of(t)];
            let c = m.coefficients(t);
            coeffs.extend((0..k).map(|i| c[i] * vectors[i + 1].scale));
            coeffs.push(vectors[0].scale);
        }
        heap.push_f32s(&coeffs, &what)?
    } else {
        heap.push_f32s(m.all_coefficients(), &what)?
    };
    g.dict_offsets = heap.push_u32s(&m.dictionary_offsets()[..m.n_clusters()], &what)?;
    let dict: Vec<u32> = m.dictionary().iter().flat_map(lobe_words).collect();
    heap.align(4, &what)?;
    g.dict = heap.push_u32s(&dict, &what)?;
    // Basis reordered to [cluster][pair][k][rgb]: the K + 1 vectors of a tap are contiguous,
    // each pair padded to a multiple of 4 words.
    let k1 = k + 1;
    let pairs = m.views().len() * m.lights().len();
    let per = if scalar { scalar_pair_words(k) } else { basis_pair_words(k1, format) };
    let total = m.n_clusters() * pairs * per;
    heap.align(4, &what)?;
    g.basis = heap.push_zeros(total, &what)?;
    {
        let words = &mut heap.words_mut()[g.basis as usize..g.basis as usize + total];
        let mut halves = vec![f16::ZERO; 2 * per];
        for c in 0..m.n_clusters() {
            let vectors: Vec<&[f32]> = (0..k1)
                .map(|k| if k == 0 { m.cluster_mean(c) } else { m.cluster_component(c, k - 1) })
                .collect();
            for p in 0..pairs {
                let at = (c * pairs + p) * per;
                let pair = &mut words[at..at + per];
                match format {
                    _ if scalar => {
                        let q = &quantised[c];
                        let code = |j: usize| {
                            if j < 3 { q[0].codes[p * 3 + j] } else { q[j - 2].codes[p] }
                        };
                        pack_snorm8_bytes(3 + k, code, pair);
                    }
                    BasisFormat::Snorm8 | BasisFormat::Snorm8Sq => {
                        let q = &quantised[c];
                        pack_snorm8_pair(k1, |k, ch| q[k].codes[p * 3 + ch], pair);
                    }
                    BasisFormat::F16 => {
                        for (k, v) in vectors.iter().enumerate() {
                            for ch in 0..3 {
                                halves[3 * k + ch] = f16::from_f32(v[p * 3 + ch]);
                            }
                        }
                        for (i, w) in pair.iter_mut().enumerate() {
                            *w = halves[2 * i].to_bits() as u32
                                | (halves[2 * i + 1].to_bits() as u32) << 16;
                        }
                    }
                    BasisFormat::F32 => {
                        for (k, v) in vectors.iter().enumerate() {
                            for ch in 0..3 {
                                pair[4 * k + ch] = v[p * 3 + ch].to_bits();
                            }
                        }
                    }
                }
            }
        }
    }
    g.flags |= format.flag() | if scalar { MAT_RESIDUAL_SCALAR } else { 0 };
    g.view_table = tables.get(heap, m.views())?;
    g.light_table = tables.get(heap, m.lights())?;
    Ok(SpmmOffsets { weights: g.weights, dict: g.dict })
}

/// Packs a raw BTF as f16; fills the BTF fields of `g`.
fn pack_btf(
    heap: &mut HeapBuilder,
    tables: &mut TableCache,
    name: &str,
    b: &Btf,
    g: &mut GpuMaterial,
) -> Result<()> {
    let what = format!("material `{name}`");
    let values = b.value_count();
    if values as u64 >= u32::MAX as u64 {
        return Err(GpuError::TooLarge(format!(
            "{what}: a raw BTF of {values} values is too large for the GPU layout (at most 2^32)"
        )));
    }
    g.kind = MaterialKindId::Btf as u32;
    g.width = b.width();
    g.height = b.height();
    g.n_views = b.views().len() as u32;
    g.n_lights = b.lights().len() as u32;
    g.btf = match b.data() {
        BtfData::F16(v) => heap.push_f16s(v, &what)?,
        BtfData::F32(v) => {
            let h: Vec<f16> = v.iter().map(|&x| f16::from_f32(x)).collect();
            heap.push_f16s(&h, &what)?
        }
    };
    g.view_table = tables.get(heap, b.views())?;
    g.light_table = tables.get(heap, b.lights())?;
    Ok(())
}

/// The packed material table and heap of a scene.
#[derive(Clone, Debug, Default)]
pub struct PackedMaterials {
    /// One entry per material id.
    pub materials: Vec<GpuMaterial>,
    /// The heap words.
    pub heap: HeapBuilder,
    /// Per material, where its SPMM arrays are (None for other kinds).
    pub spmm: Vec<Option<SpmmOffsets>>,
}

/// Material fields and SPMM offsets of data already packed, by the address of the loaded model.
type Packed = HashMap<usize, (GpuMaterial, Option<SpmmOffsets>)>;

/// The data of the model at address `key` packed once: the first time `pack` fills `g` (and
/// returns the SPMM offsets, if any), later times `g` gets the fields packed then.
fn pack_once(
    packed: &mut Packed,
    key: usize,
    g: &mut GpuMaterial,
    pack: impl FnOnce(&mut GpuMaterial) -> Result<Option<SpmmOffsets>>,
) -> Result<Option<SpmmOffsets>> {
    if let Some(&(shared, offsets)) = packed.get(&key) {
        *g = shared;
        return Ok(offsets);
    }
    let offsets = pack(g)?;
    packed.insert(key, (*g, offsets));
    Ok(offsets)
}

/// Packs resolved materials (material id = index), SPMM residual bases as `basis` says. Slots
/// bound to the same loaded SPMM or BTF (the same `Arc`) share one copy of its data on the
/// heap; each keeps its own tiling, rotation, mirror and residual switch.
///
/// # Errors
/// [`GpuError::TooLarge`] when the data exceeds the layout's limits.
pub fn pack_materials(materials: &[ResolvedMaterial], basis: GpuBasis) -> Result<PackedMaterials> {
    let mut heap = HeapBuilder::new();
    // Word 0 is never a valid offset of anything: keep one zero word so bad offsets read 0.
    heap.push_zeros(1, "heap")?;
    let mut tables = TableCache::default();
    let mut out = Vec::with_capacity(materials.len().max(1));
    let mut spmm = Vec::with_capacity(materials.len());
    // Data already packed: its material fields before the slot's own settings.
    let mut packed = Packed::new();
    for r in materials {
        let mut g = GpuMaterial::default();
        let rotation = |deg: f32| deg.to_radians().sin_cos();
        let mut offsets = None;
        match &r.data {
            MaterialData::Lambert { albedo } => {
                g.kind = MaterialKindId::Lambert as u32;
                g.albedo = albedo.extend(0.0).to_array();
            }
            MaterialData::Ggx { albedo, roughness, f0 } => {
                g.kind = MaterialKindId::Ggx as u32;
                g.albedo = albedo.extend(roughness * roughness).to_array();
                g.f0 = f0.extend(0.0).to_array();
            }
            MaterialData::Mirror => g.kind = MaterialKindId::Mirror as u32,
            MaterialData::Spmm { model, tile_mm, rotation_deg, residual } => {
                offsets = pack_once(&mut packed, Arc::as_ptr(model) as usize, &mut g, |g| {
                    pack_spmm(&mut heap, &mut tables, &r.name, model, basis, g).map(Some)
                })?;
                if !residual {
                    g.flags |= MAT_RESIDUAL_OFF;
                }
                g.f0[3] = 1000.0 / tile_mm;
                (g.rot_sin, g.mirror[3]) = rotation(*rotation_deg);
            }
            MaterialData::Btf { btf, tile_mm, rotation_deg } => {
                pack_once(&mut packed, Arc::as_ptr(btf) as usize, &mut g, |g| {
                    pack_btf(&mut heap, &mut tables, &r.name, btf, g).map(|()| None)
                })?;
                g.f0[3] = 1000.0 / tile_mm;
                (g.rot_sin, g.mirror[3]) = rotation(*rotation_deg);
            }
        }
        if !matches!(r.data, MaterialData::Spmm { .. } | MaterialData::Btf { .. }) {
            g.mirror[3] = 1.0;
        }
        g.mirror[0] = r.mirror.x;
        g.mirror[1] = r.mirror.y;
        g.mirror[2] = r.mirror.z;
        out.push(g);
        spmm.push(offsets);
    }
    if out.is_empty() {
        out.push(GpuMaterial::default());
    }
    Ok(PackedMaterials { materials: out, heap, spmm })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::basis::Curve;
    use crate::layout::{MAT_BASIS_SNORM8, MAT_BASIS_SQUARE};
    use crate::test_models::{small_scalar_spmm, small_spmm};
    use velvet_spmm::model::{BasisPrecision, TexelPrecision};

    fn pack(model: Spmm, basis: GpuBasis) -> PackedMaterials {
        let r = ResolvedMaterial {
            name: "m".into(),
            data: MaterialData::Spmm {
                model: Arc::new(model),
                tile_mm: 10.0,
                rotation_deg: 0.0,
                residual: true,
            },
            mirror: Vec3::ZERO,
            file: None,
        };
        pack_materials(&[r], basis).unwrap()
    }

    #[test]
    fn a_stored_snorm8_model_with_f16_texel_data_packs_as_snorm8() {
        let cases = [
            (BasisPrecision::Snorm8, BasisFormat::Snorm8, GpuBasis::Snorm8),
            (BasisPrecision::Snorm8Sq, BasisFormat::Snorm8Sq, GpuBasis::Snorm8Sq),
        ];
        for ((precision, format, upload), k) in
            cases.into_iter().flat_map(|c| [0, 3, 8].map(|k| (c, k)))
        {
            let curve = precision.curve().unwrap();
            let m = small_spmm(k, precision, TexelPrecision::F16);
            let stored = pack(m.clone(), GpuBasis::Stored);
            let g = stored.materials[0];
            assert_eq!(BasisFormat::of_flags(g.flags), format);
            assert_ne!(g.flags & MAT_BASIS_SNORM8, 0);
            assert_eq!(g.flags & MAT_BASIS_SQUARE != 0, curve == Curve::Square);
            // The same heap as quantising at upload, and as the same values held at f32.
            assert_eq!(stored.heap.words(), pack(m.clone(), upload).heap.words());
            let mut parts = m.clone().into_parts();
            parts.basis_precision = BasisPrecision::F32;
            parts.texel_precision = TexelPrecision::F32;
            let f32_model = Spmm::from_parts(parts).unwrap();
            assert_eq!(stored.heap.words(), pack(f32_model, upload).heap.words());
            // Weights and coefficients (times the component scales; the mean's scale last)
            // are the f16 values as f32.
            let w = stored.heap.words();
            let q = quantise_basis(&m, curve);
            let max_lobes = g.max_lobes as usize;
            for t in 0..m.texel_count() {
                for (j, i) in m.lobe_range(t).enumerate() {
                    let at = g.weights as usize + 3 * (t * max_lobes + j);
                    for ch in 0..3 {
                        let x = m.lobe_weights()[i][ch];
                        assert_eq!(f16::from_f32(x).to_f32(), x);
                        assert_eq!(w[at + ch], x.to_bits(), "texel {t} lobe {j}");
                    }
                }
                let vectors = &q[m.cluster_of(t)];
                let at = g.coeffs as usize + (k + 1) * t;
                for (i, &c) in m.coefficients(t).iter().enumerate() {
                    assert_eq!(f16::from_f32(c).to_f32(), c);
                    assert_eq!(w[at + i], (c * vectors[i + 1].scale).to_bits());
                }
                assert_eq!(w[at + k], vectors[0].scale.to_bits());
            }
            // Basis byte 3 k + channel of pair p: the stored code.
            let (pairs, per) = (12, basis_pair_words(k + 1, format));
            for (c, vectors) in q.iter().enumerate() {
                for p in 0..pairs {
                    for (j, v) in vectors.iter().enumerate() {
                        for ch in 0..3 {
                            let b = 3 * j + ch;
                            let word = w[g.basis as usize + (c * pairs + p) * per + b / 4];
                            assert_eq!((word >> (8 * (b % 4))) as u8 as i8, v.codes[3 * p + ch]);
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn f16_texel_data_packs_like_the_same_values_at_f32() {
        for basis in [BasisPrecision::F16, BasisPrecision::F32] {
            let m = small_spmm(4, basis, TexelPrecision::F16);
            let mut parts = m.clone().into_parts();
            parts.texel_precision = TexelPrecision::F32;
            let same = Spmm::from_parts(parts).unwrap();
            let (a, b) = (pack(m, GpuBasis::Stored), pack(same, GpuBasis::Stored));
            assert_eq!(a.heap.words(), b.heap.words());
            assert_eq!(a.materials[0].flags, b.materials[0].flags);
        }
    }

    #[test]
    fn scalar_coefficients_pack_as_8bit_codes_beside_a_scale_table_per_cluster() {
        use crate::basis::gpu_reference;
        use crate::layout::{scalar_coeff_stride, scalar_scale_stride};
        for (k, texel) in [0, 1, 4, 5, 18].into_iter().flat_map(|k| {
            [TexelPrecision::Q8, TexelPrecision::F32, TexelPrecision::F16].map(|t| (k, t))
        }) {
            let m = small_scalar_spmm(k, BasisPrecision::Snorm8Sq, texel);
            let packed = pack(m.clone(), GpuBasis::Stored);
            let g = packed.materials[0];
            assert_ne!(g.flags & MAT_RESIDUAL_SCALAR, 0);
            let w = packed.heap.words();
            let reference = gpu_reference(&m, GpuBasis::Stored).unwrap();
            if texel == TexelPrecision::Q8 {
                // A q8 model's own values: nothing is rounded again.
                assert_eq!(reference.all_coefficients(), m.all_coefficients(), "K {k}");
            }
            let stride = scalar_coeff_stride(k);
            let mut scales_seen = std::collections::BTreeSet::new();
            for t in 0..m.texel_count() {
                let at = g.coeffs as usize + stride * t;
                let words = &w[at..at + stride];
                if k == 0 {
                    continue;
                }
                let scale = f32::from_bits(words[3]);
                assert_eq!(scale.to_bits() & 0x007f_ffff, 0, "2^e: a power of two");
                scales_seen.insert(scale.to_bits());
                let byte = |b: usize| (words[b / 4] >> (8 * (b % 4))) as u8 as i8;
                let want = reference.coefficients(t);
                let mut used = vec![false; 4 * stride];
                for j in 0..k {
                    for ch in 0..3 {
                        let b = 16 * (j / 4) + 3 * (j % 4) + ch;
                        used[b] = true;
                        assert_eq!(
                            byte(b) as f32 * scale,
                            want[3 * j + ch],
                            "K {k} {texel:?} texel {t} component {j} channel {ch}"
                        );
                    }
                }
                // Every other byte is zero but the scale's (bytes 12 to 15).
                for b in (0..4 * stride).filter(|&b| !used[b] && !(12..16).contains(&b)) {
                    assert_eq!(byte(b), 0, "K {k} texel {t} padding byte {b}");
                }
                // Within one rounding of the model's own coefficients.
                for (x, y) in m.coefficients(t).iter().zip(want) {
                    assert!((x - y).abs() <= 0.5 * scale, "K {k} texel {t}: {x} vs {y}");
                }
            }
            if k > 0 {
                assert!(scales_seen.len() > 1, "K {k}: texels of different scales");
            }
            // Per cluster: component k's scale at word k, the mean's after the groups.
            let q = quantise_basis(&m, Curve::Square);
            let ss = scalar_scale_stride(k);
            for (c, vectors) in q.iter().enumerate() {
                let at = g.scales as usize + c * ss;
                for j in 0..k {
                    assert_eq!(w[at + j], vectors[j + 1].scale.to_bits(), "cluster {c} comp {j}");
                }
                assert_eq!(w[at + 4 * k.div_ceil(4)], vectors[0].scale.to_bits(), "mean {c}");
            }
        }
    }
}
