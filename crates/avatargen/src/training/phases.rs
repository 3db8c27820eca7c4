//! One training step in named phases, as EG3D's `loss.py`:
//!
//! 1. [`generator_main`]: the non-saturating adversarial loss of the fakes, through the
//!    dual and the face discriminator (the dual one's final image blurred early in
//!    training when `loss.blur_sigma` is set, reals alike in phase 3);
//! 2. [`generator_regularisation`]: eikonal, minimal surface, deformation and body-SDF
//!    prior on the samples of the same forward pass, weighted by `LossConfig`, and the
//!    appearance-diversity term on pairs of seeds at one label when its weight is set;
//! 3. [`discriminator_main`]: the logistic loss on reals and (detached) fakes;
//! 4. [`r1_regularisation`]: the lazy R1 penalty on the reals, every `r1_interval` steps.
//!
//! [`Trainer::train_step`] runs them in that order with one update per network, then
//! moves the EMA. A loss that is not finite stops the step before any update.

use super::ema;
use super::losses;
use super::trainer::{Discriminators, Trainer};
use crate::batch_shard::{batch_random, Draw};
use crate::config::LossConfig;
use crate::discriminator::{
    crop_resize, dual_input, face_crop_size, head_joints, project, Discriminator,
};
use crate::model::{GenerateOptions, GeneratorInput, GeneratorOutput};
use crate::rendering::SampleData;
use crate::stylegan::upfirdn::{gaussian_blur, resize_bilinear_aa};
use crate::timing::{stage, Stage};
use anyhow::{bail, Context, Result};
use std::time::Instant;
use tch::{Kind, Tensor};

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
    /// The body-enclosure term (unweighted; 0 when its weight is 0).
    #[serde(default)]
    pub enclosure: f64,
    /// The appearance-diversity term (unweighted; 0 when its weight is 0).
    #[serde(default)]
    pub appearance_diversity: f64,
    /// Mean D logits on real and fake images: their gap is the D's real/fake margin.
    pub real_logit: f64,
    pub fake_logit: f64,
    pub alpha: f64,
    /// The discriminator's blur this step (pixels; 0 when off or faded out).
    #[serde(default)]
    pub blur_sigma: f64,
    pub sec_per_kimg: f64,
    /// Wall-clock seconds of the generator's half of the step (forward, losses,
    /// backward, update) and of the discriminator's (with R1 when it ran).
    #[serde(default)]
    pub seconds_generator: f64,
    #[serde(default)]
    pub seconds_discriminator: f64,
}

/// A batch on the device with everything the phases condition on.
pub struct StepBatch {
    /// Real images (B, 3, R, R) at the output resolution.
    pub real: Tensor,
    /// The discriminators' conditioning of the reals: label camera ⊕ body (B, 111).
    pub real_condition: Tensor,
    /// Head joints of the reals' labels in pixels (B, 2), for the face crops.
    pub real_heads: Tensor,
    /// What the fakes are generated with and judged by.
    pub fake: FakeLabels,
    /// Neural rendering resolution of this step.
    pub neural_resolution: i64,
    /// The blur of the final images the dual discriminator judges this step
    /// (`LossConfig::blur_sigma_at`), pixels; 0 for none.
    pub blur_sigma: f64,
}

/// The fakes' labels: the reals' own, sample for sample, or, with the
/// appearance-diversity term on, each even sample's label for itself and the next
/// (pairs of seeds at one label, [`diversity_pairs`]). Each is a label of the data, so
/// the discriminators never see a camera and body that no real image pairs.
pub struct FakeLabels {
    /// The generator's conditioning cameras (B, 25): the labels', some swapped.
    pub conditioning_cameras: Tensor,
    /// The labels' cameras (B, 25), which the fakes are rendered from.
    pub render_cameras: Tensor,
    /// Body vectors (B, 86).
    pub bodies: Tensor,
    /// The discriminators' conditioning: label camera ⊕ body.
    pub condition: Tensor,
    /// Head joints in pixels (B, 2).
    pub heads: Tensor,
}

impl FakeLabels {
    fn select(&self, index: &Tensor) -> FakeLabels {
        let pick = |t: &Tensor| t.index_select(0, index);
        FakeLabels {
            conditioning_cameras: pick(&self.conditioning_cameras),
            render_cameras: pick(&self.render_cameras),
            bodies: pick(&self.bodies),
            condition: pick(&self.condition),
            heads: pick(&self.heads),
        }
    }
}

