//! `stereoRectify` and `initUndistortRectifyMap` as OpenCV computes them (the
//! `CALIB_ZERO_DISPARITY` path), and OpenCV's Rodrigues conversions.

extern crate std;

use std::vec::Vec;

use nalgebra::{Matrix3, Matrix3x4, Matrix4, Vector3};

use super::{Camera, Rectification, StereoCalibration};
use crate::rectify::MapEntry;

/// A rotation vector's matrix (OpenCV's `Rodrigues`).
pub fn rodrigues_to_matrix(r: &Vector3<f64>) -> Matrix3<f64> {
    let theta = r.norm();
    if theta < f64::EPSILON {
        return Matrix3::identity();
    }
    let (s, c) = theta.sin_cos();
    let n = r / theta;
    let cross = Matrix3::new(0.0, -n[2], n[1], n[2], 0.0, -n[0], -n[1], n[0], 0.0);
    Matrix3::identity() * c + n * n.transpose() * (1.0 - c) + cross * s
}

/// A rotation matrix's vector (OpenCV's `Rodrigues`, after projecting onto the nearest
/// rotation with an SVD as it does).
pub fn rodrigues_to_vector(m: &Matrix3<f64>) -> Vector3<f64> {
    let svd = m.svd(true, true);
    let r = match (svd.u, svd.v_t) {
        (Some(u), Some(vt)) => u * vt,
        _ => *m,
    };
    let (rx, ry, rz) = (
        r[(2, 1)] - r[(1, 2)],
        r[(0, 2)] - r[(2, 0)],
        r[(1, 0)] - r[(0, 1)],
    );
    let s = ((rx * rx + ry * ry + rz * rz) * 0.25).sqrt();
    let c = ((r.trace() - 1.0) * 0.5).clamp(-1.0, 1.0);
    let theta = c.acos();
    if s < 1e-5 {
        if c > 0.0 {
            return Vector3::zeros();
        }
        let t = |v: f64| ((v + 1.0) * 0.5).max(0.0).sqrt();
        let rx = t(r[(0, 0)]);
        let ry = t(r[(1, 1)]) * if r[(0, 1)] < 0.0 { -1.0 } else { 1.0 };
        let mut rz = t(r[(2, 2)]) * if r[(0, 2)] < 0.0 { -1.0 } else { 1.0 };
        if rx.abs() < ry.abs() && rx.abs() < rz.abs() && ((r[(1, 2)] > 0.0) != (ry * rz > 0.0)) {
            rz = -rz;
        }
        let v = Vector3::new(rx, ry, rz);
        return v * (theta / v.norm());
    }
    Vector3::new(rx, ry, rz) * (theta / (2.0 * s))
}

/// Inner (inscribed) and outer rectangles `[x, y, w, h]` of a camera's valid pixels after
/// undistortion through `rr` (OpenCV's `icvGetRectangles`, a 9 x 9 grid).
fn rectangles(cam: &Camera, rr: &Matrix3<f64>, size: (usize, usize)) -> ([f64; 4], [f64; 4]) {
    const N: usize = 9;
    let (w, h) = (size.0 as f64, size.1 as f64);
    let (mut ix0, mut ix1, mut iy0, mut iy1) = (
        -f64::from(f32::MAX),
        f64::from(f32::MAX),
        -f64::from(f32::MAX),
        f64::from(f32::MAX),
    );
    let (mut ox0, mut ox1, mut oy0, mut oy1) = (
        f64::from(f32::MAX),
        -f64::from(f32::MAX),
        f64::from(f32::MAX),
        -f64::from(f32::MAX),
    );
    for y in 0..N {
        for x in 0..N {
            let u = x as f64 * (w - 1.0) / (N - 1) as f64;
            let v = y as f64 * (h - 1.0) / (N - 1) as f64;
            let (px, py) = cam.undistort(u, v, rr);
            ox0 = ox0.min(px);
            ox1 = ox1.max(px);
            oy0 = oy0.min(py);
            oy1 = oy1.max(py);
            if x == 0 {
                ix0 = ix0.max(px);
            }
            if x == N - 1 {
                ix1 = ix1.min(px);
            }
            if y == 0 {
                iy0 = iy0.max(py);
            }
            if y == N - 1 {
                iy1 = iy1.min(py);
            }
        }
    }
    (
        [ix0, iy0, ix1 - ix0, iy1 - iy0],
        [ox0, oy0, ox1 - ox0, oy1 - oy0],
    )
}

