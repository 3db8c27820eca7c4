//! The SDF volume renderer of AvatarGen (paper sec. 3.3 and appendix): rays from the
//! render camera, samples in the posed body's box, the neural field at the samples that
//! survive culling, and the integration into feature image, depth and opacity.
//!
//! With culling on, samples farther than `cull_margin` from the posed body surface
//! (outside, or deep inside) skip the networks and count as empty; with it off every
//! sample is evaluated (the exact twin the tests compare against).

use super::rays::{camera_rays, ray_box};
use super::sampling::{
    body_band_bounds, body_band_bounds_on_device, select_samples, stratified_depths, RaySpans,
};
use super::volume::{composite, compositing_weights};
use crate::config::{Config, GeneratorConfig};
use crate::model::device_geometry::{DeviceBody, GeometryBackend, GridSpec};
use crate::model::neural_field::{FieldBatch, FieldValues};
use crate::timing::{stage, Stage};
use anyhow::Result;
use tch::{Kind, Tensor};

/// The renderer's speed-for-exactness switches, from the config (`GeneratorConfig`'s
/// `cull_empty_samples` and `body_guided_bounds`); both leave the image unchanged up to
/// what lies beyond the cull margin.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RenderSwitches {
    /// Samples beyond the cull margin skip the networks.
    pub cull: bool,
    /// Each ray's near/far tighten to where it passes within the cull margin of the
    /// posed body, so the samples concentrate there.
    pub body_guided_bounds: bool,
    /// Where the nearest vertices and d_o are computed; `None`: the default for the
    /// device the render runs on ([`GeometryBackend::default_for`]).
    pub geometry: Option<GeometryBackend>,
}

impl From<&GeneratorConfig> for RenderSwitches {
    fn from(g: &GeneratorConfig) -> Self {
        RenderSwitches {
            cull: g.cull_empty_samples,
            body_guided_bounds: g.body_guided_bounds,
            geometry: g.geometry_backend,
        }
    }
}

/// How to render.
#[derive(Debug, Clone, Copy)]
pub struct RenderOptions {
    pub resolution: i64,
    /// Random sample positions within each stratum (training) instead of midpoints.
    pub jitter: bool,
    /// Keep per-sample values for the losses (points become leaves with gradients).
    pub sample_data: bool,
    /// Rays per chunk; chunks bound the memory of large renders.
    pub ray_chunk: usize,
    pub switches: RenderSwitches,
}

impl RenderOptions {
    /// Pictures: midpoints, at the final neural resolution, in chunks.
    pub fn inference(config: &Config) -> Self {
        RenderOptions {
            resolution: config.generator.neural_resolution_final as i64,
            jitter: false,
            sample_data: false,
            ray_chunk: 16384,
            switches: RenderSwitches::from(&config.generator),
        }
    }

    /// Training at `resolution`: jittered samples, kept for the losses, in one chunk.
    pub fn training(config: &Config, resolution: i64) -> Self {
        RenderOptions {
            resolution,
            jitter: true,
            sample_data: true,
            ray_chunk: usize::MAX,
            switches: RenderSwitches::from(&config.generator),
        }
    }
}

/// Per-sample values the losses need, over all evaluated samples of the batch.
#[derive(Debug)]
pub struct SampleData {
    /// Observation-space positions (M, 3), the concatenation of `leaves`.
    pub points: Tensor,
    /// The per-body (or per-chunk) position tensors the field was evaluated at, leaves
    /// requiring gradients: differentiate with respect to these (∇ₓd for the eikonal).
    pub leaves: Vec<Tensor>,
    /// d (M,) (in the density ablation: the raw density output).
    pub sdf: Tensor,
    /// d_o (M,).
    pub body_sdf: Tensor,
    /// The SDF the prior pulls d towards: d_o, or the canonical body's SDF at x̄.
    pub prior_target: Tensor,
    /// Δx̄ (M, 3) (zeros without residual deformation).
    pub deformation: Tensor,
}

impl SampleData {
    fn empty(device: tch::Device) -> SampleData {
        let empty = |shape: &[i64]| Tensor::zeros(shape, (Kind::Float, device));
        SampleData {
            points: empty(&[0, 3]),
            leaves: Vec::new(),
            sdf: empty(&[0]),
            body_sdf: empty(&[0]),
            prior_target: empty(&[0]),
            deformation: empty(&[0, 3]),
        }
    }

