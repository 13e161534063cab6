//! Connected components (8-connectivity) of a bit-packed mask, by runs with union-find.
//!
//! One raster pass: the runs of each row are extracted from the words (`trailing_zeros`), each
//! run is united with the runs of the previous row that touch it (overlap or diagonal contact:
//! `prev.x0 <= cur.x1 + 1 && cur.x0 <= prev.x1 + 1`), and its moments are added to the root of
//! its label; a union adds the moments of one root into the other. Only two rows of runs are
//! held, so memory is `O(width + labels)`. Capacities are fixed: at most [`MAX_LABELS`]
//! provisional labels and [`MAX_RUNS`] runs per frame. When either is exhausted, labelling stops
//! at that row and the condition is reported; the components found so far stay valid (those
//! touching the stop row are truncated).

use super::mask::BitMask;
use super::{MAX_LABELS, MAX_RUNS, MAX_WIDTH};

/// Most runs a row can hold (alternating pixels).
pub const MAX_RUNS_PER_ROW: usize = MAX_WIDTH.div_ceil(2);

/// Exact integer moments and bounding box of a set of pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Moments {
    /// Pixel count.
    pub n: u64,
    /// Sum of x.
    pub sx: u64,
    /// Sum of y.
    pub sy: u64,
    /// Sum of x².
    pub sxx: u64,
    /// Sum of y².
    pub syy: u64,
    /// Sum of x·y.
    pub sxy: u64,
    /// Smallest x.
    pub x_min: u16,
    /// Largest x.
    pub x_max: u16,
    /// Smallest y.
    pub y_min: u16,
    /// Largest y.
    pub y_max: u16,
}

/// Sum of k² for k in 0..=n.
const fn sum_sq(n: u64) -> u64 {
    n * (n + 1) * (2 * n + 1) / 6
}

impl Moments {
    /// The moments of the run `x0..=x1` on row `y`.
    pub fn of_run(y: u16, x0: u16, x1: u16) -> Self {
        let (a, b, yy) = (u64::from(x0), u64::from(x1), u64::from(y));
        let n = b - a + 1;
        let sx = ((a + b) * n) >> 1; // (a + b) n is even
        let sxx = sum_sq(b) - if a > 0 { sum_sq(a - 1) } else { 0 };
        Self {
            n,
            sx,
            sy: n * yy,
            sxx,
            syy: n * yy * yy,
            sxy: sx * yy,
            x_min: x0,
            x_max: x1,
            y_min: y,
            y_max: y,
        }
    }

    /// Adds the run `x0..=x1` on row `y` to a non-empty set.
    #[inline]
    pub fn add_run(&mut self, y: u16, x0: u16, x1: u16) {
        let r = Self::of_run(y, x0, x1);
        self.n += r.n;
        self.sx += r.sx;
        self.sy += r.sy;
        self.sxx += r.sxx;
        self.syy += r.syy;
        self.sxy += r.sxy;
        self.x_min = self.x_min.min(x0);
        self.x_max = self.x_max.max(x1);
        self.y_max = self.y_max.max(y);
    }

    /// Adds `o` into `self`.
    pub fn merge(&mut self, o: &Self) {
        if o.n == 0 {
            return;
        }
        if self.n == 0 {
            *self = *o;
            return;
        }
        self.n += o.n;
        self.sx += o.sx;
        self.sy += o.sy;
        self.sxx += o.sxx;
        self.syy += o.syy;
        self.sxy += o.sxy;
        self.x_min = self.x_min.min(o.x_min);
        self.x_max = self.x_max.max(o.x_max);
        self.y_min = self.y_min.min(o.y_min);
        self.y_max = self.y_max.max(o.y_max);
    }
}

#[derive(Debug, Clone, Copy, Default)]
struct Run {
    x0: u16,
    x1: u16,
    label: u32,
}

/// Why labelling stopped early.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LabelConditions {
    /// More than [`MAX_LABELS`] provisional labels were needed.
    pub labels_exhausted: bool,
    /// More than [`MAX_RUNS`] runs were found.
    pub runs_exhausted: bool,
    /// The row at which labelling stopped (rows from it on were not labelled).
    pub stopped_at_row: Option<u16>,
}

/// One run of a labelled mask: row `y`, columns `x0..=x1`, and its component.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LabeledRun {
    /// Row.
    pub y: u16,
    /// First column.
    pub x0: u16,
    /// Last column (inclusive).
    pub x1: u16,
    /// The component: the root label, as given by [`Labeler::components_labeled`].
    pub component: u16,
}

/// The labeller's state and output: provisional labels with union-find parents and moments.
pub struct Labeler {
    forest: Forest,
    /// Every run of the last labelling (the first `runs` are valid), with its provisional label
    /// until the end of [`Labeler::label`] and its root from then on.
    store: [LabeledRun; MAX_RUNS],
    /// Runs of the previous and the current row (`rows[cur]` is the current one).
    rows: [[Run; MAX_RUNS_PER_ROW]; 2],
    /// Runs found in the last frame.
    pub runs: usize,
    /// Conditions of the last frame.
    pub conditions: LabelConditions,
}

