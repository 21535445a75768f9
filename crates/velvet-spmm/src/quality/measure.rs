//! Measuring an SPMM against its BTF: at the captured directions (every residual level, plain
//! and solid-angle weighted, per cluster) and at held-out directions against a generator.

use glam::Vec3;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;
use rayon::prelude::*;
use serde::Serialize;
use velvet_brdf::{LobeModel, dir_from_theta_phi};
use velvet_btf::generate::{AnalyticParams, GenerateOptions, Generator, MaterialKind};
use velvet_btf::interp::BtfInterpolator;
use velvet_btf::{Btf, Sampling, Storage};

use crate::error::{Result, SpmmError};
use crate::fit::FitProgress;
use crate::model::Spmm;
use crate::quality::metrics::{ErrorAcc, PEAK_8BIT, PEAK_LINEAR, solid_angle_weights};

/// A residual setting: `None` is the analytic part alone, `Some(k)` adds the mean and the first
/// `k` components (as [`Spmm::eval_captured`]).
pub type Level = Option<usize>;

/// The residual levels reported for `k` stored components: analytic only, then 0, 1, 2, 4, ...
/// (powers of two below `k`) and `k`.
pub fn residual_levels(k: usize) -> Vec<Level> {
    let mut out = vec![None, Some(0)];
    let mut p = 1;
    while p < k {
        out.push(Some(p));
        p *= 2;
    }
    if k > 0 {
        out.push(Some(k));
    }
    out
}

/// Error figures of one residual level.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct LevelError {
    /// `None` for the analytic part alone, else the residual components used.
    pub components: Option<usize>,
    /// RMSE, linear units.
    pub rmse: f64,
    /// PSNR, peak 1.0 linear (dB).
    pub psnr_db: f64,
    /// RMSE of the 8-bit view (values x 255); PSNR with peak 255 equals `psnr_db`.
    pub rmse_8bit: f64,
    /// Solid-angle-weighted RMSE and PSNR (None when not computed).
    pub weighted_rmse: Option<f64>,
    pub weighted_psnr_db: Option<f64>,
    /// Largest absolute error, linear units.
    pub max_abs: f64,
}

impl LevelError {
    fn new(components: Level, acc: &ErrorAcc, weighted: bool) -> LevelError {
        LevelError {
            components,
            rmse: acc.rmse(),
            psnr_db: acc.psnr(),
            rmse_8bit: acc.rmse() * PEAK_8BIT / PEAK_LINEAR,
            weighted_rmse: weighted.then(|| acc.weighted_rmse()),
            weighted_psnr_db: weighted.then(|| acc.weighted_psnr()),
            max_abs: acc.max_abs,
        }
    }
}

/// Errors of one cluster of the SPMM.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ClusterError {
    pub cluster: usize,
    /// Measured texels in the cluster.
    pub texels: usize,
    /// Analytic part alone.
    pub analytic: LevelError,
    /// With all stored components.
    pub full: LevelError,
}

/// Errors at the captured directions.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CapturedErrors {
    /// Texels measured.
    pub texels: usize,
    /// Values compared (texels x views x lights x 3).
    pub values: u64,
    /// One entry per level of [`residual_levels`], in that order.
    pub levels: Vec<LevelError>,
    /// Per cluster (clusters without measured texels are left out).
    pub clusters: Vec<ClusterError>,
    /// Largest value of the measured BTF texels (to relate errors to the data's range).
    pub data_max: f64,
    /// Mean value of the measured BTF texels.
    pub data_mean: f64,
}

impl CapturedErrors {
    /// The entry of `level`.
    pub fn at(&self, level: Level) -> Option<&LevelError> {
        self.levels.iter().find(|l| l.components == level)
    }
}

