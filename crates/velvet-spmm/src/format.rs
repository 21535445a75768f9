//! The `.spmm` file format (version 4; versions 1 to 3 are read too), byte-exact description in
//! `docs/FORMATS.md`.
//!
//! Little-endian. An 80-byte header (magic, version, the precisions of the residual bases and
//! of the per-texel data, the residual layout, dimensions, counts, total length, a CRC-32 of
//! the header), then
//! sections each starting at a multiple of 8 bytes (zero padding): metadata JSON, view angles,
//! light angles, dictionary sizes, dictionary lobes, residual basis scales (snorm8 only),
//! residual bases (f32, f16 or snorm8 codes), cluster ids, lobe counts, lobe indices, lobe
//! weights and residual coefficients (f32, f16, or per texel an exponent byte and 8-bit codes);
//! then a CRC-32 of every byte before it. Version 3 is version 4 without the 8-bit coefficients
//! (per-texel precision tag 2). Version 2 is version 3 restricted to the RGB residual layout
//! (header byte 14 zero). Version
//! 1 is version 2 restricted to f32 or f16 bases and f32 per-texel data, its flags word (bit 0:
//! f16 bases) read as the two precision tags.
//!
//! Reading validates the header against the file length before allocating anything, then the
//! checksum, then every value (indices in range, finite numbers, valid lobes), and reports the
//! byte offset of the first problem. Writing goes to a temporary file in the destination folder,
//! renamed over the destination once complete.

use std::io::{Read, Seek, SeekFrom, Write};
use std::path::Path;

use half::f16;
use velvet_brdf::{Frame, Lobe, LobeModel};
use velvet_btf::Sampling;
use velvet_btf::sampling::MAX_DIRECTIONS;

use crate::error::{Result, SpmmError};
use crate::model::{
    BasisPrecision, MAX_CLUSTERS, MAX_COMPONENTS, MAX_DICTIONARY_LOBES, MAX_TEXEL_LOBES,
    MAX_TEXELS, ResidualLayout, Spmm, SpmmCluster, SpmmMeta, SpmmParts, TexelPrecision, q8_decode,
    q8_encode,
};
use crate::snorm8;

/// The first 8 bytes of every `.spmm` file.
pub const MAGIC: &[u8; 8] = b"VSPMM\r\n\x1a";
/// The format version this module writes (it reads [`OLDEST_VERSION`] to this one).
pub const VERSION: u32 = 4;
/// The oldest format version this module reads.
pub const OLDEST_VERSION: u32 = 1;
/// Bytes of the fixed header.
pub const HEADER_BYTES: u64 = 80;
/// Bytes of one dictionary lobe record: u8 model id, 3 zero bytes, 3 f32 parameters, the frame
/// as 9 f32 (x, y, z axes in the texel frame).
pub const LOBE_RECORD_BYTES: u64 = 52;
/// Largest metadata JSON accepted, bytes.
pub const MAX_META_BYTES: u64 = 64 << 20;
/// Version 1 header flag: residual bases are f16 (else f32).
pub const FLAG_BASIS_F16: u32 = 1;

/// The header tag (byte 12 from version 2) of a residual basis precision.
pub fn basis_tag(p: BasisPrecision) -> u8 {
    match p {
        BasisPrecision::F32 => 0,
        BasisPrecision::F16 => 1,
        BasisPrecision::Snorm8 => 2,
        BasisPrecision::Snorm8Sq => 3,
    }
}

/// The residual basis precision of a header tag, if known.
pub fn basis_from_tag(tag: u8) -> Option<BasisPrecision> {
    match tag {
        0 => Some(BasisPrecision::F32),
        1 => Some(BasisPrecision::F16),
        2 => Some(BasisPrecision::Snorm8),
        3 => Some(BasisPrecision::Snorm8Sq),
        _ => None,
    }
}

/// The header tag (byte 14 from version 3) of a residual layout.
pub fn layout_tag(l: ResidualLayout) -> u8 {
    match l {
        ResidualLayout::Rgb => 0,
        ResidualLayout::Scalar => 1,
    }
}

/// The residual layout of a header tag, if known.
pub fn layout_from_tag(tag: u8) -> Option<ResidualLayout> {
    match tag {
        0 => Some(ResidualLayout::Rgb),
        1 => Some(ResidualLayout::Scalar),
        _ => None,
    }
}

/// The header tag (byte 13 from version 2) of a per-texel precision.
pub fn texel_tag(p: TexelPrecision) -> u8 {
    match p {
        TexelPrecision::F32 => 0,
        TexelPrecision::F16 => 1,
        TexelPrecision::Q8 => 2,
    }
}

/// The per-texel precision of a header tag, if known.
pub fn texel_from_tag(tag: u8) -> Option<TexelPrecision> {
    match tag {
        0 => Some(TexelPrecision::F32),
        1 => Some(TexelPrecision::F16),
        2 => Some(TexelPrecision::Q8),
        _ => None,
    }
}

/// What [`read_header`] tells without reading the whole file.
#[derive(Clone, Debug, PartialEq)]
pub struct SpmmHeader {
    pub version: u32,
    pub width: u32,
    pub height: u32,
    pub n_views: u32,
    pub n_lights: u32,
    pub n_clusters: u32,
    /// Residual components `K`.
    pub components: u32,
    pub basis_precision: BasisPrecision,
    /// Storage of the lobe weights and residual coefficients.
    pub texel_precision: TexelPrecision,
    /// RGB or scalar residual components.
    pub residual_layout: ResidualLayout,
    /// Lobes used by all texels together.
    pub texel_lobes: u64,
    /// Lobes in all cluster dictionaries together.
    pub dictionary_lobes: u64,
    /// Length of the file.
    pub file_bytes: u64,
    /// Bytes of the model, metadata excluded (see [`payload_bytes`]).
    pub payload_bytes: u64,
    pub meta: SpmmMeta,
}

/// The header's counts, and where each section lies.
#[derive(Clone, Copy, Debug)]
struct Layout {
    /// The file's format version ([`VERSION`] for a file to write).
    version: u32,
    width: u32,
    height: u32,
    n_views: u64,
    n_lights: u64,
    n_clusters: u64,
    components: u64,
    precision: BasisPrecision,
    texel_precision: TexelPrecision,
    residual_layout: ResidualLayout,
    texel_lobes: u64,
    dictionary_lobes: u64,
    meta_bytes: u64,
    // Section offsets, in file order.
    meta: u64,
    views: u64,
    lights: u64,
    dict_sizes: u64,
    dict: u64,
    scales: u64,
    basis: u64,
    cluster_ids: u64,
    lobe_counts: u64,
    lobe_indices: u64,
    lobe_weights: u64,
    coefficients: u64,
    crc: u64,
    file_bytes: u64,
}

fn pad8(x: u64) -> Option<u64> {
    x.checked_add(7).map(|v| v & !7)
}

impl Layout {
    /// Section offsets for these counts, `None` on overflow.
    #[expect(clippy::too_many_arguments, reason = "one argument per header count")]
    fn new(
        width: u32,
        height: u32,
        n_views: u64,
        n_lights: u64,
        n_clusters: u64,
        components: u64,
        precision: BasisPrecision,
        texel_precision: TexelPrecision,
        residual_layout: ResidualLayout,
        texel_lobes: u64,
        dictionary_lobes: u64,
        meta_bytes: u64,
    ) -> Option<Layout> {
        let texels = width as u64 * height as u64;
        let pairs = usize::try_from(n_views.checked_mul(n_lights)?).ok()?;
        let vpt = pairs.checked_mul(3)? as u64;
        // The counts are bounded (directions, components), so these cannot overflow.
        let ulen = residual_layout.component_len(pairs) as u64;
        let per_texel =
            residual_layout.coefficients_per_texel(usize::try_from(components).ok()?) as u64;
        let mut at = HEADER_BYTES;
        let mut section = |bytes: Option<u64>| -> Option<u64> {
            let start = at;
            at = pad8(at.checked_add(bytes?)?)?;
            Some(start)
        };
        let meta = section(Some(meta_bytes))?;
        let views = section(n_views.checked_mul(8))?;
        let lights = section(n_lights.checked_mul(8))?;
        let dict_sizes = section(n_clusters.checked_mul(4))?;
        let dict = section(dictionary_lobes.checked_mul(LOBE_RECORD_BYTES))?;
        let vectors = n_clusters.checked_mul(components.checked_add(1)?)?;
        let scales = section(vectors.checked_mul(precision.scale_bytes() as u64))?;
        let cluster_values = vpt.checked_add(components.checked_mul(ulen)?)?;
        let basis_values = n_clusters.checked_mul(cluster_values)?;
        let basis = section(basis_values.checked_mul(precision.bytes() as u64))?;
        let tb = texel_precision.bytes() as u64;
        let cluster_ids = section(Some(texels))?;
        let lobe_counts = section(Some(texels))?;
        let lobe_indices = section(texel_lobes.checked_mul(2))?;
        let lobe_weights = section(texel_lobes.checked_mul(3 * tb))?;
        let coefficients = section(
            texels.checked_mul(texel_precision.coefficient_bytes(per_texel as usize) as u64),
        )?;
        let crc = at;
        let file_bytes = crc.checked_add(4)?;
        Some(Layout {
            version: VERSION,
            width,
            height,
            n_views,
            n_lights,
            n_clusters,
            components,
            precision,
            texel_precision,
            residual_layout,
            texel_lobes,
            dictionary_lobes,
            meta_bytes,
            meta,
            views,
            lights,
            dict_sizes,
            dict,
            scales,
            basis,
            cluster_ids,
            lobe_counts,
            lobe_indices,
            lobe_weights,
            coefficients,
            crc,
            file_bytes,
        })
    }

