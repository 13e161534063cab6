//! The deterministic control cycle: [`Controller::step`] is the only entry point.
//!
//! Per frame: track the instruments in the left view -> the disparity of the tip of interest
//! (full-resolution fast path, with the dense half-resolution map of the scene as fallback, or
//! an external depth image) -> `x* = (xL*, yL*, d*)` -> activity -> attractor update of the
//! desired `x` (or a fixed target for the baseline) -> `(dx, dy, dz)` -> command selection ->
//! safety supervisor, which alone decides the robot frame.
//!
//! `step` reads no clock (time is an argument), allocates nothing (all memory is the caller's
//! [`ControllerMemory`]), draws its randomness from the `RngCore` it was built with, and does
//! work bounded by the configured frame size and capacities. The same inputs and seed give the
//! same outputs bit for bit.

use autoscope_protocol::console::{
    ACTIVITY_SCALE, ConsoleCommand, ControllerMessage, Event, EventCode, POSITION_SCALE,
    RefuseReason, StatusReport, SupervisorState, Telemetry, TelemetryFlags,
};
use autoscope_protocol::decision::{
    DecisionRecord, NO_WELL, SCORE_SCALE, SelectReason, TipFlags, TipSource,
};
use autoscope_protocol::robot::{Command, Reply};
use autoscope_protocol::sensor::{ErgoSample, JOINTS};
use rand_core::RngCore;

use crate::activity::{
    ActivityConfig, ActivityEstimator, ActivityFlags, ActivityReport, PostureSample,
    TipObservation, ViewGeometry,
};
use crate::attractor::{
    Bounds, Explorer, ExplorerConfig, Habituation, HabituationConfig, MAX_WELLS, Potential, Well,
};
use crate::control::{CommandSelector, ControlConfig, Decision, RangeError, ViewError};
use crate::image::{Gray8Mut, Gray8View, ImageError, Rgb8View};
use crate::safety::{
    MAX_EVENTS, PollInputs, SafetyConfig, SupervisedCommand, Supervisor, SupervisorInputs,
};
use crate::stereo::{self, MarkerEdges, StereoConfig, TipConfig};
use crate::track::{Detection, PixelAspect, TrackConfig, TrackOutput, TrackScratch, Tracker};

/// Largest number of console replies one cycle produces.
pub const MAX_CONSOLE_REPLIES: usize = 4;

/// Console requests (parameters, status) held from the polls for the next cycle's replies.
pub const MAX_PENDING_REQUESTS: usize = MAX_CONSOLE_REPLIES;

/// A measured tip: instrument id, `[x, y, d]`, confidence.
type TipMeasure = (u32, [f32; 3], f32);

/// Rows of the left and right views hashed to find a frame that repeats the previous one.
const HASHED_ROWS: usize = 8;

/// How the desired view is chosen.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ViewMode {
    /// The research's attractor selection model.
    Attractor,
    /// A fixed desired tip position `(x, y, d)` (the image-centre baseline, or a target set
    /// by [`Controller::set_fixed_target`]).
    Fixed([f32; 3]),
    /// "Teach by showing", the prior art: the desired view is the tip's position `(x, y, d)`
    /// in the first consistent frame with a fresh depth after the controller is armed, then
    /// held until it is disarmed (re-arming teaches again).
    Teach,
}

/// Points along the tracked marker where the tip's disparity is measured.
const TIP_SAMPLES: usize = 4;
/// The census disparity stands when it lies within this many pixels (or a tenth) of the
/// marker outline's; else the outline's does (the census can pass a wrong match on a uniform
/// marker, while the outline's is whole pixels).
const EDGE_AGREEMENT_PX: f32 = 2.0;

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
            // About 68 half-resolution rows per band: 8 bands at FHD side-by-side, 4 at VGA.
            dense_bands: (height / 2).div_ceil(68).clamp(1, 16) as u8,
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
            stereo_scratch: stereo::scratch_len(hw, hh, config.dense.max_disp),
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

/// A depth image from an external reconstruction unit: disparities of the left view in
/// 1/16 px, `0xFFFF` unknown.
#[derive(Debug, Clone, Copy)]
pub struct DepthView<'a> {
    /// Row-major disparities, `width * height` entries.
    pub data: &'a [u16],
    /// Width.
    pub width: usize,
    /// Height.
    pub height: usize,
}

/// The two input modes.
#[derive(Debug, Clone, Copy)]
pub enum FrameViews<'a> {
    /// Rectified left and right RGB views: the stereo engine measures depth.
    Stereo {
        /// Left view.
        left: Rgb8View<'a>,
        /// Right view.
        right: Rgb8View<'a>,
    },
    /// The left view and a depth image from an external unit; the stereo engine is skipped.
    LeftDepth {
        /// Left view.
        left: Rgb8View<'a>,
        /// Its disparities.
        depth: DepthView<'a>,
    },
}

/// A camera frame.
#[derive(Debug, Clone, Copy)]
pub struct Frame<'a> {
    /// Frame id.
    pub id: u32,
    /// Capture time on the controller's clock, us.
    pub timestamp_us: u64,
    /// The views.
    pub views: FrameViews<'a>,
}

/// What the runtime measured of the cycles before this one: an input of the cycle, so that the
/// telemetry and the status report are built in one place, the controller.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CycleTiming {
    /// Compute time of the previous cycle, us (0 where nothing measures it: the HIL, tests).
    pub cycle_us: u32,
    /// Cycles since start that ran over their period or started late, each counted once.
    pub deadline_misses: u32,
    /// Frames lost before they reached the controller (overwritten, malformed or unusable).
    pub frames_dropped: u32,
}

/// Everything one cycle reads.
#[derive(Debug, Clone, Copy, Default)]
pub struct Inputs<'a> {
    /// A new frame, if one arrived since the last cycle.
    pub frame: Option<Frame<'a>>,
    /// The newest ergonomic sample received since the last cycle and when it arrived (us).
    pub sensor: Option<(u64, ErgoSample)>,
    /// Robot replies received since the last cycle, oldest first.
    pub robot: &'a [Reply],
    /// Console commands received since the last cycle, oldest first.
    pub console: &'a [ConsoleCommand],
    /// Longest time until the controller is polled again, us (see [`PollInputs::horizon_us`]).
    pub horizon_us: u64,
    /// The runtime's timing of the cycles before this one.
    pub timing: CycleTiming,
}

/// Everything one cycle produces.
#[derive(Debug, Clone)]
pub struct Outputs {
    /// The one robot frame of this cycle.
    pub robot: SupervisedCommand,
    /// Telemetry of this cycle.
    pub telemetry: Telemetry,
    /// Events of this cycle.
    pub events: heapless::Vec<Event, MAX_EVENTS>,
    /// Answers to console requests.
    pub console_replies: heapless::Vec<ControllerMessage, MAX_CONSOLE_REPLIES>,
    /// The measured tip `x*`, if valid.
    pub tip: Option<[f32; 3]>,
    /// The desired view `x`.
    pub desired: [f32; 3],
    /// The activity report.
    pub activity: ActivityReport,
    /// The tracker's output (all instruments) for this frame, if a frame was processed.
    pub track: Option<TrackOutput>,
    /// Why this cycle sent what it sent (sent on the console after the telemetry).
    pub decision: DecisionRecord,
}

