//! Command selection: from the error between the measured tip and the desired view to one
//! camera move (or none).
//!
//! The errors follow the research: `dx = (xL* - xL) - (d* - d) / 2`, `dy = yL* - yL`,
//! `dz = d* - d` (pixels of the left view and disparity). The half-disparity term in `dx`
//! removes the horizontal shift of the left view that comes with a change of depth (the scope
//! axis lies midway between the two cameras).
//!
//! Rules, in order:
//! 1. Each error is normalised by its dead band: `n = |e| / dead_band`.
//! 2. At rest, an axis may start a move only when `n > 1 + hysteresis`; a moving axis keeps
//!    moving until `n < stop_fraction` (it stops well inside the dead band). Inside the dead
//!    band on every axis the decision is STOP.
//! 3. One axis at a time: the largest `n` wins; a moving axis keeps the turn unless another
//!    axis exceeds it by the factor `switch_ratio`.
//! 4. Speed grows linearly with `n` from `min_speed` to `max_speed` (per mille).
//! 5. A move opposite to the previous move may start only `min_reverse_dwell_us` after the
//!    previous move ended: no chatter around the target.

use autoscope_protocol::decision::SelectReason;
use autoscope_protocol::robot::Direction;

/// The error between the measured tip and the desired view.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ViewError {
    /// `dx = (xL* - xL) - (d* - d)/2`, pixels.
    pub dx: f32,
    /// `dy = yL* - yL`, pixels.
    pub dy: f32,
    /// `dz = d* - d`, disparity pixels.
    pub dz: f32,
}

impl ViewError {
    /// The research's error from the tip `x* = (xL*, yL*, d*)` and the desired `x`.
    pub fn between(tip: [f32; 3], desired: [f32; 3]) -> Self {
        let dz = tip[2] - desired[2];
        Self {
            dx: (tip[0] - desired[0]) - dz / 2.0,
            dy: tip[1] - desired[1],
            dz,
        }
    }

    fn is_finite(&self) -> bool {
        self.dx.is_finite() && self.dy.is_finite() && self.dz.is_finite()
    }
}

/// Parameters of command selection (see the module rules).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlConfig {
    /// Dead band of `dx` and `dy`, pixels (1..=500).
    pub dead_band_px: f32,
    /// Dead band of `dz`, disparity pixels (0.5..=100).
    pub dead_band_disp: f32,
    /// Extra margin to start a move, as a fraction of the dead band (0..=2).
    pub hysteresis: f32,
    /// A moving axis stops below this fraction of its dead band (0.05..=1).
    pub stop_fraction: f32,
    /// Another axis takes over a moving one only when larger by this factor (1..=4).
    pub switch_ratio: f32,
    /// Speed at the start threshold, per mille (1..=1000).
    pub min_speed: u16,
    /// Speed at `full_speed_at` dead bands and beyond, per mille (min_speed..=1000).
    pub max_speed: u16,
    /// Normalised error that commands `max_speed` (> 1 + hysteresis, <= 100).
    pub full_speed_at: f32,
    /// Minimum time between the end of a move and a move the opposite way, us (0..=5 s).
    pub min_reverse_dwell_us: u64,
}

impl Default for ControlConfig {
    fn default() -> Self {
        Self {
            dead_band_px: 40.0,
            dead_band_disp: 6.0,
            hysteresis: 0.25,
            stop_fraction: 0.35,
            switch_ratio: 1.5,
            min_speed: 150,
            max_speed: 700,
            full_speed_at: 5.0,
            min_reverse_dwell_us: 300_000,
        }
    }
}

/// A configuration value outside its range.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RangeError {
    /// The parameter's name.
    pub key: &'static str,
    /// The value given.
    pub value: f64,
    /// Smallest allowed value.
    pub min: f64,
    /// Largest allowed value.
    pub max: f64,
}

