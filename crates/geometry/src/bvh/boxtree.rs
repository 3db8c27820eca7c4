//! The binary box tree under both the k-d tree (over points) and the BVH (over
//! triangles): median splits on the longest axis of the items' key points, one flat
//! pre-order node array, children's boxes stored in their parent.
//!
//! Keeping both child boxes in the parent (one 64-byte node, one cache line) means a
//! search step reads one node and decides on both children without touching them, and
//! leaves need no node of their own: a child link is either a node index or a run of
//! items.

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
#[derive(Debug, Clone, Copy, PartialEq, Default)]
#[repr(C, align(64))]
pub(crate) struct Node {
    pub lo: [Vec3; 2],
    pub hi: [Vec3; 2],
    pub child: [Link; 2],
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
    /// `item_box(payload)` gives an item's box (the point itself for points, the corners'
    /// box for triangles) and a value stored at the item's leaf position in `outputs`
    /// (the BVH's triangle corners, gathered while they are at hand; `()` for points).
    /// Keys must be finite; `outputs` has one slot per item. No allocation when the item
    /// count is unchanged.
    ///
    /// The node count of every subtree is known from its item count alone (median splits
    /// into floor and ceiling halves), so both halves of a large range are built at once
    /// into their own slices of the node array, with the same layout as a serial build.
    pub fn rebuild<T: Send>(
        &mut self,
        items: &mut [(Vec3, u32)],
        outputs: &mut [T],
        leaf_size: usize,
        item_box: &(impl Fn(u32) -> (Vec3, Vec3, T) + Sync),
    ) {
        assert_eq!(items.len(), outputs.len(), "one output slot per item");
        let leaf_size = leaf_size.max(1);
        self.nodes
            .resize(inner_node_count(items.len(), leaf_size), Node::default());
        let (root, root_lo, root_hi) =
            build_range(items, outputs, 0, leaf_size, item_box, &mut self.nodes, 0);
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
        let mut stack = [(Link::default(), 0.0f32); STACK_DEPTH];
        stack[0] = (self.root, root_d2);
        let mut depth = 1;
        while depth > 0 {
            depth -= 1;
            let (link, d2) = stack[depth];
            if d2 > visitor.bound() {
                continue;
            }
            if link.is_leaf() {
                visitor.visit_leaf(link.items());
                continue;
            }
            let node = &self.nodes[link.first as usize];
            let d0 = box_distance_squared(node.lo[0], node.hi[0], q);
            let d1 = box_distance_squared(node.lo[1], node.hi[1], q);
            // Push the farther child first so the nearer is searched first and tightens
            // the bound before the farther one is popped and re-checked.
            let near = usize::from(d1 < d0);
            let (near_d2, far_d2) = if near == 0 { (d0, d1) } else { (d1, d0) };
            let bound = visitor.bound();
            if far_d2 <= bound {
                stack[depth] = (node.child[1 - near], far_d2);
                depth += 1;
            }
            if near_d2 <= bound {
                stack[depth] = (node.child[near], near_d2);
                depth += 1;
            }
        }
    }
}

