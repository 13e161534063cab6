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
//! See [`measure`]: the tip direction comes from where the dark shaft (or the image border) lies
//! around the component, and the tip is the component's extreme in that direction, from its
//! runs; at a pointed end, the apex where lines fitted to its two sides meet (see [`corner::corner`]),
//! which the blur's rounding of the corner does not move. `docs/tracking.md`, section 4, gives
//! the rules and why they replaced the variance rule.

use super::binarize::saturation_at_least;
use super::corner;
use super::end_on::{self, EndOnModel};
use super::label::{LabeledRun, Moments};
use crate::image::Rgb8View;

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
    /// Where the tip's depth is measured, view pixels: the tip, except where the tip is an
    /// apex placed inside the outline ([`super::end_on`]), which the marker's own surface
    /// hides; then the outline's distal extreme, the nearest point of the marker's end that
    /// shows.
    pub depth_at: [f32; 2],
    /// Direction from the entry end to the tip, degrees, display coordinates (x right, y down).
    pub axis_deg: f32,
    /// Central second moments `[Cxx, Cyy, Cxy]` of the pixel centres, display pixels².
    pub moments: [f32; 3],
    /// Length along the axis, display pixels.
    pub length: f32,
    /// Ratio of the major to the minor axis length.
    pub elongation: f32,
    /// Ring-test scores: shaft-like (or outside) samples on the tip side and on the entry side.
    pub scores: [u8; 2],
    /// The marker's distal extreme touches the image border: the instrument may go on beyond
    /// the image, so `tip` is where the view ends, not where the tip is (the control cycle
    /// measures no tip from it).
    pub tip_at_border: bool,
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

/// What a ring sample at view coordinates `(x, y)` shows of the instrument's entry side.
#[derive(Clone, Copy, PartialEq, Eq)]
enum RingSample {
    /// Neither shaft nor border.
    Other,
    /// A dark, unsaturated pixel: the shaft.
    Shaft,
    /// Outside the image.
    Outside,
}

fn ring_sample(rgb: &Rgb8View<'_>, x: f64, y: f64) -> RingSample {
    let (xr, yr) = (libm::round(x), libm::round(y));
    if !(xr >= 0.0 && yr >= 0.0 && xr < rgb.width() as f64 && yr < rgb.height() as f64) {
        return RingSample::Outside;
    }
    match rgb.pixel(xr as usize, yr as usize) {
        None => RingSample::Outside,
        Some([r, g, b])
            if r.max(g).max(b) < SHAFT_V_MAX && !saturation_at_least(r, g, b, SHAFT_S_MAX) =>
        {
            RingSample::Shaft
        }
        Some(_) => RingSample::Other,
    }
}

/// Distance from `(x, y)` (view px) to the nearest image border, in display units.
fn border_distance(rgb: &Rgb8View<'_>, x: f64, y: f64, a: f64) -> f64 {
    let dx = x.min(rgb.width() as f64 - 1.0 - x) * a;
    let dy = y.min(rgb.height() as f64 - 1.0 - y);
    dx.min(dy)
}

/// Directions of the support and ring test, evenly spaced over the full turn.
pub const RING_DIRECTIONS: usize = 32;
/// Distances beyond the component's edge at which the ring test samples, in units of the
/// component's size `sqrt(area)` (display pixels): far enough to pass a thin dark ring between a
/// marker and the jaws, near enough to stay on the shaft.
pub const RING_OFFSETS: [f64; 4] = [0.25, 0.5, 0.75, 1.0];
/// Half the spread across each ring direction of its three test points, in units of the
/// component's size.
pub const RING_SPREAD: f64 = 0.1;
/// Shaft evidence (ring samples, weighted by direction) from which the shaft side decides the
/// tip direction.
pub const MIN_SHAFT_EVIDENCE: f64 = 1.5;
/// Elongation from which the principal axis, rather than the shaft side, gives the tip
/// direction (the shaft side still gives its sign).
pub const AXIS_ELONGATION: f64 = 1.4;
/// Largest angle between a border-cut component's principal axis and its shaft side for the
/// axis to give the tip direction, degrees.
pub const CUT_AXIS_MAX_DEG: f64 = 45.0;
/// Elongation from which the tip is projected onto the principal axis (long bands; below it the
/// extreme point itself is the tip).
pub const PROJECTION_ELONGATION: f64 = 2.0;
/// Ring samples that are shaft-like or outside the image with which a component passes the
/// elongation filter all the same (a marker seen nearly end-on, its shaft beside it).
pub const MIN_SHAFT_SAMPLES: u8 = 4;
/// The tip is the mean of the pixels within this distance of the distal extreme, display px.
pub const TIP_BAND: f64 = 1.5;

