//! 4D-Humans (github.com/shubham-goel/4D-Humans). Its image demo (`demo.py`) saves only
//! renders and meshes; the parameters are saved by its tracker, `track.py`, which runs
//! PHALP (github.com/brjathu/PHALP) with HMR 2.0 and writes
//! `outputs/results/<video>.pkl` with `joblib.dump(..., compress=3)` (zlib).
//!
//! That file is a dict frame path → dict of per-person lists (`phalp/trackers/PHALP.py`,
//! `track`): `tid`, `tracked_time` (0 where the person was seen in this frame, more where
//! the tracker only predicts them), `bbox` ([x0, y0, w, h], original pixels), `size`
//! ([H, W]), `smpl` (dicts of `global_orient` (1, 3, 3), `body_pose` (23, 3, 3) rotation
//! matrices and `betas` (10)) and `camera`, the full-image perspective translation.
//!
//! PHALP's camera (`phalp/models/hmar/hmar.py`, `get_3d_parameters`): the frame is padded
//! to a square of side P = max(W, H) with the image at (left, top) = ((P − W) // 2,
//! (P − H) // 2), resized to 256², and seen with focal 5000 px (HMR 2.0's
//! `EXTRA.FOCAL_LENGTH`) and principal point at the centre — the same camera as
//! HMR 2.0's own `cam_crop_to_full` (focal `5000 / 256 · max(W, H)`). In the original
//! image: focal `5000 · P / 256`, principal point (P/2 − left, P/2 − top).

use super::pickle::{read_pickle_file, Value};
use super::{finite, keys, rotations, Found, Images, Person};
use crate::labelling::camera_space::PixelCamera;
use anyhow::{anyhow, bail, Result};
use std::path::Path;

/// HMR 2.0's focal length on PHALP's 256² render (`EXTRA.FOCAL_LENGTH`, `render.res`).
pub const FOCAL: f64 = 5000.0;
pub const RENDER: f64 = 256.0;

/// Reads a PHALP / 4D-Humans tracking `.pkl`.
pub fn read(from: &Path, images: &Images) -> Result<Vec<Found>> {
    if from.is_dir() {
        bail!(
            "{}: is a folder; give the tracking .pkl (outputs/results/<video>.pkl)",
            from.display()
        );
    }
    let value = read_pickle_file(from)?;
    let Value::Dict(frames) = &value else {
        bail!(
            "{}: expected a dict frame -> results (PHALP's tracking .pkl), found {}",
            from.display(),
            value.kind()
        );
    };
    let mut out = Vec::new();
    for (key, frame) in frames {
        let Value::Str(key) = key else { continue };
        let base = Path::new(key)
            .file_name()
            .map(|s| s.to_string_lossy().to_string())
            .unwrap_or_else(|| key.clone());
        let image = if images.size(&base).is_ok() {
            Some(base.clone())
        } else {
            Path::new(&base)
                .file_stem()
                .and_then(|s| images.by_stem(&s.to_string_lossy()))
        };
        let Some(image) = image else {
            out.push(Found {
                image: base.clone(),
                people: Err(format!("image {base} is missing from --images")),
            });
            continue;
        };
        let people = match images.size(&image) {
            Err(e) => Err(e),
            Ok(size) => people(from, key, frame, size)?,
        };
        out.push(Found { image, people });
    }
    Ok(out)
}

fn list<'a>(file: &Path, frame_key: &str, frame: &'a Value, key: &str) -> Result<&'a [Value]> {
    let v = frame.get(key).ok_or_else(|| {
        anyhow!(
            "{}: frame {frame_key:?}: key {key:?} is missing (keys: {})",
            file.display(),
            keys(frame)
        )
    })?;
    v.items().ok_or_else(|| {
        anyhow!(
            "{}: frame {frame_key:?}: key {key:?} is {}, not a list",
            file.display(),
            v.kind()
        )
    })
}

/// The people seen in one frame; a hard error for missing keys, `Err(reason)` inside
/// for bad numbers.
fn people(
    file: &Path,
    frame_key: &str,
    frame: &Value,
    (width, height): (usize, usize),
) -> Result<Result<Vec<Person>, String>> {
    let smpl = list(file, frame_key, frame, "smpl")?;
    let camera = list(file, frame_key, frame, "camera")?;
    let bbox = list(file, frame_key, frame, "bbox")?;
    let seen: Vec<bool> = match frame.get("tracked_time").and_then(Value::items) {
        Some(t) => t
            .iter()
            .map(|v| v.numbers().is_some_and(|(_, d)| d.first() == Some(&0.0)))
            .collect(),
        None => vec![true; smpl.len()],
    };
    if camera.len() != smpl.len() || bbox.len() != smpl.len() {
        bail!(
            "{}: frame {frame_key:?}: {} smpl, {} camera and {} bbox entries",
            file.display(),
            smpl.len(),
            camera.len(),
            bbox.len()
        );
    }
    let mut out = Vec::new();
    for i in 0..smpl.len() {
        if !seen.get(i).copied().unwrap_or(true) {
            continue;
        }
        let what = |k: &str| format!("frame {frame_key:?} person {i} {k}");
        let numbers = |v: &Value, k: &str| -> Result<Vec<f64>> {
            let field = v.get(k).ok_or_else(|| {
                anyhow!(
                    "{}: {}: key {k:?} is missing (keys: {})",
                    file.display(),
                    what("smpl"),
                    keys(v)
                )
            })?;
            field.numbers().map(|(_, d)| d).ok_or_else(|| {
                anyhow!(
                    "{}: {} is {}, not numbers",
                    file.display(),
                    what(k),
                    field.kind()
                )
            })
        };
        let orient = rotations(
            &numbers(&smpl[i], "global_orient")?,
            1,
            &what("global_orient"),
        );
        let pose = rotations(&numbers(&smpl[i], "body_pose")?, 23, &what("body_pose"));
        let (orient, pose) = match (orient, pose) {
            (Ok(o), Ok(p)) => (o, p),
            (Err(e), _) | (_, Err(e)) => return Ok(Err(e)),
        };
        let betas: Vec<f32> = numbers(&smpl[i], "betas")?
            .iter()
            .map(|&b| b as f32)
            .collect();
        let cam = camera[i]
            .numbers()
            .map(|(_, d)| d)
            .ok_or_else(|| anyhow!("{}: {} is not numbers", file.display(), what("camera")))?;
        let transl = match finite::<3>(&cam, file, &what("camera")) {
            Ok(t) => t,
            Err(e) => return Ok(Err(format!("{e:#}"))),
        };
        let b = bbox[i].numbers().map(|(_, d)| d).unwrap_or_default();
        let extent = if b.len() == 4 { b[2].max(b[3]) } else { 0.0 };
        out.push(Person {
            global_orient: orient[0],
            body_pose: pose.iter().flat_map(|a| a.map(|v| v as f32)).collect(),
            betas,
            transl,
            camera: PixelCamera::of_padded_square(FOCAL, RENDER, width, height),
            extent,
        });
    }
    Ok(Ok(out))
}
