//! The stereo endoscope renderer: rectified left/right RGB8 views of a textured tissue surface
//! and instruments (dark metallic shafts from their own trocars, with a coloured marker on the
//! distal 10 mm), lit by a light at the scope tip (distance falloff, Lambert shading, white
//! specular highlights on tissue and shafts) with seeded sensor noise; and the exact ground
//! truth of every frame.
//!
//! Camera convention (binding: the controller relies on it). The scope frame has X right, Y
//! down, Z forward along the optical axis, which lies midway between the two rectified
//! cameras: the left camera sits at `-b/2`, the right at `+b/2` along X. A point (X, Y, Z)
//! projects to `xL = cx + f (X + b/2) / Z`, `xR = cx + f (X - b/2) / Z`, `y = cy + f Y / Z`,
//! disparity `d = xL - xR = f b / Z`. Pixel `(i, j)` has its centre at coordinates `(i, j)`;
//! `cx = (width - 1) / 2`, `cy = (height - 1) / 2`.
//!
//! World frame: origin at the remote centre of motion (the scope's trocar), X right, Y down,
//! Z into the patient. The scope axis for pan `p` and tilt `t` is
//! `(sin p cos t, -sin t, cos p cos t)`; the camera tip sits at `insertion` along it.

use crate::rng::SplitMix64;

mod exposure;
mod geometry;
mod instrument;
mod render;
mod tissue;
pub use exposure::*;
use geometry::*;
pub use instrument::*;
pub use render::*;
pub use tissue::*;

/// A 3-vector.
pub type V3 = [f64; 3];

fn add(a: V3, b: V3) -> V3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}
fn sub(a: V3, b: V3) -> V3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
fn scale(a: V3, s: f64) -> V3 {
    [a[0] * s, a[1] * s, a[2] * s]
}
fn dot(a: V3, b: V3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}
fn norm(a: V3) -> V3 {
    let l = dot(a, a).sqrt();
    if l > 0.0 { scale(a, 1.0 / l) } else { a }
}

/// The pose of the scope's camera frame in the world.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScopePose {
    /// The camera tip (midway between the two cameras), world mm.
    pub origin: V3,
    /// Camera X axis (right) in world coordinates.
    pub x: V3,
    /// Camera Y axis (down).
    pub y: V3,
    /// Camera Z axis (forward, the optical axis).
    pub z: V3,
}

impl ScopePose {
    /// The camera frame for the robot joints (pan deg, tilt deg, insertion mm).
    pub fn from_joints(pan_deg: f64, tilt_deg: f64, insertion_mm: f64) -> Self {
        let (sp, cp) = pan_deg.to_radians().sin_cos();
        let (st, ct) = tilt_deg.to_radians().sin_cos();
        let z = [sp * ct, -st, cp * ct];
        let x = [cp, 0.0, -sp];
        let y = [st * sp, ct, st * cp];
        Self {
            origin: scale(z, insertion_mm),
            x,
            y,
            z,
        }
    }

    /// A world point in scope coordinates.
    pub fn to_camera(&self, p: V3) -> V3 {
        let d = sub(p, self.origin);
        [dot(d, self.x), dot(d, self.y), dot(d, self.z)]
    }

    /// A scope-frame point in world coordinates.
    pub fn to_world(&self, c: V3) -> V3 {
        add(
            self.origin,
            add(
                scale(self.x, c[0]),
                add(scale(self.y, c[1]), scale(self.z, c[2])),
            ),
        )
    }
}

/// Optics and sensor of the stereo endoscope.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraConfig {
    /// Width of one eye's image, pixels.
    pub width: usize,
    /// Height, pixels.
    pub height: usize,
    /// Horizontal focal length, pixels (disparities are in these pixels).
    pub focal_px: f64,
    /// Pixel aspect, width over height (2: one eye of a side-by-side frame, each pixel twice
    /// as wide as tall); the vertical focal length is `focal_px * pixel_aspect`.
    pub pixel_aspect: f64,
    /// Stereo baseline, mm.
    pub baseline_mm: f64,
    /// Standard deviation of the sensor noise, 8-bit levels.
    pub noise_sigma: f64,
    /// Distance at which the light gain is 1, mm.
    pub light_ref_mm: f64,
    /// Shutter time, ms: a moving instrument is smeared over the path it takes while the
    /// shutter is open, and the whole view over the scope's own motion (see
    /// [`StereoRenderer::render_exposure`]).
    pub exposure_ms: f64,
    /// Peak of the markers' specular highlight, 8-bit levels at gain 1, added to every channel
    /// (0: matte markers, as coloured tape is; [`GLOSSY_MARKER`]: a glossy one).
    pub marker_gloss: f64,
    /// The principal point `(cx, cy)` of the ideal (rectified) camera; `None` is the image
    /// centre.
    pub principal: Option<[f64; 2]>,
    /// A calibrated lens: raw views rendered through its distortion and misalignment (see
    /// [`crate::lens`]); `None` renders the ideal rectified views.
    pub lens: Option<std::sync::Arc<crate::lens::Lens>>,
}

