//! Incremental frame decoder over a fixed buffer.

use crate::error::FrameError;
use crate::{CRC_LEN, CRC32C, HEADER_LEN, MessageType, VERSION, cobs};

/// A frame whose CRC, version and type were verified; its payload is not parsed yet.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RawFrame<'a> {
    /// The message type.
    pub msg_type: MessageType,
    /// The sender's sequence number.
    pub seq: u16,
    /// The payload bytes.
    pub payload: &'a [u8],
    /// The CRC-32C the frame carried (verified equal to the one computed over it).
    pub crc: u32,
}

/// What one call to [`FrameDecoder::feed`] produced.
#[derive(Debug)]
pub enum FeedResult<'d, 'i> {
    /// Every input byte was consumed and no frame completed.
    Consumed,
    /// A verified frame; `remaining` is the input after its delimiter (feed it next).
    Frame {
        /// The frame.
        frame: RawFrame<'d>,
        /// Input not consumed yet.
        remaining: &'i [u8],
    },
    /// A candidate frame was rejected; `remaining` is the input not consumed yet.
    Error {
        /// Why.
        error: FrameError,
        /// Input not consumed yet.
        remaining: &'i [u8],
    },
}

/// Counters of a decoder's history.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DecoderStats {
    /// Frames delivered.
    pub frames: u32,
    /// Candidates rejected (every [`FeedResult::Error`]).
    pub errors: u32,
    /// Bytes skipped as garbage in front of a frame that was then recovered.
    pub resync_bytes: u32,
}

/// Rebuilds frames from a byte stream split anyhow, in a fixed buffer of `N` encoded bytes.
///
/// Every 0x00 ends a candidate. A candidate is decoded from its first byte; if that fails
/// (garbage glued in front of a frame without a delimiter in between), it is retried from each
/// later byte, so a frame preceded by garbage is still recovered. Only a candidate whose CRC
/// matches is ever returned. A candidate longer than `N` is reported as
/// [`FrameError::Overlong`] once, and the decoder keeps only its latest bytes, so a frame at its
/// end can still be found. Work per input byte is bounded: O(1) while accumulating and
/// O(N) per retry offset at a delimiter (at most N offsets).
pub struct FrameDecoder<const N: usize> {
    buf: [u8; N],
    len: usize,
    overflowed: bool,
    out: [u8; N],
    stats: DecoderStats,
}

impl<const N: usize> Default for FrameDecoder<N> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const N: usize> FrameDecoder<N> {
    /// An empty decoder.
    pub const fn new() -> Self {
        Self {
            buf: [0; N],
            len: 0,
            overflowed: false,
            out: [0; N],
            stats: DecoderStats {
                frames: 0,
                errors: 0,
                resync_bytes: 0,
            },
        }
    }

    /// Counters so far.
    pub fn stats(&self) -> DecoderStats {
        self.stats
    }

    /// Forgets a partial candidate (e.g. after the link was reopened).
    pub fn reset(&mut self) {
        self.len = 0;
        self.overflowed = false;
    }