impl Default for Labeler {
    fn default() -> Self {
        Self::new()
    }
}

impl core::fmt::Debug for Labeler {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(
            f,
            "Labeler({} labels, {} runs)",
            self.forest.n_labels, self.runs
        )
    }
}

/// Union-find over provisional labels; moments live at the roots.
struct Forest {
    parent: [u32; MAX_LABELS],
    moments: [Moments; MAX_LABELS],
    n_labels: usize,
}

/// Extracts the runs of one mask row into `out`; returns the count (never more than
/// `out.len()`, which [`MAX_RUNS_PER_ROW`] always satisfies for a valid mask).
fn row_runs(words: &[u64], width: usize, out: &mut [Run]) -> usize {
    let mut n = 0;
    let mut open: Option<u16> = None;
    for (i, &w) in words.iter().enumerate() {
        let base = (i * 64) as u32;
        // Alternate: find the next 1 (start) when closed, the next 0 (end) when open.
        let mut pos = 0u32;
        while pos < 64 {
            if open.is_none() {
                let s = (w >> pos).trailing_zeros();
                if s >= 64 - pos {
                    break;
                }
                pos += s;
                open = Some((base + pos) as u16);
            } else {
                let e = ((!w) >> pos).trailing_zeros();
                if e >= 64 - pos {
                    break;
                }
                pos += e;
                if let (Some(x0), Some(slot)) = (open.take(), out.get_mut(n)) {
                    *slot = Run {
                        x0,
                        x1: (base + pos - 1) as u16,
                        label: 0,
                    };
                    n += 1;
                }
            }
        }
    }
    if let (Some(x0), Some(slot)) = (open, out.get_mut(n)) {
        *slot = Run {
            x0,
            x1: (width.max(1) - 1) as u16,
            label: 0,
        };
        n += 1;
    }
    n
}

/// Stores run `run` of row `y` at `at` (within capacity; [`Labeler::label`] checks the run
/// count before a row is labelled) and returns the next position.
fn keep_run(store: &mut [LabeledRun; MAX_RUNS], at: usize, y: usize, run: &Run) -> usize {
    if let Some(s) = store.get_mut(at) {
        *s = LabeledRun {
            y: y as u16,
            x0: run.x0,
            x1: run.x1,
            component: run.label as u16,
        };
    }
    at + 1
}

impl Forest {
    fn find(&mut self, mut l: u32) -> u32 {
        // Path halving; labels always point to smaller or equal indices, so this terminates.
        loop {
            let Some(&p) = self.parent.get(l as usize) else {
                return l;
            };
            if p == l {
                return l;
            }
            let gp = self.parent.get(p as usize).copied().unwrap_or(p);
            if let Some(slot) = self.parent.get_mut(l as usize) {
                *slot = gp;
            }
            l = gp;
        }
    }

    fn union(&mut self, a: u32, b: u32) -> u32 {
        let ra = self.find(a);
        let rb = self.find(b);
        if ra == rb {
            return ra;
        }
        let (keep, gone) = if ra < rb { (ra, rb) } else { (rb, ra) };
        if let Some(p) = self.parent.get_mut(gone as usize) {
            *p = keep;
        }
        let m = self.moments.get(gone as usize).copied().unwrap_or_default();
        if let Some(k) = self.moments.get_mut(keep as usize) {
            k.merge(&m);
        }
        if let Some(g) = self.moments.get_mut(gone as usize) {
            *g = Moments::default();
        }
        keep
    }
}

impl Labeler {
    /// A labeller with no labels.
    pub const fn new() -> Self {
        Self {
            forest: Forest {
                parent: [0; MAX_LABELS],
                moments: [Moments {
                    n: 0,
                    sx: 0,
                    sy: 0,
                    sxx: 0,
                    syy: 0,
                    sxy: 0,
                    x_min: 0,
                    x_max: 0,
                    y_min: 0,
                    y_max: 0,
                }; MAX_LABELS],
                n_labels: 0,
            },
            store: [LabeledRun {
                y: 0,
                x0: 0,
                x1: 0,
                component: 0,
            }; MAX_RUNS],
            rows: [[Run {
                x0: 0,
                x1: 0,
                label: 0,
            }; MAX_RUNS_PER_ROW]; 2],
            runs: 0,
            conditions: LabelConditions {
                labels_exhausted: false,
                runs_exhausted: false,
                stopped_at_row: None,
            },
        }
    }

    /// Labels `mask`; the components are then available from [`Labeler::components`], their
    /// runs from [`Labeler::labeled_runs`].
    pub fn label(&mut self, mask: &BitMask) {
        self.label_rows(mask);
        // Every label to its root: parents always point to smaller or equal indices, so one
        // ascending pass suffices.
        let n = self.forest.n_labels.min(MAX_LABELS);
        for l in 0..n {
            let p = self.forest.parent[l] as usize;
            if p < l {
                self.forest.parent[l] = self.forest.parent[p];
            }
        }
        let n_runs = self.runs.min(MAX_RUNS);
        for r in &mut self.store[..n_runs] {
            r.component = self
                .forest
                .parent
                .get(usize::from(r.component))
                .map_or(r.component, |&p| p as u16);
        }
    }

