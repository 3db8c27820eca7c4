//! `avatargen eval`: the paper's metrics of a checkpoint on a dataset, or of one image
//! folder against another, with a JSON report.

use crate::data::{Dataset, OpenOptions};
use crate::evaluation::cache::{default_cache_dir, FeatureCache};
use crate::evaluation::depth::DepthEstimator;
use crate::evaluation::features::FeatureNetwork;
use crate::evaluation::kid::KidOptions;
use crate::evaluation::metrics::{
    evaluate_generator_against, real_features, Network, Networks, RealFeatures,
};
use crate::evaluation::{
    evaluate_folders, evaluate_generator, EvaluationOptions, EvaluationReport, Metric,
};
use crate::io::atomic::write_atomic;
use crate::model::{LoadedGenerator, Weights};
use anyhow::{ensure, Result};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;
use tch::Device;

/// What is evaluated.
pub enum Subject {
    /// A generator in memory (untrained weights, say) against the dataset whose labels
    /// condition it.
    Generator {
        model: Box<LoadedGenerator>,
        data: PathBuf,
    },
    /// Checkpoints against one dataset, each with the kimg it was written at; several
    /// of one run give a curve over training.
    Checkpoints {
        paths: Vec<PathBuf>,
        training_weights: bool,
        data: PathBuf,
    },
    /// Images against images.
    Folders { real: PathBuf, fake: PathBuf },
}

pub struct EvalRequest {
    pub subject: Subject,
    pub metrics: Vec<Metric>,
    pub num: usize,
    pub num_real: Option<usize>,
    pub seed: u64,
    pub batch: usize,
    /// TorchScript Inception-v3 (`inception-2015-12-05.pt`) for fid, kid, facefid.
    pub inception: Option<PathBuf>,
    /// VGG16 weights; default: those `make weights` converted.
    pub vgg16: Option<PathBuf>,
    /// TorchScript monocular depth network for the paper's Depth.
    pub depth_model: Option<PathBuf>,
    /// Where real features are cached; `None`: no cache.
    pub cache: Option<PathBuf>,
    /// JSON report, written through a temporary file.
    pub out: Option<PathBuf>,
    /// With several checkpoints: an SVG of each metric against kimg.
    pub curve: Option<PathBuf>,
    pub progress: bool,
    /// Synthesis noise of the generated images (fresh per image by default).
    pub noise: crate::stylegan::NoiseMode,
}

/// One checkpoint's figures.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct CheckpointEvaluation {
    pub checkpoint: PathBuf,
    /// Thousands of real images the run had seen when it wrote the checkpoint.
    pub kimg: Option<f64>,
    pub report: EvaluationReport,
}

/// What `avatargen eval` found: one report, or one per checkpoint.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
#[serde(untagged)]
pub enum EvalOutcome {
    One(EvaluationReport),
    Curve(Vec<CheckpointEvaluation>),
}

impl EvalOutcome {
    /// A printed table: the report's (one checkpoint's, with its stage times), or one
    /// row per checkpoint.
    pub fn table(&self) -> String {
        match self {
            EvalOutcome::One(report) => report.table(),
            EvalOutcome::Curve(rows) if rows.len() == 1 => rows[0].report.table(),
            EvalOutcome::Curve(rows) => {
                let Some(first) = rows.first() else {
                    return String::new();
                };
                let mut s = format!("{:>8}", "kimg");
                for v in &first.report.values {
                    s += &format!(" {:>14}", v.metric);
                }
                s += "  checkpoint\n";
                for row in rows {
                    s += &match row.kimg {
                        Some(k) => format!("{k:>8.1}"),
                        None => format!("{:>8}", "?"),
                    };
                    for v in &row.report.values {
                        s += &format!(" {:>14.5}", v.value);
                    }
                    s += &format!("  {}\n", row.checkpoint.display());
                }
                s
            }
        }
    }
}

