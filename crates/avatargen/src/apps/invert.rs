//! `avatargen invert`: single-view reconstruction (paper sec. 4.3, following AgileGAN).
//! The generator's latent is fitted to one photo with its camera and body label, by Adam
//! on MSE + LPIPS between the photo and the render at that label: first one w shared by
//! every layer, starting from the mean w at the label's camera, then optionally one w per
//! layer (W+). The recovered person is then rendered from new views, in new poses and
//! shapes, and animated.

use super::animate::{self, AnimateRequest, CameraPath, Identity};
use super::cameras::turntable_cameras;
use super::demo::DEMO_POSES;
use crate::data::decode::{decode_image, image_size};
use crate::data::labels::Label;
use crate::data::{Dataset, OpenOptions};
use crate::io::atomic::write_atomic;
use crate::io::images::{grid, images_from_tensor, write_png, RgbImage};
use crate::io::plot::{line_chart_svg, Series};
use crate::model::{latent, GenerateOptions, LoadedGenerator};
use crate::perceptual::Lpips;
use crate::training::checkpoint;
use anyhow::{bail, ensure, Context, Result};
use avatargen_body::assets::asset_pose;
use avatargen_body::{BodyPose, BuiltinMotion};
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;
use serde_json::Value;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;
use tch::{nn, nn::OptimizerConfig, Kind, Tensor};

/// The largest photo side accepted (it is resized to the generator's resolution).
pub const MAX_PHOTO_SIDE: usize = 8192;
/// The most optimisation steps of either stage.
pub const MAX_STEPS: usize = 100_000;
/// Latents averaged for the starting w.
const START_SAMPLES: usize = 256;
/// LPIPS is taken at this side at most (the StyleGAN projector's 256).
const LPIPS_SIDE: i64 = 256;

/// How to fit the latent.
#[derive(Debug, Clone, PartialEq)]
pub struct InversionSettings {
    /// Adam steps on one w shared by every layer.
    pub steps: usize,
    /// Further steps on one w per layer (W+), starting from the first stage's; 0: none.
    pub w_plus_steps: usize,
    pub learning_rate: f64,
    pub mse_weight: f64,
    pub lpips_weight: f64,
}

impl Default for InversionSettings {
    fn default() -> Self {
        InversionSettings {
            steps: 300,
            w_plus_steps: 0,
            learning_rate: 0.05,
            mse_weight: 1.0,
            lpips_weight: 1.0,
        }
    }
}

impl InversionSettings {
    pub fn validate(&self) -> Result<()> {
        ensure!(
            self.steps + self.w_plus_steps > 0,
            "--steps and --w-plus-steps are both 0: nothing to fit"
        );
        ensure!(
            self.steps <= MAX_STEPS && self.w_plus_steps <= MAX_STEPS,
            "--steps and --w-plus-steps may be at most {MAX_STEPS}"
        );
        let positive = |name: &str, v: f64| {
            ensure!(
                v.is_finite() && v > 0.0,
                "{name} {v} must be a positive number"
            );
            Ok(())
        };
        positive("--lr", self.learning_rate)?;
        ensure!(
            self.mse_weight.is_finite()
                && self.lpips_weight.is_finite()
                && self.mse_weight >= 0.0
                && self.lpips_weight >= 0.0
                && self.mse_weight + self.lpips_weight > 0.0,
            "--mse and --lpips weights must be finite, non-negative and not both 0"
        );
        Ok(())
    }
}

/// The fitted latent and how well it reproduces the photo.
#[derive(Debug)]
pub struct Inversion {
    /// (1, num_ws, w_dim)
    pub ws: Tensor,
    /// Where the fit started: the mean w at the label's camera, (1, num_ws, w_dim).
    pub start: Tensor,
    /// The reconstruction at the label, (1, 3, R, R) in [−1, 1].
    pub image: Tensor,
    /// PSNR in dB of the reconstruction against the photo (colours in [0, 1]).
    pub psnr: f64,
    pub lpips: f64,
    /// (step, loss) of every step, both stages in order.
    pub losses: Vec<(usize, f64)>,
}

