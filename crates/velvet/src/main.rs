//! `velvet`: the command-line program.

mod bench;
mod cmd;
mod display;
mod progress;
mod scenes;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// Velvet: measured BTF materials compressed as Sparse Parametric Mixture Models.
#[derive(Debug, Parser)]
#[command(name = "velvet", version, about, long_about = None, propagate_version = true)]
struct Cli {
    #[command(subcommand)]
    command: Command,
    /// Worker threads (default: all cores).
    #[arg(long, global = true, value_name = "N")]
    threads: Option<usize>,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Render a procedural BTF with the virtual gonioreflectometer into a .vbtf file.
    Generate(cmd::generate::Args),
    /// Import a Bonn BTF (UBO2003 / ATRIUM image sets, UBO2014 .btf) into a .vbtf file.
    Import(cmd::import::Args),
    /// Export images, a contact sheet, or a Bonn-format copy of a BTF.
    Export(cmd::export::Args),
    /// Describe a .vbtf, .spmm or Bonn file: dimensions, samplings, storage, values, size.
    Info(cmd::info::Args),
    /// Print the linear RGB value of a BTF or SPMM at one texel and pair of directions.
    Sample(cmd::sample::Args),
    /// Fit a BTF to a Sparse Parametric Mixture Model (.spmm).
    Fit(cmd::fit::Args),
    /// Write a quality report (metrics, plots, image strips, baselines) of an SPMM.
    Report(cmd::report::Args),
    /// Ray trace a scene file or built-in scene on the GPU into a PNG (and EXR).
    Render(cmd::render::Args),
    /// Build the demo materials (cached) and show them: originals beside their SPMMs.
    Demo(cmd::demo::Args),
    /// Benchmark the GPU renderer: frame time against lights, SPMMs, SPMM coverage, size,
    /// residual components and features, plus roofline micro-benchmarks.
    Bench(cmd::bench::Args),
    /// Open the interactive viewer: progressive ray tracing in a window, with panels for the
    /// camera, lights, rendering, materials, SPMM editing and compare mode.
    View(cmd::view::Args),
}

/// Mesa's Vulkan device-selection layer probes for a Wayland display and prints an error line
/// when the session has none (a headless machine); its documented switch `NODEVICE_SELECT=1`
/// turns the probe off. Only set there, before any thread exists.
#[expect(unsafe_code, reason = "set_var before any other thread is started")]
fn quiet_headless_vulkan() {
    let unset = |k: &str| std::env::var_os(k).is_none_or(|v| v.is_empty());
    if unset("XDG_RUNTIME_DIR") && unset("WAYLAND_DISPLAY") && unset("NODEVICE_SELECT") {
        // SAFETY: called first thing in `main`, while the process is single-threaded.
        unsafe { std::env::set_var("NODEVICE_SELECT", "1") };
    }
}

fn main() -> ExitCode {
    quiet_headless_vulkan();
    let cli = Cli::parse();
    if let Some(n) = cli.threads
        && let Err(e) = rayon::ThreadPoolBuilder::new().num_threads(n.max(1)).build_global()
    {
        eprintln!("error: cannot start {n} worker threads: {e}");
        return ExitCode::FAILURE;
    }
    let result = match cli.command {
        Command::Generate(a) => cmd::generate::run(a),
        Command::Import(a) => cmd::import::run(a),
        Command::Export(a) => cmd::export::run(a),
        Command::Info(a) => cmd::info::run(a),
        Command::Sample(a) => cmd::sample::run(a),
        Command::Fit(a) => cmd::fit::run(a),
        Command::Report(a) => cmd::report::run(a),
        Command::Render(a) => cmd::render::run(a),
        Command::Demo(a) => cmd::demo::run(a),
        Command::Bench(a) => cmd::bench::run(a),
        Command::View(a) => cmd::view::run(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            for cause in e.chain().skip(1) {
                eprintln!("  caused by: {cause}");
            }
            ExitCode::FAILURE
        }
    }
}