impl core::fmt::Display for RangeError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(
            f,
            "{} = {} is outside the allowed range {}..={}",
            self.key, self.value, self.min, self.max
        )
    }
}

/// A configuration value that range checks read as `f64` (exactly, for every value a
/// configuration holds).
pub(crate) trait RangeValue: Copy {
    /// The value as `f64`.
    fn range_value(self) -> f64;
}

macro_rules! range_value_from {
    ($($t:ty),*) => {$(
        impl RangeValue for $t {
            fn range_value(self) -> f64 {
                f64::from(self)
            }
        }
    )*};
}
range_value_from!(f32, f64, u8, u16, u32, i32);

impl RangeValue for u64 {
    fn range_value(self) -> f64 {
        // Configured durations and counts are far below 2^53, where the conversion is exact.
        self as f64
    }
}

/// Range checks of a configuration's fields, in order, each keyed by `prefix` and the
/// field's name: `check_fields!("control.", self, { dead_band_px: 1.0 => 500.0, ... })`.
/// The first value outside its inclusive range (or not a number) is the [`RangeError`].
macro_rules! check_fields {
    ($prefix:literal, $cfg:expr, { $($field:ident: $min:expr => $max:expr),* $(,)? }) => {
        $crate::control::check_ranges(&[$((
            concat!($prefix, stringify!($field)),
            $crate::control::RangeValue::range_value($cfg.$field),
            $min,
            $max,
        )),*])
    };
}

pub(crate) use check_fields;

