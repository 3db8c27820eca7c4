//! The state of a training run: the generator, its EMA, the discriminators, the
//! optimisers and the counters, saved into one checkpoint and resumed exactly.

use super::adam::Adam;
use super::checkpoint::{self, named_variables, GENERATOR_PREFIX, TRAINING_GENERATOR_PREFIX};
use super::distributed::data_parallel::named_moments;
use super::distributed::DataParallel;
use super::phases::fake_label_index;
use super::prefetch::{BodyPrefetch, PrefetchStats, PrepareSpec};
use crate::config::Config;
use crate::discriminator::{Discriminator, DiscriminatorConfig};
use crate::model::device_geometry::GridSpec;
use crate::model::{BodyContext, GenerateOptions, Generator, GeometryBackend};
use anyhow::{bail, Context, Result};
use avatargen_body::BodyModel;
use std::collections::BTreeMap;
use std::path::Path;
use tch::{nn, Device, Tensor};

/// Prefixes of the other tensors of a training checkpoint.
const DISCRIMINATOR_PREFIX: &str = "discriminator";
const ADAM_G_PREFIX: &str = "adam_g";
const ADAM_D_PREFIX: &str = "adam_d";

/// The image (dual) discriminator and, when the config asks for it, the face one; both
/// in one variable store, so one optimiser and one checkpoint prefix cover them.
pub struct Discriminators {
    pub vs: nn::VarStore,
    pub image: Discriminator,
    pub face: Option<Discriminator>,
}

impl Discriminators {
    pub fn new(config: &Config, device: Device) -> Self {
        let vs = nn::VarStore::new(device);
        let image_config = DiscriminatorConfig::from(config);
        let image = Discriminator::new(vs.root() / "image", &image_config);
        let face = config
            .train
            .face_discriminator
            .then(|| Discriminator::new(vs.root() / "face", &image_config.face()));
        Discriminators { vs, image, face }
    }
}

pub struct Trainer {
    pub config: Config,
    pub device: Device,
    pub generator_vs: nn::VarStore,
    pub generator: Generator,
    /// The generator's moving average: what snapshots, evaluation and `generate` use.
    pub ema_vs: nn::VarStore,
    pub ema: Generator,
    pub discriminators: Discriminators,
    pub context: BodyContext,
    pub adam_g: Adam,
    pub adam_d: Adam,
    pub step: u64,
    pub images_seen: u64,
    pub seed: u64,
    /// [`crate::data::Dataset::labels_digest`] of the data the run trains on, saved in
    /// its checkpoints so that a resume on other data is refused (absent in checkpoints
    /// written before it was).
    pub data_labels: Option<String>,
    /// The process group of data-parallel training ([`Trainer::join`]); None alone.
    pub data_parallel: Option<DataParallel>,
    /// The thread posing later steps' bodies ([`Trainer::prefetch_bodies`]), started by
    /// the first batch handed to it.
    pub(super) prefetch: Option<BodyPrefetch>,
}

impl Trainer {
    pub fn new(config: &Config, seed: u64, device: Device) -> Result<Self> {
        config.validate().map_err(anyhow::Error::msg)?;
        if device == Device::Cpu {
            crate::memory::check_fits_machine(config, crate::memory::machine_memory())
                .map_err(anyhow::Error::msg)?;
        }
        let generator_vs = nn::VarStore::new(device);
        let mut ema_vs = nn::VarStore::new(device);
        let (generator, ema, discriminators) =
            crate::random_stream::with_global_seed(seed, || -> Result<_> {
                let generator = Generator::new(generator_vs.root(), config)?;
                let ema = Generator::new(ema_vs.root(), config)?;
                Ok((generator, ema, Discriminators::new(config, device)))
            })?;
        ema_vs.copy(&generator_vs)?;
        let model = BodyModel::load_named(&config.body_model)?;
        let context = BodyContext::new(model)?.to_device(device);
        let t = &config.train;
        Ok(Trainer {
            config: config.clone(),
            device,
            generator_vs,
            generator,
            ema_vs,
            ema,
            discriminators,
            context,
            adam_g: Adam::new(t.lr_generator, t.adam_betas),
            adam_d: Adam::new(t.lr_discriminator, t.adam_betas),
            step: 0,
            images_seen: 0,
            seed,
            data_labels: None,
            data_parallel: None,
            prefetch: None,
        })
    }

    /// Hands the body labels (B, 86) of a batch that a later step trains on to the
    /// posing thread, which prepares them while the steps before it run: the step that
    /// gets these very labels takes them ready instead of posing them itself, and
    /// computes bit for bit the same ([`super::prefetch`]). Batches are taken in the
    /// order they were handed over; a step whose labels are not the next handed over
    /// poses its own.
    pub fn prefetch_bodies(&mut self, bodies: &Tensor) -> Result<()> {
        let spec = self.prepare_spec(bodies.size()[0]);
        let prefetch = match &mut self.prefetch {
            Some(p) => p,
            None => self
                .prefetch
                .insert(BodyPrefetch::new(self.context.poser())?),
        };
        prefetch.submit(bodies, spec)
    }

