//! StyleGAN2's residual discriminator: downsampling residual blocks from the input
//! resolution to 4x4, a minibatch-std epilogue, and StyleGAN2-ADA's projection onto the
//! conditioning embedding.

use super::dual::dual_input;
use super::minibatch_std::minibatch_std;
use super::DiscriminatorConfig;
use crate::stylegan::layers::{
    Activation, Conv2d, Conv2dConfig, FullyConnected, FullyConnectedConfig,
};
use crate::stylegan::mapping::{Mapping, MappingConfig};
use crate::stylegan::upfirdn::{block_input, cast};
use tch::{nn, Kind, Tensor};

/// Residual block: (fromRGB on the first), conv 3x3, conv 3x3 with FIR downsampling,
/// plus a 1x1 downsampled skip; both branches scaled by sqrt(0.5) to keep the variance.
#[derive(Debug)]
pub struct DiscriminatorBlock {
    pub fromrgb: Option<Conv2d>,
    pub conv0: Conv2d,
    pub conv1: Conv2d,
    pub skip: Conv2d,
    kind: Kind,
}

impl DiscriminatorBlock {
    /// `in_channels` = 0 for the first block, which reads the image.
    pub fn new(
        vs: nn::Path,
        in_channels: i64,
        tmp_channels: i64,
        out_channels: i64,
        img_channels: i64,
        bf16: bool,
    ) -> Self {
        let lrelu = |i, o, k| Conv2dConfig {
            activation: Activation::Lrelu,
            ..Conv2dConfig::new(i, o, k)
        };
        let fromrgb = (in_channels == 0)
            .then(|| Conv2d::new(&vs / "fromrgb", &lrelu(img_channels, tmp_channels, 1)));
        let conv0 = Conv2d::new(&vs / "conv0", &lrelu(tmp_channels, tmp_channels, 3));
        let conv1 = Conv2d::new(
            &vs / "conv1",
            &Conv2dConfig {
                down: 2,
                ..lrelu(tmp_channels, out_channels, 3)
            },
        );
        let skip = Conv2d::new(
            &vs / "skip",
            &Conv2dConfig {
                bias: false,
                down: 2,
                ..Conv2dConfig::new(tmp_channels, out_channels, 1)
            },
        );
        DiscriminatorBlock {
            fromrgb,
            conv0,
            conv1,
            skip,
            kind: if bf16 { Kind::BFloat16 } else { Kind::Float },
        }
    }

    /// Features in this block's kind (float32 or bfloat16).
    pub fn forward(&self, x: Option<&Tensor>, img: &Tensor) -> Tensor {
        let prepare = |x: &Tensor| block_input(x, self.kind);
        let x = match (&self.fromrgb, x) {
            (Some(f), _) => f.forward(&prepare(img)),
            (None, Some(x)) => prepare(x),
            (None, None) => panic!("DiscriminatorBlock: features required after the first block"),
        };
        let half = std::f64::consts::FRAC_1_SQRT_2;
        let y = self.skip.forward_gain(&x, half);
        let x = self.conv0.forward(&x);
        y + self.conv1.forward_gain(&x, half)
    }
}

/// 4x4 head: minibatch std, conv, FC, and the output FC to cmap_dim (or 1).
#[derive(Debug)]
pub struct DiscriminatorEpilogue {
    pub conv: Conv2d,
    pub fc: FullyConnected,
    pub out: FullyConnected,
    mbstd: (i64, i64),
}

impl DiscriminatorEpilogue {
    /// `mbstd` = (group size, appended channels) of the minibatch-std layer.
    pub fn new(vs: nn::Path, channels: i64, out_dim: i64, mbstd: (i64, i64)) -> Self {
        let conv = Conv2d::new(
            &vs / "conv",
            &Conv2dConfig {
                activation: Activation::Lrelu,
                ..Conv2dConfig::new(channels + mbstd.1, channels, 3)
            },
        );
        let fc = FullyConnected::new(
            &vs / "fc",
            &FullyConnectedConfig {
                activation: Activation::Lrelu,
                ..FullyConnectedConfig::new(channels * 16, channels)
            },
        );
        let out = FullyConnected::new(&vs / "out", &FullyConnectedConfig::new(channels, out_dim));
        DiscriminatorEpilogue {
            conv,
            fc,
            out,
            mbstd,
        }
    }

