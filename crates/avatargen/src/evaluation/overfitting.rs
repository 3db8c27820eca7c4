//! Is the discriminator memorising its training images? ADA's diagnosis (Karras et al.
//! 2020, "Training generative adversarial networks with limited data", §2): on a small
//! dataset the discriminator's logits on real images it never trained on fall towards
//! those of generated images while the training images' stay high, and from then on its
//! gradients teach the generator the training set's particulars rather than the data's
//! distribution, so FID rises. `r_t = E[sign D(x_train)]` is the heuristic ADA steers its
//! augmentation by (target 0.6).
//!
//! The outline probe asks the same discriminator which way it would move a body's outline:
//! its mean logit change when every image's outline grows by one pixel and when it shrinks
//! by one, in the final and the raw image alike, on the data (its masks) and on the
//! generator's renders (their opacity). Where a thinner outline scores higher on the
//! renders, the adversarial gradient thins the limbs.

use crate::data::dataset::Dataset;
use crate::data::loader::{BatchLoader, LoaderOptions};
use crate::evaluation::measures::dataset_masks;
use crate::model::{GenerateOptions, GeneratorInput};
use crate::stylegan::upfirdn::{gaussian_blur, resize_bilinear_aa};
use crate::training::Trainer;
use anyhow::{anyhow, ensure, Result};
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
    /// The blur of the final images at the checkpoint's kimg (`loss.blur_sigma_at`),
    /// which all three sets pass as in training.
    pub blur_sigma: f64,
    /// With `outline`: how the logits move when the outlines move.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub outline: Option<OutlineProbe>,
}

/// Mean logit change when each image's outline moves outwards (`grown`) or inwards
/// (`shrunk`) by one pixel.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct OutlineResponse {
    pub grown: f64,
    pub shrunk: f64,
}

/// [`OutlineResponse`] on the training images (outline from the data's `masks/`) and on
/// the generated ones (outline where the render's opacity crosses 0.5).
#[derive(Debug, Clone, Copy, Serialize)]
pub struct OutlineProbe {
    pub real: OutlineResponse,
    pub generated: OutlineResponse,
}

/// `image` (B, C, H, W) with the outline of `mask` (B, 1, H, W, values 0 or 1) moved by
/// one pixel: grown, each outside pixel with an inside 4-neighbour takes the mean colour
/// of its inside neighbours; shrunk, each inside pixel with an outside 4-neighbour takes
/// the mean colour of its outside neighbours. Pixels beyond the border count as neither.
pub fn move_outline(image: &Tensor, mask: &Tensor, grow: bool) -> Tensor {
    let (b, c, h, w) = image.size4().expect("move_outline expects an NCHW image");
    let cross = Tensor::from_slice(&[0f32, 1., 0., 1., 0., 1., 0., 1., 0.])
        .view([1, 1, 3, 3])
        .to_device(image.device());
    let source = if grow {
        mask.shallow_clone()
    } else {
        1.0 - mask
    };
    let neighbours = |x: &Tensor| x.conv2d(&cross, None::<Tensor>, [1, 1], [1, 1], [1, 1], 1);
    let count = neighbours(&source);
    let sum = neighbours(&(image * &source).reshape([b * c, 1, h, w])).reshape([b, c, h, w]);
    let moved = (1.0 - &source) * count.gt(0.0).to_kind(Kind::Float);
    image * (1.0 - &moved) + sum / count.clamp_min(1.0) * moved
}

/// `opacity` (B, 1, h, w) in [0, 1] at `size`², thresholded at one half.
fn outline_mask(opacity: &Tensor, size: i64) -> Tensor {
    resize_bilinear_aa(opacity, size)
        .gt(0.5)
        .to_kind(Kind::Float)
}

