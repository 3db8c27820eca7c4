//! The paper's metrics of a generator on a dataset, on EG3D's protocol: every generated
//! image takes its conditioning camera and body from a label drawn from the dataset, the
//! moving-average generator renders it with no truncation, and its statistics are set
//! against those of the dataset's real images (cached, see [`super::cache`]).
//!
//! | name | what | needs |
//! |---|---|---|
//! | `fid`, `kid` | Fréchet / kernel distance in Inception-v3 features | `--inception` |
//! | `facefid` | FID of head crops (80² of 512², centred on the projected head joint) | `--inception` |
//! | `fd_vgg16`, `kid_vgg16`, `facefd_vgg16` | the same in VGG16 features, offline | `make weights` |
//! | `fd_vgg16_raw` | FD-VGG16 of the neural render's raw RGB (before super-resolution) against the real images resized to its resolution, as the dual discriminator sees them | `make weights` |
//! | `depth` | the paper's Depth: normalised MSE against a monocular estimate | `--depth-model` |
//! | `depth_body` | normalised MSE against the conditioning body's depth, in its mask | |
//! | `iou` | rendered mask (opacity > 0.5) against the body's silhouette | |
//! | `pck` | PCKh@0.5 of BlazePose's joints on the image against the body's projected joints | (committed) |

use super::cache::{dataset_digest, FeatureCache};
use super::depth::{normalised_depth_error, DepthEstimator};
use super::features::FeatureNetwork;
use super::frechet::{frechet_parts, FrechetParts, GaussianStatistics};
use super::kid::{kernel_inception_distance, KidOptions};
use crate::data::posed::{depth_and_silhouette, iou, pose_labels, PosedBody};
use crate::data::{Dataset, Label};
use crate::discriminator::face::{crop_resize, face_crop_size};
use crate::model::{BodyContext, CameraLabel, GenerateOptions, Generator, GeneratorInput};
use crate::stylegan::upfirdn::resize_bilinear_aa;
use crate::stylegan::NoiseMode;
use anyhow::{bail, ensure, Result};
use avatargen_body::skeleton::HEAD;
use avatargen_body::tensors::tensor_to_vec_f32;
use indicatif::ProgressBar;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::collections::BTreeMap;
use std::time::Instant;
use tch::{Device, Kind, Tensor};

/// Largest number of generated images one evaluation accepts (the paper's 50k, twice).
pub const MAX_IMAGES: usize = 100_000;

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Metric {
    Fid,
    Kid,
    FaceFid,
    FdVgg16,
    KidVgg16,
    FaceFdVgg16,
    FdVgg16Raw,
    Depth,
    DepthBody,
    Iou,
    Pck,
}

/// Which network and which crop a distribution metric reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Network {
    Inception,
    Vgg16,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Crop {
    Full,
    Face,
    /// The raw RGB of the neural render (before super-resolution); real images resized
    /// down to its resolution.
    Raw,
}

