//! Ray intersection with the instruments: per-frame geometry, the bounding boxes of the axis
//! pieces, and the tissue hit of one pixel.

use super::*;

/// What one pixel's ray meets on the tissue: whether it does, the ray parameter and the
/// shaded colour.
#[derive(Debug, Clone, Copy)]
pub(crate) struct TissueHit {
    pub(crate) hit: bool,
    pub(crate) t: f64,
    pub(crate) rgb: [f64; 3],
}

/// Resolution of the light falloff table.
pub(crate) const GAIN_STEPS_PER_MM: f64 = 8.0;
/// Distance the table covers, mm (beyond it the clamp holds the gain at 0.25).
pub(crate) const GAIN_MAX_MM: f64 = 1000.0;

/// Per-frame constants of one instrument's ray intersection.
pub(crate) struct InstrumentGeom {
    pub(crate) ins: Instrument,
    /// Index of the instrument in the scene (the marker owner id is this + 1).
    pub(crate) index: usize,
    /// Unit axis, trocar to tip.
    pub(crate) u: V3,
    pub(crate) len: f64,
    /// sin and cos of the tip cone's half angle.
    pub(crate) sa: f64,
    pub(crate) ca: f64,
    /// Per eye (left, right): pixel boxes `[x0, x1, y0, y1]` outside which no ray can hit it
    /// (none: it cannot be seen by that eye).
    pub(crate) boxes: [PieceBoxes; 2],
}

/// Pieces the instrument's axis is cut into for its image boxes.
pub(crate) const AXIS_PIECES: usize = 12;

/// The image boxes of the pieces of one instrument's axis that can be seen, clipped to the
/// image.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct PieceBoxes {
    boxes: [[f64; 4]; AXIS_PIECES],
    len: usize,
}

impl PieceBoxes {
    fn contains(&self, x: f64, y: f64) -> bool {
        self.boxes[..self.len]
            .iter()
            .any(|b| x >= b[0] && x <= b[1] && y >= b[2] && y <= b[3])
    }
}

impl InstrumentGeom {
    pub(crate) fn new(index: usize, ins: &Instrument) -> Option<Self> {
        let axis = sub(ins.tip, ins.trocar);
        let len = dot(axis, axis).sqrt();
        if len <= 0.0 || !len.is_finite() {
            return None;
        }
        let (sa, ca) = (ins.radius_mm / TIP_CONE_MM).atan().sin_cos();
        Some(Self {
            ins: *ins,
            index,
            u: scale(axis, 1.0 / len),
            len,
            sa,
            ca,
            boxes: [PieceBoxes::default(); 2],
        })
    }

    /// Conservative image boxes of the instrument seen by the eye at scope-frame x offset
    /// `eye_x_mm`. The axis is clipped to depths beyond `r + 0.5` mm (nearer than that the
    /// instrument would touch the lens) and cut into [`AXIS_PIECES`] pieces, shorter toward
    /// the lens (depths in geometric progression). Every surface point lies within `r` of the
    /// axis, so inside the camera-frame box of its piece grown by `r`, whose depths are all
    /// positive; its image lies between the extreme `X / Z` and `Y / Z` of that box's corners.
    /// The boxes are clipped to the image (plus a pixel) and empty ones dropped, so the pieces
    /// near the lens, far outside the view, cost nothing.
    pub(crate) fn image_boxes(
        &self,
        cfg: &CameraConfig,
        pose: &ScopePose,
        eye_x_mm: f64,
    ) -> PieceBoxes {
        let mut out = PieceBoxes::default();
        let r = self.ins.radius_mm;
        let zc = r + 0.5;
        let cam = |p: V3| {
            let c = pose.to_camera(p);
            [c[0] - eye_x_mm, c[1], c[2]]
        };
        let (mut a, mut b) = (cam(self.ins.trocar), cam(self.ins.tip));
        if a[2] < zc && b[2] < zc {
            return out;
        }
        let lerp = |p: V3, q: V3, z: f64| {
            let t = if q[2] != p[2] {
                (z - p[2]) / (q[2] - p[2])
            } else {
                0.0
            };
            add(p, scale(sub(q, p), t.clamp(0.0, 1.0)))
        };
        if a[2] < zc {
            a = lerp(a, b, zc);
        } else if b[2] < zc {
            b = lerp(b, a, zc);
        }
        // Near end first; depths in geometric progression from it to the far end.
        let (near, far) = if a[2] <= b[2] { (a, b) } else { (b, a) };
        let ratio = (far[2] / near[2]).max(1.0);
        let (f, fy) = (cfg.focal_px, cfg.focal_y_px());
        let (w, h) = (cfg.width as f64, cfg.height as f64);
        let mut p0 = near;
        for k in 1..=AXIS_PIECES {
            let p1 = if k == AXIS_PIECES {
                far
            } else if far[2] > near[2] {
                lerp(
                    near,
                    far,
                    near[2] * ratio.powf(k as f64 / AXIS_PIECES as f64),
                )
            } else {
                // Constant depth: equal steps along the axis.
                add(near, scale(sub(far, near), k as f64 / AXIS_PIECES as f64))
            };
            let lo = [
                p0[0].min(p1[0]) - r,
                p0[1].min(p1[1]) - r,
                p0[2].min(p1[2]) - r,
            ];
            let hi = [
                p0[0].max(p1[0]) + r,
                p0[1].max(p1[1]) + r,
                p0[2].max(p1[2]) + r,
            ];
            p0 = p1;
            // X / Z over the corners: extreme at the extreme X and Z (Z > 0 throughout).
            let ext = |l: f64, u: f64| {
                let q = [l / lo[2], l / hi[2], u / lo[2], u / hi[2]];
                (
                    q.iter().copied().fold(f64::INFINITY, f64::min),
                    q.iter().copied().fold(f64::NEG_INFINITY, f64::max),
                )
            };
            let (x0, x1) = ext(lo[0], hi[0]);
            let (y0, y1) = ext(lo[1], hi[1]);
            // A lens moves raw pixels off the ideal projection by up to its margin.
            let m = 1.0 + cfg.lens.as_ref().map_or(0.0, |l| l.margin_px);
            let bx = [
                (x0 * f + cfg.cx() - m).max(-1.0),
                (x1 * f + cfg.cx() + m).min(w),
                (y0 * fy + cfg.cy() - m).max(-1.0),
                (y1 * fy + cfg.cy() + m).min(h),
            ];
            if bx.iter().all(|v| v.is_finite()) && bx[0] <= bx[1] && bx[2] <= bx[3] {
                out.boxes[out.len] = bx;
                out.len += 1;
            }
        }
        out
    }

    pub(crate) fn covers(&self, eye: usize, i: usize, j: usize) -> bool {
        self.boxes
            .get(eye)
            .is_some_and(|b| b.contains(i as f64, j as f64))
    }
}

pub(crate) struct Hit {
    pub(crate) t: f64,
    pub(crate) rgb: [f64; 3],
    /// The instrument whose marker was hit + 1, or 0.
    pub(crate) marker_owner: u8,
}

impl TissueHit {
    pub(crate) const NONE: TissueHit = TissueHit {
        hit: false,
        t: 0.0,
        rgb: [0.0; 3],
    };
}
