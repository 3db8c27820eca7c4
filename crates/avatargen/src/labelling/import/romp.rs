//! ROMP (github.com/Arthur151/ROMP, the `romp` pip package, `simple_romp`).
//!
//! `romp --mode image|video -o OUT` saves `np.savez(<stem>.npz, results=outputs)` per
//! image (`romp/utils.py`, `ResultSaver`): one object array holding a pickled dict with
//! one row per person: `cam` (N, 3) the weak-perspective camera (s, tx, ty) of the
//! whole image padded to a square and resized to 512², `smpl_thetas` (N, 72)
//! axis-angles (or `global_orient` (N, 3) and `body_pose` (N, 69)), `smpl_betas`
//! (N, 10), and `cam_trans` (N, 3), ROMP's own perspective translation: a PnP fit of
//! the weak-perspective joints with focal 443.4 px (a 60° field of view) on the 512²
//! input, principal point at its centre (`romp/post_parser.py`,
//! `convert_cam_to_3d_trans2`). Video mode also writes `video_results.npz` whose
//! `results` maps each frame's file name to such a dict; both are read.
//!
//! The padded square of side P = max(W, H) has the image at (left, top) =
//! ((P − W) // 2, (P − H) // 2) (`romp/utils.py`, `padding_image`), so in the original
//! image the camera has focal `443.4 · P / 512` and principal point
//! (P/2 − left, P/2 − top). Without `cam_trans` the translation is taken from `cam`
//! with the same focal: `(tx / s, ty / s, (443.4 / 256) / s)`. ROMP's `--root_align`
//! (off by default) would change the translation convention and is not detected.

use super::pickle::{npz_keys, read_npz_entry, ArrayData, NdArray, Value};
use super::{finite, rotations, split_pose, Fields, Found, Images, Person};
use crate::labelling::camera_space::PixelCamera;
use anyhow::{bail, Context, Result};
use std::path::Path;

/// ROMP's focal length on its 512² input.
pub const FOCAL: f64 = 443.4;
/// ROMP's input side.
pub const INPUT: f64 = 512.0;

/// Reads a folder of per-image `.npz`, one of them, or `video_results.npz`.
pub fn read(from: &Path, images: &Images) -> Result<Vec<Found>> {
    let files: Vec<_> = if from.is_dir() {
        let mut files: Vec<_> = std::fs::read_dir(from)
            .with_context(|| format!("cannot list {}", from.display()))?
            .flatten()
            .map(|e| e.path())
            .filter(|p| p.extension().is_some_and(|e| e.eq_ignore_ascii_case("npz")))
            .filter(|p| p.file_name().is_some_and(|n| n != "video_results.npz"))
            .collect();
        files.sort();
        if files.is_empty() {
            bail!("{}: no .npz files (ROMP's output folder)", from.display());
        }
        files
    } else {
        vec![from.to_path_buf()]
    };
    let mut out = Vec::new();
    for file in files {
        let results = read_npz_entry(&file, "results")?.with_context(|| {
            format!(
                "{}: key \"results\" is missing (keys: {})",
                file.display(),
                npz_keys(&file).unwrap_or_default().join(", ")
            )
        })?;
        let results = unwrap_scalar(results);
        if results.get("cam").is_some() || !is_frame_map(&results) {
            let stem = file
                .file_stem()
                .map(|s| s.to_string_lossy().to_string())
                .unwrap_or_default();
            out.push(frame(&file, &stem, &results, images)?);
        } else if let Value::Dict(frames) = &results {
            for (name, value) in frames {
                let Value::Str(name) = name else { continue };
                let stem = Path::new(name)
                    .file_stem()
                    .map(|s| s.to_string_lossy().to_string())
                    .unwrap_or_default();
                out.push(frame(&file, &stem, &unwrap_scalar(value.clone()), images)?);
            }
        }
    }
    Ok(out)
}

/// `np.load(...)['results']` is a 0-d object array; its item is the dict.
fn unwrap_scalar(v: Value) -> Value {
    match v {
        Value::Array(NdArray {
            shape,
            data: ArrayData::Objects(mut items),
        }) if shape.is_empty() && items.len() == 1 => items.remove(0),
        other => other,
    }
}

fn is_frame_map(v: &Value) -> bool {
    matches!(v, Value::Dict(items) if !items.is_empty() && items.iter().all(|(k, v)| matches!(k, Value::Str(_)) && matches!(unwrap_scalar(v.clone()), Value::Dict(_))))
}

fn frame(file: &Path, stem: &str, results: &Value, images: &Images) -> Result<Found> {
    let Some(image) = images.by_stem(stem) else {
        return Ok(Found {
            image: stem.to_string(),
            people: Err(format!("no image {stem}.png/.jpg in --images")),
        });
    };
    let fields = Fields {
        file,
        value: results,
    };
    let pose_keys: &[&str] = if results.get("smpl_thetas").is_some() {
        &["smpl_thetas"]
    } else {
        &["global_orient", "body_pose"]
    };
    for key in ["cam", "smpl_betas"].iter().chain(pose_keys) {
        fields.numbers(key)?;
    }
    let (shape, _) = fields.numbers("cam")?;
    let n = shape.first().copied().unwrap_or(0);
    let people = match images.size(&image) {
        Err(e) => Err(e),
        Ok(size) => (0..n)
            .map(|i| person(&fields, i, size))
            .collect::<Result<Vec<_>>>()
            .map_err(|e| format!("{e:#}")),
    };
    Ok(Found { image, people })
}

fn person(fields: &Fields, i: usize, (width, height): (usize, usize)) -> Result<Person> {
    let file = fields.file;
    let [s, tx, ty] = finite::<3>(&fields.row("cam", i)?, file, "cam")?;
    if s <= 0.0 {
        bail!("{}: cam scale {s} is not positive", file.display());
    }
    let thetas = if fields.value.get("smpl_thetas").is_some() {
        fields.row("smpl_thetas", i)?
    } else {
        let mut t = fields.row("global_orient", i)?;
        t.extend(fields.row("body_pose", i)?);
        t.resize(72, 0.0);
        t
    };
    let pose = rotations(&thetas, 24, "smpl_thetas")
        .map_err(|e| anyhow::anyhow!("{}: {e}", file.display()))?;
    let betas: Vec<f32> = fields
        .row("smpl_betas", i)?
        .iter()
        .map(|&b| b as f32)
        .collect();
    let side = width.max(height) as f64;
    let transl = match fields.value.get("cam_trans") {
        Some(_) => finite::<3>(&fields.row("cam_trans", i)?, file, "cam_trans")?,
        None => [tx / s, ty / s, FOCAL / (INPUT / 2.0) / s],
    };
    let (global_orient, body_pose) = split_pose(&pose);
    Ok(Person {
        global_orient,
        body_pose,
        betas,
        transl,
        camera: PixelCamera::of_padded_square(FOCAL, INPUT, width, height),
        extent: s * side,
    })
}
