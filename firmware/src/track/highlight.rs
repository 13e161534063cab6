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

/// Fills, in `canvas`, the off-canvas stretches of `len` pixels starting at `start` along one
/// line (`at(k)` the pixel of step `k`) when they lie between set pixels, are at most `max_gap`
/// steps long and are whitened throughout.
fn fill_line(
    canvas: &mut BitMask,
    rgb: &Rgb8View<'_>,
    class: &ColorClass,
    len: usize,
    max_gap: usize,
    at: impl Fn(usize) -> (usize, usize),
) {
    let key = key_channel(class);
    let mut last_set: Option<usize> = None;
    for k in 0..len {
        let (x, y) = at(k);
        if !canvas.get(x, y) {
            continue;
        }
        if let Some(p) = last_set
            && k > p + 1
            && k - p - 1 <= max_gap
            && (p + 1..k).all(|q| {
                let (qx, qy) = at(q);
                rgb.pixel(qx, qy).is_some_and(|px| whitened(class, key, px))
            })
        {
            for q in p + 1..k {
                let (qx, qy) = at(q);
                canvas.set(qx, qy, true);
            }
        }
        last_set = Some(k);
    }
}

/// The marker made of `components` (their runs among `runs`, joint moments `m`) with the
/// highlight between them filled in: their pixels painted into `canvas` (cleared first), the
/// whitened stretches between them along rows, then along columns, filled where at most
/// `MAX_GAP_FRACTION * sqrt(area)` long, and the result's runs written to `out` (component 0).
/// The streak's end where it reaches the outline (a pointed marker's apex, seen end-on) has
/// marker pixels on one side only and stays unfilled: extending the streak into whitened pixels
/// also swallowed the tissue's clipped white highlights beside the apex (97.2 % against 98.8 %
/// of the tips within 5 px on leave-view, seed 1).
/// Returns its moments and the number of runs; `None` when `out` is too small (the caller then
/// measures the components as they are).
pub fn fill(
    canvas: &mut BitMask,
    (runs, components, m): (&[LabeledRun], &[u16], &Moments),
    rgb: &Rgb8View<'_>,
    class: &ColorClass,
    a: f64,
    out: &mut [LabeledRun],
) -> Option<(Moments, usize)> {
    if !canvas.reset(rgb.width(), rgb.height()) || m.n == 0 {
        return None;
    }
    let lo = runs.partition_point(|r| r.y < m.y_min);
    let hi = runs.partition_point(|r| r.y <= m.y_max);
    for r in runs.get(lo..hi)?.iter() {
        if components.contains(&r.component) {
            for x in r.x0..=r.x1 {
                canvas.set(usize::from(x), usize::from(r.y), true);
            }
        }
    }
    let max_gap_px = MAX_GAP_FRACTION * libm::sqrt(m.n as f64 * a);
    let (x0, x1, y0, y1) = (
        usize::from(m.x_min),
        usize::from(m.x_max),
        usize::from(m.y_min),
        usize::from(m.y_max),
    );
    let row_gap = (max_gap_px / a.max(1.0)) as usize;
    for y in y0..=y1 {
        fill_line(canvas, rgb, class, x1 + 1 - x0, row_gap, |k| (x0 + k, y));
    }
    for x in x0..=x1 {
        fill_line(canvas, rgb, class, y1 + 1 - y0, max_gap_px as usize, |k| {
            (x, y0 + k)
        });
    }
    let mut joined = Moments::default();
    let mut n = 0usize;
    let (x0, x1, y0, y1) = (
        x0.saturating_sub(1),
        (x1 + 1).min(rgb.width().saturating_sub(1)),
        y0.saturating_sub(1),
        (y1 + 1).min(rgb.height().saturating_sub(1)),
    );
    for y in y0..=y1 {
        let mut start: Option<usize> = None;
        for x in x0..=x1 + 1 {
            let on = x <= x1 && canvas.get(x, y);
            match (on, start) {
                (true, None) => start = Some(x),
                (false, Some(s)) => {
                    let slot = out.get_mut(n)?;
                    let (yy, sx, ex) = (y as u16, s as u16, (x - 1) as u16);
                    *slot = LabeledRun {
                        y: yy,
                        x0: sx,
                        x1: ex,
                        component: 0,
                    };
                    n += 1;
                    joined.merge(&Moments::of_run(yy, sx, ex));
                    start = None;
                }
                _ => {}
            }
        }
    }
    Some((joined, n))
}
