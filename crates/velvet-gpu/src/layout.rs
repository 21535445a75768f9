//! `#[repr(C)]` mirrors of the WGSL structs (checked against the shaders by a naga test) and the
//! layout constants shared with them.
//!
//! # The material heap
//!
//! All material data lives in one logical array of u32 words, the *heap*
//! ([`crate::heap::Heap`]), split across up to eight storage bindings when it is larger than
//! the device's binding limit (the analogue of the paper's slices of 3D textures). A
//! [`GpuMaterial`] holds word offsets into it. An SPMM material packs, following Silva & Santos
//! 2012, section 3:
//!
//! | array | per | type | offset field |
//! | --- | --- | --- | --- |
//! | cluster id | texel | u8 (4 per word) | `clusters` |
//! | lobe count m | texel | u8 | `counts` |
//! | lobe index into the cluster's dictionary | lobe slot (`max_lobes` per texel, fixed stride) | u16 (2 per word) | `indices` |
//! | lobe weight | lobe slot | 3 x f32 (RGB; f16 weights of the file are exact in f32) | `weights` |
//! | residual coefficients | texel | K x f32 (also for a model that stores them as f16: the values are exact in f32); an 8-bit basis adds the texel's cluster mean scale (K + 1 words, the scale last) and stores each coefficient times its component's scale; scalar components: 8-bit codes and a power-of-two scale (below) | `coeffs` |
//! | component scales, then the mean's | cluster (scalar components) | f32 ([`scalar_scale_stride`] words) | `scales` |
//! | first dictionary lobe | cluster | u32 | `dict_offsets` |
//! | dictionary lobe | lobe | [`LOBE_WORDS`] words: model, kernel constants, frame | `dict` |
//! | residual basis | cluster x (view, light) pair | the pair's K + 1 RGB vectors, mean first: f16 packed 3 halves per vector, RGBA f32 (4 words per vector), or snorm8 packed 3 bytes per vector ([`BasisFormat::Snorm8`]); each pair padded to [`basis_pair_words`] | `basis` |
//! | direction tables | view, light | [`TABLE_WORDS`]-word header, 16-float records, compact grid | `view_table`, `light_table` |
//!
//! Like the paper, lobe slots have a fixed stride per texel (the model's largest lobe count)
//! and the per-texel count says how many are used. The basis is ordered so that the K + 1
//! vectors a (view, light) tap needs are contiguous. Dictionary lobes, direction-table records
//! and basis pairs start at multiples of 4 words, so that the shaders read them 16 bytes at a
//! time (`hw4`). A raw BTF material (`btf`) stores its table
//! as f16 RGB per texel and pair (`btf`) and its direction tables.
//!
//! # The 8-bit basis
//!
//! With [`crate::basis::GpuBasis::Snorm8`] (chosen at upload, whatever the `.spmm` file
//! stores), or for a model whose file stores an snorm8 basis
//! (`velvet_spmm::model::BasisPrecision::Snorm8`, packed from the same codes and scales with
//! [`crate::basis::GpuBasis::Stored`]), each basis entry is one signed byte read with WGSL
//! `unpack4x8snorm`, byte
//! `3 k + channel` of its pair (4 per word, low byte first). Vector k of cluster c has one scale
//! `s_k = max |B_k|` over all its pairs and channels, and code `round(127 B / s_k)`, so the GPU
//! decodes `s_k * code / 127` ([`crate::basis::quantise_vector`]); on the square curve
//! ([`BasisFormat::Snorm8Sq`], flag [`MAT_BASIS_SQUARE`]) the code is the nearest of the
//! values `s_k u |u|`, `u = code / 127`, and the taps square `unpack4x8snorm`'s `u` with its
//! sign before weighting it. The scales never reach the
//! taps: the packer stores each texel's coefficients as `c_k s_k` of its cluster, and the mean's
//! scale `s_0` (the mean's coefficient is 1) as one more coefficient word after them, read once
//! per hit. A pair of K + 1 vectors takes 3 (K + 1) bytes, padded to a multiple of 4 words like
//! the others: one 16-byte load up to K = 4, two up to K = 9 (the 32-byte pair is also one
//! aligned 32-byte memory sector, where a tighter 2-word padding would straddle two sectors for
//! half of the pairs). [`crate::basis::dequantised`] is the CPU specification: the model whose
//! basis holds the decoded values.
//!
//! # The scalar residual layout
//!
//! A model with scalar components (`velvet_spmm::model::ResidualLayout::Scalar`, flag
//! [`MAT_RESIDUAL_SCALAR`]) is always packed with an 8-bit basis (its stored snorm8 codes, or
//! its f16 or f32 basis quantised on the square curve under `stored`). A pair holds the mean's 3
//! codes, then one code per component: `3 + K` bytes, padded to a multiple of 4 words
//! ([`scalar_pair_words`]: one 16-byte load up to K = 13, two up to K = 29).
//!
//! Its texel coefficients are 8-bit too: the `3 K` values `c_{k,ch}` of a texel as the codes
//! `q` and the power-of-two scale `2^e` of `velvet_spmm::model::TexelPrecision::Q8` (the
//! codes a `q8` file stores; a model stored with f16 or f32 coefficients is rounded to them at
//! upload, [`crate::basis::gpu_reference`]). They are grouped by four components: group `g`
//! (components `4 g .. 4 g + 3`) is the 16 bytes at word `4 g`, its 12 codes component-major,
//! channel-minor (byte `3 (k - 4 g) + ch`), so that one 16-byte load reads a group
//! ([`scalar_coeff_stride`]); word 3 of group 0 holds `2^e` as an f32. The component scales
//! `s_k` of the 8-bit basis, which the RGB layout multiplies into the coefficients, are one
//! table per cluster ([`scalar_scale_stride`] words at [`GpuMaterial::scales`]): `s_k` at word
//! `k`, the mean's scale `s_0` at word `4 ceil(K / 4)`, so that group `g`'s four scales are
//! one 16-byte load too. A tap's component `k` in channel `ch` then weighs
//! `q_{k,ch} 2^e s_k`, exactly the coefficient times the scale: at K = 18 a texel's
//! coefficients take 80 bytes instead of 224.

