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

/// The most pixels an image may have (8192², 192 MiB as 8-bit RGB): a header claiming
/// more is refused before anything is decoded, since a few bytes of header can claim
/// gigabytes.
pub const MAX_IMAGE_PIXELS: usize = 8192 * 8192;

/// Width and height from the header only; a size of more than [`MAX_IMAGE_PIXELS`] (or
/// a zero side) is refused.
pub fn image_size(bytes: &[u8]) -> Result<(usize, usize), String> {
    let (w, h) = header_size(bytes)?;
    if w == 0 || h == 0 {
        return Err(format!("the header claims a {w}x{h} image"));
    }
    if w.saturating_mul(h) > MAX_IMAGE_PIXELS {
        return Err(format!(
            "the header claims {w}x{h} pixels, more than the {MAX_IMAGE_PIXELS} (8192x8192) an image may have"
        ));
    }
    Ok((w, h))
}

fn header_size(bytes: &[u8]) -> Result<(usize, usize), String> {
    match sniff(bytes)? {
        // The size straight from IHDR, which the PNG standard puts first: the decoder's
        // own header read wants more of the file than a size check needs.
        ImageFormat::Png if bytes.len() >= 24 && &bytes[12..16] == b"IHDR" => {
            let word =
                |at: usize| u32::from_be_bytes(bytes[at..at + 4].try_into().expect("4 bytes"));
            let (w, h) = (word(16) as usize, word(20) as usize);
            if w.saturating_mul(h) > MAX_IMAGE_PIXELS {
                return Ok((w, h));
            }
            decoder_size(bytes, ImageFormat::Png)
        }
        format => decoder_size(bytes, format),
    }
}

fn decoder_size(bytes: &[u8], format: ImageFormat) -> Result<(usize, usize), String> {
    match format {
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
/// The header's size is checked first ([`image_size`]).
pub fn decode_image(bytes: &[u8]) -> Result<RgbImage, String> {
    image_size(bytes)?;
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

#[cfg(test)]
mod tests {
    use super::*;

    /// A PNG of `w`x`h` whose header is honest but whose pixels stop after one row.
    fn png_header(w: u32, h: u32) -> Vec<u8> {
        let mut bytes = Vec::new();
        let mut encoder = png::Encoder::new(&mut bytes, w, h);
        encoder.set_color(png::ColorType::Rgb);
        let mut writer = encoder.write_header().unwrap();
        writer
            .write_chunk(
                png::chunk::IDAT,
                &[0x78, 0x9c, 0x03, 0x00, 0x00, 0x00, 0x00, 0x01],
            )
            .unwrap();
        drop(writer);
        bytes
    }

    /// A baseline JPEG header (SOI, DQT, SOF0 of `w`x`h`, one grey component), no scan.
    fn jpeg_header(w: u16, h: u16) -> Vec<u8> {
        let mut b = vec![0xff, 0xd8];
        b.extend_from_slice(&[0xff, 0xdb, 0x00, 0x43, 0x00]);
        b.extend_from_slice(&[1u8; 64]);
        b.extend_from_slice(&[0xff, 0xc0, 0x00, 0x0b, 0x08]);
        b.extend_from_slice(&h.to_be_bytes());
        b.extend_from_slice(&w.to_be_bytes());
        b.extend_from_slice(&[0x01, 0x01, 0x11, 0x00]);
        b.extend_from_slice(&[0xff, 0xd9]);
        b
    }

    #[test]
    fn headers_claiming_huge_images_are_refused_before_decoding() {
        for bytes in [png_header(20000, 20000), jpeg_header(20000, 20000)] {
            assert!(bytes.len() < 1500, "{}", bytes.len());
            let e = image_size(&bytes).unwrap_err();
            assert!(e.contains("20000x20000") && e.contains("8192x8192"), "{e}");
            let e = decode_image(&bytes).unwrap_err();
            assert!(e.contains("20000x20000"), "{e}");
        }
        assert_eq!(image_size(&png_header(64, 32)).unwrap(), (64, 32));
        assert_eq!(image_size(&jpeg_header(64, 32)).unwrap(), (64, 32));
    }
}
