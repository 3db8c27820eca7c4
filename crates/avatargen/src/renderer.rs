//! The SDF volume renderer of AvatarGen (paper sec. 3.3 and appendix): rays from the
//! render camera, samples in the posed body's box, canonical mapping, body SDF, tri-plane
//! features, the two MLPs, and the integration into feature image, depth and opacity.
//!
//! Samples farther than `cull_margin` from the posed body surface (outside, or deep
//! inside) skip the networks and count as empty when culling is on; with it off every
//! sample is evaluated (the exact twin the tests compare against).

use crate::body_sdf::{points_tensor, ClosestSurface};
use crate::canonical::{inverse_lbs_to_canonical, NearestVertices};
use crate::config::{Config, GeneratorConfig, GeometryMode, PriorSpace};
use crate::decoder::{ColourDecoder, SdfDecoder};
use crate::deformation::ResidualDeformation;
use crate::posed_body::{BodyContext, PosedBodies};
use crate::rays::{camera_rays, ray_box};
use crate::triplane::sample_triplane;
use crate::volume::{composite, compositing_weights, sdf_density, stratified_depths};
use anyhow::Result;
use avatargen_body::model::tensor_to_points;
use avatargen_geometry::vec3::Vec3;
use std::time::{Duration, Instant};
use tch::nn;
use tch::{Kind, Tensor};

/// The learned parts of the field that live beside the tri-plane.
#[derive(Debug)]
pub struct NeuralField {
    pub deformation: Option<ResidualDeformation>,
    pub sdf: SdfDecoder,
    pub colour: ColourDecoder,
    /// log α of σ = sigmoid(−d/α)/α; the log keeps α positive under any update.
    pub log_alpha: Tensor,
    cfg: GeneratorConfig,
    prior_space: PriorSpace,
}

impl NeuralField {
    pub fn new(vs: nn::Path, cfg: &Config) -> Self {
        let g = &cfg.generator;
        let body_dim = avatargen_body::pose::BODY_VECTOR_LEN as i64;
        NeuralField {
            deformation: g
                .residual_deformation
                .then(|| ResidualDeformation::new(&vs / "deformation", g, body_dim)),
            sdf: SdfDecoder::new(&vs / "sdf", g),
            colour: ColourDecoder::new(&vs / "colour", g),
            log_alpha: vs.var("log_alpha", &[1], nn::Init::Const(g.alpha_init.ln())),
            cfg: g.clone(),
            prior_space: cfg.loss.prior_space,
        }
    }

    pub fn alpha(&self) -> Tensor {
        self.log_alpha.exp()
    }

    /// σ, d and f at canonical points (M, 3) with body SDF d_o (M,), from one body's
    /// tri-plane (1, 3, C, R, R).
    pub fn decode(
        &self,
        context: &BodyContext,
        planes: &Tensor,
        canonical: &Tensor,
        body_sdf: &Tensor,
    ) -> (Tensor, Tensor, Tensor) {
        let in_box = context.canonical.bounding_box.to_box(canonical);
        let triplane = sample_triplane(planes, &in_box.unsqueeze(0)).squeeze_dim(0);
        let (sigma, sdf) = match self.cfg.geometry {
            GeometryMode::Sdf => {
                let sdf = body_sdf + self.sdf.forward(&triplane, body_sdf);
                (sdf_density(&sdf, &self.alpha()), sdf)
            }
            GeometryMode::Density => {
                let raw = self.sdf.forward(&triplane, &body_sdf.zeros_like());
                (raw.softplus(), raw)
            }
        };
        (sigma, sdf, self.colour.forward(&triplane))
    }
}

