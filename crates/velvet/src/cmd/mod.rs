//! One module per subcommand: its arguments and its `run`.

pub mod bench;
pub mod demo;
pub mod export;
pub mod fit;
pub mod generate;
pub mod import;
pub mod info;
pub mod render;
pub mod report;
pub mod sample;
pub mod view;

use std::path::Path;

use anyhow::{Context, Result, bail};
use velvet_btf::Btf;

/// Which reader a file goes to: by its magic, else by its extension, so that a damaged or
/// truncated `.vbtf` or `.spmm` is reported against its own format rather than as an unknown
/// Bonn file; anything else goes to the Bonn reader (a `.btf` file, a zip archive or a folder).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FileKind {
    Vbtf,
    Spmm,
    Bonn,
}

pub fn file_kind(path: &Path) -> FileKind {
    if is_vbtf(path) {
        return FileKind::Vbtf;
    }
    if is_spmm(path) {
        return FileKind::Spmm;
    }
    let ext = path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
    match ext.as_deref() {
        Some("vbtf") => FileKind::Vbtf,
        Some("spmm") => FileKind::Spmm,
        _ => FileKind::Bonn,
    }
}

/// Read a BTF from any format Velvet reads: `.vbtf`, or a Bonn file / archive / folder.
pub fn load_btf(path: &Path) -> Result<Btf> {
    if is_spmm(path) {
        bail!(
            "{}: an SPMM model, not a BTF: give a BTF here (.vbtf, or a Bonn .btf file, zip \
             archive or folder of images)",
            path.display()
        );
    }
    if file_kind(path) == FileKind::Vbtf {
        return velvet_btf::vbtf::read(path).map_err(Into::into);
    }
    let opts = velvet_btf::bonn::ImportOptions::default();
    velvet_btf::bonn::open(path, &opts).with_context(|| format!("cannot read {}", path.display()))
}

/// Whether `path` starts with the `.vbtf` magic.
fn is_vbtf(path: &Path) -> bool {
    starts_with(path, &velvet_btf::vbtf::MAGIC)
}

/// Whether `path` starts with the `.spmm` magic.
fn is_spmm(path: &Path) -> bool {
    starts_with(path, velvet_spmm::format::MAGIC)
}

fn starts_with(path: &Path, magic: &[u8]) -> bool {
    use std::io::Read;
    let mut buf = vec![0u8; magic.len()];
    std::fs::File::open(path).and_then(|mut f| f.read_exact(&mut buf)).is_ok() && buf == magic
}
