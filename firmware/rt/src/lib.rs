//! `autoscope-rt`, the real-time box runtime around the no_std core (`autoscope-firmware`):
//! serial ports, the frame stream server, the fixed-period loop and the safe shutdown, the
//! recordings ([`record`]) and the TOML configuration ([`config`]). `src/main.rs` is a thin
//! `main` around it; the HIL tests drive the same [`Runtime`] over in-memory or pseudo-terminal
//! ports.
//!
//! The loop thread allocates nothing per cycle and never waits for another thread: every
//! buffer is made at start-up, and frames are handed over from the stream thread through a
//! triple buffer (the stream thread fills one buffer while the loop reads another; neither
//! ever holds a lock the other needs). Between cycles the loop polls the serial links every
//! [`POLL_US`], so replies are stamped on arrival and a stop condition (e-stop, robot silence,
//! robot fault) is acted on within a poll, not at the next frame.
#![warn(missing_docs)]

pub mod clock;
pub mod config;
mod cycle_record;
pub mod deadline;
pub mod faults;
pub mod link_log;
mod ports;
pub mod record;
pub mod recorder;
mod stream;
pub mod stream_auth;

pub use cycle_record::{
    CONFIG_BASE_NOTE, CYCLE_RECORD_LEN, CYCLE_RECORD_LEN_V1, CycleRecord, POLL_RECORD_LEN,
    PollRecord,
};
pub use deadline::DeadlineMeter;
pub use ports::{MemPort, OpenSerialError, Port, open_serial, open_serial_with};
pub use stream::{FrameSlot, StreamStats, serve_stream, spawn_stream_server};
pub use stream_auth::StreamSecurity;

use std::boxed::Box;
use std::io;
use std::string::String;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

use std::time::{Duration, Instant};
use std::vec;
use std::vec::Vec;

use autoscope_protocol::robot::{Command, Reply};
use autoscope_protocol::{
    FrameDecoder, MAX_ENCODED_LEN, MAX_WIRE_LEN, Message, MessageType, encode,
};

use crate::record::{RecordError, RecordKind, RecordWriter};
use autoscope_firmware::cycle::{CycleTiming, frame_views};
use autoscope_firmware::node::{CONSOLE_TX_LEN, LinkBytes, Node, ROBOT_TX_LEN};

pub use autoscope_firmware::cycle::RNG_STREAM;

/// The loop polls its serial links this often between cycles, us.
pub const POLL_US: u64 = 1_000;

/// The horizon of a poll between cycles: the next poll, plus one poll interval for the
/// stamping itself (a reply is stamped at the poll after it arrived, up to `POLL_US` late), so
/// that STOP goes out within the reply timeout of the robot's last reply as the robot sent it.
pub const POLL_HORIZON_US: u64 = 2 * POLL_US;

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
    /// The loop panicked (a defect); the robot was sent STOP.
    Panic(String),
}

/// How [`Runtime::run_guarded`] ended.
#[derive(Debug)]
pub struct RunEnd {
    /// What ended the loop.
    pub result: Result<(), RtError>,
    /// Whether the robot acknowledged the final STOP.
    pub stop_acknowledged: bool,
}

impl std::fmt::Display for RtError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Port { link, error } => write!(f, "{link} port failed: {error}"),
            Self::Panic(what) => write!(f, "the control loop panicked: {what}"),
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

/// Capture times of a window of frames against their arrival: the smallest difference is the
/// transport latency, and a frame whose difference is larger than that arrived late by the
/// excess (a host or capture card that delays or re-sends old images).
struct LatencyWindow {
    offsets: std::collections::VecDeque<i128>,
    capacity: usize,
}

impl LatencyWindow {
    fn new(capacity: usize) -> Self {
        Self {
            offsets: std::collections::VecDeque::with_capacity(capacity),
            capacity,
        }
    }

