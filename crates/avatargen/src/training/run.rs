//! `avatargen train`: the loop. It only schedules: batches from the loader, one
//! [`Trainer::train_step`] each, the metrics log, snapshots and checkpoints every
//! `snapshot_kimg`, and the stop by images or wall time. A resumed run starts the
//! loader's seeded stream at its step, so it sees the very batches the continuous run
//! would.

use super::distributed::{DataParallel, ProcessGroup, Rendezvous};
use super::snapshot::{write_snapshot, SnapshotInputs};
use super::trainer::Trainer;
use crate::config::Config;
use crate::data::background::border_colour;
use crate::data::{BatchLoader, Dataset, LoaderOptions, OpenOptions};
use crate::evaluation::metrics::{evaluate_generator_against, real_features, RealFeatures};
use crate::evaluation::{EvaluationOptions, EvaluationReport, Metric, Networks};
use crate::io::atomic::append_json_line;
use anyhow::{Context, Result};
use avatargen_geometry::number::compact;
use indicatif::{ProgressBar, ProgressStyle};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;
use tch::Device;

/// The run folder's best checkpoint by the first snapshot metric: a whole checkpoint
/// (it generates, evaluates and resumes like `checkpoint.safetensors`), whose metadata
/// says which metric chose it and its value there.
pub const BEST_CHECKPOINT_FILE: &str = "best.safetensors";
pub const BEST_METRIC_KEY: &str = "best_metric";
pub const BEST_VALUE_KEY: &str = "best_value";

/// Images whose borders give the background colour of a fresh run.
const BACKGROUND_SAMPLE: usize = 64;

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
    /// Stop after this much training time, if given (snapshot evaluations not counted).
    pub minutes: Option<f64>,
    pub resume: bool,
    pub seed: u64,
    pub device: Device,
    pub progress: bool,
    /// Metrics computed at every snapshot and appended to the metrics log.
    pub evaluation: Option<TrainEvaluation>,
    /// The global batch (`--batch`), split evenly over the ranks; None: the config's.
    pub batch: Option<usize>,
    /// This process's place in data-parallel training (torchrun's environment); None or
    /// a world of 1: alone.
    pub world: Option<Rendezvous>,
    /// Pose each next batch's bodies on another thread while the step before it runs
    /// ([`super::prefetch`]; the same results, sooner); false: each step poses its own.
    pub overlap: bool,
}

/// `avatargen train --metrics`: what to compute at each snapshot, on how many images.
#[derive(Debug, Clone)]
pub struct TrainEvaluation {
    pub metrics: Vec<Metric>,
    /// Generated images per snapshot.
    pub num: usize,
    /// Real images (the dataset's first), computed once per run.
    pub num_real: usize,
    pub inception: Option<PathBuf>,
    pub vgg16: Option<PathBuf>,
    pub depth_model: Option<PathBuf>,
}

/// One line of the metrics log written at a snapshot (the step lines carry `step`).
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct SnapshotEvaluation {
    pub kimg: f64,
    pub evaluation: std::collections::BTreeMap<String, f64>,
    pub seconds: f64,
}

/// The value of the run folder `out`'s [`BEST_CHECKPOINT_FILE`] if `metric` chose it and
/// it is from at most `images_seen` images: what a run resumed there compares with.
/// None when there is none, it is unreadable, another metric chose it (a run resumed with
/// other `--metrics`), or it is from past `images_seen` (a run restarted from an earlier
/// checkpoint retraces that stretch).
pub fn kept_best(out: &Path, metric: Metric, images_seen: u64) -> Option<f64> {
    let path = out.join(BEST_CHECKPOINT_FILE);
    let metadata = crate::training::checkpoint::read_metadata(&path).ok()?;
    let seen = super::trainer::TrainingCounters::parse(&metadata, &path)
        .ok()?
        .images_seen;
    let chosen_by = metadata.get(BEST_METRIC_KEY)?;
    let value: f64 = metadata.get(BEST_VALUE_KEY)?.parse().ok()?;
    (chosen_by == metric.name() && seen <= images_seen && value.is_finite()).then_some(value)
}

