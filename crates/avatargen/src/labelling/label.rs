//! `avatargen data label`: a folder of photos to a dataset folder, as the paper prepares
//! its data. Per photo: find the person (BlazePose: landmarks, metric landmarks, mask),
//! drop it if the body is partly outside the frame or hidden, fit the body and camera
//! ([`super::fit`]), drop poor fits, crop and align it around the fitted body with the
//! background removed, and write its label. Photos are taken in chunks so a folder of any
//! size runs in bounded memory: finding runs on every thread, the fit batched over the
//! chunk.

use super::align::{align_to_body, Background, BODY_FILL};
use super::camera_space::PixelCamera;
use super::fit::{fit_bodies, FitOptions, FitTargets, MaskField, MIN_VISIBILITY};
use crate::data::labels::{write_dataset_json, Label};
use crate::io::atomic::write_atomic;
use crate::io::images::{grid, write_png, RgbImage};
use crate::keypoints::blazepose::{Landmarks, BODY_LANDMARKS, LANDMARK_NAMES};
use crate::keypoints::joint_map::{LandmarkSource, SMPL_FROM_BLAZEPOSE};
use crate::keypoints::person::{Mask, PersonFinder};
use anyhow::{ensure, Context, Result};
use avatargen_body::{BodyModel, BodyParams};
use avatargen_geometry::raster::{shade_lambert, silhouette, LambertOptions};
use rayon::prelude::*;
use serde::Serialize;
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::time::Instant;
use tch::{Device, Kind};

/// What the person finder saw in one photo.
#[derive(Debug, Clone)]
pub struct Observation {
    /// The 33 landmarks in image pixels.
    pub landmarks: Landmarks,
    /// Metric landmarks: metres, origin between the hips, the camera's axes.
    pub world: [[f32; 3]; BODY_LANDMARKS],
    /// Person mask in image pixels.
    pub mask: Option<Mask>,
}

/// Finds the most prominent person in a photo; `None` when there is none.
pub trait FindPerson: Sync {
    fn observe(&self, photo: &RgbImage) -> Result<Option<Observation>>;
}

/// BlazePose: detector, landmarks on its crop, landmarks again on the crop they track.
impl FindPerson for PersonFinder {
    fn observe(&self, photo: &RgbImage) -> Result<Option<Observation>> {
        Ok(self.find(photo)?.map(|p| Observation {
            landmarks: p.landmarks,
            world: p.world,
            mask: Some(p.mask),
        }))
    }
}

/// Reads a photo (orientation applied, RGB); errors name the file.
pub type ReadPhoto = dyn Fn(&Path) -> Result<RgbImage> + Sync;

/// Settings of a labelling run.
#[derive(Debug, Clone, PartialEq)]
pub struct LabelOptions {
    /// Side of the square output images.
    pub resolution: usize,
    pub background: Background,
    /// Vertical field of view assumed for every photo, degrees (photos carry no
    /// intrinsics; 40° is a phone's main camera in portrait, 20° a portrait lens).
    pub fov_degrees: f64,
    /// Fraction of the crop the body fills.
    pub fill: f64,
    /// A fit whose mean joint error exceeds this fraction of the person's size is dropped.
    pub max_reprojection: f32,
    /// Photos fitted together.
    pub batch: usize,
    /// Tiles of the contact sheet (the first accepted photos).
    pub sheet_tiles: usize,
    pub fit: FitOptions,
}

impl Default for LabelOptions {
    fn default() -> Self {
        LabelOptions {
            resolution: 512,
            background: Background::White,
            fov_degrees: 40.0,
            fill: BODY_FILL,
            max_reprojection: 0.05,
            batch: 32,
            sheet_tiles: 48,
            fit: FitOptions::default(),
        }
    }
}

impl LabelOptions {
    pub fn validate(&self) -> Result<()> {
        ensure!(
            (16..=4096).contains(&self.resolution),
            "--resolution {} is not in 16..=4096",
            self.resolution
        );
        ensure!(
            self.fov_degrees.is_finite() && self.fov_degrees > 1.0 && self.fov_degrees < 150.0,
            "--fov {} degrees is not in (1, 150)",
            self.fov_degrees
        );
        ensure!(
            self.fill > 0.1 && self.fill <= 1.0,
            "fill {} is not in (0.1, 1]",
            self.fill
        );
        ensure!(
            self.max_reprojection.is_finite() && self.max_reprojection > 0.0,
            "--max-reprojection {} must be positive",
            self.max_reprojection
        );
        ensure!(
            (1..=1024).contains(&self.batch),
            "--batch {} is not in 1..=1024",
            self.batch
        );
        Ok(())
    }
}

