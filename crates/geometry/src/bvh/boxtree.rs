//! The binary box tree under both the k-d tree (over points) and the BVH (over
//! triangles): median splits on the longest axis of the items' key points, one flat
//! pre-order node array, children's boxes stored in their parent.
//!
//! Keeping both child boxes in the parent (one 64-byte node, one cache line) means a
//! search step reads one node and decides on both children without touching them, and
//! leaves need no node of their own: a child link is either a node index or a run of
//! items.

use rayon::prelude::*;

use crate::vec3::{self, Vec3};

/// Depth of the search stacks. A median split halves every range, so a tree over fewer
/// than 2^32 items has at most 32 levels of inner nodes; a depth-first search that pushes
/// two children and pops one per level holds at most one entry per level plus two. The
/// stack is cleared for every query, so it is kept no larger than that bound needs.
pub(crate) const STACK_DEPTH: usize = 36;

/// A child: inner node `first` when `count == 0`, else items `first..first + count`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub(crate) struct Link {
    pub first: u32,
    pub count: u32,
}

impl Link {
    #[inline]
    pub fn is_leaf(self) -> bool {
        self.count > 0
    }

    #[inline]
    pub fn items(self) -> std::ops::Range<usize> {
        self.first as usize..(self.first + self.count) as usize
    }
}

/// Inner node: two children and their boxes.
///
/// The boxes are stored across the children, `xy_lo = [x_lo[0], x_lo[1], y_lo[0],
/// y_lo[1]]` and so on, so that both children's distances come out of a few 4-lane
/// operations (see [`Node::distances_squared`]) instead of two scalar box distances.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[repr(C, align(64))]
pub(crate) struct Node {
    xy_lo: [f32; 4],
    xy_hi: [f32; 4],
    /// `[z_lo[0], z_lo[1], z_hi[0], z_hi[1]]`.
    z: [f32; 4],
    pub child: [Link; 2],
}

impl Node {
    fn new(lo: [Vec3; 2], hi: [Vec3; 2], child: [Link; 2]) -> Node {
        Node {
            xy_lo: [lo[0][0], lo[1][0], lo[0][1], lo[1][1]],
            xy_hi: [hi[0][0], hi[1][0], hi[0][1], hi[1][1]],
            z: [lo[0][2], lo[1][2], hi[0][2], hi[1][2]],
            child,
        }
    }

    /// Lower corner of child `c`'s box.
    #[inline]
    pub fn lo(&self, c: usize) -> Vec3 {
        [self.xy_lo[c], self.xy_lo[2 + c], self.z[c]]
    }

    /// Upper corner of child `c`'s box.
    #[inline]
    pub fn hi(&self, c: usize) -> Vec3 {
        [self.xy_hi[c], self.xy_hi[2 + c], self.z[2 + c]]
    }

    /// [`box_distance_squared`] of `q` to both children's boxes, with the same operations
    /// in the same order per child (so the same values bit for bit).
    #[inline]
    pub fn distances_squared(&self, q: Vec3) -> [f32; 2] {
        #[cfg(target_arch = "x86_64")]
        {
            // SAFETY: SSE is part of the x86-64 baseline, so every x86-64 CPU has the
            // one target feature this enables; it reads only `self` and `q`.
            unsafe { self.distances_squared_sse(q) }
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            let qxy = [q[0], q[0], q[1], q[1]];
            let mut sq = [0.0f32; 4];
            for l in 0..4 {
                let d = larger(larger(self.xy_lo[l] - qxy[l], qxy[l] - self.xy_hi[l]), 0.0);
                sq[l] = d * d;
            }
            let mut out = [0.0f32; 2];
            for c in 0..2 {
                let d = larger(larger(self.z[c] - q[2], q[2] - self.z[2 + c]), 0.0);
                out[c] = sq[c] + sq[2 + c] + d * d;
            }
            out
        }
    }

