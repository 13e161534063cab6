//! The product under test: the firmware's [`Node`] (wire decoding, [`Controller::step`],
//! encoding) behind the runner's [`ControllerUnderTest`] interface.
//!
//! Its configuration comes from the scenario's camera the way an integrator would derive it
//! from a calibration: the working disparity is `f b / Z` at the surgeon's working distance,
//! the disparity range covers an instrument 20 mm in front of the lens, and the movable range
//! sent with SET_LIMIT is the scenario's.

use autoscope_firmware::cycle::{
    ConfigError, Controller, ControllerConfig, ControllerMemory, Frame, FrameViews, ViewMode,
};
use autoscope_firmware::heap::{leak_memory, leak_rectifier};
use autoscope_firmware::image::Rgb8View;
use autoscope_firmware::node::{CONSOLE_TX_LEN, LinkBytes, Node, ROBOT_TX_LEN};
use autoscope_firmware::track::end_on::EndOnModel;
use autoscope_firmware::track::{ColorClass, InterestRule, PixelAspect, Range8};
use rand_pcg::Pcg32;

use autoscope_rt::config::apply_potential_file;

use crate::camera::TIP_CONE_MM;
use crate::profile::{Profile, Schedule};
use crate::recording::HilRecording;
use crate::rng::SplitMix64;
use crate::scenario::{ControllerKind, ControllerUnderTest, Outgoing, ScenarioConfig, StereoFrame};
use crate::surgeon::{INSTRUMENT_RADIUS_MM, ScenarioKind, WORK_Z};
use autoscope_firmware::control::RangeError;

/// Closest instrument distance the disparity range covers, mm.
pub const NEAREST_Z_MM: f64 = 20.0;

/// The blue marker class of the emulator's second instrument (class 1).
pub const BLUE_MARKER: ColorClass = ColorClass {
    r: Range8::new(0, 110),
    g: Range8::new(0, 140),
    b: Range8::new(120, 255),
    s: Range8::new(110, 255),
};

/// The controller configuration for a scenario's camera (2:1 pixels for the 960 x 1080
/// side-by-side eye, square otherwise), robot, limits, frame rate and controller kind, with
/// the scenario's potential file applied (the attractor only; [`ScenarioConfig::check`]
/// refuses a potential that does not apply).
pub fn firmware_config(cfg: &ScenarioConfig) -> ControllerConfig {
    let mut c = firmware_config_base(cfg);
    if cfg.controller == ControllerKind::Attractor
        && let Some(text) = &cfg.potential
    {
        let mut with = c.clone();
        if apply_potential_file(&mut with, text).is_ok() {
            c = with;
        }
    }
    c
}

/// The disparity range of a scenario's camera: the largest full-resolution disparity (an
/// instrument [`NEAREST_Z_MM`] from the lens, in steps of 16) and the working disparity at the
/// surgeon's working distance.
pub fn disparity_range(cfg: &ScenarioConfig) -> (u16, f32) {
    let camera = &cfg.camera;
    let working_distance_mm = WORK_Z - cfg.robot.initial[2];
    let fb = camera.focal_px * camera.baseline_mm;
    let working = (fb / working_distance_mm.max(NEAREST_Z_MM)) as f32;
    let max_disp = ((fb / NEAREST_Z_MM).ceil() as u16)
        .div_ceil(16)
        .clamp(1, 16)
        * 16;
    (max_disp, working)
}

