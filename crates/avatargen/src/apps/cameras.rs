//! Cameras for pictures of avatars: a fashion-photo framing of the posed body, and
//! turntables of it.

use anyhow::Result;
use avatargen_body::tensors::tensor_to_points;
use avatargen_body::{BodyModel, BodyParams, BodyPose};
use avatargen_geometry::camera::Camera;
use avatargen_geometry::vec3::{self, Vec3};

/// A fashion-photo camera on a body with these bounds: yaw about +Y (0 = in front), the
/// body's height filling about 90% of the frame, a long (portrait) focal length.
pub fn portrait_camera(bounds: (Vec3, Vec3), yaw: f32) -> Result<Camera> {
    let (lo, hi) = bounds;
    let centre = vec3::scale(vec3::add(lo, hi), 0.5);
    let distance = 0.55 * (hi[1] - lo[1]).max(0.5) / (0.5 * FRAMING_FOV.to_radians()).tan();
    Ok(Camera::orbit(yaw, 0.05, distance, centre, FRAMING_FOV)?)
}

/// The vertical field of view of the cameras here (degrees): a portrait lens.
pub const FRAMING_FOV: f32 = 15.0;

/// A camera at `yaw` on the centre of `bounds` that holds the whole box from any yaw:
/// the box's near side, at most its horizontal half-diagonal nearer than the centre,
/// spans at most 90% of the frame. For one standing body it is close to
/// [`portrait_camera`]; for a walk it backs off until the whole path fits.
pub fn framing_camera(bounds: (Vec3, Vec3), yaw: f32) -> Result<Camera> {
    let (lo, hi) = bounds;
    let centre = vec3::scale(vec3::add(lo, hi), 0.5);
    Ok(Camera::orbit(
        yaw,
        0.05,
        framing_distance(bounds),
        centre,
        FRAMING_FOV,
    )?)
}

/// The distance from the centre of `bounds` at which [`framing_camera`] stands.
pub fn framing_distance(bounds: (Vec3, Vec3)) -> f32 {
    let (lo, hi) = bounds;
    let half_diagonal = 0.5 * (hi[0] - lo[0]).hypot(hi[2] - lo[2]);
    let extent = (hi[1] - lo[1]).max(2.0 * half_diagonal).max(0.5);
    half_diagonal + 0.55 * extent / (0.5 * FRAMING_FOV.to_radians()).tan()
}

/// The bounds of the body posed in each of `poses`, in batches (no spatial trees).
pub fn posed_bounds(body_model: &BodyModel, poses: &[BodyPose]) -> Result<Vec<(Vec3, Vec3)>> {
    let mut bounds = Vec::with_capacity(poses.len());
    for chunk in poses.chunks(64) {
        let params = BodyParams::from_poses(
            chunk,
            body_model.num_betas(),
            body_model.device(),
            tch::Kind::Float,
        );
        let vertices = tch::no_grad(|| body_model.forward(&params).vertices);
        for i in 0..chunk.len() as i64 {
            let points = tensor_to_points(&vertices.get(i));
            anyhow::ensure!(
                points.iter().flatten().all(|v| v.is_finite()),
                "the body posed in frame {} has non-finite vertices (a pose value too large?)",
                bounds.len()
            );
            bounds.push(vec3::bounds(&points));
        }
    }
    Ok(bounds)
}

/// The cameras of a turntable of `count` views around the posed body, from the front.
pub fn turntable_cameras(
    body_model: &BodyModel,
    pose: &BodyPose,
    count: usize,
) -> Result<Vec<Camera>> {
    let bounds = posed_bounds(body_model, std::slice::from_ref(pose))?[0];
    (0..count)
        .map(|i| portrait_camera(bounds, i as f32 / count as f32 * std::f32::consts::TAU))
        .collect()
}
