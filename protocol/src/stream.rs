//! Frame stream, host -> controller: a header, payload chunks, and an end marker with a
//! CRC-32C of the whole frame; plus [`FrameAssembler`], which rebuilds frames into a caller
//! buffer and hands out only complete, verified ones.

use crate::InvalidField;
use core::fmt;

use crate::MessageType;
use crate::error::ParseError;
use crate::robot::{bad_len, finish};
use crate::wire::{Reader, Writer};

/// Largest width or height of a streamed image.
pub const MAX_DIMENSION: u16 = 4096;
/// Largest number of pixel bytes in one chunk.
pub const MAX_CHUNK_DATA: usize = crate::MAX_PAYLOAD_LEN - 8;
/// Invalid marker in a depth image.
pub const DEPTH_INVALID: u16 = 0xFFFF;
/// Fractional bits of a depth image's disparities (1/16 px), as the stereo engine's.
pub const DEPTH_FRAC_BITS: u32 = 4;

crate::code_enum! {
    /// How the two views are laid out in a frame's payload.
    Layout: u8 {
        /// One image `width` wide: left half is the left view, right half the right view.
        SideBySide = 0,
        /// Two images `width` x `height`: the left view, then the right view.
        Separate = 1,
        /// The left view, then a depth image `width` x `height` of u16 little-endian disparities
        /// in 1/16 px ([`DEPTH_INVALID`] = unknown), from an external reconstruction unit.
        LeftPlusDepth = 2,
    }
}

crate::code_enum! {
    /// Pixel format of the colour views.
    PixelFormat: u8 {
        /// 8-bit RGB, 3 bytes a pixel.
        Rgb8 = 0,
        /// 8-bit grey, 1 byte a pixel.
        Gray8 = 1,
    }
}

impl PixelFormat {
    /// Bytes per pixel.
    pub const fn bytes_per_pixel(self) -> usize {
        match self {
            Self::Rgb8 => 3,
            Self::Gray8 => 1,
        }
    }
}

/// Announces a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct FrameHeader {
    /// Frame id, increasing by one per frame.
    pub frame_id: u32,
    /// Width in pixels (of the whole side-by-side image, or of one view).
    pub width: u16,
    /// Height in pixels.
    pub height: u16,
    /// Layout of the views.
    pub layout: Layout,
    /// Pixel format of the colour views.
    pub pixel_format: PixelFormat,
    /// Capture time on the host, microseconds.
    pub timestamp_us: u64,
}

impl FrameHeader {
    /// Payload length of FRAME_HEADER.
    pub const LEN: usize = 4 + 2 + 2 + 1 + 1 + 4 + 8;

    /// Bytes of pixel data this frame carries.
    pub const fn payload_len(&self) -> usize {
        let px = self.width as usize * self.height as usize;
        let bpp = self.pixel_format.bytes_per_pixel();
        match self.layout {
            Layout::SideBySide => px * bpp,
            Layout::Separate => 2 * px * bpp,
            Layout::LeftPlusDepth => px * bpp + 2 * px,
        }
    }

    /// The FRAME_HEADER payload of this header (the bytes inside the wire frame).
    pub fn to_bytes(&self) -> [u8; Self::LEN] {
        let mut out = [0u8; Self::LEN];
        let mut w = Writer::new(&mut out);
        StreamMessage::Header(*self).emit(&mut w);
        out
    }

    /// Parses and checks a FRAME_HEADER payload (as written by [`FrameHeader::to_bytes`]).
    pub fn from_bytes(payload: &[u8]) -> Result<Self, ParseError> {
        match StreamMessage::parse(MessageType::FrameHeader, payload)? {
            StreamMessage::Header(h) => Ok(h),
            _ => Err(ParseError::InvalidField {
                msg_type: MessageType::FrameHeader,
                field: "type",
                value: 0,
            }),
        }
    }

