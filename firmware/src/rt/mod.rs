//! The real-time box runtime (feature `rt`, std): serial ports, the frame stream server, the
//! fixed-period loop and the safe shutdown. `src/bin/autoscope-rt.rs` is a thin `main` around
//! it; the HIL tests drive the same [`Runtime`] over in-memory or pseudo-terminal ports.
//!
//! The loop thread allocates nothing per cycle: every buffer is made at start-up, frames are
//! handed over from the stream thread by swapping two preallocated buffers.

extern crate std;

pub mod config;

use std::boxed::Box;
use std::io::{self, Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::string::String;
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use std::vec;
use std::vec::Vec;

use autoscope_protocol::robot::{Command, Reply};
use autoscope_protocol::stream::{FrameAssembler, FrameHeader, Layout, PixelFormat};
use autoscope_protocol::{
    FeedResult, FrameDecoder, MAX_ENCODED_LEN, MAX_WIRE_LEN, Message, MessageType, encode,
};

use crate::cycle::{DepthView, Frame, FrameViews};
use crate::image::Rgb8View;
use crate::node::{CONSOLE_TX_LEN, LinkBytes, Node, ROBOT_TX_LEN};
use crate::record::{RecordError, RecordKind, RecordWriter};

/// Stream of the controller's PCG32 generator (its seed comes from the configuration).
pub const RNG_STREAM: u64 = 0x0a02_bdbf_7bb3_c0a7;

/// Bytes of a `Cycle` record written by the runtime: cycle: u32, now_us: u64, then the timing
/// the node reports in this cycle's telemetry (cycle_us: u32, deadline_misses: u32,
/// frames_dropped: u32), then the arrival time of this cycle's frame on the controller clock
/// (frame_us: u64, `u64::MAX` when there is none). All little-endian.
pub const CYCLE_RECORD_LEN: usize = 4 + 8 + 4 + 4 + 4 + 8;

/// A `Cycle` record's fields (see [`CYCLE_RECORD_LEN`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CycleRecord {
    /// Cycle number, from 0.
    pub cycle: u32,
    /// The time passed to the cycle.
    pub now_us: u64,
    /// Timing in force for this cycle's telemetry: compute time of the previous cycle, us.
    pub cycle_us: u32,
    /// Deadline misses so far.
    pub deadline_misses: u32,
    /// Frames dropped so far.
    pub frames_dropped: u32,
    /// Arrival time of this cycle's frame (controller clock), if one was taken.
    pub frame_us: Option<u64>,
}

impl CycleRecord {
    /// The record payload.
    pub fn to_bytes(&self) -> [u8; CYCLE_RECORD_LEN] {
        let mut b = [0u8; CYCLE_RECORD_LEN];
        b[0..4].copy_from_slice(&self.cycle.to_le_bytes());
        b[4..12].copy_from_slice(&self.now_us.to_le_bytes());
        b[12..16].copy_from_slice(&self.cycle_us.to_le_bytes());
        b[16..20].copy_from_slice(&self.deadline_misses.to_le_bytes());
        b[20..24].copy_from_slice(&self.frames_dropped.to_le_bytes());
        b[24..32].copy_from_slice(&self.frame_us.unwrap_or(u64::MAX).to_le_bytes());
        b
    }

    /// Parses a record payload (`None` if its length is wrong).
    pub fn from_bytes(b: &[u8]) -> Option<Self> {
        let b: &[u8; CYCLE_RECORD_LEN] = b.try_into().ok()?;
        let u32_at = |i: usize| u32::from_le_bytes([b[i], b[i + 1], b[i + 2], b[i + 3]]);
        let u64_at = |i: usize| {
            let mut a = [0u8; 8];
            a.copy_from_slice(&b[i..i + 8]);
            u64::from_le_bytes(a)
        };
        let frame_us = u64_at(24);
        Some(Self {
            cycle: u32_at(0),
            now_us: u64_at(4),
            cycle_us: u32_at(12),
            deadline_misses: u32_at(16),
            frames_dropped: u32_at(20),
            frame_us: (frame_us != u64::MAX).then_some(frame_us),
        })
    }
}

