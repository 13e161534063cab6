//! Autoscope wire protocol: every byte that crosses a wire between the controller, the robot,
//! the ergonomic sensors, the console and the frame streamer.
//!
//! `#![no_std]`, no `alloc`, no `unsafe`. The format is specified in `docs/protocol.md`:
//!
//! ```text
//! wire:   COBS( version | type | seq (u16 LE) | payload | CRC-32C (u32 LE) ) 0x00
//! ```
//!
//! * [`encode`] writes one complete wire frame (with its delimiter) into a caller slice.
//! * [`FrameDecoder`] rebuilds frames from a byte stream of any chunking, resynchronising byte
//!   by byte after garbage, and names every outcome.
//! * [`Message::parse`] turns a verified [`RawFrame`] into a typed message.
//! * [`SeqTracker`] tells loss, duplication and reordering from sequence numbers.
//!
//! Message families live in [`robot`], [`sensor`], [`console`] and [`stream`].
#![no_std]
#![forbid(unsafe_code)]
#![warn(missing_docs)]

pub mod bridge;
pub mod cobs;
pub mod console;
pub mod decision;
mod decoder;
mod error;
pub mod examples;
pub mod params;
pub mod robot;
pub mod sensor;
mod seq;
pub mod stream;
mod wire;

pub use decoder::{DecoderStats, FeedResult, FrameDecoder, RawFrame};
pub use error::{EncodeError, FrameError, InvalidField, ParseError};
pub use seq::{SeqEvent, SeqTracker};

/// Protocol version carried in every frame. Any incompatible change of a layout increments it.
pub const VERSION: u8 = 1;
/// Bytes before the payload: version, type, sequence number.
pub const HEADER_LEN: usize = 4;
/// Bytes of the trailing CRC.
pub const CRC_LEN: usize = 4;
/// Largest payload of any message.
pub const MAX_PAYLOAD_LEN: usize = 2048;
/// Largest frame before COBS encoding.
pub const MAX_FRAME_LEN: usize = HEADER_LEN + MAX_PAYLOAD_LEN + CRC_LEN;
/// Largest COBS-encoded frame, without the delimiter: the capacity a [`FrameDecoder`] needs
/// to receive every message.
pub const MAX_ENCODED_LEN: usize = cobs::max_encoded_len(MAX_FRAME_LEN);
/// Largest frame on the wire, delimiter included: the buffer [`encode`] needs at most.
pub const MAX_WIRE_LEN: usize = MAX_ENCODED_LEN + 1;
/// Decoder capacity that holds every message except frame-stream chunks (robot, sensor and
/// console links).
pub const CONTROL_LINK_ENCODED_LEN: usize = cobs::max_encoded_len(HEADER_LEN + 64 + CRC_LEN);

/// The CRC of every frame: CRC-32C (Castagnoli), polynomial 0x1EDC6F41 (reflected 0x82F63B78),
/// init 0xFFFFFFFF, reflected in and out, final XOR 0xFFFFFFFF; check value of "123456789"
/// is 0xE3069283.
pub const CRC32C: crc::Crc<u32> = crc::Crc::<u32>::new(&crc::CRC_32_ISCSI);

/// Worst-case wire length of a frame with `payload_len` payload bytes, delimiter included.
pub const fn wire_len_for_payload(payload_len: usize) -> usize {
    cobs::max_encoded_len(HEADER_LEN + payload_len + CRC_LEN) + 1
}

