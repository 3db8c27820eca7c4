//! The device geometry backend (tensor operations) against the engine (k-d tree, BVH):
//! nearest-vertex skinning weights exactly, the grid body SDF and its signs within the
//! stated error on the self-intersecting default body in several poses, its gradient
//! against finite differences, and a generator render with either backend.
//!
//! The error bounds asserted here are those docs/architecture.md ("Geometry backends")
//! states, with a little room.

use avatargen::apps::cameras::portrait_camera;
use avatargen::config::Config;
use avatargen::model::canonical_mapping::NearestVertices;
use avatargen::model::device_geometry::{
    distance_chunk_rows, nearest_vertices, DeviceBody, GeometryBackend, GridSpec, SdfGrid, Skinning,
};
use avatargen::model::{BodyContext, GenerateOptions, LoadedGenerator, PosedBodies};
use avatargen_body::tensors::{tensor_to_points, tensor_to_vec_f32};
use avatargen_body::{BodyModel, BodyPose};
use avatargen_geometry::bvh::SignedDistanceOptions;
use avatargen_geometry::vec3::Vec3;
use tch::{Device, Kind, Tensor};

const POSES: [&str; 4] = ["walk", "squat", "t_pose", "wave"];

fn pose(name: &str) -> BodyPose {
    let mut pose = avatargen_body::assets::asset_pose(name).unwrap();
    pose.transl = [0.05, 0.02, -0.1];
    pose
}

fn posed(context: &BodyContext, name: &str) -> PosedBodies {
    let body = Tensor::from_slice(&pose(name).to_vector()).view([1, -1]);
    PosedBodies::new(context, &body).unwrap()
}

fn context() -> BodyContext {
    BodyContext::new(BodyModel::load_named("default").unwrap()).unwrap()
}

/// Samples where the renderer puts them: most near the surface (every `stride`-th
/// vertex moved by a seeded normal offset of `spread` metres per axis), the rest
/// uniform in the body's box grown by 0.15 m.
fn samples(bodies: &PosedBodies, seed: i64, stride: usize, spread: f64) -> Tensor {
    tch::manual_seed(seed);
    let near: Vec<Vec3> = bodies.vertices[0].iter().step_by(stride).copied().collect();
    let near = Tensor::from_slice(&near.concat()).view([-1, 3]);
    let near = &near + Tensor::randn(near.size(), (Kind::Float, Device::Cpu)) * spread;
    let (lo, hi) = bodies.bounds[0];
    let lo = Tensor::from_slice(&lo) - 0.15;
    let hi = Tensor::from_slice(&hi) + 0.15;
    let count = near.size()[0] / 4;
    let uniform = Tensor::rand([count, 3], (Kind::Float, Device::Cpu)) * (&hi - &lo) + &lo;
    Tensor::cat(&[near, uniform], 0)
}

