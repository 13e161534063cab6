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
mod tests {
    use super::*;
    use crate::fit_potential::Component;

    #[test]
    fn the_expected_depth_is_capped_where_the_firmware_would_refuse_it() {
        use autoscope_firmware::attractor::{ExplorerConfig, Potential};
        let well = |depth: f32, s_d: f32| Well {
            center: [50.0, 50.0, 10.0],
            depth,
            width: [20.0, 20.0, s_d],
        };
        let firmware_accepts = |wells: &[Well], scale: f32| {
            // dt 1, as derive writes it.
            ExplorerConfig {
                dt: 1.0,
                ..ExplorerConfig::DEFAULT_EYE
            }
            .check_stability_deepened(&Potential::<MAX_WELLS>::new(wells).unwrap(), scale)
            .is_ok()
        };
        // Soft wells keep what was asked.
        let soft = [well(40.0, 20.0)];
        assert_eq!(stable_expected_depth(&soft, 1.0, 2.0), 2.0);
        // Stiffness 0.8: capped at 1.25, which the firmware accepts, and no lower than needed.
        let stiff = [well(40.0, 20.0), well(80.0, 10.0)];
        let e = stable_expected_depth(&stiff, 1.0, 2.0);
        assert!((e - 1.25).abs() < 1e-5, "{e}");
        assert!(firmware_accepts(&stiff, e));
        assert!(!firmware_accepts(&stiff, 1.26));
        // A derived disparity width (sqrt(2 D)) sits on the bound whatever the rounding.
        for depth in [1.7f32, 33.3, 117.24911, 250.01] {
            let mut w = [well(depth, (2.0 * f64::from(depth)).sqrt() as f32)];
            w[0].width[..2].fill(40.0);
            let e = stable_expected_depth(&w, 1.0, 2.0);
            assert!(e > 1.999 && firmware_accepts(&w, e), "{depth}: {e}");
        }
        // Never below 1 (the unscaled check is derive's own).
        assert_eq!(stable_expected_depth(&[well(80.0, 5.0)], 1.0, 2.0), 1.0);
    }

