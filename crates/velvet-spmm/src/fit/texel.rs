//! Per-texel lobe selection over a cluster's dictionary, alone or jointly with the cluster's
//! residual basis.
//!
//! A texel's ABRDF `b` (pair-major RGB, `V` values) is approximated by `D w` with `D` the
//! dictionary's `3 L` columns (lobe `j` in channel `ch`: its values over the grid in that
//! channel, zero in the others) and non-negative weights `w`. Alone, the error is
//! `|b - D w|^2`. Jointly with the cluster's residual basis (mean `m`, components `U`, their
//! Gram `H = U^T U`), the residual coefficients `a` are free and least squares:
//!
//! ```text
//! min_a |b - m - D w - U a|^2 = |P (b - m - D w)|^2,   P = I - U H^-1 U^T
//! ```
//!
//! a non-negative least-squares problem in `w` with Gram `D^T P D = D^T D - C H^-1 C^T`
//! (`C = D^T U`) and right-hand side `D^T P (b - m) = D^T (b - m) - C H^-1 U^T (b - m)`, over at
//! most `3 x max_lobes` unknowns. Lobes are chosen greedily (the best few by correlation with the
//! residual each tried with a full NNLS), then improved by swaps.

use crate::fit::residual::ResidualBasis;
use crate::fit::{DictTable, TexelLobes, linalg};

/// A cluster's dictionary against its residual basis: the terms of the projected Gram form.
#[derive(Clone, Debug)]
pub(crate) struct JointTerms {
    k: usize,
    /// `C H^-1`, `3 L x k`.
    cross_h: Vec<f64>,
    /// `D^T m`, `3 L`.
    dm: Vec<f64>,
    /// `H^-1`, `k x k`.
    h_inv: Vec<f64>,
    /// The projected Gram matrix `D^T P D`, `3 L x 3 L`.
    a: Vec<f64>,
}

impl JointTerms {
    /// The terms of `dict` against `basis`; `None` when the basis' Gram matrix is singular.
    pub fn new(dict: &DictTable, basis: &ResidualBasis) -> Option<JointTerms> {
        let (l, k) = (dict.len(), basis.k);
        let vpt = basis.mean.len();
        let mut h_inv = vec![0f64; k * k];
        for q in 0..k {
            let mut g = basis.gram().to_vec();
            let mut e = vec![0f64; k];
            e[q] = 1.0;
            if !linalg::cholesky_solve(&mut g, k, &mut e) {
                return None;
            }
            for (r, x) in e.into_iter().enumerate() {
                h_inv[r * k + q] = x;
            }
        }
        // C and D^T m accumulate over the pairs in blocks of f32 sums, added in f64.
        let mut cross = vec![0f64; 3 * l * k];
        let mut dm = vec![0f64; 3 * l];
        let pairs = vpt / 3;
        let mut acc_c = vec![0f32; 3 * l * k];
        let mut acc_m = vec![0f32; 3 * l];
        for block in (0..pairs).step_by(128) {
            acc_c.fill(0.0);
            acc_m.fill(0.0);
            for p in block..(block + 128).min(pairs) {
                let row = &dict.cols[p * l..(p + 1) * l];
                for ch in 0..3 {
                    let i = 3 * p + ch;
                    let m = basis.mean[i];
                    for (j, &d) in row.iter().enumerate() {
                        acc_m[j * 3 + ch] += d * m;
                        for q in 0..k {
                            acc_c[(j * 3 + ch) * k + q] += d * basis.comps[q * vpt + i];
                        }
                    }
                }
            }
            for (o, &a) in cross.iter_mut().zip(&acc_c) {
                *o += a as f64;
            }
            for (o, &a) in dm.iter_mut().zip(&acc_m) {
                *o += a as f64;
            }
        }
        let mut cross_h = vec![0f64; 3 * l * k];
        for x in 0..3 * l {
            for q in 0..k {
                cross_h[x * k + q] = (0..k).map(|r| cross[x * k + r] * h_inv[r * k + q]).sum();
            }
        }
        let n = 3 * l;
        let mut a = vec![0f64; n * n];
        for x in 0..n {
            for y in 0..=x {
                let g = if x % 3 == y % 3 { dict.gram[(x / 3) * l + y / 3] } else { 0.0 };
                let (u, v) = (&cross_h[x * k..(x + 1) * k], &cross[y * k..(y + 1) * k]);
                let v = g - u.iter().zip(v).map(|(p, q)| p * q).sum::<f64>();
                a[x * n + y] = v;
                a[y * n + x] = v;
            }
        }
        Some(JointTerms { k, cross_h, dm, h_inv, a })
    }
}

