//! k-d tree over a 3D point set for nearest-neighbour queries (the renderer's "which posed
//! body vertices are nearest to this sample", asked millions of times per training step).
//!
//! The tree is rebuilt for every posed body, so the build is a handful of linear passes:
//! median splits with `select_nth_unstable` on the longest axis of each range, leaf
//! buckets of at most [`LEAF_SIZE`] points, one flat node array holding both children's
//! bounding boxes in each node, no per-node allocation; [`KdTree::rebuild`] reuses the
//! storage for the next pose, and ranges of 4096 points or more build their halves in
//! parallel. Queries are depth-first, nearer box first, pruned by box distance; a leaf's
//! distances are computed four lanes at a time from per-axis arrays.
//!
//! Batched queries ([`KdTree::knn_batch_into`]) take the queries in Morton order and bound
//! each search by the distance to the previous query's neighbours (k distinct points, so
//! the farthest of them bounds the k-th distance; points at exactly the bound are still
//! taken, so ties resolve as in a single query). For k = 1 two queries are searched in
//! turns so that their latency chains overlap.
//!
//! # Result order and ties
//!
//! Neighbours come sorted by squared distance, ascending; points at exactly the same
//! squared distance are ordered by their index in the input slice, smaller first. The
//! squared distance is always [`vec3::distance_squared`]`(query, point)` computed in `f32`
//! in that order of operations, so a brute force that uses the same function and the same
//! `(distance, index)` order agrees bit for bit.
//!
//! # Radius
//!
//! With `max_radius = Some(r)` only points with squared distance `<= r * r` count as
//! neighbours. Slots that no such point fills (all of them for a sample far from the body,
//! the trailing ones when fewer than `k` points are that close, or when `k` exceeds the
//! number of points) hold [`FAR_INDEX`] (`u32::MAX`) and [`FAR_DISTANCE`] (`+inf`), so the
//! renderer can skip those samples. A query point that is not finite is reported far in
//! every slot rather than giving garbage.

use rayon::prelude::*;

use crate::bvh::boxtree::{key_bounds, morton_order, BoxTree, NearestVisitor};
use crate::error::GeometryError;
use crate::vec3::{self, Vec3};

/// Index reported in slots that no neighbour within the radius fills.
pub const FAR_INDEX: u32 = u32::MAX;
/// Squared distance reported in slots that no neighbour within the radius fills.
pub const FAR_DISTANCE: f32 = f32::INFINITY;
/// Largest number of points in a leaf. Scanning a few more points is cheaper than
/// visiting more nodes: 16 measured best (by ~5% over 8) for 10k body vertices, k = 1..4;
/// 32 was no faster with the lane-wise leaf scan.
pub const LEAF_SIZE: usize = 16;

/// Queries handed to one rayon task: large enough to amortise task overhead, small
/// enough to balance two to a few dozen cores on a million samples.
const QUERY_CHUNK: usize = 2048;

/// A k-d tree over a point set.
///
/// Each inner node splits its points at the median along the longest axis of their box
/// and stores both children's boxes (the `BoxTree` shared with the BVH). The boxes are
/// what make the search fast on body vertices: they lie on a surface, so the points of a
/// k-d cell fill a thin slab of it, and the distance to their box is a far tighter bound
/// than the distance to the cell.
///
/// Invariant: `items` holds every input point with its input index, permuted into leaf
/// order, and the tree's item ranges index it.
#[derive(Debug, Clone)]
pub struct KdTree {
    tree: BoxTree,
    /// The build's work array, kept for rebuilds.
    items: Vec<(Vec3, u32)>,
    /// The points in leaf order, one array per axis, so that a leaf's distances are
    /// computed a few lanes at a time; followed by `LANES - 1` padding entries, so a leaf
    /// at the end can be read in whole lanes.
    xs: Vec<f32>,
    ys: Vec<f32>,
    zs: Vec<f32>,
    /// Input index of each leaf-order point.
    ids: Vec<u32>,
    /// The points in input order, for the bound a batched query takes from its
    /// predecessor's neighbours.
    points: Vec<Vec3>,
}