/// The image discriminator's logits on `num` images drawn from `training` (the run's own
/// data), `num` from `held_out` (same distribution, never trained on) and `num` images
/// of the generator being trained at the training images' labels, with training noise
/// and the final images blurred as at the checkpoint's kimg: what the discriminator sees
/// in a training step. With `outline`, also the [`OutlineProbe`] on the training images
/// and the generated ones; it needs the training data's masks.
pub fn discriminator_logits(
    trainer: &Trainer,
    training: Arc<Dataset>,
    held_out: Arc<Dataset>,
    num: usize,
    seed: u64,
    outline: bool,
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
    let blur_sigma = trainer
        .config
        .loss
        .blur_sigma_at(trainer.images_seen as f64 / 1000.0);
    let judge = |image: &Tensor, raw: &Tensor, condition: &Tensor| {
        tch::no_grad(|| d.forward_dual(&gaussian_blur(image, blur_sigma), raw, condition))
    };
    // Per image, the logit change with the outline [grown, shrunk], of [the data, the
    // generated images]; cut to `num` like the sets.
    let mut moved: [[Vec<f64>; 2]; 2] = Default::default();
    let probe =
        |image: &Tensor, raw: &Tensor, opacity: &Tensor, condition: &Tensor, base: &[f64]| {
            let masks = (
                outline_mask(opacity, image.size()[3]),
                outline_mask(opacity, raw.size()[3]),
            );
            [true, false].map(|grow| {
                let changed = judge(
                    &move_outline(image, &masks.0, grow),
                    &move_outline(raw, &masks.1, grow),
                    condition,
                );
                logit_values(&changed)
                    .iter()
                    .zip(base)
                    .map(|(a, b)| a - b)
                    .collect::<Vec<_>>()
            })
        };
    let training_masks = training.clone();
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
                let real_raw = resize_bilinear_aa(&real, neural);
                let logits = logit_values(&judge(&real, &real_raw, &condition));
                if which == 0 && outline {
                    let entries: Vec<_> = batch
                        .indices
                        .iter()
                        .map(|&i| &training_masks.entries()[i])
                        .collect();
                    let masks = dataset_masks(&training_masks, &entries, resolution as usize)?
                        .ok_or_else(|| {
                            anyhow!(
                                "{}: the outline probe needs the data's masks (masks/NAME beside images/NAME, as `data synth` writes them)",
                                training_masks.path().display()
                            )
                        })?;
                    let opacity = Tensor::from_slice(&masks.concat())
                        .view([n, 1, resolution, resolution])
                        .to_device(device);
                    let [grown, shrunk] = probe(&real, &real_raw, &opacity, &condition, &logits);
                    moved[0][0].extend(grown);
                    moved[0][1].extend(shrunk);
                }
                sets[which].extend(logits);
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
                    let out = tch::no_grad(|| {
                        trainer
                            .generator
                            .forward(&trainer.context, &input, &generate)
                    })?;
                    let fake = logit_values(&judge(&out.image, &out.raw_rgb, &condition));
                    if outline {
                        let [grown, shrunk] =
                            probe(&out.image, &out.raw_rgb, &out.mask, &condition, &fake);
                        moved[1][0].extend(grown);
                        moved[1][1].extend(shrunk);
                    }
                    sets[2].extend(fake);
                }
            }
            sets[which].truncate(num);
        }
        Ok(())
    })?;
    sets[2].truncate(num);
    let mean = |changes: &[f64]| {
        let changes = &changes[..changes.len().min(num)];
        changes.iter().sum::<f64>() / changes.len().max(1) as f64
    };
    let response = |[grown, shrunk]: &[Vec<f64>; 2]| OutlineResponse {
        grown: mean(grown),
        shrunk: mean(shrunk),
    };
    let outline = outline.then(|| OutlineProbe {
        real: response(&moved[0]),
        generated: response(&moved[1]),
    });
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
        blur_sigma,
        outline,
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

    fn image_of(values: &[f32], channels: i64) -> Tensor {
        Tensor::from_slice(values).view([1, channels, 5, 5])
    }

    #[test]
    fn an_outline_moves_by_one_pixel_taking_its_neighbours_mean_colour() {
        // One inside pixel at the centre, value 5; its four neighbours 1, 2, 3, 6.
        let mut v = [0f32; 25];
        let mut m = [0f32; 25];
        let at = |x: usize, y: usize| y * 5 + x;
        v[at(2, 2)] = 5.0;
        m[at(2, 2)] = 1.0;
        for (x, y, value) in [(2, 1, 1.0), (2, 3, 2.0), (1, 2, 3.0), (3, 2, 6.0)] {
            v[at(x, y)] = value;
        }
        v[at(0, 0)] = 9.0; // far from the outline: never changes
        let (image, mask) = (image_of(&v, 1), image_of(&m, 1));
        let grown = Vec::<f32>::try_from(move_outline(&image, &mask, true).view([-1])).unwrap();
        let mut want = v;
        for (x, y) in [(2, 1), (2, 3), (1, 2), (3, 2)] {
            want[at(x, y)] = 5.0;
        }
        assert_eq!(grown, want);
        let shrunk = Vec::<f32>::try_from(move_outline(&image, &mask, false).view([-1])).unwrap();
        let mut want = v;
        want[at(2, 2)] = (1.0 + 2.0 + 3.0 + 6.0) / 4.0;
        assert_eq!(shrunk, want);

        // An outside pixel between two inside ones takes their mean, per channel; at the
        // border only the neighbours inside the image count.
        let mut v = [0f32; 50];
        let mut m = [0f32; 25];
        for (x, y, value) in [(2, 1, 4.0), (1, 2, 8.0), (0, 4, 7.0)] {
            m[at(x, y)] = 1.0;
            v[at(x, y)] = value;
            v[25 + at(x, y)] = -value;
        }
        v[at(1, 4)] = 1.0;
        v[at(0, 3)] = 3.0;
        let (image, mask) = (image_of(&v, 2), image_of(&m, 1));
        let grown = Vec::<f32>::try_from(move_outline(&image, &mask, true).view([-1])).unwrap();
        assert_eq!(grown[at(1, 1)], 6.0);
        assert_eq!(grown[25 + at(1, 1)], -6.0);
        let shrunk = Vec::<f32>::try_from(move_outline(&image, &mask, false).view([-1])).unwrap();
        // The corner's outside neighbours are (1, 4) and (0, 3): 1 and 3.
        assert_eq!(shrunk[at(0, 4)], 2.0);
        assert_eq!(shrunk[25 + at(0, 4)], 0.0);
        // Nothing moves without an outline.
        let empty = Tensor::zeros([1, 1, 5, 5], (Kind::Float, tch::Device::Cpu));
        for grow in [true, false] {
            assert_eq!(
                Vec::<f32>::try_from(move_outline(&image, &empty, grow).view([-1])).unwrap(),
                v.to_vec()
            );
        }
    }
}
