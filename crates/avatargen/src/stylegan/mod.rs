//! StyleGAN2 building blocks: equalized-lr layers, FIR resampling, modulated
//! convolution, the mapping and synthesis networks (the tri-plane backbone) and EG3D's
//! super-resolution. API summary for the other modules: `API.md` beside this file.

pub mod layers;
pub mod mapping;
pub mod modulated;
pub mod superres;
pub mod synthesis;
pub mod upfirdn;

pub use layers::{Activation, Conv2d, Conv2dConfig, FullyConnected, FullyConnectedConfig};
pub use mapping::{Mapping, MappingConfig};
pub use modulated::{ModulatedConv2d, ModulatedConvConfig, NoiseMode, ToRgb, ToRgbConfig};
pub use superres::{SuperResolution, SuperResolutionConfig};
pub use synthesis::{Synthesis, SynthesisBlock, SynthesisBlockConfig, SynthesisConfig};
