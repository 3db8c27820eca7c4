//! Quick measures of how far a generator is along: the mask IoU between its renders and
//! the posed bodies' silhouettes (does it follow the body?), the share of the body's
//! silhouette it leaves see-through (holes), the colour-histogram distance between its
//! images and real ones (has it learned the clothes' colours?), the detail inside the
//! body beside the data's (does it draw garment edges, stripes and checks, or only
//! flat colour?), and the pixel diversity of many seeds at one label (does it use its
//! latent?).

use crate::apps::cameras::turntable_cameras;
use crate::data::decode::decode_image;
use crate::data::posed::{iou, mask_at, pose_labels, silhouette_mask};
use crate::data::{Dataset, Entry, Label};
use crate::model::neural_field::canonical_surface_points;
use crate::model::{BodyContext, CameraLabel, GenerateOptions, Generator, GeneratorInput};
use crate::stylegan::upfirdn::resize_bilinear_aa;
use crate::stylegan::NoiseMode;
use anyhow::{ensure, Context, Result};
use avatargen_body::tensors::tensor_to_vec_f32;
use tch::{Device, Kind, Tensor};

/// Bins per channel of the RGB histograms (4³ = 64 bins).
const BINS: usize = 4;

#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct Evaluation {
    /// Mean IoU of rendered masks (opacity > 0.5) with the labels' body silhouettes.
    pub mask_iou: f64,
    /// Total-variation distance in [0, 1] between the RGB histograms of generated and
    /// real images (0: the same colour distribution).
    pub colour_distance: f64,
    /// Share of the body silhouettes' pixels rendered with opacity below 0.5: holes and
    /// speckles inside the body.
    pub hole_fraction: f64,
    /// The same over the silhouettes' pixels at least [`INTERIOR_MARGIN`] inside their
    /// outlines: see-through inside the body, which a thinner outline does not reach.
    /// At 64² a limb is a few pixels wide and an outline one pixel off is a large share
    /// of the silhouette, so `hole_fraction` alone cannot tell the two apart.
    pub interior_hole_fraction: f64,
    /// Both shares for the data's own masks (`masks/` beside `images/`, as `data synth`
    /// writes them) over the same silhouettes: what an outline drawn as the data's
    /// scores. None for a dataset without masks.
    pub real_hole_fraction: Option<f64>,
    pub real_interior_hole_fraction: Option<f64>,
    /// Pixels outside the body silhouettes rendered with opacity above 0.5, as a share
    /// of the silhouettes' pixels: the garments, hair and loose clothes drawn beyond the
    /// undressed body. A generator that draws its people slimmer than the data's scores
    /// below `real_beyond_body_fraction` without a single hole.
    pub beyond_body_fraction: f64,
    /// The same of the data's own masks (None without them).
    pub real_beyond_body_fraction: Option<f64>,
    /// Mean rendered opacity over the body silhouettes' pixels (1: opaque throughout). A
    /// body that is opaque enough to pass the 0.5 of `hole_fraction` can still let the
    /// background through, which washes its colours out.
    pub body_opacity: f64,
    /// [`pixel_diversity`] of [`DIVERSITY_SEEDS`] seeds at the first entry's label.
    pub diversity: f64,
    /// [`interior_detail`] of the final images inside the labels' body silhouettes.
    pub interior: InteriorDetail,
    /// The same of the raw neural renders (at the neural resolution).
    pub interior_raw: InteriorDetail,
    /// The same of the real images of the same labels (at the final resolution): what
    /// `interior` should reach.
    pub interior_real: InteriorDetail,
}

/// Pixels a point must lie inside a silhouette, along both axes, to count for
/// [`interior_detail`]: far enough that no step crosses the outline.
pub const INTERIOR_MARGIN: usize = 2;

/// A luminance step (8-bit units) above which [`interior_detail`] counts an edge.
pub const EDGE_STEP: f64 = 40.0;

/// How much happens inside a body's outline: a generator that has learned only flat
/// colour scores near 0 where the data has garment edges, stripes and checks.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct InteriorDetail {
    /// Mean over interior pixels of |ΔY| to the right neighbour plus |ΔY| to the one
    /// below, Y the Rec. 601 luminance in 8-bit units (0–510).
    pub gradient: f64,
    /// Share of interior pixels whose step is above [`EDGE_STEP`].
    pub edges: f64,
    /// Interior pixels measured, over all images.
    pub pixels: usize,
}

