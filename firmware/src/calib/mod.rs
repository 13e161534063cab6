//! Stereo calibrations and their rectification (std code, computed once at start-up).
//!
//! [`StereoCalibration`] reads an OpenCV calibration (FileStorage YAML or XML: `M1 D1 M2 D2 R T`
//! and the image size, with or without `R1 R2 P1 P2 Q`). [`StereoCalibration::rectify`] computes
//! the rectification as OpenCV's `stereoRectify` does (flag `CALIB_ZERO_DISPARITY`, the same
//! `alpha`), and [`StereoCalibration::remap_tables`] the per-pixel tables of
//! `initUndistortRectifyMap`, rounded to the 1/32-pixel [`MapEntry`] the no_std core applies
//! every frame ([`crate::rectify`]). docs/cameras.md has the model and the comparison with
//! OpenCV.

extern crate std;

pub mod filestorage;
mod stereo_rectify;

use stereo_rectify::{remap_table, stereo_rectify};
pub use stereo_rectify::{rodrigues_to_matrix, rodrigues_to_vector};

use std::collections::BTreeMap;
use std::format;
use std::string::{String, ToString};
use std::vec::Vec;

use nalgebra::{Matrix3, Matrix3x4, Matrix4, Vector3};

use crate::rectify::MapEntry;
use filestorage::Node;

/// Distortion coefficients OpenCV's model has at most without the tilted sensor (k1 k2 p1 p2
/// k3 k4 k5 k6 s1 s2 s3 s4).
pub const MAX_DISTORTION: usize = 12;

/// One camera's intrinsics.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    /// Camera matrix `[fx 0 cx; 0 fy cy; 0 0 1]`.
    pub matrix: Matrix3<f64>,
    /// Distortion coefficients in OpenCV's order, zero past those given.
    pub distortion: [f64; MAX_DISTORTION],
    /// How many coefficients the file gave (0, 4, 5, 8 or 12).
    pub distortion_len: usize,
}

impl Camera {
    /// A pinhole camera without distortion.
    pub fn pinhole(fx: f64, fy: f64, cx: f64, cy: f64) -> Self {
        Self {
            matrix: Matrix3::new(fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0),
            distortion: [0.0; MAX_DISTORTION],
            distortion_len: 0,
        }
    }

    /// Projects normalised, undistorted coordinates `(x, y)` (camera frame, `z = 1`) to pixels
    /// through the distortion model.
    pub fn distort(&self, x: f64, y: f64) -> (f64, f64) {
        let k = &self.distortion;
        let (x2, y2) = (x * x, y * y);
        let r2 = x2 + y2;
        let xy2 = 2.0 * x * y;
        let kr = (1.0 + ((k[4] * r2 + k[1]) * r2 + k[0]) * r2)
            / (1.0 + ((k[7] * r2 + k[6]) * r2 + k[5]) * r2);
        let xd = x * kr + k[2] * xy2 + k[3] * (r2 + 2.0 * x2) + k[8] * r2 + k[9] * r2 * r2;
        let yd = y * kr + k[2] * (r2 + 2.0 * y2) + k[3] * xy2 + k[10] * r2 + k[11] * r2 * r2;
        let m = &self.matrix;
        (m[(0, 0)] * xd + m[(0, 2)], m[(1, 1)] * yd + m[(1, 2)])
    }

    /// Undistorts pixel `(u, v)` to normalised coordinates, then maps them through `rr` (the
    /// rectified camera matrix times the rectifying rotation; identity for normalised output):
    /// OpenCV's `undistortPoints` with its default five fixed-point iterations.
    pub fn undistort(&self, u: f64, v: f64, rr: &Matrix3<f64>) -> (f64, f64) {
        self.undistort_iterated(u, v, rr, 5)
    }

    /// [`undistort`](Self::undistort) with `iterations` fixed-point steps (a table computed
    /// once can afford to converge).
    pub fn undistort_iterated(
        &self,
        u: f64,
        v: f64,
        rr: &Matrix3<f64>,
        iterations: usize,
    ) -> (f64, f64) {
        let m = &self.matrix;
        let k = &self.distortion;
        let (x0, y0) = ((u - m[(0, 2)]) / m[(0, 0)], (v - m[(1, 2)]) / m[(1, 1)]);
        let (mut x, mut y) = (x0, y0);
        if self.distortion_len > 0 {
            for _ in 0..iterations {
                let r2 = x * x + y * y;
                let icdist = (1.0 + ((k[7] * r2 + k[6]) * r2 + k[5]) * r2)
                    / (1.0 + ((k[4] * r2 + k[1]) * r2 + k[0]) * r2);
                if icdist < 0.0 {
                    (x, y) = (x0, y0);
                    break;
                }
                let dx =
                    2.0 * k[2] * x * y + k[3] * (r2 + 2.0 * x * x) + k[8] * r2 + k[9] * r2 * r2;
                let dy =
                    k[2] * (r2 + 2.0 * y * y) + 2.0 * k[3] * x * y + k[10] * r2 + k[11] * r2 * r2;
                x = (x0 - dx) * icdist;
                y = (y0 - dy) * icdist;
            }
        }
        let p = rr * Vector3::new(x, y, 1.0);
        (p[0] / p[2], p[1] / p[2])
    }
}

