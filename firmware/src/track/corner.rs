//! The apex of a pointed marker end: where lines fitted to its two sides meet.
//!
//! The scope's blur, the codec and the colour threshold round a corner off, so the mask's
//! extreme lies short of the apex and the distal band's mean is pulled toward the steeper
//! side; the sides behind the rounded part still point at the apex. [`corner`] fits them and
//! tells a corner from a round end by fitting twice: a corner's apex does not move with the
//! depth fitted, a round end's moves ahead. `docs/tracking.md`, section 4, gives the rule.

use super::edge::{EDGE_SEARCH, edge_offset};
use super::label::LabeledRun;
use super::tip::ComponentRuns;
use crate::image::Rgb8View;

/// Fewest slices behind the skipped ones over which [`corner`] fits the sides.
pub const CORNER_MIN_SLICES: usize = 4;
/// Fewest outline points on each side of [`corner`]'s short fit.
pub const CORNER_MIN_POINTS: f64 = 5.0;
/// Slices nearest the extreme that [`corner`] leaves out (one pixel's footprint): the
/// image's blur rounds a corner there.
pub const CORNER_SKIP_SLICES: usize = 2;
/// Slices of [`corner`], each half a pixel's footprint along the tip direction deep.
pub const CORNER_SLICES: usize = 64;
/// Depth, in units of the component's width across the tip direction, of [`corner`]'s short
/// fit of the sides (at least [`CORNER_SKIP_SLICES`] + [`CORNER_MIN_SLICES`] slices).
pub const CORNER_SHORT: f64 = 0.08;
/// Largest distance along the tip direction between the apex of [`corner`]'s short fit and
/// that of a fit two or three times as deep, as a share of the difference of their depths.
/// Lines fitted to a circular end down to a depth `D` meet about `D / 2` ahead of it, so a
/// rounded end's apex moves ahead by half the added depth; a corner's stays put.
pub const CORNER_MAX_DRIFT: f64 = 0.2;
/// Largest RMS distance of the outline points from their side's line, in units of the pixel
/// aspect (a straight edge across pixels `a` wide leaves a staircase of about `a / sqrt(12)`;
/// the rest is the codec's and the sensor's noise).
pub const CORNER_MAX_RMS: f64 = 0.75;
/// Farthest the apex may lie ahead of the component's extreme pixel centre, display px: the
/// pixel's half footprint and the blur's rounding of the corner.
pub const CORNER_MAX_AHEAD: f64 = 4.0;
/// Farthest the apex may lie behind the distal band's mean where the outline points were
/// moved onto the image's colour edges, display px: a codec's chroma bleeds the mask past a
/// thin apex (a 2 x 2 block), so the colour edges can meet behind the mask's extreme.
pub const CORNER_MAX_BEHIND: f64 = 2.0;

/// Least-squares sums of points `(t, s)` for a line `s = c + k t`.
#[derive(Clone, Copy, Default)]
pub(super) struct LineSums {
    pub(super) n: f64,
    t: f64,
    s: f64,
    tt: f64,
    ts: f64,
    ss: f64,
}

impl LineSums {
    pub(super) fn add(&mut self, t: f64, s: f64) {
        self.n += 1.0;
        self.t += t;
        self.s += s;
        self.tt += t * t;
        self.ts += t * s;
        self.ss += s * s;
    }

    fn merge(&mut self, o: &Self) {
        self.n += o.n;
        self.t += o.t;
        self.s += o.s;
        self.tt += o.tt;
        self.ts += o.ts;
        self.ss += o.ss;
    }

    /// The standard deviation of the points' `t` (`None` without points).
    pub(super) fn t_spread(&self) -> Option<f64> {
        (self.n > 0.0).then(|| {
            let mean = self.t / self.n;
            libm::sqrt((self.tt / self.n - mean * mean).max(0.0))
        })
    }

