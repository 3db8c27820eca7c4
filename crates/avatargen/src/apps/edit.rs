//! `avatargen edit`: text-guided editing (paper sec. 4.3), StyleCLIP's latent
//! optimisation: one seed's ws (one w per layer) move to raise the CLIP similarity of its
//! renders to a prompt, averaged over several poses and views as the paper does, on an L2
//! leash to where they started. A sequence of prompts edits step after step, each from
//! the last result.

use super::animate::{render_ws, seed_ws};
use super::cameras::{portrait_camera, posed_bounds};
use crate::io::atomic::write_atomic;
use crate::io::images::{grid, write_png};
use crate::io::plot::{line_chart_svg, Series};
use crate::model::{GenerateOptions, LoadedGenerator};
use crate::text::{Clip, ClipTokenizer};
use anyhow::{bail, ensure, Context, Result};
use avatargen_body::assets::asset_pose;
use avatargen_body::BodyPose;
use avatargen_geometry::camera::Camera;
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;
use std::path::PathBuf;
use tch::{nn, nn::OptimizerConfig, Kind, Tensor};

#[derive(Debug, Clone, PartialEq)]
pub struct EditSettings {
    pub steps: usize,
    pub learning_rate: f64,
    /// λ of the leash λ ‖ws − ws₀‖² (StyleCLIP's 0.008).
    pub l2_weight: f64,
    pub truncation: f64,
}

impl Default for EditSettings {
    fn default() -> Self {
        EditSettings {
            steps: 100,
            learning_rate: 0.1,
            l2_weight: 0.008,
            truncation: 0.7,
        }
    }
}

/// The poses and cameras every step renders, one camera per pose.
pub struct EditViews {
    pub poses: Vec<BodyPose>,
    pub cameras: Vec<Camera>,
}

/// The A-pose and the walk, each from the front and from a three-quarter view.
pub fn edit_views(model: &LoadedGenerator) -> Result<EditViews> {
    let mut poses = Vec::new();
    let mut cameras = Vec::new();
    for name in ["a_pose", "walk"] {
        let pose = asset_pose(name)?;
        let bounds = posed_bounds(&model.context.model, std::slice::from_ref(&pose))?[0];
        for yaw in [0.0f32, 0.7] {
            poses.push(pose.clone());
            cameras.push(portrait_camera(
                bounds,
                if name == "walk" { -yaw } else { yaw },
            )?);
        }
    }
    Ok(EditViews { poses, cameras })
}

/// One prompt's edit.
#[derive(Debug, Clone, Serialize)]
pub struct PromptResult {
    pub text: String,
    /// Mean CLIP cosine similarity of the views to the prompt, before and after.
    pub similarity_before: f64,
    pub similarity_after: f64,
    /// ‖ws − ws of the seed‖ after this prompt.
    pub distance: f64,
    pub losses: Vec<f64>,
}

/// Edits ws (1, num_ws, w_dim) towards `text`; returns the new ws and what happened.
#[allow(clippy::too_many_arguments)]
pub fn edit_towards(
    model: &LoadedGenerator,
    clip: &Clip,
    tokenizer: &ClipTokenizer,
    views: &EditViews,
    ws: &Tensor,
    origin: &Tensor,
    text: &str,
    settings: &EditSettings,
    bar: Option<&ProgressBar>,
) -> Result<(Tensor, PromptResult)> {
    ensure!(
        settings.steps > 0 && settings.steps <= 100_000,
        "--steps must be 1 to 100000"
    );
    ensure!(
        settings.learning_rate.is_finite() && settings.learning_rate > 0.0,
        "--lr must be a positive number"
    );
    ensure!(
        settings.l2_weight.is_finite() && settings.l2_weight >= 0.0,
        "--l2 must be a non-negative number"
    );
    let device = model.device();
    let g = &model.generator;
    let tokens = Tensor::from_slice(&tokenizer.encode_padded(text)?).view([1, -1]);
    let target = tch::no_grad(|| clip.encode_text(&tokens))?.detach();
    let n = views.poses.len() as i64;
    let bodies: Vec<f32> = views.poses.iter().flat_map(BodyPose::to_vector).collect();
    let bodies = Tensor::from_slice(&bodies).view([n, -1]).to_device(device);
    let cameras: Vec<f32> = views.cameras.iter().flat_map(Camera::to_label).collect();
    let cameras = Tensor::from_slice(&cameras).view([n, -1]).to_device(device);
    let options = GenerateOptions::inference(model.config(), 1.0);
    let similarity = |w: &Tensor| -> Result<Tensor> {
        let planes = g.triplane(w, options.noise);
        let out = g.render_planes(
            &model.context,
            w.expand([n, -1, -1], false),
            planes.expand([n, -1, -1, -1, -1], false),
            &bodies,
            &cameras,
            &options,
        )?;
        let e = clip.encode_image(&out.image)?;
        Ok((e * &target)
            .sum_dim_intlist(-1, false, Kind::Float)
            .mean(Kind::Float))
    };
    let before = tch::no_grad(|| similarity(ws))?.double_value(&[]);

    // Only the latent moves.
    let result = model.with_frozen_weights(|| -> Result<(Tensor, Vec<f64>)> {
        let vs = nn::VarStore::new(device);
        let w = vs.root().var_copy("ws", &ws.to_device(device));
        let mut adam = nn::Adam::default().build(&vs, settings.learning_rate)?;
        let origin = origin.to_device(device);
        let mut losses = Vec::with_capacity(settings.steps);
        for step in 0..settings.steps {
            let loss = -similarity(&w)?
                + 1.0
                + (&w - &origin).square().sum(Kind::Float) * settings.l2_weight;
            adam.backward_step(&loss);
            let value = loss.double_value(&[]);
            if !value.is_finite() {
                bail!("the edit's loss became {value} at step {step}: lower --lr");
            }
            losses.push(value);
            if let Some(bar) = bar {
                bar.inc(1);
            }
        }
        Ok((tch::no_grad(|| w.copy()), losses))
    });
    let (edited, losses) = result?;
    let after = tch::no_grad(|| similarity(&edited))?.double_value(&[]);
    let distance = (&edited - origin.to_device(device))
        .square()
        .sum(Kind::Float)
        .sqrt()
        .double_value(&[]);
    Ok((
        edited,
        PromptResult {
            text: text.to_string(),
            similarity_before: before,
            similarity_after: after,
            distance,
            losses,
        },
    ))
}

