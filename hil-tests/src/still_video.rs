//! Recorded-video stand-ins: a scenario's instruments filmed by a scope that never moves (the
//! view of a recorded video cannot react to the controller), as side-by-side frames with the
//! ground truth of every tip; and the controller run over such frames in process, through its
//! wire protocol, against a holder that acknowledges every command and stays put.
//!
//! `autoscope-hil render-video` writes the frames as a video with a truth CSV;
//! `autoscope run-video` runs the controller over the video. The in-process run here is the
//! reference that run-video's cycles are checked against (tests/run_video.rs).

use autoscope_firmware::cycle::{Controller, Frame, FrameViews};
use autoscope_firmware::image::Rgb8View;
use autoscope_firmware::node::{CONSOLE_TX_LEN, LinkBytes, Node, ROBOT_TX_LEN};
use autoscope_host::run_video::{CycleRow, FRAME_LATENCY_US, cycle_time_us, still_holder_replies};
use autoscope_protocol::console::ConsoleCommand;
use autoscope_protocol::{MAX_WIRE_LEN, Message, encode};
use autoscope_rt::RNG_STREAM;
use autoscope_rt::config::{RtConfig, controller_memory};
use rand_pcg::Pcg32;

use crate::HilError;
use crate::camera::{
    InstrumentTruth, ScopePose, StereoRenderer, exposure_moments, side_by_side, tip_shown, truth,
};
use crate::robot::RobotEmulator;
use crate::scenario::ScenarioConfig;
use crate::surgeon::{SurgeonScript, TISSUE_Z};

/// The truth of one instrument's tip in one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TipTruth {
    /// Instrument index.
    pub instrument: usize,
    /// Whether it is the instrument of interest.
    pub of_interest: bool,
    /// The tip in the (rectified) left view and its disparity.
    pub truth: InstrumentTruth,
    /// Whether the frame shows the tip (enough of its marker is visible near it).
    pub shown: bool,
}

/// One side-by-side frame.
#[derive(Debug, Clone)]
pub struct StillFrame {
    /// Index from 0.
    pub index: u64,
    /// Time, s.
    pub t_s: f64,
    /// Width of the side-by-side image (two eyes).
    pub width: usize,
    /// Height.
    pub height: usize,
    /// `width * height * 3` bytes, left eye | right eye.
    pub sbs: Vec<u8>,
    /// Every instrument in front of the camera.
    pub tips: Vec<TipTruth>,
}

/// A scenario filmed from the robot's initial pose.
pub struct StillVideo {
    cfg: ScenarioConfig,
    script: SurgeonScript,
    renderer: StereoRenderer,
    pose: ScopePose,
    fps: f64,
    frames: u64,
    next: u64,
    min_marker_px: u32,
}

impl StillVideo {
    /// `cfg`'s scenario (its camera, lens, seed and length) at `fps` frames a second.
    pub fn new(cfg: &ScenarioConfig, fps: f64) -> Self {
        let script = match cfg.schedule() {
            Some(s) => SurgeonScript::procedure(s, cfg.seconds, cfg.seed),
            None => SurgeonScript::new(cfg.kind, cfg.seconds, cfg.seed),
        };
        let renderer = StereoRenderer::new(cfg.camera.clone(), cfg.seed, TISSUE_Z);
        let p = RobotEmulator::new(cfg.robot.clone()).pose();
        let min_marker_px = crate::controller::firmware_config(cfg)
            .track
            .area_bounds(cfg.camera.width * cfg.camera.height)
            .0;
        Self {
            cfg: cfg.clone(),
            script,
            renderer,
            pose: ScopePose::from_joints(p[0], p[1], p[2]),
            fps,
            frames: (cfg.seconds * fps).floor() as u64,
            next: 0,
            min_marker_px,
        }
    }

    /// Frames in the video.
    pub fn len(&self) -> u64 {
        self.frames
    }

    /// Whether the video has no frame.
    pub fn is_empty(&self) -> bool {
        self.frames == 0
    }

