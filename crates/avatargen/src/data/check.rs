//! `avatargen data check DIR`: validation, distributions, and a contact sheet that shows
//! at a glance whether labels and images agree: each sample with the outline of the
//! posed body its label describes (green) and the projected SMPL skeleton (joints red,
//! left limbs orange, right limbs blue).

use super::dataset::{Dataset, OpenOptions};
use super::posed::{outline, pose_labels, silhouette_mask};
use super::sampler::{view_yaw, yaw_bin};
use crate::io::images::{grid, write_png, RgbImage};
use anyhow::Result;
use avatargen_body::skeleton::{JOINT_NAMES, NUM_JOINTS, PARENTS};
use avatargen_body::BodyModel;
use std::fmt;
use std::path::{Path, PathBuf};

/// Settings of [`check_dataset`].
#[derive(Debug, Clone)]
pub struct CheckOptions {
    pub open: OpenOptions,
    /// Where to write the contact sheet; `None`: beside the dataset, `NAME.check.png`.
    pub sheet: Option<PathBuf>,
    /// Images on the sheet (evenly spread over the dataset); 0 writes none.
    pub samples: usize,
    /// Body model the labels are posed with.
    pub model: String,
}

impl Default for CheckOptions {
    fn default() -> Self {
        CheckOptions {
            open: OpenOptions::default(),
            sheet: None,
            samples: 16,
            model: "default".into(),
        }
    }
}

/// Summary statistics of one quantity.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stats {
    pub min: f64,
    pub mean: f64,
    pub max: f64,
    pub std: f64,
}

impl Stats {
    pub fn of(values: impl IntoIterator<Item = f64>) -> Stats {
        let v: Vec<f64> = values.into_iter().collect();
        let n = v.len().max(1) as f64;
        let mean = v.iter().sum::<f64>() / n;
        let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n;
        Stats {
            min: v.iter().copied().fold(f64::INFINITY, f64::min),
            mean,
            max: v.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            std: var.sqrt(),
        }
    }
}

impl fmt::Display for Stats {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "min {:.3}  mean {:.3}  max {:.3}  std {:.3}",
            self.min, self.mean, self.max, self.std
        )
    }
}

/// Yaw sectors shown in reports (45° each, the first centred on the front view).
pub const YAW_SECTORS: usize = 8;
const SECTOR_NAMES: [&str; YAW_SECTORS] = [
    "front",
    "front-left",
    "left",
    "back-left",
    "back",
    "back-right",
    "right",
    "front-right",
];

/// What `data check` found.
#[derive(Debug, Clone)]
pub struct CheckReport {
    pub path: PathBuf,
    pub zip: bool,
    pub resolution: usize,
    pub entries: usize,
    pub ag3d_entries: usize,
    pub skipped: Vec<String>,
    pub yaw_counts: [usize; YAW_SECTORS],
    pub scale: Stats,
    pub camera_distance: Stats,
    pub fov_degrees: Stats,
    /// Rotation angle (radians) per joint: mean over images, pelvis first.
    pub joint_angle_mean: [f64; NUM_JOINTS],
    /// Spread of each joint's axis-angle (root of summed per-axis variances).
    pub joint_spread: [f64; NUM_JOINTS],
    pub betas_std: Vec<f64>,
    pub sheet: Option<PathBuf>,
}

