//! The training loop (paper sec. 3.4, appendix): the generator against EG3D's dual
//! discriminator and a face discriminator on the head crop, both conditioned on camera
//! and body, with the paper's losses, generator EMA, conditioning swap, flip
//! augmentation, lazy R1, resolution growth, snapshots and exact resume.

use crate::adam::Adam;
use crate::checkpoint::{self, named_variables};
use crate::config::Config;
use crate::data::{BatchLoader, Dataset, LoaderOptions, OpenOptions};
use crate::discriminator::{
    crop_resize, dual_input, face_crop_size, Discriminator, DiscriminatorConfig,
};
use crate::generator::{GenerateOptions, Generator, GeneratorInput};
use crate::image_io::{grid, images_from_tensor, write_png};
use crate::losses;
use crate::model::{CONFIG_KEY, FORMAT, FORMAT_KEY, GENERATOR_PREFIX};
use crate::posed_body::BodyContext;
use crate::stylegan::upfirdn::resize_bilinear_aa;
use crate::stylegan::NoiseMode;
use anyhow::{bail, Context, Result};
use avatargen_body::skeleton::HEAD;
use avatargen_body::{BodyModel, BodyParams};
use indicatif::{ProgressBar, ProgressStyle};
use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;
use tch::{nn, Device, Kind, Tensor};

pub const CHECKPOINT_FILE: &str = "checkpoint.safetensors";
pub const METRICS_FILE: &str = "metrics.jsonl";

#[derive(Debug, Clone)]
pub struct TrainOptions {
    pub data: PathBuf,
    pub out: PathBuf,
    pub config: Config,
    /// Stop after this many thousand real images.
    pub kimg: f64,
    /// Stop after this much wall time, if given.
    pub minutes: Option<f64>,
    pub resume: bool,
    pub seed: u64,
    pub device: Device,
    pub progress: bool,
}

/// One step's losses, as logged.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct StepMetrics {
    pub step: u64,
    pub kimg: f64,
    pub generator: f64,
    pub discriminator: f64,
    pub adversarial_g: f64,
    pub r1: f64,
    pub eikonal: f64,
    pub minimal_surface: f64,
    pub deformation: f64,
    pub prior: f64,
    /// Mean D logits on real and fake images: their gap is the D's real/fake margin.
    pub real_logit: f64,
    pub fake_logit: f64,
    pub alpha: f64,
    pub sec_per_kimg: f64,
    /// Wall-clock seconds of the generator's half of the step (forward, losses,
    /// backward, update) and of the discriminator's (with R1 when it ran).
    #[serde(default)]
    pub seconds_generator: f64,
    #[serde(default)]
    pub seconds_discriminator: f64,
}

pub struct Trainer {
    pub config: Config,
    pub device: Device,
    pub generator_vs: nn::VarStore,
    pub generator: Generator,
    pub ema_vs: nn::VarStore,
    pub ema: Generator,
    pub discriminator_vs: nn::VarStore,
    pub discriminator: Discriminator,
    pub face: Option<Discriminator>,
    pub context: BodyContext,
    pub adam_g: Adam,
    pub adam_d: Adam,
    pub step: u64,
    pub images_seen: u64,
    pub seed: u64,
}

impl Trainer {
    pub fn new(config: &Config, seed: u64, device: Device) -> Result<Self> {
        tch::manual_seed(seed as i64);
        let generator_vs = nn::VarStore::new(device);
        let generator = Generator::new(generator_vs.root(), config)?;
        let mut ema_vs = nn::VarStore::new(device);
        let ema = Generator::new(ema_vs.root(), config)?;
        ema_vs.copy(&generator_vs)?;
        let discriminator_vs = nn::VarStore::new(device);
        let t = &config.train;
        let d_config = DiscriminatorConfig {
            resolution: config.generator.image_resolution as i64,
            in_channels: 6,
            c_dim: 25 + avatargen_body::pose::BODY_VECTOR_LEN as i64,
            channel_base: t.disc_channel_base as i64,
            channel_max: t.disc_channel_max as i64,
            mapping_layers: t.disc_mapping_layers as i64,
            mbstd_group: 4,
            bf16_blocks: t.disc_bf16_blocks as i64,
        };
        let discriminator = Discriminator::new(discriminator_vs.root() / "image", &d_config);
        let face = t
            .face_discriminator
            .then(|| Discriminator::new(discriminator_vs.root() / "face", &d_config.face()));
        let model = BodyModel::load_named(&config.body_model)?;
        let context = BodyContext::new(model)?.to_device(device);
        Ok(Trainer {
            config: config.clone(),
            device,
            generator_vs,
            generator,
            ema_vs,
            ema,
            discriminator_vs,
            discriminator,
            face,
            context,
            adam_g: Adam::new(t.lr_generator, t.adam_betas),
            adam_d: Adam::new(t.lr_discriminator, t.adam_betas),
            step: 0,
            images_seen: 0,
            seed,
        })
    }

