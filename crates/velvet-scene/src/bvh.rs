//! The bounding volume hierarchy over a scene's triangles, flattened for a stackful GPU
//! traversal, and the CPU traversal of that flattened array (the specification the WGSL
//! traversal is tested against).
//!
//! # Node layout ([`GpuBvhNode`], 64 bytes, WGSL `struct BvhNode { a_min: vec4f, a_max: vec4f,
//! b_min: vec4f, b_max: vec4f }`)
//!
//! A node is an inner node of the binary tree and holds the boxes of its two children (Aila &
//! Laine 2009, "Understanding the Efficiency of Ray Traversal on GPUs"), so a visit reads one
//! node and tests both children without reading them:
//!
//! - `a_min.xyz`, `a_max.xyz`: child a's axis-aligned bounding box, metres; `b_*` child b's.
//! - `a_min.w`: the bits of child a's `u32` `index` (read with `bitcast<u32>(node.a_min.w)`);
//!   `a_max.w`: the bits of its `u32` `count`; `b_min.w` and `b_max.w` likewise.
//! - `count == 0`: the child is an inner node, node `index` of the array.
//! - `count > 0`: the child is a leaf holding triangles `index .. index + count` of the triangle
//!   array, which is stored in BVH order (so a leaf needs no indirection).
//! - Node 0 holds the root's children. A tree whose root is a leaf (a scene of a few triangles)
//!   is stored as one node with that leaf in both slots (its triangles are tested twice, which
//!   changes no answer). An empty scene has no nodes.
//!
//! # Traversal
//!
//! [`Bvh::closest_hit`] and [`Bvh::any_hit`] loop from node 0 over what they visit, a node or a
//! leaf's triangles: at a node they test both children's boxes (slab test with Ize 2013's
//! conservative rounding factor), go to the nearer hit child and push the farther one; at a leaf
//! they test its triangles (Möller & Trumbore 1997); with no child hit, or after a leaf, they pop.
//! A visit to an inner node so reads that node alone, and a leaf only its triangles. The stack
//! never holds more than the tree's depth minus one entries; [`BVH_MAX_DEPTH`] bounds the depth,
//! so a fixed array of that size suffices. The WGSL traversal packs a stack entry into one `u32`
//! (index times 16 plus count, times 4 plus a mask of rays for a pair of shadow rays), so
//! triangle and node indices stay below 2^26 ([`BVH_MAX_TRIANGLES`]).

use std::time::Duration;

use bytemuck::{Pod, Zeroable};
use glam::{Vec3, Vec3A};

use crate::error::{Result, SceneError};

/// The largest tree depth (root = 1) a built [`Bvh`] may have, and so the traversal stack size.
pub const BVH_MAX_DEPTH: usize = 64;

/// Maximum number of triangles in one leaf (at most 15: a leaf's count takes 4 bits of a WGSL
/// stack entry).
pub const BVH_MAX_LEAF_SIZE: u32 = 8;

/// Scenes of up to this many triangles are built with obvhs's most thorough preset (full
/// reinsertion; 33 ms for the Cornell box's 18 058 triangles, about 5 s for a million on two
/// cores), larger ones with its medium preset (about 0.5 s for a million). With the thorough
/// preset the test scenes' frames took 0.84 to 1.00 times as long on an H200 (geometric mean
/// 0.95, BENCHMARKS.md).
pub const BVH_THOROUGH_MAX_TRIANGLES: usize = 1 << 18;

/// obvhs's cost of a node visit relative to a triangle test when it collapses subtrees into
/// leaves. Its presets use 3 (4.2 to 4.4 triangles per leaf on average in the test scenes); 1.5
/// keeps leaves at 2.2 to 2.4, and the frames took 0.94 times as long as at 3 on an H200; 1.0
/// keeps them at 1.7 to 2.1, 0.99 times as long again (0.95 to 0.99 on the drape), at the same
/// build time (geometric means, BENCHMARKS.md). A cap of 4 triangles a leaf changed nothing.
pub const BVH_COLLAPSE_TRAVERSAL_COST: f32 = 1.0;

/// The most triangles a [`Bvh`] may index (2^26: a WGSL stack entry holds an index in 26 bits).
pub const BVH_MAX_TRIANGLES: usize = 1 << 26;

const _: () = assert!(BVH_MAX_LEAF_SIZE < 16);

/// A ray `origin + t * dir` restricted to `t_min < t < t_max` (units of `dir`'s length).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ray {
    /// Origin, metres.
    pub origin: Vec3,
    /// Direction (need not be unit; `t` is measured in its length).
    pub dir: Vec3,
    /// Hits at `t <= t_min` are ignored.
    pub t_min: f32,
    /// Hits at `t >= t_max` are ignored.
    pub t_max: f32,
}