    /// [`Node::distances_squared`] in SSE registers: the search visits tens of nodes per
    /// query and the compiler leaves this scalar (about 40 instructions instead of 12).
    /// `maxps(a, b)` is `a > b ? a : b`, exactly [`larger`].
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "sse")]
    #[inline]
    fn distances_squared_sse(&self, q: Vec3) -> [f32; 2] {
        use std::arch::x86_64::{
            _mm_add_ps, _mm_cvtss_f32, _mm_max_ps, _mm_movehl_ps, _mm_mul_ps, _mm_set1_ps,
            _mm_setr_ps, _mm_setzero_ps, _mm_shuffle_ps, _mm_sub_ps,
        };
        let load = |v: &[f32; 4]| _mm_setr_ps(v[0], v[1], v[2], v[3]);
        let zero = _mm_setzero_ps();
        let qxy = _mm_setr_ps(q[0], q[0], q[1], q[1]);
        let dxy = _mm_max_ps(
            _mm_max_ps(
                _mm_sub_ps(load(&self.xy_lo), qxy),
                _mm_sub_ps(qxy, load(&self.xy_hi)),
            ),
            zero,
        );
        let sxy = _mm_mul_ps(dxy, dxy);
        let z = load(&self.z);
        let qz = _mm_set1_ps(q[2]);
        // Lanes 0 and 1: `z_lo - q` and `q - z_hi` of the two children.
        let dz = _mm_max_ps(
            _mm_max_ps(_mm_sub_ps(z, qz), _mm_sub_ps(qz, _mm_movehl_ps(z, z))),
            zero,
        );
        let sum = _mm_add_ps(_mm_add_ps(sxy, _mm_movehl_ps(sxy, sxy)), _mm_mul_ps(dz, dz));
        [
            _mm_cvtss_f32(sum),
            _mm_cvtss_f32(_mm_shuffle_ps::<0b01_01_01_01>(sum, sum)),
        ]
    }
}

/// Squared distance from `q` to box `[lo, hi]` (zero inside). Inputs are finite, so the
/// plain comparisons below (one `maxss` each) need none of `f32::max`'s NaN handling.
#[inline]
pub(crate) fn box_distance_squared(lo: Vec3, hi: Vec3, q: Vec3) -> f32 {
    let mut d2 = 0.0;
    for axis in 0..3 {
        let d = larger(larger(lo[axis] - q[axis], q[axis] - hi[axis]), 0.0);
        d2 += d * d;
    }
    d2
}

#[inline]
fn larger(a: f32, b: f32) -> f32 {
    if a > b {
        a
    } else {
        b
    }
}

#[inline]
fn smaller(a: f32, b: f32) -> f32 {
    if a < b {
        a
    } else {
        b
    }
}

/// Per-axis maximum of finite vectors (no NaN handling, unlike `vec3::max`).
#[inline]
pub(crate) fn larger3(a: Vec3, b: Vec3) -> Vec3 {
    [larger(a[0], b[0]), larger(a[1], b[1]), larger(a[2], b[2])]
}

/// Per-axis minimum of finite vectors.
#[inline]
pub(crate) fn smaller3(a: Vec3, b: Vec3) -> Vec3 {
    [
        smaller(a[0], b[0]),
        smaller(a[1], b[1]),
        smaller(a[2], b[2]),
    ]
}

/// The tree. Invariant: `root` covers items `0..n`, every link's items lie in its box,
/// and inner nodes come in pre-order (a node's descendants follow it in `nodes`).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct BoxTree {
    pub nodes: Vec<Node>,
    pub root: Link,
    pub root_lo: Vec3,
    pub root_hi: Vec3,
}

/// What a nearest-first search keeps: its pruning distance and how it scans a leaf.
pub(crate) trait NearestVisitor {
    /// Squared distance beyond which nothing can be taken; boxes at exactly this distance
    /// are still visited (ties can matter to the visitor).
    fn bound(&self) -> f32;
    fn visit_leaf(&mut self, items: std::ops::Range<usize>);
}

/// Ranges at least this long build their two halves in parallel.
const PARALLEL_ITEMS: usize = 4096;

impl BoxTree {
    /// A tree over nothing, to rebuild into.
    pub fn empty() -> BoxTree {
        BoxTree {
            nodes: Vec::new(),
            root: Link::default(),
            root_lo: [0.0; 3],
            root_hi: [0.0; 3],
        }
    }

