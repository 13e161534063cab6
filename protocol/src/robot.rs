//! Robot link: controller -> AESOP-class endoscope holder, and its replies.
//!
//! The research's eight commands (six moves with a speed, STOP_MANIPULATION, SET_LIMIT), plus a
//! heartbeat and a status request. Poses are in the robot's joint space about the remote centre
//! of motion: pan and tilt in millidegrees, insertion in micrometres.

use crate::InvalidField;
use crate::MessageType;
use crate::error::ParseError;
use crate::wire::{Reader, Writer};

/// Highest speed value: speeds are per mille of the robot's configured maximum.
pub const MAX_SPEED: u16 = 1000;

/// Direction of a camera move, in the camera's own frame.
///
/// `Left`/`Right` pan the scope so that the view moves left/right (the scene shifts the other
/// way in the image), `Up`/`Down` tilt it, `Forward` inserts it deeper (disparities grow) and
/// `Back` withdraws it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Direction {
    /// MOVE_LEFT.
    Left,
    /// MOVE_RIGHT.
    Right,
    /// MOVE_UP.
    Up,
    /// MOVE_DOWN.
    Down,
    /// MOVE_FORWARD.
    Forward,
    /// MOVE_BACK.
    Back,
}

impl Direction {
    /// All six directions, in type-code order.
    pub const ALL: [Direction; 6] = [
        Direction::Left,
        Direction::Right,
        Direction::Up,
        Direction::Down,
        Direction::Forward,
        Direction::Back,
    ];

    /// The opposite direction.
    pub const fn opposite(self) -> Self {
        match self {
            Self::Left => Self::Right,
            Self::Right => Self::Left,
            Self::Up => Self::Down,
            Self::Down => Self::Up,
            Self::Forward => Self::Back,
            Self::Back => Self::Forward,
        }
    }

    /// The limit that a move in this direction runs into.
    pub const fn limit_flag(self) -> LimitFlags {
        match self {
            Self::Left => LimitFlags::PAN_MIN,
            Self::Right => LimitFlags::PAN_MAX,
            Self::Up => LimitFlags::TILT_MAX,
            Self::Down => LimitFlags::TILT_MIN,
            Self::Forward => LimitFlags::INSERTION_MAX,
            Self::Back => LimitFlags::INSERTION_MIN,
        }
    }

    /// The sign of a move in this direction along its joint's coordinate (pan, tilt,
    /// insertion): 1 toward the range's maximum, as [`Direction::limit_flag`] says, else -1.
    pub const fn joint_sign(self) -> i8 {
        match self {
            Self::Right | Self::Up | Self::Forward => 1,
            Self::Left | Self::Down | Self::Back => -1,
        }
    }

    /// The MOVE_* type of a move in this direction.
    pub const fn msg_type(self) -> MessageType {
        match self {
            Self::Left => MessageType::MoveLeft,
            Self::Right => MessageType::MoveRight,
            Self::Up => MessageType::MoveUp,
            Self::Down => MessageType::MoveDown,
            Self::Forward => MessageType::MoveForward,
            Self::Back => MessageType::MoveBack,
        }
    }

    /// The direction a MOVE_* type moves in (`None` for any other type).
    pub fn of_move(t: MessageType) -> Option<Self> {
        Self::ALL.into_iter().find(|d| d.msg_type() == t)
    }
}

/// The movable range set by SET_LIMIT, inclusive, in robot joint units.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Limits {
    /// Pan range, millidegrees (min, max).
    pub pan_mdeg: (i32, i32),
    /// Tilt range, millidegrees (min, max).
    pub tilt_mdeg: (i32, i32),
    /// Insertion range, micrometres (min, max).
    pub insertion_um: (i32, i32),
}

impl Limits {
    /// Payload length of SET_LIMIT.
    pub const LEN: usize = 24;