/// A fieldless enum with one wire code per variant, and what every such enum needs: `ALL` (in
/// code order), `from_code` (unknown codes are `None`), `code`, and with `=> "NAME"` labels
/// on every variant, `name`. The enum derives `Debug, Clone, Copy, PartialEq, Eq, Hash`; more
/// derives and docs go in the attributes before its name.
///
/// ```
/// autoscope_protocol::code_enum! {
///     /// A colour.
///     Colour: u8 {
///         /// Red.
///         Red = 1 => "RED",
///         /// Green.
///         Green = 2 => "GREEN",
///     }
/// }
/// assert_eq!(Colour::from_code(2), Some(Colour::Green));
/// assert_eq!((Colour::Red.code(), Colour::Red.name()), (1, "RED"));
/// ```
#[macro_export]
macro_rules! code_enum {
    ($(#[$m:meta])* $name:ident : $repr:ty {
        $($(#[$vm:meta])* $var:ident = $val:literal => $label:literal,)*
    }) => {
        $crate::code_enum! { $(#[$m])* $name: $repr { $($(#[$vm])* $var = $val,)* } }
        impl $name {
            /// The name of the value in the docs.
            pub const fn name(self) -> &'static str {
                match self { $(Self::$var => $label,)* }
            }
        }
    };
    ($(#[$m:meta])* $name:ident : $repr:ty { $($(#[$vm:meta])* $var:ident = $val:literal,)* }) => {
        $(#[$m])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
        pub enum $name { $($(#[$vm])* $var = $val,)* }
        impl $name {
            /// Every value, in code order.
            pub const ALL: &'static [$name] = &[$($name::$var,)*];
            /// The value with this wire code.
            pub const fn from_code(code: $repr) -> Option<Self> {
                match code { $($val => Some(Self::$var),)* _ => None }
            }
            /// The wire code.
            pub const fn code(self) -> $repr { self as $repr }
        }
    };
}

code_enum! {
    /// The type byte of a frame.
    #[derive(PartialOrd, Ord)]
    MessageType: u8 {
        /// MOVE_LEFT (robot link).
        MoveLeft = 0x10 => "MOVE_LEFT",
        /// MOVE_RIGHT (robot link).
        MoveRight = 0x11 => "MOVE_RIGHT",
        /// MOVE_UP (robot link).
        MoveUp = 0x12 => "MOVE_UP",
        /// MOVE_DOWN (robot link).
        MoveDown = 0x13 => "MOVE_DOWN",
        /// MOVE_FORWARD (robot link).
        MoveForward = 0x14 => "MOVE_FORWARD",
        /// MOVE_BACK (robot link).
        MoveBack = 0x15 => "MOVE_BACK",
        /// STOP_MANIPULATION (robot link).
        StopManipulation = 0x16 => "STOP_MANIPULATION",
        /// SET_LIMIT (robot link).
        SetLimit = 0x17 => "SET_LIMIT",
        /// HEARTBEAT (robot link).
        Heartbeat = 0x18 => "HEARTBEAT",
        /// STATUS_REQUEST to the robot.
        RobotStatusRequest = 0x19 => "STATUS_REQUEST",
        /// ACK from the robot.
        Ack = 0x20 => "ACK",
        /// NACK from the robot.
        Nack = 0x21 => "NACK",
        /// STATUS from the robot.
        RobotStatus = 0x22 => "STATUS",
        /// ERGO_SAMPLE (sensor link).
        ErgoSample = 0x30 => "ERGO_SAMPLE",
        /// ARM (console -> controller).
        Arm = 0x40 => "ARM",
        /// DISARM (console -> controller).
        Disarm = 0x41 => "DISARM",
        /// EMERGENCY_STOP (console -> controller).
        EmergencyStop = 0x42 => "EMERGENCY_STOP",
        /// SET_PARAM (console -> controller).
        SetParam = 0x43 => "SET_PARAM",
        /// GET_PARAM (console -> controller).
        GetParam = 0x44 => "GET_PARAM",
        /// STATUS_REQUEST to the controller.
        ConsoleStatusRequest = 0x45 => "STATUS_REQUEST",
        /// CONSOLE_HEARTBEAT (console -> controller): the console is alive.
        ConsoleHeartbeat = 0x46 => "CONSOLE_HEARTBEAT",
        /// TELEMETRY (controller -> console).
        Telemetry = 0x50 => "TELEMETRY",
        /// EVENT (controller -> console).
        Event = 0x51 => "EVENT",
        /// PARAM_VALUE (controller -> console).
        ParamValue = 0x52 => "PARAM_VALUE",
        /// PARAM_REFUSED (controller -> console).
        ParamRefused = 0x53 => "PARAM_REFUSED",
        /// STATUS from the controller.
        ControllerStatus = 0x54 => "STATUS",
        /// LINK_HEALTH (controller -> console): one link's counters.
        LinkHealth = 0x55 => "LINK_HEALTH",
        /// DECISION (controller -> console): why the cycle sent what it sent.
        Decision = 0x56 => "DECISION",
        /// ROBOT_HEALTH (controller -> console): the robot's pose, faults and reply counters, and
        /// the camera frames taken.
        RobotHealth = 0x57 => "ROBOT_HEALTH",
        /// FRAME_HEADER (frame stream).
        FrameHeader = 0x60 => "FRAME_HEADER",
        /// FRAME_CHUNK (frame stream).
        FrameChunk = 0x61 => "FRAME_CHUNK",
        /// FRAME_END (frame stream).
        FrameEnd = 0x62 => "FRAME_END",
    }
}

impl MessageType {
    /// Whether the controller sends this type to the robot.
    pub const fn is_robot_command(self) -> bool {
        (self as u8) >= 0x10 && (self as u8) <= 0x19
    }

    /// Whether this type is one of the six moves (MOVE_LEFT ..= MOVE_BACK).
    pub const fn is_move(self) -> bool {
        (self as u8) >= MessageType::MoveLeft as u8 && (self as u8) <= MessageType::MoveBack as u8
    }
}

/// Any message of the protocol.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Message<'a> {
    /// Controller -> robot.
    RobotCommand(robot::Command),
    /// Robot -> controller.
    RobotReply(robot::Reply),
    /// Sensor -> controller.
    Sensor(sensor::ErgoSample),
    /// Console -> controller.
    Console(console::ConsoleCommand),
    /// Controller -> console.
    Controller(console::ControllerMessage),
    /// Host -> controller frame stream.
    Stream(stream::StreamMessage<'a>),
}

impl<'a> Message<'a> {
    /// The frame type byte of this message.
    pub const fn msg_type(&self) -> MessageType {
        match self {
            Self::RobotCommand(m) => m.msg_type(),
            Self::RobotReply(m) => m.msg_type(),
            Self::Sensor(_) => MessageType::ErgoSample,
            Self::Console(m) => m.msg_type(),
            Self::Controller(m) => m.msg_type(),
            Self::Stream(m) => m.msg_type(),
        }
    }

    /// Length of the payload in bytes.
    pub fn payload_len(&self) -> usize {
        match self {
            Self::RobotCommand(m) => m.payload_len(),
            Self::RobotReply(m) => m.payload_len(),
            Self::Sensor(_) => sensor::ErgoSample::LEN,
            Self::Console(m) => m.payload_len(),
            Self::Controller(m) => m.payload_len(),
            Self::Stream(m) => m.payload_len(),
        }
    }

    fn check(&self) -> Result<(), InvalidField> {
        match self {
            Self::RobotCommand(m) => m.check(),
            Self::RobotReply(m) => m.check(),
            Self::Sensor(m) => m.check(),
            Self::Console(m) => m.check(),
            Self::Controller(m) => m.check(),
            Self::Stream(m) => m.check(),
        }
    }

    fn emit(&self, w: &mut wire::Writer<'_>) {
        match self {
            Self::RobotCommand(m) => m.emit(w),
            Self::RobotReply(m) => m.emit(w),
            Self::Sensor(m) => m.emit(w),
            Self::Console(m) => m.emit(w),
            Self::Controller(m) => m.emit(w),
            Self::Stream(m) => m.emit(w),
        }
    }

    /// Parses a verified frame into a typed message.
    pub fn parse(frame: &RawFrame<'a>) -> Result<Self, ParseError> {
        let t = frame.msg_type;
        let p = frame.payload;
        Ok(match t as u8 {
            0x10..=0x19 => Self::RobotCommand(robot::Command::parse(t, p)?),
            0x20..=0x22 => Self::RobotReply(robot::Reply::parse(t, p)?),
            0x30 => Self::Sensor(sensor::ErgoSample::parse(t, p)?),
            0x40..=0x46 => Self::Console(console::ConsoleCommand::parse(t, p)?),
            0x50..=0x57 => Self::Controller(console::ControllerMessage::parse(t, p)?),
            _ => Self::Stream(stream::StreamMessage::parse(t, p)?),
        })
    }
}

/// Encodes `msg` with sequence number `seq` as one wire frame (COBS, trailing 0x00) into
/// `out`; returns the number of bytes written. Nothing is written on error.
///
/// `out` of [`wire_len_for_payload`]`(msg.payload_len())` bytes (at most [`MAX_WIRE_LEN`])
/// always suffices.
pub fn encode(msg: &Message<'_>, seq: u16, out: &mut [u8]) -> Result<usize, EncodeError> {
    msg.check()
        .map_err(|InvalidField { field, value }| EncodeError::InvalidField { field, value })?;
    let payload_len = msg.payload_len();
    if payload_len > MAX_PAYLOAD_LEN {
        return Err(EncodeError::PayloadTooLong { len: payload_len });
    }
    let needed = wire_len_for_payload(payload_len);
    if out.len() < needed {
        return Err(EncodeError::BufferTooSmall {
            needed,
            got: out.len(),
        });
    }
    let mut raw = [0u8; MAX_FRAME_LEN];
    let frame_len = HEADER_LEN + payload_len + CRC_LEN;
    let body = HEADER_LEN + payload_len;
    {
        let mut w = wire::Writer::new(&mut raw[..body]);
        w.u8(VERSION);
        w.u8(msg.msg_type() as u8);
        w.u16(seq);
        msg.emit(&mut w);
    }
    let crc = CRC32C.checksum(&raw[..body]);
    raw[body..frame_len].copy_from_slice(&crc.to_le_bytes());
    let n = cobs::encode(&raw[..frame_len], &mut out[..needed - 1]).ok_or(
        EncodeError::BufferTooSmall {
            needed,
            got: out.len(),
        },
    )?;
    out[n] = 0;
    Ok(n + 1)
}
