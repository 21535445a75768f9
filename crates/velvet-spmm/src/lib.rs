//! Sparse Parametric Mixture Models (SPMM) of BTFs: the model and its CPU evaluation (the
//! specification the GPU kernels are tested against), fitting a BTF, the `.spmm` format, quality
//! metrics, reports and PCA / LPCA baselines.

pub mod error;
pub mod fit;
pub mod format;
pub mod model;
pub mod quality;
pub mod snorm8;

pub use error::{Result, SpmmError};