    /// The next frame, `None` after the last.
    pub fn next_frame(&mut self) -> Option<StillFrame> {
        if self.next >= self.frames {
            return None;
        }
        let index = self.next;
        self.next += 1;
        let t_s = index as f64 / self.fps;
        let cam = &self.cfg.camera;
        let state = self.script.at(t_s);
        let script = &self.script;
        let pose = self.pose;
        let moments = exposure_moments(cam, t_s, |_| pose, |ts| script.at(ts).instruments);
        let (mut left, mut right) = (Vec::new(), Vec::new());
        self.renderer
            .render_exposure(&moments, &mut left, &mut right);
        let truths = truth(cam, &self.pose, &state.instruments);
        let tips = truths
            .iter()
            .enumerate()
            .filter_map(|(k, t)| {
                let g = (*t)?;
                Some(TipTruth {
                    instrument: k,
                    of_interest: k == state.of_interest,
                    truth: g,
                    shown: tip_shown(
                        self.renderer.left_marker_owner(),
                        cam,
                        k,
                        Some(g),
                        self.min_marker_px,
                    ),
                })
            })
            .collect();
        Some(StillFrame {
            index,
            t_s,
            width: 2 * cam.width,
            height: cam.height,
            sbs: side_by_side(&left, &right, cam.width, cam.height),
            tips,
        })
    }
}

/// Header of the truth CSV `render-video` writes.
pub const TRUTH_HEADER: &str = "frame,t,instrument,of_interest,x,y,d,shown";

/// The truth CSV records of a frame, one per instrument, in [`TRUTH_HEADER`]'s order.
pub fn truth_records(f: &StillFrame) -> impl Iterator<Item = [String; 8]> + '_ {
    f.tips.iter().map(|t| {
        [
            f.index.to_string(),
            format!("{:.6}", f.t_s),
            t.instrument.to_string(),
            u8::from(t.of_interest).to_string(),
            format!("{:.3}", t.truth.x),
            format!("{:.3}", t.truth.y),
            format!("{:.3}", t.truth.disparity),
            u8::from(t.shown).to_string(),
        ]
    })
}

/// The controller over side-by-side frames in process: a [`Node`] fed wire bytes (the console
/// arms it on the first frame and sends heartbeats after; a holder acknowledges every command,
/// reports a still pose and never moves), at the video clock of `run-video`.
pub struct InProcessRun {
    node: Node<'static, Pcg32>,
    robot_rx: Vec<u8>,
    robot_buf: Vec<u8>,
    console_buf: Vec<u8>,
    seq: u16,
    eye: (usize, usize),
}

impl InProcessRun {
    /// The controller for `cfg` (its seed, its rectifier when calibrated).
    pub fn new(cfg: &RtConfig) -> Result<Self, HilError> {
        let c = &cfg.controller;
        let ctl = Controller::new(
            c.clone(),
            controller_memory(cfg),
            Pcg32::new(cfg.seed, RNG_STREAM),
        )
        .map_err(|e| HilError::controller("configure", e))?;
        Ok(Self {
            node: Node::new(ctl),
            robot_rx: Vec::new(),
            robot_buf: vec![0; ROBOT_TX_LEN.max(MAX_WIRE_LEN)],
            console_buf: vec![0; CONSOLE_TX_LEN],
            seq: 0,
            eye: (c.eye_width, c.eye_height),
        })
    }

    fn wire(&mut self, msg: &Message<'_>, out: &mut Vec<u8>) -> Result<(), HilError> {
        let mut buf = [0u8; MAX_WIRE_LEN];
        self.seq = self.seq.wrapping_add(1);
        let n = encode(msg, self.seq, &mut buf)
            .map_err(|e| HilError::controller("encode a message", format!("{e:?}")))?;
        out.extend_from_slice(&buf[..n]);
        Ok(())
    }

    /// One cycle on frame `index` at `t_s`.
    pub fn step(&mut self, index: u64, t_s: f64, sbs: &[u8]) -> Result<CycleRow, HilError> {
        let (w, h) = self.eye;
        let (left, right) = Rgb8View::packed(sbs, 2 * w, h)
            .and_then(|v| v.split_side_by_side())
            .map_err(|e| {
                HilError::invalid(
                    format!("frame {index}"),
                    format!("{} bytes", sbs.len()),
                    format!("a {} x {h} side-by-side RGB image ({e})", 2 * w),
                )
            })?;
        let mut console = Vec::new();
        let cmd = if index == 0 {
            ConsoleCommand::Arm
        } else {
            ConsoleCommand::Heartbeat
        };
        self.wire(&Message::Console(cmd), &mut console)?;
        let now = cycle_time_us(t_s);
        let robot_rx = std::mem::take(&mut self.robot_rx);
        let out = self.node.cycle(
            now,
            Some(Frame {
                id: index as u32,
                timestamp_us: now - FRAME_LATENCY_US,
                views: FrameViews::Stereo { left, right },
            }),
            LinkBytes {
                robot: &robot_rx,
                sensor: &[],
                console: &console,
            },
            0,
            &mut self.robot_buf,
            &mut self.console_buf,
        );
        let sent = out.outputs.robot;
        let mut replies = Vec::new();
        for r in still_holder_replies(&sent.command(), sent.seq()) {
            self.wire(&Message::RobotReply(r), &mut replies)?;
        }
        self.robot_rx = replies;
        Ok(CycleRow::from_outputs(index, t_s, &out.outputs))
    }
}

