//! The apex of a pointed marker seen nearly along its axis, from the marker's known shape.
//!
//! Within the cone's half-angle of end-on, the apex of a pointed end lies inside the marker's
//! outline (behind the rim when the instrument points away, in front of it when it points at
//! the lens), where a colour silhouette does not show it: the outline's extreme is the rim,
//! up to 20 px from the apex at FHD. The marker is a cylinder of a known radius ending in a
//! cone of a known length, and the camera's intrinsics are known, so the outline fixes it:
//!
//! 1. The two straight sides of the outline are the cylinder's silhouette lines. Each is the
//!    image of a plane through the camera centre tangent to the cylinder, so the axis runs
//!    along the planes' intersection at the radius from both: the axis in 3-D, perspective
//!    included.
//! 2. The rim, the circle where the cone meets the cylinder, lies on that axis where its
//!    projection reaches as far along the axis's image as the outline does; it is then fitted
//!    to the whole distal arc of the outline.
//! 3. The apex lies the cone's length beyond the rim, and is projected.
//!
//! The sides are chords over runs of the convex hull's edges (a blurred side's hull is many
//! short edges), those that the most outline points lie along, refitted by least squares.
//! `docs/tracking.md`, section 4, gives when the tracker uses it.

mod sides;
#[cfg(test)]
mod tests;

use nalgebra::{Matrix3, Vector3};

use super::corner::{CORNER_MAX_AHEAD, OutlineSink, walk_outline};
use super::label::LabeledRun;
use crate::image::Rgb8View;
use sides::{Line, colour_sides, sides};

/// The marker's shape and the camera's intrinsics that [`hidden_apex`] needs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EndOnModel {
    /// Focal lengths `(fx, fy)` of the rectified view, view pixels (`fy = a fx` for a view of
    /// pixel aspect `a`).
    pub focal: [f32; 2],
    /// Principal point `(cx, cy)`, view pixels.
    pub principal: [f32; 2],
    /// Radius of the marked instrument (the marker's cylinder), mm.
    pub radius_mm: f32,
    /// Length of its pointed end (the cone from the rim to the apex), mm.
    pub cone_mm: f32,
}

impl EndOnModel {
    /// A camera of horizontal field of view `hfov_deg` over an eye `width` x `height` view
    /// pixels of pixel aspect `a`, principal point at the centre, and a marker of the given
    /// shape.
    pub fn for_view(
        (width, height): (usize, usize),
        a: f32,
        hfov_deg: f32,
        (radius_mm, cone_mm): (f32, f32),
    ) -> Self {
        let half = libm::tanf(0.5 * hfov_deg.to_radians());
        let fy = 0.5 * width as f32 * a / half;
        Self {
            focal: [fy / a, fy],
            principal: [(width as f32 - 1.0) * 0.5, (height as f32 - 1.0) * 0.5],
            radius_mm,
            cone_mm,
        }
    }

    /// Whether every field is finite and positive where it must be (the principal point may
    /// lie anywhere).
    pub fn is_valid(&self) -> bool {
        let positive = |v: f32| v.is_finite() && v > 0.0 && v <= 1.0e6;
        self.focal.iter().all(|&f| positive(f))
            && self.principal.iter().all(|p| p.is_finite())
            && positive(self.radius_mm)
            && positive(self.cone_mm)
    }
}

