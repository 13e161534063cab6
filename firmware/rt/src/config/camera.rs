//! The `[camera]` table of the runtime's configuration: a stereo calibration and the
//! disparities derived from it.

use std::format;
use std::path::{Path, PathBuf};

use super::{CameraFile, RtConfigError, View, err};

/// A calibrated rig: the calibration file, its rectification, and the disparities the
/// controller works with, derived from them.
#[derive(Debug, Clone)]
pub struct RigCalibration {
    /// The calibration file (resolved).
    pub path: PathBuf,
    /// The calibration.
    pub calibration: autoscope_firmware::calib::StereoCalibration,
    /// Its rectification (`camera.alpha`).
    pub rectification: autoscope_firmware::calib::Rectification,
    /// Millimetres per calibration unit.
    pub unit_mm: f64,
    /// Disparity of the working distance, px.
    pub working_disp: f32,
    /// Disparity of the nearest distance, px (the stereo search range is this rounded up to
    /// a multiple of 16).
    pub nearest_disp: f32,
}

impl RigCalibration {
    /// The remap tables of both eyes.
    pub fn remap_tables(&self) -> [Vec<autoscope_firmware::rectify::MapEntry>; 2] {
        self.calibration.remap_tables(&self.rectification)
    }
}

/// Reads `[camera]`: the calibration, and from it the eye size, working disparity and
/// disparity range (which then may not be typed in `[view]`).
pub(super) fn camera_rig(
    cam: CameraFile,
    view: &View,
    base: &Path,
) -> Result<Option<RigCalibration>, RtConfigError> {
    let Some(file) = cam.calibration else {
        for (k, set) in [
            ("camera.alpha", cam.alpha.is_some()),
            ("camera.unit_mm", cam.unit_mm.is_some()),
            (
                "camera.working_distance_mm",
                cam.working_distance_mm.is_some(),
            ),
            ("camera.nearest_mm", cam.nearest_mm.is_some()),
        ] {
            if set {
                return Err(err(k, "set", "only with camera.calibration"));
            }
        }
        return Ok(None);
    };
    for (k, set) in [
        ("view.max_disp", view.max_disp.is_some()),
        ("view.working_disp", view.working_disp.is_some()),
    ] {
        if set {
            return Err(err(
                k,
                "set",
                "not with camera.calibration: it comes from the calibration (f * baseline / Z, \
                 with camera.working_distance_mm and camera.nearest_mm)",
            ));
        }
    }
    let path = base.join(&file);
    let size = match (view.eye_width, view.eye_height) {
        (Some(w), Some(h)) => Some((w, h)),
        _ => None,
    };
    let calibration = autoscope_firmware::calib::StereoCalibration::load(&path, size)
        .map_err(|e| err("camera.calibration", path.display(), e))?;
    let alpha = cam.alpha.unwrap_or(-1.0);
    if !(-1.0..=1.0).contains(&alpha) {
        return Err(err("camera.alpha", alpha, "-1..=1"));
    }
    let unit_mm = cam.unit_mm.unwrap_or(1.0);
    if !(unit_mm > 0.0 && unit_mm <= 1000.0) {
        return Err(err("camera.unit_mm", unit_mm, "0 < unit_mm <= 1000"));
    }
    let working = cam.working_distance_mm.unwrap_or(60.0);
    let nearest = cam.nearest_mm.unwrap_or(working / 2.5);
    if !(5.0..=500.0).contains(&working) {
        return Err(err("camera.working_distance_mm", working, "5..=500"));
    }
    if !(nearest >= 1.0 && nearest < working) {
        return Err(err(
            "camera.nearest_mm",
            nearest,
            format!("1 <= nearest_mm < working_distance_mm ({working})"),
        ));
    }
    // A squeezed side-by-side eye keeps its 2:1 pixels through the rectification.
    let aspect = f64::from(view.pixel_aspect.unwrap_or(2));
    let rectification = calibration.rectify_with_aspect(alpha, aspect);
    let disp = |z: f64| rectification.disparity_at(z / unit_mm) as f32;
    let (working_disp, nearest_disp) = (disp(working), disp(nearest));
    if !(nearest_disp <= 512.0 && working_disp >= 1.0) {
        return Err(err(
            "camera.nearest_mm",
            nearest,
            format!(
                "a disparity range 1..=512 px (this rig: {working_disp:.1} px at {working} mm, \
                 {nearest_disp:.1} px at {nearest} mm; check camera.unit_mm)"
            ),
        ));
    }
    Ok(Some(RigCalibration {
        path,
        calibration,
        rectification,
        unit_mm,
        working_disp,
        nearest_disp,
    }))
}
