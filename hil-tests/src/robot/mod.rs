//! The AESOP-class robot emulator: an endoscope holder pivoting about a remote centre of motion
//! (RCM) at the trocar, with three joints: pan (yaw about the RCM, + = the camera looks right),
//! tilt (pitch, + = looks up) and insertion (distance from the RCM to the camera tip along the
//! scope axis, + = deeper).
//!
//! It speaks the robot link of the wire protocol: it decodes commands from a byte stream,
//! answers every accepted command with ACK + STATUS, a refused one with NACK + STATUS and a
//! STATUS_REQUEST with STATUS, after a configurable latency. Physics is stepped in virtual time
//! (1 ms steps in the scenario runner) and is fully deterministic.
//!
//! Motion model (per joint): a MOVE sets the commanded velocity of its joint to
//! `speed / 1000 * max_speed` (sign from the direction) and zero for the other joints; the
//! velocity follows the command under the acceleration limit. HEARTBEAT means "hold still":
//! the commanded velocity becomes zero (normal deceleration). STOP_MANIPULATION stops with the
//! stop deceleration. The movable range (SET_LIMIT intersected with the joint limits) is never
//! left: the velocity toward an end is capped by the braking envelope `sqrt(2 a d)` and the
//! position is clamped at the end; a MOVE into a reached end is refused (NACK LimitReached).
//! Before SET_LIMIT every MOVE is refused (NACK NoLimits, fault bit NO_LIMITS).
//! Watchdog (unless turned off with `watchdog: false`, so that the controller's own reactions
//! are measured): the robot stands still at most `watchdog_us` (100 ms) after the last command
//! frame: once `silence + braking time >= watchdog_us` it brakes with the stop deceleration and
//! raises WATCHDOG, reported until it receives STOP or SET_LIMIT.
//!
//! Injected faults (the scenario runner drives them): extra fault bits reported while the robot
//! keeps obeying commands, and an uncommanded drift: a joint that has stood for
//! [`DRIFT_IDLE_US`] starts moving by itself at [`DRIFT_SPEED`] until a STOP arrives or the
//! drift window closes.

use std::collections::VecDeque;

use autoscope_protocol::robot::{
    Command, Direction, LimitFlags, Limits, NackReason, Reply, RobotFaults, Status,
};
use autoscope_protocol::{
    CONTROL_LINK_ENCODED_LEN, FeedResult, FrameDecoder, MAX_WIRE_LEN, Message, MessageType,
    ParseError, encode,
};

mod axes;
mod backend;
pub use axes::*;

/// Joint indices.
pub const PAN: usize = 0;
/// Tilt joint index.
pub const TILT: usize = 1;
/// Insertion joint index.
pub const INSERTION: usize = 2;

/// A deliberate break of one of the robot's obligations (docs/protocol.md), so that the
/// conformance tester can be shown to catch each one.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum RobotDefect {
    /// A robot that keeps every obligation.
    #[default]
    None,
    /// Never answers HEARTBEAT (the mistake of reading "the robot ACKs STOP" as "only STOP").
    NoHeartbeatAnswer,
    /// Names its own frame counter instead of the answered frame's sequence number in every
    /// ACK and NACK.
    WrongAckSeq,
    /// No self-stop: keeps moving when the command stream goes silent.
    NoSelfStop,
}

/// Physical parameters of the emulated robot. Angles in degrees, insertion in millimetres.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotConfig {
    /// Maximum joint speed (speed 1000): deg/s, deg/s, mm/s.
    pub max_speed: [f64; 3],
    /// Acceleration limit of normal motion: deg/s^2, deg/s^2, mm/s^2.
    pub accel: [f64; 3],
    /// Deceleration of STOP_MANIPULATION and of the watchdog.
    pub stop_decel: [f64; 3],
    /// Hardware joint range (protocol units: millidegrees, micrometres).
    pub joint_limits: Limits,
    /// The robot stands still at most this long after the last command frame.
    pub watchdog_us: u64,
    /// Whether that watchdog runs.
    pub watchdog: bool,
    /// Processing latency from a received command to its reply.
    pub reply_latency_us: u64,
    /// Initial pose: pan deg, tilt deg, insertion mm.
    pub initial: [f64; 3],
    /// A deliberately broken obligation (none by default).
    pub defect: RobotDefect,
}

