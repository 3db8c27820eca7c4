//! Where along each ray the field is evaluated: stratified samples between near and
//! far, near/far narrowed to the band around the posed body, and the culling that lets
//! samples far from the body skip the networks.
//!
//! Culling invariant: a sample farther than `cull_margin` from the posed surface
//! (outside, or deep inside) counts as empty. The nearest-vertex test comes first and
//! is conservative: a sample farther than margin + the template's longest edge from
//! every vertex is farther than the margin from every triangle.

use crate::model::body_sdf::ClosestSurface;
use crate::model::canonical_mapping::NearestVertices;
use crate::model::neural_field::FieldBatch;
use crate::timing::{stage, Stage};
use anyhow::Result;
use avatargen_body::tensors::{tensor_to_points, tensor_to_vec_f32};
use avatargen_geometry::kdtree::{KdTree, FAR_INDEX};
use avatargen_geometry::vec3::Vec3;
use tch::{Device, Kind, Tensor};

/// Sample distances (R, N) between `near` and `far` (R,), N strata of equal length; the
/// midpoints, or a uniform random point per stratum with `jitter`. Also each sample's
/// δ_i = t_{i+1} − t_i (the last one takes its stratum length).
pub fn stratified_depths(
    near: &Tensor,
    far: &Tensor,
    samples: i64,
    jitter: bool,
) -> (Tensor, Tensor) {
    let rays = near.size()[0];
    let options = (Kind::Float, near.device());
    let offset = if jitter {
        Tensor::rand([rays, samples], options)
    } else {
        Tensor::full([rays, samples], 0.5, options)
    };
    let strata = Tensor::arange(samples, options).unsqueeze(0) + offset;
    let step = ((far - near) / samples as f64).unsqueeze(1);
    let t = near.unsqueeze(1) + &strata * &step;
    let gaps = t.narrow(1, 1, samples - 1) - t.narrow(1, 0, samples - 1);
    let deltas = Tensor::cat(&[gaps, step], 1);
    (t, deltas)
}

/// Where each ray of a chunk enters and leaves the region worth sampling: near, far
/// (R,) and whether it crosses it at all (R,).
pub struct RaySpans {
    pub near: Tensor,
    pub far: Tensor,
    pub hit: Tensor,
}

/// `spans` narrowed to where each ray passes within `radius` of a vertex of `tree`: a
/// pass of `samples` midpoints between the given bounds finds the first and last such
/// sample, and the bounds become one step beyond them. Rays with none are empty.
pub fn body_band_bounds(
    tree: &KdTree,
    origins: &Tensor,
    dirs: &Tensor,
    spans: &RaySpans,
    samples: i64,
    radius: f32,
) -> Result<RaySpans> {
    let (t, _) = stratified_depths(&spans.near, &spans.far, samples, false);
    let points = (origins.unsqueeze(1) + dirs.unsqueeze(1) * t.unsqueeze(-1)).view([-1, 3]);
    let (index, _) = tree.knn_batch(&tensor_to_points(&points), 1, Some(radius))?;
    let t_values = tensor_to_vec_f32(&t);
    let near_values = tensor_to_vec_f32(&spans.near);
    let far_values = tensor_to_vec_f32(&spans.far);
    let hit_values = Vec::<bool>::try_from(&spans.hit.to_device(Device::Cpu))?;
    let s = samples as usize;
    let rays = near_values.len();
    let mut near = vec![0.0f32; rays];
    let mut far = vec![0.0f32; rays];
    let mut hit = vec![false; rays];
    for ray in 0..rays {
        if !hit_values[ray] {
            continue;
        }
        let row = &index[ray * s..(ray + 1) * s];
        let (Some(first), Some(last)) = (
            row.iter().position(|&i| i != FAR_INDEX),
            row.iter().rposition(|&i| i != FAR_INDEX),
        ) else {
            continue;
        };
        let step = (far_values[ray] - near_values[ray]) / s as f32;
        near[ray] = (t_values[ray * s + first] - step).max(near_values[ray]);
        far[ray] = (t_values[ray * s + last] + step).min(far_values[ray]);
        hit[ray] = far[ray] > near[ray];
    }
    let device = spans.near.device();
    Ok(RaySpans {
        near: Tensor::from_slice(&near).to_device(device),
        far: Tensor::from_slice(&far).to_device(device),
        hit: Tensor::from_slice(&hit).to_device(device),
    })
}

/// The samples of a chunk that go through the networks, with their look-ups.
pub struct SelectedSamples {
    pub points: Vec<Vec3>,
    /// Index of each selected sample among the chunk's samples.
    pub index: Vec<i64>,
    pub lookup: NearestVertices,
    pub closest: ClosestSurface,
}

/// Of the samples `points` (S, 3) of rays `hit` (R,) of body `b`, those on rays that
/// hit, and with `cull` only those within the cull margin of the surface; every one
/// with its nearest vertices and closest surface point.
pub fn select_samples(
    batch: &FieldBatch,
    b: usize,
    points: &Tensor,
    hit: &Tensor,
    cull: bool,
) -> Result<SelectedSamples> {
    let cfg = batch.field.config();
    let per_ray = cfg.samples_per_ray;
    let (candidates, candidate_points, lookup) = stage(Stage::CanonicalMapping, || {
        let all_points = tensor_to_points(points);
        let hit_rays = Vec::<bool>::try_from(&hit.to_device(Device::Cpu))?;
        let radius = cull.then_some(cfg.cull_margin + batch.context.max_edge_length);
        let candidates: Vec<usize> = (0..all_points.len())
            .filter(|&i| hit_rays[i / per_ray])
            .collect();
        let candidate_points: Vec<Vec3> = candidates.iter().map(|&i| all_points[i]).collect();
        let lookup =
            NearestVertices::find(&batch.bodies.trees[b], &candidate_points, cfg.knn_k, radius)?;
        anyhow::Ok((candidates, candidate_points, lookup))
    })?;
    stage(Stage::BodySdf, || {
        let near: Vec<usize> = (0..candidates.len())
            .filter(|&i| lookup.is_near(i))
            .collect();
        let near_points: Vec<Vec3> = near.iter().map(|&i| candidate_points[i]).collect();
        let closest = ClosestSurface::find(&batch.bodies.bvhs[b], &near_points)?;
        let kept: Vec<usize> = if cull {
            (0..near.len())
                .filter(|&i| closest.distances[i].abs() < cfg.cull_margin)
                .collect()
        } else {
            (0..near.len()).collect()
        };
        Ok(SelectedSamples {
            points: kept.iter().map(|&i| near_points[i]).collect(),
            index: kept.iter().map(|&i| candidates[near[i]] as i64).collect(),
            lookup: lookup.select(&kept.iter().map(|&i| near[i]).collect::<Vec<_>>()),
            closest: closest.select(&kept),
        })
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn jittered_samples_stay_in_their_strata() {
        tch::manual_seed(3);
        let near = Tensor::from_slice(&[1.0f32, 2.0]);
        let far = Tensor::from_slice(&[2.0f32, 4.0]);
        let (t, d) = stratified_depths(&near, &far, 10, true);
        for r in 0..2 {
            let (n, f) = ([1.0, 2.0][r], [2.0, 4.0][r]);
            for i in 0..10 {
                let v = t.double_value(&[r as i64, i]);
                let lo = n + (f - n) * i as f64 / 10.0;
                assert!(v >= lo - 1e-6 && v <= lo + (f - n) / 10.0 + 1e-6);
            }
            assert!(d.min().double_value(&[]) > 0.0);
        }
    }
}