/// Keeps [`BEST_CHECKPOINT_FILE`]: a GAN's curve can turn up late (docs/evaluation.md,
/// "Past 16 kimg"), so the last checkpoint of a long run need not be its best.
struct BestKeeper {
    metric: Metric,
    path: PathBuf,
    /// The kept checkpoint's value; None: nothing kept that this run can compare with.
    value: Option<f64>,
}

impl BestKeeper {
    /// Takes up the run folder's [`kept_best`]; without one, the next snapshot replaces
    /// whatever is there.
    fn new(out: &Path, metric: Metric, images_seen: u64) -> Self {
        BestKeeper {
            metric,
            path: out.join(BEST_CHECKPOINT_FILE),
            value: kept_best(out, metric, images_seen),
        }
    }

    /// Whether `value` beats the kept one (strictly: of equal scores the earlier stays).
    fn beaten_by(&self, value: f64) -> bool {
        value.is_finite()
            && self.value.is_none_or(|best| {
                if self.metric.higher_is_better() {
                    value > best
                } else {
                    value < best
                }
            })
    }

    /// Writes the trainer as the best checkpoint if its snapshot's figure beats the kept
    /// one.
    fn offer(&mut self, trainer: &Trainer, line: &SnapshotEvaluation, data: &Path) -> Result<()> {
        let Some(&value) = line.evaluation.get(self.metric.name()) else {
            return Ok(());
        };
        if !self.beaten_by(value) {
            return Ok(());
        }
        trainer.save_with(
            &self.path,
            data,
            &[
                (BEST_METRIC_KEY, self.metric.name().to_string()),
                (BEST_VALUE_KEY, value.to_string()),
            ],
        )?;
        tracing::info!(
            "{}: {} {} at {} kimg",
            self.path.display(),
            self.metric.name(),
            compact(value),
            compact(line.kimg)
        );
        self.value = Some(value);
        Ok(())
    }
}

/// The networks, options and real features of a run's snapshot evaluations.
struct SnapshotEvaluator {
    networks: Networks,
    options: EvaluationOptions,
    real: RealFeatures,
}

impl SnapshotEvaluator {
    fn new(spec: &TrainEvaluation, trainer: &Trainer, dataset: &Dataset) -> Result<Self> {
        let networks = crate::apps::evaluate::load_networks(
            &spec.metrics,
            spec.inception.as_deref(),
            spec.vgg16.as_deref(),
            spec.depth_model.as_deref(),
            trainer.device,
        )?;
        let mut options = EvaluationOptions::new(spec.metrics.clone(), spec.num);
        options.num_real = Some(spec.num_real);
        options.cache = Some(crate::evaluation::cache::FeatureCache::new(
            crate::evaluation::cache::default_cache_dir(),
        ));
        options.raw_resolution = Some(trainer.neural_resolution());
        let resolution = trainer.config.generator.image_resolution as i64;
        let hidden = indicatif::ProgressBar::hidden();
        let real = real_features(
            dataset,
            &trainer.context,
            &networks,
            &options,
            resolution,
            &mut EvaluationReport::default(),
            &hidden,
        )?;
        Ok(SnapshotEvaluator {
            networks,
            options,
            real,
        })
    }

