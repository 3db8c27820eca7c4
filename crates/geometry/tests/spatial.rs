//! Spatial queries against independent references: brute force k-NN with the same tie
//! rule, brute force closest points over every triangle, analytic spheres and boxes, the
//! exact (f64, every triangle) winding number, and brute force ray casts.

use std::sync::Arc;

use avatargen_geometry::bvh::testing::{self, Rng};
use avatargen_geometry::bvh::{
    Bvh, MeshTopology, Ray, SignMethod, SignedDistanceOptions, DEFAULT_BETA,
};
use avatargen_geometry::kdtree::{brute_force_knn, KdTree, FAR_DISTANCE, FAR_INDEX};
use avatargen_geometry::vec3::{self, Vec3};
use avatargen_geometry::{GeometryError, TriMesh};
use proptest::prelude::*;

const METHODS: [SignMethod; 3] = [
    SignMethod::PseudoNormal,
    SignMethod::WindingNumber,
    SignMethod::Hybrid,
];

fn random_points(count: usize, half_extent: f32, seed: u64) -> Vec<Vec3> {
    let mut rng = Rng::new(seed);
    (0..count)
        .map(|_| {
            [
                rng.range(-half_extent, half_extent),
                rng.range(-half_extent, half_extent),
                rng.range(-half_extent, half_extent),
            ]
        })
        .collect()
}

/// Points snapped to a coarse grid around a few centres: many exact duplicates and many
/// queries equidistant from several points, which exercises the tie rule.
fn clustered_points(count: usize, seed: u64) -> Vec<Vec3> {
    let mut rng = Rng::new(seed);
    let centres = [[0.0, 0.0, 0.0], [1.0, 0.5, 0.0], [-0.5, 1.0, 0.5]];
    (0..count)
        .map(|i| {
            let c = centres[i % centres.len()];
            let offset = rng.in_ball(0.3);
            vec3::add(c, offset).map(|x| (x * 10.0).round() / 10.0)
        })
        .collect()
}

fn assert_knn_matches_brute_force(points: &[Vec3], queries: &[Vec3], radius: Option<f32>) {
    let tree = KdTree::build(points).unwrap();
    for k in 1..=8 {
        let (index, distance) = tree.knn_batch(queries, k, radius).unwrap();
        let (want_index, want_distance) = brute_force_knn(points, queries, k, radius);
        assert_eq!(index, want_index, "k {k} radius {radius:?}");
        assert_eq!(distance, want_distance, "k {k} radius {radius:?}");
    }
}

#[test]
fn knn_matches_brute_force_on_random_points() {
    let points = random_points(3000, 1.0, 1);
    let queries = random_points(300, 1.3, 2);
    assert_knn_matches_brute_force(&points, &queries, None);
    assert_knn_matches_brute_force(&points, &queries, Some(0.12));
}

#[test]
fn knn_matches_brute_force_on_clustered_points_with_duplicates() {
    let points = clustered_points(2000, 3);
    // Queries on the same grid hit exact duplicates and exact ties.
    let mut queries = clustered_points(200, 4);
    queries.extend(random_points(100, 1.2, 5));
    assert_knn_matches_brute_force(&points, &queries, None);
    assert_knn_matches_brute_force(&points, &queries, Some(0.1));
    assert_knn_matches_brute_force(&points, &queries, Some(0.0));
}

#[test]
fn knn_on_body_vertices_near_the_surface() {
    let mesh = testing::body_like_mesh();
    let queries = testing::points_near_surface(&mesh, 300, 0.15, 6);
    assert_knn_matches_brute_force(&mesh.positions, &queries, Some(0.05));
}

#[test]
fn knn_batch_into_checks_its_buffers_and_rebuild_matches_build() {
    let points = random_points(500, 1.0, 7);
    let queries = random_points(50, 1.0, 8);
    let mut tree = KdTree::build(&random_points(100, 1.0, 9)).unwrap();
    tree.rebuild(&points).unwrap();
    let fresh = KdTree::build(&points).unwrap();
    assert_eq!(
        tree.knn_batch(&queries, 3, None).unwrap(),
        fresh.knn_batch(&queries, 3, None).unwrap()
    );
    let mut index = vec![0u32; 149];
    let mut distance = vec![0f32; 150];
    assert!(tree
        .knn_batch_into(&queries, 3, None, &mut index, &mut distance)
        .is_err());
    // A failed rebuild leaves the tree as it was.
    assert!(tree.rebuild(&[[f32::INFINITY, 0.0, 0.0]]).is_err());
    assert_eq!(tree.len(), 500);
    let (index, distance) = tree.knn_batch(&queries, 0, None).unwrap();
    assert!(index.is_empty() && distance.is_empty());
}