/// Width of the leaf scan: four f32 lanes fill one SSE register.
const LANES: usize = 4;

impl KdTree {
    /// Builds the tree. Errors when the set is empty, holds a non-finite coordinate or has
    /// `u32::MAX` points or more (indices are `u32` and `u32::MAX` means "far").
    pub fn build(points: &[Vec3]) -> Result<KdTree, GeometryError> {
        let mut tree = KdTree {
            tree: BoxTree::empty(),
            items: Vec::new(),
            xs: Vec::new(),
            ys: Vec::new(),
            zs: Vec::new(),
            ids: Vec::new(),
            points: Vec::new(),
        };
        tree.rebuild(points)?;
        Ok(tree)
    }

    /// Rebuilds the tree for a new point set in the storage of this one (for the next
    /// posed body: no allocation when the count is unchanged). On error the tree is left
    /// unchanged.
    pub fn rebuild(&mut self, points: &[Vec3]) -> Result<(), GeometryError> {
        validate_points(points)?;
        self.items.clear();
        self.items
            .extend(points.iter().enumerate().map(|(i, &p)| (p, i as u32)));
        // Points need no per-leaf output: a slice of `()` costs no memory.
        let mut no_outputs = vec![(); points.len()];
        self.tree.rebuild(
            &mut self.items,
            &mut no_outputs[..],
            LEAF_SIZE,
            &|leaf, _| key_bounds(leaf),
        );
        self.points.clear();
        self.points.extend_from_slice(points);
        let padded = self.items.len() + LANES - 1;
        for (axis, column) in [&mut self.xs, &mut self.ys, &mut self.zs]
            .into_iter()
            .enumerate()
        {
            column.clear();
            column.extend(self.items.iter().map(|(p, _)| p[axis]));
            column.resize(padded, 0.0);
        }
        self.ids.clear();
        self.ids.extend(self.items.iter().map(|&(_, i)| i));
        Ok(())
    }

    /// Number of points in the tree.
    pub fn len(&self) -> usize {
        self.items.len()
    }

    /// Always false: a tree holds at least one point.
    pub fn is_empty(&self) -> bool {
        self.items.is_empty()
    }

    /// The nearest point: its input index and squared distance (ties to the smaller
    /// index). A non-finite query gives `(FAR_INDEX, FAR_DISTANCE)`.
    pub fn nearest(&self, query: Vec3) -> (u32, f32) {
        self.nearest_within(query, f32::INFINITY)
    }

    /// The nearest point with squared distance `<= bound_squared`, or
    /// `(FAR_INDEX, FAR_DISTANCE)` when there is none.
    fn nearest_within(&self, query: Vec3, bound_squared: f32) -> (u32, f32) {
        let mut nearest = Nearest {
            best: Neighbour::FAR,
            radius_squared: bound_squared,
        };
        if is_finite(query) {
            self.search(query, &mut nearest);
        }
        (nearest.best.index, nearest.best.distance_squared)
    }

    /// The `k = out_index.len()` nearest points of `query`, sorted (see the module notes
    /// for ties and radius). `out_index` and `out_distance_squared` must have the same
    /// length; a mismatch is an error rather than a silently short answer.
    pub fn knn(
        &self,
        query: Vec3,
        max_radius: Option<f32>,
        out_index: &mut [u32],
        out_distance_squared: &mut [f32],
    ) -> Result<(), GeometryError> {
        let bound = radius_bound(max_radius)?;
        if out_index.len() != out_distance_squared.len() {
            return Err(GeometryError::Invalid(format!(
                "k-NN output buffers differ in length ({} indices, {} distances)",
                out_index.len(),
                out_distance_squared.len()
            )));
        }
        self.knn_unchecked(query, bound, out_index, out_distance_squared);
        Ok(())
    }

    /// `knn` for a validated bound and equal-length buffers.
    fn knn_unchecked(&self, query: Vec3, bound: f32, out_index: &mut [u32], out_d2: &mut [f32]) {
        out_index.fill(FAR_INDEX);
        out_d2.fill(FAR_DISTANCE);
        if out_index.is_empty() || !is_finite(query) {
            return;
        }
        if out_index.len() == 1 {
            let (i, d2) = self.nearest_within(query, bound);
            out_index[0] = i;
            out_d2[0] = d2;
            return;
        }
        let mut found = Found {
            index: out_index,
            distance_squared: out_d2,
            bound,
        };
        self.search(query, &mut found);
    }

