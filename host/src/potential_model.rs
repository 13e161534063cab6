//! From recorded good views to a potential the attractor explorer integrates: the number of
//! wells by BIC, then the wells' depths and widths and the explorer's noise derived from the
//! fitted density (docs/attractor.md, "The learned potential").
//!
//! The explorer integrates `dx = -activity grad U dt + sigma dW`. At a constant activity `a`
//! its stationary density is `exp(-2 a U / sigma^2)`: a potential `U = -(sigma^2 / 2) beta
//! ln p` makes it `p^(a beta)`, the recorded density sharpened by `a beta`. The firmware's
//! potential is a sum of Gaussian wells, so the derivation matches it to `-ln p` well by well:
//!
//! * components closer than [`MERGE_DISTANCE`] are merged first (one mode of the density, one
//!   well); each component `i` (weight `w_i`, mean `mu_i`, standard deviations `s_i`) becomes
//!   a well at `mu_i`;
//! * its depth `D_i` sets the barrier `2 a D_i / sigma^2 = a beta_i` that the explorer must
//!   climb to leave it: `beta_i = beta + ln(p_i / p_max)` (at most [`Derivation::barrier`],
//!   at least half of it), `p_i = w_i / (s_x s_y s_d)` the component's density at its mean;
//!   Kramers' law makes the mean escape time grow as `exp(a beta_i)`, so a good view
//!   (activity near 1) holds the view and a poor one (activity near 0) frees it;
//! * the heaviest well's stiffness `D / s^2` per sub-step is [`Derivation::stiffness`] in x
//!   and y (`s` the geometric mean of its x and y widths): that fixes `D_max`, then
//!   `sigma_xy^2 = 2 D_max / beta`;
//! * widths are the components' standard deviations, x and y at least two thirds of the
//!   heaviest's and at least [`Derivation::basin`] (a quarter) of the image-plane distance to
//!   the nearest other well: the recorded spread of one phase's views is narrow (a tenth of
//!   the distance between phases), and wells that narrow leave a flat plain between them on
//!   which a view freed at low activity wanders for seconds and mostly falls back into the
//!   well it left; basins that meet hand it to a neighbour (measured in docs/attractor.md
//!   section 7). `s` is taken after this widening; and the disparity width at least `sqrt(2 D_i)` (a stiffness of at most 1/2 there: the
//!   explicit Euler step must not overshoot); the disparity noise is `sigma_xy` scaled by the
//!   heaviest component's disparity spread over `s` and by [`DEPTH_PACE`], so that the
//!   desired depth explores at a quarter of the pace x and y do relative to what was recorded
//!   (a wandering depth drives the holder in and out, toward the tissue);
//! * the explorer keeps the view [`VIEW_MARGIN`] of the image away from its edges.

use autoscope_firmware::attractor::HabituationConfig;
use autoscope_firmware::attractor::toml_config::ExplorerParams;
use autoscope_firmware::attractor::{
    MAX_STIFFNESS, MAX_WELLS, MAX_WIDTH, MIN_DEPTH, MIN_WIDTH, Well,
};
use serde::Serialize;

use crate::fit_potential::{Mixture, fit_mixture};

/// The disparity noise relative to x and y's, per unit of recorded spread.
pub const DEPTH_PACE: f64 = 0.25;

/// The derived explorer keeps the desired view this fraction of the image (and of the
/// disparity range) away from its edges: a tip aimed at the border is soon out of view.
pub const VIEW_MARGIN: f32 = 0.1;

/// The constants of the derivation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Derivation {
    /// The heaviest well's barrier at activity 1, in units of `sigma^2 / 2` (`beta`).
    pub barrier: f64,
    /// The heaviest well's stiffness per sub-step along x and y at activity 1.
    pub stiffness: f64,
    /// Sub-steps per frame (virtual time 1 each).
    pub steps_per_frame: u32,
    /// Components lighter than this fraction of the samples are dropped (views passed
    /// through, not held).
    pub min_weight: f64,
    /// Each well is at least this fraction of the distance (x, y) to the nearest other well
    /// wide, so that the basins meet and leave no flat plain between them on which a view
    /// that left a well at low activity wanders back into it (0: the recorded spread only).
    pub basin: f64,
    /// Time constant of a shown, poor well's fatigue, seconds (0: no habituation, the
    /// research's explorer; otherwise 0.05..=3600).
    pub fatigue_s: f64,
    /// Time constant of a well's recovery from fatigue, seconds (0.05..=3600).
    pub recover_s: f64,
    /// Depth scale of the wells least expected next after a good view (0..=1; 1: no
    /// expectation).
    pub unexpected_depth: f64,
    /// Lead of the explorer's activity over the measured one, seconds (0..=10; 0: none): the
    /// posture answers a camera move late, and the lead cancels that lag.
    pub activity_lead_s: f64,
    /// Depth scale of the well most expected next (1..=2; 1: its learned depth): it holds a
    /// freed view while the camera moves there and the posture answers.
    pub expected_depth: f64,
}

