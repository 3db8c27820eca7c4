//! The body geometry a sample needs (its nearest posed-body vertices, for the skinning
//! weights, and the body SDF d_o) in libtorch tensor operations, so it runs wherever the
//! networks' tensors are: the `device` geometry backend. The `engine` backend
//! (`canonical_mapping.rs`, `body_sdf.rs`: the k-d tree and BVH on the CPU) stays the
//! exact reference; docs/architecture.md ("Geometry backends") gives the measured
//! agreement.
//!
//! - Nearest vertices: brute-force squared distances against the posed vertices, in
//!   chunks of samples so that one chunk's (rows, V, 3) differences hold at most
//!   [`DISTANCE_CHUNK_ELEMENTS`] floats, then the k smallest. Same k and the same radius
//!   rule as the k-d tree (a vertex counts when d² ≤ r²), so the look-up is exact.
//! - d_o: a regular grid over the posed body's box, its nodes' signed distances computed
//!   once per body in tensor operations (`grid_distances.rs`; the engine's BVH gives the
//!   reference, [`SdfGrid::build`]), truncated at ±`band` as the mesh extraction does, sampled
//!   trilinearly with gathers. Trilinear sampling has a gradient in x everywhere, and,
//!   written with gathers rather than `grid_sample`, a second one (the eikonal loss
//!   differentiates ∇ₓd again; `triplane.rs` says why). Outside the grid the distance to
//!   the grid's box is added to the border value (positive there).

use super::body_context::PosedBodies;
use super::body_sdf::ClosestSurface;
use super::canonical_mapping::NearestVertices;
use super::grid_distances::{grid_signed_distances, GridFrame};
use anyhow::{bail, Context, Result};
use avatargen_geometry::bvh::{Bvh, SignedDistanceOptions};
use avatargen_geometry::vec3::Vec3;
use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor};

/// Where the per-sample body geometry is computed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GeometryBackend {
    /// The Rust engine on the CPU: k-d tree k-NN and BVH closest point with sign, exact.
    Engine,
    /// libtorch tensor operations on the networks' device: brute-force k-NN (exact) and
    /// a trilinearly sampled signed-distance grid (approximate, see the module docs).
    Device,
}

impl GeometryBackend {
    /// `device` when the networks run on CUDA (the engine would cap the GPU), `engine`
    /// on the CPU (where it is the faster of the two).
    pub fn default_for(device: Device) -> Self {
        if device.is_cuda() {
            GeometryBackend::Device
        } else {
            GeometryBackend::Engine
        }
    }

    /// The chosen backend, or the default for `device` when none was chosen.
    pub fn resolve(choice: Option<GeometryBackend>, device: Device) -> Self {
        choice.unwrap_or_else(|| Self::default_for(device))
    }

    pub fn name(self) -> &'static str {
        match self {
            GeometryBackend::Engine => "engine",
            GeometryBackend::Device => "device",
        }
    }
}

impl std::str::FromStr for GeometryBackend {
    type Err = anyhow::Error;
    fn from_str(s: &str) -> Result<Self> {
        match s {
            "engine" => Ok(GeometryBackend::Engine),
            "device" => Ok(GeometryBackend::Device),
            other => bail!("unknown geometry backend {other:?} (expected engine or device)"),
        }
    }
}