pub(super) fn stereo_rectify(cal: &StereoCalibration, alpha: f64) -> Rectification {
    let (nx, ny) = (cal.size.0 as f64, cal.size.1 as f64);
    // Rotate each camera half way, then both about the optical axes so that the baseline lies
    // along x (or y for a vertical rig).
    let om = rodrigues_to_vector(&cal.r) * -0.5;
    let r_r = rodrigues_to_matrix(&om);
    let t = r_r * cal.t;
    let idx = if t[0].abs() > t[1].abs() { 0 } else { 1 };
    let c = t[idx];
    let nt = t.norm();
    let mut uu = Vector3::zeros();
    uu[idx] = if c > 0.0 { 1.0 } else { -1.0 };
    let mut ww = t.cross(&uu);
    let nw = ww.norm();
    if nw > 0.0 {
        ww *= (c.abs() / nt).acos() / nw;
    }
    let w_r = rodrigues_to_matrix(&ww);
    let r1 = w_r * r_r.transpose();
    let r2 = w_r * r_r;
    let t2 = r2 * cal.t;

    // The new focal length: the mean of the two along the other axis.
    let o = 1 - idx;
    let mut fc = (cal.left.matrix[(o, o)] + cal.right.matrix[(o, o)]) * 0.5;
    // Principal points centring each view's corners (single precision, as OpenCV's points).
    let mut cc = [[0.0f64; 2]; 2];
    for (k, (cam, rk)) in [(&cal.left, &r1), (&cal.right, &r2)]
        .into_iter()
        .enumerate()
    {
        let mut sum = [0.0f64; 2];
        for i in 0..4 {
            let u = f64::from(((i % 2) as f64 * (nx - 1.0)) as f32);
            let v = f64::from(((i / 2) as f64 * (ny - 1.0)) as f32);
            let (x, y) = cam.undistort(u, v, &Matrix3::identity());
            let p = rk * Vector3::new(f64::from(x as f32), f64::from(y as f32), 1.0);
            let z = if p[2] != 0.0 { 1.0 / p[2] } else { 1.0 };
            sum[0] += f64::from((p[0] * z * fc) as f32);
            sum[1] += f64::from((p[1] * z * fc) as f32);
        }
        cc[k] = [
            (nx - 1.0) / 2.0 - sum[0] / 4.0,
            (ny - 1.0) / 2.0 - sum[1] / 4.0,
        ];
    }
    // CALIB_ZERO_DISPARITY: one principal point for both views.
    let mean = [(cc[0][0] + cc[1][0]) * 0.5, (cc[0][1] + cc[1][1]) * 0.5];
    cc = [mean, mean];
    let projection = |cx: f64, cy: f64, tx: f64, f: f64| {
        let mut p = Matrix3x4::zeros();
        p[(0, 0)] = f;
        p[(1, 1)] = f;
        p[(0, 2)] = cx;
        p[(1, 2)] = cy;
        p[(2, 2)] = 1.0;
        p[(idx, 3)] = tx;
        p
    };
    let p1 = projection(cc[0][0], cc[0][1], 0.0, fc);
    let p2 = projection(cc[1][0], cc[1][1], t2[idx] * fc, fc);
    let alpha = alpha.min(1.0);
    let rr1 = p1.fixed_view::<3, 3>(0, 0) * r1;
    let rr2 = p2.fixed_view::<3, 3>(0, 0) * r2;
    let (in1, out1) = rectangles(&cal.left, &rr1, cal.size);
    let (in2, out2) = rectangles(&cal.right, &rr2, cal.size);
    let (cx1, cy1, cx2, cy2) = (cc[0][0], cc[0][1], cc[1][0], cc[1][1]);
    let mut s = 1.0;
    if alpha >= 0.0 {
        let (wm, hm) = (nx - 1.0, ny - 1.0);
        let scale_to = |r: &[f64; 4], cx: f64, cy: f64| {
            [
                cx / (cx - r[0]),
                cy / (cy - r[1]),
                (wm - cx) / (r[0] + r[2] - cx),
                (hm - cy) / (r[1] + r[3] - cy),
            ]
        };
        let s0 = scale_to(&in1, cx1, cy1)
            .into_iter()
            .chain(scale_to(&in2, cx2, cy2))
            .fold(f64::NEG_INFINITY, f64::max);
        let s1 = scale_to(&out1, cx1, cy1)
            .into_iter()
            .chain(scale_to(&out2, cx2, cy2))
            .fold(f64::INFINITY, f64::min);
        s = s0 * (1.0 - alpha) + s1 * alpha;
    }
    let baseline_term = s * (t2[idx] * fc);
    fc *= s;
    let p1 = projection(cx1, cy1, 0.0, fc);
    let p2 = projection(cx2, cy2, baseline_term, fc);
    let roi = |r: &[f64; 4], cx: f64, cy: f64| {
        let x = ((r[0] - cx) * s + cx).ceil() as i64;
        let y = ((r[1] - cy) * s + cy).ceil() as i64;
        let (w, h) = ((r[2] * s).floor() as i64, (r[3] * s).floor() as i64);
        let (x0, y0) = (x.max(0), y.max(0));
        let (x1, y1) = ((x + w).min(nx as i64), (y + h).min(ny as i64));
        [x0, y0, (x1 - x0).max(0), (y1 - y0).max(0)]
    };
    let d = if idx == 0 { cx1 - cx2 } else { cy1 - cy2 };
    let q = Matrix4::new(
        1.0,
        0.0,
        0.0,
        -cx1,
        0.0,
        1.0,
        0.0,
        -cy1,
        0.0,
        0.0,
        0.0,
        fc,
        0.0,
        0.0,
        -1.0 / t2[idx],
        d / t2[idx],
    );
    Rectification {
        r1,
        r2,
        p1,
        p2,
        q,
        roi: [roi(&in1, cx1, cy1), roi(&in2, cx2, cy2)],
    }
}

/// `initUndistortRectifyMap` for one eye, rounded to 1/32 pixel.
pub(super) fn remap_table(
    cam: &Camera,
    r: &Matrix3<f64>,
    p: &Matrix3<f64>,
    size: (usize, usize),
) -> Vec<MapEntry> {
    let (w, h) = size;
    let ir = (p * r).try_inverse().unwrap_or_else(Matrix3::zeros);
    let mut out = Vec::with_capacity(w * h);
    for i in 0..h {
        let fi = i as f64;
        let mut x_ = fi * ir[(0, 1)] + ir[(0, 2)];
        let mut y_ = fi * ir[(1, 1)] + ir[(1, 2)];
        let mut w_ = fi * ir[(2, 1)] + ir[(2, 2)];
        for _ in 0..w {
            let iw = 1.0 / w_;
            let (u, v) = cam.distort(x_ * iw, y_ * iw);
            out.push(MapEntry::from_f64(u, v));
            x_ += ir[(0, 0)];
            y_ += ir[(1, 0)];
            w_ += ir[(2, 0)];
        }
    }
    out
}