/// The runs of `components` among `runs` (sorted by row), restricted to their rows.
fn component_runs<'a>(
    runs: &'a [LabeledRun],
    components: &'a [u16],
    m: &Moments,
) -> ComponentRuns<'a> {
    ComponentRuns {
        rows: runs,
        labels: components,
    }
    .in_rows((m.y_min, m.y_max))
}

/// A component's runs: those of a run list sorted by row whose label is one of its labels.
#[derive(Clone, Copy)]
pub(super) struct ComponentRuns<'a> {
    rows: &'a [LabeledRun],
    labels: &'a [u16],
}

impl<'a> ComponentRuns<'a> {
    /// The runs of `rows` (sorted by row) labelled one of `labels`.
    #[cfg(test)]
    pub(super) fn of(rows: &'a [LabeledRun], labels: &'a [u16]) -> Self {
        Self { rows, labels }
    }

    /// Its runs, by row.
    pub(super) fn iter(self) -> impl Iterator<Item = &'a LabeledRun> + Clone + 'a {
        let labels = self.labels;
        self.rows
            .iter()
            .filter(move |r| labels.contains(&r.component))
    }

    /// Its runs in rows `y0..=y1` alone, found by bisection.
    pub(super) fn in_rows(self, (y0, y1): (u16, u16)) -> Self {
        let lo = self.rows.partition_point(|r| r.y < y0);
        let hi = self.rows.partition_point(|r| r.y <= y1);
        Self {
            rows: self.rows.get(lo..hi).unwrap_or(&[]),
            labels: self.labels,
        }
    }
}

/// The largest projections of the component's pixel centres onto each of `dirs` (display
/// units, relative to the centroid), in one pass over its runs.
fn supports<'a, const N: usize>(
    runs: impl Iterator<Item = &'a LabeledRun>,
    s: &Shape,
    a: f64,
    dirs: &[(f64, f64); N],
) -> [f64; N] {
    let mut best = [f64::NEG_INFINITY; N];
    for r in runs {
        let y = f64::from(r.y) - s.cy;
        let (x0, x1) = ((f64::from(r.x0) - s.cx) * a, (f64::from(r.x1) - s.cx) * a);
        for (b, &(dx, dy)) in best.iter_mut().zip(dirs) {
            *b = b.max((x0 * dx).max(x1 * dx) + y * dy);
        }
    }
    best
}

/// The mean position (view px) of the component's pixels whose projection onto `v` is at least
/// `t` (display units relative to the centroid), and whether one of them lies on the border of
/// an image `width` x `height`.
fn mean_beyond<'a>(
    runs: impl Iterator<Item = &'a LabeledRun>,
    s: &Shape,
    a: f64,
    v: (f64, f64),
    t: f64,
    (width, height): (usize, usize),
) -> Option<((f64, f64), bool)> {
    let (mut n, mut sx, mut sy) = (0.0f64, 0.0f64, 0.0f64);
    let mut on_border = false;
    let (last_x, last_y) = (width as f64 - 1.0, height as f64 - 1.0);
    for r in runs {
        let Some((lo, hi)) = corner::x_range_beyond(r.x0, r.x1, r.y, (s.cx, s.cy), a, v, t) else {
            continue;
        };
        let (lo, hi) = (f64::from(lo), f64::from(hi));
        let k = hi - lo + 1.0;
        n += k;
        sx += k * (lo + hi) * 0.5;
        sy += k * f64::from(r.y);
        let y = f64::from(r.y);
        on_border |= lo <= 0.0 || hi >= last_x || y <= 0.0 || y >= last_y;
    }
    (n > 0.0).then(|| ((sx / n, sy / n), on_border))
}

