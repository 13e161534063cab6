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

/// Marker colour classes. Thresholds (8-bit RGB; S = 255 (max - min) / max as in OpenCV HSV):
/// class 0 (green): R <= 110, G >= 80, B <= 160, S >= 110;
/// class 1 (blue): R <= 110, G <= 140, B >= 120, S >= 110.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
pub enum MarkerClass {
    /// Class 0, base colour (40, 190, 110).
    Green,
    /// Class 1, base colour (40, 90, 200).
    Blue,
}

impl MarkerClass {
    /// Base albedo, 8-bit RGB.
    pub fn color(self) -> [f64; 3] {
        match self {
            Self::Green => [40.0, 190.0, 110.0],
            Self::Blue => [40.0, 90.0, 200.0],
        }
    }

    /// Whether an 8-bit pixel passes this class's threshold.
    pub fn matches(self, r: u8, g: u8, b: u8) -> bool {
        let max = r.max(g).max(b);
        let min = r.min(g).min(b);
        let s = if max == 0 {
            0
        } else {
            255 * u32::from(max - min) / u32::from(max)
        };
        match self {
            Self::Green => r <= 110 && g >= 80 && b <= 160 && s >= 110,
            Self::Blue => r <= 110 && g <= 140 && b >= 120 && s >= 110,
        }
    }
}

/// One instrument in the scene, world mm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Instrument {
    /// Its trocar (entry point in the abdominal wall).
    pub trocar: V3,
    /// Its tip (the distal end of the marker).
    pub tip: V3,
    /// Shaft radius, mm.
    pub radius_mm: f64,
    /// Marker class.
    pub marker: MarkerClass,
}

/// A glossy marker's highlight peak ([`CameraConfig::marker_gloss`], `run --marker-gloss`):
/// its streak over a marker seen side-on close up is 12 px wide on the 640 x 480 camera, twice
/// what the tracker's closing bridges, and splits the marker in two.
pub const GLOSSY_MARKER: f64 = 160.0;
/// Sharpness of the marker's highlight (the power of the cosine of the angle around the axis
/// from the light): at 32 with a peak of [`GLOSSY_MARKER`] the streak of a marker seen side-on
/// fails the colour thresholds over about 0.45 of the marker's radius, 0.34 at 45 degrees.
pub const MARKER_GLOSS_EXPONENT: i32 = 32;

/// Length of the coloured marker at the distal end, mm (the pointed end included).
pub const MARKER_LEN_MM: f64 = 10.0;
/// Length of the pointed distal end (a cone from the shaft radius to the tip), mm.
pub const TIP_CONE_MM: f64 = 3.5;

/// Ground truth of one instrument in one frame.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct InstrumentTruth {
    /// Tip in the left image, x (px).
    pub x: f64,
    /// Tip in the left image, y (px).
    pub y: f64,
    /// Disparity of the tip, px (`f b / Z`).
    pub disparity: f64,
    /// Depth of the tip along the optical axis, mm.
    pub depth_mm: f64,
    /// Whether the tip lies inside the left image, in front of the camera.
    pub in_view: bool,
}

/// Ground truth of every instrument (None: not in the scene, or behind the camera).
pub fn truth(
    cfg: &CameraConfig,
    pose: &ScopePose,
    instruments: &[Instrument],
) -> Vec<Option<InstrumentTruth>> {
    instruments
        .iter()
        .map(|ins| {
            let c = pose.to_camera(ins.tip);
            cfg.project(c).map(|(x, y, d)| InstrumentTruth {
                x,
                y,
                disparity: d,
                depth_mm: c[2],
                in_view: x >= 0.0
                    && x <= cfg.width as f64 - 1.0
                    && y >= 0.0
                    && y <= cfg.height as f64 - 1.0,
            })
        })
        .collect()
}

/// What the left image shows of one instrument's marker (from the renderer's marker-owner
/// map, so occlusion by the other instrument or the tissue is accounted for).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct MarkerVisibility {
    /// Pixels showing the marker.
    pub marker_px: u32,
    /// Of those, the pixels within [`TIP_VISIBLE_RADIUS_PX`] of the true tip.
    pub near_tip_px: u32,
}

impl MarkerVisibility {
    /// Whether this shows the tip: marker pixels near it, and at least `min_marker_px` of them
    /// in all.
    pub fn shows_tip(&self, min_marker_px: u32) -> bool {
        self.near_tip_px > 0 && self.marker_px >= min_marker_px
    }
}

/// Radius around the true tip within which marker pixels make the tip visible, in pixel rows
/// (square display units: a horizontal offset counts `pixel_aspect` times).
pub const TIP_VISIBLE_RADIUS_PX: f64 = 3.0;

