//! Bounding volume hierarchy over the triangles of a mesh: closest point, ray first hit,
//! generalised winding number and signed distance (the renderer's body SDF `d_o(x)`).
//!
//! The posed body changes with every sample, so the hierarchy is rebuilt per body and the
//! build is kept to a few linear passes: each node splits its triangles at the median
//! centroid along the longest axis of the centroids (`select_nth_unstable`), leaves hold
//! at most [`LEAF_TRIANGLES`] triangles, nodes live in one flat pre-order array with both
//! children's boxes in each node, and large ranges build their halves in parallel.
//! [`Bvh::rebuild`] reuses the storage for the next pose. The connectivity the sign
//! needs ([`MeshTopology`]) depends only on the index buffer and is computed once and
//! shared by every pose ([`Bvh::build_with_topology`]); what only some queries need
//! (winding-number dipoles, vertex pseudo-normals, per-triangle sheet values) is computed
//! on first use.
//!
//! All batched queries split their input into fixed chunks over the rayon pool and give
//! the same answers as one-by-one queries.
//!
//! Submodules: `boxtree` (the tree shared with the k-d tree), `triangle` (per-triangle
//! primitives), `topology`, `winding` (fast winding numbers), `sign` (signed distance),
//! `testing` (test meshes, samplers, brute forces).

pub(crate) mod boxtree;
mod sign;
#[doc(hidden)]
pub mod testing;
mod topology;
mod triangle;
mod winding;

use std::sync::{Arc, OnceLock};

use rayon::prelude::*;

use boxtree::{larger3, smaller3, BoxTree, Link, NearestVisitor, STACK_DEPTH};

use crate::error::GeometryError;
use crate::mesh::TriMesh;
use crate::vec3::{self, Vec3};

pub use sign::{SignMethod, SignedClosestPoint, SignedDistanceOptions};
pub use topology::{MeshTopology, NO_TRIANGLE};
pub use triangle::{
    closest_on_triangle, ray_triangle, solid_angle_fraction, Feature, TriangleClosest,
};
pub use winding::DEFAULT_BETA;

/// Largest number of triangles in a leaf. Leaf triangles are screened by their own boxes
/// before the exact closest-point test, which makes bigger leaves cheap: 8 measured ~5%
/// faster per query than 4 on the body-like mesh and saves a level of the build.
pub const LEAF_TRIANGLES: usize = 8;

/// Queries handed to one rayon task (see the k-d tree's chunk for the trade-off).
const QUERY_CHUNK: usize = 1024;

/// Parameter `t` where a ray enters box `[lo, hi]` within `[t_min, t_max]`, `None` when
/// it misses. `inverse` is 1 / direction per axis, infinite for zero components: a ray
/// parallel to a slab is inside it everywhere or nowhere, and is tested as such rather
/// than through the NaN that `0 * inf` gives for an origin on the slab's plane.
#[inline]
fn ray_enters_box(
    lo: Vec3,
    hi: Vec3,
    origin: Vec3,
    inverse: Vec3,
    t_min: f32,
    t_max: f32,
) -> Option<f32> {
    let mut enter = t_min;
    let mut exit = t_max;
    for axis in 0..3 {
        if inverse[axis].is_infinite() {
            if origin[axis] < lo[axis] || origin[axis] > hi[axis] {
                return None;
            }
            continue;
        }
        let t0 = (lo[axis] - origin[axis]) * inverse[axis];
        let t1 = (hi[axis] - origin[axis]) * inverse[axis];
        enter = enter.max(t0.min(t1));
        exit = exit.min(t0.max(t1));
    }
    (enter <= exit).then_some(enter)
}

/// The closest point of a mesh to a query.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClosestPoint {
    /// Index of the triangle in the mesh.
    pub triangle: u32,
    /// Which part of the triangle the point lies on (corners in the mesh's order).
    pub feature: Feature,
    /// Weights of the triangle's three corners, in the mesh's order.
    pub barycentric: [f32; 3],
    pub point: Vec3,
    pub distance_squared: f32,
}

/// A ray `origin + t * direction` for `t` in `[t_min, t_max]`. `direction` need not be a
/// unit vector; `t` is measured in multiples of it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ray {
    pub origin: Vec3,
    pub direction: Vec3,
    pub t_min: f32,
    pub t_max: f32,
}

