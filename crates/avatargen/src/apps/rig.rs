//! Rigged avatars for other engines: the canonical (Da-pose) mesh bound to the body
//! model's 24-joint skeleton as a glTF skin, so that Blender, Unity or three.js pose it
//! with SMPL rotations, and optionally a motion as its animation track.
//!
//! The joints are nodes with SMPL's tree, each at its rest (T-pose, zero-shape) offset
//! from its parent and rotated as in the Da-pose, so that the file shows the avatar as it
//! was extracted. A joint node's world matrix is then exactly SMPL's G_j for the rotations
//! it is given; with the inverse bind matrices G_j(Da-pose)⁻¹ each vertex moves by
//! Σ w_j G_j(θ) G_j(Da)⁻¹, LBS from the canonical space, as the generator's own canonical
//! mapping inverts. Weights come from the nearest canonical-body vertices.

use crate::model::BodyContext;
use anyhow::{ensure, Result};
use avatargen_body::rotation::{axis_angle_to_matrix_f64, axis_angle_to_quaternion};
use avatargen_body::skeleton::{JOINT_NAMES, NUM_JOINTS, PARENTS};
use avatargen_body::tensors::tensor_to_points;
use avatargen_body::{da_pose, BodyModel, BodyParams, BodyPose, Motion};
use avatargen_geometry::io::gltf::{Rig, RigAnimation};
use avatargen_geometry::kdtree::KdTree;
use avatargen_geometry::TriMesh;

/// Canonical-body vertices each mesh vertex takes its weights from.
const NEIGHBOURS: usize = 3;

type Mat3 = [[f64; 3]; 3];

/// Four joints and their weights per vertex.
pub type VertexSkin = (Vec<[u8; 4]>, Vec<[f32; 4]>);

fn mat_mul(a: &Mat3, b: &Mat3) -> Mat3 {
    let mut c = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            c[i][j] = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    c
}

fn mat_vec(a: &Mat3, v: [f64; 3]) -> [f64; 3] {
    [0, 1, 2].map(|i| (0..3).map(|k| a[i][k] * v[k]).sum())
}

/// glTF's quaternion order (x, y, z, w) of an axis-angle.
fn gltf_quaternion(axis_angle: [f32; 3]) -> [f32; 4] {
    let q = axis_angle_to_quaternion(axis_angle.map(f64::from));
    [q[1] as f32, q[2] as f32, q[3] as f32, q[0] as f32]
}

/// The rest joints (24, 3) of the zero-shape body, in metres.
pub fn rest_joints(model: &BodyModel) -> Vec<[f64; 3]> {
    let params = BodyParams::from_poses(
        &[BodyPose::default()],
        model.num_betas(),
        model.device(),
        tch::Kind::Float,
    );
    let joints = tch::no_grad(|| model.forward(&params).rest_joints.get(0));
    tensor_to_points(&joints)
        .into_iter()
        .map(|p| p.map(f64::from))
        .collect()
}

/// Each joint's world rotation and position for the local rotations of `pose` (SMPL's
/// forward kinematics without translation): G_j = G_parent [r_j | J_j − J_parent].
pub fn world_transforms(rest: &[[f64; 3]], pose: &BodyPose) -> Vec<(Mat3, [f64; 3])> {
    let mut out: Vec<(Mat3, [f64; 3])> = Vec::with_capacity(NUM_JOINTS);
    for j in 0..NUM_JOINTS {
        let local = axis_angle_to_matrix_f64(pose.joint(j).map(f64::from));
        match PARENTS[j] {
            None => out.push((local, rest[j])),
            Some(p) => {
                let (rp, tp) = out[p];
                let offset = [0, 1, 2].map(|k| rest[j][k] - rest[p][k]);
                let moved = mat_vec(&rp, offset);
                out.push((mat_mul(&rp, &local), [0, 1, 2].map(|k| tp[k] + moved[k])));
            }
        }
    }
    out
}

