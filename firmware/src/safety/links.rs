//! What arrives on the links: console commands (arm, disarm, emergency stop) and the robot's
//! replies (ACK, NACK, STATUS), with the checks they carry (faults, limits, uncommanded motion).

use autoscope_protocol::MessageType;
use autoscope_protocol::console::{ConsoleCommand, ControllerFaults, EventCode, SupervisorState};
use autoscope_protocol::robot::{
    Direction, LimitFlags, Limits, NackReason, Reply, RobotFaults, Status,
};

use super::{SENT_HISTORY, Supervisor};

impl Supervisor {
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

    pub(super) fn handle_console(&mut self, now: u64, console: &[ConsoleCommand]) {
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

    pub(super) fn handle_reply(&mut self, now: u64, reply: &Reply) {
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

    /// Records a move commanded on `axis` with `sign` along its coordinate: a move from
    /// standing, or a reversal, starts the check against the command anew.
    pub(super) fn commanded(&mut self, axis: usize, sign: i8, now: u64) {
        let Some(moved) = self.axis_moved_us.get_mut(axis) else {
            return;
        };
        let recent = moved.is_some_and(|t| now.saturating_sub(t) <= self.config.settle_us);
        if !recent || self.axis_sign[axis] != sign {
            self.axis_reach[axis] = None;
            self.axis_against_from_us[axis] = if recent && self.axis_sign[axis] != 0 {
                now.saturating_add(self.config.settle_us)
            } else {
                now
            };
        }
        *moved = Some(now);
        self.axis_sign[axis] = sign;
    }

    /// Uncommanded motion: a joint not commanded for `settle_us` must hold its pose within
    /// `drift_tolerance`; a joint commanded to move must not come back against its command
    /// by more than `drift_tolerance` from the farthest it has come (after a reversal, once
    /// it has had `settle_us` to brake), since a drift on a commanded joint hides from the
    /// first check; and a robot none of whose joints may move must not report motion.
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
                let sign = self.axis_sign[ax];
                if sign != 0 && now >= self.axis_against_from_us[ax] {
                    let along = i64::from(p) * i64::from(sign);
                    let reach = self.axis_reach[ax].map_or(along, |r| r.max(along));
                    self.axis_reach[ax] = Some(reach);
                    if reach - along > i64::from(self.config.drift_tolerance) {
                        drifted = Some(ax as i32);
                    }
                }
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
}