impl Metric {
    pub const ALL: [Metric; 11] = [
        Metric::Fid,
        Metric::Kid,
        Metric::FaceFid,
        Metric::FdVgg16,
        Metric::KidVgg16,
        Metric::FaceFdVgg16,
        Metric::FdVgg16Raw,
        Metric::Depth,
        Metric::DepthBody,
        Metric::Iou,
        Metric::Pck,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Metric::Fid => "fid",
            Metric::Kid => "kid",
            Metric::FaceFid => "facefid",
            Metric::FdVgg16 => "fd_vgg16",
            Metric::KidVgg16 => "kid_vgg16",
            Metric::FaceFdVgg16 => "facefd_vgg16",
            Metric::FdVgg16Raw => "fd_vgg16_raw",
            Metric::Depth => "depth",
            Metric::DepthBody => "depth_body",
            Metric::Iou => "iou",
            Metric::Pck => "pck",
        }
    }

    /// The feature set a distribution metric compares, `None` for the others.
    pub fn features(self) -> Option<(Network, Crop)> {
        match self {
            Metric::Fid | Metric::Kid => Some((Network::Inception, Crop::Full)),
            Metric::FaceFid => Some((Network::Inception, Crop::Face)),
            Metric::FdVgg16 | Metric::KidVgg16 => Some((Network::Vgg16, Crop::Full)),
            Metric::FaceFdVgg16 => Some((Network::Vgg16, Crop::Face)),
            Metric::FdVgg16Raw => Some((Network::Vgg16, Crop::Raw)),
            _ => None,
        }
    }

    /// Whether a larger value is the better one (the overlaps; the distances and errors
    /// are better small).
    pub fn higher_is_better(self) -> bool {
        matches!(self, Metric::Iou | Metric::Pck)
    }

    /// Whether it works on two image folders (no labels, no geometry).
    pub fn on_images_alone(self) -> bool {
        self.features()
            .map(|(_, crop)| crop == Crop::Full)
            .unwrap_or(false)
    }

    /// Parses a comma-separated list (`fid,kid,depth_body`), without repeats.
    pub fn parse_list(text: &str) -> Result<Vec<Metric>> {
        let mut out = Vec::new();
        for part in text.split(',').map(str::trim).filter(|p| !p.is_empty()) {
            let Some(m) = Metric::ALL.iter().find(|m| m.name() == part) else {
                let names: Vec<_> = Metric::ALL.iter().map(|m| m.name()).collect();
                bail!(
                    "--metrics: unknown metric `{part}` (known: {})",
                    names.join(", ")
                );
            };
            if !out.contains(m) {
                out.push(*m);
            }
        }
        ensure!(!out.is_empty(), "--metrics: no metric named");
        Ok(out)
    }
}

/// The networks an evaluation may use; each metric names the one it needs.
#[derive(Default)]
pub struct Networks {
    pub inception: Option<FeatureNetwork>,
    pub vgg16: Option<FeatureNetwork>,
    pub depth: Option<DepthEstimator>,
    /// BlazePose's landmark network, for `pck`.
    pub keypoints: Option<crate::keypoints::PoseLandmarker>,
}

impl Networks {
    fn features(&self, network: Network) -> Result<&FeatureNetwork> {
        match network {
            Network::Inception => self.inception.as_ref().ok_or_else(|| {
                anyhow::anyhow!(
                    "fid, kid and facefid need the Inception network: --inception FILE (see the README); fd_vgg16, kid_vgg16 and facefd_vgg16 need no download"
                )
            }),
            Network::Vgg16 => self
                .vgg16
                .as_ref()
                .ok_or_else(|| anyhow::anyhow!("the VGG16 weights are not loaded (run `make weights`)")),
        }
    }

    /// Fails, naming what is missing, unless every metric's network is there.
    pub fn check(&self, metrics: &[Metric]) -> Result<()> {
        for m in metrics {
            if let Some((network, _)) = m.features() {
                self.features(network)?;
            }
            if *m == Metric::Pck {
                ensure!(
                    self.keypoints.is_some(),
                    "pck needs the keypoint model (assets/keypoints/pose_landmark_full.onnx)"
                );
            }
            if *m == Metric::Depth {
                ensure!(
                    self.depth.is_some(),
                    "depth (the paper's protocol) needs a monocular depth network: --depth-model FILE; depth_body needs none"
                );
            }
        }
        Ok(())
    }
}

/// One metric's figure.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct MetricValue {
    pub metric: String,
    pub value: f64,
    /// Generated images it was computed on (those with a defined value for depth).
    pub generated: usize,
    /// Real images it was compared with (0 for the geometric metrics).
    pub real: usize,
    /// A Fréchet distance's two terms and the two sets' spreads (none for the others).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frechet: Option<FrechetParts>,
}

/// What an evaluation found, with where its time went.
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
pub struct EvaluationReport {
    pub values: Vec<MetricValue>,
    /// Seconds per stage (generation, each network's features, rasterising, ...), with
    /// the images each processed, to give costs per 1,000 images.
    pub timings: Vec<StageTime>,
}