/// Counts the marker pixels of instrument `index` in a marker-owner map of `width` x `height`
/// (see [`StereoRenderer::left_marker_owner`]) and those near its true tip `(x, y)`.
pub fn marker_visibility(
    owner: &[u8],
    width: usize,
    pixel_aspect: f64,
    index: usize,
    tip: (f64, f64),
) -> MarkerVisibility {
    let Ok(id) = u8::try_from(index + 1) else {
        return MarkerVisibility::default();
    };
    let mut v = MarkerVisibility::default();
    let r2 = TIP_VISIBLE_RADIUS_PX * TIP_VISIBLE_RADIUS_PX;
    for (k, _) in owner.iter().enumerate().filter(|(_, o)| **o == id) {
        v.marker_px += 1;
        let (x, y) = ((k % width.max(1)) as f64, (k / width.max(1)) as f64);
        let (dx, dy) = ((x - tip.0) * pixel_aspect, y - tip.1);
        if dx * dx + dy * dy <= r2 {
            v.near_tip_px += 1;
        }
    }
    v
}

/// Whether the left image (marker-owner map `owner`) shows the tip of instrument `index` whose
/// truth is `truth`: inside the image, marker pixels near it, and at least `min_marker_px` of
/// them in all.
pub fn tip_shown(
    owner: &[u8],
    cfg: &CameraConfig,
    index: usize,
    truth: Option<InstrumentTruth>,
    min_marker_px: u32,
) -> bool {
    truth.filter(|g| g.in_view).is_some_and(|g| {
        marker_visibility(owner, cfg.width, cfg.pixel_aspect, index, (g.x, g.y))
            .shows_tip(min_marker_px)
    })
}

/// Texels per side of the tissue texture.
const TEX: usize = 1024;
/// Texel size, mm.
const TEXEL_MM: f64 = 0.25;

/// The tissue: a bumpy surface `Z = plane_z + h(X, Y)` with a procedural albedo.
pub struct Tissue {
    /// Mean depth of the surface, world mm.
    pub plane_z: f64,
    /// Per texel: r, g, b (0..255 albedo), height mm, dh/dx, dh/dy.
    tex: Vec<[f32; 6]>,
    /// The height channel alone, the same values: the ray-surface iterations read nothing
    /// else, and a sixth of the bytes stays in cache (a moving scope's frames spend most
    /// of their time there).
    height: Vec<f32>,
}

