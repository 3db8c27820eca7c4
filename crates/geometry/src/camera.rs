//! Pinhole cameras in the project's label convention (EG3D's `dataset.json`).
//!
//! # Conventions (every module relies on these)
//!
//! - **Label**: 25 floats: the 4x4 cam-to-world matrix, row-major (16), then the 3x3
//!   intrinsics normalised by the image size, row-major (9):
//!   `fx/W, skew/W, cx/W, 0, fy/H, cy/H, 0, 0, 1`.
//! - **Camera axes** (OpenCV): x right, y down, z forward. The cam-to-world matrix maps a
//!   camera-space point `p_c` to world space as `R p_c + t` (rotation = upper-left 3x3,
//!   translation = last column = camera centre in world space).
//! - **World**: metres, right-handed, Y up; the body faces +Z, so a camera on +Z looking
//!   at the origin sees the body's front.
//! - **Pixels**: pixel `(i, j)` (column `i`, row `j`, row 0 at the top) covers
//!   `[i, i + 1) x [j, j + 1)` in pixel coordinates; its centre is `(i + 0.5, j + 0.5)`.
//!   Normalised intrinsics map to pixels as `fx_px = fx * W`, `cx_px = cx * W`,
//!   `fy_px = fy * H`, `cy_px = cy * H`, so `cx = cy = 0.5` puts the principal point at
//!   the image centre (the corner shared by the four middle pixels of an even image).
//! - **Depth** means camera-space z in metres (distance along the optical axis), never
//!   the length of the ray.

use crate::error::GeometryError;
use crate::vec3::{self, Vec3};

/// Number of floats in a camera label.
pub const LABEL_LEN: usize = 25;

/// Tolerance on orthonormality and the determinant of the rotation, and on the fixed
/// entries of the matrices, when reading a label. Labels are stored as f32 after a few
/// matrix products, so exact equality would reject valid files.
pub const LABEL_TOLERANCE: f32 = 1e-4;

/// A pinhole camera: cam-to-world pose and normalised intrinsics.
///
/// Invariant (checked by [`Camera::from_label`] and kept by the constructors): the
/// rotation is orthonormal with determinant +1, the last row of `cam_to_world` is
/// `0 0 0 1`, the focal lengths are positive, the intrinsics' lower rows are
/// `0 fy cy` and `0 0 1`, and every entry is finite.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    /// Row-major cam-to-world matrix: `cam_to_world[row][column]`.
    pub cam_to_world: [[f32; 4]; 4],
    /// Row-major intrinsics normalised by the image size.
    pub intrinsics: [[f32; 3]; 3],
}

/// The intrinsics of a camera in pixel units for one image size.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PixelIntrinsics {
    pub fx: f64,
    pub fy: f64,
    pub skew: f64,
    pub cx: f64,
    pub cy: f64,
}

impl PixelIntrinsics {
    /// Pixel coordinates of a camera-space point in front of the camera (`z > 0`).
    #[inline]
    pub fn project(&self, p: [f64; 3]) -> (f64, f64) {
        let x = p[0] / p[2];
        let y = p[1] / p[2];
        (self.fx * x + self.skew * y + self.cx, self.fy * y + self.cy)
    }

    /// Camera-space direction (z = 1) through pixel coordinates `(x, y)`.
    #[inline]
    pub fn unproject(&self, x: f64, y: f64) -> [f64; 3] {
        let yc = (y - self.cy) / self.fy;
        let xc = (x - self.cx - self.skew * yc) / self.fx;
        [xc, yc, 1.0]
    }
}

impl Camera {
    /// Reads a 25-float label, checking the invariant; the error names the offending part.
    pub fn from_label(label: &[f32]) -> Result<Self, GeometryError> {
        if label.len() != LABEL_LEN {
            return Err(invalid(format!(
                "has {} floats, expected {LABEL_LEN} (16 cam-to-world + 9 intrinsics)",
                label.len()
            )));
        }
        if let Some(index) = label.iter().position(|v| !v.is_finite()) {
            return Err(invalid(format!(
                "entry {index} is not finite ({})",
                label[index]
            )));
        }
        let mut cam_to_world = [[0.0f32; 4]; 4];
        for (row, values) in cam_to_world.iter_mut().enumerate() {
            values.copy_from_slice(&label[row * 4..row * 4 + 4]);
        }
        let mut intrinsics = [[0.0f32; 3]; 3];
        for (row, values) in intrinsics.iter_mut().enumerate() {
            values.copy_from_slice(&label[16 + row * 3..16 + row * 3 + 3]);
        }
        let camera = Camera {
            cam_to_world,
            intrinsics,
        };
        camera.validate()?;
        Ok(camera)
    }

