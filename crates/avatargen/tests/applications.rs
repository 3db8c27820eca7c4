//! The applications of paper sec. 4.3 on small untrained generators: re-animation with
//! motions.

use avatargen::apps::animate::{self, AnimateRequest, CameraPath};
use avatargen::apps::cameras::{portrait_camera, posed_bounds};
use avatargen::config::Config;
use avatargen::model::LoadedGenerator;
use avatargen_body::tensors::tensor_to_points;
use avatargen_body::{BodyParams, BuiltinMotion};
use avatargen_geometry::camera::Camera;
use tch::Device;

fn small_config() -> Config {
    let mut c = Config::tiny();
    c.generator.neural_resolution = 16;
    c.generator.neural_resolution_final = 16;
    c.generator.image_resolution = 32;
    c.generator.samples_per_ray = 12;
    c
}

#[test]
fn batched_frames_from_one_synthesis_match_rendering_each_pose_alone() {
    let model = LoadedGenerator::random_init(&small_config(), 2, Device::Cpu).unwrap();
    let motion = BuiltinMotion::Wave.motion(2.5).unwrap();
    assert_eq!(motion.frames.len(), 6);
    let body = &model.context.model;
    let cameras =
        animate::motion_cameras(body, &motion.frames, CameraPath::Orbit { yaw: 0.3 }).unwrap();
    let conditioning =
        portrait_camera(posed_bounds(body, &motion.frames[..1]).unwrap()[0], 0.0).unwrap();
    let batched = animate::render_motion(
        &model,
        7,
        &conditioning,
        &motion.frames,
        &cameras,
        0.7,
        4,
        None,
    )
    .unwrap();
    let options = avatargen::model::GenerateOptions::inference(model.config(), 0.7);
    for (k, (pose, camera)) in motion.frames.iter().zip(&cameras).enumerate() {
        let alone = model
            .render_seed(
                7,
                pose,
                &conditioning,
                std::slice::from_ref(camera),
                &options,
            )
            .unwrap();
        let alone = avatargen::io::images::images_from_tensor(&alone.image).unwrap();
        let worst = alone[0]
            .data
            .iter()
            .zip(&batched[k].data)
            .map(|(a, b)| (*a as i32 - *b as i32).abs())
            .max()
            .unwrap();
        assert!(worst <= 1, "frame {k} differs by {worst} levels");
    }
    // The frames differ: the arm waves and the camera turns.
    assert_ne!(batched[0].data, batched[3].data);
}

/// Every posed vertex of every frame projects inside its camera's image.
fn assert_in_frame(cameras: &[Camera], motion: &avatargen_body::Motion, model: &LoadedGenerator) {
    let body = &model.context.model;
    let params = BodyParams::from_poses(
        &motion.frames,
        body.num_betas(),
        Device::Cpu,
        tch::Kind::Float,
    );
    let vertices = tch::no_grad(|| body.forward(&params).vertices);
    for (k, camera) in cameras.iter().enumerate() {
        for p in tensor_to_points(&vertices.get(k as i64)) {
            let (x, y, z) = camera.project(p, 100, 100).expect("in front of the camera");
            assert!(z > 0.0);
            assert!(
                (0.0..100.0).contains(&x) && (0.0..100.0).contains(&y),
                "frame {k}: ({x}, {y})"
            );
        }
    }
}

#[test]
fn the_cameras_keep_a_walking_body_in_frame() {
    let model = LoadedGenerator::random_init(&small_config(), 0, Device::Cpu).unwrap();
    let body = &model.context.model;
    let walk = BuiltinMotion::Walk.motion(5.0).unwrap();
    for path in [
        CameraPath::Fixed { yaw: 0.0 },
        CameraPath::Fixed { yaw: 1.2 },
        CameraPath::Orbit { yaw: 0.0 },
    ] {
        let cameras = animate::motion_cameras(body, &walk.frames, path).unwrap();
        assert_in_frame(&cameras, &walk, &model);
    }
    let fixed =
        animate::motion_cameras(body, &walk.frames, CameraPath::Fixed { yaw: 0.0 }).unwrap();
    assert!(
        fixed.windows(2).all(|w| w[0] == w[1]),
        "a fixed camera does not move"
    );
    // The orbit follows the root at one distance, so the body keeps its size.
    let orbit =
        animate::motion_cameras(body, &walk.frames, CameraPath::Orbit { yaw: 0.0 }).unwrap();
    let bounds = posed_bounds(body, &walk.frames).unwrap();
    let distance = |k: usize| {
        let (lo, hi) = bounds[k];
        let c = orbit[k].position();
        ((c[0] - 0.5 * (lo[0] + hi[0])).powi(2) + (c[2] - 0.5 * (lo[2] + hi[2])).powi(2)).sqrt()
    };
    for k in 1..walk.frames.len() {
        assert!((distance(k) - distance(0)).abs() < 1e-3 * distance(0));
    }
}

#[test]
fn animate_writes_a_gif_frame_per_pose_and_an_mp4_or_says_why_not() {
    let model = LoadedGenerator::random_init(&small_config(), 1, Device::Cpu).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let motion = BuiltinMotion::Turn.motion(2.0).unwrap();
    let report = animate::run(
        &model,
        &AnimateRequest {
            seed: 3,
            motion: motion.clone(),
            camera: CameraPath::Fixed { yaw: 0.0 },
            truncation: 1.0,
            batch: 3,
            out: dir.path().to_path_buf(),
            mp4: true,
        },
    )
    .unwrap();
    assert_eq!(report.frames, motion.frames.len());
    let mut decoder = gif::DecodeOptions::new()
        .read_info(std::fs::File::open(&report.gif).unwrap())
        .unwrap();
    let mut count = 0;
    while let Some(frame) = decoder.read_next_frame().unwrap() {
        assert_eq!(frame.delay, 50, "2 fps is 50 centiseconds a frame");
        count += 1;
    }
    assert_eq!(count, motion.frames.len());
    let sheet = avatargen::io::images::read_png(&report.contact_sheet).unwrap();
    assert_eq!(sheet.height, 32 + 4);
    let has_ffmpeg = std::process::Command::new("ffmpeg")
        .arg("-version")
        .output()
        .is_ok();
    match (&report.mp4, &report.mp4_note) {
        (Some(mp4), None) => {
            assert!(has_ffmpeg);
            let bytes = std::fs::read(mp4).unwrap();
            assert_eq!(&bytes[4..8], b"ftyp", "an MP4 starts with its ftyp box");
        }
        (None, Some(note)) => {
            assert!(!has_ffmpeg, "{note}");
            assert!(note.contains("ffmpeg"), "{note}");
        }
        other => panic!("{other:?}"),
    }
    assert!(!dir.path().join("animation.mp4.tmp").exists());
}
