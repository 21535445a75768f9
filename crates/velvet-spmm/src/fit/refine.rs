//! The full sparse fit of one representative texel: BLasso over the candidate dictionary, then
//! continuous refinement of each selected lobe (parameters and normal) by Nelder-Mead with the
//! non-negative weights of all lobes re-solved at every evaluation (variable projection), and a
//! search over the other families for the strongest lobes.
//!
//! The target is one channel over the captured grid (the fitter passes luminance).

use glam::Vec3;
use velvet_brdf::{Frame, Lobe, LobeModel};

use crate::fit::blasso::{BlassoOptions, DenseGram, blasso};
use crate::fit::candidates::{Candidates, Grid, LobeBounds};
use crate::fit::linalg::{gram_objective, nnls_gram};

/// Settings of one representative fit.
#[derive(Clone, Copy, Debug)]
pub struct RefineOptions {
    /// BLasso step as a fraction of the target's norm.
    pub step: f64,
    /// BLasso stops once lambda falls to this fraction of its initial value.
    pub lambda_ratio: f64,
    /// Most lobes BLasso may select.
    pub max_lobes: usize,
    /// Nelder-Mead evaluations per lobe and sweep.
    pub evals: usize,
    /// Refinement sweeps over the selected lobes.
    pub sweeps: usize,
    /// How many of the strongest lobes also try every other family.
    pub family_search: usize,
}

/// Minimise `f` over R^d by Nelder-Mead (Lagarias et al., SIAM J. Optim. 9(1), 1998: standard
/// coefficients 1, 2, 1/2, 1/2) from `x0` with initial steps `step`, at most `max_evals`
/// evaluations, restarted once from the best point with steps / 4. Returns the best point and
/// value.
pub fn nelder_mead(
    f: &mut dyn FnMut(&[f64]) -> f64,
    x0: &[f64],
    step: &[f64],
    max_evals: usize,
) -> (Vec<f64>, f64) {
    let d = x0.len();
    let mut best = (x0.to_vec(), f(x0));
    if d == 0 {
        return best;
    }
    let mut evals = 1usize;
    for round in 0..2 {
        let scale = if round == 0 { 1.0 } else { 0.25 };
        let budget = if round == 0 { max_evals * 2 / 3 } else { max_evals };
        let mut simplex: Vec<(Vec<f64>, f64)> = vec![best.clone()];
        for i in 0..d {
            let mut x = best.0.clone();
            x[i] += step[i] * scale;
            let v = f(&x);
            evals += 1;
            simplex.push((x, v));
        }
        while evals < budget {
            simplex.sort_by(|a, b| a.1.total_cmp(&b.1));
            let (lo, hi) = (simplex[0].1, simplex[d].1);
            if (hi - lo).abs() <= 1e-13 * lo.abs() + 1e-300 {
                break;
            }
            let mut centroid = vec![0.0; d];
            for (x, _) in &simplex[..d] {
                for i in 0..d {
                    centroid[i] += x[i] / d as f64;
                }
            }
            let worst = simplex[d].0.clone();
            let along = |t: f64| -> Vec<f64> {
                (0..d).map(|i| centroid[i] + t * (worst[i] - centroid[i])).collect()
            };
            let xr = along(-1.0);
            let fr = f(&xr);
            evals += 1;
            if fr < simplex[0].1 {
                let xe = along(-2.0);
                let fe = f(&xe);
                evals += 1;
                simplex[d] = if fe < fr { (xe, fe) } else { (xr, fr) };
            } else if fr < simplex[d - 1].1 {
                simplex[d] = (xr, fr);
            } else {
                let (xc, fc) = if fr < simplex[d].1 {
                    let xc = along(-0.5);
                    let fc = f(&xc);
                    (xc, fc)
                } else {
                    let xc = along(0.5);
                    let fc = f(&xc);
                    (xc, fc)
                };
                evals += 1;
                if fc < fr.min(simplex[d].1) {
                    simplex[d] = (xc, fc);
                } else {
                    let x0 = simplex[0].0.clone();
                    for s in simplex.iter_mut().skip(1) {
                        for i in 0..d {
                            s.0[i] = x0[i] + 0.5 * (s.0[i] - x0[i]);
                        }
                        s.1 = f(&s.0);
                        evals += 1;
                    }
                }
            }
        }
        simplex.sort_by(|a, b| a.1.total_cmp(&b.1));
        if simplex[0].1 < best.1 {
            best = simplex[0].clone();
        }
    }
    best
}