/// One texel's selection problem: right-hand side, constant and Gram entries.
struct Problem<'a> {
    dict: &'a DictTable,
    joint: Option<&'a JointTerms>,
    /// Right-hand side per column `j * 3 + ch`.
    r: Vec<f64>,
    /// The error with no lobe: `|b|^2` alone, `|P (b - m)|^2` jointly.
    e0: f64,
}

impl Problem<'_> {
    /// Gram entry of columns `x = j * 3 + ch` and `y = i * 3 + ch'`.
    fn a(&self, x: usize, y: usize) -> f64 {
        let l = self.dict.len();
        match self.joint {
            None if x % 3 == y % 3 => self.dict.gram[(x / 3) * l + y / 3],
            None => 0.0,
            Some(jt) => jt.a[x * 3 * l + y],
        }
    }

    /// NNLS over the three channel columns of every lobe in `set`: the error and the weights.
    /// Alone the channels decouple (three NNLS of `|set|` unknowns); jointly they do not.
    fn solve(&self, set: &[usize]) -> (f64, Vec<[f64; 3]>) {
        let n = set.len();
        let mut w = vec![[0f64; 3]; n];
        if self.joint.is_none() {
            let l = self.dict.len();
            let mut g = vec![0f64; n * n];
            for (a, &i) in set.iter().enumerate() {
                for (b, &j) in set.iter().enumerate() {
                    g[a * n + b] = self.dict.gram[i * l + j];
                }
            }
            let mut loss = self.e0;
            for ch in 0..3 {
                let c: Vec<f64> = set.iter().map(|&j| self.r[3 * j + ch]).collect();
                let wc = linalg::nnls_gram(&g, &c, n);
                loss += 2.0 * linalg::gram_objective(&g, &c, n, &wc);
                for (k, &x) in wc.iter().enumerate() {
                    w[k][ch] = x;
                }
            }
            return (loss.max(0.0), w);
        }
        let cols: Vec<usize> = set.iter().flat_map(|&j| [3 * j, 3 * j + 1, 3 * j + 2]).collect();
        let m = cols.len();
        let mut g = vec![0f64; m * m];
        for (a, &x) in cols.iter().enumerate() {
            for (b, &y) in cols.iter().enumerate().take(a + 1) {
                let v = self.a(x, y);
                g[a * m + b] = v;
                g[b * m + a] = v;
            }
        }
        let c: Vec<f64> = cols.iter().map(|&x| self.r[x]).collect();
        let wv = linalg::nnls_gram(&g, &c, m);
        let loss = (self.e0 + 2.0 * linalg::gram_objective(&g, &c, m, &wv)).max(0.0);
        for (k, x) in wv.chunks_exact(3).enumerate() {
            w[k] = [x[0], x[1], x[2]];
        }
        (loss, w)
    }

    /// The unchosen lobes ranked by how much each could lower the error of the lobes `set`
    /// with weights `w` (`sum_ch max(0, rho)^2 / A_xx` with `rho = r - A w`), best first.
    fn ranked(&self, set: &[usize], w: &[[f64; 3]], usable: &[bool]) -> Vec<usize> {
        let l = self.dict.len();
        let mut scored: Vec<(f64, usize)> = Vec::with_capacity(l);
        for j in 0..l {
            if set.contains(&j) || !usable[j] {
                continue;
            }
            let mut s = 0.0;
            for ch in 0..3 {
                let x = 3 * j + ch;
                let axx = self.a(x, x);
                if axx <= 0.0 {
                    continue;
                }
                let mut rho = self.r[x];
                for (i, wi) in set.iter().zip(w) {
                    for (ch2, &wv) in wi.iter().enumerate() {
                        if wv != 0.0 {
                            rho -= self.a(x, 3 * i + ch2) * wv;
                        }
                    }
                }
                s += rho.max(0.0).powi(2) / axx;
            }
            if s > 0.0 {
                scored.push((s, j));
            }
        }
        scored.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
        scored.into_iter().map(|x| x.1).collect()
    }
}

