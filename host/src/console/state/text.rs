//! The console's words: names of states, commands, events and refusals, and each message as
//! a line of text or a JSON object.

use super::*;

/// 1/16 px fixed point to pixels.
pub fn px(v: i32) -> f64 {
    f64::from(v) / f64::from(POSITION_SCALE)
}

/// Upper-case name of a supervisor state.
pub fn state_name(s: SupervisorState) -> &'static str {
    match s {
        SupervisorState::Disarmed => "DISARMED",
        SupervisorState::ArmedIdle => "ARMED-IDLE",
        SupervisorState::Tracking => "TRACKING",
        SupervisorState::Holding => "HOLDING",
        SupervisorState::Fault => "FAULT",
        SupervisorState::EmergencyStopped => "E-STOPPED",
    }
}

/// The protocol name of a robot command (STOP_MANIPULATION shortened to STOP on the console).
pub fn command_name(c: MessageType) -> &'static str {
    match c {
        MessageType::StopManipulation => "STOP",
        c if c.is_robot_command() => c.name(),
        _ => "?",
    }
}

/// snake_case name of an event code.
pub fn event_name(c: EventCode) -> &'static str {
    match c {
        EventCode::Armed => "armed",
        EventCode::Disarmed => "disarmed",
        EventCode::EmergencyStop => "emergency_stop",
        EventCode::TrackLost => "track_lost",
        EventCode::TrackRegained => "track_regained",
        EventCode::RobotTimeout => "robot_timeout",
        EventCode::FrameStale => "frame_stale",
        EventCode::SensorStale => "sensor_stale",
        EventCode::LimitReached => "limit_reached",
        EventCode::RobotFault => "robot_fault",
        EventCode::ParamChanged => "param_changed",
        EventCode::MaxMoveTime => "max_move_time",
        EventCode::StopAcknowledged => "stop_acknowledged",
        EventCode::RobotNack => "robot_nack",
        EventCode::LimitMismatch => "limit_mismatch",
        EventCode::DeadlineMiss => "deadline_miss",
        EventCode::FrameRejected => "frame_rejected",
        EventCode::SensorRestored => "sensor_restored",
        EventCode::UncommandedMotion => "uncommanded_motion",
        EventCode::StopNotAcknowledged => "stop_not_acknowledged",
        EventCode::ClockBackwards => "clock_backwards",
        EventCode::ConsoleLost => "console_lost",
        EventCode::ConsoleRestored => "console_restored",
        EventCode::FrameRepeated => "frame_repeated",
    }
}

/// Why a parameter change was refused, in words.
pub fn refuse_text(r: RefuseReason) -> &'static str {
    match r {
        RefuseReason::UnknownParam => "unknown parameter",
        RefuseReason::OutOfRange => "value out of range",
        RefuseReason::NotWhileArmed => "only while disarmed",
    }
}

pub(crate) fn refuse_name(r: RefuseReason) -> &'static str {
    match r {
        RefuseReason::UnknownParam => "unknown_param",
        RefuseReason::OutOfRange => "out_of_range",
        RefuseReason::NotWhileArmed => "not_while_armed",
    }
}

/// Names of the set flags, `|`-separated (empty when none).
pub fn flag_names(f: TelemetryFlags) -> String {
    f.iter_names()
        .map(|(n, _)| n.to_ascii_lowercase())
        .collect::<Vec<_>>()
        .join("|")
}

/// `name (id)` of a parameter, or `parameter id` for an unknown one.
pub fn param_label(id: u16) -> String {
    match params::by_id(id) {
        Some(p) => format!("{} ({id})", p.name),
        None => format!("parameter {id}"),
    }
}

/// A refusal in words, with the range and unit when the value was out of it.
pub fn refusal_text(param: u16, value: i32, reason: RefuseReason) -> String {
    let label = param_label(param);
    let why = match (reason, params::by_id(param)) {
        (RefuseReason::OutOfRange, Some(p)) => {
            format!(
                "out of range {}..={} {} ({})",
                p.min, p.max, p.unit, p.meaning
            )
        }
        (RefuseReason::UnknownParam, _) => {
            format!("unknown parameter (known: {})", param_names())
        }
        (r, _) => refuse_text(r).to_string(),
    };
    format!("REFUSED: {label} = {value}: {why}")
}

/// What a command does, in the words an operator reads on the console.
pub fn command_text(cmd: &ConsoleCommand) -> String {
    match cmd {
        ConsoleCommand::Arm => "ARM".into(),
        ConsoleCommand::Disarm => "DISARM".into(),
        ConsoleCommand::EmergencyStop => "EMERGENCY STOP".into(),
        ConsoleCommand::SetParam { param, value } => {
            format!("SET {} = {value}", param_label(*param))
        }
        ConsoleCommand::GetParam { param } => format!("GET {}", param_label(*param)),
        ConsoleCommand::StatusRequest => "STATUS REQUEST".into(),
        ConsoleCommand::Heartbeat => "HEARTBEAT".into(),
    }
}

