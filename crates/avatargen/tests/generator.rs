//! The generator: canonical mapping, gradients, determinism and checkpoints.

mod common;

use avatargen::apps::cameras::portrait_camera;
use avatargen::config::Config;
use avatargen::model::canonical_mapping::{canonical_mapping, NearestVertices};
use avatargen::model::{
    latent, FieldBatch, GenerateOptions, GeneratorInput, LoadedGenerator, PosedBodies,
};
use avatargen::training::checkpoint;
use avatargen_body::tensors::tensor_to_vec_f32;
use avatargen_body::BodyPose;
use tch::{Device, Kind, Tensor};

fn small_config() -> Config {
    let mut c = Config::tiny();
    c.generator.neural_resolution = 16;
    c.generator.neural_resolution_final = 16;
    c.generator.image_resolution = 32;
    c.generator.samples_per_ray = 16;
    c
}

fn walk_pose() -> BodyPose {
    let mut pose = avatargen_body::assets::asset_pose("walk").unwrap();
    pose.betas = vec![1.0, -0.5, 0.8, 0.0, 0.3, 0.0, 0.0, 0.0, 0.0, 0.0];
    pose.transl = [0.05, 0.02, -0.1];
    pose
}

fn body_tensor(pose: &BodyPose) -> Tensor {
    Tensor::from_slice(&pose.to_vector()).view([1, -1])
}

#[test]
fn posed_vertices_land_on_the_canonical_body() {
    let model = LoadedGenerator::random_init(&small_config(), 0, Device::Cpu).unwrap();
    let context = &model.context;
    let bodies = PosedBodies::new(context, &body_tensor(&walk_pose())).unwrap();
    let lookup = NearestVertices::find(&bodies.trees[0], &bodies.vertices[0], 1, None).unwrap();
    // At initialisation the residual deformation is exactly zero (its output layer is),
    // so x̄ is the inverse LBS alone.
    let g = &model.generator;
    let camera = Tensor::from_slice(&portrait_camera(bodies.bounds[0], 0.0).unwrap().to_label())
        .view([1, 25]);
    let ws = g.map(&latent(0, 128).view([1, -1]), &camera, 1.0, false);
    let body = body_tensor(&walk_pose());
    let batch = FieldBatch {
        field: &g.field,
        context,
        bodies: &bodies,
        planes: &Tensor::zeros([1], (Kind::Float, Device::Cpu)),
        w: &ws.select(1, 0),
        body_vectors: &body,
    };
    let mapped = canonical_mapping(&batch, 0, &bodies.output.vertices.get(0), &lookup);
    assert_eq!(mapped.deformation.abs().max().double_value(&[]), 0.0);
    let err = (mapped.canonical - &context.canonical.vertices)
        .abs()
        .max()
        .double_value(&[]);
    assert!(
        err <= 1e-3,
        "posed vertices miss the canonical body by {err} m"
    );
}

#[test]
fn sdf_gradient_matches_finite_differences() {
    let model = LoadedGenerator::random_init(&small_config(), 1, Device::Cpu).unwrap();
    let g = &model.generator;
    let pose = walk_pose();
    let body = body_tensor(&pose);
    let bodies = PosedBodies::new(&model.context, &body).unwrap();
    let z = latent(3, 128).view([1, -1]);
    let camera = Tensor::from_slice(&portrait_camera(bodies.bounds[0], 0.0).unwrap().to_label())
        .view([1, 25]);
    let ws = g.map(&z, &camera, 1.0, false);
    let planes = g.triplane(&ws, avatargen::stylegan::NoiseMode::Const);
    // Points near the surface: body vertices pushed out or in along a fixed offset.
    let points: Vec<[f32; 3]> = bodies.vertices[0]
        .iter()
        .step_by(97)
        .take(120)
        .enumerate()
        .map(|(i, p)| {
            let s = if i % 2 == 0 { 0.02 } else { -0.015 };
            [p[0] + s, p[1] + 0.5 * s, p[2] - s]
        })
        .collect();
    let w = ws.select(1, 0);
    let batch = FieldBatch {
        field: &g.field,
        context: &model.context,
        bodies: &bodies,
        planes: &planes,
        w: &w,
        body_vectors: &body,
    };
    let at = |pts: &[[f32; 3]], grad: bool| batch.at_points(0, pts, grad).unwrap();
    let (x, d, _) = at(&points, true);
    let analytic = Tensor::run_backward(&[d.sum(Kind::Float)], &[&x], false, false).remove(0);
    let analytic = tensor_to_vec_f32(&analytic);
    let h = 1e-3f32;
    let mut errors = Vec::new();
    for k in 0..3 {
        let shifted = |s: f32| -> Vec<f32> {
            let p: Vec<[f32; 3]> = points
                .iter()
                .map(|p| {
                    let mut q = *p;
                    q[k] += s;
                    q
                })
                .collect();
            tensor_to_vec_f32(&tch::no_grad(|| at(&p, false).1))
        };
        let (plus, minus) = (shifted(h), shifted(-h));
        for i in 0..points.len() {
            let numeric = (plus[i] - minus[i]) / (2.0 * h);
            errors.push((numeric - analytic[3 * i + k]).abs());
        }
    }
    errors.sort_by(f32::total_cmp);
    let median = errors[errors.len() / 2];
    let p90 = errors[errors.len() * 9 / 10];
    // The nearest-vertex look-up is piecewise constant: a few points sit where it
    // switches within ±h, so the bound is on the bulk, not the maximum.
    assert!(
        median < 1e-2 && p90 < 5e-2,
        "median {median}, 90th percentile {p90}"
    );
}

