//! What the examples share: reading a BTF and the SPMM fitted to it.

use std::path::Path;

use velvet_btf::Btf;
use velvet_spmm::model::Spmm;

pub type Error = Box<dyn std::error::Error>;

/// The BTF at `btf_path` and the SPMM at `spmm_path`, which must have been fitted to it (the
/// same texels and directions).
pub fn read_pair(btf_path: &str, spmm_path: &str) -> Result<(Btf, Spmm), Error> {
    let btf =
        velvet_btf::vbtf::read(Path::new(btf_path)).map_err(|e| format!("{btf_path}: {e}"))?;
    let m = velvet_spmm::format::read(spmm_path).map_err(|e| format!("{spmm_path}: {e}"))?;
    if btf.values_per_texel() != m.values_per_texel() || btf.texel_count() != m.texel_count() {
        return Err(format!("{spmm_path} was not fitted to {btf_path}: other sizes").into());
    }
    Ok((btf, m))
}
