//! The controller on the wire: bytes in from the robot, sensor and console links, bytes out to
//! the robot and the console, around one [`Controller::step`] per cycle.
//!
//! Both the real-time runtime (`autoscope-rt`) and the HIL emulator drive the controller
//! through this layer, so the emulator exercises exactly the bytes the real box exchanges.
//! Each link has its own [`FrameDecoder`] (resynchronising after garbage) and
//! [`SeqTracker`]; a frame of the wrong link or with a payload that does not parse is counted
//! and dropped, never acted on.

use autoscope_protocol::console::{ConsoleCommand, ControllerMessage, LinkHealth, LinkId};
use autoscope_protocol::robot::Reply;
use autoscope_protocol::sensor::ErgoSample;
use autoscope_protocol::{
    CONTROL_LINK_ENCODED_LEN, FrameDecoder, Message, SeqTracker, encode, wire_len_for_payload,
};
use rand_core::RngCore;

use crate::cycle::{Controller, CycleTiming, Frame, Inputs, Outputs};
use crate::safety::{MAX_EVENTS, SupervisedCommand};

/// Most robot replies taken per cycle (later ones wait for the next cycle's bytes).
pub const MAX_ROBOT_REPLIES: usize = 16;
/// Most console commands taken per cycle.
pub const MAX_CONSOLE_COMMANDS: usize = 8;
/// Bytes of robot output one cycle can need.
pub const ROBOT_TX_LEN: usize = wire_len_for_payload(24);
/// Bytes of console output one cycle can need: telemetry, the decision record, one link's
/// health, events and replies.
pub const CONSOLE_TX_LEN: usize =
    (3 + MAX_EVENTS + crate::cycle::MAX_CONSOLE_REPLIES) * wire_len_for_payload(64);

/// Counters of one link.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LinkStats {
    /// Frames accepted.
    pub frames: u32,
    /// Candidates rejected by the decoder (bad CRC, COBS, overlong, version, type).
    pub frame_errors: u32,
    /// Frames with a good CRC whose payload did not parse, or that belong to another link.
    pub rejected: u32,
    /// Frames the sender numbered but that never arrived.
    pub lost: u32,
    /// Messages dropped because a cycle's capacity was full.
    pub overflow: u32,
    /// When the last frame was accepted, us.
    pub last_rx_us: Option<u64>,
}

impl LinkStats {
    /// The link's health report at `now_us`.
    pub fn health(&self, link: LinkId, now_us: u64, unmatched: u32, tx_dropped: u32) -> LinkHealth {
        LinkHealth {
            link,
            frames: self.frames,
            decode_errors: self.frame_errors,
            rejected: self.rejected,
            seq_gaps: self.lost,
            overflow: self.overflow,
            unmatched,
            tx_dropped,
            last_rx_age_ms: self.last_rx_us.map_or(u32::MAX, |t| {
                (now_us.saturating_sub(t) / 1000).min(u64::from(u32::MAX - 1)) as u32
            }),
        }
    }
}

/// Bytes received on each link since the last cycle.
#[derive(Debug, Clone, Copy, Default)]
pub struct LinkBytes<'a> {
    /// From the robot.
    pub robot: &'a [u8],
    /// From the ergonomic sensors.
    pub sensor: &'a [u8],
    /// From the console.
    pub console: &'a [u8],
}

/// The messages decoded from one batch of bytes.
struct Decoded {
    replies: heapless::Vec<Reply, MAX_ROBOT_REPLIES>,
    console: heapless::Vec<ConsoleCommand, MAX_CONSOLE_COMMANDS>,
    sample: Option<ErgoSample>,
}

/// What one node cycle wrote and decided.
#[derive(Debug, Clone)]
pub struct NodeOutput {
    /// Bytes written to the robot buffer.
    pub robot_len: usize,
    /// Bytes written to the console buffer.
    pub console_len: usize,
    /// The controller's outputs.
    pub outputs: Outputs,
}

/// The controller with its link decoders.
pub struct Node<'m, R: RngCore> {
    /// The controller.
    pub controller: Controller<'m, R>,
    robot_rx: FrameDecoder<CONTROL_LINK_ENCODED_LEN>,
    sensor_rx: FrameDecoder<CONTROL_LINK_ENCODED_LEN>,
    console_rx: FrameDecoder<CONTROL_LINK_ENCODED_LEN>,
    robot_seq: SeqTracker,
    sensor_seq: SeqTracker,
    console_seq: SeqTracker,
    console_tx_seq: u16,
    /// Robot link counters.
    pub robot_stats: LinkStats,
    /// Sensor link counters.
    pub sensor_stats: LinkStats,
    /// Console link counters.
    pub console_stats: LinkStats,
    /// Console messages that did not fit the output buffer.
    pub console_tx_dropped: u32,
    /// Robot frames that could not be encoded, not even as STOP.
    pub robot_tx_failed: u32,
    pending_sample: Option<(u64, ErgoSample)>,
    /// The link whose health the next cycle reports.
    next_health: usize,
    /// Camera frames handed to a cycle since start.
    camera_frames: u32,
    timing: CycleTiming,
}

