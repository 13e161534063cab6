//! The image's global shift from one frame to the next (the camera's own motion), from integral
//! projections: the column profile (green summed down every [`PROFILE_STEP`]-th row) and the row
//! profile (green summed over [`ROW_STRIPS`] strips of [`STRIP_WIDTH`] pixels across each row) of
//! each frame are matched
//! against the previous frame's, mean removed over the overlap, by the sum of absolute
//! differences over shifts up to [`MAX_SHIFT`] pixels, refined to sub-pixel by a parabola through
//! the minimum and its neighbours.
//!
//! The tissue fills most of a laparoscopic view, so the profiles follow it; instruments that move
//! on their own are a small part of each sum. Pan and tilt of the scope shift the view almost
//! uniformly; the estimate is what the tracker's instrument-of-interest rule subtracts, so that
//! an instrument standing still while the camera moves does not count as moving.
//!
//! Work per frame: `W H / PROFILE_STEP + 64 H` pixel reads and `(2 MAX_SHIFT + 1) (W + H)` profile
//! operations; memory: four profiles of at most [`MAX_WIDTH`] and [`MAX_HEIGHT`] entries. The
//! tracker feeds the rows to [`ShiftEstimator::observe_row`] while the binarization has each row
//! in cache ([`begin`](ShiftEstimator::begin), rows, [`finish`](ShiftEstimator::finish)), so the
//! profiles do not read the frame from memory a second time.

use super::{MAX_HEIGHT, MAX_WIDTH};
use crate::image::Rgb8View;

/// The column profile sums every this many rows.
pub const PROFILE_STEP: usize = 16;
/// Strips of [`STRIP_WIDTH`] pixels across each row that the row profile sums.
pub const ROW_STRIPS: usize = 8;
/// Pixels of each strip.
pub const STRIP_WIDTH: usize = 8;
/// Largest shift searched, pixels per frame (in each direction, along each axis).
pub const MAX_SHIFT: usize = 24;

/// The estimator: this and the previous frame's profiles.
#[derive(Debug, Clone)]
pub struct ShiftEstimator {
    /// Column and row profiles, two of each; `cur` says which pair is this frame's (the other is
    /// the previous frame's), so a frame swaps an index, not the arrays.
    cols: [[u32; MAX_WIDTH]; 2],
    rows: [[u32; MAX_HEIGHT]; 2],
    /// This frame's profiled rows summed byte by byte (all three channels, so the sum is one
    /// contiguous, vectorised add a row); `finish` takes the green bytes into `cols`. At most
    /// `MAX_HEIGHT / PROFILE_STEP` (68) rows of 255: below 2^16.
    row_bytes: [u16; 3 * MAX_WIDTH],
    cur: usize,
    size: Option<(usize, usize)>,
    /// The frame being profiled (between `begin` and `finish`) and its rows seen so far.
    pending: Option<(usize, usize)>,
    rows_seen: usize,
}

impl Default for ShiftEstimator {
    fn default() -> Self {
        Self::new()
    }
}

impl ShiftEstimator {
    /// No previous frame.
    pub const fn new() -> Self {
        Self {
            cols: [[0; MAX_WIDTH]; 2],
            rows: [[0; MAX_HEIGHT]; 2],
            row_bytes: [0; 3 * MAX_WIDTH],
            cur: 0,
            size: None,
            pending: None,
            rows_seen: 0,
        }
    }

    /// Forgets the previous frame.
    pub fn reset(&mut self) {
        self.size = None;
        self.pending = None;
    }

    /// The shift `(dx, dy)` in view pixels of `rgb`'s content from the previous frame's (a point
    /// at `x` then is near `x + dx` now); `None` for the first frame, after a size change, or
    /// when the frame exceeds the capacity.
    pub fn update(&mut self, rgb: &Rgb8View<'_>) -> Option<(f32, f32)> {
        self.begin(rgb.width(), rgb.height());
        self.finish(rgb)
    }

    /// Starts the profiles of a `width` x `height` frame, whose rows then go to
    /// [`observe_row`](Self::observe_row) in order. Returns `false` (and forgets the previous
    /// frame) when the size is 0 or exceeds the capacity.
    pub fn begin(&mut self, width: usize, height: usize) -> bool {
        if width > MAX_WIDTH || height > MAX_HEIGHT || width == 0 || height == 0 {
            self.size = None;
            self.pending = None;
            return false;
        }
        self.cur ^= 1;
        self.row_bytes[..3 * width].fill(0);
        self.pending = Some((width, height));
        self.rows_seen = 0;
        true
    }

