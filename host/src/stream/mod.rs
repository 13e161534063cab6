//! `autoscope stream`: sends stereo frames to the controller over the protocol's frame stream
//! (FRAME_HEADER, FRAME_CHUNKs, FRAME_END) on a TCP connection, paced at a frame rate.

use std::fs::File;
use std::io::{self, BufWriter, Read, Seek, SeekFrom, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use autoscope_protocol::stream::{
    FrameChunk, FrameEnd, FrameHeader, Layout, MAX_CHUNK_DATA, MAX_DIMENSION, PixelFormat,
    StreamMessage, frame_checksum,
};
use autoscope_protocol::{MAX_WIRE_LEN, Message, encode};
use clap::{Args, ValueEnum};

use crate::Failure;
use crate::ValueError;
use crate::image_io::load_rgb;
use crate::video::VideoReader;

mod sender;
mod source;
pub use sender::*;
pub use source::*;

/// Layout of the frames in a raw RGB video file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum RawLayout {
    /// Each frame is one image 2W x H: left view, then right view, side by side in each row.
    Sbs,
    /// Each frame is the left view W x H, then the right view W x H.
    Separate,
}

/// Arguments of `autoscope stream`.
#[derive(Args, Debug, Clone)]
#[command(after_help = "Examples:\n  \
    autoscope stream --to 127.0.0.1:7000 --frames data/pairs --fps 30 --loop\n  \
    autoscope stream --to 127.0.0.1:7000 --frames video.rgb --size 960x540 --layout sbs\n\n\
SRC is a folder of NAME_left.png / NAME_right.png pairs, a folder with left/ and right/\n\
subfolders of equally named PNGs, a folder of side-by-side PNGs (left half = left view), or a raw\n\
RGB8 video file (frames back to back; --size is the size of ONE view).")]
pub struct StreamArgs {
    /// Address of the controller's frame-stream listener, HOST:PORT.
    #[arg(long)]
    pub to: String,
    /// The frames: a folder of PNGs or a raw RGB file (see below).
    #[arg(long, value_name = "SRC", required_unless_present_any = ["video", "v4l2"], conflicts_with_all = ["video", "v4l2"])]
    pub frames: Option<PathBuf>,
    /// A side-by-side stereo video (left eye | right eye; any container ffmpeg reads), sent
    /// frame by frame as side-by-side frames.
    #[arg(long, value_name = "FILE", conflicts_with = "v4l2")]
    pub video: Option<PathBuf>,
    /// A V4L2 capture device delivering side-by-side frames (e.g. /dev/video0), read through
    /// ffmpeg.
    #[arg(long, value_name = "DEVICE")]
    pub v4l2: Option<PathBuf>,
    /// The pixel format asked of the capture device.
    #[arg(long, value_enum, default_value = "yuyv")]
    pub capture_format: crate::video::CaptureFormat,
    /// Frames per second (0: as fast as the connection takes them). Default: 30 for PNG and
    /// raw frames, the video's own rate for --video, the device's for --v4l2.
    #[arg(long)]
    pub fps: Option<f64>,
    /// Start again at the first frame after the last.
    #[arg(long = "loop")]
    pub repeat: bool,
    /// Stop after this many frames (sent or dropped).
    #[arg(long)]
    pub count: Option<u64>,
    /// Size of one view of a raw video, WxH.
    #[arg(long, value_parser = parse_size)]
    pub size: Option<(u16, u16)>,
    /// Layout of a raw video.
    #[arg(long, value_enum, default_value = "sbs")]
    pub layout: RawLayout,
    /// Print the final statistics as JSON.
    #[arg(long)]
    pub json: bool,
    /// The controller's pre-shared stream key (a file): answer its authentication challenge.
    #[arg(long)]
    pub key_file: Option<PathBuf>,
    /// Fault injection (testing): probability that a chunk is not sent.
    #[arg(long, default_value_t = 0.0, hide_short_help = true)]
    pub inject_drop: f64,
    /// Fault injection (testing): probability that a chunk has one byte flipped on the wire.
    #[arg(long, default_value_t = 0.0, hide_short_help = true)]
    pub inject_corrupt: f64,
    /// Seed of the fault injection.
    #[arg(long, default_value_t = 1, hide_short_help = true)]
    pub seed: u64,
}