    fn label_rows(&mut self, mask: &BitMask) {
        self.forest.n_labels = 0;
        self.runs = 0;
        self.conditions = LabelConditions::default();
        let mut n_prev = 0usize;
        let mut c = 0usize;
        for y in 0..mask.height() {
            let Some(words) = mask.row(y) else { break };
            let [r0, r1] = &mut self.rows;
            let (cur, prev) = if c == 0 { (r0, r1) } else { (r1, r0) };
            let n_cur = row_runs(words, mask.width(), cur);
            if self.runs + n_cur > MAX_RUNS {
                self.conditions.runs_exhausted = true;
                self.conditions.stopped_at_row = Some(y as u16);
                break;
            }
            let mut stored = self.runs;
            self.runs += n_cur;
            let prev = &prev[..n_prev.min(MAX_RUNS_PER_ROW)];
            let cur = &mut cur[..n_cur.min(MAX_RUNS_PER_ROW)];
            let mut j = 0usize; // first previous run that may still touch
            for run in cur.iter_mut() {
                let (x0, x1) = (u32::from(run.x0), u32::from(run.x1));
                // Skip previous runs entirely left of this one (they cannot touch later runs).
                while j < prev.len() && u32::from(prev[j].x1) + 1 < x0 {
                    j += 1;
                }
                let mut label: Option<u32> = None;
                let mut k = j;
                while k < prev.len() && u32::from(prev[k].x0) <= x1 + 1 {
                    let pl = prev[k].label;
                    label = Some(match label {
                        None => self.forest.find(pl),
                        Some(l) => self.forest.union(l, pl),
                    });
                    k += 1;
                }
                // The last touching previous run may also touch the next current run.
                if k > j {
                    j = k - 1;
                }
                let l = match label {
                    Some(l) => l,
                    None => {
                        if self.forest.n_labels >= MAX_LABELS {
                            self.conditions.labels_exhausted = true;
                            self.conditions.stopped_at_row = Some(y as u16);
                            // Only the runs labelled so far are kept.
                            self.runs = stored;
                            return;
                        }
                        let l = self.forest.n_labels as u32;
                        self.forest.n_labels += 1;
                        if let Some(p) = self.forest.parent.get_mut(l as usize) {
                            *p = l;
                        }
                        if let Some(m) = self.forest.moments.get_mut(l as usize) {
                            *m = Moments::of_run(y as u16, run.x0, run.x1);
                        }
                        run.label = l;
                        stored = keep_run(&mut self.store, stored, y, run);
                        continue;
                    }
                };
                if let Some(m) = self.forest.moments.get_mut(l as usize) {
                    m.add_run(y as u16, run.x0, run.x1);
                }
                run.label = l;
                stored = keep_run(&mut self.store, stored, y, run);
            }
            c ^= 1;
            n_prev = n_cur;
        }
    }

    /// The components of the last labelling (roots with their moments), in order of their
    /// first (top-most, then left-most) run.
    pub fn components(&self) -> impl Iterator<Item = &Moments> {
        self.components_labeled().map(|(_, m)| m)
    }

    /// The components of the last labelling with their root labels (the `component` of their
    /// runs in [`Labeler::labeled_runs`]).
    pub fn components_labeled(&self) -> impl Iterator<Item = (u16, &Moments)> {
        let f = &self.forest;
        f.parent
            .iter()
            .zip(f.moments.iter())
            .take(f.n_labels)
            .enumerate()
            .filter(|(i, (p, m))| **p as usize == *i && m.n > 0)
            .map(|(i, (_, m))| (i as u16, m))
    }

    /// Every run of the last labelling, top to bottom, with its component.
    pub fn labeled_runs(&self) -> &[LabeledRun] {
        &self.store[..self.runs.min(MAX_RUNS)]
    }

    /// Number of components of the last labelling.
    pub fn component_count(&self) -> usize {
        self.components().count()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn runs_are_found_across_words() {
        let mut m = BitMask::new();
        m.reset(150, 1);
        for x in [0, 1, 2, 63, 64, 65, 100, 127, 128, 149] {
            m.set(x, 0, true);
        }
        let mut out = [Run::default(); 8];
        let n = row_runs(m.row(0).unwrap(), 150, &mut out);
        let got: [(u16, u16); 5] = core::array::from_fn(|i| (out[i].x0, out[i].x1));
        assert_eq!(n, 5);
        assert_eq!(got, [(0, 2), (63, 65), (100, 100), (127, 128), (149, 149)]);
    }

    #[test]
    fn run_moments_are_exact() {
        let m = Moments::of_run(7, 3, 6);
        assert_eq!(m.n, 4);
        assert_eq!(m.sx, 3 + 4 + 5 + 6);
        assert_eq!(m.sxx, 9 + 16 + 25 + 36);
        assert_eq!(m.sxy, 7 * 18);
        assert_eq!(m.syy, 4 * 49);
    }
}
