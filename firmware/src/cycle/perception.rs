//! Perception, the cycle's first stage: the frame validated, checked new, rectified and
//! tracked, and the tip of interest `x* = (xL*, yL*, d*)` measured, its depth gated.

use autoscope_protocol::console::{Event, EventCode};
use autoscope_protocol::decision::TipSource;
use rand_core::RngCore;

use super::{Controller, Events, Frame, FrameViews, TipMeasure};
use crate::image::{ImageError, Rgb8View};
use crate::track::TrackOutput;

/// Rows of the left and right views hashed to find a frame that repeats the previous one.
const HASHED_ROWS: usize = 8;

/// What perception hands on: the tip and how it was measured.
#[derive(Debug, Clone, Copy)]
pub(super) struct Perception {
    /// A new frame was accepted and processed.
    pub new_frame: bool,
    /// A frame arrived that could not be validated or rectified.
    pub frame_rejected: bool,
    /// The tip of interest: this frame's, or the last frame's when no new frame came.
    pub tip: Option<TipMeasure>,
    /// Where the tip's depth came from.
    pub tip_source: TipSource,
    /// The frame brought an external depth image.
    pub external_depth: bool,
    /// The tracker's output for a new frame.
    pub track: Option<TrackOutput>,
    /// The tip's disparity was an outlier the depth gate held back.
    pub depth_gated: bool,
    /// The tip is consistent with the previous frame's.
    pub consistent: bool,
    /// Age of the newest accepted frame, us.
    pub frame_age_us: Option<u64>,
}

impl Perception {
    /// The tip's `[x, y, d]`, without its instrument id and confidence.
    pub fn tip_xyz(&self) -> Option<[f32; 3]> {
        self.tip.map(|(_, p, _)| p)
    }
}

