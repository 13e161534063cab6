//! Borrowed image views over caller-provided buffers.
//!
//! Every stage of the controller works on these views: they never own or allocate pixel memory,
//! and every constructor checks that the buffer is large enough for the geometry it describes, so
//! that the accessors can index without panicking. Coordinates are `(x, y)` with `x` to the right
//! and `y` down; `stride` is the distance between the starts of two rows, in bytes.

use core::fmt;

/// Why an image view could not be built.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ImageError {
    /// Width or height is zero.
    EmptyImage,
    /// The stride is smaller than one row of pixels.
    StrideTooSmall {
        /// Stride given, in bytes.
        stride: usize,
        /// Bytes needed for one row.
        row_bytes: usize,
    },
    /// The buffer is shorter than the geometry needs.
    BufferTooSmall {
        /// Bytes needed.
        needed: usize,
        /// Bytes given.
        got: usize,
    },
    /// A sub-rectangle does not lie inside the image.
    RectOutOfBounds {
        /// The rectangle asked for.
        rect: Rect,
        /// Width of the image.
        width: usize,
        /// Height of the image.
        height: usize,
    },
    /// A side-by-side frame must have an even width.
    OddSideBySideWidth {
        /// Width of the frame.
        width: usize,
    },
    /// Two views that must have the same size do not.
    SizeMismatch,
    /// Width times height (times bytes per pixel) overflows `usize`.
    TooLarge,
}

impl fmt::Display for ImageError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::EmptyImage => write!(f, "image width and height must be non-zero"),
            Self::StrideTooSmall { stride, row_bytes } => {
                write!(
                    f,
                    "stride {stride} is smaller than a row ({row_bytes} bytes)"
                )
            }
            Self::BufferTooSmall { needed, got } => {
                write!(
                    f,
                    "image buffer holds {got} bytes, the geometry needs {needed}"
                )
            }
            Self::RectOutOfBounds {
                rect,
                width,
                height,
            } => write!(
                f,
                "rectangle {}x{} at ({}, {}) is outside the {width}x{height} image",
                rect.width, rect.height, rect.x, rect.y
            ),
            Self::OddSideBySideWidth { width } => {
                write!(f, "side-by-side frame width {width} is odd")
            }
            Self::SizeMismatch => write!(f, "image sizes do not match"),
            Self::TooLarge => write!(f, "image dimensions overflow"),
        }
    }
}

/// An axis-aligned rectangle in pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Rect {
    /// Left column.
    pub x: usize,
    /// Top row.
    pub y: usize,
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
}

impl Rect {
    /// A rectangle from its top-left corner and size.
    pub const fn new(x: usize, y: usize, width: usize, height: usize) -> Self {
        Self {
            x,
            y,
            width,
            height,
        }
    }

    fn fits_in(&self, width: usize, height: usize) -> bool {
        self.width > 0
            && self.height > 0
            && self.x.checked_add(self.width).is_some_and(|r| r <= width)
            && self.y.checked_add(self.height).is_some_and(|b| b <= height)
    }
}

/// Checks geometry and returns the number of bytes the buffer needs.
/// Checks that a buffer of `len` bytes holds the image.
fn check_len(
    len: usize,
    width: usize,
    height: usize,
    stride: usize,
    bytes_per_pixel: usize,
) -> Result<(), ImageError> {
    let needed = required_len(width, height, stride, bytes_per_pixel)?;
    if len < needed {
        return Err(ImageError::BufferTooSmall { needed, got: len });
    }
    Ok(())
}

fn required_len(
    width: usize,
    height: usize,
    stride: usize,
    bytes_per_pixel: usize,
) -> Result<usize, ImageError> {
    if width == 0 || height == 0 {
        return Err(ImageError::EmptyImage);
    }
    let row_bytes = width
        .checked_mul(bytes_per_pixel)
        .ok_or(ImageError::TooLarge)?;
    if stride < row_bytes {
        return Err(ImageError::StrideTooSmall { stride, row_bytes });
    }
    // The last row needs only `row_bytes`, not a whole stride.
    stride
        .checked_mul(height - 1)
        .and_then(|v| v.checked_add(row_bytes))
        .ok_or(ImageError::TooLarge)
}

