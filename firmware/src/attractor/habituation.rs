//! Well memory: a well whose view was shown and found poor holds the desired view less, and
//! after a good view ends the wells the recorded surgeries went to next hold it more.
//!
//! The research's explorer has no memory: a view freed at low activity falls back into the
//! well it just left as readily as into any other, and with several wells (one per surgical
//! phase) every wrong visit costs the loop's lag (the holder's move, the surgeon's posture)
//! before the activity can say it is wrong. Two additions, both scaling the wells' depths in
//! the explorer's drift (the dynamics stay `dx/dt = f(x) * activity + eta`):
//!
//! * **Fatigue.** Each well `i` carries `h_i` in `[0, max_fatigue]`. It grows while the camera
//!   *shows* the well (the membership `m_i = exp(-q_i / 2)` of the measured tip, not of the
//!   desired view: what the activity describes is the view the camera shows) and the activity
//!   is below `good_activity`, and relaxes toward 0 otherwise:
//!   `dh_i/dt = m_i * b * (1 - h_i) / fatigue_s - h_i / recover_s`, `b = max(0, 1 -
//!   activity / good_activity)`, integrated exactly over each frame (any interval is stable).
//! * **Expectation.** Surgical phases follow an order, and the recorded surgeries show it: the
//!   file's `next[i][j]` is how often the good views moved from well `i` to well `j`. Once a
//!   view has been good in well `i` (activity at or above `good_activity` with the tip shown
//!   there), every other well `j` is scaled by `e_j = u + (1 - u) next[i][j] / max_k
//!   next[i][k]` (`u = unexpected_depth`): the usual successor keeps its full depth, the
//!   others hold a view freed at low activity only briefly. A well where the view turns out
//!   good becomes the new `i` at once, at full depth, so an unexpected order costs time, not
//!   the view. The expectation moves on: while the camera shows a well `j` and the posture
//!   finds it poor, the weight `w_j` (initially `next[i][j]`) flows to `j`'s own successors
//!   at the rate `j`'s fatigue grows, so a phase that was expected and did not come is passed
//!   over for the one after it; then `e_j = u + (E - u) w_j / max_k w_k` with `E =
//!   expected_depth` (at most 2): the most expected well is deepened, so that it holds a
//!   freed view while the camera moves there and the posture answers.
//! * **Lead.** The posture answers a camera move a fraction of a second late, so the explorer
//!   is driven by the activity plus its lead (`lead_s`, about `a + lead_s da/dt`): a view
//!   that is getting better is held, one that got worse is freed at once.
//!
//! The scale of well `j` is `(1 - h_j) e_j`. With `Habituation::off` every scale is exactly 1
//! and the explorer is the research's model bit for bit. See `docs/attractor.md` section 7.

use super::{AttractorError, MAX_WELLS, Potential, check_config, strongest};

/// Smallest time constant, seconds.
pub const MIN_TIME_CONSTANT_S: f32 = 0.05;
/// Largest time constant, seconds.
pub const MAX_TIME_CONSTANT_S: f32 = 3600.0;
/// Largest fatigue: a well keeps at least 1 % of its depth.
pub const MAX_FATIGUE: f32 = 0.99;
/// Longest frame interval integrated in one update, seconds (a stalled stream does not
/// exhaust every well at once when it resumes).
pub const MAX_UPDATE_S: f32 = 0.5;

/// Parameters of the habituation (the `[habituation]` table of a potential file).
#[derive(Debug, Clone, Copy, PartialEq)]
#[cfg_attr(feature = "std", derive(serde::Serialize, serde::Deserialize))]
pub struct HabituationConfig {
    /// Time constant of the fatigue's growth at activity 0 with the tip at the well's centre,
    /// seconds, `[MIN_TIME_CONSTANT_S, MAX_TIME_CONSTANT_S]`.
    pub fatigue_s: f32,
    /// Time constant of its recovery, seconds, same range.
    pub recover_s: f32,
    /// Activity at and above which a view builds no fatigue, `(0, 1]`.
    pub good_activity: f32,
    /// Largest fatigue, `[0, MAX_FATIGUE]`.
    pub max_fatigue: f32,
    /// `next[i][j]`: how often the recorded good views went from well `i` to well `j`, each in
    /// `[0, 1]` (rows and columns beyond the potential's wells are ignored; an all-zero row
    /// expects nothing).
    pub next: [[f32; MAX_WELLS]; MAX_WELLS],
    /// Depth scale of the wells least expected next, `[0, 1]` (1: no expectation).
    pub unexpected_depth: f32,
    /// Lead of the explorer's activity, seconds, `[0, MAX_LEAD_S]` (0: none): the explorer
    /// is driven by `a + (a - a_slow)`, clamped to `[0, 1]`, where `a_slow` follows the
    /// activity with this time constant, about `a + lead_s da/dt`. The activity says what the
    /// surgeon's posture says about the view, which answers a camera move a fraction of a
    /// second late; the lead cancels that lag, so a view that is getting better is held
    /// and one that got worse is freed at once.
    pub lead_s: f32,
    /// Depth scale of the well most expected next, `[1, MAX_EXPECTED_DEPTH]` (1: its learned
    /// depth): above 1 it holds a freed view while the camera moves there and the posture
    /// answers, at an activity that would free it from any other well.
    pub expected_depth: f32,
}

