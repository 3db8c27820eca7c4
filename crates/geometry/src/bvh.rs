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
//! the same answers as one-by-one queries. Batched closest points and signed distances
//! take the queries in Morton order, search two at a time (their latency chains
//! overlap) and start each search from the triangle found for the previous pair, which
//! for nearby queries is a tight bound from the start; ties between equally close
//! triangles go to the smallest mesh index, so neither order nor start can change an
//! answer.
//!
//! The median selections are half of a build; `cargo bench -p avatargen-geometry` and
//! `avatargen bench geometry` measure builds and queries.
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

/// Largest number of triangles in a leaf. Leaf triangles are screened by their own boxes,
/// four at a time, before the exact closest-point test, which makes bigger leaves cheap:
/// 16 (leaves of 10 on the body-like mesh) measured ~5% faster signed distances than 8
/// and saves a level of the build (~10% of it); 24 saves another level but costs ~20%
/// more instructions per query.
pub const LEAF_TRIANGLES: usize = 16;

/// Width of the leaf screen: four f32 lanes fill one SSE register.
const LANES: usize = 4;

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
/// order), which the tree's item ranges index;
/// `topology` matches the mesh. What only some queries need (winding-number dipoles,
/// vertex pseudo-normals, sheet values) is computed on first use, so the build itself
/// stays a few linear passes.
#[derive(Debug)]
pub struct Bvh {
    tree: BoxTree,
    /// (centroid, mesh triangle) in leaf order; the build's work array, kept for rebuilds.
    items: Vec<(Vec3, u32)>,
    corners: Vec<[Vec3; 3]>,
    /// Triangle boxes in leaf order, one array per axis (`box_lo[axis][position]`), so
    /// a leaf's boxes are screened a few lanes at a time; followed by `LANES - 1`
    /// padding entries, so a leaf at the end can be read in whole lanes.
    box_lo: [Vec<f32>; 3],
    box_hi: [Vec<f32>; 3],
    winding: OnceLock<winding::WindingData>,
    topology: Arc<MeshTopology>,
    /// What the sign needs beyond the tree, made on first use: most poses of a
    /// renderer never ask for a sign, and the build is the per-pose cost.
    sign: OnceLock<sign::SignData>,
    vertex_count: usize,
    /// Bound on the rounding error of a closest-point distance, metres (see `inflate`).
    slack: f32,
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
            box_lo: Default::default(),
            box_hi: Default::default(),
            winding: OnceLock::new(),
            sign: OnceLock::new(),
            vertex_count: 0,
            topology,
            slack: 0.0,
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
        let n = self.items.len();
        self.corners.resize(n, [[0.0; 3]; 3]);
        // The box columns are padded for the leaf screen's lanes (see `box_lo`).
        for column in self.box_lo.iter_mut().chain(&mut self.box_hi) {
            column.resize(n + LANES - 1, 0.0);
        }
        let [lo_x, lo_y, lo_z] = &mut self.box_lo;
        let [hi_x, hi_y, hi_z] = &mut self.box_hi;
        let outputs = LeafData {
            corners: &mut self.corners,
            lo: [&mut lo_x[..n], &mut lo_y[..n], &mut lo_z[..n]],
            hi: [&mut hi_x[..n], &mut hi_y[..n], &mut hi_z[..n]],
        };
        self.tree
            .rebuild(&mut self.items, outputs, LEAF_TRIANGLES, &|leaf, out| {
                let mut leaf_lo = [f32::INFINITY; 3];
                let mut leaf_hi = [f32::NEG_INFINITY; 3];
                let [lo_x, lo_y, lo_z] = out.lo;
                let [hi_x, hi_y, hi_z] = out.hi;
                let slots = out
                    .corners
                    .iter_mut()
                    .zip(lo_x.iter_mut().zip(lo_y.iter_mut().zip(lo_z)))
                    .zip(hi_x.iter_mut().zip(hi_y.iter_mut().zip(hi_z)));
                for (&(_, t), ((corners, (lx, (ly, lz))), (hx, (hy, hz)))) in leaf.iter().zip(slots)
                {
                    let [a, b, c] = corners_of(t);
                    let lo = smaller3(smaller3(a, b), c);
                    let hi = larger3(larger3(a, b), c);
                    *corners = [a, b, c];
                    (*lx, *ly, *lz) = (lo[0], lo[1], lo[2]);
                    (*hx, *hy, *hz) = (hi[0], hi[1], hi[2]);
                    leaf_lo = smaller3(leaf_lo, lo);
                    leaf_hi = larger3(leaf_hi, hi);
                }
                (leaf_lo, leaf_hi)
            });
        // Closest points are a few operations on coordinates, each off by at most an ulp
        // of the largest coordinate; 64 ulps is far more than they can add up to.
        let magnitude = self
            .tree
            .root_lo
            .iter()
            .chain(&self.tree.root_hi)
            .fold(0.0f32, |m, c| m.max(c.abs()));
        self.slack = 64.0 * f32::EPSILON * magnitude;
        self.winding = OnceLock::new();
        self.sign = OnceLock::new();
        self.vertex_count = mesh.positions.len();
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
    /// several equally close triangles the one with the smallest mesh index is returned
    /// (as a brute force over the triangles in order finds it), on every call and in
    /// batched queries alike.
    pub fn closest_point(&self, query: Vec3) -> Option<ClosestPoint> {
        self.closest_point_within(query, f32::INFINITY)
    }

