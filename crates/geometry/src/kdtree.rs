//! k-d tree over a 3D point set for nearest-neighbour queries (the renderer's "which posed
//! body vertices are nearest to this sample", asked millions of times per training step).
//!
//! The tree is rebuilt for every posed body, so the build is a handful of linear passes:
//! median splits with `select_nth_unstable` on the longest axis of each range, leaf
//! buckets of at most [`LEAF_SIZE`] points, one flat node array, no per-node allocation.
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

use crate::error::GeometryError;
use crate::vec3::{self, Vec3};

/// Index reported in slots that no neighbour within the radius fills.
pub const FAR_INDEX: u32 = u32::MAX;
/// Squared distance reported in slots that no neighbour within the radius fills.
pub const FAR_DISTANCE: f32 = f32::INFINITY;
/// Largest number of points in a leaf. Small buckets keep the distance work per visited
/// leaf low; 8 measured best for 7k-20k body vertices and k = 1..8.
pub const LEAF_SIZE: usize = 32;

/// Queries handed to one rayon task: large enough to amortise task overhead, small
/// enough to balance two to a few dozen cores on a million samples.
const QUERY_CHUNK: usize = 2048;

/// One node: the bounding box of its points and either two children or a run of points.
///
/// `count == 0`: inner node, left child at the next index (pre-order), right child at
/// `offset`; along the axis the node was split on (the longest of its box), the left
/// child's points are at most the median and the right child's at least. `count > 0`: leaf holding points `offset..offset + count`.
///
/// The box is what makes the search fast on body vertices: they lie on a surface, so the
/// points of a k-d cell fill a thin slab of it, and the distance to their box is a far
/// tighter bound than the distance to the cell.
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

    /// Squared distance from `q` to the box (zero inside).
    #[inline]
    fn distance_squared(&self, q: Vec3) -> f32 {
        let mut d2 = 0.0;
        for axis in 0..3 {
            let d = (self.lo[axis] - q[axis]).max(q[axis] - self.hi[axis]).max(0.0);
            d2 += d * d;
        }
        d2
    }
}

/// Depth of the search stack: median splits keep a tree over fewer than 2^32 points under
/// 32 levels, and depth-first search holds at most one pending sibling per level.
const STACK_DEPTH: usize = 64;

/// A k-d tree over a point set.
///
/// Invariant: `points` is the input permuted into leaf order and `indices[i]` is the input
/// index of `points[i]`; every node's points form one contiguous range inside its box;
/// `nodes[0]` is the root.
#[derive(Debug, Clone)]
pub struct KdTree {
    nodes: Vec<Node>,
    points: Vec<Vec3>,
    indices: Vec<u32>,
}

impl KdTree {
    /// Builds the tree. Errors when the set is empty, holds a non-finite coordinate or has
    /// `u32::MAX` points or more (indices are `u32` and `u32::MAX` means "far").
    pub fn build(points: &[Vec3]) -> Result<KdTree, GeometryError> {
        validate_points(points)?;
        let mut items: Vec<(Vec3, u32)> = points
            .iter()
            .enumerate()
            .map(|(i, &p)| (p, i as u32))
            .collect();
        // A balanced tree over n points with buckets of LEAF_SIZE has under 2n/LEAF_SIZE*2
        // nodes; reserving avoids regrowth during the build.
        let mut nodes = Vec::with_capacity(4 * points.len() / LEAF_SIZE + 1);
        build_range(&mut items, 0, &mut nodes);
        let (points, indices) = items.into_iter().unzip();
        Ok(KdTree {
            nodes,
            points,
            indices,
        })
    }

