//! The instruments: marker colour classes, their pose and geometry, their exact ground truth
//! and whether a tip is shown.

use super::*;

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
