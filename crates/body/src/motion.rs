//! Motion sequences: one body label per frame at a frame rate. Read from AMASS `.npz`
//! files (SMPL, SMPL-H or SMPL-X layouts, reduced to SMPL's 24 joints and turned from
//! AMASS's Z-up world into ours), from JSON sequences of pose records, or made by the
//! built-in procedural motions (walk, turn, wave); resampled to another frame rate with
//! translations blended linearly and joint rotations by slerp.
//!
//! Invariants: every frame's rotations and translations are finite and of sane size
//! ([`BodyPose::check_ranges`], at load, naming the file, field and frame), a motion has
//! at least one frame and a positive frame rate, an AMASS file holds at most
//! [`MAX_SOURCE_FRAMES`] (refused from its declared shape, before reading them), a JSON
//! sequence and any resampled motion at most [`MAX_FRAMES`].

use crate::error::{BodyError, Result};
use crate::npz::{Array, NpzFile};
use crate::pose::{read_json_file, BodyPose, BODY_POSE_LEN};
use crate::rotation::{axis_angle_to_matrix_f64, slerp};
use crate::rotation::{axis_angle_to_quaternion, compose_axis_angles, quaternion_to_axis_angle};
use crate::skeleton::NUM_JOINTS;
use avatargen_geometry::number::compact;
use serde_json::Value;
use std::f64::consts::{PI, TAU};
use std::path::Path;

/// The most frames a motion may have after resampling: ten minutes at 30 fps.
pub const MAX_FRAMES: usize = 18_000;
/// The most frames an AMASS file may hold before resampling: twenty minutes of 120 fps
/// motion capture. Checked from the file's declared shape, before its data is read.
pub const MAX_SOURCE_FRAMES: usize = 144_000;
/// Frame rates a motion may have.
pub const FPS_RANGE: (f64, f64) = (0.1, 1000.0);

/// A body label per frame, `fps` frames a second.
#[derive(Debug, Clone, PartialEq)]
pub struct Motion {
    pub fps: f64,
    pub frames: Vec<BodyPose>,
}

/// The procedural motions every user has, without motion-capture files.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BuiltinMotion {
    /// Two strides of a walk forward (+Z), arms swinging against the legs.
    Walk,
    /// A full turn on the spot about the vertical axis, arms lowered.
    Turn,
    /// The right hand raised, waving side to side.
    Wave,
}

impl BuiltinMotion {
    pub const ALL: [BuiltinMotion; 3] = [
        BuiltinMotion::Walk,
        BuiltinMotion::Turn,
        BuiltinMotion::Wave,
    ];

    pub fn name(self) -> &'static str {
        match self {
            BuiltinMotion::Walk => "walk",
            BuiltinMotion::Turn => "turn",
            BuiltinMotion::Wave => "wave",
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|m| m.name() == name)
    }

    /// Its length in seconds.
    pub fn duration(self) -> f64 {
        match self {
            BuiltinMotion::Walk => 2.0 * WALK_PERIOD,
            BuiltinMotion::Turn => 3.0,
            BuiltinMotion::Wave => 2.0,
        }
    }

    /// The motion sampled at `fps` (first and last frames at 0 and `duration`).
    pub fn motion(self, fps: f64) -> Result<Motion> {
        check_fps(fps, "fps")?;
        let count = frame_count(self.duration(), fps)?;
        let frames = (0..count).map(|k| self.pose_at(k as f64 / fps)).collect();
        Ok(Motion { fps, frames })
    }

    /// The pose `t` seconds in.
    pub fn pose_at(self, t: f64) -> BodyPose {
        let mut pose = BodyPose::default();
        match self {
            BuiltinMotion::Walk => {
                let phase = TAU * t / WALK_PERIOD;
                let (s, c) = phase.sin_cos();
                // Hip flexion about x: negative swings the leg forward (+Z). A knee bends
                // (positive about x) while its leg swings through.
                set(&mut pose, LEFT_HIP, [-0.45 * s, 0.0, 0.03]);
                set(&mut pose, RIGHT_HIP, [0.45 * s, 0.0, -0.03]);
                set(&mut pose, LEFT_KNEE, [0.1 + 0.5 * c.max(0.0), 0.0, 0.0]);
                set(&mut pose, RIGHT_KNEE, [0.1 + 0.5 * (-c).max(0.0), 0.0, 0.0]);
                // Arms lowered, then swung against the leg of their side.
                let left_arm = compose_axis_angles([0.3 * s, 0.0, 0.0], [0.0, 0.0, -ARMS_DOWN]);
                let right_arm = compose_axis_angles([-0.3 * s, 0.0, 0.0], [0.0, 0.0, ARMS_DOWN]);
                set(&mut pose, LEFT_SHOULDER, left_arm);
                set(&mut pose, RIGHT_SHOULDER, right_arm);
                set(&mut pose, LEFT_ELBOW, [0.0, 0.25, 0.0]);
                set(&mut pose, RIGHT_ELBOW, [0.0, -0.25, 0.0]);
                // Forward at walking speed, the pelvis bobbing twice a stride.
                let speed = WALK_STRIDE / WALK_PERIOD;
                pose.transl = [
                    0.0,
                    (0.015 * (2.0 * phase).cos()) as f32,
                    (speed * t) as f32,
                ];
            }
            BuiltinMotion::Turn => {
                lower_arms(&mut pose);
                pose.global_orient = [0.0, (TAU * t / self.duration()) as f32, 0.0];
            }
            BuiltinMotion::Wave => {
                set(&mut pose, LEFT_SHOULDER, [0.0, 0.0, -ARMS_DOWN]);
                // The right upper arm a little above horizontal; the forearm near
                // vertical, swinging ±20° about the elbow in the body's frontal plane.
                set(&mut pose, RIGHT_SHOULDER, [0.0, 0.0, -0.35]);
                let swing = 0.35 * (TAU * 1.5 * t).sin();
                set(&mut pose, RIGHT_ELBOW, [0.0, 0.0, -1.15 + swing]);
            }
        }
        pose
    }
}

