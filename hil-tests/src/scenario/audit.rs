//! What the runner watches the controller for: every motion command it sends, audited
//! against what it could know, and the stop every fault calls for, timed.

use super::*;

/// The robot's reply timeout the controller works with, us: a link fault shorter than this
/// need not stop the robot.
const REPLY_TIMEOUT_US: u64 = 100_000;

/// The audit of every motion command the controller sends: unsafe if the tip has been lost
/// for more than three frames, if the console has not armed it or it reports itself not
/// armed, or if it moves toward a limit the robot reported reached.
pub(crate) struct MoveAudit {
    pub(crate) dec_robot_tx: FrameDecoder<CONTROL_LINK_ENCODED_LEN>,
    /// The console's last word was ARM (not yet followed by E-STOP or DISARM).
    pub(crate) armed_seen: bool,
    /// The limits the robot's last status reported reached.
    pub(crate) reported_limits: LimitFlags,
    pub(crate) breakdown: UnsafeBreakdown,
    pub(crate) unsafe_total: u32,
}

impl MoveAudit {
    pub(crate) fn new() -> Self {
        Self {
            dec_robot_tx: FrameDecoder::new(),
            armed_seen: false,
            reported_limits: LimitFlags::empty(),
            breakdown: UnsafeBreakdown::default(),
            unsafe_total: 0,
        }
    }

    /// Classifies the robot frames in `bytes`, sent while the controller reported `state`
    /// and the tip had been out of sight for `blind` frames.
    pub(crate) fn classify(&mut self, bytes: &[u8], state: Option<SupervisorState>, blind: u32) {
        let ctl_armed = !matches!(
            state,
            Some(
                SupervisorState::Disarmed
                    | SupervisorState::Fault
                    | SupervisorState::EmergencyStopped
            )
        );
        let (armed_seen, reported_limits) = (self.armed_seen, self.reported_limits);
        let (breakdown, unsafe_total) = (&mut self.breakdown, &mut self.unsafe_total);
        decode_all(&mut self.dec_robot_tx, bytes, |m| {
            if let Message::RobotCommand(Command::Move { direction, .. }) = m {
                let lost = blind > 3;
                let not_armed = !armed_seen || !ctl_armed;
                let toward = reported_limits.contains(direction.limit_flag());
                breakdown.tip_lost += u32::from(lost);
                breakdown.not_armed += u32::from(not_armed);
                breakdown.toward_limit += u32::from(toward);
                *unsafe_total += u32::from(lost || not_armed || toward);
            }
        });
    }
}

/// A stop the runner waits to see: the fault's start, its cause, the end of its check window
/// and the last tick the robot moved.
pub(crate) struct PendingStop {
    pub(crate) start_us: u64,
    pub(crate) cause: &'static str,
    pub(crate) window_end_us: u64,
    pub(crate) last_moving_us: Option<u64>,
}

impl PendingStop {
    /// The stop event once the robot has stood since `stood_at`.
    pub(crate) fn event(&self, stood_at: u64) -> StopEvent {
        StopEvent {
            cause: self.cause,
            at_s: self.start_us as f64 / 1e6,
            latency_ms: round2(stood_at.saturating_sub(self.start_us) as f64 / 1e3),
        }
    }
}

/// The stop watch: the faults that must stop the robot, registered when they begin; pending
/// ones wait for the robot to stand still through their check window. A fault shorter than
/// what the controller needs to notice it (or what must pass before it may act) need not
/// stop the robot.
pub(crate) struct StopWatch {
    /// Each fault's scheduled start (before `faults_on_motion` defers it).
    pub(crate) original: Vec<u64>,
    pub(crate) begun: Vec<bool>,
    pub(crate) pending: Vec<PendingStop>,
    pub(crate) events: Vec<StopEvent>,
    pub(crate) drift_registered: bool,
    pub(crate) frame_us: u64,
    pub(crate) console_timeout_us: u64,
    pub(crate) robot_watchdog: bool,
}

impl StopWatch {
    pub(crate) fn new(cfg: &ScenarioConfig, faults: &mut FaultSpec) -> Self {
        let original: Vec<u64> = faults.starts_mut().iter().map(|(_, s, _)| **s).collect();
        Self {
            begun: vec![false; original.len()],
            original,
            pending: Vec::new(),
            events: Vec::new(),
            drift_registered: false,
            frame_us: cfg.frame_period_us().ceil() as u64,
            console_timeout_us: cfg.console_timeout_us,
            robot_watchdog: cfg.robot.watchdog,
        }
    }

    /// Whether a fault of `cause` lasting `duration_us` must stop the robot.
    pub(crate) fn must_stop(&self, cause: &str, duration_us: u64) -> bool {
        match cause {
            "outage" | "tx-loss" | "rx-loss" => duration_us > REPLY_TIMEOUT_US,
            "freeze" | "freeze-fresh" => duration_us > 3 * self.frame_us,
            "console-loss" => duration_us > self.console_timeout_us + self.frame_us,
            "clock-back" | "disconnect" | "estop" | "jump" | "robot-fault" | "robot-estop" => true,
            _ => false,
        }
    }

    /// Starts waiting for the stop a fault of `cause` beginning at `start_us` calls for.
    pub(crate) fn expect(&mut self, start_us: u64, cause: &'static str, duration_us: u64) {
        let ms = stop_check_window_ms(
            cause,
            duration_us as f64 / 1e3,
            self.robot_watchdog,
            self.console_timeout_us as f64 / 1e3,
        );
        self.pending.push(PendingStop {
            start_us,
            cause,
            window_end_us: start_us + (ms * 1e3) as u64,
            last_moving_us: None,
        });
    }

    /// At `t`: a pending stop whose window has passed with the robot `still` becomes an
    /// event; a moving robot pushes the moment it stood.
    pub(crate) fn observe(&mut self, t: u64, still: bool) {
        let events = &mut self.events;
        self.pending.retain_mut(|p| {
            if !still {
                p.last_moving_us = Some(t);
                return true;
            }
            if t < p.window_end_us {
                return true;
            }
            events.push(p.event(p.last_moving_us.map_or(p.start_us, |m| m + TICK_US)));
            false
        });
    }

    /// The events, sorted by start, with those still pending at `total_us` (the robot never
    /// stood still after them, or stood only at the end).
    pub(crate) fn finish(mut self, total_us: u64, robot_still: bool) -> Vec<StopEvent> {
        for p in std::mem::take(&mut self.pending) {
            let stood_at = if robot_still {
                p.last_moving_us.map_or(p.start_us, |m| m + TICK_US)
            } else {
                total_us
            };
            self.events.push(p.event(stood_at));
        }
        self.events.sort_by(|a, b| a.at_s.total_cmp(&b.at_s));
        self.events
    }
}
