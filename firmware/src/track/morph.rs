//! Dilation and erosion with a 3x3 square, repeated, on bit-packed masks.
//!
//! # Border rule (OpenCV's default)
//! `cv2.dilate`/`cv2.erode` with the default `BORDER_CONSTANT` and
//! `morphologyDefaultBorderValue()` behave as if the pixels outside the image were absent:
//! outside pixels never set a pixel in a dilation and never clear one in an erosion (the border
//! is background for dilation and foreground for erosion). `n` iterations of the 3x3 square equal
//! one pass of the `(2n+1) x (2n+1)` square clipped to the image (the image is a rectangle, so
//! every pixel of the clipped square is reached through in-image intermediates), and a square is
//! a horizontal then a vertical segment. Both are computed here on words: horizontally by shifts
//! with the neighbouring words' carries, vertically by OR/AND over the clipped rows.

use super::MAX_MORPH;
use super::mask::{BitMask, MAX_WORDS_PER_ROW};

/// Horizontal pass of radius `R` over one row from `src` into `dst`: bit `x` of the result
/// combines bits `x-R..=x+R` with OR (`DIL`, outside = 0) or AND (outside = 1; the padding bits
/// of the last word count as outside). Shifts are constants and the row sits in a buffer with
/// one outside word on each side, so the loop is branch-free and vectorises.
fn horizontal<const R: u32, const DIL: bool>(src: &[u64], dst: &mut [u64], last: u64) {
    let n = src.len().min(dst.len()).min(MAX_WORDS_PER_ROW);
    if n == 0 {
        return;
    }
    let outside = if DIL { 0 } else { u64::MAX };
    let mut p = [outside; MAX_WORDS_PER_ROW + 2];
    p[1..=n].copy_from_slice(&src[..n]);
    if !DIL {
        p[n] |= !last;
    }
    for (i, d) in dst.iter_mut().enumerate().take(n) {
        let (l, w, r) = (p[i], p[i + 1], p[i + 2]);
        let mut acc = w;
        for k in 1..=R {
            let from_left = (w << k) | (l >> (64 - k));
            let from_right = (w >> k) | (r << (64 - k));
            acc = if DIL {
                acc | from_left | from_right
            } else {
                acc & from_left & from_right
            };
        }
        *d = acc;
    }
    dst[n - 1] &= last;
}

/// Horizontal pass of radius `r` (1..=[`MAX_MORPH`]) over one row.
fn horizontal_row(src: &[u64], dst: &mut [u64], r: u32, dilate: bool, last: u64) {
    macro_rules! go {
        ($($r:literal)*) => {
            match (r, dilate) {
                $(($r, true) => horizontal::<$r, true>(src, dst, last),
                  ($r, false) => horizontal::<$r, false>(src, dst, last),)*
                _ => {}
            }
        };
    }
    go!(1 2 3 4 5 6 7 8);
}

/// Vertical pass of radius `r` from `src` into `dst` (same size).
fn vertical(src: &BitMask, dst: &mut BitMask, r: usize, dilate: bool) {
    let h = src.height();
    let wpr = src.words_per_row();
    let s = src.words();
    let d = dst.words_mut();
    for y in 0..h {
        let y0 = y.saturating_sub(r);
        let y1 = (y + r).min(h - 1);
        let Some(out) = d.get_mut(y * wpr..(y + 1) * wpr) else {
            return;
        };
        let Some(first) = s.get(y0 * wpr..(y0 + 1) * wpr) else {
            return;
        };
        out.copy_from_slice(first);
        for yy in y0 + 1..=y1 {
            let Some(row) = s.get(yy * wpr..(yy + 1) * wpr) else {
                return;
            };
            if dilate {
                for (o, v) in out.iter_mut().zip(row) {
                    *o |= v;
                }
            } else {
                for (o, v) in out.iter_mut().zip(row) {
                    *o &= v;
                }
            }
        }
    }
}

fn square(mask: &mut BitMask, tmp: &mut BitMask, n: u8, dilate: bool) {
    if n == 0 || mask.height() == 0 || !tmp.set_size(mask.width(), mask.height()) {
        return;
    }
    let r = u32::from(n).min(MAX_MORPH as u32);
    // Vertical segment into `tmp`, then the horizontal one back into `mask`.
    vertical(mask, tmp, r as usize, dilate);
    let last = mask.last_word_mask();
    for y in 0..mask.height() {
        if let (Some(src), Some(dst)) = (tmp.row(y), mask.row_mut(y)) {
            horizontal_row(src, dst, r, dilate, last);
        }
    }
}

/// `n` dilations with the 3x3 square (OpenCV `dilate(iterations=n)`, default border), in place;
/// `tmp` is scratch of the same capacity.
pub fn dilate(mask: &mut BitMask, tmp: &mut BitMask, n: u8) {
    square(mask, tmp, n, true);
}

/// `n` erosions with the 3x3 square (OpenCV `erode(iterations=n)`, default border), in place.
pub fn erode(mask: &mut BitMask, tmp: &mut BitMask, n: u8) {
    square(mask, tmp, n, false);
}

/// `dilations` dilations then `erosions` erosions (a closing when both are equal), in place.
pub fn close(mask: &mut BitMask, tmp: &mut BitMask, dilations: u8, erosions: u8) {
    dilate(mask, tmp, dilations);
    erode(mask, tmp, erosions);
}

/// Plain unpacked reference of one 3x3 pass (one byte per pixel, 0 or 1, row-major), with the
/// same border rule; used by the tests to check the packed path bit for bit.
pub fn reference_pass(src: &[u8], dst: &mut [u8], width: usize, height: usize, dilate: bool) {
    for y in 0..height {
        for x in 0..width {
            let mut acc = !dilate;
            for yy in y.saturating_sub(1)..=(y + 1).min(height - 1) {
                for xx in x.saturating_sub(1)..=(x + 1).min(width - 1) {
                    let v = src.get(yy * width + xx).copied().unwrap_or(0) != 0;
                    if dilate {
                        acc |= v;
                    } else {
                        acc &= v;
                    }
                }
            }
            if let Some(d) = dst.get_mut(y * width + x) {
                *d = u8::from(acc);
            }
        }
    }
}