    /// Builds over `items` = (key point, payload), reordering them into leaf order.
    /// `leaf(items, outputs)` is called once per leaf with the leaf's items and output
    /// slots: it returns the box of the items (the points themselves for points, the
    /// corners' boxes for triangles) and may store what the caller keeps per leaf
    /// position (the BVH's triangle corners and boxes, gathered while they are at hand). Keys must be finite; `outputs` has one slot per item. No
    /// allocation when the item count is unchanged.
    ///
    /// The node count of every subtree is known from its item count alone (median splits
    /// into floor and ceiling halves), so both halves of a large range are built at once
    /// into their own slices of the node array, with the same layout as a serial build.
    ///
    /// The split axis is the longest axis of the range's key cell: the keys' box at the
    /// root, cut at the median key at every split. It is not recomputed from the keys at
    /// every level, which saved a quarter of the build, for ~3% more leaves visited by a
    /// query on the body-like mesh.
    pub fn rebuild<O: LeafOutputs>(
        &mut self,
        items: &mut [(Vec3, u32)],
        outputs: O,
        leaf_size: usize,
        leaf: &(impl Fn(&[(Vec3, u32)], O) -> (Vec3, Vec3) + Sync),
    ) {
        assert_eq!(items.len(), outputs.len(), "one output slot per item");
        let leaf_size = leaf_size.max(1);
        self.nodes
            .resize(inner_node_count(items.len(), leaf_size), Node::default());
        let (key_lo, key_hi) = key_bounds(items);
        let (root, root_lo, root_hi) = build_range(
            Range {
                items,
                outputs,
                offset: 0,
                key_lo,
                key_hi,
            },
            leaf_size,
            leaf,
            &mut self.nodes,
            0,
        );
        self.root = root;
        self.root_lo = root_lo;
        self.root_hi = root_hi;
    }

    /// Depth-first search from the root, nearer child first, skipping children whose box
    /// lies beyond `visitor.bound()`.
    #[inline]
    pub fn nearest_first(&self, q: Vec3, visitor: &mut impl NearestVisitor) {
        let root_d2 = box_distance_squared(self.root_lo, self.root_hi, q);
        if root_d2 > visitor.bound() {
            return;
        }
        // Only farther children wait on the stack; the search goes on into the nearer
        // child at once, without the store and reload of a stack round trip on the
        // critical path of every step.
        let mut stack = [(Link::default(), 0.0f32); STACK_DEPTH];
        let mut depth = 0;
        let mut link = self.root;
        loop {
            if link.is_leaf() {
                visitor.visit_leaf(link.items());
            } else {
                let node = &self.nodes[link.first as usize];
                let [d0, d1] = node.distances_squared(q);
                let near = usize::from(d1 < d0);
                let (near_d2, far_d2) = if near == 0 { (d0, d1) } else { (d1, d0) };
                let bound = visitor.bound();
                // The slot is written whether or not the farther child is in reach, and
                // only the depth depends on the test: that is a coin flip the branch
                // predictor loses half the time, and a store costs less. The stack has
                // room: one entry per level at most (see `STACK_DEPTH`).
                stack[depth] = (node.child[1 - near], far_d2);
                depth += usize::from(far_d2 <= bound);
                if near_d2 <= bound {
                    link = node.child[near];
                    continue;
                }
            }
            // Next waiting child still in reach (the bound may have shrunk meanwhile).
            loop {
                if depth == 0 {
                    return;
                }
                depth -= 1;
                let (waiting, d2) = stack[depth];
                if d2 <= visitor.bound() {
                    link = waiting;
                    break;
                }
            }
        }
    }
}

/// One search of [`BoxTree::nearest_first_pair`]: the same loop as
/// [`BoxTree::nearest_first`], cut into steps.
struct Walk {
    stack: [(Link, f32); STACK_DEPTH],
    depth: usize,
    link: Link,
    done: bool,
}

impl Walk {
    #[inline]
    fn start(tree: &BoxTree, q: Vec3, visitor: &impl NearestVisitor) -> Walk {
        let root_d2 = box_distance_squared(tree.root_lo, tree.root_hi, q);
        Walk {
            stack: [(Link::default(), 0.0f32); STACK_DEPTH],
            depth: 0,
            link: tree.root,
            done: root_d2 > visitor.bound(),
        }
    }

    /// Visits the current leaf or opens the current node, then moves to the next link.
    #[inline(always)]
    fn step(&mut self, tree: &BoxTree, q: Vec3, visitor: &mut impl NearestVisitor) {
        if self.link.is_leaf() {
            visitor.visit_leaf(self.link.items());
        } else {
            let node = &tree.nodes[self.link.first as usize];
            let [d0, d1] = node.distances_squared(q);
            let near = usize::from(d1 < d0);
            let (near_d2, far_d2) = if near == 0 { (d0, d1) } else { (d1, d0) };
            let bound = visitor.bound();
            self.stack[self.depth] = (node.child[1 - near], far_d2);
            self.depth += usize::from(far_d2 <= bound);
            if near_d2 <= bound {
                self.link = node.child[near];
                return;
            }
        }
        loop {
            if self.depth == 0 {
                self.done = true;
                return;
            }
            self.depth -= 1;
            let (waiting, d2) = self.stack[self.depth];
            if d2 <= visitor.bound() {
                self.link = waiting;
                return;
            }
        }
    }
}

