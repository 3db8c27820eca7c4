//! The neural field of AvatarGen (paper sec. 3.3, eq. 4–6): at an observation-space
//! point x of a posed body, the body SDF d_o(x), the canonical point x̄ (canonical
//! mapping), the tri-plane features F(x̄), the SDF d = d_o + Δd with Δd = MLP_d(F(x̄), d_o),
//! the density σ = sigmoid(−d/α)/α with a learnable α, and the colour features
//! f = MLP_f(F(x̄)).

use super::body_context::{BodyContext, PosedBodies};
use super::body_sdf::{points_tensor, ClosestSurface};
use super::canonical_mapping::{canonical_mapping, NearestVertices};
use super::decoders::{ColourDecoder, SdfDecoder};
use super::deformation::ResidualDeformation;
use super::device_geometry::{nearest_vertices, BodySdfSource, DeviceBody, Skinning};
use super::triplane::sample_triplane;
use crate::config::{BodySdfGuidance, Config, GeneratorConfig, GeometryMode, PriorSpace};
use crate::timing::{stage, Stage};
use anyhow::Result;
use avatargen_body::tensors::tensor_to_points;
use avatargen_geometry::vec3::Vec3;
use tch::{nn, Kind, Tensor};

/// The learned parts of the field that live beside the tri-plane.
#[derive(Debug)]
pub struct NeuralField {
    pub deformation: Option<ResidualDeformation>,
    pub sdf: SdfDecoder,
    pub colour: ColourDecoder,
    /// log α of σ = sigmoid(−d/α)/α; the log keeps α positive under any update.
    pub log_alpha: Tensor,
    pub(crate) cfg: GeneratorConfig,
    prior_space: PriorSpace,
}

/// σ = sigmoid(−d/α)/α, the SDF-to-density map of the paper (VolSDF/StyleSDF family).
pub fn sdf_density(sdf: &Tensor, alpha: &Tensor) -> Tensor {
    (-(sdf / alpha)).sigmoid() / alpha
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
            log_alpha: if g.alpha_learnable {
                vs.var("log_alpha", &[1], nn::Init::Const(g.alpha_init.ln()))
            } else {
                // A buffer: saved and averaged like w_avg, never updated by Adam.
                let mut fixed = vs.zeros_no_train("log_alpha", &[1]);
                let _ = tch::no_grad(|| fixed.fill_(g.alpha_init.ln()));
                fixed
            },
            cfg: g.clone(),
            prior_space: cfg.loss.prior_space,
        }
    }

    pub fn config(&self) -> &GeneratorConfig {
        &self.cfg
    }

    pub fn alpha(&self) -> Tensor {
        self.log_alpha.exp()
    }

    /// Puts a learnt α below `alpha_min` back up to it (a projection after the
    /// optimiser's step; the EMA of values at or above the floor stays there too).
    pub fn hold_alpha_floor(&self) {
        if let (true, Some(floor)) = (self.cfg.alpha_learnable, self.cfg.alpha_min) {
            tch::no_grad(|| {
                let _ = self.log_alpha.shallow_clone().clamp_min_(floor.ln());
            });
        }
    }

    /// σ, d and f at canonical points (M, 3) with guiding body SDF d_o (M,) (zeros
    /// when guidance is off), from one body's tri-plane (1, 3, C, R, R).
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
                let predicted = self.sdf.forward(&triplane, body_sdf);
                let sdf = if self.cfg.sdf_residual {
                    body_sdf + predicted
                } else {
                    predicted
                };
                (sdf_density(&sdf, &self.alpha()), sdf)
            }
            GeometryMode::Density => {
                let raw = self.sdf.forward(&triplane, &body_sdf.zeros_like());
                (raw.softplus(), raw)
            }
        };
        (sigma, sdf, self.colour.forward(&triplane))
    }

    /// The raw RGB (B, N, 3) in [0, 1] that the colour branch gives each body's tri-plane
    /// (B, 3, C, R, R) at the same canonical points (N, 3): the seeds' appearances before
    /// any rendering.
    pub fn canonical_colours(
        &self,
        context: &BodyContext,
        planes: &Tensor,
        canonical: &Tensor,
    ) -> Tensor {
        let batch = planes.size()[0];
        let in_box = context
            .canonical
            .bounding_box
            .to_box(&canonical.to_kind(planes.kind()));
        let points = in_box.unsqueeze(0).expand([batch, -1, -1], false);
        let features = sample_triplane(planes, &points);
        self.colour.forward(&features).narrow(-1, 0, 3)
    }
}

/// Up to `count` vertices of the canonical body, evenly spaced through its vertex list,
/// as (N, 3) on the body model's device: points on the canonical avatar's surface (where
/// Δd is small) at which every seed's colours can be compared.
pub fn canonical_surface_points(context: &BodyContext, count: usize) -> Tensor {
    let vertices = &context.canonical.vertices;
    let total = vertices.size()[0];
    let step = (total / count.max(1) as i64).max(1);
    let index = Tensor::arange_start_step(0, total, step, (Kind::Int64, vertices.device()));
    vertices.index_select(0, &index.narrow(0, 0, index.size()[0].min(count as i64)))
}

