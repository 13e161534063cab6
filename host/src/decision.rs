//! The controller's decision records (protocol DECISION) in words and in JSON: one place for
//! `autoscope explain`, `autoscope export-mcap` and the console.

use autoscope_protocol::console::ACTIVITY_SCALE;
use autoscope_protocol::decision::{
    DecisionRecord, NO_WELL, SCORE_SCALE, TipFlags, TipSource, Verdict, fault_names,
};
use serde_json::json;

use crate::console::state::{command_name, px, state_name};

/// The command sent, with its speed when it is a move (`MOVE_LEFT 420`).
pub fn command_text(d: &DecisionRecord) -> String {
    if d.command.is_move() {
        format!("{} {}", command_name(d.command), d.speed)
    } else {
        command_name(d.command).to_string()
    }
}

/// The error dx, dy, dz the selector saw, in pixels.
pub fn error_px(d: &DecisionRecord) -> [f64; 3] {
    d.error.map(|v| px(i32::from(v)))
}

/// The error in pixels, `dx +46.0 dy -3.0 dz +0.5`.
fn error_text(d: &DecisionRecord) -> String {
    let e = error_px(d);
    format!("dx {:+.1} dy {:+.1} dz {:+.1} px", e[0], e[1], e[2])
}

/// Where the tip came from and what was measured, `tip (320.0, 240.0, 12.5) from tip search`.
fn tip_text(d: &DecisionRecord) -> String {
    if d.tip_source == TipSource::None {
        return if d.tip_flags.contains(TipFlags::FRAME_UNUSED) {
            "no tip (frame rejected or repeated)".into()
        } else {
            "no tip".into()
        };
    }
    let mut s = format!(
        "tip ({:.1}, {:.1}, {:.1}) from {}",
        px(d.tip[0]),
        px(d.tip[1]),
        px(d.tip[2]),
        d.tip_source.name()
    );
    if d.tip_flags.contains(TipFlags::DEPTH_GATED) {
        s.push_str(", depth jump gated");
    } else if !d.tip_flags.contains(TipFlags::DEPTH_FRESH) {
        s.push_str(", depth not fresh");
    }
    if !d.tip_flags.contains(TipFlags::CONSISTENT) {
        s.push_str(", not consistent with the last frame");
    }
    s
}

/// The supervisor's check in words, with the latched faults when it is a fault.
pub fn verdict_text(d: &DecisionRecord) -> String {
    match d.verdict {
        Verdict::Fault => {
            let names: Vec<&str> = fault_names(d.faults).collect();
            if names.is_empty() {
                "fault latched".into()
            } else {
                format!("fault latched: {}", names.join(", "))
            }
        }
        v => v.describe().to_string(),
    }
}

/// Why the cycle sent its command, in one line for a person reading a run.
pub fn why(d: &DecisionRecord) -> String {
    match d.verdict {
        // The selector decided: say its rule and what it saw.
        Verdict::Passed | Verdict::NoMoveAsked => format!(
            "{}: {}; {}",
            d.reason.describe(),
            error_text(d),
            tip_text(d)
        ),
        // The supervisor overruled or held: its check first, then what the selector asked.
        v => {
            let asked = match d.choice {
                Some(c) => format!("; the selector asked {}", command_name(c)),
                None => String::new(),
            };
            let tip = match v {
                Verdict::TrackLost
                | Verdict::TipInconsistent
                | Verdict::Resuming
                | Verdict::FrameStale => format!("; {}", tip_text(d)),
                _ => String::new(),
            };
            format!("{}{asked}{tip}", verdict_text(d))
        }
    }
}

/// The record as JSON (export-mcap's decision channel, the console's `--json`).
pub fn decision_json(d: &DecisionRecord) -> serde_json::Value {
    let valid = d.tip_source != TipSource::None;
    let score = |v: u8| f64::from(v) / f64::from(SCORE_SCALE);
    json!({
        "cycle": d.cycle,
        "time_us": d.time_us,
        "state": state_name(d.state).to_ascii_lowercase(),
        "tip_valid": valid,
        "tip_px": d.tip.map(px),
        "tip_source": d.tip_source.name(),
        "new_frame": d.tip_flags.contains(TipFlags::NEW_FRAME),
        "consistent": d.tip_flags.contains(TipFlags::CONSISTENT),
        "depth_fresh": d.tip_flags.contains(TipFlags::DEPTH_FRESH),
        "depth_gated": d.tip_flags.contains(TipFlags::DEPTH_GATED),
        "frame_unused": d.tip_flags.contains(TipFlags::FRAME_UNUSED),
        "desired_px": d.desired.map(px),
        "well": (d.well != NO_WELL).then_some(d.well),
        "activity": f64::from(d.activity) / f64::from(ACTIVITY_SCALE),
        "posture_score": score(d.factors[0]),
        "depth_score": score(d.factors[1]),
        "tracking_score": score(d.factors[2]),
        "activity_flags": d.activity_flags,
        "error_px": error_px(d),
        "choice": d.choice.map(command_name),
        "reason": d.reason.describe(),
        "reason_code": d.reason.code(),
        "verdict": verdict_text(d),
        "verdict_code": d.verdict.code(),
        "faults": d.faults.bits(),
        "command": command_name(d.command),
        "speed": d.speed,
        "why": why(d),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use autoscope_protocol::MessageType;
    use autoscope_protocol::console::{ControllerFaults, SupervisorState};

    fn record() -> DecisionRecord {
        DecisionRecord {
            tip: [3200, 1600, 200],
            tip_source: TipSource::Outline,
            factors: [200, 100, 0],
            error: [800, 0, 0],
            speed: 300,
            ..autoscope_protocol::examples::decision()
        }
    }

    #[test]
    fn a_move_is_explained_by_the_selector_and_a_hold_by_the_supervisor() {
        let d = record();
        assert_eq!(command_text(&d), "MOVE_RIGHT 300");
        assert_eq!(
            why(&d),
            "started on the largest error: dx +50.0 dy +0.0 dz +0.0 px; \
             tip (200.0, 100.0, 12.5) from marker outline"
        );
        let held = DecisionRecord {
            state: SupervisorState::Fault,
            verdict: Verdict::Fault,
            faults: ControllerFaults::ROBOT_TIMEOUT | ControllerFaults::STOP_NOT_ACKED,
            command: MessageType::StopManipulation,
            speed: 0,
            ..d
        };
        assert_eq!(
            why(&held),
            "fault latched: robot link silent, STOP not acknowledged; the selector asked \
             MOVE_RIGHT"
        );
        let j = decision_json(&held);
        assert_eq!(j["command"], "STOP");
        assert_eq!(j["well"], 1);
        assert_eq!(j["posture_score"], 1.0);
    }
}
