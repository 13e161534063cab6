//! The frame stream server: the host's frames arrive over TCP, are assembled and verified
//! (CRC-32C) on the stream thread, and are handed to the loop through a triple buffer, so
//! that neither thread ever waits for the other.

use std::boxed::Box;
use std::io::{self, Read};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::string::{String, ToString};
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;
use std::vec;
use std::vec::Vec;
use triple_buffer::{Input, Output, TripleBuffer};

use autoscope_protocol::stream::{FrameAssembler, FrameHeader};
use autoscope_protocol::{FeedResult, FrameDecoder, MAX_ENCODED_LEN, Message};

use crate::{StreamSecurity, stream_auth};

/// Counters of the frame stream server.
#[derive(Debug, Default)]
pub struct StreamStats {
    /// Frames completed and verified.
    pub frames: AtomicU32,
    /// Frames dropped (incomplete, bad checksum, oversized, abandoned).
    pub dropped: AtomicU32,
    /// Wire frames rejected by the decoder or parser.
    pub malformed: AtomicU32,
}

#[derive(Clone)]
struct Slot {
    header: Option<FrameHeader>,
    arrived: Option<Instant>,
    buf: Vec<u8>,
    seq: u64,
}

/// The newest complete frame, handed from the stream thread to the loop through a triple
/// buffer. The stream thread locks only the input end and the loop only the output end, so
/// the loop never waits for a frame being copied (no priority inversion): it takes the newest
/// published buffer by swapping it with its own.
pub struct FrameSlot {
    input: Mutex<Input<Slot>>,
    output: Mutex<Output<Slot>>,
    /// Stream counters.
    pub stats: StreamStats,
    pub(crate) max_bytes: usize,
}

impl FrameSlot {
    /// A slot for frames up to `max_bytes` of payload (three buffers of that size).
    pub fn new(max_bytes: usize) -> Arc<Self> {
        let (input, output) = TripleBuffer::new(&Slot {
            header: None,
            arrived: None,
            buf: Vec::with_capacity(max_bytes),
            seq: 0,
        })
        .split();
        Arc::new(Self {
            input: Mutex::new(input),
            output: Mutex::new(output),
            stats: StreamStats::default(),
            max_bytes,
        })
    }

    /// Publishes a complete, verified frame (from one publishing thread at a time).
    pub fn publish(&self, header: FrameHeader, payload: &[u8]) {
        if let Ok(mut input) = self.input.lock() {
            // Publication counter (one publisher): a reader compares counters.
            let next = u64::from(self.stats.frames.load(Ordering::Relaxed)) + 1;
            let s = input.input_buffer_mut();
            s.buf.clear();
            s.buf.extend_from_slice(payload);
            s.header = Some(header);
            s.arrived = Some(Instant::now());
            s.seq = next;
            input.publish();
        }
        self.stats.frames.fetch_add(1, Ordering::Relaxed);
    }

    /// Holds the publishing end as a publisher does while it copies a frame (for tests:
    /// the loop must still take the frame published before, without waiting).
    #[doc(hidden)]
    pub fn hold_publisher(&self) -> impl Sized + '_ {
        self.input.lock().ok()
    }

    /// If a frame newer than `seen` is there, swaps it into `buf` and returns it with its
    /// arrival time (`seen` is the slot's publication counter; start from 0). Never waits: if
    /// another reader holds the output end, it returns `None`.
    pub fn take_newer(&self, seen: &mut u64, buf: &mut Vec<u8>) -> Option<(FrameHeader, Instant)> {
        let mut out = self.output.try_lock().ok()?;
        out.update();
        let s = out.output_buffer_mut();
        if s.seq == *seen || s.header.is_none() {
            return None;
        }
        *seen = s.seq;
        std::mem::swap(&mut s.buf, buf);
        // The buffer given back is the reader's old one: a later take of the same
        // publication would read it, so mark it taken.
        s.header.take().zip(s.arrived)
    }
}

/// Serves one frame-stream connection until it closes: only verified frames are published.
pub fn serve_stream(mut conn: impl Read, slot: &FrameSlot) -> io::Result<()> {
    let mut decoder = Box::new(FrameDecoder::<MAX_ENCODED_LEN>::new());
    let mut assembly = vec![0u8; slot.max_bytes];
    let mut asm = FrameAssembler::new(&mut assembly);
    let mut buf = vec![0u8; 64 * 1024];
    loop {
        let n = conn.read(&mut buf)?;
        if n == 0 {
            return Ok(());
        }
        let mut rest = &buf[..n];
        loop {
            match decoder.feed(rest) {
                FeedResult::Consumed => break,
                FeedResult::Error { remaining, .. } => {
                    slot.stats.malformed.fetch_add(1, Ordering::Relaxed);
                    rest = remaining;
                }
                FeedResult::Frame { frame, remaining } => {
                    rest = remaining;
                    match Message::parse(&frame) {
                        Ok(Message::Stream(m)) => {
                            // Count frames, not errors: the chunks that follow a lost one
                            // are refused too, but it is one frame that was dropped.
                            let before = asm.frames_dropped;
                            if let Ok(Some((h, payload))) = asm.push(&m) {
                                slot.publish(h, payload);
                            }
                            let lost = asm.frames_dropped.saturating_sub(before);
                            slot.stats.dropped.fetch_add(lost, Ordering::Relaxed);
                        }
                        _ => {
                            slot.stats.malformed.fetch_add(1, Ordering::Relaxed);
                        }
                    }
                }
            }
        }
    }
}

