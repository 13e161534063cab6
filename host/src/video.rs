//! Video in and out through the system's ffmpeg (driven by the `ffmpeg-sidecar` crate): any
//! container ffmpeg reads, V4L2 capture devices (YUYV or MJPEG, as capture cards deliver FHD
//! side-by-side), and encoded output. Frames cross the pipe as packed RGB24.
//!
//! No codec is written here: ffmpeg decodes and encodes, so the same code reads an MP4 from a
//! recorded session and a capture card's MJPEG stream.

use std::io::Write;
use std::path::Path;
use std::process::ChildStdin;

use ffmpeg_sidecar::child::FfmpegChild;
use ffmpeg_sidecar::command::FfmpegCommand;
use ffmpeg_sidecar::event::{FfmpegEvent, LogLevel};
use ffmpeg_sidecar::iter::FfmpegIterator;

use crate::Failure;

/// One decoded frame.
#[derive(Debug, Clone)]
pub struct VideoFrame {
    /// Index from 0.
    pub index: u64,
    /// Time in the video, seconds (frame index over the stream's rate).
    pub time_s: f64,
    /// Width.
    pub width: usize,
    /// Height.
    pub height: usize,
    /// `width * height * 3` bytes of RGB.
    pub rgb: Vec<u8>,
}

/// The pixel format a V4L2 device is asked for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum CaptureFormat {
    /// Packed YUV 4:2:2 (uncompressed capture cards).
    Yuyv,
    /// Motion JPEG.
    Mjpeg,
}

/// A video source read frame by frame.
pub struct VideoReader {
    child: FfmpegChild,
    events: FfmpegIterator,
    what: String,
    fps: Option<f64>,
    errors: Vec<String>,
    next: u64,
}

fn no_ffmpeg(what: &str, e: impl std::fmt::Display) -> Failure {
    Failure::Device(format!(
        "{what}: cannot start ffmpeg ({e}); install it (Debian: apt-get install ffmpeg)"
    ))
}

impl VideoReader {
    /// Opens a video file.
    pub fn open_file(path: &Path) -> Result<Self, Failure> {
        if !path.is_file() {
            return Err(Failure::BadInput(format!(
                "{}: no such video file",
                path.display()
            )));
        }
        let mut cmd = FfmpegCommand::new();
        cmd.hide_banner().input(path.as_os_str()).rawvideo();
        Self::spawn(cmd, path.display().to_string())
    }

    /// Opens a V4L2 capture device (`/dev/videoN`), asking for `format` at `size` and `fps`
    /// when given.
    pub fn open_v4l2(
        device: &Path,
        format: CaptureFormat,
        size: Option<(u16, u16)>,
        fps: Option<f64>,
    ) -> Result<Self, Failure> {
        if !device.exists() {
            return Err(Failure::Device(format!(
                "{}: no such capture device (is the card plugged in?)",
                device.display()
            )));
        }
        let mut cmd = FfmpegCommand::new();
        cmd.hide_banner().format("v4l2").args([
            "-input_format",
            match format {
                CaptureFormat::Yuyv => "yuyv422",
                CaptureFormat::Mjpeg => "mjpeg",
            },
        ]);
        if let Some((w, h)) = size {
            cmd.args(["-video_size", &format!("{w}x{h}")]);
        }
        if let Some(f) = fps {
            cmd.args(["-framerate", &format!("{f}")]);
        }
        cmd.input(device.as_os_str()).rawvideo();
        Self::spawn(cmd, device.display().to_string())
    }

    fn spawn(mut cmd: FfmpegCommand, what: String) -> Result<Self, Failure> {
        let mut child = cmd.spawn().map_err(|e| no_ffmpeg(&what, e))?;
        let events = child.iter().map_err(|e| no_ffmpeg(&what, e))?;
        Ok(Self {
            child,
            events,
            what,
            fps: None,
            errors: Vec::new(),
            next: 0,
        })
    }

    /// The stream's frame rate, once known (after the first frame).
    pub fn fps(&self) -> Option<f64> {
        self.fps
    }