/// Largest fatigue a derived potential allows: a well keeps a tenth of its depth.
pub const DERIVED_MAX_FATIGUE: f32 = 0.9;

impl Default for Derivation {
    /// Barrier 16, stiffness 0.2, 64 sub-steps a frame, components of at least 2 %: at
    /// activity 0.9 the heaviest well holds for minutes, at 0.3 the view leaves it within a
    /// second (docs/attractor.md gives the escape times).
    fn default() -> Self {
        Self {
            barrier: 16.0,
            stiffness: 0.2,
            steps_per_frame: 64,
            min_weight: 0.02,
            basin: 0.25,
            fatigue_s: DEFAULT_FATIGUE_S,
            recover_s: DEFAULT_RECOVER_S,
            unexpected_depth: DEFAULT_UNEXPECTED_DEPTH,
            activity_lead_s: DEFAULT_ACTIVITY_LEAD_S,
            expected_depth: DEFAULT_EXPECTED_DEPTH,
        }
    }
}

/// Default [`Derivation::fatigue_s`].
pub const DEFAULT_FATIGUE_S: f64 = 1.5;
/// Default [`Derivation::recover_s`].
pub const DEFAULT_RECOVER_S: f64 = 8.0;
/// Default [`Derivation::unexpected_depth`].
pub const DEFAULT_UNEXPECTED_DEPTH: f64 = 0.3;
/// Default [`Derivation::activity_lead_s`] (chosen on surgeon-c's tuning seeds 201..206,
/// docs/attractor.md).
pub const DEFAULT_ACTIVITY_LEAD_S: f64 = 1.0;
/// Default [`Derivation::expected_depth`] (chosen on surgeon-c's tuning seeds 201..206,
/// docs/attractor.md): the largest the firmware allows.
pub const DEFAULT_EXPECTED_DEPTH: f64 = 2.0;
/// A run of good views in one well counts as a visit (for the order of the wells) when it
/// holds at least this many views: a second of frames at 30 frames a second.
pub const MIN_VISIT_VIEWS: usize = 30;

/// `next[i][j]`: how often the good views of `sessions` (each a time-ordered sequence of
/// `((x, y, d), activity)`) went from a visit of well `i` to a visit of well `j`. A visit is a
/// run of at least [`MIN_VISIT_VIEWS`] good views (activity >= `good`) whose tip lies in well
/// `i` (membership >= 0.5, the firmware's rule); other views in between do not break it.
/// Rows are smoothed by half a count per other well and sum to 1; a row of a well never left
/// is all zeros (no expectation).
pub fn transitions(
    sessions: &[Vec<([f64; 3], f64)>],
    wells: &[Well],
    good: f64,
) -> [[f32; MAX_WELLS]; MAX_WELLS] {
    use autoscope_firmware::attractor::{Potential, habituation::SHOWN_MEMBERSHIP};
    let mut next = [[0.0f32; MAX_WELLS]; MAX_WELLS];
    let Ok(potential) = Potential::<MAX_WELLS>::new(wells) else {
        return next;
    };
    let k = wells.len().min(MAX_WELLS);
    let mut counts = [[0.0f64; MAX_WELLS]; MAX_WELLS];
    for session in sessions {
        // (well, views) runs, then the visits among them.
        let mut runs: Vec<(usize, usize)> = Vec::new();
        for (v, a) in session {
            if *a < good {
                continue;
            }
            let x = v.map(|c| c as f32);
            let Some((w, m)) = potential.strongest_well(x) else {
                continue;
            };
            if m < SHOWN_MEMBERSHIP {
                continue;
            }
            match runs.last_mut() {
                Some((last, n)) if *last == w => *n += 1,
                _ => runs.push((w, 1)),
            }
        }
        let mut visits: Vec<usize> = Vec::new();
        for (w, n) in runs {
            if n >= MIN_VISIT_VIEWS && visits.last() != Some(&w) {
                visits.push(w);
            }
        }
        for pair in visits.windows(2) {
            if let [i, j] = *pair
                && let Some(c) = counts.get_mut(i).and_then(|r| r.get_mut(j))
            {
                *c += 1.0;
            }
        }
    }
    for (i, (row, out)) in counts.iter().zip(next.iter_mut()).enumerate().take(k) {
        let total: f64 = row.iter().take(k).sum();
        if total <= 0.0 || k < 2 {
            continue;
        }
        let denom = total + 0.5 * (k - 1) as f64;
        for (j, (c, o)) in row.iter().zip(out.iter_mut()).enumerate().take(k) {
            if j != i {
                *o = ((c + 0.5) / denom) as f32;
            }
        }
    }
    next
}

