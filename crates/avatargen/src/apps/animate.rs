//! `avatargen animate`: one identity driven by a motion (paper sec. 4.3, re-animation).
//! The seed's tri-plane is synthesised once and every frame only poses and renders it, in
//! batches; the frames become a looping GIF, a contact sheet and, where `ffmpeg` is on
//! PATH, an MP4.

use super::cameras::{
    framing_camera, framing_distance, portrait_camera, posed_bounds, FRAMING_FOV,
};
use crate::io::images::{grid, images_from_tensor, write_gif, write_png, RgbImage};
use crate::model::{latent, GenerateOptions, LoadedGenerator};
use anyhow::{bail, ensure, Context, Result};
use avatargen_body::{BodyModel, BodyPose, BuiltinMotion, Motion};
use avatargen_geometry::camera::Camera;
use avatargen_geometry::vec3;
use indicatif::{ProgressBar, ProgressStyle};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Instant;
use tch::Tensor;

/// Frames rendered per forward pass unless asked otherwise.
pub const DEFAULT_BATCH: usize = 4;
/// The most frames one forward pass may render.
pub const MAX_BATCH: usize = 64;

/// How the camera moves over the motion.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CameraPath {
    /// One camera at `yaw` that holds the body in every frame.
    Fixed { yaw: f32 },
    /// A full circle around the body over the motion, starting at `yaw`, following the
    /// body's root across the ground at a constant distance.
    Orbit { yaw: f32 },
}

/// Whose avatar is animated.
#[derive(Debug)]
pub enum Identity {
    /// A seed's latent through the mapping network, truncated towards the average w.
    Seed { seed: u64, truncation: f64 },
    /// Given ws (1, num_ws, w_dim), as `invert` recovers them from a photo.
    Latent(Tensor),
}

#[derive(Debug)]
pub struct AnimateRequest {
    pub identity: Identity,
    /// The motion at the frame rate of the output.
    pub motion: Motion,
    pub camera: CameraPath,
    /// Frames per forward pass.
    pub batch: usize,
    pub out: PathBuf,
    /// Also write an MP4 when `ffmpeg` is on PATH.
    pub mp4: bool,
}

#[derive(Debug, Clone)]
pub struct AnimateReport {
    pub frames: usize,
    pub gif: PathBuf,
    /// Up to eight frames, evenly spaced, side by side.
    pub contact_sheet: PathBuf,
    pub mp4: Option<PathBuf>,
    /// Why there is no MP4, when one was asked for.
    pub mp4_note: Option<String>,
    /// Seconds spent rendering (synthesis included) and the frames per second that gives.
    pub render_seconds: f64,
    pub frames_per_second: f64,
}

/// The motion a `--motion` argument names: a built-in (`walk`, `turn`, `wave`) made at
/// `fps`, or a file ([`Motion::load`]) resampled to `fps`.
pub fn resolve_motion(spec: &str, body_model: &BodyModel, fps: f64) -> Result<Motion> {
    if let Some(builtin) = BuiltinMotion::from_name(spec) {
        return Ok(builtin.motion(fps)?);
    }
    let path = Path::new(spec);
    ensure!(
        path.is_file(),
        "--motion: `{spec}` is neither a built-in motion (walk, turn, wave) nor a file"
    );
    // AMASS turns its frames about the pelvis of the body they will drive.
    let motion = Motion::load(path, super::rig::rest_joints(body_model)[0])?;
    motion
        .resampled(fps)
        .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))
}

/// A camera per frame that keeps the body of every frame in view.
pub fn motion_cameras(
    body_model: &BodyModel,
    frames: &[BodyPose],
    path: CameraPath,
) -> Result<Vec<Camera>> {
    let bounds = posed_bounds(body_model, frames)?;
    let union = bounds
        .iter()
        .copied()
        .reduce(|a, b| (vec3::min(a.0, b.0), vec3::max(a.1, b.1)))
        .context("a motion needs at least one frame")?;
    match path {
        CameraPath::Fixed { yaw } => {
            let camera = framing_camera(union, yaw)?;
            Ok(vec![camera; frames.len()])
        }
        CameraPath::Orbit { yaw } => {
            // The farthest any single frame needs, so the body keeps its size; the
            // height of the whole motion, so it does not bob.
            let distance = bounds
                .iter()
                .map(|&b| framing_distance(b))
                .fold(0.0f32, f32::max);
            let height = 0.5 * (union.0[1] + union.1[1]);
            let n = frames.len() as f32;
            bounds
                .iter()
                .enumerate()
                .map(|(k, &(lo, hi))| {
                    let centre = [0.5 * (lo[0] + hi[0]), height, 0.5 * (lo[2] + hi[2])];
                    let turn = yaw + k as f32 / n * std::f32::consts::TAU;
                    Ok(Camera::orbit(turn, 0.05, distance, centre, FRAMING_FOV)?)
                })
                .collect()
        }
    }
}

