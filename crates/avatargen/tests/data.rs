//! Datasets: label files, validation errors, folder and zip storage, the loader, flip
//! augmentation, and the synthetic generator's ground truth.

use avatargen::data::dataset::{Dataset, OpenOptions};
use avatargen::data::error::Problem;
use avatargen::data::flip::{flip_gray, flip_image};
use avatargen::data::labels::{read_dataset_json, write_dataset_json, Label};
use avatargen::data::loader::{tensor_to_image, BatchLoader, LoaderOptions};
use avatargen::data::posed::{iou, pose_labels, silhouette_mask};
use avatargen::data::sampler::{view_yaw, YawRebalance};
use avatargen::data::synth::{
    read_depth_png, synthesize, CameraChoice, Lighting, SynthOptions, Synthesizer,
};
use avatargen::data::{check_dataset, CheckOptions};
use avatargen::io::images::{read_png, write_png, RgbImage};
use avatargen_body::skeleton::MIRROR_JOINT;
use avatargen_body::{BodyModel, BodyPose};
use avatargen_geometry::camera::Camera;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};

const SYNTH_RESOLUTION: usize = 128;
const SYNTH_COUNT: usize = 24;

/// One synthetic dataset shared by the tests that read it.
fn synthetic() -> &'static Path {
    static DIR: OnceLock<tempfile::TempDir> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        synthesize(&SynthOptions {
            out: dir.path().to_path_buf(),
            count: SYNTH_COUNT,
            resolution: SYNTH_RESOLUTION,
            seed: 11,
            progress: false,
            ..SynthOptions::default()
        })
        .unwrap();
        dir
    })
    .path()
}

fn model() -> BodyModel {
    BodyModel::load_named("default").unwrap()
}

fn read_mask(path: &Path) -> Vec<u8> {
    // Grey PNGs come back as RGB with equal channels.
    read_png(path)
        .unwrap()
        .data
        .iter()
        .step_by(3)
        .copied()
        .collect()
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

#[test]
fn synthetic_joints_fall_inside_masks() {
    let dir = synthetic();
    let joints = json(&dir.join("joints2d.json"));
    let rows = joints["labels"].as_array().unwrap();
    assert_eq!(rows.len(), SYNTH_COUNT);
    for row in rows {
        let name = row[0].as_str().unwrap();
        let mask = read_mask(&dir.join(name.replace("images/", "masks/")));
        for (j, p) in row[1].as_array().unwrap().iter().enumerate() {
            let (x, y) = (p[0].as_f64().unwrap(), p[1].as_f64().unwrap());
            let r = SYNTH_RESOLUTION as f64;
            assert!(
                x >= 0.0 && y >= 0.0 && x < r && y < r,
                "{name} joint {j} at {x},{y}"
            );
            let m = mask[y as usize * SYNTH_RESOLUTION + x as usize];
            assert!(
                m > 0,
                "{name}: joint {j} at ({x:.1}, {y:.1}) is outside the mask"
            );
        }
    }
}

#[test]
fn synthetic_body_outline_matches_mask_and_depth_is_metric() {
    let dir = synthetic();
    let labels = read_dataset_json(&dir.join("dataset.json")).unwrap();
    let meta = json(&dir.join("synth.json"));
    let images = meta["images"].as_array().unwrap();
    let model = model();
    let refs: Vec<&Label> = labels.iter().map(|(_, l)| l).collect();
    let bodies = pose_labels(&model, &refs).unwrap();
    let (mut tight, mut loose, mut worst) = (0, 0, 1.0f64);
    for (((name, label), body), m) in labels.iter().zip(&bodies).zip(images) {
        assert_eq!(m[0].as_str().unwrap(), name);
        let mask: Vec<bool> = read_mask(&dir.join(name.replace("images/", "masks/")))
            .iter()
            .map(|&v| v >= 128)
            .collect();
        let body_mask = silhouette_mask(&body.mesh, &label.camera(), SYNTH_RESOLUTION).unwrap();
        let score = iou(&mask, &body_mask);
        if m[1]["loose"].as_bool().unwrap() {
            loose += 1;
            // Loose garments only add to the body.
            assert!(score > 0.5, "{name}: IoU {score}");
        } else {
            tight += 1;
            worst = worst.min(score);
            assert!(score >= 0.9, "{name}: IoU {score} without loose garments");
        }
        // Depth: metres, present exactly where the mask is, near the camera distance.
        let (side, depth) = read_depth_png(&dir.join(name.replace("images/", "depth/"))).unwrap();
        assert_eq!(side, SYNTH_RESOLUTION);
        let camera = label.camera();
        let centre = camera.world_to_camera(body.joints[0])[2];
        for (d, &inside) in depth.iter().zip(&mask) {
            if inside {
                assert!(
                    (d - centre).abs() < 1.0,
                    "{name}: depth {d} vs pelvis {centre}"
                );
            }
        }
    }
    assert!(tight >= 4 && loose >= 4, "tight {tight}, loose {loose}");
    println!("{tight} images without loose garments: lowest body/mask IoU {worst:.3}");
}

#[test]
fn synthetic_views_are_mostly_frontal_with_side_and_back_views() {
    let labels = read_dataset_json(&synthetic().join("dataset.json")).unwrap();
    let yaws: Vec<f32> = labels
        .iter()
        .map(|(_, l)| view_yaw(l).to_degrees())
        .collect();
    let front = yaws.iter().filter(|y| y.abs() < 45.0).count();
    let other = yaws.len() - front;
    assert!(front > other / 2 && other > 0, "{yaws:?}");
}

#[test]
fn label_round_trip_through_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let mut body = BodyPose::default();
    for (i, v) in body.body_pose.iter_mut().enumerate() {
        *v = (i as f32 * 0.37).sin() * 0.5;
    }
    body.scale = 1.13;
    body.transl = [0.1, -0.2, 0.03];
    body.global_orient = [0.1, 2.0, -0.2];
    body.betas = (0..10).map(|i| i as f32 * 0.1 - 0.4).collect();
    let labels: Vec<(String, Label)> = (0..5)
        .map(|i| {
            let camera = Camera::orbit(i as f32, 0.1, 2.7, [0.0, 0.1, 0.0], 18.0).unwrap();
            (format!("images/{i}.png"), Label::new(&camera, body.clone()))
        })
        .collect();
    let path = dir.path().join("dataset.json");
    write_dataset_json(&path, &labels).unwrap();
    assert_eq!(read_dataset_json(&path).unwrap(), labels);
    // The GETAvatar layout reads with scale 1 and no translation, and writes as AG3D.
    let mut floats = labels[0].1.to_floats();
    floats.drain(25..29);
    std::fs::write(
        &path,
        serde_json::json!({"labels": [["a.png", floats]]}).to_string(),
    )
    .unwrap();
    let read = read_dataset_json(&path).unwrap();
    assert_eq!(read[0].1.body.scale, 1.0);
    assert_eq!(read[0].1.body.transl, [0.0; 3]);
    assert_eq!(read[0].1.body.body_pose, body.body_pose);
    assert_eq!(read[0].1.to_floats().len(), 111);
}

