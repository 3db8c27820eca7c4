//! Training snapshots: the EMA generator's images of fixed seeds (rows) with fixed
//! labels from the dataset (columns), the same every time, so grids can be compared.

use super::trainer::Trainer;
use crate::data::Dataset;
use crate::io::images::{grid, images_from_tensor, write_png};
use crate::model::{CameraLabel, GenerateOptions, GeneratorInput};
use anyhow::Result;
use std::path::Path;

/// The fixed labels of snapshot grids: the first entries of the dataset.
pub struct SnapshotInputs {
    pub cameras: Vec<CameraLabel>,
    pub bodies: Vec<Vec<f32>>,
}

impl SnapshotInputs {
    /// The labels of the first `count` entries (at least one).
    pub fn new(dataset: &Dataset, count: usize) -> Self {
        let n = count.min(dataset.len()).max(1);
        let entries = dataset.entries().iter().take(n);
        let (cameras, bodies) = entries
            .map(|e| (e.label.camera, e.label.body.to_vector()))
            .unzip();
        SnapshotInputs { cameras, bodies }
    }
}

/// Writes `snapshot_KKKKKK.png` (K: thousands of images seen) and `snapshot_latest.png`
/// into `out`: seeds 0..n in rows, the n fixed labels in columns.
pub fn write_snapshot(trainer: &Trainer, fixed: &SnapshotInputs, out: &Path) -> Result<()> {
    let n = fixed.cameras.len();
    let mut options = GenerateOptions::inference(&trainer.config, 1.0);
    options.render.resolution = trainer.neural_resolution();
    let mut tiles = Vec::new();
    for seed in 0..n as u64 {
        let input = GeneratorInput::from_seeds(
            &vec![seed; n],
            trainer.config.generator.z_dim,
            &fixed.cameras,
            &fixed.cameras,
            &fixed.bodies,
            trainer.device,
        )?;
        let output = tch::no_grad(|| trainer.ema.forward(&trainer.context, &input, &options))?;
        tiles.extend(images_from_tensor(&output.image)?);
    }
    let sheet = grid(&tiles, n, 2, [255, 255, 255])?;
    write_png(
        &out.join(format!("snapshot_{:06}.png", trainer.images_seen / 1000)),
        &sheet,
    )?;
    write_png(&out.join("snapshot_latest.png"), &sheet)
}
