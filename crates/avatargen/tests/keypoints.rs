//! The keypoint model: the Rust landmark network against MediaPipe's original (the TFLite
//! interpreter's outputs in `assets/keypoints/reference.json`), on synthetic images
//! against their exact projected SMPL joints, and its errors.

use avatargen::data::synth::{synthesize, SynthOptions};
use avatargen::io::images::read_png;
use avatargen::keypoints::blazepose::{
    decode, network_input, world_landmarks, PoseLandmarker, SquareRegion, BODY_LANDMARKS,
};
use avatargen::keypoints::joint_map::{positions, smpl_joints_from_landmarks, SMPL_FROM_BLAZEPOSE};
use avatargen::keypoints::pck::{
    pck, pckh_threshold_px, square_region_around, PckCounts, ENARF_MIN_CONFIDENCE,
};
use avatargen_body::skeleton::{JOINT_NAMES, NUM_JOINTS};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use std::time::Instant;

fn keypoint_assets() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../assets/keypoints")
}

/// Loaded once: optimising the network takes a while.
fn landmarker() -> &'static PoseLandmarker {
    static MODEL: OnceLock<PoseLandmarker> = OnceLock::new();
    MODEL.get_or_init(|| PoseLandmarker::load(&PoseLandmarker::default_path().unwrap()).unwrap())
}

fn number(value: &Value, what: &str) -> f64 {
    value
        .as_f64()
        .unwrap_or_else(|| panic!("reference.json: {what} is not a number"))
}

fn numbers(value: &Value, what: &str) -> Vec<f64> {
    value
        .as_array()
        .unwrap_or_else(|| panic!("reference.json: {what} is not an array"))
        .iter()
        .map(|v| number(v, what))
        .collect()
}

#[test]
fn rust_landmarks_match_mediapipe_tflite_on_the_reference_image() {
    let dir = keypoint_assets();
    let reference: Value =
        serde_json::from_slice(&std::fs::read(dir.join("reference.json")).unwrap()).unwrap();
    let image = read_png(&dir.join(reference["image"].as_str().unwrap())).unwrap();
    let cases = reference["cases"].as_array().unwrap();
    assert_eq!(cases.len(), 2);
    for case in cases {
        let name = case["region"]["name"].as_str().unwrap();
        let region = SquareRegion {
            cx: number(&case["region"]["cx"], "cx") as f32,
            cy: number(&case["region"]["cy"], "cy") as f32,
            side: number(&case["region"]["side"], "side") as f32,
        };
        // The crop: the same resampling as the converter's numpy version.
        let input = network_input(&image, region).unwrap();
        let sum: f64 = input.iter().map(|&v| v as f64).sum();
        let expected_sum = number(&case["input_sum"], "input_sum");
        assert!(
            (sum - expected_sum).abs() < 1e-2,
            "{name}: input sum {sum}, reference {expected_sum}"
        );

        // The network: tract against the TFLite interpreter, value by value.
        let raw = landmarker().run(&input).unwrap();
        let ld_3d = numbers(&case["ld_3d"], "ld_3d");
        assert_eq!(raw.landmarks.len(), ld_3d.len());
        let mut worst = [0f64; 5];
        for (i, (&got, &want)) in raw.landmarks.iter().zip(&ld_3d).enumerate() {
            worst[i % 5] = worst[i % 5].max((got as f64 - want).abs());
        }
        eprintln!(
            "{name}: |tract - TFLite| on ld_3d: x {:.1e}, y {:.1e}, z {:.1e} px, visibility {:.1e}, presence {:.1e} (logits)",
            worst[0], worst[1], worst[2], worst[3], worst[4]
        );
        assert!(
            worst[0] <= 0.01 && worst[1] <= 0.01,
            "{name}: landmarks differ by {worst:?} px"
        );
        assert!(
            worst[2] <= 0.05 && worst[3] <= 0.01 && worst[4] <= 0.01,
            "{name}: {worst:?}"
        );

        // The world landmarks and the person mask, the outputs the landmarks don't use.
        let world_3d = numbers(&case["world_3d"], "world_3d");
        assert_eq!(raw.world.len(), world_3d.len());
        let worst_world = raw
            .world
            .iter()
            .zip(&world_3d)
            .map(|(&got, &want)| (got as f64 - want).abs())
            .fold(0f64, f64::max);
        // The body's 33 are the first 33 triples, as the network gives them.
        let world = world_landmarks(&raw).unwrap();
        assert_eq!(world.concat(), raw.world[..3 * BODY_LANDMARKS]);
        let samples = numbers(&case["segmentation_samples"], "segmentation_samples");
        let mut worst_mask = 0f64;
        for (i, want) in samples.iter().enumerate() {
            let (row, col) = (4 + 8 * (i / 32), 4 + 8 * (i % 32));
            let got = raw.segmentation[row * 256 + col] as f64;
            let sigmoid = |v: f64| 1.0 / (1.0 + (-v).exp());
            worst_mask = worst_mask.max((sigmoid(got) - sigmoid(*want)).abs());
        }
        let mask_sum: f64 = raw
            .segmentation
            .iter()
            .map(|&v| 1.0 / (1.0 + (-(v as f64)).exp()))
            .sum();
        let expected_mask_sum = number(
            &case["segmentation_sigmoid_sum"],
            "segmentation_sigmoid_sum",
        );
        eprintln!(
            "{name}: |tract - TFLite| world_3d {worst_world:.1e} m, mask (after the sigmoid) {worst_mask:.1e}, \
             mask sum {mask_sum:.1} vs {expected_mask_sum:.1}"
        );
        assert!(
            worst_world < 1e-3,
            "{name}: world landmarks {worst_world} m off"
        );
        assert!(worst_mask < 1e-2, "{name}: mask {worst_mask} off");
        assert!((mask_sum - expected_mask_sum).abs() < 1e-3 * expected_mask_sum);

        // Decoding and mapping back: against MediaPipe's calculators written in numpy.
        let landmarks = decode(&raw, region).unwrap();
        let scale = region.side as f64 / 256.0;
        let points = case["points"].as_array().unwrap();
        assert_eq!(points.len(), BODY_LANDMARKS);
        let mut worst_px = 0f64;
        for (k, (got, want)) in landmarks.points.iter().zip(points).enumerate() {
            let want = numbers(want, "points");
            let off = (got.x as f64 - want[0]).hypot(got.y as f64 - want[1]);
            worst_px = worst_px.max(off);
            assert!(
                off <= 0.01 * scale,
                "{name}: landmark {k} at ({}, {}), reference ({}, {})",
                got.x,
                got.y,
                want[0],
                want[1]
            );
            assert!(
                (got.visibility as f64 - want[2]).abs() < 1e-3,
                "{name}: visibility {k}"
            );
            assert!(
                (got.presence as f64 - want[3]).abs() < 1e-3,
                "{name}: presence {k}"
            );
        }
        let score = number(&case["pose_score"], "pose_score");
        assert!((landmarks.pose_score as f64 - score).abs() < 1e-4);
        assert!(
            landmarks.pose_present(),
            "{name}: the reference person is not found"
        );
        eprintln!("{name}: landmarks within {worst_px:.1e} image px of MediaPipe's, pose score {score:.3}");
    }
}