    fn check(&self) -> Result<(), InvalidField> {
        for (name, (lo, hi)) in [
            ("pan", self.pan_mdeg),
            ("tilt", self.tilt_mdeg),
            ("insertion", self.insertion_um),
        ] {
            if lo > hi {
                return Err(InvalidField::new(name, i64::from(lo) - i64::from(hi)));
            }
        }
        Ok(())
    }

    /// Whether `pose` lies inside the range on every axis.
    pub fn contains(&self, pan_mdeg: i32, tilt_mdeg: i32, insertion_um: i32) -> bool {
        (self.pan_mdeg.0..=self.pan_mdeg.1).contains(&pan_mdeg)
            && (self.tilt_mdeg.0..=self.tilt_mdeg.1).contains(&tilt_mdeg)
            && (self.insertion_um.0..=self.insertion_um.1).contains(&insertion_um)
    }
}

/// A command from the controller to the robot.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Command {
    /// MOVE_LEFT .. MOVE_BACK at a speed in per mille of the maximum (1..=1000).
    Move {
        /// Which way.
        direction: Direction,
        /// Speed, per mille of the robot's maximum; 0 is invalid (use `Stop`).
        speed: u16,
    },
    /// STOP_MANIPULATION: stop all motion now.
    Stop,
    /// SET_LIMIT: the movable range; the robot never leaves it.
    SetLimit(Limits),
    /// Proof of life while holding still; the robot stops when the stream goes silent.
    Heartbeat,
    /// Ask for a [`Status`] reply.
    StatusRequest,
}

impl Command {
    /// The message type of this command.
    pub const fn msg_type(&self) -> MessageType {
        match self {
            Self::Move { direction, .. } => direction.msg_type(),
            Self::Stop => MessageType::StopManipulation,
            Self::SetLimit(_) => MessageType::SetLimit,
            Self::Heartbeat => MessageType::Heartbeat,
            Self::StatusRequest => MessageType::RobotStatusRequest,
        }
    }

    /// Whether this command makes the robot move.
    pub const fn is_motion(&self) -> bool {
        matches!(self, Self::Move { .. })
    }

    pub(crate) fn payload_len(&self) -> usize {
        match self {
            Self::Move { .. } => 2,
            Self::SetLimit(_) => Limits::LEN,
            Self::Stop | Self::Heartbeat | Self::StatusRequest => 0,
        }
    }

    pub(crate) fn check(&self) -> Result<(), InvalidField> {
        match self {
            Self::Move { speed, .. } if *speed == 0 || *speed > MAX_SPEED => {
                Err(InvalidField::new("speed", i64::from(*speed)))
            }
            Self::SetLimit(l) => l.check(),
            _ => Ok(()),
        }
    }

    pub(crate) fn emit(&self, w: &mut Writer<'_>) {
        match self {
            Self::Move { speed, .. } => w.u16(*speed),
            Self::SetLimit(l) => {
                for v in [
                    l.pan_mdeg.0,
                    l.pan_mdeg.1,
                    l.tilt_mdeg.0,
                    l.tilt_mdeg.1,
                    l.insertion_um.0,
                    l.insertion_um.1,
                ] {
                    w.i32(v);
                }
            }
            Self::Stop | Self::Heartbeat | Self::StatusRequest => {}
        }
    }

