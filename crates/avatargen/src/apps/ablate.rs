//! `avatargen ablate`: the paper's ablations (Tables 3a–3f and the prior-loss study of
//! sec. 4.3) trained from one seed with equal budgets, evaluated with the same metrics,
//! and tabulated in the paper's layout with the paper's own figures beside ours.
//!
//! Each variant trains in its own folder under `--out`; a variant whose checkpoint has
//! reached the budget is not trained again and one whose report exists is not evaluated
//! again, so an interrupted sweep continues where it stopped.

use crate::config::{BodySdfGuidance, Config, GeometryMode, PriorSpace};
use crate::data::{Dataset, OpenOptions};
use crate::evaluation::cache::{default_cache_dir, FeatureCache};
use crate::evaluation::{EvaluationOptions, EvaluationReport, Metric};
use crate::io::atomic::write_atomic;
use crate::model::LoadedGenerator;
use crate::training::{self, TrainOptions, CHECKPOINT_FILE};
use anyhow::{bail, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::{Path, PathBuf};
use tch::Device;

/// One trained variant: a change to the base config.
pub struct Variant {
    /// Folder and command-line name.
    pub name: &'static str,
    pub describe: &'static str,
    pub apply: fn(&mut Config),
}

/// One row of a paper table: its label, the variant that gives it, and the paper's
/// FID, FaceFID and Depth for it (DeepFashion, 512²).
pub struct Row {
    pub label: &'static str,
    pub variant: &'static str,
    pub paper: [f64; 3],
}

/// One of the paper's ablation tables.
pub struct Table {
    pub title: &'static str,
    pub rows: Vec<Row>,
}

/// The variant every table compares against: the base config unchanged.
pub const BASE: &str = "base";

pub fn variants() -> Vec<Variant> {
    vec![
        Variant { name: BASE, describe: "the config as given (SDF, body SDF in observation space, residual, prior, IS+RD, face discriminator)", apply: |_| {} },
        Variant { name: "density", describe: "density field instead of SDF", apply: |c| c.generator.geometry = GeometryMode::Density },
        Variant { name: "is_only", describe: "inverse skinning only, no residual deformation", apply: |c| c.generator.residual_deformation = false },
        Variant { name: "rd_only", describe: "residual deformation only (root transform undone, no skinning)", apply: |c| c.generator.inverse_skinning = false },
        Variant { name: "no_face_disc", describe: "no face discriminator", apply: |c| c.train.face_discriminator = false },
        Variant { name: "sdf_unguided", describe: "no body SDF guidance: d from the tri-plane alone", apply: |c| c.generator.body_sdf_guidance = BodySdfGuidance::Off },
        Variant {
            name: "sdf_canonical",
            describe: "body SDF queried in canonical space (guidance and prior)",
            apply: |c| {
                c.generator.body_sdf_guidance = BodySdfGuidance::Canonical;
                c.loss.prior_space = PriorSpace::Canonical;
            },
        },
        Variant { name: "sdf_raw", describe: "raw SDF d = MLP(F, d_o) instead of d_o + Δd", apply: |c| c.generator.sdf_residual = false },
        Variant { name: "no_prior", describe: "no geometric prior loss", apply: |c| c.loss.body_sdf_prior = false },
        Variant { name: "steps_12", describe: "12 samples per ray", apply: |c| c.generator.samples_per_ray = 12 },
        Variant { name: "steps_48", describe: "48 samples per ray", apply: |c| c.generator.samples_per_ray = 48 },
        Variant { name: "knn_4", describe: "4 nearest vertices' skinning weights", apply: |c| c.generator.knn_k = 4 },
    ]
}

/// The paper's tables, with `base_steps` (the base config's samples per ray) deciding
/// which ray-steps row the base variant fills.
pub fn tables(base_steps: usize) -> Vec<Table> {
    let ours = [6.54, 8.74, 0.576];
    let row = |label, variant, paper| Row {
        label,
        variant,
        paper,
    };
    let steps_paper = |n: usize| match n {
        12 => [7.76, 12.44, 0.656],
        24 => [7.59, 12.02, 0.636],
        36 => [7.07, 11.30, 0.626],
        _ => ours,
    };
    let mut steps = vec![row("12", "steps_12", steps_paper(12))];
    let base_label: &'static str = match base_steps {
        12 => "12 (base)",
        24 => "24 (base)",
        36 => "36 (base)",
        48 => "48 (base)",
        _ => "base",
    };
    steps.push(row(base_label, BASE, steps_paper(base_steps)));
    if base_steps != 48 {
        steps.push(row("48", "steps_48", ours));
    }
    steps.sort_by_key(|r| {
        r.label
            .split(' ')
            .next()
            .and_then(|n| n.parse::<usize>().ok())
    });
    vec![
        Table {
            title: "Geo.",
            rows: vec![
                row("Density", "density", [7.87, 11.21, 0.652]),
                row("SDF", BASE, ours),
            ],
        },
        Table {
            title: "Deform.",
            rows: vec![
                row("IS", "is_only", [7.89, 12.90, 0.752]),
                row("RD", "rd_only", [f64::NAN; 3]),
                row("IS+RD", BASE, ours),
            ],
        },
        Table {
            title: "Face Disc.",
            rows: vec![
                row("w/o", "no_face_disc", [6.02, 12.31, 0.604]),
                row("w/", BASE, ours),
            ],
        },
        Table {
            title: "SDF Scheme",
            rows: vec![
                row("W/o", "sdf_unguided", [7.16, 10.63, 0.689]),
                row("Can.", "sdf_canonical", [7.09, 9.27, 0.592]),
                row("Obs.+raw", "sdf_raw", [7.03, 10.23, 0.602]),
                row("Obs.", BASE, ours),
            ],
        },
        Table {
            title: "Prior loss",
            rows: vec![
                row("w/o", "no_prior", [7.20, 10.29, 0.645]),
                row("w/", BASE, ours),
            ],
        },
        Table {
            title: "Ray Steps",
            rows: steps,
        },
        Table {
            title: "KNN",
            rows: vec![row("1", BASE, ours), row("4", "knn_4", [6.17, 8.88, 0.575])],
        },
    ]
}