    /// k-NN for many queries in parallel. Returns flat `(N * k)` arrays: row `i` holds the
    /// neighbours of `queries[i]`, sorted. `k = 0` gives empty arrays. Errors for a radius
    /// that is negative or NaN.
    pub fn knn_batch(
        &self,
        queries: &[Vec3],
        k: usize,
        max_radius: Option<f32>,
    ) -> Result<(Vec<u32>, Vec<f32>), GeometryError> {
        let mut index = vec![FAR_INDEX; queries.len() * k];
        let mut distance = vec![FAR_DISTANCE; queries.len() * k];
        self.knn_batch_into(queries, k, max_radius, &mut index, &mut distance)?;
        Ok((index, distance))
    }

    /// [`KdTree::knn_batch`] into caller-owned buffers of length `queries.len() * k` (for
    /// example the storage of a tensor the renderer reuses).
    pub fn knn_batch_into(
        &self,
        queries: &[Vec3],
        k: usize,
        max_radius: Option<f32>,
        out_index: &mut [u32],
        out_distance_squared: &mut [f32],
    ) -> Result<(), GeometryError> {
        let bound = radius_bound(max_radius)?;
        let expected = queries.len() * k;
        if out_index.len() != expected || out_distance_squared.len() != expected {
            return Err(GeometryError::Invalid(format!(
                "k-NN of {} queries with k = {k} needs buffers of {expected}, got {} and {}",
                queries.len(),
                out_index.len(),
                out_distance_squared.len()
            )));
        }
        if k == 0 {
            return Ok(());
        }
        // Queries in Morton order, each bounded by its predecessor's neighbours: the k
        // points found for the previous query are k distinct points, so the farthest of
        // them from this query bounds its k-th distance, and points at exactly that
        // bound are still taken, so ties resolve as in a single query.
        let order = morton_order(queries, self.tree.root_lo, self.tree.root_hi);
        let mut sorted_index = vec![FAR_INDEX; expected];
        let mut sorted_distance = vec![FAR_DISTANCE; expected];
        order
            .par_chunks(QUERY_CHUNK)
            .zip(sorted_index.par_chunks_mut(QUERY_CHUNK * k))
            .zip(sorted_distance.par_chunks_mut(QUERY_CHUNK * k))
            .for_each(|((chunk, index), distance)| {
                if k == 1 {
                    self.nearest_rows(queries, chunk, bound, index, distance);
                    return;
                }
                for (row, &q) in chunk.iter().enumerate() {
                    let q = queries[q as usize];
                    let (done, rest) = index.split_at_mut(row * k);
                    let previous = done.get(done.len().wrapping_sub(k)..).unwrap_or(&[]);
                    let bound = bound.min(self.bound_from(q, previous, k));
                    self.knn_unchecked(
                        q,
                        bound,
                        &mut rest[..k],
                        &mut distance[row * k..(row + 1) * k],
                    );
                }
            });
        for (row, &q) in order.iter().enumerate() {
            let q = q as usize;
            out_index[q * k..(q + 1) * k].copy_from_slice(&sorted_index[row * k..(row + 1) * k]);
            out_distance_squared[q * k..(q + 1) * k]
                .copy_from_slice(&sorted_distance[row * k..(row + 1) * k]);
        }
        Ok(())
    }