    /// Adds row `y` (`3 width` bytes of RGB) of the frame begun to the profiles. Rows must come
    /// in order, each once; a row out of order is ignored, and [`finish`](Self::finish) then
    /// profiles the whole frame itself.
    pub fn observe_row(&mut self, y: usize, line: &[u8]) {
        let Some((w, h)) = self.pending else { return };
        if y != self.rows_seen || y >= h {
            return;
        }
        let c = self.cur;
        // Green bytes (offset 1, every 3 bytes a pixel) of ROW_STRIPS short strips across the
        // row: a few cache lines a row.
        let strip_step = (w / ROW_STRIPS).max(1);
        let (pixels, _) = line.as_chunks::<3>();
        let pixels = &pixels[..w.min(pixels.len())];
        let mut sum = 0u32;
        for k in 0..ROW_STRIPS {
            let x0 = k * strip_step + strip_step / 2;
            if let Some(strip) = pixels.get(x0..(x0 + STRIP_WIDTH).min(pixels.len())) {
                sum += strip.iter().map(|p| u32::from(p[1])).sum::<u32>();
            }
        }
        self.rows[c][y] = sum;
        if y.is_multiple_of(PROFILE_STEP) {
            for (acc, &b) in self.row_bytes[..3 * w].iter_mut().zip(line) {
                *acc += u16::from(b);
            }
        }
        self.rows_seen += 1;
    }

    /// Ends the frame begun: the shift of `rgb` (the frame whose rows were observed; rows not
    /// observed are read from it now) from the previous frame, as [`update`](Self::update).
    pub fn finish(&mut self, rgb: &Rgb8View<'_>) -> Option<(f32, f32)> {
        let (w, h) = self.pending.take()?;
        if (rgb.width(), rgb.height()) != (w, h) {
            self.size = None;
            return None;
        }
        if self.rows_seen != h {
            self.row_bytes[..3 * w].fill(0);
            self.pending = Some((w, h));
            self.rows_seen = 0;
            for y in 0..h {
                let Some(line) = rgb.row(y) else {
                    self.rows[self.cur][y] = 0;
                    self.rows_seen += 1;
                    continue;
                };
                self.observe_row(y, line);
            }
            self.pending = None;
        }
        let (c, p) = (self.cur, self.cur ^ 1);
        let (green, _) = self.row_bytes[..3 * w].as_chunks::<3>();
        for (col, px) in self.cols[c][..w].iter_mut().zip(green) {
            *col = u32::from(px[1]);
        }
        let prev = self.size.replace((w, h));
        if prev != Some((w, h)) {
            return None;
        }
        let dx = best_shift(&self.cols[p][..w], &self.cols[c][..w]);
        let dy = best_shift(&self.rows[p][..h], &self.rows[c][..h]);
        Some((dx, dy))
    }
}

