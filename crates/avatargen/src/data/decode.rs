//! Image decoding from bytes (PNG or JPEG, told apart by their signatures, not by the
//! file name): full decodes to 8-bit RGB, and header-only size reads for quick checks.

use crate::io::images::RgbImage;
use std::io::Cursor;

const PNG_SIGNATURE: &[u8] = &[0x89, b'P', b'N', b'G', b'\r', b'\n', 0x1a, b'\n'];
const JPEG_SIGNATURE: &[u8] = &[0xff, 0xd8, 0xff];

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ImageFormat {
    Png,
    Jpeg,
}

/// The format of encoded image bytes, from their first bytes.
pub fn sniff(bytes: &[u8]) -> Result<ImageFormat, String> {
    if bytes.starts_with(PNG_SIGNATURE) {
        Ok(ImageFormat::Png)
    } else if bytes.starts_with(JPEG_SIGNATURE) {
        Ok(ImageFormat::Jpeg)
    } else if bytes.is_empty() {
        Err("the file is empty".into())
    } else {
        Err("neither a PNG nor a JPEG file".into())
    }
}

/// Width and height from the header only.
pub fn image_size(bytes: &[u8]) -> Result<(usize, usize), String> {
    match sniff(bytes)? {
        ImageFormat::Png => {
            let reader = png::Decoder::new(Cursor::new(bytes))
                .read_info()
                .map_err(|e| format!("bad PNG header: {e}"))?;
            let info = reader.info();
            Ok((info.width as usize, info.height as usize))
        }
        ImageFormat::Jpeg => {
            let mut decoder = jpeg_decoder::Decoder::new(Cursor::new(bytes));
            decoder
                .read_info()
                .map_err(|e| format!("bad JPEG header: {e}"))?;
            let info = decoder.info().ok_or("bad JPEG header")?;
            Ok((info.width as usize, info.height as usize))
        }
    }
}

/// Decodes to 8-bit RGB (grey, alpha, palette, 16-bit and CMYK are converted; alpha is
/// dropped, as EG3D's loader does).
pub fn decode_image(bytes: &[u8]) -> Result<RgbImage, String> {
    match sniff(bytes)? {
        ImageFormat::Png => decode_png(bytes),
        ImageFormat::Jpeg => decode_jpeg(bytes),
    }
}

fn decode_png(bytes: &[u8]) -> Result<RgbImage, String> {
    let mut decoder = png::Decoder::new(Cursor::new(bytes));
    decoder.set_transformations(png::Transformations::EXPAND | png::Transformations::STRIP_16);
    let mut reader = decoder
        .read_info()
        .map_err(|e| format!("bad PNG header: {e}"))?;
    let mut buffer = vec![0; reader.output_buffer_size()];
    let info = reader
        .next_frame(&mut buffer)
        .map_err(|e| format!("corrupt PNG data: {e}"))?;
    let (w, h) = (info.width as usize, info.height as usize);
    let pixels = w * h;
    let data: Vec<u8> = match info.color_type.samples() {
        3 => {
            buffer.truncate(pixels * 3);
            buffer
        }
        4 => buffer[..pixels * 4]
            .chunks_exact(4)
            .flat_map(|p| [p[0], p[1], p[2]])
            .collect(),
        1 => buffer[..pixels].iter().flat_map(|&g| [g, g, g]).collect(),
        2 => buffer[..pixels * 2]
            .chunks_exact(2)
            .flat_map(|p| [p[0], p[0], p[0]])
            .collect(),
        n => return Err(format!("unsupported PNG with {n} channels")),
    };
    RgbImage::new(w, h, data).map_err(|e| e.to_string())
}

fn decode_jpeg(bytes: &[u8]) -> Result<RgbImage, String> {
    let mut decoder = jpeg_decoder::Decoder::new(Cursor::new(bytes));
    let pixels = decoder
        .decode()
        .map_err(|e| format!("corrupt JPEG data: {e}"))?;
    let info = decoder.info().ok_or("corrupt JPEG data")?;
    let (w, h) = (info.width as usize, info.height as usize);
    use jpeg_decoder::PixelFormat;
    let data: Vec<u8> = match info.pixel_format {
        PixelFormat::RGB24 => pixels,
        PixelFormat::L8 => pixels.iter().flat_map(|&g| [g, g, g]).collect(),
        // Big-endian 16-bit grey: keep the high byte.
        PixelFormat::L16 => pixels
            .chunks_exact(2)
            .flat_map(|p| [p[0], p[0], p[0]])
            .collect(),
        // Adobe CMYK JPEGs store inverted values; this is the usual approximation.
        PixelFormat::CMYK32 => pixels
            .chunks_exact(4)
            .flat_map(|p| {
                let k = p[3] as u32;
                [0, 1, 2].map(|c| ((p[c] as u32 * k) / 255) as u8)
            })
            .collect(),
    };
    RgbImage::new(w, h, data).map_err(|e| e.to_string())
}
