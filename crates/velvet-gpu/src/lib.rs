//! Velvet's GPU renderer: device setup, the packed material layout (SPMM after Silva & Santos
//! 2012, raw BTF, analytic materials) in a heap split across storage bindings, the WGSL kernels
//! and the progressive ray-traced frame on wgpu compute shaders.
//!
//! The data flow: [`material::resolve_materials`] loads the scene's material files,
//! [`material::pack_materials`] packs them into heap words and [`GpuMaterial`] records,
//! [`Renderer`] uploads them with the scene geometry and renders frames; [`GpuEvaluator`]
//! evaluates one material at given directions (the GPU half of the tests against the CPU
//! specification in `velvet-spmm`).

pub mod basis;
pub mod context;
pub mod error;
pub mod eval;
mod gpu_util;
pub mod heap;
pub mod layout;
pub mod material;
pub mod micro;
pub mod renderer;
pub mod shaders;
#[cfg(test)]
mod test_models;
pub mod tonemap;

pub use basis::GpuBasis;
pub use context::{ContextOptions, GpuContext, NO_ADAPTER_HELP, context_or_skip, list_adapters};
pub use error::{GpuError, Result};
pub use eval::{EvalQuery, GpuEvaluator, GpuHit, GpuTracer};
pub use gpu_util::{Specialization, map_read};
pub use layout::{ALL_COMPONENTS, FrameTile, GpuMaterial, GpuRayCounters};
pub use material::{
    MaterialCache, MaterialData, ResolvedMaterial, pack_materials, resolve_materials,
};
pub use renderer::{AoTaps, FrameTimes, MAX_BATCH, PreparedScene, Renderer, RendererOptions};
pub use tonemap::ToneMap;
pub use wgpu;
