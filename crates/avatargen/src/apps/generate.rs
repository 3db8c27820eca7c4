//! `avatargen generate`: avatars of several seeds from many views, as a PNG grid (rows
//! seeds, columns views) and a turntable GIF per seed.

use super::cameras::turntable_cameras;
use crate::io::images::{grid, images_from_tensor, write_gif, write_png, RgbImage};
use crate::model::{GenerateOptions, LoadedGenerator};
use anyhow::{Context, Result};
use avatargen_body::BodyPose;
use avatargen_geometry::camera::Camera;
use indicatif::{ProgressBar, ProgressStyle};
use std::path::{Path, PathBuf};

#[derive(Debug, Clone)]
pub struct GenerateRequest {
    pub seeds: Vec<u64>,
    pub views: usize,
    pub pose: BodyPose,
    pub truncation: f64,
    /// Frames of each turntable GIF (0: none).
    pub gif_frames: usize,
    pub out: PathBuf,
}

/// The most seeds, views and GIF frames one `generate` renders.
pub const MAX_SEEDS: usize = 10_000;
pub const MAX_VIEWS: usize = 64;
pub const MAX_GIF_FRAMES: usize = 360;

/// Parses `0-7`, `3`, or `1,4,9` (and mixes such as `0-3,10`).
pub fn parse_seeds(spec: &str) -> Result<Vec<u64>> {
    let mut seeds = Vec::new();
    for part in spec.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        let parse = |s: &str| {
            s.trim()
                .parse::<u64>()
                .with_context(|| format!("--seeds: `{s}` is not a seed"))
        };
        match part.split_once('-') {
            Some((a, b)) => {
                let (a, b) = (parse(a)?, parse(b)?);
                anyhow::ensure!(a <= b, "--seeds: bad range `{part}`");
                anyhow::ensure!(
                    b - a < MAX_SEEDS as u64,
                    "--seeds: `{part}` is more than the {MAX_SEEDS} seeds one call renders"
                );
                seeds.extend(a..=b);
            }
            None => seeds.push(parse(part)?),
        }
    }
    anyhow::ensure!(!seeds.is_empty(), "--seeds: no seeds in `{spec}`");
    anyhow::ensure!(
        seeds.len() <= MAX_SEEDS,
        "--seeds: {} seeds, more than the {MAX_SEEDS} one call renders",
        seeds.len()
    );
    Ok(seeds)
}

/// Renders `seed` from each camera (in chunks, to bound memory).
pub fn render_views(
    model: &LoadedGenerator,
    seed: u64,
    pose: &BodyPose,
    cameras: &[Camera],
    truncation: f64,
) -> Result<Vec<RgbImage>> {
    let options = GenerateOptions::inference(model.config(), truncation);
    let front = &cameras[0];
    let mut images = Vec::with_capacity(cameras.len());
    for chunk in cameras.chunks(4) {
        let out = model.render_seed(seed, pose, front, chunk, &options)?;
        images.extend(images_from_tensor(&out.image)?);
    }
    Ok(images)
}

/// Writes `grid.png` (and the turntable GIFs) into `request.out`; returns the grid's path.
pub fn run(model: &LoadedGenerator, request: &GenerateRequest) -> Result<PathBuf> {
    anyhow::ensure!(
        (1..=MAX_VIEWS).contains(&request.views),
        "--views {} is outside 1..={MAX_VIEWS}",
        request.views
    );
    anyhow::ensure!(
        request.gif_frames <= MAX_GIF_FRAMES,
        "--gif-frames {} is more than {MAX_GIF_FRAMES}",
        request.gif_frames
    );
    anyhow::ensure!(
        request.seeds.len() <= MAX_SEEDS,
        "{} seeds, more than the {MAX_SEEDS} one call renders",
        request.seeds.len()
    );
    std::fs::create_dir_all(&request.out)
        .with_context(|| format!("cannot create {}", request.out.display()))?;
    let views = request.views.max(1);
    let frames = request.gif_frames;
    let total = request.seeds.len() * (views + frames);
    let bar = ProgressBar::new(total as u64).with_style(ProgressStyle::with_template(
        "generate {bar:40} {pos}/{len} views [{elapsed}<{eta}]",
    )?);
    let view_cameras = turntable_cameras(&model.context.model, &request.pose, views)?;
    let gif_cameras = if frames > 0 {
        turntable_cameras(&model.context.model, &request.pose, frames)?
    } else {
        vec![]
    };
    let mut tiles = Vec::new();
    for &seed in &request.seeds {
        tiles.extend(render_views(
            model,
            seed,
            &request.pose,
            &view_cameras,
            request.truncation,
        )?);
        bar.inc(views as u64);
        if frames > 0 {
            let frames =
                render_views(model, seed, &request.pose, &gif_cameras, request.truncation)?;
            bar.inc(frames.len() as u64);
            write_gif(&gif_path(&request.out, seed), &frames, 80)?;
        }
    }
    bar.finish_and_clear();
    let path = request.out.join("grid.png");
    write_png(&path, &grid(&tiles, views, 2, [255, 255, 255])?)?;
    Ok(path)
}

pub fn gif_path(dir: &Path, seed: u64) -> PathBuf {
    dir.join(format!("turntable_seed{seed:04}.gif"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seed_specs() {
        assert_eq!(parse_seeds("0-3").unwrap(), vec![0, 1, 2, 3]);
        assert_eq!(parse_seeds("5").unwrap(), vec![5]);
        assert_eq!(parse_seeds("1,4-5").unwrap(), vec![1, 4, 5]);
        assert!(parse_seeds("3-1").is_err());
        assert!(parse_seeds("x").is_err());
        assert!(parse_seeds("0-99999").is_err());
        assert_eq!(parse_seeds("0-9999").unwrap().len(), MAX_SEEDS);
    }
}
