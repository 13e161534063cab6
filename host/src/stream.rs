//! `autoscope stream`: sends stereo frames to the controller over the protocol's frame stream
//! (FRAME_HEADER, FRAME_CHUNKs, FRAME_END) on a TCP connection, paced at a frame rate.

use std::fs::File;
use std::io::{self, BufWriter, IsTerminal, Read, Seek, SeekFrom, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use autoscope_protocol::stream::{
    FrameChunk, FrameEnd, FrameHeader, Layout, MAX_CHUNK_DATA, MAX_DIMENSION, PixelFormat,
    StreamMessage, frame_checksum,
};
use autoscope_protocol::{MAX_WIRE_LEN, Message, encode};
use clap::{Args, ValueEnum};

use crate::image_io::load_rgb;
use crate::video::VideoReader;
use crate::{Failure, SplitMix64};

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
pub fn parse_size(s: &str) -> Result<(u16, u16), String> {
    let (w, h) = s
        .split_once(['x', 'X'])
        .ok_or_else(|| format!("expected WxH (e.g. 960x540), got {s:?}"))?;
    let dim = |v: &str| {
        v.trim()
            .parse::<u16>()
            .ok()
            .filter(|d| (1..=MAX_DIMENSION).contains(d))
            .ok_or_else(|| format!("{v:?} is not a size 1..={MAX_DIMENSION}"))
    };
    Ok((dim(w)?, dim(h)?))
}

/// Where frames come from.
#[derive(Debug)]
pub enum Source {
    /// Left/right PNG pairs, sent as `Separate`.
    Pairs(Vec<(PathBuf, PathBuf)>),
    /// Side-by-side PNGs.
    SideBySide(Vec<PathBuf>),
    /// A raw RGB8 file.
    Raw {
        /// The file.
        file: File,
        /// Its path.
        path: PathBuf,
        /// Size of one view.
        view: (u16, u16),
        /// Layout.
        layout: RawLayout,
        /// Frames in the file.
        frames: u64,
    },
}

/// One frame ready to send.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SourceFrame {
    /// Width as carried in FRAME_HEADER (whole image for side-by-side, one view otherwise).
    pub width: u16,
    /// Height.
    pub height: u16,
    /// Layout.
    pub layout: Layout,
    /// The payload.
    pub pixels: Vec<u8>,
}

fn pngs_in(dir: &Path) -> Result<Vec<PathBuf>, Failure> {
    let entries =
        std::fs::read_dir(dir).map_err(|e| Failure::BadInput(format!("{}: {e}", dir.display())))?;
    let mut out: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file() && p.extension().is_some_and(|x| x.eq_ignore_ascii_case("png")))
        .collect();
    out.sort();
    Ok(out)
}

fn dimension(v: usize, what: &str, path: &Path) -> Result<u16, Failure> {
    u16::try_from(v)
        .ok()
        .filter(|d| (1..=MAX_DIMENSION).contains(d))
        .ok_or_else(|| {
            Failure::BadInput(format!(
                "{}: {what} {v} is outside 1..={MAX_DIMENSION}",
                path.display()
            ))
        })
}

impl Source {
    /// Finds the frames at `path` (see [`StreamArgs`]).
    pub fn open(path: &Path, size: Option<(u16, u16)>, layout: RawLayout) -> Result<Self, Failure> {
        let meta = std::fs::metadata(path)
            .map_err(|e| Failure::BadInput(format!("{}: {e}", path.display())))?;
        if meta.is_file() {
            let view = size.ok_or_else(|| {
                Failure::BadInput(format!(
                    "{} is a raw video file: give the size of one view with --size WxH",
                    path.display()
                ))
            })?;
            let views = 2u64;
            let frame_len = views * u64::from(view.0) * u64::from(view.1) * 3;
            if meta.len() == 0 || meta.len() % frame_len != 0 {
                return Err(Failure::BadInput(format!(
                    "{}: {} bytes is not a whole number of {}x{} stereo RGB frames ({frame_len} bytes each)",
                    path.display(),
                    meta.len(),
                    view.0,
                    view.1
                )));
            }
            if layout == RawLayout::Sbs && u32::from(view.0) * 2 > u32::from(MAX_DIMENSION) {
                return Err(Failure::BadInput(format!(
                    "side-by-side width {} exceeds {MAX_DIMENSION}",
                    u32::from(view.0) * 2
                )));
            }
            let file = File::open(path)
                .map_err(|e| Failure::BadInput(format!("{}: {e}", path.display())))?;
            return Ok(Self::Raw {
                file,
                path: path.to_path_buf(),
                view,
                layout,
                frames: meta.len() / frame_len,
            });
        }
        let (left, right) = (path.join("left"), path.join("right"));
        if left.is_dir() && right.is_dir() {
            let l = pngs_in(&left)?;
            let r = pngs_in(&right)?;
            if l.len() != r.len() {
                return Err(Failure::BadInput(format!(
                    "{}: {} left and {} right images",
                    path.display(),
                    l.len(),
                    r.len()
                )));
            }
            for (a, b) in l.iter().zip(&r) {
                if a.file_name() != b.file_name() {
                    return Err(Failure::BadInput(format!(
                        "{} has no partner named {:?} in right/",
                        a.display(),
                        a.file_name().unwrap_or_default()
                    )));
                }
            }
            if l.is_empty() {
                return Err(Failure::BadInput(format!(
                    "{}: left/ holds no PNG",
                    path.display()
                )));
            }
            return Ok(Self::Pairs(l.into_iter().zip(r).collect()));
        }
        let all = pngs_in(path)?;
        let lefts: Vec<&PathBuf> = all
            .iter()
            .filter(|p| {
                p.file_stem()
                    .and_then(|s| s.to_str())
                    .is_some_and(|s| s.ends_with("_left"))
            })
            .collect();
        if !lefts.is_empty() {
            let mut pairs = Vec::new();
            for l in lefts {
                let stem = l.file_stem().and_then(|s| s.to_str()).unwrap_or_default();
                let base = &stem[..stem.len() - "_left".len()];
                let r = l.with_file_name(format!("{base}_right.png"));
                if !r.is_file() {
                    return Err(Failure::BadInput(format!(
                        "{} has no partner {}",
                        l.display(),
                        r.display()
                    )));
                }
                pairs.push((l.clone(), r));
            }
            return Ok(Self::Pairs(pairs));
        }
        if all.is_empty() {
            return Err(Failure::BadInput(format!(
                "{}: no PNG frames (expected NAME_left.png/NAME_right.png pairs, left/ and right/ \
                 subfolders, or side-by-side PNGs)",
                path.display()
            )));
        }
        Ok(Self::SideBySide(all))
    }

