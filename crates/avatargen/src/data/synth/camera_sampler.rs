//! Cameras as in fashion photos: a portrait focal length (14–26° vertical field of view,
//! 50–100 mm on a full-frame camera), the whole person in frame filling 80–94% of its
//! height or width, the camera a little above the body's middle looking slightly down,
//! and yaw mostly frontal: 55% front (σ 18°), 25% side (±90°, σ 20°), 15% back
//! (180°, σ 20°), 5% anywhere.

use super::pose_sampler::normal;
use anyhow::Result;
use avatargen_geometry::camera::Camera;
use avatargen_geometry::vec3::{self, Vec3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// How a photo is taken, before the person's extent is known.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ViewSpec {
    /// Radians about world Y; 0 in front of the body (+Z side).
    pub yaw: f32,
    /// Radians of elevation (positive looks down).
    pub pitch: f32,
    pub fov_degrees: f32,
    /// Fraction of the frame the person's larger extent fills.
    pub fill: f32,
    /// Offset of the person from the frame centre, as a fraction of the free margin.
    pub offset: [f32; 2],
}

pub fn sample_view(rng: &mut ChaCha8Rng) -> ViewSpec {
    let mode = rng.gen::<f64>();
    let yaw_degrees = if mode < 0.55 {
        normal(rng, 0.0, 18.0)
    } else if mode < 0.8 {
        let side = if rng.gen_bool(0.5) { 90.0 } else { -90.0 };
        normal(rng, side, 20.0)
    } else if mode < 0.95 {
        normal(rng, 180.0, 20.0)
    } else {
        rng.gen_range(-180.0..180.0)
    };
    ViewSpec {
        yaw: (yaw_degrees as f32).to_radians(),
        pitch: normal(rng, 0.05, 0.04).clamp(-0.1, 0.2) as f32,
        fov_degrees: rng.gen_range(14.0..26.0),
        fill: rng.gen_range(0.8..0.94),
        offset: [rng.gen_range(-0.5..0.5), rng.gen_range(-0.5..0.5)],
    }
}

/// The camera of `view` that frames `points` (the dressed, posed person): centred, then
/// moved back or forth until the larger extent fills `fill` of the frame, then shifted by
/// `offset` within the free margin. Every point ends up inside the frame.
pub fn frame_camera(points: &[Vec3], view: &ViewSpec) -> Result<Camera> {
    let (lo, hi) = vec3::bounds(points);
    let mut target = vec3::scale(vec3::add(lo, hi), 0.5);
    let half_tan = (0.5 * view.fov_degrees.to_radians()).tan();
    let size = vec3::norm(vec3::sub(hi, lo));
    let mut distance = (0.5 * size / half_tan / view.fill).max(0.5);
    // Sparse points are enough to measure the extent.
    let step = (points.len() / 2000).max(1);
    let sample: Vec<Vec3> = points.iter().step_by(step).copied().collect();
    let mut camera = Camera::orbit(view.yaw, view.pitch, distance, target, view.fov_degrees)?;
    for _ in 0..6 {
        let (u, v) = extent(&camera, &sample, half_tan);
        let centre = [(u.0 + u.1) * 0.5, (v.0 + v.1) * 0.5];
        let half = ((u.1 - u.0) * 0.5).max((v.1 - v.0) * 0.5);
        // Normalised coordinate 1 is tan(fov/2) times the depth: shift the target there.
        let r = camera.rotation();
        let right = [r[0][0], r[1][0], r[2][0]];
        let down = [r[0][1], r[1][1], r[2][1]];
        let shift = half_tan * distance;
        target = vec3::add(target, vec3::scale(right, centre[0] * shift));
        target = vec3::add(target, vec3::scale(down, centre[1] * shift));
        distance *= half / view.fill;
        camera = Camera::orbit(view.yaw, view.pitch, distance, target, view.fov_degrees)?;
    }
    let (u, v) = extent(&camera, &sample, half_tan);
    let margin = [1.0 - (u.1 - u.0) * 0.5, 1.0 - (v.1 - v.0) * 0.5];
    let r = camera.rotation();
    let right = [r[0][0], r[1][0], r[2][0]];
    let down = [r[0][1], r[1][1], r[2][1]];
    let shift = half_tan * distance * 0.9;
    // Moving the target by +s moves the person by −s in the image.
    target = vec3::add(
        target,
        vec3::scale(right, -view.offset[0] * margin[0].max(0.0) * shift),
    );
    target = vec3::add(
        target,
        vec3::scale(down, -view.offset[1] * margin[1].max(0.0) * shift),
    );
    camera = Camera::orbit(view.yaw, view.pitch, distance, target, view.fov_degrees)?;
    // Guarantee: everything (not only the sample) in frame.
    for _ in 0..20 {
        let (u, v) = extent(&camera, points, half_tan);
        if u.0 > -0.995 && u.1 < 0.995 && v.0 > -0.995 && v.1 < 0.995 {
            break;
        }
        distance *= 1.05;
        camera = Camera::orbit(view.yaw, view.pitch, distance, target, view.fov_degrees)?;
    }
    Ok(camera)
}

/// Min and max of normalised image coordinates (−1..1 across the frame) of `points`.
fn extent(camera: &Camera, points: &[Vec3], half_tan: f32) -> ((f32, f32), (f32, f32)) {
    let mut u = (f32::INFINITY, f32::NEG_INFINITY);
    let mut v = (f32::INFINITY, f32::NEG_INFINITY);
    for &p in points {
        let c = camera.world_to_camera(p);
        let z = c[2].max(1e-3);
        let (x, y) = (c[0] / z / half_tan, c[1] / z / half_tan);
        u = (u.0.min(x), u.1.max(x));
        v = (v.0.min(y), v.1.max(y));
    }
    (u, v)
}
