//! The view stage: the surgeon's posture and the tip give the activity, the goodness of the
//! view; the activity drives the attractor model that explores the desired view `x` (or the
//! baseline's fixed or taught target).

use autoscope_protocol::console::{Event, EventCode, SupervisorState};
use autoscope_protocol::sensor::{ErgoSample, JOINTS};
use rand_core::RngCore;

use super::perception::Perception;
use super::{Controller, Events, ViewMode};
use crate::activity::{ActivityFlags, ActivityReport, PostureSample, TipObservation, ViewGeometry};

/// What the view stage hands on.
#[derive(Debug, Clone, Copy)]
pub(super) struct View {
    /// The activity and its factors.
    pub activity: ActivityReport,
    /// The desired view `x = (xL, yL, d)`.
    pub desired: [f32; 3],
    /// The ergonomic sensor's data is stale.
    pub sensor_stale: bool,
    /// The sensor's sample this cycle had no valid joint.
    pub sensor_invalid: bool,
}

impl<'m, R: RngCore> Controller<'m, R> {
    /// Takes the cycle's ergonomic sample, converted to the activity estimator's, for the
    /// view stage; returns whether it had no valid joint.
    pub(super) fn take_sensor(
        &mut self,
        now_us: u64,
        sensor: Option<(u64, ErgoSample)>,
        events: &mut Events,
    ) -> bool {
        // Sensor samples: convert the wire format to the activity estimator's.
        let mut posture = None;
        let mut sensor_invalid = false;
        if let Some((received_us, s)) = sensor {
            let mut angles = [0i32; JOINTS];
            for (a, v) in angles.iter_mut().zip(s.angles_cdeg) {
                *a = i32::from(v);
            }
            posture = Some(PostureSample::from_centidegrees(
                received_us,
                angles,
                s.valid_mask,
            ));
            if self.sensor_stale_reported {
                self.sensor_stale_reported = false;
                self.push_event(
                    events,
                    Event {
                        time_us: now_us,
                        code: EventCode::SensorRestored,
                        value: 0,
                    },
                );
            }
            self.sensor_seen = true;
            sensor_invalid = s.valid_mask == 0;
        }
        if posture.is_some() {
            self.pending_sensor = posture;
        }
        sensor_invalid
    }

    /// The activity and the desired view from what perception saw.
    pub(super) fn view(
        &mut self,
        now_us: u64,
        seen: &Perception,
        sensor_invalid: bool,
        events: &mut Events,
    ) -> View {
        let (tip, new_frame, consistent) = (seen.tip, seen.new_frame, seen.consistent);
        let tip_xyz = seen.tip_xyz();
        let view = ViewGeometry {
            width: self.config.eye_width as f32,
            height: self.config.eye_height as f32,
            max_disp: f32::from(self.config.tip.max_disp),
        };
        let obs = tip.map(|(_, p, conf)| TipObservation {
            x: p[0],
            y: p[1],
            d: p[2],
            confidence: conf,
        });
        let pending = self.pending_sensor.take();
        let activity = self
            .activity
            .update(now_us, pending.as_ref(), obs.as_ref(), view);
        let stale = activity.flags.contains(ActivityFlags::SENSOR_STALE);
        if stale && !self.sensor_stale_reported {
            self.sensor_stale_reported = true;
            self.push_event(
                events,
                Event {
                    time_us: now_us,
                    code: EventCode::SensorStale,
                    value: -1,
                },
            );
        }
        let desired = match self.config.mode {
            ViewMode::Fixed(t) => t,
            ViewMode::Attractor if new_frame => {
                // The frame interval in seconds (0 on the first frame).
                let dt_s = self
                    .last_view_us
                    .map_or(0.0, |t| now_us.saturating_sub(t) as f32 * 1e-6);
                self.last_view_us = Some(now_us);
                self.habituation
                    .observe(&self.potential, tip_xyz, activity.activity, dt_s);
                let drive = self.habituation.explorer_activity(activity.activity, dt_s);
                self.explorer.step_scaled(
                    &self.potential,
                    &self.habituation.scales(),
                    drive,
                    &mut self.rng,
                )
            }
            ViewMode::Attractor => self.explorer.state(),
            ViewMode::Teach => {
                let armed = matches!(
                    self.supervisor.state(),
                    SupervisorState::ArmedIdle
                        | SupervisorState::Tracking
                        | SupervisorState::Holding
                );
                if !armed {
                    self.taught = None;
                } else if self.taught.is_none()
                    && new_frame
                    && consistent
                    && self.depth_fresh
                    && let Some(p) = tip_xyz
                {
                    self.taught = Some(p);
                }
                // Until a view is taught the tip is where it should be: no motion.
                self.taught
                    .or(tip_xyz)
                    .unwrap_or_else(|| self.explorer.state())
            }
        };

        View {
            activity,
            desired,
            sensor_stale: stale,
            sensor_invalid,
        }
    }
}