#[derive(Debug, Clone, serde::Serialize, serde::Deserialize)]
pub struct StageTime {
    pub stage: String,
    pub seconds: f64,
    pub images: usize,
}

impl EvaluationReport {
    pub fn value(&self, metric: Metric) -> Option<f64> {
        self.values
            .iter()
            .find(|v| v.metric == metric.name())
            .map(|v| v.value)
    }

    /// A plain-text table: metric, value, images; then the cost of each stage.
    pub fn table(&self) -> String {
        let mut s = format!(
            "{:<14} {:>12} {:>10} {:>10}\n",
            "metric", "value", "generated", "real"
        );
        for v in &self.values {
            s += &format!(
                "{:<14} {:>12.5} {:>10} {:>10}\n",
                v.metric, v.value, v.generated, v.real
            );
            if let Some(p) = &v.frechet {
                s += &format!(
                    "  of which means {:.5}, covariances {:.5}; spread (trace) generated {:.5}, real {:.5}\n",
                    p.mean, p.covariance, p.spread, p.reference_spread
                );
            }
        }
        s += &format!(
            "\n{:<28} {:>10} {:>10} {:>14}\n",
            "stage", "seconds", "images", "s / 1k images"
        );
        for t in &self.timings {
            let per = t.seconds * 1000.0 / t.images.max(1) as f64;
            s += &format!(
                "{:<28} {:>10.2} {:>10} {:>14.1}\n",
                t.stage, t.seconds, t.images, per
            );
        }
        s
    }

    fn time(&mut self, stage: &str, seconds: f64, images: usize) {
        match self.timings.iter_mut().find(|t| t.stage == stage) {
            Some(t) => {
                t.seconds += seconds;
                t.images += images;
            }
            None => self.timings.push(StageTime {
                stage: stage.into(),
                seconds,
                images,
            }),
        }
    }
}

/// How [`evaluate_generator`] samples.
#[derive(Debug, Clone)]
pub struct EvaluationOptions {
    pub metrics: Vec<Metric>,
    /// Generated images.
    pub num: usize,
    /// Real images (the first ones of the dataset); `None`: all of them.
    pub num_real: Option<usize>,
    /// Seed of the label draws; the latents are seeds `seed * 1_000_003 + i`.
    pub seed: u64,
    pub batch: usize,
    pub cache: Option<FeatureCache>,
    pub kid: KidOptions,
    /// Neural rendering resolution; `None`: the config's final one. Training sets its
    /// current one while the resolution still grows.
    pub neural_resolution: Option<i64>,
    /// The resolution the real images are resized to for the raw-render metrics
    /// (`fd_vgg16_raw`): the neural rendering resolution the generated raw images have.
    pub raw_resolution: Option<i64>,
    /// The synthesis noise of generated images. `Random` (the default) draws fresh noise
    /// per image, as StyleGAN2-ADA's and EG3D's metrics do: with `Const` every image
    /// carries the same stored noise images, a pattern shared by all samples that the
    /// feature statistics count against the generator.
    pub noise: NoiseMode,
}

impl EvaluationOptions {
    pub fn new(metrics: Vec<Metric>, num: usize) -> Self {
        EvaluationOptions {
            metrics,
            num,
            num_real: None,
            seed: 0,
            batch: 8,
            cache: None,
            kid: KidOptions::default(),
            neural_resolution: None,
            raw_resolution: None,
            noise: NoiseMode::Random,
        }
    }
}

impl EvaluationOptions {
    /// These options with `raw_resolution` set, when unset, to the resolution
    /// `generator` renders at under them.
    pub fn with_raw_resolution_of(&self, generator: &Generator) -> Self {
        let mut o = self.clone();
        o.raw_resolution = o
            .raw_resolution
            .or(Some(o.neural_resolution.unwrap_or(
                generator.config.generator.neural_resolution_final as i64,
            )));
        o
    }
}