    /// The capture time of a frame on the controller clock: its host capture time plus the
    /// smallest arrival - capture difference of the window (never later than its arrival).
    fn capture_on_controller(&mut self, capture_us: u64, arrival_us: u64) -> u64 {
        let offset = i128::from(arrival_us) - i128::from(capture_us);
        if self.offsets.len() == self.capacity {
            self.offsets.pop_front();
        }
        self.offsets.push_back(offset);
        let min = self.offsets.iter().copied().min().unwrap_or(offset);
        let t = i128::from(capture_us) + min;
        t.clamp(0, i128::from(arrival_us)) as u64
    }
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
    deadline: DeadlineMeter,
    /// Frames that could not be used (unsupported layout or format).
    pub frames_unusable: u32,
    /// Robot replies seen by the runtime itself (shutdown).
    stop_decoder: Box<FrameDecoder<MAX_ENCODED_LEN>>,
    /// Cycles run.
    cycles: u32,
    /// The compute time of the cycle before, us.
    last_compute_us: u32,
    /// The longest compute time seen, us (capped at the period): how long the links go
    /// unpolled while a cycle runs.
    worst_compute_us: u64,
    latency: LatencyWindow,
    recorder: Option<recorder::RecordQueue>,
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
            deadline: DeadlineMeter::new(period_us),
            frames_unusable: 0,
            stop_decoder: Box::new(FrameDecoder::new()),
            cycles: 0,
            last_compute_us: 0,
            worst_compute_us: 0,
            latency: LatencyWindow::new(128),
            recorder: None,
            recording_error: None,
        }
    }

    /// Records every following poll's and cycle's inputs and outputs into `writer` for
    /// `autoscope replay`: first the configuration text (`Config`), the directory its relative
    /// paths are resolved against (`Note`, [`CONFIG_BASE_NOTE`]) and the seed (`Seed`); then
    /// per poll a `Poll` record ([`PollRecord`]), the bytes read from each link (`RobotRx`,
    /// `SensorRx`, `ConsoleRx`, when any) and the STOP it sent (`RobotTx`, possibly empty);
    /// per cycle a `Cycle` record ([`CycleRecord`]), the frame taken (`Frame`: FRAME_HEADER
    /// payload, then the pixels), and the bytes written (`RobotTx`, `ConsoleTx`, one record
    /// each, possibly empty). Records are queued after the commands they record were sent and
    /// written by a thread of their own ([`recorder::RecordQueue`]): the loop copies each into
    /// a preallocated buffer and never waits for the disk. A write error, or a writer that
    /// falls behind, stops the recording (see [`Runtime::recording_error`]), never the
    /// control. [`Runtime::finish_recording`] (or dropping the runtime) writes out the rest.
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
        let max_record = self.slot.max_bytes + autoscope_protocol::stream::FrameHeader::LEN;
        let queue =
            recorder::RecordQueue::start(writer, max_record).map_err(|error| RecordError::Io {
                path: std::path::PathBuf::from("(recorder thread)"),
                error,
            })?;
        self.recorder = Some(queue);
        Ok(())
    }

    /// Why the recording stopped, if it failed.
    pub fn recording_error(&self) -> Option<&RecordError> {
        self.recording_error.as_ref()
    }

    /// Ends the recording: waits until every queued record is written and synced.
    pub fn finish_recording(&mut self) -> Result<(), RecordError> {
        match self.recorder.take() {
            Some(mut q) => q.finish(),
            None => Ok(()),
        }
    }

    /// Cycles since start that overran the period or started late, each counted once.
    pub fn deadline_misses(&self) -> u32 {
        self.deadline.misses()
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

    /// Reads every link and lets the supervisor act on what arrived; a STOP it asks for is
    /// written to the robot at once. `horizon_us` is the longest time until the next poll.
    pub fn poll(&mut self, now_us: u64, horizon_us: u64) -> Result<(), RtError> {
        let nr = Self::read_link(self.robot.as_mut(), &mut self.rx_robot, "robot")?;
        let nc = Self::read_link(self.console.as_mut(), &mut self.rx_console, "console")?;
        let ns = match self.sensor.as_mut() {
            Some(p) => Self::read_link(p.as_mut(), &mut self.rx_sensor, "sensor")?,
            None => 0,
        };
        let n = self.node.poll(
            now_us,
            LinkBytes {
                robot: &self.rx_robot[..nr],
                sensor: &self.rx_sensor[..ns],
                console: &self.rx_console[..nc],
            },
            horizon_us,
            &mut self.tx_robot,
        );
        if n > 0 {
            self.robot
                .write_bytes(&self.tx_robot[..n])
                .map_err(|error| RtError::Port {
                    link: "robot",
                    error,
                })?;
        }
        if self.recorder.is_some() {
            let (w, e) = (&mut self.recorder, &mut self.recording_error);
            let rec = PollRecord { now_us, horizon_us }.to_bytes();
            record(w, e, RecordKind::Poll, now_us, &[&rec]);
            for (kind, bytes) in [
                (RecordKind::RobotRx, &self.rx_robot[..nr]),
                (RecordKind::SensorRx, &self.rx_sensor[..ns]),
                (RecordKind::ConsoleRx, &self.rx_console[..nc]),
            ] {
                if !bytes.is_empty() {
                    record(w, e, kind, now_us, &[bytes]);
                }
            }
            record(w, e, RecordKind::RobotTx, now_us, &[&self.tx_robot[..n]]);
        }
        Ok(())
    }

    /// One cycle at controller time `now_us`; allocates nothing. The links are polled first
    /// (stop conditions acted on before the vision stages), then the newest frame is taken
    /// and the controller steps.
    pub fn cycle(&mut self, now_us: u64) -> Result<CycleReport, RtError> {
        let t0 = Instant::now();
        // While this cycle computes, nothing polls the links: the supervisor looks that far
        // ahead.
        let horizon_us = self.worst_compute_us + POLL_HORIZON_US;
        self.poll(now_us, horizon_us)?;
        let newer = self.slot.take_newer(&mut self.seen, &mut self.frame_buf);
        let (w, h) = {
            let c = self.node.controller.config();
            (c.eye_width, c.eye_height)
        };
        let mut frame = None;
        let mut frame_us = None;
        if let Some((hdr, arrived)) = newer {
            // A frame that arrived after `now_us` was read (during this cycle's poll) counts as
            // arriving now: a capture time ahead of the cycle's clock is refused downstream.
            let arrival_us =
                (arrived.saturating_duration_since(self.start).as_micros() as u64).min(now_us);
            let ts = self
                .latency
                .capture_on_controller(hdr.timestamp_us, arrival_us);
            frame_us = Some(ts);
            frame = frame_views(&hdr, &self.frame_buf, &mut self.depth_buf, w, h, ts);
            if frame.is_none() {
                self.frames_unusable = self.frames_unusable.saturating_add(1);
            }
        }
        let dropped = self.slot.stats.dropped.load(Ordering::Relaxed)
            + self.slot.stats.malformed.load(Ordering::Relaxed)
            + self.frames_unusable;
        let new_frame = frame.is_some();
        // The timing of the cycles before this one is an input of this one.
        let timing = CycleTiming {
            cycle_us: self.last_compute_us,
            deadline_misses: self.deadline.misses(),
            frames_dropped: dropped,
        };
        self.node.set_timing(timing);
        let out = self.node.cycle(
            now_us,
            frame,
            LinkBytes::default(),
            horizon_us,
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
        if self.recorder.is_some() {
            let (w, e) = (&mut self.recorder, &mut self.recording_error);
            let rec = CycleRecord {
                cycle: self.cycles,
                now_us,
                cycle_us: timing.cycle_us,
                deadline_misses: timing.deadline_misses,
                frames_dropped: timing.frames_dropped,
                frame_us,
                horizon_us,
            }
            .to_bytes();
            record(w, e, RecordKind::Cycle, now_us, &[&rec]);
            if let Some((hdr, _)) = newer {
                let parts: [&[u8]; 2] = [&hdr.to_bytes(), &self.frame_buf];
                record(w, e, RecordKind::Frame, now_us, &parts);
            }
            let robot = &self.tx_robot[..out.robot_len];
            record(w, e, RecordKind::RobotTx, now_us, &[robot]);
            let console = &self.tx_console[..out.console_len];
            record(w, e, RecordKind::ConsoleTx, now_us, &[console]);
        }
        // Everything the loop did this cycle, the recording's copies included: the links went
        // unpolled that long.
        let compute_us = t0.elapsed().as_micros().min(u32::MAX as u128) as u32;
        self.deadline.computed(u64::from(compute_us));
        self.worst_compute_us = self
            .worst_compute_us
            .max(u64::from(compute_us))
            .min(self.period_us);
        self.last_compute_us = compute_us;
        self.cycles = self.cycles.wrapping_add(1);
        Ok(CycleReport {
            command: out.outputs.robot.command(),
            compute_us,
            new_frame,
        })
    }

    /// Runs at a fixed period until `stop` is set or a port fails, polling the links every
    /// [`POLL_US`] between cycles.
    pub fn run(&mut self, stop: &AtomicBool) -> Result<(), RtError> {
        let period = Duration::from_micros(self.period_us);
        let poll = Duration::from_micros(POLL_US);
        let mut next = Instant::now();
        let mut synced = Instant::now();
        // Without a thread for it (it could not be started) the links are not logged.
        let link_logger = link_log::LinkLog::start().ok();
        while !stop.load(Ordering::Relaxed) {
            let now = self.now_us();
            self.cycle(now)?;
            next += period;
            // Once a second, between cycles: the recording to the disk, the link counters to
            // the link log's thread.
            if synced.elapsed() >= Duration::from_secs(1) {
                synced = Instant::now();
                if let Some(log) = &link_logger {
                    log.offer(link_log::snapshot(|l| self.node.link_health(l, now)));
                }
                if let Some(q) = self.recorder.as_mut()
                    && let Err(e) = q.sync()
                {
                    self.recorder = None;
                    self.recording_error = Some(e);
                }
            }
            let now = Instant::now();
            if now > next {
                // Late: count it (unless the cycle's overrun was) and re-anchor instead of
                // bursting to catch up.
                self.deadline.started_late();
                next = now;
            }
            loop {
                let now = Instant::now();
                if now >= next || stop.load(Ordering::Relaxed) {
                    break;
                }
                std::thread::sleep(poll.min(next - now));
                let t = self.now_us();
                self.poll(t, POLL_HORIZON_US)?;
            }
        }
        Ok(())
    }

    /// [`Runtime::run`], and whatever ends it (stop, port error, or a panic anywhere in the
    /// loop), then the safe stop: STOP until acknowledged or `stop_timeout` passes. A panic is
    /// returned as [`RtError::Panic`] after the STOP went out.
    pub fn run_guarded(&mut self, stop: &AtomicBool, stop_timeout: Duration) -> RunEnd {
        let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| self.run(stop)));
        let result = match result {
            Ok(r) => r,
            Err(payload) => {
                let what = payload
                    .downcast_ref::<&str>()
                    .map(|s| String::from(*s))
                    .or_else(|| payload.downcast_ref::<String>().cloned())
                    .unwrap_or_else(|| String::from("(no message)"));
                Err(RtError::Panic(what))
            }
        };
        let stop_acknowledged = self.stop_robot(stop_timeout);
        RunEnd {
            result,
            stop_acknowledged,
        }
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
            let mut acked = false;
            self.stop_decoder.for_each_frame(&rx[..n], |f| {
                acked |= f.is_ok_and(|frame| {
                    matches!(
                        Message::parse(&frame),
                        Ok(Message::RobotReply(Reply::Ack {
                            acked: MessageType::StopManipulation,
                            ..
                        }))
                    )
                });
            });
            if acked {
                return true;
            }
        }
        false
    }
}

