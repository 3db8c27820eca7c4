//! Rasteriser, marching cubes and mesh files against independent references: analytic
//! planes and spheres, exact sample counts, and files parsed back byte by byte.

use avatargen_geometry::camera::Camera;
use avatargen_geometry::io::gltf::{Glb, CHUNK_BIN, CHUNK_JSON, MAGIC};
use avatargen_geometry::io::{read_mesh, write_mesh};
use avatargen_geometry::marching_cubes::{
    band_cells, marching_cubes, marching_cubes_band, sample_field, ScalarGrid,
};
use avatargen_geometry::raster::{
    rasterize, rasterize_attributes, shade_lambert, silhouette, LambertOptions, RasterOptions,
    EMPTY_TRIANGLE,
};
use avatargen_geometry::vec3::{self, Vec3};
use avatargen_geometry::{GeometryError, TriMesh};

const SIZE: usize = 64;

fn front_camera(distance: f32, fov: f32) -> Camera {
    Camera::look_at([0.0, 0.0, distance], [0.0; 3], [0.0, 1.0, 0.0], fov).unwrap()
}

/// World point on the plane z = 0 seen through pixel coordinates (x, y).
fn on_ground(camera: &Camera, x: f32, y: f32, size: usize) -> Vec3 {
    let (o, d) = camera.ray(x, y, size, size);
    let t = -o[2] / d[2];
    vec3::add(o, vec3::scale(d, t))
}

fn uv_sphere(radius: f32, rings: usize, segments: usize) -> TriMesh {
    let mut positions = vec![[0.0, radius, 0.0]];
    for r in 1..rings {
        let theta = std::f32::consts::PI * r as f32 / rings as f32;
        for s in 0..segments {
            let phi = std::f32::consts::TAU * s as f32 / segments as f32;
            positions.push([
                radius * theta.sin() * phi.cos(),
                radius * theta.cos(),
                radius * theta.sin() * phi.sin(),
            ]);
        }
    }
    positions.push([0.0, -radius, 0.0]);
    let ring = |r: usize, s: usize| (1 + (r - 1) * segments + s % segments) as u32;
    let bottom = positions.len() as u32 - 1;
    let mut triangles = Vec::new();
    for s in 0..segments {
        triangles.push([0, ring(1, s + 1), ring(1, s)]);
        triangles.push([bottom, ring(rings - 1, s), ring(rings - 1, s + 1)]);
        for r in 1..rings - 1 {
            let (a, b, c, d) = (
                ring(r, s),
                ring(r, s + 1),
                ring(r + 1, s),
                ring(r + 1, s + 1),
            );
            triangles.push([a, b, d]);
            triangles.push([a, d, c]);
        }
    }
    let mut mesh = TriMesh::new(positions, triangles).unwrap();
    if mesh.signed_volume() < 0.0 {
        for t in &mut mesh.triangles {
            t.swap(1, 2);
        }
    }
    assert!(mesh.signed_volume() > 0.0 && mesh.is_watertight());
    mesh
}

// ---------------------------------------------------------------- camera

#[test]
fn label_round_trip_and_validation_errors() {
    let camera = Camera::orbit(0.7, 0.2, 2.7, [0.0, 0.3, 0.0], 12.0).unwrap();
    let label = camera.to_label();
    assert_eq!(Camera::from_label(&label).unwrap(), camera);
    // Layout: translation in the last column of the first three rows, then intrinsics.
    assert_eq!([label[3], label[7], label[11]], camera.position());
    assert_eq!(label[15], 1.0);
    assert_eq!([label[18], label[21], label[24]], [0.5, 0.5, 1.0]);

    let reject = |label: &[f32], needle: &str| match Camera::from_label(label) {
        Err(GeometryError::Invalid(message)) => {
            assert!(message.contains(needle), "{message} lacks {needle}")
        }
        other => panic!("expected an error about {needle}, got {other:?}"),
    };
    reject(&label[..24], "24 floats");
    let mut nan = label;
    nan[5] = f32::NAN;
    reject(&nan, "entry 5");
    let mut skewed = label;
    skewed[0] *= 1.1;
    reject(&skewed, "orthonormal");
    let mut mirrored = label;
    for row in 0..3 {
        mirrored[row * 4] = -mirrored[row * 4];
    }
    reject(&mirrored, "determinant");
    let mut last_row = label;
    last_row[12] = 0.5;
    reject(&last_row, "last row");
    let mut focal = label;
    focal[16] = -focal[16];
    reject(&focal, "focal");
    let mut intrinsics = label;
    intrinsics[22] = 0.3;
    reject(&intrinsics, "intrinsics");
}

