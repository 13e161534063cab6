//! The marker's two straight sides: hull edges with the most outline points along them,
//! refitted by least squares, then to the image's colour edges.

use super::*;
use crate::image::Rgb8View;
use crate::track::corner::{LineSums, OutlineSink, walk_outline};
use crate::track::edge::edge_offset;
use crate::track::label::LabeledRun;

/// A line in display coordinates: a point on it and its unit direction.
#[derive(Clone, Copy, Debug)]
pub(super) struct Line {
    pub(super) p: (f64, f64),
    pub(super) d: (f64, f64),
}

impl Line {
    /// The unit normal, the direction turned a quarter.
    pub(super) fn normal(&self) -> (f64, f64) {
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

/// The two sides: the best supported hull edges along `v` on opposite sides, refitted.
pub(super) fn sides<'a>(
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
pub(super) fn colour_sides<'a>(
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
