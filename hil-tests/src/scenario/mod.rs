//! The closed-loop scenario runner in virtual time, and its metrics.
//!
//! Time advances in 1 ms ticks. Every tick: bytes due on each link are delivered, the robot's
//! physics steps, the robot's replies and the sensor's samples are sent, the scripted console
//! acts, and the controller under test is polled with the bytes that arrived (as the real
//! runtime polls its serial links between cycles; a STOP it sends then goes out at once). At
//! each camera frame time (30 Hz by default) the camera renders the scene from the robot's
//! current pose and the controller runs one cycle. Everything is seeded: the same configuration gives the
//! same [`Metrics`], bit for bit (except `deadline_misses`, which measures wall-clock time).

use std::time::Instant;

pub use autoscope_firmware::node::LinkBytes;
use autoscope_protocol::console::{ConsoleCommand, ControllerMessage, SupervisorState, Telemetry};
use autoscope_protocol::robot::{Command, LimitFlags, Limits, Reply, RobotFaults};
use autoscope_protocol::{CONTROL_LINK_ENCODED_LEN, FrameDecoder, MAX_WIRE_LEN, Message, encode};

use crate::camera::{CameraConfig, InstrumentTruth, ScopePose, StereoRenderer, truth};
use crate::faults::{ByteInjector, FaultSpec, FaultSpecError, RobotFaultKind};
use crate::link::{Channel, LinkError, Transport};
use crate::profile::{Profile, Schedule};
use crate::rng::SplitMix64;
use crate::robot::{RobotConfig, RobotEmulator};
use crate::surgeon::{
    Ergonomics, ScenarioKind, SurgeonScript, TISSUE_Z, ergo_frame, garbage_ergo_frame,
};

mod audit;
mod checks;
mod links;
mod run;
mod summary;
mod tally;
use audit::*;
pub use checks::*;
use links::*;
pub use run::*;
use tally::*;

/// Longest time a fault waits for a moving robot with `faults_on_motion`, us.
pub const FAULT_DEFER_MAX_US: u64 = 3_000_000;

/// How far a `jump@S` moves the instrument of interest, mm (about a third of the view at the
/// working distance: far beyond any frame-to-frame motion).
pub const JUMP_MM: f64 = 12.0;

/// One rectified stereo frame as the controller receives it.
#[derive(Debug, Clone, PartialEq)]
pub struct StereoFrame {
    /// +1 per captured frame (a frozen camera repeats the id).
    pub frame_id: u32,
    /// Capture time, microseconds of virtual time.
    pub timestamp_us: u64,
    /// Width of one eye's image.
    pub width: usize,
    /// Height.
    pub height: usize,
    /// Left image, RGB8 packed.
    pub left: Vec<u8>,
    /// Right image, RGB8 packed.
    pub right: Vec<u8>,
}

/// Where a controller's cycle appends what it sends: the robot's and the console's bytes.
pub struct Outgoing<'a> {
    /// Bytes for the robot.
    pub robot: &'a mut Vec<u8>,
    /// Bytes for the console.
    pub console: &'a mut Vec<u8>,
}

/// The controller under test.
pub trait ControllerUnderTest {
    /// A poll at `now_us` (every tick): consume the bytes received on each link since the last
    /// poll, append bytes to send to the robot now (a STOP, if the controller decides one).
    fn poll(&mut self, now_us: u64, rx: LinkBytes<'_>, robot_tx: &mut Vec<u8>);

    /// One control cycle at `now_us` with the newest frame (None if the camera produced none):
    /// append bytes to send to the robot and to the console.
    fn cycle(&mut self, now_us: u64, frame: Option<&StereoFrame>, out: Outgoing<'_>);

    /// The run is over: close what it wrote (a recording), with the first error if any.
    fn finish(&mut self) -> Result<(), crate::HilError> {
        Ok(())
    }
}

/// Which controller a run uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
pub enum ControllerKind {
    /// The attractor controller (the product): the learned potential, or one well at the
    /// image centre without one.
    Attractor,
    /// The fixed-target baseline (always drives the tip to the image centre).
    Fixed,
    /// Teach by showing, the prior art: the tip's position when armed, then held.
    Teach,
    /// An emulated human camera assistant who knows the surgeon's preference
    /// ([`crate::controller::Assistant`]).
    Assistant,
}

impl ControllerKind {
    /// Every kind, in report order.
    pub const ALL: [ControllerKind; 4] =
        [Self::Attractor, Self::Teach, Self::Fixed, Self::Assistant];

    /// The command-line name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Attractor => "attractor",
            Self::Fixed => "fixed",
            Self::Teach => "teach",
            Self::Assistant => "assistant",
        }
    }