    /// The line `(c, k)` and the RMS distance of the points from it, normal to the line.
    pub(super) fn fit(&self) -> Option<(f64, f64, f64)> {
        let det = self.n * self.tt - self.t * self.t;
        // Also refuses a NaN.
        if self.n < 3.0
            || det.partial_cmp(&(1e-9 * self.n * self.n)) != Some(core::cmp::Ordering::Greater)
        {
            return None;
        }
        let k = (self.n * self.ts - self.t * self.s) / det;
        let c = (self.s - k * self.t) / self.n;
        // The sum of (s - c - k t)², expanded.
        let rss = self.ss - 2.0 * c * self.s - 2.0 * k * self.ts
            + c * c * self.n
            + 2.0 * c * k * self.t
            + k * k * self.tt;
        let rms = libm::sqrt(rss.max(0.0) / self.n) / libm::sqrt(1.0 + k * k);
        Some((c, k, rms))
    }
}

/// One fit of [`corner`]: the apex `(t, s)`, the larger RMS residual of the two sides, and
/// the depth fitted back to.
#[derive(Clone, Copy, Debug)]
struct CornerFit {
    t: f64,
    s: f64,
    rms: f64,
    depth: f64,
}

/// Runs of one row that [`corner`] compares with the next rows.
pub const ROW_RUNS: usize = 8;

/// One row of a component: its first [`ROW_RUNS`] runs and its outermost ends.
struct Row {
    y: u16,
    runs: [(u16, u16); ROW_RUNS],
    n: usize,
    ends: (u16, u16),
}

impl Row {
    fn new(y: u16) -> Self {
        Self {
            y,
            runs: [(0, 0); ROW_RUNS],
            n: 0,
            ends: (u16::MAX, 0),
        }
    }

    fn push(&mut self, x0: u16, x1: u16) {
        if let Some(slot) = self.runs.get_mut(self.n) {
            *slot = (x0, x1);
            self.n += 1;
        }
        self.ends = (self.ends.0.min(x0), self.ends.1.max(x1));
    }

    fn runs(&self) -> &[(u16, u16)] {
        self.runs.get(..self.n).unwrap_or(&[])
    }

    /// The widths (px) of the runs at the row's left and right ends: of the runs kept, the
    /// one holding each end (one pixel where it was not kept).
    fn end_runs(&self) -> (f64, f64) {
        let width = |end: u16| {
            self.runs()
                .iter()
                .find(|&&(x0, x1)| x0 <= end && end <= x1)
                .map_or(1.0, |&(x0, x1)| f64::from(x1 - x0) + 1.0)
        };
        (width(self.ends.0), width(self.ends.1))
    }

    fn covers(&self, x: u16) -> bool {
        self.runs().iter().any(|&(x0, x1)| x0 <= x && x <= x1)
    }
}

/// What receives a component's outline points from [`walk_outline`].
pub(super) trait OutlineSink {
    /// The pixels of the run `x0..=x1` of row `y` whose top and bottom edges are wanted.
    fn range(&self, x0: u16, x1: u16, y: u16) -> Option<(u16, u16)>;
    /// An outline point at view coordinates `(x, y)`.
    fn add(&mut self, x: f64, y: f64);
    /// An outline point at view coordinates `(x, y)` on a pixel edge that `out` (a unit
    /// vector along a view axis) crosses out of the component, which extends `depth` view px
    /// behind it along `-out` (infinite where the walk does not know).
    fn add_edge(&mut self, x: f64, y: f64, _out: (f64, f64), _depth: f64) {
        self.add(x, y);
    }
}

/// The edges of `row`'s pixels toward the row `dy` (-0.5 above, 0.5 below) that `other`,
/// that row, does not continue; none on the image border (`last_y` its last row).
fn edges<S: OutlineSink>(sink: &mut S, row: &Row, other: Option<&Row>, dy: f64, last_y: u16) {
    if (dy < 0.0 && row.y == 0) || (dy > 0.0 && row.y >= last_y) {
        return;
    }
    let y = f64::from(row.y) + dy;
    for &(x0, x1) in row.runs() {
        let Some((lo, hi)) = sink.range(x0, x1, row.y) else {
            continue;
        };
        for x in lo..=hi {
            if !other.is_some_and(|o| o.covers(x)) {
                sink.add_edge(f64::from(x), y, (0.0, dy.signum()), f64::INFINITY);
            }
        }
    }
}

