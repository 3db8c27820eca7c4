//! `avatargen data import --from pare|romp|4d-humans FILE --images DIR --out DATASET`:
//! the saved outputs of photo estimators people already run, turned into a dataset
//! folder (`docs/datasets.md`, "Importing from PARE, ROMP, 4D-Humans").
//!
//! Each tool's reader ([`pare`], [`romp`], [`four_d_humans`]) finds, per image, the
//! people the tool saw, each as a body in the camera's OpenCV frame with the pixel
//! intrinsics of the *original* image, using the focal length that tool itself uses to
//! turn its crop camera into a perspective one. Then, shared here: the largest person is
//! kept, [`label_from_camera_space`] makes the label, the image is hard-linked (or
//! copied) into `DATASET/images/`, and `dataset.json` and `rejected.json` are written
//! atomically.
//!
//! **Translation.** The tools give SMPL's mesh translation: vertices are
//! `SMPL(θ, β) + t`, with SMPL rotating the root about its rest pelvis j₀, which stays
//! put. Our body model does the same (`crates/body/src/kinematics.rs`: the root's global
//! transform is `[R₀ | j₀]` and the rest-relative one `[R₀ | j₀ − R₀ j₀]`, so a vertex
//! goes to `R₀ (v − j₀) + j₀`, then `body_model.rs` adds `transl` and multiplies by
//! `scale`), which is the `R₀ (v − j₀) + j₀ + t` of [`crate::labelling::camera_space`]:
//! with an SMPL `--model`, t carries over unchanged.
//!
//! **Shape.** The betas are SMPL's. With `--model FILE.npz` (the user's SMPL) they are
//! kept and j₀ is that model's shaped rest pelvis. The bundled default body has another
//! shape space, so with `--model default` the betas are set to zero, and t is moved by
//! SMPL's mean-shape pelvis minus the default body's, so that the pelvis stays where
//! the tool put SMPL's (about 1–2 cm off for unusual shapes).

pub mod four_d_humans;
pub mod pare;
pub mod pickle;
pub mod romp;

use crate::data::labels::{write_dataset_json, Label};
use crate::io::atomic::write_atomic;
use crate::io::images::write_png;
use crate::labelling::align::{align_to_body, Background, BODY_FILL};
use crate::labelling::camera_space::{
    label_from_camera_space, rest_pelvis, CameraSpaceBody, PixelCamera,
};
use crate::labelling::photo::read_photo;
use anyhow::{bail, Context, Result};
use avatargen_body::rotation::matrix_to_axis_angle_f64;
use avatargen_body::BodyModel;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// SMPL's rest pelvis at zero shape (its joint regressor on the template), metres: the
/// offset of the default-body import (see the module documentation). The same figure
/// appears, to all eight digits, as the mean-shape root offset in several independent
/// public codebases built on SMPL; no SMPL file ships here to recompute it.
pub const SMPL_MEAN_PELVIS: [f64; 3] = [-0.00179506, -0.22333345, 0.02821913];

/// The estimator whose output is read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Tool {
    Pare,
    Romp,
    FourDHumans,
}

impl std::str::FromStr for Tool {
    type Err = String;
    fn from_str(s: &str) -> Result<Tool, String> {
        match s.to_ascii_lowercase().as_str() {
            "pare" => Ok(Tool::Pare),
            "romp" => Ok(Tool::Romp),
            "4d-humans" | "4dhumans" | "hmr2" | "phalp" => Ok(Tool::FourDHumans),
            _ => Err(format!("unknown tool {s:?} (pare, romp or 4d-humans)")),
        }
    }
}

impl std::fmt::Display for Tool {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Tool::Pare => "pare",
            Tool::Romp => "romp",
            Tool::FourDHumans => "4d-humans",
        })
    }
}

/// What [`import`] does.
#[derive(Debug, Clone)]
pub struct ImportRequest {
    pub tool: Tool,
    /// The tool's saved output: a file, or a folder of per-image files.
    pub from: PathBuf,
    /// The original images the tool ran on.
    pub images: PathBuf,
    /// The dataset folder to write (refused if it already holds a `dataset.json`).
    pub out: PathBuf,
    /// `default` or an SMPL-format `.npz` (the SMPL the tool used).
    pub model: String,
    /// Crop each photo around its body (as `data label` aligns) to this square size, the
    /// intrinsics following; `None` keeps the photos as they are.
    pub resolution: Option<usize>,
}

