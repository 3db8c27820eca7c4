//! The SMPL-format body model: loading and validating `.npz` files, and the batched,
//! differentiable forward pass (shape and pose blend shapes, joints, forward kinematics,
//! linear blend skinning).

use crate::error::{BodyError, Result};
use crate::kinematics;
use crate::npz::{Array, NpzFile};
use crate::pose::BodyParams;
use crate::rotation::axis_angle_to_matrix;
use crate::skeleton::{NUM_BODY_JOINTS, NUM_JOINTS, PARENTS};
use crate::tensors::{tensor_to_points, tensor_to_vec_f32};
use std::path::Path;
use tch::{Device, Kind, Tensor};

/// Number of pose-corrective features: (R_j - I) flattened for the 23 non-root joints.
pub const POSE_FEATURES: usize = NUM_BODY_JOINTS * 9;

/// How the model places its joints for a shape.
#[derive(Debug)]
pub enum JointModel {
    /// joints = J_regressor (24, V) applied to the shaped vertices (SMPL's own files).
    Regressor(Tensor),
    /// joints = j_template (24, 3) + j_shapedirs (24, 3, B) · betas.
    Template {
        j_template: Tensor,
        j_shapedirs: Tensor,
    },
}

/// An SMPL-format body model. All tensors live on `device()` in `kind()`.
///
/// Invariants (checked on load): V ≥ 4 vertices, F ≥ 1 triangles with indices below V,
/// B ≥ 1 shape coefficients, skinning weights (V, 24) non-negative with rows summing to
/// one, SMPL's kinematic tree, every value finite.
#[derive(Debug)]
pub struct BodyModel {
    /// Where the model came from (a file path or "default"), for messages.
    pub source: String,
    pub v_template: Tensor,
    pub shapedirs: Tensor,
    /// (207, 3V), the layout the forward pass multiplies by; `None` without correctives.
    pub posedirs: Option<Tensor>,
    pub joints: JointModel,
    pub weights: Tensor,
    pub faces: Vec<[u32; 3]>,
    /// For each vertex its left/right partner, when the file provides one.
    pub mirror_index: Option<Vec<u32>>,
    /// Quadratic phenotype → shape-coefficient map (28 x B, row-major), when the file
    /// provides one (the default body does; see `phenotype.rs`).
    pub phenotype_to_betas: Option<Vec<f64>>,
}

/// Everything the forward pass gives for a batch of B bodies.
#[derive(Debug)]
pub struct BodyOutput {
    /// Posed vertices scale * (LBS(v) + transl), (B, V, 3).
    pub vertices: Tensor,
    /// Posed joints, same transform, (B, 24, 3).
    pub joints: Tensor,
    /// Per-joint transforms from the rest body to the posed one, scale and translation
    /// included, so `vertices = Σ_j w_j transforms_j · rest_vertices`, (B, 24, 4, 4).
    pub transforms: Tensor,
    /// The rest (T-pose) body with shape and pose blend shapes applied, (B, V, 3).
    pub rest_vertices: Tensor,
    /// Joints of the shaped rest body, (B, 24, 3).
    pub rest_joints: Tensor,
}