/// Validates the dataset at `path`, gathers distributions and writes the contact sheet.
pub fn check_dataset(path: &Path, options: &CheckOptions) -> Result<CheckReport> {
    let dataset = Dataset::open(path, &options.open)?;
    let entries = dataset.entries();
    let mut yaw_counts = [0usize; YAW_SECTORS];
    for e in entries {
        yaw_counts[yaw_bin(view_yaw(&e.label), YAW_SECTORS)] += 1;
    }
    let scale = Stats::of(entries.iter().map(|e| e.label.body.scale as f64));
    let camera_distance = Stats::of(entries.iter().map(|e| {
        let c = e.label.camera;
        let b = &e.label.body;
        let d: [f64; 3] =
            std::array::from_fn(|k| c[4 * k + 3] as f64 - (b.transl[k] * b.scale) as f64);
        (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt()
    }));
    let fov_degrees = Stats::of(
        entries
            .iter()
            .map(|e| (2.0 * (0.5 / e.label.camera[20] as f64).atan()).to_degrees()),
    );
    let mut joint_angle_mean = [0.0; NUM_JOINTS];
    let mut joint_spread = [0.0; NUM_JOINTS];
    for j in 0..NUM_JOINTS {
        let axes: Vec<[f64; 3]> = entries
            .iter()
            .map(|e| e.label.body.joint(j).map(|v| v as f64))
            .collect();
        joint_angle_mean[j] = Stats::of(
            axes.iter()
                .map(|a| (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt()),
        )
        .mean;
        joint_spread[j] = (0..3)
            .map(|k| Stats::of(axes.iter().map(|a| a[k])).std.powi(2))
            .sum::<f64>()
            .sqrt();
    }
    let betas_std = (0..10)
        .map(|k| Stats::of(entries.iter().map(|e| e.label.body.betas[k] as f64)).std)
        .collect();
    let sheet = if options.samples > 0 {
        let sheet_path = options
            .sheet
            .clone()
            .unwrap_or_else(|| default_sheet_path(path));
        let model = BodyModel::load_named(&options.model)?;
        let sheet = contact_sheet(
            &dataset,
            &model,
            &spread_indices(dataset.len(), options.samples),
        )?;
        write_png(&sheet_path, &sheet)?;
        Some(sheet_path)
    } else {
        None
    };
    Ok(CheckReport {
        path: path.to_path_buf(),
        zip: dataset.source().is_zip(),
        resolution: dataset.resolution(),
        entries: entries.len(),
        ag3d_entries: entries.iter().filter(|e| e.ag3d_layout).count(),
        skipped: dataset.skipped().iter().map(|e| e.to_string()).collect(),
        yaw_counts,
        scale,
        camera_distance,
        fov_degrees,
        joint_angle_mean,
        joint_spread,
        betas_std,
        sheet,
    })
}

/// `data/name/` → `data/name.check.png`; `data/name.zip` → `data/name.check.png`.
pub fn default_sheet_path(dataset: &Path) -> PathBuf {
    // Absolute first, so that `.` still names the folder (and the sheet lands beside it).
    let absolute = std::fs::canonicalize(dataset).unwrap_or_else(|_| dataset.to_path_buf());
    let trimmed = absolute.components().as_path();
    let stem = trimmed
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "dataset".into());
    let parent = trimmed.parent().unwrap_or(Path::new(""));
    parent.join(format!("{stem}.check.png"))
}

/// `count` indices spread evenly over `0..len`.
pub fn spread_indices(len: usize, count: usize) -> Vec<usize> {
    let count = count.min(len);
    (0..count).map(|i| i * len / count.max(1)).collect()
}

/// Tile side on the sheet: small images are enlarged (nearest), big ones reduced.
fn tile_side(resolution: usize) -> usize {
    if resolution < 192 {
        resolution * 256usize.div_ceil(resolution)
    } else if resolution > 256 {
        resolution / resolution.div_ceil(256)
    } else {
        resolution
    }
}

/// A grid of the dataset's images `indices` with each label's body outline and skeleton.
pub fn contact_sheet(dataset: &Dataset, model: &BodyModel, indices: &[usize]) -> Result<RgbImage> {
    let labels: Vec<_> = indices.iter().map(|&i| &dataset.entry(i).label).collect();
    let bodies = pose_labels(model, &labels)?;
    let side = tile_side(dataset.resolution());
    let mut reader = dataset.reader()?;
    let mut tiles = Vec::with_capacity(indices.len());
    for ((&index, label), body) in indices.iter().zip(&labels).zip(&bodies) {
        let image = dataset.read_image(&mut reader, index)?;
        let mut tile = resize(&image, side);
        let camera = label.camera();
        let mask = silhouette_mask(&body.mesh, &camera, side)?;
        for (i, on) in outline(&mask, side).into_iter().enumerate() {
            if on {
                tile.set_pixel(i % side, i / side, [40, 220, 60]);
            }
        }
        let joints: Vec<Option<(f32, f32)>> = body
            .joints
            .iter()
            .map(|&j| camera.project(j, side, side).map(|(x, y, _)| (x, y)))
            .collect();
        for (j, parent) in PARENTS.iter().enumerate() {
            let Some(p) = *parent else { continue };
            if let (Some(a), Some(b)) = (joints[j], joints[p]) {
                let colour = if JOINT_NAMES[j].starts_with("left_") {
                    [255, 150, 30]
                } else if JOINT_NAMES[j].starts_with("right_") {
                    [40, 120, 255]
                } else {
                    [250, 230, 40]
                };
                draw_line(&mut tile, a, b, colour);
            }
        }
        for (x, y) in joints.into_iter().flatten() {
            draw_dot(&mut tile, (x, y), 1, [230, 20, 20]);
        }
        tiles.push(tile);
    }
    let columns = (tiles.len() as f64).sqrt().ceil() as usize;
    grid(&tiles, columns.max(1), 4, [255, 255, 255])
}

fn resize(image: &RgbImage, side: usize) -> RgbImage {
    let n = image.width;
    if side == n {
        return image.clone();
    }
    let mut out = RgbImage::filled(side, side, [0, 0, 0]);
    if side > n {
        for y in 0..side {
            for x in 0..side {
                out.set_pixel(x, y, image.pixel(x * n / side, y * n / side));
            }
        }
    } else {
        // Box filter over the source pixels of each target pixel.
        let f = n / side;
        for y in 0..side {
            for x in 0..side {
                let mut sum = [0u32; 3];
                for dy in 0..f {
                    for dx in 0..f {
                        let p = image.pixel((x * f + dx).min(n - 1), (y * f + dy).min(n - 1));
                        for c in 0..3 {
                            sum[c] += p[c] as u32;
                        }
                    }
                }
                out.set_pixel(x, y, sum.map(|s| (s / (f * f) as u32) as u8));
            }
        }
    }
    out
}

fn draw_dot(image: &mut RgbImage, (x, y): (f32, f32), radius: i64, colour: [u8; 3]) {
    let (cx, cy) = (x.floor() as i64, y.floor() as i64);
    for dy in -radius..=radius {
        for dx in -radius..=radius {
            let (px, py) = (cx + dx, cy + dy);
            if px >= 0 && py >= 0 && (px as usize) < image.width && (py as usize) < image.height {
                image.set_pixel(px as usize, py as usize, colour);
            }
        }
    }
}

fn draw_line(image: &mut RgbImage, a: (f32, f32), b: (f32, f32), colour: [u8; 3]) {
    let steps = ((b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil() as usize).clamp(1, 4096);
    for s in 0..=steps {
        let t = s as f32 / steps as f32;
        draw_dot(
            image,
            (a.0 + (b.0 - a.0) * t, a.1 + (b.1 - a.1) * t),
            0,
            colour,
        );
    }
}

impl fmt::Display for CheckReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "{} ({}): {} images, {}x{}, labels: {} AG3D (111 floats), {} GETAvatar (107)",
            self.path.display(),
            if self.zip { "zip" } else { "folder" },
            self.entries,
            self.resolution,
            self.resolution,
            self.ag3d_entries,
            self.entries - self.ag3d_entries
        )?;
        if !self.skipped.is_empty() {
            writeln!(f, "skipped {} bad entries:", self.skipped.len())?;
            for s in &self.skipped {
                writeln!(f, "  {s}")?;
            }
        }
        writeln!(f, "view yaw (relative to the body's facing direction):")?;
        let most = self.yaw_counts.iter().copied().max().unwrap_or(1).max(1);
        for (k, &count) in self.yaw_counts.iter().enumerate() {
            let centre = k as i32 * 45;
            let centre = if centre > 180 { centre - 360 } else { centre };
            writeln!(
                f,
                "  {:>11} {:>5}°  {:>6}  {:5.1}%  {}",
                SECTOR_NAMES[k],
                centre,
                count,
                100.0 * count as f64 / self.entries.max(1) as f64,
                "#".repeat((40 * count).div_ceil(most))
            )?;
        }
        writeln!(f, "scale:               {}", self.scale)?;
        writeln!(f, "camera distance (m): {}", self.camera_distance)?;
        writeln!(f, "vertical fov (deg):  {}", self.fov_degrees)?;
        writeln!(
            f,
            "pose spread (rad; mean rotation angle / spread of the axis-angle):"
        )?;
        let mut order: Vec<usize> = (0..NUM_JOINTS).collect();
        order.sort_by(|&a, &b| self.joint_spread[b].total_cmp(&self.joint_spread[a]));
        for row in order.chunks(4) {
            let cells: Vec<String> = row
                .iter()
                .map(|&j| {
                    format!(
                        "{:>14} {:.2}/{:.2}",
                        JOINT_NAMES[j], self.joint_angle_mean[j], self.joint_spread[j]
                    )
                })
                .collect();
            writeln!(f, "  {}", cells.join("  "))?;
        }
        let betas: Vec<String> = self.betas_std.iter().map(|s| format!("{s:.2}")).collect();
        writeln!(f, "betas std: [{}]", betas.join(", "))?;
        if let Some(sheet) = &self.sheet {
            writeln!(
                f,
                "contact sheet: {} (green: posed-body outline from the label; skeleton: \
                 red joints, orange left, blue right)",
                sheet.display()
            )?;
        }
        Ok(())
    }
}
