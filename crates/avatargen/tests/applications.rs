//! The applications of paper sec. 4.3 on small untrained generators: re-animation with
//! motions.

use avatargen::apps::animate::{self, AnimateRequest, CameraPath};
use avatargen::apps::cameras::{portrait_camera, posed_bounds};
use avatargen::apps::invert;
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
    let ws = animate::seed_ws(&model, 7, &conditioning, 0.7);
    let batched = animate::render_ws(&model, &ws, &motion.frames, &cameras, 4, None).unwrap();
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
            identity: animate::Identity::Seed {
                seed: 3,
                truncation: 1.0,
            },
            motion: motion.clone(),
            camera: CameraPath::Fixed { yaw: 0.0 },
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

/// A label as `data synth` writes them: the A-pose from the front.
fn front_label(model: &LoadedGenerator) -> avatargen::data::Label {
    let pose = avatargen_body::assets::asset_pose("a_pose").unwrap();
    let bounds = posed_bounds(&model.context.model, std::slice::from_ref(&pose)).unwrap()[0];
    avatargen::data::Label::new(&portrait_camera(bounds, 0.3).unwrap(), pose)
}

/// `ws` rendered at `label` (the final image).
fn render_at(
    model: &LoadedGenerator,
    ws: &tch::Tensor,
    label: &avatargen::data::Label,
) -> tch::Tensor {
    tch::no_grad(|| {
        let planes = model
            .generator
            .triplane(ws, avatargen::stylegan::NoiseMode::Const);
        model
            .generator
            .render_planes(
                &model.context,
                ws.shallow_clone(),
                planes,
                &tch::Tensor::from_slice(&label.body_vector()).view([1, -1]),
                &tch::Tensor::from_slice(&label.camera).view([1, -1]),
                &avatargen::model::GenerateOptions::inference(model.config(), 1.0),
            )
            .unwrap()
            .image
    })
}

#[test]
fn inversion_recovers_an_image_the_generator_made_from_a_known_latent() {
    let Ok(weights) = avatargen::perceptual::default_vgg16_weights() else {
        panic!("the LPIPS weights are missing: run `make weights`");
    };
    let lpips = avatargen::perceptual::Lpips::load(&weights, Device::Cpu).unwrap();
    let model = LoadedGenerator::random_init(&small_config(), 4, Device::Cpu).unwrap();
    let label = front_label(&model);
    let target_ws = animate::seed_ws(&model, 11, &label.camera(), 1.0);
    let target = render_at(&model, &target_ws, &label);
    let settings = invert::InversionSettings {
        steps: 150,
        ..Default::default()
    };
    let fit = invert::invert(&model, &lpips, &target, &label, &settings, None).unwrap();
    let start_psnr = invert::psnr(&render_at(&model, &fit.start, &label), &target);
    // The latent is close where it matters: the person is the same from a view and in a
    // pose the fit never saw (a random generator's image ignores most directions of w,
    // so the distance in w itself says little).
    let mut other = avatargen_body::assets::asset_pose("walk").unwrap();
    other.global_orient = [0.0, 2.0, 0.0];
    let bounds = posed_bounds(&model.context.model, std::slice::from_ref(&other)).unwrap()[0];
    let unseen = avatargen::data::Label::new(&portrait_camera(bounds, 2.4).unwrap(), other);
    let unseen_target = render_at(&model, &target_ws, &unseen);
    let unseen_start = invert::psnr(&render_at(&model, &fit.start, &unseen), &unseen_target);
    let unseen_fit = invert::psnr(&render_at(&model, &fit.ws, &unseen), &unseen_target);
    eprintln!(
        "PSNR {start_psnr:.2} -> {:.2} dB, LPIPS {:.4}; unseen view and pose {unseen_start:.2} -> {unseen_fit:.2} dB",
        fit.psnr, fit.lpips
    );
    // Here: 6.9 -> 26.2 dB at the label, 6.7 -> 25.6 dB unseen, LPIPS 0.012.
    assert!(
        fit.psnr > 22.0 && fit.psnr > start_psnr + 12.0,
        "PSNR {start_psnr} -> {}",
        fit.psnr
    );
    assert!(fit.lpips < 0.05, "LPIPS {}", fit.lpips);
    assert!(
        unseen_fit > 20.0 && unseen_fit > unseen_start + 10.0,
        "unseen {unseen_start} -> {unseen_fit}"
    );
    // The loss fell and the generator's weights were left as they were (and trainable).
    assert!(fit.losses.last().unwrap().1 < 0.2 * fit.losses[0].1);
    assert!(model
        .vs
        .trainable_variables()
        .iter()
        .all(|t| t.requires_grad()));
}