/// The prefix of the `Note` record that names the directory the configuration's relative
/// paths (the potential file) were resolved against.
pub const CONFIG_BASE_NOTE: &str = "config-base=";

/// A byte link to a peer (a serial port, a pseudo-terminal, an in-memory pipe).
pub trait Port: Send {
    /// Reads what is available now, without waiting; `Ok(0)` if nothing.
    fn read_available(&mut self, buf: &mut [u8]) -> io::Result<usize>;
    /// Writes all bytes.
    fn write_bytes(&mut self, bytes: &[u8]) -> io::Result<()>;
}

impl Port for Box<dyn serialport::SerialPort> {
    fn read_available(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        let n = self.bytes_to_read().map_err(io::Error::other)? as usize;
        if n == 0 {
            return Ok(0);
        }
        let n = n.min(buf.len());
        match self.read(&mut buf[..n]) {
            Ok(n) => Ok(n),
            Err(e) if e.kind() == io::ErrorKind::TimedOut => Ok(0),
            Err(e) => Err(e),
        }
    }

    fn write_bytes(&mut self, bytes: &[u8]) -> io::Result<()> {
        self.write_all(bytes)?;
        self.flush()
    }
}

/// Opens a serial port with a clear error: missing, busy or not a serial device.
pub fn open_serial(path: &str, baud: u32) -> Result<Box<dyn serialport::SerialPort>, String> {
    serialport::new(path, baud)
        .timeout(Duration::from_millis(1))
        .open()
        .map_err(|e| std::format!("cannot open serial port {path}: {e}"))
}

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

struct Slot {
    header: Option<FrameHeader>,
    arrived: Option<Instant>,
    buf: Vec<u8>,
    seq: u64,
}

/// The newest complete frame, handed from the stream thread to the loop by buffer swap.
pub struct FrameSlot {
    inner: Mutex<Slot>,
    /// Stream counters.
    pub stats: StreamStats,
    max_bytes: usize,
}

impl FrameSlot {
    /// A slot for frames up to `max_bytes` of payload.
    pub fn new(max_bytes: usize) -> Arc<Self> {
        Arc::new(Self {
            inner: Mutex::new(Slot {
                header: None,
                arrived: None,
                buf: Vec::with_capacity(max_bytes),
                seq: 0,
            }),
            stats: StreamStats::default(),
            max_bytes,
        })
    }

    /// Publishes a complete, verified frame.
    pub fn publish(&self, header: FrameHeader, payload: &[u8]) {
        if let Ok(mut s) = self.inner.lock() {
            s.buf.clear();
            s.buf.extend_from_slice(payload);
            s.header = Some(header);
            s.arrived = Some(Instant::now());
            s.seq += 1;
        }
        self.stats.frames.fetch_add(1, Ordering::Relaxed);
    }

    /// If a frame newer than `seen` is there, swaps it into `buf` and returns it with its
    /// arrival time (`seen` is the slot's publication counter; start from 0).
    pub fn take_newer(&self, seen: &mut u64, buf: &mut Vec<u8>) -> Option<(FrameHeader, Instant)> {
        let mut s = self.inner.lock().ok()?;
        if s.seq == *seen {
            return None;
        }
        *seen = s.seq;
        std::mem::swap(&mut s.buf, buf);
        Some((s.header?, s.arrived?))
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

/// Listens for frame streams on `addr` (one connection at a time) in a background thread.
pub fn spawn_stream_server(
    addr: SocketAddr,
    slot: Arc<FrameSlot>,
) -> io::Result<(SocketAddr, std::thread::JoinHandle<()>)> {
    let listener = TcpListener::bind(addr)?;
    let local = listener.local_addr()?;
    let handle = std::thread::Builder::new()
        .name("autoscope-stream".into())
        .spawn(move || {
            for conn in listener.incoming() {
                let Ok(conn): io::Result<TcpStream> = conn else {
                    continue;
                };
                let _ = conn.set_nodelay(true);
                // A broken connection drops its partial frame; the next one starts clean.
                let _ = serve_stream(conn, &slot);
            }
        })?;
    Ok((local, handle))
}

/// Why the loop stopped.
#[derive(Debug)]
pub enum RtError {
    /// A port failed (closed, unplugged).
    Port {
        /// Which link.
        link: &'static str,
        /// The I/O error.
        error: io::Error,
    },
}

impl std::fmt::Display for RtError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Port { link, error } => write!(f, "{link} port failed: {error}"),
        }
    }
}