/// A lobe's continuous unknowns: its parameters (log scale where the range spans a decade or
/// more, else linear, clamped to the fit's [`LobeBounds`]) and two offsets of its normal along
/// the tangents of the starting frame.
#[derive(Clone, Copy, Debug)]
struct LobeCoords {
    model: LobeModel,
    n0: Vec3,
    t1: Vec3,
    t2: Vec3,
    ranges: [(f32, f32); 3],
}

impl LobeCoords {
    fn new(lobe: &Lobe, bounds: &LobeBounds) -> LobeCoords {
        LobeCoords {
            model: lobe.model,
            n0: lobe.frame.z,
            t1: lobe.frame.x,
            t2: lobe.frame.y,
            ranges: [0, 1, 2].map(|i| bounds.range(lobe.model, i)),
        }
    }

    fn is_log(&self, i: usize) -> bool {
        let (lo, hi) = self.ranges[i];
        lo > 0.0 && hi >= 10.0 * lo
    }

    fn dims(&self) -> usize {
        self.model.param_count() + 2
    }

    fn encode(&self, lobe: &Lobe) -> (Vec<f64>, Vec<f64>) {
        let pc = self.model.param_count();
        let mut x = Vec::with_capacity(pc + 2);
        let mut step = Vec::with_capacity(pc + 2);
        for i in 0..pc {
            let (lo, hi) = self.ranges[i];
            let p = lobe.params[i].clamp(lo, hi);
            if self.is_log(i) {
                x.push((p as f64).ln());
                step.push(0.3);
            } else {
                x.push(p as f64);
                step.push(0.1 * (hi - lo) as f64);
            }
        }
        x.extend([0.0, 0.0]);
        step.extend([0.06, 0.06]);
        (x, step)
    }

    fn decode(&self, x: &[f64]) -> Lobe {
        let pc = self.model.param_count();
        let mut params = [0f32; 3];
        for i in 0..pc {
            let (lo, hi) = self.ranges[i];
            let v = if self.is_log(i) { x[i].clamp(-80.0, 80.0).exp() } else { x[i] };
            params[i] = (v as f32).clamp(lo, hi);
        }
        let mut n = self.n0 + self.t1 * x[pc] as f32 + self.t2 * x[pc + 1] as f32;
        // Keep the normal at least 5 degrees above the texel's horizon.
        if n.normalize_or(Vec3::Z).z < 0.087 {
            let h = Vec3::new(n.x, n.y, 0.0).normalize_or(Vec3::X);
            n = h * 0.996 + Vec3::Z * 0.087;
        }
        Lobe { model: self.model, params, frame: Frame::from_normal(n) }
    }
}

/// The fit of one target over a set of lobes: their columns and the Gram form of the
/// least-squares problem (Gram entries and correlations cached, so trying a new lobe `j` costs
/// one column and its dot products).
struct Fit<'a> {
    grid: &'a Grid,
    y: &'a [f32],
    yy: f64,
    lobes: Vec<Lobe>,
    cols: Vec<Vec<f32>>,
    /// `cols[i] . cols[j]`, `n x n`.
    gram: Vec<f64>,
    /// `cols[i] . y`.
    corr: Vec<f64>,
}

fn dot(a: &[f32], b: &[f32]) -> f64 {
    // Blocks of f32 products summed in f64: accurate and vectorisable.
    a.chunks(256)
        .zip(b.chunks(256))
        .map(|(x, y)| x.iter().zip(y).map(|(p, q)| p * q).sum::<f32>() as f64)
        .sum()
}

