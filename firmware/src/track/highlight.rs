//! Markers split by a specular highlight.
//!
//! A glossy marker under the endoscope's coaxial light shows a white streak along the side that
//! faces the lens. Where the streak is brightest its pixels fail the colour thresholds (white
//! added to the marker's colour raises every channel and lowers the saturation), and a streak
//! wider than the closing bridges (2 x dilations) cuts the marker lengthwise into two slivers,
//! each with a "tip" beside the true one. Two components of one class are one marker split by a
//! highlight when the straight line between their centroids leaves the mask only on pixels of
//! the marker's colour whitened ([`whitened`]) and for at most [`MAX_GAP_FRACTION`] of their
//! joint size. The caller then measures them as one component, with the highlight between them
//! filled in ([`fill`]): the tip rule then sees the whole marker. Dark gaps (the other
//! instrument's shaft across the marker, tissue shadow) never merge, and neither do components
//! far apart.
//!
//! Work: one line walk (at most the gap bound plus both components' extents, in pixels) per
//! pair of the at most [`super::MAX_DETECTIONS`] candidates of a class.

use super::config::{ColorClass, Range8};
use super::label::{LabeledRun, Moments};
use super::mask::BitMask;
use crate::image::Rgb8View;

/// How far below the brightest channel the class's key channel may lie in a highlight pixel
/// (sensor noise on a clipped white).
pub const HUE_SLACK: u8 = 8;
/// The longest off-mask stretch of the line between two fragments, as a fraction of
/// `sqrt(area1 + area2)` (display px). A streak over the middle of a marker of radius `r` is up
/// to about `0.9 r` wide, and the slivers' area is about the marker's, `2 r l` for an image
/// length `l`: the ratio is `0.9 sqrt(r / 2l)`, 0.64 for a marker as long as its radius and 0.9
/// for one foreshortened to half of it (the HIL's close-up, seen side-on: a 22 px streak
/// between slivers of 650 px each, 0.61).
pub const MAX_GAP_FRACTION: f64 = 1.0;

/// The class's key channel (0 red, 1 green, 2 blue): the one whose accepted range lies highest,
/// the marker's dominant colour.
pub fn key_channel(class: &ColorClass) -> usize {
    let mid = |r: Range8| u16::from(r.lo) + u16::from(r.hi);
    let m = [mid(class.r), mid(class.g), mid(class.b)];
    let mut k = 0;
    for (i, &v) in m.iter().enumerate() {
        if v > m[k] {
            k = i;
        }
    }
    k
}

/// Whether `[r, g, b]` is the colour of a marker of `class` with white added: the key channel
/// (see [`key_channel`]) still within the class's lower bound and within [`HUE_SLACK`] of the
/// brightest channel. White raises every channel (so the upper bounds and the saturation
/// minimum fail) but keeps the key channel on top; the tissue's red, the shaft's dark grey and
/// a red-tinted tissue highlight fail.
pub fn whitened(class: &ColorClass, key: usize, [r, g, b]: [u8; 3]) -> bool {
    let px = [r, g, b];
    let lo = [class.r.lo, class.g.lo, class.b.lo];
    let (Some(&v), Some(&lo)) = (px.get(key), lo.get(key)) else {
        return false;
    };
    v >= lo && u16::from(v) + u16::from(HUE_SLACK) >= u16::from(r.max(g).max(b))
}

