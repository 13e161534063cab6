//! Console link: per-cycle telemetry and events to the console, operator commands back.

use crate::InvalidField;
use crate::MessageType;
use crate::error::ParseError;
use crate::robot::{bad_len, finish};
use crate::wire::{Reader, Writer};

/// Fixed-point scale of positions and disparities in telemetry: 1/16 pixel.
pub const POSITION_SCALE: i32 = 16;
/// Scale of `activity` in telemetry: 10 000 = 1.0.
pub const ACTIVITY_SCALE: u16 = 10_000;

macro_rules! code_enum {
    ($(#[$m:meta])* $name:ident : $repr:ty { $($(#[$vm:meta])* $var:ident = $val:expr,)* }) => {
        $(#[$m])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
        pub enum $name { $($(#[$vm])* $var = $val,)* }
        impl $name {
            /// Every value, in code order.
            pub const ALL: &'static [$name] = &[$($name::$var,)*];
            /// The value with this wire code.
            pub fn from_code(code: $repr) -> Option<Self> {
                match code { $($val => Some(Self::$var),)* _ => None }
            }
            /// The wire code.
            pub const fn code(self) -> $repr { self as $repr }
        }
    };
}
pub(crate) use code_enum;

code_enum! {
    /// State of the controller's safety supervisor.
    SupervisorState: u8 {
        /// Not armed: no motion command is ever sent.
        Disarmed = 0,
        /// Armed, limits set, waiting for a consistent track.
        ArmedIdle = 1,
        /// Following the instrument.
        Tracking = 2,
        /// Track lost or data stale: STOP sent, waiting for consistent frames.
        Holding = 3,
        /// A watchdog or robot fault: STOP sent; needs disarm and re-arm.
        Fault = 4,
        /// Emergency stop latched until an explicit re-arm.
        EmergencyStopped = 5,
    }
}

code_enum! {
    /// What happened, in an [`Event`].
    EventCode: u16 {
        /// The supervisor was armed.
        Armed = 1,
        /// The supervisor was disarmed.
        Disarmed = 2,
        /// Emergency stop from the console (value 0).
        EmergencyStop = 3,
        /// The instrument of interest was lost (value 0) or jumped / changed (value 1).
        TrackLost = 4,
        /// The instrument is tracked consistently again.
        TrackRegained = 5,
        /// No valid robot frame within the timeout (value: ms since the last).
        RobotTimeout = 6,
        /// The frame was too old (value: age in ms).
        FrameStale = 7,
        /// Ergonomic sensor data missing or stale (value -1).
        SensorStale = 8,
        /// A move was refused because the robot reports the limit reached (value: direction).
        LimitReached = 9,
        /// The robot reported faults (value: its STATUS fault bits; 0 when SET_LIMIT was not
        /// acknowledged in time).
        RobotFault = 10,
        /// A parameter changed (value: parameter id).
        ParamChanged = 11,
        /// A move lasted the maximum continuous time and was stopped (value: ms).
        MaxMoveTime = 12,
        /// The robot acknowledged STOP.
        StopAcknowledged = 13,
        /// The robot refused a command (value: reason code).
        RobotNack = 14,
        /// The robot's pose is outside the limits sent with SET_LIMIT.
        LimitMismatch = 15,
        /// Reserved: deadline misses are counted in telemetry, not sent as events.
        DeadlineMiss = 16,
        /// A frame was rejected: wrong size or an invalid depth image (value: its frame id).
        FrameRejected = 17,
        /// Sensor data came back fresh.
        SensorRestored = 18,
        /// The robot moved while it should stand (value: axis 0 pan, 1 tilt, 2 insertion;
        /// -1 the robot reported motion with every axis held).
        UncommandedMotion = 19,
        /// STOP was not acknowledged within the stop timeout (value: ms waited).
        StopNotAcknowledged = 20,
        /// The controller's clock stepped backwards (value: ms).
        ClockBackwards = 21,
        /// No console frame within the console timeout (value: ms of silence).
        ConsoleLost = 22,
        /// The console is heard again.
        ConsoleRestored = 23,
        /// A frame was not used because it repeats an earlier one (value: 1 frame id not
        /// increasing, 2 capture time not increasing or in the future, 3 same content).
        FrameRepeated = 24,
    }
}

code_enum! {
    /// Why the controller refused a parameter change.
    RefuseReason: u8 {
        /// No parameter has this id.
        UnknownParam = 1,
        /// The value is outside the parameter's range.
        OutOfRange = 2,
        /// The parameter can only change while disarmed.
        NotWhileArmed = 3,
    }
}

bitflags::bitflags! {
    /// Per-cycle condition flags in [`Telemetry`].
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
    pub struct TelemetryFlags: u16 {
        /// `tip` holds a valid measurement this cycle.
        const TIP_VALID = 0x0001;
        /// `desired` holds the attractor state.
        const DESIRED_VALID = 0x0002;
        /// Ergonomic sensor data is missing: activity uses its fallback.
        const SENSOR_MISSING = 0x0004;
        /// Ergonomic sensor data is stale: activity uses its fallback.
        const SENSOR_STALE = 0x0008;
        /// Ergonomic sensor data was invalid (NaN or out of range) and ignored.
        const SENSOR_INVALID = 0x0010;
        /// The robot has not replied within its timeout.
        const ROBOT_STALE = 0x0020;
        /// The frame was older than the allowed age.
        const FRAME_STALE = 0x0040;
        /// The robot reports a limit reached.
        const LIMIT_REACHED = 0x0080;
        /// Depth came from an external reconstruction unit, not the stereo engine.
        const EXTERNAL_DEPTH = 0x0100;
        /// The fixed-target baseline controller is selected.
        const BASELINE = 0x0200;
        /// The tracker hit a capacity (runs or labels); the result may be partial.
        const TRACK_CAPACITY = 0x0400;
    }
}

bitflags::bitflags! {
    /// Faults latched in the controller.
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
    pub struct ControllerFaults: u16 {
        /// The robot stopped replying.
        const ROBOT_TIMEOUT = 0x0001;
        /// The robot reported a fault.
        const ROBOT_FAULT = 0x0002;
        /// The robot's pose left the limits that were set.
        const LIMIT_MISMATCH = 0x0004;
        /// The robot never acknowledged SET_LIMIT.
        const LIMIT_NOT_ACKED = 0x0008;
        /// A configuration value was rejected.
        const CONFIG = 0x0010;
        /// The robot never acknowledged STOP within the stop timeout.
        const STOP_NOT_ACKED = 0x0020;
        /// The controller's clock stepped backwards.
        const CLOCK = 0x0040;
        /// The robot moved while it should stand.
        const UNCOMMANDED_MOTION = 0x0080;
    }
}

/// Per-cycle telemetry.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Telemetry {
    /// Cycle counter.
    pub cycle: u32,
    /// Controller time at the start of the cycle, microseconds.
    pub time_us: u64,
    /// Supervisor state after the cycle.
    pub state: SupervisorState,
    /// Robot command sent this cycle, if any.
    pub command: Option<MessageType>,
    /// Speed of a move command, per mille (0 otherwise).
    pub speed: u16,
    /// Condition flags.
    pub flags: TelemetryFlags,
    /// Measured tip x*, y*, d* in 1/16 px (valid with `TIP_VALID`).
    pub tip: [i32; 3],
    /// Desired x, y, d in 1/16 px (valid with `DESIRED_VALID`).
    pub desired: [i32; 3],
    /// Activity, 0..=10 000 for 0..1.
    pub activity: u16,
    /// Number of instruments tracked.
    pub instruments: u8,
    /// Compute time of the cycle before, microseconds, as the runtime measured it (0 where
    /// nothing measures it).
    pub cycle_us: u32,
    /// Deadline misses since start.
    pub deadline_misses: u32,
    /// Frames dropped since start (malformed, oversized or late).
    pub frames_dropped: u32,
}

impl Telemetry {
    /// Payload length.
    pub const LEN: usize = 4 + 8 + 1 + 1 + 2 + 2 + 12 + 12 + 2 + 1 + 4 + 4 + 4;
}

/// Something that happened, with a context value.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Event {
    /// Controller time, microseconds.
    pub time_us: u64,
    /// What happened.
    pub code: EventCode,
    /// Context (see [`EventCode`]).
    pub value: i32,
}

impl Event {
    /// Payload length.
    pub const LEN: usize = 14;
}

/// Answer to a status request.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct StatusReport {
    /// Supervisor state.
    pub state: SupervisorState,
    /// Latched faults.
    pub faults: ControllerFaults,
    /// Controller time, microseconds.
    pub uptime_us: u64,
    /// Frames processed.
    pub frames: u32,
    /// Deadline misses.
    pub deadline_misses: u32,
    /// Events since start that did not fit a cycle's event list (the supervisor's and the
    /// controller's together; the supervisor's are kept first), and console requests beyond
    /// those a cycle holds for its answers (they go unanswered). Not 0: the log has gaps.
    pub events_dropped: u32,
}

impl StatusReport {
    /// Payload length.
    pub const LEN: usize = 1 + 2 + 8 + 4 + 4 + 4;
}

code_enum! {
    /// The link a [`LinkHealth`] report describes.
    LinkId: u8 {
        /// The robot link.
        Robot = 0,
        /// The ergonomic-sensor link.
        Sensor = 1,
        /// The console link.
        Console = 2,
    }
}

/// Counters of one of the controller's serial links since start, so that whoever debugs a
/// robot bridge, a sensor or a console sees what the controller received and threw away.
/// The controller sends one link's report per cycle, in turn.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct LinkHealth {
    /// Which link.
    pub link: LinkId,
    /// Frames accepted (good CRC, parsed, of this link).
    pub frames: u32,
    /// Candidates the decoder rejected: bad COBS, bad CRC, too short, overlong, another
    /// protocol version, an unknown type.
    pub decode_errors: u32,
    /// Frames with a good CRC whose payload did not parse, or of another link's type.
    pub rejected: u32,
    /// Frames the sender numbered that never arrived (sequence gaps).
    pub seq_gaps: u32,
    /// Accepted frames dropped because one cycle's capacity was full.
    pub overflow: u32,
    /// Replies that answer nothing sent (robot ACKs naming a frame never sent, or sent with
    /// another type); 0 on the other links.
    pub unmatched: u32,
    /// Frames for this link that could not be sent (encoding failed or did not fit).
    pub tx_dropped: u32,
    /// Milliseconds since the last accepted frame, `u32::MAX` if none arrived yet.
    pub last_rx_age_ms: u32,
}

/// What the controller knows of the robot and the camera, for the console's robot panel: the
/// robot's last reported pose and faults, how its replies come (counts, latency, timeouts),
/// and how many camera frames the controller took. Sent in turn with the [`LinkHealth`]
/// reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct RobotHealth {
    /// Controller time of the report, us (rates are differences of two reports).
    pub time_us: u64,
    /// The robot's last STATUS, if one arrived.
    pub status: Option<crate::robot::Status>,
    /// Milliseconds since that STATUS, `u32::MAX` if none arrived yet.
    pub status_age_ms: u32,
    /// ACKs that matched a frame sent.
    pub acks: u32,
    /// NACKs.
    pub nacks: u32,
    /// Times the robot's replies stopped for longer than the reply timeout while armed.
    pub timeouts: u32,
    /// Time from sending a frame to its ACK, us, for the last ACK; `u32::MAX` if none yet.
    pub ack_latency_us: u32,
    /// The longest such time since start, us.
    pub ack_latency_max_us: u32,
    /// Camera frames the controller took (new frames handed to a cycle) since start.
    pub camera_frames: u32,
}