/// Everything the field is evaluated with for one batch of bodies: the networks, the
/// body context, the posed bodies, and per body its tri-plane, latent and body vector.
pub struct FieldBatch<'a> {
    pub field: &'a NeuralField,
    pub context: &'a BodyContext,
    pub bodies: &'a PosedBodies,
    /// Canonical tri-planes (B, 3, C, R, R).
    pub planes: &'a Tensor,
    /// The latent w per body (B, w_dim), for the deformation network.
    pub w: &'a Tensor,
    /// Body vectors p (B, 86) in the label layout.
    pub body_vectors: &'a Tensor,
}

/// The field's values at samples of one body.
pub struct FieldValues {
    pub sigma: Tensor,
    /// d (in the density ablation the raw density output).
    pub sdf: Tensor,
    /// f, (M, feature_channels) in [0, 1].
    pub colour: Tensor,
    /// d_o (M,).
    pub body_sdf: Tensor,
    /// Δx̄ (M, 3) (zeros without residual deformation).
    pub deformation: Tensor,
    /// x̄ in canonical space (metres).
    pub canonical: Tensor,
}

impl FieldBatch<'_> {
    pub fn batch_size(&self) -> usize {
        self.bodies.batch_size()
    }

    /// The field at observation-space samples `x` (M, 3) of body `b`, whose nearest
    /// vertices and closest surface points were looked up already.
    pub fn values(
        &self,
        b: usize,
        x: &Tensor,
        lookup: &dyn Skinning,
        closest: &dyn BodySdfSource,
    ) -> Result<FieldValues> {
        let body_sdf = stage(Stage::BodySdf, || closest.body_sdf(x));
        let mapped = stage(Stage::CanonicalMapping, || {
            canonical_mapping(self, b, x, lookup)
        });
        let guidance = match self.field.cfg.body_sdf_guidance {
            BodySdfGuidance::Observation => body_sdf.shallow_clone(),
            BodySdfGuidance::Canonical => stage(Stage::BodySdf, || {
                canonical_body_sdf(self.context, &mapped.canonical)
            })?,
            BodySdfGuidance::Off => body_sdf.zeros_like(),
        };
        let (sigma, sdf, colour) = stage(Stage::Mlps, || {
            self.field.decode(
                self.context,
                &self.planes.narrow(0, b as i64, 1),
                &mapped.canonical,
                &guidance,
            )
        });
        Ok(FieldValues {
            sigma,
            sdf,
            colour,
            body_sdf,
            deformation: mapped.deformation,
            canonical: mapped.canonical,
        })
    }

    /// The SDF the body prior pulls d towards (`LossConfig::prior_space`): d_o at the
    /// observation-space samples, or the canonical body's SDF at x̄.
    pub fn prior_target(&self, values: &FieldValues) -> Result<Tensor> {
        Ok(match self.field.prior_space {
            PriorSpace::Observation => values.body_sdf.shallow_clone(),
            PriorSpace::Canonical => canonical_body_sdf(self.context, &values.canonical)?,
        })
    }

    /// The points as a tensor `x` (M, 3) (a leaf requiring gradients with
    /// `requires_grad`), d (M,) and f (M, C) of body `b` at observation-space `points`,
    /// e.g. a grid for mesh extraction. No culling: every point is evaluated.
    pub fn at_points(
        &self,
        b: usize,
        points: &[Vec3],
        requires_grad: bool,
    ) -> Result<(Tensor, Tensor, Tensor)> {
        self.at_points_with(b, points, requires_grad, None)
    }

    /// [`FieldBatch::at_points`] with the geometry of the device backend when `device`
    /// holds body `b`'s ([`DeviceBody`]), of the engine otherwise.
    pub fn at_points_with(
        &self,
        b: usize,
        points: &[Vec3],
        requires_grad: bool,
        device: Option<&DeviceBody>,
    ) -> Result<(Tensor, Tensor, Tensor)> {
        let x = points_tensor(points, self.planes.device()).set_requires_grad(requires_grad);
        let k = self.field.cfg.knn_k;
        let values = match device {
            Some(body) => {
                let lookup = nearest_vertices(&body.vertices, &x, k, None)?;
                self.values(b, &x, &lookup, &body.grid)?
            }
            None => {
                let lookup = NearestVertices::find(&self.bodies.trees[b], points, k, None)?;
                let closest = ClosestSurface::find(&self.bodies.bvhs[b], points)?;
                self.values(b, &x, &lookup, &closest)?
            }
        };
        Ok((x, values.sdf, values.colour))
    }
}