/// A finished row: its outer ends, its top edges against `prev` and `prev`'s bottom edges
/// against it.
fn outline_row<S: OutlineSink>(sink: &mut S, row: &Row, prev: Option<&Row>, last: (u16, u16)) {
    let above = prev.filter(|p| p.y.checked_add(1) == Some(row.y));
    edges(sink, row, above, -0.5, last.1);
    if let Some(p) = prev {
        let below = (p.y.checked_add(1) == Some(row.y)).then_some(row);
        edges(sink, p, below, 0.5, last.1);
    }
    let (x0, x1) = row.ends;
    if row.y > 0 && row.y < last.1 {
        // The row's first run from its left end, its last from its right end.
        let (left, right) = row.end_runs();
        if x0 > 0 {
            sink.add_edge(f64::from(x0) - 0.5, f64::from(row.y), (-1.0, 0.0), left);
        }
        if x1 < last.0 {
            sink.add_edge(f64::from(x1) + 0.5, f64::from(row.y), (1.0, 0.0), right);
        }
    }
}

/// Gives `sink` the outline points of the component whose runs (sorted by row) are `runs`:
/// the midpoints of the edges between its pixels and the others, each row's outer ends and
/// the runs' top and bottom edges where the next row does not continue them, none on the
/// border of an image `width` x `height`. One pass over the runs, with at most
/// [`ROW_RUNS`] comparisons for each pixel of the ranges the sink asks for.
pub(super) fn walk_outline<'a, S: OutlineSink>(
    runs: impl Iterator<Item = &'a LabeledRun>,
    (width, height): (usize, usize),
    sink: &mut S,
) {
    let last = (
        width.saturating_sub(1) as u16,
        height.saturating_sub(1) as u16,
    );
    // Runs come by row; each row is finished when the next one starts (its bottom edges
    // need the row below).
    let (mut prev, mut cur): (Option<Row>, Option<Row>) = (None, None);
    for r in runs {
        match cur.as_mut() {
            Some(row) if row.y == r.y => row.push(r.x0, r.x1),
            _ => {
                if let Some(done) = cur.take() {
                    outline_row(sink, &done, prev.as_ref(), last);
                    prev = Some(done);
                }
                let mut row = Row::new(r.y);
                row.push(r.x0, r.x1);
                cur = Some(row);
            }
        }
    }
    if let Some(done) = cur {
        outline_row(sink, &done, prev.as_ref(), last);
        edges(sink, &done, None, 0.5, last.1);
    }
}

/// The outline points of [`corner`], summed by slice and side.
struct Outline<'r> {
    image: &'r Rgb8View<'r>,
    /// The component's runs, for its depth behind a top or bottom edge.
    runs: ComponentRuns<'r>,
    sides: [[LineSums; 2]; CORNER_SLICES],
    cx: f64,
    cy: f64,
    a: f64,
    v: (f64, f64),
    far: f64,
    s_mid: f64,
    slice: f64,
    /// The farthest point moved onto the colour edge, along `v`.
    reach: f64,
    /// Whether any point was moved onto the colour edge.
    moved: bool,
}

/// Rows [`Outline::column_depth`] looks through.
const DEPTH_ROWS: u16 = 8;

impl Outline<'_> {
    /// How many rows from row `y` on, going down (`down`) or up, the component covers
    /// column `x` without a gap, up to [`DEPTH_ROWS`]: the runs of those rows alone.
    fn column_depth(&self, x: u16, y: u16, down: bool) -> f64 {
        let rows = if down {
            (y, y.saturating_add(DEPTH_ROWS - 1))
        } else {
            (y.saturating_sub(DEPTH_ROWS - 1), y)
        };
        let mut covered = 0u16;
        for r in self.runs.in_rows(rows).iter() {
            let d = if down {
                r.y.checked_sub(y)
            } else {
                y.checked_sub(r.y)
            };
            if let Some(d) = d.filter(|&d| d < DEPTH_ROWS)
                && r.x0 <= x
                && x <= r.x1
            {
                covered |= 1 << d;
            }
        }
        f64::from(covered.trailing_ones())
    }
}