impl<'m, R: RngCore> Controller<'m, R> {
    /// The frame stage, with `frame` the cycle's new frame if one came.
    pub(super) fn perceive(
        &mut self,
        now_us: u64,
        frame: Option<Frame<'_>>,
        events: &mut Events,
    ) -> Perception {
        // Validate, check it is new, track, measure.
        let mut new_frame = false;
        let mut frame_rejected = false;
        let mut tip: Option<TipMeasure> = None;
        let mut measured_fresh = false;
        let mut tip_source = TipSource::None;
        let mut external_depth = false;
        let mut track_out = None;
        if let Some(f) = frame {
            let repeat = self.validate_frame(&f).map(|()| self.repeats(&f, now_us));
            match repeat {
                Err(_) => {
                    // Data that could not be validated: no tip this cycle (the supervisor
                    // holds) and the frame counts towards nothing.
                    frame_rejected = true;
                    self.reject_frame(events, now_us, f.id);
                }
                Ok(Some(reason)) => {
                    // Not a new frame: the last measurement stands until the frame-age
                    // watchdog declares it stale. One event per run of repeats.
                    if !self.repeating {
                        self.repeating = true;
                        self.push_event(
                            events,
                            Event {
                                time_us: now_us,
                                code: EventCode::FrameRepeated,
                                value: reason,
                            },
                        );
                    }
                }
                Ok(None) => {
                    // A calibrated rig's raw views are rectified before anything measures
                    // them. The sizes were checked when the controller was built and by
                    // `validate_frame`; a pair that still did not fit is rejected, never
                    // measured raw.
                    // The left view is rectified whole (the tracker reads all of it); the
                    // right stays raw here and its rows are rectified as the stereo stages
                    // ask for them (`gray_rows`): a cycle reads one band and the tip's rows.
                    let mut left_half = self.mem.rectify.as_mut().map(|r| r.take_left());
                    let rectified = match (left_half.as_mut(), f.views) {
                        (Some(r), FrameViews::Stereo { left, right }) => {
                            r.apply(&left).map(|left| Frame {
                                views: FrameViews::Stereo { left, right },
                                ..f
                            })
                        }
                        _ => Ok(f),
                    };
                    match rectified {
                        Err(_) => {
                            frame_rejected = true;
                            self.reject_frame(events, now_us, f.id);
                        }
                        Ok(f) => {
                            self.repeating = false;
                            let left = match f.views {
                                FrameViews::Stereo { left, .. } => left,
                                FrameViews::LeftDepth { left, .. } => {
                                    external_depth = true;
                                    left
                                }
                            };
                            new_frame = true;
                            self.frames = self.frames.saturating_add(1);
                            self.band_done = false;
                            self.last_frame_us = Some(f.timestamp_us);
                            self.last_frame_id = Some(f.id);
                            if let Ok(t) = self.tracker.process(
                                &left,
                                self.config.pixel_aspect,
                                self.mem.track,
                            ) {
                                self.tip_searches.set(0);
                                (tip, measured_fresh, tip_source) = self.measure(&f, &t).map_or(
                                    (None, false, TipSource::None),
                                    |(m, fresh, source)| (Some(m), fresh, source),
                                );
                                if let FrameViews::Stereo { left, right } = f.views {
                                    self.pad_tip_work(&left, &right);
                                }
                                track_out = Some(t);
                            }
                            // The frame's dense band, unless the tip claimed it: the stalest one.
                            if let FrameViews::Stereo { left, right } = f.views {
                                let band = self.stalest_band();
                                self.dense_band(&left, &right, band);
                            }
                        }
                    }
                    if let (Some(r), Some(l)) = (self.mem.rectify.as_mut(), left_half) {
                        r.put_left(l);
                    }
                }
            }
        }
        if new_frame {
            self.last_track = track_out;
        }

        let frame_age_us = self.last_frame_us.map(|t| now_us.saturating_sub(t));
        let mut depth_gated = false;
        if new_frame || frame_rejected {
            let consistent = match (tip, self.last_tip) {
                (Some((id, p, _)), Some((pid, q, _))) => {
                    let dx = p[0] - q[0];
                    let dy = p[1] - q[1];
                    id == pid && libm::sqrtf(dx * dx + dy * dy) <= self.config.max_tip_jump_px
                }
                _ => false,
            };
            self.depth_fresh = false;
            if let Some((_, p, _)) = tip.as_mut() {
                if measured_fresh {
                    let (d, fresh) = self.filter_depth(p[2], consistent);
                    p[2] = d;
                    self.depth_fresh = fresh;
                    depth_gated = !fresh;
                } else if consistent && let Some(a) = self.depth_accepted {
                    // An old dense band: the accepted depth stands.
                    p[2] = a;
                }
            }
            self.last_tip = tip;
            self.last_consistent = consistent;
        } else {
            // No new frame this cycle: the last measurement stands until the frame-age
            // watchdog declares it stale.
            tip = self.last_tip;
            tip_source = TipSource::LastFrame;
        }
        let consistent = self.last_consistent;
        Perception {
            new_frame,
            frame_rejected,
            tip,
            tip_source,
            external_depth,
            // Only a new frame is tracked.
            track: track_out,
            depth_gated,
            consistent,
            frame_age_us,
        }
    }

    /// The depth outlier gate: a disparity that jumps from the last accepted one is not used
    /// (the accepted one stands, marked not fresh: it drives no depth motion) until
    /// `resume_frames` consecutive frames agree on the new value. A new instrument
    /// (`same_tip` false) starts afresh.
    fn filter_depth(&mut self, d: f32, same_tip: bool) -> (f32, bool) {
        let jump = self.config.max_tip_jump_disp;
        let n = self.config.safety.resume_frames;
        let accepted = match self.depth_accepted {
            Some(a) if same_tip => a,
            _ => {
                self.depth_accepted = Some(d);
                self.depth_candidate = None;
                return (d, true);
            }
        };
        if libm::fabsf(d - accepted) <= jump {
            self.depth_accepted = Some(d);
            self.depth_candidate = None;
            return (d, true);
        }
        let count = match self.depth_candidate {
            Some((c, k)) if libm::fabsf(d - c) <= jump => k + 1,
            _ => 1,
        };
        if count >= n {
            self.depth_accepted = Some(d);
            self.depth_candidate = None;
            (d, true)
        } else {
            self.depth_candidate = Some((d, count));
            (accepted, false)
        }
    }

