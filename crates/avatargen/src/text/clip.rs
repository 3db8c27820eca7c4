//! The user's CLIP, as TorchScript: nobody ships its weights as a package, so
//! `avatargen edit --clip FILE` loads an export of OpenAI's model (README, "Text-guided
//! editing"). Any module with `encode_image` (B, 3, S, S) → (B, D) on CLIP-normalised
//! images and `encode_text` (B, 77) int64 → (B, D) works; the tests use a small one.

use anyhow::{ensure, Context, Result};
use std::path::Path;
use tch::{CModule, Device, IValue, Kind, Tensor};

/// CLIP's image normalisation (its training set's per-channel mean and deviation).
const MEAN: [f64; 3] = [0.481_454_66, 0.457_827_5, 0.408_210_73];
const STD: [f64; 3] = [0.268_629_54, 0.261_302_58, 0.275_777_11];

pub struct Clip {
    module: CModule,
    /// The side images are resized to (224 for ViT-B/32).
    pub image_size: i64,
    device: Device,
}

impl Clip {
    pub fn load(path: &Path, image_size: usize, device: Device) -> Result<Self> {
        ensure!(
            (16..=1024).contains(&image_size),
            "--clip-size {image_size} is outside 16..=1024"
        );
        let module = CModule::load_on_device(path, device).with_context(|| {
            format!(
                "{}: not a TorchScript file (see the README for exporting CLIP)",
                path.display()
            )
        })?;
        Ok(Clip {
            module,
            image_size: image_size as i64,
            device,
        })
    }

    fn method(&self, name: &str, input: Tensor) -> Result<Tensor> {
        let out = self
            .module
            .method_is(name, &[IValue::Tensor(input)])
            .with_context(|| format!("the CLIP module's `{name}` failed (does it have one?)"))?;
        match out {
            IValue::Tensor(t) => Ok(t.to_kind(Kind::Float)),
            other => anyhow::bail!("the CLIP module's `{name}` returned {other:?}, not a tensor"),
        }
    }

    /// Unit text embeddings of (B, 77) token ids.
    pub fn encode_text(&self, tokens: &Tensor) -> Result<Tensor> {
        let e = self.method("encode_text", tokens.to_device(self.device))?;
        Ok(unit(&e))
    }

    /// Unit image embeddings of (B, 3, H, W) images in [−1, 1], differentiable: resized
    /// to the model's side and normalised as CLIP's preprocessing does.
    pub fn encode_image(&self, images: &Tensor) -> Result<Tensor> {
        let s = self.image_size;
        let x = (images.to_device(self.device) + 1.0) / 2.0;
        let x = x.upsample_bilinear2d([s, s], false, None, None);
        let mean = Tensor::from_slice(&MEAN)
            .view([1, 3, 1, 1])
            .to_kind(Kind::Float)
            .to_device(self.device);
        let std = Tensor::from_slice(&STD)
            .view([1, 3, 1, 1])
            .to_kind(Kind::Float)
            .to_device(self.device);
        let e = self.method("encode_image", (x - mean) / std)?;
        Ok(unit(&e))
    }
}

fn unit(e: &Tensor) -> Tensor {
    e / (e.square().sum_dim_intlist(-1, true, Kind::Float).sqrt() + 1e-8)
}