/// A rectification: rotations and projection matrices of both eyes, as `stereoRectify` gives.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rectification {
    /// Left rectifying rotation.
    pub r1: Matrix3<f64>,
    /// Right rectifying rotation.
    pub r2: Matrix3<f64>,
    /// Left rectified projection.
    pub p1: Matrix3x4<f64>,
    /// Right rectified projection (`P2[0][3] = -f * baseline` for a horizontal rig).
    pub p2: Matrix3x4<f64>,
    /// Disparity-to-depth matrix.
    pub q: Matrix4<f64>,
    /// Valid pixels of each rectified view, `[x, y, width, height]`.
    pub roi: [[i64; 4]; 2],
}

impl Rectification {
    /// The rectified focal length, pixels.
    pub fn focal_px(&self) -> f64 {
        self.p1[(0, 0)]
    }

    /// The baseline in calibration units (the translation's units).
    pub fn baseline(&self) -> f64 {
        (self.p2[(0, 3)] / self.p2[(0, 0)]).abs()
    }

    /// The disparity, pixels, of a point at distance `z` (calibration units) from the lens.
    pub fn disparity_at(&self, z: f64) -> f64 {
        self.focal_px() * self.baseline() / z
    }
}

/// A calibration that could not be read or used.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CalibError {
    /// The key (or `<file>`) at fault.
    pub key: String,
    /// What is wrong.
    pub message: String,
}

impl std::fmt::Display for CalibError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "calibration: {}: {}", self.key, self.message)
    }
}

impl std::error::Error for CalibError {}

fn cerr(key: &str, message: impl ToString) -> CalibError {
    CalibError {
        key: key.to_string(),
        message: message.to_string(),
    }
}

/// A stereo rig's calibration.
#[derive(Debug, Clone, PartialEq)]
pub struct StereoCalibration {
    /// Image width and height of each eye, pixels.
    pub size: (usize, usize),
    /// Left camera.
    pub left: Camera,
    /// Right camera.
    pub right: Camera,
    /// Rotation from the left camera's frame to the right's.
    pub r: Matrix3<f64>,
    /// Translation from the left camera's frame to the right's (calibration units).
    pub t: Vector3<f64>,
    /// `R1 R2 P1 P2 Q` as stored in the file, if it had them.
    pub stored: Option<Rectification>,
}

fn find<'a>(m: &'a BTreeMap<String, Node>, names: &[&str]) -> Option<(&'a str, &'a Node)> {
    names
        .iter()
        .find_map(|n| m.get_key_value(*n).map(|(k, v)| (k.as_str(), v)))
}

/// A matrix node found by one of its names: (the name, rows, columns, row-major data).
type Found<'a> = (&'a str, usize, usize, &'a [f64]);

fn matrix<'a>(
    m: &'a BTreeMap<String, Node>,
    names: &[&str],
) -> Result<Option<Found<'a>>, CalibError> {
    match find(m, names) {
        None => Ok(None),
        Some((k, Node::Matrix { rows, cols, data })) => {
            if let Some(v) = data.iter().find(|v| !v.is_finite()) {
                return Err(cerr(k, format!("holds {v}, not a finite number")));
            }
            Ok(Some((k, *rows, *cols, data)))
        }
        Some((k, _)) => Err(cerr(k, "is not a matrix")),
    }
}

fn required<'a>(m: &'a BTreeMap<String, Node>, names: &[&str]) -> Result<Found<'a>, CalibError> {
    matrix(m, names)?.ok_or_else(|| {
        cerr(
            names[0],
            format!("missing (looked for {})", names.join(", ")),
        )
    })
}