impl Default for RobotConfig {
    fn default() -> Self {
        Self {
            max_speed: [20.0, 20.0, 30.0],
            accel: [80.0, 80.0, 120.0],
            stop_decel: [1500.0, 1500.0, 2000.0],
            joint_limits: Limits {
                pan_mdeg: (-60_000, 60_000),
                tilt_mdeg: (-50_000, 50_000),
                insertion_um: (20_000, 200_000),
            },
            watchdog_us: 100_000,
            watchdog: true,
            reply_latency_us: 2_000,
            initial: [0.0, 0.0, 70.0],
            defect: RobotDefect::None,
        }
    }
}

/// One command frame the robot received, for the runner's metrics.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Received {
    /// Virtual time of receipt, microseconds.
    pub t_us: u64,
    /// The command.
    pub command: Command,
    /// Whether it was accepted (ACK) or refused (NACK).
    pub accepted: bool,
}

/// The emulated robot.
pub struct RobotEmulator {
    cfg: RobotConfig,
    pos: [f64; 3],
    vel: [f64; 3],
    cmd_vel: [f64; 3],
    stopping: bool,
    limits: Option<Limits>,
    range: [(f64, f64); 3],
    decoder: FrameDecoder<CONTROL_LINK_ENCODED_LEN>,
    tx_seq: u16,
    last_frame_us: Option<u64>,
    faults: RobotFaults,
    outbox: VecDeque<(u64, Vec<u8>)>,
    log: Vec<Received>,
    decode_errors: u32,
    injected: RobotFaults,
    axis_idle_since: [Option<u64>; 3],
    drift_until: Option<u64>,
    drift: Option<(usize, f64)>,
    drift_started_us: Option<u64>,
}

/// A joint must have stood this long before an injected drift picks it, us.
pub const DRIFT_IDLE_US: u64 = 500_000;
/// Speed of an injected drift: deg/s (pan, tilt) or mm/s (insertion).
pub const DRIFT_SPEED: f64 = 8.0;

/// Half a protocol unit (0.5 millidegree / 0.5 micrometre): an end closer than this is reached.
const AT_END: f64 = 0.5e-3;

impl RobotEmulator {
    /// A robot at its initial pose, without limits, standing still.
    pub fn new(cfg: RobotConfig) -> Self {
        let range = range_of(&cfg.joint_limits);
        let mut pos = cfg.initial;
        for (p, (lo, hi)) in pos.iter_mut().zip(range) {
            *p = p.clamp(lo, hi);
        }
        Self {
            cfg,
            pos,
            vel: [0.0; 3],
            cmd_vel: [0.0; 3],
            stopping: false,
            limits: None,
            range,
            decoder: FrameDecoder::new(),
            tx_seq: 0,
            last_frame_us: None,
            faults: RobotFaults::NO_LIMITS,
            outbox: VecDeque::new(),
            log: Vec::new(),
            decode_errors: 0,
            injected: RobotFaults::empty(),
            axis_idle_since: [Some(0); 3],
            drift_until: None,
            drift: None,
            drift_started_us: None,
        }
    }

    /// Fault bits reported on top of the robot's own (the robot keeps obeying commands).
    pub fn set_injected_faults(&mut self, faults: RobotFaults) {
        self.injected = faults;
    }

    /// Opens a drift window until `until_us`: the first joint that has stood for
    /// [`DRIFT_IDLE_US`] drifts by itself until STOP or the window's end. Returns nothing;
    /// [`RobotEmulator::drift_started_us`] tells when the drift began.
    pub fn allow_drift_until(&mut self, until_us: u64) {
        if self.drift_until.is_none() && self.drift_started_us.is_none() {
            self.drift_until = Some(until_us);
        }
    }

    /// When the injected drift began, if it did.
    pub fn drift_started_us(&self) -> Option<u64> {
        self.drift_started_us
    }

    /// Whether a drift is under way.
    pub fn drifting(&self) -> bool {
        self.drift.is_some()
    }

