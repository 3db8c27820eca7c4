//! The two light MLPs on tri-plane features (paper sec. 3.3): the residual SDF
//! Δd = MLP_d(F(x̄), d_o) and the colour features f = MLP_f(F(x̄)), whose first three
//! channels are the raw RGB. In the density ablation MLP_d predicts density instead.

use crate::config::GeneratorConfig;
use tch::nn::{self, Module};
use tch::Tensor;

#[derive(Debug)]
pub struct SdfDecoder {
    hidden: nn::Linear,
    out: nn::Linear,
}

impl SdfDecoder {
    pub fn new(vs: nn::Path, cfg: &GeneratorConfig) -> Self {
        let h = cfg.decoder_hidden as i64;
        let hidden = nn::linear(
            &vs / "hidden",
            cfg.triplane_channels as i64 + 1,
            h,
            Default::default(),
        );
        // Small output: d starts close to the body SDF d_o, which the prior then holds.
        let out = nn::linear(
            &vs / "out",
            h,
            1,
            nn::LinearConfig {
                ws_init: nn::Init::Uniform {
                    lo: -1e-3,
                    up: 1e-3,
                },
                bs_init: Some(nn::Init::Const(0.0)),
                bias: true,
            },
        );
        SdfDecoder { hidden, out }
    }

    /// Sets the output layer to zero, so Δd = 0 and d = d_o (for tests that check the
    /// renderer against the body alone).
    pub fn zero_output(&mut self) {
        tch::no_grad(|| {
            let _ = self.out.ws.zero_();
            if let Some(b) = &mut self.out.bs {
                let _ = b.zero_();
            }
        });
    }

    /// Δd (M,) from features (M, C) and the body SDF d_o (M,).
    pub fn forward(&self, features: &Tensor, body_sdf: &Tensor) -> Tensor {
        let input = Tensor::cat(&[features, &body_sdf.unsqueeze(-1)], -1);
        self.out
            .forward(&self.hidden.forward(&input).softplus())
            .squeeze_dim(-1)
    }
}

#[derive(Debug)]
pub struct ColourDecoder {
    hidden: nn::Linear,
    out: nn::Linear,
}

impl ColourDecoder {
    pub fn new(vs: nn::Path, cfg: &GeneratorConfig) -> Self {
        let h = cfg.decoder_hidden as i64;
        ColourDecoder {
            hidden: nn::linear(
                &vs / "hidden",
                cfg.triplane_channels as i64,
                h,
                Default::default(),
            ),
            out: nn::linear(
                &vs / "out",
                h,
                cfg.feature_channels as i64,
                Default::default(),
            ),
        }
    }

    /// Features f (M, feature_channels) in (−0.001, 1.001), EG3D's squashed sigmoid (so
    /// the extremes stay reachable with finite logits).
    pub fn forward(&self, features: &Tensor) -> Tensor {
        let logits = self.out.forward(&self.hidden.forward(features).softplus());
        logits.sigmoid() * (1.0 + 2e-3) - 1e-3
    }
}