#[test]
fn projection_and_ray_round_trip() {
    let camera = Camera::orbit(-0.4, 0.3, 3.0, [0.1, 0.9, 0.0], 20.0)
        .unwrap()
        .with_square_pixels(80, 48);
    for (k, &(x, y)) in [(0.5f32, 0.5f32), (40.0, 24.0), (79.5, 47.5), (13.25, 30.75)]
        .iter()
        .enumerate()
    {
        let (origin, direction) = camera.ray(x, y, 80, 48);
        assert!((vec3::norm(direction) - 1.0).abs() < 1e-6);
        let distance = 1.0 + k as f32;
        let point = vec3::add(origin, vec3::scale(direction, distance));
        let (px, py, depth) = camera.project(point, 80, 48).unwrap();
        assert!(
            (px - x).abs() < 1e-3 && (py - y).abs() < 1e-3,
            "{px} {py} vs {x} {y}"
        );
        let expected_depth = distance * vec3::dot(direction, camera.forward());
        assert!((depth - expected_depth).abs() < 1e-5);
        let camera_space = camera.world_to_camera(point);
        assert!((camera_space[2] - depth).abs() < 1e-5);
        let back = camera.camera_to_world(camera_space);
        assert!(vec3::distance_squared(back, point) < 1e-10);
    }
    // The principal point lies on the corner between the four middle pixels.
    let (_, centre) = camera.ray(40.0, 24.0, 80, 48);
    assert!(vec3::distance_squared(centre, camera.forward()) < 1e-12);
}

// ---------------------------------------------------------------- rasteriser

#[test]
fn quad_at_known_depth() {
    let camera = front_camera(2.0, 40.0);
    // A square whose corners project exactly to pixel coordinates 16.25 and 47.75.
    let (lo, hi) = (16.25, 47.75);
    let corners = [
        on_ground(&camera, lo, hi, SIZE),
        on_ground(&camera, hi, hi, SIZE),
        on_ground(&camera, hi, lo, SIZE),
        on_ground(&camera, lo, lo, SIZE),
    ];
    let mesh = TriMesh::new(corners.to_vec(), vec![[0, 1, 2], [0, 2, 3]]).unwrap();
    let raster = rasterize(&mesh, &camera, SIZE, SIZE, &RasterOptions::default()).unwrap();
    for j in 0..SIZE {
        for i in 0..SIZE {
            let (x, y) = (i as f32 + 0.5, j as f32 + 0.5);
            let inside = x > lo && x < hi && y > lo && y < hi;
            let p = raster.index(i, j);
            if inside {
                assert!(
                    (raster.depth[p] - 2.0).abs() < 1e-5,
                    "depth {}",
                    raster.depth[p]
                );
                assert!(raster.triangle[p] < 2 && raster.coverage[p] == 1.0);
                let b = raster.barycentric[p];
                assert!((b.iter().sum::<f32>() - 1.0).abs() < 1e-5);
            } else {
                assert_eq!(raster.depth[p], f32::INFINITY);
                assert_eq!(raster.triangle[p], EMPTY_TRIANGLE);
                assert_eq!(raster.coverage[p], 0.0);
            }
        }
    }
}