    /// What the posing thread has done so far; None before the first batch was handed
    /// to it.
    pub fn prefetch_stats(&self) -> Option<PrefetchStats> {
        self.prefetch.as_ref().map(BodyPrefetch::stats)
    }

    /// What a step of `batch` labels renders with, as it renders (the same config and
    /// resolution), so that the posing thread builds what the render would.
    fn prepare_spec(&self, batch: i64) -> PrepareSpec {
        let options = GenerateOptions::training(&self.config, self.neural_resolution());
        let backend = GeometryBackend::resolve(options.render.switches.geometry, self.device);
        let field = self.generator.field.config();
        PrepareSpec {
            device: self.device,
            fake_index: fake_label_index(&self.config.loss, batch, self.device),
            device_geometry: (backend == GeometryBackend::Device).then(|| {
                (
                    field.ray_box_margin,
                    GridSpec::for_cull_margin(field.cull_margin),
                )
            }),
        }
    }

    /// Makes this trainer one rank of data-parallel training: the networks, the EMA,
    /// the optimiser moments and the counters become rank 0's (on a fresh start the
    /// seeds already agree; on a resume every rank read a checkpoint, and rank 0's is
    /// the one that counts), checked for the same shapes and counters everywhere.
    pub fn join(&mut self, data_parallel: DataParallel) -> Result<()> {
        let d = &data_parallel;
        let counters = [
            self.step as f64,
            self.images_seen as f64,
            self.adam_g.step as f64,
            self.adam_d.step as f64,
            self.seed as f64,
        ];
        let mut root = Tensor::from_slice(&counters);
        d.group.broadcast(&mut root, 0)?;
        let root = Vec::<f64>::try_from(&root)?;
        anyhow::ensure!(
            root == counters,
            "rank {}: its run (step {}, {} images, seed {}) is not rank 0's (step {}, {} images, seed {}): every rank must start or resume the same run",
            d.rank(),
            counters[0],
            counters[1],
            counters[4],
            root[0],
            root[1],
            root[4]
        );
        d.broadcast_variables("generator", &self.generator_vs)?;
        d.broadcast_variables("generator average", &self.ema_vs)?;
        d.broadcast_variables("discriminators", &self.discriminators.vs)?;
        d.broadcast_named(
            "generator optimiser state",
            &named_moments(&self.adam_g.first, &self.adam_g.second),
        )?;
        d.broadcast_named(
            "discriminator optimiser state",
            &named_moments(&self.adam_d.first, &self.adam_d.second),
        )?;
        self.data_parallel = Some(data_parallel);
        Ok(())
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

    /// Everything needed to continue exactly: both generators, the discriminators, the
    /// optimiser moments, the counters and the config. `data` is recorded for people.
    pub fn save(&self, path: &Path, data: &Path) -> Result<()> {
        self.save_with(path, data, &[])
    }

    /// As [`Trainer::save`], with `extra` entries in the checkpoint's metadata.
    pub fn save_with(&self, path: &Path, data: &Path, extra: &[(&str, String)]) -> Result<()> {
        let mut tensors = named_variables(&self.ema_vs, GENERATOR_PREFIX);
        tensors.extend(named_variables(
            &self.generator_vs,
            TRAINING_GENERATOR_PREFIX,
        ));
        tensors.extend(named_variables(
            &self.discriminators.vs,
            DISCRIMINATOR_PREFIX,
        ));
        tensors.extend(self.adam_g.state(ADAM_G_PREFIX));
        tensors.extend(self.adam_d.state(ADAM_D_PREFIX));
        let metadata = checkpoint::metadata(
            &self.config,
            &[
                ("step", self.step.to_string()),
                ("images_seen", self.images_seen.to_string()),
                (
                    "adam_steps",
                    format!("{} {}", self.adam_g.step, self.adam_d.step),
                ),
                ("seed", self.seed.to_string()),
                ("data", data.display().to_string()),
            ]
            .into_iter()
            .chain(self.data_labels.iter().map(|d| ("data_labels", d.clone())))
            .chain(extra.iter().cloned())
            .collect::<Vec<_>>(),
        )?;
        checkpoint::save(path, &tensors, &metadata)
    }

    /// A trainer continuing the run saved at `path`. Every counter must be there and
    /// readable: a run resumed with a guessed step would not continue the saved one.
    pub fn resume(path: &Path, device: Device) -> Result<Self> {
        let file = checkpoint::read(path)?;
        let config = checkpoint::config_of(&file, path)?;
        let counters = TrainingCounters::parse(&file.metadata, path)?;
        let seed = counters.seed;
        let mut trainer = Trainer::new(&config, seed, device)?;
        checkpoint::load_into(&file, GENERATOR_PREFIX, &mut trainer.ema_vs, path)?;
        checkpoint::load_into(
            &file,
            TRAINING_GENERATOR_PREFIX,
            &mut trainer.generator_vs,
            path,
        )?;
        checkpoint::load_into(
            &file,
            DISCRIMINATOR_PREFIX,
            &mut trainer.discriminators.vs,
            path,
        )?;
        trainer.adam_g.restore(ADAM_G_PREFIX, &file.tensors, device);
        trainer.adam_d.restore(ADAM_D_PREFIX, &file.tensors, device);
        trainer.step = counters.step;
        trainer.images_seen = counters.images_seen;
        (trainer.adam_g.step, trainer.adam_d.step) = counters.adam_steps;
        trainer.data_labels = file.metadata.get("data_labels").cloned();
        Ok(trainer)
    }
}

/// The largest count a training checkpoint may hold (steps, images seen, optimiser
/// steps): 10^12 steps would take centuries, so a larger one is corruption, and it keeps
/// every later sum and product of counts far from overflowing.
pub const MAX_TRAINING_COUNT: u64 = 1_000_000_000_000;

/// A training checkpoint's counters, read from its metadata and checked.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TrainingCounters {
    pub step: u64,
    pub images_seen: u64,
    pub adam_steps: (i64, i64),
    pub seed: u64,
}