    fn evaluate(&mut self, trainer: &Trainer, dataset: &Dataset) -> Result<SnapshotEvaluation> {
        let started = Instant::now();
        self.options.neural_resolution = Some(trainer.neural_resolution());
        let raw_metric = self
            .options
            .metrics
            .iter()
            .any(|m| m.features().map(|f| f.1) == Some(crate::evaluation::metrics::Crop::Raw));
        if raw_metric && self.options.raw_resolution != self.options.neural_resolution {
            // The neural resolution grew: the reals of the raw-render metrics follow it.
            self.options.raw_resolution = self.options.neural_resolution;
            self.real = real_features(
                dataset,
                &trainer.context,
                &self.networks,
                &self.options,
                trainer.config.generator.image_resolution as i64,
                &mut EvaluationReport::default(),
                &indicatif::ProgressBar::hidden(),
            )?;
        }
        let report = evaluate_generator_against(
            &trainer.ema,
            &trainer.context,
            dataset,
            &self.networks,
            &self.options,
            &self.real,
            EvaluationReport::default(),
            &indicatif::ProgressBar::hidden(),
        )?;
        Ok(SnapshotEvaluation {
            kimg: trainer.images_seen as f64 / 1000.0,
            evaluation: report
                .values
                .into_iter()
                .map(|v| (v.metric, v.value))
                .collect(),
            seconds: started.elapsed().as_secs_f64(),
        })
    }
}

/// Runs `avatargen train`.
/// Moves the run folder `out` aside to the first free `out.old-N`, so a new run can start
/// there; returns where it went, or `None` when there was nothing to move.
pub fn move_run_aside(out: &Path) -> Result<Option<PathBuf>> {
    if !out.exists() {
        return Ok(None);
    }
    let name = out
        .file_name()
        .with_context(|| format!("{}: not a folder name", out.display()))?
        .to_string_lossy()
        .into_owned();
    let aside = (1..10_000)
        .map(|n| out.with_file_name(format!("{name}.old-{n}")))
        .find(|p| !p.exists())
        .with_context(|| format!("no free name to move {} aside", out.display()))?;
    std::fs::rename(out, &aside)
        .with_context(|| format!("cannot move {} to {}", out.display(), aside.display()))?;
    Ok(Some(aside))
}

/// Removes what killed writers left in a run folder: `.NAME.tmpPID` temporaries (a run
/// folder has one writer, so any there now is from a process that died); returns how
/// many.
pub fn remove_stale_temporaries(out: &Path) -> Result<usize> {
    let mut removed = 0;
    let Ok(entries) = std::fs::read_dir(out) else {
        return Ok(0);
    };
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        let stale = name.starts_with('.')
            && name
                .rsplit_once(".tmp")
                .is_some_and(|(_, pid)| !pid.is_empty() && pid.chars().all(|c| c.is_ascii_digit()));
        if stale && entry.file_type().is_ok_and(|t| t.is_file()) {
            std::fs::remove_file(entry.path())
                .with_context(|| format!("cannot remove {}", entry.path().display()))?;
            removed += 1;
        }
    }
    if removed > 0 {
        tracing::info!(
            "removed {removed} temporary file(s) a killed run left in {}",
            out.display()
        );
    }
    Ok(removed)
}

/// Rewrites the metrics log of a run resumed at `step` (`images_seen` images) so that it
/// holds what that checkpoint had seen, once: rows of later steps (written after the
/// checkpoint by a run that was then killed), evaluations past it, and a torn last line
/// go. Returns how many lines were dropped.
pub fn tidy_log_for_resume(path: &Path, step: u64, images_seen: u64) -> Result<usize> {
    let Ok(text) = std::fs::read_to_string(path) else {
        return Ok(0);
    };
    let mut kept = String::with_capacity(text.len());
    let mut dropped = 0;
    let mut seen_steps = std::collections::HashSet::new();
    for line in text.lines() {
        let keep = serde_json::from_str::<serde_json::Value>(line)
            .ok()
            .is_some_and(|row| match row.get("step").and_then(|s| s.as_u64()) {
                Some(s) => s <= step && seen_steps.insert(s),
                None => row
                    .get("kimg")
                    .and_then(|k| k.as_f64())
                    .is_some_and(|k| k * 1000.0 <= images_seen as f64 + 0.5),
            });
        if keep {
            kept.push_str(line);
            kept.push('\n');
        } else {
            dropped += 1;
        }
    }
    if dropped > 0 {
        crate::io::atomic::write_atomic(path, kept.as_bytes())?;
        tracing::info!(
            "dropped {dropped} line(s) of {} past the checkpoint",
            path.display()
        );
    }
    Ok(dropped)
}