impl OutlineSink for Outline<'_> {
    fn range(&self, x0: u16, x1: u16, y: u16) -> Option<(u16, u16)> {
        let t_min = self.far - CORNER_SLICES as f64 * self.slice;
        x_range_beyond(x0, x1, y, (self.cx, self.cy), self.a, self.v, t_min)
    }

    fn add(&mut self, x: f64, y: f64) {
        let (dx, dy) = ((x - self.cx) * self.a, y - self.cy);
        let t = dx * self.v.0 + dy * self.v.1;
        let across = dy * self.v.0 - dx * self.v.1;
        let k = (self.far - t) / self.slice;
        if (0.0..CORNER_SLICES as f64).contains(&k) {
            self.sides[k as usize][usize::from(across > self.s_mid)].add(t, across);
        }
    }

    fn add_edge(&mut self, x: f64, y: f64, out: (f64, f64), depth: f64) {
        // Only the points the fit may use: the slices, and a search's reach beyond them.
        let t = (x - self.cx) * self.a * self.v.0 + (y - self.cy) * self.v.1;
        let k = (self.far - t) / self.slice;
        let reach = EDGE_SEARCH / self.slice;
        if !(-reach..CORNER_SLICES as f64 + reach).contains(&k) {
            return self.add(x, y);
        }
        // The component's extent behind the point: a row end's run, else the column below
        // or above the edge.
        let depth = if out.1 == 0.0 {
            depth
        } else {
            self.column_depth(x as u16, (y - 0.5 * out.1) as u16, out.1 < 0.0)
        };
        // Display px inward: half that extent, so that the marker's colour is read inside
        // it, not beyond its other side.
        let inward = 0.5 * depth * (self.a * libm::fabs(out.0) + libm::fabs(out.1));
        match edge_offset(self.image, self.a, (x * self.a, y), out, inward) {
            Some(s) => {
                let (mx, my) = (x + s * out.0 / self.a, y + s * out.1);
                self.moved = true;
                self.reach = self
                    .reach
                    .max((mx - self.cx) * self.a * self.v.0 + (my - self.cy) * self.v.1);
                self.add(mx, my);
            }
            None => self.add(x, y),
        }
    }
}

/// The pixels `x0..=x1` of row `y` whose projection onto `v` (display units relative to the
/// centroid `c`) is at least `t_min`.
pub(super) fn x_range_beyond(
    x0: u16,
    x1: u16,
    y: u16,
    c: (f64, f64),
    a: f64,
    v: (f64, f64),
    t_min: f64,
) -> Option<(u16, u16)> {
    let slope = a * v.0;
    let base = (f64::from(y) - c.1) * v.1 - c.0 * slope;
    let (x0f, x1f) = (f64::from(x0), f64::from(x1));
    // proj(x) = base + slope x >= t_min.
    let (lo, hi) = if libm::fabs(slope) < 1e-9 {
        if base >= t_min {
            (x0f, x1f)
        } else {
            return None;
        }
    } else if slope > 0.0 {
        (x0f.max(libm::ceil((t_min - base) / slope - 1e-9)), x1f)
    } else {
        (x0f, x1f.min(libm::floor((t_min - base) / slope + 1e-9)))
    };
    (lo <= hi).then_some((lo as u16, hi as u16))
}