impl<'a> Fit<'a> {
    fn new(grid: &'a Grid, y: &'a [f32], lobes: Vec<Lobe>, cols: Vec<Vec<f32>>) -> Fit<'a> {
        let n = cols.len();
        let mut fit =
            Fit { grid, y, yy: dot(y, y), lobes, cols, gram: vec![0.0; n * n], corr: vec![0.0; n] };
        for j in 0..n {
            fit.update_products(j);
        }
        fit
    }

    fn len(&self) -> usize {
        self.cols.len()
    }

    /// Recompute the cached products of column `j`.
    fn update_products(&mut self, j: usize) {
        let n = self.len();
        self.corr[j] = dot(&self.cols[j], self.y);
        for i in 0..n {
            let v = dot(&self.cols[i], &self.cols[j]);
            self.gram[i * n + j] = v;
            self.gram[j * n + i] = v;
        }
    }

    /// Set lobe `j` (and its column).
    fn set(&mut self, j: usize, lobe: Lobe, col: Vec<f32>) {
        self.lobes[j] = lobe;
        self.cols[j] = col;
        self.update_products(j);
    }

    /// Least-squares loss `|y - X w|^2` with NNLS weights, and the weights.
    fn loss(&self) -> (f64, Vec<f64>) {
        let n = self.len();
        let w = nnls_gram(&self.gram, &self.corr, n);
        ((self.yy + 2.0 * gram_objective(&self.gram, &self.corr, n, &w)).max(0.0), w)
    }

    /// Loss with lobe `j` replaced by `lobe` (whose column goes to `buf`).
    fn loss_with(&self, j: usize, lobe: &Lobe, buf: &mut Vec<f32>) -> f64 {
        let n = self.len();
        buf.resize(self.grid.pairs(), 0.0);
        self.grid.column(lobe, buf);
        let mut g = self.gram.clone();
        let mut c = self.corr.clone();
        c[j] = dot(buf, self.y);
        for i in 0..n {
            let v = if i == j { dot(buf, buf) } else { dot(&self.cols[i], buf) };
            g[i * n + j] = v;
            g[j * n + i] = v;
        }
        let w = nnls_gram(&g, &c, n);
        (self.yy + 2.0 * gram_objective(&g, &c, n, &w)).max(0.0)
    }

    /// Refine lobe `j` by Nelder-Mead from `start` within `bounds`; replaces it when the loss
    /// improves. Returns the loss after.
    fn refine(
        &mut self,
        j: usize,
        start: Lobe,
        evals: usize,
        current: f64,
        bounds: &LobeBounds,
    ) -> f64 {
        let coords = LobeCoords::new(&start, bounds);
        let (x0, step) = coords.encode(&start);
        let mut buf = Vec::new();
        let mut f = |x: &[f64]| self.loss_with(j, &coords.decode(x), &mut buf);
        let (x, v) = nelder_mead(&mut f, &x0, &step, evals.max(4 * coords.dims()));
        if v < current {
            let lobe = coords.decode(&x);
            let mut col = vec![0f32; self.grid.pairs()];
            self.grid.column(&lobe, &mut col);
            self.set(j, lobe, col);
            v
        } else {
            current
        }
    }
}

