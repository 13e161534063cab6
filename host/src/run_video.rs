//! `autoscope run-video`: the firmware controller over a recorded stereo video, frame by frame
//! in the video's own time, against a virtual holder that acknowledges every command and never
//! moves (the recorded view cannot move), so the commands are those the controller would send.
//!
//! Writes `DIR/cycles.csv` (one row per frame), `DIR/annotated.mp4` (the left eye with the
//! tip, the desired view and the command) and, with `--json`, prints
//! `{"frames","tip_valid_pct","commands":{...},"ms_median"}`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use autoscope_firmware::cycle::{Controller, Frame, FrameViews, Inputs, Outputs};
use autoscope_firmware::image::Rgb8View;
use autoscope_protocol::console::{ConsoleCommand, SupervisorState};
use autoscope_protocol::robot::{Command, Reply, Status};
use autoscope_rt::RNG_STREAM;
use autoscope_rt::config::{RtConfig, controller_memory, parse_rt_config};
use clap::Args;
use rand_pcg::Pcg32;

use crate::Failure;
use crate::video::{Encoding, VideoReader, VideoWriter};

/// `autoscope run-video`.
#[derive(Args, Debug)]
pub struct RunVideoArgs {
    /// A stereo video, left eye | right eye side by side (any container ffmpeg reads).
    #[arg(long)]
    pub video: PathBuf,
    /// The runtime's configuration (`autoscope-rt --config`); `[ports]` may be left out.
    #[arg(long)]
    pub config: PathBuf,
    /// Output folder: cycles.csv and annotated.mp4.
    #[arg(long)]
    pub out: PathBuf,
    /// Print the summary as JSON.
    #[arg(long)]
    pub json: bool,
    /// Stop after this many frames.
    #[arg(long)]
    pub max_frames: Option<u64>,
    /// Do not write the annotated video.
    #[arg(long)]
    pub no_annotate: bool,
}

/// Header of `cycles.csv`.
pub const CYCLES_HEADER: &str =
    "frame,t,tip_x,tip_y,tip_d,desired_x,desired_y,desired_d,activity,command,state";

/// The wire name of a command.
pub fn command_name(c: &Command) -> &'static str {
    c.msg_type().name()
}

/// What a holder that acknowledges everything and never moves answers to `cmd`.
pub fn still_holder_replies(cmd: &Command, seq: u16) -> [Reply; 2] {
    [
        Reply::Ack {
            seq,
            acked: cmd.msg_type(),
        },
        Reply::Status(Status::standing(80_000)),
    ]
}

/// The controller clock at a frame `t` seconds into the video: the run starts 1 s in, and a
/// frame is taken 1 ms after its capture.
pub fn cycle_time_us(t_s: f64) -> u64 {
    1_000_000 + (t_s * 1e6).round().max(0.0) as u64 + FRAME_LATENCY_US
}

/// Capture-to-cycle latency of a recorded frame, us.
pub const FRAME_LATENCY_US: u64 = 1_000;

/// `cycles.csv` as it is written: the header, then one row a frame (the `csv` crate).
pub struct CyclesCsv<W: std::io::Write> {
    out: csv::Writer<W>,
    /// One field's text, reused for every field of every row.
    field: String,
}

impl<W: std::io::Write> CyclesCsv<W> {
    /// A file with its header written to `out`.
    pub fn new(out: W) -> csv::Result<Self> {
        let mut out = csv::Writer::from_writer(out);
        out.write_record(CYCLES_HEADER.split(','))?;
        Ok(Self {
            out,
            field: String::new(),
        })
    }

    /// Appends `row`: its fields in [`CYCLES_HEADER`]'s order; an invalid tip leaves its three
    /// empty.
    pub fn push(&mut self, row: &CycleRow) -> csv::Result<()> {
        self.field(format_args!("{}", row.frame))?;
        self.field(format_args!("{:.6}", row.t))?;
        for k in 0..3 {
            match row.tip {
                Some(t) => self.field(format_args!("{:.3}", t[k]))?,
                None => self.out.write_field("")?,
            }
        }
        for v in row.desired {
            self.field(format_args!("{v:.3}"))?;
        }
        self.field(format_args!("{:.4}", row.activity))?;
        self.out.write_field(row.command)?;
        self.field(format_args!("{:?}", row.state))?;
        self.out.write_record(None::<&[u8]>)
    }

    fn field(&mut self, text: std::fmt::Arguments<'_>) -> csv::Result<()> {
        use std::fmt::Write as _;
        self.field.clear();
        // Writing to a String cannot fail.
        let _ = self.field.write_fmt(text);
        self.out.write_field(&self.field)
    }

    /// Flushes and returns the writer.
    pub fn finish(self) -> std::io::Result<W> {
        self.out.into_inner().map_err(|e| e.into_error())
    }
}

/// One row of `cycles.csv`.
#[derive(Debug, Clone, PartialEq)]
pub struct CycleRow {
    /// Frame index.
    pub frame: u64,
    /// Time in the video, s.
    pub t: f64,
    /// The measured tip, if valid.
    pub tip: Option<[f32; 3]>,
    /// The desired view.
    pub desired: [f32; 3],
    /// The activity.
    pub activity: f32,
    /// The command sent this cycle.
    pub command: &'static str,
    /// The supervisor's state after the cycle.
    pub state: SupervisorState,
}

