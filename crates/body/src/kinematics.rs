//! Forward kinematics and linear blend skinning on batched tensors.
//!
//! A joint's global transform is G_c = G_parent · [R_c | j_c − j_parent] with the root
//! G_0 = [R_0 | j_0]; the transform that carries the rest body to the posed one is
//! A_j = G_j · [I | −j_j]. Every joint's rest frame is aligned with the world, as SMPL's.

use tch::Tensor;

/// Homogeneous (…, 4, 4) matrices from rotations (…, 3, 3) and translations (…, 3).
pub fn homogeneous(rotation: &Tensor, translation: &Tensor) -> Tensor {
    let top = Tensor::cat(&[rotation.shallow_clone(), translation.unsqueeze(-1)], -1);
    let mut shape = top.size();
    let rows = shape.len() - 2;
    shape[rows] = 1;
    let bottom_row = Tensor::from_slice(&[0.0f64, 0.0, 0.0, 1.0])
        .to_kind(rotation.kind())
        .to_device(rotation.device())
        .expand(shape.as_slice(), false);
    Tensor::cat(&[top, bottom_row], -2)
}

/// Global joint transforms G (B, J, 4, 4) and rest-relative transforms A (B, J, 4, 4)
/// from per-joint rotations (B, J, 3, 3) and rest joint positions (B, J, 3).
pub fn forward_kinematics(
    rotations: &Tensor,
    rest_joints: &Tensor,
    parents: &[Option<usize>],
) -> (Tensor, Tensor) {
    let mut globals: Vec<Tensor> = Vec::with_capacity(parents.len());
    for (j, parent) in parents.iter().enumerate() {
        let joint = rest_joints.select(1, j as i64);
        let rotation = rotations.select(1, j as i64);
        let global = match parent {
            None => homogeneous(&rotation, &joint),
            Some(p) => {
                let offset = &joint - rest_joints.select(1, *p as i64);
                globals[*p].matmul(&homogeneous(&rotation, &offset))
            }
        };
        globals.push(global);
    }
    let global = Tensor::stack(&globals, 1);
    let rotation = global.narrow(-2, 0, 3).narrow(-1, 0, 3);
    let translation = global.narrow(-2, 0, 3).select(-1, 3);
    let moved_rest = rotation.matmul(&rest_joints.unsqueeze(-1)).squeeze_dim(-1);
    let relative = homogeneous(&rotation, &(translation - moved_rest));
    (global, relative)
}

/// Folds the body label's `scale * (x + transl)` into the per-joint transforms.
/// `scale` is (B, 1), `transl` (B, 3).
pub fn apply_scale_translation(transforms: &Tensor, scale: &Tensor, transl: &Tensor) -> Tensor {
    let s = scale.view([-1, 1, 1, 1]);
    let rotation = transforms.narrow(-2, 0, 3).narrow(-1, 0, 3) * &s;
    let translation =
        (transforms.narrow(-2, 0, 3).select(-1, 3) + transl.unsqueeze(1)) * s.squeeze_dim(-1);
    homogeneous(&rotation, &translation)
}

/// Blends per-joint transforms (B, J, 4, 4) with skinning weights, (V, J) shared by the
/// batch or (B, N, J) per point, into (B, N, 3, 4) affine maps.
pub fn blend_transforms(weights: &Tensor, transforms: &Tensor) -> Tensor {
    let size = transforms.size();
    let (batch, joints) = (size[0], size[1]);
    let flat = transforms.narrow(-2, 0, 3).reshape([batch, joints, 12]);
    let blended = if weights.dim() == 2 {
        weights.unsqueeze(0).matmul(&flat)
    } else {
        weights.matmul(&flat)
    };
    let n = blended.size()[1];
    blended.view([batch, n, 3, 4])
}

/// Applies (B, N, 3, 4) affine maps to (B, N, 3) points.
pub fn apply_affine(maps: &Tensor, points: &Tensor) -> Tensor {
    let rotation = maps.narrow(-1, 0, 3);
    let translation = maps.select(-1, 3);
    rotation.matmul(&points.unsqueeze(-1)).squeeze_dim(-1) + translation
}

/// Linear blend skinning: Σ_j w_j A_j x for (B, N, 3) points.
pub fn skin(points: &Tensor, weights: &Tensor, transforms: &Tensor) -> Tensor {
    apply_affine(&blend_transforms(weights, transforms), points)
}

/// The exact inverse of [`skin`] for each point: (Σ_j w_j A_j)^-1 x. Blending the
/// inverses instead (as the paper's formula reads literally) is only exact where one
/// joint has all the weight; the blended map's own inverse sends every skinned vertex
/// back to its rest position, with any weights.
pub fn inverse_skin(points: &Tensor, weights: &Tensor, transforms: &Tensor) -> Tensor {
    let maps = blend_transforms(weights, transforms);
    let rotation = maps.narrow(-1, 0, 3);
    let translation = maps.select(-1, 3);
    let centred = (points - translation).unsqueeze(-1);
    Tensor::linalg_solve(&rotation, &centred, true).squeeze_dim(-1)
}