/// The canonical body itself as the mesh to rig: its skinned positions must be the body
/// model's own posed vertices.
fn canonical_body_mesh(model: &LoadedGenerator) -> avatargen_geometry::TriMesh {
    let context = &model.context;
    avatargen_geometry::TriMesh::new(
        tensor_to_points(&context.canonical.vertices),
        context.model.faces.clone(),
    )
    .unwrap()
}

#[test]
fn the_rig_skins_the_canonical_body_into_the_body_models_own_poses() {
    use avatargen::apps::rig;
    let model = LoadedGenerator::random_init(&small_config(), 0, Device::Cpu).unwrap();
    let mesh = canonical_body_mesh(&model);
    let rigged = rig::rig_mesh(&model.context, &mesh, None).unwrap();
    let rest = rig::rest_joints(&model.context.model);
    // In the bind pose (the Da-pose) nothing moves.
    let bound = rig::skin(&rigged, &rest, &mesh.positions, &avatargen_body::da_pose());
    let still = bound
        .iter()
        .zip(&mesh.positions)
        .map(|(a, b)| (0..3).map(|k| (a[k] - b[k]).abs()).fold(0.0f32, f32::max))
        .fold(0.0f32, f32::max);
    assert!(still < 1e-5, "the bind pose moves vertices by {still} m");
    // In other poses the skin is the body model's LBS (up to the top-4 truncation of
    // its weights).
    let body = &model.context.model;
    for name in ["walk", "wave", "squat"] {
        let mut pose = avatargen_body::assets::asset_pose(name).unwrap();
        pose.transl = [0.1, -0.05, 0.3];
        pose.global_orient = [0.2, 0.7, -0.1];
        let skinned = rig::skin(&rigged, &rest, &mesh.positions, &pose);
        let params = BodyParams::from_poses(
            std::slice::from_ref(&pose),
            body.num_betas(),
            Device::Cpu,
            tch::Kind::Float,
        );
        let reference = tensor_to_points(&tch::no_grad(|| body.forward(&params).vertices.get(0)));
        let errors: Vec<f32> = skinned
            .iter()
            .zip(&reference)
            .map(|(a, b)| (0..3).map(|k| (a[k] - b[k]).powi(2)).sum::<f32>().sqrt())
            .collect();
        let mean = errors.iter().sum::<f32>() / errors.len() as f32;
        let worst = errors.iter().cloned().fold(0.0f32, f32::max);
        eprintln!("{name}: mean {mean:.5} m, worst {worst:.4} m");
        assert!(
            mean < 2e-3 && worst < 0.02,
            "{name}: mean {mean} m, worst {worst} m"
        );
    }
}

