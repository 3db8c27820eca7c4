//! Signed distances from a closed triangle mesh at the nodes of a regular grid, in
//! libtorch tensor operations only, so they are computed wherever the mesh's tensors
//! are: how the device backend builds its body-SDF grid without the engine.
//!
//! - **Near the surface: exact.** Every triangle measures the exact point–triangle
//!   distance to the nodes of its own box grown by `reach` (a cell diagonal), and each
//!   node keeps its closest triangle (a `scatter_reduce` amin over a key made of the
//!   distance, quantised to 2⁻²⁰ of a cell, and the triangle's index) and, from it, its
//!   closest surface point. A node within `reach` of the surface lies in its closest
//!   triangle's grown box, so its distance is exact (to the quantum). The boxes are
//!   enumerated pair by pair without padding (a triangle pays for its own box, not the
//!   largest one's), in chunks that bound memory.
//! - **Farther out: jump flooding.** Passes at offsets of [`JUMP_STEPS`] cells: each node
//!   adopts the closest point of any of its 26 neighbours at that offset when it is
//!   closer to the node than its own. Every point adopted lies on the surface, so a
//!   flooded distance is an upper bound of the true one; the offsets sum to 15 cells, so
//!   every node within 15 cells (in each axis) of a near node receives some point.
//!   Jump flooding can miss the closest point where the Voronoi regions of surface
//!   points are thin on the grid; docs/architecture.md gives the error measured against
//!   the engine on the default body.
//! - **Sign.** The node's winding number, counted along the grid's z columns: each
//!   triangle a column crosses above a node adds the sign of the triangle's normal's z.
//!   On a closed, consistently oriented mesh that count is the generalised winding
//!   number exactly (an integer), so a node inside two overlapping parts (an arm sunk
//!   into the torso) gets 2, one outside 0 (or −1 in a pocket a fold turns inside out),
//!   and inside means ≥ 1/2: the definition of the engine's winding-number sign and of
//!   its hybrid sign, which equals it.
//!
//! Watertightness of the count: the columns are shifted off the nodes by a small generic
//! offset ([`COLUMN_OFFSET`] of a cell), so that none passes through a vertex except by
//! coincidence, and each edge's side test is computed from its endpoints in index order,
//! so the two triangles sharing an edge see exactly opposite values; a column exactly on
//! an edge is taken to pass on its left in index order, for both triangles, so exactly
//! one of them counts it (or both with opposite signs, where the edge is a fold of the
//! projection). The shift changes a node's sign only where the surface passes within the
//! shift of the node, where its distance is that small too.

use anyhow::{bail, Result};
use tch::{Device, Kind, Tensor};

/// Where a node's column is tested, as fractions of a cell along x and y: away from the
/// node, from the cell's diagonals and from simple ratios, so that a mesh would have to
/// be built on purpose to put a vertex on a column.
pub const COLUMN_OFFSET: [f64; 2] = [0.000_137_2, 0.000_091_7];

/// Offsets, in cells, of the jump-flooding passes: halving from 8 (the offsets sum to
/// 15, beyond the band of 11.7 cells the renderer's grid needs), and a last pass at 1
/// again, which repairs most of what the halving missed.
pub const JUMP_STEPS: [i64; 5] = [8, 4, 2, 1, 1];

/// Pairs of (triangle, node) measured at once: bounds the memory of a chunk's
/// temporaries (a few dozen floats per pair) whatever the device.
const PAIRS_PER_CHUNK: i64 = 1 << 18;

/// Destination nodes one jump-flooding step updates at once (a slab of z layers).
const NODES_PER_SLAB: i64 = 1 << 21;

/// Quantum of the distances in the near phase's keys, per cell: 2⁻²⁰ of a cell (10 nm
/// at 1 cm), far below float32 rounding of the distances themselves.
const KEY_STEPS_PER_CELL: f64 = (1u64 << 20) as f64;

/// No triangle's box holds the node.
const NO_KEY: i64 = i64::MAX;

/// A regular grid: nodes at `lo + spacing · (i, j, k)`, `dims` of them along x, y, z, flat
/// with x fastest, then y, then z.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GridFrame {
    pub lo: [f32; 3],
    pub dims: [i64; 3],
    pub spacing: f32,
}

impl GridFrame {
    pub fn nodes(&self) -> i64 {
        self.dims.iter().product()
    }

    fn validate(&self) -> Result<()> {
        if !(self.spacing.is_finite() && self.spacing > 0.0)
            || self.lo.iter().any(|v| !v.is_finite())
            || self.dims.iter().any(|&n| n < 1)
        {
            bail!("grid distances: not a grid: {self:?}");
        }
        Ok(())
    }

    /// Positions (n, 3) of the nodes with integer coordinates `cells` (n, 3).
    fn positions(&self, cells: &Tensor) -> Tensor {
        let lo = Tensor::from_slice(&self.lo).to_device(cells.device());
        cells.to_kind(Kind::Float) * f64::from(self.spacing) + lo
    }

    /// Integer coordinates (n, 3) of the nodes with flat indices `flat` (n,).
    fn cells(&self, flat: &Tensor) -> Tensor {
        let [nx, ny, _] = self.dims;
        Tensor::stack(
            &[
                flat.remainder(nx),
                flat.floor_divide_scalar(nx).remainder(ny),
                flat.floor_divide_scalar(nx * ny),
            ],
            1,
        )
    }

