//! Sub-pixel edges of a marker from the image's colour.
//!
//! The mask's edge is where a colour threshold cuts the image, a whole pixel either way. Under
//! a codec's 4:2:0 chroma (half the resolution both ways; in a side-by-side eye of 2:1 pixels
//! one chroma sample spans four display px across) the mask of a straight side is wavy by a
//! pixel or more, which tilts a line fitted to it. [`edge_offset`] finds, along a normal
//! through a point of the mask's outline, where the image's colour is halfway between the
//! marker's colour just inside and the background's just outside: the middle of the blurred
//! and interpolated step. It projects each colour onto the difference of the two, so the
//! channels that tell marker from background weigh most, and a brightness change alone (the
//! background's shading or texture, the marker darkening toward its silhouette) weighs
//! little; the luma alone was tried and put a shaded side's edge off by up to 2.5 px
//! (docs/tracking.md, section 4).

use crate::image::Rgb8View;

/// Display px either side of the point searched for the crossing.
pub const EDGE_SEARCH: f64 = 4.0;
/// Step of the search along the normal, display px.
pub const EDGE_STEP: f64 = 0.5;
/// Display px from the point at which the inside and outside colours are read.
pub const EDGE_LEVELS_AT: f64 = 6.0;
/// Least depth of the marker behind the point at which its colour is read, display px:
/// where it is thinner the two colours are not both there.
pub const EDGE_MIN_INWARD: f64 = 1.5;
/// Least distance between the inside and outside colours (RGB, 8-bit levels): below it the
/// image does not show the edge.
pub const EDGE_MIN_CONTRAST: f64 = 16.0;

/// The colour at view coordinates `(x, y)` (pixel centres at integers), interpolated
/// bilinearly; `None` outside the pixel centres.
pub(super) fn colour(rgb: &Rgb8View<'_>, x: f64, y: f64) -> Option<[f64; 3]> {
    if x.is_nan() || y.is_nan() || x < 0.0 || y < 0.0 {
        return None;
    }
    let (x0, y0) = (libm::floor(x), libm::floor(y));
    let (fx, fy) = (x - x0, y - y0);
    let (xi, yi) = (x0 as usize, y0 as usize);
    let at = |dx: usize, dy: usize, w: f64, acc: &mut [f64; 3]| -> Option<()> {
        if w > 0.0 {
            let px = rgb.pixel(xi + dx, yi + dy)?;
            for (a, &c) in acc.iter_mut().zip(&px) {
                *a += w * f64::from(c);
            }
        }
        Some(())
    };
    let mut acc = [0.0; 3];
    at(0, 0, (1.0 - fx) * (1.0 - fy), &mut acc)?;
    at(1, 0, fx * (1.0 - fy), &mut acc)?;
    at(0, 1, (1.0 - fx) * fy, &mut acc)?;
    at(1, 1, fx * fy, &mut acc)?;
    Some(acc)
}