/// Feature sets under (network, crop).
type FeatureSets = BTreeMap<(Network, Crop), Vec<Tensor>>;

/// The real images' features (N, D) under each (network, crop) an evaluation reads.
pub type RealFeatures = BTreeMap<(Network, Crop), Tensor>;

/// The (network, crop) pairs `metrics` read, each once.
fn feature_sets_of(metrics: &[Metric]) -> Vec<(Network, Crop)> {
    let mut wanted: Vec<(Network, Crop)> = metrics.iter().filter_map(|m| m.features()).collect();
    wanted.sort();
    wanted.dedup();
    wanted
}

/// Head-crop centres (B, 2) in pixels of `resolution`: the head joint of each posed body
/// projected by its camera.
fn head_centres(bodies: &[PosedBody], labels: &[&Label], resolution: usize) -> Tensor {
    let mut centres = Vec::with_capacity(2 * bodies.len());
    for (body, label) in bodies.iter().zip(labels) {
        let (x, y) = label
            .camera()
            .project(body.joints[HEAD], resolution, resolution)
            .map(|(x, y, _)| (x, y))
            // Behind the camera: a crop of the centre, which reads background.
            .unwrap_or((resolution as f32 / 2.0, resolution as f32 / 2.0));
        centres.extend([x, y]);
    }
    Tensor::from_slice(&centres).view([bodies.len() as i64, 2])
}

/// One batch as the crops read it: the images (B, 3, R, R), the raw renders (for
/// `Crop::Raw`) and the face centres (for `Crop::Face`) where the crops need them.
struct CropInputs<'a> {
    images: &'a Tensor,
    raw: Option<&'a Tensor>,
    centres: Option<&'a Tensor>,
}

/// Features of the batch for every (network, crop) in `wanted`, appended.
fn add_features(
    sets: &mut FeatureSets,
    wanted: &[(Network, Crop)],
    networks: &Networks,
    inputs: CropInputs,
    report: &mut EvaluationReport,
    side: &str,
) -> Result<()> {
    let CropInputs {
        images,
        raw,
        centres,
    } = inputs;
    let r = images.size()[3];
    for &(network, crop) in wanted {
        let started = Instant::now();
        let input = match crop {
            Crop::Full => images.shallow_clone(),
            Crop::Face => {
                let c = face_crop_size(r);
                let centres = centres.expect("face crops need labels");
                crop_resize(images, centres, c, c)
            }
            Crop::Raw => raw
                .expect("raw-render features need raw images")
                .shallow_clone(),
        };
        let features = networks.features(network)?.features(&input)?;
        sets.entry((network, crop)).or_default().push(features);
        let stage = format!(
            "{side} {} {}",
            match network {
                Network::Inception => "inception",
                Network::Vgg16 => "vgg16",
            },
            match crop {
                Crop::Full => "features",
                Crop::Face => "face features",
                Crop::Raw => "raw features",
            }
        );
        report.time(
            &stage,
            started.elapsed().as_secs_f64(),
            images.size()[0] as usize,
        );
    }
    Ok(())
}

/// The dataset's images `indices` as (B, 3, R, R) in [−1, 1], resized to R.
fn real_batch(dataset: &Dataset, indices: &[usize], resolution: i64) -> Result<Tensor> {
    let mut reader = dataset.reader()?;
    let mut batch = Vec::with_capacity(indices.len());
    for &i in indices {
        batch.push(super::images::to_tensor(
            &dataset.read_image(&mut reader, i)?,
        ));
    }
    Ok(resize_bilinear_aa(&Tensor::cat(&batch, 0), resolution))
}

