//! The body model against independent references: a per-vertex loop implementation of
//! SMPL, hand-computed kinematics, finite differences, and malformed files.

// The reference implementation indexes like the formulas it follows.
#![allow(clippy::needless_range_loop)]

use avatargen_body::canonical::observation_to_canonical;
use avatargen_body::skeleton::{MIRROR_JOINT, NUM_JOINTS, PARENTS};
use avatargen_body::tensors::tensor_to_vec_f32;
use avatargen_body::testing::{random_model, symmetric_model, write_model_npz, ModelArrays};
use avatargen_body::{da_pose, BodyError, BodyModel, BodyParams, BodyPose, CanonicalBody};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::{Path, PathBuf};
use tch::{Device, Kind, Tensor};

fn write(dir: &Path, name: &str, arrays: &ModelArrays) -> PathBuf {
    let path = dir.join(name);
    write_model_npz(&path, arrays).unwrap();
    path
}

fn random_pose(rng: &mut ChaCha8Rng, num_betas: usize, spread: f32) -> BodyPose {
    BodyPose {
        scale: rng.gen_range(0.8..1.2),
        transl: [0, 1, 2].map(|_| rng.gen_range(-0.5..0.5)),
        global_orient: [0, 1, 2].map(|_| rng.gen_range(-1.5..1.5)),
        body_pose: (0..69).map(|_| rng.gen_range(-spread..spread)).collect(),
        betas: (0..num_betas).map(|_| rng.gen_range(-2.0..2.0)).collect(),
    }
}

// ---- independent reference: SMPL as per-vertex loops in f64 ----

type M3 = [[f64; 3]; 3];

/// Rotation from axis-angle through a unit quaternion (a different route from the
/// crate's Rodrigues formula).
fn rotation(a: [f64; 3]) -> M3 {
    let t = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt();
    let (w, x, y, z) = if t < 1e-15 {
        (1.0, 0.0, 0.0, 0.0)
    } else {
        let s = (t / 2.0).sin() / t;
        ((t / 2.0).cos(), a[0] * s, a[1] * s, a[2] * s)
    };
    [
        [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - w * z),
            2.0 * (x * z + w * y),
        ],
        [
            2.0 * (x * y + w * z),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - w * x),
        ],
        [
            2.0 * (x * z - w * y),
            2.0 * (y * z + w * x),
            1.0 - 2.0 * (x * x + y * y),
        ],
    ]
}

fn mat_mul(a: &M3, b: &M3) -> M3 {
    let mut c = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            c[i][j] = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    c
}

fn mat_vec(a: &M3, v: [f64; 3]) -> [f64; 3] {
    [0, 1, 2].map(|i| a[i][0] * v[0] + a[i][1] * v[1] + a[i][2] * v[2])
}

