//! Activity: how good the current field of view is, in `[0, 1]`.
//!
//! The attractor explorer ([`crate::attractor`]) multiplies the drift by the activity: a good
//! view (high activity) keeps the desired view in its well, a poor one lets it wander. The
//! activity combines three scores, each in `[0, 1]`:
//!
//! * **posture**: the surgeon's comfort from six joint angles of the ergonomic sensors, a
//!   continuous RULA-like score (each joint's RULA band interpolated linearly between the band
//!   limits, normalised to a discomfort in `[0, 1]`; the posture discomfort is the average of the
//!   mean and the worst joint; comfort is one minus that);
//! * **depth**: 1 while the tip's disparity lies inside the preferred band, falling off as a
//!   Gaussian of the distance outside it;
//! * **tracking**: the tracker's confidence times how centred the tip is (1 inside the central
//!   zone, falling linearly to 0 at the image edge).
//!
//! `raw = posture^(wp/W) * depth^(wd/W) * tracking^(wt/W)` (a weighted geometric mean,
//! `W = wp + wd + wt`): any one poor factor lowers the activity. The reported activity is `raw`
//! smoothed by a first-order low-pass with time constant `smoothing_tau_us`, advanced by the
//! real time elapsed between calls (`alpha = 1 - exp(-dt / tau)`).
//!
//! Fallbacks (each flagged in [`ActivityFlags`] for telemetry):
//! * posture missing (never received), stale (newest sample older than `stale_after_us`) or
//!   invalid (no usable joint): the posture score is `fallback_posture_score`;
//! * tip lost (`None`), invalid (non-finite field, disparity outside `[0, max_disp]`) or the view
//!   geometry invalid: depth and tracking scores are reported as 0 and `raw` is
//!   `fallback_activity`;
//! * the clock going backwards: the filter holds its value.
//!
//! NaN never propagates: every input is checked before use and the output is always finite and
//! in `[0, 1]`.

use core::fmt;

mod comfort;
pub use comfort::*;

/// Number of joints in a posture sample.
pub const JOINTS: usize = 6;
/// Index of neck flexion (+) / extension (-) in [`PostureSample::angles_deg`].
pub const NECK_FLEXION: usize = 0;
/// Index of neck rotation (either sign).
pub const NECK_ROTATION: usize = 1;
/// Index of trunk flexion (+) / extension (-).
pub const TRUNK_FLEXION: usize = 2;
/// Index of shoulder abduction (either sign).
pub const SHOULDER_ABDUCTION: usize = 3;
/// Index of elbow flexion (0 = straight arm).
pub const ELBOW_FLEXION: usize = 4;
/// Index of wrist flexion / extension (either sign).
pub const WRIST_FLEXION: usize = 5;
/// Names of the joints, in wire order.
pub const JOINT_NAMES: [&str; JOINTS] = [
    "neck_flexion",
    "neck_rotation",
    "trunk_flexion",
    "shoulder_abduction",
    "elbow_flexion",
    "wrist_flexion",
];
/// Largest plausible joint angle magnitude, degrees; beyond it a joint reading is invalid.
pub const MAX_ANGLE_DEG: f32 = 180.0;

/// One reading of the ergonomic sensors.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PostureSample {
    /// When the sensors measured it, microseconds on the controller's clock.
    pub timestamp_us: u64,
    /// Joint angles in degrees, in the order `[neck_flexion, neck_rotation, trunk_flexion,
    /// shoulder_abduction, elbow_flexion, wrist_flexion]`.
    pub angles_deg: [f32; JOINTS],
    /// Bit `j` set when joint `j` was measured.
    pub valid: u8,
}

impl PostureSample {
    /// All six joints measured.
    pub const ALL_VALID: u8 = 0b11_1111;

    /// A sample from the wire format (centidegrees).
    pub fn from_centidegrees(timestamp_us: u64, centideg: [i32; JOINTS], valid: u8) -> Self {
        Self {
            timestamp_us,
            angles_deg: centideg.map(|c| c as f32 * 0.01),
            valid,
        }
    }
}

/// The tracked instrument tip in the left image.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TipObservation {
    /// Column, pixels.
    pub x: f32,
    /// Row, pixels.
    pub y: f32,
    /// Disparity.
    pub d: f32,
    /// Tracking confidence in `[0, 1]` (values outside are clamped).
    pub confidence: f32,
}

