//! The generator G(z | c, p) (paper sec. 3, appendix): mapping network, StyleGAN2
//! synthesis of the canonical tri-plane, the SDF volume renderer in the posed body, and
//! the super-resolution to the final image.

use crate::config::Config;
use crate::posed_body::{BodyContext, PosedBodies};
use crate::renderer::{render, NeuralField, RenderOptions, RenderTimings, SampleData};
use crate::stylegan::{
    Mapping, MappingConfig, NoiseMode, SuperResolution, SuperResolutionConfig, Synthesis,
    SynthesisConfig,
};
use anyhow::Result;
use std::time::{Duration, Instant};
use tch::{nn, Tensor};

#[derive(Debug)]
pub struct Generator {
    pub config: Config,
    pub mapping: Mapping,
    pub synthesis: Synthesis,
    pub superres: SuperResolution,
    pub field: NeuralField,
}

/// One batch of generator inputs.
#[derive(Debug)]
pub struct GeneratorInput {
    /// Latent codes (B, z_dim).
    pub z: Tensor,
    /// Conditioning cameras c (B, 25) for the mapping network.
    pub conditioning_camera: Tensor,
    /// Render cameras c' (B, 25); equal to c unless conditioning is swapped.
    pub render_camera: Tensor,
    /// Body vectors p (B, 86) in the label layout.
    pub body: Tensor,
}

#[derive(Debug, Clone, Copy)]
pub struct GenerateOptions {
    pub neural_resolution: i64,
    pub truncation_psi: f64,
    pub noise: NoiseMode,
    /// Training mode: move the running w average.
    pub update_w_avg: bool,
    pub jitter: bool,
    pub cull: bool,
    pub body_guided_bounds: bool,
    pub sample_data: bool,
    pub ray_chunk: usize,
}

impl GenerateOptions {
    /// Deterministic rendering for pictures: constant noise, midpoints, culling on.
    pub fn inference(config: &Config, truncation_psi: f64) -> Self {
        GenerateOptions {
            neural_resolution: config.generator.neural_resolution_final as i64,
            truncation_psi,
            noise: NoiseMode::Const,
            update_w_avg: false,
            jitter: false,
            cull: config.generator.cull_empty_samples,
            body_guided_bounds: config.generator.body_guided_bounds,
            sample_data: false,
            ray_chunk: 16384,
        }
    }

    /// Training: random noise and sample positions, per-sample data for the losses.
    pub fn training(config: &Config, neural_resolution: i64) -> Self {
        GenerateOptions {
            neural_resolution,
            truncation_psi: 1.0,
            noise: NoiseMode::Random,
            update_w_avg: true,
            jitter: true,
            cull: config.generator.cull_empty_samples,
            body_guided_bounds: config.generator.body_guided_bounds,
            sample_data: true,
            ray_chunk: usize::MAX,
        }
    }
}

/// Wall-clock split of a forward pass, for `avatargen bench generator`.
#[derive(Debug, Default, Clone, Copy)]
pub struct GeneratorTimings {
    pub mapping: Duration,
    pub synthesis: Duration,
    pub posing: Duration,
    pub render: RenderTimings,
    pub render_total: Duration,
    pub superres: Duration,
}

#[derive(Debug)]
pub struct GeneratorOutput {
    /// Final image (B, 3, R, R) in [−1, 1].
    pub image: Tensor,
    /// Raw RGB of the neural render (B, 3, r, r) in [−1, 1].
    pub raw_rgb: Tensor,
    /// Camera-space depth (B, 1, r, r).
    pub depth: Tensor,
    /// Accumulated opacity (B, 1, r, r).
    pub mask: Tensor,
    pub ws: Tensor,
    pub samples: Option<SampleData>,
    pub timings: GeneratorTimings,
}

impl Generator {
    pub fn new(vs: nn::Path, config: &Config) -> Result<Self> {
        config.validate().map_err(anyhow::Error::msg)?;
        let g = &config.generator;
        let mapping = MappingConfig {
            z_dim: g.z_dim as i64,
            c_dim: 25,
            w_dim: g.w_dim as i64,
            num_layers: g.mapping_layers as i64,
            lr_multiplier: 0.01,
            w_avg_beta: 0.995,
        };
        let synthesis = SynthesisConfig {
            w_dim: g.w_dim as i64,
            resolution: g.triplane_resolution as i64,
            out_channels: 3 * g.triplane_channels as i64,
            channel_base: g.channel_base as i64,
            channel_max: g.channel_max as i64,
            bf16_blocks: g.bf16_synthesis_blocks as i64,
        };
        let superres = SuperResolutionConfig {
            in_channels: g.feature_channels as i64,
            in_resolution: g.neural_resolution_final as i64,
            out_resolution: g.image_resolution as i64,
            w_dim: g.w_dim as i64,
            channels: [g.superres_channels[0] as i64, g.superres_channels[1] as i64],
            bf16: g.bf16_superres,
        };
        Ok(Generator {
            config: config.clone(),
            mapping: Mapping::new(&vs / "mapping", &mapping),
            synthesis: Synthesis::new(&vs / "synthesis", &synthesis),
            superres: SuperResolution::new(&vs / "superres", &superres),
            field: NeuralField::new(&vs / "field", config),
        })
    }

    /// ws (B, num_ws, w_dim) from z and the conditioning camera.
    pub fn map(
        &self,
        z: &Tensor,
        camera: &Tensor,
        truncation_psi: f64,
        update_w_avg: bool,
    ) -> Tensor {
        self.mapping.forward(
            z,
            camera,
            truncation_psi,
            None,
            self.synthesis.num_ws(),
            update_w_avg,
        )
    }

    /// The canonical tri-plane (B, 3, C, R, R) of ws.
    pub fn triplane(&self, ws: &Tensor, noise: NoiseMode) -> Tensor {
        let planes = self.synthesis.forward(ws, noise);
        let size = planes.size();
        let c = self.config.generator.triplane_channels as i64;
        planes.reshape([size[0], 3, c, size[2], size[3]])
    }

    pub fn forward(
        &self,
        context: &BodyContext,
        input: &GeneratorInput,
        options: &GenerateOptions,
    ) -> Result<GeneratorOutput> {
        let mut timings = GeneratorTimings::default();
        let started = Instant::now();
        let ws = self.map(
            &input.z,
            &input.conditioning_camera,
            options.truncation_psi,
            options.update_w_avg,
        );
        timings.mapping = started.elapsed();
        let started = Instant::now();
        let planes = self.triplane(&ws, options.noise);
        timings.synthesis = started.elapsed();
        let started = Instant::now();
        let bodies = PosedBodies::new(context, &input.body)?;
        timings.posing = started.elapsed();
        let started = Instant::now();
        let rendered = render(
            &self.field,
            context,
            &bodies,
            &planes,
            &ws.select(1, 0),
            &input.body,
            &input.render_camera,
            &RenderOptions {
                resolution: options.neural_resolution,
                jitter: options.jitter,
                cull: options.cull,
                body_guided_bounds: options.body_guided_bounds,
                sample_data: options.sample_data,
                ray_chunk: options.ray_chunk,
            },
        )?;
        timings.render_total = started.elapsed();
        timings.render = rendered.timings;
        let started = Instant::now();
        let raw_rgb = rendered.raw_rgb();
        let image = self
            .superres
            .forward(&raw_rgb, &rendered.features, &ws, options.noise);
        timings.superres = started.elapsed();
        Ok(GeneratorOutput {
            image,
            raw_rgb,
            depth: rendered.depth,
            mask: rendered.opacity,
            ws,
            samples: rendered.samples,
            timings,
        })
    }
}