pub struct AblateRequest {
    pub data: PathBuf,
    pub config: Config,
    pub kimg: f64,
    pub out: PathBuf,
    pub seed: u64,
    /// Variant names to run (default all).
    pub only: Option<Vec<String>>,
    pub metrics: Vec<Metric>,
    /// Generated images per evaluation.
    pub num: usize,
    pub inception: Option<PathBuf>,
    pub depth_model: Option<PathBuf>,
    pub device: Device,
    pub progress: bool,
}

/// One variant's outcome.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct VariantResult {
    pub variant: String,
    pub kimg: f64,
    pub train_seconds: f64,
    pub report: EvaluationReport,
}

const REPORT_FILE: &str = "evaluation.json";

/// Trains and evaluates the requested variants, then writes `ablation.md`,
/// `ablation.html` and `ablation.json` into `out`.
pub fn run(request: &AblateRequest) -> Result<Vec<VariantResult>> {
    let all = variants();
    let chosen: Vec<&Variant> = match &request.only {
        None => all.iter().collect(),
        Some(names) => names
            .iter()
            .map(|n| {
                all.iter().find(|v| v.name == n).with_context(|| {
                    let known: Vec<_> = all.iter().map(|v| v.name).collect();
                    format!(
                        "--variants: unknown variant `{n}` (known: {})",
                        known.join(", ")
                    )
                })
            })
            .collect::<Result<_>>()?,
    };
    if request.kimg <= 0.0 || !request.kimg.is_finite() {
        bail!("--kimg must be a positive number of thousands of images");
    }
    std::fs::create_dir_all(&request.out)
        .with_context(|| format!("cannot create {}", request.out.display()))?;
    let dataset = Dataset::open(&request.data, &OpenOptions::default())?;
    let networks = super::evaluate::load_networks(
        &request.metrics,
        request.inception.as_deref(),
        None,
        request.depth_model.as_deref(),
        request.device,
    )?;
    let bar = if request.progress {
        ProgressBar::new(chosen.len() as u64)
    } else {
        ProgressBar::hidden()
    };
    bar.set_style(ProgressStyle::with_template(
        "ablate {bar:20} {pos}/{len} {msg} [{elapsed}<{eta}]",
    )?);
    let mut options = EvaluationOptions::new(request.metrics.clone(), request.num);
    options.seed = request.seed;
    options.cache = Some(FeatureCache::new(default_cache_dir()));
    let mut reals = std::collections::BTreeMap::new();
    let mut results = Vec::new();
    for variant in chosen {
        bar.set_message(format!("{}: training", variant.name));
        let dir = request.out.join(variant.name);
        let report_path = dir.join(REPORT_FILE);
        if let Some(done) = read_result(&report_path, request.kimg) {
            results.push(done);
            bar.inc(1);
            continue;
        }
        let mut config = request.config.clone();
        (variant.apply)(&mut config);
        config
            .validate()
            .map_err(|e| anyhow::anyhow!("variant {}: {e}", variant.name))?;
        let checkpoint = dir.join(CHECKPOINT_FILE);
        let started = std::time::Instant::now();
        let seen = super::evaluate::checkpoint_kimg(&checkpoint)
            .ok()
            .flatten()
            .unwrap_or(0.0);
        if seen < request.kimg {
            training::run(&TrainOptions {
                batch: None,
                world: None,
                overlap: true,
                data: request.data.clone(),
                out: dir.clone(),
                config,
                kimg: request.kimg,
                minutes: None,
                resume: checkpoint.is_file(),
                seed: request.seed,
                device: request.device,
                progress: false,
                evaluation: None,
            })?;
        }
        let train_seconds = started.elapsed().as_secs_f64();
        bar.set_message(format!("{}: evaluating", variant.name));
        let model = LoadedGenerator::load(&checkpoint, request.device)?;
        let report = super::evaluate::evaluate_sharing_reals(
            &model,
            &dataset,
            &networks,
            &options,
            &mut reals,
            &ProgressBar::hidden(),
        )?;
        let result = VariantResult {
            variant: variant.name.into(),
            kimg: super::evaluate::checkpoint_kimg(&checkpoint)?.unwrap_or(request.kimg),
            train_seconds,
            report,
        };
        write_atomic(
            &report_path,
            serde_json::to_string_pretty(&result)?.as_bytes(),
        )?;
        results.push(result);
        bar.inc(1);
    }
    bar.finish_and_clear();
    let base_steps = request.config.generator.samples_per_ray;
    write_atomic(
        &request.out.join("ablation.json"),
        serde_json::to_string_pretty(&results)?.as_bytes(),
    )?;
    write_atomic(
        &request.out.join("ablation.md"),
        markdown(&results, &request.metrics, base_steps).as_bytes(),
    )?;
    write_atomic(
        &request.out.join("ablation.html"),
        html(&results, &request.metrics, base_steps).as_bytes(),
    )?;
    Ok(results)
}

