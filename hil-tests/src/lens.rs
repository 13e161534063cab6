//! A real lens for the emulated endoscope: raw views rendered through a stereo calibration's
//! distortion and misalignment, so the closed loop exercises the controller's rectification.
//!
//! The emulator's scope frame stays the rectified frame of the calibration: its cameras sit at
//! `-b/2` and `+b/2` along X, and its ideal projection (the ground truth) is the rectified one,
//! `P1` and `P2` of `stereoRectify` (with the sensor's pixel aspect kept). Each raw pixel of eye
//! `k` looks along `R_k (x, y, 1)`, where `(x, y)` is the pixel undistorted through eye `k`'s
//! camera matrix and distortion, and `R_k` is the eye's rectifying rotation. The controller,
//! given the same calibration, rectifies the raw views back onto the ideal camera, up to its
//! 1/32-pixel bilinear resampling.

use std::sync::Arc;

use autoscope_firmware::calib::{Rectification, StereoCalibration};
use nalgebra::{Matrix3, Vector3};

use crate::HilError;
use crate::camera::CameraConfig;

/// Fixed-point iterations that invert the distortion for the ray table (OpenCV's
/// `undistortPoints` stops at 5; a table computed once can afford convergence).
const UNDISTORT_ITERATIONS: usize = 64;

/// The lens of a calibrated emulated camera.
#[derive(Debug, Clone, PartialEq)]
pub struct Lens {
    /// The calibration the views are rendered through.
    pub calibration: StereoCalibration,
    /// Its rectification (alpha -1, the camera's pixel aspect).
    pub rectification: Rectification,
    /// Per eye, per raw pixel (row-major): the ray `(X / Z, Y / Z)` in the scope frame.
    rays: [Vec<[f64; 2]>; 2],
    /// The largest distance between a raw pixel and where the ideal camera sees its ray, px:
    /// instrument image boxes computed with the ideal camera grow by this much.
    pub margin_px: f64,
}

impl Lens {
    /// The rays of row `j` of eye `eye` (0 left, 1 right), `width` entries.
    pub fn row(&self, eye: usize, j: usize, width: usize) -> &[[f64; 2]] {
        self.rays[eye.min(1)]
            .get(j * width..(j + 1) * width)
            .unwrap_or(&[])
    }
}

/// `camera` seen through the calibration: the ideal (rectified) camera becomes the
/// calibration's rectified one, and the raw views are rendered through its lenses. The
/// calibration's translation is taken in mm.
pub fn calibrated(camera: &CameraConfig, cal: StereoCalibration) -> Result<CameraConfig, HilError> {
    if cal.size != (camera.width, camera.height) {
        return Err(HilError::invalid(
            "calibration image size",
            format!("{} x {}", cal.size.0, cal.size.1),
            format!("the camera's eyes, {} x {}", camera.width, camera.height),
        ));
    }
    let rect = cal.rectify_with_aspect(-1.0, camera.pixel_aspect);
    let (f, fy) = (rect.p1[(0, 0)], rect.p1[(1, 1)]);
    let (cx, cy) = (rect.p1[(0, 2)], rect.p1[(1, 2)]);
    let (w, h) = cal.size;
    let mut margin: f64 = 0.0;
    let mut rays = [Vec::with_capacity(w * h), Vec::with_capacity(w * h)];
    for (eye, (cam, r)) in [(&cal.left, &rect.r1), (&cal.right, &rect.r2)]
        .into_iter()
        .enumerate()
    {
        let r: Matrix3<f64> = *r;
        for j in 0..h {
            for i in 0..w {
                let (x, y) = cam.undistort_iterated(
                    i as f64,
                    j as f64,
                    &Matrix3::identity(),
                    UNDISTORT_ITERATIONS,
                );
                let d = r * Vector3::new(x, y, 1.0);
                let ray = if d[2] > 1e-6 {
                    [d[0] / d[2], d[1] / d[2]]
                } else {
                    [f64::NAN, f64::NAN]
                };
                // Where the ideal camera of this eye images the ray: its principal point is
                // the left one shifted by the disparity at infinity (0 with zero disparity).
                let ci = if eye == 0 { cx } else { rect.p2[(0, 2)] };
                let (u, v) = (ci + f * ray[0], cy + fy * ray[1]);
                if u.is_finite() && v.is_finite() {
                    margin = margin.max((u - i as f64).abs()).max((v - j as f64).abs());
                }
                rays[eye].push(ray);
            }
        }
    }
    let mut out = camera.clone();
    out.focal_px = f;
    out.pixel_aspect = fy / f;
    out.baseline_mm = rect.baseline();
    out.principal = Some([cx, cy]);
    out.lens = Some(Arc::new(Lens {
        calibration: cal,
        rectification: rect,
        rays,
        margin_px: margin.ceil() + 1.0,
    }));
    Ok(out)
}

/// `camera` through the calibration file at `path` (see [`calibrated`]).
pub fn load_onto(camera: &CameraConfig, path: &std::path::Path) -> Result<CameraConfig, HilError> {
    let cal = StereoCalibration::load(path, Some((camera.width, camera.height)))
        .map_err(|e| HilError::file("read the calibration", path, e))?;
    calibrated(camera, cal)
}
