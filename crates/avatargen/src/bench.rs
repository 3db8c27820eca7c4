//! `avatargen bench generator`: forward and forward+backward time per image, split by
//! stage, so we see where the time goes.

use crate::config::Config;
use crate::generator::{GenerateOptions, GeneratorInput, GeneratorTimings};
use crate::model::{latent, portrait_camera, GeneratorModel};
use crate::posed_body::PosedBodies;
use anyhow::Result;
use std::time::{Duration, Instant};
use tch::{Device, Kind, Tensor};

#[derive(Debug, Clone)]
pub struct GeneratorBench {
    pub name: String,
    pub forward: Duration,
    pub forward_backward: Duration,
    /// Forward+backward of the mapping and tri-plane synthesis alone (the rest of
    /// `forward_backward` is rendering and super-resolution).
    pub synthesis_forward_backward: Duration,
    pub stages: GeneratorTimings,
    pub evaluated_fraction: f64,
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

fn median(mut v: Vec<Duration>) -> Duration {
    v.sort();
    v[v.len() / 2]
}

/// Times `repeats` forward passes (inference options, but random noise) and
/// forward+backward passes (training options) of batch 1, reporting medians.
pub fn bench_generator(config: &Config, repeats: usize, device: Device) -> Result<GeneratorBench> {
    let model = GeneratorModel::random_init(config, 0, device)?;
    let pose = crate::demo::load_asset_pose("walk")?;
    let body = Tensor::from_slice(&pose.to_vector())
        .view([1, -1])
        .to_device(device);
    let bodies = PosedBodies::new(&model.context, &body)?;
    let camera = Tensor::from_slice(&portrait_camera(bodies.bounds[0], 0.5)?.to_label())
        .view([1, 25])
        .to_device(device);
    let input = GeneratorInput {
        z: latent(0, config.generator.z_dim)
            .view([1, -1])
            .to_device(device),
        conditioning_camera: camera.shallow_clone(),
        render_camera: camera,
        body,
    };
    let resolution = config.generator.neural_resolution as i64;
    let mut forward = Vec::new();
    let mut stages = Vec::new();
    let mut evaluated = 0.0;
    for _ in 0..repeats.max(1) + 1 {
        let mut options = GenerateOptions::inference(config, 1.0);
        options.neural_resolution = resolution;
        let started = Instant::now();
        let out = tch::no_grad(|| model.generator.forward(&model.context, &input, &options))?;
        let _ = out.image.sum(Kind::Float).double_value(&[]);
        forward.push(started.elapsed());
        stages.push(out.timings);
        evaluated = out.timings.render.evaluated_samples as f64
            / out.timings.render.total_samples.max(1) as f64;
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
        let planes = model
            .generator
            .triplane(&ws, crate::stylegan::NoiseMode::Random);
        planes.mean(Kind::Float).backward();
        synthesis_both.push(started.elapsed());
    }
    // The first pass of each kind warms allocators and caches; it does not count.
    forward.remove(0);
    both.remove(0);
    synthesis_both.remove(0);
    stages.remove(0);
    let middle = stages.len() / 2;
    Ok(GeneratorBench {
        name: config.name.clone(),
        forward: median(forward),
        forward_backward: median(both),
        synthesis_forward_backward: median(synthesis_both),
        stages: stages[middle],
        evaluated_fraction: evaluated,
    })
}

pub fn print_generator_table(rows: &[GeneratorBench]) {
    println!(
        "{:<16} {:>9} {:>9} {:>9} | {:>8} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8} | {:>6}",
        "config",
        "fwd s",
        "fwd+bwd s",
        "synth f+b",
        "mapping",
        "synth",
        "posing",
        "canon",
        "bodySDF",
        "MLPs",
        "integr",
        "superres",
        "eval%"
    );
    for r in rows {
        let s = &r.stages;
        let ms = |d: Duration| format!("{:.0}ms", d.as_secs_f64() * 1e3);
        println!(
            "{:<16} {:>9.3} {:>9.3} {:>9.3} | {:>8} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8} | {:>5.1}%",
            r.name,
            r.forward.as_secs_f64(),
            r.forward_backward.as_secs_f64(),
            r.synthesis_forward_backward.as_secs_f64(),
            ms(s.mapping),
            ms(s.synthesis),
            ms(s.posing),
            ms(s.render.canonical_mapping),
            ms(s.render.body_sdf),
            ms(s.render.mlps),
            ms(s.render.integration),
            ms(s.superres),
            100.0 * r.evaluated_fraction
        );
    }
}

/// Training throughput of one config: seconds per thousand images, amortised over the
/// lazy R1 interval, and the process's peak resident memory.
#[derive(Debug, Clone)]
pub struct TrainingBench {
    pub name: String,
    pub batch_size: usize,
    /// A step without R1 (median).
    pub plain_step: Duration,
    /// A step with the lazy R1 penalty.
    pub r1_step: Duration,
    pub sec_per_kimg: f64,
    /// The generator's and the discriminator's halves of a step without R1.
    pub generator_half: Duration,
    pub discriminator_half: Duration,
    /// Peak resident set of the process (Linux `VmHWM`), bytes; None elsewhere.
    pub peak_memory: Option<u64>,
}

/// Times `steps` training steps of `config` at `batch_size` on random images labelled
/// with the walk pose and portrait cameras (content does not change the cost): a warm-up
/// step, `steps` steps without R1 (median), and one with it.
pub fn bench_training(
    config: &Config,
    batch_size: usize,
    steps: usize,
    device: Device,
) -> Result<TrainingBench> {
    let mut config = config.clone();
    config.train.batch_size = batch_size;
    let mut trainer = crate::train::Trainer::new(&config, 0, device)?;
    let pose = crate::demo::load_asset_pose("walk")?;
    let one_body = Tensor::from_slice(&pose.to_vector()).view([1, -1]);
    let bodies = one_body.repeat([batch_size as i64, 1]);
    let posed = PosedBodies::new(&trainer.context, &one_body.to_device(device))?;
    let cameras: Vec<f32> = (0..batch_size)
        .map(|i| portrait_camera(posed.bounds[0], 0.3 * i as f32).map(|c| c.to_label()))
        .collect::<Result<Vec<_>>>()?
        .concat();
    let cameras = Tensor::from_slice(&cameras).view([batch_size as i64, 25]);
    let r = config.generator.image_resolution as i64;
    let images = Tensor::rand([batch_size as i64, 3, r, r], (Kind::Float, Device::Cpu)) * 2.0 - 1.0;
    let interval = config.loss.r1_interval.max(1) as u64;
    let mut time_step = |step: u64| -> Result<(Duration, (f64, f64))> {
        // The step counter decides whether the lazy R1 runs; nothing else reads it here.
        trainer.step = step;
        let started = Instant::now();
        let metrics = trainer.train_step(&images, &cameras, &bodies)?;
        let split = (metrics.seconds_generator, metrics.seconds_discriminator);
        Ok((started.elapsed(), split))
    };
    // A warm-up step without R1 (allocator, oneDNN kernels), then the timed ones.
    time_step(1)?;
    let mut plain = Vec::new();
    let mut splits = Vec::new();
    for i in 0..steps.max(1) {
        let (elapsed, split) = time_step(2 + (i as u64 % (interval - 1).max(1)))?;
        plain.push(elapsed);
        splits.push(split);
    }
    let (r1_step, _) = time_step(interval)?;
    splits.sort_by(|a, b| (a.0 + a.1).total_cmp(&(b.0 + b.1)));
    let (generator_half, discriminator_half) = splits[splits.len() / 2];
    let plain_step = median(plain);
    let interval = interval as f64;
    let per_step = (plain_step.as_secs_f64() * (interval - 1.0) + r1_step.as_secs_f64()) / interval;
    Ok(TrainingBench {
        name: config.name.clone(),
        batch_size,
        plain_step,
        r1_step,
        sec_per_kimg: per_step * 1000.0 / batch_size as f64,
        generator_half: Duration::from_secs_f64(generator_half),
        discriminator_half: Duration::from_secs_f64(discriminator_half),
        peak_memory: peak_resident_memory(),
    })
}

/// Peak resident memory of this process from `/proc/self/status` (Linux only).
pub fn peak_resident_memory() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

pub fn print_training_table(rows: &[TrainingBench]) {
    println!(
        "{:<10} {:>6} {:>12} {:>8} {:>8} {:>12} {:>12} {:>10}",
        "config", "batch", "step s", "G s", "D s", "R1 step s", "sec/kimg", "peak RSS"
    );
    for r in rows {
        let memory = r.peak_memory.map_or("-".to_string(), |b| {
            format!("{:.1} GiB", b as f64 / (1u64 << 30) as f64)
        });
        println!(
            "{:<10} {:>6} {:>12.3} {:>8.3} {:>8.3} {:>12.3} {:>12.0} {:>10}",
            r.name,
            r.batch_size,
            r.plain_step.as_secs_f64(),
            r.generator_half.as_secs_f64(),
            r.discriminator_half.as_secs_f64(),
            r.r1_step.as_secs_f64(),
            r.sec_per_kimg,
            memory
        );
    }
}
