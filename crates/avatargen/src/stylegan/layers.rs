//! Equalized-learning-rate layers (StyleGAN2-ADA): parameters are stored at unit scale
//! and multiplied by their He constant at run time, so Adam's per-parameter step sizes
//! move every layer at the same relative speed whatever its fan-in.

use super::upfirdn::conv2d_resample_bias;
use serde::{Deserialize, Serialize};
use tch::{nn, Tensor};

/// Leaky ReLU slope used throughout StyleGAN2.
pub const LRELU_SLOPE: f64 = 0.2;

#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq)]
pub enum Activation {
    Linear,
    /// Leaky ReLU (slope 0.2) times sqrt(2), which keeps unit second moment.
    Lrelu,
}

impl Activation {
    /// The gain that restores unit variance after this activation.
    pub fn default_gain(self) -> f64 {
        match self {
            Activation::Linear => 1.0,
            Activation::Lrelu => std::f64::consts::SQRT_2,
        }
    }

    /// `act(x) * default_gain * gain`.
    pub fn apply(self, x: &Tensor, gain: f64) -> Tensor {
        let g = self.default_gain() * gain;
        let y = self.apply_unscaled(x);
        if g == 1.0 {
            y
        } else {
            y * g
        }
    }

    /// `act(x)` without any gain. Both activations are positively homogeneous,
    /// act(g x) = g act(x) for g > 0, so callers fold the gain into the weights and bias
    /// before the activation rather than spend a pass over the output on it.
    pub fn apply_unscaled(self, x: &Tensor) -> Tensor {
        match self {
            Activation::Linear => x.shallow_clone(),
            // One pass (PReLU with a fixed slope), and twice differentiable through
            // autograd, which R1 needs.
            Activation::Lrelu => {
                let slope = Tensor::from_slice(&[LRELU_SLOPE as f32])
                    .to_kind(x.kind())
                    .to_device(x.device());
                x.prelu(&slope)
            }
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct FullyConnectedConfig {
    pub in_features: i64,
    pub out_features: i64,
    pub activation: Activation,
    /// Learning-rate multiplier of weight and bias (0.01 in the mapping network).
    pub lr_multiplier: f64,
    pub bias: bool,
    /// Initial value of the *effective* bias.
    pub bias_init: f64,
}

impl FullyConnectedConfig {
    /// A linear layer with bias 0 and learning-rate multiplier 1.
    pub fn new(in_features: i64, out_features: i64) -> Self {
        FullyConnectedConfig {
            in_features,
            out_features,
            activation: Activation::Linear,
            lr_multiplier: 1.0,
            bias: true,
            bias_init: 0.0,
        }
    }
}

#[derive(Debug)]
pub struct FullyConnected {
    /// (out, in), stored N(0, 1) / lr_multiplier.
    pub weight: Tensor,
    pub bias: Option<Tensor>,
    weight_gain: f64,
    bias_gain: f64,
    activation: Activation,
}

impl FullyConnected {
    pub fn new(vs: nn::Path, cfg: &FullyConnectedConfig) -> Self {
        let lr = cfg.lr_multiplier;
        let weight = vs.randn(
            "weight",
            &[cfg.out_features, cfg.in_features],
            0.0,
            1.0 / lr,
        );
        // Stored as bias_init / lr so the effective bias starts at bias_init whatever
        // the multiplier (StyleGAN3's convention; StyleGAN2-ADA stored it unscaled,
        // which only differs for a non-zero init under lr != 1, a case unused here).
        let bias = cfg.bias.then(|| {
            vs.var(
                "bias",
                &[cfg.out_features],
                nn::Init::Const(cfg.bias_init / lr),
            )
        });
        FullyConnected {
            weight,
            bias,
            weight_gain: lr / (cfg.in_features as f64).sqrt(),
            bias_gain: lr,
            activation: cfg.activation,
        }
    }

    /// The run-time weight multiplier, lr_multiplier / sqrt(fan_in).
    pub fn weight_gain(&self) -> f64 {
        self.weight_gain
    }

    /// `x` (B, in) to (B, out).
    pub fn forward(&self, x: &Tensor) -> Tensor {
        let w = &self.weight * self.weight_gain;
        let y = match &self.bias {
            Some(b) => (b * self.bias_gain).unsqueeze(0).addmm(x, &w.tr()),
            None => x.matmul(&w.tr()),
        };
        self.activation.apply(&y, 1.0)
    }
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Conv2dConfig {
    pub in_channels: i64,
    pub out_channels: i64,
    pub kernel_size: i64,
    pub activation: Activation,
    pub bias: bool,
    /// 1 or 2: FIR upsampling (transposed convolution + filter).
    pub up: i64,
    /// 1 or 2: FIR downsampling (filter + strided convolution).
    pub down: i64,
}

impl Conv2dConfig {
    /// A "same" convolution with bias and no activation or resampling.
    pub fn new(in_channels: i64, out_channels: i64, kernel_size: i64) -> Self {
        Conv2dConfig {
            in_channels,
            out_channels,
            kernel_size,
            activation: Activation::Linear,
            bias: true,
            up: 1,
            down: 1,
        }
    }
}

#[derive(Debug)]
pub struct Conv2d {
    /// (out, in, k, k), stored N(0, 1).
    pub weight: Tensor,
    pub bias: Option<Tensor>,
    weight_gain: f64,
    activation: Activation,
    up: i64,
    down: i64,
}

impl Conv2d {
    pub fn new(vs: nn::Path, cfg: &Conv2dConfig) -> Self {
        let k = cfg.kernel_size;
        assert!(k % 2 == 1, "Conv2d: odd kernel sizes keep the resolution");
        assert!(
            matches!(cfg.up, 1 | 2) && matches!(cfg.down, 1 | 2),
            "Conv2d: up/down must be 1 or 2"
        );
        let weight = vs.randn_standard("weight", &[cfg.out_channels, cfg.in_channels, k, k]);
        let bias = cfg.bias.then(|| vs.zeros("bias", &[cfg.out_channels]));
        Conv2d {
            weight,
            bias,
            weight_gain: 1.0 / ((cfg.in_channels * k * k) as f64).sqrt(),
            activation: cfg.activation,
            up: cfg.up,
            down: cfg.down,
        }
    }

    /// The run-time weight multiplier, 1 / sqrt(in_channels * k * k).
    pub fn weight_gain(&self) -> f64 {
        self.weight_gain
    }

    pub fn forward(&self, x: &Tensor) -> Tensor {
        self.forward_gain(x, 1.0)
    }

    /// Forward with an extra output gain (the residual discriminator halves the
    /// variance of both branches with sqrt(0.5)).
    pub fn forward_gain(&self, x: &Tensor, gain: f64) -> Tensor {
        // act(z) * g = act(g z): the output gain goes on the weight and bias.
        let output_gain = self.activation.default_gain() * gain;
        let w = &self.weight * (self.weight_gain * output_gain);
        let bias = self.bias.as_ref().map(|b| b * output_gain);
        let y = conv2d_resample_bias(x, &w, bias.as_ref(), self.up, self.down, 1);
        self.activation.apply_unscaled(&y)
    }
}