impl RobotHealth {
    /// Payload length.
    pub const LEN: usize = 8 + 1 + 12 + 1 + 2 + 7 * 4;
    const HAS_STATUS: u8 = 0x01;
    const MOVING: u8 = 0x02;

    /// Milliseconds since the robot's last STATUS, `None` if none arrived yet.
    pub fn status_age(&self) -> Option<u32> {
        (self.status_age_ms != u32::MAX).then_some(self.status_age_ms)
    }

    /// The last ACK's latency, us, `None` if no ACK matched yet.
    pub fn ack_latency(&self) -> Option<u32> {
        (self.ack_latency_us != u32::MAX).then_some(self.ack_latency_us)
    }
}

impl LinkId {
    /// The link's name in logs and on the console.
    pub const fn name(self) -> &'static str {
        match self {
            Self::Robot => "robot",
            Self::Sensor => "sensor",
            Self::Console => "console",
        }
    }
}

impl LinkHealth {
    /// Payload length.
    pub const LEN: usize = 1 + 8 * 4;

    /// Milliseconds since the last accepted frame, `None` if none arrived yet.
    pub fn last_frame_age_ms(&self) -> Option<u32> {
        (self.last_rx_age_ms != u32::MAX).then_some(self.last_rx_age_ms)
    }
}