/// Check that `spmm` models `btf`: same texel grid and the same directions.
pub fn check_compatible(btf: &Btf, spmm: &Spmm) -> Result<()> {
    if (btf.width(), btf.height()) != (spmm.width(), spmm.height()) {
        return Err(SpmmError::invalid(format!(
            "the SPMM has {} x {} texels, the BTF {} x {}",
            spmm.width(),
            spmm.height(),
            btf.width(),
            btf.height()
        )));
    }
    let same = |a: &Sampling, b: &Sampling| {
        a.len() == b.len()
            && a.directions().iter().zip(b.directions()).all(|(x, y)| (*x - *y).length() < 1e-4)
    };
    if !same(btf.views(), spmm.views()) || !same(btf.lights(), spmm.lights()) {
        return Err(SpmmError::invalid(format!(
            "the SPMM's directions ({} views x {} lights) differ from the BTF's ({} x {})",
            spmm.views().len(),
            spmm.lights().len(),
            btf.n_views(),
            btf.n_lights()
        )));
    }
    Ok(())
}

/// Per-texel sums of one level: squared error, weighted squared error, largest error.
type Sums = [f64; 3];

/// Errors of `spmm` against `btf` at the captured directions, over `texels`, for every level
/// of [`residual_levels`]. The residual is accumulated component by component in the order of
/// [`Spmm::eval_texel_captured`], so every level's values are bit-identical to it. With
/// `weighted`, each (view, light) value is also weighted by the product of the views' and the
/// lights' [`solid_angle_weights`].
pub fn captured_errors(
    btf: &Btf,
    spmm: &Spmm,
    texels: &[usize],
    weighted: bool,
    progress: &dyn FitProgress,
) -> Result<CapturedErrors> {
    check_compatible(btf, spmm)?;
    if let Some(&bad) = texels.iter().find(|&&t| t >= btf.texel_count()) {
        return Err(SpmmError::invalid(format!("texel {bad} of {}", btf.texel_count())));
    }
    let (nv, nl) = (btf.n_views(), btf.n_lights());
    let d = btf.values_per_texel();
    let kk = spmm.components();
    let levels = residual_levels(kk);
    let nlev = levels.len();
    let w: Vec<f64> = if weighted {
        let (wv, wl) = (solid_angle_weights(btf.views()), solid_angle_weights(btf.lights()));
        wv.iter().flat_map(|a| wl.iter().map(move |b| a * b)).collect()
    } else {
        vec![1.0; nv * nl]
    };
    let w_texel: f64 = 3.0 * w.iter().sum::<f64>();
    progress.stage("metrics", texels.len() as u64);
    struct Buf {
        truth: Vec<f32>,
        analytic: Vec<f32>,
        r: Vec<f32>,
    }
    // Per texel: the level sums, then [max value, sum of values] of the truth.
    let per_texel: Vec<(Vec<Sums>, [f64; 2])> = texels
        .par_iter()
        .map_init(
            || Buf { truth: vec![0.0; d], analytic: vec![0.0; d], r: vec![0.0; d] },
            |b, &t| {
                btf.texel_abrdf(t, &mut b.truth);
                spmm.eval_texel_captured(t, None, &mut b.analytic);
                let mut sums = vec![[0.0f64; 3]; nlev];
                let score = |add_r: bool, b: &Buf| {
                    let mut s = [0.0f64; 3];
                    for (i, ((&x, &a), &r)) in b.truth.iter().zip(&b.analytic).zip(&b.r).enumerate()
                    {
                        let y = if add_r { a + r } else { a };
                        let e = y as f64 - x as f64;
                        s[0] += e * e;
                        s[1] += w[i / 3] * e * e;
                        s[2] = s[2].max(e.abs());
                    }
                    s
                };
                sums[0] = score(false, b);
                let c = spmm.cluster_of(t);
                b.r.copy_from_slice(spmm.cluster_mean(c));
                let mut li = 1;
                if levels.get(li) == Some(&Some(0)) {
                    sums[li] = score(true, b);
                    li += 1;
                }
                let coef = spmm.coefficients(t);
                for k in 0..spmm.components() {
                    let u = spmm.cluster_component(c, k);
                    spmm.residual_layout().add_component(&mut b.r, u, coef, k);
                    if levels.get(li) == Some(&Some(k + 1)) {
                        sums[li] = score(true, b);
                        li += 1;
                    }
                }
                let mx = b.truth.iter().fold(f32::NEG_INFINITY, |m, &x| m.max(x)) as f64;
                let sm: f64 = b.truth.iter().map(|&x| x as f64).sum();
                progress.advance(1);
                (sums, [mx, sm])
            },
        )
        .collect();
    let nc = spmm.n_clusters();
    let mut total = vec![ErrorAcc::default(); nlev];
    let mut per_cluster = vec![vec![ErrorAcc::default(); nlev]; nc];
    let mut counts = vec![0usize; nc];
    let (mut data_max, mut data_sum) = (f64::NEG_INFINITY, 0.0);
    for (&t, (sums, stats)) in texels.iter().zip(&per_texel) {
        let c = spmm.cluster_of(t);
        counts[c] += 1;
        for (li, s) in sums.iter().enumerate() {
            let acc = ErrorAcc {
                sum_sq: s[0],
                count: d as u64,
                w_sum_sq: s[1],
                w_sum: w_texel,
                max_abs: s[2],
            };
            total[li].merge(&acc);
            per_cluster[c][li].merge(&acc);
        }
        data_max = data_max.max(stats[0]);
        data_sum += stats[1];
    }
    let level_errors = |accs: &[ErrorAcc]| -> Vec<LevelError> {
        levels.iter().zip(accs).map(|(&l, a)| LevelError::new(l, a, weighted)).collect()
    };
    let clusters = (0..nc)
        .filter(|&c| counts[c] > 0)
        .map(|c| {
            let e = level_errors(&per_cluster[c]);
            ClusterError {
                cluster: c,
                texels: counts[c],
                analytic: e[0],
                full: *e.last().unwrap_or(&e[0]),
            }
        })
        .collect();
    let values = texels.len() as u64 * d as u64;
    Ok(CapturedErrors {
        texels: texels.len(),
        values,
        levels: level_errors(&total),
        clusters,
        data_max: if texels.is_empty() { 0.0 } else { data_max },
        data_mean: if values == 0 { 0.0 } else { data_sum / values as f64 },
    })
}

