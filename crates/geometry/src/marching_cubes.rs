//! Marching cubes on a dense scalar grid, or on the cells of a narrow band.
//!
//! # Conventions
//!
//! - **Grid**: values at points `origin + (i, j, k) * spacing`, stored with x fastest:
//!   `values[i + nx * (j + ny * k)]`. Cells are indexed the same way with
//!   `(nx - 1, ny - 1, nz - 1)`: cell `(i, j, k)` spans points `(i..=i+1, j..=j+1, k..=k+1)`.
//! - **Sign**: a point is inside when its value is below the iso-level (negative inside
//!   for a signed distance at iso 0); a value equal to the level counts as outside.
//! - **Orientation**: triangles are counter-clockwise seen from outside, so their normals
//!   (and the stored vertex normals, the normalised field gradient) point towards larger
//!   values: outward. A closed surface has positive [`TriMesh::signed_volume`].
//! - **Welding**: one vertex per crossed grid edge (keyed by the edge's lower grid point
//!   and axis), shared by every triangle of the neighbouring cells; vertices are ordered
//!   by that key, so dense and banded extraction of the same surface give identical
//!   meshes.
//! - **Watertight**: the 256-case table (Lorensen–Cline's cases, with every
//!   configuration listed rather than folded by complement symmetry, which is what
//!   cracks the original 15-case table) is generated at first use, not copied, from one
//!   rule applied to each cell face on its own: a face whose four corners alternate
//!   inside/outside separates its two inside corners. Neighbouring cells see the same face values, so
//!   they draw the same segments on it and the surface has no cracks: a surface that
//!   does not reach the grid boundary comes out closed ([`TriMesh::is_watertight`]).
//! - **No degenerate triangles**: the crossing on an edge is clamped to
//!   `[EDGE_CLAMP, 1 - EDGE_CLAMP]` of its length, so vertices never sit on a grid point
//!   and three vertices of one cell are never collinear; a triangle whose `f32` area
//!   still comes out zero (only for extreme origin/spacing ratios) is dropped, so the
//!   result always passes [`TriMesh::validate`].

use std::sync::OnceLock;

use rayon::prelude::*;

use crate::error::GeometryError;
use crate::mesh::TriMesh;
use crate::vec3::{self, Vec3};

/// Smallest fraction of an edge between a grid point and the vertex on that edge.
pub const EDGE_CLAMP: f32 = 1e-3;

/// A dense scalar field sampled on a regular grid (see the module documentation).
///
/// Invariant (checked by [`ScalarGrid::new`]): every dimension is at least 2,
/// `values.len()` is their product, `origin` is finite and `spacing` positive.
#[derive(Debug, Clone, Copy)]
pub struct ScalarGrid<'a> {
    values: &'a [f32],
    dims: [usize; 3],
    origin: Vec3,
    spacing: Vec3,
}

impl<'a> ScalarGrid<'a> {
    pub fn new(
        values: &'a [f32],
        dims: [usize; 3],
        origin: Vec3,
        spacing: Vec3,
    ) -> Result<Self, GeometryError> {
        if dims.iter().any(|&d| d < 2) {
            return Err(invalid(format!(
                "grid dimensions {dims:?} must be at least 2 on every axis"
            )));
        }
        let count = dims
            .iter()
            .try_fold(1usize, |acc, &d| acc.checked_mul(d))
            .ok_or_else(|| invalid(format!("grid dimensions {dims:?} overflow")))?;
        if values.len() != count {
            return Err(invalid(format!(
                "grid of {dims:?} needs {count} values, got {}",
                values.len()
            )));
        }
        if !origin.iter().all(|c| c.is_finite()) {
            return Err(invalid(format!("grid origin {origin:?} is not finite")));
        }
        if !spacing.iter().all(|&c| c > 0.0 && c.is_finite()) {
            return Err(invalid(format!(
                "grid spacing {spacing:?} must be positive"
            )));
        }
        Ok(ScalarGrid {
            values,
            dims,
            origin,
            spacing,
        })
    }

    /// A cubic grid of `resolution^3` points spanning `[lo, hi]^3` (both ends sampled).
    pub fn cube(
        values: &'a [f32],
        resolution: usize,
        lo: f32,
        hi: f32,
    ) -> Result<Self, GeometryError> {
        let step = (hi - lo) / (resolution.max(2) - 1) as f32;
        ScalarGrid::new(values, [resolution; 3], [lo; 3], [step; 3])
    }

