//! What the commands do, built on the library: `generate` (grids and turntables),
//! `animate` (one identity driven by a motion), `invert` (a person from one photo), `edit` (text-guided, with CLIP),
//! `mesh` (marching cubes of d), `body` (the body model posed, as mesh and views), the
//! demo with its report, and the benchmarks. The CLI parses flags and calls these.

pub mod ablate;
pub mod animate;
pub mod bench;
pub mod body;
pub mod cameras;
pub mod demo;
pub mod edit;
pub mod evaluate;
pub mod generate;
pub mod invert;
pub mod mesh;
pub mod preview;
pub mod rig;