/// [`InteriorDetail`] of (B, 3, H, W) images in [−1, 1] over the pixels at least
/// [`INTERIOR_MARGIN`] inside `silhouettes` (B row-major H × W masks), pooled over the
/// images.
pub fn interior_detail(images: &Tensor, silhouettes: &[Vec<bool>]) -> Result<InteriorDetail> {
    let (b, c, h, w) = images.size4()?;
    ensure!(c == 3, "interior detail needs RGB images, got {c} channels");
    ensure!(
        silhouettes.len() == b as usize,
        "{} silhouettes for {b} images",
        silhouettes.len()
    );
    let (h, w) = (h as usize, w as usize);
    let luminance = luminance_8bit(images);
    let mut detail = InteriorDetail::default();
    let mut total = 0.0;
    let mut edges = 0usize;
    for (image, inside) in silhouettes.iter().enumerate() {
        ensure!(
            inside.len() == h * w,
            "silhouette {image} has {} pixels, the image {}",
            inside.len(),
            h * w
        );
        let y_of = |y: usize, x: usize| luminance[(image * h + y) * w + x] as f64;
        for y in 0..h {
            for x in 0..w {
                if !is_interior(inside, w, x, y) {
                    continue;
                }
                // The margin keeps both neighbours inside the silhouette and the image.
                let step =
                    (y_of(y, x + 1) - y_of(y, x)).abs() + (y_of(y + 1, x) - y_of(y, x)).abs();
                total += step;
                edges += usize::from(step > EDGE_STEP);
                detail.pixels += 1;
            }
        }
    }
    if detail.pixels > 0 {
        detail.gradient = total / detail.pixels as f64;
        detail.edges = edges as f64 / detail.pixels as f64;
    }
    Ok(detail)
}

/// Whether pixel (x, y) of a row-major mask `width` wide lies at least
/// [`INTERIOR_MARGIN`] inside it along both axes.
fn is_interior(mask: &[bool], width: usize, x: usize, y: usize) -> bool {
    let (m, x, y) = (INTERIOR_MARGIN as isize, x as isize, y as isize);
    (-m..=m).all(|d| mask_at(mask, width, x + d, y) && mask_at(mask, width, x, y + d))
}

/// Rec. 601 luminance in 8-bit units of (B, 3, H, W) images in [−1, 1], row-major per
/// image.
fn luminance_8bit(images: &Tensor) -> Vec<f32> {
    let weights = Tensor::from_slice(&[0.299f32, 0.587, 0.114]).view([1, 3, 1, 1]);
    let luminance = ((images.to_device(Device::Cpu).to_kind(Kind::Float) + 1.0) * 127.5 * weights)
        .sum_dim_intlist(1, false, Kind::Float);
    tensor_to_vec_f32(&luminance)
}

/// Whether several images wear the same fine pattern: the fine detail of each (its
/// luminance less the 3 × 3 mean around each pixel) over the pixels at least
/// [`INTERIOR_MARGIN`] inside one silhouette, compared between images. A generator
/// that paints one texture on every seed (a fixed noise image, a pattern baked into its
/// weights) scores near 1 however its colours differ; different people near 0.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct SharedDetail {
    /// Mean over pairs of images of the Pearson correlation of their fine detail (a
    /// pair where either is flat counts 0).
    pub correlation: f64,
    /// RMS of the fine detail (8-bit luminance units), over the images: how much detail
    /// the correlation is of.
    pub amplitude: f64,
    /// Interior pixels compared per image.
    pub pixels: usize,
}

/// [`SharedDetail`] of (B ≥ 2, 3, H, W) images in [−1, 1] inside `silhouette` (one
/// row-major H × W mask for all).
pub fn shared_detail(images: &Tensor, silhouette: &[bool]) -> Result<SharedDetail> {
    let (b, c, h, w) = images.size4()?;
    ensure!(c == 3, "shared detail needs RGB images, got {c} channels");
    ensure!(b >= 2, "shared detail needs at least two images, got {b}");
    let (b, h, w) = (b as usize, h as usize, w as usize);
    ensure!(
        silhouette.len() == h * w,
        "the silhouette has {} pixels, the images {}",
        silhouette.len(),
        h * w
    );
    let luminance = luminance_8bit(images);
    let interior: Vec<(usize, usize)> = (0..h)
        .flat_map(|y| (0..w).map(move |x| (y, x)))
        .filter(|&(y, x)| is_interior(silhouette, w, x, y))
        .collect();
    let mut detail = SharedDetail {
        pixels: interior.len(),
        ..Default::default()
    };
    if interior.is_empty() {
        return Ok(detail);
    }
    // The margin keeps every 3 × 3 neighbourhood inside the image.
    let fine: Vec<Vec<f64>> = (0..b)
        .map(|image| {
            let at = |y: usize, x: usize| luminance[(image * h + y) * w + x] as f64;
            let values: Vec<f64> = interior
                .iter()
                .map(|&(y, x)| {
                    let around: f64 = (y - 1..=y + 1)
                        .flat_map(|yy| (x - 1..=x + 1).map(move |xx| (yy, xx)))
                        .map(|(yy, xx)| at(yy, xx))
                        .sum();
                    at(y, x) - around / 9.0
                })
                .collect();
            let mean = values.iter().sum::<f64>() / values.len() as f64;
            values.into_iter().map(|v| v - mean).collect()
        })
        .collect();
    let norms: Vec<f64> = fine
        .iter()
        .map(|f| f.iter().map(|v| v * v).sum::<f64>().sqrt())
        .collect();
    let mut total = 0.0;
    for i in 0..b {
        for j in i + 1..b {
            if norms[i] > 1e-9 && norms[j] > 1e-9 {
                let dot: f64 = fine[i].iter().zip(&fine[j]).map(|(a, b)| a * b).sum();
                total += dot / (norms[i] * norms[j]);
            }
        }
    }
    detail.correlation = total / (b * (b - 1) / 2) as f64;
    detail.amplitude =
        norms.iter().map(|n| n * n).sum::<f64>().sqrt() / ((b * interior.len()) as f64).sqrt();
    Ok(detail)
}