impl Ray {
    /// A ray over `0 < t < infinity`.
    pub fn new(origin: Vec3, dir: Vec3) -> Ray {
        Ray { origin, dir, t_min: 0.0, t_max: f32::INFINITY }
    }

    /// The point at parameter `t`.
    pub fn at(&self, t: f32) -> Vec3 {
        self.origin + t * self.dir
    }
}

/// A ray-triangle hit: point = `(1 - u - v) p0 + u p1 + v p2`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    /// Ray parameter of the hit.
    pub t: f32,
    /// Index of the triangle in the (BVH-ordered) triangle array.
    pub triangle: u32,
    /// Barycentric weight of `p1`.
    pub u: f32,
    /// Barycentric weight of `p2`.
    pub v: f32,
}

/// One triangle as the GPU reads it (64 bytes, WGSL `struct Triangle { p0: vec4f, p1: vec4f,
/// p2: vec4f, v0: u32, v1: u32, v2: u32, material: u32 }`).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct GpuTriangle {
    /// Vertex 0, world metres; `w` = 1.
    pub p0: [f32; 4],
    /// Vertex 1, world metres; `w` = 1.
    pub p1: [f32; 4],
    /// Vertex 2, world metres; `w` = 1.
    pub p2: [f32; 4],
    /// Index of vertex 0's shading attributes in the vertex array.
    pub v0: u32,
    /// Index of vertex 1's shading attributes.
    pub v1: u32,
    /// Index of vertex 2's shading attributes.
    pub v2: u32,
    /// Index into the scene's material table.
    pub material: u32,
}

impl GpuTriangle {
    /// The three vertex positions.
    pub fn positions(&self) -> [Vec3; 3] {
        let p = |a: [f32; 4]| Vec3::new(a[0], a[1], a[2]);
        [p(self.p0), p(self.p1), p(self.p2)]
    }
}

/// One BVH node: the boxes and references of an inner node's two children (see the module
/// documentation for the layout).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable)]
pub struct GpuBvhNode {
    /// Child a's box minimum (xyz, metres) and the bits of its `index` (w).
    pub a_min: [f32; 4],
    /// Child a's box maximum (xyz, metres) and the bits of its `count` (w).
    pub a_max: [f32; 4],
    /// Child b's box minimum and the bits of its `index`.
    pub b_min: [f32; 4],
    /// Child b's box maximum and the bits of its `count`.
    pub b_max: [f32; 4],
}

/// One child of a [`GpuBvhNode`], unpacked. The builders' binary tree is an array of these too,
/// where an inner node's `index` is the position of its first child (the second follows it).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct BvhChild {
    /// The box minimum corner, metres.
    pub min: Vec3,
    /// The box maximum corner, metres.
    pub max: Vec3,
    /// Inner child: its node index. Leaf: the index of its first triangle.
    pub index: u32,
    /// 0 for an inner child, the number of triangles for a leaf.
    pub count: u32,
}

impl BvhChild {
    /// Whether this child is a leaf.
    pub fn is_leaf(&self) -> bool {
        self.count > 0
    }
}

impl GpuBvhNode {
    fn new(a: &BvhChild, b: &BvhChild) -> GpuBvhNode {
        let lo = |c: &BvhChild| [c.min.x, c.min.y, c.min.z, f32::from_bits(c.index)];
        let hi = |c: &BvhChild| [c.max.x, c.max.y, c.max.z, f32::from_bits(c.count)];
        GpuBvhNode { a_min: lo(a), a_max: hi(a), b_min: lo(b), b_max: hi(b) }
    }

    /// Child 0 (a) or 1 (b).
    pub fn child(&self, k: usize) -> BvhChild {
        let (lo, hi) = if k == 0 { (self.a_min, self.a_max) } else { (self.b_min, self.b_max) };
        BvhChild {
            min: Vec3::new(lo[0], lo[1], lo[2]),
            max: Vec3::new(hi[0], hi[1], hi[2]),
            index: lo[3].to_bits(),
            count: hi[3].to_bits(),
        }
    }

    /// Both children, a first.
    pub fn children(&self) -> [BvhChild; 2] {
        [self.child(0), self.child(1)]
    }
}