/// [`firmware_config`] without the potential file.
pub fn firmware_config_base(cfg: &ScenarioConfig) -> ControllerConfig {
    let camera = &cfg.camera;
    let (w, h) = (camera.width, camera.height);
    let aspect = if camera.pixel_aspect >= 1.5 {
        PixelAspect::SIDE_BY_SIDE
    } else {
        PixelAspect::SQUARE
    };
    let fb = camera.focal_px * camera.baseline_mm;
    let (max_disp, working) = disparity_range(cfg);
    let mut c = ControllerConfig::for_eye(w, h, aspect, max_disp, working);
    c.track.classes[1] = BLUE_MARKER;
    // The scripted instruments' shape and the camera's intrinsics: a pointed end seen
    // nearly end-on gets its apex placed inside its outline.
    c.track.end_on = Some(EndOnModel {
        focal: [camera.focal_px as f32, camera.focal_y_px() as f32],
        principal: [camera.cx() as f32, camera.cy() as f32],
        radius_mm: INSTRUMENT_RADIUS_MM as f32,
        cone_mm: TIP_CONE_MM as f32,
    });
    c.track.n_classes = 2;
    c.track.interest = InterestRule::LastMoved;
    // A 10 mm marker on a 5 mm shaft seen at an angle is only about 1.2 times longer than
    // wide; the default 1.5 is for the long bands of the reference frames.
    c.track.min_elongation = 1.1;
    // The emulated holder pans at up to 20 deg/s: reach full speed at 3 dead bands (the
    // default 5 lags a sweeping surgeon by a whole dead band).
    c.control.full_speed_at = 3.0;
    c.control.max_speed = 900;
    c.safety.limits = cfg.limits;
    c.safety.frame_period_us = (1e6 / cfg.frame_rate_hz).round() as u64;
    c.safety.console_timeout_us = cfg.console_timeout_us;
    c.safety.max_speed = c.control.max_speed;
    if cfg.kind == ScenarioKind::Procedure {
        // Where the surgeon wants the view is theirs to say: the activity follows their
        // posture, the tip's depth only where it leaves the range the holder can give, and
        // the centring only at the image edge. The dead band is tight enough for a view to be
        // held within a phase's tolerance (8 % of the image height).
        let near = (fb / 25.0) as f32;
        let far = (fb / 75.0) as f32;
        c.activity.depth_band = [far, near];
        c.activity.depth_falloff = far.max(1.0);
        c.activity.central_zone = 0.9;
        c.activity.weights = [4.0, 0.5, 0.5];
        c.activity.smoothing_tau_us = 100_000;
        c.control.dead_band_px = (h as f32 / 16.0).max(4.0);
    }
    match cfg.controller {
        ControllerKind::Fixed | ControllerKind::Assistant => {
            c.mode = ViewMode::Fixed([(w as f32 - 1.0) / 2.0, (h as f32 - 1.0) / 2.0, working]);
        }
        ControllerKind::Teach => c.mode = ViewMode::Teach,
        ControllerKind::Attractor => {}
    }
    c
}

/// The firmware controller: a [`Node`] over leaked fixed memory (one allocation per run; the
/// cycle itself never allocates).
pub struct FirmwareController {
    node: Node<'static, Pcg32>,
    robot_buf: [u8; ROBOT_TX_LEN],
    console_buf: Box<[u8]>,
    recording: Option<HilRecording>,
}

impl FirmwareController {
    /// A controller for the scenario `cfg`, seeded from the scenario's seed.
    pub fn new(cfg: &ScenarioConfig) -> Result<Self, ConfigError> {
        let config = firmware_config(cfg);
        let mut mem = leak_memory(&config);
        // A lensed camera's raw views are rectified with its calibration, as on the real box.
        if let Some(lens) = &cfg.camera.lens {
            let tables = lens.calibration.remap_tables(&lens.rectification);
            mem.rectify = Some(leak_rectifier(&config, tables));
        }
        Self::with_memory(config, mem, cfg.seed)
    }

    /// A controller with an explicit configuration.
    pub fn with_config(config: ControllerConfig, seed: u64) -> Result<Self, ConfigError> {
        let mem = leak_memory(&config);
        Self::with_memory(config, mem, seed)
    }

    /// A controller with an explicit configuration and memory (a rectifier, say).
    pub fn with_memory(
        config: ControllerConfig,
        mem: ControllerMemory<'static>,
        seed: u64,
    ) -> Result<Self, ConfigError> {
        let ctl = Controller::new(
            config,
            mem,
            Pcg32::new(seed, autoscope_firmware::cycle::RNG_STREAM),
        )?;
        Ok(Self {
            node: Node::new(ctl),
            robot_buf: [0; ROBOT_TX_LEN],
            console_buf: vec![0u8; CONSOLE_TX_LEN].into_boxed_slice(),
            recording: None,
        })
    }