#[test]
fn brute_force_nearest_vertices_match_the_k_d_tree_across_chunks() {
    let context = context();
    let vertices = context.model.v_template.size()[0];
    for (p, name) in ["walk", "squat"].iter().enumerate() {
        let bodies = posed(&context, name);
        // More samples than one chunk holds, so the chunking is crossed.
        let points = samples(&bodies, p as i64, 9, 0.05);
        assert!(points.size()[0] > distance_chunk_rows(vertices));
        let vertex_tensor = bodies.output.vertices.get(0);
        let list = tensor_to_points(&points);
        for (k, radius) in [(1, None), (1, Some(0.12f32)), (4, Some(0.12f32))] {
            let device = nearest_vertices(&vertex_tensor, &points, k, radius).unwrap();
            let engine = NearestVertices::find(&bodies.trees[0], &list, k, radius).unwrap();
            let device_index = device.engine_indices().unwrap();
            let device_d2 = tensor_to_vec_f32(&device.distances_squared);
            let mismatched = device_index
                .iter()
                .zip(&engine.indices)
                .zip(device_d2.iter().zip(&engine.distances_squared))
                // An exact tie may pick either vertex; the distance is the same.
                .filter(|((a, b), (da, db))| a != b && (*da - *db).abs() > 1e-7)
                .count();
            assert_eq!(mismatched, 0, "{name}, k = {k}, radius {radius:?}");
            // The skinning weights and offsets agree wherever a vertex was found.
            let near: Vec<i64> = (0..engine.len())
                .filter(|&i| engine.is_near(i))
                .map(|i| i as i64)
                .collect();
            let keep = Tensor::from_slice(&near);
            let keep_list: Vec<usize> = near.iter().map(|&i| i as usize).collect();
            let offsets = bodies.rest_offsets.get(0);
            let (w_device, o_device) = device
                .select(&keep)
                .skinning(&context.model.weights, &offsets);
            let (w_engine, o_engine) =
                Skinning::skinning(&engine.select(&keep_list), &context.model.weights, &offsets);
            let gap = (&w_device - &w_engine).abs().max().double_value(&[]);
            let offset_gap = (&o_device - &o_engine).abs().max().double_value(&[]);
            eprintln!("{name} k={k} r={radius:?}: skinning weights differ by at most {gap:e}, offsets {offset_gap:e}");
            assert!(
                gap <= 1e-6 && offset_gap <= 1e-6,
                "{name} k = {k}: {gap} {offset_gap}"
            );
        }
    }
}

#[test]
fn bad_nearest_vertex_requests_are_errors() {
    let vertices = Tensor::zeros([5, 3], (Kind::Float, Device::Cpu));
    let points = Tensor::zeros([2, 3], (Kind::Float, Device::Cpu));
    assert!(nearest_vertices(&vertices, &points, 0, None).is_err());
    assert!(nearest_vertices(&vertices, &points, 6, None).is_err());
    assert!(nearest_vertices(&vertices, &points, 1, Some(-1.0)).is_err());
    assert!(nearest_vertices(&vertices, &points, 1, Some(f32::NAN)).is_err());
    let empty = Tensor::zeros([0, 3], (Kind::Float, Device::Cpu));
    assert!(nearest_vertices(&vertices, &empty, 2, None)
        .unwrap()
        .is_empty());
}

/// Error figures of the grid against the exact engine at samples within `reach` of the
/// surface.
struct Agreement {
    mean: f64,
    p99: f64,
    max: f64,
    /// Share of samples whose sign agrees.
    signs: f64,
    /// Share of samples more than 2 mm from the surface whose sign agrees.
    signs_beyond_2mm: f64,
    count: usize,
}

fn grid_agreement(context: &BodyContext, name: &str, spec: &GridSpec, reach: f32) -> Agreement {
    let bodies = posed(context, name);
    let points = samples(&bodies, 11, 7, 0.04);
    let list = tensor_to_points(&points);
    let exact = bodies.bvhs[0]
        .signed_distances(&list, &SignedDistanceOptions::default())
        .unwrap();
    let body = DeviceBody::new(&bodies, 0, 0.15, spec, Device::Cpu).unwrap();
    let grid = tensor_to_vec_f32(&body.grid.sample(&points));
    let mut errors = Vec::new();
    let (mut same, mut same_far, mut far) = (0usize, 0usize, 0usize);
    for (e, g) in exact.iter().zip(&grid) {
        if e.abs() >= reach {
            continue;
        }
        errors.push((e - g).abs() as f64);
        let agree = (*e < 0.0) == (*g < 0.0);
        same += agree as usize;
        if e.abs() > 0.002 {
            far += 1;
            same_far += agree as usize;
        }
    }
    errors.sort_by(f64::total_cmp);
    let count = errors.len();
    Agreement {
        mean: errors.iter().sum::<f64>() / count as f64,
        p99: errors[count * 99 / 100],
        max: errors[count - 1],
        signs: same as f64 / count as f64,
        signs_beyond_2mm: same_far as f64 / far.max(1) as f64,
        count,
    }
}

