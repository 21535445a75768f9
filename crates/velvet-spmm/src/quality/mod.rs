//! Quality metrics, PCA / LPCA baselines and the quality report of an SPMM.
//!
//! * [`metrics`]: RMSE, PSNR (peak 1.0 on linear "reflectance times cosine"; the 8-bit view is
//!   the same values times 255, peak 255) and solid-angle weights of captured directions.
//! * [`measure`]: an SPMM against its BTF at the captured directions (every residual level,
//!   plain and solid-angle weighted, per cluster) and at held-out directions against the
//!   procedural generator.
//! * [`pca`]: global PCA and clustered PCA (LPCA) baselines sized to the SPMM's bytes.
//! * [`plot`], [`strip`]: PNG charts and side-by-side image strips.
//! * [`report`]: everything above written to a folder as `report.md`, `report.json` and PNGs.
//! * [`flip`]: the LDR-FLIP image difference (Andersson et al. 2020) for comparing renders.

pub mod flip;
pub mod measure;
pub mod metrics;
pub mod pca;
pub mod plot;
pub mod report;
pub mod strip;

use serde::Serialize;
use velvet_btf::interp::{Outside, Projection};

pub use measure::{CapturedErrors, ClusterError, HeldOutErrors, LevelError, residual_levels};
pub use metrics::{PEAK_8BIT, PEAK_LINEAR, psnr_from_mse};
pub use pca::{Baseline, BaselineOptions};
pub use report::report;

/// Settings of [`report`].
#[derive(Clone, Debug, PartialEq)]
pub struct ReportOptions {
    /// (view, light) index pairs to draw image strips for; empty picks up to three (see
    /// [`report::default_pairs`]).
    pub pairs: Vec<(usize, usize)>,
    /// Held-out (texel, wi, wo) samples for generated BTFs (0 skips the held-out test).
    pub held_out: usize,
    /// Seed of the held-out directions and of the baselines' random choices.
    pub seed: u64,
    /// Fit and report the PCA and LPCA baselines at the SPMM's file size.
    pub baselines: bool,
    /// Measure every `texel_step`-th texel (1 = all) for the captured-direction metrics and
    /// the baselines (which are fitted to those texels; their byte sizes stay those of the
    /// whole BTF).
    pub texel_step: usize,
    /// Clusters of the LPCA baseline; None uses the SPMM's cluster count.
    pub lpca_clusters: Option<usize>,
    /// Exposure of the image strips (linear scale before sRGB); None picks one per pair.
    pub exposure: Option<f32>,
    /// Also compute the solid-angle-weighted metrics.
    pub solid_angle: bool,
    /// Direction interpolation used for held-out directions (as the renderer's).
    pub projection: Projection,
    pub outside: Outside,
    /// Settings of the baselines' PCA and k-means (its seed is replaced by `seed`).
    pub baseline: BaselineOptions,
}

impl Default for ReportOptions {
    /// Default strips, 4096 held-out samples, seed 1, baselines on, every texel, the SPMM's
    /// cluster count for LPCA, automatic exposure, solid-angle weights on, the default
    /// interpolation.
    fn default() -> Self {
        ReportOptions {
            pairs: Vec::new(),
            held_out: 4096,
            seed: 1,
            baselines: true,
            texel_step: 1,
            lpca_clusters: None,
            exposure: None,
            solid_angle: true,
            projection: Projection::default(),
            outside: Outside::default(),
            baseline: BaselineOptions::default(),
        }
    }
}

/// Compression figures. Raw sizes count `texels x views x lights x 3` values.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Compression {
    /// Bytes of the `.spmm` file.
    pub file_bytes: u64,
    /// Bytes of the model in the file, metadata excluded.
    pub payload_bytes: u64,
    /// The raw BTF at one byte per value (the 8-bit Bonn captures).
    pub raw8_bytes: u64,
    /// The raw BTF in f16.
    pub f16_bytes: u64,
    /// `raw8_bytes / file_bytes`.
    pub ratio_raw8: f64,
    /// `f16_bytes / file_bytes`.
    pub ratio_f16: f64,
    /// `raw8_bytes / payload_bytes`.
    pub payload_ratio_raw8: f64,
}

/// A baseline's headline figures at its equal-bytes size.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct BaselineSummary {
    pub clusters: usize,
    /// Components (per cluster for LPCA).
    pub components: usize,
    /// Bytes (f32 scalars).
    pub bytes: u64,
    pub rmse: f64,
    pub psnr_db: f64,
}

/// Held-out headline figures.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct HeldOutSummary {
    pub samples: usize,
    /// SPMM with all components (residual interpolated with 9 taps).
    pub spmm_psnr_db: f64,
    pub spmm_rmse: f64,
    /// SPMM analytic part alone.
    pub spmm_analytic_psnr_db: f64,
    /// 9-tap interpolation of the raw table.
    pub table_psnr_db: f64,
    pub table_rmse: f64,
    /// 9-tap interpolation of the SPMM's values at the captured pairs (lobes included).
    pub reconstruction_psnr_db: f64,
}

/// The headline numbers of a report, for the command line and benchmarks. PSNRs are in dB
/// against peak 1.0 on linear values (infinite, serialised as null, for an exact match).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ReportSummary {
    /// Material name (from the BTF's metadata).
    pub material: String,
    /// Texels the captured-direction metrics were measured on.
    pub texels_measured: usize,
    /// Residual components stored (`K`).
    pub components: usize,
    /// Captured directions, analytic part alone.
    pub analytic_rmse: f64,
    pub analytic_psnr_db: f64,
    /// Captured directions: (components, PSNR) for 0, 1, 2, 4, ... and all components.
    pub psnr_by_components: Vec<(usize, f64)>,
    /// Captured directions: (components, RMSE), same counts.
    pub rmse_by_components: Vec<(usize, f64)>,
    /// Solid-angle-weighted PSNR, same counts (empty when not computed).
    pub weighted_psnr_by_components: Vec<(usize, f64)>,
    /// Held-out directions, when the BTF is generated and held-out samples were asked for.
    pub held_out: Option<HeldOutSummary>,
    /// Why there is no held-out result (None when there is one).
    pub held_out_unavailable: Option<String>,
    pub compression: Compression,
    /// Equal-bytes baselines, when computed.
    pub pca: Option<BaselineSummary>,
    pub lpca: Option<BaselineSummary>,
    /// Files written, relative to the output folder.
    pub files: Vec<String>,
    /// Wall-clock time of the report, seconds.
    pub seconds: f64,
}

impl ReportSummary {
    /// PSNR with all stored components at the captured directions.
    pub fn psnr_db(&self) -> f64 {
        self.psnr_by_components.last().map(|p| p.1).unwrap_or(self.analytic_psnr_db)
    }
}