impl BodyModel {
    /// Loads an SMPL-format `.npz` (see the README for the keys and how to convert the
    /// official SMPL files), validating every key.
    pub fn load(path: &Path) -> Result<Self> {
        let mut npz = NpzFile::open(path)?;
        let source = path.display().to_string();
        let v_template = npz.read("v_template")?;
        let num_vertices = expect_shape(path, "v_template", &v_template, &[None, Some(3)])?[0];
        if num_vertices < 4 {
            return Err(BodyError::field(
                path,
                "v_template",
                "needs at least 4 vertices",
            ));
        }
        let faces_array = npz.read("f")?;
        let num_faces = expect_shape(path, "f", &faces_array, &[None, Some(3)])?[0];
        if num_faces == 0 {
            return Err(BodyError::field(path, "f", "has no triangles"));
        }
        let faces = read_faces(path, &faces_array, num_vertices)?;
        let shapedirs = npz.read("shapedirs")?;
        let num_betas = expect_shape(
            path,
            "shapedirs",
            &shapedirs,
            &[Some(num_vertices), Some(3), None],
        )?[2];
        if num_betas == 0 {
            return Err(BodyError::field(
                path,
                "shapedirs",
                "has no shape directions",
            ));
        }
        let posedirs = match npz.read_optional("posedirs")? {
            None => None,
            Some(p) => Some(posedirs_to_feature_major(path, p, num_vertices)?),
        };
        let joints = if npz.has("J_regressor") {
            let regressor = npz.read("J_regressor")?;
            expect_shape(
                path,
                "J_regressor",
                &regressor,
                &[Some(NUM_JOINTS), Some(num_vertices)],
            )?;
            JointModel::Regressor(to_tensor(path, "J_regressor", &regressor)?)
        } else if npz.has("j_template") {
            let j_template = npz.read("j_template")?;
            expect_shape(
                path,
                "j_template",
                &j_template,
                &[Some(NUM_JOINTS), Some(3)],
            )?;
            let j_shapedirs = npz.read("j_shapedirs")?;
            expect_shape(
                path,
                "j_shapedirs",
                &j_shapedirs,
                &[Some(NUM_JOINTS), Some(3), Some(num_betas)],
            )?;
            JointModel::Template {
                j_template: to_tensor(path, "j_template", &j_template)?,
                j_shapedirs: to_tensor(path, "j_shapedirs", &j_shapedirs)?,
            }
        } else {
            return Err(BodyError::field(
                path,
                "J_regressor",
                "missing key (give either `J_regressor` or `j_template` + `j_shapedirs`)",
            ));
        };
        let weights = npz.read("weights")?;
        expect_shape(
            path,
            "weights",
            &weights,
            &[Some(num_vertices), Some(NUM_JOINTS)],
        )?;
        check_weights(path, &weights)?;
        let kintree = npz.read("kintree_table")?;
        expect_shape(
            path,
            "kintree_table",
            &kintree,
            &[Some(2), Some(NUM_JOINTS)],
        )?;
        check_kintree(path, &kintree)?;
        let mirror_index = match npz.read_optional("mirror_index")? {
            None => None,
            Some(m) => {
                expect_shape(path, "mirror_index", &m, &[Some(num_vertices)])?;
                let index: Vec<u32> = m.data.iter().map(|&v| v as u32).collect();
                if m.data
                    .iter()
                    .any(|&v| v < 0.0 || v as usize >= num_vertices)
                {
                    return Err(BodyError::field(path, "mirror_index", "index out of range"));
                }
                Some(index)
            }
        };
        let phenotype_to_betas = match npz.read_optional("phenotype_to_betas")? {
            None => None,
            Some(m) => {
                expect_shape(
                    path,
                    "phenotype_to_betas",
                    &m,
                    &[Some(crate::phenotype::FEATURES), Some(num_betas)],
                )?;
                Some(m.data)
            }
        };
        Ok(BodyModel {
            source,
            phenotype_to_betas,
            v_template: to_tensor(path, "v_template", &v_template)?,
            shapedirs: to_tensor(path, "shapedirs", &shapedirs)?,
            posedirs,
            joints,
            weights: to_tensor(path, "weights", &weights)?,
            faces,
            mirror_index,
        })
    }

    /// `default` for the bundled free body, otherwise a path to an SMPL-format `.npz`.
    pub fn load_named(name: &str) -> Result<Self> {
        if name == "default" {
            let path = crate::assets::default_body_path()?;
            let mut model = Self::load(&path)?;
            model.source = "default".to_string();
            Ok(model)
        } else {
            Self::load(Path::new(name))
        }
    }