#[test]
fn flipping_image_and_label_agrees_with_rendering_the_mirrored_label() {
    let model = model();
    let mut body = avatargen_body::assets::asset_pose("walk").unwrap();
    body.set_joint(16, [0.0, 0.0, 0.3]); // left arm up, right arm down: very asymmetric
    body.global_orient = [0.05, 0.4, 0.0];
    body.transl = [0.05, 0.0, 0.02];
    let camera = Camera::orbit(0.5, 0.1, 5.0, [0.1, 0.0, 0.0], 25.0).unwrap();
    let label = Label::new(&camera, body);
    let flipped = label.flipped();
    let r = 160;
    let bodies = pose_labels(&model, &[&label, &flipped]).unwrap();
    let mask = silhouette_mask(&bodies[0].mesh, &label.camera(), r).unwrap();
    let mirrored_mask = silhouette_mask(&bodies[1].mesh, &flipped.camera(), r).unwrap();
    let as_bytes = |m: &[bool]| m.iter().map(|&b| b as u8).collect::<Vec<u8>>();
    let flipped_mask: Vec<bool> = flip_gray(&as_bytes(&mask), r)
        .iter()
        .map(|&b| b == 1)
        .collect();
    let score = iou(&flipped_mask, &mirrored_mask);
    assert!(score > 0.97, "IoU {score}");
    // The mirrored body's joint j is where the flipped image shows joint mirror(j).
    for (j, &m) in MIRROR_JOINT.iter().enumerate() {
        let (x, y, _) = label.camera().project(bodies[0].joints[m], r, r).unwrap();
        let (x2, y2, _) = flipped.camera().project(bodies[1].joints[j], r, r).unwrap();
        assert!(
            (x2 - (r as f32 - x)).abs() < 0.5 && (y2 - y).abs() < 0.5,
            "joint {j}"
        );
    }
}

/// A small hand-made dataset: `count` images of `side`² with distinct colours.
fn tiny_dataset(dir: &Path, count: usize, side: usize) -> Vec<(String, Label)> {
    let labels: Vec<(String, Label)> = (0..count)
        .map(|i| {
            let yaw = i as f32 * 0.9;
            let camera = Camera::orbit(yaw, 0.05, 4.0, [0.0; 3], 20.0).unwrap();
            let mut body = BodyPose::default();
            body.set_joint(16, [0.0, 0.0, -0.3 * i as f32]);
            (format!("img/{i:03}.png"), Label::new(&camera, body))
        })
        .collect();
    for (i, (name, _)) in labels.iter().enumerate() {
        let mut image = RgbImage::filled(side, side, [(i * 40) as u8, 90, 200]);
        image.set_pixel(0, side / 2, [255, 0, 0]); // marks the left edge for flips
        write_png(&dir.join(name), &image).unwrap();
    }
    write_dataset_json(&dir.join("dataset.json"), &labels).unwrap();
    labels
}

