//! The robot's side of the robot link, for integrators who connect a holder that does not
//! speak this protocol (an AESOP over its own serial protocol, an ORiN controller, ...).
//!
//! [`RobotBridge`] keeps every obligation of "The robot's obligations" in docs/protocol.md:
//! it answers every frame (ACK or NACK naming its sequence number and type, then a STATUS;
//! a STATUS_REQUEST gets the STATUS alone), refuses moves before SET_LIMIT and into a reached
//! end of the range, computes the `limits_reached` bits, reports its own faults, survives
//! garbage, and stops the holder by itself when the command stream goes silent. A lab writes
//! only a [`RobotBackend`] for its holder. `host/examples/robot_bridge.rs` runs one over a
//! serial port with the HIL's emulated holder as the backend; docs/integration.md walks through
//! it and through the conformance tester (`autoscope-hil conformance`).
//!
//! No heap, no panics, time passed in: the bridge also runs on a microcontroller.

use crate::robot::{
    Command, Direction, LimitFlags, Limits, NackReason, Reply, RobotFaults, Status,
};
use crate::{
    CONTROL_LINK_ENCODED_LEN, FeedResult, FrameDecoder, Message, MessageType, ParseError, encode,
    wire_len_for_payload,
};

/// What the holder reports about itself.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct HolderStatus {
    /// Pan, millidegrees (+ = the camera looks right).
    pub pan_mdeg: i32,
    /// Tilt, millidegrees (+ = the camera looks up).
    pub tilt_mdeg: i32,
    /// Insertion, micrometres (+ = deeper).
    pub insertion_um: i32,
    /// Whether any joint moves.
    pub moving: bool,
    /// The holder's own faults: [`RobotFaults::DRIVE`], [`RobotFaults::JOINT_LIMIT`],
    /// [`RobotFaults::ESTOP`]; the bridge adds the link-level bits itself.
    pub faults: RobotFaults,
}

/// The holder behind a bridge. Every call returns at once; the holder's own controller does
/// the motion.
pub trait RobotBackend {
    /// Move the joint of `direction` at `speed` per mille (1..=1000) of its maximum speed
    /// (MOVE_LEFT: pan decreases, RIGHT: pan increases, UP: tilt increases, DOWN: tilt
    /// decreases, FORWARD: insertion increases, BACK: insertion decreases); every other joint
    /// comes to rest. Replaces the previous move.
    fn drive(&mut self, direction: Direction, speed: u16);
    /// No motion is commanded: bring every joint to rest with the normal deceleration.
    fn hold(&mut self);
    /// Stop now, with the shortest safe deceleration.
    fn stop(&mut self);
    /// The movable range: the holder never leaves it and stops at its ends.
    fn set_limits(&mut self, limits: Limits);
    /// Pose, motion and the holder's own faults.
    fn status(&self) -> HolderStatus;
}

/// The bridge's timing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BridgeConfig {
    /// The holder stands still at most this long after the last frame received, us (the
    /// protocol's 100 ms).
    pub watchdog_us: u64,
    /// The longest time the holder needs to stand still after [`RobotBackend::stop`] from
    /// full speed, us: the self-stop is issued this much before the watchdog time.
    pub braking_us: u64,
    /// An end of the range counts as reached within this many units (mdeg / um).
    pub at_end: i32,
}

impl Default for BridgeConfig {
    fn default() -> Self {
        Self {
            watchdog_us: 100_000,
            braking_us: 20_000,
            at_end: 0,
        }
    }
}

/// Counters of a bridge.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct BridgeStats {
    /// Frames answered.
    pub frames: u32,
    /// Candidates the decoder rejected (garbage, bad CRC, ...).
    pub decode_errors: u32,
    /// Moves refused (no limits, limit reached).
    pub refused: u32,
    /// Times the bridge stopped the holder because the command stream went silent.
    pub self_stops: u32,
}

/// Longest answer: a NACK and a STATUS.
pub const BRIDGE_TX_LEN: usize = wire_len_for_payload(4) + wire_len_for_payload(Status::LEN);

/// The robot side of the robot link around a [`RobotBackend`].
pub struct RobotBridge<B: RobotBackend> {
    backend: B,
    config: BridgeConfig,
    decoder: FrameDecoder<CONTROL_LINK_ENCODED_LEN>,
    tx_seq: u16,
    limits: Option<Limits>,
    last_frame_us: Option<u64>,
    /// The last command was a move (the holder may be moving on our behalf).
    driving: Option<Direction>,
    watchdog_stop: bool,
    /// The current silence was already acted on.
    silence_handled: bool,
    link_fault: bool,
    /// Counters.
    pub stats: BridgeStats,
}

