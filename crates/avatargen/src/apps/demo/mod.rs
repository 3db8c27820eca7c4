//! `avatargen demo`: what `make demo` shows. It synthesises a small dataset, trains the
//! `tiny` config for a bounded time, then renders avatars from many views, in new poses
//! and shapes, animates one with the built-in walk, extracts a mesh, and writes `index.html` ([`report`]) with the curves
//! and the before / after measures. [`run_body_demo`] shows the bundled default body on
//! its own.

pub mod report;

use super::body::{body_view, body_views, posed_mesh};
use super::cameras::turntable_cameras;
use super::preview::PreviewSettings;
use crate::config::Config;
use crate::data::{synthesize, Dataset, OpenOptions, SynthOptions};
use crate::evaluation::evaluate;
use crate::io::atomic::write_atomic;
use crate::io::images::{grid, images_from_tensor, write_gif, write_png};
use crate::model::{GenerateOptions, LoadedGenerator};
use crate::training::{self, TrainOptions, Trainer};
use anyhow::{Context, Result};
use avatargen_body::assets::asset_pose;
use avatargen_body::motion::interpolate;
use avatargen_body::{BodyModel, BodyPose};
use indicatif::{ProgressBar, ProgressStyle};
use report::{body_html, demo_html, DemoReport};
use std::path::{Path, PathBuf};

/// The pose files under `assets/poses/` the demo shows, in order.
pub const DEMO_POSES: [&str; 6] = ["t_pose", "a_pose", "walk", "wave", "contrapposto", "squat"];

/// Renders the default body into `out`: `poses.png` (rows poses, columns views),
/// `shapes.png` (first shape coefficients at ±2), `turntable.gif`, and `index.html`.
pub fn run_body_demo(out: &Path, views: usize, resolution: usize) -> Result<()> {
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let model = BodyModel::load_named("default")?;
    let settings = PreviewSettings {
        resolution,
        ..PreviewSettings::default()
    };
    let bar = ProgressBar::new((DEMO_POSES.len() * views + 4 * 2 + 24) as u64).with_style(
        ProgressStyle::with_template("{msg:12} {bar:40} {pos}/{len} [{elapsed}]")?,
    );
    bar.set_message("poses");
    let mut tiles = Vec::new();
    for name in DEMO_POSES {
        let mesh = posed_mesh(&model, &asset_pose(name)?)?;
        tiles.extend(body_views(&mesh, views, &settings)?);
        bar.inc(views as u64);
    }
    write_png(
        &out.join("poses.png"),
        &grid(&tiles, views, 4, [255, 255, 255])?,
    )?;
    bar.set_message("shapes");
    let mut shape_tiles = Vec::new();
    for coefficient in 0..4.min(model.num_betas()) {
        for value in [-2.0f32, 2.0] {
            let mut pose = asset_pose("a_pose")?;
            pose.betas = vec![0.0; model.num_betas()];
            pose.betas[coefficient] = value;
            shape_tiles.push(body_view(&posed_mesh(&model, &pose)?, 0.0, &settings)?);
            bar.inc(1);
        }
    }
    write_png(
        &out.join("shapes.png"),
        &grid(&shape_tiles, 2, 4, [255, 255, 255])?,
    )?;
    bar.set_message("turntable");
    let mesh = posed_mesh(&model, &asset_pose("contrapposto")?)?;
    let frames = (0..24)
        .map(|i| {
            bar.inc(1);
            body_view(&mesh, i as f32 / 24.0 * std::f32::consts::TAU, &settings)
        })
        .collect::<Result<Vec<_>>>()?;
    write_gif(&out.join("turntable.gif"), &frames, 80)?;
    bar.finish_and_clear();
    write_atomic(&out.join("index.html"), body_html(views).as_bytes())?;
    Ok(())
}

#[derive(Debug, Clone)]
pub struct DemoOptions {
    pub out: PathBuf,
    /// Wall-clock budget of the training, minutes.
    pub minutes: f64,
    pub images: usize,
    pub resolution: usize,
    pub seed: u64,
    /// A TorchScript CLIP for the text-edit section (none: the section says how).
    pub clip: Option<PathBuf>,
}

/// What the demo measured, for the caller to report.
#[derive(Debug, Clone)]
pub struct DemoSummary {
    pub index: PathBuf,
    pub before: crate::evaluation::Evaluation,
    pub after: crate::evaluation::Evaluation,
}