fn rewrite_labels(dir: &Path, edit: impl Fn(&mut Vec<serde_json::Value>)) {
    let path = dir.join("dataset.json");
    let mut root = json(&path);
    let labels = root["labels"].as_array_mut().unwrap();
    edit(labels);
    std::fs::write(&path, root.to_string()).unwrap();
}

/// Opens `dir` strictly (must fail naming `entry` with a problem `matches`) and with
/// skip_bad (must keep the others).
fn expect_bad(dir: &Path, entry: &str, count: usize, matches: impl Fn(&Problem) -> bool) {
    let error = Dataset::open(dir, &OpenOptions::default()).unwrap_err();
    let message = error.to_string();
    assert!(message.contains(entry), "{message}");
    assert!(message.contains("--skip-bad"), "{message}");
    let errors = error.entry_errors();
    assert_eq!(errors.len(), 1, "{message}");
    assert_eq!(errors[0].entry, entry);
    assert!(matches(&errors[0].problem), "{message}");
    let options = OpenOptions {
        skip_bad: true,
        ..OpenOptions::default()
    };
    let dataset = Dataset::open(dir, &options).unwrap();
    assert_eq!(dataset.len(), count - 1);
    assert_eq!(dataset.skipped().len(), 1);
    assert_eq!(dataset.skipped()[0].entry, entry);
}

#[test]
fn absurd_labels_tiny_or_huge_images_and_respelled_duplicates_are_refused_naming_the_entry() {
    let fresh = || {
        let dir = tempfile::tempdir().unwrap();
        tiny_dataset(dir.path(), 4, 32);
        dir
    };
    let e = "img/002.png";
    // Finite but absurd label values (AG3D floats: camera 0..25, scale 25, transl 26..29,
    // global_orient 29..32, body_pose 32..101, betas 101..111).
    for (index, value, field) in [
        (25, 1e5, "scale"),
        (26, 1e6, "transl"),
        (30, 1e4, "global_orient"),
        (40, 1e4, "body_pose"),
        (105, 1e4, "betas"),
        (3, 1e7, "camera position x"),
        (16, 1e9, "camera fx/W"),
    ] {
        let d = fresh();
        rewrite_labels(d.path(), |l| l[2][1][index] = serde_json::json!(value));
        expect_bad(
            d.path(),
            e,
            4,
            |p| matches!(p, Problem::OutOfRange { field: f, .. } if f == field),
        );
    }

    // One file listed again under other spellings.
    for spelling in ["./img/002.png", "img//002.png", "img/./002.png"] {
        let d = fresh();
        rewrite_labels(d.path(), |l| {
            let mut again = l[2].clone();
            again[0] = serde_json::json!(spelling);
            l.push(again);
        });
        expect_bad(d.path(), spelling, 5, |p| {
            *p == Problem::Duplicate("img/002.png".into())
        });
    }

    // A 1.5 KB PNG whose header claims 20000x20000: refused from the header.
    let d = fresh();
    let mut bytes = Vec::new();
    {
        let mut encoder = png::Encoder::new(&mut bytes, 20000, 20000);
        encoder.set_color(png::ColorType::Rgb);
        let mut writer = encoder.write_header().unwrap();
        writer
            .write_chunk(
                png::chunk::IDAT,
                &[0x78, 0x9c, 0x03, 0x00, 0x00, 0x00, 0x00, 0x01],
            )
            .unwrap();
    }
    std::fs::write(d.path().join(e), &bytes).unwrap();
    expect_bad(
        d.path(),
        e,
        4,
        |p| matches!(p, Problem::UnreadableImage(m) if m.contains("20000x20000") && m.contains("8192x8192")),
    );

    // A dataset of 1x1 images is refused, not upsampled.
    let d = tempfile::tempdir().unwrap();
    tiny_dataset(d.path(), 3, 1);
    let error = Dataset::open(d.path(), &OpenOptions::default()).unwrap_err();
    assert_eq!(error.entry_errors().len(), 3, "{error}");
    assert!(
        error.to_string().contains("img/000.png") && error.to_string().contains("at least 8x8"),
        "{error}"
    );
}

