//! Per-component geometry: centroid, principal axis, elongation and the tip.
//!
//! # Geometry
//! All geometry is measured in square-pixel display units: `X = x * a`, `Y = y`, where `a` is the
//! pixel aspect (width / height of one pixel, 2 for one eye of a side-by-side FHD frame). The
//! central second moments come from exact integer sums (128-bit), the principal axis is
//! `theta = atan2(2 Cxy, Cxx - Cyy) / 2`, and the variances along and across it are the
//! eigenvalues plus the variance of one pixel's footprint in that direction
//! (`(a² cos² + sin²) / 12`), i.e. the variances of the area the pixels cover.
//!
//! # Tip rule
//! A marker band is a rectangle along the instrument, so its extent along the axis follows from
//! the variance: a uniform segment of length `L` has variance `L² / 12`, so the two ends lie at
//! `centroid ± sqrt(3 var_major) u`. The *entry* end is the one whose continuation along the
//! axis is the instrument's dark shaft or leaves the image: at 8 points beyond each end, from 0.3
//! to 1.5 band lengths out, a point scores when it is outside the image or shaft-like (HSV
//! `V < 100` and `S < 70`). The end with the higher score is the entry; the other is the tip
//! (the centre of the marker's distal edge, sub-pixel). On a tie the tip is the end farther from
//! the image border.

use super::binarize::saturation_at_least;
use super::label::Moments;
use crate::image::Rgb8View;

/// Samples beyond each end for the entry test.
pub const SIDE_SAMPLES: usize = 8;
/// Shaft-like pixel: `V = max(R,G,B)` below this...
pub const SHAFT_V_MAX: u8 = 100;
/// ... and saturation below this.
pub const SHAFT_S_MAX: u16 = 70;

/// One component that passed the filters, measured in the frame.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Detection {
    /// Marker class index.
    pub class: u8,
    /// Pixel count.
    pub area: u32,
    /// Bounding box `[x_min, y_min, x_max, y_max]`, inclusive, in view pixels.
    pub bbox: [u16; 4],
    /// Centroid, view pixels.
    pub centroid: [f32; 2],
    /// Tip (centre of the marker's distal edge), view pixels.
    pub tip: [f32; 2],
    /// Direction from the entry end to the tip, degrees, display coordinates (x right, y down).
    pub axis_deg: f32,
    /// Central second moments `[Cxx, Cyy, Cxy]` of the pixel centres, display pixels².
    pub moments: [f32; 3],
    /// Length along the axis, display pixels.
    pub length: f32,
    /// Ratio of the major to the minor axis length.
    pub elongation: f32,
    /// Entry-test scores (0..=8) beyond the tip end and beyond the entry end.
    pub scores: [u8; 2],
}

/// Central second moments in display units and the centroid in view pixels.
struct Shape {
    cx: f64,
    cy: f64,
    cxx: f64,
    cyy: f64,
    cxy: f64,
}

fn shape(m: &Moments, a: f64) -> Option<Shape> {
    if m.n == 0 {
        return None;
    }
    let n = i128::from(m.n);
    let sx = i128::from(m.sx);
    let sy = i128::from(m.sy);
    let n2 = (n * n) as f64;
    let vxx = (n * i128::from(m.sxx) - sx * sx) as f64 / n2;
    let vyy = (n * i128::from(m.syy) - sy * sy) as f64 / n2;
    let vxy = (n * i128::from(m.sxy) - sx * sy) as f64 / n2;
    Some(Shape {
        cx: m.sx as f64 / m.n as f64,
        cy: m.sy as f64 / m.n as f64,
        cxx: vxx * a * a,
        cyy: vyy,
        cxy: vxy * a,
    })
}

