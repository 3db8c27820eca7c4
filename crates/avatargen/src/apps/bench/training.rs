//! `avatargen bench training`: seconds per thousand training images with the lazy R1
//! amortised, the generator's and discriminator's halves of a step, and peak memory;
//! and a timeline of the step by stage, with the bodies posed in the step or ahead of it
//! on the posing thread ([`crate::training::prefetch`]), so that what the overlap hides
//! shows.

use crate::apps::cameras::portrait_camera;
use crate::config::Config;
use crate::model::GeometryBackend;
use crate::model::PosedBodies;
use crate::timing::{record, Stage, StageTimes};
use crate::training::distributed::DataParallel;
use crate::training::Trainer;
use anyhow::Result;
use avatargen_body::assets::asset_pose;
use avatargen_geometry::camera::LABEL_LEN as CAMERA_LABEL_LEN;
use std::time::{Duration, Instant};
use tch::{Device, Kind, Tensor};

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
    /// The geometry backend the steps ran with (`config.generator.geometry_backend`,
    /// or the device's default).
    pub geometry: GeometryBackend,
    /// Data-parallel ranks that took the steps together (`batch_size` images each).
    pub ranks: usize,
    /// Whether each step's bodies were posed ahead, during the step before.
    pub overlap: bool,
    /// The stages of the median step without R1, on the step's own thread: with the
    /// overlap, `posing` is only what the step waited for its prepared bodies.
    pub stages: StageTimes,
    /// What that step's preparation took on the posing thread (zero without overlap).
    pub posing_ahead: Duration,
}

/// Times `steps` training steps of `config` at `batch_size` on random images labelled
/// with the walk pose and portrait cameras (content does not change the cost): a warm-up
/// step, `steps` steps without R1 (median), and one with it. With `data_parallel`,
/// `batch_size` is each rank's and the steps are the ranks' steps together (gradient
/// all-reduce included); sec/kimg counts every rank's images. With `overlap`, each
/// step's bodies are handed to the posing thread before the step ahead of it, as
/// `train` does.
pub fn bench_training(
    config: &Config,
    batch_size: usize,
    steps: usize,
    device: Device,
    data_parallel: Option<DataParallel>,
    overlap: bool,
) -> Result<TrainingBench> {
    anyhow::ensure!(
        (1..=1024).contains(&batch_size),
        "--batch {batch_size} is outside 1..=1024"
    );
    anyhow::ensure!(steps >= 1, "--steps must be at least 1");
    let mut config = config.clone();
    let ranks = data_parallel.as_ref().map_or(1, |d| d.world_size());
    config.train.batch_size = batch_size * ranks;
    let mut trainer = Trainer::new(&config, 0, device)?;
    if let Some(d) = data_parallel {
        trainer.join(d)?;
    }
    let pose = asset_pose("walk")?;
    let one_body = Tensor::from_slice(&pose.to_vector()).view([1, -1]);
    let bodies = one_body.repeat([batch_size as i64, 1]);
    let posed = PosedBodies::new(&trainer.context, &one_body.to_device(device))?;
    let cameras: Vec<f32> = (0..batch_size)
        .map(|i| portrait_camera(posed.bounds[0], 0.3 * i as f32).map(|c| c.to_label()))
        .collect::<Result<Vec<_>>>()?
        .concat();
    let cameras = Tensor::from_slice(&cameras).view([batch_size as i64, CAMERA_LABEL_LEN as i64]);
    let r = config.generator.image_resolution as i64;
    let images = Tensor::rand([batch_size as i64, 3, r, r], (Kind::Float, Device::Cpu)) * 2.0 - 1.0;
    let interval = config.loss.r1_interval.max(1) as u64;
    if overlap {
        // The warm-up step's bodies; each step then hands over the next one's.
        trainer.prefetch_bodies(&bodies)?;
    }
    let mut time_step = |step: u64| -> Result<StepTiming> {
        // The step counter decides whether the lazy R1 runs; nothing else reads it here.
        trainer.step = step;
        let ahead_before = trainer.prefetch_stats().unwrap_or_default().background;
        let started = Instant::now();
        if overlap {
            trainer.prefetch_bodies(&bodies)?;
        }
        let (metrics, stages) = record(|| trainer.train_step(&images, &cameras, &bodies));
        let metrics = metrics?;
        let elapsed = started.elapsed();
        let stats = trainer.prefetch_stats().unwrap_or_default();
        anyhow::ensure!(
            stats.missed == 0,
            "the bench's steps missed their prepared bodies"
        );
        Ok(StepTiming {
            elapsed,
            split: (metrics.seconds_generator, metrics.seconds_discriminator),
            stages,
            posing_ahead: stats.background.saturating_sub(ahead_before),
        })
    };
    // A warm-up step without R1 (allocator, oneDNN kernels), then the timed ones.
    time_step(1)?;
    let mut plain = Vec::new();
    let mut splits = Vec::new();
    for i in 0..steps.max(1) {
        let timing = time_step(2 + (i as u64 % (interval - 1).max(1)))?;
        splits.push(timing.split);
        plain.push(timing);
    }
    let r1_step = time_step(interval)?.elapsed;
    splits.sort_by(|a, b| (a.0 + a.1).total_cmp(&(b.0 + b.1)));
    let (generator_half, discriminator_half) = splits[splits.len() / 2];
    plain.sort_by_key(|t| t.elapsed);
    let middle = plain.swap_remove(plain.len() / 2);
    let plain_step = middle.elapsed;
    let interval = interval as f64;
    let per_step = (plain_step.as_secs_f64() * (interval - 1.0) + r1_step.as_secs_f64()) / interval;
    Ok(TrainingBench {
        name: config.name.clone(),
        batch_size,
        plain_step,
        r1_step,
        sec_per_kimg: per_step * 1000.0 / (batch_size * ranks) as f64,
        generator_half: Duration::from_secs_f64(generator_half),
        discriminator_half: Duration::from_secs_f64(discriminator_half),
        peak_memory: peak_resident_memory(),
        geometry: GeometryBackend::resolve(config.generator.geometry_backend, device),
        ranks,
        overlap,
        stages: middle.stages,
        posing_ahead: middle.posing_ahead,
    })
}

