//! `avatargen bench data`: images per second the loader decodes and batches.
//!
//! The benchmark writes a throw-away dataset of photo-like PNGs (smooth shading plus
//! sensor-like noise, so they compress about as badly as photographs: about 1.5 bytes per
//! pixel, where flat synthetic renders compress 20x better and decode much faster) with
//! valid labels into the system's temporary folder, then times `BatchLoader` pulling
//! batches as fast as it can, and a single thread decoding alone for reference.

use crate::data::dataset::{Dataset, OpenOptions};
use crate::data::labels::{write_dataset_json, Label};
use crate::data::loader::{BatchLoader, LoaderOptions};
use crate::io::images::{write_png, RgbImage};
use anyhow::{Context, Result};
use avatargen_body::BodyPose;
use avatargen_geometry::camera::Camera;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

#[derive(Debug, Clone)]
pub struct BenchOptions {
    pub resolutions: Vec<usize>,
    /// Distinct images per resolution (the loader cycles over them).
    pub images: usize,
    pub batch_size: usize,
    /// Batches timed per resolution (after two warm-up batches).
    pub batches: usize,
    /// Decoding threads; `None`: the loader's default.
    pub workers: Option<usize>,
}

impl Default for BenchOptions {
    fn default() -> Self {
        BenchOptions {
            resolutions: vec![128, 512],
            images: 64,
            batch_size: 16,
            batches: 24,
            workers: None,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoaderThroughput {
    pub resolution: usize,
    pub workers: usize,
    pub batch_size: usize,
    /// Images per second delivered as batches (decode, flip, to tensor).
    pub images_per_second: f64,
    /// One thread decoding PNGs alone.
    pub decode_per_second_one_thread: f64,
    pub png_bytes_per_pixel: f64,
}

/// Runs the benchmark: one row per resolution.
pub fn bench_loader(options: &BenchOptions) -> Result<Vec<LoaderThroughput>> {
    let root = std::env::temp_dir().join(format!("avatargen-bench-data-{}", std::process::id()));
    let result = (|| {
        let mut out = Vec::new();
        for &resolution in &options.resolutions {
            let dir = root.join(format!("r{resolution}"));
            let bytes = write_bench_dataset(&dir, resolution, options.images.max(1))?;
            let dataset = Arc::new(Dataset::open(&dir, &OpenOptions::default())?);
            let decode = decode_rate(&dataset)?;
            let mut loader_options = LoaderOptions {
                batch_size: options.batch_size,
                ..LoaderOptions::default()
            };
            if let Some(w) = options.workers {
                loader_options.workers = w.max(1);
            }
            let mut loader = BatchLoader::new(Arc::clone(&dataset), &loader_options)?;
            for _ in 0..2 {
                loader.next_batch()?;
            }
            let start = Instant::now();
            for _ in 0..options.batches {
                loader.next_batch()?;
            }
            let seconds = start.elapsed().as_secs_f64();
            let result = LoaderThroughput {
                resolution,
                workers: loader_options.workers,
                batch_size: options.batch_size,
                images_per_second: (options.batches * options.batch_size) as f64 / seconds,
                decode_per_second_one_thread: decode,
                png_bytes_per_pixel: bytes as f64
                    / (options.images * resolution * resolution) as f64,
            };
            out.push(result);
        }
        Ok(out)
    })();
    let _ = std::fs::remove_dir_all(&root);
    result
}

/// Writes `count` photo-like images and labels; returns the PNG bytes written.
fn write_bench_dataset(dir: &Path, resolution: usize, count: usize) -> Result<u64> {
    let mut rng = ChaCha8Rng::seed_from_u64(resolution as u64);
    let mut labels = Vec::with_capacity(count);
    let mut bytes = 0;
    for i in 0..count {
        let r = resolution as f32;
        let phase: f32 = rng.gen_range(0.0..std::f32::consts::TAU);
        let mut data = Vec::with_capacity(resolution * resolution * 3);
        for y in 0..resolution {
            for x in 0..resolution {
                let (u, v) = (x as f32 / r, y as f32 / r);
                let base = 120.0 + 60.0 * (6.0 * u + phase).sin() * (4.0 * v).cos();
                for c in 0..3 {
                    let noise: f32 = rng.gen_range(-4.0..4.0);
                    data.push((base + 20.0 * c as f32 + noise).clamp(0.0, 255.0) as u8);
                }
            }
        }
        let name = format!("images/{i:08}.png");
        let path = dir.join(&name);
        write_png(&path, &RgbImage::new(resolution, resolution, data)?)?;
        bytes += std::fs::metadata(&path)?.len();
        let camera = Camera::orbit(rng.gen_range(-3.0..3.0), 0.05, 6.0, [0.0; 3], 20.0)?;
        labels.push((name, Label::new(&camera, BodyPose::default())));
    }
    write_dataset_json(&dir.join("dataset.json"), &labels)
        .with_context(|| format!("cannot write the benchmark dataset in {}", dir.display()))?;
    Ok(bytes)
}

fn decode_rate(dataset: &Dataset) -> Result<f64> {
    let mut reader = dataset.reader()?;
    let start = Instant::now();
    for i in 0..dataset.len() {
        dataset.read_image(&mut reader, i)?;
    }
    Ok(dataset.len() as f64 / start.elapsed().as_secs_f64())
}

impl LoaderThroughput {
    /// The row as one line of the report.
    pub fn line(&self) -> String {
        format!(
            "data loader {0}x{0}: {1:.0} images/s in batches of {2} ({3} decoding threads, \
             flip on); one thread decodes {4:.0} PNGs/s ({5:.2} bytes/pixel)",
            self.resolution,
            self.images_per_second,
            self.batch_size,
            self.workers,
            self.decode_per_second_one_thread,
            self.png_bytes_per_pixel
        )
    }
}