/// An event with its value explained.
pub fn event_text(e: &Event) -> String {
    let v = e.value;
    let explained = match e.code {
        EventCode::TrackLost if v == 1 => "tip jumped or changed instrument".to_string(),
        EventCode::TrackLost => "instrument not seen".to_string(),
        EventCode::RobotTimeout => format!("no robot reply for {v} ms"),
        EventCode::FrameStale => format!("frame {v} ms old"),
        EventCode::LimitReached => format!("direction {}", direction_name(v)),
        EventCode::RobotFault if v == 0 => "SET_LIMIT not acknowledged in time".to_string(),
        EventCode::RobotFault => format!("robot fault bits {v:#04x}"),
        EventCode::ParamChanged => param_label(v.clamp(0, 0xFFFF) as u16),
        EventCode::MaxMoveTime => format!("after {v} ms of motion"),
        EventCode::RobotNack => format!("reason {v}"),
        EventCode::FrameRejected => format!("frame id {v}"),
        EventCode::UncommandedMotion => match v {
            0 => "pan moved".to_string(),
            1 => "tilt moved".to_string(),
            2 => "insertion moved".to_string(),
            _ => "motion reported with every joint held".to_string(),
        },
        EventCode::StopNotAcknowledged => format!("waited {v} ms"),
        EventCode::ClockBackwards => format!("by {v} ms"),
        EventCode::ConsoleLost => format!("silent for {v} ms"),
        EventCode::FrameRepeated => match v {
            1 => "frame id not increasing".to_string(),
            2 => "capture time not increasing".to_string(),
            _ => "same image content".to_string(),
        },
        _ => String::new(),
    };
    if explained.is_empty() {
        event_name(e.code).to_string()
    } else {
        format!("{}: {explained}", event_name(e.code))
    }
}

pub(crate) fn direction_name(v: i32) -> &'static str {
    use autoscope_protocol::robot::Direction;
    Direction::ALL
        .into_iter()
        .find(|d| *d as i32 == v)
        .map_or("?", |d| command_name(d.msg_type()))
}

pub(crate) fn seconds(us: u64) -> String {
    format!("{}.{:06}", us / 1_000_000, us % 1_000_000)
}

pub(crate) fn triple(v: [i32; 3]) -> String {
    format!("({:.2}, {:.2}, {:.2})", px(v[0]), px(v[1]), px(v[2]))
}

/// One text line for a controller message.
pub fn message_line(seq: u16, msg: &ControllerMessage) -> String {
    match msg {
        ControllerMessage::Telemetry(t) => {
            let tip = if t.flags.contains(TelemetryFlags::TIP_VALID) {
                triple(t.tip)
            } else {
                "-".into()
            };
            let desired = if t.flags.contains(TelemetryFlags::DESIRED_VALID) {
                triple(t.desired)
            } else {
                "-".into()
            };
            let cmd = match t.command {
                Some(c) if c.is_move() => format!("{}@{}", command_name(c), t.speed),
                Some(c) => command_name(c).to_string(),
                None => "none".into(),
            };
            format!(
                "telemetry cycle={} t={}s state={} tip={tip} desired={desired} activity={:.4} \
                 command={cmd} instruments={} cycle_us={} deadline_misses={} frames_dropped={} \
                 flags={}",
                t.cycle,
                seconds(t.time_us),
                state_name(t.state),
                f64::from(t.activity) / f64::from(ACTIVITY_SCALE),
                t.instruments,
                t.cycle_us,
                t.deadline_misses,
                t.frames_dropped,
                flag_names(t.flags),
            )
        }
        ControllerMessage::Event(e) => format!(
            "event t={}s {} value={} (seq {seq})",
            seconds(e.time_us),
            event_name(e.code),
            e.value
        ),
        ControllerMessage::ParamValue { param, value } => {
            format!("param {param} = {value}")
        }
        ControllerMessage::ParamRefused {
            param,
            value,
            reason,
        } => format!("param {param} = {value} REFUSED: {}", refuse_text(*reason)),
        ControllerMessage::Status(s) => format!(
            "status state={} faults={:#06x} uptime={}s frames={} deadline_misses={} \
             events_dropped={}",
            state_name(s.state),
            s.faults.bits(),
            seconds(s.uptime_us),
            s.frames,
            s.deadline_misses,
            s.events_dropped
        ),
        ControllerMessage::LinkHealth(h) => format!("link {}", link_health_text(h)),
        ControllerMessage::RobotHealth(h) => format!(
            "robot t={}s {} status_age_ms={} acks={} nacks={} timeouts={} \
             ack_latency_us={} ack_latency_max_us={} camera_frames={}",
            seconds(h.time_us),
            pose_text(h),
            h.status_age_ms,
            h.acks,
            h.nacks,
            h.timeouts,
            h.ack_latency_us,
            h.ack_latency_max_us,
            h.camera_frames
        ),
        ControllerMessage::Decision(d) => format!(
            "decision cycle={} t={}s {}: {}",
            d.cycle,
            seconds(d.time_us),
            crate::decision::command_text(d),
            crate::decision::why(d)
        ),
    }
}

