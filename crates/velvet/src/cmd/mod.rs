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

/// Which reader a file goes to, by its content: the `.vbtf` and `.spmm` magics, else the
/// Bonn formats (a `.btf` file, a zip archive or a folder). Only a file named `.vbtf` or `.spmm`
/// that no reader recognises goes by its name, so that a damaged or truncated one is reported
/// against its own format rather than as an unknown Bonn file.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FileKind {
    Vbtf,
    Spmm,
    Bonn,
}

/// The [`FileKind`] of `path`: its first 8 bytes read once, and the Bonn formats' detection
/// only for a file named `.vbtf` or `.spmm` without its format's magic.
pub fn file_kind(path: &Path) -> FileKind {
    use std::io::Read;
    let mut magic = [0u8; 8];
    if std::fs::File::open(path).and_then(|mut f| f.read_exact(&mut magic)).is_ok() {
        if magic == velvet_btf::vbtf::MAGIC {
            return FileKind::Vbtf;
        }
        if &magic == velvet_spmm::format::MAGIC {
            return FileKind::Spmm;
        }
    }
    let ext = path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase);
    let named = match ext.as_deref() {
        Some("vbtf") => FileKind::Vbtf,
        Some("spmm") => FileKind::Spmm,
        _ => return FileKind::Bonn,
    };
    if velvet_btf::bonn::detect(path).is_ok() { FileKind::Bonn } else { named }
}

/// Read a BTF from any format Velvet reads: `.vbtf`, or a Bonn file / archive / folder.
pub fn load_btf(path: &Path) -> Result<Btf> {
    load_btf_as(path, file_kind(path))
}

/// [`load_btf`] for a file whose [`file_kind`] the caller has already found.
pub fn load_btf_as(path: &Path, kind: FileKind) -> Result<Btf> {
    match kind {
        FileKind::Vbtf => velvet_btf::vbtf::read(path).map_err(Into::into),
        FileKind::Spmm => bail!(
            "{}: an .spmm file (an SPMM model), not a BTF: give a BTF here (.vbtf, or a Bonn \
             .btf file, zip archive or folder of images)",
            path.display()
        ),
        FileKind::Bonn => {
            let opts = velvet_btf::bonn::ImportOptions::default();
            velvet_btf::bonn::open(path, &opts)
                .with_context(|| format!("cannot read {}", path.display()))
        }
    }
}