impl std::fmt::Display for GeometryBackend {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Per-sample skinning weights and rest offsets from a nearest-vertex look-up: what the
/// canonical mapping needs, whichever backend found the vertices.
pub trait Skinning {
    /// Skinning weights (M, 24) and rest offsets (M, 3) from per-vertex ones (V, 24),
    /// (V, 3).
    fn skinning(&self, vertex_weights: &Tensor, vertex_offsets: &Tensor) -> (Tensor, Tensor);
}

/// The body SDF d_o at sample tensors, differentiable in the samples.
pub trait BodySdfSource {
    /// d_o (M,) at `points` (M, 3), the samples this source was made for.
    fn body_sdf(&self, points: &Tensor) -> Tensor;
}

impl Skinning for NearestVertices {
    fn skinning(&self, vertex_weights: &Tensor, vertex_offsets: &Tensor) -> (Tensor, Tensor) {
        NearestVertices::skinning(self, vertex_weights, vertex_offsets)
    }
}

impl BodySdfSource for ClosestSurface {
    fn body_sdf(&self, points: &Tensor) -> Tensor {
        ClosestSurface::body_sdf(self, points)
    }
}

/// Floats one chunk of the brute-force k-NN may hold in its (rows, V, 3) differences:
/// 2²⁴ (64 MiB), so a chunk takes max(1, 2²⁴ / (3 V)) samples (811 for SMPL's 6890
/// vertices) and memory stays bounded whatever the number of samples.
pub const DISTANCE_CHUNK_ELEMENTS: i64 = 1 << 24;

/// Samples per chunk of the brute-force k-NN against `vertices` vertices.
pub fn distance_chunk_rows(vertices: i64) -> i64 {
    (DISTANCE_CHUNK_ELEMENTS / (3 * vertices.max(1))).max(1)
}

/// The k nearest vertices of each sample as tensors: indices (M, k) (Int64, −1 beyond
/// the radius) and squared distances (M, k) (+∞ beyond it), nearest first.
#[derive(Debug)]
pub struct TensorNearest {
    pub k: usize,
    pub index: Tensor,
    pub distances_squared: Tensor,
}

/// The k nearest of `vertices` (V, 3) to each of `points` (M, 3), by brute force in
/// chunks ([`distance_chunk_rows`]); with `radius`, vertices with d² > r² do not count.
pub fn nearest_vertices(
    vertices: &Tensor,
    points: &Tensor,
    k: usize,
    radius: Option<f32>,
) -> Result<TensorNearest> {
    let count = vertices.size()[0];
    if k == 0 || k as i64 > count {
        bail!("k-NN with k = {k} among {count} vertices");
    }
    if let Some(r) = radius {
        if r.is_nan() || r < 0.0 {
            bail!("k-NN radius must be a non-negative number, got {r}");
        }
    }
    let device = points.device();
    let vertices = vertices.to_device(device).to_kind(Kind::Float).detach();
    let points = points.detach().to_kind(Kind::Float);
    let total = points.size()[0];
    let rows = distance_chunk_rows(count);
    let mut indices = Vec::new();
    let mut distances = Vec::new();
    let mut start = 0;
    while start < total {
        let n = rows.min(total - start);
        let chunk = points.narrow(0, start, n);
        let d2 = (chunk.unsqueeze(1) - vertices.unsqueeze(0))
            .square()
            .sum_dim_intlist(-1, false, Kind::Float);
        let (values, index) = d2.topk(k as i64, 1, false, true);
        indices.push(index);
        distances.push(values);
        start += n;
    }
    let (mut index, mut distances_squared) = if indices.is_empty() {
        (
            Tensor::zeros([0, k as i64], (Kind::Int64, device)),
            Tensor::zeros([0, k as i64], (Kind::Float, device)),
        )
    } else {
        (Tensor::cat(&indices, 0), Tensor::cat(&distances, 0))
    };
    if let Some(r) = radius {
        let far = distances_squared.gt(f64::from(r) * f64::from(r));
        index = index.masked_fill(&far, -1);
        distances_squared = distances_squared.masked_fill(&far, f64::INFINITY);
    }
    Ok(TensorNearest {
        k,
        index,
        distances_squared,
    })
}

impl TensorNearest {
    pub fn len(&self) -> usize {
        self.index.size()[0] as usize
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// (M,) Bool: whether each sample has a vertex within the radius.
    pub fn is_near(&self) -> Tensor {
        self.index.select(1, 0).ge(0)
    }

    /// The look-up of the samples `keep` (M′,) Int64 indices into this one.
    pub fn select(&self, keep: &Tensor) -> TensorNearest {
        TensorNearest {
            k: self.k,
            index: self.index.index_select(0, keep),
            distances_squared: self.distances_squared.index_select(0, keep),
        }
    }

    /// The indices as the engine gives them (u32, [`avatargen_geometry::kdtree::FAR_INDEX`]
    /// beyond the radius), flat (M * k): for comparisons.
    pub fn engine_indices(&self) -> Result<Vec<u32>> {
        let flat = Vec::<i64>::try_from(&self.index.reshape([-1]).to_device(Device::Cpu))
            .context("nearest-vertex indices")?;
        Ok(flat
            .into_iter()
            .map(|i| u32::try_from(i).unwrap_or(avatargen_geometry::kdtree::FAR_INDEX))
            .collect())
    }
}

impl Skinning for TensorNearest {
    /// As [`NearestVertices::skinning`]: k = 1 takes the nearest vertex's values, k > 1
    /// blends by inverse distance (1 / (d + 1e-6 m)); neighbours beyond the radius take
    /// weight zero (and the nearest's index, so the gather stays in range).
    fn skinning(&self, vertex_weights: &Tensor, vertex_offsets: &Tensor) -> (Tensor, Tensor) {
        let device = vertex_weights.device();
        let m = self.len() as i64;
        let k = self.k as i64;
        let index = self.index.to_device(device);
        let far = index.lt(0);
        let nearest = index.narrow(1, 0, 1).clamp_min(0).expand([m, k], false);
        let index = index.where_self(&far.logical_not(), &nearest);
        let d2 = self.distances_squared.to_device(device);
        let inverse = (d2.sqrt() + 1e-6).reciprocal().masked_fill(&far, 0.0);
        let blend = (&inverse / inverse.sum_dim_intlist(1, true, Kind::Float)).unsqueeze(-1);
        let flat = index.reshape([-1]);
        let weights = (vertex_weights.index_select(0, &flat).view([m, k, -1]) * &blend)
            .sum_dim_intlist(1, false, Kind::Float);
        let offsets = (vertex_offsets.index_select(0, &flat).view([m, k, 3]) * &blend)
            .sum_dim_intlist(1, false, Kind::Float);
        (weights, offsets)
    }
}

/// Resolution and reach of a body's signed-distance grid.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GridSpec {
    /// Node spacing, metres.
    pub spacing: f32,
    /// Node values are exact within this distance of the surface and ±`band` beyond
    /// (the truncation makes the far nodes cheap). Keep it ≥ the cull margin plus a cell
    /// diagonal, so every sample the renderer keeps interpolates exact nodes only.
    pub band: f32,
}

/// Most nodes one grid may have (128 Mi floats, 512 MiB): a guard against a body label
/// with a huge scale, not a limit a human body comes near (about 2 M at 1 cm).
pub const MAX_GRID_NODES: i64 = 1 << 27;

impl GridSpec {
    /// The spec the renderer uses for a cull margin: 1 cm nodes, exact to the margin
    /// plus a cell diagonal.
    pub fn for_cull_margin(cull_margin: f32) -> GridSpec {
        let spacing = 0.01;
        GridSpec {
            spacing,
            band: cull_margin + spacing * 3f32.sqrt(),
        }
    }
}

/// A signed-distance grid over one posed body's box, on the device.
#[derive(Debug)]
pub struct SdfGrid {
    /// Node values, flat with x fastest then y then z, (Nz * Ny * Nx,).
    values: Tensor,
    /// The first and last node, (3,) each.
    lo: Tensor,
    hi: Tensor,
    /// Nodes along x, y, z.
    dims: [i64; 3],
    spacing: f32,
}

impl SdfGrid {
    /// The frame of the grid over `bounds` grown by `margin` and one node.
    pub fn frame(bounds: (Vec3, Vec3), margin: f32, spec: &GridSpec) -> Result<GridFrame> {
        if !(spec.spacing.is_finite() && spec.spacing > 0.0 && spec.band > 0.0) {
            bail!("signed-distance grid needs spacing and band > 0, got {spec:?}");
        }
        let lo = bounds.0.map(|v| v - margin - spec.spacing);
        let span: Vec<f32> = (0..3)
            .map(|a| bounds.1[a] + margin + spec.spacing - lo[a])
            .collect();
        if span.iter().any(|s| !s.is_finite() || *s < 0.0) {
            bail!("signed-distance grid over bounds {bounds:?}: not a box");
        }
        let dims: Vec<i64> = span
            .iter()
            .map(|s| (s / spec.spacing).ceil() as i64 + 1)
            .collect();
        let dims = [dims[0].max(2), dims[1].max(2), dims[2].max(2)];
        let frame = GridFrame {
            lo,
            dims,
            spacing: spec.spacing,
        };
        if frame.nodes() > MAX_GRID_NODES {
            bail!("signed-distance grid of {dims:?} nodes over {bounds:?} is too large");
        }
        Ok(frame)
    }

