//! What the console knows about the controller, and how it prints it.

use std::collections::{BTreeMap, VecDeque};
use std::time::{Duration, Instant};

use autoscope_protocol::console::{
    ACTIVITY_SCALE, ConsoleCommand, ControllerMessage, Event, EventCode, LinkHealth,
    POSITION_SCALE, RefuseReason, RobotHealth, StatusReport, SupervisorState, Telemetry,
    TelemetryFlags,
};
use autoscope_protocol::decision::DecisionRecord;
use autoscope_protocol::params;
use autoscope_protocol::robot::Status;
use autoscope_protocol::{MessageType, SeqEvent, SeqTracker};
use serde_json::json;

/// One point of the live plots.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// Controller cycle.
    pub cycle: u32,
    /// Tip x* in pixels, when valid.
    pub tip_x: Option<f64>,
    /// Desired x in pixels, when valid.
    pub desired_x: Option<f64>,
    /// Activity, 0..1.
    pub activity: f64,
    /// The error dx, dy, dz the controller's selector saw, px (from its decision record).
    pub error: Option<[f64; 3]>,
}

/// Counters of the console link.
#[derive(Debug, Clone, Default)]
pub struct LinkStats {
    /// Frames decoded and parsed.
    pub frames: u64,
    /// Candidates the decoder rejected (bad CRC, COBS, ...).
    pub decode_errors: u64,
    /// Frames with a good CRC that did not parse (or belong to another link).
    pub parse_errors: u64,
    /// Bytes received.
    pub bytes_rx: u64,
    /// Commands sent.
    pub commands_tx: u64,
    /// Sequence numbers of the controller's frames (lost, duplicated, reordered).
    pub seq: SeqTracker,
    /// Times the port was (re)opened.
    pub connects: u64,
    /// Times the port vanished.
    pub disconnects: u64,
    /// Whether the port is open now.
    pub connected: bool,
    /// The last decode or parse error.
    pub last_error: Option<String>,
}

/// The console's model of the controller.
#[derive(Debug, Clone)]
pub struct ConsoleState {
    /// Latest telemetry.
    pub telemetry: Option<Telemetry>,
    /// Latest status report.
    pub status: Option<StatusReport>,
    /// Recent samples for the plots, oldest first.
    pub history: VecDeque<Sample>,
    /// Recent events, oldest first.
    pub events: VecDeque<Event>,
    /// Parameter values reported by the controller.
    pub params: BTreeMap<u16, i32>,
    /// The controller's answer to the last parameter request.
    pub last_reply: Option<String>,
    /// Link counters.
    pub stats: LinkStats,
    /// The controller's own report on each of its links (robot, sensor, console).
    pub links: [Option<LinkHealth>; 3],
    /// The controller's last reports on the robot and camera, oldest first (about one second:
    /// rates are taken over them).
    pub robot: VecDeque<RobotHealth>,
    /// Recent decision records whose command differs from the one before, oldest first.
    pub decisions: VecDeque<DecisionRecord>,
    /// The newest decision record.
    pub decision: Option<DecisionRecord>,
    /// When the newest telemetry arrived (the console's clock).
    pub telemetry_at: Option<Instant>,
    /// When the link was last opened (the console's clock): silence is measured from it until
    /// the first telemetry.
    pub connected_at: Option<Instant>,
    /// An EMERGENCY_STOP this console sent that the controller has not yet confirmed (its
    /// telemetry shows the state E-STOPPED), and when it was sent.
    pub estop_unconfirmed: Option<Instant>,
    capacity: usize,
}

/// Telemetry older than this is shown as stale (the controller sends it every cycle).
pub const TELEMETRY_STALE_AFTER: Duration = Duration::from_millis(500);
/// An emergency stop unconfirmed for longer than this is flagged.
pub const ESTOP_CONFIRM_WITHIN: Duration = Duration::from_millis(300);

/// Capacity of the decision log.
pub const DECISION_LOG: usize = 200;

/// Capacity of the event log.
pub const EVENT_LOG: usize = 200;

