//! Canonical space: the zero-shape body in the Da-pose, the inverse LBS that carries
//! observation-space points there, and the one fixed affine map into the tri-plane box.

use crate::body_model::{BodyModel, BodyOutput};
use crate::kinematics::{inverse_skin, skin};
use crate::pose::{BodyParams, BodyPose};
use crate::skeleton::{LEFT_HIP, RIGHT_HIP};
use crate::tensors::tensor_to_points;
use tch::Tensor;

/// Hip abduction of the Da-pose, 30 degrees.
pub const DA_POSE_HIP_ANGLE: f32 = std::f32::consts::FRAC_PI_6;

/// Margin of the tri-plane box around the canonical body, as a factor of its largest
/// half-extent: room for loose garments and hair beyond the body.
pub const CANONICAL_BOX_MARGIN: f32 = 1.15;

/// The Da-pose: each hip abducted 30 degrees (left about +Z, right about −Z, so both feet
/// move outward), everything else zero; scale 1, no translation.
pub fn da_pose() -> BodyPose {
    let mut pose = BodyPose::default();
    pose.set_joint(LEFT_HIP, [0.0, 0.0, DA_POSE_HIP_ANGLE]);
    pose.set_joint(RIGHT_HIP, [0.0, 0.0, -DA_POSE_HIP_ANGLE]);
    pose
}

/// The axis-aligned cube [-1, 1]^3 of the tri-plane, placed over the canonical body:
/// `box = (x − centre) / half_extent`. Uniform, so canonical shapes are not distorted.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CanonicalBox {
    pub centre: [f32; 3],
    pub half_extent: f32,
}

impl CanonicalBox {
    /// Centred on the canonical body's bounds, half-extent the largest half-side times
    /// [`CANONICAL_BOX_MARGIN`].
    pub fn around(points: &[[f32; 3]]) -> Self {
        let (lo, hi) = avatargen_geometry::vec3::bounds(points);
        let centre = [0, 1, 2].map(|k| 0.5 * (lo[k] + hi[k]));
        let half = (0..3).map(|k| 0.5 * (hi[k] - lo[k])).fold(0.0f32, f32::max);
        CanonicalBox {
            centre,
            half_extent: half * CANONICAL_BOX_MARGIN,
        }
    }

    /// Metres in canonical space → tri-plane coordinates, for (…, 3) tensors.
    pub fn to_box(&self, x: &Tensor) -> Tensor {
        let c = Tensor::from_slice(&self.centre)
            .to_kind(x.kind())
            .to_device(x.device());
        (x - c) / self.half_extent as f64
    }
}

/// The canonical body every identity shares: zero shape, Da-pose.
#[derive(Debug)]
pub struct CanonicalBody {
    /// Vertices (V, 3).
    pub vertices: Tensor,
    /// Joints (24, 3).
    pub joints: Tensor,
    /// Rest → canonical transforms of the zero-shape body, (1, 24, 4, 4).
    pub transforms: Tensor,
    /// The zero-shape rest body with the Da-pose's pose blend shapes, (V, 3).
    pub rest_vertices: Tensor,
    pub bounding_box: CanonicalBox,
}

impl CanonicalBody {
    pub fn new(model: &BodyModel) -> Self {
        let params = BodyParams::from_poses(
            &[da_pose()],
            model.num_betas(),
            model.device(),
            model.kind(),
        );
        let out = model.forward(&params);
        let vertices = out.vertices.squeeze_dim(0);
        let bounding_box = CanonicalBox::around(&tensor_to_points(&vertices));
        CanonicalBody {
            vertices,
            joints: out.joints.squeeze_dim(0),
            transforms: out.transforms,
            rest_vertices: out.rest_vertices.squeeze_dim(0),
            bounding_box,
        }
    }

    /// The same body in tensors of its own, for another thread ([`BodyModel::deep_copy`]).
    pub fn deep_copy(&self) -> Self {
        CanonicalBody {
            vertices: self.vertices.copy(),
            joints: self.joints.copy(),
            transforms: self.transforms.copy(),
            rest_vertices: self.rest_vertices.copy(),
            bounding_box: self.bounding_box,
        }
    }

    /// Per-vertex rest-space offsets from an observed body's rest shape (its shape and
    /// pose blend shapes) to the canonical rest shape, (B, V, 3): what inverse LBS must
    /// take away between un-posing and re-posing into the Da-pose.
    pub fn rest_offsets(&self, observed: &BodyOutput) -> Tensor {
        &observed.rest_vertices - self.rest_vertices.unsqueeze(0)
    }
}

/// Inverse LBS of the paper into canonical space (the SMPL-guided part x̄' of the
/// canonical mapping), for (B, N, 3) observation-space points:
///
///   x̄' = Σ_j s_j C_j · ((Σ_j s_j A_j)^-1 x − δ)
///
/// with `weights` s (B, N, 24) and `offsets` δ (B, N, 3) ([`CanonicalBody::rest_offsets`])
/// taken from each point's body vertex (nearest, or blended), A the observed body's
/// transforms (B, 24, 4, 4) and C the canonical body's (1 or B, 24, 4, 4). Linear in x, hence differentiable in x exactly.
/// A posed vertex with its own weights and offset lands on its canonical position.
pub fn observation_to_canonical(
    points: &Tensor,
    weights: &Tensor,
    offsets: &Tensor,
    observed_transforms: &Tensor,
    canonical_transforms: &Tensor,
) -> Tensor {
    let rest = inverse_skin(points, weights, observed_transforms) - offsets;
    let batch = points.size()[0];
    let canonical = canonical_transforms.expand([batch, -1, -1, -1], false);
    skin(&rest, weights, &canonical)
}