impl BoxTree {
    /// Two independent [`BoxTree::nearest_first`] searches, stepped in turns. A search
    /// step mostly waits on its node load and box arithmetic; two interleaved searches
    /// give the core independent work to overlap. The visits, and so the results, are
    /// those of the two searches run one after the other.
    #[inline]
    pub fn nearest_first_pair<V: NearestVisitor>(&self, q: [Vec3; 2], visitors: [&mut V; 2]) {
        let [first, second] = visitors;
        let mut a = Walk::start(self, q[0], first);
        let mut b = Walk::start(self, q[1], second);
        while !(a.done && b.done) {
            if !a.done {
                a.step(self, q[0], first);
            }
            if !b.done {
                b.step(self, q[1], second);
            }
        }
    }
}

/// What a build stores per leaf position, split like the items for parallel halves.
pub(crate) trait LeafOutputs: Send + Sized {
    fn len(&self) -> usize;
    /// The first `mid` slots and the rest.
    fn split_at(self, mid: usize) -> (Self, Self);
}

impl<T: Send> LeafOutputs for &mut [T] {
    fn len(&self) -> usize {
        <[T]>::len(self)
    }

    fn split_at(self, mid: usize) -> (Self, Self) {
        self.split_at_mut(mid)
    }
}

/// One range of a build: its items and outputs (of one length), the leaf
/// position of its first item and its key cell.
struct Range<'a, O> {
    items: &'a mut [(Vec3, u32)],
    outputs: O,
    offset: usize,
    key_lo: Vec3,
    key_hi: Vec3,
}

/// Builds the subtree over `range` into `nodes`, which has exactly its inner node count
/// and starts at index `base` of the whole array; returns its link and box.
fn build_range<O: LeafOutputs>(
    range: Range<'_, O>,
    leaf_size: usize,
    leaf: &(impl Fn(&[(Vec3, u32)], O) -> (Vec3, Vec3) + Sync),
    nodes: &mut [Node],
    base: usize,
) -> (Link, Vec3, Vec3) {
    let Range {
        items,
        outputs,
        offset,
        key_lo,
        key_hi,
    } = range;
    if items.len() <= leaf_size {
        let (lo, hi) = leaf(items, outputs);
        let link = Link {
            first: offset as u32,
            count: items.len() as u32,
        };
        return (link, lo, hi);
    }
    let axis = longest3(key_lo, key_hi);
    let mid = items.len() / 2;
    select_nth(items, mid, axis);
    let (left_key_lo, left_hi) = key_bounds(&items[..mid]);
    let (right_lo, right_key_hi) = key_bounds(&items[mid..]);
    let left_nodes = inner_node_count(mid, leaf_size);
    let (me, below) = nodes.split_at_mut(1);
    let (left_slice, right_slice) = below.split_at_mut(left_nodes);
    let (left_items, right_items) = items.split_at_mut(mid);
    let (left_outputs, right_outputs) = outputs.split_at(mid);
    let (left_base, right_base) = (base + 1, base + 1 + left_nodes);
    let left = Range {
        items: left_items,
        outputs: left_outputs,
        offset,
        key_lo: left_key_lo,
        key_hi: left_hi,
    };
    let right = Range {
        items: right_items,
        outputs: right_outputs,
        offset: offset + mid,
        key_lo: right_lo,
        key_hi: right_key_hi,
    };
    let build_left = move || build_range(left, leaf_size, leaf, left_slice, left_base);
    let build_right = move || build_range(right, leaf_size, leaf, right_slice, right_base);
    let ((left, left_lo, left_hi), (right, right_lo, right_hi)) = if mid >= PARALLEL_ITEMS {
        rayon::join(build_left, build_right)
    } else {
        (build_left(), build_right())
    };
    me[0] = Node::new([left_lo, right_lo], [left_hi, right_hi], [left, right]);
    let link = Link {
        first: base as u32,
        count: 0,
    };
    (
        link,
        smaller3(left_lo, right_lo),
        larger3(left_hi, right_hi),
    )
}