/// Is the pixel at view coordinates `(x, y)` entry-like (outside, or dark shaft)?
fn entry_like(rgb: &Rgb8View<'_>, x: f64, y: f64) -> bool {
    let (xr, yr) = (libm::round(x), libm::round(y));
    if !(xr >= 0.0 && yr >= 0.0 && xr < rgb.width() as f64 && yr < rgb.height() as f64) {
        return true;
    }
    match rgb.pixel(xr as usize, yr as usize) {
        None => true,
        Some([r, g, b]) => {
            r.max(g).max(b) < SHAFT_V_MAX && !saturation_at_least(r, g, b, SHAFT_S_MAX)
        }
    }
}

/// Distance from `(x, y)` (view px) to the nearest image border, in display units.
fn border_distance(rgb: &Rgb8View<'_>, x: f64, y: f64, a: f64) -> f64 {
    let dx = x.min(rgb.width() as f64 - 1.0 - x) * a;
    let dy = y.min(rgb.height() as f64 - 1.0 - y);
    dx.min(dy)
}

/// Measures component `m` of class `class`; `None` when it fails the elongation filter (area
/// is filtered by the caller). `a` is the pixel aspect.
pub fn measure(
    m: &Moments,
    class: u8,
    a: u8,
    min_elongation: f32,
    rgb: &Rgb8View<'_>,
) -> Option<Detection> {
    let af = f64::from(a.max(1));
    let s = shape(m, af)?;
    let theta = 0.5 * libm::atan2(2.0 * s.cxy, s.cxx - s.cyy);
    let (uy, ux) = libm::sincos(theta);
    let half_tr = 0.5 * (s.cxx + s.cyy);
    let disc = libm::sqrt(0.25 * (s.cxx - s.cyy) * (s.cxx - s.cyy) + s.cxy * s.cxy);
    let pix_major = (af * af * ux * ux + uy * uy) / 12.0;
    let pix_minor = (af * af * uy * uy + ux * ux) / 12.0;
    let var_major = half_tr + disc + pix_major;
    let var_minor = (half_tr - disc).max(0.0) + pix_minor;
    let elongation = libm::sqrt(var_major / var_minor);
    if elongation.is_nan() || elongation < f64::from(min_elongation) {
        return None;
    }
    let half = libm::sqrt(3.0 * var_major);
    let length = 2.0 * half;
    // End points in view pixels: display offset (ux, uy) * t maps to (ux t / a, uy t).
    let end = |sign: f64, t: f64| (s.cx + sign * ux * t / af, s.cy + sign * uy * t);
    let mut scores = [0u8; 2];
    for (score, sign) in scores.iter_mut().zip([1.0, -1.0]) {
        for k in 0..SIDE_SAMPLES {
            let frac = 0.3 + 1.2 * k as f64 / (SIDE_SAMPLES - 1) as f64;
            let (x, y) = end(sign, half + frac * length);
            *score += u8::from(entry_like(rgb, x, y));
        }
    }
    let (p, q) = (end(1.0, half), end(-1.0, half));
    let tip_plus = match scores[0].cmp(&scores[1]) {
        core::cmp::Ordering::Less => true,
        core::cmp::Ordering::Greater => false,
        core::cmp::Ordering::Equal => {
            border_distance(rgb, p.0, p.1, af) >= border_distance(rgb, q.0, q.1, af)
        }
    };
    let (tip, sign, sc) = if tip_plus {
        (p, 1.0, scores)
    } else {
        (q, -1.0, [scores[1], scores[0]])
    };
    let axis_deg = libm::atan2(sign * uy, sign * ux).to_degrees();
    Some(Detection {
        class,
        area: m.n.min(u64::from(u32::MAX)) as u32,
        bbox: [m.x_min, m.y_min, m.x_max, m.y_max],
        centroid: [s.cx as f32, s.cy as f32],
        tip: [tip.0 as f32, tip.1 as f32],
        axis_deg: axis_deg as f32,
        moments: [s.cxx as f32, s.cyy as f32, s.cxy as f32],
        length: length as f32,
        elongation: elongation as f32,
        scores: sc,
    })
}
