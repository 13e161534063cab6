//! Tracking parameters and their validation.

use core::fmt;

use super::end_on::EndOnModel;
use super::{MAX_CLASSES, MAX_MORPH};

/// An inclusive range of 8-bit values, `lo..=hi`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Range8 {
    /// Smallest accepted value.
    pub lo: u8,
    /// Largest accepted value.
    pub hi: u8,
}

impl Range8 {
    /// The range `lo..=hi`.
    pub const fn new(lo: u8, hi: u8) -> Self {
        Self { lo, hi }
    }

    /// Whether `v` lies in the range.
    pub const fn contains(&self, v: u8) -> bool {
        v >= self.lo && v <= self.hi
    }
}

/// The thresholds of one marker colour class.
///
/// A pixel belongs to the class when its R, G and B each lie in their range and its HSV
/// saturation `S` (0-255, see [`saturation_at_least`](super::binarize::saturation_at_least))
/// lies in `s`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ColorClass {
    /// Red range.
    pub r: Range8,
    /// Green range.
    pub g: Range8,
    /// Blue range.
    pub b: Range8,
    /// Saturation range (0-255 scale).
    pub s: Range8,
}

impl ColorClass {
    /// The green marker of the reference pipeline: R 0..=110, G 80..=255, B 0..=160, S 110..=255.
    pub const GREEN_MARKER: Self = Self {
        r: Range8::new(0, 110),
        g: Range8::new(80, 255),
        b: Range8::new(0, 160),
        s: Range8::new(110, 255),
    };
}

/// Which tracked instrument is "of interest" to the view controller.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InterestRule {
    /// The most confident live instrument of this marker class (index into
    /// [`TrackConfig::classes`]).
    Class(u8),
    /// The instrument that moved last against the tissue (by more than
    /// [`TrackConfig::move_threshold_px`] over the last frames, the camera's own motion taken
    /// out; see `docs/tracking.md`, section 5).
    LastMoved,
}

/// The validated configuration of the tracker. Build it, change fields, then call
/// [`TrackConfig::validate`] (the [`Tracker`](super::Tracker) constructor does).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackConfig {
    /// Marker classes; only the first `n_classes` are used.
    pub classes: [ColorClass; MAX_CLASSES],
    /// Number of classes in use, 1..=[`MAX_CLASSES`].
    pub n_classes: u8,
    /// 3x3 dilations before the erosions (0..=[`MAX_MORPH`]).
    pub dilations: u8,
    /// 3x3 erosions after the dilations (0..=[`MAX_MORPH`]).
    pub erosions: u8,
    /// Smallest component area, in parts per million of the frame's pixels.
    pub min_area_ppm: u32,
    /// Absolute floor of the smallest component area, in pixels.
    pub min_area_floor: u32,
    /// Largest component area, in parts per million of the frame's pixels.
    pub max_area_ppm: u32,
    /// Smallest ratio of major to minor axis length (square-pixel geometry), >= 1.
    pub min_elongation: f32,
    /// Association gate: largest distance between a track and a detection, in square-pixel
    /// display units (one unit = one pixel row).
    pub gate_px: f32,
    /// A track is dropped after this many consecutive frames without a detection.
    pub max_missed: u16,
    /// Confidence added on a matched frame (confidence lies in 0..=1).
    pub confidence_gain: f32,
    /// Factor applied to confidence on a missed frame (0..1).
    pub confidence_decay: f32,
    /// Motion against the tissue (display px) over the last
    /// [`MOTION_WINDOW`](super::MOTION_WINDOW) frames that counts as a move.
    pub move_threshold_px: f32,
    /// Which instrument is of interest.
    pub interest: InterestRule,
    /// The marker's shape and the camera's intrinsics, from which the apex of a pointed end
    /// seen nearly end-on (inside its outline) is placed ([`super::end_on`]); `None`: the
    /// outline's extreme is the tip there.
    pub end_on: Option<EndOnModel>,
}

impl Default for TrackConfig {
    fn default() -> Self {
        Self {
            classes: [ColorClass::GREEN_MARKER; MAX_CLASSES],
            n_classes: 1,
            dilations: 3,
            erosions: 3,
            min_area_ppm: 150,
            min_area_floor: 20,
            max_area_ppm: 200_000,
            min_elongation: 1.5,
            gate_px: 120.0,
            max_missed: 15,
            confidence_gain: 0.25,
            confidence_decay: 0.7,
            move_threshold_px: 4.0,
            interest: InterestRule::LastMoved,
            end_on: None,
        }
    }
}

/// A configuration field that is out of its range.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TrackConfigError {
    /// An integer field is outside its range.
    Int {
        /// Field name.
        field: &'static str,
        /// Value given.
        value: i64,
        /// Smallest allowed value.
        min: i64,
        /// Largest allowed value.
        max: i64,
    },
    /// A real field is outside its range (or not finite).
    Real {
        /// Field name.
        field: &'static str,
        /// Value given.
        value: f32,
        /// Smallest allowed value.
        min: f32,
        /// Largest allowed value.
        max: f32,
    },
    /// A colour range has `lo > hi`.
    EmptyRange {
        /// Class index.
        class: u8,
        /// Channel: `"R"`, `"G"`, `"B"` or `"S"`.
        channel: &'static str,
        /// Lower bound given.
        lo: u8,
        /// Upper bound given.
        hi: u8,
    },
}

