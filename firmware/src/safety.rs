//! The safety supervisor: the only code that can emit a robot motion command.
//!
//! It owns the arm/disarm state, the watchdogs (frame age, robot reply age), the tracking-loss
//! policy, the SET_LIMIT envelope and the emergency stop. Each cycle it emits exactly one robot
//! frame, so the robot always hears from the controller ("proof of life"): the current move
//! while moving, STOP while a stop is not yet acknowledged, SET_LIMIT while the range is not
//! yet acknowledged, and HEARTBEAT otherwise.
//!
//! | state | entered when | robot frame |
//! |---|---|---|
//! | Disarmed | start, DISARM | STOP until acked, then HEARTBEAT |
//! | ArmedIdle | ARM (clears latched faults and e-stop) | SET_LIMIT until acked, then HEARTBEAT |
//! | Tracking | N consecutive consistent, fresh frames | the selected move, checked; else STOP |
//! | Holding | track lost, frame stale | STOP until acked, then HEARTBEAT |
//! | Fault | robot silent > timeout, robot fault, pose outside limits, SET_LIMIT not acked | STOP until acked, then HEARTBEAT; latched until ARM |
//! | EmergencyStopped | EMERGENCY_STOP | STOP until acked, then HEARTBEAT; latched until ARM |
//!
//! A move is sent only in Tracking, with a valid tip this cycle, a fresh frame, a fresh robot
//! reply, not toward a limit the robot reports reached (or NACKed as reached), and not longer
//! than the maximum continuous move time.

use autoscope_protocol::console::{ControllerFaults, Event, EventCode, SupervisorState};
use autoscope_protocol::robot::{
    Command, Direction, LimitFlags, Limits, NackReason, Reply, RobotFaults, Status,
};
use autoscope_protocol::{MessageType, console::ConsoleCommand};

use crate::control::{Decision, RangeError, check_range};

/// Capacity of the events one cycle can report.
pub const MAX_EVENTS: usize = 8;

/// Parameters of the supervisor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SafetyConfig {
    /// The frame period, us (5 ms..=200 ms).
    pub frame_period_us: u64,
    /// A frame older than this many periods stops the robot (1..=10; default 2).
    pub max_frame_age_periods: u32,
    /// No robot reply for this long: STOP and fault, us (10 ms..=1 s; default 100 ms).
    pub robot_reply_timeout_us: u64,
    /// Consecutive consistent frames before tracking (re)starts (1..=60).
    pub resume_frames: u32,
    /// Longest continuous move before a forced stop, us (100 ms..=30 s).
    pub max_move_us: u64,
    /// SET_LIMIT must be acknowledged within this time after arming, us (10 ms..=5 s).
    pub limit_ack_timeout_us: u64,
    /// The movable range sent with SET_LIMIT.
    pub limits: Limits,
    /// Tolerance on pan/tilt (millidegrees) and insertion (micrometres) when the robot's
    /// pose is re-checked against the limits (0..=10000).
    pub limit_tolerance: i32,
}

impl Default for SafetyConfig {
    fn default() -> Self {
        Self {
            frame_period_us: 33_333,
            max_frame_age_periods: 2,
            robot_reply_timeout_us: 100_000,
            resume_frames: 5,
            max_move_us: 4_000_000,
            limit_ack_timeout_us: 500_000,
            limits: Limits {
                pan_mdeg: (-40_000, 40_000),
                tilt_mdeg: (-30_000, 30_000),
                insertion_um: (30_000, 150_000),
            },
            limit_tolerance: 500,
        }
    }
}