/// Renders `cfg`'s scenario with the FHD side-by-side camera (through `calibration`, if
/// given) into a video at `out` and its truth CSV at `truth`; returns the frames written.
pub fn write_video(
    mut cfg: ScenarioConfig,
    calibration: Option<&std::path::Path>,
    fps: f64,
    out: &std::path::Path,
    truth: &std::path::Path,
    encoding: autoscope_host::video::Encoding,
) -> Result<u64, HilError> {
    if !(fps.is_finite() && (1.0..=240.0).contains(&fps)) {
        return Err(HilError::invalid("--fps", fps, "1..=240"));
    }
    cfg.camera = crate::camera::CameraConfig::benchmark();
    if let Some(path) = calibration {
        cfg.camera = crate::lens::load_onto(&cfg.camera, path)?;
    }
    let mut video = StillVideo::new(&cfg, fps);
    let (w, h) = (2 * cfg.camera.width, cfg.camera.height);
    let mut writer = autoscope_host::video::VideoWriter::create(out, w, h, fps, encoding)
        .map_err(|e| HilError::file("create the video", out, e))?;
    let mut csv = csv::Writer::from_path(truth).map_err(|e| HilError::file("create", truth, e))?;
    let csv_error = |e: csv::Error| HilError::file("write", truth, e);
    csv.write_record(TRUTH_HEADER.split(','))
        .map_err(csv_error)?;
    let mut n = 0;
    while let Some(f) = video.next_frame() {
        writer
            .write(&f.sbs)
            .map_err(|e| HilError::file("write the video", out, e))?;
        for r in truth_records(&f) {
            csv.write_record(r).map_err(csv_error)?;
        }
        n += 1;
    }
    writer
        .finish()
        .map_err(|e| HilError::file("finish the video", out, e))?;
    csv.flush().map_err(|e| HilError::file("write", truth, e))?;
    Ok(n)
}

/// How the tips of `cycles.csv` compare with a truth CSV.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct VideoScore {
    /// Rows of cycles.csv.
    pub frames: u64,
    /// Frames showing at least one tip.
    pub frames_showing_a_tip: u64,
    /// Frames whose reported tip lies within the tolerance of a shown true tip, percent of all
    /// frames.
    pub tip_within_pct: f64,
    /// The same frames, percent of the frames showing a tip: what the tracker got right of
    /// what it could see (a frame whose tips are all out of view counts in `tip_within_pct`
    /// as a miss and not here).
    pub tip_within_shown_pct: f64,
    /// The tolerance, px (view pixels).
    pub tolerance_px: f64,
    /// Median and 95th percentile of the distance to the nearest shown true tip, px.
    pub error_median_px: f64,
    /// 95th percentile.
    pub error_p95_px: f64,
    /// Median of the reported minus the true disparity of that tip, px.
    pub disparity_error_median_px: f64,
    /// 95th percentile of the absolute disparity error, px.
    pub disparity_error_abs_p95_px: f64,
}

/// The rows of a CSV text after its header (the `csv` crate; a row of another length is
/// kept for the caller to refuse with its line).
fn csv_rows(text: &str, what: &'static str) -> Result<Vec<Vec<String>>, HilError> {
    if text.trim().is_empty() {
        return Err(HilError::invalid(
            what,
            "an empty file",
            "a header and one row a frame",
        ));
    }
    csv::ReaderBuilder::new()
        .flexible(true)
        .from_reader(text.as_bytes())
        .records()
        .map(|r| {
            let r = r.map_err(|e| HilError::invalid(what, e, "a CSV file"))?;
            Ok(r.iter().map(str::to_string).collect())
        })
        .collect()
}