/// Measures the marker made of `components` (one, or the parts a highlight split, see
/// [`super::highlight`]; moments `m` of them all, runs among `runs`) of class `class`; `None`
/// when it fails the elongation filter (area is filtered by the caller). `a` is the pixel
/// aspect.
///
/// The tip direction comes from the shaft: [`RING_DIRECTIONS`] directions around the
/// centroid, at [`RING_OFFSETS`] (times its size) beyond the component's support in each, are tested for
/// shaft-like pixels (or the image border), and the tip lies opposite their weighted mean
/// direction; for an elongated component (>= [`AXIS_ELONGATION`]) the principal axis gives
/// the direction and the shaft only its sign. Without shaft evidence the axis end farther from
/// the image border is the tip. The tip is the mean of the pixels within [`TIP_BAND`] of the
/// component's extreme in that direction: the centre of a band's distal edge, the apex of a
/// pointed end, however foreshortened. Where the end is a corner, the apex is where its two
/// sides meet ([`corner::corner`]); else a long component's tip, elongation >=
/// [`PROJECTION_ELONGATION`], is projected onto its axis, which removes the bias of a corner.
pub fn measure(
    m: &Moments,
    components: &[u16],
    runs: &[LabeledRun],
    class: u8,
    a: u8,
    (min_elongation, end_on): (f32, Option<&EndOnModel>),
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
    if elongation.is_nan() {
        return None;
    }
    let own = component_runs(runs, components, m);
    // The ring test: shaft evidence around the component.
    let to_view = |px: f64, py: f64| (s.cx + px / af, s.cy + py);
    let (mut shaft_x, mut shaft_y, mut samples) = (0.0, 0.0, 0u8);
    // The same from the shaft's own pixels alone, without the image border.
    let (mut seen_x, mut seen_y, mut outside) = (0.0, 0.0, false);
    // Directions of the ring, then the two ends of the principal axis (an elongated marker's
    // shaft lies there).
    let mut dirs = [(0.0f64, 0.0f64); RING_DIRECTIONS + 2];
    for (k, d) in dirs.iter_mut().take(RING_DIRECTIONS).enumerate() {
        let ang = 2.0 * core::f64::consts::PI * k as f64 / RING_DIRECTIONS as f64;
        let (dy, dx) = libm::sincos(ang);
        *d = (dx, dy);
    }
    dirs[RING_DIRECTIONS] = (ux, uy);
    dirs[RING_DIRECTIONS + 1] = (-ux, -uy);
    let h = supports(own.iter(), &s, af, &dirs);
    let size = libm::sqrt(m.n as f64 * af);
    // The point and two beside it across each direction: a highlight streak along the shaft's
    // middle must not hide the shaft.
    let side = RING_SPREAD * size;
    let mut weights = [0u8; RING_DIRECTIONS + 2];
    for (k, ((w, &(dx, dy)), &hk)) in weights.iter_mut().zip(&dirs).zip(&h).enumerate() {
        let mut seen = 0u8;
        for off in RING_OFFSETS {
            let r = hk + 0.5 + off * size;
            let (mut hit, mut shaft) = (false, false);
            for q in [0.0, side, -side] {
                let (x, y) = to_view(r * dx - q * dy, r * dy + q * dx);
                match ring_sample(rgb, x, y) {
                    RingSample::Shaft => (hit, shaft) = (true, true),
                    RingSample::Outside => {
                        hit = true;
                        outside = true;
                    }
                    RingSample::Other => {}
                }
            }
            *w += u8::from(hit);
            seen += u8::from(shaft);
        }
        // The axis ends' samples weigh in only where there is an axis: a marker seen end-on
        // has an arbitrary principal axis, and its samples would pull the shaft side toward it.
        if k < RING_DIRECTIONS || elongation >= AXIS_ELONGATION {
            shaft_x += f64::from(*w) * dx;
            shaft_y += f64::from(*w) * dy;
            seen_x += f64::from(seen) * dx;
            seen_y += f64::from(seen) * dy;
        }
        samples = samples.saturating_add(*w);
    }
    if elongation < f64::from(min_elongation) && samples < MIN_SHAFT_SAMPLES {
        return None;
    }
    // Where the ring reaches outside the image and the shaft is in sight, the shaft alone
    // gives the side: the border lies behind the entry end when the instrument comes in across
    // it, but ahead of the tip when the tip goes out across it (a close-up marker whose end the
    // border cuts would otherwise have its tip put at its entry end, tens of pixels off).
    let seen_evidence = libm::sqrt(seen_x * seen_x + seen_y * seen_y);
    if outside && seen_evidence >= MIN_SHAFT_EVIDENCE {
        (shaft_x, shaft_y) = (seen_x, seen_y);
    }
    let evidence = libm::sqrt(shaft_x * shaft_x + shaft_y * shaft_y);
    // A component cut by the image border has a principal axis of its cut shape, which need
    // not be the instrument's (a pointed end entering from the border is a triangle standing
    // on the border, its axis along the border): the axis gives the direction only within
    // [`CUT_AXIS_MAX_DEG`] of the shaft side; else the shaft side alone does. (A band whose
    // proximal end the border cuts keeps its axis, while the border side alone points across
    // the border and puts the tip at a corner of the band's distal edge.)
    let cut = m.x_min == 0
        || m.y_min == 0
        || usize::from(m.x_max) + 1 >= rgb.width()
        || usize::from(m.y_max) + 1 >= rgb.height();
    let v = if evidence >= MIN_SHAFT_EVIDENCE {
        let v0 = (-shaft_x / evidence, -shaft_y / evidence);
        let along = ux * v0.0 + uy * v0.1;
        let axis_agrees = !cut || libm::fabs(along) >= libm::cos(CUT_AXIS_MAX_DEG.to_radians());
        if elongation >= AXIS_ELONGATION && axis_agrees {
            if along >= 0.0 { (ux, uy) } else { (-ux, -uy) }
        } else {
            v0
        }
    } else {
        // No shaft in sight: the axis end farther from the image border.
        let (p, q) = (h[RING_DIRECTIONS], h[RING_DIRECTIONS + 1]);
        let (pe, qe) = (to_view(p * ux, p * uy), to_view(-q * ux, -q * uy));
        if border_distance(rgb, pe.0, pe.1, af) >= border_distance(rgb, qe.0, qe.1, af) {
            (ux, uy)
        } else {
            (-ux, -uy)
        }
    };
    // Along the tip direction and across it, in one pass (the corner fit needs the width).
    let p = (-v.1, v.0);
    let [far, near, left, right] =
        supports(own.iter(), &s, af, &[v, (-v.0, -v.1), p, (-p.0, -p.1)]);
    let (mut tip, tip_at_border) = mean_beyond(
        own.iter(),
        &s,
        af,
        v,
        far - TIP_BAND,
        (rgb.width(), rgb.height()),
    )?;
    // A pointed end's apex: where its two sides meet, which the blur's rounding of the
    // corner does not move (the distal band's mean lies inside it, and off it toward the
    // steeper side).
    let along = (tip.0 - s.cx) * af * v.0 + (tip.1 - s.cy) * v.1;
    let across = (tip.1 - s.cy) * v.0 - (tip.0 - s.cx) * af * v.1;
    let apex = if tip_at_border {
        None
    } else {
        corner::corner(
            own,
            (s.cx, s.cy),
            af,
            v,
            (far, across, left + right, along),
            rgb,
        )
    };
    // No corner: the apex may be inside the outline, the marker seen nearly end-on.
    let hidden = match (apex, end_on) {
        (None, Some(model)) if !tip_at_border => end_on::hidden_apex(
            own.iter(),
            (s.cx, s.cy),
            af,
            v,
            (far, [m.x_min, m.y_min, m.x_max, m.y_max]),
            model,
            ((rgb.width(), rgb.height()), Some(rgb)),
        ),
        _ => None,
    };
    let mut depth_at = None;
    if let Some((t, q)) = apex {
        tip = to_view(t * v.0 + q * p.0, t * v.1 + q * p.1);
    } else if let Some(at) = hidden {
        depth_at = Some(tip);
        tip = at;
    } else if elongation >= PROJECTION_ELONGATION {
        // A band's distal edge centre lies on the axis (a foreshortened pointed marker's apex
        // need not: its principal axis leans toward the cylinder's end).
        tip = to_view(along * v.0, along * v.1);
    }
    let depth_at = depth_at.unwrap_or(tip);
    let mut scores = [0u8; 2];
    for (&(dx, dy), &w) in dirs.iter().zip(&weights) {
        let side = usize::from(dx * v.0 + dy * v.1 < 0.0);
        scores[side] = scores[side].saturating_add(w);
    }
    let axis_deg = libm::atan2(v.1, v.0).to_degrees();
    Some(Detection {
        class,
        area: m.n.min(u64::from(u32::MAX)) as u32,
        bbox: [m.x_min, m.y_min, m.x_max, m.y_max],
        centroid: [s.cx as f32, s.cy as f32],
        tip: [tip.0 as f32, tip.1 as f32],
        depth_at: [depth_at.0 as f32, depth_at.1 as f32],
        axis_deg: axis_deg as f32,
        moments: [s.cxx as f32, s.cyy as f32, s.cxy as f32],
        length: (far + near + 1.0) as f32,
        elongation: elongation as f32,
        scores,
        tip_at_border,
    })
}
