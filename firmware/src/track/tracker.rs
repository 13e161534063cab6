//! Temporal association of detections with up to [`MAX_INSTRUMENTS`] tracks.

use super::config::{InterestRule, TrackConfig, TrackConfigError};
use super::tip::Detection;
use super::{
    MAX_DETECTIONS, MAX_INSTRUMENTS, PixelAspect, TrackError, TrackOutput, TrackScratch, detect,
};
use crate::image::Rgb8View;

/// One tracked instrument as reported to the caller.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TrackedInstrument {
    /// Stable id (never reused while the tracker lives, wraps after 2³² ids).
    pub id: u32,
    /// Marker class index.
    pub class: u8,
    /// Tip x, view pixels (sub-pixel).
    pub x: f32,
    /// Tip y, view pixels (sub-pixel).
    pub y: f32,
    /// Marker area of the last detection, pixels.
    pub area: u32,
    /// Direction entry -> tip of the last detection, degrees (display coordinates, y down).
    pub axis_deg: f32,
    /// Confidence in 0..=1: grows by `confidence_gain` per matched frame, decays by
    /// `confidence_decay` per missed frame.
    pub confidence: f32,
    /// Frames since the last detection (0 = seen in this frame).
    pub frames_since_seen: u16,
}

#[derive(Debug, Clone, Copy, Default)]
struct Slot {
    inst: TrackedInstrument,
    /// Position at the last move (display units).
    anchor: [f32; 2],
    /// Frame number of the last move (0 = never moved).
    last_move: u64,
}

/// The tracker: configuration and temporal state (fixed capacity of [`MAX_INSTRUMENTS`]).
///
/// # Association rule
/// Each frame, every (track, detection) pair of the same class whose tip distance (display
/// units) is at most `gate_px` is a candidate; candidates are taken greedily by increasing
/// distance, each track and detection at most once. A matched track takes the detection's tip,
/// area and axis, `frames_since_seen = 0` and `confidence += gain` (capped at 1). An unmatched
/// track keeps its last position, `frames_since_seen += 1`, `confidence *= decay`, and is dropped
/// when `frames_since_seen > max_missed`. Unmatched detections, largest first, open new tracks
/// with fresh ids in free slots (`confidence = gain`).
#[derive(Debug, Clone)]
pub struct Tracker {
    cfg: TrackConfig,
    slots: [Option<Slot>; MAX_INSTRUMENTS],
    next_id: u32,
    frame: u64,
    camera_moving: bool,
}