    /// The samples of several bodies (or chunks) as one set, in order.
    fn concatenate(parts: &[SampleData]) -> SampleData {
        let cat = |field: fn(&SampleData) -> &Tensor| {
            Tensor::cat(
                &parts
                    .iter()
                    .map(|p| field(p).shallow_clone())
                    .collect::<Vec<_>>(),
                0,
            )
        };
        SampleData {
            leaves: parts
                .iter()
                .flat_map(|p| p.leaves.iter().map(Tensor::shallow_clone))
                .collect(),
            points: cat(|p| &p.points),
            sdf: cat(|p| &p.sdf),
            body_sdf: cat(|p| &p.body_sdf),
            prior_target: cat(|p| &p.prior_target),
            deformation: cat(|p| &p.deformation),
        }
    }
}

/// How many samples the rays held and how many went through the networks.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct SampleCounts {
    pub evaluated: usize,
    pub total: usize,
}

impl SampleCounts {
    /// The share of samples evaluated, in [0, 1].
    pub fn evaluated_fraction(&self) -> f64 {
        self.evaluated as f64 / self.total.max(1) as f64
    }
}

#[derive(Debug)]
pub struct Rendered {
    /// (B, feature_channels, r, r), background composited.
    pub features: Tensor,
    /// Camera-space depth (B, 1, r, r) of the expected surface, 0 where empty.
    pub depth: Tensor,
    /// Accumulated opacity (B, 1, r, r): the mask.
    pub opacity: Tensor,
    pub samples: Option<SampleData>,
    pub counts: SampleCounts,
}

impl Rendered {
    /// The raw RGB image in [−1, 1], (B, 3, r, r).
    pub fn raw_rgb(&self) -> Tensor {
        self.features.narrow(1, 0, 3) * 2.0 - 1.0
    }
}

/// Renders the field of `batch` from `cameras` (B, 25), the render cameras.
pub fn render(batch: &FieldBatch, cameras: &Tensor, options: &RenderOptions) -> Result<Rendered> {
    let cfg = batch.field.config();
    let r = options.resolution;
    let per_ray = cfg.samples_per_ray as i64;
    let (origins, dirs, depth_per_distance) = camera_rays(cameras, r);
    let background = background_features(cfg, cameras.device());
    let mut counts = SampleCounts::default();
    let mut features = Vec::new();
    let mut depths = Vec::new();
    let mut opacities = Vec::new();
    let mut samples = Vec::new();
    let rays = r * r;
    let chunk = options.ray_chunk.clamp(1, rays as usize) as i64;
    let backend = GeometryBackend::resolve(options.switches.geometry, cameras.device());
    // The jitter is drawn body by body; a shard of a split batch makes and drops the
    // other shards' draws, so each body's jitter is the one the whole batch gives it.
    let (before, after) = crate::batch_shard::samples_around(batch.batch_size() as i64);
    let skip_jitter = |bodies: i64| {
        if options.jitter {
            for _ in 0..bodies {
                let mut start = 0;
                while start < rays {
                    let n = chunk.min(rays - start);
                    let _ =
                        crate::random_stream::rand(&[n, per_ray], (Kind::Float, cameras.device()));
                    start += n;
                }
            }
        }
    };
    skip_jitter(before);
    for b in 0..batch.batch_size() {
        let (lo, hi) = batch
            .bodies
            .box_tensors(b, cfg.ray_box_margin, cameras.device());
        let built;
        let device_body = match backend {
            GeometryBackend::Engine => None,
            GeometryBackend::Device => {
                let spec = GridSpec::for_cull_margin(cfg.cull_margin);
                let margin = cfg.ray_box_margin;
                match batch
                    .bodies
                    .prepared_device_body(b, margin, &spec, cameras.device())
                {
                    Some(prepared) => Some(prepared),
                    None => {
                        built = stage(Stage::Posing, || {
                            DeviceBody::new(batch.bodies, b, margin, &spec, cameras.device())
                        })?;
                        Some(&built)
                    }
                }
            }
        };
        let mut body_features = Vec::new();
        let mut body_depths = Vec::new();
        let mut body_opacities = Vec::new();
        let mut start = 0;
        while start < rays {
            let n = chunk.min(rays - start);
            let o = origins.get(b as i64).narrow(0, start, n);
            let d = dirs.get(b as i64).narrow(0, start, n);
            let (near, far, hit) = ray_box(&o, &d, &lo, &hi);
            let mut spans = RaySpans { near, far, hit };
            if options.switches.body_guided_bounds {
                let radius = cfg.cull_margin + batch.context.max_edge_length;
                spans = stage(Stage::RayBounds, || match device_body {
                    Some(body) => {
                        body_band_bounds_on_device(&body.vertices, &o, &d, &spans, per_ray, radius)
                    }
                    None => {
                        body_band_bounds(&batch.bodies.trees[b], &o, &d, &spans, per_ray, radius)
                    }
                })?;
            }
            let (t, deltas) = stratified_depths(&spans.near, &spans.far, per_ray, options.jitter);
            let deltas = deltas * spans.hit.to_kind(Kind::Float).unsqueeze(1);
            let points = (o.unsqueeze(1) + d.unsqueeze(1) * t.unsqueeze(-1)).view([-1, 3]);
            let evaluated = evaluate_samples(batch, b, &points, &spans.hit, options, device_body)?;
            counts.evaluated += evaluated.count;
            counts.total += points.size()[0] as usize;
            let (colour, depth, opacity) = stage(Stage::Integration, || {
                let (weights, opacity) =
                    compositing_weights(&evaluated.sigma.view([n, -1]), &deltas);
                let mut colour = composite(&weights, &evaluated.features.view([n, per_ray, -1]));
                colour += (1.0 - opacity.unsqueeze(1)) * background.unsqueeze(0);
                let z = &t
                    * depth_per_distance
                        .get(b as i64)
                        .narrow(0, start, n)
                        .unsqueeze(1);
                let depth =
                    composite(&weights, &z.unsqueeze(-1)).squeeze_dim(-1) / opacity.clamp_min(1e-6);
                (colour, depth, opacity)
            });
            body_features.push(colour);
            body_depths.push(depth);
            body_opacities.push(opacity);
            if let Some(s) = evaluated.samples {
                samples.push(s);
            }
            start += n;
        }
        features.push(Tensor::cat(&body_features, 0));
        depths.push(Tensor::cat(&body_depths, 0));
        opacities.push(Tensor::cat(&body_opacities, 0));
    }
    skip_jitter(after);
    let image = |parts: Vec<Tensor>| {
        Tensor::stack(&parts, 0)
            .view([batch.batch_size() as i64, r, r, -1])
            .permute([0, 3, 1, 2])
            .contiguous()
    };
    let samples = options
        .sample_data
        .then(|| SampleData::concatenate(&samples));
    Ok(Rendered {
        features: image(features),
        depth: image(depths.into_iter().map(|d| d.unsqueeze(-1)).collect()),
        opacity: image(opacities.into_iter().map(|d| d.unsqueeze(-1)).collect()),
        samples,
        counts,
    })
}

