//! The body a label describes, posed and seen through its camera: meshes, projected
//! joints and silhouettes. Shared by the contact sheet, the synthetic renderer and the
//! tests that hold images and labels against each other.

use super::labels::Label;
use anyhow::Result;
use avatargen_body::tensors::tensor_to_points;
use avatargen_body::{BodyModel, BodyParams, BodyPose};
use avatargen_geometry::camera::Camera;
use avatargen_geometry::raster::{rasterize, RasterOptions};
use avatargen_geometry::TriMesh;
use tch::Device;

/// One posed body.
#[derive(Debug, Clone)]
pub struct PosedBody {
    pub mesh: TriMesh,
    /// The 24 SMPL joints, world space.
    pub joints: Vec<[f32; 3]>,
}

/// Poses `bodies` with `model` (one batched forward pass on the CPU).
pub fn pose_bodies(model: &BodyModel, bodies: &[BodyPose]) -> Result<Vec<PosedBody>> {
    if bodies.is_empty() {
        return Ok(Vec::new());
    }
    let params = BodyParams::from_poses(bodies, model.num_betas(), Device::Cpu, model.kind());
    let output = tch::no_grad(|| model.forward(&params));
    (0..bodies.len() as i64)
        .map(|b| {
            Ok(PosedBody {
                mesh: model.mesh(&output.vertices, b)?,
                joints: tensor_to_points(&output.joints.get(b)),
            })
        })
        .collect()
}

/// Poses the bodies of `labels`.
pub fn pose_labels(model: &BodyModel, labels: &[&Label]) -> Result<Vec<PosedBody>> {
    let bodies: Vec<BodyPose> = labels.iter().map(|l| l.body.clone()).collect();
    pose_bodies(model, &bodies)
}

/// Binary silhouette (1 where a pixel centre is covered) of `mesh`.
pub fn silhouette_mask(mesh: &TriMesh, camera: &Camera, resolution: usize) -> Result<Vec<bool>> {
    Ok(depth_and_silhouette(mesh, camera, resolution)?.1)
}

/// The camera-space depth (row-major, `resolution`², infinite where empty) and the
/// silhouette of `mesh` seen by `camera`, from one rasterisation.
pub fn depth_and_silhouette(
    mesh: &TriMesh,
    camera: &Camera,
    resolution: usize,
) -> Result<(Vec<f32>, Vec<bool>)> {
    let raster = rasterize(
        mesh,
        camera,
        resolution,
        resolution,
        &RasterOptions::default(),
    )?;
    let mask = raster.coverage.iter().map(|&c| c > 0.5).collect();
    Ok((raster.depth, mask))
}

/// Intersection over union of two masks of the same size (1 when both are empty).
pub fn iou(a: &[bool], b: &[bool]) -> f64 {
    let (mut inter, mut union) = (0usize, 0usize);
    for (&x, &y) in a.iter().zip(b) {
        inter += (x && y) as usize;
        union += (x || y) as usize;
    }
    if union == 0 {
        1.0
    } else {
        inter as f64 / union as f64
    }
}

/// Pixels of `mask` with a 4-neighbour outside it (or on the image border).
pub fn outline(mask: &[bool], width: usize) -> Vec<bool> {
    let at = |x: isize, y: isize| mask_at(mask, width, x, y);
    (0..mask.len())
        .map(|i| {
            let (x, y) = ((i % width) as isize, (i / width) as isize);
            mask[i] && !(at(x - 1, y) && at(x + 1, y) && at(x, y - 1) && at(x, y + 1))
        })
        .collect()
}

/// Pixel (x, y) of a row-major mask `width` wide; outside the image reads as outside
/// the mask, so callers may look one step past any edge.
pub fn mask_at(mask: &[bool], width: usize, x: isize, y: isize) -> bool {
    x >= 0
        && y >= 0
        && (x as usize) < width
        && (y as usize) < mask.len() / width
        && mask[y as usize * width + x as usize]
}