/// Posed vertices and joints of `pose` for the model `m`, one vertex at a time.
fn reference_smpl(m: &ModelArrays, pose: &BodyPose) -> (Vec<[f64; 3]>, Vec<[f64; 3]>) {
    let nv = m.num_vertices;
    let nb = m.num_betas;
    let beta = |b: usize| pose.betas.get(b).copied().unwrap_or(0.0) as f64;
    let mut shaped = vec![[0.0; 3]; nv];
    for (v, s) in shaped.iter_mut().enumerate() {
        for (k, sk) in s.iter_mut().enumerate() {
            *sk = m.v_template[3 * v + k];
            for b in 0..nb {
                *sk += m.shapedirs[(3 * v + k) * nb + b] * beta(b);
            }
        }
    }
    let mut joints = vec![[0.0; 3]; NUM_JOINTS];
    for (j, joint) in joints.iter_mut().enumerate() {
        match &m.j_regressor {
            Some(r) => {
                for (v, s) in shaped.iter().enumerate() {
                    for k in 0..3 {
                        joint[k] += r[j * nv + v] * s[k];
                    }
                }
            }
            None => {
                for k in 0..3 {
                    joint[k] = m.j_template[3 * j + k];
                    for b in 0..nb {
                        joint[k] += m.j_shapedirs[(3 * j + k) * nb + b] * beta(b);
                    }
                }
            }
        }
    }
    let rotations: Vec<M3> = (0..NUM_JOINTS)
        .map(|j| {
            let a = pose.joint(j);
            rotation([a[0] as f64, a[1] as f64, a[2] as f64])
        })
        .collect();
    let mut rest = shaped.clone();
    if let Some(p) = &m.posedirs {
        for (v, r) in rest.iter_mut().enumerate() {
            for (k, rk) in r.iter_mut().enumerate() {
                for j in 1..NUM_JOINTS {
                    for a in 0..3 {
                        for b in 0..3 {
                            let feature = rotations[j][a][b] - if a == b { 1.0 } else { 0.0 };
                            let f = (j - 1) * 9 + a * 3 + b;
                            *rk += p[(3 * v + k) * 207 + f] * feature;
                        }
                    }
                }
            }
        }
    }
    // Global rotation and translation of each joint.
    let mut global_r = vec![[[0.0; 3]; 3]; NUM_JOINTS];
    let mut global_t = vec![[0.0; 3]; NUM_JOINTS];
    for j in 0..NUM_JOINTS {
        match PARENTS[j] {
            None => {
                global_r[j] = rotations[j];
                global_t[j] = joints[j];
            }
            Some(p) => {
                global_r[j] = mat_mul(&global_r[p], &rotations[j]);
                let offset = [0, 1, 2].map(|k| joints[j][k] - joints[p][k]);
                let moved = mat_vec(&global_r[p], offset);
                global_t[j] = [0, 1, 2].map(|k| global_t[p][k] + moved[k]);
            }
        }
    }
    let s = pose.scale as f64;
    let tr = pose.transl.map(|t| t as f64);
    let posed = (0..nv)
        .map(|v| {
            let mut out = [0.0; 3];
            for j in 0..NUM_JOINTS {
                let w = m.weights[v * NUM_JOINTS + j];
                if w == 0.0 {
                    continue;
                }
                let local = [0, 1, 2].map(|k| rest[v][k] - joints[j][k]);
                let moved = mat_vec(&global_r[j], local);
                for k in 0..3 {
                    out[k] += w * (moved[k] + global_t[j][k]);
                }
            }
            [0, 1, 2].map(|k| s * (out[k] + tr[k]))
        })
        .collect();
    let posed_joints = global_t
        .iter()
        .map(|t| [0, 1, 2].map(|k| s * (t[k] + tr[k])))
        .collect();
    (posed, posed_joints)
}

fn forward_points(model: &BodyModel, pose: &BodyPose) -> (Vec<f32>, Vec<f32>) {
    let params = BodyParams::from_poses(
        std::slice::from_ref(pose),
        model.num_betas(),
        Device::Cpu,
        Kind::Float,
    );
    let out = model.forward(&params);
    (
        tensor_to_vec_f32(&out.vertices),
        tensor_to_vec_f32(&out.joints),
    )
}

fn max_abs_diff(a: &[f32], b: impl Iterator<Item = f64>) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (*x as f64 - y).abs())
        .fold(0.0, f64::max)
}

#[test]
fn batched_forward_matches_per_vertex_loops() {
    let dir = tempfile::tempdir().unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    for (case, arrays) in [
        random_model(1, 60, 6, true),
        random_model(2, 40, 3, false),
        symmetric_model(3, 30, 4),
    ]
    .into_iter()
    .enumerate()
    {
        let path = write(dir.path(), &format!("m{case}.npz"), &arrays);
        let model = BodyModel::load(&path).unwrap();
        // A batch of poses through one call, each against the loops.
        let poses: Vec<BodyPose> = (0..3)
            .map(|_| random_pose(&mut rng, arrays.num_betas, 1.0))
            .collect();
        let params = BodyParams::from_poses(&poses, model.num_betas(), Device::Cpu, Kind::Float);
        let out = model.forward(&params);
        for (b, pose) in poses.iter().enumerate() {
            let verts = tensor_to_vec_f32(&out.vertices.get(b as i64));
            let joints = tensor_to_vec_f32(&out.joints.get(b as i64));
            let (ref_v, ref_j) = reference_smpl(&arrays, pose);
            let dv = max_abs_diff(&verts, ref_v.iter().flatten().copied());
            let dj = max_abs_diff(&joints, ref_j.iter().flatten().copied());
            assert!(dv < 1e-5, "case {case} pose {b}: vertices differ by {dv}");
            assert!(dj < 1e-5, "case {case} pose {b}: joints differ by {dj}");
        }
    }
}