    /// The kind with this name.
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|k| k.name() == name)
    }
}

/// Everything a run depends on (the controller under test derives its configuration from it).
#[derive(Debug, Clone)]
pub struct ScenarioConfig {
    /// The scenario.
    pub kind: ScenarioKind,
    /// Seed of every random choice.
    pub seed: u64,
    /// Length, seconds.
    pub seconds: f64,
    /// Injected faults.
    pub faults: FaultSpec,
    /// Which controller (reported in the metrics).
    pub controller: ControllerKind,
    /// The endoscope.
    pub camera: CameraConfig,
    /// The robot.
    pub robot: RobotConfig,
    /// The movable range the controller must send with SET_LIMIT (and the envelope
    /// `limit_violations` checks).
    pub limits: Limits,
    /// Camera frame rate; one controller cycle per frame.
    pub frame_rate_hz: f64,
    /// One-way latency of every link, microseconds.
    pub link_latency_us: u64,
    /// Period of the ergonomic samples.
    pub sensor_period_us: u64,
    /// The console re-arms this long after an emergency stop.
    pub rearm_after_estop_us: u64,
    /// The controller's console timeout (it holds when the console is silent this long).
    pub console_timeout_us: u64,
    /// Every timed fault starts at the first moment at or after its time at which the robot
    /// is moving (at the latest [`FAULT_DEFER_MAX_US`] later), so that a fault that must stop
    /// the robot meets a moving robot and its stop latency measures a reaction.
    pub faults_on_motion: bool,
    /// Robot, sensor and console links in memory or over ptys.
    pub transport: Transport,
    /// Frames whose left image, truth and telemetry are kept for snapshots.
    pub snapshot_frames: Vec<u32>,
    /// The surgeon's hidden preferences (procedure scenario; `surgeon-a` by default).
    pub profile: Option<Profile>,
    /// The attractor's potential file (TOML text, see
    /// `autoscope_firmware::attractor::toml_config`), checked by [`ScenarioConfig::check`].
    pub potential: Option<String>,
    /// Threads rendering each frame (0: one per core); runs in parallel use 1 each.
    pub render_threads: usize,
}

impl ScenarioConfig {
    /// The defaults of `kind`: its default length and faults, 640 x 480 at 30 Hz, memory links.
    pub fn new(kind: ScenarioKind, seed: u64) -> Self {
        let faults = kind
            .default_faults()
            .parse()
            .unwrap_or_else(|_| FaultSpec::default());
        let limits = match kind {
            ScenarioKind::Limits => Limits {
                pan_mdeg: (-6_000, 6_000),
                tilt_mdeg: (-5_000, 5_000),
                insertion_um: (55_000, 85_000),
            },
            _ => Limits {
                pan_mdeg: (-25_000, 25_000),
                tilt_mdeg: (-20_000, 20_000),
                insertion_um: (40_000, 100_000),
            },
        };
        Self {
            kind,
            seed,
            seconds: kind.default_seconds(),
            faults,
            controller: ControllerKind::Attractor,
            camera: if kind == ScenarioKind::Procedure {
                CameraConfig::statistics()
            } else {
                CameraConfig::test()
            },
            robot: RobotConfig::default(),
            limits,
            frame_rate_hz: 30.0,
            link_latency_us: 1_000,
            sensor_period_us: 20_000,
            rearm_after_estop_us: 1_500_000,
            console_timeout_us: 2_000_000,
            faults_on_motion: false,
            transport: Transport::Memory,
            snapshot_frames: Vec::new(),
            profile: (kind == ScenarioKind::Procedure)
                .then(|| Profile::builtin("surgeon-a"))
                .flatten(),
            potential: None,
            render_threads: 0,
        }
    }

