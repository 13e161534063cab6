//! The coarse-to-fine search (`StereoConfig::search_window`, docs/stereo.md, section 6): the
//! halved pair over half the range places, at every full-resolution pixel, the window of
//! disparities the fine pass searches; the path slots move between windows and the left-right
//! check works over them.

use super::*;
use crate::stereo::kernels::{Kernels, LEAD, PAD, PAD8, SLOT_PAD};

/// The disparity range of the coarse pass of a coarse-to-fine search over `range`.
const fn coarse_range(range: usize) -> usize {
    let half = round_up(range / 2, DISP_STEP as usize);
    if half < DISP_STEP as usize {
        DISP_STEP as usize
    } else {
        half
    }
}

/// Whether `cfg` runs the coarse-to-fine search on a `width x height` pair (a pair too small
/// to halve is searched in full).
pub(crate) const fn coarse_to_fine(width: usize, height: usize, cfg: &StereoConfig) -> bool {
    cfg.search_window != 0 && width >= 2 && height >= 2
}

/// Bytes of scratch memory [`compute_disparity`] needs for `cfg` on this geometry: with
/// `search_window` 0 that is [`scratch_len`]; the coarse-to-fine search needs the halved pair,
/// its map, the coarse pass's scratch and the fine pass's line buffers (smaller than a full
/// search's for a window below the range).
pub const fn scratch_len_for(width: usize, height: usize, cfg: &StereoConfig) -> usize {
    if !coarse_to_fine(width, height, cfg) {
        return scratch_len(width, height, cfg.max_disp);
    }
    if width > MAX_WIDTH || height > MAX_HEIGHT {
        return usize::MAX;
    }
    let range = round_up(cfg.max_disp as usize, DISP_STEP as usize);
    let (cw, ch) = (width / 2, height / 2);
    let coarse = scratch_len(cw, ch, coarse_range(range) as u16);
    let fine = Layout::new(width, cfg.search_window as usize, range).total_words() * 8 + 8;
    // Two halved images, the coarse map (+ 2 bytes to align it), the two passes.
    4 * cw * ch + 2 + coarse + fine
}

/// The two passes of [`compute_disparity`] with a window, on a pair and a scratch already
/// checked (`needed` bytes, [`scratch_len_for`]).
pub(crate) fn compute(
    left: &Gray8View<'_>,
    right: &Gray8View<'_>,
    cfg: &StereoConfig,
    kernels: Kernels,
    out: &mut [i16],
    scratch: &mut [u8],
    needed: usize,
) -> Result<StereoStats, StereoError> {
    let (w, h) = (left.width(), left.height());
    // The coarse pass: the halved pair over half the range, every pixel given a value.
    let range = cfg.max_disp as usize;
    let (cw, ch) = (w / 2, h / 2);
    let ccfg = StereoConfig {
        max_disp: coarse_range(range) as u16,
        search_window: 0,
        fill_holes: true,
        band: BandPolicy::Fill,
        ..*cfg
    };
    let too_small = StereoError::ScratchTooSmall {
        needed,
        got: scratch.len(),
    };
    let (images, rest) = scratch.split_at_mut(2 * cw * ch);
    let (map_bytes, rest) = rest.split_at_mut(2 * cw * ch + 2);
    let (cscratch, fscratch) = rest.split_at_mut(scratch_len(cw, ch, ccfg.max_disp));
    let (_, cmap, _) = bytemuck::pod_align_to_mut::<u8, i16>(map_bytes);
    let cmap = cmap.get_mut(..cw * ch).ok_or(too_small)?;
    let (lbytes, rbytes) = images.split_at_mut(cw * ch);
    // The halves are exactly cw * ch bytes: `packed` cannot refuse them.
    let mut lhalf = Gray8Mut::packed(lbytes, cw, ch).map_err(|_| too_small)?;
    let mut rhalf = Gray8Mut::packed(rbytes, cw, ch).map_err(|_| too_small)?;
    downsample2(left, &mut lhalf)?;
    downsample2(right, &mut rhalf)?;
    let (lv, rv) = (lhalf.as_view(), rhalf.as_view());
    engine_on(&lv, &rv, &ccfg, kernels, cmap, cscratch, None)?;
    let coarse = Coarse {
        map: cmap,
        width: cw,
        height: ch,
        window: cfg.search_window as usize,
    };
    engine_on(left, right, cfg, kernels, out, fscratch, Some(coarse))
}

/// The coarse half of a coarse-to-fine search: the disparity map of the halved pair
/// (`width x height`, 1/16 px of the halved images) and the number of disparities each
/// full-resolution pixel searches.
#[derive(Clone, Copy)]
pub(crate) struct Coarse<'a> {
    pub map: &'a [i16],
    pub width: usize,
    pub height: usize,
    pub window: usize,
}