#[test]
fn a_rigged_glb_with_a_motion_round_trips_and_passes_the_khronos_validator() {
    use avatargen::apps::rig;
    use avatargen_geometry::io::gltf;
    let model = LoadedGenerator::random_init(&small_config(), 0, Device::Cpu).unwrap();
    let mesh = canonical_body_mesh(&model);
    let motion = BuiltinMotion::Wave.motion(5.0).unwrap();
    let rigged = rig::rig_mesh(&model.context, &mesh, Some(&motion)).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("avatar.glb");
    gltf::write_rigged_glb(&path, &mesh, &rigged).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let glb = gltf::Glb::parse(&bytes).unwrap();
    let json = &glb.json;
    assert_eq!(json["skins"][0]["joints"].as_array().unwrap().len(), 24);
    assert_eq!(json["nodes"][1]["name"], "pelvis");
    assert_eq!(json["nodes"][0]["skin"], 0);
    // 24 rotation channels and the root's translation, a frame per pose.
    let channels = json["animations"][0]["channels"].as_array().unwrap();
    assert_eq!(channels.len(), 25);
    let input = json["animations"][0]["samplers"][0]["input"]
        .as_u64()
        .unwrap() as usize;
    assert_eq!(json["accessors"][input]["count"], motion.frames.len());
    let back = gltf::read_glb(&path).unwrap();
    assert_eq!(back.positions, mesh.positions);

    let has_node = std::process::Command::new("node")
        .arg("--version")
        .output()
        .is_ok();
    if !has_node {
        eprintln!("node is not installed: the Khronos validator part of this test is skipped");
        return;
    }
    let tools = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tools/gltf");
    assert!(
        tools.join("node_modules/gltf-validator").exists(),
        "the glTF validator is not installed: run `make setup` (npm install in tools/gltf)"
    );
    let out = std::process::Command::new("node")
        .arg(tools.join("validate.js"))
        .arg(&path)
        .output()
        .unwrap();
    let report = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{report} {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: serde_json::Value = serde_json::from_str(report.trim()).unwrap();
    assert_eq!(report["errors"], 0, "{report}");
    assert_eq!(report["warnings"], 0, "{report}");
    eprintln!(
        "validator: {} errors, {} warnings, {} infos",
        report["errors"], report["warnings"], report["infos"]
    );
}

/// Serves `routes` (URL prefix → folder or file) on 127.0.0.1 until the test ends; returns
/// the port. Just enough HTTP for a page, its ES modules and a .glb.
fn serve(routes: Vec<(String, std::path::PathBuf)>) -> u16 {
    use std::io::{BufRead, BufReader, Write};
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = listener.local_addr().unwrap().port();
    std::thread::spawn(move || {
        for stream in listener.incoming().flatten() {
            let mut reader = BufReader::new(stream.try_clone().unwrap());
            let mut request = String::new();
            if reader.read_line(&mut request).is_err() {
                continue;
            }
            let path = request
                .split_whitespace()
                .nth(1)
                .unwrap_or("/")
                .split('?')
                .next()
                .unwrap()
                .to_string();
            let file = routes.iter().find_map(|(prefix, target)| {
                path.strip_prefix(prefix.as_str()).map(|rest| {
                    if rest.is_empty() {
                        target.clone()
                    } else {
                        target.join(rest.trim_start_matches('/'))
                    }
                })
            });
            let mut stream = stream;
            match file.and_then(|f| std::fs::read(&f).ok().map(|b| (f, b))) {
                Some((f, body)) => {
                    let kind = match f.extension().and_then(|e| e.to_str()) {
                        Some("js") => "text/javascript",
                        Some("html") => "text/html",
                        _ => "application/octet-stream",
                    };
                    let _ = write!(stream, "HTTP/1.1 200 OK\r\nContent-Type: {kind}\r\nContent-Length: {}\r\nConnection: close\r\n\r\n", body.len());
                    let _ = stream.write_all(&body);
                }
                None => {
                    let _ = write!(
                        stream,
                        "HTTP/1.1 404 Not Found\r\nContent-Length: 0\r\nConnection: close\r\n\r\n"
                    );
                }
            }
        }
    });
    port
}

#[test]
fn three_js_in_chromium_plays_the_rigged_glb_as_our_renderer_poses_it() {
    use avatargen::apps::rig;
    let has_chromium = std::process::Command::new("chromium")
        .arg("--version")
        .output()
        .is_ok();
    if !has_chromium {
        eprintln!("chromium is not installed (Debian: apt install chromium): this test is skipped");
        return;
    }
    let tools = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tools/gltf");
    assert!(
        tools
            .join("node_modules/three/build/three.module.js")
            .exists(),
        "three.js is not installed: run `make setup` (npm install in tools/gltf)"
    );
    let model = LoadedGenerator::random_init(&small_config(), 0, Device::Cpu).unwrap();
    let mesh = canonical_body_mesh(&model);
    let motion = BuiltinMotion::Walk.motion(5.0).unwrap();
    let rigged = rig::rig_mesh(&model.context, &mesh, Some(&motion)).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let glb = dir.path().join("avatar.glb");
    avatargen_geometry::io::gltf::write_rigged_glb(&glb, &mesh, &rigged).unwrap();
    let port = serve(vec![
        ("/three".into(), tools.join("node_modules/three")),
        ("/view.html".into(), tools.join("view.html")),
        ("/avatar.glb".into(), glb.clone()),
    ]);
    let rest = rig::rest_joints(&model.context.model);
    let size = 96;
    for (frame, yaw) in [(3usize, 0.4f32), (8, 2.0)] {
        let pose = &motion.frames[frame];
        let skinned = rig::skin(&rigged, &rest, &mesh.positions, pose);
        let posed = avatargen_geometry::TriMesh::new(skinned, mesh.triangles.clone()).unwrap();
        let (lo, hi) = posed.bounds();
        let target = [
            0.5 * (lo[0] + hi[0]),
            0.5 * (lo[1] + hi[1]),
            0.5 * (lo[2] + hi[2]),
        ];
        let camera = Camera::orbit(yaw, 0.1, 9.0, target, 15.0).unwrap();
        let ours = avatargen_geometry::raster::silhouette(&posed, &camera, size, size, 1).unwrap();
        let eye = camera.position();
        let url = format!(
            "http://127.0.0.1:{port}/view.html?glb=/avatar.glb&t={}&eye={},{},{}&target={},{},{}&fov=15&size={size}",
            frame as f64 / motion.fps, eye[0], eye[1], eye[2], target[0], target[1], target[2]
        );
        let shot = dir.path().join(format!("frame{frame}.png"));
        let out = std::process::Command::new("chromium")
            .args([
                "--headless",
                "--no-sandbox",
                "--use-angle=swiftshader",
                "--enable-unsafe-swiftshader",
            ])
            .arg(format!("--window-size={size},{size}"))
            .arg(format!("--screenshot={}", shot.display()))
            .args(["--virtual-time-budget=20000", &url])
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let theirs = avatargen::io::images::read_png(&shot).unwrap();
        assert_eq!((theirs.width, theirs.height), (size, size));
        let (mut both, mut either) = (0usize, 0usize);
        for (i, &o) in ours.iter().enumerate() {
            let (a, b) = (o > 127, theirs.data[3 * i] > 127);
            both += (a && b) as usize;
            either += (a || b) as usize;
        }
        let iou = both as f64 / either.max(1) as f64;
        eprintln!("frame {frame}, yaw {yaw}: silhouette IoU {iou:.4} over {either} pixels");
        assert!(either > 300, "the body is in view");
        assert!(iou > 0.95, "three.js and our renderer disagree: IoU {iou}");
    }
}

#[test]
fn the_clip_tokenizer_matches_the_reference_packages_own() {
    // Ids written by clip-anytorch's own SimpleTokenizer (tools/clip_tokenizer_reference.py).
    let vocabulary = avatargen::apps::edit::default_vocabulary().expect("run `make clip-vocab`");
    let tokenizer = avatargen::text::ClipTokenizer::load(&vocabulary).unwrap();
    assert_eq!(tokenizer.vocabulary_size(), 49_408);
    assert_eq!((tokenizer.start, tokenizer.end), (49_406, 49_407));
    let fixture =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/clip_tokens.json");
    let cases: Vec<serde_json::Value> =
        serde_json::from_str(&std::fs::read_to_string(fixture).unwrap()).unwrap();
    assert!(cases.len() >= 15);
    for case in &cases {
        let text = case["text"].as_str().unwrap();
        let expected: Vec<u32> = case["ids"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_u64().unwrap() as u32)
            .collect();
        assert_eq!(tokenizer.encode(text), expected, "{text:?}");
    }
    let padded = tokenizer.encode_padded("a long red dress").unwrap();
    assert_eq!(padded.len(), 77);
    assert_eq!(&padded[..6], &[49_406, 320, 1538, 736, 2595, 49_407]);
    assert!(padded[6..].iter().all(|&t| t == 0));
    assert!(tokenizer.encode_padded(&"dress ".repeat(80)).is_err());
}

/// A small CLIP-shaped TorchScript module (encode_image, encode_text), written by the
/// torch in .venv.
fn write_small_clip(path: &std::path::Path) {
    let python = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../.venv/bin/python");
    let script = r#"
import sys, torch
torch.manual_seed(0)
class SmallClip(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.conv = torch.nn.Conv2d(3, 16, 5, stride=2)
        self.image_proj = torch.nn.Linear(16, 24)
        self.token = torch.nn.Embedding(49408, 24)
    @torch.jit.export
    def encode_image(self, x: torch.Tensor) -> torch.Tensor:
        return self.image_proj(torch.relu(self.conv(x)).mean((2, 3)))
    @torch.jit.export
    def encode_text(self, t: torch.Tensor) -> torch.Tensor:
        return self.token(t).mean(1)
    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.encode_image(x)
torch.jit.script(SmallClip()).save(sys.argv[1])
"#;
    // TorchScript reads the class's source, so the script must be a file.
    let source = path.with_extension("py");
    std::fs::write(&source, script).unwrap();
    let out = std::process::Command::new(&python)
        .arg(&source)
        .arg(path)
        .output()
        .unwrap_or_else(|e| panic!("{}: {e} (run `make setup`)", python.display()));
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn the_edit_loop_raises_clip_similarity_on_a_leash() {
    use avatargen::apps::edit;
    let dir = tempfile::tempdir().unwrap();
    let clip_path = dir.path().join("small_clip.pt");
    write_small_clip(&clip_path);
    let clip = avatargen::text::Clip::load(&clip_path, 32, Device::Cpu).unwrap();
    let tokenizer =
        avatargen::text::ClipTokenizer::load(&edit::default_vocabulary().unwrap()).unwrap();
    let model = LoadedGenerator::random_init(&small_config(), 5, Device::Cpu).unwrap();
    let views = edit::edit_views(&model).unwrap();
    let origin = animate::seed_ws(&model, 2, &views.cameras[0], 0.7);
    let run = |l2: f64| {
        let settings = edit::EditSettings {
            steps: 25,
            learning_rate: 0.05,
            l2_weight: l2,
            truncation: 0.7,
        };
        edit::edit_towards(
            &model,
            &clip,
            &tokenizer,
            &views,
            &origin,
            &origin,
            "a long red dress",
            &settings,
            None,
        )
        .unwrap()
    };
    let (edited, free) = run(0.0);
    eprintln!(
        "similarity {:.4} -> {:.4}, moved {:.3}; loss {:.4} -> {:.4}",
        free.similarity_before,
        free.similarity_after,
        free.distance,
        free.losses[0],
        free.losses.last().unwrap()
    );
    assert!(
        free.losses.last().unwrap() < &free.losses[0],
        "the loss falls"
    );
    assert!(free.similarity_after > free.similarity_before + 0.01);
    assert!(free.distance > 0.0);
    assert_ne!(edited.size(), [0]);
    // A strong leash keeps the latent much closer to the seed's.
    let (_, leashed) = run(10.0);
    assert!(
        leashed.distance < 0.5 * free.distance,
        "{} vs {}",
        leashed.distance,
        free.distance
    );
    assert!(model
        .vs
        .trainable_variables()
        .iter()
        .all(|t| t.requires_grad()));
}
