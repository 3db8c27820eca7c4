//! `avatargen bench geometry`: throughput of the geometry engine's spatial queries (k-d
//! tree k-NN, BVH signed distance) beside brute forces written with tch on the CPU, in
//! one run on one machine, on the geometry crate's body-like test mesh (16 overlapping
//! ellipsoids, 10 272 vertices, 20 480 triangles, 1.7 m, closed and self-intersecting) with
//! query points uniform within 15 cm of its surface.
//!
//! The tch brute forces are the exact answers by exhaustive search: `cdist` + `topk` over
//! every vertex for k-NN, and for the signed distance the point-triangle distance to every
//! triangle plus the sign of the full winding-number sum, in chunks of queries. They run
//! on a subset (they are thousands of times slower) and are rated per query; the same run
//! checks that our answers agree with theirs on that subset.

use std::time::Instant;

use anyhow::{ensure, Context, Result};
use avatargen_geometry::bvh::{testing, Bvh, MeshTopology, SignMethod, SignedDistanceOptions};
use avatargen_geometry::kdtree::KdTree;
use avatargen_geometry::vec3::Vec3;
use avatargen_geometry::TriMesh;
use tch::{Device, Kind, Tensor};

/// One line of the report.
#[derive(Debug, Clone, PartialEq)]
pub struct BenchRow {
    pub name: String,
    /// Queries (or builds, for the build rows) per second.
    pub queries_per_second: f64,
    pub note: String,
}

/// Distance band of the query points around the surface, metres.
const BAND: f32 = 0.15;
/// Queries the tch k-NN brute force is timed on.
const TCH_KNN_QUERIES: usize = 4096;
/// Queries the tch signed-distance brute force is timed on.
const TCH_SDF_QUERIES: usize = 256;
/// Queries per tch chunk for the signed distance: (chunk, triangles, 3) temporaries.
const TCH_SDF_CHUNK: usize = 16;
/// Repetitions of each timing; the fastest counts (the least disturbed by other work).
const REPEATS: usize = 3;

/// Runs every benchmark with `points` query points (at least 1000) and returns the rows
/// in report order.
pub fn run(points: usize) -> Result<Vec<BenchRow>> {
    ensure!(
        points >= 1000,
        "geometry benchmark needs at least 1000 query points, got {points}"
    );
    let mesh = testing::body_like_mesh();
    let queries = testing::points_near_surface(&mesh, points, BAND, 1);
    let topology = std::sync::Arc::new(MeshTopology::new(&mesh)?);
    let mut rows = Vec::new();

    let build_seconds = fastest(|| KdTree::build(&mesh.positions).map(drop))?;
    rows.push(build_row(
        "k-d tree build",
        build_seconds,
        mesh.positions.len(),
        "vertices",
    ));
    let build_seconds = fastest(|| Bvh::build_with_topology(&mesh, topology.clone()).map(drop))?;
    rows.push(build_row(
        "BVH build",
        build_seconds,
        mesh.triangles.len(),
        "triangles",
    ));

    let tree = KdTree::build(&mesh.positions)?;
    for k in [1usize, 4] {
        let ours = fastest(|| tree.knn_batch(&queries, k, None).map(drop))?;
        let ours_rate = queries.len() as f64 / ours;
        let subset = &queries[..TCH_KNN_QUERIES.min(queries.len())];
        let (tch_seconds, agreement) = tch_knn(&mesh.positions, subset, k, &tree)?;
        let tch_rate = subset.len() as f64 / tch_seconds;
        rows.push(BenchRow {
            name: format!("k-NN k={k}, k-d tree"),
            queries_per_second: ours_rate,
            note: format!(
                "{:.0}x the tch brute force; {agreement}",
                ours_rate / tch_rate
            ),
        });
        rows.push(BenchRow {
            name: format!("k-NN k={k}, tch cdist + topk"),
            queries_per_second: tch_rate,
            note: format!(
                "CPU, {} threads, {} queries",
                tch::get_num_threads(),
                subset.len()
            ),
        });
    }

    let bvh = Bvh::build_with_topology(&mesh, topology.clone())?;
    let subset = &queries[..TCH_SDF_QUERIES.min(queries.len())];
    let (tch_seconds, reference) = tch_signed_distance(&mesh, subset)?;
    let tch_rate = subset.len() as f64 / tch_seconds;
    for (name, method) in [
        (
            "signed distance, BVH, hybrid sign (default)",
            SignMethod::Hybrid,
        ),
        (
            "signed distance, BVH, pseudo-normal sign",
            SignMethod::PseudoNormal,
        ),
        (
            "signed distance, BVH, winding-number sign",
            SignMethod::WindingNumber,
        ),
    ] {
        let options = SignedDistanceOptions {
            method,
            ..SignedDistanceOptions::default()
        };
        // A fresh hierarchy per timing: the hybrid computes its per-triangle sheet values
        // on first use, which a renderer that rebuilds per pose pays every time.
        let ours = fastest(|| {
            let fresh = Bvh::build_with_topology(&mesh, topology.clone())?;
            fresh.signed_distances(&queries, &options).map(drop)
        })?;
        let ours_rate = queries.len() as f64 / ours;
        let got = bvh.signed_distances(subset, &options)?;
        rows.push(BenchRow {
            name: name.to_string(),
            queries_per_second: ours_rate,
            note: format!(
                "{:.0}x the tch brute force, build included; {}",
                ours_rate / tch_rate,
                sdf_agreement(&got, &reference)
            ),
        });
    }
    rows.push(BenchRow {
        name: "signed distance, tch brute force".into(),
        queries_per_second: tch_rate,
        note: format!(
            "CPU, every triangle: point-triangle distance + winding-number sign, {} queries",
            subset.len()
        ),
    });
    Ok(rows)
}

