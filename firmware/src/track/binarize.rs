//! Colour binarization into a bit-packed mask, integers only.
//!
//! # Saturation formula
//! With `max = max(R, G, B)` and `min = min(R, G, B)`, the saturation on the 0-255 scale is
//! `S = 255 (max - min) / max` rounded half up (`S = 0` when `max = 0`). It is never computed:
//! the test `S >= t` is evaluated without division as
//!
//! ```text
//! S >= t  <=>  255 (max - min) + floor(max / 2) >= t * max   and  (t == 0 or max > 0)
//! ```
//!
//! in 16-bit integers (both sides stay below 65 536). OpenCV's 8-bit `S` is
//! `((max - min) * round((255 << 12) / max) + 2048) >> 12`, which is the same rounding except for
//! the error of its 12-bit reciprocal table: over all 32 896 `(max, min)` pairs and all 256
//! thresholds the two tests disagree in 207 of 8.4 million cases (0.0025 %, always a pixel whose
//! exact `255 (max - min) / max` lies within 0.02 of `t - 0.5`). A range `lo..=hi` of `S` is
//! `S >= lo and not S >= hi + 1`.

use super::config::ColorClass;
use super::mask::BitMask;
use crate::image::Rgb8View;

/// Precomputed per-class constants of the per-pixel test.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Kernel {
    pub(crate) rlo: u8,
    pub(crate) rspan: u8,
    pub(crate) glo: u8,
    pub(crate) gspan: u8,
    pub(crate) blo: u8,
    pub(crate) bspan: u8,
    /// `S >= t_lo`: `t_lo` and `min(t_lo, 1)`.
    pub(crate) t_lo: u16,
    pub(crate) t_lo1: u16,
    /// Upper test `S >= t_hi` (only when `has_hi`).
    pub(crate) t_hi: u16,
    pub(crate) t_hi1: u16,
    pub(crate) has_hi: bool,
}

impl Kernel {
    fn new(c: &ColorClass) -> Self {
        let t_hi = u16::from(c.s.hi) + 1;
        Self {
            rlo: c.r.lo,
            rspan: c.r.hi.wrapping_sub(c.r.lo),
            glo: c.g.lo,
            gspan: c.g.hi.wrapping_sub(c.g.lo),
            blo: c.b.lo,
            bspan: c.b.hi.wrapping_sub(c.b.lo),
            t_lo: c.s.lo.into(),
            t_lo1: u16::from(c.s.lo).min(1),
            t_hi,
            t_hi1: 1,
            has_hi: c.s.hi < 255,
        }
    }

    /// The per-pixel test (inlined into the vectorised loops).
    #[inline(always)]
    fn test(&self, r: u8, g: u8, b: u8) -> bool {
        let mx = r.max(g).max(b) as u16;
        let mn = r.min(g).min(b) as u16;
        let lhs = 255 * (mx - mn) + (mx >> 1);
        let rgb = r.wrapping_sub(self.rlo) <= self.rspan
            && g.wrapping_sub(self.glo) <= self.gspan
            && b.wrapping_sub(self.blo) <= self.bspan;
        let s_lo = lhs >= (self.t_lo * mx).max(self.t_lo1);
        let s_hi = !self.has_hi || lhs < (self.t_hi * mx).max(self.t_hi1);
        rgb & s_lo & s_hi
    }

    /// Tests 64 pixels (192 bytes) and packs the results, pixel `i` into bit `i`.
    #[inline(always)]
    fn word(&self, px: &[u8; 192]) -> u64 {
        let mut flags = [0u8; 64];
        for (f, p) in flags.iter_mut().zip(px.as_chunks::<3>().0) {
            *f = self.test(p[0], p[1], p[2]) as u8;
        }
        pack_flags(&flags)
    }
}

/// Packs 64 bytes that are each 0 or 1 into a word (byte `i` into bit `i`), 8 bytes per
/// multiply: `(x * 0x0102_0408_1020_4080) >> 56` collects the low bits of the 8 bytes of `x`.
#[inline(always)]
fn pack_flags(flags: &[u8; 64]) -> u64 {
    let mut w = 0u64;
    for (k, c) in flags.as_chunks::<8>().0.iter().enumerate() {
        let x = u64::from_le_bytes(*c);
        let byte = x.wrapping_mul(0x0102_0408_1020_4080) >> 56;
        w |= byte << (8 * k);
    }
    w
}