    fn of(spmm: &Spmm, meta_bytes: u64) -> Layout {
        Layout::new(
            spmm.width(),
            spmm.height(),
            spmm.views().len() as u64,
            spmm.lights().len() as u64,
            spmm.n_clusters() as u64,
            spmm.components() as u64,
            spmm.basis_precision(),
            spmm.texel_precision(),
            spmm.residual_layout(),
            spmm.lobe_indices().len() as u64,
            spmm.dictionary().len() as u64,
            meta_bytes,
        )
        .expect("an in-memory model has a representable layout")
    }

    fn texels(&self) -> u64 {
        self.width as u64 * self.height as u64
    }

    /// Basis vectors: clusters x (K + 1).
    fn vectors(&self) -> u64 {
        self.n_clusters * (self.components + 1)
    }

    /// Values of one residual component (the mean has `3 n_views n_lights`).
    fn component_len(&self) -> u64 {
        self.residual_layout.component_len((self.n_views * self.n_lights) as usize) as u64
    }

    /// Residual coefficients per texel.
    fn coefficients_per_texel(&self) -> u64 {
        self.residual_layout.coefficients_per_texel(self.components as usize) as u64
    }

    /// Bytes of everything but the metadata section.
    fn payload_bytes(&self) -> u64 {
        self.file_bytes - (self.views - self.meta)
    }
}

/// Bytes `spmm` takes in a `.spmm` file, metadata excluded: header, samplings, dictionaries,
/// residual bases (with their scales), per-texel arrays, padding and checksum.
pub fn payload_bytes(spmm: &Spmm) -> u64 {
    Layout::of(spmm, 0).payload_bytes()
}

// -------------------------------------------------------------------------------------------
// Writing
// -------------------------------------------------------------------------------------------

fn put_u32(b: &mut Vec<u8>, x: u32) {
    b.extend_from_slice(&x.to_le_bytes());
}

fn put_u64(b: &mut Vec<u8>, x: u64) {
    b.extend_from_slice(&x.to_le_bytes());
}

fn put_f32(b: &mut Vec<u8>, x: f32) {
    b.extend_from_slice(&x.to_le_bytes());
}

/// A lobe weight or (f32 and f16) coefficient `x` as stored at texel precision `p` (f32, or the
/// f16 it holds exactly).
fn put_texel(b: &mut Vec<u8>, p: TexelPrecision, x: f32) {
    match p {
        TexelPrecision::F32 => put_f32(b, x),
        TexelPrecision::F16 | TexelPrecision::Q8 => {
            b.extend_from_slice(&f16::from_f32(x).to_le_bytes())
        }
    }
}

/// Zero-pad `b` to `offset` (which must not be behind it).
fn pad_to(b: &mut Vec<u8>, offset: u64) {
    debug_assert!(b.len() as u64 <= offset);
    b.resize(offset as usize, 0);
}

/// The bytes of the `.spmm` file for `spmm`.
pub fn to_bytes(spmm: &Spmm) -> Result<Vec<u8>> {
    spmm.validate()?;
    let meta = serde_json::to_vec(spmm.meta())
        .map_err(|e| SpmmError::invalid(format!("metadata cannot be written as JSON: {e}")))?;
    if meta.len() as u64 > MAX_META_BYTES {
        return Err(SpmmError::invalid(format!(
            "metadata JSON of {} bytes (at most {MAX_META_BYTES})",
            meta.len()
        )));
    }
    let l = Layout::of(spmm, meta.len() as u64);
    let mut b = Vec::with_capacity(l.file_bytes as usize);
    b.extend_from_slice(MAGIC);
    put_u32(&mut b, VERSION);
    b.extend_from_slice(&[
        basis_tag(l.precision),
        texel_tag(l.texel_precision),
        layout_tag(l.residual_layout),
        0,
    ]);
    put_u32(&mut b, l.width);
    put_u32(&mut b, l.height);
    put_u32(&mut b, l.n_views as u32);
    put_u32(&mut b, l.n_lights as u32);
    put_u32(&mut b, l.n_clusters as u32);
    put_u32(&mut b, l.components as u32);
    put_u64(&mut b, l.texel_lobes);
    put_u64(&mut b, l.dictionary_lobes);
    put_u64(&mut b, l.meta_bytes);
    put_u64(&mut b, l.file_bytes);
    let header_crc = crc32fast::hash(&b);
    put_u32(&mut b, header_crc);
    put_u32(&mut b, 0);
    debug_assert_eq!(b.len() as u64, HEADER_BYTES);

    b.extend_from_slice(&meta);
    pad_to(&mut b, l.views);
    for (s, end) in [(spmm.views(), l.lights), (spmm.lights(), l.dict_sizes)] {
        for a in s.all_angles() {
            put_f32(&mut b, a[0]);
            put_f32(&mut b, a[1]);
        }
        pad_to(&mut b, end);
    }
    for w in spmm.dictionary_offsets().windows(2) {
        put_u32(&mut b, w[1] - w[0]);
    }
    pad_to(&mut b, l.dict);
    for lobe in spmm.dictionary() {
        b.extend_from_slice(&[lobe.model.id(), 0, 0, 0]);
        for &p in &lobe.params {
            put_f32(&mut b, p);
        }
        for a in [lobe.frame.x, lobe.frame.y, lobe.frame.z] {
            for x in a.to_array() {
                put_f32(&mut b, x);
            }
        }
    }
    pad_to(&mut b, l.scales);
    match l.precision {
        BasisPrecision::F32 => {
            pad_to(&mut b, l.basis);
            spmm.residual_basis().iter().for_each(|&x| put_f32(&mut b, x));
        }
        BasisPrecision::F16 => {
            pad_to(&mut b, l.basis);
            spmm.residual_basis()
                .iter()
                .for_each(|&x| b.extend_from_slice(&f16::from_f32(x).to_le_bytes()));
        }
        BasisPrecision::Snorm8 | BasisPrecision::Snorm8Sq => {
            // The model holds the decoded values: quantising them gives back the codes.
            let curve = l.precision.curve().expect("an 8-bit precision has a curve");
            let q: Vec<snorm8::QuantisedVector> = (0..spmm.n_clusters())
                .flat_map(|c| {
                    std::iter::once(spmm.cluster_mean(c))
                        .chain((0..spmm.components()).map(move |k| spmm.cluster_component(c, k)))
                })
                .map(|v| snorm8::quantise_vector(v, curve))
                .collect();
            q.iter().for_each(|v| put_f32(&mut b, v.scale));
            pad_to(&mut b, l.basis);
            q.iter().for_each(|v| b.extend(v.codes.iter().map(|&c| c as u8)));
        }
    }
    pad_to(&mut b, l.cluster_ids);
    b.extend_from_slice(spmm.cluster_ids());
    pad_to(&mut b, l.lobe_counts);
    b.extend(spmm.lobe_offsets().windows(2).map(|w| (w[1] - w[0]) as u8));
    pad_to(&mut b, l.lobe_indices);
    spmm.lobe_indices().iter().for_each(|&j| b.extend_from_slice(&j.to_le_bytes()));
    pad_to(&mut b, l.lobe_weights);
    let tp = l.texel_precision;
    spmm.lobe_weights().iter().flatten().for_each(|&x| put_texel(&mut b, tp, x));
    pad_to(&mut b, l.coefficients);
    if tp == TexelPrecision::Q8 {
        // The model holds the decoded values: encoding them gives back the codes.
        let mut codes = Vec::new();
        for row in spmm.all_coefficients().chunks(l.coefficients_per_texel().max(1) as usize) {
            let e = q8_encode(row, &mut codes);
            b.push(e as i8 as u8);
            b.extend(codes.iter().map(|&q| q as u8));
        }
    } else {
        spmm.all_coefficients().iter().for_each(|&x| put_texel(&mut b, tp, x));
    }
    pad_to(&mut b, l.crc);
    let crc = crc32fast::hash(&b);
    put_u32(&mut b, crc);
    debug_assert_eq!(b.len() as u64, l.file_bytes);
    Ok(b)
}

