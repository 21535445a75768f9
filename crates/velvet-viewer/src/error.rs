//! The viewer's error type.

use std::path::PathBuf;

/// What can go wrong in the viewer.
#[derive(Debug, thiserror::Error)]
pub enum ViewerError {
    /// Device, renderer or material upload failure.
    #[error(transparent)]
    Gpu(#[from] velvet_gpu::GpuError),
    /// A scene, mesh or camera is invalid.
    #[error(transparent)]
    Scene(#[from] velvet_scene::SceneError),
    /// An SPMM file could not be read or written, or an edit made the model invalid.
    #[error(transparent)]
    Spmm(#[from] velvet_spmm::SpmmError),
    /// The window system (event loop, window, surface) failed.
    #[error("window system: {0}")]
    Window(String),
    /// A file could not be read or written.
    #[error("{}: {message}", path.display())]
    File {
        /// The file.
        path: PathBuf,
        /// What is wrong with it.
        message: String,
    },
    /// A scene could not be loaded.
    #[error("cannot open {spec}: {message}")]
    Load {
        /// The scene's name or file.
        spec: String,
        /// Why.
        message: String,
    },
    /// Saving would replace an existing file the user has not agreed to overwrite.
    #[error("{} exists; confirm to overwrite it", .0.display())]
    WouldOverwrite(PathBuf),
    /// Anything else, described.
    #[error("{0}")]
    Invalid(String),
}

impl ViewerError {
    /// A [`ViewerError::File`] error.
    pub fn file(path: impl Into<PathBuf>, message: impl std::fmt::Display) -> ViewerError {
        ViewerError::File { path: path.into(), message: message.to_string() }
    }
}

/// The viewer's result type.
pub type Result<T, E = ViewerError> = std::result::Result<T, E>;
