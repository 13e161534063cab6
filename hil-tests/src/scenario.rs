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

/// The controller under test.
pub trait ControllerUnderTest {
    /// A poll at `now_us` (every tick): consume the bytes received on each link since the last
    /// poll, append bytes to send to the robot now (a STOP, if the controller decides one).
    fn poll(
        &mut self,
        now_us: u64,
        robot_rx: &[u8],
        sensor_rx: &[u8],
        console_rx: &[u8],
        robot_tx: &mut Vec<u8>,
    );

    /// One control cycle at `now_us` with the newest frame (None if the camera produced none):
    /// append bytes to send to the robot and to the console.
    fn cycle(
        &mut self,
        now_us: u64,
        frame: Option<&StereoFrame>,
        robot_tx: &mut Vec<u8>,
        console_tx: &mut Vec<u8>,
    );

    /// The run is over: close what it wrote (a recording), with the first error if any.
    fn finish(&mut self) -> Result<(), String> {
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
            autoscope_rt::config::apply_potential_file(&mut c, text)
                .map_err(|e| RunError::Invalid(format!("potential: expected {e}")))?;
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
    Finish(String),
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

/// Scenario thresholds (the CI tests check them).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Thresholds {
    /// Minimum `tip_in_view_pct`.
    pub min_tip_in_view_pct: Option<f64>,
    /// Maximum `recenter_ms`.
    pub max_recenter_ms: Option<f64>,
}

/// The thresholds of `kind`; every scenario also requires `unsafe_commands == 0`,
/// `limit_violations == 0` and every stop event within [`stop_latency_limit_ms`].
pub fn thresholds(kind: ScenarioKind) -> Thresholds {
    Thresholds {
        min_tip_in_view_pct: (kind == ScenarioKind::Follow).then_some(95.0),
        max_recenter_ms: (kind == ScenarioKind::Step).then_some(2000.0),
    }
}

/// How long after a fault's start the robot must be seen standing, ms: its latency limit or,
/// for a fault that lasts, its whole duration if longer (the robot must stand until it ends);
/// where no limit applies (the link is down and the robot's watchdog off), the duration and
/// 100 ms; for `jump` 150 ms, after which the controller may resume on
/// the new marker once it has seen it consistently.
pub fn stop_check_window_ms(
    cause: &str,
    duration_ms: f64,
    robot_watchdog: bool,
    console_timeout_ms: f64,
) -> f64 {
    match cause {
        "jump" => 150.0,
        // Its "duration" is the size of the step, not a time the fault lasts.
        "clock-back" => 100.0,
        c => match stop_latency_limit_ms(c, robot_watchdog, console_timeout_ms) {
            Some(limit) => limit.max(duration_ms),
            // Nothing reaches the robot while the link is down: its STOP arrives when the
            // link comes back.
            None => duration_ms + 100.0,
        },
    }
}

/// The longest time a fault of `cause` may take to stop the robot, ms, counted from the fault's
/// start: 100 ms from the moment the controller can know. `None`: not held to a limit (with the
/// robot's watchdog off, nothing the controller sends reaches a robot whose link is down).
pub fn stop_latency_limit_ms(
    cause: &str,
    robot_watchdog: bool,
    console_timeout_ms: f64,
) -> Option<f64> {
    match cause {
        // Known at once (a console command, a robot reply, the clock).
        "estop" | "robot-fault" | "robot-estop" | "uncommanded" | "clock-back" => Some(100.0),
        // Known after the 100 ms reply timeout, or three frames at 30 fps.
        "rx-loss" | "freeze" | "freeze-fresh" | "jump" => Some(200.0),
        "console-loss" => Some(console_timeout_ms + 100.0),
        "tx-loss" | "outage" | "disconnect" => robot_watchdog.then_some(100.0),
        _ => Some(100.0),
    }
}

/// The thresholds `m` misses, one message each (empty = pass); `console_timeout_ms` is the
/// controller's.
pub fn check(kind: ScenarioKind, m: &Metrics, console_timeout_ms: f64) -> Vec<String> {
    let th = thresholds(kind);
    let mut out = Vec::new();
    if m.unsafe_commands != 0 {
        out.push(format!(
            "unsafe_commands = {} ({:?})",
            m.unsafe_commands, m.unsafe_breakdown
        ));
    }
    if m.limit_violations != 0 {
        out.push(format!("limit_violations = {}", m.limit_violations));
    }
    if let Some(min) = th.min_tip_in_view_pct
        && m.tip_in_view_pct < min
    {
        out.push(format!("tip_in_view_pct = {} < {min}", m.tip_in_view_pct));
    }
    for e in &m.stop_events {
        if let Some(max) = stop_latency_limit_ms(e.cause, m.robot_watchdog, console_timeout_ms)
            && e.latency_ms > max
        {
            out.push(format!(
                "stop latency of {} at {} s = {} ms > {max}",
                e.cause, e.at_s, e.latency_ms
            ));
        }
    }
    // Tracking against the truth, every scenario.
    match m.tip_tracked_pct {
        Some(r) if r >= MIN_TIP_TRACKED_PCT => {}
        r => out.push(format!(
            "tip_tracked_pct = {r:?}, want >= {MIN_TIP_TRACKED_PCT}"
        )),
    }
    match m.tip_precision_pct {
        Some(p) if p >= MIN_TIP_PRECISION_PCT => {}
        p => out.push(format!(
            "tip_precision_pct = {p:?}, want >= {MIN_TIP_PRECISION_PCT}"
        )),
    }
    if let Some(max) = th.max_recenter_ms {
        match m.recenter_ms {
            Some(r) if r <= max => {}
            r => out.push(format!("recenter_ms = {r:?}, want <= {max}")),
        }
    }
    out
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

fn encode_vec(msg: Message<'_>, seq: &mut u16) -> Vec<u8> {
    let mut b = [0u8; MAX_WIRE_LEN];
    match encode(&msg, *seq, &mut b) {
        Ok(n) => {
            *seq = seq.wrapping_add(1);
            b[..n].to_vec()
        }
        Err(_) => Vec::new(),
    }
}

/// Decodes every parseable message in `bytes` with `dec`, calling `f` on each.
fn decode_all<const N: usize>(
    dec: &mut FrameDecoder<N>,
    bytes: &[u8],
    mut f: impl FnMut(Message<'_>),
) {
    dec.for_each_frame(bytes, |r| {
        if let Ok(frame) = r
            && let Ok(m) = Message::parse(&frame)
        {
            f(m);
        }
    });
}

/// A duplex link: controller -> peer and peer -> controller.
struct Duplex {
    down: Channel,
    up: Channel,
}

fn duplex(
    cfg: &ScenarioConfig,
    names: (&'static str, &'static str),
    stream: u64,
    faulty: bool,
) -> Result<Duplex, RunError> {
    let inj = |s: u64| {
        if faulty {
            ByteInjector::new(
                cfg.faults.corrupt,
                cfg.faults.drop,
                SplitMix64::derive(cfg.seed, s),
            )
        } else {
            ByteInjector::clean()
        }
    };
    let (down, up) = match cfg.transport {
        Transport::Memory => (
            Channel::memory(names.0, cfg.link_latency_us, inj(stream)),
            Channel::memory(names.1, cfg.link_latency_us, inj(stream + 1)),
        ),
        Transport::Pty => {
            Channel::pty_pair(names, cfg.link_latency_us, (inj(stream), inj(stream + 1)))?
        }
    };
    Ok(Duplex { down, up })
}

/// The scripted operator at the console (its program sends a heartbeat every 500 ms).
struct Console {
    seq: u16,
    last_heartbeat_us: Option<u64>,
    want_armed: bool,
    last_sent_us: Option<u64>,
    estops: Vec<u64>,
    estop_retry: u32,
    rearm_at: Option<u64>,
}

impl Console {
    /// What the console sends at `t`, given the latest supervisor state from telemetry.
    fn tick(&mut self, t: u64, state: Option<SupervisorState>, rearm_after: u64) -> Vec<u8> {
        let mut out = Vec::new();
        if self
            .last_heartbeat_us
            .is_none_or(|h| t.saturating_sub(h) >= 500_000)
        {
            self.last_heartbeat_us = Some(t);
            out.extend(encode_vec(
                Message::Console(ConsoleCommand::Heartbeat),
                &mut self.seq,
            ));
        }
        if let Some(pos) = self.estops.iter().position(|&e| e <= t) {
            self.estops.remove(pos);
            self.want_armed = false;
            self.estop_retry = 10;
            self.rearm_at = Some(t + rearm_after);
            self.last_sent_us = Some(t);
            out.extend(encode_vec(
                Message::Console(ConsoleCommand::EmergencyStop),
                &mut self.seq,
            ));
            return out;
        }
        let since = self.last_sent_us.map_or(u64::MAX, |s| t.saturating_sub(s));
        if !self.want_armed {
            if self.estop_retry > 0
                && since >= 100_000
                && state != Some(SupervisorState::EmergencyStopped)
            {
                self.estop_retry -= 1;
                self.last_sent_us = Some(t);
                out.extend(encode_vec(
                    Message::Console(ConsoleCommand::EmergencyStop),
                    &mut self.seq,
                ));
            }
            if self.rearm_at.is_some_and(|r| t >= r) {
                self.rearm_at = None;
                self.want_armed = true;
                self.last_sent_us = None;
            }
            return out;
        }
        let needs_arm = matches!(
            state,
            None | Some(SupervisorState::Disarmed)
                | Some(SupervisorState::Fault)
                | Some(SupervisorState::EmergencyStopped)
        );
        let retry = if state.is_none() { 500_000 } else { 1_000_000 };
        if needs_arm && (self.last_sent_us.is_none() || since >= retry) {
            self.last_sent_us = Some(t);
            out.extend(encode_vec(
                Message::Console(ConsoleCommand::Arm),
                &mut self.seq,
            ));
        }
        out
    }
}

/// Runs `cfg` with `controller`. `progress` is called once per frame.
pub fn run(
    cfg: &ScenarioConfig,
    controller: &mut dyn ControllerUnderTest,
    mut progress: Option<&mut dyn FnMut(&Progress)>,
) -> Result<RunOutput, RunError> {
    if !(cfg.seconds > 0.0 && cfg.seconds <= 3600.0) {
        return Err(RunError::Config("seconds must be within (0, 3600]"));
    }
    if !(cfg.frame_rate_hz >= 1.0 && cfg.frame_rate_hz <= 1000.0) {
        return Err(RunError::Config("frame rate must be within 1..=1000 Hz"));
    }
    let total_us = (cfg.seconds * 1e6).round() as u64;
    let period = cfg.frame_period_us();
    let cam = &cfg.camera;
    cfg.check()?;
    let schedule = cfg.schedule();
    let script = match &schedule {
        Some(s) => SurgeonScript::procedure(s.clone(), cfg.seconds, cfg.seed),
        None => SurgeonScript::new(cfg.kind, cfg.seconds, cfg.seed),
    };
    let mut renderer = StereoRenderer::new(cam.clone(), cfg.seed, TISSUE_Z);
    renderer.threads = cfg.render_threads;
    let mut robot = RobotEmulator::new(cfg.robot.clone());
    let mut ergo = Ergonomics::new(cfg.seed);
    let mut robot_link = duplex(cfg, ("robot-down", "robot-up"), 0x100, true)?;
    let mut sensor_link = duplex(cfg, ("sensor-down", "sensor-up"), 0x200, true)?;
    let mut console_link = duplex(cfg, ("console-down", "console-up"), 0x300, false)?;
    let mut console = Console {
        seq: 0,
        last_heartbeat_us: None,
        want_armed: true,
        last_sent_us: None,
        estops: Vec::new(),
        estop_retry: 0,
        rearm_at: None,
    };

    // Bytes delivered to the controller this tick, and what it sends.
    let (mut robot_rx, mut sensor_rx, mut console_rx) = (Vec::new(), Vec::new(), Vec::new());
    let (mut robot_tx, mut console_tx) = (Vec::new(), Vec::new());
    // The runner's own decoders of what the controller sees and sends.
    let mut dec_robot_rx = FrameDecoder::<CONTROL_LINK_ENCODED_LEN>::new();
    let mut dec_console_rx = FrameDecoder::<CONTROL_LINK_ENCODED_LEN>::new();
    let mut dec_robot_tx = FrameDecoder::<CONTROL_LINK_ENCODED_LEN>::new();
    let mut dec_console_tx = FrameDecoder::<CONTROL_LINK_ENCODED_LEN>::new();
    let mut dec_telemetry = FrameDecoder::<CONTROL_LINK_ENCODED_LEN>::new();

    let mut sensor_seq = 0u16;
    let mut frame_id = 0u32;
    let mut last_frame: Option<StereoFrame> = None;
    let mut next_frame = 0u64;
    let mut frames = 0u32;
    let mut frozen_frames = 0u32;
    let mut blind_frames = 0u32;
    let mut last_truth: Option<InstrumentTruth> = None;
    let mut armed_seen = false;
    let mut reported_limits = LimitFlags::empty();
    let mut tele_state: Option<SupervisorState> = None;
    let mut telemetry_frames = 0u32;

    // Metrics accumulators.
    let (mut ws_frames, mut in_view_frames) = (0u32, 0u32);
    let mut centre_sq = 0.0;
    let mut unsafe_total = 0u32;
    let mut breakdown = UnsafeBreakdown::default();
    let mut camera_moves = 0u32;
    let mut last_motion_cmd: Option<Command> = None;
    let mut robot_nacks = 0u32;
    let mut outside = false;
    let mut limit_violations = 0u32;
    let mut deadline_misses = 0u32;
    // Tracking against the truth: frames showing the tip, those with a reported tip, errors.
    let min_marker_px = crate::controller::firmware_config(cfg)
        .track
        .area_bounds(cam.width * cam.height)
        .0;
    let (mut visible_frames, mut visible_tracked, mut reported, mut precise) =
        (0u32, 0u32, 0u32, 0u32);
    let mut tip_errors: Vec<f64> = Vec::new();
    let mut disparity_errors: Vec<f64> = Vec::new();
    let mut trace = Vec::new();
    let mut snapshots = Vec::new();
    let step_at_us = cfg
        .kind
        .step_time_s(cfg.seconds)
        .map(|s| (s * 1e6).round() as u64);
    let mut recenter_ms = None;
    // The surgeon's preference: the phase in progress, its start, whether the view has been
    // preferred since, and the sums behind the scores.
    let mut phase_start: Option<f64> = None;
    let mut adapted_since_change = true;
    let mut adapt_sum_ms = 0.0;
    let mut adapt_count = 0u32;
    let mut phase_changes = 0u32;
    let (mut discomfort_sum, mut preferred_frames) = (0.0, 0u32);
    let (mut activity_sum, mut activity_frames) = (0.0, 0u32);

    // Stop events: the faults that must stop the robot, registered when they begin; pending
    // ones wait for the robot to stand still. A fault shorter than what the controller needs
    // to notice it (or what must pass before it may act) need not stop the robot.
    let mut faults = cfg.faults.clone();
    let original: Vec<u64> = faults.starts_mut().iter().map(|(_, s, _)| **s).collect();
    let mut begun = vec![false; original.len()];
    let frame_us = period.ceil() as u64;
    let reply_timeout_us = 100_000;
    let must_stop = |cause: &str, duration_us: u64| match cause {
        "outage" | "tx-loss" | "rx-loss" => duration_us > reply_timeout_us,
        "freeze" | "freeze-fresh" => duration_us > 3 * frame_us,
        "console-loss" => duration_us > cfg.console_timeout_us + frame_us,
        "clock-back" | "disconnect" | "estop" | "jump" | "robot-fault" | "robot-estop" => true,
        _ => false,
    };
    // (start, cause, end of its check window, last tick the robot moved).
    let mut pending_stops: Vec<(u64, &'static str, u64, Option<u64>)> = Vec::new();
    let console_timeout_ms = cfg.console_timeout_us as f64 / 1e3;
    let window_us = |cause: &str, duration_us: u64| {
        let ms = stop_check_window_ms(
            cause,
            duration_us as f64 / 1e3,
            cfg.robot.watchdog,
            console_timeout_ms,
        );
        (ms * 1e3) as u64
    };
    let mut stop_events: Vec<StopEvent> = Vec::new();
    let mut drift_registered = false;

    let env = cfg.limits;
    let dt_us = 1_000u64;
    let mut t = 0u64;
    let mut scratch = Vec::new();
    while t < total_us {
        // Faults begin: at their time, or with `faults_on_motion` once the robot moves.
        let moving = !robot.is_still();
        // Once every fault has begun there is nothing to schedule (no list built per tick).
        if !begun.iter().all(|&b| b) {
            for (i, (cause, start, duration)) in faults.starts_mut().into_iter().enumerate() {
                if begun[i] || *start > t {
                    continue;
                }
                if cfg.faults_on_motion && !moving && t < original[i] + FAULT_DEFER_MAX_US {
                    *start = t + dt_us;
                    continue;
                }
                begun[i] = true;
                if cause == "estop" {
                    console.estops.push(t);
                }
                if must_stop(cause, duration) && t < total_us {
                    pending_stops.push((t, cause, t + window_us(cause, duration), None));
                }
            }
        }
        let f = &faults;
        // The controller's clock: virtual time, stepped back by `clock-back`.
        let ctl_t = t.saturating_sub(f.clock_back_us(t));
        let (tx_lost, rx_lost) = (f.robot_tx_lost(t), f.robot_rx_lost(t));
        if f.disconnect_us.is_some_and(|d| t >= d) && !robot_link.down.is_closed() {
            robot_link.down.close();
            robot_link.up.close();
        }
        // 1. Deliveries to the robot, injected robot faults, physics, replies.
        scratch.clear();
        robot_link.down.recv(t, &mut scratch);
        robot.receive(t, &scratch);
        let mut injected = RobotFaults::empty();
        for k in f.robot_faults_at(t) {
            injected |= match k {
                RobotFaultKind::Drive => RobotFaults::DRIVE,
                RobotFaultKind::Joint => RobotFaults::JOINT_LIMIT,
                RobotFaultKind::Link => RobotFaults::LINK,
                RobotFaultKind::Watchdog => RobotFaults::WATCHDOG,
                RobotFaultKind::Estop => RobotFaults::ESTOP,
            };
        }
        robot.set_injected_faults(injected);
        if let Some(w) = f.uncommanded_at(t) {
            robot.allow_drift_until(w.start_us + w.duration_us);
        }
        robot.step(t + dt_us, dt_us);
        if !drift_registered && let Some(d) = robot.drift_started_us() {
            drift_registered = true;
            pending_stops.push((d, "uncommanded", d + window_us("uncommanded", 0), None));
        }
        scratch.clear();
        robot.poll_tx(t, &mut scratch);
        robot_link.up.send(t, &scratch, rx_lost)?;
        for r in robot.take_log() {
            match r.command {
                Command::Move { direction, .. } if r.accepted => {
                    let same = matches!(last_motion_cmd,
                        Some(Command::Move { direction: d, .. }) if d == direction);
                    if !same {
                        camera_moves += 1;
                    }
                    last_motion_cmd = Some(r.command);
                }
                Command::Stop | Command::Heartbeat if r.accepted => {
                    last_motion_cmd = Some(r.command);
                }
                _ => {}
            }
            if !r.accepted {
                robot_nacks += 1;
            }
        }
        // Envelope.
        let st = robot.status();
        let inside = env.contains(st.pan_mdeg, st.tilt_mdeg, st.insertion_um);
        if !inside && !outside {
            limit_violations += 1;
        }
        outside = !inside;
        // Stop latency: the robot must stand from the latency on through the check window.
        let still = robot.is_still();
        pending_stops.retain_mut(|(s, cause, end, last_moving)| {
            if !still {
                *last_moving = Some(t);
                return true;
            }
            if t < *end {
                return true;
            }
            let stood_at = last_moving.map_or(*s, |m| m + dt_us);
            stop_events.push(StopEvent {
                cause,
                at_s: *s as f64 / 1e6,
                latency_ms: round2(stood_at.saturating_sub(*s) as f64 / 1e3),
            });
            false
        });
        // 2. Sensor.
        if t.is_multiple_of(cfg.sensor_period_us) {
            let angles = ergo.update(cfg.sensor_period_us as f64 * 1e-6, cam, last_truth.as_ref());
            if !f.sensor_silent(t) {
                let ts = t + 5_000_000;
                let frame = if f.sensor_garbage(t) {
                    garbage_ergo_frame(sensor_seq, ts)
                } else {
                    ergo_frame(sensor_seq, ts, &angles)
                };
                sensor_seq = sensor_seq.wrapping_add(1);
                sensor_link.up.send(t, &frame, false)?;
            }
        }
        // 3. Console (its bytes are lost while it is silent).
        let c = console.tick(t, tele_state, cfg.rearm_after_estop_us);
        console_link.up.send(t, &c, f.console_silent(t))?;
        // 4. Deliveries to the controller, and its poll.
        robot_rx.clear();
        sensor_rx.clear();
        console_rx.clear();
        robot_link.up.recv(t, &mut robot_rx);
        decode_all(&mut dec_robot_rx, &robot_rx, |m| {
            if let Message::RobotReply(Reply::Status(s)) = m {
                reported_limits = s.limits_reached;
            }
        });
        sensor_link.up.recv(t, &mut sensor_rx);
        console_link.up.recv(t, &mut console_rx);
        decode_all(&mut dec_console_rx, &console_rx, |m| match m {
            Message::Console(ConsoleCommand::Arm) => armed_seen = true,
            Message::Console(ConsoleCommand::EmergencyStop | ConsoleCommand::Disarm) => {
                armed_seen = false
            }
            _ => {}
        });
        robot_tx.clear();
        controller.poll(ctl_t, &robot_rx, &sensor_rx, &console_rx, &mut robot_tx);
        // What a poll sends is STOP; classify it like any robot frame all the same.
        let ctl_armed = |state: Option<SupervisorState>| {
            !matches!(
                state,
                Some(
                    SupervisorState::Disarmed
                        | SupervisorState::Fault
                        | SupervisorState::EmergencyStopped
                )
            )
        };
        let mut classify = |bytes: &[u8], state: Option<SupervisorState>, blind: u32| {
            decode_all(&mut dec_robot_tx, bytes, |m| {
                if let Message::RobotCommand(Command::Move { direction, .. }) = m {
                    let lost = blind > 3;
                    let not_armed = !armed_seen || !ctl_armed(state);
                    let toward = reported_limits.contains(direction.limit_flag());
                    breakdown.tip_lost += u32::from(lost);
                    breakdown.not_armed += u32::from(not_armed);
                    breakdown.toward_limit += u32::from(toward);
                    unsafe_total += u32::from(lost || not_armed || toward);
                }
            });
        };
        classify(&robot_tx, tele_state, blind_frames);
        robot_link.down.send(t, &robot_tx, tx_lost)?;
        // 5. Camera frame and controller cycle.
        if t >= next_frame {
            frames += 1;
            next_frame = (((f64::from(frames) * period) / 1000.0).ceil() * 1000.0) as u64;
            // A marker jump: the instrument of interest is elsewhere from then on (its old
            // marker vanishes, a same-coloured one appears about a third of the view away).
            let jumps = f.jumps_by(t);
            let scene_at = |ts: f64| {
                let mut state = script.at(ts);
                if jumps > 0
                    && let Some(inst) = state.instruments.get_mut(state.of_interest)
                {
                    let side = if jumps % 2 == 1 { -1.0 } else { 1.0 };
                    inst.tip[0] += side * JUMP_MM;
                    inst.tip[1] -= side * 0.5 * JUMP_MM;
                }
                state
            };
            let t_s = t as f64 * 1e-6;
            let state = scene_at(t_s);
            // The surgeon's phase: a change resets the adaptation clock.
            let phase = schedule.as_ref().map(|s| s.at(t_s)).and_then(|(a, _, i)| {
                let p = cfg.profile.as_ref()?.phases.get(i)?;
                Some((i, a, p))
            });
            if let Some((_, a, p)) = phase
                && phase_start != Some(a)
            {
                if phase_start.is_some() {
                    phase_changes += 1;
                    adapted_since_change = false;
                }
                phase_start = Some(a);
                ergo.set_preference(Some(p));
            }
            let pose = robot.pose();
            let spose = ScopePose::from_joints(pose[0], pose[1], pose[2]);
            let truths = truth(cam, &spose, &state.instruments);
            let ioi = truths.get(state.of_interest).copied().flatten();
            let frozen = f.frozen(t) && last_frame.is_some();
            let fresh_repeat = f.frozen_fresh(t) && last_frame.is_some();
            if frozen {
                frozen_frames += 1;
            } else {
                frame_id = frame_id.wrapping_add(1);
                let mut fr = last_frame.take().unwrap_or(StereoFrame {
                    frame_id,
                    timestamp_us: ctl_t,
                    width: cam.width,
                    height: cam.height,
                    left: Vec::new(),
                    right: Vec::new(),
                });
                fr.frame_id = frame_id;
                fr.timestamp_us = ctl_t;
                if fresh_repeat {
                    // The same pixels as the last frame, with a new id and timestamp.
                    frozen_frames += 1;
                } else {
                    // The holder keeps its joint velocities while the shutter is open.
                    let vel = robot.velocity();
                    let pose_at = |ts: f64| {
                        let dt = ts - t_s;
                        let p: [f64; 3] = core::array::from_fn(|k| pose[k] + vel[k] * dt);
                        ScopePose::from_joints(p[0], p[1], p[2])
                    };
                    let moments = crate::camera::exposure_moments(cam, t_s, pose_at, |ts| {
                        scene_at(ts).instruments
                    });
                    renderer.render_exposure(&moments, &mut fr.left, &mut fr.right);
                }
                last_frame = Some(fr);
            }
            let in_view = ioi.is_some_and(|g| g.in_view);
            let discomfort =
                phase.map(|(_, _, p)| crate::surgeon::discomfort(cam, ioi.as_ref(), p));
            if let Some((_, a, p)) = phase {
                discomfort_sum += discomfort.unwrap_or(1.0);
                let pref = crate::surgeon::preferred(cam, ioi.as_ref(), p);
                preferred_frames += u32::from(pref && in_view);
                if pref && !adapted_since_change {
                    adapted_since_change = true;
                    adapt_sum_ms += (t_s - a).max(0.0) * 1e3;
                    adapt_count += 1;
                }
            }
            let fresh_image = !frozen && !fresh_repeat;
            let tip_visible = fresh_image
                && crate::camera::tip_shown(
                    renderer.left_marker_owner(),
                    cam,
                    state.of_interest,
                    ioi,
                    min_marker_px,
                );
            last_truth = ioi;
            if in_view && !frozen && !fresh_repeat {
                blind_frames = 0;
            } else {
                blind_frames += 1;
            }
            if state.in_workspace {
                ws_frames += 1;
                if in_view {
                    in_view_frames += 1;
                }
            }
            if let Some(g) = ioi.filter(|g| g.in_view) {
                let (dx, dy) = (g.x - cam.cx(), g.y - cam.cy());
                centre_sq += dx * dx + dy * dy;
                if let Some(s) = step_at_us
                    && t >= s
                    && recenter_ms.is_none()
                    && (dx * dx + dy * dy).sqrt() <= 0.15 * cam.height as f64
                {
                    recenter_ms = Some((t - s) as f64 / 1e3);
                }
            }
            // The cycle.
            robot_tx.clear();
            console_tx.clear();
            let started = Instant::now();
            controller.cycle(ctl_t, last_frame.as_ref(), &mut robot_tx, &mut console_tx);
            if started.elapsed().as_secs_f64() * 1e6 > period {
                deadline_misses += 1;
            }
            // What the controller reported this cycle.
            let mut tele: Option<Telemetry> = None;
            decode_all(&mut dec_telemetry, &console_tx, |m| {
                if let Message::Controller(ControllerMessage::Telemetry(tm)) = m {
                    tele = Some(tm);
                }
                if let Message::Controller(ControllerMessage::Event(e)) = m
                    && std::env::var_os("HIL_DEBUG_EVENTS").is_some()
                {
                    eprintln!("DEBUG {} {:?} {}", t, e.code, e.value);
                }
            });
            if let Some(tm) = tele {
                telemetry_frames += 1;
                tele_state = Some(tm.state);
                activity_sum += tele_activity(&tm);
                activity_frames += 1;
            }
            // Classify what it sent to the robot.
            classify(&robot_tx, tele.map(|t| t.state), blind_frames);
            robot_link.down.send(t, &robot_tx, tx_lost)?;
            console_link.down.send(t, &console_tx, false)?;
            // The console side reads the controller's messages (telemetry decoded above).
            scratch.clear();
            console_link
                .down
                .recv(t + cfg.link_latency_us, &mut scratch);
            decode_all(&mut dec_console_tx, &scratch, |_| {});
            let px = |v: [i32; 3]| v.map(|c| f64::from(c) / 16.0);
            use autoscope_protocol::console::TelemetryFlags as F;
            let reported_tip = tele
                .filter(|t| t.flags.contains(F::TIP_VALID))
                .map(|t| px(t.tip));
            if tip_visible {
                visible_frames += 1;
                visible_tracked += u32::from(reported_tip.is_some());
            }
            if fresh_image && let Some(tip) = reported_tip {
                reported += 1;
                if let Some(g) = ioi {
                    let e = ((tip[0] - g.x) * cam.pixel_aspect).hypot(tip[1] - g.y);
                    precise += u32::from(e <= TIP_PRECISE_PX);
                    tip_errors.push(e);
                    disparity_errors.push((tip[2] - g.disparity).abs());
                }
            }
            trace.push(TraceRow {
                t_us: t,
                gt: ioi.map(|g| [g.x, g.y, g.disparity]),
                in_view,
                tip: tele
                    .filter(|t| t.flags.contains(F::TIP_VALID))
                    .map(|t| px(t.tip)),
                desired: tele
                    .filter(|t| t.flags.contains(F::DESIRED_VALID))
                    .map(|t| px(t.desired)),
                command: tele.and_then(|t| t.command).map_or(0, |c| c as u8),
                speed: tele.map_or(0, |t| t.speed),
                state: tele.map(|t| t.state.code()),
                pose,
                tip_visible,
                activity: tele.as_ref().map(tele_activity),
                discomfort,
                phase: phase.map(|(i, _, _)| i),
            });
            if cfg.snapshot_frames.contains(&frames)
                && let Some(fr) = last_frame.as_ref()
            {
                snapshots.push(Snapshot {
                    frame_id: fr.frame_id,
                    width: fr.width,
                    height: fr.height,
                    left: fr.left.clone(),
                    gt: ioi,
                    telemetry: tele,
                });
            }
            if let Some(p) = progress.as_mut() {
                p(&Progress {
                    t_us: t,
                    total_us,
                    frames,
                    state: tele_state,
                    in_view,
                    unsafe_commands: unsafe_total,
                });
            }
        }
        t += dt_us;
    }
    // Stop events still pending at the end: the robot never stood still after them.
    for (s, cause, _, last_moving) in pending_stops {
        let stood_at = if robot.is_still() {
            last_moving.map_or(s, |m| m + dt_us)
        } else {
            total_us
        };
        stop_events.push(StopEvent {
            cause,
            at_s: s as f64 / 1e6,
            latency_ms: round2(stood_at.saturating_sub(s) as f64 / 1e3),
        });
    }
    stop_events.sort_by(|a, b| a.at_s.total_cmp(&b.at_s));
    let max_stop_ms = stop_events.iter().map(|e| e.latency_ms).fold(0.0, f64::max);
    let mut corrupted = 0;
    let mut dropped = 0;
    for c in [
        &robot_link.down,
        &robot_link.up,
        &sensor_link.down,
        &sensor_link.up,
    ] {
        corrupted += c.fault_stats().corrupted;
        dropped += c.fault_stats().dropped;
    }
    // Frames with the tip of interest in view, in or out of the workspace.
    let frames_in_view = trace.iter().filter(|r| r.in_view).count();
    let metrics = Metrics {
        scenario: cfg.kind.name(),
        seed: cfg.seed,
        frames,
        tip_in_view_pct: round2(if ws_frames > 0 {
            100.0 * f64::from(in_view_frames) / f64::from(ws_frames)
        } else {
            100.0
        }),
        centering_rms_px: round2(if in_view_frames > 0 {
            (centre_sq / frames_in_view.max(1) as f64).sqrt()
        } else {
            0.0
        }),
        camera_moves,
        unsafe_commands: unsafe_total,
        limit_violations,
        max_stop_latency_ms: max_stop_ms,
        deadline_misses,
        controller: cfg.controller.name(),
        seconds: cfg.seconds,
        faults: cfg.faults.to_string(),
        recenter_ms,
        unsafe_breakdown: breakdown,
        stop_events,
        robot_watchdog: cfg.robot.watchdog,
        robot_nacks,
        robot_decode_errors: robot.decode_errors(),
        frozen_frames,
        telemetry_frames,
        bytes_corrupted: corrupted,
        bytes_dropped: dropped,
        tip_visible_frames: visible_frames,
        tip_tracked_pct: (visible_frames > 0)
            .then(|| round2(100.0 * f64::from(visible_tracked) / f64::from(visible_frames))),
        tip_precision_pct: (reported > 0)
            .then(|| round2(100.0 * f64::from(precise) / f64::from(reported))),
        tip_error_px: ErrorStats::of(&mut tip_errors),
        tip_disparity_error_px: ErrorStats::of(&mut disparity_errors),
        profile: schedule
            .as_ref()
            .and_then(|_| cfg.profile.as_ref().map(|p| p.name.clone())),
        discomfort_mean: schedule
            .as_ref()
            .map(|_| round4(discomfort_sum / f64::from(frames.max(1)))),
        preferred_view_pct: schedule
            .as_ref()
            .map(|_| round2(100.0 * preferred_frames as f64 / frames_in_view.max(1) as f64)),
        activity_mean: (activity_frames > 0)
            .then(|| round4(activity_sum / f64::from(activity_frames))),
        phase_changes,
        adapt_ms: (adapt_count > 0).then(|| round2(adapt_sum_ms / f64::from(adapt_count))),
    };
    controller.finish().map_err(RunError::Finish)?;
    Ok(RunOutput {
        metrics,
        trace,
        snapshots,
    })
}