/// Robot reports kept for rates (the controller sends one every fourth cycle: about a second
/// at 30 Hz).
pub const ROBOT_REPORTS: usize = 8;

impl ConsoleState {
    /// Empty state keeping `history` plot samples.
    pub fn new(history: usize) -> Self {
        Self {
            telemetry: None,
            status: None,
            history: VecDeque::with_capacity(history),
            events: VecDeque::with_capacity(EVENT_LOG),
            params: BTreeMap::new(),
            last_reply: None,
            stats: LinkStats::default(),
            links: [None; 3],
            robot: VecDeque::with_capacity(ROBOT_REPORTS),
            decisions: VecDeque::with_capacity(DECISION_LOG),
            decision: None,
            telemetry_at: None,
            connected_at: None,
            estop_unconfirmed: None,
            capacity: history.max(1),
        }
    }

    /// Takes in one message from the controller with its sequence number.
    pub fn apply(&mut self, seq: u16, msg: &ControllerMessage) -> SeqEvent {
        self.stats.frames += 1;
        let ev = self.stats.seq.observe(seq);
        match msg {
            ControllerMessage::Telemetry(t) => {
                self.telemetry = Some(*t);
                self.telemetry_at = Some(Instant::now());
                if t.state == SupervisorState::EmergencyStopped {
                    self.estop_unconfirmed = None;
                }
                if self.history.len() == self.capacity {
                    self.history.pop_front();
                }
                self.history.push_back(Sample {
                    cycle: t.cycle,
                    tip_x: t
                        .flags
                        .contains(TelemetryFlags::TIP_VALID)
                        .then(|| px(t.tip[0])),
                    desired_x: t
                        .flags
                        .contains(TelemetryFlags::DESIRED_VALID)
                        .then(|| px(t.desired[0])),
                    activity: f64::from(t.activity) / f64::from(ACTIVITY_SCALE),
                    error: None,
                });
            }
            ControllerMessage::Event(e) => {
                if self.events.len() == EVENT_LOG {
                    self.events.pop_front();
                }
                self.events.push_back(*e);
            }
            ControllerMessage::ParamValue { param, value } => {
                self.params.insert(*param, *value);
                self.last_reply = Some(format!("{} = {value}", param_label(*param)));
            }
            ControllerMessage::ParamRefused {
                param,
                value,
                reason,
            } => {
                self.last_reply = Some(refusal_text(*param, *value, *reason));
            }
            ControllerMessage::Status(s) => self.status = Some(*s),
            ControllerMessage::LinkHealth(h) => {
                self.links[usize::from(h.link.code()) % 3] = Some(*h);
            }
            ControllerMessage::RobotHealth(h) => {
                // A restarted controller starts its counters again: so do the rates.
                if self
                    .robot
                    .back()
                    .is_some_and(|last| h.time_us < last.time_us)
                {
                    self.robot.clear();
                }
                if self.robot.len() == ROBOT_REPORTS {
                    self.robot.pop_front();
                }
                self.robot.push_back(*h);
            }
            ControllerMessage::Decision(d) => {
                let changed = self
                    .decision
                    .is_none_or(|last| (last.command, last.verdict) != (d.command, d.verdict));
                if changed {
                    if self.decisions.len() == DECISION_LOG {
                        self.decisions.pop_front();
                    }
                    self.decisions.push_back(*d);
                }
                self.decision = Some(*d);
                if let Some(s) = self.history.back_mut().filter(|s| s.cycle == d.cycle) {
                    s.error = Some(crate::decision::error_px(d));
                }
            }
        }
        ev
    }
}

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

