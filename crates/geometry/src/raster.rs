//! Triangle rasteriser: depth, triangle ids, perspective-correct barycentrics,
//! interpolated vertex attributes and antialiased coverage, on the CPU with rayon.
//!
//! # Conventions
//!
//! - **Pixels** as in [`crate::camera`]: pixel `(i, j)` covers `[i, i+1) x [j, j+1)`, its
//!   centre is `(i + 0.5, j + 0.5)`. Buffers are row-major, `H` rows of `W`, index
//!   `j * W + i`; attribute buffers are interleaved, `(j * W + i) * channels + c`.
//! - **Samples**: with supersampling `s`, pixel `(i, j)` has `s x s` samples at
//!   `(i + (a + 0.5) / s, j + (b + 0.5) / s)`, `a, b in 0..s`; `s = 1` samples the pixel
//!   centre only.
//! - **Depth** is camera-space z in metres (`f32::INFINITY` where nothing is drawn). At
//!   each sample the nearest surface wins (ties: the triangle that comes first in the
//!   mesh). Per pixel, `depth`, `triangle` and `barycentric` are those of the covered
//!   sample with the smallest depth (ties: the first sample in row-major order), so
//!   silhouette pixels never get a depth mixed from two surfaces. `coverage` is the
//!   fraction of covered samples, and attributes are the average over covered samples
//!   (zero where nothing is covered).
//! - **Barycentrics** are perspective-correct and refer to the original mesh triangle's
//!   vertices in its stored order, even when the triangle was clipped.
//! - **Fill rule**: top-left, on vertex positions snapped to a fixed-point grid of
//!   `1 / (256 s)` pixel with exact integer edge functions. A sample exactly on an edge
//!   belongs to the triangle for which that edge is a left edge (interior to its right,
//!   larger x) or a top edge (horizontal, interior below, larger y, image y pointing
//!   down). Two triangles sharing an edge therefore cover every sample along it exactly
//!   once, and a closed fan around a vertex covers it exactly once.
//! - **Near plane**: triangles are clipped in camera space against `z = near`
//!   ([`RasterOptions::near`]) and against a guard band one image size beyond each
//!   border, so nothing behind the camera is drawn and nothing is dropped wholesale for
//!   crossing the near plane; the parts with `z < near` are discarded.
//! - **Culling**: none by default. A triangle is front-facing when its counter-clockwise
//!   vertex order (the mesh convention, normals outward) faces the camera.

use rayon::prelude::*;

use crate::camera::{Camera, PixelIntrinsics};
use crate::error::GeometryError;
use crate::mesh::TriMesh;
use crate::vec3::{self, Vec3};

/// Triangle id of pixels where nothing is drawn.
pub const EMPTY_TRIANGLE: u32 = u32::MAX;
/// Largest image side accepted; it bounds the fixed-point coordinates so that the integer
/// edge functions cannot overflow `i64`.
pub const MAX_IMAGE_SIDE: usize = 16384;
/// Largest supersampling factor (samples per pixel side), for the same reason.
pub const MAX_SUPERSAMPLING: usize = 16;

/// Fixed-point steps per half sample spacing: vertices snap to `1 / (2 * s * 128)` pixel.
const HALF_SAMPLE_STEPS: i64 = 128;
/// Image rows per parallel task: enough rows to amortise binning, enough tasks for
/// many cores on a 64-pixel image.
const BAND_ROWS: usize = 8;

/// Which triangles to skip by facing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum CullMode {
    /// Draw both sides.
    #[default]
    None,
    /// Skip triangles whose back faces the camera.
    Back,
    /// Skip triangles whose front faces the camera.
    Front,
}

/// Settings of one rasterisation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RasterOptions {
    /// Samples per pixel side, `1..=MAX_SUPERSAMPLING`.
    pub supersampling: usize,
    pub cull: CullMode,
    /// Near clipping distance (camera z, metres), positive.
    pub near: f32,
}

impl Default for RasterOptions {
    fn default() -> Self {
        RasterOptions {
            supersampling: 1,
            cull: CullMode::None,
            near: 1e-3,
        }
    }
}

