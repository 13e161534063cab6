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

use super::mask::{BitMask, MAX_WORDS_PER_ROW};
use super::{MAX_HEIGHT, MAX_MORPH};

/// The words of a row that hold set bits: `lo..hi`, empty when `lo >= hi`.
#[derive(Debug, Clone, Copy, Default)]
struct Span {
    lo: u8,
    hi: u8,
}

impl Span {
    const EMPTY: Span = Span { lo: 0, hi: 0 };

    fn is_empty(self) -> bool {
        self.lo >= self.hi
    }

    fn range(self) -> core::ops::Range<usize> {
        usize::from(self.lo)..usize::from(self.hi).max(usize::from(self.lo))
    }

    /// The span of the set words of `row`.
    fn of(row: &[u64]) -> Span {
        let Some(lo) = row.iter().position(|&w| w != 0) else {
            return Span::EMPTY;
        };
        let hi = row.iter().rposition(|&w| w != 0).map_or(lo, |i| i) + 1;
        // Rows hold at most MAX_WORDS_PER_ROW (30) words, so the indices fit a byte.
        Span {
            lo: lo as u8,
            hi: hi as u8,
        }
    }
}

/// Horizontal pass of radius `R` over the words `out` of one row from `src` into `dst`: bit `x`
/// of the result combines bits `x-R..=x+R` with OR (`DIL`, outside = 0) or AND (outside = 1; the
/// padding bits of the last word count as outside); the other words of `dst` are cleared. Shifts
/// are constants and the row sits in a buffer with one outside word on each side, so the loop is
/// branch-free and vectorises.
fn horizontal<const R: u32, const DIL: bool>(src: &[u64], dst: &mut [u64], out: Span, last: u64) {
    let n = src.len().min(dst.len()).min(MAX_WORDS_PER_ROW);
    if n == 0 {
        return;
    }
    let words = out.range();
    let (a, b) = (words.start.min(n), words.end.min(n));
    if a >= b {
        dst.fill(0);
        return;
    }
    dst[..a].fill(0);
    dst[b..].fill(0);
    let outside = if DIL { 0 } else { u64::MAX };
    let mut p = [outside; MAX_WORDS_PER_ROW + 2];
    // Words a-1..=b of the row (those the result's words read), at p[a..=b+1].
    let (c0, c1) = (a.saturating_sub(1), (b + 1).min(n));
    p[c0 + 1..=c1].copy_from_slice(&src[c0..c1]);
    if !DIL && c1 == n {
        p[n] |= !last;
    }
    // Word i reads p[i..i + 3]: its left neighbour, itself, its right neighbour.
    for (d, lwr) in dst[a..b].iter_mut().zip(p[a..b + 2].windows(3)) {
        let (l, w, r) = (lwr[0], lwr[1], lwr[2]);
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

/// Horizontal pass of radius `r` (1..=[`MAX_MORPH`]) over the words `out` of one row.
fn horizontal_row(src: &[u64], dst: &mut [u64], out: Span, r: u32, dilate: bool, last: u64) {
    macro_rules! go {
        ($($r:literal)*) => {
            match (r, dilate) {
                $(($r, true) => horizontal::<$r, true>(src, dst, out, last),
                  ($r, false) => horizontal::<$r, false>(src, dst, out, last),)*
                _ => {}
            }
        };
    }
    go!(1 2 3 4 5 6 7 8);
}

/// Vertical pass of radius `r` from `src` into `dst` (same size), given a span of each row of
/// `src` that holds all its set words (`spans`, replaced by such spans of `dst`'s rows). Only the
/// words where a row of the window holds set bits are combined (a dilation ORs each row over its
/// own span, an erosion ANDs over the spans' intersection), so the work follows the content.
fn vertical(src: &BitMask, dst: &mut BitMask, r: usize, dilate: bool, spans: &mut [Span]) {
    let h = src.height().min(spans.len()).min(MAX_HEIGHT);
    let wpr = src.words_per_row();
    let s = src.words();
    let d = dst.words_mut();
    let mut input = [Span::EMPTY; MAX_HEIGHT];
    input[..h].copy_from_slice(&spans[..h]);
    for (y, span_out) in spans.iter_mut().enumerate().take(h) {
        let (y0, y1) = (y.saturating_sub(r), (y + r).min(h - 1));
        let window = &input[y0..=y1];
        let Some(out) = d.get_mut(y * wpr..(y + 1) * wpr) else {
            return;
        };
        let span = if dilate {
            window
                .iter()
                .filter(|sp| !sp.is_empty())
                .fold(Span::EMPTY, |a, &sp| {
                    if a.is_empty() {
                        sp
                    } else {
                        Span {
                            lo: a.lo.min(sp.lo),
                            hi: a.hi.max(sp.hi),
                        }
                    }
                })
        } else {
            window
                .iter()
                .fold(Span { lo: 0, hi: u8::MAX }, |a, sp| Span {
                    lo: a.lo.max(sp.lo),
                    hi: a.hi.min(sp.hi),
                })
        };
        let span = if span.is_empty() { Span::EMPTY } else { span };
        *span_out = span;
        // Outside the span every row of the window is 0 (dilation) or one of them is
        // (erosion): the result is 0 there.
        let words = span.range();
        let (a, b) = (words.start.min(wpr), words.end.min(wpr));
        out[..a].fill(0);
        out[b..].fill(0);
        let Some(o) = out.get_mut(a..b) else {
            continue;
        };
        let mut first = true;
        for (yy, sp) in (y0..=y1).zip(window) {
            // A row with no set word adds nothing to a dilation.
            if dilate && sp.is_empty() {
                continue;
            }
            let Some(row) = s.get(yy * wpr + a..yy * wpr + b) else {
                return;
            };
            if first {
                o.copy_from_slice(row);
                first = false;
            } else if dilate {
                for (o, v) in o.iter_mut().zip(row) {
                    *o |= v;
                }
            } else {
                for (o, v) in o.iter_mut().zip(row) {
                    *o &= v;
                }
            }
        }
        if first {
            o.fill(0);
        }
    }
}

/// The spans of the set words of `mask`'s rows.
fn row_spans(mask: &BitMask, spans: &mut [Span; MAX_HEIGHT]) {
    for (y, sp) in spans.iter_mut().enumerate().take(mask.height()) {
        *sp = mask.row(y).map_or(Span::EMPTY, Span::of);
    }
}

/// `n` passes of the 3x3 square on `mask`, given a span of each row that holds its set words
/// (replaced by such spans of the result).
fn square(mask: &mut BitMask, tmp: &mut BitMask, n: u8, dilate: bool, spans: &mut [Span]) {
    if n == 0 || mask.height() == 0 || !tmp.set_size(mask.width(), mask.height()) {
        return;
    }
    let r = u32::from(n).min(MAX_MORPH as u32);
    let h = mask.height().min(spans.len());
    // Vertical segment into `tmp`, then the horizontal one back into `mask`.
    vertical(mask, tmp, r as usize, dilate, spans);
    let last = mask.last_word_mask();
    let wpr = mask.words_per_row();
    for (y, sp) in spans.iter_mut().enumerate().take(h) {
        // A radius below 64 bits reaches at most one word to each side; an erosion stays
        // within the words it had.
        if dilate && !sp.is_empty() {
            *sp = Span {
                lo: sp.lo.saturating_sub(1),
                hi: (usize::from(sp.hi) + 1).min(wpr) as u8,
            };
        }
        if let (Some(src), Some(dst)) = (tmp.row(y), mask.row_mut(y)) {
            horizontal_row(src, dst, *sp, r, dilate, last);
        }
    }
}

/// `n` dilations with the 3x3 square (OpenCV `dilate(iterations=n)`, default border), in place;
/// `tmp` is scratch of the same capacity.
pub fn dilate(mask: &mut BitMask, tmp: &mut BitMask, n: u8) {
    let mut spans = [Span::EMPTY; MAX_HEIGHT];
    row_spans(mask, &mut spans);
    square(mask, tmp, n, true, &mut spans);
}

/// `n` erosions with the 3x3 square (OpenCV `erode(iterations=n)`, default border), in place.
pub fn erode(mask: &mut BitMask, tmp: &mut BitMask, n: u8) {
    let mut spans = [Span::EMPTY; MAX_HEIGHT];
    row_spans(mask, &mut spans);
    square(mask, tmp, n, false, &mut spans);
}

/// `dilations` dilations then `erosions` erosions (a closing when both are equal), in place.
pub fn close(mask: &mut BitMask, tmp: &mut BitMask, dilations: u8, erosions: u8) {
    // The rows' spans are read once; each pass hands on spans of its result.
    let mut spans = [Span::EMPTY; MAX_HEIGHT];
    row_spans(mask, &mut spans);
    square(mask, tmp, dilations, true, &mut spans);
    square(mask, tmp, erosions, false, &mut spans);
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