    pub(crate) fn parse(msg_type: MessageType, payload: &[u8]) -> Result<Self, ParseError> {
        let mut r = Reader::new(payload);
        let cmd = match msg_type {
            MessageType::MoveLeft
            | MessageType::MoveRight
            | MessageType::MoveUp
            | MessageType::MoveDown
            | MessageType::MoveForward
            | MessageType::MoveBack => {
                let direction =
                    Direction::of_move(msg_type).ok_or(ParseError::WrongLink { msg_type })?;
                let speed = r.u16().ok_or_else(|| bad_len(msg_type, 2, payload))?;
                Self::Move { direction, speed }
            }
            MessageType::StopManipulation => Self::Stop,
            MessageType::Heartbeat => Self::Heartbeat,
            MessageType::RobotStatusRequest => Self::StatusRequest,
            MessageType::SetLimit => {
                let mut v = [0i32; 6];
                for x in v.iter_mut() {
                    *x = r
                        .i32()
                        .ok_or_else(|| bad_len(msg_type, Limits::LEN, payload))?;
                }
                Self::SetLimit(Limits {
                    pan_mdeg: (v[0], v[1]),
                    tilt_mdeg: (v[2], v[3]),
                    insertion_um: (v[4], v[5]),
                })
            }
            _ => return Err(ParseError::WrongLink { msg_type }),
        };
        finish(msg_type, cmd.payload_len(), payload, &r)?;
        cmd.check()
            .map_err(|InvalidField { field, value }| ParseError::InvalidField {
                msg_type,
                field,
                value,
            })?;
        Ok(cmd)
    }
}

bitflags::bitflags! {
    /// Which ends of the movable range the robot stands at.
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
    pub struct LimitFlags: u8 {
        /// At the minimum pan (cannot move further left).
        const PAN_MIN = 0x01;
        /// At the maximum pan (cannot move further right).
        const PAN_MAX = 0x02;
        /// At the minimum tilt (cannot move further down).
        const TILT_MIN = 0x04;
        /// At the maximum tilt (cannot move further up).
        const TILT_MAX = 0x08;
        /// At the minimum insertion (cannot move further back).
        const INSERTION_MIN = 0x10;
        /// At the maximum insertion (cannot move further forward).
        const INSERTION_MAX = 0x20;
    }
}

bitflags::bitflags! {
    /// Faults the robot reports.
    #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
    pub struct RobotFaults: u16 {
        /// The robot's own command watchdog stopped it (the stream went silent).
        const WATCHDOG = 0x0001;
        /// A joint reached its hardware limit.
        const JOINT_LIMIT = 0x0002;
        /// A motor or drive fault.
        const DRIVE = 0x0004;
        /// The robot received a corrupted or out-of-order frame.
        const LINK = 0x0008;
        /// No SET_LIMIT was received yet: the robot refuses motion.
        const NO_LIMITS = 0x0010;
        /// The robot's own emergency stop is engaged.
        const ESTOP = 0x0020;
    }
}

crate::code_enum! {
    /// Why the robot refused a command.
    NackReason: u8 {
        /// A field was out of range.
        InvalidParameter = 1,
        /// The move runs into a reached limit.
        LimitReached = 2,
        /// The robot is in a fault state.
        Fault = 3,
        /// No SET_LIMIT yet.
        NoLimits = 4,
        /// The command is not supported by this robot.
        Unsupported = 5,
    }
}

/// The robot's pose and state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct Status {
    /// Pan, millidegrees.
    pub pan_mdeg: i32,
    /// Tilt, millidegrees.
    pub tilt_mdeg: i32,
    /// Insertion depth, micrometres.
    pub insertion_um: i32,
    /// Whether any joint is moving.
    pub moving: bool,
    /// Which limits of the movable range are reached.
    pub limits_reached: LimitFlags,
    /// Active faults.
    pub faults: RobotFaults,
}

impl Status {
    /// Payload length of STATUS.
    pub const LEN: usize = 16;

    /// A robot standing still at pan 0 and tilt 0, inserted `insertion_um`, no limit reached
    /// and no fault.
    pub const fn standing(insertion_um: i32) -> Self {
        Self {
            pan_mdeg: 0,
            tilt_mdeg: 0,
            insertion_um,
            moving: false,
            limits_reached: LimitFlags::empty(),
            faults: RobotFaults::empty(),
        }
    }
}

/// A reply from the robot.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Reply {
    /// The command with this sequence number was accepted.
    Ack {
        /// Sequence number of the acknowledged frame.
        seq: u16,
        /// Its message type.
        acked: MessageType,
    },
    /// The command with this sequence number was refused.
    Nack {
        /// Sequence number of the refused frame.
        seq: u16,
        /// Its message type.
        acked: MessageType,
        /// Why.
        reason: NackReason,
    },
    /// Pose and state.
    Status(Status),
}