#[test]
fn grid_body_sdf_and_signs_match_the_engine_in_several_poses() {
    let context = context();
    let spec = GridSpec::for_cull_margin(0.1);
    for name in POSES {
        let a = grid_agreement(&context, name, &spec, 0.1);
        eprintln!(
            "{name}: {} samples within 0.1 m: |d_o error| mean {:.2} mm, 99th percentile {:.2} mm, max {:.2} mm; signs agree {:.4}%, beyond 2 mm {:.4}%",
            a.count,
            a.mean * 1e3,
            a.p99 * 1e3,
            a.max * 1e3,
            a.signs * 100.0,
            a.signs_beyond_2mm * 100.0
        );
        assert!(a.mean < 0.5e-3, "{name}: mean error {}", a.mean);
        assert!(a.p99 < 3e-3, "{name}: 99th percentile {}", a.p99);
        assert!(a.max < 10e-3, "{name}: max error {}", a.max);
        assert!(a.signs > 0.99, "{name}: signs agree {}", a.signs);
        assert!(a.signs_beyond_2mm > 0.999, "{name}: {}", a.signs_beyond_2mm);
    }
}

/// How far from the surface (engine's |d|) a node's sign may differ from the engine's
/// without the exact winding number (brute force, f64) deciding between them: the
/// column count is the exact winding number at a point shifted by microns, so only nodes
/// on the surface may differ from it. (Before the engine's hybrid sign tested folds at a
/// shared corner it was wrong at 42 nodes up to 5.9 cm inside the walk and squat poses'
/// self-intersections, where this count is right: docs/architecture.md.)
const NODE_SIGN_TOLERANCE: f32 = 1e-4;