#[test]
fn forward_kinematics_of_a_hand_built_leg() {
    let dir = tempfile::tempdir().unwrap();
    let mut arrays = symmetric_model(4, 10, 2);
    // Left leg: hip (0.1, 0, 0), knee 0.4 below, ankle 0.4 below that.
    let mut joints: Vec<f64> = vec![0.0; 72];
    joints[3..6].copy_from_slice(&[0.1, 0.0, 0.0]);
    joints[12..15].copy_from_slice(&[0.1, -0.4, 0.0]);
    joints[21..24].copy_from_slice(&[0.1, -0.8, 0.0]);
    arrays.j_template = joints;
    let model = BodyModel::load(&write(dir.path(), "leg.npz", &arrays)).unwrap();
    let mut pose = BodyPose::default();
    let quarter = std::f32::consts::FRAC_PI_2;
    pose.set_joint(1, [0.0, 0.0, quarter]); // left hip: leg swings out to +x
    pose.set_joint(4, [quarter, 0.0, 0.0]); // left knee: shin turns to −z
    pose.transl = [0.0, 1.0, 0.0];
    pose.scale = 2.0;
    let (_, j) = forward_points(&model, &pose);
    let at = |i: usize| [j[3 * i], j[3 * i + 1], j[3 * i + 2]];
    // By hand: knee = hip + Rz(90°)(0, −0.4, 0) = (0.5, 0, 0); ankle = knee +
    // Rz(90°) Rx(90°) (0, −0.4, 0) = knee + (0, 0, −0.4); then 2 * (x + (0, 1, 0)).
    let expected = [
        (1, [0.2, 2.0, 0.0]),
        (4, [1.0, 2.0, 0.0]),
        (7, [1.0, 2.0, -0.8]),
    ];
    for (joint, e) in expected {
        let got = at(joint);
        for k in 0..3 {
            assert!(
                (got[k] - e[k]).abs() < 1e-5,
                "joint {joint}: {got:?} vs {e:?}"
            );
        }
    }
}

#[test]
fn rest_pose_returns_the_shaped_template() {
    let dir = tempfile::tempdir().unwrap();
    let arrays = random_model(5, 50, 5, true);
    let model = BodyModel::load(&write(dir.path(), "m.npz", &arrays)).unwrap();
    let betas = [0.5f32, -1.0, 2.0, 0.0, 1.5];
    let pose = BodyPose {
        betas: betas.to_vec(),
        ..BodyPose::default()
    };
    let (v, _) = forward_points(&model, &pose);
    let expected = (0..50 * 3).map(|i| {
        arrays.v_template[i]
            + (0..5)
                .map(|b| arrays.shapedirs[i * 5 + b] * betas[b] as f64)
                .sum::<f64>()
    });
    assert!(max_abs_diff(&v, expected) < 1e-6);
}

#[test]
fn gradients_match_finite_differences() {
    let dir = tempfile::tempdir().unwrap();
    let arrays = random_model(6, 30, 4, true);
    let model = BodyModel::load(&write(dir.path(), "m.npz", &arrays))
        .unwrap()
        .to(Device::Cpu, Kind::Double);
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let pose = random_pose(&mut rng, 4, 0.8);
    let base = BodyParams::from_poses(&[pose], 4, Device::Cpu, Kind::Double);
    // A fixed random projection of the output makes one scalar to differentiate.
    let projection = Tensor::randn([1, 30, 3], (Kind::Double, Device::Cpu));
    let objective = |body_pose: &Tensor, betas: &Tensor, orient: &Tensor| {
        let params = BodyParams {
            scale: base.scale.shallow_clone(),
            transl: base.transl.shallow_clone(),
            global_orient: orient.shallow_clone(),
            body_pose: body_pose.shallow_clone(),
            betas: betas.shallow_clone(),
        };
        (model.forward(&params).vertices * &projection).sum(Kind::Double)
    };
    let body_pose = base.body_pose.detach().set_requires_grad(true);
    let betas = base.betas.detach().set_requires_grad(true);
    let orient = base.global_orient.detach().set_requires_grad(true);
    let value = objective(&body_pose, &betas, &orient);
    let grads = Tensor::run_backward(&[value], &[&body_pose, &betas, &orient], false, false);
    let eps = 1e-6;
    for (which, index) in [(0usize, 0i64), (0, 13), (0, 50), (1, 0), (1, 3), (2, 1)] {
        let bump = |sign: f64| {
            let inputs = [
                base.body_pose.detach().copy(),
                base.betas.detach().copy(),
                base.global_orient.detach().copy(),
            ];
            let _ = inputs[which]
                .get(0)
                .get(index)
                .f_add_scalar_(sign * eps)
                .unwrap();
            objective(&inputs[0], &inputs[1], &inputs[2]).double_value(&[])
        };
        let numeric = (bump(1.0) - bump(-1.0)) / (2.0 * eps);
        let analytic = grads[which].double_value(&[0, index]);
        assert!(
            (numeric - analytic).abs() < 1e-6 * (1.0 + numeric.abs()),
            "input {which}[{index}]: autograd {analytic} vs finite difference {numeric}"
        );
    }
}