/// The rows as an aligned table.
pub fn table(rows: &[BenchRow]) -> String {
    use std::fmt::Write;
    let width = rows
        .iter()
        .map(|r| r.name.len())
        .max()
        .unwrap_or(10)
        .max(10);
    let mut out = format!("{:<width$}  {:>14}  note\n", "benchmark", "per second");
    for row in rows {
        let _ = writeln!(
            out,
            "{:<width$}  {:>14}  {}",
            row.name,
            human_rate(row.queries_per_second),
            row.note
        );
    }
    out
}

fn human_rate(rate: f64) -> String {
    if rate >= 1e6 {
        format!("{:.2} M", rate / 1e6)
    } else if rate >= 1e3 {
        format!("{:.1} k", rate / 1e3)
    } else {
        format!("{rate:.1}")
    }
}

fn build_row(what: &str, seconds: f64, items: usize, unit: &str) -> BenchRow {
    BenchRow {
        name: format!("{what} ({items} {unit})"),
        queries_per_second: 1.0 / seconds,
        note: format!("{:.3} ms per build", seconds * 1e3),
    }
}

/// Wall-clock seconds of the fastest of [`REPEATS`] runs (after one warm-up run).
fn fastest<E>(mut work: impl FnMut() -> std::result::Result<(), E>) -> Result<f64>
where
    E: std::error::Error + Send + Sync + 'static,
{
    work()?;
    let mut best = f64::INFINITY;
    for _ in 0..REPEATS {
        let start = Instant::now();
        work()?;
        best = best.min(start.elapsed().as_secs_f64());
    }
    Ok(best)
}

fn points_tensor(points: &[Vec3]) -> Result<Tensor> {
    let flat: Vec<f32> = points.iter().flatten().copied().collect();
    Ok(Tensor::f_from_slice(&flat)?.f_view([points.len() as i64, 3])?)
}

/// Seconds for the tch k-NN of `queries` and how its distances compare with the tree's.
fn tch_knn(vertices: &[Vec3], queries: &[Vec3], k: usize, tree: &KdTree) -> Result<(f64, String)> {
    let _guard = tch::no_grad_guard();
    let v = points_tensor(vertices)?;
    let q = points_tensor(queries)?;
    let mut best = f64::INFINITY;
    let mut distances = Tensor::zeros([0], (Kind::Float, Device::Cpu));
    for _ in 0..REPEATS {
        let start = Instant::now();
        let d = Tensor::cdist(&q, &v, 2.0, None);
        let (values, _indices) = d.topk(k as i64, 1, false, true);
        distances = values;
        best = best.min(start.elapsed().as_secs_f64());
    }
    let theirs = Vec::<f32>::try_from(distances.reshape([-1])).context("tch k-NN distances")?;
    let (_, ours) = tree.knn_batch(queries, k, None)?;
    // cdist's matrix-product form loses a little precision: compare distances, not
    // indices (equal distances may come in either order).
    let matching = ours
        .iter()
        .zip(&theirs)
        .filter(|(d2, d)| (d2.sqrt() - **d).abs() <= 1e-4)
        .count();
    Ok((
        best,
        format!("distances agree on {matching}/{}", ours.len()),
    ))
}