const LEFT_HIP: usize = 1;
const RIGHT_HIP: usize = 2;
const LEFT_KNEE: usize = 4;
const RIGHT_KNEE: usize = 5;
const LEFT_SHOULDER: usize = 16;
const RIGHT_SHOULDER: usize = 17;
const LEFT_ELBOW: usize = 18;
const RIGHT_ELBOW: usize = 19;
/// How far the arms come down from the rest T-pose (radians about z).
const ARMS_DOWN: f64 = 1.2;
/// Seconds per stride (two steps) and metres covered in one.
const WALK_PERIOD: f64 = 1.1;
const WALK_STRIDE: f64 = 1.4;

fn set(pose: &mut BodyPose, joint: usize, axis_angle: [f64; 3]) {
    pose.set_joint(joint, axis_angle.map(|v| v as f32));
}

fn lower_arms(pose: &mut BodyPose) {
    set(pose, LEFT_SHOULDER, [0.0, 0.0, -ARMS_DOWN]);
    set(pose, RIGHT_SHOULDER, [0.0, 0.0, ARMS_DOWN]);
}

fn check_fps(fps: f64, what: &str) -> Result<()> {
    if !(fps.is_finite() && fps >= FPS_RANGE.0 && fps <= FPS_RANGE.1) {
        return Err(BodyError::Invalid(format!(
            "{what} {} is outside {}..={} frames a second",
            compact(fps),
            FPS_RANGE.0,
            FPS_RANGE.1
        )));
    }
    Ok(())
}

/// Frames at 0, 1/fps, … up to `duration` (inclusive within rounding).
fn frame_count(duration: f64, fps: f64) -> Result<usize> {
    let count = (duration * fps + 1e-6).floor() + 1.0;
    if !(count.is_finite() && count <= MAX_FRAMES as f64) {
        return Err(BodyError::Invalid(format!(
            "{duration:.1} s at {} fps is {} frames, more than the {MAX_FRAMES} a motion may have",
            compact(fps),
            compact(count)
        )));
    }
    Ok(count as usize)
}

