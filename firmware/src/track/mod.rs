//! Colour-marker instrument tracking: binarization, morphology, labelling, tips, association.
//!
//! Per frame ([`Tracker::process`]), for each marker class in use:
//! 1. [`binarize`]: RGB ranges and HSV saturation, integers only, into a bit-packed
//!    [`BitMask`] (64 pixels a word);
//! 2. [`morph::close`]: `dilations` then `erosions` with the 3x3 square, OpenCV's border rule;
//! 3. [`Labeler`]: 8-connected components by runs with union-find, exact integer moments;
//! 4. [`highlight`]: components of one class that a specular streak split are joined, with
//!    the streak filled in;
//! 5. [`tip::measure`]: principal axis, elongation, the shaft side and the tip of each of the
//!    (at most [`MAX_DETECTIONS`] largest) components whose area is in bounds;
//!
//! then the detections of all classes are associated with up to [`MAX_INSTRUMENTS`] tracks that
//! keep stable ids (see [`Tracker`]). The rules are written out in `docs/tracking.md`.
//!
//! # Bounded work
//! All memory is fixed at compile time: frames up to [`MAX_WIDTH`] x [`MAX_HEIGHT`], two masks,
//! [`MAX_LABELS`] labels, [`MAX_RUNS`] runs per class and frame, [`MAX_DETECTIONS`]
//! detections. Work per frame is `O(classes * (W * H * (1 + morph / 64) + runs))` plus
//! `O(MAX_DETECTIONS * MAX_INSTRUMENTS)` for the association; exhausting a capacity stops that
//! stage early and is reported in [`TrackConditions`], never a panic.

pub mod binarize;
pub mod config;
pub mod corner;
pub mod edge;
pub mod egomotion;
pub mod end_on;
pub mod highlight;
pub mod label;
pub mod mask;
pub mod morph;
pub mod tip;
mod tracker;

use core::fmt;

pub use binarize::{binarize, pixel_in_class, saturation};
pub use config::{ColorClass, InterestRule, Range8, TrackConfig, TrackConfigError};
pub use label::{LabelConditions, Labeler, Moments};
pub use mask::BitMask;
pub use tip::Detection;
pub use tracker::{MOTION_WINDOW, PARALLAX_ALLOWANCE, TrackedInstrument, Tracker};

use crate::image::Rgb8View;

/// Largest frame width.
pub const MAX_WIDTH: usize = 1920;
/// Largest frame height.
pub const MAX_HEIGHT: usize = 1080;
/// Most marker colour classes.
pub const MAX_CLASSES: usize = 4;
/// Most tracked instruments.
pub const MAX_INSTRUMENTS: usize = 4;
/// Most provisional labels per class and frame.
pub const MAX_LABELS: usize = 2048;
/// Most runs per class and frame.
pub const MAX_RUNS: usize = 32_768;
/// Most detections per frame (all classes; the largest are kept).
pub const MAX_DETECTIONS: usize = 16;
/// Largest dilation / erosion count.
pub const MAX_MORPH: usize = 8;

/// The width / height of one pixel: 1 for square pixels, 2 for one eye of a side-by-side frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PixelAspect(u8);

impl PixelAspect {
    /// Square pixels.
    pub const SQUARE: Self = Self(1);
    /// One eye of a side-by-side frame: each pixel twice as wide as tall.
    pub const SIDE_BY_SIDE: Self = Self(2);

    /// An integer aspect 1..=4, or `None`.
    pub const fn new(a: u8) -> Option<Self> {
        if a >= 1 && a <= 4 {
            Some(Self(a))
        } else {
            None
        }
    }

    /// The aspect as an integer.
    pub const fn get(self) -> u8 {
        self.0
    }
}

/// Conditions met during a frame (none of them is an error: the output stays defined).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct TrackConditions {
    /// Some class needed more than [`MAX_LABELS`] labels; its labelling stopped early.
    pub labels_exhausted: bool,
    /// Some class had more than [`MAX_RUNS`] runs; its labelling stopped early.
    pub runs_exhausted: bool,
    /// More components passed the filters than [`MAX_DETECTIONS`]; the largest were kept.
    pub detections_truncated: bool,
    /// More detections than free track slots; the largest unmatched ones were used.
    pub tracks_full: bool,
}

impl TrackConditions {
    /// The names of the conditions met, in the fields' order (as the JSON outputs name them).
    pub fn names(&self) -> impl Iterator<Item = &'static str> {
        [
            (self.labels_exhausted, "labels_exhausted"),
            (self.runs_exhausted, "runs_exhausted"),
            (self.detections_truncated, "detections_truncated"),
            (self.tracks_full, "tracks_full"),
        ]
        .into_iter()
        .filter_map(|(on, name)| on.then_some(name))
    }
}

/// Why a frame could not be processed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TrackError {
    /// The view is larger than [`MAX_WIDTH`] x [`MAX_HEIGHT`].
    FrameTooLarge {
        /// Width given.
        width: usize,
        /// Height given.
        height: usize,
    },
}

