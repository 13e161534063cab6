//! The controller's configuration, its validation errors and the memory it is given.

use crate::activity::ActivityConfig;
use crate::attractor::{Bounds, ExplorerConfig, HabituationConfig, MAX_WELLS, Well};
use crate::control::{ControlConfig, RangeError};
use crate::safety::SafetyConfig;
use crate::stereo::{self, StereoConfig, TipConfig};
use crate::track::{PixelAspect, TrackConfig, TrackScratch};

/// How the desired view is chosen.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ViewMode {
    /// The research's attractor selection model.
    Attractor,
    /// A fixed desired tip position `(x, y, d)` (the image-centre baseline, or a target set
    /// by [`super::Controller::set_fixed_target`]).
    Fixed([f32; 3]),
    /// "Teach by showing", the prior art: the desired view is the tip's position `(x, y, d)`
    /// in the first consistent frame with a fresh depth after the controller is armed, then
    /// held until it is disarmed (re-arming teaches again).
    Teach,
}

/// Every parameter of the controller.
#[derive(Debug, Clone)]
pub struct ControllerConfig {
    /// Width of one eye's view, pixels.
    pub eye_width: usize,
    /// Height of one eye's view, pixels.
    pub eye_height: usize,
    /// Pixel aspect of the views (2 for one eye of a side-by-side frame).
    pub pixel_aspect: PixelAspect,
    /// Tracking.
    pub track: TrackConfig,
    /// Tip disparity fast path (full resolution; `max_disp` in full-resolution pixels).
    pub tip: TipConfig,
    /// A tip disparity with a lower confidence falls back to the dense map (0..=1).
    pub tip_min_confidence: f32,
    /// Dense half-resolution disparity map (`max_disp` in half-resolution pixels).
    pub dense: StereoConfig,
    /// The dense map is computed in this many horizontal bands, one band per frame (1..=16),
    /// so that every cycle does the same bounded share of the work. The frame's band is the
    /// one at the tip's rows when the tip needs the dense map there and that band is older than
    /// `max_frame_age_periods` (or was never computed, as on the first frame); otherwise the
    /// band computed longest ago. The tip's own disparity is measured every frame.
    pub dense_bands: u8,
    /// Attractor integration; its bounds must be the eye and the tip's disparity range.
    pub explorer: ExplorerConfig,
    /// The attractor wells (at most [`MAX_WELLS`]).
    pub wells: heapless::Vec<Well, MAX_WELLS>,
    /// The wells' habituation (`None`: the research's explorer, without memory).
    pub habituation: Option<HabituationConfig>,
    /// Activity estimation.
    pub activity: ActivityConfig,
    /// Command selection.
    pub control: ControlConfig,
    /// The safety supervisor.
    pub safety: SafetyConfig,
    /// Attractor or fixed target.
    pub mode: ViewMode,
    /// A tip that jumps further than this between frames is not consistent (pixels).
    pub max_tip_jump_px: f32,
    /// A tip disparity that differs from the last accepted one by more than this is an
    /// outlier (pixels of disparity): it drives no depth motion, and a new depth is accepted
    /// only after `safety.resume_frames` consecutive frames that agree with each other.
    pub max_tip_jump_disp: f32,
}

impl ControllerConfig {
    /// Defaults for an eye of `width` x `height` pixels with disparities up to `max_disp`
    /// (full resolution) and a comfortable working disparity `working_disp`: one well centred in
    /// the image at that disparity, the explorer and activity scaled to the view.
    pub fn for_eye(
        width: usize,
        height: usize,
        pixel_aspect: PixelAspect,
        max_disp: u16,
        working_disp: f32,
    ) -> Self {
        let (w, h) = (width as f32, height as f32);
        let mut wells = heapless::Vec::new();
        let _ = wells.push(Well {
            center: [w / 2.0, h / 2.0, working_disp],
            depth: 1.0,
            width: [w / 4.0, h / 4.0, working_disp / 2.0],
        });
        // The explorer's defaults are tuned for a 960x1080 eye; noise scales with the view.
        let scale = h / 1080.0;
        let base = ExplorerConfig::DEFAULT_EYE;
        let explorer = ExplorerConfig {
            sigma: [
                base.sigma[0] * scale,
                base.sigma[1] * scale,
                base.sigma[2] * working_disp / 48.0,
            ],
            bounds: Bounds {
                width: w,
                height: h,
                max_disp: f32::from(max_disp),
            },
            ..base
        };
        let band = working_disp * 0.25;
        let half_disp = (max_disp / 2).div_ceil(16).clamp(1, 32) * 16;
        Self {
            eye_width: width,
            eye_height: height,
            pixel_aspect,
            track: TrackConfig::default(),
            tip: TipConfig {
                max_disp,
                radius: 5,
            },
            tip_min_confidence: 0.05,
            dense: StereoConfig::with_max_disp(half_disp),
            // At most about 136 half-resolution rows per band and at least 4 bands: 4 at FHD
            // side-by-side (with the whole-row stereo sweeps such a band keeps the FHD cycle's
            // median near 13 ms on one core; docs/BENCHMARKS.md, issue 14), and 4 at VGA as
            // before (2 larger bands there made the runtime's cycle long enough, under the
            // 2-core test load, to latch a robot-timeout fault in the tmux console test).
            dense_bands: (height / 2).div_ceil(136).clamp(4, 16) as u8,
            explorer,
            wells,
            habituation: None,
            activity: ActivityConfig {
                depth_band: [working_disp - band, working_disp + band],
                depth_falloff: band,
                ..ActivityConfig::DEFAULT
            },
            control: ControlConfig {
                dead_band_px: (h / 12.0).max(4.0),
                dead_band_disp: (working_disp / 8.0).max(1.0),
                ..ControlConfig::default()
            },
            safety: SafetyConfig::default(),
            mode: ViewMode::Attractor,
            max_tip_jump_px: h / 6.0,
            // A tip moving 50 mm/s in depth changes its disparity by about 1 px per frame at
            // the working distance: a quarter of the working disparity is a jump.
            max_tip_jump_disp: (working_disp / 4.0).max(2.0),
        }
    }

