//! `data import`: each tool's file (committed fixtures written by
//! `tools/make_import_fixtures.py` in the tool's own layout) is imported with an SMPL-format
//! model, and the label's projected joints land where the tool's own camera formula puts
//! the same body's joints.

use avatargen::data::labels::read_dataset_json;
use avatargen::labelling::import::{import, pickle, ImportRequest, Tool};
use avatargen_body::testing::{random_model, write_model_npz};
use avatargen_body::{BodyModel, BodyParams, BodyPose};
use std::path::{Path, PathBuf};
use tch::{Device, Kind};

const ORIENT: [f32; 3] = [2.9, 0.3, -0.2];

fn body_pose() -> Vec<f32> {
    (0..69).map(|k| 0.1 * ((k + 1) as f32).sin()).collect()
}

fn betas() -> Vec<f32> {
    let mut b = vec![0.0; 10];
    b[0] = 0.5;
    b[1] = -0.3;
    b
}

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/import")
}

/// A folder of blank images of the fixtures' names and sizes, and an SMPL-format model.
fn setup(dir: &Path) -> (PathBuf, PathBuf) {
    let images = dir.join("photos");
    std::fs::create_dir_all(&images).unwrap();
    for (name, w, h) in [
        ("img_a.png", 640, 480),
        ("img_b.jpg", 480, 640),
        ("img_c.jpg", 640, 480),
    ] {
        image::RgbImage::new(w, h).save(images.join(name)).unwrap();
    }
    let model = dir.join("smpl.npz");
    write_model_npz(&model, &random_model(3, 60, 10, false)).unwrap();
    (images, model)
}

fn joints(model: &BodyModel, pose: &BodyPose) -> Vec<[f64; 3]> {
    let params = BodyParams::from_poses(
        std::slice::from_ref(pose),
        model.num_betas(),
        Device::Cpu,
        Kind::Float,
    );
    let j = model.forward(&params).joints.to_kind(Kind::Double);
    let v: Vec<f64> = Vec::try_from(j.flatten(0, -1)).unwrap();
    v.chunks(3).map(|c| [c[0], c[1], c[2]]).collect()
}

/// The tool's body: SMPL's joints with no translation of their own.
fn tool_joints(model: &BodyModel) -> Vec<[f64; 3]> {
    joints(
        model,
        &BodyPose {
            global_orient: ORIENT,
            body_pose: body_pose(),
            betas: betas(),
            ..BodyPose::default()
        },
    )
}

/// The imported label's joints in pixels of the original image.
fn label_pixels(out: &Path, model: &BodyModel, entry: &str, w: usize, h: usize) -> Vec<[f64; 2]> {
    let labels = read_dataset_json(&out.join("dataset.json")).unwrap();
    let (_, label) = labels
        .iter()
        .find(|(n, _)| n == entry)
        .expect("entry imported");
    assert_eq!(
        label.body.betas,
        betas(),
        "SMPL betas are kept with an SMPL model"
    );
    let camera = label.camera();
    let k = camera.pixel_intrinsics(w, h);
    joints(model, &label.body)
        .iter()
        .map(|p| {
            let c = camera.world_to_camera_f64([p[0] as f32, p[1] as f32, p[2] as f32]);
            [k.fx * c[0] / c[2] + k.cx, k.fy * c[1] / c[2] + k.cy]
        })
        .collect()
}

fn assert_close(got: &[[f64; 2]], want: &[[f64; 2]], tolerance: f64) {
    assert_eq!(got.len(), want.len());
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        for a in 0..2 {
            assert!(
                (g[a] - w[a]).abs() < tolerance,
                "joint {i}: label {g:?}, tool {w:?}"
            );
        }
    }
}

fn run(
    tool: Tool,
    from: PathBuf,
    images: &Path,
    out: &Path,
    model: &Path,
) -> anyhow::Result<avatargen::labelling::import::ImportSummary> {
    import(&ImportRequest {
        tool,
        from,
        images: images.to_path_buf(),
        out: out.to_path_buf(),
        model: model.to_string_lossy().to_string(),
        resolution: None,
    })
}