/// Most vertices of each of the hull's two chains (left and right ends of the rows).
pub const HULL_CAP: usize = 192;
/// Most candidate sides; a hull with more gives no apex.
pub const CANDIDATE_CAP: usize = 64;
/// Outline points within this distance of a line support it, display px.
pub const SIDE_TOLERANCE: f64 = 1.5;
/// Shortest chord that is a candidate side, display px.
pub const MIN_CHORD: f64 = 8.0;
/// Hull edges within this angle of a candidate side's first edge belong to it, degrees.
pub const MERGE_DEG: f64 = 12.0;
/// The same for the refits of the sides, display px.
pub const REFIT_TOLERANCE: f64 = 1.5;
/// Refits of each side over the points near its line.
pub const REFITS: usize = 2;
/// Fewest outline points on each side.
pub const MIN_SIDE_POINTS: f64 = 12.0;
/// Largest RMS distance of a side's points from its line, in units of the pixel aspect (as
/// [`super::corner::CORNER_MAX_RMS`]).
pub const MAX_SIDE_RMS: f64 = 0.75;
/// Narrowest marker the model is used on, display px between its sides: the sides' angles
/// set the apex, and fitted over the few pixels of a smaller marker they miss it by more than
/// the outline's extreme does (on the emulator's 640 x 480 and 320 x 240 eyes, where markers
/// are 20 to 50 px across, the rule cost tracking precision; docs/BENCHMARKS.md).
pub const MIN_WIDTH: f64 = 64.0;
/// Shortest side, in units of the distance between the sides: a marker seen within a few
/// degrees of end-on shows almost no side, and the outline then leaves its axis's tilt open.
pub const MIN_SIDE_LENGTH: f64 = 0.15;
/// Smallest cosine between a side and the tip direction: the sides run along the instrument
/// (the flat run of rows at an end seen at 2:1 pixels is not one).
pub const MIN_SIDE_ALONG: f64 = 0.6;
/// Smallest cosine between the two sides (perspective makes them converge, not cross).
pub const MIN_SIDES_COS: f64 = 0.7;
/// How far past the cone's half-angle from end-on the model is still used, degrees.
pub const HALF_ANGLE_MARGIN_DEG: f64 = 10.0;
/// Samples of the rim circle.
pub const RIM_SAMPLES: usize = 64;
/// Most outline points of the distal arc kept for the rim's fit (a longer arc is thinned
/// evenly).
pub const ARC_CAP: usize = 512;
/// The distal arc: the outline points beyond the rim centre's image by at least this share
/// of the way to the outline's extreme.
pub const ARC_FROM: f64 = 0.25;
/// Largest RMS distance of the distal arc's points from the fitted rim's image, in units of
/// the pixel aspect: the outline must be the marker's, seen as the model sees it.
pub const MAX_ARC_RMS: f64 = 0.75;
/// Bisection steps of the rim's fit to the distal arc.
pub const ARC_STEPS: usize = 24;
/// Bisection steps for the rim's place on the axis.
pub const RIM_STEPS: usize = 48;
/// Farthest a side's colour-edge point may lie from the side's first fit to its edge to count
/// in the second, display px (a highlight or a fleck at the edge).
pub const EDGE_REFIT_TOLERANCE: f64 = 1.0;
/// The nearest a rim point may come to the camera, in units of the radius.
pub const NEAREST_RADII: f64 = 1.0;
/// The farthest the rim may lie, in units of the radius.
pub const FARTHEST_RADII: f64 = 2000.0;

/// The outline points at the distal end: those whose projection onto `dir` is at least `from`
/// (display units), up to [`ARC_CAP`].
struct Arc {
    a: f64,
    dir: (f64, f64),
    from: f64,
    pts: heapless::Vec<(f64, f64), ARC_CAP>,
    /// Every `stride`-th arc point is kept; it doubles, and every other kept point goes,
    /// whenever the buffer fills.
    stride: usize,
    seen: usize,
}

impl OutlineSink for Arc {
    fn range(&self, x0: u16, x1: u16, _y: u16) -> Option<(u16, u16)> {
        Some((x0, x1))
    }

    fn add(&mut self, x: f64, y: f64) {
        let p = (x * self.a, y);
        if p.0 * self.dir.0 + p.1 * self.dir.1 < self.from {
            return;
        }
        let index = self.seen;
        self.seen += 1;
        if !index.is_multiple_of(self.stride) {
            return;
        }
        if self.pts.is_full() {
            let mut i = 0;
            self.pts.retain(|_| {
                i += 1;
                i % 2 == 1
            });
            self.stride *= 2;
            if !index.is_multiple_of(self.stride) {
                return;
            }
        }
        let _ = self.pts.push(p);
    }
}

/// The largest projection of the outline points onto a direction, display units.
struct Extreme {
    a: f64,
    dir: (f64, f64),
    max: f64,
}

