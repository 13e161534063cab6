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

use nalgebra::{Matrix3, Vector3};

use super::corner::{CORNER_MAX_AHEAD, LineSums, OutlineSink, walk_outline};
use super::edge::edge_offset;
use super::label::LabeledRun;
use crate::image::Rgb8View;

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

/// A line in display coordinates: a point on it and its unit direction.
#[derive(Clone, Copy, Debug)]
struct Line {
    p: (f64, f64),
    d: (f64, f64),
}

impl Line {
    fn normal(&self) -> (f64, f64) {
        (-self.d.1, self.d.0)
    }

    /// `(along, across)` of a display point.
    fn local(&self, x: f64, y: f64) -> (f64, f64) {
        let (dx, dy) = (x - self.p.0, y - self.p.1);
        let n = self.normal();
        (dx * self.d.0 + dy * self.d.1, dx * n.0 + dy * n.1)
    }
}

/// A side candidate: its line, the count of outline points near it and their sums in the
/// line's own frame.
#[derive(Clone, Copy)]
struct Candidate {
    line: Line,
    sums: LineSums,
}

/// Sums the outline points within `tol` of each candidate's line.
struct Support<'c> {
    candidates: &'c mut [Candidate],
    a: f64,
    tol: f64,
}

impl OutlineSink for Support<'_> {
    fn range(&self, x0: u16, x1: u16, _y: u16) -> Option<(u16, u16)> {
        Some((x0, x1))
    }

    fn add(&mut self, x: f64, y: f64) {
        let (x, y) = (x * self.a, y);
        for c in self.candidates.iter_mut() {
            let (t, s) = c.line.local(x, y);
            if libm::fabs(s) < self.tol {
                c.sums.add(t, s);
            }
        }
    }
}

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

/// One chain of a monotone-chain convex hull over points coming in increasing `y`.
struct Chain {
    pts: heapless::Vec<(f64, f64), HULL_CAP>,
    /// Which way is out: -1 for the left chain (the rows' left ends), +1 for the right.
    outer: f64,
    overflow: bool,
}

impl Chain {
    fn new(outer: f64) -> Self {
        Self {
            pts: heapless::Vec::new(),
            outer,
            overflow: false,
        }
    }

