//! The outputs: the robot frame the gate decided, the telemetry and the decision record, built
//! in one place from the stages' results and the runtime's timing.

use autoscope_protocol::console::{
    ACTIVITY_SCALE, ControllerMessage, POSITION_SCALE, Telemetry, TelemetryFlags,
};
use autoscope_protocol::decision::{DecisionRecord, NO_WELL, SCORE_SCALE, TipFlags, TipSource};
use autoscope_protocol::robot::Command;
use rand_core::RngCore;

use super::decision::Choice;
use super::perception::Perception;
use super::view::View;
use super::{Controller, Events, Inputs, MAX_CONSOLE_REPLIES, Outputs, ViewMode};
use crate::activity::ActivityFlags;
use crate::control::Decision;
use crate::safety::SupervisorOutput;

/// The stages' results a cycle reports.
pub(super) struct Stages {
    /// Perception's.
    pub seen: Perception,
    /// The view stage's.
    pub view: View,
    /// Command selection's.
    pub choice: Choice,
    /// The supervisor's (its events already taken into the cycle's).
    pub gate: SupervisorOutput,
}

impl<'m, R: RngCore> Controller<'m, R> {
    /// The cycle's outputs.
    pub(super) fn report(
        &mut self,
        now_us: u64,
        inputs: &Inputs<'_>,
        stages: Stages,
        events: Events,
        replies: heapless::Vec<ControllerMessage, MAX_CONSOLE_REPLIES>,
    ) -> Outputs {
        let Stages {
            seen,
            view,
            choice,
            gate: sup,
        } = stages;
        let tip_xyz = seen.tip_xyz();
        let Perception {
            new_frame,
            consistent,
            depth_gated,
            tip,
            tip_source,
            external_depth,
            track: track_out,
            ..
        } = seen;
        let View {
            activity,
            desired,
            sensor_stale: stale,
            sensor_invalid,
        } = view;
        let Choice {
            error,
            request,
            reason,
        } = choice;
        let mut flags = TelemetryFlags::DESIRED_VALID;
        flags.set(TelemetryFlags::TIP_VALID, tip.is_some());
        flags.set(
            TelemetryFlags::SENSOR_MISSING,
            activity.flags.contains(ActivityFlags::SENSOR_MISSING) || !self.sensor_seen,
        );
        flags.set(TelemetryFlags::SENSOR_STALE, stale);
        flags.set(
            TelemetryFlags::SENSOR_INVALID,
            sensor_invalid || activity.flags.contains(ActivityFlags::SENSOR_INVALID),
        );
        flags.set(TelemetryFlags::ROBOT_STALE, sup.robot_stale);
        flags.set(TelemetryFlags::FRAME_STALE, sup.frame_stale);
        flags.set(TelemetryFlags::LIMIT_REACHED, sup.limit_reached);
        flags.set(TelemetryFlags::EXTERNAL_DEPTH, external_depth);
        flags.set(
            TelemetryFlags::BASELINE,
            !matches!(self.config.mode, ViewMode::Attractor),
        );
        let capacity = self.last_track.is_some_and(|t| {
            let c = t.conditions;
            c.labels_exhausted || c.runs_exhausted
        });
        flags.set(TelemetryFlags::TRACK_CAPACITY, capacity);
        self.last_flags = flags;

        let fixed = |v: f32| (v * POSITION_SCALE as f32) as i32;
        let sent = sup.robot.command();
        let (command, speed) = match sent {
            Command::Move { speed, .. } => (Some(sent.msg_type()), speed),
            c => (Some(c.msg_type()), 0),
        };
        let telemetry = Telemetry {
            cycle: self.cycle,
            time_us: now_us,
            state: sup.state,
            command,
            speed,
            flags,
            tip: tip_xyz.map_or([0; 3], |p| p.map(fixed)),
            desired: desired.map(fixed),
            activity: (activity.activity.clamp(0.0, 1.0) * f32::from(ACTIVITY_SCALE)) as u16,
            instruments: self.last_track.map_or(0, |t| t.n_instruments),
            cycle_us: inputs.timing.cycle_us,
            deadline_misses: inputs.timing.deadline_misses,
            frames_dropped: self
                .frames_rejected
                .saturating_add(inputs.timing.frames_dropped),
        };
        let mut tip_flags = TipFlags::empty();
        tip_flags.set(TipFlags::NEW_FRAME, new_frame);
        tip_flags.set(TipFlags::CONSISTENT, consistent);
        tip_flags.set(TipFlags::DEPTH_FRESH, self.depth_fresh);
        tip_flags.set(TipFlags::DEPTH_GATED, depth_gated);
        tip_flags.set(TipFlags::FRAME_UNUSED, inputs.frame.is_some() && !new_frame);
        let score = |v: f32| (v.clamp(0.0, 1.0) * f32::from(SCORE_SCALE) + 0.5) as u8;
        // Saturated, and 0 for a NaN (`as` maps it so).
        let error_fixed = |v: f32| (v * POSITION_SCALE as f32) as i16;
        let decision = DecisionRecord {
            cycle: self.cycle,
            time_us: now_us,
            state: sup.state,
            tip: telemetry.tip,
            tip_source: if tip.is_some() {
                tip_source
            } else {
                TipSource::None
            },
            tip_flags,
            desired: telemetry.desired,
            well: match self.config.mode {
                ViewMode::Attractor => self
                    .potential
                    .strongest_well(desired)
                    .map_or(NO_WELL, |(i, _)| i as u8),
                _ => NO_WELL,
            },
            activity: telemetry.activity,
            factors: [
                score(activity.posture_score),
                score(activity.depth_score),
                score(activity.tracking_score),
            ],
            activity_flags: (activity.flags.0 & 0xFF) as u8,
            error: error.map_or([0; 3], |e| [e.dx, e.dy, e.dz].map(error_fixed)),
            choice: match request {
                Decision::Move { direction, speed } => {
                    Some(Command::Move { direction, speed }.msg_type())
                }
                Decision::Stop => None,
            },
            reason,
            verdict: sup.verdict,
            faults: self.supervisor.faults(),
            command: sent.msg_type(),
            speed,
        };
        Outputs {
            robot: sup.robot,
            telemetry,
            events,
            console_replies: replies,
            tip: tip_xyz,
            desired,
            activity,
            track: track_out,
            decision,
        }
    }
}