#[test]
fn each_malformed_input_gives_its_error() {
    let fresh = || {
        let dir = tempfile::tempdir().unwrap();
        tiny_dataset(dir.path(), 4, 32);
        dir
    };
    let e = "img/002.png";
    let valid = fresh();
    assert_eq!(
        Dataset::open(valid.path(), &OpenOptions::default())
            .unwrap()
            .len(),
        4
    );

    let d = fresh();
    std::fs::remove_file(d.path().join(e)).unwrap();
    expect_bad(d.path(), e, 4, |p| *p == Problem::MissingImage);

    let d = fresh();
    std::fs::write(d.path().join(e), b"\x89PNG\r\n\x1a\nbroken").unwrap();
    expect_bad(d.path(), e, 4, |p| matches!(p, Problem::UnreadableImage(_)));

    let d = fresh();
    std::fs::write(d.path().join(e), b"GIF89a").unwrap();
    expect_bad(d.path(), e, 4, |p| matches!(p, Problem::UnreadableImage(_)));

    let d = fresh();
    write_png(&d.path().join(e), &RgbImage::filled(48, 48, [0, 0, 0])).unwrap();
    expect_bad(d.path(), e, 4, |p| {
        matches!(p, Problem::WrongSize { width: 48, .. })
    });

    let d = fresh();
    write_png(&d.path().join(e), &RgbImage::filled(32, 16, [0, 0, 0])).unwrap();
    expect_bad(d.path(), e, 4, |p| {
        matches!(p, Problem::WrongSize { height: 16, .. })
    });

    let d = fresh();
    rewrite_labels(d.path(), |l| {
        l[2][1].as_array_mut().unwrap().pop();
    });
    expect_bad(d.path(), e, 4, |p| *p == Problem::LabelLength(110));

    // Python's json writes NaN and Infinity as bare words.
    let d = fresh();
    rewrite_labels(d.path(), |l| l[2][1][40] = serde_json::json!("HERE"));
    let text = std::fs::read_to_string(d.path().join("dataset.json")).unwrap();
    std::fs::write(
        d.path().join("dataset.json"),
        text.replace("\"HERE\"", "NaN"),
    )
    .unwrap();
    expect_bad(
        d.path(),
        e,
        4,
        |p| matches!(p, Problem::NonFinite { field, value } if field.contains("body_pose[8]") && value.is_nan()),
    );

    let d = fresh();
    rewrite_labels(d.path(), |l| l[2][1][26] = serde_json::json!("HERE"));
    let text = std::fs::read_to_string(d.path().join("dataset.json")).unwrap();
    std::fs::write(
        d.path().join("dataset.json"),
        text.replace("\"HERE\"", "-Infinity"),
    )
    .unwrap();
    expect_bad(
        d.path(),
        e,
        4,
        |p| matches!(p, Problem::NonFinite { field, .. } if field.starts_with("transl[0]")),
    );

    // A value beyond f32's range is infinite too.
    let d = fresh();
    rewrite_labels(d.path(), |l| l[2][1][105] = serde_json::json!(1e39));
    expect_bad(
        d.path(),
        e,
        4,
        |p| matches!(p, Problem::NonFinite { field, .. } if field.starts_with("betas[4]")),
    );

    // A scaled rotation is not a rigid transform.
    let d = fresh();
    rewrite_labels(d.path(), |l| {
        for k in [0, 1, 2] {
            let v = l[2][1][k].as_f64().unwrap();
            l[2][1][k] = serde_json::json!(v * 1.1);
        }
    });
    expect_bad(
        d.path(),
        e,
        4,
        |p| matches!(p, Problem::Camera(m) if m.contains("orthonormal")),
    );

    // A reflection neither.
    let d = fresh();
    rewrite_labels(d.path(), |l| {
        for k in [0, 4, 8] {
            let v = l[2][1][k].as_f64().unwrap();
            l[2][1][k] = serde_json::json!(-v);
        }
    });
    expect_bad(
        d.path(),
        e,
        4,
        |p| matches!(p, Problem::Camera(m) if m.contains("determinant")),
    );

    let d = fresh();
    rewrite_labels(d.path(), |l| l[2][1][25] = serde_json::json!(0.0));
    expect_bad(d.path(), e, 4, |p| *p == Problem::Scale(0.0));

    let d = fresh();
    rewrite_labels(d.path(), |l| l.push(l[2].clone()));
    let error = Dataset::open(d.path(), &OpenOptions::default()).unwrap_err();
    assert_eq!(
        error.entry_errors()[0].problem,
        Problem::Duplicate("img/002.png".into())
    );

    let d = fresh();
    rewrite_labels(d.path(), |l| l[2][0] = serde_json::json!("../outside.png"));
    let error = Dataset::open(d.path(), &OpenOptions::default()).unwrap_err();
    assert!(error.to_string().contains("../outside.png"), "{error}");

    // Several bad entries: all counted, the first few named.
    let d = fresh();
    for i in 0..3 {
        std::fs::remove_file(d.path().join(format!("img/{i:03}.png"))).unwrap();
    }
    let error = Dataset::open(d.path(), &OpenOptions::default()).unwrap_err();
    assert_eq!(error.entry_errors().len(), 3);
    assert!(error.to_string().contains("3 bad entries"), "{error}");

    // Not a dataset at all.
    let d = tempfile::tempdir().unwrap();
    let error = Dataset::open(d.path(), &OpenOptions::default()).unwrap_err();
    assert!(error.to_string().contains("dataset.json"), "{error}");
    let garbage = d.path().join("x.zip");
    std::fs::write(&garbage, b"not a zip").unwrap();
    let error = Dataset::open(&garbage, &OpenOptions::default()).unwrap_err();
    assert!(error.to_string().contains("x.zip"), "{error}");
}