/// Parses `WxH` into a width and a height, each 1..=4096.
pub fn parse_size(s: &str) -> Result<(u16, u16), ValueError> {
    let (w, h) = s
        .split_once(['x', 'X'])
        .ok_or_else(|| ValueError::new("size", s, "WxH (e.g. 960x540)"))?;
    let dim = |v: &str| {
        v.trim()
            .parse::<u16>()
            .ok()
            .filter(|d| (1..=MAX_DIMENSION).contains(d))
            .ok_or_else(|| {
                ValueError::new(
                    "size",
                    s,
                    format!("WxH, each within 1..={MAX_DIMENSION}, not {v:?}"),
                )
            })
    };
    Ok((dim(w)?, dim(h)?))
}

/// Where `run` takes its frames from.
enum Input {
    /// PNG pairs, side-by-side PNGs or a raw file: random access, `len` frames.
    Files(Source),
    /// A video file or a capture device, read in order.
    Video {
        reader: Box<VideoReader>,
        /// The file, to start again with --loop (None: a device).
        file: Option<PathBuf>,
    },
}

impl Input {
    /// Frame `k` of the stream, `None` at the end (without --loop).
    fn frame(&mut self, k: u64, repeat: bool) -> Result<Option<SourceFrame>, Failure> {
        match self {
            Self::Files(source) => {
                let n = source.len();
                if !repeat && k >= n {
                    return Ok(None);
                }
                source.load(k % n).map(Some)
            }
            Self::Video { reader, file } => {
                let mut f = reader.next_frame()?;
                if f.is_none()
                    && repeat
                    && let Some(path) = file
                {
                    **reader = VideoReader::open_file(path)?;
                    f = reader.next_frame()?;
                }
                let Some(f) = f else {
                    return Ok(None);
                };
                let what = file
                    .as_deref()
                    .map_or_else(|| Path::new("capture").to_path_buf(), Path::to_path_buf);
                if f.width % 2 != 0 {
                    return Err(Failure::BadInput(format!(
                        "{}: a side-by-side frame needs an even width, it is {}",
                        what.display(),
                        f.width
                    )));
                }
                Ok(Some(SourceFrame {
                    width: dimension(f.width, "width", &what)?,
                    height: dimension(f.height, "height", &what)?,
                    layout: Layout::SideBySide,
                    pixels: f.rgb,
                }))
            }
        }
    }
}

