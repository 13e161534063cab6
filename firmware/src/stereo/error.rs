//! Why a stereo call failed.

use core::fmt;

use super::{Backend, DISP_STEP, MAX_HEIGHT, MAX_WIDTH};

/// Why a stereo call failed. Nothing is written to the output on error.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StereoError {
    /// A configuration field is out of its range.
    InvalidConfig {
        /// Name of the field.
        field: &'static str,
        /// Value given.
        value: u32,
        /// Smallest accepted value.
        min: u32,
        /// Largest accepted value.
        max: u32,
    },
    /// `max_disp` is not a multiple of [`DISP_STEP`].
    MaxDispNotMultiple {
        /// Value given.
        max_disp: u16,
    },
    /// `search_window` is not a multiple of [`DISP_STEP`].
    WindowNotMultiple {
        /// The value given.
        search_window: u16,
    },
    /// Left and right images differ in size.
    SizeMismatch {
        /// Left width and height.
        left: (usize, usize),
        /// Right width and height.
        right: (usize, usize),
    },
    /// The image is larger than [`MAX_WIDTH`] x [`MAX_HEIGHT`].
    ImageTooLarge {
        /// Width.
        width: usize,
        /// Height.
        height: usize,
    },
    /// The output buffer does not have `width * height` entries.
    OutputSize {
        /// Entries needed.
        needed: usize,
        /// Entries given.
        got: usize,
    },
    /// The scratch buffer is smaller than [`scratch_len`].
    ScratchTooSmall {
        /// Bytes needed.
        needed: usize,
        /// Bytes given.
        got: usize,
    },
    /// The requested SIMD backend is not supported by this CPU.
    BackendUnsupported {
        /// The backend asked for.
        backend: Backend,
    },
    /// A point lies outside the image.
    PointOutOfBounds {
        /// Column.
        x: u32,
        /// Row.
        y: u32,
        /// Image width.
        width: usize,
        /// Image height.
        height: usize,
    },
    /// A backend's maps of the start-up self-test pair differ from the scalar engine's
    /// ([`super::self_test`]): its disparities cannot be trusted on this machine.
    SelfTestFailed {
        /// The backend tested.
        backend: Backend,
        /// Which of the self-test's configurations differed first (0..3).
        case: u8,
    },
    /// A destination view has the wrong size.
    DestinationSize {
        /// Width and height needed.
        needed: (usize, usize),
        /// Width and height given.
        got: (usize, usize),
    },
}

impl fmt::Display for StereoError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::InvalidConfig {
                field,
                value,
                min,
                max,
            } => write!(
                f,
                "stereo config: {field} = {value} is outside {min}..={max}"
            ),
            Self::WindowNotMultiple { search_window } => write!(
                f,
                "stereo config: search_window = {search_window} is not a multiple of {DISP_STEP}"
            ),
            Self::MaxDispNotMultiple { max_disp } => {
                write!(
                    f,
                    "stereo config: max_disp = {max_disp} is not a multiple of {DISP_STEP}"
                )
            }
            Self::SizeMismatch { left, right } => write!(
                f,
                "left image is {}x{}, right image is {}x{}",
                left.0, left.1, right.0, right.1
            ),
            Self::ImageTooLarge { width, height } => write!(
                f,
                "image {width}x{height} exceeds the {MAX_WIDTH}x{MAX_HEIGHT} limit"
            ),
            Self::OutputSize { needed, got } => {
                write!(f, "disparity output has {got} entries, {needed} needed")
            }
            Self::ScratchTooSmall { needed, got } => {
                write!(f, "stereo scratch has {got} bytes, {needed} needed")
            }
            Self::BackendUnsupported { backend } => {
                write!(f, "backend {backend:?} is not supported by this CPU")
            }
            Self::PointOutOfBounds {
                x,
                y,
                width,
                height,
            } => write!(f, "point ({x}, {y}) is outside the {width}x{height} image"),
            Self::DestinationSize { needed, got } => write!(
                f,
                "destination is {}x{}, {}x{} needed",
                got.0, got.1, needed.0, needed.1
            ),
            Self::SelfTestFailed { backend, case } => write!(
                f,
                "the {backend:?} stereo backend failed its self-test (case {case}): its maps differ \
                 from the scalar engine's on this machine; use backend = \"scalar\""
            ),
        }
    }
}