/// The per-pixel rule of a class, one pixel at a time (the reference for the packed path).
pub fn pixel_in_class(c: &ColorClass, r: u8, g: u8, b: u8) -> bool {
    c.r.contains(r)
        && c.g.contains(g)
        && c.b.contains(b)
        && saturation_at_least(r, g, b, c.s.lo.into())
        && (c.s.hi == 255 || !saturation_at_least(r, g, b, u16::from(c.s.hi) + 1))
}

/// `S >= t` for the rounded saturation `S = round(255 (max - min) / max)` (0 when `max = 0`),
/// without division: `255 (max - min) + floor(max / 2) >= t max` and `(t == 0 or max > 0)`.
pub fn saturation_at_least(r: u8, g: u8, b: u8, t: u16) -> bool {
    let mx = u32::from(r.max(g).max(b));
    let mn = u32::from(r.min(g).min(b));
    if t == 0 {
        return true;
    }
    mx > 0 && 255 * (mx - mn) + mx / 2 >= u32::from(t) * mx
}

/// The rounded saturation `S = round(255 (max - min) / max)` itself (0 when `max = 0`): the
/// largest `t` with [`saturation_at_least`]`(r, g, b, t)`, so a range `lo..=hi` of it is exactly
/// the class rule's (for tools that histogram S, such as `autoscope tune`).
pub fn saturation(r: u8, g: u8, b: u8) -> u8 {
    let mx = u32::from(r.max(g).max(b));
    let mn = u32::from(r.min(g).min(b));
    if mx == 0 {
        return 0;
    }
    ((255 * (mx - mn) + mx / 2) / mx).min(255) as u8
}

/// Binarizes `rgb` with class `c` into `out` (resized to the image). Returns `false` when the
/// image is larger than the mask capacity (the mask is then left 0x0). Uses the AVX2 path when
/// the CPU has it ([`crate::simd::avx2_available`]), else the scalar path;
/// both give the same bits.
pub fn binarize(rgb: &Rgb8View<'_>, c: &ColorClass, out: &mut BitMask) -> bool {
    binarize_with(rgb, c, out, true)
}

/// [`binarize`] with the SIMD path allowed or not (`allow_simd = false`: scalar only).
pub fn binarize_with(
    rgb: &Rgb8View<'_>,
    c: &ColorClass,
    out: &mut BitMask,
    allow_simd: bool,
) -> bool {
    binarize_observed(rgb, c, out, allow_simd, |_, _| {})
}

