//! Labelling photos: the body and camera fit against bodies whose labels are known.

use avatargen::data::synth::pose_sampler::sample_pose;
use avatargen::keypoints::SMPL_FROM_BLAZEPOSE;
use avatargen::labelling::camera_space::{CameraSpaceBody, PixelCamera};
use avatargen::labelling::fit::{fit_bodies, squared_distance_transform, FitOptions, FitTargets};
use avatargen_body::rotation::axis_angle_to_matrix_f64;
use avatargen_body::skeleton::NUM_JOINTS;
use avatargen_body::tensors::tensor_to_vec_f32;
use avatargen_body::{BodyModel, BodyParams};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tch::{Device, Kind};

fn model() -> BodyModel {
    BodyModel::load_named("default").unwrap()
}

/// The fraction of a label's body silhouette that falls on the person left in an aligned
/// image (any pixel that is not the white background).
fn body_on_person(
    model: &BodyModel,
    label: &avatargen::data::labels::Label,
    image: &avatargen::io::images::RgbImage,
) -> f64 {
    let params = BodyParams::from_poses(
        std::slice::from_ref(&label.body),
        model.num_betas(),
        Device::Cpu,
        Kind::Float,
    );
    let mesh = model.mesh(&model.forward(&params).vertices, 0).unwrap();
    let body = avatargen_geometry::raster::silhouette(
        &mesh,
        &label.camera(),
        image.width,
        image.height,
        1,
    )
    .unwrap();
    let on_person = body
        .iter()
        .zip(image.data.chunks(3))
        .filter(|(b, p)| **b > 127 && p.iter().any(|&c| c < 245))
        .count();
    on_person as f64 / body.iter().filter(|b| **b > 127).count() as f64
}

/// Camera-space joints (24 × 3) of a camera-space body.
fn camera_joints(model: &BodyModel, body: &CameraSpaceBody) -> Vec<[f64; 3]> {
    let params =
        BodyParams::from_poses(&[body.pose()], model.num_betas(), Device::Cpu, Kind::Float);
    let joints = tensor_to_vec_f32(&model.forward(&params).joints);
    joints
        .chunks(3)
        .map(|c| [c[0] as f64, c[1] as f64, c[2] as f64])
        .collect()
}

/// A person of the synthetic data's pose distribution seen from `yaw`, 3–4 m away,
/// through a 20° camera on a 256² image.
fn person(seed: u64, yaw_degrees: f64) -> CameraSpaceBody {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let betas = vec![0.5, -0.3, 0.2, 0.0, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0];
    let (pose, _) = sample_pose(&mut rng, &betas);
    // Upright facing the camera is a half turn about x; then turned by the yaw.
    let facing = axis_angle_to_matrix_f64([std::f64::consts::PI, 0.0, 0.0]);
    let turn = axis_angle_to_matrix_f64([0.0, yaw_degrees.to_radians(), 0.0]);
    let r: [[f64; 3]; 3] = std::array::from_fn(|i| {
        std::array::from_fn(|k| (0..3).map(|l| facing[i][l] * turn[l][k]).sum())
    });
    let focal = 128.0 / (10f64.to_radians()).tan();
    CameraSpaceBody {
        global_orient: avatargen_body::rotation::matrix_to_axis_angle_f64(r),
        body_pose: pose.body_pose,
        betas: pose.betas,
        transl: [0.05, 0.1, 3.3 + 0.1 * (seed % 5) as f64],
        scale: 1.0,
        camera: PixelCamera {
            fx: focal,
            fy: focal,
            cx: 128.0,
            cy: 128.0,
            width: 256,
            height: 256,
        },
    }
}

/// Exact targets: the true joints projected, and their camera-space positions.
fn exact_targets(model: &BodyModel, body: &CameraSpaceBody) -> FitTargets {
    let joints = camera_joints(model, body);
    let mut joints_2d = [[0.0f32; 2]; NUM_JOINTS];
    let mut joints_3d = [[0.0f32; 3]; NUM_JOINTS];
    let mut weights = [0.0f32; NUM_JOINTS];
    for entry in SMPL_FROM_BLAZEPOSE {
        let j = entry.smpl_joint;
        let p = body.camera.project(joints[j]);
        joints_2d[j] = [p[0] as f32, p[1] as f32];
        joints_3d[j] = joints[j].map(|v| v as f32);
        weights[j] = 1.0;
    }
    let ys: Vec<f32> = joints_2d.iter().map(|p| p[1]).collect();
    let size_px =
        ys.iter().cloned().fold(f32::MIN, f32::max) - ys.iter().cloned().fold(f32::MAX, f32::min);
    FitTargets {
        joints_2d,
        weights_2d: weights,
        joints_3d,
        weights_3d: weights,
        size_px,
        mask: None,
        camera: body.camera,
    }
}

