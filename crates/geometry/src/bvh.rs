//! Bounding volume hierarchy over the triangles of a mesh: closest point, ray first hit,
//! generalised winding number and signed distance (the renderer's body SDF `d_o(x)`).
//!
//! The posed body changes with every sample, so the hierarchy is rebuilt per body and the
//! build is kept to a few linear passes: each node splits its triangles at the median
//! centroid along the longest axis of the centroids (`select_nth_unstable`), leaves hold
//! at most [`LEAF_TRIANGLES`] triangles, nodes live in one flat pre-order array. The
//! connectivity the sign needs ([`MeshTopology`]) depends only on the index buffer and
//! can be computed once and shared by every pose ([`Bvh::build_with_topology`]).
//!
//! Submodules: `triangle` (per-triangle primitives), `topology`, `winding` (fast
//! winding numbers), `sign` (signed distance), `testing` (test meshes, brute forces).

mod sign;
#[doc(hidden)]
pub mod testing;
mod topology;
mod triangle;
mod winding;

use std::sync::Arc;

use rayon::prelude::*;

use crate::error::GeometryError;
use crate::mesh::TriMesh;
use crate::vec3::{self, Vec3};

pub use sign::{SignMethod, SignedDistanceOptions};
pub use topology::{MeshTopology, NO_TRIANGLE};
pub use triangle::{
    closest_on_triangle, ray_triangle, solid_angle_fraction, Feature, TriangleClosest,
};
pub use winding::DEFAULT_BETA;

/// Largest number of triangles in a leaf.
pub const LEAF_TRIANGLES: usize = 4;

/// Queries handed to one rayon task (see the k-d tree's chunk for the trade-off).
const QUERY_CHUNK: usize = 1024;

/// Depth of the traversal stacks. A median split halves every range, so a tree over
/// fewer than 2^32 triangles is under 32 levels deep and a stack of 64 never overflows.
const STACK_DEPTH: usize = 64;

/// One node: a box and either two children or a run of triangles.
///
/// `count == 0`: inner node, left child at the next index, right child at `offset`.
/// `count > 0`: leaf holding triangles `offset..offset + count` in leaf order.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Node {
    lo: Vec3,
    count: u32,
    hi: Vec3,
    offset: u32,
}

impl Node {
    #[inline]
    fn is_leaf(&self) -> bool {
        self.count > 0
    }

    #[inline]
    fn triangle_range(&self) -> std::ops::Range<usize> {
        self.offset as usize..(self.offset + self.count) as usize
    }

    /// Squared distance from `q` to the box (zero inside).
    #[inline]
    fn distance_squared(&self, q: Vec3) -> f32 {
        let mut d2 = 0.0;
        for axis in 0..3 {
            let below = self.lo[axis] - q[axis];
            let above = q[axis] - self.hi[axis];
            let d = below.max(above).max(0.0);
            d2 += d * d;
        }
        d2
    }

    /// Parameter interval `[enter, exit]` of a ray inside the box, clipped to
    /// `[t_min, t_max]`; `None` when the ray misses. `inverse` is 1 / direction per axis
    /// (infinite for zero components, which the min/max below absorb).
    #[inline]
    fn ray_interval(&self, origin: Vec3, inverse: Vec3, t_min: f32, t_max: f32) -> Option<f32> {
        let mut enter = t_min;
        let mut exit = t_max;
        for axis in 0..3 {
            let t0 = (self.lo[axis] - origin[axis]) * inverse[axis];
            let t1 = (self.hi[axis] - origin[axis]) * inverse[axis];
            // `min`/`max` ignore the NaN of 0 * inf (origin on a slab plane, direction
            // parallel to it), which keeps such rays inside that slab, as they are.
            enter = enter.max(t0.min(t1));
            exit = exit.min(t0.max(t1));
        }
        (enter <= exit).then_some(enter)
    }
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
/// Invariant: `corners[i]` are the corner positions of mesh triangle `ids[i]` (leaf
/// order); every leaf's triangles form a run of `corners`; each node's box holds all
/// its triangles; `dipoles[n]` summarises node `n`'s triangles; `topology` matches the
/// mesh.
#[derive(Debug)]
pub struct Bvh {
    nodes: Vec<Node>,
    corners: Vec<[Vec3; 3]>,
    ids: Vec<u32>,
    /// Leaf position of each mesh triangle (inverse of `ids`).
    positions_of_ids: Vec<u32>,
    dipoles: Vec<winding::Dipole>,
    topology: Arc<MeshTopology>,
    sign: sign::SignData,
}

impl Bvh {
    /// Builds the hierarchy and the sign data for `mesh` (validated first), computing its
    /// connectivity. For many poses of one mesh, compute a [`MeshTopology`] once and use
    /// [`Bvh::build_with_topology`].
    pub fn build(mesh: &TriMesh) -> Result<Bvh, GeometryError> {
        mesh.validate()?;
        let topology = Arc::new(MeshTopology::new(mesh));
        Self::build_checked(mesh, topology)
    }