impl TrainingCounters {
    /// Every counter must be there and be a whole number in 0..=[`MAX_TRAINING_COUNT`]
    /// (the seed any u64); the error names the file and the field.
    pub fn parse(metadata: &BTreeMap<String, String>, path: &Path) -> Result<Self> {
        let field = |key: &str| -> Result<&str> {
            metadata.get(key).map(String::as_str).with_context(|| {
                format!(
                    "{}: checkpoint has no training `{key}` (is it a training checkpoint?)",
                    path.display()
                )
            })
        };
        let count = |key: &str| -> Result<u64> {
            let text = field(key)?;
            match text.trim().parse::<u64>() {
                Ok(n) if n <= MAX_TRAINING_COUNT => Ok(n),
                _ => bail!(
                    "{}: training `{key}` = {text:?} is not a count in 0..={MAX_TRAINING_COUNT}",
                    path.display()
                ),
            }
        };
        let adam_text = field("adam_steps")?;
        let adam_steps = parse_adam_steps(adam_text).with_context(|| {
            format!(
                "{}: training `adam_steps` = {adam_text:?} is not two optimiser step counts in 0..={MAX_TRAINING_COUNT}",
                path.display()
            )
        })?;
        let seed_text = field("seed")?;
        let seed = seed_text.trim().parse::<u64>().with_context(|| {
            format!(
                "{}: training `seed` = {seed_text:?} is not a whole number in 0..={}",
                path.display(),
                u64::MAX
            )
        })?;
        Ok(TrainingCounters {
            step: count("step")?,
            images_seen: count("images_seen")?,
            adam_steps,
            seed,
        })
    }
}

/// "G D": the generator's and the discriminator's optimiser step counts.
fn parse_adam_steps(text: &str) -> Option<(i64, i64)> {
    let max = MAX_TRAINING_COUNT as i64;
    let mut parts = text.split_whitespace().map(|s| s.parse::<i64>().ok());
    match (parts.next(), parts.next(), parts.next()) {
        (Some(Some(g)), Some(Some(d)), None)
            if (0..=max).contains(&g) && (0..=max).contains(&d) =>
        {
            Some((g, d))
        }
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::{parse_adam_steps, TrainingCounters};
    use std::collections::BTreeMap;
    use std::path::Path;

    #[test]
    fn adam_steps_must_be_two_counts() {
        assert_eq!(parse_adam_steps("12 11"), Some((12, 11)));
        for bad in [
            "",
            "12",
            "12 x",
            "12 11 3",
            "-1 2",
            "1.5 2",
            "1 9223372036854775807",
        ] {
            assert_eq!(parse_adam_steps(bad), None, "{bad:?}");
        }
    }

    fn metadata(step: &str) -> BTreeMap<String, String> {
        [
            ("step", step),
            ("images_seen", "48"),
            ("adam_steps", "6 6"),
            ("seed", "7"),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v.to_string()))
        .collect()
    }

    #[test]
    fn step_counts_that_are_negative_non_numeric_or_absurd_name_the_file_and_field() {
        let path = Path::new("run/checkpoint.safetensors");
        let good = TrainingCounters::parse(&metadata("6"), path).unwrap();
        assert_eq!(
            (good.step, good.images_seen, good.adam_steps, good.seed),
            (6, 48, (6, 6), 7)
        );
        for bad in [
            "-1",
            "six",
            "1e3",
            "18446744073709551615",
            "1000000000001",
            "",
        ] {
            let e = TrainingCounters::parse(&metadata(bad), path)
                .unwrap_err()
                .to_string();
            assert!(
                e.contains("run/checkpoint.safetensors: training `step`")
                    && e.contains("0..=1000000000000"),
                "{bad:?}: {e}"
            );
        }
        let mut m = metadata("6");
        m.insert("adam_steps".into(), "6 99999999999999".into());
        let e = TrainingCounters::parse(&m, path).unwrap_err().to_string();
        assert!(e.contains("`adam_steps`"), "{e}");
        m.insert("adam_steps".into(), "6 6".into());
        m.remove("seed");
        let e = TrainingCounters::parse(&m, path).unwrap_err().to_string();
        assert!(e.contains("no training `seed`"), "{e}");
    }
}