/// A photo left out, and why.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Rejection {
    pub file: String,
    pub reason: String,
}

/// What a run did.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LabelSummary {
    pub photos: usize,
    pub labelled: usize,
    pub rejected: usize,
    pub seconds: f64,
    pub photos_per_second: f64,
    /// Median over the labelled photos of the mean joint reprojection error, pixels of
    /// the original photo and as a fraction of the person's size.
    pub median_reprojection_px: f32,
    pub median_reprojection_relative: f32,
}

/// The landmarks a full body needs, by BlazePose index: every one the fit maps.
fn required_landmarks() -> BTreeSet<usize> {
    let mut set = BTreeSet::new();
    for entry in SMPL_FROM_BLAZEPOSE {
        match entry.source {
            LandmarkSource::One(a) => {
                set.insert(a);
            }
            LandmarkSource::Midpoint(a, b) => {
                set.insert(a);
                set.insert(b);
            }
        }
    }
    set
}

/// Why a photo's person is not a whole, visible body, if it is not. Every landmark the fit
/// maps must be inside the frame (and BlazePose must think so: presence). Occlusion counts
/// when a joint is hidden on both sides at once: one side hidden is a side view, where the
/// far arm and leg are behind the body, and dropping those would leave the yaw rebalancing
/// no side views to draw from.
pub fn partial_body(landmarks: &Landmarks, width: usize, height: usize) -> Option<String> {
    let required = required_landmarks();
    let hidden = |i: usize| landmarks.points[i].visibility < MIN_VISIBILITY;
    let mut outside = Vec::new();
    let mut occluded = Vec::new();
    for &i in &required {
        let p = landmarks.points[i];
        let in_frame = p.x >= 0.0 && p.y >= 0.0 && p.x < width as f32 && p.y < height as f32;
        if !in_frame || p.presence < MIN_VISIBILITY {
            outside.push(LANDMARK_NAMES[i]);
        } else if hidden(i) {
            let partner = mirror_landmark(i);
            let both = partner.is_none_or(&hidden);
            // Name each pair once, by its left member.
            if both && !LANDMARK_NAMES[i].starts_with("right_") {
                occluded.push(LANDMARK_NAMES[i].trim_start_matches("left_").to_string());
            }
        }
    }
    let mut parts = Vec::new();
    if !outside.is_empty() {
        parts.push(format!("outside the frame: {}", outside.join(", ")));
    }
    if !occluded.is_empty() {
        parts.push(format!(
            "hidden on both sides (visibility < {MIN_VISIBILITY}): {}",
            occluded.join(", ")
        ));
    }
    (!parts.is_empty()).then(|| format!("partial body, {}", parts.join("; ")))
}

/// The other side's landmark of a `left_…` / `right_…` one.
fn mirror_landmark(i: usize) -> Option<usize> {
    let name = LANDMARK_NAMES[i];
    let other = if let Some(rest) = name.strip_prefix("left_") {
        format!("right_{rest}")
    } else if let Some(rest) = name.strip_prefix("right_") {
        format!("left_{rest}")
    } else {
        return None;
    };
    LANDMARK_NAMES.iter().position(|n| *n == other)
}

/// The camera assumed for a photo: `fov` degrees across its longer side, centred.
pub fn photo_camera(width: usize, height: usize, fov_degrees: f64) -> PixelCamera {
    let focal = 0.5 * width.max(height) as f64 / (0.5 * fov_degrees.to_radians()).tan();
    PixelCamera {
        fx: focal,
        fy: focal,
        cx: width as f64 / 2.0,
        cy: height as f64 / 2.0,
        width,
        height,
    }
}

/// One photo that made it to the fit.
struct Candidate {
    /// The photo's path, for messages.
    file: String,
    /// Its output name (`images/NAME.png`).
    name: String,
    photo: RgbImage,
    observation: Observation,
}