/// Largest [`HabituationConfig::expected_depth`]: twice the learned depth keeps a derived
/// potential's stiffness (at most 0.5 a sub-step) within the explicit Euler step's bound.
pub const MAX_EXPECTED_DEPTH: f32 = 2.0;

/// Longest activity lead, seconds.
pub const MAX_LEAD_S: f32 = 10.0;

impl HabituationConfig {
    /// Checks every field against its range.
    pub fn validate(&self) -> Result<(), AttractorError> {
        let check = check_config;
        check(
            "habituation.fatigue_s",
            self.fatigue_s,
            MIN_TIME_CONSTANT_S,
            MAX_TIME_CONSTANT_S,
        )?;
        check(
            "habituation.recover_s",
            self.recover_s,
            MIN_TIME_CONSTANT_S,
            MAX_TIME_CONSTANT_S,
        )?;
        // (0, 1]: a zero would divide; the check's lower bound is the smallest positive f32.
        check(
            "habituation.good_activity",
            self.good_activity,
            f32::MIN_POSITIVE,
            1.0,
        )?;
        check(
            "habituation.max_fatigue",
            self.max_fatigue,
            0.0,
            MAX_FATIGUE,
        )?;
        check(
            "habituation.unexpected_depth",
            self.unexpected_depth,
            0.0,
            1.0,
        )?;
        check("habituation.lead_s", self.lead_s, 0.0, MAX_LEAD_S)?;
        check(
            "habituation.expected_depth",
            self.expected_depth,
            1.0,
            MAX_EXPECTED_DEPTH,
        )?;
        for row in &self.next {
            for &p in row {
                check("habituation.next", p, 0.0, 1.0)?;
            }
        }
        Ok(())
    }
}

/// The fatigue of each of up to `K` wells.
#[derive(Debug, Clone, PartialEq)]
pub struct Habituation<const K: usize> {
    config: Option<HabituationConfig>,
    fatigue: [f32; K],
    /// The well where the view was last good.
    last_good: Option<usize>,
    /// Where the view is expected next, a weight per well (0 at `last_good`): the row
    /// `next[last_good]` when the view was last good, then moved on along `next` from each
    /// well the camera shows and the posture finds poor.
    expected: [f32; K],
    /// The activity low-passed over `lead_s` (`None` before the first frame).
    slow_activity: Option<f32>,
}

impl<const K: usize> Habituation<K> {
    /// No habituation: every scale is 1.
    pub const fn off() -> Self {
        Self {
            config: None,
            fatigue: [0.0; K],
            last_good: None,
            expected: [0.0; K],
            slow_activity: None,
        }
    }

    /// Habituation with `config` (validated), every well fresh.
    pub fn new(config: HabituationConfig) -> Result<Self, AttractorError> {
        config.validate()?;
        Ok(Self {
            config: Some(config),
            ..Self::off()
        })
    }

    /// The configuration (`None`: off).
    pub fn config(&self) -> Option<&HabituationConfig> {
        self.config.as_ref()
    }

    /// Every well fresh again.
    pub fn reset(&mut self) {
        self.fatigue = [0.0; K];
        self.last_good = None;
        self.expected = [0.0; K];
        self.slow_activity = None;
    }

    /// The activity that drives the explorer this frame, `dt_s` seconds after the previous
    /// one: `activity` itself when off or without lead, else `activity` plus its lead
    /// (`HabituationConfig::lead_s`), clamped to `[0, 1]`. NaN stays NaN (the explorer
    /// treats it as 0) and does not enter the slow average.
    pub fn explorer_activity(&mut self, activity: f32, dt_s: f32) -> f32 {
        let Some(c) = self.config else {
            return activity;
        };
        if c.lead_s <= 0.0 || !activity.is_finite() {
            return activity;
        }
        let a = activity.clamp(0.0, 1.0);
        let dt = if dt_s.is_nan() {
            0.0
        } else {
            dt_s.clamp(0.0, MAX_UPDATE_S)
        };
        let slow = match self.slow_activity {
            Some(s) => a + (s - a) * libm::expf(-dt / c.lead_s),
            None => a,
        };
        self.slow_activity = Some(slow);
        (a + (a - slow)).clamp(0.0, 1.0)
    }

    /// The well where the view was last good (`None` before any, and always when off).
    pub fn last_good(&self) -> Option<usize> {
        self.last_good
    }

    /// The fatigue of each well slot, in `[0, max_fatigue]` (0 for unused slots).
    pub fn fatigue(&self) -> &[f32; K] {
        &self.fatigue
    }