fn zip_folder(dir: &Path, zip_path: &Path, prefix: &str) {
    let file = std::fs::File::create(zip_path).unwrap();
    let mut zip = zip::ZipWriter::new(file);
    let options =
        zip::write::FileOptions::default().compression_method(zip::CompressionMethod::Stored);
    let mut stack = vec![dir.to_path_buf()];
    let mut files: Vec<PathBuf> = Vec::new();
    while let Some(d) = stack.pop() {
        for entry in std::fs::read_dir(d).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                stack.push(path);
            } else {
                files.push(path);
            }
        }
    }
    files.sort();
    for path in files {
        let name = path
            .strip_prefix(dir)
            .unwrap()
            .to_string_lossy()
            .replace('\\', "/");
        zip.start_file(format!("{prefix}{name}"), options).unwrap();
        zip.write_all(&std::fs::read(&path).unwrap()).unwrap();
    }
    zip.finish().unwrap();
}

fn batch_values(loader: &mut BatchLoader) -> (Vec<f32>, Vec<f32>, Vec<f32>, Vec<usize>) {
    let b = loader.next_batch().unwrap();
    let flat = |t: &tch::Tensor| Vec::<f32>::try_from(t.flatten(0, -1)).unwrap();
    (
        flat(&b.images),
        flat(&b.cameras),
        flat(&b.bodies),
        b.indices,
    )
}

#[test]
fn zip_and_folder_forms_load_the_same_data() {
    let dir = tempfile::tempdir().unwrap();
    let folder = dir.path().join("set");
    tiny_dataset(&folder, 6, 24);
    let zipped = dir.path().join("set.zip");
    zip_folder(&folder, &zipped, "");
    let nested = dir.path().join("nested.zip");
    zip_folder(&folder, &nested, "set/");
    let a = Dataset::open(&folder, &OpenOptions::default()).unwrap();
    let options = LoaderOptions {
        batch_size: 4,
        seed: 5,
        workers: 2,
        ..LoaderOptions::default()
    };
    let mut la = BatchLoader::new(Arc::new(a.clone()), &options).unwrap();
    let expected: Vec<_> = (0..3).map(|_| batch_values(&mut la)).collect();
    for path in [&zipped, &nested] {
        let b = Dataset::open(path, &OpenOptions::default()).unwrap();
        assert!(b.source().is_zip());
        assert_eq!(a.entries(), b.entries());
        assert_eq!(a.resolution(), b.resolution());
        for i in 0..a.len() {
            assert_eq!(a.load_image(i).unwrap(), b.load_image(i).unwrap());
        }
        let mut lb = BatchLoader::new(Arc::new(b), &options).unwrap();
        for e in &expected {
            assert_eq!(&batch_values(&mut lb), e);
        }
    }
    // A missing image inside a zip is reported like in a folder.
    let broken = dir.path().join("broken.zip");
    std::fs::remove_file(folder.join("img/001.png")).unwrap();
    zip_folder(&folder, &broken, "");
    let error = Dataset::open(&broken, &OpenOptions::default()).unwrap_err();
    assert_eq!(error.entry_errors()[0].entry, "img/001.png");
    assert_eq!(error.entry_errors()[0].problem, Problem::MissingImage);
}

#[test]
fn jpeg_images_load() {
    let dir = tempfile::tempdir().unwrap();
    let labels = tiny_dataset(dir.path(), 2, 16);
    let name = labels[1].0.replace(".png", ".jpg");
    let pixels: Vec<u8> = (0..16 * 16).flat_map(|_| [200u8, 40, 40]).collect();
    jpeg_encoder::Encoder::new_file(dir.path().join(&name), 95)
        .unwrap()
        .encode(&pixels, 16, 16, jpeg_encoder::ColorType::Rgb)
        .unwrap();
    let mut relabelled = labels.clone();
    relabelled[1].0 = name;
    write_dataset_json(&dir.path().join("dataset.json"), &relabelled).unwrap();
    let dataset = Dataset::open(dir.path(), &OpenOptions::default()).unwrap();
    let image = dataset.load_image(1).unwrap();
    let p = image.pixel(8, 8);
    assert!(
        (p[0] as i32 - 200).abs() < 8 && (p[1] as i32 - 40).abs() < 8,
        "{p:?}"
    );
}

