//! Image files in and out, for every host tool: PNG and JPEG read as 8-bit RGB, PNG written
//! as 8-bit RGB or grey. One reader and one writer, so that every tool accepts the same files
//! and reports a bad one the same way.

use std::fmt;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use autoscope_firmware::image::rgb_to_gray;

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

    /// Grey conversion (BT.601, as OpenCV).
    pub fn gray(&self) -> Vec<u8> {
        self.data
            .chunks_exact(3)
            .map(|p| rgb_to_gray(p[0], p[1], p[2]))
            .collect()
    }
}

/// What an image file operation was.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ImageOp {
    /// Reading an image.
    Read,
    /// Writing a PNG.
    Write,
}

/// An image file that could not be read or written: the operation, the file and why.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ImageIoError {
    /// Reading or writing.
    pub op: ImageOp,
    /// The file.
    pub path: PathBuf,
    /// Why.
    pub why: String,
}

impl fmt::Display for ImageIoError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.op {
            ImageOp::Read => write!(f, "{}: {}", self.path.display(), self.why),
            ImageOp::Write => write!(f, "cannot write {}: {}", self.path.display(), self.why),
        }
    }
}

impl std::error::Error for ImageIoError {}

impl From<ImageIoError> for Failure {
    /// A file that cannot be read is bad input (exit 2); one that cannot be written, a device
    /// error (exit 3).
    fn from(e: ImageIoError) -> Self {
        match e.op {
            ImageOp::Read => Failure::BadInput(e.to_string()),
            ImageOp::Write => Failure::Device(e.to_string()),
        }
    }
}

fn error(op: ImageOp, path: &Path, why: impl fmt::Display) -> ImageIoError {
    ImageIoError {
        op,
        path: path.to_path_buf(),
        why: why.to_string(),
    }
}

/// Reads a PNG (any colour type and depth) or a JPEG (RGB or grey) as 8-bit RGB: grey is
/// replicated, alpha dropped.
pub fn load_rgb(path: &Path) -> Result<RgbImage, ImageIoError> {
    let bad = |why: String| error(ImageOp::Read, path, why);
    let bytes = std::fs::read(path).map_err(|e| bad(e.to_string()))?;
    let (width, height, data) = if bytes.starts_with(&[0xFF, 0xD8]) {
        decode_jpeg(path, &bytes)?
    } else {
        decode_png(path, &bytes)?
    };
    if data.len() != width * height * 3 || data.is_empty() {
        return Err(bad("decoded size does not match".into()));
    }
    Ok(RgbImage {
        width,
        height,
        data,
    })
}

/// Reads a stereo pair ([`load_rgb`] each): the two images must be of one size.
pub fn load_rgb_pair(left: &Path, right: &Path) -> Result<(RgbImage, RgbImage), Failure> {
    let (l, r) = (load_rgb(left)?, load_rgb(right)?);
    if (l.width, l.height) != (r.width, r.height) {
        return Err(Failure::BadInput(format!(
            "the left image is {} x {}, the right {} x {}",
            l.width, l.height, r.width, r.height
        )));
    }
    Ok((l, r))
}

fn decode_jpeg(path: &Path, bytes: &[u8]) -> Result<(usize, usize, Vec<u8>), ImageIoError> {
    let bad = |why: String| error(ImageOp::Read, path, why);
    let mut dec = jpeg_decoder::Decoder::new(bytes);
    let px = dec.decode().map_err(|e| bad(format!("JPEG: {e}")))?;
    let info = dec
        .info()
        .ok_or_else(|| bad("JPEG without header".into()))?;
    let (w, h) = (usize::from(info.width), usize::from(info.height));
    let data = match info.pixel_format {
        jpeg_decoder::PixelFormat::RGB24 => px,
        jpeg_decoder::PixelFormat::L8 => px.iter().flat_map(|&g| [g, g, g]).collect(),
        f => return Err(bad(format!("unsupported JPEG format {f:?}"))),
    };
    Ok((w, h, data))
}