/// The protocol name of a robot command.
pub fn command_name(c: MessageType) -> &'static str {
    match c {
        MessageType::MoveLeft => "MOVE_LEFT",
        MessageType::MoveRight => "MOVE_RIGHT",
        MessageType::MoveUp => "MOVE_UP",
        MessageType::MoveDown => "MOVE_DOWN",
        MessageType::MoveForward => "MOVE_FORWARD",
        MessageType::MoveBack => "MOVE_BACK",
        MessageType::StopManipulation => "STOP",
        MessageType::SetLimit => "SET_LIMIT",
        MessageType::Heartbeat => "HEARTBEAT",
        MessageType::RobotStatusRequest => "STATUS_REQUEST",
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

fn refuse_name(r: RefuseReason) -> &'static str {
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

impl ConsoleState {
    /// How long the newest telemetry is overdue at `now`: `Some` once it is older than
    /// [`TELEMETRY_STALE_AFTER`], or once the link has been open that long without any.
    pub fn telemetry_stale(&self, now: Instant) -> Option<Duration> {
        let since = self.telemetry_at.or(self.connected_at)?;
        let age = now.saturating_duration_since(since);
        (age > TELEMETRY_STALE_AFTER).then_some(age)
    }

    /// The state a key press acts on: an emergency stop sent and not yet confirmed counts as
    /// E-STOPPED, so that `a` right after SPACE still asks for the typed `arm`.
    pub fn key_state(&self) -> Option<SupervisorState> {
        if self.estop_unconfirmed.is_some() {
            return Some(SupervisorState::EmergencyStopped);
        }
        self.telemetry.map(|t| t.state)
    }

    /// How long an emergency stop has gone unconfirmed at `now`, once past
    /// [`ESTOP_CONFIRM_WITHIN`].
    pub fn estop_overdue(&self, now: Instant) -> Option<Duration> {
        let age = now.saturating_duration_since(self.estop_unconfirmed?);
        (age > ESTOP_CONFIRM_WITHIN).then_some(age)
    }

    /// Camera frames per second the controller took, over the robot reports kept.
    pub fn camera_fps(&self) -> Option<f64> {
        let (a, b) = (self.robot.front()?, self.robot.back()?);
        let dt = b.time_us.checked_sub(a.time_us)? as f64 / 1e6;
        (dt > 0.2).then(|| f64::from(b.camera_frames.wrapping_sub(a.camera_frames)) / dt)
    }

    /// Notes a command this console sent (an emergency stop waits for its confirmation).
    pub fn note_sent(&mut self, cmd: ConsoleCommand) {
        if cmd == ConsoleCommand::EmergencyStop && self.estop_unconfirmed.is_none() {
            self.estop_unconfirmed = Some(Instant::now());
        }
    }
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

fn direction_name(v: i32) -> &'static str {
    use autoscope_protocol::robot::Direction;
    Direction::ALL
        .into_iter()
        .find(|d| *d as i32 == v)
        .map_or("?", |d| command_name(d.msg_type()))
}

fn seconds(us: u64) -> String {
    format!("{}.{:06}", us / 1_000_000, us % 1_000_000)
}

fn triple(v: [i32; 3]) -> String {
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
fn age_text(h: &LinkHealth) -> String {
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

/// An operator command typed in line mode or the TUI prompt.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Input {
    /// Send this to the controller.
    Send(ConsoleCommand),
    /// Leave the console.
    Quit,
}

/// Parses `NAME=VALUE` or `ID=VALUE` (or with a space) into a parameter id and value.
pub fn parse_assignment(s: &str) -> Result<(u16, i32), String> {
    let s = s.trim();
    let (id, value) = s
        .split_once('=')
        .or_else(|| s.split_once(char::is_whitespace))
        .ok_or_else(|| format!("expected NAME=VALUE or ID=VALUE, got {s:?}"))?;
    let id = parse_param(id)?;
    let value = value
        .trim()
        .parse::<i32>()
        .map_err(|_| format!("value {:?} is not a 32-bit integer", value.trim()))?;
    Ok((id, value))
}

/// A parameter's name or id; an unknown name lists the known ones, a number passes as it is
/// (the controller answers for ids it does not know).
pub fn parse_param(s: &str) -> Result<u16, String> {
    let s = s.trim();
    if let Some(p) = params::by_name(s) {
        return Ok(p.id);
    }
    s.parse::<u16>().map_err(|_| {
        format!(
            "unknown parameter {s:?} (names: {}; or an id 0..=65535)",
            param_names()
        )
    })
}

/// The protocol's parameter names, comma-separated.
fn param_names() -> String {
    params::PARAMS
        .iter()
        .map(|p| p.name)
        .collect::<Vec<_>>()
        .join(", ")
}

/// Parses one line-mode command: `arm`, `disarm`, `estop` (or `stop`, `e`), `set ID=VALUE`,
/// `get ID`, `status`, `quit`. Empty lines give `None`.
pub fn parse_line(line: &str) -> Result<Option<Input>, String> {
    let line = line.trim();
    let (word, rest) = line.split_once(char::is_whitespace).unwrap_or((line, ""));
    let cmd = match word.to_ascii_lowercase().as_str() {
        "" => return Ok(None),
        "arm" | "a" => ConsoleCommand::Arm,
        "disarm" | "d" => ConsoleCommand::Disarm,
        "estop" | "e-stop" | "e" | "stop" => ConsoleCommand::EmergencyStop,
        "status" | "s" => ConsoleCommand::StatusRequest,
        "set" | "p" => {
            let (param, value) = parse_assignment(rest)?;
            ConsoleCommand::SetParam { param, value }
        }
        "get" | "g" => ConsoleCommand::GetParam {
            param: parse_param(rest)?,
        },
        "quit" | "q" | "exit" => return Ok(Some(Input::Quit)),
        other => {
            return Err(format!(
                "unknown command {other:?} (arm, disarm, estop, set ID=VALUE, get ID, status, quit)"
            ));
        }
    };
    Ok(Some(Input::Send(cmd)))
}

/// A robot STATUS's pose in the units people read: pan and tilt in degrees, insertion in mm.
pub fn pose_deg_mm(s: &Status) -> [f64; 3] {
    [s.pan_mdeg, s.tilt_mdeg, s.insertion_um].map(|v| f64::from(v) / 1000.0)
}

/// The robot's pose in words: `pan -12.50 deg tilt 4.20 deg insertion 85.0 mm moving`.
pub fn pose_text(h: &RobotHealth) -> String {
    match h.status {
        None => "pose unknown (no robot STATUS yet)".into(),
        Some(s) => {
            let [pan, tilt, ins] = pose_deg_mm(&s);
            format!(
                "pan {pan:.2} deg tilt {tilt:.2} deg insertion {ins:.1} mm {}",
                if s.moving { "moving" } else { "still" }
            )
        }
    }
}

/// The robot's faults in words (`none` when it reports none).
pub fn robot_fault_text(f: autoscope_protocol::robot::RobotFaults) -> String {
    use autoscope_protocol::robot::RobotFaults as F;
    let names: Vec<&str> = [
        (F::WATCHDOG, "watchdog"),
        (F::DRIVE, "drive"),
        (F::ESTOP, "e-stop"),
        (F::JOINT_LIMIT, "joint limit"),
        (F::LINK, "link"),
        (F::NO_LIMITS, "no limits"),
    ]
    .into_iter()
    .filter(|(b, _)| f.contains(*b))
    .map(|(_, n)| n)
    .collect();
    if names.is_empty() {
        "none".into()
    } else {
        names.join(", ")
    }
}

/// Whether `msg` is the controller's answer to `cmd`: what line mode waits for before it quits.
/// ARM, DISARM and E-STOP are answered by telemetry in the state they ask for (DISARM has no
/// effect on a latched e-stop, so E-STOPPED answers it too); the heartbeat needs no answer.
pub fn answers(cmd: &ConsoleCommand, msg: &ControllerMessage) -> bool {
    use SupervisorState as S;
    match (cmd, msg) {
        (ConsoleCommand::StatusRequest, ControllerMessage::Status(_)) => true,
        (
            ConsoleCommand::SetParam { param, .. } | ConsoleCommand::GetParam { param },
            ControllerMessage::ParamValue { param: p, .. }
            | ControllerMessage::ParamRefused { param: p, .. },
        ) => param == p,
        (ConsoleCommand::Arm, ControllerMessage::Telemetry(t)) => {
            matches!(t.state, S::ArmedIdle | S::Tracking | S::Holding)
        }
        (ConsoleCommand::Disarm, ControllerMessage::Telemetry(t)) => {
            matches!(t.state, S::Disarmed | S::EmergencyStopped)
        }
        (ConsoleCommand::EmergencyStop, ControllerMessage::Telemetry(t)) => {
            t.state == S::EmergencyStopped
        }
        _ => false,
    }
}

/// Whether line mode's `--quiet` leaves `msg` out: the per-cycle and periodic stream
/// (telemetry, decisions, link counters); events and replies are always printed.
pub fn is_periodic(msg: &ControllerMessage) -> bool {
    matches!(
        msg,
        ControllerMessage::Telemetry(_)
            | ControllerMessage::Decision(_)
            | ControllerMessage::LinkHealth(_)
            | ControllerMessage::RobotHealth(_)
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_an_emergency_stop_waits_for_its_confirmation() {
        let mut st = ConsoleState::new(1);
        st.note_sent(ConsoleCommand::Arm);
        st.note_sent(ConsoleCommand::StatusRequest);
        assert!(st.estop_unconfirmed.is_none());
        st.note_sent(ConsoleCommand::EmergencyStop);
        let first = st.estop_unconfirmed.expect("pending");
        // A second SPACE does not restart the clock of the first.
        std::thread::sleep(Duration::from_millis(2));
        st.note_sent(ConsoleCommand::EmergencyStop);
        assert_eq!(st.estop_unconfirmed, Some(first));
    }

    #[test]
    fn line_mode_knows_which_message_answers_which_command() {
        let status = ControllerMessage::Status(StatusReport {
            state: SupervisorState::Disarmed,
            faults: autoscope_protocol::console::ControllerFaults::empty(),
            uptime_us: 0,
            frames: 0,
            deadline_misses: 0,
            events_dropped: 0,
        });
        assert!(answers(&ConsoleCommand::StatusRequest, &status));
        assert!(!answers(&ConsoleCommand::GetParam { param: 1 }, &status));
        let value = ControllerMessage::ParamValue { param: 4, value: 9 };
        assert!(answers(&ConsoleCommand::GetParam { param: 4 }, &value));
        assert!(answers(
            &ConsoleCommand::SetParam { param: 4, value: 9 },
            &value
        ));
        assert!(!answers(&ConsoleCommand::GetParam { param: 5 }, &value));
        let mut t = telemetry(1);
        t.state = SupervisorState::Disarmed;
        let disarmed = ControllerMessage::Telemetry(t);
        assert!(!answers(&ConsoleCommand::Arm, &disarmed));
        assert!(answers(&ConsoleCommand::Disarm, &disarmed));
        assert!(!answers(&ConsoleCommand::EmergencyStop, &disarmed));
        t.state = SupervisorState::EmergencyStopped;
        assert!(answers(
            &ConsoleCommand::EmergencyStop,
            &ControllerMessage::Telemetry(t)
        ));
        t.state = SupervisorState::ArmedIdle;
        assert!(answers(
            &ConsoleCommand::Arm,
            &ControllerMessage::Telemetry(t)
        ));
        assert!(is_periodic(&disarmed) && !is_periodic(&status));
    }

    pub(crate) fn telemetry(cycle: u32) -> Telemetry {
        Telemetry {
            cycle,
            time_us: 1_500_000 + u64::from(cycle) * 16_667,
            state: SupervisorState::Tracking,
            command: Some(MessageType::MoveLeft),
            speed: 400,
            flags: TelemetryFlags::TIP_VALID | TelemetryFlags::DESIRED_VALID,
            tip: [160 * 16 + 8, 90 * 16, 20 * 16],
            desired: [150 * 16, 90 * 16, 18 * 16],
            activity: 5120,
            instruments: 2,
            cycle_us: 812,
            deadline_misses: 1,
            frames_dropped: 3,
        }
    }

    #[test]
    fn state_keeps_latest_history_events_and_replies() {
        let mut s = ConsoleState::new(3);
        for c in 0..5 {
            s.apply(c as u16, &ControllerMessage::Telemetry(telemetry(c)));
        }
        assert_eq!(s.history.len(), 3);
        assert_eq!(s.history[0].cycle, 2);
        assert_eq!(s.history[2].tip_x, Some(160.5));
        assert_eq!(s.history[2].desired_x, Some(150.0));
        assert_eq!(s.history[2].activity, 0.512);
        // A gap of 2 frames.
        let ev = s.apply(
            7,
            &ControllerMessage::ParamRefused {
                param: 3,
                value: 9,
                reason: RefuseReason::OutOfRange,
            },
        );
        assert_eq!(ev, SeqEvent::Gap { lost: 2 });
        assert_eq!(s.stats.seq.lost, 2);
        assert_eq!(
            s.last_reply.as_deref(),
            Some(
                "REFUSED: min_speed (3) = 9: out of range 1..=1000 per mille (speed at the start \
                 threshold (at most max_speed))"
            )
        );
        s.apply(8, &ControllerMessage::ParamValue { param: 3, value: 4 });
        assert_eq!(s.params.get(&3), Some(&4));
        assert_eq!(s.stats.frames, 7);
    }

    #[test]
    fn lines_and_json_name_every_field() {
        let t = ControllerMessage::Telemetry(telemetry(7));
        let line = message_line(1, &t);
        assert!(line.starts_with("telemetry cycle=7 t=1.616669s state=TRACKING"));
        assert!(line.contains("tip=(160.50, 90.00, 20.00)"));
        assert!(line.contains("command=MOVE_LEFT@400"));
        assert!(line.contains("flags=tip_valid|desired_valid"));
        let j = message_json(1, &t);
        assert_eq!(j["state"], "tracking");
        assert_eq!(j["tip_px"][0], 160.5);
        assert_eq!(j["command"], "MOVE_LEFT");
        assert_eq!(j["activity"], 0.512);
        let e = ControllerMessage::Event(Event {
            time_us: 2_000_001,
            code: EventCode::TrackLost,
            value: -1,
        });
        assert_eq!(message_json(2, &e)["code"], "track_lost");
        assert_eq!(
            message_line(2, &e),
            "event t=2.000001s track_lost value=-1 (seq 2)"
        );
    }

    #[test]
    fn commands_parse_and_bad_ones_say_why() {
        assert_eq!(
            parse_line("arm").unwrap(),
            Some(Input::Send(ConsoleCommand::Arm))
        );
        assert_eq!(
            parse_line(" ESTOP ").unwrap(),
            Some(Input::Send(ConsoleCommand::EmergencyStop))
        );
        assert_eq!(
            parse_line("set 12=-300").unwrap(),
            Some(Input::Send(ConsoleCommand::SetParam {
                param: 12,
                value: -300
            }))
        );
        assert_eq!(
            parse_line("set 12 5").unwrap(),
            Some(Input::Send(ConsoleCommand::SetParam {
                param: 12,
                value: 5
            }))
        );
        assert_eq!(
            parse_line("get 4").unwrap(),
            Some(Input::Send(ConsoleCommand::GetParam { param: 4 }))
        );
        assert_eq!(parse_line("").unwrap(), None);
        assert_eq!(parse_line("quit").unwrap(), Some(Input::Quit));
        assert!(parse_line("set 70000=1").unwrap_err().contains("70000"));
        assert_eq!(
            parse_line("set dead_band_px=30").unwrap(),
            Some(Input::Send(ConsoleCommand::SetParam {
                param: 1,
                value: 30
            }))
        );
        assert!(parse_line("get speed").unwrap_err().contains("max_speed"));
        assert!(parse_line("set 1=x").unwrap_err().contains("\"x\""));
        assert!(
            parse_line("launch")
                .unwrap_err()
                .contains("unknown command")
        );
    }
}
