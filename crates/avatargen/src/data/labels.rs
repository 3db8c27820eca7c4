//! Labels: the pure layer between `dataset.json` floats and typed camera + body labels.
//!
//! `dataset.json` is EG3D's: `{"labels": [["images/00000000.png", [floats]], ...]}`.
//! Two float layouts are read (`docs/architecture.md`, labels):
//!
//! | layout | floats | order |
//! |---|---|---|
//! | AG3D (written) | 111 | camera 25, scale 1, transl 3, global_orient 3, body_pose 69, betas 10 |
//! | GETAvatar (read) | 107 | camera 25, global_orient 3, body_pose 69, betas 10 (scale 1, transl 0) |
//!
//! The camera is 16 floats of the row-major cam-to-world matrix (OpenCV axes) and 9 of
//! the intrinsics normalised by the image size (see `avatargen_geometry::camera`).
//! Python writes NaN and Infinity as bare words, which is not JSON; they are accepted
//! here so that the error names the entry and field instead of a byte offset.

use super::error::{DataError, EntryError, Problem};
use crate::io::atomic::write_atomic;
use avatargen_body::pose::{BODY_POSE_LEN, BODY_VECTOR_LEN, LABEL_BETAS};
use avatargen_body::skeleton::JOINT_NAMES;
use avatargen_body::BodyPose;
use avatargen_geometry::camera::{Camera, LABEL_LEN as CAMERA_LEN};
use avatargen_geometry::number::compact;
use serde_json::Value;
use std::borrow::Cow;
use std::path::Path;

/// Floats in an AG3D label (the layout written).
pub const AG3D_LABEL_LEN: usize = CAMERA_LEN + BODY_VECTOR_LEN;
/// Floats in a GETAvatar label (no scale, no translation).
pub const GETAVATAR_LABEL_LEN: usize = CAMERA_LEN + 3 + BODY_POSE_LEN + LABEL_BETAS;

/// One image's label: camera and body.
#[derive(Debug, Clone, PartialEq)]
pub struct Label {
    /// The 25-float camera label (validated: rigid cam-to-world, valid intrinsics).
    pub camera: [f32; CAMERA_LEN],
    /// Scale, translation, pose and 10 shape coefficients.
    pub body: BodyPose,
}

impl Label {
    /// A label from a camera and a body (betas are padded or truncated to 10).
    pub fn new(camera: &Camera, body: BodyPose) -> Label {
        let body = BodyPose::from_vector(&body.to_vector()).expect("to_vector has 86 floats");
        Label {
            camera: camera.to_label(),
            body,
        }
    }

    /// Parses and validates the floats of one `dataset.json` entry (111 or 107 floats).
    /// The error names `entry` and the offending field.
    pub fn from_floats(values: &[f32], entry: &str) -> Result<Label, EntryError> {
        let fail = |problem| EntryError::new(entry, problem);
        let layout = match values.len() {
            AG3D_LABEL_LEN | GETAVATAR_LABEL_LEN => values.len(),
            n => return Err(fail(Problem::LabelLength(n))),
        };
        if let Some(i) = values.iter().position(|v| !v.is_finite()) {
            return Err(fail(Problem::NonFinite {
                field: field_name(layout, i),
                value: values[i],
            }));
        }
        let mut camera = [0.0f32; CAMERA_LEN];
        camera.copy_from_slice(&values[..CAMERA_LEN]);
        Camera::from_label(&camera).map_err(|e| fail(Problem::Camera(e.to_string())))?;
        let body = &values[CAMERA_LEN..];
        let body = if layout == AG3D_LABEL_LEN {
            BodyPose::from_vector(body).map_err(|e| fail(Problem::Malformed(e.to_string())))?
        } else {
            let mut v = Vec::with_capacity(BODY_VECTOR_LEN);
            v.push(1.0);
            v.extend_from_slice(&[0.0; 3]);
            v.extend_from_slice(body);
            BodyPose::from_vector(&v).map_err(|e| fail(Problem::Malformed(e.to_string())))?
        };
        if body.scale <= 0.0 {
            return Err(fail(Problem::Scale(body.scale)));
        }
        body.check_ranges()
            .map_err(|(field, message)| fail(Problem::OutOfRange { field, message }))?;
        check_camera_ranges(&camera).map_err(|(field, message)| {
            fail(Problem::OutOfRange {
                field: field.into(),
                message,
            })
        })?;
        Ok(Label { camera, body })
    }

    /// The 111 floats of the AG3D layout.
    pub fn to_floats(&self) -> Vec<f32> {
        let mut v = Vec::with_capacity(AG3D_LABEL_LEN);
        v.extend_from_slice(&self.camera);
        v.extend(self.body.to_vector());
        v
    }

    /// The camera (valid by construction).
    pub fn camera(&self) -> Camera {
        let mut cam_to_world = [[0.0f32; 4]; 4];
        let mut intrinsics = [[0.0f32; 3]; 3];
        for (r, row) in cam_to_world.iter_mut().enumerate() {
            row.copy_from_slice(&self.camera[4 * r..4 * r + 4]);
        }
        for (r, row) in intrinsics.iter_mut().enumerate() {
            row.copy_from_slice(&self.camera[16 + 3 * r..16 + 3 * r + 3]);
        }
        Camera {
            cam_to_world,
            intrinsics,
        }
    }

