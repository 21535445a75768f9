//! Velvet's interactive viewer: the progressive ray-traced image of [`velvet_gpu::Renderer`] in
//! a winit window with an egui interface (camera, lights, rendering settings, material slots,
//! SPMM editing, compare mode, statistics, screenshots).
//!
//! The viewer owns the window and the input; the renderer owns the frame. The program resolves
//! scenes (built-in scenes with their demo materials, scene files) and hands them over as
//! [`LoadedScene`]s; [`run`] opens the window.
//!
//! Pure parts are tested without a window: [`camera`] (orbit, pan, zoom, fly, framing),
//! [`edit`] (SPMM edits, saving), [`settings`] (what is remembered between runs), [`redraw`]
//! (when a redraw runs the interface's pass, how many frames it adds).

pub mod camera;
pub mod edit;
pub mod error;
pub mod headless;
pub mod redraw;
pub mod settings;

mod app;
mod fonts;
mod fsutil;
mod stats;
mod ui;
mod workspace;

pub use app::{ViewerOptions, run};
pub use error::{Result, ViewerError};
pub use fsutil::write_png;
pub use ui::HELP;
pub use workspace::{Compare, CompareMode, LoadError, LoadedScene, SceneLoader};
