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

use anyhow::{Context, Result};
use velvet_btf::Btf;

/// Read a BTF from any format Velvet reads: `.vbtf`, or a Bonn file / archive / folder.
pub fn load_btf(path: &Path) -> Result<Btf> {
    if is_vbtf(path) {
        return velvet_btf::vbtf::read(path).map_err(Into::into);
    }
    let opts = velvet_btf::bonn::ImportOptions::default();
    velvet_btf::bonn::open(path, &opts).with_context(|| format!("cannot read {}", path.display()))
}

/// Whether `path` starts with the `.vbtf` magic.
pub fn is_vbtf(path: &Path) -> bool {
    starts_with(path, &velvet_btf::vbtf::MAGIC)
}

/// Whether `path` starts with the `.spmm` magic.
pub fn is_spmm(path: &Path) -> bool {
    starts_with(path, velvet_spmm::format::MAGIC)
}

fn starts_with(path: &Path, magic: &[u8]) -> bool {
    use std::io::Read;
    let mut buf = vec![0u8; magic.len()];
    std::fs::File::open(path).and_then(|mut f| f.read_exact(&mut buf)).is_ok() && buf == magic
}
