//! Bodies seen from a camera, as photo estimators give them, turned into the project's
//! labels and back.
//!
//! An estimator (SMPLify, PARE, ROMP, 4D-Humans, our own fit) places the body in the
//! camera's own frame (OpenCV axes: x right, y down, z forward): a camera-space point is
//! `scale · (R₀ (v − j₀) + j₀ + t)` for a rest-pose-relative LBS point `v`, with `R₀` the
//! root rotation, `j₀` the shaped rest pelvis and `t` the translation. The dataset label
//! wants a world with Y up and a camera somewhere in it. Any rigid world frame gives the
//! same pixels; the one chosen here is the body's own: root rotation zero, translation
//! zero, and the camera placed so that it sees the body exactly as the estimator did. So
//! the body stands upright at its rest position and the camera orbits it, as in the
//! synthetic data (`data/synth`), and the view yaw the loader rebalances is the camera's.
//!
//! With `R₀` and `t` moved into the camera, world-to-camera is
//! `x_cam = R₀ x_world + scale · (j₀ + t − R₀ j₀)` (the body's world points are
//! `scale · v` there), which keeps every posed point's camera coordinates, and so every
//! pixel, unchanged.

use crate::data::labels::Label;
use anyhow::{ensure, Result};
use avatargen_body::rotation::{axis_angle_to_matrix_f64, matrix_to_axis_angle_f64};
use avatargen_body::{BodyModel, BodyPose};
use avatargen_geometry::camera::Camera;

/// j₀: the shaped rest pelvis of `model` for `betas`.
pub fn rest_pelvis(model: &BodyModel, betas: &[f32]) -> [f64; 3] {
    let betas = tch::Tensor::from_slice(betas)
        .view([1, -1])
        .to_kind(model.kind())
        .to_device(model.device());
    let shaped = model.shaped_vertices(&betas);
    let joints = model
        .rest_joints(&betas, &shaped)
        .to_kind(tch::Kind::Double);
    let p: Vec<f64> = Vec::try_from(joints.select(1, 0).flatten(0, -1)).expect("3 floats");
    [p[0], p[1], p[2]]
}

/// A pinhole camera's intrinsics in pixels, for an image of `width` × `height`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PixelCamera {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub width: usize,
    pub height: usize,
}

impl PixelCamera {
    /// The camera of a `width` × `height` photo that a regressor saw padded to a centred
    /// square of side P = max(W, H) (the image at ((P − W) div 2, (P − H) div 2)) and
    /// resized to `input` pixels, with focal length `focal` in those pixels: ROMP's and
    /// PHALP's convention.
    pub fn of_padded_square(focal: f64, input: f64, width: usize, height: usize) -> Self {
        let side = width.max(height);
        let left = ((side - width) / 2) as f64;
        let top = ((side - height) / 2) as f64;
        let p = side as f64;
        let f = focal * p / input;
        PixelCamera {
            fx: f,
            fy: f,
            cx: p / 2.0 - left,
            cy: p / 2.0 - top,
            width,
            height,
        }
    }

    /// Pixel position of a camera-space point (pixel i spans [i, i + 1)).
    pub fn project(&self, p: [f64; 3]) -> [f64; 2] {
        [
            self.fx * p[0] / p[2] + self.cx,
            self.fy * p[1] / p[2] + self.cy,
        ]
    }

    /// The same camera after cropping the box with top-left corner `(x0, y0)` and side
    /// lengths `crop_w` × `crop_h` out of the image and resizing it to `out_w` × `out_h`:
    /// every point projects to `(p − corner) · out / crop`.
    pub fn cropped(
        &self,
        x0: f64,
        y0: f64,
        crop_w: f64,
        crop_h: f64,
        out_w: usize,
        out_h: usize,
    ) -> PixelCamera {
        let sx = out_w as f64 / crop_w;
        let sy = out_h as f64 / crop_h;
        PixelCamera {
            fx: self.fx * sx,
            fy: self.fy * sy,
            cx: (self.cx - x0) * sx,
            cy: (self.cy - y0) * sy,
            width: out_w,
            height: out_h,
        }
    }
}

/// A body in a camera's frame and that camera (see the module documentation).
#[derive(Debug, Clone, PartialEq)]
pub struct CameraSpaceBody {
    /// Root rotation, axis-angle, body to camera frame.
    pub global_orient: [f64; 3],
    /// 23 joints × axis-angle, SMPL order, as in [`BodyPose::body_pose`].
    pub body_pose: Vec<f32>,
    pub betas: Vec<f32>,
    /// Translation in camera coordinates, in the LBS convention above.
    pub transl: [f64; 3],
    pub scale: f64,
    pub camera: PixelCamera,
}