macro_rules! view_common {
    ($(#[$doc:meta])* $name:ident, $bpp:expr) => {
        $(#[$doc])*
        #[derive(Debug, Clone, Copy)]
        pub struct $name<'a> {
            data: &'a [u8],
            width: usize,
            height: usize,
            stride: usize,
        }

        impl<'a> $name<'a> {
            /// Bytes per pixel of this view.
            pub const BYTES_PER_PIXEL: usize = $bpp;

            /// A view over `data` with the given geometry; checks that `data` is large enough.
            pub fn new(
                data: &'a [u8],
                width: usize,
                height: usize,
                stride: usize,
            ) -> Result<Self, ImageError> {
                check_len(data.len(), width, height, stride, $bpp)?;
                Ok(Self {
                    data,
                    width,
                    height,
                    stride,
                })
            }

            /// A view over a tightly packed buffer (`stride = width * bytes per pixel`).
            pub fn packed(data: &'a [u8], width: usize, height: usize) -> Result<Self, ImageError> {
                let stride = width.checked_mul($bpp).ok_or(ImageError::TooLarge)?;
                Self::new(data, width, height, stride)
            }

            /// Width in pixels.
            pub fn width(&self) -> usize {
                self.width
            }

            /// Height in pixels.
            pub fn height(&self) -> usize {
                self.height
            }

            /// Distance between row starts, in bytes.
            pub fn stride(&self) -> usize {
                self.stride
            }

            /// The underlying bytes: row `y` starts at `y * stride()`.
            pub fn bytes(&self) -> &'a [u8] {
                self.data
            }

            /// The bytes of row `y` (exactly `width * bytes per pixel`), or `None` past the
            /// last row.
            #[inline]
            pub fn row(&self, y: usize) -> Option<&'a [u8]> {
                if y >= self.height {
                    return None;
                }
                let start = y * self.stride;
                self.data.get(start..start + self.width * $bpp)
            }

            /// A view of a sub-rectangle, sharing the buffer.
            pub fn sub(&self, rect: Rect) -> Result<Self, ImageError> {
                if !rect.fits_in(self.width, self.height) {
                    return Err(ImageError::RectOutOfBounds {
                        rect,
                        width: self.width,
                        height: self.height,
                    });
                }
                let start = rect.y * self.stride + rect.x * $bpp;
                Self::new(&self.data[start..], rect.width, rect.height, self.stride)
            }

            /// Splits a side-by-side frame (left | right) into its two halves.
            pub fn split_side_by_side(&self) -> Result<(Self, Self), ImageError> {
                if !self.width.is_multiple_of(2) {
                    return Err(ImageError::OddSideBySideWidth { width: self.width });
                }
                let half = self.width / 2;
                Ok((
                    self.sub(Rect::new(0, 0, half, self.height))?,
                    self.sub(Rect::new(half, 0, half, self.height))?,
                ))
            }
        }
    };
}

view_common!(
    /// A read-only view of an 8-bit RGB image (3 bytes per pixel, R first).
    Rgb8View,
    3
);

impl Rgb8View<'_> {
    /// The `[r, g, b]` pixel at `(x, y)`, or `None` outside the image.
    #[inline]
    pub fn pixel(&self, x: usize, y: usize) -> Option<[u8; 3]> {
        if x >= self.width {
            return None;
        }
        let row = self.row(y)?;
        let px = row.get(3 * x..3 * x + 3)?;
        Some([px[0], px[1], px[2]])
    }

    /// Converts to grey into `out` with the documented luma formula [`rgb_to_gray`].
    pub fn to_gray(&self, out: &mut Gray8Mut<'_>) -> Result<(), ImageError> {
        self.to_gray_rows(out, 0, self.height)
    }

    /// Converts rows `y0..y1` (clipped to the image) to grey into the same rows of `out`
    /// (same size as this view); the other rows of `out` are left as they are.
    pub fn to_gray_rows(
        &self,
        out: &mut Gray8Mut<'_>,
        y0: usize,
        y1: usize,
    ) -> Result<(), ImageError> {
        if out.width() != self.width || out.height() != self.height {
            return Err(ImageError::SizeMismatch);
        }
        for y in y0..y1.min(self.height) {
            let (Some(src), Some(dst)) = (self.row(y), out.row_mut(y)) else {
                return Err(ImageError::SizeMismatch);
            };
            for (d, s) in dst.iter_mut().zip(src.chunks_exact(3)) {
                *d = rgb_to_gray(s[0], s[1], s[2]);
            }
        }
        Ok(())
    }
}

view_common!(
    /// A read-only view of an 8-bit grey image.
    Gray8View,
    1
);

impl Gray8View<'_> {
    /// The value at `(x, y)`, or `None` outside the image.
    pub fn pixel(&self, x: usize, y: usize) -> Option<u8> {
        if x >= self.width {
            return None;
        }
        self.row(y).map(|r| r[x])
    }
}

/// A mutable view of an 8-bit grey image.
#[derive(Debug)]
pub struct Gray8Mut<'a> {
    data: &'a mut [u8],
    width: usize,
    height: usize,
    stride: usize,
}

impl<'a> Gray8Mut<'a> {
    /// A mutable view over `data` with the given geometry; checks that `data` is large enough.
    pub fn new(
        data: &'a mut [u8],
        width: usize,
        height: usize,
        stride: usize,
    ) -> Result<Self, ImageError> {
        check_len(data.len(), width, height, stride, 1)?;
        Ok(Self {
            data,
            width,
            height,
            stride,
        })
    }

