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
mod tests {
    use super::*;
    use crate::robot::Direction::*;

    type Toy = VelocityHolder;

    fn bridge() -> RobotBridge<Toy> {
        RobotBridge::new(VelocityHolder::at([0, 0, 50_000]), BridgeConfig::default())
    }

    fn step(b: &mut RobotBridge<Toy>) {
        b.backend_mut().step();
    }

    #[test]
    fn the_velocity_holder_moves_each_axis_its_way_and_records_limits_and_stops() {
        let mut h = VelocityHolder::at([0, 0, 50_000]);
        for (d, delta) in [
            (Left, [-30, 0, 0]),
            (Right, [30, 0, 0]),
            (Up, [0, 30, 0]),
            (Down, [0, -30, 0]),
            (Forward, [0, 0, 30]),
            (Back, [0, 0, -30]),
        ] {
            let before = h.pose;
            h.drive(d, 300);
            assert!(h.status().moving);
            h.step();
            let moved: [i32; 3] = core::array::from_fn(|i| h.pose[i] - before[i]);
            assert_eq!(moved, delta, "{d:?}");
        }
        h.hold();
        assert!(!h.status().moving);
        h.stop();
        assert_eq!(h.stops, 1);
        let l = Limits {
            pan_mdeg: (-1, 1),
            tilt_mdeg: (-2, 2),
            insertion_um: (3, 4),
        };
        h.set_limits(l);
        assert_eq!(h.limits, Some(l));
    }

    fn send(b: &mut RobotBridge<Toy>, now: u64, cmd: Command, seq: u16) -> [Option<Reply>; 2] {
        let mut wire = [0u8; 64];
        let n = encode(&Message::RobotCommand(cmd), seq, &mut wire).unwrap();
        let mut out = [None; 2];
        let mut k = 0;
        b.receive(now, &wire[..n], &mut |bytes| {
            FrameDecoder::<CONTROL_LINK_ENCODED_LEN>::new().for_each_frame(bytes, |f| {
                if let Ok(f) = f
                    && let Ok(Message::RobotReply(r)) = Message::parse(&f)
                {
                    out[k] = Some(r);
                    k += 1;
                }
            });
        });
        out
    }

    fn range() -> Limits {
        Limits {
            pan_mdeg: (-1000, 100),
            tilt_mdeg: (-1000, 1000),
            insertion_um: (0, 100_000),
        }
    }

    #[test]
    fn every_frame_is_answered_with_its_seq_and_a_status() {
        let mut b = bridge();
        let [a, s] = send(&mut b, 0, Command::Heartbeat, 7);
        assert_eq!(
            a,
            Some(Reply::Ack {
                seq: 7,
                acked: MessageType::Heartbeat
            })
        );
        let Some(Reply::Status(s)) = s else {
            panic!("no status: {s:?}")
        };
        assert!(s.faults.contains(RobotFaults::NO_LIMITS));
        let [a, b2] = send(&mut b, 1, Command::StatusRequest, 8);
        assert!(matches!(a, Some(Reply::Status(_))) && b2.is_none());
    }

    #[test]
    fn moves_need_limits_and_stop_at_a_reached_end() {
        let mut b = bridge();
        let mv = Command::Move {
            direction: Right,
            speed: 500,
        };
        let [a, _] = send(&mut b, 0, mv, 1);
        assert!(matches!(
            a,
            Some(Reply::Nack {
                reason: NackReason::NoLimits,
                ..
            })
        ));
        send(&mut b, 1, Command::SetLimit(range()), 2);
        let [a, _] = send(&mut b, 1, mv, 3);
        assert!(matches!(a, Some(Reply::Ack { .. })), "{a:?}");
        let mut refused = false;
        for i in 0..10u16 {
            let [a, _] = send(&mut b, 2 + u64::from(i), mv, 3 + i);
            for _ in 0..10 {
                step(&mut b);
                b.tick(2 + u64::from(i));
            }
            refused |= matches!(
                a,
                Some(Reply::Nack {
                    reason: NackReason::LimitReached,
                    ..
                })
            );
        }
        assert!(refused, "never refused the move into the reached end");
        let pan = b.backend().pose[0];
        assert!((100..=150).contains(&pan), "stopped at the end: {pan}");
    }

    fn status_of(r: [Option<Reply>; 2]) -> Status {
        match r {
            [_, Some(Reply::Status(s))] | [Some(Reply::Status(s)), None] => s,
            other => panic!("no status: {other:?}"),
        }
    }

    fn mv(direction: Direction) -> Command {
        Command::Move {
            direction,
            speed: 500,
        }
    }