/// What one runtime cycle did.
#[derive(Debug, Clone, Copy)]
pub struct CycleReport {
    /// The robot command sent.
    pub command: Command,
    /// Compute time, us.
    pub compute_us: u32,
    /// A new frame was used.
    pub new_frame: bool,
}

/// The runtime: the node, its ports, and preallocated buffers.
pub struct Runtime<'m, R: rand_core::RngCore> {
    /// The controller on the wire.
    pub node: Node<'m, R>,
    robot: Box<dyn Port>,
    console: Box<dyn Port>,
    sensor: Option<Box<dyn Port>>,
    slot: Arc<FrameSlot>,
    seen: u64,
    frame_buf: Vec<u8>,
    depth_buf: Vec<u16>,
    rx_robot: Vec<u8>,
    rx_sensor: Vec<u8>,
    rx_console: Vec<u8>,
    tx_robot: Vec<u8>,
    tx_console: Vec<u8>,
    start: Instant,
    period_us: u64,
    /// Cycles whose compute time exceeded the period, or that started late.
    pub deadline_misses: u32,
    /// Frames that could not be used (unsupported layout or format).
    pub frames_unusable: u32,
    /// Robot replies seen by the runtime itself (shutdown).
    stop_decoder: Box<FrameDecoder<MAX_ENCODED_LEN>>,
    /// Cycles run.
    cycles: u32,
    /// The timing last passed to the node (reported in the next telemetry).
    timing: (u32, u32, u32),
    recorder: Option<RecordWriter>,
    recording_error: Option<RecordError>,
}

impl<'m, R: rand_core::RngCore> Runtime<'m, R> {
    /// A runtime around `node` with its ports and frame slot.
    pub fn new(
        node: Node<'m, R>,
        robot: Box<dyn Port>,
        console: Box<dyn Port>,
        sensor: Option<Box<dyn Port>>,
        slot: Arc<FrameSlot>,
        period_us: u64,
    ) -> Self {
        let c = node.controller.config();
        let eye = c.eye_width * c.eye_height;
        let max = slot.max_bytes;
        Self {
            node,
            robot,
            console,
            sensor,
            slot,
            seen: 0,
            frame_buf: Vec::with_capacity(max),
            depth_buf: vec![0u16; eye],
            rx_robot: vec![0u8; 8 * 1024],
            rx_sensor: vec![0u8; 8 * 1024],
            rx_console: vec![0u8; 8 * 1024],
            tx_robot: vec![0u8; ROBOT_TX_LEN.max(MAX_WIRE_LEN)],
            tx_console: vec![0u8; CONSOLE_TX_LEN],
            start: Instant::now(),
            period_us,
            deadline_misses: 0,
            frames_unusable: 0,
            stop_decoder: Box::new(FrameDecoder::new()),
            cycles: 0,
            timing: (0, 0, 0),
            recorder: None,
            recording_error: None,
        }
    }

    /// Records every following cycle's inputs and outputs into `writer` for `autoscope
    /// replay`: first the configuration text (`Config`), the directory its relative paths are
    /// resolved against (`Note`, [`CONFIG_BASE_NOTE`]) and the seed (`Seed`); then per cycle a
    /// `Cycle` record ([`CycleRecord`]), the bytes read from each link (`RobotRx`, `SensorRx`,
    /// `ConsoleRx`, when any), the frame taken (`Frame`: FRAME_HEADER payload, then the
    /// pixels), and the bytes written (`RobotTx`, `ConsoleTx`, one record each, possibly
    /// empty). Recording does file I/O in the loop (a whole frame per cycle): it is meant for
    /// test sessions and bench work, not for a deadline-critical deployment. A write error
    /// stops the recording (see [`Runtime::recording_error`]), never the control.
    pub fn record_to(
        &mut self,
        mut writer: RecordWriter,
        config_text: &str,
        config_base: &str,
        seed: u64,
    ) -> Result<(), RecordError> {
        writer.write_at(RecordKind::Config as u8, 0, config_text.as_bytes())?;
        let note = std::format!("{CONFIG_BASE_NOTE}{config_base}");
        writer.write_at(RecordKind::Note as u8, 0, note.as_bytes())?;
        writer.write_at(RecordKind::Seed as u8, 0, &seed.to_le_bytes())?;
        self.recorder = Some(writer);
        Ok(())
    }