    /// The depth scale of each well slot, `(1 - fatigue) * expectation` (exactly 1 when off).
    pub fn scales(&self) -> [f32; K] {
        let mut out = self.fatigue.map(|h| 1.0 - h);
        let (Some(c), Some(i)) = (self.config, self.last_good) else {
            return out;
        };
        let row = &self.expected;
        let top = row.iter().fold(0.0f32, |m, &p| m.max(p));
        if top <= 0.0 {
            return out;
        }
        let u = c.unexpected_depth;
        for (j, s) in out.iter_mut().enumerate() {
            if j != i {
                *s *= u + (c.expected_depth - u) * (row[j] / top);
            }
        }
        out
    }

    /// Advances by `dt_s` seconds (clamped to `[0, MAX_UPDATE_S]`; NaN is 0) with the camera
    /// showing the tip at `view` (`None`: no tip measured, the wells only recover) and the
    /// current `activity` (NaN is 0, clamped to `[0, 1]`). A good view with the tip within
    /// [`SHOWN_MEMBERSHIP`] of a well makes that well the last good one. Constant work: every
    /// slot.
    pub fn observe(
        &mut self,
        potential: &Potential<K>,
        view: Option<[f32; 3]>,
        activity: f32,
        dt_s: f32,
    ) {
        let Some(c) = self.config else {
            return;
        };
        let dt = if dt_s.is_nan() {
            0.0
        } else {
            dt_s.clamp(0.0, MAX_UPDATE_S)
        };
        let a = if activity.is_nan() {
            0.0
        } else {
            activity.clamp(0.0, 1.0)
        };
        let membership = match view {
            Some(x) if x.iter().all(|v| v.is_finite()) => potential.membership(x),
            _ => [0.0; K],
        };
        let badness = (1.0 - a / c.good_activity).max(0.0);
        if a >= c.good_activity
            && let Some((i, m)) = strongest(&membership)
            && m >= SHOWN_MEMBERSHIP
        {
            self.last_good = Some(i);
            self.expected = core::array::from_fn(|j| {
                let p = c.next.get(i).and_then(|r| r.get(j)).copied();
                if j == i { 0.0 } else { p.unwrap_or(0.0) }
            });
        } else if let Some(i) = self.last_good {
            self.move_expectation(&c, i, &membership, badness, dt);
        }
        let recover = 1.0 / c.recover_s;
        for (h, m) in self.fatigue.iter_mut().zip(membership) {
            // dh/dt = g (1 - h) - r h = (g + r) (target - h), target = g / (g + r): exact over dt.
            let grow = m * badness / c.fatigue_s;
            let rate = grow + recover;
            let target = grow / rate;
            let next = target + (*h - target) * libm::expf(-rate * dt);
            *h = if next.is_finite() {
                next.clamp(0.0, c.max_fatigue)
            } else {
                0.0
            };
        }
    }
}

impl<const K: usize> Habituation<K> {
    /// Moves the expectation on from each well the camera shows and the posture finds poor,
    /// at the rate its fatigue grows (`m_j * badness / fatigue_s`), to the wells the
    /// recorded surgeries went to after it (`next[j][k]`, never back to `last_good`, whose
    /// own fatigue frees it): a phase that was expected and did not come is passed over for
    /// the one after it, instead of holding the search on the wrong well until a good view
    /// happens. The weight moved is kept where `next[j]` names no successor. Constant work.
    fn move_expectation(
        &mut self,
        c: &HabituationConfig,
        last_good: usize,
        membership: &[f32; K],
        badness: f32,
        dt: f32,
    ) {
        let mut moved = [0.0f32; K];
        for (j, (w, &m)) in self.expected.iter().zip(membership).enumerate() {
            let rate = m * badness / c.fatigue_s;
            if j != last_good && rate > 0.0 {
                moved[j] = w * (1.0 - libm::expf(-rate * dt));
            }
        }
        let before = self.expected;
        for (j, &out) in moved.iter().enumerate() {
            if out <= 0.0 {
                continue;
            }
            let Some(row) = c.next.get(j) else { continue };
            let total: f32 = (0..K)
                .filter(|&k| k != j && k != last_good)
                .map(|k| row.get(k).copied().unwrap_or(0.0))
                .sum();
            if total <= 0.0 {
                continue;
            }
            self.expected[j] -= out;
            for k in (0..K).filter(|&k| k != j && k != last_good) {
                self.expected[k] += out * row.get(k).copied().unwrap_or(0.0) / total;
            }
        }
        // Sanity: finite and non-negative, or the expectation before this frame.
        if self.expected.iter().any(|w| !w.is_finite() || *w < 0.0) {
            self.expected = before;
        }
    }
}

/// The tip shows a well when its membership there is at least this (within about 1.2 widths
/// of the centre).
pub const SHOWN_MEMBERSHIP: f32 = 0.5;

impl<const K: usize> Default for Habituation<K> {
    fn default() -> Self {
        Self::off()
    }
}