    fn check(&self) -> Result<(), InvalidField> {
        if self.width == 0 || self.width > MAX_DIMENSION {
            return Err(InvalidField::new("width", i64::from(self.width)));
        }
        if self.height == 0 || self.height > MAX_DIMENSION {
            return Err(InvalidField::new("height", i64::from(self.height)));
        }
        if self.layout == Layout::SideBySide && !self.width.is_multiple_of(2) {
            return Err(InvalidField::new("width", i64::from(self.width)));
        }
        Ok(())
    }
}

/// A slice of a frame's payload.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct FrameChunk<'a> {
    /// The frame it belongs to.
    pub frame_id: u32,
    /// Byte offset in the frame payload.
    pub offset: u32,
    /// 1..=[`MAX_CHUNK_DATA`] bytes.
    pub data: &'a [u8],
}

/// Closes a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct FrameEnd {
    /// The frame it closes.
    pub frame_id: u32,
    /// CRC-32C of the whole payload.
    pub checksum: u32,
}

/// A frame-stream message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum StreamMessage<'a> {
    /// FRAME_HEADER.
    Header(FrameHeader),
    /// FRAME_CHUNK.
    Chunk(FrameChunk<'a>),
    /// FRAME_END.
    End(FrameEnd),
}

impl<'a> StreamMessage<'a> {
    /// The message type.
    pub const fn msg_type(&self) -> MessageType {
        match self {
            Self::Header(_) => MessageType::FrameHeader,
            Self::Chunk(_) => MessageType::FrameChunk,
            Self::End(_) => MessageType::FrameEnd,
        }
    }

    pub(crate) fn payload_len(&self) -> usize {
        match self {
            Self::Header(_) => FrameHeader::LEN,
            Self::Chunk(c) => 8 + c.data.len(),
            Self::End(_) => 8,
        }
    }

    pub(crate) fn check(&self) -> Result<(), InvalidField> {
        match self {
            Self::Header(h) => h.check(),
            Self::Chunk(c) if c.data.is_empty() || c.data.len() > MAX_CHUNK_DATA => {
                Err(InvalidField::new("data", c.data.len() as i64))
            }
            _ => Ok(()),
        }
    }

    pub(crate) fn emit(&self, w: &mut Writer<'_>) {
        match self {
            Self::Header(h) => {
                w.u32(h.frame_id);
                w.u16(h.width);
                w.u16(h.height);
                w.u8(h.layout as u8);
                w.u8(h.pixel_format as u8);
                w.u32(h.payload_len() as u32);
                w.u64(h.timestamp_us);
            }
            Self::Chunk(c) => {
                w.u32(c.frame_id);
                w.u32(c.offset);
                w.put(c.data);
            }
            Self::End(e) => {
                w.u32(e.frame_id);
                w.u32(e.checksum);
            }
        }
    }

    pub(crate) fn parse(msg_type: MessageType, payload: &'a [u8]) -> Result<Self, ParseError> {
        let mut r = Reader::new(payload);
        let invalid = |field, value: i64| ParseError::InvalidField {
            msg_type,
            field,
            value,
        };
        let msg = match msg_type {
            MessageType::FrameHeader => {
                let short = || bad_len(msg_type, FrameHeader::LEN, payload);
                let frame_id = r.u32().ok_or_else(short)?;
                let width = r.u16().ok_or_else(short)?;
                let height = r.u16().ok_or_else(short)?;
                let v = r.u8().ok_or_else(short)?;
                let layout = Layout::from_code(v).ok_or(invalid("layout", i64::from(v)))?;
                let v = r.u8().ok_or_else(short)?;
                let pixel_format =
                    PixelFormat::from_code(v).ok_or(invalid("pixel_format", i64::from(v)))?;
                let payload_len = r.u32().ok_or_else(short)?;
                let h = FrameHeader {
                    frame_id,
                    width,
                    height,
                    layout,
                    pixel_format,
                    timestamp_us: r.u64().ok_or_else(short)?,
                };
                h.check()
                    .map_err(|InvalidField { field: f, value: v }| invalid(f, v))?;
                if payload_len as usize != h.payload_len() {
                    return Err(invalid("payload_len", i64::from(payload_len)));
                }
                Self::Header(h)
            }
            MessageType::FrameChunk => {
                let short = || bad_len(msg_type, 9, payload);
                let frame_id = r.u32().ok_or_else(short)?;
                let offset = r.u32().ok_or_else(short)?;
                let data = r.rest();
                if data.is_empty() {
                    return Err(short());
                }
                return Ok(Self::Chunk(FrameChunk {
                    frame_id,
                    offset,
                    data,
                }));
            }
            MessageType::FrameEnd => {
                let short = || bad_len(msg_type, 8, payload);
                Self::End(FrameEnd {
                    frame_id: r.u32().ok_or_else(short)?,
                    checksum: r.u32().ok_or_else(short)?,
                })
            }
            _ => return Err(ParseError::WrongLink { msg_type }),
        };
        finish(msg_type, msg.payload_len(), payload, &r)?;
        Ok(msg)
    }
}