/// The photo as the generator sees it: (1, 3, R, R) in [−1, 1], resized from a square
/// image by area averaging (or bilinearly when enlarging).
pub fn photo_tensor(image: &RgbImage, resolution: usize) -> Result<Tensor> {
    ensure!(
        image.width == image.height,
        "the photo is {}x{}: crop it to a square first (the label's camera is for the square image)",
        image.width,
        image.height
    );
    let pixels = Tensor::from_slice(&image.data)
        .view([image.height as i64, image.width as i64, 3])
        .permute([2, 0, 1])
        .unsqueeze(0)
        .to_kind(Kind::Float)
        / 127.5
        - 1.0;
    let r = resolution as i64;
    Ok(if image.width as i64 > r {
        pixels.adaptive_avg_pool2d([r, r])
    } else if (image.width as i64) < r {
        pixels.upsample_bilinear2d([r, r], false, None, None)
    } else {
        pixels
    })
}

/// PSNR in dB between images in [−1, 1] (measured on [0, 1]).
pub fn psnr(a: &Tensor, b: &Tensor) -> f64 {
    let mse = ((a - b) / 2.0).square().mean(Kind::Float).double_value(&[]);
    10.0 * (1.0 / mse.max(1e-12)).log10()
}

/// Fits ws to `photo` (1, 3, R, R) rendered at `label`.
pub fn invert(
    model: &LoadedGenerator,
    lpips: &Lpips,
    photo: &Tensor,
    label: &Label,
    settings: &InversionSettings,
    bar: Option<&ProgressBar>,
) -> Result<Inversion> {
    settings.validate()?;
    let device = model.device();
    let g = &model.generator;
    let config = model.config();
    let resolution = config.generator.image_resolution as i64;
    ensure!(
        photo.size() == [1, 3, resolution, resolution],
        "the photo tensor is {:?}, expected [1, 3, {resolution}, {resolution}]",
        photo.size()
    );
    let photo = photo.to_device(device);
    let camera = Tensor::from_slice(&label.camera)
        .view([1, -1])
        .to_device(device);
    let body = Tensor::from_slice(&label.body_vector())
        .view([1, -1])
        .to_device(device);
    let options = GenerateOptions::inference(config, 1.0);
    let num_ws = g.synthesis.num_ws();

    // The mean w at this camera: the centre of the latents the generator was trained on.
    let start = tch::no_grad(|| {
        let z: Vec<Tensor> = (0..START_SAMPLES as u64)
            .map(|s| latent(s, config.generator.z_dim))
            .collect();
        let z = Tensor::stack(&z, 0).to_device(device);
        let c = camera.expand([START_SAMPLES as i64, -1], false);
        g.map(&z, &c, 1.0, false).mean_dim(0, true, Kind::Float)
    });

    // Only the latent is optimised: the generator's weights stay as they are.
    model.with_frozen_weights(|| -> Result<Inversion> {
        let render = |ws: &Tensor| -> Result<Tensor> {
            let planes = g.triplane(ws, options.noise);
            let out = g.render_planes(
                &model.context,
                ws.shallow_clone(),
                planes,
                &body,
                &camera,
                &options,
            )?;
            Ok(out.image)
        };
        let loss_of = |image: &Tensor| -> Tensor {
            let mse = (image - &photo).square().mean(Kind::Float);
            let (a, b) = lpips_inputs(image, &photo);
            mse * settings.mse_weight
                + lpips.distance(&a, &b).mean(Kind::Float) * settings.lpips_weight
        };
        let mut losses = Vec::with_capacity(settings.steps + settings.w_plus_steps);
        // Stage 1: one w (1, 1, w_dim), broadcast over the layers.
        let w_vs = nn::VarStore::new(device);
        let w = w_vs.root().var_copy("w", &start.select(1, 0).unsqueeze(1));
        let mut adam = nn::Adam::default().build(&w_vs, settings.learning_rate)?;
        for step in 0..settings.steps {
            adam.set_lr(ramped(settings.learning_rate, step, settings.steps));
            let image = render(&w.expand([1, num_ws, -1], false))?;
            let loss = loss_of(&image);
            adam.backward_step(&loss);
            losses.push((losses.len(), finite(loss.double_value(&[]), step)?));
            if let Some(bar) = bar {
                bar.inc(1);
            }
        }
        let mut ws = tch::no_grad(|| w.expand([1, num_ws, -1], false).copy());
        // Stage 2: one w per layer.
        if settings.w_plus_steps > 0 {
            let plus_vs = nn::VarStore::new(device);
            let w_plus = plus_vs.root().var_copy("w_plus", &ws);
            let mut adam = nn::Adam::default().build(&plus_vs, settings.learning_rate)?;
            for step in 0..settings.w_plus_steps {
                adam.set_lr(ramped(settings.learning_rate, step, settings.w_plus_steps));
                let image = render(&w_plus)?;
                let loss = loss_of(&image);
                adam.backward_step(&loss);
                losses.push((losses.len(), finite(loss.double_value(&[]), step)?));
                if let Some(bar) = bar {
                    bar.inc(1);
                }
            }
            ws = tch::no_grad(|| w_plus.copy());
        }
        let image = tch::no_grad(|| render(&ws))?;
        let (a, b) = lpips_inputs(&image, &photo);
        let lpips_value = tch::no_grad(|| lpips.distance(&a, &b).double_value(&[0]));
        Ok(Inversion {
            psnr: psnr(&image, &photo),
            lpips: lpips_value,
            ws,
            start: start.expand([1, num_ws, -1], false).copy(),
            image,
            losses,
        })
    })
}

