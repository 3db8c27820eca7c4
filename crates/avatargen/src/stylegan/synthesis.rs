//! StyleGAN2 synthesis network ("skip" architecture): a learned 4x4 constant, one block
//! per resolution doubling, and the output accumulated from every block's ToRGB. Here
//! it produces EG3D's tri-plane, `out_channels` = 3 planes x C features.

use super::modulated::{ModulatedConv2d, ModulatedConvConfig, NoiseMode, ToRgb, ToRgbConfig};
use super::upfirdn::{block_input, cast, upsample2d};
use anyhow::{bail, Result};
use serde::{Deserialize, Serialize};
use tch::{nn, Kind, Tensor};

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct SynthesisConfig {
    pub w_dim: i64,
    /// Output (tri-plane) resolution, a power of two >= 4.
    pub resolution: i64,
    /// 96 = 3 planes x 32 features in the paper.
    pub out_channels: i64,
    pub channel_base: i64,
    pub channel_max: i64,
    /// How many of the highest-resolution blocks compute in bfloat16 (StyleGAN2's
    /// `num_fp16_res`; bfloat16 keeps float32's range, so no clamping is needed).
    /// Parameters and the skip image stay float32.
    #[serde(default)]
    pub bf16_blocks: i64,
}

impl SynthesisConfig {
    pub fn validate(&self) -> Result<()> {
        let r = self.resolution;
        if r < 4 || (r & (r - 1)) != 0 {
            bail!("synthesis: resolution {r} must be a power of two >= 4");
        }
        if self.w_dim <= 0
            || self.out_channels <= 0
            || self.channel_base <= 0
            || self.channel_max <= 0
        {
            bail!("synthesis: w_dim, out_channels, channel_base and channel_max must be positive");
        }
        Ok(())
    }

    /// Feature channels of the block at resolution `res`: min(channel_base / res, channel_max).
    pub fn channels_at(&self, res: i64) -> i64 {
        (self.channel_base / res).min(self.channel_max).max(1)
    }

    /// 4, 8, ..., resolution.
    pub fn block_resolutions(&self) -> Vec<i64> {
        let mut v = vec![4];
        while *v.last().unwrap() < self.resolution {
            v.push(v.last().unwrap() * 2);
        }
        v
    }

    /// Number of ws the network consumes: one per conv plus the last ToRGB
    /// (14 at 256^2, 10 at 64^2).
    pub fn num_ws(&self) -> i64 {
        2 * (self.block_resolutions().len() as i64 - 1) + 1 + 1
    }
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct SynthesisBlockConfig {
    /// 0 for the first block, which starts from a learned constant.
    pub in_channels: i64,
    pub out_channels: i64,
    pub w_dim: i64,
    /// Output resolution of the block.
    pub resolution: i64,
    /// Channels of the skip image (3 for RGB, the tri-plane width in the backbone).
    pub img_channels: i64,
    /// Whether the first conv (and the skip image) doubles the resolution.
    pub up: bool,
    /// Compute in bfloat16 (features come out bfloat16, the skip image float32).
    #[serde(default)]
    pub bf16: bool,
}

/// Two modulated 3x3 convs (one after the constant in the 4x4 block) and a ToRGB whose
/// output is added to the (upsampled) skip image.
#[derive(Debug)]
pub struct SynthesisBlock {
    /// (C, 4, 4) learned input of the first block, N(0, 1).
    pub constant: Option<Tensor>,
    pub conv0: Option<ModulatedConv2d>,
    pub conv1: ModulatedConv2d,
    pub torgb: ToRgb,
    up: bool,
    kind: Kind,
}

impl SynthesisBlock {
    pub fn new(vs: nn::Path, cfg: &SynthesisBlockConfig) -> Self {
        let r = cfg.resolution;
        let (constant, conv0) = if cfg.in_channels == 0 {
            (
                Some(vs.randn_standard("const", &[cfg.out_channels, r, r])),
                None,
            )
        } else {
            let c = ModulatedConvConfig {
                up: if cfg.up { 2 } else { 1 },
                ..ModulatedConvConfig::new(cfg.in_channels, cfg.out_channels, cfg.w_dim, r)
            };
            (None, Some(ModulatedConv2d::new(&vs / "conv0", &c)))
        };
        let conv1 = ModulatedConv2d::new(
            &vs / "conv1",
            &ModulatedConvConfig::new(cfg.out_channels, cfg.out_channels, cfg.w_dim, r),
        );
        let torgb = ToRgb::new(
            &vs / "torgb",
            &ToRgbConfig {
                in_channels: cfg.out_channels,
                out_channels: cfg.img_channels,
                w_dim: cfg.w_dim,
            },
        );
        SynthesisBlock {
            constant,
            conv0,
            conv1,
            torgb,
            up: cfg.up && cfg.in_channels > 0,
            kind: if cfg.bf16 {
                Kind::BFloat16
            } else {
                Kind::Float
            },
        }
    }

