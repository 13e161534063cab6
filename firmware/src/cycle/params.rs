//! Console requests: parameters set and read, and the status report, answered by the cycle.

use autoscope_protocol::console::{
    ConsoleCommand, ControllerMessage, Event, EventCode, RefuseReason, StatusReport,
    SupervisorState,
};
pub use autoscope_protocol::params::Param;
use rand_core::RngCore;

use super::{Controller, CycleTiming, Events, MAX_CONSOLE_REPLIES, ViewMode};

impl<'m, R: RngCore> Controller<'m, R> {
    pub(super) fn hold_requests(&mut self, console: &[ConsoleCommand]) {
        for c in console {
            if matches!(
                c,
                ConsoleCommand::SetParam { .. }
                    | ConsoleCommand::GetParam { .. }
                    | ConsoleCommand::StatusRequest
            ) && self.pending_requests.push(*c).is_err()
            {
                self.events_dropped = self.events_dropped.saturating_add(1);
            }
        }
    }

    pub(super) fn handle_params(
        &mut self,
        replies: &mut heapless::Vec<ControllerMessage, MAX_CONSOLE_REPLIES>,
        events: &mut Events,
        now: u64,
        timing: CycleTiming,
    ) {
        let requests = core::mem::take(&mut self.pending_requests);
        for cmd in &requests {
            let reply = match *cmd {
                ConsoleCommand::SetParam { param, value } => match self.set_param(param, value) {
                    Ok(()) => {
                        self.push_event(
                            events,
                            Event {
                                time_us: now,
                                code: EventCode::ParamChanged,
                                value: i32::from(param),
                            },
                        );
                        ControllerMessage::ParamValue { param, value }
                    }
                    Err(reason) => ControllerMessage::ParamRefused {
                        param,
                        value,
                        reason,
                    },
                },
                ConsoleCommand::GetParam { param } => match self.get_param(param) {
                    Some(value) => ControllerMessage::ParamValue { param, value },
                    None => ControllerMessage::ParamRefused {
                        param,
                        value: 0,
                        reason: RefuseReason::UnknownParam,
                    },
                },
                ConsoleCommand::StatusRequest => ControllerMessage::Status(StatusReport {
                    state: self.supervisor.state(),
                    faults: self.supervisor.faults(),
                    uptime_us: now,
                    frames: self.frames,
                    deadline_misses: timing.deadline_misses,
                    events_dropped: self.events_dropped(),
                }),
                _ => continue,
            };
            let _ = replies.push(reply);
        }
    }

    fn get_param(&self, id: u16) -> Option<i32> {
        let c = &self.config;
        Some(match Param::from_code(id)? {
            Param::DeadBandPx => c.control.dead_band_px as i32,
            Param::DeadBandDisp => (c.control.dead_band_disp * 16.0) as i32,
            Param::MinSpeed => c.control.min_speed.into(),
            Param::MaxSpeed => c.control.max_speed.into(),
            Param::Mode => match c.mode {
                ViewMode::Attractor => 0,
                ViewMode::Fixed(_) => 1,
                ViewMode::Teach => 2,
            },
            Param::ResumeFrames => c.safety.resume_frames as i32,
            Param::MaxMoveMs => (c.safety.max_move_us / 1000) as i32,
        })
    }

    fn set_param(&mut self, id: u16, value: i32) -> Result<(), RefuseReason> {
        let param = Param::from_code(id).ok_or(RefuseReason::UnknownParam)?;
        let disarmed = self.supervisor.state() == SupervisorState::Disarmed;
        let mut control = self.config.control;
        let mut safety = self.config.safety;
        match param {
            Param::DeadBandPx => control.dead_band_px = value as f32,
            Param::DeadBandDisp => control.dead_band_disp = value as f32 / 16.0,
            Param::MinSpeed => control.min_speed = value.clamp(0, 0xFFFF) as u16,
            // The speed cap is a safety limit: it changes only while disarmed, and the
            // supervisor enforces it whatever command selection asks for.
            Param::Mode | Param::ResumeFrames | Param::MaxMoveMs | Param::MaxSpeed if !disarmed => {
                return Err(RefuseReason::NotWhileArmed);
            }
            Param::Mode => {
                self.config.mode = match value {
                    0 => ViewMode::Attractor,
                    1 => ViewMode::Fixed(self.config.centre_target()),
                    2 => ViewMode::Teach,
                    _ => return Err(RefuseReason::OutOfRange),
                };
                return Ok(());
            }
            Param::MaxSpeed => {
                control.max_speed = value.clamp(0, 0xFFFF) as u16;
                safety.max_speed = control.max_speed;
            }
            Param::ResumeFrames => safety.resume_frames = value.max(0) as u32,
            Param::MaxMoveMs => safety.max_move_us = (value.max(0) as u64) * 1000,
        }
        if value < 0 || control.validate().is_err() || safety.validate().is_err() {
            return Err(RefuseReason::OutOfRange);
        }
        self.config.control = control;
        self.config.safety = safety;
        self.selector.set_config(control);
        if !self.supervisor.set_config(safety) && safety != *self.supervisor.config() {
            return Err(RefuseReason::NotWhileArmed);
        }
        Ok(())
    }
}
