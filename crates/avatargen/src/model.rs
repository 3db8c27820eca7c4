//! A generator with its weights, config and body context: what `generate`, `mesh` and
//! the demo work with, built from a random initialisation or from a checkpoint.

use crate::checkpoint::{self, named_variables};
use crate::config::Config;
use crate::generator::{GenerateOptions, Generator, GeneratorInput, GeneratorOutput};
use crate::posed_body::BodyContext;
use anyhow::{Context, Result};
use avatargen_body::{BodyModel, BodyPose};
use avatargen_geometry::camera::Camera;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::BTreeMap;
use std::path::Path;
use tch::{nn, Device, Kind, Tensor};

/// Metadata key of the format tag and of the config in checkpoints.
pub const FORMAT_KEY: &str = "format";
pub const FORMAT: &str = "avatargen/1";
pub const CONFIG_KEY: &str = "config";
/// Prefix of the generator's tensors (the EMA generator in training checkpoints).
pub const GENERATOR_PREFIX: &str = "generator";

pub struct GeneratorModel {
    pub vs: nn::VarStore,
    pub generator: Generator,
    pub context: BodyContext,
}

impl GeneratorModel {
    /// Fresh weights from `seed`, on `device`.
    pub fn random_init(config: &Config, seed: u64, device: Device) -> Result<Self> {
        tch::manual_seed(seed as i64);
        let vs = nn::VarStore::new(device);
        let generator = Generator::new(vs.root(), config)?;
        let model = BodyModel::load_named(&config.body_model)?;
        let context = BodyContext::new(model)?.to_device(device);
        Ok(GeneratorModel {
            vs,
            generator,
            context,
        })
    }

    /// The generator of a checkpoint (its config comes from the file).
    pub fn load(path: &Path, device: Device) -> Result<Self> {
        let file = checkpoint::read(path)?;
        let config = config_of(&file, path)?;
        let mut model = Self::random_init(&config, 0, device)?;
        checkpoint::load_into(&file, GENERATOR_PREFIX, &mut model.vs, path)?;
        Ok(model)
    }

    pub fn save(&self, path: &Path) -> Result<()> {
        checkpoint::save(
            path,
            &named_variables(&self.vs, GENERATOR_PREFIX),
            &self.metadata()?,
        )
    }

    pub fn metadata(&self) -> Result<BTreeMap<String, String>> {
        Ok(BTreeMap::from([
            (FORMAT_KEY.to_string(), FORMAT.to_string()),
            (
                CONFIG_KEY.to_string(),
                serde_json::to_string(&self.generator.config)?,
            ),
        ]))
    }

    pub fn config(&self) -> &Config {
        &self.generator.config
    }

    pub fn device(&self) -> Device {
        self.vs.device()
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
        let n = render.len() as i64;
        let device = self.device();
        let z = latent(seed, self.config().generator.z_dim)
            .to_device(device)
            .view([1, -1])
            .expand([n, -1], false);
        let labels = |cameras: &[&Camera]| {
            let flat: Vec<f32> = cameras.iter().flat_map(|c| c.to_label()).collect();
            Tensor::from_slice(&flat)
                .view([cameras.len() as i64, 25])
                .to_device(device)
        };
        let body = Tensor::from_slice(&pose.to_vector())
            .to_device(device)
            .view([1, -1])
            .expand([n, -1], false);
        let input = GeneratorInput {
            z: z.contiguous(),
            conditioning_camera: labels(&vec![conditioning; render.len()]),
            render_camera: labels(&render.iter().collect::<Vec<_>>()),
            body: body.contiguous(),
        };
        tch::no_grad(|| self.generator.forward(&self.context, &input, options))
    }
}

/// The config stored in a checkpoint's metadata.
pub fn config_of(file: &checkpoint::Checkpoint, path: &Path) -> Result<Config> {
    match file.metadata.get(FORMAT_KEY) {
        Some(f) if f == FORMAT => {}
        other => anyhow::bail!(
            "{}: not an avatargen checkpoint (format {other:?})",
            path.display()
        ),
    }
    let text = file.metadata.get(CONFIG_KEY).with_context(|| {
        format!(
            "{}: checkpoint has no `{CONFIG_KEY}` metadata",
            path.display()
        )
    })?;
    let config: Config = serde_json::from_str(text)
        .with_context(|| format!("{}: the stored config is invalid", path.display()))?;
    config
        .validate()
        .map_err(|e| anyhow::anyhow!("{}: stored config: {e}", path.display()))?;
    Ok(config)
}

/// The latent code of a seed: N(0, 1) from a seeded ChaCha stream, the same on every
/// device and platform.
pub fn latent(seed: u64, dim: usize) -> Tensor {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let values: Vec<f32> = (0..dim)
        .map(|_| {
            // Box–Muller; 1 − u keeps the logarithm finite.
            let u: f64 = 1.0 - rng.gen::<f64>();
            let v: f64 = rng.gen();
            ((-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()) as f32
        })
        .collect();
    Tensor::from_slice(&values).to_kind(Kind::Float)
}

/// A fashion-photo camera on the body: yaw about +Y (0 = in front), the body's height
/// filling about 90% of the frame, a long (portrait) focal length.
pub fn portrait_camera(bounds: ([f32; 3], [f32; 3]), yaw: f32) -> Result<Camera> {
    let (lo, hi) = bounds;
    let centre = [
        0.5 * (lo[0] + hi[0]),
        0.5 * (lo[1] + hi[1]),
        0.5 * (lo[2] + hi[2]),
    ];
    let fov = 15.0f32;
    let distance = 0.55 * (hi[1] - lo[1]).max(0.5) / (0.5 * fov.to_radians()).tan();
    Ok(Camera::orbit(yaw, 0.05, distance, centre, fov)?)
}
