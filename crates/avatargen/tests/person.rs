//! Finding the person in a photo: the Rust detector and the whole detector → landmarks →
//! tracked landmarks pipeline against MediaPipe's originals (the TFLite interpreter's
//! outputs, decoded in numpy, in `assets/keypoints/reference_detection.json`), its
//! agreement with itself under translation, and its answers on images without a person.

use avatargen::io::images::{read_png, RgbImage};
use avatargen::keypoints::detector::{detector_input, ssd_anchors, PoseDetector, ANCHOR_COUNT};
use avatargen::keypoints::{Person, PersonFinder, PoseLandmarker};
use serde_json::Value;
use std::path::PathBuf;
use std::sync::OnceLock;
use std::time::Instant;

fn keypoint_assets() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../assets/keypoints")
}

/// Loaded once: optimising the networks takes a while.
fn finder() -> &'static PersonFinder {
    static FINDER: OnceLock<PersonFinder> = OnceLock::new();
    FINDER.get_or_init(|| PersonFinder::load_default().unwrap())
}

fn fixture() -> &'static Value {
    static FIXTURE: OnceLock<Value> = OnceLock::new();
    FIXTURE.get_or_init(|| {
        let path = keypoint_assets().join("reference_detection.json");
        serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap()
    })
}

fn number(value: &Value) -> f64 {
    value
        .as_f64()
        .unwrap_or_else(|| panic!("reference_detection.json: {value} is not a number"))
}

fn numbers(value: &Value) -> Vec<f64> {
    value.as_array().unwrap().iter().map(number).collect()
}

fn reference_image() -> RgbImage {
    read_png(&keypoint_assets().join("reference.png")).unwrap()
}

/// A fixture case's input, built as the converter builds it.
fn case_image(case: &Value) -> RgbImage {
    let reference = reference_image();
    let canvas = &case["canvas"];
    if canvas.is_null() {
        return reference;
    }
    let fill = number(&canvas["fill"]) as u8;
    let mut image = RgbImage::filled(
        number(&canvas["width"]) as usize,
        number(&canvas["height"]) as usize,
        [fill; 3],
    );
    if let Some(at) = canvas["paste_at"].as_array() {
        image.paste(&reference, number(&at[0]) as usize, number(&at[1]) as usize);
    }
    image
}

fn cases() -> &'static Vec<Value> {
    fixture()["cases"].as_array().unwrap()
}

#[test]
fn anchors_match_mediapipes() {
    let anchors = ssd_anchors();
    assert_eq!(anchors.len(), ANCHOR_COUNT);
    assert_eq!(number(&fixture()["anchor_count"]) as usize, ANCHOR_COUNT);
    for probe in fixture()["anchors"].as_array().unwrap() {
        let anchor = anchors[number(&probe["index"]) as usize];
        assert!(
            (anchor.x as f64 - number(&probe["x"])).abs() < 1e-6,
            "{probe}"
        );
        assert!(
            (anchor.y as f64 - number(&probe["y"])).abs() < 1e-6,
            "{probe}"
        );
    }
}