    /// The nearest neighbours of `queries[rows[i]]` into `index[i]`, `distance[i]`, two
    /// queries at a time (see `BoxTree::nearest_first_pair`), each bounded by the answers
    /// of the two queries before it as in `knn_batch_into`.
    fn nearest_rows(
        &self,
        queries: &[Vec3],
        rows: &[u32],
        bound: f32,
        index: &mut [u32],
        distance: &mut [f32],
    ) {
        let mut previous = [FAR_INDEX; 2];
        for ((rows, index), distance) in rows
            .chunks(2)
            .zip(index.chunks_mut(2))
            .zip(distance.chunks_mut(2))
        {
            let q = [
                queries[rows[0] as usize],
                queries[rows[rows.len() - 1] as usize],
            ];
            let bounds = q.map(|q| {
                previous
                    .iter()
                    .map(|&i| self.bound_from(q, &[i], 1))
                    .fold(bound, f32::min)
            });
            let mut found = bounds.map(|radius_squared| Nearest {
                best: Neighbour::FAR,
                radius_squared,
            });
            let [first, second] = &mut found;
            let mut scans = [first, second].map(|collector| LeafScan {
                q: [0.0; 3],
                tree: self,
                collector,
            });
            for (scan, &q) in scans.iter_mut().zip(&q) {
                scan.q = q;
                // A query that is not finite is far: its search visits nothing.
                if !is_finite(q) {
                    scan.collector.radius_squared = -1.0;
                }
            }
            let [a, b] = &mut scans;
            self.tree.nearest_first_pair(q, [a, b]);
            for (j, (i, d)) in index.iter_mut().zip(distance.iter_mut()).enumerate() {
                let best = found[j].best;
                (*i, *d) = (best.index, best.distance_squared);
            }
            previous = [found[0].best.index, found[1].best.index];
        }
    }

    /// Squared distance from `q` to the farthest of `previous` (another query's `k`
    /// neighbours), or `+inf` when there are fewer than `k` of them.
    #[inline]
    fn bound_from(&self, q: Vec3, previous: &[u32], k: usize) -> f32 {
        if previous.len() != k || previous.contains(&FAR_INDEX) {
            return f32::INFINITY;
        }
        previous
            .iter()
            .map(|&i| vec3::distance_squared(q, self.points[i as usize]))
            .fold(0.0, f32::max)
    }

    /// Offers every point of the leaves the search reaches to `collector`.
    #[inline]
    fn search<C: Collector>(&self, q: Vec3, collector: &mut C) {
        let mut visitor = LeafScan {
            q,
            tree: self,
            collector,
        };
        self.tree.nearest_first(q, &mut visitor);
    }
}

/// Adapts a [`Collector`] to the box tree's leaf visits.
struct LeafScan<'a, C> {
    q: Vec3,
    tree: &'a KdTree,
    collector: &'a mut C,
}

impl<C: Collector> NearestVisitor for LeafScan<'_, C> {
    #[inline]
    fn bound(&self) -> f32 {
        self.collector.bound()
    }

    #[inline]
    fn visit_leaf(&mut self, items: std::ops::Range<usize>) {
        // Distances of the whole leaf first, in lanes (the compiler vectorises this), then
        // one decision per leaf rather than a branch per point.
        let mut distances = [f32::INFINITY; LEAF_SIZE + LANES - 1];
        let (start, count) = (items.start, items.len());
        let q = self.q;
        let tree = self.tree;
        let mut lane = 0;
        while lane < count {
            let at = start + lane;
            let xs: &[f32; LANES] = tree.xs[at..at + LANES]
                .try_into()
                .expect("lanes are padded");
            let ys: &[f32; LANES] = tree.ys[at..at + LANES]
                .try_into()
                .expect("lanes are padded");
            let zs: &[f32; LANES] = tree.zs[at..at + LANES]
                .try_into()
                .expect("lanes are padded");
            for l in 0..LANES {
                // The same operations in the same order as `vec3::distance_squared`, so
                // results match a brute force bit for bit.
                let (dx, dy, dz) = (q[0] - xs[l], q[1] - ys[l], q[2] - zs[l]);
                distances[lane + l] = dx * dx + dy * dy + dz * dz;
            }
            lane += LANES;
        }
        self.collector
            .offer_leaf(&distances[..count], &tree.ids[items]);
    }
}

/// What a search keeps: its current pruning distance and how it takes a candidate.
trait Collector {
    /// Squared distance beyond which no candidate can be taken.
    fn bound(&self) -> f32;
    fn offer(&mut self, distance_squared: f32, index: u32);