/// One range check: the key, the value, and the inclusive bounds.
pub(crate) type RangeCheck = (&'static str, f64, f64, f64);

/// Runs `checks` in order; the first value outside its range (or not a number) is the error.
pub(crate) fn check_ranges(checks: &[RangeCheck]) -> Result<(), RangeError> {
    checks
        .iter()
        .try_for_each(|&(key, value, min, max)| check_range(key, value, min, max))
}

/// Checks `min <= value <= max` (and that `value` is a number).
pub fn check_range(key: &'static str, value: f64, min: f64, max: f64) -> Result<(), RangeError> {
    if value >= min && value <= max {
        Ok(())
    } else {
        Err(RangeError {
            key,
            value,
            min,
            max,
        })
    }
}

impl ControlConfig {
    /// Checks every field against its documented range.
    pub fn validate(&self) -> Result<(), RangeError> {
        check_fields!("control.", self, {
            dead_band_px: 1.0 => 500.0,
            dead_band_disp: 0.5 => 100.0,
            hysteresis: 0.0 => 2.0,
            stop_fraction: 0.05 => 1.0,
            switch_ratio: 1.0 => 4.0,
            min_speed: 1.0 => 1000.0,
            max_speed: f64::from(self.min_speed) => 1000.0,
            full_speed_at: f64::from(1.0 + self.hysteresis) + 1e-3 => 100.0,
            min_reverse_dwell_us: 0.0 => 5e6,
        })
    }
}

/// What command selection asks for this cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Decision {
    /// Hold still.
    Stop,
    /// Move this way at this speed (per mille).
    Move {
        /// Direction.
        direction: Direction,
        /// Speed, per mille.
        speed: u16,
    },
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Axis {
    X,
    Y,
    Z,
}

/// Command selection with its memory (the moving axis, the last move and when it ended).
#[derive(Debug, Clone)]
pub struct CommandSelector {
    config: ControlConfig,
    moving: Option<Direction>,
    last_move: Option<Direction>,
    last_move_end_us: u64,
    /// The rule behind the last decision (the cycle's decision record).
    reason: SelectReason,
}

impl CommandSelector {
    /// A selector at rest. The configuration should be validated first.
    pub fn new(config: ControlConfig) -> Self {
        Self {
            config,
            moving: None,
            last_move: None,
            last_move_end_us: 0,
            reason: SelectReason::NoTip,
        }
    }

    /// The configuration in use.
    pub fn config(&self) -> &ControlConfig {
        &self.config
    }

    /// Replaces the configuration (keeps the motion memory).
    pub fn set_config(&mut self, config: ControlConfig) {
        self.config = config;
    }

    /// Forgets the current move (e.g. after the supervisor stopped the robot), as if it
    /// ended at `now_us`.
    pub fn halt(&mut self, now_us: u64) {
        if let Some(d) = self.moving.take() {
            self.last_move = Some(d);
            self.last_move_end_us = now_us;
        }
    }

    /// The move in progress, if any.
    pub fn moving(&self) -> Option<Direction> {
        self.moving
    }

    /// The rule behind the last [`CommandSelector::decide`] (module rules 1 to 5).
    pub fn reason(&self) -> SelectReason {
        self.reason
    }

    fn direction(axis: Axis, e: f32) -> Direction {
        match axis {
            // Tip right of the desired position: pan right so the scene shifts left.
            Axis::X if e > 0.0 => Direction::Right,
            Axis::X => Direction::Left,
            // Tip below the desired position (y grows downwards): tilt down.
            Axis::Y if e > 0.0 => Direction::Down,
            Axis::Y => Direction::Up,
            // Tip closer than desired (larger disparity): withdraw.
            Axis::Z if e > 0.0 => Direction::Back,
            Axis::Z => Direction::Forward,
        }
    }

    fn axis_of(d: Direction) -> Axis {
        match d {
            Direction::Left | Direction::Right => Axis::X,
            Direction::Up | Direction::Down => Axis::Y,
            Direction::Forward | Direction::Back => Axis::Z,
        }
    }

    /// Decides the command for this cycle. A non-finite error gives `Stop`.
    pub fn decide(&mut self, now_us: u64, err: ViewError) -> Decision {
        let c = self.config;
        if !err.is_finite() {
            self.halt(now_us);
            self.reason = SelectReason::NotFinite;
            return Decision::Stop;
        }
        let norm = [
            (Axis::X, err.dx, libm::fabsf(err.dx) / c.dead_band_px),
            (Axis::Y, err.dy, libm::fabsf(err.dy) / c.dead_band_px),
            (Axis::Z, err.dz, libm::fabsf(err.dz) / c.dead_band_disp),
        ];
        let start = 1.0 + c.hysteresis;
        let current = self.moving.map(Self::axis_of);

        // The best axis allowed to start a move.
        let mut best: Option<(Axis, f32, f32)> = None;
        for (axis, e, n) in norm {
            let threshold = if Some(axis) == current {
                c.stop_fraction
            } else {
                start
            };
            if n > threshold && best.is_none_or(|(_, _, bn)| n > bn) {
                best = Some((axis, e, n));
            }
        }
        // The moving axis keeps its turn unless clearly overtaken.
        let mut kept = false;
        if let (Some(cur), Some((axis, _, n))) = (current, best)
            && axis != cur
            && let Some(&(_, ce, cn)) = norm.iter().find(|(a, _, _)| *a == cur)
            && cn > c.stop_fraction
            && n < cn * c.switch_ratio
        {
            best = Some((cur, ce, cn));
            kept = true;
        }

        let Some((axis, e, n)) = best else {
            self.reason = if current.is_some() {
                SelectReason::Settled
            } else if norm.iter().any(|&(_, _, n)| n > 1.0) {
                SelectReason::Hysteresis
            } else {
                SelectReason::DeadBand
            };
            self.halt(now_us);
            return Decision::Stop;
        };
        let direction = Self::direction(axis, e);
        if self.moving != Some(direction) {
            // A new move: no reversal before the dwell time has passed.
            let reversing = self.moving.or(self.last_move) == Some(direction.opposite());
            let since_end = now_us.saturating_sub(self.last_move_end_us);
            if reversing && (self.moving.is_some() || since_end < c.min_reverse_dwell_us) {
                self.halt(now_us);
                self.reason = SelectReason::ReverseDwell;
                return Decision::Stop;
            }
            self.reason = SelectReason::Start;
            if let Some(prev) = self.moving {
                self.last_move = Some(prev);
                self.last_move_end_us = now_us;
                self.reason = SelectReason::AxisSwitch;
            }
            self.moving = Some(direction);
        } else {
            self.reason = if kept {
                SelectReason::AxisKept
            } else {
                SelectReason::Continue
            };
        }
        Decision::Move {
            direction,
            speed: self.speed(n),
        }
    }

    fn speed(&self, n: f32) -> u16 {
        let c = &self.config;
        let start = 1.0 + c.hysteresis;
        let t = ((n - start) / (c.full_speed_at - start)).clamp(0.0, 1.0);
        let lo = f32::from(c.min_speed);
        let hi = f32::from(c.max_speed);
        let s = lo + t * (hi - lo);
        (s as u16).clamp(c.min_speed, c.max_speed)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn err(dx: f32, dy: f32, dz: f32) -> ViewError {
        ViewError { dx, dy, dz }
    }

    fn dir(d: Decision) -> Option<Direction> {
        match d {
            Decision::Move { direction, .. } => Some(direction),
            Decision::Stop => None,
        }
    }

    #[test]
    fn research_error_terms() {
        // Tip 10 px right and 4 disparity closer than desired.
        let e = ViewError::between([110.0, 50.0, 24.0], [100.0, 60.0, 20.0]);
        assert_eq!(e, err(8.0, -10.0, 4.0));
    }

    #[test]
    fn signs_map_to_directions() {
        let cases = [
            (err(100.0, 0.0, 0.0), Direction::Right),
            (err(-100.0, 0.0, 0.0), Direction::Left),
            (err(0.0, 100.0, 0.0), Direction::Down),
            (err(0.0, -100.0, 0.0), Direction::Up),
            (err(0.0, 0.0, 20.0), Direction::Back),
            (err(0.0, 0.0, -20.0), Direction::Forward),
        ];
        for (e, want) in cases {
            let mut s = CommandSelector::new(ControlConfig::default());
            assert_eq!(dir(s.decide(0, e)), Some(want), "{e:?}");
        }
    }

    #[test]
    fn dead_band_and_hysteresis() {
        let c = ControlConfig::default();
        let mut s = CommandSelector::new(c);
        // Inside the start threshold (1.25 dead bands = 50 px): stop.
        assert_eq!(s.decide(0, err(45.0, 0.0, 0.0)), Decision::Stop);
        assert_eq!(
            dir(s.decide(33_000, err(55.0, 0.0, 0.0))),
            Some(Direction::Right)
        );
        // Once moving it keeps moving down to 0.35 dead bands (14 px)...
        assert_eq!(
            dir(s.decide(66_000, err(20.0, 0.0, 0.0))),
            Some(Direction::Right)
        );
        // ...and stops below.
        assert_eq!(s.decide(99_000, err(10.0, 0.0, 0.0)), Decision::Stop);
        // Non-finite input stops.
        assert_eq!(s.decide(120_000, err(f32::NAN, 0.0, 0.0)), Decision::Stop);
    }

    #[test]
    fn one_axis_at_a_time_by_normalised_magnitude() {
        let mut s = CommandSelector::new(ControlConfig::default());
        // dz = 12 is 2 dead bands, dx = 60 is 1.5: depth wins.
        assert_eq!(
            dir(s.decide(0, err(60.0, 0.0, 12.0))),
            Some(Direction::Back)
        );
        // x grows to 2.5 dead bands: not 1.5x the moving axis, depth keeps the turn.
        assert_eq!(
            dir(s.decide(33_000, err(100.0, 0.0, 12.0))),
            Some(Direction::Back)
        );
        // x at 4 dead bands (2x): it takes over.
        assert_eq!(
            dir(s.decide(66_000, err(160.0, 0.0, 12.0))),
            Some(Direction::Right)
        );
    }

    #[test]
    fn each_decision_names_its_rule() {
        use SelectReason::*;
        let mut s = CommandSelector::new(ControlConfig::default());
        // Dead band 40 px and 6 disparities, start at 1.25 dead bands, stop below 0.35.
        let script = [
            (err(30.0, 0.0, 0.0), DeadBand),
            (err(45.0, 0.0, 0.0), Hysteresis),
            (err(60.0, 0.0, 12.0), Start),
            (err(60.0, 0.0, 11.0), Continue),
            (err(100.0, 0.0, 12.0), AxisKept),
            (err(160.0, 0.0, 12.0), AxisSwitch),
            (err(10.0, 0.0, 0.0), Settled),
            (err(-80.0, 0.0, 0.0), ReverseDwell),
            (err(f32::NAN, 0.0, 0.0), NotFinite),
        ];
        for (k, (e, want)) in script.into_iter().enumerate() {
            s.decide(k as u64 * 33_000, e);
            assert_eq!(s.reason(), want, "step {k}: {e:?}");
        }
    }

    #[test]
    fn no_chatter_on_reversal() {
        let mut s = CommandSelector::new(ControlConfig::default());
        assert_eq!(
            dir(s.decide(0, err(80.0, 0.0, 0.0))),
            Some(Direction::Right)
        );
        // Overshoot: the error flips sign at once -> stop, not an immediate reversal.
        assert_eq!(s.decide(33_000, err(-80.0, 0.0, 0.0)), Decision::Stop);
        assert_eq!(s.decide(200_000, err(-80.0, 0.0, 0.0)), Decision::Stop);
        // After the dwell time the reverse move may start.
        assert_eq!(
            dir(s.decide(340_000, err(-80.0, 0.0, 0.0))),
            Some(Direction::Left)
        );
    }

    #[test]
    fn speed_grows_with_error_within_bounds() {
        let c = ControlConfig::default();
        let speed = |dx: f32| {
            let mut s = CommandSelector::new(c);
            match s.decide(0, err(dx, 0.0, 0.0)) {
                Decision::Move { speed, .. } => speed,
                Decision::Stop => 0,
            }
        };
        assert!((c.min_speed..c.min_speed + 5).contains(&speed(50.5)));
        assert!(speed(120.0) > speed(60.0));
        assert_eq!(speed(10_000.0), c.max_speed);
        assert_eq!(speed(f32::INFINITY), 0);
    }

    #[test]
    fn scripted_sequence_has_no_chatter() {
        // A noisy error around the dead band edge never flips direction faster than the
        // dwell time.
        let mut s = CommandSelector::new(ControlConfig::default());
        let mut last: Option<(Direction, u64)> = None;
        let mut x = 1u32;
        for i in 0..2000u64 {
            x = x.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
            let noise = (x >> 8) as f32 / (1u32 << 24) as f32 * 120.0 - 60.0;
            let now = i * 33_333;
            if let Some(d) = dir(s.decide(now, err(noise, 0.0, 0.0))) {
                if let Some((prev, t)) = last
                    && prev == d.opposite()
                {
                    assert!(now - t >= 300_000, "reversal after {} us", now - t);
                }
                last = Some((d, now));
            }
        }
    }

    #[test]
    fn validation_names_key_value_and_range() {
        let c = ControlConfig {
            dead_band_px: 0.0,
            ..ControlConfig::default()
        };
        let e = c.validate().unwrap_err();
        assert_eq!(e.key, "control.dead_band_px");
        assert_eq!((e.min, e.max), (1.0, 500.0));
        assert!(ControlConfig::default().validate().is_ok());
        let nan = ControlConfig {
            hysteresis: f32::NAN,
            ..ControlConfig::default()
        };
        assert!(nan.validate().is_err());
    }
}
