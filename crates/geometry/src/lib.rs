//! Geometry engine of avatargen: the irregular spatial work that batched tensor code
//! does badly (nearest vertices, closest points and signs on triangle meshes, marching
//! cubes, rasterising) plus mesh files. Pure Rust with `rayon`; no torch.
//!
//! Conventions follow `docs/architecture.md`: metres, right-handed, Y up; cameras are cam-to-world
//! 4x4 matrices with OpenCV axes (x right, y down, z forward) and intrinsics normalised by
//! the image size.

pub mod bvh;
pub mod camera;
pub mod error;
pub mod io;
pub mod kdtree;
pub mod marching_cubes;
pub mod mesh;
pub mod number;
pub mod raster;
pub mod vec3;

pub use error::GeometryError;
pub use mesh::TriMesh;
