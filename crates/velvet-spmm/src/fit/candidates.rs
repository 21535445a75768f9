//! The captured (view, light) grid as direction arrays, and the candidate dictionary the
//! representative texels are fitted over: the seven lobe families x parameter grids x rotated
//! normals, each candidate a unit-norm column of `p_j` over the grid with its Gram matrix.

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};
use glam::Vec3;
use rayon::prelude::*;
use velvet_brdf::lobe::DirsSoa;
use velvet_brdf::{Frame, Lobe, LobeModel, dir_from_theta_phi};
use velvet_btf::Sampling;

/// The captured (view, light) pairs in BTF order (pair `v * n_lights + l`), as the light
/// (`wi`) and view (`wo`) direction of each pair.
#[derive(Clone, Debug)]
pub struct Grid {
    pub n_views: usize,
    pub n_lights: usize,
    pub wi: DirsSoa,
    pub wo: DirsSoa,
}

impl Grid {
    pub fn new(views: &Sampling, lights: &Sampling) -> Grid {
        let mut wi = Vec::with_capacity(views.len() * lights.len());
        let mut wo = Vec::with_capacity(views.len() * lights.len());
        for v in views.directions() {
            for l in lights.directions() {
                wi.push(*l);
                wo.push(*v);
            }
        }
        Grid {
            n_views: views.len(),
            n_lights: lights.len(),
            wi: DirsSoa::from_dirs(&wi),
            wo: DirsSoa::from_dirs(&wo),
        }
    }

    /// Number of (view, light) pairs held.
    pub fn pairs(&self) -> usize {
        self.wi.len()
    }

    /// Every `stride`-th pair of `grid`.
    pub fn subset(grid: &Grid, stride: usize) -> Grid {
        let pick = |v: &[f32]| v.iter().step_by(stride).copied().collect::<Vec<f32>>();
        let dirs = |d: &DirsSoa| DirsSoa { x: pick(&d.x), y: pick(&d.y), z: pick(&d.z) };
        Grid {
            n_views: grid.n_views,
            n_lights: grid.n_lights,
            wi: dirs(&grid.wi),
            wo: dirs(&grid.wo),
        }
    }

    /// `lobe.eval(light, view)` for every pair into `out` (bit-identical to [`Lobe::eval`]).
    pub fn column(&self, lobe: &Lobe, out: &mut [f32]) {
        lobe.eval_many_soa(&self.wi, &self.wo, out);
    }
}

/// Lobe normals the candidates are rotated to: rings of polar angle `k * step` (k = 0..rings),
/// with `6 k` azimuths on ring k (1, 6, 12, ...), offset by half a step on odd rings.
pub fn tilt_grid(step_deg: f32, rings: usize) -> Vec<Vec3> {
    let mut out = vec![Vec3::Z];
    for k in 1..rings {
        let theta = (k as f32 * step_deg).to_radians();
        let n = 6 * k;
        let offset = if k % 2 == 1 { 0.5 } else { 0.0 };
        for a in 0..n {
            let phi = (a as f32 + offset) * std::f32::consts::TAU / n as f32;
            out.push(dir_from_theta_phi(theta, phi));
        }
    }
    out
}

/// The parameter ranges a fit may use: [`LobeModel::param_range`] narrowed by
/// [`LobeModel::resolvable_range`], so that no lobe is narrower than the captured directions
/// can pin down. A lobe much narrower than the sampling matches the captured values but peaks,
/// unseen, between them (far above anything the material reaches there).
#[derive(Clone, Debug, PartialEq)]
pub struct LobeBounds {
    /// The smallest half width at half maximum a lobe may have, radians (0: no bound).
    pub min_half_width: f32,
    ranges: [[(f32, f32); 3]; 7],
}

impl LobeBounds {
    /// Bounds for lobes at least `min_half_width` radians wide (0: the full ranges).
    pub fn new(min_half_width: f32) -> LobeBounds {
        let ranges = LobeModel::ALL.map(|m| {
            let mut r = [(0.0, 0.0); 3];
            for (i, ri) in r.iter_mut().enumerate() {
                *ri = m.resolvable_range(i, min_half_width);
            }
            r
        });
        LobeBounds { min_half_width, ranges }
    }

    /// Bounds for lobes at least `fraction` times as wide as the coarser of the two
    /// samplings' spacings ([`sampling_spacing`]).
    pub fn for_samplings(views: &Sampling, lights: &Sampling, fraction: f32) -> LobeBounds {
        LobeBounds::new(fraction * sampling_spacing(views).max(sampling_spacing(lights)))
    }

    /// The range of parameter `i` of `model`.
    pub fn range(&self, model: LobeModel, i: usize) -> (f32, f32) {
        self.ranges[model as usize][i.min(2)]
    }

