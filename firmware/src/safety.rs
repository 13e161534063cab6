//! The safety supervisor: the only code that can emit a robot motion command.
//!
//! It owns the arm/disarm state, the watchdogs (frame age, robot reply age, console
//! liveness, clock), the tracking-loss policy, the SET_LIMIT envelope, the uncommanded-motion
//! check and the emergency stop. Each cycle it emits exactly one robot frame, so the robot always
//! hears from the controller ("proof of life"): the current move while moving, STOP while a
//! stop is not yet acknowledged, SET_LIMIT while the range is not yet acknowledged, and
//! HEARTBEAT otherwise.
//!
//! It runs in two stages. [`Supervisor::poll`] takes console commands and robot replies as they
//! arrive (the runtime polls its links between cycles) and evaluates every stop condition that
//! needs no image: e-stop, disarm, robot silence, robot faults, uncommanded motion, a STOP never
//! acknowledged, the clock stepping back, a silent console. When the robot's last command was a
//! move and motion is no longer allowed, `poll` returns a STOP to send at once, without
//! waiting for the vision stages. [`Supervisor::step`] is the per-frame decision: it polls the
//! inputs it is given, then applies the frame checks and the tracking-loss policy and checks
//! the requested move.
//!
//! | state | entered when | robot frame |
//! |---|---|---|
//! | Disarmed | start, DISARM | STOP until acked, then HEARTBEAT |
//! | ArmedIdle | ARM (clears latched faults and e-stop) | SET_LIMIT until acked, then HEARTBEAT |
//! | Tracking | N consecutive consistent, fresh frames | the selected move, checked; else STOP |
//! | Holding | track lost or inconsistent, frame stale, maximum move time, console silent | STOP until acked, then HEARTBEAT; N fresh consistent frames to resume |
//! | Fault | robot silent, robot fault, pose outside limits, SET_LIMIT or STOP not acked, uncommanded motion, clock backwards | STOP until acked, then HEARTBEAT; latched until ARM |
//! | EmergencyStopped | EMERGENCY_STOP | STOP until acked, then HEARTBEAT; latched until ARM (DISARM does not clear it) |
//!
//! A move is sent only in Tracking, with a valid tip this cycle, a fresh frame, a fresh robot
//! reply, not toward a limit the robot reports reached (or NACKed as reached), at no more
//! than the configured maximum speed, and not longer than the maximum continuous move time.

use autoscope_protocol::console::{ControllerFaults, Event, EventCode, SupervisorState};
use autoscope_protocol::decision::Verdict;
use autoscope_protocol::robot::{
    Command, Direction, LimitFlags, Limits, NackReason, Reply, RobotFaults, Status,
};
use autoscope_protocol::{EncodeError, Message, MessageType, console::ConsoleCommand, encode};

use crate::control::{Decision, RangeError, check_range};

/// Capacity of the events one cycle can report (polls between cycles included).
pub const MAX_EVENTS: usize = 16;

/// What the supervisor does when the console falls silent while armed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ConsoleLossPolicy {
    /// Stop and hold until the console is heard again (then N consistent frames).
    Hold,
    /// Keep going (for set-ups whose e-stop does not depend on the console).
    Continue,
}

/// Parameters of the supervisor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SafetyConfig {
    /// The frame period, us (5 ms..=200 ms).
    pub frame_period_us: u64,
    /// A frame older than this many periods stops the robot (1..=10; default 2).
    pub max_frame_age_periods: u32,
    /// No robot reply for this long: STOP and fault, us (10 ms..=1 s; default 100 ms). The
    /// check is predictive: it trips when the reply age would pass the timeout before the next
    /// check (see [`PollInputs::horizon_us`]), so STOP goes out no later than the timeout.
    pub robot_reply_timeout_us: u64,
    /// Consecutive consistent frames before tracking (re)starts (1..=60).
    pub resume_frames: u32,
    /// Longest motion episode before a forced hold, us (100 ms..=30 s). An episode spans
    /// direction changes and pauses shorter than `move_rest_us`.
    pub max_move_us: u64,
    /// A motion episode ends when no move was sent for this long, us (100 ms..=10 s).
    pub move_rest_us: u64,
    /// SET_LIMIT must be acknowledged within this time after arming, us (10 ms..=5 s).
    pub limit_ack_timeout_us: u64,
    /// STOP must be acknowledged within this time, us (10 ms..=5 s; default 500 ms).
    pub stop_ack_timeout_us: u64,
    /// The movable range sent with SET_LIMIT.
    pub limits: Limits,
    /// Tolerance on pan/tilt (millidegrees) and insertion (micrometres) when the robot's
    /// pose is re-checked against the limits (0..=10000).
    pub limit_tolerance: i32,
    /// Highest move speed the supervisor lets out, per mille (1..=1000).
    pub max_speed: u16,
    /// No console frame for this long while armed: the console-loss policy applies, us
    /// (100 ms..=60 s; default 2 s).
    pub console_timeout_us: u64,
    /// What a silent console does.
    pub console_loss: ConsoleLossPolicy,
    /// A joint not commanded for this long must stand still, us (50 ms..=5 s; default 400 ms,
    /// longer than the holder needs to brake from full speed).
    pub settle_us: u64,
    /// How far a joint that should stand may drift before it is a fault: millidegrees or
    /// micrometres (10..=10000; default 200).
    pub drift_tolerance: i32,
}

impl Default for SafetyConfig {
    fn default() -> Self {
        Self {
            frame_period_us: 33_333,
            max_frame_age_periods: 2,
            robot_reply_timeout_us: 100_000,
            resume_frames: 5,
            max_move_us: 4_000_000,
            move_rest_us: 500_000,
            limit_ack_timeout_us: 500_000,
            stop_ack_timeout_us: 500_000,
            limits: Limits {
                pan_mdeg: (-40_000, 40_000),
                tilt_mdeg: (-30_000, 30_000),
                insertion_um: (30_000, 150_000),
            },
            limit_tolerance: 500,
            max_speed: 1000,
            console_timeout_us: 2_000_000,
            console_loss: ConsoleLossPolicy::Hold,
            settle_us: 400_000,
            drift_tolerance: 200,
        }
    }
}

impl SafetyConfig {
    /// Checks every field against its documented range.
    pub fn validate(&self) -> Result<(), RangeError> {
        let us = |key, v: u64, lo, hi| check_range(key, v as f64, lo, hi);
        us("safety.frame_period_us", self.frame_period_us, 5e3, 2e5)?;
        check_range(
            "safety.max_frame_age_periods",
            self.max_frame_age_periods.into(),
            1.0,
            10.0,
        )?;
        us(
            "safety.robot_reply_timeout_us",
            self.robot_reply_timeout_us,
            1e4,
            1e6,
        )?;
        check_range("safety.resume_frames", self.resume_frames.into(), 1.0, 60.0)?;
        us("safety.max_move_us", self.max_move_us, 1e5, 3e7)?;
        us("safety.move_rest_us", self.move_rest_us, 1e5, 1e7)?;
        us(
            "safety.limit_ack_timeout_us",
            self.limit_ack_timeout_us,
            1e4,
            5e6,
        )?;
        us(
            "safety.stop_ack_timeout_us",
            self.stop_ack_timeout_us,
            1e4,
            5e6,
        )?;
        check_range(
            "safety.limit_tolerance",
            self.limit_tolerance.into(),
            0.0,
            1e4,
        )?;
        check_range("safety.max_speed", self.max_speed.into(), 1.0, 1000.0)?;
        us(
            "safety.console_timeout_us",
            self.console_timeout_us,
            1e5,
            6e7,
        )?;
        us("safety.settle_us", self.settle_us, 5e4, 5e6)?;
        check_range(
            "safety.drift_tolerance",
            self.drift_tolerance.into(),
            10.0,
            1e4,
        )?;
        let l = &self.limits;
        for (key, (lo, hi)) in [
            ("safety.limits.pan_mdeg", l.pan_mdeg),
            ("safety.limits.tilt_mdeg", l.tilt_mdeg),
            ("safety.limits.insertion_um", l.insertion_um),
        ] {
            if lo > hi {
                return Err(RangeError {
                    key,
                    value: f64::from(lo),
                    min: f64::from(i32::MIN),
                    max: f64::from(hi),
                });
            }
        }
        Ok(())
    }
}

/// A robot frame the supervisor decided: the only kind of robot command the rest of the
/// firmware can send. It can be built only inside this module, so every byte that reaches the
/// robot passed the supervisor.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SupervisedCommand {
    command: Command,
    seq: u16,
}

impl SupervisedCommand {
    /// The command.
    pub fn command(&self) -> Command {
        self.command
    }

    /// Its sequence number.
    pub fn seq(&self) -> u16 {
        self.seq
    }

    /// Encodes the frame into `buf`. If it cannot be encoded, a STOP with the same sequence
    /// number is written instead (a robot that hears nothing stops only by its own watchdog);
    /// `Err` only if not even a STOP fits `buf`.
    pub fn encode_or_stop(&self, buf: &mut [u8]) -> Result<usize, EncodeError> {
        encode(&Message::RobotCommand(self.command), self.seq, buf)
            .or_else(|_| encode(&Message::RobotCommand(Command::Stop), self.seq, buf))
    }
}

/// What arrived since the last poll.
#[derive(Debug, Clone, Copy, Default)]
pub struct PollInputs<'a> {
    /// Controller time, us.
    pub now_us: u64,
    /// Console commands received since the last poll.
    pub console: &'a [ConsoleCommand],
    /// Robot replies received since the last poll, oldest first (stamped with `now_us`: poll
    /// as they arrive).
    pub robot: &'a [Reply],
    /// Longest time until the supervisor is polled again, us: timeouts trip when they would
    /// expire before then, so that a stop is never late by the caller's schedule.
    pub horizon_us: u64,
}

/// What the rest of the cycle tells the supervisor.
#[derive(Debug, Clone, Copy)]
pub struct SupervisorInputs<'a> {
    /// Console commands, robot replies and the check horizon (polled first).
    pub poll: PollInputs<'a>,
    /// Age of the newest frame, us (`None`: no frame yet).
    pub frame_age_us: Option<u64>,
    /// A new frame was processed this cycle.
    pub new_frame: bool,
    /// The tip of interest was measured this cycle.
    pub tip_valid: bool,
    /// The tip is consistent with the previous frame (same instrument, plausible motion in
    /// image and depth).
    pub tip_consistent: bool,
    /// What command selection asks for.
    pub request: Decision,
}

