//! Rectification of a raw camera view: a per-pixel remap table in fixed point, applied with
//! bilinear interpolation.
//!
//! The table says, for every pixel of the rectified view, where in the raw view to sample, in
//! 1/32 pixel ([`MapCoord`], `I27F5`). It is computed once from a stereo calibration by std code
//! (`calib::RectifyMaps`, the equivalent of OpenCV's `stereoRectify` and
//! `initUndistortRectifyMap`) and applied here every frame. The arithmetic is OpenCV's
//! `remap(INTER_LINEAR, BORDER_CONSTANT)` on 1/32-pixel maps: the four weights are
//! `(32 - fx)(32 - fy)`, `fx (32 - fy)`, `(32 - fx) fy` and `fx fy`, they sum to 1024, the
//! result is rounded half up, and a tap outside the raw view reads 0. OpenCV's 15-bit weight
//! table is this one times 32, so the two agree pixel for pixel where their maps agree.
//!
//! Work is bounded: four taps per output pixel, no search. There is one integer path, so every
//! build produces the same bytes.

use fixed::types::I27F5;

use crate::image::{ImageError, Rgb8View};

/// A source coordinate in raw-view pixels, 5 fractional bits (1/32 px).
pub type MapCoord = I27F5;

/// Fractional bits of a [`MapCoord`].
pub const MAP_FRAC_BITS: u32 = 5;

const FRAC_ONE: i32 = 1 << MAP_FRAC_BITS;
const FRAC_MASK: i32 = FRAC_ONE - 1;
/// Weights sum to `FRAC_ONE^2`; half of it rounds.
const WEIGHT_SHIFT: u32 = 2 * MAP_FRAC_BITS;
/// Bits per channel lane of the packed sum.
const LANE: u32 = 21;
/// The rounding half added to each of the three lanes.
const ROUND_LANES: u64 = (1 << (WEIGHT_SHIFT - 1)) * (1 | (1 << LANE) | (1 << (2 * LANE)));

/// Where one rectified pixel samples the raw view.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct MapEntry {
    /// Raw-view column.
    pub x: MapCoord,
    /// Raw-view row.
    pub y: MapCoord,
}

impl MapEntry {
    /// An entry from raw-view coordinates in pixels, rounded to the nearest 1/32 pixel (ties
    /// to even, as OpenCV's `cvRound`); coordinates far outside any view (or not finite) are
    /// clamped to a point that samples nothing.
    pub fn from_f64(x: f64, y: f64) -> Self {
        Self {
            x: to_coord(x),
            y: to_coord(y),
        }
    }
}

/// Far enough outside a 1920-pixel view that all four taps miss.
const OUTSIDE: f64 = -8192.0;

fn to_coord(v: f64) -> MapCoord {
    let v = if v.is_finite() {
        v.clamp(OUTSIDE, -OUTSIDE)
    } else {
        OUTSIDE
    };
    // The clamp keeps the product inside i32.
    MapCoord::from_bits(libm::rint(v * f64::from(FRAC_ONE)) as i32)
}

/// A remap table that could not be used.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RemapError {
    /// The table holds a different number of entries than the view has pixels.
    TableSize {
        /// Entries needed (`width * height`).
        needed: usize,
        /// Entries given.
        got: usize,
    },
    /// The output buffer is not `width * height * 3` bytes.
    OutputSize {
        /// Bytes needed.
        needed: usize,
        /// Bytes given.
        got: usize,
    },
    /// The raw view's size is not the table's.
    SourceSize {
        /// The table's view width and height.
        table: (usize, usize),
        /// The raw view's width and height.
        source: (usize, usize),
    },
    /// The view geometry itself is invalid.
    Image(ImageError),
}

impl core::fmt::Display for RemapError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::TableSize { needed, got } => {
                write!(
                    f,
                    "the remap table has {got} entries, the view needs {needed}"
                )
            }
            Self::OutputSize { needed, got } => {
                write!(
                    f,
                    "the rectified buffer has {got} bytes, the view needs {needed}"
                )
            }
            Self::SourceSize { table, source } => write!(
                f,
                "the raw view is {} x {}, the rectification was made for {} x {}",
                source.0, source.1, table.0, table.1
            ),
            Self::Image(e) => write!(f, "{e}"),
        }
    }
}