/// One timed step.
struct StepTiming {
    elapsed: Duration,
    /// The generator's and the discriminator's halves, seconds.
    split: (f64, f64),
    stages: StageTimes,
    posing_ahead: Duration,
}

/// Peak resident memory of this process from `/proc/self/status` (Linux only).
pub fn peak_resident_memory() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

/// The rows as an aligned table.
pub fn training_table(rows: &[TrainingBench]) -> String {
    use std::fmt::Write;
    let mut out = format!(
        "{:<10} {:<8} {:<7} {:>6} {:>12} {:>8} {:>8} {:>12} {:>12} {:>10}\n",
        "config",
        "geometry",
        "overlap",
        "batch",
        "step s",
        "G s",
        "D s",
        "R1 step s",
        "sec/kimg",
        "peak RSS"
    );
    for r in rows {
        let memory = r.peak_memory.map_or("-".to_string(), |b| {
            format!("{:.1} GiB", b as f64 / (1u64 << 30) as f64)
        });
        let _ = writeln!(
            out,
            "{:<10} {:<8} {:<7} {:>6} {:>12.3} {:>8.3} {:>8.3} {:>12.3} {:>12.0} {:>10}",
            r.name,
            r.geometry.name(),
            overlap_name(r.overlap),
            r.batch_size,
            r.plain_step.as_secs_f64(),
            r.generator_half.as_secs_f64(),
            r.discriminator_half.as_secs_f64(),
            r.r1_step.as_secs_f64(),
            r.sec_per_kimg,
            memory
        );
    }
    out
}

fn overlap_name(overlap: bool) -> &'static str {
    if overlap {
        "ahead"
    } else {
        "inline"
    }
}