    /// Frames in the source.
    pub fn len(&self) -> u64 {
        match self {
            Self::Pairs(p) => p.len() as u64,
            Self::SideBySide(p) => p.len() as u64,
            Self::Raw { frames, .. } => *frames,
        }
    }

    /// Whether the source has no frame.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Loads frame `i` (`i < len()`).
    pub fn load(&mut self, i: u64) -> Result<SourceFrame, Failure> {
        match self {
            Self::Pairs(pairs) => {
                let (lp, rp) = &pairs[i as usize];
                let l = load_rgb(lp)?;
                let r = load_rgb(rp)?;
                if (l.width, l.height) != (r.width, r.height) {
                    return Err(Failure::BadInput(format!(
                        "{} is {}x{} but {} is {}x{}",
                        lp.display(),
                        l.width,
                        l.height,
                        rp.display(),
                        r.width,
                        r.height
                    )));
                }
                let mut pixels = l.data;
                pixels.extend_from_slice(&r.data);
                Ok(SourceFrame {
                    width: dimension(l.width, "width", lp)?,
                    height: dimension(l.height, "height", lp)?,
                    layout: Layout::Separate,
                    pixels,
                })
            }
            Self::SideBySide(paths) => {
                let p = &paths[i as usize];
                let img = load_rgb(p)?;
                if img.width % 2 != 0 {
                    return Err(Failure::BadInput(format!(
                        "{}: a side-by-side image needs an even width, it is {}",
                        p.display(),
                        img.width
                    )));
                }
                Ok(SourceFrame {
                    width: dimension(img.width, "width", p)?,
                    height: dimension(img.height, "height", p)?,
                    layout: Layout::SideBySide,
                    pixels: img.data,
                })
            }
            Self::Raw {
                file,
                path,
                view,
                layout,
                ..
            } => {
                let len = 2 * usize::from(view.0) * usize::from(view.1) * 3;
                let mut pixels = vec![0u8; len];
                file.seek(SeekFrom::Start(i * len as u64))
                    .and_then(|_| file.read_exact(&mut pixels))
                    .map_err(|e| Failure::Device(format!("{}: {e}", path.display())))?;
                Ok(match layout {
                    RawLayout::Sbs => SourceFrame {
                        width: view.0 * 2,
                        height: view.1,
                        layout: Layout::SideBySide,
                        pixels,
                    },
                    RawLayout::Separate => SourceFrame {
                        width: view.0,
                        height: view.1,
                        layout: Layout::Separate,
                        pixels,
                    },
                })
            }
        }
    }
}

/// Probabilities of faults injected per chunk (smoltcp-style fault injector, for tests).
#[derive(Debug, Clone)]
pub struct Faults {
    /// A chunk is skipped.
    pub drop_chunk: f64,
    /// A chunk has one byte flipped on the wire.
    pub corrupt_chunk: f64,
    rng: SplitMix64,
}

impl Faults {
    /// Faults with these probabilities and seed.
    pub fn new(drop_chunk: f64, corrupt_chunk: f64, seed: u64) -> Self {
        Self {
            drop_chunk,
            corrupt_chunk,
            rng: SplitMix64::new(seed),
        }
    }
}

