//! The `[activity]` table of the runtime's configuration.

use std::format;
use std::string::String;

use serde::Deserialize;

use super::{RtConfigError, err};

/// `[activity]`: every field optional, over the defaults the eye's configuration derived.
#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub(super) struct Activity {
    stale_after_ms: Option<u64>,
    depth_band: Option<[f32; 2]>,
    depth_falloff: Option<f32>,
    central_zone: Option<f32>,
    smoothing_tau_ms: Option<u64>,
    weights: Option<[f32; 3]>,
    fallback_posture_score: Option<f32>,
    fallback_activity: Option<f32>,
}

/// Applies the `[activity]` table, checked as a whole by `ActivityConfig::validate`.
pub(super) fn apply_activity(
    a: &mut autoscope_firmware::activity::ActivityConfig,
    f: Activity,
) -> Result<(), RtConfigError> {
    if let Some(ms) = f.stale_after_ms {
        a.stale_after_us = ms.saturating_mul(1000);
    }
    if let Some(ms) = f.smoothing_tau_ms {
        a.smoothing_tau_us = ms.saturating_mul(1000);
    }
    a.depth_band = f.depth_band.unwrap_or(a.depth_band);
    a.depth_falloff = f.depth_falloff.unwrap_or(a.depth_falloff);
    a.central_zone = f.central_zone.unwrap_or(a.central_zone);
    a.weights = f.weights.unwrap_or(a.weights);
    a.fallback_posture_score = f.fallback_posture_score.unwrap_or(a.fallback_posture_score);
    a.fallback_activity = f.fallback_activity.unwrap_or(a.fallback_activity);
    a.validate().map_err(|e| {
        let autoscope_firmware::activity::ActivityError::OutOfRange {
            field,
            value,
            min,
            max,
        } = e;
        // The table's keys are in ms where the field is in us.
        let (key, scale) = match field {
            "stale_after_us" => ("stale_after_ms".into(), 1e-3),
            "smoothing_tau_us" => ("smoothing_tau_ms".into(), 1e-3),
            f => (String::from(f), 1.0),
        };
        err(
            &format!("activity.{key}"),
            value * scale,
            format!("{}..={}", min * scale, max * scale),
        )
    })
}