    /// `params` clamped into the ranges of `model`.
    pub fn clamp(&self, model: LobeModel, mut params: [f32; 3]) -> [f32; 3] {
        for (i, p) in params.iter_mut().enumerate() {
            let (lo, hi) = self.range(model, i);
            *p = p.clamp(lo, hi);
        }
        params
    }
}

/// The median over the directions of `s` of the angle (radians) to the nearest other one: the
/// sampling's spacing. 0 for fewer than two directions.
pub fn sampling_spacing(s: &Sampling) -> f32 {
    let d = s.directions();
    if d.len() < 2 {
        return 0.0;
    }
    let mut nearest: Vec<f32> = d
        .iter()
        .enumerate()
        .map(|(i, a)| {
            let best = d
                .iter()
                .enumerate()
                .filter(|&(j, _)| j != i)
                .map(|(_, b)| a.dot(*b))
                .fold(-1.0f32, f32::max);
            best.clamp(-1.0, 1.0).acos()
        })
        .collect();
    nearest.sort_by(f32::total_cmp);
    nearest[nearest.len() / 2]
}

/// Parameter sets per family for the candidate dictionary (all inside
/// [`LobeModel::param_range`]), clamped into `bounds` (duplicates dropped). Grids are coarse;
/// continuous refinement does the rest.
pub fn param_grid(model: LobeModel, bounds: &LobeBounds) -> Vec<[f32; 3]> {
    let mut out = Vec::new();
    match model {
        LobeModel::Lambertian => out.push([0.0; 3]),
        LobeModel::OrenNayar => {
            for s in [0.3, 0.6, 1.0] {
                out.push([s, 0.0, 0.0]);
            }
        }
        LobeModel::BlinnPhong => {
            for n in [3.0, 8.0, 20.0, 50.0, 120.0, 300.0, 800.0, 2500.0] {
                out.push([n, 0.0, 0.0]);
            }
        }
        LobeModel::Ward => {
            for ax in [0.07, 0.16, 0.35] {
                for ay in [0.07, 0.16, 0.35] {
                    out.push([ax, ay, 0.0]);
                }
            }
        }
        LobeModel::CookTorrance => {
            for m in [0.03, 0.08, 0.18, 0.35, 0.6] {
                for f0 in [0.05, 0.6] {
                    out.push([m, f0, 0.0]);
                }
            }
        }
        LobeModel::Lafortune => {
            for cx in [-1.0, 0.0, 1.0] {
                for n in [3.0, 10.0, 40.0] {
                    out.push([cx, 1.0, n]);
                }
            }
        }
        LobeModel::AshikhminShirley => {
            for nu in [10.0, 60.0, 300.0, 1500.0] {
                for nv in [10.0, 60.0, 300.0, 1500.0] {
                    out.push([nu, nv, 0.05]);
                }
            }
        }
    }
    let mut kept: Vec<[f32; 3]> = Vec::with_capacity(out.len());
    for p in out {
        let p = bounds.clamp(model, p);
        if !kept.contains(&p) {
            kept.push(p);
        }
    }
    kept
}

/// The candidate dictionary over a grid, on a subset of the pairs: every `stride`-th pair
/// (stride chosen so that about 2048 pairs remain; 1 for small grids). Selection (BLasso) and
/// family search work on the subset; refinement evaluates lobes on the whole grid.
#[derive(Clone, Debug)]
pub struct Candidates {
    /// The candidate lobes.
    pub lobes: Vec<Lobe>,
    /// Unit-norm columns over the pair subset, candidate-major: column `j` at
    /// `[j * pairs .. (j + 1) * pairs]`.
    pub columns: Vec<f32>,
    /// Their Gram matrix, `p x p` row-major.
    pub gram: Vec<f32>,
    /// Pairs per column (the subset's size).
    pub pairs: usize,
    /// The subset is pairs `0, stride, 2 stride, ...` of the grid.
    pub stride: usize,
    /// The subset's directions.
    pub sub: Grid,
    /// The parameter ranges the candidates and their refinement keep to.
    pub bounds: LobeBounds,
}

/// Pairs the candidate columns keep at most (about).
pub const SUBSET_PAIRS: usize = 2048;

impl Candidates {
    /// Every family x its [`param_grid`] within `bounds` x every normal of `tilts`;
    /// candidates whose column is zero over the subset are dropped.
    pub fn build(grid: &Grid, tilts: &[Vec3], bounds: &LobeBounds) -> Candidates {
        let mut all = Vec::new();
        for model in LobeModel::ALL {
            for params in param_grid(model, bounds) {
                for &n in tilts {
                    all.push(Lobe { model, params, frame: Frame::from_normal(n) });
                }
            }
        }
        let stride = grid.pairs().div_ceil(SUBSET_PAIRS).max(1);
        let sub = Grid::subset(grid, stride);
        let pairs = sub.pairs();
        let cols: Vec<Option<Vec<f32>>> = all
            .par_iter()
            .map(|lobe| {
                let mut col = vec![0f32; pairs];
                sub.column(lobe, &mut col);
                let norm = col.iter().map(|&x| x as f64 * x as f64).sum::<f64>().sqrt();
                (norm > 1e-12 && norm.is_finite()).then(|| {
                    col.iter_mut().for_each(|x| *x = (*x as f64 / norm) as f32);
                    col
                })
            })
            .collect();
        let mut lobes = Vec::new();
        let mut columns = Vec::new();
        for (lobe, col) in all.into_iter().zip(cols) {
            if let Some(col) = col {
                lobes.push(lobe);
                columns.extend_from_slice(&col);
            }
        }
        let gram = gram_matrix(&columns, pairs, lobes.len());
        Candidates { lobes, columns, gram, pairs, stride, sub, bounds: bounds.clone() }
    }