#[test]
fn knn_far_slots_and_bad_input() {
    let tree = KdTree::build(&[[0.0; 3], [1.0, 0.0, 0.0]]).unwrap();
    let (index, distance) = tree.knn_batch(&[[10.0, 0.0, 0.0]], 2, Some(1.0)).unwrap();
    assert_eq!(index, [FAR_INDEX, FAR_INDEX]);
    assert_eq!(distance, [FAR_DISTANCE, FAR_DISTANCE]);
    assert!(matches!(KdTree::build(&[]), Err(GeometryError::Invalid(_))));
    assert!(matches!(
        KdTree::build(&[[0.0, f32::NAN, 0.0]]),
        Err(GeometryError::NonFiniteVertex { index: 0, .. })
    ));
    assert!(tree.knn_batch(&[[0.0; 3]], 1, Some(-0.5)).is_err());
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]

    #[test]
    fn knn_property_matches_brute_force(
        raw in prop::collection::vec((-4i8..=4, -4i8..=4, -4i8..=4), 1..150),
        queries in prop::collection::vec((-50i16..=50, -50i16..=50, -50i16..=50), 1..20),
        k in 1usize..=8,
        radius in prop::option::of(0.0f32..3.0),
    ) {
        // Small integer grids make duplicates and equal distances common.
        let points: Vec<Vec3> = raw.iter().map(|&(x, y, z)| [x as f32, y as f32, z as f32]).collect();
        let queries: Vec<Vec3> = queries
            .iter()
            .map(|&(x, y, z)| [x as f32 / 10.0, y as f32 / 10.0, z as f32 / 10.0])
            .collect();
        let tree = KdTree::build(&points).unwrap();
        let got = tree.knn_batch(&queries, k, radius).unwrap();
        prop_assert_eq!(got, brute_force_knn(&points, &queries, k, radius));
    }
}

fn two_overlapping_boxes() -> TriMesh {
    testing::merge(&[
        testing::box_mesh([0.0, 0.0, 0.0], [2.0, 1.0, 1.0]),
        testing::box_mesh([1.0, 0.25, 0.25], [3.0, 1.5, 1.25]),
    ])
}

/// A thin box pushed right through a bigger one: its long faces cross the big box with
/// all their corners outside it.
fn box_through_box() -> TriMesh {
    testing::merge(&[
        testing::box_mesh([0.0, 0.0, 0.0], [2.0, 2.0, 2.0]),
        testing::box_mesh([-1.0, 0.5, 0.5], [3.0, 1.5, 1.5]),
    ])
}

#[test]
fn closest_point_matches_brute_force() {
    for (mesh, band, seed) in [
        (testing::body_like_mesh(), 0.15, 10),
        (testing::icosphere(3), 0.5, 11),
        (two_overlapping_boxes(), 0.5, 12),
    ] {
        let bvh = Bvh::build(&mesh).unwrap();
        let queries = testing::points_near_surface(&mesh, 150, band, seed);
        for q in queries {
            let got = bvh.closest_point(q).unwrap();
            let (_, want) = testing::brute_force_closest(&mesh, q);
            assert_eq!(got.distance_squared, want.distance_squared, "query {q:?}");
            // The reported triangle, weights and point describe the same closest point.
            let [a, b, c] = mesh.triangle_vertices(got.triangle as usize);
            let w = got.barycentric;
            let rebuilt = vec3::add(
                vec3::add(vec3::scale(a, w[0]), vec3::scale(b, w[1])),
                vec3::scale(c, w[2]),
            );
            assert!(vec3::distance_squared(rebuilt, got.point) < 1e-10);
            assert!((w.iter().sum::<f32>() - 1.0).abs() < 1e-5);
        }
    }
}

