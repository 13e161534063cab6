//! The tip's disparity from the marker's outline: the marker class's extent on the same rows of
//! both rectified views.
//!
//! The census window of [`super::tip_disparity`] needs texture. A marker is uniform inside, its
//! tip lies against tissue whose specular highlights differ between the two views, and close to
//! the lens the marker is wider than any window: there the window costs are noise and a wrong
//! disparity can pass the left-right check. The marker's colour still says where it is in each
//! view. On each row near the tip, the class's first and last pixel in the left view (within
//! the marker's box) and in the right view (within the disparities searched) are the marker's
//! outline; the tip-side end, or both ends where the row crosses the axis, gives that row's
//! disparity, and the median over the rows is the estimate. The right view is searched twice as
//! far as the disparity range: a row whose outline lies beyond the range is a marker nearer than
//! the range covers, which no census search can measure.
//! Work: at most `2 EDGE_ROWS + 1` rows of `box width + 2 max_disp` pixel tests in each view.

use super::MAX_DISP;
use crate::image::Rgb8View;
use crate::track::ColorClass;
use crate::track::binarize::pixel_in_class;

/// Rows either side of the tip's row that are measured.
pub const EDGE_ROWS: usize = 8;
/// Rows that must give a disparity for an estimate.
pub const MIN_EDGE_ROWS: usize = 3;
/// The tip within this many pixels of a row's end makes that end the tip side.
const END_SLACK: f32 = 2.0;

/// What the marker's outline says of the tip's disparity.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum MarkerEdges {
    /// The median of the rows' disparities, px, and how many rows gave one.
    Measured {
        /// Disparity, px (left `x` matches right `x - d`).
        disparity: f32,
        /// Rows that gave a disparity.
        rows: u8,
    },
    /// The marker's outline lies farther in the right view than the disparities searched on at
    /// least as many rows as gave a disparity: the marker is nearer than the range covers.
    BeyondRange,
    /// Too few rows show the marker in both views.
    Unknown,
}

/// The first and last pixel of `class` on row `y` of `view` within columns `x0..=x1`. Both
/// views get this same raw class test (not the tracker's closed mask, which the right view
/// does not have), so the two outlines are measured alike.
fn extent(
    view: &Rgb8View<'_>,
    class: &ColorClass,
    y: usize,
    x0: usize,
    x1: usize,
) -> Option<(usize, usize)> {
    let row = view.row(y)?;
    let inside = |x: usize| {
        row.get(3 * x..3 * x + 3)
            .is_some_and(|p| pixel_in_class(class, p[0], p[1], p[2]))
    };
    let first = (x0..=x1).find(|&x| inside(x))?;
    let last = (first..=x1).rev().find(|&x| inside(x))?;
    Some((first, last))
}

/// The disparity of the tip at `tip` (left view px) of the marker of class `class` whose left
/// view bounding box is `bbox` (`[x_min, y_min, x_max, y_max]`, inclusive), searching
/// disparities `0..max_disp`. The views must be rectified and of one size.
pub fn marker_edge_disparity(
    left: &Rgb8View<'_>,
    right: &Rgb8View<'_>,
    class: &ColorClass,
    bbox: [u16; 4],
    tip: [f32; 2],
    max_disp: u16,
) -> MarkerEdges {
    let (w, h) = (left.width(), left.height());
    if (right.width(), right.height()) != (w, h)
        || w == 0
        || h == 0
        || !tip[0].is_finite()
        || !tip[1].is_finite()
    {
        return MarkerEdges::Unknown;
    }
    let reach = usize::from(max_disp.clamp(1, MAX_DISP)) - 1;
    let bx0 = usize::from(bbox[0]).min(w - 1);
    let bx1 = usize::from(bbox[2]).clamp(bx0, w - 1);
    let ty = (tip[1].max(0.0) as usize).min(h - 1);
    let y0 = ty.saturating_sub(EDGE_ROWS).max(usize::from(bbox[1]));
    let y1 = (ty + EDGE_ROWS).min(usize::from(bbox[3])).min(h - 1);
    let mut found = [0f32; 2 * EDGE_ROWS + 1];
    let (mut n, mut beyond) = (0usize, 0usize);
    for y in y0..=y1 {
        let Some((l0, l1)) = extent(left, class, y, bx0, bx1) else {
            continue;
        };
        // The right view is searched twice as far as the range, so that a marker nearer than
        // the range covers shows as one rather than as nothing.
        let Some((r0, r1)) = extent(right, class, y, l0.saturating_sub(2 * reach + 1), l1) else {
            continue;
        };
        // The left ends' disparity; none where the right outline starts right of the left one,
        // or at the right view's border within the range (it may go on outside that view).
        let d_left = if r0 > l0 || (r0 == 0 && l0 <= reach) {
            None
        } else {
            Some(l0 - r0)
        };
        let d_right = l1.saturating_sub(r1);
        let (tx, left_end, right_end) = (tip[0], l0 as f32, l1 as f32);
        let ends = if tx >= right_end - END_SLACK && tx > left_end + END_SLACK {
            Some((d_right, d_right))
        } else if tx <= left_end + END_SLACK && tx < right_end - END_SLACK {
            d_left.map(|d| (d, d))
        } else {
            d_left.map(|d| (d, d_right))
        };
        match ends {
            Some((a, b)) if a.max(b) > reach => beyond += 1,
            Some((a, b)) => {
                if let Some(slot) = found.get_mut(n) {
                    *slot = 0.5 * (a + b) as f32;
                    n += 1;
                }
            }
            None => {}
        }
    }
    if beyond > 0 && beyond >= n {
        return MarkerEdges::BeyondRange;
    }
    if n < MIN_EDGE_ROWS {
        return MarkerEdges::Unknown;
    }
    let Some(disparity) = super::median(&mut found[..n]) else {
        return MarkerEdges::Unknown;
    };
    MarkerEdges::Measured {
        disparity,
        rows: n.min(usize::from(u8::MAX)) as u8,
    }
}
