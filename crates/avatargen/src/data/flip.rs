//! Horizontal-flip augmentation that keeps image, camera and body consistent.
//!
//! Flipping an image left-right shows the mirror image of the scene. We mirror the world
//! across its YZ plane (`x → −x`, the body's sagittal plane, matrix `M = diag(−1,1,1,1)`)
//! and the camera frame across its own YZ plane (`F = diag(−1,1,1,1)`), so that
//!
//! ```text
//! cam_to_world' = M · cam_to_world · F        (still a rotation: det(M R F) = det R)
//! cx' = 1 − cx,  skew' = −skew                 (normalised intrinsics)
//! ```
//!
//! A world point `P` seen at pixel `(u, v)` by the old camera: its mirror `M P`, seen by
//! the new camera, has camera coordinates `F · C⁻¹ · M · M · P = F p_c = (−x, y, z)`,
//! hence `u' = fx·(−x/z) − skew·y/z + (W − cx_px) = W − u` and `v' = v`: exactly the
//! flipped image. The body is mirrored by [`BodyPose::mirrored`] (left/right joints
//! swapped, axis-angles `(x, −y, −z)`, `transl.x` negated), which poses the mirrored
//! body for a left/right symmetric model. Betas are kept: the shape space of a
//! symmetric model is symmetric.

use super::labels::Label;
use crate::io::images::RgbImage;
use avatargen_geometry::camera::LABEL_LEN as CAMERA_LABEL_LEN;

/// The 25-float camera label of the mirrored camera (see the module documentation).
pub fn mirror_camera(camera: &[f32; CAMERA_LABEL_LEN]) -> [f32; CAMERA_LABEL_LEN] {
    let sign = [-1.0f32, 1.0, 1.0, 1.0];
    let mut out = *camera;
    for r in 0..4 {
        for c in 0..4 {
            out[4 * r + c] = sign[r] * camera[4 * r + c] * sign[c];
        }
    }
    // Intrinsics rows [fx, skew, cx], [0, fy, cy], [0, 0, 1], normalised by the size.
    out[17] = -camera[17];
    out[18] = 1.0 - camera[18];
    out
}

impl Label {
    /// The label of the horizontally flipped image.
    pub fn flipped(&self) -> Label {
        Label {
            camera: mirror_camera(&self.camera),
            body: self.body.mirrored(),
        }
    }
}

/// The image mirrored left-right.
pub fn flip_image(image: &RgbImage) -> RgbImage {
    let mut data = Vec::with_capacity(image.data.len());
    for row in image.data.chunks_exact(image.width * 3) {
        for pixel in row.chunks_exact(3).rev() {
            data.extend_from_slice(pixel);
        }
    }
    RgbImage {
        width: image.width,
        height: image.height,
        data,
    }
}

/// A single-channel image (mask) mirrored left-right.
pub fn flip_gray(data: &[u8], width: usize) -> Vec<u8> {
    data.chunks_exact(width)
        .flat_map(|row| row.iter().rev().copied())
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use avatargen_geometry::camera::Camera;

    #[test]
    fn mirrored_camera_sees_the_mirrored_point_at_the_flipped_pixel() {
        let mut camera = Camera::orbit(0.6, 0.2, 3.0, [0.1, 0.2, -0.1], 22.0).unwrap();
        camera.intrinsics[0][2] = 0.47;
        camera.intrinsics[0][1] = 0.01;
        let label = camera.to_label();
        let mirrored = Camera::from_label(&mirror_camera(&label)).unwrap();
        let (w, h) = (200, 200);
        for p in [[0.3f32, 0.5, 0.2], [-0.2, -0.7, 0.1], [0.0, 0.0, 0.0]] {
            let (u, v, z) = camera.project(p, w, h).unwrap();
            let (u2, v2, z2) = mirrored.project([-p[0], p[1], p[2]], w, h).unwrap();
            assert!((u2 - (w as f32 - u)).abs() < 1e-3, "{u} {u2}");
            assert!((v2 - v).abs() < 1e-3 && (z2 - z).abs() < 1e-5);
        }
        // Mirroring twice is the identity.
        let twice = mirror_camera(&mirror_camera(&label));
        assert!(twice.iter().zip(&label).all(|(a, b)| (a - b).abs() < 1e-6));
    }

    #[test]
    fn flip_image_reverses_rows() {
        let mut image = RgbImage::filled(3, 2, [0, 0, 0]);
        image.set_pixel(0, 1, [9, 8, 7]);
        let flipped = flip_image(&image);
        assert_eq!(flipped.pixel(2, 1), [9, 8, 7]);
        assert_eq!(flip_image(&flipped), image);
        assert_eq!(flip_gray(&[1, 2, 3, 4, 5, 6], 3), vec![3, 2, 1, 6, 5, 4]);
    }
}