/// The builders' binary tree (root first) in the two-children-per-node layout: inner nodes keep
/// their relative order (parents before children), so node 0 holds the root's children.
fn pack(tree: &[BvhChild]) -> Vec<GpuBvhNode> {
    let Some(root) = tree.first() else { return Vec::new() };
    if root.is_leaf() {
        return vec![GpuBvhNode::new(root, root)];
    }
    let mut packed_index = vec![u32::MAX; tree.len()];
    let mut inner = 0u32;
    for (i, n) in tree.iter().enumerate() {
        if !n.is_leaf() {
            packed_index[i] = inner;
            inner += 1;
        }
    }
    let child = |k: usize| {
        let c = tree[k];
        BvhChild { index: if c.is_leaf() { c.index } else { packed_index[k] }, ..c }
    };
    tree.iter()
        .filter(|n| !n.is_leaf())
        .map(|n| GpuBvhNode::new(&child(n.index as usize), &child(n.index as usize + 1)))
        .collect()
}

/// Which construction algorithm built a [`Bvh`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BvhBuilder {
    /// obvhs's PLOC builder with reinsertion and leaf collapsing (its most thorough preset up
    /// to [`BVH_THOROUGH_MAX_TRIANGLES`], the medium one above; leaves collapsed with
    /// [`BVH_COLLAPSE_TRAVERSAL_COST`]).
    Ploc,
    /// Object-median split on the longest centroid axis (depth about log2(n / 4)); used when
    /// PLOC's tree is deeper than [`BVH_MAX_DEPTH`], and available for testing.
    Median,
}

/// A flattened BVH. The triangles it indexes must be stored in the order returned by
/// [`Bvh::build`].
#[derive(Clone, Debug, PartialEq)]
pub struct Bvh {
    /// The nodes, node 0 holding the root's children (empty for an empty scene).
    pub nodes: Vec<GpuBvhNode>,
    /// Depth of the tree (a lone leaf root has depth 1; 0 when empty).
    pub depth: u32,
    /// The algorithm that built it.
    pub builder: BvhBuilder,
}

/// Counts describing a [`Bvh`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BvhStats {
    pub nodes: usize,
    pub leaves: usize,
    pub depth: u32,
    pub max_leaf_size: u32,
    /// Mean triangles per leaf.
    pub mean_leaf_size: f32,
}

impl Bvh {
    /// Builds a BVH over `triangles` (world positions, metres) with PLOC, falling back to the
    /// median builder when PLOC's tree is too deep. Returns the BVH and the triangle order:
    /// entry `i` is the input index of the triangle that must be stored at position `i`.
    ///
    /// Zero-area triangles are allowed (they are never hit). Non-finite positions are an error.
    pub fn build(triangles: &[[Vec3; 3]]) -> Result<(Bvh, Vec<u32>)> {
        Self::build_with(triangles, BvhBuilder::Ploc)
    }

    /// [`Bvh::build`] with a chosen builder.
    pub fn build_with(triangles: &[[Vec3; 3]], builder: BvhBuilder) -> Result<(Bvh, Vec<u32>)> {
        if triangles.len() > BVH_MAX_TRIANGLES {
            return Err(SceneError::invalid(format!(
                "{} triangles is more than the BVH supports ({BVH_MAX_TRIANGLES})",
                triangles.len()
            )));
        }
        if let Some(i) = triangles.iter().position(|t| !t.iter().all(|p| p.is_finite())) {
            return Err(SceneError::invalid(format!(
                "triangle {i} has a non-finite vertex position"
            )));
        }
        if triangles.is_empty() {
            return Ok((Bvh { nodes: Vec::new(), depth: 0, builder }, Vec::new()));
        }
        if builder == BvhBuilder::Ploc {
            let (bvh, order) = build_ploc(triangles);
            if bvh.depth as usize <= BVH_MAX_DEPTH {
                return Ok((bvh, order));
            }
        }
        let (bvh, order) = build_median(triangles);
        if bvh.depth as usize > BVH_MAX_DEPTH {
            return Err(SceneError::invalid(format!(
                "BVH depth {} exceeds {BVH_MAX_DEPTH}",
                bvh.depth
            )));
        }
        Ok((bvh, order))
    }

    /// Node and leaf counts.
    pub fn stats(&self) -> BvhStats {
        let slots = if self.depth <= 1 { 1 } else { 2 };
        let leaves: Vec<u32> = self
            .nodes
            .iter()
            .flat_map(|n| n.children().into_iter().take(slots))
            .filter(|c| c.is_leaf())
            .map(|c| c.count)
            .collect();
        let total: u32 = leaves.iter().sum();
        BvhStats {
            nodes: self.nodes.len(),
            leaves: leaves.len(),
            depth: self.depth,
            max_leaf_size: leaves.iter().copied().max().unwrap_or(0),
            mean_leaf_size: if leaves.is_empty() {
                0.0
            } else {
                total as f32 / leaves.len() as f32
            },
        }
    }