    /// The baseline's fixed target: the image centre at the working disparity of the first
    /// well.
    pub fn centre_target(&self) -> [f32; 3] {
        let d = self
            .wells
            .first()
            .map_or(self.explorer.bounds.max_disp / 2.0, |w| w.center[2]);
        [self.eye_width as f32 / 2.0, self.eye_height as f32 / 2.0, d]
    }
}

/// Why a configuration was refused.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ConfigError {
    /// A value outside its range.
    Range(RangeError),
    /// The tracking configuration.
    Track(crate::track::TrackConfigError),
    /// The stereo configuration.
    Stereo(stereo::StereoError),
    /// The attractor configuration.
    Attractor(crate::attractor::AttractorError),
    /// The activity configuration.
    Activity(crate::activity::ActivityError),
    /// The rectification tables or buffers do not fit the eye.
    Rectify(crate::rectify::RemapError),
    /// The memory given does not fit the configuration.
    Memory {
        /// Which buffer.
        buffer: &'static str,
        /// Entries needed.
        needed: usize,
        /// Entries given.
        got: usize,
    },
}

impl core::fmt::Display for ConfigError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::Range(e) => write!(f, "{e}"),
            Self::Track(e) => write!(f, "track: {e:?}"),
            Self::Stereo(e) => write!(f, "stereo: {e}"),
            Self::Attractor(e) => write!(f, "attractor: {e}"),
            Self::Activity(e) => write!(f, "activity: {e}"),
            Self::Rectify(e) => write!(f, "rectification: {e}"),
            Self::Memory {
                buffer,
                needed,
                got,
            } => write!(
                f,
                "memory buffer {buffer} has {got} entries, {needed} needed"
            ),
        }
    }
}

/// Buffer sizes [`ControllerMemory`] must have for a configuration.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MemorySizes {
    /// Bytes of each full-resolution grey view.
    pub gray: usize,
    /// Bytes of each half-resolution grey view.
    pub half: usize,
    /// Entries of the half-resolution disparity map.
    pub disparity: usize,
    /// Bytes of the stereo engine's scratch.
    pub stereo_scratch: usize,
}

impl MemorySizes {
    /// The sizes for `config`.
    pub fn for_config(config: &ControllerConfig) -> Self {
        let (w, h) = (config.eye_width, config.eye_height);
        let (hw, hh) = ((w / 2).max(1), (h / 2).max(1));
        Self {
            gray: w * h,
            half: hw * hh,
            disparity: hw * hh,
            // Also the stereo backend's start-up self-test runs in it.
            stereo_scratch: stereo::scratch_len(hw, hh, config.dense.max_disp)
                .max(stereo::self_test_scratch_len()),
        }
    }
}

/// The controller's working memory, provided by the caller.
pub struct ControllerMemory<'m> {
    /// Tracking scratch.
    pub track: &'m mut TrackScratch,
    /// Left view, grey, full resolution.
    pub gray_left: &'m mut [u8],
    /// Right view, grey, full resolution.
    pub gray_right: &'m mut [u8],
    /// Left view, grey, half resolution.
    pub half_left: &'m mut [u8],
    /// Right view, grey, half resolution.
    pub half_right: &'m mut [u8],
    /// Dense half-resolution disparity map (1/16 px).
    pub disparity: &'m mut [i16],
    /// Stereo scratch.
    pub stereo_scratch: &'m mut [u8],
    /// The rectification of raw camera views (a calibrated rig), or `None` when the views
    /// arrive rectified (the emulator's ideal camera, an external depth unit).
    pub rectify: Option<crate::rectify::StereoRectifier<'m>>,
}

pub(super) fn check_len(
    buffer: &'static str,
    got: usize,
    needed: usize,
) -> Result<(), ConfigError> {
    if got < needed {
        Err(ConfigError::Memory {
            buffer,
            needed,
            got,
        })
    } else {
        Ok(())
    }
}