/// Parameters settable from the console (SET_PARAM / GET_PARAM ids and units).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Param {
    /// 1: control dead band in x/y, whole pixels (1..=500).
    DeadBandPx = 1,
    /// 2: control dead band in disparity, 1/16 px (8..=1600).
    DeadBandDisp = 2,
    /// 3: minimum move speed, per mille (1..=max speed).
    MinSpeed = 3,
    /// 4: maximum move speed, per mille (min speed..=1000).
    MaxSpeed = 4,
    /// 5: view mode, 0 attractor, 1 fixed target, 2 teach by showing (only while disarmed).
    Mode = 5,
    /// 6: consecutive consistent frames to resume tracking (1..=60, only while disarmed).
    ResumeFrames = 6,
    /// 7: maximum continuous move time, ms (100..=30000, only while disarmed).
    MaxMoveMs = 7,
}

impl Param {
    fn from_id(id: u16) -> Option<Self> {
        Some(match id {
            1 => Self::DeadBandPx,
            2 => Self::DeadBandDisp,
            3 => Self::MinSpeed,
            4 => Self::MaxSpeed,
            5 => Self::Mode,
            6 => Self::ResumeFrames,
            7 => Self::MaxMoveMs,
            _ => return None,
        })
    }
}

/// The controller.
pub struct Controller<'m, R: RngCore> {
    config: ControllerConfig,
    mem: ControllerMemory<'m>,
    rng: R,
    tracker: Tracker,
    potential: Potential<MAX_WELLS>,
    explorer: Explorer,
    habituation: Habituation<MAX_WELLS>,
    /// When the explorer last advanced (the habituation's frame interval).
    last_view_us: Option<u64>,
    activity: ActivityEstimator,
    selector: CommandSelector,
    supervisor: Supervisor,
    /// Tip-disparity window searches run this cycle (see [`Controller::pad_tip_work`]).
    tip_searches: core::cell::Cell<u8>,
    cycle: u32,
    frames: u32,
    frames_rejected: u32,
    last_frame_us: Option<u64>,
    /// Id and content hash of the newest accepted frame.
    last_frame_id: Option<u32>,
    last_frame_hash: Option<u64>,
    repeating: bool,
    /// Frame count when each dense band was last computed.
    band_frame: [u32; 16],
    /// Whether this frame's one dense band has been computed (see [`Controller::dense_band`]).
    band_done: bool,
    last_now_us: Option<u64>,
    /// The last accepted tip disparity, and a candidate new one with its agreeing frames.
    depth_accepted: Option<f32>,
    depth_candidate: Option<(f32, u32)>,
    depth_fresh: bool,
    pending_requests: heapless::Vec<ConsoleCommand, MAX_PENDING_REQUESTS>,
    events_dropped: u32,
    last_tip: Option<TipMeasure>,
    last_consistent: bool,
    /// The view taught in [`ViewMode::Teach`] since the last arming.
    taught: Option<[f32; 3]>,
    pending_sensor: Option<PostureSample>,
    sensor_seen: bool,
    sensor_stale_reported: bool,
    last_flags: TelemetryFlags,
    last_track: Option<TrackOutput>,
}