    /// The closest hit of `ray` among `triangles` (stored in BVH order).
    pub fn closest_hit(&self, triangles: &[GpuTriangle], ray: &Ray) -> Option<Hit> {
        let mut best: Option<Hit> = None;
        let mut t_max = ray.t_max;
        self.traverse(triangles, ray, &mut t_max, |hit| {
            best = Some(hit);
            true
        });
        best
    }

    /// Whether `ray` hits any of `triangles` within its interval (shadow and AO rays).
    pub fn any_hit(&self, triangles: &[GpuTriangle], ray: &Ray) -> bool {
        let mut found = false;
        let mut t_max = ray.t_max;
        self.traverse(triangles, ray, &mut t_max, |_| {
            found = true;
            false
        });
        found
    }

    /// The shared traversal loop. `on_hit` is called for every triangle hit closer than the
    /// current `t_max` (which then shrinks to the hit); it returns whether to continue.
    fn traverse(
        &self,
        triangles: &[GpuTriangle],
        ray: &Ray,
        t_max: &mut f32,
        mut on_hit: impl FnMut(Hit) -> bool,
    ) {
        if self.nodes.is_empty() {
            return;
        }
        let inv_dir = safe_inverse(ray.dir);
        // What is visited: node `index` (count 0) or triangles `index .. index + count`.
        let mut stack = [(0u32, 0u32); BVH_MAX_DEPTH];
        let mut sp = 0usize;
        let (mut index, mut count) = (0u32, 0u32);
        loop {
            if count > 0 {
                for i in index..index + count {
                    if let Some((t, u, v)) = intersect_triangle(&triangles[i as usize], ray, *t_max)
                    {
                        *t_max = t;
                        if !on_hit(Hit { t, triangle: i, u, v }) {
                            return;
                        }
                    }
                }
            } else {
                let [a, b] = self.nodes[index as usize].children();
                let ta = slab_test(&a, ray.origin, inv_dir, ray.t_min, *t_max);
                let tb = slab_test(&b, ray.origin, inv_dir, ray.t_min, *t_max);
                let next = match (ta, tb) {
                    (Some(ta), Some(tb)) => {
                        let (near, far) = if ta <= tb { (a, b) } else { (b, a) };
                        stack[sp] = (far.index, far.count);
                        sp += 1;
                        Some(near)
                    }
                    (Some(_), None) => Some(a),
                    (None, Some(_)) => Some(b),
                    (None, None) => None,
                };
                if let Some(c) = next {
                    (index, count) = (c.index, c.count);
                    continue;
                }
            }
            if sp == 0 {
                return;
            }
            sp -= 1;
            (index, count) = stack[sp];
        }
    }
}

/// Per-component `1 / d` with components of magnitude below 1e-30 replaced by ±1e-30 first, so
/// the slab test never computes `0 * inf` (NaN).
#[inline]
pub fn safe_inverse(d: Vec3) -> Vec3 {
    let fix = |x: f32| if x.abs() < 1e-30 { 1e-30f32.copysign(x) } else { x };
    Vec3::new(1.0 / fix(d.x), 1.0 / fix(d.y), 1.0 / fix(d.z))
}

/// Ize 2013 ("Robust BVH Ray Traversal", JCGT 2(2)), eq. 8: scaling the far slab distance by
/// `1 + 2 gamma(3)` makes the slab test conservative under floating-point rounding.
const SLAB_ROBUST: f32 = 1.0 + 2.0 * (3.0 * 0.5 * f32::EPSILON) / (1.0 - 3.0 * 0.5 * f32::EPSILON);

/// Slab test of `child`'s box against the interval `(t_min, t_max)`; the entry distance if hit.
#[inline]
fn slab_test(child: &BvhChild, origin: Vec3, inv_dir: Vec3, t_min: f32, t_max: f32) -> Option<f32> {
    let t0 = (child.min - origin) * inv_dir;
    let t1 = (child.max - origin) * inv_dir;
    let near = t0.min(t1).max_element().max(t_min);
    let far = (t0.max(t1).min_element() * SLAB_ROBUST).min(t_max);
    (near <= far).then_some(near)
}

/// Relative threshold below which a triangle counts as degenerate or parallel to the ray:
/// `|det| <= DET_EPS * |e1| |e2| |dir|`.
pub const DET_EPS: f32 = 1e-6;