    /// The configuration.
    pub fn config(&self) -> &RobotConfig {
        &self.cfg
    }

    /// Pose: pan deg, tilt deg, insertion mm.
    pub fn pose(&self) -> [f64; 3] {
        self.pos
    }

    /// Joint velocities: deg/s, deg/s, mm/s.
    pub fn velocity(&self) -> [f64; 3] {
        self.vel
    }

    /// Whether every joint stands still.
    pub fn is_still(&self) -> bool {
        self.vel.iter().all(|v| *v == 0.0) && self.drift.is_none()
    }

    /// The range set by SET_LIMIT as received (before intersecting with the joint limits).
    pub fn limits(&self) -> Option<Limits> {
        self.limits
    }

    /// Active faults.
    pub fn faults(&self) -> RobotFaults {
        self.faults
    }

    /// Frames rejected by the decoder (corrupted bytes) so far.
    pub fn decode_errors(&self) -> u32 {
        self.decode_errors
    }

    /// Which ends of the movable range are reached.
    pub fn limit_flags(&self) -> LimitFlags {
        let mut f = LimitFlags::empty();
        if self.limits.is_none() {
            return f;
        }
        let ends = [
            (LimitFlags::PAN_MIN, LimitFlags::PAN_MAX),
            (LimitFlags::TILT_MIN, LimitFlags::TILT_MAX),
            (LimitFlags::INSERTION_MIN, LimitFlags::INSERTION_MAX),
        ];
        for ((&(lo, hi), &pos), (at_lo, at_hi)) in self.range.iter().zip(&self.pos).zip(ends) {
            if pos <= lo + AT_END {
                f |= at_lo;
            }
            if pos >= hi - AT_END {
                f |= at_hi;
            }
        }
        f
    }

    /// The STATUS the robot would report now.
    pub fn status(&self) -> Status {
        let mut faults = self.faults | self.injected;
        let j = range_of(&self.cfg.joint_limits);
        if (0..3).any(|i| self.pos[i] <= j[i].0 + AT_END || self.pos[i] >= j[i].1 - AT_END) {
            faults |= RobotFaults::JOINT_LIMIT;
        }
        Status {
            pan_mdeg: (self.pos[PAN] * 1e3).round() as i32,
            tilt_mdeg: (self.pos[TILT] * 1e3).round() as i32,
            insertion_um: (self.pos[INSERTION] * 1e3).round() as i32,
            moving: !self.is_still(),
            limits_reached: self.limit_flags(),
            faults,
        }
    }

    /// Takes the log of received command frames.
    pub fn take_log(&mut self) -> Vec<Received> {
        std::mem::take(&mut self.log)
    }

    fn queue(&mut self, now_us: u64, msg: Message<'_>) {
        let mut buf = [0u8; MAX_WIRE_LEN];
        if let Ok(n) = encode(&msg, self.tx_seq, &mut buf) {
            self.tx_seq = self.tx_seq.wrapping_add(1);
            self.outbox
                .push_back((now_us + self.cfg.reply_latency_us, buf[..n].to_vec()));
        }
    }

    fn reply(&mut self, now_us: u64, r: Option<Reply>) {
        // The defect's ACK and NACK name the robot's own frame counter.
        let own = self.tx_seq;
        let r = r.map(|r| match (self.cfg.defect, r) {
            (RobotDefect::WrongAckSeq, Reply::Ack { acked, .. }) => Reply::Ack { seq: own, acked },
            (RobotDefect::WrongAckSeq, Reply::Nack { acked, reason, .. }) => Reply::Nack {
                seq: own,
                acked,
                reason,
            },
            (_, r) => r,
        });
        if let Some(r) = r {
            self.queue(now_us, Message::RobotReply(r));
        }
        let st = self.status();
        self.queue(now_us, Message::RobotReply(Reply::Status(st)));
        // A reported link fault is cleared once it was reported.
        self.faults.remove(RobotFaults::LINK);
    }

