//! The occupancy image: PGM (`P5`/`P2`) and PNG decoded by the `image` crate, with the
//! size checked from the header before any pixel buffer is allocated; and the way back
//! (a layout rasterised, binary PGM written).

use super::MapError;
use crate::geom::{Point, point_in_polygon};
use crate::layout::Layout;
use image::codecs::png::PngDecoder;
use image::codecs::pnm::PnmDecoder;
use image::io::Limits;
use image::{ColorType, DynamicImage, ImageDecoder};
use std::error::Error as _;
use std::io::Cursor;

/// Largest accepted image width and height (pixels).
pub const MAX_SIDE: usize = 4096;

/// The most a decoder may allocate: a [`MAX_SIDE`]² image of 16-bit RGBA.
const MAX_ALLOC: u64 = (MAX_SIDE * MAX_SIDE * 8) as u64;

/// Whitespace between PNM tokens, as the PNM decoder splits them.
const PNM_SPACE: &[u8] = b" \t\n\r\x0b\x0c";

/// A decoded 8-bit grayscale image, row-major, row 0 at the top.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct GrayImage {
    /// Width (pixels).
    pub width: usize,
    /// Height (pixels).
    pub height: usize,
    /// `height × width` values, row 0 first.
    pub pixels: Vec<u8>,
}

/// Why an occupancy image cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum MapImageError {
    /// Neither PGM nor PNG magic bytes.
    #[error("not a PGM (P5/P2) or PNG image")]
    UnknownFormat,
    /// [`decode_pgm`] was handed another format.
    #[error("PGM: expected magic P5 or P2")]
    NotPgm,
    /// The PGM ends before its width, height and maxval.
    #[error("PGM: the header ends before its width, height and maxval")]
    ShortHeader(#[source] image::ImageError),
    /// A side is zero.
    #[error("empty image {width} x {height}")]
    Empty {
        /// Width (pixels).
        width: usize,
        /// Height (pixels).
        height: usize,
    },
    /// A side exceeds [`MAX_SIDE`].
    #[error("{width} x {height} pixels is too large (at most {MAX_SIDE} x {MAX_SIDE})")]
    TooLarge {
        /// Width (pixels).
        width: usize,
        /// Height (pixels).
        height: usize,
    },
    /// A PGM with 16-bit samples (maxval above 255).
    #[error("PGM: maxval {0} is not supported (1 to 255)")]
    Maxval(u32),
    /// A binary PGM's raster is shorter than its header says.
    #[error("PGM: truncated, expected {expected} pixel bytes, found {found}")]
    Truncated {
        /// `width × height`.
        expected: usize,
        /// Bytes after the header.
        found: usize,
    },
    /// A PGM sample above the header's maxval.
    #[error("PGM: pixel value {value} above maxval {maxval}")]
    AboveMaxval {
        /// The sample.
        value: u32,
        /// The header's maxval.
        maxval: u32,
    },
    /// A resolution to rasterise at that is not positive and finite.
    #[error("resolution {0} must be > 0")]
    Resolution(f64),
    /// The decoder refused the file.
    #[error("{format}: {}", decoder_reason(source))]
    Decoder {
        /// `PGM` or `PNG`.
        format: &'static str,
        /// The decoder's error.
        source: image::ImageError,
    },
}

/// The decoder's own words: `image` wraps them as "Format error decoding Png: ...",
/// and the format is already named.
fn decoder_reason(e: &image::ImageError) -> String {
    match e {
        image::ImageError::Decoding(d) => {
            d.source().map_or_else(|| d.to_string(), |s| s.to_string())
        }
        other => other.to_string(),
    }
}

fn pgm_err(source: image::ImageError) -> MapImageError {
    MapImageError::Decoder {
        format: "PGM",
        source,
    }
}

fn png_err(source: image::ImageError) -> MapImageError {
    MapImageError::Decoder {
        format: "PNG",
        source,
    }
}

fn check_size(width: usize, height: usize) -> Result<(), MapImageError> {
    if width == 0 || height == 0 {
        Err(MapImageError::Empty { width, height })
    } else if width > MAX_SIDE || height > MAX_SIDE {
        Err(MapImageError::TooLarge { width, height })
    } else {
        Ok(())
    }
}

