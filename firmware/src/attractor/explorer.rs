//! The explorer: the bounded Euler-Maruyama step of `dx/dt = f(x) * activity + eta(t)`,
//! its configuration, its flags and the helpers that keep the state finite and in bounds.

use super::*;

/// Parameters of the Euler-Maruyama explorer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ExplorerConfig {
    /// Virtual time of one sub-step, `[MIN_DT, MAX_DT]`.
    pub dt: f32,
    /// Sub-steps per call of [`Explorer::step`] (per frame), `1..=MAX_STEPS_PER_FRAME`.
    pub steps_per_frame: u32,
    /// Noise intensity per axis, image units per square root of virtual time, `[0, MAX_SIGMA]`.
    /// A zero freezes that axis' noise (the axis still follows the drift).
    pub sigma: [f32; 3],
    /// Largest Euclidean length of the drift displacement `f * activity * dt` in one sub-step,
    /// `[MIN_MAX_STEP, MAX_MAX_STEP]`.
    pub max_step: f32,
    /// The box the state is clamped to.
    pub bounds: Bounds,
    /// The state is kept this fraction of each axis' extent inside the box, `[0, MAX_MARGIN]`
    /// (0.1: the desired tip position never nearer than a tenth of the image to its border).
    pub margin: f32,
}

/// Largest [`ExplorerConfig::margin`].
pub const MAX_MARGIN: f32 = 0.45;

impl ExplorerConfig {
    /// Defaults for a 960x1080 eye with [`Potential::default_view`]: 8 sub-steps of 64 virtual
    /// time units per frame. At activity 1 the state stays within about 12 px (x, y) and 1.5
    /// disparities (d) of the default well's centre; at activity 0 it random-walks about 1.6 px
    /// per frame. See `docs/attractor.md` for the scaling rules.
    pub const DEFAULT_EYE: ExplorerConfig = ExplorerConfig {
        dt: 64.0,
        steps_per_frame: 8,
        sigma: [0.07, 0.07, 0.09],
        max_step: 4.0,
        bounds: Bounds::DEFAULT_EYE,
        margin: 0.0,
    };

    /// Checks every field against its range.
    pub fn validate(&self) -> Result<(), AttractorError> {
        let check = check_config;
        check("dt", self.dt, MIN_DT, MAX_DT)?;
        if self.steps_per_frame == 0 || self.steps_per_frame > MAX_STEPS_PER_FRAME {
            return Err(AttractorError::ConfigOutOfRange {
                field: "steps_per_frame",
                value: self.steps_per_frame as f32,
                min: 1.0,
                max: MAX_STEPS_PER_FRAME as f32,
            });
        }
        for (k, &s) in self.sigma.iter().enumerate() {
            check(SIGMA_FIELDS[k], s, 0.0, MAX_SIGMA)?;
        }
        check("max_step", self.max_step, MIN_MAX_STEP, MAX_MAX_STEP)?;
        check("margin", self.margin, 0.0, MAX_MARGIN)?;
        check("bounds.width", self.bounds.width, 1.0, MAX_IMAGE_SIZE)?;
        check("bounds.height", self.bounds.height, 1.0, MAX_IMAGE_SIZE)?;
        check("bounds.max_disp", self.bounds.max_disp, 1.0, MAX_DISPARITY)?;
        Ok(())
    }

    /// Checks that `dt * depth / width_k^2 <= MAX_STIFFNESS` for every well and axis, the
    /// condition for the explicit Euler step not to overshoot a well's bottom. Optional: the
    /// explorer stays bounded without it (the drift cap), but the dynamics are then wrong.
    pub fn check_stability<const K: usize>(
        &self,
        potential: &Potential<K>,
    ) -> Result<(), AttractorError> {
        self.check_stability_deepened(potential, 1.0)
    }

    /// [`check_stability`](Self::check_stability) with every well's depth multiplied by
    /// `depth_scale`: the bound for a potential whose wells
    /// [`Habituation`](habituation::Habituation) may deepen up to
    /// [`HabituationConfig::expected_depth`](habituation::HabituationConfig::expected_depth).
    pub fn check_stability_deepened<const K: usize>(
        &self,
        potential: &Potential<K>,
        depth_scale: f32,
    ) -> Result<(), AttractorError> {
        for (i, w) in potential.wells().iter().enumerate() {
            for (axis, &s) in w.width.iter().enumerate() {
                let stiffness = self.dt * w.depth / (s * s) * depth_scale;
                if !in_range(stiffness, 0.0, MAX_STIFFNESS) {
                    return Err(AttractorError::TooStiff {
                        well: i,
                        axis,
                        stiffness,
                        max: MAX_STIFFNESS,
                    });
                }
            }
        }
        Ok(())
    }
}