/// Projected SMPL joints (x, y) per image of a synthetic dataset folder.
fn read_joints2d(dir: &Path) -> Vec<(String, [[f32; 2]; NUM_JOINTS])> {
    let json: Value =
        serde_json::from_slice(&std::fs::read(dir.join("joints2d.json")).unwrap()).unwrap();
    let names: Vec<&str> = json["joint_names"]
        .as_array()
        .unwrap()
        .iter()
        .map(|n| n.as_str().unwrap())
        .collect();
    assert_eq!(names, JOINT_NAMES);
    json["labels"]
        .as_array()
        .unwrap()
        .iter()
        .map(|entry| {
            let mut joints = [[0f32; 2]; NUM_JOINTS];
            for (j, p) in entry[1].as_array().unwrap().iter().enumerate() {
                joints[j] = [p[0].as_f64().unwrap() as f32, p[1].as_f64().unwrap() as f32];
            }
            (entry[0].as_str().unwrap().to_string(), joints)
        })
        .collect()
}

fn median(mut values: Vec<f64>) -> f64 {
    values.sort_by(|a, b| a.total_cmp(b));
    values[values.len() / 2]
}

#[test]
fn pck_on_synthetic_people_is_high_and_collapses_with_shuffled_labels() {
    let dir = tempfile::tempdir().unwrap();
    synthesize(&SynthOptions {
        out: dir.path().to_path_buf(),
        count: 8,
        resolution: 256,
        seed: 31,
        progress: false,
        ..SynthOptions::default()
    })
    .unwrap();
    let labels = read_joints2d(dir.path());
    assert_eq!(labels.len(), 8);

    let mut detected = Vec::new();
    let mut seconds = Vec::new();
    let mut framing_ratio = Vec::new();
    for (name, joints) in &labels {
        let image = read_png(&dir.path().join(name)).unwrap();
        let region = square_region_around(joints);
        let start = Instant::now();
        let landmarks = landmarker().landmarks(&image, region).unwrap();
        seconds.push(start.elapsed().as_secs_f64());
        assert!(landmarks.pose_present(), "{name}: no person found");
        detected.push(smpl_joints_from_landmarks(&landmarks));
        // The square MediaPipe would track this person with next: 2.5 × the distance of
        // auxiliary landmarks 33 (centre) and 34 (scale point), in image pixels.
        let raw = landmarker()
            .run(&network_input(&image, region).unwrap())
            .unwrap();
        let aux = |k: usize| [raw.landmarks[5 * k], raw.landmarks[5 * k + 1]];
        let (a, b) = (aux(33), aux(34));
        let mediapipe_side = 2.5 * (a[0] - b[0]).hypot(a[1] - b[1]) * region.side / 256.0;
        framing_ratio.push((mediapipe_side / region.side) as f64);
    }

    // PCKh@0.5 per image against its own labels, then against another image's.
    let count = |shift: usize, min_visibility: f32| {
        let mut total = PckCounts::default();
        for (i, found) in detected.iter().enumerate() {
            let reference = &labels[(i + shift) % labels.len()].1;
            total += pck(
                &positions(found, min_visibility),
                reference,
                pckh_threshold_px(reference),
            );
        }
        total
    };
    let own = count(0, 0.0);
    let shuffled = count(3, 0.0);
    let own_confident = count(0, ENARF_MIN_CONFIDENCE);
    let shuffled_confident = count(3, ENARF_MIN_CONFIDENCE);
    let thresholds: Vec<f64> = labels
        .iter()
        .map(|(_, j)| pckh_threshold_px(j) as f64)
        .collect();
    eprintln!(
        "PCKh@0.5 on 8 synthetic 256² images (threshold median {:.1} px): own labels {:.3} ({}/{}), shuffled {:.3} ({}/{}); \
         joints with visibility ≥ {ENARF_MIN_CONFIDENCE}: own {:.3} ({}/{}), shuffled {:.3} ({}/{})",
        median(thresholds),
        own.fraction().unwrap(),
        own.correct,
        own.total,
        shuffled.fraction().unwrap(),
        shuffled.correct,
        shuffled.total,
        own_confident.fraction().unwrap(),
        own_confident.correct,
        own_confident.total,
        shuffled_confident.fraction().unwrap(),
        shuffled_confident.correct,
        shuffled_confident.total,
    );

    // Per joint: PCK and the mean offset (detected − SMPL) in units of the threshold.
    for entry in SMPL_FROM_BLAZEPOSE {
        let j = entry.smpl_joint;
        let (mut correct, mut offset) = (0, [0f64; 2]);
        for (found, (_, joints)) in detected.iter().zip(&labels) {
            let d = found[j].unwrap();
            let threshold = pckh_threshold_px(joints) as f64;
            let (dx, dy) = ((d.x - joints[j][0]) as f64, (d.y - joints[j][1]) as f64);
            correct += (dx.hypot(dy) < threshold) as usize;
            offset[0] += dx / threshold / labels.len() as f64;
            offset[1] += dy / threshold / labels.len() as f64;
        }
        eprintln!(
            "  {:15} {:?}: {correct}/8 correct, mean offset ({:+.2}, {:+.2}) thresholds",
            JOINT_NAMES[j], entry.agreement, offset[0], offset[1]
        );
    }
    // Hips: how far apart the detected ones are relative to SMPL's.
    let hip_width: Vec<f64> = detected
        .iter()
        .zip(&labels)
        .map(|(found, (_, joints))| {
            let (l, r) = (found[1].unwrap(), found[2].unwrap());
            let detected = ((l.x - r.x) as f64).hypot((l.y - r.y) as f64);
            let smpl =
                ((joints[1][0] - joints[2][0]) as f64).hypot((joints[1][1] - joints[2][1]) as f64);
            detected / smpl
        })
        .collect();
    eprintln!(
        "  detected hip width / SMPL hip width: median {:.2}; MediaPipe's own tracking square / ours: median {:.2}",
        median(hip_width),
        median(framing_ratio)
    );
    eprintln!(
        "  landmark inference (crop + network + decoding), one image, one thread: median {:.1} ms",
        1e3 * median(seconds)
    );

    let own_fraction = own.fraction().unwrap();
    assert!(
        own_fraction > 0.8,
        "PCK against the true joints is {own_fraction}"
    );
    assert!(
        shuffled.fraction().unwrap() < 0.5 * own_fraction,
        "PCK with shuffled labels is {:?}, with the true ones {own_fraction}",
        shuffled.fraction()
    );
}