/// The exact value of a BTF at any directions, e.g. its generator: `(texel, wi, wo)` to linear
/// RGB reflectance times cosine.
pub type Truth<'a> = dyn Fn(usize, Vec3, Vec3) -> [f32; 3] + Sync + 'a;

/// The generator settings a generated BTF's metadata records (see
/// [`velvet_btf::generate::Generator::new`]), or why they cannot be recovered. The BTF's own
/// samplings stand in for the recorded ones (they do not change the generator's values).
pub fn generator_of(btf: &Btf) -> std::result::Result<(MaterialKind, GenerateOptions), String> {
    let p = &btf.meta.params;
    if p.get("generator").and_then(|g| g.as_str()) != Some("velvet generate") {
        return Err("the BTF was not made by the procedural generator (no generator \
                    parameters in its metadata)"
            .into());
    }
    let missing = |k: &str| format!("generator parameter `{k}` missing or malformed");
    let name = p.get("material").and_then(|v| v.as_str()).ok_or_else(|| missing("material"))?;
    let kind = MaterialKind::from_name(name).ok_or_else(|| format!("unknown material `{name}`"))?;
    let u = |k: &str| p.get(k).and_then(|v| v.as_u64()).ok_or_else(|| missing(k));
    let f = |k: &str| p.get(k).and_then(|v| v.as_f64()).ok_or_else(|| missing(k));
    let size = u32::try_from(u("size")?).map_err(|_| missing("size"))?;
    let spp = u32::try_from(u("spp")?).map_err(|_| missing("spp"))?;
    let storage = p
        .get("storage")
        .and_then(|v| v.as_str())
        .and_then(|s| Storage::by_name(s).ok())
        .unwrap_or(btf.storage());
    let mut opts = GenerateOptions {
        size,
        views: btf.views().clone(),
        lights: btf.lights().clone(),
        spp,
        seed: u("seed")?,
        tile_mm: f("tile_mm")? as f32,
        storage,
        interreflection: p.get("interreflection").and_then(|v| v.as_bool()).unwrap_or(false),
        analytic: AnalyticParams::default(),
    };
    if kind == MaterialKind::Analytic {
        let a = p.get("analytic").ok_or_else(|| missing("analytic"))?;
        let model: LobeModel = a
            .get("model")
            .and_then(|v| v.as_str())
            .and_then(|s| s.parse().ok())
            .ok_or_else(|| missing("analytic.model"))?;
        let arr3 = |k: &str| -> std::result::Result<[f32; 3], String> {
            let v = a.get(k).and_then(|v| v.as_array()).ok_or_else(|| missing(k))?;
            let x: Vec<f32> = v.iter().filter_map(|x| x.as_f64()).map(|x| x as f32).collect();
            x.try_into().map_err(|_| missing(k))
        };
        let af = |k: &str| a.get(k).and_then(|v| v.as_f64()).ok_or_else(|| missing(k));
        opts.analytic = AnalyticParams {
            model,
            params: arr3("params")?,
            color: arr3("color")?,
            tilt_theta: af("tilt_theta")? as f32,
            tilt_phi: af("tilt_phi")? as f32,
        };
    }
    if (size, size) != (btf.width(), btf.height()) {
        return Err(format!(
            "the generator parameters say {size} x {size} texels, the BTF has {} x {}",
            btf.width(),
            btf.height()
        ));
    }
    Ok((kind, opts))
}

