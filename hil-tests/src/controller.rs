//! The product under test: the firmware's [`Node`] (wire decoding, [`Controller::step`],
//! encoding) behind the runner's [`ControllerUnderTest`] interface.
//!
//! Its configuration comes from the scenario's camera the way an integrator would derive it
//! from a calibration: the working disparity is `f b / Z` at the surgeon's working distance,
//! the disparity range covers an instrument 20 mm in front of the lens, and the movable range
//! sent with SET_LIMIT is the scenario's.

use autoscope_firmware::cycle::{
    ConfigError, Controller, ControllerConfig, Frame, FrameViews, ViewMode,
};
use autoscope_firmware::heap::leak_memory;
use autoscope_firmware::image::Rgb8View;
use autoscope_firmware::node::{CONSOLE_TX_LEN, LinkBytes, Node, ROBOT_TX_LEN};
use autoscope_firmware::track::{ColorClass, InterestRule, PixelAspect, Range8};
use rand_pcg::Pcg32;

use crate::scenario::{ControllerKind, ControllerUnderTest, ScenarioConfig, StereoFrame};
use crate::surgeon::WORK_Z;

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
/// side-by-side eye, square otherwise), robot, limits, frame rate and controller kind.
pub fn firmware_config(cfg: &ScenarioConfig) -> ControllerConfig {
    let camera = &cfg.camera;
    let working_distance_mm = WORK_Z - cfg.robot.initial[2];
    let (w, h) = (camera.width, camera.height);
    let aspect = if camera.pixel_aspect >= 1.5 {
        PixelAspect::SIDE_BY_SIDE
    } else {
        PixelAspect::SQUARE
    };
    let fb = camera.focal_px * camera.baseline_mm;
    let working = (fb / working_distance_mm.max(NEAREST_Z_MM)) as f32;
    let max_disp = ((fb / NEAREST_Z_MM).ceil() as u16)
        .div_ceil(16)
        .clamp(1, 16)
        * 16;
    let mut c = ControllerConfig::for_eye(w, h, aspect, max_disp, working);
    c.track.classes[1] = BLUE_MARKER;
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
    if cfg.controller == ControllerKind::Fixed {
        c.mode = ViewMode::Fixed([(w as f32 - 1.0) / 2.0, (h as f32 - 1.0) / 2.0, working]);
    }
    c
}

/// The firmware controller: a [`Node`] over leaked fixed memory (one allocation per run; the
/// cycle itself never allocates).
pub struct FirmwareController {
    node: Node<'static, Pcg32>,
    robot_buf: [u8; ROBOT_TX_LEN],
    console_buf: Box<[u8]>,
}

impl FirmwareController {
    /// A controller for the scenario `cfg`, seeded from the scenario's seed.
    pub fn new(cfg: &ScenarioConfig) -> Result<Self, ConfigError> {
        Self::with_config(firmware_config(cfg), cfg.seed)
    }

    /// A controller with an explicit configuration.
    pub fn with_config(config: ControllerConfig, seed: u64) -> Result<Self, ConfigError> {
        let mem = leak_memory(&config);
        let ctl = Controller::new(config, mem, Pcg32::new(seed, 0x0a02_bdbf_7bb3_c0a7))?;
        Ok(Self {
            node: Node::new(ctl),
            robot_buf: [0; ROBOT_TX_LEN],
            console_buf: vec![0u8; CONSOLE_TX_LEN].into_boxed_slice(),
        })
    }

    /// The wrapped node (statistics, the controller).
    pub fn node(&self) -> &Node<'static, Pcg32> {
        &self.node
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
    fn poll(
        &mut self,
        now_us: u64,
        robot_rx: &[u8],
        sensor_rx: &[u8],
        console_rx: &[u8],
        robot_tx: &mut Vec<u8>,
    ) {
        let n = self.node.poll(
            now_us,
            LinkBytes {
                robot: robot_rx,
                sensor: sensor_rx,
                console: console_rx,
            },
            HIL_HORIZON_US,
            &mut self.robot_buf,
        );
        robot_tx.extend_from_slice(&self.robot_buf[..n]);
    }

    fn cycle(
        &mut self,
        now_us: u64,
        frame: Option<&StereoFrame>,
        robot_tx: &mut Vec<u8>,
        console_tx: &mut Vec<u8>,
    ) {
        // A frame whose buffers do not match its size is not a frame (never half-used).
        let frame = frame.and_then(views);
        let out = self.node.cycle(
            now_us,
            frame,
            LinkBytes::default(),
            HIL_HORIZON_US,
            &mut self.robot_buf,
            &mut self.console_buf,
        );
        robot_tx.extend_from_slice(&self.robot_buf[..out.robot_len]);
        console_tx.extend_from_slice(&self.console_buf[..out.console_len]);
    }
}