#[test]
fn mirror_twice_is_identity_and_mirrors_a_symmetric_body() {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let pose = random_pose(&mut rng, 4, 0.7);
    assert_eq!(pose.mirrored().mirrored(), pose);

    let dir = tempfile::tempdir().unwrap();
    let arrays = symmetric_model(10, 40, 4);
    let model = BodyModel::load(&write(dir.path(), "sym.npz", &arrays)).unwrap();
    let (v, j) = forward_points(&model, &pose);
    let (mv, mj) = forward_points(&model, &pose.mirrored());
    // Vertex 2i+1 is the mirror of 2i; joints mirror through MIRROR_JOINT.
    for i in 0..80 {
        let partner = i ^ 1;
        let expect = [-v[3 * i], v[3 * i + 1], v[3 * i + 2]];
        for k in 0..3 {
            assert!((mv[3 * partner + k] - expect[k]).abs() < 1e-5);
        }
    }
    for jj in 0..NUM_JOINTS {
        let m = MIRROR_JOINT[jj];
        let expect = [-j[3 * jj], j[3 * jj + 1], j[3 * jj + 2]];
        for k in 0..3 {
            assert!((mj[3 * m + k] - expect[k]).abs() < 1e-5);
        }
    }
}

#[test]
fn posed_vertices_map_back_onto_the_canonical_body() {
    let dir = tempfile::tempdir().unwrap();
    let arrays = random_model(11, 80, 5, true);
    let model = BodyModel::load(&write(dir.path(), "m.npz", &arrays)).unwrap();
    let canonical = CanonicalBody::new(&model);
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let poses: Vec<BodyPose> = (0..2).map(|_| random_pose(&mut rng, 5, 0.9)).collect();
    let params = BodyParams::from_poses(&poses, 5, Device::Cpu, Kind::Float);
    let out = model.forward(&params);
    let weights = model.weights.unsqueeze(0).expand([2, -1, -1], false);
    let mapped = observation_to_canonical(
        &out.vertices,
        &weights,
        &canonical.rest_offsets(&out),
        &out.transforms,
        &canonical.transforms,
    );
    let err = (mapped - canonical.vertices.unsqueeze(0))
        .abs()
        .max()
        .double_value(&[]);
    assert!(err < 1e-4, "canonical mapping misses by {err} m");
}

