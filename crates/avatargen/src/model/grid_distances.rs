//! Signed distances from a closed triangle mesh at the nodes of a regular grid, in
//! libtorch tensor operations only, so they are computed wherever the mesh's tensors
//! are: how the device backend builds its body-SDF grid without the engine.
//!
//! - **Magnitude.** Every triangle measures the exact point–triangle distance to the
//!   nodes of its own box grown by the band, and each node keeps the smallest
//!   (`scatter_reduce` amin, starting from the band). A node within the band of the
//!   surface therefore gets its exact distance (its closest triangle's box holds it);
//!   one beyond keeps the band, the engine's truncation.
//! - **Sign.** The node's winding number, counted along the grid's z columns: each
//!   triangle a column crosses above a node adds the sign of the triangle's normal's z.
//!   On a closed, consistently oriented mesh that count is the winding number exactly,
//!   so a node inside two overlapping parts (an arm sunk into the torso) gets 2, one
//!   outside 0, and inside means ≥ 1/2: the sign the engine's winding-number and hybrid
//!   methods give, without a tree.
//!
//! Watertightness of the count: the columns are shifted off the nodes by a small generic
//! offset ([`COLUMN_OFFSET`] of a cell), so that none passes through a vertex or along an
//! edge except by coincidence, and each edge's side test is computed from its endpoints
//! in index order, so two triangles sharing an edge see exactly opposite values and a
//! column through the edge is counted by exactly one of them (or by both with opposite
//! signs, where the edge is a fold of the projection). The shift changes a node's sign
//! only where the surface passes within the shift of the node, where its distance is
//! that small too.

use anyhow::{bail, Result};
use tch::{Kind, Tensor};

/// Where a node's column is tested, as fractions of a cell along x and y: away from the
/// node, from the cell's diagonals and from simple ratios, so that a mesh would have to
/// be built on purpose to put a vertex or an edge on a column.
pub const COLUMN_OFFSET: [f64; 2] = [0.000_137_2, 0.000_091_7];

/// Pairs of (triangle, node) measured at once: bounds the memory of a chunk's
/// temporaries (a few dozen floats per pair) whatever the device.
const PAIRS_PER_CHUNK: i64 = 1 << 20;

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
}

/// Distances (P,) from points `p` (P, 3) to triangles `a`, `b`, `c` (P, 3), pair by pair:
/// the distance to the plane where the point projects inside the triangle, else to the
/// nearest of its three edges (the closest point of a triangle is in its interior or on
/// its boundary). A degenerate triangle is measured by its edges alone.
pub fn point_triangle_distances(p: &Tensor, a: &Tensor, b: &Tensor, c: &Tensor) -> Tensor {
    let dot = |u: &Tensor, v: &Tensor| (u * v).sum_dim_intlist(-1, false, Kind::Float);
    let (ab, bc, ca) = (b - a, c - b, a - c);
    let normal = ab.cross(&(c - a), -1);
    let normal_squared = dot(&normal, &normal);
    let (pa, pb, pc) = (p - a, p - b, p - c);
    let inside = dot(&ab.cross(&pa, -1), &normal).ge(0.0)
        * dot(&bc.cross(&pb, -1), &normal).ge(0.0)
        * dot(&ca.cross(&pc, -1), &normal).ge(0.0)
        * normal_squared.gt(f64::from(f32::MIN_POSITIVE));
    let plane_squared = dot(&pa, &normal).square() / normal_squared.clamp_min(1e-30);
    let segment_squared = |from: &Tensor, edge: &Tensor| {
        let t = (dot(from, edge) / dot(edge, edge).clamp_min(1e-30)).clamp(0.0, 1.0);
        let off = from - edge * t.unsqueeze(-1);
        dot(&off, &off)
    };
    let edges_squared = segment_squared(&pa, &ab)
        .minimum(&segment_squared(&pb, &bc))
        .minimum(&segment_squared(&pc, &ca));
    plane_squared.where_self(&inside, &edges_squared).sqrt()
}

/// Per triangle, the first node index along each axis of its box grown by `reach`, and
/// the box's extent in nodes (at least 1), clamped into the grid: (T, 3) each. For
/// `columns`, the x and y of the columns are shifted by [`COLUMN_OFFSET`].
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