    /// Feeds bytes received at `now_us` from the controller; handles every complete frame.
    pub fn receive(&mut self, now_us: u64, mut bytes: &[u8]) {
        loop {
            // Decode one step; copy what we need out of the decoder before handling it.
            let (parsed, rest) = match self.decoder.feed(bytes) {
                FeedResult::Consumed => break,
                FeedResult::Frame { frame, remaining } => {
                    let seq = frame.seq;
                    let t = frame.msg_type;
                    (
                        Some((
                            seq,
                            t,
                            Message::parse(&frame).map(|m| match m {
                                Message::RobotCommand(c) => Ok(c),
                                _ => Err(()),
                            }),
                        )),
                        remaining,
                    )
                }
                FeedResult::Error { remaining, .. } => {
                    self.decode_errors += 1;
                    self.faults |= RobotFaults::LINK;
                    (None, remaining)
                }
            };
            bytes = rest;
            if let Some((seq, t, res)) = parsed {
                self.last_frame_us = Some(now_us);
                self.handle(now_us, seq, t, res);
            }
        }
    }

    fn handle(
        &mut self,
        now_us: u64,
        seq: u16,
        t: MessageType,
        res: Result<Result<Command, ()>, ParseError>,
    ) {
        let nack = |reason| Reply::Nack {
            seq,
            acked: t,
            reason,
        };
        let cmd = match res {
            Ok(Ok(c)) => c,
            Ok(Err(())) => return self.reply(now_us, Some(nack(NackReason::Unsupported))),
            Err(_) => return self.reply(now_us, Some(nack(NackReason::InvalidParameter))),
        };
        let accepted = match cmd {
            Command::Move { direction, speed } => {
                if self.limits.is_none() {
                    self.hold();
                    Some(NackReason::NoLimits)
                } else if self.limit_flags().contains(direction.limit_flag()) {
                    self.hold();
                    Some(NackReason::LimitReached)
                } else {
                    self.drive(direction, speed);
                    None
                }
            }
            Command::Stop => {
                self.brake();
                // The watchdog stop is taken note of.
                self.faults.remove(RobotFaults::WATCHDOG);
                None
            }
            Command::Heartbeat => {
                self.hold();
                None
            }
            Command::SetLimit(l) => {
                self.set_range(l);
                self.faults
                    .remove(RobotFaults::NO_LIMITS | RobotFaults::WATCHDOG);
                None
            }
            Command::StatusRequest => {
                self.log.push(Received {
                    t_us: now_us,
                    command: cmd,
                    accepted: true,
                });
                return self.reply(now_us, None);
            }
        };
        self.log.push(Received {
            t_us: now_us,
            command: cmd,
            accepted: accepted.is_none(),
        });
        if cmd == Command::Heartbeat && self.cfg.defect == RobotDefect::NoHeartbeatAnswer {
            return;
        }
        let r = match accepted {
            None => Reply::Ack { seq, acked: t },
            Some(reason) => nack(reason),
        };
        self.reply(now_us, Some(r));
    }

    /// Drives the joint of `direction` at `speed` per mille; the others come to rest.
    pub fn drive(&mut self, direction: Direction, speed: u16) {
        let (axis, sign) = axis_of(direction);
        self.cmd_vel = [0.0; 3];
        self.cmd_vel[axis] = sign * f64::from(speed) / 1000.0 * self.cfg.max_speed[axis];
        self.stopping = false;
    }

    /// No motion commanded: every joint comes to rest with the normal deceleration.
    pub fn hold(&mut self) {
        self.cmd_vel = [0.0; 3];
    }

    /// Stops with the stop deceleration; the brakes also hold a drifting joint.
    pub fn brake(&mut self) {
        self.cmd_vel = [0.0; 3];
        self.stopping = true;
        self.drift = None;
    }

    /// Sets the movable range (intersected with the joint limits).
    pub fn set_range(&mut self, l: Limits) {
        let j = self.cfg.joint_limits;
        let eff = Limits {
            pan_mdeg: intersect(l.pan_mdeg, j.pan_mdeg),
            tilt_mdeg: intersect(l.tilt_mdeg, j.tilt_mdeg),
            insertion_um: intersect(l.insertion_um, j.insertion_um),
        };
        self.limits = Some(l);
        self.range = range_of(&eff);
    }

