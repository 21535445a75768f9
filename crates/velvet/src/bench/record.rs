//! The benchmark record: every measured point and the figures derived from them, as written to
//! `bench.json` and read back by `velvet bench --compare`.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

/// Median, quartiles and extremes of a set of samples.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Spread {
    pub median: f64,
    pub min: f64,
    /// First quartile (linear interpolation between order statistics).
    pub q1: f64,
    /// Third quartile.
    pub q3: f64,
    pub max: f64,
    /// Number of samples.
    pub n: usize,
}

impl Spread {
    /// The spread of `samples` (non-finite ones left out); `None` when none is finite.
    pub fn of(samples: &[f64]) -> Option<Spread> {
        let mut v: Vec<f64> = samples.iter().copied().filter(|x| x.is_finite()).collect();
        if v.is_empty() {
            return None;
        }
        v.sort_by(f64::total_cmp);
        let q = |p: f64| {
            let x = p * (v.len() - 1) as f64;
            let (i, f) = (x.floor() as usize, x - x.floor());
            if i + 1 < v.len() { v[i] + f * (v[i + 1] - v[i]) } else { v[i] }
        };
        Some(Spread {
            median: q(0.5),
            min: v[0],
            q1: q(0.25),
            q3: q(0.75),
            max: v[v.len() - 1],
            n: v.len(),
        })
    }

    /// The interquartile range over the first quartile (0 where that is not positive).
    pub fn relative_iqr(&self) -> f64 {
        if self.q1 > 0.0 { (self.q3 - self.q1) / self.q1 } else { 0.0 }
    }
}

/// Rays and material evaluations of one frame (`Renderer::count_rays`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Counts {
    pub primary: u64,
    pub shadow: u64,
    pub ao: u64,
    pub specular: u64,
    pub spmm_evals: u64,
    pub btf_evals: u64,
    pub hits: u64,
    /// All rays: primary + shadow + AO + specular.
    pub rays: u64,
}

impl From<velvet_gpu::GpuRayCounters> for Counts {
    fn from(c: velvet_gpu::GpuRayCounters) -> Counts {
        Counts {
            primary: c.primary as u64,
            shadow: c.shadow as u64,
            ao: c.ao as u64,
            specular: c.specular as u64,
            spmm_evals: c.spmm_evals as u64,
            btf_evals: c.btf_evals as u64,
            hits: c.hits as u64,
            rays: c.rays(),
        }
    }
}

/// One measured configuration.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Point {
    /// The sweep it belongs to (`lights`, `spmms`, `coverage`, `resolution`, `components`,
    /// `features`, `roofline`).
    pub sweep: String,
    /// The scene (built-in name or file), `-` for the micro kernels.
    pub scene: String,
    /// A short human label.
    pub label: String,
    /// The swept parameters; with sweep, scene and size they identify the point.
    pub params: BTreeMap<String, serde_json::Value>,
    pub width: u32,
    pub height: u32,
    pub specular_depth: u32,
    pub ambient_occlusion: bool,
    /// Residual component limit (`None` = all).
    pub components: Option<u32>,
    /// Timed frames (kernel repetitions for the micro kernels).
    pub frames: u32,
    /// Untimed frames first.
    pub warmup: u32,
    /// `gpu-timestamps` or `wall-clock`: what `gpu_ms` comes from.
    pub timing: String,
    /// Milliseconds per frame on the GPU (per repetition for the micro kernels).
    pub gpu_ms: Option<Spread>,
    /// Wall-clock milliseconds per frame, one sample per batch of frames.
    pub wall_ms: Option<Spread>,
    /// Ray and evaluation counts of one frame.
    pub counts: Option<Counts>,
    /// Rays per second at the median GPU frame time.
    pub rays_per_s: Option<f64>,
    /// SPMM evaluations per second at the median GPU frame time.
    pub spmm_evals_per_s: Option<f64>,
    /// GPU memory of the packed materials, bytes.
    pub material_bytes: Option<u64>,
    /// Wall time of the warm-up, milliseconds: the untimed frames, then the settling batches
    /// (`None` in records made before it was kept).
    #[serde(default)]
    pub warmup_spent_ms: Option<f64>,
    /// Whether the settling batches agreed before `--settle-ms` ran out ([`crate::bench::settled`];
    /// `None` where no settling ran: `--settle-ms 0`, `--warmup 0`, the micro kernels, older
    /// records).
    #[serde(default)]
    pub settled: Option<bool>,
    /// Further figures of the point (measured coverage, bandwidth, ...).
    #[serde(default)]
    pub extra: BTreeMap<String, f64>,
    #[serde(default)]
    pub note: Option<String>,
    /// Why the point was not measured, if it was not.
    #[serde(default)]
    pub skipped: Option<String>,
}

