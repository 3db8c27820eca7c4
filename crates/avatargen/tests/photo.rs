//! Reading photos: formats, grey and alpha, EXIF orientation, refusals.

use avatargen::labelling::photo::{list_photos, read_photo};
use image::{ImageEncoder, Rgb, RgbImage as Img};
use std::path::Path;

fn write(path: &Path, bytes: &[u8]) {
    std::fs::write(path, bytes).unwrap();
}

#[test]
fn png_grey_alpha_and_16_bit_become_rgb() {
    let dir = tempfile::tempdir().unwrap();
    let grey = dir.path().join("g.png");
    image::GrayImage::from_pixel(3, 2, image::Luma([90]))
        .save(&grey)
        .unwrap();
    let p = read_photo(&grey).unwrap();
    assert_eq!((p.width, p.height), (3, 2));
    assert_eq!(p.pixel(2, 1), [90, 90, 90]);
    // Half-transparent black over white is mid grey; fully transparent is white.
    let alpha = dir.path().join("a.png");
    let mut rgba = image::RgbaImage::from_pixel(2, 2, image::Rgba([0, 0, 0, 128]));
    rgba.put_pixel(1, 1, image::Rgba([255, 0, 0, 0]));
    rgba.save(&alpha).unwrap();
    let p = read_photo(&alpha).unwrap();
    assert_eq!(p.pixel(0, 0), [127, 127, 127]);
    assert_eq!(p.pixel(1, 1), [255, 255, 255]);
    let deep = dir.path().join("d.png");
    image::ImageBuffer::<Rgb<u16>, Vec<u16>>::from_pixel(2, 2, Rgb([65535, 0, 32896]))
        .save(&deep)
        .unwrap();
    assert_eq!(read_photo(&deep).unwrap().pixel(0, 0), [255, 0, 128]);
}

#[test]
fn jpeg_and_webp_decode() {
    let dir = tempfile::tempdir().unwrap();
    let img = Img::from_pixel(16, 8, Rgb([200, 40, 40]));
    let jpeg = dir.path().join("x.JPG");
    img.save_with_format(&jpeg, image::ImageFormat::Jpeg)
        .unwrap();
    let p = read_photo(&jpeg).unwrap();
    assert_eq!((p.width, p.height), (16, 8));
    assert!(p.pixel(3, 3)[0] > 180 && p.pixel(3, 3)[1] < 70);
    let webp = dir.path().join("x.webp");
    let mut bytes = Vec::new();
    image::codecs::webp::WebPEncoder::new_lossless(&mut bytes)
        .write_image(img.as_raw(), 16, 8, image::ExtendedColorType::Rgb8)
        .unwrap();
    write(&webp, &bytes);
    assert_eq!(read_photo(&webp).unwrap().pixel(5, 5), [200, 40, 40]);
}

/// A JPEG with an APP1 EXIF segment holding only Orientation = `value`.
fn jpeg_with_orientation(img: &Img, value: u16) -> Vec<u8> {
    let mut jpeg = Vec::new();
    image::codecs::jpeg::JpegEncoder::new_with_quality(&mut jpeg, 95)
        .encode_image(img)
        .unwrap();
    let mut tiff = Vec::new();
    tiff.extend_from_slice(b"II*\0");
    tiff.extend_from_slice(&8u32.to_le_bytes()); // first IFD right after the header
    tiff.extend_from_slice(&1u16.to_le_bytes()); // one entry
    tiff.extend_from_slice(&0x0112u16.to_le_bytes()); // Orientation
    tiff.extend_from_slice(&3u16.to_le_bytes()); // SHORT
    tiff.extend_from_slice(&1u32.to_le_bytes()); // one value
    tiff.extend_from_slice(&value.to_le_bytes());
    tiff.extend_from_slice(&[0, 0]);
    tiff.extend_from_slice(&0u32.to_le_bytes()); // no next IFD
    let mut app1 = b"Exif\0\0".to_vec();
    app1.extend(tiff);
    let mut out = jpeg[..2].to_vec(); // SOI
    out.extend_from_slice(&[0xff, 0xe1]);
    out.extend_from_slice(&((app1.len() + 2) as u16).to_be_bytes());
    out.extend(app1);
    out.extend_from_slice(&jpeg[2..]);
    out
}

#[test]
fn exif_orientation_six_turns_the_photo_upright() {
    let dir = tempfile::tempdir().unwrap();
    // 32 × 16, red 8 × 8 block in the top-left corner, blue elsewhere.
    let img = Img::from_fn(32, 16, |x, y| {
        if x < 8 && y < 8 {
            Rgb([255, 0, 0])
        } else {
            Rgb([0, 0, 255])
        }
    });
    let path = dir.path().join("phone.jpg");
    write(&path, &jpeg_with_orientation(&img, 6));
    let p = read_photo(&path).unwrap();
    // Orientation 6: rotate 90° clockwise; the top-left corner goes to the top-right.
    assert_eq!((p.width, p.height), (16, 32));
    let red = p.pixel(12, 3);
    let blue = p.pixel(3, 3);
    assert!(red[0] > 200 && red[2] < 60, "{red:?}");
    assert!(blue[2] > 200 && blue[0] < 60, "{blue:?}");
}

#[test]
fn truncated_files_and_huge_headers_are_refused_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let png = dir.path().join("cut.png");
    Img::from_fn(64, 64, |x, y| Rgb([x as u8 * 4, y as u8 * 4, 7]))
        .save(&png)
        .unwrap();
    let bytes = std::fs::read(&png).unwrap();
    write(&png, &bytes[..bytes.len() / 2]);
    let e = format!("{:#}", read_photo(&png).unwrap_err());
    assert!(e.contains("cut.png"), "{e}");
    // A 30000 × 10 PNG (a few kB compressed): refused from its header, before decoding.
    let huge = dir.path().join("huge.png");
    let file = std::fs::File::create(&huge).unwrap();
    let mut encoder = png::Encoder::new(file, 30000, 10);
    encoder.set_color(png::ColorType::Grayscale);
    let mut writer = encoder.write_header().unwrap();
    writer.write_image_data(&vec![0u8; 30000 * 10]).unwrap();
    drop(writer);
    let e = format!("{:#}", read_photo(&huge).unwrap_err());
    assert!(e.contains("huge.png") && e.contains("30000x10"), "{e}");
}

#[test]
fn photos_are_listed_by_extension_sorted() {
    let dir = tempfile::tempdir().unwrap();
    let e = format!("{:#}", list_photos(dir.path()).unwrap_err());
    assert!(e.contains("no photos in"), "{e}");
    for name in ["b.PNG", "a.jpeg", "c.webp", "d.JPG", "notes.txt", "e.gif"] {
        write(&dir.path().join(name), b"x");
    }
    std::fs::create_dir(dir.path().join("sub.jpg")).unwrap();
    let names: Vec<String> = list_photos(dir.path())
        .unwrap()
        .iter()
        .map(|p| p.file_name().unwrap().to_string_lossy().to_string())
        .collect();
    assert_eq!(names, ["a.jpeg", "b.PNG", "c.webp", "d.JPG"]);
}
