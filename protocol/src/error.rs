//! Errors of every protocol layer, named Operation + Condition.

use core::fmt;

use crate::MessageType;

/// Why a candidate frame on the wire was rejected by [`crate::FrameDecoder`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FrameError {
    /// More bytes than the decoder's capacity arrived before a delimiter.
    Overlong {
        /// The decoder's capacity in encoded bytes.
        limit: usize,
    },
    /// The bytes between two delimiters are not valid COBS.
    BadCobs,
    /// The decoded frame is shorter than a header plus CRC.
    TooShort {
        /// Decoded length in bytes.
        len: usize,
    },
    /// The CRC-32C at the end of the frame does not match its contents.
    BadCrc {
        /// CRC carried by the frame.
        received: u32,
        /// CRC computed over the frame.
        computed: u32,
    },
    /// The frame carries a protocol version this build does not speak.
    BadVersion {
        /// The version byte received.
        version: u8,
    },
    /// The frame's CRC is good but its message type is unknown.
    UnknownType {
        /// The type byte received.
        msg_type: u8,
    },
}

impl fmt::Display for FrameError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Overlong { limit } => write!(f, "frame longer than {limit} bytes"),
            Self::BadCobs => write!(f, "malformed COBS encoding"),
            Self::TooShort { len } => write!(f, "frame of {len} bytes is too short"),
            Self::BadCrc { received, computed } => write!(
                f,
                "CRC mismatch: frame says {received:#010x}, contents give {computed:#010x}"
            ),
            Self::BadVersion { version } => {
                write!(
                    f,
                    "protocol version {version} (this build speaks {})",
                    crate::VERSION
                )
            }
            Self::UnknownType { msg_type } => write!(f, "unknown message type {msg_type:#04x}"),
        }
    }
}

/// Why a frame with a good CRC does not hold a valid message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ParseError {
    /// The payload length is not the one this message type has.
    BadLength {
        /// The message type.
        msg_type: MessageType,
        /// The length (or, for variable messages, the minimum length) expected.
        expected: usize,
        /// The length received.
        got: usize,
    },
    /// A field holds a value outside its documented range.
    InvalidField {
        /// The message type.
        msg_type: MessageType,
        /// The field's name as in docs/protocol.md.
        field: &'static str,
        /// The value received.
        value: i64,
    },
    /// The frame belongs to another link than the one parsed for.
    WrongLink {
        /// The message type received.
        msg_type: MessageType,
    },
}

impl fmt::Display for ParseError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::BadLength {
                msg_type,
                expected,
                got,
            } => write!(
                f,
                "{msg_type:?}: payload of {got} bytes, expected {expected}"
            ),
            Self::InvalidField {
                msg_type,
                field,
                value,
            } => write!(f, "{msg_type:?}: field {field} has invalid value {value}"),
            Self::WrongLink { msg_type } => write!(f, "{msg_type:?} is not a message of this link"),
        }
    }
}

/// A field whose value its message does not allow: what a message's check reports, before it
/// is encoded (an [`EncodeError`]) or after it is parsed (a [`ParseError`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct InvalidField {
    /// The field's name as in docs/protocol.md.
    pub field: &'static str,
    /// The value it holds.
    pub value: i64,
}

impl InvalidField {
    /// `field` holds `value`, which it may not.
    pub(crate) fn new(field: &'static str, value: i64) -> Self {
        Self { field, value }
    }
}

/// Why a message could not be encoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EncodeError {
    /// The output slice is smaller than the encoded frame.
    BufferTooSmall {
        /// Bytes needed (worst case for this message).
        needed: usize,
        /// Bytes given.
        got: usize,
    },
    /// The payload exceeds [`crate::MAX_PAYLOAD_LEN`].
    PayloadTooLong {
        /// Payload length.
        len: usize,
    },
    /// A field holds a value outside its documented range; nothing was written.
    InvalidField {
        /// The field's name as in docs/protocol.md.
        field: &'static str,
        /// The value given.
        value: i64,
    },
}

impl fmt::Display for EncodeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::BufferTooSmall { needed, got } => {
                write!(f, "output buffer of {got} bytes, {needed} needed")
            }
            Self::PayloadTooLong { len } => write!(
                f,
                "payload of {len} bytes exceeds the maximum {}",
                crate::MAX_PAYLOAD_LEN
            ),
            Self::InvalidField { field, value } => {
                write!(f, "field {field} has invalid value {value}")
            }
        }
    }
}