use bytemuck::{Pod, Zeroable};
use velvet_spmm::snorm8::Curve;

/// Heap words per dictionary lobe (`lobes.wgsl`).
pub const LOBE_WORDS: usize = 16;

/// Heap words of a direction-table header (`interp.wgsl`).
pub const TABLE_WORDS: usize = 12;

/// How a residual basis is stored on the GPU.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BasisFormat {
    /// RGBA f32, 4 words per vector.
    F32,
    /// f16, 3 halves per vector.
    F16,
    /// snorm8 with one scale per cluster and vector, 3 bytes per vector (the module docs), on
    /// the linear curve.
    Snorm8,
    /// As [`BasisFormat::Snorm8`] on the square curve (`velvet_spmm::snorm8::Curve::Square`).
    Snorm8Sq,
}

impl BasisFormat {
    /// `f32`, `f16`, `snorm8` or `snorm8sq`.
    pub fn name(self) -> &'static str {
        match self {
            BasisFormat::F32 => "f32",
            BasisFormat::F16 => "f16",
            BasisFormat::Snorm8 => "snorm8",
            BasisFormat::Snorm8Sq => "snorm8sq",
        }
    }

    /// Its [`GpuMaterial::flags`] bits ([`MAT_BASIS_F16`], [`MAT_BASIS_SNORM8`], with
    /// [`MAT_BASIS_SQUARE`] for the square curve; none for f32).
    pub const fn flag(self) -> u32 {
        match self {
            BasisFormat::F32 => 0,
            BasisFormat::F16 => MAT_BASIS_F16,
            BasisFormat::Snorm8 => MAT_BASIS_SNORM8,
            BasisFormat::Snorm8Sq => MAT_BASIS_SNORM8 | MAT_BASIS_SQUARE,
        }
    }

    /// The format [`GpuMaterial::flags`] name.
    pub const fn of_flags(flags: u32) -> BasisFormat {
        if flags & MAT_BASIS_F16 != 0 {
            BasisFormat::F16
        } else if flags & MAT_BASIS_SNORM8 != 0 {
            if flags & MAT_BASIS_SQUARE != 0 { BasisFormat::Snorm8Sq } else { BasisFormat::Snorm8 }
        } else {
            BasisFormat::F32
        }
    }

    /// The 8-bit curve of an snorm8 format (`None` for f32 and f16).
    pub const fn curve(self) -> Option<Curve> {
        match self {
            BasisFormat::Snorm8 => Some(Curve::Linear),
            BasisFormat::Snorm8Sq => Some(Curve::Square),
            BasisFormat::F32 | BasisFormat::F16 => None,
        }
    }

    /// Its bit of the `BASIS_FORMATS` pipeline constant (`heap.wgsl`): 1 f16, 2 f32, 4 snorm8
    /// (both curves: one code path, the curve chosen per material).
    pub const fn specialization_bit(self) -> u32 {
        match self {
            BasisFormat::F16 => 1,
            BasisFormat::F32 => 2,
            BasisFormat::Snorm8 | BasisFormat::Snorm8Sq => 4,
        }
    }

    /// Coefficient words per texel of a model with `k` components: K, or K + 1 with the mean's
    /// scale for the snorm8 formats (`spmm.wgsl` computes the same).
    pub const fn coeff_stride(self, k: usize) -> usize {
        match self {
            BasisFormat::Snorm8 | BasisFormat::Snorm8Sq => k + 1,
            BasisFormat::F32 | BasisFormat::F16 => k,
        }
    }
}

