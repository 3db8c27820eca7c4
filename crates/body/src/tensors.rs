//! Tensors to plain Rust data, for the CPU-side geometry (k-d trees, BVHs, rasterising)
//! that works on points rather than tensors.

use tch::{Device, Kind, Tensor};

/// Copies a tensor to a flat `Vec<f32>` on the CPU.
pub fn tensor_to_vec_f32(t: &Tensor) -> Vec<f32> {
    let t = t
        .to_device(Device::Cpu)
        .to_kind(Kind::Float)
        .contiguous()
        .view([-1]);
    let n = t.size()[0] as usize;
    let mut out = vec![0.0f32; n];
    t.copy_data(&mut out, n);
    out
}

/// Copies an (N, 3) tensor to points.
pub fn tensor_to_points(t: &Tensor) -> Vec<[f32; 3]> {
    tensor_to_vec_f32(t)
        .chunks_exact(3)
        .map(|c| [c[0], c[1], c[2]])
        .collect()
}
