//! AvatarGen: a 3D-aware GAN of animatable clothed humans. The folders follow the
//! architecture (`docs/architecture.md` maps each paper concept to its file):
//!
//! - [`model`]: the generator G(z | c, p) and its parts: tri-plane, canonical mapping,
//!   deformation, body SDF, neural field, super-resolution, and the body context;
//! - [`rendering`]: rays, sampling and culling, volume integration, the renderer;
//! - [`stylegan`]: StyleGAN2 layers, FIR resampling, modulated convolution, mapping and
//!   synthesis networks;
//! - [`discriminator`]: the residual discriminator, dual discrimination, the face crop;
//! - [`training`]: the loop, its phases, losses, EMA, optimiser, checkpoints;
//! - [`data`]: datasets, labels, loading, synthetic data;
//! - [`evaluation`]: measures of a generator;
//! - [`apps`]: what the commands do: generate, mesh, body views, demo, benchmarks;
//! - [`config`]: the one configuration, with the presets; [`timing`]: stage times;
//!   [`io`]: images and atomic writes; [`memory`]: what a config needs to train.

pub mod apps;
pub mod batch_shard;
pub mod config;
pub mod data;
pub mod discriminator;
pub mod evaluation;
pub mod io;
pub mod keypoints;
pub mod labelling;
pub mod memory;
pub mod model;
pub mod perceptual;
pub mod random_stream;
pub mod rendering;
pub mod stylegan;
pub mod text;
pub mod timing;
pub mod training;