impl<B: RobotBackend> RobotBridge<B> {
    /// A bridge without limits (every move is refused until SET_LIMIT).
    pub fn new(backend: B, config: BridgeConfig) -> Self {
        Self {
            backend,
            config,
            decoder: FrameDecoder::new(),
            tx_seq: 0,
            limits: None,
            last_frame_us: None,
            driving: None,
            watchdog_stop: false,
            silence_handled: false,
            link_fault: false,
            stats: BridgeStats::default(),
        }
    }

    /// The backend.
    pub fn backend(&self) -> &B {
        &self.backend
    }

    /// The backend, to step a simulated holder.
    pub fn backend_mut(&mut self) -> &mut B {
        &mut self.backend
    }

    /// The range set by the last SET_LIMIT.
    pub fn limits(&self) -> Option<Limits> {
        self.limits
    }

    /// Which ends of the range the holder's pose has reached.
    pub fn limits_reached(&self, s: &HolderStatus) -> LimitFlags {
        let Some(l) = self.limits else {
            return LimitFlags::empty();
        };
        let tol = self.config.at_end;
        let mut f = LimitFlags::empty();
        for (p, (lo, hi), at_lo, at_hi) in [
            (
                s.pan_mdeg,
                l.pan_mdeg,
                LimitFlags::PAN_MIN,
                LimitFlags::PAN_MAX,
            ),
            (
                s.tilt_mdeg,
                l.tilt_mdeg,
                LimitFlags::TILT_MIN,
                LimitFlags::TILT_MAX,
            ),
            (
                s.insertion_um,
                l.insertion_um,
                LimitFlags::INSERTION_MIN,
                LimitFlags::INSERTION_MAX,
            ),
        ] {
            if p <= lo.saturating_add(tol) {
                f |= at_lo;
            }
            if p >= hi.saturating_sub(tol) {
                f |= at_hi;
            }
        }
        f
    }

    /// The STATUS reported now. The link fault bit is reported once per decode error burst.
    fn status(&mut self) -> Status {
        let h = self.backend.status();
        let mut faults =
            h.faults & (RobotFaults::DRIVE | RobotFaults::JOINT_LIMIT | RobotFaults::ESTOP);
        if self.limits.is_none() {
            faults |= RobotFaults::NO_LIMITS;
        }
        if self.watchdog_stop {
            faults |= RobotFaults::WATCHDOG;
        }
        if core::mem::take(&mut self.link_fault) {
            faults |= RobotFaults::LINK;
        }
        Status {
            pan_mdeg: h.pan_mdeg,
            tilt_mdeg: h.tilt_mdeg,
            insertion_um: h.insertion_um,
            moving: h.moving,
            limits_reached: self.limits_reached(&h),
            faults,
        }
    }

    /// Feeds bytes received at `now_us`; `send` gets the answer to every complete frame
    /// (write it to the link at once).
    pub fn receive(&mut self, now_us: u64, mut bytes: &[u8], send: &mut impl FnMut(&[u8])) {
        loop {
            let (parsed, rest) = match self.decoder.feed(bytes) {
                FeedResult::Consumed => break,
                FeedResult::Error { remaining, .. } => {
                    self.stats.decode_errors = self.stats.decode_errors.saturating_add(1);
                    self.link_fault = true;
                    (None, remaining)
                }
                FeedResult::Frame { frame, remaining } => {
                    let parsed = match Message::parse(&frame) {
                        Ok(Message::RobotCommand(c)) => Ok(c),
                        Ok(_) => Err(NackReason::Unsupported),
                        Err(ParseError::WrongLink { .. }) => Err(NackReason::Unsupported),
                        Err(_) => Err(NackReason::InvalidParameter),
                    };
                    (Some((frame.seq, frame.msg_type, parsed)), remaining)
                }
            };
            bytes = rest;
            if let Some((seq, t, parsed)) = parsed {
                self.last_frame_us = Some(now_us);
                self.silence_handled = false;
                self.stats.frames = self.stats.frames.saturating_add(1);
                let answer = match parsed {
                    Ok(cmd) => self.handle(cmd),
                    Err(reason) => Some(Err(reason)),
                };
                self.answer(seq, t, answer, send);
            }
        }
    }

    /// Acts on one command: `None` for STATUS_REQUEST (STATUS only), else ACK or NACK.
    fn handle(&mut self, cmd: Command) -> Option<Result<(), NackReason>> {
        match cmd {
            Command::Move { direction, speed } => {
                let reached = self.limits_reached(&self.backend.status());
                if self.limits.is_none() {
                    self.refuse();
                    return Some(Err(NackReason::NoLimits));
                }
                if reached.contains(direction.limit_flag()) {
                    self.refuse();
                    return Some(Err(NackReason::LimitReached));
                }
                self.backend.drive(direction, speed);
                self.driving = Some(direction);
            }
            Command::Stop => {
                self.backend.stop();
                self.driving = None;
                self.watchdog_stop = false;
            }
            Command::Heartbeat => {
                self.backend.hold();
                self.driving = None;
            }
            Command::SetLimit(l) => {
                self.backend.set_limits(l);
                self.limits = Some(l);
                self.watchdog_stop = false;
            }
            Command::StatusRequest => return None,
        }
        Some(Ok(()))
    }