    pub fn dims(&self) -> [usize; 3] {
        self.dims
    }

    pub fn values(&self) -> &'a [f32] {
        self.values
    }

    /// Number of cells, `(nx - 1) (ny - 1) (nz - 1)`: the length of a band mask.
    pub fn cell_count(&self) -> usize {
        (self.dims[0] - 1) * (self.dims[1] - 1) * (self.dims[2] - 1)
    }

    /// World position of grid point `(i, j, k)`.
    pub fn point(&self, i: usize, j: usize, k: usize) -> Vec3 {
        let index = [i, j, k];
        std::array::from_fn(|a| {
            (self.origin[a] as f64 + self.spacing[a] as f64 * index[a] as f64) as f32
        })
    }

    #[inline]
    fn point_index(&self, i: usize, j: usize, k: usize) -> usize {
        i + self.dims[0] * (j + self.dims[1] * k)
    }

    #[inline]
    fn value(&self, i: usize, j: usize, k: usize) -> f32 {
        self.values[self.point_index(i, j, k)]
    }

    /// Central-difference gradient at a grid point (one-sided at the boundary or next to
    /// a non-finite value outside a band; zero if neither neighbour is usable).
    fn gradient(&self, index: [usize; 3]) -> [f64; 3] {
        let here = self.value(index[0], index[1], index[2]) as f64;
        std::array::from_fn(|axis| {
            let neighbour = |delta: isize| -> Option<f64> {
                let moved = index[axis] as isize + delta;
                if moved < 0 || moved as usize >= self.dims[axis] {
                    return None;
                }
                let mut at = index;
                at[axis] = moved as usize;
                let v = self.value(at[0], at[1], at[2]);
                v.is_finite().then_some(v as f64)
            };
            let h = self.spacing[axis] as f64;
            match (neighbour(-1), neighbour(1)) {
                (Some(lo), Some(hi)) => (hi - lo) / (2.0 * h),
                (None, Some(hi)) => (hi - here) / h,
                (Some(lo), None) => (here - lo) / h,
                (None, None) => 0.0,
            }
        })
    }
}

/// Samples `field` at every grid point of `dims` (x fastest), in parallel.
pub fn sample_field<F>(dims: [usize; 3], origin: Vec3, spacing: Vec3, field: F) -> Vec<f32>
where
    F: Fn(Vec3) -> f32 + Sync,
{
    let layer = dims[0] * dims[1];
    let mut values = vec![0.0f32; layer * dims[2]];
    values
        .par_chunks_mut(layer.max(1))
        .enumerate()
        .for_each(|(k, slab)| {
            for j in 0..dims[1] {
                for i in 0..dims[0] {
                    let p = [
                        origin[0] + spacing[0] * i as f32,
                        origin[1] + spacing[1] * j as f32,
                        origin[2] + spacing[2] * k as f32,
                    ];
                    slab[i + dims[0] * j] = field(p);
                }
            }
        });
    values
}

/// Extracts the iso-surface `value = iso` from the whole grid. Every value must be
/// finite. Returns [`GeometryError::NoTriangles`] when no cell crosses the level.
pub fn marching_cubes(grid: &ScalarGrid, iso: f32) -> Result<TriMesh, GeometryError> {
    check_iso(iso)?;
    if let Some(index) = grid.values.par_iter().position_first(|v| !v.is_finite()) {
        let [nx, ny] = [grid.dims[0], grid.dims[1]];
        return Err(invalid(format!(
            "grid value at point ({}, {}, {}) is not finite ({})",
            index % nx,
            (index / nx) % ny,
            index / (nx * ny),
            grid.values[index]
        )));
    }
    extract(grid, iso, None)
}

/// Extracts the iso-surface from the cells flagged in `cells` only (length
/// [`ScalarGrid::cell_count`], same layout as the grid). Only the corners of flagged
/// cells are read for the surface (they must be finite); values elsewhere may be
/// anything, NaN included, and are used for normals only where finite. Where the band
/// holds every cell the surface crosses, the mesh equals [`marching_cubes`]'s.
pub fn marching_cubes_band(
    grid: &ScalarGrid,
    iso: f32,
    cells: &[bool],
) -> Result<TriMesh, GeometryError> {
    check_iso(iso)?;
    if cells.len() != grid.cell_count() {
        return Err(invalid(format!(
            "band mask has {} cells, the grid has {}",
            cells.len(),
            grid.cell_count()
        )));
    }
    extract(grid, iso, Some(cells))
}