/// The whole demo (see the module notes).
pub fn run_demo(options: &DemoOptions) -> Result<DemoSummary> {
    let out = &options.out;
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let device = tch::Device::cuda_if_available();
    let steps = ProgressBar::new(5).with_style(ProgressStyle::with_template(
        "demo {pos}/{len} {msg} [{elapsed}]",
    )?);
    let data = out.join("data");
    steps.set_message(format!(
        "synthesising {} images at {}²",
        options.images, options.resolution
    ));
    synthesize(&SynthOptions {
        out: data.clone(),
        count: options.images,
        resolution: options.resolution,
        seed: options.seed,
        overwrite: true,
        ..SynthOptions::default()
    })?;
    let mut config = Config::tiny();
    config.generator.image_resolution = options.resolution;
    // The paper's rates: the demo's few minutes (about 1.2 kimg on two cores) end before
    // they start to hurt, and in that time they learn faster than `tiny`'s quarter
    // (FD-VGG16 7.6 against 10.1 at 1 kimg at the 32² render; issue 17,
    // docs/evaluation.md "Learning rates"). With the 64² render the demo reaches 5.3
    // from 12.1 in its 8 minutes.
    let paper = Config::paper().train;
    config.train.lr_generator = paper.lr_generator;
    config.train.lr_discriminator = paper.lr_discriminator;
    let dataset = Dataset::open(&data, &OpenOptions::default())?;
    let untrained = Trainer::new(&config, options.seed, device)?;
    let before = evaluate(&untrained.ema, &untrained.context, &dataset, 8, device)?;
    drop(untrained);
    steps.inc(1);
    steps.set_message(format!(
        "training the tiny config for {:.1} minutes",
        options.minutes
    ));
    let run_dir = out.join("run");
    if run_dir.exists() {
        std::fs::remove_dir_all(&run_dir)
            .with_context(|| format!("cannot clear {}", run_dir.display()))?;
    }
    let trainer = training::run(&TrainOptions {
        batch: None,
        world: None,
        overlap: true,
        data: data.clone(),
        out: run_dir.clone(),
        config,
        kimg: 1e6,
        minutes: Some(options.minutes),
        resume: false,
        seed: options.seed,
        device,
        progress: true,
        evaluation: demo_evaluation(options.images),
    })?;
    let after = evaluate(&trainer.ema, &trainer.context, &dataset, 8, device)?;
    drop(trainer);
    steps.inc(1);
    steps.set_message("rendering avatars");
    let model = LoadedGenerator::load(&run_dir.join(training::CHECKPOINT_FILE), device)?;
    let a_pose = asset_pose("a_pose")?;
    super::generate::run(
        &model,
        &super::generate::GenerateRequest {
            seeds: (0..6).collect(),
            views: 6,
            pose: a_pose.clone(),
            truncation: 0.7,
            gif_frames: 24,
            out: out.join("avatars"),
        },
    )?;
    reposing_gif(&model, &out.join("reposing.gif"))?;
    shapes_grid(&model, &a_pose, &out.join("avatar_shapes.png"))?;
    disentanglement_grids(&model, &a_pose, out)?;
    let animation = super::animate::run(
        &model,
        &super::animate::AnimateRequest {
            identity: super::animate::Identity::Seed {
                seed: 0,
                truncation: 0.7,
            },
            motion: avatargen_body::BuiltinMotion::Walk.motion(12.0)?,
            camera: super::animate::CameraPath::Orbit { yaw: 0.0 },
            batch: super::animate::DEFAULT_BATCH,
            out: out.join("animation"),
            mp4: false,
        },
    )?;
    steps.inc(1);
    steps.set_message("extracting a mesh");
    let mesh = super::mesh::extract(&model, 0, &super::mesh::MeshSpace::Posed(a_pose), 128, 0.7)?;
    avatargen_geometry::io::write_mesh(out.join("avatar.glb"), &mesh)?;
    let canonical = super::mesh::extract(&model, 0, &super::mesh::MeshSpace::Canonical, 128, 0.7)?;
    let walk = avatargen_body::BuiltinMotion::Walk.motion(25.0)?;
    let rig = super::rig::rig_mesh(&model.context, &canonical, Some(&walk))?;
    avatargen_geometry::io::gltf::write_rigged_glb(
        out.join("avatar_rigged.glb"),
        &canonical,
        &rig,
    )?;
    steps.set_message("inverting a training image");
    // LPIPS needs the converted VGG16 weights (`make demo` makes them).
    let inversion = match crate::perceptual::default_vgg16_weights() {
        Ok(lpips_weights) => Some(super::invert::run(
            &model,
            &super::invert::InvertRequest {
                source: super::invert::PhotoSource::DatasetEntry {
                    data: data.clone(),
                    name: dataset.entry(0).name.clone(),
                    image: None,
                },
                settings: super::invert::InversionSettings::default(),
                lpips_weights,
                out: out.join("inversion"),
            },
        )?),
        Err(_) => None,
    };
    let edit = match &options.clip {
        Some(clip) => Some(super::edit::run(
            &model,
            &super::edit::EditRequest {
                seed: 0,
                prompts: vec![
                    "a person in a long red dress".into(),
                    "a person in a blue jacket".into(),
                ],
                clip: clip.clone(),
                clip_size: 224,
                vocabulary: super::edit::default_vocabulary()?,
                settings: super::edit::EditSettings::default(),
                out: out.join("edit"),
            },
        )?),
        None => None,
    };
    steps.inc(1);
    steps.set_message("the default body and the report");
    run_body_demo(&out.join("body"), 6, 160)?;
    let measures = serde_json::json!({"before": before, "after": after});
    write_atomic(
        &out.join("measures.json"),
        serde_json::to_string_pretty(&measures)?.as_bytes(),
    )?;
    let html = demo_html(&DemoReport {
        images: options.images,
        resolution: options.resolution,
        minutes: options.minutes,
        before: &before,
        after: &after,
        metrics: &run_dir.join(training::METRICS_FILE),
        animation_fps: animation.frames_per_second,
        inversion: inversion.as_ref().map(|r| (r.psnr, r.lpips)),
        edit: edit.as_ref(),
    })?;
    let index = out.join("index.html");
    write_atomic(&index, html.as_bytes())?;
    steps.finish_and_clear();
    Ok(DemoSummary {
        index,
        before,
        after,
    })
}