/// A message from the console to the controller.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ConsoleCommand {
    /// Arm the supervisor (also clears a latched e-stop or fault).
    Arm,
    /// Disarm: STOP and never move.
    Disarm,
    /// Emergency stop: STOP now, latch until re-armed.
    EmergencyStop,
    /// Set a parameter; answered by `ParamValue` or `ParamRefused`.
    SetParam {
        /// Parameter id.
        param: u16,
        /// New value (the parameter's documented fixed-point unit).
        value: i32,
    },
    /// Read a parameter; answered by `ParamValue` or `ParamRefused`.
    GetParam {
        /// Parameter id.
        param: u16,
    },
    /// Ask for a `StatusReport`.
    StatusRequest,
    /// Nothing to do: the console is alive (sent at least every 500 ms; the controller holds
    /// when it hears no console frame for its console timeout).
    Heartbeat,
}

/// A message from the controller to the console.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum ControllerMessage {
    /// Per-cycle telemetry.
    Telemetry(Telemetry),
    /// An event.
    Event(Event),
    /// A parameter's value.
    ParamValue {
        /// Parameter id.
        param: u16,
        /// Value.
        value: i32,
    },
    /// A refused parameter change.
    ParamRefused {
        /// Parameter id.
        param: u16,
        /// The value that was refused.
        value: i32,
        /// Why.
        reason: RefuseReason,
    },
    /// Status.
    Status(StatusReport),
    /// One link's counters.
    LinkHealth(LinkHealth),
    /// Why the cycle sent what it sent.
    Decision(crate::decision::DecisionRecord),
    /// The robot's pose, faults and reply counters; camera frames taken.
    RobotHealth(RobotHealth),
}

