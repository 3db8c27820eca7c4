//! StyleGAN2 building blocks: equalized-lr layers, FIR resampling, modulated
//! convolution, and the mapping and synthesis networks (the tri-plane backbone; EG3D's
//! super-resolution, built from these blocks, is `model::superres`).

pub mod layers;
pub mod mapping;
pub mod modulated;
pub mod synthesis;
pub mod upfirdn;

pub use layers::{Activation, Conv2d, Conv2dConfig, FullyConnected, FullyConnectedConfig};
pub use mapping::{Mapping, MappingConfig};
pub use modulated::{ModulatedConv2d, ModulatedConvConfig, NoiseMode, ToRgb, ToRgbConfig};
pub use synthesis::{Synthesis, SynthesisBlock, SynthesisBlockConfig, SynthesisConfig};