/// Whether components `m1` and `m2` (of `class`, in `mask`) are one marker split by a
/// highlight in `rgb`; `a` is the pixel aspect.
pub fn bridged(
    mask: &BitMask,
    rgb: &Rgb8View<'_>,
    class: &ColorClass,
    a: f64,
    m1: &Moments,
    m2: &Moments,
) -> bool {
    let key = key_channel(class);
    if m1.n == 0 || m2.n == 0 {
        return false;
    }
    let max_gap = MAX_GAP_FRACTION * libm::sqrt((m1.n + m2.n) as f64 * a);
    // Bounding boxes farther apart than the gap bound: no line between them can bridge.
    let gap_x = (f64::from(m1.x_min.max(m2.x_min)) - f64::from(m1.x_max.min(m2.x_max))) * a;
    let gap_y = f64::from(m1.y_min.max(m2.y_min)) - f64::from(m1.y_max.min(m2.y_max));
    if gap_x > max_gap + a || gap_y > max_gap + 1.0 {
        return false;
    }
    let c = |m: &Moments| (m.sx as f64 / m.n as f64, m.sy as f64 / m.n as f64);
    let ((x1, y1), (x2, y2)) = (c(m1), c(m2));
    // One sample per display pixel of the line.
    let len = libm::sqrt(((x2 - x1) * a) * ((x2 - x1) * a) + (y2 - y1) * (y2 - y1));
    let steps = libm::ceil(len) as usize;
    if steps == 0 || steps > 4 * super::MAX_WIDTH {
        return false;
    }
    let mut off_mask = 0usize;
    for k in 0..=steps {
        let t = k as f64 / steps as f64;
        let (x, y) = (
            libm::round(x1 + (x2 - x1) * t),
            libm::round(y1 + (y2 - y1) * t),
        );
        if !(x >= 0.0 && y >= 0.0) {
            return false;
        }
        let (x, y) = (x as usize, y as usize);
        if x >= mask.width() || y >= mask.height() {
            return false;
        }
        if mask.get(x, y) {
            continue;
        }
        match rgb.pixel(x, y) {
            Some(px) if whitened(class, key, px) => off_mask += 1,
            _ => return false,
        }
        if off_mask as f64 > max_gap {
            return false;
        }
    }
    off_mask > 0
}

/// Capacity of the runs of one joined marker (rows of its box, a few runs each).
pub const MAX_JOINED_RUNS: usize = 4096;

/// How far the key channel must lie above the smallest channel in a pixel a marker may grow
/// into ([`tinted`]): white with the marker's tint, not a clipped white (a tissue highlight
/// next to a marker is white in every channel, within the sensor noise).
pub const GROW_TINT: u8 = 24;

/// The longest stretch a marker grows into tinted pixels from its outline along a row or a
/// column, as a fraction of `sqrt(area)` (display px): the part of a pointed end that a
/// highlight whitens (the apex of a close-up marker seen nearly end-on), not more.
pub const MAX_GROW_FRACTION: f64 = 0.5;

/// Whether `px` is [`whitened`] and still tinted with the class's colour: its key channel at
/// least [`GROW_TINT`] above its smallest.
pub fn tinted(class: &ColorClass, key: usize, px: [u8; 3]) -> bool {
    let low = px[0].min(px[1]).min(px[2]);
    whitened(class, key, px)
        && px
            .get(key)
            .is_some_and(|&v| u16::from(v) >= u16::from(low) + u16::from(GROW_TINT))
}

/// Whether `px` is a pixel a marker of mean key brightness `key_mean` may grow into: [`tinted`],
/// and its key channel at least `key_mean` less [`HUE_SLACK`] (a highlight adds light; the
/// outline's blend with the darker tissue behind it does not).
pub fn growable(class: &ColorClass, key: usize, key_mean: u8, px: [u8; 3]) -> bool {
    tinted(class, key, px)
        && px
            .get(key)
            .is_some_and(|&v| u16::from(v) + u16::from(HUE_SLACK) >= u16::from(key_mean))
}

/// The mean of the key channel over the middle pixel of each run of a component
/// (`components` among `runs`, box of `m`): the marker's own brightness, one read per run.
pub fn key_mean(
    (runs, components, m): (&[LabeledRun], &[u16], &Moments),
    rgb: &Rgb8View<'_>,
    key: usize,
) -> u8 {
    let lo = runs.partition_point(|r| r.y < m.y_min);
    let hi = runs.partition_point(|r| r.y <= m.y_max);
    let (mut sum, mut n) = (0u64, 0u64);
    for r in runs.get(lo..hi).unwrap_or(&[]) {
        let mid = (usize::from(r.x0) + usize::from(r.x1)) / 2;
        if components.contains(&r.component)
            && let Some(v) = rgb
                .pixel(mid, usize::from(r.y))
                .and_then(|px| px.get(key).copied())
        {
            sum += u64::from(v);
            n += 1;
        }
    }
    u8::try_from(sum / n.max(1)).unwrap_or(u8::MAX)
}

