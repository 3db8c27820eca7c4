#[path = "../src/bench_geometry.rs"]
mod bench_geometry;
#[test]
fn bench_geometry_runs() {
    let rows = bench_geometry::run(20_000).unwrap();
    bench_geometry::print_table(&rows);
}