    /// Builds the hierarchy reusing `topology`, which must have been computed for a mesh
    /// with the same index buffer (checked: a mismatch is an error).
    pub fn build_with_topology(
        mesh: &TriMesh,
        topology: Arc<MeshTopology>,
    ) -> Result<Bvh, GeometryError> {
        mesh.validate()?;
        if !topology.matches(mesh) {
            return Err(GeometryError::Invalid(
                "the mesh topology given to the BVH was computed for other triangles".into(),
            ));
        }
        Self::build_checked(mesh, topology)
    }

    fn build_checked(mesh: &TriMesh, topology: Arc<MeshTopology>) -> Result<Bvh, GeometryError> {
        if mesh.triangles.len() >= u32::MAX as usize {
            return Err(GeometryError::Invalid(format!(
                "a BVH holds fewer than {} triangles, got {}",
                u32::MAX,
                mesh.triangles.len()
            )));
        }
        let triangle_corners: Vec<[Vec3; 3]> = (0..mesh.triangles.len())
            .map(|t| mesh.triangle_vertices(t))
            .collect();
        let mut items: Vec<(Vec3, u32)> = triangle_corners
            .iter()
            .enumerate()
            .map(|(t, &[a, b, c])| (vec3::scale(vec3::add(vec3::add(a, b), c), 1.0 / 3.0), t as u32))
            .collect();
        let mut nodes = Vec::with_capacity(2 * mesh.triangles.len() / LEAF_TRIANGLES * 2 + 1);
        build_range(&mut items, 0, &triangle_corners, &mut nodes);
        let ids: Vec<u32> = items.iter().map(|&(_, t)| t).collect();
        let corners: Vec<[Vec3; 3]> = ids.iter().map(|&t| triangle_corners[t as usize]).collect();
        let mut positions_of_ids = vec![0u32; ids.len()];
        for (position, &t) in ids.iter().enumerate() {
            positions_of_ids[t as usize] = position as u32;
        }
        let dipoles = winding::node_dipoles(&nodes, &corners);
        let sign = sign::SignData::new(mesh, &triangle_corners, &topology);
        Ok(Bvh {
            nodes,
            corners,
            ids,
            positions_of_ids,
            dipoles,
            topology,
            sign,
        })
    }

