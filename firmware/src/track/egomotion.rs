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
//! operations; memory: four profiles of at most [`MAX_WIDTH`] and [`MAX_HEIGHT`] entries.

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
    cur: usize,
    size: Option<(usize, usize)>,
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
            cur: 0,
            size: None,
        }
    }

    /// Forgets the previous frame.
    pub fn reset(&mut self) {
        self.size = None;
    }

    /// The shift `(dx, dy)` in view pixels of `rgb`'s content from the previous frame's (a point
    /// at `x` then is near `x + dx` now); `None` for the first frame, after a size change, or
    /// when the frame exceeds the capacity.
    pub fn update(&mut self, rgb: &Rgb8View<'_>) -> Option<(f32, f32)> {
        let (w, h) = (rgb.width(), rgb.height());
        if w > MAX_WIDTH || h > MAX_HEIGHT || w == 0 || h == 0 {
            self.size = None;
            return None;
        }
        self.cur ^= 1;
        let (c, p) = (self.cur, self.cur ^ 1);
        let (cols, rows) = (&mut self.cols[c][..w], &mut self.rows[c][..h]);
        cols.fill(0);
        let strip_step = (w / ROW_STRIPS).max(1);
        for (y, r) in rows.iter_mut().enumerate() {
            let Some(line) = rgb.row(y) else {
                *r = 0;
                continue;
            };
            // Green bytes (offset 1, every 3 bytes a pixel) of ROW_STRIPS short strips across
            // the row: a few cache lines a row, not the whole frame.
            let mut sum = 0u32;
            for k in 0..ROW_STRIPS {
                let x0 = k * strip_step + strip_step / 2;
                for x in x0..(x0 + STRIP_WIDTH).min(w) {
                    sum += line.get(3 * x + 1).map_or(0, |&g| u32::from(g));
                }
            }
            *r = sum;
            if y % PROFILE_STEP == 0 {
                for (col, px) in cols.iter_mut().zip(line.chunks_exact(3)) {
                    *col += u32::from(px[1]);
                }
            }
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
        // Profile values stay far below 2^31 (at most 1080 / 16 or 64 sums of 255), so the
        // mean-removed differences fit in i32.
        let offset = ((sp as i64 - sq as i64) / len.max(1) as i64) as i32;
        let sad: u64 = p
            .iter()
            .zip(q)
            .map(|(&a, &b)| u64::from((a as i32 - b as i32 - offset).unsigned_abs()))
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