    /// Closest point no farther than `max_distance` (inclusive), `None` when there is none
    /// (or the query is not finite). A small bound makes far queries cheap.
    pub fn closest_point_within(&self, query: Vec3, max_distance: f32) -> Option<ClosestPoint> {
        self.closest_point_from(query, max_distance, &mut None)
    }

    /// [`Bvh::closest_point_within`] starting from the triangle at leaf position `*warm`
    /// (when set), the previous answer of a coherent batch, which is then updated. The
    /// start only bounds the search, so the answer is the same without it.
    fn closest_point_from(
        &self,
        query: Vec3,
        max_distance: f32,
        warm: &mut Option<usize>,
    ) -> Option<ClosestPoint> {
        if !query.iter().all(|c| c.is_finite()) {
            return None;
        }
        let (position, found) = self.closest_in_tree(query, max_distance * max_distance, *warm)?;
        *warm = Some(position);
        Some(self.closest_point_at(position, found))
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
        self.map_coherent(queries, &mut out, bound, |_, closest| closest);
        Ok(out)
    }

    /// `out[i] = finish(queries[i], closest point of queries[i] within max_distance)` for
    /// every query, in parallel chunks of queries taken in Morton order. Within a chunk,
    /// queries are searched two at a time (`BoxTree::nearest_first_pair`), each seeded
    /// with the triangle found for the pair before: nearby queries have nearby answers,
    /// so every search starts with a tight bound. Results do not depend on the order.
    fn map_coherent<T: Send + Sync + Copy>(
        &self,
        queries: &[Vec3],
        out: &mut [T],
        max_distance: f32,
        finish: impl Fn(Vec3, Option<ClosestPoint>) -> T + Sync,
    ) {
        debug_assert_eq!(queries.len(), out.len());
        let order = boxtree::morton_order(queries, self.tree.root_lo, self.tree.root_hi);
        let sorted: Vec<T> = order
            .par_chunks(QUERY_CHUNK)
            .flat_map_iter(|chunk| {
                let mut warm = None;
                let mut values = Vec::with_capacity(chunk.len());
                for rows in chunk.chunks(2) {
                    let q = [rows[0], rows[rows.len() - 1]].map(|i| queries[i as usize]);
                    let found = self.closest_pair_from(q, max_distance, &mut warm);
                    for (j, _) in rows.iter().enumerate() {
                        values.push(finish(q[j], found[j]));
                    }
                }
                values
            })
            .collect();
        for (&i, value) in order.iter().zip(sorted) {
            out[i as usize] = value;
        }
    }

    /// [`Bvh::closest_point_from`] for two queries searched in turns; `warm` becomes the
    /// last answer found.
    fn closest_pair_from(
        &self,
        q: [Vec3; 2],
        max_distance: f32,
        warm: &mut Option<usize>,
    ) -> [Option<ClosestPoint>; 2] {
        let finite = q.map(|q| q.iter().all(|c| c.is_finite()));
        let mut visitors = [0, 1].map(|j| {
            let mut visitor = self.closest_visitor(q[j], max_distance * max_distance);
            if finite[j] {
                if let Some(position) = *warm {
                    visitor.offer(position, closest_on_triangle(q[j], self.corners[position]));
                }
            } else {
                // Nothing is within a negative bound: the search visits nothing.
                (visitor.max_squared, visitor.screen) = (-1.0, -1.0);
            }
            visitor
        });
        let [first, second] = &mut visitors;
        self.tree.nearest_first_pair(q, [first, second]);
        let found = visitors.map(|v| v.best);
        for (position, _) in found.iter().flatten() {
            *warm = Some(*position);
        }
        found.map(|found| found.map(|(position, c)| self.closest_point_at(position, c)))
    }

    fn closest_point_at(&self, position: usize, found: TriangleClosest) -> ClosestPoint {
        ClosestPoint {
            triangle: self.id(position),
            feature: found.feature,
            barycentric: found.barycentric,
            point: found.point,
            distance_squared: found.distance_squared,
        }
    }

    fn closest_visitor(&self, q: Vec3, bound_squared: f32) -> ClosestTriangle<'_> {
        ClosestTriangle {
            q,
            corners: &self.corners,
            items: &self.items,
            box_lo: &self.box_lo,
            box_hi: &self.box_hi,
            max_squared: bound_squared,
            best: None,
            best_id: u32::MAX,
            screen: inflate(bound_squared, self.slack),
            slack: self.slack,
        }
    }

    /// Nearest-first search; returns the leaf position of the best triangle with its
    /// closest point. `warm` (a leaf position) seeds the best so far.
    fn closest_in_tree(
        &self,
        q: Vec3,
        bound_squared: f32,
        warm: Option<usize>,
    ) -> Option<(usize, TriangleClosest)> {
        let mut visitor = self.closest_visitor(q, bound_squared);
        if let Some(position) = warm {
            visitor.offer(position, closest_on_triangle(q, self.corners[position]));
        }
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
                    node.lo(c),
                    node.hi(c),
                    ray.origin,
                    inverse,
                    ray.t_min,
                    t_max,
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
                if overlaps(node.lo(c), node.hi(c)) {
                    stack[depth] = node.child[c];
                    depth += 1;
                }
            }
        }
    }
}