    /// Advances the physics by `dt_us` to `now_us` (the end of the step).
    pub fn step(&mut self, now_us: u64, dt_us: u64) {
        let dt = dt_us as f64 * 1e-6;
        // Watchdog: stand still no later than `watchdog_us` after the last command frame.
        let silence = self
            .last_frame_us
            .map_or(u64::MAX, |t| now_us.saturating_sub(t));
        let braking_us = (0..3)
            .map(|i| self.vel[i].abs() / self.cfg.stop_decel[i])
            .fold(0.0, f64::max)
            * 1e6;
        let wants_motion = self.cmd_vel.iter().any(|v| *v != 0.0);
        if self.cfg.watchdog
            && self.cfg.defect != RobotDefect::NoSelfStop
            && (wants_motion || !self.is_still())
            && silence as f64 + braking_us + dt_us as f64 >= self.cfg.watchdog_us as f64
        {
            if wants_motion || !self.stopping {
                self.faults |= RobotFaults::WATCHDOG;
            }
            self.cmd_vel = [0.0; 3];
            self.stopping = true;
        }
        for i in 0..3 {
            let (lo, hi) = self.range[i];
            let a_brake = self.cfg.accel[i];
            let p = self.pos[i];
            let vmax_pos = if p < hi {
                (2.0 * a_brake * (hi - p)).sqrt()
            } else {
                0.0
            };
            let vmax_neg = if p > lo {
                (2.0 * a_brake * (p - lo)).sqrt()
            } else {
                0.0
            };
            let target = self.cmd_vel[i].clamp(-vmax_neg, vmax_pos);
            let a = if self.stopping {
                self.cfg.stop_decel[i]
            } else {
                self.cfg.accel[i]
            };
            let dv = (target - self.vel[i]).clamp(-a * dt, a * dt);
            let mut v = (self.vel[i] + dv).clamp(-vmax_neg, vmax_pos);
            let mut np = p + v * dt;
            if p <= hi && np > hi {
                np = hi;
                v = 0.0;
            }
            if p >= lo && np < lo {
                np = lo;
                v = 0.0;
            }
            self.pos[i] = np;
            self.vel[i] = v;
        }
        if self.stopping && self.is_still() {
            self.stopping = false;
        }
        self.step_drift(now_us, dt);
    }

    fn step_drift(&mut self, now_us: u64, dt: f64) {
        for i in 0..3 {
            let idle = self.cmd_vel[i] == 0.0 && self.vel[i] == 0.0;
            if !idle {
                self.axis_idle_since[i] = None;
            } else if self.axis_idle_since[i].is_none() {
                self.axis_idle_since[i] = Some(now_us);
            }
        }
        if let Some(until) = self.drift_until {
            if now_us >= until {
                self.drift_until = None;
                self.drift = None;
            } else if self.drift.is_none() && self.drift_started_us.is_none() {
                // The joint idle longest, if it has stood long enough; toward its range's
                // middle so that the drift is not stopped by an end.
                let pick = (0..3)
                    .filter_map(|i| self.axis_idle_since[i].map(|t| (t, i)))
                    .min()
                    .filter(|(t, _)| now_us.saturating_sub(*t) >= DRIFT_IDLE_US);
                if let Some((_, i)) = pick {
                    let (lo, hi) = self.range[i];
                    let sign = if self.pos[i] < 0.5 * (lo + hi) {
                        1.0
                    } else {
                        -1.0
                    };
                    self.drift = Some((i, sign));
                    self.drift_started_us = Some(now_us);
                }
            }
        }
        if let Some((i, sign)) = self.drift {
            let (lo, hi) = self.range[i];
            self.pos[i] = (self.pos[i] + sign * DRIFT_SPEED * dt).clamp(lo, hi);
        }
    }

    /// Appends the reply bytes due by `now_us` to `out`.
    pub fn poll_tx(&mut self, now_us: u64, out: &mut Vec<u8>) {
        while let Some((t, _)) = self.outbox.front() {
            if *t > now_us {
                break;
            }
            if let Some((_, b)) = self.outbox.pop_front() {
                out.extend_from_slice(&b);
            }
        }
    }
}

#[cfg(test)]
mod tests;