#[test]
fn a_loader_started_at_a_batch_gives_the_stream_from_there() {
    let dir = tempfile::tempdir().unwrap();
    tiny_dataset(dir.path(), 5, 16);
    let dataset = Arc::new(Dataset::open(dir.path(), &OpenOptions::default()).unwrap());
    let options = |workers, start_batch| LoaderOptions {
        batch_size: 3,
        seed: 4,
        workers,
        start_batch,
        ..LoaderOptions::default()
    };
    let mut whole = BatchLoader::new(Arc::clone(&dataset), &options(1, 0)).unwrap();
    let stream: Vec<_> = (0..9)
        .map(|_| {
            let b = whole.next_batch().unwrap();
            (b.indices, b.flipped)
        })
        .collect();
    // Started at batch 6 (a resume at step 6), across epochs (5 images, 3 a batch).
    for workers in [1, 2] {
        let mut resumed = BatchLoader::new(Arc::clone(&dataset), &options(workers, 6)).unwrap();
        for expected in &stream[6..] {
            let b = resumed.next_batch().unwrap();
            assert_eq!(&(b.indices, b.flipped), expected, "{workers} workers");
        }
    }
}

#[test]
fn loader_batches_flip_consistently_and_follow_the_seed() {
    let dir = tempfile::tempdir().unwrap();
    tiny_dataset(dir.path(), 5, 20);
    let dataset = Arc::new(Dataset::open(dir.path(), &OpenOptions::default()).unwrap());
    let options = |workers| LoaderOptions {
        batch_size: 3,
        seed: 9,
        workers,
        flip: true,
        ..LoaderOptions::default()
    };
    let mut one = BatchLoader::new(Arc::clone(&dataset), &options(1)).unwrap();
    let mut three = BatchLoader::new(Arc::clone(&dataset), &options(3)).unwrap();
    let (mut flips, mut plain) = (0, 0);
    for _ in 0..10 {
        let a = one.next_batch().unwrap();
        let b = three.next_batch().unwrap();
        assert_eq!(a.indices, b.indices);
        assert_eq!(a.flipped, b.flipped);
        assert_eq!(a.images.size(), vec![3, 3, 20, 20]);
        for k in 0..3 {
            let entry = dataset.entry(a.indices[k]);
            let original = dataset.load_image(a.indices[k]).unwrap();
            let image = tensor_to_image(&a.images.get(k as i64));
            let camera = Vec::<f32>::try_from(a.cameras.get(k as i64)).unwrap();
            let body = Vec::<f32>::try_from(a.bodies.get(k as i64)).unwrap();
            if a.flipped[k] {
                flips += 1;
                assert_eq!(image, flip_image(&original));
                let mirrored = entry.label.flipped();
                assert_eq!(camera, mirrored.camera.to_vec());
                assert_eq!(body, mirrored.body_vector());
            } else {
                plain += 1;
                assert_eq!(image, original);
                assert_eq!(camera, entry.label.camera.to_vec());
                assert_eq!(body, entry.label.body_vector());
            }
        }
    }
    assert!(flips > 3 && plain > 3, "{flips} {plain}");
    // Every epoch without rebalancing visits each image once.
    let mut loader = BatchLoader::new(
        Arc::clone(&dataset),
        &LoaderOptions {
            batch_size: 5,
            flip: false,
            ..options(2)
        },
    )
    .unwrap();
    let mut seen = loader.next_batch().unwrap().indices;
    seen.sort();
    assert_eq!(seen, vec![0, 1, 2, 3, 4]);
}

#[test]
fn yaw_rebalancing_draws_more_side_and_back_views() {
    let dir = tempfile::tempdir().unwrap();
    // 12 front views and 3 back views.
    let labels: Vec<(String, Label)> = (0..15)
        .map(|i| {
            let yaw = if i < 12 {
                0.1 * (i as f32 - 6.0) / 6.0
            } else {
                3.1
            };
            let camera = Camera::orbit(yaw, 0.05, 4.0, [0.0; 3], 20.0).unwrap();
            (format!("{i}.png"), Label::new(&camera, BodyPose::default()))
        })
        .collect();
    for (name, _) in &labels {
        write_png(&dir.path().join(name), &RgbImage::filled(8, 8, [1, 2, 3])).unwrap();
    }
    write_dataset_json(&dir.path().join("dataset.json"), &labels).unwrap();
    let dataset = Arc::new(Dataset::open(dir.path(), &OpenOptions::default()).unwrap());
    let back_share = |rebalance| {
        let mut loader = BatchLoader::new(
            Arc::clone(&dataset),
            &LoaderOptions {
                batch_size: 15,
                rebalance,
                workers: 1,
                ..LoaderOptions::default()
            },
        )
        .unwrap();
        let items: Vec<usize> = (0..20)
            .flat_map(|_| loader.next_batch().unwrap().indices)
            .collect();
        items.iter().filter(|&&i| i >= 12).count() as f64 / items.len() as f64
    };
    let plain = back_share(None);
    let balanced = back_share(Some(YawRebalance::default()));
    assert!((plain - 0.2).abs() < 1e-9, "{plain}");
    assert!((balanced - 0.5).abs() < 0.08, "{balanced}");
}