/// The feature image's background: `background_rgb` (or grey `background`) on the raw
/// RGB channels (mapped from [−1, 1] to the features' [0, 1]), zero on the others.
fn background_features(cfg: &GeneratorConfig, device: tch::Device) -> Tensor {
    let rgb = cfg.background_rgb.unwrap_or([cfg.background; 3]);
    let mut values = vec![0.0f32; cfg.feature_channels];
    for (v, c) in values.iter_mut().zip(rgb) {
        *v = (c + 1.0) / 2.0;
    }
    Tensor::from_slice(&values).to_device(device)
}

struct Evaluated {
    /// σ (S,) for every sample of the chunk, zero where skipped.
    sigma: Tensor,
    /// f (S, C), zero where skipped.
    features: Tensor,
    /// Samples that went through the networks.
    count: usize,
    samples: Option<SampleData>,
}

/// The field at the samples `points` (S, 3) of rays `hit` (R,) of body `b`.
fn evaluate_samples(
    batch: &FieldBatch,
    b: usize,
    points: &Tensor,
    hit: &Tensor,
    options: &RenderOptions,
    device_body: Option<&DeviceBody>,
) -> Result<Evaluated> {
    let device = points.device();
    let total = points.size()[0];
    let channels = batch.field.config().feature_channels as i64;
    let selected = select_samples(batch, b, points, hit, options.switches.cull, device_body)?;
    let sigma_all = Tensor::zeros([total], (Kind::Float, device));
    let features_all = Tensor::zeros([total, channels], (Kind::Float, device));
    if selected.count == 0 {
        return Ok(Evaluated {
            sigma: sigma_all,
            features: features_all,
            count: 0,
            samples: options.sample_data.then(|| SampleData::empty(device)),
        });
    }
    let x = selected.points.set_requires_grad(options.sample_data);
    let values = batch.values(b, &x, selected.lookup.as_ref(), selected.closest.as_ref())?;
    let index = selected.index;
    let sigma = sigma_all.index_put(&[Some(&index)], &values.sigma, false);
    let features = features_all.index_put(&[Some(&index)], &values.colour, false);
    let samples = if options.sample_data {
        let prior_target = batch.prior_target(&values)?;
        let FieldValues {
            sdf,
            body_sdf,
            deformation,
            ..
        } = values;
        Some(SampleData {
            leaves: vec![x.shallow_clone()],
            points: x,
            sdf,
            body_sdf,
            prior_target,
            deformation,
        })
    } else {
        None
    };
    Ok(Evaluated {
        sigma,
        features,
        count: selected.count,
        samples,
    })
}