    /// Why the recording stopped, if it failed.
    pub fn recording_error(&self) -> Option<&RecordError> {
        self.recording_error.as_ref()
    }

    /// The recording, if one is running (to sync or inspect it).
    pub fn recorder(&mut self) -> Option<&mut RecordWriter> {
        self.recorder.as_mut()
    }

    /// Microseconds since the runtime started.
    pub fn now_us(&self) -> u64 {
        self.start.elapsed().as_micros() as u64
    }

    fn read_link(
        port: &mut dyn Port,
        buf: &mut [u8],
        link: &'static str,
    ) -> Result<usize, RtError> {
        let mut n = 0;
        while n < buf.len() {
            let got = port
                .read_available(&mut buf[n..])
                .map_err(|error| RtError::Port { link, error })?;
            if got == 0 {
                break;
            }
            n += got;
        }
        Ok(n)
    }

    /// One cycle at controller time `now_us`; allocates nothing.
    pub fn cycle(&mut self, now_us: u64) -> Result<CycleReport, RtError> {
        let t0 = Instant::now();
        let nr = Self::read_link(self.robot.as_mut(), &mut self.rx_robot, "robot")?;
        let nc = Self::read_link(self.console.as_mut(), &mut self.rx_console, "console")?;
        let ns = match self.sensor.as_mut() {
            Some(p) => Self::read_link(p.as_mut(), &mut self.rx_sensor, "sensor")?,
            None => 0,
        };
        let newer = self.slot.take_newer(&mut self.seen, &mut self.frame_buf);
        let (w, h) = {
            let c = self.node.controller.config();
            (c.eye_width, c.eye_height)
        };
        let mut frame = None;
        let frame_us =
            newer.map(|(_, a)| a.saturating_duration_since(self.start).as_micros() as u64);
        if let (Some((hdr, _)), Some(ts)) = (newer, frame_us) {
            frame = frame_views(&hdr, &self.frame_buf, &mut self.depth_buf, w, h, ts);
            if frame.is_none() {
                self.frames_unusable = self.frames_unusable.saturating_add(1);
            }
        }
        let dropped = self.slot.stats.dropped.load(Ordering::Relaxed)
            + self.slot.stats.malformed.load(Ordering::Relaxed)
            + self.frames_unusable;
        let new_frame = frame.is_some();
        if let Some(w) = self.recorder.as_mut() {
            let rec = CycleRecord {
                cycle: self.cycles,
                now_us,
                cycle_us: self.timing.0,
                deadline_misses: self.timing.1,
                frames_dropped: self.timing.2,
                frame_us,
            };
            let links = [
                (RecordKind::RobotRx, &self.rx_robot[..nr]),
                (RecordKind::SensorRx, &self.rx_sensor[..ns]),
                (RecordKind::ConsoleRx, &self.rx_console[..nc]),
            ];
            let mut result = w.write_at(RecordKind::Cycle as u8, now_us, &rec.to_bytes());
            for (kind, bytes) in links {
                if result.is_ok() && !bytes.is_empty() {
                    result = w.write_at(kind as u8, now_us, bytes);
                }
            }
            if result.is_ok()
                && let Some((hdr, _)) = newer
            {
                let parts: [&[u8]; 2] = [&hdr.to_bytes(), &self.frame_buf];
                result = w.write_parts_at(RecordKind::Frame as u8, now_us, &parts);
            }
            if let Err(e) = result {
                self.recorder = None;
                self.recording_error = Some(e);
            }
        }
        let out = self.node.cycle(
            now_us,
            frame,
            LinkBytes {
                robot: &self.rx_robot[..nr],
                sensor: &self.rx_sensor[..ns],
                console: &self.rx_console[..nc],
            },
            &mut self.tx_robot,
            &mut self.tx_console,
        );
        self.robot
            .write_bytes(&self.tx_robot[..out.robot_len])
            .map_err(|error| RtError::Port {
                link: "robot",
                error,
            })?;
        self.console
            .write_bytes(&self.tx_console[..out.console_len])
            .map_err(|error| RtError::Port {
                link: "console",
                error,
            })?;
        let (rl, cl) = (out.robot_len, out.console_len);
        let (tx_robot, tx_console) = (&self.tx_robot, &self.tx_console);
        if let Some(w) = self.recorder.as_mut() {
            let result = w
                .write_at(RecordKind::RobotTx as u8, now_us, &tx_robot[..rl])
                .and_then(|()| w.write_at(RecordKind::ConsoleTx as u8, now_us, &tx_console[..cl]));
            if let Err(e) = result {
                self.recorder = None;
                self.recording_error = Some(e);
            }
        }
        let compute_us = t0.elapsed().as_micros().min(u32::MAX as u128) as u32;
        if u64::from(compute_us) > self.period_us {
            self.deadline_misses = self.deadline_misses.saturating_add(1);
        }
        self.timing = (compute_us, self.deadline_misses, dropped);
        self.node
            .set_timing(compute_us, self.deadline_misses, dropped);
        self.cycles = self.cycles.wrapping_add(1);
        Ok(CycleReport {
            command: out.outputs.robot.0,
            compute_us,
            new_frame,
        })
    }