    /// Neural rendering resolution at the current point of the growth schedule.
    pub fn neural_resolution(&self) -> i64 {
        let g = &self.config.generator;
        if (self.images_seen as f64) < self.config.train.growth_kimg * 1000.0 {
            g.neural_resolution as i64
        } else {
            g.neural_resolution_final as i64
        }
    }

    /// Pixel position (B, 2) of each body's head joint in images of `resolution`, seen
    /// by `cameras` (B, 25): the centre of the face crop.
    fn head_centres(&self, cameras: &Tensor, bodies: &Tensor, resolution: i64) -> Tensor {
        let params = BodyParams::from_vectors(&bodies.to_kind(Kind::Float));
        let head = tch::no_grad(|| {
            self.context
                .model
                .forward(&params)
                .joints
                .select(1, HEAD as i64)
        });
        project(cameras, &head, resolution)
    }

    /// One generator step and one discriminator step on a batch.
    pub fn train_step(
        &mut self,
        images: &Tensor,
        cameras: &Tensor,
        bodies: &Tensor,
    ) -> Result<StepMetrics> {
        let started = Instant::now();
        tch::manual_seed((self.seed.wrapping_mul(1_000_003) ^ self.step) as i64);
        let cfg = self.config.clone();
        let batch = images.size()[0];
        let resolution = cfg.generator.image_resolution as i64;
        let real = resize_bilinear_aa(&images.to_device(self.device), resolution);
        let cameras = cameras.to_device(self.device).to_kind(Kind::Float);
        let bodies = bodies.to_device(self.device).to_kind(Kind::Float);
        let neural = self.neural_resolution();
        // Conditioning swap: some samples render from another sample's camera.
        let swap = Tensor::rand([batch], (Kind::Float, self.device)).lt(cfg.train.swap_probability);
        let shuffled =
            cameras.index_select(0, &Tensor::randperm(batch, (Kind::Int64, self.device)));
        let render_camera = shuffled.where_self(&swap.unsqueeze(1), &cameras);
        let input = GeneratorInput {
            z: Tensor::randn(
                [batch, cfg.generator.z_dim as i64],
                (Kind::Float, self.device),
            ),
            conditioning_camera: cameras.shallow_clone(),
            render_camera: render_camera.shallow_clone(),
            body: bodies.shallow_clone(),
        };
        let options = GenerateOptions::training(&cfg, neural);
        let out = self.generator.forward(&self.context, &input, &options)?;
        let fake_condition = Tensor::cat(&[&render_camera, &bodies], 1);
        let real_condition = Tensor::cat(&[&cameras, &bodies], 1);
        let fake_heads = self.head_centres(&render_camera, &bodies, resolution);
        let real_heads = self.head_centres(&cameras, &bodies, resolution);
        let crop = face_crop_size(resolution);
        let face_logits = |d: &Discriminator, image: &Tensor, heads: &Tensor, c: &Tensor| {
            d.forward(&crop_resize(image, heads, crop, d.config().resolution), c)
        };

        // Generator. The discriminators' weights need no gradient here (StyleGAN2-ADA
        // switches them off too): that spares a third of their backward pass.
        self.discriminator_vs.freeze();
        let fake_logits =
            self.discriminator
                .forward_dual(&out.image, &out.raw_rgb, &fake_condition);
        let mut adversarial = losses::generator_adversarial(&fake_logits);
        if let Some(face) = &self.face {
            adversarial += losses::generator_adversarial(&face_logits(
                face,
                &out.image,
                &fake_heads,
                &fake_condition,
            ));
        }
        let samples = out.samples.as_ref().context("training keeps sample data")?;
        let l = &cfg.loss;
        let eikonal = losses::eikonal(&samples.sdf, &samples.leaves);
        let minimal_surface = losses::minimal_surface(&samples.sdf, l.minimal_surface_sharpness);
        let deformation = losses::deformation(&samples.deformation);
        let prior = if l.body_sdf_prior {
            losses::sdf_prior(&samples.sdf, &samples.prior_target, l.prior_kappa)
        } else {
            Tensor::zeros([], (Kind::Float, self.device))
        };
        let generator_loss = &adversarial
            + &eikonal * l.eikonal
            + &minimal_surface * l.minimal_surface
            + &deformation * l.deformation
            + &prior * l.prior;
        let named = [
            ("adversarial_g", &adversarial),
            ("eikonal", &eikonal),
            ("minimal_surface", &minimal_surface),
            ("deformation", &deformation),
            ("prior", &prior),
        ];
        let finite = guard_finite(&named);
        if finite.is_ok() {
            crate::adam::zero_grad(&self.generator_vs);
            generator_loss.backward();
        }
        self.discriminator_vs.unfreeze();
        finite?;
        self.adam_g.update(&self.generator_vs);

        let seconds_generator = started.elapsed().as_secs_f64();
        let started = Instant::now();

        // Discriminator.
        let fake_image = out.image.detach();
        let fake_raw = out.raw_rgb.detach();
        let lazy_r1 = l.r1_interval > 0 && self.step.is_multiple_of(l.r1_interval as u64);
        let real_image = real.detach().set_requires_grad(lazy_r1);
        let real_raw = resize_bilinear_aa(&real_image, neural);
        let fake_d = self
            .discriminator
            .forward_dual(&fake_image, &fake_raw, &fake_condition);
        let real_d = self
            .discriminator
            .forward(&dual_input(&real_image, &real_raw), &real_condition);
        let mut discriminator_loss = losses::discriminator_adversarial(&real_d, &fake_d);
        let mut real_logits_for_r1 = real_d.sum(Kind::Float);
        let mut r1_inputs = vec![real_image.shallow_clone()];
        if let Some(face) = &self.face {
            let fake_face = face_logits(face, &fake_image, &fake_heads, &fake_condition);
            // The real crop is the face discriminator's own input, so R1 differentiates
            // with respect to it (grid sampling has no second derivative to go through).
            let real_crop =
                crop_resize(&real.detach(), &real_heads, crop, face.config().resolution)
                    .detach()
                    .set_requires_grad(lazy_r1);
            let real_face = face.forward(&real_crop, &real_condition);
            discriminator_loss += losses::discriminator_adversarial(&real_face, &fake_face);
            real_logits_for_r1 += real_face.sum(Kind::Float);
            r1_inputs.push(real_crop);
        }
        let r1 = if lazy_r1 {
            let inputs: Vec<&Tensor> = r1_inputs.iter().collect();
            losses::r1_penalty(&real_logits_for_r1.view([1]), &inputs) / batch as f64
        } else {
            Tensor::zeros([], (Kind::Float, self.device))
        };
        let r1_weight = l.r1_gamma / 2.0 * l.r1_interval.max(1) as f64;
        let total_d = &discriminator_loss + &r1 * r1_weight;
        guard_finite(&[("discriminator", &discriminator_loss), ("r1", &r1)])?;
        crate::adam::zero_grad(&self.discriminator_vs);
        total_d.backward();
        self.adam_d.update(&self.discriminator_vs);
        let seconds_discriminator = started.elapsed().as_secs_f64();

        // Generator EMA, with a half-life of ema_kimg thousand images.
        let beta = 0.5f64.powf(batch as f64 / (cfg.train.ema_kimg * 1000.0).max(1e-8));
        tch::no_grad(|| {
            let source = self.generator_vs.variables();
            for (name, mut target) in self.ema_vs.variables() {
                let s = &source[&name];
                if s.requires_grad() {
                    target.copy_(&s.lerp(&target, beta));
                } else {
                    target.copy_(s);
                }
            }
        });
        self.step += 1;
        self.images_seen += batch as u64;
        let value = |t: &Tensor| t.double_value(&[]);
        Ok(StepMetrics {
            step: self.step,
            kimg: self.images_seen as f64 / 1000.0,
            generator: value(&generator_loss),
            discriminator: value(&discriminator_loss),
            adversarial_g: value(&adversarial),
            r1: value(&r1),
            eikonal: value(&eikonal),
            minimal_surface: value(&minimal_surface),
            deformation: value(&deformation),
            prior: value(&prior),
            real_logit: real_d.mean(Kind::Float).double_value(&[]),
            fake_logit: fake_d.mean(Kind::Float).double_value(&[]),
            alpha: self.generator.field.alpha().double_value(&[0]),
            sec_per_kimg: 0.0,
            seconds_generator,
            seconds_discriminator,
        })
    }

