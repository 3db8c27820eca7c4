//! Quick looks at meshes: Lambert-shaded renders from cameras placed around a body so
//! it fills the frame. Used by `avatargen body`, the demo and the dataset contact sheet.

use crate::io::images::RgbImage;
use anyhow::Result;
use avatargen_geometry::camera::Camera;
use avatargen_geometry::raster::{shade_lambert, LambertOptions};
use avatargen_geometry::vec3::{self, Vec3};
use avatargen_geometry::TriMesh;

/// Linear RGB of the untextured body in previews.
pub const SKIN_COLOUR: Vec3 = [0.62, 0.42, 0.33];

#[derive(Debug, Clone, Copy)]
pub struct PreviewSettings {
    pub resolution: usize,
    pub fov_y_degrees: f32,
    /// Camera elevation in radians (positive looks down on the body).
    pub pitch: f32,
    pub background: [u8; 3],
}

impl Default for PreviewSettings {
    fn default() -> Self {
        PreviewSettings {
            resolution: 256,
            fov_y_degrees: 20.0,
            pitch: 0.1,
            background: [235, 235, 235],
        }
    }
}

/// A camera at yaw `yaw` (0 = in front of the body, on +Z) whose view holds the whole
/// bounding sphere of `points`.
pub fn framing_camera(points: &[Vec3], yaw: f32, settings: &PreviewSettings) -> Result<Camera> {
    let (lo, hi) = vec3::bounds(points);
    let centre = vec3::scale(vec3::add(lo, hi), 0.5);
    let radius = 0.5 * vec3::norm(vec3::sub(hi, lo));
    let half_fov = 0.5 * settings.fov_y_degrees.to_radians();
    let distance = 1.02 * radius / half_fov.sin();
    Ok(Camera::orbit(
        yaw,
        settings.pitch,
        distance,
        centre,
        settings.fov_y_degrees,
    )?)
}

/// `views` renders evenly spaced in yaw, starting from the front.
pub fn render_views(
    mesh: &TriMesh,
    colours: &[Vec3],
    views: usize,
    settings: &PreviewSettings,
) -> Result<Vec<RgbImage>> {
    (0..views)
        .map(|v| {
            let yaw = v as f32 / views as f32 * std::f32::consts::TAU;
            render_view(mesh, colours, yaw, settings)
        })
        .collect()
}

pub fn render_view(
    mesh: &TriMesh,
    colours: &[Vec3],
    yaw: f32,
    settings: &PreviewSettings,
) -> Result<RgbImage> {
    let camera = framing_camera(&mesh.positions, yaw, settings)?;
    // A light over the camera's shoulder, so every view is lit from the front.
    let options = LambertOptions {
        background: settings.background,
        light_direction: vec3::add(
            vec3::normalize(vec3::scale(camera.forward(), -1.0)),
            [0.3, 0.6, 0.0],
        ),
        ..LambertOptions::default()
    };
    let r = settings.resolution;
    let data = shade_lambert(mesh, colours, &camera, r, r, &options)?;
    RgbImage::new(r, r, data)
}
