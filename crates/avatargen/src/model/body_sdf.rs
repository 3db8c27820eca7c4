//! The body SDF d_o(x) of the posed body (paper sec. 3.3): distance to the closest point
//! of the posed mesh, negative inside. The closest point and the sign come from the BVH
//! on the CPU and are held fixed, so d_o = s·|x − c| is differentiable in x with gradient
//! s·(x − c)/|x − c|, the unit direction away from the surface.

use anyhow::Result;
use avatargen_geometry::bvh::{Bvh, SignedDistanceOptions};
use avatargen_geometry::vec3::Vec3;
use tch::{Device, Kind, Tensor};

/// Closest surface points and inside/outside signs of samples.
#[derive(Debug, Clone)]
pub struct ClosestSurface {
    pub points: Vec<Vec3>,
    /// +1 outside, −1 inside.
    pub signs: Vec<f32>,
    /// The signed distances themselves, from the same search.
    pub distances: Vec<f32>,
}

impl ClosestSurface {
    pub fn find(bvh: &Bvh, queries: &[Vec3]) -> Result<Self> {
        // One search gives both the closest point and the sign (hybrid: pseudo-normal,
        // with the winding number where the mesh overlaps itself).
        let found = bvh.signed_closest_points(queries, &SignedDistanceOptions::default())?;
        let points = found
            .iter()
            .zip(queries)
            .map(|(f, q)| f.closest.map_or(*q, |c| c.point))
            .collect();
        let distances: Vec<f32> = found.iter().map(|f| f.signed_distance).collect();
        let signs = distances
            .iter()
            .map(|d| if *d < 0.0 { -1.0 } else { 1.0 })
            .collect();
        Ok(ClosestSurface {
            points,
            signs,
            distances,
        })
    }

    /// The same look-up restricted to the samples `keep` (indices into this one).
    pub fn select(&self, keep: &[usize]) -> ClosestSurface {
        ClosestSurface {
            points: keep.iter().map(|&i| self.points[i]).collect(),
            signs: keep.iter().map(|&i| self.signs[i]).collect(),
            distances: keep.iter().map(|&i| self.distances[i]).collect(),
        }
    }

    /// d_o (M,) for sample tensors (M, 3) at the queries this was found for.
    pub fn body_sdf(&self, points: &Tensor) -> Tensor {
        let device = points.device();
        let closest = points_tensor(&self.points, device);
        let signs = Tensor::from_slice(&self.signs).to_device(device);
        // The 1e-12 keeps the gradient finite for a sample exactly on the surface.
        ((points - closest)
            .square()
            .sum_dim_intlist(-1, false, Kind::Float)
            + 1e-12)
            .sqrt()
            * signs
    }
}

pub fn points_tensor(points: &[Vec3], device: Device) -> Tensor {
    let flat: Vec<f32> = points.iter().flatten().copied().collect();
    Tensor::from_slice(&flat).view([-1, 3]).to_device(device)
}