/// Whether a component (`components` among `runs`, box of `m`) has a pixel it may grow into
/// ([`growable`]) beside one of its runs (left of its start, right of its end, or above or below
/// its start, middle or end: a streak along the rows borders the runs from above or below): the
/// sign of a highlight that cut into it, for which [`fill`] is worth its work. A matte marker's
/// outline borders darker or untinted pixels and is left as it is. Nine pixel reads per run.
pub fn touches_highlight(
    (runs, components, m): (&[LabeledRun], &[u16], &Moments),
    rgb: &Rgb8View<'_>,
    class: &ColorClass,
) -> bool {
    let key = key_channel(class);
    let mean = key_mean((runs, components, m), rgb, key);
    let lo = runs.partition_point(|r| r.y < m.y_min);
    let hi = runs.partition_point(|r| r.y <= m.y_max);
    let beside = |x: usize, y: usize| {
        rgb.pixel(x, y)
            .is_some_and(|px| growable(class, key, mean, px))
    };
    runs.get(lo..hi).is_some_and(|rs| {
        rs.iter().any(|r| {
            let (y, x0, x1) = (usize::from(r.y), usize::from(r.x0), usize::from(r.x1));
            let across = |y: usize| [x0, (x0 + x1) / 2, x1].iter().any(|&x| beside(x, y));
            components.contains(&r.component)
                && ((x0 > 0 && beside(x0 - 1, y))
                    || beside(x1 + 1, y)
                    || (y > 0 && across(y - 1))
                    || across(y + 1))
        })
    })
}

/// What mending a marker needs to know: the class's mask (whose other components growth never
/// takes), the image, the class, its key channel and the marker's mean brightness in it.
struct Mender<'a> {
    mask: &'a BitMask,
    rgb: &'a Rgb8View<'a>,
    class: &'a ColorClass,
    key: usize,
    key_mean: u8,
}

impl Mender<'_> {
    /// Mends, in `canvas`, the stretch of unset pixels strictly between the set pixels `prev`
    /// and `next` of a line of `len` pixels (`at(k)` the pixel of step `k`; either end may be
    /// the line's, `None`): filled when bounded on both sides, at most `max_gap` long and
    /// whitened throughout (a streak across the marker); otherwise the set pixels on either side
    /// grow into it over [`growable`] pixels for at most `max_grow` steps (a streak through the
    /// outline).
    fn stretch(
        &self,
        canvas: &mut BitMask,
        (max_gap, max_grow): (usize, usize),
        (len, at): (usize, &dyn Fn(usize) -> (usize, usize)),
        prev: Option<usize>,
        next: Option<usize>,
    ) {
        let (first, end) = (prev.map_or(0, |p| p + 1), next.unwrap_or(len));
        if first >= end {
            return;
        }
        let whitened_at = |q: usize| {
            let (x, y) = at(q);
            self.rgb
                .pixel(x, y)
                .is_some_and(|px| whitened(self.class, self.key, px))
        };
        let growable_at = |q: usize| {
            let (x, y) = at(q);
            !self.mask.get(x, y)
                && self
                    .rgb
                    .pixel(x, y)
                    .is_some_and(|px| growable(self.class, self.key, self.key_mean, px))
        };
        let bounded = prev.is_some() && next.is_some();
        if bounded && end - first <= max_gap && (first..end).all(whitened_at) {
            for q in first..end {
                let (x, y) = at(q);
                canvas.set(x, y, true);
            }
            return;
        }
        let mut grown_to = first;
        if prev.is_some() {
            while grown_to < end && grown_to - first < max_grow && growable_at(grown_to) {
                let (x, y) = at(grown_to);
                canvas.set(x, y, true);
                grown_to += 1;
            }
        }
        if next.is_some() {
            let mut q = end;
            while q > grown_to && end - q < max_grow && growable_at(q - 1) {
                q -= 1;
                let (x, y) = at(q);
                canvas.set(x, y, true);
            }
        }
    }
}