/// Exact signed distances of `queries` by brute force with tch, and the seconds it took.
fn tch_signed_distance(mesh: &TriMesh, queries: &[Vec3]) -> Result<(f64, Vec<f32>)> {
    let _guard = tch::no_grad_guard();
    let corner = |k: usize| -> Result<Tensor> {
        let points: Vec<Vec3> = mesh
            .triangles
            .iter()
            .map(|t| mesh.positions[t[k] as usize])
            .collect();
        Ok(points_tensor(&points)?.unsqueeze(0))
    };
    let (a, b, c) = (corner(0)?, corner(1)?, corner(2)?);
    let start = Instant::now();
    let mut values = Vec::with_capacity(queries.len());
    for chunk in queries.chunks(TCH_SDF_CHUNK) {
        let q = points_tensor(chunk)?.unsqueeze(1);
        let distance = point_triangle_distance_squared(&q, &a, &b, &c)
            .amin(1, false)
            .sqrt();
        let inside = winding_number(&q, &a, &b, &c).ge(0.5);
        let signed = distance.where_self(&inside.logical_not(), &(-&distance));
        values.extend(Vec::<f32>::try_from(signed).context("tch signed distances")?);
    }
    Ok((start.elapsed().as_secs_f64(), values))
}

fn dot(u: &Tensor, v: &Tensor) -> Tensor {
    (u * v).sum_dim_intlist(-1, false, Kind::Float)
}

/// Squared distance from each query (Q, 1, 3) to each triangle (1, T, 3): to its plane
/// where the projection falls inside, else to the nearest of its three edges.
fn point_triangle_distance_squared(q: &Tensor, a: &Tensor, b: &Tensor, c: &Tensor) -> Tensor {
    let (ab, ac) = (b - a, c - a);
    let normal = ab.cross(&ac, -1);
    let normal_squared = dot(&normal, &normal);
    let ap = q - a;
    let weight_c = dot(&ab.cross(&ap, -1), &normal) / &normal_squared;
    let weight_b = dot(&ap.cross(&ac, -1), &normal) / &normal_squared;
    let weight_a: Tensor = 1.0 - &weight_b - &weight_c;
    let inside = weight_a
        .ge(0.0)
        .logical_and(&weight_b.ge(0.0))
        .logical_and(&weight_c.ge(0.0));
    let plane = dot(&ap, &normal).square() / &normal_squared;
    let edges = segment_distance_squared(q, a, b)
        .minimum(&segment_distance_squared(q, b, c))
        .minimum(&segment_distance_squared(q, c, a));
    plane.where_self(&inside, &edges)
}

fn segment_distance_squared(q: &Tensor, from: &Tensor, to: &Tensor) -> Tensor {
    let along = to - from;
    let t = (dot(&(q - from), &along) / dot(&along, &along)).clamp(0.0, 1.0);
    let nearest = from + along * t.unsqueeze(-1);
    let offset = q - nearest;
    dot(&offset, &offset)
}

/// Generalised winding number of each query over all triangles (Van Oosterom-Strackee).
fn winding_number(q: &Tensor, a: &Tensor, b: &Tensor, c: &Tensor) -> Tensor {
    let (va, vb, vc) = (a - q, b - q, c - q);
    let length = |v: &Tensor| dot(v, v).sqrt();
    let (la, lb, lc) = (length(&va), length(&vb), length(&vc));
    let det = dot(&va, &vb.cross(&vc, -1));
    let denominator =
        &la * &lb * &lc + dot(&va, &vb) * &lc + dot(&vb, &vc) * &la + dot(&vc, &va) * &lb;
    det.atan2(&denominator)
        .sum_dim_intlist(-1, false, Kind::Float)
        / (2.0 * std::f64::consts::PI)
}

/// How our signed distances compare with the brute force's.
fn sdf_agreement(ours: &[f32], reference: &[f32]) -> String {
    let signs = ours
        .iter()
        .zip(reference)
        .filter(|(a, b)| (**a < 0.0) == (**b < 0.0))
        .count();
    let worst = ours
        .iter()
        .zip(reference)
        .map(|(a, b)| (a.abs() - b.abs()).abs())
        .fold(0.0f32, f32::max);
    format!(
        "signs agree on {signs}/{}, |distance| within {worst:.1e} m",
        ours.len()
    )
}