impl fmt::Display for TrackConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Int {
                field,
                value,
                min,
                max,
            } => write!(f, "{field} = {value} is outside {min}..={max}"),
            Self::Real {
                field,
                value,
                min,
                max,
            } => write!(f, "{field} = {value} is outside {min}..={max}"),
            Self::EmptyRange {
                class,
                channel,
                lo,
                hi,
            } => write!(f, "class {class}: {channel} range {lo}..{hi} is empty"),
        }
    }
}

fn int(field: &'static str, value: i64, min: i64, max: i64) -> Result<(), TrackConfigError> {
    if value < min || value > max {
        return Err(TrackConfigError::Int {
            field,
            value,
            min,
            max,
        });
    }
    Ok(())
}

fn real(field: &'static str, value: f32, min: f32, max: f32) -> Result<(), TrackConfigError> {
    if !(value >= min && value <= max) {
        return Err(TrackConfigError::Real {
            field,
            value,
            min,
            max,
        });
    }
    Ok(())
}

impl TrackConfig {
    /// Checks every field against its range; the error names the field, its value and the range.
    pub fn validate(&self) -> Result<(), TrackConfigError> {
        int("n_classes", self.n_classes.into(), 1, MAX_CLASSES as i64)?;
        for (i, c) in self.classes.iter().take(self.n_classes.into()).enumerate() {
            for (channel, r) in [("R", c.r), ("G", c.g), ("B", c.b), ("S", c.s)] {
                if r.lo > r.hi {
                    return Err(TrackConfigError::EmptyRange {
                        class: i as u8,
                        channel,
                        lo: r.lo,
                        hi: r.hi,
                    });
                }
            }
        }
        int("dilations", self.dilations.into(), 0, MAX_MORPH as i64)?;
        int("erosions", self.erosions.into(), 0, MAX_MORPH as i64)?;
        int("min_area_ppm", self.min_area_ppm.into(), 0, 1_000_000)?;
        int("max_area_ppm", self.max_area_ppm.into(), 1, 1_000_000)?;
        int(
            "min_area_floor",
            self.min_area_floor.into(),
            1,
            (super::MAX_WIDTH * super::MAX_HEIGHT) as i64,
        )?;
        real("min_elongation", self.min_elongation, 1.0, 1000.0)?;
        real("gate_px", self.gate_px, 0.0, 10_000.0)?;
        int("max_missed", self.max_missed.into(), 0, 10_000)?;
        real("confidence_gain", self.confidence_gain, 0.0, 1.0)?;
        real("confidence_decay", self.confidence_decay, 0.0, 1.0)?;
        real("move_threshold_px", self.move_threshold_px, 0.0, 10_000.0)?;
        if let InterestRule::Class(c) = self.interest {
            int("interest.class", c.into(), 0, i64::from(self.n_classes) - 1)?;
        }
        if let Some(m) = &self.end_on {
            real("end_on.focal[0]", m.focal[0], 1.0, 1.0e6)?;
            real("end_on.focal[1]", m.focal[1], 1.0, 1.0e6)?;
            real("end_on.principal[0]", m.principal[0], -1.0e5, 1.0e5)?;
            real("end_on.principal[1]", m.principal[1], -1.0e5, 1.0e5)?;
            real("end_on.radius_mm", m.radius_mm, 0.01, 1000.0)?;
            real("end_on.cone_mm", m.cone_mm, 0.01, 1000.0)?;
        }
        Ok(())
    }

    /// The classes in use.
    pub fn active_classes(&self) -> &[ColorClass] {
        let n = usize::from(self.n_classes).min(MAX_CLASSES);
        &self.classes[..n]
    }

    /// The area bounds `(min, max)` in pixels for a frame of `pixels` pixels.
    pub fn area_bounds(&self, pixels: usize) -> (u32, u32) {
        let p = pixels as u64;
        let min = (u64::from(self.min_area_ppm) * p + 500_000) / 1_000_000;
        let max = (u64::from(self.max_area_ppm) * p + 500_000) / 1_000_000;
        let min = min.max(u64::from(self.min_area_floor));
        (
            min.min(u64::from(u32::MAX)) as u32,
            max.min(u64::from(u32::MAX)) as u32,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_is_valid_and_errors_name_fields() {
        assert_eq!(TrackConfig::default().validate(), Ok(()));
        let c = TrackConfig {
            dilations: 9,
            ..TrackConfig::default()
        };
        assert_eq!(
            c.validate(),
            Err(TrackConfigError::Int {
                field: "dilations",
                value: 9,
                min: 0,
                max: MAX_MORPH as i64
            })
        );
        let mut c = TrackConfig::default();
        c.classes[0].s = Range8::new(200, 100);
        assert!(matches!(
            c.validate(),
            Err(TrackConfigError::EmptyRange { channel: "S", .. })
        ));
        let c = TrackConfig {
            gate_px: f32::NAN,
            ..TrackConfig::default()
        };
        assert!(matches!(
            c.validate(),
            Err(TrackConfigError::Real {
                field: "gate_px",
                ..
            })
        ));
        let c = TrackConfig {
            interest: InterestRule::Class(1),
            ..TrackConfig::default()
        };
        assert!(c.validate().is_err());
    }

    #[test]
    fn area_bounds_follow_the_reference_rule() {
        let c = TrackConfig::default();
        // max(20, round(1.5e-4 * W * H)), as the reference pipeline.
        assert_eq!(c.area_bounds(1920 * 1080).0, 311);
        assert_eq!(c.area_bounds(960 * 1080).0, 156);
        assert_eq!(c.area_bounds(640 * 480).0, 46);
        assert_eq!(c.area_bounds(100 * 100).0, 20);
    }
}
