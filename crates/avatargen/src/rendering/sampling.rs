//! Where along each ray the field is evaluated: stratified samples between near and
//! far, near/far narrowed to the band around the posed body, and the culling that lets
//! samples far from the body skip the networks.
//!
//! Culling invariant: a sample farther than `cull_margin` from the posed surface
//! (outside, or deep inside) counts as empty. The nearest-vertex test comes first and
//! is conservative: a sample farther than margin + the template's longest edge from
//! every vertex is farther than the margin from every triangle.

use crate::model::body_sdf::points_tensor;
use crate::model::body_sdf::ClosestSurface;
use crate::model::canonical_mapping::NearestVertices;
use crate::model::device_geometry::{nearest_vertices, BodySdfSource, DeviceBody, Skinning};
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
        crate::random_stream::rand(&[rays, samples], options)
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

/// The probe pass of both band searches: `samples` midpoints per ray between the span's
/// bounds, as depths (R, S) and points (R·S, 3).
fn band_probe(origins: &Tensor, dirs: &Tensor, spans: &RaySpans, samples: i64) -> (Tensor, Tensor) {
    let (t, _) = stratified_depths(&spans.near, &spans.far, samples, false);
    let points = (origins.unsqueeze(1) + dirs.unsqueeze(1) * t.unsqueeze(-1)).view([-1, 3]);
    (t, points)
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
    let (t, points) = band_probe(origins, dirs, spans, samples);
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

/// `body_band_bounds` in tensor operations (the device backend): the same pass, with
/// the nearest vertex by brute force against `vertices` (V, 3), so the same bounds.
pub fn body_band_bounds_on_device(
    vertices: &Tensor,
    origins: &Tensor,
    dirs: &Tensor,
    spans: &RaySpans,
    samples: i64,
    radius: f32,
) -> Result<RaySpans> {
    let (t, points) = band_probe(origins, dirs, spans, samples);
    let rays = t.size()[0];
    let lookup = nearest_vertices(vertices, &points, 1, Some(radius))?;
    let near_body = lookup
        .is_near()
        .view([rays, samples])
        .logical_and(&spans.hit.unsqueeze(1));
    let any = near_body.any_dim(1, false);
    // argmax gives the first of equal maxima: the first (last, flipped) sample in band.
    let as_int = near_body.to_kind(Kind::Int64);
    let first = as_int.argmax(1, true);
    let last = (samples - 1) - as_int.flip([1]).argmax(1, true);
    let step = (&spans.far - &spans.near) / samples as f64;
    let near = (t.gather(1, &first, false).squeeze_dim(1) - &step).maximum(&spans.near);
    let far = (t.gather(1, &last, false).squeeze_dim(1) + &step).minimum(&spans.far);
    let hit = any.logical_and(&far.gt_tensor(&near));
    let zero = near.zeros_like();
    Ok(RaySpans {
        near: near.where_self(&hit, &zero),
        far: far.where_self(&hit, &zero),
        hit,
    })
}

/// The samples of a chunk that go through the networks, with their look-ups (from
/// either geometry backend).
pub struct SelectedSamples {
    /// Positions (M, 3) on the chunk's device, detached.
    pub points: Tensor,
    /// Index (M,) (Int64) of each selected sample among the chunk's samples.
    pub index: Tensor,
    /// M.
    pub count: usize,
    pub lookup: Box<dyn Skinning>,
    pub closest: Box<dyn BodySdfSource>,
}

/// Of the samples `points` (S, 3) of rays `hit` (R,) of body `b`, those on rays that
/// hit, and with `cull` only those within the cull margin of the surface; every one
/// with its nearest vertices and closest surface point. With `device` (body `b`'s
/// [`DeviceBody`]) the look-ups are the device backend's, otherwise the engine's.
pub fn select_samples(
    batch: &FieldBatch,
    b: usize,
    points: &Tensor,
    hit: &Tensor,
    cull: bool,
    device: Option<&DeviceBody>,
) -> Result<SelectedSamples> {
    match device {
        Some(body) => select_samples_on_device(batch, body, points, hit, cull),
        None => select_samples_by_engine(batch, b, points, hit, cull),
    }
}

fn select_samples_by_engine(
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
        let device = points.device();
        let kept_points: Vec<Vec3> = kept.iter().map(|&i| near_points[i]).collect();
        let index: Vec<i64> = kept.iter().map(|&i| candidates[near[i]] as i64).collect();
        Ok(SelectedSamples {
            points: points_tensor(&kept_points, device),
            index: Tensor::from_slice(&index).to_device(device),
            count: kept.len(),
            lookup: Box::new(lookup.select(&kept.iter().map(|&i| near[i]).collect::<Vec<_>>())),
            closest: Box::new(closest.select(&kept)),
        })
    })
}

/// The device backend's selection: the same rule (on a hit ray; with `cull`, a vertex
/// within margin + longest edge and |d_o| < margin), with d_o from the body's grid,
/// which is looked at first so that the brute-force k-NN runs on the kept samples only.
fn select_samples_on_device(
    batch: &FieldBatch,
    body: &DeviceBody,
    points: &Tensor,
    hit: &Tensor,
    cull: bool,
) -> Result<SelectedSamples> {
    let cfg = batch.field.config();
    let per_ray = cfg.samples_per_ray as i64;
    let points = points.detach();
    let rays = hit.size()[0];
    let candidates = hit
        .unsqueeze(1)
        .expand([rays, per_ray], false)
        .reshape([-1])
        .nonzero()
        .squeeze_dim(1);
    let mut kept = candidates;
    if cull {
        kept = stage(Stage::BodySdf, || {
            let d = body.grid.sample(&points.index_select(0, &kept));
            let inside = d.abs().lt(f64::from(cfg.cull_margin));
            kept.index_select(0, &inside.nonzero().squeeze_dim(1))
        });
    }
    stage(Stage::CanonicalMapping, || {
        let radius = cull.then_some(cfg.cull_margin + batch.context.max_edge_length);
        let kept_points = points.index_select(0, &kept);
        let lookup = nearest_vertices(&body.vertices, &kept_points, cfg.knn_k, radius)?;
        let near = lookup.is_near().nonzero().squeeze_dim(1);
        let index = kept.index_select(0, &near);
        Ok(SelectedSamples {
            points: kept_points.index_select(0, &near),
            count: index.size()[0] as usize,
            index,
            lookup: Box::new(lookup.select(&near)),
            closest: Box::new(body.grid.shallow_clone()),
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