impl Default for ExplorerConfig {
    fn default() -> Self {
        Self::DEFAULT_EYE
    }
}

/// What the fallbacks did during the last [`Explorer::step`] or [`Explorer::reset`], for
/// telemetry. A bit set of the associated constants.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct StepFlags(pub u8);

impl StepFlags {
    /// The activity was NaN (treated as 0) or outside `[0, 1]` (clamped).
    pub const ACTIVITY_SANITISED: u8 = 1 << 0;
    /// The drift of a sub-step was non-finite and was dropped (noise only for that sub-step).
    pub const FORCE_NONFINITE: u8 = 1 << 1;
    /// The drift of at least one sub-step was longer than `max_step` and was shortened.
    pub const DRIFT_CAPPED: u8 = 1 << 2;
    /// The state hit the bounds and was clamped.
    pub const STATE_CLAMPED: u8 = 1 << 3;
    /// A non-finite state component (from [`Explorer::reset`]) was replaced by the centre of the
    /// bounds, or a non-finite candidate state was discarded.
    pub const STATE_NONFINITE: u8 = 1 << 4;

    /// `true` when every bit of `bits` is set.
    pub fn contains(self, bits: u8) -> bool {
        self.0 & bits == bits
    }

    /// `true` when no fallback acted.
    pub fn is_clean(self) -> bool {
        self.0 == 0
    }
}

/// The Euler-Maruyama explorer: holds the desired view `x` and advances it one frame at a time.
///
/// Each [`step`](Self::step) runs exactly `steps_per_frame` sub-steps of
/// `x <- clamp(x + cap(f(x) * activity * dt) + sigma * sqrt(dt) * N(0, I))`, drawing exactly
/// four `u32` from the generator per sub-step whatever the parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct Explorer {
    config: ExplorerConfig,
    sigma_sqrt_dt: Vector3<f32>,
    x: Vector3<f32>,
    flags: StepFlags,
}

impl Explorer {
    /// An explorer at `x0` (clamped to the bounds; non-finite components go to the centre).
    pub fn new(config: ExplorerConfig, x0: [f32; 3]) -> Result<Self, AttractorError> {
        config.validate()?;
        let sqrt_dt = libm::sqrtf(config.dt);
        let mut e = Self {
            config,
            sigma_sqrt_dt: Vector3::from(config.sigma) * sqrt_dt,
            x: Vector3::from(config.bounds.center()),
            flags: StepFlags::default(),
        };
        e.reset(x0);
        Ok(e)
    }

    /// The configuration.
    pub fn config(&self) -> &ExplorerConfig {
        &self.config
    }

    /// The current desired view `(x, y, d)`; always finite and inside the bounds.
    pub fn state(&self) -> [f32; 3] {
        [self.x.x, self.x.y, self.x.z]
    }

    /// What the fallbacks did in the last call of [`step`](Self::step) or
    /// [`reset`](Self::reset).
    pub fn last_flags(&self) -> StepFlags {
        self.flags
    }

    /// Moves the state to `x` (clamped to the bounds; a non-finite component is replaced by the
    /// centre of the bounds on that axis and flagged).
    pub fn reset(&mut self, x: [f32; 3]) {
        let mut flags = 0u8;
        let x = Vector3::from(x);
        if !all_finite(&x) {
            flags |= StepFlags::STATE_NONFINITE;
        }
        let center = Vector3::from(self.config.bounds.center());
        let v = x.zip_map(&center, |c, m| if c.is_finite() { c } else { m });
        let (clamped, hit) = clamp_box(v, &self.config.bounds, self.config.margin);
        if hit {
            flags |= StepFlags::STATE_CLAMPED;
        }
        self.x = clamped;
        self.flags = StepFlags(flags);
    }