/// Per-pixel result of a rasterisation (see the module documentation for the meaning of
/// every buffer). All buffers are row-major with `width * height` entries (times
/// `channels` for `attributes`).
#[derive(Debug, Clone, PartialEq)]
pub struct Raster {
    pub width: usize,
    pub height: usize,
    pub supersampling: usize,
    /// Camera-space z of the nearest covered sample, `f32::INFINITY` where empty.
    pub depth: Vec<f32>,
    /// Mesh triangle index at that sample, [`EMPTY_TRIANGLE`] where empty.
    pub triangle: Vec<u32>,
    /// Perspective-correct barycentrics of that sample in `triangle`, zero where empty.
    pub barycentric: Vec<[f32; 3]>,
    /// Fraction of the pixel's samples covered by any triangle, in [0, 1].
    pub coverage: Vec<f32>,
    pub channels: usize,
    /// Attributes averaged over covered samples, interleaved; zero where empty.
    pub attributes: Vec<f32>,
}

impl Raster {
    /// Buffer index of pixel (column `x`, row `y`).
    pub fn index(&self, x: usize, y: usize) -> usize {
        y * self.width + x
    }

    /// The attribute channels of pixel (column `x`, row `y`).
    pub fn attribute(&self, x: usize, y: usize) -> &[f32] {
        let start = self.index(x, y) * self.channels;
        &self.attributes[start..start + self.channels]
    }
}

/// Rasterises depth, triangle ids, barycentrics and coverage.
pub fn rasterize(
    mesh: &TriMesh,
    camera: &Camera,
    width: usize,
    height: usize,
    options: &RasterOptions,
) -> Result<Raster, GeometryError> {
    rasterize_with(mesh, camera, width, height, options, 0, |_, _, _| {})
}

/// Rasterises and interpolates per-vertex attributes: `attributes` holds `channels`
/// floats per mesh vertex, interleaved (`vertex * channels + c`).
pub fn rasterize_attributes(
    mesh: &TriMesh,
    camera: &Camera,
    width: usize,
    height: usize,
    attributes: &[f32],
    channels: usize,
    options: &RasterOptions,
) -> Result<Raster, GeometryError> {
    if attributes.len() != mesh.positions.len() * channels {
        return Err(GeometryError::Invalid(format!(
            "rasterize: {} attribute floats for {} vertices x {channels} channels",
            attributes.len(),
            mesh.positions.len()
        )));
    }
    rasterize_with(
        mesh,
        camera,
        width,
        height,
        options,
        channels,
        |triangle, bary, out| {
            let t = mesh.triangles[triangle as usize];
            for (c, value) in out.iter_mut().enumerate() {
                *value = (0..3)
                    .map(|k| bary[k] * attributes[t[k] as usize * channels + c])
                    .sum();
            }
        },
    )
}

/// Rasterises with a per-sample shader: `shader(triangle, barycentrics, out)` writes
/// `channels` values for a covered sample of mesh triangle `triangle`; the pixel's
/// attributes are the average over its covered samples.
pub fn rasterize_with<F>(
    mesh: &TriMesh,
    camera: &Camera,
    width: usize,
    height: usize,
    options: &RasterOptions,
    channels: usize,
    shader: F,
) -> Result<Raster, GeometryError>
where
    F: Fn(u32, [f32; 3], &mut [f32]) + Sync,
{
    check_inputs(mesh, camera, width, height, options)?;
    let frame = Frame::new(camera, width, height, options);
    let camera_points: Vec<[f64; 3]> = mesh
        .positions
        .par_iter()
        .map(|&p| camera.world_to_camera_f64(p))
        .collect();
    let screen: Vec<ScreenTriangle> = mesh
        .triangles
        .par_iter()
        .enumerate()
        .flat_map_iter(|(index, t)| {
            let corners = t.map(|v| camera_points[v as usize]);
            frame.setup_triangle(index as u32, corners, options.cull)
        })
        .collect();
    let bins = frame.bin(&screen);
    let bands: Vec<Band> = bins
        .par_iter()
        .enumerate()
        .map(|(band, triangles)| frame.draw_band(band, triangles, &screen, channels, &shader))
        .collect();
    let pixels = width * height;
    let mut raster = Raster {
        width,
        height,
        supersampling: options.supersampling,
        depth: Vec::with_capacity(pixels),
        triangle: Vec::with_capacity(pixels),
        barycentric: Vec::with_capacity(pixels),
        coverage: Vec::with_capacity(pixels),
        channels,
        attributes: Vec::with_capacity(pixels * channels),
    };
    for band in bands {
        raster.depth.extend(band.depth);
        raster.triangle.extend(band.triangle);
        raster.barycentric.extend(band.barycentric);
        raster.coverage.extend(band.coverage);
        raster.attributes.extend(band.attributes);
    }
    Ok(raster)
}

