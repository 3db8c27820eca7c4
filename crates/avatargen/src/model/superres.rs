//! EG3D's super-resolution: two modulated StyleGAN2 blocks that turn the low-resolution
//! neural render (raw RGB + feature image) into the final image, the raw RGB being the
//! starting skip image so the network only has to add detail.

use crate::stylegan::modulated::NoiseMode;
use crate::stylegan::synthesis::{SynthesisBlock, SynthesisBlockConfig};
use crate::stylegan::upfirdn::resize_bilinear_aa;
use anyhow::{bail, Result};
use serde::{Deserialize, Serialize};
use tch::{nn, Tensor};

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct SuperResolutionConfig {
    /// Feature channels of the neural render (32).
    pub in_channels: i64,
    /// Resolution of the neural render at the end of training (128 in the paper, after
    /// growing from 64); it fixes the architecture, see [`SuperResolution`].
    pub in_resolution: i64,
    pub out_resolution: i64,
    pub w_dim: i64,
    /// Widths of the two blocks.
    pub channels: [i64; 2],
    /// Both blocks compute in bfloat16 (EG3D runs them in float16 on GPU).
    #[serde(default)]
    pub bf16: bool,
}

impl SuperResolutionConfig {
    /// How many of the two blocks upsample x2: 2 for a factor >= 4, 1 for 2, 0 for 1.
    pub fn num_up(&self) -> u32 {
        match self.out_resolution / self.in_resolution {
            1 => 0,
            2 => 1,
            _ => 2,
        }
    }

    /// The resolution the first block works at; inputs of any other size are resized to it.
    pub fn work_resolution(&self) -> i64 {
        self.out_resolution >> self.num_up()
    }

    pub fn validate(&self) -> Result<()> {
        let (i, o) = (self.in_resolution, self.out_resolution);
        if i <= 0 || o < i || o % i != 0 || ((o / i) & (o / i - 1)) != 0 {
            bail!("super-resolution: out_resolution {o} must be in_resolution {i} times a power of two");
        }
        if o % 4 != 0 {
            bail!("super-resolution: out_resolution {o} must be a multiple of 4");
        }
        if self.in_channels <= 0 || self.w_dim <= 0 || self.channels.iter().any(|&c| c <= 0) {
            bail!("super-resolution: in_channels, w_dim and channels must be positive");
        }
        Ok(())
    }
}

/// Total factor f = out / in: for f >= 4 the inputs are first resized (bilinear,
/// antialiased) to out/4 and both blocks upsample x2 (EG3D's 8x and 4x models); for
/// f = 2 the first block keeps the resolution and the second upsamples; for f = 1
/// neither does. Inputs of any size are accepted by resizing them to
/// [`SuperResolutionConfig::work_resolution`], so one module serves the whole 64 -> 128
/// growth of the render when `in_resolution` is the final (largest) render size:
/// the early 64^2 renders are upsampled to 128^2 before the blocks, as in EG3D.
#[derive(Debug)]
pub struct SuperResolution {
    pub block0: SynthesisBlock,
    pub block1: SynthesisBlock,
    cfg: SuperResolutionConfig,
}

impl SuperResolution {
    pub fn new(vs: nn::Path, cfg: &SuperResolutionConfig) -> Self {
        if let Err(e) = cfg.validate() {
            panic!("{e}");
        }
        let n = cfg.num_up();
        let r0 = cfg.work_resolution() * if n == 2 { 2 } else { 1 };
        let block0 = SynthesisBlock::new(
            &vs / "block0",
            &SynthesisBlockConfig {
                in_channels: cfg.in_channels,
                out_channels: cfg.channels[0],
                w_dim: cfg.w_dim,
                resolution: r0,
                img_channels: 3,
                up: n == 2,
                bf16: cfg.bf16,
            },
        );
        let block1 = SynthesisBlock::new(
            &vs / "block1",
            &SynthesisBlockConfig {
                in_channels: cfg.channels[0],
                out_channels: cfg.channels[1],
                w_dim: cfg.w_dim,
                resolution: cfg.out_resolution,
                img_channels: 3,
                up: n >= 1,
                bf16: cfg.bf16,
            },
        );
        SuperResolution {
            block0,
            block1,
            cfg: cfg.clone(),
        }
    }

    pub fn config(&self) -> &SuperResolutionConfig {
        &self.cfg
    }

    /// `rgb` (B, 3, r, r) raw image, `features` (B, in_channels, r, r), any r;
    /// `ws` (B, n, w_dim) of which only the last w is used (as EG3D).
    /// Returns the final image (B, 3, out_resolution, out_resolution).
    pub fn forward(
        &self,
        rgb: &Tensor,
        features: &Tensor,
        ws: &Tensor,
        noise_mode: NoiseMode,
    ) -> Tensor {
        let r = self.cfg.work_resolution();
        let rgb = resize_bilinear_aa(rgb, r);
        let x = resize_bilinear_aa(features, r);
        let (b, n, w_dim) = ws
            .size3()
            .expect("SuperResolution: ws must be (B, n, w_dim)");
        let last = ws.narrow(1, n - 1, 1);
        let ws0 = last.expand([b, self.block0.num_ws(), w_dim], false);
        let ws1 = last.expand([b, self.block1.num_ws(), w_dim], false);
        let (x, img) = self.block0.forward(Some(&x), Some(&rgb), &ws0, noise_mode);
        let (_, img) = self.block1.forward(Some(&x), Some(&img), &ws1, noise_mode);
        img
    }
}