    fn refuse(&mut self) {
        self.backend.hold();
        self.driving = None;
        self.stats.refused = self.stats.refused.saturating_add(1);
    }

    fn answer(
        &mut self,
        seq: u16,
        t: MessageType,
        answer: Option<Result<(), NackReason>>,
        send: &mut impl FnMut(&[u8]),
    ) {
        let reply = answer.map(|a| match a {
            Ok(()) => Reply::Ack { seq, acked: t },
            Err(reason) => Reply::Nack {
                seq,
                acked: t,
                reason,
            },
        });
        let status = self.status();
        let mut buf = [0u8; BRIDGE_TX_LEN];
        let mut len = 0;
        for r in reply
            .into_iter()
            .chain(core::iter::once(Reply::Status(status)))
        {
            let dst = buf.get_mut(len..).unwrap_or(&mut []);
            if let Ok(n) = encode(&Message::RobotReply(r), self.tx_seq, dst) {
                len += n;
                self.tx_seq = self.tx_seq.wrapping_add(1);
            }
        }
        send(buf.get(..len).unwrap_or(&[]));
    }

    /// Call at least every millisecond: stops the holder when no frame arrived for the
    /// watchdog time (less its braking time), and keeps a driven joint out of a reached end.
    pub fn tick(&mut self, now_us: u64) {
        let silence = self
            .last_frame_us
            .map_or(u64::MAX, |t| now_us.saturating_sub(t));
        let h = self.backend.status();
        let deadline = self
            .config
            .watchdog_us
            .saturating_sub(self.config.braking_us);
        if !self.silence_handled && silence >= deadline && (self.driving.is_some() || h.moving) {
            self.backend.stop();
            // Reported until STOP or SET_LIMIT: the controller learns that its stream broke.
            self.watchdog_stop = true;
            self.silence_handled = true;
            self.driving = None;
            self.stats.self_stops = self.stats.self_stops.saturating_add(1);
        }
        if let Some(d) = self.driving
            && self.limits_reached(&h).contains(d.limit_flag())
        {
            self.backend.stop();
            self.driving = None;
        }
    }
}

/// A holder that integrates the commanded velocity: every [`step`](Self::step) moves each
/// axis by its velocity, one mdeg (pan, tilt) or um (insertion) for every 10 per mille of
/// speed. A backend for trying a bridge, a tester or a controller without hardware, and the
/// smallest shape a lab's own backend takes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct VelocityHolder {
    /// Pan (mdeg), tilt (mdeg) and insertion (um).
    pub pose: [i32; 3],
    /// What one step adds to each axis.
    pub velocity: [i32; 3],
    /// The range of the last SET_LIMIT.
    pub limits: Option<Limits>,
    /// STOPs received.
    pub stops: u32,
    /// The faults it reports.
    pub faults: RobotFaults,
}

impl VelocityHolder {
    /// A holder standing at `pose`, without limits or faults.
    pub const fn at(pose: [i32; 3]) -> Self {
        Self {
            pose,
            velocity: [0; 3],
            limits: None,
            stops: 0,
            faults: RobotFaults::empty(),
        }
    }

    /// Moves every axis by its velocity.
    pub fn step(&mut self) {
        for (p, v) in self.pose.iter_mut().zip(self.velocity) {
            *p = p.saturating_add(v);
        }
    }
}

impl RobotBackend for VelocityHolder {
    fn drive(&mut self, direction: Direction, speed: u16) {
        let s = i32::from(speed) / 10;
        self.velocity = match direction {
            Direction::Left => [-s, 0, 0],
            Direction::Right => [s, 0, 0],
            Direction::Up => [0, s, 0],
            Direction::Down => [0, -s, 0],
            Direction::Forward => [0, 0, s],
            Direction::Back => [0, 0, -s],
        };
    }

    fn hold(&mut self) {
        self.velocity = [0; 3];
    }

    fn stop(&mut self) {
        self.velocity = [0; 3];
        self.stops = self.stops.saturating_add(1);
    }

    fn set_limits(&mut self, limits: Limits) {
        self.limits = Some(limits);
    }

    fn status(&self) -> HolderStatus {
        HolderStatus {
            pan_mdeg: self.pose[0],
            tilt_mdeg: self.pose[1],
            insertion_um: self.pose[2],
            moving: self.velocity != [0; 3],
            faults: self.faults,
        }
    }
}

#[cfg(test)]
mod tests;