fn check_inputs(
    mesh: &TriMesh,
    camera: &Camera,
    width: usize,
    height: usize,
    options: &RasterOptions,
) -> Result<(), GeometryError> {
    if !(1..=MAX_IMAGE_SIDE).contains(&width) || !(1..=MAX_IMAGE_SIDE).contains(&height) {
        return Err(GeometryError::Invalid(format!(
            "rasterize: image size {width}x{height} outside 1..={MAX_IMAGE_SIDE}"
        )));
    }
    if !(1..=MAX_SUPERSAMPLING).contains(&options.supersampling) {
        return Err(GeometryError::Invalid(format!(
            "rasterize: supersampling {} outside 1..={MAX_SUPERSAMPLING}",
            options.supersampling
        )));
    }
    if !(options.near > 0.0 && options.near.is_finite()) {
        return Err(GeometryError::Invalid(format!(
            "rasterize: near plane {} must be positive",
            options.near
        )));
    }
    camera.validate()?;
    for (index, p) in mesh.positions.iter().enumerate() {
        if !p.iter().all(|c| c.is_finite()) {
            return Err(GeometryError::NonFiniteVertex { index, value: *p });
        }
    }
    let count = mesh.positions.len();
    for (triangle, t) in mesh.triangles.iter().enumerate() {
        if let Some(&vertex) = t.iter().find(|&&v| v as usize >= count) {
            return Err(GeometryError::IndexOutOfRange {
                triangle,
                vertex,
                count,
            });
        }
    }
    Ok(())
}

/// A triangle (or a piece of a clipped one) ready for scan conversion.
///
/// Invariant: the fixed-point vertices are ordered so that `double_area > 0` and every
/// edge function is positive inside; `first_sample..=last_sample` is the sample-space
/// bounding box clamped to the image and is not empty.
#[derive(Debug, Clone)]
struct ScreenTriangle {
    source: u32,
    edges: [Edge; 3],
    double_area: i64,
    inverse_depth: [f64; 3],
    /// Barycentrics of each vertex in the source triangle.
    source_barycentric: [[f64; 3]; 3],
    first_sample: [i64; 2],
    last_sample: [i64; 2],
}

/// Edge function `a * x + b * y + c` in fixed point; a sample is inside when its value
/// is at least `threshold` (0 on top and left edges, 1 elsewhere: the fill rule).
#[derive(Debug, Clone, Copy)]
struct Edge {
    a: i64,
    b: i64,
    c: i64,
    threshold: i64,
}

impl Edge {
    /// The edge from `from` to `to`, positive on its left in the y-down image plane
    /// for a counter-clockwise triangle in the edge-function sense.
    fn new(from: [i64; 2], to: [i64; 2]) -> Self {
        let a = from[1] - to[1];
        let b = to[0] - from[0];
        let c = -(a * from[0] + b * from[1]);
        // Left edge: value grows with x (interior at larger x). Top edge: horizontal with
        // the value growing with y (interior below). The opposite edge of a neighbour
        // has (-a, -b), so exactly one of the two owns samples on the edge.
        let owns_samples_on_edge = a > 0 || (a == 0 && b > 0);
        Edge {
            a,
            b,
            c,
            threshold: if owns_samples_on_edge { 0 } else { 1 },
        }
    }

    #[inline]
    fn value(&self, x: i64, y: i64) -> i64 {
        self.a * x + self.b * y + self.c
    }
}

#[derive(Debug, Clone, Copy)]
struct ClipVertex {
    point: [f64; 3],
    barycentric: [f64; 3],
}