/// Calls `f(s, e)` for each run `s..=e` of set pixels in row `y` of `canvas` from `x0` to `x1`,
/// in order, as the row was before the first call (`f` may set pixels: the row's words are read
/// first). Word by word, so the work follows the runs, not the row's length.
fn for_each_run(
    canvas: &mut BitMask,
    y: usize,
    (x0, x1): (usize, usize),
    mut f: impl FnMut(&mut BitMask, usize, usize),
) {
    let mut words = [0u64; super::mask::MAX_WORDS_PER_ROW];
    let Some(row) = canvas.row(y) else {
        return;
    };
    let n = row.len().min(words.len());
    words[..n].copy_from_slice(&row[..n]);
    for (s, e) in runs_in(&words[..n], x0, x1) {
        f(canvas, s, e);
    }
}

/// The runs `s..=e` of set pixels of the mask row `row` (its words) from `x0` to `x1`, in
/// order, a word at a time.
fn runs_in(row: &[u64], x0: usize, x1: usize) -> impl Iterator<Item = (usize, usize)> + '_ {
    let mut x = x0;
    core::iter::from_fn(move || {
        let s = next_with(row, x, x1, true)?;
        let e = next_with(row, s, x1, false).map_or(x1, |e| e - 1);
        x = e + 1;
        Some((s, e))
    })
}