/// Queries in a spatially coherent order: their indices sorted by the Morton code of
/// their position quantised to 1024 steps per axis of the box `[lo, hi]` (positions
/// outside it clamped, non-finite coordinates counted as `lo`), ties by index.
///
/// Batched searches walk the queries in this order so that each one can start from the
/// previous query's answer, which is then near: a bound that tight prunes most of the
/// tree before the first leaf. Sorting costs a few percent of the searches it speeds up.
pub(crate) fn morton_order(queries: &[Vec3], lo: Vec3, hi: Vec3) -> Vec<u32> {
    let scale = [0, 1, 2].map(|a| {
        let extent = hi[a] - lo[a];
        if extent > 0.0 {
            1023.0 / extent
        } else {
            0.0
        }
    });
    let mut keys: Vec<u64> = queries
        .par_iter()
        .enumerate()
        .map(|(i, q)| {
            let cell = [0, 1, 2].map(|a| {
                // `as` saturates and maps NaN to 0, so no coordinate can overflow a cell.
                let x = (q[a] - lo[a]) * scale[a];
                spread_bits((x as u32).min(1023))
            });
            let code = (cell[0] << 2) | (cell[1] << 1) | cell[2];
            (u64::from(code) << 32) | i as u64
        })
        .collect();
    radix_sort_by_code(&mut keys);
    keys.into_iter().map(|key| key as u32).collect()
}

/// Sorts `(code << 32) | index` keys by their 30-bit code, stably (so ties stay in index
/// order): three counting passes of 10 bits, a tenth of the work of a comparison sort,
/// which at a few hundred instructions per query was a fifth of a k-NN batch.
fn radix_sort_by_code(keys: &mut Vec<u64>) {
    const BITS: u32 = 10;
    const BUCKETS: usize = 1 << BITS;
    let digit = |key: u64, pass: u32| ((key >> (32 + BITS * pass)) as usize) & (BUCKETS - 1);
    let mut counts = vec![[0u32; BUCKETS]; 3];
    for &key in keys.iter() {
        for (pass, count) in counts.iter_mut().enumerate() {
            count[digit(key, pass as u32)] += 1;
        }
    }
    let mut from = std::mem::take(keys);
    let mut to = vec![0u64; from.len()];
    for (pass, count) in counts.iter_mut().enumerate() {
        let mut start = 0u32;
        for slot in count.iter_mut() {
            let n = *slot;
            *slot = start;
            start += n;
        }
        for &key in &from {
            let slot = &mut count[digit(key, pass as u32)];
            to[*slot as usize] = key;
            *slot += 1;
        }
        std::mem::swap(&mut from, &mut to);
    }
    *keys = from;
}

/// The low 10 bits of `x` moved to bits 0, 3, 6, ..., 27.
#[inline]
fn spread_bits(x: u32) -> u32 {
    let mut x = x & 0x3ff;
    x = (x | (x << 16)) & 0x0300_00ff;
    x = (x | (x << 8)) & 0x0300_f00f;
    x = (x | (x << 4)) & 0x030c_30c3;
    (x | (x << 2)) & 0x0924_9249
}

/// Inner nodes of a tree over `n` items: one fewer than its leaves.
fn inner_node_count(n: usize, leaf_size: usize) -> usize {
    leaf_counts(n, leaf_size).0.saturating_sub(1)
}

/// `(leaves(m), leaves(m + 1))` for median splits into floor and ceiling halves. Both
/// halves of `m` and of `m + 1` have size `m / 2` or `m / 2 + 1`, so one recursion on that
/// pair serves both: O(log m) instead of visiting every node.
fn leaf_counts(m: usize, leaf_size: usize) -> (usize, usize) {
    if m < leaf_size {
        return (1, 1);
    }
    if m == leaf_size {
        return (1, 2);
    }
    let half = m / 2;
    let (at_half, above_half) = leaf_counts(half, leaf_size);
    let leaves = |size: usize| if size == half { at_half } else { above_half };
    let next = m + 1;
    (
        leaves(m / 2) + leaves(m - m / 2),
        leaves(next / 2) + leaves(next - next / 2),
    )
}

/// Numeric order of finite keys: two plain comparisons, cheaper than `total_cmp`'s bit
/// juggling in the build's hottest loop.
#[inline(always)]
fn order(x: f32, y: f32) -> std::cmp::Ordering {
    if x < y {
        std::cmp::Ordering::Less
    } else if x > y {
        std::cmp::Ordering::Greater
    } else {
        std::cmp::Ordering::Equal
    }
}