    /// Records every poll, cycle and aim from now on (`autoscope-hil run --record`).
    pub fn record_to(&mut self, recording: HilRecording) {
        self.recording = Some(recording);
    }

    /// Aims the view at `target` from outside the links at `now_us` (the assistant's aim),
    /// recorded when a recording is open. Refused, changing nothing, outside the view.
    pub fn aim(&mut self, now_us: u64, target: [f32; 3]) -> Result<(), RangeError> {
        self.node.controller.set_fixed_target(target)?;
        if let Some(r) = &mut self.recording {
            r.aim(now_us, target);
        }
        Ok(())
    }

    /// The wrapped node (statistics, the controller).
    pub fn node(&self) -> &Node<'static, Pcg32> {
        &self.node
    }
}

/// The controller a scenario names: the firmware controller, wrapped by the emulated
/// assistant for [`ControllerKind::Assistant`].
pub fn for_scenario(cfg: &ScenarioConfig) -> Result<Box<dyn ControllerUnderTest>, ConfigError> {
    let inner = FirmwareController::new(cfg)?;
    Ok(wrap(cfg, inner))
}

/// [`for_scenario`], recording the run to `record` when given (see [`crate::recording`]);
/// an existing file is overwritten only with `overwrite`.
pub fn for_scenario_recorded(
    cfg: &ScenarioConfig,
    record: Option<&std::path::Path>,
    overwrite: bool,
) -> Result<Box<dyn ControllerUnderTest>, crate::HilError> {
    let mut inner =
        FirmwareController::new(cfg).map_err(|e| crate::HilError::controller("configure", e))?;
    if let Some(path) = record {
        inner.record_to(HilRecording::create(path, cfg, overwrite)?);
    }
    Ok(wrap(cfg, inner))
}

fn wrap(cfg: &ScenarioConfig, inner: FirmwareController) -> Box<dyn ControllerUnderTest> {
    match (cfg.controller, cfg.schedule(), &cfg.profile) {
        (ControllerKind::Assistant, Some(schedule), Some(profile)) => {
            Box::new(Assistant::new(inner, cfg, profile.clone(), schedule))
        }
        _ => Box::new(inner),
    }
}

/// An emulated human camera assistant: knows the surgeon's phase and its preferred view, and
/// aims the holder there through the firmware controller's fixed target like a person would:
/// after a phase change it reacts within 0.6 to 1.4 s, in one change out of six it misses the
/// change for another 2 to 4 s (a lapse), and each aim is off by a seeded error (a standard
/// deviation of a quarter of the tolerance in position, 4 % in depth), never nearer the border
/// than a tenth of the view. The firmware controller
/// under it does the tracking, the commands and the safety, as it would for any target.
pub struct Assistant {
    inner: FirmwareController,
    profile: Profile,
    schedule: Schedule,
    /// Image width and height, and `f b` (disparity times depth, px mm).
    eye: (f32, f32, f64),
    rng: SplitMix64,
    /// The phase occurrence aimed at, and when the assistant will aim at the next one.
    aimed: Option<usize>,
    aim_at_s: Option<f64>,
}

impl Assistant {
    /// An assistant over `inner` for the run `cfg`.
    pub fn new(
        inner: FirmwareController,
        cfg: &ScenarioConfig,
        profile: Profile,
        schedule: Schedule,
    ) -> Self {
        let cam = &cfg.camera;
        Self {
            inner,
            profile,
            schedule,
            eye: (
                cam.width as f32,
                cam.height as f32,
                cam.focal_px * cam.baseline_mm,
            ),
            rng: SplitMix64::derive(cfg.seed, 0xA551),
            aimed: None,
            aim_at_s: None,
        }
    }