/// The real images' features of every (network, crop) `options.metrics` read, at the
/// generator's `resolution`: from the cache when it holds them, else computed (and
/// stored). Compute them once when evaluating many snapshots of one run.
pub fn real_features(
    dataset: &Dataset,
    context: &BodyContext,
    networks: &Networks,
    options: &EvaluationOptions,
    resolution: i64,
    report: &mut EvaluationReport,
    progress: &ProgressBar,
) -> Result<RealFeatures> {
    let wanted = feature_sets_of(&options.metrics);
    networks.check(&options.metrics)?;
    let count = options.num_real.unwrap_or(dataset.len()).min(dataset.len());
    ensure!(
        count >= 2,
        "{}: the metrics need at least two real images",
        dataset.path().display()
    );
    let mut found = BTreeMap::new();
    let mut missing = Vec::new();
    let digest = match &options.cache {
        Some(_) => Some(dataset_digest(dataset)?),
        None => None,
    };
    let raw_resolution = if wanted.iter().any(|(_, c)| *c == Crop::Raw) {
        Some(options.raw_resolution.ok_or_else(|| {
            anyhow::anyhow!("the raw-render metrics need the neural rendering resolution")
        })?)
    } else {
        None
    };
    let key = |network: Network, crop: Crop| -> Result<Vec<String>> {
        let fingerprint = match networks.features(network)? {
            FeatureNetwork::Vgg16(_) => "vgg16_lpips".to_string(),
            FeatureNetwork::TorchScript { path, .. } => super::cache::file_digest(path)?,
        };
        Ok(vec![
            digest.clone().unwrap_or_default(),
            fingerprint,
            format!("{network:?}/{crop:?}"),
            match crop {
                Crop::Raw => raw_resolution.unwrap_or(resolution).to_string(),
                _ => resolution.to_string(),
            },
            count.to_string(),
        ])
    };
    for &(network, crop) in &wanted {
        let parts = key(network, crop)?;
        let parts: Vec<&str> = parts.iter().map(String::as_str).collect();
        match options.cache.as_ref().and_then(|c| c.load(&parts)) {
            Some(features) if features.size()[0] == count as i64 => {
                found.insert((network, crop), features);
            }
            _ => missing.push((network, crop)),
        }
    }
    if missing.is_empty() {
        return Ok(found);
    }
    let model = context.model.to(Device::Cpu, Kind::Float);
    let mut sets = FeatureSets::new();
    progress.set_length(count as u64);
    progress.set_position(0);
    progress.set_message("real images");
    let indices: Vec<usize> = (0..count).collect();
    for chunk in indices.chunks(options.batch.max(1)) {
        let images = real_batch(dataset, chunk, resolution)?;
        let raw = raw_resolution.map(|r| resize_bilinear_aa(&images, r));
        let centres = if missing.iter().any(|(_, c)| *c == Crop::Face) {
            let labels: Vec<&Label> = chunk.iter().map(|&i| &dataset.entry(i).label).collect();
            let bodies = pose_labels(&model, &labels)?;
            Some(head_centres(&bodies, &labels, resolution as usize))
        } else {
            None
        };
        add_features(
            &mut sets,
            &missing,
            networks,
            CropInputs {
                images: &images,
                raw: raw.as_ref(),
                centres: centres.as_ref(),
            },
            report,
            "real",
        )?;
        progress.inc(chunk.len() as u64);
    }
    for (k, list) in sets {
        let features = Tensor::cat(&list, 0);
        if let Some(cache) = &options.cache {
            let parts = key(k.0, k.1)?;
            let parts: Vec<&str> = parts.iter().map(String::as_str).collect();
            cache.store(&parts, &features)?;
        }
        found.insert(k, features);
    }
    Ok(found)
}

