//! PARE (github.com/mkocabas/PARE), `scripts/demo.py`.
//!
//! - `--mode folder` writes `pare_results/<image stem>.pkl` per image (joblib): a dict
//!   of arrays with one row per detected person: `pred_cam` (N, 3) the weak-perspective
//!   crop camera (s, tx, ty), `pred_pose` (N, 24, 3, 3) rotation matrices (root first),
//!   `pred_shape` (N, 10) betas, `bboxes` (N, 4) the detector's box (cx, cy, w, h) in
//!   original pixels (also `pred_cam_t`, `smpl_vertices`, `smpl_joints2d`, … unused).
//! - `--mode video` writes one `pare_output.pkl`: a dict track id → dict with `pred_cam`,
//!   `pose` (n, 24, 3, 3) or (n, 72), `betas`, `bboxes` and `frame_ids` (indices into
//!   the sorted extracted frames, which `--images` must hold).
//!
//! PARE's camera (`pare/utils/geometry.py`, `convert_weak_perspective_to_perspective`,
//! and `demo_utils.py`, `convert_crop_coords_to_orig_img`): SMPL's joints X (no
//! translation of their own) are seen at `X + (tx, ty, 2 f / (224 s))` with f = 5000 px
//! on the 224 px crop, principal point at the crop centre; the crop is the square of
//! side `bboxes[2]` centred on (cx, cy). In the original image that is focal
//! `5000 · side / 224` and principal point (cx, cy).

use super::pickle::{read_pickle_file, Value};
use super::{finite, keys, rotations, split_pose, Fields, Found, Images, Person};
use crate::labelling::camera_space::PixelCamera;
use anyhow::{bail, Context, Result};
use std::path::Path;

/// PARE's focal length in crop pixels (`DATASET.FOCAL_LENGTH`).
pub const FOCAL: f64 = 5000.0;
/// PARE's crop side in pixels (`DATASET.IMG_RES`).
pub const CROP: f64 = 224.0;

/// Reads a `pare_results/` folder, one of its `.pkl` files, or a video's
/// `pare_output.pkl`.
pub fn read(from: &Path, images: &Images) -> Result<Vec<Found>> {
    if from.is_dir() {
        let mut files: Vec<_> = std::fs::read_dir(from)
            .with_context(|| format!("cannot list {}", from.display()))?
            .flatten()
            .map(|e| e.path())
            .filter(|p| p.extension().is_some_and(|e| e.eq_ignore_ascii_case("pkl")))
            .collect();
        files.sort();
        if files.is_empty() {
            bail!(
                "{}: no .pkl files (PARE's pare_results folder)",
                from.display()
            );
        }
        let mut out = Vec::new();
        for f in files {
            let value = read_pickle_file(&f)?;
            out.push(per_image(&f, &value, images)?);
        }
        return Ok(out);
    }
    let value = read_pickle_file(from)?;
    if value.get("pred_cam").is_some() {
        return Ok(vec![per_image(from, &value, images)?]);
    }
    video(from, &value, images)
}

fn per_image(file: &Path, value: &Value, images: &Images) -> Result<Found> {
    let stem = file
        .file_stem()
        .map(|s| s.to_string_lossy().to_string())
        .unwrap_or_default();
    let Some(image) = images.by_stem(&stem) else {
        return Ok(Found {
            image: stem.clone(),
            people: Err(format!("no image {stem}.png/.jpg in --images")),
        });
    };
    let fields = Fields { file, value };
    for key in ["pred_cam", "pred_pose", "pred_shape", "bboxes"] {
        fields.numbers(key)?;
    }
    let (shape, _) = fields.numbers("pred_cam")?;
    let n = shape.first().copied().unwrap_or(0);
    let people = match images.size(&image) {
        Err(e) => Err(e),
        Ok(size) => (0..n)
            .map(|i| person(&fields, i, "pred_pose", "pred_shape", size))
            .collect::<Result<Vec<_>>>()
            .map_err(|e| format!("{e:#}")),
    };
    Ok(Found { image, people })
}

fn video(file: &Path, value: &Value, images: &Images) -> Result<Vec<Found>> {
    let Value::Dict(tracks) = value else {
        bail!(
            "{}: neither PARE's per-image output (key \"pred_cam\") nor its video output \
             (track id -> dict); it is {}",
            file.display(),
            value.kind()
        );
    };
    let frames = images.sorted();
    let mut out = Vec::new();
    for (id, track) in tracks {
        let fields = Fields { file, value: track };
        if track.get("frame_ids").is_none() {
            bail!(
                "{}: track {id:?} has no key \"frame_ids\" (keys: {})",
                file.display(),
                keys(track)
            );
        }
        for key in ["pred_cam", "pose", "betas", "bboxes"] {
            fields.numbers(key)?;
        }
        let (_, frame_ids) = fields.numbers("frame_ids")?;
        for (j, &f) in frame_ids.iter().enumerate() {
            let Some(image) = frames.get(f as usize).cloned() else {
                out.push(Found {
                    image: format!("frame {f}"),
                    people: Err(format!(
                        "frame {f} is not in --images (it holds {} frames)",
                        frames.len()
                    )),
                });
                continue;
            };
            let people = images.size(&image).and_then(|size| {
                person(&fields, j, "pose", "betas", size)
                    .map(|p| vec![p])
                    .map_err(|e| format!("{e:#}"))
            });
            out.push(Found { image, people });
        }
    }
    Ok(out)
}

fn person(
    fields: &Fields,
    i: usize,
    pose_key: &str,
    shape_key: &str,
    (width, height): (usize, usize),
) -> Result<Person> {
    let file = fields.file;
    let [s, tx, ty] = finite::<3>(&fields.row("pred_cam", i)?, file, "pred_cam")?;
    if s <= 0.0 {
        bail!("{}: pred_cam scale {s} is not positive", file.display());
    }
    let pose = rotations(&fields.row(pose_key, i)?, 24, pose_key)
        .map_err(|e| anyhow::anyhow!("{}: {e}", file.display()))?;
    let betas: Vec<f32> = fields
        .row(shape_key, i)?
        .iter()
        .map(|&b| b as f32)
        .collect();
    let bbox = fields.row("bboxes", i)?;
    if bbox.len() < 3 || bbox.iter().any(|v| !v.is_finite()) || bbox[2] <= 0.0 {
        bail!(
            "{}: bboxes row {i} is not (cx, cy, w, h) with a positive size",
            file.display()
        );
    }
    let (cx, cy, side) = (bbox[0], bbox[1], bbox[2]);
    let (global_orient, body_pose) = split_pose(&pose);
    let f = FOCAL * side / CROP;
    Ok(Person {
        global_orient,
        body_pose,
        betas,
        transl: [tx, ty, 2.0 * FOCAL / (CROP * s)],
        camera: PixelCamera {
            fx: f,
            fy: f,
            cx,
            cy,
            width,
            height,
        },
        extent: side,
    })
}
