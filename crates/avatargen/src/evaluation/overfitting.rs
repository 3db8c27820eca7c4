//! Is the discriminator memorising its training images? ADA's diagnosis (Karras et al.
//! 2020, "Training generative adversarial networks with limited data", §2): on a small
//! dataset the discriminator's logits on real images it never trained on fall towards
//! those of generated images while the training images' stay high, and from then on its
//! gradients teach the generator the training set's particulars rather than the data's
//! distribution, so FID rises. `r_t = E[sign D(x_train)]` is the heuristic ADA steers its
//! augmentation by (target 0.6).

use crate::data::dataset::Dataset;
use crate::data::loader::{BatchLoader, LoaderOptions};
use crate::discriminator::dual::dual_input;
use crate::model::{GenerateOptions, GeneratorInput};
use crate::stylegan::upfirdn::resize_bilinear_aa;
use crate::training::Trainer;
use anyhow::{ensure, Result};
use serde::Serialize;
use std::sync::Arc;
use tch::{Kind, Tensor};

/// The image discriminator's logits on one set of images.
#[derive(Debug, Clone, Serialize)]
pub struct LogitStats {
    pub count: usize,
    pub mean: f64,
    pub std: f64,
    /// E[sign D(x)]: ADA's r_t on the training images.
    pub mean_sign: f64,
}

impl LogitStats {
    pub fn of(logits: &[f64]) -> Self {
        let n = logits.len().max(1) as f64;
        let mean = logits.iter().sum::<f64>() / n;
        let var = logits.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n;
        let mean_sign = logits.iter().map(|x| x.signum()).sum::<f64>() / n;
        LogitStats {
            count: logits.len(),
            mean,
            std: var.sqrt(),
            mean_sign,
        }
    }
}

/// The three sets ADA compares, and how far the held-out reals have moved from the
/// training reals towards the generated images (0: judged as the training images, 1:
/// judged as fakes).
#[derive(Debug, Clone, Serialize)]
pub struct DiscriminatorLogits {
    pub kimg: f64,
    pub training: LogitStats,
    pub held_out: LogitStats,
    pub generated: LogitStats,
    pub r_t: f64,
    pub held_out_towards_generated: f64,
}

/// The image discriminator's logits on `num` images drawn from `training` (the run's own
/// data), `num` from `held_out` (same distribution, never trained on) and `num` images
/// of the generator being trained at the training images' labels, with training noise:
/// what the discriminator sees in a training step.
pub fn discriminator_logits(
    trainer: &Trainer,
    training: Arc<Dataset>,
    held_out: Arc<Dataset>,
    num: usize,
    seed: u64,
) -> Result<DiscriminatorLogits> {
    ensure!(num >= 1, "--num: at least one image per set");
    let batch_size = trainer.config.train.batch_size.clamp(1, 16);
    let resolution = trainer.config.generator.image_resolution as i64;
    let neural = trainer.neural_resolution();
    let device = trainer.device;
    let options = LoaderOptions {
        batch_size,
        seed,
        flip: false,
        workers: 1,
        ..LoaderOptions::default()
    };
    let d = &trainer.discriminators.image;
    let mut sets: [Vec<f64>; 3] = Default::default();
    let mut generate = GenerateOptions::training(&trainer.config, neural);
    generate.update_w_avg = false;
    // The latents and the training noise follow from `seed` alone.
    crate::random_stream::with_stream(seed, || -> Result<()> {
        for (which, dataset) in [(0, training), (1, held_out)] {
            let mut loader = BatchLoader::new(dataset, &options)?;
            while sets[which].len() < num {
                let batch = loader.next_batch()?;
                let n = batch.images.size()[0];
                let real = resize_bilinear_aa(&batch.images.to_device(device), resolution);
                let cameras = batch.cameras.to_device(device).to_kind(Kind::Float);
                let bodies = batch.bodies.to_device(device).to_kind(Kind::Float);
                let condition = Tensor::cat(&[&cameras, &bodies], 1);
                let logits = tch::no_grad(|| {
                    d.forward(
                        &dual_input(&real, &resize_bilinear_aa(&real, neural)),
                        &condition,
                    )
                });
                sets[which].extend(logit_values(&logits));
                if which == 0 {
                    let input = GeneratorInput {
                        z: crate::random_stream::randn(
                            &[n, trainer.config.generator.z_dim as i64],
                            (Kind::Float, device),
                        ),
                        conditioning_camera: cameras.shallow_clone(),
                        render_camera: cameras,
                        body: bodies,
                    };
                    let fake = tch::no_grad(|| -> Result<Tensor> {
                        let out = trainer
                            .generator
                            .forward(&trainer.context, &input, &generate)?;
                        Ok(d.forward_dual(&out.image, &out.raw_rgb, &condition))
                    })?;
                    sets[2].extend(logit_values(&fake));
                }
            }
            sets[which].truncate(num);
        }
        Ok(())
    })?;
    sets[2].truncate(num);
    let [training, held_out, generated] = sets.map(|s| LogitStats::of(&s));
    let gap = training.mean - generated.mean;
    Ok(DiscriminatorLogits {
        kimg: trainer.images_seen as f64 / 1000.0,
        r_t: training.mean_sign,
        held_out_towards_generated: if gap.abs() > 1e-12 {
            (training.mean - held_out.mean) / gap
        } else {
            0.0
        },
        training,
        held_out,
        generated,
    })
}

fn logit_values(logits: &Tensor) -> Vec<f64> {
    let flat = logits
        .to_device(tch::Device::Cpu)
        .to_kind(Kind::Double)
        .view([-1]);
    Vec::<f64>::try_from(&flat).unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn logit_statistics_by_hand() {
        let s = LogitStats::of(&[1.0, 3.0, -2.0, 2.0]);
        assert_eq!(s.count, 4);
        assert!((s.mean - 1.0).abs() < 1e-12);
        // Deviations 0, 2, −3, 1: variance 14/4.
        assert!((s.std - (14.0f64 / 4.0).sqrt()).abs() < 1e-12);
        assert!((s.mean_sign - 0.5).abs() < 1e-12);
    }
}