/// Everything that depends only on the camera, image size and options.
struct Frame {
    intrinsics: PixelIntrinsics,
    width: usize,
    height: usize,
    samples: usize,
    /// Fixed-point units per pixel: `2 * samples * HALF_SAMPLE_STEPS`.
    units_per_pixel: f64,
    /// Clip planes `n . p + d >= 0` in camera space: near plane and guard band.
    planes: [[f64; 4]; 5],
}

impl Frame {
    fn new(camera: &Camera, width: usize, height: usize, options: &RasterOptions) -> Self {
        let k = camera.pixel_intrinsics(width, height);
        let guard = width.max(height) as f64;
        let (w, h) = (width as f64, height as f64);
        // x_px >= -guard  <=>  fx x + skew y + (cx + guard) z >= 0 for z > 0, etc.
        let planes = [
            [0.0, 0.0, 1.0, -(options.near as f64)],
            [k.fx, k.skew, k.cx + guard, 0.0],
            [-k.fx, -k.skew, w + guard - k.cx, 0.0],
            [0.0, k.fy, k.cy + guard, 0.0],
            [0.0, -k.fy, h + guard - k.cy, 0.0],
        ];
        Frame {
            intrinsics: k,
            width,
            height,
            samples: options.supersampling,
            units_per_pixel: (2 * options.supersampling as i64 * HALF_SAMPLE_STEPS) as f64,
            planes,
        }
    }

    /// Culls, clips and snaps one mesh triangle given its camera-space corners.
    fn setup_triangle(
        &self,
        source: u32,
        corners: [[f64; 3]; 3],
        cull: CullMode,
    ) -> Vec<ScreenTriangle> {
        if cull != CullMode::None {
            let normal = cross64(sub64(corners[1], corners[0]), sub64(corners[2], corners[0]));
            // The camera sits at the origin: the front faces it when the normal points
            // against the direction from the camera to the triangle.
            let facing = dot64(normal, corners[0]);
            let front = facing < 0.0;
            let back = facing > 0.0;
            let drop = match cull {
                CullMode::Back => !front,
                CullMode::Front => !back,
                CullMode::None => false,
            };
            if drop {
                return Vec::new();
            }
        }
        let identity = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        let mut polygon: Vec<ClipVertex> = (0..3)
            .map(|k| ClipVertex {
                point: corners[k],
                barycentric: identity[k],
            })
            .collect();
        let mut scratch = Vec::with_capacity(8);
        for plane in &self.planes {
            let distances = polygon.iter().map(|v| plane_distance(plane, v.point));
            if distances.clone().all(|d| d >= 0.0) {
                continue;
            }
            if distances.clone().all(|d| d < 0.0) {
                return Vec::new();
            }
            clip_polygon(&polygon, plane, &mut scratch);
            std::mem::swap(&mut polygon, &mut scratch);
            if polygon.len() < 3 {
                return Vec::new();
            }
        }
        let snapped: Vec<[i64; 2]> = polygon.iter().map(|v| self.snap(v.point)).collect();
        (1..polygon.len() - 1)
            .filter_map(|k| self.screen_triangle(source, [0, k, k + 1], &polygon, &snapped))
            .collect()
    }

    fn snap(&self, point: [f64; 3]) -> [i64; 2] {
        let (x, y) = self.intrinsics.project(point);
        [
            (x * self.units_per_pixel).round() as i64,
            (y * self.units_per_pixel).round() as i64,
        ]
    }

