//! The supervisor's limits and timeouts, and their validation.

use autoscope_protocol::robot::Limits;

use crate::control::RangeError;

/// What the supervisor does when the console falls silent while armed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ConsoleLossPolicy {
    /// Stop and hold until the console is heard again (then N consistent frames).
    Hold,
    /// Keep going (for set-ups whose e-stop does not depend on the console).
    Continue,
}

/// Parameters of the supervisor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SafetyConfig {
    /// The frame period, us (5 ms..=200 ms).
    pub frame_period_us: u64,
    /// A frame older than this many periods stops the robot (1..=10; default 2).
    pub max_frame_age_periods: u32,
    /// No robot reply for this long: STOP and fault, us (10 ms..=1 s; default 100 ms). The
    /// check is predictive: it trips when the reply age would pass the timeout before the next
    /// check (see [`PollInputs::horizon_us`]), so STOP goes out no later than the timeout.
    pub robot_reply_timeout_us: u64,
    /// Consecutive consistent frames before tracking (re)starts (1..=60).
    pub resume_frames: u32,
    /// Longest motion episode before a forced hold, us (100 ms..=30 s). An episode spans
    /// direction changes and pauses shorter than `move_rest_us`.
    pub max_move_us: u64,
    /// A motion episode ends when no move was sent for this long, us (100 ms..=10 s).
    pub move_rest_us: u64,
    /// SET_LIMIT must be acknowledged within this time after arming, us (10 ms..=5 s).
    pub limit_ack_timeout_us: u64,
    /// STOP must be acknowledged within this time, us (10 ms..=5 s; default 500 ms).
    pub stop_ack_timeout_us: u64,
    /// The movable range sent with SET_LIMIT.
    pub limits: Limits,
    /// Tolerance on pan/tilt (millidegrees) and insertion (micrometres) when the robot's
    /// pose is re-checked against the limits (0..=10000).
    pub limit_tolerance: i32,
    /// Highest move speed the supervisor lets out, per mille (1..=1000).
    pub max_speed: u16,
    /// No console frame for this long while armed: the console-loss policy applies, us
    /// (100 ms..=60 s; default 2 s).
    pub console_timeout_us: u64,
    /// What a silent console does.
    pub console_loss: ConsoleLossPolicy,
    /// A joint not commanded for this long must stand still, us (50 ms..=5 s; default 400 ms,
    /// longer than the holder needs to brake from full speed).
    pub settle_us: u64,
    /// How far a joint that should stand may drift before it is a fault: millidegrees or
    /// micrometres (10..=10000; default 200).
    pub drift_tolerance: i32,
}

impl Default for SafetyConfig {
    fn default() -> Self {
        Self {
            frame_period_us: 33_333,
            max_frame_age_periods: 2,
            robot_reply_timeout_us: 100_000,
            resume_frames: 5,
            max_move_us: 4_000_000,
            move_rest_us: 500_000,
            limit_ack_timeout_us: 500_000,
            stop_ack_timeout_us: 500_000,
            limits: Limits {
                pan_mdeg: (-40_000, 40_000),
                tilt_mdeg: (-30_000, 30_000),
                insertion_um: (30_000, 150_000),
            },
            limit_tolerance: 500,
            max_speed: 1000,
            console_timeout_us: 2_000_000,
            console_loss: ConsoleLossPolicy::Hold,
            settle_us: 400_000,
            drift_tolerance: 200,
        }
    }
}

impl SafetyConfig {
    /// Checks every field against its documented range.
    pub fn validate(&self) -> Result<(), RangeError> {
        crate::control::check_fields!("safety.", self, {
            frame_period_us: 5e3 => 2e5,
            max_frame_age_periods: 1.0 => 10.0,
            robot_reply_timeout_us: 1e4 => 1e6,
            resume_frames: 1.0 => 60.0,
            max_move_us: 1e5 => 3e7,
            move_rest_us: 1e5 => 1e7,
            limit_ack_timeout_us: 1e4 => 5e6,
            stop_ack_timeout_us: 1e4 => 5e6,
            limit_tolerance: 0.0 => 1e4,
            max_speed: 1.0 => 1000.0,
            console_timeout_us: 1e5 => 6e7,
            settle_us: 5e4 => 5e6,
            drift_tolerance: 10.0 => 1e4,
        })?;
        let l = &self.limits;
        for (key, (lo, hi)) in [
            ("safety.limits.pan_mdeg", l.pan_mdeg),
            ("safety.limits.tilt_mdeg", l.tilt_mdeg),
            ("safety.limits.insertion_um", l.insertion_um),
        ] {
            if lo > hi {
                return Err(RangeError {
                    key,
                    value: f64::from(lo),
                    min: f64::from(i32::MIN),
                    max: f64::from(hi),
                });
            }
        }
        Ok(())
    }
}
