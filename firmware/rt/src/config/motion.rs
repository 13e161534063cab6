//! The `[control]` and `[safety]` tables of the runtime's configuration: how the robot may move.

use std::format;
use std::string::String;

use serde::Deserialize;

use autoscope_firmware::control::ControlConfig;
use autoscope_firmware::safety::{ConsoleLossPolicy, SafetyConfig};

use super::{RtConfigError, choice, err, range};

/// `[control]`: every field optional, over the eye's defaults.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct Control {
    dead_band_px: Option<f32>,
    dead_band_disp: Option<f32>,
    min_speed: Option<u16>,
    max_speed: Option<u16>,
    min_reverse_dwell_ms: Option<u64>,
    hysteresis: Option<f32>,
    stop_fraction: Option<f32>,
    switch_ratio: Option<f32>,
    full_speed_at: Option<f32>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct Limits {
    pan_mdeg: Option<[i32; 2]>,
    tilt_mdeg: Option<[i32; 2]>,
    insertion_um: Option<[i32; 2]>,
}

/// `[safety]`: every field optional, over the eye's defaults; times in ms.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct Safety {
    robot_reply_timeout_ms: Option<u64>,
    max_frame_age_periods: Option<u32>,
    resume_frames: Option<u32>,
    max_move_ms: Option<u64>,
    move_rest_ms: Option<u64>,
    stop_ack_timeout_ms: Option<u64>,
    console_timeout_ms: Option<u64>,
    console_loss: Option<String>,
    settle_ms: Option<u64>,
    drift_tolerance: Option<i32>,
    limits: Option<Limits>,
}

/// Applies the `[control]` table; the ranges not checked here `ControlConfig::validate` checks.
pub(super) fn apply_control(c: &mut ControlConfig, ctl: Control) -> Result<(), RtConfigError> {
    if let Some(x) = ctl.dead_band_px {
        c.dead_band_px = range("control.dead_band_px", x, 1.0, 500.0)?;
    }
    if let Some(x) = ctl.dead_band_disp {
        c.dead_band_disp = range("control.dead_band_disp", x, 0.5, 100.0)?;
    }
    if let Some(x) = ctl.min_speed {
        c.min_speed = range("control.min_speed", x, 1, 1000)?;
    }
    if let Some(x) = ctl.max_speed {
        c.max_speed = range("control.max_speed", x, c.min_speed, 1000)?;
    }
    if let Some(x) = ctl.min_reverse_dwell_ms {
        c.min_reverse_dwell_us = range("control.min_reverse_dwell_ms", x, 0, 5_000)? * 1000;
    }
    // Ranges checked with the rest by `ControlConfig::validate` below.
    c.hysteresis = ctl.hysteresis.unwrap_or(c.hysteresis);
    c.stop_fraction = ctl.stop_fraction.unwrap_or(c.stop_fraction);
    c.switch_ratio = ctl.switch_ratio.unwrap_or(c.switch_ratio);
    c.full_speed_at = ctl.full_speed_at.unwrap_or(c.full_speed_at);
    Ok(())
}

/// Applies the `[safety]` table; `SafetyConfig::validate` checks the whole.
pub(super) fn apply_safety(c: &mut SafetyConfig, s: Safety) -> Result<(), RtConfigError> {
    if let Some(x) = s.robot_reply_timeout_ms {
        c.robot_reply_timeout_us = range("safety.robot_reply_timeout_ms", x, 10, 1000)? * 1000;
    }
    if let Some(x) = s.max_frame_age_periods {
        c.max_frame_age_periods = range("safety.max_frame_age_periods", x, 1, 10)?;
    }
    if let Some(x) = s.resume_frames {
        c.resume_frames = range("safety.resume_frames", x, 1, 60)?;
    }
    if let Some(x) = s.max_move_ms {
        c.max_move_us = range("safety.max_move_ms", x, 100, 30_000)? * 1000;
    }
    if let Some(x) = s.move_rest_ms {
        c.move_rest_us = range("safety.move_rest_ms", x, 100, 10_000)? * 1000;
    }
    if let Some(x) = s.stop_ack_timeout_ms {
        c.stop_ack_timeout_us = range("safety.stop_ack_timeout_ms", x, 10, 5_000)? * 1000;
    }
    if let Some(x) = s.console_timeout_ms {
        c.console_timeout_us = range("safety.console_timeout_ms", x, 100, 60_000)? * 1000;
    }
    if let Some(p) = s.console_loss.as_deref() {
        c.console_loss = choice(
            "safety.console_loss",
            p,
            &[
                ("hold", ConsoleLossPolicy::Hold),
                ("continue", ConsoleLossPolicy::Continue),
            ],
        )?;
    }
    if let Some(x) = s.settle_ms {
        c.settle_us = range("safety.settle_ms", x, 50, 5_000)? * 1000;
    }
    if let Some(x) = s.drift_tolerance {
        c.drift_tolerance = range("safety.drift_tolerance", x, 10, 10_000)?;
    }
    if let Some(l) = s.limits {
        let pair = |key: &str, v: Option<[i32; 2]>, cur: (i32, i32)| match v {
            None => Ok(cur),
            Some([lo, hi]) if lo <= hi => Ok((lo, hi)),
            Some([lo, hi]) => Err(err(
                key,
                format!("[{lo}, {hi}]"),
                "[min, max] with min <= max",
            )),
        };
        c.limits.pan_mdeg = pair("safety.limits.pan_mdeg", l.pan_mdeg, c.limits.pan_mdeg)?;
        c.limits.tilt_mdeg = pair("safety.limits.tilt_mdeg", l.tilt_mdeg, c.limits.tilt_mdeg)?;
        c.limits.insertion_um = pair(
            "safety.limits.insertion_um",
            l.insertion_um,
            c.limits.insertion_um,
        )?;
    }
    Ok(())
}
