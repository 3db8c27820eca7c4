//! One configuration struct for the whole model, saved inside every checkpoint, with the
//! paper's preset and a tiny one for CPU. Every size the paper ablates, and every
//! hyper-parameter a network would otherwise bury in its code, is a field here. The
//! presets live only here: each part's own config (mapping, synthesis,
//! super-resolution, discriminator) is derived from a `Config` by `From<&Config>`, so
//! the parts cannot drift from the whole.

use crate::discriminator::DiscriminatorConfig;
use crate::model::superres::SuperResolutionConfig;
use crate::stylegan::{MappingConfig, SynthesisConfig};
use avatargen_body::pose::BODY_VECTOR_LEN;
use avatargen_geometry::camera::LABEL_LEN as CAMERA_LABEL_LEN;
use avatargen_geometry::number::compact;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Length of the discriminators' conditioning vector: the camera label, then the body
/// vector p (`docs/architecture.md`, labels).
pub const DISCRIMINATOR_CONDITIONING_LEN: usize = CAMERA_LABEL_LEN + BODY_VECTOR_LEN;

// Defaults of fields added after the first checkpoints were written: the values those
// checkpoints were trained with.
fn default_mapping_lr_multiplier() -> f64 {
    0.01
}
fn default_w_avg_beta() -> f64 {
    0.995
}
fn default_mbstd_group() -> usize {
    4
}
fn default_mbstd_channels() -> usize {
    1
}

/// How geometry becomes density (ablation "SDF vs density").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GeometryMode {
    /// d = d_o + Δd, σ = sigmoid(−d/α)/α (the paper).
    Sdf,
    /// A density field as EG3D: σ = softplus(MLP) with no body SDF (the ablation).
    Density,
}

/// Where the body-SDF prior compares d against d_o (ablation "observation vs canonical").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PriorSpace {
    /// d_o of the posed body at the observation-space sample (the paper).
    Observation,
    /// d_o of the canonical body at the canonical point x̄.
    Canonical,
}

/// Where the body SDF d_o that guides the SDF is queried (ablation "SDF scheme").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum BodySdfGuidance {
    /// d_o of the posed body at the observation-space sample (the paper).
    #[default]
    Observation,
    /// d_o of the canonical body at the canonical point x̄.
    Canonical,
    /// No body SDF: the SDF MLP predicts d from the tri-plane alone.
    Off,
}