/// PCKh@0.5 counts of one image: BlazePose's SMPL joints, found in the square that frames
/// the conditioning body's projected joints, against those joints. Every joint the map
/// covers counts, whatever BlazePose's visibility (no confidence filter, so an image
/// where the person is hard to find counts against the generator); an image whose body
/// is partly behind the camera counts nothing.
fn pose_accuracy(
    landmarker: &crate::keypoints::PoseLandmarker,
    picture: &crate::io::images::RgbImage,
    body: &PosedBody,
    label: &Label,
) -> Result<crate::keypoints::PckCounts> {
    use crate::keypoints::{
        joint_map::positions, pck, pckh_threshold_px, smpl_joints_from_landmarks,
        square_region_around,
    };
    let camera = label.camera();
    let mut reference = [[0.0f32; 2]; avatargen_body::skeleton::NUM_JOINTS];
    for (r, joint) in reference.iter_mut().zip(&body.joints) {
        match camera.project(*joint, picture.width, picture.height) {
            Some((x, y, _)) => *r = [x, y],
            None => return Ok(crate::keypoints::PckCounts::default()),
        }
    }
    let landmarks = landmarker.landmarks(picture, square_region_around(&reference))?;
    let detected = positions(&smpl_joints_from_landmarks(&landmarks), 0.0);
    Ok(pck(&detected, &reference, pckh_threshold_px(&reference)))
}

/// The distribution metric `metric` between generated and real features, with a
/// Fréchet distance's parts.
fn distribution_value(
    metric: Metric,
    generated: &Tensor,
    real: &Tensor,
    kid: &KidOptions,
) -> Result<(f64, Option<FrechetParts>)> {
    match metric {
        Metric::Kid | Metric::KidVgg16 => {
            Ok((kernel_inception_distance(generated, real, kid)?, None))
        }
        _ => {
            let parts = frechet_parts(
                &GaussianStatistics::fit(generated)?,
                &GaussianStatistics::fit(real)?,
            )?;
            Ok((parts.distance(), Some(parts)))
        }
    }
}

/// Evaluates `generator` (use the moving-average weights) against `dataset`.
pub fn evaluate_generator(
    generator: &Generator,
    context: &BodyContext,
    dataset: &Dataset,
    networks: &Networks,
    options: &EvaluationOptions,
    progress: &ProgressBar,
) -> Result<EvaluationReport> {
    let mut report = EvaluationReport::default();
    let resolution = generator.config.generator.image_resolution as i64;
    let options = &options.with_raw_resolution_of(generator);
    let real = real_features(
        dataset,
        context,
        networks,
        options,
        resolution,
        &mut report,
        progress,
    )?;
    evaluate_generator_against(
        generator, context, dataset, networks, options, &real, report, progress,
    )
}