#[test]
fn check_reports_distributions_and_writes_a_contact_sheet() {
    let sheet = tempfile::tempdir().unwrap();
    let path = sheet.path().join("sheet.png");
    let report = check_dataset(
        synthetic(),
        &CheckOptions {
            sheet: Some(path.clone()),
            samples: 9,
            ..CheckOptions::default()
        },
    )
    .unwrap();
    assert_eq!(report.entries, SYNTH_COUNT);
    assert_eq!(report.yaw_counts.iter().sum::<usize>(), SYNTH_COUNT);
    let text = report.to_string();
    assert!(
        text.contains("front") && text.contains("pose spread"),
        "{text}"
    );
    let image = read_png(&path).unwrap();
    // 3 x 3 tiles of 256 (128 enlarged twice) with 4-pixel gaps.
    assert_eq!(image.width, 3 * 256 + 4 * 4);
}

#[test]
#[ignore = "benchmark (`avatargen bench data` prints it): cargo test -p avatargen --test data bench_loader -- --ignored"]
fn bench_loader_throughput() {
    for workers in [None, Some(2)] {
        let options = avatargen::apps::bench::data::BenchOptions {
            workers,
            ..avatargen::apps::bench::data::BenchOptions::default()
        };
        assert_eq!(
            avatargen::apps::bench::data::bench_loader(&options)
                .unwrap()
                .len(),
            2
        );
    }
}

#[test]
fn the_worked_example_in_the_docs_is_a_valid_label() {
    let doc = include_str!("../../../docs/datasets.md");
    let start = doc.find("```json").unwrap() + "```json".len();
    let end = start + doc[start..].find("```").unwrap();
    let entries =
        avatargen::data::labels::parse_dataset_json(&doc[start..end], Path::new("doc")).unwrap();
    let floats = entries[0].floats.clone().unwrap();
    let label = Label::from_floats(&floats, &entries[0].name).unwrap();
    assert_eq!(label.body.joint(16), [0.2, 0.0, -1.25]);
    assert_eq!(label.body.betas[0], 0.5);
    let yaw = view_yaw(&label).to_degrees();
    assert!((yaw - 30.0).abs() < 0.01, "{yaw}");
}

#[test]
fn collision_test_rejects_limbs_through_the_body() {
    use avatargen::data::synth::collision::CollisionModel;
    use avatargen::data::synth::pose_batch;
    use avatargen::data::synth::pose_sampler::fallback_pose;
    let model = model();
    let rest = &pose_batch(&model, &[BodyPose::default()])[0];
    let collision = CollisionModel::new(&rest.rest, &rest.rest_joints, &model.weights_rows());
    let mut arm_in_chest = BodyPose::default();
    arm_in_chest.set_joint(16, [0.0, 0.0, -2.2]);
    let mut crossed_legs = BodyPose::default();
    crossed_legs.set_joint(1, [0.0, 0.0, -0.6]);
    let fine = [BodyPose::default(), fallback_pose(&[0.0; 10])];
    let bad = [arm_in_chest, crossed_legs];
    let posed = pose_batch(&model, &[&fine[..], &bad[..]].concat());
    for (i, p) in posed.iter().enumerate() {
        let contacts = collision.deep_contacts(&p.vertices, &p.joints);
        assert_eq!(
            collision.collides(&p.vertices, &p.joints),
            i >= 2,
            "pose {i}: {contacts}"
        );
    }
}

#[test]
fn a_fixed_label_set_varies_only_in_clothes() {
    let dir = tempfile::tempdir().unwrap();
    let mut pose = avatargen_body::assets::asset_pose("a_pose").unwrap();
    pose.betas = vec![0.5, -0.3, 0.0, 0.2, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0];
    synthesize(&SynthOptions {
        out: dir.path().to_path_buf(),
        count: 6,
        resolution: 48,
        seed: 4,
        progress: false,
        pose: Some(pose.clone()),
        camera: CameraChoice::Front,
        ..SynthOptions::default()
    })
    .unwrap();
    let labels = read_dataset_json(&dir.path().join("dataset.json")).unwrap();
    assert_eq!(labels.len(), 6);
    let (_, first) = &labels[0];
    // One camera, from the front (+Z side, looking towards −Z), and the given body.
    let camera = first.camera();
    assert!(camera.position()[2] > 1.0, "{:?}", camera.position());
    assert!(camera.forward()[2] < -0.9, "{:?}", camera.forward());
    for (name, label) in &labels {
        assert_eq!(label.camera, first.camera, "{name}: camera differs");
        assert_eq!(
            label.body.to_vector(),
            pose.to_vector(),
            "{name}: body differs"
        );
    }
    // The people differ all the same: no two images alike.
    let images: Vec<RgbImage> = labels
        .iter()
        .map(|(name, _)| read_png(&dir.path().join(name)).unwrap())
        .collect();
    for i in 0..images.len() {
        for j in i + 1..images.len() {
            assert_ne!(
                images[i].data, images[j].data,
                "images {i} and {j} are the same"
            );
        }
    }
    // The whole dressed person stays in the frame: the border is background.
    let masks: Vec<Vec<u8>> = labels
        .iter()
        .map(|(name, _)| read_mask(&dir.path().join(name.replace("images/", "masks/"))))
        .collect();
    for mask in &masks {
        let side = 48;
        let border =
            (0..side).flat_map(|k| [k, (side - 1) * side + k, k * side, k * side + side - 1]);
        assert!(border.map(|i| mask[i]).all(|m| m == 0));
    }
}

