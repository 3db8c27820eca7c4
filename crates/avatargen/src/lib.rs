//! AvatarGen: a 3D-aware GAN of animatable clothed humans (paper in
//! `shared/paper/avatargen.tex`, map in `DESIGN.md`).

pub mod adam;
pub mod atomic;
pub mod bench;
pub mod bench_geometry;
pub mod body_sdf;
pub mod canonical;
pub mod checkpoint;
pub mod config;
pub mod data;
pub mod decoder;
pub mod deformation;
pub mod demo;
pub mod discriminator;
pub mod evaluation;
pub mod generate;
pub mod generator;
pub mod image_io;
pub mod losses;
pub mod mesh_export;
pub mod model;
pub mod posed_body;
pub mod preview;
pub mod rays;
pub mod renderer;
pub mod stylegan;
pub mod train;
pub mod triplane;
pub mod volume;