    pub fn num_vertices(&self) -> usize {
        self.v_template.size()[0] as usize
    }

    pub fn num_betas(&self) -> usize {
        self.shapedirs.size()[2] as usize
    }

    pub fn device(&self) -> Device {
        self.v_template.device()
    }

    pub fn kind(&self) -> Kind {
        self.v_template.kind()
    }

    /// The model with every tensor moved to `device` and converted to `kind`
    /// (Float by default on load; Double for finite-difference tests).
    pub fn to(&self, device: Device, kind: Kind) -> BodyModel {
        self.map_tensors(|t| t.to_device(device).to_kind(kind))
    }

    /// The model with tensors of its own (`to` on the same device and kind shares
    /// them): tensors are not `Sync`, so another thread that poses bodies gets a copy.
    pub fn deep_copy(&self) -> BodyModel {
        self.map_tensors(Tensor::copy)
    }

    fn map_tensors(&self, move_: impl Fn(&Tensor) -> Tensor) -> BodyModel {
        BodyModel {
            source: self.source.clone(),
            v_template: move_(&self.v_template),
            shapedirs: move_(&self.shapedirs),
            posedirs: self.posedirs.as_ref().map(&move_),
            joints: match &self.joints {
                JointModel::Regressor(r) => JointModel::Regressor(move_(r)),
                JointModel::Template {
                    j_template,
                    j_shapedirs,
                } => JointModel::Template {
                    j_template: move_(j_template),
                    j_shapedirs: move_(j_shapedirs),
                },
            },
            weights: move_(&self.weights),
            faces: self.faces.clone(),
            mirror_index: self.mirror_index.clone(),
            phenotype_to_betas: self.phenotype_to_betas.clone(),
        }
    }

    /// Shaped rest vertices v_template + shapedirs · betas, (B, V, 3).
    pub fn shaped_vertices(&self, betas: &Tensor) -> Tensor {
        let betas = self.fit_betas(betas);
        let offsets = Tensor::einsum("vcb,nb->nvc", &[&self.shapedirs, &betas], None::<i64>);
        self.v_template.unsqueeze(0) + offsets
    }

    /// Joints of the shaped rest body, (B, 24, 3).
    pub fn rest_joints(&self, betas: &Tensor, shaped_vertices: &Tensor) -> Tensor {
        match &self.joints {
            JointModel::Regressor(r) => {
                Tensor::einsum("jv,nvc->njc", &[r, shaped_vertices], None::<i64>)
            }
            JointModel::Template {
                j_template,
                j_shapedirs,
            } => {
                let betas = self.fit_betas(betas);
                j_template.unsqueeze(0)
                    + Tensor::einsum("jcb,nb->njc", &[j_shapedirs, &betas], None::<i64>)
            }
        }
    }

    /// Zero-pads or truncates (B, b) coefficients to the model's count (the body label's rule).
    pub fn fit_betas(&self, betas: &Tensor) -> Tensor {
        let have = betas.size()[1];
        let want = self.num_betas() as i64;
        if have == want {
            betas.shallow_clone()
        } else if have > want {
            betas.narrow(1, 0, want)
        } else {
            let pad = Tensor::zeros(
                [betas.size()[0], want - have],
                (betas.kind(), betas.device()),
            );
            Tensor::cat(&[betas, &pad], 1)
        }
    }

