//! Aiming sharp lobes at each texel's own normals.
//!
//! A sharp lobe (a glossy coat's highlight) is seen at the few captured pairs whose half vector
//! lies within a few degrees of its normal, and its value there changes by tens of percent when
//! the normal moves by a fraction of a degree. A cluster's dictionary holds normals on the coarse
//! tilt grid refined for a few representatives only, so it misses the highlight of every texel
//! whose normal differs slightly from theirs.
//!
//! [`aim_texel`] works on a target `b` (the fitter passes the texel less its residual part, so
//! that the step is one of block-coordinate descent on the full error). Every sharp lobe the
//! texel uses is moved to the normal that explains the target best: a pattern search in slope
//! space (`(n.x / n.z, n.y / n.z)`), on the pairs near the lobe's normal only, maximising the
//! error reduction `sum_ch max(0, <r_ch, c>)^2 / |c|^2` of the column `c` against the target
//! minus the texel's other lobes `r`. Then sharp lobes are added (or replace the weakest) at the
//! half vectors of the largest peaks left unexplained, searched the same way. Normals are
//! snapped to a lattice of step `tan(lattice_deg)` in slope space so that texels of a cluster
//! can share the moved lobes. After every move the texel's weights are solved again by NNLS
//! over the whole grid, and a move is kept only if the error falls (an added lobe by at least
//! `min_gain` of the texel's energy).

use glam::{Vec2, Vec3};
use velvet_brdf::lobe::DirsSoa;
use velvet_brdf::{Frame, Lobe};

use crate::fit::candidates::Grid;
use crate::fit::{DictTable, linalg};

/// Settings of the aiming.
#[derive(Clone, Copy, Debug)]
pub(crate) struct SharpOptions {
    /// Step of the normal lattice (slope space), degrees.
    pub lattice_deg: f32,
    /// Farthest a normal moves from the dictionary lobe it started from, degrees.
    pub reach_deg: f32,
    /// Largest weight the texel precision stores; a change that needs more is not made.
    pub max_weight: f64,
}

/// Half-angle of the pairs a sharp lobe is evaluated on, around its starting normal: its reach
/// plus the radius holding all but 1e-3 of its energy ([`SUPPORT_DEG`]).
const SUPPORT_DEG: f32 = 10.0;

/// Unit half vectors of the grid's pairs (`+z` where `wi + wo` vanishes).
pub(crate) fn half_vectors(grid: &Grid) -> Vec<Vec3> {
    (0..grid.pairs())
        .map(|p| {
            let wi = Vec3::new(grid.wi.x[p], grid.wi.y[p], grid.wi.z[p]);
            let wo = Vec3::new(grid.wo.x[p], grid.wo.y[p], grid.wo.z[p]);
            (wi + wo).normalize_or(Vec3::Z)
        })
        .collect()
}

/// Which lobes of `dict` are sharp: all but 1e-3 of their column's energy lies at pairs whose
/// half vector is within [`SUPPORT_DEG`] of the lobe normal, and that is at most a tenth of the
/// grid.
pub(crate) fn sharp_lobes(dict: &DictTable, halves: &[Vec3]) -> Vec<bool> {
    let l = dict.len();
    let cos_s = SUPPORT_DEG.to_radians().cos();
    (0..l)
        .map(|j| {
            let n = dict.lobes[j].frame.z;
            let (mut inside, mut total, mut count) = (0f64, 0f64, 0usize);
            for (p, h) in halves.iter().enumerate() {
                let x = dict.cols[p * l + j] as f64;
                total += x * x;
                if h.dot(n) > cos_s {
                    inside += x * x;
                    count += 1;
                }
            }
            total > 0.0 && inside >= (1.0 - 1e-3) * total && count * 10 <= halves.len()
        })
        .collect()
}

/// Lattice coordinates of normal `n` (upper hemisphere) for a slope step `step`.
fn snap(n: Vec3, step: f32) -> (i32, i32) {
    let z = n.z.max(1e-3);
    ((n.x / z / step).round() as i32, (n.y / z / step).round() as i32)
}

/// The unit normal of lattice point `(i, j)`.
fn lattice_normal((i, j): (i32, i32), step: f32) -> Vec3 {
    Vec3::new(i as f32 * step, j as f32 * step, 1.0).normalize()
}

/// `lobe` with its normal moved to `n` (frame by the minimal rotation from +z, as the
/// candidates are built).
fn aimed(lobe: &Lobe, n: Vec3) -> Lobe {
    Lobe { frame: Frame::from_normal(n), ..*lobe }
}