#[test]
fn tilted_plane_depth_and_perspective_correct_attributes() {
    let camera = Camera::look_at([0.3, 0.4, 1.5], [0.0, 0.0, -0.5], [0.0, 1.0, 0.0], 60.0).unwrap();
    // A plane strongly tilted away from the camera: n . p = c in world space.
    let normal = vec3::normalize([0.2, 0.9, 0.35]);
    let anchor = [0.0, -0.2, -0.5];
    let tangent = vec3::normalize(vec3::cross(normal, [1.0, 0.0, 0.0]));
    let bitangent = vec3::cross(normal, tangent);
    let corner = |u: f32, v: f32| {
        vec3::add(
            anchor,
            vec3::add(vec3::scale(tangent, u), vec3::scale(bitangent, v)),
        )
    };
    let mesh = TriMesh::new(
        vec![corner(-1.5, -1.5), corner(1.5, -1.5), corner(0.0, 1.5)],
        vec![[0, 1, 2]],
    )
    .unwrap();
    // Attributes: the world position itself, which must come back as the ray's hit point.
    let attributes: Vec<f32> = mesh.positions.iter().flatten().copied().collect();
    let raster = rasterize_attributes(
        &mesh,
        &camera,
        SIZE,
        SIZE,
        &attributes,
        3,
        &RasterOptions::default(),
    )
    .unwrap();
    let mut covered = 0;
    for j in 0..SIZE {
        for i in 0..SIZE {
            let p = raster.index(i, j);
            if raster.triangle[p] == EMPTY_TRIANGLE {
                continue;
            }
            covered += 1;
            let (o, d) = camera.ray(i as f32 + 0.5, j as f32 + 0.5, SIZE, SIZE);
            let t = vec3::dot(normal, vec3::sub(anchor, o)) / vec3::dot(normal, d);
            let hit = vec3::add(o, vec3::scale(d, t));
            let depth = t * vec3::dot(d, camera.forward());
            assert!(
                (raster.depth[p] - depth).abs() < 2e-4 * depth,
                "pixel ({i}, {j}): {} vs {depth}",
                raster.depth[p]
            );
            let position = raster.attribute(i, j);
            let error = vec3::norm(vec3::sub([position[0], position[1], position[2]], hit));
            assert!(
                error < 2e-4 * depth,
                "pixel ({i}, {j}): position error {error}"
            );
        }
    }
    assert!(covered > 300, "only {covered} pixels covered");
}

#[test]
fn sphere_depth_matches_ray_intersection() {
    let radius = 0.5;
    let mesh = uv_sphere(radius, 64, 128);
    let camera = Camera::look_at([0.4, 0.3, 2.6], [0.0; 3], [0.0, 1.0, 0.0], 30.0).unwrap();
    let raster = rasterize(&mesh, &camera, SIZE, SIZE, &RasterOptions::default()).unwrap();
    let mut disagreements = 0;
    let mut compared = 0;
    for j in 0..SIZE {
        for i in 0..SIZE {
            let (o, d) = camera.ray(i as f32 + 0.5, j as f32 + 0.5, SIZE, SIZE);
            let b = vec3::dot(o, d);
            let disc = b * b - (vec3::norm_squared(o) - radius * radius);
            let p = raster.index(i, j);
            let drawn = raster.triangle[p] != EMPTY_TRIANGLE;
            if (disc > 0.0) != drawn {
                disagreements += 1;
                // Only at the silhouette, where the polygon is inside the true sphere.
                assert!(disc.abs() < 0.01, "pixel ({i}, {j}) disc {disc}");
                continue;
            }
            if disc <= 0.0 {
                continue;
            }
            let t = -b - disc.sqrt();
            let hit = vec3::add(o, vec3::scale(d, t));
            let facing = -vec3::dot(vec3::normalize(hit), d);
            if facing < 0.3 {
                continue;
            }
            compared += 1;
            let depth = t * vec3::dot(d, camera.forward());
            assert!(
                (raster.depth[p] - depth).abs() < 2e-3,
                "pixel ({i}, {j}): {} vs {depth}",
                raster.depth[p]
            );
        }
    }
    assert!(
        compared > 500 && disagreements < 40,
        "{compared} {disagreements}"
    );
}

#[test]
fn supersampled_coverage_of_a_half_plane_edge() {
    let camera = front_camera(2.0, 40.0);
    // An oblique edge through the image; the triangle's other corners lie far outside.
    let (a, b) = ((-20.0f64, -7.3f64), (90.0f64, 71.9f64));
    let far = (-500.0f64, 400.0f64);
    let corner = |p: (f64, f64)| on_ground(&camera, p.0 as f32, p.1 as f32, SIZE);
    let mesh = TriMesh::new(vec![corner(a), corner(b), corner(far)], vec![[0, 1, 2]]).unwrap();
    let s = 4;
    let options = RasterOptions {
        supersampling: s,
        ..RasterOptions::default()
    };
    let raster = rasterize(&mesh, &camera, SIZE, SIZE, &options).unwrap();
    // Reference: count the samples on the far corner's side of the line a-b.
    let side = |x: f64, y: f64| (b.0 - a.0) * (y - a.1) - (b.1 - a.1) * (x - a.0);
    let far_side = side(far.0, far.1).signum();
    let mut partial = 0;
    for j in 0..SIZE {
        for i in 0..SIZE {
            let mut count = 0;
            for sb in 0..s {
                for sa in 0..s {
                    let x = i as f64 + (sa as f64 + 0.5) / s as f64;
                    let y = j as f64 + (sb as f64 + 0.5) / s as f64;
                    if side(x, y).signum() == far_side {
                        count += 1;
                    }
                }
            }
            let expected = count as f32 / (s * s) as f32;
            let got = raster.coverage[raster.index(i, j)];
            assert_eq!(got, expected, "pixel ({i}, {j})");
            if got > 0.0 && got < 1.0 {
                partial += 1;
            }
        }
    }
    assert!(partial > 40);
}

