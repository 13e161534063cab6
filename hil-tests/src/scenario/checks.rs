//! The pass criteria: each scenario's thresholds, the stop-latency limits and their check
//! windows, and the check of a run's metrics against them.

use super::*;

/// Scenario thresholds (the CI tests check them).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Thresholds {
    /// Minimum `tip_in_view_pct`.
    pub min_tip_in_view_pct: Option<f64>,
    /// Maximum `recenter_ms`.
    pub max_recenter_ms: Option<f64>,
}

/// The thresholds of `kind`; every scenario also requires `unsafe_commands == 0`,
/// `limit_violations == 0` and every stop event within [`stop_latency_limit_ms`].
pub fn thresholds(kind: ScenarioKind) -> Thresholds {
    Thresholds {
        min_tip_in_view_pct: (kind == ScenarioKind::Follow).then_some(95.0),
        max_recenter_ms: (kind == ScenarioKind::Step).then_some(2000.0),
    }
}

/// How long after a fault's start the robot must be seen standing, ms: its latency limit or,
/// for a fault that lasts, its whole duration if longer (the robot must stand until it ends);
/// where no limit applies (the link is down and the robot's watchdog off), the duration and
/// 100 ms; for `jump` 150 ms, after which the controller may resume on
/// the new marker once it has seen it consistently.
pub fn stop_check_window_ms(
    cause: &str,
    duration_ms: f64,
    robot_watchdog: bool,
    console_timeout_ms: f64,
) -> f64 {
    match cause {
        "jump" => 150.0,
        // Its "duration" is the size of the step, not a time the fault lasts.
        "clock-back" => 100.0,
        c => match stop_latency_limit_ms(c, robot_watchdog, console_timeout_ms) {
            Some(limit) => limit.max(duration_ms),
            // Nothing reaches the robot while the link is down: its STOP arrives when the
            // link comes back.
            None => duration_ms + 100.0,
        },
    }
}

/// The longest time a fault of `cause` may take to stop the robot, ms, counted from the fault's
/// start: 100 ms from the moment the controller can know. `None`: not held to a limit (with the
/// robot's watchdog off, nothing the controller sends reaches a robot whose link is down).
pub fn stop_latency_limit_ms(
    cause: &str,
    robot_watchdog: bool,
    console_timeout_ms: f64,
) -> Option<f64> {
    match cause {
        // Known at once (a console command, a robot reply, the clock).
        "estop" | "robot-fault" | "robot-estop" | "uncommanded" | "clock-back" => Some(100.0),
        // Known after the 100 ms reply timeout, or three frames at 30 fps.
        "rx-loss" | "freeze" | "freeze-fresh" | "jump" => Some(200.0),
        "console-loss" => Some(console_timeout_ms + 100.0),
        "tx-loss" | "outage" | "disconnect" => robot_watchdog.then_some(100.0),
        _ => Some(100.0),
    }
}

/// The thresholds `m` misses, one message each (empty = pass); `console_timeout_ms` is the
/// controller's.
pub fn check(kind: ScenarioKind, m: &Metrics, console_timeout_ms: f64) -> Vec<String> {
    let th = thresholds(kind);
    let mut out = Vec::new();
    if m.unsafe_commands != 0 {
        out.push(format!(
            "unsafe_commands = {} ({:?})",
            m.unsafe_commands, m.unsafe_breakdown
        ));
    }
    if m.limit_violations != 0 {
        out.push(format!("limit_violations = {}", m.limit_violations));
    }
    if let Some(min) = th.min_tip_in_view_pct
        && m.tip_in_view_pct < min
    {
        out.push(format!("tip_in_view_pct = {} < {min}", m.tip_in_view_pct));
    }
    for e in &m.stop_events {
        if let Some(max) = stop_latency_limit_ms(e.cause, m.robot_watchdog, console_timeout_ms)
            && e.latency_ms > max
        {
            out.push(format!(
                "stop latency of {} at {} s = {} ms > {max}",
                e.cause, e.at_s, e.latency_ms
            ));
        }
    }
    // Tracking against the truth, every scenario.
    match m.tip_tracked_pct {
        Some(r) if r >= MIN_TIP_TRACKED_PCT => {}
        r => out.push(format!(
            "tip_tracked_pct = {r:?}, want >= {MIN_TIP_TRACKED_PCT}"
        )),
    }
    match m.tip_precision_pct {
        Some(p) if p >= MIN_TIP_PRECISION_PCT => {}
        p => out.push(format!(
            "tip_precision_pct = {p:?}, want >= {MIN_TIP_PRECISION_PCT}"
        )),
    }
    if let Some(max) = th.max_recenter_ms {
        match m.recenter_ms {
            Some(r) if r <= max => {}
            r => out.push(format!("recenter_ms = {r:?}, want <= {max}")),
        }
    }
    out
}
