//! `avatargen mesh`: the zero level set of d by marching cubes, in a pose or in the
//! canonical space, coloured by the colour branch.

use super::cameras::portrait_camera;
use crate::model::device_geometry::{DeviceBody, GridSpec};
use crate::model::neural_field::canonical_field_at_points;
use crate::model::{FieldBatch, GeneratorInput, GeometryBackend, LoadedGenerator, PosedBodies};
use crate::stylegan::NoiseMode;
use anyhow::Result;
use avatargen_body::tensors::tensor_to_vec_f32;
use avatargen_body::BodyPose;
use avatargen_geometry::bvh::SignedDistanceOptions;
use avatargen_geometry::marching_cubes::{marching_cubes, ScalarGrid};
use avatargen_geometry::raster::srgb_to_linear;
use avatargen_geometry::vec3::{self, Vec3};
use avatargen_geometry::TriMesh;
use indicatif::{ProgressBar, ProgressStyle};

/// Where to extract the avatar.
#[derive(Debug, Clone)]
pub enum MeshSpace {
    Posed(BodyPose),
    Canonical,
}

/// Grid points per side a mesh may be extracted at: 1024³ points already take about
/// 13 GB for their positions and distances.
pub const MIN_RESOLUTION: usize = 8;
pub const MAX_RESOLUTION: usize = 1024;

/// Points evaluated per network call.
const CHUNK: usize = 65_536;

/// The avatar of `seed` as a coloured mesh, from a `resolution`³ grid over the body's
/// box. Grid points farther than the cull margin from the body take the body's own
/// (truncated) SDF, which the residual leaves unchanged there; the rest are evaluated.
pub fn extract(
    model: &LoadedGenerator,
    seed: u64,
    space: &MeshSpace,
    resolution: usize,
    truncation: f64,
) -> Result<TriMesh> {
    anyhow::ensure!(
        (MIN_RESOLUTION..=MAX_RESOLUTION).contains(&resolution),
        "--resolution {resolution} is outside {MIN_RESOLUTION}..={MAX_RESOLUTION} (grid points per side; memory grows with its cube)"
    );
    let cfg = &model.config().generator;
    let device = model.device();
    // The latent is conditioned on a frontal camera, the view the avatar is made for.
    let front = portrait_camera(([-0.5, -1.0, -0.3], [0.5, 0.8, 0.3]), 0.0)?;
    let body_vector = match space {
        MeshSpace::Posed(pose) => pose.to_vector(),
        MeshSpace::Canonical => BodyPose::default().to_vector(),
    };
    let input = GeneratorInput::from_seeds(
        &[seed],
        cfg.z_dim,
        &[front.to_label()],
        &[front.to_label()],
        &[body_vector],
        device,
    )?;
    let (ws, planes) = tch::no_grad(|| {
        let ws = model
            .generator
            .map(&input.z, &input.conditioning_camera, truncation, false);
        let planes = model.generator.triplane(&ws, NoiseMode::Const);
        (ws, planes)
    });
    let w = ws.select(1, 0);
    let bodies = match space {
        MeshSpace::Posed(_) => Some(PosedBodies::new(&model.context, &input.body)?),
        MeshSpace::Canonical => None,
    };
    // With the device backend the posed body's d_o and nearest vertices come from its
    // grid and vertices on the device (the canonical body has no such backend).
    let device_body = match (
        &bodies,
        GeometryBackend::resolve(cfg.geometry_backend, device),
    ) {
        (Some(bodies), GeometryBackend::Device) => Some(DeviceBody::new(
            bodies,
            0,
            cfg.ray_box_margin,
            &GridSpec::for_cull_margin(cfg.cull_margin),
            device,
        )?),
        _ => None,
    };
    // The body's own BVH gives the SDF outside the band; both are built already.
    let (bvh, (lo, hi)) = match &bodies {
        Some(bodies) => (&bodies.bvhs[0], bodies.bounds[0]),
        None => (
            &model.context.canonical_bvh,
            vec3::bounds(&avatargen_body::tensors::tensor_to_points(
                &model.context.canonical.vertices,
            )),
        ),
    };
    let margin = cfg.ray_box_margin;
    let lo = lo.map(|v| v - margin);
    let hi = hi.map(|v| v + margin);
    let extent = (0..3).map(|k| hi[k] - lo[k]).fold(0.0f32, f32::max);
    let spacing = extent / (resolution.max(8) - 1) as f32;
    let dims = [0, 1, 2].map(|k| (((hi[k] - lo[k]) / spacing).ceil() as usize + 1).max(2));
    let mut points = Vec::with_capacity(dims[0] * dims[1] * dims[2]);
    for z in 0..dims[2] {
        for y in 0..dims[1] {
            for x in 0..dims[0] {
                points.push([
                    lo[0] + x as f32 * spacing,
                    lo[1] + y as f32 * spacing,
                    lo[2] + z as f32 * spacing,
                ]);
            }
        }
    }
    let options = SignedDistanceOptions {
        max_distance: Some(cfg.cull_margin),
        ..SignedDistanceOptions::default()
    };
    let mut values = bvh.signed_distances(&points, &options)?;
    let band: Vec<usize> = (0..points.len())
        .filter(|&i| values[i].abs() < cfg.cull_margin)
        .collect();
    let bar = ProgressBar::new(band.len() as u64).with_style(ProgressStyle::with_template(
        "mesh {bar:40} {pos}/{len} points [{elapsed}<{eta}]",
    )?);
    let evaluate = |chunk: &[Vec3]| -> Result<(Vec<f32>, Vec<f32>)> {
        let (sdf, colour) = tch::no_grad(|| match &bodies {
            Some(bodies) => FieldBatch {
                field: &model.generator.field,
                context: &model.context,
                bodies,
                planes: &planes,
                w: &w,
                body_vectors: &input.body,
            }
            .at_points_with(0, chunk, false, device_body.as_ref())
            .map(|(_, sdf, colour)| (sdf, colour)),
            None => {
                canonical_field_at_points(&model.generator.field, &model.context, &planes, chunk)
            }
        })?;
        Ok((
            tensor_to_vec_f32(&sdf),
            tensor_to_vec_f32(&colour.narrow(1, 0, 3)),
        ))
    };
    for indices in band.chunks(CHUNK) {
        let chunk: Vec<Vec3> = indices.iter().map(|&i| points[i]).collect();
        let (sdf, _) = evaluate(&chunk)?;
        for (&i, d) in indices.iter().zip(sdf) {
            values[i] = d;
        }
        bar.inc(indices.len() as u64);
    }
    bar.finish_and_clear();
    let grid = ScalarGrid::new(&values, dims, lo, [spacing; 3])?;
    let mut mesh = marching_cubes(&grid, 0.0)?;
    let mut colours = Vec::with_capacity(mesh.positions.len());
    for chunk in mesh.positions.chunks(CHUNK) {
        let (_, rgb) = evaluate(chunk)?;
        colours.extend(rgb.chunks_exact(3).map(|c| {
            [0, 1, 2].map(|k| srgb_to_linear((c[k].clamp(0.0, 1.0) * 255.0).round() as u8))
        }));
    }
    mesh.colors = Some(colours);
    Ok(mesh)
}