#[test]
fn shared_edges_cover_every_sample_exactly_once() {
    // A grid mesh whose vertices sit exactly on pixel centres, so that its edges run
    // through rows, columns and diagonals of samples: the fill rule's worst case.
    let camera = front_camera(2.0, 40.0);
    let n = 8;
    let step = SIZE as f32 / n as f32;
    let mut positions = Vec::new();
    for j in 0..=n {
        for i in 0..=n {
            // Wiggle interior vertices by whole pixels to get varied slopes.
            let wiggle = |k: usize| {
                if k == 0 || k == n {
                    0.0
                } else {
                    ((k * 7 + i + j) % 3) as f32 - 1.0
                }
            };
            let x = -0.5 + i as f32 * step * 1.25 - 0.125 * SIZE as f32 + wiggle(j);
            let y = -0.5 + j as f32 * step * 1.25 - 0.125 * SIZE as f32 + wiggle(i);
            positions.push(on_ground(&camera, x.round() + 0.5, y.round() + 0.5, SIZE));
        }
    }
    let id = |i: usize, j: usize| (j * (n + 1) + i) as u32;
    let mut triangles = Vec::new();
    for j in 0..n {
        for i in 0..n {
            if (i + j) % 2 == 0 {
                triangles.push([id(i, j), id(i + 1, j), id(i + 1, j + 1)]);
                triangles.push([id(i, j), id(i + 1, j + 1), id(i, j + 1)]);
            } else {
                triangles.push([id(i, j), id(i + 1, j), id(i, j + 1)]);
                triangles.push([id(i + 1, j), id(i + 1, j + 1), id(i, j + 1)]);
            }
        }
    }
    let mesh = TriMesh::new(positions, triangles).unwrap();
    for s in [1, 3] {
        let options = RasterOptions {
            supersampling: s,
            ..RasterOptions::default()
        };
        let mut total = vec![0.0f32; SIZE * SIZE];
        for t in 0..mesh.triangles.len() {
            let single = TriMesh {
                positions: mesh.positions.clone(),
                triangles: vec![mesh.triangles[t]],
                normals: None,
                colors: None,
            };
            let raster = rasterize(&single, &camera, SIZE, SIZE, &options).unwrap();
            for (sum, c) in total.iter_mut().zip(&raster.coverage) {
                *sum += c;
            }
        }
        // The grid spans the whole image, so every pixel is covered exactly once.
        for (p, &c) in total.iter().enumerate() {
            assert!((c - 1.0).abs() < 1e-5, "s = {s}, pixel {p}: coverage {c}");
        }
    }
}