impl fmt::Display for TrackError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::FrameTooLarge { width, height } => write!(
                f,
                "frame {width}x{height} exceeds the tracker capacity {MAX_WIDTH}x{MAX_HEIGHT}"
            ),
        }
    }
}

/// Scratch memory of one frame (about 1.1 MB): two full-size masks, the labeller and the runs of
/// a joined marker. Hold it in
/// a long-lived struct (or a `static`); it carries no state between frames.
#[derive(Debug)]
pub struct TrackScratch {
    /// The mask of the last class processed, after the closing.
    pub mask: BitMask,
    /// The labeller (its components are those of the last class processed).
    pub labeler: Labeler,
    tmp: BitMask,
    /// The runs of a marker joined across a highlight (see [`highlight::fill`]).
    joined: [label::LabeledRun; highlight::MAX_JOINED_RUNS],
}

impl Default for TrackScratch {
    fn default() -> Self {
        Self::new()
    }
}

impl TrackScratch {
    /// Empty scratch; `const`, so it can initialise a `static`.
    pub const fn new() -> Self {
        Self {
            mask: BitMask::new(),
            labeler: Labeler::new(),
            tmp: BitMask::new(),
            joined: [label::LabeledRun {
                y: 0,
                x0: 0,
                x1: 0,
                component: 0,
            }; highlight::MAX_JOINED_RUNS],
        }
    }

    /// Steps 1 and 2 for one class: the closed mask of `rgb` in `self.mask`.
    pub fn closed_mask(
        &mut self,
        rgb: &Rgb8View<'_>,
        class: &ColorClass,
        dilations: u8,
        erosions: u8,
    ) -> Result<&BitMask, TrackError> {
        self.closed_mask_observed(rgb, class, dilations, erosions, |_, _| {})
    }

    /// [`closed_mask`](Self::closed_mask) that hands each row of `rgb` to `observe(y, row)` as
    /// the binarization reads it.
    fn closed_mask_observed(
        &mut self,
        rgb: &Rgb8View<'_>,
        class: &ColorClass,
        dilations: u8,
        erosions: u8,
        observe: impl FnMut(usize, &[u8]),
    ) -> Result<&BitMask, TrackError> {
        if !binarize::binarize_observed(rgb, class, &mut self.mask, true, observe) {
            return Err(TrackError::FrameTooLarge {
                width: rgb.width(),
                height: rgb.height(),
            });
        }
        morph::close(&mut self.mask, &mut self.tmp, dilations, erosions);
        Ok(&self.mask)
    }
}

/// The result of one frame: small, `Copy`, no references.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TrackOutput {
    /// Tracked instruments (the first `n_instruments` are valid), including those not seen in
    /// this frame but not yet dropped (`frames_since_seen > 0`).
    pub instruments: [TrackedInstrument; MAX_INSTRUMENTS],
    /// Number of valid entries in `instruments`.
    pub n_instruments: u8,
    /// The instrument of interest, if any.
    pub interest: Option<TrackedInstrument>,
    /// This frame's detections (the first `n_detections` are valid), largest first.
    pub detections: [Detection; MAX_DETECTIONS],
    /// Number of valid entries in `detections`.
    pub n_detections: u8,
    /// Components found before filtering (all classes).
    pub n_components: u32,
    /// Runs found (all classes).
    pub n_runs: u32,
    /// Conditions met during the frame.
    pub conditions: TrackConditions,
}

impl TrackOutput {
    /// The valid tracked instruments.
    pub fn instruments(&self) -> &[TrackedInstrument] {
        let n = usize::from(self.n_instruments).min(MAX_INSTRUMENTS);
        &self.instruments[..n]
    }

    /// The valid detections.
    pub fn detections(&self) -> &[Detection] {
        let n = usize::from(self.n_detections).min(MAX_DETECTIONS);
        &self.detections[..n]
    }
}

/// Collects the detections of one frame, keeping the largest [`MAX_DETECTIONS`].
pub(crate) fn push_detection(out: &mut TrackOutput, d: Detection) {
    let n = usize::from(out.n_detections);
    if n < MAX_DETECTIONS {
        out.detections[n] = d;
        out.n_detections += 1;
        return;
    }
    out.conditions.detections_truncated = true;
    // Replace the smallest if the new one is larger.
    let mut smallest = 0;
    for (i, e) in out.detections.iter().enumerate() {
        if e.area < out.detections[smallest].area {
            smallest = i;
        }
    }
    if d.area > out.detections[smallest].area {
        out.detections[smallest] = d;
    }
}

/// Detects the components of every class in `rgb` (steps 1-5) into `out.detections`, sorted by
/// area (largest first), then by position.
pub fn detect(
    cfg: &TrackConfig,
    rgb: &Rgb8View<'_>,
    aspect: PixelAspect,
    scratch: &mut TrackScratch,
    out: &mut TrackOutput,
) -> Result<(), TrackError> {
    detect_observed(cfg, rgb, aspect, scratch, out, |_, _| {})
}

