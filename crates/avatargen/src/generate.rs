//! `avatargen generate`: avatars of several seeds from many views, as a PNG grid (rows
//! seeds, columns views) and a turntable GIF per seed.

use crate::generator::GenerateOptions;
use crate::image_io::{grid, images_from_tensor, write_gif, write_png, RgbImage};
use crate::model::{portrait_camera, GeneratorModel};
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
                anyhow::ensure!(a <= b && b - a < 100_000, "--seeds: bad range `{part}`");
                seeds.extend(a..=b);
            }
            None => seeds.push(parse(part)?),
        }
    }
    anyhow::ensure!(!seeds.is_empty(), "--seeds: no seeds in `{spec}`");
    Ok(seeds)
}

/// The cameras of a turntable of `count` views around the posed body, from the front.
pub fn turntable_cameras(
    model: &GeneratorModel,
    pose: &BodyPose,
    count: usize,
) -> Result<Vec<Camera>> {
    // Only the posed body's bounds are needed: no spatial trees.
    let body_model = &model.context.model;
    let params = avatargen_body::BodyParams::from_poses(
        std::slice::from_ref(pose),
        body_model.num_betas(),
        body_model.device(),
        tch::Kind::Float,
    );
    let vertices = tch::no_grad(|| body_model.forward(&params).vertices.get(0));
    let bounds =
        avatargen_geometry::vec3::bounds(&avatargen_body::model::tensor_to_points(&vertices));
    (0..count)
        .map(|i| portrait_camera(bounds, i as f32 / count as f32 * std::f32::consts::TAU))
        .collect()
}

/// Renders `seed` from each camera (in chunks, to bound memory).
pub fn render_views(
    model: &GeneratorModel,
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

pub fn run(model: &GeneratorModel, request: &GenerateRequest) -> Result<()> {
    std::fs::create_dir_all(&request.out)
        .with_context(|| format!("cannot create {}", request.out.display()))?;
    let views = request.views.max(1);
    let frames = request.gif_frames;
    let total = request.seeds.len() * (views + frames);
    let bar = ProgressBar::new(total as u64).with_style(ProgressStyle::with_template(
        "generate {bar:40} {pos}/{len} views [{elapsed}<{eta}]",
    )?);
    let view_cameras = turntable_cameras(model, &request.pose, views)?;
    let gif_cameras = if frames > 0 {
        turntable_cameras(model, &request.pose, frames)?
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
    write_png(
        &request.out.join("grid.png"),
        &grid(&tiles, views, 2, [255, 255, 255])?,
    )?;
    eprintln!(
        "wrote {} ({} seeds x {views} views{})",
        request.out.join("grid.png").display(),
        request.seeds.len(),
        if frames > 0 { ", turntable GIFs" } else { "" }
    );
    Ok(())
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
    }
}