#[test]
fn triangles_crossing_the_near_plane_are_clipped() {
    // A floor under a camera at eye height, reaching from far behind it to far ahead.
    let camera = Camera::look_at([0.0, 1.0, 0.0], [0.0, 0.8, -3.0], [0.0, 1.0, 0.0], 90.0).unwrap();
    let mesh = TriMesh::new(
        vec![
            [-50.0, 0.0, 50.0],
            [50.0, 0.0, 50.0],
            [50.0, 0.0, -50.0],
            [-50.0, 0.0, -50.0],
        ],
        vec![[0, 1, 2], [0, 2, 3]],
    )
    .unwrap();
    let options = RasterOptions {
        near: 0.05,
        ..RasterOptions::default()
    };
    let raster = rasterize(&mesh, &camera, SIZE, SIZE, &options).unwrap();
    let mut covered = 0;
    for j in 0..SIZE {
        for i in 0..SIZE {
            let (o, d) = camera.ray(i as f32 + 0.5, j as f32 + 0.5, SIZE, SIZE);
            let p = raster.index(i, j);
            let hits = d[1] < 0.0 && (-o[1] / d[1]) * vec3::dot(d, camera.forward()) <= 50.0;
            if !hits || raster.triangle[p] == EMPTY_TRIANGLE {
                continue;
            }
            covered += 1;
            let t = -o[1] / d[1];
            let depth = t * vec3::dot(d, camera.forward());
            assert!(raster.depth[p] >= 0.05);
            assert!((raster.depth[p] - depth).abs() < 1e-3 * depth.max(1.0));
        }
    }
    // The lower half of the image sees the floor.
    assert!(covered > SIZE * SIZE / 3, "{covered}");
    // A mesh entirely behind the camera draws nothing.
    let behind = TriMesh::new(
        vec![[0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [0.0, 1.0, 1.0]],
        vec![[0, 1, 2]],
    )
    .unwrap();
    let raster = rasterize(&behind, &camera, SIZE, SIZE, &options).unwrap();
    assert!(raster.triangle.iter().all(|&t| t == EMPTY_TRIANGLE));
}

#[test]
fn lambert_shading_and_silhouette() {
    let radius = 0.5;
    let mut mesh = uv_sphere(radius, 24, 48);
    mesh.compute_normals();
    let camera = front_camera(2.5, 30.0);
    let mask = silhouette(&mesh, &camera, SIZE, SIZE, 1).unwrap();
    let colors = vec![[0.8, 0.2, 0.2]; mesh.positions.len()];
    let options = LambertOptions {
        light_direction: [1.0, 0.0, 0.3],
        background: [10, 20, 30],
        ..LambertOptions::default()
    };
    let image = shade_lambert(&mesh, &colors, &camera, SIZE, SIZE, &options).unwrap();
    assert_eq!(image.len(), SIZE * SIZE * 3);
    assert_eq!(&image[..3], &[10, 20, 30]);
    let pixel = |i: usize, j: usize| &image[(j * SIZE + i) * 3..(j * SIZE + i) * 3 + 3];
    // Lit from +X: the right side (+X is image right) is brighter than the left.
    let centre = SIZE / 2;
    assert!(pixel(centre + 8, centre)[0] > pixel(centre - 8, centre)[0] + 30);
    assert!(pixel(centre, centre)[0] > pixel(centre, centre)[1]);
    let mut mismatches = 0;
    for j in 0..SIZE {
        for i in 0..SIZE {
            let (o, d) = camera.ray(i as f32 + 0.5, j as f32 + 0.5, SIZE, SIZE);
            let b = vec3::dot(o, d);
            let disc = b * b - (vec3::norm_squared(o) - radius * radius);
            let m = mask[j * SIZE + i];
            assert!(m == 0 || m == 255);
            if (disc > 0.0) != (m == 255) {
                mismatches += 1;
            }
        }
    }
    assert!(mismatches < 30, "{mismatches}");
}

#[test]
fn bad_raster_inputs_are_errors() {
    let camera = front_camera(2.0, 40.0);
    let mesh = TriMesh {
        positions: vec![[0.0; 3], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]],
        triangles: vec![[0, 1, 3]],
        normals: None,
        colors: None,
    };
    let options = RasterOptions::default();
    assert!(matches!(
        rasterize(&mesh, &camera, 8, 8, &options),
        Err(GeometryError::IndexOutOfRange { vertex: 3, .. })
    ));
    let fixed = TriMesh {
        triangles: vec![[0, 1, 2]],
        ..mesh
    };
    assert!(rasterize(&fixed, &camera, 0, 8, &options).is_err());
    let bad = RasterOptions {
        supersampling: 0,
        ..options
    };
    assert!(rasterize(&fixed, &camera, 8, 8, &bad).is_err());
    assert!(rasterize_attributes(&fixed, &camera, 8, 8, &[0.0; 5], 2, &options).is_err());
}

// ---------------------------------------------------------------- marching cubes

fn sphere_grid(resolution: usize, radius: f32) -> Vec<f32> {
    let step = 2.0 / (resolution - 1) as f32;
    sample_field([resolution; 3], [-1.0; 3], [step; 3], |p| {
        vec3::norm(p) - radius
    })
}

#[test]
fn marching_cubes_sphere_area_volume_and_normals() {
    let (resolution, radius) = (72, 0.8f32);
    let values = sphere_grid(resolution, radius);
    let grid = ScalarGrid::cube(&values, resolution, -1.0, 1.0).unwrap();
    let mesh = marching_cubes(&grid, 0.0).unwrap();
    mesh.validate().unwrap();
    assert!(mesh.is_watertight());
    let area = 4.0 * std::f64::consts::PI * (radius as f64).powi(2);
    let volume = 4.0 / 3.0 * std::f64::consts::PI * (radius as f64).powi(3);
    assert!(
        (mesh.area() / area - 1.0).abs() < 0.01,
        "area {}",
        mesh.area() / area
    );
    assert!(
        (mesh.signed_volume() / volume - 1.0).abs() < 0.01,
        "volume {}",
        mesh.signed_volume() / volume
    );
    let normals = mesh.normals.as_ref().unwrap();
    for (p, n) in mesh.positions.iter().zip(normals) {
        assert!((vec3::norm(*p) - radius).abs() < 0.01);
        assert!(vec3::dot(*n, vec3::normalize(*p)) > 0.999);
    }
    // Face orientation agrees with the field normals (outward).
    for t in &mesh.triangles {
        let [a, b, c] = t.map(|v| mesh.positions[v as usize]);
        let face = vec3::cross(vec3::sub(b, a), vec3::sub(c, a));
        assert!(vec3::dot(face, vec3::add(a, vec3::add(b, c))) > 0.0);
    }
}