impl Point {
    /// What identifies the point across records: sweep, scene, parameters, size.
    pub fn key(&self) -> String {
        let params: Vec<String> = self
            .params
            .iter()
            .map(|(k, v)| format!("{k}={}", v.as_str().map_or(v.to_string(), String::from)))
            .collect();
        format!(
            "{} {} [{}] {}x{}",
            self.sweep,
            self.scene,
            params.join(" "),
            self.width,
            self.height
        )
    }

    /// Median GPU milliseconds per frame, if measured.
    pub fn median_ms(&self) -> Option<f64> {
        self.gpu_ms.as_ref().map(|s| s.median)
    }
}

/// The adapter a record was measured on.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Adapter {
    pub name: String,
    pub backend: String,
    pub device_type: String,
    pub driver: String,
    pub driver_info: String,
    /// Whether GPU timestamps were available (else every time is wall clock).
    pub timestamps: bool,
    /// Largest storage binding the material heap was split for, bytes (the device's limit
    /// unless `--max-binding-mib` lowered it).
    pub max_storage_binding_bytes: u64,
}

/// The settings of a run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Settings {
    pub sweeps: Vec<String>,
    /// Sizes of every sweep but `resolution`.
    pub sizes: Vec<[u32; 2]>,
    pub frames: u32,
    pub warmup: u32,
    /// Warm-up went on until this much wall time had passed, milliseconds (0 in records made
    /// before it existed).
    #[serde(default)]
    pub warmup_ms: f64,
    /// After it, timed batches until their medians settle, for at most this long,
    /// milliseconds (0: none; and in records made before it existed).
    #[serde(default)]
    pub settle_ms: f64,
    /// Frames per submission (one wall-clock sample each).
    pub batch: u32,
    /// Rounds of all the sweeps, each point the round with the smallest median frame time
    /// (1 in records made before it existed).
    #[serde(default = "one_round")]
    pub rounds: u32,
    pub scenes: Vec<String>,
    pub light_counts: Vec<u32>,
    /// Where the lights sweep puts its lights: `key` (all around the scene's first light) or
    /// `scene` (around each of the scene's lights in turn; records without this field).
    #[serde(default = "scene_layout")]
    pub light_layout: String,
    pub spmm_counts: Vec<u32>,
    /// Nominal SPMM coverage of the coverage sweep, percent.
    pub coverages: Vec<f64>,
    pub resolutions: Vec<[u32; 2]>,
    /// Lambertian placeholders instead of the demo SPMMs.
    pub placeholders: bool,
    /// Texels per side of the demo materials.
    pub material_size: u32,
    /// `--gpu-basis`: `stored` (the files' own; records without this field), `u8` or `u8sq`.
    #[serde(default = "stored_basis")]
    pub gpu_basis: String,
    /// `--ao-taps`: the SPMM residual taps of the ambient-occlusion direction, `3` or `9`
    /// (records without this field read all 9).
    #[serde(default = "all_ao_taps")]
    pub ao_taps: String,
    /// `--tile`: the pixels a workgroup of the frame kernel shades, `WxH` (records without
    /// this field used 8x8).
    #[serde(default = "eight_by_eight")]
    pub tile: String,
    /// Requested streaming buffer of the roofline sweep, MiB.
    pub stream_mib: u64,
    /// Queries of the evaluation-kernel measurement of the roofline sweep.
    pub eval_queries: u32,
    /// `--max-binding-mib`: the heap's binding size cap, if lowered.
    #[serde(default)]
    pub max_binding_mib: Option<u64>,
}