#[test]
fn every_parameter_receives_a_gradient() {
    let config = small_config();
    let model = LoadedGenerator::random_init(&config, 2, Device::Cpu).unwrap();
    // The deformation network's zero output layer would block its own gradient: give it
    // a small value, as after a first training step.
    tch::no_grad(|| {
        for (name, mut t) in model.vs.variables() {
            if name.contains("deformation.out") {
                t.copy_(&(Tensor::randn_like(&t) * 1e-3));
            }
        }
    });
    let pose = walk_pose();
    let bodies = PosedBodies::new(&model.context, &body_tensor(&pose)).unwrap();
    let camera = Tensor::from_slice(&portrait_camera(bodies.bounds[0], 0.3).unwrap().to_label())
        .view([1, 25]);
    let input = GeneratorInput {
        z: latent(5, 128).view([1, -1]),
        conditioning_camera: camera.shallow_clone(),
        render_camera: camera,
        body: body_tensor(&pose),
    };
    let options = GenerateOptions::training(&config, 16);
    let out = model
        .generator
        .forward(&model.context, &input, &options)
        .unwrap();
    let samples = out.samples.unwrap();
    let loss = out.image.square().mean(Kind::Float)
        + out.raw_rgb.mean(Kind::Float)
        + samples.sdf.abs().mean(Kind::Float)
        + samples.deformation.abs().mean(Kind::Float);
    loss.backward();
    let mut missing = Vec::new();
    for (name, t) in model.vs.variables() {
        if !t.requires_grad() {
            continue;
        }
        // A preset without super-resolution or tri-plane noise keeps the layers' noise
        // strengths (so configs that had it load alike) but never uses them.
        let unused_noise = (!config.generator.superres_noise && name.starts_with("superres."))
            || (!config.generator.triplane_noise && name.starts_with("synthesis."));
        if unused_noise && name.ends_with(".noise_strength") {
            continue;
        }
        let g = t.grad();
        if !g.defined() || g.abs().sum(Kind::Float).double_value(&[]) == 0.0 {
            missing.push(name);
        }
    }
    assert!(missing.is_empty(), "no gradient for {missing:?}");
}

#[test]
fn same_seed_same_image_and_checkpoints_round_trip() {
    let config = small_config();
    let model = LoadedGenerator::random_init(&config, 4, Device::Cpu).unwrap();
    let pose = walk_pose();
    let bodies = PosedBodies::new(&model.context, &body_tensor(&pose)).unwrap();
    let cameras = [
        portrait_camera(bodies.bounds[0], 0.0).unwrap(),
        portrait_camera(bodies.bounds[0], 2.0).unwrap(),
    ];
    let options = GenerateOptions::inference(&config, 0.7);
    let a = model
        .render_seed(7, &pose, &cameras[0], &cameras, &options)
        .unwrap();
    let b = model
        .render_seed(7, &pose, &cameras[0], &cameras, &options)
        .unwrap();
    assert!(a.image.equal(&b.image), "same seed rendered twice differs");
    let other = model
        .render_seed(8, &pose, &cameras[0], &cameras, &options)
        .unwrap();
    assert!(!a.image.equal(&other.image));

    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("g.safetensors");
    model.save(&path).unwrap();
    let loaded = LoadedGenerator::load(&path, Device::Cpu).unwrap();
    assert_eq!(loaded.config(), model.config());
    let original = model.vs.variables();
    for (name, t) in loaded.vs.variables() {
        assert!(
            t.equal(&original[&name]),
            "{name} changed in the round trip"
        );
    }
    let c = loaded
        .render_seed(7, &pose, &cameras[0], &cameras, &options)
        .unwrap();
    assert!(c.image.equal(&a.image));

    // Truncated file.
    let bytes = std::fs::read(&path).unwrap();
    let broken = dir.path().join("broken.safetensors");
    std::fs::write(&broken, &bytes[..bytes.len() / 2]).unwrap();
    let e = LoadedGenerator::load(&broken, Device::Cpu)
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains("broken.safetensors") && e.contains("truncated"),
        "{e}"
    );
    // Weights of another architecture under this config.
    let mut wide = config.clone();
    wide.generator.decoder_hidden = 48;
    let other = LoadedGenerator::random_init(&wide, 0, Device::Cpu).unwrap();
    let mismatched = dir.path().join("mismatched.safetensors");
    checkpoint::save(
        &mismatched,
        &checkpoint::named_variables(&other.vs, "generator"),
        &checkpoint::metadata(model.config(), &[]).unwrap(),
    )
    .unwrap();
    let e = LoadedGenerator::load(&mismatched, Device::Cpu)
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains("mismatched.safetensors")
            && e.contains("field.sdf.hidden.weight")
            && e.contains("shape"),
        "{e}"
    );
    // Not a checkpoint at all.
    let junk = dir.path().join("junk.safetensors");
    std::fs::write(&junk, b"hello").unwrap();
    assert!(LoadedGenerator::load(&junk, Device::Cpu)
        .err()
        .unwrap()
        .to_string()
        .contains("junk.safetensors"));
}