    /// Flat indices (n,) of integer coordinates `cells` (n, 3) inside the grid.
    fn flat(&self, cells: &Tensor) -> Tensor {
        let [nx, ny, _] = self.dims;
        let stride = Tensor::from_slice(&[1, nx, nx * ny]).to_device(cells.device());
        (cells * stride).sum_dim_intlist(-1, false, Kind::Int64)
    }
}

fn dot(u: &Tensor, v: &Tensor) -> Tensor {
    (u * v).sum_dim_intlist(-1, false, Kind::Float)
}

/// Closest points (P, 3) of triangles `a`, `b`, `c` (P, 3) to points `p` (P, 3), pair by
/// pair: the projection onto the plane where the point projects inside the triangle,
/// else the nearest of the closest points of its three edges (the closest point of a
/// triangle is in its interior or on its boundary). A degenerate triangle is measured by
/// its edges alone.
pub fn closest_points_on_triangles(p: &Tensor, a: &Tensor, b: &Tensor, c: &Tensor) -> Tensor {
    let (ab, bc, ca) = (b - a, c - b, a - c);
    let normal = ab.cross(&(c - a), -1);
    let normal_squared = dot(&normal, &normal);
    let (pa, pb, pc) = (p - a, p - b, p - c);
    let inside = dot(&ab.cross(&pa, -1), &normal).ge(0.0)
        * dot(&bc.cross(&pb, -1), &normal).ge(0.0)
        * dot(&ca.cross(&pc, -1), &normal).ge(0.0)
        * normal_squared.gt(f64::from(f32::MIN_POSITIVE));
    let height = dot(&pa, &normal) / normal_squared.clamp_min(1e-30);
    let projected = p - &normal * height.unsqueeze(-1);
    let on_edge = |from: &Tensor, start: &Tensor, edge: &Tensor| {
        let t = (dot(from, edge) / dot(edge, edge).clamp_min(1e-30)).clamp(0.0, 1.0);
        let q = start + edge * t.unsqueeze(-1);
        let off = p - &q;
        (q, dot(&off, &off))
    };
    let (qa, da) = on_edge(&pa, a, &ab);
    let (qb, db) = on_edge(&pb, b, &bc);
    let (qc, dc) = on_edge(&pc, c, &ca);
    let first = da.le_tensor(&db);
    let q = qa.where_self(&first.unsqueeze(-1), &qb);
    let d = da.minimum(&db);
    let q = q.where_self(&d.le_tensor(&dc).unsqueeze(-1), &qc);
    projected.where_self(&inside.unsqueeze(-1), &q)
}

/// Distances (P,) from points `p` (P, 3) to triangles `a`, `b`, `c` (P, 3), pair by pair
/// ([`closest_points_on_triangles`]).
pub fn point_triangle_distances(p: &Tensor, a: &Tensor, b: &Tensor, c: &Tensor) -> Tensor {
    let off = p - closest_points_on_triangles(p, a, b, c);
    dot(&off, &off).sqrt()
}

/// Per triangle, the first node index along each axis of its box grown by `reach`, and
/// the box's extent in nodes (0 where it misses the grid), clamped into the grid: (T, 3)
/// each. For `columns`, the x and y of the columns are shifted by [`COLUMN_OFFSET`].
fn triangle_node_boxes(
    corners: &Tensor,
    frame: &GridFrame,
    reach: f64,
    columns: bool,
) -> (Tensor, Tensor) {
    let device = corners.device();
    let mut origin = frame.lo.map(f64::from);
    if columns {
        origin[0] += COLUMN_OFFSET[0] * f64::from(frame.spacing);
        origin[1] += COLUMN_OFFSET[1] * f64::from(frame.spacing);
    }
    let origin = Tensor::from_slice(&origin.map(|v| v as f32)).to_device(device);
    let spacing = f64::from(frame.spacing);
    let low = ((corners.amin(1, false) - reach - &origin) / spacing).ceil();
    let high = ((corners.amax(1, false) + reach - &origin) / spacing).floor();
    let last = Tensor::from_slice(&frame.dims.map(|n| (n - 1) as f32)).to_device(device);
    let low = low.clamp_min(0.0).minimum(&last);
    let high = high.minimum(&last);
    let extent = (&high - &low + 1.0).clamp_min(0.0);
    (low.to_kind(Kind::Int64), extent.to_kind(Kind::Int64))
}

/// Calls `visit(triangles, cells)` for every (triangle, node) pair of the triangles'
/// boxes (`low`, `extent` (T, 3)), with the pairs' triangle indices (n,) and the nodes'
/// integer coordinates (n, 3), in chunks of at most `chunk` pairs. The pairs
/// are numbered triangle after triangle and a pair finds its triangle by a binary search
/// of the running box sizes, so no triangle's box is padded and one huge box is split
/// over chunks like any other.
fn for_each_box_pair(
    low: &Tensor,
    extent: &Tensor,
    chunk: i64,
    mut visit: impl FnMut(&Tensor, &Tensor),
) {
    let device = low.device();
    let counts = extent.prod_dim_int(1, false, Kind::Int64);
    let ends = counts.cumsum(0, Kind::Int64);
    let starts = &ends - &counts;
    let total = ends.int64_value(&[-1]);
    let mut first = 0;
    while first < total {
        let n = chunk.max(1).min(total - first);
        let pair = Tensor::arange_start(first, first + n, (Kind::Int64, device));
        let triangle = pair.searchsorted(&ends, false, true, "right", None::<Tensor>);
        let local = &pair - starts.index_select(0, &triangle);
        let size = extent.index_select(0, &triangle);
        let (ex, ey) = (size.select(1, 0), size.select(1, 1));
        let offset = Tensor::stack(
            &[
                local.remainder_tensor(&ex),
                local.floor_divide(&ex).remainder_tensor(&ey),
                local.floor_divide(&(&ex * &ey)),
            ],
            1,
        );
        let cells = low.index_select(0, &triangle) + offset;
        visit(&triangle, &cells);
        first += n;
    }
}