fn hash2(ix: i64, iy: i64, seed: u64) -> f64 {
    let mut h = (ix as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (iy as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
        ^ seed.wrapping_mul(0x1656_67B1_9E37_79F9);
    h ^= h >> 29;
    h = h.wrapping_mul(0xBF58_476D_1CE4_E5B9);
    h ^= h >> 32;
    (h >> 11) as f64 / (1u64 << 53) as f64
}

fn value_noise(x: f64, y: f64, seed: u64) -> f64 {
    let (fx, fy) = (x.floor(), y.floor());
    let (ix, iy) = (fx as i64, fy as i64);
    let (tx, ty) = (x - fx, y - fy);
    let (sx, sy) = (tx * tx * (3.0 - 2.0 * tx), ty * ty * (3.0 - 2.0 * ty));
    let a = hash2(ix, iy, seed);
    let b = hash2(ix + 1, iy, seed);
    let c = hash2(ix, iy + 1, seed);
    let d = hash2(ix + 1, iy + 1, seed);
    let top = a + (b - a) * sx;
    let bot = c + (d - c) * sx;
    top + (bot - top) * sy
}

fn fbm(x: f64, y: f64, seed: u64, octaves: u32) -> f64 {
    let (mut sum, mut amp, mut fr, mut norm) = (0.0, 1.0, 1.0, 0.0);
    for o in 0..octaves {
        sum += amp * value_noise(x * fr, y * fr, seed.wrapping_add(u64::from(o)));
        norm += amp;
        amp *= 0.5;
        fr *= 2.0;
    }
    sum / norm
}

impl Tissue {
    /// A procedural tissue surface at mean depth `plane_z` (world mm), from `seed`.
    pub fn new(seed: u64, plane_z: f64) -> Self {
        let mut tex = vec![[0f32; 6]; TEX * TEX];
        let half = TEX as f64 * TEXEL_MM / 2.0;
        for j in 0..TEX {
            for i in 0..TEX {
                let x = i as f64 * TEXEL_MM - half;
                let y = j as f64 * TEXEL_MM - half;
                let h = 3.0 * (fbm(x / 25.0, y / 25.0, seed ^ 0x11, 3) - 0.5) * 2.0;
                let m = 0.72 + 0.45 * fbm(x / 3.0, y / 3.0, seed ^ 0x22, 5);
                let fine = fbm(x / 0.6, y / 0.6, seed ^ 0x33, 2) - 0.5;
                let vein = (fbm(x / 12.0, y / 12.0, seed ^ 0x44, 4) - 0.5).abs();
                let mut rgb = [190.0 * m, 80.0 * m + 18.0 * fine, 70.0 * m + 14.0 * fine];
                if vein < 0.025 {
                    let k = 1.0 - 0.45 * (1.0 - vein / 0.025);
                    rgb = [rgb[0] * k, rgb[1] * k * 0.8, rgb[2] * k * 1.05];
                }
                let t = &mut tex[j * TEX + i];
                t[0] = rgb[0] as f32;
                t[1] = rgb[1] as f32;
                t[2] = rgb[2] as f32;
                t[3] = h as f32;
            }
        }
        for j in 0..TEX {
            for i in 0..TEX {
                let h = |a: usize, b: usize| tex[b.min(TEX - 1) * TEX + a.min(TEX - 1)][3];
                let gx = (h(i + 1, j) - h(i.saturating_sub(1), j)) / (2.0 * TEXEL_MM as f32);
                let gy = (h(i, j + 1) - h(i, j.saturating_sub(1))) / (2.0 * TEXEL_MM as f32);
                tex[j * TEX + i][4] = gx;
                tex[j * TEX + i][5] = gy;
            }
        }
        let height = tex.iter().map(|t| t[3]).collect();
        Self {
            plane_z,
            tex,
            height,
        }
    }

    /// The four texels around world (x, y) (top-left index) and the bilinear weights.
    fn texel(x: f64, y: f64) -> (usize, f32, f32) {
        let half = TEX as f64 * TEXEL_MM / 2.0;
        // TEXEL_MM is a power of two: multiplying by its inverse is exact.
        const PER_MM: f64 = 1.0 / TEXEL_MM;
        let u = ((x + half) * PER_MM).clamp(0.0, (TEX - 2) as f64);
        let v = ((y + half) * PER_MM).clamp(0.0, (TEX - 2) as f64);
        let (iu, iv) = (u as usize, v as usize);
        (
            iv * TEX + iu,
            (u - iu as f64) as f32,
            (v - iv as f64) as f32,
        )
    }

    fn sample(&self, x: f64, y: f64) -> [f32; 6] {
        let (i, fu, fv) = Self::texel(x, y);
        // The four texels once, then every channel blended as `sample_height` blends its own.
        let (a, b) = (self.tex[i], self.tex[i + 1]);
        let (c, d) = (self.tex[i + TEX], self.tex[i + TEX + 1]);
        core::array::from_fn(|k| {
            let top = a[k] + (b[k] - a[k]) * fu;
            let bot = c[k] + (d[k] - c[k]) * fu;
            top + (bot - top) * fv
        })
    }

    /// The height channel alone (the ray-surface iterations need nothing else).
    fn sample_height(&self, x: f64, y: f64) -> f32 {
        let (i, fu, fv) = Self::texel(x, y);
        let at = |j: usize| self.height[j];
        let top = at(i) + (at(i + 1) - at(i)) * fu;
        let bot = at(i + TEX) + (at(i + TEX + 1) - at(i + TEX)) * fu;
        top + (bot - top) * fv
    }

    /// Height of the surface at world (x, y), mm (for scripts that keep tips above it).
    pub fn surface_z(&self, x: f64, y: f64) -> f64 {
        self.plane_z + f64::from(self.sample(x, y)[3])
    }
}

/// Renders stereo frames.
pub struct StereoRenderer {
    /// Optics.
    pub cfg: CameraConfig,
    /// The tissue.
    pub tissue: Tissue,
    noise: SplitMix64,
    gain_lut: Vec<f64>,
    /// Marker-owner maps of the last render, left and right eye.
    marker_owner: [Vec<u8>; 2],
    /// The tissue seen by every pixel of each eye from `tissue_pose` (ray parameter and
    /// colour, or none): the tissue does not move, so while the scope stands still only the
    /// instruments need shading. Bit for bit what shading the tissue anew gives.
    tissue_cache: [Vec<TissueHit>; 2],
    tissue_pose: Option<ScopePose>,
    /// Threads shading rows (0: one per core, at most [`RENDER_THREADS`]).
    pub threads: usize,
}

/// What one pixel's ray meets on the tissue: whether it does, the ray parameter and the
/// shaded colour.
#[derive(Debug, Clone, Copy)]
struct TissueHit {
    hit: bool,
    t: f64,
    rgb: [f64; 3],
}

/// Resolution of the light falloff table.
const GAIN_STEPS_PER_MM: f64 = 8.0;
/// Distance the table covers, mm (beyond it the clamp holds the gain at 0.25).
const GAIN_MAX_MM: f64 = 1000.0;

/// Per-frame constants of one instrument's ray intersection.
struct InstrumentGeom {
    ins: Instrument,
    /// Index of the instrument in the scene (the marker owner id is this + 1).
    index: usize,
    /// Unit axis, trocar to tip.
    u: V3,
    len: f64,
    /// sin and cos of the tip cone's half angle.
    sa: f64,
    ca: f64,
    /// Per eye (left, right): pixel boxes `[x0, x1, y0, y1]` outside which no ray can hit it
    /// (none: it cannot be seen by that eye).
    boxes: [PieceBoxes; 2],
}

/// Pieces the instrument's axis is cut into for its image boxes.
const AXIS_PIECES: usize = 12;

/// The image boxes of the pieces of one instrument's axis that can be seen, clipped to the
/// image.
#[derive(Debug, Clone, Copy, Default)]
struct PieceBoxes {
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
    fn new(index: usize, ins: &Instrument) -> Option<Self> {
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
    fn image_boxes(&self, cfg: &CameraConfig, pose: &ScopePose, eye_x_mm: f64) -> PieceBoxes {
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

    fn covers(&self, eye: usize, i: usize, j: usize) -> bool {
        self.boxes
            .get(eye)
            .is_some_and(|b| b.contains(i as f64, j as f64))
    }
}

struct Hit {
    t: f64,
    rgb: [f64; 3],
    /// The instrument whose marker was hit + 1, or 0.
    marker_owner: u8,
}

impl StereoRenderer {
    /// A renderer with tissue at mean depth `plane_z` mm; `seed` drives texture and noise.
    pub fn new(cfg: CameraConfig, seed: u64, plane_z: f64) -> Self {
        Self {
            gain_lut: (0..=(GAIN_MAX_MM * GAIN_STEPS_PER_MM) as usize)
                .map(|i| Self::gain_exact(cfg.light_ref_mm, i as f64 / GAIN_STEPS_PER_MM))
                .collect(),
            tissue: Tissue::new(seed, plane_z),
            noise: SplitMix64::derive(seed, 0xCA3E),
            marker_owner: [Vec::new(), Vec::new()],
            tissue_cache: [Vec::new(), Vec::new()],
            tissue_pose: None,
            threads: 0,
            cfg,
        }
    }

    /// Light falloff `(ref / dist)^1.2`, clamped to 0.25..=1.3, from a table (a `powf` per
    /// ray was a fifth of the render time); linear between entries 1/8 mm apart.
    fn gain(&self, dist: f64) -> f64 {
        let x = (dist.max(1.0) * GAIN_STEPS_PER_MM).min((self.gain_lut.len() - 2) as f64);
        let i = x as usize;
        let f = x - i as f64;
        self.gain_lut[i] + (self.gain_lut[i + 1] - self.gain_lut[i]) * f
    }

    fn gain_exact(light_ref_mm: f64, dist: f64) -> f64 {
        (light_ref_mm / dist.max(1.0)).powf(1.2).clamp(0.25, 1.3)
    }

    /// The tissue as the ray `o + t d` meets it.
    fn shade_tissue(&self, o: V3, d: V3) -> TissueHit {
        self.shade_tissue_lanes(o, &[d])[0]
    }

    /// [`shade_tissue`](Self::shade_tissue) of `N` rays from `o` at once: the same arithmetic
    /// per ray, in lock step, so that the rays' dependent chains (three surface iterations,
    /// each a texture fetch) overlap instead of waiting on each other.
    fn shade_tissue_lanes<const N: usize>(&self, o: V3, ds: &[V3; N]) -> [TissueHit; N] {
        let pz = self.tissue.plane_z;
        let mut out = [TissueHit::NONE; N];
        let inv_dz: [f64; N] = core::array::from_fn(|k| 1.0 / ds[k][2]);
        let mut t: [f64; N] = core::array::from_fn(|k| (pz - o[2]) * inv_dz[k]);
        let live: [bool; N] = core::array::from_fn(|k| ds[k][2] > 1e-9 && t[k] > 0.0);
        if !live.iter().any(|&l| l) {
            return out;
        }
        for _ in 0..3 {
            for (t, (d, inv)) in t.iter_mut().zip(ds.iter().zip(&inv_dz)) {
                let p = add(o, scale(*d, *t));
                let h = f64::from(self.tissue.sample_height(p[0], p[1]));
                *t = (pz + h - o[2]) * inv;
            }
        }
        for (hit, ((&d, &t), &live)) in out.iter_mut().zip(ds.iter().zip(&t).zip(&live)) {
            if !live {
                continue;
            }
            let dl = dot(d, d).sqrt();
            let l = scale(d, -1.0 / dl); // toward the light at the scope tip (coaxial)
            let p = add(o, scale(d, t));
            let s = self.tissue.sample(p[0], p[1]);
            let n = norm([-f64::from(s[4]), -f64::from(s[5]), -1.0]);
            let ndl = dot(n, l).max(0.0);
            let g = self.gain(t * dl);
            let spec = ndl.powi(60) * 150.0 * g;
            let kk = g * (0.3 + 0.7 * ndl);
            *hit = TissueHit {
                hit: true,
                t,
                rgb: [
                    f64::from(s[0]) * kk + spec,
                    f64::from(s[1]) * kk + spec,
                    f64::from(s[2]) * kk + spec,
                ],
            };
        }
        out
    }

    /// The colour of the ray `o + t d` in front of the tissue hit `tissue`, and the instrument
    /// whose marker it shows (+1, or 0).
    fn shade_ray(
        &self,
        o: V3,
        d: V3,
        tissue: TissueHit,
        instruments: &[InstrumentGeom],
        (eye, i, j): (usize, usize, usize),
    ) -> ([f64; 3], u8) {
        let mut best: Option<Hit> = tissue.hit.then_some(Hit {
            t: tissue.t,
            rgb: tissue.rgb,
            marker_owner: 0,
        });
        for geom in instruments.iter().filter(|g| g.covers(eye, i, j)) {
            let (ins, u, len) = (&geom.ins, geom.u, geom.len);
            let r2 = ins.radius_mm * ins.radius_mm;
            let w = sub(o, ins.trocar);
            let du = dot(d, u);
            let wu = dot(w, u);
            let a = dot(d, d) - du * du;
            let b = dot(d, w) - du * wu;
            let c = dot(w, w) - wu * wu - r2;
            let shaft_len = len - TIP_CONE_MM;
            let mut cand: Option<(f64, V3, f64, V3)> = None; // t, normal, axial s, radial
            if a > 1e-12 {
                let disc = b * b - a * c;
                if disc >= 0.0 {
                    let t = (-b - disc.sqrt()) / a;
                    if t > 0.0 {
                        let s = wu + t * du;
                        if (0.0..=shaft_len).contains(&s) {
                            let p = add(o, scale(d, t));
                            let n = norm(sub(sub(p, ins.trocar), scale(u, s)));
                            cand = Some((t, n, s, n));
                        }
                    }
                }
            }
            // The pointed distal end: a cone with its apex at the tip, axis -u.
            let (sa, ca) = (geom.sa, geom.ca);
            let k = ca * ca;
            let wp = sub(o, ins.tip);
            let (da, wa) = (-du, -dot(wp, u));
            let qa = da * da - k * dot(d, d);
            let qb = da * wa - k * dot(d, wp);
            let qc = wa * wa - k * dot(wp, wp);
            let mut roots = [f64::NAN; 2];
            if qa.abs() > 1e-12 {
                let disc = qb * qb - qa * qc;
                if disc >= 0.0 {
                    let sq = disc.sqrt();
                    roots = [(-qb - sq) / qa, (-qb + sq) / qa];
                    if roots[0] > roots[1] {
                        roots.swap(0, 1);
                    }
                }
            }
            for t in roots {
                if t.is_nan() || t <= 0.0 || cand.is_some_and(|(tc, ..)| tc <= t) {
                    continue;
                }
                let v = add(wp, scale(d, t));
                let h = -dot(v, u);
                if (0.0..=TIP_CONE_MM).contains(&h) {
                    let radial = norm(add(v, scale(u, h)));
                    let n = norm(add(scale(radial, ca), scale(u, sa)));
                    cand = Some((t, n, len - h, radial));
                    break;
                }
            }
            let Some((t, n, s, radial)) = cand else {
                continue;
            };
            if best.as_ref().is_some_and(|h| h.t <= t) {
                continue;
            }
            let dl = dot(d, d).sqrt();
            let l = scale(d, -1.0 / dl); // toward the light at the scope tip (coaxial)
            let ndl = dot(n, l).abs();
            let g = self.gain(t * dl);
            let on_marker = s >= len - MARKER_LEN_MM;
            let rgb = if on_marker {
                let k = g * (0.75 + 0.25 * ndl);
                let c = ins.marker.color();
                // A glossy marker: a white streak along the side that faces the coaxial light,
                // desaturated and clipped where it is brightest (in the tracker's eyes, not the
                // marker's colour). The streak follows the angle around the axis from the
                // light's direction (a rough cylinder under a light of some size, not a mirror
                // under a point), so an inclined marker shows it too, weaker by the sine of the
                // inclination: a marker seen end-on shows little of its side.
                let lu = dot(l, u);
                let side = sub(l, scale(u, lu));
                let sin_incl = dot(side, side).sqrt();
                // On the pointed end the normal leans toward the tip: a marker pointing away
                // from the lens shows a weaker streak on its cone than on its cylinder.
                let lean = dot(n, l) - dot(radial, l);
                let around = if sin_incl > 1e-6 {
                    ((dot(radial, side) + lean) / sin_incl).max(0.0)
                } else {
                    0.0
                };
                let spec =
                    around.powi(MARKER_GLOSS_EXPONENT) * self.cfg.marker_gloss * g * sin_incl;
                [c[0] * k + spec, c[1] * k + spec, c[2] * k + spec]
            } else {
                let k = g * (0.4 + 0.6 * ndl);
                let spec = ndl.powi(30) * 120.0 * g;
                [60.0 * k + spec, 60.0 * k + spec, 65.0 * k + spec]
            };
            let marker_owner = if on_marker {
                u8::try_from(geom.index + 1).unwrap_or(u8::MAX)
            } else {
                0
            };
            best = Some(Hit {
                t,
                rgb,
                marker_owner,
            });
        }
        best.map_or(([10.0, 5.0, 5.0], 0), |h| (h.rgb, h.marker_owner))
    }

    /// Renders the left and right RGB8 images (packed, `width * height * 3` bytes each) of a
    /// still scene: [`render_exposure`](Self::render_exposure) with one sample.
    pub fn render(
        &mut self,
        pose: &ScopePose,
        instruments: &[Instrument],
        left: &mut Vec<u8>,
        right: &mut Vec<u8>,
    ) {
        let moment = Moment {
            pose: *pose,
            instruments: instruments.to_vec(),
        };
        self.render_exposure(std::slice::from_ref(&moment), left, right);
    }

    /// Renders one exposure: `moments` are the scope and the instruments at evenly spaced
    /// moments while the shutter is open (see [`exposure_moments`]), and a pixel is the mean of
    /// its colour at each moment (the sensor integrates the light, then clips), so a moving
    /// marker is smeared along its path and mixed with what lies behind it, and a moving scope
    /// smears the whole view. The marker owner map is that of the middle moment (the frame's
    /// own, where the truth is). While the scope stands still, only pixels that an instrument
    /// may cover are shaded more than once, and the tissue comes from the cache.
    ///
    /// Rows are shaded on up to [`RENDER_THREADS`] threads; each row's sensor noise comes from
    /// its own stream (frame, eye, row), so the pixels do not depend on the thread count.
    pub fn render_exposure(&mut self, moments: &[Moment], left: &mut Vec<u8>, right: &mut Vec<u8>) {
        let (w, h) = (self.cfg.width, self.cfg.height);
        let half_b = self.cfg.baseline_mm / 2.0;
        let Some(middle) = moments.get(moments.len() / 2) else {
            return self.render(&ScopePose::from_joints(0.0, 0.0, 0.0), &[], left, right);
        };
        let pose = &middle.pose;
        let poses: Vec<ScopePose> = moments.iter().map(|m| m.pose).collect();
        let scope_moves = poses.iter().any(|p| p != pose);
        let sets: Vec<Vec<InstrumentGeom>> = moments
            .iter()
            .map(|m| {
                let mut set: Vec<InstrumentGeom> = m
                    .instruments
                    .iter()
                    .enumerate()
                    .filter_map(|(k, ins)| InstrumentGeom::new(k, ins))
                    .collect();
                for g in &mut set {
                    g.boxes = [
                        g.image_boxes(&self.cfg, &m.pose, -half_b),
                        g.image_boxes(&self.cfg, &m.pose, half_b),
                    ];
                }
                set
            })
            .collect();
        let frame_seed = self.noise.next_raw();
        let threads = match self.threads {
            0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
            n => n,
        }
        .clamp(1, RENDER_THREADS);
        // Both eyes' owner maps are written (the rows are shaded the same way); the right
        // eye's is scratch, kept only so that no frame allocates it anew.
        let [mut owner, mut right_owner] = std::mem::take(&mut self.marker_owner);
        for o in [&mut owner, &mut right_owner] {
            o.clear();
            o.resize(w * h, 0);
        }
        let [mut left_tissue, mut right_tissue] = std::mem::take(&mut self.tissue_cache);
        let tissue_known = !scope_moves
            && self.tissue_pose == Some(*pose)
            && left_tissue.len() == w * h
            && right_tissue.len() == w * h;
        if !tissue_known {
            for c in [&mut left_tissue, &mut right_tissue] {
                c.clear();
                c.resize(w * h, TissueHit::NONE);
            }
        }
        let this = &*self;
        for (eye, buf, own, tissue) in [
            (-1.0, &mut *left, &mut owner, &mut left_tissue),
            (1.0, &mut *right, &mut right_owner, &mut right_tissue),
        ] {
            buf.clear();
            buf.resize(w * h * 3, 0);
            let rows_per = h.div_ceil(threads).max(1);
            std::thread::scope(|sc| {
                for (part, ((chunk, own_chunk), tissue_chunk)) in buf
                    .chunks_mut(rows_per * w * 3)
                    .zip(own.chunks_mut(rows_per * w))
                    .zip(tissue.chunks_mut(rows_per * w))
                    .enumerate()
                {
                    let (sets, poses) = (&sets, &poses);
                    sc.spawn(move || {
                        for (r, ((row, own_row), tissue_row)) in chunk
                            .chunks_mut(w * 3)
                            .zip(own_chunk.chunks_mut(w))
                            .zip(tissue_chunk.chunks_mut(w))
                            .enumerate()
                        {
                            let j = part * rows_per + r;
                            let rows = RowBuffers {
                                out: row,
                                owner: own_row,
                                tissue: tissue_row,
                                tissue_known,
                            };
                            if scope_moves {
                                this.render_row_moving(poses, sets, eye, j, frame_seed, rows);
                            } else {
                                this.render_row(pose, sets, eye, j, frame_seed, rows);
                            }
                        }
                    });
                }
            });
        }
        self.marker_owner = [owner, right_owner];
        self.tissue_cache = [left_tissue, right_tissue];
        // After a moving scope the cache holds the last moment's tissue, of no pose to reuse.
        self.tissue_pose = (!scope_moves).then_some(*pose);
    }

    /// The left image of the last [`render`](Self::render), one byte a pixel: the index + 1
    /// of the instrument whose marker the pixel shows, 0 for anything else.
    pub fn left_marker_owner(&self) -> &[u8] {
        &self.marker_owner[0]
    }

    /// The rays of row `j` of `eye` (-1 left, 1 right) from `pose`.
    fn row_rays<'s>(&'s self, pose: &ScopePose, eye: f64, j: usize) -> RowRays<'s> {
        let e = usize::from(eye > 0.0);
        let dy = (j as f64 - self.cfg.cy()) / self.cfg.focal_y_px();
        RowRays {
            origin: add(pose.origin, scale(pose.x, eye * self.cfg.baseline_mm / 2.0)),
            pose: *pose,
            row: add(pose.z, scale(pose.y, dy)),
            f: self.cfg.focal_px,
            cx: self.cfg.cx(),
            lens_row: self.cfg.lens.as_ref().map(|l| l.row(e, j, self.cfg.width)),
        }
    }

    /// The tissue that every ray of a row meets.
    fn shade_tissue_row(&self, rays: &RowRays<'_>, tissue: &mut [TissueHit]) {
        const LANES: usize = 8;
        let done = tissue.len() - tissue.len() % LANES;
        for (c, hits) in tissue[..done].chunks_exact_mut(LANES).enumerate() {
            let ds: [V3; LANES] = core::array::from_fn(|k| rays.ray(c * LANES + k));
            hits.copy_from_slice(&self.shade_tissue_lanes(rays.origin, &ds));
        }
        for (i, hit) in tissue.iter_mut().enumerate().skip(done) {
            *hit = self.shade_tissue(rays.origin, rays.ray(i));
        }
    }

    /// One row of a still scope: the tissue from the cache (or shaded into it), the
    /// instruments at each moment where they may cover the pixel.
    fn render_row(
        &self,
        pose: &ScopePose,
        sets: &[Vec<InstrumentGeom>],
        eye: f64,
        j: usize,
        frame_seed: u64,
        rows: RowBuffers<'_>,
    ) {
        let RowBuffers {
            out,
            owner,
            tissue,
            tissue_known,
        } = rows;
        let e = usize::from(eye > 0.0);
        let middle = sets.len() / 2;
        let still: &[InstrumentGeom] = sets.get(middle).map_or(&[], Vec::as_slice);
        let inv_n = 1.0 / sets.len().max(1) as f64;
        let rays = self.row_rays(pose, eye, j);
        if !tissue_known {
            self.shade_tissue_row(&rays, tissue);
        }
        let o = rays.origin;
        let colours = owner
            .iter_mut()
            .zip(tissue.iter())
            .enumerate()
            .map(|(i, (own, &seen))| {
                let d = rays.ray(i);
                let moving = sets.len() > 1 && sets.iter().flatten().any(|g| g.covers(e, i, j));
                let (rgb, marker_owner) = if moving {
                    let mut sum = [0.0; 3];
                    let mut marker_owner = 0;
                    for (k, set) in sets.iter().enumerate() {
                        let (c, m) = self.shade_ray(o, d, seen, set, (e, i, j));
                        for (s, c) in sum.iter_mut().zip(c) {
                            *s += c;
                        }
                        if k == middle {
                            marker_owner = m;
                        }
                    }
                    (sum.map(|s| s * inv_n), marker_owner)
                } else {
                    self.shade_ray(o, d, seen, still, (e, i, j))
                };
                *own = marker_owner;
                rgb
            });
        self.expose_row(out, colours, eye, j, frame_seed);
    }

    /// One row of a moving scope: every moment's rays from that moment's pose, through the
    /// tissue and the instruments as they were then (the tissue row buffer is scratch here).
    fn render_row_moving(
        &self,
        poses: &[ScopePose],
        sets: &[Vec<InstrumentGeom>],
        eye: f64,
        j: usize,
        frame_seed: u64,
        rows: RowBuffers<'_>,
    ) {
        let RowBuffers {
            out, owner, tissue, ..
        } = rows;
        let e = usize::from(eye > 0.0);
        let middle = poses.len() / 2;
        let inv_n = 1.0 / poses.len().max(1) as f64;
        let mut sum = vec![[0.0f64; 3]; owner.len()];
        for (k, (pose, set)) in poses.iter().zip(sets).enumerate() {
            let rays = self.row_rays(pose, eye, j);
            self.shade_tissue_row(&rays, tissue);
            for (i, ((acc, own), &seen)) in sum
                .iter_mut()
                .zip(owner.iter_mut())
                .zip(tissue.iter())
                .enumerate()
            {
                let (c, m) = self.shade_ray(rays.origin, rays.ray(i), seen, set, (e, i, j));
                for (s, c) in acc.iter_mut().zip(c) {
                    *s += c;
                }
                if k == middle {
                    *own = m;
                }
            }
        }
        let colours = sum.into_iter().map(|s| s.map(|s| s * inv_n));
        self.expose_row(out, colours, eye, j, frame_seed);
    }

    /// The sensor's output of a row of mean colours: its noise (from the row's own stream,
    /// frame, eye and row, so that no pixel depends on the thread count), rounded and clipped.
    fn expose_row(
        &self,
        out: &mut [u8],
        colours: impl Iterator<Item = [f64; 3]>,
        eye: f64,
        j: usize,
        frame_seed: u64,
    ) {
        // Triangular noise from two bytes: std of (a + b - 255) is 255 / sqrt(6) = 104.1.
        let nk = self.cfg.noise_sigma / 104.1;
        let stream = ((j as u64) << 1) | u64::from(eye > 0.0);
        let mut noise = SplitMix64::derive(frame_seed, stream);
        for (px, rgb) in out.chunks_exact_mut(3).zip(colours) {
            let r = noise.next_raw().to_le_bytes();
            for k in 0..3 {
                let n = (f64::from(r[2 * k]) + f64::from(r[2 * k + 1]) - 255.0) * nk;
                // Round half up (as `round` on the non-negative values kept), without its call.
                px[k] = (rgb[k] + n + 0.5).clamp(0.0, 255.0) as u8;
            }
        }
    }
}

/// The rays of one image row from one pose: the eye's centre and each pixel's direction
/// (through the lens's ray table when the camera has one).
struct RowRays<'a> {
    origin: V3,
    pose: ScopePose,
    /// The direction of the row's pixel at `cx` on the ideal camera.
    row: V3,
    f: f64,
    cx: f64,
    lens_row: Option<&'a [[f64; 2]]>,
}

impl RowRays<'_> {
    /// The direction of pixel `i`'s ray (not unit length).
    fn ray(&self, i: usize) -> V3 {
        let p = &self.pose;
        match self.lens_row.and_then(|r| r.get(i)) {
            Some(&[x, y]) => add(p.z, add(scale(p.x, x), scale(p.y, y))),
            None => add(self.row, scale(p.x, (i as f64 - self.cx) / self.f)),
        }
    }
}

impl TissueHit {
    const NONE: TissueHit = TissueHit {
        hit: false,
        t: 0.0,
        rgb: [0.0; 3],
    };
}

/// One row's buffers for [`StereoRenderer::render_row`].
struct RowBuffers<'a> {
    out: &'a mut [u8],
    owner: &'a mut [u8],
    tissue: &'a mut [TissueHit],
    tissue_known: bool,
}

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
const SCOPE_BLUR_DEPTH_MM: f64 = 60.0;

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

/// Most threads [`StereoRenderer::render`] uses.
pub const RENDER_THREADS: usize = 4;

/// Packs a left and a right image into one side-by-side RGB8 frame (`2 width x height`).
pub fn side_by_side(left: &[u8], right: &[u8], width: usize, height: usize) -> Vec<u8> {
    let mut out = Vec::with_capacity(left.len() + right.len());
    for j in 0..height {
        out.extend_from_slice(&left[j * width * 3..(j + 1) * width * 3]);
        out.extend_from_slice(&right[j * width * 3..(j + 1) * width * 3]);
    }
    out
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
