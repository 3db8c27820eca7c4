//! Pictures people look at: RGB images, PNG files, grids and GIF turntables.

use crate::io::atomic::write_atomic_with;
use anyhow::{bail, Context, Result};
use std::path::Path;

/// An 8-bit sRGB image, row-major, `height` rows of `width * 3` bytes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RgbImage {
    pub width: usize,
    pub height: usize,
    pub data: Vec<u8>,
}

impl RgbImage {
    pub fn new(width: usize, height: usize, data: Vec<u8>) -> Result<Self> {
        if data.len() != width * height * 3 {
            bail!(
                "an RGB image of {width}x{height} needs {} bytes, got {}",
                width * height * 3,
                data.len()
            );
        }
        Ok(RgbImage {
            width,
            height,
            data,
        })
    }

    pub fn filled(width: usize, height: usize, colour: [u8; 3]) -> Self {
        let data = colour
            .iter()
            .copied()
            .cycle()
            .take(width * height * 3)
            .collect();
        RgbImage {
            width,
            height,
            data,
        }
    }

    pub fn pixel(&self, x: usize, y: usize) -> [u8; 3] {
        let i = 3 * (y * self.width + x);
        [self.data[i], self.data[i + 1], self.data[i + 2]]
    }

    pub fn set_pixel(&mut self, x: usize, y: usize, colour: [u8; 3]) {
        let i = 3 * (y * self.width + x);
        self.data[i..i + 3].copy_from_slice(&colour);
    }

    /// Copies `other` with its top-left corner at (x, y), clipped to this image.
    pub fn paste(&mut self, other: &RgbImage, x: usize, y: usize) {
        for row in 0..other.height {
            let ty = y + row;
            if ty >= self.height {
                break;
            }
            let columns = other.width.min(self.width.saturating_sub(x));
            let src = 3 * row * other.width;
            let dst = 3 * (ty * self.width + x);
            self.data[dst..dst + 3 * columns].copy_from_slice(&other.data[src..src + 3 * columns]);
        }
    }
}

/// Lays equally sized images out in rows of `columns`, `gap` pixels apart on `background`.
pub fn grid(
    images: &[RgbImage],
    columns: usize,
    gap: usize,
    background: [u8; 3],
) -> Result<RgbImage> {
    let Some(first) = images.first() else {
        bail!("a grid needs at least one image");
    };
    if images
        .iter()
        .any(|i| i.width != first.width || i.height != first.height)
    {
        bail!("grid images must all be {}x{}", first.width, first.height);
    }
    let columns = columns.clamp(1, images.len());
    let rows = images.len().div_ceil(columns);
    let width = columns * first.width + (columns + 1) * gap;
    let height = rows * first.height + (rows + 1) * gap;
    let mut out = RgbImage::filled(width, height, background);
    for (i, image) in images.iter().enumerate() {
        let (r, c) = (i / columns, i % columns);
        out.paste(
            image,
            gap + c * (first.width + gap),
            gap + r * (first.height + gap),
        );
    }
    Ok(out)
}

/// Writes an RGB PNG atomically.
pub fn write_png(path: &Path, image: &RgbImage) -> Result<()> {
    write_atomic_with(path, |w| {
        let mut encoder = png::Encoder::new(w, image.width as u32, image.height as u32);
        encoder.set_color(png::ColorType::Rgb);
        encoder.set_depth(png::BitDepth::Eight);
        let mut writer = encoder.write_header()?;
        writer.write_image_data(&image.data)?;
        writer.finish()?;
        Ok(())
    })
    .with_context(|| format!("cannot write {}", path.display()))
}

/// Writes a single-channel 8-bit PNG (masks) atomically.
pub fn write_gray_png(path: &Path, width: usize, height: usize, data: &[u8]) -> Result<()> {
    if data.len() != width * height {
        bail!(
            "{}: a {width}x{height} mask needs {} bytes",
            path.display(),
            width * height
        );
    }
    write_atomic_with(path, |w| {
        let mut encoder = png::Encoder::new(w, width as u32, height as u32);
        encoder.set_color(png::ColorType::Grayscale);
        encoder.set_depth(png::BitDepth::Eight);
        let mut writer = encoder.write_header()?;
        writer.write_image_data(data)?;
        writer.finish()?;
        Ok(())
    })
    .with_context(|| format!("cannot write {}", path.display()))
}

/// Reads a PNG as 8-bit RGB (grey and alpha are converted), naming the file on error.
pub fn read_png(path: &Path) -> Result<RgbImage> {
    let file =
        std::fs::File::open(path).with_context(|| format!("cannot open {}", path.display()))?;
    let mut decoder = png::Decoder::new(std::io::BufReader::new(file));
    decoder.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
    let mut reader = decoder
        .read_info()
        .with_context(|| format!("{}: not a readable PNG", path.display()))?;
    let mut buffer = vec![0; reader.output_buffer_size()];
    let info = reader
        .next_frame(&mut buffer)
        .with_context(|| format!("{}: corrupt PNG data", path.display()))?;
    let (w, h) = (info.width as usize, info.height as usize);
    let channels = info.color_type.samples();
    let data: Vec<u8> = match channels {
        3 => buffer[..w * h * 3].to_vec(),
        4 => buffer[..w * h * 4]
            .chunks_exact(4)
            .flat_map(|p| [p[0], p[1], p[2]])
            .collect(),
        1 => buffer[..w * h].iter().flat_map(|&g| [g, g, g]).collect(),
        2 => buffer[..w * h * 2]
            .chunks_exact(2)
            .flat_map(|p| [p[0], p[0], p[0]])
            .collect(),
        n => bail!("{}: unsupported PNG with {n} channels", path.display()),
    };
    RgbImage::new(w, h, data)
}