/// Why the assembler dropped a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum AssembleError {
    /// The frame's payload does not fit the caller's buffer.
    FrameTooLarge {
        /// Payload bytes announced.
        len: usize,
        /// Buffer capacity.
        capacity: usize,
    },
    /// A chunk or end arrived without its header (or for another frame).
    UnexpectedFrame {
        /// Frame id received.
        frame_id: u32,
    },
    /// A chunk's offset is not where the previous chunk ended (a chunk was lost).
    OutOfOrderChunk {
        /// Offset expected.
        expected: u32,
        /// Offset received.
        got: u32,
    },
    /// A chunk runs past the announced payload length.
    ChunkOverrun {
        /// Offset of the chunk.
        offset: u32,
    },
    /// FRAME_END arrived before the whole payload.
    Incomplete {
        /// Bytes received.
        received: usize,
        /// Bytes announced.
        expected: usize,
    },
    /// The payload's CRC-32C does not match FRAME_END.
    BadChecksum {
        /// CRC in FRAME_END.
        expected: u32,
        /// CRC of the received payload.
        computed: u32,
    },
    /// A new header arrived before the previous frame ended.
    Abandoned {
        /// Id of the frame that was abandoned.
        frame_id: u32,
    },
}

impl fmt::Display for AssembleError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::FrameTooLarge { len, capacity } => {
                write!(f, "frame of {len} bytes exceeds the buffer of {capacity}")
            }
            Self::UnexpectedFrame { frame_id } => {
                write!(f, "data for frame {frame_id} without its header")
            }
            Self::OutOfOrderChunk { expected, got } => {
                write!(f, "chunk at offset {got}, expected {expected} (chunk lost)")
            }
            Self::ChunkOverrun { offset } => write!(f, "chunk at {offset} runs past the frame"),
            Self::Incomplete { received, expected } => {
                write!(f, "frame ended after {received} of {expected} bytes")
            }
            Self::BadChecksum { expected, computed } => write!(
                f,
                "frame checksum {computed:#010x} does not match {expected:#010x}"
            ),
            Self::Abandoned { frame_id } => write!(f, "frame {frame_id} abandoned unfinished"),
        }
    }
}

/// Rebuilds streamed frames into a caller-provided buffer.
///
/// Only a frame whose every byte arrived in order and whose CRC-32C matches is returned by
/// [`FrameAssembler::end`]; anything else is dropped whole and reported, so a consumer never
/// sees a half-written frame.
pub struct FrameAssembler<'b> {
    buf: &'b mut [u8],
    header: Option<FrameHeader>,
    received: usize,
    digest: crc::Digest<'static, u32>,
    /// Frames completed and verified.
    pub frames_completed: u32,
    /// Frames dropped for any reason.
    pub frames_dropped: u32,
}