/// Size of the left image and the disparity range.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ViewGeometry {
    /// Width, pixels.
    pub width: f32,
    /// Height, pixels.
    pub height: f32,
    /// Largest disparity.
    pub max_disp: f32,
}

impl ViewGeometry {
    /// One eye of the default 1920x1080 side-by-side frame, disparities 0..128.
    pub const DEFAULT_EYE: ViewGeometry = ViewGeometry {
        width: 960.0,
        height: 1080.0,
        max_disp: 128.0,
    };

    fn is_valid(&self) -> bool {
        [self.width, self.height, self.max_disp]
            .iter()
            .all(|v| v.is_finite() && *v > 0.0)
    }
}

/// Parameters of the activity estimator.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ActivityConfig {
    /// A posture sample older than this is stale, `[1_000, 10_000_000]` us.
    pub stale_after_us: u64,
    /// Preferred disparity band `[low, high]`, `0 <= low <= high <= 4096`.
    pub depth_band: [f32; 2],
    /// Standard deviation of the Gaussian fall-off outside the band, `[0.1, 1000]` disparities.
    pub depth_falloff: f32,
    /// Half-size of the central zone where centring scores 1, as a fraction of the half-image,
    /// `[0, 0.95]`.
    pub central_zone: f32,
    /// Time constant of the low-pass on the activity, `[0, 60_000_000]` us (0: no smoothing).
    pub smoothing_tau_us: u64,
    /// Exponents of the weighted geometric mean `[posture, depth, tracking]`, each `[0, 10]`,
    /// with a positive sum.
    pub weights: [f32; 3],
    /// Posture score used while the posture is missing, stale or invalid, `[0, 1]`.
    pub fallback_posture_score: f32,
    /// Raw activity used while the tip is lost or invalid, `[0, 1]`.
    pub fallback_activity: f32,
}

impl ActivityConfig {
    /// Defaults matching [`crate::attractor::Well::DEFAULT_VIEW`] (working disparity 48).
    pub const DEFAULT: ActivityConfig = ActivityConfig {
        stale_after_us: 200_000,
        depth_band: [36.0, 60.0],
        depth_falloff: 12.0,
        central_zone: 0.5,
        smoothing_tau_us: 500_000,
        weights: [1.0, 1.0, 1.0],
        fallback_posture_score: 0.5,
        fallback_activity: 0.0,
    };

    /// Checks every field against its range.
    pub fn validate(&self) -> Result<(), ActivityError> {
        let (band, w) = (self.depth_band, self.weights);
        let sum: f32 = w.iter().sum();
        use crate::control::RangeValue as _;
        crate::control::check_ranges(&[
            (
                "stale_after_us",
                self.stale_after_us.range_value(),
                1e3,
                1e7,
            ),
            ("depth_band[0]", band[0].range_value(), 0.0, 4096.0),
            (
                "depth_band[1]",
                band[1].range_value(),
                band[0].range_value(),
                4096.0,
            ),
            (
                "depth_falloff",
                self.depth_falloff.range_value(),
                0.1,
                1000.0,
            ),
            ("central_zone", self.central_zone.range_value(), 0.0, 0.95),
            (
                "smoothing_tau_us",
                self.smoothing_tau_us.range_value(),
                0.0,
                6e7,
            ),
            ("weights[0]", w[0].range_value(), 0.0, 10.0),
            ("weights[1]", w[1].range_value(), 0.0, 10.0),
            ("weights[2]", w[2].range_value(), 0.0, 10.0),
            ("weights (sum)", sum.range_value(), 1e-3, 30.0),
            (
                "fallback_posture_score",
                self.fallback_posture_score.range_value(),
                0.0,
                1.0,
            ),
            (
                "fallback_activity",
                self.fallback_activity.range_value(),
                0.0,
                1.0,
            ),
        ])
        .map_err(|e| ActivityError::OutOfRange {
            field: e.key,
            value: e.value,
            min: e.min,
            max: e.max,
        })?;
        Ok(())
    }
}

impl Default for ActivityConfig {
    fn default() -> Self {
        Self::DEFAULT
    }
}

/// Why an activity configuration was rejected.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ActivityError {
    /// A field is non-finite or outside its range.
    OutOfRange {
        /// The field.
        field: &'static str,
        /// The value given.
        value: f64,
        /// Smallest allowed value.
        min: f64,
        /// Largest allowed value.
        max: f64,
    },
}

