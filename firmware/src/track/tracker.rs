//! Temporal association of detections with up to [`MAX_INSTRUMENTS`] tracks.

use super::config::{InterestRule, TrackConfig, TrackConfigError};
use super::egomotion::ShiftEstimator;
use super::tip::Detection;
use super::{
    MAX_DETECTIONS, MAX_INSTRUMENTS, PixelAspect, TrackError, TrackOutput, TrackScratch, detect,
    detect_observed,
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

/// Frames of motion the instrument-of-interest rule looks back over.
pub const MOTION_WINDOW: usize = 4;
/// The fraction of the camera's own motion over the window that a track must move against the
/// tissue, besides `move_threshold_px`, to take the interest.
pub const PARALLAX_ALLOWANCE: f32 = 0.25;

#[derive(Debug, Clone, Copy, Default)]
struct Slot {
    inst: TrackedInstrument,
    /// Its tip in the frames it was seen, newest last, in display units with the camera's own
    /// motion taken out (the image shifts accumulated since the tracker started subtracted).
    steady: [[f32; 2]; MOTION_WINDOW + 1],
    /// Entries of `steady` in use.
    n_steady: u8,
    /// Its tip lay within half the marker's length of the image border in the frame it was last
    /// seen (a marker cut there changes shape as the view moves, so its motion is not the
    /// instrument's).
    at_border: bool,
}

impl Slot {
    fn push_steady(&mut self, p: [f32; 2]) {
        let n = usize::from(self.n_steady);
        if n < self.steady.len() {
            self.steady[n] = p;
            self.n_steady += 1;
        } else {
            self.steady.rotate_left(1);
            self.steady[MOTION_WINDOW] = p;
        }
    }

    /// How far its tip moved against the tissue over the last [`MOTION_WINDOW`] frames it was
    /// seen in, display units.
    fn motion(&self) -> f32 {
        let n = usize::from(self.n_steady).min(self.steady.len());
        if n < 2 {
            return 0.0;
        }
        let (a, b) = (self.steady[0], self.steady[n - 1]);
        libm::sqrtf((b[0] - a[0]) * (b[0] - a[0]) + (b[1] - a[1]) * (b[1] - a[1]))
    }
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
/// with fresh ids in free slots (`confidence = gain`); with every slot taken, a new track
/// replaces the track unseen for longest (never one seen in this frame), and only when every
/// track was seen in this frame is the detection dropped (`tracks_full`).
#[derive(Debug, Clone)]
pub struct Tracker {
    cfg: TrackConfig,
    slots: [Option<Slot>; MAX_INSTRUMENTS],
    next_id: u32,
    /// The camera's own motion: image shifts from frame to frame, and their sum (display units).
    shift: ShiftEstimator,
    pending_shift: [f32; 2],
    total_shift: [f32; 2],
    /// The image centre of the last frame, display units.
    centre: [f32; 2],
    /// The instrument of interest of the last frame.
    interest_id: Option<u32>,
    /// The pixel aspect of the last frame.
    aspect: f32,
    /// The last frame's size, pixels.
    size: (u16, u16),
    /// `total_shift` in the last [`MOTION_WINDOW`] + 1 frames, newest last.
    shift_history: [[f32; 2]; MOTION_WINDOW + 1],
}

impl Tracker {
    /// A tracker with no tracks; fails if `cfg` does not validate.
    pub fn new(cfg: TrackConfig) -> Result<Self, TrackConfigError> {
        cfg.validate()?;
        Ok(Self {
            cfg,
            slots: [None; MAX_INSTRUMENTS],
            next_id: 1,
            shift: ShiftEstimator::new(),
            pending_shift: [0.0; 2],
            total_shift: [0.0; 2],
            centre: [0.0; 2],
            interest_id: None,
            aspect: 1.0,
            size: (0, 0),
            shift_history: [[0.0; 2]; MOTION_WINDOW + 1],
        })
    }

    /// The configuration.
    pub fn config(&self) -> &TrackConfig {
        &self.cfg
    }

    /// Forgets every track (ids keep counting up).
    pub fn reset(&mut self) {
        self.slots = [None; MAX_INSTRUMENTS];
        self.interest_id = None;
        self.shift.reset();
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
        let a = f32::from(aspect.get());
        // Only the last-moved rule needs the camera's own motion; its profiles take the rows
        // as the binarization reads them.
        if self.cfg.interest == InterestRule::LastMoved {
            let shift = &mut self.shift;
            shift.begin(rgb.width(), rgb.height());
            let detected = detect_observed(&self.cfg, rgb, aspect, scratch, &mut out, |y, row| {
                shift.observe_row(y, row)
            });
            if detected.is_err() {
                // A frame not tracked is not a previous frame to match the next one against.
                self.shift.reset();
            }
            detected?;
            if let Some((dx, dy)) = self.shift.finish(rgb) {
                self.pending_shift = [dx * a, dy];
            }
        } else {
            detect(&self.cfg, rgb, aspect, scratch, &mut out)?;
        }
        self.centre = [
            (rgb.width() as f32 - 1.0) * 0.5 * a,
            (rgb.height() as f32 - 1.0) * 0.5,
        ];
        self.size = (
            u16::try_from(rgb.width()).unwrap_or(u16::MAX),
            u16::try_from(rgb.height()).unwrap_or(u16::MAX),
        );
        self.associate(&mut out, aspect);
        Ok(out)
    }

    /// Association and the instrument of interest, given `out.detections`.
    pub fn associate(&mut self, out: &mut TrackOutput, aspect: PixelAspect) {
        let a = f32::from(aspect.get());
        self.aspect = a;
        self.total_shift[0] += self.pending_shift[0];
        self.total_shift[1] += self.pending_shift[1];
        self.pending_shift = [0.0; 2];
        self.shift_history.rotate_left(1);
        self.shift_history[MOTION_WINDOW] = self.total_shift;
        let (w, h) = self.size;
        // The tip within half the marker's length of the image border: the border may be cutting
        // the marker's distal part, and then the tip moves as the view does.
        let touches_border = |d: &Detection| {
            let (x, y) = (d.tip[0], d.tip[1]);
            let to_border = (x.min(f32::from(w) - 1.0 - x) * a).min(y.min(f32::from(h) - 1.0 - y));
            w > 0 && to_border < 0.5 * d.length
        };
        let steady = |x: f32, y: f32, t: [f32; 2]| [x * a - t[0], y - t[1]];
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
                let p = steady(i.x, i.y, self.total_shift);
                s.push_steady(p);
                s.at_border = touches_border(d);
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
            // A free slot, else the track unseen for longest: a detection of this frame is
            // worth more than a track coasting on an old position (a camera that swept past
            // several positions would otherwise fill the table with tracks that are gone).
            // Tracks seen in this frame are never given up.
            let free = match self.slots.iter().position(Option::is_none) {
                Some(k) => Some(k),
                None => self
                    .slots
                    .iter()
                    .enumerate()
                    .filter_map(|(k, s)| s.as_ref().map(|s| (k, s.inst)))
                    .filter(|(_, i)| i.frames_since_seen > 0)
                    .max_by(|(ka, a), (kb, b)| {
                        a.frames_since_seen
                            .cmp(&b.frames_since_seen)
                            .then(b.confidence.total_cmp(&a.confidence))
                            .then(kb.cmp(ka))
                    })
                    .map(|(k, _)| k),
            };
            let Some(free) = free.and_then(|k| self.slots.get_mut(k)) else {
                out.conditions.tracks_full = true;
                break;
            };
            let id = self.next_id;
            self.next_id = self.next_id.wrapping_add(1).max(1);
            let mut steady_at = [[0.0; 2]; MOTION_WINDOW + 1];
            steady_at[0] = steady(d.tip[0], d.tip[1], self.total_shift);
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
                steady: steady_at,
                n_steady: 1,
                at_border: touches_border(d),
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

    /// The instrument of interest under the configured rule (the last-moved rule keeps its
    /// choice from frame to frame).
    fn interest(&mut self) -> Option<TrackedInstrument> {
        let chosen = match self.cfg.interest {
            InterestRule::Class(c) => self
                .slots
                .iter()
                .flatten()
                .filter(|s| s.inst.class == c)
                .max_by(|x, y| {
                    (y.inst.frames_since_seen.cmp(&x.inst.frames_since_seen))
                        .then(x.inst.confidence.total_cmp(&y.inst.confidence))
                        .then(y.inst.id.cmp(&x.inst.id))
                })
                .map(|s| s.inst),
            InterestRule::LastMoved => self.last_moved(),
        };
        self.interest_id = chosen.map(|i| i.id);
        chosen
    }

    /// The last-moved rule: among the tracks seen in this frame whose tips are clear of the image
    /// border (by half their marker's length),
    /// the one that moved against the tissue by more than `move_threshold_px` plus
    /// [`PARALLAX_ALLOWANCE`] times the camera's own motion over the last [`MOTION_WINDOW`]
    /// frames, and more than the current instrument of interest, takes the interest; otherwise the current one
    /// keeps it while seen. With no current one seen: the seen track that moved most (above the
    /// threshold), else the seen track nearest the image centre (where a camera is placed to
    /// look), else the current one while it is kept, else the most confident.
    fn last_moved(&self) -> Option<TrackedInstrument> {
        let seen = || {
            self.slots
                .iter()
                .flatten()
                .filter(|s| s.inst.frames_since_seen == 0)
        };
        let current = self
            .interest_id
            .and_then(|id| self.slots.iter().flatten().find(|s| s.inst.id == id));
        // The camera's own motion over the window: an instrument standing still moves against
        // the tissue by a fraction of it (parallax: it is nearer the lens), so a mover must
        // exceed a quarter of it besides the threshold.
        let (o, n) = (self.shift_history[0], self.shift_history[MOTION_WINDOW]);
        let camera = libm::sqrtf((n[0] - o[0]) * (n[0] - o[0]) + (n[1] - o[1]) * (n[1] - o[1]));
        let needed = self.cfg.move_threshold_px + PARALLAX_ALLOWANCE * camera;
        let mover = seen()
            .filter(|s| !s.at_border && s.motion() > needed)
            .max_by(|x, y| {
                x.motion()
                    .total_cmp(&y.motion())
                    .then(y.inst.id.cmp(&x.inst.id))
            });
        match (current.filter(|c| c.inst.frames_since_seen == 0), mover) {
            (Some(c), Some(m)) if m.inst.id != c.inst.id && m.motion() > c.motion() => {
                return Some(m.inst);
            }
            (Some(c), _) => return Some(c.inst),
            (None, Some(m)) => return Some(m.inst),
            (None, None) => {}
        }
        let (centre, a) = (self.centre, self.aspect);
        let dist = |s: &Slot| {
            let dx = s.inst.x * a - centre[0];
            let dy = s.inst.y - centre[1];
            dx * dx + dy * dy
        };
        seen()
            .min_by(|x, y| dist(x).total_cmp(&dist(y)).then(x.inst.id.cmp(&y.inst.id)))
            .or(current)
            .or_else(|| {
                self.slots.iter().flatten().max_by(|x, y| {
                    x.inst
                        .confidence
                        .total_cmp(&y.inst.confidence)
                        .then(y.inst.id.cmp(&x.inst.id))
                })
            })
            .map(|s| s.inst)
    }
}
