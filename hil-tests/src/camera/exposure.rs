//! The exposure: the moments sampled while the shutter is open (motion blur) and the scope's
//! depth blur.

use super::*;

/// Sub-exposure samples: at most this many moments per exposure.
pub const MAX_EXPOSURE_SAMPLES: usize = 9;
/// A tip that would cross more than this many display pixels while the shutter is open has
/// jumped (a scripted teleport, faster than any hand), not moved: the instruments are rendered
/// sharp.
pub const MAX_BLUR_PX: f64 = 48.0;

/// One moment of an exposure: where the scope and the instruments are.
#[derive(Debug, Clone)]
pub struct Moment {
    /// The scope's camera frame.
    pub pose: ScopePose,
    /// The instruments.
    pub instruments: Vec<Instrument>,
}

/// The depth in front of the lens, mm, of the points whose image path sizes a moving scope's
/// blur (the instruments' tips size it as well): about the working distance.
pub(crate) const SCOPE_BLUR_DEPTH_MM: f64 = 60.0;

/// The moments of one exposure centred on `t_s` (seconds), for
/// [`StereoRenderer::render_exposure`]: `pose_at(t)` is the scope at time `t` and `scene_at(t)`
/// the instruments. As many moments (odd, so the middle one is `t_s` itself, at most
/// [`MAX_EXPOSURE_SAMPLES`]) as keep each step of the fastest image path within about a pixel:
/// the tips' paths, and the paths of points at [`SCOPE_BLUR_DEPTH_MM`] in the centre and the
/// corners of the view while the scope moves. One moment (a sharp frame) when nothing moves by
/// half a pixel. The instruments are held at `t_s` when a tip jumps by more than
/// [`MAX_BLUR_PX`] against the scope or the instruments change in number (a scripted
/// teleport, not a motion); the scope's own motion still blurs.
pub fn exposure_moments(
    cam: &CameraConfig,
    t_s: f64,
    pose_at: impl Fn(f64) -> ScopePose,
    scene_at: impl Fn(f64) -> Vec<Instrument>,
) -> Vec<Moment> {
    let half = cam.exposure_ms * 0.5e-3;
    let (pose, now) = (pose_at(t_s), scene_at(t_s));
    let sharp = || {
        vec![Moment {
            pose,
            instruments: now.clone(),
        }]
    };
    if half <= 0.0 || !half.is_finite() {
        return sharp();
    }
    let (open_pose, close_pose) = (pose_at(t_s - half), pose_at(t_s + half));
    let (open, close) = (scene_at(t_s - half), scene_at(t_s + half));
    let image = |pose: &ScopePose, p: V3| {
        cam.project(pose.to_camera(p))
            .map(|(x, y, _)| (x * cam.pixel_aspect, y))
    };
    let path = |p: Option<(f64, f64)>, q: Option<(f64, f64)>| match (p, q) {
        (Some(p), Some(q)) => (q.0 - p.0).hypot(q.1 - p.1),
        _ => 0.0,
    };
    // The instruments' own motion, seen from a still scope: what a jump is judged by.
    let mut own_px: f64 = 0.0;
    let mut tips_px: f64 = 0.0;
    let same_count = open.len() == now.len() && close.len() == now.len();
    if same_count {
        for (a, b) in open.iter().zip(&close) {
            own_px = own_px.max(path(image(&pose, a.tip), image(&pose, b.tip)));
            tips_px = tips_px.max(path(image(&open_pose, a.tip), image(&close_pose, b.tip)));
        }
    }
    let instruments_move = same_count && own_px <= MAX_BLUR_PX;
    let mut path_px = if instruments_move { tips_px } else { 0.0 };
    if open_pose != close_pose {
        let (w, h) = (cam.width as f64 - 1.0, cam.height as f64 - 1.0);
        for (i, j) in [(0.5, 0.5), (0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0)] {
            let x = (i * w - cam.cx()) / cam.focal_px * SCOPE_BLUR_DEPTH_MM;
            let y = (j * h - cam.cy()) / cam.focal_y_px() * SCOPE_BLUR_DEPTH_MM;
            let c = &pose;
            let p = add(
                c.origin,
                add(
                    add(scale(c.x, x), scale(c.y, y)),
                    scale(c.z, SCOPE_BLUR_DEPTH_MM),
                ),
            );
            path_px = path_px.max(path(image(&open_pose, p), image(&close_pose, p)));
        }
    }
    if !(0.5..).contains(&path_px) {
        return sharp();
    }
    let n = (2 * (path_px / 2.0).ceil() as usize + 1).clamp(3, MAX_EXPOSURE_SAMPLES);
    (0..n)
        .map(|k| {
            if k == n / 2 {
                return Moment {
                    pose,
                    instruments: now.clone(),
                };
            }
            let ts = t_s + half * (2.0 * k as f64 / (n - 1) as f64 - 1.0);
            Moment {
                pose: pose_at(ts),
                instruments: if instruments_move {
                    scene_at(ts)
                } else {
                    now.clone()
                },
            }
        })
        .collect()
}