/// Mean distance between two sets of joints, each about its own pelvis.
fn mpjpe(a: &[[f64; 3]], b: &[[f64; 3]]) -> f64 {
    let d: f64 = a
        .iter()
        .zip(b)
        .map(|(p, q)| {
            (0..3)
                .map(|c| ((p[c] - a[0][c]) - (q[c] - b[0][c])).powi(2))
                .sum::<f64>()
                .sqrt()
        })
        .sum();
    d / a.len() as f64
}

/// Angle of R_a⁻¹ R_b, degrees.
fn rotation_angle(a: [f64; 3], b: [f64; 3]) -> f64 {
    let (ra, rb) = (axis_angle_to_matrix_f64(a), axis_angle_to_matrix_f64(b));
    let trace: f64 = (0..3)
        .map(|i| (0..3).map(|k| ra[k][i] * rb[k][i]).sum::<f64>())
        .sum();
    ((trace - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees()
}

#[test]
fn the_fit_recovers_pose_and_camera_from_exact_joints() {
    let model = model();
    let people: Vec<CameraSpaceBody> = [(1, 0.0), (2, 35.0), (3, -70.0), (4, 160.0)]
        .iter()
        .map(|&(s, yaw)| person(s, yaw))
        .collect();
    let targets: Vec<FitTargets> = people.iter().map(|p| exact_targets(&model, p)).collect();
    let fits = fit_bodies(&model, &targets, &FitOptions::default(), |_, _| {}).unwrap();
    for (i, (fit, truth)) in fits.iter().zip(&people).enumerate() {
        let error = mpjpe(
            &camera_joints(&model, &fit.body),
            &camera_joints(&model, truth),
        );
        let angle = rotation_angle(fit.body.global_orient, truth.global_orient);
        let depth = (fit.body.transl[2] - truth.transl[2]).abs();
        println!(
            "person {i}: reprojection {:.2} px, MPJPE {:.1} mm, root {:.1}°, depth {:.3} m",
            fit.reprojection_px,
            error * 1000.0,
            angle,
            depth
        );
        assert!(
            fit.reprojection_px < 2.0,
            "person {i}: {} px",
            fit.reprojection_px
        );
        assert!(error < 0.04, "person {i}: MPJPE {error} m");
        assert!(angle < 10.0, "person {i}: root off by {angle}°");
    }
}

#[test]
fn the_distance_transform_matches_brute_force() {
    let (w, h) = (13, 9);
    let inside: Vec<bool> = (0..w * h)
        .map(|k| {
            let (x, y) = ((k % w) as i64, (k / w) as i64);
            (x - 4).pow(2) + (y - 3).pow(2) <= 4 || (x == 11 && y == 7)
        })
        .collect();
    let fast = squared_distance_transform(&inside, w, h);
    for (k, &value) in fast.iter().enumerate() {
        let (x, y) = ((k % w) as i64, (k / w) as i64);
        let brute = (0..w * h)
            .filter(|&q| inside[q])
            .map(|q| ((q % w) as i64 - x).pow(2) + ((q / w) as i64 - y).pow(2))
            .min()
            .unwrap() as f32;
        assert_eq!(value, brute, "cell ({x}, {y})");
    }
}

mod pipeline {
    use super::*;
    use avatargen::data::labels::read_dataset_json;
    use avatargen::data::synth::{synthesize, SynthOptions};
    use avatargen::data::{check_dataset, CheckOptions};
    use avatargen::io::images::{read_png, RgbImage};
    use avatargen::keypoints::blazepose::{Landmark, Landmarks, BODY_LANDMARKS};
    use avatargen::keypoints::joint_map::LandmarkSource;
    use avatargen::keypoints::person::Mask;
    use avatargen::labelling::camera_space::{camera_space_from_label, rest_pelvis};
    use avatargen::labelling::label::{label_photos, FindPerson, LabelOptions, Observation};
    use std::collections::HashMap;
    use std::path::{Path, PathBuf};

    /// A person finder that knows the synthetic labels: the landmarks the fit maps are the
    /// true joints, visible, and the mask is the renderer's.
    struct KnownPeople(HashMap<Vec<u8>, Observation>);

    impl FindPerson for KnownPeople {
        fn observe(&self, photo: &RgbImage) -> anyhow::Result<Option<Observation>> {
            Ok(self.0.get(&photo.data).cloned())
        }
    }

    fn known_people(model: &BodyModel, dir: &Path) -> KnownPeople {
        let mut map = HashMap::new();
        for (name, label) in read_dataset_json(&dir.join("dataset.json")).unwrap() {
            let photo = read_png(&dir.join(&name)).unwrap();
            let pelvis = rest_pelvis(model, &label.body.betas);
            let body = camera_space_from_label(&label, pelvis, photo.width, photo.height);
            let joints = camera_joints(model, &body);
            let mut points = [Landmark::default(); BODY_LANDMARKS];
            let mut world = [[0.0f32; 3]; BODY_LANDMARKS];
            for entry in SMPL_FROM_BLAZEPOSE {
                let p = body.camera.project(joints[entry.smpl_joint]);
                let ids = match entry.source {
                    LandmarkSource::One(a) => vec![a],
                    LandmarkSource::Midpoint(a, b) => vec![a, b],
                };
                for i in ids {
                    points[i] = Landmark {
                        x: p[0] as f32,
                        y: p[1] as f32,
                        visibility: 1.0,
                        presence: 1.0,
                    };
                    world[i] = joints[entry.smpl_joint].map(|v| v as f32);
                }
            }
            let mask_path = dir.join(name.replace("images/", "masks/"));
            let mask = read_png(&mask_path).unwrap();
            let data = mask
                .data
                .iter()
                .step_by(3)
                .map(|&v| v as f32 / 255.0)
                .collect();
            map.insert(
                photo.data.clone(),
                Observation {
                    landmarks: Landmarks {
                        points,
                        pose_score: 1.0,
                    },
                    world,
                    mask: Some(Mask {
                        width: mask.width,
                        height: mask.height,
                        data,
                    }),
                },
            );
        }
        KnownPeople(map)
    }

    fn read(path: &Path) -> anyhow::Result<RgbImage> {
        read_png(path)
    }

    #[test]
    fn labelled_synthetic_photos_have_labels_that_frame_the_person() {
        let model = model();
        let source = tempfile::tempdir().unwrap();
        synthesize(&SynthOptions {
            out: source.path().to_path_buf(),
            count: 5,
            resolution: 256,
            seed: 31,
            progress: false,
            ..SynthOptions::default()
        })
        .unwrap();
        let finder = known_people(&model, source.path());
        let mut photos: Vec<PathBuf> = (0..5)
            .map(|i| source.path().join(format!("images/{i:08}.png")))
            .collect();
        // A file that is not an image, and an image with nobody in it.
        let broken = source.path().join("broken.png");
        std::fs::write(&broken, b"not a png").unwrap();
        let empty = source.path().join("empty.png");
        avatargen::io::images::write_png(&empty, &RgbImage::filled(64, 64, [200, 200, 200]))
            .unwrap();
        photos.push(broken.clone());
        photos.push(empty.clone());

        let out = tempfile::tempdir().unwrap();
        let options = LabelOptions {
            resolution: 128,
            fov_degrees: 20.0,
            ..LabelOptions::default()
        };
        let summary = label_photos(
            &photos,
            out.path(),
            &model,
            &finder,
            &read,
            &options,
            &|_| {},
        )
        .unwrap();
        println!("{summary:?}");
        assert_eq!(summary.photos, 7);
        assert_eq!(summary.labelled, 5, "{summary:?}");
        let rejected: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(out.path().join("rejected.json")).unwrap(),
        )
        .unwrap();
        let reasons: Vec<(String, String)> = rejected
            .as_array()
            .unwrap()
            .iter()
            .map(|r| {
                (
                    r["file"].as_str().unwrap().to_string(),
                    r["reason"].as_str().unwrap().to_string(),
                )
            })
            .collect();
        assert_eq!(reasons.len(), 2, "{reasons:?}");
        assert!(reasons
            .iter()
            .any(|(f, r)| f.ends_with("broken.png") && r.starts_with("unreadable")));
        assert!(reasons
            .iter()
            .any(|(f, r)| f.ends_with("empty.png") && r == "no person found"));
        assert!(out.path().join("contact_sheet.png").exists());

        // The label's body covers the person left in the aligned image, and the person
        // fills the frame as asked.
        for (name, label) in read_dataset_json(&out.path().join("dataset.json")).unwrap() {
            let image = read_png(&out.path().join(&name)).unwrap();
            assert_eq!((image.width, image.height), (128, 128));
            let covered = body_on_person(&model, &label, &image);
            println!(
                "{name}: {:.3} of the body's pixels are on the person",
                covered
            );
            assert!(
                covered > 0.9,
                "{name}: only {covered} of the body is on the person"
            );
        }
        let report = check_dataset(
            out.path(),
            &CheckOptions {
                samples: 0,
                ..CheckOptions::default()
            },
        )
        .unwrap();
        assert_eq!(report.entries, 5);
    }
}

mod synthetic_renders {
    use super::*;
    use avatargen::data::labels::read_dataset_json;
    use avatargen::data::synth::{synthesize, SynthOptions};
    use avatargen::io::images::read_png;
    use avatargen::keypoints::person::PersonFinder;
    use avatargen::labelling::camera_space::{camera_space_from_label, rest_pelvis};

    fn median(mut v: Vec<f64>) -> f64 {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    }

    /// The whole chain on rendered people whose labels are known: BlazePose on the pixels,
    /// then the fit, against the truth. The camera's intrinsics are the true ones (a photo's
    /// are assumed; that is a separate error). `AVATARGEN_LABEL_EVAL_COUNT` renders more.
    #[test]
    fn blazepose_and_the_fit_recover_rendered_people() {
        let count: usize = std::env::var("AVATARGEN_LABEL_EVAL_COUNT")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(8);
        let model = model();
        let dir = tempfile::tempdir().unwrap();
        synthesize(&SynthOptions {
            out: dir.path().to_path_buf(),
            count,
            resolution: 256,
            seed: 404,
            progress: false,
            ..SynthOptions::default()
        })
        .unwrap();
        let finder = PersonFinder::load_default().unwrap();
        let mut truths = Vec::new();
        let mut targets = Vec::new();
        for (name, label) in read_dataset_json(&dir.path().join("dataset.json")).unwrap() {
            let photo = read_png(&dir.path().join(&name)).unwrap();
            let truth = camera_space_from_label(
                &label,
                rest_pelvis(&model, &label.body.betas),
                photo.width,
                photo.height,
            );
            let Some(person) = finder.find(&photo).unwrap() else {
                println!("{name}: no person found");
                continue;
            };
            targets.push(FitTargets::from_landmarks(
                &person.landmarks,
                &person.world,
                None,
                truth.camera,
            ));
            truths.push(truth);
        }
        assert!(
            truths.len() + 1 >= count,
            "BlazePose missed more than one person"
        );
        let started = std::time::Instant::now();
        let fits = fit_bodies(&model, &targets, &FitOptions::default(), |_, _| {}).unwrap();
        println!(
            "fit of {} people: {:.2} s",
            targets.len(),
            started.elapsed().as_secs_f64()
        );
        let (mut px, mut mm, mut deg) = (Vec::new(), Vec::new(), Vec::new());
        let mut diag = Vec::new();
        for (fit, truth) in fits.iter().zip(&truths) {
            let (a, b) = (
                camera_joints(&model, &fit.body),
                camera_joints(&model, truth),
            );
            let mapped: Vec<usize> = SMPL_FROM_BLAZEPOSE.iter().map(|e| e.smpl_joint).collect();
            let e2: f64 = mapped
                .iter()
                .map(|&j| {
                    let (p, q) = (fit.body.camera.project(a[j]), truth.camera.project(b[j]));
                    ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt()
                })
                .sum::<f64>()
                / mapped.len() as f64;
            px.push(e2);
            mm.push(1000.0 * mpjpe(&a, &b));
            // Diagnostics: the mapped joints alone, fit and BlazePose's metric ones, each
            // about the centroid.
            let centred = |p: &[[f64; 3]]| -> Vec<[f64; 3]> {
                let m: [f64; 3] = std::array::from_fn(|c| {
                    mapped.iter().map(|&j| p[j][c]).sum::<f64>() / mapped.len() as f64
                });
                mapped
                    .iter()
                    .map(|&j| std::array::from_fn(|c| p[j][c] - m[c]))
                    .collect()
            };
            let dist = |x: &[[f64; 3]], y: &[[f64; 3]]| -> f64 {
                x.iter()
                    .zip(y)
                    .map(|(p, q)| (0..3).map(|c| (p[c] - q[c]).powi(2)).sum::<f64>().sqrt())
                    .sum::<f64>()
                    / x.len() as f64
            };
            let t = &targets[mm.len() - 1];
            let blaze: Vec<[f64; 3]> = (0..24).map(|j| t.joints_3d[j].map(|v| v as f64)).collect();
            diag.push((
                1000.0 * dist(&centred(&a), &centred(&b)),
                1000.0 * dist(&centred(&blaze), &centred(&b)),
            ));
            deg.push(rotation_angle(fit.body.global_orient, truth.global_orient));
        }
        println!(
            "mapped joints about their centroid: fit median {:.0} mm, BlazePose's metric landmarks median {:.0} mm",
            median(diag.iter().map(|d| d.0).collect()),
            median(diag.iter().map(|d| d.1).collect())
        );
        let within = |v: &[f64], limit: f64| v.iter().filter(|&&x| x < limit).count();
        println!(
            "{} people: 2D joints median {:.2} px (of 256), MPJPE median {:.0} mm (mean {:.0}), root rotation median {:.1}° ({} of {} within 30°)",
            px.len(),
            median(px.clone()),
            median(mm.clone()),
            mm.iter().sum::<f64>() / mm.len() as f64,
            median(deg.clone()),
            within(&deg, 30.0),
            deg.len()
        );
        assert!(median(px.clone()) < 4.0, "2D: {px:?}");
        // BlazePose's metric landmarks are about 115 mm off on these renders (48 people);
        // the fit must not add to that.
        let fit_mapped = median(diag.iter().map(|d| d.0).collect());
        let blazepose = median(diag.iter().map(|d| d.1).collect());
        assert!(
            fit_mapped < 1.1 * blazepose,
            "fit {fit_mapped} mm, BlazePose {blazepose} mm"
        );
        let mean_mm = mm.iter().sum::<f64>() / mm.len() as f64;
        assert!(mean_mm < 140.0, "MPJPE: {mm:?}");
        assert!(median(deg.clone()) < 20.0, "root: {deg:?}");
    }
}

mod real_photos {
    use super::*;
    use avatargen::data::labels::read_dataset_json;
    use avatargen::io::images::read_png;
    use avatargen::labelling::label::{label_folder, LabelOptions, LabelRequest};
    use std::path::PathBuf;

    /// Photos that `make label-photos` (part of `make setup`) takes from registry wheels.
    fn photos() -> Option<PathBuf> {
        let dir =
            PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../target/label-example/photos");
        dir.join("bus.jpg").exists().then_some(dir)
    }

    #[test]
    fn whole_bodies_are_labelled_and_partial_ones_rejected() {
        let Some(dir) = photos() else {
            println!("skipped: no real photos (run `make label-photos`)");
            return;
        };
        let out = tempfile::tempdir().unwrap();
        let summary = label_folder(&LabelRequest {
            photos: dir,
            out: out.path().to_path_buf(),
            model: "default".into(),
            overwrite: false,
            options: LabelOptions {
                resolution: 128,
                ..LabelOptions::default()
            },
            progress: false,
        })
        .unwrap();
        println!("{summary:?}");
        assert_eq!((summary.photos, summary.labelled), (3, 1), "{summary:?}");
        let rejected = std::fs::read_to_string(out.path().join("rejected.json")).unwrap();
        let rejected: Vec<serde_json::Value> = serde_json::from_str(&rejected).unwrap();
        let reason = |file: &str| -> String {
            rejected
                .iter()
                .find(|r| r["file"].as_str().unwrap().ends_with(file))
                .map(|r| r["reason"].as_str().unwrap().to_string())
                .unwrap_or_default()
        };
        // Waist up: the legs are out of the frame.
        assert!(
            reason("zidane.jpg").contains("outside the frame"),
            "{rejected:?}"
        );
        assert!(reason("zidane.jpg").contains("ankle"), "{rejected:?}");
        assert!(
            reason("astronaut.png").starts_with("partial body"),
            "{rejected:?}"
        );
        // The bus photo's person: the label's body lies on the person left in the image.
        let entries = read_dataset_json(&out.path().join("dataset.json")).unwrap();
        let (name, label) = &entries[0];
        assert_eq!(name, "images/bus.png");
        let image = read_png(&out.path().join(name)).unwrap();
        let covered = body_on_person(&model(), label, &image);
        println!("bus.jpg: {covered:.3} of the body on the person");
        assert!(covered > 0.85, "{covered}");
    }
}