/// The timeline of each row's median step (seconds, the step's own thread): its
/// generator stages, `rest` for everything else (the losses, the backward passes, the
/// discriminators, Adam, the EMA), and `ahead` for the posing done on the posing thread
/// during the step before, off the step's path. With the overlap, `posing` is what the
/// step still waited for its bodies.
pub fn training_stages_table(rows: &[TrainingBench]) -> String {
    use std::fmt::Write;
    let mut out = format!("{:<10} {:<8} {:<7}", "config", "geometry", "overlap");
    for s in Stage::ALL {
        let _ = write!(out, " {:>8}", s.label());
    }
    let _ = writeln!(out, " {:>8} {:>8} {:>8}", "rest", "step", "ahead");
    for r in rows {
        let _ = write!(
            out,
            "{:<10} {:<8} {:<7}",
            r.name,
            r.geometry.name(),
            overlap_name(r.overlap)
        );
        for s in Stage::ALL {
            let _ = write!(out, " {:>8.3}", r.stages.get(s).as_secs_f64());
        }
        let rest = r.plain_step.saturating_sub(r.stages.total());
        let _ = writeln!(
            out,
            " {:>8.3} {:>8.3} {:>8.3}",
            rest.as_secs_f64(),
            r.plain_step.as_secs_f64(),
            r.posing_ahead.as_secs_f64()
        );
    }
    out
}

/// One row of `bench training --nproc`: what a data-parallel run of `ranks` ranks
/// measured (rank 0's clock), passed from the workers to the launcher as JSON.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct ScalingRow {
    pub ranks: usize,
    pub batch_per_rank: usize,
    pub step_seconds: f64,
    pub sec_per_kimg: f64,
}

impl From<&TrainingBench> for ScalingRow {
    fn from(b: &TrainingBench) -> Self {
        ScalingRow {
            ranks: b.ranks,
            batch_per_rank: b.batch_size,
            step_seconds: b.plain_step.as_secs_f64(),
            sec_per_kimg: b.sec_per_kimg,
        }
    }
}

/// Scaling efficiency of `row` against one process at the same batch per rank: its
/// throughput over `ranks` times the single process's (1 is perfect scaling).
pub fn scaling_efficiency(alone: &ScalingRow, row: &ScalingRow) -> f64 {
    alone.sec_per_kimg / (row.sec_per_kimg * row.ranks as f64)
}

/// The rows as a table, efficiency against the first (one process).
pub fn scaling_table(rows: &[ScalingRow]) -> String {
    use std::fmt::Write;
    let mut out = format!(
        "{:>6} {:>10} {:>12} {:>10} {:>12} {:>11}\n",
        "ranks", "batch/rank", "global batch", "step s", "sec/kimg", "efficiency"
    );
    for r in rows {
        let _ = writeln!(
            out,
            "{:>6} {:>10} {:>12} {:>10.3} {:>12.1} {:>10.0}%",
            r.ranks,
            r.batch_per_rank,
            r.ranks * r.batch_per_rank,
            r.step_seconds,
            r.sec_per_kimg,
            100.0 * scaling_efficiency(&rows[0], r)
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn efficiency_is_throughput_over_ranks_times_one_process() {
        let row = |ranks, sec_per_kimg| ScalingRow {
            ranks,
            batch_per_rank: 2,
            step_seconds: 1.0,
            sec_per_kimg,
        };
        // Two ranks taking the same step time: twice the images, half the sec/kimg.
        assert!((scaling_efficiency(&row(1, 100.0), &row(2, 50.0)) - 1.0).abs() < 1e-12);
        // Two ranks no faster than one in all: 50 %.
        assert!((scaling_efficiency(&row(1, 100.0), &row(2, 100.0)) - 0.5).abs() < 1e-12);
        assert!(scaling_table(&[row(1, 100.0), row(2, 75.0)]).contains("67%"));
    }
}