/// Streams frames to the controller (see [`StreamArgs`]).
pub fn run(args: StreamArgs) -> Result<(), Failure> {
    let fps = match (args.fps, &args.v4l2, &args.video) {
        (Some(f), ..) => f,
        // A capture device paces itself.
        (None, Some(_), _) => 0.0,
        (None, None, Some(v)) => {
            // The video's own rate, read by opening it once.
            let mut probe = VideoReader::open_file(v)?;
            probe.next_frame()?;
            probe.fps().unwrap_or(30.0)
        }
        (None, None, None) => 30.0,
    };
    if !fps.is_finite() || fps < 0.0 {
        return Err(Failure::BadInput(format!(
            "--fps must be 0 or positive, got {fps}"
        )));
    }
    for (name, p) in [
        ("--inject-drop", args.inject_drop),
        ("--inject-corrupt", args.inject_corrupt),
    ] {
        if !(0.0..=1.0).contains(&p) {
            return Err(Failure::BadInput(format!(
                "{name} is a probability 0..=1, got {p}"
            )));
        }
    }
    let mut input = match (&args.frames, &args.video, &args.v4l2) {
        (_, Some(v), _) => Input::Video {
            reader: Box::new(VideoReader::open_file(v)?),
            file: Some(v.clone()),
        },
        (_, _, Some(dev)) => Input::Video {
            reader: Box::new(VideoReader::open_v4l2(
                dev,
                args.capture_format,
                None,
                args.fps,
            )?),
            file: None,
        },
        (Some(f), None, None) => Input::Files(Source::open(f, args.size, args.layout)?),
        (None, None, None) => {
            return Err(Failure::BadInput(
                "give the frames: --frames SRC, --video FILE or --v4l2 DEVICE".into(),
            ));
        }
    };
    let total = match (args.count, args.repeat, &input) {
        (Some(c), ..) => Some(c),
        (None, false, Input::Files(s)) => Some(s.len()),
        _ => None,
    };
    let key = args
        .key_file
        .as_deref()
        .map(autoscope_rt::stream_auth::read_key_file)
        .transpose()
        .map_err(|e| Failure::BadInput(e.to_string()))?;
    let mut stream = TcpStream::connect(&args.to)
        .map_err(|e| Failure::Device(format!("cannot connect to {}: {e}", args.to)))?;
    let _ = stream.set_nodelay(true);
    if let Some(key) = &key {
        autoscope_rt::stream_auth::client_handshake(&mut stream, key, Duration::from_secs(2))
            .map_err(|e| Failure::Device(format!("{}: {e}", args.to)))?;
    }
    let faults = (args.inject_drop > 0.0 || args.inject_corrupt > 0.0)
        .then(|| Faults::new(args.inject_drop, args.inject_corrupt, args.seed));
    let mut sender = FrameSender::new(BufWriter::with_capacity(1 << 16, stream), faults);
    let period = (fps > 0.0).then(|| Duration::from_secs_f64(1.0 / fps));
    // The progress bar (indicatif draws it only on a terminal, at most 10 times a second).
    let progress = match total {
        Some(t) => indicatif::ProgressBar::new(t),
        None => indicatif::ProgressBar::new_spinner(),
    };
    progress.set_style(
        indicatif::ProgressStyle::with_template("frame {pos}/{len} | {msg}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    // A video's clock starts at its first decoded frame: ffmpeg's start-up is not lateness.
    let first = match &mut input {
        Input::Video { .. } => match input.frame(0, args.repeat)? {
            Some(f) => Some(f),
            None => return Err(Failure::BadInput("the video has no frames".into())),
        },
        Input::Files(_) => None,
    };
    let mut first = first;
    let start = Instant::now();
    let mut last_shown = start;
    let mut k = 0u64;
    while total.is_none_or(|t| k < t) {
        if let Some(p) = period {
            let due = start + p.mul_f64(k as f64);
            let now = Instant::now();
            if now > due + p {
                // Late: a file's frame is skipped unread; a video's must be decoded to be
                // passed (its stream runs in order).
                if let Input::Video { .. } = input
                    && first.take().is_none()
                    && input.frame(k, args.repeat)?.is_none()
                {
                    break;
                }
                if let Input::Files(s) = &input
                    && !args.repeat
                    && k >= s.len()
                {
                    break;
                }
                sender.stats.frames_late += 1;
                k += 1;
                continue;
            }
            if due > now {
                std::thread::sleep(due - now);
            }
        }
        let next = match first.take() {
            Some(f) => Some(f),
            None => input.frame(k, args.repeat)?,
        };
        let Some(frame) = next else {
            break;
        };
        let ts = start.elapsed().as_micros() as u64;
        sender.send(&frame, ts).map_err(|e| {
            Failure::Device(format!(
                "connection to {} lost after {} frames: {e}",
                args.to, sender.stats.frames_sent
            ))
        })?;
        k += 1;
        // The bar is redrawn 10 times a second: the message is formatted no more often.
        if last_shown.elapsed() >= Duration::from_millis(100) {
            progress.set_position(k);
            progress.set_message(progress_line(&sender.stats, start.elapsed().as_secs_f64()));
            last_shown = Instant::now();
        }
    }
    progress.set_position(k);
    progress.set_message(progress_line(&sender.stats, start.elapsed().as_secs_f64()));
    progress.finish();
    let s = sender.stats;
    let secs = start.elapsed().as_secs_f64();
    if args.json {
        println!(
            "{}",
            serde_json::json!({
                "frames_sent": s.frames_sent,
                "frames_late_dropped": s.frames_late,
                "frames_fault_injected": s.frames_faulted,
                "chunks_dropped": s.chunks_dropped,
                "chunks_corrupted": s.chunks_corrupted,
                "bytes": s.bytes,
                "seconds": secs,
                "fps": s.frames_sent as f64 / secs.max(1e-9),
            })
        );
    } else {
        println!(
            "sent {} frames ({:.1} MB) to {} in {secs:.2} s ({:.1} fps); dropped as late (never sent): {}; \
             fault-injected: {} frames ({} chunks dropped, {} corrupted)",
            s.frames_sent,
            s.bytes as f64 / 1e6,
            args.to,
            s.frames_sent as f64 / secs.max(1e-9),
            s.frames_late,
            s.frames_faulted,
            s.chunks_dropped,
            s.chunks_corrupted
        );
    }
    Ok(())
}