    /// Whether a frame that passed the geometry check is a new one: its id and capture time
    /// must increase, its capture time must not lie ahead of `now_us`, and its content must
    /// differ from the previous frame's (a camera or host that re-sends one image with fresh
    /// ids is a frozen camera). Returns the reason code of [`EventCode::FrameRepeated`].
    fn repeats(&mut self, f: &Frame<'_>, now_us: u64) -> Option<i32> {
        if self.last_frame_id.is_some_and(|id| f.id <= id) {
            return Some(1);
        }
        if f.timestamp_us > now_us || self.last_frame_us.is_some_and(|t| f.timestamp_us <= t) {
            return Some(2);
        }
        let hash = frame_hash(f);
        if self.last_frame_hash == Some(hash) {
            return Some(3);
        }
        self.last_frame_hash = Some(hash);
        None
    }

    /// Checks a frame against the configured geometry.
    fn validate_frame(&self, f: &Frame<'_>) -> Result<(), ImageError> {
        let (w, h) = (self.config.eye_width, self.config.eye_height);
        let left = match f.views {
            FrameViews::Stereo { left, right } => {
                if (right.width(), right.height()) != (w, h) {
                    return Err(ImageError::SizeMismatch);
                }
                left
            }
            FrameViews::LeftDepth { left, depth } => {
                if (depth.width, depth.height) != (w, h) || depth.data.len() < w * h {
                    return Err(ImageError::SizeMismatch);
                }
                left
            }
        };
        if (left.width(), left.height()) != (w, h) {
            return Err(ImageError::SizeMismatch);
        }
        Ok(())
    }

    /// Counts a frame that could not be used and reports it.
    fn reject_frame(&mut self, events: &mut Events, now_us: u64, id: u32) {
        self.frames_rejected = self.frames_rejected.saturating_add(1);
        self.push_event(
            events,
            Event {
                time_us: now_us,
                code: EventCode::FrameRejected,
                value: id as i32,
            },
        );
    }
}

/// A 64-bit hash of [`HASHED_ROWS`] evenly spaced rows of each view (bounded work: a few
/// rows, whatever the frame size). Two camera images never agree on all of them: sensor
/// noise alone changes them.
fn frame_hash(f: &Frame<'_>) -> u64 {
    // FNV-1a over 8-byte words: cheap, and enough to tell two images apart.
    const PRIME: u64 = 0x0000_0100_0000_01b3;
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut mix = |bytes: &[u8]| {
        let mut words = bytes.chunks_exact(8);
        for w in &mut words {
            let mut a = [0u8; 8];
            a.copy_from_slice(w);
            h = (h ^ u64::from_le_bytes(a)).wrapping_mul(PRIME);
        }
        for &b in words.remainder() {
            h = (h ^ u64::from(b)).wrapping_mul(PRIME);
        }
    };
    let rows = |v: &Rgb8View<'_>, mix: &mut dyn FnMut(&[u8])| {
        let n = v.height();
        for k in 0..HASHED_ROWS {
            if let Some(r) = v.row((2 * k + 1) * n / (2 * HASHED_ROWS)) {
                mix(r);
            }
        }
    };
    match f.views {
        FrameViews::Stereo { left, right } => {
            rows(&left, &mut mix);
            rows(&right, &mut mix);
        }
        FrameViews::LeftDepth { left, depth } => {
            rows(&left, &mut mix);
            let n = depth.height.max(1);
            for k in 0..HASHED_ROWS {
                let y = (2 * k + 1) * n / (2 * HASHED_ROWS);
                if let Some(r) = depth.data.get(y * depth.width..(y + 1) * depth.width) {
                    for v in r {
                        mix(&v.to_le_bytes());
                    }
                }
            }
        }
    }
    h
}