    /// Offers a leaf's points (`distances[j]` belongs to `ids[j]`).
    #[inline]
    fn offer_leaf(&mut self, distances: &[f32], ids: &[u32]) {
        for (&d2, &i) in distances.iter().zip(ids) {
            if d2 <= self.bound() {
                self.offer(d2, i);
            }
        }
    }
}

/// The single nearest neighbour within a squared radius.
struct Nearest {
    best: Neighbour,
    radius_squared: f32,
}

impl Collector for Nearest {
    #[inline]
    fn bound(&self) -> f32 {
        self.radius_squared.min(self.best.distance_squared)
    }

    /// Only the leaf's smallest distance can matter: one reduction, and a second look at
    /// the leaf only when it holds a candidate.
    #[inline]
    fn offer_leaf(&mut self, distances: &[f32], ids: &[u32]) {
        let smallest = distances
            .iter()
            .fold(f32::INFINITY, |m, &d| if d < m { d } else { m });
        if smallest <= self.bound() {
            for (&d2, &i) in distances.iter().zip(ids) {
                if d2 == smallest {
                    self.offer(d2, i);
                }
            }
        }
    }

    #[inline]
    fn offer(&mut self, d2: f32, index: u32) {
        if d2 <= self.radius_squared && self.best.is_worse_than(d2, index) {
            self.best = Neighbour {
                index,
                distance_squared: d2,
            };
        }
    }
}

/// One candidate neighbour.
#[derive(Debug, Clone, Copy)]
struct Neighbour {
    index: u32,
    distance_squared: f32,
}

impl Neighbour {
    const FAR: Neighbour = Neighbour {
        index: FAR_INDEX,
        distance_squared: FAR_DISTANCE,
    };

    /// True when `(d2, index)` comes before this neighbour in the result order.
    #[inline]
    fn is_worse_than(&self, d2: f32, index: u32) -> bool {
        d2 < self.distance_squared || (d2 == self.distance_squared && index < self.index)
    }
}

/// The k best neighbours so far, kept sorted in the caller's output buffers.
struct Found<'a> {
    index: &'a mut [u32],
    distance_squared: &'a mut [f32],
    /// Squared radius; candidates beyond it are never taken.
    bound: f32,
}

impl Collector for Found<'_> {
    #[inline]
    fn bound(&self) -> f32 {
        let worst = self.distance_squared[self.distance_squared.len() - 1];
        self.bound.min(worst)
    }

    /// Inserts `(d2, index)` when it beats the current k-th neighbour.
    #[inline]
    fn offer(&mut self, d2: f32, index: u32) {
        let last = self.index.len() - 1;
        let worst = Neighbour {
            index: self.index[last],
            distance_squared: self.distance_squared[last],
        };
        if d2 > self.bound || !worst.is_worse_than(d2, index) {
            return;
        }
        // Shift worse entries one slot down and drop the candidate into the gap.
        let mut slot = last;
        while slot > 0 {
            let before = Neighbour {
                index: self.index[slot - 1],
                distance_squared: self.distance_squared[slot - 1],
            };
            if !before.is_worse_than(d2, index) {
                break;
            }
            self.index[slot] = before.index;
            self.distance_squared[slot] = before.distance_squared;
            slot -= 1;
        }
        self.index[slot] = index;
        self.distance_squared[slot] = d2;
    }
}

#[inline]
fn is_finite(p: Vec3) -> bool {
    p[0].is_finite() && p[1].is_finite() && p[2].is_finite()
}

/// The squared-distance bound a radius stands for (`+inf` without one).
fn radius_bound(max_radius: Option<f32>) -> Result<f32, GeometryError> {
    match max_radius {
        None => Ok(f32::INFINITY),
        Some(r) if r >= 0.0 => Ok(r * r),
        Some(r) => Err(GeometryError::Invalid(format!(
            "k-NN radius must be a non-negative number, got {r}"
        ))),
    }
}

fn validate_points(points: &[Vec3]) -> Result<(), GeometryError> {
    if points.is_empty() {
        return Err(GeometryError::Invalid(
            "k-d tree needs at least one point, got none".into(),
        ));
    }
    if points.len() >= FAR_INDEX as usize {
        return Err(GeometryError::Invalid(format!(
            "k-d tree holds fewer than {FAR_INDEX} points, got {}",
            points.len()
        )));
    }
    match points.iter().position(|&p| !is_finite(p)) {
        Some(index) => Err(GeometryError::NonFiniteVertex {
            index,
            value: points[index],
        }),
        None => Ok(()),
    }
}