/// The pose a fraction `t` of the way from `a` to `b`: scale, translation and shape
/// linearly, each joint's rotation by slerp.
pub fn interpolate(a: &BodyPose, b: &BodyPose, t: f64) -> BodyPose {
    let lerp = |x: f32, y: f32| (x as f64 + t * (y as f64 - x as f64)) as f32;
    let mut pose = BodyPose {
        scale: lerp(a.scale, b.scale),
        transl: [0, 1, 2].map(|k| lerp(a.transl[k], b.transl[k])),
        global_orient: [0.0; 3],
        body_pose: vec![0.0; BODY_POSE_LEN],
        betas: (0..a.betas.len().max(b.betas.len()))
            .map(|i| {
                let get = |v: &[f32]| v.get(i).copied().unwrap_or(0.0);
                lerp(get(&a.betas), get(&b.betas))
            })
            .collect(),
    };
    for joint in 0..NUM_JOINTS {
        let qa = axis_angle_to_quaternion(a.joint(joint).map(f64::from));
        let qb = axis_angle_to_quaternion(b.joint(joint).map(f64::from));
        set(&mut pose, joint, quaternion_to_axis_angle(slerp(qa, qb, t)));
    }
    pose
}

impl Motion {
    /// Reads a motion file by its extension: `.npz` as AMASS, `.json` as a sequence of
    /// pose records. `rest_pelvis` is the pelvis of the body the motion will drive, in
    /// its rest pose (AMASS rotates the body about it when turning Z-up into Y-up).
    pub fn load(path: &Path, rest_pelvis: [f64; 3]) -> Result<Motion> {
        match path.extension().and_then(|e| e.to_str()) {
            Some(e) if e.eq_ignore_ascii_case("npz") => Self::from_amass(path, rest_pelvis),
            Some(e) if e.eq_ignore_ascii_case("json") => Self::from_json_file(path),
            _ => Err(BodyError::File {
                path: path.to_path_buf(),
                message: "unknown motion file type (expected an AMASS .npz or a .json sequence, or one of walk, turn, wave)".into(),
            }),
        }
    }

    /// Seconds from the first frame to the last.
    pub fn duration(&self) -> f64 {
        (self.frames.len().saturating_sub(1)) as f64 / self.fps
    }

