//! Interactive SPMM edits: per lobe family, scale or tint the weights, scale the roughness or
//! exponent parameters and the tilt of the lobe normals; switch the residual off.
//!
//! An edit is a set of factors applied to the unedited source model ([`SpmmEdit::apply`]), so
//! moving a slider back and forth never accumulates rounding error, and resetting is exact. The
//! edited model has the source's layout (same texels, lobe counts and dictionary sizes), which is
//! what `Renderer::update_spmm` needs to upload only the weights and the dictionary.

use std::path::{Path, PathBuf};

use velvet_brdf::{Frame, LobeModel, theta_phi_from_dir};
use velvet_spmm::model::Spmm;

use crate::error::{Result, ViewerError};

/// Largest polar angle of an edited lobe normal, radians (just above the horizon).
pub const MAX_TILT_RAD: f32 = 89.0 * std::f32::consts::PI / 180.0;

/// The parameters of `model` that the shape factor scales: its roughness (Oren-Nayar sigma,
/// Ward alphas, Cook-Torrance m) or its exponents (Blinn-Phong n, Lafortune n,
/// Ashikhmin-Shirley nu and nv); none for Lambertian.
pub fn shape_params(model: LobeModel) -> &'static [usize] {
    match model {
        LobeModel::Lambertian => &[],
        LobeModel::OrenNayar | LobeModel::BlinnPhong | LobeModel::CookTorrance => &[0],
        LobeModel::Ward | LobeModel::AshikhminShirley => &[0, 1],
        LobeModel::Lafortune => &[2],
    }
}

/// Whether the shape factor of `model` scales exponents (sharper lobes when > 1) rather than
/// roughness (broader lobes when > 1).
pub fn shape_is_exponent(model: LobeModel) -> bool {
    matches!(model, LobeModel::BlinnPhong | LobeModel::Lafortune | LobeModel::AshikhminShirley)
}

/// The edit of one lobe family.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FamilyEdit {
    /// Weight factor (>= 0), all channels.
    pub weight: f32,
    /// Per-channel weight factor (linear RGB, >= 0).
    pub tint: [f32; 3],
    /// Factor on the roughness or exponent parameters ([`shape_params`]), > 0; results are
    /// clamped to the parameter's valid range.
    pub shape: f32,
    /// Factor on the polar angle of each lobe normal (>= 0); results stop at [`MAX_TILT_RAD`].
    pub tilt: f32,
}

impl Default for FamilyEdit {
    fn default() -> Self {
        FamilyEdit { weight: 1.0, tint: [1.0; 3], shape: 1.0, tilt: 1.0 }
    }
}

impl FamilyEdit {
    /// The per-channel weight factor.
    pub fn weight_scale(&self) -> [f32; 3] {
        self.tint.map(|t| t * self.weight)
    }
}

/// An edit of a whole model: one [`FamilyEdit`] per lobe family, and the residual switch.
#[derive(Clone, Debug, PartialEq)]
pub struct SpmmEdit {
    /// Indexed by [`LobeModel::id`].
    pub families: [FamilyEdit; 7],
    /// Whether the residual (mean and components) is evaluated.
    pub residual: bool,
}

impl Default for SpmmEdit {
    fn default() -> Self {
        SpmmEdit { families: [FamilyEdit::default(); 7], residual: true }
    }
}

impl SpmmEdit {
    /// The edit of `model`'s family.
    pub fn family(&self, model: LobeModel) -> &FamilyEdit {
        &self.families[model.id() as usize]
    }

    /// The edit of `model`'s family, mutably.
    pub fn family_mut(&mut self, model: LobeModel) -> &mut FamilyEdit {
        &mut self.families[model.id() as usize]
    }

    /// Whether the lobe edits leave the model unchanged (the residual switch aside).
    pub fn is_identity(&self) -> bool {
        self.families.iter().all(|f| *f == FamilyEdit::default())
    }

    /// Checks that every factor is finite and in range.
    ///
    /// # Errors
    /// [`ViewerError::Invalid`] naming the family and the factor.
    pub fn validate(&self) -> Result<()> {
        for (model, f) in LobeModel::ALL.iter().zip(&self.families) {
            let ok = |x: f32| x.is_finite() && x >= 0.0;
            if !(ok(f.weight) && f.tint.iter().all(|&t| ok(t))) {
                return Err(ViewerError::Invalid(format!(
                    "{model}: weight and tint factors must be finite and >= 0"
                )));
            }
            if !(f.shape.is_finite() && f.shape > 0.0) {
                return Err(ViewerError::Invalid(format!("{model}: shape factor must be > 0")));
            }
            if !ok(f.tilt) {
                return Err(ViewerError::Invalid(format!("{model}: tilt factor must be >= 0")));
            }
        }
        Ok(())
    }