fn triangle_corners(vertices: &Tensor, faces: &Tensor) -> Tensor {
    vertices
        .index_select(0, &faces.flatten(0, -1))
        .view([-1, 3, 3])
}

/// Closest surface points (N, 3) of the grid's nodes that lie within `reach` of some
/// triangle's box, each exact to the key's quantum (2⁻²⁰ of a cell) among the triangles
/// whose box grown by `reach` holds the node; +∞ for the other nodes. Every node within
/// `reach` of the surface gets its exact closest point.
pub fn near_surface_closest_points(
    vertices: &Tensor,
    faces: &Tensor,
    frame: &GridFrame,
    reach: f32,
) -> Tensor {
    let device = vertices.device();
    let corners = triangle_corners(vertices, faces);
    let (low, extent) = triangle_node_boxes(&corners, frame, f64::from(reach), false);
    let quantum = KEY_STEPS_PER_CELL / f64::from(frame.spacing);
    let most = f64::from(i32::MAX);
    let mut keys = Tensor::full([frame.nodes()], NO_KEY, (Kind::Int64, device));
    for_each_box_pair(&low, &extent, PAIRS_PER_CHUNK, |triangle, cells| {
        let points = frame.positions(cells);
        let t = corners.index_select(0, triangle);
        let d =
            point_triangle_distances(&points, &t.select(1, 0), &t.select(1, 1), &t.select(1, 2));
        // The distance in the high 32 bits, the triangle in the low ones: the smallest
        // key is the closest triangle (the lowest index among ties).
        let key = (d.to_kind(Kind::Double) * quantum)
            .round()
            .clamp_max(most)
            .to_kind(Kind::Int64)
            * (1i64 << 32)
            + triangle;
        // (tch names the `scatter_reduce.two` overload, with `include_self`, `_scatter_reduce`.)
        keys = keys.internal_scatter_reduce(0, &frame.flat(cells), &key, "amin", true);
    });
    let near = keys.lt(NO_KEY).nonzero().squeeze_dim(1);
    let triangle = keys.index_select(0, &near).bitwise_and(0xFFFF_FFFFi64);
    let points = frame.positions(&frame.cells(&near));
    let t = corners.index_select(0, &triangle);
    let q = closest_points_on_triangles(&points, &t.select(1, 0), &t.select(1, 1), &t.select(1, 2));
    let mut closest = Tensor::full([frame.nodes(), 3], f64::INFINITY, (Kind::Float, device));
    let _ = closest.index_copy_(0, &near, &q);
    closest
}

/// Node coordinates along one axis, shaped to broadcast over (z, y, x).
fn axis_coordinates(frame: &GridFrame, axis: usize, device: Device) -> Tensor {
    let n = frame.dims[axis];
    let c = Tensor::arange(n, (Kind::Float, device)) * f64::from(frame.spacing)
        + f64::from(frame.lo[axis]);
    let mut shape = [1i64, 1, 1];
    shape[2 - axis] = n;
    c.view(shape)
}

/// Jump flooding of `closest` (N, 3) (+∞ rows: none yet) with passes at `steps` cells:
/// each node adopts the closest point of a neighbour at the step (26 of them) when it is
/// closer to the node than its own. Points only move between nodes, so each node ends
/// with a point of the input set, never farther than its own was.
pub fn jump_flood(closest: &Tensor, frame: &GridFrame, steps: &[i64]) -> Tensor {
    let device = closest.device();
    let [nx, ny, nz] = frame.dims;
    let points = closest.view([nz, ny, nx, 3]).copy();
    let axes = [0, 1, 2].map(|a| axis_coordinates(frame, a, device));
    // Squared distances from the nodes of the box starting at `at` (z, y, x) to `p`,
    // points over the same box.
    let distances = |p: &Tensor, at: [i64; 3]| {
        let size = p.size();
        let mut sum: Option<Tensor> = None;
        for (a, axis) in axes.iter().enumerate() {
            let dim = 2 - a as i64;
            let c = axis.narrow(dim, at[dim as usize], size[dim as usize]);
            let term = (p.select(3, a as i64) - c).square();
            sum = Some(match sum {
                None => term,
                Some(s) => s + term,
            });
        }
        sum.expect("three axes")
    };
    let best = distances(&points, [0, 0, 0]);
    let layers = (NODES_PER_SLAB / (nx * ny)).max(1);
    let dims = [nz, ny, nx];
    for &step in steps {
        for offset in neighbour_offsets(step) {
            // Destination nodes whose neighbour at `offset` is inside the grid.
            let start: [i64; 3] = std::array::from_fn(|a| (-offset[a]).max(0));
            let len: [i64; 3] = std::array::from_fn(|a| dims[a] - offset[a].abs());
            if len.iter().any(|&l| l <= 0) {
                continue;
            }
            let mut z = start[0];
            while z < start[0] + len[0] {
                let lz = layers.min(start[0] + len[0] - z);
                let at = [z, start[1], start[2]];
                let window = |t: &Tensor, from: [i64; 3]| {
                    t.narrow(0, from[0], lz)
                        .narrow(1, from[1], len[1])
                        .narrow(2, from[2], len[2])
                };
                let source = window(&points, std::array::from_fn(|a| at[a] + offset[a]));
                let d = distances(&source, at);
                let mut here_best = window(&best, at);
                let better = d.lt_tensor(&here_best);
                let mut here = window(&points, at);
                let adopted = source.where_self(&better.unsqueeze(-1), &here);
                here.copy_(&adopted);
                here_best.copy_(&d.minimum(&here_best));
                z += lz;
            }
        }
    }
    points.view([-1, 3])
}

