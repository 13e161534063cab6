//! PNG input and output of 8-bit RGB images.

use std::fs::File;
use std::io::{BufReader, BufWriter};
use std::path::Path;

use crate::Failure;

/// An 8-bit RGB image, rows top to bottom, 3 bytes a pixel.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RgbImage {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// `width * height * 3` bytes.
    pub data: Vec<u8>,
}

impl RgbImage {
    /// The pixel at `(x, y)` (callers keep in bounds).
    pub fn pixel(&self, x: usize, y: usize) -> [u8; 3] {
        let i = (y * self.width + x) * 3;
        [self.data[i], self.data[i + 1], self.data[i + 2]]
    }
}

/// Reads a PNG of any colour type and depth as 8-bit RGB (grey is replicated, alpha dropped).
/// A missing or malformed file is a [`Failure::BadInput`] naming it.
pub fn load_png_rgb(path: &Path) -> Result<RgbImage, Failure> {
    let bad = |why: String| Failure::BadInput(format!("{}: {why}", path.display()));
    let file = File::open(path).map_err(|e| bad(e.to_string()))?;
    let mut decoder = png::Decoder::new(BufReader::new(file));
    decoder.set_transformations(png::Transformations::normalize_to_color8());
    let mut reader = decoder
        .read_info()
        .map_err(|e| bad(format!("not a readable PNG: {e}")))?;
    let size = reader
        .output_buffer_size()
        .ok_or_else(|| bad("image too large".into()))?;
    let mut buf = vec![0u8; size];
    let info = reader
        .next_frame(&mut buf)
        .map_err(|e| bad(format!("not a readable PNG: {e}")))?;
    let (w, h) = (info.width as usize, info.height as usize);
    let px = w * h;
    let data = match info.color_type {
        png::ColorType::Rgb => {
            buf.truncate(px * 3);
            buf
        }
        png::ColorType::Rgba => buf[..px * 4]
            .chunks_exact(4)
            .flat_map(|p| [p[0], p[1], p[2]])
            .collect(),
        png::ColorType::Grayscale => buf[..px].iter().flat_map(|&g| [g, g, g]).collect(),
        png::ColorType::GrayscaleAlpha => buf[..px * 2]
            .chunks_exact(2)
            .flat_map(|p| [p[0], p[0], p[0]])
            .collect(),
        png::ColorType::Indexed => return Err(bad("palette PNG could not be expanded".into())),
    };
    Ok(RgbImage {
        width: w,
        height: h,
        data,
    })
}

fn save_png(
    path: &Path,
    w: usize,
    h: usize,
    color: png::ColorType,
    data: &[u8],
) -> Result<(), Failure> {
    let io = |why: String| Failure::Device(format!("cannot write {}: {why}", path.display()));
    let file = File::create(path).map_err(|e| io(e.to_string()))?;
    let mut enc = png::Encoder::new(BufWriter::new(file), w as u32, h as u32);
    enc.set_color(color);
    enc.set_depth(png::BitDepth::Eight);
    let mut writer = enc.write_header().map_err(|e| io(e.to_string()))?;
    writer
        .write_image_data(data)
        .map_err(|e| io(e.to_string()))?;
    writer.finish().map_err(|e| io(e.to_string()))
}

/// Writes an 8-bit RGB PNG.
pub fn save_png_rgb(path: &Path, img: &RgbImage) -> Result<(), Failure> {
    save_png(path, img.width, img.height, png::ColorType::Rgb, &img.data)
}

/// Writes an 8-bit greyscale PNG (`w * h` bytes).
pub fn save_png_gray(path: &Path, w: usize, h: usize, data: &[u8]) -> Result<(), Failure> {
    save_png(path, w, h, png::ColorType::Grayscale, data)
}
