//! Modulated convolution (StyleGAN2): a style vector from w scales the input channels of
//! the kernel per sample, and demodulation rescales each output channel back to unit
//! variance, which replaces AdaIN without its droplet artefacts.

use super::layers::{bias_act, Activation, FullyConnected, FullyConnectedConfig};
use super::upfirdn::conv2d_resample;
use serde::{Deserialize, Serialize};
use tch::{nn, Kind, Tensor};

/// Per-pixel noise of the synthesis layers.
#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq, Eq)]
pub enum NoiseMode {
    /// Fresh N(0, 1) noise every call (training).
    Random,
    /// The layer's stored noise image, so a seed always gives the same picture.
    Const,
    /// No noise.
    None,
}

/// Modulated convolution of `x` (B, I, H, W) with the shared `weight` (O, I, k, k) and
/// per-sample `styles` (B, I). Each sample's kernel is `weight * style`, normalised per
/// output channel to unit L2 norm when `demodulate`; all samples run as one grouped
/// convolution (groups = B). `up` = 2 upsamples as [`conv2d_resample`] does.
pub fn modulated_conv2d(
    x: &Tensor,
    weight: &Tensor,
    styles: &Tensor,
    demodulate: bool,
    up: i64,
) -> Tensor {
    let (b, i, h, w) = x.size4().expect("modulated_conv2d: x must be NCHW");
    let (o, wi, k, _) = weight
        .size4()
        .expect("modulated_conv2d: weight must be OIHW");
    assert_eq!(
        wi, i,
        "modulated_conv2d: weight has {wi} input channels, x has {i}"
    );
    assert_eq!(
        styles.size(),
        [b, i],
        "modulated_conv2d: styles must be (B, I)"
    );
    let mut wt = weight.unsqueeze(0) * styles.reshape([b, 1, i, 1, 1]);
    if demodulate {
        let d = (wt
            .square()
            .sum_dim_intlist([2i64, 3, 4].as_slice(), false, Kind::Float)
            + 1e-8)
            .rsqrt();
        wt = wt * d.reshape([b, o, 1, 1, 1]);
    }
    let y = conv2d_resample(
        &x.reshape([1, b * i, h, w]),
        &wt.reshape([b * o, i, k, k]),
        up,
        1,
        b,
    );
    let (_, _, oh, ow) = y.size4().unwrap();
    y.reshape([b, o, oh, ow])
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct ModulatedConvConfig {
    pub in_channels: i64,
    pub out_channels: i64,
    pub w_dim: i64,
    /// Output resolution (the size of the stored noise image).
    pub resolution: i64,
    pub kernel_size: i64,
    /// 1, or 2 to upsample (transposed convolution + FIR filter, as StyleGAN2).
    pub up: i64,
    pub use_noise: bool,
    pub activation: Activation,
}

impl ModulatedConvConfig {
    /// A 3x3 lrelu layer with noise and no resampling.
    pub fn new(in_channels: i64, out_channels: i64, w_dim: i64, resolution: i64) -> Self {
        ModulatedConvConfig {
            in_channels,
            out_channels,
            w_dim,
            resolution,
            kernel_size: 3,
            up: 1,
            use_noise: true,
            activation: Activation::Lrelu,
        }
    }
}

/// StyleGAN2's synthesis layer: affine(w) -> styles, modulated + demodulated conv,
/// noise with a learned strength, bias, activation.
#[derive(Debug)]
pub struct ModulatedConv2d {
    pub affine: FullyConnected,
    /// (O, I, k, k), N(0, 1); no He gain is needed because demodulation normalises it.
    pub weight: Tensor,
    pub bias: Tensor,
    /// Learned scalar, initialised to 0 so noise is phased in by training.
    pub noise_strength: Option<Tensor>,
    /// Non-trainable (R, R) buffer in the VarStore, so checkpoints reproduce images.
    pub noise_const: Option<Tensor>,
    resolution: i64,
    up: i64,
    activation: Activation,
}

impl ModulatedConv2d {
    pub fn new(vs: nn::Path, cfg: &ModulatedConvConfig) -> Self {
        assert!(
            matches!(cfg.up, 1 | 2),
            "ModulatedConv2d: up must be 1 or 2"
        );
        let affine = FullyConnected::new(
            &vs / "affine",
            &FullyConnectedConfig {
                // Styles start at 1, so the initial kernel is the raw weight.
                bias_init: 1.0,
                ..FullyConnectedConfig::new(cfg.w_dim, cfg.in_channels)
            },
        );
        let k = cfg.kernel_size;
        let weight = vs.randn_standard("weight", &[cfg.out_channels, cfg.in_channels, k, k]);
        let bias = vs.zeros("bias", &[cfg.out_channels]);
        let (noise_strength, noise_const) = if cfg.use_noise {
            let r = cfg.resolution;
            let buf = Tensor::randn([r, r], (Kind::Float, vs.device()));
            (
                Some(vs.zeros("noise_strength", &[])),
                Some(vs.add("noise_const", buf, false)),
            )
        } else {
            (None, None)
        };
        ModulatedConv2d {
            affine,
            weight,
            bias,
            noise_strength,
            noise_const,
            resolution: cfg.resolution,
            up: cfg.up,
            activation: cfg.activation,
        }
    }

    /// `x` (B, I, r, r), `w` (B, w_dim) -> (B, O, r * up, r * up).
    pub fn forward(&self, x: &Tensor, w: &Tensor, noise_mode: NoiseMode) -> Tensor {
        let styles = self.affine.forward(w);
        let mut y = modulated_conv2d(x, &self.weight, &styles, true, self.up);
        if let (Some(strength), Some(buf)) = (&self.noise_strength, &self.noise_const) {
            let (b, _, h, w) = y.size4().unwrap();
            match noise_mode {
                NoiseMode::Random => {
                    let n = Tensor::randn([b, 1, h, w], (y.kind(), y.device()));
                    y = y + n * strength;
                }
                NoiseMode::Const => {
                    assert_eq!(
                        (h, w),
                        (self.resolution, self.resolution),
                        "ModulatedConv2d: Const noise is stored at {0}x{0}, the layer produced {h}x{w}",
                        self.resolution
                    );
                    y = y + buf * strength;
                }
                NoiseMode::None => {}
            }
        }
        bias_act(&y, Some(&self.bias), self.activation, 1.0)
    }
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct ToRgbConfig {
    pub in_channels: i64,
    pub out_channels: i64,
    pub w_dim: i64,
}

/// 1x1 modulated convolution without demodulation: the output's scale must stay free
/// because it is the image (or tri-plane) itself.
#[derive(Debug)]
pub struct ToRgb {
    pub affine: FullyConnected,
    /// (O, I, 1, 1), N(0, 1).
    pub weight: Tensor,
    pub bias: Tensor,
    weight_gain: f64,
}

impl ToRgb {
    pub fn new(vs: nn::Path, cfg: &ToRgbConfig) -> Self {
        let affine = FullyConnected::new(
            &vs / "affine",
            &FullyConnectedConfig {
                bias_init: 1.0,
                ..FullyConnectedConfig::new(cfg.w_dim, cfg.in_channels)
            },
        );
        let weight = vs.randn_standard("weight", &[cfg.out_channels, cfg.in_channels, 1, 1]);
        let bias = vs.zeros("bias", &[cfg.out_channels]);
        ToRgb {
            affine,
            weight,
            bias,
            weight_gain: 1.0 / (cfg.in_channels as f64).sqrt(),
        }
    }

    /// `x` (B, I, r, r), `w` (B, w_dim) -> (B, O, r, r).
    pub fn forward(&self, x: &Tensor, w: &Tensor) -> Tensor {
        // Without demodulation the He gain goes on the styles (cheaper than the weight).
        let styles = self.affine.forward(w) * self.weight_gain;
        let y = modulated_conv2d(x, &self.weight, &styles, false, 1);
        bias_act(&y, Some(&self.bias), Activation::Linear, 1.0)
    }
}