/// The decoders' limits, once the header's size has passed [`check_size`].
fn limits() -> Limits {
    let mut l = Limits::default();
    l.max_image_width = Some(MAX_SIDE as u32);
    l.max_image_height = Some(MAX_SIDE as u32);
    l.max_alloc = Some(MAX_ALLOC);
    l
}

/// Decodes a PGM (`P5`/`P2`, maxval ≤ 255) or PNG image, detected by its magic bytes.
pub fn decode_image(bytes: &[u8]) -> Result<GrayImage, MapError> {
    if bytes.starts_with(b"P5") || bytes.starts_with(b"P2") {
        decode_pgm(bytes)
    } else if bytes.starts_with(b"\x89PNG") {
        decode_png(bytes)
    } else {
        Err(MapImageError::UnknownFormat.into())
    }
}

/// Decodes a PGM image (`P5` binary or `P2` ASCII, maxval ≤ 255), scaled to 0–255.
pub fn decode_pgm(bytes: &[u8]) -> Result<GrayImage, MapError> {
    Ok(pgm(bytes)?)
}

fn pgm(bytes: &[u8]) -> Result<GrayImage, MapImageError> {
    if !(bytes.starts_with(b"P5") || bytes.starts_with(b"P2")) {
        return Err(MapImageError::NotPgm);
    }
    // The header alone first: its size, its maxval and the raster's length are checked
    // before the decoder allocates anything.
    let (rest, header) = PnmDecoder::new(Cursor::new(bytes))
        .map_err(|e| match e {
            image::ImageError::IoError(io) if io.kind() == std::io::ErrorKind::UnexpectedEof => {
                MapImageError::ShortHeader(image::ImageError::IoError(io))
            }
            e => pgm_err(e),
        })?
        .into_inner();
    let (width, height) = (header.width() as usize, header.height() as usize);
    check_size(width, height)?;
    let maxval = header.maximal_sample();
    if maxval > 255 {
        return Err(MapImageError::Maxval(maxval));
    }
    let n = width * height;
    let raster = bytes
        .get(usize::try_from(rest.position()).unwrap_or(usize::MAX)..)
        .unwrap_or_default();
    // The decoder scales samples by 255 / maxval and saturates those above maxval to
    // white (free space): a corrupt map is refused instead.
    let above = |value: u32| MapImageError::AboveMaxval { value, maxval };
    if bytes[1] == b'5' {
        let raw = raster.get(..n).ok_or(MapImageError::Truncated {
            expected: n,
            found: raster.len(),
        })?;
        if let Some(&v) = raw.iter().find(|&&v| u32::from(v) > maxval) {
            return Err(above(v.into()));
        }
    } else {
        let tokens = raster
            .split(|c| PNM_SPACE.contains(c))
            .filter(|t| !t.is_empty());
        for token in tokens.take(n) {
            let value = std::str::from_utf8(token).ok().and_then(|s| s.parse().ok());
            if let Some(v) = value.filter(|&v| v > maxval) {
                return Err(above(v));
            }
        }
    }
    let mut decoder = PnmDecoder::new(Cursor::new(bytes)).map_err(pgm_err)?;
    decoder.set_limits(limits()).map_err(pgm_err)?;
    let img = DynamicImage::from_decoder(decoder).map_err(pgm_err)?;
    Ok(GrayImage {
        width,
        height,
        pixels: img.into_luma8().into_raw(),
    })
}

/// Decodes a PNG image to 8-bit grayscale, as map_server does: colour channels are
/// averaged, alpha is ignored, 16-bit samples are scaled to 8 bits.
pub fn decode_png(bytes: &[u8]) -> Result<GrayImage, MapError> {
    Ok(png(bytes)?)
}