    /// Re-aims when the phase has changed and the assistant has noticed.
    fn attend(&mut self, now_us: u64) {
        let t = now_us as f64 * 1e-6;
        let k = self.schedule.occurrence(t);
        if self.aimed == Some(k) {
            return;
        }
        let due = match (self.aimed, self.aim_at_s) {
            // The first phase is known before the procedure starts.
            (None, _) => t,
            (Some(_), Some(at)) => at,
            (Some(_), None) => {
                let mut delay = 0.6 + 0.8 * self.rng.uniform();
                if self.rng.uniform() < 1.0 / 6.0 {
                    delay += 2.0 + 2.0 * self.rng.uniform();
                }
                self.aim_at_s = Some(t + delay);
                return;
            }
        };
        if t < due {
            return;
        }
        let i = self.schedule.spans.get(k).map_or(0, |s| s.2);
        let Some(p) = self.profile.phases.get(i) else {
            return;
        };
        let (w, h, fb) = self.eye;
        let err = 0.25 * p.tolerance * f64::from(h);
        let x = p.view[0] * f64::from(w) + err * self.rng.gauss();
        let y = p.view[1] * f64::from(h) + err * self.rng.gauss();
        let depth = p.depth_mm * (1.0 + 0.04 * self.rng.gauss());
        // Nobody aims the tip at the border of the view: a tenth of it stays free, as the
        // attractor's explorer keeps it.
        let m = autoscope_host::potential_model::VIEW_MARGIN;
        let target = [
            (x as f32).clamp(m * w, (1.0 - m) * w),
            (y as f32).clamp(m * h, (1.0 - m) * h),
            (fb / depth.max(1.0)) as f32,
        ];
        let b = self.inner.node.controller.config().explorer.bounds;
        let target = [target[0], target[1], target[2].clamp(0.0, b.max_disp)];
        if self.inner.aim(now_us, target).is_ok() {
            self.aimed = Some(k);
            self.aim_at_s = None;
        }
    }
}

impl ControllerUnderTest for Assistant {
    fn poll(&mut self, now_us: u64, rx: LinkBytes<'_>, robot_tx: &mut Vec<u8>) {
        self.inner.poll(now_us, rx, robot_tx);
    }

    fn cycle(&mut self, now_us: u64, frame: Option<&StereoFrame>, out: Outgoing<'_>) {
        self.attend(now_us);
        self.inner.cycle(now_us, frame, out);
    }

    fn finish(&mut self) -> Result<(), crate::HilError> {
        self.inner.finish()
    }
}

fn views(f: &StereoFrame) -> Option<Frame<'_>> {
    let left = Rgb8View::packed(&f.left, f.width, f.height).ok()?;
    let right = Rgb8View::packed(&f.right, f.width, f.height).ok()?;
    Some(Frame {
        id: f.frame_id,
        timestamp_us: f.timestamp_us,
        views: FrameViews::Stereo { left, right },
    })
}

/// The HIL polls every 1 ms tick: the longest time until the controller is polled again.
pub const HIL_HORIZON_US: u64 = 1_000;

impl ControllerUnderTest for FirmwareController {
    fn poll(&mut self, now_us: u64, rx: LinkBytes<'_>, robot_tx: &mut Vec<u8>) {
        let n = self
            .node
            .poll(now_us, rx, HIL_HORIZON_US, &mut self.robot_buf);
        robot_tx.extend_from_slice(&self.robot_buf[..n]);
        if let Some(r) = &mut self.recording {
            r.poll(
                now_us,
                [rx.robot, rx.sensor, rx.console],
                &self.robot_buf[..n],
            );
        }
    }

    fn cycle(&mut self, now_us: u64, frame: Option<&StereoFrame>, sent: Outgoing<'_>) {
        // A frame whose buffers do not match its size is not a frame (never half-used).
        let usable = frame.and_then(views);
        let given = frame.filter(|_| usable.is_some());
        let out = self.node.cycle(
            now_us,
            usable,
            LinkBytes::default(),
            HIL_HORIZON_US,
            &mut self.robot_buf,
            &mut self.console_buf,
        );
        sent.robot
            .extend_from_slice(&self.robot_buf[..out.robot_len]);
        sent.console
            .extend_from_slice(&self.console_buf[..out.console_len]);
        if let Some(r) = &mut self.recording {
            let (robot, console) = (
                &self.robot_buf[..out.robot_len],
                &self.console_buf[..out.console_len],
            );
            r.cycle(now_us, given, robot, console);
        }
    }

    fn finish(&mut self) -> Result<(), crate::HilError> {
        self.recording.as_mut().map_or(Ok(()), HilRecording::finish)
    }
}