#[test]
fn narrow_band_agrees_with_dense() {
    let resolution = 40;
    let values = sphere_grid(resolution, 0.6);
    let grid = ScalarGrid::cube(&values, resolution, -1.0, 1.0).unwrap();
    let dense = marching_cubes(&grid, 0.0).unwrap();
    let diagonal = 3f32.sqrt() * 2.0 / (resolution - 1) as f32;
    let band = band_cells(&grid, 0.0, 1.5 * diagonal);
    let flagged = band.iter().filter(|&&b| b).count();
    assert!(flagged < grid.cell_count() / 4);
    assert_eq!(marching_cubes_band(&grid, 0.0, &band).unwrap(), dense);

    // Values outside the band may be garbage: NaN every point no flagged cell touches.
    let n = resolution;
    let mut touched = vec![false; values.len()];
    for k in 0..n - 1 {
        for j in 0..n - 1 {
            for i in 0..n - 1 {
                if band[i + (n - 1) * (j + (n - 1) * k)] {
                    for c in 0..8 {
                        let (x, y, z) = (i + (c & 1), j + (c >> 1 & 1), k + (c >> 2 & 1));
                        touched[x + n * (y + n * z)] = true;
                    }
                }
            }
        }
    }
    let sparse: Vec<f32> = values
        .iter()
        .zip(&touched)
        .map(|(&v, &t)| if t { v } else { f32::NAN })
        .collect();
    let sparse_grid = ScalarGrid::cube(&sparse, resolution, -1.0, 1.0).unwrap();
    assert_eq!(
        marching_cubes_band(&sparse_grid, 0.0, &band).unwrap(),
        dense
    );
    // The dense extraction refuses the NaNs, naming a grid point.
    match marching_cubes(&sparse_grid, 0.0) {
        Err(GeometryError::Invalid(message)) => assert!(message.contains("point (0, 0, 0)")),
        other => panic!("{other:?}"),
    }
}

#[test]
fn marching_cubes_bad_inputs() {
    let values = vec![1.0f32; 27];
    let grid = ScalarGrid::cube(&values, 3, 0.0, 1.0).unwrap();
    assert!(matches!(
        marching_cubes(&grid, 0.0),
        Err(GeometryError::NoTriangles)
    ));
    assert!(ScalarGrid::new(&values, [3, 3, 2], [0.0; 3], [1.0; 3]).is_err());
    assert!(ScalarGrid::new(&values, [3, 3, 3], [0.0; 3], [0.0, 1.0, 1.0]).is_err());
    assert!(marching_cubes_band(&grid, 0.0, &[true; 7]).is_err());
    assert!(marching_cubes(&grid, f32::NAN).is_err());
}

/// Timing of a 256^3 extraction; run with
/// `cargo test -p avatargen-geometry --test raster_mc_io -- --ignored --nocapture`
/// (the test profile builds with opt-level 2).
#[test]
#[ignore]
fn marching_cubes_256_timing() {
    let resolution = 256;
    let values = sphere_grid(resolution, 0.8);
    let grid = ScalarGrid::cube(&values, resolution, -1.0, 1.0).unwrap();
    let start = std::time::Instant::now();
    let mesh = marching_cubes(&grid, 0.0).unwrap();
    let dense = start.elapsed();
    let band = band_cells(&grid, 0.0, 2.0 * 3f32.sqrt() * 2.0 / 255.0);
    let start = std::time::Instant::now();
    let banded = marching_cubes_band(&grid, 0.0, &band).unwrap();
    let narrow = start.elapsed();
    assert_eq!(banded, mesh);
    println!(
        "256^3 sphere: {} vertices, {} triangles; dense {:.3} s, band {:.3} s, {} threads",
        mesh.positions.len(),
        mesh.triangles.len(),
        dense.as_secs_f64(),
        narrow.as_secs_f64(),
        rayon::current_num_threads()
    );
}