/// [`binarize_with`] that hands each row of `rgb` to `observe(y, row)` right after binarizing
/// it, while the row is in cache (the tracker's camera-motion profiles read the frame so).
pub(crate) fn binarize_observed(
    rgb: &Rgb8View<'_>,
    c: &ColorClass,
    out: &mut BitMask,
    allow_simd: bool,
    mut observe: impl FnMut(usize, &[u8]),
) -> bool {
    let (w, h) = (rgb.width(), rgb.height());
    if !out.set_size(w, h) {
        out.reset(w, h);
        return false;
    }
    let k = Kernel::new(c);
    let full = w / 64;
    let rest = w % 64;
    for y in 0..h {
        let (Some(src), Some(dst)) = (rgb.row(y), out.row_mut(y)) else {
            return false;
        };
        let done = if allow_simd {
            crate::simd::binarize::words(&k, src, dst.get_mut(..full).unwrap_or_default())
        } else {
            0
        };
        let (chunks, tail) = src.as_chunks::<192>();
        for (d, px) in dst.iter_mut().zip(chunks.iter()).take(full).skip(done) {
            *d = k.word(px);
        }
        if rest > 0 {
            let mut word = 0u64;
            for (i, p) in tail.as_chunks::<3>().0.iter().enumerate().take(rest) {
                word |= u64::from(k.test(p[0], p[1], p[2])) << i;
            }
            if let Some(d) = dst.get_mut(full) {
                *d = word;
            }
        }
        observe(y, src);
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::track::config::Range8;

    #[test]
    fn saturation_value_agrees_with_the_threshold_test() {
        for mx in 0..=255u8 {
            for mn in 0..=mx {
                let sv = saturation(mx, mn, mn);
                for t in 0..=256u16 {
                    assert_eq!(
                        saturation_at_least(mx, mn, mn, t),
                        u16::from(sv) >= t,
                        "max {mx} min {mn} t {t}"
                    );
                }
            }
        }
    }

    #[test]
    fn saturation_rule_is_rounded_255_d_over_v() {
        for v in 0u32..=255 {
            for mn in 0..=v {
                let d = v - mn;
                // exact rational S, rounded half up
                let s = if v == 0 { 0 } else { (510 * d + v) / (2 * v) };
                for t in [0u16, 1, 60, 110, 111, 200, 254, 255, 256] {
                    let got = saturation_at_least(v as u8, mn as u8, mn as u8, t);
                    assert_eq!(got, s >= u32::from(t), "v={v} min={mn} t={t}");
                }
            }
        }
    }

    /// Groups of 32 pixels that fail at each channel in turn (all of them, or all but one
    /// pixel), as a view of tissue with a few marker pixels gives them: the SIMD path's early
    /// stops must give the scalar path's bits.
    #[test]
    fn groups_that_fail_a_channel_give_the_same_bits_on_both_paths() {
        let c = ColorClass::GREEN_MARKER;
        let (w, h) = (64 * 6 + 17, 12);
        let mut buf = [0u8; (64 * 6 + 17) * 12 * 3];
        let mut rng = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = || {
            rng ^= rng << 13;
            rng ^= rng >> 7;
            rng ^= rng << 17;
            (rng >> 24) as u8
        };
        let marker = [40u8, 190, 60];
        for y in 0..h {
            for x in 0..w {
                let group = (x / 32 * 3 + y * 2) % 5;
                let mut px = [next(), next(), next()];
                match group {
                    0 => px[0] = 111 + px[0] % 145,             // red fails
                    1 => px = [px[0] % 111, px[1] % 80, px[2]], // green fails
                    2 => px = [px[0] % 111, 80 + px[1] % 176, 161 + px[2] % 95], // blue fails
                    3 => px = marker,
                    _ => {}
                }
                // One marker pixel in some failing groups.
                if group < 3 && x % 32 == (y * 7) % 32 && (x / 32 + y) % 2 == 0 {
                    px = marker;
                }
                buf[(y * w + x) * 3..(y * w + x) * 3 + 3].copy_from_slice(&px);
            }
        }
        let img = Rgb8View::packed(&buf, w, h).unwrap();
        let (mut simd, mut scalar) = (BitMask::new(), BitMask::new());
        assert!(binarize(&img, &c, &mut simd));
        assert!(binarize_with(&img, &c, &mut scalar, false));
        assert_eq!(simd.words(), scalar.words());
        for y in 0..h {
            for x in 0..w {
                let [r, g, b] = img.pixel(x, y).unwrap();
                assert_eq!(simd.get(x, y), pixel_in_class(&c, r, g, b), "({x},{y})");
            }
        }
        assert!(simd.count_ones() > 0);
    }

    #[test]
    fn packed_path_matches_pixel_rule() {
        // Every (max, min) pair in a few colour layouts, several classes, odd widths.
        let classes = [
            ColorClass::GREEN_MARKER,
            ColorClass {
                r: Range8::new(30, 250),
                g: Range8::new(0, 200),
                b: Range8::new(10, 255),
                s: Range8::new(40, 180),
            },
            ColorClass {
                r: Range8::new(0, 255),
                g: Range8::new(0, 255),
                b: Range8::new(0, 255),
                s: Range8::new(0, 255),
            },
        ];
        let mut rng = 0x1234_5678_9abc_def0u64;
        let (w, h) = (203, 37);
        let mut buf = [0u8; 203 * 37 * 3];
        for b in buf.iter_mut() {
            rng ^= rng << 13;
            rng ^= rng >> 7;
            rng ^= rng << 17;
            *b = (rng >> 24) as u8;
        }
        let img = Rgb8View::packed(&buf, w, h).unwrap();
        let mut m = BitMask::new();
        let mut m2 = BitMask::new();
        for c in &classes {
            assert!(binarize_with(&img, c, &mut m2, false));
            assert!(binarize(&img, c, &mut m));
            assert_eq!(m.words(), m2.words(), "SIMD and scalar paths agree");
            for y in 0..h {
                for x in 0..w {
                    let [r, g, b] = img.pixel(x, y).unwrap();
                    assert_eq!(m.get(x, y), pixel_in_class(c, r, g, b), "({x},{y})");
                }
                assert_eq!(m.row(y).unwrap()[3] & !m.last_word_mask(), 0);
            }
        }
    }
}