    /// ws this block reads: its convs and its ToRGB.
    pub fn num_ws(&self) -> i64 {
        self.num_conv() + 1
    }

    /// Convs in this block; the next block starts this many ws further on, so the
    /// ToRGB shares its w with the next block's first conv (as StyleGAN2).
    pub fn num_conv(&self) -> i64 {
        if self.conv0.is_some() {
            2
        } else {
            1
        }
    }

    /// `x` (B, in, r/2, r/2) or None for the first block, `img` the skip image so far,
    /// `ws` (B, num_ws, w_dim). Returns the features and the updated skip image.
    pub fn forward(
        &self,
        x: Option<&Tensor>,
        img: Option<&Tensor>,
        ws: &Tensor,
        noise_mode: NoiseMode,
    ) -> (Tensor, Tensor) {
        assert_eq!(
            ws.size()[1],
            self.num_ws(),
            "SynthesisBlock: wrong number of ws"
        );
        let w = |i: i64| ws.select(1, i);
        // Channels-last in the block's kind: see `upfirdn` for why.
        let prepare = |x: &Tensor| block_input(x, self.kind);
        let (x, next) = match (&self.constant, &self.conv0) {
            (Some(c), _) => {
                let b = ws.size()[0];
                let x = c.unsqueeze(0).expand([b, -1, -1, -1], false);
                (self.conv1.forward(&prepare(&x), &w(0), noise_mode), 1)
            }
            (None, Some(conv0)) => {
                let x = x.expect("SynthesisBlock: input features required after the first block");
                let x = conv0.forward(&prepare(x), &w(0), noise_mode);
                (self.conv1.forward(&x, &w(1), noise_mode), 2)
            }
            (None, None) => unreachable!(),
        };
        let y = cast(&self.torgb.forward(&x, &w(next)), Kind::Float);
        let img = match img {
            Some(img) if self.up => upsample2d(img) + y,
            Some(img) => img + y,
            None => y,
        };
        (x, img)
    }
}

#[derive(Debug)]
pub struct Synthesis {
    pub blocks: Vec<SynthesisBlock>,
    cfg: SynthesisConfig,
}

impl Synthesis {
    pub fn new(vs: nn::Path, cfg: &SynthesisConfig) -> Self {
        if let Err(e) = cfg.validate() {
            panic!("{e}");
        }
        let resolutions = cfg.block_resolutions();
        let first_bf16 = resolutions.len() as i64 - cfg.bf16_blocks.max(0);
        let blocks = resolutions
            .into_iter()
            .enumerate()
            .map(|(index, r)| {
                let in_channels = if r == 4 { 0 } else { cfg.channels_at(r / 2) };
                SynthesisBlock::new(
                    &vs / format!("b{r}"),
                    &SynthesisBlockConfig {
                        in_channels,
                        out_channels: cfg.channels_at(r),
                        w_dim: cfg.w_dim,
                        resolution: r,
                        img_channels: cfg.out_channels,
                        up: true,
                        bf16: index as i64 >= first_bf16,
                    },
                )
            })
            .collect();
        Synthesis {
            blocks,
            cfg: cfg.clone(),
        }
    }

    pub fn config(&self) -> &SynthesisConfig {
        &self.cfg
    }

    pub fn num_ws(&self) -> i64 {
        self.cfg.num_ws()
    }

    /// `ws` (B, num_ws, w_dim) -> (B, out_channels, resolution, resolution).
    pub fn forward(&self, ws: &Tensor, noise_mode: NoiseMode) -> Tensor {
        let size = ws.size();
        assert!(
            size.len() == 3 && size[1] == self.num_ws() && size[2] == self.cfg.w_dim,
            "Synthesis: ws must be (B, {}, {}), got {size:?}",
            self.num_ws(),
            self.cfg.w_dim
        );
        let mut x: Option<Tensor> = None;
        let mut img: Option<Tensor> = None;
        let mut w_idx = 0;
        for block in &self.blocks {
            let block_ws = ws.narrow(1, w_idx, block.num_ws());
            let (nx, nimg) = block.forward(x.as_ref(), img.as_ref(), &block_ws, noise_mode);
            x = Some(nx);
            img = Some(nimg);
            w_idx += block.num_conv();
        }
        img.unwrap()
    }
}