    /// Everything needed to continue exactly: both generators, the discriminators, the
    /// optimiser moments, the step and the config.
    pub fn save(&self, path: &Path, data: &Path) -> Result<()> {
        let mut tensors = named_variables(&self.ema_vs, GENERATOR_PREFIX);
        tensors.extend(named_variables(&self.generator_vs, "generator_train"));
        tensors.extend(named_variables(&self.discriminator_vs, "discriminator"));
        tensors.extend(self.adam_g.state("adam_g"));
        tensors.extend(self.adam_d.state("adam_d"));
        let metadata = BTreeMap::from([
            (FORMAT_KEY.to_string(), FORMAT.to_string()),
            (CONFIG_KEY.to_string(), serde_json::to_string(&self.config)?),
            ("step".to_string(), self.step.to_string()),
            ("images_seen".to_string(), self.images_seen.to_string()),
            (
                "adam_steps".to_string(),
                format!("{} {}", self.adam_g.step, self.adam_d.step),
            ),
            ("seed".to_string(), self.seed.to_string()),
            ("data".to_string(), data.display().to_string()),
        ]);
        checkpoint::save(path, &tensors, &metadata)
    }

    /// A trainer continuing the run saved at `path`.
    pub fn resume(path: &Path, device: Device) -> Result<Self> {
        let file = checkpoint::read(path)?;
        let config = crate::model::config_of(&file, path)?;
        let number = |key: &str| -> Result<u64> {
            file.metadata
                .get(key)
                .and_then(|v| v.parse().ok())
                .with_context(|| {
                    format!(
                        "{}: checkpoint has no training `{key}` (is it a training checkpoint?)",
                        path.display()
                    )
                })
        };
        let seed = number("seed")?;
        let mut trainer = Trainer::new(&config, seed, device)?;
        checkpoint::load_into(&file, GENERATOR_PREFIX, &mut trainer.ema_vs, path)?;
        checkpoint::load_into(&file, "generator_train", &mut trainer.generator_vs, path)?;
        checkpoint::load_into(&file, "discriminator", &mut trainer.discriminator_vs, path)?;
        trainer.adam_g.restore("adam_g", &file.tensors, device);
        trainer.adam_d.restore("adam_d", &file.tensors, device);
        trainer.step = number("step")?;
        trainer.images_seen = number("images_seen")?;
        let steps = file.metadata.get("adam_steps").cloned().unwrap_or_default();
        let mut parts = steps
            .split_whitespace()
            .map(|s| s.parse::<i64>().unwrap_or(0));
        trainer.adam_g.step = parts.next().unwrap_or(0);
        trainer.adam_d.step = parts.next().unwrap_or(0);
        Ok(trainer)
    }
}

