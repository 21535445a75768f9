//! What the end-to-end tests of the `velvet` program share.

use std::path::Path;
use std::process::{Command, Output};

/// Runs `velvet ARGS` in `dir`, with its demo-material cache in `dir/cache`.
pub fn velvet(args: &[&str], dir: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_velvet"))
        .args(args)
        .current_dir(dir)
        .env("VELVET_CACHE", dir.join("cache"))
        .output()
        .expect("run velvet")
}