// ---------------------------------------------------------------- mesh files

fn coloured_sphere() -> TriMesh {
    let mut mesh = uv_sphere(0.5, 6, 10);
    mesh.compute_normals();
    mesh.colors = Some(
        mesh.positions
            .iter()
            .map(|p| p.map(|c| (c + 0.5).clamp(0.0, 1.0)))
            .collect(),
    );
    mesh
}

fn assert_close(a: &[Vec3], b: &[Vec3], tolerance: f32) {
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(b) {
        for k in 0..3 {
            assert!((x[k] - y[k]).abs() <= tolerance, "{x:?} vs {y:?}");
        }
    }
}

fn u32_at(bytes: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([bytes[at], bytes[at + 1], bytes[at + 2], bytes[at + 3]])
}

#[test]
fn glb_layout_follows_the_specification() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("avatar.glb");
    let mesh = coloured_sphere();
    write_mesh(&path, &mesh).unwrap();
    let bytes = std::fs::read(&path).unwrap();

    assert_eq!(u32_at(&bytes, 0), MAGIC);
    assert_eq!(&bytes[..4], b"glTF");
    assert_eq!(u32_at(&bytes, 4), 2);
    assert_eq!(u32_at(&bytes, 8) as usize, bytes.len());
    let json_length = u32_at(&bytes, 12) as usize;
    assert_eq!(u32_at(&bytes, 16), CHUNK_JSON);
    assert_eq!(json_length % 4, 0);
    let json_bytes = &bytes[20..20 + json_length];
    let text = std::str::from_utf8(json_bytes).unwrap();
    assert!(text.trim_end().ends_with('}'));
    assert!(text[text.trim_end().len()..].bytes().all(|b| b == b' '));
    let bin_header = 20 + json_length;
    let bin_length = u32_at(&bytes, bin_header) as usize;
    assert_eq!(u32_at(&bytes, bin_header + 4), CHUNK_BIN);
    assert_eq!(bin_length % 4, 0);
    assert_eq!(bin_header + 8 + bin_length, bytes.len());
    let bin = &bytes[bin_header + 8..];

    let json: serde_json::Value = serde_json::from_str(text).unwrap();
    assert_eq!(json["asset"]["version"], "2.0");
    let buffer_length = json["buffers"][0]["byteLength"].as_u64().unwrap() as usize;
    assert!(buffer_length <= bin_length && bin_length - buffer_length < 4);
    assert!(bin[buffer_length..].iter().all(|&b| b == 0));
    let primitive = &json["meshes"][0]["primitives"][0];
    assert_eq!(primitive["material"], 0);
    assert!(json["materials"][0]["pbrMetallicRoughness"].is_object());
    let accessors = json["accessors"].as_array().unwrap();
    assert_eq!(accessors.len(), 4);
    for a in accessors {
        let view = &json["bufferViews"][a["bufferView"].as_u64().unwrap() as usize];
        let offset = view["byteOffset"].as_u64().unwrap() as usize;
        let length = view["byteLength"].as_u64().unwrap() as usize;
        assert_eq!(offset % 4, 0);
        assert!(offset + length <= buffer_length);
        let components = match a["type"].as_str().unwrap() {
            "SCALAR" => 1,
            "VEC3" => 3,
            other => panic!("{other}"),
        };
        let count = a["count"].as_u64().unwrap() as usize;
        assert_eq!(count * components * 4, length);
    }
    let attributes = &primitive["attributes"];
    let position = &accessors[attributes["POSITION"].as_u64().unwrap() as usize];
    assert_eq!(position["count"], mesh.positions.len());
    let (lo, hi) = mesh.bounds();
    let as_f32 = |v: &serde_json::Value| -> Vec<f32> {
        v.as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap() as f32)
            .collect()
    };
    assert_eq!(as_f32(&position["min"]), lo.to_vec());
    assert_eq!(as_f32(&position["max"]), hi.to_vec());
    let indices = &accessors[primitive["indices"].as_u64().unwrap() as usize];
    assert_eq!(indices["componentType"], 5125);
    assert_eq!(indices["count"], mesh.triangles.len() * 3);
    assert!(attributes["NORMAL"].is_u64() && attributes["COLOR_0"].is_u64());

    let parsed = Glb::parse(&bytes).unwrap();
    assert_eq!(parsed.json, json);
    let back = read_mesh(&path).unwrap();
    assert_eq!(back.positions, mesh.positions);
    assert_eq!(back.triangles, mesh.triangles);
    assert_close(
        back.normals.as_ref().unwrap(),
        mesh.normals.as_ref().unwrap(),
        1e-6,
    );
    assert_eq!(back.colors, mesh.colors);
}