/// Flags the cells with a corner whose value is within `half_width` of `iso` (finite
/// corners only): a narrow band for [`marching_cubes_band`] when the field is a distance
/// and `half_width` is at least one cell diagonal.
pub fn band_cells(grid: &ScalarGrid, iso: f32, half_width: f32) -> Vec<bool> {
    let [nx, ny, _] = grid.dims;
    let layer = (nx - 1) * (ny - 1);
    let mut cells = vec![false; grid.cell_count()];
    cells
        .par_chunks_mut(layer)
        .enumerate()
        .for_each(|(k, slab)| {
            for j in 0..ny - 1 {
                for i in 0..nx - 1 {
                    slab[i + (nx - 1) * j] = CORNER_OFFSETS.iter().any(|o| {
                        let v = grid.value(i + o[0], j + o[1], k + o[2]);
                        v.is_finite() && (v - iso).abs() <= half_width
                    });
                }
            }
        });
    cells
}

fn check_iso(iso: f32) -> Result<(), GeometryError> {
    if iso.is_finite() {
        Ok(())
    } else {
        Err(invalid(format!("iso-level {iso} is not finite")))
    }
}

fn invalid(message: String) -> GeometryError {
    GeometryError::Invalid(format!("marching cubes: {message}"))
}

/// Offset of cell corner `c`: bit 0 is x, bit 1 is y, bit 2 is z.
const CORNER_OFFSETS: [[usize; 3]; 8] = [
    [0, 0, 0],
    [1, 0, 0],
    [0, 1, 0],
    [1, 1, 0],
    [0, 0, 1],
    [1, 0, 1],
    [0, 1, 1],
    [1, 1, 1],
];

/// Cell edges as (lower corner, upper corner); edge `e` runs along axis `e / 4`.
const EDGE_CORNERS: [[usize; 2]; 12] = [
    [0, 1],
    [2, 3],
    [4, 5],
    [6, 7],
    [0, 2],
    [1, 3],
    [4, 6],
    [5, 7],
    [0, 4],
    [1, 5],
    [2, 6],
    [3, 7],
];

fn extract(grid: &ScalarGrid, iso: f32, band: Option<&[bool]>) -> Result<TriMesh, GeometryError> {
    let table = case_table();
    let nz = grid.dims[2];
    let layers: Vec<Vec<[u64; 3]>> = (0..nz - 1)
        .into_par_iter()
        .map(|k| cell_layer_triangles(grid, iso, band, table, k))
        .collect::<Result<_, _>>()?;
    let key_triangles: Vec<[u64; 3]> = layers.into_iter().flatten().collect();
    if key_triangles.is_empty() {
        return Err(GeometryError::NoTriangles);
    }
    let mut keys: Vec<u64> = key_triangles.iter().flatten().copied().collect();
    keys.par_sort_unstable();
    keys.dedup();
    if keys.len() > u32::MAX as usize {
        return Err(invalid(format!(
            "{} vertices do not fit 32-bit indices",
            keys.len()
        )));
    }
    let vertices: Vec<(Vec3, Vec3)> = keys
        .par_iter()
        .map(|&key| edge_vertex(grid, iso, key))
        .collect();
    let (positions, mut normals): (Vec<Vec3>, Vec<Vec3>) = vertices.into_iter().unzip();
    let triangles: Vec<[u32; 3]> = key_triangles
        .par_iter()
        .map(|t| t.map(|key| keys.partition_point(|&k| k < key) as u32))
        .filter(|t| {
            let [a, b, c] = t.map(|v| positions[v as usize]);
            0.5 * vec3::norm(vec3::cross(vec3::sub(b, a), vec3::sub(c, a))) > 0.0
        })
        .collect();
    if triangles.is_empty() {
        return Err(GeometryError::NoTriangles);
    }
    let mut mesh = TriMesh {
        positions,
        triangles,
        normals: None,
        colors: None,
    };
    // A flat field (zero gradient at both ends of an edge) has no normal of its own.
    if normals.iter().any(|n| vec3::norm_squared(*n) == 0.0) {
        let fallback = mesh.vertex_normals();
        for (n, f) in normals.iter_mut().zip(fallback) {
            if vec3::norm_squared(*n) == 0.0 {
                *n = f;
            }
        }
    }
    mesh.normals = Some(normals);
    Ok(mesh)
}