    /// Number of points in the tree.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// Always false: a tree holds at least one point.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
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
        queries
            .par_chunks(QUERY_CHUNK)
            .zip(out_index.par_chunks_mut(QUERY_CHUNK * k))
            .zip(out_distance_squared.par_chunks_mut(QUERY_CHUNK * k))
            .for_each(|((chunk, index), distance)| {
                for ((&q, i), d) in chunk
                    .iter()
                    .zip(index.chunks_exact_mut(k))
                    .zip(distance.chunks_exact_mut(k))
                {
                    self.knn_unchecked(q, bound, i, d);
                }
            });
        Ok(())
    }

    /// Depth-first search, nearer child first, skipping subtrees whose box lies farther
    /// than `collector.bound()`. Boxes at exactly the bound are still searched: a point
    /// there with a smaller index wins the tie.
    #[inline]
    fn search<C: Collector>(&self, q: Vec3, collector: &mut C) {
        let root_d2 = self.nodes[0].distance_squared(q);
        if root_d2 > collector.bound() {
            return;
        }
        let mut stack = [(0u32, 0.0f32); STACK_DEPTH];
        stack[0] = (0, root_d2);
        let mut depth = 1;
        while depth > 0 {
            depth -= 1;
            let (index, box_d2) = stack[depth];
            if box_d2 > collector.bound() {
                continue;
            }
            let node = self.nodes[index as usize];
            if node.is_leaf() {
                let range = node.offset as usize..(node.offset + node.count) as usize;
                for (p, &i) in self.points[range.clone()].iter().zip(&self.indices[range]) {
                    collector.offer(vec3::distance_squared(q, *p), i);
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
            let bound = collector.bound();
            if far_d2 <= bound {
                stack[depth] = (far, far_d2);
                depth += 1;
            }
            if near_d2 <= bound {
                stack[depth] = (near, near_d2);
                depth += 1;
            }
        }
    }
}

/// What a search keeps: its current pruning distance and how it takes a candidate.
trait Collector {
    /// Squared distance beyond which no candidate can be taken.
    fn bound(&self) -> f32;
    fn offer(&mut self, distance_squared: f32, index: u32);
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

/// Recursively splits `items` (which start at `offset` in the final point order),
/// appends their nodes in pre-order and returns their bounding box.
fn build_range(items: &mut [(Vec3, u32)], offset: usize, nodes: &mut Vec<Node>) -> (Vec3, Vec3) {
    let me = nodes.len();
    nodes.push(Node {
        lo: [0.0; 3],
        count: 0,
        hi: [0.0; 3],
        offset: 0,
    });
    if items.len() <= LEAF_SIZE {
        let (lo, hi) = bounds(items.iter().map(|(p, _)| *p));
        nodes[me] = Node {
            lo,
            count: items.len() as u32,
            hi,
            offset: offset as u32,
        };
        return (lo, hi);
    }
    let axis = longest_axis(items.iter().map(|(p, _)| *p));
    let mid = items.len() / 2;
    // Coordinates are finite (checked in `build`), so `total_cmp` is the numeric order.
    items.select_nth_unstable_by(mid, |a, b| a.0[axis].total_cmp(&b.0[axis]));
    let (left, right) = items.split_at_mut(mid);
    let (left_lo, left_hi) = build_range(left, offset, nodes);
    let right_index = nodes.len() as u32;
    let (right_lo, right_hi) = build_range(right, offset + mid, nodes);
    let (lo, hi) = (vec3::min(left_lo, right_lo), vec3::max(left_hi, right_hi));
    nodes[me] = Node {
        lo,
        count: 0,
        hi,
        offset: right_index,
    };
    (lo, hi)
}

/// Bounding box (min, max) of the points.
fn bounds(points: impl Iterator<Item = Vec3>) -> (Vec3, Vec3) {
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    for p in points {
        lo = vec3::min(lo, p);
        hi = vec3::max(hi, p);
    }
    (lo, hi)
}

/// Axis (0, 1, 2) along which the points spread most.
pub(crate) fn longest_axis(points: impl Iterator<Item = Vec3>) -> usize {
    let (lo, hi) = bounds(points);
    let extent = vec3::sub(hi, lo);
    if extent[0] >= extent[1] && extent[0] >= extent[2] {
        0
    } else if extent[1] >= extent[2] {
        1
    } else {
        2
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
        assert!(tree.knn([0.0; 3], None, &mut [0u32; 2], &mut short).is_err());
    }
}