    /// The 25-float label (see the module documentation for the layout).
    pub fn to_label(&self) -> [f32; LABEL_LEN] {
        let mut label = [0.0f32; LABEL_LEN];
        for row in 0..4 {
            label[row * 4..row * 4 + 4].copy_from_slice(&self.cam_to_world[row]);
        }
        for row in 0..3 {
            label[16 + row * 3..16 + row * 3 + 3].copy_from_slice(&self.intrinsics[row]);
        }
        label
    }

    /// Checks the type's invariant.
    pub fn validate(&self) -> Result<(), GeometryError> {
        let finite = self.cam_to_world.iter().flatten().all(|v| v.is_finite())
            && self.intrinsics.iter().flatten().all(|v| v.is_finite());
        if !finite {
            return Err(invalid("has a non-finite entry".to_string()));
        }
        let last_row = self.cam_to_world[3];
        if !close_to(&last_row, &[0.0, 0.0, 0.0, 1.0]) {
            return Err(invalid(format!(
                "cam-to-world last row is {last_row:?}, expected [0, 0, 0, 1]"
            )));
        }
        let r = self.rotation();
        for a in 0..3 {
            for b in 0..3 {
                // Columns of R are the camera axes in world space: orthonormal.
                let d: f32 = (0..3).map(|k| r[k][a] * r[k][b]).sum();
                let expected = if a == b { 1.0 } else { 0.0 };
                if (d - expected).abs() > LABEL_TOLERANCE {
                    return Err(invalid(format!(
                        "cam-to-world rotation is not orthonormal (columns {a}.{b} = {d})"
                    )));
                }
            }
        }
        let det = determinant(&r);
        if (det - 1.0).abs() > LABEL_TOLERANCE {
            return Err(invalid(format!(
                "cam-to-world rotation has determinant {det}, expected +1 (a reflection or a scale)"
            )));
        }
        let k = self.intrinsics;
        if k[0][0] <= 0.0 || k[1][1] <= 0.0 {
            return Err(invalid(format!(
                "focal lengths must be positive (fx/W = {}, fy/H = {})",
                k[0][0], k[1][1]
            )));
        }
        if k[1][0].abs() > LABEL_TOLERANCE || !close_to(&k[2], &[0.0, 0.0, 1.0]) {
            return Err(invalid(format!(
                "intrinsics must have rows [fx, skew, cx], [0, fy, cy], [0, 0, 1]; got {k:?}"
            )));
        }
        Ok(())
    }

    /// A camera at `eye` looking at `target`, with `up` (world space) pointing up in the
    /// image, vertical field of view `fov_y_degrees` and the principal point at the image
    /// centre. The normalised focal length is the same on both axes (as in EG3D labels),
    /// which gives square pixels on square images; for other aspect ratios use
    /// [`Camera::with_square_pixels`].
    pub fn look_at(
        eye: Vec3,
        target: Vec3,
        up: Vec3,
        fov_y_degrees: f32,
    ) -> Result<Self, GeometryError> {
        if !(eye.iter().chain(&target).chain(&up).all(|v| v.is_finite())) {
            return Err(invalid("look_at: eye, target and up must be finite".into()));
        }
        if !(fov_y_degrees > 0.0 && fov_y_degrees < 180.0) {
            return Err(invalid(format!(
                "look_at: field of view {fov_y_degrees} degrees is not in (0, 180)"
            )));
        }
        let forward = vec3::sub(target, eye);
        if vec3::norm(forward) == 0.0 {
            return Err(invalid("look_at: eye and target coincide".into()));
        }
        let z = vec3::normalize(forward);
        // x right = forward x up; y down = z x x completes a right-handed frame.
        let x_raw = vec3::cross(z, up);
        if vec3::norm(x_raw) <= 1e-6 * vec3::norm(up) || vec3::norm(up) == 0.0 {
            return Err(invalid(
                "look_at: up is zero or parallel to the viewing direction".into(),
            ));
        }
        let x = vec3::normalize(x_raw);
        let y = vec3::cross(z, x);
        let focal = 0.5 / (0.5 * fov_y_degrees.to_radians()).tan();
        Ok(Camera {
            cam_to_world: [
                [x[0], y[0], z[0], eye[0]],
                [x[1], y[1], z[1], eye[1]],
                [x[2], y[2], z[2], eye[2]],
                [0.0, 0.0, 0.0, 1.0],
            ],
            intrinsics: [[focal, 0.0, 0.5], [0.0, focal, 0.5], [0.0, 0.0, 1.0]],
        })
    }