/// As [`evaluate_generator`], with the real features given ([`real_features`]); the
/// stage times add to `report`'s.
#[allow(clippy::too_many_arguments)]
pub fn evaluate_generator_against(
    generator: &Generator,
    context: &BodyContext,
    dataset: &Dataset,
    networks: &Networks,
    options: &EvaluationOptions,
    real: &RealFeatures,
    mut report: EvaluationReport,
    progress: &ProgressBar,
) -> Result<EvaluationReport> {
    networks.check(&options.metrics)?;
    ensure!(options.num >= 2, "--num: at least two generated images");
    ensure!(
        options.num <= MAX_IMAGES,
        "--num {} is more than the {MAX_IMAGES} generated images an evaluation accepts",
        options.num
    );
    ensure!(
        !dataset.is_empty(),
        "{}: the dataset is empty",
        dataset.path().display()
    );
    let device = context.device();
    let resolution = generator.config.generator.image_resolution as i64;
    let wanted = feature_sets_of(&options.metrics);
    if let Some(missing) = wanted.iter().find(|k| !real.contains_key(k)) {
        bail!("no real features of {missing:?} were given");
    }

    let model = context.model.to(Device::Cpu, Kind::Float);
    let needs_bodies = options.metrics.iter().any(|m| {
        matches!(m, Metric::DepthBody | Metric::Iou | Metric::Pck)
            || m.features().map(|f| f.1) == Some(Crop::Face)
    });
    let mut pck_counts = crate::keypoints::PckCounts::default();
    let mut gen_options = GenerateOptions::inference(&generator.config, 1.0);
    gen_options.noise = options.noise;
    if let Some(r) = options.neural_resolution {
        gen_options.render.resolution = r;
    }
    let mut rng = ChaCha8Rng::seed_from_u64(options.seed);
    let mut sets = FeatureSets::new();
    let (mut depth_body, mut depth_est, mut ious) = (Vec::new(), Vec::new(), Vec::new());
    progress.set_length(options.num as u64);
    progress.set_position(0);
    progress.set_message("generated images");
    let mut done = 0;
    while done < options.num {
        let n = options.batch.max(1).min(options.num - done);
        let picks: Vec<usize> = (0..n).map(|_| rng.gen_range(0..dataset.len())).collect();
        let labels: Vec<&Label> = picks.iter().map(|&i| &dataset.entry(i).label).collect();
        let cameras: Vec<CameraLabel> = labels.iter().map(|l| l.camera).collect();
        let bodies: Vec<Vec<f32>> = labels.iter().map(|l| l.body.to_vector()).collect();
        let seeds: Vec<u64> = (done..done + n)
            .map(|i| options.seed * 1_000_003 + i as u64)
            .collect();
        let started = Instant::now();
        let input = GeneratorInput::from_seeds(
            &seeds,
            generator.config.generator.z_dim,
            &cameras,
            &cameras,
            &bodies,
            device,
        )?;
        // The noise of each batch follows from the seeds alone, so a report is
        // reproducible whatever ran before it (training reseeds every step itself).
        let stream = options.seed.wrapping_mul(1_000_003) ^ done as u64;
        let out = crate::random_stream::with_stream(stream, || {
            tch::no_grad(|| generator.forward(context, &input, &gen_options))
        })?;
        let image = out.image.to_device(Device::Cpu);
        let raw = out.raw_rgb.to_device(Device::Cpu);
        if let Some(r) = options
            .raw_resolution
            .filter(|_| wanted.iter().any(|k| k.1 == Crop::Raw))
        {
            ensure!(
                raw.size()[3] == r,
                "the real raw-render features are at {r}², the generator renders at {}²",
                raw.size()[3]
            );
        }
        report.time("generation", started.elapsed().as_secs_f64(), n);

        let started = Instant::now();
        let posed = if needs_bodies {
            pose_labels(&model, &labels)?
        } else {
            Vec::new()
        };
        let centres = needs_bodies.then(|| head_centres(&posed, &labels, resolution as usize));
        if needs_bodies {
            report.time("posing bodies", started.elapsed().as_secs_f64(), n);
        }
        add_features(
            &mut sets,
            &wanted,
            networks,
            CropInputs {
                images: &image,
                raw: Some(&raw),
                centres: centres.as_ref(),
            },
            &mut report,
            "generated",
        )?;

        let r = out.mask.size()[3] as usize;
        let masks = tensor_to_vec_f32(&out.mask);
        let depths = tensor_to_vec_f32(&out.depth);
        if options.metrics.contains(&Metric::DepthBody) || options.metrics.contains(&Metric::Iou) {
            let started = Instant::now();
            for (i, (body, label)) in posed.iter().zip(&labels).enumerate() {
                let (reference, silhouette) = depth_and_silhouette(&body.mesh, &label.camera(), r)?;
                let mask = &masks[i * r * r..(i + 1) * r * r];
                let depth = &depths[i * r * r..(i + 1) * r * r];
                let rendered: Vec<bool> = mask.iter().map(|&m| m > 0.5).collect();
                ious.push(iou(&rendered, &silhouette));
                if let Some(e) = normalised_depth_error(depth, &reference, &silhouette) {
                    depth_body.push(e);
                }
            }
            report.time(
                "body depth and silhouettes",
                started.elapsed().as_secs_f64(),
                n,
            );
        }
        if let (true, Some(landmarker)) =
            (options.metrics.contains(&Metric::Pck), &networks.keypoints)
        {
            let started = Instant::now();
            for (picture, (body, label)) in crate::io::images::images_from_tensor(&image)?
                .iter()
                .zip(posed.iter().zip(&labels))
            {
                pck_counts += pose_accuracy(landmarker, picture, body, label)?;
            }
            report.time("keypoints", started.elapsed().as_secs_f64(), n);
        }
        if let (true, Some(estimator)) = (options.metrics.contains(&Metric::Depth), &networks.depth)
        {
            let started = Instant::now();
            let estimated = tensor_to_vec_f32(&estimator.estimate(&image, r as i64)?);
            for i in 0..n {
                let span = i * r * r..(i + 1) * r * r;
                let foreground: Vec<bool> = masks[span.clone()].iter().map(|&m| m > 0.5).collect();
                if let Some(e) =
                    normalised_depth_error(&depths[span.clone()], &estimated[span], &foreground)
                {
                    depth_est.push(e);
                }
            }
            report.time("depth estimation", started.elapsed().as_secs_f64(), n);
        }
        done += n;
        progress.set_position(done as u64);
    }

    let mean = |v: &[f64]| {
        if v.is_empty() {
            f64::NAN
        } else {
            v.iter().sum::<f64>() / v.len() as f64
        }
    };
    for &metric in &options.metrics {
        let started = Instant::now();
        let ((value, frechet), generated, real_count) = match metric.features() {
            Some(key) => {
                let g = Tensor::cat(&sets[&key], 0);
                let r = &real[&key];
                (
                    distribution_value(metric, &g, r, &options.kid)?,
                    g.size()[0] as usize,
                    r.size()[0] as usize,
                )
            }
            None => match metric {
                Metric::DepthBody => ((mean(&depth_body), None), depth_body.len(), 0),
                Metric::Depth => ((mean(&depth_est), None), depth_est.len(), 0),
                Metric::Pck => (
                    (pck_counts.fraction().unwrap_or(f64::NAN), None),
                    options.num,
                    0,
                ),
                _ => ((mean(&ious), None), ious.len(), 0),
            },
        };
        report.time(
            &format!("{} from features", metric.name()),
            started.elapsed().as_secs_f64(),
            generated,
        );
        report.values.push(MetricValue {
            metric: metric.name().into(),
            value,
            generated,
            real: real_count,
            frechet,
        });
    }
    Ok(report)
}