impl CameraConfig {
    /// 640 x 480 per eye, 70 degree horizontal field of view, 4 mm baseline (tests).
    pub fn test() -> Self {
        Self {
            width: 640,
            height: 480,
            focal_px: 457.0,
            pixel_aspect: 1.0,
            baseline_mm: 4.0,
            noise_sigma: 2.0,
            light_ref_mm: 70.0,
            // 1/125 s: the endoscope's light source at the working distance allows a short
            // shutter (a longer one, up to the frame period, is a parameter away).
            exposure_ms: 8.0,
            marker_gloss: 0.0,
            principal: None,
            lens: None,
        }
    }

    /// 320 x 240 per eye, the [`CameraConfig::test`] optics at half the resolution: the
    /// statistics mode of the long procedure runs (a quarter of the pixels to render and to
    /// process; the controller is configured for this eye as for any other).
    pub fn statistics() -> Self {
        Self {
            width: 320,
            height: 240,
            focal_px: 228.5,
            ..Self::test()
        }
    }

    /// 960 x 1080 per eye of a 1920 x 1080 side-by-side frame: the same 70 degree horizontal
    /// field of view as a full 1920-pixel sensor, squeezed into 2:1 pixels (horizontal focal
    /// 685.5 px, vertical 1371 px).
    pub fn benchmark() -> Self {
        Self {
            width: 960,
            height: 1080,
            focal_px: 685.5,
            pixel_aspect: 2.0,
            ..Self::test()
        }
    }

    /// Vertical focal length, pixels.
    pub fn focal_y_px(&self) -> f64 {
        self.focal_px * self.pixel_aspect
    }

    /// Principal point x.
    pub fn cx(&self) -> f64 {
        self.principal
            .map_or((self.width as f64 - 1.0) / 2.0, |p| p[0])
    }

    /// Principal point y.
    pub fn cy(&self) -> f64 {
        self.principal
            .map_or((self.height as f64 - 1.0) / 2.0, |p| p[1])
    }