/// Labels `photos` into `out` (`images/`, `dataset.json`, `rejected.json`,
/// `contact_sheet.png`); `progress` is told of each photo finished.
pub fn label_photos(
    photos: &[PathBuf],
    out: &Path,
    model: &BodyModel,
    finder: &dyn FindPerson,
    read_photo: &ReadPhoto,
    options: &LabelOptions,
    progress: &(dyn Fn(u64) + Sync),
) -> Result<LabelSummary> {
    options.validate()?;
    ensure!(!photos.is_empty(), "no photos to label");
    let images_dir = out.join("images");
    std::fs::create_dir_all(&images_dir)
        .with_context(|| format!("cannot create {}", images_dir.display()))?;
    let start = Instant::now();
    let names = output_names(photos);
    let mut entries: Vec<(String, Label)> = Vec::new();
    let mut rejected: Vec<Rejection> = Vec::new();
    let mut errors: Vec<(f32, f32)> = Vec::new();
    let mut tiles: Vec<RgbImage> = Vec::new();
    let tile = 160usize.min(options.resolution);

    for chunk in photos
        .iter()
        .zip(&names)
        .collect::<Vec<_>>()
        .chunks(options.batch)
    {
        // Find the person on every thread.
        let found: Vec<std::result::Result<Candidate, Rejection>> = chunk
            .par_iter()
            .map(|(path, name)| {
                let file = path.display().to_string();
                let reject = |reason: String| Rejection {
                    file: file.clone(),
                    reason,
                };
                let photo = read_photo(path).map_err(|e| reject(format!("unreadable: {e:#}")))?;
                let observation = match finder.observe(&photo) {
                    Ok(Some(o)) => o,
                    Ok(None) => return Err(reject("no person found".into())),
                    Err(e) => return Err(reject(format!("person finder failed: {e:#}"))),
                };
                if let Some(why) = partial_body(&observation.landmarks, photo.width, photo.height) {
                    return Err(reject(why));
                }
                Ok(Candidate {
                    file,
                    name: (*name).clone(),
                    photo,
                    observation,
                })
            })
            .collect();
        let mut candidates = Vec::new();
        for f in found {
            match f {
                Ok(c) => candidates.push(c),
                Err(r) => {
                    progress(1);
                    rejected.push(r);
                }
            }
        }
        if candidates.is_empty() {
            continue;
        }
        let targets: Vec<FitTargets> = candidates
            .iter()
            .map(|c| fit_targets(c, options))
            .collect::<Result<_>>()?;
        let fits = fit_bodies(model, &targets, &options.fit, |_, _| {})?;
        for (candidate, fit) in candidates.into_iter().zip(fits) {
            progress(1);
            if fit.reprojection_relative > options.max_reprojection {
                rejected.push(Rejection {
                    file: candidate.file.clone(),
                    reason: format!(
                        "poor fit: joints off by {:.1} px on average, {:.1}% of the person's size (limit {:.1}%)",
                        fit.reprojection_px,
                        100.0 * fit.reprojection_relative,
                        100.0 * options.max_reprojection
                    ),
                });
                continue;
            }
            let (image, label) = align_to_body(
                model,
                &candidate.photo,
                candidate.observation.mask.as_ref(),
                &fit.body,
                options.fill,
                options.background,
                options.resolution,
            )
            .with_context(|| format!("aligning {}", candidate.file))?;
            let aligned = Aligned { image, label };
            let image_name = format!("images/{}.png", candidate.name);
            write_png(&out.join(&image_name), &aligned.image)?;
            if tiles.len() < options.sheet_tiles {
                tiles.push(overlay(model, &aligned, tile)?);
            }
            errors.push((fit.reprojection_px, fit.reprojection_relative));
            entries.push((image_name, aligned.label));
        }
    }

    write_dataset_json(&out.join("dataset.json"), &entries)?;
    let json = serde_json::to_string_pretty(&rejected)?;
    write_atomic(&out.join("rejected.json"), json.as_bytes())?;
    if !tiles.is_empty() {
        write_png(
            &out.join("contact_sheet.png"),
            &grid(&tiles, 8, 4, [40, 40, 40])?,
        )?;
    }
    let seconds = start.elapsed().as_secs_f64();
    let median = |f: fn(&(f32, f32)) -> f32| -> f32 {
        let mut v: Vec<f32> = errors.iter().map(f).collect();
        v.sort_by(f32::total_cmp);
        v.get(v.len() / 2).copied().unwrap_or(f32::NAN)
    };
    Ok(LabelSummary {
        photos: photos.len(),
        labelled: entries.len(),
        rejected: rejected.len(),
        seconds,
        photos_per_second: photos.len() as f64 / seconds.max(1e-9),
        median_reprojection_px: median(|e| e.0),
        median_reprojection_relative: median(|e| e.1),
    })
}

/// Output names: each photo's file stem, made unique (`a.jpg` and `a.png` become `a` and
/// `a-2`) and limited to characters safe in any file system.
fn output_names(photos: &[PathBuf]) -> Vec<String> {
    let mut seen = BTreeSet::new();
    photos
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let stem: String = p
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default()
                .chars()
                .map(|c| {
                    if c.is_alphanumeric() || c == '-' || c == '_' {
                        c
                    } else {
                        '_'
                    }
                })
                .collect();
            let stem = if stem.is_empty() {
                format!("photo{i}")
            } else {
                stem
            };
            let mut name = stem.clone();
            let mut k = 2;
            while !seen.insert(name.clone()) {
                name = format!("{stem}-{k}");
                k += 1;
            }
            name
        })
        .collect()
}