#[test]
fn flat_lighting_gives_each_surface_its_own_colour_whatever_the_light() {
    let people_under = |lighting: Lighting| {
        let synth = Synthesizer::new("default", 5, 0.5)
            .unwrap()
            .with_lighting(lighting);
        let mut people = synth.people(&[0, 1]).unwrap();
        // The same person under another light.
        let mut relit = people[0].clone();
        relit.light = [-relit.light[0], 1.3 - relit.light[1], relit.light[2]];
        people.push(relit);
        synth.render(&people, 40, [236, 236, 236], 2).unwrap()
    };
    let lambert = people_under(Lighting::Lambert);
    let flat = people_under(Lighting::Flat);
    assert_ne!(
        lambert[0].image.data, lambert[2].image.data,
        "the light shades"
    );
    assert_eq!(
        flat[0].image.data, flat[2].image.data,
        "flat ignores the light"
    );
    // The same people, cameras and silhouettes either way: only the shade differs.
    for (l, f) in lambert.iter().zip(&flat) {
        assert_eq!(l.label.camera, f.label.camera);
        assert_eq!(l.label.body.to_vector(), f.label.body.to_vector());
        assert_eq!(l.mask, f.mask);
        assert_ne!(l.image.data, f.image.data);
    }
}

#[test]
fn camera_and_lighting_choices_parse_their_names_and_name_the_choices_otherwise() {
    for c in [CameraChoice::Sampled, CameraChoice::Front] {
        assert_eq!(c.name().parse::<CameraChoice>(), Ok(c));
    }
    for l in [Lighting::Lambert, Lighting::Flat] {
        assert_eq!(l.name().parse::<Lighting>(), Ok(l));
    }
    assert_eq!(
        "side".parse::<CameraChoice>(),
        Err("`side`: the camera is `sampled` or `front`".to_string())
    );
    assert_eq!(
        "phong".parse::<Lighting>(),
        Err("`phong`: the lighting is `lambert` or `flat`".to_string())
    );
}

#[test]
fn the_background_colour_is_measured_on_the_borders() {
    let dataset = Dataset::open(synthetic(), &OpenOptions::default()).unwrap();
    // The synthetic sets' default background is sRGB (236, 236, 236).
    let rgb = avatargen::data::background::border_colour(&dataset, 8).unwrap();
    for c in rgb {
        assert!((c - (236.0 / 127.5 - 1.0)).abs() < 1e-6, "{rgb:?}");
    }
}

#[test]
fn entries_stay_inside_the_dataset_and_are_regular_files() {
    let outside = tempfile::tempdir().unwrap();
    let secret = outside.path().join("secret.png");
    write_png(&secret, &RgbImage::filled(16, 16, [1, 2, 3])).unwrap();
    // A symlink out of the dataset is refused, naming the entry, not followed.
    let d = tempfile::tempdir().unwrap();
    tiny_dataset(d.path(), 4, 16);
    let e = "img/002.png";
    std::fs::remove_file(d.path().join(e)).unwrap();
    std::os::unix::fs::symlink(&secret, d.path().join(e)).unwrap();
    expect_bad(
        d.path(),
        e,
        4,
        |p| matches!(p, Problem::UnreadableImage(m) if m.contains("outside the dataset")),
    );
    // A symlink to another image inside it is fine.
    std::fs::remove_file(d.path().join(e)).unwrap();
    std::os::unix::fs::symlink(d.path().join("img/001.png"), d.path().join(e)).unwrap();
    assert_eq!(
        Dataset::open(d.path(), &OpenOptions::default())
            .unwrap()
            .len(),
        4
    );
    // A FIFO is refused at once instead of blocking the read.
    std::fs::remove_file(d.path().join(e)).unwrap();
    let status = std::process::Command::new("mkfifo")
        .arg(d.path().join(e))
        .status()
        .unwrap();
    assert!(status.success());
    expect_bad(
        d.path(),
        e,
        4,
        |p| matches!(p, Problem::UnreadableImage(m) if m.contains("not a regular file")),
    );
}