impl SafetyConfig {
    /// Checks every field against its documented range.
    pub fn validate(&self) -> Result<(), RangeError> {
        check_range(
            "safety.frame_period_us",
            self.frame_period_us as f64,
            5e3,
            2e5,
        )?;
        check_range(
            "safety.max_frame_age_periods",
            self.max_frame_age_periods.into(),
            1.0,
            10.0,
        )?;
        check_range(
            "safety.robot_reply_timeout_us",
            self.robot_reply_timeout_us as f64,
            1e4,
            1e6,
        )?;
        check_range("safety.resume_frames", self.resume_frames.into(), 1.0, 60.0)?;
        check_range("safety.max_move_us", self.max_move_us as f64, 1e5, 3e7)?;
        check_range(
            "safety.limit_ack_timeout_us",
            self.limit_ack_timeout_us as f64,
            1e4,
            5e6,
        )?;
        check_range(
            "safety.limit_tolerance",
            self.limit_tolerance.into(),
            0.0,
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

/// What the rest of the cycle tells the supervisor.
#[derive(Debug, Clone, Copy)]
pub struct SupervisorInputs<'a> {
    /// Controller time, us.
    pub now_us: u64,
    /// Console commands received since the last cycle.
    pub console: &'a [ConsoleCommand],
    /// Robot replies received since the last cycle, oldest first.
    pub robot: &'a [Reply],
    /// Age of the newest frame, us (`None`: no frame yet).
    pub frame_age_us: Option<u64>,
    /// A new frame was processed this cycle.
    pub new_frame: bool,
    /// The tip of interest was measured this cycle.
    pub tip_valid: bool,
    /// The tip is consistent with the previous frame (same instrument, plausible motion).
    pub tip_consistent: bool,
    /// What command selection asks for.
    pub request: Decision,
}

/// What the supervisor decided.
#[derive(Debug, Clone)]
pub struct SupervisorOutput {
    /// The one robot frame of this cycle and its sequence number.
    pub robot: (Command, u16),
    /// The state after this cycle.
    pub state: SupervisorState,
    /// Events of this cycle.
    pub events: heapless::Vec<Event, MAX_EVENTS>,
    /// The move was refused or cut short: command selection must forget its move.
    pub halted: bool,
    /// The robot's newest status is older than the reply timeout (or missing).
    pub robot_stale: bool,
    /// The frame is older than allowed.
    pub frame_stale: bool,
    /// A limit is reported reached.
    pub limit_reached: bool,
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
    /// SET_LIMIT sent at this seq, waiting for its ACK since `limit_sent_us`.
    limit_pending: Option<(u16, u64)>,
    limits_acked: bool,
    last_reply_us: Option<u64>,
    armed_at_us: u64,
    status: Option<Status>,
    nacked_limits: LimitFlags,
    consistent: u32,
    moving: Option<(Direction, u64)>,
    events_dropped: u32,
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
            limit_pending: None,
            limits_acked: false,
            last_reply_us: None,
            armed_at_us: 0,
            status: None,
            nacked_limits: LimitFlags::empty(),
            consistent: 0,
            moving: None,
            events_dropped: 0,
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

    fn is_armed(&self) -> bool {
        matches!(
            self.state,
            SupervisorState::ArmedIdle | SupervisorState::Tracking | SupervisorState::Holding
        )
    }

    fn event(
        &mut self,
        out: &mut heapless::Vec<Event, MAX_EVENTS>,
        now: u64,
        code: EventCode,
        value: i32,
    ) {
        let e = Event {
            time_us: now,
            code,
            value,
        };
        if out.push(e).is_err() {
            self.events_dropped = self.events_dropped.saturating_add(1);
        }
    }

    fn begin_stop(&mut self) {
        if self.stop_pending.is_none() {
            self.stop_pending = Some(self.next_seq);
        }
        self.moving = None;
    }

    fn enter(
        &mut self,
        state: SupervisorState,
        out: &mut heapless::Vec<Event, MAX_EVENTS>,
        now: u64,
    ) {
        if state == self.state {
            return;
        }
        let leaving_tracking = self.state == SupervisorState::Tracking;
        self.state = state;
        match state {
            SupervisorState::Tracking => {
                if !leaving_tracking {
                    self.event(out, now, EventCode::TrackRegained, 0);
                }
            }
            SupervisorState::ArmedIdle => {}
            _ => self.begin_stop(),
        }
    }

    fn fault(
        &mut self,
        fault: ControllerFaults,
        code: EventCode,
        value: i32,
        out: &mut heapless::Vec<Event, MAX_EVENTS>,
        now: u64,
    ) {
        if !self.faults.contains(fault) {
            self.faults |= fault;
            self.event(out, now, code, value);
        }
        self.enter(SupervisorState::Fault, out, now);
    }

    fn arm(&mut self, now: u64, out: &mut heapless::Vec<Event, MAX_EVENTS>) {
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
        self.event(out, now, EventCode::Armed, 0);
    }

    fn handle_reply(
        &mut self,
        now: u64,
        reply: &Reply,
        out: &mut heapless::Vec<Event, MAX_EVENTS>,
    ) {
        self.last_reply_us = Some(now);
        match *reply {
            Reply::Ack { seq, acked } => match acked {
                MessageType::StopManipulation => {
                    if let Some(first) = self.stop_pending
                        && seq.wrapping_sub(first) < 0x8000
                    {
                        self.stop_pending = None;
                        self.event(out, now, EventCode::StopAcknowledged, 0);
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
            },
            Reply::Nack { acked, reason, .. } => {
                self.event(out, now, EventCode::RobotNack, reason as i32);
                if reason == NackReason::LimitReached
                    && let Some(d) = Direction::ALL.into_iter().find(|d| {
                        Command::Move {
                            direction: *d,
                            speed: 1,
                        }
                        .msg_type()
                            == acked
                    })
                {
                    self.nacked_limits |= d.limit_flag();
                    self.event(out, now, EventCode::LimitReached, d as i32);
                }
                if self.moving.is_some() {
                    self.begin_stop();
                }
            }
            Reply::Status(s) => self.handle_status(now, s, out),
        }
    }

    fn handle_status(&mut self, now: u64, s: Status, out: &mut heapless::Vec<Event, MAX_EVENTS>) {
        // A reached limit is remembered until the robot reports it cleared.
        self.nacked_limits &= s.limits_reached;
        self.status = Some(s);
        if !self.is_armed() {
            return;
        }
        let serious = RobotFaults::DRIVE | RobotFaults::ESTOP | RobotFaults::JOINT_LIMIT;
        if s.faults.intersects(serious) {
            self.fault(
                ControllerFaults::ROBOT_FAULT,
                EventCode::RobotFault,
                i32::from(s.faults.bits()),
                out,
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
                self.enter(SupervisorState::ArmedIdle, out, now);
                self.begin_stop();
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
                    out,
                    now,
                );
            }
        }
    }

    /// Limits the robot reports reached, or refused a move into.
    pub fn reached_limits(&self) -> LimitFlags {
        self.status
            .map_or(LimitFlags::empty(), |s| s.limits_reached)
            | self.nacked_limits
    }

    fn take_seq(&mut self) -> u16 {
        let s = self.next_seq;
        self.next_seq = self.next_seq.wrapping_add(1);
        s
    }

    /// One supervisor cycle.
    pub fn step(&mut self, inp: &SupervisorInputs<'_>) -> SupervisorOutput {
        let now = inp.now_us;
        let mut events = heapless::Vec::new();
        let mut halted = false;

        for cmd in inp.console {
            match cmd {
                ConsoleCommand::EmergencyStop => {
                    if self.state != SupervisorState::EmergencyStopped {
                        self.event(&mut events, now, EventCode::EmergencyStop, 0);
                    }
                    self.enter(SupervisorState::EmergencyStopped, &mut events, now);
                    self.begin_stop();
                    halted = true;
                }
                ConsoleCommand::Disarm => {
                    if self.state != SupervisorState::Disarmed {
                        self.event(&mut events, now, EventCode::Disarmed, 0);
                    }
                    self.enter(SupervisorState::Disarmed, &mut events, now);
                    self.begin_stop();
                    halted = true;
                }
                ConsoleCommand::Arm => self.arm(now, &mut events),
                _ => {}
            }
        }
        for reply in inp.robot {
            self.handle_reply(now, reply, &mut events);
        }

        // Watchdogs.
        let reply_age = self
            .last_reply_us
            .map(|t| now.saturating_sub(t))
            .unwrap_or(u64::MAX);
        let robot_stale = reply_age > self.config.robot_reply_timeout_us;
        if self.is_armed() {
            let since_arm = now.saturating_sub(self.armed_at_us);
            if reply_age.min(since_arm) > self.config.robot_reply_timeout_us {
                let ms = (reply_age.min(since_arm) / 1000).min(i32::MAX as u64) as i32;
                self.fault(
                    ControllerFaults::ROBOT_TIMEOUT,
                    EventCode::RobotTimeout,
                    ms,
                    &mut events,
                    now,
                );
            }
        }
        let max_age = self
            .config
            .frame_period_us
            .saturating_mul(u64::from(self.config.max_frame_age_periods));
        let frame_stale = inp.frame_age_us.is_none_or(|a| a > max_age);

        // Limits must be acknowledged soon after arming.
        if self.state == SupervisorState::ArmedIdle
            && !self.limits_acked
            && let Some((_, sent)) = self.limit_pending
            && now.saturating_sub(sent) > self.config.limit_ack_timeout_us
        {
            self.fault(
                ControllerFaults::LIMIT_NOT_ACKED,
                EventCode::RobotFault,
                0,
                &mut events,
                now,
            );
        }

        // Tracking-loss policy.
        if inp.tip_valid && inp.tip_consistent && !frame_stale {
            if inp.new_frame {
                self.consistent = self.consistent.saturating_add(1);
            }
        } else if !inp.tip_valid || frame_stale {
            self.consistent = 0;
        }
        match self.state {
            SupervisorState::ArmedIdle | SupervisorState::Holding
                if self.limits_acked && self.consistent >= self.config.resume_frames =>
            {
                self.enter(SupervisorState::Tracking, &mut events, now);
            }
            SupervisorState::Tracking if frame_stale => {
                let age = inp.frame_age_us.unwrap_or(u64::MAX) / 1000;
                self.event(
                    &mut events,
                    now,
                    EventCode::FrameStale,
                    age.min(i32::MAX as u64) as i32,
                );
                self.enter(SupervisorState::Holding, &mut events, now);
                halted = true;
            }
            SupervisorState::Tracking if !inp.tip_valid || !inp.tip_consistent => {
                // value 0: lost; 1: inconsistent (another instrument, or a jump).
                let value = i32::from(inp.tip_valid);
                self.event(&mut events, now, EventCode::TrackLost, value);
                self.enter(SupervisorState::Holding, &mut events, now);
                halted = true;
            }
            _ => {}
        }

        // The one robot frame of this cycle.
        let mut command = Command::Heartbeat;
        if self.state == SupervisorState::Tracking {
            match inp.request {
                Decision::Move { direction, speed } => {
                    let blocked_by_limit = self.reached_limits().contains(direction.limit_flag());
                    let too_long = self.moving.is_some_and(|(d, since)| {
                        d == direction && now.saturating_sub(since) > self.config.max_move_us
                    });
                    if blocked_by_limit {
                        self.event(&mut events, now, EventCode::LimitReached, direction as i32);
                        halted = true;
                        if self.moving.is_some() {
                            self.begin_stop();
                        }
                    } else if too_long {
                        let ms = (self.config.max_move_us / 1000).min(i32::MAX as u64) as i32;
                        self.event(&mut events, now, EventCode::MaxMoveTime, ms);
                        halted = true;
                        self.begin_stop();
                    } else if robot_stale {
                        halted = true;
                        if self.moving.is_some() {
                            self.begin_stop();
                        }
                    } else {
                        // A checked move supersedes a stop that was sent but not yet
                        // acknowledged: the robot hears a command either way.
                        self.stop_pending = None;
                        if self.moving.is_none_or(|(d, _)| d != direction) {
                            self.moving = Some((direction, now));
                        }
                        command = Command::Move { direction, speed };
                    }
                }
                Decision::Stop => {
                    if self.moving.is_some() {
                        self.begin_stop();
                    }
                }
            }
        } else if self.state == SupervisorState::ArmedIdle && !self.limits_acked {
            command = Command::SetLimit(self.config.limits);
        }
        if !command.is_motion() && self.stop_pending.is_some() {
            command = Command::Stop;
        }
        let seq = self.take_seq();
        if let Command::SetLimit(_) = command
            && self.limit_pending.is_none()
        {
            self.limit_pending = Some((seq, now));
        }
        SupervisorOutput {
            robot: (command, seq),
            state: self.state,
            events,
            halted,
            robot_stale,
            frame_stale,
            limit_reached: !self.reached_limits().is_empty(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use autoscope_protocol::robot::Direction::*;

    /// A fake clock, a supervisor and a well-behaved robot that answers every frame with an
    /// ACK and a STATUS.
    struct Rig {
        now: u64,
        sup: Supervisor,
        replies: heapless::Vec<Reply, 4>,
        status: Status,
        robot_online: bool,
        sent: heapless::Vec<Command, 512>,
    }

    const PERIOD: u64 = 33_333;

    impl Rig {
        fn new() -> Self {
            Self {
                now: 0,
                sup: Supervisor::new(SafetyConfig::default()),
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
                sent: heapless::Vec::new(),
            }
        }

        fn cycle(
            &mut self,
            console: &[ConsoleCommand],
            tip_valid: bool,
            request: Decision,
        ) -> SupervisorOutput {
            self.cycle_with_age(console, tip_valid, request, Some(5_000))
        }

        fn cycle_with_age(
            &mut self,
            console: &[ConsoleCommand],
            tip_valid: bool,
            request: Decision,
            frame_age_us: Option<u64>,
        ) -> SupervisorOutput {
            self.now += PERIOD;
            let replies = core::mem::take(&mut self.replies);
            let out = self.sup.step(&SupervisorInputs {
                now_us: self.now,
                console,
                robot: &replies,
                frame_age_us,
                new_frame: true,
                tip_valid,
                tip_consistent: tip_valid,
                request,
            });
            let (cmd, seq) = out.robot;
            let _ = self.sent.push(cmd);
            if self.robot_online {
                let _ = self.replies.push(Reply::Ack {
                    seq,
                    acked: cmd.msg_type(),
                });
                let _ = self.replies.push(Reply::Status(self.status));
            }
            out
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

    #[test]
    fn starts_disarmed_and_stops_the_robot_first() {
        let mut r = Rig::new();
        let out = r.cycle(&[], true, mv(Left));
        assert_eq!(out.state, SupervisorState::Disarmed);
        assert_eq!(out.robot.0, Command::Stop);
        // Acked: heartbeats from then on, never a move while disarmed.
        for _ in 0..20 {
            let out = r.cycle(&[], true, mv(Left));
            assert_eq!(out.robot.0, Command::Heartbeat);
        }
    }

    #[test]
    fn arming_sends_set_limit_until_acked_then_tracks_after_n_frames() {
        let mut r = Rig::new();
        // The start-up STOP is acknowledged first.
        assert_eq!(r.cycle(&[], true, mv(Left)).robot.0, Command::Stop);
        let out = r.cycle(&[ConsoleCommand::Arm], true, mv(Left));
        assert!(has(&out, EventCode::Armed));
        assert_eq!(out.state, SupervisorState::ArmedIdle);
        assert_eq!(
            out.robot.0,
            Command::SetLimit(SafetyConfig::default().limits)
        );
        // The arm cycle is the first of N = 5 consistent frames before tracking; a move
        // goes out exactly in the cycles that are Tracking.
        let mut tracking_cycles = 0;
        for i in 0..7 {
            let out = r.cycle(&[], true, mv(Left));
            let tracking = out.state == SupervisorState::Tracking;
            assert_eq!(out.robot.0.is_motion(), tracking, "cycle {i}");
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
        assert_eq!(out.robot.0, Command::Stop);
        assert!(out.halted);
        // Four good frames are not enough...
        for _ in 0..4 {
            let out = r.cycle(&[], true, mv(Right));
            assert_eq!(out.state, SupervisorState::Holding);
            assert!(!out.robot.0.is_motion());
        }
        // ...the fifth resumes.
        let out = r.cycle(&[], true, mv(Right));
        assert_eq!(out.state, SupervisorState::Tracking);
        assert!(has(&out, EventCode::TrackRegained));
        assert!(out.robot.0.is_motion());
    }

    #[test]
    fn an_inconsistent_tip_holds_until_n_consistent_frames() {
        let mut r = Rig::new();
        r.armed_and_tracking();
        r.now += PERIOD;
        let replies = core::mem::take(&mut r.replies);
        let out = r.sup.step(&SupervisorInputs {
            now_us: r.now,
            console: &[],
            robot: &replies,
            frame_age_us: Some(5_000),
            new_frame: true,
            tip_valid: true,
            tip_consistent: false,
            request: mv(Left),
        });
        assert_eq!(out.state, SupervisorState::Holding);
        assert!(!out.robot.0.is_motion());
        assert!(
            out.events
                .iter()
                .any(|e| e.code == EventCode::TrackLost && e.value == 1)
        );
    }

    #[test]
    fn stop_is_repeated_until_acknowledged() {
        let mut r = Rig::new();
        r.armed_and_tracking();
        r.cycle(&[], true, mv(Right));
        r.robot_online = false;
        r.cycle(&[], true, Decision::Stop);
        let out = r.cycle(&[], true, Decision::Stop);
        assert_eq!(out.robot.0, Command::Stop);
        let out = r.cycle(&[], true, Decision::Stop);
        assert_eq!(out.robot.0, Command::Stop);
        r.robot_online = true;
        r.cycle(&[], true, Decision::Stop);
        let out = r.cycle(&[], true, Decision::Stop);
        assert_eq!(out.robot.0, Command::Heartbeat);
    }

    #[test]
    fn stale_frame_stops() {
        let mut r = Rig::new();
        r.armed_and_tracking();
        r.cycle(&[], true, mv(Down));
        // Two periods old is still fine, three is not.
        let out = r.cycle_with_age(&[], true, mv(Down), Some(2 * PERIOD));
        assert!(out.robot.0.is_motion());
        let out = r.cycle_with_age(&[], true, mv(Down), Some(2 * PERIOD + 1));
        assert!(out.frame_stale);
        assert!(has(&out, EventCode::FrameStale));
        assert_eq!(out.robot.0, Command::Stop);
        let out = r.cycle_with_age(&[], true, mv(Down), None);
        assert!(!out.robot.0.is_motion());
    }

    #[test]
    fn robot_silence_stops_and_faults_within_the_timeout() {
        let mut r = Rig::new();
        r.armed_and_tracking();
        r.cycle(&[], true, mv(Down));
        r.robot_online = false;
        let mut first_fault_after = None;
        for i in 1..10u64 {
            let out = r.cycle(&[], true, mv(Down));
            if out.state == SupervisorState::Fault {
                first_fault_after.get_or_insert(i * PERIOD);
                assert_eq!(out.robot.0, Command::Stop);
            }
        }
        // The last reply arrived with the cycle before silence; 100 ms timeout.
        let after = first_fault_after.unwrap();
        assert!(after > 100_000 && after <= 100_000 + 2 * PERIOD, "{after}");
        assert!(r.sup.faults().contains(ControllerFaults::ROBOT_TIMEOUT));
        // Latched: the robot coming back does not resume motion.
        r.robot_online = true;
        for _ in 0..10 {
            assert!(!r.cycle(&[], true, mv(Down)).robot.0.is_motion());
        }
        assert_eq!(r.sup.state(), SupervisorState::Fault);
    }

    #[test]
    fn emergency_stop_latches_until_rearmed() {
        let mut r = Rig::new();
        r.armed_and_tracking();
        r.cycle(&[], true, mv(Left));
        let out = r.cycle(&[ConsoleCommand::EmergencyStop], true, mv(Left));
        assert_eq!(out.state, SupervisorState::EmergencyStopped);
        assert_eq!(out.robot.0, Command::Stop);
        assert!(has(&out, EventCode::EmergencyStop));
        for _ in 0..30 {
            let out = r.cycle(&[], true, mv(Left));
            assert!(!out.robot.0.is_motion());
            assert_eq!(out.state, SupervisorState::EmergencyStopped);
        }
        // Disarm does not clear it into motion either; only ARM does.
        r.cycle(&[ConsoleCommand::Arm], true, mv(Left));
        for _ in 0..8 {
            r.cycle(&[], true, mv(Left));
        }
        assert_eq!(r.sup.state(), SupervisorState::Tracking);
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
                out.robot.0,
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
            out.robot.0,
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
        assert!(!out.robot.0.is_motion());
        assert!(has(&out, EventCode::LimitReached));
    }

    #[test]
    fn maximum_continuous_move_time() {
        let mut r = Rig::new();
        r.armed_and_tracking();
        let mut stopped_at = None;
        for i in 0..200u64 {
            let out = r.cycle(&[], true, mv(Up));
            if !out.robot.0.is_motion() {
                stopped_at = Some(i * PERIOD);
                assert!(has(&out, EventCode::MaxMoveTime));
                break;
            }
        }
        let t = stopped_at.expect("forced stop");
        assert!((4_000_000..4_000_000 + 2 * PERIOD).contains(&t), "{t}");
    }

    #[test]
    fn robot_fault_and_pose_outside_limits_are_faults() {
        let mut r = Rig::new();
        r.armed_and_tracking();
        r.status.faults = RobotFaults::DRIVE;
        r.cycle(&[], true, mv(Up));
        let out = r.cycle(&[], true, mv(Up));
        assert_eq!(out.state, SupervisorState::Fault);
        assert!(!out.robot.0.is_motion());

        let mut r = Rig::new();
        r.armed_and_tracking();
        r.status.pan_mdeg = 41_000;
        r.cycle(&[], true, mv(Up));
        let out = r.cycle(&[], true, mv(Up));
        assert_eq!(out.state, SupervisorState::Fault);
        assert!(r.sup.faults().contains(ControllerFaults::LIMIT_MISMATCH));
    }

    #[test]
    fn robot_losing_its_limits_is_re_sent_set_limit() {
        let mut r = Rig::new();
        r.armed_and_tracking();
        r.status.faults = RobotFaults::NO_LIMITS;
        r.cycle(&[], true, mv(Up));
        let out = r.cycle(&[], true, mv(Up));
        assert_eq!(out.state, SupervisorState::ArmedIdle);
        assert!(!out.robot.0.is_motion());
        r.status.faults = RobotFaults::empty();
        let out = r.cycle(&[], true, mv(Up));
        assert!(matches!(out.robot.0, Command::SetLimit(_) | Command::Stop));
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
        assert!(SafetyConfig::default().validate().is_ok());
    }
}