#[test]
fn grid_nodes_from_tensor_operations_match_the_engines_in_several_poses() {
    // The grid the device backend builds (exact point-triangle distances near the
    // surface, jump flooding beyond, column winding numbers) against the same grid's
    // nodes from the engine's BVH (closest point, hybrid sign).
    let context = context();
    let spec = GridSpec::for_cull_margin(0.1);
    let reach = spec.spacing * 3f32.sqrt();
    for name in POSES {
        let bodies = posed(&context, name);
        let vertices = bodies.output.vertices.get(0);
        // Timings are printed for the docs, never asserted.
        let started = std::time::Instant::now();
        let ours =
            SdfGrid::from_mesh(&vertices, &bodies.faces, bodies.bounds[0], 0.15, &spec).unwrap();
        let ours_s = started.elapsed().as_secs_f64();
        let started = std::time::Instant::now();
        let engine =
            SdfGrid::build(&bodies.bvhs[0], bodies.bounds[0], 0.15, &spec, Device::Cpu).unwrap();
        let engine_s = started.elapsed().as_secs_f64();
        eprintln!("{name}: tensor ops {ours_s:.2} s, engine {engine_s:.2} s");
        assert_eq!(ours.dims(), engine.dims());
        let (a, b) = (
            tensor_to_vec_f32(ours.values()),
            tensor_to_vec_f32(engine.values()),
        );
        let (mut near_worst, mut near) = (0f32, 0usize);
        let mut band_errors = Vec::new();
        let (mut flipped, mut flipped_farthest, mut inside) = (0usize, 0f32, 0usize);
        let mut differ_off_surface = 0usize;
        let frame = SdfGrid::frame(bodies.bounds[0], 0.15, &spec).unwrap();
        let mesh = avatargen_geometry::TriMesh {
            positions: bodies.vertices[0].clone(),
            triangles: context.model.faces.clone(),
            normals: None,
            colors: None,
        };
        for (i, (x, y)) in a.iter().zip(&b).enumerate() {
            if (*x < 0.0) != (*y < 0.0) && y.abs() > NODE_SIGN_TOLERANCE {
                let [nx, ny, _] = frame.dims;
                let i = i as i64;
                let idx = [i % nx, (i / nx) % ny, i / (nx * ny)];
                let p: Vec3 = std::array::from_fn(|k| frame.lo[k] + idx[k] as f32 * frame.spacing);
                let w = avatargen_geometry::bvh::testing::brute_force_winding_number(&mesh, p);
                // Where the two differ off the surface, the exact winding number decides.
                assert_eq!(
                    w >= 0.5,
                    *x < 0.0,
                    "{name}: node {p:?}: ours {x}, winding {w}"
                );
                differ_off_surface += 1;
            }
            let (mx, my) = (x.abs(), y.abs());
            if my <= reach {
                near_worst = near_worst.max((mx - my).abs());
                near += 1;
            } else if my < spec.band {
                // Flooded: an upper bound of the engine's exact distance.
                assert!(
                    mx >= my - 2e-5,
                    "{name}: flooded {mx} below the engine's {my}"
                );
                band_errors.push(mx - my);
            }
            if (*x < 0.0) != (*y < 0.0) {
                flipped += 1;
                flipped_farthest = flipped_farthest.max(my);
            }
            inside += (*y < 0.0) as usize;
        }
        band_errors.sort_by(f32::total_cmp);
        let count = band_errors.len();
        let mean = band_errors.iter().map(|&e| f64::from(e)).sum::<f64>() / count as f64;
        let p99 = band_errors[count * 99 / 100];
        let worst = band_errors[count - 1];
        let above_mm = band_errors.iter().filter(|&&e| e > 1e-3).count();
        eprintln!(
            "{name}: {} nodes ({inside} inside); {near} within a cell diagonal: largest |difference| {near_worst:.1e} m; {count} farther in the band: excess mean {:.3} mm, 99th percentile {:.3} mm, max {:.3} mm, {above_mm} above 1 mm; {flipped} signs differ, the farthest {flipped_farthest:.1e} m from the surface",
            a.len(),
            mean * 1e3,
            p99 * 1e3,
            worst * 1e3,
        );
        assert!(
            near_worst < 2e-5,
            "{name}: near nodes differ by {near_worst}"
        );
        assert!(
            mean < 0.1e-3 && p99 < 1e-3 && worst < 2.5e-3,
            "{name}: flooding error"
        );
        eprintln!("{name}: {differ_off_surface} nodes farther than {NODE_SIGN_TOLERANCE} m where the signs differ");
        assert_eq!(
            differ_off_surface, 0,
            "{name}: signs differ off the surface"
        );
        assert!(inside > a.len() / 50, "{name}: {inside} nodes inside");
    }
}

#[test]
fn grid_body_sdf_gradient_matches_finite_differences_and_differentiates_twice() {
    let context = context();
    let bodies = posed(&context, "squat");
    let spec = GridSpec::for_cull_margin(0.1);
    let body = DeviceBody::new(&bodies, 0, 0.15, &spec, Device::Cpu).unwrap();
    let points = samples(&bodies, 5, 101, 0.03);
    let x = points.set_requires_grad(true);
    let d = body.grid.sample(&x);
    let gradient = Tensor::run_backward(&[d.sum(Kind::Float)], &[&x], true, true)
        .pop()
        .unwrap();
    // Central differences of the same trilinear function: a 0.1 mm step crosses a cell
    // face (where the gradient jumps) for few samples; those are the outliers allowed.
    let step = 1e-4;
    let mut finite = Vec::new();
    for axis in 0..3 {
        let e = Tensor::zeros([1, 3], (Kind::Float, Device::Cpu));
        let _ = e.narrow(1, axis, 1).fill_(step);
        let plus = body.grid.sample(&(&points.detach() + &e));
        let minus = body.grid.sample(&(&points.detach() - &e));
        finite.push((plus - minus) / (2.0 * step));
    }
    let finite = Tensor::stack(&finite, 1);
    let error = (&gradient.detach() - &finite).abs().max_dim(1, false).0;
    let errors = tensor_to_vec_f32(&error);
    let close = errors.iter().filter(|&&e| e < 0.02).count();
    eprintln!(
        "gradient against central differences: {close} of {} samples within 0.02",
        errors.len()
    );
    assert!(close as f64 >= 0.95 * errors.len() as f64);
    // Near the surface the gradient is about a unit vector (the SDF's eikonal property).
    let norms = tensor_to_vec_f32(&gradient.detach().norm_scalaropt_dim(2, [1], false));
    let exact = bodies.bvhs[0]
        .signed_distances(
            &tensor_to_points(&points),
            &SignedDistanceOptions::default(),
        )
        .unwrap();
    let near: Vec<f32> = norms
        .iter()
        .zip(&exact)
        .filter(|(_, e)| e.abs() < 0.05)
        .map(|(n, _)| *n)
        .collect();
    let unit = near.iter().filter(|n| (**n - 1.0).abs() < 0.2).count();
    assert!(
        unit as f64 >= 0.9 * near.len() as f64,
        "{unit} of {}",
        near.len()
    );
    // The eikonal loss differentiates ∇ₓd again: the gather-based sampling allows it.
    let again = Tensor::run_backward(&[gradient.square().sum(Kind::Float)], &[&x], false, false);
    assert!(again[0].isfinite().all().int64_value(&[]) == 1);
}

