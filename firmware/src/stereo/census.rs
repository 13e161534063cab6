//! Census transform, 9 x 7 window, 62 bits in a `u64`.
//!
//! Bit `k` of the descriptor of pixel `p` is set when the `k`-th neighbour of the window (raster
//! order, the centre skipped) is darker than `p`: `I(q) < I(p)`. Outside the image the nearest
//! border pixel is used (replicated border). A flat patch has the descriptor 0.

use crate::image::Gray8View;

/// Half-width of the census window (9 columns).
pub const CENSUS_RX: usize = 4;
/// Half-height of the census window (7 rows).
pub const CENSUS_RY: usize = 3;
/// Number of bits of a descriptor (9 x 7 - 1).
pub const CENSUS_BITS: u32 = ((2 * CENSUS_RX + 1) * (2 * CENSUS_RY + 1) - 1) as u32;

/// Working memory of [`census_row`], in bytes: one padded image row and 8 bit planes.
pub(crate) const fn census_tmp_len(width: usize) -> usize {
    (width + 2 * CENSUS_RX) + 8 * width
}

/// Census descriptors of image row `y` into `out` (`width` entries). `tmp` holds at least
/// [`census_tmp_len`] bytes. Returns `false` (and leaves `out` unspecified) only when the buffers
/// are too small or `y` is outside the image, which the callers rule out beforehand.
#[inline(always)]
pub(crate) fn census_row(img: &Gray8View<'_>, y: usize, out: &mut [u64], tmp: &mut [u8]) -> bool {
    let w = img.width();
    let h = img.height();
    if y >= h || out.len() < w || tmp.len() < census_tmp_len(w) {
        return false;
    }
    let Some(center) = img.row(y) else {
        return false;
    };
    let (pad, planes) = tmp.split_at_mut(w + 2 * CENSUS_RX);
    let planes = &mut planes[..8 * w];
    planes.fill(0);
    let mut bit = 0usize;
    for dy in -(CENSUS_RY as isize)..=(CENSUS_RY as isize) {
        let yy = (y as isize + dy).clamp(0, h as isize - 1) as usize;
        let Some(src) = img.row(yy) else {
            return false;
        };
        // Replicated border: pad[i] = src[clamp(i - RX)].
        let first = src[0];
        let last = src[w - 1];
        pad[..CENSUS_RX].fill(first);
        pad[CENSUS_RX..CENSUS_RX + w].copy_from_slice(src);
        pad[CENSUS_RX + w..].fill(last);
        for dx in 0..=(2 * CENSUS_RX) {
            if dy == 0 && dx == CENSUS_RX {
                continue;
            }
            let plane = &mut planes[(bit / 8) * w..(bit / 8 + 1) * w];
            let mask = 1u8 << (bit % 8);
            let shifted = &pad[dx..dx + w];
            for ((p, &q), &c) in plane.iter_mut().zip(shifted).zip(center) {
                // Branch-free so that it vectorises: 0xFF when q < c.
                let lt = ((q < c) as u8).wrapping_neg();
                *p |= lt & mask;
            }
            bit += 1;
        }
    }
    for (x, o) in out[..w].iter_mut().enumerate() {
        *o = u64::from_le_bytes([
            planes[x],
            planes[w + x],
            planes[2 * w + x],
            planes[3 * w + x],
            planes[4 * w + x],
            planes[5 * w + x],
            planes[6 * w + x],
            planes[7 * w + x],
        ]);
    }
    true
}

/// Census descriptor of one pixel (replicated border), for the sparse tip path.
pub(crate) fn census_at(img: &Gray8View<'_>, x: usize, y: usize) -> u64 {
    // Interior pixels (the whole window inside the image): plain row slices, no clamping;
    // the same bits in the same order as the general path below.
    if x >= CENSUS_RX
        && x + CENSUS_RX < img.width()
        && y >= CENSUS_RY
        && y + CENSUS_RY < img.height()
        && let Some(c) = img.pixel(x, y)
    {
        let mut d = 0u64;
        let mut bit = 0u32;
        for yy in y - CENSUS_RY..=y + CENSUS_RY {
            let Some(win) = img
                .row(yy)
                .and_then(|r| r.get(x - CENSUS_RX..=x + CENSUS_RX))
            else {
                return 0;
            };
            for (i, &q) in win.iter().enumerate() {
                if yy == y && i == CENSUS_RX {
                    continue;
                }
                d |= u64::from(q < c) << bit;
                bit += 1;
            }
        }
        return d;
    }
    let w = img.width() as isize;
    let h = img.height() as isize;
    let c = img.pixel(x, y).unwrap_or(0);
    let mut d = 0u64;
    let mut bit = 0u32;
    for dy in -(CENSUS_RY as isize)..=(CENSUS_RY as isize) {
        let yy = (y as isize + dy).clamp(0, h - 1) as usize;
        let Some(row) = img.row(yy) else {
            return 0;
        };
        for dx in -(CENSUS_RX as isize)..=(CENSUS_RX as isize) {
            if dy == 0 && dx == 0 {
                continue;
            }
            let xx = (x as isize + dx).clamp(0, w - 1) as usize;
            let q = row.get(xx).copied().unwrap_or(c);
            d |= ((q < c) as u64) << bit;
            bit += 1;
        }
    }
    d
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn row_transform_matches_pointwise() {
        let (w, h) = (23usize, 9usize);
        let mut img = [0u8; 23 * 9];
        let mut s = 12345u32;
        for p in img.iter_mut() {
            s = s.wrapping_mul(1664525).wrapping_add(1013904223);
            *p = (s >> 24) as u8;
        }
        let v = Gray8View::packed(&img, w, h).unwrap();
        let mut out = [0u64; 23];
        let mut tmp = [0u8; census_tmp_len(23)];
        for y in 0..h {
            assert!(census_row(&v, y, &mut out, &mut tmp));
            for (x, &c) in out.iter().enumerate() {
                assert_eq!(c, census_at(&v, x, y), "x {x} y {y}");
                assert_eq!(c >> CENSUS_BITS, 0);
            }
        }
        let flat = [7u8; 23 * 9];
        let v = Gray8View::packed(&flat, w, h).unwrap();
        assert!(census_row(&v, 4, &mut out, &mut tmp));
        assert!(out.iter().all(|&c| c == 0));
        assert!(!census_row(&v, 9, &mut out, &mut tmp));
    }
}