/// The largest depth scale, at most `requested` and at least 1, at which every well of
/// `wells` still passes the firmware's stability check
/// ([`ExplorerConfig::check_stability_deepened`](autoscope_firmware::attractor::ExplorerConfig::check_stability_deepened)):
/// the fit caps `expected_depth` there instead of writing a potential the firmware refuses.
/// A derived disparity width makes a stiffness of 1/2, so the default 2 sits on the bound.
pub fn stable_expected_depth(wells: &[Well], dt: f32, requested: f32) -> f32 {
    let stiffest = wells
        .iter()
        .flat_map(|w| w.width.map(|s| dt * w.depth / (s * s)))
        .fold(0.0f32, f32::max);
    let mut scale = requested.max(1.0);
    if stiffest > 0.0 && stiffest * scale > MAX_STIFFNESS {
        scale = (MAX_STIFFNESS / stiffest).clamp(1.0, scale);
        // The quotient may round up by an ulp: step down until the product is within.
        for _ in 0..8 {
            if stiffest * scale <= MAX_STIFFNESS || scale <= 1.0 {
                break;
            }
            scale = f32::from_bits(scale.to_bits() - 1);
        }
    }
    scale.max(1.0)
}

impl Derivation {
    /// The habituation this derivation writes for `wells` integrated with `dt`: `None` when
    /// `fatigue_s` is 0; a view at `good_activity` or above (the activity the fitted views
    /// were selected by) builds no fatigue; `expected_depth` is capped by
    /// [`stable_expected_depth`].
    pub fn habituation(
        &self,
        good_activity: f64,
        next: [[f32; MAX_WELLS]; MAX_WELLS],
        wells: &[Well],
        dt: f32,
    ) -> Option<HabituationConfig> {
        (self.fatigue_s > 0.0).then(|| HabituationConfig {
            unexpected_depth: self.unexpected_depth as f32,
            lead_s: self.activity_lead_s as f32,
            expected_depth: stable_expected_depth(wells, dt, self.expected_depth as f32),
            next,
            fatigue_s: self.fatigue_s as f32,
            recover_s: self.recover_s as f32,
            good_activity: (good_activity as f32).max(f32::MIN_POSITIVE),
            max_fatigue: DERIVED_MAX_FATIGUE,
        })
    }
}

/// Why a potential could not be derived from a mixture.
#[derive(Debug, Clone, PartialEq)]
pub enum DeriveError {
    /// A derivation constant outside its range.
    OutOfRange {
        /// The constant (as its command-line flag is named, without the dashes).
        name: &'static str,
        /// Its value.
        value: f64,
        /// The lowest allowed.
        lo: f64,
        /// The highest allowed.
        hi: f64,
    },
    /// No mixture component holds `min_weight` of the samples.
    NoHeavyComponent {
        /// The weight a component must hold.
        min_weight: f64,
    },
    /// The derived wells or explorer fall outside the firmware's ranges, or the explorer
    /// would not integrate them stably.
    Firmware(autoscope_firmware::attractor::AttractorError),
}

impl std::fmt::Display for DeriveError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::OutOfRange {
                name,
                value,
                lo,
                hi,
            } => {
                write!(f, "{name} = {value} is outside {lo}..={hi}")
            }
            Self::NoHeavyComponent { min_weight } => write!(
                f,
                "no mixture component holds {:.0} % of the samples",
                100.0 * min_weight
            ),
            Self::Firmware(e) => e.fmt(f),
        }
    }
}

impl std::error::Error for DeriveError {}