/// Seeds [`evaluate`] renders at one label for its diversity figure.
pub const DIVERSITY_SEEDS: usize = 16;

/// Side of the images [`pixel_diversity`] compares: coarse enough that it measures
/// colours and layout, not pixel noise.
pub const DIVERSITY_RESOLUTION: i64 = 32;

/// Mean pairwise RMS distance between (B, 3, H, W) images in [−1, 1], each mapped to
/// [0, 1] and resized (antialiased) to [`DIVERSITY_RESOLUTION`]². 0 when all are the same;
/// 1 between a black and a white image.
pub fn pixel_diversity(images: &Tensor) -> Result<f64> {
    let n = images.size()[0];
    ensure!(n >= 2, "diversity needs at least two images, got {n}");
    let small = resize_bilinear_aa(
        &((images.to_kind(Kind::Float) + 1.0) / 2.0),
        DIVERSITY_RESOLUTION,
    );
    let flat = small.to_device(Device::Cpu).reshape([n, -1]);
    let mut total = 0.0;
    for i in 0..n {
        let rest = flat.narrow(0, i + 1, n - i - 1);
        let rms = (&rest - flat.get(i).unsqueeze(0))
            .square()
            .mean_dim(1, false, Kind::Float)
            .sqrt();
        total += rms.sum(Kind::Double).double_value(&[]);
    }
    Ok(total / (n * (n - 1) / 2) as f64)
}

/// What `seeds` render to at one label: the final images, the raw neural renders, and
/// each seed's w and tri-plane, so a collapse can be traced to the stage that loses z.
pub struct SeedsAtLabel {
    /// (seeds, 3, R, R) in [−1, 1].
    pub images: Tensor,
    /// (seeds, 3, r, r) in [−1, 1].
    pub raw_rgb: Tensor,
    /// (seeds, w_dim).
    pub w: Tensor,
    /// (seeds, 3, C, R_t, R_t), the canonical tri-planes.
    pub planes: Tensor,
}

/// Renders `seeds` at one label (render camera and body), conditioned on `conditioning`
/// (one camera for all seeds, or one per seed), at truncation 1, in batches of 8, with
/// the synthesis noise of `noise`.
#[allow(clippy::too_many_arguments)]
pub fn images_at_label(
    generator: &Generator,
    context: &BodyContext,
    camera: &CameraLabel,
    conditioning: &[CameraLabel],
    body: &[f32],
    seeds: &[u64],
    noise: NoiseMode,
    device: Device,
) -> Result<SeedsAtLabel> {
    ensure!(
        conditioning.len() == 1 || conditioning.len() == seeds.len(),
        "{} conditioning cameras for {} seeds",
        conditioning.len(),
        seeds.len()
    );
    let options = GenerateOptions {
        noise,
        ..GenerateOptions::inference(&generator.config, 1.0)
    };
    let (mut images, mut raw, mut ws, mut planes) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    for (i, chunk) in seeds.chunks(8).enumerate() {
        let conditioning = if conditioning.len() == 1 {
            conditioning
        } else {
            &conditioning[i * 8..i * 8 + chunk.len()]
        };
        let input = GeneratorInput::from_seeds(
            chunk,
            generator.config.generator.z_dim,
            conditioning,
            std::slice::from_ref(camera),
            &[body.to_vec()],
            device,
        )?;
        let out = tch::no_grad(|| generator.forward(context, &input, &options))?;
        images.push(out.image.to_device(Device::Cpu));
        raw.push(out.raw_rgb.to_device(Device::Cpu));
        ws.push(out.ws.select(1, 0).to_device(Device::Cpu));
        planes.push(out.planes.to_device(Device::Cpu));
    }
    Ok(SeedsAtLabel {
        images: Tensor::cat(&images, 0),
        raw_rgb: Tensor::cat(&raw, 0),
        w: Tensor::cat(&ws, 0),
        planes: Tensor::cat(&planes, 0),
    })
}

/// The mean over dimensions of the standard deviation across rows, over the RMS of all
/// entries: 0 when every row is the same, about 1 for independent zero-mean rows.
pub fn relative_spread(rows: &Tensor) -> f64 {
    let spread = rows
        .std_dim(0, true, false)
        .mean(Kind::Float)
        .double_value(&[]);
    let rms = rows.square().mean(Kind::Float).sqrt().double_value(&[]);
    spread / rms.max(1e-12)
}

/// The first `n` images of `dataset` as (n, 3, H, W) in [−1, 1].
pub fn dataset_images(dataset: &Dataset, n: usize) -> Result<Tensor> {
    let mut real = Vec::new();
    for i in 0..n.min(dataset.len()) {
        real.push(super::images::to_tensor(&dataset.load_image(i)?));
    }
    ensure!(!real.is_empty(), "the dataset has no images");
    Ok(Tensor::cat(&real, 0))
}