/// Where a ray first meets the mesh.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RayHit {
    pub t: f32,
    /// Index of the triangle in the mesh.
    pub triangle: u32,
    /// Weights of the triangle's corners, in the mesh's order, at the hit point.
    pub barycentric: [f32; 3],
}

/// BVH over the triangles of one mesh, with what signed distance and winding numbers
/// need.
///
/// Invariant: `corners[i]` are the corner positions of mesh triangle `items[i].1` (leaf
/// order), which the tree's item ranges index, and `positions_of_ids` inverts that;
/// `topology` matches the mesh. What only some queries need (winding-number dipoles,
/// vertex pseudo-normals, sheet values) is computed on first use, so the build itself
/// stays a few linear passes.
#[derive(Debug)]
pub struct Bvh {
    tree: BoxTree,
    /// (centroid, mesh triangle) in leaf order; the build's work array, kept for rebuilds.
    items: Vec<(Vec3, u32)>,
    corners: Vec<[Vec3; 3]>,
    /// Leaf position of each mesh triangle (inverse of `items[i].1`).
    positions_of_ids: Vec<u32>,
    winding: OnceLock<winding::WindingData>,
    topology: Arc<MeshTopology>,
    sign: sign::SignData,
}

impl Bvh {
    /// Builds the hierarchy for `mesh` (validated first), computing its connectivity. For
    /// many poses of one mesh, compute a [`MeshTopology`] once and use
    /// [`Bvh::build_with_topology`] or [`Bvh::rebuild`].
    pub fn build(mesh: &TriMesh) -> Result<Bvh, GeometryError> {
        let topology = Arc::new(MeshTopology::new(mesh)?);
        Self::build_with_topology(mesh, topology)
    }

    /// Builds the hierarchy reusing `topology`, which must have been computed for a mesh
    /// with the same index buffer and vertex count (checked: a mismatch is an error). Only
    /// the vertex positions are checked beyond that (finite); triangles that a pose
    /// squeezes to zero area are tolerated by every query.
    pub fn build_with_topology(
        mesh: &TriMesh,
        topology: Arc<MeshTopology>,
    ) -> Result<Bvh, GeometryError> {
        let mut bvh = Bvh {
            tree: BoxTree::empty(),
            items: Vec::new(),
            corners: Vec::new(),
            positions_of_ids: Vec::new(),
            winding: OnceLock::new(),
            sign: sign::SignData::new(0, 0),
            topology,
        };
        bvh.rebuild(mesh)?;
        Ok(bvh)
    }

    /// Rebuilds for a new pose of the same mesh (same triangles and vertex count as this
    /// hierarchy's topology) in this hierarchy's storage. On error `self` is unchanged.
    pub fn rebuild(&mut self, mesh: &TriMesh) -> Result<(), GeometryError> {
        if !self.topology.matches(mesh) {
            return Err(GeometryError::Invalid(
                "the mesh topology given to the BVH was computed for other triangles".into(),
            ));
        }
        if let Some(index) = mesh
            .positions
            .iter()
            .position(|p| !p.iter().all(|c| c.is_finite()))
        {
            return Err(GeometryError::NonFiniteVertex {
                index,
                value: mesh.positions[index],
            });
        }
        let corners_of = |t: u32| mesh.triangles[t as usize].map(|v| mesh.positions[v as usize]);
        self.items.clear();
        self.items
            .extend(mesh.triangles.iter().enumerate().map(|(t, corners)| {
                let [a, b, c] = corners.map(|v| mesh.positions[v as usize]);
                (
                    vec3::scale(vec3::add(vec3::add(a, b), c), 1.0 / 3.0),
                    t as u32,
                )
            }));
        self.corners.resize(self.items.len(), [[0.0; 3]; 3]);
        self.tree
            .rebuild(&mut self.items, &mut self.corners, LEAF_TRIANGLES, &|t| {
                let [a, b, c] = corners_of(t);
                let lo = smaller3(smaller3(a, b), c);
                let hi = larger3(larger3(a, b), c);
                (lo, hi, [a, b, c])
            });
        self.positions_of_ids.resize(self.items.len(), 0);
        for (position, &(_, t)) in self.items.iter().enumerate() {
            self.positions_of_ids[t as usize] = position as u32;
        }
        self.winding = OnceLock::new();
        self.sign = sign::SignData::new(mesh.positions.len(), self.items.len());
        Ok(())
    }