/// The offset along `n` (a unit normal in display coordinates, pointing out of the marker)
/// from the display point `p` at which the colour crosses halfway from the inside colour to
/// the outside one (read [`EDGE_LEVELS_AT`] either side; each sample projected onto their
/// difference), within [`EDGE_SEARCH`] of `p`, the crossing nearest `p`; `None` where the
/// two colours lie less than [`EDGE_MIN_CONTRAST`] apart, no crossing lies within the
/// search or a sample falls outside the image. `a` is the pixel aspect (display px a view
/// px across). At most `2 EDGE_SEARCH / EDGE_STEP + 3` samples.
pub(super) fn edge_offset(
    rgb: &Rgb8View<'_>,
    a: f64,
    p: (f64, f64),
    n: (f64, f64),
    inward: f64,
) -> Option<f64> {
    let at = |s: f64| colour(rgb, (p.0 + s * n.0) / a, p.1 + s * n.1);
    let deep = EDGE_LEVELS_AT.min(inward);
    if deep.is_nan() || deep < EDGE_MIN_INWARD {
        return None;
    }
    let (inside, outside) = (at(-deep)?, at(EDGE_LEVELS_AT)?);
    let diff = [0, 1, 2].map(|i| outside[i] - inside[i]);
    let norm2 = diff.iter().map(|d| d * d).sum::<f64>();
    if norm2.is_nan() || norm2 < EDGE_MIN_CONTRAST * EDGE_MIN_CONTRAST {
        return None;
    }
    // The share of the way from the inside colour to the outside one, less a half.
    let g = |s: f64| {
        let c = at(s)?;
        let along: f64 = c
            .iter()
            .zip(&inside)
            .zip(&diff)
            .map(|((c, i), d)| (c - i) * d)
            .sum();
        Some(along / norm2 - 0.5)
    };
    let from = EDGE_SEARCH.min(deep);
    let steps = ((from + EDGE_SEARCH) / EDGE_STEP) as usize;
    let mut s_prev = -from;
    let mut g_prev = g(s_prev)?;
    let mut best: Option<f64> = None;
    for k in 1..=steps {
        let s = -from + k as f64 * EDGE_STEP;
        let gs = g(s)?;
        if g_prev <= 0.0 && gs > 0.0 {
            let cross = s_prev + EDGE_STEP * (-g_prev) / (gs - g_prev);
            if best.is_none_or(|b| libm::fabs(cross) < libm::fabs(b)) {
                best = Some(cross);
            }
        }
        (s_prev, g_prev) = (s, gs);
    }
    best
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use std::vec::Vec;

    /// An image `w` x `h` of 2:1 pixels: `fg` where `inside(display x, y)`, `bg` elsewhere,
    /// each pixel the area average over 8 x 8 sub-samples (a sharp edge's blur).
    fn image(
        w: usize,
        h: usize,
        fg: [u8; 3],
        bg: [u8; 3],
        inside: impl Fn(f64, f64) -> bool,
    ) -> Vec<u8> {
        let mut out = Vec::with_capacity(3 * w * h);
        for y in 0..h {
            for x in 0..w {
                let mut hits = 0u32;
                for sy in 0..8 {
                    for sx in 0..8 {
                        let dx = 2.0 * (x as f64 - 0.5 + (sx as f64 + 0.5) / 8.0);
                        let dy = y as f64 - 0.5 + (sy as f64 + 0.5) / 8.0;
                        hits += u32::from(inside(dx, dy));
                    }
                }
                let w = f64::from(hits) / 64.0;
                for (f, b) in fg.iter().zip(&bg) {
                    out.push((f64::from(*b) + w * (f64::from(*f) - f64::from(*b))).round() as u8);
                }
            }
        }
        out
    }

    const GREEN: [u8; 3] = [40, 200, 90];
    const TISSUE: [u8; 3] = [190, 90, 80];

    #[test]
    fn the_crossing_of_a_slanted_edge_is_found_to_an_eighth_of_a_pixel() {
        // Inside: the -n side of the line through (60, 0) along (sin 20°, cos 20°).
        let (sn, cs) = libm::sincos(20f64.to_radians());
        let n = (cs, -sn);
        let side = |x: f64, y: f64| (x - 60.0) * n.0 + y * n.1;
        // Green on tissue, and two colours of about the same luma (the luma alone would
        // not show this edge). Within an eighth of a view px (0.25 display px; measured up
        // to 0.16: the bilinear interpolation across a slanted, area-sampled edge).
        for (fg, bg) in [(GREEN, TISSUE), ([200, 60, 60], [60, 131, 60])] {
            let px = image(64, 48, fg, bg, |x, y| side(x, y) < 0.0);
            let rgb = Rgb8View::new(&px, 64, 48, 64 * 3).unwrap();
            for (t, start) in [(10.0, -2.5), (20.0, 1.5), (30.0, 3.0)] {
                // A point `start` display px off the edge along the normal.
                let p = (60.0 + t * sn + start * n.0, t * cs + start * n.1);
                let s = edge_offset(&rgb, 2.0, p, n, f64::INFINITY).expect("an edge");
                let q = (p.0 + s * n.0, p.1 + s * n.1);
                assert!(
                    libm::fabs(side(q.0, q.1)) < 0.25,
                    "{fg:?} at {t}: {}",
                    side(q.0, q.1)
                );
            }
        }
    }

    #[test]
    fn no_edge_without_contrast_or_outside_the_image() {
        let flat = std::vec![120u8; 3 * 32 * 32];
        let rgb = Rgb8View::new(&flat, 32, 32, 96).unwrap();
        assert_eq!(
            edge_offset(&rgb, 2.0, (30.0, 16.0), (1.0, 0.0), f64::INFINITY),
            None
        );
        let px = image(32, 32, GREEN, TISSUE, |x, _| x < 30.0);
        let rgb = Rgb8View::new(&px, 32, 32, 96).unwrap();
        assert!(edge_offset(&rgb, 2.0, (30.0, 16.0), (1.0, 0.0), f64::INFINITY).is_some());
        // Too far from the edge for the search.
        assert_eq!(
            edge_offset(&rgb, 2.0, (22.0, 16.0), (1.0, 0.0), f64::INFINITY),
            None
        );
        // Pointing inward, the two colours swap and the edge is still found.
        let s = edge_offset(&rgb, 2.0, (31.0, 16.0), (-1.0, 0.0), f64::INFINITY).expect("an edge");
        assert!(libm::fabs(31.0 - s - 30.0) < 0.1, "{s}");
        // The outside colour would be read past the image's edge.
        assert_eq!(
            edge_offset(&rgb, 2.0, (60.0, 16.0), (1.0, 0.0), f64::INFINITY),
            None
        );
        assert_eq!(colour(&rgb, f64::NAN, 3.0), None);
    }
}