/// Writes an animated, looping GIF (one frame per image, `delay_ms` each) atomically.
pub fn write_gif(path: &Path, frames: &[RgbImage], delay_ms: u16) -> Result<()> {
    let Some(first) = frames.first() else {
        bail!("{}: a GIF needs at least one frame", path.display());
    };
    if frames
        .iter()
        .any(|f| f.width != first.width || f.height != first.height)
    {
        bail!(
            "{}: GIF frames must all be {}x{}",
            path.display(),
            first.width,
            first.height
        );
    }
    write_atomic_with(path, |w| {
        let mut encoder = gif::Encoder::new(w, first.width as u16, first.height as u16, &[])?;
        encoder.set_repeat(gif::Repeat::Infinite)?;
        for image in frames {
            // Speed 10 of 30: good palettes for renders in well under a second a frame.
            let mut frame = gif::Frame::from_rgb_speed(
                first.width as u16,
                first.height as u16,
                &image.data,
                10,
            );
            frame.delay = delay_ms.div_ceil(10);
            encoder.write_frame(&frame)?;
        }
        Ok(())
    })
    .with_context(|| format!("cannot write {}", path.display()))
}

/// Images from a (B, 3, H, W) tensor in [−1, 1] (the networks' range), clamped.
pub fn images_from_tensor(batch: &tch::Tensor) -> Result<Vec<RgbImage>> {
    let t = ((batch
        .detach()
        .to_device(tch::Device::Cpu)
        .to_kind(tch::Kind::Float)
        + 1.0)
        * 127.5)
        .clamp(0.0, 255.0)
        .round()
        .to_kind(tch::Kind::Uint8)
        .permute([0, 2, 3, 1])
        .contiguous();
    let size = t.size();
    let (b, h, w) = (size[0] as usize, size[1] as usize, size[2] as usize);
    let mut data = vec![0u8; b * h * w * 3];
    t.view([-1]).copy_data(&mut data, b * h * w * 3);
    data.chunks_exact(h * w * 3)
        .map(|c| RgbImage::new(w, h, c.to_vec()))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn png_round_trip_and_grid_layout() {
        let dir = tempfile::tempdir().unwrap();
        let mut a = RgbImage::filled(3, 2, [10, 20, 30]);
        a.set_pixel(2, 1, [200, 100, 0]);
        let b = RgbImage::filled(3, 2, [1, 2, 3]);
        let path = dir.path().join("a.png");
        write_png(&path, &a).unwrap();
        assert_eq!(read_png(&path).unwrap(), a);
        let g = grid(&[a.clone(), b.clone(), a.clone()], 2, 1, [255, 255, 255]).unwrap();
        assert_eq!((g.width, g.height), (2 * 3 + 3, 2 * 2 + 3));
        assert_eq!(g.pixel(1, 1), [10, 20, 30]);
        assert_eq!(g.pixel(5, 1), [1, 2, 3]);
        assert_eq!(g.pixel(0, 0), [255, 255, 255]);
        assert_eq!(g.pixel(1 + 2, 1 + 1), [200, 100, 0]);
        // Third image starts the second row.
        assert_eq!(g.pixel(1, 2 + 2), [10, 20, 30]);
        assert_eq!(g.pixel(5, 4), [255, 255, 255]);
    }

    #[test]
    fn gif_has_header_and_frames() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.gif");
        let frames = vec![
            RgbImage::filled(4, 4, [255, 0, 0]),
            RgbImage::filled(4, 4, [0, 0, 255]),
        ];
        write_gif(&path, &frames, 100).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(&bytes[..6], b"GIF89a");
        let mut decoder = gif::DecodeOptions::new();
        decoder.set_color_output(gif::ColorOutput::RGBA);
        let mut d = decoder.read_info(std::io::Cursor::new(bytes)).unwrap();
        let mut count = 0;
        while let Some(frame) = d.read_next_frame().unwrap() {
            let first = &frame.buffer[..3];
            let expected: &[u8] = if count == 0 {
                &[255, 0, 0]
            } else {
                &[0, 0, 255]
            };
            assert_eq!(first, expected);
            count += 1;
        }
        assert_eq!(count, 2);
    }

    #[test]
    fn unreadable_png_names_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("broken.png");
        std::fs::write(&path, b"definitely not png").unwrap();
        let e = read_png(&path).unwrap_err().to_string();
        assert!(e.contains("broken.png"), "{e}");
    }
}