/// What the supervisor decided.
#[derive(Debug, Clone)]
pub struct SupervisorOutput {
    /// The one robot frame of this cycle.
    pub robot: SupervisedCommand,
    /// The state after this cycle.
    pub state: SupervisorState,
    /// Events since the last cycle (polls included), oldest first.
    pub events: heapless::Vec<Event, MAX_EVENTS>,
    /// The move was refused or cut short: command selection must forget its move.
    pub halted: bool,
    /// The robot's newest status is older than the reply timeout (or missing).
    pub robot_stale: bool,
    /// The frame is older than allowed.
    pub frame_stale: bool,
    /// A limit is reported reached.
    pub limit_reached: bool,
    /// The check that decided `robot` (the cycle's decision record).
    pub verdict: Verdict,
}

/// Axis of the holder a direction moves: 0 pan, 1 tilt, 2 insertion.
fn axis(d: Direction) -> usize {
    match d {
        Direction::Left | Direction::Right => 0,
        Direction::Up | Direction::Down => 1,
        Direction::Forward | Direction::Back => 2,
    }
}

/// Robot frames remembered for ACK matching: more than a reply timeout's worth of cycles and
/// polls at the shortest frame period.
pub const SENT_HISTORY: usize = 64;

fn ms(us: u64) -> i32 {
    (us / 1000).min(i32::MAX as u64) as i32
}

/// A run of moves without a rest of `move_rest_us`.
#[derive(Debug, Clone, Copy)]
struct MotionEpisode {
    since_us: u64,
    last_move_us: u64,
}

/// How the robot's replies came since start (reported on the console, never acted on: the
/// stop conditions use the ages and the ACKs themselves).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ReplyCounters {
    /// ACKs that matched a frame sent.
    pub acks: u32,
    /// NACKs.
    pub nacks: u32,
    /// Reply timeouts while armed.
    pub timeouts: u32,
    /// From issuing a frame to its ACK, us, for the last matched ACK.
    pub last_ack_latency_us: Option<u64>,
    /// The longest such time.
    pub max_ack_latency_us: u64,
}

/// The supervisor.
#[derive(Debug, Clone)]
pub struct Supervisor {
    config: SafetyConfig,
    state: SupervisorState,
    faults: ControllerFaults,
    next_seq: u16,
    /// A stop episode in progress: the sequence number of its first STOP.
    stop_pending: Option<u16>,
    /// When the pending stop's acknowledgement timer started (set at the first poll).
    stop_since_us: Option<u64>,
    /// SET_LIMIT sent at this seq, waiting for its ACK since `limit_sent_us`.
    limit_pending: Option<(u16, u64)>,
    limits_acked: bool,
    last_reply_us: Option<u64>,
    /// When the robot's last STATUS arrived: moves need a pose younger than the reply timeout.
    last_status_us: Option<u64>,
    /// The type of each of the last [`SENT_HISTORY`] robot frames, by `seq % SENT_HISTORY`: an
    /// ACK counts only if it names the sequence number and type of a frame that was sent.
    sent_types: [u8; SENT_HISTORY],
    /// When each of those frames was issued, us: an ACK's latency is measured from it.
    sent_us: [u64; SENT_HISTORY],
    /// How the robot's replies came, for the console's robot panel.
    replies: ReplyCounters,
    armed_at_us: u64,
    status: Option<Status>,
    nacked_limits: LimitFlags,
    consistent: u32,
    motion: Option<MotionEpisode>,
    /// The robot's last command from us was a move: it may be moving.
    last_sent_motion: bool,
    /// When each axis was last commanded to move.
    axis_moved_us: [Option<u64>; 3],
    /// The pose of each axis once it had to stand (cleared when it is commanded).
    axis_hold_pose: [Option<i32>; 3],
    started_us: Option<u64>,
    last_now_us: Option<u64>,
    last_console_us: Option<u64>,
    console_lost: bool,
    /// A stop episode began since the last robot frame went out.
    stop_began: bool,
    /// A NACK "limit reached" arrived and its STATUS is still to come.
    nack_just_received: bool,
    /// Events of polls since the last cycle, and of the cycle being built.
    events: heapless::Vec<Event, MAX_EVENTS>,
    events_dropped: u32,
    acks_unmatched: u32,
}

impl Supervisor {
    /// A disarmed supervisor. The configuration should be validated first.
    pub fn new(config: SafetyConfig) -> Self {
        Self {
            config,
            state: SupervisorState::Disarmed,
            faults: ControllerFaults::empty(),
            next_seq: 0,
            // The robot may still be moving from an earlier session: stop it first.
            stop_pending: Some(0),
            stop_since_us: None,
            limit_pending: None,
            limits_acked: false,
            last_reply_us: None,
            last_status_us: None,
            sent_types: [0; SENT_HISTORY],
            sent_us: [0; SENT_HISTORY],
            replies: ReplyCounters::default(),
            armed_at_us: 0,
            status: None,
            nacked_limits: LimitFlags::empty(),
            consistent: 0,
            motion: None,
            last_sent_motion: false,
            axis_moved_us: [None; 3],
            axis_hold_pose: [None; 3],
            started_us: None,
            last_now_us: None,
            last_console_us: None,
            console_lost: false,
            stop_began: false,
            nack_just_received: false,
            events: heapless::Vec::new(),
            events_dropped: 0,
            acks_unmatched: 0,
        }
    }

    /// The current state.
    pub fn state(&self) -> SupervisorState {
        self.state
    }

    /// Latched faults.
    pub fn faults(&self) -> ControllerFaults {
        self.faults
    }

    /// The configuration in use.
    pub fn config(&self) -> &SafetyConfig {
        &self.config
    }

    /// Replaces the configuration; only while disarmed (returns false otherwise).
    pub fn set_config(&mut self, config: SafetyConfig) -> bool {
        if self.state != SupervisorState::Disarmed {
            return false;
        }
        self.config = config;
        true
    }

    /// The robot's newest status.
    pub fn robot_status(&self) -> Option<&Status> {
        self.status.as_ref()
    }

    /// Events that did not fit a cycle's event list.
    pub fn events_dropped(&self) -> u32 {
        self.events_dropped
    }

    /// ACKs that named a frame never sent, or sent with another type (ignored as ACKs).
    pub fn acks_unmatched(&self) -> u32 {
        self.acks_unmatched
    }

    /// How the robot's replies came since start.
    pub fn reply_counters(&self) -> ReplyCounters {
        self.replies
    }

    /// When the robot's last STATUS arrived, us.
    pub fn last_status_us(&self) -> Option<u64> {
        self.last_status_us
    }

    fn is_armed(&self) -> bool {
        matches!(
            self.state,
            SupervisorState::ArmedIdle | SupervisorState::Tracking | SupervisorState::Holding
        )
    }

    fn event(&mut self, now: u64, code: EventCode, value: i32) {
        let e = Event {
            time_us: now,
            code,
            value,
        };
        if self.events.push(e).is_err() {
            self.events_dropped = self.events_dropped.saturating_add(1);
        }
    }

    fn begin_stop(&mut self, now: u64) {
        if self.stop_pending.is_none() {
            self.stop_pending = Some(self.next_seq);
            self.stop_since_us = Some(now);
            self.stop_began = true;
        }
    }

    fn enter(&mut self, state: SupervisorState, now: u64) {
        if state == self.state {
            return;
        }
        self.state = state;
        match state {
            SupervisorState::Tracking => self.event(now, EventCode::TrackRegained, 0),
            SupervisorState::ArmedIdle => {}
            SupervisorState::Holding => {
                // Resuming always takes N fresh consistent frames counted from here.
                self.consistent = 0;
                self.begin_stop(now);
            }
            _ => self.begin_stop(now),
        }
    }

    /// Latches `fault` (one event when it is new) and stops; an armed supervisor enters Fault.
    fn fault(&mut self, fault: ControllerFaults, code: EventCode, value: i32, now: u64) {
        if !self.faults.contains(fault) {
            self.faults |= fault;
            self.event(now, code, value);
        }
        self.begin_stop(now);
        if self.is_armed() {
            self.enter(SupervisorState::Fault, now);
        }
    }

    fn arm(&mut self, now: u64) {
        if self.is_armed() {
            return;
        }
        self.faults = ControllerFaults::empty();
        self.state = SupervisorState::ArmedIdle;
        self.limits_acked = false;
        self.limit_pending = None;
        self.nacked_limits = LimitFlags::empty();
        self.consistent = 0;
        self.armed_at_us = now;
        self.console_lost = false;
        self.motion = None;
        // A stop still unacknowledged gets a fresh timeout, then faults again.
        if self.stop_pending.is_some() {
            self.stop_since_us = Some(now);
        }
        self.event(now, EventCode::Armed, 0);
    }

    fn handle_console(&mut self, now: u64, console: &[ConsoleCommand]) {
        if console.is_empty() {
            return;
        }
        if self.console_lost {
            self.console_lost = false;
            self.event(now, EventCode::ConsoleRestored, 0);
        }
        self.last_console_us = Some(now);
        // An emergency stop wins over an ARM of the same batch, before or after it.
        let estop = console.contains(&ConsoleCommand::EmergencyStop);
        for cmd in console {
            match cmd {
                ConsoleCommand::EmergencyStop => {
                    if self.state != SupervisorState::EmergencyStopped {
                        self.event(now, EventCode::EmergencyStop, 0);
                    }
                    self.enter(SupervisorState::EmergencyStopped, now);
                    self.begin_stop(now);
                }
                // Only ARM clears a latched emergency stop.
                ConsoleCommand::Disarm if self.state != SupervisorState::EmergencyStopped => {
                    if self.state != SupervisorState::Disarmed {
                        self.event(now, EventCode::Disarmed, 0);
                    }
                    self.enter(SupervisorState::Disarmed, now);
                    self.begin_stop(now);
                }
                ConsoleCommand::Arm if !estop => self.arm(now),
                _ => {}
            }
        }
    }

    /// Whether `seq` is one of the last [`SENT_HISTORY`] frames sent and was of type `t`.
    fn was_sent(&self, seq: u16, t: MessageType) -> bool {
        let back = self.next_seq.wrapping_sub(seq);
        (1..=SENT_HISTORY as u16).contains(&back)
            && self.sent_types[usize::from(seq) % SENT_HISTORY] == t as u8
    }

