//! `autoscope depth --video`: the research's depth unit in software. A side-by-side stereo
//! video (left eye | right eye, e.g. FHD with two 960 x 1080 eyes of 2:1 pixels) in, a
//! side-by-side video of the left eye's RGB and a grey image of its dense disparity out.
//!
//! The grey scale: `grey = round(255 * d / max_disp)` for a disparity of `d` eye pixels (the
//! engine's 1/16 px, so the scale is linear and 255 is the disparity range's end); 0 is an
//! invalid disparity (occluded, unmatched) as well as a disparity of 0.
//!
//! Frames are computed in parallel, `threads` at a time, one frame per thread: a frame's map
//! is the engine's on that frame alone, so the output is the same whatever the thread count.
//! Decoding (the calling thread) and encoding (a writer thread) run beside the workers and are
//! left out of the per-frame times.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::Instant;

use autoscope_firmware::image::{Gray8View, Rgb8View, rgb_to_gray};
use autoscope_firmware::stereo::{
    INVALID_DISPARITY, StereoConfig, compute_disparity, scratch_len_for,
};

use crate::Failure;
use crate::video::{Encoding, VideoReader, VideoWriter};

/// What a run measured.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthVideoSummary {
    /// Frames written.
    pub frames: u64,
    /// Frames over the whole run's wall time, decoding and encoding included.
    pub fps: f64,
    /// Median and largest time of one frame's map (eyes to grey, the engine, the output
    /// frame), ms; decoding and encoding excluded.
    pub ms_median: f64,
    /// See `ms_median`.
    pub ms_max: f64,
    /// One eye's (the map's) width and height, pixels.
    pub width: usize,
    /// See `width`.
    pub height: usize,
    /// Disparity range, eye pixels (the requested one rounded up to the engine's step).
    pub max_disp: u16,
    /// Worker threads.
    pub threads: usize,
}

/// The summary as `{"frames", "fps", "ms_median", "ms_max", "width", "height", "max_disp",
/// "threads"}`.
pub fn summary_json(s: &DepthVideoSummary) -> serde_json::Value {
    serde_json::json!({
        "frames": s.frames,
        "fps": s.fps,
        "ms_median": s.ms_median,
        "ms_max": s.ms_max,
        "width": s.width,
        "height": s.height,
        "max_disp": s.max_disp,
        "threads": s.threads,
    })
}

/// A worker's buffers, kept from frame to frame: the eyes in grey, the engine's scratch and
/// its disparities (resized as a frame needs).
#[derive(Default)]
pub struct DepthBuffers {
    left: Vec<u8>,
    right: Vec<u8>,
    scratch: Vec<u8>,
    disparity: Vec<i16>,
}

/// Why a side-by-side frame has no depth frame.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum DepthFrameError {
    /// The frame's geometry: not two eyes side by side, or an eye the image views refuse.
    Image(autoscope_firmware::image::ImageError),
    /// The stereo engine refused the eyes (size, disparity range).
    Stereo(autoscope_firmware::stereo::StereoError),
    /// An eye's view has no row `y` inside its height (a view inconsistent with its size).
    MissingRow(usize),
}

impl std::fmt::Display for DepthFrameError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Image(e) => write!(f, "frame geometry: {e}"),
            Self::Stereo(e) => write!(f, "stereo: {e}"),
            Self::MissingRow(y) => write!(f, "frame geometry: an eye has no row {y}"),
        }
    }
}

impl std::error::Error for DepthFrameError {}

/// The depth unit's output frame for one side-by-side frame: `2 w x h` RGB, the left eye's
/// pixels then the grey disparity (module docs), row by row.
pub fn depth_frame(
    sbs: &Rgb8View<'_>,
    cfg: &StereoConfig,
    buffers: &mut DepthBuffers,
) -> Result<Vec<u8>, DepthFrameError> {
    let (lv, rv) = sbs.split_side_by_side().map_err(DepthFrameError::Image)?;
    let (w, h) = (lv.width(), lv.height());
    let DepthBuffers {
        left: lg,
        right: rg,
        scratch,
        disparity: disp,
    } = buffers;
    lg.resize(w * h, 0);
    rg.resize(w * h, 0);
    for y in 0..h {
        let (Some(lr), Some(rr)) = (lv.row(y), rv.row(y)) else {
            return Err(DepthFrameError::MissingRow(y));
        };
        let (lpx, _) = lr.as_chunks::<3>();
        let (rpx, _) = rr.as_chunks::<3>();
        for ((g, p), (gr, pr)) in lg[y * w..(y + 1) * w]
            .iter_mut()
            .zip(lpx)
            .zip(rg[y * w..(y + 1) * w].iter_mut().zip(rpx))
        {
            *g = rgb_to_gray(p[0], p[1], p[2]);
            *gr = rgb_to_gray(pr[0], pr[1], pr[2]);
        }
    }
    let lgv = Gray8View::packed(lg, w, h).map_err(DepthFrameError::Image)?;
    let rgv = Gray8View::packed(rg, w, h).map_err(DepthFrameError::Image)?;
    scratch.resize(scratch_len_for(w, h, cfg), 0);
    disp.resize(w * h, 0);
    compute_disparity(&lgv, &rgv, cfg, disp, scratch).map_err(DepthFrameError::Stereo)?;
    let scale = 255.0 / (f64::from(cfg.max_disp) * 16.0);
    let mut frame = Vec::with_capacity(w * h * 6);
    for y in 0..h {
        frame.extend_from_slice(lv.row(y).unwrap_or_default());
        for &d in &disp[y * w..(y + 1) * w] {
            let g = if d == INVALID_DISPARITY || d < 0 {
                0
            } else {
                (f64::from(d) * scale).round().min(255.0) as u8
            };
            frame.extend_from_slice(&[g, g, g]);
        }
    }
    Ok(frame)
}