/// The learning rate at `step` of `total`: StyleGAN's projector schedule, a short
/// warm-up and a cosine ramp-down over the last quarter.
fn ramped(base: f64, step: usize, total: usize) -> f64 {
    let t = step as f64 / total.max(1) as f64;
    let down = ((1.0 - t) / 0.25).min(1.0);
    let down = 0.5 - 0.5 * (down * std::f64::consts::PI).cos();
    let up = (t / 0.05).min(1.0);
    base * down * up.max(0.05)
}

fn finite(loss: f64, step: usize) -> Result<f64> {
    if !loss.is_finite() {
        bail!("the inversion's loss became {loss} at step {step}: lower --lr");
    }
    Ok(loss)
}

/// Both images at most [`LPIPS_SIDE`] on a side, for LPIPS.
fn lpips_inputs(a: &Tensor, b: &Tensor) -> (Tensor, Tensor) {
    let side = a.size()[2];
    if side <= LPIPS_SIDE {
        (a.shallow_clone(), b.shallow_clone())
    } else {
        let size = [LPIPS_SIDE, LPIPS_SIDE];
        (a.adaptive_avg_pool2d(size), b.adaptive_avg_pool2d(size))
    }
}

/// Where the photo and its label come from.
#[derive(Debug, Clone)]
pub enum PhotoSource {
    /// An image file and a label file (`{"label": [111 floats]}`, or `{"camera": [25
    /// floats], "body": {pose record}}`).
    Files { image: PathBuf, label: PathBuf },
    /// Entry `name` of a dataset (its image, unless `image` replaces it, and its label).
    DatasetEntry {
        data: PathBuf,
        name: String,
        image: Option<PathBuf>,
    },
}

/// Reads a photo, refusing absurd sizes before decoding.
pub fn read_photo(path: &Path) -> Result<RgbImage> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    let (w, h) = image_size(&bytes).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    ensure!(
        w > 0 && h > 0 && w <= MAX_PHOTO_SIDE && h <= MAX_PHOTO_SIDE,
        "{}: a {w}x{h} photo; sides of 1 to {MAX_PHOTO_SIDE} pixels are accepted",
        path.display()
    );
    decode_image(&bytes).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))
}

/// Reads a label file (see [`PhotoSource::Files`]).
pub fn read_label(path: &Path) -> Result<Label> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let value: Value = serde_json::from_str(&text)
        .with_context(|| format!("{}: not valid JSON", path.display()))?;
    let name = path.display().to_string();
    let numbers = |v: &Value, field: &str| -> Result<Vec<f32>> {
        v.as_array()
            .with_context(|| format!("{name}: `{field}` must be a list of numbers"))?
            .iter()
            .map(|x| {
                x.as_f64()
                    .map(|x| x as f32)
                    .with_context(|| format!("{name}: `{field}` holds {x}, not a number"))
            })
            .collect()
    };
    if let Some(floats) = value.get("label") {
        return Label::from_floats(&numbers(floats, "label")?, &name)
            .map_err(|e| anyhow::anyhow!("{name}: `label`: {e}"));
    }
    let (Some(camera), Some(body)) = (value.get("camera"), value.get("body")) else {
        bail!(
            "{name}: expected {{\"label\": [111 floats]}} or {{\"camera\": [25 floats], \"body\": {{pose}}}}"
        );
    };
    let body = BodyPose::from_json(body, path)?;
    let mut floats = numbers(camera, "camera")?;
    ensure!(
        floats.len() == 25,
        "{name}: `camera` has {} floats, expected 25 (cam-to-world 16, intrinsics 9)",
        floats.len()
    );
    floats.extend(body.to_vector());
    Label::from_floats(&floats, &name).map_err(|e| anyhow::anyhow!("{name}: {e}"))
}