/// Stops with the offending loss named when a loss is NaN or infinite (before any
/// update, so the last checkpoint stays good).
fn guard_finite(named: &[(&str, &Tensor)]) -> Result<()> {
    for (name, t) in named {
        let v = t.double_value(&[]);
        if !v.is_finite() {
            bail!(
                "loss `{name}` became {v}; stopping (the last checkpoint is the last good state)"
            );
        }
    }
    Ok(())
}

/// Pixel coordinates (B, 2) of world points (B, 3) seen by cameras (B, 25) in images of
/// `resolution` (DESIGN.md camera convention).
pub fn project(cameras: &Tensor, points: &Tensor, resolution: i64) -> Tensor {
    let b = cameras.size()[0];
    let cam_to_world = cameras.narrow(1, 0, 16).view([b, 4, 4]);
    let k = cameras.narrow(1, 16, 9).view([b, 3, 3]);
    let rotation = cam_to_world.narrow(1, 0, 3).narrow(2, 0, 3);
    let origin = cam_to_world.narrow(1, 0, 3).select(2, 3);
    let local = rotation
        .transpose(1, 2)
        .matmul(&(points - origin).unsqueeze(-1));
    let projected = k.matmul(&local).squeeze_dim(-1);
    let z = projected.select(1, 2).clamp_min(1e-6).unsqueeze(1);
    projected.narrow(1, 0, 2) / z * resolution as f64
}

