//! The stop conditions that need no image, checked at every poll: robot silence, an
//! unacknowledged STOP or SET_LIMIT, a silent console, and the clock stepping back.

use autoscope_protocol::console::{ControllerFaults, EventCode, SupervisorState};
use autoscope_protocol::robot::Command;

use super::{ConsoleLossPolicy, PollInputs, SupervisedCommand, Supervisor, ms};

impl Supervisor {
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

    pub(super) fn ingest(&mut self, inp: &PollInputs<'_>) {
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
        self.axis_against_from_us.iter_mut().for_each(b);
        if let Some((_, t)) = self.limit_pending.as_mut() {
            b(t);
        }
        if let Some(m) = self.motion.as_mut() {
            b(&mut m.since_us);
            b(&mut m.last_move_us);
        }
        b(&mut self.armed_at_us);
    }
}