#[test]
fn obj_and_ply_round_trips() {
    let dir = tempfile::tempdir().unwrap();
    let mesh = coloured_sphere();
    let obj = dir.path().join("avatar.obj");
    write_mesh(&obj, &mesh).unwrap();
    let back = read_mesh(&obj).unwrap();
    assert_eq!(back.positions, mesh.positions);
    assert_eq!(back.triangles, mesh.triangles);
    assert_eq!(back.colors, mesh.colors);
    assert_close(
        back.normals.as_ref().unwrap(),
        mesh.normals.as_ref().unwrap(),
        1e-6,
    );

    let ply = dir.path().join("avatar.ply");
    write_mesh(&ply, &mesh).unwrap();
    let back = read_mesh(&ply).unwrap();
    assert_eq!(back.positions, mesh.positions);
    assert_eq!(back.triangles, mesh.triangles);
    assert_eq!(back.normals, mesh.normals);
    assert_close(
        back.colors.as_ref().unwrap(),
        mesh.colors.as_ref().unwrap(),
        0.5 / 255.0 + 1e-6,
    );

    // Without normals and colours, nothing extra comes back.
    let plain = uv_sphere(1.0, 4, 6);
    for name in ["plain.obj", "plain.ply", "plain.glb"] {
        let path = dir.path().join(name);
        write_mesh(&path, &plain).unwrap();
        assert_eq!(read_mesh(&path).unwrap(), plain, "{name}");
    }
    // No temporary files are left behind.
    let names: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    assert!(names.iter().all(|n| !n.starts_with('.')), "{names:?}");
}

#[test]
fn malformed_files_are_errors_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let mesh = coloured_sphere();
    let expect_file_error = |path: &std::path::Path, needle: &str| match read_mesh(path) {
        Err(GeometryError::File { path: p, message }) => {
            assert_eq!(p, path);
            assert!(message.contains(needle), "{message} lacks {needle}");
        }
        other => panic!("{}: expected a file error, got {other:?}", path.display()),
    };

    let ply = dir.path().join("cut.ply");
    write_mesh(&ply, &mesh).unwrap();
    let bytes = std::fs::read(&ply).unwrap();
    std::fs::write(&ply, &bytes[..bytes.len() - 7]).unwrap();
    expect_file_error(&ply, &format!("element face {}", mesh.triangles.len() - 1));
    let header_end = bytes
        .windows(11)
        .position(|w| w == b"end_header\n")
        .unwrap()
        + 11;
    std::fs::write(&ply, &bytes[..header_end + 100]).unwrap();
    expect_file_error(&ply, "element vertex");
    // A NaN coordinate in the binary vertex data.
    let mut nan = bytes.clone();
    nan[header_end + 4..header_end + 8].copy_from_slice(&f32::NAN.to_le_bytes());
    std::fs::write(&ply, &nan).unwrap();
    expect_file_error(&ply, "element vertex 0");

    let obj = dir.path().join("bad.obj");
    std::fs::write(&obj, "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\nf 1 2 7\n").unwrap();
    expect_file_error(&obj, "line 5");
    std::fs::write(&obj, "v 0 0 0\nv 1 0 NaN\nv 0 1 0\nf 1 2 3\n").unwrap();
    expect_file_error(&obj, "line 2");
    std::fs::write(&obj, "v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n").unwrap();
    expect_file_error(&obj, "degenerate");

    let glb = dir.path().join("cut.glb");
    write_mesh(&glb, &mesh).unwrap();
    let bytes = std::fs::read(&glb).unwrap();
    std::fs::write(&glb, &bytes[..bytes.len() - 8]).unwrap();
    expect_file_error(&glb, "header says");

    // A failed write leaves an existing file untouched.
    let keep = dir.path().join("keep.obj");
    write_mesh(&keep, &mesh).unwrap();
    let before = std::fs::read(&keep).unwrap();
    let mut broken = mesh.clone();
    broken.triangles[0] = [0, 0, 1];
    assert!(write_mesh(&keep, &broken).is_err());
    assert_eq!(std::fs::read(&keep).unwrap(), before);
    assert!(matches!(
        write_mesh(dir.path().join("missing/x.ply"), &mesh),
        Err(GeometryError::Io { .. })
    ));
    assert!(read_mesh(dir.path().join("x.stl")).is_err());
}