/// Which real label each fake takes when seeds come in pairs: sample 2k and 2k + 1 both
/// take label 2k (an odd last sample keeps its own).
pub fn diversity_pairs(batch: i64, device: tch::Device) -> Tensor {
    let i = Tensor::arange(batch, (Kind::Int64, device));
    &i - i.remainder(2)
}

/// Which of a batch's labels the fakes take ([`FakeLabels`]): None, each its own; with
/// the appearance-diversity term, [`diversity_pairs`]. Shared with the posing thread,
/// which poses the fakes' bodies ahead.
pub(crate) fn fake_label_index(
    loss: &LossConfig,
    batch: i64,
    device: tch::Device,
) -> Option<Tensor> {
    (loss.appearance_diversity > 0.0).then(|| diversity_pairs(batch, device))
}

/// The face discriminator's logits for head crops of `image`.
fn face_logits(face: &Discriminator, image: &Tensor, heads: &Tensor, c: &Tensor) -> Tensor {
    let crop = face_crop_size(image.size()[3]);
    face.forward(
        &crop_resize(image, heads, crop, face.config().resolution),
        c,
    )
}
/// Phase 1: −log D(G(z)) summed over the discriminators, for the generator's update.
pub fn generator_main(d: &Discriminators, batch: &StepBatch, out: &GeneratorOutput) -> Tensor {
    let fake = &batch.fake;
    let logits = d.image.forward_dual(
        &gaussian_blur(&out.image, batch.blur_sigma),
        &out.raw_rgb,
        &fake.condition,
    );
    let mut adversarial = losses::generator_adversarial(&logits);
    if let Some(face) = &d.face {
        adversarial += losses::generator_adversarial(&face_logits(
            face,
            &out.image,
            &fake.heads,
            &fake.condition,
        ));
    }
    adversarial
}

/// The generator's regularisers at the samples of its forward pass, unweighted.
pub struct GeneratorRegularisers {
    pub eikonal: Tensor,
    pub minimal_surface: Tensor,
    pub deformation: Tensor,
    pub prior: Tensor,
    pub enclosure: Tensor,
}

impl GeneratorRegularisers {
    /// λ_Eik L_eik + λ_Minsurf L_minsurf + λ_Deform L_deform + λ_Prior L_prior, and our
    /// λ_Enclosure L_enclosure.
    pub fn weighted(&self, l: &LossConfig) -> Tensor {
        &self.eikonal * l.eikonal
            + &self.minimal_surface * l.minimal_surface
            + &self.deformation * l.deformation
            + &self.prior * l.prior
            + &self.enclosure * l.enclosure
    }
}

/// Phase 2: the geometry regularisers of the paper on `samples`.
pub fn generator_regularisation(l: &LossConfig, samples: &SampleData) -> GeneratorRegularisers {
    GeneratorRegularisers {
        eikonal: losses::eikonal(&samples.sdf, &samples.leaves),
        minimal_surface: losses::minimal_surface(&samples.sdf, l.minimal_surface_sharpness),
        deformation: losses::deformation(&samples.deformation),
        prior: if l.body_sdf_prior {
            losses::sdf_prior(&samples.sdf, &samples.prior_target, l.prior_kappa)
        } else {
            Tensor::zeros([], (Kind::Float, samples.sdf.device()))
        },
        enclosure: if l.enclosure > 0.0 {
            losses::body_enclosure(&samples.sdf, &samples.prior_target, l.prior_kappa)
        } else {
            Tensor::zeros([], (Kind::Float, samples.sdf.device()))
        },
    }
}

/// What the discriminator's main phase leaves for R1 and the log.
pub struct DiscriminatorMain {
    /// softplus(D(fake)) + softplus(−D(real)), summed over the discriminators.
    pub loss: Tensor,
    pub real_logits: Tensor,
    pub fake_logits: Tensor,
    /// The sum of every discriminator's real logits, and the inputs they were computed
    /// from (requiring gradients when R1 runs this step).
    pub real_logit_sum: Tensor,
    pub real_inputs: Vec<Tensor>,
}