/// The canonical body's SDF at canonical points (M, 3), differentiable in the points
/// (the closest surface points are held fixed).
fn canonical_body_sdf(context: &BodyContext, canonical: &Tensor) -> Result<Tensor> {
    let points = tensor_to_points(&canonical.detach());
    Ok(ClosestSurface::find(&context.canonical_bvh, &points)?.body_sdf(canonical))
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

#[cfg(test)]
mod tests {
    use super::*;
    use avatargen_body::BodyModel;
    use tch::{Device, Kind};

    #[test]
    fn the_alpha_floor_lifts_a_learnt_alpha_below_it_and_leaves_the_rest() {
        let mut config = Config::micro();
        config.generator.alpha_min = Some(0.003);
        let vs = nn::VarStore::new(Device::Cpu);
        let field = NeuralField::new(vs.root(), &config);
        let set_alpha = |alpha: f64| {
            tch::no_grad(|| {
                let _ = field.log_alpha.shallow_clone().fill_(alpha.ln());
            })
        };
        let alpha = || field.alpha().double_value(&[0]);
        for (before, after) in [(0.001, 0.003), (0.0029, 0.003), (0.004, 0.004)] {
            set_alpha(before);
            field.hold_alpha_floor();
            assert!((alpha() - after).abs() < 1e-9, "{before}: {}", alpha());
        }
        // Still a trained variable: the projection changes its value, not its role.
        assert!(field.log_alpha.requires_grad());
        // A fixed α is its own value; the floor does not touch it.
        config.generator.alpha_learnable = false;
        config.generator.alpha_init = 0.003;
        let vs = nn::VarStore::new(Device::Cpu);
        let fixed = NeuralField::new(vs.root(), &config);
        tch::no_grad(|| {
            let _ = fixed.log_alpha.shallow_clone().fill_(0.002f64.ln());
        });
        fixed.hold_alpha_floor();
        assert!((fixed.alpha().double_value(&[0]) - 0.002).abs() < 1e-9);
    }

    #[test]
    fn residual_sdf_is_the_raw_prediction_plus_the_body_sdf() {
        let context = BodyContext::new(BodyModel::load_named("default").unwrap()).unwrap();
        let config = Config::tiny();
        let vs = nn::VarStore::new(Device::Cpu);
        let mut field = NeuralField::new(vs.root(), &config);
        tch::manual_seed(1);
        let c = config.generator.triplane_channels as i64;
        let r = config.generator.triplane_resolution as i64;
        let planes = Tensor::randn([1, 3, c, r, r], (Kind::Float, Device::Cpu));
        let points = Tensor::rand([50, 3], (Kind::Float, Device::Cpu)) * 0.6 - 0.3;
        let body_sdf = Tensor::randn([50], (Kind::Float, Device::Cpu)) * 0.05;
        let (_, d_residual, f1) = field.decode(&context, &planes, &points, &body_sdf);
        field.cfg.sdf_residual = false;
        let (_, d_raw, f2) = field.decode(&context, &planes, &points, &body_sdf);
        assert!(
            (&d_residual - &d_raw - &body_sdf)
                .abs()
                .max()
                .double_value(&[])
                < 1e-6
        );
        assert!(f1.allclose(&f2, 1e-6, 1e-6, false));
    }

    #[test]
    fn canonical_colours_are_each_bodys_decoded_raw_rgb_at_surface_points() {
        let context = BodyContext::new(BodyModel::load_named("default").unwrap()).unwrap();
        let config = Config::tiny();
        let vs = nn::VarStore::new(Device::Cpu);
        let field = NeuralField::new(vs.root(), &config);
        tch::manual_seed(2);
        let c = config.generator.triplane_channels as i64;
        let r = config.generator.triplane_resolution as i64;
        let planes = Tensor::randn([2, 3, c, r, r], (Kind::Float, Device::Cpu));
        let points = canonical_surface_points(&context, 40);
        assert_eq!(points.size(), [40, 3]);
        // Every point is a canonical vertex.
        let vertices = &context.canonical.vertices;
        let nearest = (points.unsqueeze(1) - vertices.unsqueeze(0))
            .square()
            .sum_dim_intlist(-1, false, Kind::Float)
            .min_dim(1, false)
            .0;
        assert!(nearest.max().double_value(&[]) < 1e-12);
        let colours = field.canonical_colours(&context, &planes, &points);
        assert_eq!(colours.size(), [2, 40, 3]);
        for b in 0..2 {
            let (_, _, f) = field.decode(
                &context,
                &planes.narrow(0, b, 1),
                &points,
                &Tensor::zeros([40], (Kind::Float, Device::Cpu)),
            );
            assert!(colours
                .get(b)
                .allclose(&f.narrow(-1, 0, 3), 1e-6, 1e-6, false));
        }
        // Different tri-planes decode to different colours.
        let gap = (colours.get(0) - colours.get(1)).abs().mean(Kind::Float);
        assert!(gap.double_value(&[]) > 1e-3);
    }
}