fn decode_png(path: &Path, bytes: &[u8]) -> Result<(usize, usize, Vec<u8>), ImageIoError> {
    let bad = |why: String| error(ImageOp::Read, path, why);
    let mut dec = png::Decoder::new(std::io::Cursor::new(bytes));
    dec.set_transformations(png::Transformations::normalize_to_color8());
    let mut reader = dec
        .read_info()
        .map_err(|e| bad(format!("not a PNG or JPEG image: {e}")))?;
    let size = reader
        .output_buffer_size()
        .ok_or_else(|| bad("image too large".into()))?;
    let mut buf = vec![0u8; size];
    let info = reader
        .next_frame(&mut buf)
        .map_err(|e| bad(format!("not a readable PNG: {e}")))?;
    let (w, h) = (info.width as usize, info.height as usize);
    let buf = buf
        .get(..info.buffer_size())
        .ok_or_else(|| bad("PNG shorter than its size".into()))?;
    let data = match info.color_type {
        png::ColorType::Rgb => buf.to_vec(),
        png::ColorType::Rgba => buf
            .chunks_exact(4)
            .flat_map(|p| [p[0], p[1], p[2]])
            .collect(),
        png::ColorType::Grayscale => buf.iter().flat_map(|&g| [g, g, g]).collect(),
        png::ColorType::GrayscaleAlpha => buf.chunks_exact(2).flat_map(|p| [p[0]; 3]).collect(),
        png::ColorType::Indexed => return Err(bad("palette PNG could not be expanded".into())),
    };
    Ok((w, h, data))
}

fn save_png(
    path: &Path,
    w: usize,
    h: usize,
    color: png::ColorType,
    data: &[u8],
) -> Result<(), ImageIoError> {
    let io = |why: String| error(ImageOp::Write, path, why);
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
pub fn save_png_rgb(path: &Path, img: &RgbImage) -> Result<(), ImageIoError> {
    save_png_rgb_bytes(path, img.width, img.height, &img.data)
}

/// Writes `w * h * 3` packed RGB bytes as an 8-bit RGB PNG.
pub fn save_png_rgb_bytes(
    path: &Path,
    w: usize,
    h: usize,
    data: &[u8],
) -> Result<(), ImageIoError> {
    save_png(path, w, h, png::ColorType::Rgb, data)
}

/// Writes an 8-bit greyscale PNG (`w * h` bytes).
pub fn save_png_gray(path: &Path, w: usize, h: usize, data: &[u8]) -> Result<(), ImageIoError> {
    save_png(path, w, h, png::ColorType::Grayscale, data)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_image_written_reads_back_and_bad_files_name_the_operation() {
        let dir = tempfile::tempdir().unwrap();
        let img = RgbImage {
            width: 3,
            height: 2,
            data: (0..18).map(|v| v * 10).collect(),
        };
        let p = dir.path().join("a.png");
        save_png_rgb(&p, &img).unwrap();
        assert_eq!(load_rgb(&p).unwrap(), img);
        let g = dir.path().join("g.png");
        save_png_gray(&g, 2, 1, &[7, 200]).unwrap();
        assert_eq!(load_rgb(&g).unwrap().data, [7, 7, 7, 200, 200, 200]);

        let junk = dir.path().join("junk.png");
        std::fs::write(&junk, b"not an image").unwrap();
        let e = load_rgb(&junk).unwrap_err();
        assert_eq!(e.op, ImageOp::Read);
        assert!(matches!(Failure::from(e), Failure::BadInput(m) if m.contains("junk.png")));
        let e = save_png_rgb(&dir.path().join("no/such/dir.png"), &img).unwrap_err();
        assert_eq!(e.op, ImageOp::Write);
        assert!(matches!(Failure::from(e), Failure::Device(m) if m.starts_with("cannot write")));
    }
}