impl Tracker {
    /// A tracker with no tracks; fails if `cfg` does not validate.
    pub fn new(cfg: TrackConfig) -> Result<Self, TrackConfigError> {
        cfg.validate()?;
        Ok(Self {
            cfg,
            slots: [None; MAX_INSTRUMENTS],
            next_id: 1,
            frame: 0,
            camera_moving: false,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &TrackConfig {
        &self.cfg
    }

    /// Whether the camera moves during the next frames: while it does, every tip moves in the
    /// image, so no track counts as moved for [`InterestRule::LastMoved`] (its anchor follows it
    /// instead; the rule then sees only motion made while the camera stands).
    pub fn set_camera_moving(&mut self, moving: bool) {
        self.camera_moving = moving;
    }

    /// Forgets every track (ids keep counting up).
    pub fn reset(&mut self) {
        self.slots = [None; MAX_INSTRUMENTS];
    }

    /// Processes one frame (the view of one eye; `aspect` = its pixel aspect) and returns the
    /// tracked instruments. Work is bounded by the capacities (see the module docs).
    pub fn process(
        &mut self,
        rgb: &Rgb8View<'_>,
        aspect: PixelAspect,
        scratch: &mut TrackScratch,
    ) -> Result<TrackOutput, TrackError> {
        let mut out = TrackOutput::default();
        detect(&self.cfg, rgb, aspect, scratch, &mut out)?;
        self.associate(&mut out, aspect);
        Ok(out)
    }

    /// Association and the instrument of interest, given `out.detections`.
    pub fn associate(&mut self, out: &mut TrackOutput, aspect: PixelAspect) {
        self.frame += 1;
        let a = f32::from(aspect.get());
        let n_det = usize::from(out.n_detections).min(MAX_DETECTIONS);
        let dets: [Detection; MAX_DETECTIONS] = out.detections;
        let dist = |s: &Slot, d: &Detection| {
            let dx = (s.inst.x - d.tip[0]) * a;
            let dy = s.inst.y - d.tip[1];
            libm::sqrtf(dx * dx + dy * dy)
        };
        // Candidate pairs (slot, detection, distance).
        let mut pairs = [(0u8, 0u8, 0f32); MAX_INSTRUMENTS * MAX_DETECTIONS];
        let mut n_pairs = 0;
        for (si, slot) in self.slots.iter().enumerate() {
            let Some(s) = slot else { continue };
            for (di, d) in dets.iter().enumerate().take(n_det) {
                let dd = dist(s, d);
                if d.class == s.inst.class
                    && dd <= self.cfg.gate_px
                    && let Some(p) = pairs.get_mut(n_pairs)
                {
                    *p = (si as u8, di as u8, dd);
                    n_pairs += 1;
                }
            }
        }
        let pairs = &mut pairs[..n_pairs];
        pairs.sort_unstable_by(|x, y| x.2.total_cmp(&y.2).then(x.0.cmp(&y.0)).then(x.1.cmp(&y.1)));
        let mut slot_done = [false; MAX_INSTRUMENTS];
        let mut det_done = [false; MAX_DETECTIONS];
        for &(si, di, _) in pairs.iter() {
            let (si, di) = (usize::from(si), usize::from(di));
            if slot_done[si] || det_done[di] {
                continue;
            }
            slot_done[si] = true;
            det_done[di] = true;
            if let Some(s) = self.slots[si].as_mut() {
                let d = &dets[di];
                let i = &mut s.inst;
                i.x = d.tip[0];
                i.y = d.tip[1];
                i.area = d.area;
                i.axis_deg = d.axis_deg;
                i.frames_since_seen = 0;
                i.confidence = (i.confidence + self.cfg.confidence_gain).min(1.0);
                let mdx = i.x * a - s.anchor[0];
                let mdy = i.y - s.anchor[1];
                if self.camera_moving {
                    s.anchor = [i.x * a, i.y];
                } else if libm::sqrtf(mdx * mdx + mdy * mdy) > self.cfg.move_threshold_px {
                    s.anchor = [i.x * a, i.y];
                    s.last_move = self.frame;
                }
            }
        }
        for (si, slot) in self.slots.iter_mut().enumerate() {
            if slot_done[si] {
                continue;
            }
            if let Some(s) = slot {
                s.inst.frames_since_seen = s.inst.frames_since_seen.saturating_add(1);
                s.inst.confidence *= self.cfg.confidence_decay;
                if s.inst.frames_since_seen > self.cfg.max_missed {
                    *slot = None;
                }
            }
        }
        // New tracks, largest detections first (detections are sorted by area).
        for (di, d) in dets.iter().enumerate().take(n_det) {
            if det_done[di] {
                continue;
            }
            let Some(free) = self.slots.iter_mut().find(|s| s.is_none()) else {
                out.conditions.tracks_full = true;
                break;
            };
            let id = self.next_id;
            self.next_id = self.next_id.wrapping_add(1).max(1);
            *free = Some(Slot {
                inst: TrackedInstrument {
                    id,
                    class: d.class,
                    x: d.tip[0],
                    y: d.tip[1],
                    area: d.area,
                    axis_deg: d.axis_deg,
                    confidence: self.cfg.confidence_gain,
                    frames_since_seen: 0,
                },
                anchor: [d.tip[0] * a, d.tip[1]],
                last_move: 0,
            });
        }
        // Report, ordered by id.
        let mut n = 0;
        for s in self.slots.iter().flatten() {
            if let Some(o) = out.instruments.get_mut(n) {
                *o = s.inst;
                n += 1;
            }
        }
        out.instruments[..n].sort_unstable_by_key(|i| i.id);
        out.n_instruments = n as u8;
        out.interest = self.interest();
    }

    /// The instrument of interest under the configured rule.
    fn interest(&self) -> Option<TrackedInstrument> {
        let live = self.slots.iter().flatten();
        match self.cfg.interest {
            InterestRule::Class(c) => live
                .filter(|s| s.inst.class == c)
                .max_by(|x, y| {
                    (y.inst.frames_since_seen.cmp(&x.inst.frames_since_seen))
                        .then(x.inst.confidence.total_cmp(&y.inst.confidence))
                        .then(y.inst.id.cmp(&x.inst.id))
                })
                .map(|s| s.inst),
            // Seen in this frame first: a track kept through a few missed frames must not hold
            // the interest against one in view.
            InterestRule::LastMoved => live
                .max_by(|x, y| {
                    (x.inst.frames_since_seen == 0)
                        .cmp(&(y.inst.frames_since_seen == 0))
                        .then(x.last_move.cmp(&y.last_move))
                        .then(x.inst.confidence.total_cmp(&y.inst.confidence))
                        .then(y.inst.id.cmp(&x.inst.id))
                })
                .map(|s| s.inst),
        }
    }
}
