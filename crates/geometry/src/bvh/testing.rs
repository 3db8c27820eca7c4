//! Test meshes, point samplers and brute-force references for the spatial queries, shared
//! by the tests, the criterion benchmarks and `avatargen bench geometry`. Not part of the
//! supported API.

use std::collections::HashMap;

use super::triangle::{closest_on_triangle, ray_triangle, TriangleClosest};
use super::{Bvh, Ray};
use crate::error::GeometryError;
use crate::mesh::TriMesh;
use crate::vec3::{self, Vec3};

/// SplitMix64: a tiny, seedable generator so the library needs no `rand` dependency.
#[derive(Debug, Clone)]
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Rng {
        Rng(seed)
    }

    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    pub fn unit(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32
    }

    /// Uniform in [lo, hi).
    pub fn range(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.unit()
    }

    /// Uniform in the ball of radius `radius` around the origin.
    pub fn in_ball(&mut self, radius: f32) -> Vec3 {
        loop {
            let p = [
                self.range(-1.0, 1.0),
                self.range(-1.0, 1.0),
                self.range(-1.0, 1.0),
            ];
            if vec3::norm_squared(p) <= 1.0 {
                return vec3::scale(p, radius);
            }
        }
    }
}

/// Unit sphere: an icosahedron with each triangle split into four `subdivisions` times
/// and the vertices pushed onto the sphere (10 * 4^s + 2 vertices, 20 * 4^s triangles),
/// counter-clockwise seen from outside.
pub fn icosphere(subdivisions: u32) -> TriMesh {
    let phi = (1.0 + 5f32.sqrt()) / 2.0;
    let mut positions: Vec<Vec3> = [
        [-1.0, phi, 0.0],
        [1.0, phi, 0.0],
        [-1.0, -phi, 0.0],
        [1.0, -phi, 0.0],
        [0.0, -1.0, phi],
        [0.0, 1.0, phi],
        [0.0, -1.0, -phi],
        [0.0, 1.0, -phi],
        [phi, 0.0, -1.0],
        [phi, 0.0, 1.0],
        [-phi, 0.0, -1.0],
        [-phi, 0.0, 1.0],
    ]
    .into_iter()
    .map(vec3::normalize)
    .collect();
    let mut triangles: Vec<[u32; 3]> = vec![
        [0, 11, 5],
        [0, 5, 1],
        [0, 1, 7],
        [0, 7, 10],
        [0, 10, 11],
        [1, 5, 9],
        [5, 11, 4],
        [11, 10, 2],
        [10, 7, 6],
        [7, 1, 8],
        [3, 9, 4],
        [3, 4, 2],
        [3, 2, 6],
        [3, 6, 8],
        [3, 8, 9],
        [4, 9, 5],
        [2, 4, 11],
        [6, 2, 10],
        [8, 6, 7],
        [9, 8, 1],
    ];
    for _ in 0..subdivisions {
        let mut midpoints: HashMap<(u32, u32), u32> = HashMap::new();
        let mut midpoint = |a: u32, b: u32, positions: &mut Vec<Vec3>| -> u32 {
            *midpoints.entry((a.min(b), a.max(b))).or_insert_with(|| {
                let m = vec3::add(positions[a as usize], positions[b as usize]);
                positions.push(vec3::normalize(m));
                (positions.len() - 1) as u32
            })
        };
        let mut next = Vec::with_capacity(triangles.len() * 4);
        for &[a, b, c] in &triangles {
            let ab = midpoint(a, b, &mut positions);
            let bc = midpoint(b, c, &mut positions);
            let ca = midpoint(c, a, &mut positions);
            next.extend([[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]);
        }
        triangles = next;
    }
    TriMesh {
        positions,
        triangles,
        normals: None,
        colors: None,
    }
}

/// Axis-aligned ellipsoid: the icosphere scaled by `radii` and moved to `centre`.
pub fn ellipsoid(centre: Vec3, radii: Vec3, subdivisions: u32) -> TriMesh {
    let mut mesh = icosphere(subdivisions);
    for p in &mut mesh.positions {
        *p = vec3::add(centre, [p[0] * radii[0], p[1] * radii[1], p[2] * radii[2]]);
    }
    mesh
}

/// Axis-aligned box with two triangles per side, outward oriented.
pub fn box_mesh(lo: Vec3, hi: Vec3) -> TriMesh {
    // Corner `i` takes x from bit 0, y from bit 1, z from bit 2 (0: lo, 1: hi).
    let positions = (0..8)
        .map(|i| {
            [
                if i & 1 == 0 { lo[0] } else { hi[0] },
                if i & 2 == 0 { lo[1] } else { hi[1] },
                if i & 4 == 0 { lo[2] } else { hi[2] },
            ]
        })
        .collect();
    let triangles = vec![
        [0, 4, 6],
        [0, 6, 2],
        [1, 3, 7],
        [1, 7, 5],
        [0, 1, 5],
        [0, 5, 4],
        [2, 6, 7],
        [2, 7, 3],
        [0, 2, 3],
        [0, 3, 1],
        [4, 5, 7],
        [4, 7, 6],
    ];
    TriMesh {
        positions,
        triangles,
        normals: None,
        colors: None,
    }
}

/// All parts in one mesh (indices shifted), overlaps left as they are.
pub fn merge(parts: &[TriMesh]) -> TriMesh {
    let mut merged = TriMesh::default();
    for part in parts {
        let base = merged.positions.len() as u32;
        merged.positions.extend_from_slice(&part.positions);
        merged
            .triangles
            .extend(part.triangles.iter().map(|t| t.map(|v| v + base)));
    }
    merged
}

/// A closed, self-intersecting stand-in for a posed body: 16 overlapping ellipsoids
/// (head, neck, chest, pelvis, upper arms, forearms, hands, thighs, shins, feet), 1.7 m
/// tall, feet on y = 0, facing +Z; 10 272 vertices, 20 480 triangles.
pub fn body_like_mesh() -> TriMesh {
    let mut parts = vec![
        ellipsoid([0.0, 1.6, 0.0], [0.09, 0.11, 0.10], 3),
        ellipsoid([0.0, 1.45, 0.0], [0.05, 0.08, 0.05], 3),
        ellipsoid([0.0, 1.25, 0.0], [0.17, 0.22, 0.11], 3),
        ellipsoid([0.0, 0.95, 0.0], [0.16, 0.14, 0.10], 3),
    ];
    for side in [-1.0f32, 1.0] {
        parts.extend([
            ellipsoid([side * 0.21, 1.2, 0.0], [0.055, 0.17, 0.055], 3),
            ellipsoid([side * 0.23, 0.88, 0.0], [0.045, 0.15, 0.045], 3),
            ellipsoid([side * 0.24, 0.68, 0.0], [0.03, 0.08, 0.045], 3),
            ellipsoid([side * 0.09, 0.68, 0.0], [0.08, 0.22, 0.08], 3),
            ellipsoid([side * 0.09, 0.28, 0.0], [0.055, 0.2, 0.055], 3),
            ellipsoid([side * 0.09, 0.04, 0.05], [0.045, 0.04, 0.11], 3),
        ]);
    }
    merge(&parts)
}

/// `count` points, each a uniform point of the surface (area weighted) plus a uniform
/// offset in the ball of radius `band`: all within `band` of the mesh.
pub fn points_near_surface(mesh: &TriMesh, count: usize, band: f32, seed: u64) -> Vec<Vec3> {
    let mut rng = Rng::new(seed);
    let mut cumulative = Vec::with_capacity(mesh.triangles.len());
    let mut total = 0.0f64;
    for t in 0..mesh.triangles.len() {
        total += mesh.triangle_area(t) as f64;
        cumulative.push(total);
    }
    (0..count)
        .map(|_| {
            let pick = rng.unit() as f64 * total;
            let t = cumulative
                .partition_point(|&c| c < pick)
                .min(mesh.triangles.len() - 1);
            let [a, b, c] = mesh.triangle_vertices(t);
            let (r1, r2) = (rng.unit().sqrt(), rng.unit());
            let on_surface = vec3::add(
                vec3::add(vec3::scale(a, 1.0 - r1), vec3::scale(b, r1 * (1.0 - r2))),
                vec3::scale(c, r1 * r2),
            );
            vec3::add(on_surface, rng.in_ball(band))
        })
        .collect()
}

/// Samples along camera rays, as the renderer makes them, keeping those within `band` of
/// the surface, in ray order (consecutive samples of a ray stay consecutive). Cameras sit
/// 2.7 m from the mesh's centre at random heading; each ray aims at a random point of the
/// bounding box and carries `samples_per_ray` evenly spaced samples across the box
/// widened by `band`.
pub fn ray_samples_near_surface(
    mesh: &TriMesh,
    count: usize,
    samples_per_ray: usize,
    band: f32,
    seed: u64,
) -> Result<Vec<Vec3>, GeometryError> {
    let bvh = Bvh::build(mesh)?;
    let (lo, hi) = mesh.bounds();
    let (lo, hi) = (lo.map(|x| x - band), hi.map(|x| x + band));
    let centre = vec3::scale(vec3::add(lo, hi), 0.5);
    let mut rng = Rng::new(seed);
    let mut samples = Vec::with_capacity(count);
    let steps = samples_per_ray.max(1);
    while samples.len() < count {
        let heading = rng.range(0.0, std::f32::consts::TAU);
        let origin = vec3::add(
            centre,
            [
                2.7 * heading.sin(),
                rng.range(-0.3, 0.3),
                2.7 * heading.cos(),
            ],
        );
        let target = [0, 1, 2].map(|a| rng.range(lo[a], hi[a]));
        let direction = vec3::normalize(vec3::sub(target, origin));
        // The ray's stretch inside the widened box, by slabs (no component is zero for a
        // random direction; the box contains the target, so the stretch is not empty).
        let (mut near, mut far) = (0.0f32, f32::INFINITY);
        for a in 0..3 {
            let t0 = (lo[a] - origin[a]) / direction[a];
            let t1 = (hi[a] - origin[a]) / direction[a];
            near = near.max(t0.min(t1));
            far = far.min(t0.max(t1));
        }
        if near.is_nan() || near >= far || !far.is_finite() {
            continue;
        }
        for step in 0..steps {
            let t = near + (far - near) * (step as f32 + 0.5) / steps as f32;
            let sample = vec3::add(origin, vec3::scale(direction, t));
            if samples.len() < count && bvh.closest_point_within(sample, band).is_some() {
                samples.push(sample);
            }
        }
    }
    Ok(samples)
}

/// Closest point over every triangle: `(triangle, closest)`, first of equals.
pub fn brute_force_closest(mesh: &TriMesh, q: Vec3) -> (u32, TriangleClosest) {
    let mut best = (0, closest_on_triangle(q, mesh.triangle_vertices(0)));
    for t in 1..mesh.triangles.len() {
        let c = closest_on_triangle(q, mesh.triangle_vertices(t));
        if c.distance_squared < best.1.distance_squared {
            best = (t as u32, c);
        }
    }
    best
}

/// Exact generalised winding number in f64: the sum of every triangle's solid angle.
pub fn brute_force_winding_number(mesh: &TriMesh, q: Vec3) -> f64 {
    let q = q.map(f64::from);
    let mut total = 0.0;
    for t in 0..mesh.triangles.len() {
        let [a, b, c] = mesh
            .triangle_vertices(t)
            .map(|p| [p[0] as f64 - q[0], p[1] as f64 - q[1], p[2] as f64 - q[2]]);
        let length = |v: [f64; 3]| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        let dot = |u: [f64; 3], v: [f64; 3]| u[0] * v[0] + u[1] * v[1] + u[2] * v[2];
        let det = a[0] * (b[1] * c[2] - b[2] * c[1]) - a[1] * (b[0] * c[2] - b[2] * c[0])
            + a[2] * (b[0] * c[1] - b[1] * c[0]);
        let (la, lb, lc) = (length(a), length(b), length(c));
        let denominator = la * lb * lc + dot(a, b) * lc + dot(b, c) * la + dot(c, a) * lb;
        total += 2.0 * det.atan2(denominator);
    }
    total / (4.0 * std::f64::consts::PI)
}

/// First hit over every triangle: `(t, triangle)`.
pub fn brute_force_first_hit(mesh: &TriMesh, ray: &Ray) -> Option<(f32, u32)> {
    let mut best: Option<(f32, u32)> = None;
    for t in 0..mesh.triangles.len() {
        if let Some((hit, _)) = ray_triangle(ray.origin, ray.direction, mesh.triangle_vertices(t)) {
            if hit >= ray.t_min && hit <= ray.t_max && best.is_none_or(|b| hit < b.0) {
                best = Some((hit, t as u32));
            }
        }
    }
    best
}
