//! The residual deformation of the canonical mapping (paper eq. 3):
//! Δx̄ = MLP(Embed(x), w, p), fine-grained motion (cloth, wrinkles) on top of the
//! SMPL-guided inverse LBS.

use crate::config::GeneratorConfig;
use tch::nn::{self, Module};
use tch::Tensor;

/// NeRF's positional embedding: x, then sin and cos of 2^k π x for k < frequencies.
pub fn positional_embedding(x: &Tensor, frequencies: usize) -> Tensor {
    let mut parts = vec![x.shallow_clone()];
    for k in 0..frequencies {
        let scaled = x * (std::f64::consts::PI * (1u64 << k) as f64);
        parts.push(scaled.sin());
        parts.push(scaled.cos());
    }
    Tensor::cat(&parts, -1)
}

pub fn embedding_width(frequencies: usize) -> i64 {
    3 * (1 + 2 * frequencies as i64)
}

#[derive(Debug)]
pub struct ResidualDeformation {
    /// First layer split by input: the per-sample embedding, and the per-body (w, p)
    /// part, computed once per body rather than once per sample.
    embed_in: nn::Linear,
    condition_in: nn::Linear,
    hidden: Vec<nn::Linear>,
    out: nn::Linear,
    frequencies: usize,
}

impl ResidualDeformation {
    pub fn new(vs: nn::Path, cfg: &GeneratorConfig, body_dim: i64) -> Self {
        let h = cfg.deformation_hidden as i64;
        let embed_in = nn::linear(
            &vs / "embed_in",
            embedding_width(cfg.deformation_frequencies),
            h,
            Default::default(),
        );
        let condition_in = nn::linear(
            &vs / "condition_in",
            cfg.w_dim as i64 + body_dim,
            h,
            nn::LinearConfig {
                bias: false,
                ..Default::default()
            },
        );
        let hidden = (1..cfg.deformation_layers.max(2) - 1)
            .map(|i| nn::linear(&vs / format!("hidden{i}"), h, h, Default::default()))
            .collect();
        // Zero output layer: the mapping starts as the pure SMPL-guided inverse LBS.
        let out = nn::linear(
            &vs / "out",
            h,
            3,
            nn::LinearConfig {
                ws_init: nn::Init::Const(0.0),
                bs_init: Some(nn::Init::Const(0.0)),
                bias: true,
            },
        );
        ResidualDeformation {
            embed_in,
            condition_in,
            hidden,
            out,
            frequencies: cfg.deformation_frequencies,
        }
    }

    /// Δx̄ (M, 3) for observation-space points `x` (M, 3) of one body with latent `w`
    /// (w_dim,) and body vector `p` (86,).
    pub fn forward(&self, x: &Tensor, w: &Tensor, p: &Tensor) -> Tensor {
        let condition = self
            .condition_in
            .forward(&Tensor::cat(&[w, p], 0).unsqueeze(0));
        let mut h = (self
            .embed_in
            .forward(&positional_embedding(x, self.frequencies))
            + condition)
            .softplus();
        for layer in &self.hidden {
            h = layer.forward(&h).softplus();
        }
        self.out.forward(&h)
    }
}