    /// The 86-float conditioning vector p (scale, transl, global_orient, body_pose, betas).
    pub fn body_vector(&self) -> Vec<f32> {
        self.body.to_vector()
    }
}

/// The camera's position within ±1000 m (as body translations) and its normalised
/// intrinsics within sensible bounds: focal lengths fx/W, fy/H at most 1000 (a field of
/// view of a few hundredths of a degree), principal point and skew within ±100 image
/// sizes. Larger finite values pass the rigid-transform check but make rays miss
/// everything or overflow.
fn check_camera_ranges(camera: &[f32; CAMERA_LEN]) -> Result<(), (&'static str, String)> {
    for (i, name) in [
        (3, "camera position x"),
        (7, "camera position y"),
        (11, "camera position z"),
    ] {
        if camera[i].abs() > 1000.0 {
            return Err((name, format!("{} m is outside ±1000 m", compact(camera[i]))));
        }
    }
    for (i, name) in [(16, "camera fx/W"), (20, "camera fy/H")] {
        if camera[i] > 1000.0 {
            return Err((name, format!("{} is above 1000", compact(camera[i]))));
        }
    }
    for (i, name) in [
        (17, "camera skew"),
        (18, "camera cx/W"),
        (21, "camera cy/H"),
    ] {
        if camera[i].abs() > 100.0 {
            return Err((name, format!("{} is outside ±100", compact(camera[i]))));
        }
    }
    Ok(())
}

/// Human name of float `index` in a label of `layout` floats (111 or 107), for errors.
pub fn field_name(layout: usize, index: usize) -> String {
    if index < 16 {
        return format!(
            "camera cam_to_world[{}][{}] (float {index})",
            index / 4,
            index % 4
        );
    }
    if index < CAMERA_LEN {
        let k = index - 16;
        return format!("camera intrinsics[{}][{}] (float {index})", k / 3, k % 3);
    }
    let mut k = index - CAMERA_LEN;
    if layout == AG3D_LABEL_LEN {
        if k == 0 {
            return format!("scale (float {index})");
        }
        if k < 4 {
            return format!("transl[{}] (float {index})", k - 1);
        }
        k -= 4;
    }
    if k < 3 {
        return format!("global_orient[{k}] (float {index})");
    }
    k -= 3;
    if k < BODY_POSE_LEN {
        return format!(
            "body_pose[{k}] ({} axis {}, float {index})",
            JOINT_NAMES[k / 3 + 1],
            ["x", "y", "z"][k % 3]
        );
    }
    format!("betas[{}] (float {index})", k - BODY_POSE_LEN)
}

/// One entry of `dataset.json` as read: its name and floats, or what is wrong with its
/// shape (not a pair, not numbers). Floats are checked by [`Label::from_floats`].
#[derive(Debug, Clone, PartialEq)]
pub struct RawEntry {
    pub name: String,
    pub floats: Result<Vec<f32>, Problem>,
}

/// Parses the text of a `dataset.json`; `path` names it in errors.
pub fn parse_dataset_json(text: &str, path: &Path) -> Result<Vec<RawEntry>, DataError> {
    let text = quote_non_finite(text);
    let root: Value = serde_json::from_str(&text)
        .map_err(|e| DataError::file(path, format!("not valid JSON: {e}")))?;
    let labels = root
        .as_object()
        .ok_or_else(|| DataError::file(path, "expected an object {\"labels\": [...]}"))?
        .get("labels")
        .ok_or_else(|| DataError::file(path, "has no \"labels\" field"))?;
    let items = match labels {
        Value::Array(items) => items,
        Value::Null => {
            return Err(DataError::file(
                path,
                "\"labels\" is null (an unconditional EG3D dataset); avatargen needs a camera \
                 and body label per image",
            ))
        }
        _ => {
            return Err(DataError::file(
                path,
                "\"labels\" must be a list of [file, [floats]]",
            ))
        }
    };
    Ok(items
        .iter()
        .enumerate()
        .map(|(i, item)| raw_entry(i, item))
        .collect())
}

fn raw_entry(index: usize, item: &Value) -> RawEntry {
    let unnamed = || format!("#{index}");
    let pair = item
        .as_array()
        .and_then(|a| <&[Value; 2]>::try_from(a.as_slice()).ok());
    let Some([name, floats]) = pair else {
        return RawEntry {
            name: unnamed(),
            floats: Err(Problem::Malformed(format!(
                "entry {index} is not a pair [file, [floats]]"
            ))),
        };
    };
    let Some(name) = name.as_str() else {
        return RawEntry {
            name: unnamed(),
            floats: Err(Problem::Malformed(format!(
                "entry {index}: the file name {name} is not a string"
            ))),
        };
    };
    let floats = match floats {
        Value::Array(values) => values.iter().enumerate().map(float).collect(),
        other => Err(Problem::Malformed(format!(
            "the label {other} is not a list of floats"
        ))),
    };
    RawEntry {
        name: name.to_string(),
        floats,
    }
}