impl OutlineSink for Extreme {
    fn range(&self, x0: u16, x1: u16, _y: u16) -> Option<(u16, u16)> {
        Some((x0, x1))
    }

    fn add(&mut self, x: f64, y: f64) {
        self.max = self.max.max(x * self.a * self.dir.0 + y * self.dir.1);
    }
}

/// Projects a camera-frame point to display coordinates (`None` at or behind the camera).
fn project(model: &Intrinsics, p: &Vector3<f64>) -> Option<(f64, f64)> {
    (p.z > 1e-9).then(|| {
        (
            model.a * (model.cx + model.fx * p.x / p.z),
            model.cy + model.fy * p.y / p.z,
        )
    })
}

/// The model's numbers in f64.
struct Intrinsics {
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
    a: f64,
}

/// The plane through the camera centre whose image is `line` (display coordinates), unit
/// normal.
fn plane(k: &Intrinsics, line: &Line) -> Option<Vector3<f64>> {
    let (nx, ny) = line.normal();
    let c0 = -(nx * line.p.0 + ny * line.p.1);
    // nx X + ny Y + c0 = 0 with X = a (cx + fx x'), Y = cy + fy y'.
    Vector3::new(k.a * nx * k.fx, ny * k.fy, k.a * nx * k.cx + ny * k.cy + c0).try_normalize(1e-12)
}

/// The mean and RMS signed distance (outside positive) of `pts` from the convex polygon
/// `poly` (display coordinates, in either turning order): the largest distance beyond its
/// edges' lines, exact inside it and near its edges.
fn signed_distances(poly: &[(f64, f64)], pts: &[(f64, f64)]) -> Option<(f64, f64)> {
    let n = poly.len() as f64;
    let (gx, gy) = poly
        .iter()
        .fold((0.0, 0.0), |acc, p| (acc.0 + p.0 / n, acc.1 + p.1 / n));
    // Each edge's line as an outward unit normal and offset, once.
    let mut lines = heapless::Vec::<(f64, f64, f64), RIM_SAMPLES>::new();
    for (i, &p) in poly.iter().enumerate() {
        let q = *poly.get((i + 1) % poly.len())?;
        let (dx, dy) = (q.0 - p.0, q.1 - p.1);
        let len = libm::sqrt(dx * dx + dy * dy);
        if len <= 1e-12 {
            continue;
        }
        let (mut nx, mut ny) = (dy / len, -dx / len);
        // Outward: away from the polygon's centre.
        if nx * (p.0 - gx) + ny * (p.1 - gy) < 0.0 {
            (nx, ny) = (-nx, -ny);
        }
        lines.push((nx, ny, nx * p.0 + ny * p.1)).ok()?;
    }
    let (mut sum, mut sq) = (0.0, 0.0);
    for &(x, y) in pts {
        let best = lines
            .iter()
            .map(|&(nx, ny, c)| nx * x + ny * y - c)
            .fold(f64::NEG_INFINITY, f64::max);
        sum += best;
        sq += best * best;
    }
    let m = pts.len() as f64;
    (m > 0.0 && !lines.is_empty()).then(|| (sum / m, libm::sqrt(sq / m)))
}