impl ConsoleCommand {
    /// The message type.
    pub const fn msg_type(&self) -> MessageType {
        match self {
            Self::Arm => MessageType::Arm,
            Self::Disarm => MessageType::Disarm,
            Self::EmergencyStop => MessageType::EmergencyStop,
            Self::SetParam { .. } => MessageType::SetParam,
            Self::GetParam { .. } => MessageType::GetParam,
            Self::StatusRequest => MessageType::ConsoleStatusRequest,
            Self::Heartbeat => MessageType::ConsoleHeartbeat,
        }
    }

    pub(crate) fn payload_len(&self) -> usize {
        match self {
            Self::SetParam { .. } => 6,
            Self::GetParam { .. } => 2,
            _ => 0,
        }
    }

    pub(crate) fn check(&self) -> Result<(), InvalidField> {
        Ok(())
    }

    pub(crate) fn emit(&self, w: &mut Writer<'_>) {
        match self {
            Self::SetParam { param, value } => {
                w.u16(*param);
                w.i32(*value);
            }
            Self::GetParam { param } => w.u16(*param),
            _ => {}
        }
    }

    pub(crate) fn parse(msg_type: MessageType, payload: &[u8]) -> Result<Self, ParseError> {
        let mut r = Reader::new(payload);
        let cmd = match msg_type {
            MessageType::Arm => Self::Arm,
            MessageType::Disarm => Self::Disarm,
            MessageType::EmergencyStop => Self::EmergencyStop,
            MessageType::ConsoleStatusRequest => Self::StatusRequest,
            MessageType::ConsoleHeartbeat => Self::Heartbeat,
            MessageType::SetParam => {
                let short = || bad_len(msg_type, 6, payload);
                let param = r.u16().ok_or_else(short)?;
                let value = r.i32().ok_or_else(short)?;
                Self::SetParam { param, value }
            }
            MessageType::GetParam => Self::GetParam {
                param: r.u16().ok_or_else(|| bad_len(msg_type, 2, payload))?,
            },
            _ => return Err(ParseError::WrongLink { msg_type }),
        };
        finish(msg_type, cmd.payload_len(), payload, &r)?;
        Ok(cmd)
    }
}