/// The rows of saved evaluations: `avatargen eval` JSON reports of checkpoints, and
/// training logs (`metrics.jsonl`, whose snapshot lines hold `evaluation`).
pub fn read_evaluations(paths: &[PathBuf]) -> Result<Vec<CheckpointEvaluation>> {
    use anyhow::Context;
    let mut rows = Vec::new();
    for path in paths {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read {}", path.display()))?;
        if let Ok(EvalOutcome::Curve(list)) = serde_json::from_str::<EvalOutcome>(&text) {
            rows.extend(list);
            continue;
        }
        let mut found = false;
        for (n, line) in text.lines().enumerate() {
            let Ok(value) = serde_json::from_str::<serde_json::Value>(line) else {
                anyhow::bail!(
                    "{}:{}: neither an eval report nor a metrics log line",
                    path.display(),
                    n + 1
                );
            };
            if value.get("evaluation").is_none() {
                continue;
            }
            let line: crate::training::SnapshotEvaluation = serde_json::from_value(value)
                .with_context(|| {
                    format!("{}:{}: a malformed evaluation line", path.display(), n + 1)
                })?;
            found = true;
            rows.push(CheckpointEvaluation {
                checkpoint: path.clone(),
                kimg: Some(line.kimg),
                report: EvaluationReport {
                    values: line
                        .evaluation
                        .into_iter()
                        .map(|(metric, value)| crate::evaluation::metrics::MetricValue {
                            metric,
                            value,
                            generated: 0,
                            real: 0,
                            frechet: None,
                        })
                        .collect(),
                    timings: Vec::new(),
                },
            });
        }
        ensure!(
            found,
            "{}: holds no evaluations (train with --metrics, or run eval --out)",
            path.display()
        );
    }
    rows.sort_by(|a, b| {
        a.kimg
            .partial_cmp(&b.kimg)
            .unwrap_or(std::cmp::Ordering::Equal)
    });
    Ok(rows)
}

/// Thousands of images seen, from a training checkpoint's metadata.
pub fn checkpoint_kimg(path: &std::path::Path) -> Result<Option<f64>> {
    let metadata = crate::training::checkpoint::read_metadata(path)?;
    Ok(metadata
        .get("images_seen")
        .and_then(|v| v.parse::<u64>().ok())
        .map(|n| n as f64 / 1000.0))
}

/// An SVG with one chart per metric of `rows` against kimg.
pub fn curve_svg(rows: &[CheckpointEvaluation]) -> Result<String> {
    use crate::io::plot::{line_chart_svg, Series};
    let mut names: Vec<String> = Vec::new();
    for row in rows {
        for v in &row.report.values {
            if !names.contains(&v.metric) {
                names.push(v.metric.clone());
            }
        }
    }
    let mut charts = Vec::new();
    for name in &names {
        let points: Vec<(f64, f64)> = rows
            .iter()
            .filter_map(|r| {
                let v = r.report.values.iter().find(|v| &v.metric == name)?;
                Some((r.kimg?, v.value))
            })
            .collect();
        if points.is_empty() {
            continue;
        }
        charts.push(line_chart_svg(
            name,
            "kimg",
            &[Series { name: "", points }],
            420,
            260,
        )?);
    }
    Ok(stack_svgs(&charts, 420, 260))
}

/// Charts of one size side by side, two per row, as one SVG.
pub fn stack_svgs(charts: &[String], width: u32, height: u32) -> String {
    let columns = charts.len().clamp(1, 2) as u32;
    let rows = (charts.len() as u32).div_ceil(columns).max(1);
    let mut svg = format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{}\" height=\"{}\">",
        width * columns,
        height * rows
    );
    for (i, chart) in charts.iter().enumerate() {
        let (x, y) = ((i as u32 % columns) * width, (i as u32 / columns) * height);
        // Nested <svg> elements position each chart.
        svg += &chart.replacen("<svg ", &format!("<svg x=\"{x}\" y=\"{y}\" "), 1);
    }
    svg + "</svg>"
}

impl EvalRequest {
    pub fn default_cache() -> Option<PathBuf> {
        Some(default_cache_dir())
    }
}

/// Loads the networks `metrics` need and nothing else.
pub fn load_networks(
    metrics: &[Metric],
    inception: Option<&std::path::Path>,
    vgg16: Option<&std::path::Path>,
    depth_model: Option<&std::path::Path>,
    device: Device,
) -> Result<Networks> {
    let uses = |n: Network| metrics.iter().any(|m| m.features().map(|f| f.0) == Some(n));
    let mut networks = Networks::default();
    if uses(Network::Inception) {
        if let Some(path) = inception {
            networks.inception = Some(FeatureNetwork::torchscript(path, device)?);
        }
    }
    if uses(Network::Vgg16) {
        let path = match vgg16 {
            Some(p) => p.to_path_buf(),
            None => crate::perceptual::default_vgg16_weights()?,
        };
        networks.vgg16 = Some(FeatureNetwork::vgg16(&path, device)?);
    }
    if metrics.contains(&Metric::Pck) {
        networks.keypoints = Some(crate::keypoints::PoseLandmarker::load_default_without_mask()?);
    }
    if metrics.contains(&Metric::Depth) {
        if let Some(path) = depth_model {
            networks.depth = Some(DepthEstimator::load(path, device)?);
        }
    }
    networks.check(metrics)?;
    Ok(networks)
}

/// A progress bar for the evaluation stages, hidden when not wanted.
pub fn progress_bar(show: bool) -> Result<ProgressBar> {
    let bar = if show {
        ProgressBar::new(0)
    } else {
        ProgressBar::hidden()
    };
    bar.set_style(ProgressStyle::with_template(
        "eval {prefix} {msg:>16} {bar:30} {pos}/{len} [{elapsed}<{eta}]",
    )?);
    Ok(bar)
}