/// Brute-force k-NN with the same distance function, order and radius rule as the tree:
/// the reference the tests and benchmarks compare against. Row `i` of the flat outputs
/// belongs to `queries[i]`.
#[doc(hidden)]
pub fn brute_force_knn(
    points: &[Vec3],
    queries: &[Vec3],
    k: usize,
    max_radius: Option<f32>,
) -> (Vec<u32>, Vec<f32>) {
    let bound = max_radius.map_or(f32::INFINITY, |r| r * r);
    let mut index = Vec::with_capacity(queries.len() * k);
    let mut distance = Vec::with_capacity(queries.len() * k);
    for &q in queries {
        let mut all: Vec<(f32, u32)> = if is_finite(q) {
            points
                .iter()
                .enumerate()
                .map(|(i, &p)| (vec3::distance_squared(q, p), i as u32))
                .filter(|&(d2, _)| d2 <= bound)
                .collect()
        } else {
            Vec::new()
        };
        all.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        all.resize(k.max(all.len()), (FAR_DISTANCE, FAR_INDEX));
        for &(d2, i) in &all[..k] {
            index.push(i);
            distance.push(d2);
        }
    }
    (index, distance)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(n: usize) -> Vec<Vec3> {
        let mut points = Vec::new();
        for x in 0..n {
            for y in 0..n {
                for z in 0..n {
                    points.push([x as f32, y as f32, z as f32]);
                }
            }
        }
        points
    }

    #[test]
    fn every_point_is_its_own_nearest() {
        let points = grid(6);
        let tree = KdTree::build(&points).unwrap();
        for (i, &p) in points.iter().enumerate() {
            assert_eq!(tree.nearest(p), (i as u32, 0.0));
        }
    }

    #[test]
    fn ties_go_to_the_smaller_index() {
        // The query is equidistant from all eight corners of a unit cube.
        let points = grid(2);
        let tree = KdTree::build(&points).unwrap();
        let mut index = [0u32; 8];
        let mut d2 = [0f32; 8];
        tree.knn([0.5; 3], None, &mut index, &mut d2).unwrap();
        assert_eq!(index, [0, 1, 2, 3, 4, 5, 6, 7]);
        assert!(d2.iter().all(|&d| d == 0.75));
    }

    #[test]
    fn radius_and_excess_k_fill_far_slots() {
        let points = vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]];
        let tree = KdTree::build(&points).unwrap();
        let (index, d2) = tree.knn_batch(&[[0.1, 0.0, 0.0]], 3, Some(0.5)).unwrap();
        assert_eq!(index, vec![0, FAR_INDEX, FAR_INDEX]);
        assert_eq!(d2[1], FAR_DISTANCE);
        let (index, _) = tree.knn_batch(&[[0.1, 0.0, 0.0]], 3, None).unwrap();
        assert_eq!(index, vec![0, 1, FAR_INDEX]);
        let (index, _) = tree.knn_batch(&[[f32::NAN, 0.0, 0.0]], 2, None).unwrap();
        assert_eq!(index, vec![FAR_INDEX, FAR_INDEX]);
    }

    #[test]
    fn bad_input_is_an_error() {
        assert!(KdTree::build(&[]).is_err());
        assert!(matches!(
            KdTree::build(&[[0.0; 3], [f32::NAN, 0.0, 0.0]]),
            Err(GeometryError::NonFiniteVertex { index: 1, .. })
        ));
        let tree = KdTree::build(&[[0.0; 3]]).unwrap();
        assert!(tree.knn_batch(&[[0.0; 3]], 1, Some(-1.0)).is_err());
        assert!(tree.knn_batch(&[[0.0; 3]], 1, Some(f32::NAN)).is_err());
        let mut short = [0f32; 1];
        assert!(tree
            .knn([0.0; 3], None, &mut [0u32; 2], &mut short)
            .is_err());
    }
}
