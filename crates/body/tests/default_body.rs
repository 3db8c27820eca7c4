//! The bundled free default body behaves like SMPL.

use avatargen_body::phenotype::{phenotype_betas, Phenotype};
use avatargen_body::tensors::tensor_to_vec_f32;
use avatargen_body::{BodyModel, BodyParams, BodyPose};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tch::{Device, Kind};

fn model() -> BodyModel {
    BodyModel::load_named("default").expect("the default body ships in assets/")
}

fn posed(model: &BodyModel, pose: &BodyPose) -> Vec<[f32; 3]> {
    let params = BodyParams::from_poses(
        std::slice::from_ref(pose),
        model.num_betas(),
        Device::Cpu,
        Kind::Float,
    );
    let v = tensor_to_vec_f32(&model.forward(&params).vertices);
    v.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect()
}

fn with_betas(betas: &[(usize, f32)]) -> BodyPose {
    let mut pose = BodyPose::default();
    for &(i, v) in betas {
        pose.betas[i] = v;
    }
    pose
}

fn height(v: &[[f32; 3]]) -> f32 {
    let (lo, hi) = v
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), p| {
            (lo.min(p[1]), hi.max(p[1]))
        });
    hi - lo
}

fn volume(model: &BodyModel, v: Vec<[f32; 3]>) -> f64 {
    avatargen_geometry::TriMesh::new(v, model.faces.clone())
        .unwrap()
        .signed_volume()
}

#[test]
fn default_body_is_smpl_like() {
    let m = model();
    assert_eq!(m.num_betas(), 10);
    assert!(m.num_vertices() > 5_000 && m.num_vertices() < 20_000);
    for (v, row) in m.weights_rows().iter().enumerate() {
        let sum: f32 = row.iter().sum();
        assert!((sum - 1.0).abs() < 1e-5, "vertex {v} weights sum to {sum}");
        assert!(row.iter().all(|&w| w >= 0.0));
    }
    let rest = posed(&m, &BodyPose::default());
    let h = height(&rest);
    assert!((1.6..1.9).contains(&h), "height at zero shape {h} m");
    // Closed, outward-facing surface.
    assert!(volume(&m, rest) > 0.03);
}

#[test]
fn first_coefficients_change_the_body_visibly() {
    let m = model();
    let h = |b0: f32| height(&posed(&m, &with_betas(&[(0, b0)])));
    assert!(
        h(2.0) - h(-2.0) > 0.25,
        "β0 ±2 changes height by {}",
        h(2.0) - h(-2.0)
    );
    // β1 and β2 change girth: volume at +2 is well above volume at -2.
    for b in [1usize, 2] {
        let small = volume(&m, posed(&m, &with_betas(&[(b, -2.0)])));
        let large = volume(&m, posed(&m, &with_betas(&[(b, 2.0)])));
        assert!(large > 1.2 * small, "β{b}: volume {small} → {large}");
    }
}

#[test]
fn mirrored_pose_gives_the_mirror_image_within_the_bodys_asymmetry() {
    let m = model();
    let partner = m
        .mirror_index
        .clone()
        .expect("default body has mirror_index");
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut pose = BodyPose::default();
    for v in pose.body_pose.iter_mut() {
        *v = rng.gen_range(-0.4..0.4);
    }
    pose.global_orient = [0.2, -0.5, 0.1];
    pose.transl = [0.3, 0.1, -0.2];
    let original = posed(&m, &pose);
    let mirrored = posed(&m, &pose.mirrored());
    // The rest template's own asymmetry bounds what a mirror can reach.
    let rest = posed(&m, &BodyPose::default());
    let deviation = |a: &[[f32; 3]], b: &[[f32; 3]]| {
        let d: Vec<f32> = (0..a.len())
            .map(|i| {
                let p = a[i];
                let q = b[partner[i] as usize];
                ((p[0] + q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt()
            })
            .collect();
        let mean = d.iter().sum::<f32>() / d.len() as f32;
        let max = d.iter().copied().fold(0.0, f32::max);
        (mean, max)
    };
    let (rest_mean, rest_max) = deviation(&rest, &rest);
    let (mean, max) = deviation(&original, &mirrored);
    eprintln!(
        "template asymmetry mean {rest_mean} max {rest_max}; posed mirror mean {mean} max {max}"
    );
    assert!(rest_mean < 1e-3, "template asymmetry {rest_mean}");
    // Measured: template mean 0.03 mm / max 3.6 mm; this pose mean 0.08 mm / max 6.2 mm
    // (anny's skinning weights are not exactly symmetric).
    assert!(mean < 5e-4, "mirror image mean deviation {mean} m");
    assert!(max < 0.015, "mirror image max deviation {max} m");
}

#[test]
fn phenotypes_describe_people() {
    let m = model();
    let tall = phenotype_betas(&m, &Phenotype::parse("height=0.9").unwrap()).unwrap();
    let short = phenotype_betas(&m, &Phenotype::parse("height=0.1").unwrap()).unwrap();
    let h = |betas: Vec<f32>| {
        height(&posed(
            &m,
            &BodyPose {
                betas,
                ..BodyPose::default()
            },
        ))
    };
    let (ht, hs) = (h(tall), h(short));
    assert!(ht > hs + 0.1, "tall {ht} vs short {hs}");
}