impl fmt::Display for ActivityError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::OutOfRange {
                field,
                value,
                min,
                max,
            } => write!(
                f,
                "activity config: {field} = {value} is outside the allowed range [{min}, {max}]"
            ),
        }
    }
}

impl core::error::Error for ActivityError {}

/// Which fallbacks acted in one update, for telemetry. A bit set of the associated constants.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ActivityFlags(pub u16);

impl ActivityFlags {
    /// No posture sample has ever been received.
    pub const SENSOR_MISSING: u16 = 1 << 0;
    /// The newest posture sample is older than `stale_after_us`.
    pub const SENSOR_STALE: u16 = 1 << 1;
    /// At least one joint marked valid had a NaN, infinite or out-of-range angle (ignored).
    pub const SENSOR_INVALID: u16 = 1 << 2;
    /// Fewer than six joints were usable (the score uses the rest).
    pub const POSTURE_PARTIAL: u16 = 1 << 3;
    /// The posture score is the fallback (missing, stale, or no usable joint).
    pub const POSTURE_FALLBACK: u16 = 1 << 4;
    /// No tip observation this frame (tracking lost).
    pub const TIP_LOST: u16 = 1 << 5;
    /// The tip observation had a non-finite field or a disparity outside `[0, max_disp]`
    /// (treated as lost).
    pub const TIP_INVALID: u16 = 1 << 6;
    /// The view geometry was non-finite or not positive (the tip is treated as lost).
    pub const VIEW_INVALID: u16 = 1 << 7;
    /// `now_us` was earlier than the previous update's (the filter held its value).
    pub const CLOCK_BACKWARDS: u16 = 1 << 8;

    /// `true` when every bit of `bits` is set.
    pub fn contains(self, bits: u16) -> bool {
        self.0 & bits == bits
    }

    /// `true` when no fallback acted.
    pub fn is_clean(self) -> bool {
        self.0 == 0
    }
}

/// The outcome of one [`ActivityEstimator::update`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ActivityReport {
    /// The smoothed activity in `[0, 1]`: feed this to the explorer.
    pub activity: f32,
    /// The unsmoothed combination of the three scores (or `fallback_activity`).
    pub raw_activity: f32,
    /// Posture comfort in `[0, 1]` (1 = neutral posture).
    pub posture_score: f32,
    /// Depth score in `[0, 1]` (0 when the tip is lost).
    pub depth_score: f32,
    /// Tracking score in `[0, 1]` (0 when the tip is lost).
    pub tracking_score: f32,
    /// Which fallbacks acted.
    pub flags: ActivityFlags,
}

/// The activity estimator: holds the newest posture sample and the low-pass state.
#[derive(Debug, Clone, PartialEq)]
pub struct ActivityEstimator {
    config: ActivityConfig,
    posture: Option<PostureSample>,
    smoothed: Option<f32>,
    last_us: u64,
}