    /// Adds a point; of two with the same `y` the outer one stays (they come in `y` order).
    fn push(&mut self, p: (f64, f64)) {
        if let Some(&last) = self.pts.last()
            && last.1 == p.1
        {
            if (p.0 - last.0) * self.outer <= 0.0 {
                return;
            }
            self.pts.pop();
        }
        while self.pts.len() >= 2 {
            let (Some(&o), Some(&m)) = (self.pts.get(self.pts.len() - 2), self.pts.last()) else {
                break;
            };
            let cross = (m.0 - o.0) * (p.1 - o.1) - (m.1 - o.1) * (p.0 - o.0);
            // The middle point must bulge outward (x right, y down).
            if cross * self.outer <= 0.0 {
                self.pts.pop();
            } else {
                break;
            }
        }
        self.overflow |= self.pts.push(p).is_err();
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

/// The two sides: the best supported hull edges along `v` on opposite sides, refitted.
fn sides<'a>(
    runs: impl Iterator<Item = &'a LabeledRun> + Clone,
    a: f64,
    v: (f64, f64),
    dims: (usize, usize),
) -> Option<[Line; 2]> {
    // The hull of the pixels' corners: each row's outer ends.
    let (mut left, mut right) = (Chain::new(-1.0), Chain::new(1.0));
    let mut ends: Option<(u16, u16, u16)> = None;
    let finish = |(y, x0, x1): (u16, u16, u16), left: &mut Chain, right: &mut Chain| {
        let (y, x0, x1) = (f64::from(y), f64::from(x0), f64::from(x1));
        for dy in [-0.5, 0.5] {
            left.push(((x0 - 0.5) * a, y + dy));
            right.push(((x1 + 0.5) * a, y + dy));
        }
    };
    for r in runs.clone() {
        ends = match ends {
            Some((y, x0, x1)) if y == r.y => Some((y, x0.min(r.x0), x1.max(r.x1))),
            Some(done) => {
                finish(done, &mut left, &mut right);
                Some((r.y, r.x0, r.x1))
            }
            None => Some((r.y, r.x0, r.x1)),
        };
    }
    finish(ends?, &mut left, &mut right);
    if left.overflow || right.overflow {
        return None;
    }
    // The hull's edges along the tip direction are the candidates.
    let mut candidates = heapless::Vec::<Candidate, CANDIDATE_CAP>::new();
    for chain in [&left, &right] {
        // A side blurred and coded is wavy: its hull is short edges at slightly different
        // angles, so a candidate is the chord over the edges that follow one within
        // [`MERGE_DEG`] of its direction.
        let pts = &chain.pts;
        let dir = |i: usize| -> Option<(f64, f64)> {
            let (p, q) = (pts.get(i)?, pts.get(i + 1)?);
            let (dx, dy) = (q.0 - p.0, q.1 - p.1);
            let len = libm::sqrt(dx * dx + dy * dy);
            (len > 1e-12).then(|| (dx / len, dy / len))
        };
        let merge_cos = libm::cos(MERGE_DEG.to_radians());
        let mut last_end = None;
        for i in 0..pts.len().saturating_sub(1) {
            let Some(d0) = dir(i) else {
                continue;
            };
            let mut j = i + 1;
            while let Some(dj) = dir(j) {
                if d0.0 * dj.0 + d0.1 * dj.1 < merge_cos {
                    break;
                }
                j += 1;
            }
            // A later start that ends where an earlier one did gives a part of its chord.
            if last_end == Some(j) {
                continue;
            }
            last_end = Some(j);
            let (Some(&p), Some(&q)) = (pts.get(i), pts.get(j)) else {
                continue;
            };
            let (dx, dy) = (q.0 - p.0, q.1 - p.1);
            let len = libm::sqrt(dx * dx + dy * dy);
            if len < MIN_CHORD {
                continue;
            }
            // Both chains run down the rows; the right one's lines are turned so that every
            // line's normal points out of the hull.
            let d = (dx / len * -chain.outer, dy / len * -chain.outer);
            if libm::fabs(d.0 * v.0 + d.1 * v.1) < MIN_SIDE_ALONG {
                continue;
            }
            candidates
                .push(Candidate {
                    line: Line { p, d },
                    sums: LineSums::default(),
                })
                .ok()?;
        }
    }
    let mut support = Support {
        candidates: &mut candidates,
        a,
        tol: SIDE_TOLERANCE,
    };
    walk_outline(runs.clone(), dims, &mut support);
    let count = |c: &Candidate| c.sums.n;
    let first = *candidates
        .iter()
        .max_by(|x, y| count(x).total_cmp(&count(y)))?;
    let n1 = first.line.normal();
    let second = *candidates
        .iter()
        .filter(|c| {
            let n2 = c.line.normal();
            let d = first.line.d.0 * c.line.d.0 + first.line.d.1 * c.line.d.1;
            // Outward normals opposed: the other side of the instrument.
            n1.0 * n2.0 + n1.1 * n2.1 < -MIN_SIDES_COS && libm::fabs(d) >= MIN_SIDES_COS
        })
        .max_by(|x, y| count(x).total_cmp(&count(y)))?;
    // The points near each line, summed in its frame.
    let near = |lines: [Line; 2]| {
        let mut pair = lines.map(|line| Candidate {
            line,
            sums: LineSums::default(),
        });
        let mut support = Support {
            candidates: &mut pair,
            a,
            tol: REFIT_TOLERANCE,
        };
        walk_outline(runs.clone(), dims, &mut support);
        pair
    };
    let mut lines = [refit(&first)?, refit(&second)?];
    for _ in 0..REFITS {
        let pair = near(lines);
        for (line, c) in lines.iter_mut().zip(&pair) {
            if c.sums.n < MIN_SIDE_POINTS {
                return None;
            }
            *line = refit(c)?;
        }
    }
    // The last fit's own residual.
    let pair = near(lines);
    // The sides' width apart, across the first side, at the second's points.
    let (_, gap) = lines[0].local(lines[1].p.0, lines[1].p.1);
    if libm::fabs(gap) < MIN_WIDTH {
        return None;
    }
    for c in &pair {
        let (_, _, rms) = c.sums.fit()?;
        // Points spread evenly over a length L have a standard deviation of L / sqrt(12).
        let length = c.sums.t_spread()? * libm::sqrt(12.0);
        if c.sums.n < MIN_SIDE_POINTS
            || rms > MAX_SIDE_RMS * a
            || length < MIN_SIDE_LENGTH * libm::fabs(gap)
        {
            return None;
        }
    }
    Some(lines)
}

/// The outline points near two lines moved onto the image's colour edge ([`edge_offset`],
/// along each line's normal) and summed in each line's frame; in the second pass (`fits`
/// given) only those within [`EDGE_REFIT_TOLERANCE`] of the first pass's fit.
struct EdgeSupport<'r> {
    rgb: &'r Rgb8View<'r>,
    a: f64,
    lines: [Line; 2],
    fits: Option<[(f64, f64); 2]>,
    sums: [LineSums; 2],
}