/// One texel lobe after aiming: the dictionary lobe it came from and, when moved, its lattice
/// point.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub(crate) struct AimedLobe {
    pub source: u16,
    pub lattice: Option<(i32, i32)>,
}

impl AimedLobe {
    /// The lobe itself.
    pub fn lobe(&self, dict: &DictTable, step: f32) -> Lobe {
        let base = &dict.lobes[self.source as usize];
        match self.lattice {
            None => *base,
            Some(ij) => aimed(base, lattice_normal(ij, step)),
        }
    }
}

/// A texel's lobes after aiming, with their RGB weights.
pub(crate) type AimedLobes = Vec<(AimedLobe, [f32; 3])>;

/// The pairs near a normal, gathered: their indices and directions.
struct Support {
    idx: Vec<usize>,
    wi: DirsSoa,
    wo: DirsSoa,
}

impl Support {
    fn around(grid: &Grid, halves: &[Vec3], n: Vec3, radius_deg: f32) -> Support {
        let c = radius_deg.to_radians().cos();
        let idx: Vec<usize> = (0..halves.len()).filter(|&p| halves[p].dot(n) > c).collect();
        let pick = |v: &[f32]| idx.iter().map(|&p| v[p]).collect::<Vec<f32>>();
        let dirs = |d: &DirsSoa| DirsSoa { x: pick(&d.x), y: pick(&d.y), z: pick(&d.z) };
        Support { wi: dirs(&grid.wi), wo: dirs(&grid.wo), idx }
    }
}

/// `sum_ch max(0, <r_ch, c>)^2 / |c|^2` of column `c` against the pair-major RGB residual `r`
/// restricted to `idx` (`c[k]` at pair `idx[k]`), and the per-channel optimal weights.
fn gain(c: &[f32], r: &[f32], idx: &[usize]) -> (f64, [f64; 3]) {
    let mut cc = 0f64;
    let mut cr = [0f64; 3];
    for (&x, &p) in c.iter().zip(idx) {
        let x = x as f64;
        cc += x * x;
        for ch in 0..3 {
            cr[ch] += x * r[3 * p + ch] as f64;
        }
    }
    if cc <= 0.0 {
        return (0.0, [0.0; 3]);
    }
    let w = cr.map(|v| v.max(0.0) / cc);
    ((0..3).map(|ch| cr[ch].max(0.0).powi(2) / cc).sum(), w)
}

/// Squared error `|b - sum_k w_k c_k|^2` and NNLS weights (per channel) of full columns `cols`
/// against the pair-major RGB target `b`.
fn solve(cols: &[Vec<f32>], b: &[f32]) -> (f64, Vec<[f64; 3]>) {
    let n = cols.len();
    let mut g = vec![0f64; n * n];
    for a in 0..n {
        for z in 0..=a {
            let v = linalg::dot_f32(&cols[a], &cols[z]);
            g[a * n + z] = v;
            g[z * n + a] = v;
        }
    }
    let mut loss = 0.0;
    let mut w = vec![[0f64; 3]; n];
    for ch in 0..3 {
        let bc: Vec<f32> = b.iter().skip(ch).step_by(3).copied().collect();
        let c: Vec<f64> = cols.iter().map(|col| linalg::dot_f32(col, &bc)).collect();
        let wc = linalg::nnls_gram(&g, &c, n);
        loss += linalg::dot_f32(&bc, &bc) + 2.0 * linalg::gram_objective(&g, &c, n, &wc);
        for (k, &x) in wc.iter().enumerate() {
            w[k][ch] = x;
        }
    }
    (loss.max(0.0), w)
}