    #[test]
    fn both_ends_of_every_axis_are_reported_and_refused() {
        let mut b = bridge();
        send(&mut b, 0, Command::SetLimit(range()), 1);
        assert_eq!(b.limits(), Some(range()));
        // In the middle: every direction accepted, no end reached.
        let s = status_of(send(&mut b, 1, Command::StatusRequest, 2));
        assert!(s.limits_reached.is_empty(), "{s:?}");
        for (i, (pose, d, flag)) in [
            ([-1000, 0, 50_000], Left, LimitFlags::PAN_MIN),
            ([100, 0, 50_000], Right, LimitFlags::PAN_MAX),
            ([0, -1000, 50_000], Down, LimitFlags::TILT_MIN),
            ([0, 1000, 50_000], Up, LimitFlags::TILT_MAX),
            ([0, 0, 0], Back, LimitFlags::INSERTION_MIN),
            ([0, 0, 100_000], Forward, LimitFlags::INSERTION_MAX),
        ]
        .into_iter()
        .enumerate()
        {
            let seq = 10 + 2 * i as u16;
            b.backend_mut().pose = pose;
            b.backend_mut().velocity = [0; 3];
            // Driving the opposite way first: the refusal must bring it to rest.
            let [a, _] = send(&mut b, 2, mv(d.opposite()), seq);
            assert!(matches!(a, Some(Reply::Ack { .. })), "{d:?}: {a:?}");
            assert_ne!(b.backend().velocity, [0; 3]);
            let [a, s] = send(&mut b, 2, mv(d), seq + 1);
            assert!(
                matches!(
                    a,
                    Some(Reply::Nack {
                        reason: NackReason::LimitReached,
                        ..
                    })
                ),
                "{d:?}: {a:?}"
            );
            assert_eq!(b.backend().velocity, [0; 3], "{d:?}: a refused move holds");
            let Some(Reply::Status(s)) = s else { panic!() };
            assert_eq!(s.limits_reached, flag, "{d:?}");
        }
        assert_eq!(b.stats.refused, 6);
    }

    #[test]
    fn the_holders_own_faults_pass_and_only_those() {
        let mut b = bridge();
        send(&mut b, 0, Command::SetLimit(range()), 1);
        let s = status_of(send(&mut b, 1, Command::StatusRequest, 2));
        assert_eq!(s.faults, RobotFaults::empty());
        // A backend reporting link-level bits of its own does not set them: the bridge owns
        // WATCHDOG, NO_LIMITS and LINK.
        b.backend_mut().faults = RobotFaults::DRIVE | RobotFaults::WATCHDOG | RobotFaults::LINK;
        let s = status_of(send(&mut b, 2, Command::StatusRequest, 3));
        assert_eq!(s.faults, RobotFaults::DRIVE);
        b.backend_mut().faults = RobotFaults::ESTOP | RobotFaults::JOINT_LIMIT;
        let s = status_of(send(&mut b, 3, Command::StatusRequest, 4));
        assert_eq!(s.faults, RobotFaults::ESTOP | RobotFaults::JOINT_LIMIT);
    }

    #[test]
    fn a_holder_moving_by_itself_is_stopped_on_silence_too() {
        let mut b = bridge();
        send(&mut b, 0, Command::SetLimit(range()), 1);
        send(&mut b, 0, Command::Heartbeat, 2);
        // Not commanded, but moving (still braking, or drifting).
        b.backend_mut().velocity = [0, 5, 0];
        b.tick(79_000);
        assert_eq!(b.backend().stops, 0);
        b.tick(80_000);
        assert_eq!(b.backend().stops, 1);
        // Once per silence.
        b.tick(90_000);
        assert_eq!(b.backend().stops, 1);
    }

    #[test]
    fn silence_stops_the_holder_and_reports_watchdog() {
        let mut b = bridge();
        send(&mut b, 0, Command::SetLimit(range()), 1);
        send(
            &mut b,
            0,
            Command::Move {
                direction: Left,
                speed: 100,
            },
            2,
        );
        b.tick(79_000);
        assert_eq!(b.backend().stops, 0);
        b.tick(80_000);
        assert_eq!(b.backend().stops, 1);
        let [s, _] = send(&mut b, 90_000, Command::StatusRequest, 3);
        let Some(Reply::Status(s)) = s else { panic!() };
        assert!(s.faults.contains(RobotFaults::WATCHDOG) && !s.moving);
        // STOP clears it.
        let [_, s] = send(&mut b, 91_000, Command::Stop, 4);
        let Some(Reply::Status(s)) = s else { panic!() };
        assert!(!s.faults.contains(RobotFaults::WATCHDOG));
    }

    #[test]
    fn garbage_is_counted_reported_once_and_survived() {
        let mut b = bridge();
        let mut answered = 0;
        b.receive(0, &[0x55; 40], &mut |_| answered += 1);
        b.receive(0, &[0x00, 0x13, 0x37, 0x00], &mut |_| answered += 1);
        assert_eq!(answered, 0);
        assert!(b.stats.decode_errors > 0);
        let [_, s] = send(&mut b, 1, Command::Heartbeat, 1);
        let Some(Reply::Status(s)) = s else { panic!() };
        assert!(s.faults.contains(RobotFaults::LINK));
        let [_, s] = send(&mut b, 2, Command::Heartbeat, 2);
        let Some(Reply::Status(s)) = s else { panic!() };
        assert!(!s.faults.contains(RobotFaults::LINK));
    }
}
