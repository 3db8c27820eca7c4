//! Body parameters p = (θ, β): the layout of `docs/architecture.md`, JSON pose files, batched tensors and
//! the left/right mirror used by flip augmentation.

use crate::error::{BodyError, Result};
use crate::skeleton::{MIRROR_JOINT, NUM_BODY_JOINTS};
use avatargen_geometry::number::compact;
use serde_json::Value;
use std::path::Path;
use tch::{Device, Kind, Tensor};

pub const BODY_POSE_LEN: usize = NUM_BODY_JOINTS * 3;
/// Shape coefficients carried in labels and in the conditioning vector.
pub const LABEL_BETAS: usize = 10;
/// Length of the body part of a label: scale 1, transl 3, global_orient 3, body_pose 69,
/// betas 10.
pub const BODY_VECTOR_LEN: usize = 1 + 3 + 3 + BODY_POSE_LEN + LABEL_BETAS;

/// One body's parameters, as in labels and pose files.
#[derive(Debug, Clone, PartialEq)]
pub struct BodyPose {
    pub scale: f32,
    pub transl: [f32; 3],
    pub global_orient: [f32; 3],
    /// 23 joints x axis-angle, SMPL joint order (joints 1..23).
    pub body_pose: Vec<f32>,
    /// Any count; zero-padded or truncated to the model's count where used.
    pub betas: Vec<f32>,
}

impl Default for BodyPose {
    fn default() -> Self {
        BodyPose {
            scale: 1.0,
            transl: [0.0; 3],
            global_orient: [0.0; 3],
            body_pose: vec![0.0; BODY_POSE_LEN],
            betas: vec![0.0; LABEL_BETAS],
        }
    }
}

impl BodyPose {
    /// Reads a JSON pose file holding the body-label fields by name. A missing field
    /// defaults to zero (scale 1); a field of the wrong length or a non-finite value is
    /// an error naming it. Regular nested arrays (e.g. body_pose as 23 x 3) are flattened;
    /// ragged ones are refused.
    pub fn from_json_file(path: &Path) -> Result<Self> {
        Self::from_json(&read_json_file(path)?, path)
    }

    /// As [`BodyPose::from_json_file`] for an already parsed value; `path` names the
    /// source in errors.
    pub fn from_json(value: &Value, path: &Path) -> Result<Self> {
        let object = value.as_object().ok_or_else(|| BodyError::File {
            path: path.to_path_buf(),
            message: "expected a JSON object with the fields scale, transl, global_orient, body_pose, betas".into(),
        })?;
        const KNOWN: [&str; 5] = ["scale", "transl", "global_orient", "body_pose", "betas"];
        if let Some(unknown) = object.keys().find(|k| !KNOWN.contains(&k.as_str())) {
            return Err(BodyError::field(
                path,
                unknown.as_str(),
                format!("unknown field (expected one of {})", KNOWN.join(", ")),
            ));
        }
        let field = |name: &str, len: Option<usize>| -> Result<Option<Vec<f32>>> {
            let Some(v) = object.get(name) else {
                return Ok(None);
            };
            let mut flat = Vec::new();
            flatten_numbers(v, &mut flat).map_err(|m| BodyError::field(path, name, m))?;
            if let Some(len) = len {
                if flat.len() != len {
                    return Err(BodyError::field(
                        path,
                        name,
                        format!("has {} values, expected {len}", flat.len()),
                    ));
                }
            }
            Ok(Some(flat))
        };
        let mut pose = BodyPose::default();
        if let Some(s) = field("scale", Some(1))? {
            if s[0] <= 0.0 {
                return Err(BodyError::field(path, "scale", "must be positive"));
            }
            pose.scale = s[0];
        }
        if let Some(t) = field("transl", Some(3))? {
            pose.transl = [t[0], t[1], t[2]];
        }
        if let Some(g) = field("global_orient", Some(3))? {
            pose.global_orient = [g[0], g[1], g[2]];
        }
        if let Some(b) = field("body_pose", Some(BODY_POSE_LEN))? {
            pose.body_pose = b;
        }
        if let Some(b) = field("betas", None)? {
            pose.betas = b;
        }
        pose.check_ranges()
            .map_err(|(name, message)| BodyError::field(path, name, message))?;
        Ok(pose)
    }