/// The training loop poses the next step's bodies on another thread, with a `Poser`'s
/// copies of the context's tensors, and for the device backend builds their
/// signed-distance grids there too: the generator renders those bit for bit as the
/// bodies it poses itself.
#[test]
fn bodies_posed_on_another_thread_render_as_the_generators_own() {
    use avatargen::model::device_geometry::GridSpec;
    use avatargen::model::GeometryBackend;
    for backend in [GeometryBackend::Engine, GeometryBackend::Device] {
        let mut config = small_config();
        config.generator.geometry_backend = Some(backend);
        let model = LoadedGenerator::random_init(&config, 2, Device::Cpu).unwrap();
        let body = body_tensor(&walk_pose());
        let bounds = PosedBodies::new(&model.context, &body).unwrap().bounds[0];
        let camera =
            Tensor::from_slice(&portrait_camera(bounds, 0.4).unwrap().to_label()).view([1, 25]);
        let input = GeneratorInput {
            z: latent(5, config.generator.z_dim).view([1, -1]),
            conditioning_camera: camera.shallow_clone(),
            render_camera: camera,
            body: body.shallow_clone(),
        };
        let options = GenerateOptions::inference(&config, 1.0);
        let own = model
            .generator
            .forward(&model.context, &input, &options)
            .unwrap();
        let poser = model.context.poser();
        let g = config.generator.clone();
        let labels = body.copy();
        let posed = std::thread::spawn(move || {
            let mut posed = poser.pose(&labels).unwrap();
            if backend == GeometryBackend::Device {
                let grid = GridSpec::for_cull_margin(g.cull_margin);
                posed
                    .prepare_device_bodies(g.ray_box_margin, &grid, Device::Cpu)
                    .unwrap();
            }
            posed
        })
        .join()
        .unwrap();
        let ahead = model
            .generator
            .forward_posed(&model.context, &input, &options, Some(posed))
            .unwrap();
        for (name, a, b) in [
            ("image", &own.image, &ahead.image),
            ("raw", &own.raw_rgb, &ahead.raw_rgb),
            ("depth", &own.depth, &ahead.depth),
            ("mask", &own.mask, &ahead.mask),
        ] {
            assert!(a.equal(b), "{backend}: {name} differs");
        }
        assert_eq!(own.counts.evaluated, ahead.counts.evaluated);
    }
}

/// With the tri-plane's noise off, the tri-plane is one function of w whatever noise is
/// asked for; with it on, fresh noise changes it; with it fixed, training's fresh noise
/// is the stored noise image, so a model trains on the very tri-plane its pictures show.
#[test]
fn triplane_noise_follows_the_config() {
    use avatargen::stylegan::NoiseMode;
    let planes = |noise_on: bool, fixed: bool, mode: NoiseMode| {
        let mut config = small_config();
        config.generator.triplane_noise = noise_on;
        config.generator.triplane_noise_fixed = fixed;
        let model = LoadedGenerator::random_init(&config, 2, Device::Cpu).unwrap();
        common::set_noise_strengths(&model.vs, 0.5);
        let g = &model.generator;
        let ws = g.map(
            &latent(5, 128).view([1, -1]),
            &Tensor::zeros([1, 25], (Kind::Float, Device::Cpu)),
            1.0,
            false,
        );
        g.triplane(&ws, mode)
    };
    let gap = |a: &Tensor, b: &Tensor| (a - b).abs().max().double_value(&[]);
    let off_random = planes(false, false, NoiseMode::Random);
    assert_eq!(
        gap(&off_random, &planes(false, false, NoiseMode::Const)),
        0.0
    );
    assert_eq!(
        gap(&off_random, &planes(false, false, NoiseMode::None)),
        0.0
    );
    assert_eq!(
        gap(&off_random, &planes(false, true, NoiseMode::Random)),
        0.0
    );
    let on_none = planes(true, false, NoiseMode::None);
    assert_eq!(
        gap(&off_random, &on_none),
        0.0,
        "the same weights without noise"
    );
    let stored = planes(true, false, NoiseMode::Const);
    assert!(gap(&on_none, &planes(true, false, NoiseMode::Random)) > 1e-3);
    assert!(gap(&on_none, &stored) > 1e-3);
    assert_eq!(gap(&stored, &planes(true, true, NoiseMode::Random)), 0.0);
    assert_eq!(gap(&stored, &planes(true, true, NoiseMode::Const)), 0.0);
    assert_eq!(gap(&on_none, &planes(true, true, NoiseMode::None)), 0.0);
}