    /// Runs at a fixed period until `stop` is set or a port fails.
    pub fn run(&mut self, stop: &AtomicBool) -> Result<(), RtError> {
        let period = Duration::from_micros(self.period_us);
        let mut next = Instant::now();
        while !stop.load(Ordering::Relaxed) {
            let now = self.now_us();
            self.cycle(now)?;
            next += period;
            let now = Instant::now();
            if now > next {
                // Late: count it and re-anchor instead of bursting to catch up.
                self.deadline_misses = self.deadline_misses.saturating_add(1);
                next = now;
            } else {
                std::thread::sleep(next - now);
            }
        }
        Ok(())
    }

    /// Sends STOP every 10 ms until the robot acknowledges one or `timeout` passes; returns
    /// whether it was acknowledged.
    pub fn stop_robot(&mut self, timeout: Duration) -> bool {
        let t0 = Instant::now();
        let mut seq: u16 = 0xF000;
        let mut buf = [0u8; 64];
        let mut rx = [0u8; 1024];
        while t0.elapsed() < timeout {
            if let Ok(n) = encode(&Message::RobotCommand(Command::Stop), seq, &mut buf)
                && self.robot.write_bytes(&buf[..n]).is_err()
            {
                return false;
            }
            seq = seq.wrapping_add(1);
            std::thread::sleep(Duration::from_millis(10));
            let Ok(n) = self.robot.read_available(&mut rx) else {
                return false;
            };
            let mut rest = &rx[..n];
            loop {
                match self.stop_decoder.feed(rest) {
                    FeedResult::Consumed => break,
                    FeedResult::Error { remaining, .. } => rest = remaining,
                    FeedResult::Frame { frame, remaining } => {
                        rest = remaining;
                        if let Ok(Message::RobotReply(Reply::Ack {
                            acked: MessageType::StopManipulation,
                            ..
                        })) = Message::parse(&frame)
                        {
                            return true;
                        }
                    }
                }
            }
        }
        false
    }
}

/// Views of a streamed frame for the controller, or `None` if its layout or format is not
/// usable (the controller then sees no frame, and its watchdog stops the robot).
pub fn frame_views<'a>(
    h: &FrameHeader,
    buf: &'a [u8],
    depth: &'a mut [u16],
    eye_w: usize,
    eye_h: usize,
    timestamp_us: u64,
) -> Option<Frame<'a>> {
    if h.pixel_format != PixelFormat::Rgb8 || buf.len() != h.payload_len() {
        return None;
    }
    let (w, hh) = (usize::from(h.width), usize::from(h.height));
    let views = match h.layout {
        Layout::SideBySide => {
            let (l, r) = Rgb8View::packed(buf, w, hh)
                .ok()?
                .split_side_by_side()
                .ok()?;
            FrameViews::Stereo { left: l, right: r }
        }
        Layout::Separate => {
            let n = w * hh * 3;
            FrameViews::Stereo {
                left: Rgb8View::packed(buf.get(..n)?, w, hh).ok()?,
                right: Rgb8View::packed(buf.get(n..)?, w, hh).ok()?,
            }
        }
        Layout::LeftPlusDepth => {
            let n = w * hh * 3;
            if (w, hh) != (eye_w, eye_h) {
                return None;
            }
            let bytes = buf.get(n..)?;
            for (d, b) in depth.iter_mut().zip(bytes.chunks_exact(2)) {
                *d = u16::from_le_bytes([b[0], b[1]]);
            }
            FrameViews::LeftDepth {
                left: Rgb8View::packed(buf.get(..n)?, w, hh).ok()?,
                depth: DepthView {
                    data: depth,
                    width: w,
                    height: hh,
                },
            }
        }
    };
    Some(Frame {
        id: h.frame_id,
        timestamp_us,
        views,
    })
}