fn one_round() -> u32 {
    1
}

fn stored_basis() -> String {
    "stored".into()
}

fn all_ao_taps() -> String {
    "9".into()
}

fn eight_by_eight() -> String {
    "8x8".into()
}

fn scene_layout() -> String {
    "scene".into()
}

/// One step of the light-scaling figure.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LightStep {
    pub from: u32,
    pub to: u32,
    /// (T(to) - T(from)) / (to - from), milliseconds.
    pub per_light_ms: f64,
    /// per_light_ms / (T(1) - T(0)); `None` when the first light cost nothing measurable.
    pub ratio: Option<f64>,
}

/// Cost of each added light relative to the shading cost of the first (per scene and size).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LightScaling {
    pub scene: String,
    pub width: u32,
    pub height: u32,
    /// T(0): the frame with no light (primary rays, AO, specular rays still traced).
    pub t0_ms: f64,
    pub t1_ms: f64,
    /// T(1) - T(0).
    pub first_light_ms: f64,
    pub steps: Vec<LightStep>,
    /// Mean of the steps' ratios.
    pub mean_ratio: Option<f64>,
    /// One step from `velvet_gpu::renderer::PAIR_LIGHTS_FROM` lights (from which the frame
    /// always shades lights in pairs) to the most measured: what an added light costs once
    /// the pipeline no longer changes; `None` without both points (and in older records).
    #[serde(default)]
    pub from_paired: Option<LightStep>,
}

/// How much the frame time moves with the number of distinct SPMMs: max over N of
/// |T(N) / T(1) - 1|, and the same of the SPMM shading time S(N) = T(N) - T_lambert(N) (the
/// frame time less that of the same spheres rendered Lambertian).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SpmmSpread {
    /// `cycle` (sphere i: demo material i % 4), `same` (every sphere its own copy of wool) or
    /// `lambert` (no SPMM: the baseline).
    pub variant: String,
    pub width: u32,
    pub height: u32,
    pub t1_ms: f64,
    pub max_rel_dev: f64,
    /// The N where it is reached.
    pub at_spmms: u32,
    /// max over N of |S(N) / S(1) - 1| (needs the lambert points at every N).
    #[serde(default)]
    pub shading_max_rel_dev: Option<f64>,
    #[serde(default)]
    pub shading_at_spmms: Option<u32>,
}

/// Least-squares line T = base + slope * coverage through the coverage sweep.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CoverageFit {
    pub width: u32,
    pub height: u32,
    /// Frame time at 0 % SPMM coverage (fit), milliseconds.
    pub base_ms: f64,
    /// Added frame time at 100 % coverage (fit), milliseconds.
    pub full_coverage_ms: f64,
}

/// The derived figures.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Derived {
    pub light_scaling: Vec<LightScaling>,
    pub spmm_spread: Vec<SpmmSpread>,
    pub coverage: Vec<CoverageFit>,
}