#[test]
fn da_pose_abducts_the_hips_outward() {
    let dir = tempfile::tempdir().unwrap();
    let arrays = symmetric_model(13, 20, 2);
    let model = BodyModel::load(&write(dir.path(), "m.npz", &arrays)).unwrap();
    let (_, j) = forward_points(&model, &da_pose());
    let (_, rest) = forward_points(&model, &BodyPose::default());
    // Left ankle moves to +x, right to −x, by 0.77 * sin(30°) (hip–ankle length ≈ 0.77).
    let leg = {
        let d = [0, 1, 2].map(|k| rest[21 + k] - rest[3 + k]);
        (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt()
    };
    assert!(
        j[21] - rest[21] > 0.3 * leg,
        "left ankle x {} vs {}",
        j[21],
        rest[21]
    );
    assert!(
        j[24] - rest[24] < -0.3 * leg,
        "right ankle x {} vs {}",
        j[24],
        rest[24]
    );
}

// ---- malformed files ----

fn load_error(arrays: &ModelArrays) -> String {
    let dir = tempfile::tempdir().unwrap();
    let path = write(dir.path(), "bad.npz", arrays);
    match BodyModel::load(&path) {
        Ok(_) => panic!("malformed model loaded"),
        Err(e) => {
            let message = e.to_string();
            assert!(
                message.contains("bad.npz"),
                "error does not name the file: {message}"
            );
            message
        }
    }
}

#[test]
fn malformed_models_name_file_and_key() {
    let good = random_model(14, 20, 3, true);
    let case = |f: &dyn Fn(&mut ModelArrays)| {
        let mut a = good.clone();
        f(&mut a);
        load_error(&a)
    };
    let msg = case(&|a| a.omit.push("v_template".into()));
    assert!(
        msg.contains("`v_template`") && msg.contains("missing"),
        "{msg}"
    );
    let msg = case(&|a| a.omit.push("weights".into()));
    assert!(msg.contains("`weights`"), "{msg}");
    let msg = case(&|a| a.omit.push("J_regressor".into()));
    assert!(msg.contains("J_regressor"), "{msg}");
    let msg = case(&|a| {
        a.overrides
            .push(("v_template".into(), vec![20, 2], vec![0.0; 40]))
    });
    assert!(
        msg.contains("`v_template`") && msg.contains("shape"),
        "{msg}"
    );
    let msg = case(&|a| {
        let mut v = a.v_template.clone();
        v[7] = f64::NAN;
        a.overrides.push(("v_template".into(), vec![20, 3], v));
    });
    assert!(
        msg.contains("`v_template`") && msg.contains("finite"),
        "{msg}"
    );
    let msg = case(&|a| {
        let mut f: Vec<f64> = a.faces.iter().map(|&i| i as f64).collect();
        f[4] = 99.0;
        a.overrides.push(("f".into(), vec![18, 3], f));
    });
    assert!(msg.contains("`f`") && msg.contains("99"), "{msg}");
    let msg = case(&|a| {
        let mut w = a.weights.clone();
        w[0] += 0.5;
        a.overrides.push(("weights".into(), vec![20, 24], w));
    });
    assert!(msg.contains("`weights`") && msg.contains("sum"), "{msg}");
    let msg = case(&|a| {
        a.overrides
            .push(("posedirs".into(), vec![20, 3, 10], vec![0.0; 600]))
    });
    assert!(msg.contains("`posedirs`"), "{msg}");
    let msg = case(&|a| {
        let mut k: Vec<f64> = PARENTS
            .iter()
            .map(|p| p.map_or(-1.0, |p| p as f64))
            .collect();
        k[5] = 1.0;
        k.extend((0..24).map(|i| i as f64));
        a.overrides.push(("kintree_table".into(), vec![2, 24], k));
    });
    assert!(
        msg.contains("`kintree_table`") && msg.contains("joint 5"),
        "{msg}"
    );
    let msg = case(&|a| {
        a.overrides
            .push(("shapedirs".into(), vec![20, 3], vec![0.0; 60]))
    });
    assert!(msg.contains("`shapedirs`"), "{msg}");
    let msg = case(&|a| {
        let mut f: Vec<f64> = a.faces.iter().map(|&i| i as f64).collect();
        f[4] = f[3];
        a.overrides.push(("f".into(), vec![18, 3], f));
    });
    assert!(
        msg.contains("`f`") && msg.contains("triangle 1 repeats"),
        "{msg}"
    );
}

#[test]
fn faces_in_any_integer_type_load_and_wrapped_ones_name_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let good = random_model(15, 20, 3, false);
    let reference = BodyModel::load(&write(dir.path(), "i64.npz", &good)).unwrap();
    for face_type in ["i8", "u8"] {
        let mut a = good.clone();
        a.face_type = face_type;
        let model = BodyModel::load(&write(dir.path(), &format!("{face_type}.npz"), &a)).unwrap();
        assert_eq!(model.faces, reference.faces, "{face_type}");
    }
    // 300 vertices written as uint8 wrap past 255 into repeated or wrong indices.
    let mut big = random_model(16, 300, 3, false);
    big.face_type = "u8";
    let message = match BodyModel::load(&write(dir.path(), "wrapped.npz", &big)) {
        Ok(_) => panic!("wrapped faces loaded"),
        Err(e) => e.to_string(),
    };
    assert!(
        message.contains("wrapped.npz") && message.contains("`f`") && message.contains("u1"),
        "{message}"
    );
}

#[test]
fn unreadable_and_missing_files_are_errors() {
    let dir = tempfile::tempdir().unwrap();
    let garbage = dir.path().join("garbage.npz");
    std::fs::write(&garbage, b"not a zip file").unwrap();
    let e = BodyModel::load(&garbage).unwrap_err();
    assert!(matches!(e, BodyError::File { .. }) && e.to_string().contains("garbage.npz"));
    let missing = dir.path().join("missing.npz");
    assert!(BodyModel::load(&missing)
        .unwrap_err()
        .to_string()
        .contains("missing.npz"));
}

