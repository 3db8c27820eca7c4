//! StyleGAN2 building blocks (being written).