impl CycleRow {
    /// The row from a cycle's outputs.
    pub fn from_outputs(frame: u64, t: f64, out: &Outputs) -> Self {
        Self {
            frame,
            t,
            tip: out.tip,
            desired: out.desired,
            activity: out.activity.activity,
            command: command_name(&out.robot.command()),
            state: out.telemetry.state,
        }
    }
}

/// The controller stepping over side-by-side frames against the still holder.
pub struct VideoRun {
    controller: Controller<'static, Pcg32>,
    replies: Vec<Reply>,
    eye: (usize, usize),
}

/// A configuration for run-video: the runtime's, with placeholder ports if it names none.
pub fn load_config(path: &Path) -> Result<RtConfig, Failure> {
    let bad = |e: String| Failure::BadInput(format!("{}: {e}", path.display()));
    let text = std::fs::read_to_string(path).map_err(|e| bad(e.to_string()))?;
    let base = path.parent().unwrap_or(Path::new("."));
    let has_ports = text.lines().any(|l| l.trim() == "[ports]");
    let text = if has_ports {
        text
    } else {
        format!("[ports]\nrobot = \"virtual\"\nconsole = \"virtual\"\n{text}")
    };
    parse_rt_config(&text, base).map_err(|e| bad(e.to_string()))
}

impl VideoRun {
    /// A disarmed controller for `cfg` (its seed, its rectifier when calibrated).
    pub fn new(cfg: &RtConfig) -> Result<Self, Failure> {
        let mem = controller_memory(cfg);
        let c = &cfg.controller;
        let eye = (c.eye_width, c.eye_height);
        let controller = Controller::new(c.clone(), mem, Pcg32::new(cfg.seed, RNG_STREAM))
            .map_err(|e| Failure::BadInput(format!("configuration: {e}")))?;
        Ok(Self {
            controller,
            replies: Vec::new(),
            eye,
        })
    }

    /// One cycle on frame `index` at `t_s` seconds, a side-by-side RGB image of
    /// `width x height`: armed on the first frame, heartbeats after. Returns the outputs and
    /// the time the step took, ms.
    pub fn step(
        &mut self,
        index: u64,
        t_s: f64,
        sbs: &[u8],
        width: usize,
        height: usize,
    ) -> Result<(Outputs, f64), Failure> {
        let (w, h) = self.eye;
        if (width, height) != (2 * w, h) {
            return Err(Failure::BadInput(format!(
                "frame {index} is {width} x {height}; the configuration's eyes are {w} x {h}, side \
                 by side {} x {h}",
                2 * w
            )));
        }
        let (left, right) = Rgb8View::packed(sbs, width, height)
            .and_then(|v| v.split_side_by_side())
            .map_err(|e| Failure::BadInput(format!("frame {index}: {e}")))?;
        let now = cycle_time_us(t_s);
        let console: &[ConsoleCommand] = if index == 0 {
            &[ConsoleCommand::Arm]
        } else {
            &[ConsoleCommand::Heartbeat]
        };
        let started = Instant::now();
        let out = self.controller.step(
            now,
            &Inputs {
                frame: Some(Frame {
                    id: index as u32,
                    timestamp_us: now - FRAME_LATENCY_US,
                    views: FrameViews::Stereo { left, right },
                }),
                sensor: None,
                robot: &self.replies,
                console,
                horizon_us: 0,
                ..Inputs::default()
            },
        );
        let ms = started.elapsed().as_secs_f64() * 1e3;
        self.replies = still_holder_replies(&out.robot.command(), out.robot.seq()).to_vec();
        Ok((out, ms))
    }
}

/// The run's summary.
#[derive(Debug, Clone, PartialEq)]
pub struct RunSummary {
    /// Frames run.
    pub frames: u64,
    /// Frames with a valid tip, percent.
    pub tip_valid_pct: f64,
    /// Commands sent, by wire name.
    pub commands: BTreeMap<&'static str, u64>,
    /// Median step time, ms.
    pub ms_median: f64,
}

fn put(img: &mut [u8], w: usize, h: usize, x: i64, y: i64, c: [u8; 3]) {
    if x >= 0 && y >= 0 && (x as usize) < w && (y as usize) < h {
        let i = (y as usize * w + x as usize) * 3;
        img[i..i + 3].copy_from_slice(&c);
    }
}

