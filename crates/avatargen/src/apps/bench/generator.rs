//! `avatargen bench generator`: forward and forward+backward time per image, split by
//! stage ([`crate::timing`]), so we see where the time goes; a row per geometry backend,
//! the device backend's with its agreement with the engine's render.

use super::median;
use crate::apps::cameras::portrait_camera;
use crate::config::Config;
use crate::model::{
    GenerateOptions, GeneratorInput, GeneratorOutput, GeometryBackend, LoadedGenerator, PosedBodies,
};
use crate::stylegan::NoiseMode;
use crate::timing::{self, Stage, StageTimes};
use anyhow::Result;
use avatargen_body::assets::asset_pose;
use std::time::{Duration, Instant};
use tch::{Device, Kind, Tensor};

/// The configs `avatargen bench generator` times: `tiny`, the paper's generator at
/// EG3D's sizes in three variants (all float32, no culling, as configured), and with
/// `full` the paper's own 512² output.
pub fn generator_configs(full: bool) -> Vec<Config> {
    let paper_at_128 = paper_at_128();
    let mut configs = vec![
        Config::tiny(),
        all_float32(&paper_at_128),
        without_culling(&paper_at_128),
        paper_at_128,
    ];
    if full {
        configs.push(Config::paper());
    }
    configs
}

/// The paper's generator at EG3D's benchmark sizes (neural rendering 64², final 128²),
/// for comparing with EG3D's own numbers.
pub fn paper_at_128() -> Config {
    let mut c = Config::paper();
    c.name = "paper@128".into();
    c.generator.neural_resolution_final = 64;
    c.generator.image_resolution = 128;
    c
}

/// `config` with every block in float32, to show what mixed precision buys.
pub fn all_float32(config: &Config) -> Config {
    let mut c = config.clone();
    c.name = format!("{} f32", c.name);
    c.generator.bf16_synthesis_blocks = 0;
    c.generator.bf16_superres = false;
    c
}

/// `config` without culling: every sample goes through the networks (the exact twin the
/// renderer tests compare the culled renderer against), to show what culling saves.
pub fn without_culling(config: &Config) -> Config {
    let mut c = config.clone();
    c.name = format!("{} exact", c.name);
    c.generator.cull_empty_samples = false;
    c
}

#[derive(Debug, Clone)]
pub struct GeneratorBench {
    pub name: String,
    pub forward: Duration,
    pub forward_backward: Duration,
    /// Forward+backward of the mapping and tri-plane synthesis alone (the rest of
    /// `forward_backward` is rendering and super-resolution).
    pub synthesis_forward_backward: Duration,
    /// The stage split of the median forward pass.
    pub stages: StageTimes,
    pub evaluated_fraction: f64,
    pub geometry: GeometryBackend,
    /// With the device backend: its render against the engine's of the same input.
    pub agreement: Option<RenderAgreement>,
}

/// How far one render is from another of the same input (inference options, constant
/// noise, so the only difference is the geometry backend).
#[derive(Debug, Clone, Copy)]
pub struct RenderAgreement {
    /// Mean |Δ| of the final image, in [−1, 1] units.
    pub image: f64,
    /// Mean |Δ| of the mask (opacity).
    pub mask: f64,
    /// Largest |Δ| of the raw RGB, in [−1, 1] units.
    pub raw_max: f64,
}

impl RenderAgreement {
    pub fn between(a: &GeneratorOutput, b: &GeneratorOutput) -> RenderAgreement {
        let mean = |x: &Tensor, y: &Tensor| (x - y).abs().mean(Kind::Float).double_value(&[]);
        RenderAgreement {
            image: mean(&a.image, &b.image),
            mask: mean(&a.mask, &b.mask),
            raw_max: (&a.raw_rgb - &b.raw_rgb).abs().max().double_value(&[]),
        }
    }
}

/// Times `repeats` forward passes (inference options, but random noise) and
/// forward+backward passes (training options) of batch 1 with the `geometry` backend,
/// reporting medians.
pub fn bench_generator(
    config: &Config,
    repeats: usize,
    device: Device,
    geometry: GeometryBackend,
) -> Result<GeneratorBench> {
    let mut config = config.clone();
    config.generator.geometry_backend = Some(geometry);
    let config = &config;
    let model = LoadedGenerator::random_init(config, 0, device)?;
    let pose = asset_pose("walk")?;
    let body = pose.to_vector();
    let bounds = {
        let vector = Tensor::from_slice(&body).view([1, -1]).to_device(device);
        PosedBodies::new(&model.context, &vector)?.bounds[0]
    };
    let camera = portrait_camera(bounds, 0.5)?.to_label();
    let input = GeneratorInput::from_seeds(
        &[0],
        config.generator.z_dim,
        &[camera],
        &[camera],
        &[body],
        device,
    )?;
    let resolution = config.generator.neural_resolution as i64;
    let mut forward = Vec::new();
    let mut stages = Vec::new();
    let mut evaluated = 0.0;
    for _ in 0..repeats.max(1) + 1 {
        let mut options = GenerateOptions::inference(config, 1.0);
        options.render.resolution = resolution;
        let started = Instant::now();
        let (out, times) = timing::record(|| {
            tch::no_grad(|| model.generator.forward(&model.context, &input, &options))
        });
        let out = out?;
        let _ = out.image.sum(Kind::Float).double_value(&[]);
        forward.push(started.elapsed());
        stages.push(times);
        evaluated = out.counts.evaluated_fraction();
    }
    let mut both = Vec::new();
    for _ in 0..repeats.max(1) + 1 {
        let options = GenerateOptions::training(config, resolution);
        let started = Instant::now();
        let out = model.generator.forward(&model.context, &input, &options)?;
        let samples = out.samples.as_ref().expect("training options keep samples");
        let loss = out.image.mean(Kind::Float) + samples.sdf.abs().mean(Kind::Float);
        loss.backward();
        both.push(started.elapsed());
    }
    let mut synthesis_both = Vec::new();
    for _ in 0..repeats.max(1) + 1 {
        let started = Instant::now();
        let ws = model
            .generator
            .map(&input.z, &input.conditioning_camera, 1.0, false);
        let planes = model.generator.triplane(&ws, NoiseMode::Random);
        planes.mean(Kind::Float).backward();
        synthesis_both.push(started.elapsed());
    }
    let agreement = match geometry {
        GeometryBackend::Engine => None,
        GeometryBackend::Device => {
            let render = |backend| {
                let mut options = GenerateOptions::inference(config, 1.0);
                options.render.resolution = resolution;
                options.render.switches.geometry = Some(backend);
                tch::no_grad(|| model.generator.forward(&model.context, &input, &options))
            };
            let reference = render(GeometryBackend::Engine)?;
            let ours = render(GeometryBackend::Device)?;
            Some(RenderAgreement::between(&ours, &reference))
        }
    };
    // The first pass of each kind warms allocators and caches; it does not count.
    forward.remove(0);
    both.remove(0);
    synthesis_both.remove(0);
    stages.remove(0);
    stages.sort_by_key(|s| s.total());
    Ok(GeneratorBench {
        name: config.name.clone(),
        forward: median(forward),
        forward_backward: median(both),
        synthesis_forward_backward: median(synthesis_both),
        stages: stages[stages.len() / 2],
        evaluated_fraction: evaluated,
        geometry,
        agreement,
    })
}