/// How to render.
#[derive(Debug, Clone, Copy)]
pub struct RenderOptions {
    pub resolution: i64,
    /// Random sample positions within each stratum (training) instead of midpoints.
    pub jitter: bool,
    pub cull: bool,
    /// See `GeneratorConfig::body_guided_bounds`.
    pub body_guided_bounds: bool,
    /// Keep per-sample values for the losses (points become leaves with gradients).
    pub sample_data: bool,
    /// Rays per chunk; chunks bound the memory of large renders.
    pub ray_chunk: usize,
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

/// Where the renderer's time goes, for `avatargen bench generator`.
#[derive(Debug, Default, Clone, Copy)]
pub struct RenderTimings {
    pub canonical_mapping: Duration,
    pub body_sdf: Duration,
    pub mlps: Duration,
    pub integration: Duration,
    pub evaluated_samples: usize,
    pub total_samples: usize,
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
    pub timings: RenderTimings,
}

impl Rendered {
    /// The raw RGB image in [−1, 1], (B, 3, r, r).
    pub fn raw_rgb(&self) -> Tensor {
        self.features.narrow(1, 0, 3) * 2.0 - 1.0
    }
}

/// Renders the field for a batch: `planes` (B, 3, C, R, R), the latent `w` per body
/// (B, w_dim) for the deformation network, `body_vectors` (B, 86) posed as `bodies`,
/// `cameras` (B, 25) the render cameras.
#[allow(clippy::too_many_arguments)]
pub fn render(
    field: &NeuralField,
    context: &BodyContext,
    bodies: &PosedBodies,
    planes: &Tensor,
    w: &Tensor,
    body_vectors: &Tensor,
    cameras: &Tensor,
    options: &RenderOptions,
) -> Result<Rendered> {
    let cfg = &field.cfg;
    let r = options.resolution;
    let (origins, dirs, depth_per_distance) = camera_rays(cameras, r);
    let mut timings = RenderTimings::default();
    let mut features = Vec::new();
    let mut depths = Vec::new();
    let mut opacities = Vec::new();
    let mut samples = Vec::new();
    let rays = r * r;
    let chunk = options.ray_chunk.clamp(1, rays as usize) as i64;
    for b in 0..bodies.batch_size() {
        let (lo, hi) = bodies.box_tensors(b, cfg.ray_box_margin, cameras.device());
        let mut body_features = Vec::new();
        let mut body_depths = Vec::new();
        let mut body_opacities = Vec::new();
        let mut start = 0;
        while start < rays {
            let n = chunk.min(rays - start);
            let o = origins.get(b as i64).narrow(0, start, n);
            let d = dirs.get(b as i64).narrow(0, start, n);
            let (mut near, mut far, mut hit) = ray_box(&o, &d, &lo, &hi);
            if options.body_guided_bounds {
                let started = Instant::now();
                let radius = cfg.cull_margin + context.max_edge_length;
                (near, far, hit) = body_band_bounds(
                    &bodies.trees[b],
                    &o,
                    &d,
                    &near,
                    &far,
                    &hit,
                    cfg.samples_per_ray as i64,
                    radius,
                )?;
                timings.canonical_mapping += started.elapsed();
            }
            let (t, deltas) =
                stratified_depths(&near, &far, cfg.samples_per_ray as i64, options.jitter);
            let deltas = deltas * hit.to_kind(Kind::Float).unsqueeze(1);
            let points = (o.unsqueeze(1) + d.unsqueeze(1) * t.unsqueeze(-1)).view([-1, 3]);
            let evaluated = evaluate_samples(
                field,
                context,
                bodies,
                b,
                planes,
                w,
                body_vectors,
                &points,
                &hit,
                options,
                &mut timings,
            )?;
            let started = Instant::now();
            let (weights, opacity) = compositing_weights(&evaluated.sigma.view([n, -1]), &deltas);
            let mut colour = composite(
                &weights,
                &evaluated.features.view([n, cfg.samples_per_ray as i64, -1]),
            );
            let background = background_features(cfg, colour.device());
            colour += (1.0 - opacity.unsqueeze(1)) * background.unsqueeze(0);
            let z = &t
                * depth_per_distance
                    .get(b as i64)
                    .narrow(0, start, n)
                    .unsqueeze(1);
            let depth =
                composite(&weights, &z.unsqueeze(-1)).squeeze_dim(-1) / opacity.clamp_min(1e-6);
            timings.integration += started.elapsed();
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
    let image = |parts: Vec<Tensor>| {
        Tensor::stack(&parts, 0)
            .view([bodies.batch_size() as i64, r, r, -1])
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
        timings,
    })
}

/// The field's values at samples of one body.
pub struct FieldValues {
    pub sigma: Tensor,
    /// d (in the density ablation the raw density output).
    pub sdf: Tensor,
    /// f, (M, feature_channels) in [0, 1].
    pub colour: Tensor,
    pub body_sdf: Tensor,
    pub deformation: Tensor,
    /// x̄ in canonical space (metres).
    pub canonical: Tensor,
}

/// The field at observation-space samples `x` (M, 3) of body `b`, whose nearest vertices
/// and closest surface points were looked up already.
#[allow(clippy::too_many_arguments)]
fn field_values(
    field: &NeuralField,
    context: &BodyContext,
    bodies: &PosedBodies,
    b: usize,
    planes: &Tensor,
    w: &Tensor,
    body_vectors: &Tensor,
    x: &Tensor,
    lookup: &NearestVertices,
    closest: &ClosestSurface,
    timings: &mut RenderTimings,
) -> FieldValues {
    let started = Instant::now();
    let body_sdf = closest.body_sdf(x);
    timings.body_sdf += started.elapsed();
    let started = Instant::now();
    let (weights, offsets) =
        lookup.skinning(&context.model.weights, &bodies.rest_offsets.get(b as i64));
    let transforms = bodies.output.transforms.narrow(0, b as i64, 1);
    let canonical_lbs = inverse_lbs_to_canonical(
        x,
        &weights,
        &offsets,
        &transforms,
        &context.canonical.transforms,
    );
    let deformation = match &field.deformation {
        Some(net) => net.forward(
            x,
            &w.get(b as i64),
            &body_vectors.get(b as i64).to_kind(Kind::Float),
        ),
        None => x.zeros_like(),
    };
    let canonical = &canonical_lbs + &deformation;
    timings.canonical_mapping += started.elapsed();
    let started = Instant::now();
    let (sigma, sdf, colour) = field.decode(
        context,
        &planes.narrow(0, b as i64, 1),
        &canonical,
        &body_sdf,
    );
    timings.mlps += started.elapsed();
    FieldValues {
        sigma,
        sdf,
        colour,
        body_sdf,
        deformation,
        canonical,
    }
}

/// The points as a tensor `x` (M, 3) (a leaf requiring gradients with
/// `requires_grad`), d (M,) and f (M, C) of body `b` at observation-space `points`, e.g.
/// a grid for mesh extraction. No culling: every point is evaluated.
#[allow(clippy::too_many_arguments)]
pub fn field_at_points(
    field: &NeuralField,
    context: &BodyContext,
    bodies: &PosedBodies,
    b: usize,
    planes: &Tensor,
    w: &Tensor,
    body_vectors: &Tensor,
    points: &[Vec3],
    requires_grad: bool,
) -> Result<(Tensor, Tensor, Tensor)> {
    let lookup = NearestVertices::find(&bodies.trees[b], points, field.cfg.knn_k, None)?;
    let closest = ClosestSurface::find(&bodies.bvhs[b], points)?;
    let x = points_tensor(points, planes.device()).set_requires_grad(requires_grad);
    let values = field_values(
        field,
        context,
        bodies,
        b,
        planes,
        w,
        body_vectors,
        &x,
        &lookup,
        &closest,
        &mut RenderTimings::default(),
    );
    Ok((x, values.sdf, values.colour))
}

/// d and f at points given directly in canonical space (the canonical avatar), with
/// the canonical body's SDF as d_o. `planes` is one body's (1, 3, C, R, R).
pub fn canonical_field_at_points(
    field: &NeuralField,
    context: &BodyContext,
    planes: &Tensor,
    points: &[Vec3],
) -> Result<(Tensor, Tensor)> {
    let closest = ClosestSurface::find(&context.canonical_bvh, points)?;
    let x = points_tensor(points, planes.device());
    let body_sdf = closest.body_sdf(&x);
    let (_, sdf, colour) = field.decode(context, planes, &x, &body_sdf);
    Ok((sdf, colour))
}

/// Per-ray near/far narrowed to where the ray passes within `radius` of a body vertex:
/// a pass of `samples` midpoints between the box bounds finds the first and last such
/// sample, and the bounds become one step beyond them. Rays with none are empty.
#[allow(clippy::too_many_arguments)]
fn body_band_bounds(
    tree: &avatargen_geometry::kdtree::KdTree,
    origins: &Tensor,
    dirs: &Tensor,
    near: &Tensor,
    far: &Tensor,
    hit: &Tensor,
    samples: i64,
    radius: f32,
) -> Result<(Tensor, Tensor, Tensor)> {
    let (t, _) = stratified_depths(near, far, samples, false);
    let points = (origins.unsqueeze(1) + dirs.unsqueeze(1) * t.unsqueeze(-1)).view([-1, 3]);
    let points = tensor_to_points(&points);
    let (index, _) = tree.knn_batch(&points, 1, Some(radius))?;
    let t_values = avatargen_body::model::tensor_to_vec_f32(&t);
    let near_values = avatargen_body::model::tensor_to_vec_f32(near);
    let far_values = avatargen_body::model::tensor_to_vec_f32(far);
    let hit_values = Vec::<bool>::try_from(&hit.to_device(tch::Device::Cpu))?;
    let s = samples as usize;
    let rays = near_values.len();
    let mut new_near = vec![0.0f32; rays];
    let mut new_far = vec![0.0f32; rays];
    let mut new_hit = vec![false; rays];
    for ray in 0..rays {
        if !hit_values[ray] {
            continue;
        }
        let row = &index[ray * s..(ray + 1) * s];
        let (Some(first), Some(last)) = (
            row.iter()
                .position(|&i| i != avatargen_geometry::kdtree::FAR_INDEX),
            row.iter()
                .rposition(|&i| i != avatargen_geometry::kdtree::FAR_INDEX),
        ) else {
            continue;
        };
        let step = (far_values[ray] - near_values[ray]) / s as f32;
        new_near[ray] = (t_values[ray * s + first] - step).max(near_values[ray]);
        new_far[ray] = (t_values[ray * s + last] + step).min(far_values[ray]);
        new_hit[ray] = new_far[ray] > new_near[ray];
    }
    let device = near.device();
    Ok((
        Tensor::from_slice(&new_near).to_device(device),
        Tensor::from_slice(&new_far).to_device(device),
        Tensor::from_slice(&new_hit).to_device(device),
    ))
}

/// The feature image's background: `background` on the raw RGB channels (mapped from
/// [−1, 1] to the features' [0, 1]), zero on the others.
fn background_features(cfg: &GeneratorConfig, device: tch::Device) -> Tensor {
    let mut values = vec![0.0f32; cfg.feature_channels];
    for v in values.iter_mut().take(3) {
        *v = (cfg.background + 1.0) / 2.0;
    }
    Tensor::from_slice(&values).to_device(device)
}

struct Evaluated {
    /// σ (S,) for every sample of the chunk, zero where skipped.
    sigma: Tensor,
    /// f (S, C), zero where skipped.
    features: Tensor,
    samples: Option<SampleData>,
}

/// The field at the samples `points` (S, 3) of rays `hit` (R,) of body `b`.
#[allow(clippy::too_many_arguments)]
fn evaluate_samples(
    field: &NeuralField,
    context: &BodyContext,
    bodies: &PosedBodies,
    b: usize,
    planes: &Tensor,
    w: &Tensor,
    body_vectors: &Tensor,
    points: &Tensor,
    hit: &Tensor,
    options: &RenderOptions,
    timings: &mut RenderTimings,
) -> Result<Evaluated> {
    let cfg = &field.cfg;
    let device = points.device();
    let total = points.size()[0];
    let per_ray = cfg.samples_per_ray as i64;
    let started = Instant::now();
    let all_points = tensor_to_points(points);
    let hit_rays: Vec<bool> = Vec::<bool>::try_from(&hit.to_device(tch::Device::Cpu))?;
    // Culling by the nearest vertex first: a sample farther than margin + the longest
    // edge from every vertex is farther than the margin from the surface.
    let radius = options
        .cull
        .then_some(cfg.cull_margin + context.max_edge_length);
    let candidates: Vec<usize> = (0..total as usize)
        .filter(|&i| hit_rays[i / per_ray as usize])
        .collect();
    let candidate_points: Vec<Vec3> = candidates.iter().map(|&i| all_points[i]).collect();
    let lookup = NearestVertices::find(&bodies.trees[b], &candidate_points, cfg.knn_k, radius)?;
    let near: Vec<usize> = (0..candidates.len())
        .filter(|&i| lookup.is_near(i))
        .collect();
    let near_points: Vec<Vec3> = near.iter().map(|&i| candidate_points[i]).collect();
    timings.canonical_mapping += started.elapsed();
    let started = Instant::now();
    let closest = ClosestSurface::find(&bodies.bvhs[b], &near_points)?;
    let kept: Vec<usize> = if options.cull {
        (0..near.len())
            .filter(|&i| closest.distances[i].abs() < cfg.cull_margin)
            .collect()
    } else {
        (0..near.len()).collect()
    };
    let closest = closest.select(&kept);
    let kept_points: Vec<Vec3> = kept.iter().map(|&i| near_points[i]).collect();
    let sample_index: Vec<i64> = kept.iter().map(|&i| candidates[near[i]] as i64).collect();
    let lookup = lookup.select(&kept.iter().map(|&i| near[i]).collect::<Vec<_>>());
    timings.body_sdf += started.elapsed();
    timings.evaluated_samples += kept.len();
    timings.total_samples += total as usize;
    let channels = cfg.feature_channels as i64;
    let mut sigma_all = Tensor::zeros([total], (Kind::Float, device));
    let mut features_all = Tensor::zeros([total, channels], (Kind::Float, device));
    if kept.is_empty() {
        let empty = |shape: &[i64]| Tensor::zeros(shape, (Kind::Float, device));
        return Ok(Evaluated {
            sigma: sigma_all,
            features: features_all,
            samples: options.sample_data.then(|| SampleData {
                points: empty(&[0, 3]),
                leaves: Vec::new(),
                sdf: empty(&[0]),
                body_sdf: empty(&[0]),
                prior_target: empty(&[0]),
                deformation: empty(&[0, 3]),
            }),
        });
    }
    let x = points_tensor(&kept_points, device).set_requires_grad(options.sample_data);
    let values = field_values(
        field,
        context,
        bodies,
        b,
        planes,
        w,
        body_vectors,
        &x,
        &lookup,
        &closest,
        timings,
    );
    let FieldValues {
        sigma,
        sdf,
        colour,
        body_sdf,
        deformation,
        canonical,
    } = values;
    let index = Tensor::from_slice(&sample_index).to_device(device);
    sigma_all = sigma_all.index_put(&[Some(&index)], &sigma, false);
    features_all = features_all.index_put(&[Some(&index)], &colour, false);
    let samples = if options.sample_data {
        let prior_target = match field.prior_space {
            PriorSpace::Observation => body_sdf.shallow_clone(),
            PriorSpace::Canonical => {
                let canonical_points = tensor_to_points(&canonical.detach());
                ClosestSurface::find(&context.canonical_bvh, &canonical_points)?
                    .body_sdf(&canonical)
            }
        };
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
        sigma: sigma_all,
        features: features_all,
        samples,
    })
}