/// Write `spmm` to `path` atomically: into a temporary file in the same folder, synced, then
/// renamed over `path`, so an interrupted write leaves any previous file intact.
pub fn write(path: impl AsRef<Path>, spmm: &Spmm) -> Result<()> {
    let path = path.as_ref();
    let bytes = to_bytes(spmm)?;
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let mut tmp = tempfile::Builder::new()
        .prefix(".spmm-")
        .suffix(".tmp")
        .tempfile_in(dir)
        .map_err(|e| SpmmError::io(dir, e))?;
    tmp.write_all(&bytes).map_err(|e| SpmmError::io(tmp.path(), e))?;
    tmp.as_file().sync_all().map_err(|e| SpmmError::io(tmp.path(), e))?;
    tmp.persist(path).map_err(|e| SpmmError::io(path, e.error))?;
    Ok(())
}

// -------------------------------------------------------------------------------------------
// Reading
// -------------------------------------------------------------------------------------------

/// Little-endian reads from an in-memory file with offsets for error messages.
struct Cursor<'a> {
    path: &'a Path,
    bytes: &'a [u8],
}

impl Cursor<'_> {
    fn err(&self, offset: u64, message: impl Into<String>) -> SpmmError {
        SpmmError::format(self.path, offset, message)
    }

    /// `n` bytes at `at`; the layout guarantees they are inside the file.
    fn slice(&self, at: u64, n: usize) -> &[u8] {
        &self.bytes[at as usize..at as usize + n]
    }

    fn u16(&self, at: u64) -> u16 {
        u16::from_le_bytes(self.slice(at, 2).try_into().expect("2 bytes"))
    }

    fn u32(&self, at: u64) -> u32 {
        u32::from_le_bytes(self.slice(at, 4).try_into().expect("4 bytes"))
    }

    fn u64(&self, at: u64) -> u64 {
        u64::from_le_bytes(self.slice(at, 8).try_into().expect("8 bytes"))
    }

    fn f32(&self, at: u64) -> f32 {
        f32::from_le_bytes(self.slice(at, 4).try_into().expect("4 bytes"))
    }

    /// A finite f32 at `at`, `what` naming it in the error.
    fn finite(&self, at: u64, what: impl Fn() -> String) -> Result<f32> {
        let x = self.f32(at);
        if x.is_finite() { Ok(x) } else { Err(self.err(at, format!("{} is {x}", what()))) }
    }

    /// A finite value stored at texel precision `p` at `at` (4 or 2 bytes), as f32.
    fn finite_texel(&self, at: u64, p: TexelPrecision, what: impl Fn() -> String) -> Result<f32> {
        let x = match p {
            TexelPrecision::F32 => self.f32(at),
            TexelPrecision::F16 | TexelPrecision::Q8 => f16::from_bits(self.u16(at)).to_f32(),
        };
        if x.is_finite() {
            Ok(x)
        } else {
            Err(self.err(at, format!("{} is {x} ({})", what(), p.name())))
        }
    }

    /// Padding bytes from `from` to `to` must be zero.
    fn zeros(&self, from: u64, to: u64) -> Result<()> {
        match self.slice(from, (to - from) as usize).iter().position(|&x| x != 0) {
            Some(i) => Err(self.err(from + i as u64, "padding byte is not zero")),
            None => Ok(()),
        }
    }
}

/// Parse and check the 80-byte header against the actual file length `len`.
fn parse_header(path: &Path, h: &[u8], len: u64) -> Result<Layout> {
    let c = Cursor { path, bytes: h };
    if c.slice(0, 8) != MAGIC {
        return Err(c.err(
            0,
            format!("not an .spmm file (magic {:02x?}, expected {MAGIC:02x?})", c.slice(0, 8)),
        ));
    }
    let version = c.u32(8);
    if !(OLDEST_VERSION..=VERSION).contains(&version) {
        return Err(c.err(
            8,
            format!("format version {version}, this program reads {OLDEST_VERSION} to {VERSION}"),
        ));
    }
    let (precision, texel_precision, residual_layout) = if version == 1 {
        let flags = c.u32(12);
        if flags & !FLAG_BASIS_F16 != 0 {
            return Err(c.err(
                12,
                format!("unknown flags {flags:#x} (version 1 knows only bit 0, f16 bases)"),
            ));
        }
        let p = if flags & FLAG_BASIS_F16 != 0 { BasisPrecision::F16 } else { BasisPrecision::F32 };
        (p, TexelPrecision::F32, ResidualLayout::Rgb)
    } else {
        let b = c.slice(12, 1)[0];
        let p = basis_from_tag(b).ok_or_else(|| {
            c.err(
                12,
                format!(
                    "unknown residual basis precision tag {b} (expected 0 f32, 1 f16, 2 snorm8 or 3 snorm8sq)"
                ),
            )
        })?;
        let t = c.slice(13, 1)[0];
        let tp = texel_from_tag(t).filter(|&p| version >= 4 || p != TexelPrecision::Q8);
        let tp = tp.ok_or_else(|| {
            let known = if version >= 4 { "0 f32, 1 f16 or 2 q8" } else { "0 f32 or 1 f16" };
            c.err(13, format!("unknown per-texel precision tag {t} (version {version}: {known})"))
        })?;
        let r = c.slice(14, 1)[0];
        if version == 2 && r != 0 {
            return Err(c.err(14, format!("reserved header byte 14 is {r}, not 0 (version 2)")));
        }
        let layout = layout_from_tag(r).ok_or_else(|| {
            c.err(14, format!("unknown residual layout tag {r} (expected 0 rgb or 1 scalar)"))
        })?;
        if c.slice(15, 1)[0] != 0 {
            return Err(
                c.err(15, format!("reserved header byte 15 is {}, not 0", c.slice(15, 1)[0]))
            );
        }
        (p, tp, layout)
    };
    let crc = crc32fast::hash(c.slice(0, 72));
    if c.u32(72) != crc {
        return Err(c.err(72, format!("header checksum {:#010x}, computed {crc:#010x}", c.u32(72))));
    }
    if c.u32(76) != 0 {
        return Err(c.err(76, "reserved header field is not zero"));
    }
    let (width, height) = (c.u32(16), c.u32(20));
    let texels = width as u64 * height as u64;
    if width == 0 || height == 0 || texels > MAX_TEXELS {
        return Err(c.err(16, format!("{width} x {height} texels (need 1 to {MAX_TEXELS})")));
    }
    let (n_views, n_lights) = (c.u32(24) as u64, c.u32(28) as u64);
    for (at, n, what) in [(24, n_views, "view"), (28, n_lights, "light")] {
        if n == 0 || n > MAX_DIRECTIONS as u64 {
            return Err(c.err(at, format!("{n} {what} directions (need 1 to {MAX_DIRECTIONS})")));
        }
    }
    let n_clusters = c.u32(32) as u64;
    if n_clusters == 0 || n_clusters > MAX_CLUSTERS as u64 {
        return Err(c.err(32, format!("{n_clusters} clusters (need 1 to {MAX_CLUSTERS})")));
    }
    let components = c.u32(36) as u64;
    if components > MAX_COMPONENTS as u64 {
        return Err(c.err(36, format!("{components} components (at most {MAX_COMPONENTS})")));
    }
    let texel_lobes = c.u64(40);
    if texel_lobes > texels * MAX_TEXEL_LOBES as u64 {
        return Err(c.err(40, format!("{texel_lobes} texel lobes for {texels} texels")));
    }
    let dictionary_lobes = c.u64(48);
    if dictionary_lobes > n_clusters * MAX_DICTIONARY_LOBES as u64 {
        return Err(
            c.err(48, format!("{dictionary_lobes} dictionary lobes for {n_clusters} clusters"))
        );
    }
    let meta_bytes = c.u64(56);
    if meta_bytes > MAX_META_BYTES {
        return Err(c.err(56, format!("{meta_bytes} bytes of metadata (at most {MAX_META_BYTES})")));
    }
    let l = Layout::new(
        width,
        height,
        n_views,
        n_lights,
        n_clusters,
        components,
        precision,
        texel_precision,
        residual_layout,
        texel_lobes,
        dictionary_lobes,
        meta_bytes,
    )
    .map(|l| Layout { version, ..l })
    .ok_or_else(|| c.err(16, "the header's counts overflow 64-bit sizes"))?;
    let stated = c.u64(64);
    if stated != l.file_bytes {
        return Err(
            c.err(64, format!("header states {stated} bytes, its counts need {}", l.file_bytes))
        );
    }
    if len != l.file_bytes {
        let what = if len < l.file_bytes { "truncated" } else { "trailing bytes" };
        return Err(c.err(
            len.min(l.file_bytes),
            format!("{what}: the file is {len} bytes, its header needs {}", l.file_bytes),
        ));
    }
    Ok(l)
}

