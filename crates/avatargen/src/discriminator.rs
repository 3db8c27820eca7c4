//! Discriminators: StyleGAN2's residual discriminator with StyleGAN2-ADA's conditional
//! projection head. EG3D's dual discrimination feeds it the final image concatenated
//! with the upsampled raw render (6 channels), so the super-resolution cannot drift
//! from the 3D-consistent render; AvatarGen adds a second one on the head crop.
//!
//! Conditioning: camera (25) ⊕ body p (86) = 111 floats, mapped to a `cmap`; the score
//! is (x · cmap) / sqrt(cmap_dim), so the discriminator judges an image *for* its
//! camera and pose.

use crate::stylegan::layers::{
    Activation, Conv2d, Conv2dConfig, FullyConnected, FullyConnectedConfig,
};
use crate::stylegan::mapping::{Mapping, MappingConfig};
use crate::stylegan::upfirdn::{block_input, cast, resize_bilinear_aa};
use anyhow::{bail, Result};
use serde::{Deserialize, Serialize};
use tch::{nn, Kind, Tensor};

/// Head crop side in the paper: 80 px out of a 512 px image.
pub const FACE_CROP_OF_512: f64 = 80.0;

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct DiscriminatorConfig {
    /// Input resolution, a power of two >= 8.
    pub resolution: i64,
    /// 6 for the dual discriminator (image ⊕ upsampled raw), 3 for the face.
    pub in_channels: i64,
    /// 111 = camera 25 + body 86; 0 makes it unconditional.
    pub c_dim: i64,
    pub channel_base: i64,
    pub channel_max: i64,
    /// Layers of the conditioning map (StyleGAN2-ADA's default is 8).
    pub mapping_layers: i64,
    /// Minibatch-std group size (4); 0 or 1 disables the layer's grouping benefit.
    pub mbstd_group: i64,
    /// How many of the highest-resolution blocks compute in bfloat16 (StyleGAN2-ADA and
    /// EG3D run 4 in float16 on GPU); the epilogue and the parameters stay float32.
    #[serde(default)]
    pub bf16_blocks: i64,
}

impl DiscriminatorConfig {
    /// Dual discriminator for the tiny 64^2 model.
    pub fn tiny() -> Self {
        DiscriminatorConfig {
            resolution: 64,
            in_channels: 6,
            c_dim: 111,
            channel_base: 4096,
            channel_max: 128,
            mapping_layers: 2,
            mbstd_group: 4,
            bf16_blocks: 0,
        }
    }

    /// Dual discriminator at 512^2 with EG3D's widths.
    pub fn paper() -> Self {
        DiscriminatorConfig {
            resolution: 512,
            in_channels: 6,
            c_dim: 111,
            channel_base: 32768,
            channel_max: 512,
            mapping_layers: 8,
            mbstd_group: 4,
            bf16_blocks: 4,
        }
    }

    /// The face discriminator that goes with this (image) discriminator: same widths
    /// and conditioning, 3 channels, at [`face_resolution`] of this resolution.
    pub fn face(&self) -> Self {
        DiscriminatorConfig {
            resolution: face_resolution(self.resolution),
            in_channels: 3,
            ..self.clone()
        }
    }

    pub fn validate(&self) -> Result<()> {
        let r = self.resolution;
        if r < 8 || (r & (r - 1)) != 0 {
            bail!("discriminator: resolution {r} must be a power of two >= 8");
        }
        if self.in_channels <= 0
            || self.c_dim < 0
            || self.channel_base <= 0
            || self.channel_max <= 0
        {
            bail!("discriminator: in_channels, channel_base, channel_max must be positive and c_dim >= 0");
        }
        if self.c_dim > 0 && self.mapping_layers < 1 {
            bail!("discriminator: a conditional discriminator needs mapping_layers >= 1");
        }
        if self.mbstd_group < 0 {
            bail!("discriminator: mbstd_group must be >= 0");
        }
        Ok(())
    }

    /// min(channel_base / res, channel_max).
    pub fn channels_at(&self, res: i64) -> i64 {
        (self.channel_base / res).min(self.channel_max).max(1)
    }

    /// resolution, resolution / 2, ..., 8: one downsampling block each.
    pub fn block_resolutions(&self) -> Vec<i64> {
        let mut v = vec![self.resolution];
        while *v.last().unwrap() > 8 {
            v.push(v.last().unwrap() / 2);
        }
        v
    }

    /// Width of the conditioning embedding (the 4x4 channel count, as StyleGAN2-ADA).
    pub fn cmap_dim(&self) -> i64 {
        self.channels_at(4)
    }
}

/// Head crop side in pixels for an image of `image_resolution`: 80/512 of it.
pub fn face_crop_size(image_resolution: i64) -> i64 {
    (image_resolution as f64 * FACE_CROP_OF_512 / 512.0)
        .round()
        .max(1.0) as i64
}