fn png(bytes: &[u8]) -> Result<GrayImage, MapImageError> {
    let mut header_limits = Limits::default();
    header_limits.max_alloc = Some(MAX_ALLOC);
    let mut decoder =
        PngDecoder::with_limits(Cursor::new(bytes), header_limits).map_err(png_err)?;
    let (w, h) = decoder.dimensions();
    let (width, height) = (w as usize, h as usize);
    check_size(width, height)?;
    decoder.set_limits(limits()).map_err(png_err)?;
    let grey = matches!(
        decoder.color_type(),
        ColorType::L8 | ColorType::La8 | ColorType::L16 | ColorType::La16
    );
    let img = DynamicImage::from_decoder(decoder).map_err(png_err)?;
    let pixels = if grey {
        img.into_luma8().into_raw()
    } else {
        img.to_rgb8()
            .pixels()
            .map(|p| {
                let sum: u16 = p.0.iter().map(|&c| u16::from(c)).sum();
                ((sum + 1) / 3) as u8
            })
            .collect()
    };
    Ok(GrayImage {
        width,
        height,
        pixels,
    })
}

/// Rasterises `layout`'s obstacles at `res` m/pixel into a map_server image covering
/// the floor (`ceil(width / res) × ceil(height / res)` pixels): a pixel whose centre
/// lies in an obstacle is 0 (occupied), any other 254 (free). The walls are not drawn
/// (they are implicit in layouts made from maps too).
pub fn rasterise(layout: &Layout, res: f64) -> Result<GrayImage, MapError> {
    if !(res.is_finite() && res > 0.0) {
        return Err(MapImageError::Resolution(res).into());
    }
    let width = (layout.floor.width / res).ceil().max(1.0) as usize;
    let height = (layout.floor.height / res).ceil().max(1.0) as usize;
    check_size(width, height)?;
    let outlines: Vec<Vec<Point>> = layout.obstacles.iter().map(|o| o.outline()).collect();
    let mut pixels = vec![254u8; width * height];
    for r in 0..height {
        let y = (height - 1 - r) as f64 * res + res / 2.0;
        for c in 0..width {
            let p = [c as f64 * res + res / 2.0, y];
            if outlines.iter().any(|o| point_in_polygon(p, o)) {
                pixels[r * width + c] = 0;
            }
        }
    }
    Ok(GrayImage {
        width,
        height,
        pixels,
    })
}

