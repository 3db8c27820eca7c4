//! Spatial query benchmarks on a body-sized, self-intersecting test mesh (10 272
//! vertices, 20 480 triangles, 1.7 m): build times of the k-d tree and the BVH, k-NN and
//! signed-distance throughput for points within 15 cm of the surface, and plain-Rust brute
//! forces on a small subset for scale.
//!
//! `cargo bench -p avatargen-geometry` (throughputs are printed as elements per second).

use std::hint::black_box;
use std::sync::Arc;
use std::time::Duration;

use avatargen_geometry::bvh::{testing, Bvh, MeshTopology, SignMethod, SignedDistanceOptions};
use avatargen_geometry::kdtree::{brute_force_knn, KdTree};
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};

/// k-NN queries per measured iteration: enough to spread over the rayon pool.
const QUERIES: usize = 100_000;
/// Surface (closest point, signed distance) queries per measured iteration; a 64^2
/// training step asks about 200k per body.
const SURFACE_QUERIES: usize = 50_000;
/// Queries for the brute forces, which are thousands of times slower.
const BRUTE_FORCE_QUERIES: usize = 200;
/// Distance band of the sampled queries around the surface, metres.
const BAND: f32 = 0.15;

fn configured() -> Criterion {
    Criterion::default()
        .sample_size(10)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(3))
}

fn builds(c: &mut Criterion) {
    let mesh = testing::body_like_mesh();
    let topology = Arc::new(MeshTopology::new(&mesh).expect("test mesh is valid"));
    let mut group = c.benchmark_group("build");
    group.bench_function("kdtree_10k_vertices", |b| {
        b.iter(|| KdTree::build(black_box(&mesh.positions)).expect("valid"))
    });
    let mut tree = KdTree::build(&mesh.positions).expect("valid");
    group.bench_function("kdtree_rebuild_10k_vertices", |b| {
        b.iter(|| tree.rebuild(black_box(&mesh.positions)).expect("valid"))
    });
    group.bench_function("bvh_20k_triangles_shared_topology", |b| {
        b.iter(|| Bvh::build_with_topology(black_box(&mesh), topology.clone()).expect("valid"))
    });
    let mut bvh = Bvh::build_with_topology(&mesh, topology.clone()).expect("valid");
    group.bench_function("bvh_rebuild_20k_triangles", |b| {
        b.iter(|| bvh.rebuild(black_box(&mesh)).expect("valid"))
    });
    group.bench_function("topology_once_per_mesh", |b| {
        b.iter(|| MeshTopology::new(black_box(&mesh)).expect("valid"))
    });
    group.finish();
}

fn nearest_vertices(c: &mut Criterion) {
    let mesh = testing::body_like_mesh();
    let tree = KdTree::build(&mesh.positions).expect("valid");
    let queries = testing::points_near_surface(&mesh, QUERIES, BAND, 1);
    let mut group = c.benchmark_group("knn");
    group.throughput(Throughput::Elements(QUERIES as u64));
    for k in [1, 4, 8] {
        group.bench_with_input(BenchmarkId::new("kdtree", k), &k, |b, &k| {
            b.iter(|| tree.knn_batch(black_box(&queries), k, None).expect("valid"))
        });
    }
    group.bench_function("kdtree_k4_radius_5cm", |b| {
        b.iter(|| {
            tree.knn_batch(black_box(&queries), 4, Some(0.05))
                .expect("valid")
        })
    });
    group.throughput(Throughput::Elements(BRUTE_FORCE_QUERIES as u64));
    let few = &queries[..BRUTE_FORCE_QUERIES];
    for k in [1, 4] {
        group.bench_with_input(BenchmarkId::new("brute_force", k), &k, |b, &k| {
            b.iter(|| brute_force_knn(&mesh.positions, black_box(few), k, None))
        });
    }
    group.finish();
}

fn surface_queries(c: &mut Criterion) {
    let mesh = testing::body_like_mesh();
    let bvh = Bvh::build(&mesh).expect("valid");
    let queries = testing::points_near_surface(&mesh, SURFACE_QUERIES, BAND, 2);
    let mut group = c.benchmark_group("surface");
    group.throughput(Throughput::Elements(SURFACE_QUERIES as u64));
    group.bench_function("closest_point", |b| {
        b.iter(|| {
            bvh.closest_points(black_box(&queries), None)
                .expect("valid")
        })
    });
    for (name, method) in [
        ("signed_distance_hybrid", SignMethod::Hybrid),
        ("signed_distance_pseudo_normal", SignMethod::PseudoNormal),
        ("signed_distance_winding_number", SignMethod::WindingNumber),
    ] {
        let options = SignedDistanceOptions {
            method,
            ..Default::default()
        };
        group.bench_function(name, |b| {
            b.iter(|| {
                bvh.signed_distances(black_box(&queries), &options)
                    .expect("valid")
            })
        });
    }
    // A fresh hierarchy per iteration: the hybrid's per-triangle sheet values are computed
    // on first use, and this is what a renderer that rebuilds per pose pays.
    let topology = bvh.topology().clone();
    group.bench_function("signed_distance_hybrid_including_rebuild", |b| {
        b.iter(|| {
            let fresh = Bvh::build_with_topology(&mesh, topology.clone()).expect("valid");
            fresh
                .signed_distances(black_box(&queries), &SignedDistanceOptions::default())
                .expect("valid")
        })
    });
    group.throughput(Throughput::Elements(BRUTE_FORCE_QUERIES as u64));
    let few = &queries[..BRUTE_FORCE_QUERIES];
    group.bench_function("brute_force_signed_distance", |b| {
        b.iter(|| {
            few.iter()
                .map(|&q| {
                    let (_, closest) = testing::brute_force_closest(&mesh, q);
                    let inside = testing::brute_force_winding_number(&mesh, q) >= 0.5;
                    let d = closest.distance_squared.sqrt();
                    if inside {
                        -d
                    } else {
                        d
                    }
                })
                .collect::<Vec<f32>>()
        })
    });
    group.finish();
}

criterion_group! {
    name = benches;
    config = configured();
    targets = builds, nearest_vertices, surface_queries
}
criterion_main!(benches);