/// One decoded frame on its way to a worker.
struct Job {
    index: u64,
    width: usize,
    height: usize,
    rgb: Vec<u8>,
}

/// A worker's result: the output frame and its time, or why the frame has none.
type Done = (u64, Result<(Vec<u8>, f64), DepthFrameError>);

/// Runs the depth unit over `input` into `output` (overwritten) with `threads` workers.
pub fn run(
    input: &Path,
    output: &Path,
    cfg: &StereoConfig,
    threads: usize,
    encoding: Encoding,
) -> Result<DepthVideoSummary, Failure> {
    if !(1..=64).contains(&threads) {
        return Err(Failure::BadInput(format!(
            "--threads {threads}: give 1 to 64"
        )));
    }
    let start = Instant::now();
    let mut reader = VideoReader::open_file(input)?;
    let fps_in = reader.fps().unwrap_or(30.0);
    let Some(first) = reader.next_frame()? else {
        return Err(Failure::BadInput(format!(
            "{}: the video has no frames",
            input.display()
        )));
    };
    let (w, h) = (first.width, first.height);
    if w % 2 != 0 || w < 2 || h == 0 {
        return Err(Failure::BadInput(format!(
            "{}: {w} x {h} is not a side-by-side frame of two equal eyes",
            input.display()
        )));
    }
    let eye = w / 2;
    // The engine's checks that need no pixels, before any output is written: its
    // configuration and the eye's size.
    cfg.validate()
        .map_err(|e| Failure::BadInput(format!("{}: {e}", input.display())))?;
    if scratch_len_for(eye, h, cfg) == usize::MAX {
        return Err(Failure::BadInput(format!(
            "{}: {eye} x {h} eyes exceed the stereo engine's capacity",
            input.display()
        )));
    }
    let mut writer = VideoWriter::create(output, w, h, fps_in, encoding)?;

    let (job_tx, job_rx) = mpsc::sync_channel::<Job>(2 * threads);
    let job_rx = Arc::new(Mutex::new(job_rx));
    let (done_tx, done_rx) = mpsc::channel::<Done>();
    let mut times = Vec::new();
    let mut written = 0u64;
    let mut failure: Option<Failure> = None;
    std::thread::scope(|s| {
        for _ in 0..threads {
            let (rx, tx) = (Arc::clone(&job_rx), done_tx.clone());
            s.spawn(move || {
                let mut buffers = DepthBuffers::default();
                loop {
                    // The lock is held only to take the next job.
                    let job = match rx.lock() {
                        Ok(r) => r.recv(),
                        Err(_) => return,
                    };
                    let Ok(job) = job else { return };
                    let t0 = Instant::now();
                    let out = Rgb8View::packed(&job.rgb, job.width, job.height)
                        .map_err(DepthFrameError::Image)
                        .and_then(|v| depth_frame(&v, cfg, &mut buffers))
                        .map(|f| (f, t0.elapsed().as_secs_f64() * 1e3));
                    if tx.send((job.index, out)).is_err() {
                        return;
                    }
                }
            });
        }
        drop(done_tx);
        // The writer: frames in order as they come back.
        let writer_side = s.spawn(|| -> Result<(u64, Vec<f64>), Failure> {
            let mut pending = BTreeMap::new();
            let (mut next, mut times) = (0u64, Vec::new());
            for (index, result) in done_rx {
                let (frame, ms) = result.map_err(|e| {
                    Failure::BadInput(format!("{}: frame {index}: {e}", input.display()))
                })?;
                pending.insert(index, (frame, ms));
                while let Some((frame, ms)) = pending.remove(&next) {
                    writer.write(&frame)?;
                    times.push(ms);
                    next += 1;
                }
            }
            Ok((next, times))
        });
        let mut frame = Some(first);
        while let Some(f) = frame.take() {
            if (f.width, f.height) != (w, h) {
                failure = Some(Failure::BadInput(format!(
                    "{}: frame {} is {} x {}, the first was {w} x {h}",
                    input.display(),
                    f.index,
                    f.width,
                    f.height
                )));
                break;
            }
            let job = Job {
                index: f.index,
                width: w,
                height: h,
                rgb: f.rgb,
            };
            // A closed channel: the workers stopped (the writer failed); its error tells why.
            if job_tx.send(job).is_err() {
                break;
            }
            match reader.next_frame() {
                Ok(next) => frame = next,
                Err(e) => {
                    failure = Some(e);
                    break;
                }
            }
        }
        drop(job_tx);
        match writer_side.join() {
            Ok(Ok((n, t))) => {
                written = n;
                times = t;
            }
            Ok(Err(e)) => failure = failure.take().or(Some(e)),
            Err(_) => {
                failure = failure
                    .take()
                    .or(Some(Failure::Found("the writer thread panicked".into())))
            }
        }
    });
    if let Some(e) = failure {
        return Err(e);
    }
    writer.finish()?;
    let wall = start.elapsed().as_secs_f64();
    times.sort_by(f64::total_cmp);
    let ms_median = times.get(times.len() / 2).copied().unwrap_or(0.0);
    let ms_max = times.last().copied().unwrap_or(0.0);
    Ok(DepthVideoSummary {
        frames: written,
        fps: if wall > 0.0 {
            written as f64 / wall
        } else {
            0.0
        },
        ms_median,
        ms_max,
        width: eye,
        height: h,
        max_disp: cfg.max_disp,
        threads,
    })
}