/// Resolution the face discriminator runs at: the power of two nearest (in log scale)
/// to the crop size, at least 16 so it keeps two blocks: 512 -> 80 px -> 64,
/// 256 -> 40 -> 32, 128 -> 20 -> 16, 64 -> 10 -> 16.
pub fn face_resolution(image_resolution: i64) -> i64 {
    let crop = face_crop_size(image_resolution) as f64;
    let p = crop.log2().round() as u32;
    (1i64 << p).max(16)
}

/// Square crops of side `crop` px centred on `centers` (B, 2) = (x, y) in pixel units
/// (pixel i spans [i, i+1)), resized to `out` x `out`. Bilinear and differentiable in
/// the images; outside the image reads zero. The crop is sampled at its own size and
/// then resized with antialiasing, so shrinking 80 -> 64 does not alias.
pub fn crop_resize(images: &Tensor, centers: &Tensor, crop: i64, out: i64) -> Tensor {
    let (b, c, h, w) = images.size4().expect("crop_resize: images must be NCHW");
    assert_eq!(
        centers.size(),
        [b, 2],
        "crop_resize: centers must be (B, 2)"
    );
    let dev = images.device();
    let centers = centers.to_kind(Kind::Float).to_device(dev);
    // align_corners = false: normalised -1..1 spans the pixel edges.
    let tx = &centers.select(1, 0) * (2.0 / w as f64) - 1.0;
    let ty = &centers.select(1, 1) * (2.0 / h as f64) - 1.0;
    let sx = Tensor::full([b], crop as f64 / w as f64, (Kind::Float, dev));
    let sy = Tensor::full([b], crop as f64 / h as f64, (Kind::Float, dev));
    let zero = Tensor::zeros([b], (Kind::Float, dev));
    let theta = Tensor::stack(&[&sx, &zero, &tx, &zero, &sy, &ty], 1).reshape([b, 2, 3]);
    let grid = Tensor::affine_grid_generator(&theta, [b, c, crop, crop], false);
    // Modes: bilinear (0), zeros padding (0).
    let crops = images.to_kind(Kind::Float).grid_sampler(&grid, 0, 0, false);
    resize_bilinear_aa(&crops, out)
}

/// The dual discriminator's input: `image` (B, 3, R, R) ⊕ `raw` (B, 3, r, r) resized
/// bilinearly (antialiased) to R.
pub fn dual_input(image: &Tensor, raw: &Tensor) -> Tensor {
    let r = image.size()[3];
    Tensor::cat(&[image.shallow_clone(), resize_bilinear_aa(raw, r)], 1)
}

/// Group size actually used for a batch of `n`: the largest divisor of `n` not above
/// `group` (StyleGAN2 requires divisibility; this degrades gracefully for odd batches).
pub fn mbstd_group_size(group: i64, n: i64) -> i64 {
    let g = if group <= 0 { n } else { group.min(n) };
    (1..=g).rev().find(|d| n % d == 0).unwrap_or(1)
}

/// Minibatch standard deviation (StyleGAN2): samples are split into groups of `group`
/// (sample i in group i mod (N / group)), channels into `num_channels` sets; the std over
/// each group, averaged over its channels and pixels, is appended as `num_channels` new
/// constant feature maps, letting the discriminator see a lack of variety.
pub fn minibatch_std(x: &Tensor, group: i64, num_channels: i64) -> Tensor {
    let (n, c, h, w) = x.size4().expect("minibatch_std: NCHW");
    let g = mbstd_group_size(group, n);
    let f = num_channels;
    assert!(
        c % f == 0,
        "minibatch_std: {c} channels do not split into {f} sets"
    );
    let y = x.reshape([g, -1, f, c / f, h, w]);
    let y = &y - y.mean_dim(0, false, Kind::Float);
    let y = (y.square().mean_dim(0, false, Kind::Float) + 1e-8).sqrt();
    let y = y.mean_dim([2i64, 3, 4].as_slice(), false, Kind::Float);
    let y = y.reshape([-1, f, 1, 1]).repeat([g, 1, h, w]);
    Tensor::cat(&[x.shallow_clone(), y], 1)
}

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
    mbstd_group: i64,
}

impl DiscriminatorEpilogue {
    pub fn new(vs: nn::Path, channels: i64, out_dim: i64, mbstd_group: i64) -> Self {
        let conv = Conv2d::new(
            &vs / "conv",
            &Conv2dConfig {
                activation: Activation::Lrelu,
                ..Conv2dConfig::new(channels + 1, channels, 3)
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
            mbstd_group,
        }
    }

    /// (B, C, 4, 4) -> (B, out_dim), before the projection.
    pub fn forward(&self, x: &Tensor) -> Tensor {
        let x = minibatch_std(x, self.mbstd_group, 1);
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
                    lr_multiplier: 0.01,
                    w_avg_beta: 0.0,
                },
            )
        });
        let out_dim = if cfg.c_dim > 0 { cmap_dim } else { 1 };
        let epilogue =
            DiscriminatorEpilogue::new(&vs / "b4", cfg.channels_at(4), out_dim, cfg.mbstd_group);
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
