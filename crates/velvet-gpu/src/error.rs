//! The GPU crate's error type.

use std::path::PathBuf;

/// What can go wrong setting up or running the renderer.
#[derive(Debug, thiserror::Error)]
pub enum GpuError {
    /// No usable adapter (GPU or software rasteriser) was found.
    #[error("{0}")]
    NoAdapter(String),
    /// The device failed or refused a request.
    #[error("GPU device error: {0}")]
    Device(String),
    /// Data does not fit the device or the layout's limits.
    #[error("{0}")]
    TooLarge(String),
    /// A material file could not be loaded or is unusable.
    #[error("material `{name}` ({}): {message}", file.display())]
    Material { name: String, file: PathBuf, message: String },
    /// The scene is invalid.
    #[error(transparent)]
    Scene(#[from] velvet_scene::SceneError),
    /// Anything else that is wrong with the caller's input.
    #[error("{0}")]
    Invalid(String),
}

/// `Result` with [`GpuError`].
pub type Result<T, E = GpuError> = std::result::Result<T, E>;
