//! Modulated convolution (StyleGAN2): a style vector from w scales the input channels of
//! the kernel per sample, and demodulation rescales each output channel back to unit
//! variance, which replaces AdaIN without its droplet artefacts.

use super::layers::{Activation, FullyConnected, FullyConnectedConfig};
use super::upfirdn::{cast, conv2d_resample_bias};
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

impl NoiseMode {
    /// This mode where a network's config keeps its noise inputs, `None` where it
    /// turns them off: the one gate every noise switch of the generator goes through.
    pub fn if_enabled(self, enabled: bool) -> NoiseMode {
        if enabled {
            self
        } else {
            NoiseMode::None
        }
    }
}

impl std::str::FromStr for NoiseMode {
    type Err = anyhow::Error;

    fn from_str(text: &str) -> anyhow::Result<Self> {
        match text {
            "random" => Ok(NoiseMode::Random),
            "const" => Ok(NoiseMode::Const),
            "none" => Ok(NoiseMode::None),
            other => anyhow::bail!("noise {other:?}: expected random, const or none"),
        }
    }
}

fn check_shapes(x: &Tensor, weight: &Tensor, styles: &Tensor) -> (i64, i64, i64, i64, i64, i64) {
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
    (b, i, h, w, o, k)
}

/// Demodulation coefficients (B, O): 1 / ||weight[o] * style||. The norm factorises,
/// sum_ik (w_oik s_i)^2 = sum_i s_i^2 sum_k w_oik^2, so it is a small matmul instead of
/// a pass over the (B, O, I, k, k) kernels.
fn demod_coefficients(weight: &Tensor, styles: &Tensor) -> Tensor {
    let w2 = weight
        .square()
        .sum_dim_intlist([2i64, 3].as_slice(), false, Kind::Float);
    (styles.square().matmul(&w2.tr()) + 1e-8).rsqrt()
}

/// How a modulated convolution treats its kernels and output: demodulation, x2
/// upsampling, and an output gain and bias applied where they cost nothing (in the
/// per-sample kernels and the convolution's own bias for one sample, in one fused
/// multiply-add with the demodulation otherwise).
#[derive(Debug, Clone, Copy)]
pub struct Modulation<'a> {
    pub demodulate: bool,
    /// 1, or 2 to upsample as [`conv2d_resample`] does.
    pub up: i64,
    pub gain: f64,
    pub bias: Option<&'a Tensor>,
}

impl Modulation<'static> {
    /// No gain, no bias.
    pub fn plain(demodulate: bool, up: i64) -> Self {
        Modulation {
            demodulate,
            up,
            gain: 1.0,
            bias: None,
        }
    }
}

/// `gain * conv(x, weight * style) + bias` for `x` (B, I, H, W), the shared `weight`
/// (O, I, k, k) and per-sample `styles` (B, I): each sample's kernel is
/// `weight * style`, normalised per output channel to unit L2 norm when demodulating.
/// Runs [`modulated_conv2d_grouped`] for a single sample and
/// [`modulated_conv2d_batched`] otherwise (the faster one in each case).
pub fn modulated_conv2d(x: &Tensor, weight: &Tensor, styles: &Tensor, m: &Modulation) -> Tensor {
    if x.size()[0] == 1 {
        modulated_conv2d_grouped(x, weight, styles, m)
    } else {
        modulated_conv2d_batched(x, weight, styles, m)
    }
}