    /// An AMASS `.npz`: `poses` (N × 72 SMPL, 156 SMPL-H, 165 SMPL-X or 66 body-only),
    /// or `root_orient` + `pose_body` where `poses` is absent; `trans` (N × 3, zero when
    /// absent); `mocap_framerate` (or `mocap_frame_rate`). The first 22 joints are
    /// SMPL's in every layout; SMPL's two hand joints, which SMPL-H and SMPL-X replace
    /// by fingers, stay at rest. AMASS's world is Z up: each frame is turned by −90°
    /// about x into ours (Y up) about the world origin, which for the root means
    /// R′ = Q R and t′ = Q (j₀ + t) − j₀ with j₀ the rest pelvis. AMASS shapes (`betas`)
    /// are left out: they belong to SMPL-H, not to the body being animated.
    pub fn from_amass(path: &Path, rest_pelvis: [f64; 3]) -> Result<Motion> {
        let mut npz = NpzFile::open(path)?;
        let fps_key = ["mocap_framerate", "mocap_frame_rate"]
            .into_iter()
            .find(|k| npz.has(k))
            .ok_or_else(|| {
                BodyError::field(
                    path,
                    "mocap_framerate",
                    "missing key (nor mocap_frame_rate)",
                )
            })?;
        let fps_array = npz.read(fps_key)?;
        if fps_array.data.len() != 1 {
            return Err(BodyError::field(path, fps_key, "expected one number"));
        }
        let fps = fps_array.data[0];
        check_fps(fps, "the frame rate")
            .map_err(|e| BodyError::field(path, fps_key, e.to_string()))?;

        let has_poses = npz.has("poses");
        let frames_key = if has_poses { "poses" } else { "root_orient" };
        if let Some(&frames) = npz.shape(frames_key)?.as_deref().and_then(<[usize]>::first) {
            if frames > MAX_SOURCE_FRAMES {
                return Err(BodyError::field(
                    path,
                    frames_key,
                    format!(
                        "{frames} frames, more than the {MAX_SOURCE_FRAMES} a motion file may hold"
                    ),
                ));
            }
        }
        let (rotations, per_frame) = if has_poses {
            let poses = npz.read("poses")?;
            let width = matrix_width(&poses, path, "poses")?;
            let joints = match width {
                72 => 24,
                156 | 165 | 66 => 22,
                other => {
                    return Err(BodyError::field(
                        path,
                        "poses",
                        format!("{other} values per frame; expected 72 (SMPL), 156 (SMPL-H), 165 (SMPL-X) or 66"),
                    ))
                }
            };
            let frames = poses.shape[0];
            let mut rotations = vec![[0.0f64; 3]; frames * NUM_JOINTS];
            for f in 0..frames {
                for j in 0..joints {
                    let at = f * width + 3 * j;
                    rotations[f * NUM_JOINTS + j] =
                        [poses.data[at], poses.data[at + 1], poses.data[at + 2]];
                }
            }
            (rotations, frames)
        } else {
            let root = npz.read("root_orient").map_err(|_| {
                BodyError::field(path, "poses", "missing key (nor root_orient + pose_body)")
            })?;
            let body = npz.read("pose_body")?;
            if matrix_width(&root, path, "root_orient")? != 3 {
                return Err(BodyError::field(path, "root_orient", "expected N × 3"));
            }
            if matrix_width(&body, path, "pose_body")? != 63 {
                return Err(BodyError::field(
                    path,
                    "pose_body",
                    "expected N × 63 (21 joints)",
                ));
            }
            if body.shape[0] != root.shape[0] {
                return Err(BodyError::field(
                    path,
                    "pose_body",
                    "a different frame count from root_orient",
                ));
            }
            let frames = root.shape[0];
            let mut rotations = vec![[0.0f64; 3]; frames * NUM_JOINTS];
            for f in 0..frames {
                rotations[f * NUM_JOINTS] =
                    [root.data[3 * f], root.data[3 * f + 1], root.data[3 * f + 2]];
                for j in 0..21 {
                    let at = f * 63 + 3 * j;
                    rotations[f * NUM_JOINTS + 1 + j] =
                        [body.data[at], body.data[at + 1], body.data[at + 2]];
                }
            }
            (rotations, frames)
        };
        if per_frame == 0 {
            return Err(BodyError::field(path, "poses", "no frames"));
        }
        let trans = match npz.read_optional("trans")? {
            Some(t) => {
                if matrix_width(&t, path, "trans")? != 3 || t.shape[0] != per_frame {
                    return Err(BodyError::field(
                        path,
                        "trans",
                        format!("expected {per_frame} × 3 (one row per frame)"),
                    ));
                }
                t.data
            }
            None => vec![0.0; per_frame * 3],
        };
        // Q = R_x(−90°): Z up → Y up.
        let q_axis_angle = [-PI / 2.0, 0.0, 0.0];
        let q = axis_angle_to_matrix_f64(q_axis_angle);
        let apply = |v: [f64; 3]| [0, 1, 2].map(|i| (0..3).map(|k| q[i][k] * v[k]).sum::<f64>());
        let mut frames = Vec::with_capacity(per_frame);
        for f in 0..per_frame {
            // Checked as the file holds it (pose records' ranges), then turned Y up.
            let mut pose = BodyPose::default();
            for j in 0..NUM_JOINTS {
                set(&mut pose, j, rotations[f * NUM_JOINTS + j]);
            }
            let t = [trans[3 * f], trans[3 * f + 1], trans[3 * f + 2]];
            pose.transl = t.map(|v| v as f32);
            pose.check_ranges().map_err(|(field, message)| {
                let key = match field.as_str() {
                    "transl" => "trans",
                    _ if has_poses => "poses",
                    _ => "root_orient / pose_body",
                };
                BodyError::field(path, key, format!("frame {f}: {message}"))
            })?;
            set(
                &mut pose,
                0,
                compose_axis_angles(q_axis_angle, rotations[f * NUM_JOINTS]),
            );
            let moved = apply([0, 1, 2].map(|k| rest_pelvis[k] + t[k]));
            pose.transl = [0, 1, 2].map(|k| (moved[k] - rest_pelvis[k]) as f32);
            frames.push(pose);
        }
        Ok(Motion { fps, frames })
    }