/// Renders the animation and writes `animation.gif`, `frames.png` and (with ffmpeg)
/// `animation.mp4` into `request.out`.
pub fn run(model: &LoadedGenerator, request: &AnimateRequest) -> Result<AnimateReport> {
    let frames = &request.motion.frames;
    ensure!(!frames.is_empty(), "animate: the motion has no frames");
    ensure!(
        (1..=MAX_BATCH).contains(&request.batch),
        "--batch {} is outside 1..={MAX_BATCH}",
        request.batch
    );
    std::fs::create_dir_all(&request.out)
        .with_context(|| format!("cannot create {}", request.out.display()))?;
    let body_model = &model.context.model;
    let cameras = motion_cameras(body_model, frames, request.camera)?;
    // The mapping network sees the portrait front camera of the first frame, as
    // `generate` conditions on its front view: one identity for the whole motion.
    let conditioning = portrait_camera(posed_bounds(body_model, &frames[..1])?[0], 0.0)?;
    let bar = ProgressBar::new(frames.len() as u64).with_style(ProgressStyle::with_template(
        "animate {bar:40} {pos}/{len} frames [{elapsed}<{eta}]",
    )?);
    let started = Instant::now();
    let ws = match &request.identity {
        Identity::Seed { seed, truncation } => seed_ws(model, *seed, &conditioning, *truncation),
        Identity::Latent(ws) => ws.shallow_clone(),
    };
    let images = render_ws(model, &ws, frames, &cameras, request.batch, Some(&bar))?;
    let render_seconds = started.elapsed().as_secs_f64();
    bar.finish_and_clear();

    let gif = request.out.join("animation.gif");
    let delay_ms = (1000.0 / request.motion.fps).round().clamp(10.0, 65_000.0) as u16;
    write_gif(&gif, &images, delay_ms)?;
    let contact_sheet = request.out.join("frames.png");
    let picks: Vec<RgbImage> = spread(images.len(), 8)
        .into_iter()
        .map(|i| images[i].clone())
        .collect();
    write_png(
        &contact_sheet,
        &grid(&picks, picks.len(), 2, [255, 255, 255])?,
    )?;
    let (mp4, mp4_note) = if request.mp4 {
        let path = request.out.join("animation.mp4");
        match write_mp4(&path, &images, request.motion.fps) {
            Ok(()) => (Some(path), None),
            Err(e) => (None, Some(format!("{e:#}"))),
        }
    } else {
        (None, None)
    };
    Ok(AnimateReport {
        frames: images.len(),
        gif,
        contact_sheet,
        mp4,
        mp4_note,
        render_seconds,
        frames_per_second: images.len() as f64 / render_seconds.max(1e-9),
    })
}

/// The ws (1, num_ws, w_dim) of `seed` conditioned on `conditioning`, as
/// [`LoadedGenerator::render_seed`] maps them.
pub fn seed_ws(
    model: &LoadedGenerator,
    seed: u64,
    conditioning: &Camera,
    truncation: f64,
) -> Tensor {
    let device = model.device();
    let z = latent(seed, model.config().generator.z_dim)
        .view([1, -1])
        .to_device(device);
    let c = Tensor::from_slice(&conditioning.to_label())
        .view([1, -1])
        .to_device(device);
    tch::no_grad(|| model.generator.map(&z, &c, truncation, false))
}