/// Triangles (as welded edge keys) of the cells in layer `k`.
fn cell_layer_triangles(
    grid: &ScalarGrid,
    iso: f32,
    band: Option<&[bool]>,
    table: &CaseTable,
    k: usize,
) -> Result<Vec<[u64; 3]>, GeometryError> {
    let [nx, ny, _] = grid.dims;
    let mut triangles = Vec::new();
    for j in 0..ny - 1 {
        // The four point rows around this row of cells, as slices so the inner loop
        // reads them without index arithmetic: rows[dy + 2 dz] holds points (.., j+dy, k+dz).
        let rows: [&[f32]; 4] = std::array::from_fn(|r| {
            let start = grid.point_index(0, j + (r & 1), k + (r >> 1));
            &grid.values[start..start + nx]
        });
        let band_row = band.map(|cells| {
            let start = (nx - 1) * (j + (ny - 1) * k);
            &cells[start..start + nx - 1]
        });
        for i in 0..nx - 1 {
            if let Some(row) = band_row {
                if !row[i] {
                    continue;
                }
                check_cell_finite(&rows, [i, j, k])?;
            }
            // Corner c = x + 2 y + 4 z, so row r = y + 2 z provides corners 2r and 2r+1.
            let mut case = 0usize;
            for (r, row) in rows.iter().enumerate() {
                case |= ((row[i] < iso) as usize) << (2 * r);
                case |= ((row[i + 1] < iso) as usize) << (2 * r + 1);
            }
            if case == 0 || case == 255 {
                continue;
            }
            for triangle in table.triangles(case) {
                triangles.push(triangle.map(|edge| edge_key(grid, [i, j, k], edge as usize)));
            }
        }
    }
    Ok(triangles)
}

/// Errors if a corner of band cell `cell` is not finite, naming the cell and point.
fn check_cell_finite(rows: &[&[f32]; 4], cell: [usize; 3]) -> Result<(), GeometryError> {
    let [i, j, k] = cell;
    for (r, row) in rows.iter().enumerate() {
        for dx in 0..2 {
            let v = row[i + dx];
            if !v.is_finite() {
                return Err(invalid(format!(
                    "band cell ({i}, {j}, {k}) has a non-finite corner value {v} at point ({}, {}, {})",
                    i + dx,
                    j + (r & 1),
                    k + (r >> 1)
                )));
            }
        }
    }
    Ok(())
}

/// Key of cell edge `edge` of cell `cell`: 3 * (index of its lower grid point) + axis.
#[inline]
fn edge_key(grid: &ScalarGrid, cell: [usize; 3], edge: usize) -> u64 {
    let o = CORNER_OFFSETS[EDGE_CORNERS[edge][0]];
    let point = grid.point_index(cell[0] + o[0], cell[1] + o[1], cell[2] + o[2]);
    point as u64 * 3 + (edge / 4) as u64
}

/// Position and unit normal of the vertex on the grid edge with `key`.
fn edge_vertex(grid: &ScalarGrid, iso: f32, key: u64) -> (Vec3, Vec3) {
    let axis = (key % 3) as usize;
    let point = (key / 3) as usize;
    let [nx, ny, _] = grid.dims;
    let lower = [point % nx, (point / nx) % ny, point / (nx * ny)];
    let mut upper = lower;
    upper[axis] += 1;
    let v0 = grid.value(lower[0], lower[1], lower[2]);
    let v1 = grid.value(upper[0], upper[1], upper[2]);
    // The signs differ across a crossed edge, so v1 != v0.
    let t = ((iso - v0) / (v1 - v0)).clamp(EDGE_CLAMP, 1.0 - EDGE_CLAMP) as f64;
    let position = std::array::from_fn(|a| {
        let along = lower[a] as f64 + if a == axis { t } else { 0.0 };
        (grid.origin[a] as f64 + grid.spacing[a] as f64 * along) as f32
    });
    let g0 = grid.gradient(lower);
    let g1 = grid.gradient(upper);
    let g: [f64; 3] = std::array::from_fn(|a| g0[a] + t * (g1[a] - g0[a]));
    let length = (g[0] * g[0] + g[1] * g[1] + g[2] * g[2]).sqrt();
    let normal = if length > 0.0 && length.is_finite() {
        g.map(|c| (c / length) as f32)
    } else {
        [0.0; 3]
    };
    (position, normal)
}

/// The 256-case triangle table: triangles as triples of cell edges.
#[derive(Debug)]
struct CaseTable {
    /// Triangles of case `c` are `triangles[offsets[c]..offsets[c + 1]]`.
    offsets: [usize; 257],
    triangles: Vec<[u8; 3]>,
}