impl CameraSpaceBody {
    /// The body as a pose record in the camera's frame (its root rotation and translation
    /// camera-relative): posing it gives camera-space vertices and joints.
    pub fn pose(&self) -> BodyPose {
        BodyPose {
            scale: self.scale as f32,
            transl: self.transl.map(|v| v as f32),
            global_orient: self.global_orient.map(|v| v as f32),
            body_pose: self.body_pose.clone(),
            betas: self.betas.clone(),
        }
    }
}

/// The dataset label that renders `body` exactly as its camera sees it; `rest_pelvis` is
/// j₀, the shaped rest pelvis of the body model the label is for (it depends on the betas).
pub fn label_from_camera_space(body: &CameraSpaceBody, rest_pelvis: [f64; 3]) -> Result<Label> {
    let c = &body.camera;
    ensure!(
        c.width > 0 && c.height > 0,
        "camera image size is {}x{}",
        c.width,
        c.height
    );
    ensure!(
        body.scale > 0.0 && body.scale.is_finite(),
        "body scale {} is not positive",
        body.scale
    );
    let r = axis_angle_to_matrix_f64(body.global_orient);
    let j = rest_pelvis;
    // World-to-camera translation s (j₀ + t − R₀ j₀).
    let mut t_wc = [0.0f64; 3];
    for (i, t) in t_wc.iter_mut().enumerate() {
        let rj: f64 = (0..3).map(|k| r[i][k] * j[k]).sum();
        *t = body.scale * (j[i] + body.transl[i] - rj);
    }
    // Camera-to-world is the inverse: rotation Rᵀ, position −Rᵀ t.
    let mut cam_to_world = [[0.0f32; 4]; 4];
    for i in 0..3 {
        for k in 0..3 {
            cam_to_world[i][k] = r[k][i] as f32;
        }
        cam_to_world[i][3] = -(0..3).map(|k| r[k][i] * t_wc[k]).sum::<f64>() as f32;
    }
    cam_to_world[3][3] = 1.0;
    let (w, h) = (c.width as f64, c.height as f64);
    let camera = Camera {
        cam_to_world,
        intrinsics: [
            [(c.fx / w) as f32, 0.0, (c.cx / w) as f32],
            [0.0, (c.fy / h) as f32, (c.cy / h) as f32],
            [0.0, 0.0, 1.0],
        ],
    };
    camera.validate()?;
    let pose = BodyPose {
        scale: body.scale as f32,
        transl: [0.0; 3],
        global_orient: [0.0; 3],
        body_pose: body.body_pose.clone(),
        betas: body.betas.clone(),
    };
    Ok(Label::new(&camera, pose))
}