/// An image left out and why.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Rejected {
    pub file: String,
    pub reason: String,
}

/// What [`import`] wrote.
#[derive(Debug, Clone)]
pub struct ImportSummary {
    pub out: PathBuf,
    pub imported: usize,
    pub rejected: Vec<Rejected>,
    /// Images where the tool saw several people (the largest was kept).
    pub several_people: usize,
    /// Sizes of the imported images, (width, height) → count.
    pub sizes: BTreeMap<(usize, usize), usize>,
    /// Whether the betas were zeroed (the default body).
    pub betas_dropped: bool,
}

/// One person as a tool saw them, in the original image's camera.
#[derive(Debug, Clone, PartialEq)]
pub struct Person {
    pub global_orient: [f64; 3],
    /// 23 × axis-angle.
    pub body_pose: Vec<f32>,
    pub betas: Vec<f32>,
    /// SMPL's mesh translation in camera coordinates (metres).
    pub transl: [f64; 3],
    pub camera: PixelCamera,
    /// The person's size in pixels (box side), to keep the largest.
    pub extent: f64,
}

/// What a tool's reader found for one image: its file name inside `--images`, and the
/// people (empty: nobody) or why the entry cannot be used.
#[derive(Debug, Clone)]
pub struct Found {
    pub image: String,
    pub people: Result<Vec<Person>, String>,
}

/// The original images: names in the folder and their sizes (header only).
pub struct Images {
    dir: PathBuf,
}

impl Images {
    pub fn new(dir: &Path) -> Result<Images> {
        if !dir.is_dir() {
            bail!("--images {}: no such folder", dir.display());
        }
        Ok(Images {
            dir: dir.to_path_buf(),
        })
    }

    /// Width and height of `name`, or why not (missing, unreadable).
    pub fn size(&self, name: &str) -> Result<(usize, usize), String> {
        let path = self.dir.join(name);
        if !path.is_file() {
            return Err(format!("image {} is missing", path.display()));
        }
        image::image_dimensions(&path)
            .map(|(w, h)| (w as usize, h as usize))
            .map_err(|e| format!("image {} is unreadable: {e}", path.display()))
    }

    /// The file in the folder whose name without extension is `stem` (an image).
    pub fn by_stem(&self, stem: &str) -> Option<String> {
        self.sorted().into_iter().find(|n| {
            Path::new(n)
                .file_stem()
                .is_some_and(|s| s.to_string_lossy() == stem)
        })
    }

    /// The images of the folder (png, jpg, jpeg), sorted by name: a video's frames.
    pub fn sorted(&self) -> Vec<String> {
        let mut names: Vec<String> = std::fs::read_dir(&self.dir)
            .into_iter()
            .flatten()
            .flatten()
            .filter(|e| e.path().is_file())
            .map(|e| e.file_name().to_string_lossy().to_string())
            .filter(|n| {
                let l = n.to_ascii_lowercase();
                l.ends_with(".png") || l.ends_with(".jpg") || l.ends_with(".jpeg")
            })
            .collect();
        names.sort();
        names
    }
}