#[test]
fn a_missing_or_garbage_model_is_one_error_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("no_such_model.onnx");
    let message = format!("{:#}", PoseLandmarker::load(&missing).unwrap_err());
    assert!(message.contains("no_such_model.onnx"), "{message}");
    assert!(message.contains("no such file"), "{message}");

    let garbage = dir.path().join("garbage.onnx");
    std::fs::write(&garbage, b"this is not an ONNX model at all").unwrap();
    let message = format!("{:#}", PoseLandmarker::load(&garbage).unwrap_err());
    assert!(message.contains("garbage.onnx"), "{message}");
    assert!(message.contains("not a readable ONNX model"), "{message}");
    assert_eq!(message.matches("garbage.onnx").count(), 1, "{message}");
}

#[test]
fn without_the_mask_the_landmarks_and_world_points_are_the_same() {
    let image = read_png(&keypoint_assets().join("reference.png")).unwrap();
    let region = SquareRegion::around_image(image.width, image.height);
    let lean = PoseLandmarker::load_without_mask(&PoseLandmarker::default_path().unwrap()).unwrap();
    let without = lean.run_on(&image, region).unwrap();
    let with = landmarker().run_on(&image, region).unwrap();
    assert!(without.segmentation.is_empty());
    assert_eq!(with.segmentation.len(), 256 * 256);
    assert_eq!(without.landmarks, with.landmarks);
    assert_eq!(without.world, with.world);
    assert_eq!(without.pose_flag, with.pose_flag);
}