    /// Number of candidates.
    pub fn len(&self) -> usize {
        self.lobes.len()
    }

    pub fn is_empty(&self) -> bool {
        self.lobes.is_empty()
    }

    /// Column `j` (over the subset).
    pub fn column(&self, j: usize) -> &[f32] {
        &self.columns[j * self.pairs..(j + 1) * self.pairs]
    }

    /// `y` over the whole grid restricted to the subset.
    pub fn restrict(&self, y: &[f32]) -> Vec<f32> {
        y.iter().step_by(self.stride).copied().collect()
    }

    /// `X^T y` for a target `y` over the subset, f64.
    pub fn correlate(&self, ys: &[f32]) -> Vec<f64> {
        let p = self.len();
        let mut out = vec![0f32; p];
        let x = MatRef::from_row_major_slice(&self.columns, p, self.pairs);
        let yv = MatRef::from_column_major_slice(ys, self.pairs, 1);
        let dst = MatMut::from_column_major_slice_mut(&mut out, p, 1);
        matmul(dst, Accum::Replace, x, yv, 1.0, Par::Seq);
        out.iter().map(|&v| v as f64).collect()
    }
}

/// `C^T C` of `p` columns of length `n` (column-major `n x p`), computed in independent column
/// blocks with faer (deterministic whatever the thread count).
pub fn gram_matrix(columns: &[f32], n: usize, p: usize) -> Vec<f32> {
    const B: usize = 128;
    let x = MatRef::from_column_major_slice(columns, n, p);
    let blocks: Vec<Vec<f32>> = (0..p.div_ceil(B))
        .into_par_iter()
        .map(|b| {
            let (s, e) = (b * B, ((b + 1) * B).min(p));
            let mut out = vec![0f32; p * (e - s)];
            let dst = MatMut::from_column_major_slice_mut(&mut out, p, e - s);
            matmul(dst, Accum::Replace, x.transpose(), x.subcols(s, e - s), 1.0, Par::Seq);
            out
        })
        .collect();
    // Block b holds columns s.. of G, column-major; G is symmetric, so they are its rows.
    let mut g = Vec::with_capacity(p * p);
    for blk in &blocks {
        g.extend_from_slice(blk);
    }
    g
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spacing_is_the_median_nearest_neighbour_angle() {
        // Three directions: 10 degrees apart, then 30 degrees on: nearest angles 10, 10, 30.
        let dirs = [0.0f32, 10.0, 40.0].map(|t| dir_from_theta_phi(t.to_radians(), 0.0));
        let s = Sampling::from_directions(&dirs).unwrap();
        assert!((sampling_spacing(&s).to_degrees() - 10.0).abs() < 1e-3);
        // UBO2003: rings 15 degrees apart, 60 to 15 degrees of azimuth between neighbours.
        let d = sampling_spacing(&Sampling::ubo2003()).to_degrees();
        assert!((13.0..=15.5).contains(&d), "{d}");
    }

    #[test]
    fn bounds_narrow_only_width_parameters_and_hold_the_grids() {
        let free = LobeBounds::new(0.0);
        let tight = LobeBounds::new(7.5f32.to_radians());
        for m in LobeModel::ALL {
            for i in 0..3 {
                assert_eq!(free.range(m, i), m.param_range(i), "{m} {i}");
                let (lo, hi) = tight.range(m, i);
                if !m.width_params().iter().any(|w| w.0 == i) {
                    assert_eq!((lo, hi), m.param_range(i), "{m} {i}");
                }
            }
            for p in param_grid(m, &tight) {
                assert_eq!(tight.clamp(m, p), p, "{m}: {p:?} outside the bounds");
            }
            let n_free = param_grid(m, &free).len();
            assert!(param_grid(m, &tight).len() <= n_free);
        }
        // Blinn-Phong's 7.5-degree bound: 2 acos(2^(-1/n)) = 7.5 degrees at n = 323.
        let (_, n_max) = tight.range(LobeModel::BlinnPhong, 0);
        assert!((n_max - 323.3).abs() < 2.0, "{n_max}");
    }
}