fn parse_meta(c: &Cursor<'_>, l: &Layout) -> Result<SpmmMeta> {
    let raw = c.slice(l.meta, l.meta_bytes as usize);
    serde_json::from_slice(raw).map_err(|e| c.err(l.meta, format!("metadata JSON: {e}")))
}

/// Read only the header and the metadata of a `.spmm` file (cheap: no checksum of the body).
pub fn read_header(path: impl AsRef<Path>) -> Result<SpmmHeader> {
    let path = path.as_ref();
    let mut f = std::fs::File::open(path).map_err(|e| SpmmError::io(path, e))?;
    let len = f.metadata().map_err(|e| SpmmError::io(path, e))?.len();
    let mut h = [0u8; HEADER_BYTES as usize];
    read_prefix(path, &mut f, &mut h, len)?;
    let l = parse_header(path, &h, len)?;
    let mut meta = vec![0u8; l.meta_bytes as usize];
    f.seek(SeekFrom::Start(l.meta))
        .and_then(|_| f.read_exact(&mut meta))
        .map_err(|e| SpmmError::io(path, e))?;
    let meta = serde_json::from_slice(&meta)
        .map_err(|e| SpmmError::format(path, l.meta, format!("metadata JSON: {e}")))?;
    Ok(SpmmHeader {
        version: l.version,
        width: l.width,
        height: l.height,
        n_views: l.n_views as u32,
        n_lights: l.n_lights as u32,
        n_clusters: l.n_clusters as u32,
        components: l.components as u32,
        basis_precision: l.precision,
        texel_precision: l.texel_precision,
        residual_layout: l.residual_layout,
        texel_lobes: l.texel_lobes,
        dictionary_lobes: l.dictionary_lobes,
        file_bytes: l.file_bytes,
        payload_bytes: l.payload_bytes(),
        meta,
    })
}

/// Fill `h` from the start of the file, with a format error if the file is shorter: "not an
/// .spmm file" where its first bytes are not the magic's, "truncated" where they are.
fn read_prefix(path: &Path, f: &mut std::fs::File, h: &mut [u8], len: u64) -> Result<()> {
    if len < h.len() as u64 {
        let have = &mut h[..len as usize];
        f.read_exact(have).map_err(|e| SpmmError::io(path, e))?;
        return Err(short_file(path, have));
    }
    f.read_exact(h).map_err(|e| SpmmError::io(path, e))
}

/// The error of a file of `bytes` (shorter than the header): a wrong magic where the bytes it
/// has are not the magic's first ones, else truncation.
fn short_file(path: &Path, bytes: &[u8]) -> SpmmError {
    let m = bytes.len().min(MAGIC.len());
    if bytes[..m] != MAGIC[..m] {
        return SpmmError::format(
            path,
            0,
            format!("not an .spmm file (magic {:02x?}, expected {MAGIC:02x?})", &bytes[..m]),
        );
    }
    let len = bytes.len();
    SpmmError::format(
        path,
        len as u64,
        format!("truncated: the file is {len} bytes, shorter than the {HEADER_BYTES}-byte header"),
    )
}

/// Read a `.spmm` file, validating everything (see the module documentation).
pub fn read(path: impl AsRef<Path>) -> Result<Spmm> {
    let path = path.as_ref();
    let mut f = std::fs::File::open(path).map_err(|e| SpmmError::io(path, e))?;
    let len = f.metadata().map_err(|e| SpmmError::io(path, e))?.len();
    let mut h = [0u8; HEADER_BYTES as usize];
    read_prefix(path, &mut f, &mut h, len)?;
    let l = parse_header(path, &h, len)?;
    // The length now equals what the header's (bounded) counts need: safe to allocate.
    let mut bytes = vec![0u8; l.file_bytes as usize];
    bytes[..HEADER_BYTES as usize].copy_from_slice(&h);
    f.read_exact(&mut bytes[HEADER_BYTES as usize..]).map_err(|e| SpmmError::io(path, e))?;
    from_bytes_checked(path, &bytes, l)
}

/// Parse a whole `.spmm` file held in memory (`path` only names it in errors).
pub fn from_bytes(path: impl AsRef<Path>, bytes: &[u8]) -> Result<Spmm> {
    let path = path.as_ref();
    let len = bytes.len() as u64;
    if len < HEADER_BYTES {
        return Err(short_file(path, bytes));
    }
    let l = parse_header(path, &bytes[..HEADER_BYTES as usize], len)?;
    from_bytes_checked(path, bytes, l)
}