/// A checked remap table of a `width x height` view (the rectified view has the raw view's
/// size, as OpenCV's default `newImageSize`).
#[derive(Debug, Clone, Copy)]
pub struct RemapTable<'a> {
    entries: &'a [MapEntry],
    width: usize,
    height: usize,
}

impl<'a> RemapTable<'a> {
    /// A table of `width * height` entries, row-major.
    pub fn new(entries: &'a [MapEntry], width: usize, height: usize) -> Result<Self, RemapError> {
        let needed = width
            .checked_mul(height)
            .ok_or(RemapError::Image(ImageError::TooLarge))?;
        if needed == 0 {
            return Err(RemapError::Image(ImageError::EmptyImage));
        }
        if entries.len() != needed {
            return Err(RemapError::TableSize {
                needed,
                got: entries.len(),
            });
        }
        Ok(Self {
            entries,
            width,
            height,
        })
    }

    /// Width of the view.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Height of the view.
    pub fn height(&self) -> usize {
        self.height
    }

    /// Rectifies `src` into `out` (packed RGB, `width * height * 3` bytes) and returns the
    /// rectified view.
    pub fn apply<'o>(
        &self,
        src: &Rgb8View<'_>,
        out: &'o mut [u8],
    ) -> Result<Rgb8View<'o>, RemapError> {
        self.apply_rows(src, out, 0, self.height)?;
        Rgb8View::packed(out, self.width, self.height).map_err(RemapError::Image)
    }

    /// Rectifies rows `y0..y1` (clipped to the view) of `src` into the same rows of `out`
    /// (packed RGB of the whole view); the other rows of `out` are left as they are.
    pub fn apply_rows(
        &self,
        src: &Rgb8View<'_>,
        out: &mut [u8],
        y0: usize,
        y1: usize,
    ) -> Result<(), RemapError> {
        let (w, h) = (self.width, self.height);
        if (src.width(), src.height()) != (w, h) {
            return Err(RemapError::SourceSize {
                table: (w, h),
                source: (src.width(), src.height()),
            });
        }
        let needed = w * h * 3;
        if out.len() != needed {
            return Err(RemapError::OutputSize {
                needed,
                got: out.len(),
            });
        }
        let (wi, hi) = (w as i32, h as i32);
        let (data, stride) = (src.bytes(), src.stride());
        let (y0, y1) = (y0.min(h), y1.min(h).max(y0.min(h)));
        let rows_out = out.chunks_exact_mut(w * 3).skip(y0).take(y1 - y0);
        let rows_map = self.entries.chunks_exact(w).skip(y0);
        for (row_out, row_map) in rows_out.zip(rows_map) {
            for (px, e) in row_out.chunks_exact_mut(3).zip(row_map) {
                let (qx, qy) = (e.x.to_bits(), e.y.to_bits());
                let (sx, sy) = (qx >> MAP_FRAC_BITS, qy >> MAP_FRAC_BITS);
                let (fx, fy) = (qx & FRAC_MASK, qy & FRAC_MASK);
                if sx >= 0 && sy >= 0 && sx + 1 < wi && sy + 1 < hi {
                    // Inside: the two rows' six bytes each, one bounds check per row. The three
                    // channels are summed at once, in 21-bit lanes of one u64 (a lane's sum is
                    // at most 1024 * 255 < 2^21, so no lane carries into the next).
                    let at = sy as usize * stride + sx as usize * 3;
                    if let (Some(r0), Some(r1)) =
                        (data.get(at..at + 6), data.get(at + stride..at + stride + 6))
                    {
                        let lanes = |p: &[u8]| {
                            u64::from(p[0])
                                | (u64::from(p[1]) << LANE)
                                | (u64::from(p[2]) << (2 * LANE))
                        };
                        let (gx, gy) = ((FRAC_ONE - fx) as u64, (FRAC_ONE - fy) as u64);
                        let (fx, fy) = (fx as u64, fy as u64);
                        let v = gx * gy * lanes(&r0[..3])
                            + fx * gy * lanes(&r0[3..])
                            + gx * fy * lanes(&r1[..3])
                            + fx * fy * lanes(&r1[3..])
                            + ROUND_LANES;
                        px[0] = ((v >> WEIGHT_SHIFT) & 0xFF) as u8;
                        px[1] = ((v >> (LANE + WEIGHT_SHIFT)) & 0xFF) as u8;
                        px[2] = ((v >> (2 * LANE + WEIGHT_SHIFT)) & 0xFF) as u8;
                    }
                } else if sx >= wi || sx + 1 < 0 || sy >= hi || sy + 1 < 0 {
                    px.fill(0);
                } else {
                    // Partly outside: taps outside read the border value 0.
                    let wts = [
                        (FRAC_ONE - fx) * (FRAC_ONE - fy),
                        fx * (FRAC_ONE - fy),
                        (FRAC_ONE - fx) * fy,
                        fx * fy,
                    ];
                    let taps = [(sx, sy), (sx + 1, sy), (sx, sy + 1), (sx + 1, sy + 1)];
                    let mut acc = [0i32; 3];
                    for ((x, y), wt) in taps.into_iter().zip(wts) {
                        if let Some(p) = tap(src, x, y) {
                            for (a, v) in acc.iter_mut().zip(p) {
                                *a += wt * i32::from(v);
                            }
                        }
                    }
                    for (o, a) in px.iter_mut().zip(acc) {
                        *o = round_weighted(a);
                    }
                }
            }
        }
        Ok(())
    }
}