/// A generator's diversity at one label beside the data's own, stage by stage.
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct DiversityReport {
    /// [`pixel_diversity`] of the generated seeds at the first entry's label.
    pub generated: f64,
    /// [`pixel_diversity`] of the dataset's first images: the data's own diversity when
    /// the set was made at one label (`avatargen data synth --pose FILE --camera front`).
    pub real: f64,
    /// generated / real.
    pub ratio: f64,
    /// [`pixel_diversity`] of the raw neural renders (before super-resolution).
    pub raw: f64,
    /// [`relative_spread`] of the seeds' w. Near 0: the mapping network ignores z.
    pub w_spread: f64,
    /// [`relative_spread`] of the seeds' canonical tri-planes. Near 0 while w spreads:
    /// the synthesis ignores w; large while `raw` is near 0: the renderer does.
    pub triplane_spread: f64,
    /// RMS of the tri-plane features: the scale the decoders see them at.
    pub triplane_rms: f64,
    /// Mean over pairs of seeds of the mean absolute difference of their raw colours
    /// (in [0, 1]) at the same canonical surface points, decoded from their tri-planes:
    /// near 0 while `triplane_spread` is large, the colour decoder ignores the seeds'
    /// differences; large while `raw` is small, the rendering loses them.
    pub surface_colour: f64,
    /// [`pixel_diversity`] of one seed at the same label but conditioned on cameras all
    /// around the body (rendered from the label's camera as before). Appearance has no reason to follow the camera: well
    /// above `generated`, the generator encodes appearance in its camera conditioning
    /// instead of z (a per-label memory of the training images).
    pub across_conditioning: f64,
    /// [`pixel_diversity`] of one seed at the same label under fresh synthesis noise
    /// per image, as in training (pictures use the layers' constant noise). Well above
    /// `generated`, the generator varies its samples through the noise, not z: the
    /// variety the discriminator sees in training is gone at a fixed noise.
    pub across_noise: f64,
    /// [`shared_detail`] of the generated seeds inside the label's body silhouette.
    pub shared_detail: SharedDetail,
    /// The same of the dataset's images (resized to the generated ones), inside the
    /// silhouettes all their labels share: what different people score.
    pub shared_detail_real: SharedDetail,
    pub seeds: usize,
}

/// Renders `seeds` seeds at the first entry's label and compares their diversity with
/// that of as many images of the dataset.
pub fn diversity_report(
    generator: &Generator,
    context: &BodyContext,
    dataset: &Dataset,
    seeds: usize,
    device: Device,
) -> Result<DiversityReport> {
    ensure!(seeds >= 2, "--seeds: diversity needs at least two seeds");
    let entry = dataset
        .entries()
        .first()
        .ok_or_else(|| anyhow::anyhow!("the dataset is empty"))?;
    let seed_list: Vec<u64> = (0..seeds as u64).collect();
    let body = entry.label.body.to_vector();
    let camera = &entry.label.camera;
    let at = images_at_label(
        generator,
        context,
        camera,
        std::slice::from_ref(camera),
        &body,
        &seed_list,
        NoiseMode::Const,
        device,
    )?;
    // Conditioning cameras all around the body, as training's cover every view.
    let cameras = turntable_cameras(&context.model, &entry.label.body, seeds)?
        .iter()
        .map(|orbit| Label::new(orbit, entry.label.body.clone()).camera)
        .collect::<Vec<CameraLabel>>();
    let one_seed = images_at_label(
        generator,
        context,
        camera,
        &cameras,
        &body,
        &vec![0; seeds],
        NoiseMode::Const,
        device,
    )?;
    let noisy = crate::random_stream::with_stream(0, || {
        images_at_label(
            generator,
            context,
            camera,
            std::slice::from_ref(camera),
            &body,
            &vec![0; seeds],
            NoiseMode::Random,
            device,
        )
    })?;
    let real_images = dataset_images(dataset, seeds)?;
    let generated = pixel_diversity(&at.images)?;
    let real = pixel_diversity(&real_images)?;
    let resolution = at.images.size()[3];
    let real_images = resize_bilinear_aa(&real_images, resolution);
    let entries = &dataset.entries()[..real_images.size()[0] as usize];
    let labels: Vec<_> = entries.iter().map(|e| &e.label).collect();
    let posed = pose_labels(&context.model.to(Device::Cpu, Kind::Float), &labels)?;
    let mut silhouettes = entries
        .iter()
        .zip(&posed)
        .map(|(e, body)| silhouette_mask(&body.mesh, &e.label.camera(), resolution as usize));
    let first = silhouettes.next().expect("the dataset has an entry")?;
    let mut common = first.clone();
    for other in silhouettes {
        for (c, o) in common.iter_mut().zip(other?) {
            *c &= o;
        }
    }
    Ok(DiversityReport {
        generated,
        real,
        ratio: generated / real.max(1e-12),
        raw: pixel_diversity(&at.raw_rgb)?,
        w_spread: relative_spread(&at.w),
        triplane_spread: relative_spread(&at.planes.flatten(1, -1)),
        triplane_rms: at
            .planes
            .square()
            .mean(Kind::Float)
            .sqrt()
            .double_value(&[]),
        surface_colour: surface_colour_diversity(generator, context, &at.planes),
        across_conditioning: pixel_diversity(&one_seed.images)?,
        across_noise: pixel_diversity(&noisy.images)?,
        shared_detail: shared_detail(&at.images, &first)?,
        shared_detail_real: if real_images.size()[0] >= 2 {
            shared_detail(&real_images, &common)?
        } else {
            SharedDetail::default()
        },
        seeds,
    })
}