    /// The next frame, `None` at the end; a source ffmpeg could not read is an error that
    /// quotes ffmpeg.
    pub fn next_frame(&mut self) -> Result<Option<VideoFrame>, Failure> {
        for event in self.events.by_ref() {
            match event {
                FfmpegEvent::ParsedInputStream(s) => {
                    if let Some(v) = s.video_data()
                        && v.fps > 0.0
                    {
                        self.fps.get_or_insert(f64::from(v.fps));
                    }
                }
                FfmpegEvent::Log(LogLevel::Error | LogLevel::Fatal, m) => self.errors.push(m),
                FfmpegEvent::Error(m) => self.errors.push(m),
                FfmpegEvent::OutputFrame(f) => {
                    let (w, h) = (f.width as usize, f.height as usize);
                    if f.data.len() != w * h * 3 {
                        return Err(Failure::BadInput(format!(
                            "{}: frame {} has {} bytes, not {w} x {h} RGB",
                            self.what,
                            self.next,
                            f.data.len()
                        )));
                    }
                    let index = self.next;
                    self.next += 1;
                    let time_s = match self.fps {
                        Some(fps) => index as f64 / fps,
                        None => f64::from(f.timestamp),
                    };
                    return Ok(Some(VideoFrame {
                        index,
                        time_s,
                        width: w,
                        height: h,
                        rgb: f.data,
                    }));
                }
                _ => {}
            }
        }
        let status = self.child.wait().ok();
        let failed = status.is_some_and(|s| !s.success());
        if self.next == 0 || failed {
            let why = if self.errors.is_empty() {
                "no video frames".to_string()
            } else {
                self.errors.join("; ")
            };
            return Err(Failure::BadInput(format!(
                "{}: ffmpeg could not read it after {} frames: {why}",
                self.what, self.next
            )));
        }
        Ok(None)
    }
}

impl Drop for VideoReader {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// How output video is encoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Encoding {
    /// H.264 at a constant quality (`-crf`), what a person watches.
    H264 {
        /// Constant rate factor, 0..=51 (0 lossless).
        crf: u8,
    },
    /// H.264 at a constant quality with x264's `veryfast` preset: several times cheaper to
    /// encode than the default preset, for output written at video rate beside other work.
    H264Fast {
        /// Constant rate factor, 0..=51 (0 lossless).
        crf: u8,
    },
    /// Lossless RGB (FFV1 in Matroska), for frames that must come back bit for bit.
    Lossless,
}

/// A video being written.
pub struct VideoWriter {
    child: FfmpegChild,
    stdin: Option<ChildStdin>,
    what: String,
    frame_len: usize,
}

impl VideoWriter {
    /// Starts writing `path` (overwritten) at `width x height` RGB, `fps` frames a second.
    pub fn create(
        path: &Path,
        width: usize,
        height: usize,
        fps: f64,
        encoding: Encoding,
    ) -> Result<Self, Failure> {
        let what = path.display().to_string();
        if !(fps.is_finite() && fps > 0.0) {
            return Err(Failure::BadInput(format!("{what}: frame rate {fps}")));
        }
        let mut cmd = FfmpegCommand::new();
        cmd.hide_banner()
            .args(["-loglevel", "error", "-nostats"])
            .format("rawvideo")
            .pix_fmt("rgb24")
            .size(width as u32, height as u32)
            .rate(fps as f32)
            .input("-");
        match encoding {
            Encoding::H264 { crf } => {
                cmd.codec_video("libx264")
                    .crf(u32::from(crf))
                    .pix_fmt("yuv420p");
            }
            Encoding::H264Fast { crf } => {
                cmd.codec_video("libx264")
                    .args(["-preset", "veryfast"])
                    .crf(u32::from(crf))
                    .pix_fmt("yuv420p");
            }
            Encoding::Lossless => {
                cmd.codec_video("ffv1").pix_fmt("bgr0");
            }
        }
        cmd.overwrite().output(path.as_os_str());
        let mut child = cmd.spawn().map_err(|e| no_ffmpeg(&what, e))?;
        let stdin = child.take_stdin();
        Ok(Self {
            child,
            stdin,
            what,
            frame_len: width * height * 3,
        })
    }

    /// Appends one frame (`width * height * 3` bytes of RGB).
    pub fn write(&mut self, rgb: &[u8]) -> Result<(), Failure> {
        if rgb.len() != self.frame_len {
            return Err(Failure::BadInput(format!(
                "{}: a frame of {} bytes, the video takes {}",
                self.what,
                rgb.len(),
                self.frame_len
            )));
        }
        let stdin = self
            .stdin
            .as_mut()
            .ok_or_else(|| Failure::Device(format!("{}: ffmpeg has no input", self.what)))?;
        stdin.write_all(rgb).map_err(|e| {
            Failure::Device(format!("{}: ffmpeg stopped taking frames: {e}", self.what))
        })
    }

    /// Closes the input and waits for ffmpeg to finish the file.
    pub fn finish(mut self) -> Result<(), Failure> {
        drop(self.stdin.take());
        let mut errors = Vec::new();
        if let Ok(events) = self.child.iter() {
            for e in events {
                if let FfmpegEvent::Log(LogLevel::Error | LogLevel::Fatal, m) = e {
                    errors.push(m);
                }
            }
        }
        let status = self
            .child
            .wait()
            .map_err(|e| Failure::Device(format!("{}: {e}", self.what)))?;
        if status.success() {
            Ok(())
        } else {
            Err(Failure::Device(format!(
                "{}: ffmpeg failed ({status}): {}",
                self.what,
                errors.join("; ")
            )))
        }
    }
}