/// Builds the subtree over `items` (which start at leaf position `offset`) into `nodes`,
/// which has exactly its inner node count and starts at index `base` of the whole array;
/// returns its link and box.
#[allow(clippy::too_many_arguments)]
fn build_range<T: Send>(
    items: &mut [(Vec3, u32)],
    outputs: &mut [T],
    offset: usize,
    leaf_size: usize,
    item_box: &(impl Fn(u32) -> (Vec3, Vec3, T) + Sync),
    nodes: &mut [Node],
    base: usize,
) -> (Link, Vec3, Vec3) {
    if items.len() <= leaf_size {
        let mut lo = [f32::INFINITY; 3];
        let mut hi = [f32::NEG_INFINITY; 3];
        for (&(_, payload), output) in items.iter().zip(outputs.iter_mut()) {
            let (l, h, value) = item_box(payload);
            lo = smaller3(lo, l);
            hi = larger3(hi, h);
            *output = value;
        }
        let link = Link {
            first: offset as u32,
            count: items.len() as u32,
        };
        return (link, lo, hi);
    }
    let axis = longest_axis(items);
    let mid = items.len() / 2;
    // Keys are finite (the callers validate them), so two plain comparisons give the
    // numeric order, cheaper than `total_cmp`'s bit juggling in this hottest loop.
    items.select_nth_unstable_by(mid, |a, b| {
        let (x, y) = (a.0[axis], b.0[axis]);
        if x < y {
            std::cmp::Ordering::Less
        } else if x > y {
            std::cmp::Ordering::Greater
        } else {
            std::cmp::Ordering::Equal
        }
    });
    let left_nodes = inner_node_count(mid, leaf_size);
    let (me, below) = nodes.split_at_mut(1);
    let (left_slice, right_slice) = below.split_at_mut(left_nodes);
    let (left_items, right_items) = items.split_at_mut(mid);
    let (left_outputs, right_outputs) = outputs.split_at_mut(mid);
    let (left_base, right_base) = (base + 1, base + 1 + left_nodes);
    let mut build_left = move || {
        build_range(
            left_items,
            left_outputs,
            offset,
            leaf_size,
            item_box,
            left_slice,
            left_base,
        )
    };
    let mut build_right = move || {
        build_range(
            right_items,
            right_outputs,
            offset + mid,
            leaf_size,
            item_box,
            right_slice,
            right_base,
        )
    };
    let ((left, left_lo, left_hi), (right, right_lo, right_hi)) = if mid >= PARALLEL_ITEMS {
        rayon::join(build_left, build_right)
    } else {
        (build_left(), build_right())
    };
    me[0] = Node {
        lo: [left_lo, right_lo],
        hi: [left_hi, right_hi],
        child: [left, right],
    };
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

/// Axis (0, 1, 2) along which the key points of `items` spread most.
fn longest_axis(items: &[(Vec3, u32)]) -> usize {
    // Four independent running boxes: one box would chain every min/max on the previous
    // one, and this pass over all items runs at every level of the build.
    let mut lo = [[f32::INFINITY; 3]; 4];
    let mut hi = [[f32::NEG_INFINITY; 3]; 4];
    let mut quads = items.chunks_exact(4);
    for quad in &mut quads {
        for lane in 0..4 {
            lo[lane] = smaller3(lo[lane], quad[lane].0);
            hi[lane] = larger3(hi[lane], quad[lane].0);
        }
    }
    for (p, _) in quads.remainder() {
        lo[0] = smaller3(lo[0], *p);
        hi[0] = larger3(hi[0], *p);
    }
    let lo = smaller3(smaller3(lo[0], lo[1]), smaller3(lo[2], lo[3]));
    let hi = larger3(larger3(hi[0], hi[1]), larger3(hi[2], hi[3]));
    let extent = vec3::sub(hi, lo);
    if extent[0] >= extent[1] && extent[0] >= extent[2] {
        0
    } else if extent[1] >= extent[2] {
        1
    } else {
        2
    }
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

    #[test]
    fn parallel_and_serial_layouts_cover_every_item_once() {
        let mut items: Vec<(Vec3, u32)> = (0..10_000u32)
            .map(|i| {
                let f = i as f32;
                ([(f * 0.37).sin(), (f * 0.11).cos(), (f * 0.05).sin()], i)
            })
            .collect();
        let keys: Vec<Vec3> = items.iter().map(|(p, _)| *p).collect();
        let mut outputs = vec![(); items.len()];
        let mut tree = BoxTree::empty();
        tree.rebuild(&mut items, &mut outputs, 8, &|i| {
            (keys[i as usize], keys[i as usize], ())
        });
        let mut seen = vec![0u32; items.len()];
        let mut stack = vec![tree.root];
        while let Some(link) = stack.pop() {
            if link.is_leaf() {
                link.items().for_each(|i| seen[i] += 1);
            } else {
                let node = tree.nodes[link.first as usize];
                for c in 0..2 {
                    for i in node.child[c]
                        .is_leaf()
                        .then(|| node.child[c].items())
                        .into_iter()
                        .flatten()
                    {
                        let p = items[i].0;
                        assert!((0..3).all(|a| node.lo[c][a] <= p[a] && p[a] <= node.hi[c][a]));
                    }
                    stack.push(node.child[c]);
                }
            }
        }
        assert!(seen.iter().all(|&n| n == 1));
    }
}