/// The 26 offsets (z, y, x) of a step: every combination of −step, 0, +step but zero.
fn neighbour_offsets(step: i64) -> Vec<[i64; 3]> {
    let values = [-step, 0, step];
    let mut out = Vec::with_capacity(26);
    for dz in values {
        for dy in values {
            for dx in values {
                if (dz, dy, dx) != (0, 0, 0) {
                    out.push([dz, dy, dx]);
                }
            }
        }
    }
    out
}

/// The cell diagonal: the reach of the near phase, so that every node of a cell the
/// surface passes through is exact (a corner of such a cell is within a diagonal of the
/// surface point inside it).
pub fn near_reach(frame: &GridFrame) -> f32 {
    frame.spacing * 3f32.sqrt()
}

/// Unsigned distances (N,) of the grid's nodes from the mesh, truncated at `band`: exact
/// within [`near_reach`] of the surface, jump-flooded upper bounds beyond (see the module
/// notes).
pub fn unsigned_distances_in_band(
    vertices: &Tensor,
    faces: &Tensor,
    frame: &GridFrame,
    band: f32,
) -> Tensor {
    let reach = near_reach(frame).min(band);
    let near = near_surface_closest_points(vertices, faces, frame, reach);
    let closest = if reach < band {
        jump_flood(&near, frame, &JUMP_STEPS)
    } else {
        near
    };
    let device = vertices.device();
    let [nx, ny, nz] = frame.dims;
    let axes = [0, 1, 2].map(|a| axis_coordinates(frame, a, device));
    let points = closest.view([nz, ny, nx, 3]);
    let squared = (0..3)
        .map(|a| (points.select(3, a as i64) - &axes[a]).square())
        .reduce(|s, t| s + t)
        .expect("three axes");
    squared.sqrt().clamp_max(f64::from(band)).flatten(0, -1)
}

/// Side of the column point `xy` (n, 2) of each pair against edge u→v of its triangle
/// (`corners_xy` (n, 3, 2), vertex `indices` (n, 3)), from the edge's endpoints in index
/// order (exactly negated for the reversed edge): > 0 when the point is left of u→v seen
/// from +z. A point exactly on the edge's line counts as left of the edge in index
/// order, for both triangles that share it.
fn edge_side(xy: &Tensor, corners_xy: &Tensor, indices: &Tensor, u: i64, v: i64) -> Tensor {
    let forward = indices.select(1, u).lt_tensor(&indices.select(1, v));
    let (pu, pv) = (corners_xy.select(1, u), corners_xy.select(1, v));
    let f = forward.unsqueeze(-1);
    let first = pu.where_self(&f, &pv);
    let second = pv.where_self(&f, &pu);
    let edge = &second - &first;
    let off = xy - &first;
    let side = edge.select(-1, 0) * off.select(-1, 1) - edge.select(-1, 1) * off.select(-1, 0);
    let side = side.where_scalarother(&side.ne(0.0), f64::from(f32::MIN_POSITIVE));
    side * (forward.to_kind(Kind::Float) * 2.0 - 1.0)
}