/// The controller's rectification of both eyes: the two tables and the buffers the rectified
/// views are written to (all provided by the caller, sized for the eye).
pub struct StereoRectifier<'m> {
    /// The left eye's table.
    pub left_table: &'m [MapEntry],
    /// The right eye's table.
    pub right_table: &'m [MapEntry],
    /// The rectified left view, `width * height * 3` bytes.
    pub left_out: &'m mut [u8],
    /// The rectified right view, `width * height * 3` bytes.
    pub right_out: &'m mut [u8],
}

/// One eye's half of a [`StereoRectifier`], taken out while its view is borrowed.
pub struct EyeRectifier<'m> {
    table: &'m [MapEntry],
    out: &'m mut [u8],
}

impl EyeRectifier<'_> {
    /// Rectifies the raw view into this eye's buffer.
    pub fn apply<'s>(&'s mut self, raw: &Rgb8View<'_>) -> Result<Rgb8View<'s>, RemapError> {
        let (w, h) = (raw.width(), raw.height());
        RemapTable::new(self.table, w, h)?.apply(raw, self.out)
    }
}

impl<'m> StereoRectifier<'m> {
    /// Takes the left eye's table and buffer out (the rectifier keeps empty ones until
    /// [`put_left`](Self::put_left)).
    pub fn take_left(&mut self) -> EyeRectifier<'m> {
        EyeRectifier {
            table: core::mem::take(&mut self.left_table),
            out: core::mem::take(&mut self.left_out),
        }
    }

    /// Puts back what [`take_left`](Self::take_left) took.
    pub fn put_left(&mut self, eye: EyeRectifier<'m>) {
        self.left_table = eye.table;
        self.left_out = eye.out;
    }
}

impl StereoRectifier<'_> {
    /// Checks every size against a `width x height` eye.
    pub fn check(&self, width: usize, height: usize) -> Result<(), RemapError> {
        RemapTable::new(self.left_table, width, height)?;
        RemapTable::new(self.right_table, width, height)?;
        let needed = width * height * 3;
        for got in [self.left_out.len(), self.right_out.len()] {
            if got != needed {
                return Err(RemapError::OutputSize { needed, got });
            }
        }
        Ok(())
    }

    /// Rectifies rows `y0..y1` of the raw right view into the rectifier's right buffer and
    /// returns the buffer's view (rows outside `y0..y1` hold older frames' pixels: the
    /// controller reads only the rows it rectified).
    pub fn right_rows<'s>(
        &'s mut self,
        right: &Rgb8View<'_>,
        y0: usize,
        y1: usize,
    ) -> Result<Rgb8View<'s>, RemapError> {
        let (w, h) = (right.width(), right.height());
        RemapTable::new(self.right_table, w, h)?.apply_rows(right, self.right_out, y0, y1)?;
        Rgb8View::packed(self.right_out, w, h).map_err(RemapError::Image)
    }

    /// Rectifies a raw pair into the rectifier's buffers and returns the rectified views.
    pub fn apply<'s>(
        &'s mut self,
        left: &Rgb8View<'_>,
        right: &Rgb8View<'_>,
    ) -> Result<(Rgb8View<'s>, Rgb8View<'s>), RemapError> {
        let (w, h) = (left.width(), left.height());
        let l = RemapTable::new(self.left_table, w, h)?.apply(left, self.left_out)?;
        let r = RemapTable::new(self.right_table, w, h)?.apply(right, self.right_out)?;
        Ok((l, r))
    }
}