    fn screen_triangle(
        &self,
        source: u32,
        mut order: [usize; 3],
        polygon: &[ClipVertex],
        snapped: &[[i64; 2]],
    ) -> Option<ScreenTriangle> {
        let double_area = |o: [usize; 3]| {
            Edge::new(snapped[o[1]], snapped[o[2]]).value(snapped[o[0]][0], snapped[o[0]][1])
        };
        let mut area = double_area(order);
        if area == 0 {
            return None;
        }
        if area < 0 {
            order.swap(1, 2);
            area = -area;
        }
        let xy = order.map(|k| snapped[k]);
        let half = HALF_SAMPLE_STEPS;
        let mut first_sample = [0i64; 2];
        let mut last_sample = [0i64; 2];
        let limits = [
            (self.width * self.samples) as i64,
            (self.height * self.samples) as i64,
        ];
        for axis in 0..2 {
            let lo = xy.iter().map(|p| p[axis]).min().unwrap_or(0);
            let hi = xy.iter().map(|p| p[axis]).max().unwrap_or(0);
            // Sample s sits at (2 s + 1) * half in fixed point.
            first_sample[axis] = div_ceil(lo - half, 2 * half).max(0);
            last_sample[axis] = (hi - half).div_euclid(2 * half).min(limits[axis] - 1);
            if first_sample[axis] > last_sample[axis] {
                return None;
            }
        }
        Some(ScreenTriangle {
            source,
            edges: [
                Edge::new(xy[1], xy[2]),
                Edge::new(xy[2], xy[0]),
                Edge::new(xy[0], xy[1]),
            ],
            double_area: area,
            inverse_depth: order.map(|k| 1.0 / polygon[k].point[2]),
            source_barycentric: order.map(|k| polygon[k].barycentric),
            first_sample,
            last_sample,
        })
    }

    fn band_count(&self) -> usize {
        self.height.div_ceil(BAND_ROWS)
    }

    /// Lists, for every band of image rows, the screen triangles that touch it, in mesh
    /// order (which makes depth ties deterministic).
    fn bin(&self, screen: &[ScreenTriangle]) -> Vec<Vec<u32>> {
        let rows_per_band = (BAND_ROWS * self.samples) as i64;
        let mut bins = vec![Vec::new(); self.band_count()];
        for (index, t) in screen.iter().enumerate() {
            let first = (t.first_sample[1] / rows_per_band) as usize;
            let last = (t.last_sample[1] / rows_per_band) as usize;
            for bin in &mut bins[first..=last] {
                bin.push(index as u32);
            }
        }
        bins
    }

    fn draw_band<F>(
        &self,
        band: usize,
        triangles: &[u32],
        screen: &[ScreenTriangle],
        channels: usize,
        shader: &F,
    ) -> Band
    where
        F: Fn(u32, [f32; 3], &mut [f32]) + Sync,
    {
        let s = self.samples;
        let first_row = band * BAND_ROWS;
        let rows = BAND_ROWS.min(self.height - first_row);
        let sample_width = self.width * s;
        let first_sample_row = (first_row * s) as i64;
        let sample_rows = rows * s;
        let mut depth = vec![f32::INFINITY; sample_width * sample_rows];
        let mut winner = vec![u32::MAX; sample_width * sample_rows];
        let step = 2 * HALF_SAMPLE_STEPS;
        for &index in triangles {
            let t = &screen[index as usize];
            let y_first = t.first_sample[1].max(first_sample_row);
            let y_last = t.last_sample[1].min(first_sample_row + sample_rows as i64 - 1);
            for sy in y_first..=y_last {
                let y = (2 * sy + 1) * HALF_SAMPLE_STEPS;
                let x0 = (2 * t.first_sample[0] + 1) * HALF_SAMPLE_STEPS;
                let mut values = t.edges.map(|e| e.value(x0, y));
                let row = (sy - first_sample_row) as usize * sample_width;
                for sx in t.first_sample[0]..=t.last_sample[0] {
                    let inside = (0..3).all(|k| values[k] >= t.edges[k].threshold);
                    if inside {
                        let z = sample_depth(t, values);
                        let slot = row + sx as usize;
                        if z < depth[slot] {
                            depth[slot] = z;
                            winner[slot] = index;
                        }
                    }
                    for (value, edge) in values.iter_mut().zip(&t.edges) {
                        *value += edge.a * step;
                    }
                }
            }
        }
        self.resolve_band(rows, &depth, &winner, screen, channels, shader, band)
    }