/// Operation counts and bounds of one material in the roofline sweep.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MaterialCost {
    pub name: String,
    pub lobes_per_texel: f64,
    /// Mean lobes per texel by model id (lambertian, oren-nayar, blinn-phong, ward,
    /// cook-torrance, lafortune, ashikhmin-shirley).
    pub lobe_mix: [f64; 7],
    pub components: u32,
    pub light_candidates: f64,
    pub view_candidates: f64,
    /// Per evaluation (per light).
    pub flops: f64,
    pub bytes: f64,
    /// Of `bytes`, the dictionary lobes and the light table.
    pub table_bytes: f64,
    /// What a second light direction shaded with the first adds (the frame shades its lights
    /// two at a time); absent from records made before pairs.
    #[serde(default)]
    pub second_flops: f64,
    #[serde(default)]
    pub second_bytes: f64,
    /// Per hit, shared by its evaluations.
    pub hit_flops: f64,
    pub hit_bytes: f64,
    /// Bandwidth bound of evaluations with the hit work amortised away (many lights):
    /// streamed GB/s / bytes, every byte from memory; evaluations/s.
    pub bandwidth_bound: Option<f64>,
    /// Compute bound, likewise: GFLOP/s / flops; evaluations/s.
    pub compute_bound: Option<f64>,
    /// The evaluation kernel alone (`spmm_eval.wgsl`: one hit and one evaluation per query),
    /// evaluations/s, wall clock.
    pub kernel_evals_per_s: Option<f64>,
    /// Its bounds, with the cost of one hit plus one evaluation.
    pub kernel_bandwidth_bound: Option<f64>,
    pub kernel_compute_bound: Option<f64>,
}

/// The roofline sweep.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Roofline {
    pub stream_bytes: u64,
    /// Best and median streaming-read bandwidth, GB/s.
    pub stream_gb_per_s: f64,
    pub stream_gb_per_s_median: f64,
    pub stream_checksum_ok: bool,
    pub fma_flops: f64,
    /// Best and median fp32 throughput, GFLOP/s.
    pub fma_gflop_per_s: f64,
    pub fma_gflop_per_s_median: f64,
    pub fma_checksum_ok: bool,
    /// `gpu-timestamps` or `wall-clock`.
    pub timing: String,
    /// Machine balance, flops per byte.
    pub balance: f64,
    pub materials: Vec<MaterialCost>,
    /// The cost of the mean statistics of the materials (their average lobe count and K).
    pub mean: Option<MaterialCost>,
    /// SPMM evaluations/s measured in a frame (label of the point), and its material.
    pub frame_point: Option<String>,
    pub frame_material: Option<String>,
    pub frame_evals_per_s: Option<f64>,
    /// SPMM evaluations per closest hit in that frame (the hit work is shared by them).
    pub frame_evals_per_hit: Option<f64>,
    /// The frame's bounds with the cost of an evaluation plus its share of a hit.
    pub frame_bandwidth_bound: Option<f64>,
    pub frame_compute_bound: Option<f64>,
    /// How the operation counts were made.
    pub method: String,
}

/// A whole run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Record {
    pub velvet_version: String,
    /// `git rev-parse HEAD` when the run started (in the current folder, else the
    /// executable's).
    pub git_commit: Option<String>,
    /// Whether tracked files differed from that commit.
    pub git_dirty: Option<bool>,
    /// The commit checked out when the binary was built (its working tree may have differed);
    /// None for records made before it was kept, or a build outside a checkout.
    #[serde(default)]
    pub build_commit: Option<String>,
    /// When the run started, ISO 8601, UTC.
    pub date_utc: String,
    pub command_line: Vec<String>,
    pub adapter: Adapter,
    pub settings: Settings,
    pub notes: Vec<String>,
    pub points: Vec<Point>,
    pub derived: Derived,
    pub roofline: Option<Roofline>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spread_of_known_samples() {
        let s = Spread::of(&[5.0, 1.0, 3.0, 2.0, 4.0, f64::NAN]).unwrap();
        assert_eq!((s.median, s.min, s.max, s.n), (3.0, 1.0, 5.0, 5));
        assert_eq!((s.q1, s.q3), (2.0, 4.0));
        let e = Spread::of(&[1.0, 2.0]).unwrap();
        assert_eq!((e.median, e.q1, e.q3), (1.5, 1.25, 1.75));
        assert_eq!(Spread::of(&[7.0]).unwrap().q3, 7.0);
        assert!(Spread::of(&[]).is_none());
        assert!(Spread::of(&[f64::INFINITY]).is_none());
    }
}