impl CaseTable {
    fn triangles(&self, case: usize) -> &[[u8; 3]] {
        &self.triangles[self.offsets[case]..self.offsets[case + 1]]
    }
}

fn case_table() -> &'static CaseTable {
    static TABLE: OnceLock<CaseTable> = OnceLock::new();
    TABLE.get_or_init(build_case_table)
}

fn build_case_table() -> CaseTable {
    let mut offsets = [0usize; 257];
    let mut triangles = Vec::new();
    for (case, offset) in offsets.iter_mut().take(256).enumerate() {
        *offset = triangles.len();
        triangles.extend(case_triangles(case));
    }
    offsets[256] = triangles.len();
    CaseTable { offsets, triangles }
}

fn edge_between(a: usize, b: usize) -> usize {
    EDGE_CORNERS
        .iter()
        .position(|e| (e[0] == a && e[1] == b) || (e[0] == b && e[1] == a))
        .unwrap_or_else(|| unreachable!("corners {a} and {b} are not adjacent"))
}

fn corner_position(c: usize) -> [f32; 3] {
    CORNER_OFFSETS[c].map(|v| v as f32)
}

fn edge_midpoint(e: usize) -> [f32; 3] {
    let [a, b] = EDGE_CORNERS[e];
    vec3::scale(vec3::add(corner_position(a), corner_position(b)), 0.5)
}

/// The six faces as (axis, side, corners in cyclic order).
fn faces() -> Vec<(usize, usize, [usize; 4])> {
    let mut out = Vec::with_capacity(6);
    for axis in 0..3 {
        let u = (axis + 1) % 3;
        let v = (axis + 2) % 3;
        for side in 0..2 {
            let corner = |cu: usize, cv: usize| (side << axis) | (cu << u) | (cv << v);
            out.push((
                axis,
                side,
                [corner(0, 0), corner(1, 0), corner(1, 1), corner(0, 1)],
            ));
        }
    }
    out
}

/// Triangles of one cell case, built from the iso-lines on the cell's faces.
///
/// On each face, every crossed edge pair is joined by a segment that keeps the face's
/// inside corners on its right when seen from outside the cell; a face with alternating
/// corners joins each inside corner's two edges (separating the inside corners). Every
/// crossed edge then starts one segment and ends one, the segments form closed loops,
/// and each loop, counter-clockwise around the outward direction, becomes a fan.
fn case_triangles(case: usize) -> Vec<[u8; 3]> {
    let inside = |c: usize| case & (1 << c) != 0;
    let mut next = [usize::MAX; 12];
    for (axis, side, corners) in faces() {
        let mut outward = [0.0f32; 3];
        outward[axis] = if side == 1 { 1.0 } else { -1.0 };
        let face_edge = |k: usize| edge_between(corners[k % 4], corners[(k + 1) % 4]);
        let crossed: Vec<usize> = (0..4)
            .filter(|&k| inside(corners[k]) != inside(corners[(k + 1) % 4]))
            .collect();
        // (from edge, to edge, an inside corner on the segment's inside).
        let mut segments = Vec::new();
        match crossed.len() {
            0 => {}
            2 => {
                let reference = corners.iter().copied().find(|&c| inside(c));
                if let Some(reference) = reference {
                    segments.push((face_edge(crossed[0]), face_edge(crossed[1]), reference));
                }
            }
            _ => {
                for (k, &corner) in corners.iter().enumerate() {
                    if inside(corner) {
                        segments.push((face_edge(k + 3), face_edge(k), corner));
                    }
                }
            }
        }
        for (from, to, reference) in segments {
            let p = edge_midpoint(from);
            let d = vec3::sub(edge_midpoint(to), p);
            let r = vec3::sub(corner_position(reference), p);
            let (from, to) = if vec3::dot(vec3::cross(d, r), outward) < 0.0 {
                (from, to)
            } else {
                (to, from)
            };
            debug_assert_eq!(
                next[from],
                usize::MAX,
                "case {case}: edge {from} starts twice"
            );
            next[from] = to;
        }
    }
    let mut triangles = Vec::new();
    let mut visited = [false; 12];
    for start in 0..12 {
        if next[start] == usize::MAX || visited[start] {
            continue;
        }
        let mut ring = Vec::new();
        let mut edge = start;
        while !visited[edge] {
            debug_assert!(edge != usize::MAX, "case {case}: open iso-line loop");
            visited[edge] = true;
            ring.push(edge as u8);
            edge = next[edge];
        }
        let found = triangulate_ring(&ring, &mut triangles);
        debug_assert!(
            found,
            "case {case}: no crack-free triangulation of {ring:?}"
        );
    }
    triangles
}