/// The lattice point near `n0` (within `reach_deg`) where `base` turned to it best explains the
/// pair-major RGB residual `r`: a pattern search in slope space on the pairs within
/// `reach_deg + SUPPORT_DEG` of `n0`. Returns the point and its gain, and the gain at `n0`.
fn search(
    grid: &Grid,
    halves: &[Vec3],
    base: &Lobe,
    n0: Vec3,
    r: &[f32],
    opts: &SharpOptions,
) -> ((i32, i32), f64, f64) {
    let step = lattice_step(opts);
    let support = Support::around(grid, halves, n0, opts.reach_deg + SUPPORT_DEG);
    let mut sub = vec![0f32; support.idx.len()];
    let mut score = |n: Vec3| {
        aimed(base, n).eval_many_soa(&support.wi, &support.wo, &mut sub);
        gain(&sub, r, &support.idx).0
    };
    let s0 = score(n0);
    let z0 = n0.z.max(1e-3);
    let origin = Vec2::new(n0.x / z0, n0.y / z0);
    let reach = opts.reach_deg.to_radians().tan();
    let to_n = |s: Vec2| Vec3::new(s.x, s.y, 1.0).normalize();
    let (mut at, mut best) = (origin, s0);
    let mut h = (reach / 2.0).max(step);
    const MOVES: [(f32, f32); 8] = [
        (1.0, 0.0),
        (-1.0, 0.0),
        (0.0, 1.0),
        (0.0, -1.0),
        (1.0, 1.0),
        (-1.0, 1.0),
        (1.0, -1.0),
        (-1.0, -1.0),
    ];
    while h >= step / 2.0 {
        let mut improved = false;
        for (dx, dy) in MOVES {
            let s = at + Vec2::new(dx, dy) * h;
            if (s - origin).length() > reach {
                continue;
            }
            let v = score(to_n(s));
            if v > best {
                (at, best, improved) = (s, v, true);
            }
        }
        if !improved {
            h /= 2.0;
        }
    }
    let ij = snap(to_n(at), step);
    (ij, score(lattice_normal(ij, step)), s0)
}

/// `b` less `sum_k w_k c_k` over the columns `cols` except `skip`, pair-major RGB.
fn residual(b: &[f32], cols: &[Vec<f32>], w: &[[f64; 3]], skip: Option<usize>) -> Vec<f32> {
    let mut r = b.to_vec();
    for (i, (col, wi)) in cols.iter().zip(w).enumerate() {
        if Some(i) == skip {
            continue;
        }
        for (p, &x) in col.iter().enumerate() {
            for ch in 0..3 {
                r[3 * p + ch] -= (wi[ch] * x as f64) as f32;
            }
        }
    }
    r
}

/// Re-aim the sharp lobes among `lobes` (indices into `dict` with RGB weights) at the target `b`
/// (pair-major RGB over `grid`), then add sharp lobes (up to `max_lobes`, or in place of the
/// weakest) at the normals of the largest peaks left unexplained, each only if it lowers the
/// error by at least `min_gain` of the texel's energy. Returns the texel's lobes with their new
/// weights, or `None` when nothing changed.
#[expect(clippy::too_many_arguments, reason = "one texel's inputs and the stage's settings")]
pub(crate) fn aim_texel(
    grid: &Grid,
    halves: &[Vec3],
    dict: &DictTable,
    sharp: &[bool],
    b: &[f32],
    lobes: &[(u16, [f32; 3])],
    max_lobes: usize,
    min_gain: f64,
    opts: &SharpOptions,
) -> Option<AimedLobes> {
    let l = dict.len();
    // Prototypes for added lobes: the texel's own sharp lobes, else the cluster's first.
    let mut protos: Vec<u16> = lobes.iter().map(|x| x.0).filter(|&j| sharp[j as usize]).collect();
    if protos.is_empty() {
        protos.extend((0..l).filter(|&j| sharp[j]).map(|j| j as u16).take(1));
    }
    if protos.is_empty() {
        return None;
    }
    let pairs = grid.pairs();
    let step = lattice_step(opts);
    let column = |a: &AimedLobe| match a.lattice {
        None => (0..pairs).map(|p| dict.cols[p * l + a.source as usize]).collect::<Vec<f32>>(),
        Some(_) => {
            let mut c = vec![0f32; pairs];
            grid.column(&a.lobe(dict, step), &mut c);
            c
        }
    };
    let mut set: Vec<AimedLobe> =
        lobes.iter().map(|&(j, _)| AimedLobe { source: j, lattice: None }).collect();
    let mut cols: Vec<Vec<f32>> = set.iter().map(column).collect();
    let fits = |w: &[[f64; 3]]| w.iter().flatten().all(|&x| x <= opts.max_weight);
    let (e0, mut w) = solve(&cols, b);
    let mut err = e0;
    let energy = linalg::dot_f32(b, b);
    // Re-aim.
    for k in 0..set.len() {
        let j = set[k].source as usize;
        if !sharp[j] {
            continue;
        }
        let r = residual(b, &cols, &w, Some(k));
        let base = dict.lobes[j];
        let (ij, g, g0) = search(grid, halves, &base, base.frame.z, &r, opts);
        if g > g0 * (1.0 + 1e-4) {
            let mut trial = cols.clone();
            let a = AimedLobe { source: j as u16, lattice: Some(ij) };
            trial[k] = column(&a);
            let (te, tw) = solve(&trial, b);
            if te < err && fits(&tw) {
                (set[k], cols, w, err) = (a, trial, tw, te);
            }
        }
    }
    // Add lobes at the unexplained peaks.
    for _ in 0..max_lobes {
        let r = residual(b, &cols, &w, None);
        let Some((p, peak)) = r
            .chunks_exact(3)
            .map(|x| x[0] + x[1] + x[2])
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(&b.1).then(b.0.cmp(&a.0)))
        else {
            break;
        };
        if peak <= 0.0 {
            break;
        }
        let mut best: Option<(f64, AimedLobe)> = None;
        for &j in &protos {
            let (ij, g, _) = search(grid, halves, &dict.lobes[j as usize], halves[p], &r, opts);
            if best.is_none_or(|b| g > b.0) {
                best = Some((g, AimedLobe { source: j, lattice: Some(ij) }));
            }
        }
        let Some((_, a)) = best else { break };
        if set.contains(&a) {
            break;
        }
        let mut trial = cols.clone();
        let mut trial_set = set.clone();
        if set.len() >= max_lobes {
            // In place of the lobe of least energy.
            let weakest = (0..set.len())
                .min_by(|&x, &y| {
                    let e = |k: usize| {
                        w[k].iter().map(|v| v * v).sum::<f64>()
                            * linalg::dot_f32(&cols[k], &cols[k])
                    };
                    e(x).total_cmp(&e(y))
                })
                .expect("a full set is not empty");
            trial.remove(weakest);
            trial_set.remove(weakest);
        }
        trial.push(column(&a));
        trial_set.push(a);
        let (te, tw) = solve(&trial, b);
        if err - te < min_gain * energy || !fits(&tw) {
            break;
        }
        (set, cols, w, err) = (trial_set, trial, tw, te);
    }
    if err >= e0 {
        return None;
    }
    Some(
        set.into_iter()
            .zip(w)
            .filter(|(_, wk)| wk.iter().any(|&x| x > 0.0))
            .map(|(a, wk)| (a, [wk[0] as f32, wk[1] as f32, wk[2] as f32]))
            .collect(),
    )
}