/// [`DiversityReport::surface_colour`] of tri-planes (B, 3, C, R, R).
fn surface_colour_diversity(generator: &Generator, context: &BodyContext, planes: &Tensor) -> f64 {
    let planes = planes.to_device(context.device());
    let points = canonical_surface_points(context, 2048);
    let colours = tch::no_grad(|| {
        generator
            .field
            .canonical_colours(context, &planes, &points)
            .to_kind(Kind::Float)
    });
    let b = colours.size()[0];
    let flat = colours.reshape([b, -1]);
    let gaps = (flat.unsqueeze(1) - flat.unsqueeze(0))
        .abs()
        .mean_dim(-1, false, Kind::Float);
    // The diagonal is zero: the mean over ordered pairs i ≠ j.
    gaps.sum(Kind::Float).double_value(&[]) / (b * (b - 1)).max(1) as f64
}

/// Normalised 4x4x4 RGB histogram of (B, 3, H, W) images in [−1, 1].
pub fn colour_histogram(images: &Tensor) -> Vec<f64> {
    let v = tensor_to_vec_f32(&((images.to_device(Device::Cpu).permute([0, 2, 3, 1]) + 1.0) / 2.0));
    let mut h = vec![0.0; BINS * BINS * BINS];
    for p in v.chunks_exact(3) {
        let bin = |x: f32| ((x.clamp(0.0, 0.9999) * BINS as f32) as usize).min(BINS - 1);
        h[(bin(p[0]) * BINS + bin(p[1])) * BINS + bin(p[2])] += 1.0;
    }
    let total: f64 = h.iter().sum();
    h.iter().map(|x| x / total.max(1.0)).collect()
}

pub fn histogram_distance(a: &[f64], b: &[f64]) -> f64 {
    0.5 * a.iter().zip(b).map(|(x, y)| (x - y).abs()).sum::<f64>()
}

/// How a rendered opacity mask covers a body silhouette.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Coverage {
    /// Silhouette pixels.
    pub inside: usize,
    /// Silhouette pixels rendered with opacity ≤ 0.5.
    pub holes: usize,
    /// Sum of the rendered opacity over the silhouette's pixels.
    pub opacity: f64,
    /// Silhouette pixels at least [`INTERIOR_MARGIN`] inside the outline, and those of
    /// them rendered with opacity ≤ 0.5.
    pub interior: usize,
    pub interior_holes: usize,
    /// Pixels outside the silhouette rendered with opacity above 0.5.
    pub beyond: usize,
}

impl Coverage {
    /// Share of the silhouette's pixels that are holes (0 for no silhouette).
    pub fn hole_fraction(&self) -> f64 {
        self.holes as f64 / self.inside.max(1) as f64
    }

    /// The same over its interior.
    pub fn interior_hole_fraction(&self) -> f64 {
        self.interior_holes as f64 / self.interior.max(1) as f64
    }

    /// Pixels drawn beyond the silhouette per silhouette pixel (0 for no silhouette).
    pub fn beyond_fraction(&self) -> f64 {
        self.beyond as f64 / self.inside.max(1) as f64
    }

    /// `mask` (opacity per pixel) over `silhouette` (the same pixels, row-major, `width`
    /// wide), added to `self`.
    pub fn add(&mut self, mask: &[f32], silhouette: &[bool], width: usize) {
        for (i, (&m, &inside)) in mask.iter().zip(silhouette).enumerate() {
            if inside {
                let hole = usize::from(m <= 0.5);
                self.inside += 1;
                self.holes += hole;
                self.opacity += m as f64;
                if is_interior(silhouette, width, i % width, i / width) {
                    self.interior += 1;
                    self.interior_holes += hole;
                }
            } else {
                self.beyond += usize::from(m > 0.5);
            }
        }
    }
}

/// The coverage masks of `entries` (`masks/NAME` for an image `images/NAME`) as
/// opacities in [0, 1] at `resolution`², row-major; None when any has none. Decoded
/// and resized as the dataset's images are (size-checked decode, antialiased bilinear).
pub(crate) fn dataset_masks(
    dataset: &Dataset,
    entries: &[&Entry],
    resolution: usize,
) -> Result<Option<Vec<Vec<f32>>>> {
    let mut reader = dataset.reader()?;
    let mut masks = Vec::with_capacity(entries.len());
    for entry in entries {
        let Some(name) = entry.name.strip_prefix("images/") else {
            return Ok(None);
        };
        let name = format!("masks/{name}");
        let Some(bytes) = reader.read(&name).map_err(anyhow::Error::msg)? else {
            return Ok(None);
        };
        let mask = decode_image(&bytes)
            .map_err(anyhow::Error::msg)
            .with_context(|| format!("{}: {name}", dataset.path().display()))?;
        // A grey mask decodes to three equal channels.
        let opacity = (resize_bilinear_aa(
            &super::images::to_tensor(&mask).narrow(1, 0, 1),
            resolution as i64,
        ) + 1.0)
            / 2.0;
        masks.push(tensor_to_vec_f32(&opacity));
    }
    Ok(Some(masks))
}

