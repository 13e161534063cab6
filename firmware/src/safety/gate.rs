//! The per-frame decision, [`Supervisor::step`]: the frame and reply ages, the tracking-loss
//! policy, then the requested move checked against the limits, the speed cap and the maximum
//! move time. Its stages in order: conditions -> tracking policy -> verdict of the state ->
//! the move's checks -> the one robot frame.

use autoscope_protocol::console::{EventCode, SupervisorState};
use autoscope_protocol::decision::Verdict;
use autoscope_protocol::robot::Command;

use super::{
    ConsoleLossPolicy, MotionEpisode, Supervisor, SupervisorInputs, SupervisorOutput, axis, ms,
};
use crate::control::Decision;

/// The conditions a cycle's decision reads.
#[derive(Debug, Clone, Copy)]
struct Conditions {
    /// The robot's newest STATUS is older than the reply timeout (or missing).
    robot_stale: bool,
    /// The frame is older than allowed (or there is none).
    frame_stale: bool,
    /// The console is heard, or its loss is configured not to matter.
    console_ok: bool,
}

/// What the move's checks let through.
#[derive(Debug, Clone, Copy)]
struct Checked {
    command: Command,
    /// The check that decided, when the move was asked for.
    verdict: Option<Verdict>,
    /// The move was refused or cut short.
    halted: bool,
}

impl Supervisor {
    /// One supervisor cycle: polls `inp.poll`, then decides the cycle's robot frame.
    pub fn step(&mut self, inp: &SupervisorInputs<'_>) -> SupervisorOutput {
        let now = inp.poll.now_us;
        // Whatever would make a poll send STOP makes this cycle's own frame a STOP.
        self.ingest(&inp.poll);
        let cond = self.conditions(now, inp.frame_age_us);
        let began_hold = self.tracking_policy(now, inp, cond);
        let mut halted = began_hold.is_some();
        let mut verdict = began_hold.unwrap_or_else(|| self.standing_verdict(cond));
        let mut command = Command::Heartbeat;
        if self.state == SupervisorState::Tracking {
            let checked = self.check_request(now, inp.request, cond.robot_stale);
            command = checked.command;
            verdict = checked.verdict.unwrap_or(verdict);
            halted |= checked.halted;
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
            robot_stale: cond.robot_stale,
            frame_stale: cond.frame_stale,
            limit_reached: !self.reached_limits().is_empty(),
            verdict,
        }
    }

    /// The ages this cycle's decision reads; a motion episode rested long enough ends.
    fn conditions(&mut self, now: u64, frame_age_us: Option<u64>) -> Conditions {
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
        let frame_stale = frame_age_us.is_none_or(|a| a > max_age);
        if self
            .motion
            .is_some_and(|m| now.saturating_sub(m.last_move_us) > self.config.move_rest_us)
        {
            self.motion = None;
        }
        let console_ok =
            self.config.console_loss == ConsoleLossPolicy::Continue || !self.console_lost;
        Conditions {
            robot_stale,
            frame_stale,
            console_ok,
        }
    }

    /// The tracking-loss policy: counts the consistent frames, resumes Tracking after enough,
    /// and holds when the frame is stale or the tip lost. Returns the verdict of a hold that
    /// began this cycle.
    fn tracking_policy(
        &mut self,
        now: u64,
        inp: &SupervisorInputs<'_>,
        cond: Conditions,
    ) -> Option<Verdict> {
        let (frame_stale, console_ok) = (cond.frame_stale, cond.console_ok);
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
                began_hold = Some(Verdict::FrameStale);
            }
            SupervisorState::Tracking if !inp.tip_valid || !inp.tip_consistent => {
                // value 0: lost; 1: inconsistent (another instrument, or a jump).
                let value = i32::from(inp.tip_valid);
                self.event(now, EventCode::TrackLost, value);
                self.enter(SupervisorState::Holding, now);
                began_hold = Some(if inp.tip_valid {
                    Verdict::TipInconsistent
                } else {
                    Verdict::TrackLost
                });
            }
            _ => {}
        }
        began_hold
    }

    /// The check that decides the frame when no move is checked: the state's.
    fn standing_verdict(&self, cond: Conditions) -> Verdict {
        let console_ok = cond.console_ok;
        match self.state {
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
        }
    }

    /// In Tracking: the requested move checked against the limits the robot reports, the
    /// maximum move time, the reply age and the speed cap; a stop request ends a move.
    fn check_request(&mut self, now: u64, request: Decision, robot_stale: bool) -> Checked {
        let mut command = Command::Heartbeat;
        let mut verdict = None;
        let mut halted = false;
        match request {
            Decision::Move { direction, speed } => {
                let speed = speed.min(self.config.max_speed);
                let blocked_by_limit = self.reached_limits().contains(direction.limit_flag());
                let too_long = self
                    .motion
                    .is_some_and(|m| now.saturating_sub(m.since_us) > self.config.max_move_us);
                if blocked_by_limit {
                    self.event(now, EventCode::LimitReached, direction as i32);
                    verdict = Some(Verdict::LimitReached);
                    halted = true;
                    if self.last_sent_motion {
                        self.begin_stop(now);
                    }
                } else if too_long {
                    self.event(now, EventCode::MaxMoveTime, ms(self.config.max_move_us));
                    verdict = Some(Verdict::MaxMoveTime);
                    halted = true;
                    self.motion = None;
                    self.enter(SupervisorState::Holding, now);
                } else if robot_stale || speed == 0 {
                    verdict = Some(if robot_stale {
                        Verdict::RobotStale
                    } else {
                        Verdict::ZeroSpeed
                    });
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
                    self.commanded(axis(direction), direction.joint_sign(), now);
                    command = Command::Move { direction, speed };
                    verdict = Some(Verdict::Passed);
                }
            }
            Decision::Stop => {
                if self.last_sent_motion {
                    self.begin_stop(now);
                }
            }
        }
        Checked {
            command,
            verdict,
            halted,
        }
    }
}