pub fn run(options: &TrainOptions) -> Result<Trainer> {
    anyhow::ensure!(
        options.kimg.is_finite() && options.kimg > 0.0,
        "--kimg {} must be a positive number of thousands of images",
        compact(options.kimg)
    );
    if let Some(m) = options.minutes {
        anyhow::ensure!(
            m.is_finite() && m > 0.0,
            "--minutes {} must be a positive number",
            compact(m)
        );
    }
    let world = options.world.as_ref().filter(|w| w.world_size > 1);
    let world_size = world.map_or(1, |w| w.world_size);
    let rank = world.map_or(0, |w| w.rank);
    // Only rank 0 writes into the run folder; the others train beside it.
    let writer = rank == 0;
    if let Some(batch) = options.batch {
        check_global_batch(batch, world_size)?;
    }
    let checkpoint_path = options.out.join(CHECKPOINT_FILE);
    // A trained run is never replaced by starting over in its folder (rank 0 judges:
    // under `--fresh` it is the one that moves the old run aside).
    anyhow::ensure!(
        options.resume || !writer || !checkpoint_path.exists(),
        "{} already holds a run ({CHECKPOINT_FILE}): --resume continues it, --fresh moves it aside and starts a new one",
        options.out.display()
    );
    if writer {
        std::fs::create_dir_all(&options.out)
            .with_context(|| format!("cannot create {}", options.out.display()))?;
    }
    let dataset = Arc::new(Dataset::open(&options.data, &OpenOptions::default())?);
    let mut trainer = if options.resume {
        let trainer = Trainer::resume(&checkpoint_path, options.device)?;
        if let Some(batch) = options.batch {
            anyhow::ensure!(
                batch == trainer.config.train.batch_size,
                "--batch {batch} is not the global batch of the run in {} ({}): a resumed run keeps its global batch (on any number of ranks); leave --batch out to continue it",
                options.out.display(),
                trainer.config.train.batch_size
            );
        }
        trainer
    } else {
        let mut config = options.config.clone();
        if let Some(batch) = options.batch {
            config.train.batch_size = batch;
        }
        if config.train.background_from_data && config.generator.background_rgb.is_none() {
            config.generator.background_rgb = Some(border_colour(&dataset, BACKGROUND_SAMPLE)?);
        }
        Trainer::new(&config, options.seed, options.device)?
    };
    check_global_batch(trainer.config.train.batch_size, world_size)?;
    if let Some(w) = world {
        let group = ProcessGroup::new(options.device, w)?;
        trainer.join(DataParallel { group })?;
    }
    // The geometry backend is the machine's choice, not saved with the run.
    trainer.config.generator.geometry_backend = options.config.generator.geometry_backend;
    let labels = dataset.labels_digest();
    if let Some(saved) = &trainer.data_labels {
        anyhow::ensure!(
            *saved == labels,
            "{}: --data {} is not the dataset this run was trained on (its names and labels differ); resume with the run's own data, or start a new run",
            checkpoint_path.display(),
            options.data.display()
        );
    }
    trainer.data_labels = Some(labels);
    let config = trainer.config.clone();
    let loader_options = LoaderOptions {
        batch_size: config.train.batch_size / world_size,
        seed: trainer.seed,
        flip: config.train.flip,
        // The loader's stream is a function of its seed and position: starting at the
        // run's step puts a resumed run on the very batches the continuous run would
        // see, without reading the ones before (on any number of ranks: the stream's
        // batches are global ones).
        start_batch: trainer.step,
        rank,
        world_size,
        ..LoaderOptions::default()
    };
    let mut loader = BatchLoader::new(dataset.clone(), &loader_options)?;
    let target_images = (options.kimg * 1000.0) as u64;
    let bar = if options.progress && writer {
        ProgressBar::new(target_images)
    } else {
        ProgressBar::hidden()
    };
    bar.set_style(ProgressStyle::with_template(
        "train {bar:30} {pos}/{len} img {msg} [{elapsed}<{eta}]",
    )?);
    bar.set_position(trainer.images_seen.min(target_images));
    let metrics_path = options.out.join(METRICS_FILE);
    let mut metrics_file = if writer {
        remove_stale_temporaries(&options.out)?;
        if options.resume {
            tidy_log_for_resume(&metrics_path, trainer.step, trainer.images_seen)?;
        } else if metrics_path.exists() {
            // The log of a run that never wrote a checkpoint: kept beside, not appended to.
            let old = options.out.join(format!("{METRICS_FILE}.old"));
            std::fs::rename(&metrics_path, &old)
                .with_context(|| format!("cannot move {} aside", metrics_path.display()))?;
        }
        Some(
            std::fs::OpenOptions::new()
                .create(true)
                .append(true)
                .open(&metrics_path)
                .with_context(|| {
                    format!("cannot open {}", options.out.join(METRICS_FILE).display())
                })?,
        )
    } else {
        None
    };
    let started = Instant::now();
    // Time spent evaluating snapshots, which the --minutes budget leaves out.
    let evaluating = std::cell::Cell::new(std::time::Duration::ZERO);
    let snapshot_every = (config.train.snapshot_kimg * 1000.0).max(1.0) as u64;
    let mut next_snapshot = (trainer.images_seen / snapshot_every + 1) * snapshot_every;
    let fixed = SnapshotInputs::new(&dataset, 4);
    let mut evaluator = match (&options.evaluation, writer) {
        (Some(spec), true) => Some(SnapshotEvaluator::new(spec, &trainer, &dataset)?),
        _ => None,
    };
    // The best follows the snapshot evaluations, by their first metric.
    let mut best = evaluator
        .as_ref()
        .and_then(|e| e.options.metrics.first())
        .map(|&m| BestKeeper::new(&options.out, m, trainer.images_seen));
    if let (Some(e), Some(log), 0) = (
        evaluator.as_mut(),
        metrics_file.as_mut(),
        trainer.images_seen,
    ) {
        // The untrained generator's figures: where every curve starts.
        let line = e.evaluate(&trainer, &dataset)?;
        evaluating.set(evaluating.get() + std::time::Duration::from_secs_f64(line.seconds));
        append_json_line(log, &metrics_path, &line)?;
    }
    // The run's last snapshot is skipped when a periodic one fell on the same image.
    let mut last_snapshot = None;
    // Each returns its evaluation, if any, so that the best checkpoint can follow.
    let mut snapshot =
        |trainer: &Trainer, log: &mut std::fs::File| -> Result<Option<SnapshotEvaluation>> {
            if last_snapshot == Some(trainer.images_seen) {
                return Ok(None);
            }
            last_snapshot = Some(trainer.images_seen);
            write_snapshot(trainer, &fixed, &options.out)?;
            let Some(e) = evaluator.as_mut() else {
                return Ok(None);
            };
            let line = e.evaluate(trainer, &dataset)?;
            evaluating.set(evaluating.get() + std::time::Duration::from_secs_f64(line.seconds));
            append_json_line(log, &metrics_path, &line)?;
            Ok(Some(line))
        };
    // The checkpoint first: a best is never newer than the checkpoint a resume takes.
    let mut checkpoint = |trainer: &Trainer, evaluated: Option<SnapshotEvaluation>| -> Result<()> {
        trainer.save(&checkpoint_path, &options.data)?;
        match (evaluated, best.as_mut()) {
            (Some(line), Some(b)) => b.offer(trainer, &line, &options.data),
            _ => Ok(()),
        }
    };
    // One batch ahead of the step, so that its bodies are posed during the step before.
    let mut batch = loader.next_batch()?;
    if options.overlap {
        trainer.prefetch_bodies(&batch.bodies)?;
    }
    while trainer.images_seen < target_images {
        if let Some(m) = options.minutes {
            let out_of_time = started
                .elapsed()
                .saturating_sub(evaluating.get())
                .as_secs_f64()
                > m * 60.0;
            // Rank 0's clock decides, so that every rank stops at the same step.
            let out_of_time = match &trainer.data_parallel {
                Some(d) => d.decided_by_rank_zero(out_of_time)?,
                None => out_of_time,
            };
            if out_of_time {
                break;
            }
        }
        let step_started = Instant::now();
        let next = loader.next_batch()?;
        if options.overlap {
            trainer.prefetch_bodies(&next.bodies)?;
        }
        let current = std::mem::replace(&mut batch, next);
        let mut metrics = trainer.train_step(&current.images, &current.cameras, &current.bodies)?;
        metrics.sec_per_kimg =
            step_started.elapsed().as_secs_f64() * 1000.0 / config.train.batch_size as f64;
        let Some(log) = metrics_file.as_mut() else {
            continue;
        };
        append_json_line(log, &metrics_path, &metrics)?;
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
            let evaluated = snapshot(&trainer, log)?;
            checkpoint(&trainer, evaluated)?;
            next_snapshot += snapshot_every;
        }
    }
    bar.finish_and_clear();
    if let Some(log) = metrics_file.as_mut() {
        let evaluated = snapshot(&trainer, log)?;
        checkpoint(&trainer, evaluated)?;
    }
    if let Some(d) = &trainer.data_parallel {
        // The others wait for rank 0's last checkpoint, so that the job ends (and a
        // launcher reports success) only once it is written.
        d.group.barrier()?;
    }
    Ok(trainer)
}