    #[allow(clippy::too_many_arguments)]
    fn resolve_band<F>(
        &self,
        rows: usize,
        depth: &[f32],
        winner: &[u32],
        screen: &[ScreenTriangle],
        channels: usize,
        shader: &F,
        band: usize,
    ) -> Band
    where
        F: Fn(u32, [f32; 3], &mut [f32]) + Sync,
    {
        let s = self.samples;
        let sample_width = self.width * s;
        let first_sample_row = (band * BAND_ROWS * s) as i64;
        let pixels = rows * self.width;
        let mut out = Band {
            depth: vec![f32::INFINITY; pixels],
            triangle: vec![EMPTY_TRIANGLE; pixels],
            barycentric: vec![[0.0; 3]; pixels],
            coverage: vec![0.0; pixels],
            attributes: vec![0.0; pixels * channels],
        };
        let mut values = vec![0.0f32; channels];
        for row in 0..rows {
            for column in 0..self.width {
                let pixel = row * self.width + column;
                let mut covered = 0usize;
                let mut nearest = f32::INFINITY;
                let mut nearest_sample = None;
                for b in 0..s {
                    for a in 0..s {
                        let slot = (row * s + b) * sample_width + column * s + a;
                        let index = winner[slot];
                        if index == u32::MAX {
                            continue;
                        }
                        covered += 1;
                        let t = &screen[index as usize];
                        let sx = (column * s + a) as i64;
                        let sy = first_sample_row + (row * s + b) as i64;
                        let bary = source_barycentric(t, sx, sy);
                        if depth[slot] < nearest {
                            nearest = depth[slot];
                            nearest_sample = Some((t.source, bary));
                        }
                        if channels > 0 {
                            shader(t.source, bary, &mut values);
                            let target = &mut out.attributes[pixel * channels..][..channels];
                            for (sum, v) in target.iter_mut().zip(&values) {
                                *sum += v;
                            }
                        }
                    }
                }
                if let Some((source, bary)) = nearest_sample {
                    out.depth[pixel] = nearest;
                    out.triangle[pixel] = source;
                    out.barycentric[pixel] = bary;
                    out.coverage[pixel] = covered as f32 / (s * s) as f32;
                    let inverse = 1.0 / covered as f32;
                    for sum in &mut out.attributes[pixel * channels..][..channels] {
                        *sum *= inverse;
                    }
                }
            }
        }
        out
    }
}

/// One band of resolved pixel rows.
struct Band {
    depth: Vec<f32>,
    triangle: Vec<u32>,
    barycentric: Vec<[f32; 3]>,
    coverage: Vec<f32>,
    attributes: Vec<f32>,
}

/// Depth at a sample from its edge values: 1/z is affine in screen space.
#[inline]
fn sample_depth(t: &ScreenTriangle, values: [i64; 3]) -> f32 {
    let area = t.double_area as f64;
    let inverse: f64 = (0..3)
        .map(|k| values[k] as f64 / area * t.inverse_depth[k])
        .sum();
    (1.0 / inverse) as f32
}

/// Perspective-correct barycentrics in the source triangle at sample `(sx, sy)`.
fn source_barycentric(t: &ScreenTriangle, sx: i64, sy: i64) -> [f32; 3] {
    let x = (2 * sx + 1) * HALF_SAMPLE_STEPS;
    let y = (2 * sy + 1) * HALF_SAMPLE_STEPS;
    let area = t.double_area as f64;
    let weights: [f64; 3] =
        std::array::from_fn(|k| t.edges[k].value(x, y) as f64 / area * t.inverse_depth[k]);
    let total: f64 = weights.iter().sum();
    let mut bary = [0.0f64; 3];
    for (k, w) in weights.iter().enumerate() {
        for (b, v) in bary.iter_mut().zip(&t.source_barycentric[k]) {
            *b += w / total * v;
        }
    }
    bary.map(|b| b.clamp(0.0, 1.0) as f32)
}

fn plane_distance(plane: &[f64; 4], p: [f64; 3]) -> f64 {
    plane[0] * p[0] + plane[1] * p[1] + plane[2] * p[2] + plane[3]
}

/// One Sutherland–Hodgman step: keeps the part of the convex `polygon` with
/// non-negative distance to `plane`.
fn clip_polygon(polygon: &[ClipVertex], plane: &[f64; 4], out: &mut Vec<ClipVertex>) {
    out.clear();
    for (k, &current) in polygon.iter().enumerate() {
        let next = polygon[(k + 1) % polygon.len()];
        let d_current = plane_distance(plane, current.point);
        let d_next = plane_distance(plane, next.point);
        if d_current >= 0.0 {
            out.push(current);
        }
        if (d_current >= 0.0) != (d_next >= 0.0) {
            out.push(edge_crossing(current, d_current, next, d_next));
        }
    }
}