/// Fit `y` (one channel over the whole grid, pair order) with at most `opts.max_lobes` lobes:
/// BLasso and the family search's correlations on the candidates' pair subset, refinement on
/// every pair (sharp specular lobes are seen at few pairs). Returns the lobes
/// with their least-squares non-negative weights (lobes of weight 0 dropped), strongest first.
pub fn fit_representative(
    grid: &Grid,
    cand: &Candidates,
    y: &[f32],
    opts: &RefineOptions,
) -> Vec<(Lobe, f64)> {
    let yy = dot(y, y);
    if yy <= 0.0 || cand.is_empty() {
        return Vec::new();
    }
    // BLasso runs on the candidates' pair subset: scale its step to the target there.
    let ys = cand.restrict(y);
    let c = cand.correlate(&ys);
    let yy_sub = dot(&ys, &ys);
    let bopts = BlassoOptions {
        step: opts.step * yy_sub.sqrt(),
        lambda_min: 0.0,
        max_active: opts.max_lobes,
        max_steps: 50_000,
        // Well above the rounding of the f32 Gram rows, well below the last gains (e^2 / 2).
        xi: 1e-4 * (opts.step * opts.step * yy_sub),
    };
    // lambda_min is relative to lambda_0 = the first step's gain / e, about max(c).
    let lambda0 = c.iter().cloned().fold(0.0, f64::max);
    let bopts = BlassoOptions { lambda_min: opts.lambda_ratio * lambda0, ..bopts };
    let path = blasso(&mut DenseGram { gram: &cand.gram, p: cand.len() }, &c, &bopts);

    let mut chosen: Vec<(usize, f64)> = path.active.iter().map(|&j| (j, path.coef[j])).collect();
    chosen.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
    let full_column = |lobe: &Lobe| {
        let mut col = vec![0f32; grid.pairs()];
        grid.column(lobe, &mut col);
        col
    };
    let mut fit = Fit::new(
        grid,
        y,
        chosen.iter().map(|&(j, _)| cand.lobes[j]).collect(),
        chosen.iter().map(|&(j, _)| full_column(&cand.lobes[j])).collect(),
    );
    let (mut loss, _) = fit.loss();
    for _sweep in 0..opts.sweeps {
        for j in 0..fit.lobes.len() {
            loss = fit.refine(j, fit.lobes[j], opts.evals, loss, &cand.bounds);
        }
    }
    // Family search: for the strongest lobes, start from the best candidate of every other
    // family for the target with that lobe removed, and keep whichever refines better.
    let (_, w) = fit.loss();
    let mut order: Vec<usize> = (0..fit.lobes.len()).collect();
    order.sort_by(|&a, &b| {
        let n = fit.len();
        let sa = w[a] * fit.gram[a * n + a].sqrt();
        let sb = w[b] * fit.gram[b * n + b].sqrt();
        sb.total_cmp(&sa).then(a.cmp(&b))
    });
    for &j in order.iter().take(opts.family_search) {
        let mut rest: Vec<f32> = y.to_vec();
        for (k, col) in fit.cols.iter().enumerate() {
            if k != j && w[k] > 0.0 {
                for (r, &x) in rest.iter_mut().zip(col) {
                    *r -= (w[k] * x as f64) as f32;
                }
            }
        }
        let corr = cand.correlate(&cand.restrict(&rest));
        for model in LobeModel::ALL {
            if model == fit.lobes[j].model {
                continue;
            }
            let Some(best) = (0..cand.len())
                .filter(|&i| cand.lobes[i].model == model)
                .max_by(|&a, &b| corr[a].total_cmp(&corr[b]).then(b.cmp(&a)))
            else {
                continue;
            };
            let saved = (fit.lobes[j], fit.cols[j].clone());
            let before = loss;
            fit.set(j, cand.lobes[best], full_column(&cand.lobes[best]));
            let start_loss = fit.loss().0;
            let after = fit.refine(j, cand.lobes[best], opts.evals, start_loss, &cand.bounds);
            if after < before {
                loss = after;
            } else {
                fit.set(j, saved.0, saved.1);
            }
        }
    }
    let (_, w) = fit.loss();
    let mut out: Vec<(Lobe, f64)> =
        fit.lobes.iter().zip(&w).filter(|&(_, &w)| w > 0.0).map(|(l, &w)| (*l, w)).collect();
    out.sort_by(|a, b| b.1.total_cmp(&a.1));
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nelder_mead_minimises_rosenbrock() {
        let mut f = |x: &[f64]| (1.0 - x[0]).powi(2) + 100.0 * (x[1] - x[0] * x[0]).powi(2);
        let (x, v) = nelder_mead(&mut f, &[-1.2, 1.0], &[0.5, 0.5], 2000);
        assert!(v < 1e-8, "{v}");
        assert!((x[0] - 1.0).abs() < 1e-3 && (x[1] - 1.0).abs() < 1e-3, "{x:?}");
    }
}