/// Evaluates one of several generators against one dataset, computing the real images'
/// features once per output resolution (`reals` keeps them between calls) instead of
/// digesting the dataset and reading the cache again for every generator.
pub fn evaluate_sharing_reals(
    model: &LoadedGenerator,
    dataset: &Dataset,
    networks: &Networks,
    options: &EvaluationOptions,
    reals: &mut std::collections::BTreeMap<(i64, i64), RealFeatures>,
    bar: &ProgressBar,
) -> Result<EvaluationReport> {
    let resolution = model.config().generator.image_resolution as i64;
    let options = &options.with_raw_resolution_of(&model.generator);
    let mut report = EvaluationReport::default();
    // Keyed by both resolutions the real images are resized to.
    let real = match reals.entry((resolution, options.raw_resolution.unwrap_or(0))) {
        std::collections::btree_map::Entry::Occupied(e) => e.into_mut(),
        std::collections::btree_map::Entry::Vacant(e) => e.insert(real_features(
            dataset,
            &model.context,
            networks,
            options,
            resolution,
            &mut report,
            bar,
        )?),
    };
    evaluate_generator_against(
        &model.generator,
        &model.context,
        dataset,
        networks,
        options,
        real,
        report,
        bar,
    )
}

/// Runs `avatargen eval`.
pub fn run(request: &EvalRequest) -> Result<EvalOutcome> {
    let device = match &request.subject {
        Subject::Generator { model, .. } => model.device(),
        _ => Device::cuda_if_available(),
    };
    let networks = load_networks(
        &request.metrics,
        request.inception.as_deref(),
        request.vgg16.as_deref(),
        request.depth_model.as_deref(),
        device,
    )?;
    let bar = progress_bar(request.progress)?;
    let kid = KidOptions {
        seed: request.seed,
        ..KidOptions::default()
    };
    let mut options = EvaluationOptions::new(request.metrics.clone(), request.num);
    options.num_real = request.num_real;
    options.seed = request.seed;
    options.noise = request.noise;
    options.batch = request.batch;
    options.kid = kid;
    options.cache = request.cache.clone().map(FeatureCache::new);
    let outcome = match &request.subject {
        Subject::Generator { model, data } => {
            let dataset = Dataset::open(data, &OpenOptions::default())?;
            EvalOutcome::One(evaluate_generator(
                &model.generator,
                &model.context,
                &dataset,
                &networks,
                &options,
                &bar,
            )?)
        }
        Subject::Checkpoints {
            paths,
            training_weights,
            data,
        } => {
            ensure!(!paths.is_empty(), "no checkpoint given");
            let dataset = Dataset::open(data, &OpenOptions::default())?;
            let mut rows = Vec::new();
            let mut reals = std::collections::BTreeMap::new();
            for path in paths {
                let kimg = checkpoint_kimg(path)?;
                let model = load_checkpoint(path, *training_weights, device)?;
                bar.set_prefix(
                    path.file_name()
                        .unwrap_or_default()
                        .to_string_lossy()
                        .to_string(),
                );
                let report = evaluate_sharing_reals(
                    &model, &dataset, &networks, &options, &mut reals, &bar,
                )?;
                rows.push(CheckpointEvaluation {
                    checkpoint: path.clone(),
                    kimg,
                    report,
                });
            }
            rows.sort_by(|a, b| {
                a.kimg
                    .partial_cmp(&b.kimg)
                    .unwrap_or(std::cmp::Ordering::Equal)
            });
            EvalOutcome::Curve(rows)
        }
        Subject::Folders { real, fake } => EvalOutcome::One(evaluate_folders(
            real,
            fake,
            &request.metrics,
            &networks,
            &kid,
            &bar,
        )?),
    };
    bar.finish_and_clear();
    if let Some(out) = &request.out {
        write_atomic(out, serde_json::to_string_pretty(&outcome)?.as_bytes())?;
    }
    if let (Some(path), EvalOutcome::Curve(rows)) = (&request.curve, &outcome) {
        write_atomic(path, curve_svg(rows)?.as_bytes())?;
    }
    Ok(outcome)
}

/// The generator of a checkpoint: its moving average, or the weights being trained.
pub fn load_checkpoint(
    path: &std::path::Path,
    training_weights: bool,
    device: Device,
) -> Result<LoadedGenerator> {
    ensure!(path.is_file(), "{}: no such checkpoint", path.display());
    let weights = if training_weights {
        Weights::Training
    } else {
        Weights::Average
    };
    LoadedGenerator::load_weights(path, weights, device)
}