/// The shift `s` minimising the mean absolute difference of the mean-removed profiles
/// `cur[i + s]` and `prev[i]` over their overlap (at least half the profile), sub-pixel.
/// Integers throughout (the means rounded), so it vectorises.
fn best_shift(prev: &[u32], cur: &[u32]) -> f32 {
    let n = prev.len().min(cur.len());
    let max = MAX_SHIFT.min(n / 4);
    let mut cost = [f32::INFINITY; 2 * MAX_SHIFT + 1];
    // Sums over the overlaps from the totals and the ends left out (at most MAX_SHIFT each).
    let total = |v: &[u32]| v.iter().map(|&x| u64::from(x)).sum::<u64>();
    let (tp, tq) = (total(&prev[..n]), total(&cur[..n]));
    let head = |v: &[u32], k: usize| total(&v[..k]);
    let tail = |v: &[u32], k: usize| total(&v[n - k..n]);
    for (k, c) in cost.iter_mut().enumerate().take(2 * max + 1) {
        let s = k as isize - max as isize;
        let (p0, c0) = if s >= 0 {
            (0, s as usize)
        } else {
            ((-s) as usize, 0)
        };
        let len = n - s.unsigned_abs();
        let (p, q) = (&prev[p0..p0 + len], &cur[c0..c0 + len]);
        let a = s.unsigned_abs();
        // s >= 0: prev without its last a, cur without its first a; s < 0 the other way.
        let (sp, sq) = if s >= 0 {
            (tp - tail(prev, a), tq - head(cur, a))
        } else {
            (tp - head(prev, a), tq - tail(cur, a))
        };
        // A profile value is at most 68 (1080 / 16 rows) or 64 (strip pixels) sums of 255,
        // below 17 400, so a mean-removed difference is below 52 200 and a sum of at most 1920
        // of them below 10^8: i32 and u32 hold them, and u32 lanes vectorise twice as wide.
        let offset = ((sp as i64 - sq as i64) / len.max(1) as i64) as i32;
        let sad: u32 = p
            .iter()
            .zip(q)
            .map(|(&a, &b)| (a as i32 - b as i32 - offset).unsigned_abs())
            .sum();
        *c = sad as f32 / len as f32;
    }
    let used = &cost[..2 * max + 1];
    let Some((k, _)) = used.iter().enumerate().min_by(|a, b| a.1.total_cmp(b.1)) else {
        return 0.0;
    };
    let mut s = k as f32 - max as f32;
    if k > 0 && k + 1 < used.len() {
        let (a, b, c) = (used[k - 1], used[k], used[k + 1]);
        let d = a - 2.0 * b + c;
        if d > 0.0 {
            s += (0.5 * (a - c) / d).clamp(-0.5, 0.5);
        }
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A texture `h(x) + h(y)` of a hashed sequence `h`, moved by `(ox, oy)`.
    fn texture(w: usize, h: usize, ox: i32, oy: i32) -> [u8; 64 * 48 * 3] {
        let hash = |k: i32| {
            let mut z = (k as u32).wrapping_add(0x9E37_79B9);
            z = (z ^ (z >> 16)).wrapping_mul(0x85EB_CA6B);
            z = (z ^ (z >> 13)).wrapping_mul(0xC2B2_AE35);
            ((z ^ (z >> 16)) & 0x7f) as u8
        };
        let mut img = [0u8; 64 * 48 * 3];
        for y in 0..h {
            for x in 0..w {
                let (u, v) = (x as i32 - ox, y as i32 - oy);
                img[(y * w + x) * 3 + 1] = hash(u) + hash(v + 1000);
            }
        }
        img
    }

    /// Rows handed over one by one (as the binarization does) give the shifts of `update`, bit
    /// for bit; a frame with a row missing or out of order falls back to reading the frame.
    #[test]
    fn rows_observed_during_binarization_give_the_shifts_of_update() {
        let (w, h) = (64, 48);
        let frames = [(0, 0), (3, -2), (5, 1), (5, 1), (-4, 6), (2, 2)];
        let (mut whole, mut fed) = (ShiftEstimator::new(), ShiftEstimator::new());
        for (k, &(ox, oy)) in frames.iter().enumerate() {
            let img = texture(w, h, ox, oy);
            let view = Rgb8View::packed(&img, w, h).unwrap();
            let want = whole.update(&view);
            assert!(fed.begin(w, h));
            for y in 0..h {
                // Frame 3 skips row 7, frame 4 repeats row 10: both must still match.
                if (k == 3 && y == 7) || (k == 4 && y == 11) {
                    fed.observe_row(10, view.row(10).unwrap());
                    continue;
                }
                fed.observe_row(y, view.row(y).unwrap());
            }
            let got = fed.finish(&view);
            assert_eq!(
                got.map(|(x, y)| (x.to_bits(), y.to_bits())),
                want.map(|(x, y)| (x.to_bits(), y.to_bits())),
                "frame {k}"
            );
            if k > 0 {
                assert!(got.is_some());
            }
        }
    }

    #[test]
    fn finds_the_shift_of_a_moved_texture() {
        let (w, h) = (64, 48);
        let mut est = ShiftEstimator::new();
        let a = texture(w, h, 0, 0);
        assert_eq!(est.update(&Rgb8View::packed(&a, w, h).unwrap()), None);
        let b = texture(w, h, 3, -2);
        let (dx, dy) = est.update(&Rgb8View::packed(&b, w, h).unwrap()).unwrap();
        assert!(
            (dx - 3.0).abs() < 0.5 && (dy + 2.0).abs() < 0.5,
            "{dx} {dy}"
        );
        let (dx, dy) = est.update(&Rgb8View::packed(&b, w, h).unwrap()).unwrap();
        assert!(dx.abs() < 0.5 && dy.abs() < 0.5, "{dx} {dy}");
    }
}