fn camera(m: &BTreeMap<String, Node>, eye: usize) -> Result<Camera, CalibError> {
    let (kn, dn): (&[&str], &[&str]) = if eye == 1 {
        (
            &["M1", "K1", "cameraMatrix1", "camera_matrix_left"],
            &["D1", "distCoeffs1", "dist_coeffs_left"],
        )
    } else {
        (
            &["M2", "K2", "cameraMatrix2", "camera_matrix_right"],
            &["D2", "distCoeffs2", "dist_coeffs_right"],
        )
    };
    let (key, r, c, a) = required(m, kn)?;
    if (r, c) != (3, 3) {
        return Err(cerr(key, format!("is {r} x {c}, a camera matrix is 3 x 3")));
    }
    let k3 = Matrix3::from_row_slice(a);
    let (fx, fy) = (k3[(0, 0)], k3[(1, 1)]);
    if !(fx > 0.0 && fy > 0.0) || k3[(2, 2)] != 1.0 || k3[(0, 1)] != 0.0 {
        return Err(cerr(
            key,
            format!(
                "fx = {fx}, fy = {fy}, skew {}, m22 {}: positive focal lengths, no skew, m22 = 1",
                k3[(0, 1)],
                k3[(2, 2)]
            ),
        ));
    }
    let mut distortion = [0.0; MAX_DISTORTION];
    let mut distortion_len = 0;
    if let Some((dkey, r, c, d)) = matrix(m, dn)? {
        let n = r * c;
        if n == 14 {
            return Err(cerr(
                dkey,
                "the tilted-sensor model (14 coefficients) is not supported",
            ));
        }
        if !matches!(n, 0 | 4 | 5 | 8 | 12) || (r != 1 && c != 1 && n != 0) {
            return Err(cerr(
                dkey,
                format!("has {n} coefficients: 4, 5, 8 or 12 in one row"),
            ));
        }
        distortion[..n].copy_from_slice(d);
        distortion_len = n;
    }
    Ok(Camera {
        matrix: k3,
        distortion,
        distortion_len,
    })
}

fn size(m: &BTreeMap<String, Node>) -> Result<Option<(usize, usize)>, CalibError> {
    let count = |k: &str, v: f64| {
        if (16.0..=8192.0).contains(&v) && v.fract() == 0.0 {
            Ok(v as usize)
        } else {
            Err(cerr(
                k,
                format!("{v} is not an image dimension (16..=8192)"),
            ))
        }
    };
    for (wk, hk) in [
        ("image_width", "image_height"),
        ("width", "height"),
        ("imageWidth", "imageHeight"),
    ] {
        if let (Some(Node::Number(w)), Some(Node::Number(h))) = (m.get(wk), m.get(hk)) {
            return Ok(Some((count(wk, *w)?, count(hk, *h)?)));
        }
    }
    if let Some((k, r, c, d)) = matrix(m, &["imageSize", "image_size", "size"])? {
        if r * c != 2 {
            return Err(cerr(k, "an image size is [width, height]"));
        }
        return Ok(Some((count(k, d[0])?, count(k, d[1])?)));
    }
    Ok(None)
}

impl StereoCalibration {
    /// Reads a calibration from FileStorage text; `size` is the eye size to use when the file
    /// has none (an error if it has a different one).
    pub fn parse(text: &str, size_hint: Option<(usize, usize)>) -> Result<Self, CalibError> {
        let m = filestorage::parse(text).map_err(|e| cerr("<file>", e))?;
        let left = camera(&m, 1)?;
        let right = camera(&m, 2)?;
        let (rk, rr, rc, ra) = required(&m, &["R", "rotation"])?;
        let r = match (rr, rc) {
            (3, 3) => {
                let r = Matrix3::from_row_slice(ra);
                let err = (r * r.transpose() - Matrix3::identity()).abs().max();
                if err > 1e-3 || r.determinant() < 0.0 {
                    return Err(cerr(
                        rk,
                        format!("is not a rotation (|R R^T - I| = {err:.2e})"),
                    ));
                }
                r
            }
            (3, 1) | (1, 3) => rodrigues_to_matrix(&Vector3::from_row_slice(ra)),
            _ => {
                return Err(cerr(
                    rk,
                    format!("is {rr} x {rc}: a 3 x 3 rotation or a rotation vector"),
                ));
            }
        };
        let (tk, tr, tc, ta) = required(&m, &["T", "translation"])?;
        if tr * tc != 3 {
            return Err(cerr(tk, format!("is {tr} x {tc}: a 3-vector")));
        }
        let t = Vector3::from_row_slice(ta);
        if t.norm() == 0.0 {
            return Err(cerr(tk, "is zero: the two cameras are at the same place"));
        }
        let size = match (size(&m)?, size_hint) {
            (Some(s), Some(h)) if s != h => {
                return Err(cerr(
                    "image_width",
                    format!(
                        "the calibration is for {} x {}, the images are {} x {}",
                        s.0, s.1, h.0, h.1
                    ),
                ));
            }
            (Some(s), _) | (None, Some(s)) => s,
            (None, None) => {
                return Err(cerr(
                    "image_width",
                    "missing (image_width and image_height, or imageSize), and no image gives it",
                ));
            }
        };
        let stored = stored_rectification(&m)?;
        Ok(Self {
            size,
            left,
            right,
            r,
            t,
            stored,
        })
    }