/// Binds `mesh` (in canonical space, metres) to the skeleton, with `motion` as the
/// animation track when given (the root follows its translation; scale is not animated).
pub fn rig_mesh(context: &BodyContext, mesh: &TriMesh, motion: Option<&Motion>) -> Result<Rig> {
    let rest = rest_joints(&context.model);
    let bind = da_pose();
    let bind_world = world_transforms(&rest, &bind);
    let inverse_bind_matrices = bind_world
        .iter()
        .map(|(r, t)| {
            // [R | t]⁻¹ = [Rᵀ | −Rᵀ t], written column-major.
            let mut m = [0.0f32; 16];
            for col in 0..3 {
                for row in 0..3 {
                    m[4 * col + row] = r[col][row] as f32;
                }
            }
            for row in 0..3 {
                m[12 + row] = -(0..3).map(|k| r[k][row] * t[k]).sum::<f64>() as f32;
            }
            m[15] = 1.0;
            m
        })
        .collect();
    let translations = (0..NUM_JOINTS)
        .map(|j| match PARENTS[j] {
            None => rest[j].map(|v| v as f32),
            Some(p) => [0, 1, 2].map(|k| (rest[j][k] - rest[p][k]) as f32),
        })
        .collect();
    let rotations = (0..NUM_JOINTS)
        .map(|j| gltf_quaternion(bind.joint(j)))
        .collect();

    let (vertex_joints, vertex_weights) = transfer_weights(context, mesh)?;
    let animation = motion.map(|m| -> Result<RigAnimation> {
        ensure!(!m.frames.is_empty(), "the motion has no frames");
        Ok(RigAnimation {
            name: "motion".into(),
            times: (0..m.frames.len())
                .map(|k| (k as f64 / m.fps) as f32)
                .collect(),
            rotations: m
                .frames
                .iter()
                .map(|f| {
                    (0..NUM_JOINTS)
                        .map(|j| gltf_quaternion(f.joint(j)))
                        .collect()
                })
                .collect(),
            root_translations: m
                .frames
                .iter()
                .map(|f| [0, 1, 2].map(|k| (rest[0][k] + f.transl[k] as f64) as f32))
                .collect(),
        })
    });
    Ok(Rig {
        joint_names: JOINT_NAMES.iter().map(|s| s.to_string()).collect(),
        parents: PARENTS.to_vec(),
        translations,
        rotations,
        inverse_bind_matrices,
        vertex_joints,
        vertex_weights,
        animation: animation.transpose()?,
    })
}

/// The four strongest joints of each mesh vertex and their weights (summing to 1): the
/// skinning weights of its nearest canonical-body vertices, blended by inverse distance.
pub fn transfer_weights(context: &BodyContext, mesh: &TriMesh) -> Result<VertexSkin> {
    let body = tensor_to_points(&context.canonical.vertices);
    let rows = context.model.weights_rows();
    let tree = KdTree::build(&body)?;
    let mut joints = Vec::with_capacity(mesh.positions.len());
    let mut weights = Vec::with_capacity(mesh.positions.len());
    let (mut index, mut d2) = ([0u32; NEIGHBOURS], [0f32; NEIGHBOURS]);
    for &p in &mesh.positions {
        tree.knn(p, None, &mut index, &mut d2)?;
        let mut blended = [0.0f64; NUM_JOINTS];
        for (&i, &d) in index.iter().zip(&d2) {
            // A vertex on the body takes its weights exactly.
            let w = 1.0 / (f64::from(d).sqrt() + 1e-6);
            for (b, &r) in blended.iter_mut().zip(&rows[i as usize]) {
                *b += w * f64::from(r);
            }
        }
        let mut order: Vec<usize> = (0..NUM_JOINTS).collect();
        order.sort_by(|&a, &b| blended[b].total_cmp(&blended[a]));
        let top: [usize; 4] = [order[0], order[1], order[2], order[3]];
        let total: f64 = top.iter().map(|&j| blended[j]).sum();
        ensure!(
            total > 0.0,
            "a canonical-body vertex without skinning weights"
        );
        let mut w = top.map(|j| (blended[j] / total) as f32);
        // Unused slots name joint 0, as the specification asks of zero weights.
        joints.push([0, 1, 2, 3].map(|k| if w[k] > 0.0 { top[k] as u8 } else { 0 }));
        // Exactly 1 in f32, as validators check.
        let rest: f32 = w[1..].iter().sum();
        w[0] = 1.0 - rest;
        weights.push(w);
    }
    Ok((joints, weights))
}

/// glTF skinning evaluated here: where `rig`'s vertices go when its joints take the local
/// rotations of `pose` and the root its translation (what an engine does per frame).
pub fn skin(
    rig: &Rig,
    rest: &[[f64; 3]],
    positions: &[[f32; 3]],
    pose: &BodyPose,
) -> Vec<[f32; 3]> {
    let world = world_transforms(rest, pose);
    // G_j(θ) · IBM_j as 3×4 affine maps.
    let maps: Vec<(Mat3, [f64; 3])> = world
        .iter()
        .zip(&rig.inverse_bind_matrices)
        .map(|((r, t), m)| {
            let ibm_r: Mat3 = [0, 1, 2].map(|row| [0, 1, 2].map(|col| m[4 * col + row] as f64));
            let ibm_t = [0, 1, 2].map(|row| m[12 + row] as f64);
            let rt = mat_vec(r, ibm_t);
            let t = [0, 1, 2].map(|k| rt[k] + t[k] + pose.transl[k] as f64);
            (mat_mul(r, &ibm_r), t)
        })
        .collect();
    positions
        .iter()
        .enumerate()
        .map(|(v, p)| {
            let p = p.map(f64::from);
            let mut out = [0.0f64; 3];
            for (&j, &w) in rig.vertex_joints[v].iter().zip(&rig.vertex_weights[v]) {
                let (r, t) = &maps[j as usize];
                let q = mat_vec(r, p);
                for k in 0..3 {
                    out[k] += f64::from(w) * (q[k] + t[k]);
                }
            }
            out.map(|x| x as f32)
        })
        .collect()
}
