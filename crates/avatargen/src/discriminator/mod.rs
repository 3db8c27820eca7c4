//! Discriminators: StyleGAN2's residual discriminator with StyleGAN2-ADA's conditional
//! projection head ([`residual`]). EG3D's dual discrimination feeds it the final image
//! concatenated with the upsampled raw render ([`dual`]), so the super-resolution cannot
//! drift from the 3D-consistent render; AvatarGen adds a second one on the head crop
//! ([`face`]).
//!
//! Conditioning: camera label ⊕ body vector p (111 floats), mapped to a `cmap`; the
//! score is (x · cmap) / sqrt(cmap_dim), so the discriminator judges an image *for* its
//! camera and pose.

pub mod dual;
pub mod face;
pub mod minibatch_std;
pub mod residual;

pub use dual::dual_input;
pub use face::{crop_resize, face_crop_size, face_resolution, head_joints, project};
pub use minibatch_std::{mbstd_group_size, minibatch_std};
pub use residual::{Discriminator, DiscriminatorBlock, DiscriminatorEpilogue};

use anyhow::{bail, Result};
use serde::{Deserialize, Serialize};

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
    /// Learning-rate multiplier of the conditioning map.
    pub mapping_lr_multiplier: f64,
    /// Minibatch-std group size (4); 0 or 1 disables the layer's grouping benefit.
    pub mbstd_group: i64,
    /// Feature maps the minibatch-std layer appends (StyleGAN2: 1).
    pub mbstd_channels: i64,
    /// How many of the highest-resolution blocks compute in bfloat16 (StyleGAN2-ADA and
    /// EG3D run 4 in float16 on GPU); the epilogue and the parameters stay float32.
    #[serde(default)]
    pub bf16_blocks: i64,
}

impl DiscriminatorConfig {
    /// The face discriminator that goes with this (image) discriminator: same widths
    /// and conditioning, 3 channels, at [`face_resolution`] of this resolution.
    pub fn face(&self) -> Self {
        DiscriminatorConfig {
            resolution: face::face_resolution(self.resolution),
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
        if self.mbstd_group < 0 || self.mbstd_channels < 1 {
            bail!("discriminator: mbstd_group must be >= 0 and mbstd_channels >= 1");
        }
        if self.c_dim > 0
            && self.mapping_lr_multiplier.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater)
        {
            bail!("discriminator: mapping_lr_multiplier must be positive");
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