/// Milliseconds since the link's last frame, or `never`.
pub(crate) fn age_text(h: &LinkHealth) -> String {
    h.last_frame_age_ms()
        .map_or("never".into(), |ms| format!("{ms} ms ago"))
}

/// One line of a link's counters.
pub fn link_health_text(h: &LinkHealth) -> String {
    format!(
        "{:<7} rx {}  decode errors {}  rejected {}  gaps {}  overflow {}  unmatched {}  \
         tx dropped {}  last {}",
        h.link.name(),
        h.frames,
        h.decode_errors,
        h.rejected,
        h.seq_gaps,
        h.overflow,
        h.unmatched,
        h.tx_dropped,
        age_text(h)
    )
}

/// One JSON object for a controller message.
pub fn message_json(seq: u16, msg: &ControllerMessage) -> serde_json::Value {
    match msg {
        ControllerMessage::Telemetry(t) => json!({
            "type": "telemetry",
            "seq": seq,
            "cycle": t.cycle,
            "time_us": t.time_us,
            "state": state_name(t.state).to_ascii_lowercase(),
            "command": t.command.map(command_name),
            "speed": t.speed,
            "flags": t.flags.bits(),
            "flag_names": flag_names(t.flags),
            "tip_valid": t.flags.contains(TelemetryFlags::TIP_VALID),
            "tip_px": [px(t.tip[0]), px(t.tip[1]), px(t.tip[2])],
            "desired_valid": t.flags.contains(TelemetryFlags::DESIRED_VALID),
            "desired_px": [px(t.desired[0]), px(t.desired[1]), px(t.desired[2])],
            "activity": f64::from(t.activity) / f64::from(ACTIVITY_SCALE),
            "instruments": t.instruments,
            "cycle_us": t.cycle_us,
            "deadline_misses": t.deadline_misses,
            "frames_dropped": t.frames_dropped,
        }),
        ControllerMessage::Event(e) => json!({
            "type": "event",
            "seq": seq,
            "time_us": e.time_us,
            "code": event_name(e.code),
            "value": e.value,
        }),
        ControllerMessage::ParamValue { param, value } => json!({
            "type": "param_value", "seq": seq, "param": param, "value": value,
        }),
        ControllerMessage::ParamRefused {
            param,
            value,
            reason,
        } => json!({
            "type": "param_refused", "seq": seq, "param": param, "value": value,
            "reason": refuse_name(*reason),
        }),
        ControllerMessage::Status(s) => json!({
            "type": "status",
            "seq": seq,
            "state": state_name(s.state).to_ascii_lowercase(),
            "faults": s.faults.bits(),
            "uptime_us": s.uptime_us,
            "frames": s.frames,
            "deadline_misses": s.deadline_misses,
            "events_dropped": s.events_dropped,
        }),
        ControllerMessage::LinkHealth(h) => json!({
            "type": "link_health",
            "seq": seq,
            "link": h.link.name(),
            "frames": h.frames,
            "decode_errors": h.decode_errors,
            "rejected": h.rejected,
            "seq_gaps": h.seq_gaps,
            "overflow": h.overflow,
            "unmatched": h.unmatched,
            "tx_dropped": h.tx_dropped,
            "last_rx_age_ms": h.last_frame_age_ms(),
        }),
        ControllerMessage::RobotHealth(h) => json!({
            "type": "robot_health",
            "seq": seq,
            "time_us": h.time_us,
            "pan_deg": h.status.map(|s| pose_deg_mm(&s)[0]),
            "tilt_deg": h.status.map(|s| pose_deg_mm(&s)[1]),
            "insertion_mm": h.status.map(|s| pose_deg_mm(&s)[2]),
            "moving": h.status.map(|s| s.moving),
            "limits_reached": h.status.map(|s| s.limits_reached.bits()),
            "robot_faults": h.status.map(|s| s.faults.bits()),
            "status_age_ms": h.status_age(),
            "acks": h.acks,
            "nacks": h.nacks,
            "timeouts": h.timeouts,
            "ack_latency_us": h.ack_latency(),
            "ack_latency_max_us": h.ack_latency_max_us,
            "camera_frames": h.camera_frames,
        }),
        ControllerMessage::Decision(d) => {
            let mut j = crate::decision::decision_json(d);
            j["type"] = json!("decision");
            j["seq"] = json!(seq);
            j
        }
    }
}