    /// (B, C, 4, 4) -> (B, out_dim), before the projection.
    pub fn forward(&self, x: &Tensor) -> Tensor {
        let x = minibatch_std(x, self.mbstd.0, self.mbstd.1);
        let x = self.conv.forward(&x);
        self.out.forward(&self.fc.forward(&x.flatten(1, -1)))
    }
}

#[derive(Debug)]
pub struct Discriminator {
    pub blocks: Vec<DiscriminatorBlock>,
    /// Conditioning map c -> cmap (a mapping network without z or w_avg).
    pub mapping: Option<Mapping>,
    pub epilogue: DiscriminatorEpilogue,
    cfg: DiscriminatorConfig,
}

impl Discriminator {
    pub fn new(vs: nn::Path, cfg: &DiscriminatorConfig) -> Self {
        if let Err(e) = cfg.validate() {
            panic!("{e}");
        }
        let resolutions = cfg.block_resolutions();
        let bf16_blocks = cfg.bf16_blocks.max(0) as usize;
        let blocks = resolutions
            .into_iter()
            .enumerate()
            .map(|(index, r)| {
                let in_channels = if r == cfg.resolution {
                    0
                } else {
                    cfg.channels_at(r)
                };
                DiscriminatorBlock::new(
                    &vs / format!("b{r}"),
                    in_channels,
                    cfg.channels_at(r),
                    cfg.channels_at(r / 2),
                    cfg.in_channels,
                    index < bf16_blocks,
                )
            })
            .collect();
        let cmap_dim = cfg.cmap_dim();
        let mapping = (cfg.c_dim > 0).then(|| {
            Mapping::new(
                &vs / "mapping",
                &MappingConfig {
                    z_dim: 0,
                    c_dim: cfg.c_dim,
                    w_dim: cmap_dim,
                    num_layers: cfg.mapping_layers,
                    lr_multiplier: cfg.mapping_lr_multiplier,
                    w_avg_beta: 0.0,
                },
            )
        });
        let out_dim = if cfg.c_dim > 0 { cmap_dim } else { 1 };
        let epilogue = DiscriminatorEpilogue::new(
            &vs / "b4",
            cfg.channels_at(4),
            out_dim,
            (cfg.mbstd_group, cfg.mbstd_channels),
        );
        Discriminator {
            blocks,
            mapping,
            epilogue,
            cfg: cfg.clone(),
        }
    }

    pub fn config(&self) -> &DiscriminatorConfig {
        &self.cfg
    }

    /// Image features before the projection: (B, cmap_dim), or (B, 1) unconditional.
    pub fn features(&self, img: &Tensor) -> Tensor {
        let size = img.size();
        let r = self.cfg.resolution;
        assert!(
            size.len() == 4 && size[1] == self.cfg.in_channels && size[2] == r && size[3] == r,
            "Discriminator: input must be (B, {}, {r}, {r}), got {size:?}",
            self.cfg.in_channels
        );
        let img = img.to_kind(Kind::Float);
        let mut x: Option<Tensor> = None;
        for block in &self.blocks {
            x = Some(block.forward(x.as_ref(), &img));
        }
        self.epilogue
            .forward(&cast(&x.expect("at least one block"), Kind::Float))
    }

    /// The conditioning embedding (B, cmap_dim), None when unconditional.
    pub fn cmap(&self, c: &Tensor) -> Option<Tensor> {
        self.mapping.as_ref().map(|m| m.map_w(None, Some(c)))
    }

    /// `img` (B, in_channels, R, R), `c` (B, c_dim) -> logits (B, 1).
    pub fn forward(&self, img: &Tensor, c: &Tensor) -> Tensor {
        let x = self.features(img);
        match self.cmap(c) {
            Some(cmap) => {
                let scale = 1.0 / (self.cfg.cmap_dim() as f64).sqrt();
                (x * cmap).sum_dim_intlist(1, true, Kind::Float) * scale
            }
            None => x,
        }
    }

    /// EG3D's dual discrimination: `image` (B, 3, R, R) and the raw render (B, 3, r, r).
    pub fn forward_dual(&self, image: &Tensor, raw: &Tensor, c: &Tensor) -> Tensor {
        self.forward(&dual_input(image, raw), c)
    }
}