/// Möller & Trumbore 1997 ("Fast, Minimum Storage Ray/Triangle Intersection", JGT 2(1)): the
/// `(t, u, v)` of the hit of `ray` with `tri` for `ray.t_min < t < t_max`, else `None`.
/// Zero-area triangles and rays parallel to the plane give `None` (test on `DET_EPS`).
#[inline]
pub fn intersect_triangle(tri: &GpuTriangle, ray: &Ray, t_max: f32) -> Option<(f32, f32, f32)> {
    let [p0, p1, p2] = tri.positions();
    let e1 = p1 - p0;
    let e2 = p2 - p0;
    let pvec = ray.dir.cross(e2);
    let det = e1.dot(pvec);
    let scale2 = e1.length_squared() * e2.length_squared() * ray.dir.length_squared();
    if det.is_nan() || det * det <= DET_EPS * DET_EPS * scale2 {
        return None;
    }
    let inv_det = 1.0 / det;
    let tvec = ray.origin - p0;
    let u = tvec.dot(pvec) * inv_det;
    if !(0.0..=1.0).contains(&u) {
        return None;
    }
    let qvec = tvec.cross(e1);
    let v = ray.dir.dot(qvec) * inv_det;
    if v < 0.0 || u + v > 1.0 {
        return None;
    }
    let t = e2.dot(qvec) * inv_det;
    (t > ray.t_min && t < t_max).then_some((t, u, v))
}

fn bounds(tri: &[Vec3; 3]) -> (Vec3, Vec3) {
    (tri[0].min(tri[1]).min(tri[2]), tri[0].max(tri[1]).max(tri[2]))
}

fn build_ploc(triangles: &[[Vec3; 3]]) -> (Bvh, Vec<u32>) {
    let tris: Vec<obvhs::triangle::Triangle> = triangles
        .iter()
        .map(|t| obvhs::triangle::Triangle {
            v0: Vec3A::from(t[0]),
            v1: Vec3A::from(t[1]),
            v2: Vec3A::from(t[2]),
        })
        .collect();
    let mut params = if triangles.len() <= BVH_THOROUGH_MAX_TRIANGLES {
        obvhs::BvhBuildParams::very_slow_build()
    } else {
        obvhs::BvhBuildParams::medium_build()
    };
    // Pre-splitting would reference one triangle from several leaves; the flattened layout
    // stores each triangle once.
    params.pre_split = false;
    params.max_prims_per_leaf = BVH_MAX_LEAF_SIZE;
    params.collapse_traversal_cost = BVH_COLLAPSE_TRAVERSAL_COST;
    let src = obvhs::bvh2::builder::build_bvh2_from_tris(&tris, params, &mut Duration::default());

    // Re-emit depth first from the root: children pairs get consecutive indices and leaves
    // reference a contiguous run of the reordered triangles.
    let mut nodes = vec![BvhChild::default()];
    let mut order = Vec::with_capacity(triangles.len());
    let mut stack = vec![(0usize, 0usize, 1u32)]; // (source node, output node, depth)
    let mut depth = 0u32;
    while let Some((s, o, d)) = stack.pop() {
        depth = depth.max(d);
        let node = &src.nodes[s];
        let (min, max) = (Vec3::from(node.aabb.min), Vec3::from(node.aabb.max));
        if node.is_leaf() {
            let first = order.len() as u32;
            let range = node.first_index as usize..(node.first_index + node.prim_count) as usize;
            order.extend_from_slice(&src.primitive_indices[range]);
            nodes[o] = BvhChild { min, max, index: first, count: node.prim_count };
        } else {
            let child = nodes.len();
            nodes.push(BvhChild::default());
            nodes.push(BvhChild::default());
            nodes[o] = BvhChild { min, max, index: child as u32, count: 0 };
            stack.push((node.first_index as usize + 1, child + 1, d + 1));
            stack.push((node.first_index as usize, child, d + 1));
        }
    }
    debug_assert_eq!(order.len(), triangles.len());
    (Bvh { nodes: pack(&nodes), depth, builder: BvhBuilder::Ploc }, order)
}