#[test]
fn closest_points_honour_the_maximum_distance() {
    let mesh = testing::icosphere(2);
    let bvh = Bvh::build(&mesh).unwrap();
    let queries = [[0.0, 0.0, 1.5], [0.0, 0.0, 1.05], [f32::NAN, 0.0, 0.0]];
    let found = bvh.closest_points(&queries, Some(0.2)).unwrap();
    assert!(found[0].is_none());
    assert!(found[1].is_some());
    assert!(found[2].is_none());
    assert!(bvh.closest_points(&queries, Some(-1.0)).is_err());
    // Inclusive: a bound equal to the distance still finds the point.
    let exact = bvh.closest_point([0.0, 0.0, 1.05]).unwrap();
    let at_bound = bvh.closest_point_within([0.0, 0.0, 1.05], exact.distance_squared.sqrt());
    assert!(at_bound.is_some());
}

/// Largest distance between the unit sphere and a mesh inscribed in it: how far the mesh
/// surface can sit inside the analytic one.
fn chord_error(mesh: &TriMesh) -> f32 {
    (0..mesh.triangles.len())
        .map(|t| {
            let [a, b, c] = mesh.triangle_vertices(t);
            let centroid = vec3::scale(vec3::add(vec3::add(a, b), c), 1.0 / 3.0);
            let inward = avatargen_geometry::bvh::closest_on_triangle([0.0; 3], [a, b, c]);
            1.0 - inward.distance_squared.sqrt().min(vec3::norm(centroid))
        })
        .fold(0.0, f32::max)
}

#[test]
fn signed_distance_of_a_sphere_matches_the_analytic_one() {
    let mesh = testing::icosphere(4);
    let tolerance = chord_error(&mesh) + 1e-5;
    let bvh = Bvh::build(&mesh).unwrap();
    let mut rng = Rng::new(13);
    let queries: Vec<Vec3> = (0..400).map(|_| rng.in_ball(1.6)).collect();
    for method in METHODS {
        let options = SignedDistanceOptions {
            method,
            ..Default::default()
        };
        let got = bvh.signed_distances(&queries, &options).unwrap();
        for (q, d) in queries.iter().zip(got) {
            let analytic = vec3::norm(*q) - 1.0;
            assert!(
                (d - analytic).abs() <= tolerance,
                "{method:?} at {q:?}: {d} vs {analytic} (tolerance {tolerance})"
            );
        }
    }
}

fn analytic_box_distance(q: Vec3, lo: Vec3, hi: Vec3) -> f32 {
    let centre = vec3::scale(vec3::add(lo, hi), 0.5);
    let half = vec3::scale(vec3::sub(hi, lo), 0.5);
    let d = [0, 1, 2].map(|a| (q[a] - centre[a]).abs() - half[a]);
    let outside = vec3::norm(d.map(|x| x.max(0.0)));
    let inside = d[0].max(d[1]).max(d[2]).min(0.0);
    outside + inside
}

#[test]
fn signed_distance_of_a_box_matches_the_analytic_one() {
    let (lo, hi) = ([-1.0, -0.5, -0.25], [1.0, 0.5, 0.25]);
    let bvh = Bvh::build(&testing::box_mesh(lo, hi)).unwrap();
    let queries = random_points(500, 1.5, 14);
    for method in METHODS {
        for q in &queries {
            let d = bvh.signed_distance(*q, method);
            let analytic = analytic_box_distance(*q, lo, hi);
            assert!(
                (d - analytic).abs() < 1e-5,
                "{method:?} at {q:?}: {d} vs {analytic}"
            );
        }
    }
}

/// Sign disagreements with the exact winding number (inside when it is at least 1/2),
/// leaving out points too close to the surface or to w = 1/2 for the sign to be defined.
fn sign_errors(mesh: &TriMesh, queries: &[Vec3], method: SignMethod) -> usize {
    let bvh = Bvh::build(mesh).unwrap();
    let options = SignedDistanceOptions {
        method,
        ..Default::default()
    };
    let got = bvh.signed_distances(queries, &options).unwrap();
    queries
        .iter()
        .zip(got)
        .filter(|(q, d)| {
            let w = testing::brute_force_winding_number(mesh, **q);
            d.abs() > 1e-4 && (w - 0.5).abs() > 0.05 && ((*d < 0.0) != (w >= 0.5))
        })
        .count()
}

