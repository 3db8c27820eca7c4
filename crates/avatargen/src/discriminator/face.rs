//! AvatarGen's face discriminator input: a square crop around the head joint, 80 px of
//! a 512 px image, resized to the face discriminator's resolution.

use crate::stylegan::upfirdn::resize_bilinear_aa;
use avatargen_body::skeleton::HEAD;
use avatargen_body::{BodyModel, BodyParams};
use tch::{Kind, Tensor};

/// Head crop side in the paper: 80 px out of a 512 px image.
pub const FACE_CROP_OF_512: f64 = 80.0;

/// Head crop side in pixels for an image of `image_resolution`: 80/512 of it.
pub fn face_crop_size(image_resolution: i64) -> i64 {
    (image_resolution as f64 * FACE_CROP_OF_512 / 512.0)
        .round()
        .max(1.0) as i64
}

/// Resolution the face discriminator runs at: the power of two nearest (in log scale)
/// to the crop size, at least 16 so it keeps two blocks: 512 -> 80 px -> 64,
/// 256 -> 40 -> 32, 128 -> 20 -> 16, 64 -> 10 -> 16.
pub fn face_resolution(image_resolution: i64) -> i64 {
    let crop = face_crop_size(image_resolution) as f64;
    let p = crop.log2().round() as u32;
    (1i64 << p).max(16)
}

/// Square crops of side `crop` px centred on `centers` (B, 2) = (x, y) in pixel units
/// (pixel i spans [i, i+1)), resized to `out` x `out`. Bilinear and differentiable in
/// the images; outside the image reads zero. The crop is sampled at its own size and
/// then resized with antialiasing, so shrinking 80 -> 64 does not alias.
pub fn crop_resize(images: &Tensor, centers: &Tensor, crop: i64, out: i64) -> Tensor {
    let (b, c, h, w) = images.size4().expect("crop_resize: images must be NCHW");
    assert_eq!(
        centers.size(),
        [b, 2],
        "crop_resize: centers must be (B, 2)"
    );
    let dev = images.device();
    let centers = centers.to_kind(Kind::Float).to_device(dev);
    // align_corners = false: normalised -1..1 spans the pixel edges.
    let tx = &centers.select(1, 0) * (2.0 / w as f64) - 1.0;
    let ty = &centers.select(1, 1) * (2.0 / h as f64) - 1.0;
    let sx = Tensor::full([b], crop as f64 / w as f64, (Kind::Float, dev));
    let sy = Tensor::full([b], crop as f64 / h as f64, (Kind::Float, dev));
    let zero = Tensor::zeros([b], (Kind::Float, dev));
    let theta = Tensor::stack(&[&sx, &zero, &tx, &zero, &sy, &ty], 1).reshape([b, 2, 3]);
    let grid = Tensor::affine_grid_generator(&theta, [b, c, crop, crop], false);
    // Modes: bilinear (0), zeros padding (0).
    let crops = images.to_kind(Kind::Float).grid_sampler(&grid, 0, 0, false);
    resize_bilinear_aa(&crops, out)
}

/// Pixel coordinates (B, 2) of world points (B, 3) seen by cameras (B, 25) in images of
/// `resolution` (the camera label of `docs/architecture.md`).
pub fn project(cameras: &Tensor, points: &Tensor, resolution: i64) -> Tensor {
    let b = cameras.size()[0];
    let cam_to_world = cameras.narrow(1, 0, 16).view([b, 4, 4]);
    let k = cameras.narrow(1, 16, 9).view([b, 3, 3]);
    let rotation = cam_to_world.narrow(1, 0, 3).narrow(2, 0, 3);
    let origin = cam_to_world.narrow(1, 0, 3).select(2, 3);
    let local = rotation
        .transpose(1, 2)
        .matmul(&(points - origin).unsqueeze(-1));
    let projected = k.matmul(&local).squeeze_dim(-1);
    let z = projected.select(1, 2).clamp_min(1e-6).unsqueeze(1);
    projected.narrow(1, 0, 2) / z * resolution as f64
}

/// The head joint (B, 3) of each of (B, 86) body vectors, in world space: the centre of
/// the face crop, once [`project`]ed by a camera.
pub fn head_joints(model: &BodyModel, bodies: &Tensor) -> Tensor {
    let params = BodyParams::from_vectors(&bodies.to_kind(Kind::Float));
    tch::no_grad(|| model.forward(&params).joints.select(1, HEAD as i64))
}