/// Feeds `bytes` through `dec`, calling `on` for every message that parses.
fn drain<const N: usize>(
    dec: &mut FrameDecoder<N>,
    seq: &mut SeqTracker,
    stats: &mut LinkStats,
    now_us: u64,
    bytes: &[u8],
    mut on: impl FnMut(Message<'_>) -> bool,
) {
    dec.for_each_frame(bytes, |f| {
        let Ok(frame) = f else {
            stats.frame_errors = stats.frame_errors.saturating_add(1);
            return;
        };
        let before = seq.lost;
        seq.observe(frame.seq);
        stats.lost = stats.lost.saturating_add(seq.lost - before);
        match Message::parse(&frame) {
            Ok(m) if on(m) => {
                stats.frames = stats.frames.saturating_add(1);
                stats.last_rx_us = Some(now_us);
            }
            _ => stats.rejected = stats.rejected.saturating_add(1),
        }
    });
}

impl<'m, R: RngCore> Node<'m, R> {
    /// Wraps a controller.
    pub fn new(controller: Controller<'m, R>) -> Self {
        Self {
            controller,
            robot_rx: FrameDecoder::new(),
            sensor_rx: FrameDecoder::new(),
            console_rx: FrameDecoder::new(),
            robot_seq: SeqTracker::new(),
            sensor_seq: SeqTracker::new(),
            console_seq: SeqTracker::new(),
            console_tx_seq: 0,
            robot_stats: LinkStats::default(),
            sensor_stats: LinkStats::default(),
            console_stats: LinkStats::default(),
            console_tx_dropped: 0,
            robot_tx_failed: 0,
            pending_sample: None,
            next_health: 0,
            camera_frames: 0,
            timing: CycleTiming::default(),
        }
    }

    /// Timing figures the runtime measured, an input of the next cycle (which reports them).
    pub fn set_timing(&mut self, timing: CycleTiming) {
        self.timing = timing;
    }

    /// Forgets partial frames of a link that was closed and reopened.
    pub fn reset_links(&mut self) {
        self.robot_rx.reset();
        self.sensor_rx.reset();
        self.console_rx.reset();
    }

    /// The health report of `link` at `now_us`.
    pub fn link_health(&self, link: LinkId, now_us: u64) -> LinkHealth {
        match link {
            LinkId::Robot => self.robot_stats.health(
                link,
                now_us,
                self.controller.robot_acks_unmatched(),
                self.robot_tx_failed,
            ),
            LinkId::Sensor => self.sensor_stats.health(link, now_us, 0, 0),
            LinkId::Console => self
                .console_stats
                .health(link, now_us, 0, self.console_tx_dropped),
        }
    }

    /// Decodes the bytes received on each link at `now_us`.
    fn decode(&mut self, now_us: u64, rx: LinkBytes<'_>) -> Decoded {
        let mut replies = heapless::Vec::<Reply, MAX_ROBOT_REPLIES>::new();
        let mut overflow = 0u32;
        drain(
            &mut self.robot_rx,
            &mut self.robot_seq,
            &mut self.robot_stats,
            now_us,
            rx.robot,
            |m| match m {
                Message::RobotReply(r) => {
                    if replies.push(r).is_err() {
                        overflow += 1;
                    }
                    true
                }
                _ => false,
            },
        );
        self.robot_stats.overflow = self.robot_stats.overflow.saturating_add(overflow);

        let mut sample: Option<ErgoSample> = None;
        drain(
            &mut self.sensor_rx,
            &mut self.sensor_seq,
            &mut self.sensor_stats,
            now_us,
            rx.sensor,
            |m| match m {
                Message::Sensor(s) => {
                    // Keep the newest by the sensor's own clock.
                    if sample.is_none_or(|p| s.timestamp_us >= p.timestamp_us) {
                        sample = Some(s);
                    }
                    true
                }
                _ => false,
            },
        );

        let mut console = heapless::Vec::<ConsoleCommand, MAX_CONSOLE_COMMANDS>::new();
        let mut overflow = 0u32;
        drain(
            &mut self.console_rx,
            &mut self.console_seq,
            &mut self.console_stats,
            now_us,
            rx.console,
            |m| match m {
                Message::Console(c) => {
                    // An emergency stop is never dropped: it replaces the oldest command.
                    if let Err(c) = console.push(c) {
                        overflow += 1;
                        if c == ConsoleCommand::EmergencyStop {
                            console.remove(0);
                            let _ = console.push(c);
                        }
                    }
                    true
                }
                _ => false,
            },
        );
        self.console_stats.overflow = self.console_stats.overflow.saturating_add(overflow);
        Decoded {
            replies,
            console,
            sample,
        }
    }

    /// Keeps the newest ergonomic sample (by the sensor's clock) with its arrival time.
    fn keep_sample(&mut self, arrived_us: u64, sample: Option<ErgoSample>) {
        if let Some(s) = sample
            && self
                .pending_sample
                .is_none_or(|(_, p)| s.timestamp_us >= p.timestamp_us)
        {
            self.pending_sample = Some((arrived_us, s));
        }
    }

    fn encode_robot(&mut self, cmd: SupervisedCommand, robot_tx: &mut [u8]) -> usize {
        cmd.encode_or_stop(robot_tx).unwrap_or_else(|_| {
            self.robot_tx_failed = self.robot_tx_failed.saturating_add(1);
            0
        })
    }

    /// Between cycles: decodes what arrived on each link (stamped with `now_us`, its arrival)
    /// and lets the supervisor act on it at once. Writes a STOP into `robot_tx` (at least
    /// [`ROBOT_TX_LEN`] bytes) when the robot must stop now, and returns the bytes written;
    /// send them before anything else. `horizon_us` is the longest time until the next poll
    /// or cycle.
    pub fn poll(
        &mut self,
        now_us: u64,
        rx: LinkBytes<'_>,
        horizon_us: u64,
        robot_tx: &mut [u8],
    ) -> usize {
        let d = self.decode(now_us, rx);
        self.keep_sample(now_us, d.sample);
        match self
            .controller
            .poll(now_us, &d.console, &d.replies, horizon_us)
        {
            Some(cmd) => self.encode_robot(cmd, robot_tx),
            None => 0,
        }
    }

    /// One cycle: decode the received bytes, step the controller, encode its output into
    /// `robot_tx` (at least [`ROBOT_TX_LEN`] bytes) and `console_tx` (up to
    /// [`CONSOLE_TX_LEN`] bytes; what does not fit is counted in `console_tx_dropped`).
    /// `horizon_us` is the longest time until the next poll or cycle.
    pub fn cycle(
        &mut self,
        now_us: u64,
        frame: Option<Frame<'_>>,
        rx: LinkBytes<'_>,
        horizon_us: u64,
        robot_tx: &mut [u8],
        console_tx: &mut [u8],
    ) -> NodeOutput {
        let d = self.decode(now_us, rx);
        self.keep_sample(now_us, d.sample);
        if frame.is_some() {
            self.camera_frames = self.camera_frames.wrapping_add(1);
        }
        let outputs = self.controller.step(
            now_us,
            &Inputs {
                frame,
                sensor: self.pending_sample.take(),
                robot: &d.replies,
                console: &d.console,
                horizon_us,
                timing: self.timing,
            },
        );
        let robot_len = self.encode_robot(outputs.robot, robot_tx);

        // One report per cycle in turn: each link's counters, then the robot's.
        let turns = LinkId::ALL.len() + 1;
        let health = match LinkId::ALL.get(self.next_health % turns) {
            Some(&link) => ControllerMessage::LinkHealth(self.link_health(link, now_us)),
            None => ControllerMessage::RobotHealth(
                self.controller.robot_health(now_us, self.camera_frames),
            ),
        };
        self.next_health = (self.next_health + 1) % turns;
        let mut console_len = 0;
        let msgs = core::iter::once(ControllerMessage::Telemetry(outputs.telemetry))
            .chain(core::iter::once(ControllerMessage::Decision(
                outputs.decision,
            )))
            .chain(core::iter::once(health))
            .chain(outputs.events.iter().map(|e| ControllerMessage::Event(*e)))
            .chain(outputs.console_replies.iter().copied());
        for m in msgs {
            let dst = console_tx.get_mut(console_len..).unwrap_or(&mut []);
            match encode(&Message::Controller(m), self.console_tx_seq, dst) {
                Ok(n) => {
                    console_len += n;
                    self.console_tx_seq = self.console_tx_seq.wrapping_add(1);
                }
                Err(_) => self.console_tx_dropped = self.console_tx_dropped.saturating_add(1),
            }
        }
        NodeOutput {
            robot_len,
            console_len,
            outputs,
        }
    }
}
