//! The generator G(z | c, p) (paper sec. 3, appendix): mapping network, StyleGAN2
//! synthesis of the canonical tri-plane, the SDF volume renderer in the posed body, and
//! the super-resolution to the final image.

use super::body_context::{BodyContext, PosedBodies};
use super::input::GeneratorInput;
use super::neural_field::{FieldBatch, NeuralField};
use super::superres::{SuperResolution, SuperResolutionConfig};
use crate::config::Config;
use crate::rendering::renderer::{render, RenderOptions, SampleCounts, SampleData};
use crate::stylegan::{Mapping, MappingConfig, NoiseMode, Synthesis, SynthesisConfig};
use crate::timing::{stage, Stage};
use anyhow::Result;
use tch::{nn, Tensor};

#[derive(Debug)]
pub struct Generator {
    pub config: Config,
    pub mapping: Mapping,
    pub synthesis: Synthesis,
    pub superres: SuperResolution,
    pub field: NeuralField,
}

/// How to run the generator: the mapping's truncation and noise, and how to render.
#[derive(Debug, Clone, Copy)]
pub struct GenerateOptions {
    pub truncation_psi: f64,
    pub noise: NoiseMode,
    /// Training mode: move the running w average.
    pub update_w_avg: bool,
    pub render: RenderOptions,
}

impl GenerateOptions {
    /// Deterministic rendering for pictures: constant noise, midpoints, at the final
    /// neural resolution.
    pub fn inference(config: &Config, truncation_psi: f64) -> Self {
        GenerateOptions {
            truncation_psi,
            noise: NoiseMode::Const,
            update_w_avg: false,
            render: RenderOptions::inference(config),
        }
    }

    /// Training: random noise and sample positions, per-sample data for the losses.
    pub fn training(config: &Config, neural_resolution: i64) -> Self {
        GenerateOptions {
            truncation_psi: 1.0,
            noise: NoiseMode::Random,
            update_w_avg: true,
            render: RenderOptions::training(config, neural_resolution),
        }
    }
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
    /// The canonical tri-plane (B, 3, C, R, R) it was rendered from.
    pub planes: Tensor,
    pub samples: Option<SampleData>,
    pub counts: SampleCounts,
}

impl Generator {
    pub fn new(vs: nn::Path, config: &Config) -> Result<Self> {
        config.validate().map_err(anyhow::Error::msg)?;
        Ok(Generator {
            config: config.clone(),
            mapping: Mapping::new(&vs / "mapping", &MappingConfig::from(config)),
            synthesis: Synthesis::new(&vs / "synthesis", &SynthesisConfig::from(config)),
            superres: SuperResolution::new(&vs / "superres", &SuperResolutionConfig::from(config)),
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
        stage(Stage::Mapping, || {
            self.mapping.forward(
                z,
                camera,
                truncation_psi,
                None,
                self.synthesis.num_ws(),
                update_w_avg,
            )
        })
    }

    /// The canonical tri-plane (B, 3, C, R, R) of ws. `noise` is ignored where the
    /// config turns the tri-plane's noise off, and fresh noise is the stored noise
    /// where it fixes the noise.
    pub fn triplane(&self, ws: &Tensor, noise: NoiseMode) -> Tensor {
        let g = &self.config.generator;
        let noise = match noise {
            NoiseMode::Random if g.triplane_noise_fixed => NoiseMode::Const,
            other => other,
        }
        .if_enabled(g.triplane_noise);
        stage(Stage::Synthesis, || {
            let planes = self.synthesis.forward(ws, noise);
            let size = planes.size();
            let c = self.config.generator.triplane_channels as i64;
            planes.reshape([size[0], 3, c, size[2], size[3]])
        })
    }

    pub fn forward(
        &self,
        context: &BodyContext,
        input: &GeneratorInput,
        options: &GenerateOptions,
    ) -> Result<GeneratorOutput> {
        self.forward_posed(context, input, options, None)
    }

    /// [`Self::forward`] with `input.body` already posed (the training loop poses the
    /// next step's bodies on another thread while this one runs): `posed` must be
    /// `input.body` posed with this context's body model (`PosedBodies::new` or the
    /// context's `Poser`), which the caller vouches for.
    pub fn forward_posed(
        &self,
        context: &BodyContext,
        input: &GeneratorInput,
        options: &GenerateOptions,
        posed: Option<PosedBodies>,
    ) -> Result<GeneratorOutput> {
        let (ws, planes) = self.synthesize(&input.z, &input.conditioning_camera, options);
        let bodies = match posed {
            Some(bodies) => bodies,
            None => stage(Stage::Posing, || PosedBodies::new(context, &input.body))?,
        };
        self.render_posed(
            context,
            ws,
            planes,
            &bodies,
            &input.body,
            &input.render_camera,
            options,
        )
    }

    /// The identity part of the pass: ws from z and the conditioning camera, and their
    /// canonical tri-plane.
    pub fn synthesize(
        &self,
        z: &Tensor,
        conditioning_camera: &Tensor,
        options: &GenerateOptions,
    ) -> (Tensor, Tensor) {
        let ws = self.map(
            z,
            conditioning_camera,
            options.truncation_psi,
            options.update_w_avg,
        );
        let planes = self.triplane(&ws, options.noise);
        (ws, planes)
    }

    /// The rest of the pass for given ws and tri-planes (B each): the bodies (B, 86)
    /// posed, rendered from the render cameras (B, 25) and super-resolved. One identity
    /// renders in many poses and views without repeating its synthesis.
    pub fn render_planes(
        &self,
        context: &BodyContext,
        ws: Tensor,
        planes: Tensor,
        body: &Tensor,
        render_camera: &Tensor,
        options: &GenerateOptions,
    ) -> Result<GeneratorOutput> {
        let bodies = stage(Stage::Posing, || PosedBodies::new(context, body))?;
        self.render_posed(context, ws, planes, &bodies, body, render_camera, options)
    }

    #[allow(clippy::too_many_arguments)]
    fn render_posed(
        &self,
        context: &BodyContext,
        ws: Tensor,
        planes: Tensor,
        bodies: &PosedBodies,
        body: &Tensor,
        render_camera: &Tensor,
        options: &GenerateOptions,
    ) -> Result<GeneratorOutput> {
        let batch = FieldBatch {
            field: &self.field,
            context,
            bodies,
            planes: &planes,
            w: &ws.select(1, 0),
            body_vectors: body,
        };
        let rendered = render(&batch, render_camera, &options.render)?;
        let raw_rgb = rendered.raw_rgb();
        let sr_noise = options
            .noise
            .if_enabled(self.config.generator.superres_noise);
        let image = stage(Stage::SuperResolution, || {
            self.superres
                .forward(&raw_rgb, &rendered.features, &ws, sr_noise)
        });
        Ok(GeneratorOutput {
            image,
            raw_rgb,
            depth: rendered.depth,
            mask: rendered.opacity,
            ws,
            planes,
            samples: rendered.samples,
            counts: rendered.counts,
        })
    }
}