/// The apex of a pointed end, `(t, s)` along and across the tip direction `v` (display units
/// relative to the centroid `(cx, cy)`, view px): where lines fitted to the component's two
/// sides meet.
///
/// The outline points are the midpoints of the edges between the component's pixels and the
/// others: each row's outer ends, and the runs' top and bottom edges where the next row does
/// not continue them. Those within [`CORNER_SLICES`] slices behind the extreme `far` (each
/// half a pixel's footprint along `v` deep) are split into the two sides by their position
/// across `v` against `s_mid`. The sides are fitted behind the [`CORNER_SKIP_SLICES`]
/// nearest the extreme, where the image's blur rounds the corner, down to [`CORNER_SHORT`]
/// times the component's width `width` (deeper if a side has fewer than
/// [`CORNER_MIN_POINTS`]), and again three or two times as deep. It is a corner when a deeper
/// fit puts the apex where the short one does (within [`CORNER_MAX_DRIFT`]), its sides are
/// straight (within [`CORNER_MAX_RMS`]), and the apex lies at or beyond `t_min` (less
/// [`CORNER_MAX_BEHIND`] where points were moved onto the colour edge) and at most
/// [`CORNER_MAX_AHEAD`] beyond `far` (or the farthest point moved onto the colour edge);
/// `None` for a rounded or flat end, or sides that do not converge. Each outline point
/// within the slices is first moved along its pixel edge's normal onto the
/// image's colour edge ([`edge_offset`], the marker's colour read at most half the
/// component's extent behind the point): a codec's 4:2:0 chroma leaves the mask's sides wavy
/// and a thin apex short. Points on the image border are left out. The work is one pass over
/// the runs, with at most [`ROW_RUNS`] comparisons for each pixel within the slices, and for
/// each top or bottom edge point within them the runs of 8 rows (found by bisection) and 19
/// colour samples.
pub(super) fn corner<'a>(
    runs: ComponentRuns<'a>,
    (cx, cy): (f64, f64),
    a: f64,
    v: (f64, f64),
    (far, s_mid, width, t_min): (f64, f64, f64, f64),
    image: &Rgb8View<'_>,
) -> Option<(f64, f64)> {
    let slice = 0.5 * (a * libm::fabs(v.0) + libm::fabs(v.1));
    let mut outline = Outline {
        image,
        runs,
        sides: [[LineSums::default(); 2]; CORNER_SLICES],
        cx,
        cy,
        a,
        v,
        far,
        s_mid,
        slice,
        reach: f64::NEG_INFINITY,
        moved: false,
    };
    walk_outline(runs.iter(), (image.width(), image.height()), &mut outline);
    let sides = outline.sides;
    // Beyond the mask's extreme where the colour edges reach farther (a codec's chroma
    // shortens a thin apex's mask).
    let far = far.max(outline.reach);
    let behind = if outline.moved {
        CORNER_MAX_BEHIND
    } else {
        0.0
    };
    let fit_to = |depth: f64| -> Option<CornerFit> {
        let first = CORNER_SKIP_SLICES;
        let last = ((depth / slice) as usize).clamp(first + CORNER_MIN_SLICES, CORNER_SLICES);
        let mut acc = [LineSums::default(); 2];
        for pair in sides.get(first..last)? {
            acc[0].merge(&pair[0]);
            acc[1].merge(&pair[1]);
        }
        let (c_lo, k_lo, r_lo) = acc[0].fit()?;
        let (c_hi, k_hi, r_hi) = acc[1].fit()?;
        // The width, c_hi - c_lo + (k_hi - k_lo) t, must narrow toward the tip.
        let dk = k_hi - k_lo;
        if dk.partial_cmp(&-1e-6) != Some(core::cmp::Ordering::Less) {
            return None;
        }
        let t = (c_lo - c_hi) / dk;
        Some(CornerFit {
            t,
            s: c_lo + k_lo * t,
            rms: r_lo.max(r_hi),
            depth: last as f64 * slice,
        })
    };
    // Deep enough for [`CORNER_MIN_POINTS`] on each side (a side along the axis crosses few
    // rows).
    let mut counts = [0.0f64; 2];
    let enough = CORNER_SKIP_SLICES
        + sides.iter().skip(CORNER_SKIP_SLICES).position(|pair| {
            counts[0] += pair[0].n;
            counts[1] += pair[1].n;
            counts[0].min(counts[1]) >= CORNER_MIN_POINTS
        })?;
    let short = fit_to((CORNER_SHORT * width).max((enough + 1) as f64 * slice))?;
    // The deeper fit first: it has more points.
    [3.0, 2.0].into_iter().find_map(|m| {
        let deep = fit_to(m * short.depth)?;
        let agrees = deep.depth > short.depth
            && deep.t >= t_min - behind
            && deep.t <= far + CORNER_MAX_AHEAD
            && libm::fabs(deep.t - short.t) <= CORNER_MAX_DRIFT * (deep.depth - short.depth)
            && deep.rms <= CORNER_MAX_RMS * a;
        agrees.then_some((deep.t, deep.s))
    })
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use std::vec::Vec;

    /// A wedge pointing right, apex at view pixel (50, 30), sides of slope 1/2, on an 80 x 60
    /// image whose marker is `inside` and the rest `outside`.
    fn wedge(inside: [u8; 3], outside: [u8; 3]) -> (Vec<LabeledRun>, Vec<u8>) {
        let runs: Vec<LabeledRun> = (10u16..=50)
            .map(|y| LabeledRun {
                y,
                x0: 10,
                x1: 10 + 2 * (20 - y.abs_diff(30)),
                component: 1,
            })
            .collect();
        let mut rgb = Vec::new();
        for y in 0..60u16 {
            for x in 0..80u16 {
                let on = runs.iter().any(|r| r.y == y && r.x0 <= x && x <= r.x1);
                rgb.extend_from_slice(if on { &inside } else { &outside });
            }
        }
        (runs, rgb)
    }

    /// The corner of the wedge, `(along, across)` display px from the centroid, with the distal
    /// band's mean at `t_min` along.
    fn wedge_corner(runs: &[LabeledRun], rgb: &[u8], t_min: f64) -> Option<(f64, f64)> {
        let n: f64 = runs.iter().map(|r| f64::from(r.x1 - r.x0 + 1)).sum();
        let cx = runs
            .iter()
            .map(|r| (f64::from(r.x0) + f64::from(r.x1)) * 0.5 * f64::from(r.x1 - r.x0 + 1))
            .sum::<f64>()
            / n;
        let image = Rgb8View::packed(rgb, 80, 60).unwrap();
        let far = 50.0 - cx;
        corner(
            ComponentRuns::of(runs, &[1]),
            (cx, 30.0),
            1.0,
            (1.0, 0.0),
            (far, 0.0, 41.0, t_min),
            &image,
        )
    }

    #[test]
    fn the_apex_may_lie_behind_the_bands_mean_only_where_points_moved_onto_colour_edges() {
        // Marker and background 6 levels apart: the image shows no edge, no point moves.
        let (runs, flat) = wedge([120, 126, 120], [120, 120, 120]);
        let (t, s) = wedge_corner(&runs, &flat, f64::NEG_INFINITY).expect("a corner");
        assert!(s.abs() < 0.5, "apex {s} across");
        assert!(wedge_corner(&runs, &flat, t - 0.5).is_some());
        // The band's mean 1 px beyond the apex: refused from the mask's points alone.
        assert_eq!(wedge_corner(&runs, &flat, t + 1.0), None);
        // With the colours apart the points move onto the colour edges (here the mask's own
        // edges), and the apex may lie up to CORNER_MAX_BEHIND behind the band's mean.
        let (runs, sharp) = wedge([40, 200, 60], [200, 90, 90]);
        let (t_sharp, _) = wedge_corner(&runs, &sharp, f64::NEG_INFINITY).expect("a corner");
        assert!((t_sharp - t).abs() < 0.5, "{t_sharp} against {t}");
        assert!(wedge_corner(&runs, &sharp, t_sharp + 1.0).is_some());
        assert_eq!(
            wedge_corner(&runs, &sharp, t_sharp + CORNER_MAX_BEHIND + 0.5),
            None
        );
    }
}