#[test]
fn rust_detections_match_mediapipe_tflite() {
    let detector = &finder().detector;
    for case in cases() {
        let name = case["name"].as_str().unwrap();
        let image = case_image(case);
        let input = detector_input(&image).unwrap();
        let sum: f64 = input.iter().map(|&v| v as f64).sum();
        let expected_sum = number(&case["detector_input_sum"]);
        assert!(
            (sum - expected_sum).abs() < 1e-2,
            "{name}: input sum {sum}, reference {expected_sum}"
        );

        // The network: tract against TFLite on every anchor that passes the threshold.
        let raw = detector.run(&input).unwrap();
        let (mut worst_regressor, mut worst_logit) = (0f64, 0f64);
        for anchor in case["raw_anchors"].as_array().unwrap() {
            let i = number(&anchor["anchor"]) as usize;
            worst_logit = worst_logit.max((raw.logits[i] as f64 - number(&anchor["logit"])).abs());
            for (got, want) in raw.regressors[12 * i..12 * i + 12]
                .iter()
                .zip(numbers(&anchor["regressors"]))
            {
                worst_regressor = worst_regressor.max((*got as f64 - want).abs());
            }
        }
        let best = raw.logits.iter().fold(f32::MIN, |a, &b| a.max(b)) as f64;
        assert!((best - number(&case["best_logit"])).abs() < 1e-2, "{name}");
        let abs_sum: f64 = raw.regressors.iter().map(|v| v.abs() as f64).sum();
        let expected_abs_sum = number(&case["regressors_abs_sum"]);
        assert!(
            (abs_sum - expected_abs_sum).abs() < 1e-5 * expected_abs_sum,
            "{name}: |regressors| sum {abs_sum}, reference {expected_abs_sum}"
        );
        assert!(
            worst_regressor < 0.01 && worst_logit < 0.01,
            "{name}: regressors {worst_regressor}, logits {worst_logit}"
        );

        // Decoding, suppression and the letterbox: against the numpy reference.
        let found = detector.detect(&image).unwrap();
        let expected = case["detections"].as_array().unwrap();
        assert_eq!(found.len(), expected.len(), "{name}: {found:?}");
        let mut worst_px = 0f64;
        for (got, want) in found.iter().zip(expected) {
            assert!(
                (got.score as f64 - number(&want["score"])).abs() < 1e-3,
                "{name}"
            );
            let b = got.face_box;
            let want_box = numbers(&want["box"]);
            for (g, w) in [b.x_min, b.y_min, b.x_max, b.y_max].iter().zip(&want_box) {
                worst_px = worst_px.max((*g as f64 - w).abs());
            }
            for (g, w) in got
                .keypoints
                .iter()
                .zip(want["keypoints"].as_array().unwrap())
            {
                let w = numbers(w);
                worst_px = worst_px.max((g[0] as f64 - w[0]).abs().max((g[1] as f64 - w[1]).abs()));
            }
            let region = got.region();
            let roi = &case["detection_roi"];
            worst_px = worst_px
                .max((region.cx as f64 - number(&roi["cx"])).abs())
                .max((region.cy as f64 - number(&roi["cy"])).abs())
                .max((region.side as f64 - number(&roi["axis_aligned_side"])).abs());
            assert!((got.rotated_region().rotation as f64 - number(&roi["rotation"])).abs() < 1e-3);
        }
        eprintln!(
            "{name}: {} detection(s); |tract - TFLite| regressors {worst_regressor:.1e} px (224² input), \
             logits {worst_logit:.1e}; boxes, keypoints and crop within {worst_px:.1e} image px of the reference",
            found.len()
        );
        assert!(worst_px < 0.5, "{name}: {worst_px} px");
    }
}

fn find(image: &RgbImage) -> Option<Person> {
    finder().find(image).unwrap()
}

#[test]
fn found_people_match_mediapipe_tflite() {
    for case in cases() {
        let name = case["name"].as_str().unwrap();
        let image = case_image(case);
        let person = find(&image);
        if case["region"].is_null() {
            assert!(person.is_none(), "{name}: {person:?}");
            continue;
        }
        let person = person.unwrap_or_else(|| panic!("{name}: nobody found"));
        let region = &case["region"];
        let region_off = (person.region.cx as f64 - number(&region["cx"]))
            .abs()
            .max((person.region.cy as f64 - number(&region["cy"])).abs())
            .max((person.region.side as f64 - number(&region["side"])).abs());
        let mut worst_px = 0f64;
        for (got, want) in person
            .landmarks
            .points
            .iter()
            .zip(case["points"].as_array().unwrap())
        {
            let want = numbers(want);
            worst_px = worst_px.max((got.x as f64 - want[0]).hypot(got.y as f64 - want[1]));
            assert!((got.visibility as f64 - want[2]).abs() < 1e-3, "{name}");
            assert!((got.presence as f64 - want[3]).abs() < 1e-3, "{name}");
        }
        let mut worst_world = 0f64;
        for (got, want) in person.world.iter().zip(case["world"].as_array().unwrap()) {
            for (g, w) in got.iter().zip(numbers(want)) {
                worst_world = worst_world.max((*g as f64 - w).abs());
            }
        }
        let every = number(&case["mask_samples_every"]) as usize;
        let mut worst_mask = 0f64;
        for (row, values) in case["mask_samples"].as_array().unwrap().iter().enumerate() {
            for (col, want) in numbers(values).iter().enumerate() {
                let got = person
                    .mask
                    .at(every / 2 + col * every, every / 2 + row * every);
                worst_mask = worst_mask.max((got as f64 - want).abs());
            }
        }
        let mask_sum: f64 = person.mask.data.iter().map(|&v| v as f64).sum();
        let expected_mask_sum = number(&case["mask_sum"]);
        eprintln!(
            "{name}: crop within {region_off:.1e} px, landmarks within {worst_px:.1e} px, world within \
             {worst_world:.1e} m, mask within {worst_mask:.1e} (sum {mask_sum:.1} vs {expected_mask_sum:.1}) \
             of MediaPipe's TFLite pipeline"
        );
        assert!(region_off < 0.5, "{name}: crop {region_off} px off");
        assert!(worst_px < 0.5, "{name}: landmarks {worst_px} px off");
        assert!(
            worst_world < 1e-3,
            "{name}: world landmarks {worst_world} m off"
        );
        assert!(worst_mask < 1e-2, "{name}: mask {worst_mask} off");
        assert!((mask_sum - expected_mask_sum).abs() < 1e-3 * expected_mask_sum);
        assert_eq!(
            (person.mask.width, person.mask.height),
            (image.width, image.height)
        );
        assert!((person.landmarks.pose_score as f64 - number(&case["pose_score"])).abs() < 1e-4);
    }
}