    /// Left-image pixel, disparity and depth of a scope-frame point (None behind the camera).
    pub fn project(&self, c: V3) -> Option<(f64, f64, f64)> {
        if c[2] <= 1.0 {
            return None;
        }
        let f = self.focal_px;
        let xl = self.cx() + f * (c[0] + self.baseline_mm / 2.0) / c[2];
        let y = self.cy() + self.focal_y_px() * c[1] / c[2];
        Some((xl, y, f * self.baseline_mm / c[2]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scene() -> (CameraConfig, ScopePose, Vec<Instrument>) {
        let cfg = CameraConfig::test();
        let pose = ScopePose::from_joints(3.0, -2.0, 70.0);
        // A tip 45 mm in front of the camera, 6 mm right, 4 mm down.
        let tip = pose.to_world([6.0, 4.0, 45.0]);
        let ins = Instrument {
            trocar: [110.0, -10.0, 10.0],
            tip,
            radius_mm: 2.5,
            marker: MarkerClass::Green,
        };
        (cfg, pose, vec![ins])
    }

    /// Mean squared difference between neighbours `step` bytes apart (rows of `w` pixels).
    fn gradient_energy(img: &[u8], w: usize, step: usize) -> f64 {
        let g: Vec<f64> = img.chunks(3).map(|p| f64::from(p[1])).collect();
        let pairs: Vec<f64> = (0..g.len() - step)
            .filter(|&k| step != 1 || (k + 1) % w != 0)
            .map(|k| (g[k + step] - g[k]).powi(2))
            .collect();
        pairs.iter().sum::<f64>() / pairs.len() as f64
    }

    #[test]
    fn a_panning_scope_smears_the_view_across_and_a_still_one_renders_sharp() {
        let (mut cfg, pose, ins) = scene();
        // No sensor noise: the gradients are the scene's.
        cfg.noise_sigma = 0.0;
        let t = 1.0;
        let still = exposure_moments(&cfg, t, |_| pose, |_| ins.clone());
        assert_eq!(
            still.len(),
            1,
            "a still scope and still instruments: one moment"
        );
        // Panning at 20 deg/s (the holder's top speed) about the trocar: a point 60 mm ahead
        // crosses about 2.8 px of the view while the 8 ms shutter is open.
        let pan = |ts: f64| ScopePose::from_joints(3.0 + 20.0 * (ts - t), -2.0, 70.0);
        let moving = exposure_moments(&cfg, t, pan, |_| ins.clone());
        assert!(
            moving.len() >= 5 && moving.len() % 2 == 1,
            "{}",
            moving.len()
        );
        assert_eq!(
            moving[moving.len() / 2].pose,
            pose,
            "the middle moment is the frame's"
        );
        assert!(moving.iter().any(|m| m.pose != pose));
        let tilt = |ts: f64| ScopePose::from_joints(3.0, -2.0 + 20.0 * (ts - t), 70.0);
        let tilting = exposure_moments(&cfg, t, tilt, |_| ins.clone());
        let w = cfg.width;
        let mut r = StereoRenderer::new(cfg, 5, 130.0);
        let (mut l0, mut r0, mut l1, mut r1) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        r.render_exposure(&still, &mut l0, &mut r0);
        let owner_sharp = r.left_marker_owner().to_vec();
        // The gradient energy left along rows and along columns, against the sharp frame's.
        let mut smear = |moments: &[Moment]| {
            r.render_exposure(moments, &mut l1, &mut r1);
            assert_eq!(
                r.left_marker_owner(),
                owner_sharp,
                "the truth is the middle moment's"
            );
            [(&l0, &l1), (&r0, &r1)].map(|(sharp, smeared)| {
                (
                    gradient_energy(smeared, w, 1) / gradient_energy(sharp, w, 1),
                    gradient_energy(smeared, w, w) / gradient_energy(sharp, w, w),
                )
            })
        };
        // A blur along one direction lowers the differences across it most (measured: 0.43
        // along rows against 0.74 along columns for the pan).
        for (rows, columns) in smear(&moving) {
            assert!(
                rows < 0.6 && rows < 0.8 * columns,
                "pan: {rows:.3} {columns:.3}"
            );
        }
        for (rows, columns) in smear(&tilting) {
            assert!(
                columns < 0.6 && columns < 0.8 * rows,
                "tilt: {rows:.3} {columns:.3}"
            );
        }
        // The scope standing still again: the cache gives what shading anew gives.
        r.render_exposure(&still, &mut l1, &mut r1);
        assert_eq!((&l1, &r1), (&l0, &r0));
    }

    #[test]
    fn projection_follows_the_convention() {
        let cfg = CameraConfig::test();
        let (xl, y, d) = cfg.project([2.0, -1.0, 50.0]).unwrap();
        let xr = cfg.cx() + cfg.focal_px * (2.0 - 2.0) / 50.0;
        assert!((xl - (319.5 + 457.0 * 4.0 / 50.0)).abs() < 1e-9);
        assert!((xl - xr - d).abs() < 1e-9);
        assert!((d - 457.0 * 4.0 / 50.0).abs() < 1e-9);
        assert!((y - (239.5 - 457.0 / 50.0)).abs() < 1e-9);
        // Pan right: a point straight ahead moves left in the image.
        let p0 = ScopePose::from_joints(0.0, 0.0, 70.0);
        let p1 = ScopePose::from_joints(2.0, 0.0, 70.0);
        let w = p0.to_world([0.0, 0.0, 60.0]);
        let (x1, _, _) = cfg.project(p1.to_camera(w)).unwrap();
        let (x0, _, _) = cfg.project(p0.to_camera(w)).unwrap();
        assert!(x1 < x0);
        // Tilt up: it moves down.
        let p2 = ScopePose::from_joints(0.0, 2.0, 70.0);
        let (_, y2, _) = cfg.project(p2.to_camera(w)).unwrap();
        assert!(y2 > cfg.cy());
        // Deeper: disparity grows.
        let p3 = ScopePose::from_joints(0.0, 0.0, 80.0);
        let (_, _, d3) = cfg.project(p3.to_camera(w)).unwrap();
        assert!(d3 > cfg.project(p0.to_camera(w)).unwrap().2);
    }

    #[test]
    fn marker_colours_pass_only_their_class_and_tissue_passes_none() {
        for k in [0.5, 0.7, 1.0, 1.3] {
            let g = MarkerClass::Green.color().map(|c| (c * k) as u8);
            let b = MarkerClass::Blue.color().map(|c| (c * k) as u8);
            assert!(MarkerClass::Green.matches(g[0], g[1], g[2]), "{g:?}");
            assert!(!MarkerClass::Blue.matches(g[0], g[1], g[2]), "{g:?}");
            assert!(!MarkerClass::Green.matches(b[0], b[1], b[2]), "{b:?}");
        }
        for k in [0.65, 1.0, 1.3] {
            let b = MarkerClass::Blue.color().map(|c| (c * k) as u8);
            assert!(MarkerClass::Blue.matches(b[0], b[1], b[2]), "{b:?}");
        }
        // Rendered tissue (no instrument) never passes either threshold.
        let (cfg, pose, _) = scene();
        let mut r = StereoRenderer::new(cfg, 5, 130.0);
        let (mut l, mut rr) = (Vec::new(), Vec::new());
        r.render(&pose, &[], &mut l, &mut rr);
        for px in l.chunks(3).chain(rr.chunks(3)) {
            assert!(!MarkerClass::Green.matches(px[0], px[1], px[2]), "{px:?}");
            assert!(!MarkerClass::Blue.matches(px[0], px[1], px[2]), "{px:?}");
        }
        // It is textured: the standard deviation of the green channel is well above the noise.
        let g: Vec<f64> = l.chunks(3).map(|p| f64::from(p[1])).collect();
        let mean = g.iter().sum::<f64>() / g.len() as f64;
        let var = g.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / g.len() as f64;
        assert!(var.sqrt() > 8.0, "std {}", var.sqrt());
    }

    #[test]
    fn rendered_marker_tip_matches_ground_truth() {
        let (cfg, pose, ins) = scene();
        let gt = truth(&cfg, &pose, &ins)[0].unwrap();
        assert!(gt.in_view);
        let c = pose.to_camera(ins[0].tip);
        assert!((gt.disparity - cfg.focal_px * cfg.baseline_mm / c[2]).abs() < 1e-9);
        let mut r = StereoRenderer::new(cfg.clone(), 9, 130.0);
        let (mut l, mut rr) = (Vec::new(), Vec::new());
        r.render(&pose, &ins, &mut l, &mut rr);
        // The shaft's direction in the image, from the tip toward the trocar.
        let back = pose.to_world([6.0, 4.0, 45.0]);
        let towards = add(back, scale(norm(sub(ins[0].trocar, ins[0].tip)), 5.0));
        let (bx, by, _) = cfg.project(pose.to_camera(towards)).unwrap();
        let dir = norm([gt.x - bx, gt.y - by, 0.0]);
        // Marker pixels: the most distal one along the shaft direction is the tip.
        let (w, _) = (cfg.width, cfg.height);
        let mut best = f64::MIN;
        let mut count = 0;
        let mut across = Vec::new();
        for (k, px) in l.chunks(3).enumerate() {
            if MarkerClass::Green.matches(px[0], px[1], px[2]) {
                count += 1;
                let (x, y) = ((k % w) as f64, (k / w) as f64);
                let along = (x - gt.x) * dir[0] + (y - gt.y) * dir[1];
                best = best.max(along);
                if along > -3.0 {
                    across.push((x - gt.x) * -dir[1] + (y - gt.y) * dir[0]);
                }
            }
        }
        assert!(count > 200, "{count} marker pixels");
        // Pixel centres lie within half a pixel of any edge point: allow 1 px.
        assert!(best.abs() <= 1.0, "distal end {best} px from the GT tip");
        let mid = across.iter().sum::<f64>() / across.len() as f64;
        assert!(mid.abs() <= 1.0, "marker centre line {mid} px off");
        // Disparity: the right image's marker is shifted left by d.
        let mut best_r = f64::MIN;
        for (k, px) in rr.chunks(3).enumerate() {
            if MarkerClass::Green.matches(px[0], px[1], px[2]) {
                let (x, y) = ((k % w) as f64, (k / w) as f64);
                best_r = best_r.max((x - (gt.x - gt.disparity)) * dir[0] + (y - gt.y) * dir[1]);
            }
        }
        assert!(best_r.abs() <= 1.0, "right tip off by {best_r}");
    }

    #[test]
    fn rendering_is_deterministic_per_seed() {
        let (cfg, pose, ins) = scene();
        let mut a = StereoRenderer::new(cfg.clone(), 3, 130.0);
        let mut b = StereoRenderer::new(cfg, 3, 130.0);
        let (mut l1, mut r1, mut l2, mut r2) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        a.render(&pose, &ins, &mut l1, &mut r1);
        b.render(&pose, &ins, &mut l2, &mut r2);
        assert_eq!(l1, l2);
        assert_eq!(r1, r2);
    }
}