/// Heap words of one (view, light) pair of a residual basis with `k1` = K + 1 vectors: f16
/// packs 3 halves per vector, f32 stores RGBA (4 words per vector), snorm8 3 bytes per
/// vector; rounded up to a multiple of 4 words (`spmm.wgsl` computes the same).
pub const fn basis_pair_words(k1: usize, format: BasisFormat) -> usize {
    let words = match format {
        BasisFormat::F32 => 4 * k1,
        BasisFormat::F16 => (3 * k1).div_ceil(2),
        BasisFormat::Snorm8 | BasisFormat::Snorm8Sq => (3 * k1).div_ceil(4),
    };
    words.next_multiple_of(4)
}

/// Heap words of one (view, light) pair of a scalar-layout basis with `k` components: the mean's
/// 3 codes and `k` more, rounded up to a multiple of 4 words (`spmm.wgsl` computes the same).
pub const fn scalar_pair_words(k: usize) -> usize {
    (3 + k).div_ceil(4).next_multiple_of(4)
}

/// Coefficient words per texel of a scalar-layout model with `k` components: one 16-byte
/// group of 12 codes per 4 components, `4 ceil(k / 4)` (the module documentation;
/// `spmm.wgsl` computes the same).
pub const fn scalar_coeff_stride(k: usize) -> usize {
    4 * k.div_ceil(4)
}

/// The word of the mean's scale in a cluster's scale table of a scalar-layout model with `k`
/// components: after the component scales padded to whole 16-byte groups, `4 ceil(k / 4)`
/// (`spmm.wgsl`: `scalar_group_words`).
pub const fn scalar_mean_scale_word(k: usize) -> usize {
    4 * k.div_ceil(4)
}

/// Words per cluster of a scalar-layout model's scale table with `k` components: the
/// component scales, then the mean's scale in a 16-byte group of its own
/// ([`scalar_mean_scale_word`] + 4; `spmm.wgsl` computes the same).
pub const fn scalar_scale_stride(k: usize) -> usize {
    scalar_mean_scale_word(k) + 4
}

/// Components the scalar taps read in at most two 16-byte loads per pair (`spmm.wgsl`: one
/// load up to K = 13); a model with more takes the general path.
pub const SCALAR_FAST_COMPONENTS: u32 = 29;

/// Storage bindings the heap can be split across (`heap.wgsl`).
pub const HEAP_BINDINGS: usize = 8;

/// Residual coefficients an SPMM hit keeps in registers (`spmm.wgsl`); a model with more
/// components takes the general path, which reads them from the heap.
pub const SHARED_COEFFS: u32 = 8;

/// The residual component limit meaning "all" (`spmm.wgsl`).
pub const ALL_COMPONENTS: u32 = u32::MAX;

