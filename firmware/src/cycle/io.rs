//! What one cycle reads and what it produces.

use autoscope_protocol::console::{ConsoleCommand, ControllerMessage, Event, Telemetry};
use autoscope_protocol::decision::DecisionRecord;
use autoscope_protocol::robot::Reply;
use autoscope_protocol::sensor::ErgoSample;
use autoscope_protocol::stream::{FrameHeader, Layout, PixelFormat};

use crate::activity::ActivityReport;
use crate::image::Rgb8View;
use crate::safety::{MAX_EVENTS, SupervisedCommand};
use crate::track::TrackOutput;

/// Largest number of console replies one cycle produces.
pub const MAX_CONSOLE_REPLIES: usize = 4;

/// Console requests (parameters, status) held from the polls for the next cycle's replies.
pub const MAX_PENDING_REQUESTS: usize = MAX_CONSOLE_REPLIES;

/// A depth image from an external reconstruction unit: disparities of the left view in
/// 1/16 px, `0xFFFF` unknown.
#[derive(Debug, Clone, Copy)]
pub struct DepthView<'a> {
    /// Row-major disparities, `width * height` entries.
    pub data: &'a [u16],
    /// Width.
    pub width: usize,
    /// Height.
    pub height: usize,
}

/// The two input modes.
#[derive(Debug, Clone, Copy)]
pub enum FrameViews<'a> {
    /// Rectified left and right RGB views: the stereo engine measures depth.
    Stereo {
        /// Left view.
        left: Rgb8View<'a>,
        /// Right view.
        right: Rgb8View<'a>,
    },
    /// The left view and a depth image from an external unit; the stereo engine is skipped.
    LeftDepth {
        /// Left view.
        left: Rgb8View<'a>,
        /// Its disparities.
        depth: DepthView<'a>,
    },
}

/// A camera frame.
#[derive(Debug, Clone, Copy)]
pub struct Frame<'a> {
    /// Frame id.
    pub id: u32,
    /// Capture time on the controller's clock, us.
    pub timestamp_us: u64,
    /// The views.
    pub views: FrameViews<'a>,
}

/// What the runtime measured of the cycles before this one: an input of the cycle, so that the
/// telemetry and the status report are built in one place, the controller.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CycleTiming {
    /// Compute time of the previous cycle, us (0 where nothing measures it: the HIL, tests).
    pub cycle_us: u32,
    /// Cycles since start that ran over their period or started late, each counted once.
    pub deadline_misses: u32,
    /// Frames lost before they reached the controller (overwritten, malformed or unusable).
    pub frames_dropped: u32,
}

/// Everything one cycle reads.
#[derive(Debug, Clone, Copy, Default)]
pub struct Inputs<'a> {
    /// A new frame, if one arrived since the last cycle.
    pub frame: Option<Frame<'a>>,
    /// The newest ergonomic sample received since the last cycle and when it arrived (us).
    pub sensor: Option<(u64, ErgoSample)>,
    /// Robot replies received since the last cycle, oldest first.
    pub robot: &'a [Reply],
    /// Console commands received since the last cycle, oldest first.
    pub console: &'a [ConsoleCommand],
    /// Longest time until the controller is polled again, us (see [`crate::safety::PollInputs::horizon_us`]).
    pub horizon_us: u64,
    /// The runtime's timing of the cycles before this one.
    pub timing: CycleTiming,
}

/// Everything one cycle produces.
#[derive(Debug, Clone)]
pub struct Outputs {
    /// The one robot frame of this cycle.
    pub robot: SupervisedCommand,
    /// Telemetry of this cycle.
    pub telemetry: Telemetry,
    /// Events of this cycle.
    pub events: heapless::Vec<Event, MAX_EVENTS>,
    /// Answers to console requests.
    pub console_replies: heapless::Vec<ControllerMessage, MAX_CONSOLE_REPLIES>,
    /// The measured tip `x*`, if valid.
    pub tip: Option<[f32; 3]>,
    /// The desired view `x`.
    pub desired: [f32; 3],
    /// The activity report.
    pub activity: ActivityReport,
    /// The tracker's output (all instruments) for this frame, if a frame was processed.
    pub track: Option<TrackOutput>,
    /// Why this cycle sent what it sent (sent on the console after the telemetry).
    pub decision: DecisionRecord,
}

/// Views of a streamed frame for the controller, or `None` if its layout or format is not
/// usable (the controller then sees no frame, and its watchdog stops the robot).
pub fn frame_views<'a>(
    h: &FrameHeader,
    buf: &'a [u8],
    depth: &'a mut [u16],
    eye_w: usize,
    eye_h: usize,
    timestamp_us: u64,
) -> Option<Frame<'a>> {
    if h.pixel_format != PixelFormat::Rgb8 || buf.len() != h.payload_len() {
        return None;
    }
    let (w, hh) = (usize::from(h.width), usize::from(h.height));
    let views = match h.layout {
        Layout::SideBySide => {
            let (l, r) = Rgb8View::packed(buf, w, hh)
                .ok()?
                .split_side_by_side()
                .ok()?;
            FrameViews::Stereo { left: l, right: r }
        }
        Layout::Separate => {
            let n = w * hh * 3;
            FrameViews::Stereo {
                left: Rgb8View::packed(buf.get(..n)?, w, hh).ok()?,
                right: Rgb8View::packed(buf.get(n..)?, w, hh).ok()?,
            }
        }
        Layout::LeftPlusDepth => {
            let n = w * hh * 3;
            if (w, hh) != (eye_w, eye_h) {
                return None;
            }
            let bytes = buf.get(n..)?;
            for (d, b) in depth.iter_mut().zip(bytes.chunks_exact(2)) {
                *d = u16::from_le_bytes([b[0], b[1]]);
            }
            FrameViews::LeftDepth {
                left: Rgb8View::packed(buf.get(..n)?, w, hh).ok()?,
                depth: DepthView {
                    data: depth,
                    width: w,
                    height: hh,
                },
            }
        }
    };
    Some(Frame {
        id: h.frame_id,
        timestamp_us,
        views,
    })
}