    /// A mutable view over a tightly packed buffer.
    pub fn packed(data: &'a mut [u8], width: usize, height: usize) -> Result<Self, ImageError> {
        Self::new(data, width, height, width)
    }

    /// Width in pixels.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Height in pixels.
    pub fn height(&self) -> usize {
        self.height
    }

    /// Row `y` for writing, or `None` past the last row.
    pub fn row_mut(&mut self, y: usize) -> Option<&mut [u8]> {
        if y >= self.height {
            return None;
        }
        let start = y * self.stride;
        self.data.get_mut(start..start + self.width)
    }

    /// A read-only view of the same pixels.
    pub fn as_view(&self) -> Gray8View<'_> {
        Gray8View {
            data: self.data,
            width: self.width,
            height: self.height,
            stride: self.stride,
        }
    }
}

/// RGB to grey, ITU-R BT.601 luma in 15-bit fixed point, rounded:
/// `(9798 R + 19235 G + 3735 B + 16384) >> 15`. This is bit-exact with OpenCV's
/// `cvtColor(BGR2GRAY)` on 8-bit images, so stereo results compare with the reference tools.
#[inline]
pub const fn rgb_to_gray(r: u8, g: u8, b: u8) -> u8 {
    ((9798 * r as u32 + 19235 * g as u32 + 3735 * b as u32 + 16384) >> 15) as u8
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn checked_constructors_reject_bad_geometry() {
        let buf = [0u8; 30];
        assert_eq!(
            Rgb8View::new(&buf, 0, 1, 3).unwrap_err(),
            ImageError::EmptyImage
        );
        assert_eq!(
            Rgb8View::new(&buf, 4, 2, 11).unwrap_err(),
            ImageError::StrideTooSmall {
                stride: 11,
                row_bytes: 12
            }
        );
        assert_eq!(
            Rgb8View::new(&buf, 4, 3, 12).unwrap_err(),
            ImageError::BufferTooSmall {
                needed: 36,
                got: 30
            }
        );
        assert!(Rgb8View::new(&buf, 5, 2, 15).is_ok());
        assert_eq!(
            Gray8View::new(&buf, usize::MAX, 2, usize::MAX).unwrap_err(),
            ImageError::TooLarge
        );
    }

    #[test]
    fn last_row_needs_no_full_stride() {
        // Two rows of 3 grey pixels with stride 8: 8 + 3 bytes suffice.
        let buf = [0u8; 11];
        assert!(Gray8View::new(&buf, 3, 2, 8).is_ok());
        assert!(Gray8View::new(&buf[..10], 3, 2, 8).is_err());
    }

    #[test]
    fn sub_rectangles_and_side_by_side() {
        let mut buf = [0u8; 4 * 2 * 3];
        for (i, b) in buf.iter_mut().enumerate() {
            *b = i as u8;
        }
        let img = Rgb8View::packed(&buf, 4, 2).unwrap();
        let (l, r) = img.split_side_by_side().unwrap();
        assert_eq!(l.width(), 2);
        assert_eq!(l.pixel(1, 1), img.pixel(1, 1));
        assert_eq!(r.pixel(0, 0), img.pixel(2, 0));
        assert_eq!(r.pixel(1, 1), img.pixel(3, 1));
        assert_eq!(r.pixel(2, 0), None);
        assert_eq!(r.row(1).unwrap().len(), 6);
        assert!(img.sub(Rect::new(3, 0, 2, 1)).is_err());
        assert!(img.sub(Rect::new(usize::MAX, 0, 2, 1)).is_err());
        assert!(img.sub(Rect::new(0, 0, 0, 1)).is_err());
        let odd = Rgb8View::packed(&buf[..18], 3, 2).unwrap();
        assert_eq!(
            odd.split_side_by_side().unwrap_err(),
            ImageError::OddSideBySideWidth { width: 3 }
        );
    }

    #[test]
    fn gray_conversion_matches_opencv_formula() {
        assert_eq!(rgb_to_gray(255, 255, 255), 255);
        assert_eq!(rgb_to_gray(0, 0, 0), 0);
        // OpenCV: cvtColor([[[0,0,255]]] BGR) = 76 for pure red.
        assert_eq!(rgb_to_gray(255, 0, 0), 76);
        assert_eq!(rgb_to_gray(0, 255, 0), 150);
        assert_eq!(rgb_to_gray(0, 0, 255), 29);
        let rgb = [255u8, 0, 0, 0, 255, 0];
        let mut g = [0u8; 2];
        let view = Rgb8View::packed(&rgb, 2, 1).unwrap();
        view.to_gray(&mut Gray8Mut::packed(&mut g, 2, 1).unwrap())
            .unwrap();
        assert_eq!(g, [76, 150]);
    }
}