/// Phase 3: the discriminators on reals and detached fakes. With `with_r1` the real
/// inputs require gradients, for [`r1_regularisation`].
pub fn discriminator_main(
    d: &Discriminators,
    batch: &StepBatch,
    out: &GeneratorOutput,
    with_r1: bool,
) -> DiscriminatorMain {
    let fake_image = out.image.detach();
    let fake_raw = out.raw_rgb.detach();
    let real_image = batch.real.detach().set_requires_grad(with_r1);
    let real_raw = resize_bilinear_aa(&real_image, batch.neural_resolution);
    // R1 differentiates with respect to the unblurred real, through the blur.
    let blur = |image: &Tensor| gaussian_blur(image, batch.blur_sigma);
    let fake_logits = d
        .image
        .forward_dual(&blur(&fake_image), &fake_raw, &batch.fake.condition);
    let real_logits = d.image.forward(
        &dual_input(&blur(&real_image), &real_raw),
        &batch.real_condition,
    );
    let mut loss = losses::discriminator_adversarial(&real_logits, &fake_logits);
    let mut real_logit_sum = real_logits.sum(Kind::Float);
    let mut real_inputs = vec![real_image.shallow_clone()];
    if let Some(face) = &d.face {
        let fake_face = face_logits(face, &fake_image, &batch.fake.heads, &batch.fake.condition);
        // The real crop is the face discriminator's own input, so R1 differentiates with
        // respect to it (grid sampling has no second derivative to go through).
        let crop = face_crop_size(batch.real.size()[3]);
        let real_crop = crop_resize(
            &batch.real.detach(),
            &batch.real_heads,
            crop,
            face.config().resolution,
        )
        .detach()
        .set_requires_grad(with_r1);
        let real_face = face.forward(&real_crop, &batch.real_condition);
        loss += losses::discriminator_adversarial(&real_face, &fake_face);
        real_logit_sum += real_face.sum(Kind::Float);
        real_inputs.push(real_crop);
    }
    DiscriminatorMain {
        loss,
        real_logits,
        fake_logits,
        real_logit_sum,
        real_inputs,
    }
}

/// Phase 4: the R1 penalty ‖∇ₓD(x)‖² on the reals, mean over the batch (unweighted).
pub fn r1_regularisation(main: &DiscriminatorMain, batch_size: i64) -> Tensor {
    let inputs: Vec<&Tensor> = main.real_inputs.iter().collect();
    losses::r1_penalty(&main.real_logit_sum.view([1]), &inputs) / batch_size as f64
}

/// Stops with the offending loss named when a loss is NaN or infinite (before any
/// update, so the last checkpoint stays good). Data-parallel ranks pass the values
/// averaged over the ranks, so that all of them stop at the same step.
fn guard_finite(names: &[&str], values: &[f64]) -> Result<()> {
    for (name, &v) in names.iter().zip(values) {
        if !v.is_finite() {
            bail!(
                "loss `{name}` became {v}; stopping (the last checkpoint is the last good state)"
            );
        }
    }
    Ok(())
}

impl Trainer {
    /// The scalar values of `tensors`, averaged over the ranks in data-parallel
    /// training.
    fn averaged(&self, tensors: &[&Tensor]) -> Result<Vec<f64>> {
        let values: Vec<f64> = tensors.iter().map(|t| t.double_value(&[])).collect();
        match &self.data_parallel {
            Some(d) => d.average(&values),
            None => Ok(values),
        }
    }

