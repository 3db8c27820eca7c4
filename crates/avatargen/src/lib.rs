//! AvatarGen: a 3D-aware GAN of animatable clothed humans (paper in
//! `shared/paper/avatargen.tex`, map in `DESIGN.md`).

pub mod atomic;
pub mod config;
pub mod data;
pub mod demo;
pub mod image_io;
pub mod preview;
pub mod stylegan;
pub mod triplane;