/// Material kinds as the shaders number them.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u32)]
pub enum MaterialKindId {
    Lambert = 0,
    Ggx = 1,
    Mirror = 2,
    Spmm = 3,
    Btf = 4,
}

/// [`GpuMaterial::flags`]: the residual basis is f16.
pub const MAT_BASIS_F16: u32 = 1;
/// [`GpuMaterial::flags`]: evaluate the analytic part only.
pub const MAT_RESIDUAL_OFF: u32 = 2;
/// [`GpuMaterial::flags`]: the residual basis is snorm8 ([`BasisFormat::Snorm8`]).
pub const MAT_BASIS_SNORM8: u32 = 4;
/// [`GpuMaterial::flags`], with [`MAT_BASIS_SNORM8`]: its codes are on the square curve
/// ([`BasisFormat::Snorm8Sq`]).
pub const MAT_BASIS_SQUARE: u32 = 8;
/// [`GpuMaterial::flags`], with [`MAT_BASIS_SNORM8`]: scalar residual components (the module
/// documentation).
pub const MAT_RESIDUAL_SCALAR: u32 = 16;

/// One material (144 bytes; WGSL `Material` in `heap.wgsl`).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct GpuMaterial {
    /// [`MaterialKindId`].
    pub kind: u32,
    /// [`MAT_BASIS_F16`] | [`MAT_RESIDUAL_OFF`] | [`MAT_BASIS_SNORM8`] | [`MAT_BASIS_SQUARE`] |
    /// [`MAT_RESIDUAL_SCALAR`].
    pub flags: u32,
    /// Texels along u (SPMM, BTF).
    pub width: u32,
    /// Texels along v.
    pub height: u32,
    /// Lambert / GGX diffuse albedo, linear RGB; w = GGX alpha (roughness squared).
    pub albedo: [f32; 4],
    /// GGX Schlick F0 (rgb); w = 1 / tile size in metres (SPMM, BTF).
    pub f0: [f32; 4],
    /// Added ideal mirror reflectance (rgb); w = cos of the pattern rotation.
    pub mirror: [f32; 4],
    /// sin of the pattern rotation.
    pub rot_sin: f32,
    /// Captured view directions.
    pub n_views: u32,
    /// Captured light directions.
    pub n_lights: u32,
    /// Residual components K stored.
    pub components: u32,
    /// Lobe slots per texel.
    pub max_lobes: u32,
    /// Heap offsets (words); see the module documentation.
    pub clusters: u32,
    pub counts: u32,
    pub indices: u32,
    pub weights: u32,
    pub coeffs: u32,
    pub dict_offsets: u32,
    pub dict: u32,
    pub basis: u32,
    pub view_table: u32,
    pub light_table: u32,
    pub btf: u32,
    /// Scalar-layout SPMM: the clusters' scale tables ([`scalar_scale_stride`] words each).
    pub scales: u32,
    pub _pad0: u32,
    pub _pad1: u32,
    pub _pad2: u32,
}

/// A point light (32 bytes; WGSL `Light` in `frame.wgsl`).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct GpuLight {
    /// Position, metres; w unused.
    pub position: [f32; 4],
    /// Radiant intensity per channel, W/sr; w = its largest channel (where the lights share a
    /// colour, the multiple of the frame's tint, [`GpuFrame::tint_r`] to `tint_b`, it is).
    pub intensity: [f32; 4],
}

/// [`GpuFrame::flags`]: trace ambient-occlusion rays.
pub const FRAME_AO: u32 = 1;
/// [`GpuFrame::flags`]: jitter primary rays inside their pixel.
pub const FRAME_JITTER: u32 = 2;

/// The pixels a workgroup of the frame kernel shades: `width` x `height`, multiples of 8 and 4,
/// each warp of 32 invocations an 8 x 4 block of it, the blocks row by row (WGSL `TILE_W` and
/// `TILE_H` in `frame.wgsl`, written into the module by [`crate::shaders::frame_module_for`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct FrameTile {
    /// Pixels across (a multiple of 8).
    pub width: u32,
    /// Pixels down (a multiple of 4).
    pub height: u32,
}