    fn handle_reply(&mut self, now: u64, reply: &Reply) {
        self.last_reply_us = Some(now);
        match *reply {
            Reply::Ack { seq, acked } if !self.was_sent(seq, acked) => {
                // Names a frame never sent (or of another type): an answer, but no ACK.
                self.acks_unmatched = self.acks_unmatched.saturating_add(1);
            }
            Reply::Ack { seq, acked } => {
                let latency = now.saturating_sub(self.sent_us[usize::from(seq) % SENT_HISTORY]);
                let r = &mut self.replies;
                r.acks = r.acks.saturating_add(1);
                r.last_ack_latency_us = Some(latency);
                r.max_ack_latency_us = r.max_ack_latency_us.max(latency);
                self.handle_ack(now, seq, acked);
            }
            Reply::Nack { acked, reason, .. } => {
                self.replies.nacks = self.replies.nacks.saturating_add(1);
                self.handle_nack(now, acked, reason);
            }
            Reply::Status(s) => {
                self.last_status_us = Some(now);
                self.handle_status(now, s);
            }
        }
    }

    fn handle_ack(&mut self, now: u64, seq: u16, acked: MessageType) {
        match acked {
            MessageType::StopManipulation => {
                // Any STOP of the episode: they all ask for the same thing.
                if let Some(first) = self.stop_pending
                    && seq.wrapping_sub(first) < 0x8000
                {
                    self.stop_pending = None;
                    self.stop_since_us = None;
                    self.event(now, EventCode::StopAcknowledged, 0);
                }
            }
            MessageType::SetLimit => {
                if let Some((sent, _)) = self.limit_pending
                    && seq.wrapping_sub(sent) < 0x8000
                {
                    self.limit_pending = None;
                    self.limits_acked = true;
                }
            }
            _ => {}
        }
    }

    fn handle_nack(&mut self, now: u64, acked: MessageType, reason: NackReason) {
        self.event(now, EventCode::RobotNack, reason as i32);
        if reason == NackReason::LimitReached
            && let Some(d) = Direction::of_move(acked)
        {
            self.nacked_limits |= d.limit_flag();
            // The STATUS that comes with this NACK does not clear it; a later one may.
            self.nack_just_received = true;
            self.event(now, EventCode::LimitReached, d as i32);
        }
        if self.motion.is_some() {
            self.begin_stop(now);
        }
    }

    fn handle_status(&mut self, now: u64, s: Status) {
        // A reached limit is remembered until the robot reports it cleared.
        if !core::mem::take(&mut self.nack_just_received) {
            self.nacked_limits &= s.limits_reached;
        }
        self.status = Some(s);
        self.check_standing(now, &s);
        if !self.is_armed() {
            return;
        }
        // A robot that stopped itself (watchdog) or saw a broken link is not trusted to be
        // following the command stream either.
        let serious = RobotFaults::DRIVE
            | RobotFaults::ESTOP
            | RobotFaults::JOINT_LIMIT
            | RobotFaults::WATCHDOG
            | RobotFaults::LINK;
        if s.faults.intersects(serious) {
            self.fault(
                ControllerFaults::ROBOT_FAULT,
                EventCode::RobotFault,
                i32::from(s.faults.bits()),
                now,
            );
            return;
        }
        if self.limits_acked {
            if s.faults.contains(RobotFaults::NO_LIMITS) {
                // The robot lost its range (e.g. it restarted): stop and send it again.
                self.limits_acked = false;
                self.limit_pending = None;
                self.armed_at_us = now;
                self.enter(SupervisorState::ArmedIdle, now);
                self.begin_stop(now);
                return;
            }
            let tol = self.config.limit_tolerance;
            let l = &self.config.limits;
            let widened = Limits {
                pan_mdeg: (
                    l.pan_mdeg.0.saturating_sub(tol),
                    l.pan_mdeg.1.saturating_add(tol),
                ),
                tilt_mdeg: (
                    l.tilt_mdeg.0.saturating_sub(tol),
                    l.tilt_mdeg.1.saturating_add(tol),
                ),
                insertion_um: (
                    l.insertion_um.0.saturating_sub(tol),
                    l.insertion_um.1.saturating_add(tol),
                ),
            };
            if !widened.contains(s.pan_mdeg, s.tilt_mdeg, s.insertion_um) {
                self.fault(
                    ControllerFaults::LIMIT_MISMATCH,
                    EventCode::LimitMismatch,
                    0,
                    now,
                );
            }
        }
    }

    /// Uncommanded motion: a joint not commanded for `settle_us` must hold its pose within
    /// `drift_tolerance`, and a robot none of whose joints may move must not report motion.
    fn check_standing(&mut self, now: u64, s: &Status) {
        let start = *self.started_us.get_or_insert(now);
        let pose = [s.pan_mdeg, s.tilt_mdeg, s.insertion_um];
        let mut all_held = true;
        let mut drifted = None;
        for (ax, &p) in pose.iter().enumerate() {
            let last = self.axis_moved_us[ax].unwrap_or(start).max(start);
            if now.saturating_sub(last) <= self.config.settle_us {
                self.axis_hold_pose[ax] = None;
                all_held = false;
                continue;
            }
            match self.axis_hold_pose[ax] {
                None => self.axis_hold_pose[ax] = Some(p),
                Some(r)
                    if (i64::from(p) - i64::from(r)).abs()
                        > i64::from(self.config.drift_tolerance) =>
                {
                    drifted = Some(ax as i32);
                }
                Some(_) => {}
            }
        }
        let value = match drifted {
            Some(ax) => ax,
            None if all_held && s.moving => -1,
            None => return,
        };
        self.fault(
            ControllerFaults::UNCOMMANDED_MOTION,
            EventCode::UncommandedMotion,
            value,
            now,
        );
    }

    /// Limits the robot reports reached, or refused a move into.
    pub fn reached_limits(&self) -> LimitFlags {
        self.status
            .map_or(LimitFlags::empty(), |s| s.limits_reached)
            | self.nacked_limits
    }

    /// Numbers the robot frame about to go out and remembers its type.
    fn issue(&mut self, command: Command, now: u64) -> SupervisedCommand {
        let seq = self.next_seq;
        self.next_seq = self.next_seq.wrapping_add(1);
        self.sent_types[usize::from(seq) % SENT_HISTORY] = command.msg_type() as u8;
        self.sent_us[usize::from(seq) % SENT_HISTORY] = now;
        SupervisedCommand { command, seq }
    }

    fn watchdogs(&mut self, now: u64, horizon: u64) {
        let _ = self.started_us.get_or_insert(now);
        if self.stop_pending.is_some() && self.stop_since_us.is_none() {
            self.stop_since_us = Some(now);
        }
        if self.is_armed() {
            let reply_age = self
                .last_reply_us
                .map_or(u64::MAX, |t| now.saturating_sub(t));
            let since_arm = now.saturating_sub(self.armed_at_us);
            let age = reply_age.min(since_arm);
            if age.saturating_add(horizon) > self.config.robot_reply_timeout_us {
                // Once per trip: the fault leaves the armed states this check runs in.
                self.replies.timeouts = self.replies.timeouts.saturating_add(1);
                self.fault(
                    ControllerFaults::ROBOT_TIMEOUT,
                    EventCode::RobotTimeout,
                    ms(age),
                    now,
                );
            }
        }
        if self.state == SupervisorState::ArmedIdle
            && !self.limits_acked
            && let Some((_, sent)) = self.limit_pending
            && now.saturating_sub(sent) > self.config.limit_ack_timeout_us
        {
            self.fault(
                ControllerFaults::LIMIT_NOT_ACKED,
                EventCode::RobotFault,
                0,
                now,
            );
        }
        if self.stop_pending.is_some()
            && let Some(since) = self.stop_since_us
            && now.saturating_sub(since) > self.config.stop_ack_timeout_us
        {
            self.fault(
                ControllerFaults::STOP_NOT_ACKED,
                EventCode::StopNotAcknowledged,
                ms(now.saturating_sub(since)),
                now,
            );
        }
        if self.is_armed()
            && self.config.console_loss == ConsoleLossPolicy::Hold
            && !self.console_lost
        {
            let silence = self
                .last_console_us
                .map_or(u64::MAX, |t| now.saturating_sub(t));
            if silence > self.config.console_timeout_us {
                self.console_lost = true;
                self.event(now, EventCode::ConsoleLost, ms(silence));
                if self.state == SupervisorState::Tracking {
                    self.enter(SupervisorState::Holding, now);
                }
            }
        }
    }

    /// Moves every stored time back by `back` us after the clock stepped back, so that no
    /// age is masked by a saturating subtraction while the clock catches up.
    fn shift_times(&mut self, back: u64) {
        let b = |t: &mut u64| *t = t.saturating_sub(back);
        self.sent_us.iter_mut().for_each(b);
        for t in [
            &mut self.stop_since_us,
            &mut self.last_reply_us,
            &mut self.last_status_us,
            &mut self.started_us,
            &mut self.last_console_us,
        ]
        .into_iter()
        .flatten()
        {
            b(t);
        }
        for t in self.axis_moved_us.iter_mut().flatten() {
            b(t);
        }
        if let Some((_, t)) = self.limit_pending.as_mut() {
            b(t);
        }
        if let Some(m) = self.motion.as_mut() {
            b(&mut m.since_us);
            b(&mut m.last_move_us);
        }
        b(&mut self.armed_at_us);
    }

    /// Takes what arrived since the last poll and evaluates every stop condition that needs
    /// no image. Returns a STOP to send now when a stop began in this poll (every way out of
    /// Tracking begins one); the cycle's own frame follows as usual.
    pub fn poll(&mut self, inp: &PollInputs<'_>) -> Option<SupervisedCommand> {
        self.ingest(inp);
        if self.stop_began {
            self.last_sent_motion = false;
            self.stop_began = false;
            return Some(self.issue(Command::Stop, inp.now_us));
        }
        None
    }

    fn ingest(&mut self, inp: &PollInputs<'_>) {
        let now = inp.now_us;
        if let Some(last) = self.last_now_us
            && now < last
        {
            self.shift_times(last - now);
            self.fault(
                ControllerFaults::CLOCK,
                EventCode::ClockBackwards,
                ms(last - now),
                now,
            );
        }
        self.last_now_us = Some(now);
        self.handle_console(now, inp.console);
        for reply in inp.robot {
            self.handle_reply(now, reply);
        }
        self.watchdogs(now, inp.horizon_us);
    }