#[test]
fn pare_per_image_pickle_round_trips_through_the_label() {
    let dir = tempfile::tempdir().unwrap();
    let (images, model_path) = setup(dir.path());
    let out = dir.path().join("ds");
    let summary = run(
        Tool::Pare,
        fixtures().join("pare_results"),
        &images,
        &out,
        &model_path,
    )
    .unwrap();
    assert_eq!(summary.imported, 1);
    assert!(out.join("images/img_a.png").is_file());
    let model = BodyModel::load(&model_path).unwrap();
    // PARE: X + (tx, ty, 2·5000/(224 s)), 5000 px on the 224 crop of side bbox[2] at (cx, cy).
    let (s, tx, ty) = (0.9f64, 0.05f64, 0.2f64);
    let (cx, cy, side) = (300.0, 260.0, 400.0);
    let t = [tx, ty, 2.0 * 5000.0 / (224.0 * s)];
    let want: Vec<[f64; 2]> = tool_joints(&model)
        .iter()
        .map(|x| {
            let p = [x[0] + t[0], x[1] + t[1], x[2] + t[2]];
            let kp = [5000.0 * p[0] / p[2] / 112.0, 5000.0 * p[1] / p[2] / 112.0];
            [
                0.5 * 224.0 * (kp[0] + 1.0) * side / 224.0 + cx - side / 2.0,
                0.5 * 224.0 * (kp[1] + 1.0) * side / 224.0 + cy - side / 2.0,
            ]
        })
        .collect();
    assert_close(
        &label_pixels(&out, &model, "images/img_a.png", 640, 480),
        &want,
        0.05,
    );
}

#[test]
fn a_cropped_import_moves_every_joint_by_one_crop() {
    let dir = tempfile::tempdir().unwrap();
    let (images, model_path) = setup(dir.path());
    let full = dir.path().join("full");
    run(
        Tool::Pare,
        fixtures().join("pare_results"),
        &images,
        &full,
        &model_path,
    )
    .unwrap();
    let cropped = dir.path().join("cropped");
    let summary = import(&ImportRequest {
        tool: Tool::Pare,
        from: fixtures().join("pare_results"),
        images: images.clone(),
        out: cropped.clone(),
        model: model_path.to_string_lossy().to_string(),
        resolution: Some(128),
    })
    .unwrap();
    assert_eq!(summary.imported, 1);
    let image = image::open(cropped.join("images/img_a.png")).unwrap();
    assert_eq!((image.width(), image.height()), (128, 128));
    let model = BodyModel::load(&model_path).unwrap();
    let before = label_pixels(&full, &model, "images/img_a.png", 640, 480);
    let after = label_pixels(&cropped, &model, "images/img_a.png", 128, 128);
    // One scale and one corner take every joint from the photo into the crop.
    let scale = (after[1][0] - after[0][0]) / (before[1][0] - before[0][0]);
    let corner = [
        before[0][0] - after[0][0] / scale,
        before[0][1] - after[0][1] / scale,
    ];
    let predicted: Vec<[f64; 2]> = before
        .iter()
        .map(|p| [(p[0] - corner[0]) * scale, (p[1] - corner[1]) * scale])
        .collect();
    assert_close(&after, &predicted, 1e-2);
    assert!(after
        .iter()
        .all(|p| p.iter().all(|&v| (0.0..128.0).contains(&v))));
}

#[test]
fn romp_npz_round_trips_through_the_label() {
    let dir = tempfile::tempdir().unwrap();
    let (images, model_path) = setup(dir.path());
    let out = dir.path().join("ds");
    let summary = run(
        Tool::Romp,
        fixtures().join("romp/img_b.npz"),
        &images,
        &out,
        &model_path,
    )
    .unwrap();
    assert_eq!(summary.imported, 1);
    let model = BodyModel::load(&model_path).unwrap();
    // ROMP: X + cam_trans seen with 443.4 px on the 512² padded square, then
    // `(kp + 1) · P / 2 − left` back to the image (480 wide, 640 high: left = 80).
    let t = [0.3, 0.4, 4.5];
    let (p_side, left, top) = (640.0, 80.0, 0.0);
    let want: Vec<[f64; 2]> = tool_joints(&model)
        .iter()
        .map(|x| {
            let p = [x[0] + t[0], x[1] + t[1], x[2] + t[2]];
            let u = 443.4 * p[0] / p[2] + 256.0;
            let v = 443.4 * p[1] / p[2] + 256.0;
            [u * p_side / 512.0 - left, v * p_side / 512.0 - top]
        })
        .collect();
    assert_close(
        &label_pixels(&out, &model, "images/img_b.jpg", 480, 640),
        &want,
        0.05,
    );
}