/// Scores run-video's `cycles.csv` against render-video's truth CSV.
pub fn score_video(
    truth_csv: &str,
    cycles_csv: &str,
    tolerance_px: f64,
) -> Result<VideoScore, HilError> {
    let num = |v: &str, what: &str| {
        v.trim()
            .parse::<f64>()
            .map_err(|_| HilError::invalid(what, format!("{v:?}"), "a number"))
    };
    let mut truth: std::collections::BTreeMap<u64, Vec<[f64; 3]>> = Default::default();
    for r in csv_rows(truth_csv, "truth")? {
        if r.len() != 8 {
            return Err(HilError::invalid(
                "truth row",
                format!("{} fields", r.len()),
                format!("8 ({TRUTH_HEADER})"),
            ));
        }
        if r[7].trim() == "1" {
            truth
                .entry(num(&r[0], "truth frame")? as u64)
                .or_default()
                .push([num(&r[4], "x")?, num(&r[5], "y")?, num(&r[6], "d")?]);
        }
    }
    let rows = csv_rows(cycles_csv, "cycles")?;
    let (mut within, mut showing) = (0u64, 0u64);
    let (mut errors, mut disp) = (Vec::new(), Vec::new());
    for r in &rows {
        if r.len() != 11 {
            return Err(HilError::invalid(
                "cycles row",
                format!("{} fields", r.len()),
                "11 (cycles.csv's columns)",
            ));
        }
        let frame = num(&r[0], "frame")? as u64;
        let Some(tips) = truth.get(&frame) else {
            continue;
        };
        showing += 1;
        if r[2].is_empty() {
            continue;
        }
        let (x, y, d) = (
            num(&r[2], "tip_x")?,
            num(&r[3], "tip_y")?,
            num(&r[4], "tip_d")?,
        );
        let (e, t) = tips
            .iter()
            .map(|t| ((x - t[0]).hypot(y - t[1]), t))
            .min_by(|a, b| a.0.total_cmp(&b.0))
            .ok_or_else(|| HilError::invalid("truth frame", frame, "at least one tip"))?;
        within += u64::from(e <= tolerance_px);
        errors.push(e);
        disp.push(d - t[2]);
    }
    let q = |v: &mut Vec<f64>, p: f64| {
        v.sort_by(f64::total_cmp);
        v.get(((v.len() as f64 - 1.0) * p).round() as usize)
            .copied()
            .unwrap_or(f64::NAN)
    };
    let frames = rows.len() as u64;
    Ok(VideoScore {
        frames,
        frames_showing_a_tip: showing,
        tip_within_pct: autoscope_host::percent(within, frames),
        tip_within_shown_pct: autoscope_host::percent(within, showing),
        tolerance_px,
        error_median_px: q(&mut errors, 0.5),
        error_p95_px: q(&mut errors, 0.95),
        disparity_error_median_px: q(&mut disp, 0.5),
        disparity_error_abs_p95_px: q(&mut disp.iter().map(|d| d.abs()).collect(), 0.95),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_score_counts_misses_over_all_frames_and_over_the_frames_showing_a_tip() {
        // Four frames: within, 10 px off, no tip shown (and none reported), within.
        let truth = format!(
            "{TRUTH_HEADER}\n0,0,0,1,100,100,40,1\n1,0.03,0,1,200,100,40,1\n\
             2,0.07,0,1,900,100,40,0\n3,0.1,0,1,300,100,40,1\n"
        );
        let head = "frame,t,tip_x,tip_y,tip_d,desired_x,desired_y,desired_d,activity,command,state";
        let cycles = format!(
            "{head}\n0,0,101,100,41,0,0,0,1,STOP,Tracking\n1,0.03,210,100,40,0,0,0,1,STOP,Tracking\n\
             2,0.07,,,,0,0,0,1,STOP,Holding\n3,0.1,300,102,37,0,0,0,1,STOP,Tracking\n"
        );
        let s = score_video(&truth, &cycles, 3.0).unwrap();
        assert_eq!((s.frames, s.frames_showing_a_tip), (4, 3));
        assert_eq!(s.tip_within_pct, 50.0);
        assert!((s.tip_within_shown_pct - 200.0 / 3.0).abs() < 1e-9, "{s:?}");
        assert_eq!((s.error_median_px, s.disparity_error_median_px), (2.0, 0.0));
        // Disparity errors +1, 0, -3: the absolute 95th percentile is 3 (the signed one, 1).
        assert_eq!(s.disparity_error_abs_p95_px, 3.0);
    }
}