/// Greedy non-negative selection of at most `max_lobes` lobes of `dict` for the texel ABRDF
/// `b`, alone (`joint = None`) or jointly with the residual basis `basis` whose terms are
/// `joint`. Adding a lobe must lower the error by at least `min_gain` of the texel's energy.
/// No weight exceeds `max_weight` (the largest the texel precision stores): a choice that
/// needs more, such as a lobe whose values over the grid are tiny, is passed over, since
/// clamping its weight afterwards would leave the texel far from its fit.
pub(crate) fn fit_texel(
    dict: &DictTable,
    basis_terms: Option<(&ResidualBasis, &JointTerms)>,
    b: &[f32],
    max_lobes: usize,
    min_gain: f64,
    max_weight: f64,
) -> TexelLobes {
    let l = dict.len();
    if l == 0 {
        return Vec::new();
    }
    let energy = linalg::dot_f32(b, b);
    let c = dict.correlate(b);
    let problem = match basis_terms {
        None => Problem { dict, joint: None, r: c, e0: energy },
        Some((basis, jt)) => {
            let vpt = basis.mean.len();
            let k = jt.k;
            let bm: Vec<f32> = b.iter().zip(&basis.mean).map(|(x, m)| x - m).collect();
            let beta: Vec<f64> = (0..k)
                .map(|q| linalg::dot_f32(&basis.comps[q * vpt..(q + 1) * vpt], &bm))
                .collect();
            let r: Vec<f64> = (0..3 * l)
                .map(|x| {
                    let proj: f64 = (0..k).map(|q| jt.cross_h[x * k + q] * beta[q]).sum();
                    c[x] - jt.dm[x] - proj
                })
                .collect();
            let mut bhb = 0.0;
            for q in 0..k {
                for s in 0..k {
                    bhb += beta[q] * jt.h_inv[q * k + s] * beta[s];
                }
            }
            let e0 = (linalg::dot_f32(&bm, &bm) - bhb).max(0.0);
            Problem { dict, joint: Some(jt), r, e0 }
        }
    };
    let mut usable: Vec<bool> = (0..l).map(|j| dict.gram[j * l + j] > 0.0).collect();
    let fits = |w: &[[f64; 3]]| w.iter().flatten().all(|&x| x <= max_weight);
    let mut set: Vec<usize> = Vec::new();
    let mut w: Vec<[f64; 3]> = Vec::new();
    let mut loss = problem.e0;
    // Candidates tried per step and per swap.
    const TRIES: usize = 3;
    while set.len() < max_lobes.min(l) {
        let mut best: Option<(f64, Vec<usize>, Vec<[f64; 3]>)> = None;
        let mut tried = 0;
        for j in problem.ranked(&set, &w, &usable) {
            if tried == TRIES {
                break;
            }
            let mut trial = set.clone();
            trial.push(j);
            let (tl, tw) = problem.solve(&trial);
            if !fits(&tw) {
                usable[j] = false;
                continue;
            }
            tried += 1;
            if best.as_ref().is_none_or(|b| tl < b.0) {
                best = Some((tl, trial, tw));
            }
        }
        let Some((tl, trial, tw)) = best else { break };
        if loss - tl < min_gain * energy || tl >= loss {
            break;
        }
        loss = tl;
        set.clear();
        w.clear();
        for (i, wi) in trial.into_iter().zip(tw) {
            if wi.iter().any(|&x| x > 0.0) {
                set.push(i);
                w.push(wi);
            }
        }
    }
    // Swaps: replace each chosen lobe in turn by one of the best-ranked others against the
    // rest when that lowers the error (greedy selection can lock in an early lobe that later
    // ones make redundant).
    for k in 0..set.len() {
        let rest: Vec<usize> = set.iter().enumerate().filter(|e| e.0 != k).map(|e| *e.1).collect();
        let rest_w: Vec<[f64; 3]> =
            w.iter().enumerate().filter(|e| e.0 != k).map(|e| *e.1).collect();
        let ranked = problem.ranked(&rest, &rest_w, &usable);
        let mut best: Option<(f64, Vec<usize>, Vec<[f64; 3]>)> = None;
        for &j in ranked.iter().filter(|&&j| j != set[k]).take(TRIES) {
            let mut trial = set.clone();
            trial[k] = j;
            let (tl, tw) = problem.solve(&trial);
            if fits(&tw) && tl < best.as_ref().map_or(loss, |b| b.0) - 1e-9 * energy {
                best = Some((tl, trial, tw));
            }
        }
        if let Some((tl, trial, tw)) = best {
            loss = tl;
            set = trial;
            w = tw;
        }
    }
    set.iter()
        .zip(&w)
        .filter(|(_, wi)| wi.iter().any(|&x| x > 0.0))
        .map(|(&i, wi)| (i as u16, [wi[0] as f32, wi[1] as f32, wi[2] as f32]))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fit::candidates::Grid;
    use crate::model::test_models::small_sampling;
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64Mcg;
    use velvet_brdf::{Lobe, LobeModel};

    fn dictionary() -> DictTable {
        let grid = Grid::new(&small_sampling(9, 0.2), &small_sampling(8, 0.7));
        let lobes = vec![
            Lobe::with_tilt(LobeModel::Lambertian, [0.0; 3], 0.1, 0.3),
            Lobe::with_tilt(LobeModel::BlinnPhong, [20.0, 0.0, 0.0], 0.2, 1.0),
            Lobe::with_tilt(LobeModel::Ward, [0.2, 0.3, 0.0], 0.3, 2.0),
            Lobe::with_tilt(LobeModel::CookTorrance, [0.3, 0.4, 0.0], 0.15, 4.0),
            Lobe::with_tilt(LobeModel::OrenNayar, [0.5, 0.0, 0.0], 0.25, 5.0),
            Lobe::with_tilt(LobeModel::AshikhminShirley, [30.0, 80.0, 0.1], 0.05, 3.0),
        ];
        DictTable::new(&grid, lobes)
    }

    /// `sum_j w_j[ch] d_j` over the grid, pair-major RGB.
    fn analytic(dict: &DictTable, lobes: &[(u16, [f32; 3])]) -> Vec<f64> {
        let (l, pairs) = (dict.len(), dict.cols.len() / dict.len());
        let mut out = vec![0f64; pairs * 3];
        for &(j, w) in lobes {
            for p in 0..pairs {
                for ch in 0..3 {
                    out[p * 3 + ch] += w[ch] as f64 * dict.cols[p * l + j as usize] as f64;
                }
            }
        }
        out
    }

    /// Least squares `min_a |e - sum_q a_q u_q|^2` by Gaussian elimination with partial
    /// pivoting on the normal equations; returns the squared error.
    fn ls_error(e: &[f64], comps: &[Vec<f64>]) -> f64 {
        let k = comps.len();
        let mut m = vec![vec![0f64; k + 1]; k];
        for a in 0..k {
            for b in 0..k {
                m[a][b] = comps[a].iter().zip(&comps[b]).map(|(x, y)| x * y).sum();
            }
            m[a][k] = comps[a].iter().zip(e).map(|(x, y)| x * y).sum();
        }
        for col in 0..k {
            let piv =
                (col..k).max_by(|&x, &y| m[x][col].abs().total_cmp(&m[y][col].abs())).unwrap();
            m.swap(col, piv);
            for r in 0..k {
                if r != col {
                    let f = m[r][col] / m[col][col];
                    for c in col..=k {
                        m[r][c] -= f * m[col][c];
                    }
                }
            }
        }
        let a: Vec<f64> = (0..k).map(|r| m[r][k] / m[r][r]).collect();
        e.iter()
            .enumerate()
            .map(|(i, &x)| x - (0..k).map(|q| a[q] * comps[q][i]).sum::<f64>())
            .map(|d| d * d)
            .sum()
    }

    #[test]
    fn joint_fit_recovers_lobes_plus_residual_exactly() {
        let dict = dictionary();
        let vpt = dict.cols.len() / dict.len() * 3;
        let mut rng = Pcg64Mcg::seed_from_u64(7);
        let mean: Vec<f32> = (0..vpt).map(|_| rng.random_range(-0.02f32..0.02)).collect();
        // Components that overlap the lobes (a smooth function of the lobe columns plus noise),
        // so fitting the lobes alone first puts part of U a into the lobe weights.
        let comps: Vec<f32> = (0..2 * vpt)
            .map(|i| {
                let (q, v) = (i / vpt, i % vpt);
                let d = dict.cols[(v / 3) * dict.len() + 1 + q];
                0.05 * d + rng.random_range(-0.01f32..0.01)
            })
            .collect();
        let basis = ResidualBasis::new(mean.clone(), comps.clone(), 2);
        let truth = [(2u16, [0.3f32, 0.2, 0.1]), (4u16, [0.5, 0.6, 0.4])];
        let coef = [1.5f64, -0.8];
        let lobes_part = analytic(&dict, &truth);
        let b: Vec<f32> = (0..vpt)
            .map(|i| {
                let r =
                    mean[i] as f64 + coef[0] * comps[i] as f64 + coef[1] * comps[vpt + i] as f64;
                (lobes_part[i] + r) as f32
            })
            .collect();
        let energy: f64 = b.iter().map(|&x| (x as f64).powi(2)).sum();
        let us: Vec<Vec<f64>> = (0..2)
            .map(|q| comps[q * vpt..(q + 1) * vpt].iter().map(|&x| x as f64).collect())
            .collect();
        let error_of = |lobes: &[(u16, [f32; 3])]| {
            let a = analytic(&dict, lobes);
            let e: Vec<f64> = (0..vpt).map(|i| b[i] as f64 - a[i] - mean[i] as f64).collect();
            ls_error(&e, &us)
        };
        let jt = JointTerms::new(&dict, &basis).expect("regular basis");
        let joint = fit_texel(&dict, Some((&basis, &jt)), &b, 2, 0.0, f64::MAX);
        let alone = fit_texel(&dict, None, &b, 2, 0.0, f64::MAX);
        let (ej, ea) = (error_of(&joint), error_of(&alone));
        assert!(ej < 1e-9 * energy, "joint error {ej} of energy {energy}: {joint:?}");
        assert!(ea > 1e3 * ej.max(1e-12 * energy), "alone {ea} vs joint {ej}");
        let mut idx: Vec<u16> = joint.iter().map(|x| x.0).collect();
        idx.sort();
        assert_eq!(idx, [2, 4]);
        for (j, w) in &joint {
            let t = truth.iter().find(|x| x.0 == *j).unwrap().1;
            for ch in 0..3 {
                assert!((w[ch] - t[ch]).abs() < 1e-3, "lobe {j}: {w:?} vs {t:?}");
            }
        }
    }

    /// Exact NNLS of at most two unknowns in Gram form by enumerating the active sets; returns
    /// the objective `1/2 w^T G w - c^T w`.
    fn nnls2(g: &[[f64; 2]; 2], c: &[f64; 2], n: usize) -> f64 {
        let obj = |w: [f64; 2]| {
            0.5 * (g[0][0] * w[0] * w[0] + 2.0 * g[0][1] * w[0] * w[1] + g[1][1] * w[1] * w[1])
                - c[0] * w[0]
                - c[1] * w[1]
        };
        let mut best = 0.0f64;
        for i in 0..n {
            let mut w = [0.0; 2];
            w[i] = (c[i] / g[i][i]).max(0.0);
            best = best.min(obj(w));
        }
        if n == 2 {
            let det = g[0][0] * g[1][1] - g[0][1] * g[0][1];
            let w =
                [(c[0] * g[1][1] - c[1] * g[0][1]) / det, (c[1] * g[0][0] - c[0] * g[0][1]) / det];
            if w[0] >= 0.0 && w[1] >= 0.0 {
                best = best.min(obj(w));
            }
        }
        best
    }

    #[test]
    fn selection_alone_finds_the_best_pair_of_lobes() {
        let dict = dictionary();
        let (l, pairs) = (dict.len(), dict.cols.len() / dict.len());
        let mut rng = Pcg64Mcg::seed_from_u64(3);
        for trial in 0..8 {
            // Two lobes plus zero-mean noise.
            let (j1, j2) = (trial % l, (trial * 7 + 3) % l);
            let w1: [f32; 3] = std::array::from_fn(|_| rng.random_range(0.1..1.0));
            let w2: [f32; 3] = std::array::from_fn(|_| rng.random_range(0.1..1.0));
            let mut b = vec![0f32; pairs * 3];
            for p in 0..pairs {
                for ch in 0..3 {
                    b[p * 3 + ch] = w1[ch] * dict.cols[p * l + j1]
                        + w2[ch] * dict.cols[p * l + j2]
                        + rng.random_range(-0.02..0.02);
                }
            }
            // Brute force over every support of one or two lobes.
            let bb: f64 = b.iter().map(|&x| (x as f64).powi(2)).sum();
            let c = dict.correlate(&b);
            let mut best = bb;
            for a in 0..l {
                for z in a..l {
                    let set = if a == z { vec![a] } else { vec![a, z] };
                    let n = set.len();
                    let mut g = [[0.0; 2]; 2];
                    for (r, &i) in set.iter().enumerate() {
                        for (s, &j) in set.iter().enumerate() {
                            g[r][s] = dict.gram[i * l + j];
                        }
                    }
                    let mut err = bb;
                    for ch in 0..3 {
                        let mut cc = [0.0; 2];
                        for (r, &i) in set.iter().enumerate() {
                            cc[r] = c[i * 3 + ch];
                        }
                        err += 2.0 * nnls2(&g, &cc, n);
                    }
                    best = best.min(err);
                }
            }
            let lobes = fit_texel(&dict, None, &b, 2, 0.0, f64::MAX);
            let a = analytic(&dict, &lobes);
            let err: f64 = b.iter().zip(&a).map(|(&x, &y)| (x as f64 - y).powi(2)).sum();
            // Equal up to the f32 rounding of the columns and weights (relative to the energy).
            assert!(err <= best + 1e-6 * bb, "trial {trial}: {err} vs best {best} of {bb}");
        }
    }

    #[test]
    fn no_weight_exceeds_the_cap() {
        let dict = dictionary();
        let (l, pairs) = (dict.len(), dict.cols.len() / dict.len());
        // Lobe 5 at weight 3 and lobe 1 at weight 1.
        let mut b = vec![0f32; pairs * 3];
        for p in 0..pairs {
            for ch in 0..3 {
                b[p * 3 + ch] = 3.0 * dict.cols[p * l + 5] + dict.cols[p * l + 1];
            }
        }
        let cap = 2.0;
        let free = fit_texel(&dict, None, &b, 3, 0.0, f64::MAX);
        assert!(free.iter().flat_map(|x| x.1).any(|w| w > cap as f32), "{free:?}");
        let capped = fit_texel(&dict, None, &b, 3, 0.0, cap);
        assert!(capped.iter().flat_map(|x| x.1).all(|w| w <= cap as f32), "{capped:?}");
        // No worse than the best single lobe whose NNLS weights stay within the cap (brute
        // force): the first step takes it, later steps only lower the error.
        let err = |lobes: &[(u16, [f32; 3])]| -> f64 {
            let a = analytic(&dict, lobes);
            b.iter().zip(&a).map(|(&x, &y)| (x as f64 - y).powi(2)).sum()
        };
        let c = dict.correlate(&b);
        let best_single = (0..l)
            .filter_map(|j| {
                let g = dict.gram[j * l + j];
                let w: [f32; 3] = std::array::from_fn(|ch| (c[3 * j + ch] / g).max(0.0) as f32);
                w.iter().all(|&x| x as f64 <= cap).then(|| err(&[(j as u16, w)]))
            })
            .fold(err(&[]), f64::min);
        assert!(best_single < err(&[]), "some single lobe fits within the cap");
        assert!(err(&capped) <= best_single * (1.0 + 1e-5), "{capped:?}");
        // Jointly with a residual basis too.
        let vpt = pairs * 3;
        let mut rng = Pcg64Mcg::seed_from_u64(9);
        let comp: Vec<f32> = (0..vpt).map(|_| rng.random_range(-1.0..1.0)).collect();
        let norm = comp.iter().map(|x| x * x).sum::<f32>().sqrt();
        let basis = ResidualBasis::new(vec![0.0; vpt], comp.iter().map(|x| x / norm).collect(), 1);
        let jt = JointTerms::new(&dict, &basis).expect("terms");
        let joint = fit_texel(&dict, Some((&basis, &jt)), &b, 3, 0.0, 2.0);
        assert!(!joint.is_empty());
        assert!(joint.iter().flat_map(|x| x.1).all(|w| w <= 2.0), "{joint:?}");
    }
}