    /// The edited copy of `source` (which is not changed).
    ///
    /// # Errors
    /// When a factor is out of range or the edited model fails validation.
    pub fn apply(&self, source: &Spmm) -> Result<Spmm> {
        self.validate()?;
        let mut out = source.clone();
        for model in LobeModel::ALL {
            let s = self.family(model).weight_scale();
            if s != [1.0; 3] {
                out.scale_model_weights(model, s);
            }
        }
        if self.is_identity() {
            return Ok(out);
        }
        for lobe in out.dictionary_mut() {
            let f = self.family(lobe.model);
            if f.shape != 1.0 {
                for &i in shape_params(lobe.model) {
                    let (lo, hi) = lobe.model.param_range(i);
                    lobe.params[i] = (lobe.params[i] * f.shape).clamp(lo, hi);
                }
            }
            if f.tilt != 1.0 {
                let (theta, phi) = theta_phi_from_dir(lobe.frame.z);
                lobe.frame = Frame::from_tilt((theta * f.tilt).min(MAX_TILT_RAD), phi);
            }
        }
        out.validate()?;
        Ok(out)
    }

    /// The lobe families `model` uses, in id order.
    pub fn families_in(model: &Spmm) -> Vec<LobeModel> {
        let mut used = [false; 7];
        for l in model.dictionary() {
            used[l.model.id() as usize] = true;
        }
        LobeModel::ALL.into_iter().filter(|m| used[m.id() as usize]).collect()
    }
}

/// The default file name for an edited copy of `source`: `NAME-edited.spmm` beside it
/// (`NAME-edited-2.spmm`, ... when that exists).
pub fn edited_path(source: &Path) -> PathBuf {
    let stem = source.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    let dir = source.parent().unwrap_or(Path::new(""));
    let mut n = 1;
    loop {
        let name =
            if n == 1 { format!("{stem}-edited.spmm") } else { format!("{stem}-edited-{n}.spmm") };
        let p = dir.join(name);
        if !p.exists() {
            return p;
        }
        n += 1;
    }
}