#[test]
fn winding_number_and_hybrid_signs_are_right_on_overlapping_boxes() {
    for mesh in [two_overlapping_boxes(), box_through_box()] {
        let (lo, hi) = mesh.bounds();
        let mut rng = Rng::new(15);
        let mut queries: Vec<Vec3> = (0..600)
            .map(|_| [0, 1, 2].map(|a| rng.range(lo[a] - 0.3, hi[a] + 0.3)))
            .collect();
        // Points inside the overlap of the two boxes.
        queries.extend((0..200).map(|_| {
            [
                rng.range(1.0, 2.0),
                rng.range(0.5, 1.0),
                rng.range(0.5, 1.0),
            ]
        }));
        assert_eq!(sign_errors(&mesh, &queries, SignMethod::WindingNumber), 0);
        assert_eq!(sign_errors(&mesh, &queries, SignMethod::Hybrid), 0);
        // The failure mode the pseudo-normal is documented to have: points inside one
        // box, closest to a face of the other box buried in it.
        assert!(sign_errors(&mesh, &queries, SignMethod::PseudoNormal) > 0);
    }
}

#[test]
fn hybrid_sign_is_right_on_the_self_intersecting_body() {
    let mesh = testing::body_like_mesh();
    let queries = testing::points_near_surface(&mesh, 400, 0.15, 16);
    assert_eq!(sign_errors(&mesh, &queries, SignMethod::Hybrid), 0);
    assert_eq!(sign_errors(&mesh, &queries, SignMethod::WindingNumber), 0);
}

#[test]
fn all_signs_agree_on_an_embedded_closed_mesh() {
    let mesh = testing::ellipsoid([0.1, 0.2, 0.3], [0.5, 1.0, 0.3], 3);
    let queries = testing::points_near_surface(&mesh, 300, 0.3, 17);
    for method in METHODS {
        assert_eq!(sign_errors(&mesh, &queries, method), 0, "{method:?}");
    }
}

#[test]
fn fast_winding_number_is_close_to_the_exact_sum() {
    let mesh = testing::body_like_mesh();
    let bvh = Bvh::build(&mesh).unwrap();
    let queries = testing::points_near_surface(&mesh, 200, 0.15, 18);
    for q in queries {
        let exact = testing::brute_force_winding_number(&mesh, q);
        let fast = bvh.winding_number_with_beta(q, DEFAULT_BETA) as f64;
        let near_exact = bvh.winding_number_with_beta(q, f32::INFINITY) as f64;
        assert!((fast - exact).abs() < 0.1, "{q:?}: {fast} vs {exact}");
        assert!(
            (near_exact - exact).abs() < 1e-3,
            "{q:?}: {near_exact} vs {exact}"
        );
    }
}

#[test]
fn truncated_signed_distance_keeps_the_sign_of_far_points() {
    let bvh = Bvh::build(&testing::box_mesh([-1.0; 3], [1.0; 3])).unwrap();
    let options = SignedDistanceOptions {
        max_distance: Some(0.1),
        ..Default::default()
    };
    let got = bvh
        .signed_distances(&[[0.0; 3], [3.0, 0.0, 0.0], [0.95, 0.0, 0.0]], &options)
        .unwrap();
    assert_eq!(got[0], -0.1);
    assert_eq!(got[1], 0.1);
    assert!((got[2] + 0.05).abs() < 1e-6);
    assert!(bvh
        .signed_distance([f32::NAN; 3], SignMethod::Hybrid)
        .is_nan());
    let bad = SignedDistanceOptions {
        beta: 0.0,
        ..Default::default()
    };
    assert!(bvh.signed_distances(&[[0.0; 3]], &bad).is_err());
}

#[test]
fn open_meshes_fall_back_gracefully() {
    // A box missing its top: no sign method is exact, but the winding number based ones
    // still call the middle of the box inside and points well away outside.
    let mut mesh = testing::box_mesh([-1.0; 3], [1.0; 3]);
    mesh.triangles
        .retain(|t| !(t.contains(&2) && t.contains(&7)));
    let bvh = Bvh::build(&mesh).unwrap();
    assert!(!bvh.topology().is_closed_manifold());
    for method in [SignMethod::WindingNumber, SignMethod::Hybrid] {
        assert!(bvh.signed_distance([0.0, -0.5, 0.0], method) < 0.0);
        assert!(bvh.signed_distance([0.0, -3.0, 0.0], method) > 0.0);
    }
}