/// The root of `f` between `lo` and `hi` by `steps` bisections: `Some(None)` when `f` has
/// the same sign at both ends, `None` where `f` gives nothing.
fn bisect(
    (mut lo, mut hi): (f64, f64),
    steps: usize,
    f: impl Fn(f64) -> Option<f64>,
) -> Option<Option<f64>> {
    let f_lo = f(lo)?;
    if f_lo.signum() == f(hi)?.signum() {
        return Some(None);
    }
    for _ in 0..steps {
        let mid = 0.5 * (lo + hi);
        if f(mid)?.signum() == f_lo.signum() {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    Some(Some(0.5 * (lo + hi)))
}

/// The apex of the pointed end of the marker whose runs are `runs` (sorted by row), in view
/// pixels, where it lies inside the outline: `None` unless the outline has two straight
/// sides along the tip direction `v` (display units, unit length), the model puts the axis
/// within the cone's half-angle (plus [`HALF_ANGLE_MARGIN_DEG`]) of the line of sight, and
/// the apex lies behind the outline's extreme `far` along `v` (display units from the
/// centroid `c`, view px) and within the component's box `bbox`, each by at most
/// [`CORNER_MAX_AHEAD`] (the mask falls short of a marker's edge). With the `image` (`dims`
/// its size) the sides are refitted to its colour edges ([`edge_offset`](super::edge::edge_offset)) where it shows
/// both: the mask's edges are wavy under a codec's 4:2:0 chroma. The work is a few passes
/// over the runs and a bounded search (see the module's documentation).
pub(super) fn hidden_apex<'a>(
    runs: impl Iterator<Item = &'a LabeledRun> + Clone,
    c: (f64, f64),
    a: f64,
    v: (f64, f64),
    (far, bbox): (f64, [u16; 4]),
    model: &EndOnModel,
    (dims, image): ((usize, usize), Option<&Rgb8View<'_>>),
) -> Option<(f64, f64)> {
    if !model.is_valid() {
        return None;
    }
    let k = Intrinsics {
        fx: f64::from(model.focal[0]),
        fy: f64::from(model.focal[1]),
        cx: f64::from(model.principal[0]),
        cy: f64::from(model.principal[1]),
        a,
    };
    let (r, cone) = (f64::from(model.radius_mm), f64::from(model.cone_mm));
    let [l1, l2] = sides(runs.clone(), a, v, dims)?;
    // The colour's edges where the image shows both sides, else the mask's.
    let [l1, l2] = image
        .and_then(|rgb| colour_sides(runs.clone(), dims, rgb, a, [l1, l2]))
        .unwrap_or([l1, l2]);
    let (n1, n2) = (plane(&k, &l1)?, plane(&k, &l2)?);
    let u = n1.cross(&n2).try_normalize(1e-9)?;
    // The centroid's line of sight: the axis lies on its side of both planes.
    let ray = Vector3::new((c.0 - k.cx) / k.fx, (c.1 - k.cy) / k.fy, 1.0);
    let (s1, s2) = (n1.dot(&ray).signum(), n2.dot(&ray).signum());
    let m = Matrix3::from_rows(&[n1.transpose(), n2.transpose(), u.transpose()]);
    let p0 = m.try_inverse()? * Vector3::new(s1 * r, s2 * r, 0.0);
    // The axis's point nearest the centroid's line of sight.
    let (b, d, e) = (u.dot(&ray), u.dot(&p0), ray.dot(&p0));
    let rr = ray.dot(&ray);
    let denom = rr - b * b;
    if denom <= 1e-12 {
        return None;
    }
    let t_ref = (b * e - rr * d) / denom;
    let p_ref = p0 + u * t_ref;
    if p_ref.z < NEAREST_RADII * r {
        return None;
    }
    // Toward the tip along the axis: where its image moves along `v`.
    let (q0, q1) = (project(&k, &p_ref)?, project(&k, &(p_ref + u * (0.1 * r)))?);
    let u = if (q1.0 - q0.0) * v.0 + (q1.1 - q0.1) * v.1 >= 0.0 {
        u
    } else {
        -u
    };
    let q1 = project(&k, &(p_ref + u * (0.1 * r)))?;
    let (ax, ay) = (q1.0 - q0.0, q1.1 - q0.1);
    let alen = libm::sqrt(ax * ax + ay * ay);
    if alen <= 1e-12 {
        return None;
    }
    let adir = (ax / alen, ay / alen);
    let mut extreme = Extreme {
        a,
        dir: adir,
        max: f64::NEG_INFINITY,
    };
    walk_outline(runs.clone(), dims, &mut extreme);
    if !extreme.max.is_finite() {
        return None;
    }
    // The rim's circle, at `t` along the axis from `p_ref`.
    let e1 = u
        .cross(&Vector3::z())
        .try_normalize(1e-9)
        .or_else(|| u.cross(&Vector3::x()).try_normalize(1e-9))?;
    let e2 = u.cross(&e1);
    // The rim's points relative to its centre, once.
    let mut circle = [Vector3::zeros(); RIM_SAMPLES];
    for (i, p) in circle.iter_mut().enumerate() {
        let phi = 2.0 * core::f64::consts::PI * i as f64 / RIM_SAMPLES as f64;
        let (sn, cs) = libm::sincos(phi);
        *p = (e1 * cs + e2 * sn) * r;
    }
    // The rim's image at `t` along the axis from `p_ref` (`None` where a point of it comes
    // nearer the camera than the radius).
    let rim_image = |t: f64| -> Option<heapless::Vec<(f64, f64), RIM_SAMPLES>> {
        let centre = p_ref + u * t;
        let mut pts = heapless::Vec::new();
        for off in &circle {
            let p = centre + off;
            if p.z < NEAREST_RADII * r {
                return None;
            }
            pts.push(project(&k, &p)?).ok()?;
        }
        Some(pts)
    };
    let rim_reach = |t: f64| -> Option<f64> {
        let best = rim_image(t)?
            .iter()
            .map(|q| q.0 * adir.0 + q.1 * adir.1)
            .fold(f64::NEG_INFINITY, f64::max);
        Some(best - extreme.max)
    };
    // The range of `t` over which the rim stays in front of the camera and within reach.
    let (z_lo, z_hi) = (2.0 * NEAREST_RADII * r, FARTHEST_RADII * r);
    let (lo, hi) = if libm::fabs(u.z) < 1e-9 {
        (-FARTHEST_RADII * r, FARTHEST_RADII * r)
    } else {
        let (ta, tb) = ((z_lo - p_ref.z) / u.z, (z_hi - p_ref.z) / u.z);
        (ta.min(tb), ta.max(tb))
    };
    let t_reach = bisect((lo, hi), RIM_STEPS, rim_reach)??;
    // The rim's image fitted to the whole distal arc: the mean signed distance of the arc's
    // points from the rim's image is zero (the extreme alone is one noisy point).
    let centre = project(&k, &(p_ref + u * t_reach))?;
    let t_centre = centre.0 * adir.0 + centre.1 * adir.1;
    let mut arc = Arc {
        a,
        dir: adir,
        from: t_centre + ARC_FROM * (extreme.max - t_centre),
        pts: heapless::Vec::new(),
        stride: 1,
        seen: 0,
    };
    walk_outline(runs, dims, &mut arc);
    if (arc.pts.len() as f64) < MIN_SIDE_POINTS {
        return None;
    }
    let arc_fit = |t: f64| -> Option<(f64, f64)> {
        let poly = rim_image(t)?;
        let (mean, rms) = signed_distances(&poly, &arc.pts)?;
        Some((mean, rms))
    };
    let step = 0.5 * r;
    let bracket = (t_reach - step, t_reach + step);
    // No change of sign within half a radius: the extreme's place stands.
    let t_rim = bisect(bracket, ARC_STEPS, |t| Some(arc_fit(t)?.0))?.unwrap_or(t_reach);
    if arc_fit(t_rim)?.1 > MAX_ARC_RMS * a {
        return None;
    }
    let rim = p_ref + u * t_rim;
    let apex = rim + u * cone;
    // Hidden only within the cone's half-angle of end-on.
    let half = libm::atan2(r, cone).to_degrees();
    let sight = apex.try_normalize(1e-12)?;
    let off_axis = libm::acos(libm::fabs(u.dot(&sight)).min(1.0)).to_degrees();
    if off_axis > half + HALF_ANGLE_MARGIN_DEG {
        return None;
    }
    let (px, py) = project(&k, &apex)?;
    let (x, y) = (px / a, py);
    let along = (x - c.0) * a * v.0 + (y - c.1) * v.1;
    // The box of pixel centres, and the blur's and the threshold's short fall beyond it.
    let (mx, my) = (0.5 + CORNER_MAX_AHEAD / a, 0.5 + CORNER_MAX_AHEAD);
    let inside = x >= f64::from(bbox[0]) - mx
        && x <= f64::from(bbox[2]) + mx
        && y >= f64::from(bbox[1]) - my
        && y <= f64::from(bbox[3]) + my;
    (along <= far + CORNER_MAX_AHEAD && inside).then_some((x, y))
}