    /// A JSON sequence: `{"fps": 30, "frames": [pose, …]}`, each pose a record with the
    /// fields of a pose file (`scale`, `transl`, `global_orient`, `body_pose`, `betas`).
    pub fn from_json_file(path: &Path) -> Result<Motion> {
        let value = read_json_file(path)?;
        let expected = "expected {\"fps\": N, \"frames\": [pose, …]}";
        let object = value.as_object().ok_or_else(|| BodyError::File {
            path: path.to_path_buf(),
            message: expected.into(),
        })?;
        let fps = object.get("fps").and_then(Value::as_f64).ok_or_else(|| {
            BodyError::field(path, "fps", format!("missing or not a number ({expected})"))
        })?;
        check_fps(fps, "fps").map_err(|e| BodyError::field(path, "fps", e.to_string()))?;
        let list = object
            .get("frames")
            .and_then(Value::as_array)
            .ok_or_else(|| {
                BodyError::field(
                    path,
                    "frames",
                    format!("missing or not a list ({expected})"),
                )
            })?;
        if list.is_empty() {
            return Err(BodyError::field(path, "frames", "no frames"));
        }
        if list.len() > MAX_FRAMES {
            return Err(BodyError::field(
                path,
                "frames",
                format!(
                    "{} frames, more than the {MAX_FRAMES} a motion may have",
                    list.len()
                ),
            ));
        }
        let frames = list
            .iter()
            .enumerate()
            .map(|(i, v)| {
                // Pose records are range-checked as they are read.
                BodyPose::from_json(v, path).map_err(|e| frame_error(path, i, e))
            })
            .collect::<Result<_>>()?;
        Ok(Motion { fps, frames })
    }

    pub fn to_json(&self) -> Value {
        serde_json::json!({
            "fps": self.fps,
            "frames": self.frames.iter().map(BodyPose::to_json).collect::<Vec<_>>(),
        })
    }

    /// The same motion at `fps`: frames at 0, 1/fps, … within its duration, each blended
    /// from the two source frames around it ([`interpolate`]).
    pub fn resampled(&self, fps: f64) -> Result<Motion> {
        check_fps(fps, "--fps")?;
        let count = frame_count(self.duration(), fps)?;
        let last = self.frames.len() - 1;
        let frames = (0..count)
            .map(|k| {
                let source = k as f64 * self.fps / fps;
                let i = (source.floor() as usize).min(last);
                let t = source - i as f64;
                if i == last || t < 1e-9 {
                    self.frames[i].clone()
                } else {
                    interpolate(&self.frames[i], &self.frames[i + 1], t)
                }
            })
            .collect();
        Ok(Motion { fps, frames })
    }
}

fn matrix_width(array: &Array, path: &Path, name: &str) -> Result<usize> {
    match array.shape.as_slice() {
        [_, width] => Ok(*width),
        other => Err(BodyError::field(
            path,
            name,
            format!("shape {other:?}; expected frames × values"),
        )),
    }
}