#[test]
fn ray_hits_match_planes_spheres_and_brute_force() {
    let cube = testing::box_mesh([-1.0; 3], [1.0; 3]);
    let bvh = Bvh::build(&cube).unwrap();
    let hit = bvh
        .first_hit(&Ray {
            origin: [0.3, -0.2, 5.0],
            direction: [0.0, 0.0, -2.0],
            t_min: 0.0,
            t_max: f32::INFINITY,
        })
        .unwrap();
    assert!((hit.t - 2.0).abs() < 1e-6);
    let [a, b, c] = cube.triangle_vertices(hit.triangle as usize);
    assert!(a[2] == 1.0 && b[2] == 1.0 && c[2] == 1.0);
    // From inside the first hit is the far wall; a short range misses it.
    let inside = Ray {
        origin: [0.0; 3],
        direction: [1.0, 0.0, 0.0],
        t_min: 0.0,
        t_max: 0.5,
    };
    assert!(bvh.first_hit(&inside).is_none());

    let sphere = testing::icosphere(4);
    let tolerance = chord_error(&sphere) + 1e-5;
    let bvh = Bvh::build(&sphere).unwrap();
    let mut rng = Rng::new(19);
    let rays: Vec<Ray> = (0..300)
        .map(|_| {
            let origin = vec3::add([0.0, 0.0, 3.0], rng.in_ball(0.5));
            let target = rng.in_ball(1.2);
            Ray {
                origin,
                direction: vec3::sub(target, origin),
                t_min: 0.0,
                t_max: 10.0,
            }
        })
        .collect();
    for (ray, hit) in rays.iter().zip(bvh.first_hits(&rays)) {
        let want = testing::brute_force_first_hit(&sphere, ray);
        assert_eq!(hit.map(|h| h.t), want.map(|w| w.0), "ray {ray:?}");
        if let Some(hit) = hit {
            let point = vec3::add(ray.origin, vec3::scale(ray.direction, hit.t));
            assert!((vec3::norm(point) - 1.0).abs() <= tolerance);
        }
    }
    // Rays along a shared edge or through a shared corner of the cube do not leak.
    let bvh = Bvh::build(&cube).unwrap();
    for origin in [[0.0, 0.0, 5.0], [1.0, 1.0, 5.0], [1.0, 0.0, 5.0]] {
        let ray = Ray {
            origin,
            direction: [0.0, 0.0, -1.0],
            t_min: 0.0,
            t_max: f32::INFINITY,
        };
        let hit = bvh.first_hit(&ray).expect("edge ray hits");
        assert!((hit.t - 4.0).abs() < 1e-6);
    }
}

#[test]
fn bvh_rejects_bad_input_and_rebuilds_poses() {
    assert!(Bvh::build(&TriMesh::default()).is_err());
    let mut nan = testing::icosphere(1);
    nan.positions[3][1] = f32::NAN;
    assert!(matches!(
        Bvh::build(&nan),
        Err(GeometryError::NonFiniteVertex { index: 3, .. })
    ));
    let sphere = testing::icosphere(2);
    let topology = Arc::new(MeshTopology::new(&sphere).unwrap());
    assert!(topology.is_closed_manifold());
    let other = testing::icosphere(1);
    assert!(Bvh::build_with_topology(&other, topology.clone()).is_err());
    // A new pose of the same mesh: rebuilding in place equals building afresh.
    let mut bvh = Bvh::build_with_topology(&sphere, topology.clone()).unwrap();
    let mut moved = sphere.clone();
    for p in &mut moved.positions {
        *p = [p[0] * 2.0, p[1] + 1.0, p[2]];
    }
    bvh.rebuild(&moved).unwrap();
    let fresh = Bvh::build(&moved).unwrap();
    for q in random_points(50, 2.0, 20) {
        assert_eq!(
            bvh.signed_distance(q, SignMethod::Hybrid),
            fresh.signed_distance(q, SignMethod::Hybrid)
        );
    }
    assert!(bvh.rebuild(&nan).is_err());
}

