//! Camera rays on tensors, in the camera convention of `docs/architecture.md`
//! (cam-to-world with OpenCV axes, intrinsics normalised by image size, pixel (i, j)
//! centred at (i + ½, j + ½)), the same as `avatargen_geometry::camera::Camera::ray`.

use tch::{Kind, Tensor};

/// Rays of an r x r image for each of (B, 25) camera labels: origins (B, r², 3), unit
/// directions (B, r², 3) and each direction's camera-space z (B, r²), which turns a
/// distance along the ray into depth. Pixels in row-major order.
pub fn camera_rays(cameras: &Tensor, resolution: i64) -> (Tensor, Tensor, Tensor) {
    let batch = cameras.size()[0];
    let options = (Kind::Float, cameras.device());
    let cameras = cameras.to_kind(Kind::Float);
    let cam_to_world = cameras.narrow(1, 0, 16).view([batch, 4, 4]);
    let intrinsics = cameras.narrow(1, 16, 9).view([batch, 3, 3]);
    let centres = (Tensor::arange(resolution, options) + 0.5) / resolution as f64;
    let v = centres
        .view([resolution, 1])
        .expand([resolution, resolution], false);
    let u = centres
        .view([1, resolution])
        .expand([resolution, resolution], false);
    let (u, v) = (u.reshape([1, -1]), v.reshape([1, -1]));
    let fx = intrinsics.select(1, 0).select(1, 0).unsqueeze(1);
    let skew = intrinsics.select(1, 0).select(1, 1).unsqueeze(1);
    let cx = intrinsics.select(1, 0).select(1, 2).unsqueeze(1);
    let fy = intrinsics.select(1, 1).select(1, 1).unsqueeze(1);
    let cy = intrinsics.select(1, 1).select(1, 2).unsqueeze(1);
    let y_cam = (&v - &cy) / &fy;
    let x_cam = (&u - &cx - &skew * &y_cam) / &fx;
    let z_cam = x_cam.ones_like();
    let dirs_cam = Tensor::stack(&[x_cam, y_cam, z_cam], -1);
    let norm = dirs_cam
        .square()
        .sum_dim_intlist(-1, true, Kind::Float)
        .sqrt();
    let dirs_cam = &dirs_cam / &norm;
    let depth_per_distance = dirs_cam.select(-1, 2);
    let rotation = cam_to_world.narrow(1, 0, 3).narrow(2, 0, 3);
    let dirs = dirs_cam.matmul(&rotation.transpose(1, 2));
    let origins = cam_to_world
        .narrow(1, 0, 3)
        .select(2, 3)
        .unsqueeze(1)
        .expand([batch, resolution * resolution, 3], false);
    (origins, dirs, depth_per_distance)
}

/// Where rays (N, 3) enter and leave the box [lo, hi] (slab method): (near, far, hit),
/// near ≥ 0; rays that miss get near = far = 0 and hit = false.
pub fn ray_box(
    origins: &Tensor,
    dirs: &Tensor,
    lo: &Tensor,
    hi: &Tensor,
) -> (Tensor, Tensor, Tensor) {
    // Directions with a zero component would divide by zero; nudge them (the ray is then
    // parallel to that slab to within 1e-9, which leaves the answer unchanged).
    let safe = dirs.abs().clamp_min(1e-9) * (dirs.sign() + dirs.eq(0.0).to_kind(dirs.kind()));
    let inverse = safe.reciprocal();
    let t0 = (lo - origins) * &inverse;
    let t1 = (hi - origins) * &inverse;
    let near = t0.minimum(&t1).amax(&[-1][..], false).clamp_min(0.0);
    let far = t0.maximum(&t1).amin(&[-1][..], false);
    let hit = far.gt_tensor(&near);
    let zero = near.zeros_like();
    (
        near.where_self(&hit, &zero),
        far.where_self(&hit, &zero),
        hit,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use avatargen_geometry::camera::Camera;

    #[test]
    fn rays_match_the_geometry_camera() {
        let camera = Camera::orbit(0.7, 0.2, 3.0, [0.1, -0.2, 0.0], 25.0).unwrap();
        let label = Tensor::from_slice(&camera.to_label()).view([1, 25]);
        let r = 8;
        let (o, d, z) = camera_rays(&label, r);
        for (i, j) in [(0usize, 0usize), (3, 5), (7, 7), (2, 6)] {
            let (origin, dir) = camera.ray(i as f32 + 0.5, j as f32 + 0.5, r as usize, r as usize);
            let p = (j * r as usize + i) as i64;
            for k in 0..3 {
                assert!((o.double_value(&[0, p, k as i64]) - origin[k] as f64).abs() < 1e-5);
                assert!((d.double_value(&[0, p, k as i64]) - dir[k] as f64).abs() < 1e-5);
            }
            // z is the camera-space depth of a unit step along the ray.
            let point = avatargen_geometry::vec3::add(origin, dir);
            let depth = camera.world_to_camera(point)[2];
            assert!((z.double_value(&[0, p]) - depth as f64).abs() < 1e-5);
        }
    }

    #[test]
    fn ray_box_hits_and_misses() {
        let o =
            Tensor::from_slice(&[0.0f32, 0.0, -5.0, 0.0, 3.0, -5.0, 0.0, 0.0, 0.0]).view([3, 3]);
        let d = Tensor::from_slice(&[0.0f32, 0.0, 1.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0]).view([3, 3]);
        let lo = Tensor::from_slice(&[-1.0f32, -1.0, -1.0]);
        let hi = Tensor::from_slice(&[1.0f32, 1.0, 1.0]);
        let (near, far, hit) = ray_box(&o, &d, &lo, &hi);
        assert_eq!(
            Vec::<bool>::try_from(&hit).unwrap(),
            vec![true, false, true]
        );
        assert!((near.double_value(&[0]) - 4.0).abs() < 1e-6);
        assert!((far.double_value(&[0]) - 6.0).abs() < 1e-6);
        // Starting inside: near clamps to 0.
        assert_eq!(near.double_value(&[2]), 0.0);
        assert!((far.double_value(&[2]) - 1.0).abs() < 1e-6);
    }
}