/// Renders seeds 0..n with the labels of the first n entries and compares.
pub fn evaluate(
    generator: &Generator,
    context: &BodyContext,
    dataset: &Dataset,
    n: usize,
    device: Device,
) -> Result<Evaluation> {
    let entries: Vec<&Entry> = dataset.entries().iter().take(n.max(1)).collect();
    let cameras: Vec<_> = entries.iter().map(|e| e.label.camera).collect();
    let bodies: Vec<_> = entries.iter().map(|e| e.label.body.to_vector()).collect();
    let seeds: Vec<u64> = (0..entries.len() as u64).collect();
    let input = GeneratorInput::from_seeds(
        &seeds,
        generator.config.generator.z_dim,
        &cameras,
        &cameras,
        &bodies,
        device,
    )?;
    let options = GenerateOptions::inference(&generator.config, 1.0);
    let out = tch::no_grad(|| generator.forward(context, &input, &options))?;
    let r = out.mask.size()[3] as usize;
    let masks = tensor_to_vec_f32(&out.mask);
    let labels: Vec<_> = entries.iter().map(|e| &e.label).collect();
    let posed = pose_labels(&context.model.to(Device::Cpu, Kind::Float), &labels)?;
    let final_resolution = out.image.size()[3];
    let mut total_iou = 0.0;
    let mut coverage = Coverage::default();
    let real_masks = dataset_masks(dataset, &entries, r)?;
    let mut real_coverage = Coverage::default();
    let (mut raw_silhouettes, mut final_silhouettes) = (Vec::new(), Vec::new());
    for (i, (entry, body)) in entries.iter().zip(&posed).enumerate() {
        let camera = entry.label.camera();
        let reference = silhouette_mask(&body.mesh, &camera, r)?;
        let mask = &masks[i * r * r..(i + 1) * r * r];
        let rendered: Vec<bool> = mask.iter().map(|&m| m > 0.5).collect();
        total_iou += iou(&rendered, &reference);
        coverage.add(mask, &reference, r);
        if let Some(real) = &real_masks {
            real_coverage.add(&real[i], &reference, r);
        }
        final_silhouettes.push(if final_resolution as usize == r {
            reference.clone()
        } else {
            silhouette_mask(&body.mesh, &camera, final_resolution as usize)?
        });
        raw_silhouettes.push(reference);
    }
    let real = dataset_images(dataset, entries.len())?;
    // The colour histogram takes the real images as they are; the detail is compared at
    // the generator's resolution.
    let real_at_final = resize_bilinear_aa(&real, final_resolution);
    let seeds: Vec<u64> = (0..DIVERSITY_SEEDS as u64).collect();
    let at_label = images_at_label(
        generator,
        context,
        &entries[0].label.camera,
        &[entries[0].label.camera],
        &entries[0].label.body.to_vector(),
        &seeds,
        NoiseMode::Const,
        device,
    )?
    .images;
    Ok(Evaluation {
        mask_iou: total_iou / entries.len() as f64,
        colour_distance: histogram_distance(
            &colour_histogram(&out.image),
            &colour_histogram(&real),
        ),
        hole_fraction: coverage.hole_fraction(),
        interior_hole_fraction: coverage.interior_hole_fraction(),
        real_hole_fraction: real_masks.as_ref().map(|_| real_coverage.hole_fraction()),
        real_interior_hole_fraction: real_masks
            .as_ref()
            .map(|_| real_coverage.interior_hole_fraction()),
        beyond_body_fraction: coverage.beyond_fraction(),
        real_beyond_body_fraction: real_masks.as_ref().map(|_| real_coverage.beyond_fraction()),
        body_opacity: coverage.opacity / coverage.inside.max(1) as f64,
        diversity: pixel_diversity(&at_label)?,
        interior: interior_detail(&out.image, &final_silhouettes)?,
        interior_raw: interior_detail(&out.raw_rgb, &raw_silhouettes)?,
        interior_real: interior_detail(&real_at_final, &final_silhouettes)?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn coverage_counts_only_the_silhouettes_pixels() {
        let mut c = Coverage::default();
        // Inside: 1.0, 0.5 (a hole: not above 0.5), 0.25 (a hole); outside: 0.0 and 0.9.
        c.add(
            &[1.0, 0.5, 0.0, 0.25, 0.9],
            &[true, true, false, true, false],
            5,
        );
        assert_eq!((c.inside, c.holes), (3, 2));
        assert!((c.opacity - 1.75).abs() < 1e-12);
        // Beyond the silhouette only the 0.9 is drawn: one pixel per three inside.
        assert_eq!(c.beyond, 1);
        assert!((c.beyond_fraction() - 1.0 / 3.0).abs() < 1e-12);
        // A row of one pixel has no interior.
        assert_eq!((c.interior, c.interior_holes), (0, 0));
        c.add(&[0.75, 0.5], &[true, false], 2);
        assert_eq!((c.inside, c.holes, c.beyond), (4, 2, 1));
        assert!((c.opacity - 2.5).abs() < 1e-12);
    }

    #[test]
    fn coverage_tells_a_thinner_outline_from_a_hole_inside() {
        // A 9 × 9 body with the margin of 2: its interior is the 5 × 5 block at 2..7.
        let n = 9;
        let body = vec![true; n * n];
        let coverage = |hole_at: &dyn Fn(usize, usize) -> bool| {
            let mask: Vec<f32> = (0..n * n)
                .map(|i| if hole_at(i / n, i % n) { 0.2 } else { 1.0 })
                .collect();
            let mut c = Coverage::default();
            c.add(&mask, &body, n);
            (c.inside, c.holes, c.interior, c.interior_holes)
        };
        // The outline rendered one pixel thin all round: 32 holes, none inside.
        let thin = coverage(&|y, x| y == 0 || x == 0 || y == n - 1 || x == n - 1);
        assert_eq!(thin, (81, 32, 25, 0));
        // A hole of 3 × 3 at the centre, the outline whole: all 9 holes inside.
        let holed = coverage(&|y, x| (3..6).contains(&y) && (3..6).contains(&x));
        assert_eq!(holed, (81, 9, 25, 9));
    }

    #[test]
    fn interior_detail_by_hand() {
        let opts = (Kind::Float, Device::Cpu);
        // A 12 × 12 image whose body is the 8 × 8 block at rows and columns 2..10: with
        // the margin of 2 its interior is the 4 × 4 block at 4..8.
        let n = 12;
        let block: Vec<bool> = (0..n * n)
            .map(|i| (2..10).contains(&(i / n)) && (2..10).contains(&(i % n)))
            .collect();
        // Columns alternate black and white: every interior step is 255 across, 0 down.
        let stripes = Tensor::arange(n as i64, opts)
            .remainder(2.0)
            .view([1, 1, 1, n as i64])
            .expand([1, 3, n as i64, n as i64], false)
            * 2.0
            - 1.0;
        let d = interior_detail(&stripes, std::slice::from_ref(&block)).unwrap();
        assert_eq!(d.pixels, 16);
        assert!((d.gradient - 255.0).abs() < 1e-3, "{d:?}");
        assert_eq!(d.edges, 1.0);
        // One flat colour inside, anything outside: no detail.
        let flat = Tensor::rand([1, 3, n as i64, n as i64], opts) * 2.0 - 1.0;
        let _ = flat.narrow(2, 2, 8).narrow(3, 2, 8).fill_(0.2);
        let d = interior_detail(&flat, std::slice::from_ref(&block)).unwrap();
        assert_eq!(d.pixels, 16);
        assert!(d.gradient.abs() < 1e-3, "{d:?}");
        // One vertical edge of 20 grey levels between columns 5 and 6 (below the edge
        // threshold): the 4 pixels of column 5 step 20, the rest 0.
        let edge = Tensor::zeros([1, 3, n as i64, n as i64], opts);
        let _ = edge.narrow(3, 6, 6).fill_(20.0 / 127.5);
        let d = interior_detail(&edge, std::slice::from_ref(&block)).unwrap();
        assert!((d.gradient - 20.0 * 4.0 / 16.0).abs() < 1e-3, "{d:?}");
        assert_eq!(d.edges, 0.0);
        // Pooled over images: the stripes and the flat body, half the stripes' figure.
        let both = Tensor::cat(&[&stripes, &flat], 0);
        let d = interior_detail(&both, &[block.clone(), block.clone()]).unwrap();
        assert_eq!(d.pixels, 32);
        assert!((d.gradient - 127.5).abs() < 1e-3, "{d:?}");
        // A body too thin for the margin has no interior.
        let thin: Vec<bool> = (0..n * n).map(|i| (4..7).contains(&(i % n))).collect();
        let d = interior_detail(&stripes, &[thin]).unwrap();
        assert_eq!((d.pixels, d.gradient), (0, 0.0));
        assert!(interior_detail(&stripes, &[]).is_err());
    }

    #[test]
    fn shared_detail_by_hand() {
        tch::manual_seed(5);
        let opts = (Kind::Float, Device::Cpu);
        // A 40 × 40 image whose body is rows and columns 4..36: its interior with the
        // margin of 2 is 6..34, 28 × 28 pixels.
        let n = 40i64;
        let body: Vec<bool> = (0..n * n)
            .map(|i| (4..36).contains(&(i / n)) && (4..36).contains(&(i % n)))
            .collect();
        let grey = |pattern: &Tensor| pattern.view([1, 1, n, n]).expand([1, 3, n, n], false);
        let p = Tensor::rand([n, n], opts) - 0.5;
        let q = Tensor::rand([n, n], opts) - 0.5;
        let colour = |r: f64, g: f64, b: f64| {
            Tensor::from_slice(&[r as f32, g as f32, b as f32]).view([1, 3, 1, 1])
        };
        // One pattern at two strengths on two colours: the same detail.
        let same = Tensor::cat(
            &[
                grey(&p) * 0.6 + colour(0.2, -0.3, 0.1),
                grey(&p) * 0.2 + colour(-0.5, 0.4, 0.0),
            ],
            0,
        );
        let d = shared_detail(&same, &body).unwrap();
        assert_eq!(d.pixels, 28 * 28);
        assert!((d.correlation - 1.0).abs() < 1e-4, "{d:?}");
        // The pattern against its negative.
        let opposite = Tensor::cat(&[grey(&p) * 0.5, grey(&p) * -0.5], 0);
        let d = shared_detail(&opposite, &body).unwrap();
        assert!((d.correlation + 1.0).abs() < 1e-4, "{d:?}");
        // Two independent patterns: the correlation of 784 independent pairs, whose
        // standard deviation is about 0.036.
        let independent = Tensor::cat(&[grey(&p), grey(&q)], 0);
        let d = shared_detail(&independent, &body).unwrap();
        assert!(d.correlation.abs() < 0.15, "{d:?}");
        // Three images, two alike: pairs (1, ≈0, ≈0).
        let three = Tensor::cat(&[grey(&p), grey(&p) * 0.3, grey(&q)], 0);
        let d = shared_detail(&three, &body).unwrap();
        assert!((d.correlation - 1.0 / 3.0).abs() < 0.1, "{d:?}");
        // A checkerboard of ±0.5 (±63.75 grey levels): each pixel's 3 × 3 mean is a
        // ninth of its own value, so its detail is ±8/9 of it, and the RMS 56.67.
        let check = (Tensor::arange(n, opts).view([n, 1]) + Tensor::arange(n, opts).view([1, n]))
            .remainder(2.0)
            - 0.5;
        let both = Tensor::cat(&[grey(&check), grey(&check) * -1.0], 0);
        let d = shared_detail(&both, &body).unwrap();
        assert!((d.amplitude - 63.75 * 8.0 / 9.0).abs() < 1e-2, "{d:?}");
        assert!((d.correlation + 1.0).abs() < 1e-6, "{d:?}");
        // Flat bodies have no detail to share.
        let flat = Tensor::zeros([3, 3, n, n], opts) + colour(0.1, 0.2, 0.3);
        let d = shared_detail(&flat, &body).unwrap();
        assert_eq!((d.correlation, d.amplitude), (0.0, 0.0));
        assert!(shared_detail(&grey(&p), &body).is_err());
        assert!(shared_detail(&same, &body[..10]).is_err());
    }

    #[test]
    fn relative_spread_of_equal_independent_and_shifted_rows() {
        tch::manual_seed(3);
        let row = Tensor::randn([1, 500], (Kind::Float, Device::Cpu));
        assert!(relative_spread(&row.repeat([8, 1])) < 1e-6);
        // Independent zero-mean rows: std across rows ≈ RMS ≈ 1.
        let independent = Tensor::randn([400, 500], (Kind::Float, Device::Cpu));
        assert!((relative_spread(&independent) - 1.0).abs() < 0.02);
        // A common offset of 3 with unit noise: std 1 over RMS √10.
        let shifted = &independent + 3.0;
        assert!((relative_spread(&shifted) - 1.0 / 10f64.sqrt()).abs() < 0.01);
    }

    #[test]
    fn histograms_by_hand() {
        // Two pixels: pure red and white.
        let img = Tensor::from_slice(&[1.0f32, 1.0, -1.0, 1.0, -1.0, 1.0]).view([1, 3, 1, 2]);
        let h = colour_histogram(&img);
        assert_eq!(h[(3 * BINS) * BINS], 0.5); // red: (3, 0, 0)
        assert_eq!(h[(3 * BINS + 3) * BINS + 3], 0.5); // white
        assert_eq!(histogram_distance(&h, &h), 0.0);
        let black = colour_histogram(&Tensor::full(
            [1, 3, 1, 1],
            -1.0,
            (Kind::Float, Device::Cpu),
        ));
        assert_eq!(histogram_distance(&h, &black), 1.0);
    }

    #[test]
    fn pixel_diversity_by_hand() {
        let opts = (Kind::Float, Device::Cpu);
        // Black and white: RMS 1 over the one pair.
        let bw = Tensor::cat(
            &[
                Tensor::full([1, 3, 64, 64], -1.0, opts),
                Tensor::full([1, 3, 64, 64], 1.0, opts),
            ],
            0,
        );
        assert!((pixel_diversity(&bw).unwrap() - 1.0).abs() < 1e-6);
        // Three flat images at 0, 0.5, 1 (in [0, 1]): pairs 0.5, 1, 0.5, mean 2/3.
        let three = Tensor::cat(
            &[
                Tensor::full([1, 3, 40, 40], -1.0, opts),
                Tensor::full([1, 3, 40, 40], 0.0, opts),
                Tensor::full([1, 3, 40, 40], 1.0, opts),
            ],
            0,
        );
        assert!((pixel_diversity(&three).unwrap() - 2.0 / 3.0).abs() < 1e-6);
        // Copies of one image are not diverse at all, whatever the image.
        let one = Tensor::rand([1, 3, 32, 32], opts) * 2.0 - 1.0;
        assert!(pixel_diversity(&one.repeat([4, 1, 1, 1])).unwrap() < 1e-7);
        // Half the image differs by 1 in one channel: RMS sqrt(1/6).
        let half = Tensor::full([2, 3, 32, 32], -1.0, opts);
        let _ = half.get(1).get(0).narrow(1, 0, 16).fill_(1.0);
        let expected = (1.0f64 / 6.0).sqrt();
        assert!((pixel_diversity(&half).unwrap() - expected).abs() < 1e-5);
        assert!(pixel_diversity(&half.narrow(0, 0, 1)).is_err());
    }
}