/// The global batch must split evenly over the ranks.
pub fn check_global_batch(batch: usize, world_size: usize) -> Result<()> {
    anyhow::ensure!(
        batch >= 1 && batch.is_multiple_of(world_size),
        "--batch {batch} does not split evenly over {world_size} ranks: the global batch must be a positive multiple of the number of ranks (each rank takes --batch / ranks)"
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn keeper(metric: Metric, value: Option<f64>) -> BestKeeper {
        BestKeeper {
            metric,
            path: PathBuf::new(),
            value,
        }
    }

    #[test]
    fn the_best_is_the_lowest_distance_and_the_highest_overlap_strictly() {
        let fd = keeper(Metric::FdVgg16, Some(2.0));
        assert!(fd.beaten_by(1.9));
        assert!(!fd.beaten_by(2.0) && !fd.beaten_by(2.1) && !fd.beaten_by(f64::NAN));
        let iou = keeper(Metric::Iou, Some(0.5));
        assert!(iou.beaten_by(0.6));
        assert!(!iou.beaten_by(0.5) && !iou.beaten_by(0.4) && !iou.beaten_by(f64::INFINITY));
        let none = keeper(Metric::DepthBody, None);
        assert!(none.beaten_by(1e9) && !none.beaten_by(f64::NAN));
    }

    /// A figure in metrics.jsonl reads back as the one the best checkpoint keeps in its
    /// metadata: serde_json's default float parsing is off by one ulp for about one value
    /// in nine (0.09273563739855051 among them), its `float_roundtrip` feature is exact.
    #[test]
    fn a_logged_figure_reads_back_as_the_kept_one_bit_for_bit() {
        let mut values = vec![0.09273563739855051, 1.72, 1e-300, 0.1 + 0.2];
        let mut x: u64 = 0x9e37_79b9_7f4a_7c15;
        values.extend((0..2000).map(|_| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            (x >> 11) as f64 / (1u64 << 53) as f64 * 4.0
        }));
        for value in values {
            let line = SnapshotEvaluation {
                kimg: 0.016,
                evaluation: [("depth_body".to_string(), value)].into(),
                seconds: 0.5,
            };
            // Written as append_json_line writes it, read as read_evaluations reads it.
            let text = serde_json::to_vec(&line).unwrap();
            let parsed: serde_json::Value = serde_json::from_slice(&text).unwrap();
            let read: SnapshotEvaluation = serde_json::from_value(parsed).unwrap();
            let kept: f64 = value.to_string().parse().unwrap();
            assert_eq!(
                read.evaluation["depth_body"].to_bits(),
                kept.to_bits(),
                "{value}"
            );
        }
    }
}
