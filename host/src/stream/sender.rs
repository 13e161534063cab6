//! Sending frames: the injected faults, the framing onto the link and the statistics of
//! what was sent.

use super::*;

/// Probabilities of faults injected per chunk (smoltcp-style fault injector, for tests).
#[derive(Debug, Clone)]
pub struct Faults {
    /// A chunk is skipped.
    pub drop_chunk: f64,
    /// A chunk has one byte flipped on the wire.
    pub corrupt_chunk: f64,
    rng: rand_pcg::Pcg32,
}

impl Faults {
    /// Faults with these probabilities and seed.
    pub fn new(drop_chunk: f64, corrupt_chunk: f64, seed: u64) -> Self {
        Self {
            drop_chunk,
            corrupt_chunk,
            rng: crate::seeded_rng(seed),
        }
    }
}

/// What the sender did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SendStats {
    /// Frames sent (header to end).
    pub frames_sent: u64,
    /// Frames skipped because the sender fell more than a frame period behind.
    pub frames_late: u64,
    /// Frames whose chunks were sabotaged by fault injection (the receiver must drop them).
    pub frames_faulted: u64,
    /// Chunks not sent (fault injection).
    pub chunks_dropped: u64,
    /// Chunks corrupted (fault injection).
    pub chunks_corrupted: u64,
    /// Bytes written to the connection.
    pub bytes: u64,
}

/// Encodes frames as FRAME_HEADER, FRAME_CHUNK..., FRAME_END onto a byte sink.
pub struct FrameSender<W: Write> {
    out: W,
    seq: u16,
    next_id: u32,
    wire: Vec<u8>,
    faults: Option<Faults>,
    /// Counters.
    pub stats: SendStats,
}

impl<W: Write> FrameSender<W> {
    /// A sender writing to `out`, with optional fault injection.
    pub fn new(out: W, faults: Option<Faults>) -> Self {
        Self {
            out,
            seq: 0,
            next_id: 0,
            wire: vec![0; MAX_WIRE_LEN],
            faults,
            stats: SendStats::default(),
        }
    }

    /// The id the next frame gets.
    pub fn next_frame_id(&self) -> u32 {
        self.next_id
    }

    fn put(&mut self, msg: &StreamMessage<'_>, corrupt: Option<u64>) -> io::Result<()> {
        let n = encode(&Message::Stream(*msg), self.seq, &mut self.wire)
            .map_err(|e| io::Error::new(io::ErrorKind::InvalidInput, e.to_string()))?;
        self.seq = self.seq.wrapping_add(1);
        if let Some(r) = corrupt {
            // Flip one bit of a byte before the delimiter, never creating a new delimiter.
            let at = (r % (n as u64 - 1)) as usize;
            let bit = 1u8 << ((r >> 32) % 8);
            let b = self.wire[at] ^ bit;
            self.wire[at] = if b == 0 { self.wire[at] ^ 0xFF } else { b };
        }
        self.out.write_all(&self.wire[..n])?;
        self.stats.bytes += n as u64;
        Ok(())
    }

    /// Sends one frame and flushes the sink.
    pub fn send(&mut self, frame: &SourceFrame, timestamp_us: u64) -> io::Result<()> {
        let header = FrameHeader {
            frame_id: self.next_id,
            width: frame.width,
            height: frame.height,
            layout: frame.layout,
            pixel_format: PixelFormat::Rgb8,
            timestamp_us,
        };
        if header.payload_len() != frame.pixels.len() {
            return Err(io::Error::new(
                io::ErrorKind::InvalidInput,
                format!(
                    "frame of {} bytes, header announces {}",
                    frame.pixels.len(),
                    header.payload_len()
                ),
            ));
        }
        self.put(&StreamMessage::Header(header), None)?;
        let mut faulted = false;
        for (k, data) in frame.pixels.chunks(MAX_CHUNK_DATA).enumerate() {
            let chunk = StreamMessage::Chunk(FrameChunk {
                frame_id: self.next_id,
                offset: (k * MAX_CHUNK_DATA) as u32,
                data,
            });
            let mut corrupt = None;
            if let Some(f) = &mut self.faults {
                if crate::unit(&mut f.rng) < f.drop_chunk {
                    self.stats.chunks_dropped += 1;
                    faulted = true;
                    continue;
                }
                if crate::unit(&mut f.rng) < f.corrupt_chunk {
                    self.stats.chunks_corrupted += 1;
                    faulted = true;
                    corrupt = Some(rand_core::RngCore::next_u64(&mut f.rng));
                }
            }
            self.put(&chunk, corrupt)?;
        }
        let end = StreamMessage::End(FrameEnd {
            frame_id: self.next_id,
            checksum: frame_checksum(&frame.pixels),
        });
        self.put(&end, None)?;
        self.out.flush()?;
        self.next_id = self.next_id.wrapping_add(1);
        self.stats.frames_sent += 1;
        if faulted {
            self.stats.frames_faulted += 1;
        }
        Ok(())
    }
}

/// The progress bar's message: rate, frames sent, dropped late and faulted, bytes.
pub(crate) fn progress_line(stats: &SendStats, elapsed: f64) -> String {
    format!(
        "{:.1} fps | sent {} | late-dropped {} | fault-injected {} | {:.1} MB",
        stats.frames_sent as f64 / elapsed.max(1e-9),
        stats.frames_sent,
        stats.frames_late,
        stats.frames_faulted,
        stats.bytes as f64 / 1e6
    )
}