    /// A turntable camera looking at `target` from distance `radius`, world Y up.
    ///
    /// `yaw_radians` turns about +Y: 0 puts the camera on the +Z side of the target (the
    /// body's front), +pi/2 on the +X side. `pitch_radians` is the elevation above the
    /// target's horizontal plane (positive looks down on it); it must stay inside
    /// (-pi/2, pi/2) so that "up" stays defined.
    pub fn orbit(
        yaw_radians: f32,
        pitch_radians: f32,
        radius: f32,
        target: Vec3,
        fov_y_degrees: f32,
    ) -> Result<Self, GeometryError> {
        if !(radius > 0.0 && radius.is_finite()) {
            return Err(invalid(format!("orbit: radius {radius} must be positive")));
        }
        // Written so that NaN fails too.
        let pitch_ok = pitch_radians.abs() < std::f32::consts::FRAC_PI_2;
        if !pitch_ok || !yaw_radians.is_finite() {
            return Err(invalid(format!(
                "orbit: pitch {pitch_radians} must be inside (-pi/2, pi/2) and yaw {yaw_radians} finite"
            )));
        }
        let (sy, cy) = yaw_radians.sin_cos();
        let (sp, cp) = pitch_radians.sin_cos();
        let offset = [radius * cp * sy, radius * sp, radius * cp * cy];
        Camera::look_at(
            vec3::add(target, offset),
            target,
            [0.0, 1.0, 0.0],
            fov_y_degrees,
        )
    }

    /// The same camera with the horizontal normalised focal length set so that pixels are
    /// square on a `width` x `height` image (`fx * W = fy * H`).
    pub fn with_square_pixels(mut self, width: usize, height: usize) -> Self {
        self.intrinsics[0][0] = self.intrinsics[1][1] * height as f32 / width as f32;
        self
    }

    /// The rotation part (columns = camera x, y, z axes in world space).
    pub fn rotation(&self) -> [[f32; 3]; 3] {
        let m = self.cam_to_world;
        [
            [m[0][0], m[0][1], m[0][2]],
            [m[1][0], m[1][1], m[1][2]],
            [m[2][0], m[2][1], m[2][2]],
        ]
    }

    /// Camera centre in world space.
    pub fn position(&self) -> Vec3 {
        let m = self.cam_to_world;
        [m[0][3], m[1][3], m[2][3]]
    }

    /// Viewing direction (camera +z) in world space.
    pub fn forward(&self) -> Vec3 {
        let m = self.cam_to_world;
        [m[0][2], m[1][2], m[2][2]]
    }

    /// Intrinsics in pixels for a `width` x `height` image.
    pub fn pixel_intrinsics(&self, width: usize, height: usize) -> PixelIntrinsics {
        let (w, h) = (width as f64, height as f64);
        let k = self.intrinsics;
        PixelIntrinsics {
            fx: k[0][0] as f64 * w,
            skew: k[0][1] as f64 * w,
            cx: k[0][2] as f64 * w,
            fy: k[1][1] as f64 * h,
            cy: k[1][2] as f64 * h,
        }
    }

    /// World point to camera space (`R^T (p - t)`), in f64 for the rasteriser.
    pub fn world_to_camera_f64(&self, point: Vec3) -> [f64; 3] {
        let m = self.cam_to_world;
        let d = [
            point[0] as f64 - m[0][3] as f64,
            point[1] as f64 - m[1][3] as f64,
            point[2] as f64 - m[2][3] as f64,
        ];
        let mut out = [0.0f64; 3];
        for (axis, value) in out.iter_mut().enumerate() {
            *value = (0..3).map(|row| m[row][axis] as f64 * d[row]).sum();
        }
        out
    }

    /// World point to camera space.
    pub fn world_to_camera(&self, point: Vec3) -> Vec3 {
        self.world_to_camera_f64(point).map(|v| v as f32)
    }