fn from_bytes_checked(path: &Path, bytes: &[u8], l: Layout) -> Result<Spmm> {
    let c = Cursor { path, bytes };
    let crc = crc32fast::hash(&bytes[..l.crc as usize]);
    if c.u32(l.crc) != crc {
        return Err(c.err(l.crc, format!("checksum {:#010x}, computed {crc:#010x}", c.u32(l.crc))));
    }
    let meta = parse_meta(&c, &l)?;
    c.zeros(l.meta + l.meta_bytes, l.views)?;
    let sampling = |at: u64, n: u64, end: u64, what: &str| -> Result<Sampling> {
        let mut angles = Vec::with_capacity(n as usize);
        for i in 0..n {
            let o = at + i * 8;
            let t = c.finite(o, || format!("{what} direction {i} theta"))?;
            let p = c.finite(o + 4, || format!("{what} direction {i} phi"))?;
            angles.push([t, p]);
        }
        c.zeros(at + n * 8, end)?;
        Sampling::from_angles(&angles).map_err(|e| c.err(at, format!("{what} directions: {e}")))
    };
    let views = sampling(l.views, l.n_views, l.lights, "view")?;
    let lights = sampling(l.lights, l.n_lights, l.dict_sizes, "light")?;

    let mut dict_sizes = Vec::with_capacity(l.n_clusters as usize);
    let mut total = 0u64;
    for k in 0..l.n_clusters {
        let o = l.dict_sizes + 4 * k;
        let n = c.u32(o) as u64;
        if n > MAX_DICTIONARY_LOBES as u64 {
            return Err(c.err(
                o,
                format!("cluster {k}: {n} dictionary lobes (at most {MAX_DICTIONARY_LOBES})"),
            ));
        }
        total += n;
        dict_sizes.push(n as usize);
    }
    if total != l.dictionary_lobes {
        return Err(c.err(
            l.dict_sizes,
            format!("dictionary sizes add up to {total}, the header says {}", l.dictionary_lobes),
        ));
    }
    c.zeros(l.dict_sizes + 4 * l.n_clusters, l.dict)?;

    let mut lobes = Vec::with_capacity(l.dictionary_lobes as usize);
    for i in 0..l.dictionary_lobes {
        let o = l.dict + i * LOBE_RECORD_BYTES;
        let id = c.slice(o, 1)[0];
        let model = LobeModel::from_id(id)
            .ok_or_else(|| c.err(o, format!("dictionary lobe {i}: unknown model id {id}")))?;
        c.zeros(o + 1, o + 4)?;
        let mut v = [0f32; 12];
        for (k, x) in v.iter_mut().enumerate() {
            *x = c.finite(o + 4 + 4 * k as u64, || format!("dictionary lobe {i} value {k}"))?;
        }
        let axis = |k: usize| glam::Vec3::new(v[3 + 3 * k], v[4 + 3 * k], v[5 + 3 * k]);
        let lobe = Lobe {
            model,
            params: [v[0], v[1], v[2]],
            frame: Frame { x: axis(0), y: axis(1), z: axis(2) },
        };
        lobe.validate().map_err(|e| c.err(o, format!("dictionary lobe {i}: {e}")))?;
        lobes.push(lobe);
    }
    c.zeros(l.dict + l.dictionary_lobes * LOBE_RECORD_BYTES, l.scales)?;

    let vpt = (l.n_views * l.n_lights * 3) as usize;
    let ulen = l.component_len() as usize;
    let k1 = l.components as usize + 1;
    let cluster_values = vpt + (k1 - 1) * ulen;
    let n_basis = l.n_clusters as usize * cluster_values;
    let sb = l.precision.bytes() as u64;
    let scales_end = l.scales + l.vectors() * l.precision.scale_bytes() as u64;
    c.zeros(scales_end, l.basis)?;
    let mut basis = Vec::with_capacity(n_basis);
    if let Some(curve) = l.precision.curve() {
        let mut at = l.basis;
        for i in 0..l.vectors() {
            let len = if i % k1 as u64 == 0 { vpt } else { ulen };
            let what =
                || format!("cluster {} residual basis vector {}", i / k1 as u64, i % k1 as u64);
            let o = l.scales + 4 * i;
            let scale = c.f32(o);
            if !scale.is_finite() || scale.is_sign_negative() {
                return Err(
                    c.err(o, format!("{}: scale {scale} (expected a finite number >= 0)", what()))
                );
            }
            if scale != 0.0 && !(snorm8::MIN_SCALE..=snorm8::MAX_SCALE).contains(&scale) {
                return Err(c.err(
                    o,
                    format!(
                        "{}: scale {scale:e} (expected 0 or {:e} to {:e})",
                        what(),
                        snorm8::MIN_SCALE,
                        snorm8::MAX_SCALE
                    ),
                ));
            }
            let codes: Vec<i8> = c.slice(at, len).iter().map(|&b| b as i8).collect();
            if let Some(j) = codes.iter().position(|&x| x == i8::MIN) {
                return Err(c.err(
                    at + j as u64,
                    format!("{}: value {j} has code -128 (expected -127 to 127)", what()),
                ));
            }
            if !snorm8::is_canonical(scale, &codes, curve) {
                let largest = codes.iter().map(|x| x.unsigned_abs()).max().unwrap_or(0);
                let expected = if scale == 0.0 {
                    "a zero scale needs every code 0".to_string()
                } else {
                    format!("a scale needs its largest code magnitude to be 127, it is {largest}")
                };
                return Err(c.err(o, format!("{}: scale {scale:e} and codes: {expected}", what())));
            }
            basis.extend(codes.iter().map(|&x| curve.decode(x, scale)));
            at += len as u64;
        }
    } else {
        for i in 0..n_basis as u64 {
            let o = l.basis + i * sb;
            let x = match l.precision {
                BasisPrecision::F16 => f16::from_bits(c.u16(o)).to_f32(),
                _ => c.f32(o),
            };
            if !x.is_finite() {
                return Err(c.err(o, format!("residual basis value {i} is {x}")));
            }
            basis.push(x);
        }
    }
    c.zeros(l.basis + n_basis as u64 * sb, l.cluster_ids)?;

    let texels = l.texels() as usize;
    let cluster_ids = c.slice(l.cluster_ids, texels).to_vec();
    if let Some(t) = cluster_ids.iter().position(|&k| k as u64 >= l.n_clusters) {
        return Err(c.err(
            l.cluster_ids + t as u64,
            format!("texel {t}: cluster {} of {}", cluster_ids[t], l.n_clusters),
        ));
    }
    c.zeros(l.cluster_ids + texels as u64, l.lobe_counts)?;
    let lobe_counts = c.slice(l.lobe_counts, texels).to_vec();
    let sum: u64 = lobe_counts.iter().map(|&m| m as u64).sum();
    if sum != l.texel_lobes {
        return Err(c.err(
            l.lobe_counts,
            format!("lobe counts add up to {sum}, the header says {}", l.texel_lobes),
        ));
    }
    c.zeros(l.lobe_counts + texels as u64, l.lobe_indices)?;

    let (tp, tb) = (l.texel_precision, l.texel_precision.bytes() as u64);
    let mut lobe_indices = Vec::with_capacity(l.texel_lobes as usize);
    let mut lobe_weights = Vec::with_capacity(l.texel_lobes as usize);
    let mut i = 0u64;
    for (t, (&k, &m)) in cluster_ids.iter().zip(&lobe_counts).enumerate() {
        let dict = dict_sizes[k as usize];
        for _ in 0..m {
            let o = l.lobe_indices + 2 * i;
            let j = c.u16(o);
            if j as usize >= dict {
                return Err(c.err(
                    o,
                    format!("texel {t}: lobe index {j}, but cluster {k} has {dict} lobes"),
                ));
            }
            lobe_indices.push(j);
            let mut w = [0f32; 3];
            for (ch, x) in w.iter_mut().enumerate() {
                let o = l.lobe_weights + (3 * i + ch as u64) * tb;
                *x = c.finite_texel(o, tp, || format!("texel {t}: lobe weight"))?;
                if *x < 0.0 {
                    return Err(c.err(o, format!("texel {t}: negative lobe weight {x}")));
                }
            }
            lobe_weights.push(w);
            i += 1;
        }
    }
    c.zeros(l.lobe_indices + 2 * l.texel_lobes, l.lobe_weights)?;
    c.zeros(l.lobe_weights + 3 * tb * l.texel_lobes, l.coefficients)?;
    let per_texel = l.coefficients_per_texel() as usize;
    let n_coef = texels * per_texel;
    let mut coefficients = Vec::with_capacity(n_coef);
    if tp == TexelPrecision::Q8 {
        let record = tp.coefficient_bytes(per_texel) as u64;
        for t in 0..if per_texel == 0 { 0 } else { texels as u64 } {
            let o = l.coefficients + record * t;
            let e = c.slice(o, 1)[0] as i8 as i32;
            let codes = c.slice(o + 1, per_texel);
            if let Some(j) = codes.iter().position(|&q| q == 0x80) {
                return Err(c.err(
                    o + 1 + j as u64,
                    format!("texel {t}: residual coefficient code -128 (codes are -127 to 127)"),
                ));
            }
            let largest = codes.iter().map(|&q| (q as i8).unsigned_abs()).max().unwrap_or(0);
            // The exponent is the smallest that reaches the row: the largest code is 64 or more
            // unless the exponent is the lowest.
            if !(-126..=122).contains(&e) || (e > -126 && largest < 64) {
                return Err(c.err(
                    o,
                    format!(
                        "texel {t}: coefficient exponent {e} (expected -126 to 122, and above \
                         -126 only with a code of magnitude 64 or more; largest {largest})"
                    ),
                ));
            }
            coefficients.extend(codes.iter().map(|&q| q8_decode(q as i8, e)));
        }
        c.zeros(l.coefficients + record * texels as u64, l.crc)?;
    } else {
        for i in 0..n_coef as u64 {
            let o = l.coefficients + tb * i;
            coefficients.push(c.finite_texel(o, tp, || format!("residual coefficient {i}"))?);
        }
        c.zeros(l.coefficients + tb * n_coef as u64, l.crc)?;
    }

    let mut clusters = Vec::with_capacity(l.n_clusters as usize);
    let mut start = 0;
    for (k, &n) in dict_sizes.iter().enumerate() {
        let b = &basis[k * cluster_values..(k + 1) * cluster_values];
        clusters.push(SpmmCluster {
            lobes: lobes[start..start + n].to_vec(),
            mean: b[..vpt].to_vec(),
            components: b[vpt..].to_vec(),
        });
        start += n;
    }
    let parts = SpmmParts {
        width: l.width,
        height: l.height,
        views,
        lights,
        components: l.components as usize,
        basis_precision: l.precision,
        texel_precision: l.texel_precision,
        residual_layout: l.residual_layout,
        clusters,
        cluster_ids,
        lobe_counts,
        lobe_indices,
        lobe_weights,
        coefficients,
        meta,
    };
    Spmm::from_parts(parts).map_err(|e| c.err(0, format!("inconsistent model: {e}")))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::test_models::{random_spmm, small_sampling};

    fn model(precision: BasisPrecision) -> Spmm {
        random_spmm(5, 5, 3, small_sampling(6, 0.2), small_sampling(5, 0.9), 3, 2, precision)
    }

    /// [`model`] with its per-texel data at `texel`.
    fn model_with(precision: BasisPrecision, texel: TexelPrecision) -> Spmm {
        let mut p = model(precision).into_parts();
        p.texel_precision = texel;
        Spmm::from_parts(p).unwrap()
    }

    const ALL_PRECISIONS: [(BasisPrecision, TexelPrecision); 10] = [
        (BasisPrecision::F16, TexelPrecision::F32),
        (BasisPrecision::F32, TexelPrecision::F32),
        (BasisPrecision::Snorm8, TexelPrecision::F32),
        (BasisPrecision::Snorm8Sq, TexelPrecision::F32),
        (BasisPrecision::F16, TexelPrecision::F16),
        (BasisPrecision::F32, TexelPrecision::F16),
        (BasisPrecision::Snorm8, TexelPrecision::F16),
        (BasisPrecision::Snorm8Sq, TexelPrecision::F16),
        (BasisPrecision::Snorm8Sq, TexelPrecision::Q8),
        (BasisPrecision::F32, TexelPrecision::Q8),
    ];

    /// Recompute the header and file checksums after a deliberate corruption.
    fn fix_crcs(b: &mut [u8]) {
        let h = crc32fast::hash(&b[..72]);
        b[72..76].copy_from_slice(&h.to_le_bytes());
        let n = b.len();
        let c = crc32fast::hash(&b[..n - 4]);
        b[n - 4..].copy_from_slice(&c.to_le_bytes());
    }

    fn format_error(r: Result<Spmm>) -> (u64, String) {
        match r {
            Err(SpmmError::Format { offset, message, .. }) => (offset, message),
            Err(e) => panic!("expected a format error, got {e}"),
            Ok(_) => panic!("malformed file accepted"),
        }
    }

    fn layout_of(b: &[u8]) -> Layout {
        parse_header(Path::new("x"), &b[..80], b.len() as u64).unwrap()
    }

    /// [`model_with`] in the residual `layout`.
    fn model_in(precision: BasisPrecision, texel: TexelPrecision, layout: ResidualLayout) -> Spmm {
        let mut p = crate::model::test_models::random_spmm_layout(
            5,
            5,
            3,
            small_sampling(6, 0.2),
            small_sampling(5, 0.9),
            3,
            2,
            precision,
            layout,
        )
        .into_parts();
        p.texel_precision = texel;
        Spmm::from_parts(p).unwrap()
    }

    #[test]
    fn round_trip_is_bit_exact() {
        let dir = tempfile::tempdir().unwrap();
        let layouts = [ResidualLayout::Rgb, ResidualLayout::Scalar];
        for ((precision, texel), layout) in
            ALL_PRECISIONS.into_iter().flat_map(|p| layouts.map(|l| (p, l)))
        {
            let m = model_in(precision, texel, layout);
            let path = dir.path().join("m.spmm");
            write(&path, &m).unwrap();
            let back = read(&path).unwrap();
            assert_eq!(m, back);
            let bytes = std::fs::read(&path).unwrap();
            assert_eq!(to_bytes(&back).unwrap(), bytes);
            assert_eq!(&bytes[..8], MAGIC);
            let h = read_header(&path).unwrap();
            assert_eq!((h.width, h.height, h.n_clusters, h.components), (5, 3, 3, 2));
            assert_eq!((h.basis_precision, h.texel_precision), (precision, texel));
            assert_eq!(h.residual_layout, layout);
            assert_eq!(h.version, VERSION);
            assert_eq!(
                &bytes[12..16],
                &[basis_tag(precision), texel_tag(texel), layout_tag(layout), 0]
            );
            assert_eq!(h.file_bytes, bytes.len() as u64);
            assert_eq!(h.payload_bytes, m.payload_bytes());
            assert_eq!(&h.meta, m.meta());
            let meta_section = layout_of(&bytes).views - HEADER_BYTES;
            assert_eq!(m.payload_bytes(), bytes.len() as u64 - meta_section);
            // Every bit of every value survives.
            let a = m.eval_captured(4, 2, 3, Some(2));
            let b = back.eval_captured(4, 2, 3, Some(2));
            assert_eq!(a.map(f32::to_bits), b.map(f32::to_bits));
        }
        // No temporary file is left behind.
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }

    #[test]
    fn bad_magic_version_and_precision_tags() {
        let b = to_bytes(&model(BasisPrecision::F16)).unwrap();
        let mut x = b.clone();
        x[0] = b'X';
        let (off, msg) = format_error(from_bytes("x", &x));
        assert_eq!(off, 0);
        assert!(msg.contains("not an .spmm file"), "{msg}");
        for version in [0u8, 5, 200] {
            let mut x = b.clone();
            x[8] = version;
            fix_crcs(&mut x);
            let (off, msg) = format_error(from_bytes("x", &x));
            assert_eq!(off, 8, "{msg}");
            assert!(msg.contains("reads 1 to 4"), "{msg}");
        }
        // Unknown basis, texel precision and layout tags, non-zero reserved bytes.
        for (at, value, expect, what) in [
            (12, 4u8, 12, "basis precision tag 4"),
            (12, 255, 12, "basis precision tag 255"),
            (13, 3, 13, "per-texel precision tag 3"),
            (14, 2, 14, "residual layout tag 2"),
            (15, 0x80, 15, "reserved"),
        ] {
            let mut x = b.clone();
            x[at] = value;
            fix_crcs(&mut x);
            let (off, msg) = format_error(from_bytes("x", &x));
            assert_eq!(off, expect, "byte {at} = {value}: {msg}");
            assert!(msg.contains(what), "{msg}");
        }
        // A tag that changes the layout: the counts then need another length.
        for (at, value) in [(12, 2u8), (12, 0), (13, 1), (13, 2), (14, 1)] {
            let mut x = b.clone();
            x[at] = value;
            fix_crcs(&mut x);
            let (off, msg) = format_error(from_bytes("x", &x));
            assert_eq!(off, 64, "{msg}");
            assert!(msg.contains("its counts need"), "{msg}");
        }
        // Version 2 is version 3 with the RGB layout: such a file loads, a layout tag in a
        // version 2 header does not.
        let mut x = b.clone();
        x[8] = 2;
        fix_crcs(&mut x);
        assert_eq!(from_bytes("x", &x).unwrap(), model(BasisPrecision::F16));
        let scalar = model_in(BasisPrecision::F16, TexelPrecision::F32, ResidualLayout::Scalar);
        let mut x = to_bytes(&scalar).unwrap();
        x[8] = 2;
        fix_crcs(&mut x);
        let (off, msg) = format_error(from_bytes("x", &x));
        assert_eq!(off, 14, "{msg}");
        assert!(msg.contains("version 2"), "{msg}");
        // Version 3 is version 4 without 8-bit coefficients.
        let mut x = b.clone();
        x[8] = 3;
        fix_crcs(&mut x);
        assert_eq!(from_bytes("x", &x).unwrap(), model(BasisPrecision::F16));
        let q8 = model_with(BasisPrecision::F16, TexelPrecision::Q8);
        let mut x = to_bytes(&q8).unwrap();
        x[8] = 3;
        fix_crcs(&mut x);
        let (off, msg) = format_error(from_bytes("x", &x));
        assert_eq!(off, 13, "{msg}");
        assert!(msg.contains("per-texel precision tag 2 (version 3"), "{msg}");
        let mut x = b;
        x[30] ^= 1; // header checksum catches an unfixed header change
        assert_eq!(format_error(from_bytes("x", &x)).0, 72);
    }

    fn fixture(name: &str) -> std::path::PathBuf {
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures").join(name)
    }

    #[test]
    fn version_1_files_still_load() {
        // Written by the version 1 writer from `model(F16)` and `model(F32)`.
        for (name, precision) in
            [("v1-f16.spmm", BasisPrecision::F16), ("v1-f32.spmm", BasisPrecision::F32)]
        {
            let path = fixture(name);
            let v1 = std::fs::read(&path).unwrap();
            assert_eq!(u32::from_le_bytes(v1[8..12].try_into().unwrap()), 1);
            let m = read(&path).unwrap();
            assert_eq!(m, model(precision), "{name}");
            assert_eq!(m.texel_precision(), TexelPrecision::F32);
            let h = read_header(&path).unwrap();
            assert_eq!((h.version, h.basis_precision), (1, precision));
            assert_eq!(h.file_bytes, v1.len() as u64);
            assert_eq!(h.payload_bytes, m.payload_bytes());
            // Written again, only the version (and so the checksums) differ: the layouts agree.
            let mut v2 = to_bytes(&m).unwrap();
            assert_eq!(v2.len(), v1.len());
            assert_eq!(v2[8], VERSION as u8);
            v2[8] = 1;
            fix_crcs(&mut v2);
            assert_eq!(v2, v1, "{name}");
            // Version 1 knows neither snorm8 bases nor f16 texel data.
            for (at, value) in [(12usize, 2u8), (13, 1), (12, 3)] {
                let mut x = v1.clone();
                x[at] = value;
                fix_crcs(&mut x);
                let (off, msg) = format_error(from_bytes(name, &x));
                assert_eq!(off, 12, "{msg}");
                assert!(msg.contains("unknown flags"), "{msg}");
            }
        }
    }

    #[test]
    fn every_truncation_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.spmm");
        for (precision, texel) in [
            (BasisPrecision::F16, TexelPrecision::F32),
            (BasisPrecision::Snorm8, TexelPrecision::F16),
            (BasisPrecision::Snorm8Sq, TexelPrecision::F16),
            (BasisPrecision::Snorm8Sq, TexelPrecision::Q8),
        ] {
            let b = to_bytes(&model_with(precision, texel)).unwrap();
            let l = layout_of(&b);
            for n in 0..b.len() {
                let (off, msg) = format_error(from_bytes("x", &b[..n]));
                assert!(msg.contains("truncated"), "{n}: {msg}");
                assert_eq!(off, n as u64);
                let in_scales = (l.scales..l.basis).contains(&(n as u64));
                if n % 37 == 0 || n < 90 || in_scales {
                    std::fs::write(&path, &b[..n]).unwrap();
                    let e = read(&path).unwrap_err().to_string();
                    assert!(e.contains("t.spmm") && e.contains("truncated"), "{n}: {e}");
                    assert!(matches!(read_header(&path), Err(SpmmError::Format { .. })), "{n}");
                }
            }
        }
    }

    #[test]
    fn a_short_file_of_other_bytes_is_not_an_spmm() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("other.spmm");
        for bytes in [&b"VSPMX"[..], &b"PK\x03\x04 a zip"[..], &[0x5a; 64][..]] {
            let (off, msg) = format_error(from_bytes("x", bytes));
            assert!(msg.contains("not an .spmm file"), "{bytes:?}: {msg}");
            assert_eq!(off, 0);
            std::fs::write(&path, bytes).unwrap();
            let e = read(&path).unwrap_err().to_string();
            assert!(e.contains("other.spmm") && e.contains("not an .spmm file"), "{e}");
            assert!(matches!(read_header(&path), Err(SpmmError::Format { offset: 0, .. })));
        }
    }

    #[test]
    fn sizes_must_agree_with_the_length() {
        let b = to_bytes(&model(BasisPrecision::F16)).unwrap();
        let mut x = b.clone();
        x.extend_from_slice(&[0; 8]);
        let (off, msg) = format_error(from_bytes("x", &x));
        assert!(msg.contains("trailing"), "{msg}");
        assert_eq!(off, b.len() as u64);
        // A header that states another length than its counts need.
        let mut x = b.clone();
        let stated = u64::from_le_bytes(x[64..72].try_into().unwrap()) + 8;
        x[64..72].copy_from_slice(&stated.to_le_bytes());
        x.extend_from_slice(&[0; 8]);
        fix_crcs(&mut x);
        assert_eq!(format_error(from_bytes("x", &x)).0, 64);
        // Counts that agree with a stated length but not the real one.
        let mut x = b;
        x[36] = 3; // components 2 -> 3
        let l = Layout::new(
            5,
            3,
            6,
            5,
            3,
            3,
            BasisPrecision::F16,
            TexelPrecision::F32,
            ResidualLayout::Rgb,
            x[40] as u64,
            x[48] as u64,
            u64::from_le_bytes(x[56..64].try_into().unwrap()),
        )
        .unwrap();
        x[64..72].copy_from_slice(&l.file_bytes.to_le_bytes());
        fix_crcs(&mut x);
        let (_, msg) = format_error(from_bytes("x", &x));
        assert!(msg.contains("truncated"), "{msg}");
    }

    #[test]
    fn absurd_counts_are_rejected_before_allocating() {
        let b = to_bytes(&model(BasisPrecision::F16)).unwrap();
        let cases: [(usize, u64, u64); 9] = [
            (16, u32::MAX as u64, 16), // width
            (24, 0, 24),               // no views
            (28, 1 << 20, 28),         // lights
            (32, 257, 32),             // clusters
            (32, 0, 32),               // clusters
            (36, 1 << 30, 36),         // components
            (40, u32::MAX as u64, 40), // texel lobes (u64 field, low half)
            (48, u32::MAX as u64, 48), // dictionary lobes
            (56, u32::MAX as u64, 56), // metadata length
        ];
        for (at, value, expect) in cases {
            let mut x = b.clone();
            x[at..at + 4].copy_from_slice(&(value as u32).to_le_bytes());
            if at == 16 {
                x[20..24].copy_from_slice(&u32::MAX.to_le_bytes());
            }
            fix_crcs(&mut x);
            let (off, msg) = format_error(from_bytes("x", &x));
            assert_eq!(off, expect, "field at {at}: {msg}");
        }
    }

    #[test]
    fn bad_values_are_reported_at_their_offset() {
        let m = model(BasisPrecision::F16);
        let b = to_bytes(&m).unwrap();
        let l = layout_of(&b);
        // Cluster id out of range.
        let mut x = b.clone();
        x[l.cluster_ids as usize + 2] = 7;
        fix_crcs(&mut x);
        assert_eq!(format_error(from_bytes("x", &x)).0, l.cluster_ids + 2);
        // Lobe index out of range.
        assert!(l.texel_lobes > 0);
        let mut x = b.clone();
        x[l.lobe_indices as usize..l.lobe_indices as usize + 2]
            .copy_from_slice(&999u16.to_le_bytes());
        fix_crcs(&mut x);
        let (off, msg) = format_error(from_bytes("x", &x));
        assert_eq!(off, l.lobe_indices, "{msg}");
        // NaN weight, NaN coefficient, NaN basis value, negative weight.
        for (at, bytes) in [
            (l.lobe_weights + 4, f32::NAN.to_le_bytes().to_vec()),
            (l.lobe_weights + 8, (-1.0f32).to_le_bytes().to_vec()),
            (l.coefficients + 8, f32::INFINITY.to_le_bytes().to_vec()),
            (l.basis + 6, half::f16::NAN.to_le_bytes().to_vec()),
            (l.views + 4, f32::NAN.to_le_bytes().to_vec()),
            (l.dict + 8, f32::NAN.to_le_bytes().to_vec()),
        ] {
            let mut x = b.clone();
            x[at as usize..at as usize + bytes.len()].copy_from_slice(&bytes);
            fix_crcs(&mut x);
            let (off, msg) = format_error(from_bytes("x", &x));
            assert_eq!(off, at, "{msg}");
        }
        // Unknown lobe model, non-orthonormal frame, lobe counts not adding up, padding.
        let mut x = b.clone();
        x[l.dict as usize] = 9;
        fix_crcs(&mut x);
        assert_eq!(format_error(from_bytes("x", &x)).0, l.dict);
        let mut x = b.clone();
        x[l.dict as usize + 16..l.dict as usize + 20].copy_from_slice(&3.0f32.to_le_bytes());
        fix_crcs(&mut x);
        assert_eq!(format_error(from_bytes("x", &x)).0, l.dict);
        let mut x = b.clone();
        x[l.lobe_counts as usize] = x[l.lobe_counts as usize].wrapping_add(1);
        fix_crcs(&mut x);
        assert_eq!(format_error(from_bytes("x", &x)).0, l.lobe_counts);
        let mut x = b.clone();
        x[l.lobe_counts as usize - 1] = 1;
        fix_crcs(&mut x);
        let (_, msg) = format_error(from_bytes("x", &x));
        assert!(msg.contains("padding"), "{msg}");
        // Broken metadata JSON.
        let mut x = b.clone();
        x[l.meta as usize] = b'#';
        fix_crcs(&mut x);
        assert_eq!(format_error(from_bytes("x", &x)).0, l.meta);
    }

    #[test]
    fn bad_snorm8_scales_and_codes_are_reported_at_their_offset() {
        for precision in [BasisPrecision::Snorm8, BasisPrecision::Snorm8Sq] {
            bad_snorm8_scales_and_codes_at(precision);
        }
    }

    fn bad_snorm8_scales_and_codes_at(precision: BasisPrecision) {
        let m = model_with(precision, TexelPrecision::F16);
        let b = to_bytes(&m).unwrap();
        let l = layout_of(&b);
        assert_eq!(
            l.scales,
            80 + pad8(l.meta_bytes).unwrap() + 8 * 11 + 16 + 52 * l.dictionary_lobes
        );
        let vpt = m.values_per_texel() as u64;
        // Vector 4 (cluster 1, component 0): its scale and codes.
        let (s4, c4) = (l.scales + 16, l.basis + 4 * vpt);
        let scale4 = f32::from_le_bytes(b[s4 as usize..s4 as usize + 4].try_into().unwrap());
        assert!(scale4 > 0.0);
        let with = |at: u64, bytes: &[u8]| {
            let mut x = b.clone();
            x[at as usize..at as usize + bytes.len()].copy_from_slice(bytes);
            fix_crcs(&mut x);
            format_error(from_bytes("x", &x))
        };
        for (value, what) in [
            (f32::NAN, "expected a finite number >= 0"),
            (f32::INFINITY, "expected a finite number >= 0"),
            (-scale4, "expected a finite number >= 0"),
            (-0.0, "expected a finite number >= 0"),
            (1e-35, "expected 0 or"),
            (1e35, "expected 0 or"),
            (0.0, "a zero scale needs every code 0"),
            (scale4 * 1.5, ""), // any other scale is fine: the codes define the values
        ] {
            let mut x = b.clone();
            x[s4 as usize..s4 as usize + 4].copy_from_slice(&value.to_le_bytes());
            fix_crcs(&mut x);
            let r = from_bytes("x", &x);
            if what.is_empty() {
                let back = r.unwrap();
                let curve = precision.curve().unwrap();
                let code = b[c4 as usize] as i8;
                assert_eq!(back.cluster_component(1, 0)[0], curve.decode(code, scale4 * 1.5));
                assert_eq!(m.cluster_component(1, 0)[0], curve.decode(code, scale4));
                assert_eq!(to_bytes(&back).unwrap(), x);
                continue;
            }
            let (off, msg) = format_error(r);
            assert_eq!(off, s4, "scale {value}: {msg}");
            assert!(
                msg.contains(what) && msg.contains("cluster 1 residual basis vector 1"),
                "{msg}"
            );
        }
        // A code of -128, and codes whose largest magnitude is not 127.
        let (off, msg) = with(c4 + 5, &[0x80]);
        assert_eq!(off, c4 + 5, "{msg}");
        assert!(msg.contains("code -128"), "{msg}");
        let codes: Vec<u8> =
            b[c4 as usize..(c4 + vpt) as usize].iter().map(|&x| ((x as i8) / 2) as u8).collect();
        let (off, msg) = with(c4, &codes);
        assert_eq!(off, s4, "{msg}");
        assert!(msg.contains("largest code magnitude to be 127, it is 63"), "{msg}");
        let (off, msg) = with(c4, &vec![0u8; vpt as usize]);
        assert_eq!(off, s4, "{msg}");
        assert!(msg.contains("it is 0"), "{msg}");
        // Padding after the scales (9 vectors: 36 bytes, then 4 of padding).
        assert_eq!(l.basis - l.scales, 40);
        let (off, msg) = with(l.scales + 37, &[1]);
        assert_eq!(off, l.scales + 37);
        assert!(msg.contains("padding"), "{msg}");
        // f16 lobe weights and coefficients.
        let tb = 2;
        for (at, bytes) in [
            (l.lobe_weights + tb, half::f16::NAN.to_le_bytes()),
            (l.lobe_weights + 2 * tb, half::f16::from_f32(-0.5).to_le_bytes()),
            (l.coefficients + 3 * tb, half::f16::INFINITY.to_le_bytes()),
        ] {
            let (off, msg) = with(at, &bytes);
            assert_eq!(off, at, "{msg}");
        }
        assert_eq!(l.coefficients - l.lobe_weights, pad8(6 * l.texel_lobes).unwrap());
    }

    #[test]
    fn bad_8_bit_coefficients_are_reported_at_their_offset() {
        let m = model_with(BasisPrecision::Snorm8Sq, TexelPrecision::Q8);
        let b = to_bytes(&m).unwrap();
        let l = layout_of(&b);
        let record = 2 + 1; // 2 RGB components: an exponent byte and 2 codes a texel
        assert_eq!(l.crc - l.coefficients, pad8(15 * record).unwrap());
        // Texel 3's record.
        let at = l.coefficients as usize + 3 * record as usize;
        let e = b[at] as i8;
        let codes = [b[at + 1] as i8, b[at + 2] as i8];
        assert!(e > -126 && e < 122, "{e}");
        assert!(codes.iter().any(|q| q.unsigned_abs() >= 64), "{codes:?}");
        // The decoded values are those of the codes.
        let back = from_bytes("x", &b).unwrap();
        for j in 0..2 {
            assert_eq!(back.coefficients(3)[j], codes[j] as f32 * (e as f32).exp2());
        }
        let halved = |x: &mut Vec<u8>| {
            // The same values with one more in the exponent, where the codes are even: not the
            // smallest exponent, so not the stored form.
            x[at] = (e + 1) as u8;
            x[at + 1] = (codes[0] / 2) as u8;
            x[at + 2] = (codes[1] / 2) as u8;
        };
        let cases: [(usize, Option<u8>, &str); 4] = [
            (at + 1, Some(0x80), "code -128"),
            (at, Some(123), "exponent 123"),
            (at, Some((-127i8) as u8), "exponent -127"),
            (at, None, "largest"),
        ];
        for (off, value, what) in cases {
            let mut x = b.clone();
            match value {
                Some(v) => x[off] = v,
                None => halved(&mut x),
            }
            fix_crcs(&mut x);
            let (o, msg) = format_error(from_bytes("x", &x));
            assert_eq!(o, off as u64, "{what}: {msg}");
            assert!(msg.contains(what) && msg.contains("texel 3"), "{what}: {msg}");
        }
    }

    #[test]
    fn checksum_catches_body_corruption() {
        let b = to_bytes(&model(BasisPrecision::F32)).unwrap();
        let l = layout_of(&b);
        for at in [l.meta + 3, l.basis + 10, l.coefficients, l.crc - 1, l.crc] {
            let mut x = b.clone();
            x[at as usize] ^= 0x10;
            let (off, msg) = format_error(from_bytes("x", &x));
            assert_eq!(off, l.crc, "{msg}");
            assert!(msg.contains("checksum"));
        }
    }

    #[test]
    fn invalid_models_are_not_written() {
        let mut m = model(BasisPrecision::F16);
        m.lobe_weights_mut()[0] = [f32::NAN, 0.0, 0.0];
        let dir = tempfile::tempdir().unwrap();
        assert!(write(dir.path().join("bad.spmm"), &m).is_err());
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
        assert!(matches!(read(dir.path().join("missing.spmm")), Err(SpmmError::Io { .. })));
    }
}
