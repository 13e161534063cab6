//! `autoscope-hil bench-cycle`: the full controller cycle on rendered side-by-side frames.
//!
//! The frames are rendered first (960 x 1080 per eye, the surgeon's follow script sampled
//! across its length, so the tip, its depth and the background vary), then the firmware
//! [`Node`](autoscope_firmware::node::Node) runs one cycle per frame on this thread: wire
//! decoding, tracking, the tip disparity, the dense half-resolution map, activity, the
//! attractor, command selection, the supervisor and encoding. Only the cycle is timed.

use std::time::Instant;

use autoscope_protocol::console::{ConsoleCommand, ControllerMessage, TelemetryFlags};
use autoscope_protocol::{CONTROL_LINK_ENCODED_LEN, FrameDecoder, MAX_WIRE_LEN, Message, encode};

use crate::camera::{CameraConfig, ScopePose, StereoRenderer};
use crate::controller::FirmwareController;
use crate::scenario::{ControllerUnderTest, LinkBytes, Outgoing, ScenarioConfig, StereoFrame};
use crate::surgeon::{ScenarioKind, SurgeonScript, TISSUE_Z};

/// Distinct rendered frames the benchmark cycles through.
pub const DISTINCT_FRAMES: usize = 12;

/// Timing of a benchmark run.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct CycleBench {
    /// Cycles timed.
    pub frames: u32,
    /// Median cycle time, ms.
    pub median_ms: f64,
    /// 99th percentile, ms.
    pub p99_ms: f64,
    /// Longest cycle, ms.
    pub max_ms: f64,
    /// Width of one eye, px.
    pub eye_width: usize,
    /// Height, px.
    pub eye_height: usize,
    /// Cycles whose telemetry reported a valid tip (the frames exercise tracking and the tip
    /// disparity, not only the dense map).
    pub tip_valid_cycles: u32,
    /// Cycles whose frame shows the tip (inside the image, its marker visible near it, as in
    /// a run's `tip_visible_frames`): what `tip_valid_cycles` is to be read against.
    pub tip_visible_cycles: u32,
    /// Frames per complete dense map: the most frames the controller's dense half-resolution
    /// map spanned after a cycle, once every band had been computed
    /// ([`Controller::dense_map_age_frames`](autoscope_firmware::cycle::Controller::dense_map_age_frames));
    /// 1 means a whole map every frame. 0 when no cycle completed the map.
    pub dense_refresh_frames: u32,
}

/// The benchmark's scenario: follow, with the 960 x 1080 per-eye side-by-side camera.
pub fn bench_config(seed: u64) -> ScenarioConfig {
    let mut cfg = ScenarioConfig::new(ScenarioKind::Follow, seed);
    cfg.camera = CameraConfig::benchmark();
    cfg
}

/// Renders [`DISTINCT_FRAMES`] frames of `cfg`'s surgeon script (sampled over its length) from
/// the robot's initial pose, each with whether it shows the tip of interest.
pub fn render_frames(cfg: &ScenarioConfig) -> Vec<(StereoFrame, bool)> {
    let min_px = crate::controller::firmware_config(cfg)
        .track
        .area_bounds(cfg.camera.width * cfg.camera.height)
        .0;
    let cam = &cfg.camera;
    let script = SurgeonScript::new(cfg.kind, cfg.seconds, cfg.seed);
    let mut renderer = StereoRenderer::new(cam.clone(), cfg.seed, TISSUE_Z);
    let init = cfg.robot.initial;
    let pose = ScopePose::from_joints(init[0], init[1], init[2]);
    (0..DISTINCT_FRAMES)
        .map(|i| {
            let t = cfg.seconds * i as f64 / DISTINCT_FRAMES as f64;
            let st = script.at(t);
            let (mut left, mut right) = (Vec::new(), Vec::new());
            renderer.render(&pose, &st.instruments, &mut left, &mut right);
            let truth = crate::camera::truth(cam, &pose, &st.instruments);
            let visible = crate::camera::tip_shown(
                renderer.left_marker_owner(),
                cam,
                st.of_interest,
                truth.get(st.of_interest).copied().flatten(),
                min_px,
            );
            let frame = StereoFrame {
                frame_id: i as u32 + 1,
                timestamp_us: 0,
                width: cam.width,
                height: cam.height,
                left,
                right,
            };
            (frame, visible)
        })
        .collect()
}

/// Runs `frames` cycles of `cfg`'s controller over `rendered` (cycled; each frame's id and
/// time are set in place) at the scenario's frame rate; `visible[i]` says whether frame `i`
/// shows the tip.
pub fn run(
    cfg: &ScenarioConfig,
    rendered: &mut [StereoFrame],
    visible: &[bool],
    frames: u32,
) -> Result<CycleBench, crate::HilError> {
    use crate::HilError;
    let n_rendered = rendered.len();
    let (width, height) = rendered
        .first()
        .map(|f| (f.width, f.height))
        .ok_or_else(|| HilError::invalid("frames", 0, "at least one rendered frame"))?;
    let period_us = cfg.frame_period_us().round() as u64;
    let mut ctl = FirmwareController::new(cfg).map_err(|e| HilError::controller("configure", e))?;
    let mut arm = [0u8; MAX_WIRE_LEN];
    let n = encode(&Message::Console(ConsoleCommand::Arm), 0, &mut arm)
        .map_err(|e| HilError::controller("encode ARM", format!("{e:?}")))?;
    let (mut robot_tx, mut console_tx) = (Vec::with_capacity(256), Vec::with_capacity(4096));
    let mut times = Vec::with_capacity(frames as usize);
    let mut dec = FrameDecoder::<CONTROL_LINK_ENCODED_LEN>::new();
    let mut tip_valid_cycles = 0u32;
    let mut tip_visible_cycles = 0u32;
    let mut dense_refresh_frames = 0u32;
    for i in 0..frames {
        tip_visible_cycles += u32::from(visible.get(i as usize % n_rendered) == Some(&true));
        let frame = &mut rendered[i as usize % n_rendered];
        let now = u64::from(i) * period_us;
        frame.frame_id = i + 1;
        frame.timestamp_us = now;
        robot_tx.clear();
        console_tx.clear();
        let console: &[u8] = if i == 0 { &arm[..n] } else { &[] };
        let t0 = Instant::now();
        let rx = LinkBytes {
            console,
            ..LinkBytes::default()
        };
        ctl.poll(now, rx, &mut robot_tx);
        let out = Outgoing {
            robot: &mut robot_tx,
            console: &mut console_tx,
        };
        ctl.cycle(now, Some(&*frame), out);
        times.push(t0.elapsed().as_secs_f64() * 1e3);
        if let Some(age) = ctl.node().controller.dense_map_age_frames() {
            dense_refresh_frames = dense_refresh_frames.max(age);
        }
        dec.for_each_frame(&console_tx, |r| {
            if let Ok(frame) = r
                && let Ok(Message::Controller(ControllerMessage::Telemetry(t))) =
                    Message::parse(&frame)
            {
                tip_valid_cycles += u32::from(t.flags.contains(TelemetryFlags::TIP_VALID));
            }
        });
    }
    times.sort_by(f64::total_cmp);
    let pick = |q: f64| times[((times.len() - 1) as f64 * q).round() as usize];
    Ok(CycleBench {
        frames,
        median_ms: pick(0.5),
        p99_ms: pick(0.99),
        max_ms: times.last().copied().unwrap_or(0.0),
        eye_width: width,
        eye_height: height,
        tip_valid_cycles,
        tip_visible_cycles,
        dense_refresh_frames,
    })
}