impl FrameTile {
    /// 16 x 8 (four warps): 0.87 to 1.01 times the frame time of 8 x 8 on an H100 (one
    /// Lambertian point 1.04), 16 x 16 0.84 to 1.05 times, six or sixteen warps mostly slower
    /// (BENCHMARKS.md, "The frame kernel's tile").
    pub const DEFAULT: FrameTile = FrameTile { width: 16, height: 8 };
    /// The most invocations a tile may have (a device may allow fewer: `Renderer::new` checks).
    pub const MAX_INVOCATIONS: u32 = 1024;

    /// A tile of `width` x `height` pixels.
    ///
    /// # Errors
    /// Unless the width is a positive multiple of 8, the height a positive multiple of 4 and
    /// their product at most [`FrameTile::MAX_INVOCATIONS`].
    pub fn new(width: u32, height: u32) -> crate::Result<FrameTile> {
        let invocations = width as u64 * height as u64;
        if width == 0 || height == 0 || !width.is_multiple_of(8) || !height.is_multiple_of(4) {
            return Err(crate::GpuError::Invalid(format!(
                "frame tile {width}x{height}: the width must be a multiple of 8 and the height \
                 a multiple of 4 (each warp shades an 8 x 4 block)"
            )));
        }
        if invocations > Self::MAX_INVOCATIONS as u64 {
            return Err(crate::GpuError::Invalid(format!(
                "frame tile {width}x{height}: {invocations} invocations a workgroup, at most {}",
                Self::MAX_INVOCATIONS
            )));
        }
        Ok(FrameTile { width, height })
    }

    /// Invocations a workgroup: one per pixel.
    pub fn invocations(self) -> u32 {
        self.width * self.height
    }

    /// Workgroups that cover a `width` x `height` image.
    pub fn workgroups(self, width: u32, height: u32) -> (u32, u32) {
        (width.div_ceil(self.width), height.div_ceil(self.height))
    }

    /// `WxH`, as the command line takes it.
    pub fn name(self) -> String {
        format!("{}x{}", self.width, self.height)
    }
}

impl Default for FrameTile {
    fn default() -> Self {
        FrameTile::DEFAULT
    }
}

impl std::str::FromStr for FrameTile {
    type Err = crate::GpuError;

    /// `WxH`, e.g. `16x8`.
    fn from_str(s: &str) -> crate::Result<FrameTile> {
        let parsed = s.split_once(['x', 'X']).and_then(|(w, h)| {
            Some((w.trim().parse::<u32>().ok()?, h.trim().parse::<u32>().ok()?))
        });
        match parsed {
            Some((w, h)) => FrameTile::new(w, h),
            None => {
                Err(crate::GpuError::Invalid(format!("frame tile {s:?}: expected WxH, e.g. 16x8")))
            }
        }
    }
}

/// Per-frame uniform (128 bytes; WGSL `FrameUniform` in `frame.wgsl`).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct GpuFrame {
    /// Camera position (metres); w = tan(fov_y / 2).
    pub origin: [f32; 4],
    /// Unit view direction; w = width / height.
    pub forward: [f32; 4],
    /// Unit image-right direction; w = the ambient radiance's largest channel (where it shares
    /// the lights' colour, the multiple of the tint, `tint_r` to `tint_b`, it is).
    pub right: [f32; 4],
    /// Unit image-up direction; w = ray offset along the geometric normal, metres.
    pub up: [f32; 4],
    /// Ambient radiance (rgb); w = AO distance, metres.
    pub ambient: [f32; 4],
    pub width: u32,
    pub height: u32,
    /// 0 restarts the accumulation.
    pub frame_index: u32,
    pub light_count: u32,
    /// Maximum number of specular bounces.
    pub specular_depth: u32,
    /// [`FRAME_AO`] | [`FRAME_JITTER`].
    pub flags: u32,
    /// Residual component limit ([`ALL_COMPONENTS`] for all).
    pub components: u32,
    /// BVH nodes (0 for an empty scene).
    pub node_count: u32,
    /// Random seed of the image.
    pub seed: u32,
    /// The colour the lights and the ambient light share, largest channel 1, where they share
    /// one (the frame kernel built with `FOLD_LIGHTS`; [`crate::renderer::shared_colour`]):
    /// red, green, blue.
    pub tint_r: f32,
    pub tint_g: f32,
    pub tint_b: f32,
}