fn default_true() -> bool {
    true
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GeneratorConfig {
    pub z_dim: usize,
    pub w_dim: usize,
    pub mapping_layers: usize,
    /// Learning-rate multiplier of the mapping layers (StyleGAN2: 0.01, so the mapping
    /// moves 100x slower than the synthesis).
    #[serde(default = "default_mapping_lr_multiplier")]
    pub mapping_lr_multiplier: f64,
    /// Decay per step of the running mean of w that truncation pulls towards.
    #[serde(default = "default_w_avg_beta")]
    pub w_avg_beta: f64,
    /// Side of each tri-plane.
    pub triplane_resolution: usize,
    /// Channels per plane (the synthesis network outputs 3x this).
    pub triplane_channels: usize,
    pub channel_base: usize,
    pub channel_max: usize,
    /// Neural rendering resolution at the start of training.
    pub neural_resolution: usize,
    /// Neural rendering resolution after growth (equal to `neural_resolution`: no growth).
    pub neural_resolution_final: usize,
    pub samples_per_ray: usize,
    /// Resolution of the super-resolved output image.
    pub image_resolution: usize,
    /// Channels of the two super-resolution blocks.
    pub superres_channels: [usize; 2],
    /// Feature channels of the colour branch; the first three are the raw RGB.
    pub feature_channels: usize,
    /// Hidden width of the SDF and colour MLPs.
    pub decoder_hidden: usize,
    /// Nearest body vertices whose skinning weights a sample takes (k of k-NN).
    pub knn_k: usize,
    /// Inverse skinning by the nearest vertices' weights (IS); off, only the body's root
    /// transform is undone and the residual deformation must do the rest (ablation
    /// "RD only"). Absent in older configs: on.
    #[serde(default = "default_true")]
    pub inverse_skinning: bool,
    pub residual_deformation: bool,
    pub deformation_hidden: usize,
    pub deformation_layers: usize,
    /// Frequencies of the positional embedding of x in the deformation MLP.
    pub deformation_frequencies: usize,
    pub geometry: GeometryMode,
    /// Where d_o is queried; absent in older configs: observation space.
    #[serde(default)]
    pub body_sdf_guidance: BodySdfGuidance,
    /// d = d_o + Δd (residual, the paper) or d = MLP_d(F, d_o) (raw). Absent in older
    /// configs: residual.
    #[serde(default = "default_true")]
    pub sdf_residual: bool,
    /// Initial α of σ = sigmoid(−d/α)/α, metres (learnable).
    pub alpha_init: f64,
    /// Whether α is trained; off, it stays at `alpha_init`. Absent in older configs: on.
    #[serde(default = "default_true")]
    pub alpha_learnable: bool,
    /// A floor on the learnt α, metres: after each generator step α is put back up to
    /// it, so the gradient on α stays live (a clamp inside σ would stop it for good).
    /// None: unbounded, the paper's. Absent in older configs: none.
    #[serde(default)]
    pub alpha_min: Option<f64>,
    /// Ray near/far come from the posed body's box grown by this margin, metres.
    pub ray_box_margin: f32,
    /// Samples farther than this outside the body skip the networks and count as empty.
    pub cull_margin: f32,
    pub cull_empty_samples: bool,
    /// Tighten each ray's near/far to where it passes within `cull_margin` of the posed
    /// body (found by a cheap vertex-distance pass), so the samples concentrate there.
    pub body_guided_bounds: bool,
    /// Where the per-sample body geometry is computed (`--geometry`); `None`: the
    /// default for the device (`device` on CUDA, `engine` on the CPU). A run-time
    /// choice of the machine, not of the model: never saved with a config, so a
    /// checkpoint trained on a GPU renders with the engine on a CPU, and resuming a run
    /// with another backend is not a config change.
    #[serde(skip)]
    pub geometry_backend: Option<crate::model::device_geometry::GeometryBackend>,
    /// Background of the feature image (raw RGB in [−1, 1] for the first three channels),
    /// grey, unless `background_rgb` is given.
    pub background: f32,
    /// The raw image's background per RGB channel in [−1, 1]. It must match the data's:
    /// the dual discriminator sees the raw image, whose background pixels the field
    /// cannot change (samples far from the body are culled), so a mismatch is a cue it
    /// wins on everywhere. `avatargen train` measures it from the dataset's image
    /// borders when `train.background_from_data` holds. Absent in older configs: grey
    /// `background`.
    #[serde(default)]
    pub background_rgb: Option<[f32; 3]>,
    /// How many of the highest-resolution tri-plane synthesis blocks compute in
    /// bfloat16 (StyleGAN2's mixed precision, `num_fp16_res`). Parameters, optimiser
    /// state and the tri-plane itself stay float32. Fast on GPUs and on CPUs with
    /// AMX/AVX-512 BF16; slower than float32 on CPUs without them. Absent in older
    /// configs: 0, all float32.
    #[serde(default)]
    pub bf16_synthesis_blocks: usize,
    /// The two super-resolution blocks compute in bfloat16.
    #[serde(default)]
    pub bf16_superres: bool,
    /// The super-resolution blocks add per-pixel noise (as the tri-plane's synthesis
    /// does). EG3D's default (`--sr_noise_mode none`) is without; configs written before
    /// this field had it, so it defaults to on.
    #[serde(default = "default_true")]
    pub superres_noise: bool,
    /// The tri-plane's synthesis blocks add per-texel noise (StyleGAN2's noise inputs,
    /// which EG3D keeps). Its strengths stay in the model either way, so a config can
    /// turn it off for a checkpoint trained with it. Absent in older configs: on.
    #[serde(default = "default_true")]
    pub triplane_noise: bool,
    /// The tri-plane's noise inputs are each layer's stored noise image in training
    /// too, not fresh noise: one fixed per-texel input shared by every image, which the
    /// styles learn to use. Where training draws fresh noise and pictures use the
    /// stored image, a learnt strength becomes a mottle the discriminator never saw
    /// (issue 17). Absent in older configs: off.
    #[serde(default)]
    pub triplane_noise_fixed: bool,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LossConfig {
    pub r1_gamma: f64,
    pub r1_interval: usize,
    pub eikonal: f64,
    pub minimal_surface: f64,
    /// Sharpness of the minimal-surface penalty exp(−k|d|).
    pub minimal_surface_sharpness: f64,
    pub deformation: f64,
    pub prior: f64,
    pub body_sdf_prior: bool,
    pub prior_space: PriorSpace,
    /// κ of w(x) = exp(−d_o²/κ), metres².
    pub prior_kappa: f64,
    /// Weight of the body-enclosure term, mean w(x) max(0, d − d_o) with the prior's w
    /// and target ([`crate::training::losses::body_enclosure`]): the clothed surface may
    /// leave the body outwards but not inwards. Not in the paper, 0 there. Absent in
    /// older configs: 0.
    #[serde(default)]
    pub enclosure: f64,
    /// Weight of the appearance-diversity term: MSGAN's mode seeking on the raw renders
    /// of pairs of seeds at one label ([`crate::training::losses::appearance_diversity`];
    /// on, the fakes of a batch come in such pairs). Not in the paper, 0 there. Absent in
    /// older configs: 0.
    #[serde(default)]
    pub appearance_diversity: f64,
    /// The term's cap τ: pairs of seeds whose raw renders differ by more than τ per unit
    /// of latent distance (mean absolute difference of [−1, 1] pixels weighted by the
    /// shared opacity, over that of the latents) are pushed no further apart.
    #[serde(default = "default_appearance_diversity_cap")]
    pub appearance_diversity_cap: f64,
    /// EG3D's blur of the images the dual discriminator judges: the final images, real
    /// and fake, pass a Gaussian of this standard deviation (pixels of the final image)
    /// that fades linearly to none at `blur_fade_kimg`, so that early on the
    /// discriminator cannot win on detail the generator has no way to make yet. The raw
    /// renders and the face discriminator's crops are never blurred. 0: no blur (the
    /// paper is silent; absent in older configs).
    #[serde(default)]
    pub blur_sigma: f64,
    /// Thousands of images over which `blur_sigma` fades to 0.
    #[serde(default)]
    pub blur_fade_kimg: f64,
}

fn default_appearance_diversity_cap() -> f64 {
    0.1
}

impl LossConfig {
    /// The discriminator's blur after `kimg` thousand images: `blur_sigma` fading
    /// linearly to 0 at `blur_fade_kimg`.
    pub fn blur_sigma_at(&self, kimg: f64) -> f64 {
        if self.blur_fade_kimg > 0.0 {
            self.blur_sigma * (1.0 - kimg / self.blur_fade_kimg).max(0.0)
        } else {
            0.0
        }
    }
}

/// Optimisation and discriminator settings (paper appendix; EG3D where it is silent).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainConfig {
    pub batch_size: usize,
    pub lr_generator: f64,
    pub lr_discriminator: f64,
    pub adam_betas: [f64; 2],
    /// Half-life of the generator EMA in thousands of images.
    pub ema_kimg: f64,
    /// StyleGAN2-ADA's EMA ramp-up: while fewer than ema_kimg / ema_rampup thousand
    /// images have been seen, the half-life is ema_rampup times the images seen, so the
    /// average does not hold on to the first, random generators. None: the full
    /// half-life from the start (configs written before this field).
    #[serde(default)]
    pub ema_rampup: Option<f64>,
    /// Neural rendering grows from `neural_resolution` to `neural_resolution_final` here.
    pub growth_kimg: f64,
    /// Probability that the generator's mapping network is conditioned on another
    /// sample's camera than the one it is rendered from and judged with (EG3D's
    /// generator pose conditioning swap).
    pub swap_probability: f64,
    pub flip: bool,
    pub face_discriminator: bool,
    /// Whether the discriminators are conditioned on camera ⊕ body (the paper's
    /// projection conditioning); off, they judge images alone.
    #[serde(default = "default_true")]
    pub disc_conditioning: bool,
    pub disc_channel_base: usize,
    pub disc_channel_max: usize,
    pub disc_mapping_layers: usize,
    /// Learning-rate multiplier of the discriminators' conditioning map.
    #[serde(default = "default_mapping_lr_multiplier")]
    pub disc_mapping_lr_multiplier: f64,
    /// Minibatch-standard-deviation group size (StyleGAN2: 4); the layer uses the
    /// largest divisor of the batch not above it.
    #[serde(default = "default_mbstd_group")]
    pub mbstd_group: usize,
    /// Feature maps the minibatch-standard-deviation layer appends.
    #[serde(default = "default_mbstd_channels")]
    pub mbstd_channels: usize,
    pub snapshot_kimg: f64,
    /// Set `generator.background_rgb` from the dataset (the median colour of the image
    /// borders) when a run starts without one. Absent in older configs: off.
    #[serde(default)]
    pub background_from_data: bool,
    /// Highest-resolution discriminator blocks computed in bfloat16 (see
    /// `GeneratorConfig::bf16_synthesis_blocks`); absent in older configs: 0.
    #[serde(default)]
    pub disc_bf16_blocks: usize,
}

impl Default for TrainConfig {
    /// The paper's settings (configs written before `train` existed trained with them).
    fn default() -> Self {
        Config::paper().train
    }
}

/// The allowed range of every size of a config (inclusive), checked by
/// [`Config::validate`] before anything is built. The upper ends are far above the
/// paper's sizes (in brackets) and only keep absurd values from reaching an allocation;
/// the memory estimate ([`crate::memory`]) then refuses combinations too big to train.
pub const SIZE_RANGES: &[(&str, usize, usize)] = &[
    ("generator.z_dim", 1, 4096),                   // 512
    ("generator.w_dim", 1, 4096),                   // 512
    ("generator.mapping_layers", 1, 32),            // 8
    ("generator.triplane_resolution", 4, 2048),     // 256, a power of two
    ("generator.triplane_channels", 1, 512),        // 32
    ("generator.channel_base", 1, 1 << 24),         // 32768
    ("generator.channel_max", 1, 8192),             // 512
    ("generator.neural_resolution", 4, 1024),       // 64
    ("generator.neural_resolution_final", 4, 1024), // 128
    ("generator.samples_per_ray", 2, 1024),         // 48
    ("generator.image_resolution", 4, 4096),        // 512
    ("generator.superres_channels[0]", 1, 4096),    // 128
    ("generator.superres_channels[1]", 1, 4096),    // 64
    ("generator.feature_channels", 3, 1024),        // 32
    ("generator.decoder_hidden", 1, 4096),          // 64
    ("generator.knn_k", 1, 8),                      // 1
    ("generator.deformation_hidden", 1, 4096),      // 128
    ("generator.deformation_layers", 1, 32),        // 4
    ("generator.deformation_frequencies", 0, 16),   // 6
    ("generator.bf16_synthesis_blocks", 0, 32),     // 4
    ("train.batch_size", 1, 1024),                  // 16
    ("train.disc_channel_base", 1, 1 << 24),        // 32768
    ("train.disc_channel_max", 1, 8192),            // 512
    ("train.disc_mapping_layers", 1, 32),           // 8
    ("train.mbstd_group", 0, 1024),                 // 4
    ("train.mbstd_channels", 1, 64),                // 1
    ("train.disc_bf16_blocks", 0, 32),              // 4
    ("loss.r1_interval", 0, 1_000_000),             // 16 (0: no R1)
];

fn size_range(name: &str) -> (usize, usize) {
    SIZE_RANGES
        .iter()
        .find(|(n, _, _)| *n == name)
        .map(|&(_, low, high)| (low, high))
        .unwrap_or((0, usize::MAX))
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Config {
    pub name: String,
    /// `default` or a path to an SMPL-format `.npz`.
    pub body_model: String,
    pub generator: GeneratorConfig,
    pub loss: LossConfig,
    #[serde(default)]
    pub train: TrainConfig,
}

impl Config {
    /// The paper's sizes and weights (its appendix; EG3D where it is silent).
    pub fn paper() -> Self {
        Config {
            name: "paper".into(),
            body_model: "default".into(),
            generator: GeneratorConfig {
                z_dim: 512,
                w_dim: 512,
                mapping_layers: 8,
                mapping_lr_multiplier: 0.01,
                w_avg_beta: 0.995,
                triplane_resolution: 256,
                triplane_channels: 32,
                channel_base: 32768,
                channel_max: 512,
                neural_resolution: 64,
                neural_resolution_final: 128,
                samples_per_ray: 48,
                image_resolution: 512,
                superres_channels: [128, 64],
                feature_channels: 32,
                decoder_hidden: 64,
                knn_k: 1,
                inverse_skinning: true,
                residual_deformation: true,
                deformation_hidden: 128,
                deformation_layers: 4,
                deformation_frequencies: 6,
                geometry: GeometryMode::Sdf,
                body_sdf_guidance: BodySdfGuidance::Observation,
                sdf_residual: true,
                alpha_init: 0.005,
                alpha_learnable: true,
                alpha_min: None,
                ray_box_margin: 0.15,
                cull_margin: 0.1,
                cull_empty_samples: true,
                body_guided_bounds: true,
                geometry_backend: None,
                background: 1.0,
                background_rgb: None,
                bf16_synthesis_blocks: 4,
                bf16_superres: true,
                // EG3D's choice (`--sr_noise_mode none`). With the noise, `tiny`'s images'
                // FD-VGG16 rose after 2 kimg (6.7 → 10.8 at 4 kimg) while the raw render's
                // hardly moved: the learnt noise strengths of the 64² layers grew tenfold,
                // and a per-pixel pattern the renderer cannot make consistent across views
                // is what the super-resolution then adds (issue 17; docs/evaluation.md,
                // "Why FD-VGG16 rose").
                superres_noise: false,
                triplane_noise: true,
                triplane_noise_fixed: false,
            },
            // λ_Reg 10, λ_Eik 1e-3, λ_Minsurf 0.05, λ_Deform 10, λ_Prior 1.
            loss: LossConfig {
                r1_gamma: 10.0,
                r1_interval: 16,
                eikonal: 1e-3,
                minimal_surface: 0.05,
                minimal_surface_sharpness: 100.0,
                deformation: 10.0,
                prior: 1.0,
                body_sdf_prior: true,
                prior_space: PriorSpace::Observation,
                prior_kappa: 0.01,
                enclosure: 0.0,
                appearance_diversity: 0.0,
                appearance_diversity_cap: default_appearance_diversity_cap(),
                blur_sigma: 0.0,
                blur_fade_kimg: 0.0,
            },
            train: TrainConfig {
                batch_size: 16,
                lr_generator: 2.5e-3,
                lr_discriminator: 2e-3,
                adam_betas: [0.0, 0.99],
                ema_kimg: 5.0,
                ema_rampup: None,
                growth_kimg: 2000.0,
                swap_probability: 0.5,
                flip: true,
                face_discriminator: true,
                disc_conditioning: true,
                disc_channel_base: 32768,
                disc_channel_max: 512,
                disc_mapping_layers: 8,
                disc_mapping_lr_multiplier: 0.01,
                mbstd_group: 4,
                mbstd_channels: 1,
                snapshot_kimg: 200.0,
                background_from_data: true,
                disc_bf16_blocks: 4,
            },
        }
    }

    /// Small enough to train on two CPU cores in minutes.
    pub fn tiny() -> Self {
        let mut c = Config::paper();
        c.name = "tiny".into();
        let g = &mut c.generator;
        g.z_dim = 128;
        g.w_dim = 128;
        g.mapping_layers = 2;
        g.triplane_resolution = 64;
        g.triplane_channels = 16;
        g.channel_base = 4096;
        g.channel_max = 128;
        // The tri-plane rendered at the final image's 64², so the super-resolution does
        // not upsample. At 32² FD-VGG16 held at 5.4–6 from 4 kimg whatever else changed:
        // a 32² render cannot carry a distinct head, hands or slim limbs, and the small
        // super-resolution could not invent them (issue 17; docs/evaluation.md, "A 64²
        // neural render"). It costs 1.7× the time per kimg and is ahead at equal time.
        g.neural_resolution = 64;
        g.neural_resolution_final = 64;
        g.samples_per_ray = 24;
        g.image_resolution = 64;
        g.superres_channels = [64, 32];
        g.feature_channels = 16;
        g.decoder_hidden = 32;
        g.deformation_hidden = 64;
        g.deformation_layers = 3;
        g.deformation_frequencies = 4;
        g.bf16_synthesis_blocks = 0;
        g.bf16_superres = false;
        // Without it. With it, FD-VGG16 rose from 12 kimg (2.37, 2.51, 3.21 at 14) as
        // the 64² block's learnt noise strength grew steadily (0.02 at 4 kimg, 0.22 at
        // 12, 0.38 at 14) into a texel-sized mottle; the noise images being stored,
        // every seed wore the same one. The 14-kimg checkpoint rendered without its
        // noise scores 2.44 (issue 17; docs/evaluation.md, "The tri-plane's noise").
        // With the stored images in training too (`triplane_noise_fixed`) FD-VGG16 ends
        // a little lower, but every seed wears one texture: `shared_detail` 0.78 at 16
        // kimg against the data's 0.17 ("A fixed noise image").
        g.triplane_noise = false;
        // The learnt α falls with the steps, and past 10 kimg FD-VGG16 turned up as it
        // passed about 2.2e-3 at every batch tried (2, 4 and 8), the geometry breaking
        // near 1.7e-3. Held at 3e-3 (batch 4 from 6 kimg) it kept falling to 17 kimg:
        // 1.54 with 256 images, where unheld it rose from 1.83 at 8 to 2.20 at 14. It
        // binds only late (at batch 8 α reaches 3e-3 near 10 kimg), but the holes grow
        // (3.4% at 17 kimg) (issue 17; docs/evaluation.md, "α held").
        g.alpha_min = Some(3e-3);
        let t = &mut c.train;
        t.batch_size = 8;
        // A quarter of the paper's rates. At the paper's, FD-VGG16 climbs from 3 kimg and
        // stays high to 10 kimg (8.9 at the end of a 45-minute run from scratch); at a
        // quarter it falls to 4 kimg and holds there (6.0 at the end; past 45 minutes it
        // climbs slowly, 6.8 at 12 kimg), the seeds as varied and the body as whole (issue
        // 17; docs/evaluation.md, "Learning rates").
        t.lr_generator = 6.25e-4;
        t.lr_discriminator = 5e-4;
        t.ema_kimg = 0.5;
        t.growth_kimg = 0.0;
        t.disc_channel_base = 4096;
        t.disc_channel_max = 128;
        t.disc_mapping_layers = 2;
        t.snapshot_kimg = 1.0;
        t.disc_bf16_blocks = 0;
        // Without it the seeds collapse to one appearance within 2 kimg at this size
        // (issue 17; docs/evaluation.md, "The cause and the fix"). At 2 the seeds' VGG16
        // spread at one label sat on 0.70 of the data's over 4–6 kimg (0.68–0.71); at 3
        // it is 0.73 there and at 4 0.75, FD-VGG16 as low or lower; but at 4 the holes
        // reach 1.9% at 7 kimg, where at 3 they are 0.9% and level at 1.1% at 8–9 ("A
        // stronger appearance-diversity term").
        c.loss.appearance_diversity = 3.0;
        // At the paper's weight 1 the body SDF prior lets the surface leave the body
        // within 2 kimg at this size (12% of the body's pixels see-through); 10 holds it
        // (0.6%) and keeps more of the seeds' variety (issue 17; docs/evaluation.md, "The
        // holes").
        c.loss.prior = 10.0;
        // Blurring the final images the dual discriminator sees (σ 1.25 px, fading to
        // none over 20 kimg) kept the 32² render's FD-VGG16 lower from 4 kimg (5.39
        // against 6.08 at 5), and the 64² render's curve was measured with it (issue
        // 17; docs/evaluation.md, "A slower fade, a weaker discriminator, ...").
        c.loss.blur_sigma = 1.25;
        c.loss.blur_fade_kimg = 20.0;
        c
    }

    /// `tiny` shrunk to the smallest model that still has every part (32² images, a 16²
    /// neural render of 12 samples per ray, batch 4): what the tests train, a step in
    /// well under a second on one core. Learns nothing worth looking at.
    pub fn micro() -> Self {
        let mut c = Config::tiny();
        c.name = "micro".into();
        let g = &mut c.generator;
        g.triplane_resolution = 32;
        g.triplane_channels = 8;
        g.channel_base = 1024;
        g.channel_max = 64;
        g.neural_resolution = 16;
        g.neural_resolution_final = 16;
        g.image_resolution = 32;
        g.samples_per_ray = 12;
        g.superres_channels = [32, 16];
        g.feature_channels = 8;
        g.decoder_hidden = 16;
        g.z_dim = 32;
        g.w_dim = 32;
        g.deformation_hidden = 16;
        let t = &mut c.train;
        t.batch_size = 4;
        t.disc_channel_base = 512;
        t.disc_channel_max = 32;
        c
    }

    /// `tiny`, `micro`, `paper`, or a JSON file holding a whole config.
    pub fn named(name: &str) -> anyhow::Result<Self> {
        match name {
            "tiny" => Ok(Config::tiny()),
            "micro" => Ok(Config::micro()),
            "paper" => Ok(Config::paper()),
            path => Config::load(Path::new(path)),
        }
    }

    pub fn load(path: &Path) -> anyhow::Result<Self> {
        use anyhow::Context;
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read config {}", path.display()))?;
        let config: Config = serde_json::from_str(&text)
            .with_context(|| format!("{}: not a valid avatargen config", path.display()))?;
        config
            .validate()
            .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        Ok(config)
    }

    /// Checks every size against its allowed range ([`SIZE_RANGES`]) and every number
    /// for finiteness, then the relations between sizes, then that training needs no
    /// more than [`crate::memory::MAX_TRAINING_BYTES`]; the error names the field at
    /// fault and what is allowed.
    pub fn validate(&self) -> Result<(), String> {
        self.check_ranges()?;
        self.check_relations()?;
        for (part, result) in [
            ("mapping", MappingConfig::from(self).validate()),
            ("synthesis", SynthesisConfig::from(self).validate()),
            ("discriminator", DiscriminatorConfig::from(self).validate()),
            (
                "face discriminator",
                DiscriminatorConfig::from(self).face().validate(),
            ),
        ] {
            result.map_err(|e| format!("{part}: {e}"))?;
        }
        crate::memory::training_estimate(self)
            .check(crate::memory::MAX_TRAINING_BYTES, "the limit of 1 TiB")
    }

    /// Each size within its range and each real number finite (and in its range).
    fn check_ranges(&self) -> Result<(), String> {
        let (g, t, l) = (&self.generator, &self.train, &self.loss);
        let sizes: [(&str, usize); 28] = [
            ("generator.z_dim", g.z_dim),
            ("generator.w_dim", g.w_dim),
            ("generator.mapping_layers", g.mapping_layers),
            ("generator.triplane_resolution", g.triplane_resolution),
            ("generator.triplane_channels", g.triplane_channels),
            ("generator.channel_base", g.channel_base),
            ("generator.channel_max", g.channel_max),
            ("generator.neural_resolution", g.neural_resolution),
            (
                "generator.neural_resolution_final",
                g.neural_resolution_final,
            ),
            ("generator.samples_per_ray", g.samples_per_ray),
            ("generator.image_resolution", g.image_resolution),
            ("generator.superres_channels[0]", g.superres_channels[0]),
            ("generator.superres_channels[1]", g.superres_channels[1]),
            ("generator.feature_channels", g.feature_channels),
            ("generator.decoder_hidden", g.decoder_hidden),
            ("generator.knn_k", g.knn_k),
            ("generator.deformation_hidden", g.deformation_hidden),
            ("generator.deformation_layers", g.deformation_layers),
            (
                "generator.deformation_frequencies",
                g.deformation_frequencies,
            ),
            ("generator.bf16_synthesis_blocks", g.bf16_synthesis_blocks),
            ("train.batch_size", t.batch_size),
            ("train.disc_channel_base", t.disc_channel_base),
            ("train.disc_channel_max", t.disc_channel_max),
            ("train.disc_mapping_layers", t.disc_mapping_layers),
            ("train.mbstd_group", t.mbstd_group),
            ("train.mbstd_channels", t.mbstd_channels),
            ("train.disc_bf16_blocks", t.disc_bf16_blocks),
            ("loss.r1_interval", l.r1_interval),
        ];
        for (name, value) in sizes {
            let (low, high) = size_range(name);
            if !(low..=high).contains(&value) {
                return Err(format!(
                    "{name} = {value} is outside the allowed {low}..={high}"
                ));
            }
        }
        // (name, value, lowest, highest, whether the lowest itself is allowed)
        let reals: [(&str, f64, f64, f64, bool); 27] = [
            (
                "generator.mapping_lr_multiplier",
                g.mapping_lr_multiplier,
                0.0,
                1e3,
                false,
            ),
            ("generator.alpha_init", g.alpha_init, 0.0, 1.0, false),
            (
                "generator.ray_box_margin",
                g.ray_box_margin as f64,
                0.0,
                10.0,
                true,
            ),
            (
                "generator.cull_margin",
                g.cull_margin as f64,
                0.0,
                10.0,
                true,
            ),
            ("generator.background", g.background as f64, -1.0, 1.0, true),
            ("train.lr_generator", t.lr_generator, 0.0, 1.0, false),
            (
                "train.lr_discriminator",
                t.lr_discriminator,
                0.0,
                1.0,
                false,
            ),
            ("train.adam_betas[0]", t.adam_betas[0], 0.0, 0.999_999, true),
            ("train.adam_betas[1]", t.adam_betas[1], 0.0, 0.999_999, true),
            ("train.ema_kimg", t.ema_kimg, 0.0, 1e6, true),
            ("train.growth_kimg", t.growth_kimg, 0.0, 1e9, true),
            ("train.swap_probability", t.swap_probability, 0.0, 1.0, true),
            (
                "train.disc_mapping_lr_multiplier",
                t.disc_mapping_lr_multiplier,
                0.0,
                1e3,
                false,
            ),
            ("train.snapshot_kimg", t.snapshot_kimg, 0.0, 1e9, false),
            ("loss.r1_gamma", l.r1_gamma, 0.0, 1e6, true),
            ("loss.eikonal", l.eikonal, 0.0, 1e6, true),
            ("loss.minimal_surface", l.minimal_surface, 0.0, 1e6, true),
            (
                "loss.minimal_surface_sharpness",
                l.minimal_surface_sharpness,
                0.0,
                1e6,
                false,
            ),
            ("loss.deformation", l.deformation, 0.0, 1e6, true),
            ("loss.prior", l.prior, 0.0, 1e6, true),
            ("loss.prior_kappa", l.prior_kappa, 0.0, 1e3, false),
            ("loss.enclosure", l.enclosure, 0.0, 1e6, true),
            (
                "loss.appearance_diversity",
                l.appearance_diversity,
                0.0,
                1e6,
                true,
            ),
            (
                "loss.appearance_diversity_cap",
                l.appearance_diversity_cap,
                0.0,
                1e6,
                false,
            ),
            ("loss.blur_sigma", l.blur_sigma, 0.0, 1e3, true),
            ("loss.blur_fade_kimg", l.blur_fade_kimg, 0.0, 1e9, true),
            (
                "train.ema_rampup",
                t.ema_rampup.unwrap_or(1.0),
                0.0,
                1e6,
                false,
            ),
        ];
        for (name, value, low, high, low_allowed) in reals {
            let above_low = if low_allowed {
                value >= low
            } else {
                value > low
            };
            if !(value.is_finite() && above_low && value <= high) {
                let open = if low_allowed { "[" } else { "(" };
                return Err(format!(
                    "{name} = {} is outside the allowed {open}{low}, {}]",
                    compact(value),
                    compact(high)
                ));
            }
        }
        if let Some(rgb) = g.background_rgb {
            if rgb
                .iter()
                .any(|v| !(v.is_finite() && (-1.0..=1.0).contains(v)))
            {
                return Err(format!(
                    "generator.background_rgb = {rgb:?} must hold three numbers in [-1, 1]"
                ));
            }
        }
        Ok(())
    }

    /// The relations between sizes.
    fn check_relations(&self) -> Result<(), String> {
        let g = &self.generator;
        let power_of_two = |name: &str, v: usize| {
            if v >= 4 && v.is_power_of_two() {
                Ok(())
            } else {
                Err(format!("generator.{name} = {v} must be a power of two ≥ 4"))
            }
        };
        power_of_two("triplane_resolution", g.triplane_resolution)?;
        power_of_two("neural_resolution", g.neural_resolution)?;
        power_of_two("neural_resolution_final", g.neural_resolution_final)?;
        power_of_two("image_resolution", g.image_resolution)?;
        if g.neural_resolution_final < g.neural_resolution {
            return Err("generator.neural_resolution_final is below neural_resolution".into());
        }
        if g.image_resolution < g.neural_resolution_final {
            return Err(
                "generator.image_resolution is below the neural rendering resolution".into(),
            );
        }
        if g.feature_channels < 3 {
            return Err("generator.feature_channels must be at least 3 (raw RGB)".into());
        }
        if g.knn_k == 0 || g.knn_k > 8 {
            return Err(format!("generator.knn_k = {} must be in 1..=8", g.knn_k));
        }
        if g.samples_per_ray < 2 {
            return Err("generator.samples_per_ray must be at least 2".into());
        }
        for (name, v) in [
            ("z_dim", g.z_dim),
            ("w_dim", g.w_dim),
            ("triplane_channels", g.triplane_channels),
        ] {
            if v == 0 {
                return Err(format!("generator.{name} must be positive"));
            }
        }
        if g.alpha_init.is_nan() || g.alpha_init <= 0.0 {
            return Err("generator.alpha_init must be positive".into());
        }
        if let Some(floor) = g.alpha_min {
            if !(floor > 0.0 && floor <= g.alpha_init) {
                return Err(format!(
                    "generator.alpha_min must be positive and at most generator.alpha_init \
                     ({}), not {floor}",
                    g.alpha_init
                ));
            }
        }
        if g.mapping_lr_multiplier.is_nan() || g.mapping_lr_multiplier <= 0.0 {
            return Err("generator.mapping_lr_multiplier must be positive".into());
        }
        if !(0.0..1.0).contains(&g.w_avg_beta) {
            return Err("generator.w_avg_beta must be in [0, 1)".into());
        }
        let t = &self.train;
        if t.disc_mapping_lr_multiplier.is_nan() || t.disc_mapping_lr_multiplier <= 0.0 {
            return Err("train.disc_mapping_lr_multiplier must be positive".into());
        }
        if t.mbstd_channels == 0 {
            return Err("train.mbstd_channels must be at least 1".into());
        }
        let l = &self.loss;
        if !(l.appearance_diversity >= 0.0 && l.appearance_diversity.is_finite()) {
            return Err("loss.appearance_diversity must be a finite number ≥ 0".into());
        }
        if !(l.appearance_diversity_cap > 0.0 && l.appearance_diversity_cap.is_finite()) {
            return Err("loss.appearance_diversity_cap must be a finite number > 0".into());
        }
        if l.blur_sigma > 0.0 && l.blur_fade_kimg <= 0.0 {
            return Err(
                "loss.blur_sigma > 0 needs loss.blur_fade_kimg > 0 (the kimg over which it fades)"
                    .into(),
            );
        }
        if let Some(r) = t.ema_rampup {
            if r.is_nan() || r <= 0.0 {
                return Err("train.ema_rampup must be positive when given".into());
            }
        }
        if t.batch_size == 0 {
            return Err("train.batch_size must be at least 1".into());
        }
        if t.disc_mapping_layers == 0 {
            return Err("train.disc_mapping_layers must be at least 1".into());
        }
        let superres = SuperResolutionConfig::from(self);
        superres
            .validate()
            .map_err(|e| format!("generator.superres_channels / image_resolution: {e}"))?;
        Ok(())
    }
}

impl From<&Config> for MappingConfig {
    /// The generator's mapping network: z and the conditioning camera to w.
    fn from(c: &Config) -> Self {
        let g = &c.generator;
        MappingConfig {
            z_dim: g.z_dim as i64,
            c_dim: CAMERA_LABEL_LEN as i64,
            w_dim: g.w_dim as i64,
            num_layers: g.mapping_layers as i64,
            lr_multiplier: g.mapping_lr_multiplier,
            w_avg_beta: g.w_avg_beta,
        }
    }
}

impl From<&Config> for SynthesisConfig {
    /// The tri-plane backbone: 3 planes of `triplane_channels` each.
    fn from(c: &Config) -> Self {
        let g = &c.generator;
        SynthesisConfig {
            w_dim: g.w_dim as i64,
            resolution: g.triplane_resolution as i64,
            out_channels: 3 * g.triplane_channels as i64,
            channel_base: g.channel_base as i64,
            channel_max: g.channel_max as i64,
            bf16_blocks: g.bf16_synthesis_blocks as i64,
        }
    }
}

impl From<&Config> for SuperResolutionConfig {
    /// From the feature image at the final neural resolution to the output image.
    fn from(c: &Config) -> Self {
        let g = &c.generator;
        SuperResolutionConfig {
            in_channels: g.feature_channels as i64,
            in_resolution: g.neural_resolution_final as i64,
            out_resolution: g.image_resolution as i64,
            w_dim: g.w_dim as i64,
            channels: [g.superres_channels[0] as i64, g.superres_channels[1] as i64],
            bf16: g.bf16_superres,
        }
    }
}

impl From<&Config> for DiscriminatorConfig {
    /// The dual discriminator on the final image ⊕ upsampled raw render, conditioned on
    /// camera and body; [`DiscriminatorConfig::face`] derives the face discriminator.
    fn from(c: &Config) -> Self {
        let t = &c.train;
        DiscriminatorConfig {
            resolution: c.generator.image_resolution as i64,
            in_channels: 6,
            c_dim: if t.disc_conditioning {
                DISCRIMINATOR_CONDITIONING_LEN as i64
            } else {
                0
            },
            channel_base: t.disc_channel_base as i64,
            channel_max: t.disc_channel_max as i64,
            mapping_layers: t.disc_mapping_layers as i64,
            mapping_lr_multiplier: t.disc_mapping_lr_multiplier,
            mbstd_group: t.mbstd_group as i64,
            mbstd_channels: t.mbstd_channels as i64,
            bf16_blocks: t.disc_bf16_blocks as i64,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_validate_and_round_trip_through_json() {
        for c in [Config::paper(), Config::tiny()] {
            c.validate().unwrap();
            let text = serde_json::to_string(&c).unwrap();
            let back: Config = serde_json::from_str(&text).unwrap();
            assert_eq!(back, c);
        }
    }

    #[test]
    fn bad_sizes_name_the_field() {
        let mut c = Config::tiny();
        c.generator.triplane_resolution = 48;
        assert!(c.validate().unwrap_err().contains("triplane_resolution"));
        let mut c = Config::tiny();
        c.generator.knn_k = 0;
        assert!(c.validate().unwrap_err().contains("knn_k"));
        let mut c = Config::tiny();
        c.generator.w_avg_beta = 1.0;
        assert!(c.validate().unwrap_err().contains("w_avg_beta"));
        for floor in [0.0, f64::NAN, c.generator.alpha_init * 2.0] {
            let mut c = Config::tiny();
            c.generator.alpha_min = Some(floor);
            assert!(c.validate().unwrap_err().contains("generator.alpha_min"));
        }
        // Older configs have no floor.
        let mut json: serde_json::Value = serde_json::to_value(Config::tiny()).unwrap();
        json["generator"]
            .as_object_mut()
            .unwrap()
            .remove("alpha_min");
        let back: Config = serde_json::from_value(json).unwrap();
        assert_eq!(back.generator.alpha_min, None);
    }

    #[test]
    fn zero_and_absurd_sizes_are_refused_naming_the_field_and_range() {
        type Edit = fn(&mut Config);
        let cases: [(Edit, &str); 12] = [
            (
                |c| c.generator.channel_base = 0,
                "generator.channel_base = 0 is outside the allowed 1..=",
            ),
            (
                |c| c.generator.mapping_layers = 0,
                "generator.mapping_layers = 0 is outside the allowed 1..=32",
            ),
            (
                |c| c.generator.decoder_hidden = 0,
                "generator.decoder_hidden = 0",
            ),
            (
                |c| c.generator.deformation_hidden = 0,
                "generator.deformation_hidden = 0",
            ),
            (
                |c| c.generator.superres_channels = [0, 32],
                "generator.superres_channels[0] = 0",
            ),
            (
                |c| c.train.disc_channel_base = 0,
                "train.disc_channel_base = 0",
            ),
            (
                |c| c.train.disc_channel_max = 0,
                "train.disc_channel_max = 0",
            ),
            (
                |c| c.generator.triplane_resolution = 1 << 20,
                "generator.triplane_resolution = 1048576 is outside the allowed 4..=2048",
            ),
            (
                |c| c.generator.z_dim = 1_000_000_000,
                "generator.z_dim = 1000000000 is outside the allowed 1..=4096",
            ),
            (
                |c| c.generator.samples_per_ray = 10_000_000,
                "generator.samples_per_ray = 10000000 is outside the allowed 2..=1024",
            ),
            (
                |c| c.train.lr_generator = f64::INFINITY,
                "train.lr_generator = inf is outside the allowed (0, 1]",
            ),
            (
                |c| c.generator.background_rgb = Some([0.0, f32::NAN, 0.0]),
                "generator.background_rgb",
            ),
        ];
        for (edit, expected) in cases {
            let mut c = Config::tiny();
            edit(&mut c);
            let e = c.validate().unwrap_err();
            assert!(e.contains(expected), "{e:?} lacks {expected:?}");
        }
        for (name, _, _) in SIZE_RANGES {
            assert_ne!(size_range(name), (0, usize::MAX), "{name}");
        }
    }

    #[test]
    fn sizes_within_range_that_need_over_a_tebibyte_are_refused_naming_the_knob() {
        let mut c = Config::tiny();
        c.train.batch_size = 1024;
        c.generator.triplane_resolution = 2048;
        c.generator.triplane_channels = 512;
        let e = c.validate().unwrap_err();
        assert!(e.contains("above the limit of 1 TiB"), "{e}");
        assert!(e.contains("the tri-plane batch"), "{e}");
        assert!(e.contains("generator.triplane_resolution"), "{e}");
    }

    #[test]
    fn part_configs_follow_the_whole() {
        for c in [Config::paper(), Config::tiny()] {
            let g = &c.generator;
            let superres = SuperResolutionConfig::from(&c);
            assert_eq!(superres.in_channels, g.feature_channels as i64);
            assert_eq!(superres.in_resolution, g.neural_resolution_final as i64);
            assert_eq!(superres.out_resolution, g.image_resolution as i64);
            let synthesis = SynthesisConfig::from(&c);
            assert_eq!(synthesis.out_channels, 3 * g.triplane_channels as i64);
            let mapping = MappingConfig::from(&c);
            assert_eq!(mapping.c_dim, 25);
            assert_eq!(mapping.lr_multiplier, g.mapping_lr_multiplier);
            let d = DiscriminatorConfig::from(&c);
            assert_eq!(d.c_dim, 25 + 86);
            assert_eq!(d.mbstd_group, c.train.mbstd_group as i64);
            d.validate().unwrap();
            d.face().validate().unwrap();
        }
    }

    #[test]
    fn configs_without_the_newer_fields_load_with_the_values_they_were_trained_with() {
        let mut value = serde_json::to_value(Config::tiny()).unwrap();
        for (section, key) in [
            ("generator", "mapping_lr_multiplier"),
            ("generator", "w_avg_beta"),
            ("train", "disc_mapping_lr_multiplier"),
            ("train", "mbstd_group"),
            ("train", "mbstd_channels"),
            ("loss", "appearance_diversity"),
            ("loss", "appearance_diversity_cap"),
            ("loss", "blur_sigma"),
            ("loss", "blur_fade_kimg"),
            ("generator", "superres_noise"),
            ("generator", "triplane_noise"),
            ("generator", "triplane_noise_fixed"),
            ("loss", "enclosure"),
        ] {
            value[section].as_object_mut().unwrap().remove(key).unwrap();
        }
        let back: Config = serde_json::from_value(value).unwrap();
        // A run from before the appearance-diversity term was trained without it.
        let mut expected = Config::tiny();
        expected.loss.appearance_diversity = 0.0;
        // One from before the discriminator's blur, without it.
        expected.loss.blur_sigma = 0.0;
        expected.loss.blur_fade_kimg = 0.0;
        // One from before the enclosure term, without it.
        expected.loss.enclosure = 0.0;
        // And with noise in the super-resolution.
        expected.generator.superres_noise = true;
        expected.generator.triplane_noise = true;
        assert_eq!(back, expected);
    }
}