/// [`detect`] that hands each row of `rgb` to `observe(y, row)` once, while the first class's
/// binarization has it in cache.
pub(crate) fn detect_observed(
    cfg: &TrackConfig,
    rgb: &Rgb8View<'_>,
    aspect: PixelAspect,
    scratch: &mut TrackScratch,
    out: &mut TrackOutput,
    mut observe: impl FnMut(usize, &[u8]),
) -> Result<(), TrackError> {
    if rgb.width() > MAX_WIDTH || rgb.height() > MAX_HEIGHT {
        return Err(TrackError::FrameTooLarge {
            width: rgb.width(),
            height: rgb.height(),
        });
    }
    let (min_area, max_area) = cfg.area_bounds(rgb.width() * rgb.height());
    for (ci, class) in cfg.active_classes().iter().enumerate() {
        if ci == 0 {
            scratch.closed_mask_observed(rgb, class, cfg.dilations, cfg.erosions, &mut observe)?;
        } else {
            scratch.closed_mask(rgb, class, cfg.dilations, cfg.erosions)?;
        }
        scratch.labeler.label(&scratch.mask);
        let lc = scratch.labeler.conditions;
        out.conditions.labels_exhausted |= lc.labels_exhausted;
        out.conditions.runs_exhausted |= lc.runs_exhausted;
        out.n_runs = out.n_runs.saturating_add(scratch.labeler.runs as u32);
        // The largest MAX_DETECTIONS components in bounds, or large enough to be a marker's
        // part, are candidates (bounded work); parts one highlight split are joined, and the
        // joined components in bounds are measured.
        let fragment_min = min_area / 4;
        let mut kept = heapless::Vec::<(u16, Moments), MAX_DETECTIONS>::new();
        for (id, m) in scratch.labeler.components_labeled() {
            out.n_components = out.n_components.saturating_add(1);
            if m.n < u64::from(fragment_min) || m.n > u64::from(max_area) {
                continue;
            }
            if kept.push((id, *m)).is_err() {
                out.conditions.detections_truncated = true;
                if let Some(smallest) = kept.iter_mut().min_by_key(|(_, k)| k.n)
                    && smallest.1.n < m.n
                {
                    *smallest = (id, *m);
                }
            }
        }
        // group[i]: the first candidate of i's group (candidates joined pairwise, in order).
        let mut group = [0usize; MAX_DETECTIONS];
        for (i, g) in group.iter_mut().enumerate() {
            *g = i;
        }
        let af = f64::from(aspect.get());
        for i in 0..kept.len() {
            for j in i + 1..kept.len() {
                if group[j] != group[i]
                    && highlight::bridged(&scratch.mask, rgb, class, af, &kept[i].1, &kept[j].1)
                {
                    let (from, to) = (group[j], group[i]);
                    for g in group.iter_mut() {
                        if *g == from {
                            *g = to;
                        }
                    }
                }
            }
        }
        let runs = scratch.labeler.labeled_runs();
        for lead in 0..kept.len() {
            if group[lead] != lead {
                continue;
            }
            let mut ids = heapless::Vec::<u16, MAX_DETECTIONS>::new();
            let mut m = Moments::default();
            for (k, (id, mk)) in kept.iter().enumerate() {
                if group[k] == lead {
                    let _ = ids.push(*id);
                    m.merge(mk);
                }
            }
            if m.n < u64::from(min_area) || m.n > u64::from(max_area) {
                continue;
            }
            let joined =
                if ids.len() > 1 || highlight::touches_highlight((runs, &ids, &m), rgb, class) {
                    highlight::fill(
                        &mut scratch.tmp,
                        &scratch.mask,
                        (runs, &ids, &m),
                        rgb,
                        class,
                        af,
                        &mut scratch.joined,
                    )
                } else {
                    None
                };
            let d = match joined {
                Some((jm, n)) => tip::measure(
                    &jm,
                    &[0],
                    scratch.joined.get(..n).unwrap_or(&[]),
                    ci as u8,
                    aspect.get(),
                    (cfg.min_elongation, cfg.end_on.as_ref()),
                    rgb,
                ),
                None => tip::measure(
                    &m,
                    &ids,
                    runs,
                    ci as u8,
                    aspect.get(),
                    (cfg.min_elongation, cfg.end_on.as_ref()),
                    rgb,
                ),
            };
            if let Some(d) = d {
                push_detection(out, d);
            }
        }
    }
    let n = usize::from(out.n_detections).min(MAX_DETECTIONS);
    out.detections[..n].sort_unstable_by(|a, b| {
        b.area
            .cmp(&a.area)
            .then(a.bbox[1].cmp(&b.bbox[1]))
            .then(a.bbox[0].cmp(&b.bbox[0]))
    });
    Ok(())
}
