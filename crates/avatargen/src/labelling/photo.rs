//! Reading people's photos as they have them: baseline and progressive JPEG, PNG (8 or
//! 16 bit, grey, alpha, palette) and WebP (lossy or lossless), through the `image`
//! crate. Grey becomes RGB, alpha is composited over white, the EXIF orientation of
//! phone photos is applied (so the person stands upright), and absurd sizes are refused
//! from the header, before anything is decoded.

use crate::io::images::RgbImage;
use anyhow::{anyhow, bail, Context, Result};
use image::{DynamicImage, ImageDecoder, ImageReader, Limits};
use std::path::{Path, PathBuf};

/// The largest side a photo may have.
pub const MAX_SIDE: u32 = 20_000;
/// The most pixels a photo may have.
pub const MAX_PIXELS: u64 = 100_000_000;

/// The extensions [`list_photos`] takes (case-insensitive).
pub const PHOTO_EXTENSIONS: [&str; 4] = ["jpg", "jpeg", "png", "webp"];

/// Decodes a photo to 8-bit RGB, upright as its EXIF orientation says. Errors name the
/// file.
pub fn read_photo(path: &Path) -> Result<RgbImage> {
    read(path).with_context(|| format!("cannot read the photo {}", path.display()))
}

fn read(path: &Path) -> Result<RgbImage> {
    let reader = ImageReader::open(path)?.with_guessed_format()?;
    if reader.format().is_none() {
        bail!("not a JPEG, PNG or WebP file");
    }
    let mut limits = Limits::default();
    limits.max_image_width = Some(MAX_SIDE);
    limits.max_image_height = Some(MAX_SIDE);
    // 100 megapixels of 16-bit RGBA, with room for the conversion.
    limits.max_alloc = Some(MAX_PIXELS * 8 + (64 << 20));
    let mut decoder = reader.into_decoder()?;
    let (w, h) = decoder.dimensions();
    if w > MAX_SIDE || h > MAX_SIDE || w as u64 * h as u64 > MAX_PIXELS {
        bail!(
            "the image is {w}x{h} pixels, more than {MAX_SIDE} per side or {} megapixels",
            MAX_PIXELS / 1_000_000
        );
    }
    decoder.set_limits(limits)?;
    let orientation = decoder.orientation()?;
    let mut image = DynamicImage::from_decoder(decoder)?;
    image.apply_orientation(orientation);
    let (w, h) = (image.width() as usize, image.height() as usize);
    let data = if image.color().has_alpha() {
        image
            .to_rgba8()
            .pixels()
            .flat_map(|p| {
                let a = p[3] as u32;
                [0, 1, 2].map(|c| ((p[c] as u32 * a + 255 * (255 - a) + 127) / 255) as u8)
            })
            .collect()
    } else {
        image.to_rgb8().into_raw()
    };
    RgbImage::new(w, h, data).map_err(|e| anyhow!("{e}"))
}

/// The photos in `dir` (jpg, jpeg, png, webp by extension, any case), sorted, not
/// recursive; an error when there are none.
pub fn list_photos(dir: &Path) -> Result<Vec<PathBuf>> {
    let entries =
        std::fs::read_dir(dir).with_context(|| format!("cannot list {}", dir.display()))?;
    let mut photos: Vec<PathBuf> = entries
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.is_file())
        .filter(|p| {
            p.extension().is_some_and(|e| {
                let e = e.to_string_lossy().to_ascii_lowercase();
                PHOTO_EXTENSIONS.contains(&e.as_str())
            })
        })
        .collect();
    photos.sort();
    if photos.is_empty() {
        bail!("no photos in {} (jpg, jpeg, png or webp)", dir.display());
    }
    Ok(photos)
}