/// The marker made of `components` (their runs among `runs`, joint moments `m`) mended where a
/// highlight cut into it: their pixels painted into `canvas`, then each row, each column and
/// each row again of their box (grown by the longest growth) mended ([`Mender::stretch`]): the
/// whitened streaks across the marker filled where at most `MAX_GAP_FRACTION * sqrt(area)`
/// long, and the outline grown over [`growable`] pixels for at most `MAX_GROW_FRACTION *
/// sqrt(area)`, so that a streak that leaves through a pointed end (seen nearly end-on) no
/// longer notches the tip. Growing over any whitened pixel, clipped white included, swallowed
/// the tissue's highlights beside the apex (97.2 % against 98.8 % of the tips within 5 px on
/// leave-view, seed 1); the tint keeps them out, and the brightness floor keeps out the
/// outline's blend with darker tissue. `mask` is the class's mask, whose other
/// components are never taken. The result's runs go to `out` (component 0).
/// Returns its moments and the number of runs; `None` when `out` is too small (the caller then
/// measures the components as they are).
#[allow(clippy::too_many_arguments)]
pub fn fill(
    canvas: &mut BitMask,
    mask: &BitMask,
    (runs, components, m): (&[LabeledRun], &[u16], &Moments),
    rgb: &Rgb8View<'_>,
    class: &ColorClass,
    a: f64,
    out: &mut [LabeledRun],
) -> Option<(Moments, usize)> {
    let (w, h) = (rgb.width(), rgb.height());
    if m.n == 0 || w == 0 || h == 0 || !canvas.set_size(w, h) {
        return None;
    }
    let size_px = libm::sqrt(m.n as f64 * a);
    let max_gap_px = MAX_GAP_FRACTION * size_px;
    let max_grow_px = MAX_GROW_FRACTION * size_px;
    let row_step = a.max(1.0);
    let (grow_x, grow_y) = ((max_grow_px / row_step) as usize, max_grow_px as usize);
    let (x0, x1, y0, y1) = (
        usize::from(m.x_min).saturating_sub(grow_x + 1),
        (usize::from(m.x_max) + grow_x + 1).min(w - 1),
        usize::from(m.y_min).saturating_sub(grow_y + 1),
        (usize::from(m.y_max) + grow_y + 1).min(h - 1),
    );
    // Only the box is cleared: nothing outside it is read.
    for y in y0..=y1 {
        if let Some(row) = canvas.row_mut(y) {
            row.get_mut(x0 / 64..=x1 / 64)?.fill(0);
        }
    }
    let lo = runs.partition_point(|r| r.y < m.y_min);
    let hi = runs.partition_point(|r| r.y <= m.y_max);
    let key = key_channel(class);
    for r in runs.get(lo..hi)?.iter() {
        if components.contains(&r.component) {
            set_span(
                canvas,
                usize::from(r.y),
                usize::from(r.x0),
                usize::from(r.x1),
            );
        }
    }
    let mender = Mender {
        mask,
        rgb,
        class,
        key,
        key_mean: key_mean((runs, components, m), rgb, key),
    };
    let in_rows = ((max_gap_px / row_step) as usize, grow_x);
    let in_columns = (max_gap_px as usize, grow_y);
    let row_len = x1 + 1 - x0;
    let mend_rows = |canvas: &mut BitMask| {
        for y in y0..=y1 {
            let at = move |k: usize| (x0 + k, y);
            let line = (row_len, &at as &dyn Fn(usize) -> (usize, usize));
            let mut last: Option<usize> = None;
            for_each_run(canvas, y, (x0, x1), |canvas, s, e| {
                let k = s - x0;
                if last.map_or(k > 0, |p| k > p + 1) {
                    mender.stretch(canvas, in_rows, line, last, Some(k));
                }
                last = Some(e - x0);
            });
            if last.is_some() {
                mender.stretch(canvas, in_rows, line, last, None);
            }
        }
    };
    mend_rows(canvas);
    // The columns all at once, row by row: each column's mending reads and writes that column
    // alone, above the row reached, so this is each column mended in turn, with the work
    // following the set pixels. The last set row of each column (box-relative; NONE: none yet).
    const NONE: u16 = u16::MAX;
    let mut column_last = [NONE; super::MAX_WIDTH];
    let col_len = y1 + 1 - y0;
    for y in y0..=y1 {
        let k = y - y0;
        for_each_run(canvas, y, (x0, x1), |canvas, s, e| {
            let Some(lasts) = column_last.get_mut(s - x0..=e - x0) else {
                return;
            };
            for (x, last) in (s..=e).zip(lasts) {
                let prev = (*last != NONE).then_some(usize::from(*last));
                if prev.map_or(k > 0, |p| k > p + 1) {
                    let at = move |k: usize| (x, y0 + k);
                    let line = (col_len, &at as &dyn Fn(usize) -> (usize, usize));
                    mender.stretch(canvas, in_columns, line, prev, Some(k));
                }
                *last = k as u16;
            }
        });
    }
    for (c, &last) in column_last.iter().enumerate().take(row_len) {
        if last != NONE {
            let x = x0 + c;
            let at = move |k: usize| (x, y0 + k);
            let line = (col_len, &at as &dyn Fn(usize) -> (usize, usize));
            mender.stretch(canvas, in_columns, line, Some(usize::from(last)), None);
        }
    }
    mend_rows(canvas);
    let mut joined = Moments::default();
    let mut n = 0usize;
    for y in y0..=y1 {
        for (s, e) in runs_in(canvas.row(y)?, x0, x1) {
            let slot = out.get_mut(n)?;
            let (yy, sx, ex) = (y as u16, s as u16, e as u16);
            *slot = LabeledRun {
                y: yy,
                x0: sx,
                x1: ex,
                component: 0,
            };
            n += 1;
            joined.merge(&Moments::of_run(yy, sx, ex));
        }
    }
    Some((joined, n))
}

/// Sets pixels `x0..=x1` of row `y`, a word at a time.
fn set_span(canvas: &mut BitMask, y: usize, x0: usize, x1: usize) {
    let Some(row) = canvas.row_mut(y) else {
        return;
    };
    for w in x0 / 64..=x1 / 64 {
        let lo = if w == x0 / 64 { x0 % 64 } else { 0 };
        let hi = if w == x1 / 64 { x1 % 64 } else { 63 };
        let bits = (u64::MAX >> (63 - hi)) & (u64::MAX << lo);
        if let Some(word) = row.get_mut(w) {
            *word |= bits;
        }
    }
}

/// The first pixel from `from` to `to` of the mask row `row` (its words) whose bit is `value`,
/// a word at a time.
fn next_with(row: &[u64], from: usize, to: usize, value: bool) -> Option<usize> {
    let mut w = from / 64;
    let mut skip = from % 64;
    while w * 64 <= to {
        let word = row.get(w).map_or(0, |&b| if value { b } else { !b });
        let bits = word & (u64::MAX << skip);
        if bits != 0 {
            let x = w * 64 + bits.trailing_zeros() as usize;
            return (x <= to).then_some(x);
        }
        w += 1;
        skip = 0;
    }
    None
}
