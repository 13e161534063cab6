//! The console link's messages: the operator's commands and the controller's messages, their
//! encoding and their checked parsing.

use super::*;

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
                for v in h.counters() {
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
                        MessageType::from_code(c)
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