/// True when cell edges `a` and `b` lie on a common cell face.
fn share_face(a: usize, b: usize) -> bool {
    faces().iter().any(|(_, _, corners)| {
        let on_face = |e: usize| EDGE_CORNERS[e].iter().all(|c| corners.contains(c));
        on_face(a) && on_face(b)
    })
}

/// Triangulates a loop of edge vertices (kept in its order, so the triangles keep its
/// orientation) without any diagonal between two edges of one cell face. Such a
/// diagonal could be drawn by the neighbour across that face too, and the edge would
/// then belong to four triangles. Returns false (and adds nothing) if impossible.
fn triangulate_ring(ring: &[u8], out: &mut Vec<[u8; 3]>) -> bool {
    let n = ring.len();
    if n < 3 {
        // A single ring side (or nothing): no triangle needed.
        return true;
    }
    if n == 3 {
        out.push([ring[0], ring[1], ring[2]]);
        return true;
    }
    // The side (ring[0], ring[n-1]) belongs to one triangle (ring[0], ring[k], ring[n-1]);
    // its other two sides are ring sides or allowed diagonals.
    for k in 1..n - 1 {
        let diagonal_ok =
            |i: usize, j: usize| j - i == 1 || !share_face(ring[i] as usize, ring[j] as usize);
        if !(diagonal_ok(0, k) && diagonal_ok(k, n - 1)) {
            continue;
        }
        let before = out.len();
        if triangulate_ring(&ring[..=k], out) && triangulate_ring(&ring[k..], out) {
            out.push([ring[0], ring[k], ring[n - 1]]);
            return true;
        }
        out.truncate(before);
    }
    false
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_loops_close_and_single_corner_is_one_triangle() {
        let table = case_table();
        for case in 1..255 {
            // Every crossed edge appears in the case's triangles.
            let crossed: Vec<usize> = (0..12)
                .filter(|&e| {
                    let [a, b] = EDGE_CORNERS[e];
                    (case >> a & 1) != (case >> b & 1)
                })
                .collect();
            let used: std::collections::BTreeSet<usize> = table
                .triangles(case)
                .iter()
                .flatten()
                .map(|&e| e as usize)
                .collect();
            assert_eq!(used, crossed.iter().copied().collect(), "case {case}");
        }
        for corner in 0..8 {
            assert_eq!(table.triangles(1 << corner).len(), 1);
            assert_eq!(table.triangles(255 ^ (1 << corner)).len(), 1);
        }
        // The triangle cutting corner 0 faces away from it (towards +x+y+z).
        let [a, b, c] = table.triangles(1)[0].map(|e| edge_midpoint(e as usize));
        let n = vec3::cross(vec3::sub(b, a), vec3::sub(c, a));
        assert!(n.iter().all(|&v| v > 0.0));
    }

    #[test]
    fn random_fields_give_closed_outward_meshes() {
        // Deterministic pseudo-random fields, outside on the grid boundary so every
        // surface is closed; together they run nearly every case and face decision
        // against its neighbours.
        let n = 10;
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        let mut seen = [false; 256];
        for _ in 0..12 {
            let mut values = vec![1.0f32; n * n * n];
            for k in 1..n - 1 {
                for j in 1..n - 1 {
                    for i in 1..n - 1 {
                        state ^= state << 13;
                        state ^= state >> 7;
                        state ^= state << 17;
                        values[i + n * (j + n * k)] = (state % 1000) as f32 / 500.0 - 1.0;
                    }
                }
            }
            let grid = ScalarGrid::cube(&values, n, 0.0, 1.0).unwrap();
            for k in 0..n - 1 {
                for j in 0..n - 1 {
                    for i in 0..n - 1 {
                        let case = (0..8).fold(0, |acc, c| {
                            let o = CORNER_OFFSETS[c];
                            acc | (((grid.value(i + o[0], j + o[1], k + o[2]) < 0.0) as usize) << c)
                        });
                        seen[case] = true;
                    }
                }
            }
            let mesh = marching_cubes(&grid, 0.0).unwrap();
            mesh.validate().unwrap();
            assert!(mesh.is_watertight());
            assert!(mesh.signed_volume() > 0.0);
        }
        assert!(seen.iter().filter(|&&s| s).count() > 240);
    }
}