/// Reorders `items` so that `items[mid]` has the median key along `axis`, smaller or
/// equal keys before it and larger or equal after: `select_nth_unstable`, one instance
/// per axis so that the comparison reads a fixed field.
fn select_nth(items: &mut [(Vec3, u32)], mid: usize, axis: usize) {
    match axis {
        0 => items.select_nth_unstable_by(mid, |a, b| order(a.0[0], b.0[0])),
        1 => items.select_nth_unstable_by(mid, |a, b| order(a.0[1], b.0[1])),
        _ => items.select_nth_unstable_by(mid, |a, b| order(a.0[2], b.0[2])),
    };
}

/// Axis (0, 1, 2) along which box `[lo, hi]` is longest.
fn longest3(lo: Vec3, hi: Vec3) -> usize {
    let extent = vec3::sub(hi, lo);
    if extent[0] >= extent[1] && extent[0] >= extent[2] {
        0
    } else if extent[1] >= extent[2] {
        1
    } else {
        2
    }
}

/// Box of the key points of `items`.
///
/// This pass runs over every item at every level of the build; the compiler does not
/// vectorise it by itself (7x the instructions), hence the SSE version on x86-64.
pub(crate) fn key_bounds(items: &[(Vec3, u32)]) -> (Vec3, Vec3) {
    #[cfg(target_arch = "x86_64")]
    {
        // SAFETY: SSE is part of the x86-64 baseline, so every x86-64 CPU has the one
        // target feature `key_bounds_sse` enables; it touches memory only through
        // `items`, safely.
        unsafe { key_bounds_sse(items) }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        items.iter().fold(
            ([f32::INFINITY; 3], [f32::NEG_INFINITY; 3]),
            |(lo, hi), (p, _)| (smaller3(lo, *p), larger3(hi, *p)),
        )
    }
}