/// Draws the tip (a green cross), the desired view (a yellow ring) and the command (an arrow
/// in the top-left corner; a red square for STOP) on the left eye, `w x h` RGB.
pub fn annotate(img: &mut [u8], w: usize, h: usize, row: &CycleRow, aspect: f32) {
    let s = (h as f32 / 1080.0 * 24.0).max(6.0);
    if let Some(t) = row.tip {
        let (x, y) = (t[0] as i64, t[1] as i64);
        for k in -(s as i64)..=(s as i64) {
            for th in -1..=1 {
                put(
                    img,
                    w,
                    h,
                    x + k / aspect.max(1.0) as i64,
                    y + th,
                    [0, 255, 0],
                );
                put(img, w, h, x + th, y + k, [0, 255, 0]);
            }
        }
    }
    let (dx, dy) = (row.desired[0], row.desired[1]);
    for k in 0..360 {
        let a = (k as f32).to_radians();
        for rr in [s * 1.5, s * 1.5 + 1.0, s * 1.5 + 2.0] {
            put(
                img,
                w,
                h,
                (dx + rr * a.cos() / aspect) as i64,
                (dy + rr * a.sin()) as i64,
                [255, 220, 0],
            );
        }
    }
    let (cx, cy, len) = (s as i64 * 2, s as i64 * 2, s as i64);
    let arrow: Option<(i64, i64)> = match row.command {
        "MOVE_LEFT" => Some((-1, 0)),
        "MOVE_RIGHT" => Some((1, 0)),
        "MOVE_UP" => Some((0, -1)),
        "MOVE_DOWN" => Some((0, 1)),
        _ => None,
    };
    match (arrow, row.command) {
        (Some((ax, ay)), _) => {
            for k in 0..len {
                for th in -2..=2 {
                    put(
                        img,
                        w,
                        h,
                        cx + ax * k + ay * th,
                        cy + ay * k + ax * th,
                        [255, 255, 255],
                    );
                }
            }
        }
        (None, "MOVE_FORWARD" | "MOVE_BACK") => {
            // Forward: a filled disc; back: a ring.
            let filled = row.command == "MOVE_FORWARD";
            for y in -len..=len {
                for x in -len..=len {
                    let r2 = x * x + y * y;
                    if r2 <= len * len && (filled || r2 >= (len - 3) * (len - 3)) {
                        put(img, w, h, cx + x, cy + y, [255, 255, 255]);
                    }
                }
            }
        }
        (None, "STOP_MANIPULATION") => {
            for y in -len / 2..=len / 2 {
                for x in -len / 2..=len / 2 {
                    put(img, w, h, cx + x, cy + y, [255, 0, 0]);
                }
            }
        }
        _ => {}
    }
}

/// Runs the controller over the video and writes the outputs.
pub fn run(a: &RunVideoArgs) -> Result<RunSummary, Failure> {
    let cfg = load_config(&a.config)?;
    let aspect = f32::from(cfg.controller.pixel_aspect.get());
    let mut reader = VideoReader::open_file(&a.video)?;
    std::fs::create_dir_all(&a.out)
        .map_err(|e| Failure::Device(format!("{}: {e}", a.out.display())))?;
    let mut run = VideoRun::new(&cfg)?;
    let path = a.out.join("cycles.csv");
    let csv_error = |e: &dyn std::fmt::Display| Failure::Device(format!("{}: {e}", path.display()));
    let file = std::fs::File::create(&path).map_err(|e| csv_error(&e))?;
    let mut csv = CyclesCsv::new(std::io::BufWriter::new(file)).map_err(|e| csv_error(&e))?;
    let mut writer: Option<VideoWriter> = None;
    let mut left = Vec::new();
    let mut times = Vec::new();
    let mut commands = BTreeMap::new();
    let mut valid = 0u64;
    let mut n = 0u64;
    while a.max_frames.is_none_or(|m| n < m) {
        let Some(f) = reader.next_frame()? else {
            break;
        };
        let (out, ms) = run.step(f.index, f.time_s, &f.rgb, f.width, f.height)?;
        let row = CycleRow::from_outputs(f.index, f.time_s, &out);
        times.push(ms);
        valid += u64::from(row.tip.is_some());
        *commands.entry(row.command).or_insert(0) += 1;
        csv.push(&row).map_err(|e| csv_error(&e))?;
        if !a.no_annotate {
            let (w, h) = (f.width / 2, f.height);
            // The left eye's rows, into one buffer reused frame after frame.
            left.clear();
            for r in f.rgb.chunks_exact(f.width * 3) {
                left.extend_from_slice(&r[..w * 3]);
            }
            annotate(&mut left, w, h, &row, aspect);
            if writer.is_none() {
                let fps = reader.fps().unwrap_or(30.0);
                writer = Some(VideoWriter::create(
                    &a.out.join("annotated.mp4"),
                    w,
                    h,
                    fps,
                    Encoding::H264 { crf: 23 },
                )?);
            }
            if let Some(wr) = writer.as_mut() {
                wr.write(&left)?;
            }
        }
        n += 1;
    }
    if let Some(wr) = writer {
        wr.finish()?;
    }
    csv.finish().map_err(|e| csv_error(&e))?;
    times.sort_by(f64::total_cmp);
    let ms_median = times.get(times.len() / 2).copied().unwrap_or(0.0);
    Ok(RunSummary {
        frames: n,
        tip_valid_pct: crate::percent(valid, n),
        commands,
        ms_median,
    })
}

/// The summary as the JSON.
pub fn summary_json(s: &RunSummary) -> serde_json::Value {
    serde_json::json!({
        "frames": s.frames,
        "tip_valid_pct": s.tip_valid_pct,
        "commands": s.commands,
        "ms_median": s.ms_median,
    })
}