/// The offsets (N, 3) of a box of `size` nodes, x fastest.
fn box_offsets(size: [i64; 3], device: tch::Device) -> Tensor {
    let axis = |n: i64| Tensor::arange(n, (Kind::Int64, device));
    let grids = Tensor::meshgrid_indexing(&[axis(size[2]), axis(size[1]), axis(size[0])], "ij");
    Tensor::stack(
        &[
            grids[2].flatten(0, -1),
            grids[1].flatten(0, -1),
            grids[0].flatten(0, -1),
        ],
        1,
    )
}

fn largest_extent(extent: &Tensor) -> [i64; 3] {
    let largest = Vec::<i64>::try_from(extent.amax(0, false).to_device(tch::Device::Cpu))
        .expect("three extents");
    [largest[0].max(1), largest[1].max(1), largest[2].max(1)]
}

/// Unsigned distances (N,) of the grid's nodes from the mesh, exact within `band` of it
/// and `band` beyond.
pub fn unsigned_distances_in_band(
    vertices: &Tensor,
    faces: &Tensor,
    frame: &GridFrame,
    band: f32,
) -> Tensor {
    let device = vertices.device();
    let corners = vertices
        .index_select(0, &faces.flatten(0, -1))
        .view([-1, 3, 3]);
    let (low, extent) = triangle_node_boxes(&corners, frame, f64::from(band), false);
    let size = largest_extent(&extent);
    let offsets = box_offsets(size, device);
    let per_triangle = offsets.size()[0];
    let [nx, ny, _] = frame.dims;
    let stride = Tensor::from_slice(&[1, nx, nx * ny]).to_device(device);
    let last = Tensor::from_slice(&frame.dims.map(|n| n - 1)).to_device(device);
    let lo = Tensor::from_slice(&frame.lo).to_device(device);
    let mut distances = Tensor::full([frame.nodes()], f64::from(band), (Kind::Float, device));
    let triangles = corners.size()[0];
    let chunk = (PAIRS_PER_CHUNK / per_triangle).max(1);
    let mut start = 0;
    while start < triangles {
        let n = chunk.min(triangles - start);
        let tri = corners.narrow(0, start, n);
        // (n, per_triangle, 3) node indices, and whether each lies in its triangle's box.
        let index = low.narrow(0, start, n).unsqueeze(1) + offsets.unsqueeze(0);
        let valid = offsets
            .unsqueeze(0)
            .lt_tensor(&extent.narrow(0, start, n).unsqueeze(1))
            .all_dim(-1, false);
        let points = (index.to_kind(Kind::Float) * f64::from(frame.spacing) + &lo).view([-1, 3]);
        let expand = |k: i64| {
            tri.select(1, k)
                .unsqueeze(1)
                .expand([n, per_triangle, 3], false)
                .reshape([-1, 3])
        };
        let d = point_triangle_distances(&points, &expand(0), &expand(1), &expand(2));
        let d = d.masked_fill(&valid.flatten(0, -1).logical_not(), f64::INFINITY);
        // Pairs outside their box are measured as infinitely far; their index only has
        // to be a valid one.
        let flat = (index.minimum(&last) * &stride).sum_dim_intlist(-1, false, Kind::Int64);
        // (tch names the `scatter_reduce.two` overload, with `include_self`, `_scatter_reduce`.)
        distances = distances.internal_scatter_reduce(0, &flat.flatten(0, -1), &d, "amin", true);
        start += n;
    }
    distances
}

/// Side of the column point (x, y) of each pair against edge u→v of its triangle, from
/// the edge's endpoints in index order (exactly negated for the reversed edge): > 0 when
/// the point is left of u→v seen from +z.
fn edge_side(xy: &Tensor, corners_xy: &Tensor, indices: &Tensor, u: i64, v: i64) -> Tensor {
    let (iu, iv) = (indices.select(1, u), indices.select(1, v));
    let forward = iu.lt_tensor(&iv).unsqueeze(-1);
    let (pu, pv) = (corners_xy.select(1, u), corners_xy.select(1, v));
    let first = pu.where_self(&forward, &pv).unsqueeze(1);
    let second = pv.where_self(&forward, &pu).unsqueeze(1);
    let edge = &second - &first;
    let off = xy - &first;
    let side = edge.select(-1, 0) * off.select(-1, 1) - edge.select(-1, 1) * off.select(-1, 0);
    let sign = forward.squeeze_dim(-1).to_kind(Kind::Float) * 2.0 - 1.0;
    side * sign.unsqueeze(1)
}

