//! Byte links between the controller and its peers, in virtual time: in memory, or through a
//! real pseudo-terminal pair (`serialport::TTYPort::pair`).
//!
//! A [`Channel`] carries one direction. [`Channel::send`] applies the seeded byte faults, passes
//! the surviving bytes through the transport and queues them for delivery `latency_us` later;
//! [`Channel::recv`] hands out what is due. Over a pty the bytes really cross the kernel's
//! terminal layer: the channel writes them to one end and reads back exactly the number it
//! wrote from the other end (with a timeout), so results never depend on OS timing.

use std::collections::VecDeque;
use std::fmt;
use std::io::{Read, Write};
use std::time::Duration;

use serialport::{SerialPort, TTYPort};

use crate::faults::ByteInjector;

/// Which transport a link uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub enum Transport {
    /// In-memory queues.
    #[default]
    Memory,
    /// Real pseudo-terminal pairs.
    Pty,
}

/// A failure of a pty transport.
#[derive(Debug)]
pub enum LinkError {
    /// The pty could not be opened or configured.
    Open(String),
    /// Writing or reading failed.
    Io {
        /// Which channel.
        channel: &'static str,
        /// The OS error.
        error: std::io::Error,
    },
    /// Fewer bytes came out than went in within the timeout.
    Short {
        /// Which channel.
        channel: &'static str,
        /// Bytes written.
        expected: usize,
        /// Bytes read back.
        got: usize,
    },
}

impl fmt::Display for LinkError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Open(e) => write!(f, "cannot open a pseudo-terminal pair: {e}"),
            Self::Io { channel, error } => write!(f, "{channel}: pty i/o error: {error}"),
            Self::Short {
                channel,
                expected,
                got,
            } => write!(
                f,
                "{channel}: wrote {expected} bytes to the pty but read back only {got}"
            ),
        }
    }
}

impl std::error::Error for LinkError {}

/// The two ends of a pty pair as one loop-back: what is written to one end is read back,
/// blocking up to [`PTY_TIMEOUT`], from the other, through the kernel's terminal layer.
struct PtyEnds {
    writer: TTYPort,
    reader: TTYPort,
}

/// Counters of a channel.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct ChannelStats {
    /// Bytes offered to `send`.
    pub offered: u64,
    /// Bytes delivered.
    pub delivered: u64,
    /// Bytes lost while the link was silent or closed.
    pub silenced: u64,
}

/// One direction of a link.
pub struct Channel {
    name: &'static str,
    latency_us: u64,
    queue: VecDeque<(u64, Vec<u8>)>,
    injector: ByteInjector,
    pty: Option<PtyEnds>,
    closed: bool,
    scratch: Vec<u8>,
    /// Counters.
    pub stats: ChannelStats,
}

const PTY_CHUNK: usize = 512;
const PTY_TIMEOUT: Duration = Duration::from_secs(2);

impl Channel {
    /// An in-memory channel.
    pub fn memory(name: &'static str, latency_us: u64, injector: ByteInjector) -> Self {
        Self {
            name,
            latency_us,
            queue: VecDeque::new(),
            injector,
            pty: None,
            closed: false,
            scratch: Vec::new(),
            stats: ChannelStats::default(),
        }
    }

    /// Both directions of a link over one new pty pair: `(a_to_b, b_to_a)`; the first writes
    /// the master end and reads the slave end, the second the other way round.
    pub fn pty_pair(
        names: (&'static str, &'static str),
        latency_us: u64,
        injectors: (ByteInjector, ByteInjector),
    ) -> Result<(Self, Self), LinkError> {
        let (master, slave) = TTYPort::pair().map_err(|e| LinkError::Open(e.to_string()))?;
        let clone = |p: &TTYPort| {
            p.try_clone_native()
                .map_err(|e| LinkError::Open(e.to_string()))
        };
        let (m2, s2) = (clone(&master)?, clone(&slave)?);
        let mut a = Self::memory(names.0, latency_us, injectors.0);
        a.pty = Some(PtyEnds {
            writer: master,
            reader: slave,
        });
        let mut b = Self::memory(names.1, latency_us, injectors.1);
        b.pty = Some(PtyEnds {
            writer: s2,
            reader: m2,
        });
        for c in [&mut a, &mut b] {
            if let Some(p) = c.pty.as_mut() {
                p.reader
                    .set_timeout(PTY_TIMEOUT)
                    .map_err(|e| LinkError::Open(e.to_string()))?;
            }
        }
        Ok((a, b))
    }

