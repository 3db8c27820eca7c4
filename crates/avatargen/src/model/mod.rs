//! The generator G(z | c, p) and its parts, a file per concept of the paper:
//!
//! - [`generator`]: mapping → tri-plane → render in the posed body → super-resolution;
//! - [`input`]: latents, cameras and bodies as a batch; [`loaded`]: weights + context;
//! - [`triplane`]: sampling the canonical tri-plane F(x̄);
//! - [`canonical_mapping`]: x̄ = LBS⁻¹(x) + Δx̄; [`deformation`]: the Δx̄ network;
//! - [`body_sdf`]: d_o(x) of the posed body; [`body_context`]: the posed bodies of a
//!   batch and their spatial structures; [`device_geometry`]: the same look-ups in
//!   tensor operations (the `device` geometry backend);
//! - [`neural_field`]: d = d_o + Δd, σ with a learnable α, colour features, evaluated
//!   at observation-space points; [`decoders`]: the two MLPs on tri-plane features;
//! - [`superres`]: EG3D's super-resolution of the feature image.

pub mod body_context;
pub mod body_sdf;
pub mod canonical_mapping;
pub mod decoders;
pub mod deformation;
pub mod device_geometry;
pub mod generator;
pub mod grid_distances;
pub mod input;
pub mod loaded;
pub mod neural_field;
pub mod superres;
pub mod triplane;

pub use body_context::{BodyContext, PosedBodies};
pub use device_geometry::GeometryBackend;
pub use generator::{GenerateOptions, Generator, GeneratorOutput};
pub use input::{latent, CameraLabel, GeneratorInput};
pub use loaded::{LoadedGenerator, Weights};
pub use neural_field::{FieldBatch, NeuralField};