/// Winding numbers (N,) of the grid's nodes (each at its shifted column, see the module
/// notes): for every node, the sum over the triangles its column crosses above it of the
/// sign of the triangle's normal's z.
pub fn column_winding_numbers(vertices: &Tensor, faces: &Tensor, frame: &GridFrame) -> Tensor {
    let device = vertices.device();
    let corners = vertices
        .index_select(0, &faces.flatten(0, -1))
        .view([-1, 3, 3]);
    let (low, extent) = triangle_node_boxes(&corners, frame, 0.0, true);
    let size = largest_extent(&extent);
    let low = low.narrow(1, 0, 2);
    let extent = extent.narrow(1, 0, 2);
    let offsets = box_offsets([size[0], size[1], 1], device).narrow(1, 0, 2);
    let per_triangle = offsets.size()[0];
    let [nx, ny, nz] = frame.dims;
    let spacing = f64::from(frame.spacing);
    let origin = Tensor::from_slice(&[
        frame.lo[0] + (COLUMN_OFFSET[0] * spacing) as f32,
        frame.lo[1] + (COLUMN_OFFSET[1] * spacing) as f32,
    ])
    .to_device(device);
    let mut crossings = Tensor::zeros([frame.nodes()], (Kind::Float, device));
    let triangles = corners.size()[0];
    let chunk = (PAIRS_PER_CHUNK / per_triangle).max(1);
    let mut start = 0;
    while start < triangles {
        let n = chunk.min(triangles - start);
        let tri = corners.narrow(0, start, n);
        let tri_faces = faces.narrow(0, start, n);
        let column = low.narrow(0, start, n).unsqueeze(1) + offsets.unsqueeze(0);
        let valid = offsets
            .unsqueeze(0)
            .lt_tensor(&extent.narrow(0, start, n).unsqueeze(1))
            .all_dim(-1, false);
        let xy = column.to_kind(Kind::Float) * spacing + &origin;
        let corners_xy = tri.narrow(2, 0, 2);
        // Opposite corner 0, 1, 2: edges 1→2, 2→0, 0→1.
        let e0 = edge_side(&xy, &corners_xy, &tri_faces, 1, 2);
        let e1 = edge_side(&xy, &corners_xy, &tri_faces, 2, 0);
        let e2 = edge_side(&xy, &corners_xy, &tri_faces, 0, 1);
        let positive = e0.gt(0.0) * e1.gt(0.0) * e2.gt(0.0);
        let negative = e0.lt(0.0) * e1.lt(0.0) * e2.lt(0.0);
        let hit = (positive.logical_or(&negative)) * valid;
        let area = &e0 + &e1 + &e2;
        let z = tri.select(2, 2);
        let crossing = (&e0 * z.select(1, 0).unsqueeze(1)
            + &e1 * z.select(1, 1).unsqueeze(1)
            + &e2 * z.select(1, 2).unsqueeze(1))
            / area.where_scalarother(&hit, 1.0);
        // The crossing counts for the nodes below it: add at the highest such node, then
        // sum from the top of each column down.
        let below = ((crossing - f64::from(frame.lo[2])) / spacing).floor();
        let hit = hit * below.ge(0.0);
        let below = below.clamp(0.0, (nz - 1) as f64).to_kind(Kind::Int64);
        let sign = positive.to_kind(Kind::Float) - negative.to_kind(Kind::Float);
        let flat = column.select(-1, 0).clamp_max(nx - 1)
            + column.select(-1, 1).clamp_max(ny - 1) * nx
            + below * (nx * ny);
        let add = sign * hit.to_kind(Kind::Float);
        crossings = crossings.index_add(0, &flat.flatten(0, -1), &add.flatten(0, -1));
        start += n;
    }
    crossings
        .view([nz, ny, nx])
        .flip([0])
        .cumsum(0, Kind::Float)
        .flip([0])
        .flatten(0, -1)
}

/// Signed distances (N,) of the grid's nodes from the closed mesh (`vertices` (V, 3),
/// `faces` (F, 3) indices), negative inside, truncated at ±`band`; no gradient.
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
    Ok(tch::no_grad(|| {
        let vertices = vertices.to_kind(Kind::Float);
        let faces = faces.to_kind(Kind::Int64).to_device(vertices.device());
        let magnitude = unsigned_distances_in_band(&vertices, &faces, frame, band);
        let winding = column_winding_numbers(&vertices, &faces, frame);
        magnitude.where_self(&winding.lt(0.5), &(-&magnitude))
    }))
}

#[cfg(test)]
mod tests {
    use super::*;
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
        assert!(w.iter().any(|&x| x == 2.0));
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
        assert!(d.iter().any(|&v| v == band) && d.iter().any(|&v| v < -0.05));
    }
}