    /// Advances one frame: exactly `steps_per_frame` sub-steps at the given `activity`
    /// (NaN is treated as 0, values outside `[0, 1]` are clamped; both are flagged). Returns the
    /// new state, always finite and inside the bounds.
    pub fn step<const K: usize, R: RngCore + ?Sized>(
        &mut self,
        potential: &Potential<K>,
        activity: f32,
        rng: &mut R,
    ) -> [f32; 3] {
        self.step_scaled(potential, &[1.0; K], activity, rng)
    }

    /// [`step`](Self::step) with each well's depth multiplied by `depth_scale` (from
    /// [`Habituation::scales`]; each in `[0, habituation::MAX_EXPECTED_DEPTH]`, a
    /// non-finite or out-of-range scale is clamped, NaN counts as 1).
    pub fn step_scaled<const K: usize, R: RngCore + ?Sized>(
        &mut self,
        potential: &Potential<K>,
        depth_scale: &[f32; K],
        activity: f32,
        rng: &mut R,
    ) -> [f32; 3] {
        let scale = depth_scale.map(|k| {
            if k.is_nan() {
                1.0
            } else {
                k.clamp(0.0, habituation::MAX_EXPECTED_DEPTH)
            }
        });
        let mut flags = 0u8;
        let a = if activity.is_nan() {
            flags |= StepFlags::ACTIVITY_SANITISED;
            0.0
        } else if !(0.0..=1.0).contains(&activity) {
            flags |= StepFlags::ACTIVITY_SANITISED;
            activity.clamp(0.0, 1.0)
        } else {
            activity
        };
        let gain = a * self.config.dt;
        let max_step = self.config.max_step;
        for _ in 0..self.config.steps_per_frame {
            let mut drift = potential.gradient_scaled(&self.x, &scale) * (-gain);
            if !all_finite(&drift) {
                flags |= StepFlags::FORCE_NONFINITE;
                drift = Vector3::zeros();
            }
            if cap_length(&mut drift, max_step) {
                flags |= StepFlags::DRIFT_CAPPED;
            }
            let (n0, n1) = normal_pair(rng);
            let (n2, _) = normal_pair(rng);
            let noise = Vector3::new(n0, n1, n2).component_mul(&self.sigma_sqrt_dt);
            let candidate = self.x + drift + noise;
            if !all_finite(&candidate) {
                // Unreachable with validated parameters (every term is bounded); keep the state.
                flags |= StepFlags::STATE_NONFINITE;
                continue;
            }
            let (clamped, hit) = clamp_box(candidate, &self.config.bounds, self.config.margin);
            if hit {
                flags |= StepFlags::STATE_CLAMPED;
            }
            self.x = clamped;
        }
        self.flags = StepFlags(flags);
        self.state()
    }
}

pub(crate) fn all_finite(v: &Vector3<f32>) -> bool {
    v.iter().all(|c| c.is_finite())
}

/// Shortens `v` to Euclidean length `max` if it is longer; `true` if it did. Overflow-safe: the
/// length is computed on `v` scaled by its largest component.
pub(crate) fn cap_length(v: &mut Vector3<f32>, max: f32) -> bool {
    let m = v.amax();
    if m <= max / 1.75 {
        // |v| <= sqrt(3) * m < max: nothing to do (fast path, no square root needed).
        return false;
    }
    let u = *v / m;
    let len_u = libm::sqrtf(u.dot(&u));
    let len = len_u * m;
    if len > max {
        *v = u * (max / len_u);
        true
    } else {
        false
    }
}

pub(crate) fn clamp_box(v: Vector3<f32>, b: &Bounds, margin: f32) -> (Vector3<f32>, bool) {
    let upper = Vector3::from(b.upper());
    let out = v.zip_map(&upper, |c, u| c.clamp(margin * u, (1.0 - margin) * u));
    (out, out != v)
}

/// Two independent standard normal deviates by the Box-Muller transform from two `u32` draws.
/// `u1` lies in `(0, 1]` (24-bit grid), so the logarithm is finite and `|z| <= 5.77`.
pub(crate) fn normal_pair<R: RngCore + ?Sized>(rng: &mut R) -> (f32, f32) {
    const SCALE: f32 = 1.0 / 16_777_216.0;
    let u1 = ((rng.next_u32() >> 8) as f32 + 1.0) * SCALE;
    let u2 = (rng.next_u32() >> 8) as f32 * SCALE;
    let r = libm::sqrtf(-2.0 * libm::logf(u1));
    let (s, c) = libm::sincosf(core::f32::consts::TAU * u2);
    (r * c, r * s)
}
