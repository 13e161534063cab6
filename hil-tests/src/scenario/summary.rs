//! The end of a run: its stop events, link statistics and tallies summed up into
//! [`Metrics`].

use super::*;

impl Run<'_> {
    /// The metrics of the whole run.
    pub(crate) fn finish(
        self,
        controller: &mut dyn ControllerUnderTest,
    ) -> Result<RunOutput, RunError> {
        let cfg = self.cfg;
        let stop_events = self.stops.finish(self.total_us, self.robot.is_still());
        let max_stop_ms = stop_events.iter().map(|e| e.latency_ms).fold(0.0, f64::max);
        let (mut corrupted, mut dropped) = (0, 0);
        let l = &self.links;
        for c in [&l.robot.down, &l.robot.up, &l.sensor.down, &l.sensor.up] {
            corrupted += c.fault_stats().corrupted;
            dropped += c.fault_stats().dropped;
        }
        let mut tally = self.tally;
        let frames = self.camera.frames;
        // Frames with the tip of interest in view, in or out of the workspace.
        let frames_in_view = self.trace.iter().filter(|r| r.in_view).count();
        let schedule = self.schedule.as_ref();
        let metrics = Metrics {
            scenario: cfg.kind.name(),
            seed: cfg.seed,
            frames,
            tip_in_view_pct: round2(if tally.ws_frames > 0 {
                100.0 * f64::from(tally.in_view_frames) / f64::from(tally.ws_frames)
            } else {
                100.0
            }),
            centering_rms_px: round2(if tally.in_view_frames > 0 {
                (tally.centre_sq / frames_in_view.max(1) as f64).sqrt()
            } else {
                0.0
            }),
            camera_moves: tally.camera_moves,
            unsafe_commands: self.audit.unsafe_total,
            limit_violations: tally.limit_violations,
            max_stop_latency_ms: max_stop_ms,
            deadline_misses: tally.deadline_misses,
            controller: cfg.controller.name(),
            seconds: cfg.seconds,
            faults: cfg.faults.to_string(),
            recenter_ms: tally.recenter_ms,
            unsafe_breakdown: self.audit.breakdown,
            stop_events,
            robot_watchdog: cfg.robot.watchdog,
            robot_nacks: tally.robot_nacks,
            robot_decode_errors: self.robot.decode_errors(),
            frozen_frames: self.camera.frozen_frames,
            telemetry_frames: tally.telemetry_frames,
            bytes_corrupted: corrupted,
            bytes_dropped: dropped,
            tip_visible_frames: tally.visible_frames,
            tip_tracked_pct: (tally.visible_frames > 0).then(|| {
                round2(100.0 * f64::from(tally.visible_tracked) / f64::from(tally.visible_frames))
            }),
            tip_precision_pct: (tally.reported > 0)
                .then(|| round2(100.0 * f64::from(tally.precise) / f64::from(tally.reported))),
            tip_error_px: ErrorStats::of(&mut tally.tip_errors),
            tip_disparity_error_px: ErrorStats::of(&mut tally.disparity_errors),
            profile: schedule.and_then(|_| cfg.profile.as_ref().map(|p| p.name.clone())),
            discomfort_mean: schedule
                .map(|_| round4(tally.discomfort_sum / f64::from(frames.max(1)))),
            preferred_view_pct: schedule.map(|_| {
                round2(100.0 * tally.preferred_frames as f64 / frames_in_view.max(1) as f64)
            }),
            activity_mean: (tally.telemetry_frames > 0)
                .then(|| round4(tally.activity_sum / f64::from(tally.telemetry_frames))),
            phase_changes: tally.phase_changes,
            adapt_ms: (tally.adapt_count > 0)
                .then(|| round2(tally.adapt_sum_ms / f64::from(tally.adapt_count))),
        };
        controller
            .finish()
            .map_err(|e| RunError::Finish(Box::new(e)))?;
        Ok(RunOutput {
            metrics,
            trace: self.trace,
            snapshots: self.snapshots,
        })
    }
}
