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
//!   the view.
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
}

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
}

impl<const K: usize> Habituation<K> {
    /// No habituation: every scale is 1.
    pub const fn off() -> Self {
        Self {
            config: None,
            fatigue: [0.0; K],
            last_good: None,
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
        let Some(row) = c.next.get(i) else {
            return out;
        };
        let top = row.iter().take(K).fold(0.0f32, |m, &p| m.max(p));
        if top <= 0.0 {
            return out;
        }
        let u = c.unexpected_depth;
        for (j, s) in out.iter_mut().enumerate() {
            if j != i {
                let p = row.get(j).copied().unwrap_or(0.0);
                *s *= u + (1.0 - u) * (p / top);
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
        if a >= c.good_activity
            && let Some((i, m)) = strongest(&membership)
            && m >= SHOWN_MEMBERSHIP
        {
            self.last_good = Some(i);
        }
        let badness = (1.0 - a / c.good_activity).max(0.0);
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

/// The tip shows a well when its membership there is at least this (within about 1.2 widths
/// of the centre).
pub const SHOWN_MEMBERSHIP: f32 = 0.5;

impl<const K: usize> Default for Habituation<K> {
    fn default() -> Self {
        Self::off()
    }
}