    /// Number of triangles.
    pub fn triangle_count(&self) -> usize {
        self.ids.len()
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
        let triangle = self.ids[position];
        Some(ClosestPoint {
            triangle,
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

    /// Depth-first search, nearer child first, pruning boxes farther than the best so far.
    /// Returns the leaf position of the best triangle with its closest point.
    fn closest_in_tree(&self, q: Vec3, bound_squared: f32) -> Option<(usize, TriangleClosest)> {
        let mut best: Option<(usize, TriangleClosest)> = None;
        let mut best_d2 = bound_squared;
        let root_d2 = self.nodes[0].distance_squared(q);
        if !(root_d2 <= best_d2) {
            return None;
        }
        let mut stack = [(0u32, 0.0f32); STACK_DEPTH];
        stack[0] = (0, root_d2);
        let mut depth = 1;
        while depth > 0 {
            depth -= 1;
            let (index, box_d2) = stack[depth];
            if box_d2 > best_d2 {
                continue;
            }
            let node = self.nodes[index as usize];
            if node.is_leaf() {
                for position in node.triangle_range() {
                    let c = closest_on_triangle(q, self.corners[position]);
                    if c.distance_squared < best_d2
                        || (best.is_none() && c.distance_squared <= best_d2)
                    {
                        best_d2 = c.distance_squared;
                        best = Some((position, c));
                    }
                }
                continue;
            }
            let (left, right) = (index + 1, node.offset);
            let left_d2 = self.nodes[left as usize].distance_squared(q);
            let right_d2 = self.nodes[right as usize].distance_squared(q);
            let (near, near_d2, far, far_d2) = if left_d2 <= right_d2 {
                (left, left_d2, right, right_d2)
            } else {
                (right, right_d2, left, left_d2)
            };
            if far_d2 <= best_d2 {
                stack[depth] = (far, far_d2);
                depth += 1;
            }
            if near_d2 <= best_d2 {
                stack[depth] = (near, near_d2);
                depth += 1;
            }
        }
        best
    }

    /// First hit of `ray` with any triangle (either side), `None` when it misses, the ray
    /// is not finite or its direction is zero.
    pub fn first_hit(&self, ray: &Ray) -> Option<RayHit> {
        let finite = ray.origin.iter().chain(&ray.direction).all(|c| c.is_finite());
        if !finite || vec3::norm_squared(ray.direction) == 0.0 || !(ray.t_min <= ray.t_max) {
            return None;
        }
        let inverse = ray.direction.map(|d| 1.0 / d);
        let mut best: Option<(usize, f32, [f32; 3])> = None;
        let mut t_max = ray.t_max;
        let mut stack = [0u32; STACK_DEPTH];
        let mut depth = 0;
        if self.nodes[0]
            .ray_interval(ray.origin, inverse, ray.t_min, t_max)
            .is_some()
        {
            depth = 1;
        }
        while depth > 0 {
            depth -= 1;
            let index = stack[depth];
            let node = self.nodes[index as usize];
            if node.is_leaf() {
                for position in node.triangle_range() {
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
            let (left, right) = (index + 1, node.offset);
            let enter_left =
                self.nodes[left as usize].ray_interval(ray.origin, inverse, ray.t_min, t_max);
            let enter_right =
                self.nodes[right as usize].ray_interval(ray.origin, inverse, ray.t_min, t_max);
            // Push the farther child first so the nearer one is searched first and shrinks
            // `t_max` for the other.
            match (enter_left, enter_right) {
                (Some(l), Some(r)) => {
                    let (near, far) = if l <= r { (left, right) } else { (right, left) };
                    stack[depth] = far;
                    stack[depth + 1] = near;
                    depth += 2;
                }
                (Some(_), None) => {
                    stack[depth] = left;
                    depth += 1;
                }
                (None, Some(_)) => {
                    stack[depth] = right;
                    depth += 1;
                }
                (None, None) => {}
            }
        }
        best.map(|(position, t, barycentric)| RayHit {
            t,
            triangle: self.ids[position],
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
        let mut stack = [0u32; STACK_DEPTH];
        let mut depth = 1;
        while depth > 0 {
            depth -= 1;
            let index = stack[depth];
            let node = self.nodes[index as usize];
            let overlaps = (0..3).all(|a| node.lo[a] <= hi[a] && lo[a] <= node.hi[a]);
            if !overlaps {
                continue;
            }
            if node.is_leaf() {
                node.triangle_range().for_each(&mut visit);
            } else {
                stack[depth] = index + 1;
                stack[depth + 1] = node.offset;
                depth += 2;
            }
        }
    }
}

/// Recursively splits `items` (centroid, triangle), which start at leaf position
/// `offset`, appends their nodes in pre-order and returns their box.
fn build_range(
    items: &mut [(Vec3, u32)],
    offset: usize,
    corners: &[[Vec3; 3]],
    nodes: &mut Vec<Node>,
) -> (Vec3, Vec3) {
    let me = nodes.len();
    if items.len() <= LEAF_TRIANGLES {
        let mut lo = [f32::INFINITY; 3];
        let mut hi = [f32::NEG_INFINITY; 3];
        for &(_, t) in items.iter() {
            for p in corners[t as usize] {
                lo = vec3::min(lo, p);
                hi = vec3::max(hi, p);
            }
        }
        nodes.push(Node {
            lo,
            count: items.len() as u32,
            hi,
            offset: offset as u32,
        });
        return (lo, hi);
    }
    let axis = crate::kdtree::longest_axis(items.iter().map(|(c, _)| *c));
    let mid = items.len() / 2;
    // Centroids of a validated mesh are finite, so `total_cmp` is the numeric order.
    items.select_nth_unstable_by(mid, |a, b| a.0[axis].total_cmp(&b.0[axis]));
    nodes.push(Node {
        lo: [0.0; 3],
        count: 0,
        hi: [0.0; 3],
        offset: 0,
    });
    let (left, right) = items.split_at_mut(mid);
    let (left_lo, left_hi) = build_range(left, offset, corners, nodes);
    let right_index = nodes.len() as u32;
    let (right_lo, right_hi) = build_range(right, offset + mid, corners, nodes);
    let (lo, hi) = (vec3::min(left_lo, right_lo), vec3::max(left_hi, right_hi));
    nodes[me] = Node {
        lo,
        count: 0,
        hi,
        offset: right_index,
    };
    (lo, hi)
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