    /// Refuses values no body takes and that would turn the posed mesh into NaN or
    /// infinities downstream: scale in (0, 100], translations within ±1000 m, joint
    /// rotations within 8π, shape coefficients within ±100. The error names the field.
    pub fn check_ranges(&self) -> std::result::Result<(), (String, String)> {
        // NaN and infinities fail every check.
        if !(self.scale > 0.0 && self.scale <= 100.0) {
            return Err((
                "scale".into(),
                format!("{} is outside (0, 100]", compact(self.scale)),
            ));
        }
        if let Some(t) = self
            .transl
            .iter()
            .find(|t| !t.is_finite() || t.abs() > 1000.0)
        {
            return Err((
                "transl".into(),
                format!("{} m is outside ±1000 m", compact(*t)),
            ));
        }
        for joint in 0..crate::skeleton::NUM_JOINTS {
            // In f64: the squares of a huge f32 rotation overflow f32 and would print
            // as an infinite angle.
            let a = self.joint(joint).map(f64::from);
            let angle = (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt();
            if !angle.is_finite() || angle > 8.0 * std::f64::consts::PI {
                let name = if joint == 0 {
                    "global_orient"
                } else {
                    "body_pose"
                };
                return Err((
                    name.into(),
                    format!(
                        "joint {joint} ({}) turns {} rad, more than 8π",
                        crate::skeleton::JOINT_NAMES[joint],
                        compact(angle)
                    ),
                ));
            }
        }
        if let Some(b) = self
            .betas
            .iter()
            .find(|b| !b.is_finite() || b.abs() > 100.0)
        {
            return Err(("betas".into(), format!("{} is outside ±100", compact(*b))));
        }
        Ok(())
    }

    pub fn to_json(&self) -> Value {
        serde_json::json!({
            "scale": self.scale,
            "transl": self.transl,
            "global_orient": self.global_orient,
            "body_pose": self.body_pose,
            "betas": self.betas,
        })
    }

    /// The 86-float body part of a label (betas padded or truncated to 10).
    pub fn to_vector(&self) -> Vec<f32> {
        let mut v = Vec::with_capacity(BODY_VECTOR_LEN);
        v.push(self.scale);
        v.extend_from_slice(&self.transl);
        v.extend_from_slice(&self.global_orient);
        v.extend_from_slice(&self.body_pose);
        v.extend((0..LABEL_BETAS).map(|i| self.betas.get(i).copied().unwrap_or(0.0)));
        v
    }

    /// Inverse of [`BodyPose::to_vector`].
    pub fn from_vector(v: &[f32]) -> Result<Self> {
        if v.len() != BODY_VECTOR_LEN {
            return Err(BodyError::Invalid(format!(
                "a body vector has {BODY_VECTOR_LEN} floats, got {}",
                v.len()
            )));
        }
        Ok(BodyPose {
            scale: v[0],
            transl: [v[1], v[2], v[3]],
            global_orient: [v[4], v[5], v[6]],
            body_pose: v[7..7 + BODY_POSE_LEN].to_vec(),
            betas: v[7 + BODY_POSE_LEN..].to_vec(),
        })
    }

    /// The left/right mirror image about the body's sagittal (YZ) plane: left and right
    /// joints swap, each axis-angle (x, y, z) becomes (x, −y, −z) (M R M with
    /// M = diag(−1, 1, 1)), and the translation's x flips. Shape is unchanged. Exact for
    /// a left/right symmetric body model.
    pub fn mirrored(&self) -> BodyPose {
        let mirror_aa = |a: [f32; 3]| [a[0], -a[1], -a[2]];
        let mut body_pose = vec![0.0; BODY_POSE_LEN];
        for j in 0..NUM_BODY_JOINTS {
            let joint = j + 1;
            let source = MIRROR_JOINT[joint] - 1;
            let a = [
                self.body_pose[3 * source],
                self.body_pose[3 * source + 1],
                self.body_pose[3 * source + 2],
            ];
            body_pose[3 * j..3 * j + 3].copy_from_slice(&mirror_aa(a));
        }
        BodyPose {
            scale: self.scale,
            transl: [-self.transl[0], self.transl[1], self.transl[2]],
            global_orient: mirror_aa(self.global_orient),
            body_pose,
            betas: self.betas.clone(),
        }
    }

    /// Sets one joint's axis-angle (joint 0 is the global orientation).
    pub fn set_joint(&mut self, joint: usize, axis_angle: [f32; 3]) {
        if joint == 0 {
            self.global_orient = axis_angle;
        } else {
            self.body_pose[3 * (joint - 1)..3 * joint].copy_from_slice(&axis_angle);
        }
    }

    pub fn joint(&self, joint: usize) -> [f32; 3] {
        if joint == 0 {
            self.global_orient
        } else {
            let b = &self.body_pose[3 * (joint - 1)..3 * joint];
            [b[0], b[1], b[2]]
        }
    }
}

/// The largest pose or motion JSON file read: a motion of [`crate::motion::MAX_FRAMES`]
/// frames written with every digit is about 30 MB.
pub const MAX_JSON_BYTES: u64 = 128 << 20;

/// A JSON file parsed, or an error naming the file.
pub fn read_json_file(path: &Path) -> Result<Value> {
    let size = std::fs::metadata(path)
        .map_err(|e| BodyError::File {
            path: path.to_path_buf(),
            message: format!("cannot read: {e}"),
        })?
        .len();
    if size > MAX_JSON_BYTES {
        return Err(BodyError::File {
            path: path.to_path_buf(),
            message: format!(
                "is {size} bytes, more than the {MAX_JSON_BYTES} a pose or motion file may have"
            ),
        });
    }
    let text = std::fs::read_to_string(path).map_err(|e| BodyError::File {
        path: path.to_path_buf(),
        message: format!("cannot read: {e}"),
    })?;
    serde_json::from_str(&text).map_err(|e| BodyError::File {
        path: path.to_path_buf(),
        message: format!("not valid JSON: {e}"),
    })
}

fn flatten_numbers(v: &Value, out: &mut Vec<f32>) -> std::result::Result<(), String> {
    match v {
        Value::Number(n) => {
            let x = n.as_f64().ok_or("not a number")? as f32;
            if !x.is_finite() {
                return Err(format!("value {} is not finite", out.len()));
            }
            out.push(x);
            Ok(())
        }
        Value::Array(items) => {
            // Nested arrays must be regular (23 x 3, 1 x 10): ragged rows or numbers
            // mixed with rows would be flattened into values at the wrong joints.
            let rows: Vec<Option<usize>> =
                items.iter().map(|i| i.as_array().map(Vec::len)).collect();
            if rows.windows(2).any(|w| w[0] != w[1]) {
                return Err(
                    "is a ragged nested array (its rows must all have one length, e.g. 23 x 3)"
                        .into(),
                );
            }
            items.iter().try_for_each(|i| flatten_numbers(i, out))
        }
        other => Err(format!("expected numbers, found {other}")),
    }
}

/// A batch of body parameters as tensors: scale (B, 1), transl (B, 3), global_orient
/// (B, 3), body_pose (B, 69), betas (B, b).
#[derive(Debug)]
pub struct BodyParams {
    pub scale: Tensor,
    pub transl: Tensor,
    pub global_orient: Tensor,
    pub body_pose: Tensor,
    pub betas: Tensor,
}

impl BodyParams {
    pub fn from_poses(poses: &[BodyPose], num_betas: usize, device: Device, kind: Kind) -> Self {
        let gather = |f: &dyn Fn(&BodyPose) -> Vec<f32>, width: usize| {
            let flat: Vec<f32> = poses.iter().flat_map(f).collect();
            Tensor::from_slice(&flat)
                .view([poses.len() as i64, width as i64])
                .to_kind(kind)
                .to_device(device)
        };
        BodyParams {
            scale: gather(&|p| vec![p.scale], 1),
            transl: gather(&|p| p.transl.to_vec(), 3),
            global_orient: gather(&|p| p.global_orient.to_vec(), 3),
            body_pose: gather(&|p| p.body_pose.clone(), BODY_POSE_LEN),
            betas: gather(
                &|p| {
                    (0..num_betas)
                        .map(|i| p.betas.get(i).copied().unwrap_or(0.0))
                        .collect()
                },
                num_betas,
            ),
        }
    }

    /// Splits (B, 86) body vectors (the label layout) into parameters.
    pub fn from_vectors(v: &Tensor) -> Self {
        BodyParams {
            scale: v.narrow(1, 0, 1),
            transl: v.narrow(1, 1, 3),
            global_orient: v.narrow(1, 4, 3),
            body_pose: v.narrow(1, 7, BODY_POSE_LEN as i64),
            betas: v.narrow(1, 7 + BODY_POSE_LEN as i64, LABEL_BETAS as i64),
        }
    }

    pub fn batch_size(&self) -> i64 {
        self.scale.size()[0]
    }
}