/// Most connections in their handshake at once (a flood of connections cannot exhaust the
/// box).
const MAX_HANDSHAKES: usize = 4;

/// Listens for frame streams on `addr` in a background thread, under `security`: loopback
/// unless `allow_remote` with a key; with a key every connection must answer the challenge
/// (see [`stream_auth`]). Each connection is handled in its own thread; the newest
/// authenticated one replaces the one before (a silent or stale client cannot block the real
/// streamer), and one that sends nothing for the idle timeout is closed. Every connection is
/// logged to stderr.
pub fn spawn_stream_server(
    addr: SocketAddr,
    slot: Arc<FrameSlot>,
    security: StreamSecurity,
) -> io::Result<(SocketAddr, std::thread::JoinHandle<()>)> {
    security
        .check_listen(&addr)
        .map_err(|e| io::Error::new(io::ErrorKind::PermissionDenied, e))?;
    let listener = TcpListener::bind(addr)?;
    let local = listener.local_addr()?;
    let security = Arc::new(security);
    let current: Arc<Mutex<Option<TcpStream>>> = Arc::new(Mutex::new(None));
    let handshakes = Arc::new(AtomicU32::new(0));
    let handle = std::thread::Builder::new()
        .name("autoscope-stream".into())
        .spawn(move || {
            for conn in listener.incoming() {
                let Ok(conn): io::Result<TcpStream> = conn else {
                    continue;
                };
                let peer = conn
                    .peer_addr()
                    .map_or_else(|_| String::from("?"), |a| a.to_string());
                if handshakes.load(Ordering::Relaxed) as usize >= MAX_HANDSHAKES {
                    std::eprintln!("autoscope-rt: stream: {peer} refused: too many connections");
                    continue;
                }
                handshakes.fetch_add(1, Ordering::Relaxed);
                let (slot, security, current, handshakes) = (
                    slot.clone(),
                    security.clone(),
                    current.clone(),
                    handshakes.clone(),
                );
                let spawned = std::thread::Builder::new()
                    .name("autoscope-stream-conn".into())
                    .spawn(move || {
                        serve_connection(conn, &peer, &slot, &security, &current, &handshakes)
                    });
                if spawned.is_err() {
                    std::eprintln!("autoscope-rt: stream: cannot serve a connection");
                }
            }
        })?;
    Ok((local, handle))
}

fn serve_connection(
    mut conn: TcpStream,
    peer: &str,
    slot: &FrameSlot,
    security: &StreamSecurity,
    current: &Mutex<Option<TcpStream>>,
    handshakes: &AtomicU32,
) {
    let _ = conn.set_nodelay(true);
    let verdict = match &security.key {
        Some(key) => stream_auth::server_handshake(&mut conn, key, security.handshake_timeout)
            .map(|ok| if ok { "authenticated" } else { "" }),
        None => Ok("no key: loopback only"),
    };
    handshakes.fetch_sub(1, Ordering::Relaxed);
    let how = match verdict {
        Ok("") => {
            std::eprintln!("autoscope-rt: stream: {peer} refused: wrong key");
            return;
        }
        Ok(how) => how,
        Err(e) => {
            std::eprintln!("autoscope-rt: stream: {peer} refused: handshake failed ({e})");
            return;
        }
    };
    std::eprintln!("autoscope-rt: stream: {peer} connected ({how})");
    if conn.set_read_timeout(Some(security.idle_timeout)).is_err() {
        return;
    }
    // The newest stream wins: close the one before.
    if let (Ok(mut cur), Ok(mine)) = (current.lock(), conn.try_clone())
        && let Some(prev) = cur.replace(mine)
    {
        let _ = prev.shutdown(std::net::Shutdown::Both);
    }
    // Closed explicitly at the end: the copy kept for "the newest wins" would keep it open.
    let closer = conn.try_clone();
    // A broken or silent connection drops its partial frame; the next one starts clean.
    let why = match serve_stream(conn, slot) {
        Ok(()) => String::from("closed by the sender"),
        Err(e)
            if matches!(
                e.kind(),
                io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut
            ) =>
        {
            std::format!("silent for {} ms", security.idle_timeout.as_millis())
        }
        Err(e) => e.to_string(),
    };
    if let Ok(c) = closer {
        let _ = c.shutdown(std::net::Shutdown::Both);
    }
    std::eprintln!("autoscope-rt: stream: {peer} ended: {why}");
}