    /// The channel's name.
    pub fn name(&self) -> &'static str {
        self.name
    }

    /// Whether the channel goes through a pty.
    pub fn is_pty(&self) -> bool {
        self.pty.is_some()
    }

    /// The byte-fault counters.
    pub fn fault_stats(&self) -> crate::faults::ByteFaultStats {
        self.injector.stats
    }

    /// Closes the channel for good (a pty's file descriptors are closed); in-flight bytes are
    /// lost.
    pub fn close(&mut self) {
        self.closed = true;
        self.pty = None;
        self.queue.clear();
    }

    /// Whether [`close`](Self::close) was called.
    pub fn is_closed(&self) -> bool {
        self.closed
    }

    /// Sends `bytes` at `now_us`; `silent` discards them (a link outage).
    pub fn send(&mut self, now_us: u64, bytes: &[u8], silent: bool) -> Result<(), LinkError> {
        self.stats.offered += bytes.len() as u64;
        if bytes.is_empty() {
            return Ok(());
        }
        if silent || self.closed {
            self.stats.silenced += bytes.len() as u64;
            return Ok(());
        }
        let mut faulty = Vec::with_capacity(bytes.len());
        self.injector.apply(bytes, &mut faulty);
        if let Some(p) = self.pty.as_mut() {
            let mut out = Vec::with_capacity(faulty.len());
            let io = |error| LinkError::Io {
                channel: self.name,
                error,
            };
            for chunk in faulty.chunks(PTY_CHUNK) {
                p.writer.write_all(chunk).map_err(io)?;
                p.writer.flush().map_err(io)?;
                self.scratch.resize(chunk.len(), 0);
                // Read back exactly what was written, blocking (the reader's timeout only
                // bounds a broken pty; the bytes never depend on timing).
                let mut got = 0;
                while got < chunk.len() {
                    match p.reader.read(&mut self.scratch[got..]) {
                        Ok(0) => break,
                        Ok(n) => got += n,
                        Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                        Err(e) if e.kind() == std::io::ErrorKind::TimedOut => break,
                        Err(error) => return Err(io(error)),
                    }
                }
                if got < chunk.len() {
                    return Err(LinkError::Short {
                        channel: self.name,
                        expected: chunk.len(),
                        got,
                    });
                }
                out.extend_from_slice(&self.scratch[..got]);
            }
            faulty = out;
        }
        if !faulty.is_empty() {
            self.queue.push_back((now_us + self.latency_us, faulty));
        }
        Ok(())
    }

    /// Appends every byte due by `now_us` to `out`.
    pub fn recv(&mut self, now_us: u64, out: &mut Vec<u8>) {
        while let Some((t, _)) = self.queue.front() {
            if *t > now_us {
                break;
            }
            if let Some((_, b)) = self.queue.pop_front() {
                self.stats.delivered += b.len() as u64;
                out.extend_from_slice(&b);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::SplitMix64;
    use autoscope_protocol::robot::Command;
    use autoscope_protocol::{
        CONTROL_LINK_ENCODED_LEN, FeedResult, FrameDecoder, MAX_WIRE_LEN, Message, encode,
    };

    #[test]
    fn memory_channel_delivers_after_latency() {
        let mut c = Channel::memory("t", 3_000, ByteInjector::clean());
        c.send(1_000, &[1, 2, 3], false).unwrap();
        c.send(2_000, &[4], true).unwrap();
        let mut out = Vec::new();
        c.recv(3_999, &mut out);
        assert!(out.is_empty());
        c.recv(4_000, &mut out);
        assert_eq!(out, vec![1, 2, 3]);
        assert_eq!(c.stats.silenced, 1);
        c.close();
        c.send(5_000, &[9], false).unwrap();
        c.recv(10_000, &mut out);
        assert_eq!(out, vec![1, 2, 3]);
    }

    #[test]
    fn pty_round_trip_of_protocol_frames_both_ways() {
        let (mut down, mut up) = Channel::pty_pair(
            ("down", "up"),
            1_000,
            (ByteInjector::clean(), ByteInjector::clean()),
        )
        .unwrap();
        assert!(down.is_pty() && up.is_pty());
        let mut wire = Vec::new();
        for seq in 0..50u16 {
            let mut b = [0u8; MAX_WIRE_LEN];
            let n = encode(
                &Message::RobotCommand(Command::Move {
                    direction: autoscope_protocol::robot::Direction::Up,
                    speed: 1 + seq,
                }),
                seq,
                &mut b,
            )
            .unwrap();
            wire.extend_from_slice(&b[..n]);
        }
        // Large enough to need several pty chunks.
        down.send(0, &wire, false).unwrap();
        up.send(0, &wire[..100], false).unwrap();
        let (mut a, mut b) = (Vec::new(), Vec::new());
        down.recv(1_000, &mut a);
        up.recv(1_000, &mut b);
        assert_eq!(a, wire);
        assert_eq!(b, &wire[..100]);
        let mut dec = FrameDecoder::<CONTROL_LINK_ENCODED_LEN>::new();
        let mut rest = &a[..];
        let mut n = 0;
        while let FeedResult::Frame { frame, remaining } = dec.feed(rest) {
            assert_eq!(frame.seq, n);
            n += 1;
            rest = remaining;
        }
        assert_eq!(n, 50);
    }

    #[test]
    fn faults_over_pty_are_seeded() {
        let run = || {
            let inj = ByteInjector::new(0.05, 0.05, SplitMix64::new(11));
            let (mut d, _u) =
                Channel::pty_pair(("d", "u"), 0, (inj, ByteInjector::clean())).unwrap();
            let data: Vec<u8> = (0..3000u32).map(|i| (i % 200) as u8 + 1).collect();
            d.send(0, &data, false).unwrap();
            let mut out = Vec::new();
            d.recv(0, &mut out);
            (out, d.fault_stats())
        };
        let (a, sa) = run();
        let (b, _) = run();
        assert_eq!(a, b);
        assert_eq!(a.len() as u64, 3000 - sa.dropped);
        assert!(sa.corrupted > 0 && sa.dropped > 0);
    }
}