fn check_len(buffer: &'static str, got: usize, needed: usize) -> Result<(), ConfigError> {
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

impl<'m, R: RngCore> Controller<'m, R> {
    /// Validates `config` and `mem` and builds a disarmed controller drawing noise from `rng`.
    pub fn new(
        config: ControllerConfig,
        mem: ControllerMemory<'m>,
        rng: R,
    ) -> Result<Self, ConfigError> {
        let c = &config;
        crate::control::check_range("eye_width", c.eye_width as f64, 16.0, 1920.0)
            .map_err(ConfigError::Range)?;
        crate::control::check_range("eye_height", c.eye_height as f64, 16.0, 1080.0)
            .map_err(ConfigError::Range)?;
        crate::control::check_range("tip_min_confidence", c.tip_min_confidence.into(), 0.0, 1.0)
            .map_err(ConfigError::Range)?;
        crate::control::check_range("max_tip_jump_px", c.max_tip_jump_px.into(), 1.0, 4096.0)
            .map_err(ConfigError::Range)?;
        crate::control::check_range("max_tip_jump_disp", c.max_tip_jump_disp.into(), 0.1, 256.0)
            .map_err(ConfigError::Range)?;
        crate::control::check_range("dense_bands", c.dense_bands.into(), 1.0, 16.0)
            .map_err(ConfigError::Range)?;
        c.control.validate().map_err(ConfigError::Range)?;
        c.safety.validate().map_err(ConfigError::Range)?;
        c.tip.validate().map_err(ConfigError::Stereo)?;
        c.dense.validate().map_err(ConfigError::Stereo)?;
        let b = c.explorer.bounds;
        let eye_ok = b.width == c.eye_width as f32
            && b.height == c.eye_height as f32
            && b.max_disp == f32::from(c.tip.max_disp);
        if !eye_ok {
            return Err(ConfigError::Range(RangeError {
                key: "explorer.bounds",
                value: f64::from(b.width),
                min: c.eye_width as f64,
                max: c.eye_width as f64,
            }));
        }
        let sizes = MemorySizes::for_config(c);
        check_len("gray_left", mem.gray_left.len(), sizes.gray)?;
        check_len("gray_right", mem.gray_right.len(), sizes.gray)?;
        check_len("half_left", mem.half_left.len(), sizes.half)?;
        check_len("half_right", mem.half_right.len(), sizes.half)?;
        check_len("disparity", mem.disparity.len(), sizes.disparity)?;
        check_len(
            "stereo_scratch",
            mem.stereo_scratch.len(),
            sizes.stereo_scratch,
        )?;
        if let Some(r) = &mem.rectify {
            r.check(c.eye_width, c.eye_height)
                .map_err(ConfigError::Rectify)?;
        }
        let tracker = Tracker::new(c.track).map_err(ConfigError::Track)?;
        // No band computed yet: no depth anywhere (0 would be a valid disparity).
        mem.disparity.fill(stereo::INVALID_DISPARITY);
        let potential = Potential::new(&c.wells).map_err(ConfigError::Attractor)?;
        let start = match c.mode {
            ViewMode::Fixed(t) => t,
            ViewMode::Attractor | ViewMode::Teach => c.centre_target(),
        };
        let explorer = Explorer::new(c.explorer, start).map_err(ConfigError::Attractor)?;
        let habituation = match c.habituation {
            Some(h) => Habituation::new(h).map_err(ConfigError::Attractor)?,
            None => Habituation::off(),
        };
        let activity = ActivityEstimator::new(c.activity).map_err(ConfigError::Activity)?;
        Ok(Self {
            tip_searches: core::cell::Cell::new(0),
            selector: CommandSelector::new(c.control),
            supervisor: Supervisor::new(c.safety),
            config,
            mem,
            rng,
            tracker,
            potential,
            explorer,
            habituation,
            last_view_us: None,
            activity,
            cycle: 0,
            frames: 0,
            frames_rejected: 0,
            last_frame_us: None,
            last_frame_id: None,
            last_frame_hash: None,
            repeating: false,
            band_frame: [0; 16],
            band_done: false,
            last_now_us: None,
            depth_accepted: None,
            depth_candidate: None,
            depth_fresh: false,
            pending_requests: heapless::Vec::new(),
            events_dropped: 0,
            last_tip: None,
            last_consistent: false,
            taught: None,
            pending_sensor: None,
            sensor_seen: false,
            sensor_stale_reported: false,
            last_flags: TelemetryFlags::empty(),
            last_track: None,
        })
    }

    /// Switches to [`ViewMode::Fixed`] at `target` `(x, y, d)`, at any time (an operator or a
    /// supervising program aiming the view). Refused, changing nothing, unless every component
    /// is finite and inside the explorer's bounds.
    pub fn set_fixed_target(&mut self, target: [f32; 3]) -> Result<(), RangeError> {
        let b = self.config.explorer.bounds;
        let upper = [b.width - 1.0, b.height - 1.0, b.max_disp];
        const KEYS: [&str; 3] = ["target.x", "target.y", "target.d"];
        for ((&v, &max), key) in target.iter().zip(upper.iter()).zip(KEYS) {
            crate::control::check_range(key, v.into(), 0.0, max.into())?;
        }
        self.config.mode = ViewMode::Fixed(target);
        Ok(())
    }

    /// The configuration in use.
    pub fn config(&self) -> &ControllerConfig {
        &self.config
    }

    /// The supervisor's state.
    pub fn state(&self) -> SupervisorState {
        self.supervisor.state()
    }

    /// Frames rejected since start (wrong size, bad depth image).
    pub fn frames_rejected(&self) -> u32 {
        self.frames_rejected
    }

    /// Robot ACKs that named a frame never sent, or sent with another type.
    pub fn robot_acks_unmatched(&self) -> u32 {
        self.supervisor.acks_unmatched()
    }

    /// The robot's pose, faults and reply counters at `now_us`, for the console
    /// (`camera_frames` is the caller's count of frames handed to the cycle).
    pub fn robot_health(
        &self,
        now_us: u64,
        camera_frames: u32,
    ) -> autoscope_protocol::console::RobotHealth {
        let r = self.supervisor.reply_counters();
        let us32 = |us: u64| us.min(u64::from(u32::MAX - 1)) as u32;
        autoscope_protocol::console::RobotHealth {
            time_us: now_us,
            status: self.supervisor.robot_status().copied(),
            status_age_ms: self
                .supervisor
                .last_status_us()
                .map_or(u32::MAX, |t| us32(now_us.saturating_sub(t) / 1000)),
            acks: r.acks,
            nacks: r.nacks,
            timeouts: r.timeouts,
            ack_latency_us: r.last_ack_latency_us.map_or(u32::MAX, us32),
            ack_latency_max_us: us32(r.max_ack_latency_us),
            camera_frames,
        }
    }

    /// How many frames the dense half-resolution map spans now: the frames since its stalest
    /// band was computed, this frame counting as 1 (1 when the whole map is of this frame;
    /// `dense_bands` when the bands take turns, one a frame). `None` until every band has
    /// been computed once.
    pub fn dense_map_age_frames(&self) -> Option<u32> {
        let bands = usize::from(self.config.dense_bands.clamp(1, 16));
        let stamps = self.band_frame.get(..bands)?;
        if stamps.contains(&0) {
            return None;
        }
        stamps
            .iter()
            .map(|&b| self.frames.wrapping_sub(b).saturating_add(1))
            .max()
    }

    /// Events that did not fit a cycle's event list (the supervisor's and the cycle's).
    pub fn events_dropped(&self) -> u32 {
        self.events_dropped
            .saturating_add(self.supervisor.events_dropped())
    }

    /// Takes console commands and robot replies as they arrive, between cycles: the
    /// supervisor acts on every stop condition that needs no image at once. Returns a STOP to
    /// send to the robot now, if one is needed; parameter and status requests are answered by
    /// the next cycle.
    pub fn poll(
        &mut self,
        now_us: u64,
        console: &[ConsoleCommand],
        robot: &[Reply],
        horizon_us: u64,
    ) -> Option<SupervisedCommand> {
        self.note_time(now_us);
        self.hold_requests(console);
        self.supervisor.poll(&PollInputs {
            now_us,
            console,
            robot,
            horizon_us,
        })
    }

    fn hold_requests(&mut self, console: &[ConsoleCommand]) {
        for c in console {
            if matches!(
                c,
                ConsoleCommand::SetParam { .. }
                    | ConsoleCommand::GetParam { .. }
                    | ConsoleCommand::StatusRequest
            ) && self.pending_requests.push(*c).is_err()
            {
                self.events_dropped = self.events_dropped.saturating_add(1);
            }
        }
    }

    /// A clock that steps back makes every stored frame time meaningless: forget them (the
    /// supervisor faults on it).
    fn note_time(&mut self, now_us: u64) {
        if self.last_now_us.is_some_and(|t| now_us < t) {
            self.last_frame_us = None;
            self.last_tip = None;
        }
        self.last_now_us = Some(now_us);
    }

    /// The depth outlier gate: a disparity that jumps from the last accepted one is not used
    /// (the accepted one stands, marked not fresh: it drives no depth motion) until
    /// `resume_frames` consecutive frames agree on the new value. A new instrument
    /// (`same_tip` false) starts afresh.
    fn filter_depth(&mut self, d: f32, same_tip: bool) -> (f32, bool) {
        let jump = self.config.max_tip_jump_disp;
        let n = self.config.safety.resume_frames;
        let accepted = match self.depth_accepted {
            Some(a) if same_tip => a,
            _ => {
                self.depth_accepted = Some(d);
                self.depth_candidate = None;
                return (d, true);
            }
        };
        if libm::fabsf(d - accepted) <= jump {
            self.depth_accepted = Some(d);
            self.depth_candidate = None;
            return (d, true);
        }
        let count = match self.depth_candidate {
            Some((c, k)) if libm::fabsf(d - c) <= jump => k + 1,
            _ => 1,
        };
        if count >= n {
            self.depth_accepted = Some(d);
            self.depth_candidate = None;
            (d, true)
        } else {
            self.depth_candidate = Some((d, count));
            (accepted, false)
        }
    }

    /// Whether a frame that passed the geometry check is a new one: its id and capture time
    /// must increase, its capture time must not lie ahead of `now_us`, and its content must
    /// differ from the previous frame's (a camera or host that re-sends one image with fresh
    /// ids is a frozen camera). Returns the reason code of [`EventCode::FrameRepeated`].
    fn repeats(&mut self, f: &Frame<'_>, now_us: u64) -> Option<i32> {
        if self.last_frame_id.is_some_and(|id| f.id <= id) {
            return Some(1);
        }
        if f.timestamp_us > now_us || self.last_frame_us.is_some_and(|t| f.timestamp_us <= t) {
            return Some(2);
        }
        let hash = frame_hash(f);
        if self.last_frame_hash == Some(hash) {
            return Some(3);
        }
        self.last_frame_hash = Some(hash);
        None
    }

    /// Checks a frame against the configured geometry.
    fn validate_frame(&self, f: &Frame<'_>) -> Result<(), ImageError> {
        let (w, h) = (self.config.eye_width, self.config.eye_height);
        let left = match f.views {
            FrameViews::Stereo { left, right } => {
                if (right.width(), right.height()) != (w, h) {
                    return Err(ImageError::SizeMismatch);
                }
                left
            }
            FrameViews::LeftDepth { left, depth } => {
                if (depth.width, depth.height) != (w, h) || depth.data.len() < w * h {
                    return Err(ImageError::SizeMismatch);
                }
                left
            }
        };
        if (left.width(), left.height()) != (w, h) {
            return Err(ImageError::SizeMismatch);
        }
        Ok(())
    }

    /// Counts a frame that could not be used and reports it.
    fn reject_frame(
        &mut self,
        events: &mut heapless::Vec<Event, MAX_EVENTS>,
        now_us: u64,
        id: u32,
    ) {
        self.frames_rejected = self.frames_rejected.saturating_add(1);
        self.push_event(
            events,
            Event {
                time_us: now_us,
                code: EventCode::FrameRejected,
                value: id as i32,
            },
        );
    }

    /// Measures the tip of interest: `((id, [x, y, d], confidence), depth of this frame)`.
    fn measure(
        &mut self,
        f: &Frame<'_>,
        track: &TrackOutput,
    ) -> Option<(TipMeasure, bool, TipSource)> {
        let inst = track.interest.filter(|i| i.frames_since_seen == 0)?;
        let det = track.detections().iter().min_by(|a, b| {
            let da = (a.tip[0] - inst.x).abs() + (a.tip[1] - inst.y).abs();
            let db = (b.tip[0] - inst.x).abs() + (b.tip[1] - inst.y).abs();
            da.total_cmp(&db)
        })?;
        // A marker whose distal end the image border cuts shows where the view ends, not where
        // the tip is: no tip this frame (the supervisor holds), rather than a move toward a
        // point that may lie tens of pixels short of the tip.
        if det.tip_at_border {
            return None;
        }
        // Where to measure the disparity: the tip itself lies on a depth edge (tip against
        // tissue) and the marker's inside is uniform, so a few points along the axis just
        // inside the tip, where the window holds the marker's distal end and side edges; failing
        // those, the marker's proximal end (its edge against the dark shaft; nearer or farther
        // than the tip by the marker's depth extent, better than no depth at all).
        let (tx, ty) = (det.tip[0], det.tip[1]);
        let (cx, cy) = (det.centroid[0], det.centroid[1]);
        let (ux, uy) = (cx - tx, cy - ty);
        let len = libm::sqrtf(ux * ux + uy * uy);
        if !(len.is_finite() && len > 0.0 && tx.is_finite() && ty.is_finite()) {
            return None;
        }
        let (ux, uy) = (ux / len, uy / len);
        let r = f32::from(self.config.tip.radius);
        let (w, h) = (self.config.eye_width, self.config.eye_height);
        let pixel = |(sx, sy): (f32, f32)| {
            (sx >= 0.0 && sy >= 0.0 && (sx as usize) < w && (sy as usize) < h)
                .then_some((sx as usize, sy as usize))
        };
        let mut near_tip = heapless::Vec::<(usize, usize), TIP_SAMPLES>::new();
        for k in [r - 1.0, r + 1.0, r + 3.0, r + 5.0] {
            if k < len
                && let Some(p) = pixel((tx + ux * k, ty + uy * k))
            {
                let _ = near_tip.push(p);
            }
        }
        let proximal = pixel((2.0 * cx - tx, 2.0 * cy - ty));
        let (d, fresh, source) = match f.views {
            // The census at the tip, checked against the marker's outline in both views (the
            // census needs texture, and a uniform close-up marker gives it none); failing both,
            // the dense map.
            FrameViews::Stereo { left, right } => {
                let census = self.tip_census(&left, &right, &near_tip);
                match (self.marker_edges(&left, &right, det), census) {
                    // Nearer than the disparity range covers: no depth to be had.
                    (MarkerEdges::BeyondRange, _) => return None,
                    (MarkerEdges::Measured { disparity: e, .. }, Some(c)) => {
                        let agree = libm::fabsf(c - e) <= EDGE_AGREEMENT_PX.max(0.1 * e);
                        Some(if agree {
                            (c, true, TipSource::TipSearch)
                        } else {
                            (e, true, TipSource::Outline)
                        })
                    }
                    (MarkerEdges::Measured { disparity: e, .. }, None) => {
                        Some((e, true, TipSource::Outline))
                    }
                    (MarkerEdges::Unknown, Some(c)) => Some((c, true, TipSource::TipSearch)),
                    (MarkerEdges::Unknown, None) => {
                        let proximal = proximal.as_slice();
                        let dense = |(d, fresh)| (d, fresh, TipSource::DenseMap);
                        self.dense_at(&left, &right, &near_tip)
                            .map(dense)
                            .or_else(|| {
                                self.tip_census(&left, &right, proximal)
                                    .map(|d| (d, true, TipSource::ProximalEnd))
                            })
                            .or_else(|| self.dense_at(&left, &right, proximal).map(dense))
                    }
                }
            }
            FrameViews::LeftDepth { depth, .. } => near_tip
                .iter()
                .chain(proximal.as_slice())
                .find_map(|&(px, py)| median_depth(&depth, px, py, 2))
                .map(|d| (d, true, TipSource::ExternalDepth)),
        }?;
        let max_d = f32::from(self.config.tip.max_disp);
        if !(d.is_finite() && (0.0..=max_d).contains(&d)) {
            return None;
        }
        Some((
            (inst.id, [inst.x, inst.y, d], inst.confidence),
            fresh,
            source,
        ))
    }

    /// The disparity of the marker `det`'s tip from its outline in both views (the right view's
    /// rows rectified first on a calibrated rig).
    fn marker_edges(
        &mut self,
        left: &Rgb8View<'_>,
        right: &Rgb8View<'_>,
        det: &Detection,
    ) -> MarkerEdges {
        let Some(class) = self
            .tracker
            .config()
            .classes
            .get(usize::from(det.class))
            .copied()
        else {
            return MarkerEdges::Unknown;
        };
        let max_disp = self.config.tip.max_disp;
        let ty = det.tip[1].max(0.0) as usize;
        let (y0, y1) = (
            ty.saturating_sub(stereo::EDGE_ROWS),
            ty + stereo::EDGE_ROWS + 1,
        );
        match self.mem.rectify.as_mut() {
            Some(r) => match r.right_rows(right, y0, y1) {
                Ok(right) => {
                    stereo::marker_edge_disparity(left, &right, &class, det.bbox, det.tip, max_disp)
                }
                Err(_) => MarkerEdges::Unknown,
            },
            None => stereo::marker_edge_disparity(left, right, &class, det.bbox, det.tip, max_disp),
        }
    }

    /// The tip fast path at full resolution: the median of the confident, left-right
    /// consistent measurements at `pixels`.
    fn tip_census(
        &mut self,
        left_rgb: &Rgb8View<'_>,
        right_rgb: &Rgb8View<'_>,
        pixels: &[(usize, usize)],
    ) -> Option<f32> {
        let (w, h) = (self.config.eye_width, self.config.eye_height);
        if let (Some(y0), Some(y1)) = (
            pixels.iter().map(|p| p.1).min(),
            pixels.iter().map(|p| p.1).max(),
        ) {
            self.gray_rows_for_search(left_rgb, right_rgb, y0, y1)?;
        }
        let left = Gray8View::packed(self.mem.gray_left, w, h).ok()?;
        let right = Gray8View::packed(self.mem.gray_right, w, h).ok()?;
        let mut found = heapless::Vec::<f32, TIP_SAMPLES>::new();
        for &(px, py) in pixels {
            self.tip_searches
                .set(self.tip_searches.get().saturating_add(1));
            if let Ok(t) =
                stereo::tip_disparity(&left, &right, px as u32, py as u32, &self.config.tip)
                && t.consistent
                && t.confidence.to_num::<f32>() >= self.config.tip_min_confidence
            {
                let _ = found.push(t.disparity.to_num::<f32>());
            }
        }
        stereo::median(&mut found)
    }

    /// The dense half-resolution map at the first of `pixels` that has a disparity. The flag
    /// says whether the depth is of this frame (or of a dense band no older than a frame may
    /// be); an older band's depth places the tip but drives no depth motion.
    fn dense_at(
        &mut self,
        left_rgb: &Rgb8View<'_>,
        right_rgb: &Rgb8View<'_>,
        pixels: &[(usize, usize)],
    ) -> Option<(f32, bool)> {
        let (w, h) = (self.config.eye_width, self.config.eye_height);
        let (hw, hh) = ((w / 2).max(1), (h / 2).max(1));
        let band_rows = hh
            .div_ceil(usize::from(self.config.dense_bands.max(1)))
            .max(1);
        // The frame's one band goes where the tip needs it when that band is stale: the tip
        // then has a depth of this frame even on the first frame, and the other bands wait one
        // frame (see `dense_band`).
        if let Some(&(_, py)) = pixels.first() {
            let band = (py / 2) / band_rows;
            if !self.band_done && !self.band_fresh(band) {
                self.dense_band(left_rgb, right_rgb, band);
            }
        }
        let map = self.mem.disparity.get(..hw * hh)?;
        let fresh = |y: usize| self.band_fresh(y / band_rows);
        let depth_like = |x: usize, y: usize| -> Option<f32> {
            let v = *map.get(y * hw + x)?;
            (v != stereo::INVALID_DISPARITY).then_some(f32::from(v) / 16.0 * 2.0)
        };
        pixels.iter().find_map(|&(px, py)| {
            median_window(hw, hh, px / 2, py / 2, 2, depth_like).map(|d| (d, fresh(py / 2)))
        })
    }

    /// Runs the tip-disparity searches this cycle did not need (no instrument, or fewer
    /// sample points) at the image centre and discards them, so that every stereo cycle does
    /// the same [`TIP_SAMPLES`] + 1 searches whatever the content: the cycle's cost is its
    /// worst case every time, and a deadline met once is met always.
    fn pad_tip_work(&mut self, left_rgb: &Rgb8View<'_>, right_rgb: &Rgb8View<'_>) {
        let (w, h) = (self.config.eye_width, self.config.eye_height);
        // The same grey conversion a real search does.
        if self
            .gray_rows_for_search(left_rgb, right_rgb, h / 2, h / 2)
            .is_none()
        {
            return;
        }
        let (Ok(left), Ok(right)) = (
            Gray8View::packed(self.mem.gray_left, w, h),
            Gray8View::packed(self.mem.gray_right, w, h),
        ) else {
            return;
        };
        let (cx, cy) = ((w / 2) as u32, (h / 2) as u32);
        for _ in usize::from(self.tip_searches.get())..TIP_SAMPLES + 1 {
            let r = stereo::tip_disparity(&left, &right, cx, cy, &self.config.tip);
            core::hint::black_box(&r);
        }
    }

    /// Converts to grey the full-resolution rows a tip search at rows `y0..=y1` reads (its
    /// window and the census around it). Only the rows a cycle reads are converted: the
    /// others keep older frames' values and are never read.
    fn gray_rows_for_search(
        &mut self,
        left: &Rgb8View<'_>,
        right: &Rgb8View<'_>,
        y0: usize,
        y1: usize,
    ) -> Option<()> {
        let m = usize::from(self.config.tip.radius) + stereo::CENSUS_RY;
        self.gray_rows(left, right, y0.saturating_sub(m), y1.saturating_add(m + 1))
    }

    /// Converts rows `y0..y1` (clipped) of both views to grey.
    fn gray_rows(
        &mut self,
        left: &Rgb8View<'_>,
        right: &Rgb8View<'_>,
        y0: usize,
        y1: usize,
    ) -> Option<()> {
        let (w, h) = (self.config.eye_width, self.config.eye_height);
        left.to_gray_rows(
            &mut Gray8Mut::packed(self.mem.gray_left, w, h).ok()?,
            y0,
            y1,
        )
        .ok()?;
        let mut gray_right = Gray8Mut::packed(self.mem.gray_right, w, h).ok()?;
        match self.mem.rectify.as_mut() {
            // A calibrated rig: `right` is the raw view; its rows are rectified first.
            Some(r) => r
                .right_rows(right, y0, y1)
                .ok()?
                .to_gray_rows(&mut gray_right, y0, y1)
                .ok(),
            None => right.to_gray_rows(&mut gray_right, y0, y1).ok(),
        }
    }

    /// Whether dense band `band` is no older than a frame may be (never computed: not fresh).
    fn band_fresh(&self, band: usize) -> bool {
        let max_age = self.config.safety.max_frame_age_periods;
        self.band_frame
            .get(band)
            .is_some_and(|&b| b != 0 && self.frames.wrapping_sub(b) <= max_age)
    }

    /// The band computed longest ago (never computed counts as oldest; ties: the first), so
    /// that the bands not claimed by the tip take turns.
    fn stalest_band(&self) -> usize {
        let bands = usize::from(self.config.dense_bands.clamp(1, 16));
        let frames = self.frames;
        (0..bands)
            .max_by_key(|&k| {
                let b = self.band_frame.get(k).copied().unwrap_or(0);
                let age = if b == 0 {
                    u32::MAX
                } else {
                    frames.wrapping_sub(b)
                };
                (age, core::cmp::Reverse(k))
            })
            .unwrap_or(0)
    }

    /// Computes band `band` of the dense half-resolution map from this frame (its vertical
    /// paths start afresh at its top; only its rows are converted to grey and halved). One band
    /// a frame: the first call of a frame computes, later ones do nothing, so every cycle does
    /// the same bounded share of the work. Returns whether the band was computed.
    fn dense_band(&mut self, left: &Rgb8View<'_>, right: &Rgb8View<'_>, band: usize) -> bool {
        if self.band_done {
            return false;
        }
        self.band_done = true;
        let (w, h) = (self.config.eye_width, self.config.eye_height);
        let (hw, hh) = ((w / 2).max(1), (h / 2).max(1));
        let ok = (|| -> Option<()> {
            let bands = usize::from(self.config.dense_bands.max(1));
            let band_rows = hh.div_ceil(bands);
            let (y0, y1) = ((band * band_rows).min(hh), ((band + 1) * band_rows).min(hh));
            if y0 < y1 {
                let (fy0, fy1) = (2 * y0, 2 * y1);
                self.gray_rows(left, right, fy0, fy1)?;
                let full = fy0 * w..fy1 * w;
                let half = y0 * hw..y1 * hw;
                for (g, hbuf) in [
                    (&*self.mem.gray_left, &mut *self.mem.half_left),
                    (&*self.mem.gray_right, &mut *self.mem.half_right),
                ] {
                    let src = Gray8View::packed(g.get(full.clone())?, w, fy1 - fy0).ok()?;
                    let mut dst =
                        Gray8Mut::packed(hbuf.get_mut(half.clone())?, hw, y1 - y0).ok()?;
                    stereo::downsample2(&src, &mut dst).ok()?;
                }
                let rows = y0 * hw..y1 * hw;
                let hl =
                    Gray8View::packed(self.mem.half_left.get(rows.clone())?, hw, y1 - y0).ok()?;
                let hr =
                    Gray8View::packed(self.mem.half_right.get(rows.clone())?, hw, y1 - y0).ok()?;
                let out = self.mem.disparity.get_mut(rows)?;
                stereo::compute_disparity(
                    &hl,
                    &hr,
                    &self.config.dense,
                    out,
                    self.mem.stereo_scratch,
                )
                .ok()?;
                if let Some(b) = self.band_frame.get_mut(band) {
                    // This frame's count (never 0: "not yet").
                    *b = self.frames.max(1);
                }
            }
            Some(())
        })();
        ok.is_some()
    }

    fn handle_params(
        &mut self,
        replies: &mut heapless::Vec<ControllerMessage, MAX_CONSOLE_REPLIES>,
        events: &mut heapless::Vec<Event, MAX_EVENTS>,
        now: u64,
        timing: CycleTiming,
    ) {
        let requests = core::mem::take(&mut self.pending_requests);
        for cmd in &requests {
            let reply = match *cmd {
                ConsoleCommand::SetParam { param, value } => match self.set_param(param, value) {
                    Ok(()) => {
                        self.push_event(
                            events,
                            Event {
                                time_us: now,
                                code: EventCode::ParamChanged,
                                value: i32::from(param),
                            },
                        );
                        ControllerMessage::ParamValue { param, value }
                    }
                    Err(reason) => ControllerMessage::ParamRefused {
                        param,
                        value,
                        reason,
                    },
                },
                ConsoleCommand::GetParam { param } => match self.get_param(param) {
                    Some(value) => ControllerMessage::ParamValue { param, value },
                    None => ControllerMessage::ParamRefused {
                        param,
                        value: 0,
                        reason: RefuseReason::UnknownParam,
                    },
                },
                ConsoleCommand::StatusRequest => ControllerMessage::Status(StatusReport {
                    state: self.supervisor.state(),
                    faults: self.supervisor.faults(),
                    uptime_us: now,
                    frames: self.frames,
                    deadline_misses: timing.deadline_misses,
                }),
                _ => continue,
            };
            let _ = replies.push(reply);
        }
    }

    fn push_event(&mut self, events: &mut heapless::Vec<Event, MAX_EVENTS>, e: Event) {
        if events.push(e).is_err() {
            self.events_dropped = self.events_dropped.saturating_add(1);
        }
    }

    fn get_param(&self, id: u16) -> Option<i32> {
        let c = &self.config;
        Some(match Param::from_id(id)? {
            Param::DeadBandPx => c.control.dead_band_px as i32,
            Param::DeadBandDisp => (c.control.dead_band_disp * 16.0) as i32,
            Param::MinSpeed => c.control.min_speed.into(),
            Param::MaxSpeed => c.control.max_speed.into(),
            Param::Mode => match c.mode {
                ViewMode::Attractor => 0,
                ViewMode::Fixed(_) => 1,
                ViewMode::Teach => 2,
            },
            Param::ResumeFrames => c.safety.resume_frames as i32,
            Param::MaxMoveMs => (c.safety.max_move_us / 1000) as i32,
        })
    }

    fn set_param(&mut self, id: u16, value: i32) -> Result<(), RefuseReason> {
        let param = Param::from_id(id).ok_or(RefuseReason::UnknownParam)?;
        let disarmed = self.supervisor.state() == SupervisorState::Disarmed;
        let mut control = self.config.control;
        let mut safety = self.config.safety;
        match param {
            Param::DeadBandPx => control.dead_band_px = value as f32,
            Param::DeadBandDisp => control.dead_band_disp = value as f32 / 16.0,
            Param::MinSpeed => control.min_speed = value.clamp(0, 0xFFFF) as u16,
            // The speed cap is a safety limit: it changes only while disarmed, and the
            // supervisor enforces it whatever command selection asks for.
            Param::Mode | Param::ResumeFrames | Param::MaxMoveMs | Param::MaxSpeed if !disarmed => {
                return Err(RefuseReason::NotWhileArmed);
            }
            Param::Mode => {
                self.config.mode = match value {
                    0 => ViewMode::Attractor,
                    1 => ViewMode::Fixed(self.config.centre_target()),
                    2 => ViewMode::Teach,
                    _ => return Err(RefuseReason::OutOfRange),
                };
                return Ok(());
            }
            Param::MaxSpeed => {
                control.max_speed = value.clamp(0, 0xFFFF) as u16;
                safety.max_speed = control.max_speed;
            }
            Param::ResumeFrames => safety.resume_frames = value.max(0) as u32,
            Param::MaxMoveMs => safety.max_move_us = (value.max(0) as u64) * 1000,
        }
        if value < 0 || control.validate().is_err() || safety.validate().is_err() {
            return Err(RefuseReason::OutOfRange);
        }
        self.config.control = control;
        self.config.safety = safety;
        self.selector.set_config(control);
        if !self.supervisor.set_config(safety) && safety != *self.supervisor.config() {
            return Err(RefuseReason::NotWhileArmed);
        }
        Ok(())
    }

    /// One control cycle at controller time `now_us`.
    pub fn step(&mut self, now_us: u64, inputs: &Inputs<'_>) -> Outputs {
        // Controller events of this cycle; the supervisor's come first in the output.
        let mut events = heapless::Vec::<Event, MAX_EVENTS>::new();
        let mut replies = heapless::Vec::new();
        self.cycle = self.cycle.wrapping_add(1);
        self.note_time(now_us);
        self.hold_requests(inputs.console);

        // Sensor samples: convert the wire format to the activity estimator's.
        let mut posture = None;
        let mut sensor_invalid = false;
        if let Some((received_us, s)) = inputs.sensor {
            let mut angles = [0i32; JOINTS];
            for (a, v) in angles.iter_mut().zip(s.angles_cdeg) {
                *a = i32::from(v);
            }
            posture = Some(PostureSample::from_centidegrees(
                received_us,
                angles,
                s.valid_mask,
            ));
            if self.sensor_stale_reported {
                self.sensor_stale_reported = false;
                self.push_event(
                    &mut events,
                    Event {
                        time_us: now_us,
                        code: EventCode::SensorRestored,
                        value: 0,
                    },
                );
            }
            self.sensor_seen = true;
            sensor_invalid = s.valid_mask == 0;
        }
        if posture.is_some() {
            self.pending_sensor = posture;
        }

        // The frame: validate, check it is new, track, measure.
        let mut new_frame = false;
        let mut frame_rejected = false;
        let mut tip: Option<TipMeasure> = None;
        let mut measured_fresh = false;
        let mut tip_source = TipSource::None;
        let mut external_depth = false;
        let mut track_out = None;
        if let Some(f) = inputs.frame {
            let repeat = self.validate_frame(&f).map(|()| self.repeats(&f, now_us));
            match repeat {
                Err(_) => {
                    // Data that could not be validated: no tip this cycle (the supervisor
                    // holds) and the frame counts towards nothing.
                    frame_rejected = true;
                    self.reject_frame(&mut events, now_us, f.id);
                }
                Ok(Some(reason)) => {
                    // Not a new frame: the last measurement stands until the frame-age
                    // watchdog declares it stale. One event per run of repeats.
                    if !self.repeating {
                        self.repeating = true;
                        self.push_event(
                            &mut events,
                            Event {
                                time_us: now_us,
                                code: EventCode::FrameRepeated,
                                value: reason,
                            },
                        );
                    }
                }
                Ok(None) => {
                    // A calibrated rig's raw views are rectified before anything measures
                    // them. The sizes were checked when the controller was built and by
                    // `validate_frame`; a pair that still did not fit is rejected, never
                    // measured raw.
                    // The left view is rectified whole (the tracker reads all of it); the
                    // right stays raw here and its rows are rectified as the stereo stages
                    // ask for them (`gray_rows`): a cycle reads one band and the tip's rows.
                    let mut left_half = self.mem.rectify.as_mut().map(|r| r.take_left());
                    let rectified = match (left_half.as_mut(), f.views) {
                        (Some(r), FrameViews::Stereo { left, right }) => {
                            r.apply(&left).map(|left| Frame {
                                views: FrameViews::Stereo { left, right },
                                ..f
                            })
                        }
                        _ => Ok(f),
                    };
                    match rectified {
                        Err(_) => {
                            frame_rejected = true;
                            self.reject_frame(&mut events, now_us, f.id);
                        }
                        Ok(f) => {
                            self.repeating = false;
                            let left = match f.views {
                                FrameViews::Stereo { left, .. } => left,
                                FrameViews::LeftDepth { left, .. } => {
                                    external_depth = true;
                                    left
                                }
                            };
                            new_frame = true;
                            self.frames = self.frames.saturating_add(1);
                            self.band_done = false;
                            self.last_frame_us = Some(f.timestamp_us);
                            self.last_frame_id = Some(f.id);
                            if let Ok(t) = self.tracker.process(
                                &left,
                                self.config.pixel_aspect,
                                self.mem.track,
                            ) {
                                self.tip_searches.set(0);
                                (tip, measured_fresh, tip_source) = self.measure(&f, &t).map_or(
                                    (None, false, TipSource::None),
                                    |(m, fresh, source)| (Some(m), fresh, source),
                                );
                                if let FrameViews::Stereo { left, right } = f.views {
                                    self.pad_tip_work(&left, &right);
                                }
                                track_out = Some(t);
                            }
                            // The frame's dense band, unless the tip claimed it: the stalest one.
                            if let FrameViews::Stereo { left, right } = f.views {
                                let band = self.stalest_band();
                                self.dense_band(&left, &right, band);
                            }
                        }
                    }
                    if let (Some(r), Some(l)) = (self.mem.rectify.as_mut(), left_half) {
                        r.put_left(l);
                    }
                }
            }
        }
        if new_frame {
            self.last_track = track_out;
        }

        let frame_age_us = self.last_frame_us.map(|t| now_us.saturating_sub(t));
        let mut depth_gated = false;
        if new_frame || frame_rejected {
            let consistent = match (tip, self.last_tip) {
                (Some((id, p, _)), Some((pid, q, _))) => {
                    let dx = p[0] - q[0];
                    let dy = p[1] - q[1];
                    id == pid && libm::sqrtf(dx * dx + dy * dy) <= self.config.max_tip_jump_px
                }
                _ => false,
            };
            self.depth_fresh = false;
            if let Some((_, p, _)) = tip.as_mut() {
                if measured_fresh {
                    let (d, fresh) = self.filter_depth(p[2], consistent);
                    p[2] = d;
                    self.depth_fresh = fresh;
                    depth_gated = !fresh;
                } else if consistent && let Some(a) = self.depth_accepted {
                    // An old dense band: the accepted depth stands.
                    p[2] = a;
                }
            }
            self.last_tip = tip;
            self.last_consistent = consistent;
        } else {
            // No new frame this cycle: the last measurement stands until the frame-age
            // watchdog declares it stale.
            tip = self.last_tip;
            tip_source = TipSource::LastFrame;
        }
        let consistent = self.last_consistent;
        let tip_xyz = tip.map(|(_, p, _)| p);

        // Activity and the desired view.
        let view = ViewGeometry {
            width: self.config.eye_width as f32,
            height: self.config.eye_height as f32,
            max_disp: f32::from(self.config.tip.max_disp),
        };
        let obs = tip.map(|(_, p, conf)| TipObservation {
            x: p[0],
            y: p[1],
            d: p[2],
            confidence: conf,
        });
        let pending = self.pending_sensor.take();
        let activity = self
            .activity
            .update(now_us, pending.as_ref(), obs.as_ref(), view);
        let stale = activity.flags.contains(ActivityFlags::SENSOR_STALE);
        if stale && !self.sensor_stale_reported {
            self.sensor_stale_reported = true;
            self.push_event(
                &mut events,
                Event {
                    time_us: now_us,
                    code: EventCode::SensorStale,
                    value: -1,
                },
            );
        }
        let desired = match self.config.mode {
            ViewMode::Fixed(t) => t,
            ViewMode::Attractor if new_frame => {
                // The frame interval in seconds (0 on the first frame).
                let dt_s = self
                    .last_view_us
                    .map_or(0.0, |t| now_us.saturating_sub(t) as f32 * 1e-6);
                self.last_view_us = Some(now_us);
                self.habituation
                    .observe(&self.potential, tip_xyz, activity.activity, dt_s);
                let drive = self.habituation.explorer_activity(activity.activity, dt_s);
                self.explorer.step_scaled(
                    &self.potential,
                    &self.habituation.scales(),
                    drive,
                    &mut self.rng,
                )
            }
            ViewMode::Attractor => self.explorer.state(),
            ViewMode::Teach => {
                let armed = matches!(
                    self.supervisor.state(),
                    SupervisorState::ArmedIdle
                        | SupervisorState::Tracking
                        | SupervisorState::Holding
                );
                if !armed {
                    self.taught = None;
                } else if self.taught.is_none()
                    && new_frame
                    && consistent
                    && self.depth_fresh
                    && let Some(p) = tip_xyz
                {
                    self.taught = Some(p);
                }
                // Until a view is taught the tip is where it should be: no motion.
                self.taught
                    .or(tip_xyz)
                    .unwrap_or_else(|| self.explorer.state())
            }
        };

        // Command selection, then the supervisor.
        let error = tip_xyz.map(|p| match p {
            // No trusted depth this frame: no motion in depth from it.
            [x, y, _] if !self.depth_fresh => ViewError::between([x, y, desired[2]], desired),
            p => ViewError::between(p, desired),
        });
        let request = match error {
            Some(e) => self.selector.decide(now_us, e),
            None => {
                self.selector.halt(now_us);
                Decision::Stop
            }
        };
        let reason = match error {
            Some(_) => self.selector.reason(),
            None => SelectReason::NoTip,
        };
        let sup = self.supervisor.step(&SupervisorInputs {
            poll: PollInputs {
                now_us,
                console: inputs.console,
                robot: inputs.robot,
                horizon_us: inputs.horizon_us,
            },
            frame_age_us,
            new_frame: new_frame || frame_rejected,
            tip_valid: tip.is_some(),
            tip_consistent: consistent,
            request,
        });
        if sup.halted || !sup.robot.command().is_motion() {
            self.selector.halt(now_us);
        }
        // Safety events first; then this cycle's own, then the answers' parameter events.
        let mut all_events = sup.events;
        for e in events.iter() {
            if all_events.push(*e).is_err() {
                self.events_dropped = self.events_dropped.saturating_add(1);
            }
        }
        let mut events = all_events;
        self.handle_params(&mut replies, &mut events, now_us, inputs.timing);

        let mut flags = TelemetryFlags::DESIRED_VALID;
        flags.set(TelemetryFlags::TIP_VALID, tip.is_some());
        flags.set(
            TelemetryFlags::SENSOR_MISSING,
            activity.flags.contains(ActivityFlags::SENSOR_MISSING) || !self.sensor_seen,
        );
        flags.set(TelemetryFlags::SENSOR_STALE, stale);
        flags.set(
            TelemetryFlags::SENSOR_INVALID,
            sensor_invalid || activity.flags.contains(ActivityFlags::SENSOR_INVALID),
        );
        flags.set(TelemetryFlags::ROBOT_STALE, sup.robot_stale);
        flags.set(TelemetryFlags::FRAME_STALE, sup.frame_stale);
        flags.set(TelemetryFlags::LIMIT_REACHED, sup.limit_reached);
        flags.set(TelemetryFlags::EXTERNAL_DEPTH, external_depth);
        flags.set(
            TelemetryFlags::BASELINE,
            !matches!(self.config.mode, ViewMode::Attractor),
        );
        let capacity = self.last_track.is_some_and(|t| {
            let c = t.conditions;
            c.labels_exhausted || c.runs_exhausted
        });
        flags.set(TelemetryFlags::TRACK_CAPACITY, capacity);
        self.last_flags = flags;

        let fixed = |v: f32| (v * POSITION_SCALE as f32) as i32;
        let sent = sup.robot.command();
        let (command, speed) = match sent {
            Command::Move { speed, .. } => (Some(sent.msg_type()), speed),
            c => (Some(c.msg_type()), 0),
        };
        let telemetry = Telemetry {
            cycle: self.cycle,
            time_us: now_us,
            state: sup.state,
            command,
            speed,
            flags,
            tip: tip_xyz.map_or([0; 3], |p| p.map(fixed)),
            desired: desired.map(fixed),
            activity: (activity.activity.clamp(0.0, 1.0) * f32::from(ACTIVITY_SCALE)) as u16,
            instruments: self.last_track.map_or(0, |t| t.n_instruments),
            cycle_us: inputs.timing.cycle_us,
            deadline_misses: inputs.timing.deadline_misses,
            frames_dropped: self
                .frames_rejected
                .saturating_add(inputs.timing.frames_dropped),
        };
        let mut tip_flags = TipFlags::empty();
        tip_flags.set(TipFlags::NEW_FRAME, new_frame);
        tip_flags.set(TipFlags::CONSISTENT, consistent);
        tip_flags.set(TipFlags::DEPTH_FRESH, self.depth_fresh);
        tip_flags.set(TipFlags::DEPTH_GATED, depth_gated);
        tip_flags.set(TipFlags::FRAME_UNUSED, inputs.frame.is_some() && !new_frame);
        let score = |v: f32| (v.clamp(0.0, 1.0) * f32::from(SCORE_SCALE) + 0.5) as u8;
        // Saturated, and 0 for a NaN (`as` maps it so).
        let error_fixed = |v: f32| (v * POSITION_SCALE as f32) as i16;
        let decision = DecisionRecord {
            cycle: self.cycle,
            time_us: now_us,
            state: sup.state,
            tip: telemetry.tip,
            tip_source: if tip.is_some() {
                tip_source
            } else {
                TipSource::None
            },
            tip_flags,
            desired: telemetry.desired,
            well: match self.config.mode {
                ViewMode::Attractor => self
                    .potential
                    .strongest_well(desired)
                    .map_or(NO_WELL, |(i, _)| i as u8),
                _ => NO_WELL,
            },
            activity: telemetry.activity,
            factors: [
                score(activity.posture_score),
                score(activity.depth_score),
                score(activity.tracking_score),
            ],
            activity_flags: (activity.flags.0 & 0xFF) as u8,
            error: error.map_or([0; 3], |e| [e.dx, e.dy, e.dz].map(error_fixed)),
            choice: match request {
                Decision::Move { direction, speed } => {
                    Some(Command::Move { direction, speed }.msg_type())
                }
                Decision::Stop => None,
            },
            reason,
            verdict: sup.verdict,
            faults: self.supervisor.faults(),
            command: sent.msg_type(),
            speed,
        };
        Outputs {
            robot: sup.robot,
            telemetry,
            events,
            console_replies: replies,
            tip: tip_xyz,
            desired,
            activity,
            track: if new_frame { track_out } else { None },
            decision,
        }
    }
}

/// A 64-bit hash of [`HASHED_ROWS`] evenly spaced rows of each view (bounded work: a few
/// rows, whatever the frame size). Two camera images never agree on all of them: sensor
/// noise alone changes them.
fn frame_hash(f: &Frame<'_>) -> u64 {
    // FNV-1a over 8-byte words: cheap, and enough to tell two images apart.
    const PRIME: u64 = 0x0000_0100_0000_01b3;
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut mix = |bytes: &[u8]| {
        let mut words = bytes.chunks_exact(8);
        for w in &mut words {
            let mut a = [0u8; 8];
            a.copy_from_slice(w);
            h = (h ^ u64::from_le_bytes(a)).wrapping_mul(PRIME);
        }
        for &b in words.remainder() {
            h = (h ^ u64::from(b)).wrapping_mul(PRIME);
        }
    };
    let rows = |v: &Rgb8View<'_>, mix: &mut dyn FnMut(&[u8])| {
        let n = v.height();
        for k in 0..HASHED_ROWS {
            if let Some(r) = v.row((2 * k + 1) * n / (2 * HASHED_ROWS)) {
                mix(r);
            }
        }
    };
    match f.views {
        FrameViews::Stereo { left, right } => {
            rows(&left, &mut mix);
            rows(&right, &mut mix);
        }
        FrameViews::LeftDepth { left, depth } => {
            rows(&left, &mut mix);
            let n = depth.height.max(1);
            for k in 0..HASHED_ROWS {
                let y = (2 * k + 1) * n / (2 * HASHED_ROWS);
                if let Some(r) = depth.data.get(y * depth.width..(y + 1) * depth.width) {
                    for v in r {
                        mix(&v.to_le_bytes());
                    }
                }
            }
        }
    }
    h
}

/// Median of the valid values in a `(2r+1)^2` window (bounded: at most 81 values).
fn median_window(
    w: usize,
    h: usize,
    cx: usize,
    cy: usize,
    r: usize,
    value: impl Fn(usize, usize) -> Option<f32>,
) -> Option<f32> {
    let mut vals = [0f32; 81];
    let mut n = 0;
    let r = r.min(4);
    for y in cy.saturating_sub(r)..=(cy + r).min(h.saturating_sub(1)) {
        for x in cx.saturating_sub(r)..=(cx + r).min(w.saturating_sub(1)) {
            if let Some(v) = value(x, y)
                && n < vals.len()
            {
                vals[n] = v;
                n += 1;
            }
        }
    }
    if n == 0 {
        return None;
    }
    let vals = &mut vals[..n];
    vals.sort_unstable_by(f32::total_cmp);
    Some(vals[n / 2])
}

fn median_depth(depth: &DepthView<'_>, x: usize, y: usize, r: usize) -> Option<f32> {
    median_window(depth.width, depth.height, x, y, r, |x, y| {
        let v = *depth.data.get(y * depth.width + x)?;
        (v != autoscope_protocol::stream::DEPTH_INVALID).then_some(f32::from(v) / 16.0)
    })
}