/// [`key_bounds`] with each bound in one SSE register (z repeated in the fourth lane):
/// one vector min and max per item, with two accumulators per bound so consecutive items
/// do not wait on each other.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "sse")]
fn key_bounds_sse(items: &[(Vec3, u32)]) -> (Vec3, Vec3) {
    use std::arch::x86_64::{
        __m128, _mm_cvtss_f32, _mm_max_ps, _mm_min_ps, _mm_set1_ps, _mm_setr_ps, _mm_shuffle_ps,
    };
    let mut lo = [_mm_set1_ps(f32::INFINITY); 2];
    let mut hi = [_mm_set1_ps(f32::NEG_INFINITY); 2];
    let mut pairs = items.chunks_exact(2);
    for pair in &mut pairs {
        for lane in 0..2 {
            let p = pair[lane].0;
            let v = _mm_setr_ps(p[0], p[1], p[2], p[2]);
            lo[lane] = _mm_min_ps(lo[lane], v);
            hi[lane] = _mm_max_ps(hi[lane], v);
        }
    }
    for (p, _) in pairs.remainder() {
        let v = _mm_setr_ps(p[0], p[1], p[2], p[2]);
        lo[0] = _mm_min_ps(lo[0], v);
        hi[0] = _mm_max_ps(hi[0], v);
    }
    let lanes = |v: __m128| -> Vec3 {
        [
            _mm_cvtss_f32(v),
            _mm_cvtss_f32(_mm_shuffle_ps::<0b01_01_01_01>(v, v)),
            _mm_cvtss_f32(_mm_shuffle_ps::<0b10_10_10_10>(v, v)),
        ]
    };
    (
        lanes(_mm_min_ps(lo[0], lo[1])),
        lanes(_mm_max_ps(hi[0], hi[1])),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn leaves_by_recursion(n: usize, leaf_size: usize) -> usize {
        if n <= leaf_size {
            1
        } else {
            leaves_by_recursion(n / 2, leaf_size) + leaves_by_recursion(n - n / 2, leaf_size)
        }
    }

    #[test]
    fn leaf_counts_match_the_recursion() {
        for leaf_size in [1, 2, 4, 8, 16] {
            for n in 1..2000 {
                assert_eq!(
                    leaf_counts(n, leaf_size).0,
                    leaves_by_recursion(n, leaf_size),
                    "n {n} leaf {leaf_size}"
                );
            }
        }
    }

    /// Every item in exactly one leaf, every key inside its subtree's box, leaf payloads
    /// a permutation of the input, nodes in pre-order.
    fn check_tree(mut items: Vec<(Vec3, u32)>, leaf_size: usize) {
        let n = items.len();
        let mut outputs = vec![(); n];
        let mut tree = BoxTree::empty();
        tree.rebuild(&mut items, &mut outputs[..], leaf_size, &|leaf, _| {
            key_bounds(leaf)
        });
        let mut payloads: Vec<u32> = items.iter().map(|&(_, i)| i).collect();
        payloads.sort_unstable();
        assert!(payloads.iter().enumerate().all(|(i, &p)| p == i as u32));
        let mut seen = vec![0u32; n];
        let inside = |p: Vec3, lo: Vec3, hi: Vec3| (0..3).all(|a| lo[a] <= p[a] && p[a] <= hi[a]);
        let mut stack = vec![(tree.root, tree.root_lo, tree.root_hi)];
        while let Some((link, lo, hi)) = stack.pop() {
            if link.is_leaf() {
                assert!(link.count as usize <= leaf_size);
                for i in link.items() {
                    seen[i] += 1;
                    assert!(inside(items[i].0, lo, hi));
                }
            } else {
                let node = tree.nodes[link.first as usize];
                for c in 0..2 {
                    if !node.child[c].is_leaf() {
                        assert!(node.child[c].first > link.first, "pre-order");
                    }
                    // Children's boxes lie in the parent's box.
                    assert!(inside(node.lo(c), lo, hi) && inside(node.hi(c), lo, hi));
                    stack.push((node.child[c], node.lo(c), node.hi(c)));
                }
            }
        }
        assert!(seen.iter().all(|&k| k == 1));
    }

    #[test]
    fn parallel_and_serial_layouts_cover_every_item_once() {
        let spread: Vec<(Vec3, u32)> = (0..10_000u32)
            .map(|i| {
                let f = i as f32;
                ([(f * 0.37).sin(), (f * 0.11).cos(), (f * 0.05).sin()], i)
            })
            .collect();
        // Many equal keys along every axis: the median splits ties.
        let duplicates: Vec<(Vec3, u32)> = (0..9_000u32)
            .map(|i| ([(i % 3) as f32, (i % 5) as f32, 0.0], i))
            .collect();
        for leaf_size in [1, 8, 16] {
            check_tree(spread.clone(), leaf_size);
            check_tree(duplicates.clone(), leaf_size);
            check_tree(vec![([1.0; 3], 0)], leaf_size);
        }
    }

    #[test]
    fn node_distances_equal_box_distances() {
        let lo = [[-1.0, 0.5, 2.0], [0.25, -3.0, 1.0]];
        let hi = [[0.0, 1.5, 2.5], [4.0, -2.0, 1.0]];
        let node = Node::new(lo, hi, [Link::default(); 2]);
        for q in [
            [0.0; 3],
            [-2.0, 7.0, 1.5],
            [3.0, -2.5, 1.0],
            [0.1, 0.2, 0.3],
        ] {
            let want = [0, 1].map(|c| box_distance_squared(lo[c], hi[c], q));
            assert_eq!(node.distances_squared(q), want);
        }
    }

    #[test]
    fn morton_order_is_a_stable_permutation_by_code() {
        let mut queries: Vec<Vec3> = (0..5000)
            .map(|i| {
                let f = i as f32;
                [(f * 0.7).sin(), (f * 0.3).cos(), (f * 0.9).sin()]
            })
            .collect();
        queries.extend([[f32::NAN, 0.0, 0.0], [f32::INFINITY; 3], [0.0; 3], [0.0; 3]]);
        let order = morton_order(&queries, [-1.0; 3], [1.0; 3]);
        let mut sorted = order.clone();
        sorted.sort_unstable();
        assert!(sorted.iter().enumerate().all(|(i, &j)| j == i as u32));
        let code = |q: Vec3| {
            let cell = [0, 1, 2].map(|a| spread_bits(((q[a] + 1.0) * 511.5) as u32));
            (cell[0] << 2) | (cell[1] << 1) | cell[2]
        };
        for pair in order.windows(2) {
            let (a, b) = (pair[0] as usize, pair[1] as usize);
            let (ca, cb) = (code(queries[a]), code(queries[b]));
            assert!(ca < cb || (ca == cb && a < b), "{a} {b}");
        }
    }
}