/// What the build stores per leaf position: corners and the box columns.
struct LeafData<'a> {
    corners: &'a mut [[Vec3; 3]],
    lo: [&'a mut [f32]; 3],
    hi: [&'a mut [f32]; 3],
}

impl boxtree::LeafOutputs for LeafData<'_> {
    fn len(&self) -> usize {
        self.corners.len()
    }

    fn split_at(self, mid: usize) -> (Self, Self) {
        let (corners_left, corners_right) = self.corners.split_at_mut(mid);
        let [lo_x, lo_y, lo_z] = self.lo.map(|c| c.split_at_mut(mid));
        let [hi_x, hi_y, hi_z] = self.hi.map(|c| c.split_at_mut(mid));
        (
            LeafData {
                corners: corners_left,
                lo: [lo_x.0, lo_y.0, lo_z.0],
                hi: [hi_x.0, hi_y.0, hi_z.0],
            },
            LeafData {
                corners: corners_right,
                lo: [lo_x.1, lo_y.1, lo_z.1],
                hi: [hi_x.1, hi_y.1, hi_z.1],
            },
        )
    }
}

/// Nearest-first visitor keeping the closest triangle so far.
struct ClosestTriangle<'a> {
    q: Vec3,
    corners: &'a [[Vec3; 3]],
    items: &'a [(Vec3, u32)],
    box_lo: &'a [Vec<f32>; 3],
    box_hi: &'a [Vec<f32>; 3],
    /// Squared maximum distance (inclusive).
    max_squared: f32,
    best: Option<(usize, TriangleClosest)>,
    /// Mesh index of the best triangle (ties go to the smaller).
    best_id: u32,
    /// Pruning bound: the best squared distance so far (or the maximum) widened by
    /// `slack`, see [`inflate`].
    screen: f32,
    slack: f32,
}

impl ClosestTriangle<'_> {
    /// Takes the triangle at `position` when it is within the maximum distance and
    /// closer than the best so far, or as close with a smaller mesh index: the result is
    /// the minimum of (distance, index), whatever order the triangles come in.
    #[inline]
    fn offer(&mut self, position: usize, c: TriangleClosest) {
        if c.distance_squared > self.max_squared {
            return;
        }
        let better = match self.best {
            None => true,
            Some((_, b)) => {
                c.distance_squared < b.distance_squared
                    || (c.distance_squared == b.distance_squared
                        && self.items[position].1 < self.best_id)
            }
        };
        if better {
            self.best = Some((position, c));
            self.best_id = self.items[position].1;
            self.screen = inflate(c.distance_squared, self.slack);
        }
    }
}

/// `(sqrt(d2) + slack)^2`: a squared distance widened by the rounding error that box
/// distances and closest-point distances can differ by. Boxes and triangles are pruned
/// against the widened value, so no triangle as close as the best so far is ever lost
/// to rounding, and the (distance, index) minimum does not depend on search order or on
/// how tight the starting bound was.
#[inline]
fn inflate(d2: f32, slack: f32) -> f32 {
    let d = d2.sqrt() + slack;
    d * d
}

impl NearestVisitor for ClosestTriangle<'_> {
    #[inline]
    fn bound(&self) -> f32 {
        self.screen
    }

    #[inline]
    fn visit_leaf(&mut self, items: std::ops::Range<usize>) {
        // The triangles' own boxes are a cheap lower bound that spares most exact tests
        // (about 75% on the body-like mesh in the 15 cm band); all of a leaf's box
        // distances are computed at once, in lanes.
        let mut box_d2 = [0.0f32; LEAF_TRIANGLES + LANES - 1];
        let (start, count) = (items.start, items.len());
        let q = self.q;
        let mut lane = 0;
        while lane < count {
            let at = start + lane;
            let d2: &mut [f32; LANES] = (&mut box_d2[lane..lane + LANES])
                .try_into()
                .expect("lanes fit the leaf");
            for ((lo, hi), &q) in self.box_lo.iter().zip(self.box_hi).zip(&q) {
                let lo: &[f32; LANES] = lo[at..at + LANES].try_into().expect("lanes are padded");
                let hi: &[f32; LANES] = hi[at..at + LANES].try_into().expect("lanes are padded");
                for l in 0..LANES {
                    let below = lo[l] - q;
                    let above = q - hi[l];
                    let d = if below > above { below } else { above };
                    let d = if d > 0.0 { d } else { 0.0 };
                    d2[l] += d * d;
                }
            }
            lane += LANES;
        }
        for (position, &d2) in items.zip(&box_d2) {
            if d2 <= self.screen {
                let closest = closest_on_triangle(q, self.corners[position]);
                self.offer(position, closest);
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