    /// The batch on the device, its conditioning swap and head positions;
    /// `prepared_heads`, when given, are the labels' head joints prepared ahead
    /// ([`super::prefetch::PreparedBodies`]).
    fn step_batch(
        &self,
        images: &Tensor,
        cameras: &Tensor,
        bodies: &Tensor,
        prepared_heads: Option<&Tensor>,
    ) -> StepBatch {
        let cfg = &self.config;
        let batch = images.size()[0];
        let resolution = cfg.generator.image_resolution as i64;
        let real = resize_bilinear_aa(&images.to_device(self.device), resolution);
        let cameras = cameras.to_device(self.device).to_kind(Kind::Float);
        let bodies = bodies.to_device(self.device).to_kind(Kind::Float);
        // Generator pose conditioning (EG3D's swap): some samples' mapping network sees
        // another sample's camera. The fake is still rendered from, and judged with, its
        // own label, so the discriminator never sees a camera and body that no real
        // image pairs; a conditioning that is not the judged label makes encoding
        // appearance in the camera (a per-image memory) pointless.
        let swap = batch_random(batch, &[], Draw::Uniform, (Kind::Float, self.device))
            .lt(cfg.train.swap_probability);
        let shuffled = cameras.roll([1], [0]);
        let conditioning_cameras = shuffled.where_self(&swap.unsqueeze(1), &cameras);
        let joints = match prepared_heads {
            Some(joints) => joints.shallow_clone(),
            None => head_joints(&self.context.model, &bodies),
        };
        let heads = project(&cameras, &joints, resolution);
        let condition = Tensor::cat(&[&cameras, &bodies], 1);
        let own = FakeLabels {
            conditioning_cameras,
            render_cameras: cameras,
            bodies,
            condition: condition.shallow_clone(),
            heads: heads.shallow_clone(),
        };
        let fake = match fake_label_index(&cfg.loss, batch, self.device) {
            Some(index) => own.select(&index),
            None => own,
        };
        StepBatch {
            real,
            real_condition: condition,
            real_heads: heads,
            fake,
            neural_resolution: self.neural_resolution(),
            blur_sigma: cfg.loss.blur_sigma_at(self.images_seen as f64 / 1000.0),
        }
    }

    /// One generator update and one discriminator update on a batch, then the EMA.
    ///
    /// In data-parallel training the batch is this rank's shard of the global batch:
    /// the step's random draws are the global batch's ([`crate::batch_shard`]),
    /// gradients and running means are averaged over the ranks, the regularisers that
    /// are means over ray samples are weighted by this rank's share of all ranks'
    /// samples (so the average is the mean over every sample, as one process would take
    /// it), and the logged losses are the ranks' averages.
    pub fn train_step(
        &mut self,
        images: &Tensor,
        cameras: &Tensor,
        bodies: &Tensor,
    ) -> Result<StepMetrics> {
        let local = images.size()[0];
        let shard = self
            .data_parallel
            .as_ref()
            .map(|d| d.shard(local as usize * d.world_size()));
        // Every draw of the step comes from its own stream, seeded by run and step.
        let stream = self.seed.wrapping_mul(1_000_003) ^ self.step;
        crate::batch_shard::with_shard(shard, || {
            crate::random_stream::with_stream(stream, || self.sharded_step(images, cameras, bodies))
        })
    }