#[test]
fn posedirs_in_either_layout_give_the_same_body() {
    let dir = tempfile::tempdir().unwrap();
    let official = random_model(15, 20, 3, true);
    let mut feature_major = official.clone();
    // (V, 3, 207) → (207, 3V).
    let p = official.posedirs.clone().unwrap();
    let mut t = vec![0.0; p.len()];
    for row in 0..60 {
        for f in 0..207 {
            t[f * 60 + row] = p[row * 207 + f];
        }
    }
    feature_major.posedirs = None;
    feature_major
        .overrides
        .push(("posedirs".into(), vec![207, 60], t));
    let a = BodyModel::load(&write(dir.path(), "a.npz", &official)).unwrap();
    let b = BodyModel::load(&write(dir.path(), "b.npz", &feature_major)).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(16);
    let pose = random_pose(&mut rng, 3, 1.0);
    let (va, _) = forward_points(&a, &pose);
    let (vb, _) = forward_points(&b, &pose);
    assert!(max_abs_diff(&va, vb.iter().map(|&x| x as f64)) < 1e-6);
}

// ---- pose files ----

#[test]
fn pose_files_default_missing_fields_and_name_bad_ones() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("pose.json");
    std::fs::write(
        &path,
        r#"{"global_orient": [0.1, 0.2, 0.3], "betas": [1, 2]}"#,
    )
    .unwrap();
    let pose = BodyPose::from_json_file(&path).unwrap();
    assert_eq!(pose.scale, 1.0);
    assert_eq!(pose.transl, [0.0; 3]);
    assert_eq!(pose.global_orient, [0.1, 0.2, 0.3]);
    assert_eq!(pose.body_pose, vec![0.0; 69]);
    assert_eq!(pose.betas, vec![1.0, 2.0]);

    std::fs::write(&path, r#"{"body_pose": [0.0, 1.0]}"#).unwrap();
    let e = BodyPose::from_json_file(&path).unwrap_err().to_string();
    assert!(
        e.contains("pose.json") && e.contains("`body_pose`") && e.contains("69"),
        "{e}"
    );
    std::fs::write(&path, r#"{"transl": [0, "a", 0]}"#).unwrap();
    let e = BodyPose::from_json_file(&path).unwrap_err().to_string();
    assert!(e.contains("`transl`"), "{e}");
    for (text, field) in [
        (r#"{"scale": 0}"#, "`scale`"),
        (r#"{"transl": [0, 1e9, 0]}"#, "`transl`"),
        (r#"{"global_orient": [0, 1e6, 0]}"#, "`global_orient`"),
        (r#"{"betas": [1e30]}"#, "`betas`"),
    ] {
        std::fs::write(&path, text).unwrap();
        let e = BodyPose::from_json_file(&path).unwrap_err().to_string();
        assert!(e.contains("pose.json") && e.contains(field), "{text}: {e}");
    }
    let mut huge = vec![0.0f32; 69];
    huge[3 * 4] = 1e8;
    std::fs::write(&path, serde_json::json!({ "body_pose": huge }).to_string()).unwrap();
    let e = BodyPose::from_json_file(&path).unwrap_err().to_string();
    assert!(e.contains("`body_pose`") && e.contains("joint 5"), "{e}");
    std::fs::write(&path, r#"{"trans": [0, 0, 0]}"#).unwrap();
    let e = BodyPose::from_json_file(&path).unwrap_err().to_string();
    assert!(e.contains("`trans`") && e.contains("unknown"), "{e}");
    std::fs::write(&path, "{not json").unwrap();
    assert!(BodyPose::from_json_file(&path)
        .unwrap_err()
        .to_string()
        .contains("JSON"));

    // Nested 23 x 3 body_pose is accepted, and the file round-trips through to_json.
    let mut rng = ChaCha8Rng::seed_from_u64(17);
    let p = random_pose(&mut rng, 10, 1.0);
    std::fs::write(&path, p.to_json().to_string()).unwrap();
    assert_eq!(BodyPose::from_json_file(&path).unwrap(), p);
    assert_eq!(BodyPose::from_vector(&p.to_vector()).unwrap(), p);
}
