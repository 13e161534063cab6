//! The tallies of a run: what the runner knows of each frame, and the counts and sums behind
//! [`Metrics`], with the scoring of each frame's view, preference and reported tip.

use super::*;

/// The scene of one frame as the camera saw it, and what the runner knows of it.
pub(crate) struct FrameTruth<'p> {
    pub(crate) t_us: u64,
    pub(crate) pose: [f64; 3],
    pub(crate) of_interest: usize,
    pub(crate) in_workspace: bool,
    /// The tip of interest's truth.
    pub(crate) ioi: Option<InstrumentTruth>,
    /// The surgeon's phase: its index, its start and its preference.
    pub(crate) phase: Option<(usize, f64, &'p crate::profile::Phase)>,
    /// The image shows the scene of now (not a frozen or repeated one).
    pub(crate) fresh_image: bool,
}

impl FrameTruth<'_> {
    /// The frame's time, s.
    pub(crate) fn t_s(&self) -> f64 {
        self.t_us as f64 * 1e-6
    }
}

/// The counts and sums behind [`Metrics`].
#[derive(Default)]
pub(crate) struct Tally {
    pub(crate) telemetry_frames: u32,
    pub(crate) tele_state: Option<SupervisorState>,
    pub(crate) ws_frames: u32,
    pub(crate) in_view_frames: u32,
    pub(crate) centre_sq: f64,
    pub(crate) recenter_ms: Option<f64>,
    pub(crate) camera_moves: u32,
    pub(crate) last_motion_cmd: Option<Command>,
    pub(crate) robot_nacks: u32,
    pub(crate) outside: bool,
    pub(crate) limit_violations: u32,
    pub(crate) deadline_misses: u32,
    // Tracking against the truth: frames showing the tip, those with a reported tip, errors.
    pub(crate) visible_frames: u32,
    pub(crate) visible_tracked: u32,
    pub(crate) reported: u32,
    pub(crate) precise: u32,
    pub(crate) tip_errors: Vec<f64>,
    pub(crate) disparity_errors: Vec<f64>,
    // The surgeon's preference: the phase in progress, its start, whether the view has been
    // preferred since, and the sums behind the scores.
    pub(crate) phase_start: Option<f64>,
    /// The phase changed and the view has not been preferred since.
    pub(crate) adapting: bool,
    pub(crate) adapt_sum_ms: f64,
    pub(crate) adapt_count: u32,
    pub(crate) phase_changes: u32,
    pub(crate) discomfort_sum: f64,
    pub(crate) preferred_frames: u32,
    /// The reported activity summed over the `telemetry_frames`.
    pub(crate) activity_sum: f64,
}

impl Tally {
    /// The surgeon's discomfort with the view and whether it is the preferred one; returns
    /// the discomfort (with a profile).
    pub(crate) fn score_preference(
        &mut self,
        cam: &CameraConfig,
        seen: &FrameTruth<'_>,
        in_view: bool,
    ) -> Option<f64> {
        let (_, a, p) = seen.phase?;
        let discomfort = crate::surgeon::discomfort(cam, seen.ioi.as_ref(), p);
        let tally = self;
        tally.discomfort_sum += discomfort;
        let pref = crate::surgeon::preferred(cam, seen.ioi.as_ref(), p);
        tally.preferred_frames += u32::from(pref && in_view);
        if pref && tally.adapting {
            tally.adapting = false;
            tally.adapt_sum_ms += (seen.t_s() - a).max(0.0) * 1e3;
            tally.adapt_count += 1;
        }
        Some(discomfort)
    }

    /// The tip of interest in view and how far from the centre; the time to recentre after a
    /// step.
    pub(crate) fn score_view(
        &mut self,
        cam: &CameraConfig,
        step_at_us: Option<u64>,
        t: u64,
        seen: &FrameTruth<'_>,
        in_view: bool,
    ) {
        let tally = self;
        if seen.in_workspace {
            tally.ws_frames += 1;
            if in_view {
                tally.in_view_frames += 1;
            }
        }
        if let Some(g) = seen.ioi.filter(|g| g.in_view) {
            let (dx, dy) = (g.x - cam.cx(), g.y - cam.cy());
            tally.centre_sq += dx * dx + dy * dy;
            if let Some(s) = step_at_us
                && t >= s
                && tally.recenter_ms.is_none()
                && (dx * dx + dy * dy).sqrt() <= 0.15 * cam.height as f64
            {
                tally.recenter_ms = Some((t - s) as f64 / 1e3);
            }
        }
    }

    /// A tip the controller reported (`reported_tip`, display px and disparity) against the
    /// truth of the frame: tracked when the tip was `tip_visible`, its error when the image
    /// was fresh.
    pub(crate) fn score_tip(
        &mut self,
        cam: &CameraConfig,
        seen: &FrameTruth<'_>,
        reported_tip: Option<[f64; 3]>,
        tip_visible: bool,
    ) {
        let tally = self;
        if tip_visible {
            tally.visible_frames += 1;
            tally.visible_tracked += u32::from(reported_tip.is_some());
        }
        if seen.fresh_image
            && let Some(tip) = reported_tip
        {
            tally.reported += 1;
            if let Some(g) = seen.ioi {
                let e = ((tip[0] - g.x) * cam.pixel_aspect).hypot(tip[1] - g.y);
                tally.precise += u32::from(e <= TIP_PRECISE_PX);
                tally.tip_errors.push(e);
                tally.disparity_errors.push((tip[2] - g.disparity).abs());
            }
        }
    }
}