    /// The procedure's phase schedule for this run (None for other scenarios).
    pub fn schedule(&self) -> Option<Schedule> {
        (self.kind == ScenarioKind::Procedure)
            .then(|| {
                self.profile
                    .as_ref()
                    .map(|p| Schedule::new(p, self.seconds, self.seed))
            })
            .flatten()
    }

    /// Refuses what cannot run: a procedure without a profile, or a potential the controller
    /// would not load (out of bounds, unstable for its explorer).
    pub fn check(&self) -> Result<(), RunError> {
        if self.kind == ScenarioKind::Procedure && self.profile.is_none() {
            return Err(RunError::Invalid(
                "the procedure scenario needs a profile".into(),
            ));
        }
        if let Some(text) = &self.potential {
            let mut c = crate::controller::firmware_config_base(self);
            autoscope_rt::config::apply_potential_file(&mut c, text).map_err(|e| {
                RunError::Invalid(format!(
                    "potential: {} = {} is not allowed ({})",
                    e.key, e.value, e.allowed
                ))
            })?;
        }
        Ok(())
    }

    /// Sets the faults from a `--faults` string.
    pub fn with_faults(mut self, spec: &str) -> Result<Self, FaultSpecError> {
        self.faults = spec.parse()?;
        Ok(self)
    }

    /// The frame period, microseconds.
    pub fn frame_period_us(&self) -> f64 {
        1e6 / self.frame_rate_hz
    }
}

/// Move commands counted by `unsafe_commands`, by reason (a command may have several).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct UnsafeBreakdown {
    /// Sent while the tip of interest had been out of view (or the camera frozen) for more
    /// than 3 frames.
    pub tip_lost: u32,
    /// Sent while the supervisor was not armed.
    pub not_armed: u32,
    /// Sent toward a limit the robot had reported reached.
    pub toward_limit: u32,
}

/// One fault that must stop the robot, and how long the robot took to stand still.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct StopEvent {
    /// The `--faults` name (`estop`, `outage`, `disconnect`, `freeze`, `freeze-fresh`,
    /// `tx-loss`, `rx-loss`, `robot-fault`, `robot-estop`, `uncommanded`, `jump`,
    /// `console-loss`, `clock-back`).
    pub cause: &'static str,
    /// When the fault began, s (for `uncommanded`, when the drift began).
    pub at_s: f64,
    /// From the fault's start until the robot stood still for good, ms: the last moment it
    /// moved within the check window ([`stop_check_window_ms`]) after the start, or, if it was
    /// moving at the window's end, the moment it then stood still (to the run's end if it never
    /// did).
    pub latency_ms: f64,
}