impl ControllerMessage {
    /// The message type.
    pub const fn msg_type(&self) -> MessageType {
        match self {
            Self::Telemetry(_) => MessageType::Telemetry,
            Self::Event(_) => MessageType::Event,
            Self::ParamValue { .. } => MessageType::ParamValue,
            Self::ParamRefused { .. } => MessageType::ParamRefused,
            Self::Status(_) => MessageType::ControllerStatus,
            Self::LinkHealth(_) => MessageType::LinkHealth,
            Self::Decision(_) => MessageType::Decision,
            Self::RobotHealth(_) => MessageType::RobotHealth,
        }
    }

    pub(crate) fn payload_len(&self) -> usize {
        match self {
            Self::Telemetry(_) => Telemetry::LEN,
            Self::Event(_) => Event::LEN,
            Self::ParamValue { .. } => 6,
            Self::ParamRefused { .. } => 7,
            Self::Status(_) => StatusReport::LEN,
            Self::LinkHealth(_) => LinkHealth::LEN,
            Self::Decision(_) => crate::decision::DecisionRecord::LEN,
            Self::RobotHealth(_) => RobotHealth::LEN,
        }
    }

    pub(crate) fn check(&self) -> Result<(), InvalidField> {
        match self {
            Self::Telemetry(t) if t.activity > ACTIVITY_SCALE => {
                Err(InvalidField::new("activity", i64::from(t.activity)))
            }
            Self::Telemetry(t) if t.command.is_some_and(|c| !c.is_robot_command()) => Err(
                InvalidField::new("command", t.command.map_or(0, |c| i64::from(c as u8))),
            ),
            Self::Decision(d) => d.check(),
            _ => Ok(()),
        }
    }

    pub(crate) fn emit(&self, w: &mut Writer<'_>) {
        match self {
            Self::Telemetry(t) => {
                w.u32(t.cycle);
                w.u64(t.time_us);
                w.u8(t.state.code());
                w.u8(t.command.map_or(0, |c| c as u8));
                w.u16(t.speed);
                w.u16(t.flags.bits());
                for v in t.tip.iter().chain(t.desired.iter()) {
                    w.i32(*v);
                }
                w.u16(t.activity);
                w.u8(t.instruments);
                w.u32(t.cycle_us);
                w.u32(t.deadline_misses);
                w.u32(t.frames_dropped);
            }
            Self::Event(e) => {
                w.u64(e.time_us);
                w.u16(e.code.code());
                w.i32(e.value);
            }
            Self::ParamValue { param, value } => {
                w.u16(*param);
                w.i32(*value);
            }
            Self::ParamRefused {
                param,
                value,
                reason,
            } => {
                w.u16(*param);
                w.i32(*value);
                w.u8(reason.code());
            }
            Self::Status(s) => {
                w.u8(s.state.code());
                w.u16(s.faults.bits());
                w.u64(s.uptime_us);
                w.u32(s.frames);
                w.u32(s.deadline_misses);
                w.u32(s.events_dropped);
            }
            Self::LinkHealth(h) => {
                w.u8(h.link.code());
                for v in [
                    h.frames,
                    h.decode_errors,
                    h.rejected,
                    h.seq_gaps,
                    h.overflow,
                    h.unmatched,
                    h.tx_dropped,
                    h.last_rx_age_ms,
                ] {
                    w.u32(v);
                }
            }
            Self::Decision(d) => d.emit(w),
            Self::RobotHealth(h) => {
                w.u64(h.time_us);
                let s = h.status.unwrap_or(crate::robot::Status {
                    pan_mdeg: 0,
                    tilt_mdeg: 0,
                    insertion_um: 0,
                    moving: false,
                    limits_reached: crate::robot::LimitFlags::empty(),
                    faults: crate::robot::RobotFaults::empty(),
                });
                let mut flags = 0;
                if h.status.is_some() {
                    flags |= RobotHealth::HAS_STATUS;
                }
                if s.moving {
                    flags |= RobotHealth::MOVING;
                }
                w.u8(flags);
                w.i32(s.pan_mdeg);
                w.i32(s.tilt_mdeg);
                w.i32(s.insertion_um);
                w.u8(s.limits_reached.bits());
                w.u16(s.faults.bits());
                for v in [
                    h.status_age_ms,
                    h.acks,
                    h.nacks,
                    h.timeouts,
                    h.ack_latency_us,
                    h.ack_latency_max_us,
                    h.camera_frames,
                ] {
                    w.u32(v);
                }
            }
        }
    }