/// The images of one identity, ws (1, num_ws, w_dim), in `poses` from `cameras` (one
/// each), `batch` frames a pass from one synthesis of its tri-plane: the same images as
/// [`LoadedGenerator::render_seed`] gives pose by pose.
pub fn render_ws(
    model: &LoadedGenerator,
    ws: &Tensor,
    poses: &[BodyPose],
    cameras: &[Camera],
    batch: usize,
    bar: Option<&ProgressBar>,
) -> Result<Vec<RgbImage>> {
    ensure!(
        poses.len() == cameras.len(),
        "{} poses but {} cameras",
        poses.len(),
        cameras.len()
    );
    ensure!(
        (1..=MAX_BATCH).contains(&batch),
        "--batch {batch} is outside 1..={MAX_BATCH}"
    );
    let device = model.device();
    let generator = &model.generator;
    let options = GenerateOptions::inference(model.config(), 1.0);
    tch::no_grad(|| -> Result<Vec<RgbImage>> {
        let ws = ws.to_device(device);
        let planes = generator.triplane(&ws, options.noise);
        let mut images = Vec::with_capacity(poses.len());
        for (pose_chunk, camera_chunk) in poses.chunks(batch).zip(cameras.chunks(batch)) {
            let b = pose_chunk.len() as i64;
            let bodies: Vec<f32> = pose_chunk.iter().flat_map(BodyPose::to_vector).collect();
            let views: Vec<f32> = camera_chunk.iter().flat_map(Camera::to_label).collect();
            let out = generator.render_planes(
                &model.context,
                ws.expand([b, -1, -1], false),
                planes.expand([b, -1, -1, -1, -1], false),
                &Tensor::from_slice(&bodies).view([b, -1]).to_device(device),
                &Tensor::from_slice(&views).view([b, -1]).to_device(device),
                &options,
            )?;
            images.extend(images_from_tensor(&out.image)?);
            if let Some(bar) = bar {
                bar.inc(b as u64);
            }
        }
        Ok(images)
    })
}

/// `count` indices spread evenly over `0..n`, first and last included.
fn spread(n: usize, count: usize) -> Vec<usize> {
    if n <= count {
        return (0..n).collect();
    }
    (0..count).map(|i| i * (n - 1) / (count - 1)).collect()
}

/// Encodes the frames with the `ffmpeg` on PATH (H.264 where it has it), through a
/// temporary file renamed into place.
pub fn write_mp4(path: &Path, frames: &[RgbImage], fps: f64) -> Result<()> {
    let Some(first) = frames.first() else {
        bail!("{}: an MP4 needs at least one frame", path.display());
    };
    let available = Command::new("ffmpeg")
        .arg("-version")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .map(|s| s.success())
        .unwrap_or(false);
    ensure!(
        available,
        "no MP4: ffmpeg is not on PATH (install it, e.g. `apt install ffmpeg`); the GIF has the same frames"
    );
    let temporary = path.with_extension("mp4.tmp");
    let mut child = Command::new("ffmpeg")
        .args([
            "-y",
            "-loglevel",
            "error",
            "-f",
            "rawvideo",
            "-pix_fmt",
            "rgb24",
        ])
        .args(["-s", &format!("{}x{}", first.width, first.height)])
        .args(["-r", &format!("{fps}"), "-i", "-"])
        // yuv420p (what players expect) needs even sides.
        .args([
            "-vf",
            "pad=ceil(iw/2)*2:ceil(ih/2)*2",
            "-pix_fmt",
            "yuv420p",
            "-f",
            "mp4",
        ])
        .arg(&temporary)
        .stdin(Stdio::piped())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .context("cannot start ffmpeg")?;
    {
        let mut stdin = child.stdin.take().context("ffmpeg has no stdin")?;
        for frame in frames {
            stdin
                .write_all(&frame.data)
                .context("ffmpeg stopped reading frames")?;
        }
    }
    let output = child.wait_with_output().context("ffmpeg did not finish")?;
    if !output.status.success() {
        let _ = std::fs::remove_file(&temporary);
        bail!(
            "ffmpeg failed writing {}: {}",
            path.display(),
            String::from_utf8_lossy(&output.stderr).trim()
        );
    }
    std::fs::rename(&temporary, path)
        .with_context(|| format!("cannot move {} into place", path.display()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spread_picks_the_ends_and_even_steps() {
        assert_eq!(spread(3, 8), vec![0, 1, 2]);
        assert_eq!(spread(15, 8), vec![0, 2, 4, 6, 8, 10, 12, 14]);
        assert_eq!(spread(100, 2), vec![0, 99]);
    }
}