    /// Mesh triangle at leaf position `position`.
    #[inline]
    fn id(&self, position: usize) -> u32 {
        self.items[position].1
    }

    /// Number of triangles.
    pub fn triangle_count(&self) -> usize {
        self.items.len()
    }

    /// Connectivity used by the sign, for building the next pose of the same mesh.
    pub fn topology(&self) -> &Arc<MeshTopology> {
        &self.topology
    }

    /// Closest point of the mesh to `query`; `None` only for a non-finite query. Of
    /// several equally close triangles one is returned, the same one on every call.
    pub fn closest_point(&self, query: Vec3) -> Option<ClosestPoint> {
        self.closest_point_within(query, f32::INFINITY)
    }

    /// Closest point no farther than `max_distance` (inclusive), `None` when there is none
    /// (or the query is not finite). A small bound makes far queries cheap.
    pub fn closest_point_within(&self, query: Vec3, max_distance: f32) -> Option<ClosestPoint> {
        if !query.iter().all(|c| c.is_finite()) {
            return None;
        }
        let (position, found) = self.closest_in_tree(query, max_distance * max_distance)?;
        Some(ClosestPoint {
            triangle: self.id(position),
            feature: found.feature,
            barycentric: found.barycentric,
            point: found.point,
            distance_squared: found.distance_squared,
        })
    }

    /// Closest points of many queries in parallel; `max_distance` as in
    /// [`Bvh::closest_point_within`]. Errors for a negative or NaN bound.
    pub fn closest_points(
        &self,
        queries: &[Vec3],
        max_distance: Option<f32>,
    ) -> Result<Vec<Option<ClosestPoint>>, GeometryError> {
        let bound = validate_bound(max_distance, "closest-point")?;
        let mut out = vec![None; queries.len()];
        queries
            .par_chunks(QUERY_CHUNK)
            .zip(out.par_chunks_mut(QUERY_CHUNK))
            .for_each(|(q, o)| {
                for (q, o) in q.iter().zip(o) {
                    *o = self.closest_point_within(*q, bound);
                }
            });
        Ok(out)
    }

    /// Nearest-first search; returns the leaf position of the best triangle with its
    /// closest point.
    fn closest_in_tree(&self, q: Vec3, bound_squared: f32) -> Option<(usize, TriangleClosest)> {
        let mut visitor = ClosestTriangle {
            q,
            corners: &self.corners,
            bound_squared,
            best: None,
        };
        self.tree.nearest_first(q, &mut visitor);
        visitor.best
    }

    /// First hit of `ray` with any triangle (either side), `None` when it misses, the ray
    /// is not finite or its direction is zero.
    pub fn first_hit(&self, ray: &Ray) -> Option<RayHit> {
        let finite = ray
            .origin
            .iter()
            .chain(&ray.direction)
            .all(|c| c.is_finite());
        if !finite
            || vec3::norm_squared(ray.direction) == 0.0
            || ray.t_min.is_nan()
            || ray.t_max.is_nan()
            || ray.t_min > ray.t_max
        {
            return None;
        }
        let inverse = ray.direction.map(|d| 1.0 / d);
        let mut best: Option<(usize, f32, [f32; 3])> = None;
        let mut t_max = ray.t_max;
        let tree = &self.tree;
        let mut stack = [Link::default(); STACK_DEPTH];
        let mut depth = 0;
        if ray_enters_box(
            tree.root_lo,
            tree.root_hi,
            ray.origin,
            inverse,
            ray.t_min,
            t_max,
        )
        .is_some()
        {
            stack[0] = tree.root;
            depth = 1;
        }
        while depth > 0 {
            depth -= 1;
            let link = stack[depth];
            if link.is_leaf() {
                for position in link.items() {
                    if let Some((t, barycentric)) =
                        ray_triangle(ray.origin, ray.direction, self.corners[position])
                    {
                        if t >= ray.t_min && t <= t_max {
                            t_max = t;
                            best = Some((position, t, barycentric));
                        }
                    }
                }
                continue;
            }
            let node = &tree.nodes[link.first as usize];
            let enter = [0, 1].map(|c| {
                ray_enters_box(
                    node.lo[c], node.hi[c], ray.origin, inverse, ray.t_min, t_max,
                )
            });
            // Push the farther child first so the nearer one is searched first and shrinks
            // `t_max` for the other. A child pushed before `t_max` shrank is searched with
            // the smaller `t_max` (triangle hits beyond it are rejected), just less pruned.
            match enter {
                [Some(l), Some(r)] => {
                    let near = usize::from(r < l);
                    stack[depth] = node.child[1 - near];
                    stack[depth + 1] = node.child[near];
                    depth += 2;
                }
                [Some(_), None] => {
                    stack[depth] = node.child[0];
                    depth += 1;
                }
                [None, Some(_)] => {
                    stack[depth] = node.child[1];
                    depth += 1;
                }
                [None, None] => {}
            }
        }
        best.map(|(position, t, barycentric)| RayHit {
            t,
            triangle: self.id(position),
            barycentric,
        })
    }