    pub(crate) fn parse(msg_type: MessageType, payload: &[u8]) -> Result<Self, ParseError> {
        let mut r = Reader::new(payload);
        let invalid = |field, value: i64| ParseError::InvalidField {
            msg_type,
            field,
            value,
        };
        let state = |r: &mut Reader<'_>, len| {
            let v = r.u8().ok_or_else(|| bad_len(msg_type, len, payload))?;
            SupervisorState::from_code(v).ok_or(invalid("state", i64::from(v)))
        };
        let msg = match msg_type {
            MessageType::Telemetry => {
                let short = || bad_len(msg_type, Telemetry::LEN, payload);
                let cycle = r.u32().ok_or_else(short)?;
                let time_us = r.u64().ok_or_else(short)?;
                let state = state(&mut r, Telemetry::LEN)?;
                let c = r.u8().ok_or_else(short)?;
                let command = match c {
                    0 => None,
                    c => Some(
                        MessageType::from_u8(c)
                            .filter(|t| t.is_robot_command())
                            .ok_or(invalid("command", i64::from(c)))?,
                    ),
                };
                let speed = r.u16().ok_or_else(short)?;
                let f = r.u16().ok_or_else(short)?;
                let flags = TelemetryFlags::from_bits(f).ok_or(invalid("flags", i64::from(f)))?;
                let mut v = [0i32; 6];
                for x in v.iter_mut() {
                    *x = r.i32().ok_or_else(short)?;
                }
                let activity = r.u16().ok_or_else(short)?;
                let t = Telemetry {
                    cycle,
                    time_us,
                    state,
                    command,
                    speed,
                    flags,
                    tip: [v[0], v[1], v[2]],
                    desired: [v[3], v[4], v[5]],
                    activity,
                    instruments: r.u8().ok_or_else(short)?,
                    cycle_us: r.u32().ok_or_else(short)?,
                    deadline_misses: r.u32().ok_or_else(short)?,
                    frames_dropped: r.u32().ok_or_else(short)?,
                };
                Self::Telemetry(t)
            }
            MessageType::Event => {
                let short = || bad_len(msg_type, Event::LEN, payload);
                let time_us = r.u64().ok_or_else(short)?;
                let c = r.u16().ok_or_else(short)?;
                let code = EventCode::from_code(c).ok_or(invalid("code", i64::from(c)))?;
                let value = r.i32().ok_or_else(short)?;
                Self::Event(Event {
                    time_us,
                    code,
                    value,
                })
            }
            MessageType::ParamValue | MessageType::ParamRefused => {
                let want = if msg_type == MessageType::ParamValue {
                    6
                } else {
                    7
                };
                let short = || bad_len(msg_type, want, payload);
                let param = r.u16().ok_or_else(short)?;
                let value = r.i32().ok_or_else(short)?;
                if msg_type == MessageType::ParamValue {
                    Self::ParamValue { param, value }
                } else {
                    let c = r.u8().ok_or_else(short)?;
                    let reason =
                        RefuseReason::from_code(c).ok_or(invalid("reason", i64::from(c)))?;
                    Self::ParamRefused {
                        param,
                        value,
                        reason,
                    }
                }
            }
            MessageType::ControllerStatus => {
                let short = || bad_len(msg_type, StatusReport::LEN, payload);
                let state = state(&mut r, StatusReport::LEN)?;
                let f = r.u16().ok_or_else(short)?;
                let faults =
                    ControllerFaults::from_bits(f).ok_or(invalid("faults", i64::from(f)))?;
                Self::Status(StatusReport {
                    state,
                    faults,
                    uptime_us: r.u64().ok_or_else(short)?,
                    frames: r.u32().ok_or_else(short)?,
                    deadline_misses: r.u32().ok_or_else(short)?,
                    events_dropped: r.u32().ok_or_else(short)?,
                })
            }
            MessageType::LinkHealth => {
                let short = || bad_len(msg_type, LinkHealth::LEN, payload);
                let l = r.u8().ok_or_else(short)?;
                let link = LinkId::from_code(l).ok_or(invalid("link", i64::from(l)))?;
                let mut v = [0u32; 8];
                for x in v.iter_mut() {
                    *x = r.u32().ok_or_else(short)?;
                }
                Self::LinkHealth(LinkHealth {
                    link,
                    frames: v[0],
                    decode_errors: v[1],
                    rejected: v[2],
                    seq_gaps: v[3],
                    overflow: v[4],
                    unmatched: v[5],
                    tx_dropped: v[6],
                    last_rx_age_ms: v[7],
                })
            }
            MessageType::Decision => {
                return crate::decision::DecisionRecord::parse(payload).map(Self::Decision);
            }
            MessageType::RobotHealth => {
                let short = || bad_len(msg_type, RobotHealth::LEN, payload);
                let time_us = r.u64().ok_or_else(short)?;
                let flags = r.u8().ok_or_else(short)?;
                if flags & !(RobotHealth::HAS_STATUS | RobotHealth::MOVING) != 0 {
                    return Err(invalid("flags", i64::from(flags)));
                }
                let (pan_mdeg, tilt_mdeg, insertion_um) = (
                    r.i32().ok_or_else(short)?,
                    r.i32().ok_or_else(short)?,
                    r.i32().ok_or_else(short)?,
                );
                let l = r.u8().ok_or_else(short)?;
                let limits_reached = crate::robot::LimitFlags::from_bits(l)
                    .ok_or(invalid("limits_reached", i64::from(l)))?;
                let f = r.u16().ok_or_else(short)?;
                let faults = crate::robot::RobotFaults::from_bits(f)
                    .ok_or(invalid("faults", i64::from(f)))?;
                let mut v = [0u32; 7];
                for x in v.iter_mut() {
                    *x = r.u32().ok_or_else(short)?;
                }
                let status =
                    (flags & RobotHealth::HAS_STATUS != 0).then_some(crate::robot::Status {
                        pan_mdeg,
                        tilt_mdeg,
                        insertion_um,
                        moving: flags & RobotHealth::MOVING != 0,
                        limits_reached,
                        faults,
                    });
                Self::RobotHealth(RobotHealth {
                    time_us,
                    status,
                    status_age_ms: v[0],
                    acks: v[1],
                    nacks: v[2],
                    timeouts: v[3],
                    ack_latency_us: v[4],
                    ack_latency_max_us: v[5],
                    camera_frames: v[6],
                })
            }
            _ => return Err(ParseError::WrongLink { msg_type }),
        };
        finish(msg_type, msg.payload_len(), payload, &r)?;
        msg.check()
            .map_err(|InvalidField { field, value }| invalid(field, value))?;
        Ok(msg)
    }
}