fn float((i, v): (usize, &Value)) -> Result<f32, Problem> {
    match v {
        // f64 values beyond f32's range become infinite and are reported as such.
        Value::Number(n) => n
            .as_f64()
            .map(|x| x as f32)
            .ok_or_else(|| Problem::Malformed(format!("float {i} ({n}) is not a number"))),
        Value::String(s) if s == NAN_TOKEN => Ok(f32::NAN),
        Value::String(s) if s == INF_TOKEN => Ok(f32::INFINITY),
        Value::String(s) if s == NEG_INF_TOKEN => Ok(f32::NEG_INFINITY),
        Value::Null => Ok(f32::NAN),
        other => Err(Problem::Malformed(format!(
            "float {i} is {other}, not a number"
        ))),
    }
}

const NAN_TOKEN: &str = "\u{0}NaN";
const INF_TOKEN: &str = "\u{0}Infinity";
const NEG_INF_TOKEN: &str = "\u{0}-Infinity";

/// Rewrites the bare words `NaN`, `Infinity` and `-Infinity` that Python's `json` writes
/// (outside strings) as marked strings, so that the parser reads them and validation can
/// name the entry. The marker (a NUL character) cannot occur in a real file name.
fn quote_non_finite(text: &str) -> Cow<'_, str> {
    if !text.contains("NaN") && !text.contains("Infinity") {
        return Cow::Borrowed(text);
    }
    let mut out = String::with_capacity(text.len() + 64);
    let mut in_string = false;
    let mut escaped = false;
    let mut rest = text;
    while let Some(c) = rest.chars().next() {
        if in_string {
            out.push(c);
            if escaped {
                escaped = false;
            } else if c == '\\' {
                escaped = true;
            } else if c == '"' {
                in_string = false;
            }
            rest = &rest[c.len_utf8()..];
            continue;
        }
        if c == '"' {
            in_string = true;
        }
        let token = [
            ("-Infinity", NEG_INF_TOKEN),
            ("Infinity", INF_TOKEN),
            ("NaN", NAN_TOKEN),
        ]
        .into_iter()
        .find(|(word, _)| rest.starts_with(word));
        if let Some((word, marked)) = token {
            out.push('"');
            out.push_str(&marked.replace('\u{0}', "\\u0000"));
            out.push('"');
            rest = &rest[word.len()..];
        } else {
            out.push(c);
            rest = &rest[c.len_utf8()..];
        }
    }
    Cow::Owned(out)
}

/// Writes `dataset.json` atomically with the AG3D layout, in the order given.
pub fn write_dataset_json(path: &Path, entries: &[(String, Label)]) -> anyhow::Result<()> {
    let labels: Vec<Value> = entries
        .iter()
        .map(|(name, label)| serde_json::json!([name, label.to_floats()]))
        .collect();
    let text = serde_json::to_string(&serde_json::json!({ "labels": labels }))?;
    write_atomic(path, text.as_bytes())
}

/// Reads and validates a `dataset.json` file strictly: the first bad entry is an error.
pub fn read_dataset_json(path: &Path) -> Result<Vec<(String, Label)>, DataError> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| DataError::file(path, format!("cannot read: {e}")))?;
    let mut errors = Vec::new();
    let mut out = Vec::new();
    for raw in parse_dataset_json(&text, path)? {
        let label = raw
            .floats
            .map_err(|p| EntryError::new(&raw.name, p))
            .and_then(|f| Label::from_floats(&f, &raw.name));
        match label {
            Ok(label) => out.push((raw.name, label)),
            Err(e) => errors.push(e),
        }
    }
    if errors.is_empty() {
        Ok(out)
    } else {
        Err(DataError::BadEntries {
            dataset: path.to_path_buf(),
            errors,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn field_names_follow_both_layouts() {
        assert!(field_name(111, 3).contains("cam_to_world[0][3]"));
        assert!(field_name(111, 16).contains("intrinsics[0][0]"));
        assert!(field_name(111, 25).starts_with("scale"));
        assert!(field_name(111, 29).starts_with("global_orient[0]"));
        assert!(field_name(111, 32).contains("left_hip axis x"));
        assert!(field_name(111, 110).starts_with("betas[9]"));
        assert!(field_name(107, 25).starts_with("global_orient[0]"));
        assert!(field_name(107, 106).starts_with("betas[9]"));
    }

    #[test]
    fn bare_non_finite_words_are_read_outside_strings_only() {
        let text = r#"{"labels": [["NaN.png", [1, NaN, -Infinity, Infinity]]]}"#;
        let entries = parse_dataset_json(text, Path::new("d.json")).unwrap();
        assert_eq!(entries[0].name, "NaN.png");
        let f = entries[0].floats.clone().unwrap();
        assert!(f[1].is_nan() && f[2] == f32::NEG_INFINITY && f[3] == f32::INFINITY);
    }
}