/// The point of an edge on a clip plane, computed from the endpoints in a fixed order
/// (lexicographic by camera-space position) so that the two triangles sharing the edge
/// get bit-identical points and the fill rule still sees one shared edge.
fn edge_crossing(a: ClipVertex, d_a: f64, b: ClipVertex, d_b: f64) -> ClipVertex {
    let a_first = a
        .point
        .partial_cmp(&b.point)
        .is_none_or(|o| o != std::cmp::Ordering::Greater);
    let (p, d_p, q, d_q) = if a_first {
        (a, d_a, b, d_b)
    } else {
        (b, d_b, a, d_a)
    };
    let t = d_p / (d_p - d_q);
    ClipVertex {
        point: std::array::from_fn(|k| p.point[k] + t * (q.point[k] - p.point[k])),
        barycentric: std::array::from_fn(|k| {
            p.barycentric[k] + t * (q.barycentric[k] - p.barycentric[k])
        }),
    }
}

fn div_ceil(a: i64, b: i64) -> i64 {
    -((-a).div_euclid(b))
}

fn sub64(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn cross64(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn dot64(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// Settings of [`shade_lambert`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LambertOptions {
    /// World-space direction from the surface towards the light (any length but zero).
    pub light_direction: Vec3,
    /// Light reaching every surface regardless of its orientation.
    pub ambient: f32,
    /// Strength of the directional light.
    pub diffuse: f32,
    /// Background colour, 8-bit sRGB (or linear when `srgb` is false).
    pub background: [u8; 3],
    /// Samples per pixel side for antialiasing.
    pub supersampling: usize,
    /// Encode the linear result as sRGB (the PNG convention); false writes linear values.
    pub srgb: bool,
}

impl Default for LambertOptions {
    fn default() -> Self {
        LambertOptions {
            light_direction: [0.3, 0.5, 1.0],
            ambient: 0.35,
            diffuse: 0.65,
            background: [255, 255, 255],
            supersampling: 2,
            srgb: true,
        }
    }
}

/// Renders `mesh` with per-vertex linear RGB `vertex_colors` under Lambert + ambient
/// lighting on a constant background: RGB8, row-major, `height` rows of `width * 3`.
///
/// Shading happens per sample with the interpolated vertex normal (the mesh's normals,
/// or area-weighted ones when it has none) turned towards the viewer, so both sides of
/// open surfaces are lit. Colour = albedo * (ambient + diffuse * max(0, n . l)), clamped
/// to [0, 1]; samples are averaged with the background in linear light, then encoded.
pub fn shade_lambert(
    mesh: &TriMesh,
    vertex_colors: &[Vec3],
    camera: &Camera,
    width: usize,
    height: usize,
    options: &LambertOptions,
) -> Result<Vec<u8>, GeometryError> {
    if vertex_colors.len() != mesh.positions.len() {
        return Err(GeometryError::Invalid(format!(
            "shade_lambert: {} colours for {} vertices",
            vertex_colors.len(),
            mesh.positions.len()
        )));
    }
    let light = options.light_direction;
    if !(light.iter().all(|c| c.is_finite()) && vec3::norm(light) > 0.0) {
        return Err(GeometryError::Invalid(format!(
            "shade_lambert: light direction {light:?} must be finite and non-zero"
        )));
    }
    let light = vec3::normalize(light);
    let computed;
    let normals: &[Vec3] = match &mesh.normals {
        Some(n) if n.len() == mesh.positions.len() => n,
        _ => {
            computed = mesh.vertex_normals();
            &computed
        }
    };
    let eye = camera.position();
    let raster_options = RasterOptions {
        supersampling: options.supersampling,
        ..RasterOptions::default()
    };
    let raster = rasterize_with(
        mesh,
        camera,
        width,
        height,
        &raster_options,
        3,
        |triangle, bary, out| {
            let t = mesh.triangles[triangle as usize];
            let mut normal = [0.0f32; 3];
            let mut point = [0.0f32; 3];
            let mut albedo = [0.0f32; 3];
            for k in 0..3 {
                let v = t[k] as usize;
                normal = vec3::add(normal, vec3::scale(normals[v], bary[k]));
                point = vec3::add(point, vec3::scale(mesh.positions[v], bary[k]));
                albedo = vec3::add(albedo, vec3::scale(vertex_colors[v], bary[k]));
            }
            let mut normal = vec3::normalize(normal);
            if vec3::dot(normal, vec3::sub(eye, point)) < 0.0 {
                normal = vec3::scale(normal, -1.0);
            }
            let light_amount =
                options.ambient + options.diffuse * vec3::dot(normal, light).max(0.0);
            for c in 0..3 {
                out[c] = (albedo[c] * light_amount).clamp(0.0, 1.0);
            }
        },
    )?;
    let background = options.background.map(|b| {
        if options.srgb {
            srgb_to_linear(b)
        } else {
            b as f32 / 255.0
        }
    });
    let mut image = Vec::with_capacity(width * height * 3);
    for pixel in 0..width * height {
        let coverage = raster.coverage[pixel];
        for (c, &back) in background.iter().enumerate() {
            let linear = coverage * raster.attributes[pixel * 3 + c] + (1.0 - coverage) * back;
            image.push(if options.srgb {
                linear_to_srgb(linear)
            } else {
                unit_to_byte(linear)
            });
        }
    }
    Ok(image)
}

/// Silhouette mask of `mesh`: 255 * coverage, rounded (0 or 255 with `supersampling`
/// 1, antialiased otherwise), row-major, `height` rows of `width`.
pub fn silhouette(
    mesh: &TriMesh,
    camera: &Camera,
    width: usize,
    height: usize,
    supersampling: usize,
) -> Result<Vec<u8>, GeometryError> {
    let options = RasterOptions {
        supersampling,
        ..RasterOptions::default()
    };
    let raster = rasterize(mesh, camera, width, height, &options)?;
    Ok(raster.coverage.iter().map(|&c| unit_to_byte(c)).collect())
}

/// 8-bit sRGB to linear light in [0, 1].
pub fn srgb_to_linear(value: u8) -> f32 {
    let v = value as f32 / 255.0;
    if v <= 0.04045 {
        v / 12.92
    } else {
        ((v + 0.055) / 1.055).powf(2.4)
    }
}

/// Linear light (clamped to [0, 1]) to 8-bit sRGB.
pub fn linear_to_srgb(value: f32) -> u8 {
    let v = value.clamp(0.0, 1.0);
    let encoded = if v <= 0.003_130_8 {
        12.92 * v
    } else {
        1.055 * v.powf(1.0 / 2.4) - 0.055
    };
    unit_to_byte(encoded)
}

fn unit_to_byte(value: f32) -> u8 {
    (value.clamp(0.0, 1.0) * 255.0).round() as u8
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fill_rule_gives_each_shared_edge_to_one_side() {
        let e = Edge::new([0, 0], [10, 10]);
        let f = Edge::new([10, 10], [0, 0]);
        assert_eq!(e.threshold + f.threshold, 1);
        let h = Edge::new([0, 0], [10, 0]);
        let g = Edge::new([10, 0], [0, 0]);
        assert_eq!(h.threshold + g.threshold, 1);
    }

    #[test]
    fn srgb_round_trip() {
        for v in [0u8, 1, 10, 100, 200, 255] {
            assert_eq!(linear_to_srgb(srgb_to_linear(v)), v);
        }
    }

    #[test]
    fn crossing_is_independent_of_edge_direction() {
        let a = ClipVertex {
            point: [0.1, 0.2, -0.5],
            barycentric: [1.0, 0.0, 0.0],
        };
        let b = ClipVertex {
            point: [0.3, -0.7, 2.0],
            barycentric: [0.0, 1.0, 0.0],
        };
        let plane = [0.0, 0.0, 1.0, -0.01];
        let (da, db) = (
            plane_distance(&plane, a.point),
            plane_distance(&plane, b.point),
        );
        let p = edge_crossing(a, da, b, db);
        let q = edge_crossing(b, db, a, da);
        assert_eq!(p.point, q.point);
    }
}