    /// Reads a calibration file.
    pub fn load(
        path: &std::path::Path,
        size_hint: Option<(usize, usize)>,
    ) -> Result<Self, CalibError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| cerr("<file>", format!("{}: {e}", path.display())))?;
        Self::parse(&text, size_hint)
    }

    /// The rectification, as `cv::stereoRectify(..., CALIB_ZERO_DISPARITY, alpha)` with the new
    /// image size equal to the calibration's: `alpha` < 0 keeps the default scaling, 0 shows
    /// only valid pixels, 1 keeps every source pixel.
    pub fn rectify(&self, alpha: f64) -> Rectification {
        stereo_rectify(self, alpha)
    }

    /// [`rectify`](Self::rectify) for a sensor whose pixels are `aspect` times as wide as
    /// tall (2: one eye of a side-by-side frame squeezed into half the width), keeping the
    /// aspect: the rig is rectified as if its pixels were square (`fx * aspect`, and the pixel
    /// centres' `(u + 0.5) * aspect - 0.5`), then squeezed back, so the rectified view keeps
    /// the raw view's field of view and `P[1][1] / P[0][0] = aspect`. `aspect` 1 is exactly
    /// `rectify`. The returned `q` is the square-pixel rig's.
    pub fn rectify_with_aspect(&self, alpha: f64, aspect: f64) -> Rectification {
        if aspect == 1.0 || !(aspect.is_finite() && aspect > 0.0) {
            return self.rectify(alpha);
        }
        let unsqueeze = |c: &Camera| {
            let mut c = *c;
            c.matrix[(0, 0)] *= aspect;
            c.matrix[(0, 2)] = (c.matrix[(0, 2)] + 0.5) * aspect - 0.5;
            c
        };
        let square = Self {
            size: ((self.size.0 as f64 * aspect).round() as usize, self.size.1),
            left: unsqueeze(&self.left),
            right: unsqueeze(&self.right),
            stored: None,
            ..self.clone()
        };
        let mut r = stereo_rectify(&square, alpha);
        for p in [&mut r.p1, &mut r.p2] {
            p[(0, 0)] /= aspect;
            p[(0, 2)] = (p[(0, 2)] + 0.5) / aspect - 0.5;
            p[(0, 3)] /= aspect;
        }
        for roi in &mut r.roi {
            let x0 = (roi[0] as f64 / aspect).ceil() as i64;
            let x1 = ((roi[0] + roi[2]) as f64 / aspect).floor() as i64;
            roi[0] = x0;
            roi[2] = (x1 - x0).max(0);
        }
        r
    }

    /// The two eyes' remap tables for `rect` (row-major, one entry per rectified pixel).
    pub fn remap_tables(&self, rect: &Rectification) -> [Vec<MapEntry>; 2] {
        let p1 = rect.p1.fixed_view::<3, 3>(0, 0).into_owned();
        let p2 = rect.p2.fixed_view::<3, 3>(0, 0).into_owned();
        [
            remap_table(&self.left, &rect.r1, &p1, self.size),
            remap_table(&self.right, &rect.r2, &p2, self.size),
        ]
    }
}

fn stored_rectification(m: &BTreeMap<String, Node>) -> Result<Option<Rectification>, CalibError> {
    let get = |k: &str, r: usize, c: usize| -> Result<Option<Vec<f64>>, CalibError> {
        match matrix(m, &[k])? {
            None => Ok(None),
            Some((_, rr, cc, d)) if (rr, cc) == (r, c) => Ok(Some(d.to_vec())),
            Some((k, rr, cc, _)) => Err(cerr(k, format!("is {rr} x {cc}, expected {r} x {c}"))),
        }
    };
    let (Some(r1), Some(r2), Some(p1), Some(p2)) = (
        get("R1", 3, 3)?,
        get("R2", 3, 3)?,
        get("P1", 3, 4)?,
        get("P2", 3, 4)?,
    ) else {
        return Ok(None);
    };
    let q = get("Q", 4, 4)?.map_or(Matrix4::zeros(), |q| Matrix4::from_row_slice(&q));
    Ok(Some(Rectification {
        r1: Matrix3::from_row_slice(&r1),
        r2: Matrix3::from_row_slice(&r2),
        p1: Matrix3x4::from_row_slice(&p1),
        p2: Matrix3x4::from_row_slice(&p2),
        q,
        roi: [[0; 4]; 2],
    }))
}

#[cfg(test)]
mod tests;
