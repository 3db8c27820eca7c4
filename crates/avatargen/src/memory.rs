//! How much memory a config needs to train, estimated from its sizes before anything is
//! allocated, so that an absurd combination of sizes (each within its own range) is
//! refused with the knob to change instead of dying in an allocation.
//!
//! The estimate is a lower bound: the parameters with their training state (weights,
//! gradients, two Adam moments, and the generator's EMA copy), plus the single largest
//! activation a training step must hold at once (the tri-plane batch, the largest
//! synthesis feature map, one MLP layer over every ray sample, the super-resolved or the
//! discriminator's first feature map). A step needs more than this, never less, so a
//! refusal is always right; passing is no promise.
//!
//! Limits: [`MAX_TRAINING_BYTES`] (1 TiB) everywhere, and on the CPU the machine's
//! memory (`MemTotal` of `/proc/meminfo`).

use crate::config::Config;
use crate::discriminator::DiscriminatorConfig;
use crate::stylegan::SynthesisConfig;
use avatargen_geometry::camera::LABEL_LEN as CAMERA_LABEL_LEN;

/// The documented limit of [`training_estimate`]: no config may need more to train.
pub const MAX_TRAINING_BYTES: f64 = (1u64 << 40) as f64;

/// One part of the estimate: what it is, the config fields that size it, and its bytes.
#[derive(Debug, Clone, PartialEq)]
pub struct MemoryTerm {
    pub what: &'static str,
    pub knobs: &'static str,
    pub bytes: f64,
}

/// The lower bound of a training step's memory, by part.
#[derive(Debug, Clone, PartialEq)]
pub struct MemoryEstimate {
    /// Parameters with their training state.
    pub parameters: MemoryTerm,
    /// The largest activation a step holds.
    pub largest_activation: MemoryTerm,
}

impl MemoryEstimate {
    pub fn bytes(&self) -> f64 {
        self.parameters.bytes + self.largest_activation.bytes
    }

    /// The larger of the two parts: the one to shrink.
    pub fn dominant(&self) -> &MemoryTerm {
        if self.parameters.bytes >= self.largest_activation.bytes {
            &self.parameters
        } else {
            &self.largest_activation
        }
    }

    /// Refuses when the estimate exceeds `limit` bytes (`limit_name` says whose).
    pub fn check(&self, limit: f64, limit_name: &str) -> Result<(), String> {
        if self.bytes() <= limit {
            return Ok(());
        }
        let d = self.dominant();
        Err(format!(
            "training this config needs at least {} ({} of it {}), above {limit_name} ({}): make {} smaller",
            gib(self.bytes()),
            gib(d.bytes),
            d.what,
            gib(limit),
            d.knobs
        ))
    }
}

fn gib(bytes: f64) -> String {
    format!("{:.1} GiB", bytes / (1u64 << 30) as f64)
}

const F32: f64 = 4.0;

/// Weights of the tri-plane synthesis network (modulated 3x3 convolutions, their
/// affines, the ToRGB layers and the 4x4 constant).
fn synthesis_parameters(s: &SynthesisConfig) -> f64 {
    let w = s.w_dim as f64;
    let mut total = 0.0;
    let mut previous: Option<f64> = None;
    for r in s.block_resolutions() {
        let c = s.channels_at(r) as f64;
        match previous {
            None => total += 16.0 * c,
            Some(p) => total += 9.0 * p * c + w * p,
        }
        total += 9.0 * c * c + w * c;
        total += c * s.out_channels as f64 + w * c;
        previous = Some(c);
    }
    total
}

/// Weights of a residual discriminator (two 3x3 convolutions per block, the 4x4 epilogue).
fn discriminator_parameters(d: &DiscriminatorConfig) -> f64 {
    let mut total = 0.0;
    for r in d.block_resolutions() {
        let c = d.channels_at(r) as f64;
        let next = d.channels_at(r / 2) as f64;
        total += 9.0 * c * c + 9.0 * c * next + c * next;
    }
    let c4 = d.channels_at(4) as f64;
    total + 9.0 * c4 * c4 + 16.0 * c4 * c4
}

