//! A generator ready to use: its weights, config and body context, from a random
//! initialisation or from a checkpoint. What `generate`, `mesh` and the demo work with.

use super::body_context::BodyContext;
use super::generator::{GenerateOptions, Generator, GeneratorOutput};
use super::input::GeneratorInput;
use crate::config::Config;
use crate::training::checkpoint::{
    self, named_variables, GENERATOR_PREFIX, TRAINING_GENERATOR_PREFIX,
};
use anyhow::Result;
use avatargen_body::{BodyModel, BodyPose};
use avatargen_geometry::camera::Camera;
use std::path::Path;
use tch::{nn, Device};

/// Which generator of a training checkpoint to load.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Weights {
    /// The exponential moving average (what snapshots and `generate` show).
    #[default]
    Average,
    /// The generator the optimiser updates.
    Training,
}

pub struct LoadedGenerator {
    pub vs: nn::VarStore,
    pub generator: Generator,
    pub context: BodyContext,
}

impl LoadedGenerator {
    /// Fresh weights from `seed`, on `device`.
    pub fn random_init(config: &Config, seed: u64, device: Device) -> Result<Self> {
        let vs = nn::VarStore::new(device);
        let generator =
            crate::random_stream::with_global_seed(seed, || Generator::new(vs.root(), config))?;
        let model = BodyModel::load_named(&config.body_model)?;
        let context = BodyContext::new(model)?.to_device(device);
        Ok(LoadedGenerator {
            vs,
            generator,
            context,
        })
    }

    /// The generator of a checkpoint (its config comes from the file): in a training
    /// checkpoint, the moving average.
    pub fn load(path: &Path, device: Device) -> Result<Self> {
        Self::load_weights(path, Weights::Average, device)
    }

    /// The generator of a checkpoint, choosing in a training checkpoint between the
    /// moving average and the weights being trained.
    pub fn load_weights(path: &Path, weights: Weights, device: Device) -> Result<Self> {
        let file = checkpoint::read(path)?;
        let config = checkpoint::config_of(&file, path)?;
        let mut model = Self::random_init(&config, 0, device)?;
        let prefix = match weights {
            Weights::Average => GENERATOR_PREFIX,
            Weights::Training => TRAINING_GENERATOR_PREFIX,
        };
        checkpoint::load_into(&file, prefix, &mut model.vs, path)?;
        Ok(model)
    }

    pub fn save(&self, path: &Path) -> Result<()> {
        checkpoint::save(
            path,
            &named_variables(&self.vs, GENERATOR_PREFIX),
            &checkpoint::metadata(self.config(), &[])?,
        )
    }

    /// Renders (and meshes) of this model compute the body geometry with `backend`
    /// (`None`: the default for the model's device).
    pub fn set_geometry_backend(&mut self, backend: Option<super::GeometryBackend>) {
        self.generator.config.generator.geometry_backend = backend;
    }

    pub fn config(&self) -> &Config {
        &self.generator.config
    }

    pub fn device(&self) -> Device {
        self.vs.device()
    }

    /// Runs `f` with the generator's weights out of autograd, so that what `f` optimises
    /// (a latent, in inversion and editing) is all that receives gradients; they are
    /// trainable again afterwards, whatever `f` returned.
    pub fn with_frozen_weights<T>(&self, f: impl FnOnce() -> T) -> T {
        let frozen: Vec<tch::Tensor> = self
            .vs
            .trainable_variables()
            .into_iter()
            .filter(|t| t.requires_grad())
            .collect();
        for t in &frozen {
            let _ = t.set_requires_grad(false);
        }
        let out = f();
        for t in &frozen {
            let _ = t.set_requires_grad(true);
        }
        out
    }

    /// Renders latent `seed` with body `pose` from `render` cameras, conditioned on the
    /// `conditioning` camera, one image per render camera.
    pub fn render_seed(
        &self,
        seed: u64,
        pose: &BodyPose,
        conditioning: &Camera,
        render: &[Camera],
        options: &GenerateOptions,
    ) -> Result<GeneratorOutput> {
        let render: Vec<_> = render.iter().map(Camera::to_label).collect();
        let input = GeneratorInput::from_seeds(
            &vec![seed; render.len()],
            self.config().generator.z_dim,
            &[conditioning.to_label()],
            &render,
            &[pose.to_vector()],
            self.device(),
        )?;
        tch::no_grad(|| self.generator.forward(&self.context, &input, options))
    }
}
