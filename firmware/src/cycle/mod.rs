//! The deterministic control cycle: [`Controller::step`] is the only entry point.
//!
//! Per frame: track the instruments in the left view -> the disparity of the tip of interest
//! (full-resolution fast path, with the dense half-resolution map of the scene as fallback, or
//! an external depth image) -> `x* = (xL*, yL*, d*)` -> activity -> attractor update of the
//! desired `x` (or a fixed target for the baseline) -> `(dx, dy, dz)` -> command selection ->
//! safety supervisor, which alone decides the robot frame.
//!
//! [`Controller::step`] runs the stages in that order, each a module with its output type, each
//! reading only what the ones before it produced:
//!
//! | stage | module | hands on |
//! | --- | --- | --- |
//! | inputs | `io` | [`Inputs`]: frame, sensor sample, replies, console, the runtime's timing |
//! | perception | `perception`, `depth` | the tip `x*` and how its depth was measured |
//! | view | `view` | the activity and the desired view `x` |
//! | decision | `decision` | the error `(dx, dy, dz)` and the command it asks for |
//! | gate | [`crate::safety`] | the one robot frame, the supervisor's verdict and events |
//! | outputs | `report` | [`Outputs`]: telemetry and the decision record, built only here |
//!
//! Console requests (parameters, status) are answered in `params`; the configuration and the
//! caller's memory are in `config`.
//!
//! `step` reads no clock (time is an argument), allocates nothing (all memory is the caller's
//! [`ControllerMemory`]), draws its randomness from the `RngCore` it was built with, and does
//! work bounded by the configured frame size and capacities. The same inputs and seed give the
//! same outputs bit for bit.

mod config;
mod decision;
mod depth;
mod io;
mod params;
mod perception;
mod report;
mod view;

pub use config::{ConfigError, ControllerConfig, ControllerMemory, MemorySizes, ViewMode};
pub use io::{
    CycleTiming, DepthView, Frame, FrameViews, Inputs, MAX_CONSOLE_REPLIES, MAX_PENDING_REQUESTS,
    Outputs, frame_views,
};
pub use params::Param;

use autoscope_protocol::console::{ConsoleCommand, Event, SupervisorState, TelemetryFlags};
use autoscope_protocol::robot::Reply;
use rand_core::RngCore;

use crate::activity::{ActivityEstimator, PostureSample};
use crate::attractor::{Explorer, Habituation, MAX_WELLS, Potential};
use crate::control::{CommandSelector, RangeError};
use crate::safety::{MAX_EVENTS, PollInputs, SupervisedCommand, Supervisor, SupervisorInputs};
use crate::stereo;
use crate::track::{TrackOutput, Tracker};
use config::check_len;
use report::Stages;

/// Stream of the controller's PCG32 generator (`rand_pcg::Pcg32::new(seed, RNG_STREAM)`; the
/// seed comes from the configuration): every runner of the controller uses this one, so that a
/// seed means the same noise everywhere.
pub const RNG_STREAM: u64 = 0x0a02_bdbf_7bb3_c0a7;

/// A measured tip: instrument id, `[x, y, d]`, confidence.
type TipMeasure = (u32, [f32; 3], f32);

/// One cycle's events.
type Events = heapless::Vec<Event, MAX_EVENTS>;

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
    /// When the gate last refused or ended a move: an input of the next cycle's decision.
    gate_halted_us: Option<u64>,
}

impl<'m, R: RngCore> Controller<'m, R> {
    /// Validates `config` and `mem` and builds a disarmed controller drawing noise from `rng`.
    pub fn new(
        mut config: ControllerConfig,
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
        // The dense map's backend must reproduce the scalar engine on this machine before any
        // of its depths can drive the holder (`Auto`: the fastest that does).
        let backend = stereo::verified_backend(c.dense.backend, mem.stereo_scratch)
            .map_err(ConfigError::Stereo)?;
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
        let (selector, supervisor) = (CommandSelector::new(c.control), Supervisor::new(c.safety));
        config.dense.backend = backend;
        Ok(Self {
            tip_searches: core::cell::Cell::new(0),
            selector,
            supervisor,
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
            gate_halted_us: None,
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

    /// Events that did not fit a cycle's event list (the supervisor's and the cycle's), and
    /// console requests beyond the [`MAX_PENDING_REQUESTS`] held for the next answers.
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

    /// A clock that steps back makes every stored frame time meaningless: forget them (the
    /// supervisor faults on it).
    fn note_time(&mut self, now_us: u64) {
        if self.last_now_us.is_some_and(|t| now_us < t) {
            self.last_frame_us = None;
            self.last_tip = None;
        }
        self.last_now_us = Some(now_us);
    }

    fn push_event(&mut self, events: &mut heapless::Vec<Event, MAX_EVENTS>, e: Event) {
        if events.push(e).is_err() {
            self.events_dropped = self.events_dropped.saturating_add(1);
        }
    }

    /// One control cycle at controller time `now_us`: the stages in turn, each reading what
    /// the ones before it produced.
    pub fn step(&mut self, now_us: u64, inputs: &Inputs<'_>) -> Outputs {
        // This cycle's own events; the supervisor's come first in the output.
        let mut events = Events::new();
        self.cycle = self.cycle.wrapping_add(1);
        self.note_time(now_us);
        self.hold_requests(inputs.console);

        let sensor_invalid = self.take_sensor(now_us, inputs.sensor, &mut events);
        let seen = self.perceive(now_us, inputs.frame, &mut events);
        let view = self.view(now_us, &seen, sensor_invalid, &mut events);
        let choice = self.decide(now_us, &seen, &view);
        // The gate: the supervisor alone decides the robot frame.
        let mut gate = self.supervisor.step(&SupervisorInputs {
            poll: PollInputs {
                now_us,
                console: inputs.console,
                robot: inputs.robot,
                horizon_us: inputs.horizon_us,
            },
            frame_age_us: seen.frame_age_us,
            new_frame: seen.new_frame || seen.frame_rejected,
            tip_valid: seen.tip.is_some(),
            tip_consistent: seen.consistent,
            request: choice.request,
        });
        if gate.halted || !gate.robot.command().is_motion() {
            self.gate_halted_us = Some(now_us);
        }
        // Safety events first; then this cycle's own, then the answers' parameter events.
        let mut all_events = core::mem::take(&mut gate.events);
        for e in events {
            self.push_event(&mut all_events, e);
        }
        let mut replies = heapless::Vec::new();
        self.handle_params(&mut replies, &mut all_events, now_us, inputs.timing);
        let stages = Stages {
            seen,
            view,
            choice,
            gate,
        };
        self.report(now_us, inputs, stages, all_events, replies)
    }
}