fn render_config() -> Config {
    let mut c = Config::tiny();
    c.generator.neural_resolution = 32;
    c.generator.neural_resolution_final = 32;
    c.generator.image_resolution = 64;
    c.generator.samples_per_ray = 24;
    c
}

#[test]
fn generator_renders_with_either_backend_agree() {
    let config = render_config();
    let model = LoadedGenerator::random_init(&config, 3, Device::Cpu).unwrap();
    let body = pose("walk");
    let bodies = posed(&model.context, "walk");
    let camera = portrait_camera(bodies.bounds[0], 0.4).unwrap();
    let render = |backend: GeometryBackend| {
        let mut options = GenerateOptions::inference(&config, 0.7);
        options.render.switches.geometry = Some(backend);
        model
            .render_seed(5, &body, &camera, std::slice::from_ref(&camera), &options)
            .unwrap()
    };
    let engine = render(GeometryBackend::Engine);
    let device = render(GeometryBackend::Device);
    let gap = |a: &Tensor, b: &Tensor| {
        let d = (a - b).abs();
        (
            d.mean(Kind::Float).double_value(&[]),
            d.max().double_value(&[]),
        )
    };
    let (mask_mean, mask_max) = gap(&engine.mask, &device.mask);
    let (raw_mean, raw_max) = gap(&engine.raw_rgb, &device.raw_rgb);
    let (image_mean, image_max) = gap(&engine.image, &device.image);
    let covered = engine.mask.gt(0.5).logical_and(&device.mask.gt(0.5));
    let depth = (&engine.depth - &device.depth)
        .abs()
        .masked_select(&covered);
    let (depth_mean, depth_max) = (
        depth.mean(Kind::Float).double_value(&[]),
        depth.max().double_value(&[]),
    );
    eprintln!(
        "device vs engine render: mask mean {mask_mean:.2e} max {mask_max:.2e}; raw RGB mean {raw_mean:.2e} max {raw_max:.2e}; image mean {image_mean:.2e} max {image_max:.2e}; depth (covered) mean {depth_mean:.2e} m max {depth_max:.2e} m; samples evaluated {} vs {}",
        engine.counts.evaluated, device.counts.evaluated
    );
    assert_eq!(engine.counts.total, device.counts.total);
    assert!(
        mask_mean < 2e-3 && mask_max < 0.15,
        "mask {mask_mean} {mask_max}"
    );
    assert!(
        raw_mean < 2e-3 && raw_max < 0.15,
        "raw {raw_mean} {raw_max}"
    );
    assert!(
        image_mean < 3e-3 && image_max < 0.15,
        "image {image_mean} {image_max}"
    );
    assert!(
        depth_mean < 1e-3 && depth_max < 0.02,
        "depth {depth_mean} {depth_max}"
    );
}