impl PhotoSource {
    pub fn load(&self) -> Result<(RgbImage, Label)> {
        match self {
            PhotoSource::Files { image, label } => Ok((read_photo(image)?, read_label(label)?)),
            PhotoSource::DatasetEntry { data, name, image } => {
                let dataset = Dataset::open(data, &OpenOptions::default())?;
                let index = dataset
                    .entries()
                    .iter()
                    .position(|e| &e.name == name)
                    .with_context(|| {
                        format!(
                            "{}: no entry named `{name}` in dataset.json",
                            data.display()
                        )
                    })?;
                let label = dataset.entry(index).label.clone();
                let photo = match image {
                    Some(path) => read_photo(path)?,
                    None => dataset.load_image(index)?,
                };
                Ok((photo, label))
            }
        }
    }
}

#[derive(Debug)]
pub struct InvertRequest {
    pub source: PhotoSource,
    pub settings: InversionSettings,
    pub lpips_weights: PathBuf,
    pub out: PathBuf,
}

#[derive(Debug, Clone, Serialize)]
pub struct InvertReport {
    pub psnr: f64,
    pub lpips: f64,
    pub steps: usize,
    pub w_plus_steps: usize,
    pub seconds: f64,
    /// What was written, by role.
    pub files: BTreeMap<String, PathBuf>,
}