/// The camera-space body of any label (the inverse of [`label_from_camera_space`] up to
/// the choice of world frame), for an image of `width` × `height`.
pub fn camera_space_from_label(
    label: &Label,
    rest_pelvis: [f64; 3],
    width: usize,
    height: usize,
) -> CameraSpaceBody {
    let camera = label.camera();
    let m = camera.cam_to_world;
    // World-to-camera: rotation Rc = (c2w's rotation)ᵀ, translation −Rc · position.
    let mut rc = [[0.0f64; 3]; 3];
    for (i, row) in rc.iter_mut().enumerate() {
        for (k, v) in row.iter_mut().enumerate() {
            *v = m[k][i] as f64;
        }
    }
    let position = [m[0][3] as f64, m[1][3] as f64, m[2][3] as f64];
    let tc: Vec<f64> = (0..3)
        .map(|i| -(0..3).map(|k| rc[i][k] * position[k]).sum::<f64>())
        .collect();
    let b = &label.body;
    let s = b.scale as f64;
    let rw = axis_angle_to_matrix_f64(b.global_orient.map(|v| v as f64));
    let mut r0 = [[0.0f64; 3]; 3];
    for (i, row) in r0.iter_mut().enumerate() {
        for (k, v) in row.iter_mut().enumerate() {
            *v = (0..3).map(|l| rc[i][l] * rw[l][k]).sum();
        }
    }
    // x_cam = s (Rc Rw)(v − j₀) + s Rc (j₀ + t_w) + tc, so t = Rc (j₀ + t_w) + tc / s − j₀.
    let mut transl = [0.0f64; 3];
    for (i, t) in transl.iter_mut().enumerate() {
        let moved: f64 = (0..3)
            .map(|k| rc[i][k] * (rest_pelvis[k] + b.transl[k] as f64))
            .sum();
        *t = moved + tc[i] / s - rest_pelvis[i];
    }
    let px = camera.pixel_intrinsics(width, height);
    CameraSpaceBody {
        global_orient: matrix_to_axis_angle_f64(r0),
        body_pose: b.body_pose.clone(),
        betas: b.betas.clone(),
        transl,
        scale: s,
        camera: PixelCamera {
            fx: px.fx,
            fy: px.fy,
            cx: px.cx,
            cy: px.cy,
            width,
            height,
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn world_to_pixel(label: &Label, p: [f64; 3], w: usize, h: usize) -> [f64; 2] {
        let camera = label.camera();
        let c = camera.world_to_camera_f64([p[0] as f32, p[1] as f32, p[2] as f32]);
        let k = camera.pixel_intrinsics(w, h);
        [k.fx * c[0] / c[2] + k.cx, k.fy * c[1] / c[2] + k.cy]
    }

    /// The root's rigid motion of a label applied to a rest-relative point.
    fn posed(label: &Label, v: [f64; 3], pelvis: [f64; 3]) -> [f64; 3] {
        let b = &label.body;
        let r = axis_angle_to_matrix_f64(b.global_orient.map(|x| x as f64));
        let d = [v[0] - pelvis[0], v[1] - pelvis[1], v[2] - pelvis[2]];
        std::array::from_fn(|i| {
            let rd: f64 = (0..3).map(|k| r[i][k] * d[k]).sum();
            b.scale as f64 * (rd + pelvis[i] + b.transl[i] as f64)
        })
    }

    #[test]
    fn moving_the_root_into_the_camera_keeps_every_pixel() {
        let pelvis = [0.01, -0.23, 0.02];
        let camera = Camera::orbit(0.7, 0.15, 3.2, [0.1, -0.2, 0.05], 18.0).unwrap();
        let body = BodyPose {
            scale: 1.1,
            transl: [0.2, -0.1, 0.3],
            global_orient: [0.3, -1.2, 0.2],
            ..BodyPose::default()
        };
        let original = Label::new(&camera, body);
        let (w, h) = (320, 480);
        let space = camera_space_from_label(&original, pelvis, w, h);
        let label = label_from_camera_space(&space, pelvis).unwrap();
        assert_eq!(label.body.global_orient, [0.0; 3]);
        assert_eq!(label.body.transl, [0.0; 3]);
        for v in [
            [0.0, 0.0, 0.0],
            [0.3, 0.8, -0.1],
            [-0.2, -0.9, 0.15],
            pelvis,
        ] {
            let before = world_to_pixel(&original, posed(&original, v, pelvis), w, h);
            let after = world_to_pixel(&label, posed(&label, v, pelvis), w, h);
            // The camera-space form projects there too.
            let p = posed(&original, v, pelvis);
            let c = original
                .camera()
                .world_to_camera_f64([p[0] as f32, p[1] as f32, p[2] as f32]);
            let direct = space.camera.project(c);
            for i in 0..2 {
                assert!((before[i] - after[i]).abs() < 2e-3, "{before:?} {after:?}");
                assert!(
                    (before[i] - direct[i]).abs() < 2e-3,
                    "{before:?} {direct:?}"
                );
            }
        }
    }

    #[test]
    fn a_crop_moves_projections_exactly_as_its_intrinsics_say() {
        let camera = PixelCamera {
            fx: 900.0,
            fy: 910.0,
            cx: 300.0,
            cy: 420.0,
            width: 640,
            height: 800,
        };
        let (x0, y0, side) = (112.5, 80.25, 410.0);
        let cropped = camera.cropped(x0, y0, side, side, 256, 256);
        for p in [[0.1, 0.2, 3.0], [-0.4, 0.9, 2.5], [0.0, 0.0, 4.0]] {
            let a = camera.project(p);
            let b = cropped.project(p);
            assert!((b[0] - (a[0] - x0) * 256.0 / side).abs() < 1e-9);
            assert!((b[1] - (a[1] - y0) * 256.0 / side).abs() < 1e-9);
        }
    }
}