/// The lattice step in slope space of `opts`.
pub(crate) fn lattice_step(opts: &SharpOptions) -> f32 {
    opts.lattice_deg.to_radians().tan()
}

#[cfg(test)]
mod tests {
    use super::*;
    use velvet_brdf::{LobeModel, dir_from_theta_phi};
    use velvet_btf::Sampling;

    fn ubo_grid() -> Grid {
        let s = Sampling::ubo2003();
        Grid::new(&s, &s)
    }

    const OPTS: SharpOptions =
        SharpOptions { lattice_deg: 0.4, reach_deg: 4.0, max_weight: f64::MAX };

    /// `sum_k colour_k * lobe_k` over the grid, pair-major RGB.
    fn texel(grid: &Grid, lobes: &[(Lobe, [f32; 3])]) -> Vec<f32> {
        let mut out = vec![0f32; grid.pairs() * 3];
        let mut c = vec![0f32; grid.pairs()];
        for (lobe, w) in lobes {
            grid.column(lobe, &mut c);
            for (p, &x) in c.iter().enumerate() {
                for ch in 0..3 {
                    out[3 * p + ch] += w[ch] * x;
                }
            }
        }
        out
    }

    /// Squared error of the aimed lobes against `b`, evaluated directly with [`Lobe::eval`].
    fn error(grid: &Grid, dict: &DictTable, lobes: &[(AimedLobe, [f32; 3])], b: &[f32]) -> f64 {
        let step = lattice_step(&OPTS);
        let l: Vec<(Lobe, [f32; 3])> =
            lobes.iter().map(|(a, w)| (a.lobe(dict, step), *w)).collect();
        let a = texel(grid, &l);
        a.iter().zip(b).map(|(x, y)| (*x as f64 - *y as f64).powi(2)).sum()
    }

    fn angle_deg(a: Vec3, b: Vec3) -> f32 {
        a.dot(b).clamp(-1.0, 1.0).acos().to_degrees()
    }

    #[test]
    fn lattice_points_round_trip_and_are_near_their_normals() {
        let step = lattice_step(&OPTS);
        for (theta, phi) in [(0.0f32, 0.0f32), (0.03, 1.0), (0.3, 2.5), (0.7, -2.0)] {
            let n = dir_from_theta_phi(theta, phi);
            let ij = snap(n, step);
            let m = lattice_normal(ij, step);
            assert_eq!(snap(m, step), ij);
            // Half a diagonal of a lattice cell, in slope space, bounds the angle.
            assert!(
                angle_deg(n, m) <= OPTS.lattice_deg * 0.75,
                "{theta} {phi}: {}",
                angle_deg(n, m)
            );
        }
    }