/// The lower bound of the memory one training step of `config` needs.
pub fn training_estimate(config: &Config) -> MemoryEstimate {
    let g = &config.generator;
    let t = &config.train;
    let batch = t.batch_size as f64;
    let synthesis = SynthesisConfig::from(config);
    let discriminator = DiscriminatorConfig::from(config);

    let w = g.w_dim as f64;
    let mapping = (g.z_dim as f64 + CAMERA_LABEL_LEN as f64) * w + g.mapping_layers as f64 * w * w;
    let superres = {
        let [c0, c1] = g.superres_channels.map(|c| c as f64);
        9.0 * g.feature_channels as f64 * c0
            + 9.0 * c0 * c0
            + 9.0 * c0 * c1
            + 9.0 * c1 * c1
            + w * (g.feature_channels as f64 + 2.0 * c0 + 2.0 * c1)
    };
    let field = {
        let h = g.decoder_hidden as f64;
        let dh = g.deformation_hidden as f64;
        4.0 * h * h + g.deformation_layers as f64 * dh * dh + dh * w
    };
    let generator = mapping + synthesis_parameters(&synthesis) + superres + field;
    let mut disc = discriminator_parameters(&discriminator);
    if t.face_discriminator {
        disc += discriminator_parameters(&discriminator.face());
    }
    // Generator: weights, gradients, two moments, EMA copy; discriminators: no EMA.
    let parameters = MemoryTerm {
        what: "parameters with gradients, Adam moments and the EMA generator",
        knobs: "generator.channel_base / channel_max / z_dim / w_dim / mapping_layers or train.disc_channel_base / disc_channel_max",
        bytes: F32 * (5.0 * generator + 4.0 * disc),
    };

    let triplane = g.triplane_resolution as f64;
    let largest_synthesis_map = synthesis
        .block_resolutions()
        .into_iter()
        .map(|r| synthesis.channels_at(r) as f64 * (r * r) as f64)
        .fold(0.0, f64::max);
    let neural = g.neural_resolution_final as f64;
    let widest_layer = g
        .decoder_hidden
        .max(g.deformation_hidden)
        .max(g.feature_channels) as f64;
    let image = g.image_resolution as f64;
    let activations = [
        MemoryTerm {
            what: "the tri-plane batch",
            knobs: "train.batch_size, generator.triplane_channels or generator.triplane_resolution",
            bytes: F32 * batch * 3.0 * g.triplane_channels as f64 * triplane * triplane,
        },
        MemoryTerm {
            what: "the largest tri-plane synthesis feature map",
            knobs: "train.batch_size, generator.triplane_resolution, generator.channel_base or generator.channel_max",
            bytes: F32 * batch * largest_synthesis_map,
        },
        MemoryTerm {
            what: "one MLP layer over every ray sample",
            knobs: "train.batch_size, generator.neural_resolution_final, generator.samples_per_ray or generator.decoder_hidden / deformation_hidden",
            bytes: F32 * batch * neural * neural * g.samples_per_ray as f64 * widest_layer,
        },
        MemoryTerm {
            what: "the super-resolution feature map",
            knobs: "train.batch_size, generator.image_resolution or generator.superres_channels",
            bytes: F32 * batch * image * image * g.superres_channels.iter().copied().max().unwrap_or(0) as f64,
        },
        MemoryTerm {
            what: "the discriminator's first feature map",
            knobs: "train.batch_size, generator.image_resolution, train.disc_channel_base or train.disc_channel_max",
            bytes: F32 * batch * image * image * discriminator.channels_at(discriminator.resolution) as f64,
        },
    ];
    let largest_activation = activations
        .into_iter()
        .fold(None::<MemoryTerm>, |best, t| match best {
            Some(b) if b.bytes >= t.bytes => Some(b),
            _ => Some(t),
        })
        .expect("five terms");
    MemoryEstimate {
        parameters,
        largest_activation,
    }
}

/// The machine's memory in bytes (`MemTotal` of `/proc/meminfo`), where it can be read.
pub fn machine_memory() -> Option<f64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemTotal:"))?;
    let kib: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024.0)
}

/// Refuses to train `config` when its estimate exceeds the machine's memory (checked
/// for training on the CPU; a GPU's memory is not known here, and only
/// [`MAX_TRAINING_BYTES`], which `Config::validate` checks, applies there).
pub fn check_fits_machine(config: &Config, available: Option<f64>) -> Result<(), String> {
    match available {
        Some(bytes) => training_estimate(config).check(bytes, "this machine's memory"),
        None => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_fit_and_the_paper_needs_more_than_tiny() {
        let paper = training_estimate(&Config::paper());
        let tiny = training_estimate(&Config::tiny());
        assert!(tiny.bytes() < paper.bytes());
        // The paper's step fits an 80 GB GPU, tiny's a laptop.
        assert!(paper.bytes() < 40e9, "{paper:?}");
        assert!(tiny.bytes() < 2e9, "{tiny:?}");
        paper.check(MAX_TRAINING_BYTES, "the limit").unwrap();
    }

    #[test]
    fn a_config_too_big_for_the_machine_names_the_knob() {
        let mut c = Config::tiny();
        c.train.batch_size = 1024;
        c.generator.samples_per_ray = 1024;
        let e = check_fits_machine(&c, Some(16.0 * (1u64 << 30) as f64)).unwrap_err();
        assert!(e.contains("samples_per_ray"), "{e}");
        assert!(e.contains("this machine's memory (16.0 GiB)"), "{e}");
        assert!(check_fits_machine(&Config::tiny(), Some(16.0 * (1u64 << 30) as f64)).is_ok());
        assert!(check_fits_machine(&c, None).is_ok());
    }
}