    /// The grid over `bounds` grown by `margin` (and one node), with node values from
    /// the engine's `bvh` of the same body: the reference [`SdfGrid::from_mesh`] is
    /// measured against.
    pub fn build(
        bvh: &Bvh,
        bounds: (Vec3, Vec3),
        margin: f32,
        spec: &GridSpec,
        device: Device,
    ) -> Result<SdfGrid> {
        let frame = SdfGrid::frame(bounds, margin, spec)?;
        let nodes = grid_nodes(frame.lo, frame.dims, spec.spacing);
        let options = SignedDistanceOptions {
            max_distance: Some(spec.band),
            ..SignedDistanceOptions::default()
        };
        let values = bvh
            .signed_distances(&nodes, &options)
            .context("signed distances at the grid's nodes")?;
        Ok(SdfGrid::with_values(
            Tensor::from_slice(&values).to_device(device),
            &frame,
        ))
    }

    /// The same grid with node values computed in tensor operations where `vertices`
    /// (V, 3) are, from the closed mesh they make with `faces` (F, 3)
    /// ([`grid_signed_distances`]): no engine, no copy to the CPU and back.
    pub fn from_mesh(
        vertices: &Tensor,
        faces: &Tensor,
        bounds: (Vec3, Vec3),
        margin: f32,
        spec: &GridSpec,
    ) -> Result<SdfGrid> {
        let frame = SdfGrid::frame(bounds, margin, spec)?;
        let values = grid_signed_distances(vertices, faces, &frame, spec.band)?;
        Ok(SdfGrid::with_values(values, &frame))
    }