    /// The batched forward pass, differentiable in every parameter.
    pub fn forward(&self, params: &BodyParams) -> BodyOutput {
        let batch = params.batch_size();
        let shaped = self.shaped_vertices(&params.betas);
        let rest_joints = self.rest_joints(&params.betas, &shaped);
        let axis_angles = Tensor::cat(
            &[
                params.global_orient.unsqueeze(1),
                params.body_pose.view([batch, NUM_BODY_JOINTS as i64, 3]),
            ],
            1,
        );
        let rotations = axis_angle_to_matrix(&axis_angles);
        let rest_vertices = match &self.posedirs {
            None => shaped,
            Some(posedirs) => {
                let eye = Tensor::eye(3, (rotations.kind(), rotations.device()));
                let features = (rotations.narrow(1, 1, NUM_BODY_JOINTS as i64) - eye)
                    .reshape([batch, POSE_FEATURES as i64]);
                shaped + features.matmul(posedirs).view([batch, -1, 3])
            }
        };
        let (global, relative) = kinematics::forward_kinematics(&rotations, &rest_joints, &PARENTS);
        let transforms =
            kinematics::apply_scale_translation(&relative, &params.scale, &params.transl);
        let vertices = kinematics::skin(&rest_vertices, &self.weights, &transforms);
        let joints = (global.narrow(-2, 0, 3).select(-1, 3) + params.transl.unsqueeze(1))
            * params.scale.unsqueeze(1);
        BodyOutput {
            vertices,
            joints,
            transforms,
            rest_vertices,
            rest_joints,
        }
    }

    /// The triangle mesh of one body of a batch of (B, V, 3) vertices.
    pub fn mesh(&self, vertices: &Tensor, index: i64) -> Result<avatargen_geometry::TriMesh> {
        let positions = tensor_to_points(&vertices.get(index));
        Ok(avatargen_geometry::TriMesh::new(
            positions,
            self.faces.clone(),
        )?)
    }

    /// Skinning weights as plain rows, for CPU-side look-ups (k-NN, samplers).
    pub fn weights_rows(&self) -> Vec<[f32; NUM_JOINTS]> {
        let flat = tensor_to_vec_f32(&self.weights);
        flat.chunks_exact(NUM_JOINTS)
            .map(|c| {
                let mut row = [0.0f32; NUM_JOINTS];
                row.copy_from_slice(c);
                row
            })
            .collect()
    }
}

fn expect_shape(
    path: &Path,
    key: &str,
    array: &Array,
    expected: &[Option<usize>],
) -> Result<Vec<usize>> {
    let ok = array.shape.len() == expected.len()
        && array
            .shape
            .iter()
            .zip(expected)
            .all(|(&have, want)| want.is_none_or(|w| w == have));
    if !ok {
        let want: Vec<String> = expected
            .iter()
            .map(|e| e.map_or("N".to_string(), |v| v.to_string()))
            .collect();
        return Err(BodyError::field(
            path,
            key,
            format!(
                "has shape {:?}, expected ({})",
                array.shape,
                want.join(", ")
            ),
        ));
    }
    if let Some(bad) = array.data.iter().position(|v| !v.is_finite()) {
        return Err(BodyError::field(
            path,
            key,
            format!("value {bad} (flat index) is not finite"),
        ));
    }
    Ok(array.shape.clone())
}

fn to_tensor(path: &Path, key: &str, array: &Array) -> Result<Tensor> {
    let shape: Vec<i64> = array.shape.iter().map(|&s| s as i64).collect();
    let values: Vec<f32> = array.data.iter().map(|&v| v as f32).collect();
    if let Some(bad) = values.iter().position(|v| !v.is_finite()) {
        return Err(BodyError::field(
            path,
            key,
            format!("value {bad} (flat index) overflows float32"),
        ));
    }
    Ok(Tensor::from_slice(&values).view(shape.as_slice()))
}