impl Reply {
    /// The message type of this reply.
    pub const fn msg_type(&self) -> MessageType {
        match self {
            Self::Ack { .. } => MessageType::Ack,
            Self::Nack { .. } => MessageType::Nack,
            Self::Status(_) => MessageType::RobotStatus,
        }
    }

    pub(crate) fn payload_len(&self) -> usize {
        match self {
            Self::Ack { .. } => 3,
            Self::Nack { .. } => 4,
            Self::Status(_) => Status::LEN,
        }
    }

    pub(crate) fn check(&self) -> Result<(), InvalidField> {
        Ok(())
    }

    pub(crate) fn emit(&self, w: &mut Writer<'_>) {
        match self {
            Self::Ack { seq, acked } => {
                w.u16(*seq);
                w.u8(*acked as u8);
            }
            Self::Nack { seq, acked, reason } => {
                w.u16(*seq);
                w.u8(*acked as u8);
                w.u8(*reason as u8);
            }
            Self::Status(s) => {
                w.i32(s.pan_mdeg);
                w.i32(s.tilt_mdeg);
                w.i32(s.insertion_um);
                w.u8(u8::from(s.moving));
                w.u8(s.limits_reached.bits());
                w.u16(s.faults.bits());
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
        let reply = match msg_type {
            MessageType::Ack | MessageType::Nack => {
                let want = if msg_type == MessageType::Ack { 3 } else { 4 };
                let seq = r.u16().ok_or_else(|| bad_len(msg_type, want, payload))?;
                let t = r.u8().ok_or_else(|| bad_len(msg_type, want, payload))?;
                let acked = MessageType::from_code(t).ok_or(invalid("acked_type", i64::from(t)))?;
                if msg_type == MessageType::Ack {
                    Self::Ack { seq, acked }
                } else {
                    let code = r.u8().ok_or_else(|| bad_len(msg_type, want, payload))?;
                    let reason =
                        NackReason::from_code(code).ok_or(invalid("reason", i64::from(code)))?;
                    Self::Nack { seq, acked, reason }
                }
            }
            MessageType::RobotStatus => {
                let short = || bad_len(msg_type, Status::LEN, payload);
                let pan_mdeg = r.i32().ok_or_else(short)?;
                let tilt_mdeg = r.i32().ok_or_else(short)?;
                let insertion_um = r.i32().ok_or_else(short)?;
                let moving = match r.u8().ok_or_else(short)? {
                    0 => false,
                    1 => true,
                    v => return Err(invalid("moving", i64::from(v))),
                };
                let lim = r.u8().ok_or_else(short)?;
                let limits_reached =
                    LimitFlags::from_bits(lim).ok_or(invalid("limits_reached", i64::from(lim)))?;
                let f = r.u16().ok_or_else(short)?;
                let faults = RobotFaults::from_bits(f).ok_or(invalid("faults", i64::from(f)))?;
                Self::Status(Status {
                    pan_mdeg,
                    tilt_mdeg,
                    insertion_um,
                    moving,
                    limits_reached,
                    faults,
                })
            }
            _ => return Err(ParseError::WrongLink { msg_type }),
        };
        finish(msg_type, reply.payload_len(), payload, &r)?;
        Ok(reply)
    }
}

pub(crate) fn bad_len(msg_type: MessageType, expected: usize, payload: &[u8]) -> ParseError {
    ParseError::BadLength {
        msg_type,
        expected,
        got: payload.len(),
    }
}

/// Rejects trailing bytes: every payload has one exact length per protocol version.
pub(crate) fn finish(
    msg_type: MessageType,
    expected: usize,
    payload: &[u8],
    r: &Reader<'_>,
) -> Result<(), ParseError> {
    if r.rest().is_empty() {
        Ok(())
    } else {
        Err(bad_len(msg_type, expected, payload))
    }
}