/// Saves an edited model as `.spmm` at `path` (atomically). An existing file, and in particular
/// the model's own source file, is only replaced with `overwrite` set (the user confirmed).
///
/// # Errors
/// [`ViewerError::WouldOverwrite`] when `path` exists and `overwrite` is false; write errors
/// naming the file.
pub fn save_edited(path: &Path, model: &Spmm, overwrite: bool) -> Result<()> {
    if path.exists() && !overwrite {
        return Err(ViewerError::WouldOverwrite(path.to_path_buf()));
    }
    velvet_spmm::format::write(path, model)?;
    Ok(())
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use glam::Vec3;
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64Mcg;
    use velvet_brdf::Lobe;
    use velvet_btf::Sampling;
    use velvet_spmm::model::{BasisPrecision, SpmmCluster, SpmmParts, TexelPrecision};

    /// A small model with every lobe family in each cluster, tilted lobes and a residual.
    pub(crate) fn test_spmm(seed: u64) -> Spmm {
        let mut rng = Pcg64Mcg::seed_from_u64(seed);
        let sampling = |n: usize, off: f32| {
            let a: Vec<[f32; 2]> =
                (0..n).map(|i| [(i as f32 * 9.0).to_radians(), off + i as f32 * 2.1]).collect();
            Sampling::from_angles(&a).unwrap()
        };
        let (views, lights) = (sampling(5, 0.2), sampling(6, 1.0));
        let vpt = views.len() * lights.len() * 3;
        let k = 2;
        let clusters: Vec<SpmmCluster> = (0..2)
            .map(|_| SpmmCluster {
                lobes: LobeModel::ALL
                    .iter()
                    .map(|&m| {
                        let mut p = m.default_params();
                        for (i, v) in p.iter_mut().enumerate().take(m.param_count()) {
                            let (lo, hi) = m.param_range(i);
                            *v = (*v * rng.random_range(0.5..1.5)).clamp(lo, hi);
                        }
                        Lobe::with_tilt(
                            m,
                            p,
                            rng.random_range(0.0..0.5),
                            rng.random_range(0.0..std::f32::consts::TAU),
                        )
                    })
                    .collect(),
                mean: (0..vpt).map(|_| rng.random_range(-0.01..0.01)).collect(),
                components: (0..k * vpt).map(|_| rng.random_range(-0.05..0.05)).collect(),
            })
            .collect();
        let (w, h) = (3u32, 2u32);
        let texels = (w * h) as usize;
        let mut lobe_counts = Vec::new();
        let mut lobe_indices = Vec::new();
        let mut lobe_weights = Vec::new();
        for _ in 0..texels {
            let n = rng.random_range(2..=5u8);
            lobe_counts.push(n);
            for j in 0..n {
                lobe_indices.push(((j as usize * 3 + rng.random_range(0..3)) % 7) as u16);
                lobe_weights.push([0.0; 3].map(|_: f32| rng.random_range(0.0..0.5)));
            }
        }
        Spmm::from_parts(SpmmParts {
            width: w,
            height: h,
            views,
            lights,
            components: k,
            basis_precision: BasisPrecision::F32,
            texel_precision: TexelPrecision::F32,
            residual_layout: Default::default(),
            clusters,
            cluster_ids: (0..texels).map(|t| (t % 2) as u8).collect(),
            lobe_counts,
            lobe_indices,
            lobe_weights,
            coefficients: (0..texels * k).map(|_| rng.random_range(-1.0..1.0)).collect(),
            meta: Default::default(),
        })
        .unwrap()
    }

    /// Every captured value of every texel, residual included.
    fn captured(m: &Spmm) -> Vec<[f32; 3]> {
        let mut out = Vec::new();
        for t in 0..m.texel_count() {
            for v in 0..m.views().len() {
                for l in 0..m.lights().len() {
                    out.push(m.eval_captured(t, v, l, Some(usize::MAX)));
                }
            }
        }
        out
    }

    /// Reference analytic value of texel `t`: the lobes evaluated one by one with the edit's
    /// weight factor and parameters applied here, independently of [`SpmmEdit::apply`].
    fn reference(src: &Spmm, edit: &SpmmEdit, t: usize, wi: Vec3, wo: Vec3) -> [f32; 3] {
        let mut out = [0.0f32; 3];
        for (lobe, w) in src.lobes_of(t) {
            let f = edit.family(lobe.model);
            let mut l = lobe;
            for &i in shape_params(l.model) {
                let (lo, hi) = l.model.param_range(i);
                l.params[i] = (l.params[i] * f.shape).clamp(lo, hi);
            }
            let theta = lobe.frame.z.z.clamp(-1.0, 1.0).acos();
            let phi = lobe.frame.z.y.atan2(lobe.frame.z.x);
            if f.tilt != 1.0 {
                l.frame = Frame::from_tilt((theta * f.tilt).min(MAX_TILT_RAD), phi);
            }
            let p = l.eval(wi, wo);
            let s = f.weight_scale();
            for ch in 0..3 {
                out[ch] += w[ch] * s[ch] * p;
            }
        }
        out
    }

    #[test]
    fn edits_match_an_independent_evaluation() {
        let src = test_spmm(1);
        let mut edit = SpmmEdit::default();
        *edit.family_mut(LobeModel::BlinnPhong) =
            FamilyEdit { weight: 2.0, tint: [1.0, 0.5, 0.25], shape: 3.0, tilt: 1.0 };
        edit.family_mut(LobeModel::Ward).shape = 0.5;
        edit.family_mut(LobeModel::Lambertian).weight = 0.0;
        edit.family_mut(LobeModel::CookTorrance).tilt = 1.8;
        edit.family_mut(LobeModel::Lafortune).shape = 100.0; // clamps at n = 1000
        let out = edit.apply(&src).unwrap();
        let dirs = [Vec3::new(0.3, 0.1, 0.95), Vec3::new(-0.5, 0.4, 0.77), Vec3::Z];
        let mut checked = 0;
        for t in 0..src.texel_count() {
            for &wi in &dirs {
                for &wo in &dirs {
                    let (wi, wo) = (wi.normalize(), wo.normalize());
                    let mut got = [0.0f32; 3];
                    for (lobe, w) in out.lobes_of(t) {
                        let p = lobe.eval(wi, wo);
                        for ch in 0..3 {
                            got[ch] += w[ch] * p;
                        }
                    }
                    let want = reference(&src, &edit, t, wi, wo);
                    for ch in 0..3 {
                        let tol = 1e-4 * want[ch].abs().max(1.0);
                        assert!((got[ch] - want[ch]).abs() <= tol, "{got:?} vs {want:?}");
                    }
                    checked += 1;
                }
            }
        }
        assert_eq!(checked, src.texel_count() * 9);
        // Tilt: each edited normal has its polar angle scaled and its azimuth kept.
        for (a, b) in src.dictionary().iter().zip(out.dictionary()) {
            let (ta, pa) = theta_phi_from_dir(a.frame.z);
            let (tb, pb) = theta_phi_from_dir(b.frame.z);
            if a.model == LobeModel::CookTorrance {
                assert!((tb - (ta * 1.8).min(MAX_TILT_RAD)).abs() < 1e-4, "{ta} -> {tb}");
                if ta > 1e-3 {
                    let d = (pa - pb).rem_euclid(std::f32::consts::TAU);
                    assert!(d.min(std::f32::consts::TAU - d) < 1e-3);
                }
            } else {
                assert_eq!(a.frame, b.frame);
            }
            if a.model == LobeModel::Lafortune {
                assert_eq!(b.params[2], 1000.0);
            }
        }
        // The residual is untouched.
        assert_eq!(src.residual_basis(), out.residual_basis());
        assert_eq!(src.all_coefficients(), out.all_coefficients());
    }

    #[test]
    fn identity_and_reset_give_the_source_back_exactly() {
        let src = test_spmm(2);
        let id = SpmmEdit::default().apply(&src).unwrap();
        assert_eq!(captured(&id), captured(&src));
        // Editing back and forth is computed from the source, so it lands on the source again.
        let mut e = SpmmEdit::default();
        e.family_mut(LobeModel::OrenNayar).shape = 1.7;
        e.family_mut(LobeModel::AshikhminShirley).tilt = 0.3;
        let edited = e.apply(&src).unwrap();
        assert_ne!(captured(&edited), captured(&src));
        let back = SpmmEdit::default().apply(&src).unwrap();
        assert_eq!(captured(&back), captured(&src));
        assert_eq!(
            SpmmEdit::families_in(&src),
            LobeModel::ALL.to_vec(),
            "the test model uses every family"
        );
    }

    #[test]
    fn bad_factors_are_rejected() {
        let src = test_spmm(3);
        for f in [
            FamilyEdit { weight: -1.0, ..Default::default() },
            FamilyEdit { tint: [1.0, f32::NAN, 1.0], ..Default::default() },
            FamilyEdit { shape: 0.0, ..Default::default() },
            FamilyEdit { tilt: f32::INFINITY, ..Default::default() },
        ] {
            let mut e = SpmmEdit::default();
            *e.family_mut(LobeModel::Ward) = f;
            let err = e.apply(&src).unwrap_err().to_string();
            assert!(err.contains("ward"), "{err}");
        }
    }

    #[test]
    fn saved_edit_reloads_equal_and_never_touches_the_source() {
        let dir = tempfile::tempdir().unwrap();
        let src_path = dir.path().join("wool.spmm");
        velvet_spmm::format::write(&src_path, &test_spmm(4)).unwrap();
        let src_bytes = std::fs::read(&src_path).unwrap();
        let src = velvet_spmm::format::read(&src_path).unwrap();

        let mut e = SpmmEdit::default();
        *e.family_mut(LobeModel::BlinnPhong) =
            FamilyEdit { weight: 1.5, tint: [0.9, 1.0, 1.2], shape: 0.7, tilt: 1.4 };
        e.family_mut(LobeModel::Ward).tilt = 0.0;
        let edited = e.apply(&src).unwrap();
        assert_eq!(std::fs::read(&src_path).unwrap(), src_bytes, "applying edits is in memory");

        let out = edited_path(&src_path);
        assert_eq!(out, dir.path().join("wool-edited.spmm"));
        save_edited(&out, &edited, false).unwrap();
        let reloaded = velvet_spmm::format::read(&out).unwrap();
        assert_eq!(captured(&reloaded), captured(&edited));
        assert_eq!(reloaded.dictionary(), edited.dictionary());
        assert_eq!(reloaded.lobe_weights(), edited.lobe_weights());
        assert_eq!(edited_path(&src_path), dir.path().join("wool-edited-2.spmm"));

        // The source, or any existing file, is replaced only when the user confirms.
        let err = save_edited(&src_path, &edited, false).unwrap_err();
        assert!(matches!(err, ViewerError::WouldOverwrite(_)), "{err}");
        assert_eq!(std::fs::read(&src_path).unwrap(), src_bytes);
        assert!(save_edited(&out, &src, false).is_err());
        assert_eq!(captured(&velvet_spmm::format::read(&out).unwrap()), captured(&edited));
        save_edited(&src_path, &edited, true).unwrap();
        assert_eq!(captured(&velvet_spmm::format::read(&src_path).unwrap()), captured(&edited));
    }
}
