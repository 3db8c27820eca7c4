use avatargen_geometry::bvh::{testing, Bvh, SignMethod, SignedDistanceOptions};
use avatargen_geometry::kdtree::KdTree;
use std::time::Instant;
fn cpu() -> f64 {
    let s = std::fs::read_to_string("/proc/self/stat").unwrap();
    let f: Vec<&str> = s.rsplit(')').next().unwrap().split_whitespace().collect();
    (f[11].parse::<f64>().unwrap() + f[12].parse::<f64>().unwrap()) / 100.0
}
struct T(Instant, f64);
impl T {
    fn new() -> T {
        T(Instant::now(), cpu())
    }
    fn rate(&self, n: usize) -> String {
        let w = self.0.elapsed().as_secs_f64();
        let c = cpu() - self.1;
        format!(
            "wall {:.2} M/s, per cpu-s {:.2} M/s",
            n as f64 / w / 1e6,
            n as f64 / c / 1e6
        )
    }
}

fn main() {
    let mesh = testing::body_like_mesh();
    println!(
        "verts {} tris {} vol {} watertight {}",
        mesh.positions.len(),
        mesh.triangles.len(),
        mesh.signed_volume(),
        mesh.is_watertight()
    );
    let sphere = testing::icosphere(2);
    println!("sphere vol {}", sphere.signed_volume());
    for _ in 0..3 {
        let t = Instant::now();
        let tree = KdTree::build(&mesh.positions).unwrap();
        println!("kd build {:?}", t.elapsed());
        drop(tree);
    }
    let topo = std::sync::Arc::new(avatargen_geometry::bvh::MeshTopology::new(&mesh));
    let t = Instant::now();
    let topo2 = avatargen_geometry::bvh::MeshTopology::new(&mesh);
    println!(
        "topology {:?} closed {}",
        t.elapsed(),
        topo2.is_closed_manifold()
    );
    for _ in 0..3 {
        let t = Instant::now();
        let bvh = Bvh::build_with_topology(&mesh, topo.clone()).unwrap();
        println!("bvh build {:?}", t.elapsed());
        drop(bvh);
    }
    let tree = KdTree::build(&mesh.positions).unwrap();
    let bvh = Bvh::build_with_topology(&mesh, topo.clone()).unwrap();
    let n = 1_000_000;
    let pts = testing::points_near_surface(&mesh, n, 0.15, 7);
    for k in [1, 4, 8] {
        let t = T::new();
        let _ = tree.knn_batch(&pts, k, None).unwrap();
        println!("knn k={k}: {}", t.rate(n));
    }
    let t = T::new();
    let _ = tree.knn_batch(&pts, 4, Some(0.05)).unwrap();
    println!("knn k=4 r=5cm: {}", t.rate(n));
    let t = T::new();
    let _ = bvh.closest_points(&pts, None).unwrap();
    println!("closest: {}", t.rate(n));
    let t = T::new();
    let w = bvh.winding_numbers(&pts, 2.0);
    println!("winding b2: {}", t.rate(n));
    let t = T::new();
    let _ = bvh.winding_numbers(&pts, 1.0);
    println!("winding b1: {}", t.rate(n));
    let mut sds = vec![];
    for (name, method) in [
        ("pn", SignMethod::PseudoNormal),
        ("wn", SignMethod::WindingNumber),
        ("hy", SignMethod::Hybrid),
        ("hy2", SignMethod::Hybrid),
    ] {
        let o = SignedDistanceOptions {
            method,
            ..Default::default()
        };
        let t = T::new();
        let sd = bvh.signed_distances(&pts, &o).unwrap();
        println!("sdf {name}: {}", t.rate(n));
        sds.push(sd);
    }
    let inside_w: Vec<bool> = w.iter().map(|&x| x >= 0.5).collect();
    for (i, name) in ["pn", "wn", "hy"].iter().enumerate() {
        let wrong = sds[i]
            .iter()
            .zip(&inside_w)
            .filter(|(d, &ins)| (**d < 0.0) != ins)
            .count();
        println!("{name} disagree with wn: {wrong}");
    }
    // exact check on a subset
    let m = 2000;
    let mut wrong = [0; 3];
    let mut maxerr = 0f64;
    for (j, p) in pts[..m].iter().enumerate() {
        let exact = testing::brute_force_winding_number(&mesh, *p);
        maxerr = maxerr.max((exact - w[j] as f64).abs());
        for i in 0..3 {
            if (sds[i][j] < 0.0) != (exact >= 0.5) {
                wrong[i] += 1;
            }
        }
    }
    println!("exact subset {m}: wrong {:?} max wn err {maxerr}", wrong);
}