impl Derivation {
    /// Checks the constants' ranges.
    pub fn validate(&self) -> Result<(), DeriveError> {
        let check = |name: &'static str, v: f64, lo: f64, hi: f64| {
            if v.is_finite() && (lo..=hi).contains(&v) {
                Ok(())
            } else {
                Err(DeriveError::OutOfRange {
                    name,
                    value: v,
                    lo,
                    hi,
                })
            }
        };
        check("barrier", self.barrier, 1.0, 40.0)?;
        check("stiffness", self.stiffness, 1e-3, 0.5)?;
        check(
            "steps_per_frame",
            f64::from(self.steps_per_frame),
            1.0,
            1024.0,
        )?;
        check("min_weight", self.min_weight, 0.0, 0.5)?;
        check("basin", self.basin, 0.0, 1.0)?;
        if self.fatigue_s != 0.0 {
            check("fatigue", self.fatigue_s, 0.05, 3600.0)?;
        }
        check("recover", self.recover_s, 0.05, 3600.0)?;
        check("unexpected-depth", self.unexpected_depth, 0.0, 1.0)?;
        check(
            "activity-lead",
            self.activity_lead_s,
            0.0,
            f64::from(autoscope_firmware::attractor::habituation::MAX_LEAD_S),
        )?;
        check(
            "expected-depth",
            self.expected_depth,
            1.0,
            f64::from(autoscope_firmware::attractor::habituation::MAX_EXPECTED_DEPTH),
        )
    }
}

/// One candidate number of wells and its Bayesian information criterion.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct BicRow {
    /// Components.
    pub wells: usize,
    /// `-2 ln L + (7 k - 1) ln n` (lower is better).
    pub bic: f64,
}

/// The BIC of a mixture fitted to `n` samples (diagonal covariances in 3 dimensions: 7
/// parameters per component, less one for the weights' sum).
pub fn bic(m: &Mixture, n: usize) -> f64 {
    let k = m.components.len() as f64;
    -2.0 * m.log_likelihood + (7.0 * k - 1.0) * (n.max(1) as f64).ln()
}

/// Starts of EM per number of components in [`select_mixture`].
pub const RESTARTS: u64 = 4;

/// Fits 1 to `max_wells` components (at most [`MAX_WELLS`] and the sample count) and keeps
/// the one of lowest BIC (each the best of [`RESTARTS`] starts); returns it with every
/// candidate's BIC.
pub fn select_mixture(data: &[[f64; 3]], max_wells: usize, seed: u64) -> (Mixture, Vec<BicRow>) {
    let top = max_wells.clamp(1, MAX_WELLS).min(data.len().max(1));
    let mut rows = Vec::new();
    let mut best: Option<(f64, Mixture)> = None;
    for k in 1..=top {
        // EM finds a local optimum: the best of a few k-means++ starts.
        let m = (0..RESTARTS)
            .map(|r| fit_mixture(data, k, seed.wrapping_add(r)))
            .max_by(|a, b| a.log_likelihood.total_cmp(&b.log_likelihood))
            .unwrap_or_else(|| fit_mixture(data, k, seed));
        let b = bic(&m, data.len());
        rows.push(BicRow { wells: k, bic: b });
        if best.as_ref().is_none_or(|(bb, _)| b < *bb) {
            best = Some((b, m));
        }
    }
    let mixture = best.map(|(_, m)| m).unwrap_or(Mixture {
        components: Vec::new(),
        log_likelihood: 0.0,
        iterations: 0,
        converged: false,
    });
    (mixture, rows)
}

/// Components whose means lie within this many combined standard deviations (along x and y;
/// `|mu_a - mu_b| / sqrt(s_a^2 + s_b^2)`) are one mode of the density: they become one well.
pub const MERGE_DISTANCE: f64 = 2.5;

/// Merges the closest pair of components while it lies within [`MERGE_DISTANCE`] (moments
/// matched). A mixture often spends several components on one non-Gaussian mode; as wells they
/// would add up into a basin far deeper than the mode's density says.
fn merge_overlapping(comps: &mut Vec<crate::fit_potential::Component>) {
    use crate::fit_potential::Component;
    let distance = |a: &Component, b: &Component| {
        (0..2)
            .map(|k| (a.mean[k] - b.mean[k]).powi(2) / (a.var[k] + b.var[k]).max(1e-12))
            .sum::<f64>()
            .sqrt()
    };
    loop {
        let mut best: Option<(f64, usize, usize)> = None;
        for i in 0..comps.len() {
            for j in i + 1..comps.len() {
                let d = distance(&comps[i], &comps[j]);
                if d < MERGE_DISTANCE && best.is_none_or(|(bd, ..)| d < bd) {
                    best = Some((d, i, j));
                }
            }
        }
        let Some((_, i, j)) = best else { return };
        let (a, b) = (comps[i], comps[j]);
        let w = a.weight + b.weight;
        let mut merged = Component {
            weight: w,
            mean: [0.0; 3],
            var: [0.0; 3],
        };
        for k in 0..3 {
            let m = (a.weight * a.mean[k] + b.weight * b.mean[k]) / w;
            let second = (a.weight * (a.var[k] + a.mean[k] * a.mean[k])
                + b.weight * (b.var[k] + b.mean[k] * b.mean[k]))
                / w;
            merged.mean[k] = m;
            merged.var[k] = (second - m * m).max(0.0);
        }
        comps[i] = merged;
        comps.swap_remove(j);
    }
}