/// Per-sample kernels, all samples in one grouped convolution (groups = B).
pub fn modulated_conv2d_grouped(
    x: &Tensor,
    weight: &Tensor,
    styles: &Tensor,
    m: &Modulation,
) -> Tensor {
    let (b, i, h, w, o, k) = check_shapes(x, weight, styles);
    // One (B, O, I) scale carries modulation, demodulation and gain, so the large
    // (B, O, I, k, k) kernel tensor is written once.
    let s = styles.reshape([b, 1, i]) * m.gain;
    let scale = if m.demodulate {
        s * demod_coefficients(weight, styles).reshape([b, o, 1])
    } else {
        s.expand([b, o, i], false)
    };
    let wt = weight.unsqueeze(0) * scale.reshape([b, o, i, 1, 1]);
    let wt = wt.reshape([b * o, i, k, k]);
    if b == 1 {
        // No reshapes: a reshape of a one-sample channels-last tensor keeps a batch stride
        // of C, which oneDNN reads as another layout and runs 5-7x slower.
        return conv2d_resample_bias(x, &wt, m.bias, m.up, 1, 1);
    }
    // The grouped convolution has B * O outputs: the bias repeats per sample.
    let bias = m.bias.map(|bias| bias.repeat([b]));
    let y = conv2d_resample_bias(&x.reshape([1, b * i, h, w]), &wt, bias.as_ref(), m.up, 1, b);
    let (_, _, oh, ow) = y.size4().unwrap();
    y.reshape([b, o, oh, ow])
}

/// The same result with the shared kernel: styles scale the input channels and the
/// demodulation scales the output channels (both commute with the convolution and the
/// FIR resampling). A plain batched convolution is faster than B groups as soon as
/// B > 1, in training (forward + backward) by up to a third on CPU.
pub fn modulated_conv2d_batched(
    x: &Tensor,
    weight: &Tensor,
    styles: &Tensor,
    m: &Modulation,
) -> Tensor {
    let (b, i, _, _, o, _) = check_shapes(x, weight, styles);
    let kind = x.kind();
    let y = conv2d_resample_bias(
        &(x * cast(styles, kind).reshape([b, i, 1, 1])),
        weight,
        None,
        m.up,
        1,
        1,
    );
    // The coefficients are computed in float32 (a sum of many squares) and applied in
    // the activations' kind, with the bias, in one pass.
    let scale = if m.demodulate {
        demod_coefficients(weight, styles) * m.gain
    } else {
        Tensor::full([b, o], m.gain, (Kind::Float, x.device()))
    };
    let scale = cast(&scale, kind).reshape([b, o, 1, 1]);
    match m.bias {
        Some(bias) => cast(bias, kind).reshape([1, o, 1, 1]).addcmul(&y, &scale),
        None if !m.demodulate && m.gain == 1.0 => y,
        None => y * scale,
    }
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
        // act(z) * g = act(g z) (g > 0): the activation's gain is folded into the kernel
        // scale, the bias and the noise, so the output is touched by the noise and the
        // activation only.
        let gain = self.activation.default_gain();
        let bias = &self.bias * gain;
        let modulation = Modulation {
            demodulate: true,
            up: self.up,
            gain,
            bias: Some(&bias),
        };
        let y = modulated_conv2d(x, &self.weight, &styles, &modulation);
        let (b, _, h, w) = y.size4().unwrap();
        let y = match (&self.noise_strength, &self.noise_const, noise_mode) {
            (Some(strength), _, NoiseMode::Random) => {
                // Drawn in float32 whatever the block's kind, so the random stream and the
                // noise images do not depend on the precision.
                // Drawn for the whole batch when it is split over ranks (batch_shard).
                let n = crate::batch_shard::batch_random(
                    b,
                    &[1, h, w],
                    crate::batch_shard::Draw::Normal,
                    (Kind::Float, y.device()),
                );
                let kind = y.kind();
                y + cast(&(n * (strength * gain)), kind)
            }
            (Some(strength), Some(buf), NoiseMode::Const) => {
                assert_eq!(
                    (h, w),
                    (self.resolution, self.resolution),
                    "ModulatedConv2d: Const noise is stored at {0}x{0}, the layer produced {h}x{w}",
                    self.resolution
                );
                let kind = y.kind();
                y + cast(&(buf * (strength * gain)), kind)
            }
            _ => y,
        };
        self.activation.apply_unscaled(&y)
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
        let modulation = Modulation {
            bias: Some(&self.bias),
            ..Modulation::plain(false, 1)
        };
        modulated_conv2d(x, &self.weight, &styles, &modulation)
    }
}