    fn sharded_step(
        &mut self,
        images: &Tensor,
        cameras: &Tensor,
        bodies: &Tensor,
    ) -> Result<StepMetrics> {
        let started = Instant::now();
        if let Some(d) = &self.data_parallel {
            d.group.mark_progress(self.step);
        }
        let world = self.data_parallel.as_ref().map_or(1, |d| d.world_size());
        let l = self.config.loss.clone();
        let prepared = match self.prefetch.as_mut() {
            Some(prefetch) => stage(Stage::Posing, || prefetch.take(bodies))?,
            None => None,
        };
        let batch = self.step_batch(images, cameras, bodies, prepared.as_ref().map(|p| &p.heads));
        let batch_size = batch.real.size()[0];
        let global_batch = batch_size * world as i64;
        let input = GeneratorInput {
            z: batch_random(
                batch_size,
                &[self.config.generator.z_dim as i64],
                Draw::Normal,
                (Kind::Float, self.device),
            ),
            conditioning_camera: batch.fake.conditioning_cameras.shallow_clone(),
            render_camera: batch.fake.render_cameras.shallow_clone(),
            body: batch.fake.bodies.shallow_clone(),
        };
        let options = GenerateOptions::training(&self.config, batch.neural_resolution);
        let out = self.generator.forward_posed(
            &self.context,
            &input,
            &options,
            prepared.map(|p| p.posed),
        )?;

        // Generator phases. The discriminators' weights need no gradient here
        // (StyleGAN2-ADA switches them off too): that spares a third of their backward.
        self.discriminators.vs.freeze();
        let adversarial = generator_main(&self.discriminators, &batch, &out);
        let samples = out.samples.as_ref().context("training keeps sample data")?;
        let mut reg = generator_regularisation(&l, samples);
        if let Some(d) = &self.data_parallel {
            let own = samples.sdf.numel() as i64;
            let all = d.sum_counts(&[own])?[0];
            let share = if all > 0 {
                own as f64 * world as f64 / all as f64
            } else {
                0.0
            };
            reg = GeneratorRegularisers {
                eikonal: reg.eikonal * share,
                minimal_surface: reg.minimal_surface * share,
                deformation: reg.deformation * share,
                prior: reg.prior * share,
                enclosure: reg.enclosure * share,
            };
        }
        let diversity = if l.appearance_diversity > 0.0 {
            losses::appearance_diversity(
                &out.raw_rgb,
                &out.mask,
                &input.z,
                l.appearance_diversity_cap,
            )
        } else {
            Tensor::zeros([], (Kind::Float, self.device))
        };
        let generator_loss = &adversarial + reg.weighted(&l) + &diversity * l.appearance_diversity;
        let names = [
            "appearance_diversity",
            "adversarial_g",
            "eikonal",
            "minimal_surface",
            "deformation",
            "prior",
            "enclosure",
            "generator",
        ];
        let values = self.averaged(&[
            &diversity,
            &adversarial,
            &reg.eikonal,
            &reg.minimal_surface,
            &reg.deformation,
            &reg.prior,
            &reg.enclosure,
            &generator_loss,
        ]);
        let finite = values
            .as_ref()
            .map_err(|e| anyhow::anyhow!("{e:#}"))
            .and_then(|v| guard_finite(&names, v));
        if finite.is_ok() {
            super::adam::zero_grad(&self.generator_vs);
            generator_loss.backward();
        }
        self.discriminators.vs.unfreeze();
        finite?;
        let g_values = values?;
        if let Some(d) = &self.data_parallel {
            d.average_gradients(&self.generator_vs)?;
            d.average_buffers(&self.generator_vs)?;
        }
        self.adam_g.update(&self.generator_vs);
        self.generator.field.hold_alpha_floor();
        let seconds_generator = started.elapsed().as_secs_f64();

        // Discriminator phases.
        let started = Instant::now();
        let with_r1 = l.r1_interval > 0 && self.step.is_multiple_of(l.r1_interval as u64);
        let main = discriminator_main(&self.discriminators, &batch, &out, with_r1);
        let r1 = if with_r1 {
            r1_regularisation(&main, batch_size)
        } else {
            Tensor::zeros([], (Kind::Float, self.device))
        };
        // Lazy regularisation: the penalty of every r1_interval-th step stands for all.
        let r1_weight = l.r1_gamma / 2.0 * l.r1_interval.max(1) as f64;
        let total_d = &main.loss + &r1 * r1_weight;
        let d_values = self.averaged(&[
            &main.loss,
            &r1,
            &main.real_logits.mean(Kind::Float),
            &main.fake_logits.mean(Kind::Float),
        ])?;
        guard_finite(&["discriminator", "r1"], &d_values)?;
        super::adam::zero_grad(&self.discriminators.vs);
        total_d.backward();
        if let Some(d) = &self.data_parallel {
            d.average_gradients(&self.discriminators.vs)?;
        }
        self.adam_d.update(&self.discriminators.vs);
        let seconds_discriminator = started.elapsed().as_secs_f64();

        let t = &self.config.train;
        let half_life = ema::half_life_kimg(t.ema_kimg, t.ema_rampup, self.images_seen);
        let beta = ema::decay(global_batch as usize, half_life);
        ema::update(&self.ema_vs, &self.generator_vs, beta);
        self.step += 1;
        self.images_seen += global_batch as u64;
        Ok(StepMetrics {
            step: self.step,
            kimg: self.images_seen as f64 / 1000.0,
            generator: g_values[7],
            discriminator: d_values[0],
            adversarial_g: g_values[1],
            r1: d_values[1],
            eikonal: g_values[2],
            minimal_surface: g_values[3],
            deformation: g_values[4],
            prior: g_values[5],
            enclosure: g_values[6],
            appearance_diversity: g_values[0],
            real_logit: d_values[2],
            fake_logit: d_values[3],
            alpha: self.generator.field.alpha().double_value(&[0]),
            blur_sigma: batch.blur_sigma,
            sec_per_kimg: 0.0,
            seconds_generator,
            seconds_discriminator,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::Config;
    use tch::Device;

    fn labels(batch: i64) -> (Tensor, Tensor, Tensor) {
        let opts = (Kind::Float, Device::Cpu);
        let images = Tensor::rand([batch, 3, 64, 64], opts) * 2.0 - 1.0;
        // Distinct cameras: only the rows' identities matter here.
        let cameras = Tensor::arange(batch * 25, opts).view([batch, 25]);
        let bodies = Tensor::zeros([batch, 86], opts);
        (images, cameras, bodies)
    }

    #[test]
    fn the_swap_changes_only_the_generators_conditioning() {
        let mut config = Config::tiny();
        config.train.swap_probability = 1.0;
        config.loss.appearance_diversity = 0.0;
        let trainer = Trainer::new(&config, 0, Device::Cpu).unwrap();
        let (images, cameras, bodies) = labels(5);
        let batch = trainer.step_batch(&images, &cameras, &bodies, None);
        let fake = &batch.fake;
        // Every sample's mapping sees its neighbour's camera, never its own ...
        assert!(fake.conditioning_cameras.equal(&cameras.roll([1], [0])));
        // ... while it is rendered from, and judged with, its own label, as the real is.
        assert!(fake.render_cameras.equal(&cameras));
        assert!(fake.condition.narrow(1, 0, 25).equal(&cameras));
        assert!(fake.condition.narrow(1, 25, 86).equal(&bodies));
        assert!(batch.real_condition.equal(&fake.condition));

        let mut trainer = trainer;
        trainer.config.train.swap_probability = 0.0;
        let batch = trainer.step_batch(&images, &cameras, &bodies, None);
        assert!(batch.fake.conditioning_cameras.equal(&cameras));
    }

    #[test]
    fn the_discriminators_blur_fades_linearly_to_none() {
        let mut config = Config::tiny();
        config.loss.blur_sigma = 2.0;
        config.loss.blur_fade_kimg = 4.0;
        config.validate().unwrap();
        let mut trainer = Trainer::new(&config, 0, Device::Cpu).unwrap();
        let (images, cameras, bodies) = labels(2);
        for (seen, sigma) in [
            (0u64, 2.0),
            (1000, 1.5),
            (3000, 0.5),
            (4000, 0.0),
            (9000, 0.0),
        ] {
            trainer.images_seen = seen;
            let batch = trainer.step_batch(&images, &cameras, &bodies, None);
            assert!(
                (batch.blur_sigma - sigma).abs() < 1e-12,
                "{seen}: {}",
                batch.blur_sigma
            );
        }
        // A blur with nothing to fade it would never end: refused, naming both fields.
        config.loss.blur_fade_kimg = 0.0;
        let error = config.validate().unwrap_err();
        assert!(error.contains("loss.blur_sigma") && error.contains("loss.blur_fade_kimg"));
        config.loss.blur_sigma = 0.0;
        config.validate().unwrap();
    }

    #[test]
    fn with_appearance_diversity_the_fakes_come_in_pairs_at_one_real_label() {
        let mut config = Config::tiny();
        config.train.swap_probability = 1.0;
        config.loss.appearance_diversity = 1.0;
        let trainer = Trainer::new(&config, 0, Device::Cpu).unwrap();
        let (images, cameras, bodies) = labels(5);
        let bodies = bodies + Tensor::arange(5, (Kind::Float, Device::Cpu)).unsqueeze(1);
        let batch = trainer.step_batch(&images, &cameras, &bodies, None);
        let fake = &batch.fake;
        // Labels 0, 0, 2, 2, 4: pairs (0, 1) and (2, 3) share everything the generator
        // and the discriminators see; the odd last sample keeps its own.
        let index = Tensor::from_slice(&[0i64, 0, 2, 2, 4]);
        let swapped = cameras.roll([1], [0]);
        assert!(fake.render_cameras.equal(&cameras.index_select(0, &index)));
        assert!(fake.bodies.equal(&bodies.index_select(0, &index)));
        assert!(fake
            .conditioning_cameras
            .equal(&swapped.index_select(0, &index)));
        assert!(fake
            .condition
            .equal(&Tensor::cat(&[&cameras, &bodies], 1).index_select(0, &index)));
        assert!(fake.heads.equal(&batch.real_heads.index_select(0, &index)));
        // The reals keep their own labels.
        assert!(batch
            .real_condition
            .equal(&Tensor::cat(&[&cameras, &bodies], 1)));
        assert!(batch.real.size() == [5, 3, 64, 64]);
    }
}
