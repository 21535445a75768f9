//! `velvet sample`: one value of a BTF or SPMM.

use std::path::PathBuf;

use anyhow::{Result, bail};
use glam::Vec3;
use velvet_brdf::dir_from_theta_phi;
use velvet_btf::interp::{BtfInterpolator, Outside, Projection};

use crate::display::parse_pair;

#[derive(Debug, clap::Args)]
#[command(group = clap::ArgGroup::new("dirs").required(true).multiple(true).args(["light", "view", "wi", "wo"]))]
pub struct Args {
    /// A .vbtf, .spmm, or Bonn file / archive / folder.
    pub file: PathBuf,
    /// Texel column and row, `X,Y`.
    #[arg(long, value_name = "X,Y")]
    pub texel: String,
    /// Captured light direction index (the file's own order). Use with --view.
    #[arg(long, value_name = "I", requires = "view", conflicts_with_all = ["wi", "wo"])]
    pub light: Option<usize>,
    /// Captured view direction index (the file's own order). Use with --light.
    #[arg(long, value_name = "J", requires = "light")]
    pub view: Option<usize>,
    /// Free light direction, polar and azimuth angles in degrees (interpolated). Use with --wo.
    #[arg(long, value_name = "THETA,PHI", requires = "wo")]
    pub wi: Option<String>,
    /// Free view direction, polar and azimuth angles in degrees (interpolated). Use with --wi.
    #[arg(long, value_name = "THETA,PHI", requires = "wi")]
    pub wo: Option<String>,
    /// SPMM only: residual components to use (default all; `none` for the analytic part alone).
    #[arg(long, value_name = "K|none")]
    pub components: Option<String>,
    /// Print a JSON object with the query and the value instead of the three numbers.
    #[arg(long)]
    pub json: bool,
}

enum Query {
    Captured { view: usize, light: usize },
    Free { wi: Vec3, wo: Vec3 },
}

fn direction(s: &str, what: &str) -> Result<Vec3> {
    let (t, p): (f32, f32) = parse_pair(s, what)?;
    if !(0.0..=90.0).contains(&t) {
        bail!("{what}: theta {t} degrees is outside [0, 90]");
    }
    Ok(dir_from_theta_phi(t.to_radians(), p.to_radians()))
}

pub fn run(a: Args) -> Result<()> {
    let (x, y): (u32, u32) = parse_pair(&a.texel, "--texel")?;
    let query = match (a.light, a.view, &a.wi, &a.wo) {
        (Some(light), Some(view), None, None) => Query::Captured { view, light },
        (None, None, Some(wi), Some(wo)) => {
            Query::Free { wi: direction(wi, "--wi")?, wo: direction(wo, "--wo")? }
        }
        _ => bail!("give either --light I --view J, or --wi THETA,PHI --wo THETA,PHI"),
    };
    let residual = match a.components.as_deref() {
        None => Some(usize::MAX),
        Some("none") => None,
        Some(k) => {
            Some(k.parse().map_err(|_| anyhow::anyhow!("--components: `{k}` is not a count"))?)
        }
    };
    let check = |w: u32, h: u32, nv: usize, nl: usize| -> Result<usize> {
        if x >= w || y >= h {
            bail!("--texel {x},{y} is outside the {w} x {h} texel grid");
        }
        if let Query::Captured { view, light } = query {
            if view >= nv {
                bail!(
                    "--view {view} is out of range: the file has {nv} view directions (0..{})",
                    nv - 1
                );
            }
            if light >= nl {
                bail!(
                    "--light {light} is out of range: the file has {nl} light directions (0..{})",
                    nl - 1
                );
            }
        }
        Ok(y as usize * w as usize + x as usize)
    };
    let kind = super::file_kind(&a.file);
    let value = if kind == super::FileKind::Spmm {
        let spmm = velvet_spmm::format::read(&a.file)?;
        let t = check(spmm.width(), spmm.height(), spmm.views().len(), spmm.lights().len())?;
        match query {
            Query::Captured { view, light } => spmm.eval_captured(t, view, light, residual),
            Query::Free { wi, wo } => {
                let interp = BtfInterpolator::new(
                    spmm.views(),
                    spmm.lights(),
                    Projection::default(),
                    Outside::default(),
                )?;
                spmm.eval(&interp, t, wi, wo, residual)
            }
        }
    } else {
        let btf = super::load_btf_as(&a.file, kind)?;
        let t = check(btf.width(), btf.height(), btf.n_views(), btf.n_lights())?;
        match query {
            Query::Captured { view, light } => btf.get(t, view, light),
            Query::Free { wi, wo } => {
                let interp =
                    BtfInterpolator::for_btf(&btf, Projection::default(), Outside::default())?;
                btf.interpolate(&interp, t, wi, wo)
            }
        }
    };
    if a.json {
        let mut j = serde_json::json!({ "file": a.file, "texel": [x, y], "rgb": value });
        match query {
            Query::Captured { view, light } => {
                j["view"] = view.into();
                j["light"] = light.into();
            }
            Query::Free { wi, wo } => {
                j["wi"] = serde_json::json!(wi.to_array());
                j["wo"] = serde_json::json!(wo.to_array());
            }
        }
        println!("{j}");
    } else {
        println!("{} {} {}", value[0], value[1], value[2]);
    }
    Ok(())
}
