//! Alignment and crop of a labelled photo: a square centred on the fitted body, the body
//! filling a fixed fraction of it, resized to the dataset's resolution, the background
//! replaced from the person mask. The crop's corner and side are whole pixels, so the
//! camera's intrinsics follow it exactly ([`super::camera_space::PixelCamera::cropped`]).

use super::camera_space::{label_from_camera_space, rest_pelvis, CameraSpaceBody};
use crate::data::labels::Label;
use crate::io::images::RgbImage;
use crate::keypoints::person::Mask;
use anyhow::{ensure, Context, Result};
use avatargen_body::tensors::tensor_to_vec_f32;
use avatargen_body::{BodyModel, BodyParams};
use image::imageops::{resize, FilterType};
use tch::{Device, Kind};

/// Fraction of the crop's side the body's larger extent fills: the middle of the
/// synthetic data's 80–94% (`data/synth/camera_sampler.rs`), so labelled photos frame
/// people as the synthetic sets do.
pub const BODY_FILL: f64 = 0.87;

/// What replaces the background.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Background {
    /// White, blended by the mask (the paper removes backgrounds).
    White,
    /// The photo's own.
    Keep,
}

impl std::str::FromStr for Background {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "white" => Ok(Background::White),
            "keep" => Ok(Background::Keep),
            other => Err(format!("unknown background {other:?} (white or keep)")),
        }
    }
}

/// A square crop in whole image pixels (it may reach outside the image).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Crop {
    pub x0: i64,
    pub y0: i64,
    pub side: i64,
}

/// The crop centred on the box of `points` (image pixels) whose side the box's larger
/// extent fills `fill` of; `None` for no points or a degenerate box.
pub fn crop_around(points: &[[f64; 2]], fill: f64) -> Option<Crop> {
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for p in points
        .iter()
        .filter(|p| p[0].is_finite() && p[1].is_finite())
    {
        for c in 0..2 {
            lo[c] = lo[c].min(p[c]);
            hi[c] = hi[c].max(p[c]);
        }
    }
    let extent = (hi[0] - lo[0]).max(hi[1] - lo[1]);
    if !(extent.is_finite() && extent >= 1.0) {
        return None;
    }
    let side = (extent / fill).round().max(1.0);
    let centre = [(lo[0] + hi[0]) / 2.0, (lo[1] + hi[1]) / 2.0];
    Some(Crop {
        x0: (centre[0] - side / 2.0).round() as i64,
        y0: (centre[1] - side / 2.0).round() as i64,
        side: side as i64,
    })
}

/// The crop cut out (white outside the photo), the background replaced as asked, and
/// resized to `resolution`² with a Lanczos filter.
pub fn crop_photo(
    photo: &RgbImage,
    mask: Option<&Mask>,
    crop: Crop,
    background: Background,
    resolution: usize,
) -> Result<RgbImage> {
    ensure!(crop.side > 0, "empty crop");
    ensure!(
        crop.side <= 32_768,
        "a crop of {} px is larger than any photo this accepts",
        crop.side
    );
    if let Some(m) = mask {
        ensure!(
            m.width == photo.width
                && m.height == photo.height
                && m.data.len() == m.width * m.height,
            "the mask is {}x{}, the photo {}x{}",
            m.width,
            m.height,
            photo.width,
            photo.height
        );
    }
    let side = crop.side as u32;
    let mut cut = image::RgbImage::from_pixel(side, side, image::Rgb([255, 255, 255]));
    for (x, y, pixel) in cut.enumerate_pixels_mut() {
        let (px, py) = (crop.x0 + x as i64, crop.y0 + y as i64);
        if px < 0 || py < 0 || px >= photo.width as i64 || py >= photo.height as i64 {
            continue;
        }
        let (px, py) = (px as usize, py as usize);
        let colour = photo.pixel(px, py);
        let alpha = match (background, mask) {
            (Background::White, Some(m)) => m.data[py * m.width + px].clamp(0.0, 1.0),
            _ => 1.0,
        };
        *pixel =
            image::Rgb(colour.map(|c| (c as f32 * alpha + 255.0 * (1.0 - alpha)).round() as u8));
    }
    let out = resize(
        &cut,
        resolution as u32,
        resolution as u32,
        FilterType::Lanczos3,
    );
    RgbImage::new(resolution, resolution, out.into_raw())
}