/// Reads the tool's output and writes the dataset folder.
pub fn import(request: &ImportRequest) -> Result<ImportSummary> {
    if !request.from.exists() {
        bail!("{}: no such file or folder", request.from.display());
    }
    let images = Images::new(&request.images)?;
    let labels_path = request.out.join("dataset.json");
    if labels_path.exists() {
        bail!(
            "{} already holds a dataset (dataset.json); choose another --out",
            request.out.display()
        );
    }
    let found = match request.tool {
        Tool::Pare => pare::read(&request.from, &images)?,
        Tool::Romp => romp::read(&request.from, &images)?,
        Tool::FourDHumans => four_d_humans::read(&request.from, &images)?,
    };
    let model = BodyModel::load_named(&request.model)
        .with_context(|| format!("cannot load the body model {:?}", request.model))?;
    let betas_dropped = request.model == "default";
    // Merge entries of one image (a video's tracks), keeping the tool's order.
    let mut order: Vec<String> = Vec::new();
    let mut by_image: BTreeMap<String, Result<Vec<Person>, String>> = BTreeMap::new();
    for f in found {
        match by_image.get_mut(&f.image) {
            None => {
                order.push(f.image.clone());
                by_image.insert(f.image, f.people);
            }
            Some(Ok(people)) => {
                if let Ok(more) = f.people {
                    people.extend(more);
                }
            }
            Some(slot @ Err(_)) => {
                if f.people.is_ok() {
                    *slot = f.people;
                }
            }
        }
    }
    let images_out = request.out.join("images");
    std::fs::create_dir_all(&images_out)
        .with_context(|| format!("cannot create {}", images_out.display()))?;
    let mut entries: Vec<(String, Label)> = Vec::new();
    let mut rejected = Vec::new();
    let mut several_people = 0;
    let mut sizes = BTreeMap::new();
    for name in order {
        let reject = |reason: String| Rejected {
            file: name.clone(),
            reason,
        };
        let people = match by_image.remove(&name).expect("every name was inserted") {
            Ok(p) => p,
            Err(reason) => {
                rejected.push(reject(reason));
                continue;
            }
        };
        let Some(person) = people
            .iter()
            .max_by(|a, b| a.extent.total_cmp(&b.extent))
            .cloned()
        else {
            rejected.push(reject("the tool found no person".into()));
            continue;
        };
        if people.len() > 1 {
            several_people += 1;
        }
        let source = request.images.join(&name);
        if let Some(resolution) = request.resolution {
            let body = camera_space_body(&person, &model, betas_dropped);
            let aligned = read_photo(&source).and_then(|photo| {
                align_to_body(
                    &model,
                    &photo,
                    None,
                    &body,
                    BODY_FILL,
                    Background::Keep,
                    resolution,
                )
            });
            match aligned {
                Ok((image, label)) => {
                    let file = format!(
                        "images/{}.png",
                        Path::new(&name).with_extension("").display()
                    );
                    let target = request.out.join(&file);
                    if let Some(parent) = target.parent() {
                        std::fs::create_dir_all(parent)
                            .with_context(|| format!("cannot create {}", parent.display()))?;
                    }
                    write_png(&target, &image)?;
                    *sizes.entry((resolution, resolution)).or_insert(0) += 1;
                    entries.push((file, label));
                }
                Err(e) => rejected.push(reject(format!("{e:#}"))),
            }
            continue;
        }
        let label = match label_for(&person, &model, betas_dropped) {
            Ok(l) => l,
            Err(e) => {
                rejected.push(reject(format!("{e:#}")));
                continue;
            }
        };
        let target = images_out.join(&name);
        if target.exists() {
            std::fs::remove_file(&target)
                .with_context(|| format!("cannot replace {}", target.display()))?;
        }
        if std::fs::hard_link(&source, &target).is_err() {
            std::fs::copy(&source, &target).with_context(|| {
                format!("cannot copy {} to {}", source.display(), target.display())
            })?;
        }
        *sizes
            .entry((person.camera.width, person.camera.height))
            .or_insert(0) += 1;
        entries.push((format!("images/{name}"), label));
    }
    let rejected_text = serde_json::to_string_pretty(&rejected)?;
    write_atomic(&request.out.join("rejected.json"), rejected_text.as_bytes())?;
    write_dataset_json(&labels_path, &entries)?;
    Ok(ImportSummary {
        out: request.out.clone(),
        imported: entries.len(),
        rejected,
        several_people,
        sizes,
        betas_dropped,
    })
}

/// The label of one person for `model` (see the module documentation for the betas).
pub fn label_for(person: &Person, model: &BodyModel, betas_dropped: bool) -> Result<Label> {
    let body = camera_space_body(person, model, betas_dropped);
    label_from_camera_space(&body, rest_pelvis(model, &body.betas))
}