fn read_faces(path: &Path, array: &Array, num_vertices: usize) -> Result<Vec<[u32; 3]>> {
    // An integer type too narrow for the vertex count has wrapped indices that may still
    // look valid: refuse it by its type.
    let largest = match array.dtype.as_str() {
        "i1" => Some(i8::MAX as usize),
        "u1" => Some(u8::MAX as usize),
        "i2" => Some(i16::MAX as usize),
        "u2" => Some(u16::MAX as usize),
        _ => None,
    };
    if let Some(largest) = largest.filter(|&l| num_vertices - 1 > l) {
        return Err(BodyError::field(
            path,
            "f",
            format!(
                "stored as {}, which holds indices up to {largest}, but there are {num_vertices} vertices (save the faces as int32 or int64)",
                array.dtype
            ),
        ));
    }
    let mut faces = Vec::with_capacity(array.shape[0]);
    for (t, tri) in array.data.chunks_exact(3).enumerate() {
        let mut face = [0u32; 3];
        for (k, &v) in tri.iter().enumerate() {
            if v < 0.0 || v.fract() != 0.0 || v as usize >= num_vertices {
                return Err(BodyError::field(
                    path,
                    "f",
                    format!(
                        "triangle {t} has vertex index {v}, but there are {num_vertices} vertices"
                    ),
                ));
            }
            face[k] = v as u32;
        }
        if face[0] == face[1] || face[1] == face[2] || face[0] == face[2] {
            return Err(BodyError::field(
                path,
                "f",
                format!("triangle {t} repeats a vertex ({face:?}): a degenerate triangle"),
            ));
        }
        faces.push(face);
    }
    Ok(faces)
}

/// Official SMPL files store posedirs as (V, 3, 207); some conversions store the
/// (207, 3V) matrix the forward pass multiplies by. Both become (207, 3V).
fn posedirs_to_feature_major(path: &Path, array: Array, num_vertices: usize) -> Result<Tensor> {
    let v3 = 3 * num_vertices;
    if array.shape == [num_vertices, 3, POSE_FEATURES] {
        expect_shape(
            path,
            "posedirs",
            &array,
            &[Some(num_vertices), Some(3), Some(POSE_FEATURES)],
        )?;
        let t = to_tensor(path, "posedirs", &array)?;
        Ok(t.view([v3 as i64, POSE_FEATURES as i64])
            .transpose(0, 1)
            .contiguous())
    } else if array.shape == [POSE_FEATURES, v3] {
        expect_shape(path, "posedirs", &array, &[Some(POSE_FEATURES), Some(v3)])?;
        to_tensor(path, "posedirs", &array)
    } else {
        Err(BodyError::field(
            path,
            "posedirs",
            format!(
                "has shape {:?}, expected ({num_vertices}, 3, {POSE_FEATURES}) or ({POSE_FEATURES}, {v3})",
                array.shape
            ),
        ))
    }
}

fn check_weights(path: &Path, weights: &Array) -> Result<()> {
    for (v, row) in weights.data.chunks_exact(NUM_JOINTS).enumerate() {
        if row.iter().any(|&w| w < -1e-6) {
            return Err(BodyError::field(
                path,
                "weights",
                format!("vertex {v} has a negative weight"),
            ));
        }
        let sum: f64 = row.iter().sum();
        if (sum - 1.0).abs() > 1e-3 {
            return Err(BodyError::field(
                path,
                "weights",
                format!("weights of vertex {v} sum to {sum}, not 1"),
            ));
        }
    }
    Ok(())
}

fn check_kintree(path: &Path, kintree: &Array) -> Result<()> {
    for (j, expected) in PARENTS.iter().enumerate() {
        let parent = kintree.data[j];
        // SMPL files mark the root with -1 or, stored as uint32, 4294967295.
        let got = if parent < 0.0 || parent >= NUM_JOINTS as f64 {
            None
        } else {
            Some(parent as usize)
        };
        if got != *expected {
            return Err(BodyError::field(
                path,
                "kintree_table",
                format!(
                    "parent of joint {j} is {parent}, but SMPL's tree has {}",
                    expected.map_or("none".to_string(), |p| p.to_string())
                ),
            ));
        }
        if kintree.data[NUM_JOINTS + j] != j as f64 {
            return Err(BodyError::field(
                path,
                "kintree_table",
                format!("row 1 must list the joints 0..23 in order (entry {j})"),
            ));
        }
    }
    Ok(())
}