/// Runs `avatargen train`.
pub fn run(options: &TrainOptions) -> Result<Trainer> {
    std::fs::create_dir_all(&options.out)
        .with_context(|| format!("cannot create {}", options.out.display()))?;
    let checkpoint_path = options.out.join(CHECKPOINT_FILE);
    let mut trainer = if options.resume {
        Trainer::resume(&checkpoint_path, options.device)?
    } else {
        Trainer::new(&options.config, options.seed, options.device)?
    };
    let config = trainer.config.clone();
    let dataset = Arc::new(Dataset::open(&options.data, &OpenOptions::default())?);
    let loader_options = LoaderOptions {
        batch_size: config.train.batch_size,
        seed: trainer.seed,
        flip: config.train.flip,
        ..LoaderOptions::default()
    };
    let mut loader = BatchLoader::new(dataset.clone(), &loader_options)?;
    // The loader's stream is fixed by its seed: replaying the batches already used puts a
    // resumed run on the very batches the continuous run would see.
    for _ in 0..trainer.step {
        loader.next_batch()?;
    }
    let target_images = (options.kimg * 1000.0) as u64;
    let bar = if options.progress {
        ProgressBar::new(target_images)
    } else {
        ProgressBar::hidden()
    };
    bar.set_style(ProgressStyle::with_template(
        "train {bar:30} {pos}/{len} img {msg} [{elapsed}<{eta}]",
    )?);
    bar.set_position(trainer.images_seen.min(target_images));
    let mut metrics_file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(options.out.join(METRICS_FILE))
        .with_context(|| format!("cannot open {}", options.out.join(METRICS_FILE).display()))?;
    let started = Instant::now();
    let snapshot_every = (config.train.snapshot_kimg * 1000.0).max(1.0) as u64;
    let mut next_snapshot = (trainer.images_seen / snapshot_every + 1) * snapshot_every;
    let fixed = snapshot_inputs(&dataset, 4)?;
    while trainer.images_seen < target_images {
        if let Some(m) = options.minutes {
            if started.elapsed().as_secs_f64() > m * 60.0 {
                break;
            }
        }
        let step_started = Instant::now();
        let batch = loader.next_batch()?;
        let mut metrics = trainer.train_step(&batch.images, &batch.cameras, &batch.bodies)?;
        metrics.sec_per_kimg =
            step_started.elapsed().as_secs_f64() * 1000.0 / config.train.batch_size as f64;
        writeln!(metrics_file, "{}", serde_json::to_string(&metrics)?)?;
        bar.set_position(trainer.images_seen.min(target_images));
        bar.set_message(format!(
            "kimg {:.2} G {:.3} D {:.3} R1 {:.3} eik {:.3} prior {:.4} {:.0} s/kimg",
            metrics.kimg,
            metrics.generator,
            metrics.discriminator,
            metrics.r1,
            metrics.eikonal,
            metrics.prior,
            metrics.sec_per_kimg
        ));
        if trainer.images_seen >= next_snapshot {
            snapshot(&trainer, &fixed, &options.out)?;
            trainer.save(&checkpoint_path, &options.data)?;
            next_snapshot += snapshot_every;
        }
    }
    bar.finish_and_clear();
    snapshot(&trainer, &fixed, &options.out)?;
    trainer.save(&checkpoint_path, &options.data)?;
    Ok(trainer)
}

/// Fixed seeds, cameras and bodies for snapshot grids: the first `count` entries.
pub struct SnapshotInputs {
    pub cameras: Tensor,
    pub bodies: Tensor,
}

pub fn snapshot_inputs(dataset: &Dataset, count: usize) -> Result<SnapshotInputs> {
    let n = count.min(dataset.len()).max(1);
    let mut cameras = Vec::new();
    let mut bodies = Vec::new();
    for e in dataset.entries().iter().take(n) {
        cameras.extend_from_slice(&e.label.camera);
        bodies.extend(e.label.body.to_vector());
    }
    Ok(SnapshotInputs {
        cameras: Tensor::from_slice(&cameras).view([n as i64, 25]),
        bodies: Tensor::from_slice(&bodies).view([n as i64, -1]),
    })
}

/// The EMA generator's images of fixed seeds (rows) with the fixed labels (columns).
pub fn snapshot(trainer: &Trainer, fixed: &SnapshotInputs, out: &Path) -> Result<()> {
    let device = trainer.device;
    let n = fixed.cameras.size()[0];
    let mut tiles = Vec::new();
    for seed in 0..n as u64 {
        let z = crate::model::latent(seed, trainer.config.generator.z_dim)
            .to_device(device)
            .view([1, -1])
            .expand([n, -1], false);
        let input = GeneratorInput {
            z: z.contiguous(),
            conditioning_camera: fixed.cameras.to_device(device),
            render_camera: fixed.cameras.to_device(device),
            body: fixed.bodies.to_device(device),
        };
        let mut options = GenerateOptions::inference(&trainer.config, 1.0);
        options.neural_resolution = trainer.neural_resolution();
        options.noise = NoiseMode::Const;
        let output = tch::no_grad(|| trainer.ema.forward(&trainer.context, &input, &options))?;
        tiles.extend(images_from_tensor(&output.image)?);
    }
    let path = out.join(format!("snapshot_{:06}.png", trainer.images_seen / 1000));
    write_png(&path, &grid(&tiles, n as usize, 2, [255, 255, 255])?)?;
    write_png(
        &out.join("snapshot_latest.png"),
        &grid(&tiles, n as usize, 2, [255, 255, 255])?,
    )?;
    Ok(())
}
