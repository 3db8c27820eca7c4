//! `avatargen train`: the loop. It only schedules: batches from the loader, one
//! [`Trainer::train_step`] each, the metrics log, snapshots and checkpoints every
//! `snapshot_kimg`, and the stop by images or wall time. A resumed run replays the
//! loader's seeded stream, so it sees the very batches the continuous run would.

use super::snapshot::{write_snapshot, SnapshotInputs};
use super::trainer::Trainer;
use crate::config::Config;
use crate::data::{BatchLoader, Dataset, LoaderOptions, OpenOptions};
use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use std::io::Write;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;
use tch::Device;

/// The run folder's checkpoint and metrics log.
pub const CHECKPOINT_FILE: &str = "checkpoint.safetensors";
pub const METRICS_FILE: &str = "metrics.jsonl";

#[derive(Debug, Clone)]
pub struct TrainOptions {
    pub data: PathBuf,
    pub out: PathBuf,
    pub config: Config,
    /// Stop after this many thousand real images.
    pub kimg: f64,
    /// Stop after this much wall time, if given.
    pub minutes: Option<f64>,
    pub resume: bool,
    pub seed: u64,
    pub device: Device,
    pub progress: bool,
}

/// Runs `avatargen train`.
pub fn run(options: &TrainOptions) -> Result<Trainer> {
    std::fs::create_dir_all(&options.out)
        .with_context(|| format!("cannot create {}", options.out.display()))?;
    let checkpoint_path = options.out.join(CHECKPOINT_FILE);
    let mut trainer = if options.resume {
        Trainer::resume(&checkpoint_path, options.device)?
    } else {
        Trainer::new(&options.config, options.seed, options.device)?
    };
    let config = trainer.config.clone();
    let dataset = Arc::new(Dataset::open(&options.data, &OpenOptions::default())?);
    let loader_options = LoaderOptions {
        batch_size: config.train.batch_size,
        seed: trainer.seed,
        flip: config.train.flip,
        ..LoaderOptions::default()
    };
    let mut loader = BatchLoader::new(dataset.clone(), &loader_options)?;
    // The loader's stream is fixed by its seed: replaying the batches already used puts a
    // resumed run on the very batches the continuous run would see.
    for _ in 0..trainer.step {
        loader.next_batch()?;
    }
    let target_images = (options.kimg * 1000.0) as u64;
    let bar = if options.progress {
        ProgressBar::new(target_images)
    } else {
        ProgressBar::hidden()
    };
    bar.set_style(ProgressStyle::with_template(
        "train {bar:30} {pos}/{len} img {msg} [{elapsed}<{eta}]",
    )?);
    bar.set_position(trainer.images_seen.min(target_images));
    let mut metrics_file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(options.out.join(METRICS_FILE))
        .with_context(|| format!("cannot open {}", options.out.join(METRICS_FILE).display()))?;
    let started = Instant::now();
    let snapshot_every = (config.train.snapshot_kimg * 1000.0).max(1.0) as u64;
    let mut next_snapshot = (trainer.images_seen / snapshot_every + 1) * snapshot_every;
    let fixed = SnapshotInputs::new(&dataset, 4);
    while trainer.images_seen < target_images {
        if let Some(m) = options.minutes {
            if started.elapsed().as_secs_f64() > m * 60.0 {
                break;
            }
        }
        let step_started = Instant::now();
        let batch = loader.next_batch()?;
        let mut metrics = trainer.train_step(&batch.images, &batch.cameras, &batch.bodies)?;
        metrics.sec_per_kimg =
            step_started.elapsed().as_secs_f64() * 1000.0 / config.train.batch_size as f64;
        writeln!(metrics_file, "{}", serde_json::to_string(&metrics)?)?;
        bar.set_position(trainer.images_seen.min(target_images));
        bar.set_message(format!(
            "kimg {:.2} G {:.3} D {:.3} R1 {:.3} eik {:.3} prior {:.4} {:.0} s/kimg",
            metrics.kimg,
            metrics.generator,
            metrics.discriminator,
            metrics.r1,
            metrics.eikonal,
            metrics.prior,
            metrics.sec_per_kimg
        ));
        if trainer.images_seen >= next_snapshot {
            write_snapshot(&trainer, &fixed, &options.out)?;
            trainer.save(&checkpoint_path, &options.data)?;
            next_snapshot += snapshot_every;
        }
    }
    bar.finish_and_clear();
    write_snapshot(&trainer, &fixed, &options.out)?;
    trainer.save(&checkpoint_path, &options.data)?;
    Ok(trainer)
}