fn build_median(triangles: &[[Vec3; 3]]) -> (Bvh, Vec<u32>) {
    const LEAF: usize = 4;
    let boxes: Vec<(Vec3, Vec3)> = triangles.iter().map(bounds).collect();
    let centroids: Vec<Vec3> = boxes.iter().map(|(a, b)| 0.5 * (*a + *b)).collect();
    let mut order: Vec<u32> = (0..triangles.len() as u32).collect();
    let mut nodes = vec![BvhChild::default()];
    let mut stack = vec![(0usize, triangles.len(), 0usize, 1u32)]; // (begin, end, node, depth)
    let mut depth = 0;
    while let Some((begin, end, o, d)) = stack.pop() {
        depth = depth.max(d);
        let ids = &mut order[begin..end];
        let (mut min, mut max) = (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY));
        let (mut cmin, mut cmax) = (min, max);
        for &i in ids.iter() {
            let (a, b) = boxes[i as usize];
            min = min.min(a);
            max = max.max(b);
            cmin = cmin.min(centroids[i as usize]);
            cmax = cmax.max(centroids[i as usize]);
        }
        if ids.len() <= LEAF {
            nodes[o] = BvhChild { min, max, index: begin as u32, count: ids.len() as u32 };
            continue;
        }
        let extent = cmax - cmin;
        let axis = if extent.x >= extent.y && extent.x >= extent.z {
            0
        } else if extent.y >= extent.z {
            1
        } else {
            2
        };
        let mid = ids.len() / 2;
        ids.select_nth_unstable_by(mid, |&a, &b| {
            centroids[a as usize][axis].total_cmp(&centroids[b as usize][axis])
        });
        let child = nodes.len();
        nodes.push(BvhChild::default());
        nodes.push(BvhChild::default());
        nodes[o] = BvhChild { min, max, index: child as u32, count: 0 };
        stack.push((begin + mid, end, child + 1, d + 1));
        stack.push((begin, begin + mid, child, d + 1));
    }
    (Bvh { nodes: pack(&nodes), depth, builder: BvhBuilder::Median }, order)
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DVec3;
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64Mcg;

    fn gpu_tri(t: &[Vec3; 3], id: u32) -> GpuTriangle {
        let q = |p: Vec3| [p.x, p.y, p.z, 1.0];
        GpuTriangle { p0: q(t[0]), p1: q(t[1]), p2: q(t[2]), v0: id, v1: id, v2: id, material: 0 }
    }

    /// Independent reference: plane intersection and barycentrics from sub-triangle areas, in
    /// f64. Returns `t` when the ray hits the closed triangle (within `slack` in barycentrics).
    fn reference_hit(t: &[Vec3; 3], o: Vec3, d: Vec3, slack: f64) -> Option<f64> {
        let [p0, p1, p2] = t.map(|p| p.as_dvec3());
        let (o, d) = (o.as_dvec3(), d.as_dvec3());
        let (e1, e2) = (p1 - p0, p2 - p0);
        let n = e1.cross(e2);
        if n.length() <= 1e-6 * e1.length() * e2.length() {
            return None;
        }
        let denom = d.dot(n);
        if denom.abs() <= 1e-6 * d.length() * n.length() {
            return None;
        }
        let tt = (p0 - o).dot(n) / denom;
        if tt <= 0.0 {
            return None;
        }
        let p: DVec3 = o + tt * d;
        let n2 = n.length_squared();
        let u = (p - p0).cross(e2).dot(n) / n2;
        let v = e1.cross(p - p0).dot(n) / n2;
        (u >= -slack && v >= -slack && u + v <= 1.0 + slack).then_some(tt)
    }

    fn brute_force(tris: &[[Vec3; 3]], o: Vec3, d: Vec3) -> Option<(f64, usize)> {
        let mut best: Option<(f64, usize)> = None;
        for (i, t) in tris.iter().enumerate() {
            if let Some(tt) = reference_hit(t, o, d, 0.0)
                && best.is_none_or(|(bt, _)| tt < bt)
            {
                best = Some((tt, i));
            }
        }
        best
    }

    /// A soup of random triangles plus a grid of axis-aligned quads (rays along the axes are
    /// parallel to them), zero-area triangles (collinear and coincident vertices).
    fn test_soup(rng: &mut Pcg64Mcg) -> Vec<[Vec3; 3]> {
        let mut tris = Vec::new();
        let rp = |rng: &mut Pcg64Mcg| {
            Vec3::new(
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
                rng.random_range(-1.0..1.0),
            )
        };
        for _ in 0..300 {
            let c = rp(rng);
            let s = rng.random_range(0.02..0.3);
            tris.push([c + s * rp(rng), c + s * rp(rng), c + s * rp(rng)]);
        }
        // Axis-aligned quads in the planes z = k / 5.
        for k in -4..=4 {
            let z = k as f32 / 5.0;
            let (a, b, c, d) = (
                Vec3::new(-0.5, -0.5, z),
                Vec3::new(0.5, -0.5, z),
                Vec3::new(0.5, 0.5, z),
                Vec3::new(-0.5, 0.5, z),
            );
            tris.push([a, b, c]);
            tris.push([a, c, d]);
        }
        // Degenerate: collinear and coincident vertices.
        for _ in 0..40 {
            let a = rp(rng);
            let b = rp(rng);
            tris.push([a, b, a + 0.5 * (b - a)]);
            tris.push([a, a, a]);
            tris.push([a, b, b]);
        }
        tris
    }

    fn check_against_brute_force(builder: BvhBuilder, seed: u64) {
        let mut rng = Pcg64Mcg::seed_from_u64(seed);
        let soup = test_soup(&mut rng);
        let (bvh, order) = Bvh::build_with(&soup, builder).unwrap();
        assert_eq!(bvh.builder, builder);
        let mut sorted = order.clone();
        sorted.sort_unstable();
        assert_eq!(sorted, (0..soup.len() as u32).collect::<Vec<_>>(), "order is a permutation");
        let stored: Vec<GpuTriangle> =
            order.iter().map(|&i| gpu_tri(&soup[i as usize], i)).collect();
        let (mut hits, mut parallel) = (0, 0);
        for r in 0..3000 {
            let o = Vec3::new(
                rng.random_range(-1.5..1.5),
                rng.random_range(-1.5..1.5),
                rng.random_range(-1.5..1.5),
            );
            let d = if r % 3 == 0 {
                // Parallel to the z = const quads (and along the axes).
                parallel += 1;
                [Vec3::X, Vec3::Y, -Vec3::X, Vec3::new(1.0, 1.0, 0.0)][r % 4]
            } else {
                Vec3::new(
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                    rng.random_range(-1.0..1.0),
                )
            };
            let ray = Ray::new(o, d);
            let got = bvh.closest_hit(&stored, &ray);
            let want = brute_force(&soup, o, d);
            assert_eq!(bvh.any_hit(&stored, &ray), got.is_some(), "any_hit agrees, ray {r}");
            match (got, want) {
                (None, None) => {}
                (Some(h), Some((wt, wi))) => {
                    hits += 1;
                    let tol = 1e-4 * wt.max(1.0);
                    assert!((h.t as f64 - wt).abs() <= tol, "ray {r}: t {} vs {wt}", h.t);
                    let got_id = stored[h.triangle as usize].v0 as usize;
                    if got_id != wi {
                        // A tie (shared edge or overlapping triangles): the BVH's triangle must
                        // also be hit at the same distance.
                        let alt = reference_hit(&soup[got_id], o, d, 1e-4).expect("tie is a hit");
                        assert!((alt - wt).abs() <= tol, "ray {r}: tie at {alt} vs {wt}");
                    }
                    // The shortened ray just before the hit sees nothing (any-hit).
                    let short = Ray { t_max: h.t * 0.999, ..ray };
                    let closer = brute_force(&soup, o, d).map(|(t, _)| t < h.t as f64 * 0.999);
                    assert_eq!(bvh.any_hit(&stored, &short), closer == Some(true), "ray {r}");
                }
                (got, want) => {
                    // A hit on the exact edge of a triangle may go either way; accept only
                    // when the reference with slack agrees it is on an edge.
                    let (t, id) = match (got, want) {
                        (Some(h), None) => (h.t as f64, stored[h.triangle as usize].v0 as usize),
                        (None, Some((t, i))) => (t, i),
                        _ => unreachable!(),
                    };
                    let strict = reference_hit(&soup[id], o, d, -1e-5).is_some();
                    assert!(!strict, "ray {r}: BVH {got:?} vs brute force {want:?} (t {t})");
                }
            }
        }
        assert!(hits > 400, "only {hits} hits");
        assert!(parallel > 900);
    }

    #[test]
    fn ploc_traversal_matches_brute_force() {
        check_against_brute_force(BvhBuilder::Ploc, 7);
    }

    #[test]
    fn median_traversal_matches_brute_force() {
        check_against_brute_force(BvhBuilder::Median, 8);
    }

    #[test]
    fn tree_invariants_hold() {
        let mut rng = Pcg64Mcg::seed_from_u64(3);
        let soup = test_soup(&mut rng);
        for builder in [BvhBuilder::Ploc, BvhBuilder::Median] {
            let (bvh, order) = Bvh::build_with(&soup, builder).unwrap();
            assert!(bvh.depth as usize <= BVH_MAX_DEPTH);
            let mut covered = vec![0u32; soup.len()];
            let mut referenced = vec![0u32; bvh.nodes.len()];
            for (i, n) in bvh.nodes.iter().enumerate() {
                for ch in n.children() {
                    if ch.is_leaf() {
                        assert!(ch.count <= BVH_MAX_LEAF_SIZE);
                        for k in ch.index..ch.index + ch.count {
                            covered[k as usize] += 1;
                            let (a, b) = bounds(&soup[order[k as usize] as usize]);
                            assert!(a.cmpge(ch.min).all() && b.cmple(ch.max).all(), "leaf bounds");
                        }
                    } else {
                        let c = ch.index as usize;
                        assert!(c > i && c < bvh.nodes.len(), "node {i} points to {c}");
                        referenced[c] += 1;
                        for g in bvh.nodes[c].children() {
                            assert!(g.min.cmpge(ch.min).all() && g.max.cmple(ch.max).all());
                        }
                    }
                }
            }
            assert!(covered.iter().all(|&c| c == 1), "{builder:?}: each triangle in one leaf");
            assert_eq!(referenced[0], 0);
            assert!(referenced[1..].iter().all(|&r| r == 1), "{builder:?}: a tree");
            let stats = bvh.stats();
            assert_eq!(stats.nodes, bvh.nodes.len());
            assert_eq!(stats.nodes + 1, stats.leaves);
        }
    }

    #[test]
    fn empty_single_and_bad_inputs() {
        let (bvh, order) = Bvh::build(&[]).unwrap();
        assert!(bvh.nodes.is_empty() && order.is_empty());
        assert_eq!(bvh.closest_hit(&[], &Ray::new(Vec3::ZERO, Vec3::Z)), None);
        let t = [Vec3::new(-1.0, -1.0, 2.0), Vec3::new(1.0, -1.0, 2.0), Vec3::new(0.0, 1.0, 2.0)];
        let (bvh, order) = Bvh::build(&[t]).unwrap();
        assert_eq!((bvh.nodes.len(), order), (1, vec![0]));
        let stored = [gpu_tri(&t, 0)];
        let h = bvh.closest_hit(&stored, &Ray::new(Vec3::ZERO, Vec3::Z)).unwrap();
        assert!((h.t - 2.0).abs() < 1e-6 && (h.u - 0.25).abs() < 1e-6 && (h.v - 0.5).abs() < 1e-6);
        // Behind the origin, and outside the interval.
        assert!(bvh.closest_hit(&stored, &Ray::new(Vec3::ZERO, -Vec3::Z)).is_none());
        let short = Ray { t_max: 1.9, ..Ray::new(Vec3::ZERO, Vec3::Z) };
        assert!(!bvh.any_hit(&stored, &short));
        let bad = [Vec3::ZERO, Vec3::X, Vec3::new(f32::NAN, 0.0, 0.0)];
        assert!(Bvh::build(&[t, bad]).unwrap_err().to_string().contains("triangle 1"));
    }

    #[test]
    fn node_fields_are_bit_exact_in_the_w_lanes() {
        let a = BvhChild { min: Vec3::ONE, max: Vec3::splat(2.0), index: 123_456_789, count: 7 };
        let b = BvhChild { min: -Vec3::ONE, max: Vec3::ZERO, index: 987_654_321, count: 0 };
        let n = GpuBvhNode::new(&a, &b);
        let bytes: &[u8] = bytemuck::bytes_of(&n);
        assert_eq!(bytes.len(), 64);
        let word = |k: usize| u32::from_le_bytes(bytes[k..k + 4].try_into().unwrap());
        assert_eq!((word(12), word(28), word(44), word(60)), (123_456_789, 7, 987_654_321, 0));
        assert_eq!(n.children(), [a, b]);
        assert_eq!(std::mem::size_of::<GpuTriangle>(), 64);
    }

    #[test]
    fn a_lone_leaf_fills_both_slots_and_counts_once() {
        let t = [Vec3::new(-1.0, -1.0, 2.0), Vec3::new(1.0, -1.0, 2.0), Vec3::new(0.0, 1.0, 2.0)];
        let (bvh, _) = Bvh::build(&[t]).unwrap();
        assert_eq!(bvh.nodes.len(), 1);
        let [a, b] = bvh.nodes[0].children();
        assert_eq!(a, b);
        assert_eq!(
            (a.index, a.count, a.min, a.max),
            (0, 1, Vec3::new(-1.0, -1.0, 2.0), Vec3::new(1.0, 1.0, 2.0))
        );
        let stats = bvh.stats();
        assert_eq!((stats.nodes, stats.leaves, stats.depth, stats.max_leaf_size), (1, 1, 1, 1));
    }
}