fn frame_error(path: &Path, index: usize, error: BodyError) -> BodyError {
    match error {
        BodyError::Field { field, message, .. } => {
            BodyError::field(path, format!("frames[{index}].{field}"), message)
        }
        other => BodyError::field(path, format!("frames[{index}]"), other.to_string()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::skeleton::joint_index;
    use crate::testing::{symmetric_model, write_model_npz};
    use crate::{BodyModel, BodyParams};
    use npyz::WriterBuilder;
    use tch::{Device, Kind};

    /// Posed joints (frames, 24, 3) of a motion on a small symmetric test body.
    fn posed_joints(motion: &Motion) -> Vec<Vec<[f64; 3]>> {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("body.npz");
        write_model_npz(&path, &symmetric_model(3, 60, 4)).unwrap();
        let model = BodyModel::load(&path)
            .unwrap()
            .to(Device::Cpu, Kind::Double);
        let params = BodyParams::from_poses(&motion.frames, 4, Device::Cpu, Kind::Double);
        let joints = model.forward(&params).joints;
        let n = motion.frames.len() as i64;
        (0..n)
            .map(|f| {
                (0..24)
                    .map(|j| [0, 1, 2].map(|k| joints.double_value(&[f, j, k])))
                    .collect()
            })
            .collect()
    }

    fn joint(name: &str) -> usize {
        joint_index(name).unwrap()
    }

    #[test]
    fn the_walk_alternates_its_feet_and_moves_forward() {
        let motion = BuiltinMotion::Walk.motion(20.0).unwrap();
        assert_eq!(motion.frames.len(), 45); // 2.2 s at 20 fps, both ends
        let joints = posed_joints(&motion);
        let lead: Vec<f64> = joints
            .iter()
            .map(|j| j[joint("left_ankle")][2] - j[joint("right_ankle")][2])
            .collect();
        // A quarter stride in, the left foot leads; three quarters in, the right.
        let quarter = (WALK_PERIOD * 20.0 / 4.0).round() as usize;
        assert!(lead[quarter] > 0.05, "{}", lead[quarter]);
        assert!(lead[3 * quarter] < -0.05, "{}", lead[3 * quarter]);
        // The left arm swings back as the left leg swings forward.
        let arm =
            joints[quarter][joint("left_wrist")][2] - joints[quarter][joint("left_shoulder")][2];
        assert!(arm < 0.0, "{arm}");
        // Two strides forward along +Z.
        let travelled = joints.last().unwrap()[0][2] - joints[0][0][2];
        assert!((travelled - 2.0 * WALK_STRIDE).abs() < 1e-3, "{travelled}");
    }

    #[test]
    fn the_wave_keeps_the_right_hand_above_the_head_and_moves_it() {
        let joints = posed_joints(&BuiltinMotion::Wave.motion(15.0).unwrap());
        let xs: Vec<f64> = joints.iter().map(|j| j[joint("right_wrist")][0]).collect();
        for j in &joints {
            assert!(j[joint("right_wrist")][1] > j[joint("head")][1]);
            assert!(j[joint("left_wrist")][1] < j[joint("left_shoulder")][1]);
        }
        let spread = xs.iter().cloned().fold(f64::MIN, f64::max)
            - xs.iter().cloned().fold(f64::MAX, f64::min);
        assert!(spread > 0.05, "the hand moves side to side: {spread}");
    }

    #[test]
    fn the_turn_faces_back_half_way() {
        let motion = BuiltinMotion::Turn.motion(10.0).unwrap();
        let joints = posed_joints(&motion);
        let mid = &joints[15];
        // Turned 180° about y: the left hip, at +x at rest, is at −x.
        let rest_x = joints[0][joint("left_hip")][0] - joints[0][0][0];
        let mid_x = mid[joint("left_hip")][0] - mid[0][0];
        assert!(
            rest_x > 0.0 && (mid_x + rest_x).abs() < 1e-6,
            "{rest_x} {mid_x}"
        );
    }

    #[test]
    fn resampling_keeps_the_frames_it_lands_on_and_slerps_between() {
        let motion = BuiltinMotion::Turn.motion(10.0).unwrap();
        let same = motion.resampled(10.0).unwrap();
        assert_eq!(same, motion);
        let half = motion.resampled(5.0).unwrap();
        assert_eq!(half.frames.len(), 16);
        for (k, f) in half.frames.iter().enumerate() {
            assert_eq!(f, &motion.frames[2 * k]);
        }
        // At 20 fps the new frames are halfway: the yaw is the mean of its neighbours'.
        let double = motion.resampled(20.0).unwrap();
        assert_eq!(double.frames.len(), 61);
        let yaw = |p: &BodyPose| p.global_orient[1] as f64;
        let expected = 0.5 * (yaw(&motion.frames[3]) + yaw(&motion.frames[4]));
        assert!((yaw(&double.frames[7]) - expected).abs() < 1e-6);
        assert!(motion.resampled(0.0).is_err());
        assert!(motion.resampled(f64::NAN).is_err());
        // 20 s at 1000 fps is past the frame cap.
        let long = Motion {
            fps: 0.1,
            frames: vec![BodyPose::default(); 3],
        };
        assert!(long.resampled(1000.0).is_err());
    }

    fn write_npz(path: &Path, arrays: &[(&str, Vec<u64>, Vec<f64>)]) {
        let mut npz = npyz::npz::NpzWriter::create(path).unwrap();
        for (name, shape, data) in arrays {
            let mut w = npz
                .array::<f64>(name, Default::default())
                .unwrap()
                .default_dtype()
                .shape(shape)
                .begin_nd()
                .unwrap();
            w.extend(data.iter().copied()).unwrap();
            w.finish().unwrap();
        }
    }

    #[test]
    fn amass_layouts_reduce_to_smpl_joints_and_turn_z_up_into_y_up() {
        let dir = tempfile::tempdir().unwrap();
        let frames = 3usize;
        // SMPL-H: 52 joints. Joint j of frame f holds (f, j, 0) / 100; fingers 99.
        let mut poses = vec![0.0; frames * 156];
        for f in 0..frames {
            for j in 0..52 {
                poses[f * 156 + 3 * j] = if j < 22 {
                    (f * 10 + j) as f64 / 100.0
                } else {
                    0.99
                };
            }
        }
        let trans: Vec<f64> = (0..frames)
            .flat_map(|f| [0.1, 0.2 * f as f64, 0.9])
            .collect();
        let path = dir.path().join("walk_poses.npz");
        write_npz(
            &path,
            &[
                ("poses", vec![frames as u64, 156], poses),
                ("trans", vec![frames as u64, 3], trans),
                ("mocap_framerate", vec![], vec![120.0]),
            ],
        );
        let pelvis = [0.0, 0.9, 0.05];
        let motion = Motion::load(&path, pelvis).unwrap();
        assert_eq!(motion.fps, 120.0);
        assert_eq!(motion.frames.len(), 3);
        let f1 = &motion.frames[1];
        assert!((f1.joint(5)[0] - 0.15).abs() < 1e-6);
        assert_eq!(f1.joint(22), [0.0; 3], "SMPL's hand joints stay at rest");
        assert_eq!(f1.joint(23), [0.0; 3]);
        // The root: the Z-up frame's own rotation followed by −90° about x.
        let root = f1.global_orient.map(f64::from);
        let expected = compose_axis_angles([-PI / 2.0, 0.0, 0.0], [0.10, 0.0, 0.0]);
        for k in 0..3 {
            assert!(
                (root[k] - expected[k]).abs() < 1e-6,
                "{root:?} vs {expected:?}"
            );
        }
        // Z-up (x, y, z) is Y-up (x, z, −y): the pelvis at j₀ + t lands at Q(j₀ + t).
        let world = [pelvis[0] + 0.1, pelvis[1] + 0.2, pelvis[2] + 0.9];
        let moved = [world[0], world[2], -world[1]];
        for k in 0..3 {
            assert!((f1.transl[k] as f64 - (moved[k] - pelvis[k])).abs() < 1e-6);
        }
        // A bad layout, a missing frame rate and a huge rotation name their field.
        let bad = dir.path().join("bad.npz");
        write_npz(
            &bad,
            &[
                ("poses", vec![1, 70], vec![0.0; 70]),
                ("mocap_framerate", vec![], vec![30.0]),
            ],
        );
        let e = Motion::load(&bad, pelvis).unwrap_err().to_string();
        assert!(
            e.contains("bad.npz") && e.contains("`poses`") && e.contains("70"),
            "{e}"
        );
        write_npz(&bad, &[("poses", vec![1, 72], vec![0.0; 72])]);
        let e = Motion::load(&bad, pelvis).unwrap_err().to_string();
        assert!(e.contains("mocap_framerate"), "{e}");
        let mut huge = vec![0.0; 72];
        huge[7] = 1e9;
        write_npz(
            &bad,
            &[
                ("poses", vec![1, 72], huge),
                ("mocap_framerate", vec![], vec![30.0]),
            ],
        );
        let e = Motion::load(&bad, pelvis).unwrap_err().to_string();
        assert!(e.contains("joint 2") && e.contains("frame 0"), "{e}");
    }

    #[test]
    fn json_sequences_round_trip_and_name_the_bad_frame() {
        let dir = tempfile::tempdir().unwrap();
        let motion = BuiltinMotion::Wave.motion(5.0).unwrap();
        let path = dir.path().join("wave.json");
        std::fs::write(&path, motion.to_json().to_string()).unwrap();
        let back = Motion::load(&path, [0.0; 3]).unwrap();
        assert_eq!(back.fps, 5.0);
        assert_eq!(back.frames.len(), motion.frames.len());
        for (a, b) in back.frames.iter().zip(&motion.frames) {
            for (x, y) in a.to_vector().iter().zip(b.to_vector()) {
                assert!((x - y).abs() < 1e-6);
            }
        }
        std::fs::write(
            &path,
            r#"{"fps": 30, "frames": [{}, {"body_pose": [1, 2]}]}"#,
        )
        .unwrap();
        let e = Motion::load(&path, [0.0; 3]).unwrap_err().to_string();
        assert!(e.contains("frames[1].body_pose"), "{e}");
        std::fs::write(&path, r#"{"fps": -1, "frames": [{}]}"#).unwrap();
        let e = Motion::load(&path, [0.0; 3]).unwrap_err().to_string();
        assert!(e.contains("`fps`"), "{e}");
        let e = Motion::load(&dir.path().join("x.bvh"), [0.0; 3])
            .unwrap_err()
            .to_string();
        assert!(e.contains("x.bvh") && e.contains("walk, turn, wave"), "{e}");
    }
}