#[test]
fn a_person_pasted_off_centre_is_found_where_it_was_pasted() {
    let reference = reference_image();
    let alone = find(&reference).expect("the reference person");
    let (dx, dy) = (131usize, 47usize);
    let mut canvas = RgbImage::filled(420, 330, [200, 200, 200]);
    canvas.paste(&reference, dx, dy);
    let pasted = find(&canvas).expect("the pasted person");
    let mut worst = 0f32;
    for (a, b) in alone.landmarks.points.iter().zip(&pasted.landmarks.points) {
        worst = worst.max((a.x + dx as f32 - b.x).hypot(a.y + dy as f32 - b.y));
    }
    let world = alone
        .world
        .iter()
        .zip(&pasted.world)
        .flat_map(|(a, b)| a.iter().zip(b).map(|(x, y)| (x - y).abs()))
        .fold(0f32, f32::max);
    eprintln!(
        "pasted at ({dx}, {dy}) on 420 × 330: landmarks within {worst:.2} px of the tight image's, shifted; \
         world landmarks within {world:.3} m"
    );
    assert!(worst < 3.0, "landmarks move by up to {worst} px");
    assert!(world < 0.05, "world landmarks move by up to {world} m");
    // The mask follows the person: inside the pasted square it is the tight image's.
    let (x, y) = (
        alone.landmarks.points[11].x as usize,
        alone.landmarks.points[11].y as usize,
    );
    assert!(alone.mask.at(x, y) > 0.5 && pasted.mask.at(x + dx, y + dy) > 0.5);
    assert_eq!(pasted.mask.at(2, 2), 0.0);
}

#[test]
fn images_without_a_person_give_none_and_empty_images_an_error() {
    assert!(find(&RgbImage::filled(300, 200, [128, 128, 128])).is_none());
    assert!(find(&RgbImage::filled(1, 1, [255, 255, 255])).is_none());
    let noise: Vec<u8> = (0..64 * 48 * 3).map(|i| (i * 97 % 251) as u8).collect();
    assert!(find(&RgbImage::new(64, 48, noise).unwrap()).is_none());
    let error = finder().find(&RgbImage::filled(0, 0, [0; 3])).unwrap_err();
    assert!(format!("{error:#}").contains("empty image"), "{error:#}");
    let error = finder()
        .detector
        .detect(&RgbImage::filled(0, 7, [0; 3]))
        .unwrap_err();
    assert!(format!("{error:#}").contains("empty image"), "{error:#}");
}

#[test]
fn a_missing_or_garbage_detector_is_one_error_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("no_such_detector.onnx");
    let message = format!("{:#}", PoseDetector::load(&missing).unwrap_err());
    assert!(message.contains("no_such_detector.onnx"), "{message}");
    assert!(message.contains("no such file"), "{message}");
    let garbage = dir.path().join("garbage.onnx");
    std::fs::write(&garbage, b"not a network").unwrap();
    let message = format!("{:#}", PoseDetector::load(&garbage).unwrap_err());
    assert!(message.contains("garbage.onnx"), "{message}");
    assert!(message.contains("not a readable ONNX model"), "{message}");
    // The landmark model is not a detector: its input shape is refused, naming the file.
    let landmarks = PoseLandmarker::default_path().unwrap();
    let message = format!("{:#}", PoseDetector::load(&landmarks).unwrap_err());
    assert!(message.contains("pose_landmark_full.onnx"), "{message}");
}

/// Timings, one thread (the test binary runs with RAYON/OMP threads as set by the caller):
/// the detector alone and the whole `find`, median of 5 on the 480 × 352 canvas.
#[test]
fn timing_of_detector_and_find() {
    let case = cases()
        .iter()
        .find(|c| !c["canvas"].is_null() && !c["region"].is_null())
        .unwrap();
    let image = case_image(case);
    let median = |run: &dyn Fn()| {
        let mut seconds: Vec<f64> = (0..5)
            .map(|_| {
                let start = Instant::now();
                run();
                start.elapsed().as_secs_f64()
            })
            .collect();
        seconds.sort_by(f64::total_cmp);
        1e3 * seconds[2]
    };
    let detect = median(&|| {
        finder().detector.detect(&image).unwrap();
    });
    let whole = median(&|| {
        finder().find(&image).unwrap().unwrap();
    });
    eprintln!(
        "{} × {}: detector (letterbox + network + decoding) median {detect:.1} ms; whole find \
         (detector + 2 landmark runs + mask) median {whole:.1} ms",
        image.width, image.height
    );
}