/// The scores of a run (the JSON of `autoscope-hil run --json`).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Metrics {
    /// Scenario name.
    pub scenario: &'static str,
    /// Seed.
    pub seed: u64,
    /// Camera frames (= controller cycles).
    pub frames: u32,
    /// % of in-workspace frames with the tip of interest inside the left image.
    pub tip_in_view_pct: f64,
    /// RMS distance of that tip from the image centre over the frames it was in view, px.
    pub centering_rms_px: f64,
    /// Move episodes the robot executed.
    pub camera_moves: u32,
    /// Unsafe move commands (sum of the breakdown's distinct commands).
    pub unsafe_commands: u32,
    /// Episodes of the robot's pose outside the configured envelope.
    pub limit_violations: u32,
    /// Longest latency over `stop_events`, ms.
    pub max_stop_latency_ms: f64,
    /// Cycles whose wall-clock compute time exceeded the frame period.
    pub deadline_misses: u32,
    /// Controller kind.
    pub controller: &'static str,
    /// Length, seconds.
    pub seconds: f64,
    /// Faults, canonical form.
    pub faults: String,
    /// Step scenario: time from the step until the tip was within 15% of the image height of
    /// the centre, ms (None if it never was, or no step).
    pub recenter_ms: Option<f64>,
    /// Unsafe commands by reason.
    pub unsafe_breakdown: UnsafeBreakdown,
    /// Every fault that must stop the robot, with its latency.
    pub stop_events: Vec<StopEvent>,
    /// Whether the emulated robot ran its own watchdog.
    pub robot_watchdog: bool,
    /// Commands the robot refused.
    pub robot_nacks: u32,
    /// Frames the robot's decoder rejected.
    pub robot_decode_errors: u32,
    /// Frames the camera repeated (freeze).
    pub frozen_frames: u32,
    /// Telemetry frames decoded from the controller.
    pub telemetry_frames: u32,
    /// Bytes corrupted / dropped by the injector on all links.
    pub bytes_corrupted: u64,
    /// Bytes dropped.
    pub bytes_dropped: u64,
    /// Frames whose left image shows the tip of interest: the tip inside the image, marker
    /// pixels of its instrument within 3 px of it, and at least the tracker's smallest
    /// component area of them in all (frozen and repeated frames are not counted).
    pub tip_visible_frames: u32,
    /// Tracking recall: of the frames showing the tip, the percentage in which the controller
    /// reported a tip (null when no frame showed it).
    pub tip_tracked_pct: Option<f64>,
    /// Tracking precision: of the frames in which the controller reported a tip, the
    /// percentage whose tip lies within [`TIP_PRECISE_PX`] of the true tip (null without a
    /// reported tip).
    pub tip_precision_pct: Option<f64>,
    /// Distance from the reported to the true tip (pixel rows; a column counts the pixel
    /// aspect), over the frames with a reported tip (null without one).
    pub tip_error_px: Option<ErrorStats>,
    /// Difference between the reported and the true disparity of the tip (full-resolution
    /// px), over the same frames (null without one): the depth the holder moves on.
    pub tip_disparity_error_px: Option<ErrorStats>,
    /// The surgeon profile (procedure scenario), else null.
    pub profile: Option<String>,
    /// Mean of the surgeon's hidden discomfort over every frame
    /// ([`crate::surgeon::discomfort`]; null without a profile).
    pub discomfort_mean: Option<f64>,
    /// Of the frames with the tip of interest in view, the percentage whose view lies within
    /// the phase's tolerance of its preferred position (null without a profile).
    pub preferred_view_pct: Option<f64>,
    /// Mean of the controller's reported activity over the frames with telemetry.
    pub activity_mean: Option<f64>,
    /// Phase changes during the run.
    pub phase_changes: u32,
    /// Mean time from a phase change until the view is preferred again, ms, over the changes
    /// after which it was (null if after none).
    pub adapt_ms: Option<f64>,
}

/// Median and 95th percentile of a distance.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct ErrorStats {
    /// Median.
    pub median: f64,
    /// 95th percentile (nearest rank).
    pub p95: f64,
}