impl<'b> FrameAssembler<'b> {
    /// An assembler writing into `buf` (its length bounds the frame size).
    pub fn new(buf: &'b mut [u8]) -> Self {
        Self {
            buf,
            header: None,
            received: 0,
            digest: crate::CRC32C.digest(),
            frames_completed: 0,
            frames_dropped: 0,
        }
    }

    /// Feeds one stream message; returns the completed frame on a verified FRAME_END.
    pub fn push(
        &mut self,
        msg: &StreamMessage<'_>,
    ) -> Result<Option<(FrameHeader, &[u8])>, AssembleError> {
        match msg {
            StreamMessage::Header(h) => self.header(h).map(|_| None),
            StreamMessage::Chunk(c) => self.chunk(c).map(|_| None),
            StreamMessage::End(e) => self.end(e).map(Some),
        }
    }

    fn drop_current(&mut self) {
        if self.header.take().is_some() {
            self.frames_dropped = self.frames_dropped.saturating_add(1);
        }
        self.received = 0;
    }

    /// Starts a frame. An unfinished previous frame is dropped and reported.
    pub fn header(&mut self, h: &FrameHeader) -> Result<(), AssembleError> {
        let abandoned = self.header.map(|p| p.frame_id);
        self.drop_current();
        let len = h.payload_len();
        if len > self.buf.len() {
            self.frames_dropped = self.frames_dropped.saturating_add(1);
            return Err(AssembleError::FrameTooLarge {
                len,
                capacity: self.buf.len(),
            });
        }
        self.header = Some(*h);
        self.digest = crate::CRC32C.digest();
        match abandoned {
            Some(frame_id) => Err(AssembleError::Abandoned { frame_id }),
            None => Ok(()),
        }
    }

    /// Adds a chunk; a lost or foreign chunk drops the frame.
    pub fn chunk(&mut self, c: &FrameChunk<'_>) -> Result<(), AssembleError> {
        let Some(h) = self.header.filter(|h| h.frame_id == c.frame_id) else {
            return Err(AssembleError::UnexpectedFrame {
                frame_id: c.frame_id,
            });
        };
        if c.offset as usize != self.received {
            let expected = self.received as u32;
            self.drop_current();
            return Err(AssembleError::OutOfOrderChunk {
                expected,
                got: c.offset,
            });
        }
        let end = self.received + c.data.len();
        let Some(dst) = self
            .buf
            .get_mut(self.received..end)
            .filter(|_| end <= h.payload_len())
        else {
            self.drop_current();
            return Err(AssembleError::ChunkOverrun { offset: c.offset });
        };
        dst.copy_from_slice(c.data);
        self.digest.update(c.data);
        self.received = end;
        Ok(())
    }

    /// Closes the frame: returns it if complete and its checksum matches.
    pub fn end(&mut self, e: &FrameEnd) -> Result<(FrameHeader, &[u8]), AssembleError> {
        let Some(h) = self.header.filter(|h| h.frame_id == e.frame_id) else {
            return Err(AssembleError::UnexpectedFrame {
                frame_id: e.frame_id,
            });
        };
        if self.received != h.payload_len() {
            let received = self.received;
            self.drop_current();
            return Err(AssembleError::Incomplete {
                received,
                expected: h.payload_len(),
            });
        }
        let digest = core::mem::replace(&mut self.digest, crate::CRC32C.digest());
        let computed = digest.finalize();
        self.header = None;
        self.received = 0;
        if computed != e.checksum {
            self.frames_dropped = self.frames_dropped.saturating_add(1);
            return Err(AssembleError::BadChecksum {
                expected: e.checksum,
                computed,
            });
        }
        self.frames_completed = self.frames_completed.saturating_add(1);
        Ok((h, self.buf.get(..h.payload_len()).unwrap_or(&[])))
    }
}

/// CRC-32C of a frame payload, as carried in [`FrameEnd::checksum`].
pub fn frame_checksum(payload: &[u8]) -> u32 {
    crate::CRC32C.checksum(payload)
}