/// FD-VGG16 and KID at every snapshot when the VGG16 weights are there (`make demo`
/// converts them): few images, so the figures are noisy but show the trend.
fn demo_evaluation(images: usize) -> Option<training::TrainEvaluation> {
    crate::perceptual::default_vgg16_weights().ok()?;
    Some(training::TrainEvaluation {
        metrics: vec![
            crate::evaluation::Metric::FdVgg16,
            crate::evaluation::Metric::KidVgg16,
        ],
        num: 64,
        num_real: images,
        inception: None,
        vgg16: None,
        depth_model: None,
    })
}

/// Seed 0 walking through the asset poses, from the front.
fn reposing_gif(model: &LoadedGenerator, path: &Path) -> Result<()> {
    let keys: Vec<BodyPose> = ["a_pose", "walk", "wave", "contrapposto", "squat", "a_pose"]
        .iter()
        .map(|n| asset_pose(n))
        .collect::<avatargen_body::Result<_>>()?;
    let poses: Vec<BodyPose> = keys
        .windows(2)
        .flat_map(|pair| (0..6).map(|step| interpolate(&pair[0], &pair[1], step as f64 / 6.0)))
        .collect();
    let camera = turntable_cameras(&model.context.model, &keys[0], 1)?.remove(0);
    let options = GenerateOptions::inference(model.config(), 0.7);
    let mut frames = Vec::new();
    for pose in &poses {
        let out = model.render_seed(0, pose, &camera, std::slice::from_ref(&camera), &options)?;
        frames.extend(images_from_tensor(&out.image)?);
    }
    write_gif(path, &frames, 120)
}

/// The paper's disentanglement pictures: twelve seeds under one pose and shape
/// (`disentangle_seeds.png`), and seed 0 under each demo pose (`disentangle_poses.png`).
fn disentanglement_grids(model: &LoadedGenerator, pose: &BodyPose, out: &Path) -> Result<()> {
    let camera = turntable_cameras(&model.context.model, pose, 1)?.remove(0);
    let options = GenerateOptions::inference(model.config(), 0.7);
    let mut seeds = Vec::new();
    for seed in 0..12 {
        let rendered =
            model.render_seed(seed, pose, &camera, std::slice::from_ref(&camera), &options)?;
        seeds.extend(images_from_tensor(&rendered.image)?);
    }
    write_png(
        &out.join("disentangle_seeds.png"),
        &grid(&seeds, 6, 2, [255, 255, 255])?,
    )?;
    let mut poses = Vec::new();
    for name in DEMO_POSES {
        let p = asset_pose(name)?;
        let view = turntable_cameras(&model.context.model, &p, 1)?.remove(0);
        let rendered = model.render_seed(0, &p, &camera, std::slice::from_ref(&view), &options)?;
        poses.extend(images_from_tensor(&rendered.image)?);
    }
    write_png(
        &out.join("disentangle_poses.png"),
        &grid(&poses, poses.len(), 2, [255, 255, 255])?,
    )
}

/// Seed 0 with its shape changed.
fn shapes_grid(model: &LoadedGenerator, pose: &BodyPose, path: &Path) -> Result<()> {
    let camera = turntable_cameras(&model.context.model, pose, 1)?.remove(0);
    let options = GenerateOptions::inference(model.config(), 0.7);
    let mut tiles = Vec::new();
    for (coefficient, value) in [(0usize, -2.0f32), (0, 0.0), (0, 2.0), (2, -2.0), (2, 2.0)] {
        let mut p = pose.clone();
        p.betas = vec![0.0; 10];
        p.betas[coefficient] = value;
        let out = model.render_seed(0, &p, &camera, std::slice::from_ref(&camera), &options)?;
        tiles.extend(images_from_tensor(&out.image)?);
    }
    write_png(path, &grid(&tiles, tiles.len(), 2, [255, 255, 255])?)
}