/// Queues one record; an error ends the recording (never the control).
fn record(
    queue: &mut Option<recorder::RecordQueue>,
    error: &mut Option<RecordError>,
    kind: RecordKind,
    time_us: u64,
    parts: &[&[u8]],
) {
    if let Some(q) = queue.as_mut()
        && let Err(e) = q.write(kind as u8, time_us, parts)
    {
        *queue = None;
        *error = Some(e);
    }
}

#[cfg(test)]
mod tests {
    use super::LatencyWindow;

    #[test]
    fn capture_times_map_onto_the_controller_clock_by_the_smallest_latency() {
        let mut w = LatencyWindow::new(8);
        // The host's clock is 1 s ahead; frames arrive 4..6 ms after capture.
        let host = |t: u64| t + 1_000_000;
        assert_eq!(w.capture_on_controller(host(0), 5_000), 5_000);
        assert_eq!(
            w.capture_on_controller(host(33_000), 37_000),
            33_000 + 4_000
        );
        // Later frames keep the 4 ms transport latency.
        assert_eq!(w.capture_on_controller(host(66_000), 72_000), 70_000);
        // A frame delivered 200 ms late is 200 ms old on the controller's clock.
        assert_eq!(w.capture_on_controller(host(99_000), 303_000), 103_000);
        // An old image re-sent with its old capture time stays old however late it arrives.
        assert_eq!(w.capture_on_controller(host(99_000), 500_000), 103_000);
        // Never later than the arrival.
        assert!(w.capture_on_controller(host(2_000_000), 600_000) <= 600_000);
    }
}