/// Winding numbers (N,) of the grid's nodes (each at its shifted column, see the module
/// notes): for every node, the sum over the triangles its column crosses above it of the
/// sign of the triangle's normal's z.
pub fn column_winding_numbers(vertices: &Tensor, faces: &Tensor, frame: &GridFrame) -> Tensor {
    let device = vertices.device();
    let corners = triangle_corners(vertices, faces);
    let (low, extent) = triangle_node_boxes(&corners, frame, 0.0, true);
    // One layer: the pairs are (triangle, column).
    let ones = Tensor::ones([extent.size()[0], 1], (Kind::Int64, device));
    let low = Tensor::cat(&[low.narrow(1, 0, 2), ones.zeros_like()], 1);
    let extent = Tensor::cat(&[extent.narrow(1, 0, 2), ones], 1);
    let [nx, ny, nz] = frame.dims;
    let spacing = f64::from(frame.spacing);
    let origin = Tensor::from_slice(&[
        frame.lo[0] + (COLUMN_OFFSET[0] * spacing) as f32,
        frame.lo[1] + (COLUMN_OFFSET[1] * spacing) as f32,
    ])
    .to_device(device);
    let mut crossings = Tensor::zeros([frame.nodes()], (Kind::Float, device));
    for_each_box_pair(&low, &extent, PAIRS_PER_CHUNK, |triangle, cells| {
        let column = cells.narrow(1, 0, 2);
        let xy = column.to_kind(Kind::Float) * spacing + &origin;
        let tri = corners.index_select(0, triangle);
        let indices = faces.index_select(0, triangle);
        let corners_xy = tri.narrow(2, 0, 2);
        // Opposite corner 0, 1, 2: edges 1→2, 2→0, 0→1.
        let e0 = edge_side(&xy, &corners_xy, &indices, 1, 2);
        let e1 = edge_side(&xy, &corners_xy, &indices, 2, 0);
        let e2 = edge_side(&xy, &corners_xy, &indices, 0, 1);
        let positive = e0.gt(0.0) * e1.gt(0.0) * e2.gt(0.0);
        let negative = e0.lt(0.0) * e1.lt(0.0) * e2.lt(0.0);
        let hit = positive.logical_or(&negative);
        let area = &e0 + &e1 + &e2;
        let z = tri.select(2, 2);
        // Barycentric weights of one sign: the crossing is a convex combination of the
        // corners' heights.
        let crossing = (&e0 * z.select(1, 0) + &e1 * z.select(1, 1) + &e2 * z.select(1, 2))
            / area.where_scalarother(&hit, 1.0);
        // The crossing counts for the nodes below it: add at the highest such node, then
        // sum from the top of each column down.
        let below = ((crossing - f64::from(frame.lo[2])) / spacing).floor();
        let hit = hit * below.ge(0.0);
        let below = below.clamp(0.0, (nz - 1) as f64).to_kind(Kind::Int64);
        let sign = positive.to_kind(Kind::Float) - negative.to_kind(Kind::Float);
        let flat = column.select(1, 0) + column.select(1, 1) * nx + below * (nx * ny);
        let add = sign * hit.to_kind(Kind::Float);
        crossings = crossings.index_add(0, &flat, &add);
    });
    crossings
        .view([nz, ny, nx])
        .flip([0])
        .cumsum(0, Kind::Float)
        .flip([0])
        .flatten(0, -1)
}