impl Coarse<'_> {
    /// The first searched disparity of each pixel of full-resolution row `y`: the window of
    /// `window` disparities centred on twice the coarse disparity below it, inside `0..range`.
    pub(crate) fn row_offsets(&self, y: usize, range: usize, out: &mut [u16]) {
        let (cw, ch) = (self.width, self.height);
        let (Some(last_col), Some(last_row)) = (cw.checked_sub(1), ch.checked_sub(1)) else {
            out.fill(0);
            return;
        };
        let cy = (y / 2).min(last_row);
        let last = range.saturating_sub(self.window) as i32;
        let half = (self.window / 2) as i32;
        let row = |r: usize| self.map.get(r * cw..(r + 1) * cw).unwrap_or(&[]);
        let (r0, r1, r2) = (
            row(cy.saturating_sub(1)),
            row(cy),
            row((cy + 1).min(last_row)),
        );
        if r0.len() != cw || r1.len() != cw || r2.len() != cw {
            out.fill(0);
            return;
        }
        // The minimum and maximum of coarse column c over the three rows.
        let column = |c: usize| {
            let (a, b, d) = (r0[c], r1[c], r2[c]);
            (a.min(b).min(d), a.max(b).max(d))
        };
        // 2 v / 16 full-resolution pixels, rounded; an unknown coarse value (< 0) counts as 0.
        // Monotonic in v, so the minima and maxima are taken on the raw values.
        let px = |v: i16| if v >= 0 { (i32::from(v) + 4) >> 3 } else { 0 };
        // Columns cx - 1, cx and cx + 1 (clamped to the map), slid along the row.
        let (mut left, mut mid) = (column(0), column(0));
        // Coarse pixel cx places full-resolution pixels 2 cx and 2 cx + 1.
        for ((cx, &own), pair) in r1.iter().enumerate().zip(out.chunks_mut(2)) {
            let right = column((cx + 1).min(last_col));
            // The 3 x 3 coarse neighbours: a window that holds all of them (an edge between
            // two depths) is centred between them, else on the pixel's own value.
            let lo = left.0.min(mid.0).min(right.0);
            let hi = left.1.max(mid.1).max(right.1);
            (left, mid) = (mid, right);
            let (own, lo, hi) = (px(own), px(lo), px(hi));
            let centre = if hi - lo + 4 <= 2 * half {
                (lo + hi + 1) / 2
            } else {
                own
            };
            pair.fill((centre - half).clamp(0, last) as u16);
        }
        // Full-resolution pixels right of twice the coarse width take its last column.
        if let Some(&o) = out.get((2 * cw).saturating_sub(1)) {
            for v in out.iter_mut().skip(2 * cw) {
                *v = o;
            }
        }
    }
}

/// Moves a path slot (`n + 2` bytes, [`PAD8`] at both ends) from the window starting at
/// disparity `from` to the one starting at `to`: every disparity keeps its value, those new to
/// the window get [`PAD8`] (unknown, so at least the `min + P2` of the recurrence).
#[inline]
pub(crate) fn realign(slot: &mut [u8], n: usize, from: u16, to: u16) {
    let Some(inner) = slot.get_mut(1..=n) else {
        return;
    };
    let sh = usize::from(from.abs_diff(to));
    if sh == 0 {
        return;
    }
    if sh >= n {
        inner.fill(PAD8);
    } else if to > from {
        inner.copy_within(sh.., 0);
        inner[n - sh..].fill(PAD8);
    } else {
        inner.copy_within(..n - sh, sh);
        inner[..sh].fill(PAD8);
    }
}

/// Right disparities from a windowed total row: `out[xr] = argmin_d total(xr + d, d)` over the
/// `d` inside each left pixel's window, first minimum (the semantics of `Kernels::right_min`);
/// `best` holds the running minima.
#[inline(always)]
pub(crate) fn right_min_windowed(
    k: Kernels,
    trow: &[u16],
    w: usize,
    n: usize,
    offs: &[u16],
    out: &mut [u16],
    best: &mut [u16],
) {
    let s = n + SLOT_PAD;
    let (Some(out), Some(best)) = (out.get_mut(..w), best.get_mut(..w)) else {
        return;
    };
    out.fill(0);
    best.fill(PAD);
    // For one right pixel, the left pixels x' = xr + d come in the order of d, so a strict
    // comparison keeps the first minimum. Pixel x's window reaches the right pixels
    // x - o - n + 1..=x - o, window index j at x - o - j.
    for (x, &o) in offs.iter().enumerate().take(w) {
        let o = usize::from(o);
        let Some(tot) = trow.get(LEAD + x * s..LEAD + x * s + n) else {
            return;
        };
        let Some(top) = x.checked_sub(o) else {
            continue;
        };
        // The part of the window whose right pixel is inside the image: j <= top.
        let m = n.min(top + 1);
        let base = top + 1 - m;
        let (Some(bs), Some(os)) = (best.get_mut(base..=top), out.get_mut(base..=top)) else {
            return;
        };
        k.right_min_window(&tot[..m], (o + m - 1) as u16, bs, os);
    }
}