/// A finished variant's result, if its report is there and reached the budget.
fn read_result(path: &Path, kimg: f64) -> Option<VariantResult> {
    let text = std::fs::read_to_string(path).ok()?;
    let result: VariantResult = serde_json::from_str(&text).ok()?;
    (result.kimg >= kimg - 1e-9).then_some(result)
}

/// Column headings of our metrics, readable.
fn heading(metric: Metric) -> &'static str {
    match metric {
        Metric::Fid => "FID",
        Metric::Kid => "KID",
        Metric::FaceFid => "FaceFID",
        Metric::FdVgg16 => "FD-VGG16",
        Metric::KidVgg16 => "KID-VGG16",
        Metric::FaceFdVgg16 => "FaceFD-VGG16",
        Metric::FdVgg16Raw => "FD-VGG16 (raw)",
        Metric::Depth => "Depth",
        Metric::DepthBody => "Depth (body)",
        Metric::Iou => "IoU",
        Metric::Pck => "PCK",
    }
}

fn cells(results: &[VariantResult], variant: &str, metrics: &[Metric]) -> Vec<String> {
    let found = results.iter().find(|r| r.variant == variant);
    metrics
        .iter()
        .map(|m| match found.and_then(|r| r.report.value(*m)) {
            Some(v) if v.abs() < 0.1 => format!("{v:.4}"),
            Some(v) => format!("{v:.3}"),
            None => "–".into(),
        })
        .collect()
}

fn paper_cells(paper: &[f64; 3]) -> Vec<String> {
    paper
        .iter()
        .map(|v| {
            if v.is_nan() {
                "–".to_string()
            } else {
                format!("{v}")
            }
        })
        .collect()
}

/// The tables in Markdown: ours, then the paper's (DeepFashion 512²) for reference.
pub fn markdown(results: &[VariantResult], metrics: &[Metric], base_steps: usize) -> String {
    let mut s = String::new();
    for table in tables(base_steps) {
        s += &format!("### {}\n\n| {} |", table.title, table.title);
        for m in metrics {
            s += &format!(" {} |", heading(*m));
        }
        s += " paper FID | paper FaceFID | paper Depth |\n|---|";
        s += &"---:|".repeat(metrics.len() + 3);
        s += "\n";
        for row in &table.rows {
            s += &format!("| {} |", row.label);
            for c in cells(results, row.variant, metrics)
                .into_iter()
                .chain(paper_cells(&row.paper))
            {
                s += &format!(" {c} |");
            }
            s += "\n";
        }
        s += "\n";
    }
    s
}

pub fn html(results: &[VariantResult], metrics: &[Metric], base_steps: usize) -> String {
    let mut s = String::from(
        "<!doctype html><html><head><meta charset=\"utf-8\"><title>avatargen ablations</title><style>body{font-family:sans-serif;max-width:1100px;margin:auto}table{border-collapse:collapse;margin:8px 16px 16px 0;display:inline-table}td,th{padding:2px 8px;border-bottom:1px solid #ddd;text-align:right}td:first-child,th:first-child{text-align:left}.paper{color:#888}</style></head><body><h1>Ablations</h1>",
    );
    for table in tables(base_steps) {
        s += &format!(
            "<table><caption>{}</caption><tr><th>{}</th>",
            table.title, table.title
        );
        for m in metrics {
            s += &format!("<th>{}</th>", heading(*m));
        }
        s += "<th class=\"paper\">paper FID</th><th class=\"paper\">FaceFID</th><th class=\"paper\">Depth</th></tr>";
        for row in &table.rows {
            s += &format!("<tr><td>{}</td>", row.label);
            for c in cells(results, row.variant, metrics) {
                s += &format!("<td>{c}</td>");
            }
            for c in paper_cells(&row.paper) {
                s += &format!("<td class=\"paper\">{c}</td>");
            }
            s += "</tr>";
        }
        s += "</table>";
    }
    s + "</body></html>\n"
}