fn fit_targets(c: &Candidate, options: &LabelOptions) -> Result<FitTargets> {
    let camera = photo_camera(c.photo.width, c.photo.height, options.fov_degrees);
    let mut targets =
        FitTargets::from_landmarks(&c.observation.landmarks, &c.observation.world, None, camera);
    if let Some(mask) = &c.observation.mask {
        // The field covers the person's square, twice the joints' extent.
        let mut lo = [f32::INFINITY; 2];
        let mut hi = [f32::NEG_INFINITY; 2];
        for (p, w) in targets.joints_2d.iter().zip(&targets.weights_2d) {
            if *w > 0.0 {
                for k in 0..2 {
                    lo[k] = lo[k].min(p[k]);
                    hi[k] = hi[k].max(p[k]);
                }
            }
        }
        let side = 1.6 * targets.size_px;
        let centre = [(lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0];
        targets.mask = Some(MaskField::from_mask(
            &mask.data,
            mask.width,
            mask.height,
            centre[0] - side / 2.0,
            centre[1] - side / 2.0,
            side,
        )?);
    }
    Ok(targets)
}

/// A labelled, aligned photo.
struct Aligned {
    image: RgbImage,
    label: Label,
}

/// The aligned photo with the fitted body drawn over it, `side`² pixels.
fn overlay(model: &BodyModel, aligned: &Aligned, side: usize) -> Result<RgbImage> {
    let params = BodyParams::from_poses(
        std::slice::from_ref(&aligned.label.body),
        model.num_betas(),
        Device::Cpu,
        Kind::Float,
    );
    let vertices = model.forward(&params).vertices;
    let mesh = model.mesh(&vertices, 0)?;
    let camera = aligned.label.camera();
    let colours = vec![[0.25f32, 0.55, 0.95]; mesh.positions.len()];
    let shaded = shade_lambert(
        &mesh,
        &colours,
        &camera,
        side,
        side,
        &LambertOptions::default(),
    )?;
    let cover = silhouette(&mesh, &camera, side, side, 2)?;
    let small = image::imageops::resize(
        &image::RgbImage::from_raw(
            aligned.image.width as u32,
            aligned.image.height as u32,
            aligned.image.data.clone(),
        )
        .context("aligned image buffer")?,
        side as u32,
        side as u32,
        image::imageops::FilterType::Triangle,
    );
    let photo = small.into_raw();
    let data: Vec<u8> = photo
        .iter()
        .zip(&shaded)
        .enumerate()
        .map(|(i, (&p, &s))| {
            let a = 0.55 * cover[i / 3] as f32 / 255.0;
            (p as f32 * (1.0 - a) + s as f32 * a).round() as u8
        })
        .collect();
    RgbImage::new(side, side, data)
}

/// One `data label` run.
#[derive(Debug, Clone)]
pub struct LabelRequest {
    /// Folder of photos (not searched recursively).
    pub photos: PathBuf,
    /// Dataset folder to write.
    pub out: PathBuf,
    /// `default` or an SMPL-format `.npz`.
    pub model: String,
    /// Replace a dataset already in `out`.
    pub overwrite: bool,
    pub options: LabelOptions,
    pub progress: bool,
}

/// `data label`: every photo of a folder, with a progress bar, through [`label_photos`]
/// with BlazePose and the photo reader.
pub fn label_folder(request: &LabelRequest) -> Result<LabelSummary> {
    request.options.validate()?;
    let photos = super::photo::list_photos(&request.photos)?;
    let existing = request.out.join("dataset.json");
    ensure!(
        request.overwrite || !existing.exists(),
        "{} already holds a dataset (pass --overwrite to replace it)",
        request.out.display()
    );
    let model = BodyModel::load_named(&request.model)
        .with_context(|| format!("cannot load the body model {:?}", request.model))?;
    let finder = PersonFinder::load_default()?;
    let bar = if request.progress {
        indicatif::ProgressBar::new(photos.len() as u64).with_style(
            indicatif::ProgressStyle::with_template(
                "labelling {bar:40} {pos}/{len} photos [{elapsed_precise} < {eta_precise}]",
            )?,
        )
    } else {
        indicatif::ProgressBar::hidden()
    };
    let summary = label_photos(
        &photos,
        &request.out,
        &model,
        &finder,
        &super::photo::read_photo,
        &request.options,
        &|n| bar.inc(n),
    )?;
    bar.finish_and_clear();
    Ok(summary)
}