/// Ray and evaluation counts of one frame (32 bytes; WGSL `RayCounters` in `frame.wgsl`),
/// written by the counting pipeline only.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Pod, Zeroable)]
pub struct GpuRayCounters {
    /// Primary rays (one per pixel).
    pub primary: u32,
    /// Shadow rays.
    pub shadow: u32,
    /// Ambient-occlusion rays.
    pub ao: u32,
    /// Specular reflection rays.
    pub specular: u32,
    /// SPMM evaluations (lights and AO at SPMM hits that were not in shadow).
    pub spmm_evals: u32,
    /// Raw BTF evaluations.
    pub btf_evals: u32,
    /// Closest hits found (primary and specular rays that hit).
    pub hits: u32,
    pub _pad0: u32,
}

impl GpuRayCounters {
    /// All rays traced.
    pub fn rays(&self) -> u64 {
        self.primary as u64 + self.shadow as u64 + self.ao as u64 + self.specular as u64
    }
}

/// Tone-mapping uniform (32 bytes; WGSL `TonemapUniform` in `tonemap.wgsl`).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct GpuTonemap {
    pub width: u32,
    pub height: u32,
    /// 0 Khronos PBR Neutral, 1 clamp.
    pub mode: u32,
    pub _pad0: u32,
    /// Linear scale applied before tone mapping.
    pub exposure: f32,
    pub _pad1: f32,
    pub _pad2: f32,
    pub _pad3: f32,
}

/// One query of the evaluation kernel (32 bytes; WGSL `EvalQuery` in `spmm_eval.wgsl`).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct GpuEvalQuery {
    /// Light direction (texel frame); w = bits of the texel index.
    pub wi: [f32; 4],
    /// View direction (texel frame); w = bits of the component limit.
    pub wo: [f32; 4],
}

/// One ray of the traversal test kernel (32 bytes; WGSL `TestRay` in `trace_test.wgsl`).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct GpuTestRay {
    /// Origin (metres); w = t_min.
    pub origin: [f32; 4],
    /// Direction; w = t_max.
    pub dir: [f32; 4],
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn basis_formats_round_trip_through_the_material_flags() {
        let all = [BasisFormat::F32, BasisFormat::F16, BasisFormat::Snorm8, BasisFormat::Snorm8Sq];
        for f in all {
            assert_eq!(BasisFormat::of_flags(f.flag()), f);
            assert_eq!(BasisFormat::of_flags(f.flag() | MAT_RESIDUAL_OFF), f);
        }
        let bits: Vec<u32> = all[..3].iter().map(|f| f.specialization_bit()).collect();
        assert_eq!(bits.iter().fold(0, |a, b| a | b), 7, "{bits:?}: one bit per code path");
        assert_eq!(BasisFormat::Snorm8Sq.specialization_bit(), 4, "the snorm8 path");
    }

    #[test]
    fn frame_tiles_parse_and_cover_the_image() {
        let t: FrameTile = "16x8".parse().unwrap();
        assert_eq!(t, FrameTile::DEFAULT);
        assert_eq!((t.invocations(), t.name()), (128, "16x8".to_string()));
        assert_eq!(" 32 X 4 ".trim().parse::<FrameTile>().unwrap(), FrameTile::new(32, 4).unwrap());
        assert_eq!(t.workgroups(512, 512), (32, 64));
        assert_eq!(t.workgroups(1920, 1080), (120, 135));
        assert_eq!(t.workgroups(17, 9), (2, 2));
        for bad in ["12x8", "16x6", "0x8", "8x0", "64x32", "16", "x8", "16x", "ax8", "-8x8"] {
            let e = bad.parse::<FrameTile>().unwrap_err().to_string();
            assert!(e.contains("frame tile"), "{bad}: {e}");
        }
        assert!(FrameTile::new(32, 32).is_ok(), "1024 invocations");
        assert!(FrameTile::new(u32::MAX - 7, 4).is_err(), "no overflow");
    }
}