/// A photo aligned around a body seen by its camera: the crop framing the body's projected
/// mesh, cut and resized, and the label that renders the body there.
pub fn align_to_body(
    model: &BodyModel,
    photo: &RgbImage,
    mask: Option<&Mask>,
    body: &CameraSpaceBody,
    fill: f64,
    background: Background,
    resolution: usize,
) -> Result<(RgbImage, Label)> {
    let params =
        BodyParams::from_poses(&[body.pose()], model.num_betas(), Device::Cpu, Kind::Float);
    let vertices = tensor_to_vec_f32(&model.forward(&params).vertices);
    let projected: Vec<[f64; 2]> = vertices
        .chunks(3)
        .map(|v| body.camera.project([v[0] as f64, v[1] as f64, v[2] as f64]))
        .collect();
    let crop = crop_around(&projected, fill).context("the body projects to nothing")?;
    let image = crop_photo(photo, mask, crop, background, resolution)?;
    let mut cropped = body.clone();
    cropped.camera = body.camera.cropped(
        crop.x0 as f64,
        crop.y0 as f64,
        crop.side as f64,
        crop.side as f64,
        resolution,
        resolution,
    );
    let label = label_from_camera_space(&cropped, rest_pelvis(model, &body.betas))?;
    Ok((image, label))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_crop_is_centred_and_the_body_fills_its_fraction() {
        let crop = crop_around(&[[100.0, 50.0], [160.0, 350.0]], 0.75).unwrap();
        assert_eq!(crop.side, 400);
        assert_eq!((crop.x0, crop.y0), (-70, 0));
        assert!(crop_around(&[], 0.8).is_none());
        assert!(crop_around(&[[3.0, 3.0]], 0.8).is_none());
    }

    #[test]
    fn cropping_moves_pixels_as_the_crop_says_and_masks_to_white() {
        // A 40 × 30 photo, one red pixel at (25, 12); a crop of side 20 from (20, 5) kept at
        // its size puts it at (5, 7).
        let mut photo = RgbImage::filled(40, 30, [0, 0, 255]);
        photo.set_pixel(25, 12, [255, 0, 0]);
        let crop = Crop {
            x0: 20,
            y0: 5,
            side: 20,
        };
        let out = crop_photo(&photo, None, crop, Background::Keep, 20).unwrap();
        assert_eq!(out.pixel(5, 7), [255, 0, 0]);
        assert_eq!(out.pixel(0, 0), [0, 0, 255]);
        // Outside the photo is white.
        let crop = Crop {
            x0: 30,
            y0: -5,
            side: 20,
        };
        let out = crop_photo(&photo, None, crop, Background::Keep, 20).unwrap();
        assert_eq!(out.pixel(15, 15), [255, 255, 255]);
        assert_eq!(out.pixel(2, 10), [0, 0, 255]);
        // A mask that is zero everywhere but the red pixel leaves only it.
        let mut data = vec![0.0; 40 * 30];
        data[12 * 40 + 25] = 1.0;
        let mask = Mask {
            width: 40,
            height: 30,
            data,
        };
        let crop = Crop {
            x0: 20,
            y0: 5,
            side: 20,
        };
        let out = crop_photo(&photo, Some(&mask), crop, Background::White, 20).unwrap();
        assert_eq!(out.pixel(5, 7), [255, 0, 0]);
        assert_eq!(out.pixel(0, 0), [255, 255, 255]);
    }
}