/// The wells and explorer parameters of `mixture` (see the module docs). Errors when no
/// component is heavy enough or a value falls outside the firmware's ranges.
pub fn derive(
    mixture: &Mixture,
    d: &Derivation,
) -> Result<(Vec<Well>, ExplorerParams), DeriveError> {
    d.validate()?;
    let mut comps: Vec<_> = mixture
        .components
        .iter()
        .filter(|c| c.weight >= d.min_weight && c.var.iter().all(|v| v.is_finite()))
        .copied()
        .collect();
    merge_overlapping(&mut comps);
    comps.sort_by(|a, b| b.weight.total_cmp(&a.weight));
    comps.truncate(MAX_WELLS);
    let Some(first) = comps.first() else {
        return Err(DeriveError::NoHeavyComponent {
            min_weight: d.min_weight,
        });
    };
    let sd = |c: &crate::fit_potential::Component, k: usize| c.var[k].max(0.0).sqrt();
    let recorded_s_bar =
        (sd(first, 0).max(f64::from(MIN_WIDTH)) * sd(first, 1).max(f64::from(MIN_WIDTH))).sqrt();
    let floor_xy = (recorded_s_bar / 1.5).max(f64::from(MIN_WIDTH));
    // The basin floor: a fraction of the image-plane distance to the nearest other well.
    let basin_floor = |c: &crate::fit_potential::Component| {
        let nearest = comps
            .iter()
            .filter(|o| !std::ptr::eq(*o, c))
            .map(|o| (o.mean[0] - c.mean[0]).hypot(o.mean[1] - c.mean[1]))
            .fold(f64::INFINITY, f64::min);
        if nearest.is_finite() {
            d.basin * nearest
        } else {
            0.0
        }
    };
    let width_xy = |c: &crate::fit_potential::Component, k: usize| {
        sd(c, k)
            .max(floor_xy)
            .max(basin_floor(c))
            .min(f64::from(MAX_WIDTH))
    };
    // The heaviest well's (widened) width sets the stiffness scale, the noise and the step.
    let s_bar = (width_xy(first, 0) * width_xy(first, 1)).sqrt();
    let density = |c: &crate::fit_potential::Component| {
        let s: f64 = (0..3).map(|k| sd(c, k).max(f64::from(MIN_WIDTH))).product();
        c.weight / s
    };
    let p_max = comps.iter().map(density).fold(0.0f64, f64::max);
    let d_max = d.stiffness * s_bar * s_bar;
    let sigma_xy = (2.0 * d_max / d.barrier).sqrt();
    let mut wells = Vec::with_capacity(comps.len());
    for c in &comps {
        let beta = (d.barrier + (density(c) / p_max).ln()).clamp(d.barrier / 2.0, d.barrier);
        let depth = d_max * beta / d.barrier;
        let (sx, sy) = (width_xy(c, 0), width_xy(c, 1));
        let s_d = sd(c, 2).max((2.0 * depth).sqrt());
        wells.push(Well {
            center: c.mean.map(|m| m as f32),
            depth: (depth as f32).max(MIN_DEPTH),
            width: [sx, sy, s_d].map(|s| (s as f32).clamp(MIN_WIDTH, MAX_WIDTH)),
        });
    }
    // The disparity explores at a quarter of the recorded spread's pace (relative to x and
    // y), not the (stability-widened) well's: a desired depth that wanders drives the holder
    // in and out, toward the tissue, the axis that should move least.
    let sigma_d = DEPTH_PACE * sigma_xy * sd(first, 2).max(f64::from(MIN_WIDTH)) / s_bar;
    let params = ExplorerParams {
        dt: 1.0,
        steps_per_frame: d.steps_per_frame,
        sigma: [sigma_xy as f32, sigma_xy as f32, sigma_d as f32],
        max_step: (s_bar as f32).max(1.0),
        margin: VIEW_MARGIN,
    };
    let check = params
        .apply(&autoscope_firmware::attractor::ExplorerConfig::DEFAULT_EYE)
        .map_err(DeriveError::Firmware)?;
    let potential = autoscope_firmware::attractor::Potential::<MAX_WELLS>::new(&wells)
        .map_err(DeriveError::Firmware)?;
    check
        .check_stability(&potential)
        .map_err(DeriveError::Firmware)?;
    Ok((wells, params))
}

#[cfg(test)]
mod tests;