/// What the sender did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SendStats {
    /// Frames sent (header to end).
    pub frames_sent: u64,
    /// Frames skipped because the sender fell more than a frame period behind.
    pub frames_late: u64,
    /// Frames whose chunks were sabotaged by fault injection (the receiver must drop them).
    pub frames_faulted: u64,
    /// Chunks not sent (fault injection).
    pub chunks_dropped: u64,
    /// Chunks corrupted (fault injection).
    pub chunks_corrupted: u64,
    /// Bytes written to the connection.
    pub bytes: u64,
}

/// Encodes frames as FRAME_HEADER, FRAME_CHUNK..., FRAME_END onto a byte sink.
pub struct FrameSender<W: Write> {
    out: W,
    seq: u16,
    next_id: u32,
    wire: Vec<u8>,
    faults: Option<Faults>,
    /// Counters.
    pub stats: SendStats,
}

impl<W: Write> FrameSender<W> {
    /// A sender writing to `out`, with optional fault injection.
    pub fn new(out: W, faults: Option<Faults>) -> Self {
        Self {
            out,
            seq: 0,
            next_id: 0,
            wire: vec![0; MAX_WIRE_LEN],
            faults,
            stats: SendStats::default(),
        }
    }

    /// The id the next frame gets.
    pub fn next_frame_id(&self) -> u32 {
        self.next_id
    }

    fn put(&mut self, msg: &StreamMessage<'_>, corrupt: Option<u64>) -> io::Result<()> {
        let n = encode(&Message::Stream(*msg), self.seq, &mut self.wire)
            .map_err(|e| io::Error::new(io::ErrorKind::InvalidInput, e.to_string()))?;
        self.seq = self.seq.wrapping_add(1);
        if let Some(r) = corrupt {
            // Flip one bit of a byte before the delimiter, never creating a new delimiter.
            let at = (r % (n as u64 - 1)) as usize;
            let bit = 1u8 << ((r >> 32) % 8);
            let b = self.wire[at] ^ bit;
            self.wire[at] = if b == 0 { self.wire[at] ^ 0xFF } else { b };
        }
        self.out.write_all(&self.wire[..n])?;
        self.stats.bytes += n as u64;
        Ok(())
    }

    /// Sends one frame and flushes the sink.
    pub fn send(&mut self, frame: &SourceFrame, timestamp_us: u64) -> io::Result<()> {
        let header = FrameHeader {
            frame_id: self.next_id,
            width: frame.width,
            height: frame.height,
            layout: frame.layout,
            pixel_format: PixelFormat::Rgb8,
            timestamp_us,
        };
        if header.payload_len() != frame.pixels.len() {
            return Err(io::Error::new(
                io::ErrorKind::InvalidInput,
                format!(
                    "frame of {} bytes, header announces {}",
                    frame.pixels.len(),
                    header.payload_len()
                ),
            ));
        }
        self.put(&StreamMessage::Header(header), None)?;
        let mut faulted = false;
        for (k, data) in frame.pixels.chunks(MAX_CHUNK_DATA).enumerate() {
            let chunk = StreamMessage::Chunk(FrameChunk {
                frame_id: self.next_id,
                offset: (k * MAX_CHUNK_DATA) as u32,
                data,
            });
            let mut corrupt = None;
            if let Some(f) = &mut self.faults {
                if f.rng.next_f64() < f.drop_chunk {
                    self.stats.chunks_dropped += 1;
                    faulted = true;
                    continue;
                }
                if f.rng.next_f64() < f.corrupt_chunk {
                    self.stats.chunks_corrupted += 1;
                    faulted = true;
                    corrupt = Some(f.rng.next_u64());
                }
            }
            self.put(&chunk, corrupt)?;
        }
        let end = StreamMessage::End(FrameEnd {
            frame_id: self.next_id,
            checksum: frame_checksum(&frame.pixels),
        });
        self.put(&end, None)?;
        self.out.flush()?;
        self.next_id = self.next_id.wrapping_add(1);
        self.stats.frames_sent += 1;
        if faulted {
            self.stats.frames_faulted += 1;
        }
        Ok(())
    }
}

fn progress_line(done: u64, total: Option<u64>, stats: &SendStats, elapsed: f64) -> String {
    let total = total.map_or_else(|| "?".to_string(), |t| t.to_string());
    format!(
        "frame {done}/{total} | {:.1} fps | sent {} | late-dropped {} | fault-injected {} | {:.1} MB",
        stats.frames_sent as f64 / elapsed.max(1e-9),
        stats.frames_sent,
        stats.frames_late,
        stats.frames_faulted,
        stats.bytes as f64 / 1e6
    )
}

/// Runs `autoscope stream`.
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
        .map_err(Failure::BadInput)?;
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
    let show = io::stderr().is_terminal();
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
    let mut last_show = start;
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
        if show && last_show.elapsed() >= Duration::from_millis(100) {
            eprint!(
                "\r{}\x1b[K",
                progress_line(k, total, &sender.stats, start.elapsed().as_secs_f64())
            );
            last_show = Instant::now();
        }
    }
    if show {
        eprintln!();
    }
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