/// Locks memory and raises the calling thread to SCHED_FIFO where permitted; returns a
/// warning for each step that the OS refused.
pub fn enter_realtime(priority: u8) -> Vec<String> {
    let mut warnings = Vec::new();
    #[cfg(target_os = "linux")]
    {
        use nix::sys::mman::{MlockAllFlags, mlockall};
        if let Err(e) = mlockall(MlockAllFlags::MCL_CURRENT | MlockAllFlags::MCL_FUTURE) {
            warnings.push(std::format!(
                "mlockall refused ({e}): memory may be paged out; run as root or raise RLIMIT_MEMLOCK"
            ));
        }
    }
    use thread_priority::{
        RealtimeThreadSchedulePolicy, ThreadPriority, ThreadSchedulePolicy,
        set_thread_priority_and_policy, thread_native_id,
    };
    let prio = ThreadPriority::Crossplatform(
        priority
            .min(99)
            .try_into()
            .unwrap_or(thread_priority::ThreadPriorityValue::MAX),
    );
    if let Err(e) = set_thread_priority_and_policy(
        thread_native_id(),
        prio,
        ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
    ) {
        warnings.push(std::format!(
            "SCHED_FIFO refused ({e:?}): the loop runs at normal priority and may miss deadlines"
        ));
    }
    warnings
}

/// An in-memory byte pipe end, for tests and the HIL emulator.
pub struct MemPort {
    rx: Arc<Mutex<std::collections::VecDeque<u8>>>,
    tx: Arc<Mutex<std::collections::VecDeque<u8>>>,
    closed: Arc<AtomicBool>,
}

impl MemPort {
    /// Two connected ends, each with `capacity` bytes preallocated per direction.
    pub fn pair(capacity: usize) -> (MemPort, MemPort) {
        let a = Arc::new(Mutex::new(std::collections::VecDeque::with_capacity(
            capacity,
        )));
        let b = Arc::new(Mutex::new(std::collections::VecDeque::with_capacity(
            capacity,
        )));
        let closed = Arc::new(AtomicBool::new(false));
        (
            MemPort {
                rx: a.clone(),
                tx: b.clone(),
                closed: closed.clone(),
            },
            MemPort {
                rx: b,
                tx: a,
                closed,
            },
        )
    }

    /// Closes both ends: later reads and writes fail as an unplugged port does.
    pub fn close(&self) {
        self.closed.store(true, Ordering::Relaxed);
    }
}

impl Port for MemPort {
    fn read_available(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        if self.closed.load(Ordering::Relaxed) {
            return Err(io::Error::new(io::ErrorKind::BrokenPipe, "port closed"));
        }
        let mut q = self.rx.lock().map_err(|_| io::Error::other("poisoned"))?;
        let n = q.len().min(buf.len());
        for (d, s) in buf.iter_mut().zip(q.drain(..n)) {
            *d = s;
        }
        Ok(n)
    }

    fn write_bytes(&mut self, bytes: &[u8]) -> io::Result<()> {
        if self.closed.load(Ordering::Relaxed) {
            return Err(io::Error::new(io::ErrorKind::BrokenPipe, "port closed"));
        }
        let mut q = self.tx.lock().map_err(|_| io::Error::other("poisoned"))?;
        q.extend(bytes.iter().copied());
        Ok(())
    }
}