/// Signed distances (N,) of the grid's nodes from the closed mesh (`vertices` (V, 3),
/// `faces` (F, 3) indices), negative inside, truncated at ±`band`; no gradient. Errors
/// for malformed shapes, indices out of range, non-finite vertices or a bad frame.
pub fn grid_signed_distances(
    vertices: &Tensor,
    faces: &Tensor,
    frame: &GridFrame,
    band: f32,
) -> Result<Tensor> {
    if vertices.dim() != 2 || vertices.size()[1] != 3 {
        bail!(
            "grid distances: vertices must be (V, 3), got {:?}",
            vertices.size()
        );
    }
    if faces.dim() != 2 || faces.size()[1] != 3 || faces.size()[0] == 0 {
        bail!(
            "grid distances: faces must be (F, 3) with F > 0, got {:?}",
            faces.size()
        );
    }
    if !(band.is_finite() && band > 0.0) {
        bail!("grid distances: band must be positive, got {band}");
    }
    frame.validate()?;
    if faces.size()[0] > i64::from(u32::MAX) {
        bail!(
            "grid distances: {} faces, at most 2³² supported",
            faces.size()[0]
        );
    }
    tch::no_grad(|| -> Result<Tensor> {
        let vertices = vertices.to_kind(Kind::Float);
        let faces = faces.to_kind(Kind::Int64).to_device(vertices.device());
        let (least, most) = (faces.min().int64_value(&[]), faces.max().int64_value(&[]));
        if least < 0 || most >= vertices.size()[0] {
            bail!(
                "grid distances: face indices {least}..={most} outside the {} vertices",
                vertices.size()[0]
            );
        }
        if vertices.isfinite().all().int64_value(&[]) == 0 {
            bail!("grid distances: vertices are not all finite");
        }
        let magnitude = unsigned_distances_in_band(&vertices, &faces, frame, band);
        let winding = column_winding_numbers(&vertices, &faces, frame);
        Ok(magnitude.where_self(&winding.lt(0.5), &(-&magnitude)))
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use avatargen_geometry::bvh::testing::{
        box_mesh, brute_force_closest, brute_force_winding_number, ellipsoid, merge,
    };
    use avatargen_geometry::mesh::TriMesh;
    use tch::Device;

    fn tensor(rows: &[[f32; 3]]) -> Tensor {
        let flat: Vec<f32> = rows.iter().flatten().copied().collect();
        Tensor::from_slice(&flat).view([-1, 3])
    }

    /// The distance to a dense barycentric sampling of the triangle: an upper bound
    /// within `edge / steps` of the true distance.
    fn sampled_distance(p: [f32; 3], t: [[f32; 3]; 3], steps: usize) -> f32 {
        let mut best = f32::INFINITY;
        for i in 0..=steps {
            for j in 0..=steps - i {
                let (u, v) = (i as f32 / steps as f32, j as f32 / steps as f32);
                let w = 1.0 - u - v;
                let q: Vec<f32> = (0..3)
                    .map(|a| u * t[0][a] + v * t[1][a] + w * t[2][a])
                    .collect();
                let d = (0..3).map(|a| (p[a] - q[a]).powi(2)).sum::<f32>().sqrt();
                best = best.min(d);
            }
        }
        best
    }

    #[test]
    fn point_triangle_distances_by_hand() {
        // The triangle (0,0,0), (1,0,0), (0,1,0): above its interior, beyond a vertex,
        // beside an edge, and on it.
        let tri = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
        let points = [
            ([0.25, 0.25, 2.0], 2.0),
            ([2.0, 0.0, 0.0], 1.0),
            ([-3.0, -4.0, 0.0], 5.0),
            ([0.5, -1.0, 1.0], 2f32.sqrt()),
            ([1.0, 1.0, 0.0], 0.5f32.sqrt()),
            ([0.1, 0.1, 0.0], 0.0),
        ];
        let p = tensor(&points.map(|(p, _)| p));
        let n = points.len() as i64;
        let corner = |k: usize| tensor(&[tri[k]]).expand([n, 3], false);
        let d = Vec::<f32>::try_from(point_triangle_distances(
            &p,
            &corner(0),
            &corner(1),
            &corner(2),
        ))
        .unwrap();
        for ((_, want), got) in points.iter().zip(d) {
            assert!((got - want).abs() < 1e-6, "{got} against {want}");
        }
    }

    #[test]
    fn point_triangle_distances_match_a_dense_sampling_of_random_triangles() {
        tch::manual_seed(3);
        let n = 200;
        let corners = Tensor::rand([n, 3, 3], (Kind::Float, Device::Cpu)) * 2.0 - 1.0;
        let p = Tensor::rand([n, 3], (Kind::Float, Device::Cpu)) * 3.0 - 1.5;
        let d = Vec::<f32>::try_from(point_triangle_distances(
            &p,
            &corners.select(1, 0),
            &corners.select(1, 1),
            &corners.select(1, 2),
        ))
        .unwrap();
        let c = Vec::<f32>::try_from(corners.flatten(0, -1)).unwrap();
        let q = Vec::<f32>::try_from(p.flatten(0, -1)).unwrap();
        let steps = 200;
        for i in 0..n as usize {
            let t: [[f32; 3]; 3] =
                std::array::from_fn(|k| std::array::from_fn(|a| c[i * 9 + k * 3 + a]));
            let longest = (0..3)
                .map(|k| {
                    let (u, v) = (t[k], t[(k + 1) % 3]);
                    (0..3).map(|a| (u[a] - v[a]).powi(2)).sum::<f32>().sqrt()
                })
                .fold(0.0, f32::max);
            let sampled = sampled_distance([q[i * 3], q[i * 3 + 1], q[i * 3 + 2]], t, steps);
            // Exact is never above the sampled bound, and at most a sample spacing below.
            assert!(d[i] <= sampled + 1e-5, "{i}: {} above {sampled}", d[i]);
            assert!(
                d[i] >= sampled - longest / steps as f32 - 1e-5,
                "{i}: {} far below {sampled}",
                d[i]
            );
        }
    }

    /// A closed box with outward-facing triangles ((b − a) × (c − a) points out).
    fn cuboid(lo: [f32; 3], hi: [f32; 3], first: i64) -> (Vec<[f32; 3]>, Vec<[i64; 3]>) {
        let v: Vec<[f32; 3]> = (0..8)
            .map(|i| {
                [
                    if i & 1 == 0 { lo[0] } else { hi[0] },
                    if i & 2 == 0 { lo[1] } else { hi[1] },
                    if i & 4 == 0 { lo[2] } else { hi[2] },
                ]
            })
            .collect();
        let quads = [
            [0, 2, 3, 1], // z = lo, facing −z
            [4, 5, 7, 6], // z = hi
            [0, 1, 5, 4], // y = lo
            [2, 6, 7, 3], // y = hi
            [0, 4, 6, 2], // x = lo
            [1, 3, 7, 5], // x = hi
        ];
        let f = quads
            .iter()
            .flat_map(|q| [[q[0], q[1], q[2]], [q[0], q[2], q[3]]])
            .map(|t| t.map(|i| i + first))
            .collect();
        (v, f)
    }

    fn two_overlapping_boxes() -> (Tensor, Tensor, [[f32; 3]; 4]) {
        // Faces off the nodes, so that every node is inside or outside without doubt.
        let a = ([0.112, 0.093, 0.127], [0.611, 0.486, 0.452]);
        let b = ([0.343, 0.218, 0.261], [0.857, 0.703, 0.788]);
        let (mut v, mut f) = cuboid(a.0, a.1, 0);
        let (v2, f2) = cuboid(b.0, b.1, 8);
        v.extend(v2);
        f.extend(f2);
        let faces: Vec<i64> = f.iter().flatten().copied().collect();
        (
            tensor(&v),
            Tensor::from_slice(&faces).view([-1, 3]),
            [a.0, a.1, b.0, b.1],
        )
    }

    fn frame() -> GridFrame {
        GridFrame {
            lo: [0.0, 0.0, 0.0],
            dims: [20, 18, 19],
            spacing: 0.05,
        }
    }

    fn node(frame: &GridFrame, i: i64) -> [f32; 3] {
        let [nx, ny, _] = frame.dims;
        let idx = [i % nx, (i / nx) % ny, i / (nx * ny)];
        std::array::from_fn(|a| frame.lo[a] + idx[a] as f32 * frame.spacing)
    }

    #[test]
    fn column_winding_numbers_count_overlapping_closed_parts() {
        let (vertices, faces, boxes) = two_overlapping_boxes();
        let frame = frame();
        let w = Vec::<f32>::try_from(column_winding_numbers(&vertices, &faces, &frame)).unwrap();
        let inside =
            |p: [f32; 3], lo: [f32; 3], hi: [f32; 3]| (0..3).all(|a| lo[a] < p[a] && p[a] < hi[a]);
        for (i, &got) in w.iter().enumerate() {
            let p = node(&frame, i as i64);
            let want = inside(p, boxes[0], boxes[1]) as i32 + inside(p, boxes[2], boxes[3]) as i32;
            assert_eq!(got, want as f32, "node {p:?}");
        }
        assert!(w.contains(&2.0));
    }

    #[test]
    fn grid_signed_distances_of_overlapping_boxes_by_hand() {
        let (vertices, faces, boxes) = two_overlapping_boxes();
        let frame = frame();
        let band = 0.12;
        let d =
            Vec::<f32>::try_from(grid_signed_distances(&vertices, &faces, &frame, band).unwrap())
                .unwrap();
        // Signed distance to a box; the union's is the smaller of the two outside, and
        // inside either box it is minus the distance to the union's boundary, which for
        // these boxes is the larger depth of the two where both contain the point (their
        // faces cross).
        let box_sdf = |p: [f32; 3], lo: [f32; 3], hi: [f32; 3]| {
            let q: Vec<f32> = (0..3).map(|a| (lo[a] - p[a]).max(p[a] - hi[a])).collect();
            let outside = q.iter().map(|v| v.max(0.0).powi(2)).sum::<f32>().sqrt();
            outside + q.iter().copied().fold(f32::MIN, f32::max).min(0.0)
        };
        let mut checked = 0;
        for (i, &got) in d.iter().enumerate() {
            let p = node(&frame, i as i64);
            let (da, db) = (
                box_sdf(p, boxes[0], boxes[1]),
                box_sdf(p, boxes[2], boxes[3]),
            );
            if da < 0.0 && db < 0.0 {
                // Inside both: the mesh's surface there includes the buried faces, so its
                // distance is the nearer of the two boxes' boundaries.
                let want = -(-da).min(-db).min(band);
                assert!((got - want).abs() < 1e-5, "{p:?}: {got} against {want}");
            } else {
                let surface = if da < 0.0 {
                    // Inside one box only: the nearer of its own boundary and the other
                    // box's faces (outside the other box, at distance db).
                    -(-da).min(db)
                } else if db < 0.0 {
                    -(-db).min(da)
                } else {
                    da.min(db)
                };
                let want = surface.clamp(-band, band);
                assert!((got - want).abs() < 1e-5, "{p:?}: {got} against {want}");
            }
            checked += 1;
        }
        assert_eq!(checked, frame.nodes());
        assert!(d.contains(&band) && d.iter().any(|&v| v < -0.05));
    }

    /// A small closed mesh that overlaps itself: two crossing ellipsoids and a box sunk
    /// into the first (1,292 triangles).
    fn small_mesh() -> TriMesh {
        merge(&[
            ellipsoid([0.0, 0.0, 0.0], [0.21, 0.13, 0.16], 3),
            ellipsoid([0.12, 0.07, 0.03], [0.09, 0.17, 0.08], 2),
            box_mesh([-0.25, -0.06, -0.05], [-0.11, 0.04, 0.07]),
        ])
    }

    fn mesh_tensors(mesh: &TriMesh) -> (Tensor, Tensor) {
        let faces: Vec<i64> = mesh
            .triangles
            .iter()
            .flatten()
            .map(|&i| i64::from(i))
            .collect();
        (
            tensor(&mesh.positions),
            Tensor::from_slice(&faces).view([-1, 3]),
        )
    }

    /// Nodes off the mesh's symmetry planes, spacing 2.5 cm.
    fn small_frame() -> GridFrame {
        GridFrame {
            lo: [-0.331, -0.272, -0.289],
            dims: [27, 23, 25],
            spacing: 0.025,
        }
    }

    fn row_distances(frame: &GridFrame, closest: &Tensor) -> Vec<f32> {
        let c = Vec::<f32>::try_from(closest.flatten(0, -1)).unwrap();
        (0..frame.nodes())
            .map(|i| {
                let p = node(frame, i);
                let q = &c[i as usize * 3..i as usize * 3 + 3];
                (0..3).map(|a| (p[a] - q[a]).powi(2)).sum::<f32>().sqrt()
            })
            .collect()
    }

    #[test]
    fn near_nodes_are_exact_and_flooded_ones_upper_bounds_by_brute_force() {
        let mesh = small_mesh();
        let (vertices, faces) = mesh_tensors(&mesh);
        let frame = small_frame();
        let (reach, band) = (near_reach(&frame), 0.12);
        let near = near_surface_closest_points(&vertices, &faces, &frame, reach);
        let flooded = jump_flood(&near, &frame, &JUMP_STEPS);
        let near = row_distances(&frame, &near);
        let flooded = row_distances(&frame, &flooded);
        let (mut exact, mut errors) = (0, Vec::new());
        for i in 0..frame.nodes() as usize {
            let truth = brute_force_closest(&mesh, node(&frame, i as i64))
                .1
                .distance_squared
                .sqrt();
            if truth <= reach {
                assert!(
                    (near[i] - truth).abs() <= 1e-6,
                    "{i}: {} against {truth}",
                    near[i]
                );
                exact += 1;
            }
            // A near node's point is on some triangle: never closer than the surface.
            if near[i].is_finite() {
                assert!(near[i] >= truth - 1e-6, "{i}: {} below {truth}", near[i]);
            }
            if truth <= band {
                assert!(
                    flooded[i] >= truth - 1e-6,
                    "{i}: {} below {truth}",
                    flooded[i]
                );
                assert!(flooded[i] <= near[i], "{i}: flooding moved away");
                errors.push(flooded[i] - truth);
            }
        }
        errors.sort_by(f32::total_cmp);
        let worst = errors[errors.len() - 1];
        let off = errors.iter().filter(|&&e| e > 1e-6).count();
        eprintln!(
            "{exact} near nodes exact; {} band nodes flooded, {off} above the truth, by at most {worst:.2e} m",
            errors.len()
        );
        assert!(exact > 1000 && errors.len() > 4 * exact / 3);
        assert!(worst < 0.1 * frame.spacing, "flooding error {worst}");
    }

    #[test]
    fn column_winding_numbers_equal_exact_winding_numbers_of_an_overlapping_mesh() {
        let mesh = small_mesh();
        let (vertices, faces) = mesh_tensors(&mesh);
        let frame = small_frame();
        let w = Vec::<f32>::try_from(column_winding_numbers(&vertices, &faces, &frame)).unwrap();
        let mut counts = [0usize; 4];
        for (i, &got) in w.iter().enumerate() {
            let p = node(&frame, i as i64);
            let exact = brute_force_winding_number(&mesh, p);
            // The column is shifted by microns: only nodes on the surface may differ.
            if brute_force_closest(&mesh, p).1.distance_squared < 1e-8 {
                continue;
            }
            assert!((exact - exact.round()).abs() < 1e-3, "{p:?}: {exact}");
            assert_eq!(f64::from(got), exact.round(), "{p:?}");
            counts[(got as usize).min(3)] += 1;
        }
        eprintln!("winding 0, 1, 2: {:?} nodes", &counts[..3]);
        assert!(counts[1] > 100 && counts[2] > 20, "{counts:?}");
    }

    #[test]
    fn box_pairs_visit_every_node_of_every_box_once_whatever_the_chunk() {
        let boxes = [
            ([0, 0, 0], [2, 3, 1]),
            ([2, 1, 0], [1, 1, 1]),
            ([5, 5, 5], [0, 3, 3]),
            ([1, 1, 1], [3, 2, 2]),
        ];
        let ints = |rows: Vec<[i64; 3]>| Tensor::from_slice(&rows.concat()).view([-1, 3]);
        let low = ints(boxes.iter().map(|b| b.0).collect());
        let extent = ints(boxes.iter().map(|b| b.1).collect());
        let mut want = Vec::new();
        for (t, (lo, size)) in boxes.iter().enumerate() {
            for z in 0..size[2] {
                for y in 0..size[1] {
                    for x in 0..size[0] {
                        want.push([t as i64, lo[0] + x, lo[1] + y, lo[2] + z]);
                    }
                }
            }
        }
        want.sort();
        for chunk in [1, 5, 1000] {
            let mut got = Vec::new();
            for_each_box_pair(&low, &extent, chunk, |triangle, cells| {
                assert!(triangle.size()[0] <= chunk);
                let t = Vec::<i64>::try_from(triangle).unwrap();
                let c = Vec::<i64>::try_from(cells.flatten(0, -1)).unwrap();
                for (k, &t) in t.iter().enumerate() {
                    got.push([t, c[3 * k], c[3 * k + 1], c[3 * k + 2]]);
                }
            });
            got.sort();
            assert_eq!(got, want, "chunk {chunk}");
        }
    }

    #[test]
    fn bad_meshes_and_frames_are_errors() {
        let (vertices, faces, _) = two_overlapping_boxes();
        let frame = frame();
        assert!(grid_signed_distances(&vertices, &faces, &frame, 0.1).is_ok());
        let out_of_range = &faces + 100;
        assert!(grid_signed_distances(&vertices, &out_of_range, &frame, 0.1).is_err());
        assert!(grid_signed_distances(&vertices, &(&faces - 1), &frame, 0.1).is_err());
        let broken = vertices.copy();
        let _ = broken.get(3).get(1).fill_(f64::NAN);
        assert!(grid_signed_distances(&broken, &faces, &frame, 0.1).is_err());
        assert!(grid_signed_distances(&vertices.view([-1]), &faces, &frame, 0.1).is_err());
        assert!(grid_signed_distances(&vertices, &faces.narrow(1, 0, 2), &frame, 0.1).is_err());
        assert!(grid_signed_distances(&vertices, &faces, &frame, 0.0).is_err());
        for bad in [
            GridFrame {
                spacing: 0.0,
                ..frame
            },
            GridFrame {
                dims: [0, 3, 3],
                ..frame
            },
            GridFrame {
                lo: [f32::NAN, 0.0, 0.0],
                ..frame
            },
        ] {
            assert!(grid_signed_distances(&vertices, &faces, &bad, 0.1).is_err());
        }
    }
}
