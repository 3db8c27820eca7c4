//! Pose-guided canonical mapping (paper sec. 3.2, eq. 2–3): each observation-space
//! sample x takes the skinning weights of its nearest posed-body vertices and is carried
//! by inverse LBS into the canonical Da-pose body, x̄' = LBS⁻¹(x; s*, p); the residual
//! deformation Δx̄ = MLP(Embed(x), w, p) (`deformation.rs`) adds what the body cannot
//! explain (cloth, hair): x̄ = x̄' + Δx̄.

use super::device_geometry::Skinning;
use super::neural_field::FieldBatch;
use anyhow::Result;
use avatargen_body::canonical::observation_to_canonical;
use avatargen_geometry::kdtree::{KdTree, FAR_INDEX};
use avatargen_geometry::vec3::Vec3;
use tch::{Kind, Tensor};

/// The k nearest body vertices of each sample, flat (M * k), sorted by distance.
#[derive(Debug, Clone)]
pub struct NearestVertices {
    pub k: usize,
    pub indices: Vec<u32>,
    pub distances_squared: Vec<f32>,
}

impl NearestVertices {
    /// k-NN of `points` among the tree's vertices; with `radius`, points with no vertex
    /// that close come back with index [`FAR_INDEX`].
    pub fn find(tree: &KdTree, points: &[Vec3], k: usize, radius: Option<f32>) -> Result<Self> {
        let (indices, distances_squared) = tree.knn_batch(points, k, radius)?;
        Ok(NearestVertices {
            k,
            indices,
            distances_squared,
        })
    }

    pub fn len(&self) -> usize {
        self.indices.len() / self.k
    }

    pub fn is_empty(&self) -> bool {
        self.indices.is_empty()
    }

    /// Whether sample `i` has a vertex within the search radius.
    pub fn is_near(&self, i: usize) -> bool {
        self.indices[i * self.k] != FAR_INDEX
    }

    /// The same look-up restricted to the samples `keep` (indices into this one).
    pub fn select(&self, keep: &[usize]) -> NearestVertices {
        let k = self.k;
        let mut indices = Vec::with_capacity(keep.len() * k);
        let mut distances_squared = Vec::with_capacity(keep.len() * k);
        for &i in keep {
            indices.extend_from_slice(&self.indices[i * k..(i + 1) * k]);
            distances_squared.extend_from_slice(&self.distances_squared[i * k..(i + 1) * k]);
        }
        NearestVertices {
            k,
            indices,
            distances_squared,
        }
    }

    /// Per-sample skinning weights (M, 24) and rest offsets (M, 3) from per-vertex ones
    /// (V, 24) and (V, 3). k = 1 takes the nearest vertex's (the paper); k > 1 blends the
    /// neighbours by inverse distance. Neighbours beyond a search radius fall back to the
    /// nearest found (every sample passed here must have one).
    pub fn skinning(&self, vertex_weights: &Tensor, vertex_offsets: &Tensor) -> (Tensor, Tensor) {
        let device = vertex_weights.device();
        let m = self.len() as i64;
        let k = self.k as i64;
        let mut index: Vec<i64> = Vec::with_capacity(self.indices.len());
        let mut blend: Vec<f32> = Vec::with_capacity(self.indices.len());
        for row in 0..self.len() {
            let nearest = self.indices[row * self.k];
            let mut inverse = Vec::with_capacity(self.k);
            for j in 0..self.k {
                let i = self.indices[row * self.k + j];
                let (i, d2) = if i == FAR_INDEX {
                    (nearest, f32::INFINITY)
                } else {
                    (i, self.distances_squared[row * self.k + j])
                };
                index.push(i as i64);
                // 1e-6 m keeps a sample sitting on a vertex from dividing by zero.
                inverse.push(if d2.is_finite() {
                    1.0 / (d2.sqrt() + 1e-6)
                } else {
                    0.0
                });
            }
            let total: f32 = inverse.iter().sum();
            blend.extend(inverse.iter().map(|w| w / total));
        }
        let index = Tensor::from_slice(&index).to_device(device);
        let blend = Tensor::from_slice(&blend).to_device(device).view([m, k, 1]);
        let weights = (vertex_weights.index_select(0, &index).view([m, k, -1]) * &blend)
            .sum_dim_intlist(1, false, Kind::Float);
        let offsets = (vertex_offsets.index_select(0, &index).view([m, k, 3]) * &blend)
            .sum_dim_intlist(1, false, Kind::Float);
        (weights, offsets)
    }
}

/// x̄ and Δx̄ of observation-space samples.
pub struct CanonicalPoints {
    /// x̄ = x̄' + Δx̄ (M, 3), metres in canonical space.
    pub canonical: Tensor,
    /// Δx̄ (M, 3); zeros without residual deformation.
    pub deformation: Tensor,
}

/// x̄ for samples `x` (M, 3) of body `b` of `batch`, whose nearest posed vertices are
/// `lookup` (from either geometry backend). Differentiable in x and in the deformation network (the look-up itself is
/// held fixed).
pub fn canonical_mapping(
    batch: &FieldBatch,
    b: usize,
    x: &Tensor,
    lookup: &dyn Skinning,
) -> CanonicalPoints {
    let context = batch.context;
    let bodies = batch.bodies;
    let (mut weights, offsets) =
        lookup.skinning(&context.model.weights, &bodies.rest_offsets.get(b as i64));
    if !batch.field.cfg.inverse_skinning {
        // All weight on the root: only the body's global rigid transform is undone.
        weights = weights.zeros_like();
        let _ = weights.narrow(1, 0, 1).fill_(1.0);
    }
    let by_lbs = observation_to_canonical(
        &x.unsqueeze(0),
        &weights.unsqueeze(0),
        &offsets.unsqueeze(0),
        &bodies.output.transforms.narrow(0, b as i64, 1),
        &context.canonical.transforms,
    )
    .squeeze_dim(0);
    let deformation = match &batch.field.deformation {
        Some(net) => net.forward(
            x,
            &batch.w.get(b as i64),
            &batch.body_vectors.get(b as i64).to_kind(Kind::Float),
        ),
        None => x.zeros_like(),
    };
    CanonicalPoints {
        canonical: by_lbs + &deformation,
        deformation,
    }
}
