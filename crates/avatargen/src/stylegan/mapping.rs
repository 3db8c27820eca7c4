//! The mapping network (StyleGAN2-ADA, conditional): z and an embedding of the
//! conditioning vector, each normalised, concatenated, then an MLP to w. Also used with
//! `z_dim = 0` as the discriminator's conditioning map.

use super::layers::{Activation, FullyConnected, FullyConnectedConfig};
use anyhow::{bail, Result};
use serde::{Deserialize, Serialize};
use tch::{nn, Kind, Tensor};

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct MappingConfig {
    /// 0 for a conditioning-only map (the discriminator's).
    pub z_dim: i64,
    /// 25 (camera) for the generator; 0 for unconditional.
    pub c_dim: i64,
    pub w_dim: i64,
    pub num_layers: i64,
    /// 0.01: the mapping moves 100x slower than the synthesis, as StyleGAN2.
    pub lr_multiplier: f64,
    /// Decay of the running mean of w used for truncation; 0 keeps no average.
    pub w_avg_beta: f64,
}

impl MappingConfig {
    pub fn validate(&self) -> Result<()> {
        if self.z_dim < 0 || self.c_dim < 0 || self.z_dim + self.c_dim == 0 {
            bail!(
                "mapping: z_dim ({}) and c_dim ({}) must be >= 0, not both 0",
                self.z_dim,
                self.c_dim
            );
        }
        if self.w_dim <= 0 || self.num_layers < 1 {
            bail!(
                "mapping: w_dim ({}) and num_layers ({}) must be positive",
                self.w_dim,
                self.num_layers
            );
        }
        if self.lr_multiplier.is_nan()
            || self.lr_multiplier <= 0.0
            || !(0.0..1.0).contains(&self.w_avg_beta)
        {
            bail!(
                "mapping: lr_multiplier ({}) must be > 0 and w_avg_beta ({}) in [0, 1)",
                self.lr_multiplier,
                self.w_avg_beta
            );
        }
        Ok(())
    }
}

/// Scales each row to unit mean square, so the input scale of z and c is irrelevant.
pub fn normalize_2nd_moment(x: &Tensor) -> Tensor {
    x * (x.square().mean_dim(1, true, Kind::Float) + 1e-8).rsqrt()
}

#[derive(Debug)]
pub struct Mapping {
    embed: Option<FullyConnected>,
    layers: Vec<FullyConnected>,
    /// Running mean of w, non-trainable but in the VarStore ("w_avg") so checkpoints
    /// carry it; present when `z_dim > 0` and `w_avg_beta > 0`.
    w_avg: Option<Tensor>,
    cfg: MappingConfig,
}

impl Mapping {
    pub fn new(vs: nn::Path, cfg: &MappingConfig) -> Self {
        if let Err(e) = cfg.validate() {
            panic!("{e}");
        }
        // As StyleGAN2-ADA: the camera embedding is w_dim wide and unscaled (lr 1).
        let embed_dim = if cfg.c_dim > 0 { cfg.w_dim } else { 0 };
        let embed = (cfg.c_dim > 0).then(|| {
            FullyConnected::new(
                &vs / "embed",
                &FullyConnectedConfig::new(cfg.c_dim, embed_dim),
            )
        });
        let mut layers = Vec::new();
        let mut width = cfg.z_dim + embed_dim;
        for i in 0..cfg.num_layers {
            layers.push(FullyConnected::new(
                &vs / format!("fc{i}"),
                &FullyConnectedConfig {
                    activation: Activation::Lrelu,
                    lr_multiplier: cfg.lr_multiplier,
                    ..FullyConnectedConfig::new(width, cfg.w_dim)
                },
            ));
            width = cfg.w_dim;
        }
        let w_avg = (cfg.z_dim > 0 && cfg.w_avg_beta > 0.0)
            .then(|| vs.zeros_no_train("w_avg", &[cfg.w_dim]));
        Mapping {
            embed,
            layers,
            w_avg,
            cfg: cfg.clone(),
        }
    }

    pub fn config(&self) -> &MappingConfig {
        &self.cfg
    }

    /// The running mean of w (w_dim), if this map keeps one.
    pub fn w_avg(&self) -> Option<&Tensor> {
        self.w_avg.as_ref()
    }

    /// One w per sample (B, w_dim) with no truncation; `z` is ignored when z_dim = 0
    /// and `c` when c_dim = 0.
    pub fn map_w(&self, z: Option<&Tensor>, c: Option<&Tensor>) -> Tensor {
        let mut parts = Vec::new();
        if self.cfg.z_dim > 0 {
            let z = z.expect("mapping: z is required (z_dim > 0)");
            assert_eq!(
                z.size().last(),
                Some(&self.cfg.z_dim),
                "mapping: z must be (B, {})",
                self.cfg.z_dim
            );
            parts.push(normalize_2nd_moment(&z.to_kind(Kind::Float)));
        }
        if let Some(embed) = &self.embed {
            let c = c.expect("mapping: c is required (c_dim > 0)");
            assert_eq!(
                c.size().last(),
                Some(&self.cfg.c_dim),
                "mapping: c must be (B, {})",
                self.cfg.c_dim
            );
            parts.push(normalize_2nd_moment(
                &embed.forward(&c.to_kind(Kind::Float)),
            ));
        }
        let mut x = if parts.len() == 1 {
            parts.pop().unwrap()
        } else {
            Tensor::cat(&parts, 1)
        };
        for layer in &self.layers {
            x = layer.forward(&x);
        }
        x
    }

    /// `z` (B, z_dim), `c` (B, c_dim) -> ws (B, num_ws, w_dim).
    ///
    /// `update_w_avg` (training mode) moves the running mean of w towards this batch's
    /// mean before truncating. Truncation pulls ws towards w_avg by `truncation_psi`
    /// (1: unchanged, 0: w_avg), for the first `truncation_cutoff` ws only if given.
    pub fn forward(
        &self,
        z: &Tensor,
        c: &Tensor,
        truncation_psi: f64,
        truncation_cutoff: Option<usize>,
        num_ws: i64,
        update_w_avg: bool,
    ) -> Tensor {
        let x = self.map_w(Some(z), Some(c));
        if update_w_avg {
            if let Some(avg) = &self.w_avg {
                let beta = self.cfg.w_avg_beta;
                tch::no_grad(|| {
                    let new = x.detach().mean_dim(0, false, Kind::Float).lerp(avg, beta);
                    avg.shallow_clone().copy_(&new);
                });
            }
        }
        let (b, w_dim) = x.size2().unwrap();
        let ws = x.unsqueeze(1).expand([b, num_ws, w_dim], false);
        if truncation_psi == 1.0 {
            return ws.contiguous();
        }
        let avg = self
            .w_avg
            .as_ref()
            .expect("mapping: truncation needs w_avg (w_avg_beta > 0)");
        let truncated = avg.lerp(&ws, truncation_psi);
        match truncation_cutoff {
            Some(k) if (k as i64) < num_ws => {
                let k = k as i64;
                Tensor::cat(&[truncated.narrow(1, 0, k), ws.narrow(1, k, num_ws - k)], 1)
            }
            _ => truncated,
        }
    }
}