    /// First hits of many rays in parallel.
    pub fn first_hits(&self, rays: &[Ray]) -> Vec<Option<RayHit>> {
        let mut out = vec![None; rays.len()];
        rays.par_chunks(QUERY_CHUNK)
            .zip(out.par_chunks_mut(QUERY_CHUNK))
            .for_each(|(r, o)| {
                for (r, o) in r.iter().zip(o) {
                    *o = self.first_hit(r);
                }
            });
        out
    }

    /// Calls `visit` with the leaf position of every triangle whose node box overlaps the
    /// box `[lo, hi]`.
    fn for_each_overlapping(&self, lo: Vec3, hi: Vec3, mut visit: impl FnMut(usize)) {
        let overlaps = |l: Vec3, h: Vec3| (0..3).all(|a| l[a] <= hi[a] && lo[a] <= h[a]);
        let tree = &self.tree;
        if !overlaps(tree.root_lo, tree.root_hi) {
            return;
        }
        let mut stack = [Link::default(); STACK_DEPTH];
        stack[0] = tree.root;
        let mut depth = 1;
        while depth > 0 {
            depth -= 1;
            let link = stack[depth];
            if link.is_leaf() {
                link.items().for_each(&mut visit);
                continue;
            }
            let node = &tree.nodes[link.first as usize];
            for c in 0..2 {
                if overlaps(node.lo[c], node.hi[c]) {
                    stack[depth] = node.child[c];
                    depth += 1;
                }
            }
        }
    }
}

/// Nearest-first visitor keeping the closest triangle so far.
struct ClosestTriangle<'a> {
    q: Vec3,
    corners: &'a [[Vec3; 3]],
    bound_squared: f32,
    best: Option<(usize, TriangleClosest)>,
}

impl NearestVisitor for ClosestTriangle<'_> {
    #[inline]
    fn bound(&self) -> f32 {
        self.best
            .map_or(self.bound_squared, |(_, c)| c.distance_squared)
    }

    #[inline]
    fn visit_leaf(&mut self, items: std::ops::Range<usize>) {
        for position in items {
            let [a, b, c] = self.corners[position];
            // The triangle's own box is a cheap lower bound that spares most exact tests
            // (about 60% on the body-like mesh in the 15 cm band).
            let lo = smaller3(smaller3(a, b), c);
            let hi = larger3(larger3(a, b), c);
            if boxtree::box_distance_squared(lo, hi, self.q) > self.bound() {
                continue;
            }
            let c = closest_on_triangle(self.q, [a, b, c]);
            // Strictly closer replaces; the first triangle within the bound is taken even
            // at exactly the bound, so "within max distance" is inclusive.
            if c.distance_squared <= self.bound()
                && self
                    .best
                    .is_none_or(|(_, b)| c.distance_squared < b.distance_squared)
            {
                self.best = Some((position, c));
            }
        }
    }
}

/// The distance bound an optional maximum stands for (`+inf` without one).
fn validate_bound(max_distance: Option<f32>, what: &str) -> Result<f32, GeometryError> {
    match max_distance {
        None => Ok(f32::INFINITY),
        Some(d) if d >= 0.0 => Ok(d),
        Some(d) => Err(GeometryError::Invalid(format!(
            "{what} maximum distance must be a non-negative number, got {d}"
        ))),
    }
}