/// A piecewise-linear RULA-like band table: `(angle in degrees, RULA score)` with increasing
/// angles; clamped outside.
type Table = &'static [(f32, f32)];
impl ActivityEstimator {
    /// An estimator with a validated configuration.
    pub fn new(config: ActivityConfig) -> Result<Self, ActivityError> {
        config.validate()?;
        Ok(Self {
            config,
            posture: None,
            smoothed: None,
            last_us: 0,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &ActivityConfig {
        &self.config
    }

    /// Forgets the held posture sample and the filter state.
    pub fn reset(&mut self) {
        self.posture = None;
        self.smoothed = None;
        self.last_us = 0;
    }

    /// The depth score of disparity `d` (0 for a non-finite `d`).
    pub fn depth_score(&self, d: f32) -> f32 {
        if !d.is_finite() {
            return 0.0;
        }
        let [lo, hi] = self.config.depth_band;
        let dist = if d < lo {
            lo - d
        } else if d > hi {
            d - hi
        } else {
            return 1.0;
        };
        let z = dist / self.config.depth_falloff;
        libm::expf(-0.5 * z * z).clamp(0.0, 1.0)
    }

    /// The centring factor of `(x, y)` in `view` (0 for non-finite coordinates or an invalid
    /// geometry).
    pub fn centring(&self, x: f32, y: f32, view: &ViewGeometry) -> f32 {
        if !(x.is_finite() && y.is_finite() && view.is_valid()) {
            return 0.0;
        }
        let hw = 0.5 * view.width;
        let hh = 0.5 * view.height;
        let r = (libm::fabsf(x - hw) / hw).max(libm::fabsf(y - hh) / hh);
        let z = self.config.central_zone;
        let c = (1.0 - r) / (1.0 - z);
        if c.is_finite() {
            c.clamp(0.0, 1.0)
        } else {
            0.0
        }
    }

    /// One update per frame. `posture` is the newest sensor sample if one arrived since the last
    /// call (the estimator keeps the newest one it has seen and uses it until it goes stale);
    /// `tip` is `None` when tracking is lost.
    pub fn update(
        &mut self,
        now_us: u64,
        posture: Option<&PostureSample>,
        tip: Option<&TipObservation>,
        view: ViewGeometry,
    ) -> ActivityReport {
        let cfg = self.config;
        let mut flags = 0u16;

        // (a) Posture.
        if let Some(p) = posture
            && self
                .posture
                .is_none_or(|held| p.timestamp_us >= held.timestamp_us)
        {
            self.posture = Some(*p);
        }
        let posture_score = match self.posture {
            None => {
                flags |= ActivityFlags::SENSOR_MISSING | ActivityFlags::POSTURE_FALLBACK;
                cfg.fallback_posture_score
            }
            Some(p) if now_us.saturating_sub(p.timestamp_us) > cfg.stale_after_us => {
                flags |= ActivityFlags::SENSOR_STALE | ActivityFlags::POSTURE_FALLBACK;
                cfg.fallback_posture_score
            }
            Some(p) => {
                let (score, n, invalid) = posture_comfort(&p);
                if invalid {
                    flags |= ActivityFlags::SENSOR_INVALID;
                }
                if n < JOINTS {
                    flags |= ActivityFlags::POSTURE_PARTIAL;
                }
                score.unwrap_or_else(|| {
                    flags |= ActivityFlags::POSTURE_FALLBACK;
                    cfg.fallback_posture_score
                })
            }
        };

        // (b), (c) Depth and tracking.
        let usable_tip = match tip {
            None => {
                flags |= ActivityFlags::TIP_LOST;
                None
            }
            Some(_) if !view.is_valid() => {
                flags |= ActivityFlags::VIEW_INVALID | ActivityFlags::TIP_LOST;
                None
            }
            Some(t)
                if !(t.x.is_finite()
                    && t.y.is_finite()
                    && t.d.is_finite()
                    && t.confidence.is_finite()
                    && t.d >= 0.0
                    && t.d <= view.max_disp) =>
            {
                flags |= ActivityFlags::TIP_INVALID | ActivityFlags::TIP_LOST;
                None
            }
            Some(t) => Some(*t),
        };
        let (depth_score, tracking_score, raw) = match usable_tip {
            None => (0.0, 0.0, cfg.fallback_activity),
            Some(t) => {
                let depth = self.depth_score(t.d);
                let tracking = t.confidence.clamp(0.0, 1.0) * self.centring(t.x, t.y, &view);
                let [wp, wd, wt] = cfg.weights;
                let w = wp + wd + wt;
                let raw = libm::powf(posture_score, wp / w)
                    * libm::powf(depth, wd / w)
                    * libm::powf(tracking, wt / w);
                (depth, tracking, raw)
            }
        };
        let raw = if raw.is_finite() {
            raw.clamp(0.0, 1.0)
        } else {
            cfg.fallback_activity
        };

        // Smoothing.
        let activity = match self.smoothed {
            None => raw,
            Some(prev) if now_us < self.last_us => {
                flags |= ActivityFlags::CLOCK_BACKWARDS;
                prev
            }
            Some(prev) => {
                let dt = now_us - self.last_us;
                let alpha = if cfg.smoothing_tau_us == 0 {
                    1.0
                } else {
                    // Ratio capped so the f32 conversion stays exact enough and expf(-50) ~ 0.
                    let ratio = (dt as f64 / cfg.smoothing_tau_us as f64).min(50.0) as f32;
                    1.0 - libm::expf(-ratio)
                };
                prev + alpha * (raw - prev)
            }
        };
        let activity = if activity.is_finite() {
            activity.clamp(0.0, 1.0)
        } else {
            raw
        };
        self.smoothed = Some(activity);
        self.last_us = self.last_us.max(now_us);

        ActivityReport {
            activity,
            raw_activity: raw,
            posture_score,
            depth_score,
            tracking_score,
            flags: ActivityFlags(flags),
        }
    }
}

#[cfg(test)]
mod tests;