/// The generator of a generated BTF, rebuilt from its metadata.
pub fn rebuild_generator(btf: &Btf) -> std::result::Result<Generator, String> {
    let (kind, opts) = generator_of(btf)?;
    Generator::new(kind, &opts).map_err(|e| format!("cannot rebuild the generator: {e}"))
}

/// How well a truth function reproduces the stored BTF at captured directions.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct TruthCheck {
    /// Captured values compared.
    pub samples: usize,
    /// RMSE of stored minus truth (linear units).
    pub rmse: f64,
    /// Largest |stored - truth| beyond the storage's rounding allowance.
    pub worst_excess: f64,
    /// Whether every value agreed within the storage's rounding.
    pub ok: bool,
}

/// Compare `truth` with the stored BTF at `samples` random captured (texel, view, light)
/// triples. Agreement means `|stored - truth| <= eps |truth| + 1e-6` with eps the storage's
/// relative rounding (2^-10 for f16, 1e-6 for f32).
pub fn check_truth(btf: &Btf, truth: &Truth<'_>, samples: usize, seed: u64) -> TruthCheck {
    let mut rng = Pcg64Mcg::seed_from_u64(seed ^ 0x74_7275_7468);
    let picks: Vec<(usize, usize, usize)> = (0..samples)
        .map(|_| {
            (
                rng.random_range(0..btf.texel_count()),
                rng.random_range(0..btf.n_views()),
                rng.random_range(0..btf.n_lights()),
            )
        })
        .collect();
    let eps = match btf.storage() {
        Storage::F16 => 1.0 / 1024.0,
        Storage::F32 => 1e-6,
    };
    let res: Vec<(f64, f64)> = picks
        .par_iter()
        .map(|&(t, v, l)| {
            let want = truth(t, btf.lights().direction(l), btf.views().direction(v));
            let got = btf.get(t, v, l);
            let mut s = 0.0;
            let mut excess = 0.0f64;
            for c in 0..3 {
                let e = (got[c] - want[c]) as f64;
                s += e * e;
                excess = excess.max(e.abs() - (eps * want[c].abs() as f64 + 1e-6));
            }
            (s, excess)
        })
        .collect();
    let sum: f64 = res.iter().map(|r| r.0).sum();
    let worst = res.iter().map(|r| r.1).fold(0.0f64, f64::max);
    TruthCheck {
        samples,
        rmse: if samples == 0 { 0.0 } else { (sum / (3 * samples) as f64).sqrt() },
        worst_excess: worst,
        ok: worst <= 0.0,
    }
}

/// A direction uniformly distributed in solid angle over the cap `theta <= max_theta`.
fn cap_direction(rng: &mut Pcg64Mcg, max_theta: f32) -> Vec3 {
    let cmin = max_theta.cos();
    let c: f32 = 1.0 - rng.random::<f32>() * (1.0 - cmin);
    let theta = c.clamp(-1.0, 1.0).acos();
    dir_from_theta_phi(theta, rng.random::<f32>() * std::f32::consts::TAU)
}