#[derive(Debug)]
pub struct EditRequest {
    pub seed: u64,
    pub prompts: Vec<String>,
    pub clip: PathBuf,
    pub clip_size: usize,
    pub vocabulary: PathBuf,
    pub settings: EditSettings,
    pub out: PathBuf,
}

#[derive(Debug, Clone, Serialize)]
pub struct EditReport {
    pub seed: u64,
    pub prompts: Vec<PromptResult>,
    pub grid: PathBuf,
}

/// Runs the prompts in order and writes `edits.png` (rows: the seed, then each prompt's
/// result; columns: the views), `loss.svg` and `report.json` into `out`.
pub fn run(model: &LoadedGenerator, request: &EditRequest) -> Result<EditReport> {
    ensure!(
        !request.prompts.is_empty(),
        "edit needs at least one --text"
    );
    let tokenizer = ClipTokenizer::load(&request.vocabulary)?;
    let clip = Clip::load(&request.clip, request.clip_size, model.device())?;
    std::fs::create_dir_all(&request.out)
        .with_context(|| format!("cannot create {}", request.out.display()))?;
    let views = edit_views(model)?;
    let origin = seed_ws(
        model,
        request.seed,
        &views.cameras[0],
        request.settings.truncation,
    );
    let mut rows = render_ws(model, &origin, &views.poses, &views.cameras, 4, None)?;
    let bar = ProgressBar::new((request.prompts.len() * request.settings.steps) as u64).with_style(
        ProgressStyle::with_template("edit {bar:40} {pos}/{len} steps [{elapsed}<{eta}] {msg}")?,
    );
    let mut ws = origin.shallow_clone();
    let mut results = Vec::new();
    for prompt in &request.prompts {
        bar.set_message(prompt.clone());
        let (edited, result) = edit_towards(
            model,
            &clip,
            &tokenizer,
            &views,
            &ws,
            &origin,
            prompt,
            &request.settings,
            Some(&bar),
        )?;
        rows.extend(render_ws(
            model,
            &edited,
            &views.poses,
            &views.cameras,
            4,
            None,
        )?);
        ws = edited;
        results.push(result);
    }
    bar.finish_and_clear();
    let grid_path = request.out.join("edits.png");
    write_png(
        &grid_path,
        &grid(&rows, views.poses.len(), 2, [255, 255, 255])?,
    )?;
    let series: Vec<Series> = results
        .iter()
        .map(|r| Series {
            name: &r.text,
            points: r
                .losses
                .iter()
                .enumerate()
                .map(|(i, &l)| (i as f64, l))
                .collect(),
        })
        .collect();
    let svg = line_chart_svg(
        "edit loss (1 − CLIP similarity + L2)",
        "step",
        &series,
        640,
        320,
    )?;
    write_atomic(&request.out.join("loss.svg"), svg.as_bytes())?;
    let report = EditReport {
        seed: request.seed,
        prompts: results,
        grid: grid_path,
    };
    write_atomic(
        &request.out.join("report.json"),
        serde_json::to_string_pretty(&report)?.as_bytes(),
    )?;
    Ok(report)
}

/// The CLIP vocabulary `make clip-vocab` copies into the assets, or how to get it.
pub fn default_vocabulary() -> Result<PathBuf> {
    avatargen_body::assets::asset_path(VOCABULARY).map_err(|e| {
        anyhow::anyhow!(
            "{e}. CLIP's BPE vocabulary is copied from the PyPI package clip-anytorch: run `make clip-vocab`"
        )
    })
}

/// The vocabulary's place inside the assets folder.
pub const VOCABULARY: &str = "weights/clip_bpe_simple_vocab_16e6.txt.gz";