    fn with_values(values: Tensor, frame: &GridFrame) -> SdfGrid {
        let device = values.device();
        let hi: Vec3 =
            std::array::from_fn(|a| frame.lo[a] + (frame.dims[a] - 1) as f32 * frame.spacing);
        SdfGrid {
            values,
            lo: Tensor::from_slice(&frame.lo).to_device(device),
            hi: Tensor::from_slice(&hi).to_device(device),
            dims: frame.dims,
            spacing: frame.spacing,
        }
    }

    /// The node values (N,), x fastest, then y, then z.
    pub fn values(&self) -> &Tensor {
        &self.values
    }

    /// Nodes along x, y, z.
    pub fn dims(&self) -> [i64; 3] {
        self.dims
    }

    /// A handle on the same grid (the tensors are shared, not copied).
    pub fn shallow_clone(&self) -> SdfGrid {
        SdfGrid {
            values: self.values.shallow_clone(),
            lo: self.lo.shallow_clone(),
            hi: self.hi.shallow_clone(),
            dims: self.dims,
            spacing: self.spacing,
        }
    }

    /// d_o (M,) at `points` (M, 3): trilinear in the cell holding the point (clamped into
    /// the grid), plus the distance from the point to the grid's box.
    pub fn sample(&self, points: &Tensor) -> Tensor {
        let device = points.device();
        let points = points.to_kind(Kind::Float);
        let lo = self.lo.to_device(device);
        let hi = self.hi.to_device(device);
        let values = self.values.to_device(device);
        let inside = points.clamp_tensor(Some(&lo), Some(&hi));
        // (+1e-12, −1e-6): zero with a zero gradient for points inside the box.
        let outside = ((&points - &inside)
            .square()
            .sum_dim_intlist(-1, false, Kind::Float)
            + 1e-12)
            .sqrt()
            - 1e-6;
        let cell = (&inside - &lo) / f64::from(self.spacing);
        let upper: Vec<f32> = self.dims.iter().map(|n| (n - 2) as f32).collect();
        let upper = Tensor::from_slice(&upper).to_device(device);
        let corner = cell
            .detach()
            .floor()
            .clamp_tensor(Some(&upper.zeros_like()), Some(&upper));
        // Fractions keep their gradient through the point; the corners are constants.
        let fraction = &cell - &corner;
        let corner = corner.to_kind(Kind::Int64);
        let [nx, ny, _] = self.dims;
        let mut total: Option<Tensor> = None;
        for offset in 0..8i64 {
            let step = [offset & 1, (offset >> 1) & 1, (offset >> 2) & 1];
            let mut weight: Option<Tensor> = None;
            let mut flat = Tensor::zeros_like(&corner.select(1, 0));
            for (axis, &s) in step.iter().enumerate() {
                let f = fraction.select(1, axis as i64);
                let w = if s == 1 { f } else { 1.0 - f };
                weight = Some(match weight {
                    None => w,
                    Some(v) => v * w,
                });
                let stride = [1, nx, nx * ny][axis];
                flat += (corner.select(1, axis as i64) + s) * stride;
            }
            let term = values.index_select(0, &flat) * weight.expect("three axes");
            total = Some(match total {
                None => term,
                Some(t) => t + term,
            });
        }
        total.expect("eight corners") + outside
    }
}

/// The grid's node positions, x fastest then y then z.
fn grid_nodes(lo: Vec3, dims: [i64; 3], spacing: f32) -> Vec<Vec3> {
    let mut nodes = Vec::with_capacity((dims[0] * dims[1] * dims[2]) as usize);
    for z in 0..dims[2] {
        for y in 0..dims[1] {
            for x in 0..dims[0] {
                nodes.push([
                    lo[0] + x as f32 * spacing,
                    lo[1] + y as f32 * spacing,
                    lo[2] + z as f32 * spacing,
                ]);
            }
        }
    }
    nodes
}

impl BodySdfSource for SdfGrid {
    fn body_sdf(&self, points: &Tensor) -> Tensor {
        self.sample(points)
    }
}

/// One posed body's geometry for the device backend: its vertices on the device and its
/// signed-distance grid.
#[derive(Debug)]
pub struct DeviceBody {
    /// Posed vertices (V, 3).
    pub vertices: Tensor,
    pub grid: SdfGrid,
}

impl DeviceBody {
    /// Body `b` of `bodies`, its grid covering the body's box grown by `margin` (the ray
    /// box margin: every sample lies inside).
    pub fn new(
        bodies: &PosedBodies,
        b: usize,
        margin: f32,
        spec: &GridSpec,
        device: Device,
    ) -> Result<DeviceBody> {
        if b >= bodies.batch_size() {
            bail!("body {b} of a batch of {}", bodies.batch_size());
        }
        let vertices = bodies
            .output
            .vertices
            .get(b as i64)
            .detach()
            .to_device(device);
        // On the CPU the engine's BVH computes the nodes about 3x faster than the tensor
        // operations (docs/architecture.md); on a GPU they run where the tensors are.
        let grid = if device.is_cuda() {
            SdfGrid::from_mesh(&vertices, &bodies.faces, bodies.bounds[b], margin, spec)?
        } else {
            SdfGrid::build(&bodies.bvhs[b], bodies.bounds[b], margin, spec, device)?
        };
        Ok(DeviceBody { vertices, grid })
    }
}