/// Errors at held-out directions.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct HeldOutErrors {
    /// Random (texel, wi, wo) samples.
    pub samples: usize,
    /// Seed they were drawn with.
    pub seed: u64,
    /// Largest polar angles of the drawn light and view directions (degrees): those of the
    /// samplings' outermost rings, so no sample needs extrapolation.
    pub max_theta_light_deg: f64,
    pub max_theta_view_deg: f64,
    /// SPMM at every level of [`residual_levels`] (analytic part at the exact directions,
    /// residual interpolated with 9 taps).
    pub spmm: Vec<LevelError>,
    /// 9-tap interpolation of the raw table ([`Btf::interpolate`]).
    pub table: LevelError,
    /// 9-tap interpolation of the SPMM's own values (all components) at the captured pairs,
    /// the lobes included: the SPMM as a compressed table. Against [`HeldOutErrors::spmm`] it
    /// shows what evaluating the lobes at the exact directions gains or loses between the
    /// captured ones; against [`HeldOutErrors::table`], what the compression costs there.
    pub reconstruction: LevelError,
    /// How well the truth reproduces the stored table at captured directions.
    pub truth_check: TruthCheck,
}

/// Errors of `spmm` and of the raw table's 9-tap interpolation against `truth` at `samples`
/// fresh random (texel, wi, wo) triples drawn with `seed`: texels uniform over the whole BTF,
/// directions uniform in solid angle over the caps up to the samplings' outermost rings.
pub fn held_out_errors(
    btf: &Btf,
    spmm: &Spmm,
    interp: &BtfInterpolator,
    truth: &Truth<'_>,
    samples: usize,
    seed: u64,
    progress: &dyn FitProgress,
) -> Result<HeldOutErrors> {
    check_compatible(btf, spmm)?;
    let levels = residual_levels(spmm.components());
    let (tl, tv) = (btf.lights().max_theta(), btf.views().max_theta());
    let truth_check = check_truth(btf, truth, 256.min(samples.max(16)), seed);
    let mut rng = Pcg64Mcg::seed_from_u64(seed ^ 0x68_656c_646f_7574);
    let picks: Vec<(usize, Vec3, Vec3)> = (0..samples)
        .map(|_| {
            let t = rng.random_range(0..btf.texel_count());
            let wi = cap_direction(&mut rng, tl);
            let wo = cap_direction(&mut rng, tv);
            (t, wi, wo)
        })
        .collect();
    progress.stage("held-out", samples as u64);
    let nlev = levels.len();
    let all = Some(spmm.components());
    // Per sample: errors of every level, then of the table, then of the interpolated
    // reconstruction.
    let errs: Vec<Vec<[f32; 3]>> = picks
        .par_iter()
        .map(|&(t, wi, wo)| {
            let want = truth(t, wi, wo);
            let mut out = Vec::with_capacity(nlev + 1);
            for &l in &levels {
                let got = spmm.eval(interp, t, wi, wo, l);
                out.push([0, 1, 2].map(|c| got[c] - want[c]));
            }
            let got = btf.interpolate(interp, t, wi, wo);
            out.push([0, 1, 2].map(|c| got[c] - want[c]));
            let mut rec = [0f32; 3];
            for (v, l, w) in interp.taps(wi, wo) {
                if w != 0.0 {
                    let x = spmm.eval_captured(t, v as usize, l as usize, all);
                    (0..3).for_each(|c| rec[c] += w * x[c]);
                }
            }
            out.push([0, 1, 2].map(|c| rec[c] - want[c]));
            progress.advance(1);
            out
        })
        .collect();
    let mut accs = vec![ErrorAcc::default(); nlev + 2];
    for e in &errs {
        for (acc, v) in accs.iter_mut().zip(e) {
            for &x in v {
                acc.add(x as f64, 1.0);
            }
        }
    }
    Ok(HeldOutErrors {
        samples,
        seed,
        max_theta_light_deg: (tl as f64).to_degrees(),
        max_theta_view_deg: (tv as f64).to_degrees(),
        spmm: levels.iter().zip(&accs).map(|(&l, a)| LevelError::new(l, a, false)).collect(),
        table: LevelError::new(None, &accs[nlev], false),
        reconstruction: LevelError::new(all, &accs[nlev + 1], false),
        truth_check,
    })
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::fit::NoProgress;
    use crate::model::BasisPrecision;
    use crate::model::test_models::{random_spmm, small_sampling};
    use velvet_btf::BtfMeta;
    use velvet_btf::interp::{Outside, Projection};

    /// A BTF equal to `spmm` with all components plus `delta` times a +-1 pattern.
    pub(crate) fn btf_of(spmm: &Spmm, delta: f32) -> Btf {
        let mut btf = Btf::zeros(
            spmm.width(),
            spmm.height(),
            spmm.views().clone(),
            spmm.lights().clone(),
            Storage::F32,
            BtfMeta::default(),
        )
        .unwrap();
        let k = spmm.components();
        btf.par_fill_texels(|t, v| {
            spmm.eval_texel_captured(t, Some(k), v);
            for (i, x) in v.iter_mut().enumerate() {
                *x += if (i + t) % 2 == 0 { delta } else { -delta };
            }
        });
        btf
    }

    #[test]
    fn levels_are_powers_of_two_and_all() {
        assert_eq!(residual_levels(0), vec![None, Some(0)]);
        assert_eq!(residual_levels(1), vec![None, Some(0), Some(1)]);
        assert_eq!(residual_levels(4), vec![None, Some(0), Some(1), Some(2), Some(4)]);
        assert_eq!(residual_levels(6), vec![None, Some(0), Some(1), Some(2), Some(4), Some(6)]);
    }

    #[test]
    fn captured_errors_match_direct_evaluation() {
        let spmm = random_spmm(
            3,
            5,
            4,
            small_sampling(4, 0.1),
            small_sampling(5, 0.7),
            3,
            6,
            BasisPrecision::F32,
        );
        let delta = 0.01;
        let btf = btf_of(&spmm, delta);
        let texels: Vec<usize> = (0..20).collect();
        let e = captured_errors(&btf, &spmm, &texels, true, &NoProgress).unwrap();
        assert_eq!(e.levels.len(), residual_levels(6).len());
        // Every level against a brute-force evaluation with eval_captured.
        for le in &e.levels {
            let mut s = 0.0f64;
            let mut n = 0u64;
            for &t in &texels {
                for v in 0..4 {
                    for l in 0..5 {
                        let got = spmm.eval_captured(t, v, l, le.components);
                        let want = btf.get(t, v, l);
                        for c in 0..3 {
                            s += ((got[c] - want[c]) as f64).powi(2);
                            n += 1;
                        }
                    }
                }
            }
            let rmse = (s / n as f64).sqrt();
            assert!((le.rmse - rmse).abs() < 1e-9, "{:?}: {} vs {rmse}", le.components, le.rmse);
            assert!((le.rmse_8bit - 255.0 * rmse).abs() < 1e-6);
        }
        // With all components only the +-delta pattern is left: RMSE = delta exactly (up to
        // the f32 rounding of the stored values), weighted or not.
        let full = e.at(Some(6)).unwrap();
        assert!((full.rmse - delta as f64).abs() < 1e-6, "{}", full.rmse);
        assert!((full.weighted_rmse.unwrap() - delta as f64).abs() < 1e-6);
        assert!((full.psnr_db - 40.0).abs() < 1e-3);
        assert!(e.at(None).unwrap().rmse > full.rmse);
        // Per-cluster texel counts add up; cluster RMSEs combine to the total.
        assert_eq!(e.clusters.iter().map(|c| c.texels).sum::<usize>(), 20);
        let total: f64 = e.clusters.iter().map(|c| c.texels as f64 * c.analytic.rmse.powi(2)).sum();
        assert!((total / 20.0 - e.at(None).unwrap().rmse.powi(2)).abs() < 1e-12);
        assert_eq!(e.values, 20 * 60);
    }

    #[test]
    fn incompatible_models_are_refused() {
        let spmm = random_spmm(
            3,
            4,
            4,
            small_sampling(3, 0.1),
            small_sampling(3, 0.7),
            2,
            2,
            BasisPrecision::F32,
        );
        let other = random_spmm(
            3,
            4,
            4,
            small_sampling(3, 0.2),
            small_sampling(3, 0.7),
            2,
            2,
            BasisPrecision::F32,
        );
        let btf = btf_of(&other, 0.0);
        assert!(captured_errors(&btf, &spmm, &[0], false, &NoProgress).is_err());
        let small = random_spmm(
            3,
            2,
            4,
            small_sampling(3, 0.1),
            small_sampling(3, 0.7),
            2,
            2,
            BasisPrecision::F32,
        );
        assert!(captured_errors(&btf_of(&small, 0.0), &spmm, &[0], false, &NoProgress).is_err());
        let btf = btf_of(&spmm, 0.0);
        assert!(captured_errors(&btf, &spmm, &[16], false, &NoProgress).is_err());
    }

    #[test]
    fn held_out_errors_against_a_known_truth() {
        let s = Sampling::ubo2003();
        let spmm = random_spmm(5, 3, 3, s.clone(), s.clone(), 2, 3, BasisPrecision::F32);
        let btf = btf_of(&spmm, 0.0);
        let interp =
            BtfInterpolator::new(&s, &s, Projection::default(), Outside::default()).unwrap();
        // Truth = the SPMM itself plus 0.02: every SPMM level with all components is off by
        // exactly 0.02.
        let truth =
            |t: usize, wi: Vec3, wo: Vec3| spmm.eval(&interp, t, wi, wo, Some(3)).map(|x| x + 0.02);
        let h = held_out_errors(&btf, &spmm, &interp, &truth, 300, 7, &NoProgress).unwrap();
        let full = h.spmm.last().unwrap();
        assert_eq!(full.components, Some(3));
        assert!((full.rmse - 0.02).abs() < 1e-6, "{}", full.rmse);
        // The table holds the SPMM's captured values: its interpolation misses the offset
        // and the analytic part's variation between captured directions, and so does the
        // interpolated reconstruction, which is the same table.
        assert!(h.table.rmse.is_finite() && h.table.rmse > 0.0);
        assert!((h.reconstruction.rmse - h.table.rmse).abs() < 1e-6 * (1.0 + h.table.rmse));
        assert_eq!(h.reconstruction.components, Some(3));
        assert!(!h.truth_check.ok, "the offset truth disagrees with the stored table");
        assert!((h.max_theta_light_deg - 75.0).abs() < 1e-3);
        // Deterministic for a seed.
        let again = held_out_errors(&btf, &spmm, &interp, &truth, 300, 7, &NoProgress).unwrap();
        assert_eq!(h, again);
        // The truth check accepts the table's own values.
        let own = |t: usize, wi: Vec3, wo: Vec3| {
            let (v, l) = (btf.views().nearest(wo), btf.lights().nearest(wi));
            btf.get(t, v, l)
        };
        assert!(check_truth(&btf, &own, 64, 1).ok);
    }

    #[test]
    fn generator_parameters_are_recovered_from_metadata() {
        let s = small_sampling(5, 0.3);
        let mut opts = GenerateOptions {
            size: 3,
            views: s.clone(),
            lights: s.clone(),
            spp: 1,
            storage: Storage::F32,
            ..GenerateOptions::for_material(MaterialKind::Analytic)
        };
        opts.analytic.model = LobeModel::BlinnPhong;
        opts.analytic.params = [20.0, 0.0, 0.0];
        opts.analytic.color = [0.5, 0.4, 0.3];
        opts.analytic.tilt_theta = 0.2;
        let btf =
            velvet_btf::generate::generate(MaterialKind::Analytic, &opts, &|_, _| {}).unwrap();
        let (kind, back) = generator_of(&btf).unwrap();
        assert_eq!(kind, MaterialKind::Analytic);
        assert_eq!(back.analytic, opts.analytic);
        assert_eq!((back.size, back.spp, back.seed), (3, 1, opts.seed));
        let g = rebuild_generator(&btf).unwrap();
        let truth = |t: usize, wi: Vec3, wo: Vec3| g.evaluate(t, wi, wo);
        assert!(check_truth(&btf, &truth, 64, 2).ok);
        let mut plain = btf.clone();
        plain.meta = BtfMeta::default();
        assert!(generator_of(&plain).is_err());
    }
}