    #[test]
    fn sharp_lobes_are_told_from_broad_ones() {
        let grid = ubo_grid();
        let halves = half_vectors(&grid);
        let dict = DictTable::new(
            &grid,
            vec![
                Lobe::with_tilt(LobeModel::CookTorrance, [0.05, 0.05, 0.0], 0.1, 0.5),
                Lobe::with_tilt(LobeModel::Lambertian, [0.0; 3], 0.0, 0.0),
                Lobe::with_tilt(LobeModel::BlinnPhong, [20.0, 0.0, 0.0], 0.0, 0.0),
            ],
        );
        assert_eq!(sharp_lobes(&dict, &halves), [true, false, false]);
    }

    #[test]
    fn a_sharp_lobe_off_the_grid_is_found_and_a_second_one_added() {
        let grid = ubo_grid();
        let halves = half_vectors(&grid);
        let params = [0.05, 0.05, 0.0];
        let lambert = Lobe::with_tilt(LobeModel::Lambertian, [0.0; 3], 0.0, 0.0);
        // The dictionary's sharp lobe stands 2.6 degrees from the texel's first one.
        let dict = DictTable::new(
            &grid,
            vec![Lobe::with_tilt(LobeModel::CookTorrance, params, 0.0, 0.0), lambert],
        );
        let flags = sharp_lobes(&dict, &halves);
        let n1 = dir_from_theta_phi(2.6f32.to_radians(), 0.9);
        let n2 = dir_from_theta_phi(17.0f32.to_radians(), -2.2);
        let truth = [
            (
                Lobe { model: LobeModel::CookTorrance, params, frame: Frame::from_normal(n1) },
                [0.8, 0.8, 0.8],
            ),
            (
                Lobe { model: LobeModel::CookTorrance, params, frame: Frame::from_normal(n2) },
                [0.3, 0.3, 0.3],
            ),
            (lambert, [0.2, 0.4, 0.1]),
        ];
        let b = texel(&grid, &truth);
        let energy: f64 = b.iter().map(|&x| (x as f64).powi(2)).sum();
        let start = [(0u16, [0.5f32; 3]), (1u16, [0.2, 0.4, 0.1])];
        let unmoved: Vec<(AimedLobe, [f32; 3])> = {
            let cols: Vec<Vec<f32>> =
                (0..2).map(|j| (0..grid.pairs()).map(|p| dict.cols[p * 2 + j]).collect()).collect();
            let (_, w) = solve(&cols, &b);
            (0..2)
                .map(|j| {
                    let a = AimedLobe { source: j as u16, lattice: None };
                    (a, [w[j][0] as f32, w[j][1] as f32, w[j][2] as f32])
                })
                .collect()
        };
        let e_before = error(&grid, &dict, &unmoved, &b);
        let out = aim_texel(&grid, &halves, &dict, &flags, &b, &start, 4, 1e-6, &OPTS)
            .expect("the sharp lobe moves");
        let e_after = error(&grid, &dict, &out, &b);
        assert!(e_after < 0.02 * e_before, "error {e_after} from {e_before} of {energy}");
        let step = lattice_step(&OPTS);
        let normals: Vec<Vec3> = out
            .iter()
            .filter(|(a, _)| a.lattice.is_some())
            .map(|(a, _)| a.lobe(&dict, step).frame.z)
            .collect();
        for n in [n1, n2] {
            let nearest = normals.iter().map(|&m| angle_deg(n, m)).fold(f32::INFINITY, f32::min);
            assert!(nearest < 0.5, "true normal {n}: nearest aimed lobe {nearest} degrees away");
        }
        // The Lambertian lobe is kept, unmoved.
        assert!(out.iter().any(|(a, _)| *a == AimedLobe { source: 1, lattice: None }));
    }

    #[test]
    fn a_texel_without_sharp_lobes_is_left_alone() {
        let grid = ubo_grid();
        let halves = half_vectors(&grid);
        let lambert = Lobe::with_tilt(LobeModel::Lambertian, [0.0; 3], 0.0, 0.0);
        let dict = DictTable::new(&grid, vec![lambert]);
        let flags = sharp_lobes(&dict, &halves);
        let b = texel(&grid, &[(lambert, [0.3, 0.2, 0.1])]);
        let out =
            aim_texel(&grid, &halves, &dict, &flags, &b, &[(0, [0.3, 0.2, 0.1])], 4, 0.0, &OPTS);
        assert!(out.is_none());
    }
}