    /// Camera-space point to world space.
    pub fn camera_to_world(&self, point: Vec3) -> Vec3 {
        let m = self.cam_to_world;
        let mut out = [0.0f32; 3];
        for (row, value) in out.iter_mut().enumerate() {
            *value = m[row][0] * point[0] + m[row][1] * point[1] + m[row][2] * point[2] + m[row][3];
        }
        out
    }

    /// Pixel coordinates `(x_px, y_px)` and depth (camera z) of a world point on a
    /// `width` x `height` image, or `None` when the point is not in front of the camera
    /// (`z <= 0`). Points outside the image are still projected; check the bounds
    /// `0 <= x < W`, `0 <= y < H` if needed.
    pub fn project(&self, point: Vec3, width: usize, height: usize) -> Option<(f32, f32, f32)> {
        let p = self.world_to_camera_f64(point);
        // NaN depth (from a NaN point) is not in front either.
        let in_front = p[2] > 0.0;
        if !in_front {
            return None;
        }
        let (x, y) = self.pixel_intrinsics(width, height).project(p);
        Some((x as f32, y as f32, p[2] as f32))
    }

    /// World-space ray through pixel coordinates `(x_px, y_px)` (the centre of pixel
    /// `(i, j)` is `(i + 0.5, j + 0.5)`): origin at the camera centre, unit direction.
    /// A point at distance `s` along the ray has depth `s * dot(direction, forward())`.
    pub fn ray(&self, x_px: f32, y_px: f32, width: usize, height: usize) -> (Vec3, Vec3) {
        let c = self
            .pixel_intrinsics(width, height)
            .unproject(x_px as f64, y_px as f64);
        let r = self.rotation();
        let mut d = [0.0f64; 3];
        for (row, value) in d.iter_mut().enumerate() {
            *value = (0..3).map(|k| r[row][k] as f64 * c[k]).sum();
        }
        let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        let direction = [(d[0] / n) as f32, (d[1] / n) as f32, (d[2] / n) as f32];
        (self.position(), direction)
    }
}

fn invalid(message: String) -> GeometryError {
    GeometryError::Invalid(format!("camera label {message}"))
}

fn close_to(values: &[f32], expected: &[f32]) -> bool {
    values
        .iter()
        .zip(expected)
        .all(|(v, e)| (v - e).abs() <= LABEL_TOLERANCE)
}

fn determinant(m: &[[f32; 3]; 3]) -> f32 {
    m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
        - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn front_camera_axes_follow_opencv() {
        let camera = Camera::look_at([0.0, 0.0, 3.0], [0.0; 3], [0.0, 1.0, 0.0], 30.0).unwrap();
        let r = camera.rotation();
        // x right = +X, y down = -Y, z forward = -Z for a camera on +Z.
        assert_eq!([r[0][0], r[1][0], r[2][0]], [1.0, 0.0, 0.0]);
        assert_eq!([r[0][1], r[1][1], r[2][1]], [0.0, -1.0, 0.0]);
        assert_eq!([r[0][2], r[1][2], r[2][2]], [0.0, 0.0, -1.0]);
        // A point above the target appears in the upper half of the image.
        let (x, y, z) = camera.project([0.0, 0.5, 0.0], 64, 64).unwrap();
        assert!((x - 32.0).abs() < 1e-4 && y < 32.0 && (z - 3.0).abs() < 1e-6);
        // A point on +X appears on the right.
        let (x, _, _) = camera.project([0.5, 0.0, 0.0], 64, 64).unwrap();
        assert!(x > 32.0);
        assert!(camera.project([0.0, 0.0, 4.0], 64, 64).is_none());
    }

    #[test]
    fn orbit_yaw_zero_is_the_front() {
        let camera = Camera::orbit(0.0, 0.0, 2.0, [0.0, 1.0, 0.0], 20.0).unwrap();
        let p = camera.position();
        assert!((p[0]).abs() < 1e-6 && (p[1] - 1.0).abs() < 1e-6 && (p[2] - 2.0).abs() < 1e-6);
        let side = Camera::orbit(std::f32::consts::FRAC_PI_2, 0.0, 2.0, [0.0; 3], 20.0).unwrap();
        assert!((side.position()[0] - 2.0).abs() < 1e-5);
        assert!(Camera::orbit(0.0, 1.6, 2.0, [0.0; 3], 20.0).is_err());
    }
}