    /// Consumes all of `input`, calling `on` with every verified frame and every rejected
    /// candidate in order: the decode loop every link needs, written once.
    pub fn for_each_frame(
        &mut self,
        mut input: &[u8],
        mut on: impl FnMut(Result<RawFrame<'_>, FrameError>),
    ) {
        loop {
            match self.feed(input) {
                FeedResult::Consumed => return,
                FeedResult::Frame { frame, remaining } => {
                    on(Ok(frame));
                    input = remaining;
                }
                FeedResult::Error { error, remaining } => {
                    on(Err(error));
                    input = remaining;
                }
            }
        }
    }

    /// Consumes input up to the next completed frame or error.
    pub fn feed<'d, 'i>(&'d mut self, input: &'i [u8]) -> FeedResult<'d, 'i> {
        let mut i = 0;
        while i < input.len() {
            let byte = input[i];
            i += 1;
            if byte != 0 {
                if self.len == N {
                    // Keep the newest half: a frame may still end this candidate.
                    let keep = N / 2;
                    self.buf.copy_within(N - keep.., 0);
                    self.len = keep;
                    if !self.overflowed {
                        self.overflowed = true;
                        self.stats.errors = self.stats.errors.saturating_add(1);
                        if N > 0 {
                            self.buf[self.len] = byte;
                            self.len += 1;
                        }
                        return FeedResult::Error {
                            error: FrameError::Overlong { limit: N },
                            remaining: &input[i..],
                        };
                    }
                }
                if self.len < N {
                    self.buf[self.len] = byte;
                    self.len += 1;
                }
                continue;
            }
            // Delimiter: decide on the candidate.
            let len = core::mem::take(&mut self.len);
            let overflowed = core::mem::take(&mut self.overflowed);
            if len == 0 {
                continue;
            }
            match self.decode_candidate(len, overflowed) {
                Ok((start, out_len)) => {
                    self.stats.frames = self.stats.frames.saturating_add(1);
                    self.stats.resync_bytes = self.stats.resync_bytes.saturating_add(start as u32);
                    match frame_from(&self.out[..out_len]) {
                        Ok(frame) => {
                            return FeedResult::Frame {
                                frame,
                                remaining: &input[i..],
                            };
                        }
                        Err(error) => {
                            self.stats.frames -= 1;
                            self.stats.errors = self.stats.errors.saturating_add(1);
                            return FeedResult::Error {
                                error,
                                remaining: &input[i..],
                            };
                        }
                    }
                }
                Err(Some(error)) => {
                    self.stats.errors = self.stats.errors.saturating_add(1);
                    return FeedResult::Error {
                        error,
                        remaining: &input[i..],
                    };
                }
                Err(None) => {}
            }
        }
        FeedResult::Consumed
    }

    /// Finds the first offset from which the candidate decodes with a matching CRC. Returns
    /// that offset and the decoded length, or the error of the whole candidate (`None` when
    /// it was already reported as overlong).
    fn decode_candidate(
        &mut self,
        len: usize,
        overflowed: bool,
    ) -> Result<(usize, usize), Option<FrameError>> {
        let mut first_error = None;
        for start in 0..len {
            let enc = &self.buf[start..len];
            if start > 0 && !cobs::chain_lands_on_end(enc) {
                continue;
            }
            match check_crc(enc, &mut self.out) {
                Ok(n) => return Ok((start, n)),
                Err(e) => {
                    if start == 0 {
                        first_error = Some(e);
                    }
                }
            }
        }
        if overflowed {
            Err(None)
        } else {
            Err(first_error.or(Some(FrameError::BadCobs)))
        }
    }
}

/// COBS-decodes `enc` into `out` and verifies length and CRC; returns the decoded length.
fn check_crc(enc: &[u8], out: &mut [u8]) -> Result<usize, FrameError> {
    let n = cobs::decode(enc, out).ok_or(FrameError::BadCobs)?;
    if n < HEADER_LEN + CRC_LEN {
        return Err(FrameError::TooShort { len: n });
    }
    let body = n - CRC_LEN;
    let computed = CRC32C.checksum(&out[..body]);
    let mut crc = [0u8; 4];
    crc.copy_from_slice(&out[body..n]);
    let received = u32::from_le_bytes(crc);
    if computed != received {
        return Err(FrameError::BadCrc { received, computed });
    }
    Ok(n)
}

/// Splits a CRC-verified frame into its fields.
fn frame_from(bytes: &[u8]) -> Result<RawFrame<'_>, FrameError> {
    let (head, rest) = bytes.split_at(HEADER_LEN);
    let (payload, crc) = rest.split_at(rest.len() - CRC_LEN);
    if head[0] != VERSION {
        return Err(FrameError::BadVersion { version: head[0] });
    }
    let msg_type =
        MessageType::from_code(head[1]).ok_or(FrameError::UnknownType { msg_type: head[1] })?;
    Ok(RawFrame {
        msg_type,
        seq: u16::from_le_bytes([head[2], head[3]]),
        payload,
        crc: u32::from_le_bytes([crc[0], crc[1], crc[2], crc[3]]),
    })
}