fn tap(src: &Rgb8View<'_>, x: i32, y: i32) -> Option<[u8; 3]> {
    if x < 0 || y < 0 {
        return None;
    }
    src.pixel(x as usize, y as usize)
}

fn round_weighted(v: i32) -> u8 {
    // Weights are non-negative and sum to 1024: the result fits a byte.
    ((v + (1 << (WEIGHT_SHIFT - 1))) >> WEIGHT_SHIFT).clamp(0, 255) as u8
}

#[cfg(test)]
mod tests {
    use super::*;

    fn image(w: usize, h: usize) -> [u8; 4 * 3 * 3] {
        let mut d = [0u8; 36];
        for y in 0..h {
            for x in 0..w {
                for k in 0..3 {
                    d[(y * w + x) * 3 + k] = (10 * x + 40 * y + k) as u8;
                }
            }
        }
        d
    }

    #[test]
    fn an_identity_table_copies_and_a_half_pixel_shift_averages() {
        let src = image(4, 3);
        let view = Rgb8View::packed(&src, 4, 3).unwrap();
        let mut ident = [MapEntry::default(); 12];
        for (i, e) in ident.iter_mut().enumerate() {
            *e = MapEntry::from_f64((i % 4) as f64, (i / 4) as f64);
        }
        let mut out = [0u8; 36];
        let t = RemapTable::new(&ident, 4, 3).unwrap();
        t.apply(&view, &mut out).unwrap();
        assert_eq!(out, src);

        // Half a pixel right and down: the mean of four neighbours, rounded half up.
        let mut shifted = ident;
        for e in &mut shifted {
            *e = MapEntry::from_f64(e.x.to_num::<f64>() + 0.5, e.y.to_num::<f64>() + 0.5);
        }
        let t = RemapTable::new(&shifted, 4, 3).unwrap();
        t.apply(&view, &mut out).unwrap();
        // (0 + 10 + 40 + 50) / 4 = 25 for the red of pixel (0, 0).
        assert_eq!(out[0], 25);
        // Pixel (3, 0) samples x = 3.5: its right taps are outside and read 0.
        // (30 * 16 * 16 + 70 * 16 * 16) / 1024 = 25.
        assert_eq!(out[9], 25);
        // The last row samples y = 2.5: half its weight outside.
        // (80 + 90) * 256 / 1024 = 42.5, rounded up.
        assert_eq!(out[8 * 3], 43);
    }

    #[test]
    fn far_outside_and_non_finite_coordinates_read_zero_and_sizes_are_checked() {
        let src = image(4, 3);
        let view = Rgb8View::packed(&src, 4, 3).unwrap();
        let mut table = [MapEntry::from_f64(f64::NAN, 1e300); 12];
        table[1] = MapEntry::from_f64(-1.0, 0.0);
        let mut out = [7u8; 36];
        RemapTable::new(&table, 4, 3)
            .unwrap()
            .apply(&view, &mut out)
            .unwrap();
        assert!(out.iter().all(|&v| v == 0));
        assert_eq!(
            RemapTable::new(&table[..11], 4, 3).unwrap_err(),
            RemapError::TableSize {
                needed: 12,
                got: 11
            }
        );
        let t = RemapTable::new(&table, 4, 3).unwrap();
        assert!(matches!(
            t.apply(&view, &mut out[..35]),
            Err(RemapError::OutputSize { .. })
        ));
        let small = Rgb8View::packed(&src[..27], 3, 3).unwrap();
        assert!(matches!(
            t.apply(&small, &mut out),
            Err(RemapError::SourceSize { .. })
        ));
    }
}