/// One person in the camera's frame, for `model`.
pub fn camera_space_body(
    person: &Person,
    model: &BodyModel,
    betas_dropped: bool,
) -> CameraSpaceBody {
    let betas = if betas_dropped {
        vec![0.0; person.betas.len().max(10)]
    } else {
        person.betas.clone()
    };
    let pelvis = rest_pelvis(model, &betas);
    let mut transl = person.transl;
    if betas_dropped {
        for (i, t) in transl.iter_mut().enumerate() {
            *t += SMPL_MEAN_PELVIS[i] - pelvis[i];
        }
    }
    CameraSpaceBody {
        global_orient: person.global_orient,
        body_pose: person.body_pose.clone(),
        betas,
        transl,
        scale: 1.0,
        camera: person.camera,
    }
}

/// Rotations of `joints` joints from `values`: 3×3 matrices (9 per joint) or
/// axis-angles (3 per joint), as axis-angles. `what` names the field in errors.
pub fn rotations(values: &[f64], joints: usize, what: &str) -> Result<Vec<[f64; 3]>, String> {
    if values.iter().any(|v| !v.is_finite()) {
        return Err(format!("{what} holds NaN or infinite values"));
    }
    if values.len() == joints * 9 {
        Ok(values
            .chunks_exact(9)
            .map(|m| {
                matrix_to_axis_angle_f64([
                    [m[0], m[1], m[2]],
                    [m[3], m[4], m[5]],
                    [m[6], m[7], m[8]],
                ])
            })
            .collect())
    } else if values.len() == joints * 3 {
        Ok(values.chunks_exact(3).map(|a| [a[0], a[1], a[2]]).collect())
    } else {
        Err(format!(
            "{what} has {} numbers, expected {joints} rotations ({} as matrices or {} as axis-angles)",
            values.len(),
            joints * 9,
            joints * 3
        ))
    }
}

/// The SMPL pose of 24 joints (root first) as global_orient and the 69 body_pose floats.
pub fn split_pose(pose: &[[f64; 3]]) -> ([f64; 3], Vec<f32>) {
    let body: Vec<f32> = pose[1..]
        .iter()
        .flat_map(|a| a.iter().map(|&v| v as f32))
        .collect();
    (pose[0], body)
}

/// Reads a finite number triple or row `i` of an (N, k) array, with errors naming the
/// file and key.
pub struct Fields<'a> {
    pub file: &'a Path,
    pub value: &'a pickle::Value,
}

impl<'a> Fields<'a> {
    /// The numbers of `key` with their shape; an error naming the file and key.
    pub fn numbers(&self, key: &str) -> Result<(Vec<usize>, Vec<f64>)> {
        let v = self.value.get(key).with_context(|| {
            format!(
                "{}: key {key:?} is missing (keys: {})",
                self.file.display(),
                keys(self.value)
            )
        })?;
        v.numbers().with_context(|| {
            format!(
                "{}: key {key:?} is {}, not numbers",
                self.file.display(),
                v.kind()
            )
        })
    }

    /// Row `i` of an (N, …) array under `key`.
    pub fn row(&self, key: &str, i: usize) -> Result<Vec<f64>> {
        let (shape, data) = self.numbers(key)?;
        let n = shape.first().copied().unwrap_or(1);
        if i >= n || data.is_empty() {
            bail!(
                "{}: key {key:?} has {n} rows, row {i} wanted",
                self.file.display()
            );
        }
        let per = data.len() / n;
        Ok(data[i * per..(i + 1) * per].to_vec())
    }
}

/// The keys of a dict, for errors.
pub fn keys(value: &pickle::Value) -> String {
    match value {
        pickle::Value::Dict(items) => items
            .iter()
            .map(|(k, _)| match k {
                pickle::Value::Str(s) => s.clone(),
                pickle::Value::Int(i) => i.to_string(),
                other => other.kind(),
            })
            .collect::<Vec<_>>()
            .join(", "),
        other => format!("none: it is {}", other.kind()),
    }
}

/// `n` finite numbers, or an error naming the file and field.
pub fn finite<const N: usize>(values: &[f64], file: &Path, what: &str) -> Result<[f64; N]> {
    if values.len() != N {
        bail!(
            "{}: {what} has {} numbers, {N} expected",
            file.display(),
            values.len()
        );
    }
    if values.iter().any(|v| !v.is_finite()) {
        bail!("{}: {what} holds NaN or infinite values", file.display());
    }
    Ok(std::array::from_fn(|i| values[i]))
}