/// Encodes an image as binary PGM (`P5`, maxval 255).
pub fn encode_pgm(img: &GrayImage) -> Vec<u8> {
    let mut out = format!("P5\n{} {}\n255\n", img.width, img.height).into_bytes();
    out.extend_from_slice(&img.pixels);
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::ImageEncoder;
    use image::codecs::png::PngEncoder;

    fn encode_png(width: u32, height: u32, colour: ColorType, data: &[u8]) -> Vec<u8> {
        let mut out = Vec::new();
        PngEncoder::new(&mut out)
            .write_image(data, width, height, colour)
            .unwrap();
        out
    }

    fn image_err(bytes: &[u8]) -> String {
        let m = decode_image(bytes).unwrap_err().to_string();
        assert!(!m.contains(['\n', '\r']), "{m}");
        m
    }

    #[test]
    fn pgm_p5_and_p2_decode_alike() {
        let p5 = [
            b"P5\n# comment\n3 2\n255\n".as_slice(),
            &[0, 128, 255, 10, 20, 30],
        ]
        .concat();
        let p2 = b"P2 3 2\n# c\n255\n0 128 255\n10 20 30\n";
        let a = decode_image(&p5).unwrap();
        assert_eq!((a.width, a.height), (3, 2));
        assert_eq!(a.pixels, vec![0, 128, 255, 10, 20, 30]);
        assert_eq!(decode_image(p2).unwrap(), a);
        // maxval < 255 scales to 0..255.
        let p2 = decode_pgm(b"P2 2 1 15\n0 15\n").unwrap();
        assert_eq!(p2.pixels, vec![0, 255]);
        let p5 = decode_pgm(b"P5 3 1 2\n\x00\x01\x02").unwrap();
        assert_eq!(p5.pixels, vec![0, 128, 255]);
    }

    #[test]
    fn bad_images_are_refused() {
        assert_eq!(
            image_err(b"P5 3 2 255\n\x00\x01"),
            "map image: PGM: truncated, expected 6 pixel bytes, found 2"
        );
        // The size is refused from the header, before a pixel buffer exists.
        assert_eq!(
            image_err(b"P5 5000 2 255\n"),
            "map image: 5000 x 2 pixels is too large (at most 4096 x 4096)"
        );
        assert_eq!(image_err(b"P2 0 2 255\n"), "map image: empty image 0 x 2");
        assert_eq!(
            image_err(b"P5 2 1 65535\n\0\0\0\0"),
            "map image: PGM: maxval 65535 is not supported (1 to 255)"
        );
        assert!(image_err(b"P5 2 1 0\n\0\0").starts_with("map image: PGM: "));
        assert_eq!(
            image_err(b"P2 2 1 9\n3 12\n"),
            "map image: PGM: pixel value 12 above maxval 9"
        );
        assert_eq!(
            image_err(b"P5 2 1 9\n\x03\x0c"),
            "map image: PGM: pixel value 12 above maxval 9"
        );
        assert!(image_err(b"P2 2 1 255\n3 x\n").starts_with("map image: PGM: "));
        assert_eq!(
            image_err(b"P5\n# only a comment"),
            "map image: PGM: the header ends before its width, height and maxval"
        );
        assert!(image_err(b"P2 3").contains("header ends"));
        assert_eq!(
            image_err(b"GIF89a"),
            "map image: not a PGM (P5/P2) or PNG image"
        );
        let huge = encode_png(1, 1, ColorType::L8, &[0]);
        // Width and height are bytes 16..24 of a PNG (the IHDR chunk); its CRC then
        // no longer matches, which the decoder may report first.
        let mut wide = huge.clone();
        wide[16..20].copy_from_slice(&100_000u32.to_be_bytes());
        assert!(
            image_err(&wide).starts_with("map image: "),
            "{}",
            image_err(&wide)
        );
        let cut = &huge[..huge.len() - 20];
        assert!(
            image_err(cut).starts_with("map image: PNG: "),
            "{}",
            image_err(cut)
        );
    }

    #[test]
    fn png_grayscale_and_colour_decode_like_map_server() {
        let g = decode_image(&encode_png(2, 1, ColorType::L8, &[0, 200])).unwrap();
        assert_eq!(g.pixels, vec![0, 200]);
        let rgb = encode_png(2, 1, ColorType::Rgb8, &[0, 30, 60, 255, 255, 255]);
        assert_eq!(decode_image(&rgb).unwrap().pixels, vec![30, 255]);
        let rgba = encode_png(2, 1, ColorType::Rgba8, &[90, 90, 90, 0, 3, 3, 3, 255]);
        assert_eq!(decode_image(&rgba).unwrap().pixels, vec![90, 3]);
        let la = encode_png(2, 1, ColorType::La8, &[7, 0, 250, 255]);
        assert_eq!(decode_image(&la).unwrap().pixels, vec![7, 250]);
        let l16 = encode_png(2, 1, ColorType::L16, bytemuck_u16(&[0, 65535]).as_slice());
        assert_eq!(decode_image(&l16).unwrap().pixels, vec![0, 255]);
    }

    /// 16-bit samples in native byte order, as the encoder takes them.
    fn bytemuck_u16(v: &[u16]) -> Vec<u8> {
        v.iter().flat_map(|s| s.to_ne_bytes()).collect()
    }

    #[test]
    fn rasterised_layouts_read_back() {
        let layout = Layout::from_toml(
            "[floor]\nwidth = 2.0\nheight = 1.0\n[[obstacle]]\nkind = \"rect\"\n\
             x = 0.0\ny = 0.0\nwidth = 0.5\nheight = 0.5\n\
             [start]\nx = 1.5\ny = 0.5\nphi = 0.0\n[goal]\nx = 1.6\ny = 0.5\nphi = 0.0\n",
        )
        .unwrap();
        let img = rasterise(&layout, 0.5).unwrap();
        assert_eq!((img.width, img.height), (4, 2));
        assert_eq!(img.pixels, vec![254, 254, 254, 254, 0, 254, 254, 254]);
        assert_eq!(decode_image(&encode_pgm(&img)).unwrap(), img);
        let e = rasterise(&layout, 0.0).unwrap_err().to_string();
        assert_eq!(e, "map image: resolution 0 must be > 0");
        let e = rasterise(&layout, 1e-4).unwrap_err().to_string();
        assert!(e.contains("too large"), "{e}");
    }
}
