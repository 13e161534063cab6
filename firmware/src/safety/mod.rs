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
//!
//! The modules: `links` takes what arrives (console commands, robot replies and the checks they
//! carry), `watchdogs` the stop conditions of a poll, `gate` the per-frame decision in its
//! stages (conditions, tracking policy, the state's verdict, the move's checks, the one robot
//! frame), `config` the limits and timeouts.

mod config;
mod gate;
mod links;
#[cfg(test)]
mod tests;
mod watchdogs;

pub use config::{ConsoleLossPolicy, SafetyConfig};

use autoscope_protocol::console::ConsoleCommand;
use autoscope_protocol::console::{ControllerFaults, Event, EventCode, SupervisorState};
use autoscope_protocol::decision::Verdict;
use autoscope_protocol::robot::{Command, Direction, LimitFlags, Reply, Status};
use autoscope_protocol::{EncodeError, Message, encode};

use crate::control::Decision;

/// Capacity of the events one cycle can report (polls between cycles included).
pub const MAX_EVENTS: usize = 16;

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
    /// The sign along each axis's coordinate of its last commanded move (0: never moved).
    axis_sign: [i8; 3],
    /// From when each axis, while commanded, must not move against its command: at once
    /// after a move from standing or on in the same direction, `settle_us` after a reversal
    /// (the joint may first brake from the move the other way).
    axis_against_from_us: [u64; 3],
    /// The farthest each commanded axis has come along its command since the check began.
    axis_reach: [Option<i64>; 3],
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
            axis_sign: [0; 3],
            axis_against_from_us: [0; 3],
            axis_reach: [None; 3],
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
}