/// Queries in the order a renderer asks them: samples marching along rays through a
/// point cloud, plus exact grid points (duplicates and equidistant neighbours).
fn ray_ordered_queries(count: usize, seed: u64) -> Vec<Vec3> {
    let mut rng = Rng::new(seed);
    let mut queries = Vec::with_capacity(count);
    while queries.len() < count {
        let origin = vec3::add([0.0, 0.0, 3.0], rng.in_ball(0.5));
        let target = rng.in_ball(1.0);
        for step in 0..24 {
            let t = step as f32 / 16.0;
            queries.push(vec3::add(origin, vec3::scale(vec3::sub(target, origin), t)));
        }
        // A run of grid points: many queries tie between several points.
        let corner = [0, 1, 2].map(|_| (rng.range(-1.0, 1.0) * 10.0).round() / 10.0);
        for step in 0..8 {
            queries.push([corner[0] + step as f32 * 0.05, corner[1], corner[2]]);
        }
    }
    queries.truncate(count);
    queries
}

#[test]
fn batched_knn_with_warm_starts_equals_single_queries_and_brute_force() {
    for (points, seed) in [
        (random_points(2000, 1.0, 30), 31),
        (clustered_points(2000, 32), 33),
    ] {
        let tree = KdTree::build(&points).unwrap();
        let queries = ray_ordered_queries(600, seed);
        for k in [1, 2, 4, 8] {
            for radius in [None, Some(0.15), Some(0.0)] {
                let (index, distance) = tree.knn_batch(&queries, k, radius).unwrap();
                let (want_index, want_distance) = brute_force_knn(&points, &queries, k, radius);
                assert_eq!(index, want_index, "k {k} radius {radius:?}");
                assert_eq!(distance, want_distance, "k {k} radius {radius:?}");
                for (row, &q) in queries.iter().enumerate().step_by(7) {
                    let mut one_index = vec![0; k];
                    let mut one_distance = vec![0.0; k];
                    tree.knn(q, radius, &mut one_index, &mut one_distance)
                        .unwrap();
                    assert_eq!(one_index, index[row * k..(row + 1) * k]);
                }
            }
        }
        if let Some(&q) = queries.first() {
            assert_eq!(
                tree.nearest(q).0,
                tree.knn_batch(&[q], 1, None).unwrap().0[0]
            );
        }
    }
}

#[test]
fn batched_closest_points_equal_single_queries_and_the_first_closest_triangle() {
    for (mesh, band, seed) in [
        (testing::body_like_mesh(), 0.15, 34),
        (testing::icosphere(2), 0.5, 35),
        (two_overlapping_boxes(), 0.5, 36),
    ] {
        let bvh = Bvh::build(&mesh).unwrap();
        let mut queries = testing::points_near_surface(&mesh, 300, band, seed);
        // Grid points near the boxes' edges and corners are equally close to several
        // triangles: the tie rule must hold in batches too.
        queries.extend(ray_ordered_queries(200, seed + 100));
        for max_distance in [None, Some(0.05)] {
            let batched = bvh.closest_points(&queries, max_distance).unwrap();
            for (q, got) in queries.iter().zip(&batched) {
                let single = bvh.closest_point_within(*q, max_distance.unwrap_or(f32::INFINITY));
                assert_eq!(*got, single, "query {q:?}");
                let (triangle, want) = testing::brute_force_closest(&mesh, *q);
                match got {
                    Some(got) => {
                        assert_eq!(got.distance_squared, want.distance_squared, "{q:?}");
                        assert_eq!(got.triangle, triangle, "query {q:?}");
                    }
                    None => assert!(want.distance_squared.sqrt() > max_distance.unwrap()),
                }
            }
        }
        for method in METHODS {
            let options = SignedDistanceOptions {
                method,
                ..Default::default()
            };
            let batched = bvh.signed_distances(&queries, &options).unwrap();
            let with_points = bvh.signed_closest_points(&queries, &options).unwrap();
            for ((q, d), both) in queries.iter().zip(&batched).zip(&with_points) {
                let single = bvh.signed_distance(*q, method);
                assert_eq!(d.to_bits(), single.to_bits(), "{method:?} at {q:?}");
                assert_eq!(both.signed_distance.to_bits(), single.to_bits());
                assert_eq!(both.closest, bvh.closest_point(*q));
            }
        }
    }
}