/// The rows as an aligned table: totals, then each stage of the median forward pass.
pub fn generator_table(rows: &[GeneratorBench]) -> String {
    use std::fmt::Write;
    let mut out = format!(
        "{:<16} {:<8} {:>9} {:>9} {:>9} |",
        "config", "geometry", "fwd s", "fwd+bwd s", "synth f+b"
    );
    for stage in Stage::ALL {
        let _ = write!(out, " {:>8}", stage.label());
    }
    out.push_str(" | eval% | vs engine: image, mask mean |Δ|, raw max |Δ|\n");
    for r in rows {
        let _ = write!(
            out,
            "{:<16} {:<8} {:>9.3} {:>9.3} {:>9.3} |",
            r.name,
            r.geometry.name(),
            r.forward.as_secs_f64(),
            r.forward_backward.as_secs_f64(),
            r.synthesis_forward_backward.as_secs_f64(),
        );
        for stage in Stage::ALL {
            let ms = format!("{:.0}ms", r.stages.get(stage).as_secs_f64() * 1e3);
            let _ = write!(out, " {ms:>8}");
        }
        let _ = write!(out, " | {:>5.1}%", 100.0 * r.evaluated_fraction);
        match r.agreement {
            Some(a) => {
                let _ = writeln!(out, " | {:.1e}, {:.1e}, {:.1e}", a.image, a.mask, a.raw_max);
            }
            None => out.push_str(" | (reference)\n"),
        }
    }
    out
}

/// Per-body build time of the device backend's body-SDF grid (the renderer's spec),
/// its nodes from the engine's BVH against tensor operations.
#[derive(Debug, Clone, Copy)]
pub struct GridBench {
    pub nodes: i64,
    pub engine: Duration,
    pub tensor_ops: Duration,
}

/// Times `repeats` builds of the walk pose's grid each way on `device` (the engine's
/// nodes are computed on the CPU and copied there), reporting medians.
pub fn bench_grid(config: &Config, repeats: usize, device: Device) -> Result<GridBench> {
    use crate::model::device_geometry::{GridSpec, SdfGrid};
    use crate::model::BodyContext;
    let model = avatargen_body::BodyModel::load_named(&config.body_model)?;
    let context = BodyContext::new(model)?.to_device(device);
    let vector = Tensor::from_slice(&asset_pose("walk")?.to_vector())
        .view([1, -1])
        .to_device(device);
    let bodies = PosedBodies::new(&context, &vector)?;
    let spec = GridSpec::for_cull_margin(config.generator.cull_margin);
    let margin = config.generator.ray_box_margin;
    let vertices = bodies.output.vertices.get(0).detach();
    let (mut engine, mut tensor_ops, mut nodes) = (Vec::new(), Vec::new(), 0);
    for _ in 0..repeats.max(1) + 1 {
        let started = Instant::now();
        let grid = SdfGrid::build(&bodies.bvhs[0], bodies.bounds[0], margin, &spec, device)?;
        let _ = grid.values().sum(Kind::Float).double_value(&[]);
        engine.push(started.elapsed());
        let started = Instant::now();
        let grid = SdfGrid::from_mesh(&vertices, &bodies.faces, bodies.bounds[0], margin, &spec)?;
        let _ = grid.values().sum(Kind::Float).double_value(&[]);
        tensor_ops.push(started.elapsed());
        nodes = grid.values().size()[0];
    }
    engine.remove(0);
    tensor_ops.remove(0);
    Ok(GridBench {
        nodes,
        engine: median(engine),
        tensor_ops: median(tensor_ops),
    })
}

/// The grid timings as one line under the generator table.
pub fn grid_line(config: &Config, grid: &GridBench) -> String {
    format!(
        "body-SDF grid per body ({}, walk, {} nodes at 1 cm): engine nodes {:.2} s, tensor ops {:.2} s",
        config.name,
        grid.nodes,
        grid.engine.as_secs_f64(),
        grid.tensor_ops.as_secs_f64()
    )
}