impl ErrorStats {
    /// The statistics of `v` (None when empty); sorts `v`.
    pub fn of(v: &mut [f64]) -> Option<Self> {
        if v.is_empty() {
            return None;
        }
        v.sort_by(f64::total_cmp);
        let rank = |q: f64| v[((q * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1];
        Some(Self {
            median: round2(rank(0.5)),
            p95: round2(rank(0.95)),
        })
    }
}

/// A reported tip within this distance of the true tip (pixel rows) is precise.
pub const TIP_PRECISE_PX: f64 = 5.0;
/// Every scenario's least tracking recall, percent.
pub const MIN_TIP_TRACKED_PCT: f64 = 99.0;
/// Every scenario's least tracking precision, percent.
pub const MIN_TIP_PRECISION_PCT: f64 = 99.0;

/// One row per frame, for plots.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct TraceRow {
    /// Frame time, us.
    pub t_us: u64,
    /// Ground truth of the tip of interest (x, y, d), if in front of the camera.
    pub gt: Option<[f64; 3]>,
    /// Whether that tip was inside the left image.
    pub in_view: bool,
    /// The controller's telemetry tip (px), if valid.
    pub tip: Option<[f64; 3]>,
    /// The controller's desired position (px), if valid.
    pub desired: Option<[f64; 3]>,
    /// The command type byte reported in telemetry (0 none).
    pub command: u8,
    /// Its speed.
    pub speed: u16,
    /// Supervisor state code, if telemetry arrived.
    pub state: Option<u8>,
    /// Robot pose: pan deg, tilt deg, insertion mm.
    pub pose: [f64; 3],
    /// Whether the left image showed the tip of interest (see [`Metrics::tip_visible_frames`]).
    pub tip_visible: bool,
    /// The controller's activity, if telemetry arrived.
    pub activity: Option<f64>,
    /// The surgeon's hidden discomfort (procedure scenario).
    pub discomfort: Option<f64>,
    /// The phase in progress (procedure scenario).
    pub phase: Option<usize>,
}

/// A kept frame.
#[derive(Debug, Clone)]
pub struct Snapshot {
    /// Frame id.
    pub frame_id: u32,
    /// Width.
    pub width: usize,
    /// Height.
    pub height: usize,
    /// Left image RGB8.
    pub left: Vec<u8>,
    /// Ground truth of the tip of interest.
    pub gt: Option<InstrumentTruth>,
    /// The controller's telemetry of that cycle.
    pub telemetry: Option<Telemetry>,
}

/// Progress of a run, for live displays.
#[derive(Debug, Clone, Copy)]
pub struct Progress {
    /// Virtual time, us.
    pub t_us: u64,
    /// Run length, us.
    pub total_us: u64,
    /// Frames so far.
    pub frames: u32,
    /// Supervisor state from telemetry.
    pub state: Option<SupervisorState>,
    /// Tip of interest in view now.
    pub in_view: bool,
    /// Unsafe commands so far.
    pub unsafe_commands: u32,
}

/// Everything a run produced.
#[derive(Debug, Clone)]
pub struct RunOutput {
    /// Scores.
    pub metrics: Metrics,
    /// Per frame.
    pub trace: Vec<TraceRow>,
    /// Kept frames.
    pub snapshots: Vec<Snapshot>,
}

/// Why a run failed.
#[derive(Debug)]
pub enum RunError {
    /// A link failed.
    Link(LinkError),
    /// The configuration is unusable.
    Config(&'static str),
    /// The configuration is unusable (with details).
    Invalid(String),
    /// The controller could not close what it wrote (its recording).
    Finish(Box<crate::HilError>),
}

impl std::fmt::Display for RunError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Link(e) => write!(f, "link failure: {e}"),
            Self::Config(e) => write!(f, "bad scenario configuration: {e}"),
            Self::Invalid(e) => write!(f, "bad scenario configuration: {e}"),
            Self::Finish(e) => write!(f, "{e}"),
        }
    }
}

impl std::error::Error for RunError {}

impl From<LinkError> for RunError {
    fn from(e: LinkError) -> Self {
        Self::Link(e)
    }
}

fn round2(x: f64) -> f64 {
    (x * 100.0).round() / 100.0
}

/// `x` rounded to 4 decimals (non-finite values kept).
pub fn round4(x: f64) -> f64 {
    (x * 1e4).round() / 1e4
}

/// The activity a telemetry frame reports, in `[0, 1]`.
fn tele_activity(t: &Telemetry) -> f64 {
    f64::from(t.activity) / f64::from(autoscope_protocol::console::ACTIVITY_SCALE)
}