/// The distribution metrics between two folders of images (clean-fid's folder mode).
pub fn evaluate_folders(
    real_dir: &std::path::Path,
    fake_dir: &std::path::Path,
    metrics: &[Metric],
    networks: &Networks,
    kid: &KidOptions,
    progress: &ProgressBar,
) -> Result<EvaluationReport> {
    if let Some(m) = metrics.iter().find(|m| !m.on_images_alone()) {
        bail!(
            "--metrics: {} needs labels and a generator; two folders allow fid, kid, fd_vgg16 and kid_vgg16",
            m.name()
        );
    }
    networks.check(metrics)?;
    let wanted = feature_sets_of(metrics);
    let mut report = EvaluationReport::default();
    let mut features = Vec::new();
    for (dir, side) in [(real_dir, "real"), (fake_dir, "generated")] {
        let files = super::images::image_files(dir)?;
        ensure!(
            files.len() >= 2,
            "{}: needs at least two images, found {}",
            dir.display(),
            files.len()
        );
        progress.set_length(files.len() as u64);
        progress.set_position(0);
        progress.set_message(side);
        let mut sets = FeatureSets::new();
        for batch in super::images::batches_of_equal_size(&files, 16) {
            let batch = batch?;
            add_features(
                &mut sets,
                &wanted,
                networks,
                CropInputs {
                    images: &batch,
                    raw: None,
                    centres: None,
                },
                &mut report,
                side,
            )?;
            progress.inc(batch.size()[0] as u64);
        }
        features.push(sets);
    }
    for &metric in metrics {
        let key = metric.features().expect("checked above");
        let g = Tensor::cat(&features[1][&key], 0);
        let r = Tensor::cat(&features[0][&key], 0);
        let (value, frechet) = distribution_value(metric, &g, &r, kid)?;
        report.values.push(MetricValue {
            metric: metric.name().into(),
            value,
            generated: g.size()[0] as usize,
            real: r.size()[0] as usize,
            frechet,
        });
    }
    Ok(report)
}