impl OutlineSink for EdgeSupport<'_> {
    fn range(&self, x0: u16, x1: u16, _y: u16) -> Option<(u16, u16)> {
        Some((x0, x1))
    }

    fn add(&mut self, x: f64, y: f64) {
        let p = (x * self.a, y);
        for (i, (line, sums)) in self.lines.iter().zip(self.sums.iter_mut()).enumerate() {
            let (t, s) = line.local(p.0, p.1);
            if libm::fabs(s) >= REFIT_TOLERANCE {
                continue;
            }
            let Some(off) = edge_offset(self.rgb, self.a, p, line.normal(), f64::INFINITY) else {
                continue;
            };
            let s = s + off;
            if let Some((c, k)) = self.fits.and_then(|f| f.get(i).copied())
                && libm::fabs(s - c - k * t) / libm::sqrt(1.0 + k * k) > EDGE_REFIT_TOLERANCE
            {
                continue;
            }
            sums.add(t, s);
        }
    }
}

/// The two sides refitted to the image's colour edges: the outline points that the mask's fit used
/// (within [`REFIT_TOLERANCE`]), each moved along its side's normal onto the edge, fitted
/// twice (the second time without the points beyond [`EDGE_REFIT_TOLERANCE`]: a highlight,
/// a fleck); `None` where fewer than [`MIN_SIDE_POINTS`] show the edge or a fit's RMS
/// exceeds [`MAX_SIDE_RMS`] `a`.
fn colour_sides<'a>(
    runs: impl Iterator<Item = &'a LabeledRun> + Clone,
    dims: (usize, usize),
    rgb: &Rgb8View<'_>,
    a: f64,
    lines: [Line; 2],
) -> Option<[Line; 2]> {
    let mut first = EdgeSupport {
        rgb,
        a,
        lines,
        fits: None,
        sums: [LineSums::default(); 2],
    };
    walk_outline(runs.clone(), dims, &mut first);
    let mut fits = [(0.0, 0.0); 2];
    for (f, s) in fits.iter_mut().zip(&first.sums) {
        let (c, k, _) = s.fit()?;
        *f = (c, k);
    }
    let mut second = EdgeSupport {
        fits: Some(fits),
        sums: [LineSums::default(); 2],
        ..first
    };
    walk_outline(runs, dims, &mut second);
    let mut out = lines;
    for (line, sums) in out.iter_mut().zip(&second.sums) {
        let (_, _, rms) = sums.fit()?;
        if sums.n < MIN_SIDE_POINTS || rms > MAX_SIDE_RMS * a {
            return None;
        }
        *line = refit(&Candidate {
            line: *line,
            sums: *sums,
        })?;
    }
    Some(out)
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

/// The least-squares line through a candidate's points, in display coordinates.
fn refit(c: &Candidate) -> Option<Line> {
    let (s0, k, _) = c.sums.fit()?;
    let l = &c.line;
    let n = l.normal();
    // s = s0 + k t in the candidate's frame.
    let p = (l.p.0 + s0 * n.0, l.p.1 + s0 * n.1);
    let (dx, dy) = (l.d.0 + k * n.0, l.d.1 + k * n.1);
    let len = libm::sqrt(dx * dx + dy * dy);
    (len > 1e-12).then(|| Line {
        p,
        d: (dx / len, dy / len),
    })
}

/// The apex of the pointed end of the marker whose runs are `runs` (sorted by row), in view
/// pixels, where it lies inside the outline: `None` unless the outline has two straight
/// sides along the tip direction `v` (display units, unit length), the model puts the axis
/// within the cone's half-angle (plus [`HALF_ANGLE_MARGIN_DEG`]) of the line of sight, and
/// the apex lies behind the outline's extreme `far` along `v` (display units from the
/// centroid `c`, view px) and within the component's box `bbox`, each by at most
/// [`CORNER_MAX_AHEAD`] (the mask falls short of a marker's edge). With the `image` (`dims`
/// its size) the sides are refitted to its colour edges ([`edge_offset`]) where it shows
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

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use std::vec::Vec;

    /// The emulator's FHD side-by-side eye: 960 x 1080 view px of 2:1 pixels, 70 degrees.
    fn fhd_eye() -> EndOnModel {
        EndOnModel::for_view((960, 1080), 2.0, 70.0, (2.5, 3.5))
    }

    /// A marker `MARKER_MM` long (its cone included) on an endless shaft, apex `apex`, axis
    /// `toward_shaft` (unit, from the apex back along the shaft): the view's marker pixels,
    /// ray-cast as the emulator does (the first surface a pixel's ray meets, shaft or marker).
    const MARKER_MM: f64 = 10.0;

    /// How far along the instrument from the apex the ray through view pixel `(x, y)` first
    /// meets it (`None`: it misses).
    fn surface(m: &EndOnModel, apex: Vector3<f64>, u: Vector3<f64>, x: f64, y: f64) -> Option<f64> {
        let (r, cone) = (f64::from(m.radius_mm), f64::from(m.cone_mm));
        let k = (cone / libm::sqrt(cone * cone + r * r)).powi(2);
        let d = Vector3::new(
            (x - f64::from(m.principal[0])) / f64::from(m.focal[0]),
            (y - f64::from(m.principal[1])) / f64::from(m.focal[1]),
            1.0,
        );
        let mut best: Option<(f64, f64)> = None; // (t, s along u from the apex)
        // The cylinder beyond the cone: |(p - apex) x u| = r, s >= cone.
        let w = -apex;
        let (du, wu) = (d.dot(&u), w.dot(&u));
        let qa = d.dot(&d) - du * du;
        let qb = d.dot(&w) - du * wu;
        let qc = w.dot(&w) - wu * wu - r * r;
        let disc = qb * qb - qa * qc;
        if qa > 1e-12 && disc >= 0.0 {
            let t = (-qb - libm::sqrt(disc)) / qa;
            let s = wu + t * du;
            if t > 0.0 && s >= cone {
                best = Some((t, s));
            }
        }
        // The cone: apex at `apex`, opening along u.
        let qa = du * du - k * d.dot(&d);
        let qb = du * wu - k * d.dot(&w);
        let qc = wu * wu - k * w.dot(&w);
        let disc = qb * qb - qa * qc;
        if libm::fabs(qa) > 1e-12 && disc >= 0.0 {
            for t in [(-qb - libm::sqrt(disc)) / qa, (-qb + libm::sqrt(disc)) / qa] {
                let s = wu + t * du;
                if t > 0.0 && (0.0..=cone).contains(&s) && best.is_none_or(|b| t < b.0) {
                    best = Some((t, s));
                }
            }
        }
        best.map(|(_, s)| s)
    }

    fn render(m: &EndOnModel, apex: Vector3<f64>, toward_shaft: Vector3<f64>) -> Vec<LabeledRun> {
        let u = toward_shaft.normalize();
        runs_where(|x, y| {
            surface(m, apex, u, f64::from(x), f64::from(y)).is_some_and(|s| s <= MARKER_MM)
        })
    }

    /// The runs, one component, of the pixels of a 960 x 1080 eye where `hit` holds.
    fn runs_where(hit: impl Fn(u16, u16) -> bool) -> Vec<LabeledRun> {
        let mut runs = Vec::new();
        for y in 0..1080u16 {
            let mut open: Option<u16> = None;
            for x in 0..=960u16 {
                let hit = x < 960 && hit(x, y);
                match (hit, open) {
                    (true, None) => open = Some(x),
                    (false, Some(x0)) => {
                        runs.push(LabeledRun {
                            y,
                            x0,
                            x1: x - 1,
                            component: 1,
                        });
                        open = None;
                    }
                    _ => {}
                }
            }
        }
        runs
    }

    /// The colour the ray through view point `(x, y)` sees: a green marker on 30 mm of dark
    /// shaft over reddish tissue.
    fn colour_at(m: &EndOnModel, apex: Vector3<f64>, u: Vector3<f64>, x: f64, y: f64) -> [u8; 3] {
        match surface(m, apex, u, x, y) {
            Some(s) if s <= MARKER_MM => [40, 200, 90],
            // 30 mm of shaft: an endless one would fill the view near the lens.
            Some(s) if s <= MARKER_MM + 30.0 => [60, 60, 65],
            _ => [190, 90, 80],
        }
    }

    /// The view as RGB, edges sharp (one ray a pixel).
    fn render_rgb(m: &EndOnModel, apex: Vector3<f64>, toward_shaft: Vector3<f64>) -> Vec<u8> {
        let u = toward_shaft.normalize();
        let mut rgb = Vec::with_capacity(960 * 1080 * 3);
        for y in 0..1080u16 {
            for x in 0..960u16 {
                rgb.extend_from_slice(&colour_at(m, apex, u, f64::from(x), f64::from(y)));
            }
        }
        rgb
    }

    /// [`render_rgb`] with the edges' pixels the mean of 4 x 4 rays over their area, as a
    /// camera integrates them.
    fn render_rgb_soft(m: &EndOnModel, apex: Vector3<f64>, toward_shaft: Vector3<f64>) -> Vec<u8> {
        let u = toward_shaft.normalize();
        let sharp = render_rgb(m, apex, toward_shaft);
        let mut rgb = sharp.clone();
        let at = |x: usize, y: usize| &sharp[3 * (y * 960 + x)..3 * (y * 960 + x) + 3];
        for y in 1..1079 {
            for x in 1..959 {
                let c = at(x, y);
                if [(x - 1, y), (x + 1, y), (x, y - 1), (x, y + 1)]
                    .iter()
                    .all(|&(i, j)| at(i, j) == c)
                {
                    continue;
                }
                let mut sum = [0.0f64; 3];
                for sy in 0..4 {
                    for sx in 0..4 {
                        let (px, py) = (
                            x as f64 - 0.5 + (f64::from(sx) + 0.5) / 4.0,
                            y as f64 - 0.5 + (f64::from(sy) + 0.5) / 4.0,
                        );
                        let c = colour_at(m, apex, u, px, py);
                        for (s, v) in sum.iter_mut().zip(c) {
                            *s += f64::from(v) / 16.0;
                        }
                    }
                }
                for (k, v) in sum.into_iter().enumerate() {
                    rgb[3 * (y * 960 + x) + k] = v.round() as u8;
                }
            }
        }
        rgb
    }

    #[test]
    fn the_tracker_puts_the_tip_on_the_hidden_apex_and_measures_depth_at_the_outline() {
        use crate::track::{PixelAspect, TrackConfig, TrackScratch, Tracker};
        let m = fhd_eye();
        let apex = Vector3::new(-14.0, -8.0, 48.0);
        // 28 degrees off the line of sight, pointing away: the apex 9 px inside the outline.
        let toward_shaft = away(apex, 28.0);
        let rgb = render_rgb(&m, apex, toward_shaft);
        let view = Rgb8View::packed(&rgb, 960, 1080).expect("view");
        let want = truth(&m, apex);
        let mut scratch = std::boxed::Box::new(TrackScratch::new());
        let mut track = |end_on: Option<EndOnModel>| {
            let cfg = TrackConfig {
                end_on,
                ..TrackConfig::default()
            };
            let mut tracker = Tracker::new(cfg).expect("tracker");
            let out = tracker
                .process(&view, PixelAspect::SIDE_BY_SIDE, &mut scratch)
                .expect("tracked");
            *out.detections().first().expect("a detection")
        };
        let (with, without) = (track(Some(m)), track(None));
        let off = |p: [f32; 2]| libm::hypot(f64::from(p[0]) - want.0, f64::from(p[1]) - want.1);
        assert!(off(with.tip) < 2.0, "tip {:?}, apex {want:?}", with.tip);
        // Without the model the tip is the outline's extreme, well off the apex.
        assert!(
            off(without.tip) > 5.0,
            "tip {:?}, apex {want:?}",
            without.tip
        );
        assert_eq!(without.depth_at, without.tip);
        // The depth is measured where the marker's end shows, not at the hidden apex.
        assert_eq!(with.depth_at, without.tip);
    }

    /// The model's apex for a rendered marker, the tip direction from the projected axis.
    fn placed(
        m: &EndOnModel,
        apex: Vector3<f64>,
        toward_shaft: Vector3<f64>,
    ) -> Option<(f64, f64)> {
        let runs = render(m, apex, toward_shaft);
        hidden_apex_for(&runs, m, apex, toward_shaft, m)
    }

    /// [`hidden_apex`] with `model` over `runs` rendered through `camera`.
    fn hidden_apex_for(
        runs: &[LabeledRun],
        model: &EndOnModel,
        apex: Vector3<f64>,
        toward_shaft: Vector3<f64>,
        camera: &EndOnModel,
    ) -> Option<(f64, f64)> {
        hidden_apex_in(runs, None, model, apex, toward_shaft, camera)
    }

    /// [`hidden_apex_for`], with the image the runs came from.
    fn hidden_apex_in(
        runs: &[LabeledRun],
        image: Option<&Rgb8View<'_>>,
        model: &EndOnModel,
        apex: Vector3<f64>,
        toward_shaft: Vector3<f64>,
        camera: &EndOnModel,
    ) -> Option<(f64, f64)> {
        let m = camera;
        let a = 2.0;
        let (mut n, mut sx, mut sy) = (0.0, 0.0, 0.0);
        let mut bbox = [u16::MAX, u16::MAX, 0, 0];
        for r in runs {
            let k = f64::from(r.x1 - r.x0 + 1);
            n += k;
            sx += k * 0.5 * (f64::from(r.x0) + f64::from(r.x1));
            sy += k * f64::from(r.y);
            bbox = [
                bbox[0].min(r.x0),
                bbox[1].min(r.y),
                bbox[2].max(r.x1),
                bbox[3].max(r.y),
            ];
        }
        let c = (sx / n, sy / n);
        let k = Intrinsics {
            fx: f64::from(m.focal[0]),
            fy: f64::from(m.focal[1]),
            cx: f64::from(m.principal[0]),
            cy: f64::from(m.principal[1]),
            a,
        };
        let (p, q) = (
            project(&k, &(apex + toward_shaft.normalize() * 5.0))?,
            project(&k, &apex)?,
        );
        let len = libm::sqrt((q.0 - p.0).powi(2) + (q.1 - p.1).powi(2));
        let v = ((q.0 - p.0) / len, (q.1 - p.1) / len);
        let far = runs
            .iter()
            .flat_map(|r| {
                [r.x0, r.x1].map(|x| (f64::from(x) - c.0) * a * v.0 + (f64::from(r.y) - c.1) * v.1)
            })
            .fold(f64::NEG_INFINITY, f64::max);
        hidden_apex(
            runs.iter(),
            c,
            a,
            v,
            (far, bbox),
            model,
            ((960, 1080), image),
        )
    }

    fn truth(m: &EndOnModel, apex: Vector3<f64>) -> (f64, f64) {
        (
            f64::from(m.principal[0]) + f64::from(m.focal[0]) * apex.x / apex.z,
            f64::from(m.principal[1]) + f64::from(m.focal[1]) * apex.y / apex.z,
        )
    }

    /// The shaft's direction `deg` degrees off the line of sight to `apex`, leaning along
    /// `side` (away from the lens when `away`).
    fn shaft(apex: Vector3<f64>, deg: f64, side: Vector3<f64>, away: bool) -> Vector3<f64> {
        let sight = apex.normalize();
        let along = if away { -sight } else { sight };
        let side = (side - sight * side.dot(&sight)).normalize();
        (along * libm::cos(deg.to_radians()) + side * libm::sin(deg.to_radians())).normalize()
    }

    /// [`shaft`] leaning right and up, away from the lens.
    fn away(apex: Vector3<f64>, deg: f64) -> Vector3<f64> {
        shaft(apex, deg, Vector3::new(0.8, -0.6, 0.0), true)
    }

    fn error(m: &EndOnModel, apex: Vector3<f64>, toward_shaft: Vector3<f64>) -> Option<f64> {
        let got = placed(m, apex, toward_shaft)?;
        let want = truth(m, apex);
        Some(libm::hypot(got.0 - want.0, got.1 - want.1))
    }

    #[test]
    fn markers_seen_nearly_end_on_have_their_apex_placed() {
        let m = fhd_eye();
        let side = Vector3::new(0.8, -0.6, 0.0);
        for (apex, deg, away) in [
            // Pointing away from the lens, the apex behind the rim (below 20 degrees the
            // shaft, nearer the lens, hides the marker's sides: no apex).
            (Vector3::new(-14.0, -8.0, 48.0), 20.0, true),
            (Vector3::new(6.0, 10.0, 60.0), 30.0, true),
            (Vector3::new(-10.0, 4.0, 50.0), 35.0, true),
            // Pointing at the lens, the apex in front of the rim, inside the cone's outline
            // (from 10 degrees; within 5 the outline leaves the axis's tilt open).
            (Vector3::new(-14.0, -8.0, 48.0), 10.0, false),
            (Vector3::new(-10.0, 4.0, 50.0), 20.0, false),
            (Vector3::new(6.0, 10.0, 60.0), 30.0, false),
        ] {
            let toward_shaft = shaft(apex, deg, side, away);
            let err = error(&m, apex, toward_shaft)
                .unwrap_or_else(|| panic!("no apex for {apex:?} at {deg} deg"));
            assert!(err < 2.0, "apex {apex:?} at {deg} deg: {err} px off");
        }
    }

    /// The runs of the pixels of `rgb` (960 x 1080) that the default green class takes.
    fn green_runs(rgb: &[u8]) -> Vec<LabeledRun> {
        let class = crate::track::ColorClass::GREEN_MARKER;
        runs_where(|x, y| {
            let i = 3 * (usize::from(y) * 960 + usize::from(x));
            crate::track::pixel_in_class(&class, rgb[i], rgb[i + 1], rgb[i + 2])
        })
    }

    #[test]
    fn sides_refitted_to_the_colour_edges_undo_a_codecs_chroma() {
        // The mask of 4:2:0 chroma is wavy along a side: lines fitted to it tilt, and the
        // apex moves with their tilt. Refitted to the colour's edges, they do not.
        let m = fhd_eye();
        let (mut mask_errors, mut edge_errors) = (Vec::new(), Vec::new());
        for (apex, deg) in [
            (Vector3::new(-14.0, -8.0, 48.0), 25.0),
            (Vector3::new(6.0, 10.0, 60.0), 30.0),
            (Vector3::new(-10.0, 4.0, 50.0), 22.0),
        ] {
            let toward_shaft = away(apex, deg);
            let mut rgb = render_rgb_soft(&m, apex, toward_shaft);
            autoscope_testkit::scene::chroma_420(&mut rgb, 960, 1080);
            let runs = green_runs(&rgb);
            let view = Rgb8View::packed(&rgb, 960, 1080).expect("view");
            let want = truth(&m, apex);
            let off = |p: (f64, f64)| libm::hypot(p.0 - want.0, p.1 - want.1);
            let mask = hidden_apex_in(&runs, None, &m, apex, toward_shaft, &m);
            let edges = hidden_apex_in(&runs, Some(&view), &m, apex, toward_shaft, &m);
            mask_errors.push(mask.map_or(f64::INFINITY, off));
            edge_errors.push(edges.map_or(f64::INFINITY, off));
        }
        // Measured: 1.62, 2.83 and 0.92 px from the mask, 0.50, 1.94 and 0.53 px from the
        // edges (0.16 to 0.90 px either way without the chroma's coding).
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        let worst = edge_errors.iter().copied().fold(0.0, f64::max);
        assert!(
            worst < 2.0 && mean(&edge_errors) < 1.2,
            "edges {edge_errors:?}"
        );
        assert!(
            mean(&mask_errors) > 1.5 * mean(&edge_errors),
            "mask {mask_errors:?}, edges {edge_errors:?}"
        );
    }

    #[test]
    fn an_apex_at_the_outline_past_the_half_angle_is_still_placed() {
        // Just past the cone's half-angle (35.5 degrees) the apex reaches the outline's
        // extreme, and the fitted apex may lie a little ahead of it: it is kept (with the
        // outline's extreme as the limit, the 38 degrees at 60 mm here was refused).
        let m = fhd_eye();
        let up = Vector3::new(0.0, -1.0, 0.0);
        for (apex, deg, side) in [
            (
                Vector3::new(-10.0, 4.0, 50.0),
                37.0,
                Vector3::new(0.8, -0.6, 0.0),
            ),
            (
                Vector3::new(6.0, 10.0, 60.0),
                38.0,
                Vector3::new(0.8, -0.6, 0.0),
            ),
            (Vector3::new(-10.0, 4.0, 50.0), 36.0, up),
            (Vector3::new(-10.0, 4.0, 50.0), 37.0, up),
            (Vector3::new(-10.0, 4.0, 50.0), 38.0, up),
            (Vector3::new(6.0, 10.0, 60.0), 36.0, up),
            (Vector3::new(6.0, 10.0, 60.0), 37.0, up),
            (Vector3::new(6.0, 10.0, 60.0), 39.0, up),
        ] {
            let toward_shaft = shaft(apex, deg, side, true);
            let err = error(&m, apex, toward_shaft)
                .unwrap_or_else(|| panic!("no apex for {apex:?} at {deg} deg"));
            // Measured: 0.35 to 1.13 px.
            assert!(err < 1.5, "apex {apex:?} at {deg} deg: {err} px off");
        }
    }

    #[test]
    fn a_long_arc_is_thinned_evenly() {
        let mut arc = Arc {
            a: 1.0,
            dir: (1.0, 0.0),
            from: 0.0,
            pts: heapless::Vec::new(),
            stride: 1,
            seen: 0,
        };
        for i in 0..2000 {
            arc.add(f64::from(i), 0.0);
        }
        // Every fourth point: the whole arc, not its first 512.
        assert_eq!(arc.pts.len(), 500);
        assert!(
            arc.pts
                .iter()
                .enumerate()
                .all(|(k, p)| p.0 == (4 * k) as f64)
        );
    }

    #[test]
    fn a_ragged_outline_still_gives_the_apex() {
        // The codec's chroma leaves a marker's edges ragged: every run's ends moved by a
        // pixel in or out, at random; the rim fitted to the whole distal arc averages that
        // out where its extreme alone does not.
        let m = fhd_eye();
        let mut worst: f64 = 0.0;
        for (apex, deg) in [
            (Vector3::new(-14.0, -8.0, 48.0), 25.0),
            (Vector3::new(6.0, 10.0, 60.0), 30.0),
            (Vector3::new(-10.0, 4.0, 50.0), 22.0),
        ] {
            let toward_shaft = away(apex, deg);
            let mut state = 0x853c_49e6_748f_ea9b_u64;
            let mut step = || {
                state = state
                    .wrapping_mul(6_364_136_223_846_793_005)
                    .wrapping_add(1);
                ((state >> 33) % 3) as i32 - 1
            };
            let runs: Vec<LabeledRun> = render(&m, apex, toward_shaft)
                .into_iter()
                .map(|r| {
                    let x0 = (i32::from(r.x0) + step()).clamp(0, 959) as u16;
                    let x1 = (i32::from(r.x1) + step()).clamp(i32::from(x0), 959) as u16;
                    LabeledRun { x0, x1, ..r }
                })
                .collect();
            let got = hidden_apex_for(&runs, &m, apex, toward_shaft, &m).expect("an apex");
            let want = truth(&m, apex);
            worst = worst.max(libm::hypot(got.0 - want.0, got.1 - want.1));
        }
        assert!(worst < 2.0, "{worst} px off");
    }

    #[test]
    fn a_marker_seen_from_the_side_is_left_to_the_corner_rule() {
        // 60 degrees off the line of sight the apex shows beyond the rim: not hidden.
        let m = fhd_eye();
        let apex = Vector3::new(-10.0, 4.0, 50.0);
        let toward_shaft = away(apex, 60.0);
        assert_eq!(placed(&m, apex, toward_shaft), None);
    }

    #[test]
    fn a_wrong_focal_length_moves_the_apex_and_an_invalid_model_gives_none() {
        let m = fhd_eye();
        let apex = Vector3::new(-14.0, -8.0, 48.0);
        let toward_shaft = away(apex, 25.0);
        let runs = render(&m, apex, toward_shaft);
        let base = placed(&m, apex, toward_shaft).expect("an apex");
        // The same outline read with a focal length 15 % long: the apex moves.
        let long = EndOnModel {
            focal: [m.focal[0] * 1.15, m.focal[1] * 1.15],
            ..m
        };
        let c = base;
        let moved = hidden_apex_for(&runs, &long, apex, toward_shaft, &m);
        assert!(
            moved.is_none_or(|p| libm::hypot(p.0 - c.0, p.1 - c.1) > 1.0),
            "{moved:?} against {c:?}"
        );
        // 10 % either way moves it by more than 2 px (docs/tracking.md quotes this).
        for f in [0.9, 1.1] {
            let off = EndOnModel {
                focal: [m.focal[0] * f, m.focal[1] * f],
                ..m
            };
            let moved = hidden_apex_for(&runs, &off, apex, toward_shaft, &m);
            assert!(
                moved.is_some_and(|p| libm::hypot(p.0 - c.0, p.1 - c.1) > 2.0),
                "focal x {f}: {moved:?} against {c:?}"
            );
        }
        let bad = EndOnModel {
            radius_mm: f32::NAN,
            ..m
        };
        assert_eq!(hidden_apex_for(&runs, &bad, apex, toward_shaft, &m), None);
    }

    #[test]
    fn a_marker_pointing_away_nearly_end_on_has_its_apex_placed() {
        let m = fhd_eye();
        // 48 mm away, left of centre, the shaft coming back toward the lens up and right at
        // 25 degrees from the line of sight.
        let apex = Vector3::new(-14.0, -8.0, 48.0);
        let sight = apex.normalize();
        let side = Vector3::new(0.8, -0.6, 0.0).normalize();
        let toward_shaft = (-sight * libm::cos(25f64.to_radians())
            + side * libm::sin(25f64.to_radians()))
        .normalize();
        let got = placed(&m, apex, toward_shaft).expect("placed");
        let want = truth(&m, apex);
        let err = libm::hypot(got.0 - want.0, got.1 - want.1);
        assert!(err < 1.0, "apex {got:?}, true {want:?}, {err} px off");
    }
}