    /// One supervisor cycle: polls `inp.poll`, then decides the cycle's robot frame.
    pub fn step(&mut self, inp: &SupervisorInputs<'_>) -> SupervisorOutput {
        let now = inp.poll.now_us;
        // Whatever would make a poll send STOP makes this cycle's own frame a STOP.
        self.ingest(&inp.poll);
        let mut halted = false;

        // A move needs the robot's pose known: a robot that answers without STATUS never gets
        // one (its pose could not be checked against the limits). A STATUS is also a reply, so
        // its age bounds the reply age too.
        let status_age = self
            .last_status_us
            .map_or(u64::MAX, |t| now.saturating_sub(t));
        let robot_stale = status_age > self.config.robot_reply_timeout_us;
        let max_age = self
            .config
            .frame_period_us
            .saturating_mul(u64::from(self.config.max_frame_age_periods));
        let frame_stale = inp.frame_age_us.is_none_or(|a| a > max_age);
        if self
            .motion
            .is_some_and(|m| now.saturating_sub(m.last_move_us) > self.config.move_rest_us)
        {
            self.motion = None;
        }

        // Tracking-loss policy: N consecutive fresh, valid, consistent frames; anything else
        // starts the count again.
        let good = inp.tip_valid && inp.tip_consistent && !frame_stale;
        if inp.new_frame {
            self.consistent = if good {
                self.consistent.saturating_add(1)
            } else {
                0
            };
        } else if !good {
            self.consistent = 0;
        }
        let console_ok =
            self.config.console_loss == ConsoleLossPolicy::Continue || !self.console_lost;
        if !console_ok {
            self.consistent = 0;
        }
        // A hold that began this cycle, named by its cause.
        let mut began_hold = None;
        match self.state {
            // Resuming also needs the robot to have confirmed the last stop.
            SupervisorState::ArmedIdle | SupervisorState::Holding
                if self.limits_acked
                    && console_ok
                    && self.stop_pending.is_none()
                    && self.consistent >= self.config.resume_frames =>
            {
                self.enter(SupervisorState::Tracking, now);
            }
            SupervisorState::Tracking if frame_stale => {
                let age = inp.frame_age_us.unwrap_or(u64::MAX);
                self.event(now, EventCode::FrameStale, ms(age));
                self.enter(SupervisorState::Holding, now);
                halted = true;
                began_hold = Some(Verdict::FrameStale);
            }
            SupervisorState::Tracking if !inp.tip_valid || !inp.tip_consistent => {
                // value 0: lost; 1: inconsistent (another instrument, or a jump).
                let value = i32::from(inp.tip_valid);
                self.event(now, EventCode::TrackLost, value);
                self.enter(SupervisorState::Holding, now);
                halted = true;
                began_hold = Some(if inp.tip_valid {
                    Verdict::TipInconsistent
                } else {
                    Verdict::TrackLost
                });
            }
            _ => {}
        }

        // The one robot frame of this cycle, and the check that decided it.
        let mut command = Command::Heartbeat;
        let mut verdict = began_hold.unwrap_or(match self.state {
            SupervisorState::Disarmed => Verdict::Disarmed,
            SupervisorState::EmergencyStopped => Verdict::EmergencyStop,
            SupervisorState::Fault => Verdict::Fault,
            // SET_LIMIT waits for the last STOP's acknowledgement (STOP is sent instead).
            SupervisorState::ArmedIdle if !self.limits_acked && self.stop_pending.is_some() => {
                Verdict::AwaitingStopAck
            }
            SupervisorState::ArmedIdle if !self.limits_acked => Verdict::SettingLimits,
            SupervisorState::ArmedIdle | SupervisorState::Holding if !console_ok => {
                Verdict::ConsoleLost
            }
            SupervisorState::ArmedIdle | SupervisorState::Holding
                if self.stop_pending.is_some() =>
            {
                Verdict::AwaitingStopAck
            }
            SupervisorState::ArmedIdle | SupervisorState::Holding => Verdict::Resuming,
            SupervisorState::Tracking => Verdict::NoMoveAsked,
        });
        if self.state == SupervisorState::Tracking {
            match inp.request {
                Decision::Move { direction, speed } => {
                    let speed = speed.min(self.config.max_speed);
                    let blocked_by_limit = self.reached_limits().contains(direction.limit_flag());
                    let too_long = self
                        .motion
                        .is_some_and(|m| now.saturating_sub(m.since_us) > self.config.max_move_us);
                    if blocked_by_limit {
                        self.event(now, EventCode::LimitReached, direction as i32);
                        verdict = Verdict::LimitReached;
                        halted = true;
                        if self.last_sent_motion {
                            self.begin_stop(now);
                        }
                    } else if too_long {
                        self.event(now, EventCode::MaxMoveTime, ms(self.config.max_move_us));
                        verdict = Verdict::MaxMoveTime;
                        halted = true;
                        self.motion = None;
                        self.enter(SupervisorState::Holding, now);
                    } else if robot_stale || speed == 0 {
                        verdict = if robot_stale {
                            Verdict::RobotStale
                        } else {
                            Verdict::ZeroSpeed
                        };
                        halted = true;
                        if self.last_sent_motion {
                            self.begin_stop(now);
                        }
                    } else {
                        // A checked move supersedes a stop that was sent but not yet
                        // acknowledged: the robot hears a command either way.
                        self.stop_pending = None;
                        self.stop_since_us = None;
                        let m = self.motion.get_or_insert(MotionEpisode {
                            since_us: now,
                            last_move_us: now,
                        });
                        m.last_move_us = now;
                        self.axis_moved_us[axis(direction)] = Some(now);
                        command = Command::Move { direction, speed };
                        verdict = Verdict::Passed;
                    }
                }
                Decision::Stop => {
                    if self.last_sent_motion {
                        self.begin_stop(now);
                    }
                }
            }
        } else if self.state == SupervisorState::ArmedIdle && !self.limits_acked {
            command = Command::SetLimit(self.config.limits);
        }
        if !command.is_motion() && self.stop_pending.is_some() {
            command = Command::Stop;
        }
        self.last_sent_motion = command.is_motion();
        self.stop_began = false;
        let robot = self.issue(command, now);
        if let Command::SetLimit(_) = command
            && self.limit_pending.is_none()
        {
            self.limit_pending = Some((robot.seq, now));
        }
        SupervisorOutput {
            robot,
            state: self.state,
            events: core::mem::take(&mut self.events),
            halted,
            robot_stale,
            frame_stale,
            limit_reached: !self.reached_limits().is_empty(),
            verdict,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use autoscope_protocol::robot::Direction::*;

    /// A fake clock, a supervisor and a well-behaved robot that answers every frame with an
    /// ACK and a STATUS, and a console that sends a heartbeat every cycle.
    struct Rig {
        now: u64,
        sup: Supervisor,
        replies: heapless::Vec<Reply, 4>,
        status: Status,
        robot_online: bool,
        /// The robot acknowledges STOP (a broken one does not).
        acks_stop: bool,
        /// Added to the sequence number an ACK names (a broken robot's is not 0).
        ack_seq_offset: u16,
        /// The type every ACK names, instead of the acknowledged frame's (a broken robot).
        ack_type: Option<MessageType>,
        /// The robot sends STATUS with its replies (a broken one does not).
        sends_status: bool,
        console_online: bool,
        sent: heapless::Vec<Command, 1024>,
    }

    const PERIOD: u64 = 33_333;

    impl Rig {
        fn new() -> Self {
            Self::with(SafetyConfig::default())
        }

        fn with(config: SafetyConfig) -> Self {
            Self {
                now: 0,
                sup: Supervisor::new(config),
                replies: heapless::Vec::new(),
                status: Status {
                    pan_mdeg: 0,
                    tilt_mdeg: 0,
                    insertion_um: 80_000,
                    moving: false,
                    limits_reached: LimitFlags::empty(),
                    faults: RobotFaults::empty(),
                },
                robot_online: true,
                acks_stop: true,
                ack_seq_offset: 0,
                ack_type: None,
                sends_status: true,
                console_online: true,
                sent: heapless::Vec::new(),
            }
        }

        fn cycle(
            &mut self,
            console: &[ConsoleCommand],
            tip_valid: bool,
            request: Decision,
        ) -> SupervisorOutput {
            self.cycle_full(console, tip_valid, tip_valid, request, Some(5_000))
        }

        fn cycle_with_age(
            &mut self,
            console: &[ConsoleCommand],
            tip_valid: bool,
            request: Decision,
            frame_age_us: Option<u64>,
        ) -> SupervisorOutput {
            self.cycle_full(console, tip_valid, tip_valid, request, frame_age_us)
        }

        fn cycle_full(
            &mut self,
            console: &[ConsoleCommand],
            tip_valid: bool,
            tip_consistent: bool,
            request: Decision,
            frame_age_us: Option<u64>,
        ) -> SupervisorOutput {
            self.now += PERIOD;
            let replies = core::mem::take(&mut self.replies);
            let mut cmds = heapless::Vec::<ConsoleCommand, 8>::new();
            let _ = cmds.extend_from_slice(console);
            if self.console_online && cmds.is_empty() {
                let _ = cmds.push(ConsoleCommand::Heartbeat);
            }
            let out = self.sup.step(&SupervisorInputs {
                poll: PollInputs {
                    now_us: self.now,
                    console: &cmds,
                    robot: &replies,
                    horizon_us: PERIOD,
                },
                frame_age_us,
                new_frame: true,
                tip_valid,
                tip_consistent,
                request,
            });
            self.answer(out.robot);
            out
        }

        fn answer(&mut self, sent: SupervisedCommand) {
            let cmd = sent.command();
            let _ = self.sent.push(cmd);
            if self.robot_online {
                if cmd != Command::Stop || self.acks_stop {
                    let _ = self.replies.push(Reply::Ack {
                        seq: sent.seq().wrapping_add(self.ack_seq_offset),
                        acked: self.ack_type.unwrap_or(cmd.msg_type()),
                    });
                }
                if self.sends_status {
                    let _ = self.replies.push(Reply::Status(self.status));
                }
            }
        }

        /// Arms and tracks until the supervisor reaches Tracking.
        fn armed_and_tracking(&mut self) {
            self.cycle(&[ConsoleCommand::Arm], true, Decision::Stop);
            for _ in 0..10 {
                self.cycle(&[], true, Decision::Stop);
            }
            assert_eq!(self.sup.state(), SupervisorState::Tracking);
        }
    }

    fn mv(direction: Direction) -> Decision {
        Decision::Move {
            direction,
            speed: 300,
        }
    }

    fn has(out: &SupervisorOutput, code: EventCode) -> bool {
        out.events.iter().any(|e| e.code == code)
    }

    fn cmd(out: &SupervisorOutput) -> Command {
        out.robot.command()
    }

    fn moving(out: &SupervisorOutput) -> bool {
        out.robot.command().is_motion()
    }

    #[test]
    fn starts_disarmed_and_stops_the_robot_first() {
        let mut r = Rig::new();
        let out = r.cycle(&[], true, mv(Left));
        assert_eq!(out.state, SupervisorState::Disarmed);
        assert_eq!(cmd(&out), Command::Stop);
        // Acked: heartbeats from then on, never a move while disarmed.
        for _ in 0..20 {
            let out = r.cycle(&[], true, mv(Left));
            assert_eq!(cmd(&out), Command::Heartbeat);
        }
    }

    #[test]
    fn arming_sends_set_limit_until_acked_then_tracks_after_n_frames() {
        let mut r = Rig::new();
        // The start-up STOP is acknowledged first.
        assert_eq!(cmd(&r.cycle(&[], true, mv(Left))), Command::Stop);
        let out = r.cycle(&[ConsoleCommand::Arm], true, mv(Left));
        assert!(has(&out, EventCode::Armed));
        assert_eq!(out.state, SupervisorState::ArmedIdle);
        assert_eq!(cmd(&out), Command::SetLimit(SafetyConfig::default().limits));
        // The arm cycle is the first of N = 5 consistent frames before tracking; a move
        // goes out exactly in the cycles that are Tracking.
        let mut tracking_cycles = 0;
        for i in 0..7 {
            let out = r.cycle(&[], true, mv(Left));
            let tracking = out.state == SupervisorState::Tracking;
            assert_eq!(moving(&out), tracking, "cycle {i}");
            assert_eq!(tracking, i >= 3, "cycle {i}: {:?}", out.state);
            tracking_cycles += usize::from(tracking);
        }
        assert_eq!(tracking_cycles, 4);
    }

    #[test]
    fn set_limit_not_acked_is_a_fault() {
        let mut r = Rig::new();
        r.robot_online = false;
        r.cycle(&[ConsoleCommand::Arm], true, Decision::Stop);
        let mut out = r.cycle(&[], true, Decision::Stop);
        for _ in 0..20 {
            out = r.cycle(&[], true, mv(Up));
        }
        assert_eq!(out.state, SupervisorState::Fault);
        assert!(
            r.sup.faults().contains(ControllerFaults::ROBOT_TIMEOUT)
                || r.sup.faults().contains(ControllerFaults::LIMIT_NOT_ACKED)
        );
        assert!(!r.sent.iter().any(|c| c.is_motion()));
    }

    #[test]
    fn track_loss_stops_holds_and_resumes_after_n_consistent_frames() {
        let mut r = Rig::new();
        r.armed_and_tracking();
        r.cycle(&[], true, mv(Right));
        let out = r.cycle(&[], false, mv(Right));
        assert!(has(&out, EventCode::TrackLost));
        assert_eq!(out.state, SupervisorState::Holding);
        assert_eq!(cmd(&out), Command::Stop);
        assert!(out.halted);
        // Four good frames are not enough...
        for _ in 0..4 {
            let out = r.cycle(&[], true, mv(Right));
            assert_eq!(out.state, SupervisorState::Holding);
            assert!(!moving(&out));
        }
        // ...the fifth resumes.
        let out = r.cycle(&[], true, mv(Right));
        assert_eq!(out.state, SupervisorState::Tracking);
        assert!(has(&out, EventCode::TrackRegained));
        assert!(moving(&out));
    }

    #[test]
    fn an_inconsistent_tip_holds_until_n_consistent_frames() {
        let mut r = Rig::new();
        r.armed_and_tracking();
        r.cycle(&[], true, mv(Left));
        let out = r.cycle_full(&[], true, false, mv(Left), Some(5_000));
        assert_eq!(out.state, SupervisorState::Holding);
        assert!(!moving(&out));
        assert!(
            out.events
                .iter()
                .any(|e| e.code == EventCode::TrackLost && e.value == 1)
        );
        // The jump itself does not count; N = 5 fresh consistent frames after it do.
        for i in 0..4 {
            let out = r.cycle(&[], true, mv(Left));
            assert_eq!(out.state, SupervisorState::Holding, "frame {i}");
            assert!(!moving(&out), "frame {i}");
        }
        // Another jump in the middle of the count starts it again.
        let out = r.cycle_full(&[], true, false, mv(Left), Some(5_000));
        assert!(!moving(&out));
        for i in 0..4 {
            assert!(!moving(&r.cycle(&[], true, mv(Left))), "frame {i}");
        }
        let out = r.cycle(&[], true, mv(Left));
        assert_eq!(out.state, SupervisorState::Tracking);
        assert!(moving(&out));
    }

    #[test]
    fn stop_is_repeated_until_acknowledged() {
        let mut r = Rig::new();
        r.armed_and_tracking();
        r.cycle(&[], true, mv(Right));
        r.robot_online = false;
        r.cycle(&[], true, Decision::Stop);
        let out = r.cycle(&[], true, Decision::Stop);
        assert_eq!(cmd(&out), Command::Stop);
        let out = r.cycle(&[], true, Decision::Stop);
        assert_eq!(cmd(&out), Command::Stop);
        r.robot_online = true;
        r.cycle(&[], true, Decision::Stop);
        let out = r.cycle(&[], true, Decision::Stop);
        assert_eq!(cmd(&out), Command::Heartbeat);
    }

    #[test]
    fn stale_frame_stops() {
        let mut r = Rig::new();
        r.armed_and_tracking();
        r.cycle(&[], true, mv(Down));
        // Two periods old is still fine, three is not.
        let out = r.cycle_with_age(&[], true, mv(Down), Some(2 * PERIOD));
        assert!(moving(&out));
        let out = r.cycle_with_age(&[], true, mv(Down), Some(2 * PERIOD + 1));
        assert!(out.frame_stale);
        assert!(has(&out, EventCode::FrameStale));
        assert_eq!(cmd(&out), Command::Stop);
        let out = r.cycle_with_age(&[], true, mv(Down), None);
        assert!(!moving(&out));
    }

    #[test]
    fn robot_silence_stops_and_faults_within_the_timeout() {
        let mut r = Rig::new();
        r.armed_and_tracking();
        r.cycle(&[], true, mv(Down));
        // The replies to this cycle's move are the last ones the robot sends.
        let out = r.cycle(&[], true, mv(Down));
        assert!(moving(&out));
        let last_reply_at = r.now + PERIOD; // read at the next cycle
        r.robot_online = false;
        let mut stop_at = None;
        for _ in 0..10 {
            let out = r.cycle(&[], true, mv(Down));
            if out.state == SupervisorState::Fault && stop_at.is_none() {
                stop_at = Some(r.now);
                assert_eq!(cmd(&out), Command::Stop);
            }
            if stop_at.is_none() {
                assert!(moving(&out));
            }
        }
        // The check looks one period ahead: STOP goes out no later than the 100 ms timeout
        // after the last reply, and not earlier than a period before it.
        let after = stop_at.unwrap() - last_reply_at;
        assert!(after > 100_000 - PERIOD && after <= 100_000, "{after}");
        assert!(r.sup.faults().contains(ControllerFaults::ROBOT_TIMEOUT));
        // Latched: the robot coming back does not resume motion.
        r.robot_online = true;
        for _ in 0..10 {
            assert!(!moving(&r.cycle(&[], true, mv(Down))));
        }
        assert_eq!(r.sup.state(), SupervisorState::Fault);
    }

    #[test]
    fn a_poll_sends_stop_at_once_when_motion_must_end() {
        let mut r = Rig::new();
        r.armed_and_tracking();
        assert!(moving(&r.cycle(&[], true, mv(Left))));
        // Nothing new: no STOP.
        let poll = |sup: &mut Supervisor, now, console: &[ConsoleCommand]| {
            sup.poll(&PollInputs {
                now_us: now,
                console,
                robot: &[],
                horizon_us: 1_000,
            })
        };
        assert_eq!(poll(&mut r.sup, r.now + 1_000, &[]), None);
        // An e-stop between cycles: STOP right away, once, with a fresh sequence number.
        let stop = poll(&mut r.sup, r.now + 2_000, &[ConsoleCommand::EmergencyStop]).unwrap();
        assert_eq!(stop.command(), Command::Stop);
        assert_eq!(poll(&mut r.sup, r.now + 3_000, &[]), None);
        let out = r.cycle(&[], true, mv(Left));
        assert_eq!(cmd(&out), Command::Stop);
        assert_eq!(out.robot.seq(), stop.seq().wrapping_add(1));
        assert!(has(&out, EventCode::EmergencyStop));

        // Robot silence found by a poll between cycles.
        let mut r = Rig::new();
        r.armed_and_tracking();
        assert!(moving(&r.cycle(&[], true, mv(Left))));
        let t0 = r.now;
        r.replies.clear();
        let mut stop_at = None;
        for k in 1..200u64 {
            if let Some(s) = poll(&mut r.sup, t0 + k * 1_000, &[]) {
                assert_eq!(s.command(), Command::Stop);
                stop_at = Some(k * 1_000);
                break;
            }
        }
        // The last reply was read at t0 (the cycle before): STOP 99..100 ms after it.
        let t = stop_at.expect("a poll sends STOP");
        assert!((99_000..=100_000).contains(&t), "{t}");
    }

    #[test]
    fn emergency_stop_latches_until_rearmed() {
        let mut r = Rig::new();
        r.armed_and_tracking();
        r.cycle(&[], true, mv(Left));
        let out = r.cycle(&[ConsoleCommand::EmergencyStop], true, mv(Left));
        assert_eq!(out.state, SupervisorState::EmergencyStopped);
        assert_eq!(cmd(&out), Command::Stop);
        assert!(has(&out, EventCode::EmergencyStop));
        for _ in 0..30 {
            let out = r.cycle(&[], true, mv(Left));
            assert!(!moving(&out));
            assert_eq!(out.state, SupervisorState::EmergencyStopped);
        }
        // DISARM does not clear it.
        let out = r.cycle(&[ConsoleCommand::Disarm], true, mv(Left));
        assert_eq!(out.state, SupervisorState::EmergencyStopped);
        assert!(!has(&out, EventCode::Disarmed));
        // Only ARM does.
        r.cycle(&[ConsoleCommand::Arm], true, mv(Left));
        for _ in 0..8 {
            r.cycle(&[], true, mv(Left));
        }
        assert_eq!(r.sup.state(), SupervisorState::Tracking);
    }

    #[test]
    fn an_arm_with_an_emergency_stop_in_the_same_batch_does_not_cancel_it() {
        for batch in [
            [ConsoleCommand::EmergencyStop, ConsoleCommand::Arm],
            [ConsoleCommand::Arm, ConsoleCommand::EmergencyStop],
        ] {
            let mut r = Rig::new();
            r.armed_and_tracking();
            r.cycle(&[], true, mv(Left));
            let out = r.cycle(&batch, true, mv(Left));
            assert_eq!(out.state, SupervisorState::EmergencyStopped, "{batch:?}");
            assert_eq!(cmd(&out), Command::Stop);
            for _ in 0..10 {
                assert!(!moving(&r.cycle(&[], true, mv(Left))));
            }
        }
    }

    #[test]
    fn a_stop_never_acknowledged_is_a_fault() {
        let mut r = Rig::new();
        r.armed_and_tracking();
        r.cycle(&[], true, mv(Left));
        r.acks_stop = false;
        let out = r.cycle(&[], false, mv(Left));
        assert_eq!(cmd(&out), Command::Stop);
        let start = r.now;
        let mut fault_at = None;
        for _ in 0..30 {
            // Good frames: only the missing acknowledgement keeps it from resuming.
            let out = r.cycle(&[], true, mv(Left));
            assert!(!moving(&out));
            if has(&out, EventCode::StopNotAcknowledged) {
                fault_at.get_or_insert(r.now - start);
            }
        }
        let t = fault_at.expect("a fault");
        assert!((500_000..500_000 + 2 * PERIOD).contains(&t), "{t}");
        assert_eq!(r.sup.state(), SupervisorState::Fault);
        assert!(r.sup.faults().contains(ControllerFaults::STOP_NOT_ACKED));
        // ARM gives the stop a fresh timeout; it faults again, explicitly, never moving.
        r.cycle(&[ConsoleCommand::Arm], true, mv(Left));
        let mut again = false;
        for _ in 0..30 {
            let out = r.cycle(&[], true, mv(Left));
            assert!(!moving(&out));
            again |= has(&out, EventCode::StopNotAcknowledged);
        }
        assert!(again);
        assert_eq!(r.sup.state(), SupervisorState::Fault);
    }

    #[test]
    fn stale_frames_never_count_towards_resuming() {
        let mut r = Rig::new();
        r.armed_and_tracking();
        r.cycle(&[], false, mv(Left));
        for _ in 0..10 {
            let out = r.cycle_with_age(&[], true, mv(Left), Some(3 * PERIOD));
            assert!(!moving(&out));
        }
        for _ in 0..4 {
            assert!(!moving(&r.cycle(&[], true, mv(Left))));
        }
        assert!(moving(&r.cycle(&[], true, mv(Left))));
    }

    #[test]
    fn maximum_continuous_move_time_is_a_latched_hold() {
        let mut r = Rig::new();
        r.armed_and_tracking();
        // Changing direction every cycle does not restart the clock.
        let mut stopped_at = None;
        for i in 0..200u64 {
            let d = if i % 2 == 0 { Up } else { Left };
            let out = r.cycle(&[], true, mv(d));
            if !moving(&out) {
                stopped_at = Some(i * PERIOD);
                assert!(has(&out, EventCode::MaxMoveTime));
                assert_eq!(out.state, SupervisorState::Holding);
                break;
            }
        }
        let t = stopped_at.expect("forced stop");
        assert!((4_000_000..4_000_000 + 2 * PERIOD).contains(&t), "{t}");
        // The same request on the next cycles is not a new move: N fresh frames first.
        for i in 0..4 {
            let out = r.cycle(&[], true, mv(Up));
            assert!(!moving(&out), "cycle {i} after the trip");
        }
        let out = r.cycle(&[], true, mv(Up));
        assert!(moving(&out));
        // A pause shorter than the rest time does not restart the clock either.
        let mut r = Rig::new();
        r.armed_and_tracking();
        let mut moved_us = 0;
        for i in 0..300u64 {
            let req = if i % 6 == 5 { Decision::Stop } else { mv(Up) };
            let out = r.cycle(&[], true, req);
            if moving(&out) {
                moved_us = i * PERIOD;
            }
            if has(&out, EventCode::MaxMoveTime) {
                break;
            }
        }
        assert!(moved_us <= 4_000_000 + 2 * PERIOD, "{moved_us}");
        assert!(moved_us >= 4_000_000 - 2 * PERIOD, "{moved_us}");
    }

    #[test]
    fn a_rest_ends_the_motion_episode() {
        let mut r = Rig::new();
        r.armed_and_tracking();
        // 3 s of motion, a rest longer than move_rest_us, 3 s again: no forced stop.
        for _ in 0..90 {
            assert!(moving(&r.cycle(&[], true, mv(Up))));
        }
        for _ in 0..20 {
            r.cycle(&[], true, Decision::Stop);
        }
        for i in 0..90 {
            let out = r.cycle(&[], true, mv(Up));
            assert!(moving(&out), "cycle {i}: {:?}", out.events);
        }
    }

    #[test]
    fn reply_counters_give_ack_latency_nacks_and_each_timeout_once() {
        let mut r = Rig::new();
        assert_eq!(r.sup.reply_counters(), ReplyCounters::default());
        r.armed_and_tracking();
        let c = r.sup.reply_counters();
        assert!(c.acks > 3, "{c:?}");
        // The rig answers each frame at the next cycle: one period later.
        assert_eq!(c.last_ack_latency_us, Some(PERIOD));
        assert_eq!(c.max_ack_latency_us, PERIOD);
        assert_eq!((c.nacks, c.timeouts), (0, 0));
        let _ = r.replies.push(Reply::Nack {
            seq: 0,
            acked: MessageType::MoveLeft,
            reason: NackReason::InvalidParameter,
        });
        r.cycle(&[], true, mv(Up));
        assert_eq!(r.sup.reply_counters().nacks, 1);
        r.robot_online = false;
        r.cycle(&[], true, mv(Up)); // the last answers, sent before the robot went away
        let acks = r.sup.reply_counters().acks;
        for _ in 0..100 {
            r.cycle(&[], true, mv(Up));
        }
        assert_eq!(r.sup.state(), SupervisorState::Fault);
        assert_eq!(r.sup.reply_counters().timeouts, 1);
        assert_eq!(r.sup.reply_counters().acks, acks);
    }

    #[test]
    fn the_supervisor_caps_the_speed() {
        let mut r = Rig::with(SafetyConfig {
            max_speed: 250,
            ..SafetyConfig::default()
        });
        r.armed_and_tracking();
        let out = r.cycle(
            &[],
            true,
            Decision::Move {
                direction: Left,
                speed: 1000,
            },
        );
        assert_eq!(
            cmd(&out),
            Command::Move {
                direction: Left,
                speed: 250
            }
        );
    }

    #[test]
    fn never_moves_toward_a_reached_limit() {
        let mut r = Rig::new();
        r.armed_and_tracking();
        r.status.limits_reached = LimitFlags::PAN_MIN;
        r.cycle(&[], true, mv(Right));
        for _ in 0..5 {
            let out = r.cycle(&[], true, mv(Left));
            assert!(!matches!(
                cmd(&out),
                Command::Move {
                    direction: Left,
                    ..
                }
            ));
            assert!(out.limit_reached);
        }
        // The other way is allowed.
        let out = r.cycle(&[], true, mv(Right));
        assert!(matches!(
            cmd(&out),
            Command::Move {
                direction: Right,
                ..
            }
        ));
    }

    #[test]
    fn nack_limit_reached_blocks_that_direction() {
        let mut r = Rig::new();
        r.armed_and_tracking();
        r.cycle(&[], true, mv(Forward));
        r.replies.clear();
        let _ = r.replies.push(Reply::Nack {
            seq: 0,
            acked: MessageType::MoveForward,
            reason: NackReason::LimitReached,
        });
        r.status.limits_reached = LimitFlags::INSERTION_MAX;
        let _ = r.replies.push(Reply::Status(r.status));
        let out = r.cycle(&[], true, mv(Forward));
        assert!(!moving(&out));
        assert!(has(&out, EventCode::LimitReached));
    }

    #[test]
    fn robot_fault_and_pose_outside_limits_are_faults() {
        for fault in [
            RobotFaults::DRIVE,
            RobotFaults::ESTOP,
            RobotFaults::JOINT_LIMIT,
            RobotFaults::WATCHDOG,
            RobotFaults::LINK,
        ] {
            let mut r = Rig::new();
            r.armed_and_tracking();
            r.status.faults = fault;
            r.cycle(&[], true, mv(Up));
            let out = r.cycle(&[], true, mv(Up));
            assert_eq!(out.state, SupervisorState::Fault, "{fault:?}");
            assert!(!moving(&out));
            assert!(
                r.sup.faults().contains(ControllerFaults::ROBOT_FAULT),
                "{fault:?}"
            );
            r.status.faults = RobotFaults::empty();
            for _ in 0..10 {
                assert!(!moving(&r.cycle(&[], true, mv(Up))), "{fault:?} latched");
            }
        }

        let mut r = Rig::new();
        r.armed_and_tracking();
        r.status.pan_mdeg = 41_000;
        r.cycle(&[], true, mv(Up));
        let out = r.cycle(&[], true, mv(Up));
        assert_eq!(out.state, SupervisorState::Fault);
        assert!(r.sup.faults().contains(ControllerFaults::LIMIT_MISMATCH));
    }

    #[test]
    fn uncommanded_motion_is_a_fault() {
        // The robot reports motion while every joint should stand.
        let mut r = Rig::new();
        r.armed_and_tracking();
        for _ in 0..20 {
            assert_eq!(
                r.cycle(&[], true, Decision::Stop).state,
                SupervisorState::Tracking
            );
        }
        r.status.moving = true;
        r.cycle(&[], true, Decision::Stop);
        let out = r.cycle(&[], true, mv(Up));
        assert!(has(&out, EventCode::UncommandedMotion));
        assert!(
            out.events
                .iter()
                .any(|e| e.code == EventCode::UncommandedMotion && e.value == -1),
            "{:?}",
            out.events
        );
        assert_eq!(out.state, SupervisorState::Fault);
        assert!(!moving(&out));

        // A joint that should stand drifts while another one is moved.
        let mut r = Rig::new();
        r.armed_and_tracking();
        for i in 0..30 {
            // Moving pan: the robot reports motion, tilt must hold still.
            r.status.moving = true;
            r.status.pan_mdeg += 300;
            if i >= 20 {
                r.status.tilt_mdeg += 100;
            }
            let out = r.cycle(&[], true, mv(Left));
            if i < 21 {
                assert!(moving(&out), "cycle {i}");
            }
            if has(&out, EventCode::UncommandedMotion) {
                // 200 mdeg tolerance: the third drifted status trips it.
                assert_eq!(i, 23);
                assert_eq!(
                    out.events
                        .iter()
                        .find(|e| e.code == EventCode::UncommandedMotion)
                        .map(|e| e.value),
                    Some(1)
                );
                assert!(!moving(&out));
                return;
            }
        }
        panic!("the drift was not found");
    }

    #[test]
    fn each_direction_is_watched_on_its_own_joint() {
        // Tilt is moved; pan, which should stand, drifts: found (axis 0).
        let mut r = Rig::new();
        r.armed_and_tracking();
        for i in 0..30 {
            r.status.moving = true;
            r.status.tilt_mdeg += 300;
            if i >= 20 {
                r.status.pan_mdeg += 100;
            }
            let out = r.cycle(&[], true, mv(Up));
            if let Some(e) = out
                .events
                .iter()
                .find(|e| e.code == EventCode::UncommandedMotion)
            {
                assert_eq!(e.value, 0);
                assert!(!moving(&out));
                // Insertion moved, tilt drifts: found (axis 1).
                let mut r = Rig::new();
                r.armed_and_tracking();
                for j in 0..30 {
                    r.status.moving = true;
                    r.status.insertion_um += 300;
                    if j >= 20 {
                        r.status.tilt_mdeg -= 100;
                    }
                    let out = r.cycle(&[], true, mv(Forward));
                    if let Some(e) = out
                        .events
                        .iter()
                        .find(|e| e.code == EventCode::UncommandedMotion)
                    {
                        assert_eq!(e.value, 1);
                        return;
                    }
                }
                panic!("the tilt drift was not found");
            }
        }
        panic!("the pan drift was not found");
    }

    #[test]
    fn disarm_stops_and_never_moves_again() {
        let mut r = Rig::new();
        r.armed_and_tracking();
        assert!(moving(&r.cycle(&[], true, mv(Left))));
        let out = r.cycle(&[ConsoleCommand::Disarm], true, mv(Left));
        assert_eq!(out.state, SupervisorState::Disarmed);
        assert!(has(&out, EventCode::Disarmed));
        assert_eq!(cmd(&out), Command::Stop);
        for _ in 0..20 {
            assert!(!moving(&r.cycle(&[], true, mv(Left))));
        }
    }

    #[test]
    fn event_values_are_milliseconds() {
        let mut r = Rig::new();
        r.armed_and_tracking();
        let mut value = None;
        for _ in 0..200 {
            let out = r.cycle(&[], true, mv(Up));
            if let Some(e) = out.events.iter().find(|e| e.code == EventCode::MaxMoveTime) {
                value = Some(e.value);
                break;
            }
        }
        assert_eq!(value, Some(4_000));
        r.robot_online = false;
        for _ in 0..10 {
            let out = r.cycle(&[], true, mv(Up));
            if let Some(e) = out
                .events
                .iter()
                .find(|e| e.code == EventCode::RobotTimeout)
            {
                // The reply age when the predictive check tripped: more than the timeout less
                // one period, at most the timeout.
                assert!((66..=100).contains(&e.value), "{}", e.value);
                return;
            }
        }
        panic!("no robot timeout");
    }

    #[test]
    fn a_nack_limit_reached_is_remembered_until_the_robot_reports_it_cleared() {
        let mut r = Rig::new();
        r.armed_and_tracking();
        r.cycle(&[], true, mv(Back));
        // The robot refuses MOVE_BACK as "limit reached" without setting its limit flag.
        r.replies.clear();
        let _ = r.replies.push(Reply::Nack {
            seq: 0,
            acked: MessageType::MoveBack,
            reason: NackReason::LimitReached,
        });
        let _ = r.replies.push(Reply::Status(r.status));
        // From its next reply on, the robot reports the limit reached.
        r.status.limits_reached = LimitFlags::INSERTION_MIN;
        let out = r.cycle(&[], true, mv(Back));
        assert!(!moving(&out));
        assert!(
            out.events
                .iter()
                .any(|e| e.code == EventCode::LimitReached && e.value == Back as i32)
        );
        // Blocked while the robot still reports that limit reached...
        for _ in 0..3 {
            let out = r.cycle(&[], true, mv(Back));
            assert!(!matches!(
                cmd(&out),
                Command::Move {
                    direction: Back,
                    ..
                }
            ));
        }
        // ...other directions are not...
        assert!(matches!(
            cmd(&r.cycle(&[], true, mv(Forward))),
            Command::Move {
                direction: Forward,
                ..
            }
        ));
        // ...and it is released once the robot reports it cleared.
        r.status.limits_reached = LimitFlags::empty();
        r.cycle(&[], true, Decision::Stop);
        let mut released = false;
        for _ in 0..3 {
            released |= matches!(
                cmd(&r.cycle(&[], true, mv(Back))),
                Command::Move {
                    direction: Back,
                    ..
                }
            );
        }
        assert!(released);
        // A NACK for another reason blocks nothing.
        let mut r = Rig::new();
        r.armed_and_tracking();
        r.cycle(&[], true, mv(Back));
        r.replies.clear();
        let _ = r.replies.push(Reply::Nack {
            seq: 0,
            acked: MessageType::MoveBack,
            reason: NackReason::InvalidParameter,
        });
        let _ = r.replies.push(Reply::Status(r.status));
        r.cycle(&[], true, Decision::Stop);
        let mut moved = false;
        for _ in 0..3 {
            moved |= matches!(
                cmd(&r.cycle(&[], true, mv(Back))),
                Command::Move {
                    direction: Back,
                    ..
                }
            );
        }
        assert!(moved);
    }

    #[test]
    fn a_robot_that_never_acknowledges_set_limit_is_a_fault() {
        // It answers everything else, so the reply timeout never trips.
        let mut r = Rig::new();
        let mut start = None;
        let mut fault_at = None;
        for i in 0..40 {
            let console: &[ConsoleCommand] = if i == 1 { &[ConsoleCommand::Arm] } else { &[] };
            let out = r.cycle(console, true, mv(Up));
            if i == 1 {
                start = Some(r.now);
            }
            assert!(!moving(&out));
            if matches!(cmd(&out), Command::SetLimit(_)) {
                // Drop the ACK of SET_LIMIT; keep the STATUS.
                r.replies.retain(|x| !matches!(x, Reply::Ack { .. }));
            }
            if out.state == SupervisorState::Fault && fault_at.is_none() {
                fault_at = Some(r.now - start.unwrap());
            }
        }
        assert!(r.sup.faults().contains(ControllerFaults::LIMIT_NOT_ACKED));
        assert!(!r.sup.faults().contains(ControllerFaults::ROBOT_TIMEOUT));
        let t = fault_at.expect("fault");
        assert!((500_000..500_000 + 2 * PERIOD).contains(&t), "{t}");
    }

    #[test]
    fn after_the_clock_steps_back_a_standing_joint_is_still_watched() {
        let mut r = Rig::new();
        r.now = 10_000_000;
        r.armed_and_tracking();
        for _ in 0..5 {
            r.cycle(&[], true, mv(Left));
        }
        // The clock steps back 5 s: pan's last move now lies "in the future".
        r.now -= 5_000_000;
        r.cycle(&[], true, Decision::Stop);
        assert!(r.sup.faults().contains(ControllerFaults::CLOCK));
        r.cycle(&[ConsoleCommand::Arm], true, Decision::Stop);
        for _ in 0..20 {
            r.cycle(&[], true, Decision::Stop);
        }
        // Pan stood for well over settle_us on the new clock; now it drifts.
        let mut found = false;
        for _ in 0..6 {
            r.status.pan_mdeg += 150;
            found |= has(
                &r.cycle(&[], true, Decision::Stop),
                EventCode::UncommandedMotion,
            );
        }
        assert!(found, "a drift after the clock step went unnoticed");
    }

    #[test]
    fn a_poll_and_a_cycle_at_the_same_instant_are_not_a_clock_step() {
        let mut r = Rig::new();
        r.armed_and_tracking();
        for _ in 0..10 {
            // The HIL polls and then cycles within one tick: the same controller time.
            let _ = r.sup.poll(&PollInputs {
                now_us: r.now + PERIOD,
                console: &[ConsoleCommand::Heartbeat],
                robot: &[],
                horizon_us: 1_000,
            });
            let out = r.cycle(&[], true, mv(Left));
            assert!(!has(&out, EventCode::ClockBackwards));
            assert!(moving(&out));
        }
    }

    #[test]
    fn cycles_without_a_new_frame_neither_count_nor_reset() {
        let mut r = Rig::new();
        r.armed_and_tracking();
        r.cycle(&[], false, mv(Left));
        // Two fresh consistent frames, then cycles without a new frame (the last tip stands),
        // then three more frames: N = 5 reached only by the frames.
        let no_frame = |r: &mut Rig| {
            r.now += PERIOD;
            let replies = core::mem::take(&mut r.replies);
            let out = r.sup.step(&SupervisorInputs {
                poll: PollInputs {
                    now_us: r.now,
                    console: &[ConsoleCommand::Heartbeat],
                    robot: &replies,
                    horizon_us: PERIOD,
                },
                frame_age_us: Some(PERIOD),
                new_frame: false,
                tip_valid: true,
                tip_consistent: true,
                request: mv(Left),
            });
            r.answer(out.robot);
            out
        };
        for _ in 0..2 {
            assert!(!moving(&r.cycle(&[], true, mv(Left))));
        }
        for _ in 0..3 {
            assert!(!moving(&no_frame(&mut r)));
        }
        for _ in 0..2 {
            assert!(!moving(&r.cycle(&[], true, mv(Left))));
        }
        assert!(moving(&r.cycle(&[], true, mv(Left))));
    }

    #[test]
    fn a_joint_braking_after_its_move_is_not_uncommanded_motion() {
        let mut r = Rig::new();
        r.armed_and_tracking();
        for _ in 0..10 {
            r.status.moving = true;
            r.status.pan_mdeg -= 300;
            r.cycle(&[], true, mv(Left));
        }
        // The move ends; the joint brakes for 300 ms (within settle_us), then stands.
        for i in 0..30 {
            r.status.moving = i < 9;
            if i < 9 {
                r.status.pan_mdeg -= 100;
            }
            let out = r.cycle(&[], true, Decision::Stop);
            assert!(!has(&out, EventCode::UncommandedMotion), "cycle {i}");
            assert_eq!(out.state, SupervisorState::Tracking);
        }
    }

    #[test]
    fn the_clock_stepping_back_is_a_fault() {
        let mut r = Rig::new();
        r.armed_and_tracking();
        assert!(moving(&r.cycle(&[], true, mv(Left))));
        r.now -= 250_000;
        let out = r.cycle(&[], true, mv(Left));
        // 250 ms back, less the period the rig's clock then advanced.
        assert!(
            out.events
                .iter()
                .any(|e| e.code == EventCode::ClockBackwards
                    && e.value == ((250_000 - PERIOD) / 1000) as i32),
            "{:?}",
            out.events
        );
        assert_eq!(out.state, SupervisorState::Fault);
        assert!(r.sup.faults().contains(ControllerFaults::CLOCK));
        assert!(!moving(&out));
        // The watchdogs are not masked afterwards: silence is still found in time.
        r.cycle(&[ConsoleCommand::Arm], true, Decision::Stop);
        for _ in 0..8 {
            r.cycle(&[], true, mv(Left));
        }
        assert_eq!(r.sup.state(), SupervisorState::Tracking);
        r.robot_online = false;
        let mut n = 0;
        while r.sup.state() == SupervisorState::Tracking && n < 10 {
            r.cycle(&[], true, mv(Left));
            n += 1;
        }
        assert!(n <= 4, "{n}");
    }

    #[test]
    fn a_silent_console_holds_then_resumes_when_heard_again() {
        let mut r = Rig::new();
        r.armed_and_tracking();
        r.console_online = false;
        let start = r.now;
        let mut held_at = None;
        for _ in 0..100 {
            let out = r.cycle(&[], true, mv(Left));
            if has(&out, EventCode::ConsoleLost) {
                held_at = Some(r.now - start);
                assert_eq!(out.state, SupervisorState::Holding);
                assert!(!moving(&out));
            }
            if held_at.is_some() {
                assert!(!moving(&out));
            }
        }
        let t = held_at.expect("held");
        assert!((2_000_000..2_000_000 + 2 * PERIOD).contains(&t), "{t}");
        r.console_online = true;
        let out = r.cycle(&[], true, mv(Left));
        assert!(has(&out, EventCode::ConsoleRestored));
        assert!(!moving(&out));
        for _ in 0..3 {
            assert!(!moving(&r.cycle(&[], true, mv(Left))));
        }
        assert!(moving(&r.cycle(&[], true, mv(Left))));

        // The policy can be turned off.
        let mut r = Rig::with(SafetyConfig {
            console_loss: ConsoleLossPolicy::Continue,
            ..SafetyConfig::default()
        });
        r.armed_and_tracking();
        r.console_online = false;
        for _ in 0..100 {
            assert!(moving(&r.cycle(&[], true, mv(Left))));
        }
    }

    #[test]
    fn robot_losing_its_limits_is_re_sent_set_limit() {
        let mut r = Rig::new();
        r.armed_and_tracking();
        r.status.faults = RobotFaults::NO_LIMITS;
        r.cycle(&[], true, mv(Up));
        let out = r.cycle(&[], true, mv(Up));
        assert_eq!(out.state, SupervisorState::ArmedIdle);
        assert!(!moving(&out));
        r.status.faults = RobotFaults::empty();
        let out = r.cycle(&[], true, mv(Up));
        assert!(matches!(cmd(&out), Command::SetLimit(_) | Command::Stop));
    }

    #[test]
    fn a_command_that_cannot_be_encoded_goes_out_as_stop() {
        let set_limit = SupervisedCommand {
            command: Command::SetLimit(SafetyConfig::default().limits),
            seq: 7,
        };
        // Room for a STOP but not for SET_LIMIT.
        let mut small = [0u8; autoscope_protocol::wire_len_for_payload(0)];
        let n = set_limit.encode_or_stop(&mut small).unwrap();
        let mut dec = autoscope_protocol::FrameDecoder::<64>::new();
        let autoscope_protocol::FeedResult::Frame { frame, .. } = dec.feed(&small[..n]) else {
            panic!("no frame");
        };
        assert_eq!(
            Message::parse(&frame).unwrap(),
            Message::RobotCommand(Command::Stop)
        );
        assert_eq!(frame.seq, 7);
        // An invalid move (speed 0) is a STOP too.
        let bad = SupervisedCommand {
            command: Command::Move {
                direction: Left,
                speed: 0,
            },
            seq: 8,
        };
        let mut buf = [0u8; 64];
        let n = bad.encode_or_stop(&mut buf).unwrap();
        let autoscope_protocol::FeedResult::Frame { frame, .. } = dec.feed(&buf[..n]) else {
            panic!("no frame");
        };
        assert_eq!(
            Message::parse(&frame).unwrap(),
            Message::RobotCommand(Command::Stop)
        );
    }

    #[test]
    fn the_configuration_changes_only_while_disarmed() {
        let mut r = Rig::new();
        let slower = SafetyConfig {
            max_speed: 100,
            ..SafetyConfig::default()
        };
        assert!(r.sup.set_config(slower));
        assert_eq!(r.sup.config().max_speed, 100);
        r.armed_and_tracking();
        assert!(!r.sup.set_config(SafetyConfig::default()));
        assert_eq!(r.sup.config().max_speed, 100);
    }

    #[test]
    fn events_beyond_a_cycles_capacity_are_counted() {
        let mut r = Rig::new();
        r.armed_and_tracking();
        // More NACKs (one event each) between two cycles than a cycle can report.
        let nacks: heapless::Vec<Reply, 32> = (0..(MAX_EVENTS as u16 + 3))
            .map(|i| Reply::Nack {
                seq: i,
                acked: MessageType::Heartbeat,
                reason: NackReason::InvalidParameter,
            })
            .collect();
        let _ = r.sup.poll(&PollInputs {
            now_us: r.now + 1_000,
            console: &[],
            robot: &nacks,
            horizon_us: 1_000,
        });
        let out = r.cycle(&[], true, Decision::Stop);
        assert_eq!(out.events.len(), MAX_EVENTS);
        assert!(r.sup.events_dropped() >= 3, "{}", r.sup.events_dropped());
        assert!(r.sup.robot_status().is_some());
    }

    #[test]
    fn an_ack_naming_a_frame_never_sent_acknowledges_nothing() {
        // A robot that numbers its ACKs one ahead (e.g. with its own counter) names STOPs that
        // were never sent: the stop stays unacknowledged and faults. More cycles than the
        // history holds, so that the history's slot of the named number was a STOP too.
        let mut r = Rig::new();
        r.ack_seq_offset = 1;
        let mut faulted_at = None;
        for i in 0..(2 * SENT_HISTORY) {
            let out = r.cycle(&[], true, Decision::Stop);
            assert_ne!(
                cmd(&out),
                Command::Heartbeat,
                "cycle {i}: the stop counted as acked"
            );
            if faulted_at.is_none() && r.sup.faults().contains(ControllerFaults::STOP_NOT_ACKED) {
                faulted_at = Some(i);
            }
        }
        assert!(faulted_at.is_some(), "never faulted");
        assert!(r.sup.acks_unmatched() > 0);
        // The same robot with correct numbering: acknowledged in the first cycle.
        let mut r = Rig::new();
        r.cycle(&[], true, Decision::Stop);
        assert_eq!(cmd(&r.cycle(&[], true, Decision::Stop)), Command::Heartbeat);
        assert_eq!(r.sup.acks_unmatched(), 0);
    }

    #[test]
    fn an_ack_naming_a_set_limit_never_sent_does_not_acknowledge_the_range() {
        let mut r = Rig::new();
        r.cycle(&[], true, Decision::Stop);
        // From here every ACK names the frame after the one it answers, which is not sent yet
        // when the ACK arrives: the range is never acknowledged and no move goes out.
        r.ack_seq_offset = 1;
        r.cycle(&[ConsoleCommand::Arm], true, Decision::Stop);
        for _ in 0..20 {
            let out = r.cycle(&[], true, mv(Left));
            assert!(!moving(&out));
        }
        assert!(r.sup.faults().contains(ControllerFaults::LIMIT_NOT_ACKED));
    }

    #[test]
    fn a_robot_that_never_reports_its_pose_never_gets_a_move() {
        let mut r = Rig::new();
        r.sends_status = false;
        r.cycle(&[ConsoleCommand::Arm], true, Decision::Stop);
        for _ in 0..30 {
            let out = r.cycle(&[], true, mv(Left));
            assert!(!moving(&out));
            assert!(out.robot_stale);
        }
        // Alive all along (its ACKs come in time): not a fault, only no motion.
        assert!(r.sup.faults().is_empty(), "{:?}", r.sup.faults());
        // Once it reports its pose it moves.
        r.sends_status = true;
        let moved = (0..10).any(|_| moving(&r.cycle(&[], true, mv(Left))));
        assert!(moved);
    }

    #[test]
    fn a_silent_robot_is_flagged_stale() {
        let mut r = Rig::new();
        r.armed_and_tracking();
        assert!(!r.cycle(&[], true, mv(Left)).robot_stale);
        r.robot_online = false;
        let mut stale = false;
        for _ in 0..6 {
            stale |= r.cycle(&[], true, mv(Left)).robot_stale;
        }
        assert!(stale);
    }

    #[test]
    fn config_validation_names_the_key() {
        let c = SafetyConfig {
            robot_reply_timeout_us: 5,
            ..SafetyConfig::default()
        };
        assert_eq!(
            c.validate().unwrap_err().key,
            "safety.robot_reply_timeout_us"
        );
        let c = SafetyConfig {
            max_speed: 0,
            ..SafetyConfig::default()
        };
        assert_eq!(c.validate().unwrap_err().key, "safety.max_speed");
        let mut c = SafetyConfig::default();
        c.limits.tilt_mdeg = (5_000, -5_000);
        assert_eq!(c.validate().unwrap_err().key, "safety.limits.tilt_mdeg");
        c.limits.tilt_mdeg = (5_000, 5_000);
        assert!(
            c.validate().is_ok(),
            "an empty range on one axis is allowed"
        );
        assert!(SafetyConfig::default().validate().is_ok());
    }
}
