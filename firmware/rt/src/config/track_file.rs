//! The tracker's TOML: `autoscope track --config`, and the `[track]` table of the runtime's
//! configuration.

use std::format;
use std::string::String;
#[allow(unused_imports)]
use std::vec::Vec;

use serde::Deserialize;

use super::RtConfigError;

use autoscope_firmware::track::{ColorClass, InterestRule, MAX_CLASSES, Range8, TrackConfig};

/// A TOML colour class: inclusive `[lo, hi]` per channel.
#[derive(Deserialize, Debug)]
#[serde(deny_unknown_fields)]
#[allow(missing_docs)]
pub struct ClassFile {
    r: Option<[u8; 2]>,
    g: Option<[u8; 2]>,
    b: Option<[u8; 2]>,
    s: Option<[u8; 2]>,
}

#[derive(Deserialize, Debug)]
#[serde(untagged)]
#[allow(missing_docs)]
pub enum InterestFile {
    Class(u8),
    Rule(String),
}

/// The tracker's TOML (`autoscope track --config`, the `[track]` table of the runtime's
/// configuration): every field optional, defaults from `TrackConfig::default()`.
#[derive(Deserialize, Debug, Default)]
#[serde(deny_unknown_fields)]
#[allow(missing_docs)]
pub struct TrackFile {
    class: Option<Vec<ClassFile>>,
    dilations: Option<u8>,
    erosions: Option<u8>,
    min_area_ppm: Option<u32>,
    min_area_floor: Option<u32>,
    max_area_ppm: Option<u32>,
    min_elongation: Option<f32>,
    gate_px: Option<f32>,
    max_missed: Option<u16>,
    confidence_gain: Option<f32>,
    confidence_decay: Option<f32>,
    move_threshold_px: Option<f32>,
    interest: Option<InterestFile>,
    marker_radius_mm: Option<f32>,
    tip_cone_mm: Option<f32>,
}

/// The marked instrument's radius, mm, when `[track]` does not say: a 5 mm instrument, the
/// common laparoscopic size (and the emulator's).
pub const DEFAULT_MARKER_RADIUS_MM: f32 = 2.5;
/// The length of its pointed end, mm, when `[track]` does not say (the emulator's).
pub const DEFAULT_TIP_CONE_MM: f32 = 3.5;

impl TrackFile {
    /// `(marker_radius_mm, tip_cone_mm)`, checked; `None` when `tip_cone_mm = 0` turns the
    /// end-on model off (a round or flat end).
    pub fn marker_shape(file: Option<&Self>) -> Result<Option<(f32, f32)>, RtConfigError> {
        let radius = file
            .and_then(|f| f.marker_radius_mm)
            .unwrap_or(DEFAULT_MARKER_RADIUS_MM);
        let cone = file
            .and_then(|f| f.tip_cone_mm)
            .unwrap_or(DEFAULT_TIP_CONE_MM);
        for (key, v, lo) in [
            ("marker_radius_mm", radius, 0.1),
            ("tip_cone_mm", cone, 0.0),
        ] {
            if !(v >= lo && v <= 100.0) {
                return Err(RtConfigError {
                    key: key.into(),
                    value: v.to_string(),
                    allowed: format!("{lo}..=100 (mm)"),
                });
            }
        }
        Ok((cone > 0.0).then_some((radius, cone)))
    }
}

fn range8(v: Option<[u8; 2]>, default: Range8) -> Range8 {
    v.map_or(default, |[lo, hi]| Range8::new(lo, hi))
}

/// Applies `f` over `cfg` (the ranges are checked when the tracker is built).
pub fn apply_track_file(cfg: &mut TrackConfig, f: TrackFile) -> Result<(), RtConfigError> {
    if let Some(classes) = f.class {
        if classes.is_empty() || classes.len() > MAX_CLASSES {
            return Err(RtConfigError {
                key: "class".into(),
                value: format!("{} tables", classes.len()),
                allowed: format!("1..={MAX_CLASSES} [[class]] tables"),
            });
        }
        let d = ColorClass::GREEN_MARKER;
        for (slot, c) in cfg.classes.iter_mut().zip(&classes) {
            *slot = ColorClass {
                r: range8(c.r, d.r),
                g: range8(c.g, d.g),
                b: range8(c.b, d.b),
                s: range8(c.s, d.s),
            };
        }
        cfg.n_classes = classes.len() as u8;
    }
    macro_rules! set {
        ($($f:ident),*) => { $( if let Some(v) = f.$f { cfg.$f = v; } )* };
    }
    set!(
        dilations,
        erosions,
        min_area_ppm,
        min_area_floor,
        max_area_ppm,
        min_elongation,
        gate_px,
        max_missed,
        confidence_gain,
        confidence_decay,
        move_threshold_px
    );
    match f.interest {
        None => {}
        Some(InterestFile::Class(c)) => cfg.interest = InterestRule::Class(c),
        Some(InterestFile::Rule(s)) if s == "last-moved" => cfg.interest = InterestRule::LastMoved,
        Some(InterestFile::Rule(s)) => {
            return Err(RtConfigError {
                key: "interest".into(),
                value: format!("{s:?}"),
                allowed: "\"last-moved\" or a class index".into(),
            });
        }
    }
    Ok(())
}