#[test]
fn phalp_pickle_round_trips_and_skips_a_missing_image() {
    let dir = tempfile::tempdir().unwrap();
    let (images, model_path) = setup(dir.path());
    let out = dir.path().join("ds");
    let summary = run(
        Tool::FourDHumans,
        fixtures().join("phalp.pkl"),
        &images,
        &out,
        &model_path,
    )
    .unwrap();
    assert_eq!(summary.imported, 1);
    assert_eq!(summary.rejected.len(), 1);
    assert_eq!(summary.rejected[0].file, "img_missing.jpg");
    let rejected: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("rejected.json")).unwrap()).unwrap();
    assert_eq!(rejected[0]["file"], "img_missing.jpg");
    assert!(rejected[0]["reason"].as_str().unwrap().contains("missing"));
    let model = BodyModel::load(&model_path).unwrap();
    // PHALP: X + camera, focal 5000 on the 256² padded square, (p + 0.5)·256, then
    // · P / 256 − (left, top) (640 × 480: P = 640, top = 80). The second person is only
    // predicted by the tracker (tracked_time 3) and is not used.
    let t = [0.1, 0.2, 20.0];
    let (p_side, left, top) = (640.0, 0.0, 80.0);
    let want: Vec<[f64; 2]> = tool_joints(&model)
        .iter()
        .map(|x| {
            let p = [x[0] + t[0], x[1] + t[1], x[2] + t[2]];
            let n = [5000.0 / 256.0 * p[0] / p[2], 5000.0 / 256.0 * p[1] / p[2]];
            [
                (n[0] + 0.5) * 256.0 * p_side / 256.0 - left,
                (n[1] + 0.5) * 256.0 * p_side / 256.0 - top,
            ]
        })
        .collect();
    assert_close(
        &label_pixels(&out, &model, "images/img_c.jpg", 640, 480),
        &want,
        0.05,
    );
}

#[test]
fn the_default_body_drops_smpl_betas() {
    let dir = tempfile::tempdir().unwrap();
    let (images, _) = setup(dir.path());
    let out = dir.path().join("ds");
    let summary = import(&ImportRequest {
        tool: Tool::Pare,
        from: fixtures().join("pare_results/img_a.pkl"),
        images,
        out: out.clone(),
        model: "default".into(),
        resolution: None,
    })
    .unwrap();
    assert!(summary.betas_dropped);
    let labels = read_dataset_json(&out.join("dataset.json")).unwrap();
    assert!(labels[0].1.body.betas.iter().all(|&b| b == 0.0));
}

#[test]
fn errors_name_the_file_and_the_key() {
    let dir = tempfile::tempdir().unwrap();
    let (images, model) = setup(dir.path());
    let missing = dir.path().join("nothing.pkl");
    let e = run(
        Tool::Pare,
        missing.clone(),
        &images,
        &dir.path().join("a"),
        &model,
    )
    .unwrap_err();
    assert!(format!("{e:#}").contains("nothing.pkl"), "{e:#}");
    let e = run(
        Tool::Pare,
        fixtures().join("pare_bad"),
        &images,
        &dir.path().join("b"),
        &model,
    )
    .unwrap_err();
    let text = format!("{e:#}");
    assert!(
        text.contains("img_a.pkl") && text.contains("pred_shape"),
        "{text}"
    );
    // A ROMP file given as PHALP's is refused with what it is.
    let e = run(
        Tool::FourDHumans,
        fixtures().join("romp/img_b.npz"),
        &images,
        &dir.path().join("c"),
        &model,
    )
    .unwrap_err();
    assert!(format!("{e:#}").contains("img_b.npz"), "{e:#}");
}

#[test]
fn pickles_of_numpy_arrays_are_read_as_python_writes_them() {
    let v = pickle::read_pickle_file(&fixtures().join("pare_results/img_a.pkl")).unwrap();
    let (shape, data) = v.get("pred_pose").unwrap().numbers().unwrap();
    assert_eq!(shape, vec![1, 24, 3, 3]);
    // A rotation matrix: rows of unit length.
    let row: f64 = data[..3].iter().map(|x| x * x).sum();
    assert!((row - 1.0).abs() < 1e-5);
    let (shape, data) = v.get("bboxes").unwrap().numbers().unwrap();
    assert_eq!(
        (shape, data),
        (vec![1, 4], vec![300.0, 260.0, 400.0, 400.0])
    );
    let v = pickle::read_pickle_file(&fixtures().join("phalp.pkl")).unwrap();
    let frame = v.get("/data/frames/img_c.jpg").unwrap();
    assert_eq!(
        frame.get("tid").unwrap().numbers().unwrap().1,
        vec![1.0, 2.0]
    );
    let conf = &frame.get("conf").unwrap().items().unwrap()[0];
    assert!((conf.numbers().unwrap().1[0] - 0.9).abs() < 1e-6);
    // Truncated and garbage bytes are errors, not panics.
    let bytes = std::fs::read(fixtures().join("pare_results/img_a.pkl")).unwrap();
    assert!(pickle::read_pickle_bytes(&bytes[..bytes.len() / 2]).is_err());
    assert!(pickle::read_pickle_bytes(b"\x80\x04garbage").is_err());
}
