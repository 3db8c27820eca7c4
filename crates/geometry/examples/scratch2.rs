use avatargen_geometry::bvh::testing;
use avatargen_geometry::kdtree::KdTree;
use avatargen_geometry::bvh::Bvh;
use std::sync::atomic::Ordering;
fn cpu_ns() -> u64 { std::fs::read_to_string("/proc/thread-self/schedstat").unwrap().split_whitespace().next().unwrap().parse().unwrap() }
fn best<F: FnMut()>(n: usize, mut f: F) -> f64 { let mut b = f64::MAX; for _ in 0..5 { let t = cpu_ns(); f(); b = b.min((cpu_ns() - t) as f64 / n as f64); } b }
fn main() {
    let mesh = testing::body_like_mesh();
    let tree = KdTree::build(&mesh.positions).unwrap();
    let bvh = Bvh::build(&mesh).unwrap();
    let n = 100_000;
    for band in [0.01f32, 0.05, 0.15] {
        let pts = testing::points_near_surface(&mesh, n, band, 7);
        for k in [1usize, 4] {

            let mut i = vec![0u32; k]; let mut d = vec![0f32; k];
            let ns = best(n, || for p in &pts { tree.knn(*p, None, &mut i, &mut d).unwrap(); });
            println!("kd band {band} k {k}: {:.0} cpu-ns/q", ns);
        }

        let ns = best(n, || for p in &pts { std::hint::black_box(bvh.closest_point(*p)); });
        println!("bvh band {band}: {:.0} cpu-ns/q", ns);
    }
    let pts = testing::points_near_surface(&mesh, 1000, 0.15, 9);
    let ns = best(1000, || { let mut s = 0f32; for q in &pts { let mut b = f32::INFINITY; for p in &mesh.positions { b = b.min(avatargen_geometry::vec3::distance_squared(*q, *p)); } s += b; } std::hint::black_box(s); });
    println!("brute min over 10k: {:.0} cpu-ns/q", ns);
}