/// Inverts the photo and writes the pictures of the recovered person into `out`:
/// `reconstruction.png` (photo, reconstruction, |difference|), `views.png`, `poses.png`,
/// `shapes.png`, `animation/` (the walk), `loss.svg`, `latent.safetensors` (the ws) and
/// `report.json`.
pub fn run(model: &LoadedGenerator, request: &InvertRequest) -> Result<InvertReport> {
    let (photo_image, label) = request.source.load()?;
    let resolution = model.config().generator.image_resolution;
    let photo = photo_tensor(&photo_image, resolution)?;
    let lpips = Lpips::load(&request.lpips_weights, model.device())?;
    let out = &request.out;
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let settings = &request.settings;
    let bar = ProgressBar::new((settings.steps + settings.w_plus_steps) as u64).with_style(
        ProgressStyle::with_template("invert {bar:40} {pos}/{len} steps [{elapsed}<{eta}]")?,
    );
    let started = Instant::now();
    let inversion = invert(model, &lpips, &photo, &label, settings, Some(&bar))?;
    let seconds = started.elapsed().as_secs_f64();
    bar.finish_and_clear();
    let mut files = BTreeMap::new();

    let difference =
        ((&inversion.image - &photo.to_device(model.device())).abs() - 1.0).clamp(-1.0, 1.0);
    let tiles: Vec<RgbImage> = [&photo, &inversion.image, &difference]
        .iter()
        .map(|t| images_from_tensor(t).map(|mut v| v.remove(0)))
        .collect::<Result<_>>()?;
    let path = out.join("reconstruction.png");
    write_png(&path, &grid(&tiles, 3, 2, [255, 255, 255])?)?;
    files.insert("reconstruction".into(), path);

    let ws = &inversion.ws;
    let body = &model.context.model;
    let batch = animate::DEFAULT_BATCH;
    // New views around the photo's pose.
    let views = turntable_cameras(body, &label.body, 6)?;
    let images = animate::render_ws(model, ws, &vec![label.body.clone(); 6], &views, batch, None)?;
    let path = out.join("views.png");
    write_png(&path, &grid(&images, 6, 2, [255, 255, 255])?)?;
    files.insert("views".into(), path);
    // New poses, each framed from the front.
    let mut poses = Vec::new();
    for name in DEMO_POSES {
        let mut pose = asset_pose(name)?;
        pose.betas = label.body.betas.clone();
        poses.push(pose);
    }
    let cameras = poses
        .iter()
        .map(|p| Ok(turntable_cameras(body, p, 1)?.remove(0)))
        .collect::<Result<Vec<_>>>()?;
    let images = animate::render_ws(model, ws, &poses, &cameras, batch, None)?;
    let path = out.join("poses.png");
    write_png(&path, &grid(&images, images.len(), 2, [255, 255, 255])?)?;
    files.insert("poses".into(), path);
    // New shapes in the photo's pose.
    let shapes: Vec<BodyPose> = [(0usize, -2.0f32), (0, 2.0), (2, -2.0), (2, 2.0)]
        .iter()
        .map(|&(k, v)| {
            let mut p = label.body.clone();
            p.betas.resize(10, 0.0);
            p.betas[k] = v;
            p
        })
        .collect();
    let cameras = shapes
        .iter()
        .map(|p| Ok(turntable_cameras(body, p, 1)?.remove(0)))
        .collect::<Result<Vec<_>>>()?;
    let images = animate::render_ws(model, ws, &shapes, &cameras, batch, None)?;
    let path = out.join("shapes.png");
    write_png(&path, &grid(&images, images.len(), 2, [255, 255, 255])?)?;
    files.insert("shapes".into(), path);
    // Animated.
    let animation = animate::run(
        model,
        &AnimateRequest {
            identity: Identity::Latent(ws.shallow_clone()),
            motion: BuiltinMotion::Walk.motion(12.0)?,
            camera: CameraPath::Orbit { yaw: 0.0 },
            batch,
            out: out.join("animation"),
            mp4: false,
        },
    )?;
    files.insert("animation".into(), animation.gif);

    let points: Vec<(f64, f64)> = inversion
        .losses
        .iter()
        .map(|&(s, l)| (s as f64, l))
        .collect();
    let svg = line_chart_svg(
        "inversion loss (MSE + LPIPS)",
        "step",
        &[Series {
            name: "loss",
            points,
        }],
        640,
        320,
    )?;
    let path = out.join("loss.svg");
    write_atomic(&path, svg.as_bytes())?;
    files.insert("loss".into(), path);
    let path = out.join("latent.safetensors");
    let mut tensors = BTreeMap::new();
    tensors.insert("ws".to_string(), ws.shallow_clone());
    let mut metadata = BTreeMap::new();
    metadata.insert(
        "label".to_string(),
        serde_json::to_string(&label.to_floats())?,
    );
    checkpoint::save(&path, &tensors, &metadata)?;
    files.insert("latent".into(), path);

    let report = InvertReport {
        psnr: inversion.psnr,
        lpips: inversion.lpips,
        steps: settings.steps,
        w_plus_steps: settings.w_plus_steps,
        seconds,
        files,
    };
    let path = out.join("report.json");
    write_atomic(&path, serde_json::to_string_pretty(&report)?.as_bytes())?;
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn psnr_by_hand_and_the_schedule_ends_at_zero() {
        let a = Tensor::zeros([1, 3, 2, 2], (Kind::Float, tch::Device::Cpu));
        // A difference of 0.2 in [−1, 1] is 0.1 in [0, 1]: MSE 0.01, 20 dB.
        let b = &a + 0.2;
        assert!((psnr(&a, &b) - 20.0).abs() < 1e-4);
        assert!(ramped(0.1, 0, 100) > 0.0);
        assert!((ramped(0.1, 50, 100) - 0.1).abs() < 1e-12);
        assert!(ramped(0.1, 99, 100) < 0.01);
    }

    #[test]
    fn photos_resize_by_area_and_must_be_square() {
        let image = RgbImage::new(
            4,
            4,
            (0..48).map(|i| if i % 6 < 3 { 255 } else { 0 }).collect(),
        )
        .unwrap();
        let t = photo_tensor(&image, 2).unwrap();
        assert_eq!(t.size(), [1, 3, 2, 2]);
        // Alternating white and black columns average to grey.
        assert!((t.double_value(&[0, 0, 0, 0])).abs() < 1e-6);
        let wide = RgbImage::filled(4, 2, [0, 0, 0]);
        assert!(photo_tensor(&wide, 2)
            .unwrap_err()
            .to_string()
            .contains("square"));
    }
}