    fn gauss_cloud(centres: &[([f64; 3], [f64; 3], usize)]) -> Vec<[f64; 3]> {
        // Box-Muller on the test kit's seeded generator.
        use autoscope_testkit::Draw;
        let mut rng = autoscope_testkit::seeded(0x9E37_79B9, 1);
        let mut normal = || {
            let (u1, u2) = (1.0 - rng.unit(), rng.unit());
            (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
        };
        let mut out = Vec::new();
        for &(c, s, n) in centres {
            for _ in 0..n {
                out.push([
                    c[0] + s[0] * normal(),
                    c[1] + s[1] * normal(),
                    c[2] + s[2] * normal(),
                ]);
            }
        }
        out
    }

    #[test]
    fn bic_finds_three_separated_clusters() {
        let data = gauss_cloud(&[
            ([100.0, 150.0, 16.0], [8.0, 8.0, 0.8], 343),
            ([210.0, 80.0, 23.0], [8.0, 8.0, 0.8], 343),
            ([210.0, 160.0, 19.0], [8.0, 8.0, 0.8], 343),
        ]);
        let (m, rows) = select_mixture(&data, 6, 1);
        assert_eq!(m.components.len(), 3, "{rows:?}");
        let (wells, params) = derive(&m, &Derivation::default()).unwrap();
        assert_eq!(wells.len(), 3);
        let mut xs: Vec<f32> = wells.iter().map(|w| w.center[0]).collect();
        xs.sort_by(f32::total_cmp);
        assert!(
            (xs[0] - 100.0).abs() < 2.0 && (xs[2] - 210.0).abs() < 2.0,
            "{xs:?}"
        );
        // Equal clusters: equal depths, the heaviest at the designed stiffness and barrier.
        let d0 = f64::from(wells[0].depth);
        let s = f64::from(wells[0].width[0]);
        assert!((d0 / (s * s) - 0.2).abs() < 0.04, "{d0} {s}");
        let sigma = f64::from(params.sigma[0]);
        let deepest = wells.iter().map(|w| f64::from(w.depth)).fold(0.0, f64::max);
        assert!((2.0 * deepest / (sigma * sigma) - 16.0).abs() < 0.1);
        assert_eq!(params.steps_per_frame, 64);
        for w in &wells {
            assert!((f64::from(w.depth) - d0).abs() < 0.25 * d0, "{wells:?}");
        }
    }

    #[test]
    fn components_of_one_mode_become_one_well() {
        let comp = |weight: f64, x: f64| Component {
            weight,
            mean: [x, 100.0, 20.0],
            var: [64.0, 64.0, 1.0],
        };
        let m = Mixture {
            components: vec![comp(0.3, 50.0), comp(0.2, 62.0), comp(0.5, 150.0)],
            log_likelihood: 0.0,
            iterations: 1,
            converged: true,
        };
        let recorded = Derivation {
            basin: 0.0,
            ..Derivation::default()
        };
        let (wells, _) = derive(&m, &recorded).unwrap();
        assert_eq!(wells.len(), 2, "{wells:?}");
        let left = wells.iter().find(|w| w.center[0] < 100.0).unwrap();
        assert!((left.center[0] - 54.8).abs() < 1e-3, "{left:?}");
        // 0.6 * (64 + 50^2) + 0.4 * (64 + 62^2) - 54.8^2 = 98.56: the spread of both.
        assert!((f64::from(left.width[0]) - 98.56f64.sqrt()).abs() < 1e-3);
    }

    #[test]
    fn narrow_wells_are_widened_until_their_basins_meet() {
        // Three phases' views, each spread 6 px, 80 to 120 px apart.
        let comp = |x: f64, y: f64| Component {
            weight: 1.0 / 3.0,
            mean: [x, y, 20.0],
            var: [36.0, 36.0, 1.0],
        };
        let m = Mixture {
            components: vec![comp(100.0, 100.0), comp(180.0, 100.0), comp(180.0, 220.0)],
            log_likelihood: 0.0,
            iterations: 1,
            converged: true,
        };
        let (wells, params) = derive(&m, &Derivation::default()).unwrap();
        let (narrow, narrow_params) = derive(
            &m,
            &Derivation {
                basin: 0.0,
                ..Derivation::default()
            },
        )
        .unwrap();
        // A quarter of the distance to the nearest neighbour (80, 80 and 120 px), x and y.
        for ((w, n), want) in wells.iter().zip(&narrow).zip([20.0, 20.0, 30.0]) {
            assert!((f64::from(w.width[0]) - want).abs() < 1e-3, "{w:?}");
            assert!((f64::from(w.width[1]) - want).abs() < 1e-3, "{w:?}");
            assert!((f64::from(n.width[0]) - 6.0).abs() < 1e-3, "{n:?}");
            assert_eq!(w.center, n.center);
        }
        // The same barrier and stiffness: the noise scales with the width.
        let ratio = params.sigma[0] / narrow_params.sigma[0];
        assert!((ratio - 20.0 / 6.0).abs() < 1e-3, "{ratio}");
        assert!((params.sigma[2] - narrow_params.sigma[2]).abs() < 1e-6);
    }

    #[test]
    fn a_rarer_view_is_a_shallower_well_and_a_stray_one_none() {
        let comp = |weight: f64, x: f64| Component {
            weight,
            mean: [x, 100.0, 20.0],
            var: [64.0, 64.0, 1.0],
        };
        let m = Mixture {
            components: vec![comp(0.7, 50.0), comp(0.29, 150.0), comp(0.01, 250.0)],
            log_likelihood: 0.0,
            iterations: 1,
            converged: true,
        };
        let (wells, _) = derive(&m, &Derivation::default()).unwrap();
        assert_eq!(wells.len(), 2, "the 1 % component is dropped");
        assert!(wells[1].depth < wells[0].depth);
        // Barrier ratio follows the density ratio: ln(0.29 / 0.7) less in units of sigma^2/2.
        let beta1 = 16.0 * f64::from(wells[1].depth) / f64::from(wells[0].depth);
        assert!(
            (beta1 - (16.0 + (0.29f64 / 0.7).ln())).abs() < 1e-3,
            "{beta1}"
        );
        let none = Mixture {
            components: vec![comp(0.01, 50.0)],
            ..m
        };
        assert!(derive(&none, &Derivation::default()).is_err());
    }

    #[test]
    fn the_wells_order_is_counted_from_visits_of_good_views() {
        let well = |x: f32| Well {
            center: [x, 100.0, 20.0],
            depth: 100.0,
            width: [20.0, 20.0, 10.0],
        };
        let wells = [well(50.0), well(150.0), well(250.0)];
        let at = |w: usize, n: usize, a: f64| vec![([50.0 + 100.0 * w as f64, 100.0, 20.0], a); n];
        // Session one: 0 -> 1 -> 2 -> 0, with poor views and a pass-through of well 2 that is
        // too short to be a visit (between 0 and 1) and poor views inside the visit of 1.
        let mut one = Vec::new();
        one.extend(at(0, 40, 0.8));
        one.extend(at(2, 10, 0.8));
        one.extend(at(1, 20, 0.8));
        one.extend(at(1, 15, 0.2));
        one.extend(at(1, 20, 0.8));
        one.extend(at(2, 60, 0.3));
        one.extend(at(2, 35, 0.9));
        one.extend(at(0, 31, 0.7));
        // Session two, 1 -> 2: its start is not linked to session one's end.
        let mut two = at(1, 30, 0.8);
        two.extend(at(2, 30, 0.8));
        let next = transitions(&[one, two], &wells, 0.6);
        // Counts: 0->1 once, 1->2 twice, 2->0 once; each row smoothed by 1/2 per other well.
        let close = |a: f32, b: f64| (f64::from(a) - b).abs() < 1e-6;
        assert!(
            close(next[0][1], 1.5 / 2.0) && close(next[0][2], 0.5 / 2.0),
            "{next:?}"
        );
        assert!(
            close(next[1][2], 2.5 / 3.0) && close(next[1][0], 0.5 / 3.0),
            "{next:?}"
        );
        assert!(
            close(next[2][0], 1.5 / 2.0) && close(next[2][1], 0.5 / 2.0),
            "{next:?}"
        );
        assert!((0..3).all(|i| next[i][i] == 0.0));
        assert!(next.iter().skip(3).all(|r| r.iter().all(|&p| p == 0.0)));
        // No activity above the threshold: nothing learned, no expectation.
        let none = transitions(&[at(0, 100, 0.5)], &wells, 0.6);
        assert!(none.iter().all(|r| r.iter().all(|&p| p == 0.0)));
    }
}
